r"""Optional compiled (numba) force evaluation that reproduces the numpy reference bit for bit.

The numpy functions of :mod:`refdem.forces` are the reference and the readable default.
This module provides drop-in replacements with the same signatures and the same return
values, byte for byte:

==========================  ==============================================
``evaluate_contacts``       :func:`refdem.forces.evaluate_contacts`, both schemes
                            (``resolved=False``: plain; ``resolved=True``: the
                            sub-step scheme, with ``table.events``)
``particle_sums``           :func:`refdem.forces.particle_sums`
``dashpot_work``            :func:`refdem.forces.dashpot_work`
``particle_dissipation``    :func:`refdem.forces.particle_dissipation`
==========================  ==============================================

``refdem.Simulation(scene, engine="compiled")`` (or ``refdem run --engine compiled``)
uses them; ``FUNCTIONS`` maps the names to the functions. ``available()``
tells whether numba can be imported; without numba the module still imports, and calling
a compiled function raises an ImportError that says what to install.

**Why the bits are the same** (docs/compiled.md has the long version):

* every kernel is ``numba.njit(cache=True, fastmath=False, error_model="numpy")``, serial
  (no ``parallel=True``): IEEE double arithmetic, no reassociation, no FMA contraction
  (numba emits plain ``fmul``/``fadd`` without the ``contract`` flag, so LLVM never fuses
  them), divisions by zero give inf/nan as in numpy instead of raising;
* every value is the same expression, evaluated in the same order, as in the reference
  (``kn*overlap - eta_n*v_n``; ``dv_y*n_x - dv_x*n_y - (omega_i*arm_i + omega_j*arm_j)``;
  ``((0.5*kt)*(old + new))*(trial - new)``; ``-(capped + eta_t*v_t)/kt``; the minimum
  image of :meth:`refdem.boundary.Box.minimum_image` with the same ``rint``; the
  resolved scheme's ``(v + h*(kn*overlap - previous))/(1.0 + h*eta)``, ``kn*0.0 - eta*v``,
  ``(1.0 - theta)*F - theta*F``, numpy's ``maximum``/``clip``/``where`` semantics);
  numpy's elementwise operations are correctly rounded and so are LLVM's, so equal
  expressions give equal bits;
* ``np.bincount`` adds its weights one by one in index order, starting from 0.0 in every
  bin: the sums here do the same, one accumulator per ``bincount`` of the reference, and
  combine the accumulators afterwards exactly as the reference combines its bincounts
  (``sum_j - sum_i``; ``-(sum_i + sum_j)``; ``loss`` starts from ``np.zeros`` and has the
  slip work *added* to it, so a ``-0.0`` becomes ``+0.0`` as in the reference);
* the contacts come out in candidate-list order (the order of ``np.nonzero``), the events
  in the reference's order (started contacts in table order, then ended ones in the order
  of ``cache.contacts``), and the candidate-pair cache (springs; the contact history of
  ``PairCache.remember``: touching, overlap, force_n, force_t, contacts) is left exactly
  as the reference leaves it.

The kernels: one pass over the candidate pairs (:func:`_touching_pairs`: minimum image,
distance test, springs of contacts that ended), one pass over the touching pairs
(:func:`_contact_law`: the equations of :mod:`refdem.contact`, one small function per
equation, the own-contact dashpot and the onset of new contacts, the history), the
events (:func:`_contact_events`), all run by one call of a kernel made by
:func:`_make_evaluator` (one variant per frictional / Lees-Edwards combination); and one
pass each for the per-particle sums, the dashpot work and the dissipation. Each pass is a
plain loop: a per-pair input is one more array argument read at the candidate row ``k``,
a per-contact output one more array written at the contact row ``c`` (see
:func:`_contact_law`).

Not compiled: the neighbour list, the kicks and drift, the wrap, the sums and work of the
event table (``refdem.simulate`` uses the reference functions there; the compiled
``particle_sums`` and ``particle_dissipation`` give the same bytes on it), and everything
else outside the force pass.
"""

from __future__ import annotations

import math

import numpy as np

from .forces import ContactEvents, ContactTable

try:  # numba is optional: the module must import (and ``available()`` answer) without it
    import numba
except ImportError as _exc:  # pragma: no cover - exercised only without numba
    numba = None
    _NUMBA_ERROR = _exc
else:
    _NUMBA_ERROR = None

__all__ = ["available", "evaluate_contacts", "particle_sums", "dashpot_work", "particle_dissipation", "FUNCTIONS"]


def available() -> bool:
    """True if numba can be imported (the compiled functions can run)."""
    return numba is not None


def _require():
    if numba is None:
        raise ImportError("refdem.compiled needs numba, which is not installed (pip install numba, or "
                          "pip install -e '.[compiled]' if the extra is defined); the numpy functions of "
                          "refdem.forces compute the same results bit for bit") from _NUMBA_ERROR


def _kernel(function):
    """``numba.njit`` with the settings that keep IEEE semantics (and the function as is without numba)."""
    if numba is None:
        return function
    return numba.njit(cache=True, fastmath=False, error_model="numpy", boundscheck=False)(function)


# =============================================================================== equations
# Scalar functions, one per equation of refdem/boundary.py, refdem/contact.py and refdem/forces.py, each the
# same expression in the same order as the numpy reference. numba inlines them.

@_kernel
def _image_count(d, size):
    r"""``np.rint(d / size)``: the number of periods to remove from a separation.

    Where :math:`|d| < L/2` the exact quotient is below 1/2 in magnitude, so its rounded
    value is at most 1/2 and its rint is a zero with the sign of d (rint rounds half to
    even): that zero is returned without the division (the slowest instruction of pass 1;
    most separations are far smaller than L/2). Otherwise (and for NaN) the division.
    The same bits as ``np.rint(d / size)`` in every case.
    """
    if abs(d) < 0.5 * size:
        return math.copysign(0.0, d)
    return np.rint(d / size)


