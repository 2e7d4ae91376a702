"""Fragile clusters: the fast all-seeds path against a plain per-seed breadth-first reference.

The reference below is deliberately naive (Python sets and a queue, one seed at a time) and
shares no code with refdem.analysis.cascade beyond the graph's edge list.
"""

from collections import deque
import random

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st, HealthCheck
from scipy.spatial import cKDTree

from refdem.analysis import cascade, network
from refdem.engine import neighbours
from refdem.errors import InputError


# ---------------------------------------------------------------------------------------
# reference (independent, obviously correct, slow)
# ---------------------------------------------------------------------------------------
def ref_adjacency(n, edges):
    adj = [set() for _ in range(n)]
    for a, b in edges:
        adj[a].add(b)
        adj[b].add(a)
    return adj


def ref_core(adj, z_iso, fixed):
    """Repeatedly delete free nodes with fewer than z_iso remaining neighbours."""
    alive = set(range(len(adj)))
    changed = True
    while changed:
        changed = False
        for v in sorted(alive):
            if v not in fixed and len(adj[v] & alive) < z_iso:
                alive.discard(v)
                changed = True
    return alive


def ref_setup(n, edges, z_iso, fixed, rule):
    """Graph the cascade runs on, and who may fail, for one rule."""
    adj = ref_adjacency(n, edges)
    fixed = set(fixed)
    if rule == "core":
        core = ref_core(adj, z_iso, fixed)
        adj = [(adj[v] & core) if v in core else set() for v in range(n)]
        can_fail = {v for v in core if v not in fixed}
    elif rule == "stable":
        can_fail = {v for v in range(n) if v not in fixed and len(adj[v]) >= z_iso}
    else:
        can_fail = {v for v in range(n) if v not in fixed}
    return adj, can_fail, fixed


def ref_run(adj, can_fail, z_iso, start_unstable, rng=None):
    """Queue-based cascade from unstable seeds; rng: pop in random order."""
    z = {v: len(adj[v]) for v in range(len(adj))}
    unstable = set(start_unstable)
    queue = list(start_unstable)
    while queue:
        u = queue.pop(rng.randrange(len(queue))) if rng else queue.pop(0)
        for w in adj[u]:
            if w in unstable:
                continue
            z[w] -= 1                       # w lost its contact with u
            if w in can_fail and z[w] < z_iso:
                unstable.add(w)
                queue.append(w)
    return unstable


def ref_cluster(n, edges, z_iso, fixed, rule, seed, rng=None):
    adj, can_fail, fixed = ref_setup(n, edges, z_iso, fixed, rule)
    if seed in fixed:
        return set()
    if seed not in can_fail:          # rattler (stable) / outside the core (core)
        return {seed}
    return ref_run(adj, can_fail, z_iso, [seed], rng=rng)


def ref_broken(n, edges, broken, z_iso, fixed, rule):
    """Remove the broken contacts, re-test their particles, then cascade."""
    adj, can_fail, fixed = ref_setup(n, edges, z_iso, fixed, rule)
    adj = [set(s) for s in adj]
    z = {v: len(adj[v]) for v in range(n)}      # frame-t coordination (of the rule's graph)
    touched = set()
    for a, b in broken:
        if b in adj[a]:                   # under "core", contacts outside the core do not exist
            adj[a].discard(b)
            adj[b].discard(a)
            z[a] -= 1
            z[b] -= 1
            touched.update((a, b))
    unstable = {v for v in touched if v in can_fail and z[v] < z_iso}
    queue = sorted(unstable)
    while queue:
        u = queue.pop(0)
        for w in adj[u]:
            if w in unstable:
                continue
            z[w] -= 1
            if w in can_fail and z[w] < z_iso:
                unstable.add(w)
                queue.append(w)
    return unstable


def ref_components(nodes, edges):
    nodes = set(nodes)
    adj = {v: set() for v in nodes}
    for a, b in edges:
        if a in nodes and b in nodes:
            adj[a].add(b)
            adj[b].add(a)
    seen, comps = set(), []
    for v in sorted(nodes):
        if v in seen:
            continue
        comp, queue = {v}, deque([v])
        seen.add(v)
        while queue:
            u = queue.popleft()
            for w in adj[u]:
                if w not in seen:
                    seen.add(w)
                    comp.add(w)
                    queue.append(w)
        comps.append(comp)
    return comps


def ref_sizes(n, edges, z_iso, fixed, rule):
    return np.array([len(ref_cluster(n, edges, z_iso, fixed, rule, s)) for s in range(n)])


def make_graph(n, edges):
    edges = list(edges)
    i = [a for a, _ in edges]
    j = [b for _, b in edges]
    return network.contact_graph(n, np.array(i, dtype=np.int64), np.array(j, dtype=np.int64))


