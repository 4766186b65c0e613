from services.optimizer.node import main

raise SystemExit(main())
