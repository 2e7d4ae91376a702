r"""Frame-by-frame analysis of a trajectory: fragile clusters, cascades, power law, stick-slip.

For every selected frame of a :class:`refdem.io.h5md.Trajectory` (``docs/analysis.md``
has the long version, with every JSON key):

1. the contact graph of the frame (:func:`refdem.analysis.network.contact_graph`; pairs with
   ``overlap <= tolerance`` are no contacts), wall particles fixed;
2. the fragile-cluster size of every non-wall particle under a rule
   (:func:`refdem.analysis.cascade.fragile_cluster_sizes`) and, for every seed, whether its cluster
   is system spanning (exact, see "Spanning of every seed's cluster" below);
3. the cascade started by the contacts broken between this frame and the next selected
   one (:func:`refdem.analysis.cascade.cascade_from_broken`): cluster sizes in particles and as a
   fraction of the contact network, and their spanning flags.

Then, once for the whole record (:func:`combine`): the discrete power-law fit of the
pooled seed sizes (:func:`refdem.analysis.powerlaw.fit`, xmin by KS, bootstrap p-value), the slip
events of the elastic energy (:func:`refdem.analysis.stickslip.slip_events`), the stick fraction,
the stress-energy correlation and the coincidence of spanning cascades with slips
(enrichment and permutation p-value).

Splitting over frames
---------------------
``analyse(traj, options)`` is exactly ``combine(traj, [analyse_frames(traj, plan.frames,
plan)], plan)`` with ``plan = plan_analysis(traj, options)``. Any split of
``plan.frames`` into parts, analysed separately (in any order, on any process) and given
together to :func:`combine`, gives the same :class:`Analysis` and the same JSON: each
frame's result depends only on that frame and its successor in ``plan.frames``, the
pooled samples are ordered by frame, and every random number (bootstrap, permutations)
is drawn in :func:`combine` from ``plan.seed``. A distributed driver::

    plan = plan_analysis(traj, options)                 # on every rank (deterministic)
    part = analyse_frames(traj, split_frames(plan.frames, size)[rank], plan)
    parts = comm.gather(part, root=0)
    if rank == 0:
        print(json.dumps(combine(traj, parts, plan).to_json()))

Spanning of every seed's cluster
--------------------------------
A cluster spans when it touches both walls (wall scenes) or wraps the cell along y
(periodic y). Testing every seed's cluster would cost one cascade per seed; the result
here is nevertheless exact for every seed, from three facts:

* **Size bound.** Fragile clusters are connected through contacts, and a contact is
  shorter than the sum of the two radii. A cluster touching both walls holds a chain of
  contacts from a particle touching the bottom wall to one touching the top wall, so
  ``size * d_max > gap`` with ``gap`` = (lowest bottom surface of a top-wall particle) -
  (highest top surface of a bottom-wall particle) and ``d_max`` the largest free
  diameter. A cluster that wraps along y holds a cycle of contacts whose y steps add up
  to a multiple of ``L_y`` (not 0), so ``size * d_max > L_y``. Seeds with
  ``size <= 0.99 * bound / d_max`` cannot span (the 1 % margin covers positions and
  overlaps written a step apart); no cascade is run for them.
* **Subset lemma** (docs/fragile_clusters.md, section 4): if B is in S(A) then S(B) is a
  subset of S(A); with equal sizes, S(B) = S(A). Spanning is monotone under inclusion.
* So the remaining seeds are visited by decreasing size. The members of the cluster S(A)
  of the first unresolved seed are computed (:func:`refdem.analysis.cascade.fragile_cluster`) and
  tested once. If S(A) does not span, no member's cluster spans: all are resolved. If it
  spans, every member with the same size as A has the same cluster and spans. Either way
  A is resolved.

The number of cascades run (``spanning_closures`` in the JSON) is at most the number of
distinct clusters above the size bound; on the 300-disk shear cell of docs/analysis.md it
is 3-16 per frame under "stable" and about 2 under "literal" (instead of 300).
"""

from __future__ import annotations

import bisect
import contextlib
import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from refdem.analysis import cascade, network, powerlaw, stickslip
from refdem.errors import InputError
from refdem.io.h5md import Trajectory

__all__ = [
    "AnalysisOptions",
    "AnalysisPlan",
    "FrameAnalysis",
    "CascadeAnalysis",
    "PartialAnalysis",
    "Analysis",
    "FrameFragile",
    "open_trajectory",
    "trajectory_context",
    "fit_sizes",
    "scene_z_iso",
    "shear_start_frame",
    "plan_analysis",
    "analyse_frames",
    "combine",
    "analyse",
    "split_frames",
    "fragile_frame",
    "frame_graph",
    "frame_box",
    "spanning_mode_of",
    "seed_spanning",
    "spanning_size_bound",
    "spanning_flags",
    "stick_slip",
    "StickSlip",
    "write_hdf5",
    "JSON_KEYS",
]

#: keys ``Analysis.to_json()`` always has (more are present; docs/analysis.md defines all)
JSON_KEYS = ("rule", "z_iso", "frames", "samples", "alpha", "alpha_stderr", "xmin", "ks", "p_value",
             "spanning_fraction", "slip_events", "stick_fraction", "stress_energy_r",
             "spanning_in_slip_enrichment", "spanning_in_slip_p")

#: bootstrap sets of the goodness-of-fit test by default (p known to about +-0.05)
DEFAULT_BOOTSTRAP = 100
#: permutations of the coincidence test by default
DEFAULT_PERMUTATIONS = 2000
#: block-bootstrap replicates of alpha_ci by default
DEFAULT_BLOCK_BOOTSTRAP = 200
#: stress observables, in order of preference
STRESS_OBSERVABLES = ("shear_stress_wall", "shear_stress_virial")
#: relative margin of the size bound of spanning clusters (positions and overlaps a step apart)
_BOUND_MARGIN = 0.99


# ----------------------------------------------------------------------------- options
@dataclass(frozen=True)
class AnalysisOptions:
    """What to analyse and how (every field has a default).

    rule : "literal" | "stable" | "core" (``refdem.analysis.cascade.RULES``).
    z_iso : int or None -- None: from the scene (3 frictional, 4 frictionless).
    tolerance : float -- pairs with ``overlap <= tolerance`` are no contacts (length units).
    every : int -- analyse every ``every``-th frame, from ``start``.
    start : int or None -- first frame; None: the first frame of the shear stage when the
        file records one (``/restart`` attribute ``shear_start_step``), else 0.
    stop : int or None -- one past the last frame (None: all).
    bootstrap : int -- bootstrap sets for the p-value of the fit (0: no p-value).
    seed : int -- seed of the bootstrap and of the permutation test.
    permutations : int -- draws of the coincidence test's null (circular shifts).
    min_tail : int -- fewest samples above xmin (``refdem.analysis.powerlaw.fit``).
    bounded : bool -- fit the power law on ``1 .. N_free`` (True) or unbounded.
    threshold_scale : float -- slip threshold in robust spreads of dE/dt.
    seed_spanning : bool -- compute the spanning flag of every seed's cluster (needed to
        leave the spanning clusters out of the headline fit).
    block_bootstrap : int -- replicates of the block bootstrap over frames (alpha_ci; 0: none).
    """

    rule: str = cascade.DEFAULT_RULE
    z_iso: int | None = None
    tolerance: float = 0.0
    every: int = 1
    start: int | None = None
    stop: int | None = None
    bootstrap: int = DEFAULT_BOOTSTRAP
    seed: int = 0
    permutations: int = DEFAULT_PERMUTATIONS
    min_tail: int = 50
    bounded: bool = True
    threshold_scale: float = 4.0
    seed_spanning: bool = True
    block_bootstrap: int = DEFAULT_BLOCK_BOOTSTRAP


