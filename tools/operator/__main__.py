"""``python -m tools.operator``: see :mod:`tools.operator.cli`."""

import sys

from tools.operator.cli import main

sys.exit(main())
