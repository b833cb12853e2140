"""Sweep rows against `evs.simulate` where the loop is at its most fragile: the target almost
on the image plane (body x in [1e-9, 2e-8] m), whose bearing asks for controls ~ (y/x)^2 and
whose rates are round-off. `simulate` runs the batch kernel's arithmetic, so every row equals
it (status exactly, numbers to the bit) on every instruction set; a control beyond
`evs.MAX_CONTROL` ends a run as numerical_failure in both, in the realistic and the stack loops
too."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import numpy as np
import pytest

import evs

MAX_CONTROL = evs.MAX_CONTROL  # the core's bound on each input

# Seeded starts: body x log-uniform in [1e-9, 2e-8], body y log-uniform in magnitude from 1e-10
# to 20 m either side, any heading; four gains (full and diagonal) in turn; three steps dt.
SCRIPT = """
import sys, numpy as np, evs
from evs import _core
rng = np.random.default_rng(2024)
n = 150
target = np.array([0.0, 9.0])
x = 1e-9 * 20.0 ** rng.random(n)
y = rng.choice([-1.0, 1.0], n) * 1e-10 * 2e11 ** rng.random(n)
theta = rng.uniform(-np.pi, np.pi, n)
c, s = np.cos(theta), np.sin(theta)
# The pose that sees the target at body (x, y): d = p_w - R(theta) p.
poses = np.stack([target[0] - (c * x - s * y), target[1] - (s * x + c * y), theta], axis=1)
kinds = np.array([[[1, .5], [.5, 1]], [[1, 0], [0, 1]], [[2, 0], [0, .3]], [[.5, 2], [-2, .5]]])
gains = kinds[np.arange(n) % 4].astype(float)
fields = ["final_pose", "final_features", "final_error", "path_length", "min_range",
          "max_abs_bearing", "peak_input", "samples", "convergence_time"]
bad, statuses = [], set()
for dt, duration in [(0.125, 0.125), (0.01, 0.3), (0.05, 2.0)]:
    sc = evs.Scenario(target=(0, 9), initial_pose=(0, 0, np.pi / 2), gain=[[1, 0], [0, 1]],
                      dt=dt, duration=duration, desired=(0, 1))
    res = evs.sweep(sc, poses, gains, progress=False)
    for i in range(n):
        status = res.status[i]
        statuses.add(status)
        row = sc.replace(initial_pose=tuple(poses[i]), gain=gains[i])
        try:
            tr = evs.simulate(row)
        except evs.OutOfDomainError:
            if res.columns["samples"][i] != 0:
                bad.append((dt, i, "refused start simulated"))
            continue
        if tr.status != status:
            bad.append((dt, i, status, tr.status))
            continue
        for f in fields:
            b = np.asarray(tr.t.size if f == "samples" else getattr(tr, f))
            a = np.asarray(res.columns[f][i])
            if not np.array_equal(a, b, equal_nan=True):
                bad.append((dt, i, f, a.tolist(), b.tolist()))
