"""`evs.simulate(Scenario.paper())` against the RK4 loop a user would write without evs.

The workload is the paper's Section 5 run: target (6, 3) m, robot at the origin facing +x,
λ = 1 m, s* = (0, 2 m), K = I, classic RK4 at dt = 0.01 s for 2000 steps, the full history
(t, pose, s, u, landmark) recorded at every step. Rows:

* ``evs.simulate``        the public API (validation, the Rust loop, the `Trajectory`);
* ``evs._core.simulate``  the binding under it (returns a dict of arrays);
* ``numpy loop``          numpy arrays for every vector, ``np.linalg.solve(J, K (s* − s))``;
* ``python loop``         floats and ``math``, the 2×2 solve by Cramer's rule;
* ``numba loop``          the python loop under ``@numba.njit`` (if numba is installed; its
                          compile time is excluded).

The baselines are written from the paper alone (no evs import in them): u solves J u = K (s* − s)
with J of eq. 14, which the paper prints correctly (its J⁻¹ is garbled). They skip the domain
checks and the outcome metrics evs computes, which only favours them.

Before timing, every row must agree with ``evs.simulate`` to 1e-9 on the final pose and features
(and the whole history is compared); then the rows are timed round robin, so that load from
elsewhere on a shared machine falls on all of them alike, and medians are reported.

    python benches/bench_simulate.py                 # ~15 s; writes benches/results/simulate.md
    python benches/bench_simulate.py --rounds 5 --out ''   # quick look, writes nothing
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import platform
import shlex
import statistics
import sys
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

import evs
from evs import _core

# The paper's scenario, as plain numbers for the baselines.
TARGET = (6.0, 3.0)
POSE0 = (0.0, 0.0, 0.0)
LAMBDA = 1.0
DESIRED = (0.0, 2.0)
GAIN = ((1.0, 0.0), (0.0, 1.0))
DT = 0.01
STEPS = 2000

History = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray
]  # t, pose, s, u, landmark


# -- the numpy loop ------------------------------------------------------------------------------


def numpy_loop() -> History:
    target, s_star, k = np.array(TARGET), np.array(DESIRED), np.array(GAIN)

    def law(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c, s = np.cos(q[2]), np.sin(q[2])
        d = target - q[:2]
        p = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])  # ℓ(g) = R(θ)ᵀ (p_w − d)
        feat = np.array([LAMBDA * p[1] / p[0], np.hypot(p[0], p[1])])  # h(p) = (λy/x, |p|)
        gamma, delta = feat
        eta = np.hypot(gamma, LAMBDA)
        jac = np.array(
            [[gamma * eta / (delta * LAMBDA), -(eta**2) / LAMBDA], [-LAMBDA / eta, 0.0]]
        )  # eq. 14
        u = np.linalg.solve(jac, k @ (s_star - feat))
        return u, feat, p

    def rate(q: np.ndarray) -> np.ndarray:
        u = law(q)[0]
        return np.array([u[0] * np.cos(q[2]), u[0] * np.sin(q[2]), u[1]])

    t = np.arange(STEPS + 1) * DT
    pose = np.empty((STEPS + 1, 3))
    feats = np.empty((STEPS + 1, 2))
    inputs = np.empty((STEPS + 1, 2))
    landmark = np.empty((STEPS + 1, 2))
    q = np.array(POSE0)
    for i in range(STEPS + 1):
        u, feat, p = law(q)
        pose[i], feats[i], inputs[i], landmark[i] = q, feat, u, p
        if i == STEPS:
            break
        k1 = rate(q)
        k2 = rate(q + 0.5 * DT * k1)
        k3 = rate(q + 0.5 * DT * k2)
        k4 = rate(q + DT * k3)
        q = q + DT / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return t, pose, feats, inputs, landmark


# -- the pure-python loop (also what numba compiles) ----------------------------------------------


def python_law(x: float, y: float, th: float) -> tuple[float, float, float, float, float, float]:
    """(u1, u2, γ, δ, px, py) at pose (x, y, θ)."""
    c, s = math.cos(th), math.sin(th)
    dx, dy = TARGET[0] - x, TARGET[1] - y
    px, py = c * dx + s * dy, -s * dx + c * dy
    gamma, delta = LAMBDA * py / px, math.sqrt(px * px + py * py)
    eta = math.sqrt(gamma * gamma + LAMBDA * LAMBDA)
    a, b = gamma * eta / (delta * LAMBDA), -eta * eta / LAMBDA  # J = [[a, b], [c2, 0]], eq. 14
    c2 = -LAMBDA / eta
    e0, e1 = DESIRED[0] - gamma, DESIRED[1] - delta
    r0 = GAIN[0][0] * e0 + GAIN[0][1] * e1
    r1 = GAIN[1][0] * e0 + GAIN[1][1] * e1
    det = -b * c2  # det J = a·0 − b·c2; u = J⁻¹ r by Cramer's rule
    u1 = -b * r1 / det
    u2 = (a * r1 - c2 * r0) / det
    return u1, u2, gamma, delta, px, py


def make_fill(law: Callable[[float, float, float], tuple[float, ...]]) -> Callable[..., None]:
    """The RK4 loop over `law`, filling preallocated history arrays (numba compiles it as is)."""

    def fill(pose: np.ndarray, feats: np.ndarray, inputs: np.ndarray, landmark: np.ndarray) -> None:
        x, y, th = POSE0
        h = DT
        for i in range(STEPS + 1):
            u1, u2, gamma, delta, px, py = law(x, y, th)
            pose[i, 0], pose[i, 1], pose[i, 2] = x, y, th
            feats[i, 0], feats[i, 1] = gamma, delta
            inputs[i, 0], inputs[i, 1] = u1, u2
            landmark[i, 0], landmark[i, 1] = px, py
            if i == STEPS:
                break
            # Stage 1 reuses the law just evaluated for the sample.
            k1x, k1y, k1t = u1 * math.cos(th), u1 * math.sin(th), u2
            a1, a2 = law(x + 0.5 * h * k1x, y + 0.5 * h * k1y, th + 0.5 * h * k1t)[:2]
            k2x, k2y, k2t = a1 * math.cos(th + 0.5 * h * k1t), a1 * math.sin(th + 0.5 * h * k1t), a2
            b1, b2 = law(x + 0.5 * h * k2x, y + 0.5 * h * k2y, th + 0.5 * h * k2t)[:2]
            k3x, k3y, k3t = b1 * math.cos(th + 0.5 * h * k2t), b1 * math.sin(th + 0.5 * h * k2t), b2
            c1, c2 = law(x + h * k3x, y + h * k3y, th + h * k3t)[:2]
            k4x, k4y, k4t = c1 * math.cos(th + h * k3t), c1 * math.sin(th + h * k3t), c2
            x += h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
            y += h / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
            th += h / 6.0 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)

    return fill


def make_history_loop(fill: Callable[..., None]) -> Callable[[], History]:
    def run() -> History:
        pose = np.empty((STEPS + 1, 3))
        feats = np.empty((STEPS + 1, 2))
        inputs = np.empty((STEPS + 1, 2))
        landmark = np.empty((STEPS + 1, 2))
        fill(pose, feats, inputs, landmark)
        return np.arange(STEPS + 1) * DT, pose, feats, inputs, landmark

    return run


def numba_loop() -> tuple[Callable[[], History], float] | None:
    """The python loop compiled by numba, and its compile time; None without numba."""
    try:
        import numba
    except ImportError:
        return None
    run = make_history_loop(numba.njit(make_fill(numba.njit(python_law))))
    start = time.perf_counter()
    run()
    return run, time.perf_counter() - start


# -- evs -------------------------------------------------------------------------------------------


def evs_row() -> Callable[[], History]:
    sc = evs.Scenario.paper()

    def run() -> History:
        tr = evs.simulate(sc)
        return tr.t, tr.pose, tr.s, tr.u, tr.landmark

    return run


def core_row() -> Callable[[], History]:
    core_sc = evs.Scenario.paper()._core_scenario

    def run() -> History:
        d = _core.simulate(core_sc, 1)
        return d["t"], d["pose"], d["s"], d["u"], d["landmark"]

    return run


# -- measurement -----------------------------------------------------------------------------------


def agreement(reference: History, other: History) -> tuple[float, float]:
    """(max |Δ| of the final pose and features, max |Δ| over the whole history)."""
    final = max(
        float(np.max(np.abs(reference[1][-1] - other[1][-1]))),
        float(np.max(np.abs(reference[2][-1] - other[2][-1]))),
    )
    history = max(float(np.max(np.abs(a - b))) for a, b in zip(reference, other, strict=True))
    return final, history


def time_call(fn: Callable[[], object]) -> float:
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        start = time.perf_counter()
        fn()
        return time.perf_counter() - start
    finally:
        if gc_was_enabled:
            gc.enable()


def fmt_time(seconds: float) -> str:
    if seconds < 1e-6:
        return f"{seconds * 1e9:.0f} ns"
    if seconds < 1e-3:
        return f"{seconds * 1e6:.1f} µs"
    if seconds < 1.0:
        return f"{seconds * 1e3:.2f} ms"
    return f"{seconds:.2f} s"


def machine() -> str:
    """The CPU's name, with its family and model where `/proc/cpuinfo` gives them (a VM's name
    can be as vague as "AMD EPYC": family 23 is Zen 1 and 2, 25 Zen 3 and 4), the core count and
    the OS."""
    cpu = platform.processor() or platform.machine()
    fields: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if not key.strip():
                break  # the first processor's block ends
            fields.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    if "model name" in fields:
        cpu = fields["model name"]
        if "cpu family" in fields and "model" in fields:
            cpu += f" (family {fields['cpu family']}, model {fields['model']})"
    return f"{cpu}, {os.cpu_count()} logical cores, {platform.system()} {platform.release()}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=30, help="round-robin rounds (default 30)")
    parser.add_argument(
        "--budget",
        type=float,
        default=0.02,
        help="seconds each row gets per round; fast rows repeat within it (default 0.02)",
    )
    parser.add_argument(
        "--out",
        default=str(Path(__file__).with_name("results") / "simulate.md"),
        help="markdown report ('' to write nothing)",
    )
    args = parser.parse_args(argv)

    rows: dict[str, Callable[[], History]] = {
        "evs.simulate": evs_row(),
        "evs._core.simulate": core_row(),
        "numpy loop": numpy_loop,
        "python loop": make_history_loop(make_fill(python_law)),
    }
    notes = []
    compiled = numba_loop()
    if compiled is None:
        notes.append("numba is not installed: no numba row (pip install -e '.[bench]').")
    else:
        rows["numba loop"], compile_time = compiled
        notes.append(
            f"numba's first call (compilation) took {compile_time:.2f} s and is not timed."
        )

    # 1. Agreement, before any timing.
    reference = rows["evs.simulate"]()
    agree = {}
    for name, fn in rows.items():
        final, history = agreement(reference, fn())
        agree[name] = (final, history)
        if final > 1e-9:
            print(
                f"{name} disagrees with evs.simulate: max |Δ final state| = {final:.3g} > 1e-9",
                file=sys.stderr,
            )
            return 1

    # 2. Timing, round robin; fast rows repeat within their per-round budget.
    inner = {name: max(1, round(args.budget / time_call(fn))) for name, fn in rows.items()}
    samples: dict[str, list[float]] = {name: [] for name in rows}
    for _ in range(args.rounds):
        for name, fn in rows.items():
            for _ in range(inner[name]):
                samples[name].append(time_call(fn))

    median = {name: statistics.median(ts) for name, ts in samples.items()}
    base = median["evs.simulate"]
    command = [os.path.relpath(__file__), *(argv if argv is not None else sys.argv[1:])]
    lines = [
        "# `evs.simulate` against a hand-written RK4 loop",
        "",
        f"The paper's Section 5 run (`evs.Scenario.paper()`): {STEPS} RK4 steps at dt = {DT} s, "
        "full history recorded. Every row agrees with `evs.simulate` before it is timed. Times are "
        'medians over all calls; the rows are timed round robin. "÷ evs.simulate" is the row\'s '
        "median over evs.simulate's: above 1, evs is faster.",
        "",
        "| row | median per run | min | calls | per step (median) | ÷ evs.simulate "
        "| max Δ final state | max Δ history |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, ts in samples.items():
        final, history = agree[name]
        lines.append(
            f"| {name} | {fmt_time(median[name])} | {fmt_time(min(ts))} | {len(ts)} "
            f"| {fmt_time(median[name] / STEPS)} | {median[name] / base:.1f} | {final:.1e} "
            f"| {history:.1e} |"
        )
    lines += [
        "",
        *(f"- {n}" for n in notes),
        "- The baselines solve J u = K (s* − s) with J of eq. 14 (the printed J⁻¹ is garbled) and "
        "skip the domain checks and outcome metrics evs computes.",
        "- The baselines integrate the unicycle in world coordinates; evs integrates the same "
        "closed loop in the landmark chart (ṗ = J_ℓ M u). Both are RK4 of one ODE, so they differ "
        "by RK4's discretisation error (~1e-10 here), not by round-off.",
        f"- command: `python {' '.join(shlex.quote(a) for a in command)}`",
        f"- machine: {machine()}; Python {platform.python_version()}, numpy {np.__version__}"
        + (f", numba {__import__('numba').__version__}" if compiled is not None else "")
        + f", evs {evs.__version__}; {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC; load average "
        + ", ".join(f"{x:.2f}" for x in os.getloadavg()),
        "",
    ]
    report = "\n".join(lines)
    print(report)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(report)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
