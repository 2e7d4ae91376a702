r"""What a study measures in each cell, and across cells (docs/study.md defines every key).

Per cell (:func:`cell_row`), from its trajectory after the start-up strain and from the
``refdem analyze --json`` output of every rule:

* the state: bulk area fraction ``phi_bulk``, effective friction ``mu_eff`` = <tau>/<P>,
  coordination ``mean_z`` (contacts per free disk, wall contacts counted) and ``z_excess``
  = mean_z - z_iso, the measured inertial number;
* stick-slip: slip events, stick fraction, slips per unit strain, the fractions of stick
  time in which dE/dt > 0 and d tau/dt > 0 (:func:`refdem.analysis.stickslip.stick_rise_fractions`),
  the median kinetic-energy peak ratio of the slips, the stress-energy correlation r;
* per rule (``rules.<rule>``): the keys of ``refdem analyze --json`` that describe the
  finite-cluster fit, the all-cluster fit, the broken-contact cascades and spanning.

Across cells: rate independence of the exponent for every pair of cells a decade apart in
Sa at otherwise equal parameters (:func:`rate_pairs`), and the pooled coincidence of
spanning clusters with slips (:func:`pooled_spanning`).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from refdem.analysis import stickslip
from refdem.errors import InputError

#: keys of ``refdem analyze --json`` copied into ``rules.<rule>`` of a study row
RULE_KEYS = (
    "alpha", "alpha_stderr", "alpha_ci", "xmin", "xmax", "n_tail", "ks", "window", "cutoff_size", "decades",
    "s_max_finite",
    "alpha_power_law", "alpha_at_bound", "p_value", "block_length", "finite_samples", "spanning_samples",
    "spanning_probability", "alpha_all", "alpha_all_stderr", "xmin_all", "ks_all",
    "lr_lognormal_R", "lr_lognormal_p", "lr_tpl_R", "lr_tpl_p", "lr_exponential_R", "lr_exponential_p",
    "mean_size", "max_size", "samples", "frames", "z_iso", "mean_coordination",
    "cascade_alpha", "cascade_alpha_stderr", "cascade_alpha_ci", "cascade_xmin", "cascade_window", "cascade_decades",
    "cascade_alpha_at_bound",
    "cascade_cutoff_size", "cascade_p_value", "cascade_n_tail", "cascade_finite_samples",
    "cascade_spanning_samples", "cascade_spanning_probability", "cascade_alpha_all", "cascade_lr_lognormal_R",
    "cascade_lr_lognormal_p", "cascade_lr_tpl_R", "cascade_lr_tpl_p", "cascade_mean_size",
    "cascade_mean_contact_fraction", "transitions", "cascade_clusters", "spanning_fraction", "spanning_events",
    "seed_spanning_fraction", "frames_with_spanning_seed",
    "spanning_in_slip_enrichment", "spanning_in_slip_p", "seed_spanning_in_slip_enrichment",
    "seed_spanning_in_slip_p",
)
#: two Savage numbers are "a decade apart" when their ratio is within this factor of 10
DECADE_TOLERANCE = 1.25
#: observable rows of the moving average of dE/dt and dtau/dt for the smoothed rise fractions
RISE_WINDOW = 11
#: keys of ``refdem analyze --json`` (the same for every rule) copied to the top of a row
SLIP_KEYS = ("slip_events", "stick_fraction", "slip_fraction", "slip_threshold", "stress_energy_r",
             "stress_energy_r_increments", "stress_observable", "slip_samples")


def _mean(values):
    values = np.asarray(values, dtype=float)
    return float(values.mean()) if values.size else None


def _clean(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def state_measures(traj_path, strain_from: float) -> dict:
    """Means over the shear stage at strain >= ``strain_from`` of a trajectory's observables."""
    from refdem.io.h5md import Trajectory

    with Trajectory(traj_path) as traj:
        names = set(traj.observable_names())
        step, time, strain = traj.observable("strain")
        keep = strain >= strain_from
        get = {name: traj.observable(name)[2][keep] for name in
               ("area_fraction_bulk", "coordination", "inertial_number", "shear_stress_wall",
                "normal_stress_top", "kinetic_energy_fluct", "elastic_energy") if name in names}
        strain = strain[keep]
    out = {"strain_done": float(strain[-1]) if strain.size else 0.0,
           "strain_analysed": float(strain[-1] - strain[0]) if strain.size > 1 else 0.0,
           "phi_bulk": _mean(get.get("area_fraction_bulk", [])),
           "inertial_number_measured": _mean(get.get("inertial_number", []))}
    tau, pressure = get.get("shear_stress_wall"), get.get("normal_stress_top")
    out["mu_eff"] = (float(tau.mean() / pressure.mean()) if tau is not None and tau.size and pressure.mean() > 0
                     else None)
    out["tau_mean"] = _mean(tau) if tau is not None else None
    out["tau_std"] = float(tau.std()) if tau is not None and tau.size else None
    return out


