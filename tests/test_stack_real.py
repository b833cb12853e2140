"""The real loop of a general stack from Python (issue 11, §2): `evs.simulate` and `evs.sweep`
of a `StackScenario` with per-sensor measurements and calibrations, timing and limits; the
paper's stack equals the 2×2 real loop; seeded per trajectory, bit-identical whatever the
chunks and executor; TOML round trip; bad input named by sensor and field."""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
import pytest

import evs
from evs import samplers as S

CAMERA = evs.Camera(pixel_noise=1.5, quantize=True)
SONAR = evs.Sonar(
    speed_of_sound=340.0,
    ring_radius=0.1,
    transducers=12,
    range_noise=0.01,
    range_resolution=0.005,
)
CAL = dict(focal_mm=5.3, speed_of_sound=346.0, ring_radius=0.12)
TIMING = evs.Timing(control_period=0.03, latency=2)
ACTUATOR = evs.Actuator(v_max=0.6, w_max=0.4, mode="scale")


def paper_pair(desired=(0.0, 2.0)):
    """The 2×2 real scenario and the same loop as the stack [Bearing, Range] on a unicycle."""
    two = evs.Scenario(
        desired=desired,
        duration=8.0,
        camera=CAMERA,
        sonar=SONAR,
        calibration=evs.Calibration(**CAL),
        timing=TIMING,
        actuator=ACTUATOR,
    )
    stack = evs.Stack(
        evs.Robot.unicycle(),
        [(6.0, 3.0)],
        [
            evs.Bearing(0, 1.0, measurement=CAMERA, calibration=evs.Calibration(focal_mm=5.3)),
            evs.Range(
                0,
                measurement=SONAR,
                calibration=evs.Calibration(speed_of_sound=346.0, ring_radius=0.12),
            ),
        ],
    )
    st = evs.StackScenario(
        stack,
        (0.0, 0.0, 0.0),
        desired=desired,
        gain=1.0,
        duration=8.0,
        inversion="exact",
        timing=TIMING,
        actuator=ACTUATOR,
    )
    return two, st


@pytest.mark.parametrize("desired", [(0.0, 2.0), (0.3, 1.5)])
def test_paper_stack_is_the_2x2_real_loop(desired):
    two, st = paper_pair(desired)
    assert st.is_realistic
    a = evs.simulate(two, seed=5, index=9)
    b = evs.simulate(st, seed=5, index=9)
    assert a.status == b.status
    assert a.measured is not None and b.measured is not None
    np.testing.assert_allclose(b.t, a.t, rtol=0, atol=0)
    for x, y in ((b.s, a.s), (b.u, a.u), (b.measured, a.measured), (b.pose, a.pose)):
        np.testing.assert_allclose(x, y, rtol=1e-8, atol=1e-10)
    # Another trajectory index draws other noise.
    c = evs.simulate(st, seed=5, index=10)
    assert not np.array_equal(c.measured, b.measured)


