r"""Hertz-Mindlin law with Tsuji-type damping (``[contact] law = "hertz"``).

.. math::

    F_n = k_n\delta^{3/2} - \eta_n\delta^{1/4} v_n, \qquad
    F_t^* = -k_t\delta^{1/2}\xi - \eta_t\delta^{1/4} v_t, \qquad |F_t| \le \mu|F_n|

    \eta_n = \alpha(e)\sqrt{m_\mathrm{eff} k_n}, \qquad \eta_t = (\eta_t/\eta_n)\,\eta_n

:math:`k_n` and :math:`k_t = (k_t/k_n) k_n` in force per length^(3/2), :math:`\eta` in force
per velocity per length^(1/4). The Coulomb cap, the spring reset and the sub-step events are
those of every law (:mod:`refdem.engine.kernels`); the spring energy is
:math:`\tfrac12 k_t\delta^{1/2}\xi^2` (the stiffness follows the overlap, so the tangential
spring is not exactly conservative when the overlap changes).

**Head-on binary contact** :math:`m\ddot\delta = -k_n\delta^{3/2} - \eta_n\delta^{1/4}\dot\delta`,
:math:`\delta(0) = 0`, :math:`\dot\delta(0) = v_0`. With :math:`\delta = v_0 T s`,
:math:`t = T\tau`, :math:`T = (m/(k_n\sqrt{v_0}))^{2/5}`:

.. math:: s'' = -s^{3/2} - \alpha\, s^{1/4} s', \qquad s(0) = 0,\ s'(0) = 1,

free of m, :math:`k_n` and :math:`v_0`: the restitution :math:`e = -s'(\tau_c)` depends on
:math:`\alpha` only (velocity independent) and the contact time is :math:`t_c = \tau_c(\alpha)\,T`.
:func:`dimensionless_collision` integrates it once (DOP853, rtol 1e-12); :func:`damping_coefficient`
inverts :math:`e(\alpha)` by bisection. Elastic (e = 1) closed form:
:math:`\delta_\mathrm{max} = (5 m v_0^2/4k_n)^{2/5}`,

.. math:: t_c = 2\frac{\delta_\mathrm{max}}{v_0}\int_0^1\frac{dx}{\sqrt{1 - x^{5/2}}}
          = 2\frac{\delta_\mathrm{max}}{v_0}\,\tfrac25 B(\tfrac25, \tfrac12) = 2.9432\,\frac{\delta_\mathrm{max}}{v_0}.

**Velocity scale.** The contact time and the stable time step of a nonlinear law depend on
the impact. A scene states it as ``[contact] reference_overlap`` :math:`= \delta_\mathrm{ref}/d`
(default 0.01; d the smaller diameter of the lightest pair): :math:`t_c` is the binary
contact time at the impact speed whose elastic maximum overlap is :math:`\delta_\mathrm{ref}`,
:math:`v_\mathrm{ref} = \sqrt{4k_n\delta_\mathrm{ref}^{5/2}/(5m)}`, and the stable time step
is that of the contact linearised at :math:`\delta_\mathrm{ref}`:
:math:`\omega_0^2 = \tfrac32 k_n\delta_\mathrm{ref}^{1/2}/m`, :math:`2\beta = \eta_n\delta_\mathrm{ref}^{1/4}/m`
(tangential: :math:`3k_t\delta_\mathrm{ref}^{1/2}/m`, :math:`3\eta_t\delta_\mathrm{ref}^{1/4}/m`).
Overlaps well beyond :math:`\delta_\mathrm{ref}` stiffen the contact (:math:`\omega \propto \delta^{1/4}`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from types import SimpleNamespace

import numpy as np

from ..kernels import jitable, tangential_dashpot_constant
from . import Law, register, tangential_mode


@jitable
def elastic_force_n(overlap, parameters):
    r""":math:`F^e_n = k_n\delta^{3/2}`."""
    return parameters[0] * overlap * np.sqrt(overlap)


@jitable
def dashpot(overlap, eta):
    r"""Tsuji scaling of both dashpots, :math:`\eta_n\delta^{1/4}` and :math:`\eta_t\delta^{1/4}`."""
    return eta * np.sqrt(np.sqrt(overlap))


@jitable
def stiffness_t(overlap, parameters):
    r""":math:`k_t\delta^{1/2}`."""
    return parameters[1] * np.sqrt(overlap)


@jitable
def elastic_energy_n(overlap, parameters):
    r""":math:`\tfrac25 k_n\delta^{5/2}`."""
    return 0.4 * parameters[0] * (overlap * overlap) * np.sqrt(overlap)


KERNELS = SimpleNamespace(elastic_force_n=elastic_force_n, dashpot_n=dashpot, stiffness_t=stiffness_t,
                          dashpot_t=dashpot, elastic_energy_n=elastic_energy_n)

#: :math:`\int_0^1 (1 - x^{5/2})^{-1/2} dx = \tfrac25 B(\tfrac25, \tfrac12)`
HERTZ_INTEGRAL = 0.4 * math.gamma(0.4) * math.gamma(0.5) / math.gamma(0.9)


def elastic_contact_time(m_eff, kn, speed):
    r"""Closed form of the elastic contact, :math:`2(\delta_\mathrm{max}/v_0)\int_0^1(1 - x^{5/2})^{-1/2}dx`."""
    return 2.0 * max_overlap(m_eff, kn, speed) / speed * HERTZ_INTEGRAL


def max_overlap(m_eff, kn, speed):
    r"""Elastic maximum overlap :math:`\delta_\mathrm{max} = (5 m v_0^2/(4 k_n))^{2/5}`."""
    return (5.0 * m_eff * speed * speed / (4.0 * kn)) ** 0.4


def time_scale(m_eff, kn, speed):
    r""":math:`T = (m/(k_n\sqrt{v_0}))^{2/5}` of the dimensionless collision."""
    return (m_eff / (kn * math.sqrt(speed))) ** 0.4


@lru_cache(maxsize=256)
def dimensionless_collision(alpha: float):
    r"""(:math:`\tau_c`, e) of :math:`s'' = -s^{3/2} - \alpha s^{1/4}s'`, :math:`s(0)=0`, :math:`s'(0)=1`
    ((inf, 0.0) if the disks do not separate by :math:`\tau = 10^3`)."""
    from scipy.integrate import solve_ivp

    def rate(_, y):
        s = max(y[0], 0.0)
        return (y[1], -s * math.sqrt(s) - alpha * math.sqrt(math.sqrt(s)) * y[1])

    def separated(_, y):
        return y[0]

    separated.terminal, separated.direction = True, -1
    solution = solve_ivp(rate, (0.0, 1e3), (0.0, 1.0), method="DOP853", rtol=1e-12, atol=1e-14, events=separated)
    if not len(solution.t_events[0]):
        return math.inf, 0.0
    return float(solution.t_events[0][0]), float(-solution.y_events[0][0][1])


@lru_cache(maxsize=256)
def damping_coefficient(restitution: float) -> float:
    r""":math:`\alpha` with :math:`e(\alpha)` = ``restitution`` (bisection on [0, 4], to 1e-12 in alpha;
    :math:`e(\alpha)` decreases from 1 at :math:`\alpha = 0` to 0 near :math:`\alpha = 2.5`)."""
    if not 0.0 < restitution <= 1.0:
        raise ValueError(f"restitution must be in (0, 1], got {restitution}")
    if restitution == 1.0:
        return 0.0
    low, high = 0.0, 4.0
    while high - low > 1e-12:
        middle = 0.5 * (low + high)
        if dimensionless_collision(middle)[1] > restitution:
            low = middle
        else:
            high = middle
    return 0.5 * (low + high)


@register
@dataclass(frozen=True)
class HertzMindlinLaw(Law):
    """Hertz normal force, Mindlin-type tangential stiffness, Tsuji damping (the module docstring).

    reference_overlap : :math:`\\delta_\\mathrm{ref}/d` of the velocity scale (contact time, time step).
    """

    reference_overlap: float = 0.01

    name = "hertz"
    kernels = KERNELS
    KEYS = {"reference_overlap": (0.01, dict(positive=True, maximum=1.0))}
    DAMPING = ("restitution",)

    @property
    def alpha(self) -> float:
        """:math:`\\alpha = \\eta_n/\\sqrt{m_\\mathrm{eff}k_n}` from the restitution."""
        return damping_coefficient(float(self.restitution))

    def damping(self, m_eff):
        """Pair constants :math:`\\eta_n = \\alpha\\sqrt{k_n m_\\mathrm{eff}}`, :math:`\\eta_t = (\\eta_t/\\eta_n)\\eta_n`."""
        eta_n = self.alpha * np.sqrt(self.kn * m_eff)
        return eta_n, tangential_dashpot_constant(eta_n, self.tangential_damping)

    def binary_contact_time(self, m_eff, speed):
        """:math:`\\tau_c(\\alpha)\\,T` at impact speed ``speed``."""
        return dimensionless_collision(self.alpha)[0] * time_scale(m_eff, self.kn, speed)

    def binary_restitution(self, m_eff, speed=None):
        """:math:`e(\\alpha)` (the scene's restitution to the inversion tolerance; independent of the speed)."""
        return dimensionless_collision(self.alpha)[1]

    def contact_modes(self, m_eff, diameter):
        """t_c at :math:`v_\\mathrm{ref}` and the modes linearised at :math:`\\delta_\\mathrm{ref}` (module docstring)."""
        overlap = self.reference_overlap * diameter
        speed = math.sqrt(4.0 * self.kn * overlap**2.5 / (5.0 * m_eff))
        eta_n, eta_t = self.damping(m_eff)
        scale = overlap**0.25
        modes = [("normal", 1.5 * self.kn * math.sqrt(overlap) / m_eff, float(eta_n) * scale / m_eff)]
        if self.frictional:
            modes.append(tangential_mode(self.kt * math.sqrt(overlap), float(eta_t) * scale, m_eff))
        return float(self.binary_contact_time(m_eff, speed)), modes
