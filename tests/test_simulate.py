"""`evs.simulate` against the mathematics: the closed loop ṡ̃ = −K s̃ has the exact solution
s̃(t) = exp(−K t) s̃(0) (eq. 16), the integrator is classic RK4 (global error O(dt⁴)), and every
recorded row is consistent with the forward model h(ℓ(g)) and with the control law.
"""

from __future__ import annotations

import itertools
import math
import sys
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import evs

from reference_model import M, central_difference, ell, expm2, features, flow, h, unicycle_rate

EARLY_STOPS = ("target_lost", "collision", "numerical_failure")

#: Diagonal, non-diagonal normal, non-normal and defective (repeated eigenvalue) gains.
GAINS = {
    "identity": (1.0, 1.0),
    "diagonal": (1.0, 0.5),
    "stiff": (3.0, 0.2),
    "rotating": ((0.8, 0.3), (-0.3, 0.6)),
    "non-normal": ((1.2, -0.4), (0.7, 0.9)),
    "defective": ((1.0, 0.5), (0.0, 1.0)),
}


def max_deviation_from_exponential(tr: evs.Trajectory) -> float:
    """max_k ‖s̃(t_k) − exp(−K t_k) s̃(0)‖ over the recorded samples."""
    k = tr.scenario.gain_matrix
    e0 = tr.error[0]
    return max(
        float(np.linalg.norm(tr.error[i] - expm2(-k * tr.t[i]) @ e0)) for i in range(len(tr))
    )


@pytest.fixture(scope="module")
def paper() -> evs.Trajectory:
    return evs.simulate(evs.Scenario.paper())


# -- the scenario of the paper ------------------------------------------------------------------


def test_paper_scenario_fields() -> None:
    sc = evs.Scenario.paper()
    assert sc.target == (6.0, 3.0)
    assert sc.initial_pose == (0.0, 0.0, 0.0)
    assert sc.focal_length == 1.0
    assert sc.desired == (0.0, 2.0)
    assert sc.gain == ((1.0, 0.0), (0.0, 1.0))
    assert np.array_equal(sc.gain_matrix, np.eye(2))
    assert (sc.dt, sc.duration, sc.steps) == (0.01, 20.0, 2000)
    assert sc == evs.Scenario()


def test_trajectory_fields_and_shapes(paper: evs.Trajectory) -> None:
    n = evs.Scenario.paper().steps + 1
    assert len(paper) == n
    for name, shape in {
        "t": (n,),
        "pose": (n, 3),
        "s": (n, 2),
        "u": (n, 2),
        "landmark": (n, 2),
    }.items():
        arr = getattr(paper, name)
        assert isinstance(arr, np.ndarray) and arr.dtype == np.float64 and arr.shape == shape, name
        assert np.all(np.isfinite(arr)), name
    assert np.array_equal(paper.t, np.arange(n) * 0.01)
    assert paper.status == "converged" and paper.converged
    assert paper.status in evs.STATUSES
    assert np.array_equal(paper.pose[0], [0.0, 0.0, 0.0])
    assert np.array_equal(paper.final_pose, paper.pose[-1]) and np.array_equal(
        paper.final_features, paper.s[-1]
    )
    assert np.array_equal(paper.error, paper.s - np.array([0.0, 2.0]))


def test_rows_are_the_forward_model_of_the_pose(paper: evs.Trajectory) -> None:
    target = np.array(paper.scenario.target)
    for pose, s, p in zip(paper.pose, paper.s, paper.landmark, strict=True):
        assert np.allclose(p, ell(pose, target), rtol=0, atol=1e-12)
        assert np.allclose(s, h(ell(pose, target), 1.0), rtol=0, atol=1e-12)


def test_inputs_are_the_control_law_of_the_features(paper: evs.Trajectory) -> None:
    sc = paper.scenario
    controller = evs.Controller(focal_length=sc.focal_length, gain=sc.gain, desired=sc.desired)
    for s, u in zip(paper.s, paper.u, strict=True):
        assert np.allclose(u, controller.step(s), rtol=1e-14, atol=1e-14)


def reference_flow(
    sc: evs.Scenario, pose: np.ndarray, duration: float, substeps: int = 16
) -> np.ndarray:
    """The closed loop from `pose` over `duration`, integrated in numpy: the unicycle in world
    coordinates under u = evs.Controller.step(h(ℓ(g))) (the law is tested against the forward
    model in test_maps), classic RK4 with `substeps` steps, whose error is ~16⁴ times smaller
    than one step of size `duration`."""
    controller = evs.Controller(focal_length=sc.focal_length, gain=sc.gain, desired=sc.desired)
    target = np.array(sc.target)

    def rate(q: np.ndarray) -> np.ndarray:
        return unicycle_rate(q, controller.step(features(q, target, sc.focal_length)))

    q, h = np.array(pose, dtype=float), duration / substeps
    for _ in range(substeps):
        k1 = rate(q)
        k2 = rate(q + 0.5 * h * k1)
        k3 = rate(q + 0.5 * h * k2)
        k4 = rate(q + h * k3)
        q = q + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return q


