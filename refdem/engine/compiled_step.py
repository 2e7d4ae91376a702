r"""The compiled engine's per-step loops outside the force pass (numba), bit-identical to the reference.

``Simulation(scene, engine="compiled")`` holds a :class:`CompiledLoops` as ``sim.loops``
(the reference engine a :class:`refdem.engine.simulate.ReferenceLoops`); the step calls it for

* ``kick``, ``kick_rotation``: :func:`refdem.engine.integrate.kicked` per row, in place
  (reference :func:`refdem.engine.integrate.kick`, :func:`refdem.engine.integrate.kick_rotation`);
* ``drift``: :func:`refdem.engine.integrate.drifted` (:func:`refdem.engine.integrate.drift`);
* ``predicted_velocity``, ``predicted_omega``: :func:`refdem.engine.integrate.kicked` into buffers
  (:func:`refdem.engine.integrate.predicted_velocity`, :func:`refdem.engine.integrate.predicted_omega`);
* ``wrap(boundary, position, velocity, time)``: :func:`refdem.engine.boundary.lees_edwards_crossing`,
  then :func:`refdem.engine.boundary.wrapped_coordinate` per periodic axis (:meth:`refdem.engine.boundary.Box.wrap`);
* ``place(boundary, position, velocity)``: :func:`refdem.engine.walls.wall_x` (:meth:`refdem.engine.walls.Walls.place`);
* ``drag(state, glued, factor)``: :func:`refdem.engine.integrate.kinetic_energy`, ``damped``,
  ``drag_loss`` (:func:`refdem.engine.integrate.drag`, the preparation);
* ``largest_squared_displacement(nlist, position, time)``: :func:`refdem.engine.boundary.minimum_image`,
  :func:`refdem.engine.kernels.squared_length`, :func:`refdem.engine.kernels.maximum`
  (:meth:`refdem.engine.neighbours.VerletList.largest_squared_displacement`)

(in brackets: the reference each reproduces byte for byte). As in :mod:`refdem.engine.compiled`,
there is one copy of every equation: the functions named before the brackets are
``refdem.engine.kernels.jitable`` (numba's ``register_jitable``), called here with scalars and by
the reference with arrays; this module holds only the loops. The kernels are
``numba.njit(cache=True, fastmath=False, error_model="numpy")``, serial: IEEE double
arithmetic without reassociation or FMA contraction, so ``v + h * f`` rounds twice here as in
numpy. Per row the loops do what the reference does to that row, in the same order
(the Lees-Edwards crossing, then x, then y); rows do not depend on each other, so the order
of rows does not matter, and the rebuild test's maximum is exact in any order.

Nothing is allocated per step: the kicks, the drift and the wrap work in place, the
predicted velocities go into buffers kept by the :class:`CompiledLoops` object (re-made
when the number of rows changes, as in a parallel rebuild; they are read only by the force
evaluation of the same step). Boundaries other than a :class:`refdem.engine.boundary.Box` and
:class:`refdem.engine.walls.Walls` (a test's recorder) are called as in the reference.
"""

from __future__ import annotations

import numpy as np

from . import compiled
from .boundary import Box, LeesEdwardsBox, lees_edwards_crossing, minimum_image, wrapped_coordinate
from .cells import pairs_within
from .integrate import damped, drag_loss, drifted, kicked, kinetic_energy
from .kernels import maximum, squared_length
from .walls import Walls, wall_x

numba = compiled.numba

__all__ = ["CompiledLoops", "available"]


def available() -> bool:
    """True if numba can be imported."""
    return compiled.available()


def _loop(function):
    """A compiled loop: :func:`refdem.engine.compiled._kernel` (IEEE settings, the on-disk cache keyed by
    the digest of every engine module)."""
    return compiled._kernel(function)


# =============================================================================== the loops
@_loop
def _kick(velocity, force, half_dt_over_mass):
    """velocity[i] = kicked(velocity[i], force[i], h[i, 0]) (in place; ``h`` (N, 2), both columns the same)."""
    for i in range(velocity.shape[0]):
        h = half_dt_over_mass[i, 0]
        velocity[i, 0] = kicked(velocity[i, 0], force[i, 0], h)
        velocity[i, 1] = kicked(velocity[i, 1], force[i, 1], h)


