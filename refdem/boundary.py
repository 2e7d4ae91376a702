r"""Boundaries of the simulation box, behind two functions: :func:`Box.displacement` and :func:`Box.wrap`.

Nothing else in refdem branches on the boundary type. A box is rectangular,
:math:`[0, L_x) \times [0, L_y)`, each direction periodic or open. Open directions are
bounded by walls of glued particles (see :mod:`refdem.walls`) or not bounded at all.

Lees-Edwards (sliding periodic images along x across the y boundary) is a periodic box
with a ``shear_rate``: the image above is shifted by :math:`\Delta x = \dot\gamma L_y t`
and moves with :math:`\Delta v_x = \dot\gamma L_y`. The offset is computed from the
absolute time of the step, never accumulated, so it is the same on every rank and after
a restart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kernels import jitable, jitable_as


def _image_count_scalar(d, size):
    """The compiled ``image_count``: where :math:`|d| < L/2` the exact quotient is below 1/2 in
    magnitude, its rounded value at most 1/2 and its rint (half to even) a zero with the sign
    of d, returned without the division (most separations are far below L/2); otherwise (and
    for NaN) the division. The same bits as ``np.rint(d / size)`` in every case."""
    if abs(d) < 0.5 * size:
        return np.copysign(0.0, d)
    return np.rint(d / size)


@jitable_as(_image_count_scalar)
def image_count(d, size):
    r"""Number of periods to remove from a separation, :math:`k = \mathrm{rint}(d/L)` (half to even)."""
    return np.rint(d / size)


@jitable
def minimum_image(d_x, d_y, size_x, size_y, periodic_x, periodic_y, lees_edwards, offset):
    r"""Minimum-image separation (d_x, d_y) and the y image index (0.0 unless Lees-Edwards).

    Lees-Edwards: :math:`k = \mathrm{rint}(d_y/L_y)`, :math:`d_y - k L_y`,
    :math:`d_x - k\,\Delta x(t)` (``offset`` = :meth:`Box.image_offset`), then
    :math:`d_x - L_x\,\mathrm{rint}(d_x/L_x)`; otherwise :math:`d - L\,\mathrm{rint}(d/L)` on each
    periodic axis. Scalars or arrays (new arrays; :meth:`Box.minimum_image` writes them back).
    """
    image_y = 0.0
    if lees_edwards:
        image_y = image_count(d_y, size_y)
        d_y = d_y - image_y * size_y
        d_x = d_x - image_y * offset
        d_x = d_x - size_x * image_count(d_x, size_x)
        return d_x, d_y, image_y
    if periodic_x:
        d_x = d_x - size_x * image_count(d_x, size_x)
    if periodic_y:
        d_y = d_y - size_y * image_count(d_y, size_y)
    return d_x, d_y, image_y


@jitable
def sheared_velocity_x(dv_x, image_y, jump_rate):
    r"""x velocity of j's image relative to i: the image ``k`` cells above moves with
    :math:`-k\dot\gamma L_y` (``jump_rate`` = :math:`\dot\gamma L_y`)."""
    return dv_x - image_y * jump_rate


@dataclass(frozen=True)
class Box:
    """A rectangular 2D box.

    size : (2,) edge lengths (L_x, L_y).  periodic : (2,) bool per direction.
    shear_rate : Lees-Edwards shear rate (0: plain periodic). Requires both periodic.
    shear_start : time at which the shear started.
    """

    size: tuple
    periodic: tuple
    shear_rate: float = 0.0
    #: time at which the Lees-Edwards shear started (the image offset is 0 then)
    shear_start: float = 0.0

    @property
    def lees_edwards(self) -> bool:
        return self.shear_rate != 0.0

    @property
    def boxsize(self):
        """Argument for ``scipy.spatial.cKDTree(boxsize=...)``: L for periodic directions, 0 for open."""
        return np.array([L if p else 0.0 for L, p in zip(self.size, self.periodic)])

    @property
    def area(self) -> float:
        return float(self.size[0] * self.size[1])

    def image_offset(self, time: float) -> float:
        r"""Lees-Edwards shift :math:`\Delta x = \dot\gamma L_y (t - t_0)` reduced to :math:`[0, L_x)`."""
        return float(np.mod(self.shear_rate * self.size[1] * (time - self.shear_start), self.size[0]))

    def minimum_image(self, d_x, d_y, time=0.0):
        r"""Reduce separations (components, modified in place) to the minimum image.

        Returns the y image index ``k`` (M,) under Lees-Edwards, else None: j was taken
        from the image ``k`` cells above, so its velocity is shifted by
        :math:`-k\dot\gamma L_y` relative to i. The same operations on the same coordinates
        give the same bits on every rank.
        """
        Lx, Ly = self.size
        offset = self.image_offset(time) if self.lees_edwards else 0.0
        d_x[...], d_y[...], image_y = minimum_image(d_x, d_y, Lx, Ly, bool(self.periodic[0]), bool(self.periodic[1]),
                                                    self.lees_edwards, offset)
        return image_y if self.lees_edwards else None

    def displacement(self, x_i, x_j, time=0.0):
        r"""Minimum-image separation :math:`\mathbf{x}_j - \mathbf{x}_i` (M, 2) and the y image index (M,) or None."""
        d = x_j - x_i
        d_x, d_y = d[:, 0].copy(), d[:, 1].copy()
        image_y = self.minimum_image(d_x, d_y, time)
        d[:, 0], d[:, 1] = d_x, d_y
        return d, image_y

    def wrap(self, position, velocity=None, time=0.0):
        r"""Map positions back into the box in place (periodic directions only).

        Under Lees-Edwards a particle crossing the top (bottom) boundary is shifted back by
        the image offset along x and its velocity changes by :math:`\mp\dot\gamma L_y`.
        Returns True if any particle was moved.
        """
        moved = False
        if self.lees_edwards:
            Lx, Ly = self.size
            cross = np.floor(position[:, 1] / Ly)
            hit = np.nonzero(cross)[0]
            if hit.size:
                k = cross[hit]
                position[hit, 1] -= k * Ly
                position[hit, 0] -= k * self.image_offset(time)
                if velocity is not None:
                    velocity[hit, 0] -= k * self.shear_rate * Ly
                moved = True
        for axis in (0, 1):
            if not self.periodic[axis]:
                continue
            L = self.size[axis]
            column = position[:, axis]
            out = np.nonzero((column < 0.0) | (column >= L))[0]
            if out.size:
                wrapped = column[out] - L * np.floor(column[out] / L)
                # x - L*floor(x/L) can round up to exactly L for tiny negative x
                column[out] = np.where(wrapped >= L, wrapped - L, wrapped)
                moved = True
        return moved
