"""The resolved scheme's frictional sub-step events (docs/physics.md section 4.1): the cone's
vertex where F_n changes sign, the onset slip of a new contact, the spring at the contact end;
the kernels one by one, then the convergence order per regime on a small oblique scan."""

import math

import numpy as np
import pytest

from bench.accuracy import rebound_error, regime, worst
from bench.collisions import oblique_collide, sticking_reference
from bench.report import fit_slope
from refdem.engine import kernels
from refdem.engine.contact import own_tangential_force

RESOLVED = {"scheme": "resolved"}


def test_vertex_fraction_is_the_sign_change_of_the_normal_force():
    previous = np.array([2.0, 2.0, -1.0, 0.0, 3.0, 1.0])
    now = np.array([-2.0, 1.0, 3.0, -1.0, 0.0, -3.0])
    theta = kernels.vertex_fraction(previous, now)
    assert theta.tolist() == [0.5, 1.0, 0.25, 1.0, 1.0, 0.25]
    # the scalar path (the compiled engine) gives the same numbers
    assert [kernels.vertex_fraction(float(a), float(b)) for a, b in zip(previous, now)] == theta.tolist()


def test_spring_through_vertex():
    """No event: the plain increment and no work, to the bit. An event: reset to -eta_t v/kt at the
    vertex (zero force there), then the slip after it; the reset's slip work."""
    kt, eta_t, v, dt = 3.0, 0.5, 0.2, 0.1
    spring_old, increment = 0.7, v * dt
    base, trial, work = kernels.spring_through_vertex(1.0, spring_old, increment, 0.01, eta_t, v, kt)
    assert (base, trial, work) == (spring_old, spring_old + increment, 0.0)
    theta = 0.25
    base, trial, work = kernels.spring_through_vertex(theta, spring_old, increment, 0.01, eta_t, v, kt)
    assert kernels.trial_force_t(kt, base, eta_t, v) == pytest.approx(0.0, abs=1e-15)
    assert trial == base + 0.01
    assert work == pytest.approx(0.5 * kt * (spring_old + base) * (spring_old + theta * increment - base), rel=1e-14)


def test_slip_after_an_event_is_exact_for_a_linear_slip_velocity():
    """The slip over [theta, 1] of a step whose slip velocity is linear in time (value v_half at the
    middle, v_end at the end): exactly its integral, not the share (1 - theta) of the step's midpoint slip."""
    dt, v_half, v_end = 0.1, 0.2, 0.5
    rate = (v_end - v_half) / (0.5 * dt)
    for theta in (0.0, 0.25, 0.5, 0.9, 1.0):
        exact = (1 - theta) * dt * v_half + 0.5 * rate * ((0.5 * dt) ** 2 - ((theta - 0.5) * dt) ** 2)
        assert kernels.slip_after(theta, v_half, v_end, dt) == pytest.approx(exact, rel=1e-13, abs=1e-16)
    # the share of the midpoint slip misses theta (1 - theta) rate dt^2 / 2
    assert kernels.slip_after(0.5, v_half, v_end, dt) - 0.5 * v_half * dt == pytest.approx(0.125 * rate * dt**2)


def test_onset_spring_is_zero_unless_the_dashpot_exceeds_the_cap():
    kt, eta_t = 4.0, 2.0
    assert kernels.onset_spring(eta_t, 0.5, 1.5, kt) == 0.0  # |eta_t v| = 1 < 1.5: sticks from the start
    spring = kernels.onset_spring(eta_t, 0.5, 0.25, kt)  # slides: on the cone, F = -0.25
    assert kernels.trial_force_t(kt, spring, eta_t, 0.5) == pytest.approx(-0.25, rel=1e-14)


