"""The real loop at the Python boundary (issue 4, first slice): `evs.Camera`, `Sonar`,
`Calibration`, `Timing`, `Actuator` in `evs.Scenario` and `evs.simulate`.

Deterministic parts are tested exactly (zero-order hold, latency, saturation, time-of-flight
and focal-length arithmetic through the calibration) or against an independent numpy model of
the digital loop; noise with fixed seeds against its stated distribution; the field of view,
the sonar beams and ranges against the geometry; bad input field by field.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import pickle
from collections import deque

import numpy as np
import pytest

import evs

from reference_model import M, features, flow

SC = (
    evs.Scenario.paper()
)  # target (6, 3), robot at the origin facing +x: bearing 26.57°, range 6.708 m
F_PX = 600.0  # the paper's 5 mm × 120 px/mm
STILL = evs.Timing(
    latency=SC.steps + 1
)  # no reading ever reaches the law: u = 0, the robot stays put


def law(sc: evs.Scenario) -> evs.Controller:
    return evs.Controller(focal_length=sc.focal_length, gain=sc.gain, desired=sc.desired)


def steps_of(u: np.ndarray) -> np.ndarray:
    """Rows k >= 1 where u differs from row k - 1."""
    return np.flatnonzero(np.any(u[1:] != u[:-1], axis=1)) + 1


def round_half_away(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


def wrap(a: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * a))


# -- construction, defaults, plumbing -----------------------------------------------------------


def test_defaults_are_the_papers_sensors_and_a_perfect_loop() -> None:
    cam, sonar, cal, timing, act = (
        evs.Camera(),
        evs.Sonar(),
        evs.Calibration(),
        evs.Timing(),
        evs.Actuator(),
    )
    assert (cam.focal_mm, cam.pixels_per_mm, cam.focal_px) == (5.0, 120.0, 600.0)
    assert (cam.pixel_noise, cam.quantize, cam.fov, cam.offset) == (0.0, False, None, (0.0, 0.0))
    assert (sonar.speed_of_sound, sonar.ring_radius, sonar.transducers, sonar.range_noise) == (
        343.0,
        0.0,
        0,
        0.0,
    )
    assert sonar.beam_width == pytest.approx(math.radians(25)) and sonar.max_range == math.inf
    assert dataclasses.astuple(cal) == (None,) * 7  # focal, sound, ring, offset, pp, mount, depth
    assert (timing.control_period, timing.latency) == (None, 0)
    assert (act.v_max, act.w_max, act.mode) == (math.inf, math.inf, "clamp")
    # Any one part makes the loop realistic, and the missing parts take the same defaults:
    # a default part given or omitted is the same loop, bit for bit.
    runs = [
        evs.simulate(SC.replace(**{cls.key: cls()}))
        for cls in (evs.Camera, evs.Sonar, evs.Calibration, evs.Timing, evs.Actuator)
    ]
    everything = evs.simulate(
        SC.replace(camera=cam, sonar=sonar, calibration=cal, timing=timing, actuator=act)
    )
    for tr in runs:
        assert tr.measured is not None
        for name in ("t", "pose", "s", "u", "measured"):
            assert np.array_equal(getattr(tr, name), getattr(everything, name)), name


def test_the_ideal_loop_is_untouched() -> None:
    assert SC.realism is None and not SC.is_realistic
    tr = evs.simulate(SC)
    assert tr.measured is None
    again = evs.simulate(SC, seed=12345, index=7)  # the ideal loop has no noise: seeds are ignored
    assert all(np.array_equal(getattr(tr, k), getattr(again, k)) for k in ("t", "pose", "s", "u"))
    # Its dict and repr are what they were before the real loop existed (checkpoint keys stay
    # valid).
    assert sorted(SC.to_dict()) == sorted(
        [
            "target",
            "initial_pose",
            "focal_length",
            "desired",
            "gain",
            "dt",
            "duration",
            "tolerance",
            "min_range",
        ]
    )
    assert "camera" not in repr(SC) and repr(SC).startswith("Scenario(target=(6.0, 3.0)")


def test_a_perfect_digital_loop_is_a_first_order_approximation_of_the_ideal_one() -> None:
    # With perfect sensors and a sample every step, the law is held over each RK4 step instead
    # of being re-evaluated at its stages: an O(dt) difference. Halving dt halves it.
    gaps = []
    for dt in (0.04, 0.02, 0.01):
        sc = SC.replace(dt=dt, duration=4.0)
        gaps.append(
            np.linalg.norm(
                evs.simulate(sc).final_pose
                - evs.simulate(sc.replace(timing=evs.Timing())).final_pose
            )
        )
    assert 0 < gaps[-1] < 0.01
    for big, small in itertools.pairwise(gaps):
        assert 1.8 < big / small < 2.2, gaps


FULL = SC.replace(
    duration=5.0,
    camera=evs.Camera(
        focal_mm=4.0,
        pixels_per_mm=150.0,
        pixel_noise=0.5,
        quantize=True,
        fov=1.5,
        offset=(0.1, -0.05),
    ),
    sonar=evs.Sonar(
        speed_of_sound=340.0,
        ring_radius=0.1,
        transducers=16,
        beam_width=0.45,
        range_noise=0.01,
        range_resolution=0.002,
        max_range=12.0,
    ),
    calibration=evs.Calibration(
        focal_mm=4.2, speed_of_sound=345.0, ring_radius=0.12, camera_offset=(0.1, 0.0)
    ),
    timing=evs.Timing(control_period=0.02, latency=2),
    actuator=evs.Actuator(v_max=0.8, w_max=0.6, mode="scale"),
)


def test_realistic_scenarios_pickle_and_round_trip_through_dicts_and_json() -> None:
    assert FULL.is_realistic and isinstance(FULL.realism, evs._core.Realism)
    ref = evs.simulate(FULL, seed=4)
    back = pickle.loads(pickle.dumps(FULL))
    assert back == FULL and back.realism is not None and back.realism is not FULL.realism  # rebuilt
    d = FULL.to_dict()
    assert d["camera"]["offset"] == [0.1, -0.05] and d["actuator"] == {
        "v_max": 0.8,
        "w_max": 0.6,
        "mode": "scale",
    }
    from_json = evs.Scenario.from_dict(json.loads(json.dumps(d)))
    ideal_limits = evs.Scenario.from_dict(
        json.loads(json.dumps(SC.replace(actuator=evs.Actuator()).to_dict()))
    )
    assert from_json == FULL and ideal_limits.actuator.v_max == math.inf  # inf survives JSON
    for sc in (back, from_json, FULL.replace()):
        tr = evs.simulate(sc, seed=4)
        assert all(
            np.array_equal(getattr(tr, k), getattr(ref, k)) for k in ("pose", "u", "measured")
        )
    # replace() keeps the parts and rebuilds the core's configuration from the new dt
    assert FULL.replace(dt=0.005).timing == FULL.timing
    with pytest.raises(evs.InvalidParameterError, match=r"timing\.control_period.*dt = 0\.003"):
        FULL.replace(dt=0.003)


def test_from_dict_names_bad_nested_keys() -> None:
    d = SC.to_dict()
    with pytest.raises(evs.InvalidParameterError, match=r"camera\.pixel_nois\b"):
        evs.Scenario.from_dict({**d, "camera": {"pixel_nois": 1.0}})
    with pytest.raises(evs.InvalidParameterError, match=r"invalid sonar = 3"):
        evs.Scenario.from_dict({**d, "sonar": 3})
    with pytest.raises(evs.InvalidParameterError, match=r"unknown key\(s\) scenario\.noise"):
        evs.Scenario.from_dict({**d, "noise": 1.0})


# -- bad input, field by field ------------------------------------------------------------------

BAD = [
    (evs.Camera, dict(focal_mm=0.0), r"camera\.focal_mm = 0\.0"),
    (evs.Camera, dict(focal_mm=math.inf), r"camera\.focal_mm"),
    (evs.Camera, dict(pixels_per_mm=-120.0), r"camera\.pixels_per_mm"),
    (evs.Camera, dict(pixel_noise=-1.0), r"camera\.pixel_noise = -1\.0"),
    (evs.Camera, dict(pixel_noise=math.nan), r"camera\.pixel_noise"),
    (evs.Camera, dict(pixel_noise="1"), r"camera\.pixel_noise = '1': must be a real number"),
    (evs.Camera, dict(quantize="yes"), r"camera\.quantize = 'yes': must be True or False"),
    (evs.Camera, dict(quantize=1), r"camera\.quantize"),
    (evs.Camera, dict(fov=0.0), r"camera\.fov = 0\.0: must lie in \(0, π\)"),
    (evs.Camera, dict(fov=math.pi), r"camera\.fov"),
    (evs.Camera, dict(fov=3.2), r"invalid camera\.fov = 3\.2: must lie in \(0, π\) rad"),
    (evs.Camera, dict(fov=-0.5), r"camera\.fov"),
    (evs.Camera, dict(fov="wide"), r"camera\.fov = 'wide'"),
    (evs.Camera, dict(offset=(math.nan, 0.0)), r"camera\.offset.*finite"),
    (evs.Camera, dict(offset=(0.1, 0.2, 0.3)), r"camera\.offset has shape \(3,\)"),
    (evs.Camera, dict(offset="ahead"), r"camera\.offset"),
    (evs.Sonar, dict(speed_of_sound=0.0), r"sonar\.speed_of_sound"),
    (evs.Sonar, dict(ring_radius=-0.1), r"sonar\.ring_radius = -0\.1"),
    (
        evs.Sonar,
        dict(transducers=-1),
        r"sonar\.transducers = -1: must be an integer in \[0, 2\*\*32 - 1\]",
    ),
    (evs.Sonar, dict(transducers=2.5), r"sonar\.transducers = 2\.5: must be an integer"),
    (evs.Sonar, dict(transducers=True), r"sonar\.transducers"),
    (evs.Sonar, dict(transducers=2**32), r"sonar\.transducers"),
    (evs.Sonar, dict(beam_width=0.0), r"sonar\.beam_width = 0\.0"),
    (evs.Sonar, dict(beam_width=-0.2), r"sonar\.beam_width"),
    (evs.Sonar, dict(beam_width=7.0), r"sonar\.beam_width = 7\.0: must lie in \(0, 2π\]"),
    (evs.Sonar, dict(range_noise=-0.01), r"sonar\.range_noise"),
    (evs.Sonar, dict(range_resolution=-0.01), r"sonar\.range_resolution"),
    (evs.Sonar, dict(range_resolution=math.inf), r"sonar\.range_resolution"),
    (evs.Sonar, dict(max_range=0.0), r"sonar\.max_range"),
    (evs.Sonar, dict(max_range=math.nan), r"sonar\.max_range"),
    (evs.Calibration, dict(focal_mm=-5.0), r"calibration\.focal_mm"),
    (evs.Calibration, dict(speed_of_sound=0.0), r"calibration\.speed_of_sound"),
    (evs.Calibration, dict(ring_radius=-1.0), r"calibration\.ring_radius"),
    (evs.Calibration, dict(camera_offset=(math.inf, 0.0)), r"calibration\.camera_offset"),
    (evs.Calibration, dict(camera_offset=(1.0,)), r"calibration\.camera_offset has shape"),
    (evs.Calibration, dict(focal_mm="5"), r"calibration\.focal_mm = '5'"),
    (evs.Timing, dict(latency=-1), r"timing\.latency = -1"),
    (evs.Timing, dict(latency=1.5), r"timing\.latency = 1\.5: must be an integer"),
    (evs.Timing, dict(latency=2.0), r"timing\.latency = 2\.0: must be an integer"),
    (evs.Timing, dict(latency=True), r"timing\.latency"),
    (evs.Timing, dict(latency="1"), r"timing\.latency"),
    (evs.Timing, dict(latency=2**64), r"timing\.latency"),
    (
        evs.Timing,
        dict(control_period=0.0),
        r"timing\.control_period = 0\.0: must be finite and > 0",
    ),
    (evs.Timing, dict(control_period=-0.05), r"timing\.control_period"),
    (evs.Timing, dict(control_period=math.nan), r"timing\.control_period"),
    (evs.Timing, dict(control_period=math.inf), r"timing\.control_period"),
    (evs.Timing, dict(control_period="0.05"), r"timing\.control_period = '0\.05'"),
    (evs.Actuator, dict(v_max=0.0), r"actuator\.v_max = 0\.0"),
    (evs.Actuator, dict(w_max=-1.0), r"actuator\.w_max"),
    (evs.Actuator, dict(v_max=math.nan), r"actuator\.v_max"),
    (evs.Actuator, dict(mode="clip"), r'actuator\.mode = clip: must be "clamp" or "scale"'),
    (evs.Actuator, dict(mode=3), r"actuator\.mode = 3"),
    (evs.Actuator, dict(mode=None), r"actuator\.mode = None"),
]


@pytest.mark.parametrize("cls, kwargs, match", BAD, ids=[f"{c.__name__}-{k}" for c, k, _ in BAD])
def test_bad_values_raise_evs_errors_naming_the_field(cls, kwargs, match) -> None:
    with pytest.raises(evs.EvsError, match=match) as info:
        cls(**kwargs)
    assert isinstance(
        info.value, (evs.InvalidParameterError, evs.ShapeError)
    )  # never a bare TypeError/OverflowError


def test_the_good_neighbours_of_the_bad_values_are_accepted() -> None:
    evs.Camera(
        fov=math.pi - 1e-9,
        pixel_noise=0.0,
        quantize=np.bool_(True),
        focal_mm=np.float64(5.0),
        offset=np.array([0.1, 0.0]),
    )
    evs.Sonar(
        transducers=np.int64(8),
        beam_width=2 * math.pi,
        ring_radius=0.0,
        range_resolution=0.0,
        max_range=1e-3,
    )
    evs.Timing(latency=np.int32(3), control_period=1e-3)
    evs.Timing(latency=2**64 - 1)
    evs.Actuator(v_max=math.inf, mode="scale")


@pytest.mark.parametrize(
    "period, ok",
    [(0.01, True), (0.05, True), (0.3, True), (0.015, False), (0.005, False), (0.0999, False)],
)
def test_the_control_period_is_a_whole_multiple_of_dt(period: float, ok: bool) -> None:
    if ok:
        assert SC.replace(timing=evs.Timing(control_period=period)).is_realistic
    else:
        with pytest.raises(
            evs.InvalidParameterError,
            match=rf"timing\.control_period = {period}: must be a whole multiple.*dt = 0\.01",
        ):
            SC.replace(timing=evs.Timing(control_period=period))


def test_scenario_parts_must_be_the_right_class() -> None:
    with pytest.raises(
        evs.InvalidParameterError, match=r"invalid camera = Sonar\(.*must be an evs\.Camera or None"
    ):
        SC.replace(camera=evs.Sonar())
    with pytest.raises(evs.InvalidParameterError, match=r"invalid timing = \{'latency': 1\}"):
        evs.Scenario(timing={"latency": 1})
    with pytest.raises(dataclasses.FrozenInstanceError):
        evs.Camera().pixel_noise = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    "kw", [dict(seed=-1), dict(seed=2**64), dict(seed=1.0), dict(index=-3), dict(index=True)]
)
def test_bad_seeds_and_indices(kw) -> None:
    with pytest.raises(evs.InvalidParameterError, match=next(iter(kw))):
        evs.simulate(FULL, **kw)


# -- the digital loop against an independent model ---------------------------------------------


def reference_digital_loop(
    sc: evs.Scenario,
    *,
    period_steps: int,
    latency: int,
    focal_ratio: float,
    c_ratio: float,
    r: float,
    r_hat: float,
    v_max: float,
    w_max: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The digital loop with noiseless, unquantized sensors, in numpy: the features of the true
    pose (reference_model), read through the calibration (γ̂ = γ f/f̂, δ̂ = ĉ/c (δ − r) + r̂)
    every `period_steps` steps, the law (evs.Controller) on the reading `latency` samples old,
    clamped, held, and the unicycle moved by the exact flow g·exp(dt M u) of the held control.
    Returns the poses and controls at every step."""
    controller, target = law(sc), np.array(sc.target)
    pose, u = np.array(sc.initial_pose), np.zeros(2)
    pipeline: deque[np.ndarray] = deque()
    poses, us = [], []
    for k in range(sc.steps + 1):
        if k % period_steps == 0:
            gamma, delta = features(pose, target, sc.focal_length)
            pipeline.append(np.array([gamma * focal_ratio, c_ratio * (delta - r) + r_hat]))
            u = (
                np.clip(controller.step(pipeline.popleft()), [-v_max, -w_max], [v_max, w_max])
                if len(pipeline) > latency
                else np.zeros(2)
            )
        poses.append(pose)
        us.append(u)
        pose = flow(pose, M @ u, sc.dt)
    return np.array(poses), np.array(us)


