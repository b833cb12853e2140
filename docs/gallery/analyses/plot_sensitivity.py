"""
# Sobol indices of the convergence time

`evs.sensitivity` of the convergence time to the two gains and the start's heading, for starts
1–6 m from the paper's target within ±0.3 rad of facing it (8 starts per row of SALib's
sample, the same for every row). The bearing error decays as e^(−k₁ t) and the range error as
e^(−k₂ t): the slower of the two sets the time, so the two gains share most of the variance,
with an interaction (S_T above S₁); the heading changes only the bearing error's start.
Bars: first-order S₁ and total S_T indices with SALib's 95 % bootstrap intervals.
"""

import evs
from evs import samplers

r = evs.sensitivity(
    evs.Scenario.paper(),
    {"gain_k1": (0.5, 2.0), "gain_k2": (0.5, 2.0), "initial_pose_theta": (-0.3, 0.3)},
    "convergence_time",
    n=64,
    initial_poses=samplers.Annulus(radius=(1.0, 6.0), heading_spread=0.3),
    starts_per_sample=8,
    progress=False,
)
fig = r.plot()
print(r.table.to_pandas()[["input", "S1", "S1_conf", "ST", "ST_conf"]].round(3))
