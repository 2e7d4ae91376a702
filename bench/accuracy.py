"""``refdem bench accuracy``: the integration schemes against exact and converged references.

(A) binary collisions (:mod:`bench.collisions`) for each scheme and t_c/dt: worst relative
restitution error and contact-time error (in steps) over restitutions and impact phases,
CPU time per collision, fitted convergence order; (B) a small rough-wall shear cell sheared
over a horizon of contact times from one prepared packing: RMS position error (small
diameters) and RMS wall shear-stress error (relative) against a fine-step reference, CPU
seconds (work-precision); (F) equal accuracy against the peer code (:mod:`bench.peer`).
With ``--oblique`` instead: (G) oblique frictional impacts (:func:`cmd_oblique`).
"""

from __future__ import annotations

import math

import numpy as np

from refdem.errors import InputError

from .collisions import RESTITUTIONS, collide, oblique_collide, sticking_reference
from .peer import equal_accuracy, lammps_oblique_check, oblique_equal_accuracy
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
    from refdem.engine.simulate import Simulation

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
    """The accuracy benchmark of ``args`` (quick, horizon, cache, plot, engine, oblique); returns the results dict."""
    if getattr(args, "oblique", False):
        return cmd_oblique(args)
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
        ratios = [r["tc_over_dt"] for r in runs]
        order_x = -fit_slope(ratios, [r["rms_position_error"] for r in runs])
        order_s = -fit_slope(ratios, [r["shear_stress_error"] for r in runs])
        results["shear_cell"][label] = {"keys": keys, "runs": runs, "order_position": order_x, "order_stress": order_s}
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
    print("\nfitted orders of the RMS position error and of the shear-stress error: " + "; ".join(
        f"{label}: {r['order_position']:.2f}, {r['order_stress']:.2f}" for label, r in results["shear_cell"].items()))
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


# ----------------------------------------------------------------------------- G. oblique impacts
#: the sweeps of ``--oblique`` (full and ``--quick``); no_slip_friction: mu of the cases that
#: never slide (against the ODE of :func:`bench.collisions.sticking_reference`)
OBLIQUE = {
    "full": dict(angles=(15, 30, 45, 60, 75), restitutions=(0.5, 0.9), frictions=(0.1, 0.5), phases=8,
                 ratios=(20, 50, 200), reference_ratio=4000, check_ratio=8000, no_slip_friction=1e6),
    "quick": dict(angles=(30, 60), restitutions=(0.5,), frictions=(0.5,), phases=2,
                  ratios=(10, 20), reference_ratio=100, check_ratio=None, no_slip_friction=1e6),
}
#: the measured quantities: (key, label, error kind)
QUANTITIES = (("e_n", "e_n", "relative"), ("e_t", "e_t", "absolute"), ("omega", "omega'", "relative"))
#: regimes by the reference run's sliding fraction f (share of contact steps with the Coulomb cap
#: active): sticking f < 0.1, sliding f = 1 (at the cap at every contact step), mixed between
REGIME_BOUNDS = (0.1, 1.0)
REGIMES = ("sticking", "mixed", "sliding")


def regime(sliding_fraction) -> str:
    """sticking, mixed or sliding by :data:`REGIME_BOUNDS`."""
    low, high = REGIME_BOUNDS
    return "sticking" if sliding_fraction < low else "sliding" if sliding_fraction >= high else "mixed"


def rebound_error(measured, reference) -> dict:
    """Errors of a measured rebound (e_n, e_t, omega) against the reference: e_n and omega'
    relative, e_t absolute (e_t can be near zero)."""
    return {"e_n": abs(measured[0] - reference[0]) / abs(reference[0]), "e_t": abs(measured[1] - reference[1]),
            "omega": abs(measured[2] - reference[2]) / abs(reference[2])}


def worst(errors) -> dict:
    """Worst of each quantity over a list of :func:`rebound_error` dicts (NaN for none)."""
    return {key: (max(e[key] for e in errors) if errors else float("nan")) for key, _, _ in QUANTITIES}


def oblique_cases(spec, friction_values=None):
    """(angle, e, mu) of the scan, in table order."""
    frictions = spec["frictions"] if friction_values is None else friction_values
    return [(a, e, mu) for e in spec["restitutions"] for mu in frictions for a in spec["angles"]]