def test_digital_loop_matches_an_independent_model() -> None:
    # Sampling at 20 Hz over a 100 Hz plant, two samples of latency, clamped inputs, and a
    # controller that believes a 10% longer focal length, a 10% faster sound and a wrong ring.
    sc = SC.replace(
        duration=8.0,
        sonar=evs.Sonar(ring_radius=0.1),
        calibration=evs.Calibration(focal_mm=5.5, speed_of_sound=1.1 * 343.0, ring_radius=0.15),
        timing=evs.Timing(control_period=0.05, latency=2),
        actuator=evs.Actuator(v_max=0.6, w_max=0.4),
    )
    tr = evs.simulate(sc)
    assert len(tr) == sc.steps + 1
    model = dict(
        period_steps=5, focal_ratio=5.0 / 5.5, c_ratio=1.1, r=0.1, r_hat=0.15, v_max=0.6, w_max=0.4
    )
    poses, us = reference_digital_loop(sc, latency=2, **model)
    assert np.abs(tr.u).max(axis=0).tolist() == [0.6, 0.4]  # both limits bind somewhere
    # evs integrates the held control by RK4 in the landmark chart; the model moves exactly:
    # they differ by RK4's error only.
    assert np.abs(tr.pose[:, :2] - poses[:, :2]).max() < 1e-7
    assert np.abs(wrap(tr.pose[:, 2] - poses[:, 2])).max() < 1e-7
    assert np.abs(tr.u - us).max() < 1e-7
    # and the tolerance tells: one sample less of latency is a different loop
    _, off_by_one = reference_digital_loop(sc, latency=1, **model)
    assert np.abs(tr.u - off_by_one).max() > 1e-3


