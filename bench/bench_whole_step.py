"""Whole steps in one compiled call against one ``Simulation.step`` at a time (docs/compiled.md section 6).

    PYTHONPATH=. python bench/bench_whole_step.py [--sizes 500,4000] [--steps 3000] [--repeats 5] [--json FILE]

For each N, the jammed periodic packing of ``refdem bench throughput --vs-lammps`` (area fraction
0.85, mu = 0.5, e = 0.7, dt = t_c/50, skin 0.3, initial speed 0.01, the resolved scheme, energy
bookkeeping on; :func:`bench.scenes.dense_packing`, cached in ``--cache``) runs in two
simulations with the compiled engine side by side: ``whole_steps = False`` (one
``Simulation.step`` at a time, each line a call of a compiled loop) and ``True`` (the default:
the steps of ``Simulation.run`` between outputs in one compiled call,
:mod:`refdem.engine.compiled_run`). After ``--warmup`` steps each (the first compiles the
kernels), alternating chunks of ``Simulation.run(--steps)``, CPU time; the best chunk of each
gives ms per step and the ratio. Then the two must be bit-identical (state, forces, contact
table, pair cache: ``bench.report.identical``).
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import refdem  # noqa: E402
from bench.provenance import machine  # noqa: E402
from bench.report import identical, json_default, markdown_table  # noqa: E402
from bench.scenes import dense_packing, dense_scene  # noqa: E402

#: the jammed packing of --vs-lammps (bench/throughput.py JAMMED)
AREA_FRACTION, FRICTION, SPEED = 0.85, 0.5, 0.01


def timed(sim, steps):
    t0 = time.process_time()
    sim.run(steps)
    return time.process_time() - t0


def measure(n, args):
    position, diameter, box, _ = dense_packing(n, AREA_FRACTION, cache=args.cache, log=io.StringIO(),
                                               engine="compiled")
    scene = dense_scene(position, diameter, box, FRICTION, speed=SPEED)
    sims = {}
    for name, whole in (("one step at a time", False), ("whole steps", True)):
        sim = refdem.Simulation(scene, engine="compiled")
        sim.whole_steps = whole
        sim.run(args.warmup)
        sims[name] = sim
    times = {name: [] for name in sims}
    for _ in range(args.repeats):
        for name, sim in sims.items():
            times[name].append(timed(sim, args.steps))
    best = {name: min(t) / args.steps for name, t in times.items()}
    a, b = sims.values()
    return {"n": scene.initial.n, "cpu_s_per_step": best,
            "particle_steps_per_s": {k: scene.initial.n / v for k, v in best.items()},
            "speedup": best["one step at a time"] / best["whole steps"], "rebuilds": b.nlist.builds,
            "bit_identical": identical(a, b)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="500,4000", help="disks of the packings, comma-separated (default 500,4000)")
    parser.add_argument("--steps", type=int, default=3000, help="timed steps per chunk (default 3000)")
    parser.add_argument("--repeats", type=int, default=5, help="timed chunks of each variant (default 5)")
    parser.add_argument("--warmup", type=int, default=300, help="steps before timing (default 300)")
    parser.add_argument("--cache", default="/tmp", help="folder of the cached packings (default /tmp)")
    parser.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    cases = [measure(int(n), args) for n in args.sizes.split(",")]
    print(f"jammed periodic packings, compiled engine; best of {args.repeats} alternating chunks of {args.steps} "
          "steps (CPU time)")
    print(markdown_table(("N", "one step at a time: ms/step", "whole steps: ms/step", "speed-up",
                          "whole steps: M particle-steps/s", "bit-identical"),
                         [(c["n"], f"{1e3 * c['cpu_s_per_step']['one step at a time']:.4f}",
                           f"{1e3 * c['cpu_s_per_step']['whole steps']:.4f}", f"{c['speedup']:.2f}",
                           f"{c['particle_steps_per_s']['whole steps'] / 1e6:.2f}", c["bit_identical"])
                          for c in cases]))
    if args.json:
        args.json.write_text(json.dumps({"cases": cases, "steps_per_chunk": args.steps, "repeats": args.repeats,
                                         "command": "python bench/bench_whole_step.py " + " ".join(
                                             argv if argv is not None else sys.argv[1:]),
                                         "machine": machine()}, indent=1, default=json_default))
    return 0 if all(c["bit_identical"] for c in cases) else 1


if __name__ == "__main__":
    sys.exit(main())
