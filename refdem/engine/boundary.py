r"""Boundaries: the box (periodic or Lees-Edwards images) and the protocol every boundary follows.

A box is rectangular, :math:`[0, L_x) \times [0, L_y)`, each direction periodic or open.
Open directions are bounded by walls of glued particles (:mod:`refdem.engine.walls`) or not
bounded at all. The box owns its images: the minimum-image separation
(:meth:`Box.displacement`), the wrap with its velocity jump (:meth:`Box.wrap`), the
candidate pairs through the images (:meth:`Box.pairs_within`), the ghost images of the
parallel halo (:meth:`Box.ghost_images`) and the part of the neighbour-list skin the
images use up (:meth:`Box.skin_slide`). The step, the neighbour list and the parallel
halo do not branch on Lees-Edwards themselves (the compiled engine carries its own numba
copy of the minimum image, :mod:`refdem.engine.compiled`).

A simulation holds a tuple of :class:`Boundary` objects (the walls, if any, then the box)
and calls every one of them at fixed points of the step (:meth:`Boundary.kick`,
:meth:`Boundary.drift`, :meth:`Boundary.place`, :meth:`Boundary.wrap`); each hook is a
no-op unless the boundary has something to do there.

Lees-Edwards (sliding periodic images along x across the y boundary) is a periodic box
with a ``shear_rate``: the image above is shifted by :math:`\Delta x = \dot\gamma L_y t`
and moves with :math:`\Delta v_x = \dot\gamma L_y`. The offset is computed from the
absolute time of the step, never accumulated, so it is the same on every rank and after
a restart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class Boundary:
    """What the step asks of a boundary, at fixed points; every hook does nothing by default.

    ``total`` arguments are the exact, order-independent global sum of the run's
    decomposition (:meth:`refdem.engine.decomposition.SerialDecomposition.total`).
    """

    def kick(self, force, half_dt: float, total=math.fsum):
        """Half kick of the boundary's rigid bodies with the particle forces ``force`` (N, 2)."""

    def drift(self, dt: float):
        """Move the boundary's rigid bodies by ``dt`` with their half-step velocities."""

    def predict(self, velocity):
        r"""Set the predicted full-step velocities of the rows the boundary constrains in ``velocity`` (in
        place; the velocities the dashpots see, :mod:`refdem.engine.integrate`): their bodies'
        :math:`\tilde V_{n+1} = V_{n+1/2} + \tfrac{\Delta t}{2}\dot V_n`, as for a free disk."""

    def place(self, position, velocity):
        """Set the rows the boundary constrains (wall disks) from its bodies, in place."""

    def wrap(self, position, velocity=None, time: float = 0.0) -> bool:
        """Map positions through the boundary's images (in place); True if a particle moved."""
        return False

    def damp(self, factor: float):
        """Multiply the bodies' velocities by ``factor`` (preparation drag)."""

    def settled(self, force, tolerance: float, total=math.fsum) -> bool:
        """Whether the boundary is in balance with the particle forces (end of preparation)."""
        return True

    def start_shear(self, rate: float, time: float, state=None) -> "Boundary":
        r"""The boundary under the imposed shear rate :math:`\dot\gamma` (1/time) from ``time`` on.

        ``state`` given: the shear starts now and the boundary sets what it imposes on the
        particles; None: a restart resumes a shear started at ``time``. Returns the boundary
        to use from then on (``self`` or a new object).
        """
        return self

    def attach(self, state, owned=None):
        """Find the boundary's rows in ``state`` (again after particles changed rows)."""

    def restart_data(self) -> dict:
        """The boundary's state in a restart (datasets by name)."""
        return {}

    def restore(self, data: dict, moving: bool = True):
        """Take the boundary's state from restart data (``moving`` False: at rest, a prepared packing)."""

    def sheared_layer(self, state, shear_start_time) -> "ShearedLayer | None":
        """What the observables of a shear scene need from the boundary that drives the shear
        (None: this boundary does not drive it). ``shear_start_time``: None before the shear."""
        return None