def test_zero_order_hold_and_latency_shift_are_exact() -> None:
    sc = SC.replace(duration=3.0, timing=evs.Timing(control_period=0.03, latency=2))
    tr = evs.simulate(sc)
    c = law(sc)
    m, lag = 3, 2  # steps per controller sample, samples of latency
    changes = steps_of(tr.u)
    assert len(changes) > 50 and np.all(
        changes % m == 0
    )  # u moves only at controller samples (ZOH)
    assert np.all(steps_of(tr.measured) % m == 0)  # and so do the readings
    assert np.all(tr.u[: m * lag] == 0.0)  # no reading has come through yet: stand still
    for k in range(m * lag, len(tr)):
        j = k - k % m  # the controller sample holding at step k
        assert np.array_equal(tr.u[k], c.step(tr.measured[j - m * lag])), (
            k
        )  # the law at the reading `lag` samples old


#: A start 55° off the target, so that both limits bind at times, and neither at others.
LIMITED = SC.replace(initial_pose=(0.0, 0.0, -0.8))
LIMITS = [0.6, 0.3]


def test_saturation_clamp() -> None:
    sc = LIMITED.replace(actuator=evs.Actuator(*LIMITS, mode="clamp"))
    tr = evs.simulate(sc)
    raw = np.array([law(sc).step(s) for s in tr.measured])
    assert np.array_equal(tr.u, np.clip(raw, np.negative(LIMITS), LIMITS))
    assert np.abs(tr.u).max(axis=0).tolist() == LIMITS
    assert (np.abs(raw) > LIMITS).any(axis=0).all()  # both limits were exceeded by the law


