"""``refdem bench throughput``: particle-steps per second and memory per particle against N.

Two systems on one core: the rough-wall shear cell (tiles of a prepared small cell along
x) and a Lees-Edwards box (tiles of a dense periodic packing), N free disks from 10^3 to
10^5; CPU seconds per step (best of 3 chunks after a warm-up), the fitted cost exponent
(log time per step against log N; it must stay <= 1.1) and the tracemalloc peak and held
bytes per particle; then the speed-ups of skipping what a scene does not need (ratios of
CPU time per step measured in the same run).

``--vs-lammps`` (:func:`cmd_vs_lammps`): the same work in refdem and LAMMPS instead, each
scene exported by ``refdem export lammps`` and run by both codes as separate processes,
alternated in pairs; whole-process wall and CPU times, their ratio, start-up and first-run
(kernel compile) cost (docs/performance.md section 5).
"""

from __future__ import annotations

import io
import math
import os
import re
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from .report import fit_slope, log, markdown_table
from .scenes import cell_scene, dense_packing, dense_scene, prepared_cell, tile_periodic, tiled_cell
from .timing import cpu, peak_memory, timed_chunks

#: the sizes and work of the full run and of ``--quick`` (writer_steps: timed steps of the frame-writing rows);
#: as in the sweep (:data:`SWEEP`), a full chunk is at least 100 steps, the interval of the run's checks
THROUGHPUT = {
    "full": dict(sizes=(1_000, 10_000, 100_000), cell_n=256, cell_width=27.0, cell_prepare_steps=None,
                 le_tile=1000, particle_steps=1e7, min_steps=300, warmup=100, skip_n=10_000, writer_n=1_000,
                 writer_steps=300),
    "quick": dict(sizes=(100, 400), cell_n=40, cell_width=8.0, cell_prepare_steps=2000,
                  le_tile=100, particle_steps=4e4, min_steps=60, warmup=20, skip_n=400, writer_n=100,
                  writer_steps=60),
}


