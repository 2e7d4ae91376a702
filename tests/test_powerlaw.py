"""Tests of refdem.analysis.powerlaw: recovery, exactness, cross-checks with the `powerlaw` package."""

import warnings

import numpy as np
import powerlaw as alstott          # Alstott et al.'s package, an independent implementation
import pytest
from hypothesis import assume, given, settings, strategies as st
from scipy import optimize, special, stats

from refdem.analysis import powerlaw
from refdem.errors import InputError


def _rng(seed):
    return np.random.default_rng(seed)


def sample_with_head(alpha, n, xmin_true, head_fraction, rng):
    """Uniform head on 1..xmin_true-1, discrete power-law tail from xmin_true."""
    n_head = rng.binomial(n, head_fraction)
    head = rng.integers(1, xmin_true, n_head)
    tail = powerlaw.sample_discrete_powerlaw(alpha, xmin_true, n - n_head, rng)
    return rng.permutation(np.concatenate([head, tail]))


def sample_truncated_power_law(alpha, lam, xmin, n, rng):
    """Exact draws of s^-alpha e^{-lam s}: power-law draws thinned by e^{-lam (s - xmin)}."""
    out, have = [], 0
    while have < n:
        s = powerlaw.sample_discrete_powerlaw(alpha, xmin, 2 * n, rng)
        s = s[rng.random(s.size) < np.exp(-lam * (s - xmin))]
        out.append(s)
        have += s.size
    return np.concatenate(out)[:n]


def sample_discrete_lognormal(mu, sigma, n, rng):
    """round(X), X lognormal, kept where >= 1: exactly the 'interval' discrete lognormal."""
    x = np.round(np.exp(rng.normal(mu, sigma, 2 * n)))
    return x[x >= 1][:n].astype(np.int64)


def brute_force_ks(samples, alpha, xmin, xmax=None):
    """sup over all integers of |empirical CDF - model CDF|, by direct summation."""
    tail = samples[samples >= xmin]
    if xmax is not None:
        tail = tail[tail <= xmax]
    top = int(tail.max())
    s = np.arange(xmin, top + 1, dtype=float)
    norm = special.zeta(alpha, xmin) - (special.zeta(alpha, xmax + 1) if xmax else 0.0)
    model = np.cumsum(s ** -alpha) / norm
    empirical = np.searchsorted(np.sort(tail), s, side="right") / tail.size
    return np.max(np.abs(empirical - model))


# --------------------------------------------------------------------------- sampler


@pytest.mark.parametrize("alpha,xmin,xmax,table_size", [
    (2.1, 1, None, 2**14),     # default: table for s < 16385, rejection beyond
    (2.1, 1, None, 3),         # tiny table: nearly everything from the rejection sampler
    (1.5, 5, None, 10),
    (3.0, 2, 50, 4),           # bounded, rejection part bounded too
    (1.7, 1, 200, 2**14),      # bounded, all tabulated
])
def test_sampler_is_exact(alpha, xmin, xmax, table_size):
    rng = _rng(0)
    n = 200_000
    s = powerlaw.sample_discrete_powerlaw(alpha, xmin, n, rng, xmax=xmax, table_size=table_size)
    assert s.dtype == np.int64 and s.min() >= xmin
    if xmax is not None:
        assert s.max() <= xmax
    # bins: single values near xmin, then geometric; the last bin is open-ended
    top = 10**7 if xmax is None else xmax
    edges = np.unique(np.concatenate([np.arange(xmin, min(xmin + 6, top + 1)),
                                      np.round(np.geomspace(xmin + 6, top, 30))]))
    edges = edges[edges <= top].astype(float)
    end = 0.0 if xmax is None else special.zeta(alpha, xmax + 1.0)
    norm = special.zeta(alpha, xmin) - end
    zeta_at = special.zeta(alpha, edges)
    mass = (zeta_at - np.append(zeta_at[1:], end)) / norm
    observed = np.histogram(s, bins=np.append(edges, np.inf))[0]
    expected = mass * n
    assert expected.sum() == pytest.approx(n, rel=1e-9)
    # pool the sparse far bins into one
    keep = expected >= 5
    obs, exp = observed[keep], expected[keep]
    if not keep.all():
        obs = np.append(obs, observed[~keep].sum())
        exp = np.append(exp, expected[~keep].sum())
    assert stats.chisquare(obs, exp).pvalue > 1e-3


