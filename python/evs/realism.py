"""Real sensors and a real robot for `evs.Scenario`: `Camera`, `Sonar`, `Calibration`,
`Timing`, `Actuator`, and a moving target, `TargetMotion` (documented in docs/realism.md).

Each is a frozen dataclass validated on construction. Types are checked here; the values
are checked by the Rust core (``evs._core.Realism``), so that the Python layer and the core
agree on every domain and every message names the field (``camera.fov``, ``timing.latency``).
A `Scenario` with any of them builds one ``_core.Realism`` for its loop; the parts it was not
given take their defaults (a perfect sensor, the true calibration, a sample every plant step
without latency, no limits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np

from . import _core
from ._validate import as_float, as_vector, check_keys
from .errors import InvalidParameterError, ShapeError

#: The binding stores counts and latencies as unsigned 64-bit integers.
U64_MAX = 2**64 - 1
U32_MAX = 2**32 - 1


def _bool(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise InvalidParameterError(f"invalid {name} = {value!r}: must be True or False")
    return bool(value)


def _optional_float(name: str, value: Any) -> float | None:
    return None if value is None else as_float(name, value)


def as_int(name: str, value: Any, lo: int, hi: int) -> int:
    """An integer in [lo, hi] (bools and floats refused), as a Python int."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise InvalidParameterError(f"invalid {name} = {value!r}: must be an integer")
    if not lo <= int(value) <= hi:
        top = {U64_MAX: "2**64 - 1", U32_MAX: "2**32 - 1"}.get(hi, str(hi))
        raise InvalidParameterError(
            f"invalid {name} = {value!r}: must be an integer in [{lo}, {top}]"
        )
    return int(value)


def _check_in_core(**kwargs: Any) -> _core.Realism:
    """The core's realism of these parts alone, bound to no plant step: the core validates them
    (it raises the evs errors, naming the field)."""
    return _core.Realism(**kwargs)


class _Part:
    """What the parts share: a table name, dict conversion, the core's keyword arguments."""

    #: The part's name in a `Scenario`, in `to_dict` and in the TOML config.
    key: ClassVar[str]

    def core_kwargs(self) -> dict[str, Any]:
        raise NotImplementedError

    #: Fields left out of `to_dict` at their default (the stack's additions: the dicts, TOML
    #: and checkpoint keys of an `evs.Scenario` stay as they were).
    omit_default: ClassVar[tuple[str, ...]] = ()

    def to_dict(self) -> dict[str, Any]:
        """Every field, tuples as lists (JSON and TOML friendly)."""
        out = {}
        for f in fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if f.name in self.omit_default and v == f.default:
                continue
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    @classmethod
    def from_dict(cls, d: Any) -> Any:
        """The part from a dict of its fields (missing ones take their defaults); unknown keys
        are an error that names them."""
        if isinstance(d, cls):
            return d
        if not isinstance(d, dict):
            raise InvalidParameterError(
                f"invalid {cls.key} = {d!r}: must be a table (dict) of {cls.__name__} fields"
            )
        check_keys(cls.key, d, [f.name for f in fields(cls)])  # type: ignore[arg-type]
        return cls(**d)


