"""``python -m sjrl``: the same command line as ``sjrl``."""

import sys

from sjrl.cli import main

sys.exit(main())
