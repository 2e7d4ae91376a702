"""Analysis subcommands: ``refdem fragile | analyze | powerlaw | plot | import``.

Every command reads its input through :mod:`refdem.analysis.frames` (or :mod:`refdem.io`)
and turns every problem into :class:`refdem.errors.InputError`, which the CLI prints as
one line ``refdem: error: ...`` with exit status 2. Heavy modules (h5py, scipy,
matplotlib) are imported inside the commands, so ``refdem --help`` stays fast.
docs/analysis.md and docs/interop.md describe the commands, their JSON and files.
"""

from __future__ import annotations

import json
import math
import sys
import time

from .main import add_force_argument, ensure_writable_output
from refdem.errors import InputError

RULE_CHOICES = ("literal", "stable", "core")


def register(subparsers):
    """Add the analysis subcommands to the ``refdem`` parser."""
    p = subparsers.add_parser("fragile", help="fragile-cluster size of every non-wall particle of one frame")
    p.add_argument("trajectory", metavar="TRAJ.h5")
    p.add_argument("--frame", type=int, required=True, metavar="K", help="frame index (negative: from the end)")
    _rule_arguments(p)
    p.add_argument("--json", action="store_true", help="print JSON (default: a short summary)")
    p.set_defaults(func=cmd_fragile)

    a = subparsers.add_parser("analyze", aliases=["analyse"],
                              help="fragile clusters, cascades, power law and stick-slip of a trajectory")
    a.add_argument("trajectory", metavar="TRAJ.h5")
    _rule_arguments(a)
    a.add_argument("--every", type=int, default=1, metavar="K", help="analyse every K-th frame (default 1)")
    a.add_argument("--start", type=int, default=None, metavar="FRAME",
                   help="first frame (default: the first frame of the shear stage, else 0)")
    a.add_argument("--stop", type=int, default=None, metavar="FRAME", help="one past the last frame (default: all)")
    a.add_argument("--bootstrap", type=int, default=None, metavar="N",
                   help="bootstrap sets for the p-value of the fit (default 100; 0: none)")
    a.add_argument("--block-bootstrap", type=int, default=None, metavar="N",
                   help="block-bootstrap replicates over frames for alpha_ci (default 200; 0: none)")
    a.add_argument("--permutations", type=int, default=None, metavar="N",
                   help="permutations of the coincidence test (default 2000)")
    a.add_argument("--seed", type=int, default=0, metavar="S", help="random seed of bootstrap and permutations")
    a.add_argument("--min-tail", type=int, default=50, metavar="N", help="fewest samples above xmin (default 50)")
    a.add_argument("--slip-threshold", type=float, default=4.0, metavar="SCALE",
                   help="slip threshold: dE/dt below -SCALE robust spreads (default 4)")
    a.add_argument("--no-seed-spanning", action="store_true",
                   help="skip the spanning flag of every seed's cluster")
    a.add_argument("-o", "--output", metavar="ANALYSIS.h5", help="write per-frame sizes and cascades (HDF5)")
    add_force_argument(a)
    a.add_argument("--json", action="store_true", help="print JSON (default: a short summary)")
    a.add_argument("--quiet", action="store_true", help="no progress bar")
    a.set_defaults(func=cmd_analyze)

    w = subparsers.add_parser("powerlaw", help="fit a power law to a column of numbers")
    w.add_argument("file", metavar="FILE", help="text file, one number per line, '#' comments; '-' for stdin")
    w.add_argument("--discrete", action="store_true", help="integer data (discrete law, Hurwitz zeta)")
    w.add_argument("--xmin", type=float, default=None, help="fixed xmin (default: chosen by minimum KS distance)")
    w.add_argument("--xmax", type=float, default=None, help="upper end of the support (default: none)")
    w.add_argument("--min-tail", type=int, default=None, metavar="N",
                   help="fewest samples above xmin (default 50; fewer samples are refused unless N is given, "
                        "and a fit on fewer than 50 is flagged)")
    w.add_argument("--bootstrap", type=int, default=0, metavar="N", help="bootstrap sets for a p-value (default 0)")
    w.add_argument("--seed", type=int, default=0, metavar="S")
    w.add_argument("--json", action="store_true", help="print JSON (default: a short summary)")
    w.set_defaults(func=cmd_powerlaw)

    g = subparsers.add_parser("plot", help="figures: time series, cluster-size PDF, a fragile cluster")
    g.add_argument("trajectories", metavar="TRAJ.h5", nargs="+", help="one trajectory (several for --kind clusters)")
    g.add_argument("--kind", choices=("series", "clusters", "fragile"), required=True)
    g.add_argument("-o", "--output", required=True, metavar="FIG.png")
    _rule_arguments(g)
    g.add_argument("--frame", type=int, default=None, metavar="K", help="fragile: frame (default: the last)")
    g.add_argument("--seed", type=int, default=None, metavar="ID",
                   help="fragile: seed particle (default: the seed of the largest cluster)")
    g.add_argument("--every", type=int, default=1, metavar="K", help="clusters: every K-th frame")
    g.add_argument("--start", type=int, default=None, metavar="FRAME",
                   help="series, clusters: first frame (default: the shear stage)")
    g.set_defaults(func=cmd_plot)

    i = subparsers.add_parser("import", help="convert another code's output to a refdem trajectory")
    isub = i.add_subparsers(dest="format", metavar="FORMAT")
    isub.required = True
    lm = isub.add_parser("lammps", help="a LAMMPS text dump (dump custom: id type x y diameter ...)")
    lm.add_argument("dump", metavar="DUMP")
    lm.add_argument("-o", "--output", required=True, metavar="TRAJ.h5")
    lm.add_argument("--fixed-types", default="", metavar="T1,T2",
                    help="atom types glued to walls (labelled bottom/top by y)")
    lm.add_argument("--box-periodic", default=None, metavar="x|y|xy|none",
                    help="periodic directions (default: from the BOX BOUNDS flags)")
    lm.add_argument("--friction", type=float, default=None, metavar="MU",
                    help="Coulomb friction of the run (sets z_iso: 3 if MU > 0, 4 if 0; default: unknown, frictional)")
    lm.add_argument("--dt", type=float, default=None, help="time step: time = TIMESTEP * dt (default 1)")
    lm.add_argument("--density", type=float, default=1.0,
                    help="mass per area when the dump has no mass column (default 1)")
    lm.add_argument("--quiet", action="store_true", help="no summary")
    add_force_argument(lm)
    lm.set_defaults(func=cmd_import_lammps)


