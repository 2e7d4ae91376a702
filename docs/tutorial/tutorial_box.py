"""Shared by the tutorial steps: where figures go, and the small sheared box of steps 2-5."""

import os
import warnings
from pathlib import Path

import numpy as np

#: figures and files of the tutorial (REFDEM_TUTORIAL_OUT, default ./tutorial_out)
OUT = Path(os.environ.get("REFDEM_TUTORIAL_OUT", "tutorial_out"))
OUT.mkdir(parents=True, exist_ok=True)


def pyplot():
    """matplotlib.pyplot with a file backend (the refdem 'plot' extra)."""
    from refdem.analysis.plot import require_matplotlib

    return require_matplotlib()


def save(fig, name):
    """Write a figure into OUT as a PNG with at most 256 colours (small files for the docs)."""
    from refdem.analysis.plot import _save

    fig.set_dpi(80)
    return _save(fig, OUT / name, pyplot(), palette=True)


def box_scene_text(rows=7, per_row=12, strain=0.06, seed=3):
    """A walled shear cell: rows of disks on a triangular lattice of spacing 1 with diameters
    drawn in [0.99, 1.01] (so about half the neighbours touch: a disordered contact network
    from the first step), between rough walls at pressure P = 1, sheared at I = 0.05."""
    rng = np.random.default_rng(seed)
    pos = np.array([[(k + 0.5 + 0.5 * (r % 2)) % per_row, 1.52 + r * np.sqrt(0.75)]
                    for r in range(rows) for k in range(per_row)])
    diameter = rng.uniform(0.99, 1.01, len(pos))
    height = float(pos[:, 1].max()) + 0.51 + 1.0 + 0.01
    listing = ", ".join(f"[{x:.6f}, {y:.6f}]" for x, y in pos)
    return f"""name = "tutorial-box"
[domain]
size = [{float(per_row):.1f}, {height:.6f}]
periodic = [true, false]
[particles]
position = [{listing}]
diameter = [{", ".join(f"{d:.6f}" for d in diameter)}]
[walls]
diameter = 1.0
pressure = 1.0
[contact]
kn = 10000.0
restitution = 0.7
friction = 0.5
[shear]
inertial_number = 0.05
strain = {strain}
[time]
dt_over_tc = 0.04
[output]
every = 40
observe_every = 10
"""


def box_trajectory():
    """Run the box once (about 1400 steps, a few seconds) and return the trajectory path."""
    import refdem
    from refdem.io.h5md import TrajectoryWriter

    path = OUT / "box.h5"
    if path.exists():
        return path
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = refdem.scene_from_text(box_scene_text())
        sim = refdem.Simulation(scene)
        part = path.with_suffix(".part")
        with TrajectoryWriter(part, sim) as writer:
            writer.write_frame(sim, sim.observables())
            sim.run_scene(writer=writer)
    part.replace(path)
    return path
