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

The number of complete frames is the attribute ``frames`` of the root group, written last
in each frame, after which the file is flushed: a run killed part-way leaves every
completed frame readable.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from . import __version__
from .errors import InputError

CONTACT_COLUMNS = {
    "i": np.int64, "j": np.int64, "overlap": np.float64, "force_n": np.float64,
    "force_t": np.float64, "spring_t": np.float64, "sliding": np.int8,
}


def _growable(group, name, shape_tail, dtype, chunk_rows=1):
    return group.create_dataset(name, shape=(0, *shape_tail), maxshape=(None, *shape_tail), dtype=dtype,
                                chunks=(chunk_rows, *shape_tail) if shape_tail else (max(chunk_rows, 1024),))


def _append(dataset, value):
    value = np.asarray(value)
    k = dataset.shape[0]
    rows = value.shape[0] if value.ndim == dataset.ndim else 1
    dataset.resize(k + rows, axis=0)
    dataset[k:k + rows] = value if value.ndim == dataset.ndim else value[None]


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
        particles.create_dataset(name, data=data)
    n = len(static["id"])
    for name, tail in (("position", (n, 2)), ("velocity", (n, 2)), ("angular_velocity", (n,))):
        g = particles.create_group(name)
        _growable(g, "step", (), np.int64)
        _growable(g, "time", (), np.float64)
        _growable(g, "value", tail, np.float64)
    contacts = f.create_group("contacts")
    _growable(contacts, "step", (), np.int64)
    _growable(contacts, "time", (), np.float64)
    _append(_growable(contacts, "offset", (), np.int64), [0])
    for name, dtype in CONTACT_COLUMNS.items():
        _growable(contacts, name, (), dtype, chunk_rows=4096)
    f.create_group("observables")


class TrajectoryWriter:
    """Write frames of a :class:`~refdem.simulate.Simulation` to an H5MD file.

    ``append=True`` continues an existing file (restart); otherwise the file is created
    (an existing one is replaced).
    """

    def __init__(self, path, simulation, append=False):
        self.path = Path(path)
        if append:
            try:
                self.file = h5py.File(self.path, "r+")
            except OSError as exc:
                raise InputError(f"cannot open {str(self.path)!r} to append: {exc}") from None
            self._truncate_to_complete()
            return
        try:
            self.file = h5py.File(self.path, "w")
        except OSError as exc:
            raise InputError(f"cannot create {str(self.path)!r}: {exc}") from None
        self._create(simulation)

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
        """Drop rows written after the last complete frame (a run killed part-way)."""
        f = self.file
        frames = int(f.attrs["frames"])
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

    def write_observables(self, sim, observables: dict, flush=False):
        """Append one row of every observable (between frames: cheap time series)."""
        state = sim.state
        obs = self.file["observables"]
        for name, value in observables.items():
            value = np.asarray(value, dtype=float)
            if name not in obs:
                g = obs.create_group(name)
                _growable(g, "step", (), np.int64, chunk_rows=256)
                _growable(g, "time", (), np.float64, chunk_rows=256)
                _growable(g, "value", value.shape, np.float64, chunk_rows=256 if value.ndim == 0 else 16)
            g = obs[name]
            _append(g["step"], [state.step])
            _append(g["time"], [state.time])
            _append(g["value"], value)
        if flush:
            self.file.flush()

    def write_frame(self, sim, observables: dict):
        """Append the current frame (state, contacts, observables) and the restart state; flush."""
        f, state = self.file, sim.state
        for name, value in (("position", state.position), ("velocity", state.velocity),
                            ("angular_velocity", state.omega)):
            g = f["particles/all"][name]
            _append(g["step"], [state.step])
            _append(g["time"], [state.time])
            _append(g["value"], value)
        self.write_observables(sim, observables)
        contacts = f["contacts"]
        table = sim.contacts
        if sim.scene.output.contacts:
            columns = {"i": table.i, "j": table.j, "overlap": table.overlap, "force_n": table.force_n,
                       "force_t": table.force_t, "spring_t": table.spring_t, "sliding": table.sliding}
            for name, value in columns.items():
                _append(contacts[name], np.asarray(value, dtype=CONTACT_COLUMNS[name]))
        _append(contacts["step"], [state.step])
        _append(contacts["time"], [state.time])
        _append(contacts["offset"], [contacts["i"].shape[0]])
        self._write_restart(sim)
        f.attrs["observable_rows"] = int(f["observables/kinetic_energy/step"].shape[0])
        f.attrs["frames"] = int(f.attrs["frames"]) + 1
        f.flush()

    def _write_restart(self, sim):
        f = self.file
        if "restart" in f:
            del f["restart"]
        g = f.create_group("restart")
        for name, value in sim.restart_data().items():
            if isinstance(value, np.ndarray):
                g.create_dataset(name, data=value)
            else:
                g.attrs[name] = value

    def close(self):
        if self.file:
            self.file.close()
            self.file = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class Trajectory:
    """Read a refdem H5MD trajectory. Every problem with the file is an :class:`InputError`.

    >>> # traj = Trajectory("out.h5"); traj.n_frames; traj.position(0); traj.contacts(0)["i"]
    """

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise InputError(f"no such file: {str(self.path)!r}")
        try:
            self.file = h5py.File(self.path, "r")
        except OSError:
            raise InputError(f"{str(self.path)!r} is not a readable HDF5 file (truncated, not HDF5, or still open "
                             "for writing by a running job)") from None
        for required in ("h5md", "particles/all/position/value", "contacts/offset", "parameters/scene"):
            if required not in self.file:
                raise InputError(f"{str(self.path)!r} is not a refdem trajectory: /{required} is missing")
        self.n_frames = int(self.file.attrs.get("frames", 0))
        if self.file["particles/all/position/value"].shape[0] < self.n_frames:
            raise InputError(f"{str(self.path)!r} is truncated: fewer position frames than recorded")

    def close(self):
        self.file.close()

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
        value = self.file["parameters/scene"][()]
        return value.decode() if isinstance(value, bytes) else str(value)

    @property
    def steps(self):
        return self.file["particles/all/position/step"][: self.n_frames]

    @property
    def times(self):
        return self.file["particles/all/position/time"][: self.n_frames]

    @property
    def box_size(self):
        return tuple(float(v) for v in self.file["particles/all/box/edges"][()])

    @property
    def periodic(self):
        return tuple(bool(b == b"periodic") for b in self.file["particles/all/box"].attrs["boundary"])

    def particle_array(self, name):
        return self.file["particles/all"][name][()]

    def position(self, k):
        return self.file["particles/all/position/value"][self._frame(k)]

    def velocity(self, k):
        return self.file["particles/all/velocity/value"][self._frame(k)]

    def angular_velocity(self, k):
        return self.file["particles/all/angular_velocity/value"][self._frame(k)]

    def contacts(self, k) -> dict:
        """Contact table of frame k: dict of columns (see ``CONTACT_COLUMNS``)."""
        k = self._frame(k)
        offset = self.file["contacts/offset"]
        lo, hi = int(offset[k]), int(offset[k + 1])
        return {name: self.file["contacts"][name][lo:hi] for name in CONTACT_COLUMNS}

    def observable_names(self):
        return sorted(self.file["observables"].keys())

    def observable(self, name):
        """(step, time, value) arrays of an observable: every row written up to the last complete frame.

        Observables may be written more often than frames ([output].observe_every)."""
        if name not in self.file["observables"]:
            raise InputError(f"{str(self.path)!r} has no observable {name!r} (has: {', '.join(self.observable_names())})")
        g = self.file["observables"][name]
        rows = int(self.file.attrs.get("observable_rows", self.n_frames))
        return g["step"][:rows], g["time"][:rows], g["value"][:rows]

    def frame_observable(self, name):
        """An observable at the frames only (rows whose step is a frame step)."""
        step, time, value = self.observable(name)
        keep = np.isin(step, self.steps)
        return step[keep], time[keep], value[keep]

    def restart_data(self) -> dict:
        if "restart" not in self.file:
            raise InputError(f"{str(self.path)!r} has no /restart group: it cannot be continued")
        g = self.file["restart"]
        data = {name: g[name][()] for name in g}
        data.update({name: g.attrs[name] for name in g.attrs})
        return data