@dataclass(frozen=True)
class AnalysisPlan:
    """The resolved analysis of one trajectory (cheap; the same on every process).

    frames : tuple of int -- the selected frame indices, increasing. Frame ``frames[k]``
        is paired with ``frames[k + 1]`` for its broken-contact cascade.
    z_iso, z_iso_source -- the isostatic number and where it came from.
    spanning_mode : "walls" | "wrap-y" | "none".
    n_particles : int; free_ids : (P,) int64 ids of the non-wall particles (the seeds).
    wall : (N,) int8 wall labels; diameter : (N,) float.
    box : (Lx, Ly); periodic : (bool, bool).
    first_frame_reason : why the first frame is the first (str).
    """

    options: AnalysisOptions
    frames: tuple
    z_iso: int
    z_iso_source: str
    spanning_mode: str
    n_particles: int
    free_ids: np.ndarray
    wall: np.ndarray
    diameter: np.ndarray
    box: tuple
    periodic: tuple
    first_frame_reason: str
    path: str = ""

    @property
    def rule(self) -> str:
        return self.options.rule

    def successor(self, frame: int) -> int | None:
        """The next selected frame after ``frame`` (None for the last)."""
        k = bisect.bisect_right(self.frames, frame)
        if k == 0 or self.frames[k - 1] != frame:
            raise InputError(f"frame {frame} is not one of the frames of the analysis plan")
        return self.frames[k] if k < len(self.frames) else None

    def fingerprint(self) -> tuple:
        """What must agree between the plan of a partial result and the plan of :func:`combine`."""
        return (self.options, self.frames, self.z_iso, self.spanning_mode, self.n_particles)


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True)
class CascadeAnalysis:
    """The cascade started by the contacts broken between ``frame`` and ``next_frame``.

    n_broken : int -- contacts of ``frame`` absent from ``next_frame``.
    n_contacts : int -- contacts of ``frame``.
    sizes : (C,) int64 -- particles per cluster (clusters connected through frame contacts).
    contacts_lost : (C,) int64 and contact_fraction : (C,) float -- frame contacts touching
        each cluster, and that over ``n_contacts``.
    spanning : (C,) bool -- system-spanning clusters (all False when spanning_mode is "none").
    time : float -- midpoint of the two frame times (the time of the event).
    """

    frame: int
    next_frame: int
    time: float
    n_broken: int
    n_contacts: int
    sizes: np.ndarray
    contacts_lost: np.ndarray
    contact_fraction: np.ndarray
    spanning: np.ndarray

    @property
    def has_spanning(self) -> bool:
        return bool(np.any(self.spanning))


@dataclass(frozen=True)
class FrameAnalysis:
    """One frame: its seed sizes (one per non-wall particle, in ``plan.free_ids`` order).

    sizes : (P,) int64; seed_spanning : (P,) bool (all False if not computed);
    n_contacts, mean_coordination (contacts per free particle, wall contacts count);
    spanning_closures : cascades run to decide the spanning flags;
    cascade : CascadeAnalysis to the next selected frame, or None for the last one.
    """

    frame: int
    step: int
    time: float
    n_contacts: int
    mean_coordination: float
    sizes: np.ndarray
    seed_spanning: np.ndarray
    spanning_closures: int
    cascade: CascadeAnalysis | None


@dataclass(frozen=True)
class PartialAnalysis:
    """Results of :func:`analyse_frames` for some frames of a plan (give several to :func:`combine`)."""

    fingerprint: tuple
    frames: tuple  # of FrameAnalysis, in the order analysed


@dataclass(frozen=True)
class StickSlip:
    """Slip events of the observables between two times (see :func:`stick_slip`).

    catalogue : refdem.analysis.stickslip.SlipCatalogue or None (None: fewer than 3 samples or a
    flat energy); stress_name : the stress observable used (or None); time, energy,
    stress, kinetic, strain : the series (arrays, stress/strain may be None);
    correlation : StressEnergyCorrelation or None; notes : why something is missing.
    """

    time: np.ndarray
    energy: np.ndarray
    stress: np.ndarray | None
    kinetic: np.ndarray | None
    strain: np.ndarray | None
    stress_name: str | None
    catalogue: stickslip.SlipCatalogue | None
    correlation: stickslip.StressEnergyCorrelation | None
    notes: tuple = ()