def slip_measures(traj_path, t_start: float, t_end: float, analysis_json: dict) -> dict:
    """Stick-slip numbers of a cell: the analysis's catalogue plus the stick-time rise fractions."""
    from refdem.analysis.frames import stick_slip

    out = {key: analysis_json.get(key) for key in SLIP_KEYS}
    slips = stick_slip(traj_path, t_start, t_end)
    cat = slips.catalogue
    if cat is None or slips.stress is None:
        out.update(stick_energy_rising=None, stick_stress_rising=None, stick_energy_rising_smooth=None,
                   stick_stress_rising_smooth=None, rise_window_rows=None, slips_per_strain=None, ke_peak_ratio=None,
                   stress_slip_events=None, stress_slips_per_strain=None, stress_stick_fraction=None,
                   stress_slip_ke_peak_ratio=None, energy_slips_matched=None, stress_slips_matched=None)
        return out
    rising = stickslip.stick_rise_fractions(slips.time, slips.energy, slips.stress, cat.in_slip)
    out["stick_energy_rising"], out["stick_stress_rising"] = rising
    window = RISE_WINDOW if slips.time.size >= 4 * RISE_WINDOW else 1
    rising = stickslip.stick_rise_fractions(slips.time, slips.energy, slips.stress, cat.in_slip, smooth=window)
    out["stick_energy_rising_smooth"], out["stick_stress_rising_smooth"] = rising
    out["rise_window_rows"] = window
    strain = slips.strain
    span = float(strain[-1] - strain[0]) if strain is not None and strain.size > 1 else None
    complete = [e for e in cat.events if not e.censored]
    out["slips_per_strain"] = len(cat.events) / span if span else None
    ratios = [e.ke_peak_ratio for e in complete if math.isfinite(e.ke_peak_ratio)]
    out["ke_peak_ratio"] = float(np.median(ratios)) if ratios else None
    drops = [e.stress_drop for e in complete if math.isfinite(e.stress_drop)]
    out["stress_drop_median"] = float(np.median(drops)) if drops else None
    # an independent criterion: fast drops of the wall shear stress (the same detector on tau)
    by_stress = stickslip.slip_events(slips.time, slips.stress, kinetic_energy=slips.kinetic)
    out["stress_slip_events"] = len(by_stress.events)
    out["stress_slips_per_strain"] = len(by_stress.events) / span if span else None
    out["stress_stick_fraction"] = by_stress.stick_fraction
    ratios = [e.ke_peak_ratio for e in by_stress.events if not e.censored and math.isfinite(e.ke_peak_ratio)]
    out["stress_slip_ke_peak_ratio"] = float(np.median(ratios)) if ratios else None
    out["energy_slips_matched"] = _matched(cat.intervals(), by_stress.intervals())
    out["stress_slips_matched"] = _matched(by_stress.intervals(), cat.intervals())
    return out


def _matched(a, b) -> float | None:
    """Fraction of the intervals ``a`` that overlap at least one interval of ``b``."""
    a, b = np.asarray(a).reshape(-1, 2), np.asarray(b).reshape(-1, 2)
    if a.shape[0] == 0:
        return None
    hit = [(np.minimum(end, b[:, 1]) >= np.maximum(start, b[:, 0])).any() if b.size else False for start, end in a]
    return float(np.mean(hit))


