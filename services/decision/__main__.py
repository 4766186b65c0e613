from services.decision.node import main

raise SystemExit(main())
