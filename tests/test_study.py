"""``refdem study``: the grid validator, resumable runs (bit-identical to an uninterrupted run),
the quick grid end to end, and the cross-cell statistics."""

import json
import subprocess
import sys

import numpy as np
import pytest

from refdem.analysis import stickslip
from refdem.study import grid as study, metrics as studymetrics
from refdem.cli.main import main
from refdem.errors import InputError
from refdem.io.h5md import Trajectory


def test_grid_is_the_product_of_listed_values_and_slices_add_cells():
    raw = {"defaults": {"n": 100, "strain": 0.1},
           "grid": [{"inertial_number": [1e-2, 1e-3], "friction": [0.5, 0.7]},
                    {"inertial_number": 1e-3, "friction": 0.5},          # a duplicate: kept once
                    {"inertial_number": 1e-3, "n": [250, 500]}]}
    s = study.study_from_dict(raw)
    names = [c.name for c in s.cells]
    assert len(names) == len(set(names)) == 6
    assert {c.n for c in s.cells} == {100, 250, 500}
    # cells that differ only in I share one packing
    assert len({c.packing for c in s.cells if c.n == 100 and c.friction == 0.5}) == 1


@pytest.mark.parametrize("raw, message", [
    ({"grid": [{"inertial_numbr": [1e-2]}]}, "unknown key [[grid]] 1.inertial_numbr"),
    ({"defaults": {"n": "many"}}, "[defaults].n must be an integer"),
    ({"grid": [{"friction": [-0.1]}]}, "--friction must be >= 0"),
    ({"grid": [{"inertial_number": []}]}, "is an empty list"),
    ({"analysis": {"rules": ["loose"]}}, "[analysis].rules must be a list"),
    ({"study": {"transient_strain": -1}}, "[study].transient_strain"),
    ({"extra": {}}, "unknown section [extra]"),
])
def test_bad_grids_are_refused_with_the_key_named(raw, message):
    with pytest.raises(InputError, match=message.replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")):
        study.study_from_dict(raw)


def test_bad_grid_file_is_one_line_on_the_command_line(tmp_path, capsys):
    grid = tmp_path / "g.toml"
    grid.write_text("[grid\n")
    assert main(["study", str(grid), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("refdem: error:") and err.count("\n") == 1
    assert main(["study", "-o", str(tmp_path / "out")]) == 2


def test_estimate_is_printed_before_anything_runs(tmp_path, capsys):
    assert main(["study", "--quick", "-o", str(tmp_path / "q"), "--estimate"]) == 0
    cost = json.loads(capsys.readouterr().out)
    assert cost["cells"] == 2 and cost["total"] > 0 and not (tmp_path / "q").exists()


def test_stick_rise_fractions_of_a_sawtooth():
    t = np.linspace(0.0, 10.0, 1001)
    phase = np.mod(t, 2.0)
    energy = np.where(phase < 1.8, phase, 1.8 - 9.0 * (phase - 1.8))   # slow rise, fast fall
    stress = 2.0 * energy
    cat = stickslip.slip_events(t, energy)
    rising_e, rising_s = stickslip.stick_rise_fractions(t, energy, stress, cat.in_slip)
    assert len(cat) >= 4
    assert rising_e > 0.95 and rising_s > 0.95


def test_pooled_coincidence_counts_events_in_slips_over_runs():
    slips = np.array([[1.0, 2.0], [5.0, 6.0]])
    inside = (np.array([1.5, 5.5, 1.2]), slips, (0.0, 10.0))
    outside = (np.array([3.0, 8.0]), slips, (0.0, 10.0))
    res = stickslip.pooled_coincidence([inside, inside], n_permutations=500, seed=1)
    assert res["events"] == 6 and res["in_slip"] == 6
    assert res["expected"] == pytest.approx(6 * 0.2)
    assert res["enrichment"] == pytest.approx(5.0) and res["p_value"] < 0.01
    res = stickslip.pooled_coincidence([outside], n_permutations=200, seed=1)
    assert res["in_slip"] == 0 and res["p_value"] == pytest.approx(1.0)


def test_frame_permutation_test_separates_different_laws_only():
    rng = np.random.default_rng(2)
    from refdem.analysis import powerlaw

    a = [powerlaw.sample_discrete_powerlaw(2.1, 1, 300, rng) for _ in range(10)]
    b = [powerlaw.sample_discrete_powerlaw(2.1, 1, 300, rng) for _ in range(10)]
    c = [powerlaw.sample_discrete_powerlaw(3.0, 1, 300, rng) for _ in range(10)]
    assert studymetrics.frame_permutation_ks(a, b, n_permutations=200)["p_frames"] > 0.05
    assert studymetrics.frame_permutation_ks(a, c, n_permutations=200)["p_frames"] < 0.01


@pytest.mark.slow
def test_a_run_in_chunks_is_bit_identical_to_one_run(tmp_path, monkeypatch):
    """The study's resume path (refdem run, then --restart in chunks) gives the bytes of one run."""
    from refdem.engine import compiled

    engine = "compiled" if compiled.available() else "reference"   # bit-identical either way
    cell = study.Cell(n=60, stiffness=1e3, inertial_number=3.162e-2, strain=0.03, frames_per_strain=500)
    root = tmp_path / "s"
    for item in study.packing_commands(cell, root, engine, print):
        folder, command = item[:2]
        subprocess.run(command, cwd=folder, check=True)
    plan = study.run_plan(cell)
    monkeypatch.setattr(study, "CHUNK_SECONDS", 0.0)   # one frame per chunk: many restarts
    seen = []
    for item in study.run_commands(cell, root, engine, print, lambda *a: seen.append(a)):
        folder, command = item[:2]
        subprocess.run(command, cwd=folder, check=True)
    assert len(seen) > 3 and seen[-1][1] == plan["steps"]
    folder = root / "runs" / cell.name
    subprocess.run([sys.executable, "-m", "refdem", "run", "scene.toml", "-o", "whole.h5", "--steps",
                    str(plan["steps"]), "--quiet", "--engine", engine],
                   cwd=folder, check=True)
    with Trajectory(folder / "traj.h5") as chunked, Trajectory(folder / "whole.h5") as whole:
        assert chunked.n_frames == whole.n_frames
        np.testing.assert_array_equal(chunked.steps[:], whole.steps[:])
        for k in (1, chunked.n_frames - 1):
            assert chunked.position(k).tobytes() == whole.position(k).tobytes()
            assert chunked.velocity(k).tobytes() == whole.velocity(k).tobytes()
        e1 = chunked.observable("elastic_energy")[2]
        e2 = whole.observable("elastic_energy")[2]
        assert e1.tobytes() == e2.tobytes()


@pytest.mark.slow
def test_quick_study_end_to_end_and_a_rerun_does_nothing_new(tmp_path, capsys):
    out = tmp_path / "quick"
    assert main(["study", "--quick", "-o", str(out)]) == 0
    rows = json.loads((out / "study.json").read_text())
    assert isinstance(rows, list) and len(rows) == 2
    for row in rows:
        assert row["status"] == "complete"
        for key in ("inertial_number", "savage_number", "stiffness", "friction", "phi_bulk", "mu_eff", "mean_z",
                    "z_excess", "slip_events", "stick_fraction", "slips_per_strain", "stress_energy_r", "regime"):
            assert key in row, key
        for rule in ("literal", "stable"):
            fit = row["rules"][rule]
            for key in ("alpha", "alpha_ci", "xmin", "xmax", "window", "p_value", "lr_lognormal_R", "lr_tpl_p",
                        "alpha_all", "spanning_probability", "cascade_alpha", "z_excess"):
                assert key in fit, key
    from pathlib import Path

    page = (Path(__file__).resolve().parents[1] / "docs" / "study.md").read_text()
    undocumented = [key for key in rows[0] if f"`{key}`" not in page and key not in study.CELL_KEYS]
    assert not undocumented, f"study.json keys missing from docs/study.md: {undocumented}"
    analysis_page = (Path(__file__).resolve().parents[1] / "docs" / "analysis.md").read_text()
    for key in rows[0]["rules"]["stable"]:
        assert f"`{key}`" in page or f"`{key}`" in analysis_page or key.startswith("cascade_"), key
    header = (out / "study.csv").read_text().splitlines()[0].split(",")
    assert "name" in header and "literal.alpha" in header
    summary = json.loads((out / "summary.json").read_text())
    pairs = summary["rate_independence"]
    assert pairs and {p["rule"] for p in pairs} <= {"literal", "stable"}
    assert all("alpha_difference" in p for p in pairs)
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*.h5")}
    first = (out / "study.json").read_bytes()
    assert main(["study", "--quick", "-o", str(out), "--quiet"]) == 0
    assert (out / "study.json").read_bytes() == first
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.h5")} == before   # nothing was run again
