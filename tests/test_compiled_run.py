"""Whole steps in one compiled call (:mod:`refdem.engine.compiled_run`): the same bytes as
``Simulation.step`` one step at a time, and as the reference engine, in every variant it runs."""

import warnings

import numpy as np
import pytest

import refdem
from refdem.engine import compiled, drivers
from refdem.engine.simulate import Simulation
from tests.tools_scenes import lees_edwards_scene, small_walls_scene

pytestmark = pytest.mark.skipif(not compiled.available(), reason="the compiled engine needs numba")

#: variants of the two small scenes: (scene maker, text replacements)
VARIANTS = {
    "walls": (small_walls_scene, ()),
    "walls, frictionless": (small_walls_scene, (("friction = 0.5", "friction = 0.0"),)),
    "walls, plain, half-step": (small_walls_scene, (("[time]\n", '[time]\nscheme = "plain"\n'
                                                     'dashpot_velocity = "half-step"\n'),)),
    "walls, no dissipation": (small_walls_scene, (("[output]\n", "[output]\ndissipation = false\n"),)),
    "walls, hertz": (small_walls_scene, (("kn = 10000.0", 'law = "hertz"\nkn = 10000.0'),)),
    "lees-edwards": (lees_edwards_scene, ()),
    "lees-edwards, frictionless, plain": (lees_edwards_scene, (("friction = 0.5", "friction = 0.0"),
                                                               ("[time]\n", '[time]\nscheme = "plain"\n'))),
}


def scene_of(name, folder):
    make, changes = VARIANTS[name]
    path = make(folder)
    text = path.read_text()
    for old, new in changes:
        assert old in text
        text = text.replace(old, new, 1)
    return refdem.scene_from_text(text + "\n[neighbours]\nskin = 0.05\n")  # rebuilds every few dozen steps


def same_run(a, b):
    for name in ("position", "velocity", "omega", "force", "torque", "dissipated"):
        assert getattr(a.state, name).tobytes() == getattr(b.state, name).tobytes(), name
    assert a.state.step == b.state.step and a.state.time == b.state.time
    for name, value in vars(a.contacts).items():
        if isinstance(value, np.ndarray):
            assert value.tobytes() == getattr(b.contacts, name).tobytes(), name
    assert a.cache.spring.tobytes() == b.cache.spring.tobytes()
    assert a.cache.contacts.tobytes() == b.cache.contacts.tobytes()
    if a.walls is not None:
        for name in ("x_top", "y_top", "v_top", "strain", "last_kick"):
            assert getattr(a.walls, name) == getattr(b.walls, name), name
    assert a.nlist.builds == b.nlist.builds


#: the variants the default test run checks (each other one compiles a kernel of its own, about 10 s: slow)
DEFAULT_VARIANTS = ("walls", "lees-edwards")


@pytest.mark.parametrize("name", [pytest.param(name, marks=[] if name in DEFAULT_VARIANTS else [pytest.mark.slow])
                                  for name in VARIANTS])
def test_whole_steps_give_the_bytes_of_one_step_at_a_time(name, tmp_path):
    scene = scene_of(name, tmp_path)
    whole = Simulation(scene, engine="compiled")
    assert drivers._whole_steps(whole) is not None  # this variant runs in the compiled loop
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        whole.run(700)
        single = Simulation(scene, engine="compiled")
        single.whole_steps = False  # one Simulation.step() at a time
        single.run(700)
    assert whole.nlist.builds >= 3  # the loop left for neighbour-list rebuilds and went on
    same_run(whole, single)


def test_whole_steps_give_the_reference_engines_bytes(tmp_path):
    scene = scene_of("walls", tmp_path)
    whole, reference = Simulation(scene, engine="compiled"), Simulation(scene, engine="reference")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        whole.run(400)
        reference.run(400)
    same_run(whole, reference)


def test_a_chunk_ends_where_the_run_checks_or_writes(tmp_path):
    """The loop index of the last step of a chunk: the next multiple of check_every of the index,
    the last step, or (with a writer) a step number that is a multiple of every or observe_every."""
    sim = Simulation(scene_of("walls", tmp_path), engine="compiled")  # every = 60, observe_every = 20
    runner = sim.runner
    assert runner.steps_to_next_output(0, 1000, 100, None) == 1        # index 0 is checked
    assert runner.steps_to_next_output(1, 1000, 100, None) == 100      # indices 1 .. 100
    assert runner.steps_to_next_output(950, 1000, 100, None) == 50     # up to the last, 999
    sim.state.step = 5                                                 # the step after index k is 6
    assert runner.steps_to_next_output(1, 1000, 100, object()) == 15   # step 20: a row
    sim.state.step = 40
    assert runner.steps_to_next_output(1, 1000, 100, object()) == 20   # step 60: a frame and a row


