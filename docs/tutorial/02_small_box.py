# %% [markdown]
# # 2. A small box and its contact network
#
# 72 bidisperse disks between rough walls (rows of glued disks), the top wall held at
# pressure P = 1 and moved along x: a tiny shear cell (docs/shear_cell.md). After the run,
# the last frame's contacts form the network: one line per touching pair.

# %%
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402

from refdem.io.h5md import Trajectory  # noqa: E402
from tutorial_box import box_trajectory, pyplot, save  # noqa: E402

path = box_trajectory()
with Trajectory(path) as traj:
    x = traj.position(-1)
    radius = 0.5 * traj.particle_array("diameter")
    wall = traj.particle_array("wall")
    c = traj.contacts(-1)
    box = traj.box_size
    n_frames = traj.n_frames
free = wall == 0
z = np.bincount(np.concatenate([c["i"], c["j"]]), minlength=len(x))
print(f"{n_frames} frames; last frame: {len(c['i'])} contacts, mean contacts per free disk {z[free].mean():.2f}")
assert len(c["i"]) > 50

# %%
plt = pyplot()
from matplotlib.collections import EllipseCollection, LineCollection  # noqa: E402

d = x[c["j"]] - x[c["i"]]
d[:, 0] -= box[0] * np.round(d[:, 0] / box[0])          # periodic along x: nearest image
fig, ax = plt.subplots(figsize=(6, 3.6))
ax.add_collection(EllipseCollection(2 * radius, 2 * radius, 0, units="xy", offsets=x, offset_transform=ax.transData,
                                    facecolors=np.where(free[:, None], [0.8, 0.85, 1.0, 1.0], [0.5, 0.5, 0.5, 1.0]),
                                    edgecolors="k", linewidths=0.3))
width = 0.5 + 3 * c["force_n"] / c["force_n"].max()       # line width ~ normal force
ax.add_collection(LineCollection(np.stack([x[c["i"]], x[c["i"]] + d], axis=1), colors="r", linewidths=width))
ax.set_xlim(0, box[0])
ax.set_ylim(0, x[:, 1].max() + 1)
ax.set_aspect("equal")
ax.set_title("contact network (line width ~ normal force)", fontsize=9)
fig.tight_layout()
save(fig, "02_network.png")
