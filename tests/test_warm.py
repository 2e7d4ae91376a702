"""Changing engines inside a run, and ``refdem run`` starting on the reference engine while the
compiled kernels compile in a child process (refdem/cli/warm.py)."""

import h5py
import numpy as np
import pytest

import refdem
from refdem.cli import warm
from refdem.cli.main import main
from refdem.engine import compiled
from refdem.engine.simulate import Simulation

from conftest import packing_scene
from tools_scenes import small_walls_scene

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


def test_the_child_is_wanted_only_for_auto_with_numba_an_idle_core_and_a_small_scene(monkeypatch):
    monkeypatch.setattr(warm, "idle_cores", lambda: 1.8)
    assert warm.wanted("auto", 500) == compiled.available()
    assert not warm.wanted("compiled", 500)
    assert not warm.wanted("reference", 500)
    assert not warm.wanted("auto", warm.MAX_PARTICLES + 1)
    monkeypatch.setattr(warm, "idle_cores", lambda: 1.2)
    assert not warm.wanted("auto", 500)
    monkeypatch.undo()
    monkeypatch.setattr(warm, "cores", lambda: 2)
    monkeypatch.setattr(warm.os, "getloadavg", lambda: (0.25, 0.0, 0.0))
    assert warm.idle_cores() == 1.75


def frames(path):
    with h5py.File(path, "r") as f:
        return {name: f[name][()] for name in ("particles/all/position/value", "particles/all/velocity/value",
                                               "observables/elastic_energy/value")}


@pytest.mark.slow
@needs_numba
def test_refdem_run_compiles_in_a_child_and_changes_engine_without_changing_a_bit(tmp_path, monkeypatch, capsys):
    """``refdem run`` (engine auto) against ``--engine reference``: the same trajectory, and the run
    says from which step the compiled engine took over."""
    monkeypatch.setattr(warm, "idle_cores", lambda: 2.0)
    monkeypatch.setattr(warm, "POLL_EVERY", 1)
    scene = small_walls_scene(tmp_path, strain=0.4, every=200, observe=50)
    assert main(["run", str(scene), "-o", str(tmp_path / "auto.h5")]) == 0
    said = capsys.readouterr().out
    assert "engine: compiled from step" in said
    step = int(said.split("engine: compiled from step")[1].split()[0])
    assert main(["run", str(scene), "-o", str(tmp_path / "ref.h5"), "--engine", "reference", "--quiet"]) == 0
    auto, ref = frames(tmp_path / "auto.h5"), frames(tmp_path / "ref.h5")
    assert step < len(ref["observables/elastic_energy/value"]) * 50  # the change happened inside the run
    for name in ref:
        assert np.array_equal(auto[name], ref[name]), name
        assert auto[name].tobytes() == ref[name].tobytes(), name


def test_warm_up_runs_each_stage_of_the_run(tmp_path):
    from refdem.cli.main import default_scene_path

    sim = Simulation(refdem.load_scene(small_walls_scene(tmp_path, strain=0.01)))
    assert sim.stage == "shear"
    warm.warm_up(sim, steps=3)
    assert (sim.stage, sim.state.step) == ("shear", 3)
    sim = Simulation(refdem.load_scene(default_scene_path()))
    assert sim.stage == "prepare"
    warm.warm_up(sim, steps=3)
    assert (sim.stage, sim.state.step) == ("shear", 6)
