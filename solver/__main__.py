"""``python -m solver``: see :mod:`solver.cli`."""

import sys

from solver.cli import entry

sys.exit(entry())
