r"""Stick-slip statistics of sheared packings (docs/background.md section 7).

In slow granular flow the elastic energy E(t) (and the shear stress) rise together in
"stick" and drop fast in "slip", when the kinetic energy jumps. This module

* finds slip events from the rate of change of the elastic energy
  (:func:`slip_events`): a slip is a contiguous interval where dE/dt is below a
  threshold, and the catalogue gives each event's start, end, energy drop, stress
  drop and kinetic-energy peak, plus the stick fraction of the record;
* measures the stress-energy correlation (:func:`pearson`,
  :func:`stress_energy_correlation`), of the levels and of the increments;
* tests whether system-spanning fragile clusters coincide with slips
  (:func:`coincidence`): enrichment over chance and a permutation p-value.

Conventions. A series is sampled at times ``time`` (shape (n,), strictly increasing).
Sample i stands for the cell of times closer to t_i than to its neighbours; "the
fraction of time in slip" is the summed width of the cells of slip samples over
``time[-1] - time[0]``, and a time lies in a slip when its cell's sample does. The
equations, the choice of threshold and the nulls of the permutation test are in
``docs/stickslip.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from refdem.errors import InputError

__all__ = [
    "SlipEvent",
    "SlipCatalogue",
    "StressEnergyCorrelation",
    "Coincidence",
    "energy_rate",
    "robust_spread",
    "slip_events",
    "stick_fraction",
    "pearson",
    "stress_energy_correlation",
    "coincidence",
    "stick_rise_fractions",
    "pooled_coincidence",
]

#: 1.4826 * median absolute deviation = standard deviation for Gaussian noise.
MAD_TO_SIGMA = 1.482602218505602


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class SlipEvent:
    """One slip: samples ``start_index..end_index`` (inclusive) of the series.

    ``energy_drop = E[start] - E[end]`` and ``stress_drop`` likewise (NaN without a
    stress series); ``ke_peak`` is the largest kinetic energy in the event and
    ``ke_peak_ratio`` that peak over the median kinetic energy of the whole record
    (NaN without a kinetic-energy series). ``min_rate`` is the most negative dE/dt.
    ``censored``: the event touches the first or last sample, so it may be cut short.
    """

    start_index: int
    end_index: int
    start_time: float
    end_time: float
    duration: float
    energy_drop: float
    stress_drop: float
    ke_peak: float
    ke_peak_ratio: float
    min_rate: float
    censored: bool


_EVENT_FIELDS = tuple(SlipEvent.__dataclass_fields__)


@dataclass(frozen=True)
class SlipCatalogue:
    """Slip events of one record and the quantities they were found from.

    Attributes
    ----------
    events : tuple of SlipEvent
        In time order.
    time : ndarray, shape (n,)
    rate : ndarray, shape (n,)
        dE/dt used for detection (after smoothing), units of energy per time.
    in_slip : ndarray of bool, shape (n,)
        Samples inside an event.
    threshold, release : float
        A slip contains a sample with ``rate < threshold`` and extends over the
        contiguous samples with ``rate < release`` (``release == threshold`` without
        hysteresis).
    slip_fraction, stick_fraction : float
        Fraction of ``time[-1] - time[0]`` covered / not covered by slip samples.
    """

    events: tuple
    time: np.ndarray
    rate: np.ndarray
    in_slip: np.ndarray
    threshold: float
    release: float
    slip_fraction: float
    stick_fraction: float

    def __len__(self) -> int:
        return len(self.events)

    def __iter__(self):
        return iter(self.events)

    def __getitem__(self, k) -> SlipEvent:
        return self.events[k]

    def to_records(self) -> np.recarray:
        """The events as a numpy record array (one row per event)."""
        dtype = [("start_index", np.int64), ("end_index", np.int64)] + [
            (name, np.float64) for name in _EVENT_FIELDS[2:-1]] + [("censored", np.bool_)]
        rows = [tuple(getattr(e, name) for name in _EVENT_FIELDS) for e in self.events]
        return np.rec.array(np.array(rows, dtype=dtype))

    def intervals(self) -> np.ndarray:
        """(n_events, 2) array of [start_time, end_time]."""
        return np.array([[e.start_time, e.end_time] for e in self.events]).reshape(-1, 2)


@dataclass(frozen=True)
class StressEnergyCorrelation:
    """Pearson correlations of shear stress and elastic energy in a steady window.

    ``levels``: of the values themselves (dominated by the slow sawtooth: large when
    both rise in stick and drop in slip). ``increments``: of the sample-to-sample
    changes (tests that they move together step by step; insensitive to slow drifts
    that inflate ``levels``). ``n_samples``: samples in the window.
    """

    levels: float
    increments: float
    n_samples: int


@dataclass(frozen=True)
class Coincidence:
    """Coincidence of events (e.g. spanning fragile clusters) with slips.

    ``enrichment = fraction_in_slip / slip_fraction``: 1 when event times ignore
    slips, ``1 / slip_fraction`` when all events fall in slips. ``p_value``: chance,
    under ``null``, of an enrichment at least as large, ``(1 + k) / (1 + n_permutations)``.
    """

    enrichment: float
    fraction_in_slip: float
    slip_fraction: float
    p_value: float
    n_events: int
    n_permutations: int
    null: str
    permuted_enrichment: np.ndarray


# --------------------------------------------------------------------------- validation


def _series(values, name: str, n: int | None = None) -> np.ndarray:
    try:
        out = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be an array of numbers ({exc})") from None
    if out.ndim != 1:
        raise InputError(f"{name} must be one-dimensional, got shape {out.shape}")
    if n is not None and out.size != n:
        raise InputError(f"{name} has {out.size} samples, time has {n}")
    if not np.all(np.isfinite(out)):
        raise InputError(f"{name} contains NaN or infinite values")
    return out


def _time_axis(time) -> np.ndarray:
    t = _series(time, "time")
    if t.size < 3:
        raise InputError(f"need at least 3 samples, got {t.size}")
    if np.any(np.diff(t) <= 0):
        raise InputError("time must be strictly increasing")
    return t


def _cell_widths(t: np.ndarray) -> np.ndarray:
    """Width of the cell of times nearest to each sample (ends clipped to the record)."""
    mids = 0.5 * (t[1:] + t[:-1])
    edges = np.concatenate(([t[0]], mids, [t[-1]]))
    return np.diff(edges)


def _cell_index(t: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index of the sample whose cell contains each of ``times`` (in [t0, t_end])."""
    mids = 0.5 * (t[1:] + t[:-1])
    return np.searchsorted(mids, times, side="right")