# ---------------------------------------------------------------------------------------
# random graphs for hypothesis
# ---------------------------------------------------------------------------------------
@st.composite
def random_graphs(draw, max_n=40):
    n = draw(st.integers(1, max_n))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = random.Random(seed)
    style = draw(st.sampled_from(["uniform", "degrees", "lattice"]))
    edges = set()
    if style == "uniform" and n > 1:
        p = draw(st.floats(0.0, 0.5))
        for a in range(n):
            for b in range(a + 1, n):
                if rng.random() < p:
                    edges.add((a, b))
    elif style == "degrees" and n > 1:
        # configuration-model attempt with a random degree sequence (self/multi edges skipped)
        stubs = [v for v in range(n) for _ in range(rng.randint(0, 7))]
        rng.shuffle(stubs)
        for a, b in zip(stubs[::2], stubs[1::2]):
            if a != b:
                edges.add((min(a, b), max(a, b)))
    elif style == "lattice" and n > 1:
        # a triangular patch with random dilution: planar, packing-like degrees <= 6
        width = max(2, int(np.sqrt(n)))
        keep = draw(st.floats(0.4, 1.0))
        for v in range(n):
            r, c = divmod(v, width)
            for w in (v + 1 if c + 1 < width else None, v + width,
                      v + width + (1 if r % 2 else -1) if 0 <= c + (1 if r % 2 else -1) < width else None):
                if w is not None and w < n and rng.random() < keep:
                    edges.add((v, w))
    n_fixed = draw(st.integers(0, max(0, n // 4)))
    fixed = sorted(rng.sample(range(n), n_fixed))
    z_iso = draw(st.integers(1, 5))
    rule = draw(st.sampled_from(cascade.RULES))
    return n, sorted(edges), fixed, z_iso, rule


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_graphs())
def test_sizes_match_reference(case):
    n, edges, fixed, z_iso, rule = case
    g = make_graph(n, edges)
    fast = cascade.fragile_cluster_sizes(g, z_iso, fixed=np.array(fixed, dtype=np.int64), rule=rule)
    assert fast.dtype.kind == "i" and fast.shape == (n,)
    np.testing.assert_array_equal(fast, ref_sizes(n, edges, z_iso, fixed, rule))


@settings(max_examples=120, deadline=None)
@given(random_graphs(max_n=30))
def test_members_match_reference(case):
    n, edges, fixed, z_iso, rule = case
    g = make_graph(n, edges)
    members = cascade.fragile_cluster(g, list(range(n)), z_iso, fixed=fixed, rule=rule)
    for s in range(n):
        expect = sorted(ref_cluster(n, edges, z_iso, fixed, rule, s))
        assert members[s].tolist() == expect
        assert np.all(np.diff(members[s]) > 0)


@settings(max_examples=80, deadline=None)
@given(random_graphs(max_n=30), st.integers(0, 2**31 - 1))
def test_order_independence(case, order_seed):
    """Random queue order in the reference and relabelled nodes in the fast path."""
    n, edges, fixed, z_iso, rule = case
    rng = random.Random(order_seed)
    for s in range(n):
        a = ref_cluster(n, edges, z_iso, fixed, rule, s)
        b = ref_cluster(n, edges, z_iso, fixed, rule, s, rng=rng)
        assert a == b
    perm = np.random.default_rng(order_seed).permutation(n)
    edges_p = [(int(perm[a]), int(perm[b])) for a, b in edges]
    rng.shuffle(edges_p)
    g = make_graph(n, edges)
    gp = make_graph(n, edges_p)
    sizes = cascade.fragile_cluster_sizes(g, z_iso, fixed=fixed, rule=rule)
    sizes_p = cascade.fragile_cluster_sizes(gp, z_iso, fixed=perm[fixed] if fixed else None, rule=rule)
    np.testing.assert_array_equal(sizes_p[perm], sizes)


@settings(max_examples=150, deadline=None)
@given(random_graphs(max_n=35), st.integers(0, 2**31 - 1), st.floats(0.0, 0.6))
def test_broken_cascade_matches_reference(case, pick_seed, frac):
    n, edges, fixed, z_iso, rule = case
    rng = random.Random(pick_seed)
    broken = [e for e in edges if rng.random() < frac]
    g = make_graph(n, edges)
    bi = np.array([a for a, _ in broken], dtype=np.int64)
    bj = np.array([b for _, b in broken], dtype=np.int64)
    res = cascade.cascade_from_broken(g, bi, bj, z_iso, fixed=fixed, rule=rule)
    expect = ref_broken(n, edges, broken, z_iso, fixed, rule)
    assert set(res.unstable.tolist()) == expect
    comps = ref_components(expect, edges)
    got = [set(m.tolist()) for m in res.members]
    assert sorted(map(sorted, got)) == sorted(map(sorted, comps))
    assert res.sizes.tolist() == [len(c) for c in got]
    for c, lost, frac_c in zip(got, res.contacts_lost, res.contact_fraction):
        touching = sum(1 for a, b in edges if a in c or b in c)
        assert lost == touching
        assert frac_c == pytest.approx(touching / len(edges))
    assert res.n_broken == len(broken)
    assert res.n_broken_outside == sum(1 for a, b in broken if a not in expect and b not in expect)


# ---------------------------------------------------------------------------------------
# hand-made cases with known answers
# ---------------------------------------------------------------------------------------
def chain(n):
    return [(k, k + 1) for k in range(n - 1)]


def test_chain():
    n = 8
    g = make_graph(n, chain(n))
    # z_iso = 2: every interior link is needed, ends have z = 1
    assert cascade.fragile_cluster_sizes(g, 2, rule="literal").tolist() == [n] * n
    assert cascade.fragile_cluster_sizes(g, 2, rule="stable").tolist() == [1] + [n - 2] * (n - 2) + [1]
    assert cascade.fragile_cluster_sizes(g, 2, rule="core").tolist() == [1] * n   # empty 2-core
    # held between two walls, the chain is its own 2-core
    for rule in cascade.RULES:
        sizes = cascade.fragile_cluster_sizes(g, 2, fixed=[0, n - 1], rule=rule)
        assert sizes.tolist() == [0] + [n - 2] * (n - 2) + [0]
        assert cascade.fragile_cluster(g, 3, 2, fixed=[0, n - 1], rule=rule).tolist() == list(range(1, n - 1))
        assert cascade.fragile_cluster(g, 0, 2, fixed=[0, n - 1], rule=rule).size == 0
    # z_iso = 1: losing one of two contacts is harmless, only the ends depend on one link
    assert cascade.fragile_cluster_sizes(g, 1, rule="literal").tolist() == [1, 2] + [1] * (n - 4) + [2, 1]
    g2 = make_graph(2, chain(2))
    assert cascade.fragile_cluster_sizes(g2, 1, rule="literal").tolist() == [2, 2]


def triangular_torus(rows, cols):
    """Periodic triangular lattice: every node has 6 neighbours."""
    idx = lambda r, c: (r % rows) * cols + (c % cols)  # noqa: E731
    edges = set()
    for r in range(rows):
        for c in range(cols):
            for dr, dc in ((0, 1), (1, 0), (1, -1)):
                a, b = idx(r, c), idx(r + dr, c + dc)
                edges.add((min(a, b), max(a, b)))
    return rows * cols, sorted(edges)


def test_triangular_lattice():
    n, edges = triangular_torus(6, 6)
    g = make_graph(n, edges)
    assert np.all(g.degree == 6)
    for rule in cascade.RULES:
        for z_iso in range(1, 6):       # neighbours keep 5 >= z_iso contacts
            assert np.all(cascade.fragile_cluster_sizes(g, z_iso, rule=rule) == 1)
        assert np.all(cascade.fragile_cluster_sizes(g, 6, rule=rule) == n)   # 6-core = all


def test_seed_topples_everything():
    # a hub holding leaves that each have one contact; z_iso = 1
    n = 12
    g = make_graph(n, [(0, k) for k in range(1, n)])
    for rule in cascade.RULES:
        sizes = cascade.fragile_cluster_sizes(g, 1, rule=rule)
        assert sizes[0] == n and np.all(sizes[1:] == 1)
    # frictional z_iso = 3: a triangle strip of degree-3 particles with walls at both ends
    rows = 10   # two columns: (r, 0), (r, 1); each touches the one below/above and its pair
    idx = lambda r, c: 2 * r + c  # noqa: E731
    edges = [(idx(r, 0), idx(r, 1)) for r in range(rows)]
    edges += [(idx(r, c), idx(r + 1, c)) for r in range(rows - 1) for c in (0, 1)]
    fixed = [idx(0, 0), idx(0, 1), idx(rows - 1, 0), idx(rows - 1, 1)]
    g = make_graph(2 * rows, edges)
    free = 2 * rows - 4
    for rule in cascade.RULES:
        sizes = cascade.fragile_cluster_sizes(g, 3, fixed=fixed, rule=rule)
        assert sorted(set(sizes[np.setdiff1d(np.arange(2 * rows), fixed)].tolist())) == [free]
        assert np.all(sizes[fixed] == 0)


def test_wall_supported_column():
    # column of H particles between a fixed floor (id H) and a fixed lid (id H+1), each
    # also touching its own fixed side-wall particle: every free particle has z = 3
    H = 9
    floor, lid = H, H + 1
    side = [H + 2 + k for k in range(H)]
    col = list(range(H))
    edges = [(floor, col[0]), (col[-1], lid)] + [(col[k], col[k + 1]) for k in range(H - 1)]
    edges += [(col[k], side[k]) for k in range(H)]
    n = 2 * H + 2
    g = make_graph(n, [(min(a, b), max(a, b)) for a, b in edges])
    fixed = [floor, lid] + side
    for rule in cascade.RULES:
        sizes = cascade.fragile_cluster_sizes(g, 3, fixed=fixed, rule=rule)
        assert np.all(sizes[col] == H) and np.all(sizes[fixed] == 0)
        # frictionless-like z_iso = 2: the column survives a lost contact
        assert np.all(cascade.fragile_cluster_sizes(g, 2, fixed=fixed, rule=rule)[col] == 1)
    # without the side walls the same column is all rattlers (z = 2 < 3)
    g2 = make_graph(H + 2, [(min(a, b), max(a, b)) for a, b in edges[:H + 1]])
    assert cascade.fragile_cluster_sizes(g2, 3, fixed=[floor, lid], rule="literal")[:H].tolist() == [H] * H
    assert cascade.fragile_cluster_sizes(g2, 3, fixed=[floor, lid], rule="stable")[:H].tolist() == [1] * H
    assert cascade.fragile_cluster_sizes(g2, 3, fixed=[floor, lid], rule="core")[:H].tolist() == [1] * H


def test_rattler_seed_and_rattler_contacts():
    """Stable rule: a rattler seed is size 1; a rattler's contacts still count."""
    # node 0 (z=4) touches 1,2,3 (z=3 each, part of a 4-clique with 0) and rattler 4 (z=1)
    edges = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3), (0, 4)]
    g = make_graph(5, edges)
    s = cascade.fragile_cluster_sizes(g, 3, rule="stable")
    assert s[4] == 1                      # rattler seed perturbs nobody
    # 0 fails -> 1,2,3 drop to 2 < 3 -> unstable; rattler 4 is not counted
    assert s[0] == 4
    assert cascade.fragile_cluster(g, 0, 3, rule="stable").tolist() == [0, 1, 2, 3]
    assert cascade.fragile_cluster(g, 0, 3, rule="literal").tolist() == [0, 1, 2, 3, 4]
    # literal: seed 4 takes one contact from 0, which keeps 3 >= 3: size 1 as well
    assert cascade.fragile_cluster_sizes(g, 3, rule="literal")[4] == 1
    # core: 4 is outside the 3-core, {0,1,2,3} is a 4-clique inside it
    assert cascade.fragile_cluster_sizes(g, 3, rule="core").tolist() == [4, 4, 4, 4, 1]


