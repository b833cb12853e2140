"""The maps of the paper as functions of numpy arrays, and `evs.Controller`."""

from __future__ import annotations

from typing import Any

import numpy as np

from . import _core
from ._validate import as_float, as_gain, as_vector
from .errors import InvalidParameterError
from .realism import Barrier


def _vec(name: str, v: Any, n: int) -> np.ndarray:
    return np.array(as_vector(name, v, n))


def feature_map(p: Any, focal_length: float) -> np.ndarray:
    """h(p) = (lambda y / x, sqrt(x^2 + y^2)) for a body-frame point p = (x, y), x > 0 (eq. 4)."""
    return _core.feature_map(_vec("p", p, 2), as_float("focal_length", focal_length))


def feature_map_inverse(s: Any, focal_length: float) -> np.ndarray:
    """h^-1(s) = (delta lambda / eta, delta gamma / eta), eta = sqrt(gamma^2 + lambda^2)
    (eq. 12)."""
    return _core.feature_map_inverse(_vec("s", s, 2), as_float("focal_length", focal_length))


def feature_jacobian(s: Any, focal_length: float) -> np.ndarray:
    """J_h = dh/dp at the point seen at s, (2, 2) (eq. 11, corrected)."""
    return _core.feature_jacobian(_vec("s", s, 2), as_float("focal_length", focal_length))


def landmark_map(pose: Any, target: Any) -> np.ndarray:
    """l(g) = g^-1 p_w: the world target in the body frame of pose (x, y, theta) (eq. 7)."""
    return _core.landmark_map(_vec("pose", pose, 3), _vec("target", target, 2))


def landmark_jacobian(p: Any) -> np.ndarray:
    """J_l on SE(2), (2, 3), acting on the body twist (omega, v_x, v_y) (eq. 9, corrected)."""
    return _core.landmark_jacobian(_vec("p", p, 2))


def interaction_matrix(s: Any, focal_length: float) -> np.ndarray:
    """J = J_h J_l M of the camera + sonar unicycle at features s = (gamma, delta), (2, 2)
    (eq. 14)."""
    return _core.interaction_matrix(_vec("s", s, 2), as_float("focal_length", focal_length))


def ibvs_interaction_matrix(s: Any, focal_length: float) -> np.ndarray:
    """L of the vision-only baseline at s_b = (gamma, Z), Z > 0: d(s_b)/dt = L u
    (docs/realism.md)."""
    return _core.ibvs_interaction_matrix(_vec("s", s, 2), as_float("focal_length", focal_length))


def interaction_matrix_inverse(s: Any, focal_length: float) -> np.ndarray:
    """J^-1 in closed form (corrected eq. 14):
    [[0, -eta/lambda], [-lambda/eta^2, -gamma/(delta lambda)]]."""
    return _core.interaction_matrix_inverse(_vec("s", s, 2), as_float("focal_length", focal_length))


class Controller:
    """The proportional law u = J(s)^-1 K (s* - s) (eq. 15), validated on construction.

    ``gain`` is a pair (diagonal K) or a 2x2 positive-definite matrix; ``desired`` is s*.
    ``law="barrier"`` applies the safe law of docs/safe_law.md instead,
    u = J(s)^-1 ṡ*, ṡ* = -Dψ(s)^-1 K (ψ(s) - ψ(s*)), for the safe set of ``barrier`` (an
    `evs.Barrier`; its None fields mean no bearing bound and a minimum range of 0).
    """

    def __init__(
        self,
        focal_length: float = 1.0,
        gain: Any = (1.0, 1.0),
        desired: Any = (0.0, 2.0),
        *,
        law: str = "evs",
        barrier: Any = None,
    ) -> None:
        self.focal_length = as_float("focal_length", focal_length)
        self.gain = np.array(as_gain(gain))
        self.desired = _vec("desired", desired, 2)
        if law not in ("evs", "barrier"):
            raise InvalidParameterError(
                f"invalid law = {law!r}: must be 'evs' or 'barrier' (the baseline needs a Scenario)"
            )
        if barrier is not None and not isinstance(barrier, Barrier):
            raise InvalidParameterError(
                f"invalid barrier = {barrier!r}: must be an evs.Barrier or None"
            )
        self.law = law
        self.barrier = barrier
        extra: dict[str, Any] = {}
        if law == "barrier":
            fov, min_range = (barrier or Barrier()).resolve(None, 0.0)
            extra = dict(law="barrier", barrier_fov=fov, barrier_min_range=min_range)
        self._core = _core.Controller(self.focal_length, self.gain, self.desired, **extra)

    def step(self, s: Any) -> np.ndarray:
        """The control (u1 forward speed, u2 turn rate) for measured features s = (gamma, delta)."""
        return self._core.step(_vec("s", s, 2))

    def __repr__(self) -> str:
        law = "" if self.law == "evs" else f", law={self.law!r}, barrier={self.barrier!r}"
        return (
            f"Controller(focal_length={self.focal_length}, gain={self.gain.tolist()}, "
            f"desired={self.desired.tolist()}{law})"
        )