def test_sampler_reproducible_and_validated():
    a = powerlaw.sample_discrete_powerlaw(2.5, 3, 1000, 42)
    b = powerlaw.sample_discrete_powerlaw(2.5, 3, 1000, np.random.default_rng(42))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(InputError, match="alpha must be > 1"):
        powerlaw.sample_discrete_powerlaw(1.0, 1, 10)
    with pytest.raises(InputError, match="xmin of a discrete fit must be an integer"):
        powerlaw.sample_discrete_powerlaw(2.0, 1.5, 10)


# --------------------------------------------------------------------------- recovery


@pytest.mark.parametrize("alpha", [1.5, 2.1, 3.0])
def test_alpha_recovered_with_xmin_fixed(alpha):
    x = powerlaw.sample_discrete_powerlaw(alpha, 1, 100_000, _rng(10))
    f = powerlaw.fit(x, xmin=1)
    assert abs(f.alpha - alpha) < 0.02
    assert abs(f.alpha - alpha) < 4 * powerlaw.fisher_stderr(f)
    assert f.n_tail == f.n_total == 100_000 and not f.xmin_scanned
    assert f.alpha_stderr == pytest.approx((f.alpha - 1) / np.sqrt(1e5))


@pytest.mark.parametrize("alpha", [1.5, 2.1, 3.0])
def test_alpha_and_xmin_recovered_by_ks_scan_with_non_power_law_head(alpha):
    x = sample_with_head(alpha, 100_000, 20, 0.1, _rng(20))
    f = powerlaw.fit(x)
    assert f.xmin_scanned
    assert 20 <= f.xmin <= 30
    assert abs(f.alpha - alpha) < 0.02
    # xmin = 1 cannot describe the uniform head: the scan's KS is far smaller
    assert f.ks < 0.2 * powerlaw.fit(x, xmin=1).ks


def test_scan_caps_limit_the_candidates():
    x = sample_with_head(2.1, 20_000, 20, 0.3, _rng(21))
    capped = powerlaw.fit(x, xmin_max=10)
    assert capped.xmin <= 10
    big = powerlaw.fit(x, min_tail=19_000)
    assert big.n_tail >= 19_000
    few = powerlaw.fit(x, max_candidates=30)
    assert few.ks >= powerlaw.fit(x).ks - 1e-15


def test_mle_is_the_likelihood_maximum():
    """Compare with a generic bounded optimiser on the log-likelihood written out here."""
    x = powerlaw.sample_discrete_powerlaw(2.4, 3, 5000, _rng(30), xmax=400)
    for xmax in (None, 400):
        tail = x[x >= 5].astype(float)

        def nll(a):
            z = special.zeta(a, 5) - (special.zeta(a, xmax + 1) if xmax else 0.0)
            return a * np.log(tail).sum() + tail.size * np.log(z)

        ref = optimize.minimize_scalar(nll, bounds=(1.01, 6), method="bounded",
                                       options={"xatol": 1e-10}).x
        assert powerlaw.mle_alpha(tail, 5, xmax) == pytest.approx(ref, abs=1e-6)
        f = powerlaw.fit(x, xmin=5, xmax=xmax)
        assert f.alpha == pytest.approx(ref, abs=1e-6)
        assert f.loglikelihood == pytest.approx(-nll(f.alpha), rel=1e-12)


