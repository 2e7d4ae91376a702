r"""Observables of one frame, computed only at output steps.

Every global sum is exactly rounded with :func:`math.fsum`, so it does not depend on the
order of the terms (the same value from any number of ranks).

* ``kinetic_energy`` :math:`\tfrac12\sum_p m_p v_p^2` and ``rotational_energy``
  :math:`\tfrac12\sum_p I_p\omega_p^2` over free particles (wall particles excluded).
* ``elastic_energy`` :math:`\sum_c \delta_c^2`: the paper's definition (a length squared).
* ``elastic_energy_physical`` :math:`\tfrac12 k_n\sum_c\delta_c^2 + \tfrac12 k_t\sum_c\xi_c^2`.
* ``dissipated_energy``: energy lost in dashpots and sliding since step 0.
* ``coordination``: mean number of contacts of a free particle (wall contacts count).
* ``stress`` (2, 2), compression positive:
  :math:`\sigma_{ab} = \frac1A\left[\sum_c f_a^c l_b^c + \sum_p m_p v'_a v'_b\right]`,
  :math:`\mathbf{f}^c` the force on j, :math:`\mathbf{l}^c = \mathbf{x}_j - \mathbf{x}_i`,
  :math:`\mathbf{v}'` the velocity relative to the imposed mean flow (see
  ``mean_velocity``), A the area of the region.
"""

from __future__ import annotations

import math

import numpy as np


def exact_sum(values) -> float:
    """Order-independent, exactly rounded sum of an array (``math.fsum``)."""
    return math.fsum(np.asarray(values, dtype=float).ravel().tolist())


def kinetic_energy(mass, velocity, free=None, mean_velocity=None) -> float:
    r""":math:`\tfrac12\sum m (\mathbf{v}-\mathbf{u})^2` over ``free`` particles (u: mean flow, optional)."""
    v = velocity if mean_velocity is None else velocity - mean_velocity
    terms = 0.5 * mass * (v[:, 0] ** 2 + v[:, 1] ** 2)
    return exact_sum(terms if free is None else terms[free])


def rotational_energy(inertia, omega, free=None) -> float:
    terms = 0.5 * inertia * omega**2
    return exact_sum(terms if free is None else terms[free])


def elastic_energy(overlap) -> float:
    r"""The paper's elastic energy :math:`\sum_c \delta_c^2` (length squared)."""
    return exact_sum(overlap * overlap)


def elastic_energy_physical(overlap, spring_t, kn, kt) -> float:
    r""":math:`\tfrac12 k_n\sum\delta^2 + \tfrac12 k_t\sum\xi^2` (energy per unit depth)."""
    return exact_sum(np.concatenate([0.5 * kn * overlap * overlap, 0.5 * kt * spring_t * spring_t]))


def coordination(i, j, free) -> float:
    """Mean contacts per free particle; a contact with a wall particle counts for its free partner."""
    n_free = int(np.count_nonzero(free))
    if n_free == 0:
        return 0.0
    return float(np.count_nonzero(free[i]) + np.count_nonzero(free[j])) / n_free


def contact_numbers(i, j, n):
    """Number of contacts of every particle (n,) int."""
    return np.bincount(np.concatenate([i, j]), minlength=n)


def stress_tensor(force_on_j, separation, mass, velocity, area, free=None, mean_velocity=None):
    r"""Love-Weber contact stress plus kinetic stress (2, 2), compression positive.

    Returns (total, contact part, kinetic part)."""
    contact = np.empty((2, 2))
    kinetic = np.empty((2, 2))
    v = velocity if mean_velocity is None else velocity - mean_velocity
    if free is not None:
        v, mass = v[free], mass[free]
    for a in range(2):
        for b in range(2):
            contact[a, b] = exact_sum(force_on_j[:, a] * separation[:, b]) / area
            kinetic[a, b] = exact_sum(mass * v[:, a] * v[:, b]) / area
    return contact + kinetic, contact, kinetic


def frame_observables(state, table, law, area, mean_velocity=None) -> dict:
    """The standard observables of a frame (see the module docstring) as a dict of floats/arrays."""
    free = state.free
    stress, contact, kinetic = stress_tensor(table.force_vectors(), table.separation, state.mass, state.velocity,
                                             area, free, mean_velocity)
    return {
        "kinetic_energy": kinetic_energy(state.mass, state.velocity, free),
        "rotational_energy": rotational_energy(state.inertia, state.omega, free),
        "elastic_energy": elastic_energy(table.overlap),
        "elastic_energy_physical": elastic_energy_physical(table.overlap, table.spring_t, law.kn, law.kt),
        "dissipated_energy": exact_sum(state.dissipated),
        "coordination": coordination(table.i, table.j, free),
        "contacts": float(len(table)),
        "stress": stress,
        "stress_contact": contact,
        "stress_kinetic": kinetic,
        "pressure": 0.5 * (stress[0, 0] + stress[1, 1]),
    }
