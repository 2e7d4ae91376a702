# %% [markdown]
# # 3. A fragile cluster, by hand and by the solver
#
# The isostatic cascade (docs/fragile_clusters.md): remove a seed disk; a free disk that
# has lost a contact and is left with fewer than z_iso = 3 (frictional disks) becomes
# unstable and takes its contacts with it; repeat until nothing changes. Wall disks never
# fail. The disks that failed are the seed's fragile cluster. Here it is written out as a
# loop over the contact list, and compared with refdem.analysis.cascade.fragile_cluster (rule
# "literal", the definition as written).

# %%
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402

from refdem.analysis import cascade, network  # noqa: E402
from refdem.io.h5md import Trajectory  # noqa: E402
from tutorial_box import box_trajectory, pyplot, save  # noqa: E402

Z_ISO = 3
with Trajectory(box_trajectory()) as traj:
    c = traj.contacts(-1)
    wall = traj.particle_array("wall")
    x = traj.position(-1)
    radius = 0.5 * traj.particle_array("diameter")
n = len(wall)
neighbours = [set() for _ in range(n)]
for i, j in zip(c["i"].tolist(), c["j"].tolist()):
    neighbours[i].add(j)
    neighbours[j].add(i)


def by_hand(seed):
    failed = {seed}
    changed = True
    while changed:
        changed = False
        for p in range(n):
            if p in failed or wall[p] != 0:
                continue
            lost = len(neighbours[p] & failed)
            if lost and len(neighbours[p]) - lost < Z_ISO:
                failed.add(p)
                changed = True
    return sorted(failed)


graph = network.contact_graph(n, c["i"], c["j"])
fixed = wall != 0
free_ids = np.flatnonzero(~fixed)
for seed in free_ids[::7]:
    mine = by_hand(int(seed))
    solver = cascade.fragile_cluster(graph, int(seed), Z_ISO, fixed=fixed, rule="literal").tolist()
    assert mine == solver, (seed, mine, solver)
sizes = cascade.fragile_cluster_sizes(graph, Z_ISO, fixed=fixed, rule="literal")[free_ids]
seed = int(free_ids[np.argmax(sizes)])
members = by_hand(seed)
print(f"by hand == solver for {len(free_ids[::7])} seeds; largest cluster: seed {seed}, {len(members)} disks")

# %%
plt = pyplot()
from matplotlib.collections import EllipseCollection  # noqa: E402

colour = np.tile([0.85, 0.85, 0.9, 1.0], (n, 1))
colour[fixed] = [0.5, 0.5, 0.5, 1.0]
colour[members] = [0.85, 0.1, 0.1, 1.0]
colour[seed] = [0.0, 0.0, 0.0, 1.0]
fig, ax = plt.subplots(figsize=(6, 3.6))
ax.add_collection(EllipseCollection(2 * radius, 2 * radius, 0, units="xy", offsets=x, offset_transform=ax.transData,
                                    facecolors=colour, edgecolors="k", linewidths=0.3))
ax.set_xlim(0, x[:, 0].max() + 1)
ax.set_ylim(0, x[:, 1].max() + 1)
ax.set_aspect("equal")
ax.set_title(f"fragile cluster of disk {seed} (black): {len(members)} disks", fontsize=9)
fig.tight_layout()
save(fig, "03_fragile.png")
