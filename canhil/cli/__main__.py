"""``python -m canhil.cli``."""

import sys

from canhil.cli import main

sys.exit(main())
