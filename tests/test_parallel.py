"""serial refdem == parallel (any number of ranks), bit for bit.

Run three ways (all of them meaningful):

* ``python -m pytest tests/test_parallel.py``: the parallel code on ``MPI.COMM_SELF`` (K = 1)
  in-process, plus the command line under ``mpirun -n 2`` / ``-n 3`` in subprocesses;
* ``mpirun -n 2 python -m pytest --with-mpi -m mpi tests/test_parallel.py`` and ``-n 3``:
  the in-process comparisons on ``MPI.COMM_WORLD`` (each rank runs the serial reference
  itself; rank 0 compares the gathered global state and broadcasts the verdict).

Comparisons are of bytes (``np.array_equal`` / ``tobytes``), never approximate.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import refdem  # noqa: E402
from refdem.cli.scene import DEFAULTS, shear_cell_toml  # noqa: E402

MPI = pytest.importorskip("mpi4py.MPI")
from parallel import SlabDecomposition, distribute  # noqa: E402

PYTHON = sys.executable
MPIRUN = shutil.which("mpirun", path=str(Path(PYTHON).parent)) or shutil.which("mpirun")

STATE_FIELDS = ("position", "velocity", "omega", "force", "torque", "dissipated", "radius")
TABLE_FIELDS = ("i", "j", "overlap", "force_n", "force_t", "spring_t", "sliding", "loss")


def scene_text(boundary: str, n: int = 200, width: float = 24.0, strain: float = 0.3) -> str:
    """A small shear cell whose protocol (preparation, then shear) takes > 10^4 steps.

    Rough walls: 200 disks + 48 wall disks, L_x = 24 (3-4 slabs of 6-8, wider than the cutoff
    2 r_max + skin = 1.625); preparation capped at 4000 steps. Lees-Edwards: 200 disks grown over 3000 steps.
    """
    args = dict(DEFAULTS, inertial_number=0.05, savage_number=None, width=width, from_packing=None,
                prepare_only=False, n=n, strain=strain, boundary=boundary)
    text = shear_cell_toml(argparse.Namespace(**args))
    if boundary == "walls":
        return text.replace("[prepare]", "[prepare]\nmax_steps = 4000")
    return text.replace("[prepare]", "[prepare]\nmax_steps = 1000").replace("growth_steps = 20000",
                                                                           "growth_steps = 3000")


def scene(boundary: str, **kw):
    return refdem.scene_from_text(scene_text(boundary, **kw))


def mismatch(view, serial) -> str | None:
    """What differs (bits) between a gathered global view and the serial Simulation, or None."""
    for name in STATE_FIELDS:
        if not np.array_equal(getattr(view.state, name), getattr(serial.state, name)):
            return f"state.{name}"
    if len(view.contacts) != len(serial.contacts):
        return f"{len(view.contacts)} contacts instead of {len(serial.contacts)}"
    for name in TABLE_FIELDS:
        if not np.array_equal(getattr(view.contacts, name), getattr(serial.contacts, name)):
            return f"contacts.{name}"
    if view.stage != serial.stage:
        return f"stage {view.stage} != {serial.stage}"
    if serial.walls is not None and (view.walls.y_top, view.walls.v_top) != (serial.walls.y_top, serial.walls.v_top):
        return "top wall"
    return None


def run_both(comm, the_scene, check_every, serial=None, par=None, steps=None):
    """Run the scene protocol serially and distributed side by side, comparing every ``check_every`` steps.

    Returns (steps done, list of (step, what differs)); the verdict is rank 0's, broadcast."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        serial = refdem.Simulation(the_scene) if serial is None else serial
        par = refdem.Simulation(the_scene, decomposition=SlabDecomposition(comm)) if par is None else par
        if steps is None:
            limit = the_scene.prepare.max_steps + the_scene.prepare.growth_steps + 1
            steps = 0
            while serial.stage == "prepare" and steps < limit:
                serial.step()
                steps += 1
            steps += serial.shear_steps()
            serial = refdem.Simulation(the_scene)
        bad = []
        for k in range(1, steps + 1):
            serial.step()
            par.step()
            if k % check_every == 0 or k == steps:
                view = par.decomposition.gather(par)
                if comm.rank == 0:
                    what = mismatch(view, serial)
                    if what:
                        bad.append((serial.state.step, what))
                if comm.bcast(bool(bad), root=0):
                    break
    return steps, comm.bcast(bad, root=0), serial, par


