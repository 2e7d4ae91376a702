r"""The equations of a force evaluation, each written once, for both engines.

Every function here is a small pure expression of scalars **or** arrays. The numpy
reference (:mod:`refdem.engine.forces`) calls them with arrays over contacts; the compiled loops
(:mod:`refdem.engine.compiled`) call the very same functions with scalars, inlined by numba. So
both engines evaluate the same operations in the same order and give the same bits (no
fast-math, no FMA: docs/compiled.md).

:func:`jitable` marks a function for ``numba.extending.register_jitable``; the compiled
engine registers the marked functions when it is imported (:func:`register_with_numba`),
so numba is neither needed nor imported by the reference engine. Only arithmetic and numpy ufuncs that numba
supports on scalars are used (``np.sqrt``, ``np.abs``, ``np.copysign``, ``np.rint``).
The three data-dependent choices, :func:`maximum`, :func:`minimum` and :func:`select`,
are ``np.maximum``, ``np.minimum`` and ``np.where`` on arrays; on scalars numba runs an
implementation with numpy's exact semantics for signed zeros and NaN
(``maximum(a, b) = a if isnan(a) or a > b else b``, ``minimum`` alike with ``<``).

The contact law itself (elastic force, dashpot coefficients, tangential stiffness, elastic
energy) is supplied by a law of :mod:`refdem.engine.laws`; the functions here combine what the law
returns (``elastic`` = elastic normal force, ``eta`` = the dashpot coefficient at this
overlap, ``kt`` = the tangential stiffness at this overlap). Notation and signs as in
:mod:`refdem.engine.contact`: forces on j, along :math:`+\mathbf n` and :math:`+\mathbf t`.
"""

from __future__ import annotations

import numpy as np

#: jit options of the scalar implementations (the kernels that inline them use the same)
JIT_OPTIONS = dict(fastmath=False, error_model="numpy")

#: functions marked by :func:`jitable` / :func:`jitable_as` before numba was loaded: (function, scalar or None)
_MARKED: list = []
#: True once :func:`register_with_numba` ran (later marks register at once)
_REGISTERED = False


def jitable(function):
    """Make ``function`` callable from compiled code (``register_jitable``); unchanged for Python.

    numba is imported only by the compiled engine: until then the function is only marked,
    and :func:`register_with_numba` registers every marked function."""
    _MARKED.append((function, None))
    if _REGISTERED:
        register_with_numba()
    return function


def jitable_as(scalar):
    """Like :func:`jitable`, but compiled code runs ``scalar`` (the same results on scalars as
    the decorated numpy function on arrays)."""
    def register(function):
        _MARKED.append((function, scalar))
        if _REGISTERED:
            register_with_numba()
        return function
    return register


def register_with_numba():
    """Register every marked function with numba (``register_jitable``, or an ``overload``
    that runs its scalar implementation); called by :mod:`refdem.engine.compiled` on import.
    Without numba: an ImportError."""
    global _REGISTERED
    from numba.extending import overload, register_jitable

    while _MARKED:
        function, scalar = _MARKED.pop(0)
        if scalar is None:
            register_jitable(**JIT_OPTIONS)(function)
        else:
            overload(function, strict=False, jit_options=JIT_OPTIONS)(lambda *args, _scalar=scalar: _scalar)
    _REGISTERED = True


# ----------------------------------------------------------------------------- choices
def _maximum_scalar(a, b):
    return a if (np.isnan(a) or a > b) else b


def _minimum_scalar(a, b):
    return a if (np.isnan(a) or a < b) else b


def _select_scalar(condition, a, b):
    return a if condition else b


@jitable_as(_maximum_scalar)
def maximum(a, b):
    """``np.maximum(a, b)`` (b where equal, so ``maximum(-0.0, 0.0)`` is +0.0; a NaN propagates)."""
    return np.maximum(a, b)


@jitable_as(_minimum_scalar)
def minimum(a, b):
    """``np.minimum(a, b)`` (b where equal; a NaN propagates)."""
    return np.minimum(a, b)


@jitable_as(_select_scalar)
def select(condition, a, b):
    """``np.where(condition, a, b)``."""
    return np.where(condition, a, b)


