"""Binary collisions against the exact linear spring-dashpot: two unit disks, head-on, relative speed 1.

:func:`collide` measures the restitution and the contact time of one collision at a given
t_c/dt and impact phase (the fraction of a step at which the contact starts);
:func:`restitution_at_step` one collision at a given omega_0 dt, the time-step guard bypassed.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from refdem.errors import SimulationError

from .scenes import pair_scene, quiet_scene, time_keys, with_dt
from .timing import cpu

#: t_c/dt of the collision sweeps
RATIOS = (10, 20, 50, 100, 200)
#: coefficients of restitution of the collision sweeps
RESTITUTIONS = (0.3, 0.5, 0.7, 0.9)

#: one measured collision: restitution, steps that ended in contact, contact duration, exact t_c, dt, CPU s
Collision = namedtuple("Collision", "restitution steps_in_contact duration tc dt cpu")


def collide(restitution, ratio, phase, scheme="predicted", engine="reference"):
    """One head-on collision; the contact starts ``phase`` of a step into step 1, at t = phase dt.

    The measured restitution is (v_1x - v_0x) after separation; the measured duration ends
    where the overlap 1 - |x_1 - x_0|, linearly interpolated between the last step with a
    contact and the first without, crosses zero. ``cpu``: CPU seconds of the stepping.
    ``scheme``: [time] keys or a dashpot-velocity name (:func:`bench.scenes.time_keys`)."""
    from refdem.engine.simulate import Simulation

    dt = pair_scene(restitution, ratio, 0.0, scheme).time.dt
    # after the drift of step 1 the gap has shrunk by dt (relative speed 1)
    scene = pair_scene(restitution, ratio, phase * dt + 1e-13, scheme)
    sim = Simulation(scene, engine=engine)
    in_contact, touched, previous, end = 0, False, None, None
    t0 = cpu()
    for _ in range(int(4 * ratio) + 20):
        sim.step()
        overlap = 1.0 - abs(sim.state.position[1, 0] - sim.state.position[0, 0])
        if len(sim.contacts):
            in_contact += 1
            touched = True
        elif touched:
            end = sim.state.time - dt + dt * previous / (previous - overlap)
            break
        previous = overlap
    seconds = cpu() - t0
    if end is None or len(sim.contacts):
        raise RuntimeError(f"collision e={restitution} t_c/dt={ratio} phase={phase} did not complete")
    v = sim.state.velocity
    return Collision(float(v[1, 0] - v[0, 0]), in_contact, end - phase * dt, scene.time.tc_min, dt, seconds)


def restitution_at_step(restitution, w0dt, scheme, max_steps=400, engine="reference"):
    """Restitution of one head-on collision (phase 0) at omega_0 dt = ``w0dt``, the guard bypassed.

    Returns the measured e, or "diverged" (|v| > 1e3, non-finite, or refdem stopped the run as
    unstable) or "stuck" (still in contact after ``max_steps`` steps)."""
    from refdem.engine.contact import restitution_damping_factor
    from refdem.engine.simulate import Simulation

    c = restitution_damping_factor(restitution)
    tc_w0 = math.pi / math.sqrt(1 - c * c)  # t_c omega_0
    scene = pair_scene(restitution, 50, 0.0, scheme)
    dt = (1.0 / (tc_w0 / w0dt)) * scene.time.tc_min  # as dt_over_tc = w0dt / tc_w0
    sim = Simulation(with_dt(scene, dt), engine=engine)
    with np.errstate(all="ignore"):
        for _ in range(max_steps):
            try:
                sim.step()
            except SimulationError:  # refdem's own instability check stopped it
                return "diverged"
            v = sim.state.velocity
            if not np.all(np.isfinite(v)) or np.abs(v).max() > 1e3:
                return "diverged"
    if len(sim.contacts):
        return "stuck"
    return float(v[1, 0] - v[0, 0])


# ----------------------------------------------------------------------------- oblique impacts
#: one measured oblique collision: normal and tangential restitution, rebound spin, share of the
#: contact steps with the Coulomb cap active, steps that ended in contact, dt, CPU s
Oblique = namedtuple("Oblique", "e_n e_t omega sliding_fraction steps_in_contact dt cpu")

#: kt/kn and tangential damping eta_t/eta_n of the oblique impacts
OBLIQUE_CONTACT = {"kt_over_kn": 2 / 7, "tangential_damping": 0.5}


def oblique_scene(restitution, friction, angle, ratio, gap, scheme="predicted", kn=1e4):
    """Two unit disks (density 1, no spin) that touch at impact angle ``angle`` (degrees, between
    the relative velocity and the normal) after travelling ``gap`` at relative speed 1.

    Disk 0 at (4, 5) moves at (0.5, 0), disk 1 at (4 + cos a + gap, 5 + sin a) at (-0.5, 0):
    they touch with normal n = (cos a, sin a), v_n = -cos a, v_t = sin a."""
    return quiet_scene(oblique_scene_dict(restitution, friction, angle, ratio, gap, scheme, kn))


def oblique_scene_dict(restitution, friction, angle, ratio, gap, scheme="predicted", kn=1e4) -> dict:
    """The scene of :func:`oblique_scene` as nested dicts (the parsed TOML), to write out."""
    a = math.radians(angle)
    raw = {
        "domain": {"size": [10.0, 10.0], "periodic": [True, True]},
        "particles": {"position": [[4.0, 5.0], [4.0 + math.cos(a) + gap, 5.0 + math.sin(a)]],
                      "velocity": [[0.5, 0.0], [-0.5, 0.0]], "diameter": 1.0},
        "contact": {"kn": kn, "restitution": restitution, "friction": friction, **OBLIQUE_CONTACT},
        "time": {"dt_over_tc": 1.0 / ratio, "steps": 1, **time_keys(scheme)},
        "output": {"every": 1},
    }
    return raw


def rebound(d, dv, omega, angle, radius=0.5):
    """(e_n, e_t, omega') of a pair in free flight after an impact at ``angle`` (relative speed 1).

    ``d`` = x_1 - x_0 and ``dv`` = v_1 - v_0 in free flight, ``omega`` the spins: the exit
    normal is where the free-flight line d + s dv crosses |d| = 2R (the root s <= 0 nearest
    the present), e_n = -v_n'/v_n and e_t = -v_t'/v_t with the contact-point slip
    v_t = dv.t - R(omega_0 + omega_1) (lever arms R at zero overlap); omega' the spin of disk 0."""
    a = float(dv @ dv)
    b = float(d @ dv)
    c = float(d @ d) - (2 * radius) ** 2
    s = (-b + math.sqrt(max(b * b - a * c, 0.0))) / a if a > 0 else 0.0
    n = (d + s * dv) / (2 * radius)
    v_n = float(dv @ n)
    v_t = float(dv[1] * n[0] - dv[0] * n[1]) - radius * float(omega[0] + omega[1])
    a = math.radians(angle)
    return -v_n / -math.cos(a), -v_t / math.sin(a), float(omega[0])


def oblique_collide(restitution, friction, angle, ratio, phase, scheme="predicted", engine="reference", kn=1e4):
    """One oblique collision at t_c/dt = ``ratio``; the contact starts ``phase`` of a step into step 1.

    Stepped until the first step without contact after the collision; returns an
    :data:`Oblique` (the rebound measured by :func:`rebound` from that free-flight state)."""
    from refdem.engine.simulate import Simulation

    dt = oblique_scene(restitution, friction, angle, ratio, 0.0, scheme, kn).time.dt
    # after the drift of step 1 the gap has shrunk by dt (relative speed 1, along x)
    scene = oblique_scene(restitution, friction, angle, ratio, phase * dt + 1e-13, scheme, kn)
    sim = Simulation(scene, engine=engine)
    in_contact = sliding = 0
    touched = False
    t0 = cpu()
    for _ in range(int(4 * ratio) + 20):
        sim.step()
        if len(sim.contacts):
            in_contact += 1
            sliding += int(sim.contacts.sliding[0])
            touched = True
        elif touched:
            break
    seconds = cpu() - t0
    if not touched or len(sim.contacts):
        raise RuntimeError(f"oblique collision e={restitution} mu={friction} angle={angle} t_c/dt={ratio} "
                           f"phase={phase} did not complete")
    s = sim.state
    e_n, e_t, omega = rebound(s.position[1] - s.position[0], s.velocity[1] - s.velocity[0], s.omega, angle)
    return Oblique(e_n, e_t, omega, sliding / in_contact, in_contact, dt, seconds)


def sticking_reference(restitution, angle, kn=1e4, rtol=1e-12, atol=1e-14, vertex=True):
    """(e_n, e_t, omega') of an oblique impact that sticks throughout, from the equations refdem
    discretises, integrated by ``scipy.integrate.solve_ivp`` (DOP853) to ``rtol``.

    ``vertex``: the Coulomb cap mu |F_n| of any finite mu vanishes where F_n passes through zero
    (the dashpot's tension near the end of the contact), so there the tangential force is 0: the
    spring is reset onto the cone's vertex, xi = -eta_t v_t / kt, and the contact sticks again at
    once (the cap then grows at mu |dF_n/dt|). ``vertex=False``: no cap at all (mu infinite).

    Two unit disks (m = pi/4, I = m R^2/2), relative coordinate d = x_1 - x_0, touching at
    t = 0 with d = (cos a, sin a), dv = (-1, 0), no spin, spring xi = 0. While in contact
    (delta = 1 - |d| > 0; n = d/|d|, t = (-n_y, n_x), lever arms R - delta/2):
    F_n = kn delta - eta_n v_n, F_t = -kt xi - eta_t v_t (no Coulomb cap), d'' = (F_n n +
    F_t t)/m_eff, omega_k' = -F_t (R - delta/2)/I, xi' = v_t. The exact ODE of refdem's
    continuous model: the normal direction turns and the lever arms vary with the overlap, so
    the tangential motion is not the frozen-arm oscillator m_t xi'' + eta_t xi' + kt xi = 0 of
    the text (that one is exact only to first order in delta/R and in the turn of n).
    Ends at delta = 0; returns :func:`rebound` of the exit state."""
    from scipy.integrate import solve_ivp

    from refdem.engine.laws.linear import normal_damping_coefficient

    radius = 0.5
    mass = math.pi * radius**2
    inertia = 0.5 * mass * radius**2
    m_eff = 0.5 * mass
    eta_n = float(normal_damping_coefficient(kn, m_eff, restitution=restitution))
    eta_t = OBLIQUE_CONTACT["tangential_damping"] * eta_n
    kt = OBLIQUE_CONTACT["kt_over_kn"] * kn

    def rhs(_, y):
        d_x, d_y, v_x, v_y, w_0, w_1, xi = y
        r = math.hypot(d_x, d_y)
        n_x, n_y = d_x / r, d_y / r
        delta = 2 * radius - r
        arm = radius - 0.5 * delta
        v_n = v_x * n_x + v_y * n_y
        v_t = v_y * n_x - v_x * n_y - arm * (w_0 + w_1)
        f_n = kn * delta - eta_n * v_n
        f_t = -kt * xi - eta_t * v_t
        f_x, f_y = f_n * n_x - f_t * n_y, f_n * n_y + f_t * n_x
        torque = -f_t * arm / inertia
        return [v_x, v_y, f_x / m_eff, f_y / m_eff, torque, torque, v_t]

    def separated(_, y):
        return math.hypot(y[0], y[1]) - 2 * radius

    def normal_force(_, y):
        r = math.hypot(y[0], y[1])
        return kn * (2 * radius - r) - eta_n * (y[2] * y[0] + y[3] * y[1]) / r

    def slip(y):
        r = math.hypot(y[0], y[1])
        n_x, n_y = y[0] / r, y[1] / r
        return y[3] * n_x - y[2] * n_y - (radius - 0.5 * (2 * radius - r)) * (y[4] + y[5])

    separated.terminal, separated.direction = True, 1.0
    normal_force.terminal, normal_force.direction = True, -1.0
    a = math.radians(angle)
    y0 = [2 * radius * math.cos(a), 2 * radius * math.sin(a), -1.0, 0.0, 0.0, 0.0, 0.0]
    tc = math.pi / math.sqrt(kn / m_eff - (eta_n / (2 * m_eff)) ** 2)
    events = [separated, normal_force] if vertex else [separated]
    sol = solve_ivp(rhs, (0.0, 3 * tc), y0, method="DOP853", rtol=rtol, atol=atol, events=events)
    if vertex and sol.status == 1 and len(sol.t_events[1]):
        # F_n = 0: the spring onto the vertex of the cone, then on to the separation
        y = np.array(sol.y_events[1][0])
        y[6] = -eta_t * slip(y) / kt
        start = sol.t_events[1][0]
        sol = solve_ivp(rhs, (start, start + 3 * tc), y, method="DOP853", rtol=rtol, atol=atol, events=separated)
    if sol.status != 1 or not len(sol.t_events[0]):
        raise RuntimeError(f"the sticking reference (e={restitution}, angle={angle}) did not separate")
    y = sol.y_events[0][0]
    return rebound(y[0:2], y[2:4], y[4:6], angle)


def frozen_arm_rebound(restitution, angle, kn=1e4, vertex=True):
    """(e_n, e_t, omega') of a no-slip impact with the lever arms frozen at R and the normal
    frozen at its first-touch direction: the limit of :func:`sticking_reference` for
    delta/R -> 0 (kn -> infinity).

    The normal motion is the damped oscillator of the head-on collision (e_n = e, duration
    t_c). A tangential force F changes the contact-point slip at the rate F (1/m_eff + R^2/I_0
    + R^2/I_1) = F/m_t, m_t = m/6 for two equal solid disks, so the spring obeys m_t xi'' +
    eta_t xi' + kt xi = 0 from xi = 0, xi' = v_t = sin a, for the time t_c: e_t = -xi'(t_c)/xi'(0),
    and the tangential impulse m_t (v_t' - v_t) gives omega' = (1 + e_t) sin(a) / (3R).

    ``vertex`` (as :func:`sticking_reference`): at t_0, where F_n = kn delta + eta_n delta' passes
    zero, tan(w t_0) = -eta_n w / (kn - eta_n beta_n) with t_0 in (t_c/2, t_c), the spring is reset
    to xi = -eta_t xi'(t_0) / kt and the oscillator goes on from there to t_c."""
    from refdem.engine.laws.linear import binary_contact_time, normal_damping_coefficient

    radius = 0.5
    mass = math.pi * radius**2
    m_eff, m_t = 0.5 * mass, mass / 6
    eta_n = float(normal_damping_coefficient(kn, m_eff, restitution=restitution))
    tc = float(binary_contact_time(kn, m_eff, eta_n))
    beta = OBLIQUE_CONTACT["tangential_damping"] * eta_n / (2 * m_t)
    omega = math.sqrt(OBLIQUE_CONTACT["kt_over_kn"] * kn / m_t - beta**2)
    eta_t, kt = OBLIQUE_CONTACT["tangential_damping"] * eta_n, OBLIQUE_CONTACT["kt_over_kn"] * kn

    def flow(x0, u0, t):
        """(xi, xi') after t of m_t xi'' + eta_t xi' + kt xi = 0 from (x0, u0)."""
        c, s_ = math.cos(omega * t), math.sin(omega * t)
        x = math.exp(-beta * t) * (x0 * (c + beta / omega * s_) + u0 * s_ / omega)
        u = math.exp(-beta * t) * (u0 * (c - beta / omega * s_) - x0 * (omega + beta**2 / omega) * s_)
        return x, u

    v0 = math.sin(math.radians(angle))
    if vertex:
        beta_n = eta_n / (2 * m_eff)
        w_n = math.pi / tc
        t0 = (math.pi - math.atan(eta_n * w_n / (kn - eta_n * beta_n))) / w_n
        _, u = flow(0.0, v0, t0)
        _, u = flow(-eta_t * u / kt, u, tc - t0)
    else:
        _, u = flow(0.0, v0, tc)
    e_t = -u / v0
    return restitution, e_t, (1 + e_t) * math.sin(math.radians(angle)) / (3 * radius)
