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


def equal_accuracy(collisions, spec, cache):
    """F. Run time per simulated collision at restitution error 1e-3, against the peer.

    A particle in a packing spends (t_c/dt) steps per contact time, so the CPU time per
    particle and contact time is (t_c/dt at the target error) / (particle-steps/s). The
    particle-steps/s are measured here on the jammed N = 10^4 periodic packing (10^3 with
    --quick) for each scheme, with the reference force functions and, when numba is
    installed, the compiled ones; the peer's from ``peer.json``."""
    from refdem.engine.simulate import Simulation, engine_name

    peer = peer_numbers()
    n = 1000 if spec["phases"] < 16 else 10000
    position, diameter, box, _ = dense_packing(n, 0.85, cache=cache, log=io.StringIO())
    peer_ratio = steps_for_error(list(peer["restitution_error"]), list(peer["restitution_error"].values()))
    peer_best = max(peer["particle_steps_per_s"].values())
    out = {"target_error": TARGET_ERROR, "n": n, "peer": {"tc_over_dt": peer_ratio,
                                                          "particle_steps_per_s": peer["particle_steps_per_s"],
                                                          "us_per_particle_tc": 1e6 * peer_ratio / peer_best},
           "schemes": {}}
    engines = ["reference"] + (["compiled"] if engine_name("auto") == "compiled" else [])
    rows = []
    for label, result in collisions.items():
        sweep = result["sweep"]
        ratio = steps_for_error([r["tc_over_dt"] for r in sweep], [r["worst_restitution_error"] for r in sweep])
        entry = {"tc_over_dt": ratio, "engines": {}}
        for engine in engines:
            scene = dense_scene(position, diameter, box, 0.5, speed=0.01, scheme=result["keys"])
            sim = Simulation(scene, engine=engine)
            sim.run(5)
            chunk, times = timed_chunks(sim, 60 if n >= 10000 else 150, 3, cpu)
            rate = n * chunk / min(times)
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