def le_box(n, spec, cache, friction=0.7, engine="reference"):
    """A Lees-Edwards box of about n disks: tiles of a cached dense periodic packing (area fraction 0.80)."""
    position, diameter, box, _ = dense_packing(spec["le_tile"], 0.80, cache=cache, log=io.StringIO(), engine=engine)
    tiles = max(1, round(n / spec["le_tile"]))
    nx = max(d for d in range(1, int(math.isqrt(tiles)) + 1) if tiles % d == 0)
    position, diameter, box = tile_periodic(position, diameter, box, tiles // nx, nx)
    rate = 1e-2 * 1.0 / 1.2  # I = 1e-2 at P = 1, rho = 1, d_mean = 1.2 (as the shear cell)
    return dense_scene(position, diameter, box, friction, speed=0.0, ratio=25, shear_rate=rate)


def wall_cell(n, spec, cache, engine="reference"):
    """The rough-wall shear cell of about n free disks: tiles of the cached small cell along x."""
    packing = prepared_cell(spec["cell_n"], spec["cell_width"], cache, spec["cell_prepare_steps"], engine)
    base = cell_scene(packing, spec["cell_n"], spec["cell_width"])
    return tiled_cell(base, max(1, round(n / spec["cell_n"])))


def rate_of(scene, spec, steps=None, step=None, patch=None, engine="reference", whole_steps=True):
    """Best-of-3 CPU seconds per step of ``scene`` after warm-up (``patch(sim)`` applied first;
    ``step(sim, k)`` runs k steps, default ``sim.run``), and particle-steps/s of the free disks.
    ``whole_steps`` False: one ``Simulation.step`` at a time (``sim.whole_steps``; the patches of the
    skip comparisons replace methods of the step, which a whole-step call does not go through)."""
    from refdem.engine.simulate import Simulation

    sim = Simulation(scene, engine=engine)
    sim.whole_steps = whole_steps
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
    """The throughput benchmark of ``args`` (quick, cache, engine); ``passed``: every cost exponent <= 1.1.
    With ``args.vs_lammps``: the comparison with LAMMPS instead (:func:`cmd_vs_lammps`); with
    ``args.sweep``: the N sweep of one periodic packing (:func:`cmd_sweep`)."""
    if getattr(args, "vs_lammps", False):
        return cmd_vs_lammps(args)
    if getattr(args, "sweep", False):
        return cmd_sweep(args)
    given = [f"--{key.replace('_', '-')}" for key in ("sizes", "steps", "pairs", "refdem_scheme", "numbering")
             if getattr(args, key, None) is not None]
    if given:
        from refdem.errors import InputError

        raise InputError(f"{', '.join(given)}: only with --vs-lammps (--sizes, --numbering with --sweep)")
    spec = THROUGHPUT["quick" if args.quick else "full"]
    engine = args.engine
    results = {"systems": {}, "skips": []}
    rows = []
    for system, make in (("shear cell (rough walls)", lambda n: wall_cell(n, spec, args.cache, engine=engine)),
                         ("Lees-Edwards box", lambda n: le_box(n, spec, args.cache, engine=engine))):
        series = []
        for n in spec["sizes"]:
            scene = make(n)
            log(f"refdem bench throughput: {system}, {int(np.count_nonzero(scene.initial.wall == 0))} disks")
            r = rate_of(scene, spec, engine=engine)
            peak, held = peak_memory(scene, engine=engine)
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
    cell = wall_cell(n, spec, args.cache, engine=engine)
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

    def rate(scene, **options):
        return rate_of(scene, spec, engine=engine, whole_steps=False, **options)

    def rebuild_every_step(sim):
        sim.rebuild_due = lambda growing: True

    compare("frictionless: no tangential or rotational work", "mu = 0.7", lambda: rate(cell),
            "mu = 0", lambda: rate(replace(cell, law=replace(cell.law, friction=0.0, kt=0.0))))
    compare("no walls: no wall code", "rough walls", lambda: rate(cell),
            "the same cell, wall updates skipped", lambda: rate(cell, patch=skip_wall_code))
    compare("neighbour rebuilds only when needed", "rebuild every step", lambda: rate(cell, patch=rebuild_every_step),
            "rebuild when a particle moved skin/2", lambda: rate(cell))
    compare("observables only at output steps", "observables every step",
            lambda: rate(cell, step=every_step_observables), "no observables between output steps",
            lambda: rate(cell, step=at_output))
    compare("[output] dissipation = false", "dissipation = true", lambda: rate(cell),
            "dissipation = false", lambda: rate(replace(cell, output=replace(cell.output, dissipation=False))))
    small = wall_cell(spec["writer_n"], spec, args.cache, engine=engine)
    compare("frames and contact tables only at output steps", "a frame every step",
            lambda: writer_rate(small, 1, spec, engine), "a frame every 100 steps",
            lambda: writer_rate(small, 100, spec, engine))
    results["skips"] = skips
    print(f"\nskipping what a scene does not need (shear cell, {cell.initial.n} particles; the frame-writing row "
          f"{small.initial.n}): CPU time per step of each variant, measured in this run, one Simulation.step at a "
          "time (the writer row: Simulation.run)")
    print(markdown_table(("what is skipped", "slow variant", "ms/step", "fast variant", "ms/step", "speed-up"),
                         [(s["what"], s["slow"], f"{1e3 * s['slow_result']['cpu_s_per_step']:.3f}", s["fast"],
                           f"{1e3 * s['fast_result']['cpu_s_per_step']:.3f}", f"{s['speedup']:.2f}x") for s in skips]))
    results["passed"] = all(r["exponent_ok"] for r in results["systems"].values())
    return results


# =============================================================================== --sweep
#: the N sweep (``--sweep``) and ``--sweep --quick``: sizes (``--sizes`` replaces them), the cached packing
#: tiled to make them (``tile`` disks at ``area_fraction``), timed work per size (at most
#: ``particle_steps``, at least ``min_steps`` steps, in 3 chunks) and warm-up steps (traced for memory).
#: A full chunk is at least 100 steps, the interval of ``Simulation.run``'s checks: each ``run`` call
#: has costs of its own (its first step taken alone, the check, the buffers of a whole-step call),
#: which chunks of 10 steps at 10^6 disks had counted ten times as often as a run does
SWEEP = {
    "full": dict(sizes=(1_000, 10_000, 100_000, 1_000_000), tile=1000, area_fraction=0.85, particle_steps=3e7,
                 min_steps=300, warmup=5, fit=(1e4, 1e6)),
    "quick": dict(sizes=(100, 400), tile=100, area_fraction=0.85, particle_steps=4e4, min_steps=6, warmup=3,
                  fit=(100, 400)),
}


def sweep_scene(n, spec, cache, engine="reference"):
    """About n disks: tiles of the cached jammed periodic packing of ``spec["tile"]`` disks (the
    packing of ``--vs-lammps``: mu = 0.5, e = 0.7, dt = t_c/50, skin 0.3, speed 0.01, refdem's
    default scheme), as close to square as the number of tiles allows, numbered as
    ``spec["numbering"]`` says (default: in layers along x, :func:`bench.scenes.tile_periodic`)."""
    position, diameter, box, _ = dense_packing(spec["tile"], spec["area_fraction"], cache=cache, log=io.StringIO(),
                                               engine=engine)
    tiles = max(1, round(n / spec["tile"]))
    nx = max(d for d in range(1, int(math.isqrt(tiles)) + 1) if tiles % d == 0)
    position, diameter, box = tile_periodic(position, diameter, box, tiles // nx, nx,
                                            numbering=spec.get("numbering", "layers"))
    return dense_scene(position, diameter, box, JAMMED["friction"], speed=JAMMED["speed"])


def sweep_point(scene, spec, engine="reference"):
    """One size of the sweep: memory while building the Simulation and its warm-up steps (tracemalloc
    peak and what is held after, and the growth of the process's maxrss), then CPU seconds per step
    (best of 3 equal chunks, tracemalloc off)."""
    import resource
    import tracemalloc

    from refdem.engine.simulate import Simulation

    n = scene.initial.n
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    tracemalloc.start()
    try:
        sim = Simulation(scene, engine=engine)
        sim.run(spec["warmup"])
        held, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    rss_growth = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - rss_before
    steps = max(spec["min_steps"], int(spec["particle_steps"] / n))
    chunk, times = timed_chunks(sim, steps, 3, cpu)
    per_step = min(times) / chunk
    return {"n": n, "steps": 3 * chunk, "cpu_s_per_step": per_step, "particle_steps_per_s": n / per_step,
            "ns_per_particle_step": 1e9 * per_step / n, "contacts_per_particle": len(sim.contacts) / n,
            "rebuilds": sim.nlist.builds, "peak_bytes": peak, "held_bytes": held, "peak_bytes_per_particle": peak / n,
            "held_bytes_per_particle": held / n, "maxrss_growth_bytes": rss_growth,
            "maxrss_growth_bytes_per_particle": rss_growth / n}


def cmd_sweep(args):
    """``refdem bench throughput --sweep``: M particle-steps/s, cost per particle-step and memory per
    particle against N on one periodic packing; the fitted exponent of the cost per step over
    10^4..10^6 (``cost_exponent``; --quick: over its two sizes; ``passed`` is not set: the sweep
    reports, it does not judge)."""
    given = [f"--{key.replace('_', '-')}" for key in ("steps", "pairs", "refdem_scheme")
             if getattr(args, key, None) is not None]
    if given:
        from refdem.errors import InputError

        raise InputError(f"{', '.join(given)}: only with --vs-lammps")
    spec = dict(SWEEP["quick" if args.quick else "full"], numbering=getattr(args, "numbering", None) or "layers")
    if getattr(args, "sizes", None) is not None:
        spec["sizes"] = tuple(sorted(args.sizes))
    from refdem.engine.simulate import Simulation

    # the kernels compiled or loaded before the first size (not its memory or time): SHORT_RUN steps,
    # so that the whole-step loop is among them
    Simulation(sweep_scene(spec["tile"], spec, args.cache, engine=args.engine), engine=args.engine).run(SHORT_RUN)
    series = []
    for n in spec["sizes"]:
        scene = sweep_scene(n, spec, args.cache, engine=args.engine)
        log(f"refdem bench throughput --sweep: {scene.initial.n} disks")
        series.append(sweep_point(scene, spec, args.engine))
        del scene
    low, high = spec["fit"]
    fitted = [r for r in series if low <= r["n"] <= high]
    exponent = fit_slope([r["n"] for r in fitted], [r["cpu_s_per_step"] for r in fitted])
    local = [fit_slope([a["n"], b["n"]], [a["cpu_s_per_step"], b["cpu_s_per_step"]])
             for a, b in zip(series, series[1:])]
    print(f"N sweep, {args.engine} engine, one core (CPU time, best of 3 chunks): tiles of the cached "
          f"{spec['tile']}-disk jammed periodic packing, numbered {spec['numbering']} (area fraction "
          f"{spec['area_fraction']}, mu = "
          f"{JAMMED['friction']}, e = 0.7, dt = t_c/50, refdem's default scheme); memory over building the "
          f"Simulation and {spec['warmup']} steps: tracemalloc peak and held, and the growth of the process's maxrss")
    print(markdown_table(("N", "steps timed", "ms/step", "M particle-steps/s", "ns/particle-step", "contacts/particle",
                          "peak bytes/particle", "held bytes/particle", "maxrss growth bytes/particle"),
                         [(r["n"], r["steps"], f"{1e3 * r['cpu_s_per_step']:.3f}",
                           f"{r['particle_steps_per_s'] / 1e6:.2f}", f"{r['ns_per_particle_step']:.1f}",
                           f"{r['contacts_per_particle']:.2f}", f"{r['peak_bytes_per_particle']:.0f}",
                           f"{r['held_bytes_per_particle']:.0f}", f"{r['maxrss_growth_bytes_per_particle']:.0f}")
                          for r in series]))
    print(f"\nfitted exponent of the cost per step against N over {low:g}..{high:g} "
          f"({len(fitted)} sizes): {exponent:.3f} (between neighbouring N: {', '.join(f'{x:.2f}' for x in local)})")
    return {"sweep": series, "cost_exponent": exponent, "fit_range": [low, high],
            "fitted_sizes": [r["n"] for r in fitted], "local_exponents": local, "tile": spec["tile"],
            "numbering": spec["numbering"],
            "area_fraction": spec["area_fraction"]}


def skip_wall_code(sim):
    """Make the wall updates (kicks, drift, placing the wall disks, the exact load sums) no-ops: the
    wall rows stay where they are, so the contacts are those of the cell, without the wall code."""
    for name in ("kick", "drift", "place", "damp"):
        setattr(sim.walls, name, lambda *args: None)


def writer_rate(scene, every, spec, engine="reference"):
    """CPU seconds per step while writing a trajectory frame (with its contact table) every ``every`` steps."""
    from refdem.io.h5md import TrajectoryWriter

    steps = max(spec["min_steps"], spec["writer_steps"])
    with tempfile.TemporaryDirectory() as folder:
        scene = replace(scene, output=replace(scene.output, every=every, observe_every=every))
        holder = {}

        def patch(sim):
            holder["writer"] = TrajectoryWriter(Path(folder) / "out.h5", sim)

        def step(sim, k):
            sim.run(k, writer=holder["writer"], final_frame=False)

        try:
            return rate_of(scene, spec, steps=steps, step=step, patch=patch, engine=engine)
        finally:
            holder["writer"].close()


# =============================================================================== --vs-lammps
#: the work of ``--vs-lammps`` and of ``--vs-lammps --quick``: packing sizes; steps of a run (at
#: most ``steps``, at most ``particle_steps`` / N free disks, at least ``min_steps``; ``--steps``
#: sets one number for every case); timed pairs of runs; the rough-wall shear cell (n free disks,
#: width None: the generator's, at most ``cell_prepare_steps`` preparation steps; None: until static)
VS_LAMMPS = {
    "full": dict(sizes=(1_000, 4_000, 16_000), steps=3000, particle_steps=12e6, min_steps=100, pairs=3, cell_n=2000,
                 cell_width=None, cell_prepare_steps=None),
    "quick": dict(sizes=(200,), steps=200, particle_steps=4e4, min_steps=100, pairs=1, cell_n=40, cell_width=8.0,
                  cell_prepare_steps=2000),
}
#: steps of the short runs that measure the first run and the start-up: from the second step on
#: ``Simulation.run`` runs whole steps (refdem.engine.compiled_run), so three steps compile (first run)
#: and load (start-up) every kernel the timed runs use
SHORT_RUN = 3
#: the jammed periodic packing of the comparison (bench/bench_core.py's "jammed" state)
JAMMED = dict(area_fraction=0.85, friction=0.5, speed=0.01)


def cmd_vs_lammps(args):
    """``refdem bench throughput --vs-lammps``: whole-process times of refdem and LAMMPS on the
    same work (the scene exported by ``refdem export lammps``, run by both codes as separate
    processes, alternated in pairs); ``{"skipped": "no lmp"}`` without a LAMMPS binary."""
    from refdem.io.lammps_export import lammps_binary

    lmp = lammps_binary()
    if lmp is None:
        print("refdem bench throughput --vs-lammps: skipped, no LAMMPS binary (lmp or lmp_serial) on PATH")
        return {"skipped": "no lmp"}
    spec = dict(VS_LAMMPS["quick" if args.quick else "full"])
    for key in ("sizes", "pairs"):
        if getattr(args, key, None) is not None:
            spec[key] = getattr(args, key)
    if getattr(args, "steps", None) is not None:
        spec.update(steps=args.steps, particle_steps=math.inf, min_steps=args.steps)
    spec["scheme"] = getattr(args, "refdem_scheme", None) or "twin"
    check_vs_lammps(spec)
    results = {"lammps": lmp, "lammps_version": lammps_version(lmp), "steps": getattr(args, "steps", None),
               "pairs": spec["pairs"], "refdem_scheme": spec["scheme"], "cases": []}
    with tempfile.TemporaryDirectory(prefix="refdem-vs-lammps-") as folder:
        folder = Path(folder)
        env = child_environment(folder / "kernels")
        for label, kind, scene_path in vs_lammps_scenes(spec, args.cache, folder, args.engine):
            log(f"refdem bench throughput --vs-lammps: {label}")
            results["cases"].append(same_work(label, kind, scene_path, folder / scene_path.stem, spec, args.engine,
                                              lmp, env))
    print_vs_lammps(results, args.engine)
    return results


def check_vs_lammps(spec):
    """One-line errors for sizes and steps the comparison cannot run."""
    from refdem.errors import InputError

    for n in spec["sizes"]:
        if n < 2 or (n >= 50_000 and n % 4):
            raise InputError(f"--sizes: {n}: a packing needs at least 2 disks, and from 50000 on a multiple of 4")
    if spec["min_steps"] < 2 or spec["pairs"] < 1:
        raise InputError("--steps must be >= 2 and --pairs >= 1")


def vs_lammps_scenes(spec, cache, folder, engine):
    """(label, kind, scene TOML) of every case: the jammed periodic packings of ``spec["sizes"]``
    (:func:`bench.scenes.dense_packing`, made once and cached in ``cache``; frictional, e = 0.7,
    dt = t_c/50, skin 0.3, no dissipation bookkeeping), then the rough-wall shear cell of
    ``refdem scene shear-cell --n N`` started from its cached prepared packing."""
    from refdem.cli.scene import shear_cell_toml

    from .scenes import cell_arguments, dense_packing, dense_scene_dict, prepared_cell, quiet_scene

    for n in spec["sizes"]:
        position, diameter, box, _ = dense_packing(n, JAMMED["area_fraction"], cache=cache, log=io.StringIO(),
                                                   engine=engine)
        raw = dense_scene_dict(position, diameter, [float(x) for x in box], JAMMED["friction"], speed=JAMMED["speed"])
        raw["name"] = f"jammed-{n}"
        raw["output"] = {"dissipation": False}
        path = folder / f"jammed-{n}.toml"
        path.write_text(quiet_scene(raw, text=None).text)
        yield f"jammed periodic packing, {n} disks", "packing", path
    n = spec["cell_n"]
    packing = prepared_cell(n, spec["cell_width"], cache, spec["cell_prepare_steps"], engine)
    path = folder / f"shear-cell-{n}.toml"
    path.write_text(shear_cell_toml(cell_arguments(n=n, width=spec["cell_width"], from_packing=str(packing))))
    yield f"rough-wall shear cell, {n} free disks", "cell", path


def child_environment(kernel_cache):
    """The environment of the timed processes: one thread each, this refdem and bench first on
    PYTHONPATH, numba's kernel cache in a folder of its own (empty at the start), and Python's
    bytecode caches written and read as a default Python does (without PYTHONDONTWRITEBYTECODE,
    which some shells set: refdem's modules were then compiled from source by every run, about
    0.08 s of its start-up)."""
    import refdem

    root = str(Path(refdem.__file__).resolve().parents[1])
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=path, NUMBA_CACHE_DIR=str(kernel_cache))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def lammps_version(lmp) -> str:
    """The first line of ``lmp -h`` that names the version, or ""."""
    try:
        out = subprocess.run([lmp, "-h"], capture_output=True, text=True, timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        return ""
    return next((line.strip() for line in out.splitlines() if line.startswith("Large-scale")), "")


def timed_process(command, cwd, env, kernel_cache=None):
    """Run ``command`` as a child process: wall seconds (from start to exit), CPU seconds (user +
    system of the child, from ``os.wait4``) and, with ``kernel_cache``, the kernels numba
    compiled and wrote there during the run. A failing run is a RuntimeError with its stderr."""
    before = kernel_files(kernel_cache)
    with tempfile.TemporaryFile() as err:
        start = time.perf_counter()
        child = subprocess.Popen(command, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=err)
        _, status, usage = os.wait4(child.pid, 0)
        wall = time.perf_counter() - start
        child.returncode = os.waitstatus_to_exitcode(status)
        if child.returncode != 0:
            err.seek(0)
            tail = err.read().decode(errors="replace").strip().splitlines()[-3:]
            raise RuntimeError(f"{' '.join(map(str, command))} (in {cwd}) failed, exit status {child.returncode}: "
                               + " / ".join(tail))
    result = {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime}
    if kernel_cache is not None:
        result["kernels_compiled"] = len(kernel_files(kernel_cache) - before)
    return result


def kernel_files(folder) -> set:
    """The compiled-kernel files (``*.nbc``) under numba's cache folder ``folder``."""
    return set() if folder is None or not Path(folder).exists() else set(Path(folder).rglob("*.nbc"))


def same_work(label, kind, scene_path, out_dir, spec, engine, lmp, env):
    """Export one scene with ``refdem export lammps`` and time both codes on it.

    Order: a short run of each (:data:`SHORT_RUN` steps; the first run: numba compiles the kernels
    into the empty cache), a second short run of each (start-up with cached kernels), then ``pairs`` pairs of
    full runs, refdem then LAMMPS. Both codes write a frame at the start and one near the end
    (the last multiple of ``[output].observe_every``); the shear cell also writes the scene's
    observable rows (refdem's observables; LAMMPS's wall stresses and gap, ``walls.dat``)."""
    from refdem.io.lammps_export import export_lammps
    from refdem.io.scene import load_scene

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = load_scene(scene_path)
        n_free = int(np.count_nonzero(scene.initial.wall == 0))
        steps = int(min(spec["steps"], max(spec["min_steps"], round(spec["particle_steps"] / n_free))))
        # frames: at the start and at the last multiple of [output].observe_every (the packings: 1) up to the end
        observe = 1 if kind == "packing" else scene.output.observe_every
        export = export_lammps(scene_path, out_dir, steps=steps, every=max(observe, steps // observe * observe),
                               engine=engine)
    script = export.files["in.lmp"].read_text()
    (out_dir / "in1.lmp").write_text(re.sub(r"^run\s+\d+\s*$", f"run             {SHORT_RUN}", script, flags=re.M))
    twin = "twin.toml"
    if spec.get("scheme") == "default":  # refdem's default time stepping instead of LAMMPS's
        twin = "twin-default.toml"
        text = export.files["twin.toml"].read_text()
        (out_dir / twin).write_text(re.sub(r'^(scheme|dashpot_velocity) = "[a-z-]+"\n', "", text, flags=re.M))
    kernels = Path(env["NUMBA_CACHE_DIR"])

    def refdem_run(n_steps):
        return timed_process([sys.executable, "-m", "refdem", "run", twin, "-o", "refdem.h5", "--steps",
                              str(n_steps), "--quiet", "--force", "--engine", engine], out_dir, env, kernels)

    def lammps_run(script_name):
        result = timed_process([lmp, "-in", script_name, "-log", "log.lammps", "-screen", "none"], out_dir, env)
        result["loop_s"] = lammps_loop_time(out_dir / "log.lammps")
        return result

    first = {"refdem": refdem_run(SHORT_RUN), "lammps": lammps_run("in1.lmp")}
    startup = {"refdem": refdem_run(SHORT_RUN), "lammps": lammps_run("in1.lmp")}
    runs = {"refdem": [], "lammps": []}
    for k in range(spec["pairs"]):
        runs["refdem"].append(refdem_run(steps))
        runs["lammps"].append(lammps_run("in.lmp"))
        log(f"  pair {k + 1}: refdem {runs['refdem'][-1]['wall_s']:.2f} s, LAMMPS {runs['lammps'][-1]['wall_s']:.2f} s")
    case = {"system": label, "kind": kind, "n": export.n, "n_free": n_free, "steps": steps, "dt": export.dt,
            "every": export.every, "observe_every": export.observe_every, "first_run": first, "startup": startup,
            "runs": runs}
    pair = lambda key: [r[key] / l[key] for r, l in zip(runs["refdem"], runs["lammps"])]  # noqa: E731
    case["pair_ratios_wall"], case["pair_ratios_cpu"] = pair("wall_s"), pair("cpu_s")
    case["ratio_wall"], case["ratio_cpu"] = median(case["pair_ratios_wall"]), median(case["pair_ratios_cpu"])
    for code in ("refdem", "lammps"):
        wall = median([r["wall_s"] for r in runs[code]])
        case[code] = {"wall_s": wall, "cpu_s": median([r["cpu_s"] for r in runs[code]]),
                      "particle_steps_per_s": n_free * steps / wall,
                      "startup_wall_s": startup[code]["wall_s"], "first_run_wall_s": first[code]["wall_s"],
                      "first_run_extra_wall_s": first[code]["wall_s"] - startup[code]["wall_s"],
                      "stepping_wall_s": wall - startup[code]["wall_s"]}
    case["refdem"]["kernels_compiled_first_run"] = first["refdem"]["kernels_compiled"]
    case["refdem"]["kernels_compiled_per_cached_run"] = median([r["kernels_compiled"] for r in runs["refdem"]])
    case["lammps"]["loop_s"] = median([r["loop_s"] for r in runs["lammps"]])
    case["ratio_stepping"] = case["refdem"]["stepping_wall_s"] / case["lammps"]["stepping_wall_s"]
    case["final_rms_difference"] = final_difference(out_dir, steps)
    return case


def median(values) -> float:
    return float(np.median(values))


def lammps_loop_time(log_path) -> float:
    """LAMMPS's own "Loop time of T on ..." (the time of its ``run``) from its log, or NaN."""
    found = re.findall(r"^Loop time of ([0-9.eE+-]+)", Path(log_path).read_text(), flags=re.M)
    return float(found[-1]) if found else float("nan")


def final_difference(out_dir, steps):
    """RMS position difference of the free disks between refdem's and LAMMPS's frames at the
    last step both wrote (minimum image along x, and along y when periodic), in mean diameters;
    the step compared. A check that the two codes integrated the same system."""
    from refdem.io.h5md import Trajectory

    frames = parse_dump_frames(out_dir / "dump.lammpstrj")
    with Trajectory(out_dir / "refdem.h5") as traj:
        steps_refdem = list(int(s) for s in traj.steps)
        common = [s for s in frames if s in steps_refdem]
        step = max(common)
        position = traj.position(steps_refdem.index(step))
        free = traj.particle_array("wall") == 0
        diameter = traj.particle_array("diameter")
        size, periodic = np.array(traj.box_size), np.array(traj.periodic, bool)
    delta = position - frames[step]  # the export writes refdem's coordinates as they are
    delta[:, periodic] -= size[periodic] * np.round(delta[:, periodic] / size[periodic])
    rms = float(np.sqrt(np.mean(np.sum(delta[free] ** 2, axis=1))))
    return {"step": step, "rms_mean_diameters": rms / float(np.mean(diameter[free]))}


def parse_dump_frames(path) -> dict:
    """{timestep: positions (N, 2) sorted by id} of a LAMMPS text dump (``dump custom`` with id, x, y)."""
    lines = Path(path).read_text().splitlines()
    frames, k = {}, 0
    while k < len(lines):
        step, count = int(lines[k + 1]), int(lines[k + 3])
        columns = lines[k + 8].split()[2:]
        table = np.array([line.split() for line in lines[k + 9:k + 9 + count]], dtype=float)
        order = np.argsort(table[:, columns.index("id")])
        frames[step] = table[order][:, [columns.index("x"), columns.index("y")]]
        k += 9 + count
    return frames


def print_vs_lammps(results, engine):
    """The per-case tables of ``--vs-lammps`` on stdout."""
    stepping = ("LAMMPS's time stepping (plain, half-step)" if results["refdem_scheme"] == "twin" else
                "refdem's default time stepping")
    print(f"refdem ({engine} engine, {stepping}) against LAMMPS ({results['lammps_version'] or results['lammps']}): "
          f"the same scene, as separate processes on one core each, {results['pairs']} alternated "
          "pairs (median); times are whole-process wall seconds (start-up, reading the input, the run, the output)")
    rows = [(c["system"], c["n_free"], c["steps"], f"{c['refdem']['wall_s']:.2f}", f"{c['lammps']['wall_s']:.2f}",
             f"{c['ratio_wall']:.2f}", f"{c['ratio_cpu']:.2f}", f"{c['refdem']['particle_steps_per_s'] / 1e6:.3g}",
             f"{c['lammps']['particle_steps_per_s'] / 1e6:.3g}", f"{c['ratio_stepping']:.2f}",
             f"{c['final_rms_difference']['rms_mean_diameters']:.1e}") for c in results["cases"]]
    print(markdown_table(("system", "N free", "steps", "refdem wall s", "LAMMPS wall s", "ratio (wall)",
                          "ratio (CPU)", "refdem M particle-steps/s", "LAMMPS M particle-steps/s",
                          "ratio without start-up", "final RMS difference (d)"), rows))
    print(f"\nstart-up (a {SHORT_RUN}-step run with cached kernels) and the first run (a {SHORT_RUN}-step run into an "
          "empty kernel cache), "
          "wall seconds; kernels numba compiled in the first run and in each timed run")
    rows = [(c["system"], f"{c['refdem']['first_run_wall_s']:.2f}", f"{c['refdem']['startup_wall_s']:.2f}",
             f"{c['refdem']['first_run_extra_wall_s']:.2f}", c["refdem"]["kernels_compiled_first_run"],
             f"{c['refdem']['kernels_compiled_per_cached_run']:g}", f"{c['lammps']['first_run_wall_s']:.2f}",
             f"{c['lammps']['startup_wall_s']:.2f}", f"{c['lammps']['loop_s']:.2f}") for c in results["cases"]]
    print(markdown_table(("system", "refdem first run", "refdem start-up", "first-run extra", "kernels compiled (first)",
                          "kernels compiled (timed run)", "LAMMPS first run", "LAMMPS start-up",
                          "LAMMPS loop time"), rows))
