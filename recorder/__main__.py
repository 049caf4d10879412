import sys

from hysense.recorder.cli import main

sys.exit(main())
