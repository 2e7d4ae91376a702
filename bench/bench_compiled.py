"""Throughput of the compiled (numba) force path against the numpy reference, in one run.

    /tmp/venv/bin/python bench/bench_compiled.py [--large] [--json FILE]

For each dense periodic packing of ``bench/bench_core.py`` ("jammed": area fraction 0.85,
initial speed 0.01; "gas": 0.80, speed 1), N = 10^3 and 10^4 (and 10^5 with ``--large``),
frictional (mu = 0.5) and frictionless, and both integration schemes (``[time] scheme``:
refdem's default "resolved" first, then "plain"; both with the predicted dashpot
velocity), two simulations of the same scene run side by side: ``Simulation(scene)`` with
refdem's numpy functions and ``Simulation(scene, engine="compiled")`` with those of
:mod:`refdem.engine.compiled`, one ``Simulation.step`` at a time (``whole_steps = False``: the
steps in one compiled call are timed by ``bench/bench_whole_step.py``).

After ``--warmup`` steps each (which also compiles or loads the kernels), the two are timed
in alternating chunks of ``Simulation.run`` (``--repeats`` chunks each, CPU time of the
process, ``time.process_time``); the best chunk of each gives particle-steps/s and the
ratio, so both numbers come from the same minutes of a shared machine. At the end the two
simulations must be bit-identical (same steps from the same state): state, contact table
(with the sub-step events), pair cache; checked and reported. Then one more compiled chunk
runs under cProfile: the time per step by function, to show what remains (neighbour list,
kicks, the reference's event sums, Python glue), and the compiled kernel and its pass 1
alone are timed on the final state.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import sys
import time
from dataclasses import replace
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import refdem  # noqa: E402
from bench.provenance import machine  # noqa: E402
from bench.report import identical, markdown_table  # noqa: E402
from bench.scenes import dense_packing, dense_scene  # noqa: E402
from refdem.engine import compiled  # noqa: E402

#: (label, area fraction, initial speed), the states of bench_core.py
STATES = (("jammed", 0.85, 0.01), ("gas", 0.80, 1.0))


#: [time] schemes measured, refdem's default first (the plain scheme with the predicted dashpot)
SCHEMES = ("resolved", "plain")


def with_scheme(scene, scheme):
    """The scene with ``[time] scheme`` set."""
    return replace(scene, time=replace(scene.time, scheme=scheme))


def timed(sim, steps):
    t0 = time.process_time()
    sim.run(steps)
    return time.process_time() - t0


#: rows of the profile breakdown: (label, [(file suffix, function name), ...])
#: compiled kernels are leaves (their time is spent in machine code); the other rows are
#: top-level functions that do not call each other
PROFILE_ROWS = (
    ("compiled kernel: pass 1 (candidate pairs) + pass 2 (touching pairs) + history + events (evaluate)",
     [("compiled.py", "evaluate")]),
    ("compiled per-particle sums (_particle_sums)", [("compiled.py", "_particle_sums")]),
    ("compiled dashpot work (_dashpot_work)", [("compiled.py", "dashpot_work_loop")]),
    ("compiled work of the sub-step corrections (_event_work)", [("compiled.py", "_event_work")]),
    ("compiled dissipation per particle (_particle_dissipation)", [("compiled.py", "_particle_dissipation")]),
    ("wrappers: arguments, ContactTable, events (compiled.py, Python)",
     [("compiled.py", "evaluate_contacts"), ("compiled.py", "particle_sums"), ("compiled.py", "dashpot_work"),
      ("compiled.py", "particle_dissipation"), ("compiled.py", "event_work"), ("compiled.py", "_box_arguments"),
      ("compiled.py", "_event_table"), ("compiled.py", "get"), ("compiled.py", "__call__")]),
    ("rebuild test (VerletList.needs_rebuild, compiled _largest_squared_displacement)",
     [("neighbours.py", "needs_rebuild")]),
    ("neighbour-list build + pair constants (build, pair_cache)",
     [("neighbours.py", "build"), ("forces.py", "pair_cache")]),
    ("kicks (compiled _kick, _kick_rotation)", [("compiled_step.py", "_kick"), ("compiled_step.py", "_kick_rotation")]),
    ("drift (compiled _drift)", [("compiled_step.py", "_drift")]),
    ("predicted velocity / omega (compiled)", [("compiled_step.py", "_predicted_velocity"),
                                               ("compiled_step.py", "_predicted_omega")]),
    ("periodic wrap (compiled _wrap)", [("compiled_step.py", "_wrap")]),
    ("NaN check (check_finite)", [("simulate.py", "check_finite")]),
)
#: rows measured by self time (the wrappers: their kernels and numpy calls are rows of their own)
SELF_TIME_ROWS = {"wrappers: arguments, ContactTable, events (compiled.py, Python)"}


def profile_breakdown(sim, steps):
    """ms per step by PROFILE_ROWS for ``steps`` compiled steps under cProfile, plus the rest."""
    profiler = cProfile.Profile(time.process_time)
    profiler.enable()
    sim.run(steps)
    profiler.disable()
    stats = pstats.Stats(profiler).stats
    total = sum(tottime for (_, _, _), (_, _, tottime, _, _) in stats.items()) / steps
    rows = {}
    for label, functions in PROFILE_ROWS:
        value = 0.0
        for (filename, _, name), (_, _, tottime, cumtime, _) in stats.items():
            if (Path(filename).name, name) in [(Path(f).name, n) for f, n in functions] and "refdem" in filename:
                value += tottime if label in SELF_TIME_ROWS else cumtime
        rows[label] = 1e3 * value / steps
    rows["rest (Python glue of step/run, small numpy calls)"] = max(1e3 * total - sum(rows.values()), 0.0)
    return 1e3 * total, rows


def _pass_one(frictional, lees_edwards):
    """A kernel of pass 1 alone, compiled for the flags of the run (as the evaluation compiles it)."""

    def run(pair_i, pair_j, position, reach, spring, size_x, size_y, periodic_x, periodic_y, offset, rows, sep_x,
            sep_y, image, capacity, gone, now):
        return compiled._touching_pairs(pair_i, pair_j, position, reach, spring, frictional, size_x, size_y,
                                        periodic_x, periodic_y, lees_edwards, offset, rows, sep_x, sep_y, image,
                                        capacity, gone, now)

    return numba.njit(fastmath=False, error_model="numpy", boundscheck=False)(run)


def pass_split(sim, calls=20, repeats=5):
    """CPU ms of the compiled force evaluation on the current state of ``sim`` (a copy of its
    pair cache), called directly: the whole of ``evaluate_contacts`` and pass 1 alone (best of
    ``repeats`` x ``calls``); the difference is pass 2, the history, the events and the wrapper."""
    import copy

    s, law = sim.state, sim.law
    frictional = sim.frictional
    omega = s.omega if frictional else None
    dashpot_v = s.velocity + 0.5 * sim.dt * s.force / s.mass[:, None]
    dashpot_w = s.omega + 0.5 * sim.dt * s.torque / s.inertia if frictional else None
    cache = copy.deepcopy(sim.cache)
    box_args = compiled._box_arguments(sim.box, s.time)
    m = len(cache.pair_i) + 1
    rows, real, now = np.empty((2, m), np.int64), np.empty((3, m)), np.empty(m, np.bool_)
    spring = cache.spring.copy()
    first = _pass_one(frictional, box_args[4])

    def pass_one():
        return first(cache.pair_i, cache.pair_j, s.position, cache.reach, spring, *box_args[:4], box_args[5],
                     rows[0], real[0], real[1], real[2], m, rows[1], now)

    def evaluation():
        return compiled.evaluate_contacts(sim.box, s.position, s.velocity, omega, s.radius, cache, law, sim.dt,
                                          s.time, dashpot_v, dashpot_w, resolved=sim.resolved)

    out = {}
    for label, function in (("pass 1", pass_one), ("evaluate_contacts", evaluation)):
        held = [function()]
        best = float("inf")
        for _ in range(repeats):
            t0 = time.process_time()
            for _ in range(calls):
                held[0] = function()  # held until the next call, like a contact table between steps
            best = min(best, (time.process_time() - t0) / calls)
        out[label] = 1e3 * best
    return out


def measure(scene, steps, warmup, repeats, profile_steps):
    """Reference and compiled runs of ``scene``, timed in alternating chunks."""
    ref = refdem.Simulation(scene, engine="reference")
    t0 = time.process_time()
    fast = refdem.Simulation(scene, engine="compiled")
    fast.whole_steps = False  # the force functions one step at a time (bench/bench_whole_step.py: whole steps)
    first_call = time.process_time() - t0  # includes compiling or loading the kernels on first use
    timed(ref, warmup)
    timed(fast, warmup)
    chunk = max(1, steps // repeats)
    ref_times, fast_times = [], []
    contacts0 = len(ref.contacts)
    for _ in range(repeats):
        ref_times.append(timed(ref, chunk))
        fast_times.append(timed(fast, chunk))
    same = identical(ref, fast)
    n = scene.n
    out = {
        "n": n, "scheme": scene.time.scheme,
        "steps_timed": chunk * repeats, "chunk_steps": chunk, "warmup_steps": warmup,
        "reference_chunk_cpu_seconds": ref_times, "compiled_chunk_cpu_seconds": fast_times,
        "reference_particle_steps_per_s": n * chunk / min(ref_times),
        "compiled_particle_steps_per_s": n * chunk / min(fast_times),
        "speedup_best": min(ref_times) / min(fast_times), "speedup_mean": sum(ref_times) / sum(fast_times),
        "reference_ms_per_step": 1e3 * min(ref_times) / chunk, "compiled_ms_per_step": 1e3 * min(fast_times) / chunk,
        "bit_identical": same, "first_compiled_construction_cpu_seconds": first_call,
        "contacts_per_particle_start": contacts0 / n, "contacts_per_particle_end": len(ref.contacts) / n,
        "candidate_pairs_per_particle": len(ref.cache.pair_i) / n,
        "events_end": 0 if ref.contacts.events is None else len(ref.contacts.events),
        "sliding_fraction_end": float(np.mean(ref.contacts.sliding)) if len(ref.contacts) else 0.0,
    }
    total, rows = profile_breakdown(fast, profile_steps)
    out.update(profiled_compiled_ms_per_step=total, compiled_breakdown_ms_per_step=rows,
               passes_ms_direct=pass_split(fast))
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--large", action="store_true", help="also N = 10^5")
    parser.add_argument("--sizes", type=int, nargs="+", help="particle numbers (default 1000 10000 [100000])")
    parser.add_argument("--states", nargs="+", choices=[s[0] for s in STATES], default=["jammed", "gas"])
    parser.add_argument("--schemes", nargs="+", choices=SCHEMES, default=list(SCHEMES),
                        help="[time] schemes (default: resolved plain)")
    parser.add_argument("--friction", type=float, nargs="+", default=[0.5, 0.0], help="mu (default 0.5 0.0)")
    parser.add_argument("--particle-steps", type=float, default=1e7, help="timed work per run (default 1e7)")
    parser.add_argument("--min-steps", type=int, default=300, help="timed steps per run at least (default 300)")
    parser.add_argument("--warmup", type=int, default=500, help="steps before timing (default 500)")
    parser.add_argument("--repeats", type=int, default=3, help="timed chunks per run (default 3)")
    parser.add_argument("--cache", default="/tmp", help="directory of the cached packings (bench_core.py)")
    parser.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    if not compiled.available():
        raise SystemExit("numba is not installed: nothing to compare (pip install numba)")
    sizes = args.sizes or ([1000, 10_000] + ([100_000] if args.large else []))
    t_start = time.perf_counter()
    results = []
    for label, phi, speed in STATES:
        if label not in args.states:
            continue
        for n in sizes:
            position, diameter, box, info = dense_packing(n, phi, cache=args.cache)
            for friction in args.friction:
                for scheme in args.schemes:
                    scene = with_scheme(dense_scene(position, diameter, box, friction, speed=speed), scheme)
                    steps = max(args.min_steps, int(args.particle_steps / n))
                    r = measure(scene, steps, args.warmup, args.repeats, profile_steps=max(100, steps // 5))
                    r.update(state=label, area_fraction=phi, speed=speed, friction=friction)
                    results.append(r)
                    print(f"  {label} n={n} mu={friction} {scheme}: reference "
                          f"{r['reference_particle_steps_per_s'] / 1e6:.2f}, compiled "
                          f"{r['compiled_particle_steps_per_s'] / 1e6:.2f} M particle-steps/s "
                          f"(x{r['speedup_best']:.2f}), bit-identical: {r['bit_identical']}", file=sys.stderr,
                          flush=True)
    rows = [(r["state"], r["n"], r["friction"], r["scheme"], f"{r['reference_particle_steps_per_s'] / 1e6:.2f}",
             f"{r['compiled_particle_steps_per_s'] / 1e6:.2f}", f"{r['speedup_best']:.2f}", f"{r['speedup_mean']:.2f}",
             f"{r['reference_ms_per_step']:.3f}", f"{r['compiled_ms_per_step']:.3f}",
             f"{r['contacts_per_particle_end']:.2f}", r["events_end"], r["steps_timed"],
             "yes" if r["bit_identical"] else "NO")
            for r in results]
    print(f"Simulation.run, one core, CPU time, best of {args.repeats} alternating chunks after {args.warmup} "
          f"warm-up steps; e 0.7, dt = t_c/50, skin 0.3, predicted dashpot velocity; "
          + "; ".join(f"{label}: phi {phi}, initial speed {speed}" for label, phi, speed in STATES))
    print(markdown_table(
        ("state", "N", "mu", "scheme", "reference M particle-steps/s", "compiled M particle-steps/s",
         "speed-up (best)", "speed-up (mean)", "reference ms/step", "compiled ms/step", "contacts/particle",
         "events (last step)", "steps", "bit-identical"),
        rows))
    labels = list(results[0]["compiled_breakdown_ms_per_step"])
    print("\ncompiled run under cProfile: ms per step by part (CPU time; the profiler adds some overhead)")
    header = ["part"] + [f"{r['state']} {r['n']} mu={r['friction']} {r['scheme']}" for r in results]
    body = [[label] + [f"{r['compiled_breakdown_ms_per_step'][label]:.3f}" for r in results] for label in labels]
    body.append(["total (profiled)"] + [f"{r['profiled_compiled_ms_per_step']:.3f}" for r in results])
    for part, what in (("evaluate_contacts", "kernel and wrapper"),
                       ("pass 1", "candidate pairs: minimum image, distance test, ended springs")):
        body.append([f"*{part} alone ({what}; called directly)*"]
                    + [f"{r['passes_ms_direct'][part]:.3f}" for r in results])
    print(markdown_table(header, body))
    if not all(r["bit_identical"] for r in results):
        print("\nERROR: a compiled run differs from the reference", file=sys.stderr)
    if args.json:
        payload = {"compiled": results, "command": " ".join(["bench/bench_compiled.py", *sys.argv[1:]]),
                   "machine": machine(), "refdem": refdem.__version__, "numba": compiled.numba.__version__,
                   "seconds": time.perf_counter() - t_start}
        args.json.write_text(json.dumps(payload, indent=1, default=float))
    return 0 if all(r["bit_identical"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
