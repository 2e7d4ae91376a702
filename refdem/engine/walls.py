r"""Rough walls of glued disks for plane shear: a fixed bottom wall and a pressure-controlled top wall.

The cell is periodic along x (the flow direction) and open along y. Each wall is a row of
disks glued to a rigid body. The bottom wall does not move. The top wall moves along x at
the imposed speed :math:`U` and along y by Newton's equation with the normal stress
:math:`P` (force per length in 2D) pushing it down:

.. math::  M\,\dot V = F_y - P L_x, \qquad \dot Y = V

where :math:`F_y` is the y force of the particles on the top-wall disks, summed exactly
(:func:`math.fsum`, the same on any number of ranks), and :math:`M` the wall mass
(default: the total mass of its disks). The wall is integrated by velocity Verlet together
with the particles; the dashpots of its disks' contacts see its predicted full-step velocity
(:meth:`Walls.predict`), as those of free disks do. Wall disk positions are set from the wall's displacement
:math:`(X, Y)` every step, never accumulated per disk, so the wall stays rigid to the bit.

The gap :math:`H` is the distance between the centre lines of the two rows; stresses and
the area fraction use the area :math:`L_x H`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .boundary import Boundary, ShearedLayer
from .kernels import jitable, select
from .state import BOTTOM_WALL, TOP_WALL

#: the bulk of a wall-bounded layer leaves out this many mean diameters next to each wall
BULK_MARGIN = 3.0


@dataclass(frozen=True)
class WallSpec:
    """Scene parameters of the walls.

    diameter : wall disk diameter.  spacing : centre spacing along x (adjusted so that an
    integer number of disks fits L_x).  pressure : P held on the top wall (force per length).
    mass : top wall mass (None: the total mass of its disks).
    """

    diameter: float
    spacing: float
    pressure: float
    mass: float | None


def wall_rows(spec: WallSpec, length_x: float, y_bottom: float, y_top: float):
    """Centres (K, 2) and labels (K,) of the two wall rows (bottom first), K = 2 * round(L_x / spacing).

    The top row is shifted by half a spacing so the two walls are not mirror images.
    """
    count = max(1, int(round(length_x / spec.spacing)))
    step = length_x / count
    x = (np.arange(count) + 0.5) * step
    bottom = np.column_stack([x, np.full(count, y_bottom)])
    top = np.column_stack([np.mod(x + 0.5 * step, length_x), np.full(count, y_top)])
    position = np.vstack([bottom, top])
    label = np.concatenate([np.full(count, BOTTOM_WALL), np.full(count, TOP_WALL)]).astype(np.int8)
    return position, label


@jitable
def wall_x(x, length_x):
    r"""x of a top-wall disk, its base x plus the wall's shift reduced to :math:`[0, L_x)`, less
    :math:`L_x` where the sum reaches it."""
    return select(x >= length_x, x - length_x, x)


@jitable
def wall_kick_increment(half_dt, load, pressure_load, mass):
    r"""The top wall's half kick, :math:`\tfrac{\Delta t}{2}(F_y - PL_x)/M` (``pressure_load`` :math:`PL_x`)."""
    return half_dt * (load - pressure_load) / mass


@jitable
def wall_gap(y_base_top, y_top, y_bottom):
    r"""The gap :math:`H` between the centre lines of the wall rows, :math:`y^0_\mathrm{top} + Y - y_\mathrm{bottom}`."""
    return y_base_top + y_top - y_bottom


@jitable
def wall_drift(x_top, y_top, v_top, strain, speed, dt, gap):
    r"""The top wall's drift: :math:`X + U\Delta t`, :math:`Y + V\Delta t` and the strain
    :math:`\gamma + U\Delta t/H` (``gap`` :math:`H` before the drift); returns (X, Y, strain)."""
    return x_top + speed * dt, y_top + v_top * dt, strain + speed * dt / gap


