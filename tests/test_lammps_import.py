"""``refdem import lammps``: LAMMPS text dumps to refdem trajectories (docs/interop.md).

Hand-written dumps check the parsing, the mapping and every error; when a LAMMPS binary
(``lmp`` or ``lmp_serial``) is on PATH, a tiny 2D granular pour (pair gran/hooke/history)
is run and its contacts compared with LAMMPS's own pair list.
"""

import json
import shutil
import subprocess

import h5py
import numpy as np
import pytest

import refdem
from refdem.analysis import frames as analysis
from refdem.cli.main import main
from refdem.io import lammps
from refdem.io.h5md import Trajectory


def frame_text(step, atoms, columns="id type x y diameter vx vy omegaz", box=((0, 10), (0, 6)), flags="pp ff pp",
               n=None, z=True):
    lines = ["ITEM: TIMESTEP", str(step), "ITEM: NUMBER OF ATOMS", str(len(atoms) if n is None else n),
             f"ITEM: BOX BOUNDS {flags}".rstrip()]
    lines += [f"{lo} {hi}" for lo, hi in box]
    if z:
        lines.append("-0.5 0.5")
    lines.append(f"ITEM: ATOMS {columns}")
    lines += [" ".join(str(v) for v in row) for row in atoms]
    return "\n".join(lines) + "\n"


# id type x y diameter vx vy omegaz; type 2 = bottom wall, 3 = top wall
FRAME0 = [
    (7, 1, 2.0, 1.45, 1.0, 0.5, 0.0, 0.1),     # touches wall particle 1 (overlap 0.05)
    (1, 2, 2.0, 0.5, 1.0, 0.0, 0.0, 0.0),
    (2, 2, 3.0, 0.5, 1.0, 0.0, 0.0, 0.0),
    (4, 3, 2.0, 5.5, 1.0, 0.0, 0.0, 0.0),
    (5, 1, 9.8, 2.0, 1.2, 0.0, -1.0, 0.0),     # touches 9 across the periodic x boundary
    (9, 1, 0.7, 2.0, 1.0, 0.0, 0.0, 0.0),
]


def frame1_text():
    # other column order, an extra column, shifted positions (9 moves to the other side of x = 0)
    cols = "type id y x extra omegaz vy vx diameter"
    rows = [(1, 7, 1.5, 2.0, 42, 0, 0, 0, 1.0), (2, 1, 0.5, 2.0, 42, 0, 0, 0, 1.0), (2, 2, 0.5, 3.0, 42, 0, 0, 0, 1.0),
            (3, 4, 5.5, 2.0, 42, 0, 0, 0, 1.0), (1, 5, 2.0, 0.2, 42, 0, 0, 0, 1.2),
            (1, 9, 2.0, 10.9, 42, 0, 0, 0, 1.0)]
    return frame_text(500, rows, columns=cols)


@pytest.fixture()
def dump(tmp_path):
    path = tmp_path / "two.dump"
    path.write_text(frame_text(0, FRAME0) + frame1_text())
    return path


