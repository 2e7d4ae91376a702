r"""Power-law fits of event-size distributions (Clauset, Shalizi & Newman 2009).

The method of Clauset, Shalizi & Newman, SIAM Review 51, 661 (2009) ("CSN"), written
from the paper, in plain numpy/scipy:

* :func:`fit` -- maximum-likelihood exponent of the discrete power law

  .. math:: P(s) = \frac{s^{-\alpha}}{\zeta(\alpha, x_\mathrm{min})
            - \zeta(\alpha, x_\mathrm{max} + 1)}, \qquad
            x_\mathrm{min} \le s \le x_\mathrm{max}

  (Hurwitz zeta; :math:`x_\mathrm{max} = \infty` unless a finite system size is given),
  or of the continuous one (closed form :math:`\hat\alpha = 1 + n / \sum \ln(x_i/x_\mathrm{min})`
  without ``xmax``), with :math:`x_\mathrm{min}` chosen by the minimum Kolmogorov-Smirnov
  distance between the tail data and the fitted law (CSN section 3.3).
* :func:`bootstrap_pvalue` -- goodness of fit by the semi-parametric bootstrap (CSN 4.1).
* :func:`compare` -- log-likelihood ratio (Vuong) tests against an exponential, a
  lognormal and a power law with exponential cut-off fitted on the same tail (CSN 5).
* :func:`block_bootstrap_alpha` -- the error of alpha when the samples are correlated
  (fragile clusters of many seeds overlap): resample whole frames, not samples.
* :func:`sample_discrete_powerlaw` -- exact, vectorised sampling of the discrete law.

Never fit a straight line to a log-log histogram: the estimate is biased, its error bar
is meaningless and it cannot be tested (CSN section 3.1, appendix A). See
``docs/powerlaw.md`` for the equations, the choices made here and measured numbers.

Exponent convention: ``alpha`` is the exponent of the probability (mass) function,
:math:`P(s) \propto s^{-\alpha}` (the paper's "-2.1"); the complementary CDF then falls
as :math:`s^{1-\alpha}`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy import integrate, optimize, special, stats

from refdem.errors import InputError

__all__ = [
    "ALPHA_BOUNDS",
    "PowerLawFit",
    "BootstrapResult",
    "LikelihoodRatio",
    "BlockBootstrapResult",
    "ALTERNATIVES",
    "fit",
    "mle_alpha",
    "ks_distance",
    "fisher_stderr",
    "loglikelihoods",
    "bootstrap_pvalue",
    "compare",
    "block_bootstrap_alpha",
    "block_rows",
    "truncated_power_law",
    "truncated_power_law_stderr",
    "truncated_power_law_pdf",
    "sample_discrete_powerlaw",
    "sample_continuous_powerlaw",
]

#: Search interval of the maximum-likelihood exponent. The lower end is open (the
#: discrete law without xmax is not normalisable at alpha = 1). An estimate equal to an
#: end means the likelihood still increased there: the data are no power law in range.
ALPHA_BOUNDS = (1.0, 6.0)

# Offset of the lowest alpha tried from 1 (the zeta function diverges at 1).
_ALPHA_FLOOR = 1e-6
# Step of the central differences of ln Z(alpha) (score and Fisher information).
_H_SCORE = 1e-5
_H_FISHER = 1e-3
# Bisection steps: the bracket (5 wide) shrinks to 5 / 2**60, below double precision.
_N_BISECT = 60


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class PowerLawFit:
    """A fitted power law and how it was obtained.

    Attributes
    ----------
    alpha : float
        Maximum-likelihood exponent of the PDF / probability mass function.
    alpha_stderr : float
        ``(alpha - 1) / sqrt(n_tail)`` (CSN eq. 3.2). This assumes independent samples
        and, for discrete data, large ``xmin``; :func:`fisher_stderr` gives the exact
        inverse-Fisher error of the discrete law and :func:`block_bootstrap_alpha` the
        error for correlated samples.
    xmin, xmax : float, float or None
        Lower and upper end of the fitted range (``xmax`` None: unbounded).
    n_tail, n_total : int
        Samples in ``[xmin, xmax]`` and samples given.
    ks : float
        Kolmogorov-Smirnov distance between the tail data and the fitted law.
    discrete : bool
        Discrete (integer) or continuous law.
    loglikelihood : float
        Total log-likelihood of the tail samples at ``alpha``.
    xmin_scanned, min_tail, xmin_max, max_candidates
        How ``xmin`` was chosen (scanned by KS or given), so that
        :func:`bootstrap_pvalue` repeats exactly the same procedure.
    """

    alpha: float
    alpha_stderr: float
    xmin: float
    xmax: float | None
    n_tail: int
    n_total: int
    ks: float
    discrete: bool
    loglikelihood: float = math.nan
    xmin_scanned: bool = False
    min_tail: int = 1
    xmin_max: float | None = None
    max_candidates: int | None = None

    def pdf(self, x) -> np.ndarray:
        """Probability mass (discrete) or density (continuous) at ``x``; 0 outside range."""
        x = np.asarray(x, dtype=float)
        inside = x >= self.xmin
        if self.xmax is not None:
            inside &= x <= self.xmax
        out = np.zeros_like(x)
        if self.discrete:
            inside &= x == np.round(x)
            out[inside] = np.exp(-self.alpha * np.log(x[inside])
                                 - _log_norm_discrete(self.alpha, self.xmin, self.xmax))
        else:
            out[inside] = np.exp(-self.alpha * np.log(x[inside])
                                 - _log_norm_continuous(self.alpha, self.xmin, self.xmax))
        return out

    def cdf(self, x) -> np.ndarray:
        """P(X <= x) of the fitted law (0 below xmin, 1 above xmax)."""
        x = np.asarray(x, dtype=float)
        lower = self.xmin
        clipped = np.clip(x, lower, np.inf if self.xmax is None else self.xmax)
        if self.discrete:
            out = _cdf_discrete(self.alpha, self.xmin, np.floor(clipped), self.xmax)
        else:
            out = _cdf_continuous(self.alpha, self.xmin, clipped, self.xmax)
        return np.where(x < lower, 0.0, out)


@dataclass(frozen=True)
class BootstrapResult:
    """Semi-parametric bootstrap goodness of fit (CSN section 4.1).

    ``p_value`` is the fraction of synthetic data sets whose KS distance (after the same
    fitting procedure, xmin scan included) is at least ``ks_observed``. CSN rule of
    thumb: the power law is ruled out when p <= 0.1. With ``n_sets`` sets p is known to
    about ``sqrt(p (1 - p) / n_sets)``.
    """

    p_value: float
    ks_observed: float
    ks_synthetic: np.ndarray
    n_sets: int
    seed: int | None


@dataclass(frozen=True)
class LikelihoodRatio:
    """Power law versus an alternative on the same tail (CSN section 5).

    ``R = sum_i [ln p_powerlaw(x_i) - ln p_alt(x_i)]``: positive favours the power law.
    ``normalized_R = R / (sigma sqrt(n))`` with sigma the standard deviation of the
    per-sample differences. ``p_value``: for non-nested alternatives Vuong's two-sided
    test of the sign of R (small p: the sign is significant); for the nested truncated
    power law the chi-square(1) test of ``-2 R`` (small p: the cut-off is significant).
    """

    alternative: str
    R: float
    normalized_R: float
    p_value: float
    nested: bool
    parameters: dict
    loglikelihood_power_law: float
    loglikelihood_alternative: float
    n_tail: int


@dataclass(frozen=True)
class BlockBootstrapResult:
    """Exponent and its error from resampling whole frames (moving block bootstrap).

    ``stderr`` is the standard deviation of ``alphas`` (the refits of resampled data);
    ``naive_stderr`` is ``(alpha - 1) / sqrt(n_tail)``, which assumes independent
    samples. ``ci_low``/``ci_high`` are the 2.5 and 97.5 percentiles of ``alphas``.
    """

    alpha: float
    stderr: float
    naive_stderr: float
    ci_low: float
    ci_high: float
    alphas: np.ndarray
    xmin: float
    n_tail: int
    n_frames: int
    block_length: int


# --------------------------------------------------------------------------- validation


def _as_samples(samples, discrete: bool, what: str = "samples") -> np.ndarray:
    """Validated 1-D float array of positive (and, if discrete, integer) values."""
    try:
        values = np.asarray(samples, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} must be an array of numbers ({exc})") from None
    values = values.reshape(-1) if values.ndim == 0 else values
    if values.ndim != 1:
        raise InputError(f"{what} must be one-dimensional, got shape {values.shape}")
    if values.size == 0:
        raise InputError(f"{what} is empty")
    if not np.all(np.isfinite(values)):
        raise InputError(f"{what} contains NaN or infinite values")
    if np.any(values <= 0):
        raise InputError(f"{what} must be > 0; smallest is {values.min():g}")
    if discrete and np.any(values != np.round(values)):
        bad = values[values != np.round(values)][0]
        raise InputError(f"discrete {what} must be integers; found {bad:g} "
                         "(use discrete=False for continuous data)")
    return values


def _check_range(xmin, xmax, discrete: bool) -> tuple[float | None, float | None]:
    if xmin is not None:
        xmin = float(xmin)
        if not (np.isfinite(xmin) and xmin > 0):
            raise InputError(f"xmin must be a finite number > 0, got {xmin}")
        if discrete and xmin != round(xmin):
            raise InputError(f"xmin of a discrete fit must be an integer, got {xmin}")
    if xmax is not None:
        xmax = float(xmax)
        if not (np.isfinite(xmax) and xmax > 0):
            raise InputError(f"xmax must be a finite number > 0 or None, got {xmax}")
        if discrete and xmax != round(xmax):
            raise InputError(f"xmax of a discrete fit must be an integer, got {xmax}")
        if xmin is not None and xmax <= xmin:
            raise InputError(f"xmax ({xmax:g}) must be larger than xmin ({xmin:g})")
    return xmin, xmax


def _rng(seed) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(seed)


# --------------------------------------------------------------------------- the law


def _log_norm_discrete(alpha, xmin, xmax):
    """ln Z, Z = sum_{s=xmin}^{xmax} s^-alpha (broadcasts over alpha and xmin)."""
    alpha = np.asarray(alpha, dtype=float)
    z = special.zeta(alpha, xmin)
    if xmax is not None:
        z = z - special.zeta(alpha, xmax + 1.0)
    return np.log(z)


def _log_norm_continuous(alpha, xmin, xmax):
    """ln Z, Z = int_{xmin}^{xmax} x^-alpha dx (alpha > 1; broadcasts)."""
    alpha = np.asarray(alpha, dtype=float)
    am1 = alpha - 1.0
    log_z = -np.log(am1) - am1 * np.log(xmin)
    if xmax is not None:
        # 1 - (xmax/xmin)^(1-alpha), written to keep precision
        log_z = log_z + np.log(-np.expm1(-am1 * np.log(xmax / xmin)))
    return log_z


# Above this argument the Hurwitz zeta is summed by Euler-Maclaurin (see _zeta).
_ZETA_EM_FROM = 30.0


def _zeta(alpha: float, q) -> np.ndarray:
    r"""Hurwitz zeta :math:`\zeta(\alpha, q) = \sum_{k \ge 0} (q + k)^{-\alpha}` for one alpha.

    For q >= 30 the Euler-Maclaurin expansion

    .. math:: \zeta(\alpha, q) = q^{-\alpha}\Big[\frac{q}{\alpha - 1} + \frac12
              + \sum_{k=1}^{4} \frac{B_{2k}}{(2k)!} (\alpha)_{2k-1} q^{1-2k}\Big]

    (relative error below 1e-12 for alpha <= 6) is about ten times faster than
    ``scipy.special.zeta``, which is used below 30. The KS scan over xmin evaluates
    the CDF of every candidate at every tail value, so this is its inner loop.
    """
    q = np.asarray(q, dtype=float)
    out = np.empty(q.shape)
    big = q >= _ZETA_EM_FROM
    out[~big] = special.zeta(alpha, q[~big])
    qb = q[big]
    a = alpha
    inv2 = 1.0 / (qb * qb)
    c1 = a / 12.0
    c3 = a * (a + 1) * (a + 2) / 720.0
    c5 = a * (a + 1) * (a + 2) * (a + 3) * (a + 4) / 30240.0
    c7 = a * (a + 1) * (a + 2) * (a + 3) * (a + 4) * (a + 5) * (a + 6) / 1209600.0
    series = qb / (a - 1.0) + 0.5 + (c1 - inv2 * (c3 - inv2 * (c5 - inv2 * c7))) / qb
    out[big] = np.exp(-a * np.log(qb)) * series
    return out


def _cdf_discrete(alpha, xmin, x, xmax):
    """P(S <= x) for integer x >= xmin of the discrete law (one alpha)."""
    alpha = float(alpha)
    head = float(special.zeta(alpha, xmin))
    end = 0.0 if xmax is None else float(special.zeta(alpha, xmax + 1.0))
    return (head - _zeta(alpha, np.asarray(x, dtype=float) + 1.0)) / (head - end)


def _cdf_continuous(alpha, xmin, x, xmax):
    am1 = alpha - 1.0
    tail = np.exp(-am1 * np.log(np.asarray(x, dtype=float) / xmin))
    end = 0.0 if xmax is None else math.exp(-am1 * math.log(xmax / xmin))
    return (1.0 - tail) / (1.0 - end)


def _solve_alpha(mean_log, xmin, xmax, discrete: bool, bounds=ALPHA_BOUNDS) -> np.ndarray:
    r"""Maximum-likelihood alpha for each (mean ln x, xmin) pair, vectorised.

    The log-likelihood per sample, :math:`\ell(\alpha) = -\alpha\,\overline{\ln x} - \ln
    Z(\alpha)`, is concave (ln Z is a log-partition function: its second derivative is
    the variance of ln x), so its derivative (the score) decreases monotonically and
    the maximum in the bounded interval is found by bisection of the sign of the score.
    The derivative of ln Z comes from central differences (step 1e-5; error ~1e-10).
    Returns the interval end when the maximum lies beyond it.
    """
    mean_log = np.asarray(mean_log, dtype=float)
    xmin = np.broadcast_to(np.asarray(xmin, dtype=float), mean_log.shape)
    log_norm = _log_norm_discrete if discrete else _log_norm_continuous
    lower = bounds[0] + _ALPHA_FLOOR + _H_SCORE
    upper = float(bounds[1])

    def score(alpha):
        dlogz = (log_norm(alpha + _H_SCORE, xmin, xmax)
                 - log_norm(alpha - _H_SCORE, xmin, xmax)) / (2.0 * _H_SCORE)
        return -mean_log - dlogz

    lo = np.full(mean_log.shape, lower)
    hi = np.full(mean_log.shape, upper)
    for _ in range(_N_BISECT):
        mid = 0.5 * (lo + hi)
        rising = score(mid) > 0.0
        lo = np.where(rising, mid, lo)
        hi = np.where(rising, hi, mid)
    alpha = 0.5 * (lo + hi)
    alpha = np.where(score(np.full(mean_log.shape, upper)) > 0.0, upper, alpha)
    alpha = np.where(score(np.full(mean_log.shape, lower)) < 0.0, lower, alpha)
    return alpha


def mle_alpha(tail, xmin: float, xmax: float | None = None, discrete: bool = True) -> float:
    """Maximum-likelihood exponent of samples already restricted to ``[xmin, xmax]``.

    Continuous and unbounded: the closed form ``1 + n / sum(ln(x / xmin))`` (CSN eq. 3.1).
    Otherwise the concave log-likelihood is maximised in :data:`ALPHA_BOUNDS`.
    """
    tail = _as_samples(tail, discrete, "tail")
    xmin, xmax = _check_range(xmin, xmax, discrete)
    if tail.min() < xmin or (xmax is not None and tail.max() > xmax):
        raise InputError("tail samples must lie in [xmin, xmax]")
    mean_log = float(np.mean(np.log(tail)))
    if not discrete and xmax is None:
        excess = mean_log - math.log(xmin)
        if excess <= 0.0:
            return ALPHA_BOUNDS[1]
        return float(np.clip(1.0 + 1.0 / excess, ALPHA_BOUNDS[0] + _ALPHA_FLOOR,
                             ALPHA_BOUNDS[1]))
    return float(_solve_alpha(np.array([mean_log]), xmin, xmax, discrete)[0])


def loglikelihoods(fit: PowerLawFit, tail) -> np.ndarray:
    """Per-sample log-likelihood ``ln P(x_i)`` of the fitted law (x in the fitted range)."""
    x = np.asarray(tail, dtype=float)
    norm = (_log_norm_discrete if fit.discrete else _log_norm_continuous)(
        fit.alpha, fit.xmin, fit.xmax)
    return -fit.alpha * np.log(x) - norm


def fisher_stderr(fit: PowerLawFit) -> float:
    r"""Inverse-Fisher standard error :math:`1/\sqrt{n\,(\ln Z)''(\alpha)}` (CSN eq. 3.6).

    For the discrete law this is the exact asymptotic error; the usual
    :math:`(\alpha - 1)/\sqrt{n}` is its large-``xmin`` limit and underestimates it at
    small ``xmin`` (at xmin = 1 by about 7 % for alpha = 2.1 and 20 % for alpha = 3).
    For the continuous law without ``xmax`` the two coincide. Independent samples
    assumed.
    """
    log_norm = _log_norm_discrete if fit.discrete else _log_norm_continuous

    def ln_z(alpha):
        return float(log_norm(alpha, fit.xmin, fit.xmax))

    h = min(_H_FISHER, 0.5 * (fit.alpha - 1.0))
    second = (ln_z(fit.alpha + h) - 2.0 * ln_z(fit.alpha) + ln_z(fit.alpha - h)) / h**2
    return float(1.0 / math.sqrt(fit.n_tail * second))


# --------------------------------------------------------------------------- KS and xmin


def _ks_discrete(alpha, xmin, values, counts, xmax) -> float:
    r"""Exact sup_x |S(x) - P(x)| for integer tail data (``values`` sorted unique).

    Both CDFs are right-continuous steps at integers; between two observed values the
    empirical CDF is flat while the model rises, so the supremum is attained at an
    observed value, at the integer just before the next one, or (empirical CDF 0) at
    the integer before the smallest observed value.
    """
    n = counts.sum()
    empirical = np.cumsum(counts) / n
    model_at = _cdf_discrete(alpha, xmin, values, xmax)
    gap = values[1:] - 1.0
    model_before_next = _cdf_discrete(alpha, xmin, gap, xmax)
    d = np.max(np.abs(empirical - model_at))
    if gap.size:
        d = max(d, np.max(np.abs(empirical[:-1] - model_before_next)))
    if values[0] > xmin:
        d = max(d, float(_cdf_discrete(alpha, xmin, np.array([values[0] - 1.0]), xmax)[0]))
    return float(d)


def _ks_continuous(alpha, xmin, values, counts, xmax) -> float:
    """sup |S - P| for continuous tail data; S jumps at the data, P is continuous."""
    n = counts.sum()
    empirical = np.cumsum(counts) / n
    below = np.concatenate(([0.0], empirical[:-1]))
    model = _cdf_continuous(alpha, xmin, values, xmax)
    return float(max(np.max(np.abs(empirical - model)), np.max(np.abs(below - model))))


def ks_distance(samples, fit_result: PowerLawFit) -> float:
    """KS distance between the samples in the fitted range and the fitted law."""
    x = _as_samples(samples, fit_result.discrete)
    tail = _restrict(x, fit_result.xmin, fit_result.xmax)
    values, counts = np.unique(tail, return_counts=True)
    ks = _ks_discrete if fit_result.discrete else _ks_continuous
    return ks(fit_result.alpha, fit_result.xmin, values, counts, fit_result.xmax)


def _restrict(x, xmin, xmax):
    keep = x >= xmin
    if xmax is not None:
        keep &= x <= xmax
    return x[keep]


def _candidates(values, counts, xmax, min_tail, xmin_max, max_candidates):
    """Indices into the sorted unique values that may serve as xmin."""
    in_range = np.ones(values.shape, bool) if xmax is None else values <= xmax
    tail_counts = np.cumsum((counts * in_range)[::-1])[::-1]
    ok = in_range & (tail_counts >= min_tail)
    if xmin_max is not None:
        ok &= values <= xmin_max
    index = np.flatnonzero(ok)
    if max_candidates is not None and index.size > max_candidates:
        # keep the candidates nearest to log-spaced values (dense where data are dense)
        targets = np.geomspace(values[index[0]], values[index[-1]], max_candidates)
        pick = np.searchsorted(values[index], targets).clip(0, index.size - 1)
        index = np.unique(index[pick])
    return index, tail_counts


def fit(samples, discrete: bool = True, xmin: float | None = None, xmax: float | None = None,
        min_tail: int = 50, *, xmin_max: float | None = None,
        max_candidates: int | None = None) -> PowerLawFit:
    """Fit a power law to the tail of ``samples`` by maximum likelihood.

    The samples are sorted first, so the result does not depend on their order, bit for bit
    (a sum of logarithms in another order rounds differently).

    Parameters
    ----------
    samples : array_like, shape (n,)
        Event sizes (> 0; integers when ``discrete``), e.g. fragile-cluster sizes.
    discrete : bool
        Discrete law with Hurwitz-zeta normalisation (cluster sizes) or continuous law.
    xmin : float or None
        Lower end of the power-law range. None: scan every distinct sample value whose
        tail holds at least ``min_tail`` samples (and that is <= ``xmin_max``) and keep
        the one with the smallest KS distance (CSN section 3.3; ties: the smallest).
    xmax : float or None
        Upper end of the support (finite system, e.g. the number of particles). Samples
        above it are outside the fitted range.
    min_tail : int
        Fewest tail samples a fit may rest on (guards the scan against tiny tails,
        where KS distances are small by chance).
    xmin_max : float or None
        Largest xmin the scan considers.
    max_candidates : int or None
        At most this many xmin candidates, picked log-spaced in value (for large
        continuous data sets, where each distinct value is a candidate).
    """
    x = np.sort(_as_samples(samples, discrete))
    xmin, xmax = _check_range(xmin, xmax, discrete)
    min_tail = int(min_tail)
    if min_tail < 1:
        raise InputError(f"min_tail must be >= 1, got {min_tail}")
    if x.size < min_tail:
        raise InputError(f"too few samples: {x.size} given, min_tail = {min_tail}")
    if max_candidates is not None and int(max_candidates) < 1:
        raise InputError(f"max_candidates must be >= 1 or None, got {max_candidates}")
    settings = dict(min_tail=min_tail, xmin_max=None if xmin_max is None else float(xmin_max),
                    max_candidates=None if max_candidates is None else int(max_candidates))

    if xmin is not None:
        tail = _restrict(x, xmin, xmax)
        if tail.size < min_tail:
            raise InputError(f"too few samples in the tail: {tail.size} in "
                             f"[{xmin:g}, {xmax if xmax is not None else 'inf'}], "
                             f"min_tail = {min_tail}")
        return _fit_fixed(tail, xmin, xmax, discrete, x.size, xmin_scanned=False, **settings)

    values, counts = np.unique(x, return_counts=True)
    index, tail_counts = _candidates(values, counts, xmax, min_tail, settings["xmin_max"],
                                     settings["max_candidates"])
    if index.size == 0:
        raise InputError(f"no xmin candidate has min_tail = {min_tail} samples in its tail "
                         f"({x.size} samples given)")
    in_range = np.ones(values.shape, bool) if xmax is None else values <= xmax
    logs = np.log(values)
    tail_log_sum = np.cumsum((counts * logs * in_range)[::-1])[::-1]
    n_cand = tail_counts[index]
    mean_log = tail_log_sum[index] / n_cand
    xmins = values[index]
    if discrete or xmax is not None:
        alphas = _solve_alpha(mean_log, xmins, xmax, discrete)
    else:
        excess = mean_log - np.log(xmins)
        with np.errstate(divide="ignore"):
            alphas = np.where(excess > 0, 1.0 + 1.0 / excess, ALPHA_BOUNDS[1])
        alphas = np.clip(alphas, ALPHA_BOUNDS[0] + _ALPHA_FLOOR, ALPHA_BOUNDS[1])
    ks = _ks_discrete if discrete else _ks_continuous
    last = values.size if xmax is None else int(np.searchsorted(values, xmax, side="right"))
    distances = np.array([ks(a, values[i], values[i:last], counts[i:last], xmax)
                          for a, i in zip(alphas, index)])
    best = int(np.argmin(distances))
    xmin_best = float(xmins[best])
    alpha = float(alphas[best])
    n_tail = int(n_cand[best])
    loglik = float(-alpha * tail_log_sum[index[best]]
                   - n_tail * (_log_norm_discrete if discrete else _log_norm_continuous)(
                       alpha, xmin_best, xmax))
    return PowerLawFit(alpha=alpha, alpha_stderr=(alpha - 1.0) / math.sqrt(n_tail),
                       xmin=xmin_best, xmax=xmax, n_tail=n_tail, n_total=int(x.size),
                       ks=float(distances[best]), discrete=discrete, loglikelihood=loglik,
                       xmin_scanned=True, **settings)


def _fit_fixed(tail, xmin, xmax, discrete, n_total, **extra) -> PowerLawFit:
    alpha = mle_alpha(tail, xmin, xmax, discrete)
    values, counts = np.unique(tail, return_counts=True)
    ks = (_ks_discrete if discrete else _ks_continuous)(alpha, xmin, values, counts, xmax)
    norm = (_log_norm_discrete if discrete else _log_norm_continuous)(alpha, xmin, xmax)
    loglik = float(-alpha * np.sum(np.log(tail)) - tail.size * norm)
    return PowerLawFit(alpha=alpha, alpha_stderr=(alpha - 1.0) / math.sqrt(tail.size),
                       xmin=float(xmin), xmax=xmax, n_tail=int(tail.size),
                       n_total=int(n_total), ks=ks, discrete=discrete,
                       loglikelihood=loglik, **extra)


def _refit(samples, like: PowerLawFit) -> PowerLawFit:
    """Fit ``samples`` with exactly the procedure that produced ``like``."""
    return fit(samples, discrete=like.discrete, xmin=None if like.xmin_scanned else like.xmin,
               xmax=like.xmax, min_tail=like.min_tail, xmin_max=like.xmin_max,
               max_candidates=like.max_candidates)


# --------------------------------------------------------------------------- sampling


def sample_discrete_powerlaw(alpha: float, xmin: int, size: int, rng=None,
                             xmax: int | None = None, *, table_size: int = 2**14) -> np.ndarray:
    r"""Exact draws from :math:`P(s) \propto s^{-\alpha}`, ``xmin <= s <= xmax``.

    Values below ``K = xmin + table_size`` come from the inverse CDF tabulated on those
    integers; the remaining probability mass, :math:`\sum_{s \ge K} P(s)` (Hurwitz zeta),
    is sampled exactly by rejection: propose ``s = floor(Y)`` with ``Y`` continuous
    Pareto on ``[K, xmax + 1)``, accept with probability
    :math:`s^{-\alpha} / (\int_s^{s+1} y^{-\alpha} dy\,(1 + 1/K)^{\alpha})`
    (at least :math:`(1 + 1/K)^{-\alpha}`, i.e. > 0.999 for the default table). No
    continuous approximation is made anywhere; the cost is O(size log table_size).

    Parameters
    ----------
    alpha : float
        Exponent, > 1.
    xmin, xmax : int
        Support; ``xmax`` None for an unbounded law.
    size : int
        Number of draws.
    rng : numpy.random.Generator, int or None
        Random generator or seed.

    Returns
    -------
    numpy.ndarray of int64, shape (size,)
    """
    alpha = float(alpha)
    if not (np.isfinite(alpha) and alpha > 1.0):
        raise InputError(f"alpha must be > 1 for sampling, got {alpha}")
    xmin_f, xmax_f = _check_range(xmin, xmax, True)
    if xmin_f is None:
        raise InputError("xmin is required")
    size = int(size)
    if size < 0:
        raise InputError(f"size must be >= 0, got {size}")
    if int(table_size) < 1:
        raise InputError(f"table_size must be >= 1, got {table_size}")
    rng = _rng(rng)
    first = int(xmin_f)
    cut = first + int(table_size)                     # K: first value not tabulated
    if xmax_f is not None and xmax_f < cut:
        cut = int(xmax_f) + 1
    norm = math.exp(float(_log_norm_discrete(alpha, first, xmax_f)))
    head_values = np.arange(first, cut, dtype=np.int64)
    head_cdf = np.cumsum(np.exp(-alpha * np.log(head_values.astype(float)))) / norm
    end = 0.0 if xmax_f is None else float(special.zeta(alpha, xmax_f + 1.0))
    tail_mass = max(0.0, (float(special.zeta(alpha, cut)) - end) / norm)
    if xmax_f is not None and cut > xmax_f:
        tail_mass = 0.0

    u = rng.random(size)
    out = np.empty(size, dtype=np.int64)
    in_head = u < 1.0 - tail_mass
    pick = np.searchsorted(head_cdf, u[in_head], side="right").clip(0, head_values.size - 1)
    out[in_head] = head_values[pick]
    n_tail = int(size - in_head.sum())
    if n_tail:
        out[~in_head] = _sample_tail_rejection(alpha, cut, xmax_f, n_tail, rng)
    return out


def _sample_tail_rejection(alpha, cut, xmax, n, rng) -> np.ndarray:
    """Exact draws from s^-alpha on integers [cut, xmax] (see sample_discrete_powerlaw)."""
    am1 = alpha - 1.0
    # fraction of the continuous Pareto mass on [cut, xmax + 1)
    span = 1.0 if xmax is None else -math.expm1(-am1 * math.log((xmax + 1.0) / cut))
    log_bound = alpha * math.log1p(1.0 / cut)
    accepted = []
    needed = n
    while needed:
        m = int(needed * (1.0 + 2.0 / cut)) + 8
        y = cut * np.exp(-np.log1p(-rng.random(m) * span) / am1)
        if not np.all(np.isfinite(y)) or y.max() >= 2.0**62:
            raise InputError(f"alpha = {alpha} is so close to 1 that draws overflow int64: "
                             "give a finite xmax")
        s = np.floor(y)
        if xmax is not None:
            s = np.minimum(s, xmax)
        inv = 1.0 / s
        # ln[ s^-alpha / int_s^{s+1} y^-alpha dy ] = ln(alpha-1) - ln s - ln(1 - (1+1/s)^(1-alpha))
        log_ratio = math.log(am1) - np.log(s) - np.log(-np.expm1(-am1 * np.log1p(inv)))
        keep = np.log(rng.random(m)) < log_ratio - log_bound
        s = s[keep][:needed]
        accepted.append(s.astype(np.int64))
        needed -= s.size
    return np.concatenate(accepted)


def sample_continuous_powerlaw(alpha: float, xmin: float, size: int, rng=None,
                               xmax: float | None = None) -> np.ndarray:
    """Draws from the continuous power law on ``[xmin, xmax)`` by inverting its CDF."""
    alpha = float(alpha)
    if not (np.isfinite(alpha) and alpha > 1.0):
        raise InputError(f"alpha must be > 1 for sampling, got {alpha}")
    xmin, xmax = _check_range(xmin, xmax, False)
    rng = _rng(rng)
    am1 = alpha - 1.0
    span = 1.0 if xmax is None else -math.expm1(-am1 * math.log(xmax / xmin))
    return xmin * np.exp(-np.log1p(-rng.random(int(size)) * span) / am1)


# --------------------------------------------------------------------------- bootstrap


def bootstrap_pvalue(samples, fit: PowerLawFit, n_sets: int = 1000, seed=None) -> BootstrapResult:
    """Goodness of fit of ``fit`` to ``samples`` by the semi-parametric bootstrap.

    Each synthetic set has ``n_total`` samples; each is, with probability
    ``n_tail / n_total``, a draw from the fitted law (:func:`sample_discrete_powerlaw`
    or the continuous law) and otherwise a value drawn uniformly (with replacement)
    from the observed samples outside ``[xmin, xmax]``. The synthetic set is refitted
    by the same procedure as ``fit`` (xmin scanned again if it was scanned, with the
    same ``min_tail``, ``xmin_max`` and ``max_candidates``), and its KS distance kept.
    p = fraction of synthetic KS >= observed KS (CSN section 4.1).
    """
    x = _as_samples(samples, fit.discrete)
    n_sets = int(n_sets)
    if n_sets < 1:
        raise InputError(f"n_sets must be >= 1, got {n_sets}")
    if x.size != fit.n_total:
        raise InputError(f"samples ({x.size}) are not the ones fitted (n_total = {fit.n_total})")
    rng = _rng(seed)
    if fit.xmax is None:
        outside = x[x < fit.xmin]
    else:
        outside = x[(x < fit.xmin) | (x > fit.xmax)]
    p_tail = fit.n_tail / fit.n_total if outside.size else 1.0
    synthetic = np.empty(n_sets)
    for k in range(n_sets):
        n_tail = int(rng.binomial(fit.n_total, p_tail))
        if fit.discrete:
            tail = sample_discrete_powerlaw(fit.alpha, int(fit.xmin), n_tail, rng,
                                            xmax=None if fit.xmax is None else int(fit.xmax))
        else:
            tail = sample_continuous_powerlaw(fit.alpha, fit.xmin, n_tail, rng, xmax=fit.xmax)
        rest = rng.choice(outside, size=fit.n_total - n_tail) if outside.size else np.empty(0)
        synthetic[k] = _refit(np.concatenate([rest, tail.astype(float)]), fit).ks
    p = float(np.mean(synthetic >= fit.ks))
    return BootstrapResult(p_value=p, ks_observed=fit.ks, ks_synthetic=synthetic,
                           n_sets=n_sets,
                           seed=seed if isinstance(seed, (int, type(None))) else None)


# --------------------------------------------------------------------------- alternatives


def _log_interval(log_lo: np.ndarray, log_hi: np.ndarray) -> np.ndarray:
    """ln(exp(log_hi) - exp(log_lo)) for log_hi >= log_lo, stable."""
    with np.errstate(divide="ignore"):
        return log_hi + np.log(-np.expm1(log_lo - log_hi))


def _log_normal_mass(lo, hi, mu, sigma):
    """ln P(lo < X <= hi) for ln X ~ N(mu, sigma^2), accurate in both tails."""
    z_lo = (np.log(lo) - mu) / sigma
    z_hi = (np.log(hi) - mu) / sigma if np.ndim(hi) or np.isfinite(hi) else np.inf
    z_lo, z_hi = np.broadcast_arrays(np.asarray(z_lo, float), np.asarray(z_hi, float))
    upper = z_lo > 0
    out = np.empty(z_lo.shape)
    # right tail: survival functions; left part: CDFs
    out[upper] = _log_interval(special.log_ndtr(-z_hi[upper]), special.log_ndtr(-z_lo[upper]))
    out[~upper] = _log_interval(special.log_ndtr(z_lo[~upper]), special.log_ndtr(z_hi[~upper]))
    return out


def _fit_exponential(tail, xmin, xmax, discrete):
    """Exponential e^{-lambda x} on the tail: geometric for discrete data."""
    excess = tail - xmin
    mean_excess = float(np.mean(excess))
    if mean_excess <= 0:
        raise InputError("all tail samples equal xmin: the exponential fit is degenerate")
    width = None if xmax is None else (xmax - xmin + (1.0 if discrete else 0.0))

    def logpdf(lam):
        if discrete:   # (1 - e^-lam) e^{-lam (s - xmin)} / (1 - e^{-lam (xmax - xmin + 1)})
            norm = np.log(-np.expm1(-lam))
        else:          # lam e^{-lam (x - xmin)} / (1 - e^{-lam (xmax - xmin)})
            norm = np.log(lam)
        if width is not None:
            norm = norm - np.log(-np.expm1(-lam * width))
        return norm - lam * excess

    if xmax is None:
        lam = math.log1p(1.0 / mean_excess) if discrete else 1.0 / mean_excess
    else:
        start = math.log(math.log1p(1.0 / mean_excess))
        res = optimize.minimize_scalar(lambda t: -np.sum(logpdf(math.exp(t))),
                                       bounds=(start - 20.0, start + 10.0), method="bounded",
                                       options={"xatol": 1e-10})
        lam = math.exp(res.x)
    return {"lambda": lam}, logpdf(lam)


def _fit_lognormal(tail, xmin, xmax, discrete):
    """Lognormal truncated to the tail; discrete: mass of [s - 1/2, s + 1/2)."""
    logs = np.log(tail)
    if discrete:
        lo_edge, hi_edge = tail - 0.5, tail + 0.5
        range_lo = xmin - 0.5
        range_hi = np.inf if xmax is None else xmax + 0.5
    else:
        range_lo, range_hi = xmin, (np.inf if xmax is None else xmax)

    def logpdf(params):
        mu, log_sigma = params
        sigma = math.exp(log_sigma)
        log_range = float(_log_normal_mass(np.array([range_lo]), np.array([range_hi]),
                                           mu, sigma)[0])
        if discrete:
            return _log_normal_mass(lo_edge, hi_edge, mu, sigma) - log_range
        z = (logs - mu) / sigma
        return -0.5 * z**2 - logs - log_sigma - 0.5 * math.log(2 * math.pi) - log_range

    def nll(params):
        value = -np.sum(logpdf(params))
        return value if np.isfinite(value) else 1e300

    start = np.array([logs.mean(), math.log(max(logs.std(), 0.1))])
    top = float(np.log(tail.max()))
    # mu far below ln(xmin) with a wide sigma is a lognormal mimicking a power law over
    # the tail; the bounds keep the search finite there (the likelihood is flat)
    bounds = [(-100.0, top + 20.0), (math.log(1e-3), math.log(100.0))]
    best = None
    for x0 in (start, np.array([math.log(xmin), start[1] + 1.0])):
        res = optimize.minimize(nll, x0, method="L-BFGS-B", bounds=bounds)
        if best is None or res.fun < best.fun:
            best = res
    best = optimize.minimize(nll, best.x, method="Nelder-Mead", bounds=bounds,
                             options={"xatol": 1e-8, "fatol": 1e-10, "maxiter": 4000})
    mu, log_sigma = best.x
    return {"mu": float(mu), "sigma": float(math.exp(log_sigma))}, logpdf(best.x)


# The direct sum of the truncated power law's normalisation runs this far above xmin;
# the rest is the integral from the last term's half-integer on (midpoint rule,
# relative error ~ alpha (alpha + 1) / (24 M^2) of that remainder).
_TPL_DIRECT_TERMS = 20000


def _tpl_log_norm(alpha, lam, xmin, xmax, discrete):
    """ln of sum_{s=xmin}^{xmax} s^-alpha e^{-lam s} (or the integral, continuous)."""
    if lam == 0.0:
        if alpha <= 1.0 and xmax is None:
            return math.inf
        return float((_log_norm_discrete if discrete else _log_norm_continuous)(alpha, xmin, xmax))
    # factor e^{-lam xmin} out to avoid underflow
    if discrete:
        last = xmin + _TPL_DIRECT_TERMS if xmax is None else min(xmax, xmin + _TPL_DIRECT_TERMS)
        s = np.arange(xmin, last + 1.0)
        terms = np.exp(-alpha * np.log(s / xmin) - lam * (s - xmin))
        total = terms.sum()
        start = last + 0.5
        stop = np.inf if xmax is None else xmax + 0.5
    else:
        total = 0.0
        start, stop = xmin, (np.inf if xmax is None else xmax)
    if start < stop:
        # y = start e^v: the integrand (y/xmin)^-alpha e^{-lam (y - xmin)} y dv decays
        # like exp(-lam start e^v); beyond lam start e^v = 50 it is below e^-50 of its
        # scale, so a finite interval suffices.
        v_end = math.log(max(50.0 / (lam * start), math.e))
        if np.isfinite(stop):
            v_end = min(v_end, math.log(stop / start))
        log_scale = math.log(start)

        def integrand(v):
            log_y = log_scale + v
            return math.exp(-alpha * (log_y - math.log(xmin)) - lam * (math.exp(log_y) - xmin)
                            + log_y)

        rest, _ = integrate.quad(integrand, 0.0, v_end, limit=200, epsabs=0.0, epsrel=1e-10)
        total += rest
    return math.log(total) - alpha * math.log(xmin) - lam * xmin


def _tpl_nll(params, sum_log, sum_x, n, xmin, xmax, discrete) -> float:
    """Negative log-likelihood of s^-alpha e^{-lambda s} from the tail's sufficient statistics."""
    alpha, lam = params
    value = alpha * sum_log + lam * sum_x + n * _tpl_log_norm(alpha, lam, xmin, xmax, discrete)
    return value if np.isfinite(value) else 1e300


