from services.recorder.node import main

raise SystemExit(main())
