"""``refdem bench accuracy | stability | throughput``: how accurate, how robust and how fast refdem is.

Each subcommand prints Markdown tables on stdout (progress on stderr), and with
``--json FILE`` writes every number together with the machine, the git state and the
command; ``--quick`` shrinks every case so that the whole subcommand runs in seconds (the
tests use it); ``--plot FIG.png`` (accuracy, stability) draws the figure (needs
matplotlib). Timings are CPU time of this process (:func:`time.process_time`), so they
hold on a shared machine; compare ratios measured in one run. What is measured and the
numbers: ``docs/accuracy.md`` (accuracy, stability) and ``docs/performance.md``
(throughput).

* ``accuracy``: (a) binary collisions against the exact solution, for each integration
  scheme (``[time] scheme`` / ``dashpot_velocity``): worst relative restitution error and
  contact-time error against t_c/dt, CPU time per collision, fitted convergence order;
  (b) a small rough-wall shear cell sheared over a short horizon from one prepared packing,
  RMS position and shear-stress error against a t_c/dt = 400 reference, against CPU time
  (work-precision).
* ``stability``: named stress cases, each with pass/fail, the measured numbers and the
  criterion: the time-step limit of the scene validator (derived in
  :func:`refdem.scene.stiffest_pair`), a long elastic run, size ratio 1:10, friction 10,
  very soft contacts, kt/kn from 0.1 to 1, strongly overlapping initial states, very slow
  shear, and a run forced past the limit (it must stop with a SimulationError).
* ``throughput``: particle-steps per second and peak memory per particle against N for the
  rough-wall shear cell and a Lees-Edwards box on one core, the fitted cost exponent, and the
  speed-ups of skipping what a scene does not need.

The reusable pieces (collisions, dense packings, throughput timing, cProfile breakdown)
are also used by ``bench/bench_core.py``.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import math
import os
import platform
import pstats
import sys
import tempfile
import time
import tomllib
import warnings
from collections import namedtuple
from dataclasses import replace
from pathlib import Path

import numpy as np

from . import scene as scene_module
from .errors import InputError, SimulationError

RATIOS = (10, 20, 50, 100, 200)
RESTITUTIONS = (0.3, 0.5, 0.7, 0.9)
SIZE_RATIO = 1.4
MEAN_DISK_AREA = 0.5 * (1.0 + SIZE_RATIO**2) * math.pi / 4  # 50:50 bidisperse, small diameter 1


# =========================================================================== common pieces
def git_state():
    """Commit of the working tree and whether refdem/ has uncommitted changes (numbers depend on both)."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "refdem"], cwd=root, capture_output=True,
                               text=True).stdout.strip()
    except OSError:
        return {"commit": None, "refdem_modified": None}
    return {"commit": head or None, "refdem_modified": bool(dirty)}