@dataclass(frozen=True)
class Analysis:
    """The analysis of a trajectory (build with :func:`analyse` or :func:`combine`).

    plan : AnalysisPlan; frames : tuple of FrameAnalysis (in frame order);
    seed_fit, cascade_fit : :class:`SizeFit` of the seed clusters and of the broken-contact
    cascades (finite clusters as the headline, all clusters as ``fit_all``);
    slips : StickSlip; coincidence / seed_coincidence : refdem.analysis.stickslip.Coincidence or None;
    notes : tuple of str -- why a quantity is missing (null in the JSON).
    """

    plan: AnalysisPlan
    frames: tuple
    seed_fit: SizeFit
    cascade_fit: SizeFit
    slips: StickSlip
    coincidence: stickslip.Coincidence | None
    seed_coincidence: stickslip.Coincidence | None
    notes: tuple = ()

    @property
    def pooled_sizes(self) -> np.ndarray:
        """All seed sizes of all frames, in frame order (the fitted samples)."""
        if not self.frames:
            return np.zeros(0, np.int64)
        return np.concatenate([f.sizes for f in self.frames])

    @property
    def fit(self) -> powerlaw.PowerLawFit | None:
        """The power law of the finite seed clusters (None: no fit)."""
        return self.seed_fit.fit

    @property
    def bootstrap(self) -> powerlaw.BootstrapResult | None:
        return self.seed_fit.bootstrap

    @property
    def cascades(self) -> list:
        return [f.cascade for f in self.frames if f.cascade is not None]

    def to_json(self) -> dict:
        """A JSON-ready dict (NaN and missing values are None). docs/analysis.md defines every key."""
        plan, opts = self.plan, self.plan.options
        pooled = self.pooled_sizes
        cascades = self.cascades
        c_sizes = (np.concatenate([c.sizes for c in cascades]) if cascades else np.zeros(0, np.int64))
        c_frac = (np.concatenate([c.contact_fraction for c in cascades]) if cascades else np.zeros(0))
        c_span = (np.concatenate([c.spanning for c in cascades]) if cascades else np.zeros(0, bool))
        span_known = plan.spanning_mode != "none"
        seed_span = (np.concatenate([f.seed_spanning for f in self.frames]) if self.frames
                     else np.zeros(0, bool))
        seeds_known = span_known and opts.seed_spanning
        slips = self.slips
        cat = slips.catalogue
        coin, scoin = self.coincidence, self.seed_coincidence
        out = {
            "rule": plan.rule,
            "z_iso": int(plan.z_iso),
            "z_iso_source": plan.z_iso_source,
            "tolerance": float(opts.tolerance),
            "frames": len(self.frames),
            "first_frame": plan.frames[0] if plan.frames else None,
            "last_frame": plan.frames[-1] if plan.frames else None,
            "every": int(opts.every),
            "first_frame_reason": plan.first_frame_reason,
            "particles": int(plan.free_ids.size),
            "wall_particles": int(plan.n_particles - plan.free_ids.size),
            "mean_coordination": _mean([f.mean_coordination for f in self.frames]),
            "samples": int(pooled.size),
            "mean_size": _mean(pooled),
            "max_size": int(pooled.max()) if pooled.size else None,
            **self.seed_fit.to_json(),
            "bootstrap_sets": int(opts.bootstrap),
            "block_bootstrap_sets": int(opts.block_bootstrap),
            "seed": int(opts.seed),
            "spanning": plan.spanning_mode,
            "transitions": len(cascades),
            "spanning_fraction": (float(np.mean([c.has_spanning for c in cascades]))
                                  if cascades and span_known else None),
            "cascade_clusters": int(c_sizes.size),
            "cascade_mean_size": _mean(c_sizes),
            "cascade_max_size": int(c_sizes.max()) if c_sizes.size else None,
            "cascade_mean_contact_fraction": _mean(c_frac),
            "cascade_max_contact_fraction": _num(c_frac.max()) if c_frac.size else None,
            "cascade_spanning_clusters": int(c_span.sum()) if span_known else None,
            "cascade_mean_broken": _mean([c.n_broken for c in cascades]),
            **self.cascade_fit.to_json("cascade_"),
            "seed_spanning_fraction": float(np.mean(seed_span)) if seeds_known and seed_span.size else None,
            "frames_with_spanning_seed": (float(np.mean([bool(f.seed_spanning.any()) for f in self.frames]))
                                          if seeds_known and self.frames else None),
            "spanning_closures": int(sum(f.spanning_closures for f in self.frames)),
            "stress_observable": slips.stress_name,
            "slip_samples": int(slips.time.size),
            "slip_events": len(cat) if cat is not None else None,
            "slip_fraction": _num(cat.slip_fraction) if cat is not None else None,
            "stick_fraction": _num(cat.stick_fraction) if cat is not None else None,
            "slip_threshold": _num(cat.threshold) if cat is not None else None,
            "stress_energy_r": _num(slips.correlation.levels) if slips.correlation else None,
            "stress_energy_r_increments": _num(slips.correlation.increments) if slips.correlation else None,
            "spanning_events": (int(sum(c.has_spanning for c in cascades)) if span_known else None),
            "spanning_in_slip_fraction": _num(coin.fraction_in_slip) if coin else None,
            "spanning_in_slip_enrichment": _num(coin.enrichment) if coin else None,
            "spanning_in_slip_p": _num(coin.p_value) if coin else None,
            "seed_spanning_in_slip_enrichment": _num(scoin.enrichment) if scoin else None,
            "seed_spanning_in_slip_p": _num(scoin.p_value) if scoin else None,
            "permutations": int(opts.permutations),
            "events": [_event_json(e, slips) for e in cat] if cat is not None else [],
            "notes": list(self.notes),
        }
        return out


def _num(value):
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _int(value):
    return None if value is None else int(round(float(value)))


def _mean(values):
    arr = np.asarray(values, dtype=float)
    return float(arr.mean()) if arr.size else None


def _event_json(event, slips: StickSlip) -> dict:
    out = {"start_time": event.start_time, "end_time": event.end_time, "duration": event.duration,
           "energy_drop": _num(event.energy_drop), "stress_drop": _num(event.stress_drop),
           "ke_peak": _num(event.ke_peak), "ke_peak_ratio": _num(event.ke_peak_ratio),
           "censored": bool(event.censored)}
    if slips.strain is not None:
        out["start_strain"] = float(slips.strain[event.start_index])
        out["end_strain"] = float(slips.strain[event.end_index])
    return out


# ----------------------------------------------------------------------------- set-up
def open_trajectory(traj) -> Trajectory:
    """A :class:`Trajectory` from a path (opened) or a Trajectory (returned as is)."""
    if isinstance(traj, Trajectory):
        return traj
    return Trajectory(traj)


@contextlib.contextmanager
def trajectory_context(traj):
    """``with trajectory_context(x) as traj``: opens a path (and closes it), passes a Trajectory through."""
    if isinstance(traj, Trajectory):
        yield traj
        return
    opened = Trajectory(traj)
    try:
        yield opened
    finally:
        opened.close()


def scene_z_iso(traj: Trajectory) -> tuple[int, str]:
    """(z_iso, where it came from) for a trajectory's scene.

    In order: the ``/parameters`` attribute ``friction`` (mu > 0: frictional) when it is a
    finite number, the attribute ``frictional``, ``[contact].friction`` of the scene text
    (read as TOML only: a scene with ``[particles].from`` refers to another file, and
    building the scene could fail or be slow), and finally frictional (z_iso 3) by default.
    """
    attrs = traj.file["parameters"].attrs
    if "friction" in attrs:
        mu = float(np.asarray(attrs["friction"]))
        if math.isfinite(mu):
            return network.z_iso_for(2, mu > 0), f"/parameters friction = {mu:g}"
    if "frictional" in attrs:
        frictional = bool(np.asarray(attrs["frictional"]))
        return network.z_iso_for(2, frictional), f"/parameters frictional = {str(frictional).lower()}"
    try:
        raw = tomllib.loads(traj.scene_text)
        contact = raw.get("contact", {})
        if isinstance(contact, dict) and "friction" in contact:
            mu = float(contact["friction"])
            return network.z_iso_for(2, mu > 0), f"scene [contact].friction = {mu:g}"
    except (tomllib.TOMLDecodeError, TypeError, ValueError, UnicodeDecodeError):
        pass
    return network.z_iso_for(2, True), "default (friction unknown: frictional assumed)"


def shear_start_frame(traj: Trajectory) -> tuple[int, str]:
    """(first frame of the shear stage, reason). 0 when the file records no shear stage.

    refdem writes the preparation (filling, compression) frames before the shear ones;
    ``/restart`` records the step the shear started at (``shear_start_step``, -1 if none).
    """
    if "restart" in traj.file:
        start = int(traj.file["restart"].attrs.get("shear_start_step", -1))
        if start >= 0 and traj.n_frames:
            steps = np.asarray(traj.steps)
            k = int(np.searchsorted(steps, start, side="left"))
            if k < traj.n_frames:
                return k, f"first frame of the shear stage (step >= {start})"
    return 0, "first frame of the file"


def spanning_mode_of(wall: np.ndarray, periodic: tuple) -> str:
    """"walls" (bottom and top wall particles), else "wrap-y" (periodic y), else "none"."""
    if np.any(wall == 1) and np.any(wall == 2):
        return "walls"
    if periodic[1]:
        return "wrap-y"
    return "none"


