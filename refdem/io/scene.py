"""Scene files: the schema, the one validator, and the frozen :class:`Scene` it produces.

A scene is a TOML file read with the standard library's :mod:`tomllib`. Every key is
checked here and nowhere else; an error is an :class:`~refdem.errors.InputError` whose
message names the key and what is allowed (the CLI prints it on one line, exit status 2).

Sections and keys (units are dimensionless; lengths in particle diameters, density is
mass per area so m = density * pi r^2)::

    name = "..."                        # optional label
    [domain]    size = [Lx, Ly]; periodic = [true, true]
    [particles] position = [[x, y], ...]; velocity = [[vx, vy], ...] (optional)
                angular_velocity = [...] (optional); diameter = [...] or a number
                density = 1.0; overlap_tolerance = 0.1
                -- or generated: count = N; size_ratio = 1.4; fraction_large = 0.5
                   (bidisperse) or polydispersity = w (uniform in [d(1-w), d(1+w)]);
                   area_fraction = phi; speed = v0 (random directions); seed = 1
    [contact]   kn = ...; restitution = ... (or gamma_n = ...); kt_over_kn = 0.0
                friction = 0.0; tangential_damping = 0.5; clip_tension = false
    [time]      dt_over_tc = ... (or dt = ...); steps = ... (or duration = ...)
                dashpot_velocity = "predicted" (or "half-step", as most DEM codes)
    [output]    every = ... (steps between frames); file = "out.h5" (optional)
                contacts = true (write per-frame contact tables)
    [neighbours] skin = 0.3 (in units of the smallest diameter)

See ``docs/scenes.md`` for the full reference.
"""

from __future__ import annotations

import math
import tomllib
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from refdem.engine.boundary import Box
from refdem.engine.contact import ContactLaw, effective_mass
from refdem.engine.laws import DEFAULT_LAW, LAWS
from refdem.engine.neighbours import cell_grid, layer_numbering, most_cells, pairs_closer_than
from refdem.errors import InputError
from refdem.engine.state import State, disk_state

#: largest overlap allowed in a listed initial configuration, as a fraction of the smaller diameter
DEFAULT_OVERLAP_TOLERANCE = 0.1
#: area fraction at which disks are placed before they grow to a denser [prepare].area_fraction
PLACEMENT_FRACTION = 0.45
#: velocities the dashpots see (see :mod:`refdem.engine.integrate`); the first is the default
DASHPOT_VELOCITIES = ("predicted", "half-step")
#: integration schemes ([time].scheme): sub-step contact events resolved, or plain velocity Verlet
SCHEMES = ("resolved", "plain")
DEFAULT_SCHEME = "resolved"


# --------------------------------------------------------------------------- key checkers
class _Missing:
    pass


MISSING = _Missing()


def _where(section, key):
    return f"[{section}].{key}" if section else key


def _number(value, where, *, positive=False, nonnegative=False, integer=False, maximum=None):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        kind = "an integer" if integer else "a number"
        raise InputError(f"{where} must be {kind}, got {type(value).__name__} {value!r}")
    if integer and not isinstance(value, int):
        raise InputError(f"{where} must be an integer, got {value!r}")
    if not math.isfinite(value):
        raise InputError(f"{where} must be finite, got {value!r}")
    if positive and not value > 0:
        raise InputError(f"{where} must be > 0, got {value!r}")
    if nonnegative and value < 0:
        raise InputError(f"{where} must be >= 0, got {value!r}")
    if maximum is not None and value > maximum:
        raise InputError(f"{where} must be <= {maximum}, got {value!r}")
    return value


def _array(value, where, shape_tail, *, positive=False):
    """A list (of lists) of finite numbers with shape (n, *shape_tail)."""
    if not isinstance(value, list):
        raise InputError(f"{where} must be a list, got {type(value).__name__}")
    try:
        flat = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{where} must be a list of numbers{' pairs' if shape_tail else ''} of equal length") from None
    if any(isinstance(v, bool) for v in np.asarray(value, dtype=object).ravel()):
        raise InputError(f"{where} must hold numbers, not booleans")
    if flat.ndim != 1 + len(shape_tail) or flat.shape[1:] != tuple(shape_tail):
        want = "[[x, y], ...]" if shape_tail == (2,) else "[a, b, ...]"
        raise InputError(f"{where} must have the form {want}, got an array of shape {flat.shape}")
    if not np.all(np.isfinite(flat)):
        bad = int(np.argwhere(~np.isfinite(flat))[0][0])
        raise InputError(f"{where}[{bad}] is not finite (NaN or inf)")
    if positive and np.any(flat <= 0):
        bad = int(np.argwhere(flat <= 0)[0][0])
        raise InputError(f"{where}[{bad}] must be > 0, got {float(flat.ravel()[bad])!r}")
    return flat


def _bool(value, where):
    if not isinstance(value, bool):
        raise InputError(f"{where} must be true or false, got {value!r}")
    return value


def _string(value, where, choices=None):
    if not isinstance(value, str):
        raise InputError(f"{where} must be a string, got {value!r}")
    if choices is not None and value not in choices:
        raise InputError(f"{where} must be one of {', '.join(repr(c) for c in choices)}, got {value!r}")
    return value


#: allowed keys per section (the interface: see docs/scenes.md)
SCHEMA = {
    "": {"name", "seed"},
    "domain": {"size", "periodic"},
    "particles": {
        "position", "velocity", "angular_velocity", "diameter", "density", "overlap_tolerance",
        "count", "size_ratio", "fraction_large", "polydispersity", "area_fraction", "speed", "seed", "from",
    },
    "contact": {"law", "kn", "restitution", "gamma_n", "kt_over_kn", "friction", "tangential_damping", "clip_tension",
                *(key for law in LAWS.values() for key in law.KEYS)},
    "time": {"dt", "dt_over_tc", "steps", "duration", "dashpot_velocity", "scheme"},
    "output": {"every", "file", "contacts", "observe_every", "dissipation"},
    "neighbours": {"skin"},
    "walls": {"diameter", "spacing", "pressure", "mass"},
    "shear": {"inertial_number", "savage_number", "shear_rate", "strain", "pressure"},
    "prepare": {"kinetic_ratio", "kinetic_floor", "max_steps", "drag", "area_fraction", "growth_steps", "check_every",
                "pressure_tolerance"},
}