def machine():
    return {"git": git_state(), "python": platform.python_version(), "numpy": np.__version__, "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None}


def quiet_scene(raw, text="# built by refdem.bench\n"):
    """scene_from_dict without the t_c/10 warning (the coarse steps are measured on purpose)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scene_module.scene_from_dict(raw, text=text)


def with_dt(scene, dt):
    """The same scene with another time step, *bypassing the validator's stability guard*."""
    return replace(scene, time=replace(scene.time, dt=float(dt)))


def markdown_table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---:" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def has_scheme_key() -> bool:
    """Whether this refdem knows ``[time] scheme`` (sub-step contact events, "resolved")."""
    return "scheme" in scene_module.SCHEMA["time"]


def time_keys(scheme) -> dict:
    """``[time]`` keys of a scheme: a dashpot-velocity name ("predicted", "half-step": the plain
    velocity Verlet of that variant) or a dict of keys, taken as it is."""
    if isinstance(scheme, dict):
        return dict(scheme)
    return {"dashpot_velocity": scheme, **({"scheme": "plain"} if has_scheme_key() else {})}


def schemes():
    """(label, [time] keys) of the schemes to compare; "resolved" only where refdem has it."""
    found = [("resolved", {"scheme": "resolved"})] if has_scheme_key() else []
    return found + [("plain/predicted", time_keys("predicted")), ("plain/half-step", time_keys("half-step"))]


def cpu():
    return time.process_time()


def progress_bar(total, particles, label):
    from .progress import ProgressBar

    return ProgressBar(total, particles, label=f"refdem bench {label}")


def log(message):
    print(message, file=sys.stderr, flush=True)


def fit_slope(x, y):
    """Least-squares slope of log y against log x (NaN with fewer than two usable points)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = (x > 0) & (y > 0) & np.isfinite(y)
    if np.count_nonzero(keep) < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[keep]), np.log(y[keep]), 1)[0])


# =========================================================================== binary collisions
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


#: one measured collision: restitution, steps that ended in contact, contact duration, exact t_c, dt, CPU s
Collision = namedtuple("Collision", "restitution steps_in_contact duration tc dt cpu")


def collide(restitution, ratio, phase, scheme="predicted"):
    """One head-on collision; the contact starts ``phase`` of a step into step 1, at t = phase dt.

    The measured restitution is (v_1x - v_0x) after separation; the measured duration ends
    where the overlap 1 - |x_1 - x_0|, linearly interpolated between the last step with a
    contact and the first without, crosses zero. ``cpu``: CPU seconds of the stepping."""
    from .simulate import Simulation

    dt = pair_scene(restitution, ratio, 0.0, scheme).time.dt
    # after the drift of step 1 the gap has shrunk by dt (relative speed 1)
    scene = pair_scene(restitution, ratio, phase * dt + 1e-13, scheme)
    sim = Simulation(scene)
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


def restitution_at_step(restitution, w0dt, scheme, max_steps=400):
    """Restitution of one head-on collision (phase 0) at omega_0 dt = ``w0dt``, the guard bypassed.

    Returns the measured e, or "diverged" (|v| > 1e3 or non-finite) or "stuck" (still in
    contact after ``max_steps`` steps)."""
    from .contact import restitution_damping_factor
    from .simulate import Simulation

    c = restitution_damping_factor(restitution)
    tc_w0 = math.pi / math.sqrt(1 - c * c)  # t_c omega_0
    scene = pair_scene(restitution, 50, 0.0, scheme)
    sim = Simulation(with_dt(scene, (1.0 / (tc_w0 / w0dt)) * scene.time.tc_min))  # as dt_over_tc = w0dt / tc_w0
    with np.errstate(all="ignore"):
        for _ in range(max_steps):
            sim.step()
            v = sim.state.velocity
            if not np.all(np.isfinite(v)) or np.abs(v).max() > 1e3:
                return "diverged"
    if len(sim.contacts):
        return "stuck"
    return float(v[1, 0] - v[0, 0])


# =========================================================================== packings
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


def relax(position, diameter, box, steps, seed, ratio=20, restitution=0.1):
    """Run the engine on a listed packing: frictionless, strongly damped, starting at rest."""
    from .simulate import Simulation

    raw = {
        "domain": {"size": list(box), "periodic": [True, True]},
        "particles": {"position": position.tolist(), "diameter": diameter.tolist(), "overlap_tolerance": 1.0},
        "contact": {"kn": 1e4, "restitution": restitution},
        "time": {"dt_over_tc": 1.0 / ratio, "steps": steps},
        "seed": seed,
    }
    sim = Simulation(quiet_scene(raw))
    sim.run(steps)
    overlap = sim.contacts.overlap
    return sim.state.position.copy(), (float(overlap.max()) if len(overlap) else 0.0), len(overlap)


def dense_packing(n, area_fraction=0.80, seed=1, cache=None, log=sys.stderr):
    """A random periodic packing of n bidisperse disks (1 : 1.4, 50:50) at ``area_fraction``.

    Made with refdem only: the built-in generator places the disks at random without
    overlaps at area fraction 0.5 (random sequential addition); then the coordinates and the
    box are shrunk affinely in stages (0.55, 0.60, ..., 0.75, 0.78, 0.80, 0.82, 0.84, up to the
    target), each stage followed by 300 steps of the engine itself (frictionless, e = 0.1,
    dt = t_c/20, starting at rest) to push the overlaps apart, and 1000 more steps at the end.
    For n >= 50000 the packing of n/4 disks is tiled 2 x 2 (the generator needs about 1 ms
    per disk). Cached as ``refdem_dense_<n>_<phi>_<seed>.npz`` in ``cache``.

    Returns (position (n, 2), diameter (n,), box (2,), info dict).
    """
    path = None
    if cache is not None:
        path = Path(cache) / f"refdem_dense_{n}_{area_fraction:.3f}_{seed}.npz"
        if path.exists():
            data = np.load(path)
            return data["position"], data["diameter"], tuple(data["box"]), json.loads(str(data["info"]))
    t0 = time.perf_counter()
    if n >= 50_000:
        if n % 4:
            raise ValueError("tiled packings need n divisible by 4")
        tile, d_tile, box_tile, info = dense_packing(n // 4, area_fraction, seed, cache, log)
        position, diameter, box = tile_periodic(tile, d_tile, box_tile, 2, 2)
        position, worst, contacts = relax(position, diameter, box, 1000, seed)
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
            position, worst, contacts = relax(position, diameter, box, 300 if target < area_fraction else 1300, seed)
            print(f"    n={n} phi={target:.2f}: largest overlap {worst:.3g}, {contacts} contacts", file=log)
        info = {"made": "random sequential addition at 0.5, affine compression in stages, engine relaxation"}
    info.update(n=n, area_fraction=float(np.sum(np.pi * diameter**2 / 4) / (box[0] * box[1])),
                largest_overlap_after_relaxation=worst, contacts_after_relaxation=contacts,
                seconds=time.perf_counter() - t0)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, position=position, diameter=diameter, box=np.array(box), info=json.dumps(info))
    return position, diameter, box, info


def tile_periodic(position, diameter, box, nx, ny):
    """nx x ny copies of a periodic packing: (position, diameter, box)."""
    lx, ly = box
    position = np.concatenate([position + np.array([a * lx, b * ly]) for a in range(nx) for b in range(ny)])
    return position, np.tile(diameter, nx * ny), (nx * lx, ny * ly)


def dense_scene(position, diameter, box, friction, speed=1.0, seed=2, ratio=50, restitution=0.7, shear_rate=None,
                scheme=None):
    """The benchmark scene of a listed periodic packing: random velocities of magnitude ``speed``
    (zero total momentum), e = 0.7, kn = 1e4, dt = t_c/50, skin 0.3 (the defaults of refdem's
    default scene), frictional (mu = ``friction``, kt/kn = 2/7) or frictionless; with
    ``shear_rate`` a Lees-Edwards box sheared at that rate. ``scheme``: [time] keys (default:
    refdem's default scheme)."""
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
    return quiet_scene(raw)


# --------------------------------------------------------------------------- the small shear cell
def cell_arguments(**kw):
    """The arguments of ``refdem scene shear-cell`` with its defaults, some replaced."""
    from .cli_scene import DEFAULTS

    base = dict(DEFAULTS, inertial_number=None, savage_number=None, width=None, from_packing=None, prepare_only=False)
    base.update(kw)
    return argparse.Namespace(**base)


def prepared_cell(n, width, cache, max_steps=None):
    """A rough-wall packing of ``n`` disks prepared under P by ``refdem scene shear-cell --prepare-only``
    and ``refdem run`` (at most ``max_steps`` preparation steps if given), cached as an HDF5 file."""
    from .cli import main
    from .cli_scene import shear_cell_toml

    name = f"refdem_bench_cell_{n}_{width:g}_{max_steps or 'full'}.h5"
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
        status = main(["run", str(toml), "-o", str(part), "--quiet"])
    toml.unlink()
    if status != 0:
        raise RuntimeError(f"preparing the shear-cell packing failed (exit status {status})")
    os.replace(part, path)
    log(f"refdem bench: packing ready ({cpu() - t0:.1f} s CPU)")
    return path


def cell_scene(packing, n, width, keys=None, dt=None, steps=1, inertial_number=1e-2):
    """The rough-wall shear scene starting from ``packing`` at inertial number I, with ``[time]``
    keys ``keys`` and a given ``dt`` (default: the generator's t_c/25) and number of steps."""
    from .cli_scene import shear_cell_toml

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
    offsets k L_x; free particles first, then the bottom row, then the top row. The scene is
    built directly (not validated again) and starts the shear from these positions, without
    the packing's contact history."""
    from .boundary import Box
    from .state import BOTTOM_WALL, FREE, TOP_WALL, disk_state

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
    state = disk_state(position, diameter, 1.0, velocity, omega, wall)
    state.mass = mass
    state.inertia = 0.5 * mass * state.radius**2
    walls = scene.walls
    if walls.mass is not None:
        walls = replace(walls, mass=walls.mass * tiles)
    return replace(scene, box=Box(size=(tiles * lx, ly), periodic=scene.box.periodic), initial=state, start=None,
                   walls=walls, name=f"{scene.name}-x{tiles}")


# =========================================================================== accuracy
ACCURACY = {
    "full": dict(ratios=(5, 10, 20, 50, 100, 200), restitutions=RESTITUTIONS, phases=16,
                 cell_n=256, cell_width=27.0, cell_prepare_steps=None, cell_ratios=(10, 20, 50, 100, 200),
                 reference_ratio=400, horizon_tc=20.0, samples=20, inertial_number=1e-2),
    "quick": dict(ratios=(5, 10, 20), restitutions=(0.3, 0.9), phases=4,
                  cell_n=40, cell_width=8.0, cell_prepare_steps=2000, cell_ratios=(10, 20),
                  reference_ratio=40, horizon_tc=3.0, samples=4, inertial_number=1e-2),
}


def collision_accuracy(keys, ratio, restitutions, phases):
    """Worst errors of head-on collisions at nominal t_c/dt = ``ratio`` for one scheme.

    Per e: ``phases`` start phases k/phases with t_c/dt = ratio exactly (a contact then ends at
    the same phase of a step as it started: the start and end errors partly cancel), and the
    same start phases with t_c/dt = ratio + ((k mod 4) + 1/2)/4 (end phase decorrelated from
    the start, as in a polydisperse packing)."""
    worst_e = worst_t = seconds = 0.0
    count = 0
    per_e = {}
    for e in restitutions:
        errors = []
        for k in range(phases):
            for extra in (0.0, ((k % 4) + 0.5) / 4):
                c = collide(e, ratio + extra, k / phases, keys)
                rel = (c.restitution - e) / e
                errors.append(rel)
                worst_t = max(worst_t, abs(c.duration - c.tc) / c.dt)
                seconds += c.cpu
                count += 1
        per_e[str(e)] = {"worst": max(map(abs, errors)), "mean": float(np.mean(errors))}
        worst_e = max(worst_e, per_e[str(e)]["worst"])
    return {"tc_over_dt": ratio, "worst_restitution_error": worst_e, "worst_contact_time_error_steps": worst_t,
            "cpu_per_collision_s": seconds / count, "collisions": count, "per_restitution": per_e}


def cell_run(packing, spec, keys, ratio, tc):
    """Shear the cell from the packing over ``horizon_tc`` contact times at t_c/dt ~ ``ratio``.

    The horizon is the same physical time for every ratio: steps = samples * ceil(ratio *
    horizon / samples), dt = horizon * t_c / steps. Returns the samples of the wall shear
    stress, the final positions and the CPU time of the steps."""
    from .simulate import Simulation

    samples = spec["samples"]
    per_sample = int(math.ceil(ratio * spec["horizon_tc"] / samples))
    steps = per_sample * samples
    dt = spec["horizon_tc"] * tc / steps
    scene = cell_scene(packing, spec["cell_n"], spec["cell_width"], keys, dt=dt, steps=steps,
                       inertial_number=spec["inertial_number"])
    sim = Simulation(scene)
    stress, seconds = [], 0.0
    for _ in range(samples):
        t0 = cpu()
        sim.run(per_sample)
        seconds += cpu() - t0
        stress.append(sim.observables()["shear_stress_wall"])
    free = sim.state.wall == 0
    return {"tc_over_dt": tc / dt, "steps": steps, "dt": dt, "cpu_s": seconds, "stress": np.array(stress),
            "position": sim.state.position[free].copy(), "length_x": scene.box.size[0]}


def cell_errors(run, reference):
    d = run["position"] - reference["position"]
    d[:, 0] -= run["length_x"] * np.round(d[:, 0] / run["length_x"])
    tau, tau_ref = run["stress"], reference["stress"]
    return {"rms_position_error": float(np.sqrt(np.mean(np.sum(d * d, axis=1)))),
            "shear_stress_error": float(np.sqrt(np.mean((tau - tau_ref) ** 2)) / np.sqrt(np.mean(tau_ref**2)))}


def cmd_accuracy(args):
    spec = dict(ACCURACY["quick" if args.quick else "full"])
    if args.horizon is not None:
        if not args.horizon > 0:
            raise InputError(f"--horizon must be > 0 (contact times), got {args.horizon}")
        spec["horizon_tc"] = args.horizon
    found = schemes()
    note = None if has_scheme_key() else 'scheme "resolved" skipped: this refdem has no [time].scheme key yet'
    if note:
        log(f"refdem bench: {note}")
    results = {"schemes": [label for label, _ in found], "note": note, "collisions": {}, "shear_cell": {}}

    # (a) binary collisions
    rows = []
    total = len(found) * len(spec["ratios"])
    bar = progress_bar(total, 2, "accuracy: collisions")
    done = 0
    for label, keys in found:
        sweep = []
        for ratio in spec["ratios"]:
            r = collision_accuracy(keys, ratio, spec["restitutions"], spec["phases"])
            sweep.append(r)
            rows.append((label, ratio, f"{r['worst_restitution_error']:.2e}", f"{r['worst_contact_time_error_steps']:.3f}",
                         f"{1e3 * r['cpu_per_collision_s']:.2f}",
                         " / ".join(f"{r['per_restitution'][str(e)]['mean']:+.1e}" for e in spec["restitutions"])))
            done += 1
            bar(done, total)
        tail = [r for r in sweep if r["tc_over_dt"] >= 20]
        tail = tail if len(tail) >= 2 else sweep
        order_e = -fit_slope([r["tc_over_dt"] for r in tail], [r["worst_restitution_error"] for r in tail])
        order_t = -fit_slope([r["tc_over_dt"] for r in tail], [r["worst_contact_time_error_steps"] for r in tail])
        results["collisions"][label] = {"keys": keys, "sweep": sweep, "order_restitution": order_e,
                                        "order_contact_time_steps": order_t,
                                        "order_fitted_over": [r["tc_over_dt"] for r in tail]}
    print(f"A. binary collisions (two unit disks, head-on, relative speed 1, kn 1e4): worst |e_meas - e|/e over "
          f"e in {tuple(spec['restitutions'])}, {spec['phases']} start phases, t_c/dt = ratio and ratio + "
          f"((k mod 4) + 1/2)/4 ({2 * spec['phases'] * len(spec['restitutions'])} collisions per row)")
    print(markdown_table(("scheme", "t_c/dt", "worst restitution error", "worst contact-time error [steps]",
                          "CPU ms per collision", "mean (e_meas - e)/e per e"), rows))
    print("\nfitted convergence order (t_c/dt >= 20): " + "; ".join(
        f"{label}: restitution {r['order_restitution']:.2f}, contact time in steps {r['order_contact_time_steps']:.2f}"
        for label, r in results["collisions"].items()))

    # (b) many bodies: the small shear cell
    packing = prepared_cell(spec["cell_n"], spec["cell_width"], args.cache, spec["cell_prepare_steps"])
    probe = cell_scene(packing, spec["cell_n"], spec["cell_width"], inertial_number=spec["inertial_number"])
    tc = probe.time.tc_min
    reference_label, reference_keys = found[0]
    total = len(found) * len(spec["cell_ratios"]) + 1
    bar = progress_bar(total, probe.n, "accuracy: shear cell")
    reference = cell_run(packing, spec, reference_keys, spec["reference_ratio"], tc)
    bar(1, total)
    done = 1
    rows = []
    for label, keys in found:
        runs = []
        for ratio in spec["cell_ratios"]:
            run = cell_run(packing, spec, keys, ratio, tc)
            err = cell_errors(run, reference)
            runs.append({"tc_over_dt": run["tc_over_dt"], "steps": run["steps"], "cpu_s": run["cpu_s"], **err})
            rows.append((label, f"{run['tc_over_dt']:.1f}", run["steps"], f"{err['rms_position_error']:.2e}",
                         f"{err['shear_stress_error']:.2e}", f"{run['cpu_s']:.2f}"))
            done += 1
            bar(done, total)
        order_x = -fit_slope([r["tc_over_dt"] for r in runs], [r["rms_position_error"] for r in runs])
        results["shear_cell"][label] = {"keys": keys, "runs": runs, "order_position": order_x}
    results["shear_cell_setup"] = {
        "n": probe.n, "free": int(np.count_nonzero(probe.initial.wall == 0)), "box": list(probe.box.size),
        "inertial_number": spec["inertial_number"], "tc": tc, "horizon_tc": spec["horizon_tc"],
        "horizon_strain": spec["horizon_tc"] * tc * probe.shear.shear_rate, "samples": spec["samples"],
        "reference": {"scheme": reference_label, "tc_over_dt": reference["tc_over_dt"], "steps": reference["steps"],
                      "cpu_s": reference["cpu_s"]}, "packing": str(packing)}
    setup = results["shear_cell_setup"]
    print(f"\nB. rough-wall shear cell ({setup['free']} disks, L_x = {setup['box'][0]:g}, I = {spec['inertial_number']:g}), "
          f"sheared from one prepared packing for {spec['horizon_tc']:g} t_c (strain {setup['horizon_strain']:.2g}); "
          f"errors against {reference_label} at t_c/dt = {spec['reference_ratio']}: RMS position error (final, in "
          f"small diameters) and RMS wall shear-stress error over {spec['samples']} samples / RMS stress")
    print(markdown_table(("scheme", "t_c/dt", "steps", "RMS position error", "shear-stress error", "CPU s"), rows))
    print("\nfitted order of the RMS position error: " + "; ".join(
        f"{label}: {r['order_position']:.2f}" for label, r in results["shear_cell"].items()))
    results["equal_accuracy"] = equal_accuracy(results["collisions"], spec, args.cache)
    if args.plot:
        plot_accuracy(results, args.plot)
    return results


#: the peer C++ code measured on this machine (docs/background.md sections 3 and 8): one-phase
#: restitution error against t_c/dt, and particle-steps/s on one core
PEER = {"restitution_error": {5: 1.6e-1, 10: 5.7e-2, 20: 2.0e-2, 50: 1.2e-2, 100: 3.8e-3, 1000: 6.3e-4},
        "particle_steps_per_s": {"4000 disks, Lees-Edwards, area fraction 0.80": 15.7e6, "16000 disks": 27e6,
                                 "2090-disk rough-wall shear cell": 25e6}}
#: the accuracy at which run time is compared
TARGET_ERROR = 1e-3


def steps_for_error(ratios, errors, target=TARGET_ERROR):
    """t_c/dt at which the error reaches ``target``: log-log interpolation between the first
    two ratios that bracket it (None if never reached; extrapolated from the last two if the
    finest one is still above)."""
    pairs = sorted(zip(ratios, errors))
    if pairs[0][1] <= target:
        return float(pairs[0][0])
    for (r0, e0), (r1, e1) in zip(pairs, pairs[1:]):
        if e1 <= target:  # the first pair that brackets the target (e0 > target)
            slope = math.log(e1 / e0) / math.log(r1 / r0)
            return float(r0 * (target / e0) ** (1.0 / slope))
    (r0, e0), (r1, e1) = pairs[-2], pairs[-1]
    if e1 <= target:
        return float(r1)
    slope = math.log(e1 / e0) / math.log(r1 / r0)
    return float(r1 * (target / e1) ** (1.0 / slope)) if slope < 0 else None


def equal_accuracy(collisions, spec, cache):
    """F. Run time per simulated collision at restitution error 1e-3, against the peer.

    A particle in a packing spends (t_c/dt) steps per contact time, so the CPU time per
    particle and contact time is (t_c/dt at the target error) / (particle-steps/s). The
    particle-steps/s are measured here on the jammed N = 10^4 periodic packing (10^3 with
    --quick) for each scheme, with the reference force functions and, when numba is
    installed, the compiled ones; the peer's from docs/background.md."""
    from .simulate import Simulation, force_functions

    n = 1000 if spec["phases"] < 16 else 10000
    position, diameter, box, _ = dense_packing(n, 0.85, cache=cache, log=io.StringIO())
    peer_ratio = steps_for_error(list(PEER["restitution_error"]), list(PEER["restitution_error"].values()))
    peer_best = max(PEER["particle_steps_per_s"].values())
    out = {"target_error": TARGET_ERROR, "n": n, "peer": {"tc_over_dt": peer_ratio,
                                                          "particle_steps_per_s": PEER["particle_steps_per_s"],
                                                          "us_per_particle_tc": 1e6 * peer_ratio / peer_best},
           "schemes": {}}
    engines = [("reference", False)] + ([("compiled", True)] if force_functions("auto").__name__.endswith("compiled")
                                        else [])
    rows = []
    for label, result in collisions.items():
        sweep = result["sweep"]
        ratio = steps_for_error([r["tc_over_dt"] for r in sweep], [r["worst_restitution_error"] for r in sweep])
        entry = {"tc_over_dt": ratio, "engines": {}}
        for engine, compiled in engines:
            scene = dense_scene(position, diameter, box, 0.5, speed=0.01, scheme=result["keys"])
            try:
                sim = Simulation(scene, compiled=compiled)
                sim.run(5)
            except NotImplementedError:
                continue
            chunk, times = timed_chunks(sim, 60 if n >= 10000 else 150, 3, cpu)
            rate = n * chunk / min(times)
            us = None if ratio is None else 1e6 * ratio / rate
            entry["engines"][engine] = {"particle_steps_per_s": rate, "us_per_particle_tc": us}
            rows.append((label, engine, "-" if ratio is None else f"{ratio:.0f}", f"{rate / 1e6:.2f}",
                         "-" if us is None else f"{us:.2f}",
                         "-" if us is None else f"{out['peer']['us_per_particle_tc'] / us:.1f}"))
        out["schemes"][label] = entry
    rows.append(("peer C++ code (docs/background.md)", "-", f"{peer_ratio:.0f}", f"{peer_best / 1e6:.1f} (best case)",
                 f"{out['peer']['us_per_particle_tc']:.2f}", "1.0"))
    print(f"\nF. equal accuracy (docs/accuracy.md section F): CPU time per particle and contact time at worst restitution error {TARGET_ERROR:g} "
          f"(t_c/dt needed, from A; particle-steps/s of the jammed frictional N = {n} packing, this machine, one core)")
    print(markdown_table(("scheme", "force functions", "t_c/dt for 1e-3", "M particle-steps/s",
                          "us per particle per t_c", "peer time / this time"), rows))
    return out


def plot_accuracy(results, path):
    plt = pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4.2))
    for label, r in results["collisions"].items():
        sweep = r["sweep"]
        left.loglog([1e3 * s["cpu_per_collision_s"] for s in sweep], [s["worst_restitution_error"] for s in sweep],
                    "o-", label=label)
        for s in sweep:
            left.annotate(f"{s['tc_over_dt']}", (1e3 * s["cpu_per_collision_s"], s["worst_restitution_error"]),
                          fontsize=7, xytext=(3, 3), textcoords="offset points")
    left.set_xlabel("CPU ms per collision")
    left.set_ylabel("worst relative restitution error")
    left.set_title("binary collisions (labels: t_c/dt)")
    left.legend()
    for label, r in results["shear_cell"].items():
        runs = r["runs"]
        right.loglog([x["cpu_s"] for x in runs], [x["rms_position_error"] for x in runs], "o-", label=label)
    right.set_xlabel("CPU s")
    right.set_ylabel("RMS position error [d]")
    right.set_title(f"shear cell, {results['shear_cell_setup']['horizon_tc']:g} t_c")
    right.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    log(f"refdem bench: figure written to {path}")


def pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("--plot needs matplotlib, which is not installed (pip install matplotlib, or "
                         "pip install -e '.[plot]')") from None
    return plt


# =========================================================================== stability
def step_limit(restitution, dashpot_velocity, friction=0.0, kt_over_kn=2 / 7, tangential_damping=0.5):
    """(dt_max / t_c, mode text) of the guard for a bidisperse gas with these contact parameters."""
    raw = {"domain": {"size": [10.0, 10.0]}, "particles": {"position": [[2.0, 2.0], [5.0, 5.0]], "diameter": 1.0},
           "contact": {"kn": 1e4, "restitution": restitution, "friction": friction,
                       "kt_over_kn": kt_over_kn if friction > 0 else 0.0, "tangential_damping": tangential_damping},
           "time": {"dt_over_tc": 0.02, "steps": 1, **time_keys(dashpot_velocity)}}
    scene = quiet_scene(raw)
    _, limit, mode = scene_module.stiffest_pair(scene.law, scene.initial, dashpot_velocity)
    return limit / scene.time.tc_min, mode, raw


def guard_accepts(raw, dt_over_tc):
    raw = json.loads(json.dumps(raw))
    raw["time"]["dt_over_tc"] = dt_over_tc
    try:
        quiet_scene(raw)
    except InputError as exc:
        if "stability limit" not in str(exc):
            raise
        return False, str(exc)
    return True, None


