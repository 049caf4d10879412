"""``python -m world ARGS``: the world process (world/node.py)."""

import sys

from world.node import main

if __name__ == "__main__":
    sys.exit(main())
