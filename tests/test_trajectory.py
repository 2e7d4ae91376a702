"""HDF5 trajectories: layout, determinism, restart bit-identity, a killed run stays readable."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from refdem.cli.main import main
from refdem.io.h5md import Trajectory

SCENE = """
name = "restart-test"
[domain]
size = [20.0, 20.0]
[particles]
count = 150
size_ratio = 1.4
speed = 1.0
seed = 7
[contact]
kn = 5000.0
restitution = 0.7
friction = 0.5
kt_over_kn = 0.2857142857142857
[time]
dt_over_tc = 0.02
steps = 600
[output]
every = 50
"""


@pytest.fixture
def scene_file(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(SCENE)
    return path


def datasets(path):
    """Every dataset of a file as name -> bytes (attributes of the root aside)."""
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()].tobytes() if obj.dtype.kind != "O" else str(obj[()])
        f.visititems(visit)
    return out


def test_layout(scene_file, tmp_path):
    out = tmp_path / "a.h5"
    assert main(["run", str(scene_file), "-o", str(out), "--quiet"]) == 0
    with h5py.File(out, "r") as f:
        assert list(f["h5md"].attrs["version"]) == [1, 1]
        assert f["h5md/creator"].attrs["name"] == "refdem"
        assert f["particles/all/box"].attrs["dimension"] == 2
        n = 150
        frames = 600 // 50 + 1
        assert f["particles/all/position/value"].shape == (frames, n, 2)
        assert f["particles/all/velocity/value"].shape == (frames, n, 2)
        assert f["particles/all/angular_velocity/value"].shape == (frames, n)
        assert list(f["particles/all/position/step"][()]) == list(range(0, 601, 50))
        assert f["particles/all/id"].shape == (n,)
        for name in ("kinetic_energy", "rotational_energy", "elastic_energy", "elastic_energy_physical",
                     "dissipated_energy", "coordination", "stress"):
            assert f[f"observables/{name}/value"].shape[0] == frames, name
        assert f["observables/stress/value"].shape == (frames, 2, 2)
        assert "restart-test" in f["parameters/scene"][()].decode()
        assert int(f.attrs["open_for_writing"]) == 0  # closed by its writer
        offset = f["contacts/offset"][()]
        assert offset.shape == (frames + 1,) and offset[0] == 0 and np.all(np.diff(offset) >= 0)
        i, j = f["contacts/i"][()], f["contacts/j"][()]
        assert np.all(i < j)
        for name in ("overlap", "force_n", "force_t", "spring_t", "sliding"):
            assert f[f"contacts/{name}"].shape == i.shape
        assert np.all(f["contacts/overlap"][()] > 0)
    # the elastic energy of a frame is the sum of its overlaps squared
    with Trajectory(out) as traj:
        k = traj.n_frames - 1
        c = traj.contacts(k)
        assert traj.observable("elastic_energy")[2][k] == pytest.approx(np.sum(c["overlap"] ** 2), rel=1e-12)


def test_same_scene_same_bytes(scene_file, tmp_path):
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    main(["run", str(scene_file), "-o", str(a), "--quiet"])
    main(["run", str(scene_file), "-o", str(b), "--quiet"])
    assert datasets(a) == datasets(b)


def test_restart_is_bit_identical(scene_file, tmp_path):
    full, part, cont = tmp_path / "full.h5", tmp_path / "part.h5", tmp_path / "cont.h5"
    main(["run", str(scene_file), "-o", str(full), "--quiet"])
    main(["run", str(scene_file), "-o", str(part), "--steps", "250", "--quiet"])
    main(["run", "--restart", str(part), "--steps", "350", "-o", str(cont), "--quiet"])
    # in place as well: append to the file itself
    assert main(["run", "--restart", str(part), "--steps", "350", "--quiet"]) == 0
    ref = datasets(full)
    for path in (cont, part):
        got = datasets(path)
        for name in ref:
            if name.startswith("restart") or name == "parameters/scene":
                continue
            if name.startswith("particles/all/") and name.split("/")[2] in ("id", "diameter", "mass", "wall", "box"):
                assert got[name] == ref[name], name
                continue
            assert got[name] == ref[name], name


def test_file_of_an_older_refdem_is_continued_bit_for_bit(scene_file, tmp_path):
    """A trajectory written before the two-phase commit (its /restart has no frame index and
    no checksums) is continued in place, and the result equals one uninterrupted run."""
    full, old = tmp_path / "full.h5", tmp_path / "old.h5"
    main(["run", str(scene_file), "-o", str(full), "--quiet"])
    main(["run", str(scene_file), "-o", str(old), "--steps", "250", "--quiet"])
    with h5py.File(old, "r+") as f:
        for key in ("frame", "checksum", "frame_checksum"):
            if key in f["restart"].attrs:
                del f["restart"].attrs[key]
    assert main(["run", "--restart", str(old), "--steps", "350", "--quiet"]) == 0
    ref, got = datasets(full), datasets(old)
    for name in ref:
        if name.startswith("restart") or name == "parameters/scene":
            continue
        assert got[name] == ref[name], name


def test_series_of_one_sampling_share_their_step_and_time(scene_file, tmp_path):
    """The frame's series share the position's step and time datasets, the observables the first
    observable's: hard links, one dataset each, with one row per frame (per observable row)."""
    out = tmp_path / "a.h5"
    main(["run", str(scene_file), "-o", str(out), "--quiet"])
    with h5py.File(out, "r") as f:
        frames = int(f.attrs["frames"])
        for part in ("step", "time"):
            owner = f[f"particles/all/position/{part}"]
            assert owner.shape == (frames,)
            for series in ("particles/all/velocity", "particles/all/angular_velocity", "contacts"):
                assert f[f"{series}/{part}"] == owner, series
            observables = list(f["observables"])
            first = f[f"observables/{observables[0]}/{part}"]
            assert first.shape == (int(f.attrs["observable_rows"]),)
            assert all(f[f"observables/{name}/{part}"] == first for name in observables)
            assert first != owner


