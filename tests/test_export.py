"""``refdem export lammps | xyz | ovito`` (docs/interop.md).

The LAMMPS export is checked file by file (fast), then run in LAMMPS against its refdem twin
when ``lmp`` or ``lmp_serial`` is on PATH (a small cell: fast; the default cell: slow). The
frame exports are read back with refdem's own readers (and with the ``ovito`` package where
it is installed).
"""

import json
import subprocess
import warnings

import numpy as np
import pytest

from refdem.cli.main import default_scene_path, main
from refdem.engine.contact import restitution_damping_factor
from refdem.io import lammps_export
from refdem.analysis.xyz import bonds_path, read_xyz
from refdem.io.h5md import Trajectory
from tools_scenes import lees_edwards_scene, small_walls_scene, small_walls_trajectory

LMP = lammps_export.lammps_binary()
needs_lammps = pytest.mark.skipif(LMP is None, reason="no LAMMPS binary (lmp or lmp_serial) on PATH")


@pytest.mark.parametrize("e", [0.1, 0.3, 0.5, 0.7, 0.9])
def test_tsuji_input_gives_refdem_damping(e):
    x = lammps_export.tsuji_input_for(e)
    assert 0.0 <= x <= 1.0
    assert lammps_export.tsuji_alpha(x) == pytest.approx(2.0 * restitution_damping_factor(e), rel=1e-14)


def _sections(text):
    """{'Atoms': rows, 'Velocities': rows} of a LAMMPS data file."""
    out, name = {}, None
    for line in text.splitlines():
        word = line.split("#")[0].strip()
        if word in ("Atoms", "Velocities"):
            name = word
            out[name] = []
        elif name and line.strip():
            out[name].append([float(v) for v in line.split()])
    return {k: np.array(v) for k, v in out.items()}


def test_export_lammps_writes_a_run_and_its_twin(tmp_path, capsys):
    scene = small_walls_scene(tmp_path)
    out = tmp_path / "lmp"
    assert main(["export", "lammps", str(scene), "-o", str(out)]) == 0
    assert "next: sh" in capsys.readouterr().out
    for name in ("data.lmp", "masses.lmp", "in.lmp", "start.h5", "twin.toml", "run.sh"):
        assert (out / name).exists(), name
    data = _sections((out / "data.lmp").read_text())
    with Trajectory(out / "start.h5") as start:
        x, v, w = start.position(0), start.velocity(0), start.angular_velocity(0)
        wall, mass, diameter = start.particle_array("wall"), start.particle_array("mass"), start.particle_array("diameter")
        spring = start.restart_data()["contact_spring_t"]
    atoms = data["Atoms"]
    assert atoms.shape == (len(x), 7)
    np.testing.assert_array_equal(atoms[:, 0], np.arange(1, len(x) + 1))          # id = refdem id + 1
    np.testing.assert_array_equal(atoms[:, 1], np.where(wall == 1, 2, np.where(wall == 2, 3, 1)))
    np.testing.assert_array_equal(atoms[:, 2], diameter)
    np.testing.assert_array_equal(atoms[:, 4:6], x)                                # full precision
    np.testing.assert_array_equal(data["Velocities"][:, 1:3], v)
    np.testing.assert_array_equal(data["Velocities"][:, 6], w)
    masses = [float(line.split()[-1]) for line in (out / "masses.lmp").read_text().splitlines()[1:]]
    np.testing.assert_array_equal(masses, mass)
    assert np.all(spring == 0.0)                                                  # LAMMPS starts without springs
    top = wall == 2
    assert np.all(v[top, 0] > 0) and np.all(v[top, 1] == 0)                       # the top wall moves at U
    script = (out / "in.lmp").read_text()
    for line in ("pair_style      granular", "damping tsuji", "tangential linear_history 2857.142857142857 0.5 0.5",
                 "nve/sphere disc", "fix             bottom bottom freeze", "rigid single force * off on off",
                 "dump_modify     frames format float %.17g sort id"):
        assert line in script, line
    twin = (out / "twin.toml").read_text()
    assert 'from = "start.h5"' in twin and 'scheme = "plain"' in twin and 'dashpot_velocity = "half-step"' in twin
    # the twin is a valid scene that runs
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["run", str(out / "twin.toml"), "-o", str(tmp_path / "twin.h5"), "--steps", "5", "--quiet"]) == 0


