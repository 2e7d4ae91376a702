"""Cross-code and teaching subcommands: ``refdem export lammps | xyz | ovito``, ``refdem compare``,
``refdem animate`` (docs/interop.md, docs/tutorial.md).

Bad input is an :class:`refdem.errors.InputError` (one line, exit status 2). ``refdem compare``
exits 0 when the two runs agree, 1 when some quantity differs. No command writes onto one
of its inputs.
"""

from __future__ import annotations

import json
from pathlib import Path

from .main import add_engine_argument
from refdem.errors import InputError


def register(subparsers):
    """Add ``export``, ``compare`` and ``animate`` to the ``refdem`` parser."""
    e = subparsers.add_parser("export", help="hand a scene or a trajectory to another code (LAMMPS, OVITO, XYZ)")
    esub = e.add_subparsers(dest="format", metavar="FORMAT")
    esub.required = True
    lm = esub.add_parser("lammps", help="a scene as a LAMMPS data file and input script, with its refdem twin")
    lm.add_argument("scene", metavar="SCENE.toml")
    lm.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for data.lmp, in.lmp, twin.toml ...")
    lm.add_argument("--strain", type=float, default=None, help="length of the shear stage (default: the scene's)")
    lm.add_argument("--steps", type=int, default=None, help="length of a run without [shear].strain")
    lm.add_argument("--every", type=int, default=None, help="steps between dump frames (default [output].every)")
    add_engine_argument(lm)
    lm.add_argument("--quiet", action="store_true")
    lm.set_defaults(func=cmd_export_lammps)
    for fmt, what in (("xyz", "extended XYZ (OVITO, ASE): per-particle fields, contacts as a second file"),
                      ("ovito", "LAMMPS dump for OVITO: atoms with per-particle fields + contacts as dump local")):
        x = esub.add_parser(fmt, help=what)
        x.add_argument("trajectory", metavar="TRAJ.h5")
        x.add_argument("-o", "--output", required=True, metavar="OUT")
        x.add_argument("--frames", default=":", metavar="START:STOP:STEP", help="frames to export (default all)")
        x.add_argument("--seed", type=int, default=None, metavar="ID",
                       help="particle whose fragile cluster is the 'fragile' field (default: the largest cluster)")
        x.add_argument("--z-iso", type=int, default=None, metavar="Z")
        x.add_argument("--quiet", action="store_true")
        x.set_defaults(func=cmd_export_frames, export_format=fmt)

    c = subparsers.add_parser("compare", help="do two trajectories of the same scene agree? (exit 0 yes, 1 no)")
    c.add_argument("a", metavar="A.h5")
    c.add_argument("b", metavar="B.h5")
    c.add_argument("--json", action="store_true", help="print JSON: {agree, quantities: {...}}")
    c.add_argument("--series-a", metavar="FILE", help="extra time series of A (a '# step time name ...' table)")
    c.add_argument("--series-b", metavar="FILE", help="extra time series of B (e.g. walls.dat of the LAMMPS run)")
    c.add_argument("--sigmas", type=float, default=None, help="tolerance in combined error bars (default 3)")
    c.add_argument("--rtol", type=float, default=None, help="relative tolerance added to it (default 0.02)")
    c.add_argument("--skip", type=float, default=None,
                   help="fraction of the common time range left out as transient (default 0.2)")
    c.add_argument("--no-clusters", action="store_true", help="leave out the fragile-cluster statistics (fast)")
    c.set_defaults(func=cmd_compare)

    a = subparsers.add_parser("animate", help="a video of a trajectory: disks coloured by a field, contacts, "
                                              "a cursor on the stress / energy series")
    a.add_argument("trajectory", metavar="TRAJ.h5")
    a.add_argument("-o", "--output", required=True, metavar="MOVIE.mp4|gif")
    a.add_argument("--color", default="z", choices=("z", "fragile", "cascade", "speed"),
                   help="disk colour: contact number z, the fragile cluster of --seed, the cascade of broken "
                        "contacts since the previous frame, or speed (default z)")
    a.add_argument("--seed", type=int, default=None, metavar="ID", help="seed particle for --color fragile")
    a.add_argument("--frames", type=int, default=120, metavar="N", help="at most N frames (subsampled; default 120)")
    a.add_argument("--fps", type=int, default=12)
    a.add_argument("--dpi", type=int, default=80)
    a.add_argument("--quiet", action="store_true", help="no progress bar")
    a.set_defaults(func=cmd_animate)


def refuse_overwrite(output, *inputs):
    """InputError when ``output`` is one of the input files."""
    out = Path(output).resolve()
    for path in inputs:
        if path is not None and Path(path).resolve() == out:
            raise InputError(f"-o {str(output)!r} is an input file; refusing to overwrite it")


def cmd_export_lammps(args) -> int:
    from refdem.io.lammps_export import export_lammps
    from refdem.io.progress import ProgressBar

    refuse_overwrite(args.output, args.scene)
    bar = None

    def progress(done, total):
        nonlocal bar
        if bar is None:
            bar = ProgressBar(total, 1, label="prepare")
        bar(done, total)

    result = export_lammps(args.scene, args.output, strain=args.strain, steps=args.steps, every=args.every,
                           engine=args.engine, progress=None if args.quiet else progress)
    if not args.quiet:
        print(result.summary())
    return 0


def cmd_export_frames(args) -> int:
    from refdem.analysis.xyz import export_frames

    refuse_overwrite(args.output, args.trajectory)
    summary = export_frames(args.trajectory, args.output, fmt=args.export_format, frames=args.frames,
                            seed=args.seed, z_iso=args.z_iso)
    if not args.quiet:
        print(summary)
    return 0


def cmd_compare(args) -> int:
    from refdem.analysis import compare

    options = compare.CompareOptions.from_args(args)
    result = compare.compare_files(args.a, args.b, options)
    if args.json:
        print(json.dumps(result.to_json(), indent=1, allow_nan=False))
    else:
        print(result.report())
    return 0 if result.agree else 1


def cmd_animate(args) -> int:
    from refdem.analysis.animate import animate

    refuse_overwrite(args.output, args.trajectory)
    summary = animate(args.trajectory, args.output, color=args.color, seed=args.seed, max_frames=args.frames,
                      fps=args.fps, dpi=args.dpi, progress=not args.quiet)
    if not args.quiet:
        print(summary)
    return 0
