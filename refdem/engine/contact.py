r"""The contact law of 2D disks: conventions, and the numpy functions over arrays of contacts.

The equations are written once, in :mod:`refdem.engine.kernels` (kinematics, Coulomb cap, events)
and in the laws of :mod:`refdem.engine.laws` (elastic force, dashpots, energy; ``[contact] law``,
docs/contact_laws.md); the functions here apply them to arrays. Nothing here knows about
neighbour lists, boundaries or time stepping. Below, the linear law (the default):

Conventions (per contact between particles ``i`` and ``j``, ``id_i < id_j``):

.. math::

    \mathbf{d} = \mathbf{x}_j - \mathbf{x}_i \ (\text{minimum image}),\quad
    r = |\mathbf{d}|,\quad \mathbf{n} = \mathbf{d}/r,\quad
    \mathbf{t} = (-n_y, n_x),\quad \delta = R_i + R_j - r

    v_n = (\mathbf{v}_j - \mathbf{v}_i)\cdot\mathbf{n}, \qquad
    v_t = (\mathbf{v}_j - \mathbf{v}_i)\cdot\mathbf{t} - (\omega_i a_i + \omega_j a_j)

with lever arms :math:`a_i = R_i - \delta/2`, :math:`a_j = R_j - \delta/2` from the centres
to the contact point in the middle of the overlap (:math:`a_i + a_j = r`, so both
particles see the same contact point and angular momentum is conserved exactly).

Normal force on ``j`` (along :math:`+\mathbf{n}`; the force on ``i`` is opposite):

.. math::  F_n = k_n \delta - \eta_n v_n, \qquad \eta_n = \gamma_n m_\mathrm{eff}

optionally clipped to :math:`F_n \ge 0` (``clip_tension``; off by default so that the
exact restitution formulas hold). In general :math:`F_n = F^e_n(\delta) - \eta_n(\delta) v_n`,
with :math:`k_t(\delta)` and :math:`\eta_t(\delta)` below, all supplied by the law.

Tangential force on ``j`` (along :math:`+\mathbf{t}`), Cundall-Strack with the
variant used here stated exactly:

1. the spring is incremented with the slip velocity, :math:`\xi \leftarrow \xi + v_t\,\Delta t`
   (a new contact starts from :math:`\xi = 0`); in 2D :math:`\xi` is a signed scalar along
   :math:`\mathbf{t}`, so no frame rotation is needed;
2. trial force :math:`F_t^* = -k_t \xi - \eta_t v_t` (**damping is inside the Coulomb test**);
3. if :math:`|F_t^*| > \mu |F_n|` the contact slides: :math:`F_t = \mu |F_n|\,\mathrm{sign}(F_t^*)`
   and the spring is reset so that the same formula gives the capped force,
   :math:`\xi = -(F_t + \eta_t v_t)/k_t`. Hence :math:`|F_t| \le \mu |F_n|` holds at every step.

Torques (z components): :math:`\tau_i = -F_t a_i`, :math:`\tau_j = -F_t a_j`.

Units: any consistent set (the scenes are dimensionless: diameter ~ 1, density = mass per
area, kn = force per length in 2D).
"""

from __future__ import annotations

import numpy as np

from . import kernels
from .laws.linear import LinearLaw
from .laws.linear import binary_contact_time, binary_restitution, normal_damping_coefficient  # noqa: F401
from .laws.linear import elastic_force_n as _linear_elastic_force_n
from .laws.linear import restitution_damping_factor  # noqa: F401

#: the linear law (``[contact] law = "linear"``), under its historical name
ContactLaw = LinearLaw


def effective_mass(mass_i, mass_j):
    r""":math:`m_\mathrm{eff} = m_i m_j / (m_i + m_j)` (elementwise)."""
    return mass_i * mass_j / (mass_i + mass_j)


def lever_arms(radius_i, radius_j, overlap):
    r"""Distances :math:`a_i = R_i - \delta/2`, :math:`a_j = R_j - \delta/2` from the centres to the contact point."""
    return kernels.lever_arm(radius_i, overlap), kernels.lever_arm(radius_j, overlap)


