r"""The contact-law registry (``[contact] law = "linear"`` in a scene; docs/contact_laws.md).

A law is a frozen dataclass subclass of :class:`Law` in a module of this package,
registered with :func:`register`; every module of the package is imported here, so adding a
law is adding one file. A law supplies

* **kernels** (``kernels``: a namespace of :func:`refdem.engine.kernels.jitable` functions of
  scalars or arrays, called by both engines with the law's ``parameters`` tuple of floats):

  ``elastic_force_n(overlap, parameters)``  elastic normal force :math:`F^e_n(\delta)`;
  ``dashpot_n(overlap, eta_n)``             normal dashpot coefficient :math:`\eta_n(\delta)` from the pair's constant;
  ``stiffness_t(overlap, parameters)``      tangential stiffness :math:`k_t(\delta)`;
  ``dashpot_t(overlap, eta_t)``             tangential dashpot coefficient :math:`\eta_t(\delta)`;
  ``elastic_energy_n(overlap, parameters)`` normal elastic energy :math:`\int_0^\delta F^e_n`;

* the pair constants :meth:`Law.damping` (``eta_n``, ``eta_t`` per pair of effective
  mass ``m_eff``), the closed forms :meth:`Law.binary_contact_time` and
  :meth:`Law.binary_restitution` of a head-on binary contact, and
  :meth:`Law.contact_modes` (the contact time and the linear(ised) modes that set the
  stable time step of a scene);
* ``KEYS``: its own ``[contact]`` keys (name -> (default, constraints of
  :func:`refdem.io.scene._number`)), validated by :mod:`refdem.io.scene`, and ``DAMPING``: the
  damping keys it accepts.

The rest of a force evaluation (kinematics, Coulomb cap, sub-step events, work, sums) is
generic (:mod:`refdem.engine.kernels`).
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass
from typing import ClassVar

from .. import kernels as _kernels

#: registered laws by name
LAWS: dict = {}
#: the law of a scene without ``[contact] law``
DEFAULT_LAW = "linear"


def register(cls):
    """Class decorator: add a law to :data:`LAWS` under ``cls.name``."""
    LAWS[cls.name] = cls
    return cls


def law_class(name: str):
    """The registered law class of ``name`` (KeyError if unknown; :mod:`refdem.io.scene` validates)."""
    return LAWS[name]


@dataclass(frozen=True)
class Law:
    """Parameters shared by every law (the same for every pair of a scene).

    kn : normal stiffness (its units depend on the law).  kt : tangential stiffness scale.
    friction : Coulomb coefficient :math:`\\mu` (0: frictionless).  restitution / gamma_n :
    normal damping (exactly one is set).  tangential_damping : :math:`\\eta_t/\\eta_n`.
    clip_tension : clip :math:`F_n \\ge 0`.
    """

    kn: float
    kt: float
    friction: float
    restitution: float | None
    gamma_n: float | None
    tangential_damping: float
    clip_tension: bool

    #: registry name (``[contact] law``)
    name: ClassVar[str] = ""
    #: the law's kernels (see the module docstring)
    kernels: ClassVar = None
    #: law-specific [contact] keys: name -> (default, constraints for refdem.io.scene._number)
    KEYS: ClassVar[dict] = {}
    #: damping keys the law accepts
    DAMPING: ClassVar[tuple] = ("restitution", "gamma_n")

    @property
    def frictional(self) -> bool:
        """True when tangential springs and rotation are needed (friction > 0)."""
        return self.friction > 0.0

    @property
    def parameters(self) -> tuple:
        """The floats the kernels receive (default: (kn, kt))."""
        return (float(self.kn), float(self.kt))

    # ---------------------------------------------------------------- per contact, both engines
    def elastic_force_n(self, overlap):
        return self.kernels.elastic_force_n(overlap, self.parameters)

    def stiffness_t(self, overlap):
        return self.kernels.stiffness_t(overlap, self.parameters)

    def elastic_energy_n(self, overlap):
        return self.kernels.elastic_energy_n(overlap, self.parameters)

    def elastic_energy(self, overlap, spring_t):
        """Elastic energy per contact, normal and tangential parts (arrays):
        :math:`\\int_0^\\delta F^e_n` and :math:`\\tfrac12 k_t(\\delta)\\xi^2`."""
        return (self.elastic_energy_n(overlap),
                _kernels.spring_energy(self.stiffness_t(overlap), spring_t))

    # ---------------------------------------------------------------- to be supplied by a law
    def damping(self, m_eff):
        """Dashpot constants (eta_n, eta_t) of pairs of effective mass ``m_eff``."""
        raise NotImplementedError

    def binary_contact_time(self, m_eff, speed):
        """Duration of a head-on binary contact at impact speed ``speed`` (inf if it never ends)."""
        raise NotImplementedError

    def binary_restitution(self, m_eff, speed):
        """Normal restitution of a head-on binary contact at impact speed ``speed``."""
        raise NotImplementedError

    def contact_modes(self, m_eff, diameter):
        """(t_c, modes) of a pair of effective mass ``m_eff`` whose smaller disk has ``diameter``:
        the contact time ``dt_over_tc`` refers to, and the modes (name, omega_0^2, 2 beta) whose
        stability under velocity Verlet bounds the time step (:func:`refdem.io.scene.stiffest_pair`)."""
        raise NotImplementedError


def tangential_mode(stiffness_t, eta_t, m_eff):
    """The tangential contact mode with rotation of solid disks: inverse effective mass along t is
    1/m_i + 1/m_j + R_i^2/I_i + R_j^2/I_j = 3/m_eff, so omega_0^2 = 3 k_t/m_eff, 2 beta = 3 eta_t/m_eff."""
    return ("tangential", 3.0 * stiffness_t / m_eff, 3.0 * float(eta_t) / m_eff)


def _load():
    for module in pkgutil.iter_modules(__path__):
        importlib.import_module(f"{__name__}.{module.name}")


_load()