def _rule_arguments(p):
    p.add_argument("--rule", choices=RULE_CHOICES, default="stable", help="cascade rule (default stable)")
    p.add_argument("--z-iso", type=int, default=None, metavar="Z",
                   help="isostatic coordination (default: 3 frictional, 4 frictionless, from the scene)")
    p.add_argument("--tolerance", type=float, default=0.0,
                   help="pairs with overlap <= tolerance are no contacts (default 0)")


def _dumps(obj: dict) -> str:
    """JSON with one top-level key per line (values compact), no NaN."""
    lines = [f" {json.dumps(key)}: {json.dumps(value, allow_nan=False)}" for key, value in obj.items()]
    return "{\n" + ",\n".join(lines) + "\n}"


def frame_progress(total: int, label: str):
    """A :class:`refdem.io.progress.ProgressBar` over frames (shows frames/s; appears after 2 s)."""
    from refdem.io.progress import ProgressBar

    class FrameBar(ProgressBar):
        def __call__(self, done, total=None):
            # quiet for short analyses, the final call included
            if not self.shown and time.perf_counter() - self.start < self.delay:
                return
            super().__call__(done, total)

        def _draw(self, done, elapsed, end):
            fraction = done / self.total
            width = 30
            bar = "#" * int(width * fraction) + "-" * (width - int(width * fraction))
            rate = done / elapsed if elapsed > 0 else 0.0
            remaining = elapsed * (1 - fraction) / fraction if fraction > 0 else float("inf")
            self.stream.write(f"{self.label} [{bar}] {100 * fraction:5.1f}% {done}/{self.total} frames, "
                              f"{rate:6.2f} frames/s, {remaining:5.0f} s left{end}")
            self.stream.flush()

    return FrameBar(total, 1, label=label)


