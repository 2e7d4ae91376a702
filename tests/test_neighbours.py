"""The Verlet-skin neighbour list finds exactly the contacts of a brute-force all-pairs search."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import refdem
from refdem.engine.boundary import Box
from refdem.engine.neighbours import VerletList, all_pairs_within

from conftest import packing_scene


def brute_force_contacts(sim):
    s = sim.state
    i, j = all_pairs_within(sim.box, s.position, s.radius, 0.0, s.time)
    return i, j


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), friction=st.sampled_from([0.0, 0.5]), skin=st.sampled_from([0.05, 0.3, 1.0]),
       speed=st.floats(0.5, 5.0), periodic_y=st.booleans())
def test_skin_list_contacts_equal_all_pairs_at_every_step(seed, friction, skin, speed, periodic_y):
    scene = packing_scene(n=120, area_fraction=0.45, friction=friction, seed=seed, speed=speed, kn=2000.0,
                          extra={"neighbours": {"skin": skin}})
    if not periodic_y:
        # open along y: particles may leave the box, which is allowed without walls; keep the run short
        from dataclasses import replace
        scene = replace(scene, box=Box(scene.box.size, (True, False)))
    sim = refdem.Simulation(scene)
    for _ in range(150):
        sim.step()
        i, j = brute_force_contacts(sim)
        np.testing.assert_array_equal(sim.contacts.i, i)
        np.testing.assert_array_equal(sim.contacts.j, j)
    assert sim.nlist.builds >= 1


def test_rebuilds_only_when_needed():
    scene = packing_scene(n=200, area_fraction=0.4, friction=0.0, speed=1.0, extra={"neighbours": {"skin": 0.5}})
    sim = refdem.Simulation(scene)
    dt = scene.time.dt
    sim.run(500)
    # a particle moves at most ~ v_max * t; rebuilds happen about every (skin/2) / v_max
    assert 1 <= sim.nlist.builds <= 1 + 500 * dt * 3.0 / 0.25 + 1
    # a list that was built is still valid right up to the rebuild
    builds = sim.nlist.builds
    sim.run(1)
    assert sim.nlist.builds in (builds, builds + 1)


def test_pair_keys_sorted_and_unique():
    scene = packing_scene(n=300, area_fraction=0.5)
    vl = VerletList(scene.box, scene.initial.radius, 0.3)
    i, j = vl.build(scene.initial.position)
    key = i * 300 + j
    assert np.all(i < j)
    assert np.all(np.diff(key) > 0)
    bi, bj = all_pairs_within(scene.box, scene.initial.position, scene.initial.radius, 0.3)
    np.testing.assert_array_equal(i, bi)
    np.testing.assert_array_equal(j, bj)


# ---------------------------------------------------------------------- the compiled cell list
def _keys(pairs, n):
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    assert np.all(pairs[:, 0] < pairs[:, 1])
    return np.sort(pairs[:, 0] * n + pairs[:, 1])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n=st.integers(0, 300), kind=st.sampled_from(["periodic", "walls", "open", "lees-edwards"]),
       cutoff_fraction=st.floats(0.01, 0.45), aspect=st.floats(0.3, 3.0), time=st.floats(0.0, 50.0))
def test_cell_list_finds_the_pairs_the_tree_finds(seed, n, kind, cutoff_fraction, aspect, time):
    """The compiled cell list against the box's cKDTree search, and both against the O(N^2)
    pairs within the cutoff by the box's own minimum image: the same pairs, once each."""
    import pytest

    from refdem.engine import cells, compiled

    if not compiled.available():
        pytest.skip("numba is not installed")
    from refdem.engine.boundary import LeesEdwardsBox

    rng = np.random.default_rng(seed)
    size = (10.0 * aspect, 10.0)
    periodic = {"periodic": (True, True), "walls": (True, False), "open": (False, False),
                "lees-edwards": (True, True)}[kind]
    box = LeesEdwardsBox(size, periodic, shear_rate=0.37, shear_start=1.0) if kind == "lees-edwards" else Box(size, periodic)
    position = rng.uniform(0.0, 1.0, (n, 2)) * size
    if kind == "open":
        position = position * 3.0 - 5.0  # anywhere, beyond the box too
    cutoff = cutoff_fraction * min(size)
    tree = _keys(box.pairs_within(position, cutoff, time), max(n, 1))
    found = _keys(cells.pairs_within(box, position, cutoff, time), max(n, 1))
    i, j = np.triu_indices(n, 1)
    d, _ = box.displacement(position[i], position[j], time)
    near = np.einsum("ij,ij->i", d, d) < cutoff * cutoff
    brute = np.sort(i[near] * max(n, 1) + j[near])
    np.testing.assert_array_equal(found, tree)
    np.testing.assert_array_equal(found, brute)


def test_the_compiled_engine_searches_with_the_cell_list_and_builds_the_same_list():
    import pytest

    pytest.importorskip("numba")
    from refdem.engine.cells import pairs_within

    scene = packing_scene(n=200, area_fraction=0.5, friction=0.5, speed=2.0, extra={"neighbours": {"skin": 0.3}})
    reference, compiled = refdem.Simulation(scene), refdem.Simulation(scene, engine="compiled")
    assert reference.nlist.search is None and compiled.nlist.search is pairs_within
    for _ in range(300):
        reference.step()
        compiled.step()
    assert compiled.nlist.builds == reference.nlist.builds >= 2
    np.testing.assert_array_equal(compiled.nlist.pair_i, reference.nlist.pair_i)
    np.testing.assert_array_equal(compiled.nlist.pair_j, reference.nlist.pair_j)
    assert compiled.state.position.tobytes() == reference.state.position.tobytes()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 300), width=st.floats(0.5, 10.0), lx=st.floats(5.0, 80.0))
