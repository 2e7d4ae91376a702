"""refdem against the peer C++ code at equal accuracy (``refdem bench accuracy``, section F).

The peer's numbers are data (``peer.json`` beside this module, from docs/background.md):
its restitution error against t_c/dt and its particle-steps per second. refdem's are measured
in the same run: t_c/dt at the target error from the collision sweep, particle-steps/s on a
jammed periodic packing with each engine.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

from .report import markdown_table
from .scenes import dense_packing, dense_scene
from .timing import cpu, timed_chunks

#: the file of the peer's numbers
PEER_FILE = Path(__file__).with_name("peer.json")
#: the accuracy at which run time is compared (relative restitution error)
TARGET_ERROR = 1e-3


def peer_numbers(path=PEER_FILE) -> dict:
    """The peer's numbers: ``restitution_error`` {t_c/dt (int): relative error} and
    ``particle_steps_per_s`` {system: particle-steps per second on one core}."""
    data = json.loads(Path(path).read_text())
    return {"restitution_error": {int(ratio): float(error) for ratio, error in data["restitution_error"].items()},
            "particle_steps_per_s": dict(data["particle_steps_per_s"])}


def steps_for_error(ratios, errors, target=TARGET_ERROR):
    """t_c/dt at which the error reaches ``target``: log-log interpolation between the first
    two ratios that bracket it (None if never reached; extrapolated from the last two if the
    finest one is still above)."""
    pairs = sorted(zip(ratios, errors))
    if pairs[0][1] <= target:
        return float(pairs[0][0])
    for (r0, e0), (r1, e1) in zip(pairs, pairs[1:]):
        if e1 <= target:  # the first pair that brackets the target (e0 > target)
            slope = math.log(e1 / e0) / math.log(r1 / r0)
            return float(r0 * (target / e0) ** (1.0 / slope))
    (r0, e0), (r1, e1) = pairs[-2], pairs[-1]
    if e1 <= target:
        return float(r1)
    slope = math.log(e1 / e0) / math.log(r1 / r0)
    return float(r1 * (target / e1) ** (1.0 / slope)) if slope < 0 else None


def particle_steps_per_s(keys, position, diameter, box, engine) -> float:
    """Particle-steps per CPU second of one scheme (``keys``: [time] keys) on the listed packing:
    frictional (mu = 0.5, e = 0.7, kt/kn = 2/7, dt = t_c/50), random speeds 0.01, the best of 3
    chunks of 20 steps (50 for n < 10^4) after 5 steps."""
    from refdem.engine.simulate import Simulation

    n = len(diameter)
    sim = Simulation(dense_scene(position, diameter, box, 0.5, speed=0.01, scheme=keys), engine=engine)
    sim.run(5)
    chunk, times = timed_chunks(sim, 60 if n >= 10000 else 150, 3, cpu)
    return n * chunk / min(times)


def timed_engines():
    """The engines whose particle-steps/s are measured: the reference one, and the compiled one
    when numba is installed."""
    from refdem.engine.simulate import engine_name

    return ["reference"] + (["compiled"] if engine_name("auto") == "compiled" else [])


def equal_accuracy(collisions, spec, cache):
    """F. Run time per simulated collision at restitution error 1e-3, against the peer.

    A particle in a packing spends (t_c/dt) steps per contact time, so the CPU time per
    particle and contact time is (t_c/dt at the target error) / (particle-steps/s). The
    particle-steps/s are measured here on the jammed N = 10^4 periodic packing (10^3 with
    --quick) for each scheme, with the reference force functions and, when numba is
    installed, the compiled ones; the peer's from ``peer.json``."""
    peer = peer_numbers()
    n = 1000 if spec["phases"] < 16 else 10000
    position, diameter, box, _ = dense_packing(n, 0.85, cache=cache, log=io.StringIO())
    peer_ratio = steps_for_error(list(peer["restitution_error"]), list(peer["restitution_error"].values()))
    peer_best = max(peer["particle_steps_per_s"].values())
    out = {"target_error": TARGET_ERROR, "n": n, "peer": {"tc_over_dt": peer_ratio,
                                                          "particle_steps_per_s": peer["particle_steps_per_s"],
                                                          "us_per_particle_tc": 1e6 * peer_ratio / peer_best},
           "schemes": {}}
    engines = timed_engines()
    rows = []
    for label, result in collisions.items():
        sweep = result["sweep"]
        ratio = steps_for_error([r["tc_over_dt"] for r in sweep], [r["worst_restitution_error"] for r in sweep])
        entry = {"tc_over_dt": ratio, "engines": {}}
        for engine in engines:
            rate = particle_steps_per_s(result["keys"], position, diameter, box, engine)
            us = None if ratio is None else 1e6 * ratio / rate
            entry["engines"][engine] = {"particle_steps_per_s": rate, "us_per_particle_tc": us}
            rows.append((label, engine, "-" if ratio is None else f"{ratio:.0f}", f"{rate / 1e6:.2f}",
                         "-" if us is None else f"{us:.2f}",
                         "-" if us is None else f"{out['peer']['us_per_particle_tc'] / us:.1f}"))
        out["schemes"][label] = entry
    rows.append(("peer C++ code (docs/background.md)", "-", f"{peer_ratio:.0f}", f"{peer_best / 1e6:.1f} (best case)",
                 f"{out['peer']['us_per_particle_tc']:.2f}", "1.0"))
    print(f"\nF. equal accuracy (docs/accuracy.md section F): CPU time per particle and contact time at worst restitution error {TARGET_ERROR:g} "
          f"(t_c/dt needed, from A; particle-steps/s of the jammed frictional N = {n} packing, this machine, one core)")
    print(markdown_table(("scheme", "force functions", "t_c/dt for 1e-3", "M particle-steps/s",
                          "us per particle per t_c", "peer time / this time"), rows))
    return out