@_kernel
def _minimum_image(d_x, d_y, size_x, size_y, periodic_x, periodic_y, lees_edwards, offset):
    r"""``Box.minimum_image`` for one separation: (d_x, d_y, image_y).

    Lees-Edwards: :math:`k = \mathrm{rint}(d_y/L_y)`, :math:`d_y \mathrel{-}= k L_y`,
    :math:`d_x \mathrel{-}= k\,\Delta x(t)` (``offset`` = ``Box.image_offset(time)``),
    :math:`d_x \mathrel{-}= L_x\,\mathrm{rint}(d_x/L_x)`; otherwise each periodic axis
    :math:`d \mathrel{-}= L\,\mathrm{rint}(d/L)`. ``rint`` rounds half to even, as numpy's;
    ``rint(d / L)`` is :func:`_image_count`. The image index is 0.0 when not Lees-Edwards
    (then unused).
    """
    image_y = 0.0
    if lees_edwards:
        image_y = _image_count(d_y, size_y)
        d_y = d_y - image_y * size_y
        d_x = d_x - image_y * offset
        d_x = d_x - size_x * _image_count(d_x, size_x)
        return d_x, d_y, image_y
    if periodic_x:
        d_x = d_x - size_x * _image_count(d_x, size_x)
    if periodic_y:
        d_y = d_y - size_y * _image_count(d_y, size_y)
    return d_x, d_y, image_y


@_kernel
def _velocity_difference(v, p, q, lees_edwards, jump):
    r""":math:`\mathbf{v}_q - \mathbf{v}_p`; under Lees-Edwards the image of q moves with
    :math:`-k\dot\gamma L_y` along x (``jump`` = image * (shear_rate * L_y))."""
    dv_x = v[q, 0] - v[p, 0]
    if lees_edwards:
        dv_x = dv_x - jump
    dv_y = v[q, 1] - v[p, 1]
    return dv_x, dv_y


@_kernel
def _normal_velocity(n_x, n_y, dv_x, dv_y):
    r""":math:`v_n = (\mathbf{v}_j - \mathbf{v}_i)\cdot\mathbf{n}` (``contact.relative_velocities``)."""
    return dv_x * n_x + dv_y * n_y


@_kernel
def _slip_velocity(n_x, n_y, dv_x, dv_y, omega_i, omega_j, arm_i, arm_j):
    r""":math:`v_t = (\mathbf{v}_j - \mathbf{v}_i)\cdot\mathbf{t} - (\omega_i a_i + \omega_j a_j)`,
    :math:`\mathbf{t} = (-n_y, n_x)` (``contact.relative_velocities``)."""
    return dv_y * n_x - dv_x * n_y - (omega_i * arm_i + omega_j * arm_j)


@_kernel
def _normal_force(overlap, v_n, kn, eta_n, clip_tension):
    r""":math:`F_n = k_n\delta - \eta_n v_n`, optionally ``np.maximum(F_n, 0.0)`` (``contact.normal_force``).

    ``np.maximum(f, 0.0)`` is 0.0 for f <= 0 (also for -0.0) and keeps a NaN."""
    force_n = kn * overlap - eta_n * v_n
    if clip_tension and force_n <= 0.0:
        force_n = 0.0
    return force_n


@_kernel
def _tangential_force(spring_t, v_t, force_n, kt, eta_t, friction):
    r"""Cundall-Strack with the Coulomb cap (``contact.tangential_force``): (force_t, spring_t, sliding).

    Trial :math:`F_t^* = -k_t\xi - \eta_t v_t`; if :math:`|F_t^*| > \mu|F_n|`:
    :math:`F_t = \mathrm{copysign}(\mu|F_n|, F_t^*)`, :math:`\xi = -(F_t + \eta_t v_t)/k_t`.
    """
    trial = -kt * spring_t - eta_t * v_t
    limit = friction * abs(force_n)
    if abs(trial) > limit:
        capped = math.copysign(limit, trial)
        return capped, -(capped + eta_t * v_t) / kt, True
    return trial, spring_t, False


@_kernel
def _slip_work(half_kt, spring_old, spring_new, spring_trial):
    r"""Slip work of a Coulomb reset,
    :math:`\tfrac12 k_t(\xi_\mathrm{old} + \xi_\mathrm{new})(\xi^* - \xi_\mathrm{new})`, added to a
    loss that starts at 0.0 (the reference's ``loss = zeros; loss += ...``)."""
    return 0.0 + half_kt * (spring_old + spring_new) * (spring_trial - spring_new)


@_kernel
def _at_least_zero(x):
    """``np.maximum(x, 0.0)``: +0.0 for x <= 0 (also for -0.0), x otherwise (a NaN is kept)."""
    return 0.0 if x <= 0.0 else x


@_kernel
def _own_contact_velocity(v_predicted, overlap, previous_force_n, kn, eta_n, half_dt_over_mass):
    r"""``contact.own_contact_velocity``: :math:`(\tilde v + h(k_n\delta - F^\mathrm{old}_n))/(1 + h\eta_n)`."""
    return (v_predicted + half_dt_over_mass * (kn * overlap - previous_force_n)) / (1.0 + half_dt_over_mass * eta_n)


@_kernel
def _event_fraction(outside, inside):
    r"""``forces.event_fraction``: :math:`\theta = o/(o + i)` with o, i clipped at 0 (``np.maximum``),
    0 where the sum is not positive (``np.where``; also for NaN)."""
    outside = _at_least_zero(outside)
    inside = _at_least_zero(inside)
    total = outside + inside
    if total > 0.0:
        return outside / total
    return 0.0


@_kernel
def _onset_fraction(d_x, d_y, dv_x, dv_y, dt, reach, overlap):
    r"""``forces.onset_fraction`` of one contact: the branch vector at the start of the step
    :math:`\mathbf d - \Delta t\,\Delta\mathbf v`, its gap :math:`|\cdot| - (R_i + R_j)`, then
    :func:`_event_fraction` (gap, overlap)."""
    p_x = d_x - dt * dv_x
    p_y = d_y - dt * dv_y
    gap = np.sqrt(p_x * p_x + p_y * p_y) - reach
    return _event_fraction(gap, overlap)


