"""Exceptions that the command line turns into one-line messages.

Everything a user can get wrong (a scene key, a file, a command-line argument) raises
:class:`InputError` with a message that names the problem and what is allowed. The CLI
prints ``refdem: error: <message>`` and exits with status 2, without a traceback.
"""


class InputError(ValueError):
    """Bad user input: a scene key, an HDF5 file or a command-line argument."""


class SimulationError(RuntimeError):
    """The integration went unstable (NaN, runaway energy); the message names the step."""
