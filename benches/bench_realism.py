"""Batch throughput of the real loop (issue 4) next to the ideal fast path, on one sweep.

Workload: the paper's scenario (`evs.Scenario.paper()`: dt = 0.01 s, 2000 RK4 steps), N initial
poses uniform by area in the annulus 3-8 m around the target with the target within ±30° of the
optical axis, diagonal gains uniform in [0.5, 2], seed 0 (the workload of bench_sweep.py). Rows,
all through the public `evs.sweep` (`progress=False`, all cores):

    ideal             the paper's continuous-time loop: the SIMD batch kernel
    real, perfect     the real loop with perfect sensors sampled every step (Timing()): the
                      scalar per-trajectory loop, no noise
    real, noisy       pixel noise 1 px, sonar noise 1 cm, a 0.05 s control period (every 5th
                      step), latency 1 sample
    real, noisy, scaled saturation
                      the same with actuator limits |u1| <= 0.5 m/s, |u2| <= 1 rad/s in "scale"
                      mode (issue 12's configuration)

The real rows of a static target run in SIMD lanes of trajectories (the ideal kernel's
instruction-set dispatch), the controller samples one lane at a time.

Repeats are interleaved (round robin) and medians reported. Throughput is trajectory-steps per
second, N x 2000 / median wall time (the nominal steps); "simulated steps/s" counts the steps the
runs really took (runs whose target is lost stop early).

    python benches/bench_realism.py          # N = 20 000, 3 repeats; writes
                                             # benches/results/realism.md
    python benches/bench_realism.py --quick  # smoke test, writes nothing
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

import evs
from evs import samplers

from bench_simulate import machine  # benches/ is on sys.path when a bench script runs

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "realism.md"


def workload() -> tuple[
    evs.Scenario, dict[str, evs.Scenario], samplers.Annulus, samplers.UniformGain
]:
    ideal = evs.Scenario.paper()
    noisy = ideal.replace(
        camera=evs.Camera(pixel_noise=1.0),
        sonar=evs.Sonar(range_noise=0.01),
        timing=evs.Timing(control_period=0.05, latency=1),
    )
    rows = {
        "ideal": ideal,
        "real, perfect": ideal.replace(timing=evs.Timing()),
        "real, noisy": noisy,
        "real, noisy, scaled saturation": noisy.replace(
            actuator=evs.Actuator(v_max=0.5, w_max=1.0, mode="scale")
        ),
    }
    poses = samplers.Annulus(radius=(3.0, 8.0), heading_spread=math.radians(30.0))
    gains = samplers.UniformGain(k1=(0.5, 2.0), k2=(0.5, 2.0))
    return ideal, rows, poses, gains


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=20_000, help="trajectories per sweep (default 20 000)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="N = 2000, one repeat, write nothing")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    n, repeats = (2000, 1) if args.quick else (args.n, args.repeats)

    ideal, rows, poses, gains = workload()
    steps = ideal.steps
    for sc in rows.values():  # warm-up: thread pool, first-call costs
        evs.sweep(sc, poses, gains, n=64, seed=0, progress=False)

    times: dict[str, list[float]] = {name: [] for name in rows}
    results: dict[str, evs.SweepResult] = {}
    for rep in range(repeats):
        for name, sc in rows.items():
            t0 = time.perf_counter()
            res = evs.sweep(sc, poses, gains, n=n, seed=0, progress=False)
            times[name].append(time.perf_counter() - t0)
            results[name] = res
            print(
                f"  repeat {rep + 1}/{repeats} {name:<30} {times[name][-1]:.3f} s", file=sys.stderr
            )

    base = statistics.median(times["ideal"])
    lines = [
        "# Batch throughput of the real loop (issue 4)",
        "",
        f"`evs.sweep` of the paper's scenario ({steps} RK4 steps at dt = {ideal.dt} s), "
        f"N = {n:,} trajectories (starts uniform in the 3-8 m annulus, target within ±30° of the "
        f"axis; gains uniform in [0.5, 2]; seed 0), all cores. Medians of {repeats} interleaved "
        f"repeats. Trajectory-steps/s = N × {steps} / median time; simulated steps/s counts the "
        "steps the runs took (lost targets stop early).",
        "",
        "| loop | median | min | trajectory-steps/s | simulated steps/s | × ideal time "
        "| converged |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name in rows:
        med, res = statistics.median(times[name]), results[name]
        simulated = int(np.sum(res.samples))
        lines.append(
            f"| {name} | {med:.3f} s | {min(times[name]):.3f} s | {n * steps / med:.3g} "
            f"| {simulated / med:.3g} | {med / base:.2f} | {np.mean(res.converged):.3f} |"
        )
    noisy = rows["real, noisy"]
    scaled = rows["real, noisy, scaled saturation"]
    lines += [
        "",
        "- ideal: `evs.Scenario.paper()`, the continuous-time loop on the SIMD batch kernel "
        f"(`{evs._core.simd_target()}` here).",
        "- real, perfect: `timing=evs.Timing()`: perfect sensors sampled at every step. The real "
        "rows of a static target run in SIMD lanes of 64 trajectories (the plant, on the "
        f"dispatched `{evs._core.simd_target()}` kernel), the controller samples one lane at a "
        "time with each trajectory's own noise streams.",
        f"- real, noisy: camera {noisy.camera}, sonar range_noise = {noisy.sonar.range_noise} m, "
        f"timing {noisy.timing}: the law runs at every 5th step; two normal draws per "
        "controller sample.",
        f"- real, noisy, scaled saturation: the same with actuator {scaled.actuator} "
        "(issue 12's configuration).",
        "- Outcomes are judged on the true features with the paper's tolerance (1e-3), which the "
        "noisy runs meet less often: the `converged` column checks the workload, it is not a "
        "quality measure.",
        f"- command: `python benches/bench_realism.py{'' if n == 20_000 else f' --n {n}'}"
        f"{'' if repeats == 3 else f' --repeats {repeats}'}`",
        f"- machine: {machine()}; Python {platform.python_version()}, numpy {np.__version__}, "
        f"evs {evs.__version__}; "
        f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC; load average "
        + ", ".join(f"{x:.2f}" for x in os.getloadavg()),
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.quick:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
