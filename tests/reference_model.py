"""An independent numpy model of the paper's FORWARD maps, used as the oracle of the tests.

Only the forward model is written out here: the feature map h(p) = [λy/x, √(x²+y²)] (eq. 4),
the landmark map ℓ(g) = R(θ)ᵀ(p_w − d) (eq. 7) and the rolling-penny flow g(t) = g·exp(t M u).
Every derivative the tests need (J_h, J_ℓ, J, the closed-loop rate) is obtained from these by
central finite differences, never from the closed forms the core implements.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

# -- forward maps -------------------------------------------------------------------------


def h(p: np.ndarray, focal_length: float) -> np.ndarray:
    """Feature map: bearing γ = λ y / x and range δ = √(x² + y²) of a body-frame point."""
    x, y = p
    return np.array([focal_length * y / x, math.hypot(x, y)])


def rotation(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def ell(pose: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Landmark map: the world target seen from pose (x, y, θ), in the body frame."""
    pose = np.asarray(pose, dtype=float)
    return rotation(pose[2]).T @ (np.asarray(target, dtype=float) - pose[:2])


def features(pose: np.ndarray, target: np.ndarray, focal_length: float) -> np.ndarray:
    """s = h(ℓ(g))."""
    return h(ell(pose, target), focal_length)


def place_target(pose: np.ndarray, p_body: np.ndarray) -> np.ndarray:
    """The world point that pose sees at body-frame position p_body (the inverse of ℓ in p_w)."""
    pose = np.asarray(pose, dtype=float)
    return pose[:2] + rotation(pose[2]) @ np.asarray(p_body, dtype=float)


# -- SE(2) and the unicycle flow -------------------------------------------------------------


def se2(pose: np.ndarray) -> np.ndarray:
    """g as a homogeneous 3×3 matrix."""
    g = np.eye(3)
    g[:2, :2] = rotation(pose[2])
    g[:2, 2] = pose[:2]
    return g


def pose_of(g: np.ndarray) -> np.ndarray:
    return np.array([g[0, 2], g[1, 2], math.atan2(g[1, 0], g[0, 0])])


def hat(xi: np.ndarray) -> np.ndarray:
    """ξ = (ω, v_x, v_y) as the se(2) matrix g⁻¹ġ of the paper's §3.1."""
    w, vx, vy = xi
    return np.array([[0.0, -w, vx], [w, 0.0, vy], [0.0, 0.0, 0.0]])


def expm_taylor(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (generic, no closed form)."""
    norm = float(np.abs(a).sum(axis=1).max())
    squarings = max(0, math.ceil(math.log2(norm)) + 1) if norm > 0.5 else 0
    b = a / 2.0**squarings
    term = np.eye(len(a))
    total = term.copy()
    for k in range(1, 30):
        term = term @ b / k
        total = total + term
    for _ in range(squarings):
        total = total @ total
    return total


def flow(pose: np.ndarray, xi: np.ndarray, t: float) -> np.ndarray:
    """g · exp(t ξ): the pose after moving for t with constant body twist ξ."""
    return pose_of(se2(pose) @ expm_taylor(hat(np.asarray(xi, dtype=float) * t)))


#: The rolling penny's actuation M: u = (u1 forward speed, u2 turn rate) -> ξ = (u2, u1, 0).
M = np.array([[0.0, 1.0], [1.0, 0.0], [0.0, 0.0]])


def unicycle_rate(pose: np.ndarray, u: np.ndarray) -> np.ndarray:
    """ġ in world coordinates: (u1 cos θ, u1 sin θ, u2)."""
    return np.array([u[0] * math.cos(pose[2]), u[0] * math.sin(pose[2]), u[1]])


# -- finite differences ------------------------------------------------------------------------


def central_difference(f: Callable[[float], np.ndarray], step: float = 1e-4) -> np.ndarray:
    """d/dt f(t) at t = 0, fourth-order accurate (five-point stencil)."""
    return (8.0 * (f(step) - f(-step)) - (f(2 * step) - f(-2 * step))) / (12.0 * step)


def flow_step(p_body: np.ndarray, xi: np.ndarray, relative: float = 1e-3) -> float:
    """A finite-difference step in time for s along g·exp(tξ): over it the body-frame point p
    moves by `relative` times its distance x to the image-plane singularity x = 0."""
    speed = abs(xi[0]) * float(np.hypot(*p_body)) + float(np.hypot(xi[1], xi[2]))
    return min(1e-3, relative * float(p_body[0]) / speed) if speed > 0 else 1e-3


def fd_jacobian(
    f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, step: float = 1e-4
) -> np.ndarray:
    """∂f/∂x by central differences, one column per coordinate (step scaled to |x_k|)."""
    x = np.asarray(x, dtype=float)
    cols = []
    for k in range(len(x)):
        e = np.zeros_like(x)
        e[k] = 1.0 + abs(x[k])
        cols.append(central_difference(lambda t, e=e: f(x + e * t), step) / e[k])
    return np.column_stack(cols)


def fd_interaction_matrix(pose: np.ndarray, target: np.ndarray, focal_length: float) -> np.ndarray:
    """J by finite differences: column k is d/dt s(g · exp(t M e_k))."""
    p = ell(pose, target)
    cols = [
        central_difference(
            lambda t, e=e: features(flow(pose, M @ e, t), target, focal_length), flow_step(p, M @ e)
        )
        for e in np.eye(2)
    ]
    return np.column_stack(cols)


# -- closed forms of the exact solution ---------------------------------------------------------


def expm2(a: np.ndarray) -> np.ndarray:
    """exp(A) of a real 2×2 matrix in closed form: e^m [cosh(q) I + sinh(q)/q (A − m I)],
    m = tr A / 2, q = √(m² − det A) (complex when the eigenvalues are)."""
    a = np.asarray(a, dtype=float)
    m = 0.5 * np.trace(a)
    q = np.sqrt(complex(m * m - np.linalg.det(a)))
    sinhc = np.sinh(q) / q if abs(q) > 1e-8 else 1.0 + q * q / 6.0
    out = math.exp(m) * (np.cosh(q) * np.eye(2) + sinhc * (a - m * np.eye(2)))
    return np.real(out)