@_kernel
def _capped_dashpot(v_t, eta_t, dashpot_n, friction):
    r"""``forces.capped_dashpot``: ``np.clip(-eta_t*v_t, -limit, limit)``, limit = friction*|F_n|.

    numpy's clip of floats is ``min(max(x, lo), hi)`` with ``max(a, b) = a if isnan(a) else
    (a if a > b else b)`` and ``min`` alike (``a < b``): the same comparisons here, so signed
    zeros and NaNs come out as numpy's."""
    trial = -eta_t * v_t
    limit = friction * abs(dashpot_n)
    low = -limit
    if not np.isnan(trial):
        trial = trial if trial > low else low
    if not np.isnan(trial):
        trial = trial if trial < limit else limit
    return trial


# =============================================================================== passes
# Indices into arrays are cast to unsigned integers (``_row``): numba then skips the
# negative-index wraparound it otherwise emits for every access with a signed index (a
# shift, an and and an add per access). The kernels index only with valid rows: candidate
# rows of the pair cache and particle rows of its pair lists (as the reference does).

@_kernel
def _row(index):
    """An array index as uint64 (no wraparound code for negative indices)."""
    return np.uint64(index)


@_kernel
def _touching_pairs(pair_i, pair_j, position, reach_sq, spring, half_kt, frictional,
                    size_x, size_y, periodic_x, periodic_y, lees_edwards, offset,
                    rows, sep_x, sep_y, image, gone, energy, now):
    r"""Pass 1, over the candidate pairs k: which pairs touch, and the springs of those that ended.

    :math:`\mathbf{d} = \mathbf{x}_j - \mathbf{x}_i` (minimum image), touching where
    :math:`d_x^2 + d_y^2 < (R_i + R_j)^2` (also written to ``now[k]``). For the touching
    pairs (in candidate order) it writes the row k, :math:`\mathbf{d}` and the image index
    to the first entries of the work arrays ``rows``, ``sep_x``, ``sep_y``, ``image`` (length
    M + 1 at least). In a frictional evaluation a pair that does not touch but still holds
    a spring has ended: its row and energy :math:`\tfrac12 k_t\xi^2` go to ``gone``,
    ``energy`` (the spring is zeroed by the evaluation kernel at the end, after the events have
    read it).

    Returns (number of touching pairs, number of ended springs).
    """
    m = len(pair_i)
    c = 0
    g = 0
    for k in range(m):
        p = _row(pair_i[k])
        q = _row(pair_j[k])
        d_x = position[q, 0] - position[p, 0]
        d_y = position[q, 1] - position[p, 1]
        d_x, d_y, image_y = _minimum_image(d_x, d_y, size_x, size_y, periodic_x, periodic_y, lees_edwards, offset)
        r_sq = d_x * d_x + d_y * d_y
        inside = r_sq < reach_sq[k]
        now[k] = inside
        # every candidate is written at the next free row, which advances only if the pair
        # touches (no data-dependent branch: a mispredicted one costs more than this)
        row = _row(c)
        rows[row] = k
        sep_x[row] = d_x
        sep_y[row] = d_y
        if lees_edwards:
            image[row] = image_y
        c += inside
        if frictional:
            # ended: not touching but still holding a spring (np.nonzero(springs) after
            # zeroing the touching ones; a NaN counts as nonzero). The same branchless scheme
            # (a branch on this rare case measured 15 % slower for the whole evaluation)
            xi = spring[k]
            slot = _row(g)
            gone[slot] = k
            energy[slot] = half_kt * (xi * xi)
            g += (xi != 0.0) > inside
    return c, g


