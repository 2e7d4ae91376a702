"""``refdem bench stability``: the time-step guard and named stress cases, each pass or fail.

Every case returns ``{"name", "passed", "criterion", "measured"}``: the time-step limit of
the scene validator (:func:`refdem.io.scene.stiffest_pair`) checked against the spectral radius
of a damped contact and a contact stepped with refdem's integrator, jammed packings against
the pair limit, a long elastic run, size ratio 1:10, friction 10, soft contacts, kt/kn from
0.1 to 1, strongly overlapping starts, very slow shear, and runs forced past the limit
(they must stop with a SimulationError). Energies: translational + rotational kinetic +
elastic (:func:`bench.scenes.energy_terms`), in the scenes' units.
"""

from __future__ import annotations

import io
import json
import math

import numpy as np

from refdem.io import scene as scene_module
from refdem.errors import InputError, SimulationError

from .accuracy import ACCURACY
from .report import log, markdown_table, progress_bar, pyplot
from .scenes import (cell_scene, dense_packing, dense_scene, energy_terms, gas_scene, prepared_cell, quiet_scene,
                     time_keys, with_dt)
from .timing import cpu


def step_limit(restitution, dashpot_velocity, friction=0.0, kt_over_kn=2 / 7, tangential_damping=0.5):
    """(dt_max / t_c, mode text) of the guard for a bidisperse gas with these contact parameters."""
    raw = {"domain": {"size": [10.0, 10.0]}, "particles": {"position": [[2.0, 2.0], [5.0, 5.0]], "diameter": 1.0},
           "contact": {"kn": 1e4, "restitution": restitution, "friction": friction,
                       "kt_over_kn": kt_over_kn if friction > 0 else 0.0, "tangential_damping": tangential_damping},
           "time": {"dt_over_tc": 0.02, "steps": 1, **time_keys(dashpot_velocity)}}
    scene = quiet_scene(raw)
    _, limit, mode = scene_module.stiffest_pair(scene.law, scene.initial, dashpot_velocity)
    return limit / scene.time.tc_min, mode, raw


def guard_accepts(raw, dt_over_tc):
    """(accepted, refusal message or None) of the scene ``raw`` at ``dt_over_tc`` by the time-step guard."""
    raw = json.loads(json.dumps(raw))
    raw["time"]["dt_over_tc"] = dt_over_tc
    try:
        quiet_scene(raw)
    except InputError as exc:
        if "stability limit" not in str(exc):
            raise
        return False, str(exc)
    return True, None


def amplification_radius(w, c, dashpot_velocity):
    """Spectral radius of one velocity-Verlet step of a persistent damped contact (w = omega_0 dt, c = beta/omega_0)."""
    b = c * w
    if dashpot_velocity == "half-step":
        coefficients = [1.0, -(2.0 - w * w - 2.0 * b), 1.0 - 2.0 * b]
    else:
        coefficients = [1.0, -(2.0 - w * w - 3.0 * b), 1.0 - 4.0 * b, b]
    return float(np.max(np.abs(np.roots(coefficients))))


def persistent_contact_growth(w, c, dashpot_velocity, steps=3000):
    """Amplitude growth of a contact that never lets go, stepped with refdem's own integrator
    pieces (:mod:`refdem.engine.integrate`) and normal force (:func:`refdem.engine.contact.normal_force`):
    unit mass, omega_0 = 1, dt = w. Returns max |state| over the last 100 steps / over the first 100."""
    from refdem.engine import integrate
    from refdem.engine.contact import normal_force

    x, v, f = np.zeros((1, 2)), np.array([[1.0, 0.0]]), np.zeros((1, 2))
    half = np.array([[0.5 * w]])
    amplitude = []
    with np.errstate(all="ignore"):
        for _ in range(steps):
            integrate.kick(v, f, half)
            integrate.drift(x, v, w)
            seen = integrate.predicted_velocity(v, f, half) if dashpot_velocity == "predicted" else v
            f[:, 0] = normal_force(-x[:, 0], seen[:, 0], 1.0, 2.0 * c)
            integrate.kick(v, f, half)
            amplitude.append(math.hypot(float(x[0, 0]), float(v[0, 0])))
    amplitude = np.array(amplitude)
    early, late = np.max(amplitude[:100]), np.max(amplitude[-100:])
    return float(late / early) if np.isfinite(late) else float("inf")