def plan_analysis(traj, options: AnalysisOptions | None = None) -> AnalysisPlan:
    """Resolve ``options`` against a trajectory (a path or a Trajectory): frames, z_iso, spanning mode."""
    with trajectory_context(traj) as opened:
        return _plan(opened, options)


def _plan(traj: Trajectory, options) -> AnalysisPlan:
    opts = AnalysisOptions() if options is None else options
    if opts.rule not in cascade.RULES:
        raise InputError(f"rule must be one of {', '.join(cascade.RULES)}; got {opts.rule!r}")
    for name in ("every", "bootstrap", "permutations", "min_tail", "block_bootstrap"):
        value = getattr(opts, name)
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise InputError(f"{name} must be an integer, got {value!r}")
    if opts.every < 1:
        raise InputError(f"every must be >= 1, got {opts.every}")
    if opts.bootstrap < 0:
        raise InputError(f"bootstrap must be >= 0, got {opts.bootstrap}")
    if opts.block_bootstrap < 0:
        raise InputError(f"block_bootstrap must be >= 0, got {opts.block_bootstrap}")
    if opts.permutations < 1:
        raise InputError(f"permutations must be >= 1, got {opts.permutations}")
    if not math.isfinite(opts.tolerance):
        raise InputError(f"tolerance must be finite, got {opts.tolerance}")
    if traj.n_frames == 0:
        raise InputError(f"{str(traj.path)!r} has no complete frame")
    if opts.z_iso is None:
        z_iso, source = scene_z_iso(traj)
    else:
        z = opts.z_iso
        if isinstance(z, bool) or not float(z).is_integer() or int(z) < 1:
            raise InputError(f"z_iso must be a positive integer, got {z!r}")
        z_iso, source = int(z), "given"
    if opts.start is None:
        start, reason = shear_start_frame(traj)
    else:
        start, reason = int(opts.start), "given"
        if not 0 <= start < traj.n_frames:
            raise InputError(f"start frame {start} is out of range: {str(traj.path)!r} has {traj.n_frames} frames")
    stop = traj.n_frames if opts.stop is None else min(int(opts.stop), traj.n_frames)
    frames = tuple(range(start, stop, int(opts.every)))
    if not frames:
        raise InputError(f"no frame selected (start {start}, stop {stop}, every {opts.every})")
    wall = np.asarray(traj.particle_array("wall")).astype(np.int8)
    ids = np.asarray(traj.particle_array("id"), dtype=np.int64)
    if not np.array_equal(ids, np.arange(ids.size)):
        raise InputError(f"{str(traj.path)!r}: particle ids are not 0..N-1 in row order")
    diameter = np.asarray(traj.particle_array("diameter"), dtype=float)
    periodic = tuple(bool(p) for p in traj.periodic)
    return AnalysisPlan(options=opts, frames=frames, z_iso=z_iso, z_iso_source=source,
                        spanning_mode=spanning_mode_of(wall, periodic), n_particles=int(ids.size),
                        free_ids=np.flatnonzero(wall == 0).astype(np.int64), wall=wall, diameter=diameter,
                        box=tuple(float(v) for v in traj.box_size), periodic=periodic,
                        first_frame_reason=reason, path=str(traj.path))


