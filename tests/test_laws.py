"""Every registered contact law (``[contact] law``, refdem/engine/laws/) passes the same suite.

Binary head-on collisions against the law's closed-form contact time and restitution,
energy conservation at e = 1, momentum conservation to round-off, the numpy reference ==
the compiled engine bit for bit (random systems and whole trajectories), serial == parallel
(one rank, in-process), and the scene keys of the registry.

    python -m pytest tests/test_laws.py
"""

import copy
import math
import warnings

import numpy as np
import pytest

import refdem
from refdem.errors import InputError
from refdem.engine.laws import LAWS

from conftest import packing_scene

NAMES = sorted(LAWS)


def pair_scene(law, restitution, dt=None, gap=0.0, friction=0.0, offset_y=0.0, scheme="resolved"):
    """Two unit disks approaching head-on at relative speed 1 (``dt`` None: a probe scene)."""
    raw = {"domain": {"size": [10.0, 10.0], "periodic": [True, True]},
           "particles": {"position": [[4.0, 5.0], [5.0 + gap, 5.0 + offset_y]],
                         "velocity": [[0.5, 0.0], [-0.5, 0.0]], "diameter": 1.0},
           "contact": {"law": law, "kn": 1e4, "restitution": restitution, "friction": friction},
           "time": {"steps": 1, "scheme": scheme}, "output": {"every": 1}}
    raw["time"].update({"dt_over_tc": 0.01} if dt is None else {"dt": dt})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return refdem.scene_from_dict(raw)


def expected_collision(law, restitution):
    """(t_c, e, dt unit) of the law's closed forms for the pair of :func:`pair_scene`."""
    probe = pair_scene(law, restitution)
    m = probe.initial.mass
    m_eff = m[0] * m[1] / (m[0] + m[1])
    return float(probe.law.binary_contact_time(m_eff, 1.0)), float(probe.law.binary_restitution(m_eff, 1.0))


def collide(law, restitution, ratio, phase=0.37):
    """Measured (contact time, restitution, worst relative energy error) of a collision at dt = t_c/ratio.

    The contact starts ``phase`` of a step into a step; its start and end times come from the
    sub-step events (resolved scheme). The energy error is that of kinetic + elastic +
    dissipated energy against the initial kinetic energy, over the whole collision."""
    tc, _ = expected_collision(law, restitution)
    dt = tc / ratio
    sim = refdem.Simulation(pair_scene(law, restitution, dt=dt, gap=phase * dt))
    start = end = None
    energy0, worst = sim.observables()["kinetic_energy"], 0.0
    for _ in range(4 * ratio):
        sim.step()
        events = sim.contacts.events
        if len(events):
            at = sim.state.time - dt + float(events.theta[0]) * dt
            start, end = (at, end) if len(sim.contacts) else (start, at)
        o = sim.observables()
        energy = o["kinetic_energy"] + o["elastic_energy_physical"] + o["dissipated_energy"]
        worst = max(worst, abs(energy - energy0) / energy0)
        if end is not None:
            break
    assert start is not None and end is not None and not len(sim.contacts)
    v = sim.state.velocity
    return end - start, v[1, 0] - v[0, 0], worst


# ---------------------------------------------------------------- closed forms and collisions
@pytest.mark.parametrize("law", NAMES)
@pytest.mark.parametrize("restitution", [0.5, 0.9])
def test_binary_collision_against_the_closed_forms(law, restitution):
    """Contact time and restitution of a head-on collision at t_c/100 and t_c/200: within
    5e-4 (t_c) and 5e-3 (e) at t_c/100, and converging (the error at least 1.8 times
    smaller at t_c/200)."""
    tc, e = expected_collision(law, restitution)
    assert e == pytest.approx(restitution, abs=1e-9)
    errors = []
    for ratio in (100, 200):
        duration, measured, _ = collide(law, restitution, ratio)
        assert duration == pytest.approx(tc, rel=5e-4)
        errors.append((abs(duration / tc - 1), abs(measured / e - 1)))
    assert errors[0][1] <= 5e-3
    assert errors[0][0] / errors[1][0] > 1.8 and errors[0][1] / errors[1][1] > 1.8, errors


@pytest.mark.parametrize("law", NAMES)
def test_elastic_collision_conserves_energy(law):
    """e = 1: kinetic + elastic energy stays within 5e-4 of the initial kinetic energy during the
    contact (velocity Verlet, O(dt^2): 4 times smaller at half the step), and the disks leave
    with their impact speed to 1e-6."""
    worst = []
    for ratio in (100, 200):
        _, measured, energy_error = collide(law, 1.0, ratio)
        assert measured == pytest.approx(1.0, abs=1e-6)
        worst.append(energy_error)
    assert worst[0] <= 5e-4 and worst[0] / worst[1] > 3.5, worst


