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

from .contact import contact_frame, lever_arms, normal_force, relative_velocities, tangential_force


@dataclass
class ContactTable:
    """Touching pairs of one force evaluation, sorted by (i, j), i < j (global ids).

    i, j (M,) int64; overlap (M,) = R_i + R_j - r > 0; normal (M, 2) unit vector from i to j;
    separation (M, 2) = x_j - x_i (minimum image); force_n (M,) normal force on j along n;
    force_t (M,) tangential force on j along t = (-n_y, n_x); spring_t (M,) tangential
    spring after this step (0 for frictionless scenes); sliding (M,) bool (Coulomb cap hit);
    loss (M,) energy dissipated by the contact in the step that produced the table
    (Coulomb slip at force time; the dashpot work is added by :func:`dashpot_work` once
    the full-step velocities are known). image (M,) Lees-Edwards image index of j, or None.
    released : (i, j, energy) of contacts that ended in this step: the tangential spring
    energy they still held, dissipated at separation (None for frictionless scenes).
    Torques use the lever arms R - overlap/2 (:func:`refdem.contact.lever_arms`).
    """

    i: np.ndarray
    j: np.ndarray
    overlap: np.ndarray
    normal: np.ndarray
    separation: np.ndarray
    force_n: np.ndarray
    force_t: np.ndarray
    spring_t: np.ndarray
    sliding: np.ndarray
    loss: np.ndarray
    released: tuple = None
    image: np.ndarray = None

    def __len__(self):
        return len(self.i)

    def force_vectors(self):
        """Force on j (M, 2): F_n n + F_t t."""
        n = self.normal
        return np.column_stack([self.force_n * n[:, 0] - self.force_t * n[:, 1],
                                self.force_n * n[:, 1] + self.force_t * n[:, 0]])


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


def pair_cache(pair_i, pair_j, radius, mass, glued, law, old: PairCache | None = None, n=None) -> PairCache:
    """Constants of the candidate pairs; tangential springs carried over from ``old`` by (i, j) key.

    A glued (wall) particle moves rigidly, so it counts as infinitely heavy in m_eff.
    """
    from .neighbours import pair_key

    m_i = np.where(glued[pair_i], np.inf, mass[pair_i])
    m_j = np.where(glued[pair_j], np.inf, mass[pair_j])
    with np.errstate(invalid="ignore"):
        m_eff = np.where(np.isinf(m_i), m_j, np.where(np.isinf(m_j), m_i, m_i * m_j / (m_i + m_j)))
    eta_n, eta_t = law.damping(m_eff)
    spring = np.zeros(len(pair_i))
    if old is not None and law.frictional and np.any(old.spring):
        n = len(radius) if n is None else n
        carried = np.nonzero(old.spring)[0]
        old_key = pair_key(old.pair_i[carried], old.pair_j[carried], n)
        new_key = pair_key(pair_i, pair_j, n)
        where = np.searchsorted(new_key, old_key)
        where = np.minimum(where, len(new_key) - 1)
        found = new_key[where] == old_key
        # a pair in contact is always within the skin, so every carried spring is found
        spring[where[found]] = old.spring[carried[found]]
    return PairCache(pair_i, pair_j, radius[pair_i] + radius[pair_j], np.broadcast_to(eta_n, len(pair_i)),
                     np.broadcast_to(eta_t, len(pair_i)), spring)