@dataclass(frozen=True)
class ShearedLayer:
    """The layer a boundary shears, as the shear observables see it (docs/shear_cell.md).

    y_low, y_high : the layer (length).  rate : the imposed shear rate (1/time).  strain :
    the imposed strain since the shear started.  bulk_margin : mean diameters left out of the
    bulk next to each side.  pressure, shear_stress : the names of the observables that are
    the confining pressure and the shear stress of the effective friction.  observables :
    the boundary's own observables (wall stresses, the image offset).
    """

    y_low: float
    y_high: float
    rate: float
    strain: float
    bulk_margin: float
    pressure: str
    shear_stress: str
    observables: dict

from .kernels import jitable, jitable_as, select
from .neighbours import unique_pair_keys


@jitable
def image_offset_of(shear_rate, size_y, elapsed, size_x):
    r"""Lees-Edwards shift :math:`\dot\gamma L_y (t - t_0)` reduced to :math:`[0, L_x)` (``elapsed`` :math:`t - t_0`)."""
    return np.mod(shear_rate * size_y * elapsed, size_x)


@jitable
def skin_slide_of(shear_rate, size_y, elapsed):
    r"""The part of the skin the sliding images use up in ``elapsed``, :math:`\tfrac12|\dot\gamma L_y\,\Delta t|`."""
    return 0.5 * abs(shear_rate * size_y * elapsed)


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


@jitable
def wrapped_coordinate(x, size):
    r"""A coordinate outside :math:`[0, L)` mapped into it, :math:`x - L\lfloor x/L\rfloor`, less L
    where that rounds up to exactly L (tiny negative x)."""
    wrapped = x - size * np.floor(x / size)
    return select(wrapped >= size, wrapped - size, wrapped)


@jitable
def lees_edwards_crossing(x, y, v_x, k, size_y, offset, shear_rate):
    r"""A particle that left the Lees-Edwards box ``k`` = :math:`\lfloor y/L_y\rfloor` periods up:
    :math:`(x - k\Delta x,\ y - k L_y,\ v_x - k\dot\gamma L_y)`."""
    return x - k * offset, y - k * size_y, v_x - k * shear_rate * size_y


