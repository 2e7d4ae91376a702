r"""``refdem study GRID.toml -o DIR``: a grid of shear cells, run, analysed and tabulated.

A study is a list of shear-cell runs (:class:`Cell`) that differ in the inertial number
I, the stiffness number kn/P, the friction mu, the system size ... Cells that share a
packing (same N, kn/P, mu, e, seed) are sheared from one prepared packing. Everything a
study makes lives in its directory::

    DIR/packings/<packing>/scene.toml, packing.h5     fill + compress (refdem run)
    DIR/runs/<cell>/scene.toml, traj.h5               the shear run (refdem run, then --restart)
    DIR/runs/<cell>/analysis-<rule>.json              refdem analyze --json of the run
    DIR/study.json, DIR/study.csv                     one row per cell: parameters and measurements
    DIR/fig2.png, DIR/fig3.png, DIR/map.png           figures (with matplotlib)

Resuming. Every piece is done by a ``refdem`` subprocess and checked from the files it
leaves: a packing is done when its trajectory has reached the stage "done"; a run is
continued with ``refdem run --restart traj.h5 --steps K`` in chunks of whole frames until
it holds all the steps of its strain; an analysis is done when its JSON exists (it is
written to a temporary name and renamed). Stopping the study at any point and running the
same command again picks up where it stopped and gives the same bytes as a study that
never stopped (restarts are bit-identical).

Two processes at a time by default (``--jobs``), the longest tasks first. The CPU cost of
the whole grid is estimated from the steps of every task and a throughput per particle-step
(:data:`THROUGHPUT`) and printed before anything starts.

GRID.toml::

    [study]
    name = "slow-flow"
    transient_strain = 0.02          # left out of every measurement (start-up of the shear)

    [defaults]                       # shear-cell options of every cell (refdem scene shear-cell)
    n = 500
    strain = 0.2
    frames_per_strain = 400
    rows_per_frame = 20

    [[grid]]                         # the product of the listed values (scalars: fixed)
    inertial_number = [1e-2, 1e-3]
    stiffness = [1e3, 1e4]

    [[grid]]                         # a slice: more cells
    inertial_number = 1e-3
    friction = 0.1

    [analysis]
    rules = ["literal", "stable", "core"]
    bootstrap = 50

docs/study.md lists every key.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import os
import shutil
import subprocess
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from refdem.errors import InputError

#: particle-steps per second of one core, used for the cost estimate (compiled engine;
#: ``python bench/bench_compiled.py`` measures it: about 2e6 on a 500-disk cell)
THROUGHPUT = {"compiled": 1.9e6, "reference": 0.6e6}
#: preparation steps of a 500-disk packing at kn/P = 1e4 (measured: about 8e4); the
#: estimate scales it with sqrt(kn/P / 1e4) (time steps per unit time) and sqrt(N / 500)
PREPARE_STEPS_500 = 8.5e4
#: orders in which ready tasks start (``--order``)
ORDERS = ("cheap-first", "long-first")
#: frames per unit strain (of the default shear rate) written while a packing is prepared
PACKING_FRAMES_PER_STRAIN = 100.0
#: seconds of compute per chunk of a run (a resume point at least this often)
CHUNK_SECONDS = 60.0
#: analysis cost per (frame x particle) and rule, seconds (measured on 500-disk cells)
ANALYSIS_SECONDS = 4e-6

CELL_KEYS = ("n", "inertial_number", "stiffness", "friction", "restitution", "seed", "strain",
             "frames_per_strain", "rows_per_frame", "pressure")


@dataclass(frozen=True)
class Cell:
    """One shear cell of a study (the options of ``refdem scene shear-cell``)."""

    n: int = 500
    inertial_number: float = 1e-2
    stiffness: float = 1e4
    friction: float = 0.7
    restitution: float = 0.7
    seed: int = 1
    strain: float = 0.2
    frames_per_strain: float = 400.0
    rows_per_frame: int = 20
    pressure: float = 1.0

    @property
    def savage_number(self) -> float:
        return self.inertial_number ** 2

    @property
    def name(self) -> str:
        return (f"n{self.n}-I{self.inertial_number:g}-k{self.stiffness:g}-mu{self.friction:g}"
                f"-e{self.restitution:g}-s{self.seed}")

    @property
    def packing(self) -> str:
        return f"n{self.n}-k{self.stiffness:g}-mu{self.friction:g}-e{self.restitution:g}-s{self.seed}"


@dataclass(frozen=True)
class AnalysisSettings:
    rules: tuple = ("literal", "stable", "core")
    bootstrap: int = 50
    block_bootstrap: int = 200
    every: int = 1
    min_tail: int = 50
    permutations: int = 2000


@dataclass(frozen=True)
class Study:
    """A validated grid: its cells (in order, no duplicates) and how to analyse them."""

    name: str
    cells: tuple
    analysis: AnalysisSettings = field(default_factory=AnalysisSettings)
    transient_strain: float = 0.02
    source: str = "<grid>"


# ----------------------------------------------------------------------------- the grid file
def _value(key, value, where):
    kinds = {f.name: f.type for f in fields(Cell)}
    want = kinds[key]
    if want == "int":
        if isinstance(value, bool) or not isinstance(value, int) and not (isinstance(value, float)
                                                                          and value.is_integer()):
            raise InputError(f"{where}.{key} must be an integer, got {value!r}")
        return int(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{where}.{key} must be a finite number, got {value!r}")
    return float(value)


def _check_cell(cell: Cell, where: str) -> Cell:
    from refdem.cli.scene import _check

    try:
        _check(scene_arguments(cell))
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
    if not cell.strain > 0:
        raise InputError(f"{where}: strain must be > 0, got {cell.strain}")
    return cell


def study_from_dict(raw: dict, source: str = "<grid>") -> Study:
    """The one validator of a study grid (see the module docstring for the keys)."""
    allowed = {"study", "defaults", "grid", "analysis"}
    extra = sorted(set(raw) - allowed)
    if extra:
        raise InputError(f"{source}: unknown section [{extra[0]}] (allowed: {', '.join(sorted(allowed))})")
    head = raw.get("study", {})
    if not isinstance(head, dict) or set(head) - {"name", "transient_strain"}:
        bad = sorted(set(head) - {"name", "transient_strain"}) if isinstance(head, dict) else ["(not a table)"]
        raise InputError(f"{source}: unknown key [study].{bad[0]} (allowed: name, transient_strain)")
    name = head.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise InputError(f"{source}: [study].name must be a non-empty string")
    transient = head.get("transient_strain", 0.02)
    if isinstance(transient, bool) or not isinstance(transient, (int, float)) or not 0 <= transient < 10:
        raise InputError(f"{source}: [study].transient_strain must be a number in [0, 10), got {transient!r}")
    defaults = raw.get("defaults", {})
    if not isinstance(defaults, dict):
        raise InputError(f"{source}: [defaults] must be a table")
    base = {}
    for key, value in defaults.items():
        if key not in CELL_KEYS:
            raise InputError(f"{source}: unknown key [defaults].{key} (allowed: {', '.join(CELL_KEYS)})")
        base[key] = _value(key, value, "[defaults]")
    blocks = raw.get("grid", [{}])
    if not isinstance(blocks, list) or not all(isinstance(b, dict) for b in blocks):
        raise InputError(f"{source}: [[grid]] must be an array of tables")
    cells, seen = [], set()
    for index, block in enumerate(blocks):
        where = f"[[grid]] {index + 1}"
        axes = []
        for key, value in block.items():
            if key not in CELL_KEYS:
                raise InputError(f"{source}: unknown key {where}.{key} (allowed: {', '.join(CELL_KEYS)})")
            values = value if isinstance(value, list) else [value]
            if not values:
                raise InputError(f"{source}: {where}.{key} is an empty list")
            axes.append((key, [_value(key, v, where) for v in values]))
        for combo in itertools.product(*[values for _, values in axes]):
            cell = Cell(**{**base, **dict(zip([k for k, _ in axes], combo))})
            _check_cell(cell, f"{source}: {where}")
            if cell.name not in seen:
                seen.add(cell.name)
                cells.append(cell)
    if not cells:
        raise InputError(f"{source}: the grid has no cell")
    section = raw.get("analysis", {})
    if not isinstance(section, dict):
        raise InputError(f"{source}: [analysis] must be a table")
    settings = {}
    for key, value in section.items():
        if key == "rules":
            from refdem.analysis.cascade import RULES

            if not isinstance(value, list) or not value or any(v not in RULES for v in value):
                raise InputError(f"{source}: [analysis].rules must be a list of {', '.join(RULES)}")
            settings[key] = tuple(value)
        elif key in ("bootstrap", "block_bootstrap", "every", "min_tail", "permutations"):
            if isinstance(value, bool) or not isinstance(value, int) or value < (1 if key != "bootstrap" else 0):
                raise InputError(f"{source}: [analysis].{key} must be a positive integer, got {value!r}")
            settings[key] = value
        else:
            raise InputError(f"{source}: unknown key [analysis].{key}")
    return Study(name=name, cells=tuple(cells), analysis=AnalysisSettings(**settings),
                 transient_strain=float(transient), source=source)


def load_study(path) -> Study:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"no such grid file: {str(path)!r}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read {str(path)!r}: {exc}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{str(path)!r} is not valid TOML: {exc}") from None
    return study_from_dict(raw, source=str(path))


#: the built-in ``--quick`` grid: tiny cells, short strains (a test of the machinery, not physics)
QUICK_GRID = {
    "study": {"name": "quick", "transient_strain": 0.0},
    "defaults": {"n": 60, "stiffness": 1e3, "strain": 0.05, "frames_per_strain": 400, "rows_per_frame": 10},
    "grid": [{"inertial_number": [1e-2, 3.162e-2]}],
    "analysis": {"rules": ["literal", "stable"], "bootstrap": 2, "block_bootstrap": 20, "permutations": 200,
                 "min_tail": 10},
}


# ----------------------------------------------------------------------------- scenes and costs
def scene_arguments(cell: Cell, packing: str | None = None, prepare_only: bool = False):
    """The ``refdem scene shear-cell`` arguments of a cell."""
    import argparse

    from refdem.cli.scene import DEFAULTS

    values = dict(DEFAULTS)
    values.update(asdict(cell))
    values.update(savage_number=None, width=None, boundary="walls", from_packing=packing,
                  prepare_only=prepare_only, area_fraction=DEFAULTS["area_fraction"])
    return argparse.Namespace(**values)


def scene_text(cell: Cell, packing: str | None = None, prepare_only: bool = False) -> str:
    from refdem.cli.scene import shear_cell_toml

    return shear_cell_toml(scene_arguments(cell, packing, prepare_only))


def run_plan(cell: Cell) -> dict:
    """Steps, frame spacing and particle count of a cell's shear run (from its scene)."""
    from refdem.cli.scene import DEFAULTS
    from refdem.engine.laws.linear import binary_contact_time

    raw = tomllib.loads(scene_text(cell, packing="x.h5"))
    # the step of the study's plan: dt_over_tc times the undamped contact time of two small disks
    # (m_eff = pi/8 for unit diameter and density), which fixes the run lengths of every study
    undamped = float(binary_contact_time(raw["contact"]["kn"], math.pi / 8, 0.0))
    dt = raw["time"]["dt_over_tc"] * undamped
    rate = cell.inertial_number * math.sqrt(cell.pressure) / (0.5 * (1 + DEFAULTS["size_ratio"]))
    every = int(raw["output"]["every"])
    steps = int(math.ceil(cell.strain / (rate * dt) / every)) * every
    walls = 2 * int(raw["domain"]["size"][0])  # one row of unit disks per wall
    return {"steps": steps, "every": every, "particles": cell.n + walls, "dt": dt, "rate": rate}


