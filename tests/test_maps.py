"""Every map of the diagram U --M--> TG --Tℓ--> TL --Th--> TS at the Python boundary, checked
against the independent numpy forward model of `reference_model` and finite differences of it.

Nothing here uses the closed forms of the core: J_h, J_ℓ and J are compared with derivatives of
h, ℓ and the unicycle flow taken numerically, so a sign or a swapped entry cannot hide.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import evs

from reference_model import (
    M,
    central_difference,
    ell,
    expm2,
    expm_taylor,
    fd_interaction_matrix,
    fd_jacobian,
    features,
    flow,
    flow_step,
    h,
    hat,
    place_target,
    rotation,
)

#: Every property runs 100 examples; no deadline (the first call pays for imports).
property_test = settings(deadline=None, max_examples=100)

focal_lengths = st.floats(0.1, 5.0)
# A landmark in front of the camera, away from the singular x → 0 edge of h.
body_points = st.tuples(st.floats(0.5, 20.0), st.floats(-20.0, 20.0)).map(np.array)
any_points = st.tuples(st.floats(-20.0, 20.0), st.floats(-20.0, 20.0)).map(np.array)
poses = st.tuples(st.floats(-10.0, 10.0), st.floats(-10.0, 10.0), st.floats(-math.pi, math.pi)).map(
    np.array
)
twists = st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)).map(np.array)
inputs = st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)).map(np.array)
desired = st.tuples(st.floats(-2.0, 2.0), st.floats(0.5, 10.0)).map(np.array)

diagonal_gains = st.tuples(st.floats(0.05, 10.0), st.floats(0.05, 10.0))


@st.composite
def non_symmetric_gains(draw: st.DrawFn) -> np.ndarray:
    """K = S + A with S symmetric positive definite and A skew: every positive-definite
    (xᵀKx > 0) real 2×2 matrix has this form. The skew part makes K non-symmetric."""
    l11, l21, l22 = draw(st.floats(0.2, 3.0)), draw(st.floats(-3.0, 3.0)), draw(st.floats(0.2, 3.0))
    low = np.array([[l11, 0.0], [l21, l22]])
    skew = draw(st.floats(-10.0, 10.0).filter(lambda c: abs(c) > 1e-3))
    return low @ low.T + skew * np.array([[0.0, 1.0], [-1.0, 0.0]])


gains = st.one_of(diagonal_gains.map(lambda k: np.diag(k)), non_symmetric_gains())


def assert_close(actual: np.ndarray, expected: np.ndarray, tol: float) -> None:
    """max |actual − expected| ≤ tol · (1 + max |expected|)."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    assert actual.shape == expected.shape
    err = float(np.max(np.abs(actual - expected)))
    assert err <= tol * (1.0 + float(np.max(np.abs(expected)))), (
        f"{actual} vs {expected} (err {err:.3g})"
    )


# -- the oracle itself -----------------------------------------------------------------------


def test_reference_se2_exponential_is_a_rotation_and_a_chord() -> None:
    # Turning in place by ω t rotates; a pure drive v t translates along the heading.
    assert_close(expm_taylor(hat(np.array([0.7, 0.0, 0.0])) * 2.0)[:2, :2], rotation(1.4), 1e-14)
    assert_close(
        flow(np.array([1.0, 2.0, 0.5]), np.array([0.0, 3.0, 0.0]), 2.0),
        np.array([1.0 + 6.0 * math.cos(0.5), 2.0 + 6.0 * math.sin(0.5), 0.5]),
        1e-14,
    )
    # A quarter circle of radius 1: drive 1 m/s while turning 1 rad/s for π/2 s.
    assert_close(
        flow(np.zeros(3), np.array([1.0, 1.0, 0.0]), math.pi / 2),
        np.array([1.0, 1.0, math.pi / 2]),
        1e-13,
    )


@property_test
@given(st.lists(st.floats(-3.0, 3.0), min_size=4, max_size=4))
def test_reference_closed_form_expm2_matches_taylor(entries: list[float]) -> None:
    a = np.array(entries).reshape(2, 2)
    assert_close(expm2(a), expm_taylor(a), 1e-11)


