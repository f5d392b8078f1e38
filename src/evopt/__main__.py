"""python -m evopt: the evopt command line."""

import sys

from .cli import main

sys.exit(main())