def cell_row(cell, study, folder: Path) -> dict:
    """The study.json row of one cell (parameters, then measurements; None where missing)."""
    from .grid import run_plan

    folder = Path(folder)
    row = {"name": cell.name, **asdict(cell), "savage_number": cell.savage_number, "packing": cell.packing,
           "transient_strain": study.transient_strain}
    plan = run_plan(cell)
    row["steps_planned"] = plan["steps"]
    traj = folder / "traj.h5"
    if not traj.exists():
        row["status"] = "not run"
        return row
    try:
        row.update(state_measures(traj, study.transient_strain))
    except (InputError, OSError, KeyError) as exc:
        row["status"] = f"unreadable trajectory ({exc})"
        return row
    row["status"] = "complete" if row["strain_done"] >= cell.strain * (1 - 1e-9) else "partial"
    rules = {}
    first = None
    for rule in study.analysis.rules:
        path = folder / f"analysis-{rule}.json"
        if not path.exists():
            continue
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise InputError(f"{path}: not a JSON analysis ({exc})") from None
        first = first or data
        rules[rule] = {key: data.get(key) for key in RULE_KEYS}
        rules[rule]["z_excess"] = (data["mean_coordination"] - data["z_iso"]
                                   if data.get("mean_coordination") is not None else None)
    if first is not None:
        row["mean_z"] = first.get("mean_coordination")
        row["z_iso"] = first.get("z_iso")
        row["z_excess"] = row["mean_z"] - row["z_iso"] if row["mean_z"] is not None else None
        t0, t1 = _analysed_times(traj, first)
        row.update(slip_measures(traj, t0, t1, first))
    row["rules"] = rules
    return {k: _clean(v) for k, v in row.items()}


def _analysed_times(traj_path, data: dict):
    from refdem.io.h5md import Trajectory

    with Trajectory(traj_path) as traj:
        times = traj.times[:]
    return float(times[data["first_frame"]]), float(times[data["last_frame"]])


# ----------------------------------------------------------------------------- across cells
def finite_sizes_by_frame(analysis_h5) -> list:
    """Finite seed-cluster sizes, frame by frame, from a ``refdem analyze -o`` file."""
    import h5py

    with h5py.File(analysis_h5, "r") as f:
        size = f["seeds/size"][()]
        span = f["seeds/spanning"][()]
    return [s[~sp & (s > 0)] for s, sp in zip(size, span)]


def frame_permutation_ks(frames_a: list, frames_b: list, n_permutations: int = 500, seed: int = 0) -> dict:
    """Two-sample test of two cluster-size distributions that respects correlated frames.

    Statistic: the KS distance D between the pooled samples of a and b. Null: the frames
    (not the samples) are exchangeable between the two runs; p = (1 + #{D_perm >= D}) /
    (1 + n_permutations) over random relabellings of whole frames.
    """
    from scipy import stats

    frames = [np.asarray(f) for f in frames_a] + [np.asarray(f) for f in frames_b]
    na = len(frames_a)
    if na < 2 or len(frames_b) < 2:
        raise InputError("need at least 2 frames in each run for the frame-permutation test")

    def distance(labels_a):
        in_a = np.zeros(len(frames), dtype=bool)
        in_a[labels_a] = True
        a = np.concatenate([frames[k] for k in np.flatnonzero(in_a)])
        b = np.concatenate([frames[k] for k in np.flatnonzero(~in_a)])
        if a.size == 0 or b.size == 0:
            return 0.0
        return float(stats.ks_2samp(a, b).statistic)

    observed = distance(np.arange(na))
    rng = np.random.default_rng(seed)
    count = 0
    for _ in range(int(n_permutations)):
        count += distance(np.sort(rng.permutation(len(frames))[:na])) >= observed - 1e-15
    pooled_a = np.concatenate(frames_a) if frames_a else np.zeros(0)
    pooled_b = np.concatenate(frames_b) if frames_b else np.zeros(0)
    naive = stats.ks_2samp(pooled_a, pooled_b)
    return {"ks_distance": observed, "p_frames": (1 + count) / (1 + int(n_permutations)),
            "p_independent": float(naive.pvalue), "permutations": int(n_permutations)}


def rate_pairs(study, rows: list, root: Path, n_permutations: int = 500) -> list:
    """Rate independence: cells a decade apart in Sa (their Sa ratio within a factor
    :data:`DECADE_TOLERANCE` of 10, so I = 1e-2, 3e-3, 1e-3 ... pair up), all else equal."""
    by_name = {row["name"]: row for row in rows}
    out = []
    for a in study.cells:
        for b in study.cells:
            sa_ratio = (a.inertial_number / b.inertial_number) ** 2
            if not 10.0 / DECADE_TOLERANCE <= sa_ratio <= 10.0 * DECADE_TOLERANCE:
                continue
            if replace(a, inertial_number=b.inertial_number) != b:
                continue
            for rule in study.analysis.rules:
                ra = by_name[a.name].get("rules", {}).get(rule)
                rb = by_name[b.name].get("rules", {}).get(rule)
                if not ra or not rb or ra.get("alpha") is None or rb.get("alpha") is None:
                    continue
                entry = {"fast": a.name, "slow": b.name, "rule": rule, "savage_fast": a.savage_number,
                         "savage_slow": b.savage_number, "alpha_fast": ra["alpha"], "alpha_slow": rb["alpha"],
                         "window_fast": ra["window"], "window_slow": rb["window"]}
                diff = ra["alpha"] - rb["alpha"]
                se = math.hypot(ra.get("alpha_stderr") or 0.0, rb.get("alpha_stderr") or 0.0)
                entry.update(alpha_difference=diff, alpha_difference_stderr=se,
                             alpha_difference_ci=[diff - 1.96 * se, diff + 1.96 * se],
                             consistent=bool(abs(diff) <= 1.96 * se))
                fa = root / "runs" / a.name / f"analysis-{rule}.h5"
                fb = root / "runs" / b.name / f"analysis-{rule}.h5"
                if fa.exists() and fb.exists():
                    try:
                        entry.update(frame_permutation_ks(finite_sizes_by_frame(fa), finite_sizes_by_frame(fb),
                                                          n_permutations=n_permutations))
                    except InputError as exc:
                        entry["note"] = str(exc)
                out.append(entry)
    return out


