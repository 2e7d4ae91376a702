"""``python -m refdem`` is the same as the ``refdem`` command."""

import sys

from .cli import main

sys.exit(main())
