"""``python -m refdem`` is the same as the ``refdem`` command."""

import sys

from refdem.cli.main import main

sys.exit(main())