# --------------------------------------------------------------------------- detection


def robust_spread(values) -> float:
    """1.4826 x median absolute deviation from the median (= sigma for Gaussian noise).

    Falls back to the mean absolute deviation when more than half the values are
    equal (MAD = 0), and is 0 only for a constant series.
    """
    x = np.asarray(values, dtype=float)
    centre = np.median(x)
    deviation = np.abs(x - centre)
    spread = MAD_TO_SIGMA * float(np.median(deviation))
    if spread == 0.0:
        spread = float(np.mean(deviation))
    return spread


def energy_rate(time, energy, smooth: int = 1) -> np.ndarray:
    """dE/dt by second-order finite differences (``numpy.gradient``, non-uniform
    spacing allowed), optionally averaged over a centred window of ``smooth`` samples
    (odd; the ends use the nearest value as padding)."""
    t = _time_axis(time)
    e = _series(energy, "elastic_energy", t.size)
    smooth = int(smooth)
    if smooth < 1 or smooth % 2 == 0:
        raise InputError(f"smooth must be an odd number of samples >= 1, got {smooth}")
    rate = np.gradient(e, t)
    if smooth > 1:
        half = smooth // 2
        padded = np.concatenate((np.full(half, rate[0]), rate, np.full(half, rate[-1])))
        rate = np.convolve(padded, np.full(smooth, 1.0 / smooth), mode="valid")
    return rate


