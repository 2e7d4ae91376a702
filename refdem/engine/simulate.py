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

from . import forces as reference_forces
from . import integrate
from .decomposition import SERIAL
from .drivers import RESTART_TABLE_FIELDS, RESTART_TABLE_OPTIONAL, STAGES  # noqa: F401 (part of this module's API)
from .drivers import RunDriver, StageDriver, contact_table
from refdem.errors import InputError, SimulationError
from .forces import TRANSIENT_FIELDS, ContactTable, history_of, pair_cache
from .neighbours import VerletList
from .observe import frame_observables, shear_observables
from .state import State
from .walls import Walls

#: the values of ``engine``: "reference" (numpy, :mod:`refdem.engine.forces`), "compiled" (numba,
#: :mod:`refdem.engine.compiled`, bit-identical, docs/compiled.md), "auto" (compiled where numba imports)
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
    """The module of force functions of an engine (:func:`engine_name`): :mod:`refdem.engine.forces`
    (the readable reference) or :mod:`refdem.engine.compiled` (numba, bit-identical)."""
    if engine_name(engine) == "reference":
        return reference_forces
    from . import compiled

    return compiled


class ReferenceLoops:
    """The per-step loops outside the force pass, reference engine: :mod:`refdem.engine.integrate`
    (kicks, drift, predicted velocities, the preparation drag), each boundary's own ``wrap`` and
    ``place``, :meth:`VerletList.largest_squared_displacement` and the pair search of a
    neighbour-list build (the box's own). The compiled
    engine has :class:`refdem.engine.compiled_step.CompiledLoops` with the same methods and bytes."""

    engine = "reference"
    #: the candidate-pair search of a neighbour-list build (None: the box's cKDTree search,
    #: :meth:`~refdem.engine.boundary.Box.pairs_within`)
    pair_search = None
    kick = staticmethod(integrate.kick)
    kick_rotation = staticmethod(integrate.kick_rotation)
    drift = staticmethod(integrate.drift)
    predicted_velocity = staticmethod(integrate.predicted_velocity)
    predicted_omega = staticmethod(integrate.predicted_omega)
    largest_squared_displacement = staticmethod(VerletList.largest_squared_displacement)
    drag = staticmethod(integrate.drag)

    @staticmethod
    def wrap(boundary, position, velocity=None, time=0.0):
        return boundary.wrap(position, velocity, time)

    @staticmethod
    def place(boundary, position, velocity):
        boundary.place(position, velocity)


def step_loops(engine: str = "reference"):
    """The per-step loops of an engine (:func:`engine_name`): :class:`ReferenceLoops` or a new
    :class:`refdem.engine.compiled_step.CompiledLoops` (it holds buffers: one per Simulation)."""
    if engine_name(engine) == "reference":
        return ReferenceLoops()
    from .compiled_step import CompiledLoops

    return CompiledLoops()


