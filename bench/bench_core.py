"""Accuracy and speed of the refdem core engine (contact law, velocity Verlet, neighbour list).

Every number in ``docs/physics.md`` and ``docs/performance.md`` ("Core engine") comes from one
of these subcommands (run from the repository root)::

    /tmp/venv/bin/python bench/bench_core.py collisions [--phases 16] [--json FILE]
    /tmp/venv/bin/python bench/bench_core.py stability  [--json FILE]
    /tmp/venv/bin/python bench/bench_core.py energy     [--json FILE]
    /tmp/venv/bin/python bench/bench_core.py throughput [--large] [--json FILE]
    /tmp/venv/bin/python bench/bench_core.py profile    [--n 10000] [--lines]
    /tmp/venv/bin/python bench/bench_core.py micro      [--n 10000] [--json FILE]
    /tmp/venv/bin/python bench/bench_core.py skin       [--n 10000] [--json FILE]
    /tmp/venv/bin/python bench/bench_core.py locality   [--n 100000] [--state jammed] [--json FILE]

Units are the scenes' (small diameter 1, density 1 = mass per area, kn = force per length).

* ``collisions``: head-on binary collisions of two unit disks (relative speed 1) against the
  exact solution of the linear spring-dashpot (``refdem.engine.contact``). For each scheme
  (``[time].dashpot_velocity`` = "predicted" and "half-step"), each t_c/dt in
  {10, 20, 50, 100, 200}, each e in {0.3, 0.5, 0.7, 0.9} and each impact phase p = k/P
  (the contact starts a fraction p into a step), the measured restitution is
  (v_1x - v_0x) after separation. Reported: the worst |e_meas - e|/e over e and the 8
  phases k/8, and over the 16 phases k/16; the worst contact-time error in steps,
  |n_contact dt - t_c|/dt. Plus the peers' one-phase case of docs/background.md section 3
  (e = 0.6075, phase 0).
* ``energy``: the damped frictional gas of ``tests/test_conservation.py`` (200 bidisperse
  disks 1 : 1.4, area fraction 0.55, e = 0.6, mu = 0.5 or 0, kt/kn = 2/7, speed 1, seed 1)
  run for the same physical time, 400 t_c, at each t_c/dt. Reported: the worst
  |E(t) + D(t) - E(0)| / E(0) over 40 equally spaced samples (E = translational + rotational
  kinetic + 1/2 kn sum delta^2 + 1/2 kt sum xi^2, D = dissipated energy), the final D/E(0),
  and the worst linear-momentum change |P(t) - P(0)| / sum_p m_p |v_p(0)|.
* ``throughput``: particle-steps per second of ``Simulation.run`` (no output) on one core for
  a dense periodic packing at area fraction 0.80 (see :func:`dense_packing`), frictional and
  frictionless, N = 10^3 and 10^4 (10^5 with ``--large``), with a per-function breakdown
  of the time per step from a separate cProfile run.
* ``profile``: cProfile (and, with ``--lines``, line_profiler if installed) of one of those
  runs, printed in full.
* ``micro``: microbenchmarks of alternatives to the hot spots the profile shows (evidence for
  the suggestions in docs/performance.md; nothing in refdem is changed).

Dense packings are cached as ``.npz`` files in ``--cache`` (default: the system temporary
directory); delete them to rebuild.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import refdem  # noqa: E402
from refdem.engine import forces, integrate, neighbours, simulate  # noqa: E402
from bench.collisions import RATIOS, RESTITUTIONS, collide, restitution_at_step  # noqa: E402
from bench.provenance import machine  # noqa: E402
from bench.report import markdown_table  # noqa: E402
from bench.scenes import dense_packing, dense_scene, energy_terms, gas_scene, quiet_scene  # noqa: E402
from bench.timing import measure_throughput, profile_run  # noqa: E402
from refdem.engine.observe import exact_sum  # noqa: E402


# =========================================================================== collisions
def cmd_collisions(args):
    if args.phases % 8:
        raise SystemExit("--phases must be a multiple of 8")
    phases = np.arange(args.phases) / args.phases
    results = {"locked": {}, "independent": {}}

    # A. integer t_c/dt (as in tests/test_collision.py): the contact lasts a whole number of
    #    steps, so it ends at the same phase of a step as it started
    rows = []
    for scheme in ("predicted", "half-step"):
        for ratio in RATIOS:
            worst8 = worst_all = worst_time = 0.0
            per_e, counts = {}, []
            for e in RESTITUTIONS:
                signed, time_errors = [], []
                for k, phase in enumerate(phases):
                    measured, n_contact, duration, tc, dt, _ = collide(e, ratio, float(phase), scheme)
                    rel = (measured - e) / e
                    signed.append(rel)
                    time_errors.append((duration - tc) / dt)
                    counts.append(n_contact - ratio)
                    if (k * 8) % args.phases == 0:
                        worst8 = max(worst8, abs(rel))
                    worst_all = max(worst_all, abs(rel))
                    worst_time = max(worst_time, abs(time_errors[-1]))
                per_e[str(e)] = {"worst_relative_error": max(map(abs, signed)), "signed_relative_error": signed,
                                 "contact_time_error_steps": time_errors}
            results["locked"][f"{scheme}/{ratio}"] = {
                "scheme": scheme, "tc_over_dt": ratio, "worst_8_phases": worst8, f"worst_{args.phases}_phases": worst_all,
                "worst_contact_time_error_steps": worst_time, "steps_in_contact_minus_tc_over_dt": [min(counts), max(counts)],
                "per_restitution": per_e}
            rows.append((scheme, ratio, f"{worst8:.2e}", f"{worst_all:.2e}", f"{worst_time:.3f}",
                         f"{min(counts):+d} .. {max(counts):+d}",
                         " / ".join(f"{per_e[str(e)]['worst_relative_error']:.1e}" for e in RESTITUTIONS)))
    print(f"A. t_c/dt an integer (end phase = start phase): worst |e_meas - e|/e over e in {RESTITUTIONS} "
          f"and the start phases k/8 and k/{args.phases}")
    print(markdown_table(("scheme", "t_c/dt", "worst, 8 phases", f"worst, {args.phases} phases",
                          "worst contact-time error [steps]", "steps in contact - t_c/dt",
                          "worst for e = 0.3 / 0.5 / 0.7 / 0.9"), rows))

    # B. t_c/dt = ratio + j/8: start phase k/8 and end phase sampled independently (8 x 8)
    rows = []
    for scheme in ("predicted", "half-step"):
        for ratio in RATIOS:
            per_e, worst, worst_time = {}, 0.0, 0.0
            for e in RESTITUTIONS:
                signed = []
                for j in range(8):
                    for k in range(8):
                        measured, _, duration, tc, dt, _ = collide(e, ratio + j / 8, k / 8, scheme)
                        signed.append((measured - e) / e)
                        worst_time = max(worst_time, abs(duration - tc) / dt)
                per_e[str(e)] = {"worst_relative_error": max(map(abs, signed)), "mean_relative_error": float(np.mean(signed))}
                worst = max(worst, per_e[str(e)]["worst_relative_error"])
            results["independent"][f"{scheme}/{ratio}"] = {"scheme": scheme, "tc_over_dt": ratio, "worst": worst,
                                                           "worst_contact_time_error_steps": worst_time,
                                                           "per_restitution": per_e}
            rows.append((scheme, ratio, f"{worst:.2e}",
                         " / ".join(f"{per_e[str(e)]['mean_relative_error']:+.1e}" for e in RESTITUTIONS),
                         f"{worst_time:.3f}"))
    print("\nB. t_c/dt = ratio + j/8, j = 0..7, start phases k/8 (64 collisions per e): worst |e_meas - e|/e "
          "and the phase-averaged (systematic) error")
    print(markdown_table(("scheme", "t_c/dt", "worst", "mean (e_meas - e)/e for e = 0.3 / 0.5 / 0.7 / 0.9",
                          "worst contact-time error [steps]"), rows))

    # C. the peers' single case (docs/background.md section 3): e = 0.6075, one impact phase
    peer_rows, peer = [], {}
    for ratio in (10, 20, 50, 100, 1000):
        row = [ratio]
        for scheme in ("predicted", "half-step"):
            measured = collide(0.6075, ratio, 0.0, scheme)[0]
            rel = abs(measured - 0.6075) / 0.6075
            peer[f"{scheme}/{ratio}"] = rel
            row.append(f"{rel:.2e}")
        peer_rows.append(row)
    print("\nC. e = 0.6075, impact phase 0 (the peers' single case, docs/background.md section 3)")
    print(markdown_table(("t_c/dt", "predicted", "half-step"), peer_rows))
    results["peer_case_e0.6075_phase0"] = peer
    return {"collisions": results}


def cmd_stability(args):
    """Restitution of one head-on collision against omega_0 dt, up to the validator's limit 2."""
    from refdem.engine.contact import restitution_damping_factor

    steps_w0 = (0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 1.95)
    rows, results = [], {}
    for e in (0.01, 0.1, 0.3, 0.7):
        c = restitution_damping_factor(e)
        tc_w0 = math.pi / math.sqrt(1 - c * c)  # t_c omega_0
        for scheme in ("predicted", "half-step"):
            row = [e, scheme, f"{tc_w0 / 10:.2f}"]
            for w0dt in steps_w0:
                # the scene validator refuses most of these steps now: restitution_at_step bypasses it
                measured = restitution_at_step(e, w0dt, scheme)
                results[f"{e}/{scheme}/{w0dt}"] = measured
                row.append(measured if isinstance(measured, str) else f"{measured:.3f}")
            rows.append(row)
    print("measured restitution of a head-on collision against omega_0 dt, the scene validator bypassed (it refuses\n"
          "omega_0 dt beyond 2 (sqrt(1 + k^2 c^2) - k c), see refdem bench stability, and warns above t_c/10, the third "
          "column);\n'diverged': |v| > 1e3 or non-finite; 'stuck': still in contact after 400 steps")
    print(markdown_table(["e", "scheme", "w0 dt at t_c/10"] + [f"w0 dt = {w}" for w in steps_w0], rows))
    return {"stability": results}