print(repr((_core.simd_target(), bad[:5], len(bad), sorted(statuses))))
"""


def run_with(env_simd: str | None) -> tuple[str, list[object], int, list[str]]:
    env = dict(os.environ)
    env.pop("EVS_SIMD", None)
    if env_simd is not None:
        env["EVS_SIMD"] = env_simd
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT],
        check=True,
        env=env,
        timeout=300,
        capture_output=True,
        text=True,
    )
    return eval(out.stdout.strip())  # type: ignore[no-any-return]


ISAS = [None, "avx2", "portable"] if platform.machine() in ("x86_64", "AMD64") else [None]


@pytest.mark.parametrize("isa", ISAS)
def test_rows_near_the_image_plane_equal_simulate(isa):
    target, bad, count, statuses = run_with(isa)
    assert count == 0, (target, bad)
    # Varied enough to mean something: runs that end every way the edge allows.
    assert {"numerical_failure", "target_lost", "not_converged"} <= set(statuses), statuses


def test_the_example_of_the_report():
    # The target 1.2e-7 m off the image plane, 9 m to the side: |u1| = 2.8e15 m/s at the first
    # sample. The sweep said not_converged at a pose of 6.6e12 m, simulate target_lost; both
    # now record the first sample and stop there as numerical_failure.
    sc = evs.Scenario(
        target=(0, 9),
        initial_pose=(-1.192092896e-07, 0, 0),
        gain=[[1, 0.5], [0.5, 1]],
        dt=0.125,
        duration=0.125,
        desired=(0, 1),
    )
    for res in (
        evs.sweep(sc, n=1, progress=False),
        evs.sweep(sc, np.array([sc.initial_pose]), np.array([sc.gain_matrix]), progress=False),
    ):
        o = evs.simulate(sc)
        assert res.status[0] == o.status == "numerical_failure"
        assert res.columns["samples"][0] == o.t.size == 1
        assert res.columns["peak_input"][0][0] == o.peak_input[0] > MAX_CONTROL
        assert np.array_equal(res.columns["final_pose"][0], o.final_pose)
        np.testing.assert_array_equal(o.final_pose, sc.initial_pose)


def test_a_control_beyond_the_bound_is_a_numerical_failure():
    # The paper's start with K = 1e10 I: |u1| ~ 5e10 at the first sample; 1e8 I stays below
    # 1e9 and converges (dt small enough for RK4 at that gain).
    base = evs.Scenario.paper().replace(dt=1e-8, duration=1e-6)
    for k, status, samples in [(1e10, "numerical_failure", 1), (1e8, "converged", 101)]:
        sc = base.replace(gain=[[k, 0], [0, k]])
        o = evs.simulate(sc)
        res = evs.sweep(sc, n=1, progress=False)
        assert (o.status, o.t.size) == (status, samples)
        assert res.status[0] == status and res.columns["samples"][0] == samples
        assert (max(o.peak_input) > MAX_CONTROL) == (status == "numerical_failure")


# The report's example: the target 1.2e-7 m off the image plane, 9 m to the side.
EDGE = evs.Scenario(
    target=(0, 9),
    initial_pose=(-1.192092896e-07, 0, 0),
    gain=[[1, 0.5], [0.5, 1]],
    dt=0.125,
    duration=0.125,
    desired=(0, 1),
)


def test_the_bound_is_exported():
    assert evs.MAX_CONTROL == 1e9 and isinstance(evs.MAX_CONTROL, float)


def sweep_one(sc: evs.Scenario | evs.StackScenario) -> evs.SweepResult:
    return evs.sweep(sc, np.array([sc.initial_pose], dtype=float), progress=False)


@pytest.mark.parametrize(
    "real",
    [
        {"timing": evs.Timing()},
        {"timing": evs.Timing(), "camera": evs.Camera(pixel_noise=0.5)},
        {"actuator": evs.Actuator(v_max=1e12, w_max=1e12)},
    ],
    ids=["perfect", "noisy", "limits beyond the bound"],
)
def test_the_realistic_loop_fails_beyond_the_bound(real):
    # |u1| ~ 2.8e15 m/s at the first sample: recorded, then the run stops. The realistic loop
    # ran on to a pose of ~1e12 m and ended not_converged.
    sc = EDGE.replace(**real)
    o = evs.simulate(sc, seed=4, index=0)
    res = evs.sweep(sc, np.array([sc.initial_pose]), seed=4, progress=False)
    assert res.status[0] == o.status == "numerical_failure"
    assert res.columns["samples"][0] == o.t.size == 1
    assert res.columns["peak_input"][0][0] == o.peak_input[0] == abs(o.u[0, 0]) > MAX_CONTROL
    np.testing.assert_array_equal(res.columns["final_pose"][0], o.final_pose)
    np.testing.assert_array_equal(o.final_pose, sc.initial_pose)


def test_a_saturated_actuator_is_not_a_numerical_failure():
    # The same demand within limits of 1 m/s and 1 rad/s: the actuator applies at most its
    # limits, the plant stays physical, and the run goes on (the bound is on the applied
    # control, which is what the history records).
    sc = EDGE.replace(actuator=evs.Actuator(v_max=1.0, w_max=1.0), duration=1.0)
    o = evs.simulate(sc)
    res = sweep_one(sc)
    assert res.status[0] == o.status != "numerical_failure"
    assert res.columns["samples"][0] == o.t.size > 1
    assert np.abs(o.u).max() <= 1.0


def test_the_realistic_loop_fails_beyond_the_bound_at_a_huge_gain():
    # The paper's start with K = 1e10 I at dt = 1e-12 (k dt = 0.01): |u1| ~ 5e10; 1e8 I stays
    # below the bound and runs to the end.
    base = evs.Scenario.paper().replace(dt=1e-12, duration=1e-10, timing=evs.Timing())
    for k, status, samples in [(1e10, "numerical_failure", 1), (1e8, "not_converged", 101)]:
        sc = base.replace(gain=[[k, 0], [0, k]])
        o = evs.simulate(sc)
        res = sweep_one(sc)
        assert (o.status, o.t.size) == (status, samples)
        assert res.status[0] == status and res.columns["samples"][0] == samples
        assert (max(o.peak_input) > MAX_CONTROL) == (status == "numerical_failure")
        np.testing.assert_array_equal(res.columns["peak_input"][0], o.peak_input)


PAPER_STACK = evs.Stack(evs.Robot.unicycle(), [(6.0, 3.0)], [evs.Bearing(0), evs.Range(0)])


def paper_stack(gain: float) -> evs.StackScenario:
    # The paper's start through the stack at dt = 1e-12 (k dt <= 0.01 for k <= 1e10).
    return evs.StackScenario(
        PAPER_STACK, (0.0, 0.0, 0.0), desired=(0, 2), gain=gain, dt=1e-12, duration=1e-10
    )


@pytest.mark.parametrize(
    "sc",
    [
        evs.StackScenario(
            evs.Stack(evs.Robot.unicycle(), [(0.0, 9.0)], [evs.Bearing(0), evs.Range(0)]),
            EDGE.initial_pose,
            desired=(0, 1),
            gain=[[1, 0.5], [0.5, 1]],
            dt=0.125,
            duration=0.125,
            inversion="exact",  # "auto" damps this J (cond ~ 1e16) to a tiny u
        ),
        paper_stack(1e10),
    ],
    ids=["near the image plane", "huge gain"],
)
def test_the_stack_loop_fails_beyond_the_bound(sc):
    tr = evs.simulate(sc)
    res = sweep_one(sc)
    assert res.status[0] == tr.status == "numerical_failure"
    assert res.columns["samples"][0] == tr.samples == len(tr) == 1
    assert np.abs(tr.u).max() == tr.peak_input.max() > MAX_CONTROL
    np.testing.assert_array_equal(res.columns["peak_input"][0], tr.peak_input)
    np.testing.assert_array_equal(res.columns["final_pose"][0], tr.final_pose)


def test_the_stack_loop_below_the_bound_runs_to_the_end():
    sc = paper_stack(1e8)
    tr = evs.simulate(sc)
    assert (tr.status, tr.samples) == ("not_converged", 101)
    assert tr.peak_input.max() <= MAX_CONTROL
    res = sweep_one(sc)
    assert (res.status[0], res.columns["samples"][0]) == ("not_converged", 101)
