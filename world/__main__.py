"""``python -m hysense.world ARGS``: the world process (world/node.py)."""

import sys

from hysense.world.node import main

if __name__ == "__main__":
    sys.exit(main())