def test_hertz_elastic_contact_time_closed_form():
    """The integrated dimensionless collision at alpha = 0 against 2 (delta_max / v0) int_0^1 (1 - x^(5/2))^(-1/2) dx,
    and the time and overlap scales (delta_max = (5 m v0^2 / (4 k))^(2/5))."""
    from refdem.engine.laws import hertz

    tau, e = hertz.dimensionless_collision(0.0)
    assert e == pytest.approx(1.0, abs=1e-9)
    for m_eff, kn, speed in ((0.4, 1e4, 1.0), (2.0, 3e5, 0.1)):
        tc = tau * hertz.time_scale(m_eff, kn, speed)
        assert tc == pytest.approx(hertz.elastic_contact_time(m_eff, kn, speed), rel=1e-9)
        assert hertz.max_overlap(m_eff, kn, speed) == pytest.approx(
            speed * hertz.time_scale(m_eff, kn, speed) * 1.25**0.4, rel=1e-12)
    from scipy.integrate import quad

    assert hertz.HERTZ_INTEGRAL == pytest.approx(quad(lambda x: (1 - x**2.5) ** -0.5, 0, 1)[0], rel=1e-8)
    for restitution in (0.2, 0.5, 0.9, 0.99):
        assert hertz.dimensionless_collision(hertz.damping_coefficient(restitution))[1] == pytest.approx(
            restitution, abs=1e-10)


@pytest.mark.parametrize("law", NAMES)
def test_oblique_sliding_collision_respects_coulomb(law):
    """A frictional oblique collision with spin: |F_t| <= mu |F_n| at every step, it slides, and it ends."""
    tc, _ = expected_collision(law, 0.7)
    dt = tc / 100
    scene = pair_scene(law, 0.7, dt=dt, gap=0.3 * dt, friction=0.3, offset_y=0.4)
    sim = refdem.Simulation(scene)
    sim.state.omega[:] = (3.0, -2.0)
    sim.state.velocity[:, 1] = (0.75, -0.75)  # a tangential relative speed of 1.5
    slid = touched = False
    for _ in range(400):
        sim.step()
        table = sim.contacts
        if len(table):
            touched = True
            assert np.all(np.abs(table.force_t) <= 0.3 * np.abs(table.force_n) * (1 + 1e-12))
            slid |= bool(table.sliding.any())
    assert touched and slid and not len(sim.contacts)


# ---------------------------------------------------------------- conservation
def law_packing(law, friction=0.5, scheme="resolved", **kw):
    extra = {"contact": {"law": law}, "time": {"scheme": scheme}}
    return packing_scene(n=kw.pop("n", 120), area_fraction=kw.pop("area_fraction", 0.5), friction=friction, kn=500.0,
                         speed=2.0, extra=extra, **kw)


@pytest.mark.parametrize("law", NAMES)
def test_momentum_is_conserved_to_round_off(law):
    """A frictional periodic packing: the total momentum stays at its initial value to round-off
    (every contact force acts on both partners with opposite signs)."""
    sim = refdem.Simulation(law_packing(law))
    s = sim.state
    scale = float(np.sum(s.mass * np.abs(s.velocity).sum(axis=1)))
    momentum0 = (s.mass[:, None] * s.velocity).sum(axis=0)
    sim.run(300)
    assert len(sim.contacts) > 20 and sim.contacts.sliding.any()
    drift = (s.mass[:, None] * s.velocity).sum(axis=0) - momentum0
    assert np.all(np.abs(drift) <= 1e-13 * scale), drift


# ---------------------------------------------------------------- engines
def _compiled_helpers():
    pytest.importorskip("numba")
    import test_compiled

    return test_compiled


@pytest.mark.slow
@pytest.mark.parametrize("law", NAMES)
def test_random_systems_are_byte_identical(law):
    """The hypothesis systems of tests/test_compiled.py, with this law: reference == compiled, bit for
    bit (slow: it compiles every variant of every law; the linear law's systems also run in the
    default suite, in tests/test_compiled.py)."""
    helpers = _compiled_helpers()
    from hypothesis import HealthCheck, given, settings

    @settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(helpers.systems())
    def check(spec):
        spec = dict(spec, law=law)
        if spec["damping"] not in LAWS[law].DAMPING:
            spec["damping"] = LAWS[law].DAMPING[0]
        helpers.evaluate_in_a_row(spec)

    check()


LAW_TRAJECTORIES = {
    "frictional": lambda law, scheme: law_packing(law, scheme=scheme),
    "frictionless": lambda law, scheme: law_packing(law, friction=0.0, scheme=scheme),
    "lees-edwards": lambda law, scheme: refdem.scene_from_dict({
        "domain": {"size": [18.0, 18.0], "periodic": [True, True]},
        "particles": {"count": 150, "size_ratio": 1.4, "seed": 3, "speed": 0.5},
        "contact": {"law": law, "kn": 1e3, "restitution": 0.7, "friction": 0.5, "kt_over_kn": 2 / 7},
        "shear": {"shear_rate": 0.5, "strain": 1.0},
        "time": {"dt_over_tc": 0.02, "scheme": scheme}, "output": {"every": 100}}),
}


@pytest.mark.parametrize("law", NAMES)
@pytest.mark.parametrize("case, scheme", [("frictional", "resolved"), ("frictional", "plain"),
                                          pytest.param("frictionless", "resolved", marks=pytest.mark.slow),
                                          pytest.param("lees-edwards", "resolved", marks=pytest.mark.slow)])
