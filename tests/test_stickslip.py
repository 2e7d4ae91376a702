"""Tests of refdem.analysis.stickslip on synthetic sawtooth records with planted slips."""

from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from refdem.analysis import stickslip
from refdem.errors import InputError


@dataclass
class Sawtooth:
    time: np.ndarray
    energy: np.ndarray
    stress: np.ndarray
    kinetic: np.ndarray
    starts: np.ndarray      # sample index of each planted peak (slip start)
    ends: np.ndarray        # sample index of each planted bottom (slip end)
    drops: np.ndarray       # planted energy drops (noise-free)
    ke_peaks: np.ndarray    # planted kinetic-energy peaks (noise-free)
    energy_noise: float


def make_sawtooth(seed=0, n_slips=25, n_samples=20000, dt=0.01, rise=1.0, energy_noise=0.002,
                  stress_per_energy=0.5, stress_noise=0.001, ke_base=0.01, jitter=0.0):
    """Linear rise (rate ``rise``), rapid linear drops over 3-8 samples, KE spike in slips."""
    rng = np.random.default_rng(seed)
    time = np.arange(n_samples) * dt
    if jitter:
        time = time + rng.uniform(-jitter, jitter, n_samples) * dt
    lengths = rng.integers(3, 9, n_slips)
    # slip starts spread over the record, at least 300 samples apart
    gaps = rng.integers(300, 700, n_slips)
    starts = 200 + np.cumsum(gaps) + np.concatenate(([0], np.cumsum(lengths)[:-1]))
    assert starts[-1] + lengths[-1] < n_samples - 100
    ends = starts + lengths
    drops = rng.uniform(0.5, 2.0, n_slips) * rise * dt * gaps   # about what the stick loaded
    ke_peaks = ke_base * rng.uniform(20, 60, n_slips)

    # noise-free energy: integrate the rate sample by sample
    rate = np.full(n_samples, rise)
    kinetic = np.full(n_samples, ke_base)
    for a, b, d, k in zip(starts, ends, drops, ke_peaks):
        span = time[b] - time[a]
        rate[a:b] = -d / span
        # triangular KE spike peaking in the middle of the slip, exactly k at its peak
        middle = (a + b) // 2
        kinetic[a:b + 1] = ke_base + (k - ke_base) * (1 - np.abs(np.arange(a, b + 1) - middle)
                                                      / (b - a))
    energy = 5.0 + np.concatenate(([0.0], np.cumsum(rate[:-1] * np.diff(time))))
    noisy_energy = energy + rng.normal(0, energy_noise, n_samples)
    stress = stress_per_energy * energy + rng.normal(0, stress_noise, n_samples)
    noisy_kinetic = kinetic * (1 + 0.05 * rng.standard_normal(n_samples))
    exact_drops = energy[starts] - energy[ends]
    exact_peaks = kinetic[[(a + b) // 2 for a, b in zip(starts, ends)]]
    assert np.allclose(exact_drops, drops)
    return Sawtooth(time, noisy_energy, stress, noisy_kinetic, starts, ends, drops, exact_peaks,
                    energy_noise)


def test_detector_finds_exactly_the_planted_slips():
    saw = make_sawtooth()
    cat = stickslip.slip_events(saw.time, saw.energy, saw.stress, saw.kinetic)
    assert len(cat) == saw.starts.size
    rec = cat.to_records()
    np.testing.assert_array_equal(rec.start_index, saw.starts)
    np.testing.assert_array_equal(rec.end_index, saw.ends)
    np.testing.assert_allclose(rec.start_time, saw.time[saw.starts])
    # drop from two noisy samples: within 5 sigma of sqrt(2) noise
    assert np.all(np.abs(rec.energy_drop - saw.drops) < 5 * np.sqrt(2) * saw.energy_noise)
    np.testing.assert_allclose(rec.stress_drop, 0.5 * saw.drops, atol=0.01)
    # peaks carry 5 % multiplicative noise
    np.testing.assert_allclose(rec.ke_peak, saw.ke_peaks, rtol=0.2)
    assert np.all(rec.ke_peak_ratio > 15)
    assert not rec.censored.any()
    assert cat.threshold < 0 and cat.release == 0.0


def test_stick_fraction_counts_slip_sample_cells():
    saw = make_sawtooth(seed=3)
    cat = stickslip.slip_events(saw.time, saw.energy, saw.stress, saw.kinetic)
    planted_slip_samples = np.sum(saw.ends - saw.starts + 1)
    dt = saw.time[1] - saw.time[0]
    expected = 1 - planted_slip_samples * dt / (saw.time[-1] - saw.time[0])
    assert cat.stick_fraction == pytest.approx(expected, rel=1e-9)
    assert cat.stick_fraction == pytest.approx(stickslip.stick_fraction(saw.time, cat.in_slip))
    assert cat.slip_fraction + cat.stick_fraction == pytest.approx(1.0)


@pytest.mark.parametrize("smooth", [3, 5, 7])
def test_smoothing_does_not_widen_the_events(smooth):
    """The moving average leaks a sharp fall into smooth // 2 samples on each side;
    the detector moves the boundaries back, so clean slips stay exact."""
    saw = make_sawtooth()
    rec = stickslip.slip_events(saw.time, saw.energy, smooth=smooth).to_records()
    np.testing.assert_array_equal(rec.start_index, saw.starts)
    np.testing.assert_array_equal(rec.end_index, saw.ends)
    assert np.all(np.abs(rec.energy_drop - saw.drops) < 5 * np.sqrt(2) * saw.energy_noise)


def test_noisier_record_needs_smoothing_and_still_gives_the_planted_events():
    # rate noise ~ 0.7 sigma_E / dt = 1.4 x the loading rate: stick rates often < 0
    saw = make_sawtooth(seed=5, energy_noise=0.02, jitter=0.2)
    raw = stickslip.slip_events(saw.time, saw.energy)
    smooth = stickslip.slip_events(saw.time, saw.energy, smooth=3, min_drop=0.2)
    assert len(smooth) == saw.starts.size
    rec = smooth.to_records()
    assert np.all(np.abs(rec.start_index - saw.starts) <= 3)
    assert np.all(np.abs(rec.end_index - saw.ends) <= 3)
    assert np.all(np.abs(rec.energy_drop - saw.drops) < 0.15 * saw.drops + 0.1)
    # without smoothing and a drop filter the noise gives extra, spurious events
    assert len(raw) > saw.starts.size


def test_absolute_threshold_and_no_hysteresis():
    saw = make_sawtooth(seed=1)
    cat = stickslip.slip_events(saw.time, saw.energy, threshold=-1.0, hysteresis=False)
    assert cat.threshold == -1.0 and cat.release == -1.0
    assert len(cat) == saw.starts.size
    # the rate of each planted slip is far below -1: same samples either way
    assert np.all(cat.rate[cat.in_slip] < -1.0)
    # an absurd threshold finds nothing
    none = stickslip.slip_events(saw.time, saw.energy, threshold=-1e6)
    assert len(none) == 0 and none.stick_fraction == 1.0


def test_merge_gap_and_min_duration():
    t = np.arange(200.0)
    e = t.copy()
    # two drops separated by 3 rising samples, and one isolated 2-sample drop
    e[50:] -= 30; e[56:] -= 30; e[150:] -= 30
    base = stickslip.slip_events(t, e)
    assert [(ev.start_index, ev.end_index) for ev in base] == [(49, 50), (55, 56), (149, 150)]
    merged = stickslip.slip_events(t, e, merge_gap=5.0)
    assert [(ev.start_index, ev.end_index) for ev in merged] == [(49, 56), (149, 150)]
    assert merged[0].energy_drop == pytest.approx(e[49] - e[56])
    long_only = stickslip.slip_events(t, e, merge_gap=5.0, min_duration=2.0)
    assert [(ev.start_index, ev.end_index) for ev in long_only] == [(49, 56)]


def test_event_at_record_end_is_censored():
    t = np.arange(100.0)
    e = t.copy()
    e[99] -= 50
    cat = stickslip.slip_events(t, e)
    assert len(cat) == 1 and cat[0].censored and cat[0].end_index == 99


def test_pearson_matches_numpy_and_stress_energy_correlation():
    saw = make_sawtooth(seed=2, stress_noise=0.2)
    r = stickslip.pearson(saw.energy, saw.stress)
    assert r == pytest.approx(np.corrcoef(saw.energy, saw.stress)[0, 1], abs=1e-12)
    corr = stickslip.stress_energy_correlation(saw.time, saw.energy, saw.stress, steady_from=10.0)
    assert corr.n_samples == np.sum(saw.time >= 10.0)
    # levels: stress = E/2 + noise(0.2); the sawtooth spread of E dominates the noise
    window = saw.time >= 10.0
    sd_signal = 0.5 * np.std(saw.energy[window])
    expected = sd_signal / np.sqrt(sd_signal**2 + 0.2**2)
    assert corr.levels == pytest.approx(expected, abs=0.02)
    # increments: noise increments dominate everywhere but in slips: much weaker
    assert 0.0 < corr.increments < corr.levels - 0.3
    rng = np.random.default_rng(0)
    independent = stickslip.pearson(rng.normal(size=10000), rng.normal(size=10000))
    assert abs(independent) < 4 / np.sqrt(10000)


def test_pearson_rejects_constant_and_mismatched():
    with pytest.raises(InputError, match="constant"):
        stickslip.pearson(np.ones(10), np.arange(10))
    with pytest.raises(InputError, match="samples"):
        stickslip.pearson(np.arange(10), np.arange(9))


def _planted_in_slips(saw, cat, rng, per_slip=3):
    times = []
    for ev in cat:
        times.extend(rng.uniform(ev.start_time, ev.end_time, per_slip))
    return np.array(times)


@pytest.mark.parametrize("null", ["circular", "shuffle"])
def test_coincidence_of_events_planted_in_slips(null):
    saw = make_sawtooth(seed=4)
    cat = stickslip.slip_events(saw.time, saw.energy)
    rng = np.random.default_rng(1)
    events = _planted_in_slips(saw, cat, rng)
    res = stickslip.coincidence(events, cat, n_permutations=999, seed=2, null=null)
    assert res.fraction_in_slip == 1.0
    assert res.enrichment == pytest.approx(1 / cat.slip_fraction)
    assert res.p_value == pytest.approx(1 / 1000)     # none of 999 permutations as extreme
    assert res.n_events == events.size


@pytest.mark.parametrize("null", ["circular", "shuffle"])
def test_coincidence_of_random_events_is_chance(null):
    saw = make_sawtooth(seed=4)
    cat = stickslip.slip_events(saw.time, saw.energy)
    rng = np.random.default_rng(7)
    events = rng.uniform(saw.time[0], saw.time[-1], 3000)
    res = stickslip.coincidence(events, cat, n_permutations=999, seed=3, null=null)
    # 3000 events x slip fraction ~0.009: ~27 in slip, Poisson error ~20 %
    assert 0.01 > cat.slip_fraction > 0.005
    assert 0.6 < res.enrichment < 1.4
    assert res.p_value > 0.05
    assert np.mean(res.permuted_enrichment) == pytest.approx(1.0, abs=0.1)


def test_coincidence_null_is_calibrated():
    """Under the null (random events) p is valid: P(p <= 0.1) is about 0.1, not more.

    (With few events in slips the count is discrete and p, which counts ties, is
    conservative; 1000 events keep that small.)"""
    saw = make_sawtooth(seed=6)
    cat = stickslip.slip_events(saw.time, saw.energy)
    rng = np.random.default_rng(11)
    p = np.array([stickslip.coincidence(rng.uniform(saw.time[0], saw.time[-1], 1000), cat,
                                        n_permutations=199, seed=k).p_value for k in range(100)])
    assert 0.4 < p.mean() < 0.7
    assert np.mean(p <= 0.1) < 0.2
    assert np.mean(p <= 0.5) > 0.3


def test_coincidence_accepts_mask_and_intervals():
    saw = make_sawtooth(seed=4)
    cat = stickslip.slip_events(saw.time, saw.energy)
    events = _planted_in_slips(saw, cat, np.random.default_rng(1), per_slip=1)
    a = stickslip.coincidence(events, cat, n_permutations=99, seed=0)
    b = stickslip.coincidence(events, cat.in_slip, saw.time, n_permutations=99, seed=0)
    c = stickslip.coincidence(events, cat.intervals(), saw.time, n_permutations=99, seed=0)
    d = stickslip.coincidence(events, list(cat.events), saw.time, n_permutations=99, seed=0)
    for other in (b, c, d):
        assert other.enrichment == a.enrichment and other.p_value == a.p_value


def test_input_validation_names_the_problem():
    t = np.arange(10.0)
    with pytest.raises(InputError, match="increasing"):
        stickslip.slip_events(t[::-1], t)
    with pytest.raises(InputError, match="elastic_energy has 9"):
        stickslip.slip_events(t, t[:-1])
    with pytest.raises(InputError, match="NaN"):
        stickslip.slip_events(t, np.full(10, np.nan))
    with pytest.raises(InputError, match="smooth"):
        stickslip.slip_events(t, t, smooth=2)
    with pytest.raises(InputError, match="min_duration"):
        stickslip.slip_events(t, t, min_duration=-1)
    mask = np.zeros(10, bool)
    with pytest.raises(InputError, match="slip fraction"):
        stickslip.coincidence([1.0], mask, t)
    mask[3] = True
    with pytest.raises(InputError, match="lie in"):
        stickslip.coincidence([20.0], mask, t)
    with pytest.raises(InputError, match="null"):
        stickslip.coincidence([1.0], mask, t, null="iid")


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-10, 10, allow_nan=False), min_size=5, max_size=80),
       st.integers(1, 3))
def test_catalogue_invariants(values, half):
    """Events are disjoint, ordered, inside the record; the mask matches the events."""
    t = np.arange(len(values), dtype=float)
    e = np.cumsum(values)
    cat = stickslip.slip_events(t, e, smooth=2 * half - 1)
    ends = [-1]
    for ev in cat:
        assert ev.start_index > ends[-1] and ev.end_index >= ev.start_index
        assert np.all(cat.rate[ev.start_index:ev.end_index + 1] < cat.release)
        assert ev.min_rate < cat.threshold
        ends.append(ev.end_index)
    assert cat.in_slip.sum() == sum(ev.end_index - ev.start_index + 1 for ev in cat)
    assert 0.0 <= cat.stick_fraction <= 1.0
