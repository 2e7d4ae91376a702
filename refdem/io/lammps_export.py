r"""A refdem scene as a LAMMPS run, and its refdem twin (``refdem export lammps``; docs/interop.md).

``export_lammps(scene, out_dir)`` writes, into ``out_dir``:

``data.lmp``      the particles at the start of the shear (or plain) stage: LAMMPS data file,
                  ``atom_style sphere``, 2D, ids = refdem ids + 1, type 1 free, 2 bottom wall,
                  3 top wall; velocities and angular velocities in ``Velocities``.
``masses.lmp``    ``set atom ID mass M`` for every atom (refdem masses, rho pi r^2 in 2D),
                  included by the input script so that LAMMPS's own 2D/3D density convention
                  does not matter.
``in.lmp``        the input script: ``pair_style granular`` (hooke, restitution or rate
                  damping, linear_history tangential spring with Coulomb cap), ``fix nve/sphere
                  disc`` (I = m r^2 / 2), the walls (bottom ``fix freeze``, top a rigid body
                  moving at U along x with the pressure P L_x pulling it down along y) or the
                  Lees-Edwards cell (triclinic box, ``fix deform xy erate``, ``remap v``), a
                  full-precision ``dump custom`` that ``refdem import lammps`` reads back, and
                  ``walls.dat``/``stress.dat`` with the stresses refdem records as observables.
``start.h5``      the same starting state as a one-frame refdem trajectory (tangential springs 0,
                  as in LAMMPS, which cannot be given them).
``twin.toml``     the refdem twin: the scene started from ``start.h5`` with LAMMPS's time
                  stepping (``scheme = "plain"``, ``dashpot_velocity = "half-step"``).
``run.sh``        the commands: LAMMPS, the import, the twin, ``refdem compare``.

A scene with ``[prepare]`` is prepared by refdem first (the exported state is the prepared
packing at the start of the shear); a scene with ``[particles].from`` starts from that
packing; any other scene from its initial state.
"""

from __future__ import annotations

import math
import tomllib
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from refdem.errors import InputError

__all__ = ["LammpsExport", "export_lammps", "prepared_simulation", "lammps_binary", "read_series"]

#: LAMMPS atom types of the export
FREE_TYPE, BOTTOM_TYPE, TOP_TYPE = 1, 2, 3
#: the refdem time stepping that is LAMMPS's velocity Verlet (fix nve/sphere)
TWIN_TIME = {"scheme": "plain", "dashpot_velocity": "half-step"}


@dataclass(frozen=True)
class LammpsExport:
    """What :func:`export_lammps` wrote. files : name -> path; steps : steps of the run;
    every : steps between dump frames; dt : time step; kind : "walls" | "lees-edwards" | "plain"."""

    out_dir: Path
    files: dict
    steps: int
    every: int
    observe_every: int
    dt: float
    kind: str
    n: int
    friction: float

    def summary(self) -> str:
        return (f"{self.out_dir}: LAMMPS run of {self.n} disks ({self.kind}), {self.steps} steps of dt = {self.dt:.6g}, "
                f"a frame every {self.every} steps; files {', '.join(sorted(self.files))}; "
                f"next: sh {self.files['run.sh']}")


def lammps_binary():
    """Path of ``lmp`` or ``lmp_serial`` on PATH, or None."""
    import shutil

    return shutil.which("lmp") or shutil.which("lmp_serial")


def prepared_simulation(scene, engine="reference", progress=None):
    """A :class:`refdem.engine.simulate.Simulation` at the start of the scene's shear (or plain) stage,
    *before* the shear starts (walls at rest along x, no Lees-Edwards profile added).

    A scene with ``[prepare]`` is run through its preparation here."""
    from refdem.engine.simulate import Simulation

    sim = Simulation(replace(scene, shear=None), engine=engine)
    if sim.stage == "prepare":
        limit = scene.prepare.max_steps + scene.prepare.growth_steps + 1
        done = 0
        while sim.stage == "prepare":
            sim.run(1)
            done += 1
            if progress is not None:
                progress(done, limit)
    return sim


