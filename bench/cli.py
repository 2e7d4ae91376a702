"""The ``refdem bench accuracy | stability | throughput`` command line (registered by :mod:`refdem.cli.bench`).

Each subcommand prints Markdown tables on stdout (progress on stderr) and, with ``--json
FILE``, writes every number with the machine, the git state, the engine and the command;
``--quick`` shrinks every case to seconds (the tests use it); ``--plot FIG.png``
(accuracy, stability) draws the figure (needs matplotlib); ``--engine`` selects the force
functions of every simulation (the numbers other than times do not depend on it). Exit
status 1 when a pass/fail criterion fails (stability cases, throughput cost exponent).
"""

from __future__ import annotations

import importlib
import json
import tempfile
import time
from pathlib import Path

#: the subcommands: (name, "module:function" of the function of the parsed arguments returning the
#: results dict, help); the module is imported when its subcommand runs, so that building refdem's
#: parser (every ``refdem`` command does) imports no benchmark code
BENCHMARKS = (
    ("accuracy", "accuracy:cmd_accuracy", "binary collisions and a short shear-cell run against references (~5 min)"),
    ("stability", "stability:cmd_stability", "time-step limit and stress cases, each pass/fail (~10 min)"),
    ("throughput", "throughput:cmd_throughput", "particle-steps/s and memory against N, skip speed-ups (~10 min)"),
)


def benchmark_function(where: str):
    """The function ``"module:function"`` of :data:`BENCHMARKS` (the module of this package)."""
    module, name = where.split(":")
    return getattr(importlib.import_module(f"{__package__}.{module}"), name)


def register(sub):
    """Add ``bench`` with its subcommands to refdem's subparsers ``sub``."""
    from refdem.cli.main import add_engine_argument

    p = sub.add_parser("bench", help="accuracy, stability and throughput benchmarks (docs/bench.md)")
    kinds = p.add_subparsers(dest="bench", metavar="BENCH", parser_class=type(p))
    kinds.required = True
    for name, func, text in BENCHMARKS:
        q = kinds.add_parser(name, help=text)
        q.add_argument("--json", metavar="FILE", type=Path, help="also write every number to this JSON file")
        if name != "throughput":
            q.add_argument("--plot", metavar="FIG.png", help="draw the figure (needs matplotlib)")
        if name == "accuracy":
            q.add_argument("--horizon", type=float, metavar="TC",
                           help="shear-cell horizon in contact times (default 20; --quick 3)")
            q.add_argument("--oblique", action="store_true",
                           help="instead: oblique frictional impacts (section G of docs/accuracy.md, ~3 min)")
        if name == "throughput":
            q.add_argument("--vs-lammps", action="store_true",
                           help="the same work in refdem and LAMMPS (lmp), whole-process times and their ratio "
                                "(skipped without lmp)")
            q.add_argument("--sweep", action="store_true",
                           help="instead: M particle-steps/s, cost exponent over 1e4..1e6 and memory per particle "
                                "against N on one periodic packing (default N 1e3..1e6)")
            q.add_argument("--sizes", type=sizes, metavar="N1,N2,...",
                           help="--vs-lammps: disks of the jammed packings (default 1000,4000,16000; --quick 200); "
                                "--sweep: its sizes (default 1000,10000,100000,1000000; --quick 100,400)")
            q.add_argument("--numbering", choices=("layers", "tiles", "random"),
                           help="--sweep: the disks' numbering: layers along x (default, as refdem's generator "
                                "numbers them), tile after tile, or random")
            q.add_argument("--steps", type=int, metavar="S", help="--vs-lammps: steps of each run (default 3000)")
            q.add_argument("--pairs", type=int, metavar="K",
                           help="--vs-lammps: timed pairs of runs (refdem, LAMMPS) per case (default 3; --quick 1)")
            q.add_argument("--refdem-scheme", choices=("twin", "default"),
                           help="--vs-lammps: refdem's time stepping: twin (LAMMPS's, plain/half-step; the default) or "
                                "default (refdem's default scheme, resolved)")
        q.add_argument("--quick", action="store_true", help="tiny cases: the whole subcommand in seconds (tests)")
        q.add_argument("--cache", default=tempfile.gettempdir(),
                       help="folder for prepared packings (default: the system temporary folder)")
        add_engine_argument(q)
        q.set_defaults(func=lambda args, func=func, name=name: run_bench(args, func, name))


def sizes(text) -> tuple:
    """``--sizes 1000,4000``: the positive integers of a comma-separated list."""
    import argparse

    try:
        values = tuple(int(word) for word in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers separated by commas, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def command_line(args, name) -> str:
    """The ``refdem bench`` command that gives these results (the options that change them)."""
    flags = [flag for flag, on in (("--quick", args.quick),
                                   (f"--plot {getattr(args, 'plot', None)}", getattr(args, "plot", None)),
                                   (f"--horizon {getattr(args, 'horizon', None)}", getattr(args, "horizon", None)),
                                   ("--oblique", getattr(args, "oblique", False)),
                                   ("--vs-lammps", getattr(args, "vs_lammps", False)),
                                   ("--sweep", getattr(args, "sweep", False)),
                                   (f"--numbering {getattr(args, 'numbering', None)}", getattr(args, "numbering", None)),
                                   (f"--sizes {','.join(map(str, getattr(args, 'sizes', None) or ()))}",
                                    getattr(args, "sizes", None)),
                                   (f"--steps {getattr(args, 'steps', None)}", getattr(args, "steps", None)),
                                   (f"--pairs {getattr(args, 'pairs', None)}", getattr(args, "pairs", None)),
                                   (f"--refdem-scheme {getattr(args, 'refdem_scheme', None)}",
                                    getattr(args, "refdem_scheme", None)),
                                   (f"--engine {args.engine}", args.engine != "reference"))
             if on]
    return " ".join(["refdem bench", name, *flags])


def run_bench(args, func, name) -> int:
    """Run one benchmark (``func``: its function, or its ``"module:function"``); write ``--json``; exit
    status 1 if a pass/fail criterion failed, else 0."""
    from refdem.engine.simulate import engine_name

    from .provenance import machine
    from .report import json_default, pyplot
    from .timing import cpu

    if isinstance(func, str):
        func = benchmark_function(func)

    args.engine = engine_name(args.engine)  # before the work: an InputError without numba
    if getattr(args, "plot", None):
        pyplot()  # fail before the work, not after it
    t0, w0 = cpu(), time.perf_counter()
    results = func(args)
    results = dict(results, bench=name, quick=bool(args.quick), engine=args.engine, command=command_line(args, name),
                   machine=machine(), cpu_seconds=cpu() - t0, wall_seconds=time.perf_counter() - w0)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1, default=json_default))
    failed = results.get("passed") is False
    return 1 if failed else 0
