"""Order-independent global reductions (the same bits on any number of ranks).

Nothing that feeds the dynamics or the output is an ``MPI_Allreduce`` of partial float
sums: the partial sums would depend on how the particles are split. Instead

* sums gather every term and add them exactly rounded, to :func:`math.fsum`'s float
  (:func:`refdem.engine.observe.exact_sum`: the compiled engine's implementation once it is
  loaded), so the result does not depend on the order of the terms, nor on the number of ranks;
* decisions use a maximum (order-free) or a logical or.
"""

from __future__ import annotations

import numpy as np

from refdem.engine.observe import exact_sum


def exact_total(comm, terms) -> float:
    """``math.fsum``'s float of the terms of every rank (``terms``: this rank's array or list of floats)."""
    local = np.asarray(terms, dtype=float).ravel()
    if comm.size == 1:
        return exact_sum(local)
    gathered = comm.allgather(local)
    return exact_sum(np.concatenate(gathered))


def global_max(comm, values):
    """Element-wise maximum over ranks of a small float array (order-free)."""
    from mpi4py import MPI

    local = np.ascontiguousarray(values, dtype=float)
    if comm.size == 1:
        return local.copy()
    out = np.empty_like(local)
    wait(comm.Iallreduce(local, out, op=MPI.MAX))
    return out


def wait(*requests):
    """Wait for MPI requests, yielding the CPU between tests.

    MPICH busy-polls in ``Wait``: on a machine shared with other processes (or with more
    ranks than cores) the spinning rank takes CPU time from the partner it waits for.
    """
    import os

    from mpi4py import MPI

    requests = list(requests)
    while not MPI.Request.Testall(requests):
        os.sched_yield()


def any_rank(comm, flag: bool) -> bool:
    """True if ``flag`` is true on some rank."""
    if comm.size == 1:
        return bool(flag)
    return bool(comm.allreduce(bool(flag), op=_lor()))


def _lor():
    from mpi4py import MPI

    return MPI.LOR