@_kernel
def _contact_law(count, rows, sep_x_work, sep_y_work, image_work, pair_i, pair_j, radius, reach, eta_n_of, eta_t_of,
                 spring, velocity, omega, dashpot_velocity, dashpot_omega, frictional, lees_edwards,
                 jump_rate, kn, kt, friction, clip_tension, dt, resolved, remember, inv_mass, was_touching,
                 old_overlap, old_force_n, old_force_t, start_c, start_theta, start_v_n, start_v_t):
    r"""Pass 2, over the touching pairs c (candidate row k = rows[c]): the contact law.

    Per contact, in the order of :func:`refdem.forces.evaluate_contacts`:
    :math:`r = \sqrt{d_x^2 + d_y^2}` (the :math:`r^2` of pass 1, recomputed: the same
    bits), :math:`\delta = (R_i + R_j) - r`, :math:`\mathbf{n} = \mathbf{d}/r`, lever arms
    :math:`a = R - \tfrac12\delta` (frictional), the relative velocities of the half-step
    velocities (slip increments the spring) and of the dashpot velocities (if given; else
    the same), :math:`F_n` (:func:`_normal_force`), and with friction
    :math:`\xi^* = \xi_\mathrm{old} + v_t\Delta t`, :math:`F_t` and the Coulomb reset
    (:func:`_tangential_force`), the slip work (:func:`_slip_work`); the new spring is
    written to ``spring[k]`` in place.

    ``resolved`` (the sub-step scheme): the normal dashpot sees the own-contact implicit
    velocity (:func:`_own_contact_velocity`, with the previous :math:`F_n` of the history
    if the pair was touching, else 0); a contact that was not touching (``was_touching[k]``
    False) started inside the step: its onset fraction :math:`\theta`
    (:func:`_onset_fraction`) scales its first spring increment by :math:`1 - \theta`, and
    (c, theta, v_n, v_t) are written to the work arrays ``start_*`` for :func:`_contact_events`.

    ``remember``: the contact history of ``PairCache.remember`` is written at k
    (``was_touching[k] = True``, overlap, F_n, F_t), after it was read.

    Returns the columns of the contact table (the touching rows, separations and images
    copied out of the work arrays) and the number of contacts that started.

    Extending it: a per-pair input is another (M,) argument read as ``x[k]``; a per-contact
    output another (C,) array allocated below, written at ``c`` and added to the returned
    tuple; a per-ended-contact quantity belongs to pass 1 or to :func:`_contact_events`.
    """
    touching = np.empty(count, np.int64)
    ci = np.empty(count, pair_i.dtype)
    cj = np.empty(count, pair_j.dtype)
    sep_x = np.empty(count)
    sep_y = np.empty(count)
    image = np.empty(count if lees_edwards else 0)
    overlap = np.empty(count)
    normal_x = np.empty(count)
    normal_y = np.empty(count)
    force_n = np.empty(count)
    # with friction every entry is written below; without, the loss stays 0 (the other
    # tangential columns are empty: the wrapper gives the reference's zeros)
    loss = np.empty(count) if frictional else np.zeros(count)
    n_friction = count if frictional else 0
    force_t = np.empty(n_friction)
    spring_t = np.empty(n_friction)
    sliding = np.empty(n_friction, np.bool_)
    arm_i = np.empty(n_friction)
    arm_j = np.empty(n_friction)
    s = 0
    half_dt = 0.5 * dt
    for c in range(count):
        k = _row(rows[c])
        touching[c] = k
        p_row = pair_i[k]
        q_row = pair_j[k]
        ci[c] = p_row
        cj[c] = q_row
        p = _row(p_row)
        q = _row(q_row)
        # geometry: r, delta = (R_i + R_j) - r, n = d / r
        d_x = sep_x_work[c]
        d_y = sep_y_work[c]
        sep_x[c] = d_x
        sep_y[c] = d_y
        distance = np.sqrt(d_x * d_x + d_y * d_y)
        delta = reach[k] - distance
        n_x = d_x / distance
        n_y = d_y / distance
        overlap[c] = delta
        normal_x[c] = n_x
        normal_y[c] = n_y
        a_i = 0.0
        a_j = 0.0
        if frictional:
            half = 0.5 * delta
            a_i = radius[p] - half
            a_j = radius[q] - half
            arm_i[c] = a_i
            arm_j[c] = a_j
        jump = 0.0
        if lees_edwards:
            image_y = image_work[c]
            image[c] = image_y
            jump = image_y * jump_rate
        # relative velocities: half-step (spring increment, onset) and the dashpots' velocities
        dv_x, dv_y = _velocity_difference(velocity, p, q, lees_edwards, jump)
        v_n = _normal_velocity(n_x, n_y, dv_x, dv_y)
        v_t = 0.0
        if frictional:
            v_t = _slip_velocity(n_x, n_y, dv_x, dv_y, omega[p], omega[q], a_i, a_j)
        dd_x, dd_y = _velocity_difference(dashpot_velocity, p, q, lees_edwards, jump)
        vd_n = _normal_velocity(n_x, n_y, dd_x, dd_y)
        vd_t = 0.0
        if frictional:
            vd_t = _slip_velocity(n_x, n_y, dd_x, dd_y, dashpot_omega[p], dashpot_omega[q], a_i, a_j)
        eta_n = eta_n_of[k]
        started = False
        theta = 0.0
        if resolved:
            was = was_touching[k]
            previous_n = old_force_n[k] if was else 0.0
            vd_n = _own_contact_velocity(vd_n, delta, previous_n, kn, eta_n, half_dt * inv_mass[k])
            if not was:
                started = True
                theta = _onset_fraction(d_x, d_y, dv_x, dv_y, dt, reach[k], delta)
                slot = _row(s)
                start_c[slot] = c
                start_theta[slot] = theta
                start_v_n[slot] = v_n
                start_v_t[slot] = v_t
                s += 1
        # normal force
        f_n = _normal_force(delta, vd_n, kn, eta_n, clip_tension)
        force_n[c] = f_n
        f_t = 0.0
        if frictional:
            # spring increment with the half-step slip (of a new contact: the part of the step
            # after it started), Coulomb test with the dashpot slip
            spring_old = spring[k]
            increment = v_t * dt
            if started:
                increment = increment * (1.0 - theta)
            spring_trial = spring_old + increment
            f_t, xi, slides = _tangential_force(spring_trial, vd_t, f_n, kt, eta_t_of[k], friction)
            force_t[c] = f_t
            spring_t[c] = xi
            sliding[c] = slides
            loss[c] = _slip_work(0.5 * kt, spring_old, xi, spring_trial)
            spring[k] = xi
        if remember:
            was_touching[k] = True
            old_overlap[k] = delta
            old_force_n[k] = f_n
            old_force_t[k] = f_t
    return (touching, ci, cj, overlap, normal_x, normal_y, sep_x, sep_y, force_n, force_t, spring_t, sliding, loss,
            image, arm_i, arm_j, s)