def amplification_radius(w, c, dashpot_velocity):
    """Spectral radius of one velocity-Verlet step of a persistent damped contact (w = omega_0 dt, c = beta/omega_0)."""
    b = c * w
    if dashpot_velocity == "half-step":
        coefficients = [1.0, -(2.0 - w * w - 2.0 * b), 1.0 - 2.0 * b]
    else:
        coefficients = [1.0, -(2.0 - w * w - 3.0 * b), 1.0 - 4.0 * b, b]
    return float(np.max(np.abs(np.roots(coefficients))))


def persistent_contact_growth(w, c, dashpot_velocity, steps=3000):
    """Amplitude growth of a contact that never lets go, stepped with refdem's own integrator
    pieces (:mod:`refdem.integrate`) and normal force (:func:`refdem.contact.normal_force`):
    unit mass, omega_0 = 1, dt = w. Returns max |state| over the last 100 steps / over the first 100."""
    from . import integrate
    from .contact import normal_force

    x, v, f = np.zeros((1, 2)), np.array([[1.0, 0.0]]), np.zeros((1, 2))
    half = np.array([[0.5 * w]])
    amplitude = []
    with np.errstate(all="ignore"):
        for _ in range(steps):
            integrate.kick(v, f, half)
            integrate.drift(x, v, w)
            seen = integrate.predicted_velocity(v, f, half) if dashpot_velocity == "predicted" else v
            f[:, 0] = normal_force(-x[:, 0], seen[:, 0], 1.0, 2.0 * c)
            integrate.kick(v, f, half)
            amplitude.append(math.hypot(float(x[0, 0]), float(v[0, 0])))
    amplitude = np.array(amplitude)
    early, late = np.max(amplitude[:100]), np.max(amplitude[-100:])
    return float(late / early) if np.isfinite(late) else float("inf")


def run_energy(sim, steps, samples, label, track=None):
    """Run ``steps`` in ``samples`` chunks; (E, D) per sample (and ``track(sim)`` if given)."""
    bar = progress_bar(steps, sim.state.n, label)
    energy, dissipated, extra = [], [], []
    done = 0
    for k in range(1, samples + 1):
        target = (k * steps) // samples
        sim.run(target - done)
        done = target
        e, d = energy_terms(sim)
        energy.append(e)
        dissipated.append(d)
        if track is not None:
            extra.append(track(sim))
        bar(done, steps)
    return np.array(energy), np.array(dissipated), extra


def case(name, passed, criterion, **measured):
    return {"name": name, "passed": bool(passed), "criterion": criterion, "measured": measured}


def case_step_limit(quick):
    from .contact import restitution_damping_factor
    from .simulate import Simulation

    grid = [(e, dv, mu, kt) for e in ((1.0, 0.7, 0.05) if quick else (1.0, 0.9, 0.7, 0.3, 0.1, 0.05, 0.01))
            for dv in ("predicted", "half-step") for mu, kt in ((0.0, 0.0), (0.5, 2 / 7), (0.5, 1.0))]
    rows, ok = [], True
    for e, dv, mu, kt in grid:
        fraction, mode, raw = step_limit(e, dv, mu, kt)
        below, _ = guard_accepts(raw, 0.98 * fraction)
        above, message = guard_accepts(raw, 1.02 * fraction)
        c = restitution_damping_factor(e)
        w_limit = fraction * math.pi / math.sqrt(1 - c * c)  # omega_0 dt at the limit (normal mode)
        # the mode that sets the limit, in its own omega dt and damping ratio
        w_mode = float(mode.split("omega dt < ")[1].split(" ")[0])
        c_mode = float(mode.split("c = ")[1])
        radius = (amplification_radius(0.98 * w_mode, c_mode, dv), amplification_radius(1.02 * w_mode, c_mode, dv))
        growth = (persistent_contact_growth(0.98 * w_mode, c_mode, dv), persistent_contact_growth(1.02 * w_mode, c_mode, dv))
        good = below and not above and radius[0] <= 1 + 1e-12 < radius[1] and growth[0] <= 1.0 + 1e-9 and growth[1] > 10
        ok &= good
        rows.append({"restitution": e, "dashpot_velocity": dv, "friction": mu, "kt_over_kn": kt,
                     "limit_dt_over_tc": fraction, "limit_omega0_dt": w_limit, "mode": mode,
                     "accepted_at_0.98": below, "refused_at_1.02": not above, "refusal": message,
                     "spectral_radius_0.98_1.02": radius, "persistent_growth_0.98_1.02": growth, "passed": good})
    # a strongly damped gas just below the limit: bounded (its energy only decays)
    fraction, mode, _ = step_limit(0.05, "predicted")
    scene = gas_scene(n=20, area_fraction=0.5, friction=0.0, restitution=0.05, ratio=1.0 / (0.98 * fraction),
                      scheme={}, seed=3)
    sim = Simulation(scene)
    e0 = energy_terms(sim)[0]
    energy, dissipated, _ = run_energy(sim, 500 if quick else 10_000, 10, "stability: damped gas at 0.98 limit")
    gas_ok = bool(np.all(np.isfinite(energy)) and energy.max() <= e0 * (1 + 1e-9))
    return case("step_limit", ok and gas_ok,
                "the guard accepts 0.98 and refuses 1.02 x its limit for every (e, dashpot velocity, friction, kt/kn); "
                "at the limit mode's omega dt and c the amplification matrix has spectral radius <= 1 at 0.98 and > 1 at "
                "1.02 x, and a persistent contact stepped with refdem's integrator stays bounded at 0.98 and grows > 10x "
                "at 1.02 x; a gas of 20 disks at e = 0.05 and 0.98 x the limit never gains energy",
                grid=rows, gas={"dt_over_tc": 0.98 * fraction, "mode": mode, "energy_start": e0,
                                "energy_max": float(energy.max()), "energy_end": float(energy[-1]), "passed": gas_ok})