# ----------------------------------------------------------------------------- fragile
def cmd_fragile(args) -> int:
    from refdem.analysis.frames import fragile_frame, trajectory_context

    with trajectory_context(args.trajectory) as traj:
        result = fragile_frame(traj, args.frame, rule=args.rule, z_iso=args.z_iso, tolerance=args.tolerance)
    data = result.to_json()
    if args.json:
        print(_dumps(data))
        return 0
    import numpy as np

    sizes = result.sizes
    print(f"{args.trajectory}: frame {data['frame']} (step {data['step']}, t = {data['time']:.6g}), "
          f"rule {data['rule']}, z_iso {data['z_iso']} ({data['z_iso_source']})")
    print(f"  {data['particles']} non-wall particles, {data['contacts']} contacts, "
          f"mean z {data['mean_coordination']:.3f}, "
          f"{data['rattlers']} with z < z_iso")
    if sizes.size:
        print(f"  cluster size: mean {data['mean_size']:.3f}, max {data['max_size']} (seed {data['largest_seed']}), "
              f"size 1: {np.mean(sizes == 1):.1%}, median {int(np.median(sizes))}")
    return 0


# ----------------------------------------------------------------------------- analyze
def analysis_options(args, **extra):
    from refdem.analysis.frames import DEFAULT_BLOCK_BOOTSTRAP, DEFAULT_BOOTSTRAP, DEFAULT_PERMUTATIONS, AnalysisOptions

    return AnalysisOptions(
        rule=args.rule, z_iso=args.z_iso, tolerance=args.tolerance, every=args.every, start=args.start,
        stop=getattr(args, "stop", None),
        bootstrap=DEFAULT_BOOTSTRAP if getattr(args, "bootstrap", None) is None else args.bootstrap,
        permutations=(DEFAULT_PERMUTATIONS if getattr(args, "permutations", None) is None else args.permutations),
        seed=getattr(args, "seed", 0) or 0, min_tail=getattr(args, "min_tail", 50),
        seed_spanning=not getattr(args, "no_seed_spanning", False),
        block_bootstrap=(DEFAULT_BLOCK_BOOTSTRAP if getattr(args, "block_bootstrap", None) is None
                         else args.block_bootstrap),
        threshold_scale=getattr(args, "slip_threshold", 4.0), **extra)


def cmd_analyze(args) -> int:
    from refdem.analysis.frames import analyse_frames, combine, trajectory_context, plan_analysis

    if args.output:
        ensure_writable_output(args.output, (args.trajectory,), args.force)
    with trajectory_context(args.trajectory) as traj:
        plan = plan_analysis(traj, analysis_options(args))
        bar = None if args.quiet else frame_progress(len(plan.frames), f"analyze {args.trajectory}")
        part = analyse_frames(traj, plan.frames, plan, progress=bar)
        result = combine(traj, [part], plan)
    report_analysis(result, args)
    return 0


def report_analysis(result, args):
    """Write ``-o`` and print the JSON or the summary of a combined analysis (also used by ``parallel``)."""
    from refdem.analysis.frames import write_hdf5

    data = result.to_json()
    text = _dumps(data)
    if args.output:
        write_hdf5(result, args.output, json_text=text)
    if args.json:
        print(text)
    else:
        print(analysis_summary(data, args.trajectory))
        if args.output:
            print(f"  per-frame results: {args.output}")


def _fmt(value, spec=".4g"):
    return "n/a" if value is None else format(value, spec)


