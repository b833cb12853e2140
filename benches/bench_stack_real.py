"""Batch throughput of the real loop of a general stack (issue 11 §2) next to the 2×2 real loop.

Workloads, all through the public `evs.sweep` (`progress=False`, all cores), seed 0:

    2x2 real            `evs.Scenario.paper()` (2000 RK4 steps at dt = 0.01 s) with pixel noise
                        1 px, sonar noise 1 cm, a 0.05 s control period, latency 1 sample; starts
                        in the 3-8 m annulus, target within ±30° of the axis, K = I
    paper stack real    the same loop as the stack [Bearing, Range] on a unicycle (the general
                        real loop on the 2×2 case: same parts, same starts)
    four-point flyer    a free flyer on four image points of a 1 m square (8 features, 6 inputs,
                        pseudo-inverse law), pixel noise 0.5 px, principal point (320, 240), a
                        0.02 s control period, latency 1, depths assumed at the desired pose;
                        600 steps at dt = 0.01 s; starts in a ±0.3 m box, rotations up to 0.2 rad

Repeats are interleaved (round robin), medians reported. Throughput is trajectory-steps per
second: N × steps / median wall time (nominal steps; runs that stop early count as full).

    python benches/bench_stack_real.py          # 3 repeats; writes benches/results/stack_real.md
    python benches/bench_stack_real.py --quick  # smoke test, writes nothing
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

import evs
from evs import samplers

from bench_simulate import machine  # benches/ is on sys.path when a bench script runs

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "stack_real.md"


def workloads(scale: float) -> dict[str, tuple[Any, Any, int]]:
    cam, sonar = evs.Camera(pixel_noise=1.0), evs.Sonar(range_noise=0.01)
    timing = evs.Timing(control_period=0.05, latency=1)
    two = evs.Scenario.paper().replace(camera=cam, sonar=sonar, timing=timing)
    stack = evs.StackScenario(
        evs.Stack(
            evs.Robot.unicycle(),
            [(6.0, 3.0)],
            [evs.Bearing(0, 1.0, measurement=cam), evs.Range(0, measurement=sonar)],
        ),
        (0.0, 0.0, 0.0),
        desired=(0.0, 2.0),
        gain=1.0,
        timing=timing,
    )
    annulus = samplers.Annulus(radius=(3.0, 8.0), heading_spread=math.radians(30.0))
    pixel = evs.Camera(pixel_noise=0.5, principal_point=(320.0, 240.0))
    flyer = evs.StackScenario(
        evs.Stack(
            evs.Robot.free_flyer(),
            [(3.0, 0.5, 0.5), (3.0, -0.5, 0.5), (3.0, -0.5, -0.5), (3.0, 0.5, -0.5)],
            [evs.ImagePoint(i, measurement=pixel) for i in range(4)],
        ),
        (0.0,) * 6,
        desired_pose=(1.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        duration=6.0,
        tolerance=0.01,
        timing=evs.Timing(control_period=0.02, latency=1),
    )
    box = samplers.SpatialBox(low=(-0.3,) * 3, high=(0.3,) * 3, rotation_spread=0.2)
    n2, n4 = int(4000 * scale), int(2000 * scale)
    return {
        "2x2 real (evs.Scenario)": (two, annulus, n2),
        "paper stack real ([Bearing, Range])": (stack, annulus, n2),
        "four-point free flyer real": (flyer, box, n4),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="a tenth of N, one repeat, no file")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    scale, repeats = (0.1, 1) if args.quick else (1.0, args.repeats)
    rows = workloads(scale)
    for sc, poses, _ in rows.values():  # warm-up: thread pool, first-call costs
        evs.sweep(sc, poses, n=16, seed=0, progress=False)
    times: dict[str, list[float]] = {name: [] for name in rows}
    results: dict[str, evs.SweepResult] = {}
    for _ in range(repeats):
        for name, (sc, poses, n) in rows.items():
            t0 = time.perf_counter()
            results[name] = evs.sweep(sc, poses, n=n, seed=0, progress=False)
            times[name].append(time.perf_counter() - t0)
    lines = [
        "# Batch throughput of the real loop of a stack (issue 11)",
        "",
        "`evs.sweep`, all cores, seed 0; medians of "
        f"{repeats} interleaved repeats. Trajectory-steps/s = N × steps / median time.",
        "",
        "| workload | N | steps | median | trajectory-steps/s | converged |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, (sc, _, n) in rows.items():
        med = statistics.median(times[name])
        rate = n * sc.steps / med
        conv = float(np.mean(results[name].converged))
        lines.append(f"| {name} | {n} | {sc.steps} | {med:.3f} s | {rate:.3g} | {conv:.3f} |")
        print(f"{name:40s} N={n:6d} {med:7.3f} s  {rate:.3g} trajectory-steps/s  conv {conv:.3f}")
    lines += [
        "",
        "- 2x2 real: `evs.Scenario.paper()` with pixel noise 1 px, sonar noise 1 cm, "
        "`Timing(control_period=0.05, latency=1)`; starts in the 3-8 m annulus (±30°), K = I.",
        "- paper stack real: the same parts on the stack `[Bearing, Range]` (the general real "
        "loop: per-sensor readings, the law by LU of the composed J at the reconstructed "
        "landmark).",
        "- four-point free flyer: 4 image points, pixel noise 0.5 px, "
        "`Timing(control_period=0.02, latency=1)`, 600 steps, the pseudo-inverse law (8 × 6).",
        "- The `converged` column checks the workload (noise keeps some runs above the "
        "tolerance); it is not a quality measure.",
        "- command: `python benches/bench_stack_real.py`",
        f"- machine: {machine()}; {datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}",
        "",
    ]
    if not args.quick:
        args.out.write_text("\n".join(lines))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
