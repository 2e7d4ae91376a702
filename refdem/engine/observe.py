r"""Observables of one frame, computed only at output steps.

Every global sum is exactly rounded with :func:`math.fsum`, so it does not depend on the
order of the terms (the same value from any number of ranks).

* ``kinetic_energy`` :math:`\tfrac12\sum_p m_p v_p^2` and ``rotational_energy``
  :math:`\tfrac12\sum_p I_p\omega_p^2` over free particles (wall particles excluded).
* ``elastic_energy`` :math:`\sum_c \delta_c^2`: the paper's definition (a length squared).
* ``elastic_energy_physical`` :math:`\sum_c \int_0^{\delta_c} F^e_n + \tfrac12 k_t(\delta_c)\xi_c^2`
  (the law's; linear: :math:`\tfrac12 k_n\sum_c\delta_c^2 + \tfrac12 k_t\sum_c\xi_c^2`).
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


#: what :func:`exact_sum` calls instead of ``math.fsum`` (the same floats): None, or the compiled
#: sum that :mod:`refdem.engine.compiled` registers when it is imported
_EXACT_SUM = None


def use_exact_sum(function):
    """Make :func:`exact_sum` call ``function(values)``, which must return ``math.fsum``'s float
    (:func:`refdem.engine.compiled.exact_sum`); None: ``math.fsum``."""
    global _EXACT_SUM
    _EXACT_SUM = function


def exact_sum_kernel():
    """The function :func:`exact_sum` calls (None: ``math.fsum``)."""
    return _EXACT_SUM


def exact_sum(values) -> float:
    """Order-independent, exactly rounded sum of an array: ``math.fsum``'s float (computed by the
    compiled engine's implementation of the same algorithm once that engine is loaded)."""
    values = np.asarray(values, dtype=float).ravel()
    if _EXACT_SUM is not None:
        return _EXACT_SUM(values)
    return math.fsum(values.tolist())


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


def elastic_energy_physical(overlap, spring_t, law) -> float:
    r"""Elastic energy of the contacts, :math:`\sum_c \int_0^{\delta_c} F^e_n + \tfrac12 k_t(\delta_c)\xi_c^2`
    (energy per unit depth; the linear law: :math:`\tfrac12 k_n\sum\delta^2 + \tfrac12 k_t\sum\xi^2`)."""
    return exact_sum(np.concatenate(law.elastic_energy(overlap, spring_t)))


def coordination(i, j, free) -> float:
    """Mean contacts per free particle; a contact with a wall particle counts for its free partner."""
    n_free = int(np.count_nonzero(free))
    if n_free == 0:
        return 0.0
    return float(np.count_nonzero(free[i]) + np.count_nonzero(free[j])) / n_free


def contact_numbers(i, j, n):
    """Number of contacts of every particle (n,) int."""
    return np.bincount(np.concatenate([i, j]), minlength=n)


def contact_stress(force_on_j, separation, area):
    r"""Love-Weber contact stress (2, 2), compression positive: :math:`\frac1A\sum_c f_a^c l_b^c`."""
    contact = np.empty((2, 2))
    for a in range(2):
        for b in range(2):
            contact[a, b] = exact_sum(force_on_j[:, a] * separation[:, b]) / area
    return contact


def kinetic_stress(mass, velocity, area, free=None, mean_velocity=None):
    r"""Kinetic stress (2, 2) :math:`\frac1A\sum_p m_p v'_a v'_b`, velocities relative to ``mean_velocity``."""
    kinetic = np.empty((2, 2))
    v = velocity if mean_velocity is None else velocity - mean_velocity
    if free is not None:
        v, mass = v[free], mass[free]
    for a in range(2):
        for b in range(2):
            kinetic[a, b] = exact_sum(mass * v[:, a] * v[:, b]) / area
    return kinetic


def stress_tensor(force_on_j, separation, mass, velocity, area, free=None, mean_velocity=None):
    r"""Love-Weber contact stress plus kinetic stress (2, 2), compression positive.

    Returns (total, contact part, kinetic part)."""
    contact = contact_stress(force_on_j, separation, area)
    kinetic = kinetic_stress(mass, velocity, area, free, mean_velocity)
    return contact + kinetic, contact, kinetic


def frame_observables(state, table, law, area, mean_velocity=None, track_dissipation=True) -> dict:
    """The standard observables of a frame (see the module docstring) as a dict of floats/arrays."""
    free = state.free
    stress, contact, kinetic = stress_tensor(table.force_vectors(), table.separation, state.mass, state.velocity,
                                             area, free, mean_velocity)
    observables = {
        "kinetic_energy": kinetic_energy(state.mass, state.velocity, free),
        "rotational_energy": rotational_energy(state.inertia, state.omega, free),
        "elastic_energy": elastic_energy(table.overlap),
        "elastic_energy_physical": elastic_energy_physical(table.overlap, table.spring_t, law),
        "dissipated_energy": exact_sum(state.dissipated),
        "coordination": coordination(table.i, table.j, free),
        "contacts": float(len(table)),
        "stress": stress,
        "stress_contact": contact,
        "stress_kinetic": kinetic,
        "pressure": 0.5 * (stress[0, 0] + stress[1, 1]),
    }
    if not track_dissipation:
        del observables["dissipated_energy"]
    return observables