# ----------------------------------------------------------------------------- G. oblique impacts
#: the accuracies of the oblique comparison (absolute e_t error; relative error of the rebound spin)
OBLIQUE_TARGETS = (5e-3, 1e-3)
#: the scheme in refdem that integrates as the peer does (velocity Verlet, the dashpot at the
#: half-step velocity, the Coulomb cap tested once per step: LAMMPS GRANULAR)
PEER_SCHEME = "plain/half-step"
#: the rebound quantities of the comparison: (key in the oblique sweep, label)
OBLIQUE_QUANTITIES = (("e_t", "e_t"), ("omega", "omega'"))


def needed_ratio(sweep, quantity, target):
    """(t_c/dt at which the worst error of ``quantity`` over all cases reaches ``target``,
    extrapolated?) from an oblique sweep (:func:`steps_for_error`, log-log); extrapolated: the
    finest t_c/dt is still above the target."""
    ratios = [s["tc_over_dt"] for s in sweep]
    errors = [s["worst"]["all"][quantity] for s in sweep]
    return steps_for_error(ratios, errors, target), min(errors) > target


def oblique_equal_accuracy(schemes, quick, cache):
    """Run time per simulated oblique collision at equal accuracy, each scheme against the peer's.

    For each target error (:data:`OBLIQUE_TARGETS`) and scheme: the t_c/dt needed for the worst
    e_t error and for the worst omega' error of the oblique scan, the binding one (the larger),
    and the CPU time per particle and contact time, (t_c/dt) / (particle-steps/s), with the
    particle-steps/s measured here on the jammed frictional packing of section F (N = 10^4,
    10^3 with --quick) with each engine. The peer's t_c/dt is that of :data:`PEER_SCHEME` (the
    scheme LAMMPS integrates), its particle-steps/s the best of ``peer.json``. ``schemes``: the
    ``oblique["schemes"]`` dict of :func:`bench.accuracy.cmd_oblique`."""
    peer = peer_numbers()
    peer_best = max(peer["particle_steps_per_s"].values())
    n = 1000 if quick else 10000
    position, diameter, box, _ = dense_packing(n, 0.85, cache=cache, log=io.StringIO())
    engines = timed_engines()
    rates = {label: {engine: particle_steps_per_s(r["keys"], position, diameter, box, engine) for engine in engines}
             for label, r in schemes.items()}
    out = {"targets": list(OBLIQUE_TARGETS), "n": n, "peer_scheme": PEER_SCHEME,
           "peer_particle_steps_per_s": peer_best, "by_target": []}
    rows = []
    for target in OBLIQUE_TARGETS:
        needed = {}
        for label, r in schemes.items():
            per_q = {q: needed_ratio(r["sweep"], q, target) for q, _ in OBLIQUE_QUANTITIES}
            ratios = [ratio for ratio, _ in per_q.values()]
            needed[label] = {"tc_over_dt": {q: ratio for q, (ratio, _) in per_q.items()},
                             "extrapolated": {q: flag for q, (_, flag) in per_q.items()},
                             "binding_tc_over_dt": None if None in ratios else max(ratios)}
        peer_ratio = needed[PEER_SCHEME]["binding_tc_over_dt"]
        peer_us = None if peer_ratio is None else 1e6 * peer_ratio / peer_best
        entry = {"target_error": target, "peer": {"tc_over_dt": peer_ratio, "us_per_particle_tc": peer_us},
                 "schemes": {}}
        for label, need in needed.items():
            ratio = need["binding_tc_over_dt"]
            engines_out = {}
            for engine, rate in rates[label].items():
                us = None if ratio is None else 1e6 * ratio / rate
                own = None if peer_ratio is None else 1e6 * peer_ratio / rates[PEER_SCHEME][engine]
                engines_out[engine] = {"particle_steps_per_s": rate, "us_per_particle_tc": us,
                                       "peer_time_over_this": None if None in (us, peer_us) else peer_us / us,
                                       "peer_scheme_time_over_this": None if None in (us, own) else own / us}
                rows.append((f"{target:g}", label, engine, *(ratio_text(need, q) for q, _ in OBLIQUE_QUANTITIES),
                             f"{rate / 1e6:.2f}", "-" if us is None else f"{us:.1f}",
                             *("-" if engines_out[engine][key] is None else f"{engines_out[engine][key]:.2f}"
                               for key in ("peer_scheme_time_over_this", "peer_time_over_this"))))
            entry["schemes"][label] = {**need, "engines": engines_out}
        rows.append((f"{target:g}", f"peer C++ code ({PEER_SCHEME}'s t_c/dt)", "-",
                     *(ratio_text(needed[PEER_SCHEME], q) for q, _ in OBLIQUE_QUANTITIES),
                     f"{peer_best / 1e6:.1f} (best case)", "-" if peer_us is None else f"{peer_us:.1f}", "-", "1.00"))
        out["by_target"].append(entry)
    print(f"\nequal accuracy, oblique impacts: t_c/dt at which the worst e_t error (absolute) and the worst omega' "
          f"error (relative) of the scan reach the target (log-log in the sweep; * extrapolated beyond the finest "
          f"t_c/dt), CPU time per particle and contact time at the larger of the two (particle-steps/s of the "
          f"jammed frictional N = {n} packing, this machine, one core); the peer integrates as {PEER_SCHEME}")
    print(markdown_table(("target", "scheme", "force functions", "t_c/dt for e_t", "t_c/dt for omega'",
                          "M particle-steps/s", "us per particle per t_c",
                          f"{PEER_SCHEME} time / this time (same force functions)", "peer time / this time"), rows))
    return out