@dataclass(frozen=True)
class Camera(_Part):
    """The pinhole camera on the truth side (paper §2.1). It reports the pixel column
    ``u = f·ppm · y_c / x_c`` of the target (``p_c = p − offset`` in the camera's frame), plus
    Gaussian noise, rounded if ``quantize``; outside the field of view the target is lost.

    Parameters
    ----------
    focal_mm : true focal length f, mm (the paper: 5 mm).
    pixels_per_mm : pixel density, px/mm (the paper: 120 px/mm; f·ppm = 600 px).
    pixel_noise : standard deviation of the additive Gaussian noise on u, px (>= 0).
    quantize : round each reading to a whole pixel.
    fov : full horizontal field of view, rad, in (0, π); None: everything in front (x_c > 0).
        On a stack's `evs.ImagePoint`, a pair (fov_u, fov_v) bounds each image axis.
    offset : the optical centre in the body frame (x forward, y left), m; the sonar ring is at
        the body origin. The controller assumes `Calibration.camera_offset` (default 0).
        (`evs.Scenario` only: a stack sensor's camera sits at the sensor's mount.)
    principal_point : (c_u, c_v), px: the pixel of the optical axis (stack sensors only; the
        2×2 loop's camera has it at 0). The controller subtracts `Calibration.principal_point`
        (default: this one).
    """

    key: ClassVar[str] = "camera"
    omit_default: ClassVar[tuple[str, ...]] = ("principal_point",)

    focal_mm: float = 5.0
    pixels_per_mm: float = 120.0
    pixel_noise: float = 0.0
    quantize: bool = False
    fov: float | tuple[float, float] | None = None
    offset: tuple[float, float] = (0.0, 0.0)
    principal_point: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name in ("focal_mm", "pixels_per_mm", "pixel_noise"):
            set_(self, name, as_float(f"camera.{name}", getattr(self, name)))
        set_(self, "quantize", _bool("camera.quantize", self.quantize))
        if isinstance(self.fov, (tuple, list, np.ndarray)):
            set_(self, "fov", as_vector("camera.fov", self.fov, 2))
        else:
            set_(self, "fov", _optional_float("camera.fov", self.fov))
        set_(self, "offset", as_vector("camera.offset", self.offset, 2))
        set_(self, "principal_point", as_vector("camera.principal_point", self.principal_point, 2))
        # The horizontal axis as the 2×2 loop's camera; the rest when a stack is built.
        first = self.fov[0] if isinstance(self.fov, tuple) else self.fov
        _check_in_core(**{**self._kwargs(), "fov": first})

    @property
    def focal_px(self) -> float:
        """Focal length in pixels, focal_mm · pixels_per_mm."""
        return self.focal_mm * self.pixels_per_mm

    def _kwargs(self) -> dict[str, Any]:
        return dict(
            focal_mm=self.focal_mm,
            pixels_per_mm=self.pixels_per_mm,
            pixel_noise=self.pixel_noise,
            quantize=self.quantize,
            fov=self.fov,
            camera_offset=self.offset,
        )

    def core_kwargs(self) -> dict[str, Any]:
        if isinstance(self.fov, tuple) or self.principal_point != (0.0, 0.0):
            raise InvalidParameterError(
                f"invalid camera = {self!r}: a per-axis fov and a principal point are for a "
                "stack sensor's camera (evs.ImagePoint(measurement=...)); evs.Scenario's "
                "camera has one image axis through its principal point"
            )
        return self._kwargs()

    def stack_dict(self) -> dict[str, Any]:
        """The measurement of a stack sensor (``_core.StackRealism``)."""
        return {
            "kind": "camera",
            **self._kwargs(),
            "offset": self.offset,
            "principal_point": self.principal_point,
        }


@dataclass(frozen=True)
class Sonar(_Part):
    """The sonar ring on the truth side (paper §2.2), centred on the body origin. A transducer
    reports the time of flight ``t = 2 l / c`` of the echo, where ``l = δ − r`` (eqs. 2, 3) plus
    Gaussian noise, rounded to ``range_resolution``. There is no echo when ``l < r``, beyond
    ``max_range``, or when the target is outside every beam; the controller then keeps its
    last range (and the target is lost if it never had one).

    Parameters
    ----------
    speed_of_sound : true c, m/s.
    ring_radius : true ring radius r, m (>= 0).
    transducers : number of transducers, equally spaced around the ring starting on the optical
        axis; 0 = one ideal omnidirectional sensor (no beam gating).
    beam_width : full beam width ϕ of each transducer, rad, in (0, 2π] (the paper: < 25°).
    range_noise : standard deviation of the noise on l, m (>= 0).
    range_resolution : quantization step of l, m; 0 = none.
    max_range : no echo beyond this range δ, m (> 0; inf: no limit).
    """

    key: ClassVar[str] = "sonar"

    speed_of_sound: float = 343.0
    ring_radius: float = 0.0
    transducers: int = 0
    beam_width: float = math.radians(25.0)
    range_noise: float = 0.0
    range_resolution: float = 0.0
    max_range: float = math.inf

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name in (
            "speed_of_sound",
            "ring_radius",
            "beam_width",
            "range_noise",
            "range_resolution",
            "max_range",
        ):
            set_(self, name, as_float(f"sonar.{name}", getattr(self, name)))
        set_(self, "transducers", as_int("sonar.transducers", self.transducers, 0, U32_MAX))
        _check_in_core(**self.core_kwargs())

    def stack_dict(self) -> dict[str, Any]:
        """The measurement of a stack sensor (``_core.StackRealism``)."""
        return {"kind": "sonar", **self.core_kwargs()}

    def core_kwargs(self) -> dict[str, Any]:
        return dict(
            speed_of_sound=self.speed_of_sound,
            ring_radius=self.ring_radius,
            transducers=self.transducers,
            beam_width=self.beam_width,
            range_noise=self.range_noise,
            range_resolution=self.range_resolution,
            max_range=self.max_range,
        )