def _check_keys(raw: dict):
    for key, value in raw.items():
        if key in SCHEMA and key != "":
            if not isinstance(value, dict):
                raise InputError(f"[{key}] must be a table (section), got {value!r}")
            unknown = sorted(set(value) - SCHEMA[key])
            if unknown:
                raise InputError(
                    f"unknown key [{key}].{unknown[0]} (allowed in [{key}]: {', '.join(sorted(SCHEMA[key]))})"
                )
        elif key not in SCHEMA[""]:
            sections = ", ".join(f"[{s}]" for s in SCHEMA if s)
            raise InputError(f"unknown key {key!r} at the top level (allowed: {', '.join(sorted(SCHEMA['']))} and the sections {sections})")


def _get(raw, section, key, default=MISSING):
    table = raw.get(section, {}) if section else raw
    if key in table:
        return table[key]
    if default is MISSING:
        raise InputError(f"missing key {_where(section, key)}")
    return default


# --------------------------------------------------------------------------- the scene
@dataclass(frozen=True)
class TimeStepping:
    """dt : time step.  steps : number of steps of the run.  tc_min : shortest binary contact time."""

    dt: float
    steps: int
    tc_min: float
    stability_limit: float
    dashpot_velocity: str = "predicted"
    scheme: str = "plain"


@dataclass(frozen=True)
class Output:
    """every : steps between frames.  observe_every : steps between observable rows (divides every).
    file : default trajectory name.  contacts : write per-frame contact tables.
    dissipation : track the dissipated energy every step (off: no ``dissipated_energy``)."""

    every: int
    file: str | None
    contacts: bool
    observe_every: int = 0
    #: track the dissipated energy (one more pass over the contacts per step)
    dissipation: bool = True

    def __post_init__(self):
        if not self.observe_every:
            object.__setattr__(self, "observe_every", self.every)


@dataclass(frozen=True)
class ShearSpec:
    """Imposed shear. shear_rate : gdot (1/time), from ``inertial_number`` I = gdot d / sqrt(P / rho)
    or ``savage_number`` Sa = I^2 if given so; strain : total strain of the shear stage (or None:
    the run length is [time].steps)."""

    shear_rate: float
    strain: float | None
    inertial_number: float | None


@dataclass(frozen=True)
class PrepareSpec:
    """Preparation stage before the shear: compress (walls: under P; Lees-Edwards: by growing
    the disks to ``area_fraction`` over ``growth_steps``) with viscous ``drag`` (1/time), until
    the kinetic energy is below ``kinetic_ratio`` times the elastic energy or below
    ``kinetic_floor`` per particle and (walls) the particles hold the top wall at P within
    ``pressure_tolerance`` (relative), checked every ``check_every`` steps, at most ``max_steps``."""

    kinetic_ratio: float
    kinetic_floor: float
    max_steps: int
    drag: float
    area_fraction: float | None
    growth_steps: int
    check_every: int
    pressure_tolerance: float = 0.01
    #: final / initial diameter of the growing disks (1 with walls)
    growth_factor: float = 1.0


@dataclass(frozen=True)
class Scene:
    """A validated scene. Build with :func:`load_scene` or :func:`scene_from_dict`.

    ``initial`` is the initial :class:`~refdem.engine.state.State` (copied by each simulation);
    ``text`` the TOML source (stored in trajectories under ``/parameters``).
    """

    name: str
    box: Box
    law: ContactLaw
    time: TimeStepping
    output: Output
    skin: float
    initial: State = field(repr=False)
    text: str = field(repr=False, default="")
    seed: int = 0
    walls: "WallSpec | None" = None
    shear: ShearSpec | None = None
    prepare: PrepareSpec | None = None
    #: restart data of the packing this scene starts from ([particles].from), or None
    start: dict | None = field(repr=False, default=None)

    @property
    def density(self) -> float:
        free = self.initial.wall == 0
        return float(self.initial.mass[free][0] / (np.pi * self.initial.radius[free][0] ** 2))

    @property
    def mean_diameter(self) -> float:
        return float(2.0 * self.initial.radius[self.initial.wall == 0].mean())

    @property
    def n(self) -> int:
        return self.initial.n

    @property
    def file_stem(self) -> str:
        """The scene's name as a file name (the default trajectory is ``<file_stem>.h5``)."""
        return file_stem(self.name)

    def with_steps(self, steps: int) -> "Scene":
        """The same scene run for a different number of steps."""
        from dataclasses import replace

        return replace(self, time=replace(self.time, steps=int(steps)))


def file_stem(name: str) -> str:
    """A name made safe as a file name in the current folder: characters other than letters, digits,
    ``-``, ``_`` and ``.`` become ``_``; no leading dots (no hidden files, no ``..``); never empty."""
    import re

    stem = re.sub(r"[^A-Za-z0-9._-]", "_", name).lstrip(".")
    return stem or "scene"


#: largest ratio of a box edge to the smallest diameter (positions keep about 6 digits below a diameter)
MAX_SCALE_RATIO = 1e9
#: smallest time step in units of the time a unit speed takes to cross the smallest diameter, and
#: the largest number of steps of a run: below / above them a run cannot work in float64
MIN_DT_OVER_CROSSING = 1e-12
MAX_STEPS = 10**12
#: bytes a particle needs at least (state, neighbour list, contacts), for the memory check
BYTES_PER_PARTICLE = 2000


