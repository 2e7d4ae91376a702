"""refdem.analysis.frames and its commands: fragile, analyze, powerlaw, plot (docs/analysis.md).

One small sheared trajectory is made per session (80 disks between rough walls, 5000
steps, about 5 s): a real refdem.Simulation written by TrajectoryWriter.
"""

import json
import subprocess
import sys
import warnings

import h5py
import numpy as np
import pytest

import refdem
from refdem.analysis import frames as analysis, cascade, network, powerlaw
from refdem.engine import neighbours
from refdem.cli.main import main
from refdem.io.h5md import Trajectory, TrajectoryWriter

from conftest import packing_scene

SHEAR_SCENE = {
    "name": "tiny-shear",
    "domain": {"size": [12.0, 18.5], "periodic": [True, False]},
    "particles": {"count": 80, "size_ratio": 1.4, "fraction_large": 0.5, "seed": 3},
    "walls": {"diameter": 1.0, "spacing": 1.0, "pressure": 1.0},
    "contact": {"kn": 2000.0, "restitution": 0.5, "friction": 0.5, "kt_over_kn": 2 / 7},
    "shear": {"shear_rate": 0.03},
    "time": {"dt_over_tc": 0.05, "steps": 5000},
    "output": {"every": 100, "observe_every": 20},
}


def _write(scene, path, run_scene=True, steps=None):
    sim = refdem.Simulation(scene)
    with TrajectoryWriter(path, sim) as writer:
        writer.write_frame(sim, sim.observables())
        if run_scene:
            sim.run_scene(writer=writer)
        else:
            sim.run(steps, writer=writer)
    return path


@pytest.fixture(scope="session")
def shear_traj(tmp_path_factory):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = refdem.scene_from_dict(json.loads(json.dumps(SHEAR_SCENE)))
    return str(_write(scene, tmp_path_factory.mktemp("shear") / "shear.h5"))


@pytest.fixture(scope="session")
def periodic_traj(tmp_path_factory):
    """A periodic box without walls (spanning = wrap along y)."""
    scene = packing_scene(n=150, area_fraction=0.5, steps=400, every=50, speed=0.2)
    return str(_write(scene, tmp_path_factory.mktemp("periodic") / "gas.h5", run_scene=False, steps=400))


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def run_json(capsys, *argv):
    code, out, err = run_cli(capsys, *argv)
    assert code == 0, err
    return json.loads(out)


# ----------------------------------------------------------------------------- fragile
def test_fragile_json_keys_types_and_sizes_match_cascade(shear_traj, capsys):
    with Trajectory(shear_traj) as traj:
        wall = traj.particle_array("wall")
        k = traj.n_frames - 5
        c = traj.contacts(k)
        graph = network.contact_graph(wall.size, c["i"], c["j"], overlap=c["overlap"])
    for rule in cascade.RULES:
        data = run_json(capsys, "fragile", shear_traj, "--frame", k, "--rule", rule, "--json")
        assert {"frame", "rule", "z_iso", "sizes"} <= set(data)
        assert data["frame"] == k and data["rule"] == rule and data["z_iso"] == 3
        assert isinstance(data["z_iso"], int)
        ids = np.array([row[0] for row in data["sizes"]])
        sizes = np.array([row[1] for row in data["sizes"]])
        assert all(isinstance(v, int) for row in data["sizes"] for v in row)
        np.testing.assert_array_equal(ids, np.flatnonzero(wall == 0))
        expected = cascade.fragile_cluster_sizes(graph, 3, fixed=wall != 0, rule=rule)
        np.testing.assert_array_equal(sizes, expected[ids])
    # --z-iso overrides the scene; a negative frame counts from the end
    data = run_json(capsys, "fragile", shear_traj, "--frame", -1, "--z-iso", 4, "--json")
    assert data["z_iso"] == 4 and data["frame"] == traj.n_frames - 1
    code, out, _ = run_cli(capsys, "fragile", shear_traj, "--frame", 0)
    assert code == 0 and "rule stable" in out


