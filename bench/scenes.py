"""The scenes and packings of the benchmarks (units: small diameter 1, density 1, kn force per length).

* :func:`pair_scene`: two unit disks colliding head-on (binary collisions);
* :func:`gas_scene`: a periodic gas of bidisperse disks placed at random;
* :func:`dense_packing`, :func:`dense_scene`: a jammed periodic packing made with refdem
  only (cached as ``.npz``), and the benchmark scene of it;
* :func:`prepared_cell`, :func:`cell_scene`, :func:`tiled_cell`: the rough-wall shear cell of
  ``refdem scene shear-cell`` prepared once (cached as HDF5), sheared, tiled along x.

``engine`` arguments are those of :class:`refdem.engine.simulate.Simulation`: the packings and
scenes are the same bytes whatever the engine, only the time to make them differs.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import tomllib
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from refdem.io import scene as scene_module
from refdem.engine.neighbours import layer_numbering

from .report import log
from .timing import cpu

#: diameter ratio large : small of the bidisperse packings
SIZE_RATIO = 1.4
#: mean disk area of a 50:50 bidisperse packing, small diameter 1
MEAN_DISK_AREA = 0.5 * (1.0 + SIZE_RATIO**2) * math.pi / 4


def quiet_scene(raw, text="# built by the refdem benchmarks (bench)\n"):
    """scene_from_dict without the t_c/10 warning (the coarse steps are measured on purpose)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scene_module.scene_from_dict(raw, text=text)


def with_dt(scene, dt):
    """The same scene with another time step, *bypassing the validator's stability guard*."""
    return replace(scene, time=replace(scene.time, dt=float(dt)))


def time_keys(scheme) -> dict:
    """``[time]`` keys of a scheme: a dashpot-velocity name ("predicted", "half-step": the plain
    velocity Verlet of that variant) or a dict of keys, taken as it is."""
    if isinstance(scheme, dict):
        return dict(scheme)
    return {"dashpot_velocity": scheme, "scheme": "plain"}


def schemes():
    """(label, [time] keys) of the schemes compared: "resolved", "plain/predicted", "plain/half-step"."""
    return [("resolved", {"scheme": "resolved"}), ("plain/predicted", time_keys("predicted")),
            ("plain/half-step", time_keys("half-step"))]


def pair_scene(restitution, ratio, gap, scheme="predicted", kn=1e4):
    """Two unit disks 1 apart plus ``gap``, approaching head-on at relative speed 1, frictionless."""
    raw = {
        "domain": {"size": [10.0, 10.0], "periodic": [True, True]},
        "particles": {"position": [[4.0, 5.0], [5.0 + gap, 5.0]], "velocity": [[0.5, 0.0], [-0.5, 0.0]],
                      "diameter": 1.0},
        "contact": {"kn": kn, "restitution": restitution},
        "time": {"dt_over_tc": 1.0 / ratio, "steps": 1, **time_keys(scheme)},
        "output": {"every": 1},
    }
    return quiet_scene(raw)


def gas_scene(n=200, area_fraction=0.55, friction=0.5, restitution=0.6, ratio=50, scheme="predicted", steps=1,
              speed=1.0, seed=1, kn=1e4, kt_over_kn=2 / 7, size_ratio=SIZE_RATIO, fraction_large=None):
    """A periodic gas of n bidisperse disks placed at random (the damped gas of tests/test_conservation.py)."""
    large = 0.5 if fraction_large is None else fraction_large
    disk_area = n * math.pi / 4 * ((1 - large) + large * size_ratio**2)
    side = float(np.sqrt(disk_area / area_fraction))
    particles = {"count": n, "size_ratio": size_ratio, "speed": speed, "seed": seed}
    if fraction_large is not None:
        particles["fraction_large"] = fraction_large
    raw = {
        "domain": {"size": [side, side], "periodic": [True, True]},
        "particles": particles,
        "contact": {"kn": kn, "restitution": restitution, "friction": friction,
                    "kt_over_kn": kt_over_kn if friction > 0 else 0.0},
        "time": {"dt_over_tc": 1.0 / ratio, "steps": steps, **time_keys(scheme)},
    }
    return quiet_scene(raw)


