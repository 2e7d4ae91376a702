"""The ``refdem`` command line: ``refdem run``, ``refdem info`` and the analysis commands.

Bad input (scene files, HDF5 files, arguments) ends with one line
``refdem: error: <what is wrong>`` and exit status 2, never a traceback. An unstable run
ends with exit status 3 and keeps every frame written before it.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import shutil
import sys
import warnings
from pathlib import Path

from .errors import InputError, SimulationError

#: modules that add subcommands: each has ``register(subparsers)`` (parsers set ``func``)
SUBCOMMAND_MODULES = ("refdem.cli_analysis", "refdem.cli_scene", "refdem.bench", "refdem.study", "refdem.cli_tools")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit status 2 (argparse's own convention)
        self.exit(2, f"refdem: error: {message}\n")


def default_scene_path() -> Path:
    return Path(__file__).with_name("scenes") / "default.toml"


def add_run_arguments(run):
    """The arguments of ``refdem run`` (shared with ``python -m parallel run``)."""
    run.add_argument("scene", nargs="?", help="scene file (TOML); default: the built-in default scene")
    run.add_argument("-o", "--output", help="trajectory file (HDF5); default: [output].file or <name>.h5")
    run.add_argument("--steps", type=int, help="number of steps (overrides [time]; with --restart: steps to add)")
    run.add_argument("--restart", metavar="TRAJ.h5", help="continue this trajectory (appends, or writes -o)")
    run.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    run.add_argument("--compiled", action="store_true",
                     help="use the compiled force functions (numba; bit-identical to the reference, docs/compiled.md)")


def apply_engine(args):
    """``--compiled``: select the compiled force functions for every Simulation of this process."""
    import os

    from .simulate import COMPILED_ENV

    if getattr(args, "compiled", False):
        os.environ[COMPILED_ENV] = "1"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="refdem", description="Reference DEM and contact-network toolkit for slow granular flows.")
    parser.add_argument("--version", action="version", version=f"refdem {__import__('refdem').__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    run = sub.add_parser("run", help="run a scene (no scene: the built-in default scene)")
    add_run_arguments(run)
    run.set_defaults(func=cmd_run)

    info = sub.add_parser("info", help="what is in a trajectory file")
    info.add_argument("file")
    info.set_defaults(func=cmd_info)

    for name in SUBCOMMAND_MODULES:
        if importlib.util.find_spec(name) is not None:
            importlib.import_module(name).register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = _show_warning
        try:
            return int(args.func(args) or 0)
        except InputError as exc:
            print(f"refdem: error: {exc}", file=sys.stderr)
            return 2
        except SimulationError as exc:
            print(f"refdem: error: {exc}", file=sys.stderr)
            return 3
        except KeyboardInterrupt:
            print("refdem: interrupted; every completed frame is in the file", file=sys.stderr)
            return 130
        except BrokenPipeError:  # e.g. `refdem info OUT.h5 | head`
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"refdem: warning: {message}", file=sys.stderr)


# ---------------------------------------------------------------------- run
def _positive_steps(steps):
    if steps is not None and steps < 0:
        raise InputError(f"--steps must be >= 0, got {steps}")
    return steps


def cmd_run(args) -> int:
    from .io_h5md import Trajectory, TrajectoryWriter
    from .progress import ProgressBar
    from .scene import load_scene, scene_from_text
    from .simulate import Simulation

    apply_engine(args)
    steps = _positive_steps(args.steps)
    if args.restart:
        if args.scene:
            raise InputError("give either a scene or --restart TRAJ.h5, not both (the scene is read from the file)")
        if steps is None:
            raise InputError("--restart needs --steps N (how many steps to add)")
        with Trajectory(args.restart) as traj:
            scene = scene_from_text(traj.scene_text, source=f"{args.restart}:/parameters/scene")
            data = traj.restart_data()
            if traj.n_frames == 0 or int(data["step"]) != int(traj.steps[-1]):
                raise InputError(f"{args.restart!r}: the restart state does not match the last complete frame")
        output = Path(args.output) if args.output else Path(args.restart)
        if output.resolve() != Path(args.restart).resolve():
            shutil.copyfile(args.restart, output)
        sim = Simulation.from_restart(scene, data)
        writer = TrajectoryWriter(output, sim, append=True)
    else:
        scene = load_scene(args.scene if args.scene else default_scene_path())
        output = Path(args.output or scene.output.file or f"{scene.name}.h5")
        sim = Simulation(scene)
        writer = TrajectoryWriter(output, sim)
        writer.write_frame(sim, sim.observables())
    bars = []

    def progress(label, total):
        bars.append(ProgressBar(total, scene.n, label=f"{scene.name}: {label}"))
        return bars[-1]

    try:
        if steps is not None:  # exactly N steps, whatever the stages
            sim.run(steps, writer=writer, progress=None if args.quiet else progress("run", steps))
        else:  # the scene's protocol: preparation, then the shear (or plain) stage
            sim.run_scene(writer=writer, progress=None if args.quiet else progress)
    finally:
        writer.close()
    if not args.quiet:
        print(run_summary(sim, output, bars[-1] if bars else None))
        if sim.scene.shear is not None:
            print(shear_summary(output))
    return 0


def shear_summary(path) -> str:
    """One screen on the shear stage of a trajectory: area fraction, mu, coordination, slips."""
    import numpy as np

    from . import stickslip
    from .io_h5md import Trajectory

    with Trajectory(path) as traj:
        names = set(traj.observable_names())
        _, time, strain = traj.observable("strain")
        sheared = strain > 0
        if np.count_nonzero(sheared) < 8:
            return "  shear stage: too few rows to summarise"
        get = {name: traj.observable(name)[2][sheared] for name in
               ("area_fraction_bulk", "coordination", "elastic_energy", "kinetic_energy_fluct", "shear_stress_virial",
                "inertial_number") if name in names}
        tau = traj.observable("shear_stress_wall")[2][sheared] if "shear_stress_wall" in names else \
            get["shear_stress_virial"]
        pressure = traj.observable("normal_stress_top")[2][sheared] if "normal_stress_top" in names else \
            traj.observable("normal_stress")[2][sheared]
    t = time[sheared]
    slips = stickslip.slip_events(t, get["elastic_energy"], tau, get["kinetic_energy_fluct"])
    corr = stickslip.stress_energy_correlation(t, get["elastic_energy"], tau)
    return "\n".join([
        f"  shear stage to strain {strain[-1]:.3g} ({np.count_nonzero(sheared)} rows), time averages:",
        f"    bulk area fraction {get['area_fraction_bulk'].mean():.4f}, mu = tau/P {tau.mean() / pressure.mean():.3f}, "
        f"coordination {get['coordination'].mean():.3f}, inertial number {get['inertial_number'].mean():.3g}",
        f"    slip events {len(slips.events)} (stick fraction {slips.stick_fraction:.2f}), "
        f"stress-energy Pearson r {corr.levels:.2f}",
        f"    next: refdem analyze {path} --json ; refdem plot {path} --kind series -o series.png",
    ])


def run_summary(sim, output, progress=None) -> str:
    obs = sim.observables()
    lines = [
        f"scene {sim.scene.name!r}: {sim.scene.n} particles, step {sim.state.step}, t = {sim.state.time:.6g}",
        f"  kinetic energy {obs['kinetic_energy']:.6g}, rotational {obs['rotational_energy']:.6g}, "
        f"elastic (sum overlap^2) {obs['elastic_energy']:.6g}, dissipated {obs['dissipated_energy']:.6g}",
        f"  coordination {obs['coordination']:.3f}, pressure {obs['pressure']:.6g}, contacts {int(obs['contacts'])}",
    ]
    if progress is not None:
        lines.append(f"  speed {progress.rate() / 1e6:.2f} M particle-steps/s ({progress.done} steps, "
                     f"{progress.elapsed:.1f} s)")
    lines.append(f"  trajectory: {output}")
    return "\n".join(lines)


# ---------------------------------------------------------------------- info
def cmd_info(args) -> int:
    from .io_h5md import Trajectory

    with Trajectory(args.file) as traj:
        n = len(traj.particle_array("id"))
        print(f"{args.file}: refdem trajectory, {n} particles, {traj.n_frames} frames")
        if traj.n_frames:
            print(f"  steps {int(traj.steps[0])} .. {int(traj.steps[-1])}, time {traj.times[0]:.6g} .. {traj.times[-1]:.6g}")
        print(f"  box {tuple(float(v) for v in traj.box_size)}, periodic {tuple(bool(p) for p in traj.periodic)}")
        offset = traj.file["contacts/offset"][: traj.n_frames + 1]
        print(f"  contacts: {int(offset[-1])} rows in all, {int(offset[-1]) / max(traj.n_frames, 1):.1f} per frame")
        print("  observables (last frame):")
        for name in traj.observable_names():
            _, _, value = traj.observable(name)
            last = value[-1] if len(value) else float("nan")
            print(f"    {name:28s} {last if last.ndim == 0 else last.tolist()}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