def _fit_truncated_power_law(tail, xmin, xmax, discrete, start_alpha):
    """s^-alpha e^{-lambda s} on the tail (nested: lambda = 0 is the power law)."""
    logs = np.log(tail)
    sum_log, sum_x, n = float(logs.sum()), float(tail.sum()), tail.size

    def nll(params):
        return _tpl_nll(params, sum_log, sum_x, n, xmin, xmax, discrete)

    lam_scale = 1.0 / max(float(np.mean(tail)), 1e-300)
    # with a cut-off the law is normalisable for any alpha (a rising head is allowed)
    bounds = [(-ALPHA_BOUNDS[1], ALPHA_BOUNDS[1]), (0.0, 100.0 * lam_scale)]
    candidates = [np.array([start_alpha, 0.0])]
    starts = (np.array([start_alpha, 0.01 * lam_scale]),
              np.array([max(start_alpha - 0.5, 0.1), lam_scale]))
    for x0 in starts:
        res = optimize.minimize(nll, x0, method="L-BFGS-B", bounds=bounds)
        res = optimize.minimize(nll, res.x, method="Nelder-Mead", bounds=bounds,
                                options={"xatol": 1e-9, "fatol": 1e-10, "maxiter": 2000})
        candidates.append(res.x)
    best = min(candidates, key=nll)
    alpha, lam = float(best[0]), float(best[1])
    log_norm = _tpl_log_norm(alpha, lam, xmin, xmax, discrete)
    return {"alpha": alpha, "lambda": lam}, -alpha * logs - lam * tail - log_norm