def ratio_text(need, quantity) -> str:
    """The t_c/dt of one quantity as a table cell: '-' if never reached, a * if extrapolated."""
    ratio = need["tc_over_dt"][quantity]
    return "-" if ratio is None else f"{ratio:.0f}" + ("*" if need["extrapolated"][quantity] else "")


#: the oblique impacts run by LAMMPS to check that plain/half-step is the peer: one case per
#: regime of section G (angle in degrees, e, mu), at t_c/dt 50, impact phase 0
PEER_CHECK_CASES = {"sticking": (30, 0.5, 0.5), "mixed": (60, 0.5, 0.5), "sliding": (60, 0.9, 0.1)}
#: t_c/dt and t_c/dt of the reference (the resolved scheme) of the LAMMPS check
PEER_CHECK_RATIO, PEER_CHECK_REFERENCE = 50, 4000


def lammps_rebound(restitution, friction, angle, ratio, folder, lmp):
    """(e_n, e_t, omega') of one oblique impact (impact phase 0) run by LAMMPS.

    The scene of :func:`bench.collisions.oblique_scene` with the peer's scheme is written as
    TOML into ``folder``, exported by :func:`refdem.io.lammps_export.export_lammps`
    (``pair_style granular``: hooke, tsuji damping matched to refdem's eta_n, linear_history)
    for the steps :func:`bench.collisions.oblique_collide` allows (the disks separate well
    before), run by ``lmp``, and :func:`bench.collisions.rebound` taken from its last frame."""
    import subprocess
    import warnings

    import numpy as np

    from refdem.io.lammps_export import export_lammps
    from refdem.io.scene import _dump_toml

    from .collisions import oblique_scene_dict, rebound

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scene.toml").write_text(_dump_toml(oblique_scene_dict(restitution, friction, angle, ratio, 1e-13,
                                                                     "half-step")))
    steps = int(4 * ratio) + 20
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        export_lammps(folder / "scene.toml", folder / "lammps", steps=steps, every=steps)
    subprocess.run([lmp, "-in", "in.lmp", "-log", "log.lammps", "-screen", "none"], cwd=folder / "lammps",
                   check=True, capture_output=True)
    lines = (folder / "lammps" / "dump.lammpstrj").read_text().splitlines()
    header = max(k for k, line in enumerate(lines) if line.startswith("ITEM: ATOMS"))
    columns = lines[header].split()[2:]
    rows = np.array([[float(x) for x in line.split()] for line in lines[header + 1:header + 3]])
    column = dict(zip(columns, rows.T))
    d = np.array([column["x"][1] - column["x"][0], column["y"][1] - column["y"][0]])
    d -= 10.0 * np.round(d / 10.0)  # the 10 x 10 periodic box of the scene
    dv = np.array([column["vx"][1] - column["vx"][0], column["vy"][1] - column["vy"][0]])
    return rebound(d, dv, column["omegaz"], angle)


