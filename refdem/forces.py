"""Applying the contact law to a candidate-pair list: the contact table and per-particle sums.

The thin wrapper around :mod:`refdem.contact`. Each contact is computed once, from i to j
with id_i < id_j, and the table is kept sorted by (id_i, id_j). Per-particle sums use
``np.bincount`` over the table in that order, so a particle's force is the same
sequence of floating-point additions whatever else is in the table (the basis of
serial == parallel bit for bit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .contact import lever_arms, normal_force, relative_velocities, tangential_force


@dataclass
class ContactTable:
    """Touching pairs of one force evaluation, sorted by (i, j), i < j (global ids).

    i, j (M,) int64; overlap (M,) = R_i + R_j - r > 0; normal_x, normal_y (M,) the unit
    vector from i to j; sep_x, sep_y (M,) = x_j - x_i (minimum image); force_n (M,) normal
    force on j along n; force_t (M,) tangential force on j along t = (-n_y, n_x); spring_t
    (M,) tangential spring after this step (0 for frictionless scenes); sliding (M,) bool
    (Coulomb cap hit); loss (M,) energy dissipated by the contact in the step that produced
    the table (Coulomb slip at force time; the dashpot work is added by
    :func:`dashpot_work` once the full-step velocities are known).
    released : (i, j, energy) of contacts that ended in this step: the tangential spring
    energy they still held, dissipated at separation (None for frictionless scenes).
    image (M,) Lees-Edwards image index of j, or None. arm_i, arm_j (M,) lever arms
    R - overlap/2 (:func:`refdem.contact.lever_arms`), None for frictionless scenes.
    """

    i: np.ndarray
    j: np.ndarray
    overlap: np.ndarray
    normal_x: np.ndarray
    normal_y: np.ndarray
    sep_x: np.ndarray
    sep_y: np.ndarray
    force_n: np.ndarray
    force_t: np.ndarray
    spring_t: np.ndarray
    sliding: np.ndarray
    loss: np.ndarray
    released: tuple = None
    image: np.ndarray = None
    arm_i: np.ndarray = None
    arm_j: np.ndarray = None

    def __len__(self):
        return len(self.i)

    @property
    def normal(self):
        """Unit normals (M, 2) from i to j."""
        return np.column_stack([self.normal_x, self.normal_y])

    @property
    def separation(self):
        """Branch vectors x_j - x_i (M, 2), minimum image."""
        return np.column_stack([self.sep_x, self.sep_y])

    def force_components(self):
        """x and y components (M,) of the force on j, F_n n + F_t t with t = (-n_y, n_x)."""
        return (self.force_n * self.normal_x - self.force_t * self.normal_y,
                self.force_n * self.normal_y + self.force_t * self.normal_x)

    def force_vectors(self):
        """Force on j (M, 2)."""
        return np.column_stack(self.force_components())


@dataclass
class PairCache:
    """Per candidate pair constants, computed at each neighbour-list build.

    reach (M,) = R_i + R_j; eta_n, eta_t (M,) dashpot coefficients; spring (M,) tangential
    spring of the pair (0 where not in contact), carried between builds by the pair key.
    """

    pair_i: np.ndarray
    pair_j: np.ndarray
    reach: np.ndarray
    eta_n: np.ndarray
    eta_t: np.ndarray
    spring: np.ndarray

    @property
    def reach_sq(self):
        """(R_i + R_j)^2, computed once per build (and again when disks grow)."""
        if getattr(self, "_reach_sq_of", None) is not self.reach:
            self._reach_sq, self._reach_sq_of = self.reach * self.reach, self.reach
        return self._reach_sq


def pair_cache(pair_i, pair_j, radius, mass, glued, law, springs=None, ids=None) -> PairCache:
    """Constants of the candidate pairs (row indices ``pair_i < pair_j``, sorted by id pair).

    ``springs`` : (id_i, id_j, spring_t) of the tangential springs to carry over, keyed by
    the global ids of the pair (never by a slot in a list), so they survive rebuilds,
    restarts and migration between ranks. ``ids`` : global id of each row (default: the row
    index, as in a serial run). A glued (wall) particle moves rigidly, so it counts as
    infinitely heavy in m_eff.
    """
    from .neighbours import pair_key

    m_i = np.where(glued[pair_i], np.inf, mass[pair_i])
    m_j = np.where(glued[pair_j], np.inf, mass[pair_j])
    with np.errstate(invalid="ignore"):
        m_eff = np.where(np.isinf(m_i), m_j, np.where(np.isinf(m_j), m_i, m_i * m_j / (m_i + m_j)))
    eta_n, eta_t = law.damping(m_eff)
    spring = np.zeros(len(pair_i))
    if springs is not None and law.frictional and len(springs[0]) and len(pair_i):
        id_i, id_j, values = (np.asarray(a) for a in springs)
        keep = values != 0.0
        id_i, id_j, values = id_i[keep], id_j[keep], values[keep]
        row_ids = np.arange(len(radius), dtype=np.int64) if ids is None else np.asarray(ids, dtype=np.int64)
        n_ids = int(max(row_ids.max(initial=0), id_j.max(initial=0))) + 1
        new_key = pair_key(row_ids[pair_i], row_ids[pair_j], n_ids)
        old_key = pair_key(id_i, id_j, n_ids)
        where = np.minimum(np.searchsorted(new_key, old_key), len(new_key) - 1)
        found = new_key[where] == old_key
        # a pair in contact is always within the skin, so every spring of a candidate is found
        spring[where[found]] = values[found]
    return PairCache(pair_i, pair_j, radius[pair_i] + radius[pair_j], np.broadcast_to(eta_n, len(pair_i)),
                     np.broadcast_to(eta_t, len(pair_i)), spring)


def take(array, index):
    """``array[index]`` for the 1D arrays of the hot path (vectors are split into x and y
    components: gathering rows of an (N, 2) array is many times slower)."""
    return array[index]


def evaluate_contacts(box, position, velocity, omega, radius, cache: PairCache, law, dt, time,
                      dashpot_velocity=None, dashpot_omega=None):
    """One force evaluation over the candidate pairs: the contact table, springs updated in ``cache``.

    ``velocity``, ``omega`` : half-step velocities; they increment the tangential springs
    (midpoint rule for the slip displacement). ``dashpot_velocity``, ``dashpot_omega`` :
    the velocities the dashpots see (default: the same half-step ones; refdem's default
    scheme passes a predicted full-step velocity, see :mod:`refdem.integrate`).
    ``omega`` is None for frictionless scenes (no tangential work at all).

    Vectors are handled as x and y component arrays (contiguous: much faster than columns
    of (M, 2) arrays); gathers use ``np.take``.
    """
    pi, pj = cache.pair_i, cache.pair_j
    x, y = position[:, 0], position[:, 1]
    d_x = take(x, pj) - take(x, pi)
    d_y = take(y, pj) - take(y, pi)
    image = box.minimum_image(d_x, d_y, time)
    dist_sq = d_x * d_x + d_y * d_y
    reach = cache.reach
    touching = np.nonzero(dist_sq < cache.reach_sq)[0]
    ci, cj = take(pi, touching), take(pj, touching)
    d_x, d_y = take(d_x, touching), take(d_y, touching)
    distance = np.sqrt(take(dist_sq, touching))
    overlap = take(reach, touching) - distance
    n_x, n_y = d_x / distance, d_y / distance
    frictional = omega is not None
    arm_i, arm_j = lever_arms(take(radius, ci), take(radius, cj), overlap) if frictional else (None, None)
    jump = None if image is None else take(image, touching) * (box.shear_rate * box.size[1])

    def relative(v, w):
        dv_x = take(v[:, 0], cj) - take(v[:, 0], ci)
        if jump is not None:
            dv_x -= jump
        dv_y = take(v[:, 1], cj) - take(v[:, 1], ci)
        if not frictional:
            return relative_velocities(n_x, n_y, dv_x, dv_y, None, None, None, None)
        return relative_velocities(n_x, n_y, dv_x, dv_y, take(w, ci), take(w, cj), arm_i, arm_j)

    if dashpot_velocity is None:
        vd_n, vd_t = v_n, v_t = relative(velocity, omega)
    else:
        vd_n, vd_t = relative(dashpot_velocity, dashpot_omega)
        # the half-step slip velocity only increments the springs: not needed without friction
        v_t = relative(velocity, omega)[1] if frictional else None
    eta_n = take(cache.eta_n, touching)
    force_n = normal_force(overlap, vd_n, law.kn, eta_n, law.clip_tension)
    loss = np.zeros(len(touching))
    if frictional:
        spring_old = take(cache.spring, touching)
        spring_trial = spring_old + v_t * dt
        eta_t = take(cache.eta_t, touching)
        force_t, spring_t, sliding = tangential_force(spring_trial, vd_t, force_n, law.kt, eta_t, law.friction)
        # slip work of a Coulomb reset with the step-averaged spring force,
        # (1/2) kt (xi_old + xi_new) (xi_trial - xi_new): zero while sticking
        loss += 0.5 * law.kt * (spring_old + spring_t) * (spring_trial - spring_t)
        # a contact that ended takes its spring energy with it: that energy is dissipated
        springs = cache.spring
        springs[touching] = 0.0
        gone = np.nonzero(springs)[0]
        released = (take(pi, gone), take(pj, gone), 0.5 * law.kt * take(springs, gone) ** 2)
        springs[gone] = 0.0
        springs[touching] = spring_t
    else:
        force_t = spring_t = np.zeros(len(touching))
        sliding = np.zeros(len(touching), dtype=bool)
        released = None
    return ContactTable(ci, cj, overlap, n_x, n_y, d_x, d_y, force_n, force_t, spring_t, sliding, loss, released,
                        None if image is None else take(image, touching), arm_i, arm_j)


def dashpot_work(table: ContactTable, box, velocity, omega, law, dt):
    r"""Energy taken by the dashpots in the step (M,), from the full-step velocities.

    In velocity Verlet the force :math:`\mathbf{F}_{n+1}` does exactly the work
    :math:`\mathbf{F}_{n+1}\cdot\mathbf{v}_{n+1}\,\Delta t` (its two half kicks), so the
    dashpot loss of a contact is :math:`-(F^d_n v_n + F^d_t v_t)\Delta t` with the damping
    parts :math:`F^d_n = F_n - k_n\delta`, :math:`F^d_t = F_t + k_t\xi` and the relative
    velocities at :math:`t_{n+1}`.
    """
    ci, cj = table.i, table.j
    dv_x = take(velocity[:, 0], cj) - take(velocity[:, 0], ci)
    if table.image is not None:
        dv_x -= table.image * (box.shear_rate * box.size[1])
    dv_y = take(velocity[:, 1], cj) - take(velocity[:, 1], ci)
    if omega is None:
        v_n, _ = relative_velocities(table.normal_x, table.normal_y, dv_x, dv_y, None, None, None, None)
        return -(table.force_n - law.kn * table.overlap) * v_n * dt
    v_n, v_t = relative_velocities(table.normal_x, table.normal_y, dv_x, dv_y, take(omega, ci), take(omega, cj),
                                   table.arm_i, table.arm_j)
    work = (table.force_n - law.kn * table.overlap) * v_n + (table.force_t + law.kt * table.spring_t) * v_t
    return -work * dt


def sum_by(index, weights, n):
    """``np.bincount(index, weights, minlength=n)`` as float64 (bincount gives int64 for no entries)."""
    return np.bincount(index, weights, minlength=n).astype(np.float64, copy=False)


def particle_sums(table: ContactTable, radius, n, frictional=True):
    """Per-particle force (n, 2) and torque (n,) (None if frictionless) from a contact table.

    Each sum is (contributions where the particle is i, in table order) + (contributions
    where it is j, in table order): two ``np.bincount`` passes whose order does not depend
    on anything but the sorted table.
    """
    i, j = table.i, table.j
    f_x, f_y = table.force_components()
    force = np.empty((n, 2))
    force[:, 0] = sum_by(j, f_x, n) - sum_by(i, f_x, n)
    force[:, 1] = sum_by(j, f_y, n) - sum_by(i, f_y, n)
    torque = None
    if frictional:
        torque = -(sum_by(i, table.force_t * table.arm_i, n) + sum_by(j, table.force_t * table.arm_j, n))
    return force, torque


def particle_dissipation(table: ContactTable, n):
    """Energy dissipated per particle (n,) in the step.

    Each contact's loss is booked on its particle i (the lower id), and so is the spring
    energy of a contact that ended. Only the sum over particles is physical; booking on one
    partner keeps it a single pass, and the owner of i always holds the contact.
    """
    dissipated = sum_by(table.i, table.loss, n)
    if table.released is not None and len(table.released[0]):
        end_i, _, energy = table.released
        dissipated += sum_by(end_i, energy, n)
    return dissipated
