"""General stacks (issue 5): any robot, landmarks and sensors, servoed by ``u = J⁽⁻¹⁾ ṡ*``.

`Robot` (the actuation map M), the sensors `Bearing`, `Range`, `ImagePoint`, `Stack` (robot +
landmarks + sensors: ``s = h(ℓ(g))`` and ``J = J_h J_ℓ M``), `StackScenario` (one closed loop)
and `StackTrajectory` (what `evs.simulate` returns for one). Frozen dataclasses validated on
construction; the mathematics and the closed loop run in the Rust core (``evs_core::stack``).
Conventions (twist ``(ω, v)``, pose vectors, mounts, inversion): docs/stacks.md.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, cast

import numpy as np

from . import _core
from ._schema import Layout, renamed
from ._validate import as_float, as_vector, check_keys
from .errors import InvalidParameterError, OutOfDomainError, ShapeError
from .laws import AdaptiveGain
from .realism import (
    Actuator,
    Barrier,
    Baseline,
    Calibration,
    TargetMotion,
    Timing,
    measurement_from_dict,
)

if TYPE_CHECKING:
    import os
    from pathlib import Path

    import pandas
    from matplotlib.axes import Axes

SPACES = ("planar", "spatial")
#: Inversion policies of the law (docs/stacks.md): auto, exact (LU), pinv (SVD), dls (damped).
INVERSIONS = ("auto", "exact", "pinv", "dls")
STATUSES: tuple[str, ...] = tuple(_core.STATUS_NAMES)

_POINT_DIM = {"planar": 2, "spatial": 3}
_TWIST_DIM = {"planar": 3, "spatial": 6}

#: The named robots' input names; their space and actuation matrix M (twist (ω, v) ← u) are
#: the core's (`_core.robot_actuation`).
_INPUT_NAMES: dict[str, tuple[str, ...]] = {
    "unicycle": ("v", "ω"),
    "omnidirectional": ("ω", "v_x", "v_y"),
    "free_flyer": ("ω_x", "ω_y", "ω_z", "v_x", "v_y", "v_z"),
}
ROBOTS = (*_INPUT_NAMES, "custom")


def _space(value: Any, name: str = "space") -> str:
    if value not in SPACES:
        raise InvalidParameterError(
            f"invalid {name} = {value!r}: must be 'planar' (SE(2)) or 'spatial' (SE(3))"
        )
    return str(value)


def _matrix(name: str, value: Any) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(
            f"invalid {name} = {value!r}: must be a matrix of real numbers"
        ) from exc
    return arr


def _nested(arr: np.ndarray) -> Any:
    """An array as nested tuples of floats (hashable, comparable, picklable)."""
    if arr.ndim == 0:
        return float(arr)
    return tuple(_nested(a) for a in arr)


def _lists(v: Any) -> Any:
    return [_lists(x) for x in v] if isinstance(v, (tuple, list)) else v


# -- the robot --


@dataclass(frozen=True)
class Robot:
    """The actuation map M: body twist ξ = (ω, v) = M u (paper §3.4).

    ``name``: "unicycle" (planar, u = (v, ω), M = [[0, 1], [1, 0], [0, 0]], the paper's §4),
    "omnidirectional" (planar, M = I₃, u = ξ), "free_flyer" (spatial, M = I₆, u = ξ) or
    "custom" (``actuation`` a constant twist_dim × m matrix of full column rank, 1 ≤ m ≤
    twist_dim, in ``space``). Build them with `Robot.unicycle()`, ..., `Robot.custom(M, space)`.
    """

    name: str = "unicycle"
    actuation: Any = None
    space: str | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if self.name not in ROBOTS:
            raise InvalidParameterError(
                f"invalid robot = {self.name!r}: must be one of {list(ROBOTS)}"
            )
        if self.name != "custom":
            own = _core.robot_actuation(self.name)[0]
            if self.actuation is not None:
                raise InvalidParameterError(
                    f"invalid actuation for the {self.name} robot: only a 'custom' robot takes "
                    "an actuation matrix"
                )
            if self.space is not None and _space(self.space) != own:
                raise InvalidParameterError(
                    f"invalid space = {self.space!r}: the {self.name} robot is {own}"
                )
            set_(self, "space", own)
            return
        space = _space("planar" if self.space is None else self.space)
        set_(self, "space", space)
        if self.actuation is None:
            raise InvalidParameterError(
                "a 'custom' robot needs its actuation matrix M (twist_dim x m)"
            )
        m = _matrix("actuation", self.actuation)
        if m.ndim == 1:
            m = m.reshape(-1, 1)  # a single input: one column
        n = _TWIST_DIM[space]
        if m.ndim != 2:
            raise ShapeError(
                f"actuation has shape {m.shape}, expected ({n}, m) with 1 <= m <= {n} "
                f"for a {space} robot"
            )
        # Shape, finiteness and full column rank (scale-invariant): the core's checks.
        _core.check_actuation(space, np.ascontiguousarray(m))
        set_(self, "actuation", _nested(m))

    @classmethod
    def unicycle(cls) -> Robot:
        """The paper's robot: u = (forward speed v, turn rate ω)."""
        return cls("unicycle")

    @classmethod
    def omnidirectional(cls) -> Robot:
        """A planar robot commanded by its body twist u = (ω, v_x, v_y)."""
        return cls("omnidirectional")

    @classmethod
    def free_flyer(cls) -> Robot:
        """A rigid body in SE(3) commanded by its body twist u = (ω, v)."""
        return cls("free_flyer")

    @classmethod
    def custom(cls, actuation: Any, space: str = "planar") -> Robot:
        """Any constant M (twist_dim × m, full column rank) in ``space``."""
        return cls("custom", actuation, space)

    @property
    def matrix(self) -> np.ndarray:
        """M, (twist_dim, m)."""
        if self.name != "custom":
            return np.array(_core.robot_actuation(self.name)[1])
        return np.array(self.actuation, dtype=np.float64)

    @property
    def inputs(self) -> int:
        return int(self.matrix.shape[1])

    @property
    def input_names(self) -> tuple[str, ...]:
        if self.name == "custom":
            return tuple(f"u_{i + 1}" for i in range(self.inputs))
        return _INPUT_NAMES[self.name]

    def to_dict(self) -> dict[str, Any]:
        if self.name != "custom":
            return {"robot": self.name}
        return {"robot": "custom", "actuation": _lists(self.actuation), "space": self.space}


# -- the sensors --


class _Sensor:
    """What the sensors share: the landmark they look at, a mount, dict conversion."""

    # Declared by the sensors that have them (`hasattr` decides).
    focal_length: float
    fov: float | None

    model: ClassVar[str]
    n_features: ClassVar[int]
    spaces: ClassVar[tuple[str, ...]]
    landmark: int
    mount: Any

    measurement: Any
    calibration: Any

    def _validate(self) -> None:
        set_ = object.__setattr__
        set_(
            self,
            "measurement",
            measurement_from_dict(self.measurement, f"{self.model}.measurement"),
        )
        if self.calibration is not None and not isinstance(self.calibration, Calibration):
            set_(self, "calibration", Calibration.from_dict(self.calibration))
        lm = self.landmark
        if isinstance(lm, (bool, np.bool_)) or not isinstance(lm, (int, np.integer)) or lm < 0:
            raise InvalidParameterError(
                f"invalid {self.model}.landmark = {lm!r}: must be an integer >= 0 (an index "
                "into the landmarks)"
            )
        set_(self, "landmark", int(lm))
        if self.mount is not None:
            try:
                m = np.asarray(self.mount, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise InvalidParameterError(
                    f"invalid {self.model}.mount = {self.mount!r}: must be a pose vector"
                ) from exc
            if m.shape not in ((3,), (6,)):
                raise ShapeError(
                    f"{self.model}.mount has shape {m.shape}, expected (3,) [x, y, θ] or (6,) "
                    "[x, y, z, rx, ry, rz]"
                )
            set_(self, "mount", tuple(float(v) for v in m))
        # Conversions only: the domains (focal length > 0, a field of view in (0, π), the
        # landmark index, the robot's space) are the core's, checked when the `Stack` is built,
        # whose message names the sensor (``sensors[2].focal_length``).
        if hasattr(self, "focal_length"):
            set_(self, "focal_length", as_float(f"{self.model}.focal_length", self.focal_length))
        if getattr(self, "fov", None) is not None:
            set_(self, "fov", as_float(f"{self.model}.fov", self.fov))

    def to_dict(self) -> dict[str, Any]:
        """``{"model": ..., "landmark": ..., ...}``; None fields left out (TOML has no null);
        a measurement as ``{"kind": ..., **fields}``, a calibration as its set fields."""
        d: dict[str, Any] = {"model": self.model}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if v is None:
                continue
            if f.name == "measurement":
                v = {"kind": v.key, **_no_none(v.to_dict())}
            elif f.name == "calibration":
                v = _no_none(v.to_dict())
            d[f.name] = list(v) if isinstance(v, tuple) else v
        return d

    def geometry_dict(self) -> dict[str, Any]:
        """`to_dict` without the realism (what ``_core.Stack`` takes)."""
        d = self.to_dict()
        d.pop("measurement", None)
        d.pop("calibration", None)
        return d

    def realism_dict(self) -> dict[str, Any] | None:
        """The measurement and calibration for ``_core.StackRealism``; None if neither."""
        if self.measurement is None and self.calibration is None:
            return None
        return {
            "measurement": None if self.measurement is None else self.measurement.stack_dict(),
            "calibration": None if self.calibration is None else self.calibration.stack_dict(),
        }

    def feature_names(self) -> list[str]:
        raise NotImplementedError


@dataclass(frozen=True)
class Bearing(_Sensor):
    """A planar camera's bearing γ = λ y_s / x_s (paper eq. 1) to one landmark; 1 feature.
    In view iff x_s > 0 and, with ``fov`` (full angle, rad), |atan2(y_s, x_s)| ≤ fov/2.
    ``mount``: the sensor's pose [x, y, θ] in the body frame (None: the body frame).
    ``measurement``: an `evs.Camera` (pixels, noise, fov) for the real loop; ``calibration``:
    an `evs.Calibration` (focal_mm, principal_point, mount, depth) the controller believes."""

    landmark: int = 0
    focal_length: float = 1.0
    mount: Any = None
    fov: float | None = None
    measurement: Any = None
    calibration: Any = None
    model: ClassVar[str] = "bearing"
    n_features: ClassVar[int] = 1
    spaces: ClassVar[tuple[str, ...]] = ("planar",)

    def __post_init__(self) -> None:
        self._validate()

    def feature_names(self) -> list[str]:
        return [f"γ[{self.landmark}]"]


@dataclass(frozen=True)
class Range(_Sensor):
    """The range δ = ‖p_s‖ (paper eq. 3) to one landmark, planar or spatial; 1 feature.
    ``mount``: the sensor's pose in the body frame (None: the body frame). ``measurement``: an
    `evs.Sonar` or an `evs.RangeSensor` for the real loop; ``calibration``: an
    `evs.Calibration` (speed_of_sound, ring_radius, mount)."""

    landmark: int = 0
    mount: Any = None
    measurement: Any = None
    calibration: Any = None
    model: ClassVar[str] = "range"
    n_features: ClassVar[int] = 1
    spaces: ClassVar[tuple[str, ...]] = ("planar", "spatial")

    def __post_init__(self) -> None:
        self._validate()

    def feature_names(self) -> list[str]:
        return [f"δ[{self.landmark}]"]


@dataclass(frozen=True)
class ImagePoint(_Sensor):
    """A spatial pinhole camera's image point (λ X/Z, λ Y/Z) of one landmark; 2 features.
    In view iff Z > 0 and, with ``fov``, |atan(X/Z)| and |atan(Y/Z)| ≤ fov/2. ``mount``: the
    camera's pose [x, y, z, rx, ry, rz] in the body frame; None: the optical mount (camera z =
    body x, camera x = −body y, camera y = −body z: REP-103). ``measurement``: an `evs.Camera`
    (its ``fov`` may be a pair, one per image axis); ``calibration``: an `evs.Calibration`."""

    landmark: int = 0
    focal_length: float = 1.0
    mount: Any = None
    fov: float | None = None
    measurement: Any = None
    calibration: Any = None
    model: ClassVar[str] = "image_point"
    n_features: ClassVar[int] = 2
    spaces: ClassVar[tuple[str, ...]] = ("spatial",)

    def __post_init__(self) -> None:
        self._validate()

    def feature_names(self) -> list[str]:
        return [f"x[{self.landmark}]", f"y[{self.landmark}]"]


SENSORS: dict[str, type[_Sensor]] = {c.model: c for c in (Bearing, Range, ImagePoint)}
Sensor = Bearing | Range | ImagePoint


def sensor_from_dict(d: Any, where: str = "sensor") -> _Sensor:
    """A sensor from ``{"model": "bearing" | "range" | "image_point", **fields}``; errors name
    the key."""
    if isinstance(d, _Sensor):
        return d
    if not isinstance(d, dict):
        raise InvalidParameterError(
            f"invalid {where} = {d!r}: must be a table (dict) with a model and its fields"
        )
    d = dict(d)
    model = d.pop("model", None)
    if model not in SENSORS:
        raise InvalidParameterError(
            f"invalid {where}.model = {model!r}: must be one of {list(SENSORS)}"
        )
    cls = SENSORS[model]
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    check_keys(where, d, ["model", *names], f" for a {model} sensor")
    try:
        return cls(**d)
    except InvalidParameterError as exc:
        raise InvalidParameterError(f"{where}: {exc}") from None


# -- the stack --


@dataclass(frozen=True)
class Stack:
    """A robot, its landmarks (world frame, (L, 2) planar or (L, 3) spatial) and its sensors,
    each on one landmark: ``s = h(ℓ(g))`` stacks the sensors' features in order (k of them),
    ``J = J_h J_ℓ M`` is k × m (m inputs)."""

    robot: Robot
    landmarks: Any
    sensors: Any
    _core_stack: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        robot = self.robot
        if isinstance(robot, str):
            robot = Robot(robot)
        if not isinstance(robot, Robot):
            raise InvalidParameterError(
                f"invalid robot = {robot!r}: must be an evs.Robot (Robot.unicycle(), ...)"
            )
        set_(self, "robot", robot)
        space = robot.space
        assert space is not None
        pd = _POINT_DIM[space]
        lm = _matrix("landmarks", self.landmarks)
        if lm.ndim == 1 and lm.shape == (pd,):
            lm = lm.reshape(1, pd)  # one landmark
        if lm.ndim != 2 or lm.shape[1] != pd or lm.shape[0] == 0:
            raise ShapeError(
                f"landmarks has shape {lm.shape}, expected (L, {pd}) with L >= 1 for a {space} "
                "robot"
            )
        bad = ~np.isfinite(lm).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise InvalidParameterError(
                f"invalid landmarks[{i}] = {lm[i].tolist()}: must be finite"
            )
        set_(self, "landmarks", _nested(lm))
        sensors = self.sensors
        if isinstance(sensors, (_Sensor, dict)):
            sensors = [sensors]
        if not isinstance(sensors, (list, tuple)) or not sensors:
            raise InvalidParameterError(
                f"invalid sensors = {sensors!r}: must be a non-empty list of evs.Bearing, "
                "evs.Range, evs.ImagePoint"
            )
        sensors = tuple(sensor_from_dict(s, f"sensors[{i}]") for i, s in enumerate(sensors))
        set_(self, "sensors", sensors)
        set_(self, "_core_stack", self._build_core())

    def _build_core(self) -> Any:
        r = self.robot
        m = None if r.name != "custom" else np.ascontiguousarray(r.matrix)
        assert r.space is not None  # set by Robot.__post_init__
        return _core.Stack(
            r.name,
            m,
            r.space,
            np.array(self.landmarks, dtype=np.float64),
            [s.geometry_dict() for s in self.sensors],
        )

    def __getstate__(self) -> dict[str, Any]:
        return {"robot": self.robot, "landmarks": self.landmarks, "sensors": self.sensors}

    def __setstate__(self, state: dict[str, Any]) -> None:
        for k, v in state.items():
            object.__setattr__(self, k, v)
        object.__setattr__(self, "_core_stack", self._build_core())

    @property
    def space(self) -> str:
        assert self.robot.space is not None
        return self.robot.space

    @property
    def point_dim(self) -> int:
        return _POINT_DIM[self.space]

    @property
    def pose_dim(self) -> int:
        """Length of a pose vector: 3 ([x, y, θ]) or 6 ([x, y, z, rx, ry, rz])."""
        return _TWIST_DIM[self.space]

    @property
    def features(self) -> int:
        """k, the number of features."""
        return int(self._core_stack.features)

    @property
    def inputs(self) -> int:
        """m, the number of inputs."""
        return int(self._core_stack.inputs)

    @property
    def feature_names(self) -> list[str]:
        return [n for s in self.sensors for n in s.feature_names()]

    def _pose(self, pose: Any, name: str = "pose") -> np.ndarray:
        return np.array(as_vector(name, pose, self.pose_dim))

    def measure(self, pose: Any) -> np.ndarray:
        """s = h(ℓ(g)), (k,), at the world pose g; `OutOfDomainError` if a camera does not see
        its landmark."""
        return np.asarray(self._core_stack.measure(self._pose(pose)))

    def interaction_matrix(self, pose: Any) -> np.ndarray:
        """J = J_h J_ℓ M, (k, m), at the world pose g."""
        return np.asarray(self._core_stack.interaction_matrix(self._pose(pose)))

    def jacobians(self, pose: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(J_h (k, point_dim·L), J_ℓ (point_dim·L, twist_dim), M (twist_dim, m)) at the world
        pose g."""
        jh, jl, m = self._core_stack.jacobians(self._pose(pose))
        return jh, jl, m

    def to_dict(self) -> dict[str, Any]:
        return {
            **self.robot.to_dict(),
            "landmarks": _lists(self.landmarks),
            "sensors": [s.to_dict() for s in self.sensors],
        }

    @classmethod
    def from_dict(cls, d: Any, where: str = "stack") -> Stack:
        """From ``{"robot": name, ["actuation": M, "space": ...], "landmarks": [...],
        "sensors": [{...}]}`` (an ``actuation`` without ``robot`` is a custom robot)."""
        if isinstance(d, Stack):
            return d
        if not isinstance(d, dict):
            raise InvalidParameterError(
                f"invalid {where} = {d!r}: must be a table (dict) with robot, landmarks, sensors"
            )
        check_keys(where, d, ["robot", "actuation", "space", "landmarks", "sensors"])
        for key in ("landmarks", "sensors"):
            if key not in d:
                raise InvalidParameterError(f"{where}.{key} is missing")
        name = d.get("robot", "custom" if "actuation" in d else "unicycle")
        robot = Robot(name, d.get("actuation"), d.get("space"))
        sensors = d["sensors"]
        if isinstance(sensors, list):
            sensors = [sensor_from_dict(s, f"{where}.sensors[{i}]") for i, s in enumerate(sensors)]
        return cls(robot, d["landmarks"], sensors)


# -- the closed loop --

_SCALARS = ("dt", "duration", "tolerance", "min_range", "max_condition", "damping")
#: The law's options and their defaults, left out of `StackScenario.to_dict` when unchanged.
_LAW_DEFAULTS: dict[str, Any] = {
    "interaction": "current",
    "law": "evs",
    "barrier": None,
    "barrier_rate": 1.0,
    "condition": "exact",
}


@dataclass(frozen=True)
class StackScenario:
    """One closed loop of a `Stack` (validated on construction by the core).

    Parameters
    ----------
    stack : the robot, landmarks and sensors.
    initial_pose : the robot's world pose at t = 0 (pose_dim values).
    desired, desired_pose : exactly one: s* (k values), or a world pose whose features are s*.
    gain : K, a scalar (K = k I), k diagonal entries, or a k × k matrix; positive definite.
        It may also be an `evs.AdaptiveGain`: K = λ(‖s − s*‖₂) I.
    dt, duration, tolerance, min_range : as `evs.Scenario` (RK4 step, simulated time,
        convergence threshold on ‖s − s*‖₂, the distance to any landmark that is a collision).
    inversion : how u = J⁽⁻¹⁾ ṡ* is solved: "auto" (exact or pseudo-inverse while
        cond(J) ≤ max_condition, damped least squares beyond), "exact" (J square, LU),
        "pinv" (Moore–Penrose), "dls" (damped least squares with μ = damping).
    interaction : where the law evaluates J: "current" (the paper's eq. 15), "desired"
        (J* at ``desired_pose``, which it then needs) or "mean" (½ (J + J*)), as ViSP's
        vpServo CURRENT / DESIRED / MEAN. ``condition`` is then cond of that matrix.
    law : "evs" (the proportional law), "ibvs" (the vision-only baseline, below) or
        "barrier": the proportional law corrected as
        little as possible so that every camera's features stay within ``barrier.fov`` (None:
        each camera's own ``fov``) and every landmark farther than ``barrier.min_range``
        (None: ``min_range``) from the body origin, with ḣ ≥ −``barrier_rate`` h for each such
        constraint h ≥ 0 (docs/safe_law.md, "Any stack").
    barrier, barrier_rate : the barrier's safe set (an `evs.Barrier`, None: its defaults) and
        its rate α (1/s, > 0), used when ``law == "barrier"``. ``Barrier(method="map")`` runs
        the 2×2 law's feature map instead of barrier functions (a square J only; α unused).
    timing, actuator : the digital controller (`evs.Timing`) and actuator limits
        (`evs.Actuator`, ``limits=`` one per input) of the real loop (docs/realism.md).
    landmark_motion : an `evs.TargetMotion` for every landmark, or a list of one per landmark
        (velocities and centres of 3 values for a spatial stack); feed-forward if any asks.
        With these or any sensor's ``measurement`` / ``calibration`` the scenario is realistic
        (`is_realistic`) and `evs.simulate` / `evs.sweep` run the real loop, seeded per
        trajectory.
    law="ibvs" : the vision-only baseline (docs/stacks.md, "The vision-only baseline"),
        which always runs the real loop. It reads the cameras
        only: each landmark's depth comes from its blob's apparent size, and a range's feature
        is replaced by that depth (its goal by the depth at s*).
    baseline : an `evs.Baseline` (target size, assumed size, width noise in px, interaction at
        the current or desired features), used when ``law == "ibvs"``; None: its defaults.
    condition : what the results report as cond(J) (``condition`` per sample,
        ``max_condition`` per run): "exact" (σ_max / σ_min) or "bound" (‖A‖_F ‖A⁻¹‖_F of J's
        square factor, between cond(J) and min(k, m) cond(J), a few times cheaper in the
        batch engine; docs/stacks.md, "Condition number"). The law's decisions (``auto``'s
        switch to damping at ``max_condition``) are the exact value's in both modes.
    """

    stack: Stack
    initial_pose: Any
    desired: Any = None
    desired_pose: Any = None
    gain: Any = 1.0
    dt: float = 0.01
    duration: float = 20.0
    tolerance: float = 1e-3
    min_range: float = 0.0
    inversion: str = "auto"
    max_condition: float = 1e6
    damping: float = 1e-2
    interaction: str = "current"
    law: str = "evs"
    barrier: Barrier | None = None
    barrier_rate: float = 1.0
    timing: Any = None
    actuator: Any = None
    landmark_motion: Any = None
    baseline: Any = None
    condition: str = "exact"
    _desired: Any = field(default=None, init=False, repr=False, compare=False)
    _core_scenario: Any = field(default=None, init=False, repr=False, compare=False)
    _core_realism: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.stack, Stack):
            raise InvalidParameterError(f"invalid stack = {self.stack!r}: must be an evs.Stack")
        st = self.stack
        k = st.features
        set_(self, "initial_pose", as_vector("initial_pose", self.initial_pose, st.pose_dim))
        if (self.desired is None) == (self.desired_pose is None):
            raise InvalidParameterError(
                "give exactly one of desired (s*, the features to servo to) and desired_pose (a "
                "pose whose features are s*)"
                + (
                    ""
                    if self.desired is None
                    else f"; got desired = {self.desired!r} and desired_pose = "
                    f"{self.desired_pose!r}"
                )
            )
        if self.desired is not None:
            set_(self, "desired", as_vector("desired", self.desired, k))
            s_star = self.desired
        else:
            set_(self, "desired_pose", as_vector("desired_pose", self.desired_pose, st.pose_dim))
            try:
                s_star = tuple(float(v) for v in st.measure(self.desired_pose))
            except OutOfDomainError as exc:
                raise OutOfDomainError(f"desired_pose = {list(self.desired_pose)}: {exc}") from None
        set_(self, "_desired", s_star)
        set_(self, "gain", _gain(self.gain, k))
        for name in _SCALARS:
            set_(self, name, as_float(name, getattr(self, name)))
        if self.inversion not in INVERSIONS:
            raise InvalidParameterError(
                f"invalid inversion = {self.inversion!r}: must be one of {list(INVERSIONS)}"
            )
        for name in ("interaction", "law", "condition"):
            if not isinstance(getattr(self, name), str):
                raise InvalidParameterError(
                    f"invalid {name} = {getattr(self, name)!r}: must be a string"
                )
        barrier: Any = self.barrier
        if isinstance(barrier, dict):
            set_(self, "barrier", Barrier.from_dict(barrier))
        elif barrier is not None and not isinstance(barrier, Barrier):
            raise InvalidParameterError(
                f"invalid barrier = {self.barrier!r}: must be an evs.Barrier or None"
            )
        if self.timing is not None and not isinstance(self.timing, Timing):
            set_(self, "timing", Timing.from_dict(self.timing))
        if self.actuator is not None and not isinstance(self.actuator, Actuator):
            set_(self, "actuator", Actuator.from_dict(self.actuator))
        lm = self.landmark_motion
        if lm is not None:
            many = lm if isinstance(lm, (list, tuple)) else [lm]
            set_(self, "landmark_motion", tuple(TargetMotion.from_dict(m) for m in many))
        if self.baseline is not None and not isinstance(self.baseline, Baseline):
            set_(self, "baseline", Baseline.from_dict(self.baseline))
        set_(self, "_core_scenario", self._build_core())
        set_(self, "_core_realism", self._build_realism())

    def _build_realism(self) -> Any:
        """The core's real loop (None: the ideal loop), validated against the stack."""
        sensors = [s.realism_dict() for s in self.stack.sensors]
        motions = self.landmark_motion or ()
        ibvs = self.law == "ibvs"
        if (
            not ibvs
            and self.timing is None
            and self.actuator is None
            and not motions
            and all(s is None for s in sensors)
        ):
            return None
        timing = self.timing or Timing()
        actuator = self.actuator or Actuator()
        realism = _core.StackRealism(
            self.stack._core_stack,
            dt=self.dt,
            sensors=sensors,
            control_period=timing.control_period,
            latency=timing.latency,
            limits=actuator.stack_limits(self.stack.inputs),
            saturation=actuator.mode,
            desired_pose=None if self.desired_pose is None else list(self.desired_pose),
            landmark_motion=[m.stack_dict() for m in motions],
            feedforward=any(m.feedforward for m in motions),
            baseline=(self.baseline or Baseline()).to_dict() if ibvs else None,
        )
        realism.validate_for(self._core_scenario)
        return realism

    @property
    def is_realistic(self) -> bool:
        """Whether the loop is the real one (sensors, calibration, timing, limits or landmark
        motion given, or the baseline law)."""
        return self._core_realism is not None

    def _build_core(self) -> Any:
        barrier = self.barrier or Barrier()
        adaptive = self.gain if isinstance(self.gain, AdaptiveGain) else None
        return _core.StackScenario(
            self.stack._core_stack,
            np.array(self.initial_pose),
            self.gain_matrix,
            np.array(self._desired),
            self.dt,
            self.duration,
            self.tolerance,
            self.min_range,
            self.inversion,
            self.max_condition,
            self.damping,
            interaction=self.interaction,
            desired_pose=None if self.desired_pose is None else np.array(self.desired_pose),
            adaptive_gain=None if adaptive is None else adaptive._core_gain,
            law=self.law,
            barrier_fov=barrier.fov,
            barrier_min_range=barrier.min_range,
            barrier_rate=as_float("barrier_rate", self.barrier_rate),
            barrier_method=barrier.method or "cbf",
            condition=self.condition,
        )

    def barrier_values(self, pose: Any) -> np.ndarray | None:
        """The barrier's constraint values hᵢ at a world pose: one per bounded camera
        feature (``1 − (c/b)²``), then one per landmark (``ρ − δ_min``), or under
        ``Barrier(method="map")`` one per range feature (``δ − δ_min``); all > 0 inside the
        safe set. None unless ``law == "barrier"``."""
        h = self._core_scenario.barrier_values(self.stack._pose(pose))
        return None if h is None else np.asarray(h)

    def __getstate__(self) -> dict[str, Any]:
        # The core objects are rebuilt on unpickling (Dask ships scenarios to workers).
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}

    def __setstate__(self, state: dict[str, Any]) -> None:
        for k, v in state.items():
            object.__setattr__(self, k, v)
        self.__post_init__()

    @classmethod
    def paper(cls) -> StackScenario:
        """The paper's Section 5 example as a stack: a unicycle, one landmark at (6, 3), a
        bearing (λ = 1) and a range on it, s* = (0, 2), K = I, 20 s (as `Scenario.paper`)."""
        return cls(
            Stack(Robot.unicycle(), [(6.0, 3.0)], [Bearing(0, 1.0), Range(0)]),
            initial_pose=(0.0, 0.0, 0.0),
            desired=(0.0, 2.0),
            gain=1.0,
        )

    # -- derived --

    @property
    def desired_features(self) -> np.ndarray:
        """s*, (k,): ``desired``, or the features at ``desired_pose``."""
        return np.array(self._desired)

    @property
    def gain_matrix(self) -> np.ndarray:
        """K as a (k, k) array (an adaptive gain's at the goal: λ₀ I)."""
        k = self.stack.features
        if isinstance(self.gain, AdaptiveGain):
            return np.diag(np.full(k, self.gain.lambda_0))
        g = np.asarray(self.gain, dtype=np.float64)
        if g.ndim == 0:
            return np.diag(np.full(k, float(g)))
        return np.diag(g) if g.ndim == 1 else np.array(g)

    @property
    def features(self) -> int:
        return self.stack.features

    @property
    def inputs(self) -> int:
        return self.stack.inputs

    @property
    def pose_dim(self) -> int:
        return self.stack.pose_dim

    # -- what a sweep needs of its scenario (the 2×2 `Scenario` has the same) --

    @property
    def _layout(self) -> Layout:
        """The labels of this stack's columns (evs._schema): pose coordinates by name, features
        and inputs by index."""
        k, m = self.features, self.inputs
        pose = ("x", "y", "theta") if self.pose_dim == 3 else ("x", "y", "z", "rx", "ry", "rz")
        idx = tuple(str(i) for i in range(k))
        return Layout(
            loop="stack",
            pose=pose,
            features=idx,
            inputs=tuple(str(i) for i in range(m)),
            gains=(((), ()), ((k,), idx), ((k, k), tuple(f"{i}_{j}" for i in idx for j in idx))),
        )

    def _default_gain(self) -> np.ndarray:
        """The scenario's gain as a sweep row, as given: scalar, diagonal or matrix; NaN for
        an adaptive gain (fixed per sweep: it has no single value)."""
        if isinstance(self.gain, AdaptiveGain):
            return np.asarray(math.nan)
        return np.asarray(self.gain, dtype=np.float64)

    def _sampled_gains(self, rows: np.ndarray, sampler: Any) -> np.ndarray:
        """A gain sampler's (N, 2) rows as a stack takes them: an isotropic sampler (no k2)
        gives scalar gains, K = k I."""
        if getattr(sampler, "k2", None) is None:
            return np.ascontiguousarray(rows[:, 0])
        return rows

    def _sampled_gain_shape(self, sampler: Any) -> tuple[int, ...]:
        return () if getattr(sampler, "k2", None) is None else (2,)

    def _draw_goal(self, ax: Any) -> str:
        """Draws the landmarks and the desired pose (if given) on a basin plot; returns what its
        starts are (a spatial stack's are projected on the x–y plane)."""
        lm = np.array(self.stack.landmarks)
        ax.plot(lm[:, 0], lm[:, 1], "r*", ms=12, label="landmarks")
        if self.desired_pose is not None:
            ax.plot(
                self.desired_pose[0], self.desired_pose[1], "kx", ms=10, mew=2, label="desired pose"
            )
        return "initial positions" + ("" if self.stack.space == "planar" else ", x–y projection")

    def _check_recording(self, every: int) -> None:
        _core.stack_check_recording(self._core_scenario, every, realism=self._core_realism)

    def _run_batch(
        self,
        poses: np.ndarray,
        gains: np.ndarray | None,
        workers: int | None,
        cancel: Any,
        seed: int,
        first_index: int,
    ) -> dict[str, np.ndarray]:
        """The batch engine's columns for these rows (the schema's outcome columns)."""
        cols = _core.stack_batch_simulate(
            self._core_scenario,
            poses,
            gains,
            workers=workers,
            cancel=cancel,
            first_index=first_index,
            realism=self._core_realism,
            seed=seed if self.is_realistic else 0,  # the ideal loop takes any seed
        )
        return cast(dict[str, np.ndarray], cols)

    @property
    def steps(self) -> int:
        """Number of RK4 steps, round(duration / dt)."""
        return int(self._core_scenario.steps)

    @property
    def target(self) -> tuple[float, float]:
        """The first landmark's (x, y): what the planar pose samplers aim at (``heading="target"``,
        `samplers.Annulus`)."""
        if self.stack.space != "planar":
            raise InvalidParameterError(
                "the planar pose samplers need a planar stack; use samplers.SpatialBox for a "
                "spatial one"
            )
        x, y = self.stack.landmarks[0]
        return (x, y)

    def replace(self, **changes: Any) -> StackScenario:
        """A copy with some fields changed (validated again). Setting ``desired`` drops
        ``desired_pose`` and vice versa; with neither, a ``desired_pose`` is measured again
        (on the new stack, if it changes)."""
        d = self.__getstate__()
        if changes.get("desired") is not None:
            d["desired_pose"] = None
        if changes.get("desired_pose") is not None:
            d["desired"] = None
        d.update(changes)
        return StackScenario(**d)

    def to_dict(self) -> dict[str, Any]:
        """Plain lists, numbers and nested dicts (JSON/TOML friendly): ``{"stack": {...}, ...}``."""
        d = self.__getstate__()
        d["stack"] = self.stack.to_dict()
        for k in ("initial_pose", "desired", "desired_pose", "gain"):
            d[k] = d[k].to_dict() if isinstance(d[k], AdaptiveGain) else _lists(d[k])
        for k in ("timing", "actuator"):
            if d[k] is None:
                del d[k]
            else:
                d[k] = _no_none(d[k].to_dict())
        if d["landmark_motion"] is None:
            del d["landmark_motion"]
        else:
            d["landmark_motion"] = [_no_none(m.to_dict()) for m in d["landmark_motion"]]
        if d["baseline"] is None:
            del d["baseline"]
        else:
            d["baseline"] = _no_none(d["baseline"].to_dict())
        if d["desired"] is None:
            del d["desired"]
        if d["desired_pose"] is None:
            del d["desired_pose"]
        # The law's options only when set (dicts, hence checkpoint keys, stay as they were).
        for name, default in _LAW_DEFAULTS.items():
            if d[name] == default:
                del d[name]
        if d.get("barrier") is not None:
            d["barrier"] = {k: v for k, v in d["barrier"].to_dict().items() if v is not None}
        return d

    @classmethod
    def from_dict(cls, d: Any) -> StackScenario:
        """The inverse of `to_dict`."""
        if not isinstance(d, dict):
            raise InvalidParameterError(
                f"invalid stack scenario = {d!r}: must be a dict of StackScenario fields"
            )
        check_keys(
            "scenario",
            d,
            sorted(f.name for f in dataclasses.fields(cls) if f.init),
            " for a stack scenario",
        )
        d = dict(d)
        if "stack" not in d:
            raise InvalidParameterError("stack scenario: 'stack' is missing")
        if "initial_pose" not in d:
            raise InvalidParameterError("stack scenario: 'initial_pose' is missing")
        d["stack"] = Stack.from_dict(d["stack"])
        return cls(**d)

    def to_config(self) -> dict[str, Any]:
        """The flat ``[stack]`` table of an ``evs sweep`` TOML file (docs/stacks.md)."""
        d = self.to_dict()
        return {**d.pop("stack"), **d}

    @classmethod
    def from_config(cls, table: Any, where: str = "stack") -> StackScenario:
        """From the flat ``[stack]`` table: the `Stack` keys (robot, actuation, space,
        landmarks, sensors) and the `StackScenario` fields side by side."""
        if not isinstance(table, dict):
            raise InvalidParameterError(f"[{where}] must be a table, got {table!r}")
        stack_keys = ("robot", "actuation", "space", "landmarks", "sensors")
        check_keys(
            where,
            table,
            [
                *stack_keys,
                *(f.name for f in dataclasses.fields(cls) if f.init and f.name != "stack"),
            ],
        )
        rest = {k: v for k, v in table.items() if k not in stack_keys}
        if "initial_pose" not in rest:
            raise InvalidParameterError(f"{where}.initial_pose is missing")
        stack = Stack.from_dict({k: v for k, v in table.items() if k in stack_keys}, where)
        return cls(stack, **rest)

    def to_toml(self) -> str:
        """The ``[stack]`` table (and its ``[[stack.sensors]]``) as TOML text."""
        d = self.to_config()
        sensors = d.pop("sensors")
        lines = ["[stack]"] + [f"{k} = {_toml(v)}" for k, v in d.items()]
        for s in sensors:
            lines += ["", "[[stack.sensors]]"] + [f"{k} = {_toml(v)}" for k, v in s.items()]
        return "\n".join(lines) + "\n"


def _no_none(d: dict[str, Any]) -> dict[str, Any]:
    """``d`` without its None values (TOML has no null), tuples as lists."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items() if v is not None}


def _toml(v: Any) -> str:
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + "}"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return (
            repr(v)
            if math.isfinite(v)
            else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
        )
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + " }"
    raise InvalidParameterError(f"cannot write {v!r} as TOML")


def _gain(value: Any, k: int) -> Any:
    """A scalar, k diagonal entries or a k × k matrix, finite, or an `AdaptiveGain` (a
    table of its fields, as in TOML); definiteness is checked by the core."""
    if isinstance(value, (AdaptiveGain, dict)):
        return AdaptiveGain.from_dict(value)
    g = _matrix("gain", value)
    if g.shape not in ((), (k,), (k, k)):
        raise ShapeError(
            f"gain has shape {g.shape}, expected () (K = k I), ({k},) (a diagonal) or ({k}, "
            f"{k}) for {k} features"
        )
    if not np.all(np.isfinite(g)):
        raise InvalidParameterError(f"invalid gain = {g.tolist()}: must be finite")
    return _nested(g)


# -- the trajectory --


@dataclass(frozen=True, eq=False)
class StackTrajectory:
    """The recorded history of one closed loop of a stack (what `evs.simulate` returns).

    One row per recorded sample: ``t`` (n,), ``pose`` (n, d) world pose vectors, ``s`` (n, k)
    features, ``u`` (n, m) inputs applied at that sample, ``condition`` (n,) cond(J). Outcome:
    ``status`` (one of `evs.STATUSES`), ``converged``, ``convergence_time`` (NaN unless
    converged), ``final_pose``, ``final_features`` and ``final_error`` (s − s*, (k,)) at the
    end, ``path_length`` (world path of the body origin), ``min_range`` (smallest landmark
    distance), ``max_condition``, ``peak_input`` (m,) (max |u_i|), ``samples`` (valid samples
    simulated): the outcome schema's names (docs/outcomes.md). If a camera lost its landmark,
    the history ends at the last valid sample (no NaN rows). The plot methods are those of
    `evs.Trajectory`: ``plot_inputs``, ``plot_features``, ``plot_path``, each drawing on
    ``ax`` (a new figure's if None) and returning it. In the real loop
    (`StackScenario.is_realistic`) ``s`` is the truth, ``measured`` (n, k) the controller's latest
    estimates ŝ, and ``condition`` cond(Ĵ) of the law's latest evaluation.
    """

    scenario: StackScenario
    t: np.ndarray
    pose: np.ndarray
    s: np.ndarray
    u: np.ndarray
    condition: np.ndarray
    status: str
    converged: bool
    convergence_time: float
    final_error: np.ndarray
    path_length: float
    min_range: float
    max_condition: float
    samples: int
    final_pose: np.ndarray
    final_features: np.ndarray
    peak_input: np.ndarray
    #: The controller's estimates ŝ at each sample, (n, k), in the real loop (None: ideal).
    measured: np.ndarray | None = None

    @property
    def final_s(self) -> np.ndarray:
        """Deprecated: `final_features`."""
        renamed("final_s", "final_features")
        return self.final_features

    @property
    def peak_u(self) -> np.ndarray:
        """Deprecated: `peak_input`."""
        renamed("peak_u", "peak_input")
        return self.peak_input

    @property
    def steps_run(self) -> int:
        """Deprecated: ``samples − 1``, the index of the last valid sample."""
        renamed("steps_run", "samples")
        return max(self.samples - 1, 0)

    @property
    def error(self) -> np.ndarray:
        """s − s*, (n, k)."""
        return np.asarray(self.s - self.scenario.desired_features)

    @property
    def error_norm(self) -> np.ndarray:
        """‖s − s*‖₂, (n,)."""
        return np.asarray(np.linalg.norm(self.error, axis=1))

    def __len__(self) -> int:
        return len(self.t)

    def __repr__(self) -> str:
        return (
            f"StackTrajectory(samples={len(self)}, t_end={self.t[-1]:g}, status={self.status!r}, "
            f"final_error={np.linalg.norm(self.final_error):.3g})"
        )

    # -- plots (matplotlib imported lazily) --

    def plot_features(self, ax: Axes | None = None) -> Axes:
        """Every feature against time, with its goal (dashed) and, in the real loop, the
        controller's estimate (thin steps)."""
        ax = _axes(ax)
        names = self.scenario.stack.feature_names
        for j, name in enumerate(names):
            (line,) = ax.plot(self.t, self.s[:, j], label=name)
            ax.axhline(self.scenario.desired_features[j], ls="--", lw=0.8, c=line.get_color())
            if self.measured is not None:  # the controller's estimate, as it holds it
                ax.plot(
                    self.t,
                    self.measured[:, j],
                    lw=0.6,
                    alpha=0.6,
                    drawstyle="steps-post",
                    c=line.get_color(),
                )
        ax.set(
            title="Features (dashed: s*)", xlabel="t (s)", ylabel="s (bearing, image: 1; range: m)"
        )
        ax.legend(fontsize="small")
        ax.grid(True, alpha=0.3)
        return ax

    def plot_error(self, ax: Axes | None = None, log: bool = True) -> Axes:
        """|s_j − s*_j| of every feature against time, on a log axis by default: the
        proportional law's exponential decay is a straight line of slope −k_j."""
        from . import _figures

        names = self.scenario.stack.feature_names
        return _figures.plot_error(ax, self.t, self.error, names, log)

    def _cameras(self) -> list[tuple[_Sensor, int, float, np.ndarray]]:
        """(sensor, first feature index, px per image unit, principal point) of each camera."""
        from . import _figures

        out: list[tuple[_Sensor, int, float, np.ndarray]] = []
        at = 0
        for sensor in self.scenario.stack.sensors:
            if isinstance(sensor, (Bearing, ImagePoint)):
                cam = sensor.measurement if hasattr(sensor.measurement, "focal_mm") else None
                scale, _, _ = _figures.pixel_scale(sensor.focal_length, cam)
                pp = np.array(cam.principal_point if cam is not None else (0.0, 0.0))
                out.append((sensor, at, scale, pp))
            at += sensor.n_features
        return out

    def image_pixels(self) -> list[np.ndarray]:
        """Each camera's features in pixels, in the order of the sensors: (n, 2) ``(u, v)`` for
        an `ImagePoint` (``λ X/Z`` scaled by f · ppm / λ, plus the principal point), (n,) ``u``
        for a `Bearing`; f and ppm are the sensor's `evs.Camera`'s, else the paper's 5 mm and
        120 px/mm."""
        out = []
        for sensor, at, scale, pp in self._cameras():
            k = sensor.n_features
            out.append(
                self.s[:, at : at + k] * scale + pp[:k] if k == 2 else self.s[:, at] * scale + pp[0]
            )
        return out

    def plot_image_plane(self, ax: Axes | None = None) -> Axes:
        """The image plane in pixels (`image_pixels`): for image points the standard IBVS
        figure, the (u, v) path of every point with its start, end and goal; for bearings
        (a planar camera's image is a line) each pixel column against time."""
        from . import _figures

        cams = self._cameras()
        if not cams:
            raise InvalidParameterError(
                "this stack has no camera (Bearing or ImagePoint): it has no image plane"
            )
        pixels = self.image_pixels()
        goal = self.scenario.desired_features
        points = [
            (f"point {c[0].landmark}", px, goal[c[1] : c[1] + 2] * c[2] + c[3])
            for c, px in zip(cams, pixels, strict=True)
            if isinstance(c[0], ImagePoint)
        ]
        first = cams[0][0]
        cam = first.measurement if hasattr(first.measurement, "focal_mm") else None
        if points:
            label = _figures.scale_label("u", first.focal_length, cam)
            return _figures.plot_image_points(ax, points, label.removeprefix("u "))
        lines = [
            (f"γ[{c[0].landmark}]", px, float(goal[c[1]] * c[2] + c[3][0]))
            for c, px in zip(cams, pixels, strict=True)
        ]
        return _figures.plot_image_line(
            ax, self.t, lines, _figures.scale_label("γ", first.focal_length, cam)
        )

    def plot_controls(self, ax: Axes | None = None) -> Axes:
        """Deprecated: `plot_inputs`."""
        renamed("plot_controls", "plot_inputs")
        return self.plot_inputs(ax)

    def plot_inputs(self, ax: Axes | None = None) -> Axes:
        """The inputs u against time."""
        ax = _axes(ax)
        for j, name in enumerate(self.scenario.stack.robot.input_names):
            ax.plot(self.t, self.u[:, j], label=f"${name}$" if name.isascii() else name)
        ax.set(title="Control inputs", xlabel="t (s)", ylabel="u (ω: rad/s, v: m/s)")
        ax.legend(fontsize="small")
        ax.grid(True, alpha=0.3)
        return ax

    def plot_condition(self, ax: Axes | None = None) -> Axes:
        """cond(J) against time (log scale), with the scenario's ``max_condition``."""
        ax = _axes(ax)
        ax.semilogy(self.t, self.condition, label="cond(J)")
        ax.axhline(self.scenario.max_condition, ls="--", c="k", lw=0.8, label="max_condition")
        ax.set(title="Condition number of J", xlabel="t (s)")
        ax.legend(fontsize="small")
        ax.grid(True, alpha=0.3, which="both")
        return ax

    def plot_path(self, ax: Axes | None = None) -> Axes:
        """The body origin's world path with the landmarks: x–y for a planar stack (with
        headings), 3-D axes for a spatial one."""
        lm = np.array(self.scenario.stack.landmarks)
        p = self.pose
        if self.scenario.stack.space == "planar":
            ax = _axes(ax)
            ax.plot(p[:, 0], p[:, 1], label="robot")
            step = max(1, len(p) // 12)
            ax.quiver(
                p[::step, 0],
                p[::step, 1],
                np.cos(p[::step, 2]),
                np.sin(p[::step, 2]),
                angles="xy",
                width=0.004,
                alpha=0.6,
            )
            ax.plot(*p[0, :2], "o", label="start")
            ax.plot(*p[-1, :2], "s", label="end")
            ax.plot(lm[:, 0], lm[:, 1], "r*", ms=12, label="landmarks")
            ax.set(title="Path", xlabel="x (m)", ylabel="y (m)")
            ax.set_aspect("equal", adjustable="datalim")
        else:
            if ax is None:
                import matplotlib.pyplot as plt

                ax = plt.figure().add_subplot(projection="3d")
            ax3: Any = ax  # 3-D axes (mpl_toolkits' Axes3D), which matplotlib's stubs type as Axes
            ax3.plot(p[:, 0], p[:, 1], p[:, 2], label="robot")
            ax3.scatter(*p[0, :3], marker="o", label="start")
            ax3.scatter(*p[-1, :3], marker="s", label="end")
            ax3.scatter(lm[:, 0], lm[:, 1], lm[:, 2], c="r", marker="*", s=80, label="landmarks")
            from . import _figures

            # The camera's orientation along the path (the first image point's camera, else
            # the body frame), at about 8 samples; axes equal so that the frames are not skewed.
            cam = next((c for c in self.scenario.stack.sensors if isinstance(c, ImagePoint)), None)
            mount = cam.mount if cam is not None else (0.0,) * 6
            origins, rots = _figures.camera_frames(p, mount)
            pts = np.vstack([p[:, :3], lm])
            length = 0.08 * max(float(np.ptp(pts, axis=0).max()), 1e-9)
            pick = np.unique(np.linspace(0, len(p) - 1, min(len(p), 8)).round().astype(int))
            _figures.draw_frames(ax3, origins[pick], rots[pick], length)
            ax3.plot([], [], c="tab:blue", label="camera z (optical axis)" if cam else "body z")
            _figures.equal_3d(ax3, pts)
            ax3.set(title="Path", xlabel="x (m)", ylabel="y (m)")
            ax3.set_zlabel("z (m)")
        ax.legend(fontsize="small")
        ax.grid(True, alpha=0.3)
        return ax

    def animate(
        self,
        path: str | os.PathLike[str],
        fps: float = 20.0,
        frames: int | None = 100,
    ) -> Path:
        """Writes an animation of the run, as `evs.Trajectory.animate`: the robot, each
        sensor's ray to its landmark, the landmarks and the path so far (x–y for a planar
        stack; in 3-D, equal axes, with the camera's frame, for a spatial one).

        Parameters
        ----------
        path : the file to write: ``.gif`` (Pillow) or ``.mp4`` (ffmpeg, if on ``PATH``).
        fps : frames per second.
        frames : at most this many frames, evenly spread over the samples; None: 100.

        Returns
        -------
        pathlib.Path
            ``path``.

        Raises
        ------
        InvalidParameterError
            An unknown suffix, ``fps`` ≤ 0 or ``frames`` < 1.
        MissingDependencyError
            The format's writer is not installed (ffmpeg for .mp4).
        CheckpointIOError
            ``path`` cannot be written.
        """
        import matplotlib.patches as mpatches
        import matplotlib.pyplot as plt

        from . import _figures

        idx = _figures.frame_indices(len(self), frames)
        stack = self.scenario.stack
        lm = np.array(stack.landmarks)
        p = self.pose
        sensors = stack.sensors
        if stack.space == "planar":
            fig, ax = plt.subplots(figsize=(6, 5), constrained_layout=True)
            pts = np.vstack([p[:, :2], lm])
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            pad = 0.15 * max(float((hi - lo).max()), 1.0)
            ax.set(xlim=(lo[0] - pad, hi[0] + pad), ylim=(lo[1] - pad, hi[1] + pad))
            ax.set_aspect("equal")
            ax.set(xlabel="x (m)", ylabel="y (m)")
            ax.grid(True, alpha=0.3)
            ax.plot(lm[:, 0], lm[:, 1], "r*", ms=12, label="landmarks")
            (trail,) = ax.plot([], [], "C0", label="robot path")
            rays = [ax.plot([], [], "C1-", lw=0.8)[0] for _ in sensors]
            rays[0].set_label("sensor rays")
            size = 0.04 * float((hi - lo).max() + 2 * pad)
            robot = mpatches.Polygon(np.zeros((3, 2)), closed=True, fc="C0", ec="k")
            ax.add_patch(robot)
            ax.legend(loc="upper right", fontsize="small")

            def update(i: int) -> Any:
                x, y, th = p[i]
                c, s_ = np.cos(th), np.sin(th)
                rot = np.array([[c, -s_], [s_, c]])
                shape = np.array([[1.5, 0.0], [-0.8, 0.7], [-0.8, -0.7]]) * size
                robot.set_xy(shape @ rot.T + (x, y))
                trail.set_data(p[: i + 1, 0], p[: i + 1, 1])
                for ray, sensor in zip(rays, sensors, strict=True):
                    m = (0.0, 0.0) if sensor.mount is None else sensor.mount[:2]
                    o = rot @ np.asarray(m) + (x, y)
                    tx, ty = lm[sensor.landmark]
                    ray.set_data([o[0], tx], [o[1], ty])
                ax.set_title(f"t = {self.t[i]:.2f} s   ({self.status})")
                return ()

            return _figures.write_animation(fig, update, idx, path, fps)

        else:
            fig = plt.figure(figsize=(6, 5.5), constrained_layout=True)
            ax3: Any = fig.add_subplot(projection="3d")
            pts = np.vstack([p[:, :3], lm])
            _figures.equal_3d(ax3, pts)
            ax3.set(xlabel="x (m)", ylabel="y (m)")
            ax3.set_zlabel("z (m)")
            ax3.scatter(lm[:, 0], lm[:, 1], lm[:, 2], c="r", marker="*", s=80, label="landmarks")
            (trail3,) = ax3.plot([], [], [], "C0", label="robot path")
            cams = [c for c in sensors if isinstance(c, ImagePoint)]
            mount = cams[0].mount if cams else (0.0,) * 6
            origins, rots = _figures.camera_frames(p, mount)
            rays3 = [ax3.plot([], [], [], "C1-", lw=0.8)[0] for _ in cams]
            if rays3:
                rays3[0].set_label("camera rays")
            length = 0.12 * max(float(np.ptp(pts, axis=0).max()), 1e-9)
            ax3.legend(loc="upper right", fontsize="small")
            frame: list[Any] = []

            def update3(i: int) -> Any:
                trail3.set_data_3d(p[: i + 1, 0], p[: i + 1, 1], p[: i + 1, 2])
                for ray, sensor in zip(rays3, cams, strict=True):
                    o, _ = _figures.camera_frames(p[i : i + 1], sensor.mount)
                    q = lm[sensor.landmark]
                    ray.set_data_3d([o[0, 0], q[0]], [o[0, 1], q[1]], [o[0, 2], q[2]])
                while frame:  # the camera's frame: redrawn at each sample
                    frame.pop().remove()
                before = len(ax3.collections)
                _figures.draw_frames(ax3, origins[i : i + 1], rots[i : i + 1], length)
                frame.extend(ax3.collections[before:])
                ax3.set_title(f"t = {self.t[i]:.2f} s   ({self.status})")
                return ()

        return _figures.write_animation(fig, update3, idx, path, fps)

    # -- results people can keep (as `evs.Trajectory`) --

    def to_pandas(self) -> pandas.DataFrame:
        """One row per sample: ``t``, ``pose_x``, ... (the pose's coordinates), ``s_0``, ...
        (features), ``u_0``, ... (inputs), ``condition`` and, in the real loop,
        ``measured_0``, ... (the names of a stack sweep's table); needs pandas."""
        from . import _keep

        return _keep.to_pandas(self)

    def save(self, path: str | os.PathLike[str], format: str | None = None) -> Path:
        """Writes the trajectory and its scenario to ``path`` (Parquet or npz), as
        `evs.Trajectory.save`; `evs.load_trajectory` reads it back bit for bit."""
        from . import _keep

        return _keep.save(self, path, format)

    @classmethod
    def load(cls, path: str | os.PathLike[str], format: str | None = None) -> StackTrajectory:
        """The `StackTrajectory` that `save` wrote to ``path`` (`evs.load_trajectory`)."""
        from . import _keep
        from .errors import CheckpointError

        tr = _keep.load(path, format)
        if not isinstance(tr, cls):
            raise CheckpointError(f"{path} holds an evs.{type(tr).__name__}, not a {cls.__name__}")
        return tr

    def _repr_html_(self) -> str:
        from . import _keep

        return _keep.trajectory_html(self)


def _axes(ax: Axes | None) -> Axes:
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    return plt.figure().add_subplot()


def simulate_stack(
    scenario: StackScenario, every: int = 1, seed: int = 0, index: int = 0
) -> StackTrajectory:
    """One closed loop of a stack by RK4 at ``scenario.dt``, recording every ``every``-th
    step and the last (GIL released). `evs.simulate` calls this for a `StackScenario`. A
    realistic scenario runs the real loop of trajectory ``index`` of a sweep seeded ``seed``
    (integers in [0, 2**64)); the ideal loop ignores them."""
    from .realism import U64_MAX, as_int

    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise InvalidParameterError(f"invalid every = {every!r}: must be an integer >= 1")
    seed, index = as_int("seed", seed, 0, U64_MAX), as_int("index", index, 0, U64_MAX)
    every = min(int(every), scenario.steps + 1)
    real = scenario._core_realism
    noise = {} if real is None else dict(realism=real, seed=seed, index=index)
    d: dict[str, Any] = dict(_core.stack_simulate(scenario._core_scenario, every, **noise))
    d["status"] = STATUSES[d["status"]]
    d["converged"] = bool(d["converged"])
    d["samples"] = int(d["samples"])
    return StackTrajectory(scenario=scenario, **d)


__all__ = [
    "INVERSIONS",
    "SENSORS",
    "Bearing",
    "ImagePoint",
    "Range",
    "Robot",
    "Stack",
    "StackScenario",
    "StackTrajectory",
    "sensor_from_dict",
    "simulate_stack",
]
