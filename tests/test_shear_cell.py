"""The shear cell: rough walls with pressure control, Lees-Edwards, stages, the scene generator."""

import argparse
import subprocess
import sys

import numpy as np
import pytest

import refdem
from refdem.engine.boundary import Box, LeesEdwardsBox
from refdem.cli.main import main
from refdem.cli.scene import DEFAULTS, shear_cell_toml
from refdem.io.h5md import Trajectory
from refdem.engine.neighbours import all_pairs_within
from refdem.engine.state import BOTTOM_WALL, TOP_WALL


def same_rows(traj_a, traj_b, name):
    """Every row of observable ``name`` in a is in b with the same bits (b may have extra rows)."""
    step_a, _, value_a = traj_a.observable(name)
    step_b, _, value_b = traj_b.observable(name)
    where = {int(k): r for r, k in enumerate(step_b)}
    assert all(int(k) in where for k in step_a)
    np.testing.assert_array_equal(value_a, value_b[[where[int(k)] for k in step_a]])


def cell_args(**kw):
    base = dict(DEFAULTS, inertial_number=None, savage_number=None, width=None, from_packing=None, prepare_only=False)
    base.update(kw)
    return argparse.Namespace(**base)


def small_cell(n=120, **kw):
    text = shear_cell_toml(cell_args(n=n, **kw))
    return refdem.scene_from_text(text)


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    """A small packing prepared under P (walls) and written to a file."""
    folder = tmp_path_factory.mktemp("packing")
    scene = folder / "prep.toml"
    scene.write_text(shear_cell_toml(cell_args(n=150, prepare_only=True, width=16.0, stiffness=1e3)))  # kn/P 1e3: settles in 4x fewer steps than 1e4
    out = folder / "packing.h5"
    assert main(["run", str(scene), "-o", str(out), "--quiet"]) == 0
    return folder, out


# ---------------------------------------------------------------- Lees-Edwards
def test_lees_edwards_crossing_shifts_position_and_velocity():
    box = LeesEdwardsBox((10.0, 8.0), (True, True), shear_rate=0.5)
    time = 3.0
    offset = box.image_offset(time)
    assert offset == pytest.approx(np.mod(0.5 * 8.0 * 3.0, 10.0))
    position = np.array([[2.0, 8.3], [4.0, -0.2], [5.0, 4.0]])
    velocity = np.array([[1.0, 1.0], [0.0, -1.0], [0.3, 0.0]])
    box.wrap(position, velocity, time)
    # left through the top: comes back at the bottom, shifted back by the offset, slower by gdot * Ly
    assert position[0, 1] == pytest.approx(0.3)
    assert position[0, 0] == pytest.approx(np.mod(2.0 - offset, 10.0))
    assert velocity[0, 0] == pytest.approx(1.0 - 0.5 * 8.0)
    # left through the bottom: shifted forward, faster
    assert position[1, 1] == pytest.approx(7.8)
    assert position[1, 0] == pytest.approx(np.mod(4.0 + offset, 10.0))
    assert velocity[1, 0] == pytest.approx(0.5 * 8.0)
    # inside: untouched
    assert position[2].tolist() == [5.0, 4.0] and velocity[2].tolist() == [0.3, 0.0]


@pytest.mark.slow
def test_lees_edwards_contacts_equal_brute_force_and_keep_history():
    # dense (area fraction 0.8): about 120 contacts, many of them across the sheared boundary
    # (at 0.6 the cell is a gas of a few contacts, none across it in 400 steps)
    text = shear_cell_toml(cell_args(n=150, boundary="lees-edwards", area_fraction=0.8, inertial_number=0.3))
    text = text.replace("growth_steps = 20000", "growth_steps = 300")
    scene = refdem.scene_from_text(text)
    sim = refdem.Simulation(scene)
    while sim.stage == "prepare":
        sim.step()
    assert sim.box.lees_edwards
    crossed_with_history = 0
    for _ in range(400):
        springs_before = {(int(a), int(b)): float(x) for a, b, x in
                          zip(sim.contacts.i, sim.contacts.j, sim.contacts.spring_t)}
        sim.step()
        s = sim.state
        i, j = all_pairs_within(sim.box, s.position, s.radius, 0.0, s.time)
        np.testing.assert_array_equal(sim.contacts.i, i)
        np.testing.assert_array_equal(sim.contacts.j, j)
        if sim.contacts.image is not None:
            across = np.nonzero(sim.contacts.image != 0)[0]
            for k in across:
                key = (int(sim.contacts.i[k]), int(sim.contacts.j[k]))
                if key in springs_before and springs_before[key] != 0.0:
                    crossed_with_history += 1
    assert crossed_with_history > 0  # contacts across the sheared boundary carry their springs