def test_saturation_scale_keeps_the_direction() -> None:
    sc = LIMITED.replace(actuator=evs.Actuator(*LIMITS, mode="scale"))
    tr = evs.simulate(sc)
    raw = np.array([law(sc).step(s) for s in tr.measured])
    assert np.all(np.abs(tr.u) <= LIMITS)
    ratio = np.abs(raw) / LIMITS
    over = ratio.max(axis=1)
    binding = np.argmax(ratio, axis=1)
    for limit in (0, 1):  # each limit binds at some samples, and neither at others
        assert ((over > 1) & (binding == limit)).sum() > 50, limit
    assert (over < 1).sum() > 50
    inside = over <= 1
    assert np.array_equal(tr.u[inside], raw[inside])  # within the limits: the law itself
    # beyond them: the law scaled by one factor (its direction kept), so the tighter limit just
    # binds
    np.testing.assert_allclose(
        tr.u[~inside], raw[~inside] / over[~inside, None], rtol=1e-14, atol=0
    )
    np.testing.assert_allclose(np.max(np.abs(tr.u[~inside]) / LIMITS, axis=1), 1.0, rtol=1e-14)
    # while clamping turns u
    clamped = LIMITED.replace(actuator=evs.Actuator(*LIMITS, mode="clamp"))
    ct = evs.simulate(clamped)
    raw = np.array([law(clamped).step(s) for s in ct.measured])
    turned = raw[:, 0] * ct.u[:, 1] - raw[:, 1] * ct.u[:, 0]  # raw × u: 0 when parallel
    assert np.abs(turned).max() > 0.01