@dataclass(frozen=True)
class RangeSensor(_Part):
    """A plain range sensor on a stack's `evs.Range` (docs/realism.md): it reports the range
    ``δ + noise · z``, rounded to a multiple of ``resolution``, and nothing beyond
    ``max_range`` (the controller then keeps its last range). Validated by the core when the
    `StackScenario` is built (names ``sensors[i].measurement.*``).

    Parameters
    ----------
    noise : standard deviation of the Gaussian noise, m (>= 0).
    resolution : quantization step, m; 0 = none.
    max_range : no reading beyond this range, m (> 0; inf: no limit).
    """

    key: ClassVar[str] = "range_sensor"

    noise: float = 0.0
    resolution: float = 0.0
    max_range: float = math.inf

    def __post_init__(self) -> None:
        for name in ("noise", "resolution", "max_range"):
            object.__setattr__(self, name, as_float(f"range_sensor.{name}", getattr(self, name)))

    def stack_dict(self) -> dict[str, Any]:
        """The measurement of a stack sensor (``_core.StackRealism``)."""
        return {"kind": "range_sensor", **self.to_dict()}

    def core_kwargs(self) -> dict[str, Any]:  # pragma: no cover - not a part of evs.Scenario
        raise NotImplementedError("a RangeSensor measures a stack's evs.Range")


#: The measurement models of a stack sensor, by their ``kind`` in a dict or TOML table.
MEASUREMENTS: dict[str, type[_Part]] = {}


@dataclass(frozen=True)
class Calibration(_Part):
    """What the controller believes about its sensors; None means the truth (the `Camera`'s or
    the `Sonar`'s value), except ``camera_offset``, where None means the paper's collocated
    camera (0, 0) whatever the true offset.

    The controller turns a pixel u and a time of flight t into its features
    ``δ̂ = ĉ t / 2 + r̂`` and ``γ̂ = λ u / (f̂ · ppm)`` (λ = `Scenario.focal_length`, the law's
    unit); with an assumed camera offset it intersects the pixel's ray with the circle of
    radius δ̂ to place the target and reports the bearing from the body origin.

    Parameters
    ----------
    focal_mm : the assumed focal length f̂, mm (> 0).
    speed_of_sound : the assumed ĉ, m/s (> 0).
    ring_radius : the assumed r̂, m (>= 0).
    camera_offset : the assumed camera position in the body frame, m (`evs.Scenario` only).
    principal_point : the assumed principal point, px (a stack sensor's camera).
    mount : the mount the controller believes a stack sensor has (extrinsic calibration), a
        pose vector of the robot's space; None: the true mount.
    depth : the depth Ẑ the controller assumes for a stack camera's landmark where no range
        sensor sees it, m; None: its depth at the scenario's ``desired_pose``.
    """

    key: ClassVar[str] = "calibration"
    omit_default: ClassVar[tuple[str, ...]] = ("principal_point", "mount", "depth")

    focal_mm: float | None = None
    speed_of_sound: float | None = None
    ring_radius: float | None = None
    camera_offset: tuple[float, float] | None = None
    principal_point: tuple[float, float] | None = None
    mount: tuple[float, ...] | None = None
    depth: float | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name in ("focal_mm", "speed_of_sound", "ring_radius", "depth"):
            set_(self, name, _optional_float(f"calibration.{name}", getattr(self, name)))
        for name in ("camera_offset", "principal_point"):
            if getattr(self, name) is not None:
                set_(self, name, as_vector(f"calibration.{name}", getattr(self, name), 2))
        if self.mount is not None:
            m = np.asarray(self.mount, dtype=np.float64)
            if m.shape not in ((3,), (6,)):
                raise ShapeError(
                    f"calibration.mount has shape {m.shape}, expected (3,) [x, y, θ] or (6,) "
                    "[x, y, z, rx, ry, rz]"
                )
            set_(self, "mount", tuple(float(v) for v in m))
        _check_in_core(**self._kwargs())

    def core_kwargs(self) -> dict[str, Any]:
        if (self.principal_point, self.mount, self.depth) != (None, None, None):
            raise InvalidParameterError(
                f"invalid calibration = {self!r}: principal_point, mount and depth calibrate a "
                "stack sensor (evs.Bearing(calibration=...)); evs.Scenario's calibration has "
                "focal_mm, speed_of_sound, ring_radius and camera_offset"
            )
        return self._kwargs()

    def stack_dict(self) -> dict[str, Any]:
        """The calibration of a stack sensor (``_core.StackRealism``); None fields left out."""
        return {k: v for k, v in self.to_dict().items() if v is not None}

    def _kwargs(self) -> dict[str, Any]:
        return dict(
            est_focal_mm=self.focal_mm,
            est_speed_of_sound=self.speed_of_sound,
            est_ring_radius=self.ring_radius,
            est_camera_offset=self.camera_offset,
        )


