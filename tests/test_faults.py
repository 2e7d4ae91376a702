"""Fault injection: kill -9, SIGTERM and SIGINT at random instants of a run, a full disk (a real
tmpfs when mounting is allowed, else an injected ENOSPC), random corruption of a copy, a lost
tail, scene fuzzing (hypothesis) and a killed MPI rank.

Every case must end in a clean error or a correct result: the file opens, every frame it
reports reads back as written, the restart state continues the run bit for bit, and nothing
prints a traceback. ``REFDEM_FAULT_CASES=N`` multiplies the number of random cases (the
counts of docs/reliability.md come from ``REFDEM_FAULT_CASES=5``); with
``REFDEM_FAULT_REPORT=FILE`` the counts are appended to FILE as JSON lines.
"""

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import refdem
from refdem.cli.main import main
from refdem.errors import InputError
from refdem.io.h5md import GuardedFile, Trajectory
from refdem.io.verify import verify

ROOT = Path(__file__).resolve().parents[1]
SCALE = max(1, int(os.environ.get("REFDEM_FAULT_CASES", "1")))
STEPS = 400

SCENE = """
name = "faults"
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
steps = 400
[output]
every = 2
"""


def report(kind, **counts):
    path = os.environ.get("REFDEM_FAULT_REPORT")
    if path:
        with open(path, "a") as fh:
            fh.write(json.dumps({"test": kind, **counts}) + "\n")
    print(kind, counts)


def datasets(path):
    """Every dataset but the restart groups, as bytes."""
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset) and not name.startswith("restart"):
                out[name] = obj[()].tobytes() if obj.dtype.kind != "O" else str(obj[()])
        f.visititems(visit)
    return out


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("faults") / "scene.toml"
    path.write_text(SCENE)
    return path


#: the scene of the MPI runs: the same disks, a hundred times the steps and a frame every 200 steps,
#: so that a signal sent 2 s after the file appeared finds the ranks stepping, not already ending
#: (the 400 steps of SCENE take well under 2 s on two ranks; after its last step a rank has left
#: the signal handlers and the watch, and a signal then is not the run's to handle)
MPI_SCENE = SCENE.replace("steps = 400", "steps = 40000").replace("every = 2\n", "every = 200\n")
assert "steps = 40000" in MPI_SCENE and "every = 200\n" in MPI_SCENE


@pytest.fixture(scope="module")
def mpi_scene_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("faults_mpi") / "scene.toml"
    path.write_text(MPI_SCENE)
    return path


@pytest.fixture(scope="module")
def mpi_reference(mpi_scene_file):
    """The uninterrupted serial run of the MPI scene: (path, its datasets)."""
    out = mpi_scene_file.with_name("reference.h5")
    assert main(["run", str(mpi_scene_file), "-o", str(out), "--quiet"]) == 0
    return out, datasets(out)


@pytest.fixture(scope="module")
def reference_run(scene_file):
    """The uninterrupted run, and its wall time in seconds."""
    out = scene_file.with_name("reference.h5")
    start = time.perf_counter()
    assert main(["run", str(scene_file), "-o", str(out), "--quiet"]) == 0
    return out, datasets(out), time.perf_counter() - start


@pytest.fixture(scope="module")
def reference(reference_run):
    """The uninterrupted run: (path, its datasets)."""
    return reference_run[:2]


@pytest.fixture(scope="module")
def run_seconds(reference_run):
    """How long the run takes (the random instants of a signal fall inside it)."""
    return reference_run[2]


def env():
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    return e


