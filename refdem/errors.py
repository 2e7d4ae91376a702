"""Exceptions that the command line turns into one-line messages.

Everything a user can get wrong (a scene key, a file, a command-line argument) raises
:class:`InputError` with a message that names the problem and what is allowed. The CLI
prints ``refdem: error: <message>`` and exits with status 2, without a traceback.
"""


class InputError(ValueError):
    """Bad user input: a scene key, an HDF5 file or a command-line argument."""


class SimulationError(RuntimeError):
    """The integration went unstable (NaN, runaway energy); the message names the step."""


class WriteError(OSError):
    """Writing the output failed (a full disk, a quota, an I/O error); the file keeps every
    frame committed before it. ``path`` and ``frames`` say which file and how many frames."""

    def __init__(self, message, path=None, frames=None):
        super().__init__(message)
        self.path, self.frames = path, frames

    def __str__(self):
        return self.args[0]


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived (the CLI exits with 128 + the signal number: 130, 143)."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum
