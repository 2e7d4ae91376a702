"""Trajectories in HDF5 (H5MD layout) through h5py: a writer that flushes every frame, and a reader.

Layout (``docs/trajectory.md`` has the full table)::

    /h5md                      attrs version = [1, 1]; /h5md/creator attrs name, version
    /parameters/scene          the scene's TOML text; attrs dt, steps_per_frame, ...
    /particles/all/box         attrs dimension = 2, boundary = [x, y] ("periodic" | "none"); edges (2,)
    /particles/all/{position,velocity,angular_velocity}/{step,time,value}   value (F, N, 2) or (F, N)
    /particles/all/{id,diameter,mass,wall}                                    (N,)
    /observables/<name>/{step,time,value}                                    value (F,) or (F, ...)
    /contacts/{step,time}      (F,);  /contacts/offset (F + 1,): frame k has rows offset[k]:offset[k+1]
    /contacts/{i,j,overlap,force_n,force_t,spring_t,sliding}   concatenated over frames
    /restart                   the complete state of the last frame (to continue bit for bit)

Crash consistency (docs/trajectory.md section 4, docs/reliability.md): a frame's data and
its restart state (``/restart_next``, carrying the frame's index, step and checksum) are
written and flushed first; then ``/restart_next`` becomes ``/restart`` and the root
attribute ``frames`` grows by one, and the file is flushed again. Readers use the first
``frames`` frames; :meth:`Trajectory.restart_data` returns only a restart state whose
checksums match a complete frame. Every growable dataset carries HDF5's fletcher32
checksum, so a damaged chunk is reported with the dataset's name. The writer goes through
:class:`GuardedFile`: the first failed write (a full disk, an I/O error) stops the run with
:class:`~refdem.errors.WriteError` and every later write is dropped, so the file on disk
keeps the frames committed before the failure.
"""

from __future__ import annotations

import errno
import os
import struct
import sys
import zlib
from pathlib import Path

import h5py
import numpy as np

from refdem import __version__
from refdem.errors import InputError, WriteError

CONTACT_COLUMNS = {
    "i": np.int64, "j": np.int64, "overlap": np.float64, "force_n": np.float64,
    "force_t": np.float64, "spring_t": np.float64, "sliding": np.int8,
}


#: growable datasets carry HDF5's fletcher32 checksum filter (a damaged chunk fails to read)
CHECKSUM_FILTER = True


def _growable(group, name, shape_tail, dtype, chunk_rows=1):
    return group.create_dataset(name, shape=(0, *shape_tail), maxshape=(None, *shape_tail), dtype=dtype,
                                chunks=(chunk_rows, *shape_tail) if shape_tail else (max(chunk_rows, 1024),),
                                fletcher32=CHECKSUM_FILTER)


def checksum(*arrays) -> int:
    """CRC-32 of the bytes of the arrays, in order (restart states and the frames they belong to)."""
    value = 0
    for array in arrays:
        value = zlib.crc32(np.ascontiguousarray(array).tobytes(), value)
    return value


#: byte offset of the end-of-allocation address in a version-0 superblock with 8-byte addresses
EOA_OFFSET = 40