def oblique_scan(cases, spec, keys, references, engine):
    """Every case at every t_c/dt and phase for one scheme: per case the measured rebounds and errors,
    per t_c/dt the CPU time per collision. ``references``: (e_n, e_t, omega) per case."""
    runs, cpu_s = [], {ratio: 0.0 for ratio in spec["ratios"]}
    for case, reference in zip(cases, references):
        angle, e, mu = case
        per_ratio = []
        for ratio in spec["ratios"]:
            measured = []
            for k in range(spec["phases"]):
                c = oblique_collide(e, mu, angle, ratio, k / spec["phases"], keys, engine)
                cpu_s[ratio] += c.cpu
                measured.append({"phase": k / spec["phases"], "e_n": c.e_n, "e_t": c.e_t, "omega": c.omega,
                                 "sliding_fraction": c.sliding_fraction,
                                 **{f"error_{q}": v for q, v in rebound_error((c.e_n, c.e_t, c.omega),
                                                                              reference).items()}})
            per_ratio.append({"tc_over_dt": ratio, "phases": measured})
        runs.append(per_ratio)
    return runs, {ratio: s / (len(cases) * spec["phases"]) for ratio, s in cpu_s.items()}


def case_errors(run_of_case, index):
    """The rebound_error dicts of every phase of one case at the ``index``-th t_c/dt."""
    return [{q: p[f"error_{q}"] for q, _, _ in QUANTITIES} for p in run_of_case[index]["phases"]]


def summarise(runs, regimes_of_cases, spec):
    """Per t_c/dt the worst errors over all cases and per regime; the orders (log-log slope over
    the last two t_c/dt, 50 -> 200 in the full scan) per regime and quantity."""
    sweep = []
    for index, ratio in enumerate(spec["ratios"]):
        by_regime = {}
        for name in ("all", *REGIMES):
            errors = [err for run, r in zip(runs, regimes_of_cases) if name in ("all", r)
                      for err in case_errors(run, index)]
            by_regime[name] = {**worst(errors), "cases": sum(1 for r in regimes_of_cases if name in ("all", r))}
        sweep.append({"tc_over_dt": ratio, "worst": by_regime})
    tail = sweep[-2:]
    orders = {name: {q: -fit_slope([s["tc_over_dt"] for s in tail], [s["worst"][name][q] for s in tail])
                     for q, _, _ in QUANTITIES} for name in ("all", *REGIMES)}
    return sweep, orders


def oblique_reference(case, ratio, engine):
    """(e_n, e_t, omega, sliding fraction) of a case with the resolved scheme at t_c/dt = ``ratio``, phase 0."""
    angle, e, mu = case
    c = oblique_collide(e, mu, angle, ratio, 0.0, {"scheme": "resolved"}, engine)
    return (c.e_n, c.e_t, c.omega), c.sliding_fraction