@pytest.mark.slow
def test_lees_edwards_dilute_shear_keeps_the_imposed_profile():
    rate = 0.05
    raw = {
        "domain": {"size": [40.0, 40.0], "periodic": [True, True]},
        "particles": {"count": 150, "size_ratio": 1.4, "seed": 3, "speed": 0.02},
        "contact": {"kn": 1e4, "restitution": 0.9},
        "shear": {"shear_rate": rate, "strain": 1.0},
        "time": {"dt_over_tc": 0.05},
        "output": {"every": 100},
    }
    sim = refdem.Simulation(refdem.scene_from_dict(raw))
    sim.run(sim.shear_steps())
    y, vx = sim.state.position[:, 1], sim.state.velocity[:, 0]
    slope = np.polyfit(y, vx, 1)[0]
    assert slope == pytest.approx(rate, rel=0.05)
    assert sim.observables()["strain"] == pytest.approx(1.0, rel=1e-3)


# ---------------------------------------------------------------- walls
def test_walls_are_rigid_and_bottom_fixed(prepared):
    folder, packing = prepared
    text = shear_cell_toml(cell_args(n=150, from_packing=str(packing), width=16.0, strain=0.02, stiffness=1e3))
    scene = refdem.scene_from_text(text)
    sim = refdem.Simulation(scene)
    s = sim.state
    bottom0 = s.position[s.wall == BOTTOM_WALL].copy()
    top0 = s.position[s.wall == TOP_WALL].copy()
    sim.run(500)
    np.testing.assert_array_equal(s.position[s.wall == BOTTOM_WALL], bottom0)
    top = s.position[s.wall == TOP_WALL]
    dy = top[:, 1] - top0[:, 1]
    assert np.ptp(dy) < 1e-12  # the top wall moves as one body
    dx = np.mod(top[:, 0] - top0[:, 0], scene.box.size[0])
    assert np.ptp(dx) < 1e-9 and dx[0] == pytest.approx(sim.walls.speed * 500 * scene.time.dt, rel=1e-9)
    assert np.all(s.velocity[s.wall == TOP_WALL, 0] == sim.walls.speed)


def test_pressure_control_static_packing(prepared):
    """The top wall settles where the particles' force balances P, and the virial agrees."""
    _, packing = prepared
    with Trajectory(packing) as traj:
        _, _, load = traj.observable("normal_stress_top")
        _, _, virial_yy = traj.observable("normal_stress")
        _, _, gap = traj.observable("gap")
        _, _, kinetic = traj.observable("kinetic_energy")
    assert load[-1] == pytest.approx(1.0, rel=0.01)
    # the virial of one frame fluctuates by 2-3 % with the packing's residual vibration (kinetic
    # energy ~1e-5 of its peak): its mean over the last 60 frames
    assert np.mean(virial_yy[-60:]) == pytest.approx(1.0, rel=0.02)
    assert gap[-1] < gap[0]  # the packing was compressed
    assert kinetic[-1] < 1e-3 * kinetic.max()
    # hold it a while longer without shear: the wall stays put and the load stays at P
    scene = refdem.scene_from_text(shear_cell_toml(cell_args(n=150, from_packing=str(packing), width=16.0,
                                                             prepare_only=True, stiffness=1e3)).replace("steps = 0", "steps = 2000"))
    sim = refdem.Simulation(scene)
    gaps, loads = [], []
    for _ in range(20):
        sim.run(100)
        gaps.append(sim.walls.gap)
        loads.append(sim.walls.load(sim.state.force) / sim.walls.length_x)
    assert np.mean(loads) == pytest.approx(1.0, rel=0.01)
    assert np.ptp(gaps) < 1e-3 * np.mean(gaps)


