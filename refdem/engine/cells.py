r"""Candidate pairs by a compiled cell list: the compiled engine's pair search (numba).

:meth:`refdem.engine.boundary.Box.pairs_within` finds the pairs closer than a cutoff with
scipy's cKDTree; :func:`pairs_within` finds the same pairs with a cell list in numba, so that
the compiled engine needs neither scipy.spatial at start-up nor Python work per pair. Only
the candidate search differs: :meth:`refdem.engine.neighbours.VerletList.build` keeps, of the
pairs found, exactly those with :math:`|\mathbf x_j - \mathbf x_i| < R_i + R_j + s` by its own
displacement, so both searches give the same candidate list whenever each returns every pair
closer than the cutoff. To make sure of that here, the cutoff is widened by a relative
:data:`WIDEN` (a pair a few ulps beyond it is a candidate too, and the exact test drops it).

The cell list: cells of side :math:`\ge r_c` on the box (periodic axes) or on the extent of the
points (open axes), at most about 4 cells per point; the points are sorted into cells by a
counting sort; each point is compared with the points of larger index in the distinct cells
among its cell's 3 x 3 neighbourhood (wrapped along periodic axes), at the minimum image.
Lees-Edwards images enter as the reference does it: the points within :math:`r_c` of the top
are added again one period down and shifted back by the image offset, the search is then
periodic in x and open in y, and each pair of owners is kept once.
"""

from __future__ import annotations

import numpy as np

from .boundary import owner_pairs
from .neighbours import cell_grid, most_cells

from .compiled import _kernel as _jit  # numba is required to call the search, not to import it

#: relative widening of the cutoff (the exact test of the Verlet list decides)
WIDEN = 1e-9


@_jit
def _grid(coordinate, cutoff, length, periodic, cells_max):
    """:func:`refdem.engine.neighbours.cell_grid` on the extent of ``coordinate``."""
    low = high = coordinate[0]
    for value in coordinate:  # a loop, not .min()/.max(): less for numba to compile
        low, high = min(low, value), max(high, value)
    return cell_grid(low, high, cutoff, length, periodic, cells_max)


@_jit
def _cell_index(value, origin, side, count):
    k = int((value - origin) // side)
    return min(max(k, 0), count - 1)


@_jit
def _neighbour_cells(c, count, periodic, out):
    """The distinct cells among c - 1, c, c + 1 (wrapped when periodic, clipped when open) into
    ``out``; returns how many."""
    n = 0
    for step in (-1, 0, 1):
        k = c + step
        if periodic:
            k %= count
        elif k < 0 or k >= count:
            continue
        seen = False
        for m in range(n):
            if out[m] == k:
                seen = True
        if not seen:
            out[n] = k
            n += 1
    return n


@_jit
def _cell_pairs(x, y, cutoff, length_x, length_y, periodic_x, periodic_y):
    """(i, j) int64 arrays, i < j, of the points closer than ``cutoff`` at the minimum image
    along periodic axes (unsorted)."""
    n = x.shape[0]
    cells_max = most_cells(n)
    ox, sx, nx = _grid(x, cutoff, length_x, periodic_x, cells_max)
    oy, sy, ny = _grid(y, cutoff, length_y, periodic_y, cells_max)
    cell = np.empty(n, np.int64)
    start = np.zeros(nx * ny + 1, np.int64)
    for p in range(n):
        c = _cell_index(x[p], ox, sx, nx) * ny + _cell_index(y[p], oy, sy, ny)
        cell[p] = c
        start[c + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    fill = np.empty(nx * ny, np.int64)
    for c in range(nx * ny):
        fill[c] = start[c]
    members = np.empty(n, np.int64)
    for p in range(n):  # points of a cell in increasing index
        members[fill[cell[p]]] = p
        fill[cell[p]] += 1
    cut_sq = cutoff * cutoff
    capacity = 8 * n + 16
    pair_i = np.empty(capacity, np.int64)
    pair_j = np.empty(capacity, np.int64)
    found = 0
    near_x = np.empty(3, np.int64)
    near_y = np.empty(3, np.int64)
    for cx in range(nx):
        kx = _neighbour_cells(cx, nx, periodic_x, near_x)
        for cy in range(ny):
            ky = _neighbour_cells(cy, ny, periodic_y, near_y)
            own = cx * ny + cy
            for a in range(start[own], start[own + 1]):
                i = members[a]
                for u in range(kx):
                    for v in range(ky):
                        other = near_x[u] * ny + near_y[v]
                        for b in range(start[other], start[other + 1]):
                            j = members[b]
                            if j <= i:
                                continue
                            d_x = x[j] - x[i]
                            d_y = y[j] - y[i]
                            if periodic_x:
                                d_x -= length_x * np.rint(d_x / length_x)
                            if periodic_y:
                                d_y -= length_y * np.rint(d_y / length_y)
                            if d_x * d_x + d_y * d_y <= cut_sq:
                                if found == capacity:
                                    capacity *= 2
                                    wider_i = np.empty(capacity, np.int64)
                                    wider_j = np.empty(capacity, np.int64)
                                    for m in range(found):  # element by element: slice copies
                                        wider_i[m] = pair_i[m]  # compile numba's shape checks (seconds)
                                        wider_j[m] = pair_j[m]
                                    pair_i, pair_j = wider_i, wider_j
                                pair_i[found] = i
                                pair_j[found] = j
                                found += 1
    return pair_i[:found], pair_j[:found]


def pairs_within(box, position, cutoff: float, time: float = 0.0):
    """Pairs (K, 2) int64 of rows closer than ``cutoff`` through the images of ``box`` (a
    :class:`~refdem.engine.boundary.Box` or :class:`~refdem.engine.boundary.LeesEdwardsBox`),
    each once with i < j, in no particular order; a superset by at most the pairs within
    :data:`WIDEN` of the cutoff (see the module text)."""
    position = np.ascontiguousarray(position, dtype=float)
    n = len(position)
    if n < 2:
        return np.zeros((0, 2), np.int64)
    reach = float(cutoff) * (1.0 + WIDEN)
    length_x, length_y = (float(v) for v in box.size)
    periodic_x, periodic_y = (bool(p) for p in box.periodic)
    if not box.lees_edwards:
        i, j = _cell_pairs(position[:, 0].copy(), position[:, 1].copy(), reach, length_x, length_y,
                           periodic_x, periodic_y)
        return np.column_stack([i, j])
    # Lees-Edwards: the images of the points near the top, one period down, shifted back
    points, owner = box.with_images_below(position, reach, time)
    a, b = _cell_pairs(points[:, 0].copy(), points[:, 1].copy(), reach, length_x, length_y, True, False)
    return owner_pairs(a, b, owner, n)
