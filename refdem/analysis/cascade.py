r"""Fragile clusters: the isostatic cascade of a contact network (seeded k-core pruning).

Definitions (docs/fragile_clusters.md has the long version)
----------------------------------------------------------
Particles are the nodes of a :class:`refdem.analysis.network.ContactGraph`, contacts its edges;
``z`` is a particle's coordination number in the frame and ``z_iso`` the isostatic one
(:func:`refdem.analysis.network.z_iso_for`: ``d + 1`` frictional, ``2 d`` frictionless).

*Hypothetical perturbation of a seed A*: A loses all of its contacts. A particle that has
lost at least one contact and now has fewer than ``z_iso`` contacts becomes unstable and
breaks all of its contacts; repeat until nothing changes. The *fragile cluster* of A is A
plus every particle that became unstable. A particle with ``z`` contacts that has lost
``L >= 1`` of them is unstable iff ``z - L < z_iso``, i.e. iff

.. math::  L \ge t = \max(1,\; z - z_{iso} + 1)

(``t`` is its *threshold*). The unstable set is the least fixed point of a monotone map, so
it does not depend on the order in which particles are processed (Farrow, Shukla, Duxbury,
arXiv:0801.3644). Fixed (wall) particles never become unstable; their contacts count toward
their neighbours' ``z``; a fixed seed has cluster size 0 and an empty cluster.

Rules (``rule=``)
-----------------
``"literal"``
    The definition above; every free particle can become unstable, under-coordinated ones
    (``z < z_iso``) included: they fail at the first lost contact (``t = 1``).
``"stable"`` (the default, :data:`DEFAULT_RULE`)
    Particles with ``z < z_iso`` in the frame (free ones) are *rattlers*. A rattler never
    becomes unstable, is never counted in a cluster and never passes the cascade on. Its
    contacts still exist: they count toward its neighbours' ``z`` (and so toward their
    thresholds), and an unstable neighbour breaking its contact with a rattler has no
    further effect. A rattler *seed* is its own cluster, size 1: it moves, but it carries
    no load, so it perturbs nobody (its contacts are not counted as broken).
``"core"``
    First prune the graph to its ``z_iso``-core: repeatedly delete free particles with
    fewer than ``z_iso`` remaining contacts (fixed particles are never deleted; the result
    does not depend on the order). Particles outside the core and their contacts are
    dropped; the cascade runs inside the core with the core coordination numbers (inside
    the core no free particle is under-coordinated, so literal and stable coincide there).
    A free seed outside the core is its own cluster, size 1.

Main entry points: :func:`fragile_cluster_sizes` (all seeds of a frame at once, fast),
:func:`fragile_cluster` (members for chosen seeds), :func:`cascade_from_broken` (the same
closure started from the contacts broken between two frames) and :func:`spanning`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from refdem.errors import InputError
from refdem.analysis.network import ContactGraph, csr_gather, remove_contacts, subset_components

__all__ = [
    "RULES",
    "DEFAULT_RULE",
    "fragile_cluster_sizes",
    "fragile_cluster",
    "cascade_from_broken",
    "BrokenCascade",
    "spanning",
    "rattlers",
    "isostatic_core",
    "thresholds",
]

RULES = ("literal", "stable", "core")
DEFAULT_RULE = "stable"

# Working memory of the batched cascade, in bytes per (particle + contact) of the frame.
_BYTES_PER_ITEM = 96
_MIN_BUDGET = 1 << 22
# Maximum number of rounds of the (optional, exactness-preserving) merging of strong nodes.
_MAX_MERGE_ROUNDS = 64
# Seeds in the first batch (batches then double while cascades are big, so that classes
# learnt from complete cascades can stop later ones early) and the smallest cascade, in
# super-nodes, that is kept as a hub. Both change the speed only, never the result.
_FIRST_BATCH = 8
_HUB_MIN_MEMBERS = 16


# ----------------------------------------------------------------------------------------
# validation and per-rule set-up
# ----------------------------------------------------------------------------------------
def _check_graph(graph) -> ContactGraph:
    if not isinstance(graph, ContactGraph):
        raise InputError(f"graph must be a refdem.analysis.network.ContactGraph, got {type(graph).__name__}")
    return graph


def _check_z_iso(z_iso) -> int:
    if isinstance(z_iso, bool) or not float(z_iso).is_integer() or int(z_iso) < 1:
        raise InputError(f"z_iso must be a positive integer, got {z_iso!r}")
    return int(z_iso)


def _check_rule(rule) -> str:
    if rule not in RULES:
        raise InputError(f"rule must be one of {', '.join(map(repr, RULES))}; got {rule!r}")
    return rule


def _fixed_mask(fixed, n: int) -> np.ndarray:
    """``fixed`` as an (N,) bool mask: None, an (N,) bool mask or an array of ids."""
    if fixed is None:
        return np.zeros(n, dtype=bool)
    arr = np.asarray(fixed)
    if arr.dtype == bool:
        if arr.shape != (n,):
            raise InputError(f"fixed mask must have shape ({n},), got {arr.shape}")
        return arr.copy()
    if arr.ndim != 1 or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
        raise InputError("fixed must be None, an (N,) bool mask or a 1-D array of particle ids")
    if arr.size and (arr.min() < 0 or arr.max() >= n):
        raise InputError(f"fixed ids must lie in 0..{n - 1}")
    mask = np.zeros(n, dtype=bool)
    mask[arr.astype(np.int64)] = True
    return mask


def _row_ids(graph: ContactGraph) -> np.ndarray:
    return np.repeat(np.arange(graph.n_particles, dtype=np.int64), graph.degree)


def isostatic_core(graph: ContactGraph, z_iso: int, fixed=None) -> np.ndarray:
    """(N,) bool mask of the ``z_iso``-core, fixed particles never pruned.

    The core is what remains after repeatedly deleting free particles with fewer than
    ``z_iso`` contacts to remaining particles (unique, order independent). Fixed
    particles are always in it.
    """
    graph = _check_graph(graph)
    k = _check_z_iso(z_iso)
    fixed = _fixed_mask(fixed, graph.n_particles)
    indptr, indices = graph.indptr, graph.indices
    alive = np.ones(graph.n_particles, dtype=bool)
    deg = graph.degree.copy()
    frontier = np.flatnonzero((deg < k) & ~fixed)
    while frontier.size:
        alive[frontier] = False
        pos, _ = csr_gather(indptr, frontier)
        nb = indices[pos]
        nb = nb[alive[nb]]
        np.subtract.at(deg, nb, 1)
        cand = np.unique(nb)
        frontier = cand[(deg[cand] < k) & ~fixed[cand]]
    return alive


def rattlers(graph: ContactGraph, z_iso: int, fixed=None) -> np.ndarray:
    """(N,) bool mask of rattlers: free particles with ``z < z_iso`` in this frame."""
    graph = _check_graph(graph)
    k = _check_z_iso(z_iso)
    return (graph.degree < k) & ~_fixed_mask(fixed, graph.n_particles)


@dataclass(frozen=True)
class _RuleState:
    """What a rule makes of a frame.

    active : (N,) bool -- can become unstable and passes the cascade on.
    threshold : (N,) int64 -- lost contacts that make an active particle unstable.
    in_play : (N,) bool -- nodes of the graph the cascade runs on (the core for "core").
    fixed : (N,) bool
    """

    active: np.ndarray
    threshold: np.ndarray
    in_play: np.ndarray
    fixed: np.ndarray


def _checked_rule_state(graph, z_iso, fixed, rule):
    """Validate the arguments of a cascade query and set up the rule: (graph, z_iso, n, fixed mask, state)."""
    graph = _check_graph(graph)
    z_iso = _check_z_iso(z_iso)
    rule = _check_rule(rule)
    n = graph.n_particles
    fixed = _fixed_mask(fixed, n)
    return graph, z_iso, n, fixed, _rule_state(graph, z_iso, fixed, rule)


def _rule_state(graph: ContactGraph, z_iso: int, fixed: np.ndarray, rule: str) -> _RuleState:
    n = graph.n_particles
    if rule == "core":
        in_play = isostatic_core(graph, z_iso, fixed)
        rows = _row_ids(graph)
        both = in_play[rows] & in_play[graph.indices]
        degree = np.bincount(rows[both], minlength=n).astype(np.int64)
        active = in_play & ~fixed
    else:
        in_play = np.ones(n, dtype=bool)
        degree = graph.degree
        active = ~fixed if rule == "literal" else ~fixed & (degree >= z_iso)
    threshold = np.maximum(1, degree - z_iso + 1).astype(np.int64)
    return _RuleState(active=active, threshold=threshold, in_play=in_play, fixed=fixed)


def thresholds(graph: ContactGraph, z_iso: int, fixed=None, rule: str = DEFAULT_RULE):
    """Per-particle ``(active, threshold)`` of a rule.

    ``active`` (N,) bool: the particle can become unstable (and then passes the cascade
    on). ``threshold`` (N,) int: number of lost contacts that makes it unstable,
    ``max(1, z - z_iso + 1)`` with ``z`` the coordination in the graph the rule uses.
    """
    graph = _check_graph(graph)
    st = _rule_state(graph, _check_z_iso(z_iso), _fixed_mask(fixed, graph.n_particles),
                     _check_rule(rule))
    return st.active, st.threshold


def _active_csr(graph: ContactGraph, active: np.ndarray):
    """CSR (indptr, indices) of the contacts whose two ends are both active."""
    rows = _row_ids(graph)
    cols = graph.indices
    keep = active[rows] & active[cols]
    indptr = np.zeros(graph.n_particles + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows[keep], minlength=graph.n_particles), out=indptr[1:])
    return indptr, cols[keep].astype(np.int64)


def _closure(indptr, indices, threshold, failed_start, hits_start=None, active=None):
    """Node-level cascade: least set closed under the rule, from a start.

    ``failed_start``: ids unstable from the beginning (they pass the cascade on; they
    must be active or have no edges in the CSR). ``hits_start`` (N,) int: contacts
    already lost; active nodes with ``hits_start >= threshold`` start unstable too.
    Edges of the CSR join active nodes only. Returns the (N,) bool mask of unstable nodes.
    """
    n = threshold.size
    failed = np.zeros(n, dtype=bool)
    hits = np.zeros(n, dtype=np.int64) if hits_start is None else hits_start.astype(np.int64)
    frontier = np.asarray(failed_start, dtype=np.int64)
    if hits_start is not None:
        extra = np.flatnonzero(active & (hits >= threshold))
        frontier = np.union1d(frontier, extra)
    failed[frontier] = True
    while frontier.size:
        pos, _ = csr_gather(indptr, frontier)
        nb = indices[pos]
        nb = nb[~failed[nb]]
        if not nb.size:
            break
        np.add.at(hits, nb, 1)
        cand = np.unique(nb)
        frontier = cand[hits[cand] >= threshold[cand]]
        failed[frontier] = True
    return failed


# ----------------------------------------------------------------------------------------
# all seeds at once
# ----------------------------------------------------------------------------------------
def fragile_cluster_sizes(graph: ContactGraph, z_iso: int, fixed=None,
                          rule: str = DEFAULT_RULE) -> np.ndarray:
    """Fragile-cluster size of every particle of a frame, in one call.

    Parameters
    ----------
    graph : ContactGraph
        Contacts of the frame.
    z_iso : int
        Isostatic coordination number (>= 1).
    fixed : None, (N,) bool or array of ids
        Wall particles: never unstable, their contacts count.
    rule : {"literal", "stable", "core"}
        See the module docstring; default :data:`DEFAULT_RULE` (``"stable"``).

    Returns
    -------
    sizes : ndarray (N,) int64
        Number of particles in the fragile cluster of each seed (seed included): 0 for
        fixed particles, 1 for a free seed that cannot pass the cascade on (a rattler
        under "stable", outside the core under "core"), >= 1 otherwise. Equal, seed by
        seed, to the per-seed breadth-first cascade.

    Notes
    -----
    Exact algorithm (docs/fragile_clusters.md section 4): free particles with threshold 1
    that touch each other topple each other, so each connected set of them has one common
    cascade and is contracted to a super-node; a threshold>=2 particle joins such a
    super-node when it is toppled by it alone and topples it back. Super-nodes that alone
    fill no threshold are answered without a cascade; the others run side by side in
    batches, as (seed, super-node) pairs over the contracted CSR arrays with vectorised
    numpy, in memory proportional to particles + contacts. Complete large cascades are
    kept as bitsets: a cascade of A that reaches a super-node known to share the cascade
    S(H) of a kept seed H, with A inside S(H), stops at once with S(A) = S(H) (if B is in
    S(A) then S(B) is a subset of S(A)).
    """
    graph, z_iso, n, fixed, st = _checked_rule_state(graph, z_iso, fixed, rule)
    sizes = np.where(fixed, 0, 1).astype(np.int64)
    act = np.flatnonzero(st.active)
    if act.size == 0:
        return sizes
    indptr, indices = _active_csr(graph, st.active)
    sup, n_sup = _super_nodes(indptr, indices, st.active, st.threshold)
    sup_size = np.bincount(sup[act], minlength=n_sup).astype(np.int64)
    sup_cascade = _super_node_cascades(indptr, indices, st.active, st.threshold, sup, n_sup,
                                       sup_size, budget=_budget(graph))
    sizes[act] = sup_cascade[sup[act]]
    return sizes


def _budget(graph: ContactGraph) -> int:
    return max(_MIN_BUDGET, _BYTES_PER_ITEM * (graph.n_particles + graph.n_contacts))


def _compact(labels: np.ndarray) -> tuple[np.ndarray, int]:
    uniq, inv = np.unique(labels, return_inverse=True)
    return inv.astype(np.int64), int(uniq.size)


def _super_nodes(indptr, indices, active, threshold):
    """Label every active node with its super-node; -1 for inactive nodes.

    Super-nodes are sets of active nodes that provably share one cascade: any member
    failing makes all fail. Built from the connected sets of threshold-1 ("weak") nodes,
    then grown by strong nodes w that (a) get >= threshold[w] contacts from one super-node
    S and (b) touch a weak member of S: S failing topples w alone, and w failing topples
    that weak member, hence all of S.
    """
    n = threshold.size
    rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
    cols = indices
    weak = active & (threshold == 1)
    ww = weak[rows] & weak[cols]
    adj = sp.csr_array((np.ones(int(ww.sum()), np.int8), (rows[ww], cols[ww])), shape=(n, n))
    _, comp = csgraph.connected_components(adj, directed=False)
    sup = np.full(n, -1, dtype=np.int64)
    act = np.flatnonzero(active)
    sup[act], n_sup = _compact(comp[act])
    candidate = active & ~weak           # strong nodes still alone in their super-node
    for _ in range(_MAX_MERGE_ROUNDS):
        sel = candidate[rows] & (sup[rows] != sup[cols])
        if not np.any(sel):
            break
        w, u = rows[sel], cols[sel]
        key = w * n_sup + sup[u]
        uk, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        touches_weak = np.bincount(inv, weights=weak[u], minlength=uk.size) > 0
        wk = uk // n_sup
        good = touches_weak & (cnt >= threshold[wk])
        if not np.any(good):
            break
        a = sup[wk[good]]
        b = uk[good] % n_sup
        link = sp.csr_array((np.ones(a.size, np.int8), (a, b)), shape=(n_sup, n_sup))
        _, relabel = csgraph.connected_components(link, directed=False)
        relabel, n_sup = _compact(relabel)
        sup[act] = relabel[sup[act]]
        candidate[wk[good]] = False
    return sup, n_sup


@dataclass
class _Contracted:
    """The contracted graph: super-nodes (sources) and slots (targets).

    Targets are *slots*: the weak members of a super-node form one weak slot (threshold
    1: any lost contact topples the super-node), each strong member is a strong slot of
    its own with its threshold. A super-node fails when one of its slots has received at
    least its threshold of lost contacts from failed super-nodes (before it fails, all its
    lost contacts come from outside it). CSR over source super-nodes: ``indptr`` (K+1,);
    per contracted edge (E,): ``owner`` (super-node owning the target slot), ``strong``
    (target is a strong slot), ``slot`` (its strong-slot index, 0 for weak targets) and
    ``mult`` (number of contacts). ``threshold`` (S,) of the strong slots; ``size`` (K,)
    particles per super-node.
    """

    n_sup: int
    n_strong: int
    indptr: np.ndarray
    owner: np.ndarray
    strong: np.ndarray
    slot: np.ndarray
    mult: np.ndarray
    threshold: np.ndarray
    size: np.ndarray


def _contract(indptr, indices, active, threshold, sup, n_sup, sup_size) -> _Contracted:
    n = threshold.size
    weak = active & (threshold == 1)
    strong_nodes = np.flatnonzero(active & ~weak)
    n_slot = n_sup + strong_nodes.size
    slot_of = np.full(n, -1, dtype=np.int64)
    slot_of[weak] = sup[weak]
    slot_of[strong_nodes] = n_sup + np.arange(strong_nodes.size)
    slot_owner = np.concatenate([np.arange(n_sup, dtype=np.int64), sup[strong_nodes]])
    rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
    src, dst = sup[rows], sup[indices]
    ext = src != dst                                  # contacts inside a super-node drop out
    key = src[ext] * n_slot + slot_of[indices[ext]]
    ukey, mult = np.unique(key, return_counts=True)
    c_indptr = np.zeros(n_sup + 1, dtype=np.int64)
    np.cumsum(np.bincount(ukey // n_slot, minlength=n_sup), out=c_indptr[1:])
    slot = ukey % n_slot
    strong = slot >= n_sup
    # a strong slot is one particle: its count never exceeds its coordination number
    max_deg = int(np.diff(indptr).max()) if n else 0
    small = np.int8 if max_deg < 127 else (np.int16 if max_deg < 32767 else np.int32)
    return _Contracted(n_sup=n_sup, n_strong=int(strong_nodes.size), indptr=c_indptr,
                       owner=slot_owner[slot], strong=strong,
                       slot=np.where(strong, slot - n_sup, 0), mult=mult.astype(small),
                       threshold=threshold[strong_nodes].astype(small), size=sup_size)


class _Hubs:
    """Cascades kept in full ("hubs") and the super-nodes known to share them.

    ``member`` (K, W) uint64: bit h set when the super-node lies in hub h's cascade S(H_h).
    ``cls`` (K,): h when the super-node's cascade is known to equal S(H_h), else -1.
    Rule used (exact): if the cascade of A reaches a super-node Y with S(Y) = S(H) and A
    lies in S(H), then S(H) = S(Y) is inside S(A) and S(A) is inside S(H): S(A) = S(H).
    """

    def __init__(self, n_sup: int, words: int = 4, min_members: int = _HUB_MIN_MEMBERS):
        self.member = np.zeros((n_sup, words), dtype=np.uint64)
        self.cls = np.full(n_sup, -1, dtype=np.int64)
        self.size = np.zeros(64 * words, dtype=np.int64)
        self.count = 0
        self.min_members = min_members

    def contains(self, hub: np.ndarray, sup: np.ndarray) -> np.ndarray:
        words = self.member[sup, hub >> 6]
        return ((words >> (hub & 63).astype(np.uint64)) & np.uint64(1)).astype(bool)

    def offer(self, seeds, total, done, failed_keys, n_sup) -> None:
        """Learn from the complete cascades of a batch (``failed_keys`` = b * K + s)."""
        todo = np.flatnonzero(~done)
        if not todo.size:
            return
        if self.count:
            # an equal-size hub that contains the seed is the same set: S(A) <= S(H)
            h = np.arange(self.count)
            inside = ((self.member[seeds[todo]][:, h >> 6] >> (h & 63).astype(np.uint64))
                      & np.uint64(1)).astype(bool)
            same = inside & (self.size[None, :self.count] == total[todo, None])
            found = same.any(axis=1)
            self.cls[seeds[todo[found]]] = same[found].argmax(axis=1)
            todo = todo[~found]
        fb, fs = np.divmod(failed_keys, n_sup)
        count = np.bincount(fb, minlength=seeds.size)
        todo = todo[count[todo] >= self.min_members]
        if not todo.size or self.count >= self.size.size:
            return
        order = np.argsort(fb, kind="stable")
        bounds = np.searchsorted(fb[order], np.arange(seeds.size + 1))
        for k in todo[np.argsort(-total[todo], kind="stable")]:
            seed, size = int(seeds[k]), int(total[k])
            word = self.member[seed]
            dup = [h for h in range(self.count)
                   if self.size[h] == size and (int(word[h >> 6]) >> (h & 63)) & 1]
            if dup:
                self.cls[seed] = dup[0]
                continue
            if self.count >= self.size.size:
                return
            h = self.count
            self.count += 1
            self.size[h] = size
            self.member[fs[order[bounds[k]:bounds[k + 1]]], h >> 6] |= (
                np.uint64(1) << np.uint64(h & 63))
            self.cls[seed] = h


def _super_node_cascades(indptr, indices, active, threshold, sup, n_sup, sup_size, budget):
    """Cascade size (in particles) of every super-node, exact."""
    con = _contract(indptr, indices, active, threshold, sup, n_sup, sup_size)
    result = sup_size.copy()
    # a super-node that alone cannot fill any slot's threshold cascades to itself only
    c_src = np.repeat(np.arange(n_sup), np.diff(con.indptr))
    fills = ~con.strong | (con.mult >= con.threshold[con.slot])
    can_topple = np.bincount(c_src, weights=fills, minlength=n_sup) > 0
    seeds = np.flatnonzero(can_topple)
    if not seeds.size:
        return result
    # the order changes only the speed (classes learnt early stop later cascades early)
    seeds = seeds[np.random.default_rng(0x5eed).permutation(seeds.size)]
    per_seed = n_sup + con.n_strong * con.mult.itemsize
    max_batch = int(max(1, min(seeds.size, budget // per_seed)))
    failed = np.zeros(max_batch * n_sup, dtype=bool)
    hits = np.zeros(max_batch * con.n_strong, dtype=con.mult.dtype)
    hubs = _Hubs(n_sup, min_members=_HUB_MIN_MEMBERS)
    start, batch = 0, min(_FIRST_BATCH, max_batch)
    while start < seeds.size:
        chunk = seeds[start:start + batch]
        result[chunk], cost = _batched_cascade(chunk, con, failed, hits, hubs)
        start += chunk.size
        # small cascades gain nothing from learning: go straight to full batches
        batch = max_batch if cost < 8 * chunk.size else min(2 * batch, max_batch)
    return result


def _batched_cascade(seeds, con: _Contracted, failed, hits, hubs: _Hubs):
    """Run the cascades of ``seeds`` (super-node ids) side by side.

    State lives in flat buffers indexed by ``b * K + s`` (failed) and ``b * S + r`` (lost
    contacts of strong slot r), b = position of the seed in the batch; they are all zero
    on entry and reset to zero before returning. A seed stops as soon as it reaches a
    super-node of a hub class that contains it (see :class:`_Hubs`); the complete
    cascades of the others are offered to ``hubs``. Returns (sizes in particles, number
    of failed (seed, super-node) pairs).
    """
    n_sup, n_strong = con.n_sup, con.n_strong
    nb = seeds.size
    total = con.size[seeds].astype(np.int64)
    done = np.zeros(nb, dtype=bool)
    fb = np.arange(nb, dtype=np.int64)
    fs = seeds.astype(np.int64)
    touched = [fb * n_sup + fs]
    failed[touched[0]] = True
    while fb.size:
        pos, own = csr_gather(con.indptr, fs)
        fkey = fb[own] * n_sup + con.owner[pos]
        live = ~failed[fkey]
        pos, own, fkey = pos[live], own[live], fkey[live]
        strong = con.strong[pos]
        sp_, so = pos[strong], own[strong]
        slot = con.slot[sp_]
        hkey = fb[so] * n_strong + slot
        np.add.at(hits, hkey, con.mult[sp_])
        over = hits[hkey] >= con.threshold[slot]
        new = np.unique(np.concatenate([fkey[~strong], fkey[strong][over]]))
        failed[new] = True
        touched.append(new)
        fb, fs = np.divmod(new, n_sup)
        total += np.bincount(fb, weights=con.size[fs], minlength=nb).astype(np.int64)
        if hubs.count:
            h = hubs.cls[fs]
            known = np.flatnonzero(h >= 0)
            if known.size:
                hit = known[hubs.contains(h[known], seeds[fb[known]])]
                if hit.size:
                    hb, first = np.unique(fb[hit], return_index=True)
                    hh = h[hit[first]]
                    done[hb] = True
                    total[hb] = hubs.size[hh]
                    hubs.cls[seeds[hb]] = hh
                    keep = ~done[fb]
                    fb, fs = fb[keep], fs[keep]
    all_failed = np.concatenate(touched)
    hubs.offer(seeds, total, done, all_failed, n_sup)
    failed[all_failed] = False
    # reset the lost-contact counters: they were touched only next to failed super-nodes
    step = 1 << 16
    for lo in range(0, all_failed.size, step):
        fb_c, fs_c = np.divmod(all_failed[lo:lo + step], n_sup)
        pos, own = csr_gather(con.indptr, fs_c)
        strong = con.strong[pos]
        hits[fb_c[own[strong]] * n_strong + con.slot[pos[strong]]] = 0
    return total, int(all_failed.size)


# ----------------------------------------------------------------------------------------
# members for chosen seeds
# ----------------------------------------------------------------------------------------
def fragile_cluster(graph: ContactGraph, seed, z_iso: int, fixed=None, rule: str = DEFAULT_RULE):
    """Members of the fragile cluster of ``seed`` (sorted particle ids).

    ``seed`` is one particle id (returns an int64 array) or a sequence of ids (returns a
    list of arrays, one per seed). A fixed seed gives an empty array; a free seed that
    cannot pass the cascade on (rattler under "stable", outside the core under "core")
    gives ``[seed]``. See :func:`fragile_cluster_sizes` for the rest.
    """
    graph, z_iso, n, fixed, st = _checked_rule_state(graph, z_iso, fixed, rule)
    indptr, indices = _active_csr(graph, st.active)
    scalar = np.ndim(seed) == 0
    seeds = np.atleast_1d(np.asarray(seed))
    if seeds.size and (not np.issubdtype(seeds.dtype, np.integer)
                       or seeds.min() < 0 or seeds.max() >= n):
        raise InputError(f"seed must be particle ids in 0..{n - 1}, got {seed!r}")
    out = []
    for s in seeds.tolist():
        if fixed[s]:
            out.append(np.zeros(0, dtype=np.int64))
        elif not st.active[s]:
            out.append(np.array([s], dtype=np.int64))
        else:
            out.append(np.flatnonzero(_closure(indptr, indices, st.threshold, [s])))
    return out[0] if scalar else out


# ----------------------------------------------------------------------------------------
# cascade from the contacts broken between two frames
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BrokenCascade:
    """Result of :func:`cascade_from_broken`.

    Attributes
    ----------
    labels : ndarray (N,) int64
        Cluster of each particle, -1 for particles that stayed stable.
    sizes : ndarray (C,) int64
        Particles per cluster.
    contacts_lost : ndarray (C,) int64
        Frame-t contacts with at least one end in the cluster (the unstable particles
        break all their contacts; broken contacts touching the cluster are included).
    contact_fraction : ndarray (C,) float
        ``contacts_lost / n_contacts``: the fraction of the frame-t contact network that
        the cluster affects.
    n_contacts : int
        Contacts in frame t (all of them, whatever the rule).
    n_broken : int
        Broken contacts given.
    n_broken_outside : int
        Broken contacts with no end in any cluster (both ends stayed stable).
    """

    labels: np.ndarray
    sizes: np.ndarray
    contacts_lost: np.ndarray
    contact_fraction: np.ndarray
    n_contacts: int
    n_broken: int
    n_broken_outside: int

    @property
    def n_clusters(self) -> int:
        return int(self.sizes.size)

    @property
    def unstable(self) -> np.ndarray:
        """Sorted ids of all unstable particles."""
        return np.flatnonzero(self.labels >= 0)

    @property
    def members(self) -> list[np.ndarray]:
        """Sorted member ids of each cluster."""
        ids = np.flatnonzero(self.labels >= 0)
        lab = self.labels[ids]
        order = np.argsort(lab, kind="stable")
        return np.split(ids[order], np.cumsum(self.sizes)[:-1]) if self.sizes.size else []


def cascade_from_broken(graph_t: ContactGraph, broken_i, broken_j, z_iso: int, fixed=None,
                        rule: str = DEFAULT_RULE) -> BrokenCascade:
    """The cascade started by the contacts broken between frames t and t+1.

    The broken contacts (pairs of frame t, e.g. from :func:`refdem.analysis.network.broken_contacts`)
    are removed from frame t's graph and their particles re-tested: a particle that lost
    ``L`` contacts is unstable when it can fail under the rule and ``L >= threshold``
    (``z - L < z_iso``, ``z`` counted in frame t). Unstable particles break all their
    remaining contacts and the closure is the same as for a hypothetical seed. The rule's
    classification (rattlers, core) is made on frame t before removing anything; under
    "core" a broken contact with an end outside the core is no contact of the core graph
    and has no effect.

    The unstable particles are split into clusters connected through frame-t contacts
    (the broken ones included). See :class:`BrokenCascade` for the sizes reported.

    Raises
    ------
    InputError
        A broken pair that is not a contact of ``graph_t``.
    """
    graph_t = _check_graph(graph_t)
    z_iso = _check_z_iso(z_iso)
    rule = _check_rule(rule)
    n = graph_t.n_particles
    fixed = _fixed_mask(fixed, n)
    after = remove_contacts(graph_t, broken_i, broken_j)      # validates the pairs
    bi = np.asarray(broken_i, dtype=np.int64)
    bj = np.asarray(broken_j, dtype=np.int64)
    pair = np.unique(np.minimum(bi, bj) * np.int64(max(n, 1)) + np.maximum(bi, bj))
    bi, bj = pair // max(n, 1), pair % max(n, 1)
    st = _rule_state(graph_t, z_iso, fixed, rule)
    counted = st.in_play[bi] & st.in_play[bj]
    hits = np.bincount(np.concatenate([bi[counted], bj[counted]]), minlength=n)
    indptr, indices = _active_csr(after, st.active)
    unstable = _closure(indptr, indices, st.threshold, np.zeros(0, np.int64), hits, st.active)
    ids = np.flatnonzero(unstable)
    n_comp, lab = subset_components(graph_t, ids)
    labels = np.full(n, -1, dtype=np.int64)
    labels[ids] = lab
    sizes = np.bincount(lab, minlength=n_comp).astype(np.int64)
    edge_lab = np.maximum(labels[graph_t.i], labels[graph_t.j])
    lost = np.bincount(edge_lab[edge_lab >= 0], minlength=n_comp).astype(np.int64)
    m = graph_t.n_contacts
    frac = lost / m if m else np.zeros(n_comp)
    outside = int(np.count_nonzero((labels[bi] < 0) & (labels[bj] < 0)))
    return BrokenCascade(labels=labels, sizes=sizes, contacts_lost=lost,
                         contact_fraction=np.asarray(frac, dtype=float), n_contacts=m,
                         n_broken=int(bi.size),
                         n_broken_outside=outside)


# ----------------------------------------------------------------------------------------
# system-spanning clusters
# ----------------------------------------------------------------------------------------
def spanning(cluster_members, graph: ContactGraph, wall_label=None, positions=None, box=None):
    """Is a cluster system spanning? Vectorised over many (possibly overlapping) clusters.

    Parameters
    ----------
    cluster_members : 1-D int array (one cluster) or a sequence of them
    graph : ContactGraph
        The contacts the clusters live on.
    wall_label : (N,) int, optional
        Wall scenes: 0 free, 1 bottom wall, 2 top wall. A cluster spans when it touches
        both walls; it touches a wall when one of its members is in contact with a wall
        particle of that label (or is one).
    positions : (N, 2) float, box : (Lx, Ly) or Ly, optional
        Fully periodic (Lees-Edwards) cells: a cluster spans when it wraps the cell along
        y. Member positions are unwrapped through the cluster's own contacts with
        minimum-image y displacements (``dy - Ly * round(dy / Ly)``; the Lees-Edwards x
        shift does not change y images, so it is not needed); the cluster wraps when a
        particle is reached at two different y images, i.e. when some cycle of contacts
        inside it winds around y. Contacts must be shorter than Ly / 2.

    Give either ``wall_label`` or ``positions`` and ``box``.

    Returns
    -------
    bool for one cluster, (C,) bool array for a sequence.
    """
    graph = _check_graph(graph)
    n = graph.n_particles
    if isinstance(cluster_members, np.ndarray) and cluster_members.dtype != object:
        single = cluster_members.ndim == 1
    else:  # a list: of ids (one cluster) or of id arrays (many clusters)
        single = len(cluster_members) > 0 and np.ndim(cluster_members[0]) == 0
    clusters = [np.asarray(cluster_members)] if single else [np.asarray(c) for c in cluster_members]
    for c in clusters:
        if c.ndim != 1 or (c.size and (not np.issubdtype(c.dtype, np.integer)
                                       or c.min() < 0 or c.max() >= n)):
            raise InputError(f"cluster members must be 1-D arrays of ids in 0..{n - 1}")
    lengths = np.array([c.size for c in clusters], dtype=np.int64)
    members = (np.concatenate(clusters).astype(np.int64) if clusters
               else np.zeros(0, np.int64))
    owner = np.repeat(np.arange(len(clusters), dtype=np.int64), lengths)
    by_walls = wall_label is not None
    by_box = positions is not None or box is not None
    if by_walls == by_box:
        raise InputError("spanning needs either wall_label, or positions and box")
    if by_walls:
        flags = _wall_spanning(members, owner, len(clusters), graph, wall_label)
    else:
        if positions is None or box is None:
            raise InputError("periodic spanning needs both positions (N, 2) and box")
        flags = _wrap_spanning(members, owner, len(clusters), graph, positions, box)
    return bool(flags[0]) if single else flags


def _wall_spanning(members, owner, n_clusters, graph, wall_label):
    label = np.asarray(wall_label)
    if label.shape != (graph.n_particles,):
        raise InputError(f"wall_label must have shape ({graph.n_particles},), got {label.shape}")
    result = np.ones(n_clusters, dtype=bool)
    for wall in (1, 2):
        is_wall = (label == wall).astype(np.int64)
        touch = (graph.adjacency @ is_wall > 0) | (is_wall > 0)
        per = np.bincount(owner, weights=touch[members], minlength=n_clusters) > 0
        result &= per
    return result


def _wrap_spanning(members, owner, n_clusters, graph, positions, box):
    x = np.asarray(positions, dtype=float)
    if x.shape != (graph.n_particles, 2):
        raise InputError(f"positions must have shape ({graph.n_particles}, 2), got {x.shape}")
    ly = float(np.atleast_1d(np.asarray(box, dtype=float))[-1])
    if not ly > 0:
        raise InputError(f"box must be (Lx, Ly) with Ly > 0, got {box!r}")
    y = x[:, 1]
    n = graph.n_particles
    p = members.size
    if p == 0:
        return np.zeros(n_clusters, dtype=bool)
    # lifted graph: one node per (cluster, member); edges are contacts inside a cluster
    key = owner * n + members
    order = np.argsort(key, kind="stable")
    skey = key[order]
    if np.any(skey[1:] == skey[:-1]):
        raise InputError("a cluster lists the same particle twice")
    pos, src = csr_gather(graph.indptr, members)
    nbr = graph.indices[pos].astype(np.int64)
    want = owner[src] * n + nbr
    at = np.searchsorted(skey, want)
    hit = at < p
    hit[hit] = skey[at[hit]] == want[hit]
    a = src[hit]
    b = order[at[hit]]
    # image step along each lifted edge: n_b - n_a = -round((y_b - y_a) / Ly)
    step = -np.round((y[members[b]] - y[members[a]]) / ly).astype(np.int64)
    lifted = sp.csr_array((np.ones(a.size, np.int8), (a, b)), shape=(p, p))
    n_comp, comp = csgraph.connected_components(lifted, directed=False)
    _, root = np.unique(comp, return_index=True)
    # BFS tree from a virtual node joined to one root per component
    v = p
    ra = np.concatenate([a, np.full(root.size, v), root])
    rb = np.concatenate([b, root, np.full(root.size, v)])
    tree_graph = sp.csr_array((np.ones(ra.size, np.int8), (ra, rb)), shape=(p + 1, p + 1))
    _, pred = csgraph.breadth_first_order(tree_graph, v, directed=True, return_predecessors=True)
    parent = pred[:p].astype(np.int64)
    is_root = parent == v
    parent[is_root] = np.flatnonzero(is_root)
    image = np.where(is_root, 0,
                     -np.round((y[members] - y[members[parent]]) / ly)).astype(np.int64)
    # pointer doubling: image[k] becomes the image offset of k relative to its root
    while True:
        grand = parent[parent]
        if np.array_equal(grand, parent):
            break
        image = image + image[parent]
        parent = grand
    bad = image[b] - image[a] != step
    return np.bincount(owner[a[bad]], minlength=n_clusters) > 0