def superblock_eoa(path) -> int | None:
    """End of allocation recorded in the HDF5 superblock (version 0 or 1, 8-byte addresses), or None."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(64)
    except OSError:
        return None
    if len(head) < 56 or head[:8] != b"\x89HDF\r\n\x1a\n" or head[8] != 0 or head[13] != 8:
        return None
    return struct.unpack("<Q", head[EOA_OFFSET:EOA_OFFSET + 8])[0]


class GuardedFile:
    """A file object for h5py's ``fileobj`` driver that turns the first failed write into a clean stop.

    The first ``OSError`` of a write (ENOSPC, EDQUOT, EIO, ...) is kept in ``error`` and that
    write and every later one are dropped (reported as done, so HDF5 never enters its error
    paths, which end in a segmentation fault at close). The owner checks ``error`` after each
    flush. ``size`` pads a file whose tail was lost: reads beyond the end return zeros and the
    reported size is at least ``size``. An exclusive ``flock`` keeps other writers out (as
    HDF5's own file locking does).
    """

    def __init__(self, path, create=False, size=0, readonly=False, eoa=None):
        self.path = str(path)
        #: end of allocation shown to HDF5 in place of the superblock's (a cut flush may have left the
        #: superblock's value behind the objects written after it)
        self.eoa = eoa
        flags = os.O_RDONLY if readonly else os.O_RDWR | (os.O_CREAT if create else 0)
        self.raw = os.fdopen(os.open(path, flags, 0o644), "rb" if readonly else "r+b", buffering=0)
        self.size = int(size)
        self.error = None
        self._pos = 0
        if readonly:
            return
        import fcntl

        try:
            fcntl.flock(self.raw.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.raw.close()
            raise InputError(f"{self.path!r} is open in another process (a running job?)") from None
        if create:
            self.raw.truncate(0)

    def _real_size(self):
        return os.fstat(self.raw.fileno()).st_size

    def seek(self, pos, whence=0):
        if whence == 2:
            self._pos = max(self._real_size(), self.size) + pos
        elif whence == 1:
            self._pos += pos
        else:
            self._pos = pos
        return self._pos

    def tell(self):
        return self._pos

    def readinto(self, buffer):
        view = memoryview(buffer).cast("B")
        self.raw.seek(self._pos)
        n = self.raw.readinto(view) or 0
        if n < len(view) and self.size > self._pos + n:  # the lost tail reads as zeros
            pad = min(len(view), self.size - self._pos)
            view[n:pad] = bytes(pad - n)
            n = pad
        if self.eoa is not None and self._pos < EOA_OFFSET + 8 and self._pos + n > EOA_OFFSET:
            field = struct.pack("<Q", self.eoa)
            for k in range(max(EOA_OFFSET, self._pos), min(EOA_OFFSET + 8, self._pos + n)):
                view[k - self._pos] = field[k - EOA_OFFSET]
        self._pos += n
        return n

    def read(self, n=-1):
        if n is None or n < 0:
            n = max(self._real_size(), self.size) - self._pos
        buffer = bytearray(max(n, 0))
        got = self.readinto(buffer)
        return bytes(buffer[:got])

    def write(self, data):
        view = memoryview(data).cast("B")
        if self.error is None:
            try:
                self._write(view)
            except OSError as exc:
                self.error = exc
        self._pos += len(view)
        return len(view)

    def _write(self, view):
        self.raw.seek(self._pos)
        done = 0
        while done < len(view):
            done += self.raw.write(view[done:])

    def truncate(self, size=None):
        if self.error is None:
            try:
                self.raw.truncate(self._pos if size is None else size)
            except OSError as exc:
                self.error = exc
        return self._pos if size is None else size

    def flush(self):
        pass

    def close(self):
        self.raw.close()


def _failure_reason(exc) -> str:
    """What a failed write (an ``OSError`` kept by :class:`GuardedFile`) tells the user."""
    reason = exc.strerror or str(exc)
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        reason += " (free space or raise the quota)"
    return reason


def open_guarded(path, mode):
    """(h5py.File, GuardedFile) for writing: mode "w" (create) or "r+" (append; a lost tail is padded)."""
    size, eoa = 0, None
    if mode == "r+":
        eoa = superblock_eoa(path)
        if eoa is not None:
            size, eoa = eoa, max(eoa, os.path.getsize(path))
    guard = GuardedFile(path, create=mode == "w", size=size, eoa=eoa)
    try:
        # a new file's root group keeps its links in its object header (compact storage, which
        # tracking their creation order selects): the commit of a frame changes two of them,
        # and a flush cut there cannot leave the root's links half rewritten
        return (h5py.File(guard, mode, track_order=True) if mode == "w" else h5py.File(guard, mode)), guard
    except BaseException:
        guard.close()
        raise


def _append(dataset, value):
    """Append ``value`` (rows, or one row) along the first axis of a growable dataset.

    The HDF5 calls of h5py's ``resize`` and slice assignment (extend the dataset, select the new
    rows, write them), made directly: the same calls in the same order, without h5py's selection
    machinery, which took two thirds of the time of an append."""
    value = np.asarray(value)
    if value.ndim < dataset.ndim:
        value = value[None]
    value = np.ascontiguousarray(value, dtype=dataset.dtype)
    dims = dataset.id.get_space().get_simple_extent_dims()
    k, rows = dims[0], value.shape[0]
    if value.shape[1:] != dims[1:]:
        raise ValueError(f"cannot append rows of shape {value.shape[1:]} to {dataset.name} (rows of shape {dims[1:]})")
    dataset.id.set_extent((k + rows,) + dims[1:])
    if rows == 0:
        return
    space = dataset.id.get_space()
    space.select_hyperslab((k,) + (0,) * (value.ndim - 1), value.shape)
    dataset.id.write(h5py.h5s.create_simple(value.shape), space, value)


def _contiguous(group, name, value):
    """A contiguous dataset holding ``value`` (what ``group.create_dataset(name, data=value)`` makes,
    through the HDF5 calls directly: a restart state writes a few dozen of them every frame)."""
    value = np.ascontiguousarray(value)
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_obj_track_times(False)  # as h5py: no time stamps, the same bytes for the same data
    lcpl = h5py.h5p.create(h5py.h5p.LINK_CREATE)
    lcpl.set_char_encoding(h5py.h5t.CSET_UTF8)
    dataset = h5py.h5d.create(group.id, name.encode(), h5py.h5t.py_create(value.dtype, logical=True),
                              h5py.h5s.create_simple(value.shape), dcpl=dcpl, lcpl=lcpl)
    if value.size:
        dataset.write(h5py.h5s.ALL, h5py.h5s.ALL, value)


#: the time series of a frame, in order: their ``step`` and ``time`` are one pair of datasets
FRAME_SERIES = ("particles/all/position", "particles/all/velocity", "particles/all/angular_velocity", "contacts")


def _share_sampling(group, owner):
    """Make ``group``'s ``step`` and ``time`` hard links to those of ``owner`` (H5MD lets the time
    series of one sampling share them; a reader sees the same datasets under both names)."""
    group["step"] = owner["step"]
    group["time"] = owner["time"]


def sampling_owners(groups) -> list:
    """The names of ``groups`` (name -> h5py group, in order) whose ``step`` dataset is their own and
    not a hard link to an earlier group's: the series a writer appends steps and times to."""
    owners, seen = [], []
    for name, group in groups.items():
        step = group["step"]
        if not any(step == other for other in seen):
            owners.append(name)
            seen.append(step)
    return owners


def dataset_of(f, path, datasets=None):
    """The dataset ``f[path]``, kept in the dict ``datasets`` (path -> h5py Dataset) for the next
    call: a writer looks each dataset up once, not at every frame (a look-up costs about as much as
    the append itself). None: looked up every time."""
    if datasets is None:
        return f[path]
    dataset = datasets.get(path)
    if dataset is None:
        dataset = datasets[path] = f[path]
    return dataset


def append_frame_rows(f, owners, step, time, series: dict, contact_columns: dict, datasets=None):
    """Append one frame: ``series`` {"position": (N, 2), "velocity": (N, 2), "angular_velocity": (N,)},
    the contact rows ``contact_columns`` ({name: (C,)}, empty for no contacts) and the new offset; step
    and time go to the series in ``owners`` (:func:`sampling_owners` of :data:`FRAME_SERIES`) only.
    ``datasets``: the writer's dict of the datasets it has looked up (:func:`dataset_of`)."""
    for name, value in series.items():
        group = f"particles/all/{name}"
        if group in owners:
            _append(dataset_of(f, f"{group}/step", datasets), [step])
            _append(dataset_of(f, f"{group}/time", datasets), [time])
        _append(dataset_of(f, f"{group}/value", datasets), value)
    for name, value in contact_columns.items():
        _append(dataset_of(f, f"contacts/{name}", datasets), np.asarray(value, dtype=CONTACT_COLUMNS[name]))
    if "contacts" in owners:
        _append(dataset_of(f, "contacts/step", datasets), [step])
        _append(dataset_of(f, "contacts/time", datasets), [time])
    _append(dataset_of(f, "contacts/offset", datasets), [dataset_of(f, "contacts/i", datasets).shape[0]])