def check_identity(comm, boundary):
    the_scene = scene(boundary)
    steps, bad, serial, par = run_both(comm, the_scene, check_every=the_scene.output.every)
    assert steps >= 10_000
    assert serial.shear_start_step is not None and serial.stage == "shear"  # crossed prepare -> shear
    assert par.decomposition.rebuilds > 10
    assert not bad, f"{comm.size} ranks: first difference at step {bad[0][0]}: {bad[0][1]}"
    return par


# ---------------------------------------------------------------------- K = 1 (plain pytest)
@pytest.mark.slow
@pytest.mark.parametrize("boundary", ["walls", "lees-edwards"])
def test_one_rank_is_bit_identical(boundary):
    """One rank (MPI.COMM_SELF) == serial (a slow test: .ci/run; with 2 and 3 ranks under mpirun)."""
    check_identity(MPI.COMM_SELF, boundary)


# ---------------------------------------------------------------------- K >= 2 (pytest --with-mpi)
@pytest.mark.mpi(min_size=2)
@pytest.mark.parametrize("boundary", ["walls", "lees-edwards"])
def test_ranks_are_bit_identical(boundary):
    comm = MPI.COMM_WORLD
    par = check_identity(comm, boundary)
    stats = comm.allgather(par.decomposition.stats(par))  # every rank really owned particles and held ghosts
    assert all(s["owned"] > 0 and s["ghosts"] > 0 and s["halo_messages"] > 0 for s in stats), stats


@pytest.mark.mpi(min_size=2)
@pytest.mark.parametrize("boundary", ["walls", "lees-edwards"])
def test_restart_with_another_rank_count(boundary):
    """K ranks for 3500 steps, then restart data -> K - 1 ranks (a sub-communicator) -> serial equal."""
    comm = MPI.COMM_WORLD
    the_scene = scene(boundary)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reference = refdem.Simulation(the_scene)
        reference.run(3500)
        par = distribute(comm, refdem.Simulation(the_scene))
        par.run(3500)
        data = comm.bcast(par.restart_data(), root=0)
        sub = comm.Split(0 if comm.rank < comm.size - 1 else MPI.UNDEFINED, comm.rank)
        if sub != MPI.COMM_NULL:
            continued = refdem.Simulation.from_restart(the_scene, data, decomposition=SlabDecomposition(sub))
            _, bad, _, _ = run_both(sub, the_scene, 500, serial=reference, par=continued, steps=3000)
            sub.Free()
        else:
            bad = None
    bad = comm.bcast(bad, root=0)
    assert not bad, bad


@pytest.mark.mpi(min_size=2)
def test_wall_load_sum_is_exact_across_ranks():
    from parallel.reduce import exact_total

    comm = MPI.COMM_WORLD
    terms = np.random.default_rng(7).standard_normal(5001) * 10.0 ** np.random.default_rng(8).integers(-9, 9, 5001)
    assert exact_total(comm, terms[comm.rank::comm.size]) == exact_total(MPI.COMM_SELF, terms)


# ---------------------------------------------------------------------- command line (subprocesses)
def _mpirun(k, *args, timeout=300, check=True):
    if MPIRUN is None:
        pytest.skip("no mpirun")
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("the command-line tests launch mpirun themselves")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    for name in list(env):  # do not inherit an outer launcher's PMI/Hydra environment
        if name.startswith(("PMI_", "PMIX_", "HYDRA_", "MPIR_")):
            env.pop(name)
    return subprocess.run([MPIRUN, "-n", str(k), PYTHON, "-m", "parallel", *args], capture_output=True, text=True,
                          timeout=timeout, env=env, check=False)


def _refdem(*args):
    return subprocess.run([PYTHON, "-m", "refdem", *args], capture_output=True, text=True, timeout=300, check=True)