def _fit_summary(data: dict, prefix: str) -> str:
    """One line on a size fit of the analysis JSON (keys with ``prefix``)."""
    get = lambda key: data.get(prefix + key)  # noqa: E731
    if get("alpha") is None:
        return "no power-law fit"
    ci = get("alpha_ci")
    window = (f"s >= {get('xmin')}" + (f", cut-off s_c = {_fmt(get('cutoff_size'), '.3g')}"
                                         if get("window") == "truncated_power_law" else ""))
    text = (f"alpha = {_fmt(get('alpha'))} +- {_fmt(get('alpha_stderr'), '.2g')}"
            + (f" (95 % CI {_fmt(ci[0], '.3g')}..{_fmt(ci[1], '.3g')})" if ci else "")
            + f", {get('window').replace('_', ' ')} for {window} (n = {get('n_tail')}), KS {_fmt(get('ks'), '.3g')}")
    if get("p_value") is not None:
        text += f", p = {_fmt(get('p_value'), '.3g')}"
    if get("alpha_all") is not None:
        text += f"; all clusters: alpha {_fmt(get('alpha_all'))} for s >= {get('xmin_all')}"
    return text


def analysis_summary(data: dict, path: str) -> str:
    """A few lines for a human: the numbers of ``--json`` that matter most."""
    d = {k: ("n/a" if v is None else v) for k, v in data.items()}
    fit = _fit_summary(data, "")
    cascade_fit = _fit_summary(data, "cascade_")
    lines = [
        f"{path}: {d['frames']} frames ({d['first_frame']}..{d['last_frame']} every {d['every']}; "
        f"{d['first_frame_reason']}), {d['particles']} particles, rule {d['rule']}, z_iso {d['z_iso']}",
        f"  seed clusters: {d['samples']} samples, mean {_fmt(data['mean_size'])}, max {d['max_size']}; "
        f"spanning ({d['spanning']}) {_fmt(data['spanning_probability'], '.1%')}",
        f"    finite clusters: {fit}",
        f"  broken-contact cascades: {d['transitions']} transitions, {d['cascade_clusters']} clusters, "
        f"mean {_fmt(data['cascade_mean_size'])}, max {d['cascade_max_size']}; spanning "
        f"in {_fmt(data['spanning_fraction'], '.1%')} of transitions",
        f"    finite cascades: {cascade_fit}",
        f"  slips: {d['slip_events']} events, stick fraction {_fmt(data['stick_fraction'], '.3f')}, "
        f"stress-energy r = {_fmt(data['stress_energy_r'], '.3f')} ({d['stress_observable']}); "
        f"spanning in slip: enrichment {_fmt(data['spanning_in_slip_enrichment'], '.3g')}, "
        f"p = {_fmt(data['spanning_in_slip_p'], '.3g')}",
    ]
    for note in data["notes"]:
        lines.append(f"  note: {note}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- powerlaw
def read_column(path: str):
    """Numbers from a text file, one per line ('#' starts a comment; '-' is stdin)."""
    import numpy as np

    if path == "-":
        lines = sys.stdin.read().splitlines()
        name = "<stdin>"
    else:
        try:
            with open(path, encoding="utf-8") as fh:
                lines = fh.read().splitlines()
        except FileNotFoundError:
            raise InputError(f"no such file: {path!r}") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"cannot read {path!r}: {exc}") from None
        name = path
    values = []
    for number, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        try:
            value = float(text)
        except ValueError:
            raise InputError(f"{name}:{number}: not a number: {text[:40]!r}") from None
        if not math.isfinite(value):
            raise InputError(f"{name}:{number}: not a finite number: {text[:40]!r}")
        values.append(value)
    if not values:
        raise InputError(f"{name} holds no numbers")
    return np.array(values)


#: fewest tail samples of a trustworthy fit (``refdem powerlaw`` refuses fewer unless --min-tail is given)
MIN_TAIL = 50


