"""The simulation loop: velocity Verlet over the contact law, with a Verlet-skin neighbour list.

>>> import refdem
>>> scene = refdem.scene_from_text('''
... [domain]
... size = [4.0, 4.0]
... [particles]
... position = [[1.0, 2.0], [2.05, 2.0]]
... velocity = [[0.1, 0.0], [-0.1, 0.0]]
... diameter = 1.0
... [contact]
... kn = 1000.0
... restitution = 0.9
... [time]
... dt_over_tc = 0.02
... steps = 600
... ''')
>>> sim = refdem.Simulation(scene)
>>> sim.run(sim.scene.time.steps)
>>> bool(sim.state.velocity[0, 0] < 0)   # the pair has bounced
True
>>> len(sim.contacts)                    # and separated
0
"""

from __future__ import annotations

import numpy as np

import copy
import math
import warnings

from . import forces as reference_forces
from . import integrate
from .boundary import Box
from .errors import InputError, SimulationError
from .forces import TRANSIENT_FIELDS, ContactTable, carried_history, event_work, history_of, pair_cache
from .neighbours import VerletList
from .observe import exact_sum, frame_observables, shear_observables
from .state import State
from .walls import Walls

#: the values of ``engine``: "reference" (numpy, :mod:`refdem.forces`), "compiled" (numba,
#: :mod:`refdem.compiled`, bit-identical, docs/compiled.md), "auto" (compiled where numba imports)
ENGINES = ("reference", "compiled", "auto")


def engine_name(engine: str = "reference") -> str:
    """The engine ``engine`` selects: "reference" or "compiled" ("auto": compiled where numba
    imports). An unknown value, or "compiled" without numba, is an :class:`InputError`."""
    if engine not in ENGINES:
        raise InputError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if engine == "reference":
        return engine
    from . import compiled

    if compiled.available():
        return "compiled"
    if engine == "auto":
        return "reference"
    raise InputError("the compiled engine needs numba: pip install 'refdem[compiled]' (or numba)")


def force_functions(engine: str = "reference"):
    """The module of force functions of an engine (:func:`engine_name`): :mod:`refdem.forces`
    (the readable reference) or :mod:`refdem.compiled` (numba, bit-identical)."""
    if engine_name(engine) == "reference":
        return reference_forces
    from . import compiled

    return compiled


#: stages of a scene: "prepare" (compression), "shear", "run" (a scene without stages), "done"
STAGES = ("prepare", "shear", "run", "done")


#: contact-table columns stored in a restart (``image`` too, under Lees-Edwards)
RESTART_TABLE_FIELDS = ("i", "j", "overlap", "normal_x", "normal_y", "sep_x", "sep_y", "force_n", "force_t", "spring_t",
                        "sliding", "loss")
#: optional columns (Lees-Edwards image; lever arms of frictional scenes)
RESTART_TABLE_OPTIONAL = ("image", "arm_i", "arm_j")