@pytest.mark.parametrize("gain", ["identity", "non-normal"])
def test_each_step_has_fifth_order_local_error(gain: str) -> None:
    # Whatever coordinates evs integrates in, each recorded step pose[k] -> pose[k+1] is one
    # step of a fourth-order method for the closed loop: its error against the exact flow from
    # pose[k] is O(dt⁵), so halving dt divides it by ≈ 2⁵ = 32.
    sc = evs.Scenario(gain=GAINS[gain], dt=0.1, duration=3.0)
    tr = evs.simulate(sc)
    for k in range(0, len(tr) - 1, 3):
        start = tr.pose[k]
        big = float(np.linalg.norm(tr.pose[k + 1] - reference_flow(sc, start, 0.1)))
        half = evs.simulate(sc.replace(initial_pose=tuple(start), dt=0.05, duration=0.05)).pose[1]
        small = float(np.linalg.norm(half - reference_flow(sc, start, 0.05)))
        assert big < 1e-3
        assert 4.6 < math.log2(big / small) < 5.4, (k, big, small)


# -- the exact solution -------------------------------------------------------------------------


@pytest.mark.parametrize("gain", list(GAINS))
@pytest.mark.parametrize(
    "start",
    [
        dict(),
        dict(
            initial_pose=(1.0, -2.0, 1.2), target=(-3.0, 4.0), desired=(0.3, 1.5), focal_length=0.5
        ),
    ],
    ids=["paper", "elsewhere"],
)
def test_features_decay_as_exact_exponentials(gain: str, start: dict) -> None:
    tr = evs.simulate(evs.Scenario(gain=GAINS[gain], **start))
    assert tr.status in ("converged", "not_converged")
    assert len(tr) == 2001
    # RK4 at dt = 0.01 s: the deviation is O(dt⁴) (next test), ~1e-7 of ‖s̃(0)‖ at most here.
    assert max_deviation_from_exponential(tr) < 1e-7 * (1.0 + float(np.linalg.norm(tr.error[0])))


def test_the_exponential_is_not_trivially_satisfied() -> None:
    # Control for the previous test: the same check on the wrong K fails by far.
    tr = evs.simulate(evs.Scenario(gain=GAINS["non-normal"]))
    wrong = evs.Trajectory(
        **{**tr.__dict__, "scenario": tr.scenario.replace(gain=GAINS["rotating"])}
    )
    assert max_deviation_from_exponential(wrong) > 1e-2


@pytest.mark.parametrize("gain", ["identity", "rotating", "non-normal"])
def test_rk4_global_error_is_fourth_order(gain: str) -> None:
    # The feature error against exp(−K T) s̃(0) at T = 4 s shrinks by 2⁴ = 16 per halving of dt.
    def error_at_end(dt: float) -> float:
        tr = evs.simulate(evs.Scenario(gain=GAINS[gain], dt=dt, duration=4.0))
        assert math.isclose(tr.t[-1], 4.0, rel_tol=1e-12)
        exact = expm2(-tr.scenario.gain_matrix * tr.t[-1]) @ tr.error[0]
        return float(np.linalg.norm(tr.error[-1] - exact))

    errors = [error_at_end(dt) for dt in (0.1, 0.05, 0.025)]
    orders = [math.log2(a / b) for a, b in itertools.pairwise(errors)]
    assert all(3.8 < p < 4.2 for p in orders), (errors, orders)


@pytest.mark.parametrize(
    "start",
    [
        dict(),
        dict(
            initial_pose=(1.0, -2.0, 1.2), target=(-3.0, 4.0), desired=(0.3, 1.5), focal_length=0.5
        ),
        dict(
            initial_pose=(2.0, 1.0, -0.4),
            target=(9.0, -1.0),
            desired=(-0.5, 3.0),
            gain=GAINS["rotating"],
            duration=40.0,
        ),
    ],
    ids=["paper", "bearing-offset", "rotating-gain"],
)
def test_ends_on_the_goal_circle_facing_the_target(start: dict) -> None:
    # Only 2 of 3 degrees of freedom are controlled: the robot ends anywhere on the circle of
    # radius δ* around the target, turned so that the target is seen at the bearing γ*.
    sc = evs.Scenario(**start)
    tr = evs.simulate(sc)
    assert tr.converged
    x, y, theta = tr.final_pose
    to_target = np.array(sc.target) - np.array([x, y])
    assert abs(np.linalg.norm(to_target) - sc.desired[1]) < 1e-6
    off_axis = math.atan2(sc.desired[0], sc.focal_length)  # γ* = λ tan(angle off the optical axis)
    heading_error = math.atan2(to_target[1], to_target[0]) - (theta + off_axis)
    assert abs(math.remainder(heading_error, 2 * math.pi)) < 1e-6