#: Alternatives that :func:`compare` knows: name -> (fitter, nested in the power law).
ALTERNATIVES: dict[str, tuple[Callable, bool]] = {
    "exponential": (_fit_exponential, False),
    "lognormal": (_fit_lognormal, False),
    "truncated_power_law": (_fit_truncated_power_law, True),
}


def compare(samples, fit: PowerLawFit, alternative: str) -> LikelihoodRatio:
    """Log-likelihood ratio test of the fitted power law against ``alternative``.

    The alternative is fitted by maximum likelihood on the same tail ``[xmin, xmax]``
    and normalised on it (discrete: exponential = geometric, lognormal = interval mass
    of ``[s - 1/2, s + 1/2)``, truncated power law = sum over integers). Returns R,
    R / (sigma sqrt(n)) and the p-value; see :class:`LikelihoodRatio`.
    """
    if alternative not in ALTERNATIVES:
        raise InputError(f"unknown alternative {alternative!r}; allowed: {sorted(ALTERNATIVES)}")
    x = _as_samples(samples, fit.discrete)
    tail = _restrict(x, fit.xmin, fit.xmax)
    if tail.size != fit.n_tail:
        raise InputError(f"samples give {tail.size} tail values, the fit has n_tail = {fit.n_tail}")
    fitter, nested = ALTERNATIVES[alternative]
    if nested:
        params, log_alt = fitter(tail, fit.xmin, fit.xmax, fit.discrete, fit.alpha)
    else:
        params, log_alt = fitter(tail, fit.xmin, fit.xmax, fit.discrete)
    log_pl = loglikelihoods(fit, tail)
    diff = log_pl - log_alt
    ratio = float(diff.sum())
    n = diff.size
    sigma = float(diff.std())
    normalized = ratio / (sigma * math.sqrt(n)) if sigma > 0 else math.nan
    if nested:
        # the alternative contains the power law: it cannot be worse at its optimum
        ratio = min(ratio, 0.0)
        p = float(stats.chi2.sf(-2.0 * ratio, df=1))
    else:
        p = float(special.erfc(abs(ratio) / (sigma * math.sqrt(2.0 * n)))) if sigma > 0 else 1.0
    return LikelihoodRatio(alternative=alternative, R=ratio, normalized_R=normalized, p_value=p,
                           nested=nested, parameters=params,
                           loglikelihood_power_law=float(log_pl.sum()),
                           loglikelihood_alternative=float(np.sum(log_alt)), n_tail=int(n))


