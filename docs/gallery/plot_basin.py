"""
# A basin of convergence

2 000 random starts around the paper's target, with random non-normal gains: where the
proportional law converges, and how the others fail (the target leaves the camera's
half-plane, or the range collapses).
"""

import numpy as np

import evs
from evs import samplers

res = evs.sweep(
    evs.Scenario.paper(),
    initial_poses=samplers.Annulus(radius=(0.5, 8.0), heading_spread=1.5),
    gains=samplers.LogUniformGain(k1=(0.2, 5.0), k2=(0.2, 5.0)),
    n=2000,
    seed=0,
    progress=False,
)
ax = res.plot_basin()
print(res.summary_text())
print(f"converged: {np.mean(res.converged):.1%}")