def test_import_maps_particles_walls_and_contacts(dump, tmp_path, capsys):
    out = tmp_path / "two.h5"
    assert main(["import", "lammps", str(dump), "-o", str(out), "--fixed-types", "2,3", "--friction", "0.4",
                 "--dt", "0.01"]) == 0
    assert "6 particles (2 bottom-wall, 1 top-wall), 2 frames" in capsys.readouterr().out
    with Trajectory(out) as traj:
        assert traj.n_frames == 2
        np.testing.assert_array_equal(traj.particle_array("lammps_id"), [1, 2, 4, 5, 7, 9])
        np.testing.assert_array_equal(traj.particle_array("id"), np.arange(6))
        np.testing.assert_array_equal(traj.particle_array("wall"), [1, 1, 2, 0, 0, 0])
        np.testing.assert_allclose(traj.particle_array("diameter"), [1, 1, 1, 1.2, 1, 1])
        assert traj.periodic == (True, False) and traj.box_size == (10.0, 6.0)
        np.testing.assert_array_equal(traj.steps, [0, 500])
        np.testing.assert_allclose(traj.times, [0.0, 5.0])
        np.testing.assert_allclose(traj.position(0)[4], [2.0, 1.45])
        np.testing.assert_allclose(traj.velocity(0)[3], [0.0, -1.0])
        np.testing.assert_allclose(traj.angular_velocity(0)[4], 0.1)
        np.testing.assert_allclose(traj.position(1)[5], [0.9, 2.0])          # x wrapped into the box
        c0, c1 = traj.contacts(0), traj.contacts(1)
        assert list(zip(c0["i"], c0["j"])) == [(0, 4), (3, 5)]
        np.testing.assert_allclose(c0["overlap"], [0.05, 1.1 - 0.9])
        assert list(zip(c1["i"], c1["j"])) == [(3, 5)]                          # 7 left the wall at frame 1
        np.testing.assert_allclose(c1["overlap"], [1.1 - 0.7])
        assert np.all(np.isnan(c0["force_n"]))
        _, _, e = traj.observable("elastic_energy")
        np.testing.assert_allclose(e, [0.05**2 + 0.2**2, 0.4**2])
        _, _, z = traj.observable("coordination")
        np.testing.assert_allclose(z, [3 / 3, 2 / 3])
        assert "kinetic_energy" in traj.observable_names()
        assert traj.file["parameters"].attrs["friction"] == 0.4
        assert analysis.scene_z_iso(traj) == (3, "/parameters friction = 0.4")
        scene = refdem.scene_from_text(traj.scene_text)   # a valid scene that records the box
        assert scene.box.size == (10.0, 6.0) and scene.box.periodic == (True, False)
        assert "friction = 0.4" in traj.scene_text


