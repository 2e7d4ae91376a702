"""``refdem bench throughput --vs-lammps``: the same work in refdem and LAMMPS (docs/performance.md).

The skip path runs everywhere (a subprocess whose PATH holds no LAMMPS binary); the quick
comparison runs where ``lmp`` or ``lmp_serial`` is on PATH and is skipped elsewhere.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import refdem
from refdem.cli.main import main
from refdem.io.lammps_export import lammps_binary

ROOT = Path(refdem.__file__).resolve().parents[1]


def test_vs_lammps_skips_cleanly_without_lmp(tmp_path):
    """PATH without lmp: one line, exit status 0, and the JSON says why nothing was measured."""
    empty = tmp_path / "bin"
    empty.mkdir()
    out = tmp_path / "vs.json"
    env = dict(os.environ, PATH=str(empty), PYTHONPATH=os.pathsep.join(p for p in (str(ROOT),
                                                                                   os.environ.get("PYTHONPATH")) if p))
    done = subprocess.run([sys.executable, "-m", "refdem", "bench", "throughput", "--vs-lammps", "--quick", "--json",
                           str(out), "--cache", str(tmp_path)], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("\n") == 1 and "skipped" in done.stdout and "lmp" in done.stdout
    result = json.loads(out.read_text())
    assert result["skipped"] == "no lmp"
    assert result["bench"] == "throughput" and result["command"].startswith("refdem bench throughput --quick --vs-lammps")


def test_vs_lammps_options_need_vs_lammps(capsys):
    assert main(["bench", "throughput", "--quick", "--steps", "10"]) == 2
    assert "--steps: only with --vs-lammps" in capsys.readouterr().err
    assert main(["bench", "throughput", "--quick", "--refdem-scheme", "default"]) == 2
    assert "--refdem-scheme: only with --vs-lammps" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["bench", "throughput", "--vs-lammps", "--sizes", "10,x"])


@pytest.mark.slow
@pytest.mark.skipif(lammps_binary() is None, reason="no LAMMPS binary (lmp or lmp_serial) on PATH")
def test_vs_lammps_quick_runs_both_codes(tmp_path, capsys):
    out = tmp_path / "vs.json"
    assert main(["bench", "throughput", "--vs-lammps", "--quick", "--json", str(out), "--cache", str(tmp_path)]) == 0
    r = json.loads(out.read_text())
    assert r["steps"] is None and r["pairs"] == 1 and r["lammps"] and "skipped" not in r
    assert [c["kind"] for c in r["cases"]] == ["packing", "cell"]
    for case in r["cases"]:
        assert {"system", "n", "n_free", "steps", "dt", "ratio_wall", "ratio_cpu", "ratio_stepping", "pair_ratios_wall",
                "first_run", "startup", "runs", "final_rms_difference"} <= set(case)
        for code in ("refdem", "lammps"):
            entry = case[code]
            assert entry["wall_s"] > 0 and entry["cpu_s"] > 0 and entry["particle_steps_per_s"] > 0
            assert {"startup_wall_s", "first_run_wall_s", "first_run_extra_wall_s", "stepping_wall_s"} <= set(entry)
            assert len(case["runs"][code]) == 1
        assert case["ratio_wall"] == pytest.approx(case["refdem"]["wall_s"] / case["lammps"]["wall_s"])
        assert case["lammps"]["loop_s"] > 0
        assert case["refdem"]["kernels_compiled_per_cached_run"] == 0  # the reference engine compiles nothing
        # the same system in both codes: after 200 steps the positions agree far below a diameter
        assert case["steps"] == 200 and case["final_rms_difference"]["step"] > 0
        assert case["final_rms_difference"]["rms_mean_diameters"] < 1e-3
    assert [c["n_free"] for c in r["cases"]] == [200, 40]
    text = capsys.readouterr().out
    assert "| system | N free | steps | refdem wall s | LAMMPS wall s | ratio (wall) |" in text
