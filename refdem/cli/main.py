"""The ``refdem`` command line: ``refdem run``, ``refdem info`` and the analysis commands.

Bad input (scene files, HDF5 files, arguments) ends with one line
``refdem: error: <what is wrong>`` and exit status 2, never a traceback. An unstable run
ends with exit status 3 and keeps every frame written before it; a failed write (a full
disk, an I/O error) with status 4; SIGINT and SIGTERM end a run between two frames with
one line and status 130 and 143 (docs/reliability.md). No command overwrites one of its
inputs, nor an existing file unless ``--force`` (:func:`ensure_writable_output`).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import signal
import sys
import warnings
from pathlib import Path

from refdem.errors import InputError, Interrupted, SimulationError, WriteError

#: modules that add subcommands: each has ``register(subparsers)`` (parsers set ``func``)
SUBCOMMAND_MODULES = ("refdem.cli.analysis", "refdem.cli.scene", "refdem.cli.bench", "refdem.study.grid", "refdem.cli.tools",
                      "refdem.io.verify")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit status 2 (argparse's own convention)
        self.exit(2, f"refdem: error: {message}\n")


def default_scene_path() -> Path:
    """The built-in default scene (``refdem/scenes/default.toml``)."""
    return Path(__file__).parents[1] / "scenes" / "default.toml"


def add_run_arguments(run):
    """The arguments of ``refdem run`` (shared with ``python -m parallel run``)."""
    run.add_argument("scene", nargs="?", help="scene file (TOML); default: the built-in default scene")
    run.add_argument("-o", "--output", help="trajectory file (HDF5); default: [output].file or <name>.h5")
    run.add_argument("--steps", type=int, help="number of steps (overrides [time]; with --restart: steps to add)")
    run.add_argument("--restart", metavar="TRAJ.h5", help="continue this trajectory (appends, or writes -o)")
    run.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    add_force_argument(run)
    add_engine_argument(run, default="auto", help_default="auto (compiled where numba imports)")


def add_engine_argument(parser, default="reference", help_default="reference"):
    """``--engine reference|compiled|auto`` and its alias ``--compiled`` (= ``--engine compiled``):
    ``args.engine``, the ``engine`` argument of :class:`~refdem.engine.simulate.Simulation`."""
    from refdem.engine.simulate import ENGINES

    parser.add_argument("--engine", choices=ENGINES, default=default,
                        help=f"force functions: reference (numpy), compiled (numba, bit-identical to the reference, "
                             f"docs/compiled.md) or auto (compiled where numba imports); default {help_default}")
    parser.add_argument("--compiled", dest="engine", action="store_const", const="compiled",
                        help="the same as --engine compiled")


def add_force_argument(parser):
    parser.add_argument("--force", action="store_true", help="replace an existing output file (never an input)")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def ensure_writable_output(path, inputs=(), force=False, option="-o"):
    """Refuse an output that names one of ``inputs`` (always) or an existing file (unless ``force``).

    Returns the output as a Path; raises :class:`InputError` with one line."""
    path = Path(path)
    for given in inputs:
        if given is None or str(given) == "-":
            continue
        given = Path(given)
        if _same_file(path, given) or path.resolve() == given.resolve():
            raise InputError(f"{option} {str(path)!r} is an input of this command; refusing to overwrite it "
                             "(choose another output file)")
    if path.is_dir():
        raise InputError(f"{option} {str(path)!r} is a directory")
    if (path.exists() or path.is_symlink()) and not force:
        raise InputError(f"{option} {str(path)!r} exists; refusing to overwrite it (give --force to replace it, "
                         "or choose another output file)")
    return path


def copy_file(source, target):
    """Copy ``source`` to ``target`` through ``target.part`` (renamed at the end): a failed copy (a
    full disk) leaves no partial target and is a :class:`WriteError`."""
    import shutil

    target = Path(target)
    part = target.with_name(target.name + ".part")
    try:
        shutil.copyfile(source, part)
        os.replace(part, target)
    except OSError as exc:
        part.unlink(missing_ok=True)
        raise WriteError(f"cannot copy {str(source)!r} to {str(target)!r}: {exc.strerror or exc}; "
                         f"{str(target)!r} was not written", path=target) from None


class StopSignals:
    """SIGINT and SIGTERM stop a run at the next step boundary.

    The handler only records the signal (``signum``); :meth:`check`, called once per step and
    between the phases of a run, raises :class:`Interrupted` (a KeyboardInterrupt). Raising
    from the handler itself would let the exception land anywhere: inside a compiled (numba)
    call it becomes a ``SystemError``, inside a finaliser Python drops it. A second signal
    while the first is still pending raises at once (the user insists), except while a frame
    is being written (:class:`~refdem.io.h5md.hold_signals`). ``insist=False`` (the MPI run,
    whose ranks must stop at the same step) never raises from the handler.
    """

    def __init__(self, insist: bool = True):
        self.signum = None
        self.insist = insist
        self.previous = {}

    def _handler(self, signum, frame):
        from refdem.io.h5md import defer_signal

        first, self.signum = self.signum is None, signum
        if self.insist and not first and not defer_signal(signum):
            raise Interrupted(signum)

    def check(self):
        if self.signum is not None:
            raise Interrupted(self.signum)

    def __enter__(self):
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc):
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)


def interrupt_in(exc):
    """The :class:`KeyboardInterrupt` behind ``exc`` (numba wraps one in ``SystemError``), or None."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def signal_name(signum) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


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
        except BrokenPipeError:  # e.g. `refdem info OUT.h5 | head`
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0
        except WriteError as exc:
            print(f"refdem: error: {exc}", file=sys.stderr)
            return 4
        except (KeyboardInterrupt, SystemError) as exc:
            interrupt = interrupt_in(exc)
            if interrupt is None:
                raise
            signum = getattr(interrupt, "signum", signal.SIGINT)
            print(f"refdem: interrupted by {signal_name(signum)}", file=sys.stderr)
            return 128 + int(signum)
        except (OSError, RuntimeError, KeyError, ValueError) as exc:
            if not _from_h5py(exc):
                raise
            from refdem.io.h5md import _first_line

            print(f"refdem: error: an HDF5 file is damaged or unreadable: {_first_line(exc)} "
                  "(refdem verify FILE tells what is usable)", file=sys.stderr)
            return 2