def energy_terms(sim):
    """(kinetic + rotational + elastic energy, dissipated energy) of the current frame."""
    obs = sim.observables()
    return obs["kinetic_energy"] + obs["rotational_energy"] + obs["elastic_energy_physical"], obs["dissipated_energy"]


def relax(position, diameter, box, steps, seed, ratio=20, restitution=0.1, engine="reference"):
    """Run refdem on a listed packing: frictionless, strongly damped, starting at rest.

    Returns (position (n, 2), largest overlap, number of contacts) after ``steps`` steps."""
    from refdem.engine.simulate import Simulation

    raw = {
        "domain": {"size": list(box), "periodic": [True, True]},
        "particles": {"position": position.tolist(), "diameter": diameter.tolist(), "overlap_tolerance": 1.0},
        "contact": {"kn": 1e4, "restitution": restitution},
        "time": {"dt_over_tc": 1.0 / ratio, "steps": steps},
        "seed": seed,
    }
    sim = Simulation(quiet_scene(raw), engine=engine)
    sim.run(steps)
    overlap = sim.contacts.overlap
    return sim.state.position.copy(), (float(overlap.max()) if len(overlap) else 0.0), len(overlap)


def dense_packing(n, area_fraction=0.80, seed=1, cache=None, log=sys.stderr, engine="reference"):
    """A random periodic packing of n bidisperse disks (1 : 1.4, 50:50) at ``area_fraction``.

    Made with refdem only: the built-in generator places the disks at random without
    overlaps at area fraction 0.5 (random sequential addition); then the coordinates and the
    box are shrunk affinely in stages (0.55, 0.60, ..., 0.75, 0.78, 0.80, 0.82, 0.84, up to the
    target), each stage followed by 300 steps of the engine itself (frictionless, e = 0.1,
    dt = t_c/20, starting at rest) to push the overlaps apart, and 1000 more steps at the end.
    For n >= 50000 the packing of n/4 disks is tiled 2 x 2 (the generator needs about 1 ms
    per disk). Cached as ``refdem_dense_layers_<n>_<phi>_<seed>.npz`` in ``cache``; ``log``: the
    stream of the progress lines.

    Returns (position (n, 2), diameter (n,), box (2,), info dict).
    """
    path = None
    if cache is not None:
        path = Path(cache) / f"refdem_dense_layers_{n}_{area_fraction:.3f}_{seed}.npz"
        if path.exists():
            data = np.load(path)
            return data["position"], data["diameter"], tuple(data["box"]), json.loads(str(data["info"]))
    t0 = time.perf_counter()
    if n >= 50_000:
        if n % 4:
            raise ValueError("tiled packings need n divisible by 4")
        tile, d_tile, box_tile, info = dense_packing(n // 4, area_fraction, seed, cache, log, engine)
        position, diameter, box = tile_periodic(tile, d_tile, box_tile, 2, 2)
        position, worst, contacts = relax(position, diameter, box, 1000, seed, engine=engine)
        info = dict(info, tiled="2x2 copies of the n/4 packing, then 1000 relaxation steps")
    else:
        side = float(np.sqrt(n * MEAN_DISK_AREA / 0.5))
        raw = {"domain": {"size": [side, side]},
               "particles": {"count": n, "size_ratio": SIZE_RATIO, "seed": seed},
               "contact": {"kn": 1e4, "restitution": 0.1}, "time": {"dt_over_tc": 0.05, "steps": 1}}
        initial = quiet_scene(raw).initial
        position, diameter = initial.position.copy(), 2.0 * initial.radius
        box = (side, side)
        phi = 0.5
        stages = [phi for phi in (0.55, 0.60, 0.65, 0.70, 0.75, 0.78, 0.80, 0.82, 0.84) if phi < area_fraction - 1e-9]
        for target in stages + [area_fraction]:
            scale = math.sqrt(phi / target)
            box = (box[0] * scale, box[1] * scale)
            position = np.mod(position * scale, box)  # rounding can land exactly on the edge
            position[position >= np.array(box)] = 0.0
            phi = target
            position, worst, contacts = relax(position, diameter, box, 300 if target < area_fraction else 1300, seed,
                                              engine=engine)
            print(f"    n={n} phi={target:.2f}: largest overlap {worst:.3g}, {contacts} contacts", file=log)
        info = {"made": "random sequential addition at 0.5, affine compression in stages, engine relaxation"}
    info.update(n=n, area_fraction=float(np.sum(np.pi * diameter**2 / 4) / (box[0] * box[1])),
                largest_overlap_after_relaxation=worst, contacts_after_relaxation=contacts,
                seconds=time.perf_counter() - t0)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, position=position, diameter=diameter, box=np.array(box), info=json.dumps(info))
    return position, diameter, box, info


