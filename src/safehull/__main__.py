"""``python -m safehull`` is the ``safehull`` command."""

import sys

from .cli import main

sys.exit(main())