def run_energy(sim, steps, samples, label, track=None):
    """Run ``steps`` in ``samples`` chunks; (E, D) per sample (and ``track(sim)`` if given)."""
    bar = progress_bar(steps, sim.state.n, label)
    energy, dissipated, extra = [], [], []
    done = 0
    for k in range(1, samples + 1):
        target = (k * steps) // samples
        sim.run(target - done)
        done = target
        e, d = energy_terms(sim)
        energy.append(e)
        dissipated.append(d)
        if track is not None:
            extra.append(track(sim))
        bar(done, steps)
    return np.array(energy), np.array(dissipated), extra


def case(name, passed, criterion, **measured):
    """The result of one case: name, pass/fail, the criterion (text) and the measured numbers."""
    return {"name": name, "passed": bool(passed), "criterion": criterion, "measured": measured}


def case_step_limit(quick, cache, engine):
    from refdem.engine.contact import restitution_damping_factor
    from refdem.engine.simulate import Simulation

    grid = [(e, dv, mu, kt) for e in ((1.0, 0.7, 0.05) if quick else (1.0, 0.9, 0.7, 0.3, 0.1, 0.05, 0.01))
            for dv in ("predicted", "half-step") for mu, kt in ((0.0, 0.0), (0.5, 2 / 7), (0.5, 1.0))]
    rows, ok = [], True
    for e, dv, mu, kt in grid:
        fraction, mode, raw = step_limit(e, dv, mu, kt)
        below, _ = guard_accepts(raw, 0.98 * fraction)
        above, message = guard_accepts(raw, 1.02 * fraction)
        c = restitution_damping_factor(e)
        w_limit = fraction * math.pi / math.sqrt(1 - c * c)  # omega_0 dt at the limit (normal mode)
        # the mode that sets the limit, in its own omega dt and damping ratio
        w_mode = float(mode.split("omega dt < ")[1].split(" ")[0])
        c_mode = float(mode.split("c = ")[1])
        radius = (amplification_radius(0.98 * w_mode, c_mode, dv), amplification_radius(1.02 * w_mode, c_mode, dv))
        growth = (persistent_contact_growth(0.98 * w_mode, c_mode, dv), persistent_contact_growth(1.02 * w_mode, c_mode, dv))
        good = below and not above and radius[0] <= 1 + 1e-12 < radius[1] and growth[0] <= 1.0 + 1e-9 and growth[1] > 10
        ok &= good
        rows.append({"restitution": e, "dashpot_velocity": dv, "friction": mu, "kt_over_kn": kt,
                     "limit_dt_over_tc": fraction, "limit_omega0_dt": w_limit, "mode": mode,
                     "accepted_at_0.98": below, "refused_at_1.02": not above, "refusal": message,
                     "spectral_radius_0.98_1.02": radius, "persistent_growth_0.98_1.02": growth, "passed": good})
    # a strongly damped gas just below the limit: bounded (its energy only decays)
    fraction, mode, _ = step_limit(0.05, "predicted")
    scene = gas_scene(n=20, area_fraction=0.5, friction=0.0, restitution=0.05, ratio=1.0 / (0.98 * fraction),
                      scheme={}, seed=3)
    sim = Simulation(scene, engine=engine)
    e0 = energy_terms(sim)[0]
    energy, dissipated, _ = run_energy(sim, 500 if quick else 10_000, 10, "stability: damped gas at 0.98 limit")
    gas_ok = bool(np.all(np.isfinite(energy)) and energy.max() <= e0 * (1 + 1e-9))
    return case("step_limit", ok and gas_ok,
                "the guard accepts 0.98 and refuses 1.02 x its limit for every (e, dashpot velocity, friction, kt/kn); "
                "at the limit mode's omega dt and c the amplification matrix has spectral radius <= 1 at 0.98 and > 1 at "
                "1.02 x, and a persistent contact stepped with refdem's integrator stays bounded at 0.98 and grows > 10x "
                "at 1.02 x; a gas of 20 disks at e = 0.05 and 0.98 x the limit never gains energy",
                grid=rows, gas={"dt_over_tc": 0.98 * fraction, "mode": mode, "energy_start": e0,
                                "energy_max": float(energy.max()), "energy_end": float(energy[-1]), "passed": gas_ok})


