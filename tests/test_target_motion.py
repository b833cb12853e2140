"""Moving targets at the Python boundary (issue 4): `evs.TargetMotion` in `evs.Scenario`,
`evs.simulate`, `evs.sweep` and the TOML config.

A target at rest given as "linear" is the fixed-target loop bit for bit; the recorded body-
frame path obeys ṗ_b = J_ℓ M u + R(θ)ᵀ ṗ_w(t) against finite differences; a constant-velocity
target is tracked with the first-order loop's analytic lag |v| / k₂ without feed-forward and
with (almost) none with it; a circular target's world path is its circle.
"""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import numpy as np
import pytest

import evs
from evs import sweep_config

SC = evs.Scenario.paper()


def linear(vx: float, vy: float = 0.0, feedforward: bool = False) -> evs.TargetMotion:
    return evs.TargetMotion(kind="linear", velocity=(vx, vy), feedforward=feedforward)


def test_a_target_at_rest_is_the_fixed_target_loop_bit_for_bit() -> None:
    noisy = SC.replace(camera=evs.Camera(pixel_noise=1.0, quantize=True), tolerance=0.05)
    a = evs.simulate(noisy, seed=3)
    b = evs.simulate(noisy.replace(target_motion=linear(0.0)), seed=3)
    for name in ("t", "pose", "s", "u", "landmark", "measured", "target_path"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(b.target_path, np.tile(SC.target, (len(b), 1)))
    # The ideal loop reports its fixed target too.
    assert np.array_equal(
        evs.simulate(SC).target_path, np.tile(SC.target, (len(evs.simulate(SC)), 1))
    )
    ra = evs.sweep(noisy, n=20, seed=1, progress=False)
    rb = evs.sweep(noisy.replace(target_motion=linear(0.0)), n=20, seed=1, progress=False)
    assert np.array_equal(ra.final_pose, rb.final_pose)


@pytest.mark.parametrize(
    "motion",
    [
        linear(0.4, -0.25),
        evs.TargetMotion(kind="circular", radius=1.5, rate=0.6, phase=0.4),
        evs.TargetMotion(kind="circular", center=(5.0, 2.0), radius=1.0, rate=-0.8),
    ],
)
def test_body_frame_kinematics_against_finite_differences(motion: evs.TargetMotion) -> None:
    # A 10-step hold: inside a hold u is constant, so a central difference of the recorded
    # body-frame path is the rate J_l M u + R(theta)^T p_w'(t) to O(dt^2).
    sc = SC.replace(duration=6.0, target_motion=motion, timing=evs.Timing(control_period=0.1))
    tr = evs.simulate(sc)
    # The recorded world pose sees the target where the chart says: d = p_w(t) - R p_b.
    for k in range(0, len(tr), 37):
        assert np.allclose(
            evs.landmark_map(tr.pose[k], tr.target_path[k]), tr.landmark[k], atol=1e-9
        )
    assert np.allclose(tr.target_path, sc.target_path(tr.t), atol=1e-12)
    dt, h = sc.dt, 1e-6
    inside = [k for k in range(1, len(tr) - 1) if k % 10 not in (0, 9)]
    fd = (tr.landmark[2:] - tr.landmark[:-2])[np.array(inside) - 1] / (2 * dt)
    for row, k in zip(fd, inside, strict=True):
        _x, _y, th = tr.pose[k]
        u1, u2 = tr.u[k]
        v_w = (sc.target_path(tr.t[k] + h) - sc.target_path(tr.t[k] - h))[0] / (2 * h)
        c, s = math.cos(th), math.sin(th)
        p = tr.landmark[k]
        rate = np.array([-u1 + p[1] * u2, -p[0] * u2]) + np.array(
            [c * v_w[0] + s * v_w[1], -s * v_w[0] + c * v_w[1]]
        )
        assert np.allclose(row, rate, atol=5e-4), (k, row, rate)


@pytest.mark.parametrize("k2", [0.5, 1.0, 2.0])
def test_constant_velocity_target_lag_and_feedforward(k2: float) -> None:
    # Without feed-forward the features obey s~' = -K s~ + s'_target. Trailing the target at
    # gamma = 0 the target-induced rate is (0, |v|): steady state gamma~ = 0, delta~ = |v| / k2.
    v = 0.3
    sc = SC.replace(gain=(1.0, k2), duration=40.0, target_motion=linear(v))
    plain = evs.simulate(sc)
    lag = v / k2
    assert plain.status == "not_converged"
    assert abs(plain.final_error[0]) < 5e-3 * lag
    assert plain.final_error[1] == pytest.approx(lag, rel=0.02)
    ff = evs.simulate(sc.replace(target_motion=linear(v, feedforward=True)))
    assert ff.status == "converged"
    assert np.linalg.norm(ff.final_error) < 1e-4 * lag
    # The error decays: over the last 10 s it stays small (not just at the end).
    assert np.abs(ff.error[ff.t > 30.0]).max() < 1e-3 * lag
    # The sweep runs the same loop.
    res = evs.sweep(sc.replace(target_motion=linear(v, feedforward=True)), n=3, progress=False)
    assert np.array_equal(res.final_pose[0], ff.final_pose)


def test_circular_target_world_path_is_its_circle() -> None:
    m = evs.TargetMotion(kind="circular", radius=1.2, rate=0.5, phase=0.7, feedforward=True)
    sc = SC.replace(duration=15.0, target_motion=m, tolerance=0.05)
    tr = evs.simulate(sc)
    c = np.asarray(SC.target) - 1.2 * np.array(
        [math.cos(0.7), math.sin(0.7)]
    )  # through the target at t = 0
    assert np.allclose(tr.target_path[0], SC.target, atol=1e-12)
    assert np.allclose(np.hypot(*(tr.target_path - c).T), 1.2, atol=1e-12)
    angle = np.unwrap(np.arctan2(tr.target_path[:, 1] - c[1], tr.target_path[:, 0] - c[0]))
    assert np.allclose(angle, 0.7 + 0.5 * tr.t, atol=1e-9)
    # An explicit centre: the target starts on that circle, not at Scenario.target.
    m2 = evs.TargetMotion(kind="circular", center=(6.0, 2.0), radius=1.0, rate=0.3)
    sc2 = SC.replace(target_motion=m2)
    assert sc2.target_start == (7.0, 2.0)
    tr2 = evs.simulate(sc2)
    assert np.allclose(tr2.target_path[0], (7.0, 2.0))
    assert np.allclose(np.hypot(*(tr2.target_path - [6.0, 2.0]).T), 1.0, atol=1e-12)


def test_plot_world_path_draws_the_target_path() -> None:
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = evs.simulate(SC.replace(duration=5.0, target_motion=linear(0.2, 0.1)))
    ax = tr.plot_world_path()
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert "target path" in lines
    assert np.allclose(np.column_stack(lines["target path"].get_data()), tr.target_path)
    plt.close("all")
    ax = evs.simulate(SC.replace(duration=1.0)).plot_world_path()
    assert "target path" not in {ln.get_label() for ln in ax.get_lines()}
    plt.close("all")


def test_round_trips_and_toml() -> None:
    m = evs.TargetMotion(
        kind="circular", center=(1.0, 2.0), radius=0.5, rate=1.0, phase=0.1, feedforward=True
    )
    sc = SC.replace(target_motion=m)
    assert sc.is_realistic
    assert evs.Scenario.from_dict(sc.to_dict()) == sc
    assert sc.to_dict()["target_motion"]["center"] == [1.0, 2.0]
    back = pickle.loads(pickle.dumps(sc))
    assert back == sc and np.array_equal(evs.simulate(back).pose, evs.simulate(sc).pose)
    cfg = sweep_config.parse(
        {
            "scenario": {"duration": 5.0},
            "target_motion": {"kind": "linear", "velocity": [0.1, 0.0], "feedforward": True},
            "sweep": {"n": 4},
        }
    )
    assert cfg.scenario.target_motion == linear(0.1, feedforward=True)
    with pytest.raises(evs.InvalidParameterError, match=r"target_motion\.speed"):
        sweep_config.parse({"target_motion": {"kind": "linear", "speed": 1.0}})
    cfg = sweep_config.load(Path(evs.__file__).parent / "examples" / "moving_target.toml")
    assert cfg.scenario.target_motion is not None and cfg.scenario.target_motion.kind == "linear"


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(kind="spiral"), "target_motion.kind"),
        (dict(kind=3), "target_motion.kind"),
        (dict(kind="circular", radius=0.0), "target_motion.radius"),
        (dict(kind="circular", radius=-1.0), "target_motion.radius"),
        (dict(kind="circular", rate=math.inf), "target_motion.rate"),
        (dict(kind="circular", phase=math.nan), "target_motion.phase"),
        (dict(kind="linear", velocity=(math.nan, 0.0)), "target_motion.velocity"),
        (dict(kind="linear", velocity="fast"), "target_motion.velocity"),
        (dict(kind="circular", center=(0.0, math.inf)), "target_motion.center"),
        (dict(feedforward=1), "target_motion.feedforward"),
    ],
)
def test_bad_target_motion_names_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(evs.EvsError, match=field.replace(".", r"\.")):
        evs.TargetMotion(**kwargs)
    with pytest.raises(evs.InvalidParameterError):
        evs.Scenario(target_motion={"kind": "linear"})  # type: ignore[arg-type]


def test_feedforward_with_sampling_latency_and_the_baseline() -> None:
    # The estimator pairs the two readings the law acted on with the control applied between
    # them, so a 20 Hz controller two samples late still removes the lag.
    sc = SC.replace(duration=40.0, timing=evs.Timing(control_period=0.05, latency=2))
    plain = evs.simulate(sc.replace(target_motion=linear(0.3)))
    ff = evs.simulate(sc.replace(target_motion=linear(0.3, feedforward=True)))
    assert plain.final_error[1] == pytest.approx(0.3, rel=0.02)
    assert np.linalg.norm(ff.final_error) < 1e-3 * 0.3
    # The baseline chasing a circling target: feed-forward (with L in place of J) cuts the
    # tracking error by more than an order of magnitude.
    circ = dict(kind="circular", radius=1.0, rate=0.2)
    ib = sc.replace(law="ibvs")
    e_plain = np.abs(
        evs.simulate(ib.replace(target_motion=evs.TargetMotion(**circ))).error[-1000:]
    ).max()
    e_ff = np.abs(
        evs.simulate(ib.replace(target_motion=evs.TargetMotion(**circ, feedforward=True))).error[
            -1000:
        ]
    ).max()
    assert e_ff < 0.1 * e_plain
