"""An unstable run stops with a message naming the step and the particles, and keeps the last good frame."""

import dataclasses

import numpy as np
import pytest

import refdem
from refdem.errors import SimulationError
from refdem.io.h5md import Trajectory, TrajectoryWriter

from conftest import packing_scene


def unstable_scene(factor):
    """A packing whose step is ``factor`` times the stability limit (the guard bypassed)."""
    scene = packing_scene(n=60, area_fraction=0.5, friction=0.0, restitution=0.9, steps=4000, every=20)
    time = dataclasses.replace(scene.time, dt=factor * scene.time.stability_limit)
    return dataclasses.replace(scene, time=time)


def test_blow_up_stops_and_keeps_the_last_good_frame(tmp_path):
    scene = unstable_scene(1.5)
    sim = refdem.Simulation(scene)
    out = tmp_path / "blow.h5"
    writer = TrajectoryWriter(out, sim)
    with pytest.raises(SimulationError) as info:
        sim.run(scene.time.steps, writer=writer, check_every=7)
    writer.close()
    message = str(info.value)
    assert "unstable at step" in message and "particles [" in message
    with Trajectory(out) as traj:
        steps = traj.file["particles/all/position/step"][:]
        last = traj.file["particles/all/position/value"][-1]
        restart = traj.restart_data()
    failed_at = int(message.split("unstable at step ")[1].split()[0])
    assert len(steps) >= 1 and steps[-1] < failed_at
    assert np.isfinite(last).all()
    assert np.isfinite(restart["velocity"]).all()
    # the file ends with the newest good state the run saw (a regular check or a frame)
    assert failed_at - steps[-1] <= 20


def test_stable_run_is_not_stopped():
    scene = unstable_scene(0.5)
    sim = refdem.Simulation(scene)
    sim.run(500)
    assert np.isfinite(sim.state.position).all()
