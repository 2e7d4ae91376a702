"""Start-up of an engine: imports and the scene, then building a Simulation and 2 steps (wall seconds).

    PYTHONPATH=. python bench/kernel_load.py reference|compiled

With the compiled engine and its kernels in the numba cache, the second number is the cost
of importing numba and loading the cached kernels (docs/performance.md, "The default demo").
"""

import sys
import time

t0 = time.perf_counter()
import refdem  # noqa: E402
from refdem.cli.main import default_scene_path  # noqa: E402

scene = refdem.load_scene(default_scene_path())
t1 = time.perf_counter()
sim = refdem.Simulation(scene, engine=sys.argv[1]); sim.run(2)
t2 = time.perf_counter()
print(sys.argv[1], f"imports+scene {t1-t0:.2f} s, Simulation + 2 steps {t2-t1:.2f} s")
