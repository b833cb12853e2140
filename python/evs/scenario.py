"""Configuration of one closed loop: `evs.Scenario`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import _core
from ._validate import as_float, as_gain, as_vector

Gain = tuple[tuple[float, float], tuple[float, float]]


@dataclass(frozen=True)
class Scenario:
    """One extended-visual-servoing closed loop (paper §4–5), validated on construction.

    Parameters
    ----------
    target : (x, y) of the target in the world frame, m.
    initial_pose : (x, y, theta) of the robot in the world frame, m, m, rad.
    focal_length : lambda, in the unit of the bearing gamma (the paper scales it to 1 m).
    desired : s* = (gamma*, delta*): bearing and range to servo to; delta* > min_range.
    gain : K, a pair (diagonal) or a 2x2 matrix, positive definite (x^T K x > 0).
    dt : RK4 step and recording interval, s.
    duration : simulated time, s; rounded to a whole number of steps, at least one.
    tolerance : convergence threshold on ||s - s*||_2.
    min_range : the run stops as a collision when the range falls to this, m.

    Defaults are the paper's Section 5 example (see `Scenario.paper`).
    """

    target: tuple[float, float] = (6.0, 3.0)
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    focal_length: float = 1.0
    desired: tuple[float, float] = (0.0, 2.0)
    gain: Any = (1.0, 1.0)
    dt: float = 0.01
    duration: float = 20.0
    tolerance: float = 1e-3
    min_range: float = 0.0
    _core_scenario: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "target", as_vector("target", self.target, 2))
        set_(self, "initial_pose", as_vector("initial_pose", self.initial_pose, 3))
        set_(self, "desired", as_vector("desired", self.desired, 2))
        set_(self, "gain", as_gain(self.gain))
        for name in ("focal_length", "dt", "duration", "tolerance", "min_range"):
            set_(self, name, as_float(name, getattr(self, name)))
        set_(self, "_core_scenario", self._build_core())

    def _build_core(self) -> _core.Scenario:
        return _core.Scenario(
            np.array(self.target),
            np.array(self.initial_pose),
            self.focal_length,
            np.array(self.desired),
            self.gain_matrix,
            self.dt,
            self.duration,
            self.tolerance,
            self.min_range,
        )

    def __getstate__(self) -> dict[str, Any]:
        # The core object is rebuilt on unpickling (Dask ships scenarios to workers).
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}

    def __setstate__(self, state: dict[str, Any]) -> None:
        for k, v in state.items():
            object.__setattr__(self, k, v)
        object.__setattr__(self, "_core_scenario", self._build_core())

    @classmethod
    def paper(cls) -> "Scenario":
        """The paper's Section 5 example: target (6, 3) m, robot at the origin facing +x,
        lambda = 1 m, s* = (0, 2 m).

        The paper states neither gain nor duration. We use K = I (both features decay with a
        1 s time constant) and 20 s (20 time constants: the error is e^-20 of the start).
        """
        return cls()

    @property
    def gain_matrix(self) -> np.ndarray:
        """K as a (2, 2) array."""
        return np.array(self.gain, dtype=np.float64)

    @property
    def steps(self) -> int:
        """Number of RK4 steps, round(duration / dt)."""
        return int(self._core_scenario.steps)

    def replace(self, **changes: Any) -> "Scenario":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        d = self.__getstate__()
        d["gain"] = [list(r) for r in self.gain]
        for k in ("target", "initial_pose", "desired"):
            d[k] = list(d[k])
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Scenario":
        from .errors import InvalidParameterError

        known = {f.name for f in dataclasses.fields(cls) if f.init}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InvalidParameterError(f"unknown scenario key(s) {unknown}; known keys: {sorted(known)}")
        return cls(**d)
