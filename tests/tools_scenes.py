"""Small scenes and trajectories shared by the tests of export, compare and animate (fast)."""

import warnings
from pathlib import Path

import numpy as np

#: a small walled shear cell without preparation: 72 disks on a jittered triangular lattice,
#: touching each other (overlap ~5e-4) from the start, between rough walls at pressure 1
SMALL_WALLS = """name = "small-walls"
seed = 3

[domain]
size = [12.0, {height!r}]
periodic = [true, false]

[particles]
position = {positions}
diameter = 1.0005

[walls]
diameter = 1.0
pressure = 1.0

[contact]
kn = 10000.0
restitution = 0.7
friction = 0.5
tangential_damping = 0.5

[shear]
inertial_number = 0.05
strain = {strain!r}

[time]
dt_over_tc = 0.04

[output]
every = {every}
observe_every = {observe}
"""


def lattice(rows=6, per_row=12, jitter=1e-3, seed=3):
    """(positions, height of the box) of a jittered triangular lattice above the bottom wall."""
    rng = np.random.default_rng(seed)
    pos = []
    for r in range(rows):
        for k in range(per_row):
            pos.append([k + 0.5 + 0.5 * (r % 2), 1.52 + r * np.sqrt(0.75)])
    pos = np.array(pos) + rng.uniform(-jitter, jitter, (rows * per_row, 2))
    pos[:, 0] = np.mod(pos[:, 0], per_row)
    height = float(pos[:, 1].max()) + 0.5005 + 1.0 + 0.02
    return pos, height


def small_walls_scene(folder, strain=0.02, every=60, observe=20) -> Path:
    pos, height = lattice()
    text = SMALL_WALLS.format(height=round(height, 6), positions="[" + ", ".join(
        f"[{x!r}, {y!r}]" for x, y in pos.tolist()) + "]", strain=strain, every=every, observe=observe)
    path = Path(folder) / "small.toml"
    path.write_text(text)
    return path


def small_walls_trajectory(folder, strain=0.02, every=60, observe=20) -> Path:
    """Run the small walled scene (a few hundred steps) and return its trajectory."""
    from refdem.cli.main import main

    scene = small_walls_scene(folder, strain, every, observe)
    out = Path(folder) / "small.h5"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["run", str(scene), "-o", str(out), "--quiet"]) == 0
    return out


def lees_edwards_scene(folder, steps=200, every=50) -> Path:
    """A fully periodic 8 x 8 cell of touching disks (a triangular lattice, diameters 0.99 to
    1.01) sheared by Lees-Edwards boundaries at rate 0.05."""
    rng = np.random.default_rng(1)
    rows = per_row = 8
    pos = np.array([[(k + 0.5 + 0.5 * (r % 2)) % per_row, (r + 0.5) * np.sqrt(0.75)]
                    for r in range(rows) for k in range(per_row)])
    diameter = rng.uniform(0.99, 1.01, len(pos))
    text = f"""name = "small-lees-edwards"
[domain]
size = [{float(per_row)!r}, {float(rows * np.sqrt(0.75))!r}]
periodic = [true, true]
[particles]
position = [{", ".join(f"[{x!r}, {y!r}]" for x, y in pos.tolist())}]
diameter = [{", ".join(repr(d) for d in diameter.tolist())}]
[contact]
kn = 10000.0
restitution = 0.7
friction = 0.5
[shear]
shear_rate = 0.05
[time]
dt_over_tc = 0.04
steps = {steps}
[output]
every = {every}
"""
    path = Path(folder) / "lees_edwards.toml"
    path.write_text(text)
    return path