def four_points(**realism):
    """The classic free flyer on four image points of a square, noisy pixels, a digital
    controller with latency."""
    cam = evs.Camera(pixel_noise=0.5, principal_point=(320.0, 240.0), fov=(1.2, 1.0))
    stack = evs.Stack(
        evs.Robot.free_flyer(),
        [(3.0, 0.5, 0.5), (3.0, -0.5, 0.5), (3.0, -0.5, -0.5), (3.0, 0.5, -0.5)],
        [evs.ImagePoint(i, measurement=cam) for i in range(4)],
    )
    return evs.StackScenario(
        stack,
        (0.0,) * 6,
        desired_pose=(1.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        duration=6.0,
        tolerance=0.01,
        timing=evs.Timing(control_period=0.02, latency=1),
        **realism,
    )


def test_four_point_free_flyer_real_loop_converges_with_depth_at_the_goal():
    sc = four_points()
    tr = evs.simulate(sc, seed=1)
    assert tr.status == "converged", tr
    assert tr.measured.shape == tr.s.shape == (len(tr.t), 8)
    # The estimates carry the pixel noise (0.5 px / 600 px in units of λ = 1); the truth none.
    resid = tr.measured[-100:] - tr.s[-100:]
    assert 0.3 * 0.5 / 600 < resid.std() < 3 * 0.5 / 600


def test_sweep_rows_are_simulate_and_bit_identical_whatever_chunks_and_executor():
    sc = four_points(actuator=evs.Actuator(limits=(0.5, 0.5, 0.5, 0.3, 0.3, 0.3)))
    poses = S.SpatialBox(low=(-0.2,) * 3, high=(0.2,) * 3, rotation_spread=0.1)
    n = 12
    ref = evs.sweep(sc, poses, n=n, seed=4, chunk_size=12, progress=False)

    def same(r):
        return all(
            np.array_equal(r.columns[k], ref.columns[k], equal_nan=True) for k in ref.columns
        )

    assert same(evs.sweep(sc, poses, n=n, seed=4, chunk_size=5, workers=1, progress=False))
    with ThreadPoolExecutor(2) as ex:
        assert same(evs.sweep(sc, poses, n=n, seed=4, chunk_size=4, executor=ex, progress=False))
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as ex:
        assert same(evs.sweep(sc, poses, n=n, seed=4, chunk_size=7, executor=ex, progress=False))
    # Row i is evs.simulate(..., seed=seed, index=i), and another seed is other noise.
    for i in (0, 5, 11):
        tr = evs.simulate(sc.replace(initial_pose=ref.initial_pose[i]), seed=4, index=i)
        assert tr.status == ref.status[i]
        np.testing.assert_array_equal(tr.final_pose, ref.final_pose[i])
    other = evs.sweep(sc, ref.initial_pose.copy(), seed=5, progress=False)
    assert not np.array_equal(other.final_pose, ref.final_pose)


def test_zero_noise_does_not_depend_on_the_seed():
    cam = evs.Camera(principal_point=(320.0, 240.0))
    sc = four_points().replace(
        stack=evs.Stack(
            evs.Robot.free_flyer(),
            [(3.0, 0.5, 0.5), (3.0, -0.5, 0.5), (3.0, -0.5, -0.5), (3.0, 0.5, -0.5)],
            [evs.ImagePoint(i, measurement=cam) for i in range(4)],
        )
    )
    a, b = evs.simulate(sc, seed=0, index=0), evs.simulate(sc, seed=99, index=7)
    for x, y in ((a.pose, b.pose), (a.measured, b.measured), (a.u, b.u)):
        np.testing.assert_array_equal(x, y)


def test_toml_and_dict_round_trips_keep_the_realism():
    _, st = paper_pair()
    sc = four_points(actuator=evs.Actuator(limits=(1.0,) * 6))
    sc = sc.replace(
        stack=evs.Stack(
            sc.stack.robot,
            sc.stack.landmarks,
            [
                evs.ImagePoint(
                    i,
                    measurement=sc.stack.sensors[i].measurement,
                    calibration=evs.Calibration(focal_mm=5.5, mount=(0, 0, 0, -1.2, 1.2, -1.2)),
                )
                for i in range(4)
            ],
        )
    )
    import tomllib

    for s in (st, sc):
        back = evs.StackScenario.from_config(tomllib.loads(s.to_toml())["stack"])
        assert back == s and back.is_realistic
        assert evs.StackScenario.from_dict(s.to_dict()) == s
        a, b = evs.simulate(s, seed=2), evs.simulate(back, seed=2)
        np.testing.assert_array_equal(a.pose, b.pose)


def test_evs_sweep_config_runs_the_real_stack_loop(tmp_path):
    from evs import sweep_config

    _, st = paper_pair()
    text = (
        "[sweep]\nn = 6\nseed = 3\n\n"
        + st.to_toml()
        + '\n[initial_poses]\nsampler = "annulus"\nradius = [3.0, 5.0]\nheading_spread = 0.3\n'
    )
    path = tmp_path / "real.toml"
    path.write_text(text)
    cfg = sweep_config.load(path)
    assert cfg.scenario.is_realistic
    res = evs.sweep(cfg.scenario, progress=False, **cfg.sweep_kwargs())
    tr = evs.simulate(cfg.scenario.replace(initial_pose=res.initial_pose[4]), seed=3, index=4)
    np.testing.assert_array_equal(tr.final_pose, res.final_pose[4])


def bearing_stack(**sensor):
    return evs.Stack(
        evs.Robot.unicycle(), [(6.0, 3.0)], [evs.Bearing(0, 1.0, **sensor), evs.Range(0)]
    )


@pytest.mark.parametrize(
    "sensor, match",
    [
        (
            lambda: dict(measurement=evs.Camera(pixel_noise=-1.0)),
            r"camera.pixel_noise = -1.0",
        ),
        (
            lambda: dict(measurement=evs.Camera(fov=(1.0, 0.5))),
            r"sensors\[0\]\.measurement\.fov\[1\] = 0.5: a bearing camera has one image axis",
        ),
        (
            lambda: dict(measurement=evs.Camera(fov=(4.0, 0.5))),
            r"camera.fov = 4.0",
        ),
        (
            lambda: dict(measurement=evs.Sonar()),
            r"sensors\[0\]\.measurement = sonar: sensor 0 is a bearing",
        ),
        (
            lambda: dict(measurement=evs.RangeSensor()),
            r"sensors\[0\]\.measurement = range sensor",
        ),
        (
            lambda: dict(
                measurement=evs.Camera(), calibration=evs.Calibration(speed_of_sound=340.0)
            ),
            r"sensors\[0\]\.calibration\.speed_of_sound = 340.0: .*no such property",
        ),
        (
            lambda: dict(calibration=evs.Calibration(focal_mm=5.0)),
            r"sensors\[0\]\.calibration\.focal_mm = 5.0: .*needs a camera measurement",
        ),
        (
            lambda: dict(calibration=evs.Calibration(mount=(0.0,) * 6)),
            r"sensors\[0\]\.calibration\.mount = .*spatial pose vector; the robot is planar",
        ),
        (
            lambda: dict(measurement=evs.Camera(offset=(0.1, 0.0))),
            r"sensors\[0\]\.measurement\.offset = .*mount",
        ),
        (
            lambda: dict(measurement=evs.Camera(principal_point=(float("nan"), 0.0))),
            r"camera.principal_point",
        ),
    ],
)
def test_bad_realism_names_the_sensor_and_the_value(sensor, match):
    with pytest.raises(evs.InvalidParameterError, match=match):
        evs.StackScenario(bearing_stack(**sensor()), (0.0, 0.0, 0.0), desired=(0.0, 2.0))


def test_bad_limits_and_ranges_are_named():
    with pytest.raises(evs.EvsError, match=r"actuator.limits: got 3 values, expected 2"):
        evs.StackScenario(
            bearing_stack(),
            (0.0, 0.0, 0.0),
            desired=(0.0, 2.0),
            actuator=evs.Actuator(limits=(1, 1, 1)),
        )
    with pytest.raises(evs.InvalidParameterError, match=r"actuator.limits\[1\] = -1.0"):
        evs.StackScenario(
            bearing_stack(),
            (0.0, 0.0, 0.0),
            desired=(0.0, 2.0),
            actuator=evs.Actuator(limits=(1, -1)),
        )
    stack = evs.Stack(
        evs.Robot.unicycle(),
        [(6.0, 3.0)],
        [evs.Bearing(0), evs.Range(0, measurement=evs.RangeSensor(resolution=-0.1))],
    )
    with pytest.raises(evs.InvalidParameterError, match=r"sensors\[1\]\.measurement\.resolution"):
        evs.StackScenario(stack, (0.0, 0.0, 0.0), desired=(0.0, 2.0))
    # Image points with no range and no desired pose: the depth is unobservable.
    sc = four_points()
    with pytest.raises(evs.InvalidParameterError, match=r"sensors\[0\]\.calibration\.depth"):
        evs.StackScenario(sc.stack, sc.initial_pose, desired=sc.desired_features)
    ok = evs.StackScenario(
        evs.Stack(
            sc.stack.robot,
            sc.stack.landmarks,
            [
                evs.ImagePoint(i, measurement=evs.Camera(), calibration=evs.Calibration(depth=2.0))
                for i in range(4)
            ],
        ),
        sc.initial_pose,
        desired=sc.desired_features,
    )
    assert ok.is_realistic


def test_moving_landmarks_and_feedforward_match_the_2x2_moving_target():
    motion = evs.TargetMotion(kind="circular", radius=0.5, rate=0.4, phase=0.3, feedforward=True)
    two = evs.Scenario(duration=8.0, target_motion=motion, timing=evs.Timing(control_period=0.02))
    st = evs.StackScenario.paper().replace(
        duration=8.0,
        inversion="exact",
        landmark_motion=motion,
        timing=evs.Timing(control_period=0.02),
    )
    a, b = evs.simulate(two), evs.simulate(st)
    assert a.status == b.status
    for x, y in ((b.s, a.s), (b.u, a.u), (b.pose, a.pose)):
        np.testing.assert_allclose(x, y, rtol=1e-8, atol=1e-10)
    # A spatial stack's landmarks move in 3-D, and the motion survives TOML.
    import tomllib

    sc = four_points(
        landmark_motion=evs.TargetMotion(kind="linear", velocity=(0.0, 0.05, 0.03)),
    )
    back = evs.StackScenario.from_config(tomllib.loads(sc.to_toml())["stack"])
    assert back == sc
    np.testing.assert_array_equal(evs.simulate(back, seed=1).s, evs.simulate(sc, seed=1).s)
    with pytest.raises(evs.InvalidParameterError, match="3-D motion is for a spatial stack"):
        evs.Scenario(target_motion=evs.TargetMotion(kind="linear", velocity=(0.1, 0.0, 0.0)))


def test_plot_features_draws_the_estimates_of_the_real_loop():
    import matplotlib

    matplotlib.use("Agg")
    tr = evs.simulate(four_points(), seed=0)
    ax = tr.plot_features()
    assert len(ax.lines) == 8 * 3  # truth, goal and estimate per feature
    np.testing.assert_array_equal(ax.lines[2].get_ydata(), tr.measured[:, 0])


def test_the_recording_budget_counts_the_estimates():
    # 5e7 steps of the paper stack: 72 bytes a sample fit the 4.4 GB budget for the ideal loop,
    # 88 (with ŝ) do not for the real one; refused before anything runs.
    ideal = evs.StackScenario.paper().replace(duration=5e5)
    evs._core.stack_check_recording(ideal._core_scenario, 1)
    real = ideal.replace(timing=evs.Timing())
    with pytest.raises(evs.InvalidParameterError, match="samples of 88 bytes"):
        evs.simulate(real)
    with pytest.raises(evs.InvalidParameterError, match="samples of 88 bytes"):
        evs.sweep(real, np.zeros((1, 3)), record=[0], record_every=1, progress=False)


# -- evs.Scenario.as_stack() of every realism part and law: the 2×2 loop is its stack --

AS_STACK_CASES = {
    "sensors, calibration, timing, limits": dict(
        camera=CAMERA,
        sonar=SONAR,
        calibration=evs.Calibration(**CAL),
        timing=TIMING,
        actuator=ACTUATOR,
    ),
    "a timing only (default sensors)": dict(timing=evs.Timing(control_period=0.05, latency=1)),
    "moving target with feed-forward": dict(
        target_motion=evs.TargetMotion(kind="linear", velocity=(0.1, -0.05), feedforward=True),
        camera=evs.Camera(pixel_noise=0.5),
        actuator=evs.Actuator(v_max=0.8, w_max=0.6),
    ),
    "barrier law": dict(
        law="barrier",
        barrier=evs.Barrier(fov=1.2, min_range=0.4),
        gain=((2.0, 2.5), (0.0, 1.0)),
        min_range=0.4,
        camera=evs.Camera(pixel_noise=0.5),
        timing=evs.Timing(control_period=0.02),
    ),
    "vision-only baseline": dict(
        law="ibvs",
        baseline=evs.Baseline(target_size=0.5, assumed_size=0.55, size_noise=1.0),
        camera=CAMERA,
        timing=TIMING,
    ),
}


@pytest.mark.parametrize("name", list(AS_STACK_CASES))
def test_every_realistic_2x2_scenario_is_its_stack(name):
    two = evs.Scenario(duration=8.0, **AS_STACK_CASES[name])
    st = two.as_stack()
    assert two.is_realistic and st.is_realistic and st.law == two.law
    a = evs.simulate(two, seed=5, index=9)
    b = evs.simulate(st, seed=5, index=9)
    assert a.status == b.status
    np.testing.assert_allclose(b.t, a.t, rtol=0, atol=0)
    for x, y in ((b.s, a.s), (b.u, a.u), (b.pose, a.pose)):
        np.testing.assert_allclose(x, y, rtol=1e-8, atol=1e-10)
    # The controller's readings; the baseline's second is its depth estimate in the 2×2 loop
    # and the (unused) range reading on the stack.
    cols = 1 if two.law == "ibvs" else 2
    np.testing.assert_allclose(b.measured[:, :cols], a.measured[:, :cols], rtol=1e-8, atol=1e-10)


def test_a_realistic_2x2_scenario_with_a_goal_interaction_runs_as_its_stack():
    # The 2×2 engine has no goal interaction: the scenario runs its stack's real loop, seeded
    # as the stack's, and a sweep's rows are that simulate.
    two = evs.Scenario(duration=8.0, interaction="mean", camera=CAMERA, timing=TIMING)
    assert two.runs_as_stack
    a = evs.simulate(two, seed=3, index=1)
    b = evs.simulate(two.as_stack(), seed=3, index=1)
    assert isinstance(a, evs.Trajectory) and a.status == b.status
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.measured, b.measured)
    poses = np.array([(0.0, 0.0, 0.0), (0.5, -0.5, 0.3)])
    res = evs.sweep(two, initial_poses=poses, seed=3, progress=False)
    for i in range(2):
        one = evs.simulate(two.replace(initial_pose=poses[i]), seed=3, index=i)
        assert res.status[i] == one.status
        np.testing.assert_array_equal(res.columns["final_pose"][i], one.pose[-1])
    with pytest.raises(evs.InvalidParameterError, match=r"camera\.offset"):
        evs.Scenario(interaction="mean", camera=evs.Camera(offset=(0.1, 0.0)))


