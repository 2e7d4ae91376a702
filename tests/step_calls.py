"""The Python functions of refdem that one ``Simulation.step`` calls, by file (docs/architecture.md).

``python tests/step_calls.py`` (from the repository root): the small walled shear cell of
``tools_scenes.small_walls_scene`` in its shear stage, three steps to warm up, then one step
under :func:`sys.setprofile`; prints the count, the count per file and every function in the
order of its first call.
"""

import collections
import sys
import tempfile
from pathlib import Path


def step_calls():
    """(file name, qualified name) of every refdem function one step calls, in order of first call."""
    import refdem

    sys.path.insert(0, str(Path(__file__).parent))
    from tools_scenes import small_walls_scene

    sim = refdem.Simulation(refdem.load_scene(small_walls_scene(Path(tempfile.mkdtemp()))))
    for _ in range(3):
        sim.step()
    seen = {}

    def profile(frame, event, arg):
        if event == "call":
            code = frame.f_code
            seen.setdefault((code.co_filename, code.co_qualname), None)

    sys.setprofile(profile)
    sim.step()
    sys.setprofile(None)
    return [(Path(f).name, name) for f, name in seen if "/refdem/" in f or "/parallel/" in f]


if __name__ == "__main__":
    calls = step_calls()
    files = collections.Counter(f for f, _ in calls)
    print(len(calls), "functions in", len(files), "files:", dict(files))
    for f, name in calls:
        print(f"  {f}: {name}")