def lammps_oblique_check(folder, engine="reference"):
    """Does refdem's plain/half-step scheme integrate oblique impacts as the peer does? For each
    case of :data:`PEER_CHECK_CASES` at t_c/dt = :data:`PEER_CHECK_RATIO`: the errors of the
    LAMMPS run (:func:`lammps_rebound`) and of plain/half-step against the resolved scheme at
    t_c/dt = :data:`PEER_CHECK_REFERENCE` (e_n, omega' relative, e_t absolute), and their
    difference. Skipped (``{"skipped": reason}``, one line) where no ``lmp`` is on PATH."""
    from refdem.io.lammps_export import lammps_binary

    from .accuracy import rebound_error
    from .collisions import oblique_collide

    lmp = lammps_binary()
    if lmp is None:
        print("\nLAMMPS check of the peer's scheme: skipped (no lmp or lmp_serial on PATH)")
        return {"skipped": "no lmp or lmp_serial on PATH"}
    out = {"tc_over_dt": PEER_CHECK_RATIO, "reference_tc_over_dt": PEER_CHECK_REFERENCE, "lmp": lmp, "cases": {}}
    rows = []
    for name, (angle, e, mu) in PEER_CHECK_CASES.items():
        reference = oblique_collide(e, mu, angle, PEER_CHECK_REFERENCE, 0.0, {"scheme": "resolved"}, engine)[:3]
        peer = lammps_rebound(e, mu, angle, PEER_CHECK_RATIO, Path(folder) / f"peer_oblique_{name}", lmp)
        twin = oblique_collide(e, mu, angle, PEER_CHECK_RATIO, 0.0, "half-step", engine)[:3]
        errors = {"lammps": rebound_error(peer, reference), PEER_SCHEME: rebound_error(twin, reference)}
        out["cases"][name] = {"angle": angle, "restitution": e, "friction": mu,
                              "lammps": dict(zip(("e_n", "e_t", "omega"), peer)),
                              PEER_SCHEME: dict(zip(("e_n", "e_t", "omega"), twin)), "errors": errors}
        rows.append((name, f"{angle} / {e} / {mu}", *(f"{errors['lammps'][q]:.2e} / {errors[PEER_SCHEME][q]:.2e}"
                                                       for q in ("e_n", "e_t", "omega"))))
    print(f"\nLAMMPS check of the peer's scheme ({lmp}): errors at t_c/dt = {PEER_CHECK_RATIO}, impact phase 0, of "
          f"LAMMPS / refdem {PEER_SCHEME} against the resolved scheme at t_c/dt = {PEER_CHECK_REFERENCE}")
    print(markdown_table(("regime", "angle / e / mu", "e_n", "e_t", "omega'"), rows))
    return out