def relative_velocities(n_x, n_y, dv_x, dv_y, omega_i, omega_j, arm_i, arm_j):
    r"""Normal and tangential (contact-point slip) relative velocities of j with respect to i.

    ``n_x, n_y`` : unit normal components (from i to j); ``dv_x, dv_y`` : components of
    :math:`\mathbf{v}_j - \mathbf{v}_i`; ``arm_*`` the lever arms (:func:`lever_arms`).
    ``omega_*`` may be ``None`` for a scene without rotation (frictionless): then
    :math:`v_t` is not needed and ``None`` is returned for it.
    """
    v_n = kernels.normal_velocity(n_x, n_y, dv_x, dv_y)
    if omega_i is None:
        return v_n, None
    return v_n, kernels.slip_velocity(n_x, n_y, dv_x, dv_y, omega_i, omega_j, arm_i, arm_j)


def law_normal_force(elastic, eta, v_n, clip_tension=False):
    r""":math:`F_n = F^e_n - \eta_n v_n` on j along +n, optionally clipped at 0 (any law)."""
    force_n = kernels.normal_force(elastic, eta, v_n)
    if clip_tension:
        force_n = kernels.without_tension(force_n)
    return force_n


def normal_force(overlap, v_n, kn, eta_n, clip_tension=False):
    r"""Linear law: :math:`F_n = k_n\delta - \eta_n v_n` on j along +n."""
    return law_normal_force(_linear_elastic_force_n(overlap, (kn,)), eta_n, v_n, clip_tension)


def tangential_force(spring_t, v_t, force_n, kt, eta_t, friction):
    r"""Cundall-Strack tangential force with the Coulomb cap (variant in the module docstring).

    Parameters
    ----------
    spring_t : (M,) spring elongation :math:`\xi` **after** this step's increment.
    v_t : (M,) slip velocity.  force_n : (M,) normal force.
    kt, eta_t : stiffness and dashpot coefficient (scalars or (M,)).  friction : :math:`\mu`.

    Returns
    -------
    force_t : (M,) force on j along +t.
    spring_t : (M,) spring after the Coulomb reset (equal to the input where not sliding).
    sliding : (M,) bool.
    """
    trial = kernels.trial_force_t(kt, spring_t, eta_t, v_t)
    limit = kernels.coulomb_limit(friction, force_n)
    sliding = kernels.is_sliding(trial, limit)
    slide = np.nonzero(sliding)[0]
    if not slide.size:
        return trial, spring_t, sliding
    # only the sliding contacts change (usually a minority): update them in place
    force_t, spring_t = trial, spring_t.copy()
    capped = kernels.coulomb_capped_force(limit[slide], trial[slide])
    force_t[slide] = capped
    spring_t[slide] = kernels.spring_after_slip(capped, _rows(eta_t, slide), v_t[slide], _rows(kt, slide))
    return force_t, spring_t, sliding


def own_tangential_force(spring_t, v_free, force_n, kt, eta_t, friction, half_dt_over_mass, inverse):
    r"""Tangential force of persistent contacts with the own-contact implicit dashpot of the resolved scheme
    (:func:`refdem.engine.kernels.own_trial_force`; ``v_free`` the predicted slip without the contact's own old
    force, :func:`refdem.engine.kernels.own_free_slip`; ``half_dt_over_mass`` :math:`\Delta t/(2m_t)`,
    ``inverse`` :math:`1/(1 + h_t\eta_t)`: :func:`refdem.engine.kernels.own_contact_inverses`). Returns
    (force_t, spring_t, sliding, trial), the trial force the sticking slip gives (the Coulomb test's)."""
    trial = kernels.own_trial_force(kt, spring_t, eta_t, v_free, inverse)
    limit = kernels.coulomb_limit(friction, force_n)
    sliding = kernels.is_sliding(trial, limit)
    force_t, spring_t = trial.copy(), spring_t.copy()
    slide = np.nonzero(sliding)[0]
    if slide.size:
        capped = kernels.coulomb_capped_force(limit[slide], trial[slide])
        force_t[slide] = capped
        spring_t[slide] = kernels.own_spring_after_slip(capped, _rows(eta_t, slide), v_free[slide],
                                                        half_dt_over_mass[slide], _rows(kt, slide))
    return force_t, spring_t, sliding, trial


def _rows(value, rows):
    """``value[rows]`` of a per-contact array; a scalar as it is."""
    return value[rows] if np.ndim(value) else value