def cmd_oblique(args):
    """``refdem bench accuracy --oblique``: section G, the accuracy of oblique frictional impacts.

    Two equal disks (diameter 1, density 1, kn 1e4, kt/kn 2/7, eta_t/eta_n 0.5, no initial
    spin), relative speed 1 at each impact angle, e and mu, ``phases`` impact phases, each
    scheme at each t_c/dt, against the resolved scheme at ``reference_ratio`` (phase 0;
    ``check_ratio``: how much a finer reference changes the worst errors). Regimes by the
    reference's sliding fraction. Then the cases that never slide (mu = no_slip_friction)
    against the ODE of :func:`bench.collisions.sticking_reference`; last the run time per
    collision at equal e_t and omega' accuracy against the peer
    (:func:`bench.peer.oblique_equal_accuracy`)."""
    spec = dict(OBLIQUE["quick" if args.quick else "full"])
    found = schemes()
    cases = oblique_cases(spec)
    results = {"schemes": [label for label, _ in found], "oblique": {}}
    out = results["oblique"]
    out["setup"] = {key: spec[key] for key in ("angles", "restitutions", "frictions", "phases", "ratios",
                                               "reference_ratio", "check_ratio", "no_slip_friction")}
    out["setup"].update(reference_scheme="resolved", regime_bounds=list(REGIME_BOUNDS), kn=1e4, kt_over_kn=2 / 7,
                        tangential_damping=0.5, diameter=1.0, density=1.0)
    total = len(cases) * (1 + (spec["check_ratio"] is not None)) + len(found) * 2
    bar = progress_bar(total, 2, "accuracy: oblique impacts")
    done = 0
    references, fractions, checks = [], [], []
    for case in cases:
        reference, fraction = oblique_reference(case, spec["reference_ratio"], args.engine)
        references.append(reference)
        fractions.append(fraction)
        done += 1
        bar(done, total)
        if spec["check_ratio"] is not None:
            checks.append(oblique_reference(case, spec["check_ratio"], args.engine)[0])
            done += 1
            bar(done, total)
    regimes_of_cases = [regime(f) for f in fractions]
    out["cases"] = [{"angle": a, "restitution": e, "friction": mu, "sliding_fraction": f, "regime": r,
                     "reference": dict(zip(("e_n", "e_t", "omega"), ref)),
                     "check": dict(zip(("e_n", "e_t", "omega"), chk)) if checks else None}
                    for (a, e, mu), f, r, ref, chk in zip(cases, fractions, regimes_of_cases, references,
                                                         checks or [None] * len(cases))]
    out["schemes"] = {}
    rows, changes = [], []
    for label, keys in found:
        runs, cpu_s = oblique_scan(cases, spec, keys, references, args.engine)
        done += 1
        bar(done, total)
        sweep, orders = summarise(runs, regimes_of_cases, spec)
        for s in sweep:
            s["cpu_per_collision_s"] = cpu_s[s["tc_over_dt"]]
        if checks:
            # the worst errors against the finer reference: how much the reference still moves them
            recheck = [[{"phases": [{"phase": p["phase"], **{f"error_{q}": v for q, v in rebound_error(
                (p["e_n"], p["e_t"], p["omega"]), chk).items()}} for p in r["phases"]]} for r in run]
                for run, chk in zip(runs, checks)]
            sweep_check, _ = summarise(recheck, regimes_of_cases, spec)
            for s, c in zip(sweep, sweep_check):
                s["worst_against_check"] = c["worst"]
                changes += [abs(c["worst"][name][q] - s["worst"][name][q]) / s["worst"][name][q]
                            for name in ("all", *REGIMES) for q, _, _ in QUANTITIES
                            if s["worst"][name]["cases"] and s["worst"][name][q] > 0]
        out["schemes"][label] = {"keys": keys, "sweep": sweep, "orders": orders, "runs": [
            {"angle": a, "restitution": e, "friction": mu, "sweep": run} for (a, e, mu), run in zip(cases, runs)]}
        for s in sweep:
            for name in ("all", *REGIMES):
                w = s["worst"][name]
                if w["cases"]:
                    rows.append((label, s["tc_over_dt"], name, w["cases"], f"{w['e_n']:.1e}", f"{w['e_t']:.1e}",
                                 f"{w['omega']:.1e}", f"{1e3 * s['cpu_per_collision_s']:.2f}" if name == "all" else ""))
    out["reference_check"] = ({"tc_over_dt": spec["check_ratio"], "largest_relative_change": max(changes)}
                              if changes else None)

    # the cases that never slide, against the ODE of the continuous model
    stick_spec = dict(spec, frictions=(spec["no_slip_friction"],))
    stick_cases = oblique_cases(stick_spec)
    exact = [sticking_reference(e, a) for a, e, _ in stick_cases]
    reference_4000 = [oblique_reference(case, spec["reference_ratio"], args.engine)[0] for case in stick_cases]
    no_slip = {"friction": spec["no_slip_friction"], "cases": [
        {"angle": a, "restitution": e, "ode": dict(zip(("e_n", "e_t", "omega"), x)),
         "reference_error": rebound_error(r, x)} for (a, e, _), x, r in zip(stick_cases, exact, reference_4000)],
        "schemes": {}}
    no_slip["reference_worst_error"] = worst([c["reference_error"] for c in no_slip["cases"]])
    exact_rows = []
    for label, keys in found:
        runs, _ = oblique_scan(stick_cases, stick_spec, keys, exact, args.engine)
        done += 1
        bar(done, total)
        sweep, orders = summarise(runs, ["sticking"] * len(stick_cases), stick_spec)
        sweep = [{"tc_over_dt": s["tc_over_dt"], "worst": {q: s["worst"]["all"][q] for q, _, _ in QUANTITIES}}
                 for s in sweep]
        no_slip["schemes"][label] = {"sweep": sweep, "orders": orders["all"]}
        exact_rows += [(label, s["tc_over_dt"], *(f"{s['worst'][q]:.1e}" for q, _, _ in QUANTITIES)) for s in sweep]
    out["no_slip"] = no_slip
    print_oblique(out, spec, rows, exact_rows)
    out["equal_accuracy"] = oblique_equal_accuracy(out["schemes"], args.quick, args.cache)
    out["peer_check"] = lammps_oblique_check(args.cache, args.engine)
    if args.plot:
        plot_oblique(results, args.plot)
    return results


