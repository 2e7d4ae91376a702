"""The refdem loop over a rank's local arrays (owned particles + ghosts, sorted by global id).

:class:`ParallelSimulation` is a :class:`refdem.simulate.Simulation`: ``step``, ``run``,
``run_scene``, the stage logic, the contact law, the integrator and the observables are
refdem's own code. Only the hooks a distributed run must replace are overridden:

* ``total`` (exact sums over all ranks), ``booked`` (contacts whose i is owned here),
  ``rebuild_due`` (max over ranks), ``check_finite`` (an instability on any rank stops all);
* ``_rebuild``: migration, ghost selection and the local Verlet list with carried springs;
* ``_compute_forces``: refdem's force evaluation, then the halo exchange of the ghosts'
  complete forces and torques, so that every elementwise update keeps ghost rows equal to
  their owners' rows;
* ``observables``: the owned rows and booked contacts are gathered on rank 0 into a global
  State and ContactTable (the serial ones, bit for bit) and refdem's own
  ``Simulation.observables`` runs on that global view; the view also feeds the writer
  and ``restart_data``.

A run starts from a serial :class:`~refdem.simulate.Simulation` (scene start or
:meth:`~refdem.simulate.Simulation.from_restart`): it does the stage set-up and the first
force evaluation exactly as refdem does, then every rank keeps its slab.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from refdem.errors import SimulationError
from refdem.forces import TRANSIENT_FIELDS, ContactTable, carried_history, pair_cache
from refdem.neighbours import VerletList, pair_key
from refdem.simulate import Simulation
from refdem.state import State

from . import halo
from .decompose import slab_cuts, slab_of
from .reduce import exact_total, global_max

#: relative safety margin on the ghost cutoff (more ghosts never change a result)
GHOST_MARGIN = 1e-9


class ParallelSimulation(Simulation):
    """A :class:`~refdem.simulate.Simulation` distributed over ``comm`` in x slabs.

    Parameters
    ----------
    comm : an mpi4py communicator (``MPI.COMM_SELF`` runs the same code on one rank).
    serial : the global serial Simulation to start from (identical on every rank); its engine
        (``serial.engine``, ``serial.forces``) is the engine of the parallel run.
    cuts : slab cut points (K + 1,) along x; default: equal-count x quantiles of ``serial``.
    """

    def __init__(self, comm, serial: Simulation, cuts=None):  # noqa: D107 (no Simulation.__init__: see above)
        self.comm = comm
        self.scene = serial.scene
        self.box = serial.box
        self.law = serial.law
        self.dt = serial.dt
        self.frictional = serial.frictional
        self.resolved = serial.resolved
        self.engine, self.forces = serial.engine, serial.forces  # the serial run's engine
        self.kick_force = self.kick_torque = None
        self.track_dissipation = serial.track_dissipation
        self.stage = serial.stage
        self.stage_start_step = serial.stage_start_step
        self.shear_start_step = serial.shear_start_step
        g = serial.state
        #: initial radius by global id (``_grow`` uses ``start_radius`` by local row)
        self.start_radius_by_id = np.asarray(serial.start_radius, dtype=float)
        #: per-row constants of the serial Simulation (glued, inverse masses, kick factors,
        #: start radius, ...), by global id: every rebuild indexes them by the local ids
        self.row_constants = {name: value for name, value in vars(serial).items()
                              if isinstance(value, np.ndarray) and value.ndim >= 1 and len(value) == g.n
                              and name not in ("owned",)}
        self.cuts = slab_cuts(g.position[:, 0], comm.size, self.box.size[0]) if cuts is None else np.asarray(cuts)
        self.walls = None
        if serial.walls is not None:
            self.walls = copy.copy(serial.walls)
            self.walls.total = self.total
        self.rebuilds = 0
        self._view = None
        self.state = None
        owner = slab_of(g.position[:, 0], self.cuts)
        rows = np.nonzero(owner == comm.rank)[0]
        owned_state = State(**halo.pack(g, rows), step=g.step, time=g.time)
        springs = serial.carried_history()
        if springs is None:
            springs = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 4)))
        owned_springs = halo.springs_of(springs, owned_state.id)
        self._install(owned_state, owned_springs)
        # the contact table of the serial start, restricted to the local pairs (rows of the local state)
        local = np.zeros(g.n, dtype=bool)
        local[self.state.id] = True
        t = serial.contacts
        keep = local[t.i] & local[t.j]
        fields = {name: (None if value is None else value[keep]) for name, value in vars(t).items()
                  if name not in TRANSIENT_FIELDS}
        fields["i"] = np.searchsorted(self.state.id, t.i[keep])
        fields["j"] = np.searchsorted(self.state.id, t.j[keep])
        self.contacts = ContactTable(**fields)

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def start(cls, comm, scene, cuts=None, engine="reference"):
        """Start ``scene`` from its beginning (as ``refdem.Simulation(scene, engine=engine)`` does)."""
        return cls(comm, Simulation(scene, engine=engine), cuts)

    @classmethod
    def from_restart(cls, comm, scene, data, cuts=None, engine="reference"):
        """Continue from restart data (``Trajectory.restart_data``), whatever wrote it."""
        return cls(comm, Simulation.from_restart(scene, data, engine=engine), cuts)

    def _install(self, owned_state, owned_springs):
        """Ghost selection, local Verlet list and pair cache for new owned particles (collective)."""
        r_max = float(global_max(self.comm, [owned_state.radius.max(initial=0.0)])[0])
        cutoff = (2.0 * r_max + self.scene.skin) * (1.0 + GHOST_MARGIN)
        s, owned, springs, plan = halo.select_ghosts(self.comm, self.box, owned_state, owned_springs, cutoff)
        if getattr(self, "state", None) is None:
            self.state = s
        else:  # Simulation.step holds on to the State object: keep it, replace its arrays
            for name in halo.PARTICLE_FIELDS:
                setattr(self.state, name, getattr(s, name))
            s = self.state
        self.owned, self.plan = owned, plan
        self.owned_springs = owned_springs
        for name, by_id in self.row_constants.items():
            setattr(self, name, by_id[s.id])
        self.glued = s.wall != 0
        if self.walls is not None:
            self.walls.attach(s, owned)
        self.nlist = VerletList(self.box, s.radius, self.scene.skin, glued=self.glued)
        pair_i, pair_j = self.nlist.build(s.position, s.time, s.radius)
        self.cache = pair_cache(pair_i, pair_j, s.radius, s.mass, self.glued, self.law, history=springs, ids=s.id)
        self.rebuilds += 1

    # ------------------------------------------------------------------ hooks
    def total(self, terms) -> float:
        return exact_total(self.comm, terms)

    def booked(self):
        return self.owned[self.contacts.i]

    def rebuild_due(self, growing) -> bool:
        """:meth:`refdem.neighbours.VerletList.excess` with the maxima taken over all ranks."""
        nl, s = self.nlist, self.state
        d_x = s.position[:, 0] - nl.reference[:, 0]
        d_y = s.position[:, 1] - nl.reference[:, 1]
        self.box.minimum_image(d_x, d_y, s.time)
        d_sq = float(np.max(d_x * d_x + d_y * d_y, initial=0.0))
        grown = float(np.max(s.radius - nl.radius, initial=0.0)) if growing else 0.0
        d_sq, grown = global_max(self.comm, [d_sq, grown])
        limit = 0.5 * nl.skin
        if growing:
            limit -= float(grown)
        if self.box.lees_edwards:
            limit -= 0.5 * abs(self.box.shear_rate * self.box.size[1] * (s.time - nl.reference_time))
        if limit <= 0:
            return True
        return math.sqrt(float(d_sq)) - limit > 0.0

    def check_finite(self):
        error = None
        try:
            super().check_finite()
        except SimulationError as exc:
            error = str(exc)
        errors = [e for e in (self.comm.allgather(error) if self.comm.size > 1 else [error]) if e]
        if errors:
            raise SimulationError(errors[0])

    def carried_history(self):
        """Contact history (springs included) booked here (pairs whose i is owned), by global ids."""
        cache = self.cache
        rows = cache.contacts[self.owned[cache.pair_i[cache.contacts]]]
        return carried_history(cache, self.state.id, rows)

    def _rebuild(self):
        """Migrate to the slab owners, reselect ghosts, rebuild the local list (collective)."""
        s = self.state
        self.check_finite()  # collective: an instability on any rank stops all before the exchange
        springs = self.carried_history()
        rows = np.nonzero(self.owned)[0]
        new_owner = slab_of(s.position[rows, 0], self.cuts)
        owned_state, owned_springs = halo.migrate(self.comm, s, self.owned, new_owner, springs)
        self._install(owned_state, owned_springs)

    def _compute_forces(self, initial=False):
        super()._compute_forces(initial)
        self.plan.exchange(self.force_arrays())

    # ------------------------------------------------------------------ output
    def global_view(self):
        """On rank 0: a serial :class:`Simulation` object holding the gathered global state and
        contact table (None on other ranks). Collective."""
        s, t = self.state, self.contacts
        rows = np.nonzero(self.owned)[0]
        part = halo.pack(s, rows)
        book = self.owned[t.i]
        table = {name: (None if value is None else value[book]) for name, value in vars(t).items()
                 if name not in TRANSIENT_FIELDS}
        table["i"], table["j"] = s.id[t.i[book]], s.id[t.j[book]]
        parts = self.comm.gather((part, table), root=0) if self.comm.size > 1 else [(part, table)]
        if self.comm.rank != 0:
            return None
        state = halo.concat([p[0] for p in parts], s.step, s.time)
        merged = {}
        for name in table:
            values = [p[1][name] for p in parts]
            merged[name] = None if values[0] is None else np.concatenate(values)
        n = state.n
        order = np.argsort(pair_key(merged["i"], merged["j"], n), kind="stable")
        contacts = ContactTable(**{name: (None if v is None else v[order]) for name, v in merged.items()})
        view = Simulation.__new__(Simulation)
        view.__dict__.update(
            scene=self.scene, box=self.box, law=self.law, dt=self.dt, state=state, contacts=contacts,
            frictional=self.frictional, track_dissipation=self.track_dissipation, stage=self.stage,
            stage_start_step=self.stage_start_step, shear_start_step=self.shear_start_step,
            owned=np.ones(n, dtype=bool), nlist=None, cache=None, walls=None, **self.row_constants)
        if self.walls is not None:
            walls = copy.copy(self.walls)
            walls.total = math.fsum
            walls.attach(state)
            view.walls = walls
        return view

    def observables(self):
        """refdem's observables of the global view on rank 0 (None on other ranks). Collective."""
        self._view = self.global_view()
        return None if self._view is None else self._view.observables()

    def restart_data(self):
        """refdem's restart data of the global view on rank 0 (None elsewhere). Collective."""
        view = self.global_view()
        return None if view is None else view.restart_data()

    def stats(self) -> dict:
        """Ghosts, owned particles and messages/bytes per step of this rank."""
        columns = 3 if self.frictional else 2
        return {"owned": int(np.count_nonzero(self.owned)), "ghosts": self.plan.n_ghosts,
                "halo_messages": self.plan.messages, "halo_bytes": self.plan.bytes_sent(columns),
                "rebuilds": self.rebuilds}


class RootWriter:
    """The writer interface of ``Simulation.run``: rank 0 writes the global view of the last
    :meth:`ParallelSimulation.observables` call with refdem's TrajectoryWriter; others do nothing."""

    def __init__(self, writer=None):
        self.writer = writer

    def write_frame(self, sim, observables):
        if self.writer is not None:
            self.writer.write_frame(sim._view, observables)

    def write_observables(self, sim, observables):
        if self.writer is not None:
            self.writer.write_observables(sim._view, observables)

    def close(self):
        if self.writer is not None:
            self.writer.close()
