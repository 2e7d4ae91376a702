"""Contact networks of one frame: particles are nodes, contacts are edges.

A frame's contacts arrive as a COO table of global particle ids ``(i, j)`` (in refdem the
global id is the row index, ``0 <= i, j < n_particles``). :func:`contact_graph` validates
that table once and returns a frozen :class:`ContactGraph` holding

* ``i, j`` (M,) int64 -- the edge list in canonical order: ``i < j``, sorted by ``(i, j)``;
* ``adjacency`` -- the symmetric ``scipy.sparse.csr_array`` (N, N) of dtype int8 (1 for a
  contact), with sorted column indices, so row ``k`` lists the neighbours of particle ``k``;
* ``degree`` (N,) int64 -- the coordination number z of every particle (wall contacts count).

Graph work (components, k-cores) goes through ``scipy.sparse.csgraph`` or vectorised numpy
over the CSR arrays; nothing here loops over particles in Python.

Other helpers: :func:`z_iso_for` (isostatic coordination), :func:`broken_contacts` (pairs
present in one frame and absent in the next), :func:`subset_components` (connected components of a node
subset through the graph's contacts) and :func:`remove_contacts`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from refdem.errors import InputError

__all__ = [
    "ContactGraph",
    "contact_graph",
    "z_iso_for",
    "broken_contacts",
    "subset_components",
    "remove_contacts",
    "csr_gather",
]


@dataclass(frozen=True)
class ContactGraph:
    """The contact network of one frame (build it with :func:`contact_graph`).

    Attributes
    ----------
    n_particles : int
        Number of nodes N (every particle of the frame, with or without contacts).
    i, j : ndarray (M,) int64
        Contacts in canonical order: ``i < j``, lexicographically sorted.
    adjacency : scipy.sparse.csr_array (N, N) int8
        Symmetric, one stored entry (value 1) per contact and direction, sorted indices.
    degree : ndarray (N,) int64
        Coordination number z of each particle (number of contacts, walls included).
    """

    n_particles: int
    i: np.ndarray
    j: np.ndarray
    adjacency: sp.csr_array
    degree: np.ndarray

    @property
    def n_contacts(self) -> int:
        """Number of contacts M (each counted once)."""
        return int(self.i.size)

    @property
    def indptr(self) -> np.ndarray:
        """CSR row pointer (N + 1,): neighbours of k are ``indices[indptr[k]:indptr[k+1]]``."""
        return self.adjacency.indptr

    @property
    def indices(self) -> np.ndarray:
        """CSR column indices (2M,), sorted within each row."""
        return self.adjacency.indices

    def neighbours(self, k: int) -> np.ndarray:
        """Sorted ids of the particles in contact with particle ``k``."""
        return self.indices[self.indptr[k]:self.indptr[k + 1]]

    @property
    def mean_coordination(self) -> float:
        """Mean z over all particles, 2M / N (0 for an empty frame)."""
        return 2.0 * self.n_contacts / self.n_particles if self.n_particles else 0.0


def _as_index_array(name: str, values) -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim != 1:
        raise InputError(f"{name} must be a 1-D array of particle ids, got shape {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if np.issubdtype(arr.dtype, np.floating) and np.all(arr == np.round(arr)):
            arr = arr.astype(np.int64)
        else:
            raise InputError(f"{name} must hold integer particle ids, got dtype {arr.dtype}")
    return arr.astype(np.int64, copy=False)


def _canonical_keys(i: np.ndarray, j: np.ndarray, base: int) -> np.ndarray:
    lo = np.minimum(i, j)
    hi = np.maximum(i, j)
    return lo * np.int64(base) + hi


def contact_graph(n_particles: int, i, j, overlap=None, tolerance: float = 0.0) -> ContactGraph:
    """Build the contact graph of one frame.

    Parameters
    ----------
    n_particles : int
        Number of particles N; ids run over ``0 .. N-1``.
    i, j : array_like (M,) int
        The two particle ids of each candidate contact, in any order and orientation.
    overlap : array_like (M,) float, optional
        Overlap ``delta = r_i + r_j - |x_j - x_i|`` of each pair (length units). When given,
        pairs with ``overlap <= tolerance`` are not contacts and are dropped.
    tolerance : float
        See ``overlap`` (default 0: touching without overlap is no contact).

    Returns
    -------
    ContactGraph

    Raises
    ------
    InputError (a ValueError)
        Ids out of range, self contacts ``i == j``, the same unordered pair listed twice
        (``(a, b)`` and ``(b, a)`` included; checked on the whole input, before the
        overlap filter), or mismatched lengths.
    """
    n = int(n_particles)
    if n < 0:
        raise InputError(f"n_particles must be >= 0, got {n_particles}")
    i = _as_index_array("i", i)
    j = _as_index_array("j", j)
    if i.shape != j.shape:
        raise InputError(f"i and j must have the same length, got {i.size} and {j.size}")
    if i.size:
        lo = min(int(i.min()), int(j.min()))
        hi = max(int(i.max()), int(j.max()))
        if lo < 0 or hi >= n:
            raise InputError(f"particle ids must lie in 0..{n - 1}, got range {lo}..{hi}")
    self_edges = np.flatnonzero(i == j)
    if self_edges.size:
        k = int(self_edges[0])
        raise InputError(f"self contact at entry {k}: particle {int(i[k])} with itself")
    keys = _canonical_keys(i, j, max(n, 1))
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    dup = np.flatnonzero(sorted_keys[1:] == sorted_keys[:-1])
    if dup.size:
        key = int(sorted_keys[dup[0]])
        raise InputError(f"duplicate contact between particles {key // n} and {key % n}")
    if overlap is not None:
        overlap = np.asarray(overlap, dtype=float)
        if overlap.shape != i.shape:
            raise InputError(
                f"overlap must have one value per pair ({i.size}), got shape {overlap.shape}")
        keep = overlap[order] > tolerance
        sorted_keys = sorted_keys[keep]
    ci = sorted_keys // max(n, 1)
    cj = sorted_keys % max(n, 1)
    return _graph_from_canonical(n, ci, cj)


def _graph_from_canonical(n: int, ci: np.ndarray, cj: np.ndarray) -> ContactGraph:
    """Graph from a validated, canonical (i < j, sorted, unique) edge list."""
    rows = np.concatenate([ci, cj])
    cols = np.concatenate([cj, ci])
    data = np.ones(rows.size, dtype=np.int8)
    adjacency = sp.csr_array((data, (rows, cols)), shape=(n, n))
    adjacency.sort_indices()
    degree = np.diff(adjacency.indptr).astype(np.int64)
    ci = np.ascontiguousarray(ci, dtype=np.int64)
    cj = np.ascontiguousarray(cj, dtype=np.int64)
    for arr in (ci, cj, degree):
        arr.flags.writeable = False
    return ContactGraph(n_particles=n, i=ci, j=cj, adjacency=adjacency, degree=degree)


def remove_contacts(graph: ContactGraph, i, j) -> ContactGraph:
    """A new graph without the contacts ``(i, j)``; every pair must be a contact of ``graph``."""
    i = _as_index_array("i", i)
    j = _as_index_array("j", j)
    if i.shape != j.shape:
        raise InputError(f"i and j must have the same length, got {i.size} and {j.size}")
    n = max(graph.n_particles, 1)
    keys = np.unique(_canonical_keys(i, j, n))
    have = graph.i * np.int64(n) + graph.j
    pos = np.searchsorted(have, keys)
    pos_c = np.minimum(pos, max(have.size - 1, 0))
    missing = (pos >= have.size) | (have[pos_c] != keys) if have.size else np.ones(keys.size, bool)
    if np.any(missing):
        key = int(keys[np.flatnonzero(missing)[0]])
        raise InputError(f"({key // n}, {key % n}) is not a contact of this graph")
    keep = np.ones(have.size, dtype=bool)
    keep[pos] = False
    return _graph_from_canonical(graph.n_particles, graph.i[keep], graph.j[keep])


def z_iso_for(dimension: int = 2, frictional: bool = True) -> int:
    """Isostatic coordination number: ``d + 1`` with friction, ``2 d`` without.

    For 2D disks: 3 (frictional, mu > 0) or 4 (frictionless).
    """
    d = int(dimension)
    if d < 1:
        raise InputError(f"dimension must be >= 1, got {dimension}")
    return d + 1 if frictional else 2 * d


def broken_contacts(i0, j0, i1, j1) -> tuple[np.ndarray, np.ndarray]:
    """Contacts present in frame t and absent in frame t+1.

    Parameters
    ----------
    i0, j0 : array_like (M0,) int
        Contacts of frame t (any orientation).
    i1, j1 : array_like (M1,) int
        Contacts of frame t+1.

    Returns
    -------
    bi, bj : ndarray (K,) int64
        The broken pairs, ``bi < bj``, sorted lexicographically, each once.
    """
    i0 = _as_index_array("i0", i0)
    j0 = _as_index_array("j0", j0)
    i1 = _as_index_array("i1", i1)
    j1 = _as_index_array("j1", j1)
    if i0.shape != j0.shape or i1.shape != j1.shape:
        raise InputError("i0/j0 and i1/j1 must have matching lengths")
    arrays = [a for a in (i0, j0, i1, j1) if a.size]
    if not arrays:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if min(int(a.min()) for a in arrays) < 0:
        raise InputError("particle ids must be >= 0")
    base = max(int(a.max()) for a in arrays) + 1
    k0 = np.unique(_canonical_keys(i0, j0, base))
    k1 = np.unique(_canonical_keys(i1, j1, base))
    gone = np.setdiff1d(k0, k1, assume_unique=True)
    return gone // base, gone % base


def subset_components(graph: ContactGraph, nodes) -> tuple[int, np.ndarray]:
    """Connected components of the node subset ``nodes`` through contacts among them.

    Parameters
    ----------
    graph : ContactGraph
    nodes : array_like (K,) int (unique ids) or (N,) bool mask

    Returns
    -------
    n_components : int
    labels : ndarray (K,) int64
        Component label of each node of ``nodes`` (in the order given; for a mask, in
        increasing id order), labels ``0 .. n_components-1`` numbered by first appearance
        in increasing particle id.
    """
    nodes = np.asarray(nodes)
    if nodes.dtype == bool:
        if nodes.shape != (graph.n_particles,):
            raise InputError(f"node mask must have shape ({graph.n_particles},), got {nodes.shape}")
        nodes = np.flatnonzero(nodes)
    nodes = _as_index_array("nodes", nodes)
    if nodes.size == 0:
        return 0, np.zeros(0, np.int64)
    order = np.argsort(nodes, kind="stable")
    sorted_nodes = nodes[order]
    if np.any(sorted_nodes[1:] == sorted_nodes[:-1]):
        raise InputError("nodes must be unique")
    sub = graph.adjacency[sorted_nodes][:, sorted_nodes]
    n_comp, lab_sorted = csgraph.connected_components(sub, directed=False)
    # renumber by first appearance (increasing particle id) so labels are deterministic
    _, first = np.unique(lab_sorted, return_index=True)
    rank = np.empty(n_comp, np.int64)
    rank[np.argsort(first)] = np.arange(n_comp)
    labels = np.empty(nodes.size, np.int64)
    labels[order] = rank[lab_sorted]
    return int(n_comp), labels


def csr_gather(indptr: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions of all CSR entries of ``rows``, concatenated, and the row slot of each.

    Returns ``(pos, owner)`` with ``pos`` (sum of row lengths,) int64 indexing the CSR
    ``indices``/``data`` and ``owner`` giving, for each, the index into ``rows``.
    """
    rows = np.asarray(rows, dtype=np.int64)
    starts = indptr[rows].astype(np.int64)
    counts = indptr[rows + 1].astype(np.int64) - starts
    total = int(counts.sum())
    owner = np.repeat(np.arange(rows.size, dtype=np.int64), counts)
    offsets = np.cumsum(counts) - counts
    pos = np.arange(total, dtype=np.int64) - np.repeat(offsets - starts, counts)
    return pos, owner