# =========================================================================== energy balance
def momentum(sim):
    s = sim.state
    return np.array([exact_sum(s.mass * s.velocity[:, a]) for a in (0, 1)])


def energy_run(friction, ratio, scheme, duration_tc=400.0, samples=40):
    scene = gas_scene(friction=friction, ratio=ratio, scheme=scheme)
    sim = refdem.Simulation(scene)
    s = sim.state
    e0, d0 = energy_terms(sim)
    p0 = momentum(sim)
    p_scale = exact_sum(s.mass * np.hypot(s.velocity[:, 0], s.velocity[:, 1]))
    total_steps = int(round(duration_tc * ratio))
    worst = worst_p = 0.0
    done = 0
    t0 = time.perf_counter()
    for k in range(1, samples + 1):
        target = (k * total_steps) // samples
        sim.run(target - done)
        done = target
        e, d = energy_terms(sim)
        worst = max(worst, abs(e + d - e0 - d0) / e0)
        worst_p = max(worst_p, float(np.max(np.abs(momentum(sim) - p0))) / p_scale)
    e, d = energy_terms(sim)
    return {"friction": friction, "tc_over_dt": ratio, "scheme": scheme, "steps": total_steps,
            "worst_balance_error": worst, "final_balance_error": (e + d - e0) / e0, "dissipated_fraction": d / e0,
            "worst_momentum_error": worst_p, "seconds": time.perf_counter() - t0}