@dataclass(frozen=True)
class Timing(_Part):
    """A digital controller over the continuous plant: it samples the sensors every
    ``control_period`` seconds, holds its output in between (zero-order hold) and acts on the
    reading taken ``latency`` samples earlier (before the first one comes through, u = 0).
    The plant is still integrated by RK4 at the scenario's ``dt``.

    Parameters
    ----------
    control_period : seconds between controller samples, a whole multiple (>= 1) of the
        scenario's dt (checked when the `Scenario` is built); None: every plant step.
    latency : the sensor delay, in controller samples (an integer >= 0).
    """

    key: ClassVar[str] = "timing"

    control_period: float | None = None
    latency: int = 0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "control_period", _optional_float("timing.control_period", self.control_period))
        set_(self, "latency", as_int("timing.latency", self.latency, 0, U64_MAX))
        _check_in_core(**self.core_kwargs())

    def core_kwargs(self) -> dict[str, Any]:
        return dict(control_period=self.control_period, latency=self.latency)


#: The saturation modes of `Actuator`.
SATURATION_MODES = ("clamp", "scale")


@dataclass(frozen=True)
class Actuator(_Part):
    """Actuator limits |u1| <= v_max (m/s), |u2| <= w_max (rad/s), applied to the law's output.

    ``mode="clamp"`` clips each input to its limit (which turns the direction of u);
    ``mode="scale"`` scales both by one factor so both fit (keeps the direction, as ViSP does).

    ``limits``: one limit per input of a stack's robot (|u_i| <= limits[i], in that input's
    units; inf: none), for any robot; without it a 2-input robot takes (v_max, w_max). On
    `evs.Scenario` two limits are (v_max, w_max).
    """

    key: ClassVar[str] = "actuator"
    omit_default: ClassVar[tuple[str, ...]] = ("limits",)

    v_max: float = math.inf
    w_max: float = math.inf
    mode: str = "clamp"
    limits: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        for name in ("v_max", "w_max"):
            object.__setattr__(self, name, as_float(f"actuator.{name}", getattr(self, name)))
        if not isinstance(self.mode, str):
            raise InvalidParameterError(
                f"invalid actuator.mode = {self.mode!r}: must be one of {list(SATURATION_MODES)}"
            )
        if self.limits is not None:
            lim = np.atleast_1d(np.asarray(self.limits, dtype=np.float64))
            if lim.ndim != 1 or len(lim) == 0:
                raise ShapeError(f"actuator.limits has shape {lim.shape}, expected (m,)")
            object.__setattr__(self, "limits", tuple(float(v) for v in lim))
            if (self.v_max, self.w_max) != (math.inf, math.inf):
                raise InvalidParameterError(
                    f"invalid actuator = {self!r}: give limits or (v_max, w_max), not both"
                )
        # The limits are checked by the core when the scenario is built (actuator.limits[i]).
        _check_in_core(v_max=self.v_max, w_max=self.w_max, saturation=self.mode)

    def stack_limits(self, inputs: int) -> list[float] | None:
        """The per-input limits of a stack of ``inputs`` inputs (checked by the core)."""
        if self.limits is not None:
            return list(self.limits)
        if (self.v_max, self.w_max) == (math.inf, math.inf):
            return None
        if inputs != 2:
            raise InvalidParameterError(
                f"invalid actuator = {self!r}: v_max and w_max limit a 2-input robot; give "
                f"limits, one per input of this {inputs}-input robot"
            )
        return [self.v_max, self.w_max]

    def _kwargs(self) -> dict[str, Any]:
        v, w = (self.v_max, self.w_max)
        if self.limits is not None and len(self.limits) == 2:
            v, w = self.limits
        return dict(v_max=v, w_max=w, saturation=self.mode)

    def core_kwargs(self) -> dict[str, Any]:
        if self.limits is not None and len(self.limits) != 2:
            raise ShapeError(
                f"actuator.limits has {len(self.limits)} values, expected 2 (v_max, w_max) for "
                "evs.Scenario's unicycle"
            )
        return self._kwargs()