def test_order_independence_of_merging_and_batching():
    """Large graph: results do not depend on how seeds are batched."""
    rng = np.random.default_rng(3)
    n = 400
    edges = set()
    for _ in range(900):
        a, b = rng.integers(0, n, 2)
        if a != b:
            edges.add((int(min(a, b)), int(max(a, b))))
    g = make_graph(n, sorted(edges))
    old = cascade._MIN_BUDGET, cascade._BYTES_PER_ITEM
    try:
        base = {r: cascade.fragile_cluster_sizes(g, 3, rule=r) for r in cascade.RULES}
        cascade._MIN_BUDGET, cascade._BYTES_PER_ITEM = 1, 1       # one seed per batch
        for r in cascade.RULES:
            np.testing.assert_array_equal(cascade.fragile_cluster_sizes(g, 3, rule=r), base[r])
    finally:
        cascade._MIN_BUDGET, cascade._BYTES_PER_ITEM = old
    for r in cascade.RULES:
        np.testing.assert_array_equal(base[r], ref_sizes(n, sorted(edges), 3, [], r))


# ---------------------------------------------------------------------------------------
# network helpers
# ---------------------------------------------------------------------------------------
def test_contact_graph_validation_and_layout():
    g = network.contact_graph(4, [2, 0, 3], [1, 1, 2], overlap=[0.1, 0.0, 0.2])
    assert g.i.tolist() == [1, 2] and g.j.tolist() == [2, 3]     # (0,1) dropped: overlap 0
    assert g.degree.tolist() == [0, 1, 2, 1]
    assert (g.adjacency != g.adjacency.T).nnz == 0
    assert g.neighbours(2).tolist() == [1, 3]
    g = network.contact_graph(4, [2, 0, 3], [1, 1, 2], overlap=[0.1, 0.0, 0.2], tolerance=0.15)
    assert g.i.tolist() == [2] and g.j.tolist() == [3]
    with pytest.raises(ValueError, match="duplicate"):
        network.contact_graph(3, [0, 1], [1, 0])
    with pytest.raises(ValueError, match="self"):
        network.contact_graph(3, [0, 2], [1, 2])
    with pytest.raises(ValueError, match="0..2"):
        network.contact_graph(3, [0], [3])
    with pytest.raises(InputError):
        cascade.fragile_cluster_sizes(g, 3, rule="bogus")
    with pytest.raises(InputError):
        cascade.fragile_cluster_sizes(g, 0)
    assert network.z_iso_for(2, True) == 3 and network.z_iso_for(2, False) == 4
    assert network.z_iso_for(3, True) == 4 and network.z_iso_for(3, False) == 6