def _runs(mask: np.ndarray) -> np.ndarray:
    """(k, 2) inclusive [start, end] of the runs of True in ``mask``."""
    padded = np.concatenate(([False], mask, [False]))
    change = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return change.reshape(-1, 2) - np.array([0, 1])


def slip_events(time, elastic_energy, shear_stress=None, kinetic_energy=None,
                threshold: float | None = None, *, threshold_scale: float = 4.0,
                hysteresis: bool = True, smooth: int = 1, min_duration: float = 0.0,
                merge_gap: float = 0.0, min_drop: float = 0.0) -> SlipCatalogue:
    r"""Catalogue of slip events: intervals where the elastic energy falls fast.

    Parameters
    ----------
    time : array_like, shape (n,)
        Sample times, strictly increasing.
    elastic_energy : array_like, shape (n,)
        E(t), e.g. the paper's sum of squared overlaps.
    shear_stress, kinetic_energy : array_like, shape (n,), optional
        For the stress drop and the kinetic-energy peak of each event.
    threshold : float or None
        Absolute threshold on dE/dt (energy per time). None (default): relative,
        :math:`-\mathrm{threshold\_scale} \times s`, with s the robust spread
        (:func:`robust_spread`) of dE/dt over the record. The spread is set by the
        stick fluctuations (slips are a minority of samples, so they barely move
        the median absolute deviation); with the default scale of 4 a stick sample
        of Gaussian noise falls below it with probability 3e-5 even when the mean
        stick loading rate is zero.
    threshold_scale : float
        Multiple of the spread for the relative threshold.
    hysteresis : bool
        True: an event is the maximal run of samples with ``dE/dt < release``, where
        ``release = max(threshold, 0)``, that contains a sample below ``threshold``:
        it spans the whole fall of E, not only its steepest part, so that the drop
        is the full drop. False: the run of samples below ``threshold`` itself.
    smooth : int
        Odd window (samples) of a moving average of dE/dt before thresholding. The
        average widens a sharp fall by ``smooth // 2`` samples at each end; event
        boundaries are moved inwards by that much, unless no sample below the threshold
        would be left.
    min_duration : float
        Drop events shorter than this (``end_time - start_time``), after merging.
    merge_gap : float
        Merge events whose gap (next start time minus previous end time) is at
        most this; the gap samples then count as slip.
    min_drop : float
        Drop events whose energy drop is smaller than this.
    """
    t = _time_axis(time)
    e = _series(elastic_energy, "elastic_energy", t.size)
    stress = None if shear_stress is None else _series(shear_stress, "shear_stress", t.size)
    ke = None if kinetic_energy is None else _series(kinetic_energy, "kinetic_energy", t.size)
    for name, value in (("min_duration", min_duration), ("merge_gap", merge_gap),
                        ("min_drop", min_drop)):
        if not (np.isfinite(value) and value >= 0):
            raise InputError(f"{name} must be a finite number >= 0, got {value}")
    rate = energy_rate(t, e, smooth)
    if threshold is None:
        if not (np.isfinite(threshold_scale) and threshold_scale > 0):
            raise InputError(f"threshold_scale must be > 0, got {threshold_scale}")
        threshold = -float(threshold_scale) * robust_spread(rate)
    else:
        threshold = float(threshold)
        if not np.isfinite(threshold):
            raise InputError(f"threshold must be finite, got {threshold}")
    release = max(threshold, 0.0) if hysteresis else threshold

    core = rate < threshold
    runs = _runs(rate < release)
    runs = runs[[bool(core[a:b + 1].any()) for a, b in runs]] if runs.size else runs.reshape(0, 2)

    # A centred moving average of `smooth` samples starts a sharp fall smooth // 2
    # samples early and ends it as much late: move the boundaries back inwards, unless
    # that would leave no sample below the threshold.
    trim = smooth // 2
    if trim and runs.size:
        trimmed = []
        for a, b in runs:
            inner = (a + trim, b - trim)
            keep = inner[0] <= inner[1] and bool(core[inner[0]:inner[1] + 1].any())
            trimmed.append(inner if keep else (a, b))
        runs = np.array(trimmed, dtype=np.int64).reshape(-1, 2)

    # merge events separated by short gaps
    merged: list[list[int]] = []
    for a, b in runs:
        if merged and t[a] - t[merged[-1][1]] <= merge_gap:
            merged[-1][1] = int(b)
        else:
            merged.append([int(a), int(b)])

    ke_median = float(np.median(ke)) if ke is not None else math.nan
    events = []
    for a, b in merged:
        if t[b] - t[a] < min_duration:
            continue
        drop = float(e[a] - e[b])
        if drop < min_drop:
            continue
        peak = float(ke[a:b + 1].max()) if ke is not None else math.nan
        events.append(SlipEvent(
            start_index=a, end_index=b, start_time=float(t[a]), end_time=float(t[b]),
            duration=float(t[b] - t[a]), energy_drop=drop,
            stress_drop=float(stress[a] - stress[b]) if stress is not None else math.nan,
            ke_peak=peak,
            ke_peak_ratio=(peak / ke_median if ke is not None and ke_median > 0 else math.nan),
            min_rate=float(rate[a:b + 1].min()), censored=(a == 0 or b == t.size - 1)))

    in_slip = np.zeros(t.size, dtype=bool)
    for ev in events:
        in_slip[ev.start_index:ev.end_index + 1] = True
    slip_fraction = _slip_fraction(t, in_slip)
    return SlipCatalogue(events=tuple(events), time=t, rate=rate, in_slip=in_slip,
                         threshold=float(threshold), release=float(release),
                         slip_fraction=slip_fraction, stick_fraction=1.0 - slip_fraction)