@pytest.mark.parametrize("argv, message", [
    (["--strain", "-1"], "--strain must be > 0"),
    (["--steps", "-3"], "--steps must be >= 0"),
])
def test_export_lammps_bad_arguments(tmp_path, capsys, argv, message):
    scene = small_walls_scene(tmp_path)
    assert main(["export", "lammps", str(scene), "-o", str(tmp_path / "x"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("refdem: error:") and message in err and "Traceback" not in err


def test_export_refuses_to_overwrite_its_input(tmp_path, capsys):
    scene = small_walls_scene(tmp_path)
    assert main(["export", "lammps", str(scene), "-o", str(scene)]) == 2
    assert "input" in capsys.readouterr().err
    assert main(["export", "lammps", str(tmp_path / "nothere.toml"), "-o", str(tmp_path / "x")]) == 2
    assert "cannot read scene file" in capsys.readouterr().err
    # exporting the twin into its own folder would overwrite its start.h5 and twin.toml
    out = tmp_path / "lmp"
    assert main(["export", "lammps", str(scene), "-o", str(out), "--quiet"]) == 0
    before = (out / "start.h5").read_bytes()
    assert main(["export", "lammps", str(out / "twin.toml"), "-o", str(out)]) == 2
    assert "would overwrite an input" in capsys.readouterr().err
    assert (out / "start.h5").read_bytes() == before


def _run_lammps(folder):
    proc = subprocess.run([LMP, "-in", "in.lmp", "-log", "log.lammps"], cwd=folder, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:]


def _import_and_twin(folder, dt, friction):
    assert main(["import", "lammps", str(folder / "dump.lammpstrj"), "-o", str(folder / "lammps.h5"),
                 "--fixed-types", "2,3", "--friction", repr(friction), "--dt", repr(dt), "--quiet"]) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["run", str(folder / "twin.toml"), "-o", str(folder / "twin.h5"), "--quiet"]) == 0


@needs_lammps
def test_small_cell_lammps_run_tracks_its_refdem_twin(tmp_path, capsys):
    """The exported LAMMPS run and the twin start from one state and stay together at first."""
    scene = small_walls_scene(tmp_path, strain=0.02, every=60, observe=20)
    out = tmp_path / "lmp"
    result = lammps_export.export_lammps(scene, out)
    _run_lammps(out)
    _import_and_twin(out, result.dt, result.friction)
    code = main(["compare", str(out / "twin.h5"), str(out / "lammps.h5"), "--series-b", str(out / "walls.dat"),
                 "--json", "--no-clusters"])
    report = json.loads(capsys.readouterr().out)
    assert code == (0 if report["agree"] else 1)
    traj = report["quantities"]["trajectory"]
    assert traj["rms"][0] == 0.0                      # the same start, to the bit
    assert traj["first"] < 1e-3 and traj["agree"]     # measured: 1.6e-7 d after 60 steps
    walls = lammps_export.read_series(out / "walls.dat")
    assert {"step", "time", "shear_stress_wall_bottom", "normal_stress_bottom", "gap"} <= set(walls)
    for name in ("shear_stress", "normal_stress", "mu_eff", "phi_bulk", "coordination"):
        assert name in report["quantities"], name


@needs_lammps
def test_frictionless_lammps_run_equals_its_twin_to_round_off(tmp_path, capsys):
    """Without friction (no tangential history, no setup difference) and before any disk
    touches the top wall (LAMMPS counts the rigid wall's mass in m_eff, refdem an infinite
    one), the two codes are the same to round-off: docs/interop.md."""
    scene = small_walls_scene(tmp_path, every=60)
    text = scene.read_text().replace("friction = 0.5", "friction = 0.0").replace("restitution = 0.7", "gamma_n = 20.0")
    scene.write_text(text)
    out = tmp_path / "lmp"
    result = lammps_export.export_lammps(scene, out, steps=120)
    assert "damping mass_velocity tangential linear_nohistory 0.0 0.0" in (out / "in.lmp").read_text()
    _run_lammps(out)
    _import_and_twin(out, result.dt, 0.0)
    main(["compare", str(out / "twin.h5"), str(out / "lammps.h5"), "--json", "--no-clusters"])
    rms = json.loads(capsys.readouterr().out)["quantities"]["trajectory"]["rms"]
    assert len(rms) == 3 and max(rms) < 1e-13        # measured: 8.1e-16 d after 60 steps, 2.4e-15 after 120


@needs_lammps
def test_lees_edwards_export_runs_in_lammps(tmp_path, capsys):
    """The Lees-Edwards script (triclinic box, fix deform remap v) runs and tracks its twin."""
    out = tmp_path / "le"
    result = lammps_export.export_lammps(lees_edwards_scene(tmp_path), out)
    assert result.kind == "lees-edwards"
    script = (out / "in.lmp").read_text()
    assert "fix             shear all deform 1 xy erate 0.05 remap v flip yes" in script
    assert "0.0 0.0 0.0 xy xz yz" in (out / "data.lmp").read_text()
    _run_lammps(out)
    assert main(["import", "lammps", str(out / "dump.lammpstrj"), "-o", str(out / "lammps.h5"), "--friction", "0.5",
                 "--dt", repr(result.dt), "--quiet"]) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["run", str(out / "twin.toml"), "-o", str(out / "twin.h5"), "--quiet"]) == 0
    main(["compare", str(out / "twin.h5"), str(out / "lammps.h5"), "--json", "--no-clusters"])
    report = json.loads(capsys.readouterr().out)
    traj = report["quantities"]["trajectory"]
    assert traj["rms"][0] < 1e-12 and traj["first"] < 1e-3     # measured: 8.2e-5 d after 50 steps
    assert "lammps_pxy_virial" in lammps_export.read_series(out / "stress.dat")


@pytest.mark.slow
@needs_lammps
def test_default_cell_refdem_and_lammps_agree(tmp_path, capsys):
    """docs/interop.md "refdem against LAMMPS": the built-in default cell, prepared by refdem,
    sheared to strain 0.5 by LAMMPS and by the refdem twin; refdem compare says they agree."""
    pytest.importorskip("numba")
    out = tmp_path / "default"
    assert main(["export", "lammps", str(default_scene_path()), "-o", str(out), "--compiled", "--quiet"]) == 0
    _run_lammps(out)
    twin = (out / "twin.toml").read_text()
    dt = float(next(line.split("=")[1] for line in twin.splitlines() if line.startswith("dt =")))
    assert main(["import", "lammps", str(out / "dump.lammpstrj"), "-o", str(out / "lammps.h5"),
                 "--fixed-types", "2,3", "--friction", "0.7", "--dt", repr(dt), "--quiet"]) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["run", str(out / "twin.toml"), "-o", str(out / "twin.h5"), "--quiet", "--compiled"]) == 0
    main(["compare", str(out / "twin.h5"), str(out / "lammps.h5"), "--series-b", str(out / "walls.dat"), "--json"])
    report = json.loads(capsys.readouterr().out)
    quantities = report["quantities"]
    # One realization of each code, ten tests: the KS test of the cluster sizes is held to the
    # family-wise level, p >= 0.01 / 10 (compare's own default, p >= 0.01, is the level of one test;
    # measured: p = 0.0055 for this scene, p = 0.71 for the same scene with seed 2)
    ks = quantities["cluster_sizes_ks"]
    assert ks["p_value"] >= ks["tol"] / len(quantities), ks
    failed = {k: v for k, v in quantities.items() if not v["agree"] and k != "cluster_sizes_ks"}
    assert not failed, failed


