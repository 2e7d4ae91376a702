"""``refdem bench accuracy``: the integration schemes against exact and converged references.

(A) binary collisions (:mod:`bench.collisions`) for each scheme and t_c/dt: worst relative
restitution error and contact-time error (in steps) over restitutions and impact phases,
CPU time per collision, fitted convergence order; (B) a small rough-wall shear cell sheared
over a horizon of contact times from one prepared packing: RMS position error (small
diameters) and RMS wall shear-stress error (relative) against a fine-step reference, CPU
seconds (work-precision); (F) equal accuracy against the peer code (:mod:`bench.peer`).
"""

from __future__ import annotations

import math

import numpy as np

from refdem.errors import InputError

from .collisions import RESTITUTIONS, collide
from .peer import equal_accuracy
from .report import fit_slope, log, markdown_table, progress_bar, pyplot
from .scenes import cell_scene, prepared_cell, schemes
from .timing import cpu

#: the sweeps of the full run and of ``--quick``
ACCURACY = {
    "full": dict(ratios=(5, 10, 20, 50, 100, 200), restitutions=RESTITUTIONS, phases=16,
                 cell_n=256, cell_width=27.0, cell_prepare_steps=None, cell_ratios=(10, 20, 50, 100, 200),
                 reference_ratio=400, horizon_tc=20.0, samples=20, inertial_number=1e-2),
    "quick": dict(ratios=(5, 10, 20), restitutions=(0.3, 0.9), phases=4,
                  cell_n=40, cell_width=8.0, cell_prepare_steps=2000, cell_ratios=(10, 20),
                  reference_ratio=40, horizon_tc=3.0, samples=4, inertial_number=1e-2),
}


def collision_accuracy(keys, ratio, restitutions, phases, engine="reference"):
    """Worst errors of head-on collisions at nominal t_c/dt = ``ratio`` for one scheme.

    Per e: ``phases`` start phases k/phases with t_c/dt = ratio exactly (a contact then ends at
    the same phase of a step as it started: the start and end errors partly cancel), and the
    same start phases with t_c/dt = ratio + ((k mod 4) + 1/2)/4 (end phase decorrelated from
    the start, as in a polydisperse packing)."""
    worst_e = worst_t = seconds = 0.0
    count = 0
    per_e = {}
    for e in restitutions:
        errors = []
        for k in range(phases):
            for extra in (0.0, ((k % 4) + 0.5) / 4):
                c = collide(e, ratio + extra, k / phases, keys, engine)
                rel = (c.restitution - e) / e
                errors.append(rel)
                worst_t = max(worst_t, abs(c.duration - c.tc) / c.dt)
                seconds += c.cpu
                count += 1
        per_e[str(e)] = {"worst": max(map(abs, errors)), "mean": float(np.mean(errors))}
        worst_e = max(worst_e, per_e[str(e)]["worst"])
    return {"tc_over_dt": ratio, "worst_restitution_error": worst_e, "worst_contact_time_error_steps": worst_t,
            "cpu_per_collision_s": seconds / count, "collisions": count, "per_restitution": per_e}


def cell_run(packing, spec, keys, ratio, tc, engine="reference"):
    """Shear the cell from the packing over ``horizon_tc`` contact times at t_c/dt ~ ``ratio``.

    The horizon is the same physical time for every ratio: steps = samples * ceil(ratio *
    horizon / samples), dt = horizon * t_c / steps. Returns the samples of the wall shear
    stress, the final positions and the CPU time of the steps."""
    from refdem.simulate import Simulation

    samples = spec["samples"]
    per_sample = int(math.ceil(ratio * spec["horizon_tc"] / samples))
    steps = per_sample * samples
    dt = spec["horizon_tc"] * tc / steps
    scene = cell_scene(packing, spec["cell_n"], spec["cell_width"], keys, dt=dt, steps=steps,
                       inertial_number=spec["inertial_number"])
    sim = Simulation(scene, engine=engine)
    stress, seconds = [], 0.0
    for _ in range(samples):
        t0 = cpu()
        sim.run(per_sample)
        seconds += cpu() - t0
        stress.append(sim.observables()["shear_stress_wall"])
    free = sim.state.wall == 0
    return {"tc_over_dt": tc / dt, "steps": steps, "dt": dt, "cpu_s": seconds, "stress": np.array(stress),
            "position": sim.state.position[free].copy(), "length_x": scene.box.size[0]}