def test_saturation_scale_never_exceeds_the_limits() -> None:
    # u · (v_max / |u1|) can round one ulp above the limit; the core clamps that ulp away.
    tr = evs.simulate(LIMITED.replace(actuator=evs.Actuator(*LIMITS, mode="scale")))
    assert np.all(np.abs(tr.u) <= LIMITS), np.abs(tr.u).max(axis=0)


# -- calibration arithmetic -----------------------------------------------------------------------


def test_time_of_flight_through_the_calibration() -> None:
    # l = c t / 2 on the truth side, δ̂ = ĉ t / 2 + r̂ on the controller's: with ĉ = 1.1 c the
    # controller reads δ̂ = 1.1 (δ − r) + r̂, at every sample, from the true δ of that sample.
    r, r_hat = 0.1, 0.15
    sc = SC.replace(
        sonar=evs.Sonar(ring_radius=r),
        calibration=evs.Calibration(speed_of_sound=1.1 * 343.0, ring_radius=r_hat),
    )
    tr = evs.simulate(sc)
    np.testing.assert_allclose(tr.measured[:, 1], 1.1 * (tr.s[:, 1] - r) + r_hat, rtol=1e-14)
    np.testing.assert_allclose(
        tr.measured[:, 0], tr.s[:, 0], rtol=1e-14
    )  # the true focal length: γ̂ = γ
    # The controller servos δ̂ to δ* = 2: the robot stops where 1.1 (δ − r) + r̂ = 2.
    assert tr.final_features[1] == pytest.approx((2.0 - r_hat) / 1.1 + r, abs=1e-6)
    assert tr.status == "not_converged"  # judged on the truth, which misses δ* by the bias