# --------------------------------------------------------------------------- correlated samples


def block_bootstrap_alpha(samples_per_frame: Sequence, *, discrete: bool = True,
                          xmin: float | None = None, xmax: float | None = None,
                          min_tail: int = 50, n_boot: int = 500, block_length: int = 1,
                          rescan_xmin: bool = False, seed=None) -> BlockBootstrapResult:
    """Error of alpha by resampling frames (snapshots), not individual samples.

    Fragile clusters of different seeds in one snapshot overlap (a spanning cluster is
    counted by many seeds) and consecutive snapshots share structure, so the samples
    are not independent and ``(alpha - 1)/sqrt(n)`` is too small. Here whole frames are
    the resampling unit: a moving block bootstrap (Kuensch 1989) draws
    ``ceil(n_frames / block_length)`` blocks of ``block_length`` consecutive frames with
    replacement, keeps the first ``n_frames`` frames, and refits. Choose
    ``block_length`` longer than the correlation time of the frames (check that the
    error stops growing with it).

    By default ``xmin`` is that of the fit to all frames (scanned if not given) and is
    kept fixed in the replicates, so each refit depends only on the count and the sum
    of ln s of the tail samples of the chosen frames and all replicates are solved at
    once; ``rescan_xmin=True`` repeats the xmin scan in every replicate (slower; the
    error then includes the uncertainty of xmin).
    """
    frames = [_as_samples(f, discrete, f"frame {k}") if np.size(f) else np.empty(0)
              for k, f in enumerate(samples_per_frame)]
    n_frames = len(frames)
    if n_frames < 2:
        raise InputError(f"need at least 2 frames, got {n_frames}")
    block_length = int(block_length)
    if not 1 <= block_length <= n_frames:
        raise InputError(f"block_length must be in [1, {n_frames}], got {block_length}")
    n_boot = int(n_boot)
    if n_boot < 2:
        raise InputError(f"n_boot must be >= 2, got {n_boot}")
    rng = _rng(seed)
    everything = np.concatenate(frames)
    base = fit(everything, discrete=discrete, xmin=xmin, xmax=xmax, min_tail=min_tail)
    chosen = block_rows(n_frames, n_boot, block_length, rng)

    if rescan_xmin:
        alphas = np.array([_refit_frames(frames, rows, base) for rows in chosen])
    else:
        tails = [_restrict(f, base.xmin, base.xmax) for f in frames]
        counts = np.array([t.size for t in tails], dtype=float)
        log_sums = np.array([np.log(t).sum() for t in tails])
        n_rep = counts[chosen].sum(axis=1)
        if np.any(n_rep == 0):
            raise InputError("a bootstrap replicate has no tail samples: too few frames "
                             "with samples above xmin")
        mean_log = log_sums[chosen].sum(axis=1) / n_rep
        if discrete or base.xmax is not None:
            alphas = _solve_alpha(mean_log, base.xmin, base.xmax, discrete)
        else:
            alphas = 1.0 + 1.0 / (mean_log - math.log(base.xmin))
    return BlockBootstrapResult(alpha=base.alpha, stderr=float(np.std(alphas, ddof=1)),
                                naive_stderr=base.alpha_stderr,
                                ci_low=float(np.percentile(alphas, 2.5)),
                                ci_high=float(np.percentile(alphas, 97.5)),
                                alphas=alphas, xmin=base.xmin, n_tail=base.n_tail,
                                n_frames=n_frames, block_length=block_length)