def split_frames(frames, parts: int) -> list:
    """``frames`` in ``parts`` contiguous, nearly equal pieces (some may be empty)."""
    parts = int(parts)
    if parts < 1:
        raise InputError(f"parts must be >= 1, got {parts}")
    frames = list(frames)
    bounds = np.linspace(0, len(frames), parts + 1).round().astype(int)
    return [tuple(frames[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]


# ----------------------------------------------------------------------------- one frame
def frame_graph(traj: Trajectory, k: int, n_particles: int, tolerance: float = 0.0):
    """Contact graph of frame ``k`` (pairs with ``overlap <= tolerance`` dropped)."""
    c = traj.contacts(k)
    try:
        return network.contact_graph(n_particles, c["i"], c["j"], overlap=c["overlap"], tolerance=tolerance)
    except InputError as exc:
        raise InputError(f"{str(traj.path)!r} frame {k}: bad contact table: {exc}") from None


def frame_box(traj: Trajectory, k: int, default):
    """Box edges at frame k: the observable ``box_edges`` when the box changes (imports), else the box."""
    if "box_edges" in traj.file["observables"]:
        step, _, value = traj.observable("box_edges")
        rows = np.flatnonzero(step == traj.steps[k])
        if rows.size:
            return tuple(float(v) for v in value[rows[0]])
    return default


def spanning_size_bound(mode: str, wall_label, diameter, positions=None, box=None, tolerance: float = 0.0) -> float:
    """Largest cluster size that provably cannot span (module docstring); inf for mode "none".

    mode : "walls" (needs positions, wall_label) or "wrap-y" (needs box);
    diameter : (N,) of all particles (the largest free one enters).
    """
    wall = np.asarray(wall_label)
    diameter = np.asarray(diameter, dtype=float)
    free = wall == 0
    if mode == "none" or not np.any(free):
        return math.inf
    d_max = float(diameter[free].max()) + max(0.0, -float(tolerance))
    if mode == "walls":
        x = np.asarray(positions, dtype=float)
        r = 0.5 * diameter
        bottom, top = wall == 1, wall == 2
        gap = float((x[top, 1] - r[top]).min() - (x[bottom, 1] + r[bottom]).max())
    elif mode == "wrap-y":
        gap = float(box[1])
    else:
        raise InputError(f"spanning mode must be 'walls', 'wrap-y' or 'none', got {mode!r}")
    return max(0.0, _BOUND_MARGIN * gap / d_max)


def spanning_flags(mode: str, members, graph, wall_label=None, positions=None, box=None):
    """:func:`refdem.analysis.cascade.spanning` for a spanning mode ("walls" or "wrap-y")."""
    if mode == "walls":
        return cascade.spanning(members, graph, wall_label=wall_label)
    return cascade.spanning(members, graph, positions=positions, box=box)


def seed_spanning(graph, z_iso: int, wall_label, diameter, mode: str, rule: str = cascade.DEFAULT_RULE,
                  positions=None, box=None, tolerance: float = 0.0, sizes=None):
    """Spanning flag of every seed's fragile cluster, exact, and the number of cascades run.

    Returns ``(flags (N,) bool, closures int)``; fixed (wall) seeds are False. ``sizes``:
    the output of :func:`refdem.analysis.cascade.fragile_cluster_sizes` for this graph and rule, if
    already known. The shortcut (size bound, subset lemma, decreasing size) is described
    in the module docstring; ``tests/test_analysis.py`` checks it against a cascade per seed.
    """
    wall = np.asarray(wall_label)
    fixed = wall != 0
    n = graph.n_particles
    flags = np.zeros(n, dtype=bool)
    if mode == "none":
        return flags, 0
    if sizes is None:
        sizes = cascade.fragile_cluster_sizes(graph, z_iso, fixed=fixed, rule=rule)
    bound = spanning_size_bound(mode, wall, diameter, positions, box, tolerance)
    cand = np.flatnonzero((sizes > bound) & ~fixed)
    if cand.size == 0:
        return flags, 0
    order = cand[np.lexsort((cand, -sizes[cand]))]
    resolved = np.zeros(n, dtype=bool)
    closures = 0
    for a in order.tolist():
        if resolved[a]:
            continue
        members = cascade.fragile_cluster(graph, a, z_iso, fixed=fixed, rule=rule)
        closures += 1
        if spanning_flags(mode, members, graph, wall, positions, box):
            same = members[sizes[members] == sizes[a]]   # S(B) within S(A), equal size: S(B) = S(A)
            flags[same] = True
            resolved[same] = True
        else:
            resolved[members] = True                      # S(B) within S(A), which does not span
        resolved[a] = True
    return flags, closures


def _analyse_one(traj, plan: AnalysisPlan, k: int, cache: dict) -> FrameAnalysis:
    n = plan.n_particles
    fixed = plan.wall != 0
    tol = float(plan.options.tolerance)
    graph = cache.pop(k) if k in cache else frame_graph(traj, k, n, tol)
    position = traj.position(k)
    box = frame_box(traj, k, plan.box)
    sizes_all = cascade.fragile_cluster_sizes(graph, plan.z_iso, fixed=fixed, rule=plan.rule)
    if plan.options.seed_spanning:
        flags, closures = seed_spanning(graph, plan.z_iso, plan.wall, plan.diameter, plan.spanning_mode,
                                        rule=plan.rule, positions=position, box=box, tolerance=tol, sizes=sizes_all)
    else:
        flags, closures = np.zeros(n, dtype=bool), 0
    free = plan.free_ids
    z_free = graph.degree[free]
    nxt = plan.successor(k)
    result = None
    if nxt is not None:
        graph_next = frame_graph(traj, nxt, n, tol)
        cache[nxt] = graph_next
        bi, bj = network.broken_contacts(graph.i, graph.j, graph_next.i, graph_next.j)
        res = cascade.cascade_from_broken(graph, bi, bj, plan.z_iso, fixed=fixed, rule=plan.rule)
        if plan.spanning_mode != "none" and res.n_clusters:
            span = np.asarray(spanning_flags(plan.spanning_mode, res.members, graph, plan.wall, position, box),
                              dtype=bool)
        else:
            span = np.zeros(res.n_clusters, dtype=bool)
        t0, t1 = float(traj.times[k]), float(traj.times[nxt])
        result = CascadeAnalysis(frame=k, next_frame=nxt, time=0.5 * (t0 + t1), n_broken=int(res.n_broken),
                                 n_contacts=int(res.n_contacts), sizes=res.sizes.astype(np.int64),
                                 contacts_lost=res.contacts_lost.astype(np.int64),
                                 contact_fraction=res.contact_fraction.astype(float), spanning=span)
    return FrameAnalysis(frame=k, step=int(traj.steps[k]), time=float(traj.times[k]),
                         n_contacts=graph.n_contacts,
                         mean_coordination=float(z_free.mean()) if z_free.size else 0.0,
                         sizes=sizes_all[free].astype(np.int64), seed_spanning=flags[free],
                         spanning_closures=closures, cascade=result)


def analyse_frames(traj, frames, plan: AnalysisPlan, progress=None) -> PartialAnalysis:
    """Analyse the frames ``frames`` (a subset of ``plan.frames``) of a trajectory.

    ``progress(done, total)`` is called after each frame (e.g. a
    :class:`refdem.io.progress.ProgressBar`). The result goes to :func:`combine`.
    """
    with trajectory_context(traj) as opened:
        return _analyse_frames(opened, frames, plan, progress)


def _analyse_frames(traj: Trajectory, frames, plan: AnalysisPlan, progress) -> PartialAnalysis:
    selected = set(plan.frames)
    frames = [int(k) for k in frames]
    bad = [k for k in frames if k not in selected]
    if bad:
        raise InputError(f"frame {bad[0]} is not one of the frames of the analysis plan")
    frames = sorted(frames)
    cache: dict = {}
    out = []
    for done, k in enumerate(frames, start=1):
        out.append(_analyse_one(traj, plan, k, cache))
        # keep the successor's graph only if it is the next frame of this part
        upcoming = frames[done] if done < len(frames) else None
        for key in [key for key in cache if key != upcoming]:
            del cache[key]
        if progress is not None:
            progress(done, len(frames))
    return PartialAnalysis(fingerprint=plan.fingerprint(), frames=tuple(out))


# ----------------------------------------------------------------------------- stick-slip
def _observable_or_none(traj: Trajectory, name: str):
    if name not in traj.file["observables"]:
        return None
    step, time, value = traj.observable(name)
    if value.ndim != 1:
        return None
    return step, time, value


def stick_slip(traj, t_start: float | None = None, t_end: float | None = None,
               threshold_scale: float = 4.0) -> StickSlip:
    """Slip events and stress-energy correlation of the observables in ``[t_start, t_end]``.

    Series: ``elastic_energy`` (required for events), ``shear_stress_wall`` or else
    ``shear_stress_virial`` (optional), ``kinetic_energy`` (optional), ``strain`` (for
    plots and the event table). Rows with repeated or decreasing times are dropped (a
    restart may repeat the frame it started from). Default thresholds of
    :func:`refdem.analysis.stickslip.slip_events` (4 robust spreads of dE/dt, hysteresis).
    """
    with trajectory_context(traj) as opened:
        return _stick_slip(opened, t_start, t_end, threshold_scale)


def _stick_slip(traj: Trajectory, t_start, t_end, threshold_scale) -> StickSlip:
    notes = []
    energy = _observable_or_none(traj, "elastic_energy")
    empty = np.zeros(0)
    if energy is None:
        return StickSlip(empty, empty, None, None, None, None, None, None,
                         ("no elastic_energy observable: no slip events",))
    step, time, e = energy
    keep = np.ones(time.size, dtype=bool)
    if t_start is not None:
        keep &= time >= t_start - 1e-12 * max(1.0, abs(t_start))
    if t_end is not None:
        keep &= time <= t_end + 1e-12 * max(1.0, abs(t_end))
    idx = np.flatnonzero(keep)
    if idx.size:  # strictly increasing times: drop rows not later than every earlier row
        t_sel = time[idx]
        earlier = np.concatenate(([-np.inf], np.maximum.accumulate(t_sel)[:-1]))
        idx = idx[t_sel > earlier]
    t, e = time[idx], e[idx]
    steps = step[idx]

    def series(name):
        obs = _observable_or_none(traj, name)
        if obs is None:
            return None
        s, _, v = obs
        pos = np.searchsorted(s, steps)
        ok = (pos < s.size)
        ok[ok] = s[pos[ok]] == steps[ok]
        if not np.all(ok):
            return None
        out = v[pos].astype(float)
        return out if np.all(np.isfinite(out)) else None

    stress_name, stress = None, None
    for name in STRESS_OBSERVABLES:
        stress = series(name)
        if stress is not None:
            stress_name = name
            break
    # the kinetic energy of the fluctuations (mean shear profile removed) shows the slips;
    # the total one is dominated by the mean flow
    kinetic = series("kinetic_energy_fluct")
    if kinetic is None:
        kinetic = series("kinetic_energy")
    strain = series("strain")
    catalogue = correlation = None
    if t.size < 3:
        notes.append(f"only {t.size} observable rows in the analysed window: no slip events")
    elif not np.all(np.isfinite(e)) or np.ptp(e) == 0:
        notes.append("elastic energy is constant or not finite: no slip events")
    else:
        catalogue = stickslip.slip_events(t, e, shear_stress=stress, kinetic_energy=kinetic,
                                          threshold_scale=threshold_scale)
        if stress is None:
            notes.append("no shear stress observable: no stress-energy correlation")
        elif t.size < 4 or np.ptp(stress) == 0:
            notes.append("too few or constant stress samples: no stress-energy correlation")
        else:
            correlation = stickslip.stress_energy_correlation(t, e, stress)
    return StickSlip(time=t, energy=e, stress=stress, kinetic=kinetic, strain=strain, stress_name=stress_name,
                     catalogue=catalogue, correlation=correlation, notes=tuple(notes))


# ----------------------------------------------------------------------------- size fits
#: nested likelihood-ratio p-value below which the exponential cut-off is taken (the data demand it)
CUTOFF_P = 0.05
#: alternatives of the likelihood-ratio tests reported for every fit
ALTERNATIVES = ("lognormal", "truncated_power_law", "exponential")


@dataclass(frozen=True)
class SizeFit:
    """The fit of one cluster-size distribution (seed clusters or broken-contact cascades).

    The headline is the distribution of the **finite** clusters: where spanning is defined,
    clusters that span the cell are left out (the percolation convention) and their share
    is ``spanning_probability``. ``fit`` is the discrete power law of the finite sizes on
    ``[xmin, xmax]`` (xmin by minimum KS distance); ``model`` is "power_law", or
    "truncated_power_law" when the nested likelihood-ratio test prefers an exponential
    cut-off at ``p < CUTOFF_P`` -- then ``alpha`` is the exponent of
    :math:`s^{-\alpha} e^{-s/s_c}` on the same tail and ``cutoff_size`` is :math:`s_c`.
    Errors: seeds of one frame share clusters and frames are correlated, so a moving block
    bootstrap over frames (``block_length`` frames per block, xmin kept) gives the error of
    the power-law exponent; ``alpha_ci`` is its 95 % percentile interval (power law), or
    alpha +- 1.96 ``alpha_stderr`` (truncated: the inverse-information error times the
    bootstrap's inflation over the independent-sample error). ``fit_all`` fits every
    cluster, spanning ones included.
    """

    fit: powerlaw.PowerLawFit | None
    fit_all: powerlaw.PowerLawFit | None
    model: str | None
    alpha: float | None
    alpha_stderr: float | None
    alpha_ci: tuple | None
    cutoff_size: float | None
    comparisons: dict
    bootstrap: powerlaw.BootstrapResult | None
    n_finite: int
    n_spanning: int | None
    block_length: int | None
    s_max_finite: int | None = None

    @property
    def decades(self) -> float | None:
        """Decades of scaling the window holds: log10(upper / xmin), with upper the cut-off
        size (truncated) or the largest finite cluster (power law)."""
        if self.fit is None or self.s_max_finite is None:
            return None
        upper = min(self.cutoff_size, self.s_max_finite) if self.cutoff_size else self.s_max_finite
        return math.log10(max(upper, self.fit.xmin) / self.fit.xmin)

    def to_json(self, prefix: str = "") -> dict:
        fit, fit_all, boot = self.fit, self.fit_all, self.bootstrap
        n_all = self.n_finite + (self.n_spanning or 0)
        out = {
            "alpha": _num(self.alpha),
            "alpha_stderr": _num(self.alpha_stderr),
            "alpha_ci": [_num(v) for v in self.alpha_ci] if self.alpha_ci else None,
            "xmin": _int(fit.xmin) if fit else None,
            "xmax": _int(fit.xmax) if fit and fit.xmax is not None else None,
            "n_tail": int(fit.n_tail) if fit else None,
            "ks": _num(fit.ks) if fit else None,
            "window": self.model,
            "cutoff_size": _num(self.cutoff_size),
            "decades": _num(self.decades),
            "s_max_finite": self.s_max_finite,
            "alpha_power_law": _num(fit.alpha) if fit else None,
            "alpha_at_bound": bool(fit.alpha >= powerlaw.ALPHA_BOUNDS[1]) if fit else None,
            "p_value": _num(boot.p_value) if boot else None,
            "block_length": self.block_length,
            "finite_samples": int(self.n_finite),
            "spanning_samples": self.n_spanning,
            "spanning_probability": (self.n_spanning / n_all if self.n_spanning is not None and n_all else None),
            "alpha_all": _num(fit_all.alpha) if fit_all else None,
            "alpha_all_stderr": _num(fit_all.alpha_stderr) if fit_all else None,
            "xmin_all": _int(fit_all.xmin) if fit_all else None,
            "ks_all": _num(fit_all.ks) if fit_all else None,
        }
        for name in ALTERNATIVES:
            lr = self.comparisons.get(name)
            short = {"lognormal": "lognormal", "truncated_power_law": "tpl", "exponential": "exponential"}[name]
            out[f"lr_{short}_R"] = _num(lr.normalized_R) if lr else None
            out[f"lr_{short}_p"] = _num(lr.p_value) if lr else None
        return {f"{prefix}{key}": value for key, value in out.items()}


def default_block_length(n_frames: int) -> int:
    """Frames per bootstrap block: about n^(1/3) (consecutive frames are correlated)."""
    return max(1, min(n_frames, int(round(n_frames ** (1.0 / 3.0)))))


def fit_size_distribution(per_frame_sizes, per_frame_spanning, opts: AnalysisOptions, xmax, what: str,
                          notes: list, spanning_known: bool, seed_offset: int = 0) -> SizeFit:
    """:class:`SizeFit` of sizes given frame by frame (lists of arrays), with spanning flags.

    Random numbers (bootstrap sets, block resampling) come from ``opts.seed + seed_offset``.
    """
    frames = [np.asarray(f, dtype=np.int64) for f in per_frame_sizes]
    spans = [np.asarray(f, dtype=bool) for f in per_frame_spanning]
    finite = [f[~sp & (f > 0)] for f, sp in zip(frames, spans)]
    pooled_all = np.concatenate(frames) if frames else np.zeros(0, np.int64)
    pooled = np.concatenate(finite) if finite else np.zeros(0, np.int64)
    n_spanning = int(sum(int(sp.sum()) for sp in spans)) if spanning_known else None
    if not spanning_known:
        notes.append(f"{what}: spanning not known, every cluster is counted as finite")
    fit_all, reason = fit_sizes(pooled_all, opts.min_tail, xmax)
    fit, reason = fit_sizes(pooled, opts.min_tail, xmax)
    if reason:
        notes.append(f"{what} (finite clusters): {reason}")
    empty = SizeFit(fit=None, fit_all=fit_all, model=None, alpha=None, alpha_stderr=None, alpha_ci=None,
                    cutoff_size=None, comparisons={}, bootstrap=None, n_finite=int(pooled.size),
                    n_spanning=n_spanning, block_length=None,
                    s_max_finite=int(pooled.max()) if pooled.size else None)
    if fit is None:
        return empty
    samples = pooled[pooled > 0]
    comparisons = {}
    for name in ALTERNATIVES:
        try:
            comparisons[name] = powerlaw.compare(samples, fit, name)
        except (InputError, ValueError, FloatingPointError) as exc:
            notes.append(f"{what}: no likelihood ratio against {name} ({exc})")
    boot = None
    if opts.bootstrap > 0:
        boot = powerlaw.bootstrap_pvalue(samples, fit, n_sets=opts.bootstrap, seed=opts.seed + seed_offset)
    tpl = comparisons.get("truncated_power_law")
    # the cut-off is taken when it is significant and its exponent is not stuck at a search bound
    truncated = (tpl is not None and tpl.R < 0 and tpl.p_value < CUTOFF_P and tpl.parameters["lambda"] > 0
                 and abs(tpl.parameters["alpha"]) < powerlaw.ALPHA_BOUNDS[1] - 1e-3)
    rng = np.random.default_rng(opts.seed + seed_offset + 1)
    block = default_block_length(len(finite))
    # correlation between seeds and frames: the block bootstrap of the power-law exponent
    # (xmin kept) against the independent-sample error gives the inflation of every error
    boot_se, boot_ci = None, None
    if len(finite) >= 2 and opts.block_bootstrap > 1:
        try:
            res = powerlaw.block_bootstrap_alpha(finite, xmin=fit.xmin, xmax=fit.xmax, min_tail=opts.min_tail,
                                                 n_boot=opts.block_bootstrap, block_length=block, seed=rng)
            boot_se, boot_ci = res.stderr, (res.ci_low, res.ci_high)
        except InputError as exc:
            notes.append(f"{what}: no block bootstrap ({exc})")
    inflation = max(1.0, boot_se / fit.alpha_stderr) if boot_se and fit.alpha_stderr > 0 else 1.0
    if truncated:
        alpha, lam = tpl.parameters["alpha"], tpl.parameters["lambda"]
        cutoff = 1.0 / lam
        se = powerlaw.truncated_power_law_stderr(samples, fit.xmin, fit.xmax, alpha, lam)
        stderr = se * inflation if math.isfinite(se) else None
        ci = (alpha - 1.96 * stderr, alpha + 1.96 * stderr) if stderr is not None else None
        model = "truncated_power_law"
    else:
        alpha, cutoff = fit.alpha, None
        stderr = fit.alpha_stderr * inflation
        ci = boot_ci
        model = "power_law"
    return replace(empty, fit=fit, model=model, alpha=alpha, alpha_stderr=stderr, alpha_ci=ci, cutoff_size=cutoff,
                   comparisons=comparisons, bootstrap=boot, block_length=block)


# ----------------------------------------------------------------------------- combine
def fit_sizes(samples, min_tail: int = 50, xmax=None):
    """(discrete power-law fit or None, reason or None) of positive sizes (zeros dropped)."""
    samples = np.asarray(samples)
    samples = samples[samples > 0]
    if samples.size < min_tail:
        return None, f"{samples.size} samples, fewer than min_tail = {min_tail}: no fit"
    if np.unique(samples).size < 2:
        return None, f"all samples equal {samples[0]}: no fit"
    try:
        return powerlaw.fit(samples, discrete=True, xmax=xmax, min_tail=min_tail), None
    except InputError as exc:
        return None, f"no fit ({exc})"


def _coincidence_or_none(times, slips: StickSlip, opts: AnalysisOptions, what: str, notes: list):
    cat = slips.catalogue
    if cat is None:
        return None
    if len(times) == 0:
        notes.append(f"{what}: no spanning event: no coincidence test")
        return None
    if len(cat) == 0:
        notes.append(f"{what}: no slip event: no coincidence test")
        return None
    t = cat.time
    times = np.asarray(times, dtype=float)
    inside = times[(times >= t[0]) & (times <= t[-1])]
    if inside.size < times.size:
        notes.append(f"{what}: {times.size - inside.size} events outside the observable record left out")
    if inside.size == 0:
        return None
    try:
        return stickslip.coincidence(inside, cat, n_permutations=opts.permutations, seed=opts.seed)
    except InputError as exc:
        notes.append(f"{what}: no coincidence test ({exc})")
        return None


def combine(traj, partials, plan: AnalysisPlan) -> Analysis:
    """Join partial results (from :func:`analyse_frames`) into the final :class:`Analysis`.

    Every frame of ``plan.frames`` must appear exactly once over ``partials``. The
    bootstrap and the permutation test are run here, seeded with ``plan.options.seed``.
    """
    with trajectory_context(traj) as opened:
        return _combine(opened, partials, plan)


def _combine(traj: Trajectory, partials, plan: AnalysisPlan) -> Analysis:
    opts = plan.options
    by_frame = {}
    for part in partials:
        if part.fingerprint != plan.fingerprint():
            raise InputError("a partial result was computed with a different analysis plan")
        for fr in part.frames:
            if fr.frame in by_frame:
                raise InputError(f"frame {fr.frame} appears in more than one partial result")
            by_frame[fr.frame] = fr
    missing = [k for k in plan.frames if k not in by_frame]
    if missing:
        raise InputError(f"{len(missing)} frames of the plan are missing from the partial results "
                         f"(first: {missing[0]})")
    frames = tuple(by_frame[k] for k in plan.frames)
    notes: list = []
    xmax = int(plan.free_ids.size) if opts.bounded else None
    if xmax is not None and xmax < 2:
        xmax = None
    span_known = plan.spanning_mode != "none"
    seed_fit = fit_size_distribution([f.sizes for f in frames], [f.seed_spanning for f in frames], opts, xmax,
                                     "seed sizes", notes, span_known and opts.seed_spanning)
    if seed_fit.fit is not None and opts.bootstrap == 0:
        notes.append("bootstrap = 0: no p-value")
    cascades = [f.cascade for f in frames if f.cascade is not None]
    cascade_fit = fit_size_distribution([c.sizes for c in cascades], [c.spanning for c in cascades], opts, xmax,
                                        "cascade sizes", notes, span_known, seed_offset=7919)
    t_start, t_end = frames[0].time, frames[-1].time
    slips = _stick_slip(traj, t_start, t_end, opts.threshold_scale)
    notes.extend(slips.notes)
    coin = scoin = None
    if plan.spanning_mode == "none":
        notes.append("the box has neither two walls nor a periodic y: spanning is not defined")
    else:
        times = [c.time for c in cascades if c.has_spanning]
        coin = _coincidence_or_none(times, slips, opts, "spanning cascades", notes)
        if opts.seed_spanning:
            seed_times = [f.time for f in frames if f.seed_spanning.any()]
            scoin = _coincidence_or_none(seed_times, slips, opts, "spanning seed clusters", notes)
    return Analysis(plan=plan, frames=frames, seed_fit=seed_fit, cascade_fit=cascade_fit, slips=slips,
                    coincidence=coin, seed_coincidence=scoin, notes=tuple(notes))


def analyse(traj, options: AnalysisOptions | None = None, progress=None) -> Analysis:
    """The whole analysis in one process (see the module docstring)."""
    with trajectory_context(traj) as opened:
        plan = _plan(opened, options)
        part = _analyse_frames(opened, plan.frames, plan, progress)
        return _combine(opened, [part], plan)


# ----------------------------------------------------------------------------- one frame
@dataclass(frozen=True)
class FrameFragile:
    """Fragile-cluster sizes of one frame (``refdem fragile``).

    ids, sizes : (P,) int64 -- every non-wall particle and its cluster size.
    graph : the frame's ContactGraph; fixed : (N,) bool.
    """

    frame: int
    step: int
    time: float
    rule: str
    z_iso: int
    z_iso_source: str
    tolerance: float
    ids: np.ndarray
    sizes: np.ndarray
    graph: network.ContactGraph
    fixed: np.ndarray

    def to_json(self) -> dict:
        free_z = self.graph.degree[self.ids]
        return {"frame": self.frame, "step": self.step, "time": self.time, "rule": self.rule,
                "z_iso": self.z_iso, "z_iso_source": self.z_iso_source, "tolerance": self.tolerance,
                "particles": int(self.ids.size), "contacts": self.graph.n_contacts,
                "mean_coordination": float(free_z.mean()) if free_z.size else 0.0,
                "rattlers": int(np.count_nonzero(free_z < self.z_iso)),
                "mean_size": _mean(self.sizes), "max_size": int(self.sizes.max()) if self.sizes.size else None,
                "largest_seed": int(self.ids[np.argmax(self.sizes)]) if self.sizes.size else None,
                "sizes": [[int(i), int(s)] for i, s in zip(self.ids, self.sizes)]}


def fragile_frame(traj, frame: int, rule: str = cascade.DEFAULT_RULE, z_iso=None,
                  tolerance: float = 0.0) -> FrameFragile:
    """Fragile-cluster size of every non-wall particle of one frame."""
    with trajectory_context(traj) as opened:
        return _fragile_frame(opened, frame, rule, z_iso, tolerance)


def _fragile_frame(traj: Trajectory, frame, rule, z_iso, tolerance) -> FrameFragile:
    if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)):
        raise InputError(f"frame must be an integer, got {frame!r}")
    if not -traj.n_frames <= frame < traj.n_frames:
        raise InputError(f"frame {frame} is out of range: {str(traj.path)!r} has {traj.n_frames} frames")
    frame = int(frame) % traj.n_frames
    opts = AnalysisOptions(rule=rule, z_iso=z_iso, tolerance=tolerance, start=frame, stop=frame + 1,
                           seed_spanning=False)
    plan = _plan(traj, opts)
    fixed = plan.wall != 0
    graph = frame_graph(traj, frame, plan.n_particles, tolerance)
    sizes = cascade.fragile_cluster_sizes(graph, plan.z_iso, fixed=fixed, rule=rule)
    return FrameFragile(frame=frame, step=int(traj.steps[frame]), time=float(traj.times[frame]), rule=rule,
                        z_iso=plan.z_iso, z_iso_source=plan.z_iso_source, tolerance=float(tolerance),
                        ids=plan.free_ids, sizes=sizes[plan.free_ids].astype(np.int64), graph=graph, fixed=fixed)