def oblique_scene(ratio, gap, friction, offset_y=0.4):
    """Two unit disks meeting obliquely (centre offset 0.4 across the x motion), e = 0.6, kt/kn = 2/7."""
    raw = {"domain": {"size": [10.0, 10.0]},
           "particles": {"position": [[4.0, 5.0], [4.0 + math.sqrt(1 - offset_y**2) + gap, 5.0 + offset_y]],
                         "velocity": [[0.5, 0.0], [-0.5, 0.0]], "diameter": 1.0},
           "contact": {"kn": 1e4, "restitution": 0.6, "friction": friction,
                       "kt_over_kn": 2 / 7 if friction > 0 else 0.0},
           "time": {"dt_over_tc": 1.0 / ratio, "steps": 1}}
    return quiet_scene(raw)


def oblique_balance(ratio, friction, phases=8):
    """(E + D - E0)/E0 after one oblique collision, for each start phase k/phases."""
    cos = math.sqrt(1 - 0.4**2)  # approach speed along the normal at first touch
    dt = oblique_scene(ratio, 0.0, friction).time.dt
    errors = []
    for k in range(phases):
        sim = refdem.Simulation(oblique_scene(ratio, (k / phases) * dt * cos + 1e-13, friction))
        e0 = sum(energy_terms(sim))
        touched = False
        for _ in range(20 * ratio):
            sim.step()
            if len(sim.contacts):
                touched = True
            elif touched:
                break
        errors.append((sum(energy_terms(sim)) - e0) / e0)
    return errors