def test_shear_from_packing_two_rates_restart(prepared, tmp_path):
    """Two Savage numbers a decade apart from one packing; a restart continues bit for bit."""
    _, packing = prepared
    for sa in (1e-3, 1e-4):
        text = shear_cell_toml(cell_args(n=150, from_packing=str(packing), width=16.0, savage_number=sa, strain=0.01, stiffness=1e3))
        scene = refdem.scene_from_text(text)
        assert scene.shear.inertial_number == pytest.approx(np.sqrt(sa))
        sim = refdem.Simulation(scene)
        sim.run(sim.shear_steps())
        obs = sim.observables()
        assert obs["strain"] == pytest.approx(0.01, rel=0.05)
        # the imposed rate: I from the shear rate with the nominal pressure P = 1 (the measured
        # pressure, and so the observable inertial_number, still fluctuates this early)
        assert obs["shear_rate"] * scene.mean_diameter / np.sqrt(1.0 / scene.density) == pytest.approx(np.sqrt(sa),
                                                                                                      rel=0.01)
    # restart across the run
    path = tmp_path / "shear.toml"
    path.write_text(shear_cell_toml(cell_args(n=150, from_packing=str(packing), width=16.0, strain=0.004, stiffness=1e3)))
    full, part = tmp_path / "full.h5", tmp_path / "part.h5"
    main(["run", str(path), "-o", str(full), "--quiet", "--steps", "1200"])
    main(["run", str(path), "-o", str(part), "--quiet", "--steps", "600"])
    main(["run", "--restart", str(part), "--steps", "600", "--quiet"])
    with Trajectory(full) as a, Trajectory(part) as b:
        assert a.steps[-1] == b.steps[-1] == 1200
        assert set(a.steps) <= set(b.steps)  # b has one more frame, at the end of its first part
        np.testing.assert_array_equal(a.position(-1), b.position(-1))
        np.testing.assert_array_equal(a.velocity(-1), b.velocity(-1))
        np.testing.assert_array_equal(a.contacts(-1)["spring_t"], b.contacts(-1)["spring_t"])
        same_rows(a, b, "gap")


@pytest.mark.slow
def test_preparation_restart_is_bit_identical(tmp_path):
    """A restart in the middle of the preparation, across the switch to shear, equals the straight run."""
    text = shear_cell_toml(cell_args(n=60, width=10.0, strain=0.002)).replace("[prepare]", "[prepare]\nmax_steps = 3000")
    path = tmp_path / "cell.toml"
    path.write_text(text)
    full, part = tmp_path / "full.h5", tmp_path / "part.h5"
    main(["run", str(path), "-o", str(full), "--quiet", "--steps", "5000"])
    main(["run", str(path), "-o", str(part), "--quiet", "--steps", "2500"])
    main(["run", "--restart", str(part), "--steps", "2500", "--quiet"])
    with Trajectory(full) as a, Trajectory(part) as b:
        np.testing.assert_array_equal(a.position(-1), b.position(-1))
        same_rows(a, b, "strain")
        assert a.observable("strain")[2][-1] > 0  # the shear did start


def test_observables_of_a_shear_cell(prepared):
    _, packing = prepared
    with Trajectory(packing) as traj:
        names = set(traj.observable_names())
    expected = {"strain", "shear_stress_wall", "shear_stress_wall_top", "shear_stress_wall_bottom",
                "shear_stress_virial", "normal_stress", "elastic_energy", "elastic_energy_physical", "kinetic_energy",
                "kinetic_energy_fluct", "rotational_energy", "coordination", "rattler_fraction", "area_fraction_bulk",
                "gap", "inertial_number", "savage_number", "velocity_profile"}
    assert expected <= names, expected - names


# ---------------------------------------------------------------- generator
@pytest.mark.parametrize("boundary", ["walls", "lees-edwards"])
def test_generator_writes_valid_scenes(boundary):
    proc = subprocess.run([sys.executable, "-m", "refdem", "scene", "shear-cell", "--n", "200", "--boundary", boundary,
                           "--savage-number", "1e-4", "--stiffness", "1e4"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    scene = refdem.scene_from_text(proc.stdout)
    free = scene.initial.wall == 0
    assert np.count_nonzero(free) == 200
    assert scene.shear.inertial_number == pytest.approx(1e-2)
    assert scene.law.kn == pytest.approx(1e4)
    assert (scene.walls is not None) == (boundary == "walls")
    assert scene.box.periodic == ((True, False) if boundary == "walls" else (True, True))


@pytest.mark.parametrize("argv", [["--n", "0"], ["--friction", "-1"], ["--restitution", "2"],
                                  ["--inertial-number", "0.1", "--savage-number", "0.01"], ["--boundary", "box"]])
def test_generator_bad_arguments(argv):
    proc = subprocess.run([sys.executable, "-m", "refdem", "scene", "shear-cell", *argv], capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("refdem: error:")
