"""``refdem scene shear-cell``: write a complete, commented shear-cell scene (TOML) to stdout.

The speed comes from the inertial number I (or the Savage number Sa = I^2), the stiffness
from kn / P, so a user never works out a wall speed or a time step by hand. See
``docs/shear_cell.md`` for the default parameters and why they were chosen.
"""

from __future__ import annotations

import math
import sys

from refdem.errors import InputError

#: defaults of the generated shear cell (docs/shear_cell.md explains each choice)
DEFAULTS = dict(n=2000, pressure=1.0, stiffness=1e4, friction=0.7, restitution=0.7, seed=1, boundary="walls",
                area_fraction=0.80, strain=2.0, inertial_number=1e-2, size_ratio=1.4, aspect=2.0,
                fill_fraction=0.5, dt_over_tc=0.04, frames_per_strain=200, rows_per_frame=10)


def register(sub):
    p = sub.add_parser("scene", help="write a scene file (TOML) to stdout")
    kinds = p.add_subparsers(dest="kind", metavar="KIND", parser_class=type(p))
    kinds.required = True
    cell = kinds.add_parser("shear-cell", help="plane shear of bidisperse frictional disks (the paper's system)")
    cell.add_argument("--n", type=int, default=DEFAULTS["n"], help="number of free disks (default 2000)")
    speed = cell.add_mutually_exclusive_group()
    speed.add_argument("--inertial-number", type=float, help="I = gdot d / sqrt(P/rho) (default 1e-2)")
    speed.add_argument("--savage-number", type=float, help="Sa = I^2")
    cell.add_argument("--pressure", type=float, default=DEFAULTS["pressure"], help="normal stress P (default 1)")
    cell.add_argument("--stiffness", type=float, default=DEFAULTS["stiffness"], help="kn / P (default 1e4)")
    cell.add_argument("--friction", type=float, default=DEFAULTS["friction"], help="Coulomb mu (default 0.7)")
    cell.add_argument("--restitution", type=float, default=DEFAULTS["restitution"], help="normal e (default 0.7)")
    cell.add_argument("--width", type=float, help="L_x in small diameters (default: twice the expected gap)")
    cell.add_argument("--seed", type=int, default=DEFAULTS["seed"])
    cell.add_argument("--boundary", choices=("walls", "lees-edwards"), default=DEFAULTS["boundary"])
    cell.add_argument("--area-fraction", type=float, default=DEFAULTS["area_fraction"],
                      help="Lees-Edwards: the fixed area fraction; walls: sets the box size estimate (default 0.80)")
    cell.add_argument("--strain", type=float, default=DEFAULTS["strain"], help="shear strain of the run (default 2)")
    cell.add_argument("--from-packing", metavar="PACKING.h5",
                      help="start from the last frame of a prepared packing (no preparation stage)")
    cell.add_argument("--prepare-only", action="store_true", help="only fill and compress (to make a packing)")
    cell.add_argument("--frames-per-strain", type=float, default=DEFAULTS["frames_per_strain"],
                      help="trajectory frames per unit strain (default 200)")
    cell.add_argument("--rows-per-frame", type=int, default=DEFAULTS["rows_per_frame"],
                      help="observable rows per frame (default 10)")
    cell.set_defaults(func=cmd_scene)


def _check(args):
    if args.n < 1:
        raise InputError(f"--n must be >= 1, got {args.n}")
    for name in ("pressure", "stiffness", "restitution"):
        if not getattr(args, name) > 0:
            raise InputError(f"--{name} must be > 0, got {getattr(args, name)}")
    if args.restitution > 1:
        raise InputError(f"--restitution must be <= 1, got {args.restitution}")
    if args.friction < 0:
        raise InputError(f"--friction must be >= 0, got {args.friction}")
    if not 0.3 < args.area_fraction < 0.92:
        raise InputError(f"--area-fraction must be in (0.3, 0.92), got {args.area_fraction}")
    if args.strain < 0:
        raise InputError(f"--strain must be >= 0, got {args.strain}")
    if not 0 < args.frames_per_strain <= 1e6:
        raise InputError(f"--frames-per-strain must be in (0, 1e6], got {args.frames_per_strain}")
    if not 1 <= args.rows_per_frame <= 10000:
        raise InputError(f"--rows-per-frame must be in [1, 10000], got {args.rows_per_frame}")
    if args.width is not None and not args.width > 2:
        raise InputError(f"--width must be > 2 diameters, got {args.width}")
    for name in ("inertial_number", "savage_number"):
        value = getattr(args, name)
        if value is not None and not 0 < value <= 1:
            raise InputError(f"--{name.replace('_', '-')} must be in (0, 1], got {value}")