def test_broken_contacts_and_components():
    bi, bj = network.broken_contacts([0, 2, 3, 5], [1, 1, 4, 4], [1, 4], [0, 3])
    assert list(zip(bi.tolist(), bj.tolist())) == [(1, 2), (4, 5)]
    bi, bj = network.broken_contacts([], [], [0], [1])
    assert bi.size == 0 and bj.size == 0
    g = make_graph(7, [(0, 1), (1, 2), (3, 4), (5, 6)])
    n_comp, labels = network.subset_components(g, [6, 0, 2, 1, 5, 4])
    assert n_comp == 3
    assert labels.tolist() == [2, 0, 0, 0, 2, 1]
    n_comp, labels = network.subset_components(g, np.array([True, False, True] + [False] * 4))
    assert n_comp == 2


def test_broken_cascade_hand_made():
    H = 8   # chain of free particles 1..H between fixed 0 and H+1, z_iso = 2
    edges = chain(H + 2)
    g = make_graph(H + 2, edges)
    res = cascade.cascade_from_broken(g, [3], [4], 2, fixed=[0, H + 1])
    assert res.n_clusters == 1 and res.sizes.tolist() == [H]
    assert res.contacts_lost.tolist() == [H + 1] and res.contact_fraction.tolist() == [1.0]
    # z_iso = 1: ends of the broken link keep one contact, nothing fails
    res = cascade.cascade_from_broken(g, [3], [4], 1, fixed=[0, H + 1])
    assert res.n_clusters == 0 and res.n_broken_outside == 1
    # two far apart breaks in a long wall-held ladder give two clusters
    with pytest.raises(InputError):
        cascade.cascade_from_broken(g, [0], [5], 2)


