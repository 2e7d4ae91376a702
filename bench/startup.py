"""Where the start-up of ``refdem run`` goes: phase by phase, in fresh processes (wall seconds).

    PYTHONPATH=. python bench/startup.py SCENE.toml [--steps 3] [--engine compiled] [--repeats 5] [--normal-exit]
                                         [--json FILE]

Each repeat runs two child processes with the environment of the timed runs of
``refdem bench throughput --vs-lammps`` (one thread, Python's bytecode caches written and read):

* ``python -c pass``: the interpreter's own start;
* a process that times, one after the other, what ``python -m refdem run SCENE -o OUT --steps S
  --quiet --force --engine E`` does: the imports of numpy, h5py and refdem's command line; with the
  compiled engine the import of numba (``refdem.engine.compiled``, which imports
  ``numba.np.arraymath`` without numba's BLAS probe) and numba's set-up at its first kernel (its
  typing and lowering registries: the first call of a small cached kernel,
  ``compiled.exact_sum``); then the run itself (the scene,
  the start state, the other kernels loaded from the cache, the first forces, the steps, the two
  frames and the observables).

The kernels must be in numba's cache (``NUMBA_CACHE_DIR``; a first run fills it: its extra time
is the first-run JIT cost that ``--vs-lammps`` reports). "The rest" is the whole process's time
less the interpreter's start and the phases: the process's end, as the ``refdem`` command ends
(``refdem.cli.main.end_process``: the exit handlers, without the teardown of the modules; with
``--normal-exit``, ``sys.exit`` and the teardown).
Prints the median of every phase; ``--json`` writes them (seconds) with the machine description.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: the phases the child times, in order (the interpreter's start is timed apart)
PHASES = ("numpy", "h5py", "refdem command line", "numba", "numba's first kernel", "the run")

CHILD = r"""
import sys, time
t = [time.perf_counter()]
import numpy
t.append(time.perf_counter())
import h5py
t.append(time.perf_counter())
from refdem.cli.main import main
t.append(time.perf_counter())
engine = sys.argv[4]
if engine == "compiled":
    from refdem.engine import compiled
    t.append(time.perf_counter())
    compiled.exact_sum(numpy.ones(3))
    t.append(time.perf_counter())
else:
    t += [t[-1], t[-1]]
status = main(["run", sys.argv[1], "-o", sys.argv[2], "--steps", sys.argv[3], "--quiet", "--force", "--engine", engine])
t.append(time.perf_counter())
print(" ".join(repr(b - a) for a, b in zip(t, t[1:])))
if sys.argv[5] == "normal":
    sys.exit(status)  # the interpreter's own exit, with the teardown of its modules
from refdem.cli.main import end_process
end_process(status)  # as the refdem command ends
"""


def child_environment():
    """One thread, this refdem first on PYTHONPATH, bytecode caches written (as bench.throughput does)."""
    from bench.throughput import child_environment as timed_environment

    return timed_environment(os.environ.get("NUMBA_CACHE_DIR") or Path(tempfile.gettempdir()) / "numba-cache")


def wall(command, env, cwd):
    """Wall seconds of a child process (and its stdout)."""
    import time

    start = time.perf_counter()
    done = subprocess.run(command, env=env, cwd=cwd, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"bench/startup.py: {' '.join(command)} failed: {done.stderr.strip().splitlines()[-1:]}")
    return time.perf_counter() - start, done.stdout


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", type=Path)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--engine", default="compiled", choices=("compiled", "reference"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--normal-exit", action="store_true",
                        help="end the timed process with sys.exit (the interpreter's teardown of its modules) "
                             "instead of as the refdem command ends")
    args = parser.parse_args(argv)
    if not args.scene.is_file():
        sys.exit(f"bench/startup.py: {args.scene}: no such scene file")
    env = child_environment()
    scene = args.scene.resolve()
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        out = str(Path(folder) / "startup.h5")
        command = [sys.executable, "-c", CHILD, str(scene), out, str(args.steps), args.engine,
                   "normal" if args.normal_exit else "refdem"]
        wall(command, env, scene.parent)  # fills the bytecode caches (and the kernel cache if empty)
        for _ in range(args.repeats):
            interpreter, _ = wall([sys.executable, "-c", "pass"], env, scene.parent)
            total, printed = wall(command, env, scene.parent)
            phases = dict(zip(PHASES, (float(x) for x in printed.split()[-len(PHASES):])))
            rows.append({"interpreter": interpreter, **phases,
                         "the rest (the process's exit)": total - interpreter - sum(phases.values()),
                         "whole process": total})
    median = {key: sorted(r[key] for r in rows)[len(rows) // 2] for key in rows[0]}
    print(f"start-up of refdem run {args.scene.name} --steps {args.steps} --engine {args.engine}: median of "
          f"{args.repeats} fresh processes, wall seconds")
    print("| phase | s |\n|---|---:|")
    for key, value in median.items():
        print(f"| {key} | {value:.3f} |")
    if args.json is not None:
        from bench.provenance import machine

        args.json.write_text(json.dumps({"bench": "startup", "command": " ".join(sys.argv), "scene": str(args.scene),
                                         "steps": args.steps, "engine": args.engine, "normal_exit": args.normal_exit,
                                         "runs": rows, "median": median, "machine": machine()}, indent=1))


if __name__ == "__main__":
    main()
