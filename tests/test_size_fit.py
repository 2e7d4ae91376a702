"""The headline fit of cluster sizes: finite clusters only, an honest window, block-bootstrap errors."""

import numpy as np
import pytest

from refdem.analysis import frames as analysis, powerlaw


def _frames(samples, n_frames):
    return np.array_split(np.asarray(samples), n_frames)


def _size_fit(per_frame, spanning=None, known=True, **options):
    opts = analysis.AnalysisOptions(**{"bootstrap": 0, "block_bootstrap": 100, **options})
    spanning = spanning if spanning is not None else [np.zeros(len(f), bool) for f in per_frame]
    notes = []
    return analysis.fit_size_distribution(per_frame, spanning, opts, None, "sizes", notes, known), notes


def test_spanning_clusters_are_left_out_of_the_headline_fit():
    rng = np.random.default_rng(3)
    finite = powerlaw.sample_discrete_powerlaw(2.1, 1, 6000, rng)
    frames = _frames(finite, 30)
    # every frame also has 40 seeds in one spanning cluster of 450 particles: the bump a naive fit lands on
    sizes = [np.concatenate([f, np.full(40, 450)]) for f in frames]
    spans = [np.concatenate([np.zeros(f.size, bool), np.ones(40, bool)]) for f in frames]
    result, _ = _size_fit(sizes, spans)
    reference = powerlaw.fit(finite, discrete=True)
    assert result.fit.alpha == pytest.approx(reference.alpha, rel=1e-12)
    assert result.fit.xmin == reference.xmin
    assert result.n_spanning == 30 * 40 and result.n_finite == finite.size
    assert result.to_json()["spanning_probability"] == pytest.approx(1200 / (1200 + finite.size))
    assert abs(result.alpha - 2.1) < 0.1
    # the fit of all seeds is different (the bump), and reported on its own
    assert result.fit_all is not None and result.to_json()["alpha_all"] != pytest.approx(result.alpha)


def test_without_spanning_flags_every_cluster_counts_and_a_note_says_so():
    rng = np.random.default_rng(4)
    sizes = _frames(powerlaw.sample_discrete_powerlaw(2.5, 1, 3000, rng), 10)
    result, notes = _size_fit(sizes, known=False)
    assert result.n_spanning is None and result.to_json()["spanning_probability"] is None
    assert any("spanning not known" in n for n in notes)


def test_pure_power_law_keeps_the_power_law_window_and_its_ci_covers_the_truth():
    rng = np.random.default_rng(5)
    sizes = _frames(powerlaw.sample_discrete_powerlaw(2.1, 1, 8000, rng), 40)
    result, _ = _size_fit(sizes)
    data = result.to_json()
    assert data["window"] == "power_law" and data["cutoff_size"] is None
    lo, hi = data["alpha_ci"]
    assert lo < data["alpha"] < hi and lo < 2.1 < hi
    assert data["alpha_stderr"] >= result.fit.alpha_stderr  # never below the independent-sample error


def test_a_cut_off_in_the_data_gives_the_truncated_window():
    rng = np.random.default_rng(6)
    raw = powerlaw.sample_discrete_powerlaw(1.6, 1, 60000, rng)
    cutoff = 40.0
    kept = raw[rng.random(raw.size) < np.exp(-raw / cutoff)]
    result, _ = _size_fit(_frames(kept, 40))
    data = result.to_json()
    assert data["window"] == "truncated_power_law"
    assert data["lr_tpl_p"] < analysis.CUTOFF_P
    assert abs(data["alpha"] - 1.6) < 3 * data["alpha_stderr"]
    assert 0.6 * cutoff < data["cutoff_size"] < 1.6 * cutoff
    lo, hi = data["alpha_ci"]
    assert lo <= data["alpha"] <= hi


def test_size_fit_is_deterministic_for_a_seed():
    rng = np.random.default_rng(7)
    sizes = _frames(powerlaw.sample_discrete_powerlaw(2.3, 1, 4000, rng), 20)
    a, _ = _size_fit(sizes, seed=11, bootstrap=5)
    b, _ = _size_fit(sizes, seed=11, bootstrap=5)
    assert a.to_json() == b.to_json()


def test_default_block_length_grows_like_the_cube_root():
    assert analysis.default_block_length(1) == 1
    assert analysis.default_block_length(27) == 3
    assert analysis.default_block_length(1000) == 10
