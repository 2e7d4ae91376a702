"""Invariants: linear momentum to round-off, energy without drift, energy balance with damping."""

import numpy as np
import pytest

import refdem
from refdem.engine.observe import exact_sum

from conftest import packing_scene


def total_energy(sim, with_dissipated=True):
    obs = sim.observables()
    e = obs["kinetic_energy"] + obs["rotational_energy"] + obs["elastic_energy_physical"]
    return e + obs["dissipated_energy"] if with_dissipated else e


def test_momentum_conserved_to_round_off():
    """500 soft disks (overlapping, kn small) in a periodic box: pair forces are exactly opposite."""
    scene = packing_scene(n=500, area_fraction=0.5, kn=200.0, friction=0.5, speed=2.0, steps=10_000)
    sim = refdem.Simulation(scene)
    s = sim.state
    scale = exact_sum(s.mass * np.hypot(s.velocity[:, 0], s.velocity[:, 1]))
    p0 = np.array([exact_sum(s.mass * s.velocity[:, a]) for a in (0, 1)])
    max_overlap = 0.0
    for _ in range(30):
        sim.run(100)
        p = np.array([exact_sum(s.mass * s.velocity[:, a]) for a in (0, 1)])
        assert np.all(np.abs(p - p0) <= 1e-12 * scale)
        if len(sim.contacts):
            max_overlap = max(max_overlap, float(sim.contacts.overlap.max()))
    assert max_overlap > 0.05  # the disks really are soft and overlapping


@pytest.mark.slow
def test_elastic_energy_has_no_secular_drift():
    """e = 1, friction 0, dt = t_c/50: the total energy fluctuates by < 1e-3 and does not drift over 1e5 steps."""
    scene = packing_scene(n=80, area_fraction=0.5, friction=0.0, restitution=1.0, steps=100_000, speed=1.0)
    sim = refdem.Simulation(scene)
    e0 = total_energy(sim, with_dissipated=False)
    samples = []
    for _ in range(200):
        sim.run(500)
        samples.append(total_energy(sim, with_dissipated=False))
    samples = np.array(samples)
    assert sim.observables()["dissipated_energy"] == 0.0
    assert np.max(np.abs(samples - e0)) / e0 < 1e-3
    # no secular drift beyond the bound: the fitted linear trend over the whole run stays below it.
    # (What remains is a dt^2 discretisation error of the contact start/end kinks: 7e-4 at t_c/50,
    # 1.5e-4 at t_c/100 over the same time; see docs/physics.md.)
    slope = np.polyfit(np.arange(len(samples)), (samples - e0) / e0, 1)[0]
    assert abs(slope * len(samples)) < 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("friction", [0.0, 0.5])
def test_energy_balance_with_damping(friction):
    """kinetic + elastic + dissipated is conserved to 1e-3 relative while most energy is dissipated."""
    scene = packing_scene(n=200, area_fraction=0.55, friction=friction, restitution=0.6, steps=20_000, speed=1.0)
    sim = refdem.Simulation(scene)
    e0 = total_energy(sim)
    worst = 0.0
    for _ in range(40):
        sim.run(500)
        worst = max(worst, abs(total_energy(sim) - e0) / e0)
    assert sim.observables()["dissipated_energy"] > 0.5 * e0
    assert worst < 1e-3
