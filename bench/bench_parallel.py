"""Wall time per step of ``parallel`` on 1 and 2 ranks (or any list of K), same scene.

    python bench/bench_parallel.py [--n 20000] [--steps 300] [--ranks 1 2] [--repeat 2] [--engine E] [--json FILE]

The scene is a Lees-Edwards shear cell of ``--n`` bidisperse disks
(``refdem scene shear-cell --boundary lees-edwards``), prepared once: the disks are grown
to area fraction 0.80 over ``--prepare-steps`` steps by ``mpirun -n 2 python -m parallel run``
(cached in ``--work``). Each measurement is ``mpirun -n K python bench/bench_parallel.py
--worker PREPARED.h5``: rank 0 reads the restart state, every rank builds its slab,
10 warm-up steps, then ``--steps`` steps timed between barriers. The ranks are run back
to back (1, 2, 1, 2, ...) because the machine may be loaded by others; every run is reported.
``--engine``: the engine of the timed runs (default reference; the preparation runs
``python -m parallel run``'s default, auto; the bytes do not depend on it).
Per rank: owned particles, ghosts, halo messages and bytes per step, rebuilds.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def scene_text(n, prepare_steps):
    from refdem.cli.scene import DEFAULTS, shear_cell_toml

    args = dict(DEFAULTS, inertial_number=0.01, savage_number=None, width=None, from_packing=None,
                prepare_only=False, n=n, strain=1.0, boundary="lees-edwards")
    text = shear_cell_toml(argparse.Namespace(**args))
    text = text.replace("growth_steps = 20000", f"growth_steps = {prepare_steps}")
    text = text.replace("[output]", "[output]\ncontacts = false")
    return text


def model(n, ranks, cutoff=1.625, area_fraction=0.8, t_particle=0.3e-6, latency=10e-6, bandwidth=5e9):
    """Modelled parallel efficiency of slabs and of 2D blocks (square box of ``n`` bidisperse disks).

    Time per step = t_particle * (owned + ghosts)  [ghost rows are computed redundantly]
    + messages * latency + halo bytes / bandwidth + one allreduce (latency * log2 K).
    Slabs: ghosts = 2 c L n_density, from ceil(c / w) ranks on each side (w = L / K).
    2D blocks (sqrt K x sqrt K): ghosts = (4 c b + 4 c^2) n_density, 8 messages (b = L / sqrt K).
    ``t_particle``: measured serial time per particle-step (bench K = 1), ``latency``: per
    mpi4py message on a cluster network (about 10 us with Python overhead), 24 bytes per ghost.
    """
    import math

    disk_area = math.pi / 4 * 0.5 * (1 + 1.4**2)
    side = math.sqrt(n * disk_area / area_fraction)
    density = n / side**2
    rows = []
    for k in ranks:
        owned = n / k
        w = side / k
        slab_ghosts = 2 * cutoff * side * density
        slab_messages = 2 * math.ceil(cutoff / w)
        b = side / math.sqrt(k)
        block_ghosts = (4 * cutoff * b + 4 * cutoff**2) * density
        reduce = latency * max(1.0, math.log2(k))
        eff = {}
        for name, ghosts, messages in (("slabs", slab_ghosts, slab_messages), ("blocks", block_ghosts, 8)):
            step = t_particle * (owned + ghosts) + messages * latency + 24 * ghosts / bandwidth + reduce
            eff[name] = {"ghosts": ghosts, "ghost_ratio": ghosts / owned, "messages": messages,
                         "efficiency": t_particle * owned / step}
        rows.append({"n": n, "ranks": k, "slab_width_over_cutoff": w / cutoff, **eff})
    return rows


def worker(args):
    import warnings

    import numpy as np
    from mpi4py import MPI

    from parallel import SlabDecomposition
    from refdem.io.h5md import Trajectory
    from refdem.engine.simulate import Simulation
    from refdem.io.scene import scene_from_text

    from parallel import halo, reduce, simulate

    comm = MPI.COMM_WORLD
    # time spent in the per-step communication calls (waiting for the partner included)
    comm_time = [0.0]

    def timed(fn):
        def wrapper(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                comm_time[0] += time.perf_counter() - t0
        return wrapper

    halo.HaloPlan.exchange = timed(halo.HaloPlan.exchange)
    simulate.global_max = timed(reduce.global_max)
    simulate.exact_total = timed(reduce.exact_total)
    payload = None
    if comm.rank == 0:
        with Trajectory(args.worker) as traj:
            payload = (traj.scene_text, traj.restart_data())
    text, data = comm.bcast(payload, root=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = scene_from_text(text)
        sim = Simulation.from_restart(scene, data, engine=args.engine, decomposition=SlabDecomposition(comm))
        for _ in range(10):
            sim.step()
        rebuilds = sim.decomposition.rebuilds
        comm.Barrier()
        comm_time[0] = 0.0
        start = time.perf_counter()
        for _ in range(args.steps):
            sim.step()
        comm.Barrier()
        elapsed = time.perf_counter() - start
    stats = comm.gather(dict(sim.decomposition.stats(sim), rebuilds=sim.decomposition.rebuilds - rebuilds,
                             comm_seconds_per_step=comm_time[0] / args.steps), root=0)
    if comm.rank == 0:
        print(json.dumps({"ranks": comm.size, "n": scene.n, "steps": args.steps, "seconds": elapsed,
                          "seconds_per_step": elapsed / args.steps, "contacts_rank0": len(sim.contacts),
                          "per_rank": stats}))


def launch(k, prepared, steps, mpirun, engine="reference"):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([mpirun, "-n", str(k), sys.executable, __file__, "--worker", str(prepared),
                          "--steps", str(steps), "--engine", engine], capture_output=True, text=True, env=env,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=20000)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--prepare-steps", type=int, default=2000)
    p.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--work", default="/tmp/refdem_bench_parallel")
    p.add_argument("--json", metavar="FILE")
    p.add_argument("--engine", choices=("reference", "compiled", "auto"), default="reference",
                   help="engine of the timed runs (default reference)")
    p.add_argument("--model", action="store_true", help="print the modelled efficiency table (slabs vs 2D blocks)")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        return worker(args)
    if args.model:
        print("| N | K | slab width / cutoff | slabs: ghosts/owned, msgs, efficiency | 2D blocks: ghosts/owned, msgs, "
              "efficiency |\n|---|---|---|---|---|")
        for n in (20_000, 10**6, 10**7):
            for row in model(n, (2, 64, 256, 1024)):
                s, b = row["slabs"], row["blocks"]
                print(f"| {n:.0e} | {row['ranks']} | {row['slab_width_over_cutoff']:.2f} | {s['ghost_ratio']:.3f}, "
                      f"{s['messages']}, {100 * s['efficiency']:.0f} % | {b['ghost_ratio']:.3f}, {b['messages']}, "
                      f"{100 * b['efficiency']:.0f} % |")
        return None
    mpirun = shutil.which("mpirun", path=str(Path(sys.executable).parent)) or shutil.which("mpirun")
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    prepared = work / f"le_{args.n}_{args.prepare_steps}.h5"
    if not prepared.exists():
        toml = work / f"le_{args.n}.toml"
        toml.write_text(scene_text(args.n, args.prepare_steps))
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        t0 = time.perf_counter()
        subprocess.run([mpirun, "-n", "2", sys.executable, "-m", "parallel", "run", str(toml), "--steps",
                        str(args.prepare_steps), "-o", str(prepared), "--quiet"], check=True, env=env)
        print(f"prepared {prepared} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    runs = []
    for r in range(args.repeat):
        for k in args.ranks:
            result = launch(k, prepared, args.steps, mpirun, args.engine)
            runs.append(result)
            ghosts = [s["ghosts"] for s in result["per_rank"]]
            print(f"K={k}: {1e3 * result['seconds_per_step']:.2f} ms/step, ghosts per rank {ghosts}, "
                  f"halo bytes/step per rank {[s['halo_bytes'] for s in result['per_rank']]}, in exchange/allreduce "
                  f"{[round(1e3 * s['comm_seconds_per_step'], 2) for s in result['per_rank']]} ms/step, "
                  f"load {os.getloadavg()[0]:.2f}", file=sys.stderr)
    best = {k: min(r["seconds_per_step"] for r in runs if r["ranks"] == k) for k in args.ranks}
    base = best[min(args.ranks)]
    summary = {"n": args.n, "steps": args.steps, "engine": args.engine, "machine_cpus": os.cpu_count(), "runs": runs,
               "best_seconds_per_step": best,
               "speedup_vs_%d" % min(args.ranks): {k: base / v for k, v in best.items()},
               "load_average": os.getloadavg()}
    text = json.dumps(summary, indent=1)
    if args.json:
        Path(args.json).write_text(text + "\n")
    print(json.dumps({"best_seconds_per_step": best, "speedup": summary["speedup_vs_%d" % min(args.ranks)]}))


if __name__ == "__main__":
    main()