@_kernel
def _contact_events(n_start, start_c, start_theta, start_v_n, start_v_t, touching, ci, cj, normal_x, normal_y,
                    overlap, force_n, force_t, spring_t, arm_i, arm_j, image, n_end, ended, pair_i, pair_j, position,
                    radius, reach, eta_n_of, eta_t_of, spring, old_overlap, old_force_n, old_force_t, velocity, omega,
                    frictional, size_x, size_y, periodic_x, periodic_y, lees_edwards, offset, jump_rate, kn, kt,
                    friction, clip_tension):
    r"""The rows of ``refdem.forces.contact_events``: the contacts that started (in table
    order: the rows ``start_c[:n_start]`` of pass 2), then those that ended (candidate rows
    ``ended[:n_end]``, in the order of the pair cache's ``contacts``).

    Started, with :math:`F_\theta` = ``normal_force(0.0, v_n)`` = :math:`k_n\cdot 0 - \eta_n v_n`
    (clipped like :math:`F_n`) and the capped tangential dashpot (:func:`_capped_dashpot`):
    :math:`\Delta F_n = (1-\theta)F_\theta - \theta F_n`, damping part
    :math:`(1-\theta)F_\theta - \theta(F_n - k_n\delta)`; tangential alike with
    :math:`F_t + k_t\xi`. Ended: the separation now (minimum image again: the same bits as
    pass 1), :math:`r`, :math:`\mathbf n = \mathbf d/r`, lever arms
    :math:`R - \tfrac12((R_i + R_j) - r)`, the half-step :math:`v_n, v_t`,
    :math:`\theta` = :func:`_event_fraction` (old overlap, :math:`r - (R_i + R_j)`),
    :math:`\Delta F = \theta(F_\mathrm{old} + F_\theta) - F_\mathrm{old}` and the damping parts
    with :math:`F_{n,\mathrm{old}} - k_n\delta_\mathrm{old}`, :math:`F_{t,\mathrm{old}} + k_t\xi_\mathrm{old}`
    (the history and the springs as the evaluation found them).

    Returns (index, real): the rows i, j (2, K) and the other columns of ContactEvents
    (12, K) in the order of :data:`_EVENT_COLUMNS` (arm_i, arm_j, v_t unused without
    friction, image without Lees-Edwards; force_t and damping_t 0 without friction).
    """
    rows = n_start + n_end
    # one block per dtype (rows i, j; 12 real columns): two arrays to return instead of 14
    ev_index = np.empty((2, rows), pair_i.dtype)
    ev_real = np.zeros((12, rows))
    ev_i, ev_j = ev_index[0], ev_index[1]
    ev_n_x, ev_n_y, ev_force_n, ev_force_t = ev_real[0], ev_real[1], ev_real[2], ev_real[3]
    ev_arm_i, ev_arm_j, ev_v_n, ev_v_t = ev_real[4], ev_real[5], ev_real[6], ev_real[7]
    ev_theta, ev_image, ev_damping_n, ev_damping_t = ev_real[8], ev_real[9], ev_real[10], ev_real[11]
    for s in range(n_start):
        c = _row(start_c[s])
        k = _row(touching[c])
        theta = start_theta[s]
        v_n = start_v_n[s]
        ev_i[s] = ci[c]
        ev_j[s] = cj[c]
        ev_n_x[s] = normal_x[c]
        ev_n_y[s] = normal_y[c]
        dashpot_n = _normal_force(0.0, v_n, kn, eta_n_of[k], clip_tension)
        f_n = force_n[c]
        rest = 1.0 - theta
        ev_force_n[s] = rest * dashpot_n - theta * f_n
        ev_damping_n[s] = rest * dashpot_n - theta * (f_n - kn * overlap[c])
        ev_v_n[s] = v_n
        ev_theta[s] = theta
        if lees_edwards:
            ev_image[s] = image[c]
        if frictional:
            v_t = start_v_t[s]
            dashpot_t = _capped_dashpot(v_t, eta_t_of[k], dashpot_n, friction)
            f_t = force_t[c]
            ev_force_t[s] = rest * dashpot_t - theta * f_t
            ev_damping_t[s] = rest * dashpot_t - theta * (f_t + kt * spring_t[c])
            ev_arm_i[s] = arm_i[c]
            ev_arm_j[s] = arm_j[c]
            ev_v_t[s] = v_t
    for e in range(n_end):
        r = n_start + e
        k = _row(ended[e])
        p_row = pair_i[k]
        q_row = pair_j[k]
        ev_i[r] = p_row
        ev_j[r] = q_row
        p = _row(p_row)
        q = _row(q_row)
        d_x = position[q, 0] - position[p, 0]
        d_y = position[q, 1] - position[p, 1]
        d_x, d_y, image_y = _minimum_image(d_x, d_y, size_x, size_y, periodic_x, periodic_y, lees_edwards, offset)
        distance = np.sqrt(d_x * d_x + d_y * d_y)
        n_x = d_x / distance
        n_y = d_y / distance
        ev_n_x[r] = n_x
        ev_n_y[r] = n_y
        a_i = 0.0
        a_j = 0.0
        if frictional:
            # lever arms at the (negative) overlap now: a_i + a_j = r
            half = 0.5 * (reach[k] - distance)
            a_i = radius[p] - half
            a_j = radius[q] - half
            ev_arm_i[r] = a_i
            ev_arm_j[r] = a_j
        jump = image_y * jump_rate if lees_edwards else 0.0
        if lees_edwards:
            ev_image[r] = image_y
        dv_x, dv_y = _velocity_difference(velocity, p, q, lees_edwards, jump)
        v_n = _normal_velocity(n_x, n_y, dv_x, dv_y)
        ev_v_n[r] = v_n
        before = old_overlap[k]
        theta = _event_fraction(before, distance - reach[k])
        ev_theta[r] = theta
        dashpot_n = _normal_force(0.0, v_n, kn, eta_n_of[k], clip_tension)
        previous_n = old_force_n[k]
        ev_force_n[r] = theta * (previous_n + dashpot_n) - previous_n
        damping_n = previous_n - kn * before
        ev_damping_n[r] = theta * (damping_n + dashpot_n) - damping_n
        if frictional:
            v_t = _slip_velocity(n_x, n_y, dv_x, dv_y, omega[p], omega[q], a_i, a_j)
            ev_v_t[r] = v_t
            dashpot_t = _capped_dashpot(v_t, eta_t_of[k], dashpot_n, friction)
            previous_t = old_force_t[k]
            ev_force_t[r] = theta * (previous_t + dashpot_t) - previous_t
            damping_t = previous_t + kt * spring[k]
            ev_damping_t[r] = theta * (damping_t + dashpot_t) - damping_t
    return ev_index, ev_real