MEASUREMENTS.update(camera=Camera, sonar=Sonar, range_sensor=RangeSensor)


def measurement_from_dict(d: Any, where: str) -> Any:
    """A stack sensor's measurement from ``{"kind": "camera" | "sonar" | "range_sensor", ...}``
    (or the part itself)."""
    if d is None or isinstance(d, (Camera, Sonar, RangeSensor)):
        return d
    if not isinstance(d, dict) or d.get("kind") not in MEASUREMENTS:
        raise InvalidParameterError(
            f"invalid {where} = {d!r}: must be an evs.Camera, evs.Sonar or evs.RangeSensor, or "
            f"a table with kind = one of {list(MEASUREMENTS)}"
        )
    d = dict(d)
    cls = MEASUREMENTS[d.pop("kind")]
    check_keys(where, d, [f.name for f in fields(cls)])  # type: ignore[arg-type]
    return cls(**d)


#: The kinds of `TargetMotion`.
TARGET_MOTION_KINDS = ("static", "linear", "circular")


@dataclass(frozen=True)
class TargetMotion(_Part):
    """How the target moves in the world frame (Scenario.target is its position at t = 0):

    - ``"static"``: ``p_w(t) = target``;
    - ``"linear"``: ``p_w(t) = target + velocity · t``;
    - ``"circular"``: ``p_w(t) = center + radius · (cos(rate · t + phase), sin(rate · t + phase))``.
      ``center=None`` puts the circle through ``target`` at t = 0; an explicit centre makes
      the circle's point at t = 0 the target's start and ``Scenario.target`` is then unused.

    The loop integrates ``ṗ_b = J_ℓ M u + R(θ)ᵀ ṗ_w(t)`` (docs/realism.md). With
    ``feedforward=True`` the controller subtracts its estimate of the feature rate the target
    causes, ``ŝ̇_target = (ŝ_k − ŝ_{k−1}) / T − J(ŝ_k) u_{k−1}`` from its last two readings:
    ``u = J⁻¹ (K (s* − ŝ) − ŝ̇_target)``.

    Parameters
    ----------
    kind : "static", "linear" or "circular".
    velocity : (vx, vy), m/s, for "linear".
    center : (cx, cy), m, for "circular"; None: through the scenario's target at t = 0.
    radius : ρ, m (> 0 for "circular").
    rate : ω, rad/s (positive: counter-clockwise).
    phase : φ0, rad.
    feedforward : estimate and cancel the target-induced feature rate.
    """

    key: ClassVar[str] = "target_motion"

    kind: str = "static"
    velocity: tuple[float, float] = (0.0, 0.0)
    center: tuple[float, float] | None = None
    radius: float = 1.0
    rate: float = 0.0
    phase: float = 0.0
    feedforward: bool = False

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.kind, str):
            raise InvalidParameterError(
                f"invalid target_motion.kind = {self.kind!r}: "
                f"must be one of {list(TARGET_MOTION_KINDS)}"
            )
        # 2 values, or 3 for a spatial stack's landmarks.
        for name in ("velocity", "center"):
            v = getattr(self, name)
            if v is not None:
                n = 3 if np.ndim(v) == 1 and len(v) == 3 else 2
                set_(self, name, as_vector(f"target_motion.{name}", v, n))
        for name in ("radius", "rate", "phase"):
            set_(self, name, as_float(f"target_motion.{name}", getattr(self, name)))
        set_(self, "feedforward", _bool("target_motion.feedforward", self.feedforward))
        planar = dict(velocity=self.velocity[:2], center=self.center and self.center[:2])
        _check_in_core(**{**self.core_kwargs_of(**planar)})

    def position(self, t: Any, target: Any) -> np.ndarray:
        """p_w(t), (n, 2) for times t (n,), given the scenario's target (the start), by the
        core's `TargetMotion::position`."""
        t = np.ascontiguousarray(np.atleast_1d(np.asarray(t, dtype=np.float64)))
        x, y = as_vector("target", target, 2)
        positions: np.ndarray = _check_in_core(**self.core_kwargs()).target_positions(t, (x, y))
        return positions

    def initial_position(self, target: Any) -> tuple[float, float]:
        """p_w(0): the scenario's target, except for a circle with an explicit centre."""
        x, y = self.position(0.0, target)[0]
        return (float(x), float(y))

    def core_kwargs_of(self, velocity: Any, center: Any) -> dict[str, Any]:
        """`core_kwargs` with the planar part of a 3-D velocity and centre (for validation)."""
        return dict(
            target_motion=self.kind,
            target_velocity=velocity,
            target_center=center,
            target_radius=self.radius,
            target_rate=self.rate,
            target_phase=self.phase,
            feedforward=self.feedforward,
        )

    def stack_dict(self) -> dict[str, Any]:
        """The motion of a stack's landmark (``_core.StackRealism``)."""
        return {k: v for k, v in self.to_dict().items() if k != "feedforward"}

    def core_kwargs(self) -> dict[str, Any]:
        if len(self.velocity) == 3 or (self.center is not None and len(self.center) == 3):
            raise InvalidParameterError(
                f"invalid target_motion = {self!r}: a 3-D motion is for a spatial stack's "
                "landmarks (StackScenario(landmark_motion=...)); evs.Scenario's target is planar"
            )
        return dict(
            target_motion=self.kind,
            target_velocity=self.velocity,
            target_center=self.center,
            target_radius=self.radius,
            target_rate=self.rate,
            target_phase=self.phase,
            feedforward=self.feedforward,
        )