def case_dense_margin(quick, cache, engine):
    """Jammed packings: how far below the pair limit a dense packing stays bounded (its modes are faster)."""
    from refdem.engine.simulate import Simulation

    position, diameter, box, _ = dense_packing(100, 0.85, cache=cache, log=io.StringIO())
    fractions = (0.5, 0.8, 0.98) if quick else (0.5, 0.6, 0.7, 0.8, 0.9, 0.98)
    out, ok = [], True
    for e in ((0.05, 0.7) if quick else (0.05, 0.3, 0.7, 0.9)):
        scene = dense_scene(position, diameter, box, 0.0, speed=0.01, restitution=e)
        fraction, mode, _ = step_limit(e, scene.time.dashpot_velocity)
        bounded = {}
        for f in fractions:
            sim = Simulation(with_dt(scene, f * fraction * scene.time.tc_min), engine=engine)
            e0 = energy_terms(sim)[0]
            with np.errstate(all="ignore"):
                try:
                    energy, _, _ = run_energy(sim, 500 if quick else 4000, 4, f"stability: jammed e={e} at {f} x limit")
                    bounded[f] = bool(np.all(np.isfinite(energy)) and energy.max() <= 1.5 * e0)
                except SimulationError:
                    bounded[f] = False
        largest = max([f for f in fractions if bounded[f]], default=0.0)
        ok &= bounded[fractions[0]]
        out.append({"restitution": e, "limit_dt_over_tc": fraction, "bounded": bounded, "largest_bounded_fraction": largest})
    return case("dense_packing_margin", ok,
                "a jammed packing (100 disks, area fraction 0.85, frictionless, default scheme) is bounded "
                "(energy <= 1.5 E0, finite) at 0.5 x the pair limit; reported: the largest fraction of the pair limit "
                "that stays bounded (the packing's fastest modes are faster than the pair's)", packings=out)


def case_elastic_long(quick, cache, engine):
    from refdem.engine.simulate import Simulation

    steps = 10_000 if quick else 1_000_000
    scene = gas_scene(n=20, area_fraction=0.4, friction=0.0, restitution=1.0, ratio=50, scheme={}, seed=4)
    sim = Simulation(scene, engine=engine)
    e0 = energy_terms(sim)[0]
    energy, dissipated, _ = run_energy(sim, steps, 200, "stability: elastic 20 disks")
    relative = (energy - e0) / e0
    t = np.arange(1, len(relative) + 1) / len(relative)
    slope = float(np.polyfit(t, relative, 1)[0])  # change over the whole run
    worst = float(np.max(np.abs(relative)))
    residual = float(np.std(relative - np.polyval(np.polyfit(t, relative, 1), t)))
    passed = np.all(np.isfinite(energy)) and worst < 1e-2 and abs(slope) < max(1e-3, 3 * residual)
    return case("elastic_long_run", passed,
                "e = 1, mu = 0, 20 disks at area fraction 0.4, dt = t_c/50: worst |E - E0|/E0 < 1e-2 over 200 samples "
                "and the fitted linear trend over the whole run below max(1e-3, 3 x the residual scatter)",
                steps=steps, worst_relative_energy_error=worst, fitted_trend_over_run=slope, residual_scatter=residual,
                dissipated=float(dissipated[-1]), time_tc=steps / 50)


