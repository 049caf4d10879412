"""``python -m hysense.bridge``: the ROS 2 bridge process (bridge/node.py)."""

from hysense.bridge.node import main

raise SystemExit(main())
