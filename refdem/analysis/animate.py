"""A video of a trajectory (``refdem animate TRAJ.h5 -o movie.mp4|gif``; docs/tutorial.md).

Each frame shows the disks coloured by one field, the contact network as lines between
centres, and below a time series of the shear stress and the elastic energy with a cursor
at the frame's time. Fields (``color``):

* ``z``: the contact number of each disk (wall contacts included); walls grey;
* ``fragile``: the fragile cluster of ``seed`` (by default the seed with the largest
  cluster of each frame, :func:`refdem.analysis.cascade.fragile_cluster`) in red;
* ``cascade``: the particles made unstable by the contacts broken since the previous
  shown frame (:func:`refdem.analysis.cascade.cascade_from_broken`), the broken contacts in red;
* ``speed``: the speed :math:`|\\mathbf v|` of each disk.

At most ``max_frames`` frames are shown, evenly subsampled. MP4 needs an ffmpeg: the one of
the ``imageio-ffmpeg`` package (``pip install 'refdem[video]'``) or one on PATH; without one
an ``.mp4`` request writes an animated GIF beside it (Pillow, which matplotlib needs anyway)
and says so. A progress bar is drawn on stderr while encoding.
"""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np

from refdem.errors import InputError

__all__ = ["animate", "ffmpeg_path", "subsample"]

COLORS = ("z", "fragile", "cascade", "speed")


def ffmpeg_path():
    """An ffmpeg executable: imageio-ffmpeg's, else one on PATH, else None."""
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg")


def subsample(n_frames: int, max_frames: int) -> np.ndarray:
    """Indices of at most ``max_frames`` frames spread evenly over ``n_frames`` (first and last kept)."""
    if max_frames < 1:
        raise InputError(f"--frames must be >= 1, got {max_frames}")
    if n_frames <= max_frames:
        return np.arange(n_frames)
    return np.unique(np.round(np.linspace(0, n_frames - 1, max_frames)).astype(int))


def _series(traj):
    names = set(traj.observable_names())
    stress = next((n for n in ("shear_stress_wall", "shear_stress_virial") if n in names), None)
    out = []
    for name in (stress, "elastic_energy"):
        if name is None or name not in names:
            continue
        _, t, v = traj.observable(name)
        v = np.asarray(v, dtype=float)
        if np.any(np.isfinite(v)):
            out.append((name, np.asarray(t), v))
    return out


def _frame_bar():
    from refdem.io.progress import ProgressBar

    class FrameBar(ProgressBar):
        """The progress bar in frames (not particle-steps)."""

        def _draw(self, done, elapsed, end):
            fraction = done / self.total
            bar = "#" * int(30 * fraction) + "-" * (30 - int(30 * fraction))
            self.stream.write(f"{self.label} [{bar}] {done}/{self.total} frames, {elapsed:.1f} s{end}")
            self.stream.flush()

    return FrameBar