def cmd_energy(args):
    results, rows = [], []
    schemes = ("predicted", "half-step") if not args.predicted_only else ("predicted",)
    for friction in (0.5, 0.0):
        for scheme in schemes:
            for ratio in RATIOS:
                r = energy_run(friction, ratio, scheme)
                results.append(r)
                rows.append((friction, scheme, ratio, r["steps"], f"{r['worst_balance_error']:.2e}",
                             f"{r['final_balance_error']:+.2e}", f"{r['dissipated_fraction']:.3f}",
                             f"{r['worst_momentum_error']:.1e}"))
                print(f"  mu={friction} {scheme} t_c/dt={ratio}: {r['worst_balance_error']:.2e} "
                      f"({r['seconds']:.1f} s)", file=sys.stderr)
    print("energy balance of a damped gas (200 disks, phi 0.55, e 0.6), 400 t_c, 40 samples")
    print(markdown_table(("mu", "scheme", "t_c/dt", "steps", "worst abs(E+D-E0)/E0", "final (E+D-E0)/E0",
                          "D/E0 at the end", "worst abs(dP) / sum m abs(v)"), rows))
    oblique, rows = [], []
    for friction in (100.0, 0.5, 0.0):
        for ratio in (25, 50, 100, 200):
            errors = oblique_balance(ratio, friction)
            oblique.append({"friction": friction, "tc_over_dt": ratio, "errors": errors})
            rows.append((friction, ratio, f"{min(errors):+.2e}", f"{max(errors):+.2e}", f"{np.mean(errors):+.2e}"))
    print("\none oblique collision (offset 0.4 d, e 0.6, kt/kn 2/7; mu = 100: never slides), "
          "(E + D - E0)/E0 after separation over 8 start phases")
    print(markdown_table(("mu", "t_c/dt", "min", "max", "mean"), rows))
    return {"energy": results, "oblique": oblique}


# =========================================================================== dense packings
#: the benchmark states: (label, area fraction, initial speed)
STATES = (("gas", 0.80, 1.0), ("jammed", 0.85, 0.01))


