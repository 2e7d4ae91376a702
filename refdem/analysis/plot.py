"""Figures of a trajectory (``refdem plot``): time series, cluster-size PDF, one fragile cluster.

matplotlib is an optional dependency (the ``plot`` extra: ``pip install 'refdem[plot]'``);
it is imported only when a figure is made, with the non-interactive Agg backend. Without
it every function raises :class:`refdem.errors.InputError` (one line on the command line).

* :func:`plot_series` -- shear stress, elastic energy and kinetic energy against strain
  (or time when the file has no strain), slip events shaded.
* :func:`plot_clusters` -- log-binned PDF of the finite fragile-cluster sizes with the
  fitted law over its window and the spanning clusters as a separate marker, several
  trajectories overlaid (legend: Savage number from the ``savage_number`` observable).
* :func:`plot_study` -- the figures of ``refdem study``: the paper's figure 2 (the cell
  that shows stick-slip best), its figure 3 (two Sa a decade apart) and the exponent map.
* :func:`plot_fragile` -- the packing, disks to scale, one fragile cluster highlighted
  (default: the largest of the frame), wall particles in grey.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from refdem.analysis import frames as analysis, cascade
from refdem.errors import InputError

__all__ = ["plot_series", "plot_clusters", "plot_fragile", "log_binned_pdf", "require_matplotlib", "draw_size_pdf",
           "plot_study"]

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


def draw_size_pdf(ax, per_frame_sizes, per_frame_spanning, size_fit, colour, label, n_particles=None):
    """Draw one cluster-size distribution on ``ax``: the log-binned PDF of the finite
    clusters (open circles), the fitted law over its window (line), and the spanning
    clusters as a separate marker (filled triangles: their log-binned mass per integer,
    normalised over all clusters, so that the two series add up to P(s) of all seeds)."""
    sizes = np.concatenate([np.asarray(f) for f in per_frame_sizes]) if per_frame_sizes else np.zeros(0, int)
    spans = (np.concatenate([np.asarray(f, bool) for f in per_frame_spanning]) if per_frame_spanning
             else np.zeros(0, bool))
    finite, spanning = sizes[~spans], sizes[spans]
    centres, pdf, _ = log_binned_pdf(finite)
    ax.loglog(centres, pdf, "o", ms=4.5, color=colour, mfc="none", label=f"{label}: finite ({finite.size})")
    if spanning.size:
        c_span, pdf_span, _ = log_binned_pdf(spanning, bins_per_decade=4)
        share = spanning.size / sizes.size
        ax.loglog(c_span, pdf_span * share, "^", ms=6, color=colour,
                  label=f"{label}: spanning, P = {share:.2f}")
    fit = size_fit.fit if size_fit is not None else None
    if fit is not None and size_fit.alpha is not None:
        top = max(int(finite.max()) if finite.size else fit.xmin + 1, int(fit.xmin) + 1)
        s = np.unique(np.round(np.geomspace(fit.xmin, top, 60)))
        tail_share = fit.n_tail / max(finite.size, 1)
        if size_fit.model == "truncated_power_law":
            from refdem.analysis import powerlaw

            model = powerlaw.truncated_power_law_pdf(s, size_fit.alpha, 1.0 / size_fit.cutoff_size, fit.xmin, fit.xmax)
            text = rf"$\alpha = {size_fit.alpha:.2f}$, $s_c = {size_fit.cutoff_size:.3g}$"
        else:
            model = fit.pdf(s)
            text = rf"$\alpha = {size_fit.alpha:.2f} \pm {size_fit.alpha_stderr:.2f}$"
        ax.loglog(s, tail_share * model, "-", color=colour, lw=1.2, label=rf"fit {text}, $s \geq {int(fit.xmin)}$")


def plot_clusters(trajectories, path, rule: str = cascade.DEFAULT_RULE, z_iso=None, tolerance: float = 0.0,
                  every: int = 1, start: int | None = None):
    """PDF of the fragile-cluster sizes, one series per trajectory: finite clusters with the
    fitted law (the headline fit of ``refdem analyze``), spanning clusters as a separate marker."""
    plt = require_matplotlib()
    if isinstance(trajectories, (str, Path)):
        trajectories = [trajectories]
    fig, ax = plt.subplots(figsize=(5.6, 4.4), dpi=100)
    for k, name in enumerate(trajectories):
        colour = _SERIES_COLOURS[k % len(_SERIES_COLOURS)]
        with analysis.trajectory_context(name) as tr:
            opts = analysis.AnalysisOptions(rule=rule, z_iso=z_iso, tolerance=tolerance, every=every, start=start,
                                            bootstrap=0)
            plan = analysis.plan_analysis(tr, opts)
            part = analysis.analyse_frames(tr, plan.frames, plan)
            label = _savage_label(tr) or Path(str(tr.path)).name
        sizes = [f.sizes for f in part.frames]
        spans = [f.seed_spanning for f in part.frames]
        size_fit = analysis.fit_size_distribution(sizes, spans, opts, int(plan.free_ids.size), "seed sizes", [],
                                                  plan.spanning_mode != "none")
        draw_size_pdf(ax, sizes, spans, size_fit, colour, f"{label} ({len(plan.frames)} frames)")
    ax.set_xlabel("fragile-cluster size s (particles)")
    ax.set_ylabel("P(s)")
    ax.set_title(f"fragile clusters, rule {rule!r}, z_iso {plan.z_iso}", fontsize=10)
    ax.legend(fontsize=7, frameon=False, loc="lower left")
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


# ----------------------------------------------------------------------------- study
def fig2_score(row: dict) -> float:
    """How well a study cell shows the paper's figure 2: stress-energy r x the fraction of stick
    time with rising E x min(1, slips / 5) (0 when anything is missing)."""
    parts = [row.get("stress_energy_r"), row.get("stick_energy_rising"), row.get("slip_events")]
    if any(p is None for p in parts) or row.get("status") != "complete":
        return 0.0
    r, rising, slips = parts
    return max(0.0, r) * rising * min(1.0, slips / 5.0)


def _study_sizes(path):
    import h5py

    with h5py.File(path, "r") as f:
        return list(f["seeds/size"][()]), list(f["seeds/spanning"][()])


def plot_study(rows: list, root, rule: str | None = None, summary: dict | None = None) -> list:
    """``DIR/fig2.png`` (stick-slip series of the best cell), ``DIR/fig3.png`` (finite cluster
    PDFs of two Sa a decade apart), ``DIR/map.png`` (alpha against Sa for every rule). Returns paths."""
    plt = require_matplotlib()
    root = Path(root)
    written = []
    scored = sorted(rows, key=fig2_score, reverse=True)
    if scored and fig2_score(scored[0]) > 0:
        best = scored[0]
        folder = root / "runs" / best["name"]
        # the series starts where the analyses did (after the start-up strain)
        first = next(iter(sorted(folder.glob("analysis-*.json"))), None)
        start = None if first is None else json.loads(first.read_text(encoding="utf-8")).get("first_frame")
        written.append(plot_series(folder / "traj.h5", root / "fig2.png", start=start))
    rules = sorted({r for row in rows for r in row.get("rules", {})})
    pairs = (summary or {}).get("rate_independence", [])
    choice = rule or ("stable" if "stable" in rules else (rules[0] if rules else None))
    candidates = [p for p in pairs if p["rule"] == choice and "ks_distance" in p]
    if candidates:
        by_name = {row["name"]: row for row in rows}
        pair = max(candidates, key=lambda p: min(by_name[p["fast"]]["rules"][choice]["finite_samples"] or 0,
                                                 by_name[p["slow"]]["rules"][choice]["finite_samples"] or 0))
        fig, ax = plt.subplots(figsize=(5.8, 4.6), dpi=100)
        for k, name in enumerate((pair["fast"], pair["slow"])):
            sizes, spans = _study_sizes(root / "runs" / name / f"analysis-{choice}.h5")
            opts = analysis.AnalysisOptions(bootstrap=0, block_bootstrap=0)
            size_fit = analysis.fit_size_distribution(sizes, spans, opts, by_name[name]["n"], "seed sizes", [], True)
            sa = by_name[name]["savage_number"]
            exponent = int(math.floor(math.log10(sa)))
            draw_size_pdf(ax, sizes, spans, size_fit, _SERIES_COLOURS[k],
                          rf"Sa $= {sa / 10**exponent:.2g}\times10^{{{exponent}}}$")
        s = np.geomspace(1, 300, 20)
        ax.loglog(s, 0.3 * s ** -2.1, ":", color="#555555", lw=1, label=r"$s^{-2.1}$ (the paper)")
        ax.set_xlabel("fragile-cluster size s (particles)")
        ax.set_ylabel("P(s)")
        ax.set_title(f"{pair['fast']} vs {pair['slow'].split('-')[1]}, rule {choice!r}\n"
                     f"frame-permutation KS p = {pair['p_frames']:.3g}", fontsize=8.5)
        ax.legend(fontsize=6.5, frameon=False, loc="lower left")
        fig.tight_layout()
        written.append(_save(fig, root / "fig3.png", plt))
    if rules:
        fig, axes = plt.subplots(2, len(rules), figsize=(3.4 * len(rules), 5.6), dpi=100, squeeze=False,
                                 sharex=True)
        series = sorted({(row["n"], row["stiffness"], row["friction"]) for row in rows})
        markers = "osD^v<>ph*"
        for col, r in enumerate(rules):
            for row_k, prefix in enumerate(("", "cascade_")):
                ax = axes[row_k, col]
                for k, key in enumerate(series):
                    pts = [row for row in rows if (row["n"], row["stiffness"], row["friction"]) == key
                           and row.get("rules", {}).get(r, {}).get(prefix + "alpha") is not None]
                    if not pts:
                        continue
                    x = np.array([p["savage_number"] for p in pts])
                    y = np.array([p["rules"][r][prefix + "alpha"] for p in pts])
                    ci = [p["rules"][r].get(prefix + "alpha_ci") for p in pts]
                    lo = np.array([y[i] - c[0] if c else 0.0 for i, c in enumerate(ci)])
                    hi = np.array([c[1] - y[i] if c else 0.0 for i, c in enumerate(ci)])
                    open_ = [p["rules"][r].get(prefix + "window") == "truncated_power_law" for p in pts]
                    colour = _SERIES_COLOURS[k % len(_SERIES_COLOURS)]
                    order = np.argsort(x)
                    ax.errorbar(x[order], y[order], yerr=[np.clip(lo[order], 0, None), np.clip(hi[order], 0, None)],
                                fmt="-", color=colour, lw=0.8, capsize=2,
                                label=f"N {key[0]}, kn/P {key[1]:g}, mu {key[2]:g}")
                    for xi, yi, op in zip(x, y, open_):
                        ax.plot(xi, yi, markers[k % len(markers)], color=colour, mfc="white" if op else colour, ms=5)
                ax.axhline(2.1, color="#555555", ls=":", lw=1)
                ax.set_xscale("log")
                ax.set_title(f"{'seed clusters' if not prefix else 'broken-contact cascades'}, rule {r!r}",
                             fontsize=8.5)
                ax.tick_params(labelsize=7.5)
                if col == 0:
                    ax.set_ylabel(r"finite-cluster $\alpha$", fontsize=8.5)
                if row_k == 1:
                    ax.set_xlabel("Savage number Sa", fontsize=8.5)
        axes[0, 0].legend(fontsize=6, frameon=False)
        fig.suptitle("exponent map (dotted: the paper's 2.1; open marker: truncated power law)", fontsize=9)
        fig.tight_layout()
        written.append(_save(fig, root / "map.png", plt))
    return written