def test_reference_expm2_repeated_eigenvalue() -> None:
    # The q → 0 branch: exp([[a, b], [0, a]]) = e^a [[1, b], [0, 1]].
    assert_close(
        expm2(np.array([[-0.5, 2.0], [0.0, -0.5]])),
        math.exp(-0.5) * np.array([[1.0, 2.0], [0.0, 1.0]]),
        1e-14,
    )


# -- h, h⁻¹, J_h -----------------------------------------------------------------------------


def test_paper_start_features() -> None:
    # Target (6, 3) m seen from the origin facing +x with λ = 1 m (§5).
    assert_close(evs.feature_map((6.0, 3.0), 1.0), np.array([0.5, math.sqrt(45.0)]), 1e-15)


@property_test
@given(body_points, focal_lengths)
def test_feature_map_is_bearing_and_range(p: np.ndarray, lam: float) -> None:
    out = evs.feature_map(p, lam)
    assert isinstance(out, np.ndarray) and out.shape == (2,) and out.dtype == np.float64
    assert_close(out, h(p, lam), 1e-14)


@property_test
@given(body_points, focal_lengths)
def test_feature_map_inverse_inverts_h(p: np.ndarray, lam: float) -> None:
    assert_close(evs.feature_map_inverse(h(p, lam), lam), p, 1e-12)


@property_test
@given(st.floats(-50.0, 50.0), st.floats(1e-3, 100.0), focal_lengths)
def test_feature_map_inverse_is_a_right_inverse_in_front_of_the_camera(
    gamma: float, delta: float, lam: float
) -> None:
    s = np.array([gamma, delta])
    p = evs.feature_map_inverse(s, lam)
    assert p[0] > 0.0
    assert_close(h(p, lam), s, 1e-12)


@property_test
@given(body_points, focal_lengths)
def test_feature_jacobian_is_the_derivative_of_h(p: np.ndarray, lam: float) -> None:
    analytic = evs.feature_jacobian(h(p, lam), lam)
    assert analytic.shape == (2, 2)
    assert_close(analytic, fd_jacobian(lambda q: h(q, lam), p), 1e-8)


# -- ℓ, J_ℓ ----------------------------------------------------------------------------------


@property_test
@given(poses, any_points)
def test_landmark_map_is_the_target_in_the_body_frame(pose: np.ndarray, target: np.ndarray) -> None:
    out = evs.landmark_map(pose, target)
    assert out.shape == (2,)
    assert_close(out, ell(pose, target), 1e-13)
    # ... and it is the inverse of placing a body-frame point in the world.
    assert_close(evs.landmark_map(pose, place_target(pose, target)), target, 1e-12)


@property_test
@given(poses, any_points, twists)
def test_landmark_jacobian_is_the_derivative_along_g_exp_t_xi(
    pose: np.ndarray, target: np.ndarray, xi: np.ndarray
) -> None:
    # ṗ_b = J_ℓ ξ for the body twist ξ = (ω, v_x, v_y) = g⁻¹ġ (eq. 9, sign as derived in eq. 6).
    j_l = evs.landmark_jacobian(ell(pose, target))
    assert j_l.shape == (2, 3)
    numeric = central_difference(lambda t: ell(flow(pose, xi, t), target))
    assert_close(j_l @ xi, numeric, 1e-8)


def test_landmark_jacobian_sign_differs_from_the_print() -> None:
    # The paper's eq. 9 prints the rotation column as (−y, x); turning left (ω > 0) must move a
    # point straight ahead to the right in the body frame, i.e. ẏ < 0: the column is (y, −x).
    p = np.array([2.0, 0.0])
    numeric = central_difference(lambda t: ell(flow(np.zeros(3), np.array([1.0, 0.0, 0.0]), t), p))
    assert numeric[1] < -1.0
    assert_close(evs.landmark_jacobian(p)[:, 0], numeric, 1e-9)


# -- J = J_h J_ℓ M and J⁻¹ ---------------------------------------------------------------------


@property_test
@given(poses, body_points, focal_lengths, inputs)
def test_interaction_matrix_maps_inputs_to_feature_rates(
    pose: np.ndarray, p: np.ndarray, lam: float, u: np.ndarray
) -> None:
    # ṡ = J u: differentiate s(t) = h(ℓ(g exp(t M u))) along the unicycle flow.
    target = place_target(pose, p)
    s = features(pose, target, lam)
    j = evs.interaction_matrix(s, lam)
    assert j.shape == (2, 2)
    numeric = central_difference(
        lambda t: features(flow(pose, M @ u, t), target, lam), flow_step(p, M @ u)
    )
    assert_close(j @ u, numeric, 1e-8)
    assert_close(j, fd_interaction_matrix(pose, target, lam), 1e-8)