def test_layer_numbering_is_a_permutation_in_layers_then_along_x(seed, n, width, lx):
    from refdem.engine.neighbours import layer_numbering

    rng = np.random.default_rng(seed)
    position = rng.uniform(0.0, 1.0, (n, 2)) * np.array([lx, 20.0])
    diameter = rng.uniform(0.5, 1.5, n)
    order = layer_numbering(position, diameter, width)
    assert order.dtype == np.int64 and np.array_equal(np.sort(order), np.arange(n))
    layer = np.floor(position[order, 1] / (width * diameter.max()))
    x = position[order, 0]
    assert np.all(np.diff(layer) >= 0)
    same = np.diff(layer) == 0
    assert np.all(np.diff(x)[same] >= 0)


def test_generated_disks_are_numbered_so_that_partners_have_close_ids():
    """The generator numbers its disks in layers along x: the id distance between the two disks of
    a candidate pair is bounded by about two layers' populations, while a random numbering spreads
    it over the whole system (the locality the loops over contacts need, docs/performance.md)."""
    from refdem.engine.neighbours import LAYER_WIDTH

    scene = packing_scene(n=2000, seed=3)
    s = scene.initial
    pair_i, pair_j = all_pairs_within(scene.box, s.position, s.radius, 0.3)
    # pairs across the periodic y edge join the first layer and the last (a few percent of them)
    inner = np.abs(s.position[pair_i, 1] - s.position[pair_j, 1]) < 0.5 * scene.box.size[1]
    assert 0.9 < inner.mean() < 1.0
    distance = np.abs(pair_j - pair_i)[inner]
    d_max = 2.0 * s.radius.max()
    per_layer = s.n * LAYER_WIDTH * d_max / scene.box.size[1]
    assert distance.max() <= 2.5 * per_layer < 0.5 * s.n
    rng = np.random.default_rng(0)
    shuffled = rng.permutation(s.n)
    rank = np.argsort(shuffled)
    assert np.abs(rank[pair_j] - rank[pair_i])[inner].max() > 0.5 * s.n


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31), n=st.integers(0, 250), periodic=st.sampled_from([(True, True), (True, False),
                                                                                    (False, False), (False, True)]),
       lx=st.floats(1.0, 30.0), ly=st.floats(1.0, 30.0), cutoff=st.floats(0.3, 6.0))
def test_numpy_cell_search_finds_the_pairs_all_pairs_finds(seed, n, periodic, lx, ly, cutoff):
    """``pairs_closer_than`` (the scene's overlap check) against the O(N^2) pairs: the same pairs,
    once each, sorted, also with fewer than 3 cells along an axis (cutoff near the box size)."""
    from refdem.engine.neighbours import pairs_closer_than

    rng = np.random.default_rng(seed)
    box = Box((lx, ly), periodic)
    position = rng.uniform(0.0, 1.0, (n, 2)) * np.array([lx, ly])
    if n > 3:
        position[1] = position[0]  # coincident points
        position[2, 0] = 0.0  # on the edge
    i, j = pairs_closer_than(box, position, cutoff)
    ref_i, ref_j = all_pairs_within(box, position, np.zeros(n), cutoff)
    assert np.array_equal(i, ref_i) and np.array_equal(j, ref_j)
    assert i.dtype == np.int64 and j.dtype == np.int64


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31), n=st.integers(0, 200), periodic=st.sampled_from([(True, True), (True, False),
                                                                                    (False, False), (False, True)]),
       lx=st.floats(1.0, 30.0), ly=st.floats(1.0, 30.0), cutoff=st.floats(0.3, 6.0))
def test_the_generators_grid_lists_every_placed_disk_near_a_trial(seed, n, periodic, lx, ly, cutoff):
    """The random sequential addition's grid (``scene._PlacedGrid``) against all pairs: every placed
    row closer than the cutoff to a trial point (minimum image) is among the rows it lists for
    that point (listed rows farther away are allowed: the exact overlap test follows)."""
    from refdem.io.scene import _PlacedGrid

    rng = np.random.default_rng(seed)
    box = Box((lx, ly), periodic)
    placed = rng.uniform(0.0, 1.0, (n, 2)) * np.array([lx, ly])
    trials = rng.uniform(0.0, 1.0, (16, 2)) * np.array([lx, ly])
    grid = _PlacedGrid(box, cutoff, max(n, 1))
    for row, point in enumerate(placed):
        grid.add(row, point)
    t, rows = grid.near(trials)
    listed = set(zip(t.tolist(), rows.tolist()))
    for k, point in enumerate(trials):
        sep, _ = box.displacement(np.repeat(point[None], n, axis=0), placed)
        close = np.nonzero(np.einsum("ij,ij->i", sep, sep) < cutoff * cutoff)[0]
        assert all((k, int(row)) in listed for row in close)


@pytest.mark.parametrize("periodic", [(True, True), (False, False)])
def test_generated_disks_do_not_overlap(periodic):
    """A generated packing near the generator's limit, against all pairs: no two disks overlap."""
    scene = packing_scene(n=400, area_fraction=0.5, seed=3, periodic=periodic)
    s = scene.initial
    i, j = all_pairs_within(scene.box, s.position, s.radius, 0.0)
    assert s.n == 400 and i.size == 0
