r"""Verlet neighbour list (candidate pairs from scipy's cKDTree, or a compiled cell list).

Candidate pairs are all pairs with :math:`|\mathbf{x}_j - \mathbf{x}_i| < R_i + R_j + s`
(skin :math:`s`), stored as two index arrays sorted by (i, j) with i < j, whatever search
found them (``search``: the box's :meth:`~refdem.engine.boundary.Box.pairs_within` or the
compiled engine's :func:`refdem.engine.cells.pairs_within`). The list is
rebuilt only when the largest displacement since the last build exceeds :math:`s/2`:
then no pair can have come into contact unseen (two particles approach by at most
:math:`s`). The box finds the pairs through its images (:meth:`refdem.engine.boundary.Box.pairs_within`)
and says how much of the skin its images use up (:meth:`refdem.engine.boundary.Box.skin_slide`).
"""

from __future__ import annotations

import math

import numpy as np

from .kernels import jitable, squared_length


def pair_key(i, j, n):
    """Integer key of pair (i, j), i < j, that sorts like (i, j): i * n + j."""
    return i.astype(np.int64) * np.int64(n) + j


def unique_pair_keys(i, j, n):
    """The :func:`pair_key` of the pairs (i, j), each once, sorted: ``np.unique``'s values, by a sort
    and a comparison of neighbours (numpy's ``unique`` hashes the keys first: about 15 times slower
    for 8 x 10^5 keys)."""
    key = np.sort(pair_key(i, j, n))
    first = np.ones(len(key), dtype=bool)
    first[1:] = key[1:] != key[:-1]
    return key[first]


def all_pairs_within(box, position, radius, skin, time=0.0):
    """Brute force: every pair (i < j) with distance < R_i + R_j + skin, sorted (tests only; O(N^2))."""
    n = len(radius)
    i, j = np.triu_indices(n, 1)
    d, _ = box.displacement(position[i], position[j], time)
    reach = radius[i] + radius[j] + skin
    keep = np.einsum("ij,ij->i", d, d) < reach * reach
    return i[keep].astype(np.int64), j[keep].astype(np.int64)


