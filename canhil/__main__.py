"""``python -m canhil``."""

import sys

from canhil.cli import main

sys.exit(main())