def test_trajectories_are_byte_identical(law, case, scheme):
    """400 steps of a scene with ``Simulation(scene)`` and ``Simulation(scene, engine="compiled")``:
    state, contact table (events included), pair cache and restart data, byte for byte."""
    helpers = _compiled_helpers()
    scene = LAW_TRAJECTORIES[case](law, scheme)
    assert scene.law.name == law
    reference = helpers.run_trajectory(scene, False)
    fast = helpers.run_trajectory(scene, True)
    assert fast.forces is refdem.engine.compiled
    helpers.assert_same_simulation(reference, fast)
    assert len(reference.contacts) > 5 and np.any(reference.state.dissipated > 0)


@pytest.mark.parametrize("law", NAMES)
def test_one_rank_parallel_is_bit_identical(law):
    """A Simulation distributed on ``MPI.COMM_SELF`` against the serial run, byte for byte every 100 steps
    (a frictional packing, resolved scheme)."""
    MPI = pytest.importorskip("mpi4py.MPI")
    from parallel import SlabDecomposition

    scene = law_packing(law, n=150)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        serial = refdem.Simulation(scene)
        par = refdem.Simulation(scene, decomposition=SlabDecomposition(MPI.COMM_SELF))
        for step in range(1, 401):
            serial.step()
            par.step()
            if step % 100 == 0:
                view = par.decomposition.gather(par)
                for name in ("position", "velocity", "omega", "force", "torque", "dissipated"):
                    assert getattr(view.state, name).tobytes() == getattr(serial.state, name).tobytes(), (step, name)
                for name in ("i", "j", "overlap", "force_n", "force_t", "spring_t", "loss"):
                    assert getattr(view.contacts, name).tobytes() == getattr(serial.contacts, name).tobytes(), \
                        (step, name)
    assert len(serial.contacts) > 20


# ---------------------------------------------------------------- scene keys and time step
def contact_scene(**contact):
    raw = {"domain": {"size": [10.0, 10.0], "periodic": [True, True]},
           "particles": {"position": [[4.0, 5.0], [5.5, 5.0]], "diameter": 1.0},
           "contact": {"kn": 1e4, "restitution": 0.5, **contact},
           "time": {"dt_over_tc": 0.01, "steps": 1}}
    return refdem.scene_from_dict(raw)


def test_scene_law_key():
    assert contact_scene().law.name == "linear"
    for name in NAMES:
        assert contact_scene(law=name).law.name == name
    with pytest.raises(InputError) as error:
        contact_scene(law="hooke")
    message = str(error.value)
    assert "[contact].law" in message and all(repr(name) in message for name in NAMES) and "\n" not in message
    with pytest.raises(InputError, match=r"\[contact\].reference_overlap belongs to law = 'hertz'"):
        contact_scene(reference_overlap=0.02)
    with pytest.raises(InputError, match=r"\[contact\].gamma_n is not available with law = 'hertz'"):
        refdem.scene_from_dict({"domain": {"size": [10.0, 10.0]},
                                "particles": {"position": [[4.0, 5.0]], "diameter": 1.0},
                                "contact": {"law": "hertz", "kn": 1e4, "gamma_n": 1.0},
                                "time": {"dt": 1e-3, "steps": 1}})
    with pytest.raises(InputError, match=r"\[contact\].reference_overlap must be > 0"):
        contact_scene(law="hertz", reference_overlap=0.0)


def test_hertz_time_step_uses_the_reference_overlap():
    """t_c of the scene is the binary contact time at the speed whose elastic maximum overlap is
    reference_overlap * d; a smaller reference overlap (a slower impact) gives a longer t_c
    (t_c ~ v^(-1/5)) and a larger stable step (omega_0 ~ delta^(1/4))."""
    from refdem.engine.laws import hertz

    scenes = [contact_scene(law="hertz", reference_overlap=x) for x in (0.005, 0.02)]
    m = scenes[0].initial.mass
    m_eff = m[0] * m[1] / (m[0] + m[1])
    for scene, overlap in zip(scenes, (0.005, 0.02)):
        speed = math.sqrt(4.0 * 1e4 * overlap**2.5 / (5.0 * m_eff))
        assert hertz.max_overlap(m_eff, 1e4, speed) == pytest.approx(overlap, rel=1e-12)
        assert scene.time.tc_min == pytest.approx(scene.law.binary_contact_time(m_eff, speed), rel=1e-12)
    assert scenes[0].time.tc_min > scenes[1].time.tc_min
    assert scenes[0].time.stability_limit > scenes[1].time.stability_limit
    ratio = scenes[0].time.stability_limit / scenes[1].time.stability_limit
    assert ratio == pytest.approx(4.0**0.25, rel=1e-9)


def test_linear_law_is_the_contact_law_of_old():
    """``refdem.engine.contact.ContactLaw`` is the linear law; a scene without ``law`` builds it."""
    from refdem.engine.contact import ContactLaw

    law = contact_scene().law
    assert type(law) is ContactLaw and law == copy.copy(law)
