"""``python -m refdem`` is the same as the ``refdem`` command."""

from refdem.cli.main import entry

entry()
