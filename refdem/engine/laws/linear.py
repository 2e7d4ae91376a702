r"""The linear spring-dashpot law (``[contact] law = "linear"``, the default).

.. math::

    F_n = k_n\delta - \eta_n v_n, \qquad F_t^* = -k_t\xi - \eta_t v_t,
    \qquad \eta_n = \gamma_n m_\mathrm{eff}\ \text{or}\ 2c\sqrt{k_n m_\mathrm{eff}},
    \qquad \eta_t = (\eta_t/\eta_n)\,\eta_n

:math:`k_n`, :math:`k_t` force per length (2D: per unit depth), :math:`\eta` force per
velocity. A head-on binary contact is a damped oscillator,
:math:`\ddot\delta + 2\beta\dot\delta + \omega_0^2\delta = 0`, :math:`\omega_0^2 = k_n/m_\mathrm{eff}`,
:math:`\beta = \eta_n/2m_\mathrm{eff}`: contact time :math:`t_c = \pi/\sqrt{\omega_0^2 - \beta^2}`
and restitution :math:`e = \exp(-\beta t_c)`, both independent of the impact speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from ..kernels import jitable, tangential_dashpot_constant
from . import Law, register, tangential_mode


@jitable
def elastic_force_n(overlap, parameters):
    r""":math:`F^e_n = k_n\delta`."""
    return parameters[0] * overlap


@jitable
def dashpot(overlap, eta):
    r""":math:`\eta_n` and :math:`\eta_t`: the pair constants, whatever the overlap."""
    return eta


@jitable
def stiffness_t(overlap, parameters):
    r""":math:`k_t` (constant)."""
    return parameters[1]


@jitable
def elastic_energy_n(overlap, parameters):
    r""":math:`\tfrac12 k_n\delta^2`."""
    return 0.5 * parameters[0] * (overlap * overlap)


KERNELS = SimpleNamespace(elastic_force_n=elastic_force_n, dashpot_n=dashpot, stiffness_t=stiffness_t,
                          dashpot_t=dashpot, elastic_energy_n=elastic_energy_n)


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


@register
@dataclass(frozen=True)
class LinearLaw(Law):
    """Linear spring-dashpot with Cundall-Strack friction (the module docstring)."""

    name = "linear"
    kernels = KERNELS

    def damping(self, m_eff):
        """Normal and tangential dashpot coefficients (eta_n, eta_t) for pairs of mass m_eff."""
        eta_n = normal_damping_coefficient(self.kn, m_eff, restitution=self.restitution, gamma_n=self.gamma_n)
        return eta_n, tangential_dashpot_constant(eta_n, self.tangential_damping)

    def binary_contact_time(self, m_eff, speed=None):
        """:func:`binary_contact_time` (independent of the impact speed)."""
        return binary_contact_time(self.kn, m_eff, self.damping(m_eff)[0])

    def binary_restitution(self, m_eff, speed=None):
        """:func:`binary_restitution` (independent of the impact speed)."""
        return binary_restitution(self.kn, m_eff, self.damping(m_eff)[0])

    def contact_modes(self, m_eff, diameter=None):
        """t_c of the pair; the normal mode :math:`\\sqrt{k_n/m_\\mathrm{eff}}` with :math:`\\eta_n` and,
        with friction, the tangential mode with rotation."""
        eta_n, eta_t = self.damping(m_eff)
        tc = float(binary_contact_time(self.kn, m_eff, eta_n))
        modes = [("normal", self.kn / m_eff, float(eta_n) / m_eff)]
        if self.frictional:
            modes.append(tangential_mode(self.kt, eta_t, m_eff))
        return tc, modes