# ----------------------------------------------------------------------------- analyze
def _check_types(data):
    assert isinstance(data["rule"], str)
    assert isinstance(data["z_iso"], int)
    assert isinstance(data["frames"], int) and data["frames"] > 0
    assert isinstance(data["samples"], int) and data["samples"] > 0
    assert isinstance(data["slip_events"], (int, type(None)))
    for key in ("alpha", "alpha_stderr", "ks", "p_value", "spanning_fraction", "stick_fraction", "stress_energy_r",
                "spanning_in_slip_enrichment", "spanning_in_slip_p"):
        assert data[key] is None or isinstance(data[key], float), key
    assert data["xmin"] is None or isinstance(data["xmin"], int)


def test_analyze_json_keys_and_types(shear_traj, capsys):
    data = run_json(capsys, "analyze", shear_traj, "--json", "--bootstrap", 5, "--rule", "literal")
    assert set(analysis.JSON_KEYS) <= set(data)
    _check_types(data)
    assert data["rule"] == "literal" and data["z_iso"] == 3
    with Trajectory(shear_traj) as traj:
        assert data["frames"] == traj.n_frames          # no preparation stage: every frame
        assert data["samples"] == traj.n_frames * int(np.sum(traj.particle_array("wall") == 0))
    assert data["spanning"] == "walls"
    assert data["alpha"] is not None and data["p_value"] is not None
    assert 0.0 <= data["stick_fraction"] <= 1.0
    assert data["slip_events"] >= 1 and data["spanning_events"] >= 1   # this record has both
    assert data["spanning_in_slip_enrichment"] is not None and 0 < data["spanning_in_slip_p"] <= 1
    # the human summary
    code, out, _ = run_cli(capsys, "analyze", shear_traj, "--bootstrap", 0, "--quiet")
    assert code == 0 and "finite clusters: alpha = " in out


@pytest.mark.slow
def test_analyze_split_over_frames_equals_whole(shear_traj, capsys):
    for every in (1, 3):
        whole = run_json(capsys, "analyze", shear_traj, "--json", "--bootstrap", 4, "--every", every,
                         "--rule", "literal", "--seed", 7)
        with Trajectory(shear_traj) as traj:
            opts = analysis.AnalysisOptions(rule="literal", every=every, bootstrap=4, seed=7)
            plan = analysis.plan_analysis(traj, opts)
            parts = [analysis.analyse_frames(traj, frames, plan) for frames in analysis.split_frames(plan.frames, 3)]
            combined = analysis.combine(traj, parts[::-1], plan)        # any order of the parts
            round_robin = [analysis.analyse_frames(traj, plan.frames[r::4], plan) for r in range(4)]
            interleaved = analysis.combine(traj, round_robin, plan)
        assert json.loads(json.dumps(combined.to_json())) == whole
        assert json.loads(json.dumps(interleaved.to_json())) == whole
    # every frame exactly once
    with Trajectory(shear_traj) as traj:
        plan = analysis.plan_analysis(traj, analysis.AnalysisOptions(bootstrap=0))
        half = analysis.analyse_frames(traj, plan.frames[:3], plan)
        with pytest.raises(refdem.InputError, match="missing"):
            analysis.combine(traj, [half], plan)
        with pytest.raises(refdem.InputError, match="more than one"):
            analysis.combine(traj, [half, half], plan)
        other = analysis.plan_analysis(traj, analysis.AnalysisOptions(bootstrap=0, rule="core"))
        with pytest.raises(refdem.InputError, match="different analysis plan"):
            analysis.combine(traj, [half], other)