def owner_pairs(a, b, owner, n):
    """Pairs (K, 2) of rows, each once with i < j and sorted, from pairs (a, b) of points whose
    rows are ``owner`` (a point and its image are the same row: such pairs are dropped)."""
    a, b = owner[a], owner[b]
    keep = a != b
    key = unique_pair_keys(np.minimum(a[keep], b[keep]), np.maximum(a[keep], b[keep]), n)
    return np.column_stack([key // n, key % n])


@dataclass(frozen=True)
class Box(Boundary):
    """A rectangular 2D box whose images stand still (periodic or open along each axis).

    size : (2,) edge lengths (L_x, L_y).  periodic : (2,) bool per direction.
    ``shear_rate`` and ``shear_start`` are 0 here; a sheared periodic box is a
    :class:`LeesEdwardsBox` (what :meth:`start_shear` returns).
    """

    size: tuple
    periodic: tuple
    #: the rate at which the images above slide along x (0: they stand still)
    shear_rate: float = 0.0
    #: time at which the images started sliding (their offset is 0 then)
    shear_start: float = 0.0
    #: the images slide (the compiled loops are specialised on it)
    lees_edwards = False

    def __post_init__(self):
        if self.shear_rate != 0.0 and not self.lees_edwards:
            raise ValueError("a box whose images slide is a LeesEdwardsBox")

    @property
    def boxsize(self):
        """Argument for ``scipy.spatial.cKDTree(boxsize=...)``: L for periodic directions, 0 for open."""
        return np.array([L if p else 0.0 for L, p in zip(self.size, self.periodic)])

    @property
    def area(self) -> float:
        return float(self.size[0] * self.size[1])

    def skin_slide(self, elapsed: float) -> float:
        r"""Part of the neighbour-list skin used up by the images in ``elapsed`` time since a build.

        0 for images that stand still (:meth:`LeesEdwardsBox.skin_slide` for sliding ones).
        """
        return 0.0

    def start_shear(self, rate: float, time: float, state=None) -> "Box":
        r"""Lees-Edwards from ``time`` on for a box periodic in both directions (else the walls shear: ``self``).

        ``state`` given: the particles get the mean profile
        :math:`v_x \mathrel{+}= \dot\gamma (y - L_y/2)` as the images start sliding.
        """
        if not all(self.periodic):
            return self
        box = (LeesEdwardsBox if rate != 0.0 else Box)(self.size, self.periodic, shear_rate=rate, shear_start=time)
        if state is not None:
            state.velocity[:, 0] += rate * (state.position[:, 1] - 0.5 * box.size[1])
        return box

    def image_offset(self, time: float) -> float:
        """The x shift of the image above: 0 for images that stand still."""
        return 0.0

    def sheared_layer(self, state, shear_start_time):
        """The whole cell when periodic in x and y (Lees-Edwards shear), else None (walls shear)."""
        if not all(self.periodic):
            return None
        strain = 0.0 if shear_start_time is None else self.shear_rate * (state.time - shear_start_time)
        return ShearedLayer(0.0, self.size[1], self.shear_rate, strain, 0.0, "normal_stress", "shear_stress_virial",
                            {"image_offset": self.image_offset(state.time)})

    def minimum_image(self, d_x, d_y, time=0.0):
        r"""Reduce separations (components, modified in place) to the minimum image.

        Returns the y image index ``k`` (M,) of sliding images (:class:`LeesEdwardsBox`), else
        None: j was taken from the image ``k`` cells above, so its velocity is shifted by
        :math:`-k\dot\gamma L_y` relative to i. The same operations on the same coordinates
        give the same bits on every rank.
        """
        Lx, Ly = self.size
        d_x[...], d_y[...], image_y = minimum_image(d_x, d_y, Lx, Ly, bool(self.periodic[0]), bool(self.periodic[1]),
                                                    self.lees_edwards, self.image_offset(time))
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

        Returns True if any particle was moved.
        """
        moved = False
        for axis in (0, 1):
            if not self.periodic[axis]:
                continue
            L = self.size[axis]
            column = position[:, axis]
            out = np.nonzero((column < 0.0) | (column >= L))[0]
            if out.size:
                column[out] = wrapped_coordinate(column[out], L)
                moved = True
        return moved

    def pairs_within(self, position, cutoff: float, time: float = 0.0):
        """Pairs (K, 2) of rows closer than ``cutoff`` through the images (each pair once).

        Periodic directions use the tree's ``boxsize``.
        """
        from scipy.spatial import cKDTree

        tree = cKDTree(position, boxsize=self.boxsize if any(self.periodic) else None)
        return tree.query_pairs(cutoff, output_type="ndarray")
    def image_copies(self, position, cutoff: float, offset: float = 0.0):
        """Positions wrapped into a doubly periodic cell plus their copies in the 8 neighbour
        cells within ``cutoff`` of it: (points (M, 2), row of each point (M,)), the cell's own
        rows first. The cells above and below are shifted along x by ``+offset`` and
        ``-offset`` (a Lees-Edwards offset in length units, any value) and re-wrapped along x.
        """
        lx, ly = self.size
        xm = np.column_stack([np.mod(position[:, 0], lx), np.mod(position[:, 1], ly)])
        points, ids = [xm], [np.arange(len(position))]
        for iy in (-1, 0, 1):
            for ix in (-1, 0, 1):
                if ix == 0 and iy == 0:
                    continue
                g = xm + [ix * lx + iy * offset, iy * ly]
                if iy != 0:  # Lees-Edwards images may sit anywhere along x: re-wrap them
                    g[:, 0] = np.mod(g[:, 0], lx) + ix * lx
                near = ((g[:, 0] > -cutoff) & (g[:, 0] < lx + cutoff)
                        & (g[:, 1] > -cutoff) & (g[:, 1] < ly + cutoff))
                points.append(g[near])
                ids.append(np.flatnonzero(near))
        return np.concatenate(points), np.concatenate(ids)

    def ghost_images(self, position, time: float, cutoff: float):
        r"""The x coordinates under which other slabs can see each particle: a list of (rows or None, x).

        Every particle at its own x (``rows`` None: all of them); images that stand still
        add nothing.
        """
        return [(None, position[:, 0])]


@dataclass(frozen=True)
class LeesEdwardsBox(Box):
    r"""A box periodic in x and y whose images above slide along +x at the velocity
    :math:`\dot\gamma L_y` (Lees-Edwards), from the time ``shear_start`` on.

    The image offset is :math:`\Delta x(t) = \dot\gamma L_y (t - t_0)` reduced to
    :math:`[0, L_x)`; a particle leaving through the top (bottom) comes back through the
    bottom (top) shifted by :math:`\mp\Delta x` and with :math:`v_x \mp \dot\gamma L_y`;
    the velocity of a partner taken from the image k cells above is shifted by
    :math:`k\dot\gamma L_y` (:func:`sheared_velocity_x`).
    """

    lees_edwards = True

    def skin_slide(self, elapsed: float) -> float:
        r"""A pair across the sheared boundary approaches by up to the sum of the two
        displacements plus the slide of the images,
        :math:`\tfrac12|\dot\gamma L_y (t - t_\mathrm{build})|` per particle."""
        return skin_slide_of(self.shear_rate, self.size[1], elapsed)

    def image_offset(self, time: float) -> float:
        r"""Lees-Edwards shift :math:`\Delta x = \dot\gamma L_y (t - t_0)` reduced to :math:`[0, L_x)`."""
        return float(image_offset_of(self.shear_rate, self.size[1], time - self.shear_start, self.size[0]))

    def wrap(self, position, velocity=None, time=0.0):
        """As :meth:`Box.wrap`, after moving the particles that crossed the top or the bottom
        back by the image offset along x (and their velocity by the images' velocity)."""
        moved = False
        Lx, Ly = self.size
        cross = np.floor(position[:, 1] / Ly)
        hit = np.nonzero(cross)[0]
        if hit.size:
            k = cross[hit]
            v_x = velocity[hit, 0] if velocity is not None else k
            x, y, v_x = lees_edwards_crossing(position[hit, 0], position[hit, 1], v_x, k, Ly,
                                              self.image_offset(time), self.shear_rate)
            position[hit, 0], position[hit, 1] = x, y
            if velocity is not None:
                velocity[hit, 0] = v_x
            moved = True
        return Box.wrap(self, position, velocity, time) or moved

    def pairs_within(self, position, cutoff: float, time: float = 0.0):
        """Pairs (K, 2) of rows closer than ``cutoff`` through the images, each once with i < j.

        The tree is periodic in x only; the particles near the top are added again, shifted
        one period down and back by the image offset along x.
        """
        from scipy.spatial import cKDTree

        points, owner = self.with_images_below(position, cutoff, time)
        pairs = cKDTree(points, boxsize=[self.size[0], 0.0]).query_pairs(cutoff, output_type="ndarray")
        return owner_pairs(pairs[:, 0], pairs[:, 1], owner, len(position))

    def with_images_below(self, position, cutoff: float, time: float):
        """The points (M, 2) and their rows (M,): every row, then the rows within ``cutoff``
        of the top again, one period down and shifted back by the image offset along x
        (re-wrapped into [0, L_x)). A search periodic in x and open in y over these points
        finds every pair of rows through the sheared boundary."""
        Lx, Ly = self.size
        near_top = np.nonzero(position[:, 1] > Ly - cutoff)[0]
        image = position[near_top].copy()
        image[:, 1] -= Ly
        image[:, 0] = np.mod(image[:, 0] - self.image_offset(time), Lx)
        points = np.vstack([position, image])
        points[:, 0] = np.where(points[:, 0] >= Lx, points[:, 0] - Lx, points[:, 0])
        return points, np.concatenate([np.arange(len(position)), near_top])

    def ghost_images(self, position, time: float, cutoff: float):
        r"""Every particle at its own x, and the particles within ``cutoff`` of the top at
        :math:`x - \Delta x(t)` and of the bottom at :math:`x + \Delta x(t)` (their images
        across the sheared boundary), ``rows`` a boolean mask."""
        x, y = position[:, 0], position[:, 1]
        Lx, Ly = self.size
        offset = self.image_offset(time)
        return [(None, x), (y > Ly - cutoff, np.mod(x - offset, Lx)), (y < cutoff, np.mod(x + offset, Lx))]