def balance_case(name, scene, steps, criterion_extra="", check=None, engine="reference", **info):
    """Run a damped scene; pass if finite, |E + D - E0|/E0 < 1e-2 and ``check(sim, extra)`` holds."""
    from refdem.engine.simulate import Simulation

    sim = Simulation(scene, engine=engine)
    e0 = energy_terms(sim)[0]
    track = (lambda s: (float(s.contacts.overlap.max()) if len(s.contacts) else 0.0,
                        bool(np.all(np.abs(s.contacts.force_t) <= s.law.friction * np.abs(s.contacts.force_n)
                                    * (1 + 1e-12) + 1e-300)) if s.frictional else True))
    try:
        energy, dissipated, extra = run_energy(sim, steps, 20, f"stability: {name}", track)
    except SimulationError as exc:
        return case(name, False, "runs without SimulationError", error=str(exc), **info)
    balance = float(np.max(np.abs(energy + dissipated - e0)) / e0)
    largest_overlap = max(x[0] for x in extra)
    coulomb = all(x[1] for x in extra)
    extra_ok, measured = check(sim, extra) if check is not None else (True, {})
    passed = bool(np.all(np.isfinite(energy))) and balance < 1e-2 and coulomb and extra_ok
    return case(name, passed, "finite, |E + D - E0|/E0 < 1e-2 at 20 samples, |F_t| <= mu |F_n| " + criterion_extra,
                steps=steps, energy_balance_error=balance, largest_overlap=largest_overlap,
                dissipated_fraction=float(dissipated[-1] / e0), contacts_end=len(sim.contacts), **measured, **info)


def case_size_ratio(quick, cache, engine):
    scene = gas_scene(n=204, area_fraction=0.4, friction=0.5, restitution=0.7, ratio=50, scheme={}, size_ratio=10.0,
                      fraction_large=4 / 204, seed=5)

    def check(sim, extra):
        r = sim.state.radius
        big = (r[sim.contacts.i] > 1) | (r[sim.contacts.j] > 1)
        return True, {"contacts_with_large_disks_end": int(np.count_nonzero(big)), "tc": sim.scene.time.tc_min}

    return balance_case("size_ratio_1_10", scene, 400 if quick else 20_000, "(4 disks of diameter 10 among 200 of 1)",
                        check, engine, particles=scene.n)


def case_friction_10(quick, cache, engine):
    scene = gas_scene(n=100, area_fraction=0.5, friction=10.0, restitution=0.7, ratio=50, scheme={}, seed=6)

    def check(sim, extra):
        return True, {"sliding_fraction_end": float(np.mean(sim.contacts.sliding)) if len(sim.contacts) else 0.0}

    return balance_case("friction_10", scene, 400 if quick else 20_000, "(mu = 10)", check, engine)


def case_soft(quick, cache, engine):
    scene = gas_scene(n=100, area_fraction=0.5, friction=0.5, restitution=0.7, ratio=50, scheme={}, kn=100.0, seed=7)

    def check(sim, extra):
        largest = max(x[0] for x in extra)
        return largest >= 0.05, {"kn": 100.0}

    return balance_case("soft_contacts", scene, 200 if quick else 4000,
                        "and overlaps reach >= 5 % of the small diameter (kn = 100, speed 1: up to ~10 %)", check, engine)


def case_kt_over_kn(quick, cache, engine):
    out, ok = [], True
    for kt in ((0.1, 1.0) if quick else (0.1, 0.25, 2 / 7, 0.5, 1.0)):
        scene = gas_scene(n=100, area_fraction=0.5, friction=0.5, restitution=0.7, ratio=50, scheme={}, kt_over_kn=kt,
                          seed=8)
        r = balance_case(f"kt_over_kn_{kt:.3g}", scene, 300 if quick else 10_000, engine=engine)
        _, _, mode = scene_module.stiffest_pair(scene.law, scene.initial, scene.time.dashpot_velocity)
        r["measured"]["limit_mode"] = mode
        ok &= r["passed"]
        out.append(r)
    return case("kt_over_kn_0.1_to_1", ok, "each kt/kn passes the energy-balance case", cases=out)


