"""``python -m bridge``: the ROS 2 bridge process (bridge/node.py)."""

from bridge.node import main

raise SystemExit(main())
