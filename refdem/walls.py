r"""Rough walls of glued disks for plane shear: a fixed bottom wall and a pressure-controlled top wall.

The cell is periodic along x (the flow direction) and open along y. Each wall is a row of
disks glued to a rigid body. The bottom wall does not move. The top wall moves along x at
the imposed speed :math:`U` and along y by Newton's equation with the normal stress
:math:`P` (force per length in 2D) pushing it down:

.. math::  M\,\dot V = F_y - P L_x, \qquad \dot Y = V

where :math:`F_y` is the y force of the particles on the top-wall disks, summed exactly
(:func:`math.fsum`, the same on any number of ranks), and :math:`M` the wall mass
(default: the total mass of its disks). The wall is integrated by velocity Verlet together
with the particles. Wall disk positions are set from the wall's displacement
:math:`(X, Y)` every step, never accumulated per disk, so the wall stays rigid to the bit.

The gap :math:`H` is the distance between the centre lines of the two rows; stresses and
the area fraction use the area :math:`L_x H`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .state import BOTTOM_WALL, TOP_WALL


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


class Walls:
    """The rigid-body state of the walls and its velocity-Verlet updates.

    ``x_top``, ``y_top``: displacement of the top wall since the start of the scene;
    ``v_top``: its y velocity; ``speed``: imposed x speed U; ``strain``: accumulated
    :math:`\\int U/H\\,dt`.
    """

    def __init__(self, spec: WallSpec, state, length_x: float):
        self.spec = spec
        self.length_x = float(length_x)
        self.bottom = _as_slice(np.nonzero(state.wall == BOTTOM_WALL)[0])
        self.top = _as_slice(np.nonzero(state.wall == TOP_WALL)[0])
        self.base_top = state.position[self.top].copy()
        self.y_bottom = float(state.position[self.bottom, 1].mean()) if np.any(state.wall == BOTTOM_WALL) else 0.0
        self.mass = float(spec.mass) if spec.mass is not None else float(np.sum(state.mass[self.top]))
        self.x_top = 0.0
        self.y_top = 0.0
        self.v_top = 0.0
        self.speed = 0.0
        self.strain = 0.0

    # --------------------------------------------------------------- geometry
    @property
    def gap(self) -> float:
        """Distance H between the centre lines of the two wall rows."""
        return float(self.base_top[0, 1] + self.y_top - self.y_bottom) if len(self.base_top) else 0.0

    def load(self, force) -> float:
        """Exact y force of the particles on the top wall."""
        return math.fsum(force[self.top, 1].tolist())

    # --------------------------------------------------------------- dynamics
    def kick(self, force, half_dt):
        self.v_top += half_dt * (self.load(force) - self.spec.pressure * self.length_x) / self.mass

    def drift(self, dt):
        self.strain += self.speed * dt / self.gap
        self.x_top += self.speed * dt
        self.y_top += self.v_top * dt

    def place(self, position, velocity):
        """Set the wall disks' positions and velocities from the wall state (in place)."""
        x = self.base_top[:, 0] + np.mod(self.x_top, self.length_x)
        position[self.top, 0] = np.where(x >= self.length_x, x - self.length_x, x)
        position[self.top, 1] = self.base_top[:, 1] + self.y_top
        velocity[self.top, 0] = self.speed
        velocity[self.top, 1] = self.v_top
        velocity[self.bottom] = 0.0

    def damp(self, factor):
        self.v_top *= factor

    # --------------------------------------------------------------- observables and restart
    def stresses(self, force) -> dict:
        """Wall shear stresses (positive when resisting the imposed shear) and the normal stress."""
        Lx = self.length_x
        return {
            "shear_stress_wall_top": -math.fsum(force[self.top, 0].tolist()) / Lx,
            "shear_stress_wall_bottom": math.fsum(force[self.bottom, 0].tolist()) / Lx,
            "normal_stress_top": self.load(force) / Lx,
            "normal_stress_bottom": -math.fsum(force[self.bottom, 1].tolist()) / Lx,
        }

    def restart_data(self) -> dict:
        return {"wall_x_top": self.x_top, "wall_y_top": self.y_top, "wall_v_top": self.v_top,
                "wall_speed": self.speed, "wall_strain": self.strain, "wall_base_top": self.base_top,
                "wall_y_bottom": self.y_bottom}

    def restore(self, data: dict):
        self.x_top = float(data["wall_x_top"])
        self.y_top = float(data["wall_y_top"])
        self.v_top = float(data["wall_v_top"])
        self.speed = float(data["wall_speed"])
        self.strain = float(data["wall_strain"])
        self.base_top = np.array(data["wall_base_top"], dtype=float)
        self.y_bottom = float(data["wall_y_bottom"])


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
