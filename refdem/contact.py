r"""The contact law: linear spring-dashpot with Cundall-Strack friction, for 2D disks.

This is the one file to open to see the physics. Everything here is a pure function of
arrays over contacts; nothing knows about neighbour lists, boundaries or time stepping.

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
exact restitution formulas below hold).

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

import math
from dataclasses import dataclass

import numpy as np


def restitution_damping_factor(restitution: float) -> float:
    r"""Ratio :math:`c = \beta / \omega_0` that gives normal restitution ``e``.

    For :math:`\ddot\delta + 2\beta\dot\delta + \omega_0^2\delta = 0` released at
    :math:`\delta = 0` the contact ends at :math:`\delta = 0` after
    :math:`t_c = \pi/\omega`, :math:`\omega = \sqrt{\omega_0^2-\beta^2}`, with
    :math:`e = \exp(-\beta t_c)`. Inverting,

    .. math:: \beta = \omega_0\,\frac{-\ln e}{\sqrt{\pi^2 + \ln^2 e}}.

    >>> abs(restitution_damping_factor(1.0))
    0.0
    >>> c = restitution_damping_factor(0.5)
    >>> round(math.exp(-c * math.pi / math.sqrt(1 - c * c)), 12)
    0.5
    """
    if not 0.0 < restitution <= 1.0:
        raise ValueError(f"restitution must be in (0, 1], got {restitution}")
    log_e = math.log(restitution)
    return -log_e / math.sqrt(math.pi**2 + log_e**2)


def effective_mass(mass_i, mass_j):
    r""":math:`m_\mathrm{eff} = m_i m_j / (m_i + m_j)` (elementwise)."""
    return mass_i * mass_j / (mass_i + mass_j)


def normal_damping_coefficient(kn, m_eff, *, restitution=None, gamma_n=None):
    r"""Dashpot coefficient :math:`\eta_n = \gamma_n m_\mathrm{eff}` (force per velocity).

    Given ``restitution`` e, the coefficient is chosen pair by pair so that every pair
    has the same e: :math:`\gamma_n = 2\beta = 2 c\,\omega_0`, :math:`\omega_0=\sqrt{k_n/m_\mathrm{eff}}`,
    i.e. :math:`\eta_n = 2c\sqrt{k_n m_\mathrm{eff}}`. Given ``gamma_n`` (a rate, 1/time),
    :math:`\eta_n = \gamma_n m_\mathrm{eff}`.
    """
    if (restitution is None) == (gamma_n is None):
        raise ValueError("give exactly one of restitution and gamma_n")
    if restitution is not None:
        return 2.0 * restitution_damping_factor(restitution) * np.sqrt(kn * m_eff)
    return gamma_n * m_eff


def binary_contact_time(kn, m_eff, eta_n):
    r"""Duration of a head-on binary contact, :math:`t_c = \pi/\sqrt{k_n/m_\mathrm{eff} - (\eta_n/2m_\mathrm{eff})^2}`.

    Returns ``inf`` where the pair is overdamped (it never separates at :math:`\delta=0`).

    >>> round(float(binary_contact_time(1.0, 1.0, 0.0)), 12) == round(math.pi, 12)
    True
    """
    omega0_sq = np.asarray(kn / m_eff, dtype=float)
    beta = np.asarray(eta_n / (2.0 * m_eff), dtype=float)
    omega_sq = omega0_sq - beta**2
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(omega_sq > 0.0, np.pi / np.sqrt(np.where(omega_sq > 0, omega_sq, 1.0)), np.inf)


def binary_restitution(kn, m_eff, eta_n):
    r"""Exact normal restitution of a head-on binary contact, :math:`e = \exp(-\beta t_c)`."""
    beta = eta_n / (2.0 * m_eff)
    return np.exp(-beta * binary_contact_time(kn, m_eff, eta_n))


def lever_arms(radius_i, radius_j, overlap):
    r"""Distances :math:`a_i = R_i - \delta/2`, :math:`a_j = R_j - \delta/2` from the centres to the contact point."""
    half = 0.5 * overlap
    return radius_i - half, radius_j - half


def relative_velocities(n_x, n_y, dv_x, dv_y, omega_i, omega_j, arm_i, arm_j):
    r"""Normal and tangential (contact-point slip) relative velocities of j with respect to i.

    ``n_x, n_y`` : unit normal components (from i to j); ``dv_x, dv_y`` : components of
    :math:`\mathbf{v}_j - \mathbf{v}_i`; ``arm_*`` the lever arms (:func:`lever_arms`).
    ``omega_*`` may be ``None`` for a scene without rotation (frictionless): then
    :math:`v_t` is not needed and ``None`` is returned for it. With
    :math:`\mathbf{t} = (-n_y, n_x)`, :math:`\mathbf{dv}\cdot\mathbf{t} = n_x\,dv_y - n_y\,dv_x`.
    """
    v_n = dv_x * n_x + dv_y * n_y
    if omega_i is None:
        return v_n, None
    v_t = dv_y * n_x - dv_x * n_y - (omega_i * arm_i + omega_j * arm_j)
    return v_n, v_t


def normal_force(overlap, v_n, kn, eta_n, clip_tension=False):
    r""":math:`F_n = k_n\delta - \eta_n v_n` on j along +n (N/m·m = force in 2D units)."""
    force_n = kn * overlap - eta_n * v_n
    if clip_tension:
        force_n = np.maximum(force_n, 0.0)
    return force_n


def own_contact_velocity(v_predicted, overlap, previous_force_n, kn, eta_n, half_dt_over_mass):
    r"""Normal relative velocity at :math:`t_{n+1}` seen by the dashpot of the resolved scheme.

    The predicted velocity :math:`\tilde v = v_{n+1/2} + \tfrac{\Delta t}{2} (F_n\text{ of all
    contacts})/m` still carries this contact's own old force :math:`F^{\mathrm{old}}_n`. Replacing
    it by the new one, :math:`F_{n+1} = k_n\delta - \eta_n v`, and solving for v (linear):

    .. math:: v = \frac{\tilde v + h\,(k_n\delta - F^{\mathrm{old}}_n)}{1 + h\,\eta_n},
              \qquad h = \frac{\Delta t}{2\,m_\mathrm{eff}}

    For an isolated pair this is the exact (implicit) velocity-Verlet velocity; with other
    contacts their force change stays explicit (predicted), as in the plain scheme.
    ``previous_force_n`` is 0 for a contact that was not touching at :math:`t_n`.
    """
    return (v_predicted + half_dt_over_mass * (kn * overlap - previous_force_n)) / (1.0 + half_dt_over_mass * eta_n)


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
    trial = -kt * spring_t - eta_t * v_t
    limit = friction * np.abs(force_n)
    sliding = np.abs(trial) > limit
    slide = np.nonzero(sliding)[0]
    if not slide.size:
        return trial, spring_t, sliding
    # only the sliding contacts change (usually a minority): update them in place
    force_t, spring_t = trial, spring_t.copy()
    capped = np.copysign(limit[slide], trial[slide])
    force_t[slide] = capped
    eta = eta_t[slide] if np.ndim(eta_t) else eta_t
    spring_t[slide] = -(capped + eta * v_t[slide]) / kt
    return force_t, spring_t, sliding


@dataclass(frozen=True)
class ContactLaw:
    """Parameters of the contact law of a scene (the same for every pair).

    kn : normal stiffness (force per length of overlap; in 2D force is per unit depth).
    kt : tangential stiffness.  friction : Coulomb coefficient :math:`\\mu` (0: frictionless).
    restitution / gamma_n : normal damping (exactly one is set).
    tangential_damping : :math:`\\eta_t / \\eta_n`.  clip_tension : clip :math:`F_n \\ge 0`.
    """

    kn: float
    kt: float
    friction: float
    restitution: float | None
    gamma_n: float | None
    tangential_damping: float
    clip_tension: bool

    @property
    def frictional(self) -> bool:
        """True when tangential springs and rotation are needed (friction > 0)."""
        return self.friction > 0.0

    def damping(self, m_eff):
        """Normal and tangential dashpot coefficients (eta_n, eta_t) for pairs of mass m_eff."""
        eta_n = normal_damping_coefficient(self.kn, m_eff, restitution=self.restitution, gamma_n=self.gamma_n)
        return eta_n, self.tangential_damping * eta_n
