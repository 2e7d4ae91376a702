"""``refdem bench``: each subcommand in --quick mode through the CLI, and the damped stability guard."""

import json
import math

import numpy as np
import pytest

import refdem
from bench.scenes import energy_terms, quiet_scene
from bench.stability import persistent_contact_growth, step_limit
from refdem.cli.main import main
from refdem.engine.contact import restitution_damping_factor


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One folder for the prepared packings of the three subcommands."""
    return tmp_path_factory.mktemp("bench_cache")


def run_bench(kind, tmp_path, cache):
    out = tmp_path / f"{kind}.json"
    status = main(["bench", kind, "--quick", "--json", str(out), "--cache", str(cache)])
    return status, json.loads(out.read_text())


@pytest.mark.slow
def test_accuracy_quick(tmp_path, cache, capsys):
    status, r = run_bench("accuracy", tmp_path, cache)
    assert status == 0
    assert {"plain/predicted", "plain/half-step"} <= set(r["schemes"])
    assert r["schemes"] == ["resolved", "plain/predicted", "plain/half-step"]
    assert r["quick"] and r["engine"] == "reference" and r["machine"]["cpus"] and r["command"].startswith("refdem bench accuracy")
    for label in r["schemes"]:
        sweep = r["collisions"][label]["sweep"]
        assert [s["tc_over_dt"] for s in sweep] == [5, 10, 20]
        for s in sweep:
            assert 0 < s["worst_restitution_error"] < 1 and s["worst_contact_time_error_steps"] >= 0
            assert s["cpu_per_collision_s"] > 0 and s["collisions"] == 16
        assert math.isfinite(r["collisions"][label]["order_restitution"])
        runs = r["shear_cell"][label]["runs"]
        assert len(runs) == 2
        for run in runs:
            assert run["rms_position_error"] >= 0 and run["shear_stress_error"] >= 0 and run["cpu_s"] > 0
    # the half-step dashpot lags by about half a step, the predicted one does not (docs/physics.md)
    half = r["collisions"]["plain/half-step"]["sweep"][-1]["worst_contact_time_error_steps"]
    predicted = r["collisions"]["plain/predicted"]["sweep"][-1]["worst_contact_time_error_steps"]
    assert half > 0.4 and predicted < 0.2
    assert r["shear_cell_setup"]["reference"]["tc_over_dt"] == pytest.approx(40, rel=0.05)
    out = capsys.readouterr().out
    assert "| scheme | t_c/dt |" in out and "RMS position error" in out


@pytest.mark.slow
def test_stability_quick(tmp_path, cache):
    status, r = run_bench("stability", tmp_path, cache)
    names = [c["name"] for c in r["cases"]]
    assert names == ["step_limit", "dense_packing_margin", "elastic_long_run", "size_ratio_1_10", "friction_10",
                     "soft_contacts", "kt_over_kn_0.1_to_1", "overlapping_start", "slow_shear_I_1e-4",
                     "unstable_run_stops"]
    for c in r["cases"]:
        assert c["criterion"] and isinstance(c["measured"], dict)
    unstable = r["cases"][-1]["measured"]["runs"]
    assert unstable[0]["raised"] == "SimulationError" and "step" in unstable[0]["message"]
    failed = [c["name"] for c in r["cases"] if not c["passed"]]
    assert all(run["raised"] == "SimulationError" for run in unstable), unstable
    assert failed == [], [(c["name"], c["measured"]) for c in r["cases"] if not c["passed"]]
    assert status == 0 and r["passed"]


@pytest.mark.slow
def test_throughput_quick(tmp_path, cache):
    status, r = run_bench("throughput", tmp_path, cache)
    assert status == 0
    assert set(r["systems"]) == {"shear cell (rough walls)", "Lees-Edwards box"}
    for system in r["systems"].values():
        assert len(system["series"]) == 2 and math.isfinite(system["cost_exponent"])
        for point in system["series"]:
            assert point["particle_steps_per_s"] > 0 and point["peak_bytes_per_particle"] > 0
    assert [s["what"] for s in r["skips"]] == [
        "frictionless: no tangential or rotational work", "no walls: no wall code",
        "neighbour rebuilds only when needed", "observables only at output steps", "[output] dissipation = false",
        "frames and contact tables only at output steps"]
    assert all(s["speedup"] > 0 for s in r["skips"])


def test_plot_without_matplotlib_is_one_line(tmp_path, capsys, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kwargs):
        if name.startswith("matplotlib"):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    assert main(["bench", "accuracy", "--quick", "--plot", str(tmp_path / "fig.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("refdem: error: --plot needs matplotlib") and err.count("\n") == 1


def damped_gas(dt_over_tc, restitution=0.05):
    raw = {"domain": {"size": [7.0, 7.0]}, "particles": {"count": 20, "size_ratio": 1.4, "speed": 1.0, "seed": 3},
           "contact": {"kn": 1e4, "restitution": restitution}, "time": {"dt_over_tc": dt_over_tc, "steps": 2000}}
    return quiet_scene(raw)


def test_guard_follows_the_damped_limit():
    """e = 0.05 (c = 0.69), dashpot on the predicted velocity: omega_0 dt < 2 (sqrt(1 + 4c^2) - 2c) = 0.648,
    far below the undamped 2. Slightly past it is refused, slightly below is accepted and stays bounded."""
    c = restitution_damping_factor(0.05)
    w_max = 2 * (math.sqrt(1 + 4 * c * c) - 2 * c)
    assert w_max == pytest.approx(0.6484, abs=1e-4)
    fraction = w_max / (math.pi / math.sqrt(1 - c * c))  # dt_max / t_c
    with pytest.raises(refdem.InputError, match="stability limit"):
        damped_gas(1.02 * fraction)
    scene = damped_gas(0.98 * fraction)
    assert scene.time.stability_limit / scene.time.tc_min == pytest.approx(fraction, rel=1e-9)
    sim = refdem.Simulation(scene)
    e0 = energy_terms(sim)[0]
    for _ in range(10):
        sim.run(200)
        energy = energy_terms(sim)[0]
        assert np.isfinite(energy) and energy <= e0 * (1 + 1e-9)
    # a contact that never lets go, stepped with refdem's integrator: bounded below, growing above
    assert persistent_contact_growth(0.98 * w_max, c, "predicted") < 1
    assert persistent_contact_growth(1.02 * w_max, c, "predicted") > 10


def test_guard_half_step_limit_is_higher():
    """The half-step dashpot (k = 1 in the formula) tolerates a larger step than the predicted one (k = 2)."""
    predicted, mode_p, _ = step_limit(0.3, "predicted")
    half, mode_h, _ = step_limit(0.3, "half-step")
    c = restitution_damping_factor(0.3)
    tc_w0 = math.pi / math.sqrt(1 - c * c)
    assert predicted * tc_w0 == pytest.approx(2 * (math.sqrt(1 + 4 * c * c) - 2 * c), rel=1e-9)
    assert half * tc_w0 == pytest.approx(2 * (math.sqrt(1 + c * c) - c), rel=1e-9)
    assert half > predicted and "normal mode" in mode_p
    # with friction and kt = kn the tangential mode (omega_t = sqrt(3) omega_0) sets the limit
    _, mode, _ = step_limit(0.3, "predicted", friction=0.5, kt_over_kn=1.0)
    assert mode.startswith("tangential mode")


def test_bench_without_the_package_is_one_line(monkeypatch, capsys):
    """refdem/ alone (no bench package): ``refdem bench`` says what is missing, exit status 2."""
    import importlib.util

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "bench" else find_spec(name, *a))
    assert main(["bench", "throughput", "--quick"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("refdem: error: refdem bench needs the benchmark package 'bench'") and err.count("\n") == 1


def test_bench_engine_is_checked_before_the_work(monkeypatch, capsys):
    from refdem.engine import compiled

    monkeypatch.setattr(compiled, "available", lambda: False)
    assert main(["bench", "throughput", "--quick", "--engine", "compiled"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("refdem: error: the compiled engine needs numba") and err.count("\n") == 1


def test_throughput_sweep_quick(tmp_path, cache, capsys):
    out = tmp_path / "sweep.json"
    assert main(["bench", "throughput", "--sweep", "--quick", "--json", str(out), "--cache", str(cache)]) == 0
    r = json.loads(out.read_text())
    assert r["command"] == "refdem bench throughput --quick --sweep" and "systems" not in r
    assert [p["n"] for p in r["sweep"]] == [100, 400] and r["fitted_sizes"] == [100, 400]
    assert math.isfinite(r["cost_exponent"]) and len(r["local_exponents"]) == 1
    for point in r["sweep"]:
        assert point["particle_steps_per_s"] > 0 and point["ns_per_particle_step"] > 0
        assert point["peak_bytes_per_particle"] >= point["held_bytes_per_particle"] > 0
        assert point["steps"] >= 6 and point["maxrss_growth_bytes"] >= 0
    assert "fitted exponent of the cost per step" in capsys.readouterr().out
    assert main(["bench", "throughput", "--sweep", "--steps", "3"]) == 2  # --steps: only --vs-lammps


def test_startup_times_the_phases_of_a_fresh_run(tmp_path):
    """bench/startup.py: the phases of a fresh ``refdem run`` (reference engine: no numba phases),
    each timed, and the table of their medians."""
    import subprocess
    import sys
    from pathlib import Path

    from tests.tools_scenes import small_walls_scene

    scene = small_walls_scene(tmp_path)
    out = tmp_path / "startup.json"
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, str(root / "bench" / "startup.py"), str(scene), "--engine", "reference",
                           "--repeats", "1", "--steps", "2", "--json", str(out)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    result = json.loads(out.read_text())
    run = result["runs"][0]
    assert run["numba"] == 0.0 and run["numba's first kernel"] == 0.0
    assert all(run[key] > 0 for key in ("interpreter", "numpy", "h5py", "refdem command line", "the run"))
    assert run["whole process"] > run["the run"] and result["median"] == run
    assert "| the run |" in done.stdout and result["normal_exit"] is False
    again = subprocess.run([sys.executable, str(root / "bench" / "startup.py"), str(scene), "--engine", "reference",
                            "--repeats", "1", "--steps", "2", "--normal-exit", "--json", str(out)],
                           capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert json.loads(out.read_text())["normal_exit"] is True


def test_run_parts_times_the_steps_frames_and_observable_rows(tmp_path):
    """bench/run_parts.py: a run of the compiled engine, its whole steps, frames and observable rows
    each counted and timed (within the run's wall time), and the restored functions afterwards."""
    import importlib.util
    from pathlib import Path

    pytest.importorskip("numba")
    from refdem.engine import compiled_run
    from refdem.io.h5md import TrajectoryWriter
    from tests.tools_scenes import small_walls_scene

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("run_parts", root / "bench" / "run_parts.py")
    run_parts = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run_parts)
    advance, write_frame = compiled_run.advance, TrajectoryWriter.write_frame
    scene = small_walls_scene(tmp_path)
    out = tmp_path / "parts.json"
    assert run_parts.main(["--json", str(out), "--", str(scene), "--steps", "40", "--engine", "compiled"]) == 0
    result = json.loads(out.read_text())
    parts = result["parts"]
    assert parts["whole steps (compiled engine)"]["calls"] >= 1
    assert parts["frames (rows, restart state, flushes)"]["calls"] >= 2  # the first frame and the last
    assert parts["observable rows"]["calls"] >= parts["frames (rows, restart state, flushes)"]["calls"]
    assert 0 < sum(p["seconds"] for p in parts.values()) <= result["wall_s"] and result["rest_s"] >= 0
    assert compiled_run.advance is advance and TrajectoryWriter.write_frame is write_frame