def prepare_steps(cell: Cell) -> float:
    return PREPARE_STEPS_500 * math.sqrt(cell.stiffness / 1e4) * math.sqrt(cell.n / 500)


# ----------------------------------------------------------------------------- tasks
class Task:
    """A unit of work: a generator of commands (run one after another in ``cwd``)."""

    def __init__(self, key, cost, commands, after=(), label=""):
        self.key, self.cost, self.commands, self.after, self.label = key, cost, commands, tuple(after), label
        self.process = None
        self.generator = None
        self.done = False
        self.failed = None
        self.started = None


def _engine_flag(engine):
    """The ``refdem run`` option that passes the study's engine to a child process."""
    return ["--engine", engine]


def _refdem(*args):
    return [sys.executable, "-m", "refdem", *args]


def _trajectory_status(path: Path):
    """(last frame step, stage) of a trajectory, or None when it does not exist or cannot be read."""
    if not path.exists():
        return None
    from refdem.io.h5md import Trajectory

    try:
        with Trajectory(path) as traj:
            if traj.n_frames == 0 or "restart" not in traj.file:
                return None
            data = traj.file["restart"].attrs
            stage = data.get("stage", "")
            stage = stage.decode() if isinstance(stage, bytes) else str(stage)
            return int(traj.steps[-1]), stage
    except (InputError, OSError, KeyError, ValueError):
        return None


