"""``refdem compare A.h5 B.h5`` (docs/interop.md): exit 0 agree, 1 differ, 2 bad input."""

import json
import shutil

import numpy as np
import pytest

from refdem.analysis import compare
from refdem.cli.main import main
from tools_scenes import small_walls_trajectory


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return small_walls_trajectory(tmp_path_factory.mktemp("small"))


def test_a_run_agrees_with_itself(small, tmp_path, capsys):
    copy = tmp_path / "copy.h5"
    shutil.copyfile(small, copy)
    assert main(["compare", str(small), str(copy), "--json", "--sigmas", "0", "--rtol", "0", "--no-clusters"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["agree"] is True
    q = report["quantities"]
    assert q["trajectory"]["first"] == 0.0 and q["trajectory"]["decorrelation_time"] is None
    for name in ("phi_bulk", "coordination", "kinetic_energy", "elastic_energy", "shear_stress", "normal_stress",
                 "mu_eff"):
        assert q[name]["diff"] == 0.0 and q[name]["agree"], name
    assert q["shear_stress"]["source_a"] == "shear_stress_wall_bottom"
    assert report["tolerance"]["sigmas"] == 0.0


def test_different_runs_differ_at_zero_tolerance(small, tmp_path, capsys):
    other = tmp_path / "other.h5"
    assert main(["run", str(small.with_suffix(".toml")), "-o", str(other), "--steps", "400", "--quiet"]) == 0
    # same start, shorter run: the trajectories are the same up to 400 steps
    main(["compare", str(small), str(other), "--json", "--no-clusters"])
    report = json.loads(capsys.readouterr().out)
    assert report["quantities"]["trajectory"]["first"] == 0.0
    assert set(report["quantities"]["trajectory"]["rms"]) == {0.0}
    # a run with other physics (no friction) differs
    text = small.with_suffix(".toml").read_text().replace("friction = 0.5", "friction = 0.0")
    (tmp_path / "frictionless.toml").write_text(text)
    fl = tmp_path / "fl.h5"
    assert main(["run", str(tmp_path / "frictionless.toml"), "-o", str(fl), "--steps", "240", "--quiet"]) == 0
    code = main(["compare", str(small), str(fl), "--sigmas", "0", "--rtol", "0", "--no-clusters"])
    out = capsys.readouterr().out
    assert code == 1 and "DIFFER" in out and "DIFF" in out


def test_series_files_and_missing_stress(small, tmp_path, capsys):
    series = tmp_path / "walls.dat"
    series.write_text("# step time shear_stress_wall_bottom normal_stress_bottom\n0 0.0 0.5 1.0\n10 0.1 0.5 1.0\n")
    table = compare.CompareOptions(series_b=str(series), clusters=False)
    result = compare.compare_files(small, small, table)
    assert result.quantities["shear_stress"]["source_b"] == "shear_stress_wall_bottom"
    assert result.quantities["shear_stress"]["b"] == 0.5 or np.isnan(result.quantities["shear_stress"]["b"])


@pytest.mark.parametrize("argv, message", [
    (["--skip", "1.5"], "--skip must be"),
    (["--sigmas", "-1"], "--sigmas must be"),
    (["--series-b", "NOFILE"], "cannot read"),
])
def test_bad_input_is_one_line_exit_2(small, tmp_path, capsys, argv, message):
    argv = [a if a != "NOFILE" else str(tmp_path / "none.dat") for a in argv]
    assert main(["compare", str(small), str(small), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("refdem: error:") and message in err and err.count("\n") == 1


def test_bad_files(small, tmp_path, capsys):
    assert main(["compare", str(small), str(tmp_path / "none.h5")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.dat"
    bad.write_text("1 2 3\n")
    assert main(["compare", str(small), str(small), "--series-a", str(bad)]) == 2
    assert "header" in capsys.readouterr().err


def test_block_mean_counts_correlated_rows_once():
    rng = np.random.default_rng(1)
    white = rng.normal(size=4000)
    mean, err = compare.block_mean(white, 10)
    assert abs(mean) < 4 * err and err == pytest.approx(1 / np.sqrt(4000), rel=0.5)
    slow = np.repeat(rng.normal(size=20), 200)          # 20 independent values, each repeated
    _, err_slow = compare.block_mean(slow, 10)
    assert err_slow > 3 * (slow.std() / np.sqrt(slow.size))


def test_block_permutation_ks():
    rng = np.random.default_rng(2)
    same_a = [rng.geometric(0.3, 50) for _ in range(20)]
    same_b = [rng.geometric(0.3, 50) for _ in range(20)]
    other = [rng.geometric(0.15, 50) for _ in range(20)]
    assert compare.block_permutation_ks(same_a, same_b, permutations=200)[1] > 0.05
    assert compare.block_permutation_ks(same_a, other, permutations=200)[1] < 0.01
    from scipy.stats import ks_2samp

    x, y = np.concatenate(same_a), np.concatenate(other)
    assert compare.ks_distance(x, y) == pytest.approx(ks_2samp(x, y).statistic, rel=1e-12)


def test_cluster_adapter_uses_the_analysis(small):
    stats = compare.cluster_statistics(small, 0.0, 1e9)
    assert {"alpha", "alpha_stderr", "xmin", "xmax", "per_frame", "frames", "alpha_block_stderr"} <= set(stats)
    assert stats["frames"] == len(stats["per_frame"]) > 0
