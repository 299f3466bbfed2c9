"""``python -m sphflow ...``: the same command line as ``sphflow ...``."""

import sys

from sphflow.cli import main

sys.exit(main())
