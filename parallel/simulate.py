"""The refdem loop over a rank's local arrays (owned particles + ghosts, sorted by global id).

A distributed run is a :class:`refdem.engine.simulate.Simulation` whose decomposition is a
:class:`SlabDecomposition`: ``step``, ``run``, ``run_scene``, the stages, the boundaries,
the contact law, the integrator and the observables are refdem's own code, and nothing of
it is overridden. The decomposition answers what involves the other ranks:

* ``total`` (exact sums over all ranks), ``maximum`` (the skin criterion's maxima),
  ``booked`` (contacts whose i is owned here), ``first_error`` (an instability on any rank
  stops all);
* ``rebuild``: migration, ghost selection and the local Verlet list with carried springs;
* ``exchange``: after refdem's force evaluation, the halo exchange of the ghosts' complete
  forces and torques, so that every elementwise update keeps ghost rows equal to their
  owners' rows;
* ``gather``: the owned rows and booked contacts are gathered on rank 0 into a global
  State and ContactTable (the serial ones, bit for bit) held by a serial view of the
  simulation; refdem's own ``observables``, the writer and ``restart_data`` run on it.

A run starts from a serial :class:`~refdem.engine.simulate.Simulation` (scene start or
:meth:`~refdem.engine.simulate.Simulation.from_restart`): it does the stage set-up and the first
force evaluation exactly as refdem does, then :meth:`SlabDecomposition.distribute` keeps
every rank's slab.
"""

from __future__ import annotations

import copy

import numpy as np

from refdem.engine.decomposition import SERIAL
from refdem.engine.forces import TRANSIENT_FIELDS, ContactTable, carried_history, pair_cache
from refdem.engine.neighbours import VerletList, pair_key
from refdem.engine.simulate import Simulation
from refdem.engine.state import State

from . import halo
from .decompose import slab_cuts, slab_of
from .reduce import exact_total, global_max

#: relative safety margin on the ghost cutoff (more ghosts never change a result)
GHOST_MARGIN = 1e-9