class Simulation:
    """A running scene. ``state`` is the current :class:`~refdem.state.State` (id order),
    ``contacts`` the :class:`~refdem.forces.ContactTable` of the last force evaluation.

    Parameters
    ----------
    scene : a validated :class:`~refdem.scene.Scene`.
    state : start from this state instead of ``scene.initial`` (restart).
    contacts : the contact table of the last force evaluation of ``state`` (restart).
    engine : "reference" (numpy, the default), "compiled" (numba, bit-identical; an
        :class:`InputError` without numba) or "auto" (compiled where numba imports).
    """

    def __init__(self, scene, state: State | None = None, contacts: ContactTable | None = None,
                 engine: str = "reference"):
        self.scene = scene
        #: the engine in use: "reference" or "compiled" ("auto" resolved)
        self.engine = engine_name(engine)
        #: the force functions: refdem.forces (the reference) or refdem.compiled (bit-identical)
        self.forces = force_functions(self.engine)
        self.box = scene.box
        self.law = scene.law
        self.dt = scene.time.dt
        self.state = (scene.initial if state is None else state).copy()
        s = self.state
        glued = s.wall != 0
        self.glued = glued
        #: rows of ``state`` this process integrates (all of them in a serial run)
        self.owned = np.ones(s.n, dtype=bool)
        # wall particles move rigidly with their wall: zero inverse mass makes the kick a no-op
        self.inv_mass = np.where(glued, 0.0, 1.0 / s.mass)
        self.inv_inertia = np.where(glued, 0.0, 1.0 / s.inertia)
        #: the kick factors dt / (2 m) (N, 1) and dt / (2 I) (N,), computed once
        self.half_dt_over_mass = (0.5 * self.dt * self.inv_mass)[:, None]
        self.half_dt_over_inertia = 0.5 * self.dt * self.inv_inertia
        self.frictional = self.law.frictional
        #: sub-step contact events and the own-contact implicit dashpot (``[time] scheme``)
        self.resolved = scene.time.scheme == "resolved"
        #: force and torque of the closing half kick of the last step, F_{n+1} plus the sub-step
        #: corrections (resolved scheme; None otherwise: the kick uses state.force and state.torque)
        self.kick_force = self.kick_torque = None
        #: dashpot work needs a second pass over the contacts; skipped when the scene asks so
        self.track_dissipation = scene.output.dissipation
        self.walls = Walls(scene.walls, s, self.box.size[0]) if scene.walls is not None else None
        self.stage = "prepare" if scene.prepare is not None else ("shear" if scene.shear is not None else "run")
        self.stage_start_step = s.step
        self.shear_start_step = None
        self.start_radius = scene.initial.radius
        fresh = state is None
        restore = getattr(self, "_restore", None)
        if restore is not None:
            self._restore_stage(restore)
            del self._restore
        if fresh and scene.start is not None:
            state, contacts = self._from_packing(scene.start)
            s = self.state
        if fresh and self.stage == "prepare" and scene.prepare.area_fraction is not None:
            self._grow(0)
        if fresh and self.stage == "shear":
            self._start_shear()
        self.nlist = VerletList(self.box, s.radius, scene.skin, glued=glued)
        self.cache = None
        self.contacts = None
        self._rebuild()
        if contacts is None:
            self._compute_forces(initial=True)
        else:
            self._seed_history(contacts)
            self.contacts = contacts

    # ------------------------------------------------------------------ hooks a distributed run replaces

    def total(self, terms) -> float:
        """Exact, order-independent sum of per-particle or per-contact terms over the whole system."""
        return exact_sum(terms)

    def booked(self):
        """Contacts of the table this process accounts for (each contact once over all processes)."""
        return slice(None)

    def rebuild_due(self, growing) -> bool:
        """Whether the neighbour list must be rebuilt (the same answer on every process)."""
        s = self.state
        return self.nlist.needs_rebuild(s.position, s.time, s.radius if growing else None)

    @property
    def n_free(self) -> int:
        """Number of free (not glued) particles in the whole system."""
        return int(np.count_nonzero(self.scene.initial.wall == 0))

    # ------------------------------------------------------------------ stages
    def _from_packing(self, data):
        """Take positions, velocities, springs and wall state from a prepared packing (its last frame)."""
        s = self.state
        for name in ("position", "velocity", "omega", "force", "torque"):
            setattr(s, name, np.array(data[name], dtype=float))
        s.dissipated = np.zeros(s.n)
        table = ContactTable(**{name: np.array(data[f"contact_{name}"]) for name in RESTART_TABLE_FIELDS})
        for name in RESTART_TABLE_OPTIONAL:
            if f"contact_{name}" in data:
                setattr(table, name, np.array(data[f"contact_{name}"]))
        table.loss[:] = 0.0
        if self.walls is not None:
            self.walls.restore(data)
            self.walls.speed = 0.0
            self.walls.strain = 0.0
        s.step, s.time = 0, 0.0
        return s, table

    def _grow(self, steps_done):
        """Lees-Edwards preparation: disks grow linearly to the final diameters (masses stay final)."""
        prep = self.scene.prepare
        fraction = min(1.0, steps_done / prep.growth_steps)
        self.state.radius = self.start_radius * (1.0 + (prep.growth_factor - 1.0) * fraction)

    def _start_shear(self):
        """Switch to the shear stage at the current step."""
        s = self.state
        self.stage = "shear"
        self.stage_start_step = self.shear_start_step = s.step
        rate = self.scene.shear.shear_rate
        if self.walls is not None:
            self.walls.speed = rate * self.walls.gap
            self.walls.place(s.position, s.velocity)
        else:
            # Lees-Edwards: the images start sliding now; the particles get the mean profile
            self.box = Box(self.box.size, self.box.periodic, shear_rate=rate, shear_start=s.time)
            if hasattr(self, "nlist"):
                self.nlist.box = self.box
            s.velocity[:, 0] += rate * (s.position[:, 1] - 0.5 * self.box.size[1])

    def _end_prepare(self, reason=""):
        if reason:
            warnings.warn(reason, stacklevel=3)
        if self.scene.shear is not None:
            self._start_shear()
        else:
            self.stage = "done"
            self.stage_start_step = self.state.step

    def _check_prepared(self):
        prep, s = self.scene.prepare, self.state
        done_steps = s.step - self.stage_start_step
        if prep.area_fraction is not None and done_steps < prep.growth_steps:
            return
        free = ~self.glued & self.owned
        kinetic = self.total(0.5 * s.mass[free] * (s.velocity[free, 0] ** 2 + s.velocity[free, 1] ** 2))
        elastic = self.total(self.law.elastic_energy_n(self.contacts.overlap[self.booked()]))
        still = kinetic < prep.kinetic_ratio * elastic or kinetic < prep.kinetic_floor * self.n_free
        if self.walls is not None:
            target = self.walls.spec.pressure * self.walls.length_x
            still = still and abs(self.walls.load(s.force) - target) < prep.pressure_tolerance * target
        if still:
            self._end_prepare()
        elif done_steps >= prep.max_steps:
            self._end_prepare(f"[prepare]: kinetic energy {kinetic:.3g} still above the threshold after "
                              f"[prepare].max_steps = {prep.max_steps} steps; starting the next stage anyway")

    def _apply_drag(self):
        """Preparation damping: v *= exp(-drag dt) on free particles (and the top wall); the lost
        kinetic energy is counted as dissipated."""
        s, free = self.state, ~self.glued
        factor = math.exp(-self.scene.prepare.drag * self.dt)
        before = 0.5 * s.mass * (s.velocity[:, 0] ** 2 + s.velocity[:, 1] ** 2) + 0.5 * s.inertia * s.omega**2
        s.velocity[free] *= factor
        s.omega[free] *= factor
        s.dissipated[free] += (1.0 - factor * factor) * before[free]
        if self.walls is not None:
            self.walls.damp(factor)
            self.walls.place(s.position, s.velocity)

    # ------------------------------------------------------------------ machinery
    def _rebuild(self):
        s = self.state
        if self.cache is not None:
            self.check_finite()  # a tree of non-finite positions cannot be built
        pair_i, pair_j = self.nlist.build(s.position, s.time, s.radius)
        self.cache = pair_cache(pair_i, pair_j, s.radius, s.mass, self.glued, self.law, history=self.carried_history(),
                                ids=s.id)

    def carried_history(self):
        """(id_i, id_j, values) of the contacts of the last force evaluation, by global ids
        (springs and the history the resolved scheme needs; None before the first evaluation)."""
        if self.cache is None or self.cache.contacts is None:
            return None
        return carried_history(self.cache, self.state.id)

    def _seed_history(self, table):
        """Give the candidate pairs the springs and history of a restarted contact table (global ids)."""
        s = self.state
        self.cache = pair_cache(self.cache.pair_i, self.cache.pair_j, s.radius, s.mass, self.glued, self.law,
                                history=(table.i, table.j, history_of(table)), ids=s.id)

    def _evaluate(self, initial=False):
        s = self.state
        omega = s.omega if self.frictional else None
        dashpot_v = dashpot_w = None
        if self.scene.time.dashpot_velocity == "predicted":
            dashpot_v = integrate.predicted_velocity(s.velocity, s.force, self.half_dt_over_mass)
            if self.frictional:
                dashpot_w = integrate.predicted_omega(s.omega, s.torque, self.half_dt_over_inertia)
        return self.forces.evaluate_contacts(self.box, s.position, s.velocity, omega, s.radius, self.cache, self.law,
                                             self.dt, s.time, dashpot_v, dashpot_w,
                                             resolved=self.resolved and not initial)

    def _compute_forces(self, initial=False):
        s = self.state
        table = self._evaluate(initial)
        if initial:
            table.loss[:] = 0.0  # nothing has been dissipated before the first step
            table.released = None
        force, torque = self.forces.particle_sums(table, s.radius, s.n, self.frictional)
        s.force = force
        if self.frictional:
            s.torque = torque
        if table.events is not None:
            # the closing half kick carries F_{n+1} plus the sub-step corrections
            event_force, event_torque = self.forces.particle_sums(table.events, s.radius, s.n, self.frictional)
            self.kick_force = event_force + force
            self.kick_torque = event_torque + torque if self.frictional else None
        else:
            self.kick_force = self.kick_torque = None
        self.contacts = table

    def force_arrays(self):
        """The per-particle results of a force evaluation (what a ghost row must receive from its owner)."""
        s = self.state
        arrays = [s.force] + ([s.torque] if self.frictional else [])
        if self.kick_force is not None:
            arrays += [self.kick_force] + ([self.kick_torque] if self.frictional else [])
        return arrays

    def closing_force(self):
        """Force and torque of the closing half kick: F_{n+1}, plus the sub-step corrections (resolved scheme)."""
        if self.kick_force is None:
            return self.state.force, self.state.torque
        return self.kick_force, self.kick_torque

    def _account_dissipation(self):
        """Add this step's dashpot work (needs the full-step velocities) and sum losses per particle."""
        s, table = self.state, self.contacts
        if not self.track_dissipation:
            return
        omega = s.omega if self.frictional else None
        table.loss += self.forces.dashpot_work(table, self.box, s.velocity, omega, self.law, self.dt)
        s.dissipated += self.forces.particle_dissipation(table, s.n)
        events = table.events
        if events is not None and len(events):
            s.dissipated += self.forces.particle_dissipation(event_work(events, self.box, s.velocity, omega, self.dt),
                                                             s.n)

    # ------------------------------------------------------------------ stepping
    def step(self):
        """Advance one velocity-Verlet step (kick, drift, forces, kick), then the stage bookkeeping."""
        s, dt, walls = self.state, self.dt, self.walls
        integrate.kick(s.velocity, s.force, self.half_dt_over_mass)
        if self.frictional:
            integrate.kick_rotation(s.omega, s.torque, self.half_dt_over_inertia)
        if walls is not None:
            walls.kick(s.force, 0.5 * dt)
        integrate.drift(s.position, s.velocity, dt)
        if walls is not None:
            walls.drift(dt)
            walls.place(s.position, s.velocity)
        s.step += 1
        s.time = s.step * dt
        self.box.wrap(s.position, s.velocity, s.time)
        growing = self.stage == "prepare" and self.scene.prepare.area_fraction is not None and \
            s.step - self.stage_start_step <= self.scene.prepare.growth_steps
        if growing:
            self._grow(s.step - self.stage_start_step)
            self.cache.reach = s.radius[self.cache.pair_i] + s.radius[self.cache.pair_j]
        if self.rebuild_due(growing):
            self._rebuild()
        self._compute_forces()
        force, torque = self.closing_force()
        integrate.kick(s.velocity, force, self.half_dt_over_mass)
        if self.frictional:
            integrate.kick_rotation(s.omega, torque, self.half_dt_over_inertia)
        if walls is not None:
            walls.kick(force, 0.5 * dt)
            walls.place(s.position, s.velocity)
        self._account_dissipation()
        if self.stage == "prepare":
            if self.scene.prepare.drag > 0:
                self._apply_drag()
            if (s.step - self.stage_start_step) % self.scene.prepare.check_every == 0:
                self._check_prepared()

    def shear_steps(self) -> int:
        """Steps of the shear (or plain) stage: from [shear].strain or [time].steps."""
        return self.scene.time.steps

    def run_scene(self, writer=None, progress=None):
        """Run the scene's whole protocol: preparation until it is done, then the shear (or plain) stage."""
        if self.stage == "prepare":
            limit = self.scene.prepare.max_steps + self.scene.prepare.growth_steps + 1
            prep_progress = None if progress is None else progress("prepare", limit)
            done = 0
            while self.stage == "prepare":
                self.run(1, writer=writer, final_frame=False)
                done += 1
                if prep_progress is not None:
                    prep_progress(done, limit)
            if writer is not None and self.state.step % self.scene.output.every != 0:
                writer.write_frame(self, self.observables())
        if self.stage in ("shear", "run"):
            steps = self.shear_steps()
            self.run(steps, writer=writer, progress=None if progress is None else progress(self.stage, steps))

    def run(self, steps: int, writer=None, progress=None, check_every: int = 100, final_frame=True):
        """Advance ``steps`` steps; write a frame every ``scene.output.every`` steps (absolute step count).

        ``writer`` : a :class:`~refdem.io_h5md.TrajectoryWriter` or None. ``progress`` : a callable
        ``progress(done, total)`` or None. Every ``check_every`` steps, and before anything is
        written, the state is checked (:meth:`check_finite`); an unstable run writes the last
        good state it saw as a frame (if it is newer than the last frame) and raises
        :class:`SimulationError` naming the step and the particles.
        """
        every, observe_every = self.scene.output.every, self.scene.output.observe_every
        for k in range(int(steps)):
            try:
                self.step()
            except SimulationError as exc:  # e.g. found non-finite at a neighbour-list rebuild
                self._stop(exc, writer)
            step = self.state.step
            frame = writer is not None and (step % every == 0 or (final_frame and k == steps - 1))
            row = writer is not None and not frame and step % observe_every == 0
            regular = k % check_every == 0 or k == steps - 1
            if regular or frame or row:
                self._check_or_stop(writer, keep=regular)
            if frame:
                writer.write_frame(self, self.observables())
                self._last_frame_step = step
            elif row:
                writer.write_observables(self, self.observables())
            if progress is not None:
                progress(k + 1, steps)

    def _check_or_stop(self, writer, keep=True):
        """:meth:`check_finite`; keep a copy of the good state (``keep``: at the regular checks), and
        on failure write that copy as the last frame before raising."""
        try:
            self.check_finite()
        except SimulationError as exc:
            self._stop(exc, writer)
        if writer is not None and keep:
            self._last_good = self._snapshot()

    def _stop(self, exc, writer):
        """End an unstable run: write the last good state seen (if newer than the last frame), then raise."""
        good = getattr(self, "_last_good", None)
        message = str(exc)
        if writer is not None and good is not None and good["state"].step > getattr(self, "_last_frame_step", -1):
            self.__dict__.update(good)
            writer.write_frame(self, self.observables())
            message += f"; the last good state (step {good['state'].step}) was written as the last frame"
        raise SimulationError(message) from None

    def _snapshot(self) -> dict:
        """The attributes a frame is written from, copied (the contact table is replaced, never changed, each step)."""
        snap = {"state": self.state.copy(), "contacts": self.contacts, "owned": self.owned.copy()}
        if self.walls is not None:
            snap["walls"] = copy.copy(self.walls)
        return snap

    def check_finite(self):
        """Stop an unstable run: non-finite positions or velocities, or runaway velocities
        (a particle moving more than half the smallest radius in one step, which no stable
        DEM step does)."""
        s = self.state
        bad = ~(np.isfinite(s.position).all(axis=1) & np.isfinite(s.velocity).all(axis=1))
        if bad.any():
            ids = s.id[bad & self.owned][:5].tolist()
            raise SimulationError(
                f"the integration became unstable at step {s.step} (t = {s.time:.6g}): non-finite position or velocity "
                f"of particles {ids}; reduce [time].dt_over_tc"
            )
        speed_sq = s.velocity[:, 0] ** 2 + s.velocity[:, 1] ** 2
        limit = 0.5 * float(self.scene.initial.radius.min()) / self.dt
        fast = speed_sq > limit * limit
        if fast.any():
            ids = s.id[fast & self.owned][:5].tolist()
            raise SimulationError(
                f"the integration became unstable at step {s.step} (t = {s.time:.6g}): runaway velocities, particles "
                f"{ids} move more than half the smallest radius per step (speed > {limit:.4g}); reduce "
                "[time].dt_over_tc"
            )

    # ------------------------------------------------------------------ output
    def observables(self) -> dict:
        """Observables of the current frame (see :mod:`refdem.observe`)."""
        area = self.box.area if self.walls is None else self.box.size[0] * self.walls.gap
        obs = frame_observables(self.state, self.contacts, self.law, area, track_dissipation=self.track_dissipation)
        if self.walls is not None or self.scene.shear is not None or self.box.lees_edwards:
            obs.update(shear_observables(self, contact=obs["stress_contact"]))
        return obs

    def restart_data(self) -> dict:
        """Everything needed to continue bit for bit: the state, its last forces and contact table."""
        s, table = self.state, self.contacts
        data = {"step": int(s.step), "position": s.position, "velocity": s.velocity, "omega": s.omega,
                "force": s.force, "torque": s.torque, "dissipated": s.dissipated, "radius": s.radius,
                "stage": self.stage, "stage_start_step": int(self.stage_start_step),
                "shear_start_step": -1 if self.shear_start_step is None else int(self.shear_start_step)}
        if self.walls is not None:
            data.update(self.walls.restart_data())
        # ``released`` was accounted for in the step that produced it; it is not state
        data.update({f"contact_{name}": value for name, value in vars(table).items()
                     if name not in TRANSIENT_FIELDS and value is not None})
        return data

    @classmethod
    def from_restart(cls, scene, data: dict, engine: str = "reference") -> "Simulation":
        """Continue from :meth:`restart_data` (as read back by :meth:`Trajectory.restart_data`)
        with the engine ``engine`` (as in :class:`Simulation`; the bytes do not depend on it)."""
        s = scene.initial.copy()
        n = s.n
        try:
            for name, shape in (("position", (n, 2)), ("velocity", (n, 2)), ("omega", (n,)), ("force", (n, 2)),
                                ("torque", (n,)), ("dissipated", (n,))):
                value = np.array(data[name], dtype=float)
                if value.shape != shape:
                    raise InputError(f"restart data {name!r} has shape {value.shape}, expected {shape}")
                setattr(s, name, value)
            table = ContactTable(**{name: np.array(data[f"contact_{name}"]) for name in RESTART_TABLE_FIELDS})
            for name in RESTART_TABLE_OPTIONAL:
                if f"contact_{name}" in data:
                    setattr(table, name, np.array(data[f"contact_{name}"]))
        except KeyError as exc:
            raise InputError(f"restart data is incomplete: {exc.args[0]!r} is missing") from None
        s.step = int(data["step"])
        s.time = s.step * scene.time.dt
        if "radius" in data:
            s.radius = np.array(data["radius"], dtype=float)
        sim = cls.__new__(cls)
        sim._restore = data
        sim.__init__(scene, state=s, contacts=table, engine=engine)
        return sim

    def _restore_stage(self, data):
        stage = data.get("stage", self.stage)
        stage = stage.decode() if isinstance(stage, bytes) else str(stage)
        if stage not in STAGES:
            raise InputError(f"restart data has an unknown stage {stage!r}")
        self.stage = stage
        self.stage_start_step = int(data.get("stage_start_step", 0))
        start = int(data.get("shear_start_step", -1))
        self.shear_start_step = None if start < 0 else start
        if self.walls is not None:
            self.walls.restore(data)
        if self.shear_start_step is not None and self.walls is None:
            rate = self.scene.shear.shear_rate
            self.box = Box(self.box.size, self.box.periodic, shear_rate=rate, shear_start=self.shear_start_step * self.dt)