def test_onset_tangential_force_respects_the_table_cap():
    """Whatever the onset cone says, |F_t| <= mu |F_n| of the table holds; a sliding spring sits on the
    onset cone with the velocity its own capped force gives."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        trial_spring, v, at_onset = rng.normal(size=3) * (1e-3, 1.0, 1.0)
        limit, onset_limit = rng.uniform(0.0, 2.0, size=2)
        kt, eta_t, h, theta = 2857.0, 13.5, rng.uniform(0, 10), rng.uniform(0, 1)
        # half_dt = 0: the spring as given (the trapezoid of the slip after the onset has its own test)
        force, spring, sliding, _ = kernels.onset_tangential_force(trial_spring, v, at_onset, limit, onset_limit,
                                                                   eta_t, kt, h, theta, v, 0.0, 0.0)
        assert abs(force) <= limit
        if sliding:
            # the implicit sticking velocity decides the direction, the capped force gives the velocity
            hp = h * (1 - theta)
            v_stick = (v + hp * (at_onset - kt * trial_spring)) / (1 + hp * eta_t)
            capped = math.copysign(onset_limit, -kt * trial_spring - eta_t * v_stick)
            v_end = v + hp * (at_onset + capped)
            assert abs(kernels.trial_force_t(kt, spring, eta_t, v_end)) == pytest.approx(onset_limit, abs=1e-9)
        else:
            assert spring == trial_spring


def test_end_event_keeps_the_spring_force():
    """A contact that sticks to its end but for the vertex (e = 0.9, mu = 1e6: F_n passes zero in
    the last steps): against the ODE of the continuous model, worst over 4 impact phases, second
    order in e_t and omega' (measured about 2.1 for both)."""
    exact = sticking_reference(0.9, 30)
    ratios = (50, 100, 200)
    errors = [worst([rebound_error(oblique_collide(0.9, 1e6, 30, ratio, k / 4, RESOLVED)[:3], exact)
                     for k in range(4)]) for ratio in ratios]
    for q in ("e_t", "omega"):
        values = [x[q] for x in errors]
        assert values[0] > values[1] > values[2], (q, values)
        assert -fit_slope(ratios, values) > 1.8, (q, values)


#: one case per regime (angle, e, mu) and the lowest order accepted (e_t and omega', the least-squares slope
#: over t_c/dt 100, 200, 400): measured sticking 1.82 / 1.82, mixed 1.94 / 1.94, sliding 2.08 / 2.08 (without
#: the vertex velocity of the step's own force and the onset trapezoid, kernels.vertex_velocity and
#: kernels.onset_tangential_force, the sticking case gives 1.68). The slope between two step sizes alone
#: jumps with where the events fall in the steps (sticking 1.45-2.65 for the same code between 50, 100, 200
#: and 400: docs/accuracy.md section G). The mixed case (a slip at the onset, sticking, a long slide into the
#: vertex, sticking to the end): the mixed regime of the scan converges at about 2 (docs/accuracy.md section G).
REGIME_CASES = {"sticking": ((30, 0.5, 0.5), 1.8), "mixed": ((60, 0.5, 0.5), 1.5), "sliding": ((60, 0.9, 0.1), 1.8)}


def test_order_in_every_regime():
    """e_t and omega' of one case per regime, worst over 4 impact phases at t_c/dt 100, 200 and 400,
    against the resolved scheme at t_c/dt 2000."""
    ratios = (100, 200, 400)
    for name, ((angle, e, mu), lowest) in REGIME_CASES.items():
        reference = oblique_collide(e, mu, angle, 2000, 0.0, RESOLVED)
        assert regime(reference.sliding_fraction) == name
        errors = [worst([rebound_error(oblique_collide(e, mu, angle, ratio, k / 4, RESOLVED)[:3], reference[:3])
                         for k in range(4)]) for ratio in ratios]
        for q in ("e_t", "omega"):
            order = -fit_slope(ratios, [x[q] for x in errors])
            assert order >= lowest, (name, q, order, errors)


def test_own_tangential_force_sees_the_slip_of_the_step_end():
    """A persistent contact's tangential dashpot sees the slip velocity the closing half kick gives,
    v = v~ + h_t (F_t,n+1 - F_t,n): a mass-spring-dashpot m_t (the slip of a pair with spins) stepped by
    velocity Verlet with contact.own_tangential_force (kernels.own_trial_force). Sticking: F_t = -kt xi - eta_t v(t_n+1) to rounding,
    every step, and the step is the damped oscillator's implicit-dashpot map (its free oscillation decays
    with the continuous rate to O(dt^2)); sliding: the spring sits on the cone at that velocity."""
    m_t, kt, eta_t, dt, steps = 1.0 / 6.0, 2857.0, 2.0, 5e-4, 800
    h = 0.5 * dt / m_t
    x, v, force = 0.0, 1.0, 0.0
    for _ in range(steps):
        v_half = v + h * force
        x += dt * v_half
        v_free = kernels.own_free_slip(v_half + h * force, force, h)
        new, spring, sliding, trial = (float(a[0]) for a in own_tangential_force(
            np.array([x]), np.array([v_free]), np.array([1e9]), kt, eta_t, 1.0, np.array([h]),
            np.array([1.0 / (1.0 + h * eta_t)])))
        assert not sliding and spring == x and trial == new
        v = v_half + h * new
        assert new == pytest.approx(-kt * x - eta_t * v, rel=1e-12, abs=1e-12)
        force = new
    # the continuous oscillator from x = 0, v = 1: x = exp(-beta t) sin(w t) / w (omega dt = 0.065)
    beta, t = eta_t / (2 * m_t), steps * dt
    w = math.sqrt(kt / m_t - beta**2)
    amplitude = math.exp(-beta * t) / w
    assert abs(x - amplitude * math.sin(w * t)) < 1e-2 * amplitude
    assert abs(v - amplitude * (w * math.cos(w * t) - beta * math.sin(w * t))) < 1e-2 * amplitude * w
    # sliding: capped force, and the spring reset with the slip that force gives
    f, spring, sliding, trial = (float(a[0]) for a in own_tangential_force(
        np.array([1e-3]), np.array([kernels.own_free_slip(0.5, 0.2, h)]), np.array([0.1]), kt, eta_t, 1.0,
        np.array([h]), np.array([1.0 / (1.0 + h * eta_t)])))
    assert sliding and f == pytest.approx(-0.1) and abs(trial) > 0.1
    assert kernels.trial_force_t(kt, spring, eta_t, 0.5 + h * (f - 0.2)) == pytest.approx(f, rel=1e-12)