# ----------------------------------------------------------------------------- geometry
@jitable
def squared_length(d_x, d_y):
    """:math:`|\\mathbf d|^2 = d_x^2 + d_y^2`."""
    return d_x * d_x + d_y * d_y


@jitable
def contact_geometry(d_x, d_y, distance, reach):
    r"""Overlap :math:`\delta = (R_i + R_j) - r` and unit normal :math:`\mathbf n = \mathbf d / r` (a division)."""
    return reach - distance, d_x / distance, d_y / distance


@jitable
def lever_arm(radius, overlap):
    r"""Distance :math:`a = R - \delta/2` from a centre to the contact point."""
    return radius - 0.5 * overlap


# ----------------------------------------------------------------------------- pair constants
@jitable
def tangential_dashpot_constant(eta_n, ratio):
    r""":math:`\eta_t = (\eta_t/\eta_n)\,\eta_n`, the tangential dashpot constant of a pair from its normal one."""
    return ratio * eta_n


# ----------------------------------------------------------------------------- kinematics
@jitable
def normal_velocity(n_x, n_y, dv_x, dv_y):
    r""":math:`v_n = (\mathbf v_j - \mathbf v_i)\cdot\mathbf n`."""
    return dv_x * n_x + dv_y * n_y


@jitable
def slip_velocity(n_x, n_y, dv_x, dv_y, omega_i, omega_j, arm_i, arm_j):
    r""":math:`v_t = (\mathbf v_j - \mathbf v_i)\cdot\mathbf t - (\omega_i a_i + \omega_j a_j)`, :math:`\mathbf t = (-n_y, n_x)`."""
    return dv_y * n_x - dv_x * n_y - (omega_i * arm_i + omega_j * arm_j)


# ----------------------------------------------------------------------------- normal force
@jitable
def normal_force(elastic, eta, v_n):
    r""":math:`F_n = F^e_n(\delta) - \eta_n(\delta)\,v_n` (force on j along +n)."""
    return elastic - eta * v_n


@jitable
def without_tension(force_n):
    r"""``clip_tension``: :math:`\max(F_n, 0)`."""
    return maximum(force_n, 0.0)


@jitable
def own_contact_velocity(v_predicted, elastic, previous_force_n, eta, half_dt_over_mass):
    r"""Normal velocity of the resolved scheme's implicit own-contact dashpot (:mod:`refdem.engine.contact`):
    :math:`v = (\tilde v + h(F^e_n - F^\mathrm{old}_n))/(1 + h\eta_n)`, :math:`h = \Delta t/(2 m_\mathrm{eff})`."""
    return (v_predicted + half_dt_over_mass * (elastic - previous_force_n)) / (1.0 + half_dt_over_mass * eta)


@jitable
def onset_contact_velocity(v_predicted, at_onset, elastic, eta, half_dt_over_mass, theta):
    r"""The own-contact implicit normal velocity of a contact that started at :math:`\theta`: its force acts
    only over :math:`[\theta\Delta t, \Delta t]`, rising from :math:`F_\theta` (``at_onset``) to
    :math:`F_{n+1} = F^e_n - \eta_n v` (the closing kick with the onset correction), so
    :math:`v = (\tilde v + h'(F_\theta + F^e_n))/(1 + h'\eta_n)`, :math:`h' = (1-\theta)\Delta t/(2m_\mathrm{eff})`."""
    h = half_dt_over_mass * (1.0 - theta)
    return (v_predicted + h * (at_onset + elastic)) / (1.0 + h * eta)


@jitable
def damping_part_n(force_n, elastic):
    r"""Dashpot part of the normal force, :math:`F_n - F^e_n`."""
    return force_n - elastic


# ----------------------------------------------------------------------------- tangential force
@jitable
def spring_increment(v_t, dt):
    r"""Slip of the step, :math:`v_t\,\Delta t`."""
    return v_t * dt


@jitable
def after_onset(increment, theta):
    r"""The part :math:`(1 - \theta)` of a step's slip after a contact started at :math:`\theta`."""
    return increment * (1.0 - theta)