def tile_periodic(position, diameter, box, nx, ny, numbering="layers"):
    """nx x ny copies of a periodic packing: (position, diameter, box), numbered layer by layer along x
    as refdem's generator numbers its disks (``numbering="layers"``; ``"tiles"``: tile after tile;
    ``"random"``: a random order, seed 1)."""
    lx, ly = box
    position = np.concatenate([position + np.array([a * lx, b * ly]) for a in range(nx) for b in range(ny)])
    diameter = np.tile(diameter, nx * ny)
    order = renumbering(position, diameter, numbering)
    return position[order], diameter[order], (nx * lx, ny * ly)


#: the numberings of :func:`tile_periodic` (``refdem bench throughput --sweep --numbering``)
NUMBERINGS = ("layers", "tiles", "random")


def renumbering(position, diameter, numbering="layers"):
    """The permutation that gives the disks the numbering ``numbering`` (:data:`NUMBERINGS`)."""
    if numbering == "layers":
        return layer_numbering(position, diameter)
    if numbering == "random":
        return np.random.default_rng(1).permutation(len(diameter))
    if numbering == "tiles":
        return np.arange(len(diameter))
    raise ValueError(f"numbering {numbering!r}: one of {', '.join(NUMBERINGS)}")


def dense_scene(position, diameter, box, friction, speed=1.0, seed=2, ratio=50, restitution=0.7, shear_rate=None,
                scheme=None):
    """The benchmark scene of a listed periodic packing: random velocities of magnitude ``speed``
    (zero total momentum), e = 0.7, kn = 1e4, dt = t_c/50, skin 0.3 (the defaults of refdem's
    default scene), frictional (mu = ``friction``, kt/kn = 2/7) or frictionless; with
    ``shear_rate`` a Lees-Edwards box sheared at that rate. ``scheme``: [time] keys (default:
    refdem's default scheme)."""
    return quiet_scene(dense_scene_dict(position, diameter, box, friction, speed, seed, ratio, restitution, shear_rate,
                                        scheme))


