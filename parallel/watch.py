"""Name a lost rank: a small watcher process beside rank 0.

When one rank of ``mpirun -n K python -m parallel ...`` dies (``kill -9``, the out-of-memory
killer, a segmentation fault), MPICH's launcher kills the others at once: they cannot print
anything. So rank 0 starts this watcher, a separate process in its own session that the
launcher does not kill. It holds a Linux pidfd of every rank on rank 0's host and a pipe
from rank 0:

* rank 0 writes ``output PATH TARGET`` when the trajectory is known, and ``done`` when the
  run ends in any way it reports itself (success, a collective error, its own error line);
* the first rank whose process ends before ``done`` is the lost one. The watcher waits for
  rank 0 to end too (the file is then closed), and prints one line::

      parallel: rank 1 (pid 4242) was lost before the run finished; 'out.h5' keeps 12 complete
      frames (up to step 2400); continue with: refdem run --restart out.h5 --steps 600

Ranks on other hosts are not watched (a pidfd needs the same kernel); their loss is reported
by the launcher alone. ``python -m parallel.watch`` is the watcher's entry point; it is not
meant to be started by hand.
"""

from __future__ import annotations

import os
import select
import socket
import subprocess
import sys

#: seconds the watcher waits for rank 0 to end after another rank was lost
WAIT_FOR_ROOT = 20.0


class Watch:
    """Rank 0's end of the watcher (a no-op object on the other ranks, or where pidfds are missing)."""

    def __init__(self, comm):
        self.process = None
        where = comm.gather((socket.gethostname(), os.getpid()), root=0) if comm.size > 1 else None
        if comm.rank != 0 or where is None or not hasattr(os, "pidfd_open"):
            return
        host = socket.gethostname()
        ranks = [f"{rank}:{pid}" for rank, (name, pid) in enumerate(where) if name == host]
        try:
            self.process = subprocess.Popen([sys.executable, "-m", "parallel.watch", *ranks], stdin=subprocess.PIPE,
                                            stdout=subprocess.DEVNULL, text=True, start_new_session=True)
        except OSError:  # no watcher: the launcher still reports the loss, without the rank
            self.process = None

    def _say(self, line):
        if self.process is None:
            return
        try:
            self.process.stdin.write(line + "\n")
            self.process.stdin.flush()
        except (OSError, ValueError):
            self.process = None

    def output(self, path, target_step):
        """The trajectory the run writes, and the step it runs to (None: not known ahead)."""
        self._say(f"output {-1 if target_step is None else int(target_step)} {os.fspath(path)}")

    def done(self):
        """The run ended in a way that rank 0 reports itself: the watcher ends silently."""
        if self.process is not None:
            self._say("done")
            try:
                self.process.stdin.close()
                self.process.wait(timeout=5)
            except (OSError, ValueError, subprocess.TimeoutExpired):
                pass
            self.process = None


def what_the_file_keeps(path, target_step) -> str:
    """'PATH' keeps N complete frames (up to step S); continue with: ... (or why it cannot be read)."""
    from refdem.errors import InputError
    from refdem.io.h5md import Trajectory

    try:
        with Trajectory(path) as traj:
            frames = traj.n_frames
            last = int(traj.steps[-1]) if frames else None
    except InputError as exc:
        return f"{str(path)!r}: {exc}"
    text = f"{str(path)!r} keeps {frames} complete frames"
    if last is None:
        return text
    more = "N" if target_step < 0 else str(max(target_step - last, 0))
    return f"{text} (up to step {last}); continue with: refdem run --restart {path} --steps {more}"


def watch(ranks, commands: int) -> str | None:
    """Block until the run ends; the line naming the lost rank, or None when rank 0 said ``done``.

    ``ranks`` : {rank: pid} of the ranks on this host (rank 0 among them); ``commands`` : the file
    descriptor of rank 0's pipe (lines ``output TARGET PATH`` and ``done``).
    """
    poller = select.poll()
    fds = {}
    for rank, pid in ranks.items():
        try:
            fd = os.pidfd_open(pid)
        except OSError:  # already gone: it will be reported by the launcher
            continue
        fds[fd] = rank
        poller.register(fd, select.POLLIN)
    poller.register(commands, select.POLLIN)
    # the modules that read the file, imported now, while the run goes on (the ranks are held by
    # their pidfds): after a loss the launcher ends soon, and the line must reach it before it
    # does; importing them after the loss took long enough (0.3-0.5 s on a slow machine) for the
    # launcher to be gone and the line lost
    import refdem.errors  # noqa: F401
    import refdem.io.h5md  # noqa: F401

    output, lost, pending = None, None, b""
    while lost is None:
        for fd, _ in poller.poll():
            if fd in fds:
                lost = fds[fd] if lost is None else lost
                continue
            chunk = os.read(commands, 4096)
            if not chunk:  # rank 0's end of the pipe closed: rank 0 is gone
                poller.unregister(commands)
            pending += chunk
            *lines, pending = pending.split(b"\n")
            for line in (item.decode() for item in lines):
                if line == "done":
                    return None
                if line.startswith("output "):
                    _, target, path = line.split(" ", 2)
                    output = (path, int(target))
    if lost != 0 and 0 in fds.values():  # let rank 0 end (the launcher kills it) so that the file is closed
        root = next(fd for fd, rank in fds.items() if rank == 0)
        select.select([root], [], [], WAIT_FOR_ROOT)
    line = f"parallel: rank {lost} (pid {ranks[lost]}) was lost before the run finished"
    if output is not None:
        line += "; " + what_the_file_keeps(*output)
    return line


def main(argv) -> int:
    ranks = {int(rank): int(pid) for rank, pid in (item.split(":") for item in argv)}
    line = watch(ranks, sys.stdin.fileno())
    if line is not None:
        try:
            print(line, file=sys.stderr, flush=True)
        except OSError:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
