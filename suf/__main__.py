"""``python -m suf``: see :mod:`suf.cli`."""

import sys

from suf.cli import main

sys.exit(main())