#: Where `Baseline` evaluates its interaction matrix.
INTERACTION_MODES = ("current", "desired")
#: The control laws of a `Scenario`: the paper's proportional law, the vision-only baseline,
#: the safe (barrier) law of docs/safe_law.md.
LAWS = ("evs", "ibvs", "barrier")


@dataclass(frozen=True)
class Baseline(_Part):
    """The vision-only baseline's sensing model (used when ``Scenario.law == "ibvs"``): classic
    image-based servoing on ``s_b = (γ, Z)``, Z the target's depth along the optical axis,
    estimated from its apparent width (ViSP's Pioneer example).

    The camera measures the width ``w = f_px D / Z + size_noise · z`` (px; rounded if
    `Camera.quantize`), the controller estimates ``Ẑ = f̂_px D̂ / w`` and applies
    ``u = −L̂⁻¹ K (ŝ_b − s_b*)`` with ``s_b* = (γ*, δ* λ / η*)``. The sonar is not used.

    Parameters
    ----------
    depth_from : how the depth is estimated; only "size".
    target_size : the target's true diameter D, m (> 0).
    assumed_size : the diameter D̂ the controller assumes, m (> 0); None: D.
    size_noise : standard deviation of the noise on w, px (>= 0).
    interaction : "current" (L̂ at ŝ_b) or "desired" (L̂ at s_b*).
    """

    key: ClassVar[str] = "baseline"

    depth_from: str = "size"
    target_size: float = 0.5
    assumed_size: float | None = None
    size_noise: float = 0.0
    interaction: str = "current"

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name, allowed in (("depth_from", ("size",)), ("interaction", INTERACTION_MODES)):
            if not isinstance(getattr(self, name), str):
                raise InvalidParameterError(
                    f"invalid baseline.{name} = {getattr(self, name)!r}: "
                    f"must be one of {list(allowed)}"
                )
        for name in ("target_size", "size_noise"):
            set_(self, name, as_float(f"baseline.{name}", getattr(self, name)))
        set_(self, "assumed_size", _optional_float("baseline.assumed_size", self.assumed_size))
        _check_in_core(**self.core_kwargs())

    def core_kwargs(self) -> dict[str, Any]:
        return dict(
            baseline_depth_from=self.depth_from,
            baseline_target_size=self.target_size,
            baseline_assumed_size=self.assumed_size,
            baseline_size_noise=self.size_noise,
            baseline_interaction=self.interaction,
        )