def _slip_fraction(t: np.ndarray, in_slip: np.ndarray) -> float:
    return float(np.sum(_cell_widths(t)[in_slip]) / (t[-1] - t[0]))


def stick_fraction(time, in_slip) -> float:
    """Fraction of ``time[-1] - time[0]`` whose samples are not in slip."""
    t = _time_axis(time)
    mask = np.asarray(in_slip, dtype=bool)
    if mask.shape != t.shape:
        raise InputError(f"in_slip has shape {mask.shape}, time has {t.shape}")
    return 1.0 - _slip_fraction(t, mask)


# --------------------------------------------------------------------------- correlation


def pearson(x, y) -> float:
    r"""Pearson correlation :math:`r = \sum \delta x\,\delta y / \sqrt{\sum \delta x^2
    \sum \delta y^2}` (deviations from the means)."""
    a = _series(x, "x")
    b = _series(y, "y", a.size)
    if a.size < 3:
        raise InputError(f"need at least 3 samples for a correlation, got {a.size}")
    da, db = a - a.mean(), b - b.mean()
    norm = math.sqrt(float(np.dot(da, da)) * float(np.dot(db, db)))
    if norm == 0.0:
        raise InputError("a constant series has no correlation")
    return float(np.clip(np.dot(da, db) / norm, -1.0, 1.0))


def stress_energy_correlation(time, elastic_energy, shear_stress,
                              steady_from: float | None = None) -> StressEnergyCorrelation:
    """Stress-energy correlation of the steady state (``time >= steady_from``).

    Both the correlation of the levels and of the increments are returned; see
    :class:`StressEnergyCorrelation` for why both are informative.
    """
    t = _time_axis(time)
    e = _series(elastic_energy, "elastic_energy", t.size)
    s = _series(shear_stress, "shear_stress", t.size)
    window = np.ones(t.size, bool) if steady_from is None else t >= float(steady_from)
    if window.sum() < 4:
        raise InputError(f"only {int(window.sum())} samples at time >= {steady_from}: need 4")
    e, s = e[window], s[window]
    return StressEnergyCorrelation(levels=pearson(e, s), increments=pearson(np.diff(e), np.diff(s)),
                                   n_samples=int(window.sum()))


# --------------------------------------------------------------------------- coincidence


