r"""LAMMPS text dumps to refdem trajectories (``refdem import lammps``; docs/interop.md).

Accepted input: the text format of ``dump custom`` (and ``dump atom``-like dumps with
the needed columns), any number of frames, each::

    ITEM: TIMESTEP
    1000
    ITEM: NUMBER OF ATOMS
    3
    ITEM: BOX BOUNDS pp ff pp          (optionally "xy xz yz" before the flags: triclinic)
    0.0 30.0                           (xlo xhi [xy])
    0.0 20.0                           (ylo yhi [xz])
    -0.5 0.5                           (zlo zhi [yz]; may be left out by hand-written 2D dumps)
    ITEM: ATOMS id type x y diameter vx vy omegaz
    1 1 0.5 0.5 1.0 0 0 0
    ...

``ITEM: UNITS`` and ``ITEM: TIME`` blocks before ``ITEM: TIMESTEP`` are read (TIME gives
the frame time). Columns are found by name on the ``ITEM: ATOMS`` line, in any order;
unknown columns are ignored. Needed: ``id``, ``type``, a position (``x y``, unwrapped
``xu yu`` or scaled ``xs ys``), ``diameter`` or ``radius``. Optional: ``vx vy``,
``omegaz``, ``mass``. Every frame must hold the same atoms (ids) with the same diameters.

Mapping: particles are sorted by LAMMPS id; refdem id k is the k-th smallest LAMMPS id
(the LAMMPS ids and types are kept in ``/particles/all/lammps_id`` and ``lammps_type``).
Positions are moved so that frame 0's lower box corner is the origin; periodic directions
are wrapped into the frame's box (a triclinic ``xy`` tilt is a Lees-Edwards offset).
Atoms of the ``fixed_types`` are wall particles, labelled bottom (1) or top (2) by their
own frame-0 heights: the fixed atoms split into two rows at the widest gap in y (the lower
row bottom, the upper one top), so a box with headroom above the top wall changes nothing;
fixed atoms at one height form one wall, bottom if they lie below the free particles.
A dump cut part-way (a run still writing, a full disk) keeps its complete frames; a
warning says where it stops. Contacts are rebuilt from geometry:
pairs with overlap ``r_i + r_j - |x_ij| > 0``, minimum image in periodic directions
(:func:`refdem.engine.neighbours.contacts_from_disks`); forces and tangential springs are not in a
dump and are written as NaN. Every error is an :class:`refdem.errors.InputError` naming the
dump and the line.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from refdem.errors import InputError

__all__ = ["DumpFrame", "read_dump", "import_dump", "parse_fixed_types", "parse_periodic", "scene_text"]

#: columns that give the position, by kind: (x name, y name)
POSITION_COLUMNS = {"plain": ("x", "y"), "unwrapped": ("xu", "yu"), "scaled": ("xs", "ys")}


@dataclass(frozen=True)
class DumpFrame:
    """One frame of a dump, as read (LAMMPS coordinates, atoms in file order).

    step : TIMESTEP; time : ITEM: TIME or None; lo, hi : (2,) box bounds (x, y) of the
    orthogonal box (triclinic bounds converted); tilt : xy tilt (0 orthogonal);
    flags : ("pp", "ff") boundary flags of x and y, or None when the dump has none;
    columns : names of the ATOMS line; data : (n, len(columns)) float;
    line : line number of ITEM: TIMESTEP; atoms_line : line number of ITEM: ATOMS.
    """

    step: int
    time: float | None
    lo: np.ndarray
    hi: np.ndarray
    tilt: float
    flags: tuple | None
    columns: tuple
    data: np.ndarray
    line: int
    atoms_line: int

    def column(self, name) -> np.ndarray:
        return self.data[:, self.columns.index(name)]

    def has(self, name) -> bool:
        return name in self.columns


class TruncatedDump(InputError):
    """The dump ends in the middle of a frame (``line``: where the cut frame starts)."""


class _Lines:
    """Line reader with line numbers and one line of look-ahead."""

    def __init__(self, handle, name):
        self.handle, self.name, self.number = handle, name, 0
        self._pushed = None

    def error(self, message, line=None):
        return InputError(f"{self.name}:{self.number if line is None else line}: {message}")

    def read(self):
        """The next line without its newline, or None at the end of the file."""
        if self._pushed is not None:
            line, self._pushed = self._pushed, None
            self.number += 1
            return line
        line = self.handle.readline()
        if line == "":
            return None
        self.number += 1
        return line.rstrip("\r\n")

    def push(self, line):
        self._pushed = line
        self.number -= 1

    def need(self, what):
        line = self.read()
        if line is None:
            raise TruncatedDump(f"{self.name}:{self.number + 1}: the dump ends where {what} was expected "
                                f"(truncated dump?)")
        return line

    def expect_item(self, item):
        line = self.need(f"'ITEM: {item}'")
        if not line.strip().startswith(f"ITEM: {item}"):
            raise self.error(f"expected 'ITEM: {item}', got {line.strip()[:60]!r}")
        return line.strip()

    def number_line(self, what, kind=int):
        line = self.need(what)
        try:
            value = kind(line.strip())
        except ValueError:
            raise self.error(f"expected {what}, got {line.strip()[:60]!r}") from None
        return value


def _floats(line: str, count_min: int, count_max: int, lines: _Lines, what: str):
    parts = line.split()
    if not count_min <= len(parts) <= count_max:
        raise lines.error(f"expected {what}, got {line.strip()[:60]!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise lines.error(f"expected {what}, got {line.strip()[:60]!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise lines.error(f"{what} must be finite, got {line.strip()[:60]!r}")
    return values


def _read_box(header: str, lines: _Lines):
    """(lo, hi, tilt, flags) from 'ITEM: BOX BOUNDS ...' and its lines."""
    words = header.split()[3:]
    triclinic = words[:3] == ["xy", "xz", "yz"]
    flags = words[3:] if triclinic else words
    if flags and len(flags) not in (2, 3):
        raise lines.error(f"BOX BOUNDS flags must be like 'pp pp pp', got {' '.join(flags)!r}")
    n_values = 3 if triclinic else 2
    what = "'lo hi tilt'" if triclinic else "'lo hi'"
    bounds = []
    for axis in "xyz":
        line = lines.need(f"the {axis} bounds {what}")
        if line.strip().startswith("ITEM:"):
            if axis == "z":  # hand-written 2D dumps may leave out z
                lines.push(line)
                break
            raise lines.error(f"expected the {axis} bounds {what}, got {line.strip()[:60]!r}")
        bounds.append(_floats(line, n_values, n_values, lines, f"the {axis} bounds {what}"))
    if triclinic:
        xy = bounds[0][2]
        xz = bounds[1][2]
        yz = bounds[2][2] if len(bounds) > 2 else 0.0
        if xz != 0.0 or yz != 0.0:
            raise lines.error(f"triclinic tilts xz = {xz:g}, yz = {yz:g}: only an xy tilt is 2D")
        xlo = bounds[0][0] - min(0.0, xy)
        xhi = bounds[0][1] - max(0.0, xy)
        lo = np.array([xlo, bounds[1][0]])
        hi = np.array([xhi, bounds[1][1]])
        tilt = xy
    else:
        lo = np.array([bounds[0][0], bounds[1][0]])
        hi = np.array([bounds[0][1], bounds[1][1]])
        tilt = 0.0
    if np.any(hi <= lo):
        raise lines.error(f"box bounds must have hi > lo, got x {lo[0]:g} {hi[0]:g}, y {lo[1]:g} {hi[1]:g}")
    return lo, hi, float(tilt), (tuple(flags[:2]) if flags else None)


def _read_atoms(n: int, columns: tuple, lines: _Lines, step: int):
    first = lines.number + 1
    tokens, rows = [], []
    for k in range(n):
        line = lines.read()
        if line is None or line.strip().startswith("ITEM:"):
            where = lines.number + (1 if line is None else 0)
            kind = TruncatedDump if line is None else InputError
            raise kind(f"{lines.name}:{where}: the frame at timestep {step} ends after {k} of {n} atoms "
                       f"(truncated dump?)")
        parts = line.split()
        if len(parts) != len(columns):
            error = lines.error(f"expected {len(columns)} values ({' '.join(columns)}), got {len(parts)}")
            if lines.read() is None:  # the last line, cut part-way
                raise TruncatedDump(f"{error}: the dump ends in this line (truncated dump?)")
            raise error
        tokens.extend(parts)
        rows.append(line)
    try:
        data = np.array(tokens, dtype=float).reshape(n, len(columns))
    except ValueError:
        for k, line in enumerate(rows):
            for word in line.split():
                try:
                    float(word)
                except ValueError:
                    raise InputError(f"{lines.name}:{first + k}: not a number: {word[:40]!r}") from None
        raise
    bad = ~np.all(np.isfinite(data), axis=1)
    if np.any(bad):
        raise InputError(f"{lines.name}:{first + int(np.flatnonzero(bad)[0])}: values must be finite")
    return data


def read_dump(path):
    """Yield the frames of a LAMMPS text dump (:class:`DumpFrame`), validating as it goes."""
    path = Path(path)
    try:
        handle = open(path, encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise InputError(f"no such file: {str(path)!r}") from None
    except OSError as exc:
        raise InputError(f"cannot read {str(path)!r}: {exc.strerror}") from None
    with handle:
        lines = _Lines(handle, str(path))
        try:
            yield from _frames(lines)
        except UnicodeDecodeError:
            raise InputError(f"{str(path)}:{lines.number + 1}: not a text file (undecodable bytes)") from None


def _frames(lines: _Lines):
    while True:
        line = lines.read()
        while line is not None and not line.strip():
            line = lines.read()
        if line is None:
            return
        time = None
        while line.strip().startswith(("ITEM: UNITS", "ITEM: TIME")) and not line.strip().startswith("ITEM: TIMESTEP"):
            if line.strip().startswith("ITEM: UNITS"):
                lines.need("the units")
            else:
                time = lines.number_line("the time (a number)", float)
            line = lines.need("'ITEM: TIMESTEP'")
        if not line.strip().startswith("ITEM: TIMESTEP"):
            raise lines.error(f"expected 'ITEM: TIMESTEP', got {line.strip()[:60]!r}")
        start = lines.number
        step = lines.number_line("the timestep (an integer)")
        lines.expect_item("NUMBER OF ATOMS")
        n = lines.number_line("the number of atoms (an integer)")
        if n < 0:
            raise lines.error(f"the number of atoms must be >= 0, got {n}")
        header = lines.expect_item("BOX BOUNDS")
        lo, hi, tilt, flags = _read_box(header, lines)
        atoms = lines.expect_item("ATOMS")
        atoms_line = lines.number
        columns = tuple(atoms.split()[2:])
        if len(set(columns)) != len(columns):
            raise lines.error(f"a column is named twice on the ATOMS line: {' '.join(columns)}")
        _check_columns(columns, lines)
        data = _read_atoms(n, columns, lines, step)
        yield DumpFrame(step=step, time=time, lo=lo, hi=hi, tilt=tilt, flags=flags, columns=columns, data=data,
                        line=start, atoms_line=atoms_line)


def _position_kind(columns) -> str | None:
    for kind, (cx, cy) in POSITION_COLUMNS.items():
        if cx in columns and cy in columns:
            return kind
    return None


def _check_columns(columns, lines):
    missing = [name for name in ("id", "type") if name not in columns]
    if _position_kind(columns) is None:
        missing.append("x y (or xu yu, or xs ys)")
    if "diameter" not in columns and "radius" not in columns:
        missing.append("diameter (or radius)")
    if missing:
        raise lines.error(f"the ATOMS line lacks {', '.join(missing)} (has: {' '.join(columns) or 'nothing'})")


# ----------------------------------------------------------------------------- options
def parse_fixed_types(text) -> tuple:
    """'2,3' -> (2, 3); '' or None -> ()."""
    if text is None or (isinstance(text, str) and not text.strip()):
        return ()
    if not isinstance(text, str):
        return tuple(int(t) for t in text)
    out = []
    for word in text.split(","):
        word = word.strip()
        try:
            out.append(int(word))
        except ValueError:
            raise InputError(f"--fixed-types must be atom types separated by commas (e.g. 2,3), got {text!r}") from None
    return tuple(out)


def parse_periodic(text) -> tuple | None:
    """'x' -> (True, False), 'y', 'xy', 'none'; None -> None (take the dump's flags)."""
    if text is None:
        return None
    value = text.strip().lower()
    table = {"x": (True, False), "y": (False, True), "xy": (True, True), "yx": (True, True),
             "none": (False, False), "": (False, False)}
    if value not in table:
        raise InputError(f"--box-periodic must be x, y, xy or none, got {text!r}")
    return table[value]


def scene_text(dump_name, size, periodic, diameter, dt, friction) -> str:
    """A minimal valid refdem scene recording the box (the particles live in the HDF5 file)."""
    lx, ly = (float(v) for v in size)
    per = ", ".join("true" if p else "false" for p in periodic)
    if friction is None:
        contact = ("# friction = ?   unknown: a dump does not record it. The analysis assumes a frictional\n"
                   "#                packing (z_iso 3); import with --friction MU, or analyse with --z-iso Z.\n"
                   "# kn, restitution: placeholders (not in the dump)\n"
                   "kn = 1.0\nrestitution = 1.0\n")
    else:
        contact = (f"friction = {float(friction)!r}   # given to refdem import lammps --friction\n"
                   "# kn, restitution, kt_over_kn: placeholders (not in the dump)\n"
                   "kn = 1.0\nrestitution = 1.0\n"
                   + ("kt_over_kn = 0.2857142857142857\n" if friction > 0 else ""))
    from refdem import __version__

    return (f"# Imported from the LAMMPS dump {str(dump_name)!r} by `refdem import lammps` (refdem {__version__}).\n"
            "# The particles, walls and contacts of every frame are in /particles and /contacts of this\n"
            "# file; this scene only records the box. The one particle below is a placeholder that\n"
            "# keeps the scene valid: refdem cannot continue a LAMMPS run.\n"
            f"# LAMMPS time step: {'unknown (time = TIMESTEP)' if dt is None else repr(float(dt))}\n"
            'name = "lammps-import"\n\n'
            f"[domain]\nsize = [{lx!r}, {ly!r}]\nperiodic = [{per}]\n\n"
            f"[particles]\nposition = [[{0.5 * lx!r}, {0.5 * ly!r}]]\ndiameter = {float(diameter)!r}\n\n"
            f"[contact]\n{contact}\n"
            "[time]\ndt_over_tc = 0.02\nsteps = 0\n\n"
            "[output]\nevery = 1\n")


# ----------------------------------------------------------------------------- HDF5 writer
class _TrajectoryFile:
    """The groups of refdem.io.h5md.TrajectoryWriter, filled from dump frames."""

    def __init__(self, path, *, scene, dt, steps_per_frame, friction, box, periodic, static: dict, source):
        import h5py

        from refdem.io.h5md import FRAME_SERIES, ObservableSeries, create_layout, sampling_owners

        self.file = h5py.File(path, "w")
        create_layout(
            self.file, scene_text=scene,
            parameters={"dt": math.nan if dt is None else float(dt), "tc_min": math.nan,
                        "steps_per_frame": int(steps_per_frame),
                        "frictional": True if friction is None else bool(friction > 0),
                        "friction": math.nan if friction is None else float(friction), "kn": math.nan, "kt": math.nan,
                        "source": source},
            box_size=box, periodic=periodic, shear_rate=0.0, static=static, creator={"converted_from": source},
        )
        self.frame_owners = sampling_owners({name: self.file[name] for name in FRAME_SERIES})
        self.observables = ObservableSeries(self.file["observables"])
        self.frame_datasets = {}  # looked up once (refdem.io.h5md.dataset_of)
        self.frames = 0

    def write(self, step, time, position, velocity, omega, contacts: dict, observables: dict):
        from refdem.io.h5md import append_frame_rows

        append_frame_rows(self.file, self.frame_owners, step, time,
                          {"position": position, "velocity": velocity, "angular_velocity": omega}, contacts,
                          self.frame_datasets)
        self.observables.append({name: ([step], [time], np.asarray(value, dtype=float)[None])
                                 for name, value in observables.items()})
        self.frames += 1
        self.file.attrs["observable_rows"] = self.frames
        self.file.attrs["frames"] = self.frames

    def close(self):
        self.file.close()


# ----------------------------------------------------------------------------- import
def _geometric_contacts(position, radius, box, periodic, tilt):
    """(i, j, overlap) of overlapping disks, minimum image in periodic directions."""
    from refdem.engine.neighbours import contacts_from_disks

    if all(periodic):
        return contacts_from_disks(position, radius, box=box, shear_offset=tilt)
    if not any(periodic):
        return contacts_from_disks(position, radius)
    # one periodic direction: pad the open one so that its images never touch
    d_max = 2.0 * float(radius.max())
    x = position.copy()
    size = list(box)
    for axis in (0, 1):
        if not periodic[axis]:
            low, high = float(x[:, axis].min()), float(x[:, axis].max())
            x[:, axis] += 2.0 * d_max - low
            size[axis] = max(high - low + 6.0 * d_max, 2.5 * d_max)
    return contacts_from_disks(x, radius, box=tuple(size), shear_offset=0.0)


def import_dump(dump, output, fixed_types=(), box_periodic=None, friction=None, dt=None, density=1.0) -> str:
    """Convert a LAMMPS text dump into a refdem trajectory file; returns a one-paragraph summary.

    fixed_types : atom types glued to walls. box_periodic : "x" | "y" | "xy" | "none" or
    None (the dump's BOX BOUNDS flags). friction : Coulomb mu of the run (None: unknown;
    the analysis then assumes frictional). dt : time per TIMESTEP (None: 1, unless the dump
    has ITEM: TIME). density : mass per area when the dump has no ``mass`` column.
    The file is written to ``output + '.part'`` and renamed at the end, so a failed import
    leaves no partial trajectory.
    """
    from refdem.engine import observe

    fixed_types = parse_fixed_types(fixed_types)
    periodic_override = parse_periodic(box_periodic) if isinstance(box_periodic, (str, type(None))) \
        else tuple(bool(p) for p in box_periodic)
    if friction is not None and not (math.isfinite(friction) and friction >= 0):
        raise InputError(f"--friction must be a number >= 0, got {friction}")
    if dt is not None and not (math.isfinite(dt) and dt > 0):
        raise InputError(f"--dt must be a number > 0, got {dt}")
    if not (math.isfinite(density) and density > 0):
        raise InputError(f"--density must be a number > 0, got {density}")
    output = Path(output)
    part = output.with_name(output.name + ".part")
    dump_name = str(dump)
    writer = None
    summary = {}
    try:
        previous_step = None
        frames = read_dump(dump)
        while True:
            try:
                frame = next(frames)
            except StopIteration:
                break
            except TruncatedDump as exc:
                if writer is None:
                    raise
                warnings.warn(f"{exc}: imported the {len(steps)} complete frames before it (timesteps "
                              f"{steps[0]}..{steps[-1]})", stacklevel=2)
                summary["cut"] = True
                break
            where = f"{dump_name}:{frame.atoms_line}"
            ids = frame.column("id")
            if np.any(ids != np.round(ids)):
                raise InputError(f"{where}: atom ids must be integers")
            order = np.argsort(ids, kind="stable")
            sorted_ids = ids[order].astype(np.int64)
            if sorted_ids.size and np.any(sorted_ids[1:] == sorted_ids[:-1]):
                dup = int(sorted_ids[1:][sorted_ids[1:] == sorted_ids[:-1]][0])
                raise InputError(f"{where}: atom id {dup} appears twice in the frame at timestep {frame.step}")
            radius = (0.5 * frame.column("diameter") if frame.has("diameter") else frame.column("radius"))[order]
            if writer is None:
                if sorted_ids.size == 0:
                    raise InputError(f"{where}: the first frame has no atoms")
                if np.any(radius <= 0):
                    raise InputError(f"{where}: diameters must be > 0")
                periodic = periodic_override
                if periodic is None:
                    if frame.flags is None:
                        raise InputError(f"{dump_name}:{frame.line}: BOX BOUNDS has no boundary flags (pp, ff, ...): "
                                         "give --box-periodic x|y|xy|none")
                    periodic = tuple(flag == "pp" for flag in frame.flags)
                if frame.tilt != 0.0 and not all(periodic):
                    raise InputError(f"{dump_name}:{frame.line}: a tilted (triclinic) box needs periodic x and y")
                ids0, radius0 = sorted_ids, radius
                origin = frame.lo.copy()
                box0 = frame.hi - frame.lo
                types = frame.column("type")[order]
                if np.any(types != np.round(types)):
                    raise InputError(f"{where}: atom types must be integers")
                types = types.astype(np.int64)
                mass = (frame.column("mass")[order] if frame.has("mass") else density * np.pi * radius**2)
                if np.any(mass <= 0):
                    raise InputError(f"{where}: masses must be > 0")
                inertia = 0.5 * mass * radius**2
                fixed = np.isin(types, np.array(fixed_types, dtype=np.int64))
                for t in fixed_types:
                    if not np.any(types == t):
                        warnings.warn(f"--fixed-types: no atom of type {t} in the first frame", stacklevel=2)
                if np.all(fixed):
                    raise InputError("--fixed-types: every atom is fixed; nothing is free")
                y0 = _positions(frame, order, origin, periodic)[:, 1]
                wall = wall_labels(y0, fixed)
                has_v = frame.has("vx") and frame.has("vy")
                has_w = frame.has("omegaz")
                steps_hint = None
                scene = scene_text(dump_name, box0, periodic, 2.0 * float(radius[~fixed].mean()), dt, friction)
                _validate_scene(scene)
                static = {"id": np.arange(ids0.size, dtype=np.int64), "diameter": 2.0 * radius0, "mass": mass,
                          "wall": wall, "lammps_id": ids0, "lammps_type": types}
                try:
                    writer = _TrajectoryFile(part, scene=scene, dt=dt, steps_per_frame=0, friction=friction,
                                             box=box0, periodic=periodic, static=static,
                                             source=f"LAMMPS dump {dump_name}")
                except OSError as exc:
                    raise InputError(f"cannot create {str(output)!r}: {exc}") from None
                summary.update(n=ids0.size, walls=(int(np.sum(wall == 1)), int(np.sum(wall == 2))),
                               periodic=periodic, box=tuple(float(v) for v in box0), first=frame.step,
                               columns=frame.columns)
                z_counts, steps = [], []
            else:
                if sorted_ids.size != ids0.size or not np.array_equal(sorted_ids, ids0):
                    raise InputError(f"{where}: the frame at timestep {frame.step} holds other atoms than the first "
                                     f"frame ({sorted_ids.size} vs {ids0.size}); refdem trajectories keep one set "
                                     "of particles")
                if not np.allclose(radius, radius0, rtol=1e-9, atol=0.0):
                    raise InputError(f"{where}: diameters change at timestep {frame.step}; refdem trajectories keep "
                                     "fixed diameters")
            lacking = [c for c, have in ((("vx", "vy"), has_v), (("omegaz",), has_w))
                       if have and not all(frame.has(name) for name in c)]
            if lacking:
                raise InputError(f"{where}: the frame at timestep {frame.step} lacks the columns "
                                 f"{' '.join(lacking[0])} of the first frame")
            if previous_step is not None and frame.step <= previous_step:
                raise InputError(f"{dump_name}:{frame.line + 1}: timestep {frame.step} does not follow "
                                 f"{previous_step} (timesteps must increase)")
            if steps_hint is None and previous_step is not None:
                steps_hint = frame.step - previous_step
            previous_step = frame.step
            box = frame.hi - frame.lo
            position = _positions(frame, order, origin, periodic)
            velocity = (np.column_stack([frame.column("vx"), frame.column("vy")])[order] if has_v
                        else np.zeros((ids0.size, 2)))
            omega = frame.column("omegaz")[order] if has_w else np.zeros(ids0.size)
            try:
                ci, cj, overlap = _geometric_contacts(position, radius0, tuple(float(v) for v in box), periodic,
                                                      frame.tilt)
            except InputError as exc:
                raise InputError(f"{where}: {exc}") from None
            m = ci.size
            nan = np.full(m, np.nan)
            contacts = {"i": ci, "j": cj, "overlap": overlap, "force_n": nan, "force_t": nan, "spring_t": nan,
                        "sliding": np.zeros(m, np.int8)}
            free = wall == 0
            time = frame.time if frame.time is not None else frame.step * (1.0 if dt is None else float(dt))
            z = observe.contact_numbers(ci, cj, ids0.size)[free]
            obs = {"elastic_energy": observe.elastic_energy(overlap),
                   "coordination": observe.coordination(ci, cj, free),
                   "contacts": float(m),
                   "no_contact_fraction": float(np.mean(z == 0)),
                   "box_edges": np.asarray(box, dtype=float)}
            if frame.tilt != 0.0 or "box_tilt_xy" in writer.file["observables"]:
                obs["box_tilt_xy"] = frame.tilt
            if has_v:
                obs["kinetic_energy"] = observe.kinetic_energy(mass, velocity, free)
            if has_w:
                obs["rotational_energy"] = observe.rotational_energy(inertia, omega, free)
            writer.write(frame.step, time, position, velocity, omega, contacts, obs)
            z_counts.append(float(z.mean()) if z.size else 0.0)
            steps.append(frame.step)
        if writer is None:
            raise InputError(f"{dump_name}: no frame in the dump (empty file?)")
        writer.file["parameters"].attrs["steps_per_frame"] = int(steps_hint or 0)
        writer.close()
        writer = None
        os.replace(part, output)
    finally:
        if writer is not None:
            writer.close()
        if part.exists():
            part.unlink()
    n = summary["n"]
    bottom, top = summary["walls"]
    per = "".join(a for a, p in zip("xy", summary["periodic"]) if p) or "none"
    return (f"{dump_name} -> {output}: {n} particles ({bottom} bottom-wall, {top} top-wall), {len(steps)} frames "
            f"(timesteps {steps[0]}..{steps[-1]}), box {summary['box'][0]:g} x {summary['box'][1]:g}, "
            f"periodic {per}; mean contacts per free particle {np.mean(z_counts):.3f}"
            + ("" if friction is not None else "; friction unknown (z_iso 3 assumed: --friction MU sets it)"))


def wall_labels(y, fixed) -> np.ndarray:
    """Wall labels (0 free, 1 bottom, 2 top) from the fixed atoms' own heights ``y`` (not the box).

    The fixed atoms split into two rows at the widest gap between their sorted heights: below
    it bottom, above it top. Fixed atoms at one height form a single wall: bottom if they lie
    below the mean height of the free atoms, else top."""
    wall = np.zeros(len(y), dtype=np.int8)
    yf = np.sort(y[fixed])
    if yf.size == 0:
        return wall
    gaps = np.diff(yf)
    free_mean = float(np.mean(y[~fixed])) if np.any(~fixed) else float(np.mean(yf))
    if yf.size == 1 or gaps.max() <= 0.0 or (yf[0] < free_mean) == (yf[-1] < free_mean):
        wall[fixed] = 1 if float(np.mean(yf)) < free_mean else 2
        return wall
    k = int(np.argmax(gaps))
    split = 0.5 * (yf[k] + yf[k + 1])
    wall[fixed] = np.where(y[fixed] < split, 1, 2)
    return wall


def _positions(frame: DumpFrame, order, origin, periodic) -> np.ndarray:
    """(n, 2) refdem positions of a frame, in id order: frame-0 origin, periodic directions wrapped."""
    kind = _position_kind(frame.columns)
    cx, cy = POSITION_COLUMNS[kind]
    x, y = frame.column(cx)[order], frame.column(cy)[order]
    lo, hi = frame.lo, frame.hi
    size = hi - lo
    if kind == "scaled":
        x, y = lo[0] + x * size[0] + y * frame.tilt, lo[1] + y * size[1]
    # periodic directions: relative to this frame's box; open ones: to frame 0's corner
    px = x - (lo[0] if periodic[0] else origin[0])
    py = y - (lo[1] if periodic[1] else origin[1])
    if periodic[1]:
        k = np.floor(py / size[1])
        py = py - k * size[1]
        px = px - k * frame.tilt
        py = np.where(py >= size[1], py - size[1], py)
    if periodic[0]:
        px = np.mod(px, size[0])
        px = np.where(px >= size[0], px - size[0], px)
    return np.column_stack([px, py])


def _validate_scene(text):
    from refdem.io.scene import scene_from_text

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene_from_text(text, source="the imported scene")
