"""Under mpirun: the engine is deterministic across processes (same scene, same bytes on every rank)."""

import hashlib

import numpy as np
import pytest

import refdem

from conftest import packing_scene


@pytest.mark.mpi(min_size=2)
def test_every_rank_computes_the_same_bits():
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    sim = refdem.Simulation(packing_scene(n=150, area_fraction=0.45, steps=300))
    sim.run(300)
    digest = hashlib.sha256(sim.state.position.tobytes() + sim.state.velocity.tobytes()
                            + sim.contacts.spring_t.tobytes()).hexdigest()
    digests = comm.allgather(digest)
    assert len(set(digests)) == 1, digests


@pytest.mark.mpi(min_size=2)
def test_exact_sum_is_order_independent_across_ranks():
    """observe.exact_sum of gathered terms gives the same bits whatever the split over ranks."""
    from mpi4py import MPI

    from refdem.engine.observe import exact_sum

    comm = MPI.COMM_WORLD
    terms = np.random.default_rng(3).standard_normal(10_001) * 10.0 ** np.random.default_rng(4).integers(-8, 8, 10_001)
    mine = terms[comm.rank::comm.size]
    gathered = np.concatenate(comm.allgather(mine))
    assert exact_sum(gathered) == exact_sum(terms)
    assert exact_sum(np.random.default_rng(5).permutation(terms)) == exact_sum(terms)
