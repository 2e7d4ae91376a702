r"""Static slab decomposition along x and ownership.

The box is cut along x (the periodic flow direction of both the wall shear cell and the
Lees-Edwards box) into K slabs :math:`[c_k, c_{k+1})`, :math:`c_0 = 0`,
:math:`c_K = L_x`. The inner cut points are chosen once, at the start of a run (and again at
a restart), as the x quantiles of all particles, so that every slab starts with the same
number of particles (wall disks included: they are particles like any other). The cuts
then stay fixed for the run.

Ownership is decided at neighbour-list rebuilds only: a particle belongs to the slab that
contains its x at the rebuild. Between rebuilds it stays with its owner even if it drifts
(or jumps under Lees-Edwards) out of the slab; the ghosts chosen at the rebuild cover it.
"""

from __future__ import annotations

import numpy as np


def slab_cuts(x, n_slabs: int, length_x: float) -> np.ndarray:
    """Cut points (K + 1,) with equal particle counts per slab (x quantiles of ``x``)."""
    x = np.sort(np.asarray(x, dtype=float))
    n = len(x)
    cuts = [0.0]
    for k in range(1, n_slabs):
        a = x[min(n - 1, (k * n) // n_slabs - 1)] if n else 0.0
        b = x[min(n - 1, (k * n) // n_slabs)] if n else 0.0
        cuts.append(0.5 * (a + b))
    cuts.append(float(length_x))
    return np.maximum.accumulate(np.array(cuts, dtype=float))


def slab_of(x, cuts) -> np.ndarray:
    """Slab index (N,) of each x (x in [0, L_x); values outside are clipped to the end slabs)."""
    return np.clip(np.searchsorted(cuts[1:-1], x, side="right"), 0, len(cuts) - 2).astype(np.int64)


def interval_distance(x, low, high, length_x=None):
    """Distance along x from points ``x`` to the interval [low, high] (periodic with ``length_x``)."""
    x = np.asarray(x, dtype=float)

    def plain(z):
        return np.maximum(np.maximum(low - z, z - high), 0.0)

    if length_x is None:
        return plain(x)
    return np.minimum(plain(x), np.minimum(plain(x - length_x), plain(x + length_x)))


def ghost_mask(box, position, time, low, high, cutoff):
    """Particles (rows of ``position``) within ``cutoff`` along x of [low, high], through images.

    A pair closer than the cutoff is closer than the cutoff along x after the minimum image;
    the box lists the x coordinates under which each particle is seen through its images
    (:meth:`refdem.engine.boundary.Box.ghost_images`: the particle itself, and under Lees-Edwards
    the copies near the sheared boundary), and every one of them is tested.
    """
    period = box.size[0] if box.periodic[0] else None
    near = np.zeros(len(position), dtype=bool)
    for rows, x in box.ghost_images(position, time, cutoff):
        close = interval_distance(x, low, high, period) < cutoff
        near |= close if rows is None else rows & close
    return near