def test_analyze_output_file_layout(shear_traj, capsys, tmp_path):
    out = tmp_path / "analysis.h5"
    data = run_json(capsys, "analyze", shear_traj, "--json", "--bootstrap", 0, "--every", 2, "-o", out)
    with h5py.File(out, "r") as f:
        n_frames, n_seeds = data["frames"], data["particles"]
        assert f["seeds/size"].shape == (n_frames, n_seeds)
        assert f["seeds/spanning"].shape == (n_frames, n_seeds)
        assert f["frames/index"].shape == (n_frames,)
        offset = f["cascades/offset"][()]
        assert offset.shape == (n_frames + 1,) and offset[-1] == f["cascades/size"].shape[0]
        assert offset[-1] == data["cascade_clusters"]
        assert f["cascades/next_frame"][-1] == -1
        assert json.loads(f["json"][()].decode()) == data
        assert f.attrs["rule"] == "stable"
        sizes = f["seeds/size"][()]
    assert sizes.mean() == pytest.approx(data["mean_size"])


@pytest.mark.parametrize("rule", ["literal", "stable"])
def test_headline_alpha_is_the_independent_fit_of_the_finite_clusters(rule, shear_traj, capsys, tmp_path):
    """The reported exponent equals a fit made from the -o file by hand: seeds whose cluster
    spans left out, discrete MLE on 1..N_free with xmin by KS; alpha_all keeps them."""
    out = tmp_path / f"analysis-{rule}.h5"
    data = run_json(capsys, "analyze", shear_traj, "--json", "--bootstrap", 0, "--rule", rule, "--min-tail", 10,
                    "-o", out)
    with h5py.File(out, "r") as f:
        sizes, spans = f["seeds/size"][()], f["seeds/spanning"][()]
        c_sizes, c_span = f["cascades/size"][()], f["cascades/spanning"][()]
    finite = sizes[~spans]
    assert data["finite_samples"] == finite.size and data["spanning_samples"] == int(spans.sum())
    assert data["spanning_probability"] == pytest.approx(spans.mean())
    independent = powerlaw.fit(finite, discrete=True, xmax=data["particles"], min_tail=10)
    assert data["alpha_power_law"] == pytest.approx(independent.alpha, rel=1e-12)
    assert data["xmin"] == independent.xmin and data["n_tail"] == independent.n_tail
    if data["window"] == "power_law":
        assert data["alpha"] == data["alpha_power_law"]
        lo, hi = data["alpha_ci"]
        assert lo <= data["alpha"] <= hi
    everything = powerlaw.fit(sizes.ravel(), discrete=True, xmax=data["particles"], min_tail=10)
    assert data["alpha_all"] == pytest.approx(everything.alpha, rel=1e-12)
    if data["cascade_alpha_power_law"] is not None:
        finite_c = c_sizes[~c_span]
        ref = powerlaw.fit(finite_c, discrete=True, xmax=data["particles"], min_tail=10)
        assert data["cascade_alpha_power_law"] == pytest.approx(ref.alpha, rel=1e-12)


def test_progress_is_called_once_per_frame(shear_traj):
    calls = []
    with Trajectory(shear_traj) as traj:
        plan = analysis.plan_analysis(traj, analysis.AnalysisOptions(every=4, bootstrap=0, seed_spanning=False))
        analysis.analyse_frames(traj, plan.frames, plan, progress=lambda done, total: calls.append((done, total)))
    assert calls == [(k + 1, len(plan.frames)) for k in range(len(plan.frames))]


# ----------------------------------------------------------------------------- spanning shortcut
def _brute_force_spanning(graph, z_iso, wall, rule, mode, positions=None, box=None):
    fixed = wall != 0
    free = np.flatnonzero(~fixed)
    members = cascade.fragile_cluster(graph, free.tolist(), z_iso, fixed=fixed, rule=rule)
    flags = np.zeros(graph.n_particles, dtype=bool)
    if mode == "walls":
        flags[free] = cascade.spanning(members, graph, wall_label=wall)
    else:
        flags[free] = cascade.spanning(members, graph, positions=positions, box=box)
    return flags, members


