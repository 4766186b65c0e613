from services.bounds.node import main

raise SystemExit(main())