# ----------------------------------------------------------------------------- -o file
def write_hdf5(analysis: Analysis, path, json_text: str | None = None):
    """Write per-frame sizes, spanning flags and cascades to HDF5 (layout in docs/analysis.md)."""
    import h5py

    from refdem import __version__

    plan, frames = analysis.plan, analysis.frames
    path = Path(path)
    try:
        f = h5py.File(path, "w")
    except OSError as exc:
        raise InputError(f"cannot create {str(path)!r}: {exc}") from None
    with f:
        f.attrs["creator"] = f"refdem {__version__} analysis"
        f.attrs["trajectory"] = plan.path
        f.attrs["rule"] = plan.rule
        f.attrs["z_iso"] = plan.z_iso
        f.attrs["tolerance"] = float(plan.options.tolerance)
        f.attrs["every"] = int(plan.options.every)
        f.attrs["spanning"] = plan.spanning_mode
        if json_text is not None:
            f.create_dataset("json", data=json_text)
        g = f.create_group("frames")
        g.create_dataset("index", data=np.array([fr.frame for fr in frames], np.int64))
        g.create_dataset("step", data=np.array([fr.step for fr in frames], np.int64))
        g.create_dataset("time", data=np.array([fr.time for fr in frames], float))
        g.create_dataset("contacts", data=np.array([fr.n_contacts for fr in frames], np.int64))
        g.create_dataset("mean_coordination", data=np.array([fr.mean_coordination for fr in frames], float))
        g.create_dataset("spanning_closures", data=np.array([fr.spanning_closures for fr in frames], np.int64))
        s = f.create_group("seeds")
        s.create_dataset("id", data=plan.free_ids)
        p = plan.free_ids.size
        s.create_dataset("size", data=np.array([fr.sizes for fr in frames], np.int64).reshape(len(frames), p),
                         compression="gzip", shuffle=True)
        s.create_dataset("spanning", data=np.array([fr.seed_spanning for fr in frames], bool).reshape(len(frames), p),
                         compression="gzip")
        c = f.create_group("cascades")
        cas = [fr.cascade for fr in frames]
        counts = np.array([0 if x is None else x.sizes.size for x in cas], np.int64)
        c.create_dataset("offset", data=np.concatenate(([0], np.cumsum(counts))).astype(np.int64))
        c.create_dataset("next_frame", data=np.array([-1 if x is None else x.next_frame for x in cas], np.int64))
        c.create_dataset("time", data=np.array([math.nan if x is None else x.time for x in cas], float))
        c.create_dataset("n_broken", data=np.array([-1 if x is None else x.n_broken for x in cas], np.int64))
        c.create_dataset("n_contacts", data=np.array([-1 if x is None else x.n_contacts for x in cas], np.int64))
        for name, dtype in (("size", np.int64), ("contacts_lost", np.int64), ("contact_fraction", float),
                            ("spanning", bool)):
            parts = [getattr(x, "sizes" if name == "size" else name) for x in cas if x is not None]
            data = np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)
            c.create_dataset(name, data=data)
        sl = f.create_group("slips")
        cat = analysis.slips.catalogue
        events = list(cat) if cat is not None else []
        for name in ("start_time", "end_time", "energy_drop", "stress_drop", "ke_peak"):
            sl.create_dataset(name, data=np.array([getattr(e, name) for e in events], float))
        sl.create_dataset("censored", data=np.array([e.censored for e in events], bool))
        if analysis.fit is not None:
            fit_g = f.create_group("fit")
            for name in ("alpha", "alpha_stderr", "xmin", "n_tail", "n_total", "ks"):
                fit_g.attrs[name] = getattr(analysis.fit, name)
            fit_g.attrs["samples"] = "finite clusters (spanning ones left out where spanning is defined)"
            fit_g.attrs["window"] = analysis.seed_fit.model
            if analysis.seed_fit.alpha is not None:
                fit_g.attrs["alpha_model"] = analysis.seed_fit.alpha
            if analysis.bootstrap is not None:
                fit_g.attrs["p_value"] = analysis.bootstrap.p_value
                fit_g.attrs["bootstrap_sets"] = analysis.bootstrap.n_sets