def _set_aside(path: Path) -> Path:
    """Rename an unreadable file of the study's own to ``<name>.broken-K`` (never deleted)."""
    k = 1
    while path.with_name(f"{path.name}.broken-{k}").exists():
        k += 1
    target = path.with_name(f"{path.name}.broken-{k}")
    path.rename(target)
    return target


def packing_commands(cell: Cell, root: Path, engine: str, log):
    folder = root / "packings" / cell.packing
    folder.mkdir(parents=True, exist_ok=True)
    traj = folder / "packing.h5"
    status = _trajectory_status(traj)
    if status is not None and status[1] == "done":
        return
    if traj.exists():
        log(f"{cell.packing}: packing file unreadable or unfinished, set aside as {_set_aside(traj).name}; prepared again")
    scene = folder / "scene.toml"
    # the output cadence of a packing does not matter (only its last state is used): keep it sparse
    _write_text(scene, scene_text(replace(cell, frames_per_strain=PACKING_FRAMES_PER_STRAIN, rows_per_frame=10),
                                  prepare_only=True))
    yield folder, _refdem("run", "scene.toml", "-o", "packing.h5", "--quiet", *_engine_flag(engine))
    status = _trajectory_status(traj)
    if status is None or status[1] != "done":
        raise InputError(f"{traj}: the preparation did not finish")