class Walls(Boundary):
    """The rigid-body state of the walls and its velocity-Verlet updates (a :class:`~refdem.engine.boundary.Boundary`).

    ``x_top``, ``y_top``: displacement of the top wall since the start of the scene;
    ``v_top``: its y velocity; ``speed``: imposed x speed U; ``strain``: accumulated
    :math:`\\int U/H\\,dt`. Sums over wall disks take the run's exact global sum
    ``total`` as an argument (:func:`math.fsum` when this process holds every disk).
    """

    def __init__(self, spec: WallSpec, state, length_x: float):
        self.spec = spec
        self.length_x = float(length_x)
        top = state.wall == TOP_WALL
        #: initial position of every top-wall disk, by particle id (rows of other particles unused)
        self.base_by_id = np.zeros((int(state.id.max()) + 1, 2))
        self.base_by_id[state.id[top]] = state.position[top]
        self.y_bottom = float(state.position[state.wall == BOTTOM_WALL, 1].mean()) if np.any(state.wall == BOTTOM_WALL) \
            else 0.0
        self.y_base_top = float(state.position[top, 1][0]) if np.any(top) else 0.0
        self.mass = float(spec.mass) if spec.mass is not None else float(np.sum(state.mass[top]))
        self.attach(state)
        self.x_top = 0.0
        self.y_top = 0.0
        self.v_top = 0.0
        #: the increment of V in the last half kick (:meth:`predict`)
        self.last_kick = 0.0
        self.speed = 0.0
        self.strain = 0.0

    def attach(self, state, owned=None):
        """Find the wall disks among the rows of ``state`` (again after particles changed rows).

        ``owned`` (bool per row, default all): the rows whose forces this process sums into
        the wall load and stresses; every row of a wall disk is placed by :meth:`place`.
        """
        self.bottom = _as_slice(np.nonzero(state.wall == BOTTOM_WALL)[0])
        self.top = _as_slice(np.nonzero(state.wall == TOP_WALL)[0])
        if owned is None:
            self.top_sum, self.bottom_sum = self.top, self.bottom
        else:
            self.top_sum = np.nonzero((state.wall == TOP_WALL) & owned)[0]
            self.bottom_sum = np.nonzero((state.wall == BOTTOM_WALL) & owned)[0]
        self.top_ids = state.id[self.top]
        self.base_top = self.base_by_id[self.top_ids]

    # --------------------------------------------------------------- geometry
    @property
    def gap(self) -> float:
        """Distance H between the centre lines of the two wall rows."""
        return float(wall_gap(self.y_base_top, self.y_top, self.y_bottom))

    @property
    def area(self) -> float:
        """Area :math:`L_x H` between the wall rows (stresses, area fraction)."""
        return self.length_x * self.gap

    def load(self, force, total=math.fsum) -> float:
        """Exact y force :math:`F_y` of the particles on the top wall (``total``: the exact global sum)."""
        return total(force[self.top_sum, 1].tolist())

    # --------------------------------------------------------------- dynamics
    def kick(self, force, half_dt, total=math.fsum):
        r"""Half kick of the top wall: :math:`V \mathrel{+}= \tfrac{\Delta t}{2} (F_y - P L_x) / M` (the
        increment is kept for :meth:`predict`)."""
        self.last_kick = wall_kick_increment(half_dt, self.load(force, total), self.spec.pressure * self.length_x,
                                             self.mass)
        self.v_top += self.last_kick

    def predict(self, velocity):
        r"""The top-wall disks' predicted y velocity, :math:`\tilde V = V_{n+1/2} + \tfrac{\Delta t}{2}(F_{y,n} -
        PL_x)/M` (the increment of the step's first half kick). With the half-step :math:`V_{n+1/2}` the
        dashpots of the wall's contacts would lag by :math:`\tfrac{\Delta t}{2}\dot V`: a first-order error of
        the shear cell (docs/accuracy.md section B)."""
        velocity[self.top, 1] = self.v_top + self.last_kick

    def drift(self, dt):
        self.x_top, self.y_top, self.strain = wall_drift(self.x_top, self.y_top, self.v_top, self.strain, self.speed,
                                                         dt, self.gap)

    def place(self, position, velocity):
        """Set the wall disks' positions and velocities from the wall state (in place)."""
        position[self.top, 0] = wall_x(self.base_top[:, 0] + np.mod(self.x_top, self.length_x), self.length_x)
        position[self.top, 1] = self.base_top[:, 1] + self.y_top
        velocity[self.top, 0] = self.speed
        velocity[self.top, 1] = self.v_top
        velocity[self.bottom] = 0.0

    def damp(self, factor):
        self.v_top *= factor

    def settled(self, force, tolerance, total=math.fsum) -> bool:
        """Whether the load on the top wall is within ``tolerance`` (relative) of :math:`P L_x`."""
        target = self.spec.pressure * self.length_x
        return abs(self.load(force, total) - target) < tolerance * target

    def start_shear(self, rate, time, state=None):
        r"""The top wall moves at :math:`U = \dot\gamma H` from now on (``state`` given; a restart keeps its speed)."""
        if state is not None:
            self.speed = rate * self.gap
            self.place(state.position, state.velocity)
        return self

    # --------------------------------------------------------------- observables and restart
    def stresses(self, force, total=math.fsum) -> dict:
        """Wall shear stresses (positive when resisting the imposed shear) and the normal stress."""
        Lx = self.length_x
        return {
            "shear_stress_wall_top": -total(force[self.top_sum, 0].tolist()) / Lx,
            "shear_stress_wall_bottom": total(force[self.bottom_sum, 0].tolist()) / Lx,
            "normal_stress_top": self.load(force, total) / Lx,
            "normal_stress_bottom": -total(force[self.bottom_sum, 1].tolist()) / Lx,
        }

    def sheared_layer(self, state, shear_start_time):
        """The gap between the walls, sheared at U/H; the wall stresses are the boundary's
        observables, ``shear_stress_wall`` their mean."""
        obs = self.stresses(state.force)
        obs["shear_stress_wall"] = 0.5 * (obs["shear_stress_wall_top"] + obs["shear_stress_wall_bottom"])
        return ShearedLayer(self.y_bottom, self.y_bottom + self.gap, self.speed / self.gap, self.strain, BULK_MARGIN,
                            "normal_stress_top", "shear_stress_wall", obs)

    def restart_data(self) -> dict:
        return {"wall_x_top": self.x_top, "wall_y_top": self.y_top, "wall_v_top": self.v_top,
                "wall_speed": self.speed, "wall_strain": self.strain, "wall_base_by_id": self.base_by_id,
                "wall_y_bottom": self.y_bottom, "wall_y_base_top": self.y_base_top}

    def restore(self, data: dict, moving=True):
        """Take the wall state from restart data (``moving`` False: the walls of a prepared packing, at rest)."""
        from refdem.errors import InputError

        missing = [k for k in ("wall_x_top", "wall_y_top", "wall_v_top", "wall_speed", "wall_strain", "wall_base_by_id",
                               "wall_y_bottom", "wall_y_base_top") if k not in data]
        if missing:
            raise InputError(f"the restart data has no wall state {missing[0]!r} (a file of an older refdem or "
                             "of a scene without walls)")
        self.x_top = float(data["wall_x_top"])
        self.y_top = float(data["wall_y_top"])
        self.v_top = float(data["wall_v_top"])
        self.speed = float(data["wall_speed"])
        self.strain = float(data["wall_strain"])
        self.base_by_id = np.array(data["wall_base_by_id"], dtype=float)
        self.y_bottom = float(data["wall_y_bottom"])
        self.y_base_top = float(data["wall_y_base_top"])
        self.base_top = self.base_by_id[self.top_ids]
        if not moving:
            self.speed = 0.0
            self.strain = 0.0


def _as_slice(index):
    """A slice for a contiguous run of indices (cheap in-place updates), else the index array."""
    if len(index) and np.all(np.diff(index) == 1):
        return slice(int(index[0]), int(index[-1]) + 1)
    return index


def disk_area_in_slab(y, radius, y_low, y_high):
    r"""Area of each disk (centre height ``y``, ``radius``) inside the slab :math:`y_\mathrm{low} < y < y_\mathrm{high}`.

    Uses the circular-segment area :math:`A(h) = r^2\arccos(1-h/r) - (r-h)\sqrt{2rh-h^2}` of
    the part below a chord at height h above the bottom of the disk.
    """
    def below(level):
        h = np.clip(level - (y - radius), 0.0, 2.0 * radius)
        return radius**2 * np.arccos(1.0 - h / radius) - (radius - h) * np.sqrt(np.maximum(2.0 * radius * h - h * h, 0.0))

    return below(y_high) - below(y_low)
