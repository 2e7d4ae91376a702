"""Starting a run before the compiled kernels exist: compile them in another process meanwhile.

The compiled engine's kernels are compiled on first use and cached on disk (about 20 s for
the variants of one scene, once per machine and version). ``refdem run --engine auto`` does not
wait for them: when numba is installed, the machine has a second core and the scene is not
large (:data:`MAX_PARTICLES`), it starts a child process (``python -m refdem.cli.warm``) that
builds the scene's :class:`~refdem.engine.simulate.Simulation` on the compiled engine and runs
a few steps of each stage (which compiles, or loads, every kernel variant the run uses), and
steps on the reference engine until the child has finished; then it continues on the compiled
engine, which loads the kernels from the cache (:meth:`Simulation.use_engine`). The two engines
give the same bytes, so the trajectory does not depend on when the change happens.

With the kernels already cached the child finishes in about a second (importing numba and
loading them), and the run changes engines then.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys

#: scenes with more particles compile in the run itself (a child would build the whole scene
#: again; at that size the compile is a small part of the run)
MAX_PARTICLES = 20_000
#: check the child every this many steps (a ``waitpid`` each time)
POLL_EVERY = 64


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


def idle_cores() -> float:
    """Cores left idle by the other processes: :func:`cores` minus the 1-minute load average."""
    try:
        return cores() - os.getloadavg()[0]
    except OSError:  # pragma: no cover - no load average on this system
        return 0.0


def wanted(engine: str, particles: int) -> bool:
    """Whether ``refdem run --engine engine`` starts on the reference engine and compiles in a child:
    ``engine`` is "auto", numba is installed, the scene has at most :data:`MAX_PARTICLES`
    particles, and at least 1.5 cores are idle (the child needs a core of its own: on a busy
    machine it would only slow the run down)."""
    return (engine == "auto" and particles <= MAX_PARTICLES and idle_cores() >= 1.5
            and importlib.util.find_spec("numba") is not None)


class BackgroundKernels:
    """The child process that compiles the kernels of a run, and the change of engine after it.

    ``source``: the arguments of :func:`main` that name the run (``["--scene", PATH]`` or
    ``["--restart", PATH]``). :meth:`poll` (call it between steps) changes the simulation to
    the compiled engine once the child has ended (whatever its exit status: if it failed, the
    compiled engine compiles what it needs itself). ``switched_at``: the step of the change
    (None before)."""

    def __init__(self, source):
        self.process = subprocess.Popen([sys.executable, "-m", "refdem.cli.warm", *map(str, source)],
                                        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL)
        self.switched_at = None
        self._calls = 0

    def poll(self, sim) -> None:
        """Change ``sim`` to the compiled engine if the child has ended (checked every
        :data:`POLL_EVERY` calls)."""
        if self.process is None:
            return
        self._calls += 1
        if self._calls % POLL_EVERY and self._calls > 1:
            return
        if self.process.poll() is None:
            return
        self.process = None
        sim.use_engine("compiled")
        self.switched_at = sim.state.step

    def close(self) -> None:
        """Stop the child if it still runs (the run ended first)."""
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        self.process = None

    def summary(self, sim) -> str:
        """One line on the engines of the run."""
        if self.switched_at is None:
            return f"  engine: reference (the compiled kernels were still compiling when the run ended)"
        return (f"  engine: compiled from step {self.switched_at} (the steps before ran on the reference engine "
                "while the kernels compiled)")


def warm_up(sim, steps: int = 2) -> None:
    """Run ``steps`` steps of each stage of ``sim`` from its stage on (the preparation, then the
    shear started there): every kernel variant of the run is compiled or loaded."""
    sim.run(steps, final_frame=False)
    if sim.stage == "prepare" and sim.scene.shear is not None:
        sim.stages.start_shear()
        sim.run(steps, final_frame=False)


def main(argv=None) -> int:
    """``python -m refdem.cli.warm (--scene PATH | --restart TRAJ.h5)``: compile the run's kernels."""
    parser = argparse.ArgumentParser(prog="python -m refdem.cli.warm", description=__doc__.splitlines()[0])
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--scene", help="scene file (TOML)")
    which.add_argument("--restart", help="trajectory to continue")
    args = parser.parse_args(argv)
    from refdem.engine.simulate import Simulation

    if args.restart:
        from refdem.cli.main import read_restart

        scene, data = read_restart(args.restart)
        sim = Simulation.from_restart(scene, data, engine="compiled")
    else:
        from refdem.io.scene import load_scene

        sim = Simulation(load_scene(args.scene), engine="compiled")
    warm_up(sim)
    return 0


if __name__ == "__main__":
    sys.exit(main())
