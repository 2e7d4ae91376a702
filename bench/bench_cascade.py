"""Benchmark: fragile-cluster sizes of every seed of a 10^4-disk frame, fast path vs reference.

Run:  /tmp/venv/bin/python bench/bench_cascade.py [--n 10000] [--ref-seeds 400] [--json FILE]
      [--dem TRAJ.h5 [--tiles 5] [--dem-only]]   (a real refdem frame, tiled along x)

Frames (made here, no DEM run needed; lengths in units of the small diameter):
* ``sheared``: 50:50 bidisperse disks (diameters 1 and 1.4) at area fraction 0.85, placed at
  random, relaxed by steepest descent on the harmonic overlap energy, then sheared
  quasi-statically in a Lees-Edwards cell (affine strain steps of 0.5 %, each followed by
  relaxation) to a total strain of 10 %. Contacts from geometry: mean z about 4.
* ``sparse``: the same disks at area fraction 0.81, 200 relaxation steps, then only the
  most compressed contacts are kept (``contact_graph(..., tolerance=q)`` with the overlap
  quantile q that leaves mean z = 1.8, the value docs/background.md section 5 reports for a
  flowing peer-code frame). A proxy for such a frame, not a DEM snapshot.

For each frame, z_iso (3 frictional, 4 frictionless) and rule, the table gives the wall time
of ``fragile_cluster_sizes`` for all seeds (best of 3); the times (best of 3) of two per-seed
breadth-first references in pure Python, both measured on a random subset of seeds and
extrapolated linearly to all seeds (say so in any report): "plain" allocates fresh
per-particle lists for every seed (the textbook version), "lean" keeps state only for the
particles its cascade touches (dict and set), so it costs about the cascade size per seed;
the speed-ups over each; the peak traced memory of the fast path (tracemalloc) per
particle + contact; and size statistics. Both references' results on the subset are
compared with the fast path's (any mismatch aborts). The rule's set-up (core, rattlers,
adjacency lists) is not timed for the references.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import tracemalloc
from collections import deque
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from refdem.analysis import cascade, network  # noqa: E402
from refdem.engine import neighbours  # noqa: E402


# ---------------------------------------------------------------------------------------
# frames
# ---------------------------------------------------------------------------------------
def _relax_step(x, radii, box, offset, step=0.3):
    """One steepest-descent step on sum of overlap^2 / 2 in a Lees-Edwards cell."""
    i, j, ov = neighbours.contacts_from_disks(x, radii, box=box, shear_offset=offset)
    d = x[j] - x[i]
    k = np.round(d[:, 1] / box[1])
    d[:, 1] -= k * box[1]
    d[:, 0] -= k * offset
    d[:, 0] -= box[0] * np.round(d[:, 0] / box[0])
    dist = np.sqrt(np.einsum("ij,ij->i", d, d))
    f = (ov / np.maximum(dist, 1e-12))[:, None] * d
    force = np.zeros_like(x)
    np.add.at(force, j, f)
    np.subtract.at(force, i, f)
    x = x + step * force
    # wrap: crossing y shifts x by the Lees-Edwards offset
    ky = np.floor(x[:, 1] / box[1])
    x[:, 1] -= ky * box[1]
    x[:, 0] = np.mod(x[:, 0] - ky * offset, box[0])
    return x, 2.0 * i.size / x.shape[0]


def make_frame(kind: str, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    radii = np.where(rng.permutation(n) % 2 == 0, 0.5, 0.7)
    phi = 0.85 if kind == "sheared" else 0.81
    side = float(np.sqrt(np.pi * np.sum(radii**2) / phi))
    box = (side, side)
    x = rng.uniform(0.0, side, (n, 2))
    offset = 0.0
    if kind == "sheared":
        for _ in range(200):
            x, z = _relax_step(x, radii, box, offset)
        d_gamma = 0.005
        for _ in range(20):
            offset = (offset + d_gamma * side) % side
            x[:, 0] = np.mod(x[:, 0] + d_gamma * (x[:, 1] - 0.5 * side), side)
            for _ in range(15):
                x, z = _relax_step(x, radii, box, offset)
    else:
        for _ in range(200):
            x, z = _relax_step(x, radii, box, offset)
    i, j, ov = neighbours.contacts_from_disks(x, radii, box=box, shear_offset=offset)
    tolerance = 0.0
    if kind == "sparse":   # keep the most compressed contacts: mean z = 1.8
        tolerance = float(np.quantile(ov, 1.0 - 1.8 * n / (2.0 * ov.size)))
    return network.contact_graph(n, i, j, ov, tolerance=tolerance), x, box, offset


# ---------------------------------------------------------------------------------------
# reference: one seed at a time, Python sets and a queue
# ---------------------------------------------------------------------------------------
def reference_setup(graph, z_iso, rule, fixed=None):
    adj = [graph.neighbours(k).tolist() for k in range(graph.n_particles)]
    fixed = set() if fixed is None else set(np.asarray(fixed).tolist())
    if rule == "core":
        alive = set(np.flatnonzero(cascade.isostatic_core(graph, z_iso, fixed=list(fixed) or None)).tolist())
        adj = [[w for w in adj[v] if w in alive] if v in alive else [] for v in range(len(adj))]
        can_fail = alive - fixed
    elif rule == "stable":
        can_fail = {v for v in range(len(adj)) if len(adj[v]) >= z_iso} - fixed
    else:
        can_fail = set(range(len(adj))) - fixed
    return adj, can_fail


def reference_size_plain(adj, can_fail_flags, z_iso, seed):
    """Textbook version: fresh per-particle lists for every seed (O(N) set-up per seed)."""
    if not can_fail_flags[seed]:
        return 1
    z = [len(a) for a in adj]
    unstable = [False] * len(adj)
    unstable[seed] = True
    queue = deque([seed])
    size = 1
    while queue:
        u = queue.popleft()
        for w in adj[u]:
            if unstable[w]:
                continue
            z[w] -= 1
            if can_fail_flags[w] and z[w] < z_iso:
                unstable[w] = True
                size += 1
                queue.append(w)
    return size


def reference_size(adj, can_fail, z_iso, seed):
    """Lean version: state only for the particles the cascade touches (dict and set)."""
    if seed not in can_fail:
        return 1
    lost = {}
    unstable = {seed}
    queue = [seed]
    head = 0
    while head < len(queue):
        u = queue[head]
        head += 1
        for w in adj[u]:
            if w in unstable:
                continue
            lost[w] = lost.get(w, 0) + 1
            if w in can_fail and len(adj[w]) - lost[w] < z_iso:
                unstable.add(w)
                queue.append(w)
    return len(unstable)


# ---------------------------------------------------------------------------------------
def best_of(fn, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def dem_frame(path, tiles):
    """The last frame of a refdem trajectory, repeated ``tiles`` times along the periodic x.

    A real DEM frame (contacts as written by the engine); the copies are joined through the
    periodic x boundary, so the tiled frame is itself a valid periodic packing. Wall disks
    are returned as fixed."""
    from refdem.io.h5md import Trajectory

    with Trajectory(path) as traj:
        c = traj.contacts(-1)
        wall = traj.particle_array("wall")
        x = traj.position(-1)
        lx = traj.box_size[0]
    n = len(wall)
    i, j = c["i"].astype(np.int64), c["j"].astype(np.int64)
    # a contact crossing the periodic x boundary links tile t to tile t + 1 (or t - 1)
    dx = x[j, 0] - x[i, 0]
    wrap = np.where(dx > lx / 2, -1, np.where(dx < -lx / 2, 1, 0))  # j is in the tile to the right/left
    ii, jj = [], []
    for t in range(tiles):
        ii.append(i + t * n)
        jj.append(j + ((t + wrap) % tiles) * n)
    ii, jj = np.concatenate(ii), np.concatenate(jj)
    lo, hi = np.minimum(ii, jj), np.maximum(ii, jj)
    graph = network.contact_graph(n * tiles, lo, hi)
    fixed = np.flatnonzero(np.tile(wall, tiles) != 0)
    return graph, fixed


def run(n: int, ref_seeds: int, seed: int, dem=None, tiles=5, synthetic=True):
    rows = []
    frames = {}
    kinds = (("sheared", "sparse") if synthetic else ()) + (("dem",) if dem else ())
    for kind in kinds:
        t0 = time.perf_counter()
        fixed = None
        if kind == "dem":
            graph, fixed = dem_frame(dem, tiles)
        else:
            graph, x, box, offset = make_frame(kind, n, seed)
        frames[kind] = dict(n_particles=graph.n_particles, n_contacts=graph.n_contacts,
                            mean_z=round(graph.mean_coordination, 3),
                            rattlers_z3=int(np.count_nonzero(graph.degree < 3)),
                            no_contact=int(np.count_nonzero(graph.degree == 0)),
                            core3=int(np.count_nonzero(cascade.isostatic_core(graph, 3))),
                            core4=int(np.count_nonzero(cascade.isostatic_core(graph, 4))),
                            make_seconds=round(time.perf_counter() - t0, 2))
        items = graph.n_particles + graph.n_contacts
        rng = np.random.default_rng(seed + 1)
        seeds = np.setdiff1d(np.arange(graph.n_particles), [] if fixed is None else fixed)
        subset = rng.choice(seeds, min(ref_seeds, seeds.size), replace=False)
        for z_iso in (3, 4):
            for rule in cascade.RULES:
                t_fast, sizes = best_of(
                    lambda: cascade.fragile_cluster_sizes(graph, z_iso, fixed=fixed, rule=rule))
                tracemalloc.start()
                cascade.fragile_cluster_sizes(graph, z_iso, fixed=fixed, rule=rule)
                _, peak = tracemalloc.get_traced_memory()
                tracemalloc.stop()
                adj, can_fail = reference_setup(graph, z_iso, rule, fixed)
                flags = [v in can_fail for v in range(graph.n_particles)]
                t_lean, ref = best_of(
                    lambda: [reference_size(adj, can_fail, z_iso, int(s)) for s in subset])
                t_lean *= graph.n_particles / subset.size
                t_plain, ref_plain = best_of(
                    lambda: [reference_size_plain(adj, flags, z_iso, int(s)) for s in subset])
                t_plain *= graph.n_particles / subset.size
                for name, got in (("lean", ref), ("plain", ref_plain)):
                    if not np.array_equal(np.array(got), sizes[subset]):
                        bad = int(subset[np.flatnonzero(np.array(got) != sizes[subset])[0]])
                        raise SystemExit(f"MISMATCH ({name}) {kind} z_iso={z_iso} {rule} seed {bad}")
                rows.append(dict(frame=kind, z_iso=z_iso, rule=rule, n_particles=graph.n_particles,
                                 n_contacts=graph.n_contacts, fast_s=t_fast,
                                 reference_plain_s_extrapolated=t_plain,
                                 reference_lean_s_extrapolated=t_lean,
                                 reference_seeds=int(subset.size),
                                 speedup_vs_plain=t_plain / t_fast, speedup_vs_lean=t_lean / t_fast,
                                 peak_bytes=int(peak),
                                 peak_bytes_per_item=peak / items,
                                 mean_size=float(sizes.mean()), max_size=int(sizes.max()),
                                 frac_size1=float(np.mean(sizes == 1))))
    return frames, rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000, help="particles per frame (default 10000)")
    ap.add_argument("--ref-seeds", type=int, default=400,
                    help="seeds timed with the reference, extrapolated to all (default 400)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dem", type=Path, help="also a real frame: the last frame of this refdem trajectory")
    ap.add_argument("--tiles", type=int, default=5, help="copies of the DEM frame along x (default 5)")
    ap.add_argument("--dem-only", action="store_true", help="only the DEM frame (with --dem)")
    ap.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = ap.parse_args(argv)
    frames, rows = run(args.n, args.ref_seeds, args.seed, dem=args.dem, tiles=args.tiles,
                       synthetic=not args.dem_only)
    print(f"python {platform.python_version()}, numpy {np.__version__}, one core")
    for kind, info in frames.items():
        print(f"frame {kind}: " + ", ".join(f"{k}={v}" for k, v in info.items()))
    head = (f"{'frame':8s} {'z_iso':>5s} {'rule':8s} {'fast [s]':>9s} {'plain [s]*':>10s} "
            f"{'lean [s]*':>10s} {'x plain':>8s} {'x lean':>7s} {'peak B/item':>11s} "
            f"{'mean s':>8s} {'max s':>6s} {'P(s=1)':>7s}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['frame']:8s} {r['z_iso']:5d} {r['rule']:8s} {r['fast_s']:9.4f} "
              f"{r['reference_plain_s_extrapolated']:10.3f} "
              f"{r['reference_lean_s_extrapolated']:10.3f} {r['speedup_vs_plain']:8.0f} "
              f"{r['speedup_vs_lean']:7.1f} {r['peak_bytes_per_item']:11.1f} "
              f"{r['mean_size']:8.2f} {r['max_size']:6d} {r['frac_size1']:7.3f}")
    print(f"* references timed on {rows[0]['reference_seeds']} random seeds per row and "
          "extrapolated linearly to all seeds. plain: fresh per-particle lists per seed; "
          "lean: dict/set state for touched particles only. item = particle + contact.")
    if args.json:
        args.json.write_text(json.dumps(dict(frames=frames, rows=rows,
                                             python=platform.python_version(),
                                             numpy=np.__version__), indent=2))


if __name__ == "__main__":
    main()
