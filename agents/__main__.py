"""``python -m agents --id I --run RUN --scenario FILE …``: one robot's agent process."""

import sys

from agents.node import main

sys.exit(main())