def entry(argv=None):
    """The ``refdem`` command (and ``python -m refdem``): :func:`main`, then :func:`end_process`."""
    end_process(main(argv))


def end_process(status: int):
    """End the process with exit status ``status`` as a normal exit does, without the teardown of
    the interpreter's modules.

    The exit handlers (``atexit``) run and the standard streams are flushed, as at any exit; then
    ``os._exit``. What is skipped is the teardown that frees every object of every module one by
    one: once numba has loaded a kernel that takes 0.1-0.3 s (numba's and LLVM's objects), up to a
    third of the start-up of a short run (docs/performance.md, section 5). Everything refdem writes is
    closed before :func:`main` returns. With another thread still running (none of refdem's
    commands starts one) the interpreter exits as usual, waiting for it."""
    import atexit
    import threading

    if threading.active_count() > 1:
        sys.exit(status)
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing more can be said there
            pass
    os._exit(int(status))


def _from_h5py(exc) -> bool:
    """Whether an exception was raised inside h5py (a damaged file the readers did not catch)."""
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    return tb is not None and "h5py" in tb.tb_frame.f_code.co_filename


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"refdem: warning: {message}", file=sys.stderr)


# ---------------------------------------------------------------------- run
def positive_steps(steps):
    if steps is not None and steps < 0:
        raise InputError(f"--steps must be >= 0, got {steps}")
    return steps


def read_restart(path):
    """(scene, data) of ``--restart TRAJ.h5``: the scene and the restart state that continues it."""
    from refdem.io.h5md import Trajectory
    from refdem.io.scene import scene_from_text

    with Trajectory(path) as traj:
        scene = scene_from_text(traj.scene_text, source=f"{path}:/parameters/scene")
        data, _ = traj.restart_state()
    return scene, data


def restart_output(args) -> Path:
    """The file a ``--restart`` run writes: the trajectory itself, or a checked ``-o`` copy of it."""
    if not args.output:
        return Path(args.restart)
    output = Path(args.output)
    if _same_file(output, Path(args.restart)) or output.resolve() == Path(args.restart).resolve():
        return Path(args.restart)
    return ensure_writable_output(output, (), getattr(args, "force", False))


def target_step(start_step, steps, scene, restart) -> int | None:
    """The step a run ends at: ``start_step + steps`` with ``--steps``; else the scene's own
    ``[time].steps`` for a new run without preparation; None where it is not known ahead."""
    if steps is not None:
        return start_step + steps
    return scene.time.steps if scene.prepare is None and not restart else None