def _unshare(path):
    """Give every series of a trajectory its own step and time datasets (the layout of earlier versions)."""
    from refdem.io.h5md import _append, _growable

    with h5py.File(path, "r+") as f:
        groups = [f[name] for name in ("particles/all/velocity", "particles/all/angular_velocity", "contacts")]
        groups += [f["observables"][name] for name in list(f["observables"])[1:]]
        for g in groups:
            for part, dtype in (("step", np.int64), ("time", np.float64)):
                data = g[part][()]
                del g[part]
                _append(_growable(g, part, (), dtype, chunk_rows=256), data)


def test_a_file_with_a_step_dataset_per_series_is_continued_bit_for_bit(scene_file, tmp_path):
    full, old = tmp_path / "full.h5", tmp_path / "old.h5"
    main(["run", str(scene_file), "-o", str(full), "--quiet"])
    main(["run", str(scene_file), "-o", str(old), "--steps", "250", "--quiet"])
    _unshare(old)
    assert main(["run", "--restart", str(old), "--steps", "350", "--quiet"]) == 0
    with h5py.File(full, "r") as f, h5py.File(old, "r") as g:
        assert g["particles/all/velocity/step"] != g["particles/all/position/step"]
        names = ["particles/all/position", "particles/all/velocity", "particles/all/angular_velocity", "contacts"]
        names += [f"observables/{name}" for name in f["observables"]]
        for name in names:
            for part in ("step", "time"):
                assert g[f"{name}/{part}"][()].tobytes() == f[f"{name}/{part}"][()].tobytes(), (name, part)
        for name in f["observables"]:
            assert g[f"observables/{name}/value"][()].tobytes() == f[f"observables/{name}/value"][()].tobytes()


def test_restart_needs_steps_and_valid_file(tmp_path, capsys):
    bogus = tmp_path / "bogus.h5"
    bogus.write_bytes(b"not hdf5 at all")
    assert main(["run", "--restart", str(bogus), "--steps", "10"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a readable HDF5 file" in err
    assert main(["run", "--restart", str(bogus)]) == 2


@pytest.mark.slow
def test_killed_run_leaves_readable_frames(tmp_path):
    scene = tmp_path / "long.toml"
    scene.write_text(SCENE.replace("steps = 600", "steps = 2000000").replace("every = 50", "every = 20"))
    out = tmp_path / "killed.h5"
    proc = subprocess.Popen([sys.executable, "-m", "refdem", "run", str(scene), "-o", str(out), "--quiet"])
    # the writer holds the file open (HDF5 file locking), so wait a while and kill it mid-run
    time.sleep(8.0)
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with Trajectory(out) as traj:
        assert traj.n_frames >= 5
        last = traj.n_frames - 1
        assert np.all(np.isfinite(traj.position(last)))
        traj.contacts(last)
    # and the killed file can be continued
    assert main(["run", "--restart", str(out), "--steps", "20", "-o", str(tmp_path / "more.h5"), "--quiet"]) == 0


def test_info(scene_file, tmp_path, capsys):
    out = tmp_path / "a.h5"
    main(["run", str(scene_file), "-o", str(out), "--quiet", "--steps", "100"])
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "150 particles" in text and "kinetic_energy" in text


def test_a_file_held_by_a_running_job_is_neither_rebuilt_nor_appended_to(scene_file, tmp_path, capsys,
                                                                         monkeypatch):
    """A trajectory another writer holds (its lock taken, marked open, as a running job's is):
    ``--restart`` stops with one line naming the running job and leaves the file's bytes alone,
    also where HDF5's own file locking is off (network file systems)."""
    import fcntl

    monkeypatch.setenv("HDF5_USE_FILE_LOCKING", "FALSE")

    out = tmp_path / "busy.h5"
    main(["run", str(scene_file), "-o", str(out), "--steps", "100", "--quiet"])
    with h5py.File(out, "r+") as f:
        f.attrs["open_for_writing"] = 1
    before = out.read_bytes()
    with open(out, "rb") as held:
        fcntl.flock(held.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        capsys.readouterr()
        assert main(["run", "--restart", str(out), "--steps", "50", "--quiet"]) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "another process" in err, err
    assert out.read_bytes() == before and not out.with_name(out.name + ".rebuild").exists()


def test_progress_makes_no_estimate_from_the_first_steps():
    """The first steps of a run carry its start-up (a first compile): the bar gives no time left
    before 1 % of the steps, and the steps' own rate after."""
    import io

    from refdem.io.progress import ProgressBar

    out = io.StringIO()
    bar = ProgressBar(1000, 10, label="t", delay=0.0, stream=out)
    bar(1)
    bar.start -= 100.0  # 100 s more have passed
    bar(500)
    first, second = out.getvalue().splitlines()
    assert "estimating time left" in first and "s left" not in first.replace("time left", "")
    assert second.endswith(" s left") and float(second.split(",")[-1].split()[0]) == pytest.approx(100.0, rel=0.01)