def dense_scene_dict(position, diameter, box, friction, speed=1.0, seed=2, ratio=50, restitution=0.7,
                     shear_rate=None, scheme=None) -> dict:
    """The scene of :func:`dense_scene` as nested dicts (the parsed TOML), to change or write out."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0.0, 2.0 * np.pi, len(diameter))
    velocity = speed * np.column_stack([np.cos(angle), np.sin(angle)])
    mass = diameter**2
    velocity -= (mass[:, None] * velocity).sum(axis=0) / mass.sum()
    raw = {
        "domain": {"size": list(box), "periodic": [True, True]},
        "particles": {"position": position.tolist(), "diameter": diameter.tolist(), "velocity": velocity.tolist(),
                      "overlap_tolerance": 1.0},
        "contact": {"kn": 1e4, "restitution": restitution, "friction": friction,
                    "kt_over_kn": 2 / 7 if friction > 0 else 0.0},
        "time": {"dt_over_tc": 1.0 / ratio, "steps": 1, **({} if scheme is None else time_keys(scheme))},
    }
    if shear_rate is not None:
        raw["shear"] = {"shear_rate": shear_rate}
    return raw


# --------------------------------------------------------------------------- the small shear cell
def cell_arguments(**kw):
    """The arguments of ``refdem scene shear-cell`` with its defaults, some replaced."""
    from refdem.cli.scene import DEFAULTS

    base = dict(DEFAULTS, inertial_number=None, savage_number=None, width=None, from_packing=None, prepare_only=False)
    base.update(kw)
    return argparse.Namespace(**base)


def prepared_cell(n, width, cache, max_steps=None, engine="reference"):
    """A rough-wall packing of ``n`` disks (cell width ``width``; None: the generator's default)
    prepared under P by ``refdem scene shear-cell --prepare-only`` and ``refdem run --engine
    ENGINE`` (at most ``max_steps`` preparation steps if given), cached as an HDF5 file in
    ``cache``; returns its path."""
    from refdem.cli.main import main
    from refdem.cli.scene import shear_cell_toml

    name = f"refdem_bench_cell_{n}_{'auto' if width is None else format(width, 'g')}_{max_steps or 'full'}.h5"
    path = Path(cache) / name
    if path.exists():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    text = shear_cell_toml(cell_arguments(n=n, width=width, prepare_only=True))
    if max_steps is not None:
        text = text.replace("[prepare]", f"[prepare]\nmax_steps = {int(max_steps)}", 1)
    toml = path.with_suffix(f".{os.getpid()}.toml")
    part = path.with_suffix(f".{os.getpid()}.part.h5")
    toml.write_text(text)
    log(f"refdem bench: preparing a {n}-disk rough-wall packing (once; cached as {path})")
    t0 = cpu()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        status = main(["run", str(toml), "-o", str(part), "--quiet", "--engine", engine])
    toml.unlink()
    if status != 0:
        raise RuntimeError(f"preparing the shear-cell packing failed (exit status {status})")
    os.replace(part, path)
    log(f"refdem bench: packing ready ({cpu() - t0:.1f} s CPU)")
    return path


def cell_scene(packing, n, width, keys=None, dt=None, steps=1, inertial_number=1e-2):
    """The rough-wall shear scene starting from ``packing`` at inertial number I, with ``[time]``
    keys ``keys`` and a given ``dt`` (default: the generator's t_c/25) and number of steps."""
    from refdem.cli.scene import shear_cell_toml

    raw = tomllib.loads(shear_cell_toml(cell_arguments(n=n, width=width, from_packing=str(packing),
                                                       inertial_number=inertial_number)))
    raw["shear"].pop("strain", None)
    timing = {"dt": dt} if dt is not None else {"dt_over_tc": raw["time"]["dt_over_tc"]}
    raw["time"] = {**timing, "steps": int(steps), **(keys or {})}
    raw["output"] = {"every": max(1, int(steps))}
    return quiet_scene(raw)


def tiled_cell(scene, tiles):
    """``tiles`` copies of a rough-wall shear scene side by side along x (the flow direction).

    The particles of the packing (and the wall rows, which repeat with L_x) are copied at
    offsets k L_x; free particles first (numbered in layers along x), then the bottom row, then the top
    row. The scene is
    built directly (not validated again) and starts the shear from these positions, without
    the packing's contact history."""
    from refdem.engine.boundary import Box
    from refdem.engine.state import BOTTOM_WALL, FREE, TOP_WALL, disk_state

    s = scene.initial
    lx, ly = scene.box.size
    parts = {label: np.nonzero(s.wall == label)[0] for label in (FREE, BOTTOM_WALL, TOP_WALL)}
    rows = [(label, parts[label], k) for label in (FREE, BOTTOM_WALL, TOP_WALL) for k in range(tiles)]
    position = np.concatenate([s.position[idx] + np.array([k * lx, 0.0]) for _, idx, k in rows])
    velocity = np.concatenate([s.velocity[idx] for _, idx, _ in rows])
    omega = np.concatenate([s.omega[idx] for _, idx, _ in rows])
    diameter = np.concatenate([2.0 * s.radius[idx] for _, idx, _ in rows])
    wall = np.concatenate([np.full(len(idx), label, dtype=np.int8) for label, idx, _ in rows])
    mass = np.concatenate([s.mass[idx] for _, idx, _ in rows])
    free = tiles * len(parts[FREE])  # the free disks numbered in layers along x, as the generator numbers them
    order = np.concatenate([layer_numbering(position[:free], diameter[:free]), np.arange(free, len(diameter))])
    position, velocity, omega, diameter, wall, mass = (a[order] for a in (position, velocity, omega, diameter, wall,
                                                                          mass))
    state = disk_state(position, diameter, 1.0, velocity, omega, wall)
    state.mass = mass
    state.inertia = 0.5 * mass * state.radius**2
    walls = scene.walls
    if walls.mass is not None:
        walls = replace(walls, mass=walls.mass * tiles)
    return replace(scene, box=Box(size=(tiles * lx, ly), periodic=scene.box.periodic), initial=state, start=None,
                   walls=walls, name=f"{scene.name}-x{tiles}")