def test_outcome_metrics_match_the_history(paper: evs.Trajectory) -> None:
    sc = paper.scenario
    err = np.linalg.norm(paper.error, axis=1)
    outside = np.flatnonzero(err >= sc.tolerance)
    assert paper.convergence_time == pytest.approx(paper.t[outside[-1] + 1], abs=1e-12)
    assert 0.0 < paper.convergence_time < sc.duration
    # The world path's length: at least the sum of its chords, and the integral of |u₁| dt.
    chords = float(np.sum(np.linalg.norm(np.diff(paper.pose[:, :2], axis=0), axis=1)))
    speed = np.abs(paper.u[:, 0])  # u₁ > 0 throughout here, so Simpson's rule is O(dt⁴)
    assert len(speed) % 2 == 1 and np.all(paper.u[:, 0] > 0)
    arc = float(
        paper.scenario.dt
        / 3
        * (speed[0] + 4 * speed[1:-1:2].sum() + 2 * speed[2:-1:2].sum() + speed[-1])
    )
    assert chords * (1 - 1e-12) <= paper.path_length
    assert paper.path_length == pytest.approx(arc, rel=2e-6)
    assert paper.min_range == pytest.approx(paper.s[:, 1].min(), rel=1e-15)
    assert paper.max_abs_bearing == pytest.approx(np.abs(paper.s[:, 0]).max(), rel=1e-15)
    assert np.allclose(paper.peak_input, np.abs(paper.u).max(axis=0), rtol=1e-15, atol=0)


def test_not_converged_when_too_short() -> None:
    tr = evs.simulate(evs.Scenario(duration=2.0))
    assert tr.status == "not_converged" and not tr.converged
    assert math.isnan(tr.convergence_time)


# -- decimation ----------------------------------------------------------------------------------


@pytest.mark.parametrize("every", [1, 2, 7, 30, 1999, 2000, 2001, 10**6])
def test_every_keeps_every_kth_sample_and_the_last(paper: evs.Trajectory, every: int) -> None:
    dec = evs.simulate(evs.Scenario.paper(), every=every)
    n = len(paper)
    keep = sorted(set(range(0, n, every)) | {n - 1})
    for name in ("t", "pose", "s", "u", "landmark"):
        assert np.array_equal(getattr(dec, name), getattr(paper, name)[keep]), name
    # The outcome is computed from every step, not from the kept ones.
    assert dec.status == paper.status
    assert (dec.convergence_time, dec.path_length, dec.min_range) == (
        paper.convergence_time,
        paper.path_length,
        paper.min_range,
    )


def test_every_keeps_the_last_valid_sample_of_an_early_stop() -> None:
    sc = evs.Scenario(gain=((0.05, 8.0), (-8.0, 0.05)))
    full, dec = evs.simulate(sc), evs.simulate(sc, every=7)
    assert dec.status == full.status
    assert dec.t[-1] == full.t[-1]
    assert np.array_equal(
        dec.pose, full.pose[sorted(set(range(0, len(full), 7)) | {len(full) - 1})]
    )


# -- early stops -----------------------------------------------------------------------------------


def assert_clean_history(tr: evs.Trajectory) -> None:
    for name in ("t", "pose", "s", "u", "landmark"):
        assert np.all(np.isfinite(getattr(tr, name))), name
    assert np.all(tr.landmark[:, 0] > 0.0)
    assert np.all(tr.s[:, 1] > tr.scenario.min_range)