def _slip_mask(slips, time) -> tuple[np.ndarray, np.ndarray]:
    """(time, in_slip) from a SlipCatalogue, a boolean mask or [start, end] intervals."""
    if isinstance(slips, SlipCatalogue):
        if time is not None and not np.array_equal(np.asarray(time, float), slips.time):
            raise InputError("time differs from the time axis of the slip catalogue")
        return slips.time, slips.in_slip
    if time is None:
        raise InputError("time is required unless slips is a SlipCatalogue")
    t = _time_axis(time)
    arr = np.asarray(slips)
    if arr.dtype == bool:
        if arr.shape != t.shape:
            raise InputError(f"slip mask has shape {arr.shape}, time has {t.shape}")
        return t, arr
    if len(arr) and isinstance(slips[0], SlipEvent):
        arr = np.array([[ev.start_time, ev.end_time] for ev in slips])
    intervals = np.asarray(arr, dtype=float).reshape(-1, 2)
    if np.any(intervals[:, 1] < intervals[:, 0]):
        raise InputError("slip intervals must have end >= start")
    in_slip = np.zeros(t.size, dtype=bool)
    for start, end in intervals:
        in_slip |= (t >= start) & (t <= end)
    return t, in_slip


def coincidence(event_times, slips, time=None, n_permutations: int = 2000, seed=None,
                null: str = "circular") -> Coincidence:
    """Are ``event_times`` (e.g. frames with a system-spanning fragile cluster) in slips?

    Parameters
    ----------
    event_times : array_like, shape (k,)
        Times of the events, within ``[time[0], time[-1]]``.
    slips : SlipCatalogue, bool array (n,) or array (m, 2) of [start, end] times
        The slips. A time is in a slip when the sample whose cell contains it is.
    time : array_like, shape (n,)
        The sample times (not needed with a SlipCatalogue).
    n_permutations : int
        Draws from the null.
    null : {"circular", "shuffle"}
        "circular" (default): shift all event times by one common uniform offset,
        modulo the record length. It keeps the spacing of the events (spanning
        clusters persist over consecutive frames and come in bursts) and the slip
        pattern, and randomises only their relative phase; an i.i.d. null would
        treat correlated frames as independent evidence and make p too small.
        "shuffle": keep the event times and rebuild the slip mask with the slip runs
        and the stick runs each randomly reordered (run lengths in samples kept).
    """
    t, in_slip = _slip_mask(slips, time)
    tau = _series(np.atleast_1d(event_times), "event_times")
    if tau.size == 0:
        raise InputError("no event times given")
    if tau.min() < t[0] or tau.max() > t[-1]:
        raise InputError(f"event times must lie in [{t[0]:g}, {t[-1]:g}]")
    n_permutations = int(n_permutations)
    if n_permutations < 1:
        raise InputError(f"n_permutations must be >= 1, got {n_permutations}")
    slip_fraction = _slip_fraction(t, in_slip)
    if not 0.0 < slip_fraction < 1.0:
        raise InputError(f"slip fraction is {slip_fraction:g}: need both slip and stick")
    rng = np.random.default_rng(seed)
    observed = float(np.mean(in_slip[_cell_index(t, tau)]))

    if null == "circular":
        span = t[-1] - t[0]
        offsets = rng.uniform(0.0, span, size=(n_permutations, 1))
        shifted = t[0] + np.mod(tau[None, :] - t[0] + offsets, span)
        permuted = np.mean(in_slip[_cell_index(t, shifted)], axis=1)
    elif null == "shuffle":
        index = _cell_index(t, tau)
        runs_slip = _runs(in_slip)
        runs_stick = _runs(~in_slip)
        len_slip = runs_slip[:, 1] - runs_slip[:, 0] + 1
        len_stick = runs_stick[:, 1] - runs_stick[:, 0] + 1
        starts_in_slip = bool(in_slip[0])
        permuted = np.empty(n_permutations)
        for k in range(n_permutations):
            a = rng.permutation(len_slip)
            b = rng.permutation(len_stick)
            first, second = (a, b) if starts_in_slip else (b, a)
            lengths = np.zeros(len_slip.size + len_stick.size, dtype=np.int64)
            lengths[0::2] = first
            lengths[1::2] = second
            flags = np.zeros(lengths.size, dtype=bool)
            flags[0 if starts_in_slip else 1::2] = True
            mask = np.repeat(flags, lengths)
            permuted[k] = np.mean(mask[index])
    else:
        raise InputError(f"unknown null {null!r}; allowed: 'circular', 'shuffle'")

    enrichment = observed / slip_fraction
    permuted_enrichment = permuted / slip_fraction
    # tolerate rounding when comparing equal fractions
    k = int(np.sum(permuted >= observed - 1e-12))
    return Coincidence(enrichment=enrichment, fraction_in_slip=observed,
                       slip_fraction=slip_fraction, p_value=(1.0 + k) / (1.0 + n_permutations),
                       n_events=int(tau.size), n_permutations=n_permutations, null=null,
                       permuted_enrichment=permuted_enrichment)


