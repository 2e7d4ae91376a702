# %% [markdown]
# # 1. A binary collision and its restitution
#
# Two disks approach head-on. The linear spring-dashpot law (docs/physics.md section 2)
# makes the collision a damped oscillator of the overlap, with contact time
# $t_c = \pi/\sqrt{\omega_0^2-\beta^2}$ and restitution $e = \exp(-\beta t_c)$.
# refdem sets the dashpot from the restitution asked for, so the measured ratio of
# speeds after and before should be that $e$.

# %%
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402

import refdem  # noqa: E402
from tutorial_box import pyplot, save  # noqa: E402

E = 0.7
scene = refdem.scene_from_dict({
    "domain": {"size": [10.0, 10.0], "periodic": [True, True]},
    "particles": {"position": [[4.0, 5.0], [5.02, 5.0]], "velocity": [[0.5, 0.0], [-0.5, 0.0]],
                  "diameter": 1.0},
    "contact": {"kn": 1e4, "restitution": E},
    "time": {"dt_over_tc": 0.02, "steps": 1},
    "output": {"every": 1},
})
sim = refdem.Simulation(scene)

# %% [markdown]
# Step until the disks separate, recording the relative normal velocity and the overlap.

# %%
times, v_rel, overlap = [], [], []
while True:
    sim.run(1)
    s = sim.state
    times.append(s.time)
    v_rel.append(s.velocity[1, 0] - s.velocity[0, 0])
    overlap.append(1.0 - (s.position[1, 0] - s.position[0, 0]))
    if len(times) > 20 and overlap[-1] < 0 and v_rel[-1] > 0:
        break
e_measured = v_rel[-1] / 1.0  # approach speed 1
tc = scene.time.tc_min
print(f"restitution asked {E}, measured {e_measured:.5f}; contact time t_c = {tc:.5g}")
assert abs(e_measured - E) < 2e-3

# %%
plt = pyplot()
fig, ax = plt.subplots(figsize=(5, 3))
t = np.array(times) / tc
ax.plot(t, np.array(overlap) * 1e3, label="overlap (1e-3 d)")
ax.plot(t, v_rel, label="relative velocity")
ax.axhline(E, color="grey", lw=0.5, ls="--")
ax.set_xlabel("time / t_c")
ax.legend()
fig.tight_layout()
save(fig, "01_collision.png")