def test_a_focal_length_error_scales_the_bearing() -> None:
    # γ̂ = λ u / f̂_px with u = f_px y/x: the controller's bearing is γ · f / f̂.
    sc = SC.replace(
        desired=(0.1, 2.0),
        camera=evs.Camera(focal_mm=5.0),
        calibration=evs.Calibration(focal_mm=4.0),
    )
    tr = evs.simulate(sc)
    np.testing.assert_allclose(tr.measured[:, 0], tr.s[:, 0] * 5.0 / 4.0, rtol=1e-13)
    np.testing.assert_allclose(tr.measured[:, 1], tr.s[:, 1], rtol=1e-14)
    assert tr.final_features[0] == pytest.approx(
        0.1 * 4.0 / 5.0, abs=1e-6
    )  # γ̂ → γ* means γ → γ* f̂ / f


def test_a_camera_offset_known_to_the_controller_is_compensated() -> None:
    offset = (0.3, 0.1)
    sc = SC.replace(duration=5.0, camera=evs.Camera(offset=offset))
    knows = evs.simulate(sc.replace(calibration=evs.Calibration(camera_offset=offset)))
    np.testing.assert_allclose(
        knows.measured, knows.s, rtol=1e-12, atol=1e-12
    )  # the body-origin features
    naive = evs.simulate(
        sc
    )  # believes the paper's collocated camera: reads the bearing seen from the camera
    x, y = naive.landmark[:, 0] - offset[0], naive.landmark[:, 1] - offset[1]
    np.testing.assert_allclose(naive.measured[:, 0], y / x, rtol=1e-13)
    np.testing.assert_allclose(naive.measured[:, 1], naive.s[:, 1], rtol=1e-14)


# -- noise -----------------------------------------------------------------------------------------


QUIET = SC.replace(
    duration=6.0,
    camera=evs.Camera(quantize=True, fov=1.2, offset=(0.05, 0.0)),
    sonar=evs.Sonar(ring_radius=0.1, range_resolution=0.01, transducers=12, beam_width=0.6),
    calibration=evs.Calibration(focal_mm=5.2, speed_of_sound=350.0),
    timing=evs.Timing(control_period=0.02, latency=1),
    actuator=evs.Actuator(v_max=0.7, w_max=0.5, mode="scale"),
)


def test_zero_noise_is_exactly_noiseless_whatever_the_seed() -> None:
    runs = [
        evs.simulate(QUIET, seed=s, index=i)
        for s, i in ((0, 0), (1, 0), (2**64 - 1, 0), (7, 123456))
    ]
    for tr in runs[1:]:
        for k in ("t", "pose", "s", "u", "measured"):
            assert np.array_equal(getattr(tr, k), getattr(runs[0], k)), k
    # the same loop with noise depends on the seed and the index, and only on them
    noisy = QUIET.replace(
        camera=dataclasses.replace(QUIET.camera, pixel_noise=0.5),
        sonar=dataclasses.replace(QUIET.sonar, range_noise=0.005),
    )
    a, b = evs.simulate(noisy, seed=0), evs.simulate(noisy, seed=0)
    assert np.array_equal(a.pose, b.pose) and np.array_equal(a.measured, b.measured)
    for kw in (dict(seed=1), dict(seed=0, index=1)):
        assert not np.array_equal(evs.simulate(noisy, **kw).measured, a.measured), kw
    assert not np.array_equal(a.measured, runs[0].measured)


def held_still(seed: int = 11, **parts) -> evs.Trajectory:
    tr = evs.simulate(SC.replace(timing=STILL, **parts), seed=seed)
    assert np.all(tr.u == 0.0) and np.all(tr.pose == tr.pose[0]) and len(tr) == SC.steps + 1
    return tr


def assert_spread(x: np.ndarray, sd: float) -> None:
    """Mean 0 and standard deviation `sd`, each within 4 standard errors; uncorrelated in time;
    68.3% within one sd (a uniform of that sd has 57.7%)."""
    n = len(x)
    assert abs(x.mean()) < 4 * sd / math.sqrt(n), x.mean()
    assert abs(x.std(ddof=1) - sd) < 4 * sd / math.sqrt(2 * n), x.std(ddof=1)
    assert abs(np.corrcoef(x[:-1], x[1:])[0, 1]) < 4 / math.sqrt(n)
    inside = np.mean(np.abs(x) < sd)
    assert abs(inside - 0.6827) < 4 * math.sqrt(0.6827 * 0.3173 / n), inside


@pytest.mark.parametrize("sigma", [0.4, 3.0])
def test_pixel_noise_has_the_stated_spread(sigma: float) -> None:
    tr = held_still(camera=evs.Camera(pixel_noise=sigma))
    pixels = tr.measured[:, 0] * F_PX  # γ̂ = λ u / f_px with λ = 1
    assert_spread(pixels - F_PX * 3.0 / 6.0, sigma)
    np.testing.assert_allclose(tr.measured[:, 1], tr.s[0, 1], rtol=1e-15)  # the sonar is quiet


