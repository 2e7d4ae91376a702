# %% [markdown]
# # 5. A stick-slip series
#
# Under slow shear the elastic energy (the paper's $\sum\delta^2$) builds up while the
# packing sticks and drops when it slips; the wall shear stress follows (docs/stickslip.md).
# refdem.analysis.stickslip.slip_events finds the slips as intervals where dE/dt falls below a
# threshold of a few robust spreads.

# %%
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402

from refdem.analysis import stickslip  # noqa: E402
from refdem.io.h5md import Trajectory  # noqa: E402
from tutorial_box import box_trajectory, pyplot, save  # noqa: E402

with Trajectory(box_trajectory()) as traj:
    _, t, energy = traj.observable("elastic_energy")
    _, _, stress = traj.observable("shear_stress_wall")
    _, _, strain = traj.observable("strain")
    _, _, kinetic = traj.observable("kinetic_energy_fluct")
sheared = strain > 0
t, energy, stress, kinetic = t[sheared], energy[sheared], stress[sheared], kinetic[sheared]
slips = stickslip.slip_events(t, energy, stress, kinetic)
r = stickslip.pearson(energy, stress)
print(f"{len(slips)} slip events over {t[-1] - t[0]:.3g} time units; stick fraction {slips.stick_fraction:.2f}; "
      f"Pearson r(E, tau) = {r:.2f}")
assert t.size > 50 and np.all(np.isfinite(energy))

# %%
plt = pyplot()
fig, (a1, a2) = plt.subplots(2, 1, figsize=(6, 4), sharex=True)
a1.plot(t, energy, lw=0.8)
a1.set_ylabel("sum overlap^2")
a2.plot(t, stress, lw=0.8, color="C1")
a2.set_ylabel("wall shear stress")
a2.set_xlabel("time")
for event in slips:
    for ax in (a1, a2):
        ax.axvspan(event.start_time, event.end_time, color="r", alpha=0.2, lw=0)
fig.tight_layout()
save(fig, "05_stickslip.png")
