from services.perception_proc.node import main

raise SystemExit(main())
