"""
# The basin of attraction of the paper's case

`evs.basin` on the paper's loop (K = I, the ideal camera and sonar, heading θ = 0 as in the
paper): one start per cell of a 24 × 24 grid over x ∈ [−4, 12], y ∈ [−5, 11], then refinement
rounds on the cells next to the boundary until their 95 % Wilson interval is ±0.1 or 2 500
trajectories have run. The law and the gain are fixed, so only the start decides a cell's
colour: the basin is the half-plane x < 6 where the target starts ahead of the camera
(160 m² of the 256 m² box). Right: the width of each cell's interval, small where the
refinement spent its runs.
"""

import evs

b = evs.basin(
    evs.Scenario.paper(),
    {"x": (-4.0, 12.0), "y": (-5.0, 11.0)},
    cells=24,
    heading="world",
    half_width=0.1,
    budget=2500,
    progress=False,
)
fig = b.plot()
a = b.area()
print(f"{len(b.result)} trajectories in {b.rounds} sweeps")
print(f"area {a['area']:.1f} m² [{a['area_low']:.1f}, {a['area_high']:.1f}] of {a['box_area']:g}")