def test_seed_spanning_shortcut_is_exact_on_wall_frames(shear_traj):
    checked_spanning = 0
    with Trajectory(shear_traj) as traj:
        wall = traj.particle_array("wall")
        diameter = traj.particle_array("diameter")
        # every frame from 20: which frames hold spanning clusters depends on the trajectory's details
        # (a change of the integrator moves them), and the check needs some
        for k in range(20, traj.n_frames):
            c = traj.contacts(k)
            x = traj.position(k)
            graph = network.contact_graph(wall.size, c["i"], c["j"], overlap=c["overlap"])
            for rule in ("literal", "stable"):
                for z_iso in (2, 3):
                    fast, _ = analysis.seed_spanning(graph, z_iso, wall, diameter, "walls", rule=rule, positions=x)
                    slow, members = _brute_force_spanning(graph, z_iso, wall, rule, "walls")
                    np.testing.assert_array_equal(fast, slow)
                    bound = analysis.spanning_size_bound("walls", wall, diameter, x)
                    sizes = np.array([m.size for m in members])
                    assert np.all(sizes[slow[wall == 0]] > bound)
                    checked_spanning += int(slow.sum())
    assert checked_spanning > 0


def _periodic_packing(n=220, phi=0.86, seed=5):
    """Bidisperse disks relaxed a little in a periodic square (contacts from geometry)."""
    rng = np.random.default_rng(seed)
    d = np.where(rng.random(n) < 0.5, 1.0, 1.4)
    side = float(np.sqrt(np.sum(np.pi * d**2 / 4) / phi))
    x = rng.random((n, 2)) * side
    for _ in range(60):   # push overlapping pairs apart (a crude relaxation)
        i, j, ov = neighbours.contacts_from_disks(x, d / 2, box=(side, side))
        dv = x[j] - x[i]
        dv -= side * np.round(dv / side)
        u = dv / np.linalg.norm(dv, axis=1)[:, None]
        step = 0.25 * np.minimum(ov, 0.3)[:, None] * u
        np.add.at(x, i, -step)
        np.add.at(x, j, step)
        x %= side
    i, j, ov = neighbours.contacts_from_disks(x, d / 2, box=(side, side))
    return x, d, side, network.contact_graph(n, i, j, overlap=ov)


def test_seed_spanning_shortcut_is_exact_for_periodic_wrap():
    x, d, side, graph = _periodic_packing()
    wall = np.zeros(graph.n_particles, np.int8)
    found = 0
    for rule in ("literal", "stable"):
        for z_iso in (3, 4):
            fast, closures = analysis.seed_spanning(graph, z_iso, wall, d, "wrap-y", rule=rule, positions=x,
                                                    box=(side, side))
            slow, _ = _brute_force_spanning(graph, z_iso, wall, rule, "wrap-y", positions=x, box=(side, side))
            np.testing.assert_array_equal(fast, slow)
            assert closures <= graph.n_particles
            found += int(slow.sum())
    assert found > 0


# ----------------------------------------------------------------------------- periodic, z_iso
def test_periodic_trajectory_uses_wrap_and_scene_friction(periodic_traj, capsys, tmp_path):
    data = run_json(capsys, "analyze", periodic_traj, "--json", "--bootstrap", 0, "--min-tail", 10)
    assert data["spanning"] == "wrap-y" and data["z_iso"] == 3
    assert data["z_iso_source"].startswith("/parameters friction")
    frictionless = tmp_path / "frictionless.h5"
    frictionless.write_bytes(open(periodic_traj, "rb").read())
    with h5py.File(frictionless, "r+") as f:
        f["parameters"].attrs["friction"] = 0.0
    with Trajectory(frictionless) as traj:
        assert analysis.scene_z_iso(traj)[0] == 4
    with h5py.File(frictionless, "r+") as f:       # no attributes: the scene text's [contact].friction
        del f["parameters"].attrs["friction"]
        del f["parameters"].attrs["frictional"]
    with Trajectory(frictionless) as traj:
        z, source = analysis.scene_z_iso(traj)
    assert z == 3 and source.startswith("scene [contact].friction")


