# %% [markdown]
# # 4. A power-law fit
#
# Cluster sizes s are fitted with a discrete power law $P(s) \propto s^{-\alpha}$ for
# $s \ge x_\mathrm{min}$ by maximum likelihood, $x_\mathrm{min}$ chosen by the smallest
# Kolmogorov-Smirnov distance (docs/powerlaw.md). First on samples drawn from a known law,
# then on the fragile-cluster sizes of the box (every seed, every frame of the shear).

# %%
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402

from refdem.analysis import frames as analysis, powerlaw  # noqa: E402
from refdem.analysis.plot import log_binned_pdf  # noqa: E402
from tutorial_box import box_trajectory, pyplot, save  # noqa: E402

rng = np.random.default_rng(1)
drawn = powerlaw.sample_discrete_powerlaw(2.5, 1, 5000, rng=rng)
known = powerlaw.fit(drawn)
print(f"drawn with alpha = 2.5: fitted {known.alpha:.3f} +- {known.alpha_stderr:.3f} (xmin {known.xmin:g})")
assert abs(known.alpha - 2.5) < 4 * known.alpha_stderr + 0.05

# %%
result = analysis.analyse(str(box_trajectory()), analysis.AnalysisOptions(bootstrap=0, permutations=10))
sizes = result.pooled_sizes
report = result.to_json()
if report["alpha"] is None:
    print(f"box: {sizes.size} cluster sizes from {report['frames']} frames: no fit ({'; '.join(report['notes'])})")
else:
    print(f"box: {sizes.size} cluster sizes from {report['frames']} frames; alpha = {report['alpha']:.3f} "
          f"+- {report['alpha_stderr']:.3f}, xmin = {report['xmin']}")

# %%
plt = pyplot()
fig, ax = plt.subplots(figsize=(5, 3.4))
s, p, _ = log_binned_pdf(drawn)
ax.loglog(s, p, "o", ms=4, label="drawn, alpha = 2.5")
grid = np.arange(int(known.xmin), int(drawn.max()) + 1)
ax.loglog(grid, known.pdf(grid) * np.mean(drawn >= known.xmin), "-", lw=1, label=f"fit {known.alpha:.2f}")
s, p, _ = log_binned_pdf(sizes)
ax.loglog(s, p, "s", ms=4, label="box: fragile clusters")
ax.set_xlabel("size s")
ax.set_ylabel("P(s)")
ax.legend(fontsize=8)
fig.tight_layout()
save(fig, "04_powerlaw.png")
