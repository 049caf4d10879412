from hysense.launch.cli import main

raise SystemExit(main())