# ----------------------------------------------------------------------------- powerlaw
def test_powerlaw_command(tmp_path, capsys, monkeypatch):
    rng = np.random.default_rng(3)
    s = powerlaw.sample_discrete_powerlaw(2.1, 1, 3000, rng)
    path = tmp_path / "sizes.txt"
    path.write_text("# cluster sizes\n" + "\n".join(f"{v}  # sample" if k == 0 else str(v)
                                                  for k, v in enumerate(s)) + "\n\n")
    data = run_json(capsys, "powerlaw", path, "--discrete", "--json", "--bootstrap", 3)
    for key in ("alpha", "alpha_stderr", "xmin", "ks", "p_value", "n_tail", "samples"):
        assert key in data
    assert isinstance(data["xmin"], int) and isinstance(data["alpha"], float) and data["samples"] == 3000
    assert abs(data["alpha"] - 2.1) < 5 * data["alpha_stderr"] + 0.05
    assert 0.0 <= data["p_value"] <= 1.0
    fixed = run_json(capsys, "powerlaw", path, "--discrete", "--xmin", 3, "--json")
    assert fixed["xmin"] == 3 and fixed["p_value"] is None
    assert fixed["alpha"] == pytest.approx(powerlaw.fit(s, xmin=3).alpha)
    # stdin, continuous
    import io
    monkeypatch.setattr(sys, "stdin", io.StringIO("\n".join(str(v + 0.5) for v in s)))
    cont = run_json(capsys, "powerlaw", "-", "--json")
    assert cont["discrete"] is False and cont["alpha"] > 1


# ----------------------------------------------------------------------------- errors
@pytest.fixture()
def bad_files(tmp_path, shear_traj):
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(open(shear_traj, "rb").read()[:4000])
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f.create_dataset("x", data=np.arange(3))
    text = tmp_path / "bad.txt"
    text.write_text("1\n2\nthree\n")
    empty = tmp_path / "empty.txt"
    empty.write_text("# nothing\n")
    return {"truncated": truncated, "foreign": foreign, "text": text, "empty": empty}


ERROR_CASES = {
    "missing file": (["analyze", "notthere.h5"], "no such file"),
    "truncated": (["analyze", "{truncated}"], "not a readable HDF5 file"),
    "not refdem": (["analyze", "{foreign}"], "not a refdem trajectory"),
    "fragile frame": (["fragile", "{traj}", "--frame", "999"], "frame 999 is out of range"),
    "fragile missing": (["fragile", "notthere.h5", "--frame", "0"], "no such file"),
    "every 0": (["analyze", "{traj}", "--every", "0"], "every must be >= 1"),
    "z_iso 0": (["analyze", "{traj}", "--z-iso", "0"], "z_iso must be a positive integer"),
    "start": (["analyze", "{traj}", "--start", "9999"], "start frame 9999 is out of range"),
    "bootstrap": (["analyze", "{traj}", "--bootstrap", "-1"], "bootstrap must be >= 0"),
    "powerlaw missing": (["powerlaw", "notthere.txt"], "no such file"),
    "powerlaw word": (["powerlaw", "{text}"], "bad.txt:3: not a number"),
    "powerlaw empty": (["powerlaw", "{empty}"], "holds no numbers"),
    "powerlaw discrete": (["powerlaw", "{text}", "--discrete"], "not a number"),
    "plot two series": (["plot", "{traj}", "{traj}", "--kind", "series", "-o", "x.png"], "takes one trajectory"),
    "plot seed": (["plot", "{traj}", "--kind", "fragile", "--seed", "100000", "-o", "x.png"], "out of range"),
    "plot foreign": (["plot", "{foreign}", "--kind", "series", "-o", "x.png"], "not a refdem trajectory"),
    "bad rule": (["analyze", "{traj}", "--rule", "nope"], "invalid choice"),
}


