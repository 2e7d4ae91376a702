"""Ghosts, migration (with the tangential springs) and the per-step force halo exchange.

A rank's local :class:`~refdem.engine.state.State` holds its owned particles plus ghosts, sorted
by global id. At a neighbour-list rebuild:

1. every owned particle goes to the owner of the slab that contains its x
   (:func:`migrate`), with all of its per-particle state and the tangential springs
   ``(id_i, id_j, spring)`` of its contacts as i (the springs its old owner booked);
2. each rank publishes the x-extent of its new owned particles, and every owner sends
   each other rank the particles within the cutoff of that extent (through the periodic
   and Lees-Edwards images, :func:`refdem.parallel.decompose.ghost_mask`), again with
   their springs (:func:`select_ghosts`).

Between rebuilds the ghost rows are kept bit-identical to their owners' rows: all updates
of the loop are elementwise except the force sums, so after each force evaluation the
owners send their ghosts' complete force and torque (:class:`HaloPlan.exchange`), one
message per neighbour rank per step. The kick, drift, wrap, growth and drag applied to a
ghost row are then exactly the ones its owner applies.
"""

from __future__ import annotations

import numpy as np

from refdem.engine.state import State

from .decompose import ghost_mask

#: per-particle fields of State that travel with a particle
PARTICLE_FIELDS = ("position", "velocity", "omega", "force", "torque", "dissipated", "radius", "mass", "inertia",
                   "wall", "id")


def pack(state: State, rows) -> dict:
    """The per-particle state of ``rows`` (a dict of arrays)."""
    return {name: getattr(state, name)[rows] for name in PARTICLE_FIELDS}


def concat(parts, step, time) -> State:
    """One State from packed parts, sorted by id."""
    parts = [p for p in parts if p is not None]
    merged = {name: np.concatenate([p[name] for p in parts]) for name in PARTICLE_FIELDS}
    order = np.argsort(merged["id"], kind="stable")
    return State(**{name: value[order] for name, value in merged.items()}, step=step, time=time)


def springs_of(springs, ids):
    """The springs (id_i, id_j, value) whose id_i is in ``ids`` (sorted array)."""
    id_i, id_j, value = springs
    if len(ids) == 0 or len(id_i) == 0:
        return id_i[:0], id_j[:0], value[:0]
    where = np.minimum(np.searchsorted(ids, id_i), len(ids) - 1)
    keep = ids[where] == id_i
    return id_i[keep], id_j[keep], value[keep]


def join_springs(parts):
    parts = [p for p in parts if p is not None]
    if not parts:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(3))


def migrate(comm, state: State, owned, new_owner, springs):
    """Send every owned particle (rows ``owned``) to ``new_owner`` (rank per owned row) with its springs.

    Returns (the new owned State, sorted by id; the springs of the new owned particles)."""
    rows = np.nonzero(owned)[0]
    outgoing = []
    for q in range(comm.size):
        mine = rows[new_owner == q]
        ids = state.id[mine]
        outgoing.append((pack(state, mine), springs_of(springs, ids)) if len(mine) else None)
    # the particles that stay are most of them: they are kept here, not pickled through alltoall
    staying = outgoing[comm.rank]
    outgoing[comm.rank] = None
    incoming = comm.alltoall(outgoing) if comm.size > 1 else outgoing
    incoming[comm.rank] = staying
    got = [p for p in incoming if p is not None]
    if got:
        mine = concat([p[0] for p in got], state.step, state.time)
    else:
        mine = concat([pack(state, rows[:0])], state.step, state.time)
    return mine, join_springs([p[1] for p in got])


def select_ghosts(comm, box, owned_state: State, owned_springs, cutoff):
    """Exchange ghosts for the owned particles ``owned_state`` (sorted by id).

    Returns (local State = owned + ghosts sorted by id, owned mask, springs of every local
    particle as i, :class:`HaloPlan`, ghosts received per rank)."""
    x = owned_state.position[:, 0]
    extent = (float(x.min()), float(x.max())) if len(x) else None
    extents = comm.allgather(extent) if comm.size > 1 else [extent]
    outgoing, sent_ids = [], []
    for q, ext in enumerate(extents):
        if q == comm.rank or ext is None or owned_state.n == 0:
            outgoing.append(None)
            sent_ids.append(None)
            continue
        rows = np.nonzero(ghost_mask(box, owned_state.position, owned_state.time, ext[0], ext[1], cutoff))[0]
        if len(rows) == 0:
            outgoing.append(None)
            sent_ids.append(None)
            continue
        ids = owned_state.id[rows]
        outgoing.append((pack(owned_state, rows), springs_of(owned_springs, ids)))
        sent_ids.append(ids)
    incoming = comm.alltoall(outgoing) if comm.size > 1 else outgoing
    parts = [pack(owned_state, slice(None))] + [p[0] for p in incoming if p is not None]
    local = concat(parts, owned_state.step, owned_state.time)
    owned = np.zeros(local.n, dtype=bool)
    owned[np.searchsorted(local.id, owned_state.id)] = True
    springs = join_springs([owned_springs] + [p[1] for p in incoming if p is not None])
    send = {q: np.searchsorted(local.id, ids) for q, ids in enumerate(sent_ids) if ids is not None}
    recv = {q: np.searchsorted(local.id, p[0]["id"]) for q, p in enumerate(incoming) if p is not None}
    return local, owned, springs, HaloPlan(comm, send, recv)


class HaloPlan:
    """Which local rows go to (``send[q]``) and come from (``recv[q]``) each neighbour rank q.

    Rows are in id order on both sides, so a message is a plain contiguous float64 block.
    """

    def __init__(self, comm, send: dict, recv: dict):
        self.comm, self.send, self.recv = comm, send, recv

    @property
    def n_ghosts(self) -> int:
        return int(sum(len(r) for r in self.recv.values()))

    @property
    def messages(self) -> int:
        """Messages this rank sends per exchange."""
        return len(self.send)

    def bytes_sent(self, columns) -> int:
        return int(sum(len(r) for r in self.send.values())) * 8 * columns

    def exchange(self, columns):
        """Overwrite the ghost rows of ``columns`` (list of (N,) or (N, k) float arrays) with the owners' values."""
        if not self.send and not self.recv:
            return
        from .reduce import wait

        def block(rows):
            return np.column_stack([c[rows].reshape(len(rows), -1) for c in columns])

        requests, buffers = [], {}
        width = sum(1 if c.ndim == 1 else c.shape[1] for c in columns)
        for q, rows in self.recv.items():
            buffers[q] = np.empty((len(rows), width))
            requests.append(self.comm.Irecv(buffers[q], source=q, tag=77))
        outgoing = []
        for q, rows in self.send.items():
            outgoing.append(np.ascontiguousarray(block(rows)))
            requests.append(self.comm.Isend(outgoing[-1], dest=q, tag=77))
        wait(*requests)
        for q, rows in self.recv.items():
            data, k = buffers[q], 0
            for c in columns:
                if c.ndim == 1:
                    c[rows] = data[:, k]
                    k += 1
                else:
                    c[rows] = data[:, k:k + c.shape[1]]
                    k += c.shape[1]