def test_xmax_truncation():
    rng = _rng(40)
    x = powerlaw.sample_discrete_powerlaw(1.5, 1, 100_000, rng, xmax=100)
    bounded = powerlaw.fit(x, xmin=1, xmax=100)
    unbounded = powerlaw.fit(x, xmin=1)
    assert abs(bounded.alpha - 1.5) < 0.02
    assert unbounded.alpha - 1.5 > 0.05          # ignoring the cut-off biases alpha up
    assert bounded.ks < 0.5 * unbounded.ks
    s = np.arange(1, 101)
    assert bounded.pdf(s).sum() == pytest.approx(1.0, abs=1e-12)
    assert bounded.pdf(101) == 0.0 and bounded.cdf(100) == pytest.approx(1.0)
    # samples above xmax are outside the range and not in the tail
    extra = np.concatenate([x, [500, 1000]])
    f = powerlaw.fit(extra, xmin=1, xmax=100)
    assert f.n_tail == x.size and f.n_total == x.size + 2
    assert f.alpha == pytest.approx(bounded.alpha)


def test_continuous_variant():
    rng = _rng(50)
    x = powerlaw.sample_continuous_powerlaw(2.5, 1.0, 100_000, rng)
    f = powerlaw.fit(x, discrete=False, xmin=1.0)
    assert f.alpha == pytest.approx(1 + x.size / np.log(x).sum(), rel=1e-12)
    assert abs(f.alpha - 2.5) < 0.02
    assert powerlaw.fisher_stderr(f) == pytest.approx(f.alpha_stderr, rel=1e-5)
    # head below 3 uniform, tail from 3; scan over at most 300 candidates
    head = rng.uniform(0.5, 3.0, 20_000)
    y = np.concatenate([head, 3.0 * powerlaw.sample_continuous_powerlaw(2.5, 1.0, 80_000, rng)])
    g = powerlaw.fit(y, discrete=False, max_candidates=300)
    assert 2.9 <= g.xmin <= 3.5 and abs(g.alpha - 2.5) < 0.03
    # bounded continuous: numeric MLE
    z = powerlaw.sample_continuous_powerlaw(1.8, 1.0, 50_000, rng, xmax=50.0)
    h = powerlaw.fit(z, discrete=False, xmin=1.0, xmax=50.0)
    assert abs(h.alpha - 1.8) < 0.02 and z.max() < 50.0


@pytest.mark.parametrize("alpha", [2.1, 3.0])
def test_fisher_stderr_matches_the_spread_of_estimates(alpha):
    rng = _rng(60)
    n, reps = 2000, 400
    estimates = np.array([powerlaw.fit(powerlaw.sample_discrete_powerlaw(alpha, 1, n, rng),
                                       xmin=1).alpha for _ in range(reps)])
    f = powerlaw.fit(powerlaw.sample_discrete_powerlaw(alpha, 1, n, rng), xmin=1)
    spread = estimates.std(ddof=1)
    # std of a std from 400 samples: ~3.5 %
    assert powerlaw.fisher_stderr(f) == pytest.approx(spread, rel=0.12)
    # the continuous-limit formula is too small at xmin = 1
    assert f.alpha_stderr < 0.95 * powerlaw.fisher_stderr(f)


# --------------------------------------------------------------------------- KS distance


def test_ks_is_the_exact_supremum_over_integers():
    x = sample_with_head(2.2, 3000, 8, 0.3, _rng(70))
    for xmin, xmax in ((1, None), (8, None), (8, 300)):
        f = powerlaw.fit(x, xmin=xmin, xmax=xmax)
        assert f.ks == pytest.approx(brute_force_ks(x, f.alpha, xmin, xmax), abs=1e-12)
        assert powerlaw.ks_distance(x, f) == pytest.approx(f.ks, abs=1e-15)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(1, 60), min_size=3, max_size=80), st.integers(1, 5))