def prepared_scene(boundary):
    """A small shear cell with its preparation: walls (filled, pressed, drag), or Lees-Edwards (the disks
    grown to the area fraction over 300 steps, then drag)."""
    import argparse

    from refdem.cli.scene import DEFAULTS, shear_cell_toml

    args = dict(DEFAULTS, inertial_number=0.05, savage_number=None, width=10.0, from_packing=None,
                prepare_only=False, n=60, strain=0.002, boundary=boundary)
    text = shear_cell_toml(argparse.Namespace(**args)).replace("[prepare]", "[prepare]\nmax_steps = 1500")
    if boundary == "lees-edwards":
        assert "growth_steps = 20000" in text
        text = text.replace("growth_steps = 20000", "growth_steps = 300")
    return refdem.scene_from_text(text)


@pytest.mark.parametrize("boundary", ["walls", pytest.param("lees-edwards", marks=pytest.mark.slow)])
def test_the_preparation_runs_in_whole_steps_with_the_same_bytes(boundary, monkeypatch):
    """The drag of the preparation is in the loop; its checks end a call, and the one that ends the
    stage (the shear starts, the forces are evaluated again) comes at the same step. While the disks
    grow, one step at a time; after that, whole steps within the same run."""
    from refdem.engine import compiled_run

    scene = prepared_scene(boundary)
    whole, single = Simulation(scene, engine="compiled"), Simulation(scene, engine="compiled")
    single.whole_steps = False
    assert whole.stage == "prepare"
    assert compiled_run.applies(whole) == (boundary == "walls")  # Lees-Edwards: growing
    calls = []
    advance = compiled_run.advance
    monkeypatch.setattr(compiled_run, "advance", lambda sim, count: (calls.append((sim.stage, sim.state.step)),
                                                                      advance(sim, count)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for sim in (whole, single):
            sim.run_scene()
    preparing = [step for stage, step in calls if stage == "prepare"]
    assert preparing and min(preparing) >= (scene.prepare.growth_steps if boundary == "lees-edwards" else 0)
    assert whole.shear_start_step == single.shear_start_step is not None
    same_run(whole, single)


def test_the_reference_engine_takes_one_step_at_a_time(tmp_path):
    assert drivers._whole_steps(Simulation(scene_of("walls", tmp_path), engine="reference")) is None


def test_contacts_that_outgrow_the_buffers_of_a_call_give_the_same_bytes(tmp_path, monkeypatch):
    """The table buffers of a call hold 1.05 C + 64 contacts (C those of the step before); with no
    margin at all every step that gains a contact makes new, longer ones inside the call (and runs
    pass 1 again, which writes the separations into them), and the steps after it go on in them:
    the bytes stay those of one step at a time (whose drop-in evaluations outgrow theirs too)."""
    from refdem.engine import compiled, compiled_run

    monkeypatch.setattr(compiled, "TABLE_MARGIN", 1.0)
    monkeypatch.setattr(compiled, "TABLE_SLACK", 0)
    made, outgrown = [], []
    table_buffers, take = compiled_run._table_buffers, compiled_run._take

    def recorded_buffers(pair_i, contacts, lees_edwards):
        made.append(table_buffers(pair_i, contacts, lees_edwards))
        return made[-1]

    def recorded_take(sim, out):  # did the last step of the call write its table elsewhere?
        outgrown.append(not np.shares_memory(out[3], made[-1][3]))
        take(sim, out)

    monkeypatch.setattr(compiled_run, "_table_buffers", recorded_buffers)
    monkeypatch.setattr(compiled_run, "_take", recorded_take)
    scene = scene_of("walls", tmp_path)
    whole = Simulation(scene, engine="compiled")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        whole.run(400)
        single = Simulation(scene, engine="compiled")
        single.whole_steps = False
        single.run(400)
    assert any(outgrown) and not all(outgrown)  # some calls outgrew their buffers
    same_run(whole, single)


def test_event_arrays_that_outgrow_their_length_give_the_same_bytes(tmp_path, monkeypatch):
    """The event arrays of an evaluation (started contacts, vertex and cone events) start short and
    grow inside pass 2 when a step has more events; from one entry, whole steps and the reference
    engine one step at a time give the same bytes, and the arrays did grow."""
    from refdem.engine import compiled

    monkeypatch.setattr(compiled, "EVENT_ROWS_START", 1)
    monkeypatch.setattr(compiled, "_WORK", compiled._Workspace())
    scene = scene_of("walls", tmp_path)
    whole = Simulation(scene, engine="compiled")
    reference = Simulation(scene, engine="reference")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        whole.run(400)
        reference.run(400)
    assert len(compiled._WORK.arrays["events"][0]) > 1
    same_run(whole, reference)


def test_a_table_handed_out_is_never_written_again(tmp_path):
    """``sim.contacts`` after a call views that call's buffers; the next calls write new ones (a
    kept table, such as RunDriver.snapshot's last good state, keeps its values)."""
    sim = Simulation(scene_of("walls", tmp_path), engine="compiled")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim.run(150)
        kept = sim.contacts
        copies = {name: value.copy() for name, value in vars(kept).items() if isinstance(value, np.ndarray)}
        rows = sim.cache.contacts.copy()
        kept_rows = sim.cache.contacts
        sim.run(300)
    assert sim.contacts is not kept and len(copies) > 10
    for name, value in copies.items():
        assert getattr(kept, name).tobytes() == value.tobytes(), name
    assert kept_rows.tobytes() == rows.tobytes()
