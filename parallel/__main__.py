"""``mpirun -n K python -m parallel run|analyze ...``: refdem's run and analyze over MPI ranks.

``run [SCENE.toml] -o OUT.h5 [--steps N] [--restart OUT.h5] [--engine E] [--quiet]`` has the semantics of
``refdem run`` (without --steps: the scene's protocol, preparation then shear); the file is
the one ``refdem run`` writes, bit for bit, whatever K. ``analyze TRAJ.h5 [refdem analyze
options]`` splits the frames over the ranks and prints, on rank 0, what ``refdem analyze``
prints.

Bad input: one line ``refdem: error: ...`` from rank 0 and exit status 2 on every rank; an
unstable run: status 3. Any other exception on any rank prints ``parallel: rank R: ...``
and aborts all ranks (no hang). SIGINT and SIGTERM (mpirun passes them to every rank) stop
every rank at the same step, after the frame being written: one line from rank 0, status
130 / 143. A rank that dies (``kill -9``) is named by a watcher beside rank 0
(:mod:`parallel.watch`), with what the file keeps.
"""

from __future__ import annotations

import argparse
import sys
import traceback
import warnings
from pathlib import Path

from refdem.errors import InputError, Interrupted, SimulationError, WriteError


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        from mpi4py import MPI

        if MPI.COMM_WORLD.rank == 0:
            sys.stderr.write(f"refdem: error: {message}\n")
        self.exit(2)