#: The parts, in the order of `Scenario`'s fields.
PARTS: tuple[type[_Part], ...] = (
    Camera,
    Sonar,
    Calibration,
    Timing,
    Actuator,
    TargetMotion,
    Baseline,
)


@dataclass(frozen=True)
class Barrier(_Part):
    """The safe set of the barrier law (used when ``Scenario.law == "barrier"``; docs/safe_law.md):
    ``Ω = {|γ| < γ_b, δ > δ_min}`` with ``γ_b = λ tan(fov / 2)``. The law
    ``u = J⁻¹ ṡ*``, ``ṡ* = −Dψ(s)⁻¹ K (ψ(s) − ψ(s*))`` runs the proportional law in coordinates
    ``ψ(s)`` that go to infinity on the edge of Ω, so in the continuous loop the features never
    leave Ω, for any positive-definite K.

    A barrier adds no realism: with no sensors given the loop stays the ideal one, and with
    them the real loop runs the law on the controller's readings.

    Parameters
    ----------
    fov : full field of view the bearing must stay within, rad, in (0, π); None: the scenario's
        ``camera.fov`` (if a camera with a field of view is given), else no bearing bound.
    min_range : the range must stay above this, m (>= 0); None: the scenario's ``min_range``.
    method : how the law keeps the set: "map" (the law above, the 2×2 `Scenario`'s) or "cbf"
        (control barrier functions: the proportional law corrected as little as possible,
        docs/safe_law.md, "Any stack"); None: the scenario's own, "map" for a `Scenario`
        (with a goal interaction, which the map cannot take: "cbf") and "cbf" for a
        `StackScenario`. "map" needs a square J, the current interaction and no damped least
        squares; a `Scenario` with "cbf" runs as its stack (`runs_as_stack`).
    """

    key: ClassVar[str] = "barrier"
    omit_default: ClassVar[tuple[str, ...]] = ("method",)

    fov: float | None = None
    min_range: float | None = None
    method: str | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "fov", _optional_float("barrier.fov", self.fov))
        set_(self, "min_range", _optional_float("barrier.min_range", self.min_range))
        if self.method is not None and not isinstance(self.method, str):
            raise InvalidParameterError(
                f"invalid barrier.method = {self.method!r}: must be a string or None"
            )
        # The core's safe set (`SafeSet::from_fov`) and method; the goal s* is checked against
        # Ω by the Scenario that uses it.
        _core.check_barrier(self.fov, self.min_range, self.method)

    def resolve(self, camera: Camera | None, min_range: float) -> tuple[float | None, float]:
        """(fov, min_range) with the defaults filled in from the scenario."""
        cam_fov = None if camera is None else camera.fov
        if isinstance(cam_fov, tuple):
            cam_fov = cam_fov[0]  # a Scenario refuses a per-axis fov; the horizontal one
        fov = self.fov if self.fov is not None else cam_fov
        return fov, (self.min_range if self.min_range is not None else min_range)

    def core_kwargs(self) -> dict[str, Any]:  # pragma: no cover - resolved by the Scenario instead
        raise NotImplementedError(
            "a Barrier's defaults come from its Scenario: use Barrier.resolve"
        )


def build_realism(dt: float, parts: dict[str, _Part | None], law: str = "evs") -> Any:
    """The ``_core.Realism`` of a scenario's parts (None if every part is None and the law is
    EVS); the parts missing take their defaults. ``dt`` must be the scenario's (validated)
    plant step."""
    if law in ("evs", "barrier") and all(p is None for p in parts.values()):
        return None
    # The barrier law is carried by the scenario's controller; it senses as EVS does.
    kwargs: dict[str, Any] = {"law": "evs" if law == "barrier" else law}
    for cls in PARTS:
        kwargs.update((parts[cls.key] or cls()).core_kwargs())
    return _core.Realism(dt=dt, **kwargs)


__all__ = [
    "INTERACTION_MODES",
    "LAWS",
    "MEASUREMENTS",
    "PARTS",
    "SATURATION_MODES",
    "TARGET_MOTION_KINDS",
    "Actuator",
    "Barrier",
    "Baseline",
    "Calibration",
    "Camera",
    "RangeSensor",
    "Sonar",
    "TargetMotion",
    "Timing",
    "build_realism",
    "measurement_from_dict",
]
