"""``python -m safehull`` is the ``safehull`` command."""

import sys

from safehull.cli.main import main

sys.exit(main())