class ObservableSeries:
    """Appends blocks of rows to the observables of ``/observables``, one resize per dataset and block.

    Observables first written together share one ``step`` and one ``time`` dataset (hard links to
    those of the first of them): a block costs one append per observable plus two. An observable
    that appears later, or a file written before the datasets were shared, keeps its own.
    """

    def __init__(self, group, chunk_rows=256):
        self.group = group
        self.chunk_rows = chunk_rows
        names = list(group)
        self.known = set(names)
        self.owners = set(sampling_owners({name: group[name] for name in names}))
        #: name -> its (step, time, value) datasets, looked up once
        self.datasets = {}

    def append(self, rows: dict):
        """``rows``: {name: (steps (R,), times (R,), values (R,) + shape)}, every name with the same R."""
        shared = None  # an observable created in this block: the next new ones link to its step and time
        for name, (steps, times, values) in rows.items():
            values = np.asarray(values, dtype=np.float64)
            if name not in self.known:
                g = self.group.create_group(name)
                if shared is None:
                    _growable(g, "step", (), np.int64, chunk_rows=self.chunk_rows)
                    _growable(g, "time", (), np.float64, chunk_rows=self.chunk_rows)
                    self.owners.add(name)
                    shared = g
                else:
                    _share_sampling(g, shared)
                _growable(g, "value", values.shape[1:], np.float64,
                          chunk_rows=self.chunk_rows if values.ndim == 1 else 16)
                self.known.add(name)
            if name not in self.datasets:
                g = self.group[name]
                self.datasets[name] = (g["step"], g["time"], g["value"])
            step_dataset, time_dataset, value_dataset = self.datasets[name]
            if name in self.owners:
                _append(step_dataset, np.asarray(steps, dtype=np.int64))
                _append(time_dataset, np.asarray(times, dtype=np.float64))
            _append(value_dataset, values)


def create_layout(f, *, scene_text, parameters: dict, box_size, periodic, shear_rate, static: dict,
                  creator: dict | None = None):
    """Create the empty H5MD layout of a refdem trajectory in the open h5py file ``f``.

    ``parameters``: attributes of /parameters; ``static``: the per-particle datasets of
    /particles/all (``id`` first: its length is N); ``creator``: extra /h5md/creator attributes.
    Used by :class:`TrajectoryWriter` and by the importers of other codes' output.
    """
    f.attrs["frames"] = 0
    h5md = f.create_group("h5md")
    h5md.attrs["version"] = np.array([1, 1])
    group = h5md.create_group("creator")
    group.attrs["name"] = "refdem"
    group.attrs["version"] = __version__
    for key, value in (creator or {}).items():
        group.attrs[key] = value
    params = f.create_group("parameters")
    params.create_dataset("scene", data=scene_text)
    for key, value in parameters.items():
        params.attrs[key] = value
    particles = f.create_group("particles/all")
    box = particles.create_group("box")
    box.attrs["dimension"] = 2
    box.attrs["boundary"] = np.array(["periodic" if p else "none" for p in periodic], dtype="S8")
    box.attrs["shear_rate"] = float(shear_rate)
    box.create_dataset("edges", data=np.asarray(box_size, dtype=float))
    for name, data in static.items():
        data = np.asarray(data)
        particles.create_dataset(name, data=data, chunks=data.shape if data.size else None,
                                 fletcher32=CHECKSUM_FILTER and data.size > 0)
    n = len(static["id"])
    for name, tail in (("position", (n, 2)), ("velocity", (n, 2)), ("angular_velocity", (n,))):
        g = particles.create_group(name)
        if name == "position":
            _growable(g, "step", (), np.int64)
            _growable(g, "time", (), np.float64)
        else:
            _share_sampling(g, particles["position"])
        _growable(g, "value", tail, np.float64)
    contacts = f.create_group("contacts")
    _share_sampling(contacts, particles["position"])
    _append(_growable(contacts, "offset", (), np.int64), [0])
    for name, dtype in CONTACT_COLUMNS.items():
        _growable(contacts, name, (), dtype, chunk_rows=4096)
    f.create_group("observables")