def case_overlapping(quick, cache, engine):
    """A random placement at area fraction 0.5 shrunk affinely by 0.8 (area fraction 0.78): overlaps up to ~20 %."""
    base = gas_scene(n=100, area_fraction=0.5, friction=0.5, restitution=0.3, ratio=50, scheme={}, speed=0.0, seed=9)
    s = base.initial
    scale = 0.8
    box = (base.box.size[0] * scale, base.box.size[1] * scale)
    raw = {"domain": {"size": list(box), "periodic": [True, True]},
           "particles": {"position": np.mod(s.position * scale, box).tolist(), "diameter": (2 * s.radius).tolist(),
                         "overlap_tolerance": 1.0},
           "contact": {"kn": 1e4, "restitution": 0.3, "friction": 0.5, "kt_over_kn": 2 / 7},
           "time": {"dt_over_tc": 0.02, "steps": 1}}
    scene = quiet_scene(raw)
    from refdem.engine.simulate import Simulation

    start = Simulation(scene, engine=engine).contacts
    initial = float(start.overlap.max() / (2 * scene.initial.radius.min()))

    def check(sim, extra):
        final = float(sim.contacts.overlap.max()) if len(sim.contacts) else 0.0
        return final < 0.25 * initial * 2 * sim.state.radius.min(), {"initial_largest_overlap_fraction": initial,
                                                                    "final_largest_overlap": final}

    return balance_case("overlapping_start", scene, 300 if quick else 5000,
                        "and the largest overlap falls below a quarter of the initial one", check, engine)


