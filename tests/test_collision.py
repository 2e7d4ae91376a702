"""Binary collisions against the exact solution of the linear spring-dashpot."""

import numpy as np
import pytest

import refdem
from refdem.engine.contact import binary_contact_time, binary_restitution, restitution_damping_factor

from conftest import pair_scene

RESTITUTIONS = (0.3, 0.5, 0.7, 0.9)
PHASES = np.arange(8) / 8
PHASES_16 = np.arange(16) / 16
#: (scheme, dashpot_velocity) of the two plain velocity-Verlet variants
PLAIN = ("plain", "predicted")
PEER = ("plain", "half-step")
RESOLVED = ("resolved", "predicted")


def collide(restitution, ratio, phase, dashpot_velocity="predicted", scheme=None, events=None):
    """Run a head-on collision; the contact starts ``phase`` of a step into a step.

    Returns (measured restitution, measured contact duration, exact t_c, dt). ``events`` :
    a list that receives the sub-step fractions (theta at the start, theta at the end) of
    the resolved scheme."""
    probe = pair_scene(restitution, ratio)
    dt = probe.time.dt
    # after one drift of dt the gap has shrunk by speed * dt: contact starts at phase of step 1
    scene = pair_scene(restitution, ratio, gap=phase * dt + 1e-13, dashpot_velocity=dashpot_velocity, scheme=scheme)
    sim = refdem.Simulation(scene)
    steps_in_contact, touched = 0, False
    for _ in range(int(4 * ratio) + 20):
        sim.step()
        happened = sim.contacts.events
        if events is not None and happened is not None and len(happened):
            events.append(float(happened.theta[0]))
        if len(sim.contacts):
            steps_in_contact += 1
            touched = True
        elif touched:
            break
    assert touched and not len(sim.contacts)
    v = sim.state.velocity
    return (v[1, 0] - v[0, 0]) / 1.0, steps_in_contact * dt, scene.time.tc_min, dt


def worst_restitution_error(ratio, scheme=PLAIN, phases=PHASES):
    return max(abs(collide(e, ratio, p, scheme[1], scheme[0])[0] - e) / e for e in RESTITUTIONS for p in phases)


def test_exact_formulas_roundtrip():
    for e in (0.05, 0.3, 0.5, 0.9, 0.999):
        c = restitution_damping_factor(e)
        m_eff, kn = 0.7, 123.0
        eta = 2 * c * np.sqrt(kn * m_eff)
        assert binary_restitution(kn, m_eff, eta) == pytest.approx(e, rel=1e-12)
        tc = binary_contact_time(kn, m_eff, eta)
        assert tc == pytest.approx(np.pi / np.sqrt(kn / m_eff) / np.sqrt(1 - c * c), rel=1e-12)


@pytest.mark.parametrize("scheme", [PLAIN, RESOLVED])
def test_restitution_error_at_tc_over_50(scheme):
    assert worst_restitution_error(50, scheme) <= 1.5e-2


@pytest.mark.parametrize("scheme", [PLAIN, PEER, RESOLVED])
def test_restitution_converges_at_least_first_order(scheme):
    errors = [worst_restitution_error(r, scheme) for r in (25, 50, 100)]
    # halving dt must at least (nearly) halve the worst error; 1.8 allows for phase sampling
    assert errors[0] / errors[1] > 1.8 and errors[1] / errors[2] > 1.8, errors


def test_resolved_scheme_meets_the_accuracy_targets():
    """Worst case over e and 16 impact phases: at most 3e-3 at t_c/20 and 1e-3 at t_c/50."""
    assert worst_restitution_error(20, RESOLVED, PHASES_16) <= 3e-3
    assert worst_restitution_error(50, RESOLVED, PHASES_16) <= 1e-3


def test_resolved_scheme_is_second_order():
    errors = [worst_restitution_error(r, RESOLVED, PHASES_16) for r in (25, 50, 100)]
    # halving dt divides the worst error by about 4 (3.2 leaves room for phase sampling)
    assert errors[0] / errors[1] > 3.2 and errors[1] / errors[2] > 3.2, errors


def test_resolved_scheme_beats_plain_at_every_step():
    for ratio in (10, 20, 50):
        assert worst_restitution_error(ratio, RESOLVED) < 0.2 * worst_restitution_error(ratio, PLAIN)


def test_plain_half_step_scheme_is_the_peer_scheme():
    """The half-step dashpot (what most codes do) is first order and much worse at e = 0.3."""
    assert worst_restitution_error(50, PEER) > 2 * worst_restitution_error(50, PLAIN)


@pytest.mark.parametrize("scheme", [PLAIN, PEER, RESOLVED])
def test_contact_duration_within_two_steps(scheme):
    for e in RESTITUTIONS:
        for p in PHASES:
            _, duration, tc, dt = collide(e, 50, p, scheme[1], scheme[0])
            assert abs(duration - tc) <= 2 * dt


def test_resolved_events_locate_the_contact_in_time():
    """The sub-step fractions of the start and end events give the contact time to a small
    fraction of a step (the step count alone is only good to one step)."""
    for e in RESTITUTIONS:
        for p in PHASES_16:
            thetas = []
            _, duration, tc, dt = collide(e, 50, p, events=thetas)
            assert len(thetas) == 2
            # first touching step k: start at (k - 1 + theta_0) dt; first separated step m: end at (m - 1 + theta_1) dt
            resolved = duration + (thetas[1] - thetas[0]) * dt
            assert abs(resolved - tc) <= 0.05 * dt, (e, p, (resolved - tc) / dt)
            assert abs(thetas[0] - p) < 1e-6  # the pair was placed to touch a fraction p into step 1


def test_frictional_oblique_collision_respects_coulomb():
    """Tangential impulse never exceeds friction times normal impulse, step by step and in total."""
    for friction in (0.1, 0.5, 2.0):
        for tangential_speed in (0.2, 1.0, 5.0):
            scene = pair_scene(0.6, 50, gap=1e-3, offset_y=0.3, friction=friction, tangential_speed=tangential_speed,
                               omega=(1.0, -2.0))
            sim = refdem.Simulation(scene)
            impulse_n = impulse_t = 0.0
            for _ in range(400):
                sim.step()
                c = sim.contacts
                if len(c):
                    assert np.all(np.abs(c.force_t) <= friction * np.abs(c.force_n) * (1 + 1e-12))
                    impulse_n += abs(float(c.force_n[0])) * scene.time.dt
                    impulse_t += abs(float(c.force_t[0])) * scene.time.dt
            assert impulse_n > 0
            assert impulse_t <= friction * impulse_n * (1 + 1e-12)


def test_oblique_collision_conserves_angular_momentum():
    """Contact forces act along the line of centres plus tangential couples: L_z is conserved."""
    scene = pair_scene(0.6, 50, gap=1e-3, offset_y=0.4, friction=0.5, tangential_speed=1.0)
    sim = refdem.Simulation(scene)

    def angular_momentum():
        s = sim.state
        r = s.position - s.position.mean(axis=0)
        return float(np.sum(s.mass * (r[:, 0] * s.velocity[:, 1] - r[:, 1] * s.velocity[:, 0]) + s.inertia * s.omega))

    # momentum about the centre of mass; the box is big enough that no wrapping occurs
    before = angular_momentum()
    sim.run(300)
    assert sim.state.omega.any()
    assert angular_momentum() == pytest.approx(before, rel=1e-9, abs=1e-12)