@jitable
def spring_force_t(kt, spring_t):
    r"""Spring force :math:`F^s_t = -k_t\xi`."""
    return -kt * spring_t


@jitable
def trial_force_t(kt, spring_t, eta_t, v_t):
    r"""Trial tangential force :math:`F_t^* = -k_t\xi - \eta_t v_t` (damping inside the Coulomb test)."""
    return spring_force_t(kt, spring_t) - eta_t * v_t


@jitable
def coulomb_limit(friction, force_n):
    r"""Coulomb limit :math:`\mu |F_n|`."""
    return friction * np.abs(force_n)


@jitable
def is_sliding(trial, limit):
    r""":math:`|F_t^*| > \mu|F_n|`."""
    return np.abs(trial) > limit


@jitable
def coulomb_capped_force(limit, trial):
    r"""Force of a sliding contact, :math:`F_t = \mu|F_n|\,\mathrm{sign}(F_t^*)`."""
    return np.copysign(limit, trial)


@jitable
def spring_after_slip(capped, eta_t, v_t, kt):
    r"""Spring reset so that the trial formula gives the capped force, :math:`\xi = -(F_t + \eta_t v_t)/k_t`."""
    return -(capped + eta_t * v_t) / kt


@jitable
def onset_tangential_force(spring_trial, v_predicted, at_onset, limit, onset_limit, eta_t, kt, half_dt_over_mass,
                           theta, slip, half_dt, spring_start):
    r"""Tangential force and spring of a contact in the step it started at :math:`\theta`.

    Its own force acted only over :math:`[\theta\Delta t, \Delta t]`, from :math:`F_\theta` (``at_onset``)
    to :math:`F_t`, so the slip velocity at the end of the step is
    :math:`v = \tilde v + h'(F_\theta + F_t)`, :math:`h' = (1-\theta)\Delta t/(2m_t)` with
    :math:`1/m_t = 1/m_\mathrm{eff} + a_i^2/I_i + a_j^2/I_j` (``half_dt_over_mass`` :math:`= \Delta t/2m_t`):
    implicit while sticking, :math:`F_t = -k_t\xi^* - \eta_t v`; with the capped force while sliding.
    The test and the reset use the cone of the onset-consistent normal force (``onset_limit``,
    :func:`onset_contact_velocity`); the force is capped at the table's :math:`\mu|F_n|` (``limit``),
    so :math:`|F_t| \le \mu|F_n|` holds.

    The spring's slip after the onset is the trapezoid of that part of the step,
    :math:`\xi^* = \xi_\theta + a(v_\theta + v)`, :math:`a = (1-\theta)\Delta t/2`, with the slip :math:`v_\theta` at the
    onset (``slip``, the midpoint slip of the free flight before it) and the implicit one at the end, not
    :math:`2a\,v_\theta` (``spring_trial`` :math:`= \xi_\theta + 2a\,v_\theta`): the own force changes the slip by
    :math:`O((1-\theta)\Delta t)` after the onset, a lasting spring error :math:`O((1-\theta)^2\Delta t^2)`
    otherwise. Sticking, both are solved together,
    :math:`v = (\tilde v + h'(F_\theta - k_t(\xi^*_0)))/(1 + h'(\eta_t + k_t a))`,
    :math:`\xi^*_0 = \xi_\theta + a v_\theta`, :math:`\xi^* = \xi^*_0 + a v`. Only for a contact that sticks at its
    onset (``spring_start`` :math:`\xi_\theta = 0`, :func:`onset_spring`); one that slides there (its spring starts on
    the cone) keeps the share :math:`2a\,v_\theta` (with the trapezoid the mixed cases of docs/accuracy.md section G
    came out 2-6 times less accurate). Returns (force, spring, sliding, trial spring :math:`\xi^*`)."""
    h = half_dt_over_mass * (1.0 - theta)
    a = select(spring_start == 0.0, half_dt * (1.0 - theta), 0.0)
    start = spring_trial - a * slip
    v_stick = (v_predicted + h * (at_onset + spring_force_t(kt, start))) / (1.0 + h * (eta_t + kt * a))
    spring_stick = start + a * v_stick
    trial = trial_force_t(kt, spring_stick, eta_t, v_stick)
    sliding = is_sliding(trial, onset_limit)
    capped = coulomb_capped_force(onset_limit, trial)
    v_slide = v_predicted + h * (at_onset + capped)
    spring = select(sliding, spring_after_slip(capped, eta_t, v_slide, kt), spring_stick)
    return capped_dashpot(select(sliding, capped, trial), limit), spring, sliding, spring_stick


