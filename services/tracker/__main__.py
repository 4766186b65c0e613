from services.tracker.node import main

raise SystemExit(main())