def _twin_start(sim, twin_time: dict, wall_speed: float = 0.0, lees_edwards_rate: float = 0.0):
    """Make ``sim`` the state LAMMPS starts from: springs 0, top wall at rest along y and moving
    at ``wall_speed`` along x, forces of that state with the twin's time stepping (the first
    half kick of both codes uses them). ``lees_edwards_rate``: the forces are those of the
    sheared start (mean profile added, images sliding), as in LAMMPS's setup and in the twin's
    first step; the stored velocities stay without the profile (the twin adds it)."""
    sim.scene = replace(sim.scene, time=replace(sim.scene.time, **twin_time))
    sim.resolved = sim.scene.time.scheme == "resolved"
    if sim.cache is not None:
        sim.cache.spring = np.zeros_like(sim.cache.spring)
    if sim.walls is not None:
        sim.walls.v_top = 0.0
        sim.walls.speed = float(wall_speed)
        sim.walls.place(sim.state.position, sim.state.velocity)
    sim.state.dissipated[:] = 0.0
    # LAMMPS does not update the pair history in its setup force evaluation: the springs stay 0
    # until the first step. dt = 0 gives refdem's start evaluation the same (no spring increment).
    dt, sim.dt = sim.dt, 0.0
    box, velocity = sim.box, sim.state.velocity.copy()
    try:
        if lees_edwards_rate:
            from refdem.engine.boundary import LeesEdwardsBox

            sim.box = LeesEdwardsBox(box.size, box.periodic, shear_rate=lees_edwards_rate, shear_start=sim.state.time)
            sim.state.velocity[:, 0] += lees_edwards_rate * (sim.state.position[:, 1] - 0.5 * box.size[1])
        sim._compute_forces(initial=True)
    finally:
        sim.dt, sim.box = dt, box
        sim.state.velocity[:] = velocity
    if sim.cache is not None:
        sim.cache.spring = np.zeros_like(sim.cache.spring)
    sim.contacts.spring_t = np.zeros_like(sim.contacts.spring_t)


def _fmt(value) -> str:
    return repr(float(value))


def _twin_scene_text(scene, start_name: str, strain, steps, source: str, every=None) -> str:
    from refdem.io.scene import _dump_toml

    raw = tomllib.loads(scene.text) if scene.text else {}
    raw.pop("prepare", None)
    raw["name"] = f"{raw.get('name', scene.name)}-twin"
    raw["particles"] = {"from": start_name}
    time = {k: v for k, v in raw.get("time", {}).items() if k not in ("dt", "dt_over_tc", "steps", "duration")}
    time.update(dt=float(scene.time.dt), **TWIN_TIME)
    if scene.shear is not None and "strain" in raw.get("shear", {}) and strain is None and steps is None:
        pass  # the strain sets the length
    elif scene.shear is not None and strain is not None:
        raw["shear"]["strain"] = float(strain)
    else:
        raw.get("shear", {}).pop("strain", None)
        time["steps"] = int(steps if steps is not None else scene.time.steps)
    raw["time"] = time
    raw.get("output", {}).pop("file", None)
    if every is not None:
        output = raw.setdefault("output", {})
        output["every"] = int(every)
        if output.get("observe_every") and int(every) % int(output["observe_every"]):
            output["observe_every"] = int(every)
    header = (f"# refdem twin of {source}, written by `refdem export lammps`: the same scene started from\n"
              f"# {start_name} (the state in data.lmp) with LAMMPS's time stepping (plain velocity Verlet,\n"
              "# the dashpots see the half-step velocity). docs/interop.md lists where the codes still differ.\n")
    return header + _dump_toml(raw)


