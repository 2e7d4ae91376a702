"""The particle state: plain numpy arrays in one dataclass, shapes and units in the docstring."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: wall labels stored in ``State.wall`` and in ``/particles/all/wall``
FREE, BOTTOM_WALL, TOP_WALL = 0, 1, 2


@dataclass
class State:
    """Particles of a 2D DEM scene, in id order (row k holds the particle with id k).

    position (N, 2), velocity (N, 2), omega (N,) angular velocity about z (rad/time),
    radius (N,), mass (N,) = density * pi r^2, inertia (N,) = m r^2 / 2 (solid disk),
    force (N, 2) and torque (N,) of the last force evaluation, wall (N,) int8 label
    (0 free, 1 bottom wall, 2 top wall; wall particles move rigidly with their wall),
    id (N,) int64 global ids. ``step`` and ``time`` count from the start of the scene.
    ``dissipated`` (N,) is the energy dissipated by each particle's contacts
    (half of each contact's loss goes to each partner), summed exactly at output.
    """

    position: np.ndarray
    velocity: np.ndarray
    omega: np.ndarray
    radius: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    wall: np.ndarray
    id: np.ndarray
    force: np.ndarray = None
    torque: np.ndarray = None
    dissipated: np.ndarray = None
    step: int = 0
    time: float = 0.0

    def __post_init__(self):
        n = len(self.radius)
        if self.force is None:
            self.force = np.zeros((n, 2))
        if self.torque is None:
            self.torque = np.zeros(n)
        if self.dissipated is None:
            self.dissipated = np.zeros(n)

    @property
    def n(self) -> int:
        return len(self.radius)

    @property
    def free(self) -> np.ndarray:
        """Mask of particles integrated by Newton's equations (not glued to a wall)."""
        return self.wall == FREE

    def copy(self) -> "State":
        return State(**{k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()})


def disk_state(position, diameter, density, velocity=None, omega=None, wall=None) -> State:
    """A :class:`State` of solid disks: m = density * pi r^2 (density = mass per area), I = m r^2 / 2."""
    position = np.array(position, dtype=float).reshape(-1, 2)
    radius = 0.5 * np.asarray(diameter, dtype=float)
    n = len(radius)
    mass = density * np.pi * radius**2
    return State(
        position=position,
        velocity=np.zeros((n, 2)) if velocity is None else np.array(velocity, dtype=float).reshape(n, 2),
        omega=np.zeros(n) if omega is None else np.array(omega, dtype=float).reshape(n),
        radius=radius,
        mass=mass,
        inertia=0.5 * mass * radius**2,
        wall=np.zeros(n, dtype=np.int8) if wall is None else np.asarray(wall, dtype=np.int8),
        id=np.arange(n, dtype=np.int64),
    )
