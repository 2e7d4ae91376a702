"""The per-step glue of the compiled engine, compiled and not, in one run (docs/performance.md, docs/compiled.md).

    PYTHONPATH=. python bench/bench_step.py [--n 4000] [--steps 3000] [--repeats 5] [--json FILE]

The jammed periodic packing of ``refdem bench throughput --vs-lammps`` (N bidisperse disks,
area fraction 0.85, mu = 0.5, e = 0.7, dt = t_c/50, skin 0.3, initial speed 0.01, refdem's
default ``[time] scheme``; :func:`bench.scenes.dense_packing`, cached in ``--cache``), two
simulations with the compiled force functions side by side:

* **before**: ``sim.loops`` = :class:`refdem.engine.simulate.ReferenceLoops` (the kicks, drift, box
  wrap and rebuild test of the reference engine: numpy calls from Python);
* **after**: ``sim.loops`` = :class:`refdem.engine.compiled_step.CompiledLoops` (what
  ``engine="compiled"`` uses: those four as compiled loops, no allocation).

After ``--warmup`` steps each, they are timed in alternating chunks (CPU time of the
process, ``time.process_time``), ``--repeats`` chunks each; the best chunk of each gives
particle-steps/s and the ratio after/before. Then the two must be bit-identical (state, forces,
contact table, pair cache: ``bench.report.identical``); and one more chunk of each runs under
cProfile: milliseconds per step of each line of ``Simulation.step`` (cumulative times; cProfile
adds its own cost per Python call).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import refdem  # noqa: E402
from bench.provenance import machine  # noqa: E402
from bench.report import identical, json_default, markdown_table  # noqa: E402
from bench.scenes import dense_packing, dense_scene  # noqa: E402
from refdem.engine.compiled_step import CompiledLoops  # noqa: E402
from refdem.engine.simulate import ReferenceLoops  # noqa: E402

#: the jammed packing of --vs-lammps (bench/throughput.py JAMMED)
AREA_FRACTION, FRICTION, SPEED = 0.85, 0.5, 0.01

#: rows of the profile: (label, Simulation methods whose cumulative time makes the row)
PROFILE_ROWS = (
    ("kicks, both halves (Simulation.kick: integrate or compiled loops, the boundaries' kick hooks)", ("kick",)),
    ("drift (Simulation.drift)", ("drift",)),
    ("place + wrap (Simulation.apply_boundaries)", ("apply_boundaries",)),
    ("rebuild test and rebuilds (Simulation.update_neighbours)", ("update_neighbours",)),
    ("force pass: contact law, sums, events, predicted velocities (Simulation._compute_forces)",
     ("_compute_forces",)),
    ("dashpot work and dissipation (Simulation._account_dissipation)", ("_account_dissipation",)),
    ("stage bookkeeping (StageDriver.after_step)", ("after_step",)),
)


def timed(sim, steps):
    t0 = time.process_time()
    sim.run(steps)
    return time.process_time() - t0


def profile(sim, steps):
    """(ms per step of sim.run under cProfile, {row: ms per step}) for ``steps`` steps."""
    profiler = cProfile.Profile(time.process_time)
    profiler.enable()
    sim.run(steps)
    profiler.disable()
    stats = pstats.Stats(profiler).stats
    cumulative = {}
    for (filename, _, name), (_, _, _, cumtime, _) in stats.items():
        if filename.endswith("simulate.py") or (filename.endswith("drivers.py") and name == "after_step"):
            cumulative[name] = cumulative.get(name, 0.0) + cumtime
    total = 1e3 * cumulative.get("run", 0.0) / steps  # Simulation.run (RunDriver.run is inside it)
    rows = {label: 1e3 * sum(cumulative.get(name, 0.0) for name in names) / steps for label, names in PROFILE_ROWS}
    # the closing place (apply_boundaries holds the other call)
    rows["place after the closing kick (Simulation.place, one of its two calls)"] = \
        1e3 * cumulative.get("place", 0.0) / steps / 2
    rows["rest: run loop, step, progress, instability checks"] = max(total - sum(rows.values()), 0.0)
    return total, rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=4000, help="disks of the jammed periodic packing (default 4000)")
    parser.add_argument("--steps", type=int, default=3000, help="timed steps per chunk (default 3000)")
    parser.add_argument("--repeats", type=int, default=5, help="timed chunks of each variant (default 5)")
    parser.add_argument("--warmup", type=int, default=300, help="steps before timing (default 300)")
    parser.add_argument("--profile-steps", type=int, default=1000, help="steps of each profiled chunk (default 1000)")
    parser.add_argument("--cache", default="/tmp", help="folder of the cached packings (default /tmp)")
    parser.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = parser.parse_args(argv)

    position, diameter, box, _ = dense_packing(args.n, AREA_FRACTION, cache=args.cache, log=io.StringIO(),
                                               engine="compiled")
    scene = dense_scene(position, diameter, box, FRICTION, speed=SPEED)
    variants = {"before": ReferenceLoops, "after": CompiledLoops}
    sims = {}
    for name, loops in variants.items():
        sim = refdem.Simulation(scene, engine="compiled")
        sim.loops = loops()
        sim.whole_steps = False  # this benchmark is about the lines of Simulation.step (whole steps: bench_whole_step.py)
        sim.run(args.warmup)
        sims[name] = sim
    times = {name: [] for name in variants}
    for _ in range(args.repeats):
        for name, sim in sims.items():
            times[name].append(timed(sim, args.steps))
    n = scene.initial.n
    best = {name: min(t) / args.steps for name, t in times.items()}
    a, b = sims["before"], sims["after"]
    same = identical(a, b)
    profiles = {name: profile(sim, args.profile_steps) for name, sim in sims.items()}
    results = {
        "n": n, "steps_per_chunk": args.steps, "repeats": args.repeats, "warmup": args.warmup,
        "contacts_per_particle": len(b.contacts) / n, "rebuilds": {k: s.nlist.builds for k, s in sims.items()},
        "cpu_s_per_step": best, "particle_steps_per_s": {k: n / v for k, v in best.items()},
        "speedup": best["before"] / best["after"], "bit_identical": bool(same),
        "profile_ms_per_step": {k: {"total": p[0], "rows": p[1]} for k, p in profiles.items()},
        "command": "python bench/bench_step.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": machine(),
    }
    print(f"jammed periodic packing, {n} disks, {results['contacts_per_particle']:.2f} contacts per particle, "
          f"compiled force functions; best of {args.repeats} alternating chunks of {args.steps} steps (CPU time)")
    print(markdown_table(("per-step loops", "ms/step", "M particle-steps/s"),
                         [(f"{k} ({variants[k].__name__})", f"{1e3 * v:.4f}", f"{n / v / 1e6:.2f}")
                          for k, v in best.items()]))
    print(f"\nratio after/before (speed-up): {results['speedup']:.3f}; bit-identical: {same}")
    print(f"\nprofile (cProfile, {args.profile_steps} steps each, ms per step, cumulative):")
    labels = [label for label in profiles["before"][1]]
    print(markdown_table(("line of the step", "before", "after"),
                         [(label, f"{profiles['before'][1][label]:.4f}", f"{profiles['after'][1][label]:.4f}")
                          for label in labels]
                         + [("total under the profiler", f"{profiles['before'][0]:.4f}",
                             f"{profiles['after'][0]:.4f}")]))
    if args.json:
        args.json.write_text(json.dumps(results, indent=1, default=json_default))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
