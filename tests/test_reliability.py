"""Hostile input that must end in one line: the scenes, analysis inputs and dumps of issue #13's
measurements, and the wall labels of imported LAMMPS dumps with headroom above the top wall."""

import numpy as np
import pytest

from refdem.cli.main import main
from refdem.io import lammps
from refdem.io.h5md import Trajectory

BASE = """
name = "hostile"
[domain]
size = [20.0, 20.0]
[particles]
count = 40
size_ratio = 1.4
seed = 7
[contact]
kn = 5000.0
restitution = 0.7
friction = 0.5
kt_over_kn = 0.2857142857142857
[time]
dt_over_tc = 0.02
steps = 20
[output]
every = 10
"""

HOSTILE = {
    "count 1e12": (("count = 40", "count = 1000000000000"), "GB of memory"),
    "count 1e20": (("count = 40", "count = 100000000000000000000"), "GB of memory"),
    "size 1e300": (("size = [20.0, 20.0]", "size = [1e300, 20.0]"), "times the smallest diameter"),
    "diameter 1e200": (("seed = 7\n", "seed = 7\ndiameter = 1e200\n"), "exceeds the box"),
    "kn 1e300": (("kn = 5000.0", "kn = 1e300"), "[contact].kn"),
    "kn 1e100": (("kn = 5000.0", "kn = 1e100"), "would not move in float64"),
    "friction 1e308": (("friction = 0.5", "friction = 1e308"), "[contact].friction"),
    "steps 1e13": (("steps = 20", "steps = 10000000000000"), "of the run's duration"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_scene_values_are_refused(case, tmp_path, capsys):
    (old, new), message = HOSTILE[case]
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace(old, new))
    assert main(["run", str(path), "-o", str(tmp_path / "o.h5"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("refdem: error: ") and message in err, err
    assert not (tmp_path / "o.h5").exists()


@pytest.mark.parametrize("content", [b"\x89PNG\r\n\x1a\n\x00\x00binary", "name = \"caf\xe9\"\n".encode("latin-1"),
                                     ("[domain]\nsize = " + "[" * 5000 + "]" * 5000 + "\n").encode()])
def test_binary_latin1_and_deep_scenes(content, tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_bytes(content)
    assert main(["run", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ("not UTF-8" in err or "nested too deeply" in err), err


@pytest.mark.parametrize("name, stem", [("", "scene"), ("../../x", "_.._x"), (".hidden", "hidden"), ("a b/c", "a_b_c")])
def test_scene_names_become_safe_file_names(name, stem, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace('name = "hostile"', f'name = "{name}"'))
    assert main(["run", str(path), "--quiet", "--steps", "1"]) == 0
    assert (tmp_path / f"{stem}.h5").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["s.toml", f"{stem}.h5"])


def test_trajectory_without_observables_is_one_line(tmp_path, capsys):
    import h5py

    path = tmp_path / "t.h5"
    scene = tmp_path / "s.toml"
    scene.write_text(BASE)
    assert main(["run", str(scene), "-o", str(path), "--quiet"]) == 0
    with h5py.File(path, "r+") as f:
        del f["observables"]
    for argv in (["info", str(path)], ["analyze", str(path)]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "/observables is missing" in err


@pytest.mark.parametrize("values, message", [(["5"], "all 1 values are equal"), (["3"] * 100, "all 100 values are equal"),
                                             ([str(v) for v in range(1, 31)], "holds 30 samples")])
def test_powerlaw_refuses_degenerate_data(values, message, tmp_path, capsys):
    path = tmp_path / "x.txt"
    path.write_text("\n".join(values) + "\n")
    assert main(["powerlaw", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_powerlaw_flags_a_small_tail(tmp_path, capsys):
    rng = np.random.default_rng(1)
    path = tmp_path / "x.txt"
    path.write_text("\n".join(str(v) for v in rng.pareto(1.5, 30) + 1) + "\n")
    assert main(["powerlaw", str(path), "--min-tail", "10"]) == 0
    assert "warning: the fit rests on" in capsys.readouterr().out


# ----------------------------------------------------------------------------- LAMMPS
def _frame(step, rows, box_y):
    lines = ["ITEM: TIMESTEP", str(step), "ITEM: NUMBER OF ATOMS", str(len(rows)), "ITEM: BOX BOUNDS pp ff pp",
             "0 10", f"0 {box_y}", "-0.5 0.5", "ITEM: ATOMS id type x y diameter"]
    lines += [" ".join(str(v) for v in row) for row in rows]
    return "\n".join(lines) + "\n"


def _packing():
    """Bottom wall (type 2) at y = 0.5, top wall (type 3) at y = 5.5, free disks between: height 6."""
    rows, k = [], 1
    for x in range(10):
        rows.append((k, 2, x + 0.5, 0.5, 1.0))
        rows.append((k + 1, 3, x + 0.5, 5.5, 1.0))
        k += 2
    for x in range(10):
        for y in (1.5, 2.5, 3.5, 4.5):
            rows.append((k, 1, x + 0.5, y, 1.0))
            k += 1
    return rows


@pytest.mark.parametrize("types", ["2,3", "2"])
def test_walls_are_labelled_by_their_atoms_not_the_box(types, tmp_path, capsys):
    """A box twice the packing's height (headroom above the top wall): 10 bottom, 10 top wall atoms.
    With one fixed type holding both rows (``--fixed-types 2`` after relabelling) the split is the same."""
    rows = _packing()
    if types == "2":
        rows = [(i, 2 if t == 3 else t, x, y, d) for i, t, x, y, d in rows]
    dump = tmp_path / "tall.dump"
    dump.write_text(_frame(0, rows, 12.0) + _frame(100, rows, 12.0))
    out = tmp_path / "tall.h5"
    assert main(["import", "lammps", str(dump), "-o", str(out), "--fixed-types", types]) == 0
    assert "(10 bottom-wall, 10 top-wall)" in capsys.readouterr().out
    with Trajectory(out) as traj:
        wall = traj.particle_array("wall")
        y = traj.position(0)[:, 1]
    assert np.all(y[wall == 1] < 1.0) and np.all(y[wall == 2] > 5.0)


def test_wall_labels_single_row():
    y = np.array([0.5, 0.5, 2.0, 3.0])
    fixed = np.array([True, True, False, False])
    assert lammps.wall_labels(y, fixed).tolist() == [1, 1, 0, 0]
    assert lammps.wall_labels(10 - y, fixed).tolist() == [2, 2, 0, 0]


@pytest.mark.parametrize("cut", ["mid-atoms", "mid-line", "mid-header"])
def test_cut_dump_keeps_its_complete_frames(cut, tmp_path, capsys):
    rows = _packing()
    text = _frame(0, rows, 12.0) + _frame(100, rows, 12.0)
    last = _frame(200, rows, 12.0)
    if cut == "mid-atoms":
        last = last[: last.index("ITEM: ATOMS") + 200]
        last = last[: last.rindex("\n") + 1]
    elif cut == "mid-line":
        last = last[: last.index("ITEM: ATOMS") + 205]
    else:
        last = last[: last.index("ITEM: BOX")]
    dump = tmp_path / "cut.dump"
    dump.write_text(text + last)
    out = tmp_path / "cut.h5"
    assert main(["import", "lammps", str(dump), "-o", str(out), "--fixed-types", "2,3"]) == 0
    captured = capsys.readouterr()
    assert "2 frames" in captured.out
    assert captured.err.count("\n") == 1 and "refdem: warning: " in captured.err and "cut.dump:" in captured.err
    assert "imported the 2 complete frames" in captured.err
    with Trajectory(out) as traj:
        assert list(traj.steps) == [0, 100]


def test_cut_first_frame_is_an_error(tmp_path, capsys):
    text = _frame(0, _packing(), 12.0)
    dump = tmp_path / "cut.dump"
    dump.write_text(text[: len(text) // 2])
    assert main(["import", "lammps", str(dump), "-o", str(tmp_path / "x.h5")]) == 2
    assert "truncated dump" in capsys.readouterr().err