def pooled_spanning(study, rows: list, root: Path, n_permutations: int = 2000, seed: int = 0) -> dict:
    """Spanning clusters vs slips, pooled over every complete cell with slips (per rule).

    For each cell: the times of transitions whose broken-contact cascade spans (and of
    frames with a spanning seed cluster), the slip intervals and the analysed window.
    Statistic: the number of events inside slips, summed over cells; expected: the sum of
    (events x slip fraction); null: each cell's events shifted by its own uniform circular
    offset (:func:`refdem.analysis.stickslip.pooled_coincidence`).
    """
    import h5py

    out = {}
    for rule in study.analysis.rules:
        records = {"cascade": [], "seed": []}
        for row in rows:
            path = root / "runs" / row["name"] / f"analysis-{rule}.h5"
            js = root / "runs" / row["name"] / f"analysis-{rule}.json"
            if not path.exists() or not js.exists() or not row.get("slip_events"):
                continue
            data = json.loads(js.read_text(encoding="utf-8"))
            intervals = np.array([[e["start_time"], e["end_time"]] for e in data["events"]]).reshape(-1, 2)
            with h5py.File(path, "r") as f:
                c_time, c_span = f["cascades/time"][()], f["cascades/spanning"][()]
                offset = f["cascades/offset"][()]
                f_time = f["frames/time"][()]
                seed_span = f["seeds/spanning"][()]
            window = (float(f_time[0]), float(f_time[-1]))
            spanning_t = [c_time[k] for k in range(c_time.size) if c_span[offset[k]:offset[k + 1]].any()]
            seed_t = [f_time[k] for k in range(f_time.size) if seed_span[k].any()]
            records["cascade"].append((np.array(spanning_t, float), intervals, window))
            records["seed"].append((np.array(seed_t, float), intervals, window))
        out[rule] = {}
        for kind, recs in records.items():
            recs = [r for r in recs if r[0].size]
            if not recs:
                out[rule][kind] = None
                continue
            out[rule][kind] = stickslip.pooled_coincidence(recs, n_permutations=n_permutations, seed=seed)
            out[rule][kind]["cells"] = len(recs)
            out[rule][kind]["slips"] = int(sum(r[1].shape[0] for r in recs))
    return out


def regime(row: dict) -> str | None:
    """A one-word verdict on a cell's flow: "stick-slip" (at least 3 slips, stick fraction
    >= 0.8, E and tau rising in >= 60 % of the stick time, r >= 0.5), else "intermittent"
    (slips but not all of that), else "steady" (no slip)."""
    slips, stick = row.get("slip_events"), row.get("stick_fraction")
    if slips is None or stick is None:
        return None
    if slips == 0:
        return "steady"
    rising_e, rising_s, r = row.get("stick_energy_rising"), row.get("stick_stress_rising"), row.get("stress_energy_r")
    if (slips >= 3 and stick >= 0.8 and rising_e is not None and rising_e >= 0.6 and rising_s is not None
            and rising_s >= 0.6 and r is not None and r >= 0.5):
        return "stick-slip"
    return "intermittent"


def study_summary(study, rows: list, root: Path) -> dict:
    """The across-cell results of a study (``DIR/summary.json``)."""
    return {"name": study.name, "cells": len(rows),
            "complete": sum(row.get("status") == "complete" for row in rows),
            "regimes": {row["name"]: row.get("regime") for row in rows},
            "rate_independence": rate_pairs(study, rows, root),
            "spanning_vs_slips": pooled_spanning(study, rows, root)}