@_loop
def _kick_rotation(omega, torque, half_dt_over_inertia):
    """omega[i] = kicked(omega[i], torque[i], h[i]) (in place)."""
    for i in range(omega.shape[0]):
        omega[i] = kicked(omega[i], torque[i], half_dt_over_inertia[i])


@_loop
def _predicted_velocity(out, velocity, force, half_dt_over_mass):
    """out[i] = kicked(velocity[i], force[i], h[i, 0])."""
    for i in range(velocity.shape[0]):
        h = half_dt_over_mass[i, 0]
        out[i, 0] = kicked(velocity[i, 0], force[i, 0], h)
        out[i, 1] = kicked(velocity[i, 1], force[i, 1], h)


@_loop
def _predicted_omega(out, omega, torque, half_dt_over_inertia):
    for i in range(omega.shape[0]):
        out[i] = kicked(omega[i], torque[i], half_dt_over_inertia[i])


@_loop
def _drift(position, velocity, dt):
    """position[i] = drifted(position[i], velocity[i], dt) (in place)."""
    for i in range(position.shape[0]):
        position[i, 0] = drifted(position[i, 0], velocity[i, 0], dt)
        position[i, 1] = drifted(position[i, 1], velocity[i, 1], dt)


@_loop
def _wrap(position, velocity, with_velocity, size_x, size_y, periodic_x, periodic_y, lees_edwards, offset,
          shear_rate):
    """Box.wrap row by row: the Lees-Edwards crossing, then each periodic axis; True if a row moved."""
    moved = False
    for i in range(position.shape[0]):
        if lees_edwards:
            k = np.floor(position[i, 1] / size_y)
            if k != 0.0:  # as np.nonzero: NaN counts, -0.0 does not
                v_x = velocity[i, 0] if with_velocity else 0.0
                x, y, v_x = lees_edwards_crossing(position[i, 0], position[i, 1], v_x, k, size_y, offset, shear_rate)
                position[i, 0] = x
                position[i, 1] = y
                if with_velocity:
                    velocity[i, 0] = v_x
                moved = True
        if periodic_x:
            x = position[i, 0]
            if x < 0.0 or x >= size_x:
                position[i, 0] = wrapped_coordinate(x, size_x)
                moved = True
        if periodic_y:
            y = position[i, 1]
            if y < 0.0 or y >= size_y:
                position[i, 1] = wrapped_coordinate(y, size_y)
                moved = True
    return moved


@_loop
def _largest_squared_displacement(position, reference_x, reference_y, size_x, size_y, periodic_x, periodic_y,
                                  lees_edwards, offset):
    """max over rows of |minimum image of (x - x_build)|^2, starting from 0.0 (np.max(..., initial=0.0))."""
    largest = 0.0
    for i in range(position.shape[0]):
        d_x, d_y, _ = minimum_image(position[i, 0] - reference_x[i], position[i, 1] - reference_y[i], size_x, size_y,
                                    periodic_x, periodic_y, lees_edwards, offset)
        largest = maximum(squared_length(d_x, d_y), largest)
    return largest


@_loop
def _drag(velocity, omega, dissipated, mass, inertia, glued, factor):
    """integrate.drag row by row: the free rows' kinetic energy, their velocities damped, the loss booked."""
    for i in range(velocity.shape[0]):
        if glued[i]:
            continue
        before = kinetic_energy(mass[i], velocity[i, 0], velocity[i, 1], inertia[i], omega[i])
        velocity[i, 0] = damped(velocity[i, 0], factor)
        velocity[i, 1] = damped(velocity[i, 1], factor)
        omega[i] = damped(omega[i], factor)
        dissipated[i] += drag_loss(factor, before)


@_loop
def _place_walls(position, velocity, top, base_top, shift_x, length_x, y_top, speed, v_top, bottom):
    """Walls.place row by row: the top-wall disks at their base plus the wall's displacement, moving
    with it; the bottom-wall disks at rest."""
    for k in range(top.shape[0]):
        i = top[k]
        position[i, 0] = wall_x(base_top[k, 0] + shift_x, length_x)
        position[i, 1] = base_top[k, 1] + y_top
        velocity[i, 0] = speed
        velocity[i, 1] = v_top
    for k in range(bottom.shape[0]):
        i = bottom[k]
        velocity[i, 0] = 0.0
        velocity[i, 1] = 0.0