def test_ks_and_mle_properties(values, xmin):
    x = np.array(values)
    assume(np.sum(x >= xmin) >= 3)
    f = powerlaw.fit(x, xmin=xmin, min_tail=3)
    assert 0.0 <= f.ks <= 1.0
    assert f.ks == pytest.approx(brute_force_ks(x, f.alpha, xmin), abs=1e-9)
    # the estimate maximises the likelihood inside the bounds
    tail = x[x >= xmin].astype(float)

    def loglik(a):
        return -a * np.log(tail).sum() - tail.size * np.log(special.zeta(a, xmin))

    lo, hi = powerlaw.ALPHA_BOUNDS
    for step in (-1e-3, 1e-3):
        if lo + 2e-3 < f.alpha + step < hi:
            assert loglik(f.alpha) >= loglik(f.alpha + step) - 1e-9
    # the order of the samples does not matter
    g = powerlaw.fit(x[::-1], xmin=xmin, min_tail=3)
    assert g.alpha == f.alpha and g.ks == f.ks


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(1.0, 1e3), min_size=5, max_size=50, unique=True),
       st.floats(0.01, 100.0))
def test_continuous_fit_is_scale_invariant(values, scale):
    x = np.array(values)
    assume(np.ptp(x) > 1e-3)
    a = powerlaw.fit(x, discrete=False, min_tail=5)
    b = powerlaw.fit(x * scale, discrete=False, min_tail=5)
    assert b.xmin == pytest.approx(a.xmin * scale, rel=1e-9)
    assert b.alpha == pytest.approx(a.alpha, rel=1e-7)
    assert b.ks == pytest.approx(a.ks, abs=1e-7)


# --------------------------------------------------------------------------- cross-check


