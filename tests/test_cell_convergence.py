"""Second order in a sheared packing (docs/accuracy.md section B): the forces at the start of a
shear and the top wall's predicted velocity, checked by the convergence of a small rough-wall
cell against a fine-step run, and the forces at the switch from the preparation to the shear."""

import copy
import math
import warnings

import numpy as np
import pytest

import bench.accuracy as accuracy
import refdem
from bench.scenes import prepared_cell
from refdem.engine import compiled
from refdem.engine.simulate import Simulation, force_functions
from refdem.cli.scene import shear_cell_toml
from refdem.engine.state import TOP_WALL
from tests.test_shear_cell import cell_args

ENGINE = "compiled" if compiled.available() else "reference"
RESOLVED = {"scheme": "resolved"}
#: t_c/dt of the runs and of the reference (a factor 8 finer than the finest run)
RATIOS, REFERENCE = (20, 40, 80), 640


@pytest.fixture(scope="module")
def packing(tmp_path_factory):
    """A 40-disk rough-wall packing prepared until it is still (about 7 s with numba)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return prepared_cell(40, 8.0, tmp_path_factory.mktemp("cell"), None, ENGINE)


def orders(packing, horizon_tc):
    """Local orders of the RMS final position error between the runs of :data:`RATIOS`."""
    spec = dict(accuracy.ACCURACY["quick"], cell_n=40, cell_width=8.0, horizon_tc=horizon_tc, samples=1)
    tc = accuracy.cell_scene(packing, 40, 8.0).time.tc_min
    reference = accuracy.cell_run(packing, spec, RESOLVED, REFERENCE, tc, ENGINE)
    errors = [accuracy.cell_errors(accuracy.cell_run(packing, spec, RESOLVED, r, tc, ENGINE), reference)
              ["rms_position_error"] for r in RATIOS]
    return [math.log(errors[k] / errors[k + 1]) / math.log(RATIOS[k + 1] / RATIOS[k]) for k in range(len(errors) - 1)]


def test_the_start_of_the_shear_is_second_order(packing):
    """A quarter of a contact time after the walls start moving. With the packing's own last forces (the
    top wall at rest) the first half kick is off by O(dt) and the orders are 1.1."""
    assert min(orders(packing, 0.25)) > 1.8


def test_the_pressure_controlled_wall_is_second_order(packing):
    """Two contact times: the dashpots of the top wall's contacts see its predicted velocity. With the
    half-step velocity of the wall (no Walls.predict) the orders are 1.4 and 1.25."""
    assert min(orders(packing, 2.0)) > 1.8


def forces_now(sim):
    """F(x, v) of the state of ``sim`` as a step of length 0, on a copy of its pair cache."""
    s = sim.state
    forces = force_functions(sim.engine)
    table = forces.evaluate_contacts(sim.box, s.position, s.velocity, s.omega, s.radius, copy.deepcopy(sim.cache),
                                     sim.law, 0.0, s.time, None, None, resolved=False)
    return forces.particle_sums(table, s.radius, s.n, True)


def test_the_switch_to_the_shear_evaluates_the_forces_again():
    """After the preparation the top wall starts moving: the forces the first shear step kicks with are
    those of the new velocities, not those of the last preparation step (the wall at rest)."""
    text = shear_cell_toml(cell_args(n=60, width=10.0, strain=0.002)).replace("[prepare]", "[prepare]\nmax_steps = 3000")
    scene = refdem.scene_from_text(text)
    sim = Simulation(scene, engine=ENGINE)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        while sim.stage == "prepare":
            sim.step()
    assert sim.walls.speed > 0.0
    force, torque = forces_now(sim)
    np.testing.assert_allclose(sim.state.force, force, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sim.state.torque, torque, rtol=1e-12, atol=1e-12)
    # the wall's new speed changes them: the same evaluation with the top wall at rest differs
    top = sim.state.wall == TOP_WALL
    sim.state.velocity[top, 0] = 0.0
    at_rest, _ = forces_now(sim)
    assert np.abs(at_rest - force).max() > 1e-3 * np.abs(force).max()