def animate(trajectory, output, color="z", seed=None, max_frames=120, fps=12, dpi=80, progress=True) -> str:
    """Write the video; returns a summary line (the file written may be a GIF fallback)."""
    from . import frames as analysis, cascade, network
    from refdem.analysis.xyz import _separation
    from refdem.io.h5md import Trajectory
    from .plot import require_matplotlib
    _FrameBar = _frame_bar()

    if color not in COLORS:
        raise InputError(f"--color must be one of {', '.join(COLORS)}, got {color!r}")
    if fps < 1:
        raise InputError(f"--fps must be >= 1, got {fps}")
    output = Path(output)
    suffix = output.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise InputError(f"-o {str(output)!r}: the video must end in .mp4 or .gif")
    plt = require_matplotlib()
    from matplotlib import animation
    from matplotlib.collections import EllipseCollection, LineCollection

    note = ""
    encoder = None
    if suffix == ".mp4":
        encoder = ffmpeg_path()
        if encoder is None:
            output = output.with_suffix(".gif")
            note = " (no ffmpeg: pip install 'refdem[video]' for MP4; wrote an animated GIF instead)"
            warnings.warn(f"no ffmpeg found (pip install 'refdem[video]'); writing {output} instead", stacklevel=2)
    with Trajectory(trajectory) as traj:
        if traj.n_frames == 0:
            raise InputError(f"{trajectory!r} has no frames")
        frames = subsample(traj.n_frames, max_frames)
        plan = analysis.plan_analysis(traj, analysis.AnalysisOptions(start=0, seed_spanning=False))
        wall = plan.wall
        fixed = wall != 0
        n = plan.n_particles
        if seed is not None and not (0 <= seed < n) or (seed is not None and fixed[seed]):
            raise InputError(f"--seed {seed} must be the id of a free particle (0..{n - 1})")
        radius = 0.5 * traj.particle_array("diameter")
        lx, ly = traj.box_size
        series = _series(traj)
        # the region the disks occupy over the shown frames (a walled box is taller than its packing)
        y_lo = min(float((traj.position(int(k))[:, 1] - radius).min()) for k in frames)
        y_hi = max(float((traj.position(int(k))[:, 1] + radius).max()) for k in frames)
        y_lo, y_hi = (0.0, ly) if all(traj.periodic) else (y_lo - 0.5, y_hi + 0.5)
        fig = plt.figure(figsize=(6.4, min(9.0, 6.4 * (y_hi - y_lo) / lx + 2.2)), dpi=dpi)
        ax = fig.add_axes((0.03, 0.3, 0.94, 0.64))
        ax.set_xlim(0, lx)
        ax.set_ylim(y_lo, y_hi)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        x0 = traj.position(int(frames[0]))
        disks = EllipseCollection(2 * radius, 2 * radius, np.zeros(n), units="xy", offsets=x0,
                                  offset_transform=ax.transData, edgecolors="k", linewidths=0.2)
        ax.add_collection(disks)
        lines = LineCollection([], colors="k", linewidths=0.6)
        ax.add_collection(lines)
        title = ax.set_title("", fontsize=8)
        sax = fig.add_axes((0.1, 0.06, 0.85, 0.18))
        cursor = None
        if series:
            for k, (name, t, v) in enumerate(series):
                scale = np.nanmax(np.abs(v)) or 1.0
                sax.plot(t, v / scale, lw=0.8, label=f"{name} / {scale:.3g}", color=f"C{k}")
            sax.legend(fontsize=7, loc="upper right")
            cursor = sax.axvline(float(traj.times[int(frames[0])]), color="r", lw=1.0)
        sax.set_xlabel("time")
        cmap = plt.get_cmap("viridis")
        previous = None
        bar = _FrameBar(len(frames), 1, label=f"animate {output.name}", delay=0.0 if progress else 1e9)

        def colours(k):
            nonlocal previous
            c = traj.contacts(k)
            graph = network.contact_graph(n, c["i"], c["j"])
            rgba = np.zeros((n, 4))
            label = color
            broken = None
            if color == "z":
                z = np.asarray(graph.degree, dtype=float)
                rgba[:] = cmap(np.clip(z / 6.0, 0, 1))
                label = "contact number z (0..6)"
            elif color == "speed":
                speed = np.hypot(*traj.velocity(k).T)
                rgba[:] = plt.get_cmap("magma")(speed / (speed[~fixed].max() or 1.0))
                label = f"speed (max {speed[~fixed].max():.3g})"
            elif color == "fragile":
                if seed is None:
                    sizes = cascade.fragile_cluster_sizes(graph, plan.z_iso, fixed=fixed)
                    s = int(np.argmax(np.where(fixed, -1, sizes)))
                else:
                    s = seed
                members = cascade.fragile_cluster(graph, s, plan.z_iso, fixed=fixed)
                rgba[:] = (0.85, 0.85, 0.9, 1.0)
                rgba[members] = (0.85, 0.1, 0.1, 1.0)
                rgba[s] = (0.1, 0.1, 0.1, 1.0)
                label = f"fragile cluster of {s}: {members.size} disks"
            else:  # cascade of the contacts broken since the previous shown frame
                rgba[:] = (0.85, 0.85, 0.9, 1.0)
                label = "cascade (first frame: none)"
                if previous is not None:
                    pk, pc, pgraph = previous
                    bi, bj = network.broken_contacts(pc["i"], pc["j"], c["i"], c["j"])
                    if bi.size:
                        result = cascade.cascade_from_broken(pgraph, bi, bj, plan.z_iso, fixed=fixed)
                        rgba[result.unstable] = (0.9, 0.5, 0.0, 1.0)
                        broken = (bi, bj)
                        label = f"cascade: {bi.size} broken contacts, {result.unstable.size} unstable disks"
                    else:
                        label = "cascade: no contact broken"
                previous = (k, c, graph)
            rgba[fixed] = (0.5, 0.5, 0.5, 1.0)
            return rgba, c, label, broken

        def draw(index):
            k = int(frames[index])
            x = traj.position(k)
            rgba, c, label, broken = colours(k)
            disks.set_offsets(x)
            disks.set_facecolors(rgba)
            d = _separation(x, c["i"], c["j"], (lx, ly), traj.periodic)
            segments = np.stack([x[c["i"]], x[c["i"]] + d], axis=1)
            line_colours = np.tile((0.0, 0.0, 0.0, 0.8), (len(segments), 1))
            if broken is not None:
                pos_prev = traj.position(k)
                db = _separation(pos_prev, broken[0], broken[1], (lx, ly), traj.periodic)
                extra = np.stack([pos_prev[broken[0]], pos_prev[broken[0]] + db], axis=1)
                segments = np.concatenate([segments, extra])
                line_colours = np.concatenate([line_colours, np.tile((0.9, 0.0, 0.0, 1.0), (len(extra), 1))])
            lines.set_segments(segments)
            lines.set_color(line_colours)
            title.set_text(f"{Path(str(trajectory)).name}  frame {k}  t = {traj.times[k]:.4g}   {label}")
            if cursor is not None:
                cursor.set_xdata([traj.times[k], traj.times[k]])
            return disks, lines, title

        anim = animation.FuncAnimation(fig, draw, frames=len(frames), blit=False, repeat=False)
        if output.suffix.lower() == ".mp4":
            plt.rcParams["animation.ffmpeg_path"] = encoder
            writer = animation.FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
        else:
            writer = animation.PillowWriter(fps=fps)
        try:
            anim.save(str(output), writer=writer, dpi=dpi,
                      progress_callback=(lambda i, total: bar(i + 1, total)) if progress else None)
        except (OSError, ValueError, RuntimeError) as exc:
            raise InputError(f"cannot write {str(output)!r}: {exc}") from None
        finally:
            plt.close(fig)
    return f"{trajectory} -> {output}: {len(frames)} frames at {fps} fps, colour {color}{note}"
