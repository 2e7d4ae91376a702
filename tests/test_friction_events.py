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
    base, trial, work = kernels.spring_through_vertex(1.0, spring_old, increment, eta_t, v, kt)
    assert (base, trial, work) == (spring_old, spring_old + increment, 0.0)
    theta = 0.25
    base, trial, work = kernels.spring_through_vertex(theta, spring_old, increment, eta_t, v, kt)
    assert kernels.trial_force_t(kt, base, eta_t, v) == pytest.approx(0.0, abs=1e-15)
    assert trial == pytest.approx(base + (1 - theta) * increment, rel=1e-15)
    assert work == pytest.approx(0.5 * kt * (spring_old + base) * (spring_old + theta * increment - base), rel=1e-14)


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
        force, spring, sliding = kernels.onset_tangential_force(trial_spring, v, at_onset, limit, onset_limit, eta_t,
                                                                kt, h, theta)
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


#: one case per regime (angle, e, mu) and the lowest order accepted (e_t and omega', t_c/dt 100 -> 200):
#: measured sticking 2.43 / 2.43, mixed 1.69 / 1.69, sliding 2.07 / 2.07. The mixed case (a slip at
#: the onset, sticking, a long slide into the vertex, sticking to the end): the mixed regime of the
#: scan (8 phases, t_c/dt 50 -> 200) converges at 1.88 / 2.05 (docs/accuracy.md section G).
REGIME_CASES = {"sticking": ((30, 0.5, 0.5), 1.8), "mixed": ((60, 0.5, 0.5), 1.5), "sliding": ((60, 0.9, 0.1), 1.8)}


def test_order_in_every_regime():
    """e_t and omega' of one case per regime, worst over 4 impact phases at t_c/dt 100 and 200,
    against the resolved scheme at t_c/dt 2000."""
    for name, ((angle, e, mu), lowest) in REGIME_CASES.items():
        reference = oblique_collide(e, mu, angle, 2000, 0.0, RESOLVED)
        assert regime(reference.sliding_fraction) == name
        errors = [worst([rebound_error(oblique_collide(e, mu, angle, ratio, k / 4, RESOLVED)[:3], reference[:3])
                         for k in range(4)]) for ratio in (100, 200)]
        for q in ("e_t", "omega"):
            order = -fit_slope((100, 200), [x[q] for x in errors])
            assert order >= lowest, (name, q, order, errors)
