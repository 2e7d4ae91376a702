"""Applying the contact law to a candidate-pair list: the contact table and per-particle sums.

The thin wrapper around :mod:`refdem.engine.contact`. Each contact is computed once, from i to j
with id_i < id_j, and the table is kept sorted by (id_i, id_j). Per-particle sums use
``np.bincount`` over the table in that order, so a particle's force is the same
sequence of floating-point additions whatever else is in the table (the basis of
serial == parallel bit for bit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernels
from .boundary import sheared_velocity_x
from .contact import _rows, law_normal_force, lever_arms, own_tangential_force, relative_velocities, tangential_force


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
    R - overlap/2 (:func:`refdem.engine.contact.lever_arms`), None for frictionless scenes.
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
    events: "ContactEvents" = None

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
        return force_components(self)

    def force_vectors(self):
        """Force on j (M, 2)."""
        return np.column_stack(self.force_components())


#: fields of a ContactTable that belong to the step that produced it (not state: never
#: written to a restart or gathered)
TRANSIENT_FIELDS = ("released", "events")


def force_components(table):
    """x and y components of ``F_n n + F_t t`` (t = (-n_y, n_x)) for a table of contacts or events."""
    return kernels.contact_force(table.force_n, table.force_t, table.normal_x, table.normal_y)


@dataclass
class ContactEvents:
    r"""Sub-step corrections of the contacts that started or ended inside the last step
    (``[time] scheme = "resolved"``, docs/physics.md section 4).

    They act in the closing half kick of the step only. Rows: the contacts that started
    (in table order), those whose normal force changed sign inside the step (the cone's vertex,
    in table order: a tangential correction only), then those that ended (in candidate-list order); i, j (K,) rows with
    i < j; normal_x, normal_y (K,) the unit normal at the end of the step; force_n, force_t
    (K,) the correction :math:`\Delta F` on j along n and t; arm_i, arm_j (K,) lever arms
    (None without friction); v_n, v_t (K,) the half-step relative velocities (for the
    work of the correction); theta (K,) the fraction of the step at which the contact
    started or ended; image (K,) Lees-Edwards image of j or None; damping_n, damping_t
    (K,) the dashpot parts of the correction (the rest corrects the spring impulse).
    """

    i: np.ndarray
    j: np.ndarray
    normal_x: np.ndarray
    normal_y: np.ndarray
    force_n: np.ndarray
    force_t: np.ndarray
    arm_i: np.ndarray
    arm_j: np.ndarray
    v_n: np.ndarray
    v_t: np.ndarray
    theta: np.ndarray
    image: np.ndarray = None
    damping_n: np.ndarray = None
    damping_t: np.ndarray = None

    def __len__(self):
        return len(self.i)

    def force_components(self):
        return force_components(self)


@dataclass
class PairCache:
    r"""Per candidate pair constants, computed at each neighbour-list build.

    reach (M,) = R_i + R_j; eta_n (M,) normal dashpot coefficients; inv_mass (M,)
    :math:`1/m_\mathrm{eff}`; inv_mass_t (M,) :math:`1/m_t = 1/m_\mathrm{eff} + R_i^2/I_i + R_j^2/I_j`, the
    inverse mass of the contact point's slip (lever arms at zero overlap, solid disks
    :math:`I = mR^2/2`); spring (M,) tangential spring of the pair (0 where not in contact). The
    contact history of the last force evaluation: touching (M,) bool, and where touching, its
    overlap, force_n and force_t; ``contacts`` the candidate rows that were touching (sorted).
    Springs and history are carried between builds by the pair key.

    eta_t (M,), the tangential dashpot coefficients, is one multiplication from eta_n
    (:func:`~refdem.engine.kernels.tangential_dashpot_constant` with ``tangential_damping``, the
    law's :math:`\eta_t/\eta_n`): an array only on demand (the reference engine asks for it once
    per build; the compiled engine multiplies contact by contact, 22 bytes per particle less).
    """

    pair_i: np.ndarray
    pair_j: np.ndarray
    reach: np.ndarray
    eta_n: np.ndarray
    tangential_damping: float
    spring: np.ndarray
    inv_mass: np.ndarray = None
    touching: np.ndarray = None
    overlap: np.ndarray = None
    force_n: np.ndarray = None
    force_t: np.ndarray = None
    contacts: np.ndarray = None
    inv_mass_t: np.ndarray = None

    @property
    def eta_t(self):
        r""":math:`\eta_t` (M,), made on first use."""
        if getattr(self, "_eta_t", None) is None:
            self._eta_t = kernels.tangential_dashpot_constant(self.eta_n, self.tangential_damping)
        return self._eta_t

    def remember(self, touching, overlap, force_n, force_t):
        """Record the contacts of this evaluation (candidate rows ``touching``) as the history."""
        if self.contacts is not None:
            self.touching[self.contacts] = False
        self.touching[touching] = True
        self.overlap[touching] = overlap
        self.force_n[touching] = force_n
        self.force_t[touching] = force_t
        self.contacts = touching

    @property
    def reach_sq(self):
        """(R_i + R_j)^2, computed once per build (and again when disks grow)."""
        if getattr(self, "_reach_sq_of", None) is not self.reach:
            self._reach_sq, self._reach_sq_of = self.reach * self.reach, self.reach
        return self._reach_sq


def pair_cache(pair_i, pair_j, radius, mass, glued, law, history=None, ids=None) -> PairCache:
    """Constants of the candidate pairs (row indices ``pair_i < pair_j``, sorted by id pair).

    ``history`` : (id_i, id_j, values) of the contacts of the last force evaluation, keyed
    by the global ids of the pair (never by a slot in a list), so they survive rebuilds,
    restarts and migration between ranks; ``values`` (K, 4) holds the columns
    :data:`HISTORY_COLUMNS` (spring_t, overlap, force_n, force_t). ``ids`` : global id of
    each row (default: the row index, as in a serial run). A glued (wall) particle moves
    rigidly, so it counts as infinitely heavy in m_eff.
    """
    from .neighbours import pair_key

    m_i = np.where(glued[pair_i], np.inf, mass[pair_i])
    m_j = np.where(glued[pair_j], np.inf, mass[pair_j])
    with np.errstate(invalid="ignore"):
        m_eff = np.where(np.isinf(m_i), m_j, np.where(np.isinf(m_j), m_i, m_i * m_j / (m_i + m_j)))
    eta_n, _ = law.damping(m_eff)  # eta_t: PairCache.eta_t, from eta_n as the law makes it
    m = len(pair_i)
    cache = PairCache(pair_i, pair_j, radius[pair_i] + radius[pair_j], np.broadcast_to(eta_n, m),
                      float(law.tangential_damping), np.zeros(m),
                      1.0 / m_eff, np.zeros(m, dtype=bool), np.zeros(m), np.zeros(m), np.zeros(m))
    with np.errstate(divide="ignore"):
        # R^2 / I = 2 / m for a solid disk; 0 for a glued (wall) particle
        cache.inv_mass_t = 1.0 / m_eff + np.where(np.isinf(m_i), 0.0, 2.0 / m_i) + np.where(np.isinf(m_j), 0.0, 2.0 / m_j)
    if history is not None and len(history[0]) and m:
        id_i, id_j, values = (np.asarray(a) for a in history)
        row_ids = np.arange(len(radius), dtype=np.int64) if ids is None else np.asarray(ids, dtype=np.int64)
        n_ids = int(max(row_ids.max(initial=0), id_j.max(initial=0))) + 1
        new_key = pair_key(row_ids[pair_i], row_ids[pair_j], n_ids)
        old_key = pair_key(id_i, id_j, n_ids)
        where = np.minimum(np.searchsorted(new_key, old_key), len(new_key) - 1)
        found = new_key[where] == old_key
        # a pair in contact is always within the skin, so every contact of the history is found
        rows, values = where[found], values[found]
        order = np.argsort(rows, kind="stable")
        rows, values = rows[order], values[order]
        if law.frictional:
            cache.spring[rows] = values[:, 0]
        cache.remember(rows, values[:, 1], values[:, 2], values[:, 3])
    return cache


#: columns of the carried contact history (see :func:`pair_cache`)
HISTORY_COLUMNS = ("spring_t", "overlap", "force_n", "force_t")


def history_of(table) -> np.ndarray:
    """The history columns (M, 4) of a contact table (restart data, start from a packing)."""
    return np.column_stack([np.asarray(getattr(table, name), dtype=float) for name in HISTORY_COLUMNS])


def carried_history(cache: PairCache, ids, rows=None):
    """(id_i, id_j, values) of the contacts of the last evaluation (``rows``: a subset of
    ``cache.contacts``, default all), by global ids, for :func:`pair_cache`."""
    rows = cache.contacts if rows is None else rows
    values = np.column_stack([cache.spring[rows], cache.overlap[rows], cache.force_n[rows], cache.force_t[rows]])
    return ids[cache.pair_i[rows]], ids[cache.pair_j[rows]], values


def take(array, index):
    """``array[index]`` for the 1D arrays and the integer indices of the hot path, as ``ndarray.take``
    (the same values; about 30 % faster than indexing for 10^4 entries, and without the Python layers
    of ``np.take``)."""
    return array.take(index)


def take_rows(array, index):
    """``array[index]`` for the rows of an (N, k) array, as ``ndarray.take(index, axis=0)``: one gather of
    whole rows (the same values as gathering each column)."""
    return array.take(index, axis=0)


def evaluate_contacts(box, position, velocity, omega, radius, cache: PairCache, law, dt, time,
                      dashpot_velocity=None, dashpot_omega=None, resolved=False):
    """One force evaluation over the candidate pairs: the contact table, springs and history updated in ``cache``.

    ``velocity``, ``omega`` : half-step velocities; they increment the tangential springs
    (midpoint rule for the slip displacement). ``dashpot_velocity``, ``dashpot_omega`` :
    the velocities the dashpots see (default: the same half-step ones; refdem's default
    scheme passes a predicted full-step velocity, see :mod:`refdem.engine.integrate`).
    ``omega`` is None for frictionless scenes (no tangential work at all).
    ``resolved`` : the sub-step scheme (docs/physics.md section 4): the normal dashpot sees
    the predicted velocity corrected implicitly for the contact's own force change
    (:func:`refdem.engine.kernels.own_contact_velocity`), a contact's first spring increment covers
    only the part of the step after it started, and ``table.events`` holds the
    corrections of the contacts that started or ended inside the step
    (:func:`contact_events`). ``law`` : a law of :mod:`refdem.engine.laws` (its kernels give the
    elastic force, the dashpot coefficients and the tangential stiffness at each overlap).

    Vectors are handled as x and y component arrays; gathers use ``ndarray.take``, of whole rows for
    the (N, 2) positions and velocities (:func:`take_rows`: one gather of both components is
    about twice as fast as two gathers of strided columns).
    """
    pi, pj = cache.pair_i, cache.pair_j
    laws, parameters = law.kernels, law.parameters
    # the branch vectors x_j - x_i of all candidate pairs, as two contiguous component arrays
    all_d_x, all_d_y = (take_rows(position, pj) - take_rows(position, pi)).T.copy()
    all_image = box.minimum_image(all_d_x, all_d_y, time)
    dist_sq = kernels.squared_length(all_d_x, all_d_y)
    reach = cache.reach
    touching = np.nonzero(dist_sq < cache.reach_sq)[0]
    ci, cj = take(pi, touching), take(pj, touching)
    d_x, d_y = take(all_d_x, touching), take(all_d_y, touching)
    pair_reach = take(reach, touching)
    overlap, n_x, n_y = kernels.contact_geometry(d_x, d_y, np.sqrt(take(dist_sq, touching)), pair_reach)
    frictional = omega is not None
    radius_i, radius_j = (take(radius, ci), take(radius, cj)) if frictional else (None, None)
    arm_i, arm_j = lever_arms(radius_i, radius_j, overlap) if frictional else (None, None)
    image = None if all_image is None else take(all_image, touching)
    rel = RelativeMotion(box, ci, cj, n_x, n_y, image, arm_i, arm_j)

    # the half-step relative motion: it increments the springs and locates the sub-step events
    dv_x, dv_y = rel.differences(velocity) if (dashpot_velocity is None or frictional or resolved) else (None, None)
    w_i, w_j = rel.spins(omega)
    if dashpot_velocity is None:
        vd_n, vd_t = v_n, v_t = rel.of(dv_x, dv_y, w_i, w_j)
    else:
        vd_n, vd_t = rel(dashpot_velocity, dashpot_omega)
        v_n, v_t = rel.of(dv_x, dv_y, w_i, w_j) if (frictional or resolved) else (None, None)
    elastic = laws.elastic_force_n(overlap, parameters)
    pair_eta_n = take(cache.eta_n, touching)
    eta_n = laws.dashpot_n(overlap, pair_eta_n)
    pair_eta_t = take(cache.eta_t, touching) if frictional else None
    eta_t = laws.dashpot_t(overlap, pair_eta_t) if frictional else None
    started = start_fraction = vertex_events = None
    if resolved:
        was = take(cache.touching, touching)
        started = np.nonzero(~was)[0]
        previous_n = np.where(was, take(cache.force_n, touching), 0.0)
        half_dt_over_mass = 0.5 * dt * take(cache.inv_mass, touching)
        predicted_n = vd_n
        if frictional:
            # both own-contact implicit dashpots, their factors with one division (kernels.own_contact_inverses)
            half_dt_over_mass_t = 0.5 * dt * take(cache.inv_mass_t, touching)
            inverse_n, inverse_t = kernels.own_contact_inverses(half_dt_over_mass, eta_n, half_dt_over_mass_t, eta_t)
            vd_n = kernels.own_velocity(vd_n, elastic, previous_n, half_dt_over_mass, inverse_n)
        else:
            vd_n = kernels.own_contact_velocity(vd_n, elastic, previous_n, eta_n, half_dt_over_mass)
        if len(started):
            onset_dv_x, onset_dv_y = dv_x[started], dv_y[started]
            start_fraction = onset_fraction(d_x[started], d_y[started], onset_dv_x, onset_dv_y, overlap[started],
                                            pair_reach[started], dt)
            onset_v_n, onset_v_t = onset_velocities(d_x[started], d_y[started], onset_dv_x, onset_dv_y,
                                                    *(None if a is None else a[started]
                                                      for a in (w_i, w_j, radius_i, radius_j)), start_fraction, dt)
    force_n = law_normal_force(elastic, eta_n, vd_n, law.clip_tension)
    onset_limit = None
    if frictional and start_fraction is not None:
        # the Coulomb cap that decides a new contact's spring: its normal force with the velocity its
        # own force gives after the onset (kernels.onset_contact_velocity)
        onset_limit = kernels.coulomb_limit(law.friction, law_normal_force(
            elastic[started], eta_n[started], kernels.onset_contact_velocity(
                predicted_n[started], force_at_zero_overlap(law, onset_v_n, take(cache.eta_n, touching[started])),
                elastic[started], eta_n[started], half_dt_over_mass[started], start_fraction), law.clip_tension))
    loss = np.zeros(len(touching))
    ended = None
    if resolved and cache.contacts is not None:
        now = np.zeros(len(pi), dtype=bool)
        now[touching] = True
        ended = cache.contacts[~now[cache.contacts]]
    ended_spring = take(cache.spring, ended) if (ended is not None and frictional) else None
    if frictional:
        spring_old = take(cache.spring, touching)
        # the slip of the step: resolved, the midpoint rule's (kernels.midpoint_slip_velocity)
        slip = kernels.midpoint_slip_velocity(d_x, d_y, dv_x, dv_y, dt, pair_reach, w_i, w_j, radius_i,
                                              radius_j) if resolved else v_t
        increment = kernels.spring_increment(slip, dt)
        if start_fraction is not None:
            # a new contact's spring only sees the slip after the contact started
            increment[started] = kernels.after_onset(increment[started], start_fraction)
        kt = laws.stiffness_t(overlap, parameters)
        if resolved:
            onset_work = None
            if start_fraction is not None:
                # a new contact whose dashpot alone exceeds the cap starts sliding: its spring
                # starts on the cone (the velocities at the onset: onset_velocities)
                limit = kernels.coulomb_limit(law.friction, force_at_zero_overlap(
                    law, onset_v_n, take(cache.eta_n, touching[started])))
                start_spring = kernels.onset_spring(laws.dashpot_t(0.0, take(cache.eta_t, touching[started])),
                                                    onset_v_t, limit, kt if np.ndim(kt) == 0 else kt[started])
                spring_old[started] = start_spring
                onset_work = kernels.slip_work(kt if np.ndim(kt) == 0 else kt[started], 0.0, start_spring, 0.0)
            # stick-slip event: where F_n changed sign inside the step the contact slid onto the
            # cone's vertex there (kernels.spring_through_vertex)
            vertex = kernels.vertex_fraction(previous_n, force_n)
            previous_t = np.where(was, take(cache.force_t, touching), 0.0)
            # without an event (vertex = 1) the kernel gives the plain step's values (xi_old,
            # xi_old + v_t dt, 0): it runs on the rows of the few events only (the same values)
            spring_base, spring_trial, vertex_work = spring_old, spring_old + increment, np.zeros(len(touching))
            crossing = np.nonzero(vertex < 1.0)[0]
            if len(crossing):
                def at(value):
                    return _rows(value, crossing)

                base, trial, work = kernels.spring_through_vertex(
                    at(vertex), at(spring_old), at(increment), kernels.slip_after(at(vertex), at(slip), at(vd_t), dt),
                    at(eta_t), kernels.vertex_velocity(at(vertex), at(slip), at(vd_t), at(previous_t),
                                                       kernels.coulomb_limit(law.friction, at(previous_n)),
                                                       at(half_dt_over_mass_t)), at(kt))
                spring_base = spring_old.copy()
                spring_base[crossing], spring_trial[crossing], vertex_work[crossing] = base, trial, work
            if onset_work is not None:
                vertex_work[started] = onset_work
        else:
            spring_base, spring_trial, vertex_work = spring_old, spring_old + increment, 0.0
        if resolved:
            # the own-contact implicit tangential dashpot (kernels.own_trial_force); the rows of the
            # contacts that started are replaced below (their own force acted only after the onset)
            force_t, spring_t, sliding, stick_trial = own_tangential_force(
                spring_trial, kernels.own_free_slip(vd_t, previous_t, half_dt_over_mass_t), force_n, kt, eta_t,
                law.friction, half_dt_over_mass_t, inverse_t)
        else:
            force_t, spring_t, sliding = tangential_force(spring_trial, vd_t, force_n, kt, eta_t, law.friction)
        if onset_limit is not None:
            if spring_t is spring_trial:
                spring_t = spring_trial.copy()
            kt_started = kt if np.ndim(kt) == 0 else kt[started]
            eta_started = eta_t if np.ndim(eta_t) == 0 else eta_t[started]
            at_onset = capped_dashpot(onset_v_t, laws.dashpot_t(0.0, take(cache.eta_t, touching[started])),
                                      force_at_zero_overlap(law, onset_v_n, take(cache.eta_n, touching[started])),
                                      law.friction)
            force_t[started], spring_t[started], sliding[started], spring_trial[started] = \
                kernels.onset_tangential_force(
                    spring_trial[started], vd_t[started], at_onset, kernels.coulomb_limit(law.friction, force_n[started]),
                    onset_limit, eta_started, kt_started, 0.5 * dt * take(cache.inv_mass_t, touching[started]),
                    start_fraction, slip[started], 0.5 * dt, start_spring)
        # slip work of a Coulomb reset with the step-averaged spring force: zero while sticking
        loss += kernels.slip_work(kt, spring_base, spring_t, spring_trial)
        if resolved:
            loss += vertex_work
            # the impulse of a step that held the vertex, or in which a sticking contact met the
            # cone (it stuck at t_n and slides now): its correction (an event row, in table order)
            meets = sliding & was & (vertex >= 1.0)
            candidates = np.nonzero(meets)[0]
            if len(candidates):
                meets[candidates] = np.abs(take(cache.force_t, take(touching, candidates))) < kernels.coulomb_limit(
                    law.friction, previous_n[candidates])
            rows = np.nonzero((vertex < 1.0) | meets)[0]
            if len(rows):
                previous_t = take(cache.force_t, take(touching, rows))
                previous_limit = kernels.coulomb_limit(law.friction, previous_n[rows])
                theta_rows, delta_rows = np.empty(len(rows)), np.empty(len(rows))
                at_vertex = vertex[rows] < 1.0
                v, c = np.nonzero(at_vertex)[0], np.nonzero(~at_vertex)[0]
                weight_a, weight_b = kernels.vertex_weights(vertex[rows[v]], previous_t[v], previous_limit[v])
                theta_rows[v] = vertex[rows[v]]
                delta_rows[v] = kernels.vertex_correction(weight_a, weight_b, previous_t[v], force_t[rows[v]])
                if len(c):
                    at = rows[c]
                    trial = stick_trial[at]
                    limit = kernels.coulomb_limit(law.friction, force_n[at])
                    theta_rows[c] = kernels.cone_fraction(previous_t[c], trial, previous_limit[c], limit)
                    delta_rows[c] = kernels.cone_correction(theta_rows[c], previous_t[c], previous_limit[c], limit,
                                                            trial, force_t[at])
                vertex_events = (rows, theta_rows, delta_rows)
        # a contact that ended takes its spring energy with it: that energy is dissipated
        springs = cache.spring
        springs[touching] = 0.0
        gone = np.nonzero(springs)[0]
        # the spring energy at the contact's last overlap (the history)
        last_overlap = np.zeros(len(gone)) if cache.overlap is None else take(cache.overlap, gone)
        released = (take(pi, gone), take(pj, gone),
                    kernels.spring_energy(laws.stiffness_t(last_overlap, parameters), take(springs, gone)))
        springs[gone] = 0.0
        springs[touching] = spring_t
    else:
        force_t = spring_t = np.zeros(len(touching))
        sliding = np.zeros(len(touching), dtype=bool)
        released = None
    table = ContactTable(ci, cj, overlap, n_x, n_y, d_x, d_y, force_n, force_t, spring_t, sliding, loss, released,
                         image, arm_i, arm_j)
    if resolved:
        table.events = contact_events(table, rel, started, start_fraction, v_n, v_t,
                                      (onset_v_n, onset_v_t) if start_fraction is not None else None,
                                      pair_eta_n, pair_eta_t, box, cache, ended,
                                      ended_spring, all_d_x, all_d_y, dist_sq, all_image, velocity, omega, radius, law,
                                      dt, vertex_events)
    cache.remember(touching, overlap, force_n, force_t)
    return table


class RelativeMotion:
    """Normal and tangential relative velocities of a set of pairs (rows ci < cj, unit
    normals, Lees-Edwards images, lever arms), for any velocity field."""

    def __init__(self, box, ci, cj, n_x, n_y, image=None, arm_i=None, arm_j=None):
        self.box, self.ci, self.cj, self.n_x, self.n_y = box, ci, cj, n_x, n_y
        self.image, self.arm_i, self.arm_j = image, arm_i, arm_j

    def differences(self, v):
        """Components of v_j - v_i (the image of j moves with -k shear_rate Ly in x).

        The rows of ``v`` (N, 2) are gathered whole (one gather per partner, about twice as fast
        as gathering the two strided columns apart); the components are views of the (K, 2)
        difference."""
        dv = take_rows(v, self.cj) - take_rows(v, self.ci)
        dv_x, dv_y = dv[:, 0], dv[:, 1]
        if self.image is not None:
            dv_x = sheared_velocity_x(dv_x, self.image, self.box.shear_rate * self.box.size[1])
        return dv_x, dv_y

    def spins(self, w):
        """(w_i, w_j) of the pairs, or (None, None) when ``w`` is None (no rotation)."""
        return (None, None) if w is None else (take(w, self.ci), take(w, self.cj))

    def of(self, dv_x, dv_y, w_i, w_j):
        """(v_n, v_t) from the differences (:meth:`differences`) and spins (:meth:`spins`) of these pairs."""
        return relative_velocities(self.n_x, self.n_y, dv_x, dv_y, w_i, w_j, self.arm_i, self.arm_j)

    def __call__(self, v, w):
        """(v_n, v_t) of the pairs; v_t is None when ``w`` is None (no rotation)."""
        return self.of(*self.differences(v), *self.spins(w))

    def pick(self, rows):
        """The same for the subset ``rows`` of the pairs."""
        sub = (lambda a: None if a is None else a[rows])
        return RelativeMotion(self.box, self.ci[rows], self.cj[rows], self.n_x[rows], self.n_y[rows],
                              sub(self.image), sub(self.arm_i), sub(self.arm_j))


def onset_fraction(d_x, d_y, dv_x, dv_y, overlap, reach, dt):
    r"""Fraction :math:`\theta \in [0, 1]` of the step at which new contacts started.

    The branch vector at the start of the step is :math:`\mathbf{d}_n = \mathbf{d}_{n+1} -
    \Delta t\,(\mathbf{v}_j - \mathbf{v}_i)_{n+1/2}` (the drift; ``dv_x``, ``dv_y`` its
    half-step velocity differences), its gap
    :math:`g_n = |\mathbf{d}_n| - (R_i + R_j) > 0`, and the gap is taken linear in time
    across the step: :math:`\theta = g_n / (g_n + \delta_{n+1})`.
    """
    return event_fraction(kernels.onset_gap(d_x, d_y, dv_x, dv_y, dt, reach), overlap)


def onset_velocities(d_x, d_y, dv_x, dv_y, w_i, w_j, radius_i, radius_j, theta, dt):
    r"""(v_n, v_t) of contacts that started at :math:`\theta`, at their onset: the
    half-step relative velocity (``dv_x``, ``dv_y``, spins ``w_i``, ``w_j``; free flight before the
    onset) along the normal at the onset (:func:`refdem.engine.kernels.onset_normal`), the lever arms
    at zero overlap, :math:`a = R` (v_t None without rotation). The table's normal has turned by
    :math:`O((1-\theta)\Delta t)` since the onset: with it the onset slip, and so a spring that starts
    on the cone, would be off by as much (a first-order error)."""
    n_x, n_y = kernels.onset_normal(d_x, d_y, dv_x, dv_y, dt, theta)
    if w_i is None:
        return relative_velocities(n_x, n_y, dv_x, dv_y, None, None, None, None)
    arm_i, arm_j = lever_arms(radius_i, radius_j, 0.0)
    return relative_velocities(n_x, n_y, dv_x, dv_y, w_i, w_j, arm_i, arm_j)


def event_fraction(outside, inside):
    """theta = outside / (outside + inside), clipped to [0, 1] (:func:`refdem.engine.kernels.event_fraction`)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return kernels.event_fraction(outside, inside)


