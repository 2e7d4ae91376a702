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

from . import integrate
from .errors import InputError, SimulationError
from .forces import ContactTable, dashpot_work, evaluate_contacts, pair_cache, particle_dissipation, particle_sums
from .neighbours import VerletList
from .observe import frame_observables
from .state import State


#: contact-table columns stored in a restart (``image`` too, under Lees-Edwards)
RESTART_TABLE_FIELDS = ("i", "j", "overlap", "normal", "separation", "force_n", "force_t", "spring_t", "sliding", "loss")


class Simulation:
    """A running scene. ``state`` is the current :class:`~refdem.state.State` (id order),
    ``contacts`` the :class:`~refdem.forces.ContactTable` of the last force evaluation.

    Parameters
    ----------
    scene : a validated :class:`~refdem.scene.Scene`.
    state : start from this state instead of ``scene.initial`` (restart).
    contacts : the contact table of the last force evaluation of ``state`` (restart).
    """

    def __init__(self, scene, state: State | None = None, contacts: ContactTable | None = None):
        self.scene = scene
        self.box = scene.box
        self.law = scene.law
        self.dt = scene.time.dt
        self.state = (scene.initial if state is None else state).copy()
        s = self.state
        glued = s.wall != 0
        self.glued = glued
        # wall particles move rigidly with their wall: zero inverse mass makes the kick a no-op
        self.inv_mass = np.where(glued, 0.0, 1.0 / s.mass)
        self.inv_inertia = np.where(glued, 0.0, 1.0 / s.inertia)
        self.frictional = self.law.frictional
        self.nlist = VerletList(self.box, s.radius, scene.skin, glued=glued)
        self.cache = None
        self.contacts = None
        self._rebuild()
        if contacts is None:
            self._compute_forces(initial=True)
        else:
            if self.frictional:
                self._seed_springs(contacts.i, contacts.j, contacts.spring_t)
            self.contacts = contacts

    # ------------------------------------------------------------------ machinery
    def _rebuild(self):
        s = self.state
        pair_i, pair_j = self.nlist.build(s.position, s.time)
        self.cache = pair_cache(pair_i, pair_j, s.radius, s.mass, self.glued, self.law, old=self.cache, n=s.n)

    def _seed_springs(self, i, j, spring):
        from .forces import PairCache

        old = PairCache(np.asarray(i, np.int64), np.asarray(j, np.int64), None, None, None, np.asarray(spring, float))
        self.cache = pair_cache(self.cache.pair_i, self.cache.pair_j, self.state.radius, self.state.mass, self.glued,
                                self.law, old=old, n=self.state.n)

    def _evaluate(self):
        s = self.state
        omega = s.omega if self.frictional else None
        dashpot_v = dashpot_w = None
        if self.scene.time.dashpot_velocity == "predicted":
            dashpot_v = integrate.predicted_velocity(s.velocity, s.force, self.inv_mass, 0.5 * self.dt)
            if self.frictional:
                dashpot_w = integrate.predicted_omega(s.omega, s.torque, self.inv_inertia, 0.5 * self.dt)
        return evaluate_contacts(self.box, s.position, s.velocity, omega, s.radius, self.cache, self.law, self.dt,
                                 s.time, dashpot_v, dashpot_w)

    def _compute_forces(self, initial=False):
        s = self.state
        table = self._evaluate()
        if initial:
            table.loss[:] = 0.0  # nothing has been dissipated before the first step
            table.released = None
        force, torque = particle_sums(table, s.radius, s.n, self.frictional)
        s.force = force
        if self.frictional:
            s.torque = torque
        self.contacts = table

    def _account_dissipation(self):
        """Add this step's dashpot work (needs the full-step velocities) and sum losses per particle."""
        s, table = self.state, self.contacts
        table.loss += dashpot_work(table, self.box, s.velocity, s.omega if self.frictional else None, s.radius,
                                   self.law, self.dt)
        s.dissipated += particle_dissipation(table, s.n)

    # ------------------------------------------------------------------ stepping
    def step(self):
        """Advance one velocity-Verlet step (kick, drift, forces, kick)."""
        s, dt = self.state, self.dt
        integrate.kick(s.velocity, s.force, self.inv_mass, 0.5 * dt)
        if self.frictional:
            integrate.kick_rotation(s.omega, s.torque, self.inv_inertia, 0.5 * dt)
        integrate.drift(s.position, s.velocity, dt)
        s.step += 1
        s.time = s.step * dt
        self.box.wrap(s.position, s.velocity, s.time)
        if self.nlist.needs_rebuild(s.position, s.time):
            self._rebuild()
        self._compute_forces()
        integrate.kick(s.velocity, s.force, self.inv_mass, 0.5 * dt)
        if self.frictional:
            integrate.kick_rotation(s.omega, s.torque, self.inv_inertia, 0.5 * dt)
        self._account_dissipation()

    def run(self, steps: int, writer=None, progress=None, check_every: int = 100):
        """Advance ``steps`` steps; write a frame every ``scene.output.every`` steps (absolute step count).

        ``writer`` : a :class:`~refdem.io_h5md.TrajectoryWriter` or None. ``progress`` : a callable
        ``progress(done, total)`` or None. Every ``check_every`` steps the state is checked for
        NaN/inf; an unstable run raises :class:`SimulationError` naming the step and particles.
        """
        every = self.scene.output.every
        for k in range(int(steps)):
            self.step()
            if k % check_every == 0 or k == steps - 1:
                self.check_finite()
            if writer is not None and (self.state.step % every == 0 or k == steps - 1):
                writer.write_frame(self, self.observables())
            if progress is not None:
                progress(k + 1, steps)

    def check_finite(self):
        s = self.state
        bad = ~(np.isfinite(s.position).all(axis=1) & np.isfinite(s.velocity).all(axis=1))
        if bad.any():
            ids = s.id[bad][:5].tolist()
            raise SimulationError(
                f"the integration became unstable at step {s.step} (t = {s.time:.6g}): non-finite position or velocity "
                f"of particles {ids}; reduce [time].dt_over_tc"
            )

    # ------------------------------------------------------------------ output
    def observables(self) -> dict:
        """Observables of the current frame (see :mod:`refdem.observe`)."""
        return frame_observables(self.state, self.contacts, self.law, self.box.area)

    def restart_data(self) -> dict:
        """Everything needed to continue bit for bit: the state, its last forces and contact table."""
        s, table = self.state, self.contacts
        data = {"step": int(s.step), "position": s.position, "velocity": s.velocity, "omega": s.omega,
                "force": s.force, "torque": s.torque, "dissipated": s.dissipated}
        # ``released`` was accounted for in the step that produced it; it is not state
        data.update({f"contact_{name}": value for name, value in vars(table).items()
                     if name != "released" and value is not None})
        return data

    @classmethod
    def from_restart(cls, scene, data: dict) -> "Simulation":
        """Continue from :meth:`restart_data` (as read back by :meth:`Trajectory.restart_data`)."""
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
            if "contact_image" in data:
                table.image = np.array(data["contact_image"])
        except KeyError as exc:
            raise InputError(f"restart data is incomplete: {exc.args[0]!r} is missing") from None
        s.step = int(data["step"])
        s.time = s.step * scene.time.dt
        return cls(scene, state=s, contacts=table)