def test_sonar_noise_has_the_stated_spread() -> None:
    tr = held_still(sonar=evs.Sonar(range_noise=0.02, ring_radius=0.2))
    assert_spread(tr.measured[:, 1] - math.hypot(6.0, 3.0), 0.02)
    np.testing.assert_allclose(tr.measured[:, 0], 0.5, rtol=1e-15)  # the camera is quiet


def test_noise_is_independent_between_trajectories() -> None:
    a = held_still(camera=evs.Camera(pixel_noise=1.0), seed=5).measured[:, 0]
    b = evs.simulate(
        SC.replace(timing=STILL, camera=evs.Camera(pixel_noise=1.0)), seed=5, index=1
    ).measured[:, 0]
    assert abs(np.corrcoef(a, b)[0, 1]) < 4 / math.sqrt(len(a))


def test_quantized_pixels_are_whole_numbers() -> None:
    sc = SC.replace(duration=8.0, camera=evs.Camera(quantize=True))
    tr = evs.simulate(sc)
    pixels = tr.measured[:, 0] * F_PX
    ideal = F_PX * tr.landmark[:, 1] / tr.landmark[:, 0]
    assert np.array_equal(
        np.round(pixels, 9), round_half_away(ideal)
    )  # the noiseless reading, rounded
    assert len(np.unique(np.round(pixels))) > 100
    noisy = evs.simulate(sc.replace(camera=evs.Camera(quantize=True, pixel_noise=0.7)), seed=2)
    px = noisy.measured[:, 0] * F_PX
    np.testing.assert_allclose(px, np.round(px), rtol=0, atol=1e-9)
    assert (
        np.abs(px - F_PX * noisy.landmark[:, 1] / noisy.landmark[:, 0]).max() > 1.0
    )  # the noise is there too


def test_quantized_ranges_are_multiples_of_the_resolution() -> None:
    r, res = 0.2, 0.05
    sc = SC.replace(duration=8.0, sonar=evs.Sonar(ring_radius=r, range_resolution=res))
    tr = evs.simulate(sc)
    steps = (tr.measured[:, 1] - r) / res  # l = δ̂ − r with the true calibration
    np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-9)
    np.testing.assert_allclose(steps, round_half_away((tr.s[:, 1] - r) / res), rtol=0, atol=1e-9)
    assert len(np.unique(np.round(steps))) > 50
    noisy = evs.simulate(
        sc.replace(sonar=evs.Sonar(ring_radius=r, range_resolution=res, range_noise=0.03)), seed=3
    )
    steps = (noisy.measured[:, 1] - r) / res
    np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-9)
    assert np.abs(steps - (noisy.s[:, 1] - r) / res).max() > 1.0


# -- what the sensors can see ----------------------------------------------------------------------

#: Initial bearings of the target (deg, from the optical axis), none on a boundary below.
BEARINGS = np.array(
    [
        b
        for b in np.arange(-80.0, 80.5, 2.5)
        if min(abs(abs(b) - 30.0), abs(abs(b) % 45.0 - 10.0), abs(abs(b) % 45.0 - 35.0)) > 0.2
    ]
)


def starts_at_bearings(deg: np.ndarray) -> np.ndarray:
    """Poses at the origin turned so that the target (6, 3) is seen at the given bearings."""
    return np.column_stack(
        [np.zeros(len(deg)), np.zeros(len(deg)), math.atan2(3.0, 6.0) - np.radians(deg)]
    )


def test_field_of_view_loses_the_target_at_the_start() -> None:
    sc = SC.replace(duration=1.0, camera=evs.Camera(fov=math.radians(60)))
    res = evs.sweep(sc, starts_at_bearings(BEARINGS), progress=False)
    outside = np.abs(BEARINGS) > 30.0
    assert outside.any() and (~outside).any()
    assert np.array_equal(res.samples == 0, outside)
    assert np.all(res.status[outside] == "target_lost")
    with pytest.raises(
        evs.OutOfDomainError,
        match=r"status target_lost.*field of view.*at 40 deg from the optical axis",
    ):
        evs.simulate(sc.replace(initial_pose=tuple(starts_at_bearings(np.array([40.0]))[0])))
    assert (
        evs.simulate(sc.replace(initial_pose=tuple(starts_at_bearings(np.array([25.0]))[0]))).status
        != "target_lost"
    )