@jitable
def own_contact_inverses(half_dt_over_mass_n, eta_n, half_dt_over_mass_t, eta_t):
    r"""The two factors :math:`1/(1 + h_n\eta_n)` and :math:`1/(1 + h_t\eta_t)` of the own-contact implicit
    dashpots of a frictional contact (:func:`own_velocity`) with one division,
    :math:`q = 1/((1 + h_n\eta_n)(1 + h_t\eta_t))`, :math:`(q(1 + h_t\eta_t), q(1 + h_n\eta_n))` (a division
    costs several multiplications in the loop's dependency chain)."""
    normal = 1.0 + half_dt_over_mass_n * eta_n
    tangential = 1.0 + half_dt_over_mass_t * eta_t
    q = 1.0 / (normal * tangential)
    return q * tangential, q * normal


@jitable
def own_velocity(v_predicted, elastic, previous_force, half_dt_over_mass, inverse):
    r""":func:`own_contact_velocity` with its factor :math:`1/(1 + h\eta)` given (``inverse``,
    :func:`own_contact_inverses`): :math:`(\tilde v + h(F^e - F^\mathrm{old}))\cdot\mathrm{inverse}`."""
    return (v_predicted + half_dt_over_mass * (elastic - previous_force)) * inverse


@jitable
def own_free_slip(v_predicted, previous_t, half_dt_over_mass):
    r"""The predicted slip velocity without the contact's own old tangential force,
    :math:`\tilde v^\circ = \tilde v - h_tF_{t,n}` (:func:`own_trial_force`)."""
    return v_predicted - half_dt_over_mass * previous_t


@jitable
def own_trial_force(kt, spring_trial, eta_t, v_free, inverse):
    r"""Trial force of a persistent contact with its own-contact implicit tangential dashpot (the tangential
    analogue of :func:`own_contact_velocity`).

    The predicted slip velocity :math:`\tilde v` holds the contact's own old force :math:`F_{t,n}`; the closing
    half kick replaces it by :math:`F_{t,n+1}`, so the slip at :math:`t_{n+1}` is
    :math:`v = \tilde v^\circ + h_tF_{t,n+1}`, :math:`\tilde v^\circ = \tilde v - h_tF_{t,n}` (``v_free``,
    :func:`own_free_slip`), :math:`h_t = \Delta t/(2m_t)`, :math:`1/m_t = 1/m_\mathrm{eff} + R_i^2/I_i + R_j^2/I_j`
    (``PairCache.inv_mass_t``, the lever arms at zero overlap as at the onset: a tangential force :math:`F` on j
    changes the slip at the rate :math:`F/m_t` through both translations and, by its torques, both spins).
    Sticking, :math:`F^* = -k_t\xi^* - \eta_t v` solved for :math:`F^*`:
    :math:`F^* = (-k_t\xi^* - \eta_t\tilde v^\circ)/(1 + h_t\eta_t)` (``inverse`` :math:`= 1/(1 + h_t\eta_t)`,
    :func:`own_contact_inverses`), the slip :math:`v = (\tilde v^\circ + h_t(-k_t\xi^*))/(1 + h_t\eta_t)`. For an
    isolated pair with a fixed normal the dashpot then sees exactly the slip velocity of :math:`t_{n+1}`."""
    return inverse * trial_force_t(kt, spring_trial, eta_t, v_free)


@jitable
def own_spring_after_slip(capped, eta_t, v_free, half_dt_over_mass, kt):
    r"""Spring reset of a persistent contact that slides (:func:`own_trial_force`): onto the cone with the slip
    velocity its capped force gives at :math:`t_{n+1}`, :math:`\xi = -(F_t + \eta_t v)/k_t`,
    :math:`v = \tilde v^\circ + h_tF_t`."""
    return spring_after_slip(capped, eta_t, v_free + half_dt_over_mass * capped, kt)