def build_parser():
    from refdem.cli import main as refdem_cli
    from refdem.cli import analysis as cli_analysis

    parser = _Parser(prog="python -m parallel", description="refdem over MPI ranks (bit-identical to refdem run)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    run = sub.add_parser("run", help="run a scene over the MPI ranks")
    refdem_cli.add_run_arguments(run)
    run.set_defaults(func=cmd_run)
    # the analyze arguments are refdem's own parser's
    ref = argparse.ArgumentParser(add_help=False)
    ref_sub = ref.add_subparsers(parser_class=_Parser)
    cli_analysis.register(ref_sub)
    analyze = sub.add_parser("analyze", add_help=False, parents=[ref_sub.choices["analyze"]],
                             help="refdem analyze with the frames split over the MPI ranks")
    analyze.set_defaults(func=cmd_analyze)
    return parser


def _collective(comm, fn):
    """Run ``fn()`` on every rank; if it raised on some rank, re-raise the first error everywhere."""
    error, value = None, None
    try:
        value = fn()
    except (InputError, SimulationError, WriteError) as exc:
        error = (type(exc).__name__, str(exc))
    errors = [e for e in comm.allgather(error) if e is not None]
    if errors:
        kind, message = errors[0]
        raise {"InputError": InputError, "WriteError": WriteError}.get(kind, SimulationError)(message)
    return value


def cmd_run(args, comm, stop, watch) -> int:
    from refdem.cli.main import (positive_steps, copy_file, default_scene_path, ensure_writable_output,
                            restart_output, run_summary, shear_summary, stop_message, target_step)
    from refdem.io.h5md import Trajectory, TrajectoryWriter
    from refdem.io.progress import ProgressBar
    from refdem.io.scene import load_scene, scene_from_text
    from refdem.engine.simulate import Simulation

    from .reduce import global_max
    from .simulate import RootWriter, distribute

    root = comm.rank == 0

    def check_signals():
        """Every rank stops at the same step: the largest signal number recorded on any rank."""
        signum = int(global_max(comm, [stop.signum or 0])[0])
        if signum:
            raise Interrupted(signum)

    steps = positive_steps(args.steps)
    holder = {}
    if args.restart:
        if args.scene:
            raise InputError("give either a scene or --restart TRAJ.h5, not both (the scene is read from the file)")
        if steps is None:
            raise InputError("--restart needs --steps N (how many steps to add)")

        def read():
            if not root:
                return None
            with Trajectory(args.restart) as traj:
                text = traj.scene_text
                data, _ = traj.restart_state()
            return text, data, restart_output(args)

        text, data, output = comm.bcast(_collective(comm, read), root=0)

        def setup():
            scene = scene_from_text(text, source=f"{args.restart}:/parameters/scene")
            serial = Simulation.from_restart(scene, data, engine=args.engine)
            if root:
                if output != Path(args.restart):
                    copy_file(args.restart, output)
                holder["writer"] = TrajectoryWriter(output, serial, append=True)
            return scene, serial

        scene, serial = _collective(comm, setup)
    else:
        def setup():
            scene = load_scene(args.scene if args.scene else default_scene_path())
            serial = Simulation(scene, engine=args.engine)
            scene_path = args.scene if args.scene else default_scene_path()
            out = Path(args.output or scene.output.file or f"{scene.file_stem}.h5")
            if root:
                ensure_writable_output(out, (scene_path,), args.force)
                holder["writer"] = TrajectoryWriter(out, serial)
                holder["writer"].write_frame(serial, serial.observables())
            return scene, serial, out

        scene, serial, output = _collective(comm, setup)
    target = target_step(serial.state.step, steps, scene, bool(args.restart))
    watch.output(output, target)
    sim = distribute(comm, serial)
    writer = RootWriter(holder.get("writer"))
    bars = []
    show = root and not args.quiet

    def progress(label, total):
        bar = ProgressBar(total, scene.n, label=f"{scene.name}: {label} ({comm.size} ranks)") if show else None
        bars.extend([bar] if bar is not None else [])

        def report(done, total_=None):
            check_signals()
            if bar is not None:
                bar(done, total_)
        return report

    try:
        check_signals()
        if steps is not None:
            sim.run(steps, writer=writer, progress=progress("run", steps))
        else:
            sim.run_scene(writer=writer, progress=progress)
    except Interrupted as exc:
        writer.close()
        if root:
            print(stop_message(exc, writer.writer, output, target), file=sys.stderr)
        return 128 + int(exc.signum)
    finally:
        writer.close()
    view = sim.decomposition.gather(sim)
    stats = comm.gather(sim.decomposition.stats(sim), root=0)
    if show:
        print(run_summary(view, output, bars[-1] if bars else None))
        print(f"  {comm.size} ranks: owned {[s['owned'] for s in stats]}, ghosts {[s['ghosts'] for s in stats]}, "
              f"{sim.decomposition.rebuilds} rebuilds")
        if scene.shear is not None:
            print(shear_summary(output))
    return 0


def cmd_analyze(args, comm, stop, watch) -> int:
    from refdem.analysis.frames import analyse_frames, combine, plan_analysis, trajectory_context
    from refdem.cli.analysis import analysis_options, frame_progress, report_analysis

    def plan_frames():
        if args.output and comm.rank == 0:
            from refdem.cli.main import ensure_writable_output

            ensure_writable_output(args.output, (args.trajectory,), args.force)
        with trajectory_context(args.trajectory) as traj:
            plan = plan_analysis(traj, analysis_options(args))
            frames = list(plan.frames)[comm.rank::comm.size]
            bar = None if (args.quiet or comm.rank != 0) else frame_progress(len(frames), f"analyze {args.trajectory}")
            return plan, analyse_frames(traj, frames, plan, progress=bar)

    plan, part = _collective(comm, plan_frames)
    parts = comm.gather(part, root=0)

    def finish():
        if comm.rank != 0:
            return None
        with trajectory_context(args.trajectory) as traj:
            result = combine(traj, parts, plan)
        report_analysis(result, args)
        return None

    _collective(comm, finish)
    return 0


def main(argv=None) -> int:
    from mpi4py import MPI

    from refdem.cli.main import StopSignals

    from .watch import Watch

    comm = MPI.COMM_WORLD
    args = build_parser().parse_args(argv)
    watch = Watch(comm)
    with warnings.catch_warnings(), StopSignals(insist=False) as stop:
        warnings.simplefilter("always" if comm.rank == 0 else "ignore")
        warnings.showwarning = _show_warning
        try:
            status = int(args.func(args, comm, stop, watch) or 0)
        except InputError as exc:
            if comm.rank == 0:
                print(f"refdem: error: {exc}", file=sys.stderr)
            status = 2
        except SimulationError as exc:
            if comm.rank == 0:
                print(f"refdem: error: {exc}", file=sys.stderr)
            status = 3
        except WriteError as exc:  # raised on rank 0 (the writer) in the middle of the run: stop every rank
            print(f"refdem: error: {exc}", file=sys.stderr)
            sys.stderr.flush()
            watch.done()
            comm.Abort(4)
            return 4
        except BaseException as exc:  # noqa: BLE001 - any other failure must stop every rank
            print(f"parallel: rank {comm.rank}: {type(exc).__name__}: {exc}", file=sys.stderr)
            if "PARALLEL_TRACEBACK" in __import__("os").environ:
                traceback.print_exc()
            sys.stderr.flush()
            watch.done()
            comm.Abort(1)
            return 1
    watch.done()  # before any rank may end: the watcher must not take a finished rank for a lost one
    _end_together(comm)
    return status


def _end_together(comm, seconds: float = 10.0):
    """Wait until every rank has ended its command (at most ``seconds``: a rank that stopped
    elsewhere, in a collective of its own, must not make the others hang here)."""
    import time

    if comm.size == 1:
        return
    request, deadline = comm.Ibarrier(), time.monotonic() + seconds
    while not request.Test() and time.monotonic() < deadline:
        time.sleep(0.001)


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"refdem: warning: {message}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