def print_oblique(out, spec, rows, exact_rows):
    """The tables of section G on stdout."""
    print(f"G. oblique frictional impacts (two unit disks, relative speed 1, kn 1e4, kt/kn 2/7, eta_t/eta_n 0.5, "
          f"no initial spin): angles {tuple(spec['angles'])} deg, e in {tuple(spec['restitutions'])}, mu in "
          f"{tuple(spec['frictions'])}, {spec['phases']} impact phases; worst errors against the resolved scheme at "
          f"t_c/dt = {spec['reference_ratio']} (e_n, omega' relative; e_t absolute); regimes by the reference's "
          f"sliding fraction f: sticking f < {REGIME_BOUNDS[0]}, sliding f = {REGIME_BOUNDS[1]:g}, mixed between")
    print(markdown_table(("scheme", "t_c/dt", "regime", "cases", "e_n", "e_t", "omega'", "CPU ms per collision"),
                         rows))
    last = spec["ratios"][-2:]
    order_rows = [(label, name, *(f"{r['orders'][name][q]:.2f}" for q, _, _ in QUANTITIES))
                  for label, r in out["schemes"].items() for name in ("all", *REGIMES)
                  if r["sweep"][-1]["worst"][name]["cases"]]
    print(f"\nconvergence order (log-log slope t_c/dt {last[0]} -> {last[1]}):")
    print(markdown_table(("scheme", "regime", "e_n", "e_t", "omega'"), order_rows))
    counts = {name: sum(1 for c in out["cases"] if c["regime"] == name) for name in REGIMES}
    print("\ncases per regime: " + ", ".join(f"{name} {n}" for name, n in counts.items()))
    if out["reference_check"]:
        print(f"reference check: against t_c/dt = {out['reference_check']['tc_over_dt']} the worst errors change "
              f"by at most {100 * out['reference_check']['largest_relative_change']:.1f} %")
    ns = out["no_slip"]
    print(f"\nno slip (mu = {ns['friction']:g}, the same angles and e): worst errors against the ODE of the "
          f"continuous model (scipy DOP853, rtol 1e-12); the resolved scheme at t_c/dt = {spec['reference_ratio']}: "
          + ", ".join(f"{label} {ns['reference_worst_error'][q]:.1e}" for q, label, _ in QUANTITIES))
    print(markdown_table(("scheme", "t_c/dt", "e_n", "e_t", "omega'"), exact_rows))
    print("order " + "; ".join(f"{label}: " + ", ".join(f"{name} {r['orders'][q]:.2f}" for q, name, _ in QUANTITIES)
                               for label, r in ns["schemes"].items()))


def plot_oblique(results, path):
    """Worst error against t_c/dt, one panel per quantity, one colour per scheme, one line style per regime."""
    plt = pyplot()
    out = results["oblique"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    styles = {"sticking": "o-", "mixed": "s--", "sliding": "^:"}
    for (q, name, kind), ax in zip(QUANTITIES, axes):
        for index, (label, r) in enumerate(out["schemes"].items()):
            for reg in REGIMES:
                sweep = [s for s in r["sweep"] if s["worst"][reg]["cases"]]
                if sweep:
                    ax.loglog([s["tc_over_dt"] for s in sweep], [s["worst"][reg][q] for s in sweep], styles[reg],
                              color=f"C{index}", label=f"{label}, {reg}")
        ax.set_xticks(results["oblique"]["setup"]["ratios"], [str(x) for x in results["oblique"]["setup"]["ratios"]])
        ax.minorticks_off()
        ax.set_xlabel("t_c/dt")
        ax.set_ylabel(f"worst {kind} error of {name}")
        ax.set_title(name)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    log(f"refdem bench: figure written to {path}")
