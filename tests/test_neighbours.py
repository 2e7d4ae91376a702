"""The Verlet-skin neighbour list finds exactly the contacts of a brute-force all-pairs search."""

import numpy as np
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
