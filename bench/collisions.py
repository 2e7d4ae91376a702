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

from .scenes import pair_scene, with_dt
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
    from refdem.simulate import Simulation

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
    from refdem.contact import restitution_damping_factor
    from refdem.simulate import Simulation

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
