"""The vision-only baseline as a law on any stack (issue 11, §3): `StackScenario(law="ibvs",
baseline=evs.Baseline(...))`. The paper's stack under it is the 2×2 `law="ibvs"` loop; on
the four-point free flyer it is classic IBVS with depth from apparent size; seeded per
trajectory, in `evs.sweep` and TOML; bad input named by the core."""

from __future__ import annotations

import numpy as np
import pytest
import tomllib

import evs
from evs import samplers as S

CAMERA = evs.Camera(pixel_noise=1.5, quantize=True)
SONAR = evs.Sonar(max_range=0.5)  # never an echo: the baseline never reads it
TIMING = evs.Timing(control_period=0.03, latency=2)


def baseline(**kw):
    return evs.Baseline(target_size=0.5, assumed_size=0.55, size_noise=2.0, **kw)


def paper_pair(interaction):
    two = evs.Scenario(
        desired=(0.2, 2.0),
        duration=8.0,
        camera=CAMERA,
        sonar=SONAR,
        calibration=evs.Calibration(focal_mm=5.3),
        timing=TIMING,
        law="ibvs",
        baseline=baseline(interaction=interaction),
    )
    stack = evs.Stack(
        evs.Robot.unicycle(),
        [(6.0, 3.0)],
        [
            evs.Bearing(0, 1.0, measurement=CAMERA, calibration=evs.Calibration(focal_mm=5.3)),
            evs.Range(0, measurement=SONAR),
        ],
    )
    st = evs.StackScenario(
        stack,
        (0.0, 0.0, 0.0),
        desired=(0.2, 2.0),
        duration=8.0,
        inversion="exact",
        timing=TIMING,
        law="ibvs",
        baseline=baseline(interaction=interaction),
    )
    return two, st


@pytest.mark.parametrize("interaction", ["current", "desired"])
def test_paper_stack_under_the_baseline_is_the_2x2_ibvs_loop(interaction):
    two, st = paper_pair(interaction)
    assert st.is_realistic
    a = evs.simulate(two, seed=5, index=9)
    b = evs.simulate(st, seed=5, index=9)
    assert a.status == b.status
    for x, y in ((b.s, a.s), (b.u, a.u), (b.measured, a.measured), (b.pose, a.pose)):
        np.testing.assert_allclose(x, y, rtol=1e-8, atol=1e-10)
    # The EVS law on the same stack loses the target: its sonar never echoes.
    evs_law = evs.simulate(st.replace(law="evs"), seed=5, index=9)
    assert evs_law.status == "target_lost"


def flyer(**kw):
    cam = evs.Camera(pixel_noise=0.5, principal_point=(320.0, 240.0))
    stack = evs.Stack(
        evs.Robot.free_flyer(),
        [(3.0, 0.5, 0.5), (3.0, -0.5, 0.5), (3.0, -0.5, -0.5), (3.0, 0.5, -0.5)],
        [
            evs.ImagePoint(i, measurement=cam, calibration=evs.Calibration(focal_mm=5.2))
            for i in range(4)
        ],
    )
    return evs.StackScenario(
        stack,
        (0.0,) * 6,
        desired_pose=(1.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        duration=6.0,
        tolerance=0.02,
        **kw,
    )


def test_four_point_ibvs_sweeps_are_simulate_and_seeded_per_trajectory():
    sc = flyer(
        law="ibvs", baseline=evs.Baseline(target_size=0.2, assumed_size=0.25, size_noise=1.0)
    )
    poses = S.SpatialBox(low=(-0.2,) * 3, high=(0.2,) * 3, rotation_spread=0.1)
    ref = evs.sweep(sc, poses, n=6, seed=4, chunk_size=6, progress=False)
    again = evs.sweep(sc, poses, n=6, seed=4, chunk_size=4, workers=1, progress=False)
    for k in ref.columns:
        np.testing.assert_array_equal(again.columns[k], ref.columns[k])
    for i in (0, 5):
        tr = evs.simulate(sc.replace(initial_pose=ref.initial_pose[i]), seed=4, index=i)
        assert tr.status == ref.status[i]
        np.testing.assert_array_equal(tr.final_pose, ref.final_pose[i])
    # The width noise is drawn: without it, another run; the EVS law, another again.
    quiet = sc.replace(baseline=evs.Baseline(target_size=0.2, assumed_size=0.25))
    a = evs.simulate(sc, seed=4, index=0)
    assert not np.array_equal(evs.simulate(quiet, seed=4, index=0).pose, a.pose)
    assert not np.array_equal(evs.simulate(sc.replace(law="evs"), seed=4, index=0).pose, a.pose)


def test_the_baseline_round_trips_through_dicts_and_toml():
    sc = flyer(
        law="ibvs", baseline=evs.Baseline(target_size=0.2, size_noise=1.0, interaction="desired")
    )
    for back in (
        evs.StackScenario.from_config(tomllib.loads(sc.to_toml())["stack"]),
        evs.StackScenario.from_dict(sc.to_dict()),
    ):
        assert back == sc and back.law == "ibvs"
        np.testing.assert_array_equal(
            evs.simulate(back, seed=2).pose, evs.simulate(sc, seed=2).pose
        )
    # An EVS scenario's dict is what it was before the baseline.
    assert "law" not in flyer().to_dict() and "baseline" not in flyer().to_dict()


def test_bad_baselines_are_named_by_the_core():
    with pytest.raises(evs.InvalidParameterError, match="law"):
        flyer(law="vision")
    with pytest.raises(evs.InvalidParameterError, match=r"baseline\.size_noise"):
        flyer(law="ibvs", baseline={"size_noise": -1.0})
    ranges = evs.Stack(evs.Robot.omnidirectional(), [(2.0, 0.0)], [evs.Range(0)])
    with pytest.raises(evs.InvalidParameterError, match="baseline = a stack without a camera"):
        evs.StackScenario(ranges, (0.0, 0.0, 0.0), desired_pose=(0.5, 0.5, 0.0), law="ibvs")
    mixed = evs.Stack(
        evs.Robot.unicycle(), [(6.0, 3.0), (4.0, -2.0)], [evs.Bearing(0, 1.0), evs.Range(1)]
    )
    with pytest.raises(evs.InvalidParameterError, match=r"sensors\[1\]"):
        evs.StackScenario(mixed, (0.0, 0.0, 0.0), desired_pose=(1.0, 1.0, 0.3), law="ibvs")
