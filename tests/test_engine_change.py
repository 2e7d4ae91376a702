"""Changing engines inside a run (``Simulation.use_engine``): the engines give the same bytes at
every step, so a run may change at any step."""

import pytest

from refdem.engine import compiled
from refdem.engine.simulate import Simulation

from conftest import packing_scene

needs_numba = pytest.mark.skipif(not compiled.available(), reason="numba is not installed")


def same_run(a, b):
    for name in ("position", "velocity", "omega", "force", "torque", "dissipated"):
        assert getattr(a.state, name).tobytes() == getattr(b.state, name).tobytes(), name
    for name in ("i", "j", "force_n", "force_t", "spring_t", "loss"):
        assert getattr(a.contacts, name).tobytes() == getattr(b.contacts, name).tobytes(), name


@needs_numba
@pytest.mark.parametrize("changes", [(7,), pytest.param((1, 300), marks=pytest.mark.slow), (25, 26, 500)])
def test_a_run_may_change_engines_between_any_two_steps(changes):
    scene = packing_scene(n=120, area_fraction=0.5, steps=800, speed=2.0)
    whole = Simulation(scene, engine="reference")
    whole.run(800)
    mixed = Simulation(scene, engine="reference")
    done = 0
    for k, at in enumerate(changes):
        mixed.run(at - done)
        done = at
        mixed.use_engine("compiled" if k % 2 == 0 else "reference")
        assert mixed.engine == ("compiled" if k % 2 == 0 else "reference")
        assert mixed.nlist.search is mixed.loops.pair_search
    mixed.run(800 - done)
    assert whole.nlist.builds > 3  # rebuilds by the searches of both engines
    same_run(whole, mixed)
