from hysense.coordinator.node import main

raise SystemExit(main())