def start_run(scene, out, *extra):
    return subprocess.Popen([sys.executable, "-m", "refdem", "run", str(scene), "-o", str(out), "--quiet", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(), cwd=out.parent)


def continue_and_compare(path, reference, tmp_path, tag):
    """Continue ``path`` to the reference's last step; True when the result equals the reference bit for bit."""
    with Trajectory(path) as traj:
        last = int(traj.steps[-1]) if traj.n_frames else None
    if last is None:
        return False
    with Trajectory(reference[0]) as traj:
        end = int(traj.steps[-1])
    cont = tmp_path / f"cont-{tag}.h5"
    if last < end:
        assert main(["run", "--restart", str(path), "--steps", str(end - last), "-o", str(cont), "--quiet"]) == 0
    else:
        shutil.copyfile(path, cont)
    got, ref = datasets(cont), reference[1]
    return got.keys() == ref.keys() and all(got[k] == ref[k] for k in ref)


def check_interrupted_file(path, capsys=None):
    """The file opens; every frame reads; verify reports no damage. Returns the verify report."""
    r = verify(path)
    assert not r["damaged_frames"] and not r["damaged_datasets"], r
    assert r["continuable"], r
    with Trajectory(path) as traj:
        for k in range(traj.n_frames):
            assert np.all(np.isfinite(traj.position(k)))
            traj.contacts(k)
    return r


# ----------------------------------------------------------------------------- signals
@pytest.mark.slow
@pytest.mark.parametrize("sig, cases", [(signal.SIGKILL, 4), (signal.SIGTERM, 1), (signal.SIGINT, 1)])
def test_signal_at_random_instants(sig, cases, scene_file, reference, run_seconds, tmp_path):
    """Kill a run at seeded random instants while it writes a frame every 2 steps; the file keeps every
    committed frame and ``--restart`` continues it bit for bit. SIGTERM/SIGINT: one line, 143/130.
    The instants are drawn within the run's own duration (measured by the reference run)."""
    rng = np.random.default_rng(int(sig) * 1000 + 13)
    tried = clean = lost = finished = before_first = 0
    for case in range(cases * SCALE):
        out = tmp_path / f"run-{case}.h5"
        proc = start_run(scene_file, out)
        while not out.exists() and proc.poll() is None:
            time.sleep(0.02)
        time.sleep(float(rng.uniform(0.05, 0.8 * run_seconds)))
        if proc.poll() is not None:
            finished += 1
            proc.communicate()
            continue
        tried += 1
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
        if sig != signal.SIGKILL and proc.returncode == -int(sig):
            # the signal came as the process ended, after ``refdem run`` had restored the default
            # handlers: the run must then be complete in the file
            r = verify(out)
            with Trajectory(out) as traj:
                assert r["intact"] and int(traj.steps[-1]) == STEPS, (r, err)
            finished += 1
            continue
        if sig != signal.SIGKILL:
            assert proc.returncode == 128 + int(sig), err
            assert err.count("\n") == 1 and err.startswith(f"refdem: interrupted by {signal.Signals(sig).name}"), err
            assert "continue with: refdem run --restart" in err
        else:
            assert proc.returncode == -signal.SIGKILL
        try:
            with Trajectory(out) as traj:
                frames = traj.n_frames
        except InputError as exc:  # killed while the empty layout was written: no frame was ever committed
            assert "is not a refdem trajectory" in str(exc) or "not a readable HDF5 file" in str(exc), exc
            before_first += 1
            continue
        if frames == 0:
            before_first += 1
            continue
        check_interrupted_file(out)
        if continue_and_compare(out, reference, tmp_path, case):
            clean += 1
        else:
            lost += 1
    report(f"signal {signal.Signals(sig).name}", tried=tried, bit_identical=clean, lost=lost,
           finished_before=finished, before_first_frame=before_first)
    assert lost == 0
    assert tried >= 1


def test_interrupt_is_held_until_the_frame_is_written(scene_file, tmp_path, monkeypatch):
    """A SIGTERM that arrives while a frame is written lands after the frame is committed."""
    from refdem.io import h5md as io_h5md

    calls = []
    original = io_h5md.TrajectoryWriter._write_frame

    def write_and_signal(self, sim, observables):
        if self.committed == 3:
            os.kill(os.getpid(), signal.SIGTERM)  # held back until the frame is written
            calls.append(self.committed)
        original(self, sim, observables)

    monkeypatch.setattr(io_h5md.TrajectoryWriter, "_write_frame", write_and_signal)
    out = tmp_path / "held.h5"
    assert main(["run", str(scene_file), "-o", str(out), "--quiet", "--steps", "40"]) == 143
    assert calls == [3]
    r = verify(out)
    assert r["intact"] and r["frames_readable"] == 4


def test_signal_is_recorded_and_raised_at_the_next_check():
    """The first SIGTERM is only recorded (nothing raises inside compiled code); check() raises it; a
    second one raises at once; insist=False (the MPI ranks) never raises from the handler."""
    from refdem.cli.main import StopSignals, interrupt_in
    from refdem.errors import Interrupted

    with StopSignals() as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)
        assert stop.signum == signal.SIGTERM
        with pytest.raises(Interrupted):
            stop.check()
        with pytest.raises(Interrupted):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
    with StopSignals(insist=False) as stop:
        for sig in (signal.SIGINT, signal.SIGTERM):
            os.kill(os.getpid(), sig)
            time.sleep(0.01)
        assert stop.signum == signal.SIGTERM
    try:  # numba turns an exception raised in a callback into a SystemError: the interrupt is found behind it
        try:
            raise Interrupted(signal.SIGINT)
        except Interrupted as inner:
            raise SystemError("returned a result with an exception set") from inner
    except SystemError as exc:
        assert interrupt_in(exc).signum == signal.SIGINT
    assert interrupt_in(SystemError("other")) is None