def export_lammps(scene_path, out_dir, strain=None, steps=None, engine="reference", progress=None,
                  every=None) -> LammpsExport:
    """Write the LAMMPS run of a scene and its refdem twin into ``out_dir`` (see the module doc).

    strain : length of the shear stage (default: the scene's [shear].strain); steps : length
    of a plain (unsheared) run or of a shear stage without strain; every : steps between dump
    frames (default [output].every); engine : the engine that prepares the scene (as in
    :class:`refdem.engine.simulate.Simulation`).
    """
    from refdem.io.h5md import TrajectoryWriter
    from refdem.io.scene import load_scene, scene_from_text

    scene_path = Path(scene_path)
    scene = load_scene(scene_path)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"-o {str(out_dir)!r} exists and is not a folder")
    inputs = [scene_path] + ([Path(scene.start["source"])] if scene.start is not None else [])
    for name in ("data.lmp", "masses.lmp", "in.lmp", "start.h5", "twin.toml", "run.sh"):
        if any((out_dir / name).resolve() == Path(p).resolve() for p in inputs):
            raise InputError(f"-o {str(out_dir)!r}: writing {name} there would overwrite an input of the scene; "
                             "choose another folder")
    if strain is not None and not (math.isfinite(strain) and strain > 0):
        raise InputError(f"--strain must be > 0, got {strain}")
    if strain is not None and scene.shear is None:
        raise InputError("--strain needs a scene with [shear]")
    if steps is not None and steps < 0:
        raise InputError(f"--steps must be >= 0, got {steps}")
    if scene.law.clip_tension:
        warnings.warn("[contact].clip_tension = true: LAMMPS's limit_damping keyword is used; it caps the damping "
                      "force rather than clipping the total normal force (docs/interop.md)", stacklevel=2)
    out_dir.mkdir(parents=True, exist_ok=True)

    sim = prepared_simulation(scene, engine=engine, progress=progress)
    speed = scene.shear.shear_rate * sim.walls.gap if (scene.walls is not None and scene.shear is not None) else 0.0
    lees_edwards = scene.shear.shear_rate if (scene.walls is None and scene.shear is not None) else 0.0
    _twin_start(sim, TWIN_TIME, speed, lees_edwards)
    files = {name: out_dir / name for name in ("data.lmp", "masses.lmp", "in.lmp", "start.h5", "twin.toml", "run.sh")}
    with TrajectoryWriter(files["start.h5"], sim) as writer:
        writer.write_frame(sim, sim.observables())
    twin_text = _twin_scene_text(scene, "start.h5", strain, steps, scene_path.name, every)
    files["twin.toml"].write_text(twin_text)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        twin = scene_from_text(twin_text, source=str(files["twin.toml"]), base=out_dir)
    every, observe_every = int(twin.output.every), int(twin.output.observe_every)
    kind = "walls" if scene.walls is not None else ("lees-edwards" if scene.shear is not None else "plain")
    s = sim.state
    lx, ly = sim.box.size
    if kind == "walls":
        top = s.wall == 2
        y_top = float(s.position[top, 1].max())
        r_w = 0.5 * scene.walls.diameter
        margin = max(4.0 * scene.walls.diameter, 0.25 * (y_top - float(s.position[s.wall == 1, 1].min())))
        box_y = (min(0.0, float(s.position[:, 1].min() - r_w)), y_top + r_w + margin)
    else:
        box_y = (0.0, ly)
    files["data.lmp"].write_text(_data_file(s, lx, box_y, kind, scene_path.name))
    files["masses.lmp"].write_text(_masses(s, scene))
    files["in.lmp"].write_text(_input_script(sim, twin, kind, every, observe_every, box_y, scene_path.name))
    files["run.sh"].write_text(_run_script(twin, kind, every))
    return LammpsExport(out_dir=out_dir, files=files, steps=int(twin.time.steps), every=every,
                        observe_every=observe_every, dt=float(twin.time.dt), kind=kind, n=int(s.n),
                        friction=float(scene.law.friction))


def _types(state) -> np.ndarray:
    return np.where(state.wall == 1, BOTTOM_TYPE, np.where(state.wall == 2, TOP_TYPE, FREE_TYPE))


def _data_file(state, lx, box_y, kind, source) -> str:
    types = _types(state)
    lines = [f"LAMMPS data file of {source}, written by refdem export lammps (2D, atom_style sphere)", "",
             f"{state.n} atoms", "3 atom types", "",
             f"0.0 {_fmt(lx)} xlo xhi", f"{_fmt(box_y[0])} {_fmt(box_y[1])} ylo yhi", "-0.5 0.5 zlo zhi"]
    if kind == "lees-edwards":
        lines.append("0.0 0.0 0.0 xy xz yz")
    lines += ["", "Atoms # sphere", ""]
    # density is a placeholder: masses.lmp sets every mass
    lines += [f"{k + 1} {types[k]} {_fmt(2.0 * state.radius[k])} 1.0 {_fmt(state.position[k, 0])} "
              f"{_fmt(state.position[k, 1])} 0.0" for k in range(state.n)]
    lines += ["", "Velocities", ""]
    lines += [f"{k + 1} {_fmt(state.velocity[k, 0])} {_fmt(state.velocity[k, 1])} 0.0 0.0 0.0 {_fmt(state.omega[k])}"
              for k in range(state.n)]
    return "\n".join(lines) + "\n"


def _masses(state, scene) -> str:
    mass = np.array(state.mass, dtype=float)
    top = state.wall == 2
    if scene.walls is not None and scene.walls.mass is not None and np.any(top):
        mass[top] = scene.walls.mass / np.count_nonzero(top)  # the rigid top wall weighs [walls].mass
    lines = ["# per-atom masses of the refdem scene (2D: rho pi r^2), written by refdem export lammps"]
    lines += [f"set atom {k + 1} mass {_fmt(mass[k])}" for k in range(state.n)]
    return "\n".join(lines) + "\n"