# ----------------------------------------------------------------------------- xyz / ovito
@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return small_walls_trajectory(tmp_path_factory.mktemp("small"))


def test_export_xyz_reads_back(small, tmp_path, capsys):
    out = tmp_path / "small.xyz"
    assert main(["export", "xyz", str(small), "-o", str(out), "--quiet"]) == 0
    frames = read_xyz(out)
    with Trajectory(small) as traj:
        assert len(frames) == traj.n_frames
        area = traj.box_size[0] * traj.frame_observable("gap")[2]
        stress = traj.frame_observable("stress_contact")[2]
        for k, f in enumerate(frames):
            x = traj.position(k)
            np.testing.assert_array_equal(f["pos"][:, :2], x)
            assert f["info"]["Step"] == str(traj.steps[k])
            c = traj.contacts(k)
            z = np.bincount(np.concatenate([c["i"], c["j"]]), minlength=len(x))
            np.testing.assert_array_equal(f["coordination"], z)
            assert f["fragile"][int(f["info"]["fragile_seed"])] == 1
            # particle stresses add up to the contact stress of the frame
            total = np.sum(f["stress_xx"] * np.pi * f["radius"] ** 2)
            assert total == pytest.approx(stress[k][0, 0] * area[k], rel=1e-9, abs=1e-12)
            total = np.sum(f["stress_yy"] * np.pi * f["radius"] ** 2)
            assert total == pytest.approx(stress[k][1, 1] * area[k], rel=1e-9, abs=1e-12)
    bonds = bonds_path(out).read_text()
    assert bonds.count("ITEM: ENTRIES index batom1 batom2 overlap force_n force_t") == len(frames)