def test_strongly_oscillating_gain_loses_the_target_and_stops_cleanly() -> None:
    # K = [[0.05, 8], [−8, 0.05]] is positive definite but swings the bearing far out of view.
    sc = evs.Scenario(gain=((0.05, 8.0), (-8.0, 0.05)))
    tr = evs.simulate(sc)
    assert tr.status in evs.STATUSES and tr.status in EARLY_STOPS
    assert 1 < len(tr) < sc.steps + 1
    assert tr.t[-1] < sc.duration
    assert_clean_history(tr)
    # The stop is forced, not spurious: the exact closed loop would need δ ≤ 0 (the target at or
    # behind the robot) within a few steps of it, and up to then the history follows it.
    k, e0 = sc.gain_matrix, tr.error[0]
    exact_delta = [
        sc.desired[1] + (expm2(-k * t) @ e0)[1] for t in np.arange(0.0, tr.t[-1] + 0.05, 0.001)
    ]
    assert min(exact_delta) <= 0.0
    early = tr.t <= 0.1
    assert (
        max_deviation_from_exponential(
            evs.Trajectory(
                **{
                    **tr.__dict__,
                    **{f: getattr(tr, f)[early] for f in ("t", "pose", "s", "u", "landmark")},
                }
            )
        )
        < 1e-3
    )


def test_range_collapsing_below_min_range_is_a_collision() -> None:
    sc = evs.Scenario(gain=((1.0, 3.0), (-3.0, 1.0)), min_range=1.5)
    tr = evs.simulate(sc)
    assert tr.status == "collision"
    assert len(tr) < sc.steps + 1
    assert_clean_history(tr)
    # The next step would have taken the range below 1.5: the last one is within a step of it.
    assert tr.s[-1, 1] - 1.5 < np.abs(np.diff(tr.s[:, 1])).max() * 2


# -- threads ---------------------------------------------------------------------------------------


def _main_thread_progress_during(call) -> int:
    """How often the main thread runs Python code while another thread is inside `call`.

    If `call` held the GIL, the main thread could only run in the two switch intervals around
    it (set to 10 µs here); if it releases the GIL, the main thread runs throughout.
    """
    state = {"inside": False, "done": False}

    def worker() -> None:
        state["inside"] = True
        call()
        state["inside"] = False
        state["done"] = True

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)
    try:
        thread = threading.Thread(target=worker)
        thread.start()
        seen = 0
        while not state["done"]:
            if state["inside"]:
                seen += 1
        thread.join()
    finally:
        sys.setswitchinterval(old)
    return seen


def test_simulate_releases_the_gil() -> None:
    long_run = evs.Scenario(duration=10_000.0)  # 10⁶ RK4 steps, a few tenths of a second
    during_simulate = _main_thread_progress_during(lambda: evs.simulate(long_run, every=100_000))
    # Control: a C call of comparable length that keeps the GIL (sorting Python floats) lets
    # the main thread through only around its edges: typically 10³ iterations against 10⁶.
    values = list(np.random.default_rng(0).random(300_000))
    during_sort = _main_thread_progress_during(lambda: sorted(values))
    assert during_simulate > 10 * max(during_sort, 1000), (during_simulate, during_sort)


def test_concurrent_simulations_agree_with_sequential_ones() -> None:
    scenarios = [evs.Scenario(gain=g, duration=50.0) for g in GAINS.values()] * 2
    sequential = [evs.simulate(sc) for sc in scenarios]
    with ThreadPoolExecutor(max_workers=4) as pool:
        concurrent = list(pool.map(evs.simulate, scenarios))
    for a, b in zip(sequential, concurrent, strict=True):
        assert a.status == b.status
        assert np.array_equal(a.pose, b.pose) and np.array_equal(a.u, b.u)


# -- figures ---------------------------------------------------------------------------------------


def test_plots_show_the_history(paper: evs.Trajectory) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig5, fig6 = paper.plot()
    try:
        inputs, image, distance = fig5.axes
        assert np.array_equal(inputs.lines[0].get_ydata(), paper.u[:, 0])
        assert np.array_equal(inputs.lines[1].get_ydata(), paper.u[:, 1])
        # Figure 5 shows the bearing in pixels: 5 mm lens, 120 px/mm, λ = 1.
        assert np.allclose(image.lines[0].get_ydata(), paper.s[:, 0] * 600.0)
        assert np.array_equal(distance.lines[0].get_ydata(), paper.s[:, 1])
        body, world = fig6.axes
        assert np.array_equal(body.lines[0].get_xydata(), paper.landmark)
        assert np.array_equal(world.lines[0].get_xydata(), paper.pose[:, :2])
    finally:
        plt.close(fig5)
        plt.close(fig6)


def test_recorded_inputs_move_the_features_at_minus_k_error() -> None:
    # Along the flow under each recorded u the features move at J u = −K s̃ (eq. 16), K = I here.
    tr = evs.simulate(evs.Scenario(duration=1.0))
    target = np.array(tr.scenario.target)
    for i in (0, 50, 100):
        rate = central_difference(
            lambda t, i=i: features(flow(tr.pose[i], M @ tr.u[i], t), target, 1.0)
        )
        assert np.allclose(rate, -tr.error[i], atol=1e-8)