def _rows(index, n):
    """The rows of a slice or an index array, as int64."""
    if isinstance(index, slice):
        return np.arange(n, dtype=np.int64)[index]
    return np.asarray(index, dtype=np.int64)


# =============================================================================== the object the step calls
def _box_arguments(box, time):
    """(size_x, size_y, periodic_x, periodic_y, lees_edwards, offset) of a Box at ``time``."""
    size_x, size_y = (float(v) for v in box.size)
    lees_edwards = bool(box.lees_edwards)
    offset = float(box.image_offset(time)) if lees_edwards else 0.0
    return size_x, size_y, bool(box.periodic[0]), bool(box.periodic[1]), lees_edwards, offset


_NO_VELOCITY = np.zeros((0, 2))


class CompiledLoops:
    """The compiled engine's kicks, drift, predicted velocities, box wrap and rebuild test
    (the methods of :class:`refdem.engine.simulate.ReferenceLoops`, the same bytes); holds the
    buffers of the predicted velocities."""

    engine = "compiled"
    #: the candidate pairs of a neighbour-list build from the compiled cell list (the same list)
    pair_search = staticmethod(pairs_within)

    def __init__(self):
        compiled._require()
        self._velocity = self._omega = None
        self._walls = None  # (walls, its top and bottom as attached, their rows as int64 arrays)

    def kick(self, velocity, force, half_dt_over_mass):
        _kick(velocity, force, half_dt_over_mass)

    def kick_rotation(self, omega, torque, half_dt_over_inertia):
        _kick_rotation(omega, torque, half_dt_over_inertia)

    def drift(self, position, velocity, dt):
        _drift(position, velocity, float(dt))

    def predicted_velocity(self, velocity, force, half_dt_over_mass):
        """The predicted velocities in this object's buffer (valid until the next call)."""
        out = self._velocity
        if out is None or out.shape != velocity.shape:
            out = self._velocity = np.empty_like(velocity)
        _predicted_velocity(out, velocity, force, half_dt_over_mass)
        return out

    def predicted_omega(self, omega, torque, half_dt_over_inertia):
        out = self._omega
        if out is None or out.shape != omega.shape:
            out = self._omega = np.empty_like(omega)
        _predicted_omega(out, omega, torque, half_dt_over_inertia)
        return out

    def wrap(self, boundary, position, velocity=None, time=0.0):
        """``boundary.wrap(position, velocity, time)``, compiled for a :class:`Box` (exactly that
        class: a subclass may wrap otherwise)."""
        if type(boundary) not in (Box, LeesEdwardsBox) or "wrap" in vars(boundary):
            return boundary.wrap(position, velocity, time)
        if not any(boundary.periodic):
            return False
        with_velocity = velocity is not None
        return bool(_wrap(position, velocity if with_velocity else _NO_VELOCITY, with_velocity,
                          *_box_arguments(boundary, time), float(boundary.shear_rate)))

    def place(self, boundary, position, velocity):
        """``boundary.place(position, velocity)``, compiled for :class:`refdem.engine.walls.Walls` (exactly
        that class); the rows of its walls are kept until it attaches to other rows."""
        if type(boundary) is not Walls or "place" in vars(boundary):  # (a benchmark may replace it)
            boundary.place(position, velocity)
            return
        w = boundary
        held = self._walls
        if held is None or held[0] is not w or held[1] is not w.top or held[2] is not w.bottom:
            n = position.shape[0]
            held = self._walls = (w, w.top, w.bottom, _rows(w.top, n), _rows(w.bottom, n))
        _place_walls(position, velocity, held[3], w.base_top, float(np.mod(w.x_top, w.length_x)), float(w.length_x),
                     float(w.y_top), float(w.speed), float(w.v_top), held[4])

    @staticmethod
    def drag(state, glued, factor):
        """:func:`refdem.engine.integrate.drag`, compiled."""
        _drag(state.velocity, state.omega, state.dissipated, state.mass, state.inertia, glued, float(factor))

    @staticmethod
    def largest_squared_displacement(nlist, position, time=0.0):
        """:meth:`refdem.engine.neighbours.VerletList.largest_squared_displacement`, compiled."""
        return float(_largest_squared_displacement(position, nlist.reference_x, nlist.reference_y,
                                                   *_box_arguments(nlist.box, time)))