def test_field_of_view_loses_the_target_during_the_run() -> None:
    # Servo to a bearing of 35°, beyond the 30° half-width: the run stops as the target crosses it.
    sc = SC.replace(
        desired=(math.tan(math.radians(35)), 2.0),
        initial_pose=tuple(starts_at_bearings(np.array([20.0]))[0]),
        camera=evs.Camera(fov=math.radians(60)),
    )
    tr = evs.simulate(sc)
    assert tr.status == "target_lost" and 10 < len(tr) < sc.steps
    bearing = np.degrees(np.arctan2(tr.landmark[:, 1], tr.landmark[:, 0]))
    assert bearing.max() <= 30.0 and bearing[-1] > 29.5
    assert evs.simulate(sc.replace(camera=evs.Camera(fov=math.radians(80)))).status == "converged"


def test_sonar_beams_gate_the_echo_at_the_start() -> None:
    # 8 transducers 45° apart, 20° beams: echoes only within 10° of a multiple of 45°.
    sc = SC.replace(duration=1.0, sonar=evs.Sonar(transducers=8, beam_width=math.radians(20)))
    res = evs.sweep(sc, starts_at_bearings(BEARINGS), progress=False)
    off_axis = np.abs(BEARINGS - 45.0 * np.round(BEARINGS / 45.0))
    blind = off_axis > 10.0
    assert blind.any() and (~blind).any()
    assert np.array_equal(res.samples == 0, blind)
    assert np.all(res.status[blind] == "target_lost")
    with pytest.raises(evs.OutOfDomainError, match=r"status target_lost.*no echo"):
        evs.simulate(sc.replace(initial_pose=tuple(starts_at_bearings(np.array([20.0]))[0])))


def test_sonar_range_limits_at_the_start() -> None:
    # The echo needs l = δ − r >= r and δ <= max_range: δ in [0.6, 5] here.
    sc = SC.replace(duration=0.5, sonar=evs.Sonar(ring_radius=0.3, max_range=5.0))
    distances = np.array([0.3, 0.55, 0.65, 1.0, 3.0, 4.9, 5.1, 8.0])
    bearing = math.atan2(3.0, 6.0)
    poses = np.column_stack(
        [
            6.0 - distances * math.cos(bearing),
            3.0 - distances * math.sin(bearing),
            np.full(len(distances), bearing),
        ]
    )
    res = evs.sweep(sc, poses, progress=False)
    assert np.array_equal(res.samples == 0, (distances < 0.6) | (distances > 5.0))


def test_a_lost_echo_holds_the_last_range() -> None:
    # Servo to a bearing of 25°, between the beams at 0° and 45° (±10°): once the target leaves
    # the front beam, the controller keeps its last range while the true range changes.
    sc = SC.replace(
        desired=(math.tan(math.radians(25)), 2.0),
        initial_pose=(0.0, 0.0, math.atan2(3.0, 6.0)),
        sonar=evs.Sonar(transducers=8, beam_width=math.radians(20)),
    )
    tr = evs.simulate(sc)
    assert tr.status == "not_converged" and len(tr) == sc.steps + 1
    bearing = np.degrees(np.arctan2(tr.landmark[:, 1], tr.landmark[:, 0]))
    echo = np.abs(bearing - 45.0 * np.round(bearing / 45.0)) <= 10.0
    assert echo[0] and not echo[-1] and (~echo).sum() > 1000
    np.testing.assert_allclose(
        tr.measured[echo, 1], tr.s[echo, 1], rtol=1e-14
    )  # an echo: the true range
    last = np.maximum.accumulate(
        np.where(echo, np.arange(len(tr)), 0)
    )  # the latest sample with an echo
    assert np.array_equal(tr.measured[:, 1], tr.measured[last, 1])  # none: that one's range, held
    assert np.abs(tr.s[~echo, 1] - tr.measured[~echo, 1]).max() > 0.5


# -- plots -----------------------------------------------------------------------------------------


def test_plots_show_the_measured_features() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = evs.simulate(
        SC.replace(duration=2.0, camera=evs.Camera(focal_mm=4.0, pixel_noise=2.0, quantize=True)),
        seed=1,
    )
    ax = tr.plot_image_feature()
    labels = [line.get_label() for line in ax.lines]
    assert labels == [r"$\gamma$", r"$\hat\gamma$ measured", r"$\gamma^*$"]
    scale = 4.0 * 120.0  # the scenario's camera, not the paper's 5 mm
    assert np.array_equal(ax.lines[0].get_ydata(), tr.s[:, 0] * scale)
    assert np.array_equal(ax.lines[1].get_ydata(), tr.measured[:, 0] * scale)
    ax = tr.plot_distance()
    assert np.array_equal(ax.lines[1].get_ydata(), tr.measured[:, 1])
    fig = tr.plot_figure5()
    fig.canvas.draw()
    ideal = evs.simulate(SC.replace(duration=2.0)).plot_image_feature()
    assert len(ideal.lines) == 2 and np.array_equal(
        ideal.lines[0].get_ydata(), evs.simulate(SC.replace(duration=2.0)).s[:, 0] * 600.0
    )
    plt.close("all")