def stop_message(exc, writer, output, target) -> str:
    """One line for a run stopped by a signal or a write failure: what, where, how to continue."""
    frames = writer.committed if writer is not None else 0
    last = writer.last_step if writer is not None else None
    if isinstance(exc, WriteError):
        head = f"refdem: error: {exc}"
    else:
        head = f"refdem: interrupted by {signal_name(getattr(exc, 'signum', signal.SIGINT))}: {str(output)!r} keeps " \
               f"{frames} complete frames"
    if last is None or not frames:
        return head
    more = "N" if target is None else str(max(target - last, 0))
    return f"{head} (up to step {last}); continue with: refdem run --restart {output} --steps {more}"


def cmd_run(args) -> int:
    from refdem.io.h5md import TrajectoryWriter
    from refdem.io.progress import ProgressBar
    from refdem.io.scene import load_scene
    from refdem.engine.simulate import Simulation

    steps = positive_steps(args.steps)
    writer = None
    with StopSignals() as stop:
        if args.restart:
            if args.scene:
                raise InputError("give either a scene or --restart TRAJ.h5, not both (the scene is read from the file)")
            if steps is None:
                raise InputError("--restart needs --steps N (how many steps to add)")
            scene, data = read_restart(args.restart)
            output = restart_output(args)
            sim = Simulation.from_restart(scene, data, engine=args.engine)
            if output != Path(args.restart):
                copy_file(args.restart, output)
        else:
            scene_path = args.scene if args.scene else default_scene_path()
            scene = load_scene(scene_path)
            output = Path(args.output or scene.output.file or f"{scene.file_stem}.h5")
            ensure_writable_output(output, (scene_path,), getattr(args, "force", False))
            sim = Simulation(scene, engine=args.engine)
        target = target_step(sim.state.step, steps, scene, bool(args.restart))
        bars = []

        def progress(label, total):
            bar = None if args.quiet else ProgressBar(total, scene.n, label=f"{scene.name}: {label}")
            if bar is not None:
                bars.append(bar)

            def report(done, total_=None):
                stop.check()
                if bar is not None:
                    bar(done, total_)
            return report

        try:
            writer = TrajectoryWriter(output, sim, append=bool(args.restart))
            if not args.restart:
                writer.write_frame(sim, sim.observables())
            stop.check()
            if steps is not None:  # exactly N steps, whatever the stages
                sim.run(steps, writer=writer, progress=progress("run", steps))
            else:  # the scene's protocol: preparation, then the shear (or plain) stage
                sim.run_scene(writer=writer, progress=progress)
            stop.check()
        except (KeyboardInterrupt, SystemError, WriteError) as exc:
            exc = exc if isinstance(exc, WriteError) else interrupt_in(exc)
            if exc is None:  # a SystemError of its own
                raise
            if writer is not None:
                writer.close()
            print(stop_message(exc, writer, output, target), file=sys.stderr)
            return 4 if isinstance(exc, WriteError) else 128 + int(getattr(exc, "signum", signal.SIGINT))
        finally:
            if writer is not None:
                writer.close()
    if not args.quiet:
        print(run_summary(sim, output, bars[-1] if bars else None))
        if sim.scene.shear is not None:
            print(shear_summary(output))
    return 0


def shear_summary(path) -> str:
    """One screen on the shear stage of a trajectory: area fraction, mu, coordination, slips."""
    import numpy as np

    from refdem.analysis import stickslip
    from refdem.io.h5md import Trajectory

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
def restart_status(traj) -> str:
    """One phrase: whether ``refdem run --restart`` can continue the trajectory, and from which step."""
    try:
        data, frame = traj.restart_state()
    except InputError as exc:
        return f"not usable: {exc}"
    return f"usable (continues from step {int(data['step'])}, frame {frame})"


def cmd_info(args) -> int:
    from refdem.io.h5md import Trajectory

    with Trajectory(args.file) as traj:
        n = len(traj.particle_array("id"))
        print(f"{args.file}: refdem trajectory, {n} particles, {traj.n_frames} frames")
        if traj.n_frames:
            print(f"  steps {int(traj.steps[0])} .. {int(traj.steps[-1])}, time {traj.times[0]:.6g} .. {traj.times[-1]:.6g}")
        print(f"  box {tuple(float(v) for v in traj.box_size)}, periodic {tuple(bool(p) for p in traj.periodic)}")
        offset = traj.file["contacts/offset"][: traj.n_frames + 1]
        print(f"  contacts: {int(offset[-1])} rows in all, {int(offset[-1]) / max(traj.n_frames, 1):.1f} per frame")
        print(f"  restart: {restart_status(traj)}")
        print("  observables (last frame):")
        for name in traj.observable_names():
            _, _, value = traj.observable(name)
            last = value[-1] if len(value) else float("nan")
            print(f"    {name:28s} {last if last.ndim == 0 else last.tolist()}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