@jitable
def slip_work(kt, spring_old, spring_new, spring_trial):
    r"""Energy taken by a Coulomb reset, :math:`\tfrac12 k_t(\xi_\mathrm{old} + \xi_\mathrm{new})(\xi^* - \xi_\mathrm{new})`
    (the step-averaged spring force times the slip; 0 while sticking)."""
    return 0.5 * kt * (spring_old + spring_new) * (spring_trial - spring_new)


@jitable
def spring_energy(kt, spring_t):
    r"""Energy :math:`\tfrac12 k_t\xi^2` of a tangential spring."""
    return 0.5 * kt * (spring_t * spring_t)


@jitable
def damping_part_t(force_t, kt, spring_t):
    r"""Dashpot part of the tangential force, :math:`F_t + k_t\xi`."""
    return force_t + kt * spring_t


# ----------------------------------------------------------------------------- sub-step events
@jitable
def onset_gap(d_x, d_y, dv_x, dv_y, dt, reach):
    r"""Gap at the start of the step, :math:`|\mathbf d - \Delta t\,\Delta\mathbf v| - (R_i + R_j)`
    (the branch vector before the drift)."""
    p_x = d_x - dt * dv_x
    p_y = d_y - dt * dv_y
    return np.sqrt(p_x * p_x + p_y * p_y) - reach


@jitable
def onset_normal(d_x, d_y, dv_x, dv_y, dt, theta):
    r"""Unit normal at the onset :math:`t_n + \theta\Delta t` of a contact that started inside the step:
    the branch vector drifted back over the contact's part of the step,
    :math:`\mathbf p = \mathbf d - (1-\theta)\Delta t\,\Delta\mathbf v`, :math:`\mathbf n_\theta = \mathbf p/|\mathbf p|`
    (the normal of the table, at :math:`t_{n+1}`, has turned by :math:`O((1-\theta)\Delta t)` since)."""
    p_x, p_y = branch_before(d_x, d_y, dv_x, dv_y, (1.0 - theta) * dt)
    length = np.sqrt(squared_length(p_x, p_y))
    return p_x / length, p_y / length


@jitable
def branch_before(d_x, d_y, dv_x, dv_y, back):
    r"""Branch vector a time ``back`` before :math:`t_{n+1}` on the step's drift,
    :math:`\mathbf d - b\,\Delta\mathbf v_{n+1/2}` (the drift is linear in time)."""
    return d_x - back * dv_x, d_y - back * dv_y


@jitable
def midpoint_slip_velocity(d_x, d_y, dv_x, dv_y, dt, reach, omega_i, omega_j, radius_i, radius_j):
    r"""Slip velocity at the middle of the step, for the midpoint rule of the spring,
    :math:`\xi_{n+1} = \xi_n + \Delta t\,v_t(t_{n+1/2})`: the half-step velocities (the middle of the step in
    velocity Verlet) with the geometry there, the branch vector with half the drift undone,
    :math:`\mathbf p = \mathbf d - \tfrac{\Delta t}{2}\Delta\mathbf v` (:func:`branch_before`), its normal
    :math:`\mathbf p/|\mathbf p|` and lever arms :math:`R - \delta_{1/2}/2`, :math:`\delta_{1/2} = (R_i + R_j) - |\mathbf p|`.

    With the normal and the arms of :math:`t_{n+1}` the slip is off by
    :math:`O(v_n\Delta t)` (the normal turns and the arms shorten within the step): a spring error of
    :math:`O(\Delta t^2)` per step that accumulates over a sticking phase to first order."""
    p_x, p_y = branch_before(d_x, d_y, dv_x, dv_y, 0.5 * dt)
    overlap, n_x, n_y = contact_geometry(p_x, p_y, np.sqrt(squared_length(p_x, p_y)), reach)
    return slip_velocity(n_x, n_y, dv_x, dv_y, omega_i, omega_j, lever_arm(radius_i, overlap),
                         lever_arm(radius_j, overlap))