# ----------------------------------------------------------------------------- disk full
def _mount_tmpfs(folder, size):
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    folder.mkdir()
    result = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                            capture_output=True)
    return result.returncode == 0


@pytest.mark.slow
def test_full_disk_tmpfs(scene_file, reference, tmp_path):
    """A real ENOSPC: a run onto a 1 MB tmpfs stops with one line and exit 4; the file keeps only complete
    frames; continued elsewhere it is the uninterrupted run; a --restart -o copy onto the full disk fails cleanly."""
    small = tmp_path / "small"
    if not _mount_tmpfs(small, "1m"):
        pytest.skip("cannot mount a tmpfs here (not root); test_full_disk_injected covers ENOSPC")
    try:
        out = small / "full.h5"
        result = subprocess.run([sys.executable, "-m", "refdem", "run", str(scene_file), "-o", str(out)],
                                capture_output=True, text=True, env=env(), timeout=300)
        assert result.returncode == 4, result.stderr
        lines = [line for line in result.stderr.splitlines() if not line.startswith("faults: ")]  # progress bar
        assert len(lines) == 1 and "No space left on device" in lines[0], result.stderr
        assert "continue with: refdem run --restart" in result.stderr
        assert "trajectory:" not in result.stdout  # no summary claiming success
        r = check_interrupted_file(out)
        assert r["frames_readable"] >= 5
        # appending in place on the full disk: the same clean stop, nothing lost
        again = subprocess.run([sys.executable, "-m", "refdem", "run", "--restart", str(out), "--steps", "100"],
                               capture_output=True, text=True, env=env(), timeout=300)
        assert again.returncode == 4 and again.stderr.count("\n") == 1, again.stderr
        assert check_interrupted_file(out)["frames_readable"] >= r["frames_readable"]
        # a copy onto the full disk
        copy = subprocess.run([sys.executable, "-m", "refdem", "run", "--restart", str(out), "--steps", "10", "-o",
                               str(small / "copy.h5")], capture_output=True, text=True, env=env(), timeout=300)
        assert copy.returncode == 4 and copy.stderr.count("\n") == 1, copy.stderr
        assert sorted(p.name for p in small.iterdir()) == ["full.h5"]
        saved = tmp_path / "saved.h5"
        shutil.copyfile(out, saved)
    finally:
        subprocess.run(["umount", str(small)], capture_output=True)
    assert continue_and_compare(saved, reference, tmp_path, "tmpfs")
    report("disk full (tmpfs)", tried=3, clean_errors=3, lost=0)


