"""``python -m tools.viewer``: see :mod:`tools.viewer.app`."""

import sys

from tools.viewer.app import main

sys.exit(main())
