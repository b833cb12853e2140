"""
# EVS, the IBVS baseline and the barrier law on the same starts

`evs.compare` runs one scenario under three laws on the same 256 starts, gains and noise
streams: a 60° camera, a 0.25 m collision range and a controller that believes a focal length
1.5× the true one. EVS and the barrier law read the range from the sonar and converge; the
vision-only IBVS baseline takes its depth from the target's apparent size, which the wrong
focal length scales, and stops short. Left: the share of each outcome with the rate's Wilson
interval; right: the convergence times of the runs that converged.
"""

import evs
from evs import samplers

sc = evs.Scenario.paper().replace(
    camera=evs.Camera(fov=1.05),
    calibration=evs.Calibration(focal_mm=7.5),
    min_range=0.25,
    tolerance=0.02,
)
c = evs.compare(
    sc,
    samplers.Annulus(radius=(1.0, 6.0), heading_spread=0.45),
    laws=["evs", "ibvs", "barrier"],
    n=256,
    progress=False,
)
fig = c.plot()
print(c.table_text())