@pytest.mark.parametrize("inversion", ["pinv", "auto"])
def test_condition_bound_in_the_real_loop_changes_only_the_reported_cond(inversion):
    """The real loop reports the bound of Ĵ's factor where asked and keeps every other number
    of the exact mode to the bit (the law's u is the exact mode's), in a sweep as in simulate."""
    exact = four_points(inversion=inversion, max_condition=50.0).replace(duration=1.0)
    bound = exact.replace(condition="bound")
    te, tb = evs.simulate(exact, seed=2), evs.simulate(bound, seed=2)
    for x, y in ((te.u, tb.u), (te.s, tb.s), (te.pose, tb.pose), (te.measured, tb.measured)):
        np.testing.assert_array_equal(x, y)
    ok = np.isfinite(te.condition)
    assert ok.sum() > 10
    ratio = tb.condition[ok] / te.condition[ok]
    assert np.all(ratio >= 1 - 1e-9) and np.all(ratio <= 6 * (1 + 1e-9)) and ratio.max() > 1.001
    starts = evs.samplers.SpatialBox(low=(-0.2,) * 3, high=(0.2,) * 3, rotation_spread=0.1)
    a = evs.sweep(exact, starts, n=24, seed=4, progress=False)
    b = evs.sweep(bound, starts, n=24, seed=4, progress=False)
    for col in a.columns:
        if col != "max_condition":
            np.testing.assert_array_equal(a.columns[col], b.columns[col], err_msg=col)
    assert np.all(b.columns["max_condition"] >= a.columns["max_condition"] * (1 - 1e-9))
