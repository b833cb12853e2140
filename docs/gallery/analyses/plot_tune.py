"""
# Tuning a diagonal gain under a speed limit

`evs.tune` searches K = diag(k1, k2) with Optuna's TPE sampler so that runs from 1–6 m around
the paper's target converge within 20 s *and* keep |u₁| ≤ 1 m/s throughout. Every trial is one
`evs.sweep` of the same 64 starts. Left: each trial's success rate and the best so far; right:
the tuned gain against the paper's K = I on 256 fresh starts, with 95 % Wilson intervals.
"""

import evs
from evs import samplers

t = evs.tune(
    evs.Scenario.paper(),
    initial_poses=samplers.Annulus(radius=(1.0, 6.0), heading_spread=0.3),
    constraints={"peak_input_u1": ("<=", 1.0)},
    n=64,
    trials=16,
    validate_n=256,
    progress=False,
)
fig = t.plot()
print("best gain:", [[round(k, 3) for k in row] for row in t.best_gain])
for name, v in t.validation.items():
    print(f"{name}: {v['convergence_rate']:.3f} [{v['convergence_rate_low']:.3f}, "
          f"{v['convergence_rate_high']:.3f}]")  # fmt: skip