def shear_cell_toml(args) -> str:
    """The TOML text of a shear-cell scene for parsed arguments ``args``."""
    _check(args)
    ratio = DEFAULTS["size_ratio"]
    disk_area = args.n * math.pi / 4 * 0.5 * (1 + ratio**2)
    if args.savage_number is not None:
        speed_line = f"savage_number = {args.savage_number!r}         # Sa = I^2"
        inertial = math.sqrt(args.savage_number)
    else:
        inertial = args.inertial_number if args.inertial_number is not None else DEFAULTS["inertial_number"]
        speed_line = f"inertial_number = {inertial!r}       # I = gdot d_mean / sqrt(P / rho)"
    kn = args.stiffness * args.pressure
    walls = args.boundary == "walls"
    lines = [
        f"# refdem shear cell: {args.n} bidisperse disks (1 : {ratio}, 50:50), "
        f"{'rough walls at constant pressure' if walls else 'Lees-Edwards periodic at fixed area fraction'}",
        f"# I = {inertial:.4g} (Sa = {inertial**2:.4g}), kn/P = {args.stiffness:g}, mu = {args.friction:g}, "
        f"e = {args.restitution:g}, strain {args.strain:g}",
        "# units: small diameter = 1, density (mass per area) = 1, P in force per length.",
        "# written by `refdem scene shear-cell`; see docs/shear_cell.md",
        f'name = "shear-cell-{"walls" if walls else "le"}-I{inertial:.3g}"',
        f"seed = {args.seed}",
        "",
    ]
    if walls:
        gap = math.sqrt(disk_area / (args.area_fraction * DEFAULTS["aspect"]))
        width = args.width if args.width is not None else round(DEFAULTS["aspect"] * gap)
        fill_height = disk_area / (DEFAULTS["fill_fraction"] * width) + 2.0
        lines += ["[domain]", f"size = [{float(width)!r}, {round(fill_height, 3)!r}]   # L_x, and the height the disks are "
                  "filled into", "periodic = [true, false]          # periodic along the flow x, walls along y", ""]
    else:
        side = args.width if args.width is not None else math.sqrt(disk_area / args.area_fraction)
        height = disk_area / (args.area_fraction * side)
        lines += ["[domain]", f"size = [{round(side, 6)!r}, {round(height, 6)!r}]   # area fraction "
                  f"{args.area_fraction:g} once grown", "periodic = [true, true]", ""]
    if args.from_packing:
        lines += ["[particles]", f'from = "{args.from_packing}"   # last frame of a prepared packing', ""]
    else:
        lines += [
            "[particles]",
            f"count = {args.n}",
            "diameter = 1.0                  # small diameter",
            f"size_ratio = {ratio!r}",
            "fraction_large = 0.5",
            "density = 1.0",
            f"seed = {args.seed}",
            "",
        ]
    if walls:
        lines += [
            "[walls]                         # rows of glued disks; the top one moves at U = gdot * gap",
            "diameter = 1.0",
            "spacing = 1.0                   # touching wall disks: roughness on the particle scale",
            f"pressure = {args.pressure!r}             # P on the top wall (its mass: that of its disks)",
            "",
        ]
    lines += [
        "[contact]",
        f"kn = {kn!r}",
        f"restitution = {args.restitution!r}",
        "kt_over_kn = 0.2857142857142857  # 2/7",
        f"friction = {args.friction!r}",
        "tangential_damping = 0.5",
        "",
    ]
    if not args.from_packing:
        lines += ["[prepare]                       # fill, then compress with damping until static"]
        if walls:
            lines += ["drag = 0.1                      # viscous damping rate during preparation (1/time)",
                      "kinetic_ratio = 1e-3            # done when KE < 1e-3 * elastic energy and the wall holds P"]
        else:
            lines += [f"area_fraction = {args.area_fraction!r}",
                      "growth_steps = 20000            # the disks grow to their diameters over these steps",
                      "drag = 0.5", "kinetic_ratio = 1e-3"]
        lines.append("")
    if not args.prepare_only:
        lines += ["[shear]", speed_line, f"strain = {args.strain!r}"]
        if not walls:
            lines.append(f"pressure = {args.pressure!r}            # the pressure that converts I to a shear rate")
        lines.append("")
    # time step and output cadence from the shear rate
    rho, d_mean = 1.0, 0.5 * (1 + ratio)
    rate = inertial * math.sqrt(args.pressure / rho) / d_mean
    m_eff = math.pi / 8
    tc = math.pi / math.sqrt(kn / m_eff)  # undamped estimate, only for the cadence
    dt = DEFAULTS["dt_over_tc"] * tc
    steps_per_strain = 1.0 / (rate * dt)
    observe_every = max(1, int(round(steps_per_strain / (args.frames_per_strain * args.rows_per_frame))))
    every = observe_every * args.rows_per_frame
    lines += [
        "[time]",
        f"dt_over_tc = {DEFAULTS['dt_over_tc']!r}             # t_c / 25",
    ]
    if args.prepare_only:
        lines.append("steps = 0                       # preparation only")
    lines += [
        "",
        "[output]",
        f"every = {every}                   # steps between frames (~{args.frames_per_strain:g} per unit strain)",
        f"observe_every = {observe_every}            # steps between observable rows",
        "",
    ]
    return "\n".join(lines)


def cmd_scene(args) -> int:
    sys.stdout.write(shear_cell_toml(args))
    return 0