def contact_events(table, rel, started, start_fraction, v_n, v_t, onset, eta_n, eta_t, box, cache, ended, ended_spring,
                   all_d_x, all_d_y, dist_sq, all_image, velocity, omega, radius, law, dt,
                   vertex_events=None) -> ContactEvents:
    r"""The sub-step corrections of the contacts that started or ended inside the step.

    Velocity Verlet applies a force over a step as the trapezoid
    :math:`\tfrac{\Delta t}{2}(F_n + F_{n+1})` (its two half kicks). A contact that starts
    at :math:`t_n + \theta\Delta t` acts only over :math:`[\theta\Delta t, \Delta t]`,
    where its force goes from the pure dashpot value :math:`F_\theta` to :math:`F_{n+1}`:
    the closing half kick must carry :math:`(1-\theta)(F_\theta + F_{n+1})` instead of
    :math:`F_{n+1}`, a correction

    .. math:: \Delta F = (1 - \theta) F_\theta - \theta F_{n+1}.

    A contact that ends at :math:`\theta` acted over :math:`[0, \theta\Delta t]` only, but
    the opening half kick already applied its :math:`F_n` (kept in the pair history):

    .. math:: \Delta F = \theta (F_n + F_\theta) - F_n.

    :math:`F_\theta` is the force at zero overlap (the law's dashpot there), normal
    :math:`F^e_n(0) - \eta_n(0) v_n` (clipped like the normal force) and tangential
    :math:`-\eta_t(0) v_t` capped at :math:`\mu |F_{\theta,n}|`: at a start with the velocities at
    the onset (``onset``, :func:`onset_velocities`), at an end with the half-step relative
    velocity along the normal now (the velocity at the event to first order). The corrections
    act in the closing half kick only; :math:`F_{n+1}` stays the force of the next opening kick.
    ``eta_n``, ``eta_t`` : the pair constants of the contacts of the table; the event rows keep
    the half-step velocities along the table's normals (their dashpot work, :func:`event_work`).
    """
    laws, parameters, frictional = law.kernels, law.parameters, omega is not None
    parts = []
    # --- contacts that started: theta from the drift-reconstructed gap at t_n
    if len(started):
        sub, theta = rel.pick(started), start_fraction
        onset_v_n, onset_v_t = onset
        dashpot_n = force_at_zero_overlap(law, onset_v_n, eta_n[started])
        f_n = table.force_n[started]
        delta_n = kernels.started_correction(theta, dashpot_n, f_n)
        damping_n = kernels.started_correction(
            theta, dashpot_n, kernels.damping_part_n(f_n, laws.elastic_force_n(table.overlap[started], parameters)))
        if frictional:
            dashpot_t = capped_dashpot(onset_v_t, laws.dashpot_t(0.0, eta_t[started]), dashpot_n, law.friction)
            f_t = table.force_t[started]
            delta_t = kernels.started_correction(theta, dashpot_t, f_t)
            kt = laws.stiffness_t(table.overlap[started], parameters)
            damping_t = kernels.started_correction(theta, dashpot_t,
                                                   kernels.damping_part_t(f_t, kt, table.spring_t[started]))
        else:
            delta_t = damping_t = np.zeros(len(started))
        parts.append((table.i[started], table.j[started], sub.n_x, sub.n_y, delta_n, delta_t, sub.arm_i, sub.arm_j,
                      v_n[started], None if v_t is None else v_t[started], theta, sub.image, damping_n, damping_t))
    # --- contacts whose F_n changed sign inside the step (the cone's vertex), in table order
    if vertex_events is not None:
        rows, theta, delta_t = vertex_events
        sub, zeros = rel.pick(rows), np.zeros(len(rows))
        parts.append((table.i[rows], table.j[rows], sub.n_x, sub.n_y, zeros, delta_t, sub.arm_i, sub.arm_j, v_n[rows],
                      v_t[rows], theta, sub.image, zeros, delta_t))
    # --- contacts that ended: theta from the overlap at t_n (history) and the gap now
    if ended is not None and len(ended):
        e_i, e_j = take(cache.pair_i, ended), take(cache.pair_j, ended)
        d_x, d_y = take(all_d_x, ended), take(all_d_y, ended)
        distance, e_reach = np.sqrt(take(dist_sq, ended)), take(cache.reach, ended)
        overlap_now, n_x, n_y = kernels.contact_geometry(d_x, d_y, distance, e_reach)
        # lever arms at the (negative) overlap now, so that a_i + a_j = r: angular momentum stays exact
        arm_i, arm_j = lever_arms(take(radius, e_i), take(radius, e_j), overlap_now) if frictional else (None, None)
        image = None if all_image is None else take(all_image, ended)
        sub = RelativeMotion(box, e_i, e_j, n_x, n_y, image, arm_i, arm_j)
        e_vn, e_vt = sub(velocity, omega)
        before = take(cache.overlap, ended)
        theta = event_fraction(before, distance - e_reach)
        dashpot_n = force_at_zero_overlap(law, e_vn, take(cache.eta_n, ended))
        previous_n = take(cache.force_n, ended)
        delta_n = kernels.ended_correction(theta, dashpot_n, previous_n)
        damping_n = kernels.ended_correction(
            theta, dashpot_n, kernels.damping_part_n(previous_n, laws.elastic_force_n(before, parameters)))
        if frictional:
            pair_eta_t = take(cache.eta_t, ended)
            kt = laws.stiffness_t(before, parameters)
            kt_end, eta_t_end = laws.stiffness_t(0.0, parameters), laws.dashpot_t(0.0, pair_eta_t)
            # the spring at the end: the slip before it, through the cone's vertex if F_n changed sign
            increment = kernels.before_end(kernels.spring_increment(e_vt, dt), theta)
            vertex = kernels.vertex_fraction(previous_n, dashpot_n)
            _, spring_end, _ = kernels.spring_through_vertex(
                vertex, ended_spring, increment, kernels.after_onset(increment, vertex), laws.dashpot_t(before, pair_eta_t), e_vt, kt)
            # the force at the end: spring and dashpot, capped at mu |F_theta,n|
            at_end = kernels.capped_dashpot(kernels.trial_force_t(kt_end, spring_end, eta_t_end, e_vt),
                                            kernels.coulomb_limit(law.friction, dashpot_n))
            previous_t = take(cache.force_t, ended)
            weight_a, weight_b = kernels.vertex_weights(vertex, previous_t,
                                                        kernels.coulomb_limit(law.friction, previous_n))
            delta_t = kernels.ended_vertex_correction(theta, weight_a, weight_b, previous_t, at_end)
            damping_t = kernels.ended_vertex_correction(theta, weight_a, weight_b,
                                                        kernels.damping_part_t(previous_t, kt, ended_spring),
                                                        kernels.damping_part_t(at_end, kt_end, spring_end))
        else:
            delta_t = damping_t = np.zeros(len(ended))
        parts.append((e_i, e_j, n_x, n_y, delta_n, delta_t, arm_i, arm_j, e_vn, e_vt, theta, image, damping_n,
                      damping_t))
    if not parts:
        empty, maybe = np.zeros(0), (np.zeros(0) if frictional else None)
        return ContactEvents(np.zeros(0, np.int64), np.zeros(0, np.int64), empty, empty, empty, empty, maybe, maybe,
                             empty, maybe, empty, None if all_image is None else np.zeros(0), empty, empty)
    columns = [None if parts[0][k] is None else np.concatenate([p[k] for p in parts]) for k in range(14)]
    return ContactEvents(*columns)