def _same_file(a, b):
    import h5py

    differing = []
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        def visit(name, obj):
            if not isinstance(obj, h5py.Dataset):
                return
            if name not in fb or np.asarray(obj[()]).tobytes() != np.asarray(fb[name][()]).tobytes():
                differing.append(name)

        fa.visititems(visit)
        if dict(fa["restart"].attrs) != dict(fb["restart"].attrs):
            differing.append("restart attributes")
        if int(fa.attrs["frames"]) != int(fb.attrs["frames"]):
            differing.append("frames")
    return differing


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory):
    """refdem run --steps 6000 vs parallel run --steps 3000 on 2 ranks + --restart --steps 3000 on 3 ranks."""
    tmp = tmp_path_factory.mktemp("parallel_cli")
    toml = tmp / "walls.toml"
    toml.write_text(scene_text("walls"))
    _refdem("run", str(toml), "--steps", "6000", "-o", str(tmp / "serial.h5"), "--quiet")
    first = _mpirun(2, "run", str(toml), "--steps", "3000", "-o", str(tmp / "part.h5"), "--quiet")
    assert first.returncode == 0, first.stderr
    second = _mpirun(3, "run", "--restart", str(tmp / "part.h5"), "--steps", "3000", "-o", str(tmp / "cont.h5"),
                     "--quiet")
    assert second.returncode == 0, second.stderr
    return tmp


@pytest.mark.slow
def test_cli_restart_with_other_rank_count_equals_serial_file(cli_runs):
    assert _same_file(cli_runs / "serial.h5", cli_runs / "cont.h5") == []


@pytest.mark.slow
def test_cli_protocol_run_equals_refdem_run(tmp_path):
    """Without --steps: the scene protocol (preparation, switch to shear) on 3 ranks, Lees-Edwards."""
    toml = tmp_path / "le.toml"
    toml.write_text(scene_text("lees-edwards", strain=0.05))
    _refdem("run", str(toml), "-o", str(tmp_path / "serial.h5"), "--quiet")
    result = _mpirun(3, "run", str(toml), "-o", str(tmp_path / "par.h5"), "--quiet")
    assert result.returncode == 0, result.stderr
    assert _same_file(tmp_path / "serial.h5", tmp_path / "par.h5") == []


@pytest.mark.slow
def test_cli_analyze_json_equals_refdem(cli_runs):
    path = str(cli_runs / "cont.h5")
    serial = _refdem("analyze", path, "--json", "--quiet", "--bootstrap", "10").stdout
    result = _mpirun(2, "analyze", path, "--json", "--quiet", "--bootstrap", "10")
    assert result.returncode == 0, result.stderr
    assert result.stdout == serial and serial.startswith("{")


def test_cli_bad_scene_one_line_no_hang(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[domain]\nsize = [4.0, -1.0]\n")
    result = _mpirun(2, "run", str(bad), "-o", str(tmp_path / "x.h5"), timeout=60)
    assert result.returncode == 2
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("refdem: error: ") and "size" in lines[0], result.stderr


def test_cli_missing_restart_file_no_hang(tmp_path):
    """An error seen on rank 0 only (reading the file) still ends every rank."""
    result = _mpirun(2, "run", "--restart", str(tmp_path / "none.h5"), "--steps", "10", timeout=60)
    assert result.returncode == 2
    assert result.stderr.count("refdem: error:") == 1, result.stderr


FAIL_ON_RANK_1 = """
import sys
import parallel.__main__ as cli
from refdem.engine.simulate import Simulation
from mpi4py import MPI
original = Simulation.step
def step(self):
    if MPI.COMM_WORLD.rank == 1 and self.state.step == 50:
        raise RuntimeError("injected failure")
    original(self)
Simulation.step = step
sys.exit(cli.main(sys.argv[1:]))
"""


def test_exception_on_one_rank_ends_all_ranks(tmp_path):
    if MPIRUN is None or MPI.COMM_WORLD.size > 1:
        pytest.skip("launches mpirun itself")
    toml = tmp_path / "walls.toml"
    toml.write_text(scene_text("walls"))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    result = subprocess.run([MPIRUN, "-n", "2", PYTHON, "-c", FAIL_ON_RANK_1, "run", str(toml), "--steps", "200",
                             "-o", str(tmp_path / "x.h5"), "--quiet"], capture_output=True, text=True, timeout=60,
                            env=env)
    assert result.returncode != 0
    assert "parallel: rank 1: RuntimeError: injected failure" in result.stderr