def _make_evaluator(frictional, lees_edwards):
    """The kernel of one force evaluation for one variant (frictional or not, Lees-Edwards or
    not): the two flags are closure constants, which numba types as literals; the passes
    called with them are compiled for those literal values, without the branches of the
    other variants (about 10 % faster than one kernel with run-time flags; the scheme flag
    ``resolved`` gains nothing measurable and stays a run-time argument: four variants to
    compile, not eight)."""

    def evaluate(pair_i, pair_j, position, reach_sq, reach, eta_n_of, eta_t_of, spring, radius, velocity, omega,
                 dashpot_velocity, dashpot_omega, size_x, size_y, periodic_x, periodic_y, offset, jump_rate, kn, kt,
                 friction, clip_tension, dt, resolved, remember, inv_mass, was_touching, old_overlap, old_force_n,
                 old_force_t, contacts, has_contacts, work_rows, work_real, now):
        """One force evaluation in one call (one dispatch from Python): pass 1 (candidates), pass 2
        (touching pairs), the contact history (``PairCache.remember``: ``was_touching`` set
        False at the old ``contacts`` that no longer touch, True at the new ones), the events of
        the resolved scheme, and the springs of the contacts that ended set to 0.

        ``work_rows`` (3, >= M + 1) int64, ``work_real`` (7, >= M + 1) float64 and ``now``
        (>= M,) bool are work arrays, reused between calls (their content does not matter).

        Returns the columns of the contact table, the (rows i, rows j, energy) of the released
        springs, and the event blocks of :func:`_contact_events` (empty unless ``resolved``)."""
        rows, gone, buffer_rows = work_rows[0], work_rows[1], work_rows[2]
        sep_x_work, sep_y_work, image_work, energy = work_real[0], work_real[1], work_real[2], work_real[3]
        start_theta, start_v_n, start_v_t = work_real[4], work_real[5], work_real[6]
        count, n_gone = _touching_pairs(pair_i, pair_j, position, reach_sq, spring, 0.5 * kt, frictional, size_x,
                                        size_y, periodic_x, periodic_y, lees_edwards, offset, rows, sep_x_work,
                                        sep_y_work, image_work, gone, energy, now)
        (touching, ci, cj, overlap, normal_x, normal_y, sep_x, sep_y, force_n, force_t, spring_t, sliding, loss, image,
         arm_i, arm_j, n_start) = _contact_law(
            count, rows, sep_x_work, sep_y_work, image_work, pair_i, pair_j, radius, reach, eta_n_of, eta_t_of, spring,
            velocity, omega, dashpot_velocity, dashpot_omega, frictional, lees_edwards, jump_rate, kn, kt,
            friction, clip_tension, dt, resolved, remember, inv_mass, was_touching, old_overlap, old_force_n,
            old_force_t, buffer_rows, start_theta, start_v_n, start_v_t)
        # the old contacts that are not touching now: ended (resolved: an event); PairCache.remember
        # sets touching[old] = False, then touching[new] = True (pass 2 did the second part already)
        ended = rows  # pass 1's rows are not needed any more
        n_end = 0
        if has_contacts:
            m = len(pair_i)
            for a in range(len(contacts)):
                if contacts[a] < 0 or contacts[a] >= m:
                    raise ValueError("the pair cache's contacts name a row outside its candidate pairs")
                k = _row(contacts[a])
                inside = now[k]
                if remember:
                    was_touching[k] = inside
                if resolved and not inside:
                    ended[_row(n_end)] = k
                    n_end += 1
        if not resolved:
            n_start = 0
            n_end = 0
        events = _contact_events(
            n_start, buffer_rows, start_theta, start_v_n, start_v_t, touching, ci, cj, normal_x, normal_y, overlap,
            force_n, force_t, spring_t, arm_i, arm_j, image, n_end, ended, pair_i, pair_j, position, radius, reach,
            eta_n_of, eta_t_of, spring, old_overlap, old_force_n, old_force_t, velocity, omega, frictional, size_x,
            size_y, periodic_x, periodic_y, lees_edwards, offset, jump_rate, kn, kt, friction, clip_tension)
        # a contact that ended takes its spring energy with it (zeroed only now: the events read it)
        released_i = np.empty(n_gone, pair_i.dtype)
        released_j = np.empty(n_gone, pair_j.dtype)
        released_energy = np.empty(n_gone)
        for g in range(n_gone):
            k = _row(gone[g])
            released_i[g] = pair_i[k]
            released_j[g] = pair_j[k]
            released_energy[g] = energy[g]
            spring[k] = 0.0
        return (touching, ci, cj, overlap, normal_x, normal_y, sep_x, sep_y, force_n, force_t, spring_t, sliding, loss,
                image, arm_i, arm_j, released_i, released_j, released_energy, events)

    # a name of its own per variant: numba names a compiled function (and its environment of
    # constants) and its cache file by the qualified name, and two variants under one name
    # loaded from the cache would share one environment
    evaluate.__name__ = evaluate.__qualname__ = "_".join((
        "_evaluate", "frictional" if frictional else "frictionless", "lees_edwards" if lees_edwards else "box"))
    return _kernel(evaluate)


class _Variants:
    """The kernels of a factory, one per combination of flags (made on first use)."""

    def __init__(self, make):
        self.make = make
        self.kernels = {}

    def __call__(self, *flags):
        kernel = self.kernels.get(flags)
        if kernel is None:
            kernel = self.kernels[flags] = self.make(*flags)
        return kernel


#: the force evaluation of a variant: ``_evaluator(frictional, lees_edwards)``
_evaluator = _Variants(_make_evaluator)


