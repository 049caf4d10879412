"""``python -m hysense.agents --id I --run RUN --scenario FILE …``: one robot's agent process."""

import sys

from hysense.agents.node import main

sys.exit(main())