def force_at_zero_overlap(law, v_n, eta_n):
    r"""Normal force :math:`F_\theta = F^e_n(0) - \eta_n(0) v_n` of a contact at its start or end
    (clipped like the normal force); ``eta_n`` the pair constants."""
    laws = law.kernels
    return law_normal_force(laws.elastic_force_n(0.0, law.parameters), laws.dashpot_n(0.0, eta_n), v_n,
                            law.clip_tension)


def capped_dashpot(v_t, eta_t, dashpot_n, friction):
    """Tangential dashpot force -eta_t v_t capped at friction |F_n| (a contact at zero overlap)."""
    return kernels.capped_dashpot(kernels.dashpot_force_t(eta_t, v_t), kernels.coulomb_limit(friction, dashpot_n))


def dashpot_work(table: ContactTable, box, velocity, omega, law, dt):
    r"""Energy taken by the dashpots in the step (M,), from the full-step velocities.

    In velocity Verlet the force :math:`\mathbf{F}_{n+1}` does exactly the work
    :math:`\mathbf{F}_{n+1}\cdot\mathbf{v}_{n+1}\,\Delta t` (its two half kicks), so the
    dashpot loss of a contact is :math:`-(F^d_n v_n + F^d_t v_t)\Delta t` with the damping
    parts :math:`F^d_n = F_n - F^e_n(\delta)`, :math:`F^d_t = F_t + k_t(\delta)\xi` and the
    relative velocities at :math:`t_{n+1}`.
    """
    rel = RelativeMotion(box, table.i, table.j, table.normal_x, table.normal_y, table.image, table.arm_i, table.arm_j)
    v_n, v_t = rel(velocity, omega)
    damping_n = kernels.damping_part_n(table.force_n, law.elastic_force_n(table.overlap))
    if omega is None:
        return kernels.dashpot_loss_n(damping_n, v_n, dt)
    damping_t = kernels.damping_part_t(table.force_t, law.stiffness_t(table.overlap), table.spring_t)
    return kernels.dashpot_loss(damping_n, v_n, damping_t, v_t, dt)


