"""Where a ``refdem run`` spends its time: the steps, the frames, the observable rows, the rest (wall seconds).

    PYTHONPATH=. python bench/run_parts.py [--json FILE] [-- REFDEM-RUN-ARGUMENTS ...]

Runs ``refdem run -o OUT --force --quiet`` (the built-in default scene unless the arguments after
``--`` name another, e.g. ``-- SCENE.toml --steps 3000 --engine reference``) in this process and
times, with a clock around each call, the whole steps of the compiled engine
(``refdem.engine.compiled_run.advance``; one ``Simulation.step`` at a time is counted under "the
rest"), the frames (``TrajectoryWriter.write_frame``: the rows, the restart state, the flushes),
the observable rows (``Simulation.observables``) and the set-up of the Simulation (the scene's
first forces, the kernels loaded from numba's cache). "The rest" is the run's time less those.
The imports are not counted (this process has made them before the clock starts). Prints a table;
``--json`` writes it with the machine description.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: (label, module, class or None, function) of the timed parts, in the order of the table
PARTS = (
    ("Simulation set-up (scene state, first forces, kernels loaded)", "refdem.engine.simulate", "Simulation", "__init__"),
    ("whole steps (compiled engine)", "refdem.engine.compiled_run", None, "advance"),
    ("frames (rows, restart state, flushes)", "refdem.io.h5md", "TrajectoryWriter", "write_frame"),
    ("observable rows", "refdem.engine.simulate", "Simulation", "observables"),
)


def timed_parts(run_arguments):
    """{label: (calls, seconds)} of :data:`PARTS` and the whole run's seconds, for one ``refdem run``."""
    import importlib

    from refdem.cli.main import main

    totals = {}
    originals = []
    for label, module_name, class_name, name in PARTS:
        module = importlib.import_module(module_name)
        owner = module if class_name is None else getattr(module, class_name)
        function = getattr(owner, name)
        originals.append((owner, name, function))
        totals[label] = [0, 0.0]

        def clocked(*args, _function=function, _total=totals[label], **kwargs):
            start = time.perf_counter()
            try:
                return _function(*args, **kwargs)
            finally:
                _total[0] += 1
                _total[1] += time.perf_counter() - start

        setattr(owner, name, clocked)  # RunDriver calls compiled_run.advance through the module
    try:
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            status = main(["run", *run_arguments, "-o", str(Path(folder) / "run.h5"), "--force", "--quiet"])
            whole = time.perf_counter() - start
    finally:
        for owner, name, function in reversed(originals):
            setattr(owner, name, function)
    if status != 0:
        raise SystemExit(f"refdem run {' '.join(run_arguments)} failed (exit status {status})")
    return {label: tuple(value) for label, value in totals.items()}, whole


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="FILE", help="also write the table to this JSON file")
    parser.add_argument("run", nargs=argparse.REMAINDER, help="arguments of refdem run after --")
    args = parser.parse_args(argv)
    run_arguments = args.run[1:] if args.run[:1] == ["--"] else args.run
    parts, whole = timed_parts(run_arguments)
    counted = sum(seconds for _, seconds in parts.values())
    print(f"refdem run {' '.join(run_arguments) or '(the default scene)'}: {whole:.2f} s wall (imports not counted)")
    print("| part | calls | ms per call | s |")
    print("|---|---:|---:|---:|")
    for label, (calls, seconds) in parts.items():
        per_call = f"{1e3 * seconds / calls:.2f}" if calls else "-"
        print(f"| {label} | {calls} | {per_call} | {seconds:.2f} |")
    print(f"| the rest (the scene file or its generation, rebuilds, checks, single steps, opening and closing the file) | | | {whole - counted:.2f} |")
    if args.json:
        from bench.provenance import machine

        record = {"command": "bench/run_parts.py " + " ".join(run_arguments), "machine": machine(), "wall_s": whole,
                  "parts": {label: {"calls": calls, "seconds": seconds} for label, (calls, seconds) in parts.items()},
                  "rest_s": whole - counted}
        Path(args.json).write_text(json.dumps(record, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
