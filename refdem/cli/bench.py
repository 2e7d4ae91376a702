"""``refdem bench accuracy | stability | throughput``: the benchmarks of the ``bench`` package.

The benchmark code is not part of the library: it is the package ``bench`` (installed with
refdem from its repository, docs/bench.md). This module only hands the subcommand to
:func:`bench.cli.register`; without the package, ``refdem bench`` is a one-line error.
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

from refdem.errors import InputError


def benchmark_package_found() -> bool:
    """Whether ``import bench`` finds a package with a ``cli`` module (not, say, a script
    ``bench.py`` in the folder of ``python -m refdem``; nothing is imported to find out)."""
    spec = importlib.util.find_spec("bench")
    locations = spec.submodule_search_locations if spec is not None else None
    return bool(locations) and any((Path(folder) / "cli.py").is_file() for folder in locations)


def register(subparsers):
    """Add ``bench`` to the ``refdem`` parser (the benchmark package's own parser)."""
    if benchmark_package_found():
        from bench import cli

        cli.register(subparsers)
        return
    p = subparsers.add_parser("bench", help="benchmarks (needs the bench package of the refdem repository)")
    p.add_argument("arguments", nargs=argparse.REMAINDER)
    p.set_defaults(func=missing_benchmarks)


def missing_benchmarks(args):
    raise InputError("refdem bench needs the benchmark package 'bench', which is not installed "
                     "(install refdem from its repository: pip install -e .)")