def run_commands(cell: Cell, root: Path, engine: str, log, progress):
    folder = root / "runs" / cell.name
    folder.mkdir(parents=True, exist_ok=True)
    plan = run_plan(cell)
    traj = folder / "traj.h5"
    packing = os.path.relpath(root / "packings" / cell.packing / "packing.h5", folder)
    scene = folder / "scene.toml"
    text = scene_text(cell, packing=packing)
    if scene.exists() and scene.read_text(encoding="utf-8") != text:
        raise InputError(f"{scene} differs from the grid's cell {cell.name}: use a new study directory")
    if not scene.exists():
        _write_text(scene, text)
    chunk = max(plan["every"], int(CHUNK_SECONDS * THROUGHPUT[engine] / plan["particles"]) // plan["every"]
                * plan["every"])
    while True:
        status = _trajectory_status(traj)
        if status is None and traj.exists():
            log(f"{cell.name}: trajectory unreadable, set aside as {_set_aside(traj).name}; started again")
        done = 0 if status is None else status[0]
        progress(cell.name, done, plan["steps"])
        if done >= plan["steps"]:
            return
        steps = min(chunk, plan["steps"] - done)
        if status is None:
            yield folder, _refdem("run", "scene.toml", "-o", "traj.h5", "--steps", str(steps), "--quiet",
                                  *_engine_flag(engine))
        else:
            yield folder, _refdem("run", "--restart", "traj.h5", "--steps", str(steps), "--quiet",
                                  *_engine_flag(engine))


def analysis_commands(cell: Cell, rule: str, study: Study, root: Path):
    folder = root / "runs" / cell.name
    target = folder / f"analysis-{rule}.json"
    from refdem.io.h5md import Trajectory

    plan = run_plan(cell)
    with Trajectory(folder / "traj.h5") as traj:
        steps = traj.steps[:]
    if target.exists():  # done, unless the run has grown since (an analysis of a partial run)
        try:
            if json.loads(target.read_text(encoding="utf-8")).get("last_frame") == steps.size - 1:
                return
        except (OSError, ValueError):
            pass
    first_step = plan["steps"] * study.transient_strain / cell.strain
    start = int(next((k for k, s in enumerate(steps) if s >= first_step), 0))
    a = study.analysis
    part = target.with_name(target.name + ".part")
    per_frame = folder / f"analysis-{rule}.h5"
    if per_frame.exists():  # left by an analysis that did not finish (its JSON is written last)
        per_frame.unlink()
    yield folder, _refdem("analyze", "traj.h5", "--json", "--quiet", "--rule", rule, "--start", str(start),
                          "-o", per_frame.name,
                          "--every", str(a.every), "--bootstrap", str(a.bootstrap), "--permutations",
                          str(a.permutations), "--min-tail", str(a.min_tail), "--block-bootstrap",
                          str(a.block_bootstrap)), part
    part.replace(target)