@pytest.mark.slow
def test_full_disk_injected(scene_file, reference, tmp_path, monkeypatch, capsys):
    """ENOSPC injected into the writer's low-level write after a seeded random number of bytes."""
    rng = np.random.default_rng(5)
    tried = lost = before_first = 0
    real_write = GuardedFile._write
    for case in range(3 * SCALE):
        budget = {"left": int(rng.integers(100_000, 3_000_000))}

        def write(self, view, budget=budget):
            budget["left"] -= len(view)
            if budget["left"] < 0:
                raise OSError(errno.ENOSPC, "No space left on device")
            real_write(self, view)

        monkeypatch.setattr(GuardedFile, "_write", write)
        out = tmp_path / f"enospc-{case}.h5"
        code = main(["run", str(scene_file), "-o", str(out), "--quiet"])
        monkeypatch.setattr(GuardedFile, "_write", real_write)
        err = capsys.readouterr().err
        tried += 1
        assert code == 4 and err.count("\n") == 1 and "No space left on device" in err, err
        with Trajectory(out) as traj:
            if traj.n_frames == 0:  # the disk was full before the first frame: a clean stop, nothing to keep
                before_first += 1
                continue
        check_interrupted_file(out)
        if not continue_and_compare(out, reference, tmp_path, f"enospc-{case}"):
            lost += 1
    report("disk full (injected ENOSPC)", tried=tried, clean_errors=tried, lost=lost, before_first_frame=before_first)
    assert lost == 0


# ----------------------------------------------------------------------------- corruption
@pytest.fixture(scope="module")
def small_trajectory(scene_file):
    out = scene_file.with_name("small.h5")
    assert main(["run", str(scene_file), "-o", str(out), "--quiet", "--steps", "60"]) == 0
    return out


def read_everything(path):
    """Every frame, contact table and observable through Trajectory; InputError is a clean refusal."""
    out = {}
    with Trajectory(path) as traj:
        out["scene"] = traj.scene_text
        for name in ("id", "diameter", "mass", "wall"):
            out[name] = traj.particle_array(name)
        for k in range(traj.n_frames):
            out[f"position {k}"] = traj.position(k)
            out[f"velocity {k}"] = traj.velocity(k)
            out[f"omega {k}"] = traj.angular_velocity(k)
            for column, value in traj.contacts(k).items():
                out[f"contacts {k} {column}"] = value
        for name in traj.observable_names():
            out[f"obs {name}"] = traj.observable(name)[2]
        out["restart"] = traj.restart_data()
    return out


def same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return np.array_equal(np.asarray(a), np.asarray(b)) if not isinstance(a, str) else a == b


@pytest.mark.slow
def test_random_corruption_is_reported_or_harmless(small_trajectory, tmp_path, capsys):
    """Random 256-byte and 4 KB overwrites of a copy: every command ends cleanly (exit 0, 1 or 2, no
    traceback); what reads without an error is what was written, apart from the counted exceptions."""
    original = read_everything(small_trajectory)
    size = small_trajectory.stat().st_size
    rng = np.random.default_rng(11)
    tried = refused = harmless = silent = 0
    for case in range(30 * SCALE):
        path = tmp_path / f"corrupt-{case}.h5"
        shutil.copyfile(small_trajectory, path)
        length = 4096 if case % 5 == 0 else 256
        offset = int(rng.integers(0, size - length))
        with open(path, "r+b") as fh:
            fh.seek(offset)
            fh.write(rng.integers(0, 256, length, dtype=np.uint8).tobytes())
        tried += 1
        for argv in (["info", str(path)], ["verify", str(path)]):
            assert main(argv) in (0, 1, 2)
        capsys.readouterr()
        try:
            got = read_everything(path)
        except InputError:
            refused += 1
            continue
        if same(got, original):
            harmless += 1
        else:
            silent += 1
    report("random corruption", tried=tried, refused=refused, harmless=harmless, silently_changed=silent)
    assert silent == 0