@jitable
def event_fraction(outside, inside):
    r"""Fraction of the step at an event, :math:`\theta = o/(o + i)` with o, i clipped at 0 (0 where
    :math:`o + i` is not positive): the gap taken linear in time across the step."""
    outside = maximum(outside, 0.0)
    inside = maximum(inside, 0.0)
    total = outside + inside
    positive = total > 0.0
    return select(positive, outside / select(positive, total, 1.0), 0.0)


@jitable
def vertex_fraction(previous_n, force_n):
    r"""Fraction :math:`\theta = F_n^\mathrm{old}/(F_n^\mathrm{old} - F_n)` of the step at which the normal
    force changes sign (linear in time across the step), the vertex of the Coulomb cone
    :math:`\mu|F_n| = 0`; 1 where it does not change sign (no event)."""
    crosses = previous_n * force_n < 0.0
    return select(crosses, previous_n / select(crosses, previous_n - force_n, 1.0), 1.0)


@jitable
def velocity_at(theta, v_half, v_end):
    r"""Slip velocity at the fraction :math:`\theta` of the step, linear through the value at the middle of
    the step (at 1/2, :func:`midpoint_slip_velocity`) and the full-step estimate (at 1):
    :math:`v_{1/2} + (2\theta - 1)(\tilde v - v_{1/2})`."""
    return v_half + (2.0 * theta - 1.0) * (v_end - v_half)


@jitable
def slip_after(theta, v_half, v_end, dt):
    r"""Slip of the part :math:`[\theta, 1]` of a step by the midpoint rule of that part,
    :math:`(1-\theta)\Delta t\,v_t(\tfrac{1+\theta}{2})` (:func:`velocity_at`). The share
    :math:`(1-\theta)v_t(\tfrac12)\Delta t` of the whole step's midpoint slip is off by
    :math:`\tfrac12\theta(1-\theta)\dot v_t\Delta t^2`: a spring error set at the event that then lasts
    (second order, with a coefficient that jumps with the event's place in the step)."""
    return (1.0 - theta) * dt * velocity_at(0.5 * (1.0 + theta), v_half, v_end)


@jitable
def spring_through_vertex(theta, spring_old, increment, after, eta_t, v_vertex, kt):
    r"""Stick-slip event at the cone's vertex: where :math:`F_n` changes sign at :math:`\theta < 1` the cap
    :math:`\mu|F_n|` is 0 there, so the contact slides and its spring is reset onto the vertex,
    :math:`\xi_v = -\eta_t v_t(\theta)/k_t` (zero force); the slip after it (``after``, :func:`slip_after`)
    increments it.

    Returns (spring the rest of the step starts from, trial spring at the end of the step, slip
    work of the reset at the vertex, :func:`slip_work`); without an event (:math:`\theta = 1`)
    (:math:`\xi_\mathrm{old}`, :math:`\xi_\mathrm{old} + v_t\Delta t`, 0)."""
    crosses = theta < 1.0
    vertex = spring_after_slip(0.0, eta_t, v_vertex, kt)
    base = select(crosses, vertex, spring_old)
    trial = select(crosses, vertex + after, spring_old + increment)
    work = select(crosses, slip_work(kt, spring_old, vertex, spring_old + theta * increment), 0.0)
    return base, trial, work


@jitable
def vertex_weights(theta_v, previous_t, previous_limit):
    r"""Weights (a, b) of the tangential force at the start and at the end of a piece of a step that holds the
    cone's vertex at :math:`\theta_v` (:func:`vertex_fraction`; the piece's impulse is
    :math:`\tfrac12(aF_a + bF_b)` times its length, (1, 1) without an event: the trapezoid).

    The force goes from :math:`F_a` (sticking, :math:`|F_a| = r\mu|F_n|`, ``previous_limit`` the cap there)
    until it meets the shrinking cone at :math:`\theta_1 = \theta_v(1 - r)`, down the cone to 0 at the
    vertex, then linearly to :math:`F_b`: :math:`a = \theta_v(2 - r)`, :math:`b = 1 - \theta_v`. With
    :math:`r = 1` (sliding) the force falls linearly to the vertex; for :math:`\mu \to \infty` it jumps there."""
    crosses = theta_v < 1.0
    ratio = cone_ratio(previous_t, previous_limit)
    return select(crosses, theta_v * (2.0 - ratio), 1.0), select(crosses, 1.0 - theta_v, 1.0)