def _write_text(path: Path, text: str):
    part = path.with_name(path.name + ".part")
    try:
        part.write_text(text, encoding="utf-8")
        part.replace(path)
    except OSError as exc:
        raise InputError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from None


# ----------------------------------------------------------------------------- the scheduler
def estimate(study: Study, engine: str) -> dict:
    """CPU seconds of every part of the study (before anything runs)."""
    rate = THROUGHPUT[engine]
    packings = {c.packing: c for c in study.cells}
    prep = sum(prepare_steps(c) * (c.n + 80) / rate for c in packings.values())
    runs = {c.name: run_plan(c) for c in study.cells}
    shear = sum(p["steps"] * p["particles"] / rate for p in runs.values())
    analysis = sum(len(study.analysis.rules) * ANALYSIS_SECONDS * c.n * c.strain * c.frames_per_strain
                   for c in study.cells)
    return {"packings": prep, "runs": shear, "analysis": analysis, "total": prep + shear + analysis,
            "throughput": rate, "cells": len(study.cells), "packings_count": len(packings)}


def run_study(study: Study, root, jobs: int = 2, engine: str = "auto", quiet: bool = False,
              stream=sys.stderr, runs_only: bool = False, analyse_only: bool = False,
              order: str = "cheap-first") -> list:
    """Run, analyse and tabulate a study in ``root`` (resumable). Returns the rows of study.json.

    ``engine``: the engine of every ``refdem run`` of the study (:class:`refdem.engine.simulate.Simulation`;
    "auto": compiled where numba imports). The bytes do not depend on it, the CPU time does."""
    from refdem.engine.simulate import engine_name

    engine = engine_name(engine)
    root = Path(root)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the study directory {str(root)!r}: {exc.strerror or exc}") from None
    grid_copy = root / "grid.json"
    description = json.dumps({"name": study.name, "transient_strain": study.transient_strain,
                              "analysis": asdict(study.analysis), "cells": [asdict(c) for c in study.cells]},
                             indent=1)
    _write_text(grid_copy, description)
    cost = estimate(study, engine)

    def log(message):
        if not quiet:
            print(f"study {study.name}: {message}", file=stream, flush=True)

    log(f"{cost['cells']} cells from {cost['packings_count']} packings; estimated CPU "
        f"{cost['total'] / 3600:.2f} h (packings {cost['packings'] / 60:.1f} min, runs {cost['runs'] / 60:.1f} min, "
        f"analysis {cost['analysis'] / 60:.1f} min at {cost['throughput'] / 1e6:.2g} M particle-steps/s per core); "
        f"{jobs} at a time")
    runs_total = {c.name: run_plan(c) for c in study.cells}
    done_steps = {}
    t0 = time.perf_counter()

    def progress(name, done, total):
        done_steps[name] = done
        work_done = sum(done_steps.get(n, 0) * p["particles"] for n, p in runs_total.items())
        work_all = sum(p["steps"] * p["particles"] for p in runs_total.values())
        log(f"{name}: step {done}/{total} ({100 * done / max(total, 1):.0f} %); all runs "
            f"{100 * work_done / work_all:.1f} %, {time.perf_counter() - t0:.0f} s elapsed")

    tasks = {}
    if analyse_only:  # the runs as they are (complete or not): their rows say which
        for cell in study.cells:
            if _trajectory_status(root / "runs" / cell.name / "traj.h5") is None:
                continue
            for rule in study.analysis.rules:
                tasks[("analysis", cell.name, rule)] = Task(
                    ("analysis", cell.name, rule), run_plan(cell)["steps"] * cell.n,
                    lambda c=cell, r=rule: analysis_commands(c, r, study, root), label=f"analysis {cell.name} {rule}")
    for cell in () if analyse_only else study.cells:
        key = ("packing", cell.packing)
        if key not in tasks:
            tasks[key] = Task(key, prepare_steps(cell) * (cell.n + 80),
                              lambda c=cell: packing_commands(c, root, engine, log), label=f"packing {cell.packing}")
    for cell in () if analyse_only else study.cells:
        plan = runs_total[cell.name]
        tasks[("run", cell.name)] = Task(("run", cell.name), plan["steps"] * plan["particles"],
                                         lambda c=cell: run_commands(c, root, engine, log, progress),
                                         after=[("packing", cell.packing)], label=f"run {cell.name}")
        for rule in () if runs_only else study.analysis.rules:
            tasks[("analysis", cell.name, rule)] = Task(
                ("analysis", cell.name, rule), 0.0, lambda c=cell, r=rule: analysis_commands(c, r, study, root),
                after=[("run", cell.name)], label=f"analysis {cell.name} {rule}")
    _schedule(tasks, jobs, log, order)
    failed = [t for t in tasks.values() if t.failed]
    if runs_only:
        if failed:
            raise InputError(f"{len(failed)} tasks failed (first: {failed[0].label}: {failed[0].failed})")
        log(f"runs done ({time.perf_counter() - t0:.0f} s); run again without --runs-only to analyse")
        return []
    from .metrics import regime, study_summary

    rows = collect(study, root)
    for row in rows:
        row["regime"] = regime(row)
    write_tables(rows, root)

    summary = study_summary(study, rows, root)
    _write_text(root / "summary.json", json.dumps(summary, indent=1, allow_nan=False))
    from refdem.analysis import plot

    try:
        plot.plot_study(rows, root, summary=summary)
    except InputError as exc:  # matplotlib missing
        log(f"no figures: {exc}")
    if failed:
        raise InputError(f"{len(failed)} tasks failed (first: {failed[0].label}: {failed[0].failed}); the rest is in "
                         f"{root}; run the same command again to retry")
    log(f"done: {root / 'study.json'}, {root / 'study.csv'} ({time.perf_counter() - t0:.0f} s)")
    return rows


