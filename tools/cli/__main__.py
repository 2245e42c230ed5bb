"""``python -m tools.cli``: the ``rvm2`` command without its installed script."""

import sys

from tools.cli import main

sys.exit(main())
