"""``python -m ppgeneric.cli``."""

import sys

from .main import main

sys.exit(main())