@jitable
def cone_ratio(previous_t, previous_limit):
    r""":math:`r = \min(|F_{t,n}|/(\mu|F_n^\mathrm{old}|), 1)` (1 where the cap is 0): how far up the cone a
    contact was at the start of a step (1: sliding)."""
    positive = previous_limit > 0.0
    return select(positive, minimum(np.abs(previous_t) / select(positive, previous_limit, 1.0), 1.0), 1.0)


@jitable
def vertex_velocity(theta_v, v_half, v_end, previous_t, previous_limit, half_dt_over_mass_t):
    r"""Slip velocity at the cone's vertex :math:`\theta_v`, with the shape of the contact's own force in the
    step (:func:`vertex_weights`): :math:`F_{t,n}` until it meets the cone at :math:`\theta_1 = \theta_v(1 - r)`
    (:func:`cone_ratio`), then linearly to 0 at the vertex. :func:`velocity_at` is
    :math:`v_{t,n} + 2\theta h_t(F_{t,n} + F_\mathrm{other})` (its slope holds :math:`F_{t,n}` all along the
    step, :math:`h_t = \Delta t/(2m_t)`); the own force of the shape gives
    :math:`2h_tF_{t,n}\int_0^{\theta_v}P = 2h_tF_{t,n}(\theta_v - \tfrac12(\theta_v - \theta_1))`, so

    .. math:: v_t(\theta_v) = v_{1/2} + (2\theta_v - 1)(\tilde v - v_{1/2}) - h_tF_{t,n}\,\theta_v r .

    Without the last term the velocity, and so the spring reset onto the vertex, is off by
    :math:`h_tF_{t,n}\theta_v r`, :math:`F_{t,n} = O(\theta_v\Delta t)` on a shrinking cone: a lasting
    spring error of second order whose coefficient jumps with the phase of the vertex in its step."""
    return velocity_at(theta_v, v_half, v_end) - half_dt_over_mass_t * previous_t * (
        theta_v * cone_ratio(previous_t, previous_limit))


@jitable
def vertex_correction(weight_a, weight_b, previous, force):
    r"""Closing-kick correction of a step that held the cone's vertex:
    :math:`aF_n + bF_{n+1} - (F_n + F_{n+1})` (:func:`vertex_weights`; 0 without an event)."""
    return (weight_a * previous + weight_b * force) - (previous + force)


@jitable
def cone_fraction(previous_t, trial, previous_limit, limit):
    r"""Fraction :math:`\theta_c` of the step at which a contact that stuck at :math:`t_n`
    (:math:`|F_{t,n}| < \mu|F_n^\mathrm{old}|`) and slides at :math:`t_{n+1}` met the Coulomb cone: the sticking
    force linear from :math:`F_{t,n}` to the trial :math:`F_t^*`, the cap linear from :math:`c_a = \mu|F_n^\mathrm{old}|`
    to :math:`c_b = \mu|F_{n+1}|` on the side :math:`s = \mathrm{sign}\,F_t^*`:
    :math:`\theta_c = (c_a - sF_{t,n})/((c_a - sF_{t,n}) + (sF_t^* - c_b))` (:func:`event_fraction`)."""
    side = np.copysign(1.0, trial)
    return event_fraction(previous_limit - side * previous_t, side * trial - limit)


@jitable
def cone_correction(theta, previous_t, previous_limit, limit, trial, force):
    r"""Closing-kick correction of a step in which a contact went from sticking to sliding at :math:`\theta_c`
    (:func:`cone_fraction`): the force went linearly from :math:`F_{t,n}` to the cone,
    :math:`F_c = s(c_a + \theta_c(c_b - c_a))`, then along it to :math:`F_{t,n+1}`, an impulse
    :math:`\tfrac{\Delta t}{2}(\theta_c(F_{t,n} + F_c) + (1-\theta_c)(F_c + F_{t,n+1}))` instead of the trapezoid:
    :math:`\Delta F_t = F_c - (1-\theta_c)F_{t,n} - \theta_c F_{t,n+1}`."""
    at_cone = np.copysign(previous_limit + theta * (limit - previous_limit), trial)
    return at_cone - (1.0 - theta) * previous_t - theta * force