def _schedule(tasks: dict, jobs: int, log, order: str = "cheap-first"):
    """Run the tasks, at most ``jobs`` subprocesses at a time, the cheapest ready task first
    (complete cells arrive early: best when the study may be stopped) or the costliest
    ("long-first": the shortest total time when it runs to the end)."""
    if order not in ORDERS:
        raise InputError(f"order must be one of {', '.join(ORDERS)}, got {order!r}")
    waiting = sorted(tasks.values(), key=lambda t: t.cost if order == "cheap-first" else -t.cost)
    running = []

    def advance(task, code=None):
        """Start the task's next command; False when the task has none left."""
        try:
            item = next(task.generator)
        except StopIteration:
            return False
        except InputError as exc:
            task.failed = str(exc)
            return False
        folder, command, *out = item
        stdout = open(out[0], "w", encoding="utf-8") if out else subprocess.DEVNULL
        task.stderr = open(Path(folder) / "log.txt", "a+", encoding="utf-8")
        task.stderr_start = task.stderr.tell()
        task.process = subprocess.Popen(command, cwd=folder, stdout=stdout, stderr=task.stderr, text=True)
        task.stdout = stdout
        return True

    def finish(task) -> str:
        """Close the files of the finished command; its stderr."""
        task.stderr.seek(task.stderr_start)
        err = task.stderr.read().strip()
        task.stderr.close()
        if task.stdout is not subprocess.DEVNULL:
            task.stdout.close()
        return err

    try:
        while waiting or running:
            for task in list(waiting):
                if len(running) >= jobs:
                    break
                blocked = [tasks[k] for k in task.after]
                if any(t.failed for t in blocked):
                    task.failed = f"{blocked[0].label} failed"
                    waiting.remove(task)
                    continue
                if not all(t.done for t in blocked):
                    continue
                waiting.remove(task)
                task.generator = task.commands()
                if advance(task):
                    running.append(task)
                else:
                    task.done = not task.failed
            time.sleep(0.2)
            for task in list(running):
                code = task.process.poll()
                if code is None:
                    continue
                err = finish(task)
                if code != 0:
                    task.failed = (err.splitlines() or [f"exit status {code}"])[-1]
                    log(f"{task.label} failed: {task.failed}")
                    running.remove(task)
                    continue
                if not advance(task):
                    running.remove(task)
                    task.done = not task.failed
                    if task.failed:
                        log(f"{task.label} failed: {task.failed}")
    except BaseException:  # Ctrl-C, SIGTERM (refdem.errors.Interrupted), any failure: stop the children
        for task in running:
            task.process.terminate()   # a refdem run finishes its frame and exits 143
        for task in running:
            task.process.wait()
        raise


