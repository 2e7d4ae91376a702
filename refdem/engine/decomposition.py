r"""The decomposition of a run over processes: what a step needs beyond its own rows.

A :class:`~refdem.engine.simulate.Simulation` works on the rows of its :class:`~refdem.engine.state.State`
and asks its decomposition for everything that involves other processes:

* ``total(terms)``: the exact sum of per-particle or per-contact terms over the whole system
  (:func:`math.fsum` of every term, so the bits do not depend on how the terms are split);
* ``maximum(values)``: the element-wise maximum of a small array over all processes
  (order-free; the neighbour-list skin criterion, :meth:`refdem.engine.neighbours.VerletList.excess`);
* ``exchange(arrays)``: after a force evaluation, give the rows this process does not own
  (ghosts) their owners' values;
* ``booked(sim)``: the contacts this process accounts for (each contact once over all);
* ``first_error(message)``: the first error message of any process (all stop together);
* ``rebuild(sim)``: the neighbour-list rebuild (a distributed run migrates particles and
  selects ghosts first);
* ``gather(sim)``: the simulation seen whole (a distributed run gathers its rows on one
  process), for observables, frames and restarts.

:class:`SerialDecomposition` is the one-process case: every row is owned, sums and maxima
are local, nothing is exchanged. ``parallel.simulate.SlabDecomposition`` is the
distributed one (mpi4py, x slabs).
"""

from __future__ import annotations

import math

import numpy as np

from .forces import carried_history, pair_cache
from .observe import exact_sum


class SerialDecomposition:
    """One process holds and owns every particle."""

    def total(self, terms) -> float:
        """Exact, order-independent sum of ``terms`` (array or list of floats): ``math.fsum``'s float
        (:func:`refdem.engine.observe.exact_sum`)."""
        return exact_sum(terms)

    def maximum(self, values) -> np.ndarray:
        """Element-wise maximum over processes of a small float array: the values themselves."""
        return np.array(values, dtype=float)

    def exchange(self, arrays):
        """Nothing to exchange: there are no ghost rows."""

    def booked(self, sim):
        """Every contact of the table."""
        return slice(None)

    def first_error(self, message):
        """The error message of this process (None: no error)."""
        return message

    def carried_history(self, sim):
        """(id_i, id_j, values) of the contacts of the last force evaluation, by global ids."""
        return carried_history(sim.cache, sim.state.id)

    def rebuild(self, sim):
        """Rebuild the Verlet list and the pair cache, carrying the contact history over."""
        s = sim.state
        pair_i, pair_j = sim.nlist.build(s.position, s.time, s.radius)
        sim.cache = pair_cache(pair_i, pair_j, s.radius, s.mass, sim.glued, sim.law, history=sim.carried_history(),
                               ids=s.id)

    def gather(self, sim):
        """The simulation itself: it holds the whole system."""
        return sim


#: the decomposition of a serial run
SERIAL = SerialDecomposition()