def cell_errors(run, reference):
    """RMS position error (final positions of the free disks, minimum image along x) and RMS
    wall shear-stress error over the samples divided by the RMS reference stress."""
    d = run["position"] - reference["position"]
    d[:, 0] -= run["length_x"] * np.round(d[:, 0] / run["length_x"])
    tau, tau_ref = run["stress"], reference["stress"]
    return {"rms_position_error": float(np.sqrt(np.mean(np.sum(d * d, axis=1)))),
            "shear_stress_error": float(np.sqrt(np.mean((tau - tau_ref) ** 2)) / np.sqrt(np.mean(tau_ref**2)))}


def cmd_accuracy(args):
    """The accuracy benchmark of ``args`` (quick, horizon, cache, plot, engine); returns the results dict."""
    spec = dict(ACCURACY["quick" if args.quick else "full"])
    if args.horizon is not None:
        if not args.horizon > 0:
            raise InputError(f"--horizon must be > 0 (contact times), got {args.horizon}")
        spec["horizon_tc"] = args.horizon
    found = schemes()
    results = {"schemes": [label for label, _ in found], "collisions": {}, "shear_cell": {}}

    # (a) binary collisions
    rows = []
    total = len(found) * len(spec["ratios"])
    bar = progress_bar(total, 2, "accuracy: collisions")
    done = 0
    for label, keys in found:
        sweep = []
        for ratio in spec["ratios"]:
            r = collision_accuracy(keys, ratio, spec["restitutions"], spec["phases"], args.engine)
            sweep.append(r)
            rows.append((label, ratio, f"{r['worst_restitution_error']:.2e}", f"{r['worst_contact_time_error_steps']:.3f}",
                         f"{1e3 * r['cpu_per_collision_s']:.2f}",
                         " / ".join(f"{r['per_restitution'][str(e)]['mean']:+.1e}" for e in spec["restitutions"])))
            done += 1
            bar(done, total)
        tail = [r for r in sweep if r["tc_over_dt"] >= 20]
        tail = tail if len(tail) >= 2 else sweep
        order_e = -fit_slope([r["tc_over_dt"] for r in tail], [r["worst_restitution_error"] for r in tail])
        order_t = -fit_slope([r["tc_over_dt"] for r in tail], [r["worst_contact_time_error_steps"] for r in tail])
        results["collisions"][label] = {"keys": keys, "sweep": sweep, "order_restitution": order_e,
                                        "order_contact_time_steps": order_t,
                                        "order_fitted_over": [r["tc_over_dt"] for r in tail]}
    print(f"A. binary collisions (two unit disks, head-on, relative speed 1, kn 1e4): worst |e_meas - e|/e over "
          f"e in {tuple(spec['restitutions'])}, {spec['phases']} start phases, t_c/dt = ratio and ratio + "
          f"((k mod 4) + 1/2)/4 ({2 * spec['phases'] * len(spec['restitutions'])} collisions per row)")
    print(markdown_table(("scheme", "t_c/dt", "worst restitution error", "worst contact-time error [steps]",
                          "CPU ms per collision", "mean (e_meas - e)/e per e"), rows))
    print("\nfitted convergence order (t_c/dt >= 20): " + "; ".join(
        f"{label}: restitution {r['order_restitution']:.2f}, contact time in steps {r['order_contact_time_steps']:.2f}"
        for label, r in results["collisions"].items()))

    # (b) many bodies: the small shear cell
    packing = prepared_cell(spec["cell_n"], spec["cell_width"], args.cache, spec["cell_prepare_steps"], args.engine)
    probe = cell_scene(packing, spec["cell_n"], spec["cell_width"], inertial_number=spec["inertial_number"])
    tc = probe.time.tc_min
    reference_label, reference_keys = found[0]
    total = len(found) * len(spec["cell_ratios"]) + 1
    bar = progress_bar(total, probe.n, "accuracy: shear cell")
    reference = cell_run(packing, spec, reference_keys, spec["reference_ratio"], tc, args.engine)
    bar(1, total)
    done = 1
    rows = []
    for label, keys in found:
        runs = []
        for ratio in spec["cell_ratios"]:
            run = cell_run(packing, spec, keys, ratio, tc, args.engine)
            err = cell_errors(run, reference)
            runs.append({"tc_over_dt": run["tc_over_dt"], "steps": run["steps"], "cpu_s": run["cpu_s"], **err})
            rows.append((label, f"{run['tc_over_dt']:.1f}", run["steps"], f"{err['rms_position_error']:.2e}",
                         f"{err['shear_stress_error']:.2e}", f"{run['cpu_s']:.2f}"))
            done += 1
            bar(done, total)
        order_x = -fit_slope([r["tc_over_dt"] for r in runs], [r["rms_position_error"] for r in runs])
        results["shear_cell"][label] = {"keys": keys, "runs": runs, "order_position": order_x}
    results["shear_cell_setup"] = {
        "n": probe.n, "free": int(np.count_nonzero(probe.initial.wall == 0)), "box": list(probe.box.size),
        "inertial_number": spec["inertial_number"], "tc": tc, "horizon_tc": spec["horizon_tc"],
        "horizon_strain": spec["horizon_tc"] * tc * probe.shear.shear_rate, "samples": spec["samples"],
        "reference": {"scheme": reference_label, "tc_over_dt": reference["tc_over_dt"], "steps": reference["steps"],
                      "cpu_s": reference["cpu_s"]}, "packing": str(packing)}
    setup = results["shear_cell_setup"]
    print(f"\nB. rough-wall shear cell ({setup['free']} disks, L_x = {setup['box'][0]:g}, I = {spec['inertial_number']:g}), "
          f"sheared from one prepared packing for {spec['horizon_tc']:g} t_c (strain {setup['horizon_strain']:.2g}); "
          f"errors against {reference_label} at t_c/dt = {spec['reference_ratio']}: RMS position error (final, in "
          f"small diameters) and RMS wall shear-stress error over {spec['samples']} samples / RMS stress")
    print(markdown_table(("scheme", "t_c/dt", "steps", "RMS position error", "shear-stress error", "CPU s"), rows))
    print("\nfitted order of the RMS position error: " + "; ".join(
        f"{label}: {r['order_position']:.2f}" for label, r in results["shear_cell"].items()))
    results["equal_accuracy"] = equal_accuracy(results["collisions"], spec, args.cache)
    if args.plot:
        plot_accuracy(results, args.plot)
    return results


def plot_accuracy(results, path):
    """The work-precision figure: error against CPU time, collisions (left) and shear cell (right)."""
    plt = pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4.2))
    for label, r in results["collisions"].items():
        sweep = r["sweep"]
        left.loglog([1e3 * s["cpu_per_collision_s"] for s in sweep], [s["worst_restitution_error"] for s in sweep],
                    "o-", label=label)
        for s in sweep:
            left.annotate(f"{s['tc_over_dt']}", (1e3 * s["cpu_per_collision_s"], s["worst_restitution_error"]),
                          fontsize=7, xytext=(3, 3), textcoords="offset points")
    left.set_xlabel("CPU ms per collision")
    left.set_ylabel("worst relative restitution error")
    left.set_title("binary collisions (labels: t_c/dt)")
    left.legend()
    for label, r in results["shear_cell"].items():
        runs = r["runs"]
        right.loglog([x["cpu_s"] for x in runs], [x["rms_position_error"] for x in runs], "o-", label=label)
    right.set_xlabel("CPU s")
    right.set_ylabel("RMS position error [d]")
    right.set_title(f"shear cell, {results['shear_cell_setup']['horizon_tc']:g} t_c")
    right.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    log(f"refdem bench: figure written to {path}")
