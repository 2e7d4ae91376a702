"""How the benchmarks report: Markdown tables on stdout, progress on stderr, JSON values,
figures (matplotlib, optional), and the log-log slopes (orders, cost exponents) of a series."""

from __future__ import annotations

import sys

import numpy as np

from refdem.errors import InputError


def markdown_table(header, rows) -> str:
    """A Markdown table (every column right-aligned) of ``rows`` under ``header``."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---:" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def progress_bar(total, particles, label):
    """refdem's progress bar (stderr) for ``total`` steps of ``particles`` particles."""
    from refdem.io.progress import ProgressBar

    return ProgressBar(total, particles, label=f"refdem bench {label}")


def log(message):
    """One line on stderr (stdout keeps the tables)."""
    print(message, file=sys.stderr, flush=True)


def fit_slope(x, y) -> float:
    """Least-squares slope of log y against log x (NaN with fewer than two usable points)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = (x > 0) & (y > 0) & np.isfinite(y)
    if np.count_nonzero(keep) < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[keep]), np.log(y[keep]), 1)[0])


def pyplot():
    """matplotlib.pyplot on the Agg backend; an InputError (one line) without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("--plot needs matplotlib, which is not installed (pip install matplotlib, or "
                         "pip install -e '.[plot]')") from None
    return plt


def json_default(value):
    """``json.dumps(default=...)``: numpy arrays as lists, numpy scalars as Python numbers, else str."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    return str(value)


def _same(a, b):
    if a is None or b is None:
        return a is None and b is None
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, tuple):
        return isinstance(b, tuple) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if hasattr(a, "__dataclass_fields__"):
        return type(a) is type(b) and all(_same(v, getattr(b, k)) for k, v in vars(a).items())
    return a == b


def identical(a, b):
    """Whether two simulations hold the same bits: state, forces, contact table (every field,
    the sub-step events included) and the arrays of the pair cache (the check of every benchmark
    that times two ways of computing the same run)."""
    for name in ("position", "velocity", "omega", "force", "torque", "dissipated"):
        if not _same(getattr(a.state, name), getattr(b.state, name)):
            return False
    if not _same(a.contacts, b.contacts):
        return False
    # not the private values a cache computes on demand (PairCache.reach_sq: the reference's pass
    # asks for it, the compiled engine does not)
    return all(_same(value, getattr(b.cache, name)) for name, value in vars(a.cache).items()
               if isinstance(value, np.ndarray) and not name.startswith("_"))
