"""Checks whose verdict must not depend on the scale of the numbers: a gain's positive
definiteness, a robot's full column rank, and sensor scales that the model cannot carry
(a subnormal quantization step), refused by name."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

import evs
from evs import Robot, Stack, StackScenario

TINY = 5e-324  # the smallest subnormal


def _pd_exact(k: np.ndarray) -> bool:
    """xᵀKx > 0 for all x ≠ 0, in exact rational arithmetic on the float entries."""
    a, b, c, d = (Fraction(float(v)) for v in k.ravel())
    s = (b + c) / 2
    return a > 0 and d > 0 and a * d - s * s > 0


def _accepted(gain: np.ndarray) -> bool:
    try:
        evs.Controller(gain=gain)
    except evs.InvalidParameterError:
        return False
    return True


def test_a_positive_definite_gain_of_any_scale_is_accepted():
    k = np.diag([1e300, 1e-300])
    assert _accepted(k)
    sc = evs.Scenario(gain=k, duration=0.5)
    evs.simulate(sc)  # runs to a status, whatever it is
    # in a sweep, up front (it was refused there by the sweep's own copy of the check)
    res = evs.sweep(evs.Scenario(duration=0.5), np.zeros((3, 3)), np.array([k] * 3), progress=False)
    assert len(res) == 3
    res = evs.sweep(
        evs.Scenario(duration=0.5),
        np.zeros((2, 3)),
        np.array([[1e300, 1e-300]] * 2),
        progress=False,
    )
    assert len(res) == 2


def test_definiteness_agrees_with_exact_arithmetic_at_every_scale():
    # K = P S P with P = diag(p, q) keeps the definiteness of S; the scales put the entries
    # anywhere between 1e-300 and 1e300. Exact rational arithmetic is the oracle.
    rng = np.random.default_rng(7)
    verdicts = []
    for _ in range(3000):
        s = rng.uniform(-1, 1, (2, 2))
        p, q = 10.0 ** rng.uniform(-150, 150, 2)
        k = np.array([[p * p * s[0, 0], p * q * s[0, 1]], [p * q * s[1, 0], q * q * s[1, 1]]])
        exact = _pd_exact(k)
        a, d = Fraction(float(k[0, 0])), Fraction(float(k[1, 1]))
        sym = (Fraction(float(k[0, 1])) + Fraction(float(k[1, 0]))) / 2
        if a > 0 and d > 0 and abs(1 - sym * sym / (a * d)) < 1e-9:
            continue  # within rounding of singular: either verdict is right
        assert _accepted(k) == exact, k.tolist()
        verdicts.append(exact)
    assert 500 < sum(verdicts) < len(verdicts) - 500


def test_a_singular_gain_is_refused_at_every_scale():
    for scale in (TINY, 1e-300, 1.0, 1e300, np.finfo(float).max / 8):
        assert not _accepted(np.array([[1.0, 1.0], [1.0, 1.0]]) * scale)
        assert not _accepted(np.array([[4.0, 0.0], [4.0, 1.0]]) * scale)  # (b + c)² = 4ad
        # positive definite (3.99² < 16); at the subnormal scale 3.99 t rounds to 4 t
        assert _accepted(np.array([[4.0, 0.0], [3.99, 1.0]]) * scale) == (scale > TINY)


# A planar stack whose gain is k × k with k = 2.
def _stack_scenario(gain: object) -> StackScenario:
    stack = Stack(Robot.unicycle(), [(6.0, 3.0)], [evs.Bearing(0), evs.Range(0)])
    return StackScenario(stack, (0.0, 0.0, 0.0), gain=gain, desired=(0.0, 2.0), duration=0.5)


def test_a_stack_gain_of_any_scale_is_accepted():
    sc = _stack_scenario(np.diag([1e300, 1e-300]))
    evs.simulate(sc)
    rows = np.array([[1e300, 1e-300], [1e-300, 1e300]])
    assert len(evs.sweep(sc, np.zeros((2, 3)), rows, progress=False)) == 2
    with pytest.raises(evs.InvalidParameterError, match=r"gain.*positive definite"):
        _stack_scenario(np.array([[1e300, 1e300], [1e300, 1e300]]))


def test_one_criterion_for_every_gain():
    # The 2x2 controller, the stack and the sweep's up-front row check give the same verdict.
    sc2 = evs.Scenario(duration=0.1)
    stack = _stack_scenario(1.0)
    rng = np.random.default_rng(3)
    for _ in range(300):
        k = rng.uniform(-1, 1, (2, 2)) * 10.0 ** rng.uniform(-200, 200)
        k[0, 0], k[1, 1] = abs(k[0, 0]), abs(k[1, 1]) * 10.0 ** rng.uniform(-100, 100)
        verdict = _accepted(k)
        for scenario in (sc2, stack):
            try:
                evs._core.check_gain_rows(scenario._core_scenario, np.ascontiguousarray(k[None]))
                rows = True
            except evs.InvalidParameterError:
                rows = False
            assert rows == verdict, k.tolist()


def test_a_huge_robot_of_full_rank_is_accepted():
    big = [[1e308, 0.0], [0.0, 1e308], [1e308, -1e308]]
    robot = Robot.custom(big)
    assert robot.inputs == 2
    Stack(robot, [(6.0, 3.0)], [evs.Bearing(0), evs.Range(0)])
    # columns in very different units
    assert Robot.custom([[1e300, 0.0], [0.0, 1e-300], [0.0, 0.0]]).inputs == 2
    for scale in (1e-300, 1.0, 1e300):
        with pytest.raises(evs.InvalidParameterError, match=r"actuation.*singular: rank 1 < 2"):
            Robot.custom(np.array([[1.0, 2.0], [0.0, 0.0], [1.5, 3.0]]) * scale)
    with pytest.raises(evs.InvalidParameterError, match=r"actuation.*finite"):
        Robot.custom([[1.0], [math.inf], [0.0]])
    with pytest.raises(evs.ShapeError, match="actuation"):
        Robot.custom(np.ones((3, 4)))


@pytest.mark.parametrize(
    "part, field, value",
    [
        ("sonar", "range_resolution", 2.2e-311),
        ("sonar", "range_resolution", TINY),
        ("sonar", "speed_of_sound", TINY),
        ("sonar", "range_noise", 1e308),
        ("camera", "focal_mm", TINY),
        ("camera", "pixels_per_mm", 1e-310),
        ("camera", "pixel_noise", 1e308),
        ("calibration", "speed_of_sound", 1e-320),
        ("calibration", "focal_mm", TINY),
    ],
)
def test_sensor_scales_the_model_cannot_carry_are_refused_by_name(part, field, value):
    cls = {"sonar": evs.Sonar, "camera": evs.Camera, "calibration": evs.Calibration}[part]
    with pytest.raises(evs.InvalidParameterError, match=rf"^invalid {part}\.{field} = {value!r}"):
        cls(**{field: value})


def test_a_focal_length_in_pixels_that_overflows_is_refused():
    with pytest.raises(
        evs.InvalidParameterError, match=r"camera\.focal_mm \* camera\.pixels_per_mm"
    ):
        evs.Camera(focal_mm=1e200, pixels_per_mm=1e200)


def test_the_finest_range_resolution_measures_finite_ranges():
    sonar = evs.Sonar(range_resolution=np.finfo(float).tiny)  # the smallest normal step
    tr = evs.simulate(evs.Scenario(duration=2.0, sonar=sonar, camera=evs.Camera()))
    ideal = evs.simulate(evs.Scenario(duration=2.0, sonar=evs.Sonar(), camera=evs.Camera()))
    assert np.isfinite(tr.s).all() and tr.status == ideal.status
    np.testing.assert_allclose(tr.s, ideal.s, rtol=1e-12)
