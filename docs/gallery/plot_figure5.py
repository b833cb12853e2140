"""
# The paper's Figure 5, with the error on a log scale

The paper's Section 5 example (`evs.Scenario.paper()`: K = I, 20 s): the control inputs, the
bearing γ in pixels (the paper's 5 mm lens and 120 px/mm: 600 px per unit of γ/λ), the sonar
range δ, and the optional fourth panel |s − s*| on a log scale, where the law's exponential
decay `exp(−K t)` is a straight line (see the derivations).
"""

import evs

tr = evs.simulate(evs.Scenario.paper())
fig = tr.plot_figure5(log_error=True)