# --------------------------------------------------------------------------- stick loading and pooled tests


def stick_rise_fractions(time, elastic_energy, shear_stress, in_slip, smooth: int = 1) -> tuple[float, float]:
    r"""Fractions of the stick time in which :math:`dE/dt > 0` and :math:`d\tau/dt > 0`.

    The paper's stick regime loads the packing: E and tau rise together. Rates are
    second-order finite differences (:func:`energy_rate`), averaged over ``smooth`` samples
    (odd) to look past sample-to-sample noise; each sample weighs its cell width. Returns
    (NaN, NaN) when there is no stick sample.
    """
    t = _time_axis(time)
    rate_e = energy_rate(t, elastic_energy, smooth)
    rate_s = energy_rate(t, _series(shear_stress, "shear_stress", t.size), smooth)
    stick = ~np.asarray(in_slip, dtype=bool)
    if stick.shape != t.shape:
        raise InputError(f"in_slip has shape {stick.shape}, time has {t.shape}")
    width = _cell_widths(t)
    total = float(width[stick].sum())
    if total == 0:
        return math.nan, math.nan
    return (float(width[stick & (rate_e > 0)].sum() / total), float(width[stick & (rate_s > 0)].sum() / total))


def pooled_coincidence(records, n_permutations: int = 2000, seed=None) -> dict:
    """Coincidence of events with slips pooled over independent records (runs).

    ``records``: a sequence of ``(event_times, slip_intervals, (t0, t1))``, one per run,
    with ``slip_intervals`` an (m, 2) array of [start, end] times. The statistic is the
    number of events inside a slip, summed over runs; its expectation under chance is the
    sum of (events x slip fraction of the run). Null: every run's events shifted by its own
    uniform offset, circularly within its window (as the "circular" null of
    :func:`coincidence`). Returns events, in_slip, expected, enrichment and p.
    """
    rng = np.random.default_rng(seed)
    n_permutations = int(n_permutations)
    if n_permutations < 1:
        raise InputError(f"n_permutations must be >= 1, got {n_permutations}")
    observed, expected, events = 0, 0.0, 0
    permuted = np.zeros(n_permutations)

    def inside(times, intervals):
        hit = np.zeros(np.shape(times), dtype=bool)
        for a, b in intervals:
            hit |= (times >= a) & (times <= b)
        return hit

    for times, intervals, (t0, t1) in records:
        times = np.asarray(times, dtype=float)
        intervals = np.asarray(intervals, dtype=float).reshape(-1, 2)
        span = float(t1 - t0)
        if times.size == 0 or span <= 0:
            continue
        clipped = np.clip(intervals, t0, t1)
        fraction = float(np.sum(clipped[:, 1] - clipped[:, 0]) / span)
        observed += int(inside(times, intervals).sum())
        expected += times.size * fraction
        events += times.size
        offsets = rng.uniform(0.0, span, size=(n_permutations, 1))
        shifted = t0 + np.mod(times[None, :] - t0 + offsets, span)
        permuted += inside(shifted, intervals).sum(axis=1)
    if events == 0:
        raise InputError("no events in any record")
    k = int(np.sum(permuted >= observed))
    return {"events": events, "in_slip": observed, "expected": expected,
            "enrichment": observed / expected if expected > 0 else math.nan,
            "p_value": (1.0 + k) / (1.0 + n_permutations), "permutations": n_permutations}