# ---------------------------------------------------------------------------------------
# spanning
# ---------------------------------------------------------------------------------------
def test_spanning_walls():
    # wall particles 0 (bottom) and 5 (top); chain 1-2-3-4 between them, plus a branch 6
    edges = [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (2, 6)]
    g = make_graph(7, edges)
    label = np.array([1, 0, 0, 0, 0, 2, 0])
    assert cascade.spanning(np.array([1, 2, 3, 4]), g, wall_label=label) is True
    flags = cascade.spanning([np.array([1, 2]), np.array([3, 4]), np.array([1, 2, 3, 4, 6]),
                              np.array([6]), np.zeros(0, np.int64)], g, wall_label=label)
    assert flags.tolist() == [False, False, True, False, False]
    with pytest.raises(InputError):
        cascade.spanning([1, 2], g)


def ring_positions(n, ly, x0=1.0):
    """n particles on a vertical line at spacing ly/n, periodic in y."""
    return np.column_stack([np.full(n, x0), (np.arange(n) + 0.5) * ly / n])


def test_spanning_periodic_wrap():
    ly, n = 10.0, 10
    pos = ring_positions(n, ly)
    ring = [(k, (k + 1) % n) for k in range(n)]
    g = make_graph(n, [(min(a, b), max(a, b)) for a, b in ring])
    all_ = np.arange(n)
    assert cascade.spanning(all_, g, positions=pos, box=(5.0, ly)) is True
    # an open chain straddling the y boundary does not wrap
    assert cascade.spanning(np.array([8, 9, 0, 1, 2]), g, positions=pos, box=(5.0, ly)) is False
    # a ring closed inside the cell (a loop that does not wind) does not wrap
    theta = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    loop = np.column_stack([2.5 + np.cos(theta), 0.2 + np.sin(theta)]) % [5.0, ly]  # across y = 0
    g_loop = make_graph(8, [(min(k, (k + 1) % 8), max(k, (k + 1) % 8)) for k in range(8)])
    assert cascade.spanning(np.arange(8), g_loop, positions=loop, box=(5.0, ly)) is False
    # a ring winding along x only does not span along y
    pos_x = np.column_stack([(np.arange(n) + 0.5) * 5.0 / n, np.full(n, 3.0)])
    g_x = g
    assert cascade.spanning(all_, g_x, positions=pos_x, box=(5.0, ly)) is False
    # vectorised over several, overlapping clusters
    flags = cascade.spanning([all_, np.array([0, 1, 2]), all_[::-1], np.array([5])], g,
                             positions=pos, box=(5.0, ly))
    assert flags.tolist() == [True, False, True, False]