def tsuji_alpha(e: float) -> float:
    """LAMMPS's ``damping tsuji`` factor alpha(e): eta_n = alpha sqrt(m_eff k_n) (a polynomial fit)."""
    return (1.2728 - 4.2783 * e + 11.087 * e**2 - 22.348 * e**3 + 27.467 * e**4 - 18.022 * e**5
            + 4.8218 * e**6)


def tsuji_input_for(restitution: float) -> float:
    r"""The value to give ``damping tsuji`` so that LAMMPS's eta_n equals refdem's
    :math:`2c\sqrt{k_n m_\mathrm{eff}}` for restitution e (c from
    :func:`refdem.engine.contact.restitution_damping_factor`): the root of alpha(x) = 2c in [0, 1]
    (alpha decreases there), by bisection to the last bit."""
    from refdem.engine.contact import restitution_damping_factor

    target = 2.0 * restitution_damping_factor(restitution)
    lo, hi = 0.0, 1.0
    if not tsuji_alpha(hi) <= target <= tsuji_alpha(lo):
        raise InputError(f"[contact].restitution = {restitution}: LAMMPS's tsuji damping cannot give "
                         f"eta_n / sqrt(kn m_eff) = {target:.4g}")
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        lo, hi = (mid, hi) if tsuji_alpha(mid) > target else (lo, mid)
    return lo if abs(tsuji_alpha(lo) - target) <= abs(tsuji_alpha(hi) - target) else hi


def _pair_coeff(law) -> str:
    if law.name != "linear":
        raise InputError(f"[contact].law = {law.name!r}: the LAMMPS export writes the linear law (hooke) only")
    if law.restitution is not None:
        # eta_n = alpha(x) sqrt(m_eff kn) with alpha(x) = 2 c(e): refdem's per-pair restitution damping
        normal = f"hooke {_fmt(law.kn)} {_fmt(tsuji_input_for(law.restitution))} damping tsuji"
    else:
        normal = f"hooke {_fmt(law.kn)} {_fmt(law.gamma_n)} damping mass_velocity"
    if law.friction > 0:
        tangential = f"tangential linear_history {_fmt(law.kt)} {_fmt(law.tangential_damping)} {_fmt(law.friction)}"
    else:
        tangential = "tangential linear_nohistory 0.0 0.0"
    limit = " limit_damping" if law.clip_tension else ""
    return f"pair_coeff * * {normal} {tangential}{limit}"