def case_dense_margin(quick, cache):
    """Jammed packings: how far below the pair limit a dense packing stays bounded (its modes are faster)."""
    from .simulate import Simulation

    position, diameter, box, _ = dense_packing(100, 0.85, cache=cache, log=io.StringIO())
    fractions = (0.5, 0.8, 0.98) if quick else (0.5, 0.6, 0.7, 0.8, 0.9, 0.98)
    out, ok = [], True
    for e in ((0.05, 0.7) if quick else (0.05, 0.3, 0.7, 0.9)):
        scene = dense_scene(position, diameter, box, 0.0, speed=0.01, restitution=e)
        fraction, mode, _ = step_limit(e, scene.time.dashpot_velocity)
        bounded = {}
        for f in fractions:
            sim = Simulation(with_dt(scene, f * fraction * scene.time.tc_min))
            e0 = energy_terms(sim)[0]
            with np.errstate(all="ignore"):
                try:
                    energy, _, _ = run_energy(sim, 500 if quick else 4000, 4, f"stability: jammed e={e} at {f} x limit")
                    bounded[f] = bool(np.all(np.isfinite(energy)) and energy.max() <= 1.5 * e0)
                except SimulationError:
                    bounded[f] = False
        largest = max([f for f in fractions if bounded[f]], default=0.0)
        ok &= bounded[fractions[0]]
        out.append({"restitution": e, "limit_dt_over_tc": fraction, "bounded": bounded, "largest_bounded_fraction": largest})
    return case("dense_packing_margin", ok,
                "a jammed packing (100 disks, area fraction 0.85, frictionless, default scheme) is bounded "
                "(energy <= 1.5 E0, finite) at 0.5 x the pair limit; reported: the largest fraction of the pair limit "
                "that stays bounded (the packing's fastest modes are faster than the pair's)", packings=out)


def case_elastic_long(quick):
    from .simulate import Simulation

    steps = 10_000 if quick else 1_000_000
    scene = gas_scene(n=20, area_fraction=0.4, friction=0.0, restitution=1.0, ratio=50, scheme={}, seed=4)
    sim = Simulation(scene)
    e0 = energy_terms(sim)[0]
    energy, dissipated, _ = run_energy(sim, steps, 200, "stability: elastic 20 disks")
    relative = (energy - e0) / e0
    t = np.arange(1, len(relative) + 1) / len(relative)
    slope = float(np.polyfit(t, relative, 1)[0])  # change over the whole run
    worst = float(np.max(np.abs(relative)))
    residual = float(np.std(relative - np.polyval(np.polyfit(t, relative, 1), t)))
    passed = np.all(np.isfinite(energy)) and worst < 1e-2 and abs(slope) < max(1e-3, 3 * residual)
    return case("elastic_long_run", passed,
                "e = 1, mu = 0, 20 disks at area fraction 0.4, dt = t_c/50: worst |E - E0|/E0 < 1e-2 over 200 samples "
                "and the fitted linear trend over the whole run below max(1e-3, 3 x the residual scatter)",
                steps=steps, worst_relative_energy_error=worst, fitted_trend_over_run=slope, residual_scatter=residual,
                dissipated=float(dissipated[-1]), time_tc=steps / 50)


def balance_case(name, scene, steps, criterion_extra="", check=None, **info):
    """Run a damped scene; pass if finite, |E + D - E0|/E0 < 1e-2 and ``check(sim, extra)`` holds."""
    from .simulate import Simulation

    sim = Simulation(scene)
    e0 = energy_terms(sim)[0]
    track = (lambda s: (float(s.contacts.overlap.max()) if len(s.contacts) else 0.0,
                        bool(np.all(np.abs(s.contacts.force_t) <= s.law.friction * np.abs(s.contacts.force_n)
                                    * (1 + 1e-12) + 1e-300)) if s.frictional else True))
    try:
        energy, dissipated, extra = run_energy(sim, steps, 20, f"stability: {name}", track)
    except SimulationError as exc:
        return case(name, False, "runs without SimulationError", error=str(exc), **info)
    balance = float(np.max(np.abs(energy + dissipated - e0)) / e0)
    largest_overlap = max(x[0] for x in extra)
    coulomb = all(x[1] for x in extra)
    extra_ok, measured = check(sim, extra) if check is not None else (True, {})
    passed = bool(np.all(np.isfinite(energy))) and balance < 1e-2 and coulomb and extra_ok
    return case(name, passed, "finite, |E + D - E0|/E0 < 1e-2 at 20 samples, |F_t| <= mu |F_n| " + criterion_extra,
                steps=steps, energy_balance_error=balance, largest_overlap=largest_overlap,
                dissipated_fraction=float(dissipated[-1] / e0), contacts_end=len(sim.contacts), **measured, **info)


def case_size_ratio(quick):
    scene = gas_scene(n=204, area_fraction=0.4, friction=0.5, restitution=0.7, ratio=50, scheme={}, size_ratio=10.0,
                      fraction_large=4 / 204, seed=5)

    def check(sim, extra):
        r = sim.state.radius
        big = (r[sim.contacts.i] > 1) | (r[sim.contacts.j] > 1)
        return True, {"contacts_with_large_disks_end": int(np.count_nonzero(big)), "tc": sim.scene.time.tc_min}

    return balance_case("size_ratio_1_10", scene, 400 if quick else 20_000, "(4 disks of diameter 10 among 200 of 1)",
                        check, particles=scene.n)


def case_friction_10(quick):
    scene = gas_scene(n=100, area_fraction=0.5, friction=10.0, restitution=0.7, ratio=50, scheme={}, seed=6)

    def check(sim, extra):
        return True, {"sliding_fraction_end": float(np.mean(sim.contacts.sliding)) if len(sim.contacts) else 0.0}

    return balance_case("friction_10", scene, 400 if quick else 20_000, "(mu = 10)", check)


def case_soft(quick):
    scene = gas_scene(n=100, area_fraction=0.5, friction=0.5, restitution=0.7, ratio=50, scheme={}, kn=100.0, seed=7)

    def check(sim, extra):
        largest = max(x[0] for x in extra)
        return largest >= 0.05, {"kn": 100.0}

    return balance_case("soft_contacts", scene, 200 if quick else 4000,
                        "and overlaps reach >= 5 % of the small diameter (kn = 100, speed 1: up to ~10 %)", check)


def case_kt_over_kn(quick):
    out, ok = [], True
    for kt in ((0.1, 1.0) if quick else (0.1, 0.25, 2 / 7, 0.5, 1.0)):
        scene = gas_scene(n=100, area_fraction=0.5, friction=0.5, restitution=0.7, ratio=50, scheme={}, kt_over_kn=kt,
                          seed=8)
        r = balance_case(f"kt_over_kn_{kt:.3g}", scene, 300 if quick else 10_000)
        _, _, mode = scene_module.stiffest_pair(scene.law, scene.initial, scene.time.dashpot_velocity)
        r["measured"]["limit_mode"] = mode
        ok &= r["passed"]
        out.append(r)
    return case("kt_over_kn_0.1_to_1", ok, "each kt/kn passes the energy-balance case", cases=out)


def case_overlapping(quick):
    """A random placement at area fraction 0.5 shrunk affinely by 0.8 (area fraction 0.78): overlaps up to ~20 %."""
    base = gas_scene(n=100, area_fraction=0.5, friction=0.5, restitution=0.3, ratio=50, scheme={}, speed=0.0, seed=9)
    s = base.initial
    scale = 0.8
    box = (base.box.size[0] * scale, base.box.size[1] * scale)
    raw = {"domain": {"size": list(box), "periodic": [True, True]},
           "particles": {"position": np.mod(s.position * scale, box).tolist(), "diameter": (2 * s.radius).tolist(),
                         "overlap_tolerance": 1.0},
           "contact": {"kn": 1e4, "restitution": 0.3, "friction": 0.5, "kt_over_kn": 2 / 7},
           "time": {"dt_over_tc": 0.02, "steps": 1}}
    scene = quiet_scene(raw)
    from .simulate import Simulation

    start = Simulation(scene).contacts
    initial = float(start.overlap.max() / (2 * scene.initial.radius.min()))

    def check(sim, extra):
        final = float(sim.contacts.overlap.max()) if len(sim.contacts) else 0.0
        return final < 0.25 * initial * 2 * sim.state.radius.min(), {"initial_largest_overlap_fraction": initial,
                                                                    "final_largest_overlap": final}

    return balance_case("overlapping_start", scene, 300 if quick else 5000,
                        "and the largest overlap falls below a quarter of the initial one", check)