def test_spanning_lees_edwards_frame():
    """A column of touching disks across a sheared cell: the x shift does not matter."""
    ly, lx, n = 10.0, 6.0, 10
    pos = ring_positions(n, ly, x0=0.3)
    offset = 2.0
    i, j, ov = neighbours.contacts_from_disks(pos, np.full(n, 0.55), box=(lx, ly), shear_offset=0.0)
    g = network.contact_graph(n, i, j, ov)
    assert g.n_contacts == n
    assert cascade.spanning(np.arange(n), g, positions=pos, box=(lx, ly)) is True
    # with a Lees-Edwards shift the image across y is displaced: the column is cut
    i, j, ov = neighbours.contacts_from_disks(pos, np.full(n, 0.55), box=(lx, ly), shear_offset=offset)
    g = network.contact_graph(n, i, j, ov)
    assert g.n_contacts == n - 1
    assert cascade.spanning(np.arange(n), g, positions=pos, box=(lx, ly)) is False


# ---------------------------------------------------------------------------------------
# a realistic frame
# ---------------------------------------------------------------------------------------
def relaxed_packing(n, area_fraction, steps, seed=0):
    """Bidisperse disks (diameters 1 and 1.4, 50:50) at random in a periodic square, then
    ``steps`` of steepest descent on the harmonic overlap energy."""
    rng = np.random.default_rng(seed)
    radii = np.where(np.arange(n) % 2 == 0, 0.5, 0.7)
    side = np.sqrt(np.pi * np.sum(radii**2) / area_fraction)
    box = np.array([side, side])
    x = rng.uniform(0, side, (n, 2))
    for _ in range(steps):
        tree = cKDTree(x, boxsize=box)
        p = tree.query_pairs(1.4, output_type="ndarray")
        d = x[p[:, 1]] - x[p[:, 0]]
        d -= box * np.round(d / box)
        dist = np.sqrt(np.einsum("ij,ij->i", d, d))
        ov = radii[p[:, 0]] + radii[p[:, 1]] - dist
        m = ov > 0
        f = (ov[m] / np.maximum(dist[m], 1e-12))[:, None] * d[m]
        force = np.zeros_like(x)
        np.add.at(force, p[m, 1], f)
        np.subtract.at(force, p[m, 0], f)
        x = np.mod(x + 0.3 * force, box)
    return x, radii, box


@pytest.fixture(scope="module")
def packing_frame():
    x, radii, box = relaxed_packing(2000, 0.85, 150)
    i, j, ov = neighbours.contacts_from_disks(x, radii, box=box)
    g = network.contact_graph(x.shape[0], i, j, ov)
    # a wall-like slab: particles in the bottom and top 1.5 diameters are fixed
    fixed = (x[:, 1] < 1.5) | (x[:, 1] > box[1] - 1.5)
    return g, x, box, fixed


@pytest.mark.parametrize("rule", cascade.RULES)
@pytest.mark.parametrize("z_iso", [3, 4])
def test_realistic_frame_against_reference(packing_frame, rule, z_iso):
    g, x, box, fixed = packing_frame
    assert 3.0 < g.mean_coordination < 5.0
    edges = list(zip(g.i.tolist(), g.j.tolist()))
    fixed_ids = np.flatnonzero(fixed).tolist()
    for fx in (None, fixed_ids):
        sizes = cascade.fragile_cluster_sizes(g, z_iso, fixed=fx, rule=rule)
        rng = np.random.default_rng(z_iso)
        check = rng.choice(g.n_particles, 150, replace=False)
        # also check the seeds with the biggest clusters
        check = np.union1d(check, np.argsort(sizes)[-20:])
        for s in check.tolist():
            assert sizes[s] == len(ref_cluster(g.n_particles, edges, z_iso, fx or [], rule, s)), s


def test_realistic_frame_broken_and_spanning(packing_frame):
    g, x, box, fixed = packing_frame
    rng = np.random.default_rng(5)
    pick = rng.random(g.n_contacts) < 0.05
    bi, bj = g.i[pick], g.j[pick]
    edges = list(zip(g.i.tolist(), g.j.tolist()))
    for rule in cascade.RULES:
        res = cascade.cascade_from_broken(g, bi, bj, 3, rule=rule)
        expect = ref_broken(g.n_particles, edges, list(zip(bi.tolist(), bj.tolist())), 3, [], rule)
        assert set(res.unstable.tolist()) == expect
        assert res.contacts_lost.sum() <= g.n_contacts
        flags = cascade.spanning(res.members, g, positions=x, box=box)
        assert flags.shape == (res.n_clusters,)
        # a cluster can only wrap if it is at least as tall as the cell
        for m, f in zip(res.members, flags):
            if f:
                assert m.size * 1.4 >= box[1]
    literal = cascade.cascade_from_broken(g, bi, bj, 3, rule="literal")
    stable = cascade.cascade_from_broken(g, bi, bj, 3, rule="stable")
    assert literal.unstable.size >= stable.unstable.size