def test_export_ovito_dump_reads_back_with_the_importer(small, tmp_path):
    out = tmp_path / "small.dump"
    assert main(["export", "ovito", str(small), "-o", str(out), "--frames", "::3", "--quiet"]) == 0
    back = tmp_path / "back.h5"
    assert main(["import", "lammps", str(out), "-o", str(back), "--fixed-types", "2,3", "--quiet"]) == 0
    with Trajectory(small) as a, Trajectory(back) as b:
        frames = list(range(a.n_frames))[::3]
        assert b.n_frames == len(frames)
        np.testing.assert_array_equal(b.particle_array("wall"), a.particle_array("wall"))
        wall = a.particle_array("wall")

        def pairs(c):  # the importer also finds touching disks of one wall (refdem never pairs them)
            return {(i, j) for i, j in zip(c["i"].tolist(), c["j"].tolist()) if not (wall[i] and wall[j])}

        for kb, ka in enumerate(frames):
            np.testing.assert_array_equal(b.position(kb), a.position(ka))
            assert pairs(a.contacts(ka)) == pairs(b.contacts(kb))
            assert b.times[kb] == a.times[ka]
    # the bonds are the contacts, with LAMMPS ids
    blocks = bonds_path(out).read_text().split("ITEM: TIMESTEP")[1:]
    with Trajectory(small) as a:
        for block, ka in zip(blocks, frames):
            rows = np.array([line.split() for line in block.splitlines()[9:] if line.strip()], dtype=float)
            c = a.contacts(ka)
            assert rows.shape[0] == len(c["i"])
            np.testing.assert_array_equal(rows[:, 1:3] - 1, np.column_stack([c["i"], c["j"]]))


def test_export_ovito_with_the_ovito_package(small, tmp_path):
    ovito_io = pytest.importorskip("ovito.io")
    out = tmp_path / "small.dump"
    assert main(["export", "ovito", str(small), "-o", str(out), "--quiet"]) == 0
    pipeline = ovito_io.import_file(str(out))
    data = pipeline.compute(0)
    with Trajectory(small) as a:
        assert data.particles.count == len(a.particle_array("id"))


def test_export_frames_bad_input(small, tmp_path, capsys):
    assert main(["export", "xyz", str(small), "-o", str(small)]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert main(["export", "xyz", str(small), "-o", str(tmp_path / "a.xyz"), "--frames", "x:y"]) == 2
    assert "--frames must be" in capsys.readouterr().err
    assert main(["export", "ovito", str(small), "-o", str(tmp_path / "a.dump"), "--seed", "10000"]) == 2
    assert "--seed" in capsys.readouterr().err
    assert main(["export", "xyz", str(tmp_path / "none.h5"), "-o", str(tmp_path / "a.xyz")]) == 2
    assert "no such file" in capsys.readouterr().err
