r"""Trajectories for OVITO and other viewers: extended XYZ or a LAMMPS dump, with the contact
network as a LAMMPS ``dump local`` file of bonds (``refdem export xyz | ovito``; docs/interop.md).

Per particle, every frame: position, radius, velocity, angular velocity, ``coordination``
(contact number z, wall contacts included), ``fragile`` (1 for members of the fragile cluster
of the seed: ``seed`` or, by default, the seed with the largest cluster of that frame),
``wall`` (0 free, 1 bottom, 2 top) and the particle stress ``stress_xx, stress_yy,
stress_xy`` (compression positive): each contact's Love-Weber term
:math:`\mathbf F_j\otimes\mathbf d` shared between its two particles in proportion to their
lever arms :math:`a_i/r`, :math:`a_j/r`, divided by the disk area :math:`\pi R^2` (so that
:math:`\sum_p \pi R_p^2\sigma_p` is the contact stress times the area). Forces absent from
the file (LAMMPS imports) give NaN stress.

Bonds (one ``ITEM: ENTRIES`` block per frame): ``index batom1 batom2 overlap force_n
force_t``, with LAMMPS-style atom ids (refdem id + 1), as OVITO's LAMMPS dump local reader
maps onto bonds (``Particle Identifiers`` 1 and 2).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from refdem.errors import InputError

__all__ = ["export_frames", "frame_fields", "read_xyz", "parse_frames", "bonds_path"]

#: per-particle fields of :func:`frame_fields` written to the files, in order
FIELDS = ("coordination", "fragile", "wall", "stress_xx", "stress_yy", "stress_xy")


def parse_frames(text: str, n_frames: int) -> list:
    """'START:STOP:STEP' (Python slice, any part optional) or one index -> frame indices."""
    text = (text or ":").strip()
    try:
        if ":" in text:
            parts = [int(p) if p.strip() else None for p in text.split(":")]
            if len(parts) > 3:
                raise ValueError
            return list(range(n_frames))[slice(*parts)]
        k = int(text)
    except ValueError:
        raise InputError(f"--frames must be START:STOP:STEP or one frame index, got {text!r}") from None
    if not -n_frames <= k < n_frames:
        raise InputError(f"--frames {k} is out of range: the file has {n_frames} frames")
    return [k % n_frames]


def bonds_path(output) -> Path:
    """The bonds file written beside ``output``: ``OUT.bonds``."""
    output = Path(output)
    return output.with_name(output.name + ".bonds")


def _separation(position, i, j, box, periodic, offset=0.0):
    d = position[j] - position[i]
    lx, ly = box
    if periodic[1]:
        k = np.round(d[:, 1] / ly)
        d[:, 1] -= k * ly
        d[:, 0] -= k * offset
    if periodic[0]:
        d[:, 0] -= lx * np.round(d[:, 0] / lx)
    return d


def particle_stress(position, radius, contacts, box, periodic, offset=0.0) -> np.ndarray:
    """(N, 3) stress_xx, stress_yy, stress_xy of every particle (see the module doc)."""
    n = len(radius)
    i, j = contacts["i"], contacts["j"]
    out = np.zeros((n, 3))
    if i.size == 0:
        return out
    d = _separation(position, i, j, box, periodic, offset)
    r = np.hypot(d[:, 0], d[:, 1])
    nx, ny = d[:, 0] / r, d[:, 1] / r
    fx = contacts["force_n"] * nx - contacts["force_t"] * ny
    fy = contacts["force_n"] * ny + contacts["force_t"] * nx
    terms = np.column_stack([fx * d[:, 0], fy * d[:, 1], 0.5 * (fx * d[:, 1] + fy * d[:, 0])])
    half = 0.5 * contacts["overlap"]
    for ends, arm in ((i, radius[i] - half), (j, radius[j] - half)):
        share = (arm / r)[:, None] * terms
        for col in range(3):
            out[:, col] += np.bincount(ends, weights=share[:, col], minlength=n)
    return out / (np.pi * radius**2)[:, None]


def frame_fields(traj, k: int, seed=None, z_iso=None, plan=None) -> dict:
    """Per-particle fields of frame k: coordination, fragile (0/1), fragile_seed, wall, stress_*.

    ``plan`` : a :class:`refdem.analysis.frames.AnalysisPlan` of ``traj`` (made when None)."""
    from refdem.analysis import frames as analysis, cascade

    if plan is None:
        plan = analysis.plan_analysis(traj, analysis.AnalysisOptions(z_iso=z_iso, start=0, seed_spanning=False))
    n = plan.n_particles
    wall = plan.wall
    graph = analysis.frame_graph(traj, k, n)
    fixed = wall != 0
    if seed is None:
        sizes = cascade.fragile_cluster_sizes(graph, plan.z_iso, fixed=fixed)
        free_sizes = np.where(fixed, -1, sizes)
        seed_k = int(np.argmax(free_sizes))
    else:
        if not 0 <= seed < n:
            raise InputError(f"--seed {seed} is not a particle id (0..{n - 1})")
        if fixed[seed]:
            raise InputError(f"--seed {seed} is a wall particle; choose a free one")
        seed_k = int(seed)
    members = cascade.fragile_cluster(graph, seed_k, plan.z_iso, fixed=fixed)
    fragile = np.zeros(n, np.int64)
    fragile[members] = 1
    c = traj.contacts(k)
    box = analysis.frame_box(traj, k, traj.box_size)
    offset = 0.0
    if "image_offset" in traj.file["observables"]:
        step, _, value = traj.observable("image_offset")
        rows = np.flatnonzero(step == traj.steps[k])
        offset = float(value[rows[0]]) if rows.size else 0.0
    radius = 0.5 * traj.particle_array("diameter")
    stress = particle_stress(traj.position(k), radius, c, box, traj.periodic, offset)
    return {"coordination": np.asarray(graph.degree, dtype=np.int64), "fragile": fragile, "fragile_seed": seed_k,
            "wall": wall.astype(np.int64), "stress_xx": stress[:, 0], "stress_yy": stress[:, 1],
            "stress_xy": stress[:, 2], "box": box, "offset": offset, "contacts": c}


def _num(v) -> str:
    return repr(float(v)) if math.isfinite(v) else "nan"


def export_frames(trajectory, output, fmt="xyz", frames=":", seed=None, z_iso=None) -> str:
    """Write frames of a refdem trajectory as extended XYZ (``fmt="xyz"``) or a LAMMPS dump
    (``fmt="ovito"``), plus the bonds file ``OUT.bonds``; returns a summary line."""
    from refdem.analysis import frames as analysis
    from refdem.io.h5md import Trajectory

    if fmt not in ("xyz", "ovito"):
        raise InputError(f"unknown export format {fmt!r}")
    output = Path(output)
    bonds = bonds_path(output)
    with Trajectory(trajectory) as traj:
        ks = parse_frames(frames, traj.n_frames)
        if not ks:
            raise InputError(f"--frames {frames!r} selects no frame of {traj.n_frames}")
        plan = analysis.plan_analysis(traj, analysis.AnalysisOptions(z_iso=z_iso, start=0, seed_spanning=False))
        radius = 0.5 * traj.particle_array("diameter")
        n = radius.size
        periodic = traj.periodic
        part = output.with_name(output.name + ".part")
        bpart = bonds.with_name(bonds.name + ".part")
        try:
            with open(part, "w") as out, open(bpart, "w") as bout:
                for k in ks:
                    f = frame_fields(traj, k, seed=seed, plan=plan)
                    x, v, w = traj.position(k), traj.velocity(k), traj.angular_velocity(k)
                    step, time = int(traj.steps[k]), float(traj.times[k])
                    box = f["box"]
                    if fmt == "xyz":
                        _write_xyz_frame(out, x, v, w, radius, f, box, periodic, step, time)
                    else:
                        _write_dump_frame(out, x, v, w, radius, f, box, periodic, step, time)
                    _write_bonds_frame(bout, f["contacts"], box, periodic, step, f["offset"])
        except OSError as exc:
            for p in (part, bpart):
                if p.exists():
                    p.unlink()
            raise InputError(f"cannot write {str(output)!r}: {exc.strerror}") from None
        part.replace(output)
        bpart.replace(bonds)
    return (f"{trajectory} -> {output} ({'extended XYZ' if fmt == 'xyz' else 'LAMMPS dump'}, {len(ks)} frames, "
            f"{n} particles) and {bonds} (contacts as bonds, LAMMPS dump local)")


def _pbc(periodic) -> str:
    return " ".join("T" if p else "F" for p in periodic) + " F"


def _write_xyz_frame(out, x, v, w, radius, f, box, periodic, step, time):
    n = len(radius)
    props = ("species:S:1:pos:R:3:radius:R:1:velo:R:3:omega:R:1:coordination:I:1:fragile:I:1:wall:I:1:"
             "stress_xx:R:1:stress_yy:R:1:stress_xy:R:1")
    lattice = f"{_num(box[0])} 0.0 0.0 {_num(f['offset'])} {_num(box[1])} 0.0 0.0 0.0 1.0"
    out.write(f"{n}\n")
    out.write(f'Lattice="{lattice}" Properties={props} pbc="{_pbc(periodic)}" Time={_num(time)} Step={step} '
              f'fragile_seed={f["fragile_seed"]}\n')
    species = np.where(f["wall"] == 0, "P", "W")
    for p in range(n):
        out.write(f"{species[p]} {_num(x[p, 0])} {_num(x[p, 1])} 0.0 {_num(radius[p])} {_num(v[p, 0])} "
                  f"{_num(v[p, 1])} 0.0 {_num(w[p])} {f['coordination'][p]} {f['fragile'][p]} {f['wall'][p]} "
                  f"{_num(f['stress_xx'][p])} {_num(f['stress_yy'][p])} {_num(f['stress_xy'][p])}\n")


def _box_lines(box, periodic, offset):
    flags = " ".join("pp" if p else "ff" for p in periodic) + " pp"
    if offset:
        lo = min(0.0, offset)
        hi = max(0.0, offset)
        return (f"ITEM: BOX BOUNDS xy xz yz {flags}\n{_num(lo)} {_num(box[0] + hi)} {_num(offset)}\n"
                f"0.0 {_num(box[1])} 0.0\n-0.5 0.5 0.0\n")
    return f"ITEM: BOX BOUNDS {flags}\n0.0 {_num(box[0])}\n0.0 {_num(box[1])}\n-0.5 0.5\n"


def _write_dump_frame(out, x, v, w, radius, f, box, periodic, step, time):
    n = len(radius)
    types = np.where(f["wall"] == 1, 2, np.where(f["wall"] == 2, 3, 1))
    out.write(f"ITEM: TIME\n{_num(time)}\nITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{n}\n")
    out.write(_box_lines(box, periodic, f["offset"]))
    out.write("ITEM: ATOMS id type x y z radius diameter vx vy omegaz coordination fragile wall "
              "stress_xx stress_yy stress_xy\n")
    for p in range(n):
        out.write(f"{p + 1} {types[p]} {_num(x[p, 0])} {_num(x[p, 1])} 0.0 {_num(radius[p])} "
                  f"{_num(2.0 * radius[p])} {_num(v[p, 0])} {_num(v[p, 1])} {_num(w[p])} {f['coordination'][p]} "
                  f"{f['fragile'][p]} {f['wall'][p]} {_num(f['stress_xx'][p])} {_num(f['stress_yy'][p])} "
                  f"{_num(f['stress_xy'][p])}\n")


def _write_bonds_frame(out, c, box, periodic, step, offset):
    m = len(c["i"])
    out.write(f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ENTRIES\n{m}\n")
    out.write(_box_lines(box, periodic, offset))
    out.write("ITEM: ENTRIES index batom1 batom2 overlap force_n force_t\n")
    for k in range(m):
        out.write(f"{k + 1} {int(c['i'][k]) + 1} {int(c['j'][k]) + 1} {_num(c['overlap'][k])} "
                  f"{_num(c['force_n'][k])} {_num(c['force_t'][k])}\n")


# ----------------------------------------------------------------------------- reading back
def read_xyz(path) -> list:
    """Frames of an extended XYZ file written by :func:`export_frames`: a list of dicts with
    'n', 'info' (the comment line's key=value pairs) and one array per property column."""
    import shlex

    frames = []
    with open(path) as handle:
        lines = handle.read().splitlines()
    pos = 0
    while pos < len(lines):
        if not lines[pos].strip():
            pos += 1
            continue
        n = int(lines[pos])
        info = dict(item.split("=", 1) for item in shlex.split(lines[pos + 1]))
        spec = info["Properties"].split(":")
        columns = []
        for name, kind, count in zip(spec[0::3], spec[1::3], spec[2::3]):
            columns.append((name, kind, int(count)))
        rows = [line.split() for line in lines[pos + 2: pos + 2 + n]]
        frame = {"n": n, "info": info}
        col = 0
        for name, kind, count in columns:
            raw = [r[col: col + count] for r in rows]
            if kind == "S":
                frame[name] = np.array([r[0] for r in raw])
            else:
                arr = np.array(raw, dtype=float if kind == "R" else np.int64)
                frame[name] = arr[:, 0] if count == 1 else arr
            col += count
        frames.append(frame)
        pos += 2 + n
    return frames
