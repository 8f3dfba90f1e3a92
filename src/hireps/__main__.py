"""``python -m hireps``: the ``hireps`` command."""

import sys

from .cli import main

sys.exit(main())