def velocity_profile(y, vx, y_low, y_high, bins):
    """Mean v_x in ``bins`` equal slabs of [y_low, y_high) (NaN where a slab is empty): (centres, mean)."""
    edges = np.linspace(y_low, y_high, bins + 1)
    index = np.clip(np.searchsorted(edges, y, side="right") - 1, 0, bins - 1)
    inside = (y >= y_low) & (y < y_high)
    count = np.bincount(index[inside], minlength=bins)
    total = np.bincount(index[inside], vx[inside], minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return 0.5 * (edges[1:] + edges[:-1]), mean


#: number of slabs of the binned velocity profile written with every frame of a shear scene
PROFILE_BINS = 32


def shear_observables(sim, contact=None) -> dict:
    r"""Observables of a shear scene (rough walls or Lees-Edwards), see ``docs/shear_cell.md``.

    The boundary that drives the shear (the first of ``sim.boundaries`` with a
    :meth:`~refdem.engine.boundary.Boundary.sheared_layer`) gives the layer, the imposed rate and
    strain, and its own observables. ``shear_stress_virial`` is :math:`-\sigma_{xy}` of the
    Love-Weber stress over the layer (compression positive, so positive when resisting shear
    towards +x at the top); ``normal_stress`` is :math:`\sigma_{yy}`. The kinetic part uses
    velocities relative to the binned mean profile. ``inertial_number``
    :math:`I = \dot\gamma \bar d/\sqrt{P/\rho}` uses the imposed shear rate and the layer's
    pressure; ``savage_number`` is :math:`I^2`; ``friction_coefficient`` is the layer's shear
    stress over its pressure. ``contact`` : the contact part of the stress over the same area,
    if already computed (:func:`frame_observables` has it), so that it is not summed twice.
    """
    from .walls import disk_area_in_slab

    s, table = sim.state, sim.contacts
    start = None if sim.shear_start_step is None else sim.shear_start_step * sim.dt
    layer = next(lay for lay in (b.sheared_layer(s, start) for b in sim.boundaries) if lay is not None)
    free = s.wall == 0
    d_mean = float(2.0 * s.radius[free].mean())
    rho = float(s.mass[free][0] / (np.pi * s.radius[free][0] ** 2))
    Lx = sim.box.size[0]
    y_low, y_high = layer.y_low, layer.y_high
    gap = y_high - y_low
    centres, profile = velocity_profile(s.position[free, 1], s.velocity[free, 0], y_low, y_high, PROFILE_BINS)
    # per-particle mean flow from its slab (0 in empty slabs, which hold no particle anyway)
    index = np.clip(((s.position[:, 1] - y_low) / (y_high - y_low) * PROFILE_BINS).astype(int), 0, PROFILE_BINS - 1)
    mean_flow = np.zeros_like(s.velocity)
    mean_flow[:, 0] = np.nan_to_num(profile)[index]
    area = Lx * gap
    if contact is None:
        contact = contact_stress(table.force_vectors(), table.separation, area)
    stress = contact + kinetic_stress(s.mass, s.velocity, area, free, mean_flow)
    obs = {
        "strain": layer.strain,
        "shear_rate": layer.rate,
        "gap": gap,
        "shear_stress_virial": -stress[0, 1],
        "normal_stress": stress[1, 1],
        "kinetic_energy_fluct": kinetic_energy(s.mass, s.velocity, free, mean_flow),
        "velocity_profile": profile,
        "velocity_profile_y": centres,
    }
    z = contact_numbers(table.i, table.j, s.n)[free]
    obs["rattler_fraction"] = float(np.count_nonzero(z < 2)) / max(len(z), 1)
    obs["no_contact_fraction"] = float(np.count_nonzero(z == 0)) / max(len(z), 1)
    obs.update(layer.observables)
    low, high = y_low + layer.bulk_margin * d_mean, y_high - layer.bulk_margin * d_mean
    if high > low:
        covered = disk_area_in_slab(s.position[free, 1], s.radius[free], low, high)
        obs["area_fraction_bulk"] = exact_sum(covered) / (Lx * (high - low))
    else:
        obs["area_fraction_bulk"] = float("nan")
    pressure = obs[layer.pressure]
    inertial = layer.rate * d_mean / math.sqrt(pressure / rho) if pressure > 0 else float("nan")
    obs["inertial_number"] = inertial
    obs["savage_number"] = inertial * inertial
    obs["friction_coefficient"] = obs[layer.shear_stress] / pressure if pressure > 0 else float("nan")
    return obs
