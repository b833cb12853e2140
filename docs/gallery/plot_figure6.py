"""
# The paper's Figure 6: the paths

The target's path in the robot's body frame, and the robot's path in the world, ending on the
circle δ = δ* = 2 m around the target, facing it.
"""

import evs

tr = evs.simulate(evs.Scenario.paper())
fig = tr.plot_paths()