def test_own_contact_inverses_with_one_division():
    """The two implicit-dashpot factors 1/(1 + h eta) of a frictional contact, from one division."""
    inverse_n, inverse_t = kernels.own_contact_inverses(0.3, 2.0, 0.5, 0.7)
    assert inverse_n == pytest.approx(1 / 1.6, rel=1e-15) and inverse_t == pytest.approx(1 / 1.35, rel=1e-15)


def test_tangential_inverse_mass_of_a_pair_and_a_wall():
    """PairCache.inv_mass_t = 1/m_eff + R_i^2/I_i + R_j^2/I_j (solid disks: R^2/I = 2/m), the inverse mass of
    the implicit tangential dashpot; a glued (wall) partner adds nothing."""
    from refdem.engine import forces
    from refdem.engine.laws.linear import LinearLaw

    law = LinearLaw(kn=1e4, kt=1e4 * 2 / 7, friction=0.5, restitution=0.7, gamma_n=None, tangential_damping=0.5,
                    clip_tension=False)
    radius, mass = np.array([0.5, 0.3, 0.4]), np.array([1.0, 2.0, 3.0])
    cache = forces.pair_cache(np.array([0, 0]), np.array([1, 2]), radius, mass, np.array([False, False, True]), law)
    assert cache.inv_mass_t[0] == pytest.approx(1 / 1.0 + 1 / 2.0 + 2 / 1.0 + 2 / 2.0, rel=1e-15)
    assert cache.inv_mass_t[1] == pytest.approx(1 / 1.0 + 2 / 1.0, rel=1e-15)


@pytest.mark.parametrize("law_name", ["linear", "hertz"])
def test_tangential_dashpot_constants_made_on_demand_are_the_laws(law_name):
    """PairCache.eta_t, made on first use from eta_n, holds the bits of the law's own
    damping(m_eff)[1] (what the compiled engine multiplies contact by contact); it is not made
    before it is asked for."""
    from refdem.engine import forces
    from refdem.engine.laws import law_class

    law = law_class(law_name)(kn=1e4, kt=1e4 * 2 / 7, friction=0.5, restitution=0.7, gamma_n=None,
                              tangential_damping=0.37, clip_tension=False)
    radius, mass = np.array([0.5, 0.3, 0.4, 0.45]), np.array([1.0, 2.0, 3.0, 1.7])
    pair_i, pair_j = np.array([0, 0, 1, 2]), np.array([1, 2, 3, 3])
    glued = np.array([False, False, False, True])
    cache = forces.pair_cache(pair_i, pair_j, radius, mass, glued, law)
    assert "_eta_t" not in vars(cache)
    m_i, m_j = mass[pair_i], np.where(glued[pair_j], np.inf, mass[pair_j])
    with np.errstate(invalid="ignore"):
        m_eff = np.where(np.isinf(m_j), m_i, m_i * m_j / (m_i + m_j))
    eta_n, eta_t = law.damping(m_eff)
    assert cache.eta_n.tobytes() == eta_n.tobytes() and cache.eta_t.tobytes() == eta_t.tobytes()
    assert cache.eta_t.tobytes() == (0.37 * np.asarray(cache.eta_n)).tobytes()  # eta_t = (eta_t/eta_n) eta_n
    assert "_eta_t" in vars(cache) and np.all(cache.eta_t > 0)