# ---------------------------------------------------------------------------------------
# the speed devices (super-node merging, batching, learnt classes) never change results
# ---------------------------------------------------------------------------------------
@pytest.fixture
def aggressive_learning(monkeypatch):
    """One seed per batch at first, tiny buffers and hubs from any cascade, and counters
    that show the early-stop path was really taken."""
    monkeypatch.setattr(cascade, "_FIRST_BATCH", 1)
    monkeypatch.setattr(cascade, "_HUB_MIN_MEMBERS", 1)
    monkeypatch.setattr(cascade, "_MIN_BUDGET", 1)
    monkeypatch.setattr(cascade, "_BYTES_PER_ITEM", 2)
    stats = {"early_stops": 0}
    original = cascade._Hubs.contains

    def counting(self, hub, sup):
        found = original(self, hub, sup)
        stats["early_stops"] += int(found.sum())
        return found

    monkeypatch.setattr(cascade._Hubs, "contains", counting)
    return stats


@settings(max_examples=150, deadline=None)
@given(random_graphs(max_n=40))
def test_learning_path_matches_reference(case):
    n, edges, fixed, z_iso, rule = case
    g = make_graph(n, edges)
    saved = (cascade._FIRST_BATCH, cascade._HUB_MIN_MEMBERS, cascade._MIN_BUDGET,
             cascade._BYTES_PER_ITEM)
    try:
        cascade._FIRST_BATCH, cascade._HUB_MIN_MEMBERS = 1, 1
        cascade._MIN_BUDGET, cascade._BYTES_PER_ITEM = 1, 2
        fast = cascade.fragile_cluster_sizes(g, z_iso, fixed=fixed, rule=rule)
    finally:
        (cascade._FIRST_BATCH, cascade._HUB_MIN_MEMBERS, cascade._MIN_BUDGET,
         cascade._BYTES_PER_ITEM) = saved
    np.testing.assert_array_equal(fast, ref_sizes(n, edges, z_iso, fixed, rule))


def test_learning_path_on_giant_cascades(packing_frame, aggressive_learning):
    """Frictionless z_iso = 4 on a z ~ 4 frame: giant shared cascades, all seeds checked."""
    g, x, box, fixed = packing_frame
    edges = list(zip(g.i.tolist(), g.j.tolist()))
    sizes = cascade.fragile_cluster_sizes(g, 4, rule="literal")
    assert aggressive_learning["early_stops"] > 100
    assert sizes.max() > g.n_particles // 2
    adj, can_fail, _ = ref_setup(g.n_particles, edges, 4, [], "literal")
    rng = np.random.default_rng(9)
    check = np.union1d(rng.choice(g.n_particles, 120, replace=False), np.argsort(sizes)[:30])
    for s in check.tolist():
        assert len(ref_run(adj, can_fail, 4, [s])) == sizes[s], s


def test_merging_rounds_do_not_matter(packing_frame, monkeypatch):
    g, x, box, fixed = packing_frame
    results = []
    for rounds in (0, 1, 64):
        monkeypatch.setattr(cascade, "_MAX_MERGE_ROUNDS", rounds)
        results.append(np.stack([cascade.fragile_cluster_sizes(g, z, rule=r)
                                 for z in (3, 4) for r in cascade.RULES]))
    np.testing.assert_array_equal(results[0], results[1])
    np.testing.assert_array_equal(results[0], results[2])


def ref_wraps(members, edges, y, ly):
    """Unwrap along y by BFS through the cluster's contacts; wraps if a particle is
    reached at two different images."""
    members = set(members)
    adj = {v: [] for v in members}
    for a, b in edges:
        if a in members and b in members:
            adj[a].append(b)
            adj[b].append(a)
    image = {}
    for root in sorted(members):
        if root in image:
            continue
        image[root] = 0
        queue = deque([root])
        while queue:
            u = queue.popleft()
            for w in adj[u]:
                k = image[u] - round((y[w] - y[u]) / ly)
                if w not in image:
                    image[w] = k
                    queue.append(w)
                elif image[w] != k:
                    return True
    return False