class TrajectoryWriter:
    """Write frames of a :class:`~refdem.engine.simulate.Simulation` to an H5MD file.

    ``append=True`` continues an existing file (restart); otherwise the file is created
    (an existing one is replaced: the command line refuses that unless ``--force``).
    A write failure raises :class:`~refdem.errors.WriteError`; the file then keeps the
    frames committed before it (``committed``). SIGINT and SIGTERM are held back while a
    frame is written, so an interrupt lands between frames.

    Observable rows between frames are kept in memory and written in one block per
    observable with the next frame (or every :attr:`ROWS_PER_BLOCK` rows): a row counts only
    once a frame after it is committed, so nothing a reader sees changes, and one resize per
    block replaces one per row and dataset.
    """

    #: observable rows held in memory before they are written (uncommitted) to the file
    ROWS_PER_BLOCK = 256

    def __init__(self, path, simulation, append=False):
        self.path = Path(path)
        self.file = self.guard = None
        #: observable rows not yet in the file: {name: [(step, time, value), ...]}
        self.pending_rows = {}
        self.pending_count = 0
        self.committed = 0
        #: step of the last committed frame (None before the first)
        self.last_step = None
        if append and _left_open(self.path):
            rebuild_trajectory(self.path)
        try:
            self.file, self.guard = open_guarded(self.path, "r+" if append else "w")
        except InputError:
            raise
        except OSError as exc:
            what = "open" if append else "create"
            reason = exc.strerror if getattr(exc, "strerror", None) else exc
            raise InputError(f"cannot {what} {str(self.path)!r}{' to append' if append else ''}: {reason}") from None
        try:
            if append:
                self._truncate_to_complete()
            else:
                self._create(simulation)
            self.file.attrs[OPEN_MARK] = 1  # reset by close(): a file found marked was not closed by its writer
            self._flush("the file layout")
            #: the frame's series that own their step and time datasets (the others link to them)
            self.frame_owners = sampling_owners({name: self.file[name] for name in FRAME_SERIES})
            self.observables = ObservableSeries(self.file["observables"])
            #: the frame's datasets, looked up once (:func:`dataset_of`)
            self.frame_datasets = {}
        except BaseException:
            self.close()
            raise

    def _create(self, sim):
        scene, state = sim.scene, sim.state
        # Lees-Edwards: the shear rate of the shear stage (0 for walls and plain periodic boxes);
        # the image offset of each row is the observable image_offset
        lees_edwards = scene.shear is not None and scene.walls is None and all(scene.box.periodic)
        create_layout(
            self.file, scene_text=scene.text,
            parameters={"dt": scene.time.dt, "tc_min": scene.time.tc_min, "steps_per_frame": scene.output.every,
                        "frictional": scene.law.frictional, "kn": scene.law.kn, "kt": scene.law.kt,
                        "friction": scene.law.friction},
            box_size=scene.box.size, periodic=scene.box.periodic,
            shear_rate=scene.shear.shear_rate if lees_edwards else 0.0,
            static={"id": state.id, "diameter": 2.0 * state.radius, "mass": state.mass, "wall": state.wall},
        )

    def _truncate_to_complete(self):
        """Drop rows written after the last complete frame (a run killed part-way).

        A frame whose data and restart state were flushed but whose commit was cut off
        (``/restart_next`` or ``/restart`` one frame ahead of ``frames``, checksums matching)
        is complete: it is committed first."""
        f = self.file
        state = find_restart(f, str(self.path))
        frames = int(f.attrs["frames"])
        if state is not None:
            name, attrs = state
            # a file from before the two-phase commit has no "frame" attribute: its restart
            # state belongs to its last frame
            if int(attrs.get("frame", frames - 1)) == frames:  # flushed, not committed: commit it now
                frames += 1
                f.attrs["observable_rows"] = int(attrs["observable_rows"])
                f.attrs["frames"] = frames
            if name != "restart":
                if "restart" in f:
                    del f["restart"]
                f.move(name, "restart")
        if "restart_next" in f:
            del f["restart_next"]
        rows = int(f.attrs.get("observable_rows", frames))
        for name in ("position", "velocity", "angular_velocity"):
            for part in ("step", "time", "value"):
                f["particles/all"][name][part].resize(frames, axis=0)
        contacts = f["contacts"]
        for part in ("step", "time"):
            contacts[part].resize(frames, axis=0)
        contacts["offset"].resize(frames + 1, axis=0)
        end = int(contacts["offset"][frames])
        for name in CONTACT_COLUMNS:
            contacts[name].resize(end, axis=0)
        for g in f["observables"].values():
            for part in ("step", "time", "value"):
                g[part].resize(rows, axis=0)
        self.committed = frames
        self.last_step = int(f["particles/all/position/step"][frames - 1]) if frames else None

    def _flush(self, what):
        """Flush; raise :class:`WriteError` if any write since the last check failed."""
        self.file.flush()
        if self.guard is not None and self.guard.error is not None:
            raise WriteError(f"cannot write {what} to {str(self.path)!r}: {_failure_reason(self.guard.error)}; "
                             f"the file keeps its {self.committed} complete frames", path=self.path,
                             frames=self.committed)

    def write_observables(self, sim, observables: dict, flush=False):
        """Add one row of every observable (between frames: cheap time series); written with the next frame."""
        self._keep_row(sim, observables)
        if flush or self.pending_count >= self.ROWS_PER_BLOCK:
            with hold_signals():
                self._write_pending_rows()
                if flush:
                    self._flush(f"observables of step {sim.state.step}")

    def _keep_row(self, sim, observables):
        step, time = sim.state.step, sim.state.time
        for name, value in observables.items():
            self.pending_rows.setdefault(name, []).append((step, time, np.array(value, dtype=float)))
        self.pending_count += 1

    def _write_pending_rows(self):
        """Append the rows kept in memory, one block per observable and dataset."""
        self.observables.append({name: ([step for step, _, _ in rows], [time for _, time, _ in rows],
                                        np.stack([value for _, _, value in rows]))
                                 for name, rows in self.pending_rows.items()})
        self.pending_rows, self.pending_count = {}, 0

    def write_frame(self, sim, observables: dict):
        """Append the current frame (state, contacts, observables) and its restart state; flush; commit; flush."""
        if self.guard is not None and self.guard.error is not None:
            self._flush(f"frame {self.committed}")
        with hold_signals():
            try:
                self._write_frame(sim, observables)
            except (OSError, RuntimeError, ValueError, KeyError):
                # after a dropped write HDF5 may read back what never reached the disk: the write failure is the cause
                if self.guard is not None and self.guard.error is not None and not isinstance(sys.exc_info()[1],
                                                                                              WriteError):
                    self._flush(f"frame {self.committed} (step {sim.state.step})")
                raise

    def _write_frame(self, sim, observables):
        f, state = self.file, sim.state
        frame = self.committed
        rows_before = int(f.attrs.get("observable_rows", frame))
        table = sim.contacts
        columns = {}
        if sim.scene.output.contacts:
            columns = {"i": table.i, "j": table.j, "overlap": table.overlap, "force_n": table.force_n,
                       "force_t": table.force_t, "spring_t": table.spring_t, "sliding": table.sliding}
        append_frame_rows(f, self.frame_owners, state.step, state.time,
                          {"position": state.position, "velocity": state.velocity, "angular_velocity": state.omega},
                          columns, self.frame_datasets)
        self._keep_row(sim, observables)
        self._write_pending_rows()
        rows = int(dataset_of(f, "observables/kinetic_energy/step", self.frame_datasets).shape[0])
        end = int(dataset_of(f, "contacts/i", self.frame_datasets).shape[0])
        start = int(dataset_of(f, "contacts/offset", self.frame_datasets)[frame]) if end else 0
        written = [np.asarray(value, dtype=CONTACT_COLUMNS[name]) for name, value in columns.items()] \
            if sim.scene.output.contacts else [np.zeros(0, dtype) for dtype in CONTACT_COLUMNS.values()]
        crc = checksum(*_frame_parts(state.step, state.position, state.velocity, state.omega, (start, end), written))
        # the frame's data reaches the file before its restart state exists: a restart state on disk
        # (which makes the frame count) implies all of the frame's rows, observables included
        self._flush(f"frame {frame} (step {state.step})")
        # the restart state is written into a group no path leads to yet, and flushed, before it is
        # linked as /restart_next: a cut flush cannot leave /restart_next with objects that never
        # reached the disk (deleting those would make HDF5 free space twice when the file is appended to)
        written = self._write_restart(sim, frame, rows_before, rows, crc)
        self._flush(f"frame {frame} (step {state.step})")
        if "restart_next" in f:
            del f["restart_next"]
        f["restart_next"] = written
        self._flush(f"frame {frame} (step {state.step})")
        # commit: the restart state becomes /restart, the frame counts
        if "restart" in f:
            del f["restart"]
        f.move("restart_next", "restart")
        f.attrs["observable_rows"] = rows
        f.attrs["frames"] = frame + 1
        self._flush(f"frame {frame} (step {state.step})")
        self.committed = frame + 1
        self.last_step = int(state.step)

    def _write_restart(self, sim, frame, rows_before, rows, frame_crc):
        """The restart state of frame ``frame`` in a new anonymous group (linked by the caller)."""
        g = h5py.Group(h5py.h5g.create(self.file.id, None))
        data = sim.restart_data()
        arrays, attrs = {}, {}
        for name, value in data.items():
            if isinstance(value, np.ndarray):
                _contiguous(g, name, value)
                arrays[name] = value
            else:
                attrs[name] = value
        attrs.update(frame=frame, observable_rows_before=rows_before, observable_rows=rows, frame_checksum=frame_crc)
        for name, value in attrs.items():
            g.attrs[name] = value
        g.attrs["checksum"] = restart_checksum(g, arrays, attrs)
        return g

    def close(self):
        """Close the file (after a write failure the remaining writes are dropped, never an HDF5 error)."""
        file, guard = self.file, self.guard
        self.file = self.guard = None
        try:
            if file is not None:
                with hold_signals():
                    if guard is None or guard.error is None:
                        file.attrs[OPEN_MARK] = 0
                    file.close()
        finally:
            if guard is not None:
                guard.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _frame_parts(step, position, velocity, omega, offsets, contact_columns):
    """What a frame checksum covers, in order: the step, the particle arrays, the contact offsets and rows."""
    step = np.int64(step)
    return [step, position, step, velocity, step, omega, np.asarray(offsets, dtype=np.int64), *contact_columns]