def test_identical_compares_a_reference_and_a_compiled_run():
    """bench.report.identical, the bit check of the engine benchmarks: a reference and a compiled
    run of one scene are the same bits (the reference's pair cache also holds values it computes
    on demand, which the compiled engine never asks for); a changed pair constant is found."""
    pytest.importorskip("numba")
    from conftest import packing_scene

    from bench.report import identical

    scene = packing_scene(n=60, area_fraction=0.5, steps=20)
    a = refdem.Simulation(scene, engine="reference")
    b = refdem.Simulation(scene, engine="compiled")
    a.run(12)
    b.run(12)
    assert {"_reach_sq", "_eta_t"} <= set(vars(a.cache))
    assert not {"_reach_sq", "_eta_t"} & set(vars(b.cache))
    assert identical(a, b) and identical(b, a)
    b.cache.eta_n = b.cache.eta_n.copy()
    b.cache.eta_n[0] *= 1.0 + 1e-15
    assert not identical(a, b)


@pytest.mark.slow
@pytest.mark.parametrize("script, arguments", [
    ("bench_compiled.py", ["--sizes", "200", "--states", "gas", "--schemes", "plain", "--friction", "0.5",
                           "--particle-steps", "2000", "--min-steps", "20", "--warmup", "10", "--repeats", "1"]),
    ("bench_step.py", ["--n", "200", "--steps", "20", "--repeats", "1", "--warmup", "10", "--profile-steps", "10"]),
    ("bench_whole_step.py", ["--sizes", "200", "--steps", "20", "--repeats", "1", "--warmup", "10"]),
])
def test_engine_benchmark_scripts_run(script, arguments, tmp_path, cache):
    """The engine benchmarks of docs/compiled.md run on a tiny case (they call kernels and
    internals directly, so a change of a signature shows here) and write their JSON."""
    pytest.importorskip("numba")
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "out.json"
    done = subprocess.run([sys.executable, str(root / "bench" / script), *arguments, "--cache", str(cache),
                           "--json", str(out)], capture_output=True, text=True, cwd=root, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(out.read_text())
