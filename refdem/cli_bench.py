"""``refdem bench accuracy | stability | throughput``: the benchmarks of the ``bench`` package.

The benchmark code is not part of the library: it is the package ``bench`` (installed with
refdem from its repository, docs/bench.md). This module only hands the subcommand to
:func:`bench.cli.register`; without the package, ``refdem bench`` is a one-line error.
"""

from __future__ import annotations

import argparse
import importlib.util

from .errors import InputError


def register(subparsers):
    """Add ``bench`` to the ``refdem`` parser (the benchmark package's own parser)."""
    if importlib.util.find_spec("bench") is not None:
        from bench import cli

        cli.register(subparsers)
        return
    p = subparsers.add_parser("bench", help="benchmarks (needs the bench package of the refdem repository)")
    p.add_argument("arguments", nargs=argparse.REMAINDER)
    p.set_defaults(func=missing_benchmarks)


def missing_benchmarks(args):
    raise InputError("refdem bench needs the benchmark package 'bench', which is not installed "
                     "(install refdem from its repository: pip install -e .)")
