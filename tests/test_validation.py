"""Validation once, in Rust: the Python layer converts types, the core checks domains, and
its messages name the sensor and the row."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

import evs
from evs import Bearing, ImagePoint, Range, Robot, Stack

PACKAGE = Path(evs.__file__).parent
LANDMARKS = [(2.0, 0.5, 0.3), (3.0, -0.5, 0.3), (2.5, 0.0, -0.4), (2.2, -0.3, 0.5)]


def test_python_holds_no_copy_of_the_cores_checks():
    source = {p.name: p.read_text() for p in PACKAGE.glob("*.py")}
    for name, text in source.items():
        for pattern in (
            r"np\.linalg\.(eig|eigvals|eigvalsh|cholesky|matrix_rank|svd)\b",
            r"_core\.Realism\(\s*dt\s*=\s*(1\.0|_ANY_DT|self\.control_period)",
            r"<\s*[\w.]+\s*<\s*math\.pi",  # field-of-view bounds are the core's
        ):
            assert not re.search(pattern, text), f"{name}: {pattern}"


@pytest.mark.parametrize(
    ("sensors", "message"),
    [
        (
            [ImagePoint(i) for i in range(2)] + [ImagePoint(2, focal_length=-1.0)],
            r"^invalid sensors\[2\]\.focal_length = -1\.0: must be finite and > 0",
        ),
        (
            [ImagePoint(0), ImagePoint(1, fov=3.5)],
            r"^invalid sensors\[1\]\.fov = 3\.5: must be a full angle in \(0, π\) rad",
        ),
        (
            [ImagePoint(0), ImagePoint(7)],
            r"^invalid sensors\[1\]\.landmark = 7: the stack has 4 landmark\(s\)",
        ),
        (
            [ImagePoint(0), Bearing(1)],
            r"^invalid sensors\[1\] = sensor 1 \(bearing\): not defined on a spatial robot",
        ),
    ],
)
def test_sensor_errors_name_the_sensor(sensors, message):
    with pytest.raises(evs.InvalidParameterError, match=message):
        Stack(Robot.free_flyer(), LANDMARKS, sensors)


def test_mount_of_the_wrong_space_is_named_by_the_core():
    # A 3-value (planar) mount on the free flyer, a 6-value one on the unicycle: the core's
    # pose check, named by the sensor.
    with pytest.raises(
        evs.ShapeError, match=r"^sensors\[1\]\.mount: got 3 values, expected 6 \(spatial"
    ):
        Stack(Robot.free_flyer(), LANDMARKS, [ImagePoint(0), ImagePoint(1, mount=(0, 0, 0))])
    with pytest.raises(
        evs.ShapeError, match=r"^sensors\[0\]\.mount: got 6 values, expected 3 \(planar"
    ):
        Stack(Robot.unicycle(), [(3.0, 0.0)], [Bearing(0, mount=(0, 0, 0, 0, 0, 0))])
    with pytest.raises(
        evs.InvalidParameterError, match=r"^invalid sensors\[0\]\.mount = .*must be finite"
    ):
        Stack(Robot.unicycle(), [(3.0, 0.0)], [Bearing(0, mount=(0, math.nan, 0))])


def test_range_sensor_has_no_field_of_view_in_the_core():
    with pytest.raises(evs.InvalidParameterError, match=r"^invalid sensors\[0\]\.focal_length"):
        Stack(Robot.unicycle(), [(3.0, 0.0)], [Bearing(0, focal_length=0.0), Range(0)])


def test_gain_rows_are_named_by_their_row():
    sc = evs.StackScenario.paper().replace(duration=0.5)
    gains = np.ones((20, 2))
    gains[17] = (1.0, -2.0)
    with pytest.raises(evs.InvalidParameterError, match=r"^invalid gains\[17\] = .*1 of 20 rows"):
        evs.sweep(sc, np.tile(sc.initial_pose, (20, 1)), gains, progress=False)


def test_barrier_domain_is_the_cores():
    for fov in (0.0, math.pi, 3.5, -1.0):
        with pytest.raises(
            evs.InvalidParameterError, match=rf"^invalid barrier\.fov = {fov!r}: must lie in"
        ):
            evs.Barrier(fov=fov)
    for r in (-0.1, math.inf, math.nan):
        with pytest.raises(
            evs.InvalidParameterError, match=r"^invalid barrier\.min_range = .*: must be finite"
        ):
            evs.Barrier(min_range=r)
    assert evs.Barrier(fov=1.0, min_range=0.5).fov == 1.0


def test_realism_parts_are_validated_without_a_plant_step():
    with pytest.raises(evs.InvalidParameterError, match=r"^invalid timing\.control_period = -1"):
        evs.Timing(control_period=-1.0)
    # Any period > 0 is fine alone; only a scenario's dt decides whether it is a whole multiple.
    evs.Timing(control_period=0.0123)
    with pytest.raises(evs.InvalidParameterError, match=r"whole multiple"):
        evs.Scenario(dt=0.01, timing=evs.Timing(control_period=0.0123))
    # A realism bound to no plant step is refused by every scenario.
    with pytest.raises(evs.InvalidParameterError, match=r"^invalid realism\.dt = NaN"):
        evs._core.simulate(evs.Scenario()._core_scenario, 1, realism=evs._core.Realism())


def test_target_motion_is_the_cores():
    motion = evs.TargetMotion(kind="circular", radius=0.5, rate=0.3, phase=0.2)
    sc = evs.Scenario(duration=3.0, target_motion=motion, camera=evs.Camera())
    tr = evs.simulate(sc, every=7)
    np.testing.assert_array_equal(motion.position(tr.t, sc.target), tr.target_path)
    # The circle through the target at t = 0, about a centre radius away at angle phase + π.
    t = np.array([0.0, 1.0, 2.5])
    centre = np.asarray(sc.target) - 0.5 * np.array([math.cos(0.2), math.sin(0.2)])
    a = 0.3 * t + 0.2
    expected = centre + 0.5 * np.column_stack([np.cos(a), np.sin(a)])
    np.testing.assert_allclose(motion.position(t, sc.target), expected, rtol=0, atol=1e-15)
    lin = evs.TargetMotion(kind="linear", velocity=(0.1, -0.2))
    np.testing.assert_array_equal(lin.position([0.0, 2.0], (5.0, 1.0)), [[5.0, 1.0], [5.2, 0.6]])


def test_named_robots_are_the_cores():
    # The paper's rolling penny (§4): ξ = (ω, v_x, v_y) = (u₂, u₁, 0).
    np.testing.assert_array_equal(Robot.unicycle().matrix, [[0.0, 1.0], [1.0, 0.0], [0.0, 0.0]])
    np.testing.assert_array_equal(Robot.omnidirectional().matrix, np.eye(3))
    np.testing.assert_array_equal(Robot.free_flyer().matrix, np.eye(6))
    assert (Robot.unicycle().space, Robot.free_flyer().space) == ("planar", "spatial")
    with pytest.raises(evs.InvalidParameterError, match="the unicycle robot is planar"):
        Robot("unicycle", space="spatial")