@pytest.mark.parametrize("case", sorted(ERROR_CASES))
def test_bad_input_one_line_exit_2(case, bad_files, shear_traj, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv, expected = ERROR_CASES[case]
    argv = [a.format(traj=shear_traj, **bad_files) for a in argv]
    try:
        code = main(argv)
    except SystemExit as exc:       # argparse errors exit from inside parse_args
        code = exc.code
    out, err = capsys.readouterr()
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("refdem: error: "), err
    assert expected in lines[0]
    assert out == ""


def test_bad_input_no_traceback_in_a_real_process(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "refdem", "analyze", str(tmp_path / "notthere.h5")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"refdem: error: no such file: {str(tmp_path / 'notthere.h5')!r}"]


# ----------------------------------------------------------------------------- plots
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("kind", ["series", "clusters", "fragile"])
def test_plots_are_valid_pngs(kind, shear_traj, periodic_traj, capsys, tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / f"{kind}.png"
    extra = [periodic_traj] if kind == "clusters" else []
    code, _, err = run_cli(capsys, "plot", shear_traj, *extra, "--kind", kind, "-o", out)
    assert code == 0, err
    data = out.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 5000
    if kind == "fragile":
        code, _, err = run_cli(capsys, "plot", periodic_traj, "--kind", kind, "--frame", "2", "--seed", "5",
                               "-o", tmp_path / "f2.png")
        assert code == 0, err
        assert (tmp_path / "f2.png").read_bytes()[:8] == PNG_MAGIC


def test_log_binned_pdf_is_normalised():
    from refdem.analysis.plot import log_binned_pdf

    s = powerlaw.sample_discrete_powerlaw(2.0, 1, 5000, np.random.default_rng(1))
    centres, pdf, counts = log_binned_pdf(s)
    assert counts.sum() == s.size
    assert np.all(np.diff(centres) > 0)
    assert pdf[0] == pytest.approx(np.mean(s == 1))


def test_plan_and_partial_results_pickle(shear_traj):
    import pickle

    with Trajectory(shear_traj) as traj:
        plan = analysis.plan_analysis(traj, analysis.AnalysisOptions(every=5, bootstrap=0))
        part = analysis.analyse_frames(traj, plan.frames[1:3], plan)
    plan2, part2 = pickle.loads(pickle.dumps((plan, part)))
    assert plan2.fingerprint() == plan.fingerprint() == part2.fingerprint
    np.testing.assert_array_equal(part2.frames[0].sizes, part.frames[0].sizes)


def test_frame_progress_bar_counts_frames_and_stays_quiet_when_short():
    import io

    from refdem.cli.analysis import frame_progress

    bar = frame_progress(4, "analyze x.h5")
    bar.stream, bar.tty = io.StringIO(), False
    for k in range(1, 5):
        bar(k, 4)
    assert bar.stream.getvalue() == ""                  # under 2 s: nothing, not even at the end
    bar = frame_progress(4, "analyze x.h5")
    bar.stream, bar.tty, bar.delay = io.StringIO(), False, 0.0
    for k in range(1, 5):
        bar(k, 4)
    text = bar.stream.getvalue()
    assert "4/4 frames" in text and "frames/s" in text


def test_plot_without_matplotlib_is_one_line(shear_traj, capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)        # import matplotlib -> ImportError
    code, out, err = run_cli(capsys, "plot", shear_traj, "--kind", "series", "-o", tmp_path / "x.png")
    assert code == 2 and out == ""
    assert err.strip().splitlines() == ["refdem: error: plots need matplotlib, which is not installed: "
                                        "pip install 'refdem[plot]'"]
    assert not (tmp_path / "x.png").exists()