# ----------------------------------------------------------------------------- measurements
def collect(study: Study, root: Path) -> list:
    """One row per cell: its parameters and every measured quantity (None where missing)."""
    from .metrics import cell_row

    rows = []
    for cell in study.cells:
        rows.append(cell_row(cell, study, root / "runs" / cell.name))
    return rows


def flatten_row(row: dict) -> dict:
    """A study row as one CSV line: ``rules.<rule>.<key>`` becomes ``<rule>.<key>``; [lo, hi] -> two columns."""
    out = {}
    for key, value in row.items():
        if key == "rules":
            for rule, fit in value.items():
                for name, item in fit.items():
                    if isinstance(item, list):
                        out[f"{rule}.{name}_lo"], out[f"{rule}.{name}_hi"] = (item + [None, None])[:2]
                    else:
                        out[f"{rule}.{name}"] = item
        elif not isinstance(value, (list, dict)):
            out[key] = value
    return out


def write_tables(rows: list, root: Path):
    _write_text(root / "study.json", json.dumps(rows, indent=1, allow_nan=False))
    flat = [flatten_row(row) for row in rows]
    keys = []
    for row in flat:
        for key in row:
            if key not in keys:
                keys.append(key)
    part = root / "study.csv.part"
    try:
        with open(part, "w", newline="", encoding="utf-8") as fh:
            writer = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
            writer.writeheader()
            for row in flat:
                writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in keys})
        part.replace(root / "study.csv")
    except OSError as exc:
        raise InputError(f"cannot write {str(root / 'study.csv')!r}: {exc.strerror or exc}") from None


# ----------------------------------------------------------------------------- the command
def register(sub):
    from refdem.cli.main import add_engine_argument

    p = sub.add_parser("study", help="run, analyse and tabulate a grid of shear cells (resumable)")
    p.add_argument("grid", nargs="?", metavar="GRID.toml", help="the grid (docs/study.md)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="the study directory")
    p.add_argument("--quick", action="store_true", help="the built-in quick grid (tiny cells, under 2 minutes)")
    p.add_argument("--jobs", type=int, default=2, help="processes at a time (default 2)")
    add_engine_argument(p, default="auto", help_default="auto (compiled where numba imports)")
    p.add_argument("--estimate", action="store_true", help="print the CPU estimate and stop")
    p.add_argument("--order", choices=ORDERS, default="cheap-first",
                   help="which ready task starts first (default cheap-first: complete cells early)")
    p.add_argument("--runs-only", action="store_true", help="prepare and run the cells, no analysis")
    p.add_argument("--analyse-only", action="store_true",
                   help="no new steps: analyse the runs as far as they got (rows say 'partial')")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_study)


def cmd_study(args) -> int:
    from refdem.engine.simulate import engine_name

    if (args.grid is None) == (not args.quick):
        raise InputError("give a GRID.toml or --quick (not both)")
    if args.jobs < 1:
        raise InputError(f"--jobs must be >= 1, got {args.jobs}")
    study = study_from_dict(QUICK_GRID, source="--quick") if args.quick else load_study(args.grid)
    engine = engine_name(args.engine)  # every child `refdem run` gets this one ("auto" resolved here)
    if args.estimate:
        cost = estimate(study, engine)
        print(json.dumps(cost, indent=1))
        return 0
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise InputError(f"{str(out)!r} exists and is not a directory")
    if args.runs_only and args.analyse_only:
        raise InputError("--runs-only and --analyse-only exclude each other")
    run_study(study, out, jobs=args.jobs, engine=engine, quiet=args.quiet, runs_only=args.runs_only,
              analyse_only=args.analyse_only, order=args.order)
    return 0