def case_slow_shear(quick, cache, engine):
    from refdem.engine.simulate import Simulation

    spec = ACCURACY["quick" if quick else "full"]
    packing = prepared_cell(spec["cell_n"], spec["cell_width"], cache, spec["cell_prepare_steps"], engine)
    steps = 300 if quick else 20_000
    scene = cell_scene(packing, spec["cell_n"], spec["cell_width"], steps=steps, inertial_number=1e-4)
    sim = Simulation(scene, engine=engine)
    bar = progress_bar(steps, scene.n, "stability: slow shear")
    rows = []
    for k in range(10):
        sim.run(steps // 10)
        obs = sim.observables()
        rows.append((obs["shear_stress_wall"], obs["shear_stress_virial"], obs["normal_stress_top"], obs["strain"]))
        bar((k + 1) * (steps // 10), steps)
    tau_wall, tau_virial, normal, strain = (np.array(x) for x in zip(*rows))
    pressure = scene.walls.pressure
    mismatch = float(np.mean(np.abs(tau_wall - tau_virial)) / np.mean(np.abs(tau_wall)))
    load = float(np.max(np.abs(normal - pressure)) / pressure)
    finite = bool(np.all(np.isfinite(sim.state.position)))
    passed = finite and (quick or (mismatch < 0.05 and load < 0.05))
    return case("slow_shear_I_1e-4", passed,
                "rough-wall cell at I = 1e-4: finite, wall and virial shear stress agree within 5 % (mean over 10 "
                "samples) and the top-wall load stays within 5 % of P (quasi-static balance)" +
                ("; --quick: finite only (its packing is only partly prepared)" if quick else ""),
                steps=steps, strain=float(strain[-1]), wall_virial_mismatch=mismatch, top_load_deviation=load,
                mean_friction_coefficient=float(np.mean(tau_wall) / pressure))


def case_unstable(quick, cache, engine):
    """Runs forced past the limit (the guard bypassed) must stop with a SimulationError naming step and particles.

    Runs on a jammed packing: frictional, default scheme, 1.5 x the guard's limit (it diverges
    over about a hundred steps), and frictionless, e = 0.05, plain predicted scheme, 2, 2.2,
    2.5 and 3 x the limit (non-finite within 30 to 100 steps, some between two regular checks)."""
    from refdem.engine.simulate import Simulation

    position, diameter, box, _ = dense_packing(100, 0.85, cache=cache, log=io.StringIO())
    runs = []
    for label, friction, restitution, scheme, factor in (
            [("frictional, default scheme, 1.5 x limit", 0.5, 0.7, None, 1.5)] +
            [(f"frictionless, e = 0.05, plain/predicted, {f} x limit", 0.0, 0.05, "predicted", f)
             for f in (2.0, 2.2, 2.5, 3.0)]):
        scene = dense_scene(position, diameter, box, friction, speed=0.01, restitution=restitution, scheme=scheme)
        sim = Simulation(with_dt(scene, factor * scene.time.stability_limit), engine=engine)
        error = kind = None
        with np.errstate(all="ignore"):
            try:
                sim.run(5000)
            except Exception as exc:  # anything but a SimulationError is a failure of this case
                error, kind = str(exc), type(exc).__name__
        ok = kind == "SimulationError" and "step" in error and "particle" in error
        runs.append({"run": label, "limit_dt_over_tc": scene.time.stability_limit / scene.time.tc_min,
                     "raised": kind, "message": error, "step": sim.state.step, "passed": ok})
    return case("unstable_run_stops", all(r["passed"] for r in runs),
                "dt beyond the guard's limit on a jammed packing (Scene built directly): each run stops with a "
                "SimulationError whose message names the step and the particles, within 5000 steps", runs=runs)


#: the stability cases in the order of the report; each is ``case(quick, cache, engine)``
CASES = (case_step_limit, case_dense_margin, case_elastic_long, case_size_ratio, case_friction_10, case_soft,
         case_kt_over_kn, case_overlapping, case_slow_shear, case_unstable)


def cmd_stability(args):
    """The stability cases of ``args`` (quick, cache, plot, engine); ``passed``: every case passed."""
    if args.plot:
        pyplot()
    cases = []
    for make in CASES:
        t0 = cpu()
        result = make(args.quick, args.cache, args.engine)
        result["cpu_s"] = cpu() - t0
        cases.append(result)
        log(f"  {result['name']}: {'pass' if result['passed'] else 'FAIL'} ({result['cpu_s']:.1f} s)")
    rows = [(c["name"], "pass" if c["passed"] else "**FAIL**", summary(c), c["criterion"]) for c in cases]
    print("stability cases")
    print(markdown_table(("case", "result", "measured", "criterion"), rows))
    limits = cases[0]["measured"]["grid"]
    print("\nthe guard's limit (docs/accuracy.md): omega_0 dt < 2 (sqrt(1 + k^2 c^2) - k c), k = 2 predicted, 1 half-step")
    print(markdown_table(("e", "dashpot velocity", "mu", "kt/kn", "limit dt/t_c", "omega_0 dt", "limiting mode",
                          "spectral radius at 0.98 / 1.02", "persistent growth at 0.98 / 1.02"),
                         [(r["restitution"], r["dashpot_velocity"], r["friction"], f"{r['kt_over_kn']:.3g}",
                           f"{r['limit_dt_over_tc']:.4f}", f"{r['limit_omega0_dt']:.4f}", r["mode"],
                           "%.4f / %.4f" % tuple(r["spectral_radius_0.98_1.02"]),
                           "%.3g / %.3g" % tuple(r["persistent_growth_0.98_1.02"])) for r in limits]))
    margin = cases[1]["measured"]["packings"]
    print("\njammed packings (100 disks, 0.85, frictionless, default scheme): bounded at these fractions of the pair "
          "limit")
    print(markdown_table(("e", "limit dt/t_c", *[f"{f} x" for f in margin[0]["bounded"]], "largest bounded"),
                         [(m["restitution"], f"{m['limit_dt_over_tc']:.4f}",
                           *["yes" if b else "no" for b in m["bounded"].values()], m["largest_bounded_fraction"])
                          for m in margin]))
    results = {"cases": cases, "passed": all(c["passed"] for c in cases)}
    if args.plot:
        plot_stability(results, args.plot)
    return results


def summary(c):
    """One cell of the report: the measured numbers of case ``c`` in a phrase."""
    m = c["measured"]
    if c["name"] == "step_limit":
        return f"{sum(r['passed'] for r in m['grid'])}/{len(m['grid'])} parameter sets; gas energy {m['gas']['energy_start']:.3g} -> {m['gas']['energy_end']:.3g}"
    if c["name"] == "dense_packing_margin":
        return "; ".join(f"e={p['restitution']}: bounded up to {p['largest_bounded_fraction']} x" for p in m["packings"])
    if c["name"] == "elastic_long_run":
        return (f"{m['steps']} steps: worst {m['worst_relative_energy_error']:.2e}, trend {m['fitted_trend_over_run']:+.2e}, "
                f"scatter {m['residual_scatter']:.1e}")
    if c["name"] == "kt_over_kn_0.1_to_1":
        return "; ".join(f"{x['name'][11:]}: balance {x['measured'].get('energy_balance_error', float('nan')):.1e}"
                         for x in m["cases"])
    if c["name"] == "slow_shear_I_1e-4":
        return (f"strain {m['strain']:.2g}: wall/virial {m['wall_virial_mismatch']:.1%}, load {m['top_load_deviation']:.1%}, "
                f"mu_eff {m['mean_friction_coefficient']:.3f}")
    if c["name"] == "unstable_run_stops":
        return "; ".join(f"{r['run']}: " + (f"{r['raised']} at step {r['step']}: {r['message']}" if r["raised"] else
                                            "nothing raised") for r in m["runs"])
    if "energy_balance_error" in m:
        extra = ""
        if "initial_largest_overlap_fraction" in m:
            extra = f", overlap {m['initial_largest_overlap_fraction']:.0%} -> {m['final_largest_overlap']:.2g}"
        return (f"{m['steps']} steps: balance {m['energy_balance_error']:.1e}, largest overlap "
                f"{m['largest_overlap']:.3g}{extra}")
    return m.get("error", "")


def plot_stability(results, path):
    """The guard's limit against the damping ratio (left) and the long elastic run's energy errors (right)."""
    from refdem.engine.contact import restitution_damping_factor

    plt = pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4.2))
    c = np.linspace(0.0, 1.0, 200)
    for k, label in ((2.0, "predicted"), (1.0, "half-step")):
        left.plot(c, 2 * (np.sqrt(1 + (k * c) ** 2) - k * c), label=f"limit, {label}")
    for r in results["cases"][0]["measured"]["grid"]:
        if r["friction"] == 0:
            cc = restitution_damping_factor(r["restitution"])
            left.plot([cc], [r["limit_omega0_dt"]], "k.", ms=4)
    for e in (0.7, 0.3, 0.05):
        cc = restitution_damping_factor(e)
        left.axvline(cc, color="0.8", lw=0.6)
        left.text(cc, 1.95, f" e = {e}", fontsize=7, rotation=90, va="top")
    left.set_xlabel("damping ratio c = beta / omega_0")
    left.set_ylabel("largest stable omega_0 dt")
    left.set_title("velocity Verlet with a dashpot")
    left.legend()
    m = [x for x in results["cases"] if x["name"] == "elastic_long_run"][0]["measured"]
    right.bar(["worst |dE|/E0", "|trend|", "scatter"], [m["worst_relative_energy_error"], abs(m["fitted_trend_over_run"]),
                                                       m["residual_scatter"]])
    right.set_yscale("log")
    right.set_title(f"e = 1, mu = 0: {m['steps']} steps")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    log(f"refdem bench: figure written to {path}")
