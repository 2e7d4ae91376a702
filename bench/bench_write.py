"""CPU time of one trajectory frame write (``TrajectoryWriter.write_frame``) on a scene.

    PYTHONPATH=. python bench/bench_write.py [SCENE.toml] [--frames 40] [--repeat 3]

Prints the median CPU milliseconds per frame (process time, so other jobs on the machine
matter little), with HDF5's fletcher32 filter on and off (``refdem.io.h5md.CHECKSUM_FILTER``),
and the file size. The observables are computed once, outside the timing. docs/reliability.md
quotes it for the default scene.
"""

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from refdem.io import h5md as io_h5md  # noqa: E402
from refdem.cli.main import default_scene_path  # noqa: E402
from refdem.io.scene import load_scene  # noqa: E402
from refdem.engine.simulate import Simulation  # noqa: E402


def measure(scene, frames, repeat, folder):
    sim = Simulation(scene)
    obs = sim.observables()
    medians, size = [], 0
    for rep in range(repeat):
        path = Path(folder) / f"w{rep}.h5"
        writer = io_h5md.TrajectoryWriter(path, sim)
        times = []
        for _ in range(frames):
            sim.state.step += 1
            sim.state.time = sim.state.step * sim.dt
            start = time.process_time()
            writer.write_frame(sim, obs)
            times.append(time.process_time() - start)
        writer.close()
        size = path.stat().st_size
        os.unlink(path)
        medians.append(1000 * statistics.median(times))
    return min(medians), size


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("scene", nargs="?", default=str(default_scene_path()))
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    scene = load_scene(args.scene)
    with tempfile.TemporaryDirectory() as folder:
        for on in (True, False):
            io_h5md.CHECKSUM_FILTER = on
            ms, size = measure(scene, args.frames, args.repeat, folder)
            print(f"fletcher32 {'on ' if on else 'off'}: {ms:.2f} CPU ms per frame ({scene.n} particles), "
                  f"{args.frames} frames: {size / 1e6:.3f} MB")


if __name__ == "__main__":
    main()