def test_spanning_wrap_against_reference(packing_frame):
    g, x, box, fixed = packing_frame
    edges = list(zip(g.i.tolist(), g.j.tolist()))
    rng = np.random.default_rng(11)
    clusters = []
    # big connected clusters (grown by BFS from random seeds) and random scattered sets
    for _ in range(30):
        start = int(rng.integers(g.n_particles))
        target = int(rng.integers(1, g.n_particles))
        seen, queue = [start], deque([start])
        mark = {start}
        while queue and len(seen) < target:
            u = queue.popleft()
            for w in g.neighbours(u).tolist():
                if w not in mark and rng.random() < 0.8:
                    mark.add(w)
                    seen.append(w)
                    queue.append(w)
        clusters.append(np.array(seen))
    clusters += [rng.choice(g.n_particles, int(rng.integers(1, 1500)), replace=False) for _ in range(10)]
    flags = cascade.spanning(clusters, g, positions=x, box=box)
    expect = [ref_wraps(c.tolist(), edges, x[:, 1], box[1]) for c in clusters]
    assert flags.tolist() == expect
    assert any(expect) and not all(expect)
    # wall criterion against a direct check
    label = np.where(x[:, 1] < 1.5, 1, np.where(x[:, 1] > box[1] - 1.5, 2, 0))
    flags = cascade.spanning(clusters, g, wall_label=label)
    for c, f in zip(clusters, flags):
        touched = set()
        for v in c.tolist():
            touched.update(label[[v] + g.neighbours(v).tolist()].tolist())
        assert f == ({1, 2} <= touched)


@pytest.mark.parametrize("offset", [0.0, 1.7, -4.2])
def test_contacts_from_disks_against_all_pairs(offset):
    rng = np.random.default_rng(21)
    n, lx, ly = 300, 14.0, 11.0
    x = rng.uniform(0, 1, (n, 2)) * [lx, ly]
    r = np.where(rng.random(n) < 0.5, 0.5, 0.7)
    i, j, ov = neighbours.contacts_from_disks(x, r, box=(lx, ly), shear_offset=offset)
    d = x[None, :, :] - x[:, None, :]
    k = np.round(d[..., 1] / ly)
    d[..., 1] -= k * ly
    d[..., 0] -= k * offset
    d[..., 0] -= lx * np.round(d[..., 0] / lx)
    overlap = r[:, None] + r[None, :] - np.hypot(d[..., 0], d[..., 1])
    a, b = np.nonzero(np.triu(overlap > 0, 1))
    assert i.tolist() == a.tolist() and j.tolist() == b.tolist()
    np.testing.assert_allclose(ov, overlap[a, b])
    # open space
    i, j, ov = neighbours.contacts_from_disks(x, r)
    dist = np.hypot(*(x[None] - x[:, None]).transpose(2, 0, 1))
    a, b = np.nonzero(np.triu(r[:, None] + r[None, :] - dist > 0, 1))
    assert i.tolist() == a.tolist() and j.tolist() == b.tolist()


# ---------------------------------------------------------------------------------------
# real frames from the refdem engine (a sheared Lees-Edwards packing, a wall cell)
# ---------------------------------------------------------------------------------------
def refdem_frames():
    import argparse

    import refdem
    from refdem.cli.scene import DEFAULTS, shear_cell_toml

    def args(**kw):
        base = dict(DEFAULTS, inertial_number=0.05, savage_number=None, width=None, from_packing=None,
                    prepare_only=False)
        base.update(kw)
        return argparse.Namespace(**base)

    frames = []
    text = shear_cell_toml(args(n=400, boundary="lees-edwards", area_fraction=0.84, strain=0.05))
    sim = refdem.Simulation(refdem.scene_from_text(text.replace("growth_steps = 20000", "growth_steps = 1500")
                                                   .replace("[prepare]", "[prepare]\nmax_steps = 500")))
    sim.run(2500)
    assert sim.stage == "shear"
    frames.append((sim.state.n, sim.contacts.i, sim.contacts.j, sim.state.wall))
    # the same frame with a slab of particles held fixed, as walls would be
    slab = np.where(sim.state.position[:, 1] < 2.0, 1, 0).astype(np.int8)
    frames.append((sim.state.n, sim.contacts.i, sim.contacts.j, slab))
    return frames


@pytest.fixture(scope="module")
def engine_frames():
    return refdem_frames()


@pytest.mark.parametrize("rule", cascade.RULES)
def test_refdem_engine_frames_against_reference(engine_frames, rule):
    """Every seed of a real sheared DEM frame (and with a fixed slab) equals the per-seed breadth-first reference."""
    for n, i, j, wall in engine_frames:
        g = network.contact_graph(n, i, j)
        assert g.n_contacts > n // 2
        fixed = np.flatnonzero(wall != 0).tolist()
        edges = list(zip(g.i.tolist(), g.j.tolist()))
        for z_iso in (3, 4):
            sizes = cascade.fragile_cluster_sizes(g, z_iso, fixed=fixed or None, rule=rule)
            expected = [0 if s in set(fixed) else len(ref_cluster(n, edges, z_iso, fixed, rule, s)) for s in range(n)]
            np.testing.assert_array_equal(sizes, expected)