def _input_script(sim, twin, kind, every, observe_every, box_y, source) -> str:
    scene, s = sim.scene, sim.state
    lx, ly = sim.box.size
    dt = twin.time.dt
    steps = twin.time.steps
    boundary = "p f p" if kind == "walls" else "p p p"
    head = f"""# LAMMPS input of {source}, written by `refdem export lammps` (docs/interop.md: each line's refdem key)
# run: lmp -in in.lmp      (reads data.lmp and masses.lmp; writes dump.lammpstrj, log.lammps{', walls.dat' if kind == 'walls' else ''})
units           lj                      # refdem scenes are dimensionless: d_small = 1, rho = 1
dimension       2
atom_style      sphere
atom_modify     map array
boundary        {boundary}
comm_modify     vel yes                 # the dashpots need the velocities of ghost atoms
read_data       data.lmp
include         masses.lmp
group           free type {FREE_TYPE}
group           bottom type {BOTTOM_TYPE}
group           top type {TOP_TYPE}
group           walls type {BOTTOM_TYPE} {TOP_TYPE}

# contact law: [contact] kn, restitution (or gamma_n), kt = kt_over_kn * kn, tangential_damping, friction
pair_style      granular
{_pair_coeff(scene.law)}
neigh_modify    exclude type {BOTTOM_TYPE} {BOTTOM_TYPE} exclude type {TOP_TYPE} {TOP_TYPE} exclude type {BOTTOM_TYPE} {TOP_TYPE}
neighbor        {_fmt(scene.skin)} bin            # [neighbours].skin (absolute)
neigh_modify    delay 0 every 1 check yes

timestep        {_fmt(dt)}                # [time].dt of the twin (dt_over_tc * t_c of the lightest pair)
fix             integrate free nve/sphere disc    # velocity Verlet, I = m r^2 / 2 (solid disks)
"""
    body = ""
    if kind == "walls":
        walls = sim.walls
        pressure = scene.walls.pressure
        n_top = int(np.count_nonzero(s.wall == 2))
        rate = twin.shear.shear_rate if twin.shear is not None else 0.0
        speed = rate * walls.gap
        assert speed == walls.speed
        body = f"""
# walls ([walls]): the bottom row is fixed (fix freeze: its m_eff in a contact is the partner's mass,
# and f_bottom holds the particles' force on it); the top row is one rigid body that keeps its x
# velocity U = shear_rate * H = {_fmt(speed)} and moves along y under P L_x = {_fmt(pressure)} * {_fmt(lx)}
velocity        top set {_fmt(speed)} 0.0 0.0 units box
fix             bottom bottom freeze
fix             load top addforce 0.0 {_fmt(-pressure * lx / n_top)} 0.0
fix             topwall top rigid single force * off on off torque * off off off
fix             flat all enforce2d

variable        lx equal {_fmt(lx)}
variable        tau equal f_bottom[1]/v_lx          # shear_stress_wall_bottom
variable        pyy equal -f_bottom[2]/v_lx         # normal_stress_bottom
variable        gap equal xcm(top,y)-{_fmt(walls.y_bottom)}       # gap H
variable        s equal step
variable        t equal time
fix             series all print {observe_every} "${{s}} ${{t}} ${{tau}} ${{pyy}} ${{gap}}" file walls.dat screen no title "# step time shear_stress_wall_bottom normal_stress_bottom gap"
"""
    elif kind == "lees-edwards":
        rate = twin.shear.shear_rate
        body = f"""
# Lees-Edwards ([shear] without walls): the periodic image above is shifted by xy = shear_rate * L_y * t;
# remap v changes the x velocity of an atom crossing y by shear_rate * L_y, as refdem's box does
fix             shear all deform 1 xy erate {_fmt(rate)} remap v flip yes
fix             flat all enforce2d
velocity        free ramp vx {_fmt(-0.5 * rate * ly)} {_fmt(0.5 * rate * ly)} y 0.0 {_fmt(ly)} sum yes units box
compute         press all pressure NULL virial     # LAMMPS's own pressure tensor (virial part)
variable        pxy equal c_press[4]
variable        pyy equal c_press[2]
variable        s equal step
variable        t equal time
fix             series all print {observe_every} "${{s}} ${{t}} ${{pxy}} ${{pyy}}" file stress.dat screen no title "# step time lammps_pxy_virial lammps_pyy_virial"
"""
    else:
        body = "fix             flat all enforce2d\n"
    tail = f"""
# output: a frame every [output].every steps at full precision, read back by refdem import lammps
dump            frames all custom {every} dump.lammpstrj id type x y diameter vx vy omegaz mass
dump_modify     frames format float %.17g sort id
thermo          {every}
thermo_style    custom step time ke press
run             {steps}
"""
    return head + body + tail


def _run_script(twin, kind, every) -> str:
    fixed = f"--fixed-types {BOTTOM_TYPE},{TOP_TYPE} " if kind == "walls" else ""
    series = " --series-b walls.dat" if kind == "walls" else (" --series-b stress.dat" if kind == "lees-edwards" else "")
    return f"""#!/bin/sh
# the LAMMPS run and its refdem twin, then the comparison (written by refdem export lammps)
set -e
cd "$(dirname "$0")"
${{LMP:-lmp}} -in in.lmp -log log.lammps > lammps.out
refdem import lammps dump.lammpstrj -o lammps.h5 {fixed}--friction {_fmt(twin.law.friction)} --dt {_fmt(twin.time.dt)} --quiet
refdem run twin.toml -o twin.h5 --quiet
refdem compare twin.h5 lammps.h5{series}
"""


# ----------------------------------------------------------------------------- series files
def read_series(path) -> dict:
    """Columns of a whitespace table with a ``# name name ...`` header (LAMMPS ``fix print``
    or ``fix ave/time`` output, as ``in.lmp`` writes it): name -> (K,) float array."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"cannot read {str(path)!r}: {exc.strerror}") from None
    names, rows = None, []
    for number, line in enumerate(text.splitlines(), 1):
        words = line.split()
        if not words:
            continue
        if words[0].startswith("#"):
            header = line.lstrip("#").split()
            if names is None and header:
                names = header
            continue
        if names is None:
            raise InputError(f"{path}:{number}: a series file needs a '# name name ...' header line first")
        if len(words) != len(names):
            raise InputError(f"{path}:{number}: expected {len(names)} values ({' '.join(names)}), got {len(words)}")
        try:
            rows.append([float(w) for w in words])
        except ValueError:
            raise InputError(f"{path}:{number}: not a number in {line.strip()[:60]!r}") from None
    if names is None or not rows:
        raise InputError(f"{path}: no rows (expected a '# step time name ...' header and numbers)")
    table = np.array(rows)
    return {name: table[:, k] for k, name in enumerate(names)}