@_kernel
def _particle_sums(i, j, force_n, force_t, normal_x, normal_y, arm_i, arm_j, n, frictional, work):
    r"""Per-particle force and torque, one accumulator per ``np.bincount`` of the reference.

    :math:`F_x = F_n n_x - F_t n_y`, :math:`F_y = F_n n_y + F_t n_x` per contact; the force on
    a particle is (sum over the contacts where it is j) - (sum where it is i), each sum
    in table order from 0.0; the torque :math:`-(\sum_i F_t a_i + \sum_j F_t a_j)`. The sums
    over j (and the torque sum over i) are kept in the returned arrays, the others in the
    rows of the work array ``work`` (3, >= n), zeroed here.
    """
    force = np.zeros((n, 2))
    torque = np.zeros(n if frictional else 0)
    sum_i_x, sum_i_y, torque_j = work[0], work[1], work[2]
    for p in range(n):
        sum_i_x[p] = 0.0
        sum_i_y[p] = 0.0
        torque_j[p] = 0.0
    for c in range(len(i)):
        p_row = i[c]
        q_row = j[c]
        if p_row < 0 or q_row < 0 or p_row >= n or q_row >= n:
            raise ValueError("a contact names a particle outside 0 .. n-1")
        p = _row(p_row)
        q = _row(q_row)
        f_x = force_n[c] * normal_x[c] - force_t[c] * normal_y[c]
        f_y = force_n[c] * normal_y[c] + force_t[c] * normal_x[c]
        force[q, 0] += f_x
        sum_i_x[p] += f_x
        force[q, 1] += f_y
        sum_i_y[p] += f_y
        if frictional:
            torque[p] += force_t[c] * arm_i[c]
            torque_j[q] += force_t[c] * arm_j[c]
    for p in range(n):
        force[p, 0] = force[p, 0] - sum_i_x[p]
        force[p, 1] = force[p, 1] - sum_i_y[p]
    if frictional:
        for p in range(n):
            torque[p] = -(torque[p] + torque_j[p])
    return force, torque


@_kernel
def _dashpot_work(i, j, normal_x, normal_y, overlap, force_n, force_t, spring_t, arm_i, arm_j, image, velocity, omega,
                  frictional, lees_edwards, jump_rate, kn, kt, dt):
    r"""Dashpot work of the step per contact (``forces.dashpot_work``), full-step velocities:
    :math:`-((F_n - k_n\delta) v_n + (F_t + k_t\xi) v_t)\Delta t` (the tangential term with friction only)."""
    count = len(i)
    work = np.empty(count)
    for c in range(count):
        p = _row(i[c])
        q = _row(j[c])
        jump = image[c] * jump_rate if lees_edwards else 0.0
        dv_x, dv_y = _velocity_difference(velocity, p, q, lees_edwards, jump)
        v_n = _normal_velocity(normal_x[c], normal_y[c], dv_x, dv_y)
        if frictional:
            v_t = _slip_velocity(normal_x[c], normal_y[c], dv_x, dv_y, omega[p], omega[q], arm_i[c], arm_j[c])
            power = (force_n[c] - kn * overlap[c]) * v_n + (force_t[c] + kt * spring_t[c]) * v_t
            work[c] = -power * dt
        else:
            work[c] = -(force_n[c] - kn * overlap[c]) * v_n * dt
    return work


@_kernel
def _particle_dissipation(i, loss, end_i, energy, n, with_released, work):
    """Losses booked on particle i (``sum_by(i, loss)``), plus, as a separate sum added
    afterwards, the released spring energies (``sum_by(end_i, energy)``, in the work array
    ``work`` (>= n,), zeroed here)."""
    dissipated = np.zeros(n)
    for c in range(len(i)):
        p = i[c]
        if p < 0 or p >= n:
            raise ValueError("a contact names a particle outside 0 .. n-1")
        dissipated[_row(p)] += loss[c]
    if with_released:
        for p in range(n):
            work[p] = 0.0
        for g in range(len(end_i)):
            p = end_i[g]
            if p < 0 or p >= n:
                raise ValueError("a contact names a particle outside 0 .. n-1")
            work[_row(p)] += energy[g]
        for p in range(n):
            dissipated[p] = dissipated[p] + work[p]
    return dissipated


# =============================================================================== drop-in functions
_EMPTY = np.zeros(0)
_EMPTY_ROWS = np.zeros(0, np.int64)
_EMPTY_FLAGS = np.zeros(0, np.bool_)


def _box_arguments(box, time):
    """(size_x, size_y, periodic_x, periodic_y, lees_edwards, offset, jump_rate) of a Box, as
    ``Box.minimum_image`` and the relative velocities use them."""
    size_x, size_y = (float(v) for v in box.size)
    lees_edwards = bool(box.lees_edwards)
    offset = float(box.image_offset(time)) if lees_edwards else 0.0
    jump_rate = float(box.shear_rate * box.size[1])
    return size_x, size_y, bool(box.periodic[0]), bool(box.periodic[1]), lees_edwards, offset, jump_rate


class _Workspace:
    """Work arrays of the kernels, kept between calls (about 81 bytes per candidate pair and
    24 per particle), grown when a call needs more and given back when it needs far less
    (their content never matters: the kernels write before they read). Not results: every
    array a function returns is new. One per process; the kernels hold the GIL (no nogil),
    so two calls never use it at the same time."""

    def __init__(self):
        self.arrays = {}

    def get(self, name, rows, length, dtype):
        """A (rows, >= length) array of ``dtype`` (rows 0: a (>= length,) array)."""
        array = self.arrays.get(name)
        if array is None or array.shape[-1] < length or array.shape[-1] > 4 * length + 4096:
            grown = length + length // 4 + 16
            array = self.arrays[name] = np.empty((rows, grown) if rows else grown, dtype)
        return array


_WORK = _Workspace()


