r"""Do two trajectories of the same scene agree? (``refdem compare A.h5 B.h5``; docs/interop.md).

Two runs of one scene (refdem and its parallel run, refdem and a LAMMPS twin imported with
``refdem import lammps``, two engines, two time steps) are compared in two ways:

1. **Trajectory difference** while they are still correlated: for frames at the same step,
   the RMS over free particles of the difference of positions (minimum image along
   periodic directions), in mean diameters. Compared only when both start from the same
   state (frame 0 equal to 1e-9 d); it agrees when the difference at the first frame after
   the start is below ``traj_tol``. The time at which it passes 0.1 d is reported as the
   decorrelation time.
2. **Statistics** over the common time window after a transient (``skip``, a fraction of
   the window): mean and error bar of each quantity; the error bar is the standard error
   of block means (the larger of those from ``blocks`` and ``blocks // 2`` blocks, so that
   correlated rows are not counted as independent; :func:`block_mean`). Quantities computed from the frames with one estimator for both files:
   ``phi_bulk`` (area fraction of the bulk slab, 3 mean diameters from each wall row, as
   the observable ``area_fraction_bulk``), ``coordination`` (contacts per free particle,
   wall contacts included), ``kinetic_energy`` (free particles), ``elastic_energy``
   (:math:`\sum\delta^2`). From observables or a series file (``--series-a/-b``, e.g. the
   ``walls.dat`` of an exported LAMMPS run): ``shear_stress`` and ``normal_stress`` (the
   bottom wall's, or the virial stress without walls) and ``mu_eff`` (their ratio of
   means). A quantity agrees when :math:`|a - b| \le k\,\sqrt{\sigma_a^2 + \sigma_b^2} +
   r\,|a + b|/2` (``sigmas`` k, ``rtol`` r).
3. **Fragile clusters** through :mod:`refdem.analysis.frames` (the headline fit of ``refdem
   analyze``: whatever it fits, compare takes its ``alpha`` and ``alpha_stderr``): alpha
   agrees within k combined error bars (each the larger of the fit's standard error and
   the block-bootstrap error of :func:`refdem.analysis.powerlaw.block_bootstrap_alpha`, which counts
   the correlation of the samples), and the pooled size samples by a two-sample
   Kolmogorov-Smirnov distance whose p-value comes from permuting blocks of frames
   between the runs (:func:`block_permutation_ks`; agree when p >= ``ks_p``).

``agree`` is true when every compared quantity agrees; a quantity that cannot be computed
for both files is listed under ``not_compared`` with the reason and does not count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from refdem.errors import InputError

__all__ = ["CompareOptions", "Comparison", "compare_files", "block_mean", "cluster_statistics", "block_permutation_ks"]

#: the trajectory difference (mean diameters) that marks decorrelation
DECORRELATED = 0.1


@dataclass(frozen=True)
class CompareOptions:
    """sigmas : k of the tolerance; rtol : its relative part; skip : fraction of the common
    time window left out as transient; blocks : blocks of the error bars; traj_tol :
    trajectory difference (mean diameters) allowed at the first frame after a common start;
    ks_p : smallest accepted p-value of the two-sample test; clusters : compare the
    fragile-cluster statistics; series_a / series_b : extra series files."""

    sigmas: float = 3.0
    rtol: float = 0.02
    skip: float = 0.2
    blocks: int = 10
    traj_tol: float = 0.01
    ks_p: float = 0.01
    clusters: bool = True
    series_a: str | None = None
    series_b: str | None = None

    @classmethod
    def from_args(cls, args) -> "CompareOptions":
        kw = {}
        for name in ("sigmas", "rtol", "skip"):
            value = getattr(args, name, None)
            if value is not None:
                if not (math.isfinite(value) and value >= 0) or (name == "skip" and value >= 1):
                    raise InputError(f"--{name} must be a number >= 0{' and < 1' if name == 'skip' else ''}, "
                                     f"got {value}")
                kw[name] = float(value)
        return cls(clusters=not getattr(args, "no_clusters", False), series_a=getattr(args, "series_a", None),
                   series_b=getattr(args, "series_b", None), **kw)


@dataclass
class Comparison:
    """The result: quantities name -> dict; not_compared name -> reason; window; trajectory."""

    a: str
    b: str
    options: CompareOptions
    window: dict
    quantities: dict = field(default_factory=dict)
    not_compared: dict = field(default_factory=dict)

    @property
    def agree(self) -> bool:
        return all(q["agree"] for q in self.quantities.values())

    def to_json(self) -> dict:
        o = self.options
        return {"agree": self.agree, "a": self.a, "b": self.b,
                "tolerance": {"sigmas": o.sigmas, "rtol": o.rtol, "traj_tol": o.traj_tol, "ks_p": o.ks_p,
                              "skip": o.skip, "blocks": o.blocks},
                "window": self.window, "quantities": _clean(self.quantities), "not_compared": self.not_compared}

    def report(self) -> str:
        w = self.window
        lines = [f"refdem compare {self.a} {self.b}: {'AGREE' if self.agree else 'DIFFER'}",
                 f"  window t = {w['t_start']:.6g} .. {w['t_end']:.6g} ({w['frames']} common frames after the "
                 f"transient); tolerance {self.options.sigmas:g} sigma + {self.options.rtol:g} relative"]
        for name, q in self.quantities.items():
            mark = "ok  " if q["agree"] else "DIFF"
            if name == "trajectory":
                lines.append(f"  {mark} trajectory: RMS position difference {q['first']:.3g} d at step "
                             f"{q['first_step']} (tol {q['tol']:.3g} d); decorrelated (> {DECORRELATED} d) at "
                             f"t = {_g(q['decorrelation_time'])}")
            elif name == "cluster_sizes_ks":
                lines.append(f"  {mark} {name}: KS D = {q['statistic']:.3g}, p = {q['p_value']:.3g} "
                             f"(need p >= {q['tol']:g}; {q['n_a']} and {q['n_b']} samples)")
            else:
                lines.append(f"  {mark} {name:15s} A {q['a']:.6g} +- {q['a_err']:.2g}   B {q['b']:.6g} +- "
                             f"{q['b_err']:.2g}   |diff| {abs(q['diff']):.3g} <= {q['tol']:.3g}?")
        for name, reason in self.not_compared.items():
            lines.append(f"  --   {name}: not compared ({reason})")
        return "\n".join(lines)


def _g(value):
    return "never" if value is None else f"{value:.6g}"


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


# ----------------------------------------------------------------------------- statistics
def block_mean(values, blocks: int = 10) -> tuple[float, float]:
    """(mean, error bar) of a time series: the larger of the standard errors of the mean from
    ``blocks`` and from ``blocks // 2`` block means. Block means count correlated rows once
    per block; taking the larger of two block lengths is a crude plateau check (when the
    series is correlated over more than a tenth of the window the longer blocks give the
    larger, more honest error)."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, math.nan
    errors = []
    for nb in (int(min(blocks, x.size // 2)), int(min(max(blocks // 2, 2), x.size // 2))):
        if nb >= 2:
            means = np.array([chunk.mean() for chunk in np.array_split(x, nb)])
            errors.append(float(means.std(ddof=1) / math.sqrt(nb)))
    return float(x.mean()), (max(errors) if errors else math.nan)


def _agreement(a, sa, b, sb, options: CompareOptions) -> dict:
    sigma = math.sqrt((sa if math.isfinite(sa) else 0.0) ** 2 + (sb if math.isfinite(sb) else 0.0) ** 2)
    tol = options.sigmas * sigma + options.rtol * 0.5 * abs(a + b)
    diff = a - b
    return {"a": a, "a_err": sa, "b": b, "b_err": sb, "diff": diff, "tol": tol,
            "agree": bool(math.isfinite(diff) and abs(diff) <= tol)}


# ----------------------------------------------------------------------------- per-file series
class _Run:
    """What compare needs of one trajectory: frame series with one estimator, stresses."""

    def __init__(self, path, series_path=None):
        from refdem.io.h5md import Trajectory

        self.path = str(path)
        self.traj = Trajectory(path)
        t = self.traj
        if t.n_frames < 2:
            raise InputError(f"{self.path!r} has {t.n_frames} frames: compare needs at least 2")
        self.wall = t.particle_array("wall")
        self.free = self.wall == 0
        self.radius = 0.5 * t.particle_array("diameter")
        self.mass = t.particle_array("mass")
        self.d_mean = float(2.0 * self.radius[self.free].mean())
        self.box = t.box_size
        self.periodic = t.periodic
        self.steps = np.asarray(t.steps)
        self.times = np.asarray(t.times)
        self.extra = {}
        if series_path is not None:
            from refdem.io.lammps_export import read_series

            try:
                table = read_series(series_path)
            except InputError:
                t.close()
                raise
            if "time" not in table:
                raise InputError(f"{series_path}: the series file needs a 'time' column")
            self.extra = {name: (table["time"], value) for name, value in table.items() if name not in ("step", "time")}

    def close(self):
        self.traj.close()

    def frame_series(self) -> dict:
        """name -> (F,) values at the frames: phi_bulk, coordination, kinetic_energy, elastic_energy."""
        from refdem.engine import observe
        from refdem.engine.walls import BULK_MARGIN, disk_area_in_slab

        out = {name: np.full(self.traj.n_frames, np.nan) for name in
               ("phi_bulk", "coordination", "kinetic_energy", "elastic_energy")}
        walls = np.any(self.wall != 0)
        for k in range(self.traj.n_frames):
            x = self.traj.position(k)
            c = self.traj.contacts(k)
            out["coordination"][k] = observe.coordination(c["i"], c["j"], self.free)
            out["elastic_energy"][k] = observe.elastic_energy(c["overlap"])
            out["kinetic_energy"][k] = observe.kinetic_energy(self.mass, self.traj.velocity(k), self.free)
            if walls and np.any(self.wall == 1) and np.any(self.wall == 2):
                low = float(x[self.wall == 1, 1].mean()) + BULK_MARGIN * self.d_mean
                high = float(x[self.wall == 2, 1].mean()) - BULK_MARGIN * self.d_mean
                if high > low:
                    covered = disk_area_in_slab(x[self.free, 1], self.radius[self.free], low, high)
                    out["phi_bulk"][k] = observe.exact_sum(covered) / (self.box[0] * (high - low))
            elif not walls:
                out["phi_bulk"][k] = float(np.sum(np.pi * self.radius[self.free] ** 2) / (self.box[0] * self.box[1]))
        return out

    def stress_series(self) -> dict:
        """name -> (time, value): shear_stress, normal_stress (bottom wall, or virial)."""
        names = set(self.traj.observable_names())
        pairs = (("shear_stress", ("shear_stress_wall_bottom", "shear_stress_virial")),
                 ("normal_stress", ("normal_stress_bottom", "normal_stress")))
        out = {}
        for label, candidates in pairs:
            for name in candidates:
                if name in self.extra:
                    out[label] = self.extra[name] + (name,)
                    break
                if name in names:
                    _, time, value = self.traj.observable(name)
                    if np.any(np.isfinite(value)):
                        out[label] = (np.asarray(time), np.asarray(value, dtype=float), name)
                        break
        return out


def _trajectory_difference(a: _Run, b: _Run, options: CompareOptions):
    common, ia, ib = np.intersect1d(a.steps, b.steps, return_indices=True)
    if common.size < 2:
        return None, "fewer than 2 frames at the same step"
    if a.free.size != b.free.size or not np.array_equal(a.free, b.free):
        return None, "the files hold different particles"
    lengths = np.array(a.box, dtype=float)
    rms = []
    for ka, kb in zip(ia, ib):
        d = a.traj.position(int(ka)) - b.traj.position(int(kb))
        for axis in (0, 1):
            if a.periodic[axis]:
                d[:, axis] -= lengths[axis] * np.round(d[:, axis] / lengths[axis])
        rms.append(float(np.sqrt(np.mean(np.sum(d[a.free] ** 2, axis=1)))) / a.d_mean)
    rms = np.array(rms)
    if rms[0] > 1e-9:
        return None, f"the runs do not start from the same state (frame-0 RMS difference {rms[0]:.3g} d)"
    times = a.times[ia]
    late = np.flatnonzero(rms > DECORRELATED)
    entry = {"first": rms[1], "first_step": int(common[1]), "first_time": float(times[1]),
             "decorrelation_time": float(times[late[0]]) if late.size else None,
             "tol": options.traj_tol, "agree": bool(rms[1] <= options.traj_tol),
             "steps": common[: min(common.size, 12)].tolist(), "rms": rms[: min(common.size, 12)].tolist()}
    return entry, None


def cluster_statistics(path, t_start: float, t_end: float, n_boot: int = 500) -> dict:
    """The fragile-cluster statistics of frames with t_start <= t <= t_end: the one adapter
    between compare and the analysis. alpha, alpha_stderr, xmin, xmax are those of
    :func:`refdem.analysis.frames.analyse` (its JSON keys, so a change of the headline fit shows up
    here); ``alpha_block_stderr`` is the error of alpha from resampling blocks of frames
    (:func:`refdem.analysis.powerlaw.block_bootstrap_alpha` at the same xmin, xmax), which counts the
    correlation of the samples; ``per_frame`` the size samples of each analysed frame."""
    from refdem.analysis import frames as analysis, powerlaw
    from refdem.io.h5md import Trajectory

    with Trajectory(path) as traj:
        times = np.asarray(traj.times)
        frames = np.flatnonzero((times >= t_start) & (times <= t_end))
        if frames.size == 0:
            return {"alpha": None, "alpha_stderr": None, "per_frame": [], "frames": 0,
                    "notes": ["no frame in the window"]}
        options = analysis.AnalysisOptions(start=int(frames[0]), stop=int(frames[-1]) + 1, bootstrap=0,
                                           permutations=1, seed_spanning=False)
        result = analysis.analyse(traj, options)
    js = result.to_json()
    per_frame = [np.asarray(f.sizes) for f in result.frames]
    out = {"alpha": js.get("alpha"), "alpha_stderr": js.get("alpha_stderr"), "xmin": js.get("xmin"),
           "xmax": js.get("xmax"), "per_frame": per_frame, "frames": len(per_frame),
           "notes": list(js.get("notes", [])), "alpha_block_stderr": None}
    if out["alpha"] is not None and len(per_frame) >= 4:
        try:
            boot = powerlaw.block_bootstrap_alpha(per_frame, xmin=out["xmin"], xmax=out["xmax"], n_boot=n_boot,
                                                  block_length=max(1, len(per_frame) // 10), seed=0)
            out["alpha_block_stderr"] = float(boot.stderr)
        except InputError as exc:
            out["notes"].append(f"block bootstrap of alpha: {exc}")
    return out


def ks_distance(x, y) -> float:
    """Two-sample Kolmogorov-Smirnov distance max |F_x - F_y| of the empirical distributions."""
    x, y = np.sort(np.asarray(x, dtype=float)), np.sort(np.asarray(y, dtype=float))
    grid = np.concatenate([x, y])
    fx = np.searchsorted(x, grid, side="right") / x.size
    fy = np.searchsorted(y, grid, side="right") / y.size
    return float(np.max(np.abs(fx - fy)))


def block_permutation_ks(frames_a, frames_b, blocks: int = 10, permutations: int = 2000, seed: int = 0):
    """Two-sample Kolmogorov-Smirnov test of pooled cluster sizes whose null distribution
    respects their correlation: each run's frames are cut into ``blocks`` blocks of
    consecutive frames, and the p-value is the fraction of random reassignments of the
    blocks to two groups (of the original sizes) whose KS distance is at least the observed
    one. Returns (D, p)."""
    def cut(frames):
        parts = np.array_split(np.arange(len(frames)), min(blocks, len(frames)))
        return [np.concatenate([frames[k] for k in part]) if part.size else np.zeros(0) for part in parts]

    ba, bb = cut(frames_a), cut(frames_b)
    pool = ba + bb
    observed = ks_distance(np.concatenate(ba), np.concatenate(bb))
    rng = np.random.default_rng(seed)
    hits = 0
    for _ in range(permutations):
        order = rng.permutation(len(pool))
        x = np.concatenate([pool[k] for k in order[: len(ba)]])
        y = np.concatenate([pool[k] for k in order[len(ba):]])
        if x.size and y.size and ks_distance(x, y) >= observed:
            hits += 1
    return float(observed), (hits + 1) / (permutations + 1)


def compare_files(path_a, path_b, options: CompareOptions | None = None) -> Comparison:
    """Compare two trajectories (see the module documentation)."""
    options = options or CompareOptions()
    a = _Run(path_a, options.series_a)
    try:
        b = _Run(path_b, options.series_b)
    except BaseException:
        a.close()
        raise
    try:
        return _compare(a, b, options)
    finally:
        a.close()
        b.close()


def _compare(a: _Run, b: _Run, options: CompareOptions) -> Comparison:
    t0 = max(float(a.times[0]), float(b.times[0]))
    t1 = min(float(a.times[-1]), float(b.times[-1]))
    if not t1 > t0:
        raise InputError(f"the runs have no common time range ({a.path}: {a.times[0]:g}..{a.times[-1]:g}, "
                         f"{b.path}: {b.times[0]:g}..{b.times[-1]:g})")
    start = t0 + options.skip * (t1 - t0)
    in_a = (a.times >= start) & (a.times <= t1)
    in_b = (b.times >= start) & (b.times <= t1)
    window = {"t_start": start, "t_end": t1, "frames": int(min(in_a.sum(), in_b.sum())),
              "frames_a": int(in_a.sum()), "frames_b": int(in_b.sum())}
    result = Comparison(a=a.path, b=b.path, options=options, window=window)

    entry, reason = _trajectory_difference(a, b, options)
    if entry is None:
        result.not_compared["trajectory"] = reason
    else:
        result.quantities["trajectory"] = entry

    fa, fb = a.frame_series(), b.frame_series()
    for name in ("phi_bulk", "coordination", "kinetic_energy", "elastic_energy"):
        xa, xb = fa[name][in_a], fb[name][in_b]
        if not (np.any(np.isfinite(xa)) and np.any(np.isfinite(xb))):
            result.not_compared[name] = "not defined for these files (phi_bulk needs two walls or a periodic box)"
            continue
        result.quantities[name] = _agreement(*block_mean(xa, options.blocks), *block_mean(xb, options.blocks),
                                             options)

    sa, sb = a.stress_series(), b.stress_series()
    means = {}
    for label in ("shear_stress", "normal_stress"):
        if label not in sa or label not in sb:
            missing = [p for p, s in ((a.path, sa), (b.path, sb)) if label not in s]
            result.not_compared[label] = (f"no stress series in {', '.join(missing)} (a LAMMPS import: give the "
                                          "walls.dat of the export with --series-b)")
            continue
        stats = []
        for run_series in (sa[label], sb[label]):
            time, value, _ = run_series
            keep = (time >= start) & (time <= t1)
            stats.append(block_mean(value[keep], options.blocks))
        q = _agreement(*stats[0], *stats[1], options)
        q["source_a"], q["source_b"] = sa[label][2], sb[label][2]
        result.quantities[label] = q
        means[label] = stats
    if len(means) == 2:
        (ta, sta), (tb, stb) = means["shear_stress"]
        (pa, spa), (pb, spb) = means["normal_stress"]
        if pa > 0 and pb > 0:
            mu_a, mu_b = ta / pa, tb / pb
            # error of a ratio of means (first order)
            ea = math.hypot(sta / pa, mu_a * spa / pa)
            eb = math.hypot(stb / pb, mu_b * spb / pb)
            result.quantities["mu_eff"] = _agreement(mu_a, ea, mu_b, eb, options)
        else:
            result.not_compared["mu_eff"] = f"a mean normal stress is not positive ({pa:.3g}, {pb:.3g})"

    if options.clusters:
        ca = cluster_statistics(a.path, start, t1)
        cb = cluster_statistics(b.path, start, t1)
        if ca["alpha"] is None or cb["alpha"] is None:
            result.not_compared["alpha"] = "; ".join(ca["notes"] + cb["notes"]) or "no fit"
        else:
            errs = [max(x for x in (c["alpha_stderr"], c["alpha_block_stderr"]) if x is not None) for c in (ca, cb)]
            q = _agreement(ca["alpha"], errs[0], cb["alpha"], errs[1], replace_rtol(options))
            q.update(xmin_a=ca.get("xmin"), xmin_b=cb.get("xmin"), fit_stderr_a=ca["alpha_stderr"],
                     fit_stderr_b=cb["alpha_stderr"], block_stderr_a=ca["alpha_block_stderr"],
                     block_stderr_b=cb["alpha_block_stderr"])
            result.quantities["alpha"] = q
        na = sum(f.size for f in ca["per_frame"])
        nb = sum(f.size for f in cb["per_frame"])
        if len(ca["per_frame"]) >= 2 and len(cb["per_frame"]) >= 2 and na >= 10 and nb >= 10:
            d, p = block_permutation_ks(ca["per_frame"], cb["per_frame"], blocks=options.blocks)
            result.quantities["cluster_sizes_ks"] = {
                "statistic": d, "p_value": p, "tol": options.ks_p, "n_a": int(na), "n_b": int(nb),
                "mean_a": float(np.concatenate(ca["per_frame"]).mean()),
                "mean_b": float(np.concatenate(cb["per_frame"]).mean()), "agree": bool(p >= options.ks_p)}
        else:
            result.not_compared["cluster_sizes_ks"] = "fewer than 2 analysed frames or 10 cluster sizes in a file"
    return result


def replace_rtol(options: CompareOptions) -> CompareOptions:
    """The options for a fitted exponent: error bars only (no relative part)."""
    from dataclasses import replace

    return replace(options, rtol=0.0)