def _alstott_fit(x, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = alstott.Fit(x, discrete=True, verbose=False, **kwargs)
        result.power_law         # fitted on first access
        return result


@pytest.mark.parametrize("alpha", [1.5, 2.1, 3.0])
@pytest.mark.parametrize("xmin", [1, 4])
def test_agrees_with_powerlaw_package_exact_discrete_mle(alpha, xmin):
    """The package's exact discrete MLE (numerical, Nelder-Mead with tol 1e-4).

    Its default alpha range is [0, 3], which clips alpha = 3 data; it is widened here.
    """
    x = powerlaw.sample_discrete_powerlaw(alpha, 1, 100_000, _rng(80))
    mine = powerlaw.fit(x, xmin=xmin)
    theirs = _alstott_fit(x, xmin=xmin, estimate_discrete=False,
                          parameter_ranges={"alpha": [1.0, 6.0]}).power_law
    assert theirs.n == mine.n_tail
    assert mine.alpha == pytest.approx(theirs.alpha, abs=1e-3)
    assert theirs.standard_err == pytest.approx(mine.alpha_stderr, rel=1e-3)


def test_powerlaw_package_default_for_large_xmin_is_the_approximate_estimator():
    """For xmin >= 10 the package defaults to CSN eq. 3.7,
    1 + n / sum ln(x / (xmin - 1/2)): an approximation to the exact discrete MLE."""
    x = powerlaw.sample_discrete_powerlaw(2.1, 1, 100_000, _rng(81))
    tail = x[x >= 12]
    theirs = _alstott_fit(x, xmin=12).power_law.alpha
    approx = 1 + tail.size / np.log(tail / 11.5).sum()
    assert theirs == pytest.approx(approx, rel=1e-12)
    mine = powerlaw.fit(x, xmin=12).alpha
    assert 1e-5 < abs(mine - approx) < 5e-3


def test_agrees_with_powerlaw_package_continuous():
    x = powerlaw.sample_continuous_powerlaw(2.4, 2.0, 50_000, _rng(82))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        theirs = alstott.Fit(x, xmin=2.0, verbose=False).power_law
    mine = powerlaw.fit(x, discrete=False, xmin=2.0)
    assert mine.alpha == pytest.approx(theirs.alpha, rel=1e-12)
    assert mine.ks == pytest.approx(theirs.D, abs=1e-9)


# Not ("power_law", "exponential"): the package floors each sample's likelihood at the
# smallest double (log-likelihood -706.9), so for heavy tails, where lambda * s > 700,
# its exponential log-likelihood and R are wrong (measured: R = 4442 against 4509).
@pytest.mark.parametrize("name,alternative", [
    ("geometric", "exponential"),
    ("power_law", "lognormal"), ("lognormal", "lognormal"),
    ("truncated", "truncated_power_law"),
])
def test_likelihood_ratio_agrees_with_powerlaw_package(name, alternative):
    rng = _rng(83)
    data = {"power_law": lambda: powerlaw.sample_discrete_powerlaw(2.1, 1, 5000, rng),
            "geometric": lambda: rng.geometric(0.05, 5000),
            "lognormal": lambda: sample_discrete_lognormal(2.5, 0.7, 5000, rng),
            "truncated": lambda: sample_truncated_power_law(1.5, 0.01, 1, 5000, rng)}[name]()
    f = powerlaw.fit(data, xmin=1)
    mine = powerlaw.compare(data, f, alternative)
    package = _alstott_fit(data, xmin=1, estimate_discrete=False,
                           parameter_ranges={"alpha": [1.0, 6.0]})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        R, _ = package.distribution_compare("power_law", alternative, normalized_ratio=False)
    assert mine.R == pytest.approx(R, rel=1e-3, abs=1e-2)


# --------------------------------------------------------------------------- bootstrap


def test_bootstrap_p_large_for_power_law_data():
    x = powerlaw.sample_discrete_powerlaw(2.1, 1, 3000, _rng(90))
    f = powerlaw.fit(x, min_tail=300)
    res = powerlaw.bootstrap_pvalue(x, f, n_sets=100, seed=1)
    assert res.p_value > 0.1
    assert res.ks_synthetic.shape == (100,) and res.ks_observed == f.ks
    again = powerlaw.bootstrap_pvalue(x, f, n_sets=100, seed=1)
    np.testing.assert_array_equal(again.ks_synthetic, res.ks_synthetic)


@pytest.mark.parametrize("name", ["geometric", "lognormal"])
def test_bootstrap_p_tiny_for_non_power_law_data(name):
    rng = _rng(91)
    x = (rng.geometric(0.05, 3000) if name == "geometric"
         else sample_discrete_lognormal(2.5, 0.7, 3000, rng))
    f = powerlaw.fit(x, min_tail=300)
    assert powerlaw.bootstrap_pvalue(x, f, n_sets=100, seed=2).p_value < 0.02
    fixed = powerlaw.fit(x, xmin=1)
    assert powerlaw.bootstrap_pvalue(x, fixed, n_sets=50, seed=3).p_value == 0.0


def test_bootstrap_p_is_spread_under_the_null():
    """p-values of power-law data sets are roughly uniform, not piled at 0 or 1."""
    rng = _rng(92)
    p = []
    for k in range(20):
        x = powerlaw.sample_discrete_powerlaw(2.1, 1, 1000, rng)
        f = powerlaw.fit(x, min_tail=100)
        p.append(powerlaw.bootstrap_pvalue(x, f, n_sets=30, seed=k).p_value)
    p = np.array(p)
    assert 0.3 < p.mean() < 0.75
    assert np.mean(p < 0.1) <= 0.2


def test_bootstrap_keeps_a_fixed_xmin_and_the_head():
    """With fixed xmin, the synthetic sets are refitted at that xmin (no scan)."""
    x = sample_with_head(2.5, 4000, 10, 0.3, _rng(93))
    f = powerlaw.fit(x, xmin=10)
    res = powerlaw.bootstrap_pvalue(x, f, n_sets=60, seed=4)
    assert res.p_value > 0.1
    with pytest.raises(InputError, match="not the ones fitted"):
        powerlaw.bootstrap_pvalue(x[:-1], f, n_sets=5)


# --------------------------------------------------------------------------- likelihood ratios


def test_likelihood_ratios_favour_the_right_model():
    rng = _rng(100)
    pl_data = powerlaw.sample_discrete_powerlaw(2.1, 1, 5000, rng)
    f = powerlaw.fit(pl_data, xmin=1)
    exp = powerlaw.compare(pl_data, f, "exponential")
    assert exp.R > 0 and exp.p_value < 1e-3 and exp.normalized_R > 3
    logn = powerlaw.compare(pl_data, f, "lognormal")
    assert logn.R > 0 or logn.p_value > 0.05          # never significantly lognormal
    tpl = powerlaw.compare(pl_data, f, "truncated_power_law")
    assert tpl.nested and tpl.R <= 0 and tpl.p_value > 0.01

    geo = rng.geometric(0.05, 5000)
    g = powerlaw.fit(geo, xmin=1)
    r = powerlaw.compare(geo, g, "exponential")
    assert r.R < 0 and r.p_value < 1e-3
    assert r.parameters["lambda"] == pytest.approx(-np.log(0.95), rel=0.05)

    logn_data = sample_discrete_lognormal(2.5, 0.7, 5000, rng)
    h = powerlaw.fit(logn_data, xmin=1)
    r = powerlaw.compare(logn_data, h, "lognormal")
    assert r.R < 0 and r.p_value < 1e-3
    assert r.parameters["mu"] == pytest.approx(2.5, abs=0.05)
    assert r.parameters["sigma"] == pytest.approx(0.7, abs=0.05)

    tpl_data = sample_truncated_power_law(1.5, 0.01, 1, 5000, rng)
    k = powerlaw.fit(tpl_data, xmin=1)
    r = powerlaw.compare(tpl_data, k, "truncated_power_law")
    assert r.R < 0 and r.p_value < 1e-3
    assert r.parameters["alpha"] == pytest.approx(1.5, abs=0.1)
    assert r.parameters["lambda"] == pytest.approx(0.01, rel=0.3)


def test_compare_validates():
    x = powerlaw.sample_discrete_powerlaw(2.1, 1, 500, _rng(101))
    f = powerlaw.fit(x, xmin=1)
    with pytest.raises(InputError, match="unknown alternative"):
        powerlaw.compare(x, f, "stretched_exponential")
    with pytest.raises(InputError, match="n_tail"):
        powerlaw.compare(x[:-1], f, "exponential")


# --------------------------------------------------------------------------- correlated samples


def _overlapping_frames(rng, n_frames, clusters, copies, alpha=2.1, persist=1):
    """Each frame: `clusters` independent sizes, each counted `copies` times (many seeds
    land in the same cluster); each frame repeated `persist` times in a row."""
    frames = []
    for _ in range(n_frames // persist):
        sizes = powerlaw.sample_discrete_powerlaw(alpha, 1, clusters, rng)
        frames.extend([np.repeat(sizes, copies)] * persist)
    return frames


@pytest.mark.slow
def test_block_bootstrap_error_accounts_for_overlapping_clusters():
    rng = _rng(110)
    frames = _overlapping_frames(rng, 400, clusters=25, copies=10)
    res = powerlaw.block_bootstrap_alpha(frames, xmin=1, n_boot=400, seed=1)
    # the real spread: refit independent realisations of the same experiment
    spread = np.std([powerlaw.fit(np.concatenate(_overlapping_frames(rng, 400, 25, 10)),
                                  xmin=1).alpha for _ in range(60)], ddof=1)
    assert res.stderr == pytest.approx(spread, rel=0.3)
    # naive error ignores the 10 copies: too small by about sqrt(10)
    assert res.stderr / res.naive_stderr > 2.2
    assert res.ci_low < res.alpha < res.ci_high
    assert res.n_tail == 400 * 250 and res.alphas.shape == (400,)


def test_block_length_catches_frame_to_frame_persistence():
    rng = _rng(111)
    # clusters persist over 8 consecutive frames
    frames = _overlapping_frames(rng, 800, clusters=10, copies=1, persist=8)
    one = powerlaw.block_bootstrap_alpha(frames, xmin=1, n_boot=300, seed=2, block_length=1)
    long = powerlaw.block_bootstrap_alpha(frames, xmin=1, n_boot=300, seed=2, block_length=32)
    spread = np.std([powerlaw.fit(np.concatenate(
        _overlapping_frames(rng, 800, 10, 1, persist=8)), xmin=1).alpha for _ in range(60)],
        ddof=1)
    assert long.stderr == pytest.approx(spread, rel=0.3)
    assert one.stderr < 0.6 * long.stderr


def test_block_bootstrap_with_rescan_matches_fixed_for_clean_data():
    rng = _rng(112)
    frames = _overlapping_frames(rng, 60, clusters=50, copies=1)
    fixed = powerlaw.block_bootstrap_alpha(frames, xmin=1, n_boot=40, seed=3)
    rescanned = powerlaw.block_bootstrap_alpha(frames, n_boot=40, seed=3, rescan_xmin=True)
    assert rescanned.stderr >= 0.5 * fixed.stderr
    assert np.all(np.isfinite(rescanned.alphas))
    with pytest.raises(InputError, match="block_length"):
        powerlaw.block_bootstrap_alpha(frames, block_length=0)


# --------------------------------------------------------------------------- validation


def test_input_validation_names_the_problem():
    with pytest.raises(InputError, match="must be > 0"):
        powerlaw.fit([1, 2, 0, 3] * 20)
    with pytest.raises(InputError, match="must be integers"):
        powerlaw.fit([1, 2, 2.5] * 30)
    with pytest.raises(InputError, match="NaN"):
        powerlaw.fit([1, 2, np.nan] * 30, discrete=False)
    with pytest.raises(InputError, match="too few samples"):
        powerlaw.fit([1, 2, 3])
    with pytest.raises(InputError, match="too few samples in the tail"):
        powerlaw.fit(np.arange(1, 101), xmin=90)
    with pytest.raises(InputError, match="xmax"):
        powerlaw.fit(np.arange(1, 101), xmin=10, xmax=5)
    with pytest.raises(InputError, match="empty"):
        powerlaw.fit([])
    with pytest.raises(InputError, match="one-dimensional"):
        powerlaw.fit(np.ones((10, 10)))
    assert issubclass(InputError, ValueError)


# --------------------------------------------------------------------------- numerics


@pytest.mark.parametrize("alpha,lam,xmin,xmax", [
    (1.5, 0.01, 1, None), (2.1, 1e-5, 1, None), (0.5, 0.001, 3, None),
    (-1.0, 0.05, 1, None), (2.5, 1e-3, 5, 10**5), (1.2, 0.3, 2, None)])
def test_truncated_power_law_normalisation_equals_direct_sum(alpha, lam, xmin, xmax):
    top = xmax if xmax else int(xmin + 60 / lam + 10**5)
    s = np.arange(xmin, top + 1, dtype=float)
    direct = np.log(np.sum(np.exp(-alpha * np.log(s) - lam * s)))
    assert powerlaw._tpl_log_norm(alpha, lam, xmin, xmax, True) == pytest.approx(direct, abs=1e-12)


def test_fast_hurwitz_zeta_equals_scipy():
    q = np.concatenate([np.arange(1, 200.0), np.geomspace(200, 1e12, 500)])
    for alpha in (1.0001, 1.5, 2.1, 3.0, 4.5, 6.0):
        np.testing.assert_allclose(powerlaw._zeta(alpha, q), special.zeta(alpha, q), rtol=1e-12)