@jitable
def cell_grid(low, high, cutoff, length, periodic, cells_max):
    """(origin, cell side, number of cells) of a cell list along one axis: cells on [0, L) when
    the axis is periodic, else on [low, high] (the points' extent); at least one cell, sides
    >= ``cutoff``, at most ``cells_max`` cells (both cell lists: :func:`pairs_closer_than` and
    :func:`refdem.engine.cells.pairs_within`)."""
    if periodic:
        origin, extent = 0.0, length
    else:
        origin, extent = low, high - low
    count = int(extent // cutoff) if cutoff > 0.0 else 1
    count = max(1, min(count, cells_max))
    return origin, max(extent / count, cutoff), count


@jitable
def most_cells(n):
    """The most cells of a cell list of ``n`` points along one axis (about 4 cells per point)."""
    return max(1, int(math.sqrt(4.0 * n + 16.0)))


def _cells_along(coordinate, cutoff, length, periodic):
    """(cell index (N,) int64, number of cells) along one axis (:func:`cell_grid`)."""
    origin, side, count = cell_grid(float(coordinate.min()), float(coordinate.max()), cutoff, length, periodic,
                                    most_cells(len(coordinate)))
    return np.clip(((coordinate - origin) // side).astype(np.int64), 0, count - 1), count


def pairs_closer_than(box, position, cutoff):
    """Every pair (i < j) of rows closer than ``cutoff`` at the minimum image of ``box`` (images
    that stand still), sorted by (i, j): (i, j) int64 arrays. numpy only, no tree.

    A cell list in whole-array operations: the points are sorted into cells of side >= the
    cutoff, and each point is compared with the points of the 3 x 3 cells around its own (wrapped
    along periodic axes); with fewer than 3 cells along an axis some neighbour cells coincide,
    and the pairs found twice are dropped. The scene's overlap check uses it, so that reading
    a scene imports neither scipy.spatial nor numba (the engines' pair searches:
    :meth:`~refdem.engine.boundary.Box.pairs_within`, :func:`refdem.engine.cells.pairs_within`).
    """
    position = np.asarray(position, dtype=float)
    n = len(position)
    if n < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    (length_x, length_y), (periodic_x, periodic_y) = box.size, box.periodic
    cell_x, count_x = _cells_along(position[:, 0], cutoff, length_x, periodic_x)
    cell_y, count_y = _cells_along(position[:, 1], cutoff, length_y, periodic_y)
    cell = cell_x * count_y + cell_y
    order = np.argsort(cell, kind="stable")
    first = np.searchsorted(cell[order], np.arange(count_x * count_y + 1))
    found_i, found_j = [], []
    for step_x in (-1, 0, 1):
        for step_y in (-1, 0, 1):
            other_x, other_y = cell_x + step_x, cell_y + step_y
            inside = np.ones(n, dtype=bool)
            if periodic_x:
                other_x %= count_x
            else:
                inside &= (other_x >= 0) & (other_x < count_x)
            if periodic_y:
                other_y %= count_y
            else:
                inside &= (other_y >= 0) & (other_y < count_y)
            rows = np.nonzero(inside)[0]
            other = other_x[rows] * count_y + other_y[rows]
            start, count = first[other], first[other + 1] - first[other]
            i = np.repeat(rows, count)
            offset = np.arange(len(i)) - np.repeat(np.cumsum(count) - count, count)
            j = order[np.repeat(start, count) + offset]
            keep = i < j
            found_i.append(i[keep])
            found_j.append(j[keep])
    i, j = np.concatenate(found_i), np.concatenate(found_j)
    key = unique_pair_keys(i, j, n)
    i, j = key // n, key % n
    d, _ = box.displacement(position[i], position[j])
    near = np.einsum("ij,ij->i", d, d) < cutoff * cutoff
    return i[near], j[near]


#: width of one layer of :func:`layer_numbering`, in largest diameters
LAYER_WIDTH = 3.0


def layer_numbering(position, diameter, width=LAYER_WIDTH) -> np.ndarray:
    r"""The order that numbers disks layer by layer across the flow: a permutation (N,) int64.

    The disks are cut into layers of height :math:`w = ` ``width`` :math:`\times \max d` across
    the flow (:math:`\lfloor y / w \rfloor`) and numbered along the flow (by x) within a
    layer, the lowest layer first: ``position[order]`` is the renumbered packing.

    Why: the engine's loops visit the contacts in id order, so the data of the two disks of a
    contact are close in memory when neighbours have close ids. In this order a disk's
    partners are in its own layer or the next one, at most about two layers' populations
    away, whatever the size of the system. A space-filling curve (Morton, Hilbert) is
    local in both directions, but shear along x tears it apart; layers across the flow are
    only sheared along themselves, so the order keeps its locality in a sheared run
    (docs/performance.md, "Numbering along the flow").
    """
    position = np.asarray(position, dtype=float)
    if len(position) == 0:
        return np.zeros(0, dtype=np.int64)
    layer = np.floor(position[:, 1] / (width * float(np.max(diameter))))
    return np.lexsort((position[:, 0], layer)).astype(np.int64)


@jitable
def skin_excess(d_sq, half_skin, grown, slide):
    r""":math:`\sqrt{d^2} - (s/2 - \Delta R - \mathrm{slide})`, or infinity where that limit is not positive
    (:meth:`VerletList.excess`; ``grown`` is 0 for disks that do not grow)."""
    limit = half_skin - grown - slide
    if limit <= 0:
        return math.inf
    return math.sqrt(d_sq) - limit


class VerletList:
    """Candidate contact pairs with a skin, rebuilt on demand.

    Attributes after :meth:`build`: ``pair_i``, ``pair_j`` (M,) int64 sorted by (i, j);
    ``builds`` counts rebuilds. ``search(box, position, cutoff, time)``: the pairs (K, 2) closer
    than ``cutoff`` (at least those; any order); None: ``box.pairs_within``.
    """

    def __init__(self, box, radius, skin, glued=None, search=None):
        if skin <= 0:
            raise ValueError("skin must be positive")
        self.box = box
        #: particles glued to walls: pairs of two glued particles are never candidates
        self.glued = None if glued is None or not np.any(glued) else np.asarray(glued, dtype=bool)
        self.radius = np.asarray(radius, dtype=float)
        self.skin = float(skin)
        self.builds = 0
        self.search = search
        #: the positions of the last build, one contiguous array per component (None before the first)
        self.reference_x = self.reference_y = None
        self.pair_i = self.pair_j = None

    def needs_rebuild(self, position, time=0.0, radius=None, maximum=None, displacement=None) -> bool:
        """True when some particle moved more than skin/2 since the last build (see :meth:`excess`)."""
        return self.excess(position, time, radius, maximum, displacement) > 0.0

    def largest_squared_displacement(self, position, time=0.0) -> float:
        r""":math:`\max_i |\Delta \mathbf{x}_i|^2` since the build, through the box's images (0.0 for no rows)."""
        d_x = position[:, 0] - self.reference_x
        d_y = position[:, 1] - self.reference_y
        self.box.minimum_image(d_x, d_y, time)
        return float(np.max(squared_length(d_x, d_y), initial=0.0))

    def excess(self, position, time=0.0, radius=None, maximum=None, displacement=None) -> float:
        r"""How far the largest displacement since the build is beyond what the skin allows (> 0: rebuild).

        The list stays complete while any two particles approached by less than the skin
        :math:`s`: each moved less than :math:`s/2`. Growing disks (``radius`` larger than at
        the build) use up the skin too, and so do the box's images
        (:meth:`refdem.engine.boundary.Box.skin_slide`):

        .. math::  \max_i |\Delta \mathbf{x}_i| - \bigl(s/2 - \max_i \Delta R_i - \mathrm{slide}\bigr)

        The test is on particles' own displacements, so ``maximum`` (the element-wise maximum
        over all ranks of a small array, :meth:`refdem.engine.decomposition.SerialDecomposition.maximum`;
        None: this process holds every particle) decides a rebuild for all of them at once.
        ``displacement(nlist, position, time)`` computes the largest squared displacement (None:
        :meth:`largest_squared_displacement`; the compiled engine passes its loop, the same bits).
        """
        if self.reference_x is None:
            return np.inf
        d_sq = (displacement or VerletList.largest_squared_displacement)(self, position, time)
        growing = radius is not None and radius is not self.radius
        grown = float(np.max(radius - self.radius, initial=0.0)) if growing else 0.0
        if maximum is not None:
            d_sq, grown = maximum([d_sq, grown]).tolist()
        return skin_excess(d_sq, 0.5 * self.skin, grown, self.box.skin_slide(time - self.reference_time))

    def build(self, position, time=0.0, radius=None):
        """Rebuild the candidate list from ``position`` (N, 2) (and the current ``radius``, if disks grow)."""
        if radius is not None:
            self.radius = np.array(radius, dtype=float)
        n = len(self.radius)
        cutoff = 2.0 * float(self.radius.max(initial=0.0)) + self.skin
        if self.search is None:
            pairs = self.box.pairs_within(position, cutoff, time)
        else:
            pairs = self.search(self.box, position, cutoff, time)
        i, j = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
        d, _ = self.box.displacement(position[i], position[j], time)
        reach = self.radius[i] + self.radius[j] + self.skin
        keep = np.einsum("ij,ij->i", d, d) < reach * reach
        if self.glued is not None:
            keep &= ~(self.glued[i] & self.glued[j])
        i, j = i[keep], j[keep]
        order = np.argsort(pair_key(i, j, n), kind="stable")
        self.pair_i, self.pair_j = i[order], j[order]
        self.reference_x = position[:, 0].copy()
        self.reference_y = position[:, 1].copy()
        self.reference_time = time
        self.builds += 1
        return self.pair_i, self.pair_j


def contacts_from_disks(positions, radii, box=None, shear_offset: float = 0.0):
    """Geometric contacts of a disk frame: pairs with overlap ``r_i + r_j - |x_ij| > 0``.

    Parameters
    ----------
    positions : array_like (N, 2)
        Disk centres (length units).
    radii : array_like (N,)
        Disk radii.
    box : (Lx, Ly), optional
        Periodic cell (positions are wrapped into it). Without ``box``: open space.
    shear_offset : float
        Lees-Edwards shift: the image of the cell above (y + Ly) is displaced along x by
        ``+shear_offset`` (length units). 0 gives a plain doubly periodic cell.

    Returns
    -------
    i, j : ndarray (M,) int64 with ``i < j``, sorted;  overlap : ndarray (M,) float
        Feed them to :func:`refdem.analysis.network.contact_graph`.
    """
    from scipy.spatial import cKDTree

    from refdem.engine.boundary import Box
    from refdem.errors import InputError

    x = np.asarray(positions, dtype=float)
    r = np.asarray(radii, dtype=float)
    if x.ndim != 2 or x.shape[1] != 2 or r.shape != (x.shape[0],):
        raise InputError(f"positions must be (N, 2) and radii (N,), got {x.shape} and {r.shape}")
    n = x.shape[0]
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    cutoff = 2.0 * float(r.max())
    if box is None:
        points, ids = x, np.arange(n)
    else:
        lx, ly = (float(v) for v in box)
        if cutoff >= 0.5 * min(lx, ly):
            raise InputError(f"box {box} is too small for disks of diameter {cutoff}")
        points, ids = Box((lx, ly), (True, True)).image_copies(x, cutoff, shear_offset)
    pairs = cKDTree(points).query_pairs(cutoff, output_type="ndarray")
    pairs = pairs[pairs[:, 0] < n]          # at least one end in the cell itself
    a, b = ids[pairs[:, 0]], ids[pairs[:, 1]]
    d = points[pairs[:, 1]] - points[pairs[:, 0]]
    overlap = r[a] + r[b] - np.sqrt(np.einsum("ij,ij->i", d, d))
    keep = (overlap > 0.0) & (a != b)
    i = np.minimum(a[keep], b[keep]).astype(np.int64)
    j = np.maximum(a[keep], b[keep]).astype(np.int64)
    key, first = np.unique(i * np.int64(n) + j, return_index=True)
    return key // n, key % n, overlap[keep][first]
