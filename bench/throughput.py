"""``refdem bench throughput``: particle-steps per second and memory per particle against N.

Two systems on one core: the rough-wall shear cell (tiles of a prepared small cell along
x) and a Lees-Edwards box (tiles of a dense periodic packing), N free disks from 10^3 to
10^5; CPU seconds per step (best of 3 chunks after a warm-up), the fitted cost exponent
(log time per step against log N; it must stay <= 1.1) and the tracemalloc peak and held
bytes per particle; then the speed-ups of skipping what a scene does not need (ratios of
CPU time per step measured in the same run).
"""

from __future__ import annotations

import io
import math
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from .report import fit_slope, log, markdown_table
from .scenes import cell_scene, dense_packing, dense_scene, prepared_cell, tile_periodic, tiled_cell
from .timing import cpu, peak_memory, timed_chunks

#: the sizes and work of the full run and of ``--quick`` (writer_steps: timed steps of the frame-writing rows)
THROUGHPUT = {
    "full": dict(sizes=(1_000, 10_000, 100_000), cell_n=256, cell_width=27.0, cell_prepare_steps=None,
                 le_tile=1000, particle_steps=1e7, min_steps=150, warmup=100, skip_n=10_000, writer_n=1_000,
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


def rate_of(scene, spec, steps=None, step=None, patch=None, engine="reference"):
    """Best-of-3 CPU seconds per step of ``scene`` after warm-up (``patch(sim)`` applied first;
    ``step(sim, k)`` runs k steps, default ``sim.run``), and particle-steps/s of the free disks."""
    from refdem.simulate import Simulation

    sim = Simulation(scene, engine=engine)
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
    """The throughput benchmark of ``args`` (quick, cache, engine); ``passed``: every cost exponent <= 1.1."""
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
        return rate_of(scene, spec, engine=engine, **options)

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
          f"{small.initial.n}): CPU time per step of each variant, measured in this run")
    print(markdown_table(("what is skipped", "slow variant", "ms/step", "fast variant", "ms/step", "speed-up"),
                         [(s["what"], s["slow"], f"{1e3 * s['slow_result']['cpu_s_per_step']:.3f}", s["fast"],
                           f"{1e3 * s['fast_result']['cpu_s_per_step']:.3f}", f"{s['speedup']:.2f}x") for s in skips]))
    results["passed"] = all(r["exponent_ok"] for r in results["systems"].values())
    return results


def skip_wall_code(sim):
    """Make the wall updates (kicks, drift, placing the wall disks, the exact load sums) no-ops: the
    wall rows stay where they are, so the contacts are those of the cell, without the wall code."""
    for name in ("kick", "drift", "place", "damp"):
        setattr(sim.walls, name, lambda *args: None)


def writer_rate(scene, every, spec, engine="reference"):
    """CPU seconds per step while writing a trajectory frame (with its contact table) every ``every`` steps."""
    from refdem.io_h5md import TrajectoryWriter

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
