"""The resolved scheme's convergence in the small shear cell of docs/accuracy.md section B, for one variant
of the scene, against a finer reference (t_c/1600).

    PYTHONPATH=. python bench/cell_variants.py ["{'contact': {'friction': 0.0}, 'walls': {'mass': 1e9}}"] [--horizon TC]

The argument: keys that replace those of the scene's ``[contact]`` and ``[walls]`` tables (a Python
dict literal; default none); ``--horizon``: the length of the run in contact times (default 20, that of
section B; one stress sample at the end below 20, else 20 samples). Prints the RMS position error at
t_c/dt = 20, 50, 100, 200, 400 and the local orders between them, then the same for the shear-stress
error, and the orders fitted over all five (compiled engine where numba imports; the errors are the
reference engine's to the bit).
"""

from __future__ import annotations

import ast
import math
import sys
import tempfile
import tomllib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import bench.accuracy as accuracy  # noqa: E402
from bench.report import fit_slope  # noqa: E402
from bench.scenes import cell_arguments, quiet_scene  # noqa: E402
from refdem.cli.scene import shear_cell_toml  # noqa: E402

RATIOS = (20, 50, 100, 200, 400)
REFERENCE_RATIO = 1600


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    horizon = 20.0
    if "--horizon" in argv:
        at = argv.index("--horizon")
        horizon = float(argv[at + 1])
        del argv[at:at + 2]
    changes = ast.literal_eval(argv[0]) if argv else {}

    def cell_scene(packing, n, width, keys=None, dt=None, steps=1, inertial_number=1e-2):
        raw = tomllib.loads(shear_cell_toml(cell_arguments(n=n, width=width, from_packing=str(packing),
                                                           inertial_number=inertial_number)))
        raw["shear"].pop("strain", None)
        raw["contact"].update(changes.get("contact", {}))
        raw["walls"].update(changes.get("walls", {}))
        timing = {"dt": dt} if dt is not None else {"dt_over_tc": raw["time"]["dt_over_tc"]}
        raw["time"] = {**timing, "steps": int(steps), **(keys or {})}
        raw["output"] = {"every": max(1, int(steps))}
        return quiet_scene(raw)

    accuracy.cell_scene = cell_scene
    from refdem.engine import compiled

    engine = "compiled" if compiled.available() else "reference"
    spec = dict(accuracy.ACCURACY["full"])
    spec["horizon_tc"] = horizon
    spec["samples"] = spec["samples"] if horizon >= 20 else 1
    packing = accuracy.prepared_cell(spec["cell_n"], spec["cell_width"], tempfile.gettempdir(),
                                     spec["cell_prepare_steps"], engine)
    tc = cell_scene(packing, spec["cell_n"], spec["cell_width"], inertial_number=spec["inertial_number"]).time.tc_min
    keys = {"scheme": "resolved"}
    reference = accuracy.cell_run(packing, spec, keys, REFERENCE_RATIO, tc, engine)
    runs = [accuracy.cell_errors(accuracy.cell_run(packing, spec, keys, r, tc, engine), reference) for r in RATIOS]
    for name, label in (("rms_position_error", "position"), ("shear_stress_error", "stress")):
        errors = [run[name] for run in runs]
        orders = [math.log(errors[i] / errors[i + 1]) / math.log(RATIOS[i + 1] / RATIOS[i])
                  for i in range(len(RATIOS) - 1)]
        print(changes, f"horizon {horizon:g} t_c, {label}:", " ".join(f"{r}: {e:.2e}" for r, e in zip(RATIOS, errors)),
              "local orders", ", ".join(f"{o:.2f}" for o in orders), f"fitted {-fit_slope(RATIOS, errors):.2f}")


if __name__ == "__main__":
    main()