@jitable
def ended_vertex_correction(theta, weight_a, weight_b, previous, at_event):
    r"""Tangential correction of a contact that ended at :math:`\theta`, the vertex possibly inside
    :math:`[0, \theta]`: :math:`\theta(aF_n + bF_\theta) - F_n` (:func:`ended_correction` for a = b = 1)."""
    return theta * (weight_a * previous + weight_b * at_event) - previous


@jitable
def before_end(increment, theta):
    r"""The part :math:`\theta` of a step's slip before a contact ended at :math:`\theta`."""
    return increment * theta


@jitable
def onset_spring(eta_t, v_t, limit, kt):
    r"""Spring of a contact at its start: 0, unless the dashpot alone exceeds the cap there
    (:math:`\eta_t|v_t| > \mu|F_{\theta,n}|`, ``limit``): then the contact starts sliding and the spring is
    reset onto the cone, :math:`\xi = -(F_\theta + \eta_t v_t)/k_t` with the capped
    :math:`F_\theta = \mathrm{clip}(-\eta_t v_t, \pm\mu|F_{\theta,n}|)` (``eta_t``, ``v_t`` at the start)."""
    return spring_after_slip(capped_dashpot(dashpot_force_t(eta_t, v_t), limit), eta_t, v_t, kt)


@jitable
def dashpot_force_t(eta_t, v_t):
    r"""Tangential dashpot force :math:`-\eta_t v_t`."""
    return -eta_t * v_t


@jitable
def capped_dashpot(trial, limit):
    r"""A force capped at :math:`\pm` limit (``np.clip(trial, -limit, limit)``: the same bits)."""
    return minimum(maximum(trial, -limit), limit)


@jitable
def started_correction(theta, at_event, force):
    r"""Correction of a contact that started at :math:`\theta`: :math:`(1-\theta)F_\theta - \theta F_{n+1}`."""
    return (1.0 - theta) * at_event - theta * force


@jitable
def ended_correction(theta, at_event, previous):
    r"""Correction of a contact that ended at :math:`\theta`: :math:`\theta(F_n + F_\theta) - F_n`."""
    return theta * (previous + at_event) - previous


# ----------------------------------------------------------------------------- sums and work
@jitable
def contact_force(force_n, force_t, n_x, n_y):
    r"""Components of the force on j, :math:`F_n\mathbf n + F_t\mathbf t`, :math:`\mathbf t = (-n_y, n_x)`."""
    return force_n * n_x - force_t * n_y, force_n * n_y + force_t * n_x


@jitable
def moment(force_t, arm):
    r""":math:`F_t a`; the torques are :math:`\tau_i = -F_t a_i`, :math:`\tau_j = -F_t a_j`."""
    return force_t * arm


@jitable
def dashpot_loss_n(damping_n, v_n, dt):
    r"""Dashpot loss of a step without friction, :math:`-F^d_n v_n\,\Delta t` (full-step velocity)."""
    return -damping_n * v_n * dt


@jitable
def dashpot_loss(damping_n, v_n, damping_t, v_t, dt):
    r"""Dashpot loss of a step, :math:`-(F^d_n v_n + F^d_t v_t)\,\Delta t` (full-step velocities)."""
    return -(damping_n * v_n + damping_t * v_t) * dt


@jitable
def correction_work(damping, v_half, v_full):
    r"""Twice the mean velocity times a correction's dashpot part, :math:`\Delta F^d (v^{1/2} + v^{1})`
    (normal or tangential); see :func:`correction_loss`."""
    return damping * (v_half + v_full)


@jitable
def correction_loss(work, dt):
    r"""Energy taken by the dashpot parts of a sub-step correction in the closing half kick,
    :math:`-\tfrac{\Delta t}{4}\sum \Delta F^d (v^{1/2} + v^{1})` (``work``: the sum of
    :func:`correction_work` over the normal and tangential parts)."""
    return -0.25 * dt * work