def _memory_bytes():
    import os

    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def _check_count(count, where):
    memory = _memory_bytes()
    if memory is not None and count * BYTES_PER_PARTICLE > memory:
        raise InputError(f"{where} = {count} needs more than {count * BYTES_PER_PARTICLE / 1e9:.3g} GB of memory; "
                         f"this machine has {memory / 1e9:.3g} GB")


def _check_scales(box, diameter, where):
    d_min, d_max = float(np.min(diameter)), float(np.max(diameter))
    ratio = max(box.size) / d_min
    if not ratio <= MAX_SCALE_RATIO:
        raise InputError(f"[domain].size {list(box.size)} is {ratio:.3g} times the smallest diameter {d_min:g} ({where}); "
                         f"at most {MAX_SCALE_RATIO:g} (positions would lose the precision of a contact)")
    if d_max > min(box.size):
        raise InputError(f"{where}: the largest diameter {d_max:g} exceeds the box {list(box.size)}")


def load_scene(path) -> Scene:
    """Read and validate a TOML scene file; raises :class:`InputError` naming the problem.

    A relative ``[particles].from`` path is taken relative to the scene file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot read scene file {str(path)!r}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"scene file {str(path)!r} is not UTF-8 text (byte {exc.start}: {exc.object[exc.start:exc.start + 1]!r}); "
                         "a scene is a TOML text file") from None
    return scene_from_text(text, source=str(path), base=path.parent)


def scene_from_text(text: str, source="<scene>", base=None) -> Scene:
    """Parse TOML text and validate it (see :func:`scene_from_dict`)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{source} is not valid TOML: {exc}") from None
    except RecursionError:
        raise InputError(f"{source}: arrays or tables are nested too deeply") from None
    return scene_from_dict(raw, text=text, base=base)


def scene_from_dict(raw: dict, text: str | None = None, base=None) -> Scene:
    """Validate a scene given as nested dicts (the parsed TOML). The one place that checks input.

    ``base`` : folder against which a relative ``[particles].from`` is resolved."""
    try:
        return _scene_from_dict(raw, text, base)
    except RecursionError:
        raise InputError("arrays are nested too deeply (a scene needs at most [[x, y], ...])") from None