def cmd_throughput(args):
    sizes = [1000, 10_000] + ([100_000] if args.large else [])
    results = []
    for label, phi, speed in STATES:
        for n in sizes:
            position, diameter, box, info = dense_packing(n, phi, cache=args.cache)
            print(f"packing n={n}: phi = {info['area_fraction']:.4f}, {info['seconds']:.1f} s to make "
                  f"(largest overlap left {info['largest_overlap_after_relaxation']:.3g})", file=sys.stderr)
            for friction in (0.5, 0.0):
                scene = dense_scene(position, diameter, box, friction, speed=speed)
                steps = max(args.min_steps, int(args.particle_steps / n))
                r = measure_throughput(scene, steps, warmup=args.warmup, profile_steps=max(200, steps // 5))
                r.update(state=label, area_fraction=phi, speed=speed, friction=friction, packing=info)
                results.append(r)
                print(f"  {label} n={n} mu={friction}: {r['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s "
                      f"({r['ms_per_step']:.3f} ms/step)", file=sys.stderr)
    rows = [(r["state"], r["n"], r["friction"], f"{r['particle_steps_per_s'] / 1e6:.2f}",
             f"{r['particle_steps_per_s_mean'] / 1e6:.2f}", f"{r['ms_per_step']:.3f}",
             f"{r['contacts_per_particle_start']:.2f} -> {r['contacts_per_particle_end']:.2f}",
             f"{r['candidate_pairs_per_particle']:.2f}", r["rebuilds"], r["steps"]) for r in results]
    print(f"throughput on one core (Simulation.run, no output), e 0.7, dt = t_c/50, skin 0.3, "
          f"after {args.warmup} warm-up steps;\n" + "; ".join(f"{label}: phi {phi}, initial speed {speed}"
                                                            for label, phi, speed in STATES))
    print(markdown_table(("state", "N", "mu", "M particle-steps/s (best of 3)", "(mean)", "ms/step", "contacts/particle",
                          "pairs/particle",
                          "rebuilds", "steps"), rows))
    labels = list(results[0]["breakdown_ms_per_step"])
    print("\nbreakdown (cProfile, cumulative ms per step; profiled ms/step in the last row)")
    header = ["part"] + [f"{r['state']} {r['n']} mu={r['friction']}" for r in results]
    body = [[label] + [f"{r['breakdown_ms_per_step'].get(label, 0.0):.3f}" for r in results] for label in labels]
    body.append(["total (profiled)"] + [f"{r['profiled_ms_per_step']:.3f}" for r in results])
    print(markdown_table(header, body))
    return {"throughput": results}


def warmed_up(args, friction):
    """The benchmark simulation of ``--state`` at ``--n`` after ``--warmup`` steps."""
    _, phi, speed = next(state for state in STATES if state[0] == args.state)
    position, diameter, box, _ = dense_packing(args.n, phi, cache=args.cache)
    sim = refdem.Simulation(dense_scene(position, diameter, box, friction, speed=speed))
    sim.run(args.warmup)
    return sim


def cmd_profile(args):
    sim = warmed_up(args, args.friction)
    steps = max(200, int(args.particle_steps / args.n))
    stats, wall = profile_run(sim, steps)
    buffer = io.StringIO()
    stats.stream = buffer
    stats.sort_stats("cumulative").print_stats(30)
    print(f"cProfile of {steps} steps, {args.state}, n={args.n}, mu={args.friction}: "
          f"{1e3 * wall / steps:.3f} ms/step (profiled)")
    print(buffer.getvalue())
    stats.stream = buffer = io.StringIO()
    stats.sort_stats("tottime").print_stats(25)
    print(buffer.getvalue())
    if args.lines:
        try:
            from line_profiler import LineProfiler
        except ImportError:
            print("line_profiler is not installed (/tmp/venv/bin/pip install line_profiler)")
            return {}
        lp = LineProfiler(forces.evaluate_contacts, forces.dashpot_work, forces.particle_sums,
                          simulate.Simulation.step, simulate.Simulation._evaluate, forces.particle_dissipation,
                          forces.tangential_force, neighbours.VerletList.needs_rebuild)
        lp.runcall(sim.run, steps)
        lp.print_stats(output_unit=1e-3)
    return {}


# =========================================================================== microbenchmarks
def best_time(fn, repeat=7, number=20):
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def cmd_micro(args):
    """Alternatives to the hot spots, on the state of a warmed-up benchmark run.

    Each alternative is checked to give the same numbers as the operation it would replace
    (bit for bit where it says so). Nothing in refdem is changed."""
    sim = warmed_up(args, args.friction)
    s, cache, box = sim.state, sim.cache, sim.box
    pi, pj = cache.pair_i, cache.pair_j
    table = sim.contacts
    ci, cj = table.i, table.j
    n, m, c = s.n, len(pi), len(table)
    L = np.array(box.size)
    rows, results = [], {}

    def compare(title, variants):
        """variants: list of (label, fn); the first is what refdem does now."""
        base = None
        for label, fn in variants:
            us = best_time(fn) * 1e6
            base = us if base is None else base
            results[f"{title}: {label}"] = us
            rows.append((title, label, f"{us:.1f}", f"{base / us:.2f}x"))

    # 1. gathers: refdem gathers whole rows of the (N, 2) arrays (forces.take_rows); np.take of a
    #    strided column view (position[:, 0]) copies it to a contiguous buffer first (N elements)
    x_view = s.position[:, 0]
    x_contiguous = np.ascontiguousarray(x_view)
    assert np.array_equal(np.take(x_view, pj), x_contiguous.take(pj))

    def branch_rows():
        return (forces.take_rows(s.position, pj) - forces.take_rows(s.position, pi)).T.copy()

    def branch_columns():
        y_view = s.position[:, 1]
        return forces.take(x_view, pj) - forces.take(x_view, pi), forces.take(y_view, pj) - forces.take(y_view, pi)

    assert all(np.array_equal(a, b) for a, b in zip(branch_rows(), branch_columns()))
    compare(f"branch vectors x_j - x_i of the {m} candidate pairs", [
        ("rows gathered (take_rows), components copied out (now)", branch_rows),
        ("each component gathered from its strided column", branch_columns),
    ])
    compare(f"gather over the {m} candidate pairs", [
        ("np.take(position[:, 0], pair_j)", lambda: np.take(x_view, pj)),
        ("np.take(x, pair_j), x contiguous", lambda: np.take(x_contiguous, pj)),
        ("x.take(pair_j) (method, no wrapper: forces.take)", lambda: x_contiguous.take(pj)),
        ("x[pair_j]", lambda: x_contiguous[pj]),
        ("position.take(pair_j, axis=0), both components (forces.take_rows)", lambda: forces.take_rows(s.position, pj)),
    ])
    rel = forces.RelativeMotion(box, ci, cj, table.normal_x, table.normal_y, table.image)

    def velocity_columns():
        v_x, v_y = s.velocity[:, 0], s.velocity[:, 1]
        return forces.take(v_x, cj) - forces.take(v_x, ci), forces.take(v_y, cj) - forces.take(v_y, ci)

    assert all(np.array_equal(a, b) for a, b in zip(rel.differences(s.velocity), velocity_columns()))
    compare(f"velocity differences of the {c} contacts", [
        ("RelativeMotion.differences: rows gathered (now)", lambda: rel.differences(s.velocity)),
        ("each component gathered from its strided column", velocity_columns),
    ])
    # the kick factor dt/(2m): held (N, 2), both columns the same (Simulation.set_rows)
    column = sim.half_dt_over_mass[:, :1]
    assert np.array_equal(integrate.kicked(s.velocity, s.force, sim.half_dt_over_mass),
                          integrate.kicked(s.velocity, s.force, column))
    compare(f"a half kick of the {n} velocities, integrate.kicked", [
        ("factor (N, 2) (now)", lambda: integrate.kicked(s.velocity, s.force, sim.half_dt_over_mass)),
        ("factor (N, 1), broadcast", lambda: integrate.kicked(s.velocity, s.force, column)),
    ])
    compare("one contiguous copy of a column", [
        ("np.ascontiguousarray(position[:, 0])", lambda: np.ascontiguousarray(x_view)),
    ])

    # 2. the rebuild test, every step
    nlist = sim.nlist
    ref_x, ref_y = nlist.reference_x, nlist.reference_y
    pos_x, pos_y = np.ascontiguousarray(s.position[:, 0]), np.ascontiguousarray(s.position[:, 1])
    d_x, d_y = np.empty(n), np.empty(n)

    def displacement_in_place(d_x=d_x, d_y=d_y):
        # component arrays (as the state would hold them as structure of arrays), preallocated
        np.subtract(pos_x, ref_x, out=d_x)
        np.subtract(pos_y, ref_y, out=d_y)
        box.minimum_image(d_x, d_y, s.time)
        np.multiply(d_x, d_x, out=d_x)
        d_x += d_y * d_y
        return float(d_x.max()) > (0.5 * nlist.skin) ** 2

    def speed_bound():
        # a conservative alternative: accumulate dt * max|v| and test exactly only when it passes skin/2
        return float(np.max(s.velocity[:, 0] ** 2 + s.velocity[:, 1] ** 2))

    assert displacement_in_place() == nlist.needs_rebuild(s.position, s.time)
    compare(f"rebuild test over {n} particles", [
        ("VerletList.needs_rebuild (now)", lambda: nlist.needs_rebuild(s.position, s.time)),
        ("x, y component arrays, preallocated buffers", displacement_in_place),
        ("max of vx^2 + vy^2 only (for a running bound dt * max speed)", speed_bound),
    ])

    # 3. finding the contacts that ended: nonzero over all candidate springs vs over last step's contacts
    springs = cache.spring.copy()
    touching = np.nonzero(springs)[0]  # the pairs in contact now (frictional scenes: spring != 0)
    previous = touching.copy()

    scratch = springs.copy()

    def ended_now():
        # what evaluate_contacts does: zero the springs of the pairs touching now, nonzero over all pairs
        scratch[touching] = 0.0
        return np.nonzero(scratch)[0]

    def ended_from_previous():
        mask = np.zeros(m, dtype=bool)
        mask[touching] = True
        return previous[~mask[previous]]

    def ended_sorted():
        return previous[~np.isin(previous, touching, assume_unique=True)]

    assert np.array_equal(ended_now(), ended_from_previous())  # both empty here: no contact ended
    compare(f"ended contacts ({m} pairs, {len(touching)} springs)", [
        ("zero the touching springs + np.nonzero over all pairs (now)", ended_now),
        ("boolean mask, test only last step's contacts", ended_from_previous),
        ("np.isin(previous, touching)", ended_sorted),
    ])

    # 5. the per-particle sums (bincount) and Python-level call overhead
    f_x = table.force_n * table.normal_x
    compare(f"per-particle sum over {c} contacts", [
        ("np.bincount(i, w, minlength=n)", lambda: np.bincount(ci, f_x, minlength=n)),
        ("np.add.at (unbuffered; its speed depends on the numpy version)", lambda: np.add.at(np.zeros(n), ci, f_x)),
    ])
    # the exact sums of the observables (math.fsum's float; refdem.engine.compiled.exact_sum)
    from refdem.engine import compiled

    terms = table.force_n * table.normal_x * table.sep_y
    partials = np.empty(256)
    assert compiled.exact_sum(terms) == compiled._fsum_steps(terms, partials) == math.fsum(terms.tolist())
    compare(f"exact sum of {c} stress terms (math.fsum's float)", [
        ("compiled._exact_sum: certified, else Shewchuk (now)", lambda: compiled._exact_sum(terms, partials)),
        ("compiled._fsum_steps: Shewchuk's algorithm alone", lambda: compiled._fsum_steps(terms, partials)),
        ("math.fsum of the list", lambda: math.fsum(terms.tolist())),
    ])
    tiny = np.arange(8.0)
    compare("fixed cost of one numpy call (8 elements)", [
        ("np.take(a, idx)", lambda: np.take(tiny, ci[:4] % 8)),
        ("a * 2.0", lambda: tiny * 2.0),
    ])

    # 6. the contact law over all contacts at once vs in blocks that stay in cache (the same
    #    elementwise operations, so the same bits), on 200 000 synthetic contacts with a
    #    controlled fraction of sliding ones (the Coulomb branch costs extra passes)
    from refdem.engine.contact import normal_force, tangential_force

    rng = np.random.default_rng(0)
    big = 200_000
    overlap, v_n, eta = rng.random(big) * 0.01, rng.normal(size=big) * 0.01, np.full(big, 0.1)
    v_t = rng.normal(size=big) * 0.01

    def law_pass(overlap, v_n, v_t, eta, spring):
        f_n = normal_force(overlap, v_n, 1e4, eta, False)
        f_t, xi, sliding = tangential_force(spring + v_t * 1e-4, v_t, f_n, 2857.0, 0.5 * eta, 0.5)
        return f_n, f_t, xi, sliding

    def blocked(arrays, block=8192):
        parts = [law_pass(*(a[k:k + block] for a in arrays)) for k in range(0, len(arrays[0]), block)]
        return tuple(np.concatenate(p) for p in zip(*parts))

    for spread in (0.01, 0.3):
        arrays = (overlap, v_n, v_t, eta, rng.normal(size=big) * spread)
        whole = law_pass(*arrays)
        assert all(np.array_equal(x, y) for x, y in zip(whole, blocked(arrays)))
        compare(f"normal + tangential force, {big} contacts, {whole[3].mean():.0%} sliding", [
            ("all at once (now)", lambda arrays=arrays: law_pass(*arrays)),
            ("in blocks of 8192 contacts", lambda arrays=arrays: blocked(arrays)),
        ])

    print(f"microbenchmarks: {args.state}, n={n}, mu={args.friction}, {m} candidate pairs, {c} contacts "
          f"(best of 7 x 20 calls, microseconds per call; speed-up relative to the first row of each group)")
    print(markdown_table(("operation", "variant", "us", "speed-up"), rows))
    return {"micro": {"state": args.state, "n": n, "pairs": m, "contacts": c, "microseconds": results}}


def cell_order(position, box, cell=2.0):
    """Permutation that numbers the particles cell by cell (row-major cells of side ``cell``)."""
    nx = max(1, int(box[0] // cell))
    ny = max(1, int(box[1] // cell))
    cx = np.minimum((position[:, 0] / box[0] * nx).astype(np.int64), nx - 1)
    cy = np.minimum((position[:, 1] / box[1] * ny).astype(np.int64), ny - 1)
    # serpentine rows keep consecutive cells adjacent
    cx = np.where(cy % 2 == 1, nx - 1 - cx, cx)
    return np.lexsort((cx, cy))


def cmd_locality(args):
    """The same packing numbered as made (random in space) and numbered cell by cell."""
    _, phi, speed = next(state for state in STATES if state[0] == args.state)
    position, diameter, box, _ = dense_packing(args.n, phi, cache=args.cache)
    rows, results = [], {}
    order = cell_order(position, box)
    for label, perm in (("as made (ids random in space)", np.arange(args.n)), ("numbered cell by cell", order)):
        scene = dense_scene(position[perm], diameter[perm], box, args.friction, speed=speed)
        steps = max(args.min_steps, int(args.particle_steps / args.n))
        r = measure_throughput(scene, steps, warmup=args.warmup, profile_steps=max(50, steps // 5))
        results[label] = r
        rows.append((label, f"{r['particle_steps_per_s'] / 1e6:.2f}", f"{r['ms_per_step']:.3f}",
                     f"{r['breakdown_ms_per_step']['contact law over candidate pairs (evaluate_contacts)']:.3f}",
                     f"{r['contacts_per_particle_end']:.2f}", r["steps"]))
        print(f"  {label}: {r['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s", file=sys.stderr)
    print(f"particle numbering and memory locality: {args.state}, n={args.n}, mu={args.friction}")
    print(markdown_table(("numbering", "M particle-steps/s (best of 3)", "ms/step", "evaluate_contacts ms/step (profiled)",
                          "contacts/particle", "steps"), rows))
    return {"locality": results}


def cmd_skin(args):
    """Whole-run throughput against the skin (a scene parameter: [neighbours].skin)."""
    _, phi, speed = next(state for state in STATES if state[0] == args.state)
    position, diameter, box, _ = dense_packing(args.n, phi, cache=args.cache)
    rows, results = [], []
    for skin in (0.05, 0.1, 0.2, 0.3, 0.5):
        raw_scene = dense_scene(position, diameter, box, args.friction, speed=speed)
        scene = replace(raw_scene, skin=skin * 2.0 * float(raw_scene.initial.radius.min()))
        steps = max(args.min_steps, int(args.particle_steps / args.n))
        r = measure_throughput(scene, steps, warmup=args.warmup, profile_steps=200)
        r.update(skin=skin)
        results.append(r)
        rows.append((skin, f"{r['particle_steps_per_s'] / 1e6:.2f}", f"{r['ms_per_step']:.3f}",
                     f"{r['candidate_pairs_per_particle']:.2f}", r["rebuilds"], r["steps"]))
        print(f"  skin {skin}: {r['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s", file=sys.stderr)
    print(f"throughput vs [neighbours].skin (units of the small diameter): {args.state}, n={args.n}, mu={args.friction}")
    print(markdown_table(("skin", "M particle-steps/s (best of 3)", "ms/step", "pairs/particle", "rebuilds", "steps"),
                         rows))
    return {"skin": results}


# =========================================================================== main
def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("collisions", help="restitution and contact-time errors of binary collisions")
    p.add_argument("--phases", type=int, default=16, help="impact phases k/P (a multiple of 8; default 16)")
    p.set_defaults(func=cmd_collisions)
    p = sub.add_parser("stability", help="restitution of one collision against omega_0 dt up to the stability limit")
    p.set_defaults(func=cmd_stability)
    p = sub.add_parser("energy", help="energy balance and momentum of a damped gas vs t_c/dt")
    p.add_argument("--predicted-only", action="store_true", help="skip the half-step scheme")
    p.set_defaults(func=cmd_energy)
    for name, func, helptext in (("throughput", cmd_throughput, "particle-steps per second, dense packing"),
                                 ("profile", cmd_profile, "cProfile / line_profiler of a dense run"),
                                 ("micro", cmd_micro, "microbenchmarks of alternatives to the hot spots"),
                                 ("skin", cmd_skin, "whole-run throughput against the neighbour-list skin"),
                                 ("locality", cmd_locality, "throughput with particles numbered in space order")):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("--cache", default=tempfile.gettempdir(), help="directory for cached packings")
        p.add_argument("--particle-steps", type=float, default=3e7, help="work per measurement (default 3e7)")
        p.set_defaults(func=func)
        if name in ("throughput", "skin", "locality"):
            p.add_argument("--min-steps", type=int, default=2000, help="steps per measurement at least (default 2000)")
        if name == "throughput":
            p.add_argument("--large", action="store_true", help="also N = 10^5")
            p.add_argument("--warmup", type=int, default=2000, help="steps run before timing (default 2000)")
        else:
            p.add_argument("--n", type=int, default=10_000)
            p.add_argument("--state", choices=[state[0] for state in STATES], default="gas")
            p.add_argument("--warmup", type=int, default=2000, help="steps run before measuring (default 2000)")
            p.add_argument("--friction", type=float, default=0.5)
            p.add_argument("--lines", action="store_true", help="line_profiler of the hot functions (if installed)")
    for p in sub.choices.values():
        p.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    results = args.func(args)
    if args.json:
        results = dict(results, command=" ".join(["bench/bench_core.py", *sys.argv[1:]]), machine=machine(),
                       refdem=refdem.__version__, seconds=time.perf_counter() - t0)
        args.json.write_text(json.dumps(results, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