def frame_checksum(f, frame, rows_before=None, rows=None) -> int:
    """CRC-32 of frame ``frame`` of an open trajectory as stored: its step, positions, velocities,
    angular velocities, contact offsets and contact rows (``_frame_parts``; the writer computes the
    same from memory). Observables are covered by the fletcher32 filter only."""
    particles = f["particles/all"]
    offset = f["contacts/offset"][frame:frame + 2]
    lo, hi = int(offset[0]), int(offset[1])
    steps = {int(particles[name]["step"][frame]) for name in ("position", "velocity", "angular_velocity")}
    if len(steps) != 1:
        return -1
    return checksum(*_frame_parts(steps.pop(), particles["position/value"][frame], particles["velocity/value"][frame],
                                  particles["angular_velocity/value"][frame], (lo, hi),
                                  [f["contacts"][name][lo:hi] for name in CONTACT_COLUMNS]))


def restart_checksum(group, arrays=None, attrs=None) -> int:
    """CRC-32 of a restart group: its dataset names and data, then its attributes but ``checksum``
    (as text). ``arrays`` and ``attrs``: the same from memory (the writer's), in place of reading
    them back."""
    names = sorted(group) if arrays is None else sorted(arrays)
    parts = [np.frombuffer(name.encode(), np.uint8) for name in names]
    parts += [group[name][()] if arrays is None else np.asarray(arrays[name]) for name in names]
    if attrs is None:
        attrs = {k: group.attrs[k] for k in group.attrs if k != "checksum"}
    parts.append(np.frombuffer(repr(sorted((k, _plain(v)) for k, v in attrs.items())).encode(), np.uint8))
    return checksum(*parts)


def _plain(value):
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def restart_problem(f, name, frames):
    """Why the restart group ``name`` of an open file cannot continue the file, or None.

    A usable state belongs to frame ``frames - 1`` (committed) or ``frames`` (flushed, commit
    cut off), has its own checksum right and matches that frame's checksum and step."""
    try:
        g = f[name]
        attrs = {k: g.attrs[k] for k in g.attrs}
        if "checksum" not in attrs:  # a file of an older refdem: the step check only
            if frames and int(attrs["step"]) == int(f["particles/all/position/step"][frames - 1]):
                return None
            return f"/{name} (step {int(attrs['step'])}) is not the state of the last complete frame"
        if int(restart_checksum(g)) != int(attrs["checksum"]):
            return f"/{name} is damaged (its checksum does not match its data)"
        frame = int(attrs["frame"])
        if frame not in (frames - 1, frames):
            return f"/{name} belongs to frame {frame}, the file has {frames} complete frames"
        if f["particles/all/position/value"].shape[0] <= frame or f["contacts/offset"].shape[0] <= frame + 1:
            return f"/{name} belongs to frame {frame}, whose data is not in the file"
        if int(f["particles/all/position/step"][frame]) != int(attrs["step"]):
            return f"/{name} (step {int(attrs['step'])}) does not match frame {frame}"
        if int(frame_checksum(f, frame)) != int(attrs["frame_checksum"]):
            return f"/{name} does not match the data of frame {frame} (frame checksum)"
    except (OSError, KeyError, ValueError, RuntimeError, TypeError) as exc:
        return f"/{name} cannot be read ({type(exc).__name__}: {str(exc).splitlines()[0][:80] if str(exc) else ''})"
    return None