def evaluate_contacts(box, position, velocity, omega, radius, cache: PairCache, law, dt, time,
                      dashpot_velocity=None, dashpot_omega=None):
    """One force evaluation over the candidate pairs: the contact table, springs updated in ``cache``.

    ``velocity``, ``omega`` : half-step velocities; they increment the tangential springs
    (midpoint rule for the slip displacement). ``dashpot_velocity``, ``dashpot_omega`` :
    the velocities the dashpots see (default: the same half-step ones; refdem's default
    scheme passes a predicted full-step velocity, see :mod:`refdem.integrate`).
    ``omega`` is None for frictionless scenes (no tangential work at all).
    """
    pi, pj = cache.pair_i, cache.pair_j
    sep, image = box.displacement(position[pi], position[pj], time)
    dist_sq = sep[:, 0] * sep[:, 0] + sep[:, 1] * sep[:, 1]
    reach = cache.reach
    touching = np.nonzero(dist_sq < reach * reach)[0]
    ci, cj = pi[touching], pj[touching]
    sep = sep[touching]
    distance = np.sqrt(dist_sq[touching])
    overlap = reach[touching] - distance
    normal, tangent = contact_frame(sep, distance)
    frictional = omega is not None
    arm_i, arm_j = lever_arms(radius[ci], radius[cj], overlap) if frictional else (None, None)
    jump = None if image is None else image[touching] * (box.shear_rate * box.size[1])

    def relative(v, w):
        dv = v[cj] - v[ci]
        if jump is not None:
            dv[:, 0] -= jump
        return relative_velocities(normal, tangent, dv, w[ci] if frictional else None,
                                   w[cj] if frictional else None, arm_i, arm_j)

    v_n, v_t = relative(velocity, omega)
    if dashpot_velocity is None:
        vd_n, vd_t = v_n, v_t
    else:
        vd_n, vd_t = relative(dashpot_velocity, dashpot_omega)
    eta_n = cache.eta_n[touching]
    force_n = normal_force(overlap, vd_n, law.kn, eta_n, law.clip_tension)
    loss = np.zeros(len(touching))
    if frictional:
        spring_old = cache.spring[touching]
        spring_trial = spring_old + v_t * dt
        eta_t = cache.eta_t[touching]
        force_t, spring_t, sliding = tangential_force(spring_trial, vd_t, force_n, law.kt, eta_t, law.friction)
        # slip work of a Coulomb reset with the step-averaged spring force,
        # (1/2) kt (xi_old + xi_new) (xi_trial - xi_new): zero while sticking
        loss += 0.5 * law.kt * (spring_old + spring_t) * (spring_trial - spring_t)
        # a contact that ended takes its spring energy with it: that energy is dissipated
        ended = cache.spring.copy()
        ended[touching] = 0.0
        gone = np.nonzero(ended)[0]
        released = (pi[gone], pj[gone], 0.5 * law.kt * ended[gone] ** 2)
        cache.spring[:] = 0.0
        cache.spring[touching] = spring_t
    else:
        force_t = spring_t = np.zeros(len(touching))
        sliding = np.zeros(len(touching), dtype=bool)
        released = None
    return ContactTable(ci, cj, overlap, normal, sep, force_n, force_t, spring_t, sliding, loss, released,
                        None if image is None else image[touching])


def dashpot_work(table: ContactTable, box, velocity, omega, radius, law, dt):
    r"""Energy taken by the dashpots in the step (M,), from the full-step velocities.

    In velocity Verlet the force :math:`\mathbf{F}_{n+1}` does exactly the work
    :math:`\mathbf{F}_{n+1}\cdot\mathbf{v}_{n+1}\,\Delta t` (its two half kicks), so the
    dashpot loss of a contact is :math:`-(F^d_n v_n + F^d_t v_t)\Delta t` with the damping
    parts :math:`F^d_n = F_n - k_n\delta`, :math:`F^d_t = F_t + k_t\xi` and the relative
    velocities at :math:`t_{n+1}`.
    """
    ci, cj = table.i, table.j
    dv = velocity[cj] - velocity[ci]
    if table.image is not None:
        dv[:, 0] -= table.image * (box.shear_rate * box.size[1])
    frictional = omega is not None
    arm_i, arm_j = lever_arms(radius[ci], radius[cj], table.overlap) if frictional else (None, None)
    normal = table.normal
    tangent = np.column_stack([-normal[:, 1], normal[:, 0]])
    v_n, v_t = relative_velocities(normal, tangent, dv, omega[ci] if frictional else None,
                                   omega[cj] if frictional else None, arm_i, arm_j)
    work = (table.force_n - law.kn * table.overlap) * v_n
    if frictional:
        work += (table.force_t + law.kt * table.spring_t) * v_t
    return -work * dt


def particle_sums(table: ContactTable, radius, n, frictional=True):
    """Per-particle force (n, 2) and torque (n,) (None if frictionless) from a contact table.

    Sums run over the table in its (i, j) order: first the contacts where the particle is
    i, then those where it is j.
    """
    index = np.concatenate([table.i, table.j])
    f = table.force_vectors()
    force = np.empty((n, 2))
    force[:, 0] = np.bincount(index, np.concatenate([-f[:, 0], f[:, 0]]), minlength=n)
    force[:, 1] = np.bincount(index, np.concatenate([-f[:, 1], f[:, 1]]), minlength=n)
    if frictional:
        arm_i, arm_j = lever_arms(radius[table.i], radius[table.j], table.overlap)
        torque = np.bincount(index, np.concatenate([-table.force_t * arm_i, -table.force_t * arm_j]), minlength=n)
    else:
        torque = None
    return force, torque


def particle_dissipation(table: ContactTable, n):
    """Energy dissipated per particle (n,) in the step: half of each contact's loss to each
    partner, and half of the spring energy of each contact that ended."""
    index = np.concatenate([table.i, table.j])
    half_loss = 0.5 * table.loss
    if table.released is not None and len(table.released[0]):
        end_i, end_j, energy = table.released
        index = np.concatenate([index, end_i, end_j])
        half_loss = np.concatenate([half_loss, half_loss, 0.5 * energy, 0.5 * energy])
    else:
        half_loss = np.concatenate([half_loss, half_loss])
    return np.bincount(index, half_loss, minlength=n)