def evaluate_contacts(box, position, velocity, omega, radius, cache, law, dt, time, dashpot_velocity=None,
                      dashpot_omega=None, resolved=False):
    """Compiled :func:`refdem.forces.evaluate_contacts`, both schemes: the same ContactTable
    (with ``resolved``: the same ``events``), byte for byte, and the same in-place update of
    ``cache`` (springs, and the contact history of ``PairCache.remember``, written by the
    kernel; ``cache.contacts`` is set to the touching rows as ``remember`` does)."""
    _require()
    frictional = omega is not None
    has_dashpot = dashpot_velocity is not None
    if frictional and has_dashpot and dashpot_omega is None:
        raise TypeError("dashpot_omega is needed with dashpot_velocity in a frictional evaluation")
    history = getattr(cache, "touching", None) is not None
    if resolved and not (history and cache.inv_mass is not None):
        raise ValueError("the resolved scheme needs the contact history of the pair cache "
                         "(touching, overlap, force_n, force_t, inv_mass: refdem.forces.pair_cache)")
    size_x, size_y, periodic_x, periodic_y, lees_edwards, offset, jump_rate = _box_arguments(box, time)
    contacts = cache.contacts if history else None
    pair_i = cache.pair_i
    size = max(len(pair_i), 0 if contacts is None else len(contacts)) + 1
    if not has_dashpot:  # the dashpots see the half-step velocities: the same bits as the reference's v_n, v_t
        dashpot_velocity, dashpot_omega = velocity, omega
    (touching, ci, cj, overlap, normal_x, normal_y, sep_x, sep_y, force_n, force_t, spring_t, sliding, loss, image,
     arm_i, arm_j, released_i, released_j, energy, events) = _evaluator(frictional, lees_edwards)(
        pair_i, cache.pair_j, position, cache.reach_sq, cache.reach, cache.eta_n, cache.eta_t, cache.spring,
        radius, velocity, omega if frictional else _EMPTY, dashpot_velocity, dashpot_omega if frictional else _EMPTY,
        size_x, size_y, periodic_x, periodic_y, offset, jump_rate, float(law.kn), float(law.kt), float(law.friction),
        bool(law.clip_tension), float(dt), bool(resolved), history, cache.inv_mass if resolved else _EMPTY,
        cache.touching if history else _EMPTY_FLAGS, cache.overlap if history else _EMPTY,
        cache.force_n if history else _EMPTY, cache.force_t if history else _EMPTY,
        _EMPTY_ROWS if contacts is None else contacts, contacts is not None,
        _WORK.get("rows", 3, size, np.int64), _WORK.get("real", 7, size, np.float64),
        _WORK.get("now", 0, size, np.bool_))
    if frictional:
        released = (released_i, released_j, energy)
    else:
        arm_i = arm_j = released = None
        # the reference uses one array of zeros for both fields
        force_t = spring_t = np.zeros(len(touching))
        sliding = np.zeros(len(touching), dtype=bool)
    table = ContactTable(ci, cj, overlap, normal_x, normal_y, sep_x, sep_y, force_n, force_t, spring_t, sliding, loss,
                         released, image if lees_edwards else None, arm_i, arm_j)
    if resolved:
        table.events = _event_table(events, frictional, lees_edwards)
    if history:
        cache.contacts = touching  # the rest of PairCache.remember was done by the kernel
    else:
        remember = getattr(cache, "remember", None)
        if remember is not None:
            remember(touching, overlap, force_n, force_t)
    return table


#: the real columns of ContactEvents in the rows of the block :func:`_contact_events` returns
_EVENT_COLUMNS = ("normal_x", "normal_y", "force_n", "force_t", "arm_i", "arm_j", "v_n", "v_t", "theta", "image",
                  "damping_n", "damping_t")
#: columns that are None without friction / without Lees-Edwards
_EVENT_FRICTION = ("arm_i", "arm_j", "v_t")


def _event_table(events, frictional, lees_edwards):
    """The ContactEvents of the kernel's blocks (each column a row of a block: contiguous,
    the reference's dtype and bytes), with the reference's None fields and, when there are
    no events, its empty table (int64 rows, one shared empty array)."""
    index, real = events
    if index.shape[1] == 0:
        empty, maybe = np.zeros(0), (np.zeros(0) if frictional else None)
        return ContactEvents(np.zeros(0, np.int64), np.zeros(0, np.int64), empty, empty, empty, empty, maybe, maybe,
                             empty, maybe, empty, np.zeros(0) if lees_edwards else None, empty, empty)
    columns = dict(zip(_EVENT_COLUMNS, real))
    if not frictional:
        for name in _EVENT_FRICTION:
            columns[name] = None
    if not lees_edwards:
        columns["image"] = None
    return ContactEvents(index[0], index[1], **columns)


def particle_sums(table, radius, n, frictional=True):
    """Compiled :func:`refdem.forces.particle_sums`: force (n, 2) and torque (n,) or None, byte for byte."""
    _require()
    n = int(n)
    force, torque = _particle_sums(table.i, table.j, table.force_n, table.force_t, table.normal_x, table.normal_y,
                                   table.arm_i if frictional else _EMPTY, table.arm_j if frictional else _EMPTY,
                                   n, bool(frictional), _WORK.get("sums", 3, n, np.float64))
    return force, (torque if frictional else None)


def dashpot_work(table, box, velocity, omega, law, dt):
    """Compiled :func:`refdem.forces.dashpot_work`: the dashpot loss per contact (M,), byte for byte."""
    _require()
    frictional = omega is not None
    lees_edwards = table.image is not None
    return _dashpot_work(table.i, table.j, table.normal_x, table.normal_y, table.overlap, table.force_n,
                         table.force_t, table.spring_t, table.arm_i if frictional else _EMPTY,
                         table.arm_j if frictional else _EMPTY, table.image if lees_edwards else _EMPTY, velocity,
                         omega if frictional else _EMPTY, frictional, lees_edwards,
                         float(box.shear_rate * box.size[1]), float(law.kn), float(law.kt), float(dt))


def particle_dissipation(table, n):
    """Compiled :func:`refdem.forces.particle_dissipation`: energy dissipated per particle (n,), byte for byte."""
    _require()
    released = table.released
    with_released = released is not None and len(released[0]) > 0
    end_i, energy = (released[0], released[2]) if with_released else (table.i[:0], _EMPTY)
    n = int(n)
    return _particle_dissipation(table.i, table.loss, end_i, energy, n, with_released,
                                 _WORK.get("dissipation", 0, n, np.float64))


#: the compiled functions by the names refdem.simulate imports them under
FUNCTIONS = {"evaluate_contacts": evaluate_contacts, "particle_sums": particle_sums, "dashpot_work": dashpot_work,
             "particle_dissipation": particle_dissipation}