def find_restart(f, path="the file"):
    """(group name, attributes) of the restart state that continues an open file, or raise InputError.

    Of two usable states (``/restart`` and ``/restart_next``) the one of the later frame wins.

    None for a file without any restart group (an imported trajectory)."""
    names = [name for name in ("restart", "restart_next") if name in f]
    if not names:
        return None
    frames = int(f.attrs.get("frames", 0))
    problems, usable = [], []
    for name in names:
        problem = restart_problem(f, name, frames)
        if problem is None:
            g = f[name]
            usable.append((int(g.attrs.get("frame", frames - 1)), name, {k: g.attrs[k] for k in g.attrs}))
        else:
            problems.append(problem)
    if usable:  # the most advanced state that matches a complete frame
        _, name, attrs = max(usable, key=lambda item: item[0])
        return name, attrs
    raise InputError(f"{path!r}: no usable restart state: {'; '.join(problems)} "
                     f"(refdem verify {path} tells what is usable)")


#: root attribute: 1 while a writer has the file open, 0 once it closed it
OPEN_MARK = "open_for_writing"


def _left_open(path) -> bool:
    """Whether the trajectory at ``path`` was left open by its writer (a killed run: a flush may have
    been cut, leaving metadata that reads but that HDF5 cannot change). False while another
    process holds the file (a running job; opening it then says so)."""
    import fcntl

    try:
        with open(path, "rb") as fh:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
    except OSError:
        return False
    try:
        with Trajectory(path) as traj:
            return int(traj.file.attrs.get(OPEN_MARK, 0)) == 1
    except InputError:
        return False  # the append itself reports what is wrong with the file


def _raise_rebuild_error(guard, path, part, frames):
    """A :class:`WriteError` if a write of the rebuild failed (a full disk)."""
    if guard.error is not None:
        raise WriteError(f"cannot rewrite {str(path)!r} (left open by a killed run) before appending to it: "
                         f"{str(part)!r}: {_failure_reason(guard.error)}; {str(path)!r} is unchanged", path=path,
                         frames=frames) from None


def rebuild_trajectory(path, block_frames=64):
    """Rewrite a trajectory left open by a killed run from what it holds that counts: its layout
    made anew (:func:`create_layout`), its complete frames, observable rows and contact rows, and
    the restart state that continues it (as ``/restart``), through ``PATH.rebuild`` renamed over
    ``path`` at the end (a failure leaves ``path`` as it was).

    A flush cut part-way leaves HDF5 metadata that reads but that HDF5 may refuse to change
    (resizing a dataset, deleting a link): appending in place could then fail, or damage the
    file further. Everything read here is checked (fletcher32, the restart checksums)."""
    path = Path(path)
    part = path.with_name(path.name + ".rebuild")
    with Trajectory(path) as traj:
        f = traj.file
        frames, rows = traj.n_frames, traj.observable_rows
        found = find_restart(f, str(path))
        new, guard = open_guarded(part, "w")
        try:
            box = f["particles/all/box"]
            creator = {k: v for k, v in f["h5md/creator"].attrs.items() if k not in ("name", "version")}
            create_layout(new, scene_text=traj.scene_text, parameters=dict(f["parameters"].attrs),
                          box_size=box["edges"][()], periodic=[_plain(v) == "periodic" for v in box.attrs["boundary"]],
                          shear_rate=float(box.attrs.get("shear_rate", 0.0)),
                          static={name: f["particles/all"][name][()] for name in ("id", "diameter", "mass", "wall")},
                          creator=creator)
            offset = traj.read("contacts/offset", slice(0, frames + 1))
            owners = sampling_owners({name: new[name] for name in FRAME_SERIES})
            for lo in range(0, frames, block_frames):
                hi = min(lo + block_frames, frames)
                steps = traj.read("particles/all/position/step", slice(lo, hi))
                times = traj.read("particles/all/position/time", slice(lo, hi))
                for name in ("position", "velocity", "angular_velocity"):
                    _append(new[f"particles/all/{name}/value"], traj.read(f"particles/all/{name}/value", slice(lo, hi)))
                for series in owners:
                    _append(new[f"{series}/step"], steps)
                    _append(new[f"{series}/time"], times)
                c_lo, c_hi = int(offset[lo]), int(offset[hi])
                for name in CONTACT_COLUMNS:
                    _append(new[f"contacts/{name}"], traj.read(f"contacts/{name}", slice(c_lo, c_hi)))
                _append(new["contacts/offset"], offset[lo + 1:hi + 1])
            series = ObservableSeries(new["observables"])
            names = list(f["observables"])
            whole = [name for name in names if f[f"observables/{name}/step"].shape[0] >= rows]
            for group in [whole] + [[name] for name in names if name not in whole]:
                if group:
                    n = min(rows, *(f[f"observables/{name}/step"].shape[0] for name in group))
                    series.append({name: (traj.read(f"observables/{name}/step", slice(0, n)),
                                          traj.read(f"observables/{name}/time", slice(0, n)),
                                          traj.read(f"observables/{name}/value", slice(0, n))) for name in group})
            if found is not None:
                f.copy(f[found[0]], new, name="restart")
            for key, value in f.attrs.items():
                new.attrs[key] = value
            new.attrs["frames"] = frames
            new.attrs["observable_rows"] = rows
            new.attrs[OPEN_MARK] = 0
            new.flush()
            _raise_rebuild_error(guard, path, part, frames)
        except BaseException as exc:
            new.close()
            guard.close()
            part.unlink(missing_ok=True)
            if not isinstance(exc, WriteError):
                # after a dropped write HDF5 may read back what never reached the disk: the write failure is the cause
                _raise_rebuild_error(guard, path, part, frames)
            raise
        new.close()
        guard.close()
    os.replace(part, path)