def test_lost_tail_keeps_the_earlier_frames(small_trajectory, tmp_path, capsys):
    """Losing the last 1 KB (or 10 %) of a file leaves the frames stored before the cut readable."""
    original = read_everything(small_trajectory)
    data = small_trajectory.read_bytes()
    for cut in (1024, len(data) // 10):
        path = tmp_path / f"cut-{cut}.h5"
        path.write_bytes(data[:-cut])
        with Trajectory(path) as traj:
            assert traj.truncated is not None
            assert traj.n_frames >= 1
            for k in range(traj.n_frames):
                assert np.array_equal(traj.position(k), original[f"position {k}"])
                assert np.array_equal(traj.contacts(k)["i"], original[f"contacts {k} i"])
            with pytest.raises(InputError, match="cannot be continued"):
                traj.restart_data()
        assert main(["verify", str(path)]) == 1
        assert "lost its last" in capsys.readouterr().out


def test_damaged_restart_is_refused(small_trajectory, tmp_path, capsys):
    """Random bytes in /restart: info and verify say so, --restart refuses with one line."""
    path = tmp_path / "restart.h5"
    shutil.copyfile(small_trajectory, path)
    with h5py.File(path, "r") as f:
        offset = f["restart/position"].id.get_offset()
    with open(path, "r+b") as fh:
        fh.seek(offset + 64)
        fh.write(b"\x7f" * 64)
    assert main(["info", str(path)]) == 0
    assert "restart: not usable" in capsys.readouterr().out
    assert main(["verify", str(path)]) == 1
    assert main(["run", "--restart", str(path), "--steps", "10", "-o", str(tmp_path / "x.h5")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no usable restart state" in err
    assert not (tmp_path / "x.h5").exists()


# ----------------------------------------------------------------------------- overwrites
def test_no_silent_overwrite(scene_file, small_trajectory, tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text(SCENE)
    before = scene.read_bytes()
    traj = tmp_path / "t.h5"
    shutil.copyfile(small_trajectory, traj)
    other = tmp_path / "notes.txt"
    other.write_text("keep me")
    cases = [["run", str(scene), "-o", str(scene)], ["analyze", str(traj), "-o", str(traj)],
             ["run", str(scene), "-o", str(other), "--steps", "2"], ["run", str(scene), "-o", str(scene), "--force"],
             ["analyze", str(traj), "-o", str(other)], ["import", "lammps", str(other), "-o", str(other)]]
    for argv in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "refusing to overwrite" in err, (argv, err)
    assert scene.read_bytes() == before and other.read_text() == "keep me"
    assert main(["run", str(scene), "-o", str(other), "--steps", "2", "--force", "--quiet"]) == 0


# ----------------------------------------------------------------------------- scene fuzzing
BASE = {
    "name": "fuzz",
    "domain": {"size": [12.0, 12.0], "periodic": [True, True]},
    "particles": {"count": 20, "size_ratio": 1.4, "speed": 1.0, "seed": 3},
    "contact": {"kn": 1000.0, "restitution": 0.8, "friction": 0.3, "kt_over_kn": 0.3},
    "time": {"dt_over_tc": 0.02, "steps": 10},
    "output": {"every": 5},
}
HOSTILE = [0, -1, 1, 10**20, 10**12, 1e300, -1e300, 1e-300, 1e200, float("nan"), float("inf"), "", "../../x", "x",
           True, [], [1.0], [[1.0, 2.0]], [1e300, 1.0], {}, {"a": 1}, "\udcff", [[[[[]]]]]]


def _deep(n):
    value = []
    for _ in range(n):
        value = [value]
    return value


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from([(s, k) for s, t in BASE.items() if isinstance(t, dict) for k in t]
                                          + [("", "name"), ("", "seed"), ("domain", "size"), ("particles", "diameter"),
                                             ("particles", "position"), ("time", "dt"), ("time", "duration")]),
                          st.sampled_from(HOSTILE + ["deep"])), min_size=1, max_size=3))
def test_scene_fuzzing(changes):
    """Hostile values in any key: the validator either accepts the scene or raises one InputError."""
    import copy
    import warnings

    raw = copy.deepcopy(BASE)
    for (section, key), value in changes:
        value = _deep(5000) if value == "deep" else copy.deepcopy(value)
        table = raw if section == "" else raw[section]
        table[key] = value
        if key == "position":
            raw["particles"] = {"position": value, "diameter": 1.0}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            scene = refdem.scene_from_dict(raw)
        except InputError as exc:
            assert "\n" not in str(exc)
            return
    assert "/" not in scene.file_stem and not scene.file_stem.startswith(".")


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_scene_bytes_fuzzing(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("fuzz") / "scene.toml"
    path.write_bytes(data)
    with pytest.raises(InputError):
        refdem.load_scene(path)


# ----------------------------------------------------------------------------- MPI: a lost rank
def _descendants(pid):
    children = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def start_mpi_run(scene_file, out):
    """``mpirun -n 2 python -m parallel run``, and its two rank pids once the file exists (None: too late)."""
    pytest.importorskip("mpi4py")
    mpirun = shutil.which("mpirun") or shutil.which("mpiexec")
    if mpirun is None:
        pytest.skip("no mpirun")
    proc = subprocess.Popen([mpirun, "-n", "2", sys.executable, "-m", "parallel", "run", str(scene_file), "-o",
                             str(out), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env())
    while not out.exists() and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(2.0)
    ranks = [p for p in _descendants(proc.pid) if b"parallel\x00run" in Path(f"/proc/{p}/cmdline").read_bytes()]
    if proc.poll() is not None or len(ranks) < 2:
        proc.communicate()
        pytest.skip("the MPI run ended before a rank could be signalled")
    return proc, ranks


@pytest.mark.slow
def test_killed_mpi_rank_ends_the_run_and_keeps_the_frames(mpi_scene_file, mpi_reference, tmp_path):
    """kill -9 of one rank of ``mpirun -n 2 python -m parallel run``: mpirun ends (no hang), the lost rank
    is named with what the file keeps, and a serial --restart continues the file bit for bit."""
    out = tmp_path / "mpi.h5"
    proc, ranks = start_mpi_run(mpi_scene_file, out)
    killed = max(ranks)
    os.kill(killed, signal.SIGKILL)
    start = time.monotonic()
    _, err = proc.communicate(timeout=60)
    assert time.monotonic() - start < 30 and proc.returncode != 0
    named = [line for line in err.splitlines() if line.startswith("parallel: rank ")]
    assert len(named) == 1 and f"(pid {killed}) was lost before the run finished" in named[0], err
    assert f"{str(out)!r} keeps " in named[0] and "continue with: refdem run --restart" in named[0], err
    check_interrupted_file(out)
    assert continue_and_compare(out, mpi_reference, tmp_path, "mpi")
    report("killed MPI rank", tried=1, lost=0)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_to_mpirun_stops_every_rank_at_one_step(sig, mpi_scene_file, mpi_reference, tmp_path):
    """SIGTERM/SIGINT to mpirun (which passes it to every rank): every rank stops at the same step after
    the frame being written, rank 0 prints one line, the status is 128 + the signal, the file continues."""
    out = tmp_path / "mpi.h5"
    proc, _ = start_mpi_run(mpi_scene_file, out)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + int(sig), err
    lines = [line for line in err.splitlines() if line.startswith(("refdem", "parallel"))]
    assert len(lines) == 1 and lines[0].startswith(f"refdem: interrupted by {signal.Signals(sig).name}"), err
    assert "continue with: refdem run --restart" in lines[0]
    check_interrupted_file(out)
    assert continue_and_compare(out, mpi_reference, tmp_path, f"mpi-{int(sig)}")
    report(f"MPI run, {signal.Signals(sig).name} to mpirun", tried=1, lost=0)


def test_watcher_names_the_first_process_to_end(tmp_path):
    """parallel.watch.watch: the first watched process to end before ``done`` is named; ``done`` ends silently."""
    from parallel.watch import watch

    def sleepers():
        return [subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"]) for _ in range(2)]

    procs = sleepers()
    read, write = os.pipe()
    os.write(write, f"output 40 {tmp_path / 'missing.h5'}\n".encode())
    procs[1].kill()
    threading.Timer(0.5, procs[0].kill).start()  # rank 0 ends after the lost rank, as mpirun makes it
    line = watch({0: procs[0].pid, 1: procs[1].pid}, read)
    assert line.startswith(f"parallel: rank 1 (pid {procs[1].pid}) was lost before the run finished; "), line
    assert "missing.h5" in line
    for p in procs:
        p.wait()
    procs = sleepers()
    read, write = os.pipe()
    os.write(write, b"output -1 x.h5\ndone\n")
    assert watch({0: procs[0].pid, 1: procs[1].pid}, read) is None
    for p in procs:
        p.kill()
        p.wait()


CUT_SCRIPT = """
import os, sys
import h5py
from refdem.cli.main import main
mode, frame = sys.argv[1], int(sys.argv[2])
if mode == "after-move":  # /restart_next renamed and on disk, /@frames not yet: the commit cut in the middle
    move = h5py.Group.move
    def cut(self, source, dest):
        move(self, source, dest)
        if int(self.file.attrs["frames"]) == frame:
            self.file.flush()
            os._exit(9)
    h5py.Group.move = cut
else:  # "after-data": the frame and /restart_next flushed, the commit not started
    from refdem.io import h5md as io_h5md
    flush = io_h5md.TrajectoryWriter._flush
    def cut(self, what):
        flush(self, what)
        if self.committed == frame and "restart_next" in self.file:
            os._exit(9)
    io_h5md.TrajectoryWriter._flush = cut
sys.exit(main(sys.argv[3:]))
"""


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["after-data", "after-move"])
def test_cut_between_the_two_flushes(mode, scene_file, reference, tmp_path):
    """A run cut after the frame's data and restart state were flushed (``after-data``), or after
    /restart_next became /restart but before /@frames grew (``after-move``): the flushed frame is
    complete (its data and a restart state whose checksums match it are on disk), so the reader
    counts it, ``--restart`` continues from it (and commits it), and the continuation is the
    uninterrupted run bit for bit."""
    out = tmp_path / "cut.h5"
    script = tmp_path / "cut.py"
    script.write_text(CUT_SCRIPT)
    result = subprocess.run([sys.executable, str(script), mode, "7", "run", str(scene_file), "-o", str(out),
                             "--quiet"], capture_output=True, text=True, env=env(), timeout=300)
    assert result.returncode == 9, result.stderr
    with h5py.File(out, "r") as f:
        assert int(f.attrs["frames"]) == 7
        assert ("restart_next" in f) == (mode == "after-data")
    with Trajectory(out) as traj:
        _, frame = traj.restart_state()
        assert traj.n_frames == 8  # the flushed frame is complete: it counts
    assert frame == 7
    check_interrupted_file(out)
    assert continue_and_compare(out, reference, tmp_path, mode)


TORN_SCRIPT = """
import os, sys
from refdem.io import h5md as io_h5md
from refdem.cli.main import main
frame, cut_at = int(sys.argv[1]), int(sys.argv[2])
count, flushed = [None], []
write = io_h5md.GuardedFile._write
def counted(self, view):
    if count[0] is not None:
        count[0] += 1
        if count[0] == cut_at:  # the process ends inside a flush: the writes before this one reached the file
            os._exit(9)
    write(self, view)
io_h5md.GuardedFile._write = counted
write_frame = io_h5md.TrajectoryWriter._write_frame
def armed(self, sim, observables):
    if self.committed == frame:
        count[0] = 0
    return write_frame(self, sim, observables)
io_h5md.TrajectoryWriter._write_frame = armed
flush = io_h5md.TrajectoryWriter._flush
def counted_flush(self, what):
    flush(self, what)
    if count[0] is not None and len(flushed) < 4:
        flushed.append(count[0])
io_h5md.TrajectoryWriter._flush = counted_flush
status = main(sys.argv[3:])
print(*flushed)
sys.exit(status)
"""


def _torn_run(scene_file, out, cut_at):
    script = out.parent / "torn.py"
    script.write_text(TORN_SCRIPT)
    return subprocess.run([sys.executable, str(script), "5", str(cut_at), "run", str(scene_file), "-o", str(out),
                           "--quiet"], capture_output=True, text=True, env=env(), timeout=300)


@pytest.mark.slow
def test_cut_inside_the_flushes_of_a_frame(scene_file, reference, tmp_path):
    """The process ends after k of the low-level writes of frame 5 (each write reaches the file
    whole, the later ones never), for k spread over the flush of the frame's data, every write of
    the flush of its restart state, and every write of the commit's flush: the file verifies,
    every frame it counts reads, and ``--restart`` continues it bit for bit.

    Two mechanisms make this hold: the restart state is written into a group no path leads to,
    and linked as /restart_next only once it is on disk; and a file its writer left open (a
    killed run) is rewritten from its complete frames before it is appended to
    (:func:`refdem.io.h5md.rebuild_trajectory`), because a cut flush can leave metadata that
    reads but that HDF5 refuses to change. Not covered: the few writes of the flush that links
    the restart state into the root group (docs/reliability.md)."""
    probe = _torn_run(scene_file, tmp_path / "probe.h5", 0)
    assert probe.returncode == 0, probe.stderr
    data, state, link, commit = (int(v) for v in probe.stdout.split())  # writes done at the end of each flush
    cuts = sorted({1, data // 4, data // 2, 3 * data // 4, data - 1, data, *range(data + 1, state + 1, 6), state,
                   *range(link + 1, commit + 1)})
    for cut_at in cuts:
        out = tmp_path / f"torn-{cut_at}.h5"
        result = _torn_run(scene_file, out, cut_at)
        assert result.returncode == 9, (cut_at, result.stderr)
        r = verify(out)
        assert r["frames_readable"] >= 5 and r["continuable"] and r["left_open"], (cut_at, r)
        with Trajectory(out) as traj:
            for k in range(traj.n_frames):
                traj.position(k)
                traj.contacts(k)
        assert continue_and_compare(out, reference, tmp_path, f"torn-{cut_at}"), cut_at
    # in place as well: the file is rebuilt next to itself, renamed over itself, then appended to
    out = tmp_path / f"torn-{data // 2}.h5"
    with Trajectory(out) as traj:
        last = int(traj.steps[-1])
    assert main(["run", "--restart", str(out), "--steps", str(STEPS - last), "--quiet"]) == 0
    got = datasets(out)
    assert got.keys() == reference[1].keys() and all(got[k] == reference[1][k] for k in got)
    assert not out.with_name(out.name + ".rebuild").exists()


def test_stale_end_of_allocation_is_read_through(small_trajectory, tmp_path):
    """A flush cut after the objects were written but before the superblock: the superblock's end of
    allocation lags behind objects in the file. The reader shows HDF5 the file's size instead, so
    every frame still reads as written; appending repairs the superblock."""
    import struct

    from refdem.io.h5md import EOA_OFFSET, superblock_eoa

    original = read_everything(small_trajectory)
    path = tmp_path / "stale.h5"
    shutil.copyfile(small_trajectory, path)
    eoa = superblock_eoa(path)
    headers = []
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: headers.append(h5py.h5o.get_info(obj.id).addr))
    # the end of allocation at half the file, or before the last object header if that is lower
    # (where HDF5 puts its metadata depends on the order of the writes)
    stale = min(eoa // 2, max(headers))
    with open(path, "r+b") as fh:
        fh.seek(EOA_OFFSET)
        fh.write(struct.pack("<Q", stale))
    with pytest.raises((KeyError, OSError, RuntimeError)):  # HDF5 alone no longer reaches the objects past it
        with h5py.File(path, "r") as f:
            f.visititems(lambda name, obj: obj.shape if isinstance(obj, h5py.Dataset) else None)
    assert same(read_everything(path), original)
    assert main(["run", "--restart", str(path), "--steps", "4", "--quiet"]) == 0
    assert superblock_eoa(path) >= path.stat().st_size
    with h5py.File(path, "r") as f:
        assert int(f.attrs["frames"]) == len([k for k in original if k.startswith("position ")]) + 2  # every = 2