def block_rows(n_frames: int, n_boot: int, block_length: int, rng) -> np.ndarray:
    """(n_boot, n_frames) frame indices of a moving block bootstrap (Kuensch 1989):
    ``ceil(n_frames / block_length)`` blocks of consecutive frames drawn with replacement,
    the first ``n_frames`` kept."""
    n_blocks = -(-n_frames // block_length)
    starts = rng.integers(0, n_frames - block_length + 1, size=(n_boot, n_blocks))
    return (starts[:, :, None] + np.arange(block_length)).reshape(n_boot, -1)[:, :n_frames]


def truncated_power_law(samples, xmin: float, xmax: float | None = None, discrete: bool = True,
                        start_alpha: float = 2.0) -> tuple[float, float]:
    r"""Maximum-likelihood (alpha, lambda) of :math:`P(s) \propto s^{-\alpha} e^{-\lambda s}`
    on ``[xmin, xmax]`` (the cut-off size is :math:`1/\lambda`)."""
    x = _as_samples(samples, discrete)
    tail = _restrict(x, xmin, xmax)
    if tail.size < 2:
        raise InputError(f"too few samples in [{xmin:g}, {xmax}] for a truncated power law: {tail.size}")
    params, _ = _fit_truncated_power_law(tail, xmin, xmax, discrete, start_alpha)
    return params["alpha"], params["lambda"]


def truncated_power_law_pdf(s, alpha: float, lam: float, xmin: float, xmax: float | None = None) -> np.ndarray:
    r"""Probability mass of the discrete truncated power law :math:`s^{-\alpha} e^{-\lambda s} / Z`
    on ``[xmin, xmax]`` (0 outside)."""
    s = np.asarray(s, dtype=float)
    inside = (s >= xmin) & (s == np.round(s))
    if xmax is not None:
        inside &= s <= xmax
    out = np.zeros_like(s)
    log_norm = _tpl_log_norm(alpha, lam, xmin, xmax, True)
    out[inside] = np.exp(-alpha * np.log(s[inside]) - lam * s[inside] - log_norm)
    return out


def truncated_power_law_stderr(samples, xmin: float, xmax: float | None, alpha: float, lam: float,
                               discrete: bool = True) -> float:
    r"""Standard error of alpha of the truncated power law at its optimum (alpha, lambda):
    the square root of the (alpha, alpha) element of the inverse observed information
    matrix, by central second differences of the negative log-likelihood (independent
    samples; see :func:`refdem.analysis.frames.fit_size_distribution` for correlated ones)."""
    x = _as_samples(samples, discrete)
    tail = _restrict(x, xmin, xmax)
    stats_ = (float(np.log(tail).sum()), float(tail.sum()), tail.size, xmin, xmax, discrete)
    h = np.array([1e-3, max(1e-3 * lam, 1e-9)])
    point = np.array([alpha, lam])
    f0 = _tpl_nll(point, *stats_)
    hess = np.empty((2, 2))
    for a in range(2):
        for b in range(2):
            ea, eb = np.eye(2)[a] * h[a], np.eye(2)[b] * h[b]
            if a == b:
                hess[a, a] = (_tpl_nll(point + ea, *stats_) - 2 * f0 + _tpl_nll(point - ea, *stats_)) / h[a] ** 2
            else:
                hess[a, b] = (_tpl_nll(point + ea + eb, *stats_) - _tpl_nll(point + ea - eb, *stats_)
                              - _tpl_nll(point - ea + eb, *stats_) + _tpl_nll(point - ea - eb, *stats_)) / (
                    4 * h[a] * h[b])
    try:
        cov = np.linalg.inv(hess)
    except np.linalg.LinAlgError:
        return math.nan
    return math.sqrt(cov[0, 0]) if cov[0, 0] > 0 else math.nan


def _refit_frames(frames, rows, base: PowerLawFit) -> float:
    data = np.concatenate([frames[r] for r in rows])
    return fit(data, discrete=base.discrete, xmax=base.xmax, min_tail=base.min_tail,
               xmin_max=base.xmin_max, max_candidates=base.max_candidates).alpha