def _scene_from_dict(raw: dict, text, base) -> Scene:
    _check_keys(raw)
    name = _string(_get(raw, "", "name", "scene"), "name")
    if len(name) > 200:
        raise InputError(f"name is {len(name)} characters long; at most 200")
    seed = _number(_get(raw, "", "seed", 0), "seed", integer=True, nonnegative=True)

    # domain
    size = _array(_get(raw, "domain", "size"), "[domain].size", (), positive=True)
    if size.shape != (2,):
        raise InputError(f"[domain].size must be [Lx, Ly], got {len(size)} numbers")
    periodic = _get(raw, "domain", "periodic", [True, True])
    if not (isinstance(periodic, list) and len(periodic) == 2 and all(isinstance(p, bool) for p in periodic)):
        raise InputError(f"[domain].periodic must be [true|false, true|false], got {periodic!r}")
    box = Box(size=(float(size[0]), float(size[1])), periodic=(periodic[0], periodic[1]))
    walls = _walls(raw, box)

    start = None
    if "from" in raw.get("particles", {}):
        initial, start = _particles_from_file(raw, box, walls, base)
    else:
        initial = _particles(raw, box, seed, walls)
    law = _contact_law(raw)
    prepare = _prepare(raw, box, walls, initial)
    if prepare is not None and prepare.growth_factor != 1.0:
        # masses are those of the grown disks from the start (the growth only closes the gaps)
        final = initial.radius * prepare.growth_factor
        initial.mass = initial.mass * prepare.growth_factor**2
        initial.inertia = 0.5 * initial.mass * final**2
    shear = _shear(raw, box, walls, initial)
    time = _time_stepping(raw, law, initial, shear)
    time = replace(time, scheme=_scheme(raw, time))

    every = _number(_get(raw, "output", "every", max(1, time.steps // 100)), "[output].every", integer=True, positive=True)
    file = _get(raw, "output", "file", None)
    if file is not None:
        _string(file, "[output].file")
    contacts = _bool(_get(raw, "output", "contacts", True), "[output].contacts")
    observe_every = _number(_get(raw, "output", "observe_every", every), "[output].observe_every", integer=True,
                            positive=True)
    dissipation = _bool(_get(raw, "output", "dissipation", True), "[output].dissipation")
    if every % observe_every:
        raise InputError(f"[output].observe_every = {observe_every} must divide [output].every = {every}")
    d_min = 2.0 * float(initial.radius.min())
    skin = _number(_get(raw, "neighbours", "skin", 0.3), "[neighbours].skin", positive=True) * d_min
    cutoff = 2.0 * float(initial.radius.max()) * (prepare.growth_factor if prepare is not None else 1.0) + skin
    for axis, edge in ((0, "L_x"), (1, "L_y")):
        if box.periodic[axis] and box.size[axis] <= 2.0 * cutoff:
            raise InputError(f"[domain].size: the periodic {edge} = {box.size[axis]:g} is too small: it must exceed twice the largest "
                             f"diameter plus skin ({2.0 * cutoff:g}) so that each pair has one nearest image")
    if text is None:  # every value is valid now, so it renders
        text = _dump_toml(raw)
    return Scene(
        name=name, box=box, law=law, time=time, output=Output(every, file, contacts, observe_every, dissipation), skin=skin,
        initial=initial, text=text, seed=seed, walls=walls, shear=shear, prepare=prepare, start=start,
    )


def _particles(raw, box: Box, scene_seed: int, walls=None) -> State:
    section = raw.get("particles")
    if section is None:
        raise InputError("missing section [particles]")
    density = _number(_get(raw, "particles", "density", 1.0), "[particles].density", positive=True)
    tolerance = _number(
        _get(raw, "particles", "overlap_tolerance", DEFAULT_OVERLAP_TOLERANCE), "[particles].overlap_tolerance",
        nonnegative=True, maximum=1.0,
    )
    listed = "position" in section
    generated = "count" in section
    if listed == generated:
        raise InputError("[particles] needs either position = [[x, y], ...] or count = N (a generated packing), not both")
    if listed:
        for key in ("size_ratio", "fraction_large", "polydispersity", "area_fraction", "speed", "seed"):
            if key in section:
                raise InputError(f"[particles].{key} only applies to generated particles (count = N)")
        position = _array(section["position"], "[particles].position", (2,))
        n = len(position)
        if n == 0:
            raise InputError("[particles].position is empty: a scene needs at least one particle")
        diameter = _get(raw, "particles", "diameter")
        if isinstance(diameter, list):
            diameter = _array(diameter, "[particles].diameter", (), positive=True)
        else:
            diameter = np.full(n, _number(diameter, "[particles].diameter", positive=True), dtype=float)
        velocity = section.get("velocity")
        velocity = None if velocity is None else _array(velocity, "[particles].velocity", (2,))
        omega = section.get("angular_velocity")
        omega = None if omega is None else _array(omega, "[particles].angular_velocity", ())
        for key, arr in (("diameter", diameter), ("velocity", velocity), ("angular_velocity", omega)):
            if arr is not None and len(arr) != n:
                raise InputError(f"[particles].{key} has {len(arr)} entries but [particles].position has {n}")
        _check_scales(box, diameter, "[particles].diameter")
    else:
        for key in ("velocity", "angular_velocity"):
            if key in section:
                raise InputError(f"[particles].{key} only applies to listed particles (position = [[x, y], ...]); "
                                 "generated particles take [particles].speed")
        grow_to = raw.get("prepare", {}).get("area_fraction") if walls is None else None
        position, diameter, velocity, omega = _generate({**section, "_grow_to": grow_to}, box, scene_seed, walls)
    _check_inside(position, box)
    wall = None
    if walls is not None:
        position, diameter, velocity, omega, wall = _add_walls(position, diameter, velocity, omega, box, walls)
    state = disk_state(position, diameter, density, velocity, omega, wall)
    _check_overlaps(state, box, tolerance)
    return state


def _add_walls(position, diameter, velocity, omega, box, walls):
    """Append the two wall rows (bottom at y = d_w/2, top at y = L_y - d_w/2) to the particles."""
    from refdem.engine.walls import wall_rows

    d_w = walls.diameter
    free_y = position[:, 1]
    low, high = d_w, box.size[1] - d_w
    bad = np.nonzero((free_y - 0.5 * diameter < low - 1e-12) | (free_y + 0.5 * diameter > high + 1e-12))[0]
    if bad.size:
        k = int(bad[0])
        raise InputError(f"[particles].position[{k}] overlaps a wall: with walls, particles must lie in "
                         f"{low} < y +- r < {high}")
    rows, label = wall_rows(walls, box.size[0], 0.5 * d_w, box.size[1] - 0.5 * d_w)
    n, k = len(position), len(rows)
    velocity = np.zeros((n, 2)) if velocity is None else velocity
    omega = np.zeros(n) if omega is None else omega
    return (np.vstack([position, rows]), np.concatenate([diameter, np.full(k, d_w)]),
            np.vstack([velocity, np.zeros((k, 2))]), np.concatenate([omega, np.zeros(k)]),
            np.concatenate([np.zeros(n, np.int8), label]))


def _walls(raw, box: Box):
    from refdem.engine.walls import WallSpec

    if "walls" not in raw:
        return None
    if box.periodic != (True, False):
        raise InputError("[walls] needs [domain].periodic = [true, false] (periodic along the flow x, walls along y)")
    d = _number(_get(raw, "walls", "diameter", 1.0), "[walls].diameter", positive=True)
    spacing = _number(_get(raw, "walls", "spacing", d), "[walls].spacing", positive=True)
    pressure = _number(_get(raw, "walls", "pressure"), "[walls].pressure", positive=True)
    mass = _get(raw, "walls", "mass", None)
    if mass is not None:
        mass = _number(mass, "[walls].mass", positive=True)
    return WallSpec(diameter=d, spacing=spacing, pressure=pressure, mass=mass)


def _shear(raw, box: Box, walls, state: State):
    if "shear" not in raw:
        return None
    section = raw["shear"]
    given = [k for k in ("inertial_number", "savage_number", "shear_rate") if k in section]
    if len(given) != 1:
        raise InputError("[shear] needs exactly one of inertial_number, savage_number or shear_rate")
    if walls is None and not all(box.periodic):
        raise InputError("[shear] needs [walls] (rough-wall shear) or a fully periodic box (Lees-Edwards)")
    free = state.wall == 0
    d_mean = float(2.0 * state.radius[free].mean())
    rho = float(state.mass[free][0] / (np.pi * state.radius[free][0] ** 2))
    inertial = None
    if given[0] == "shear_rate":
        rate = _number(section["shear_rate"], "[shear].shear_rate", positive=True)
        if "pressure" in section:
            raise InputError("[shear].pressure only converts an inertial or Savage number to a shear rate")
    else:
        if given[0] == "inertial_number":
            inertial = _number(section["inertial_number"], "[shear].inertial_number", positive=True, maximum=1.0)
        else:
            inertial = math.sqrt(_number(section["savage_number"], "[shear].savage_number", positive=True, maximum=1.0))
        if walls is not None:
            if "pressure" in section:
                raise InputError("[shear].pressure is not used with walls: the wall pressure [walls].pressure sets I")
            pressure = walls.pressure
        else:
            pressure = _number(_get(raw, "shear", "pressure"), "[shear].pressure (the pressure that defines I under "
                               "Lees-Edwards)", positive=True)
        rate = inertial * math.sqrt(pressure / rho) / d_mean
    strain = section.get("strain")
    if strain is not None:
        strain = _number(strain, "[shear].strain", nonnegative=True)
    return ShearSpec(shear_rate=float(rate), strain=strain, inertial_number=inertial)


def _prepare(raw, box: Box, walls, state: State):
    if "prepare" not in raw:
        return None
    where = "[prepare]"
    if walls is None and not all(box.periodic):
        raise InputError(f"{where} needs [walls] (compression under P) or a fully periodic box (growth to an area fraction)")
    phi = raw["prepare"].get("area_fraction")
    growth_steps = _number(_get(raw, "prepare", "growth_steps", 20000), f"{where}.growth_steps", integer=True, positive=True)
    if walls is not None and phi is not None:
        raise InputError(f"{where}.area_fraction applies to Lees-Edwards boxes; with walls the pressure sets the density")
    if walls is None:
        if phi is None:
            raise InputError(f"{where}.area_fraction is needed without walls (the disks grow to it)")
        phi = _number(phi, f"{where}.area_fraction", positive=True, maximum=0.95)
        phi_now = float(np.sum(np.pi * state.radius**2) / box.area)
        if phi < phi_now:
            raise InputError(f"{where}.area_fraction = {phi} is below the initial {phi_now:.4f}: growth only compresses")
        growth_factor = math.sqrt(phi / phi_now)
    else:
        growth_factor = 1.0
    return PrepareSpec(
        kinetic_ratio=_number(_get(raw, "prepare", "kinetic_ratio", 1e-3), f"{where}.kinetic_ratio", positive=True),
        kinetic_floor=_number(_get(raw, "prepare", "kinetic_floor", 1e-14), f"{where}.kinetic_floor", nonnegative=True),
        max_steps=_number(_get(raw, "prepare", "max_steps", 500_000), f"{where}.max_steps", integer=True, positive=True),
        drag=_number(_get(raw, "prepare", "drag", 0.0), f"{where}.drag", nonnegative=True),
        area_fraction=phi, growth_steps=growth_steps, growth_factor=growth_factor,
        check_every=_number(_get(raw, "prepare", "check_every", 100), f"{where}.check_every", integer=True, positive=True),
        pressure_tolerance=_number(_get(raw, "prepare", "pressure_tolerance", 0.01), f"{where}.pressure_tolerance",
                                   positive=True),
    )


def _particles_from_file(raw, box: Box, walls, base):
    """Start from the last frame of a trajectory (a prepared packing): state, springs, wall state."""
    from .h5md import Trajectory

    section = raw["particles"]
    allowed = {"from"}
    extra = sorted(set(section) - allowed)
    if extra:
        raise InputError(f"[particles].{extra[0]} cannot be combined with [particles].from (the packing is read from the file)")
    path = _string(section["from"], "[particles].from")
    path = Path(path) if base is None or Path(path).is_absolute() else Path(base) / path
    with Trajectory(path) as traj:
        data = traj.restart_data()
        size = traj.box_size
        periodic = traj.periodic
        state = disk_state(data["position"], traj.particle_array("diameter"), 1.0, data["velocity"], data["omega"],
                           traj.particle_array("wall"))
        state.mass = np.array(traj.particle_array("mass"), dtype=float)
        state.inertia = 0.5 * state.mass * state.radius**2
    if tuple(float(v) for v in size) != box.size or tuple(periodic) != box.periodic:
        raise InputError(f"[particles].from = {str(path)!r}: its box {tuple(size)} periodic {tuple(periodic)} differs "
                         f"from [domain] {box.size} periodic {box.periodic}")
    if (walls is None) != (not np.any(state.wall)):
        raise InputError(f"[particles].from = {str(path)!r}: the packing {'has' if np.any(state.wall) else 'has no'} "
                         "walls but the scene says otherwise")
    data["source"] = str(path)
    return state, data


def _generate(section, box: Box, scene_seed, walls=None):
    """Particles from a size distribution, placed at random without overlaps (random sequential addition),
    numbered layer by layer along the flow (:func:`refdem.engine.neighbours.layer_numbering`)."""
    where = "[particles]"
    count = _number(section["count"], f"{where}.count", integer=True, positive=True)
    _check_count(count, f"{where}.count")
    d_small = _number(section.get("diameter", 1.0), f"{where}.diameter", positive=True)
    seed = _number(section.get("seed", scene_seed), f"{where}.seed", integer=True, nonnegative=True)
    rng = np.random.default_rng(seed)
    if "polydispersity" in section and ("size_ratio" in section or "fraction_large" in section):
        raise InputError(f"{where}: give size_ratio/fraction_large (bidisperse) or polydispersity, not both")
    if "polydispersity" in section:
        width = _number(section["polydispersity"], f"{where}.polydispersity", nonnegative=True, maximum=0.9)
        diameter = d_small * rng.uniform(1.0 - width, 1.0 + width, count)
    else:
        ratio = _number(section.get("size_ratio", 1.0), f"{where}.size_ratio", positive=True)
        if ratio < 1.0:
            raise InputError(f"{where}.size_ratio must be >= 1 (large / small diameter), got {ratio}")
        fraction = _number(section.get("fraction_large", 0.5 if ratio > 1 else 0.0), f"{where}.fraction_large",
                           nonnegative=True, maximum=1.0)
        n_large = int(round(fraction * count))
        diameter = np.full(count, d_small)
        diameter[rng.permutation(count)[:n_large]] = d_small * ratio
    _check_scales(box, diameter, f"{where}.diameter")
    region = (0.0, box.size[1]) if walls is None else (walls.diameter, box.size[1] - walls.diameter)
    phi_box = float(np.sum(np.pi * diameter**2 / 4) / (box.size[0] * (region[1] - region[0])))
    phi = section.get("area_fraction")
    if phi is not None:
        phi = _number(phi, f"{where}.area_fraction", positive=True, maximum=0.9)
        if abs(phi - phi_box) > 0.01 * phi:
            raise InputError(
                f"{where}.area_fraction = {phi} but {count} particles in a {box.size[0]} x {box.size[1]} box "
                f"fill {phi_box:.4f}; change [domain].size or count"
            )
    grow_to = section.get("_grow_to")
    if grow_to is not None and phi_box > PLACEMENT_FRACTION:
        # Lees-Edwards preparation: place smaller disks; they grow to these diameters in [prepare]
        diameter = diameter * math.sqrt(PLACEMENT_FRACTION / phi_box)
        phi_box = PLACEMENT_FRACTION
    if phi_box > 0.55:
        raise InputError(
            f"{where}: {count} particles fill {phi_box:.3f} of the box; random placement without overlaps "
            "works up to about 0.55 (prepare denser packings by compression)"
        )
    position = _place_without_overlaps(diameter, box, rng, f"{where}.count", region=region if walls else None)
    order = layer_numbering(position, diameter)  # neighbours get close ids: cache-friendly loops
    position, diameter = position[order], diameter[order]
    velocity = None
    speed = section.get("speed")
    if speed is not None:
        speed = _number(speed, f"{where}.speed", nonnegative=True)
        angle = rng.uniform(0.0, 2.0 * np.pi, count)
        velocity = speed * np.column_stack([np.cos(angle), np.sin(angle)])
        # zero total momentum: subtract the mass-weighted mean (mass ~ diameter^2 at one density)
        weight = diameter**2
        velocity -= (weight[:, None] * velocity).sum(axis=0) / weight.sum()
    return position, diameter, velocity, None


def _place_without_overlaps(diameter, box: Box, rng, where, batch=64, max_batches=200, region=None):
    """Random sequential addition, largest particles first.

    Each particle tries ``batch`` random positions at a time and takes the first that overlaps
    no particle placed before it (``|d|^2 < (r_i + r_j)^2`` at the box's minimum image). The
    particles placed so far are kept in a grid of cells of side >= d_max (:class:`_PlacedGrid`),
    so a trial is compared only with the particles of the 3 x 3 cells around it. Works up to an
    area fraction of about 0.5.
    """
    order = np.argsort(-diameter, kind="stable")
    lo = np.array([0.0 if p else 0.5 * diameter.max() for p in box.periodic])
    hi = np.array(box.size) - lo
    if region is not None:  # keep clear of the wall rows
        lo[1], hi[1] = region[0] + 0.5 * diameter.max(), region[1] - 0.5 * diameter.max()
    position = np.empty((len(diameter), 2))
    placed = _PlacedGrid(box, float(diameter.max()), len(diameter))
    for count, k in enumerate(order):
        d = diameter[k]
        for _ in range(max_batches):
            trial = lo + (hi - lo) * rng.random((batch, 2))
            t, near = placed.near(trial)
            sep, _ = box.displacement(trial[t], position[near])
            reach = 0.5 * (d + diameter[near])
            hit = np.einsum("ij,ij->i", sep, sep) < reach * reach
            good = np.nonzero(np.bincount(t[hit], minlength=batch) == 0)[0]
            if good.size:
                position[k] = trial[good[0]]
                placed.add(k, position[k])
                break
        else:
            raise InputError(f"{where}: could not place particle {count + 1} without overlap; use a larger box")
    return position


class _PlacedGrid:
    """The rows placed so far by random sequential addition, in cells of side >= ``cutoff`` (at most
    about 4 cells per particle along each axis): :meth:`near` lists, for trial points, the rows
    in the 3 x 3 cells around each (wrapped along periodic axes), which include every row closer
    than ``cutoff``."""

    def __init__(self, box: Box, cutoff, n):
        self.periodic = box.periodic
        # cells on [0, L) along both axes (the trial points lie in the box), as the cell lists lay them
        grids = [cell_grid(0.0, length, cutoff, length, True, most_cells(n)) for length in box.size]
        self.side = [side for _, side, _ in grids]
        self.count = [count for _, _, count in grids]
        self.rows = [[] for _ in range(self.count[0] * self.count[1])]

    def _cell(self, point):
        return [min(max(int(point[axis] // self.side[axis]), 0), self.count[axis] - 1) for axis in (0, 1)]

    def _around(self, cell, axis):
        """The cells next to ``cell`` along ``axis``, itself included (wrapped if the axis is periodic)."""
        count = self.count[axis]
        if self.periodic[axis]:
            return [(cell + step) % count for step in (-1, 0, 1)]
        return [c for c in (cell - 1, cell, cell + 1) if 0 <= c < count]

    def add(self, row, point):
        cx, cy = self._cell(point)
        self.rows[cx * self.count[1] + cy].append(int(row))

    def near(self, points):
        """(trial index, row) int64 arrays: every placed row in the cells around each point."""
        trial, rows = [], []
        for t, point in enumerate(points):
            cx, cy = self._cell(point)
            for x in self._around(cx, 0):
                for y in self._around(cy, 1):
                    cell = self.rows[x * self.count[1] + y]
                    rows.extend(cell)
                    trial.extend([t] * len(cell))
        return np.array(trial, dtype=np.int64), np.array(rows, dtype=np.int64)


def _check_inside(position, box: Box):
    for axis, name in ((0, "x"), (1, "y")):
        column = position[:, axis]
        outside = np.nonzero((column < 0) | (column >= box.size[axis]))[0]
        if outside.size:
            k = int(outside[0])
            raise InputError(
                f"[particles].position[{k}] = {position[k].tolist()} is outside the box: "
                f"{name} must be in [0, {box.size[axis]})"
            )


def _check_overlaps(state: State, box: Box, tolerance: float):
    if state.n < 2:
        return
    i, j = pairs_closer_than(box, state.position, 2.0 * float(state.radius.max()))
    if len(i) == 0:
        return
    d, _ = box.displacement(state.position[i], state.position[j])
    overlap = state.radius[i] + state.radius[j] - np.sqrt(np.einsum("ij,ij->i", d, d))
    relative = overlap / (2.0 * np.minimum(state.radius[i], state.radius[j]))
    worst = int(np.argmax(relative))
    if relative[worst] > tolerance:
        a, b = sorted((int(i[worst]), int(j[worst])))
        raise InputError(
            f"[particles]: particles {a} and {b} overlap by {relative[worst]:.3g} of the smaller diameter; "
            f"allowed up to [particles].overlap_tolerance = {tolerance}"
        )


def _contact_law(raw) -> ContactLaw:
    if "contact" not in raw:
        raise InputError("missing section [contact]")
    name = _string(_get(raw, "contact", "law", DEFAULT_LAW), "[contact].law", sorted(LAWS))
    law = LAWS[name]
    for other in LAWS.values():
        for key in set(other.KEYS) - set(law.KEYS):
            if key in raw["contact"]:
                raise InputError(f"[contact].{key} belongs to law = {other.name!r}, not to law = {name!r}")
    extra = {key: _number(_get(raw, "contact", key, default), f"[contact].{key}", **constraints)
             for key, (default, constraints) in law.KEYS.items()}
    kn = _number(_get(raw, "contact", "kn"), "[contact].kn", positive=True)
    has_e, has_g = "restitution" in raw["contact"], "gamma_n" in raw["contact"]
    if has_e == has_g:
        raise InputError("[contact] needs exactly one of restitution = e (0 < e <= 1) or gamma_n = rate (>= 0)")
    damping_key = "restitution" if has_e else "gamma_n"
    if damping_key not in law.DAMPING:
        raise InputError(f"[contact].{damping_key} is not available with law = {name!r} (use {' or '.join(law.DAMPING)})")
    restitution = gamma_n = None
    if has_e:
        restitution = _number(raw["contact"]["restitution"], "[contact].restitution", positive=True, maximum=1.0)
    else:
        gamma_n = _number(raw["contact"]["gamma_n"], "[contact].gamma_n", nonnegative=True)
    friction = _number(_get(raw, "contact", "friction", 0.0), "[contact].friction", nonnegative=True)
    kt_over_kn = _number(_get(raw, "contact", "kt_over_kn", 0.0 if friction == 0 else 2.0 / 7.0), "[contact].kt_over_kn",
                         nonnegative=True)
    if friction > 0 and kt_over_kn == 0:
        raise InputError("[contact].kt_over_kn must be > 0 when [contact].friction > 0 (a tangential spring is needed)")
    tangential_damping = _number(_get(raw, "contact", "tangential_damping", 0.5), "[contact].tangential_damping",
                                 nonnegative=True)
    clip = _bool(_get(raw, "contact", "clip_tension", False), "[contact].clip_tension")
    with np.errstate(over="ignore"):
        for key, value in (("kn", kn), ("friction", friction * max(kn, kt_over_kn * kn)),
                           ("kt_over_kn", kt_over_kn * kn), ("gamma_n", (gamma_n or 0.0) * kn)):
            if not value < 1e150:
                raise InputError(f"[contact].{key}: the contact forces it makes overflow (a product of {value:.3g}); "
                                 "use values a run can represent (kn, friction * kn < 1e150)")
    return law(kn=kn, kt=kt_over_kn * kn, friction=friction, restitution=restitution, gamma_n=gamma_n,
               tangential_damping=tangential_damping, clip_tension=clip, **extra)


def stiffest_pair(law: ContactLaw, state: State, dashpot_velocity: str = "predicted"):
    """(t_c, dt_max, mode) of the lightest pair: its binary contact time, the largest stable time
    step of velocity Verlet on its contact modes, and a description of the mode that sets it.

    A contact mode of frequency :math:`\\omega_0` and damping ratio
    :math:`c = \\beta/\\omega_0` (:math:`\\beta = \\eta/2m`) is stable under velocity Verlet for

    .. math:: \\omega_0\\,\\Delta t < 2\\left(\\sqrt{1 + k^2c^2} - k\\,c\\right),

    ``k = 2`` when the dashpot sees the predicted full-step velocity, ``k = 1`` when it sees
    the half-step velocity (both 2 without damping). It is where a root of the step's
    amplification polynomial leaves the unit circle at -1: predicted,
    :math:`\\lambda^3 - (2 - w^2 - 3b)\\lambda^2 + (1 - 4b)\\lambda + b` with
    :math:`w = \\omega_0\\Delta t`, :math:`b = \\beta\\Delta t`; half-step,
    :math:`\\lambda^2 - (2 - w^2 - 2b)\\lambda + 1 - 2b` (docs/accuracy.md). The modes and t_c
    are the law's (:meth:`refdem.engine.laws.Law.contact_modes`; a nonlinear law linearises at its
    velocity scale): for the linear law the normal one, :math:`\\sqrt{k_n/m_\\mathrm{eff}}` with
    :math:`\\eta_n`, and with friction the tangential mode with rotation,
    :math:`\\sqrt{3 k_t/m_\\mathrm{eff}}` with :math:`\\eta_t` for solid disks (inverse effective
    mass along t: 1/m_i + 1/m_j + R_i^2/I_i + R_j^2/I_j = 3/m_eff). The lightest pair is the worst one (largest omega_0 dt; with ``restitution``
    every pair has the same c, with ``gamma_n`` the same beta). Pairs of two wall particles
    do not count.
    """
    free_mass = state.mass[state.wall == 0]
    if len(free_mass) == 0:
        raise InputError("[particles]: every particle is glued to a wall; nothing moves")
    lightest = np.sort(free_mass)[:2]
    # a lone free particle can only touch wall particles, which move rigidly (infinite mass)
    m_eff = float(lightest[0]) if len(lightest) == 1 else float(effective_mass(lightest[0], lightest[1]))
    # the smaller disk of the lightest pair (the velocity scale of a nonlinear law)
    diameter = 2.0 * float(state.radius[state.wall == 0][np.argsort(free_mass, kind="stable")[0]])
    tc, modes = law.contact_modes(m_eff, diameter)
    k = 1.0 if dashpot_velocity == "half-step" else 2.0
    best = None
    for name, omega_sq, gamma in modes:
        omega = math.sqrt(omega_sq)
        if not 0.0 < omega < math.inf:
            raise InputError(f"[contact]: the {name} mode of the lightest pair has no finite nonzero frequency "
                             f"(omega^2 = {omega_sq:.3g}): kn, kt_over_kn or the masses are out of floating-point range")
        c = abs(0.5 * gamma / omega)  # abs: e = 1 gives -0.0
        w_max = 2.0 * (math.sqrt(1.0 + (k * c) ** 2) - k * c)
        if best is None or w_max / omega < best[0]:
            best = (w_max / omega, f"{name} mode: omega dt < {w_max:.4g} at damping ratio c = {c:.3g}")
    return tc, best[0], best[1]


def _scheme(raw, time: TimeStepping) -> str:
    scheme = _string(_get(raw, "time", "scheme", DEFAULT_SCHEME), "[time].scheme", SCHEMES)
    if scheme == "resolved" and time.dashpot_velocity != "predicted":
        raise InputError('[time].scheme = "resolved" builds on dashpot_velocity = "predicted"; '
                         f'use scheme = "plain" with dashpot_velocity = {time.dashpot_velocity!r}')
    return scheme


def _time_stepping(raw, law: ContactLaw, state: State, shear=None) -> TimeStepping:
    if "time" not in raw:
        raise InputError("missing section [time]")
    has_dt, has_frac = "dt" in raw["time"], "dt_over_tc" in raw["time"]
    if has_dt == has_frac:
        raise InputError("[time] needs exactly one of dt = step or dt_over_tc = fraction of the shortest contact time")
    dashpot_velocity = _string(_get(raw, "time", "dashpot_velocity", "predicted"), "[time].dashpot_velocity",
                               DASHPOT_VELOCITIES)
    tc, limit, mode = stiffest_pair(law, state, dashpot_velocity)
    if has_dt:
        dt = _number(raw["time"]["dt"], "[time].dt", positive=True)
        where = "[time].dt"
    else:
        fraction = _number(raw["time"]["dt_over_tc"], "[time].dt_over_tc", positive=True)
        if not math.isfinite(tc):
            raise InputError("[time].dt_over_tc: the lightest pair is overdamped (no contact time); give [time].dt")
        dt = fraction * tc
        where = "[time].dt_over_tc"
    d_min = 2.0 * float(state.radius.min())
    if dt < MIN_DT_OVER_CROSSING * d_min:
        raise InputError(f"{where}: time step {dt:.4g} is below {MIN_DT_OVER_CROSSING:g} of the time a unit speed "
                         f"takes to cross the smallest diameter ({d_min:g}): particles would not move in float64 "
                         "(a stiffness [contact].kn that large cannot work)")
    if dt >= limit:
        raise InputError(
            f"{where}: time step {dt:.4g} is beyond the stability limit {limit:.4g} of velocity Verlet for the "
            f"stiffest, lightest pair with the {dashpot_velocity} dashpot velocity ({mode}); "
            f"use dt < {limit:.4g} (t_c = {tc:.4g})"
        )
    if dt > tc / 10.0 * (1.0 + 1e-9):
        warnings.warn(f"{where}: time step {dt:.4g} is above t_c/10 = {tc / 10:.4g}; collisions will be inaccurate",
                      stacklevel=3)
    has_steps, has_duration = "steps" in raw["time"], "duration" in raw["time"]
    by_strain = shear is not None and shear.strain is not None
    if by_strain and (has_steps or has_duration):
        raise InputError("[shear].strain sets the length of the shear stage: drop [time].steps / [time].duration")
    if not by_strain and has_steps == has_duration:
        raise InputError("[time] needs exactly one of steps = N or duration = T (or [shear].strain)")
    if by_strain:
        steps = int(math.ceil(shear.strain / (shear.shear_rate * dt) - 1e-9))
    elif has_steps:
        steps = _number(raw["time"]["steps"], "[time].steps", integer=True, nonnegative=True)
    else:
        duration = _number(raw["time"]["duration"], "[time].duration", nonnegative=True)
        steps = int(round(duration / dt))
    if steps > MAX_STEPS:
        raise InputError(f"[time]: {steps:.3g} steps (a time step below {1 / MAX_STEPS:g} of the run's duration); at "
                         f"most {MAX_STEPS:g}")
    return TimeStepping(dt=float(dt), steps=int(steps), tc_min=tc, stability_limit=limit,
                        dashpot_velocity=dashpot_velocity)


def _dump_toml(raw: dict) -> str:
    """A TOML rendering of a scene dict (for scenes built in Python, so trajectories keep their scene)."""

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, np.ndarray):
            return value(v.tolist())
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"cannot write {type(v).__name__} to TOML")

    lines = [f"{k} = {value(v)}" for k, v in raw.items() if not isinstance(v, dict)]
    for section, table in raw.items():
        if isinstance(table, dict):
            lines.append(f"\n[{section}]")
            lines.extend(f"{k} = {value(v)}" for k, v in table.items())
    return "\n".join(lines) + "\n"
