from services.vehicle_bridge.node import main

raise SystemExit(main())