def event_work(events: ContactEvents, box, velocity, omega, dt):
    r"""Energy taken by the sub-step corrections in the closing half kick, as a table for
    :func:`particle_dissipation` (loss booked on i).

    A half kick of a force F changes the kinetic energy by exactly
    :math:`\tfrac{\Delta t}{2} F\cdot(v_\mathrm{before} + v_\mathrm{after})/2`; for the dashpot
    part :math:`\Delta F^d` of a correction this is
    :math:`\tfrac{\Delta t}{4}(\Delta F^d_n (v^{1/2}_n + v^{1}_n) + \Delta F^d_t (v^{1/2}_t + v^{1}_t))`,
    whose negative is booked as dissipated (the spring part is conservative).
    """
    rel = RelativeMotion(box, events.i, events.j, events.normal_x, events.normal_y, events.image, events.arm_i,
                         events.arm_j)
    v_n, v_t = rel(velocity, omega)
    work = kernels.correction_work(events.damping_n, events.v_n, v_n)
    if omega is not None:
        work = work + kernels.correction_work(events.damping_t, events.v_t, v_t)
    return EventLoss(events.i, kernels.correction_loss(work, dt))


@dataclass
class EventLoss:
    """Per-event loss, in the form :func:`particle_dissipation` reads (i, loss)."""

    i: np.ndarray
    loss: np.ndarray
    released: tuple = None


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
        torque = -(sum_by(i, kernels.moment(table.force_t, table.arm_i), n) +
                   sum_by(j, kernels.moment(table.force_t, table.arm_j), n))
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
