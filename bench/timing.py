"""The timing core: CPU time of equal chunks of steps, the cProfile breakdown of a step, peak memory.

Timings are CPU seconds of this process (:func:`cpu`, :func:`time.process_time`) unless a
``clock`` is given, so that they hold on a shared machine; the best of several equal chunks
is the reported rate (the chunk least disturbed by other processes). ``engine``: as in
:class:`refdem.engine.simulate.Simulation` ("reference" or "compiled").
"""

from __future__ import annotations

import cProfile
import pstats
import time

import numpy as np


def cpu() -> float:
    """CPU seconds of this process (:func:`time.process_time`)."""
    return time.process_time()


def breakdown_functions():
    """The functions whose cumulative time makes the per-step breakdown: (owner, name, label)."""
    from refdem.engine import boundary, forces, integrate, neighbours, simulate

    return (
        (forces, "evaluate_contacts", "contact law over candidate pairs (evaluate_contacts)"),
        (forces, "particle_sums", "per-particle force/torque sums (particle_sums)"),
        (forces, "dashpot_work", "dashpot work (dashpot_work)"),
        (forces, "particle_dissipation", "per-particle dissipation (particle_dissipation)"),
        (neighbours.VerletList, "needs_rebuild", "rebuild test (needs_rebuild)"),
        (neighbours.VerletList, "build", "neighbour-list build (VerletList.build)"),
        (forces, "pair_cache", "pair constants + spring carry-over (pair_cache)"),
        (integrate, "kick", "kicks (kick)"),
        (integrate, "kick_rotation", "rotation kicks (kick_rotation)"),
        (integrate, "drift", "drift"),
        (integrate, "predicted_velocity", "predicted velocity"),
        (integrate, "predicted_omega", "predicted omega"),
        (boundary.Box, "wrap", "periodic wrap (Box.wrap)"),
        (simulate.Simulation, "check_finite", "NaN check (check_finite)"),
    )


def profile_run(sim, steps):
    """cProfile of ``sim.run(steps)``: (pstats.Stats, wall seconds)."""
    profiler = cProfile.Profile()
    t0 = time.perf_counter()
    profiler.enable()
    sim.run(steps)
    profiler.disable()
    return pstats.Stats(profiler), time.perf_counter() - t0


def breakdown(stats, steps):
    """Cumulative milliseconds per step of the breakdown functions (none of them calls another)
    and the rest of ``Simulation.run``, and the profiled total per step."""
    by_name = {}
    for (filename, _, name), (_, _, tottime, cumtime, _) in stats.stats.items():
        if "refdem" in filename:
            by_name[name] = by_name.get(name, 0.0) + cumtime
    total = by_name.get("run", 0.0) / steps
    parts = {label: by_name[name] / steps for _, name, label in breakdown_functions() if name in by_name}
    parts["rest (Python glue in step/run, small arrays)"] = max(total - sum(parts.values()), 0.0)
    return total, parts


def timed_chunks(sim, steps, repeats=3, clock=cpu, step=None):
    """Seconds of ``repeats`` equal chunks of ``steps // repeats`` steps (``step(sim, k)`` runs k steps)."""
    chunk = max(1, steps // repeats)
    times = []
    for _ in range(repeats):
        t0 = clock()
        if step is None:
            sim.run(chunk)
        else:
            step(sim, chunk)
        times.append(clock() - t0)
    return chunk, times


def measure_throughput(scene, steps, warmup, profile_steps, repeats=3, clock=time.perf_counter, engine="reference"):
    """Time ``steps`` steps in ``repeats`` equal chunks after ``warmup`` steps; the rate of the
    fastest chunk is the reported one (the least disturbed by other processes), the mean is kept
    too; plus a cProfile breakdown from a further run (ms per step by function)."""
    from refdem.engine.simulate import Simulation

    sim = Simulation(scene, engine=engine)
    sim.run(warmup)
    contacts0 = len(sim.contacts)
    builds0 = sim.nlist.builds
    chunk, times = timed_chunks(sim, steps, repeats, clock)
    n = scene.n
    steps = chunk * repeats
    out = {"n": n, "steps": steps, "chunk_seconds": times, "particle_steps_per_s": n * chunk / min(times),
           "particle_steps_per_s_mean": n * steps / sum(times), "ms_per_step": 1e3 * min(times) / chunk,
           "contacts_per_particle_start": contacts0 / n, "contacts_per_particle_end": len(sim.contacts) / n,
           "candidate_pairs_per_particle": len(sim.cache.pair_i) / n, "rebuilds": sim.nlist.builds - builds0,
           "sliding_fraction_end": float(np.mean(sim.contacts.sliding)) if len(sim.contacts) else 0.0}
    if profile_steps:
        stats, profiled_wall = profile_run(sim, profile_steps)
        per_step, parts = breakdown(stats, profile_steps)
        out.update(profiled_ms_per_step=1e3 * profiled_wall / profile_steps,
                   breakdown_ms_per_step={k: 1e3 * v for k, v in parts.items()})
    return out


def peak_memory(scene, steps=10, engine="reference"):
    """tracemalloc peak (bytes) of building the Simulation of ``scene`` and running ``steps`` steps
    (numpy reports its buffers to tracemalloc), and the bytes still held at the end."""
    import tracemalloc

    from refdem.engine.simulate import Simulation

    tracemalloc.start()
    try:
        sim = Simulation(scene, engine=engine)
        sim.run(steps)
        held, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak, held