class Simulation:
    """A running scene. ``state`` is the current :class:`~refdem.engine.state.State` (id order),
    ``contacts`` the :class:`~refdem.engine.forces.ContactTable` of the last force evaluation.

    The object is the step (the physics: :meth:`step` and the calls it makes) and the facade
    of two drivers: ``stages`` (:class:`~refdem.engine.drivers.StageDriver`: prepare, grow, shear)
    and ``runner`` (:class:`~refdem.engine.drivers.RunDriver`: steps, frames, the instability
    stop). ``boundaries`` are the boundary objects the step calls at fixed points (the walls,
    if any, then the box); ``decomposition`` owns what involves other processes (exact global
    sums, maxima, the ghost exchange; :data:`refdem.engine.decomposition.SERIAL` in a serial run).

    Parameters
    ----------
    scene : a validated :class:`~refdem.io.scene.Scene`.
    state : start from this state instead of ``scene.initial`` (restart).
    contacts : the contact table of the last force evaluation of ``state`` (restart).
    engine : "reference" (numpy, the default), "compiled" (numba, bit-identical; an
        :class:`InputError` without numba) or "auto" (compiled where numba imports).
    restart : restart data (:meth:`restart_data`) whose stage and boundary state to take
        (:meth:`from_restart` passes it).
    """

    def __init__(self, scene, state: State | None = None, contacts: ContactTable | None = None,
                 engine: str = "reference", restart: dict | None = None, decomposition=None):
        self.scene = scene
        #: the engine in use: "reference" or "compiled" ("auto" resolved)
        self.engine = engine_name(engine)
        #: the force functions: refdem.engine.forces (the reference) or refdem.engine.compiled (bit-identical)
        self.forces = force_functions(self.engine)
        #: kicks, drift, drag, wrap, wall placing, rebuild test: ReferenceLoops or compiled_step.CompiledLoops
        self.loops = step_loops(self.engine)
        self.law = scene.law
        self.dt = scene.time.dt
        self.decomposition = SERIAL
        self.state = (scene.initial if state is None else state).copy()
        self.set_rows()
        #: rows of ``state`` this process integrates (all of them in a serial run)
        self.owned = np.ones(self.state.n, dtype=bool)
        self.frictional = self.law.frictional
        #: sub-step contact events and the own-contact implicit dashpot (``[time] scheme``)
        self.resolved = scene.time.scheme == "resolved"
        #: force and torque of the closing half kick of the last step, F_{n+1} plus the sub-step
        #: corrections (resolved scheme; None otherwise: the kick uses state.force and state.torque)
        self.kick_force = self.kick_torque = None
        #: dashpot work needs a second pass over the contacts; skipped when the scene asks so
        self.track_dissipation = scene.output.dissipation
        #: run the steps between two outputs in one compiled call where the compiled engine can
        #: (:mod:`refdem.engine.compiled_run`); False: one :meth:`step` at a time (the same bytes)
        self.whole_steps = True
        walls = () if scene.walls is None else (Walls(scene.walls, self.state, scene.box.size[0]),)
        #: the boundary objects, in the order the step calls them: the walls (if any), then the box
        self.boundaries = walls + (scene.box,)
        self.stages = StageDriver(self)
        self.runner = RunDriver(self)
        if restart is not None:
            self.stages.restore(restart)
        if state is None:
            if scene.start is not None:
                contacts = self.stages.from_packing(scene.start)
            self.stages.begin()
        self.nlist = VerletList(self.box, self.state.radius, scene.skin, glued=self.glued,
                                search=self.loops.pair_search)
        self.cache = None
        self.contacts = None
        self._rebuild()
        if contacts is None:
            self._compute_forces(initial=True)
        else:
            self._seed_history(contacts)
            self.contacts = contacts
            if state is None:
                # a prepared packing: its springs carry over; its forces are those of its own last
                # step, before the shear set the walls' speed (or the mean profile): F(x_0, v_0) again
                self._compute_forces(initial=True)
        if decomposition is not None:
            decomposition.distribute(self)

    def use_engine(self, engine: str):
        """Continue with the engine ``engine`` (as in :class:`Simulation`) from the next step on.

        The engines give the same bytes and leave the same state, pair cache and contact
        table behind, so a run may change engines between any two steps without changing a
        bit (for instance: step through the readable reference engine up to an event of
        interest, then continue on the compiled one)."""
        self.engine = engine_name(engine)
        self.forces = force_functions(self.engine)
        self.loops = step_loops(self.engine)
        self.nlist.search = self.loops.pair_search

    def set_rows(self):
        """Per-row constants of the current rows: ``glued`` (wall disks), the kick factors
        dt / (2 m) (N, 2, the same for both components: numpy multiplies it with an (N, 2) force
        about four times faster than a broadcast (N, 1) column) and dt / (2 I) (N,), zero for wall disks
        (they move with their wall)."""
        s = self.state
        self.glued = s.wall != 0
        inv_mass = np.where(self.glued, 0.0, 1.0 / s.mass)
        inv_inertia = np.where(self.glued, 0.0, 1.0 / s.inertia)
        self.half_dt_over_mass = np.repeat((0.5 * self.dt * inv_mass)[:, None], 2, axis=1)
        self.half_dt_over_inertia = 0.5 * self.dt * inv_inertia

    # ------------------------------------------------------------------ the boundaries
    @property
    def box(self):
        """The :class:`~refdem.engine.boundary.Box`: periodic images, Lees-Edwards once sheared."""
        return self.boundaries[-1]

    @box.setter
    def box(self, box):
        self.boundaries = self.boundaries[:-1] + (box,)

    @property
    def walls(self):
        """The :class:`~refdem.engine.walls.Walls` of a wall scene (None without walls)."""
        return next((b for b in self.boundaries if isinstance(b, Walls)), None)

    def shear_boundaries(self, rate, time, state=None):
        """Every boundary takes the shear rate from ``time`` on (``state``: the shear starts now)."""
        self.boundaries = tuple(boundary.start_shear(rate, time, state) for boundary in self.boundaries)
        if getattr(self, "nlist", None) is not None:
            self.nlist.box = self.box

    # ------------------------------------------------------------------ what the decomposition answers
    def total(self, terms) -> float:
        """Exact, order-independent sum of per-particle or per-contact terms over the whole system."""
        return self.decomposition.total(terms)

    def booked(self):
        """Contacts of the table this process accounts for (each contact once over all processes)."""
        return self.decomposition.booked(self)

    @property
    def n_free(self) -> int:
        """Number of free (not glued) particles in the whole system."""
        return int(np.count_nonzero(self.scene.initial.wall == 0))

    # ------------------------------------------------------------------ the step
    def step(self):
        """Advance one velocity-Verlet step (kick, drift, boundaries, forces, kick), then the stage bookkeeping."""
        s = self.state
        self.kick(s.force, s.torque)          # v_{n+1/2} = v_n + (dt/2) F_n / m, and the wall bodies
        self.drift()                          # x_{n+1} = x_n + dt v_{n+1/2}; t_{n+1} = (n + 1) dt
        self.apply_boundaries()               # wall disks follow their wall; positions through the images
        self.update_neighbours()              # disks grow (preparation); Verlet rebuild when the skin is used up
        self._compute_forces()                # F_{n+1} of the contact law
        self.kick(*self.closing_force())      # v_{n+1} = v_{n+1/2} + (dt/2) F_{n+1} / m, and the wall bodies
        self.place()                          # wall disks take their wall's velocity
        self._account_dissipation()           # dashpot work of the step, per particle
        self.stages.after_step()              # drag, end of the preparation

    def kick(self, force, torque):
        r"""Half kick :math:`\mathbf{v} \mathrel{+}= \tfrac{\Delta t}{2}\mathbf{F}/m`,
        :math:`\omega \mathrel{+}= \tfrac{\Delta t}{2}\tau/I`, then the boundaries' rigid bodies."""
        s = self.state
        self.loops.kick(s.velocity, force, self.half_dt_over_mass)
        if self.frictional:
            self.loops.kick_rotation(s.omega, torque, self.half_dt_over_inertia)
        for boundary in self.boundaries:
            boundary.kick(force, 0.5 * self.dt, self.decomposition.total)

    def drift(self):
        r"""Drift :math:`\mathbf{x} \mathrel{+}= \Delta t\,\mathbf{v}`, the boundaries' bodies, the clock."""
        s, dt = self.state, self.dt
        self.loops.drift(s.position, s.velocity, dt)
        for boundary in self.boundaries:
            boundary.drift(dt)
        s.step += 1
        s.time = s.step * dt

    def apply_boundaries(self):
        """Constrained rows placed by their boundary, then positions mapped through the images."""
        s = self.state
        self.place()
        for boundary in self.boundaries:
            self.loops.wrap(boundary, s.position, s.velocity, s.time)

    def place(self):
        """Every boundary sets the rows it constrains (wall disks) from its bodies."""
        s = self.state
        for boundary in self.boundaries:
            self.loops.place(boundary, s.position, s.velocity)

    def update_neighbours(self):
        """Growth of the disks (preparation), then the Verlet-list rebuild if the skin is used up."""
        s = self.state
        growing = self.stages.grow_step()
        if growing:
            self.cache.reach = s.radius[self.cache.pair_i] + s.radius[self.cache.pair_j]
        if self.rebuild_due(growing):
            self._rebuild()

    def rebuild_due(self, growing) -> bool:
        """Whether the neighbour list must be rebuilt (the same answer on every process)."""
        s = self.state
        return self.nlist.needs_rebuild(s.position, s.time, s.radius if growing else None,
                                        maximum=self.decomposition.maximum,
                                        displacement=self.loops.largest_squared_displacement)

    # ------------------------------------------------------------------ machinery
    def _rebuild(self):
        if self.cache is not None:
            self.check_finite()  # a tree of non-finite positions cannot be built
        self.decomposition.rebuild(self)

    def carried_history(self):
        """(id_i, id_j, values) of the contacts of the last force evaluation this process books, by
        global ids (springs and the history the resolved scheme needs; None before the first evaluation)."""
        if self.cache is None or self.cache.contacts is None:
            return None
        return self.decomposition.carried_history(self)

    def _seed_history(self, table):
        """Give the candidate pairs the springs and history of a restarted contact table (global ids)."""
        s = self.state
        self.cache = pair_cache(self.cache.pair_i, self.cache.pair_j, s.radius, s.mass, self.glued, self.law,
                                history=(table.i, table.j, history_of(table)), ids=s.id)

    def _evaluate(self, initial=False):
        r"""One force evaluation of the step (``initial`` False): :math:`\mathbf F_{n+1}` at the drifted positions,
        the springs incremented by the step's slip, the dashpots seeing the predicted velocities (the
        particles' and the boundaries' bodies', :meth:`Boundary.predict`).

        ``initial``: the forces at the current instant, :math:`\mathbf F(\mathbf x_n, \mathbf v_n)`, as a step
        of length 0 (the dashpots see the state's velocities, the springs are not incremented, no sub-step
        events): at the start of a run, and where the boundaries changed the velocities (the shear
        switched on). With the forces of the step before, or a predicted velocity, the first half kick
        would be off by :math:`O(\Delta t)` there: a first-order error of the whole run."""
        s = self.state
        omega = s.omega if self.frictional else None
        dashpot_v = dashpot_w = None
        if self.scene.time.dashpot_velocity == "predicted" and not initial:
            dashpot_v = self.loops.predicted_velocity(s.velocity, s.force, self.half_dt_over_mass)
            for boundary in self.boundaries:
                boundary.predict(dashpot_v)
            if self.frictional:
                dashpot_w = self.loops.predicted_omega(s.omega, s.torque, self.half_dt_over_inertia)
        return self.forces.evaluate_contacts(self.box, s.position, s.velocity, omega, s.radius, self.cache, self.law,
                                             0.0 if initial else self.dt, s.time, dashpot_v, dashpot_w,
                                             resolved=self.resolved and not initial)

    def refresh_forces(self):
        r"""The forces again at the current instant (:meth:`_evaluate` ``initial``), after the boundaries changed
        the velocities between two steps (the shear switched on after the preparation). A spring reset onto
        the Coulomb cone there is booked as dissipated: its slip work
        :math:`\tfrac12 k_t(\xi_\mathrm{old}^2 - \xi_\mathrm{new}^2)` (:func:`~refdem.engine.kernels.slip_work`)."""
        self._compute_forces(initial=True, book=True)

    def _compute_forces(self, initial=False, book=False):
        s = self.state
        table = self._evaluate(initial)
        if initial and book:
            s.dissipated += self.forces.particle_dissipation(table, s.n)
            table.loss[:] = 0.0
        elif initial:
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
        self.decomposition.exchange(self.force_arrays())  # ghost rows get their owners' complete sums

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
            loss = self.forces.event_work(events, self.box, s.velocity, omega, self.dt)
            s.dissipated += self.forces.particle_dissipation(loss, s.n)

    def check_finite(self):
        """Stop an unstable run (:class:`SimulationError`, on every process at once): see :meth:`instability`."""
        message = self.decomposition.first_error(self.instability())
        if message:
            raise SimulationError(message)

    def instability(self):
        """Why the run is unstable, or None: non-finite positions or velocities, or runaway
        velocities (a particle moving more than half the smallest radius in one step, which
        no stable DEM step does)."""
        s = self.state
        bad = ~(np.isfinite(s.position).all(axis=1) & np.isfinite(s.velocity).all(axis=1))
        if bad.any():
            ids = s.id[bad & self.owned][:5].tolist()
            return (f"the integration became unstable at step {s.step} (t = {s.time:.6g}): non-finite position or "
                    f"velocity of particles {ids}; reduce [time].dt_over_tc")
        speed_sq = s.velocity[:, 0] ** 2 + s.velocity[:, 1] ** 2
        limit = 0.5 * float(self.scene.initial.radius.min()) / self.dt
        fast = speed_sq > limit * limit
        if fast.any():
            ids = s.id[fast & self.owned][:5].tolist()
            return (f"the integration became unstable at step {s.step} (t = {s.time:.6g}): runaway velocities, "
                    f"particles {ids} move more than half the smallest radius per step (speed > {limit:.4g}); "
                    "reduce [time].dt_over_tc")
        return None

    # ------------------------------------------------------------------ the stage driver
    @property
    def stage(self) -> str:
        """The current stage (:data:`STAGES`)."""
        return self.stages.stage

    @property
    def stage_start_step(self) -> int:
        return self.stages.stage_start_step

    @property
    def shear_start_step(self):
        """Step at which the shear started (None before)."""
        return self.stages.shear_start_step

    def _start_shear(self):
        """Switch to the shear stage at the current step."""
        self.stages.start_shear()

    def shear_steps(self) -> int:
        """Steps of the shear (or plain) stage: from [shear].strain or [time].steps."""
        return self.stages.shear_steps()

    # ------------------------------------------------------------------ the run driver
    def run_scene(self, writer=None, progress=None):
        """Run the scene's whole protocol: preparation until it is done, then the shear (or plain) stage."""
        self.runner.run_scene(writer, progress)

    def run(self, steps: int, writer=None, progress=None, check_every: int = 100, final_frame=True):
        """Advance ``steps`` steps; write a frame every ``scene.output.every`` steps (absolute step count).

        ``writer`` : a :class:`~refdem.io.h5md.TrajectoryWriter` or None. ``progress`` : a callable
        ``progress(done, total)`` or None. Every ``check_every`` steps, and before anything is
        written, the state is checked (:meth:`check_finite`); an unstable run writes the last
        good state it saw as a frame (if it is newer than the last frame) and raises
        :class:`SimulationError` naming the step and the particles.
        """
        self.runner.run(steps, writer, progress, check_every, final_frame)

    # ------------------------------------------------------------------ output
    def observables(self) -> dict:
        """Observables of the current frame (see :mod:`refdem.engine.observe`); None on the processes
        of a distributed run that do not hold the gathered system. Collective."""
        view = self.decomposition.gather(self)
        if view is None:
            return None
        area = view.boundaries[0].area  # the region the disks fill: between the walls, else the box
        obs = frame_observables(view.state, view.contacts, view.law, area, track_dissipation=view.track_dissipation)
        if view.walls is not None or view.scene.shear is not None or view.box.lees_edwards:
            obs.update(shear_observables(view, contact=obs["stress_contact"]))
        return obs

    def restart_data(self) -> dict:
        """Everything needed to continue bit for bit: the state, its last forces and contact table
        (None on the processes of a distributed run that do not hold the gathered system). Collective."""
        view = self.decomposition.gather(self)
        if view is None:
            return None
        s, table = view.state, view.contacts
        data = {"step": int(s.step), "position": s.position, "velocity": s.velocity, "omega": s.omega,
                "force": s.force, "torque": s.torque, "dissipated": s.dissipated, "radius": s.radius}
        data.update(view.stages.restart_data())
        for boundary in view.boundaries:
            data.update(boundary.restart_data())
        # ``released`` was accounted for in the step that produced it; it is not state
        data.update({f"contact_{name}": value for name, value in vars(table).items()
                     if name not in TRANSIENT_FIELDS and value is not None})
        return data

    @classmethod
    def from_restart(cls, scene, data: dict, engine: str = "reference", decomposition=None) -> "Simulation":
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
            table = contact_table(data)
        except KeyError as exc:
            raise InputError(f"restart data is incomplete: {exc.args[0]!r} is missing") from None
        s.step = int(data["step"])
        s.time = s.step * scene.time.dt
        if "radius" in data:
            s.radius = np.array(data["radius"], dtype=float)
        return cls(scene, state=s, contacts=table, engine=engine, restart=data, decomposition=decomposition)