class hold_signals:
    """Hold interrupts back while a frame is written: a handler that calls :func:`defer_signal` (the
    command line's SIGINT/SIGTERM handler does) records the signal instead of raising, and it is
    raised as :class:`~refdem.errors.Interrupted` when the outermost block ends (the frame is then
    complete). Python runs signal handlers in the main thread, whatever thread the signal hit."""

    depth = 0
    pending = None

    def __enter__(self):
        hold_signals.depth += 1
        return self

    def __exit__(self, *exc):
        hold_signals.depth -= 1
        if hold_signals.depth == 0 and hold_signals.pending is not None:
            signum, hold_signals.pending = hold_signals.pending, None
            if exc[0] is None:
                from refdem.errors import Interrupted

                raise Interrupted(signum)


def defer_signal(signum) -> bool:
    """Record ``signum`` if a frame is being written (True: the caller must not raise now)."""
    if hold_signals.depth > 0:
        hold_signals.pending = signum
        return True
    return False


class Trajectory:
    """Read a refdem H5MD trajectory. Every problem with the file is an :class:`InputError`.

    >>> # traj = Trajectory("out.h5"); traj.n_frames; traj.position(0); traj.contacts(0)["i"]
    """

    def __init__(self, path):
        self.path = Path(path)
        #: (bytes in the file, bytes the file should have) when its tail was lost, else None
        self.truncated = None
        self._guard = None
        if not self.path.exists():
            raise InputError(f"no such file: {str(self.path)!r}")
        eoa = superblock_eoa(self.path)
        if eoa is not None and self.path.stat().st_size > eoa:
            # a stale end of allocation (a flush cut before the superblock): objects past it are read
            # through the guard whether or not the layout's own groups lie past it
            self.file = self._open_truncated()
        else:
            try:
                self.file = h5py.File(self.path, "r")
            except OSError:
                self.file = self._open_truncated()
        try:
            self._check_layout()
        except BaseException:
            self.close()
            raise

    def _open_truncated(self):
        """Open a file whose tail was lost (its size is below the superblock's end of allocation):
        the lost bytes read as zeros; frames with data there are not counted (:meth:`_readable_frames`)."""
        eoa = superblock_eoa(self.path)
        size = self.path.stat().st_size
        if eoa is not None:
            # a lost tail (size < eoa) reads as zeros; objects past a stale end of allocation (a flush cut
            # after the objects were written but before the superblock) become addressable
            guard = GuardedFile(self.path, size=eoa, readonly=True, eoa=max(eoa, size))
            try:
                f = h5py.File(guard, "r")
            except (OSError, RuntimeError, ValueError):
                guard.close()
            else:
                self._guard = guard
                self.truncated = (size, eoa) if size < eoa else None
                return f
        raise InputError(f"{str(self.path)!r} is not a readable HDF5 file (truncated, not HDF5, or still open "
                         "for writing by a running job)") from None

    def _check_layout(self):
        try:
            for required in ("h5md", "particles/all/position/value", "contacts/offset", "parameters/scene",
                             "observables"):
                if required not in self.file:
                    raise InputError(f"{str(self.path)!r} is not a refdem trajectory: /{required} is missing")
            self.n_frames = int(self.file.attrs.get("frames", 0))
            #: rows of the observables up to the last complete frame
            self.observable_rows = int(self.file.attrs.get("observable_rows", self.n_frames))
            if self.file["particles/all/position/value"].shape[0] < self.n_frames:
                raise InputError(f"{str(self.path)!r} is truncated: fewer position frames than recorded")
            if self.truncated is not None:
                self.n_frames = self._readable_frames(self.n_frames)
            else:
                self._count_flushed_frame()
        except (OSError, RuntimeError, KeyError, ValueError) as exc:
            if self.truncated is not None:
                raise InputError(f"{str(self.path)!r} is not a readable HDF5 file: it lost its last "
                                 f"{self.truncated[1] - self.truncated[0]} bytes ({_first_line(exc)})") from None
            raise InputError(f"{str(self.path)!r} is damaged: {_first_line(exc)} (refdem verify tells what is "
                             "usable)") from None
        except InputError as exc:
            if self.truncated is not None:
                raise InputError(f"{str(self.path)!r} is not a readable HDF5 file: it lost its last "
                                 f"{self.truncated[1] - self.truncated[0]} bytes ({exc})") from None
            raise

    def _count_flushed_frame(self):
        """A run cut after a frame's restart state was flushed, before its commit, leaves that frame
        complete (its data and a restart state whose checksums match it are on disk) but not yet
        counted in ``frames``: count it, as appending does (:meth:`TrajectoryWriter._truncate_to_complete`)."""
        for name in ("restart", "restart_next"):
            if name in self.file and int(self.file[name].attrs.get("frame", -1)) == self.n_frames:
                if restart_problem(self.file, name, self.n_frames) is None:
                    self.observable_rows = int(self.file[name].attrs["observable_rows"])
                    self.n_frames += 1
                    return

    def _readable_frames(self, frames):
        """The frames of a truncated file whose chunks all lie inside the bytes that are left."""
        size = self.truncated[0]
        ok = frames
        for name in ("position", "velocity", "angular_velocity"):
            for part in ("value", "step", "time"):
                ok = min(ok, _rows_inside(self.file["particles/all"][name][part], ok, size))
        ok = min(ok, _rows_inside(self.file["contacts/offset"], ok + 1, size) - 1)
        if ok > 0:
            end = int(self.file["contacts/offset"][ok])
            for name in CONTACT_COLUMNS:
                inside = _rows_inside(self.file["contacts"][name], end, size)
                while ok > 0 and int(self.file["contacts/offset"][ok]) > inside:
                    ok -= 1
        return max(ok, 0)

    def read(self, name, selection=()):
        """``self.file[name][selection]``; a damaged dataset (checksum, lost chunk) is an InputError naming it."""
        try:
            return self.file[name][selection]
        except (OSError, RuntimeError, ValueError, KeyError) as exc:
            raise InputError(f"{str(self.path)!r}: /{name} cannot be read: {_first_line(exc)} (the file is "
                             "damaged; refdem verify tells what is usable)") from None

    def close(self):
        if getattr(self, "file", None) is not None:
            self.file.close()
            self.file = None
        if self._guard is not None:
            self._guard.close()
            self._guard = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _frame(self, k):
        if not -self.n_frames <= k < self.n_frames:
            raise InputError(f"frame {k} is out of range: {str(self.path)!r} has {self.n_frames} frames")
        return k % self.n_frames

    @property
    def scene_text(self) -> str:
        value = self.read("parameters/scene")
        return value.decode() if isinstance(value, bytes) else str(value)

    @property
    def steps(self):
        return self.read("particles/all/position/step", slice(0, self.n_frames))

    @property
    def times(self):
        return self.read("particles/all/position/time", slice(0, self.n_frames))

    @property
    def box_size(self):
        return tuple(float(v) for v in self.file["particles/all/box/edges"][()])

    @property
    def periodic(self):
        return tuple(bool(b == b"periodic") for b in self.file["particles/all/box"].attrs["boundary"])

    def particle_array(self, name):
        if name not in self.file["particles/all"]:
            raise InputError(f"{str(self.path)!r} has no /particles/all/{name}")
        return self.read(f"particles/all/{name}")

    def position(self, k):
        return self.read("particles/all/position/value", self._frame(k))

    def velocity(self, k):
        return self.read("particles/all/velocity/value", self._frame(k))

    def angular_velocity(self, k):
        return self.read("particles/all/angular_velocity/value", self._frame(k))

    def contacts(self, k) -> dict:
        """Contact table of frame k: dict of columns (see ``CONTACT_COLUMNS``)."""
        k = self._frame(k)
        offset = self.read("contacts/offset", slice(k, k + 2))
        lo, hi = int(offset[0]), int(offset[1])
        return {name: self.read(f"contacts/{name}", slice(lo, hi)) for name in CONTACT_COLUMNS}

    def observable_names(self):
        try:
            return sorted(self.file["observables"].keys())
        except (OSError, RuntimeError, ValueError, KeyError) as exc:
            raise InputError(f"{str(self.path)!r}: /observables cannot be read: {_first_line(exc)} (the file is "
                             "damaged; refdem verify tells what is usable)") from None

    def observable(self, name):
        """(step, time, value) arrays of an observable: every row written up to the last complete frame.

        Observables may be written more often than frames ([output].observe_every)."""
        if name not in self.file["observables"]:
            raise InputError(f"{str(self.path)!r} has no observable {name!r} (has: {', '.join(self.observable_names())})")
        rows = self.observable_rows
        if self.truncated is not None:  # rows up to the last readable frame
            steps = self.read(f"observables/{name}/step", slice(0, rows))
            rows = int(np.searchsorted(steps, self.steps[-1], side="right")) if self.n_frames else 0
        return tuple(self.read(f"observables/{name}/{part}", slice(0, rows)) for part in ("step", "time", "value"))

    def frame_observable(self, name):
        """An observable at the frames only (rows whose step is a frame step)."""
        step, time, value = self.observable(name)
        keep = np.isin(step, self.steps)
        return step[keep], time[keep], value[keep]

    def restart_state(self):
        """(data, frame): the restart state that continues this file and the index of its frame.

        ``frame`` is ``n_frames - 1``, or ``n_frames`` when the run was cut off between writing a
        frame and committing it (appending commits it). An InputError names why no state fits."""
        if self.truncated is not None:
            raise InputError(f"{str(self.path)!r} lost its last {self.truncated[1] - self.truncated[0]} bytes: it "
                             "cannot be continued (refdem verify tells which frames are usable)")
        found = find_restart(self.file, str(self.path))
        if found is None:
            raise InputError(f"{str(self.path)!r} has no /restart group: it cannot be continued")
        name, attrs = found
        g = self.file[name]
        data = {key: self.read(f"{name}/{key}") for key in g}
        data.update(attrs)
        frame = int(attrs.get("frame", self.n_frames - 1))
        if self.n_frames == 0 and frame < 0:
            raise InputError(f"{str(self.path)!r} has no complete frame: it cannot be continued")
        return data, frame

    def restart_data(self) -> dict:
        """The restart state (datasets and attributes) that continues this file (see :meth:`restart_state`)."""
        return self.restart_state()[0]


def _first_line(exc) -> str:
    text = str(exc).strip()
    return (text.splitlines()[0] if text else type(exc).__name__)[:160]


def _rows_inside(dataset, rows, size) -> int:
    """How many of the first ``rows`` rows of a chunked dataset lie in chunks inside the first ``size`` bytes."""
    if dataset.chunks is None:
        offset = dataset.id.get_offset()
        return rows if offset is None or offset + dataset.id.get_storage_size() <= size else 0
    per = dataset.chunks[0]
    for c in range((rows + per - 1) // per):
        info = dataset.id.get_chunk_info_by_coord((c * per,) + (0,) * (dataset.ndim - 1))
        if info.byte_offset is None or info.byte_offset + info.size > size:
            return c * per
    return rows