def test_analysis_runs_unchanged_on_an_import(dump, tmp_path, capsys):
    out = tmp_path / "two.h5"
    assert main(["import", "lammps", str(dump), "-o", str(out), "--fixed-types", "2,3", "--quiet"]) == 0
    assert main(["analyze", str(out), "--json", "--bootstrap", "0", "--min-tail", "1"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(analysis.JSON_KEYS) <= set(data)
    assert data["frames"] == 2 and data["spanning"] == "walls" and data["z_iso"] == 3
    assert "frictional" in data["z_iso_source"]
    assert main(["fragile", str(out), "--frame", "1", "--json"]) == 0
    sizes = json.loads(capsys.readouterr().out)["sizes"]
    assert [row[0] for row in sizes] == [3, 4, 5]


def test_periodic_override_scaled_positions_and_radius(tmp_path):
    rows = [(1, 1, 0.02, 0.5, 0.5), (2, 1, 0.97, 0.5, 0.6), (3, 1, 0.5, 0.5, 0.5)]
    path = tmp_path / "scaled.dump"
    path.write_text(frame_text(3, rows, columns="id type xs ys radius", box=((0, 20), (0, 10)), flags="", z=False))
    out = tmp_path / "scaled.h5"
    with pytest.raises(refdem.InputError, match="no boundary flags"):
        lammps.import_dump(path, out)
    lammps.import_dump(path, out, box_periodic="xy")
    with Trajectory(out) as traj:
        assert traj.periodic == (True, True)
        np.testing.assert_allclose(traj.position(0), [[0.4, 5.0], [19.4, 5.0], [10.0, 5.0]])
        np.testing.assert_allclose(traj.particle_array("diameter"), [1.0, 1.2, 1.0])
        c = traj.contacts(0)
        assert list(zip(c["i"], c["j"])) == [(0, 1)]
        np.testing.assert_allclose(c["overlap"], [1.1 - 1.0])     # minimum image across x = 0
        _, _, z = traj.observable("coordination")
        assert z[0] == pytest.approx(2 / 3)
        assert traj.file["parameters"].attrs["frictional"]
        assert np.isnan(traj.file["parameters"].attrs["friction"])
        assert "unknown" in traj.scene_text


def test_triclinic_tilt_is_a_lees_edwards_offset(tmp_path):
    # tilt xy = 3: the image above of (1, 0.3) sits at (4, 10.3), touching (4.2, 9.6)
    rows = [(1, 1, 1.0, 0.3, 1.0), (2, 1, 4.2, 9.6, 1.0)]
    text = ("ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS xy xz yz pp pp pp\n"
            "0.0 13.0 3.0\n0.0 10.0 0.0\n-0.5 0.5 0.0\nITEM: ATOMS id type x y diameter\n"
            + "\n".join(" ".join(map(str, r)) for r in rows) + "\n")
    path = tmp_path / "tilt.dump"
    path.write_text(text)
    out = tmp_path / "tilt.h5"
    lammps.import_dump(path, out)
    with Trajectory(out) as traj:
        assert traj.box_size == (10.0, 10.0)
        c = traj.contacts(0)
        assert list(zip(c["i"], c["j"])) == [(0, 1)]
        np.testing.assert_allclose(c["overlap"], [1.0 - np.hypot(0.2, 0.7)])
        _, _, tilt = traj.observable("box_tilt_xy")
        assert tilt[0] == 3.0


BAD_DUMPS = {
    "truncated atoms": (lambda: frame_text(0, FRAME0)[:-60], "ends after 4 of 6 atoms"),
    "truncated line": (lambda: frame_text(0, FRAME0)[:-20], "expected 8 values"),
    "truncated header": (lambda: frame_text(0, FRAME0)[:40], "truncated dump"),
    "missing column": (lambda: frame_text(0, [r[:4] for r in FRAME0], columns="id type x y"), "lacks diameter"),
    "not a number": (lambda: frame_text(0, [FRAME0[0], (1, 2, "abc", 0.5, 1, 0, 0, 0)]), ":11: not a number: 'abc'"),
    "wrong item": (lambda: frame_text(0, FRAME0).replace("NUMBER OF ATOMS", "NUMBER OF ENTRIES"),
                   ":3: expected 'ITEM: NUMBER OF ATOMS'"),
    "bad timestep": (lambda: frame_text(0, FRAME0).replace("TIMESTEP\n0", "TIMESTEP\nzero"),
                     ":2: expected the timestep"),
    "duplicate id": (lambda: frame_text(0, [FRAME0[0], FRAME0[0]]), "atom id 7 appears twice"),
    "other atoms": (lambda: frame_text(0, FRAME0) + frame_text(5, FRAME0[:-1]), "holds other atoms"),
    "steps decrease": (lambda: frame_text(10, FRAME0) + frame_text(5, FRAME0), "timestep 5 does not follow 10"),
    "diameter changes": (lambda: frame_text(0, FRAME0) + frame_text(5, [r[:4] + (2.0,) + r[5:] for r in FRAME0]),
                         "diameters change"),
    "empty": (lambda: "", "no frame in the dump"),
    "garbage": (lambda: "hello world\n", ":1: expected 'ITEM: TIMESTEP'"),
    "bad bounds": (lambda: frame_text(0, FRAME0, box=((0, 10), (6, 0))), "hi > lo"),
    "box too small": (lambda: frame_text(0, [(1, 1, 0.5, 0.5, 1.5)], columns="id type x y diameter",
                                         box=((0, 2), (0, 2)), flags="pp pp pp"),
                      "too small"),
}


@pytest.mark.parametrize("case", sorted(BAD_DUMPS))
def test_bad_dumps_one_line_exit_2(case, tmp_path, capsys):
    make, expected = BAD_DUMPS[case]
    path = tmp_path / "bad.dump"
    path.write_text(make())
    out = tmp_path / "bad.h5"
    code = main(["import", "lammps", str(path), "-o", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("refdem: error: "), err
    assert expected in err[0]
    assert not out.exists() and not (tmp_path / "bad.h5.part").exists()


def test_bad_options(dump, tmp_path, capsys):
    for argv, expected in ((["--fixed-types", "a,b"], "--fixed-types must be"),
                           (["--box-periodic", "z"], "--box-periodic must be"),
                           (["--friction", "-1"], "--friction must be"),
                           (["--fixed-types", "1,2,3"], "every atom is fixed")):
        code = main(["import", "lammps", str(dump), "-o", str(tmp_path / "x.h5"), *argv])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and expected in err[0], (argv, err)
    assert main(["import", "lammps", str(tmp_path / "nothere.dump"), "-o", str(tmp_path / "x.h5")]) == 2
    assert "no such file" in capsys.readouterr().err


# ----------------------------------------------------------------------------- real LAMMPS
LAMMPS_POUR = """# tiny 2D granular pour onto a floor of fixed disks (type 2); bidisperse 1 : 1.4
units lj
atom_style sphere
dimension 2
boundary p f p
comm_modify vel yes
region box block 0 16 0 24 -0.5 0.5 units box
create_box 3 box
lattice sq 1.0 origin 0.5 0.5 0.0
region floor block 0 16 0 1 -0.5 0.5 units box
create_atoms 2 region floor
lattice sq 0.4444444 origin 0.5 0.5 0.0
region bulk block 0 16 2 18 -0.5 0.5 units box
create_atoms 1 region bulk
set type 1 type/fraction 3 0.5 12345
set type 1 diameter 1.0
set type 3 diameter 1.4
set type 2 diameter 1.0
set group all density 1.0
velocity all create 0.1 4928 loop geom
group floor type 2
group free subtract all floor
velocity floor set 0 0 0
pair_style gran/hooke/history 2000.0 NULL 50.0 NULL 0.5 1
pair_coeff * *
neighbor 0.3 bin
neigh_modify delay 0
fix 1 free nve/sphere
fix 2 free gravity 1.0 vector 0 -1 0
fix 3 all enforce2d
timestep 0.001
compute pl all pair/local dist
compute pi all property/local patom1 patom2
dump 1 all custom 2000 pour.dump id type x y diameter vx vy omegaz mass
dump_modify 1 format float %.17g
dump 2 all local 2000 pairs.dump c_pi[1] c_pi[2] c_pl
dump_modify 2 format float %.17g
run 16000
"""


def _lammps_binary():
    return shutil.which("lmp") or shutil.which("lmp_serial")


def _lammps_pairs(path):
    """{step: (K, 3) array of id1 id2 distance} from a dump local file."""
    out = {}
    blocks = path.read_text().split("ITEM: TIMESTEP")[1:]
    for block in blocks:
        lines = block.strip().splitlines()
        step, n = int(lines[0]), int(lines[2])
        header = next(k for k, line in enumerate(lines) if line.startswith("ITEM: ENTRIES"))
        rows = np.array([line.split() for line in lines[header + 1:header + 1 + n]], dtype=float)
        out[step] = rows.reshape(-1, 3)
    return out


@pytest.mark.skipif(_lammps_binary() is None, reason="no LAMMPS binary (lmp or lmp_serial) on PATH")
def test_real_lammps_pour_round_trip(tmp_path, capsys):
    (tmp_path / "in.pour").write_text(LAMMPS_POUR)
    proc = subprocess.run([_lammps_binary(), "-in", "in.pour", "-log", "none", "-screen", "none"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    if proc.returncode != 0 or not (tmp_path / "pour.dump").exists():
        pytest.skip(f"this LAMMPS cannot run the pour (no GRANULAR package?): {proc.stdout[-300:]}")
    out = tmp_path / "pour.h5"
    assert main(["import", "lammps", str(tmp_path / "pour.dump"), "-o", str(out), "--fixed-types", "2",
                 "--friction", "0.5", "--dt", "0.001", "--quiet"]) == 0
    pairs = _lammps_pairs(tmp_path / "pairs.dump")
    with Trajectory(out) as traj:
        lid = traj.particle_array("lammps_id")
        diameter = traj.particle_array("diameter")
        wall = traj.particle_array("wall")
        assert traj.n_frames == 9 and np.all(wall[traj.particle_array("lammps_type") == 2] == 1)
        assert np.all(wall[traj.particle_array("lammps_type") != 2] == 0)
        with h5py.File(out, "r") as f:
            mass = f["particles/all/mass"][()]
        assert mass == pytest.approx(np.pi / 6 * diameter**3)       # LAMMPS: density x sphere volume
        in_contact = 0
        for k, step in enumerate(traj.steps):
            rows = pairs[int(step)]
            a = np.searchsorted(lid, rows[:, 0].astype(np.int64))
            b = np.searchsorted(lid, rows[:, 1].astype(np.int64))
            touching = rows[:, 2] < 0.5 * (diameter[a] + diameter[b])
            reference = set(zip(np.minimum(a, b)[touching].tolist(), np.maximum(a, b)[touching].tolist()))
            c = traj.contacts(k)
            assert set(zip(c["i"].tolist(), c["j"].tolist())) == reference, f"frame {k}"
            in_contact += len(reference)
        assert in_contact > 1000
        _, _, z = traj.observable("coordination")
        assert z[-1] > 2.0                                          # a settled pile
    assert main(["analyze", str(out), "--json", "--bootstrap", "0"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["frames"] == 9 and data["spanning"] == "none" and data["z_iso"] == 3
    assert data["samples"] == 9 * int(np.sum(wall == 0))