def case_slow_shear(quick, cache):
    from .simulate import Simulation

    spec = ACCURACY["quick" if quick else "full"]
    packing = prepared_cell(spec["cell_n"], spec["cell_width"], cache, spec["cell_prepare_steps"])
    steps = 300 if quick else 20_000
    scene = cell_scene(packing, spec["cell_n"], spec["cell_width"], steps=steps, inertial_number=1e-4)
    sim = Simulation(scene)
    bar = progress_bar(steps, scene.n, "stability: slow shear")
    rows = []
    for k in range(10):
        sim.run(steps // 10)
        obs = sim.observables()
        rows.append((obs["shear_stress_wall"], obs["shear_stress_virial"], obs["normal_stress_top"], obs["strain"]))
        bar((k + 1) * (steps // 10), steps)
    tau_wall, tau_virial, normal, strain = (np.array(x) for x in zip(*rows))
    pressure = scene.walls.pressure
    mismatch = float(np.mean(np.abs(tau_wall - tau_virial)) / np.mean(np.abs(tau_wall)))
    load = float(np.max(np.abs(normal - pressure)) / pressure)
    finite = bool(np.all(np.isfinite(sim.state.position)))
    passed = finite and (quick or (mismatch < 0.05 and load < 0.05))
    return case("slow_shear_I_1e-4", passed,
                "rough-wall cell at I = 1e-4: finite, wall and virial shear stress agree within 5 % (mean over 10 "
                "samples) and the top-wall load stays within 5 % of P (quasi-static balance)" +
                ("; --quick: finite only (its packing is only partly prepared)" if quick else ""),
                steps=steps, strain=float(strain[-1]), wall_virial_mismatch=mismatch, top_load_deviation=load,
                mean_friction_coefficient=float(np.mean(tau_wall) / pressure))


def case_unstable(quick, cache):
    """Runs forced past the limit (the guard bypassed) must stop with a SimulationError naming step and particles.

    Runs on a jammed packing: frictional, default scheme, 1.5 x the guard's limit (it diverges
    over about a hundred steps), and frictionless, e = 0.05, plain predicted scheme, 2, 2.2,
    2.5 and 3 x the limit (non-finite within 30 to 100 steps, some between two regular checks)."""
    from .simulate import Simulation

    position, diameter, box, _ = dense_packing(100, 0.85, cache=cache, log=io.StringIO())
    runs = []
    for label, friction, restitution, scheme, factor in (
            [("frictional, default scheme, 1.5 x limit", 0.5, 0.7, None, 1.5)] +
            [(f"frictionless, e = 0.05, plain/predicted, {f} x limit", 0.0, 0.05, "predicted", f)
             for f in (2.0, 2.2, 2.5, 3.0)]):
        scene = dense_scene(position, diameter, box, friction, speed=0.01, restitution=restitution, scheme=scheme)
        sim = Simulation(with_dt(scene, factor * scene.time.stability_limit))
        error = kind = None
        with np.errstate(all="ignore"):
            try:
                sim.run(5000)
            except Exception as exc:  # anything but a SimulationError is a failure of this case
                error, kind = str(exc), type(exc).__name__
        ok = kind == "SimulationError" and "step" in error and "particle" in error
        runs.append({"run": label, "limit_dt_over_tc": scene.time.stability_limit / scene.time.tc_min,
                     "raised": kind, "message": error, "step": sim.state.step, "passed": ok})
    return case("unstable_run_stops", all(r["passed"] for r in runs),
                "dt beyond the guard's limit on a jammed packing (Scene built directly): each run stops with a "
                "SimulationError whose message names the step and the particles, within 5000 steps", runs=runs)


def cmd_stability(args):
    if args.plot:
        pyplot()
    cases = []
    for make in (lambda: case_step_limit(args.quick), lambda: case_dense_margin(args.quick, args.cache),
                 lambda: case_elastic_long(args.quick), lambda: case_size_ratio(args.quick),
                 lambda: case_friction_10(args.quick), lambda: case_soft(args.quick), lambda: case_kt_over_kn(args.quick),
                 lambda: case_overlapping(args.quick), lambda: case_slow_shear(args.quick, args.cache),
                 lambda: case_unstable(args.quick, args.cache)):
        t0 = cpu()
        result = make()
        result["cpu_s"] = cpu() - t0
        cases.append(result)
        log(f"  {result['name']}: {'pass' if result['passed'] else 'FAIL'} ({result['cpu_s']:.1f} s)")
    rows = [(c["name"], "pass" if c["passed"] else "**FAIL**", summary(c), c["criterion"]) for c in cases]
    print("stability cases")
    print(markdown_table(("case", "result", "measured", "criterion"), rows))
    limits = cases[0]["measured"]["grid"]
    print("\nthe guard's limit (docs/accuracy.md): omega_0 dt < 2 (sqrt(1 + k^2 c^2) - k c), k = 2 predicted, 1 half-step")
    print(markdown_table(("e", "dashpot velocity", "mu", "kt/kn", "limit dt/t_c", "omega_0 dt", "limiting mode",
                          "spectral radius at 0.98 / 1.02", "persistent growth at 0.98 / 1.02"),
                         [(r["restitution"], r["dashpot_velocity"], r["friction"], f"{r['kt_over_kn']:.3g}",
                           f"{r['limit_dt_over_tc']:.4f}", f"{r['limit_omega0_dt']:.4f}", r["mode"],
                           "%.4f / %.4f" % tuple(r["spectral_radius_0.98_1.02"]),
                           "%.3g / %.3g" % tuple(r["persistent_growth_0.98_1.02"])) for r in limits]))
    margin = cases[1]["measured"]["packings"]
    print("\njammed packings (100 disks, 0.85, frictionless, default scheme): bounded at these fractions of the pair "
          "limit")
    print(markdown_table(("e", "limit dt/t_c", *[f"{f} x" for f in margin[0]["bounded"]], "largest bounded"),
                         [(m["restitution"], f"{m['limit_dt_over_tc']:.4f}",
                           *["yes" if b else "no" for b in m["bounded"].values()], m["largest_bounded_fraction"])
                          for m in margin]))
    results = {"cases": cases, "passed": all(c["passed"] for c in cases)}
    if args.plot:
        plot_stability(results, args.plot)
    return results


def summary(c):
    m = c["measured"]
    if c["name"] == "step_limit":
        return f"{sum(r['passed'] for r in m['grid'])}/{len(m['grid'])} parameter sets; gas energy {m['gas']['energy_start']:.3g} -> {m['gas']['energy_end']:.3g}"
    if c["name"] == "dense_packing_margin":
        return "; ".join(f"e={p['restitution']}: bounded up to {p['largest_bounded_fraction']} x" for p in m["packings"])
    if c["name"] == "elastic_long_run":
        return (f"{m['steps']} steps: worst {m['worst_relative_energy_error']:.2e}, trend {m['fitted_trend_over_run']:+.2e}, "
                f"scatter {m['residual_scatter']:.1e}")
    if c["name"] == "kt_over_kn_0.1_to_1":
        return "; ".join(f"{x['name'][11:]}: balance {x['measured'].get('energy_balance_error', float('nan')):.1e}"
                         for x in m["cases"])
    if c["name"] == "slow_shear_I_1e-4":
        return (f"strain {m['strain']:.2g}: wall/virial {m['wall_virial_mismatch']:.1%}, load {m['top_load_deviation']:.1%}, "
                f"mu_eff {m['mean_friction_coefficient']:.3f}")
    if c["name"] == "unstable_run_stops":
        return "; ".join(f"{r['run']}: " + (f"{r['raised']} at step {r['step']}: {r['message']}" if r["raised"] else
                                            "nothing raised") for r in m["runs"])
    if "energy_balance_error" in m:
        extra = ""
        if "initial_largest_overlap_fraction" in m:
            extra = f", overlap {m['initial_largest_overlap_fraction']:.0%} -> {m['final_largest_overlap']:.2g}"
        return (f"{m['steps']} steps: balance {m['energy_balance_error']:.1e}, largest overlap "
                f"{m['largest_overlap']:.3g}{extra}")
    return m.get("error", "")


def plot_stability(results, path):
    from .contact import restitution_damping_factor

    plt = pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4.2))
    c = np.linspace(0.0, 1.0, 200)
    for k, label in ((2.0, "predicted"), (1.0, "half-step")):
        left.plot(c, 2 * (np.sqrt(1 + (k * c) ** 2) - k * c), label=f"limit, {label}")
    for r in results["cases"][0]["measured"]["grid"]:
        if r["friction"] == 0:
            cc = restitution_damping_factor(r["restitution"])
            left.plot([cc], [r["limit_omega0_dt"]], "k.", ms=4)
    for e in (0.7, 0.3, 0.05):
        cc = restitution_damping_factor(e)
        left.axvline(cc, color="0.8", lw=0.6)
        left.text(cc, 1.95, f" e = {e}", fontsize=7, rotation=90, va="top")
    left.set_xlabel("damping ratio c = beta / omega_0")
    left.set_ylabel("largest stable omega_0 dt")
    left.set_title("velocity Verlet with a dashpot")
    left.legend()
    m = [x for x in results["cases"] if x["name"] == "elastic_long_run"][0]["measured"]
    right.bar(["worst |dE|/E0", "|trend|", "scatter"], [m["worst_relative_energy_error"], abs(m["fitted_trend_over_run"]),
                                                       m["residual_scatter"]])
    right.set_yscale("log")
    right.set_title(f"e = 1, mu = 0: {m['steps']} steps")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    log(f"refdem bench: figure written to {path}")


# =========================================================================== throughput
#: functions whose cumulative time makes the per-step breakdown (module, name, label)
def breakdown_functions():
    from . import boundary, forces, integrate, neighbours, simulate

    return (
        (forces, "evaluate_contacts", "contact law over candidate pairs (evaluate_contacts)"),
        (forces, "particle_sums", "per-particle force/torque sums (particle_sums)"),
        (forces, "dashpot_work", "dashpot work (dashpot_work)"),
        (forces, "particle_dissipation", "per-particle dissipation (particle_dissipation)"),
        (neighbours.VerletList, "needs_rebuild", "rebuild test (needs_rebuild)"),
        (neighbours.VerletList, "build", "neighbour-list build (VerletList.build)"),
        (forces, "pair_cache", "pair constants + spring carry-over (pair_cache)"),
        (integrate, "kick", "kicks (kick)"),
        (integrate, "kick_rotation", "rotation kicks (kick_rotation)"),
        (integrate, "drift", "drift"),
        (integrate, "predicted_velocity", "predicted velocity"),
        (integrate, "predicted_omega", "predicted omega"),
        (boundary.Box, "wrap", "periodic wrap (Box.wrap)"),
        (simulate.Simulation, "check_finite", "NaN check (check_finite)"),
    )


def profile_run(sim, steps):
    """cProfile of ``sim.run(steps)``: (pstats.Stats, wall seconds)."""
    profiler = cProfile.Profile()
    t0 = time.perf_counter()
    profiler.enable()
    sim.run(steps)
    profiler.disable()
    return pstats.Stats(profiler), time.perf_counter() - t0


def breakdown(stats, steps):
    """Cumulative milliseconds per step of the breakdown functions (none of them calls another)
    and the rest of ``Simulation.run``, and the profiled total per step."""
    by_name = {}
    for (filename, _, name), (_, _, tottime, cumtime, _) in stats.stats.items():
        if "refdem" in filename:
            by_name[name] = by_name.get(name, 0.0) + cumtime
    total = by_name.get("run", 0.0) / steps
    parts = {label: by_name[name] / steps for _, name, label in breakdown_functions() if name in by_name}
    parts["rest (Python glue in step/run, small arrays)"] = max(total - sum(parts.values()), 0.0)
    return total, parts


def timed_chunks(sim, steps, repeats=3, clock=cpu, step=None):
    """Seconds of ``repeats`` equal chunks of ``steps // repeats`` steps (``step(sim, k)`` runs k steps)."""
    chunk = max(1, steps // repeats)
    times = []
    for _ in range(repeats):
        t0 = clock()
        if step is None:
            sim.run(chunk)
        else:
            step(sim, chunk)
        times.append(clock() - t0)
    return chunk, times


def measure_throughput(scene, steps, warmup, profile_steps, repeats=3, clock=time.perf_counter):
    """Time ``steps`` steps in ``repeats`` equal chunks after ``warmup`` steps; the rate of the
    fastest chunk is the reported one (the least disturbed by other processes), the mean is kept
    too; plus a cProfile breakdown from a further run."""
    from .simulate import Simulation

    sim = Simulation(scene)
    sim.run(warmup)
    contacts0 = len(sim.contacts)
    builds0 = sim.nlist.builds
    chunk, times = timed_chunks(sim, steps, repeats, clock)
    n = scene.n
    steps = chunk * repeats
    out = {"n": n, "steps": steps, "chunk_seconds": times, "particle_steps_per_s": n * chunk / min(times),
           "particle_steps_per_s_mean": n * steps / sum(times), "ms_per_step": 1e3 * min(times) / chunk,
           "contacts_per_particle_start": contacts0 / n, "contacts_per_particle_end": len(sim.contacts) / n,
           "candidate_pairs_per_particle": len(sim.cache.pair_i) / n, "rebuilds": sim.nlist.builds - builds0,
           "sliding_fraction_end": float(np.mean(sim.contacts.sliding)) if len(sim.contacts) else 0.0}
    if profile_steps:
        stats, profiled_wall = profile_run(sim, profile_steps)
        per_step, parts = breakdown(stats, profile_steps)
        out.update(profiled_ms_per_step=1e3 * profiled_wall / profile_steps,
                   breakdown_ms_per_step={k: 1e3 * v for k, v in parts.items()})
    return out


def peak_memory(scene, steps=10):
    """tracemalloc peak (bytes) of building the Simulation of ``scene`` and running ``steps`` steps
    (numpy reports its buffers to tracemalloc), and the bytes still held at the end."""
    import tracemalloc

    from .simulate import Simulation

    tracemalloc.start()
    try:
        sim = Simulation(scene)
        sim.run(steps)
        held, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak, held


THROUGHPUT = {
    "full": dict(sizes=(1_000, 10_000, 100_000), cell_n=256, cell_width=27.0, cell_prepare_steps=None,
                 le_tile=1000, particle_steps=1e7, min_steps=150, warmup=100, skip_n=10_000, writer_n=1_000),
    "quick": dict(sizes=(100, 400), cell_n=40, cell_width=8.0, cell_prepare_steps=2000,
                  le_tile=100, particle_steps=4e4, min_steps=60, warmup=20, skip_n=400, writer_n=100),
}


def le_box(n, spec, cache, friction=0.7):
    """A Lees-Edwards box of about n disks: tiles of a cached dense periodic packing (area fraction 0.80)."""
    position, diameter, box, _ = dense_packing(spec["le_tile"], 0.80, cache=cache, log=io.StringIO())
    tiles = max(1, round(n / spec["le_tile"]))
    nx = max(d for d in range(1, int(math.isqrt(tiles)) + 1) if tiles % d == 0)
    position, diameter, box = tile_periodic(position, diameter, box, tiles // nx, nx)
    rate = 1e-2 * 1.0 / 1.2  # I = 1e-2 at P = 1, rho = 1, d_mean = 1.2 (as the shear cell)
    return dense_scene(position, diameter, box, friction, speed=0.0, ratio=25, shear_rate=rate)


def wall_cell(n, spec, cache):
    """The rough-wall shear cell of about n free disks: tiles of the cached small cell along x."""
    packing = prepared_cell(spec["cell_n"], spec["cell_width"], cache, spec["cell_prepare_steps"])
    base = cell_scene(packing, spec["cell_n"], spec["cell_width"])
    return tiled_cell(base, max(1, round(n / spec["cell_n"])))


def rate_of(scene, spec, steps=None, step=None, patch=None):
    """Best-of-3 CPU seconds per step of ``scene`` after warm-up (``patch(sim)`` applied first)."""
    from .simulate import Simulation

    sim = Simulation(scene)
    if patch is not None:
        patch(sim)
    n_free = int(np.count_nonzero(scene.initial.wall == 0))
    steps = steps or max(spec["min_steps"], int(spec["particle_steps"] / n_free))
    sim.run(spec["warmup"])
    chunk, times = timed_chunks(sim, steps, 3, cpu, step)
    per_step = min(times) / chunk
    return {"n_free": n_free, "n_total": scene.n, "steps": 3 * chunk, "cpu_s_per_step": per_step,
            "particle_steps_per_s": n_free / per_step, "contacts_per_particle": len(sim.contacts) / n_free,
            "rebuilds": sim.nlist.builds}


def cmd_throughput(args):
    spec = THROUGHPUT["quick" if args.quick else "full"]
    results = {"systems": {}, "skips": []}
    rows = []
    for system, make in (("shear cell (rough walls)", lambda n: wall_cell(n, spec, args.cache)),
                         ("Lees-Edwards box", lambda n: le_box(n, spec, args.cache))):
        series = []
        for n in spec["sizes"]:
            scene = make(n)
            log(f"refdem bench throughput: {system}, {int(np.count_nonzero(scene.initial.wall == 0))} disks")
            r = rate_of(scene, spec)
            peak, held = peak_memory(scene)
            r.update(peak_bytes=peak, held_bytes=held, peak_bytes_per_particle=peak / scene.n,
                     held_bytes_per_particle=held / scene.n)
            series.append(r)
            rows.append((system, r["n_free"], r["n_total"], f"{r['particle_steps_per_s'] / 1e6:.2f}",
                         f"{1e3 * r['cpu_s_per_step']:.3f}", f"{r['contacts_per_particle']:.2f}",
                         f"{r['peak_bytes_per_particle']:.0f}", f"{r['held_bytes_per_particle']:.0f}", r["steps"]))
        exponent = fit_slope([r["n_free"] for r in series], [r["cpu_s_per_step"] for r in series])
        local = [fit_slope([a["n_free"], b["n_free"]], [a["cpu_s_per_step"], b["cpu_s_per_step"]])
                 for a, b in zip(series, series[1:])]
        results["systems"][system] = {"series": series, "cost_exponent": exponent, "exponent_ok": exponent <= 1.1,
                                      "local_exponents": local}
    print("throughput on one core (CPU time, best of 3 chunks after warm-up; I = 1e-2, kn = 1e4, mu = 0.7, e = 0.7, "
          "dt = t_c/25, refdem's default scheme); memory: tracemalloc peak of building the Simulation and 10 steps, "
          "and what it still holds, per particle")
    print(markdown_table(("system", "N free", "N with walls", "M particle-steps/s", "ms/step", "contacts/particle",
                          "peak bytes/particle", "held bytes/particle", "steps timed"), rows))
    print("\nfitted cost exponent (log time per step against log N): " + "; ".join(
        f"{system}: {r['cost_exponent']:.3f} ({'<= 1.1' if r['exponent_ok'] else '> 1.1: FAIL'}; between neighbouring "
        f"N: {', '.join(f'{x:.2f}' for x in r['local_exponents'])})" for system, r in results["systems"].items()))

    # the speed-ups of skipping what a scene does not need, each a ratio measured in this run
    n = spec["skip_n"]
    cell = wall_cell(n, spec, args.cache)
    skips = []

    def compare(what, slow_label, slow, fast_label, fast):
        r_slow, r_fast = slow(), fast()
        speedup = r_slow["cpu_s_per_step"] / r_fast["cpu_s_per_step"]
        skips.append({"what": what, "slow": slow_label, "fast": fast_label, "slow_result": r_slow, "fast_result": r_fast,
                      "speedup": speedup})
        log(f"  {what}: {speedup:.2f}x")

    def every_step_observables(sim, k):
        for _ in range(k):
            sim.run(1)
            sim.observables()

    def at_output(sim, k):
        for _ in range(k):
            sim.run(1)

    compare("frictionless: no tangential or rotational work", "mu = 0.7", lambda: rate_of(cell, spec),
            "mu = 0", lambda: rate_of(replace(cell, law=replace(cell.law, friction=0.0, kt=0.0)), spec))
    compare("no walls: no wall code", "rough walls", lambda: rate_of(cell, spec),
            "the same cell, wall updates skipped", lambda: rate_of(cell, spec, patch=skip_wall_code))
    compare("neighbour rebuilds only when needed", "rebuild every step",
            lambda: rate_of(cell, spec, patch=lambda sim: setattr(sim, "rebuild_due", lambda growing: True)),
            "rebuild when a particle moved skin/2", lambda: rate_of(cell, spec))
    compare("observables only at output steps", "observables every step",
            lambda: rate_of(cell, spec, step=every_step_observables), "no observables between output steps",
            lambda: rate_of(cell, spec, step=at_output))
    compare("[output] dissipation = false", "dissipation = true", lambda: rate_of(cell, spec),
            "dissipation = false", lambda: rate_of(replace(cell, output=replace(cell.output, dissipation=False)), spec))
    small = wall_cell(spec["writer_n"], spec, args.cache)
    compare("frames and contact tables only at output steps", "a frame every step",
            lambda: writer_rate(small, 1, spec), "a frame every 100 steps", lambda: writer_rate(small, 100, spec))
    results["skips"] = skips
    print(f"\nskipping what a scene does not need (shear cell, {cell.initial.n} particles; the frame-writing row "
          f"{small.initial.n}): CPU time per step of each variant, measured in this run")
    print(markdown_table(("what is skipped", "slow variant", "ms/step", "fast variant", "ms/step", "speed-up"),
                         [(s["what"], s["slow"], f"{1e3 * s['slow_result']['cpu_s_per_step']:.3f}", s["fast"],
                           f"{1e3 * s['fast_result']['cpu_s_per_step']:.3f}", f"{s['speedup']:.2f}x") for s in skips]))
    results["passed"] = all(r["exponent_ok"] for r in results["systems"].values())
    return results


def skip_wall_code(sim):
    """Make the wall updates (kicks, drift, placing the wall disks, the exact load sums) no-ops: the
    wall rows stay where they are, so the contacts are those of the cell, without the wall code."""
    for name in ("kick", "drift", "place", "damp"):
        setattr(sim.walls, name, lambda *args: None)


def writer_rate(scene, every, spec):
    """CPU seconds per step while writing a trajectory frame (with its contact table) every ``every`` steps."""
    from .io_h5md import TrajectoryWriter

    steps = max(spec["min_steps"], 300 if spec is THROUGHPUT["full"] else 60)
    with tempfile.TemporaryDirectory() as folder:
        scene = replace(scene, output=replace(scene.output, every=every, observe_every=every))
        holder = {}

        def patch(sim):
            holder["writer"] = TrajectoryWriter(Path(folder) / "out.h5", sim)

        def step(sim, k):
            sim.run(k, writer=holder["writer"], final_frame=False)

        try:
            return rate_of(scene, spec, steps=steps, step=step, patch=patch)
        finally:
            holder["writer"].close()


# =========================================================================== the command line
def register(sub):
    """``refdem bench accuracy | stability | throughput`` (see the module docstring)."""
    p = sub.add_parser("bench", help="accuracy, stability and throughput benchmarks (docs/accuracy.md)")
    kinds = p.add_subparsers(dest="bench", metavar="BENCH", parser_class=type(p))
    kinds.required = True
    for name, func, text in (
            ("accuracy", cmd_accuracy, "binary collisions and a short shear-cell run against references (~5 min)"),
            ("stability", cmd_stability, "time-step limit and stress cases, each pass/fail (~10 min)"),
            ("throughput", cmd_throughput, "particle-steps/s and memory against N, skip speed-ups (~10 min)")):
        q = kinds.add_parser(name, help=text)
        q.add_argument("--json", metavar="FILE", type=Path, help="also write every number to this JSON file")
        if name != "throughput":
            q.add_argument("--plot", metavar="FIG.png", help="draw the figure (needs matplotlib)")
        if name == "accuracy":
            q.add_argument("--horizon", type=float, metavar="TC",
                           help="shear-cell horizon in contact times (default 20; --quick 3)")
        q.add_argument("--quick", action="store_true", help="tiny cases: the whole subcommand in seconds (tests)")
        q.add_argument("--cache", default=tempfile.gettempdir(),
                       help="folder for prepared packings (default: the system temporary folder)")
        q.set_defaults(func=lambda args, func=func, name=name: run_bench(args, func, name))


def run_bench(args, func, name):
    if getattr(args, "plot", None):
        pyplot()  # fail before the work, not after it
    t0, w0 = cpu(), time.perf_counter()
    results = func(args)
    flags = [flag for flag, on in (("--quick", args.quick), (f"--plot {getattr(args, 'plot', None)}",
                                                             getattr(args, "plot", None)),
                                   (f"--horizon {getattr(args, 'horizon', None)}", getattr(args, "horizon", None)))
             if on]
    results = dict(results, bench=name, quick=bool(args.quick), command=" ".join(["refdem bench", name, *flags]),
                   machine=machine(), cpu_seconds=cpu() - t0, wall_seconds=time.perf_counter() - w0)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1, default=_json_default))
    failed = results.get("passed") is False
    return 1 if failed else 0


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    return str(value)