@property_test
@given(body_points, focal_lengths)
def test_interaction_matrix_is_the_composition_of_the_maps(p: np.ndarray, lam: float) -> None:
    s = h(p, lam)
    composed = evs.feature_jacobian(s, lam) @ evs.landmark_jacobian(p) @ M
    assert_close(evs.interaction_matrix(s, lam), composed, 1e-12)


@property_test
@given(st.floats(-50.0, 50.0), st.floats(1e-2, 100.0), focal_lengths)
def test_interaction_matrix_inverse_is_the_inverse(gamma: float, delta: float, lam: float) -> None:
    s = np.array([gamma, delta])
    j, j_inv = evs.interaction_matrix(s, lam), evs.interaction_matrix_inverse(s, lam)
    cond = np.linalg.norm(j) * np.linalg.norm(j_inv)
    assert np.max(np.abs(j @ j_inv - np.eye(2))) <= 1e-14 * cond
    assert np.max(np.abs(j_inv @ j - np.eye(2))) <= 1e-14 * cond
    # det J = −η = −√(γ² + λ²): J is invertible wherever δ > 0.
    assert math.isclose(np.linalg.det(j), -math.hypot(gamma, lam), rel_tol=1e-9)


def test_printed_inverse_is_not_an_inverse() -> None:
    # The paper prints J⁻¹ = [[0, −η/λ], [λ²/η, ηγ/δ]]; at a generic point J · that ≠ I,
    # while evs's inverse is one (previous test).
    gamma, delta, lam = 0.5, 3.0, 1.0
    eta = math.hypot(gamma, lam)
    printed = np.array([[0.0, -eta / lam], [lam**2 / eta, eta * gamma / delta]])
    j = evs.interaction_matrix((gamma, delta), lam)
    assert np.max(np.abs(j @ printed - np.eye(2))) > 0.1


# -- the control law ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "gain_strategy",
    [diagonal_gains.map(lambda k: np.diag(k)), non_symmetric_gains()],
    ids=["diagonal", "non-symmetric"],
)
def test_controller_imposes_sdot_equals_minus_k_error(
    gain_strategy: st.SearchStrategy[np.ndarray],
) -> None:
    @property_test
    @given(poses, body_points, focal_lengths, gain_strategy, desired)
    def check(
        pose: np.ndarray, p: np.ndarray, lam: float, k: np.ndarray, s_star: np.ndarray
    ) -> None:
        target = place_target(pose, p)
        s = features(pose, target, lam)
        u = evs.Controller(focal_length=lam, gain=k, desired=s_star).step(s)
        assert u.shape == (2,)
        expected = -k @ (s - s_star)
        # Exactly through J (eq. 16) ...
        j = evs.interaction_matrix(s, lam)
        assert_close(j @ u, expected, 1e-12 * np.linalg.cond(j))
        # ... and through the forward model: the features really move at −K s̃ under u.
        numeric = central_difference(
            lambda t: features(flow(pose, M @ u, t), target, lam), flow_step(p, M @ u)
        )
        assert_close(numeric, expected, 1e-7)

    check()


def test_controller_takes_a_pair_as_diagonal_gain() -> None:
    s = np.array([0.4, 5.0])
    a = evs.Controller(focal_length=1.5, gain=(2.0, 0.5), desired=(0.1, 2.0)).step(s)
    b = evs.Controller(focal_length=1.5, gain=[[2.0, 0.0], [0.0, 0.5]], desired=(0.1, 2.0)).step(s)
    assert np.array_equal(a, b)
    assert np.array_equal(evs.Controller(desired=(0.1, 2.0)).step((0.1, 2.0)), np.zeros(2))


def test_controller_defaults_are_the_paper() -> None:
    c = evs.Controller()
    assert c.focal_length == 1.0
    assert np.array_equal(c.gain, np.eye(2))
    assert np.array_equal(c.desired, np.array([0.0, 2.0]))
