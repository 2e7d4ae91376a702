r"""Velocity Verlet, split into its pieces (in place, no allocation).

One step of length :math:`\Delta t`:

.. math::

    \mathbf{v}_{n+1/2} = \mathbf{v}_n + \tfrac{\Delta t}{2}\,\mathbf{F}_n/m, \qquad
    \mathbf{x}_{n+1} = \mathbf{x}_n + \Delta t\,\mathbf{v}_{n+1/2}

    \mathbf{F}_{n+1} = \mathbf{F}(\mathbf{x}_{n+1}, \mathbf{v}_{n+1/2}), \qquad
    \mathbf{v}_{n+1} = \mathbf{v}_{n+1/2} + \tfrac{\Delta t}{2}\,\mathbf{F}_{n+1}/m

and the same for :math:`\omega` with the torque and :math:`I`. The tangential springs
are incremented with the half-step slip velocity (midpoint rule). The dashpots see either

* ``dashpot_velocity = "half-step"``: :math:`\mathbf{v}_{n+1/2}`, as most DEM codes do
  (first order in the restitution coefficient), or
* ``dashpot_velocity = "predicted"`` (default): the predicted full-step velocity
  :math:`\tilde{\mathbf{v}}_{n+1} = \mathbf{v}_{n+1/2} + \tfrac{\Delta t}{2}\mathbf{F}_n/m`, which
  removes the lag of the half-step velocity; the remaining first-order error comes from
  the dashpot force jumping where a contact starts or ends inside a step
  (``docs/physics.md`` has the measured errors).
"""

from __future__ import annotations

from .kernels import jitable


@jitable
def kicked(velocity, force, half_dt_over_mass):
    r"""A half kick, :math:`v + \tfrac{\Delta t}{2} F/m` (``half_dt_over_mass`` = dt/(2m)); scalars or
    arrays: the one definition of :func:`kick`, :func:`kick_rotation`, the predicted velocities and
    the compiled loops (:mod:`refdem.engine.compiled_step`)."""
    return velocity + half_dt_over_mass * force


@jitable
def drifted(position, velocity, dt):
    r"""A drift, :math:`x + \Delta t\,v` (scalars or arrays)."""
    return position + dt * velocity


def kick(velocity, force, half_dt_over_mass):
    """v += (dt/2) F / m in place; ``half_dt_over_mass`` (N, 2) is dt/(2m) for both components, 0 for particles
    moved by their wall."""
    velocity[...] = kicked(velocity, force, half_dt_over_mass)


def kick_rotation(omega, torque, half_dt_over_inertia):
    """omega += (dt/2) tau / I in place (``half_dt_over_inertia`` (N,) = dt/(2I))."""
    omega[...] = kicked(omega, torque, half_dt_over_inertia)


def drift(position, velocity, dt):
    """x += dt v in place."""
    position[...] = drifted(position, velocity, dt)


def predicted_velocity(velocity, force, half_dt_over_mass):
    """Predicted full-step velocity v_{n+1/2} + (dt/2) F_n / m (a new array)."""
    return kicked(velocity, force, half_dt_over_mass)


def predicted_omega(omega, torque, half_dt_over_inertia):
    """Predicted full-step angular velocity (a new array)."""
    return kicked(omega, torque, half_dt_over_inertia)


@jitable
def kinetic_energy(mass, v_x, v_y, inertia, omega):
    r"""Kinetic energy of a disk, :math:`\tfrac12 m (v_x^2 + v_y^2) + \tfrac12 I\omega^2` (scalars or arrays)."""
    return 0.5 * mass * (v_x * v_x + v_y * v_y) + 0.5 * inertia * (omega * omega)


@jitable
def damped(value, factor):
    r"""A velocity under the preparation drag, :math:`v\,e^{-c\,\Delta t}` (``factor``)."""
    return value * factor


@jitable
def drag_loss(factor, kinetic):
    r"""Kinetic energy a drag step takes, :math:`(1 - f^2) E_k` (``factor`` f)."""
    return (1.0 - factor * factor) * kinetic


def drag(state, glued, factor):
    """The preparation drag on the free rows of ``state`` in place (velocities and angular
    velocities times ``factor``), the kinetic energy it takes added to ``state.dissipated``."""
    s, free = state, ~glued
    before = kinetic_energy(s.mass, s.velocity[:, 0], s.velocity[:, 1], s.inertia, s.omega)
    s.velocity[free] = damped(s.velocity[free], factor)
    s.omega[free] = damped(s.omega[free], factor)
    s.dissipated[free] += drag_loss(factor, before[free])