class SlabDecomposition:
    """The rows of a rank in a slab decomposition along x over ``comm`` (see :mod:`refdem.engine.decomposition`).

    ``cuts``: slab cut points (K + 1,) along x (None: equal-count x quantiles at
    :meth:`distribute`). ``plan``: the :class:`~parallel.halo.HaloPlan` of the last rebuild;
    ``rebuilds`` counts the rebuilds (the first selection of ghosts included); ``view`` is
    the last gathered view (:meth:`gather`; None off rank 0), the one :class:`RootWriter` writes.
    """

    def __init__(self, comm, cuts=None):
        self.comm = comm
        self.cuts = None if cuts is None else np.asarray(cuts)
        self.plan = None
        self.rebuilds = 0
        self.view = None

    # ------------------------------------------------------------------ reductions
    def total(self, terms) -> float:
        """``math.fsum`` of the terms of every rank."""
        return exact_total(self.comm, terms)

    def maximum(self, values):
        """Element-wise maximum over ranks (an order-free MPI MAX)."""
        return global_max(self.comm, values)

    def first_error(self, message):
        """The first error message over the ranks (None: no rank has one)."""
        errors = [e for e in (self.comm.allgather(message) if self.comm.size > 1 else [message]) if e]
        return errors[0] if errors else None

    def booked(self, sim):
        """Contacts whose i is owned here."""
        return sim.owned[sim.contacts.i]

    def exchange(self, arrays):
        """Ghost rows of ``arrays`` get their owners' values (:meth:`~parallel.halo.HaloPlan.exchange`)."""
        self.plan.exchange(arrays)

    # ------------------------------------------------------------------ rows
    def carried_history(self, sim):
        """Contact history (springs included) booked here (pairs whose i is owned), by global ids."""
        cache = sim.cache
        rows = cache.contacts[sim.owned[cache.pair_i[cache.contacts]]]
        return carried_history(cache, sim.state.id, rows)

    def distribute(self, sim):
        """Make the serial ``sim`` (identical on every rank) this rank's part: owned slab + ghosts. Collective."""
        g = sim.state
        if self.cuts is None:
            self.cuts = slab_cuts(g.position[:, 0], self.comm.size, sim.box.size[0])
        springs = sim.carried_history()
        if springs is None:
            springs = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 4)))
        t = sim.contacts
        owner = slab_of(g.position[:, 0], self.cuts)
        rows = np.nonzero(owner == self.comm.rank)[0]
        owned_state = State(**halo.pack(g, rows), step=g.step, time=g.time)
        sim.decomposition = self
        sim.boundaries = tuple(copy.copy(boundary) for boundary in sim.boundaries)
        sim.state = None
        self._install(sim, owned_state, halo.springs_of(springs, owned_state.id))
        # the contact table of the serial start, restricted to the local pairs (rows of the local state)
        local = np.zeros(g.n, dtype=bool)
        local[sim.state.id] = True
        keep = local[t.i] & local[t.j]
        fields = {name: (None if value is None else value[keep]) for name, value in vars(t).items()
                  if name not in TRANSIENT_FIELDS}
        fields["i"] = np.searchsorted(sim.state.id, t.i[keep])
        fields["j"] = np.searchsorted(sim.state.id, t.j[keep])
        sim.contacts = ContactTable(**fields)

    def rebuild(self, sim):
        """Migrate to the slab owners, reselect ghosts, rebuild the local list (collective)."""
        s = sim.state
        springs = sim.carried_history()
        rows = np.nonzero(sim.owned)[0]
        new_owner = slab_of(s.position[rows, 0], self.cuts)
        owned_state, owned_springs = halo.migrate(self.comm, s, sim.owned, new_owner, springs)
        self._install(sim, owned_state, owned_springs)

    def _install(self, sim, owned_state, owned_springs):
        """Ghost selection, local Verlet list and pair cache for new owned particles (collective)."""
        r_max = float(global_max(self.comm, [owned_state.radius.max(initial=0.0)])[0])
        cutoff = (2.0 * r_max + sim.scene.skin) * (1.0 + GHOST_MARGIN)
        s, owned, springs, plan = halo.select_ghosts(self.comm, sim.box, owned_state, owned_springs, cutoff)
        if sim.state is None:
            sim.state = s
        else:  # Simulation.step holds on to the State object: keep it, replace its arrays
            for name in halo.PARTICLE_FIELDS:
                setattr(sim.state, name, getattr(s, name))
            s = sim.state
        sim.owned, self.plan = owned, plan
        sim.set_rows()
        for boundary in sim.boundaries:
            boundary.attach(s, owned)
        sim.nlist = VerletList(sim.box, s.radius, sim.scene.skin, glued=sim.glued, search=sim.loops.pair_search)
        pair_i, pair_j = sim.nlist.build(s.position, s.time, s.radius)
        sim.cache = pair_cache(pair_i, pair_j, s.radius, s.mass, sim.glued, sim.law, history=springs, ids=s.id)
        self.rebuilds += 1

    def stats(self, sim) -> dict:
        """Owned particles, ghosts, messages and bytes per step of this rank, and the rebuilds."""
        columns = 3 if sim.frictional else 2
        return {"owned": int(np.count_nonzero(sim.owned)), "ghosts": self.plan.n_ghosts,
                "halo_messages": self.plan.messages, "halo_bytes": self.plan.bytes_sent(columns),
                "rebuilds": self.rebuilds}

    # ------------------------------------------------------------------ output
    def gather(self, sim):
        """On rank 0: a serial view of ``sim`` holding the gathered global state and contact table
        (None on other ranks). Collective."""
        s, t = sim.state, sim.contacts
        rows = np.nonzero(sim.owned)[0]
        part = halo.pack(s, rows)
        book = sim.owned[t.i]
        table = {name: (None if value is None else value[book]) for name, value in vars(t).items()
                 if name not in TRANSIENT_FIELDS}
        table["i"], table["j"] = s.id[t.i[book]], s.id[t.j[book]]
        parts = self.comm.gather((part, table), root=0) if self.comm.size > 1 else [(part, table)]
        if self.comm.rank != 0:
            self.view = None
            return None
        state = halo.concat([p[0] for p in parts], s.step, s.time)
        merged = {}
        for name in table:
            values = [p[1][name] for p in parts]
            merged[name] = None if values[0] is None else np.concatenate(values)
        order = np.argsort(pair_key(merged["i"], merged["j"], state.n), kind="stable")
        view = copy.copy(sim)
        view.decomposition = SERIAL
        view.state = state
        view.contacts = ContactTable(**{name: (None if v is None else v[order]) for name, v in merged.items()})
        view.owned = np.ones(state.n, dtype=bool)
        view.nlist = view.cache = None
        view.set_rows()
        view.boundaries = tuple(copy.copy(boundary) for boundary in sim.boundaries)
        for boundary in view.boundaries:
            boundary.attach(state)
        self.view = view
        return view


def distribute(comm, sim: Simulation, cuts=None) -> Simulation:
    """Split the serial ``sim`` (identical on every rank) over ``comm`` in x slabs, and return it.

    ``sim`` stays a :class:`~refdem.engine.simulate.Simulation`: only its ``decomposition``
    becomes a :class:`SlabDecomposition` (and its rows this rank's owned particles and
    ghosts), so ``step``, ``run``, ``run_scene``, the stages and the output are refdem's own.
    ``cuts``: slab cut points (K + 1,) along x; default: equal-count x quantiles of ``sim``.
    The same as ``Simulation(scene, decomposition=SlabDecomposition(comm, cuts))``, for a
    Simulation that already exists (``python -m parallel run`` writes its first frame
    before it distributes it). Collective.
    """
    SlabDecomposition(comm, cuts).distribute(sim)
    return sim


class RootWriter:
    """The writer interface of ``Simulation.run``: rank 0 writes the global view of the last
    :meth:`~refdem.engine.simulate.Simulation.observables` call of a distributed run with refdem's TrajectoryWriter; others do nothing."""

    def __init__(self, writer=None):
        self.writer = writer

    def write_frame(self, sim, observables):
        if self.writer is not None:
            self.writer.write_frame(sim.decomposition.view, observables)

    def write_observables(self, sim, observables):
        if self.writer is not None:
            self.writer.write_observables(sim.decomposition.view, observables)

    def close(self):
        if self.writer is not None:
            self.writer.close()
