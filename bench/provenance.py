"""Where a benchmark number comes from: the machine, the Python stack, the refdem commit.

Timings depend on the machine and on what else runs on it (``load_average``), every number
on the code that measured it (``git``: the commit of the working tree and whether ``refdem/``
had uncommitted changes). Every JSON the benchmarks write keeps :func:`machine` as
``"machine"``.
"""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

import numpy as np

#: the repository the benchmark package sits in (the git commands run there)
REPOSITORY = Path(__file__).resolve().parents[1]


def git_state() -> dict:
    """``{"commit": short hash or None, "refdem_modified": bool or None}`` of the repository
    (None when git or the repository is not there, e.g. an installed copy)."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPOSITORY, capture_output=True,
                              text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "refdem"], cwd=REPOSITORY, capture_output=True,
                               text=True).stdout.strip()
    except OSError:
        return {"commit": None, "refdem_modified": None}
    return {"commit": head or None, "refdem_modified": bool(dirty) if head else None}


def machine() -> dict:
    """The machine and software of this run: git state, Python and numpy versions, platform,
    processor, CPU count and the load average (1, 5, 15 min) when the run started."""
    return {"git": git_state(), "python": platform.python_version(), "numpy": np.__version__,
            "platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(), "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None}