def _fit_warning(fit):
    """A flag for a fit that rests on too little: fewer than MIN_TAIL tail samples, or a constant tail."""
    if fit.n_tail < MIN_TAIL:
        return f"the fit rests on {fit.n_tail} tail samples (fewer than {MIN_TAIL}): not reliable"
    if not math.isfinite(fit.alpha) or not math.isfinite(fit.alpha_stderr):
        return "the fit did not converge (constant or degenerate tail)"
    return None


def cmd_powerlaw(args) -> int:
    import numpy as np

    from refdem.analysis import powerlaw

    x = read_column(args.file)
    name = "<stdin>" if args.file == "-" else args.file
    if np.unique(x).size < 2:
        raise InputError(f"{name}: all {x.size} values are equal ({x[0]:g}); a power law needs a spread of sizes")
    if args.min_tail is None and x.size < MIN_TAIL:
        raise InputError(f"{name} holds {x.size} samples; a power-law fit needs at least {MIN_TAIL} in the tail "
                         "(give --min-tail N to fit fewer anyway; the result is then flagged)")
    min_tail = args.min_tail if args.min_tail is not None else MIN_TAIL
    fit = powerlaw.fit(x, discrete=args.discrete, xmin=args.xmin, xmax=args.xmax, min_tail=min_tail)
    p = None
    if args.bootstrap < 0:
        raise InputError(f"--bootstrap must be >= 0, got {args.bootstrap}")
    if args.bootstrap:
        p = powerlaw.bootstrap_pvalue(x, fit, n_sets=args.bootstrap, seed=args.seed).p_value
    data = {"alpha": fit.alpha, "alpha_stderr": fit.alpha_stderr,
            "xmin": int(fit.xmin) if args.discrete else fit.xmin, "xmax": fit.xmax, "n_tail": fit.n_tail,
            "samples": fit.n_total, "ks": fit.ks, "discrete": bool(args.discrete), "xmin_scanned": fit.xmin_scanned,
            "min_tail": min_tail, "loglikelihood": fit.loglikelihood, "p_value": p, "bootstrap_sets": args.bootstrap,
            "seed": args.seed}
    data = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in data.items()}
    data["warning"] = _fit_warning(fit)
    if args.json:
        print(_dumps(data))
    else:
        print(f"{args.file}: {fit.n_total} samples, {'discrete' if args.discrete else 'continuous'} power law "
              f"alpha = {fit.alpha:.4g} +- {fit.alpha_stderr:.2g} for x >= {fit.xmin:g} (n = {fit.n_tail}), "
              f"KS {fit.ks:.3g}" + (f", p = {p:.3g} ({args.bootstrap} sets)" if p is not None else ""))
        if data["warning"]:
            print(f"  warning: {data['warning']}")
    return 0


# ----------------------------------------------------------------------------- plot
def cmd_plot(args) -> int:
    from refdem.analysis import plot

    ensure_writable_output(args.output, args.trajectories, force=True)  # never an input
    if args.kind != "clusters" and len(args.trajectories) > 1:
        raise InputError(f"--kind {args.kind} takes one trajectory, got {len(args.trajectories)}")
    if args.kind == "series":
        plot.plot_series(args.trajectories[0], args.output, start=args.start)
    elif args.kind == "clusters":
        plot.plot_clusters(args.trajectories, args.output, rule=args.rule, z_iso=args.z_iso,
                           tolerance=args.tolerance, every=args.every, start=args.start)
    else:
        plot.plot_fragile(args.trajectories[0], args.output, frame=args.frame, seed=args.seed, rule=args.rule,
                          z_iso=args.z_iso, tolerance=args.tolerance)
    return 0


# ----------------------------------------------------------------------------- import
def cmd_import_lammps(args) -> int:
    from refdem.io.lammps import import_dump, parse_fixed_types

    ensure_writable_output(args.output, (args.dump,), args.force)
    summary = import_dump(args.dump, args.output, fixed_types=parse_fixed_types(args.fixed_types),
                          box_periodic=args.box_periodic, friction=args.friction, dt=args.dt,
                          density=args.density)
    if not args.quiet:
        print(summary)
    return 0
