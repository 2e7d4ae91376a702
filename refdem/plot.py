"""Figures of a trajectory (``refdem plot``): time series, cluster-size PDF, one fragile cluster.

matplotlib is an optional dependency (the ``plot`` extra: ``pip install 'refdem[plot]'``);
it is imported only when a figure is made, with the non-interactive Agg backend. Without
it every function raises :class:`refdem.errors.InputError` (one line on the command line).

* :func:`plot_series` -- shear stress, elastic energy and kinetic energy against strain
  (or time when the file has no strain), slip events shaded.
* :func:`plot_clusters` -- log-binned PDF of the pooled fragile-cluster sizes with the
  fitted discrete power law, several trajectories overlaid (legend: Savage number from
  the ``savage_number`` observable when present).
* :func:`plot_fragile` -- the packing, disks to scale, one fragile cluster highlighted
  (default: the largest of the frame), wall particles in grey.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from refdem import analysis, cascade
from refdem.errors import InputError

__all__ = ["plot_series", "plot_clusters", "plot_fragile", "log_binned_pdf", "require_matplotlib"]

#: colours (colour-blind safe: Okabe-Ito)
_STRESS, _ENERGY, _KINETIC, _SLIP = "#0072B2", "#D55E00", "#009E73", "#E69F00"
_SERIES_COLOURS = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#56B4E9", "#E69F00", "#000000")


def require_matplotlib():
    """``matplotlib.pyplot`` with the Agg backend, or an InputError naming the extra to install."""
    try:
        import matplotlib
    except ImportError:
        raise InputError("plots need matplotlib, which is not installed: pip install 'refdem[plot]'") from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path, plt, palette: bool = False):
    """Write the figure; ``palette``: a PNG with at most 256 colours (a third of the bytes for packings)."""
    path = Path(path)
    png = path.suffix.lower() == ".png"
    try:
        if palette and png:
            import io

            from PIL import Image

            buffer = io.BytesIO()
            fig.savefig(buffer, dpi=fig.dpi, format="png")
            buffer.seek(0)
            with Image.open(buffer) as image:
                image.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)
        else:
            fig.savefig(path, dpi=fig.dpi, **({"pil_kwargs": {"optimize": True}} if png else {}))
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot write {str(path)!r}: {exc}") from None
    finally:
        plt.close(fig)
    return path


# ----------------------------------------------------------------------------- series
def plot_series(traj, path, start: int | None = None, threshold_scale: float = 4.0):
    """Stress, elastic and kinetic energy vs strain (or time), slip events shaded. Returns the path."""
    plt = require_matplotlib()
    with analysis.trajectory_context(traj) as tr:
        if tr.n_frames == 0:
            raise InputError(f"{str(tr.path)!r} has no complete frame")
        if start is None:
            start, _ = analysis.shear_start_frame(tr)
        elif not 0 <= start < tr.n_frames:
            raise InputError(f"start frame {start} is out of range: {str(tr.path)!r} has {tr.n_frames} frames")
        t0, t1 = float(tr.times[start]), float(tr.times[-1])
        slips = analysis.stick_slip(tr, t0, t1, threshold_scale=threshold_scale)
        name = Path(str(tr.path)).name
    if slips.time.size < 2:
        raise InputError(f"{name}: fewer than 2 observable rows from frame {start}: nothing to plot")
    use_strain = slips.strain is not None and np.ptp(slips.strain) > 0
    x = slips.strain if use_strain else slips.time
    panels = [(slips.stress, f"shear stress\n({slips.stress_name})" if slips.stress_name else "", _STRESS),
              (slips.energy, r"elastic energy $\sum\delta^2$", _ENERGY),
              (slips.kinetic, "kinetic energy\n(fluctuations)", _KINETIC)]
    panels = [p for p in panels if p[0] is not None]
    fig, axes = plt.subplots(len(panels), 1, sharex=True, figsize=(6.4, 1.7 * len(panels) + 0.9), dpi=100,
                             squeeze=False)
    axes = axes[:, 0]
    cat = slips.catalogue
    for ax, (y, label, colour) in zip(axes, panels):
        ax.plot(x, y, color=colour, lw=0.9)
        ax.set_ylabel(label, fontsize=9)
        ax.tick_params(labelsize=8)
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4))
        ax.yaxis.get_offset_text().set_fontsize(8)
        if cat is not None:
            for ev in cat:
                ax.axvspan(x[ev.start_index], x[ev.end_index], color=_SLIP, alpha=0.3, lw=0)
    axes[-1].set_xlabel("shear strain" if use_strain else "time", fontsize=9)
    n_ev = len(cat) if cat is not None else 0
    stick = f", stick fraction {cat.stick_fraction:.2f}" if cat is not None else ""
    fig.suptitle(f"{name}: {n_ev} slip event{'s' if n_ev != 1 else ''} shaded{stick}", fontsize=10)
    fig.tight_layout()
    return _save(fig, path, plt)


# ----------------------------------------------------------------------------- clusters
def log_binned_pdf(sizes, bins_per_decade: int = 8):
    """(centres, pdf, counts) of integer sizes in logarithmic bins, normalised per integer.

    Bin edges are integers (geometric, deduplicated); ``pdf = counts / (n * integers in
    the bin)`` so it estimates P(s) directly; centres are geometric means of the integer
    ranges. Empty bins are dropped.
    """
    s = np.asarray(sizes)
    s = s[s > 0]
    if s.size == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0, np.int64)
    top = int(s.max())
    n_bins = max(1, int(math.ceil(bins_per_decade * math.log10(top + 1))))
    edges = np.unique(np.floor(np.geomspace(1, top + 1, n_bins + 1)).astype(np.int64))
    if edges[-1] <= top:
        edges = np.append(edges, top + 1)
    counts, _ = np.histogram(s, bins=edges)
    width = np.diff(edges)
    pdf = counts / (s.size * width)
    centres = np.sqrt(edges[:-1] * (edges[1:] - 1).clip(min=edges[:-1]))
    keep = counts > 0
    return centres[keep], pdf[keep], counts[keep]


def _savage_label(traj) -> str | None:
    if "savage_number" not in traj.file["observables"]:
        return None
    _, _, value = traj.observable("savage_number")
    value = np.asarray(value, dtype=float)
    value = value[np.isfinite(value) & (value > 0)]
    if value.size == 0:
        return None
    sa = float(np.median(value))
    exponent = int(math.floor(math.log10(sa)))
    mantissa = sa / 10**exponent
    return rf"Sa $= {mantissa:.2f}\times10^{{{exponent}}}$"


def plot_clusters(trajectories, path, rule: str = cascade.DEFAULT_RULE, z_iso=None, tolerance: float = 0.0,
                  every: int = 1, start: int | None = None):
    """Log-binned PDF of fragile-cluster sizes with the fitted power law, one series per trajectory."""
    plt = require_matplotlib()
    if isinstance(trajectories, (str, Path)):
        trajectories = [trajectories]
    fig, ax = plt.subplots(figsize=(5.6, 4.4), dpi=100)
    for k, name in enumerate(trajectories):
        colour = _SERIES_COLOURS[k % len(_SERIES_COLOURS)]
        with analysis.trajectory_context(name) as tr:
            opts = analysis.AnalysisOptions(rule=rule, z_iso=z_iso, tolerance=tolerance, every=every, start=start,
                                            bootstrap=0, seed_spanning=False)
            plan = analysis.plan_analysis(tr, opts)
            part = analysis.analyse_frames(tr, plan.frames, plan)
            sizes = np.concatenate([f.sizes for f in part.frames])
            fit, _ = analysis.fit_sizes(sizes, min_tail=opts.min_tail, xmax=int(plan.free_ids.size))
            label = _savage_label(tr) or Path(str(tr.path)).name
        centres, pdf, _ = log_binned_pdf(sizes)
        ax.loglog(centres, pdf, "o", ms=4.5, color=colour, mfc="none",
                  label=f"{label} ({len(plan.frames)} frames, {sizes.size} seeds)")
        if fit is not None:
            s = np.unique(np.round(np.geomspace(fit.xmin, max(sizes.max(), fit.xmin + 1), 60)))
            tail_share = fit.n_tail / sizes.size
            ax.loglog(s, tail_share * fit.pdf(s), "-", color=colour, lw=1.2,
                      label=rf"fit $\alpha = {fit.alpha:.2f} \pm {fit.alpha_stderr:.2f}$, $s \geq {int(fit.xmin)}$")
    ax.set_xlabel("fragile-cluster size s (particles)")
    ax.set_ylabel("P(s)")
    ax.set_title(f"fragile clusters, rule {rule!r}, z_iso {plan.z_iso}", fontsize=10)
    ax.legend(fontsize=7.5, frameon=False, loc="lower left")
    fig.tight_layout()
    return _save(fig, path, plt)


# ----------------------------------------------------------------------------- fragile
def plot_fragile(traj, path, frame: int | None = None, seed: int | None = None,
                 rule: str = cascade.DEFAULT_RULE, z_iso=None, tolerance: float = 0.0):
    """The packing of one frame (disks to scale) with one fragile cluster highlighted."""
    plt = require_matplotlib()
    from matplotlib.collections import EllipseCollection, LineCollection

    with analysis.trajectory_context(traj) as tr:
        k = tr.n_frames - 1 if frame is None else frame
        ff = analysis.fragile_frame(tr, k, rule=rule, z_iso=z_iso, tolerance=tolerance)
        position = np.asarray(tr.position(ff.frame), dtype=float)
        box = tuple(float(v) for v in analysis.frame_box(tr, ff.frame, tr.box_size))
        periodic = tr.periodic
        wall = np.asarray(tr.particle_array("wall"))
        diameter = np.asarray(tr.particle_array("diameter"), dtype=float)
        name = Path(str(tr.path)).name
        plan_mode = analysis.spanning_mode_of(wall, periodic)
    n = wall.size
    if seed is None:
        if ff.sizes.size == 0:
            raise InputError(f"{name}: frame {ff.frame} has no free particle")
        seed = int(ff.ids[np.argmax(ff.sizes)])
    if not 0 <= seed < n:
        raise InputError(f"seed {seed} is out of range: particle ids are 0..{n - 1}")
    if wall[seed] != 0:
        raise InputError(f"seed {seed} is a wall particle: its fragile cluster is empty")
    members = cascade.fragile_cluster(ff.graph, seed, ff.z_iso, fixed=ff.fixed, rule=rule)
    spans = None
    if plan_mode == "walls":
        spans = bool(cascade.spanning(members, ff.graph, wall_label=wall))
    elif plan_mode == "wrap-y":
        spans = bool(cascade.spanning(members, ff.graph, positions=position, box=box))
    lx, ly = box
    x = position.copy()
    if periodic[0]:
        x[:, 0] = np.mod(x[:, 0], lx)
    if periodic[1]:
        x[:, 1] = np.mod(x[:, 1], ly)
    # periodic images of the disks that cross an edge, so the picture tiles
    rows, shifts = [np.arange(n)], [np.zeros((n, 2))]
    r = 0.5 * diameter
    for axis, (length, per) in enumerate(zip(box, periodic)):
        if not per:
            continue
        for sign in (-1.0, 1.0):
            near = (x[:, axis] - r < 0) if sign > 0 else (x[:, axis] + r > length)
            shift = np.zeros((int(near.sum()), 2))
            shift[:, axis] = sign * length
            rows.append(np.flatnonzero(near))
            shifts.append(shift)
    rows = np.concatenate(rows)
    xy = x[rows] + np.concatenate(shifts)
    in_cluster = np.zeros(n, dtype=bool)
    in_cluster[members] = True
    colours = np.where(wall[rows] != 0, "#7f7f7f", np.where(in_cluster[rows], "#D55E00", "#d9e6f2"))
    colours = np.where(rows == seed, "#7a2200", colours)
    y_lo, y_hi = (0.0, ly) if periodic[1] else (float((x[:, 1] - r).min()), float((x[:, 1] + r).max()))
    height = y_hi - y_lo
    width_in = 6.4
    fig_h = min(9.0, max(2.5, width_in * height / lx + 0.9))
    fig, ax = plt.subplots(figsize=(width_in, fig_h), dpi=100)
    ax.add_collection(EllipseCollection(diameter[rows], diameter[rows], np.zeros(rows.size), units="xy",
                                        offsets=xy, offset_transform=ax.transData, facecolors=colours,
                                        edgecolors="#404040", linewidths=0.3))
    # contacts between cluster members (minimum image, drawn from the first particle)
    gi, gj = ff.graph.i, ff.graph.j
    both = in_cluster[gi] & in_cluster[gj]
    gi, gj = gi[both], gj[both]
    d = x[gj] - x[gi]
    for axis, (length, per) in enumerate(zip(box, periodic)):
        if per:
            d[:, axis] -= length * np.round(d[:, axis] / length)
    # a Lees-Edwards pair across y has an x offset the file does not give: not drawn
    short = np.hypot(d[:, 0], d[:, 1]) <= 1.05 * (r[gi] + r[gj])
    seg = np.stack([x[gi[short]], x[gi[short]] + d[short]], axis=1)
    ax.add_collection(LineCollection(seg, colors="#3b1000", linewidths=0.6))
    ax.set_xlim(0, lx)
    ax.set_ylim(y_lo, y_hi)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=8)
    span_text = "" if spans is None else (", spanning" if spans else ", not spanning")
    ax.set_title(f"{name} frame {ff.frame}: fragile cluster of particle {seed} ({members.size} particle{'' if members.size == 1 else 's'}{span_text})\n"
                 f"rule {rule!r}, z_iso {ff.z_iso}; walls grey, seed dark, contacts in the cluster drawn",
                 fontsize=8.5)
    fig.tight_layout()
    return _save(fig, path, plt, palette=True)
