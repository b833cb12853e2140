"""Configuration of one closed loop: `evs.Scenario`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from . import _core
from ._schema import Layout
from ._validate import as_float, as_gain, as_vector, check_keys
from .errors import InvalidParameterError
from .laws import AdaptiveGain
from .realism import (
    LAWS,
    PARTS,
    Actuator,
    Barrier,
    Baseline,
    Calibration,
    Camera,
    Sonar,
    TargetMotion,
    Timing,
    _Part,
    build_realism,
)

if TYPE_CHECKING:
    from .stack import StackScenario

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
    camera, sonar, calibration, timing, actuator : the real loop (docs/realism.md): an
        `evs.Camera`, `evs.Sonar`, `evs.Calibration`, `evs.Timing`, `evs.Actuator`, or None.
        If all five are None (the default) the loop is the paper's ideal continuous-time one.
        If any is given the loop is the digital one with real sensors, the others taking
        their defaults (perfect sensors, true calibration, a sample every dt, no limits);
        `realism` is then the core's configuration of it and `is_realistic` is True.
        The outcome (status, convergence, errors) is always judged on the true features.
    target_motion : an `evs.TargetMotion` (static, linear or circular, optional feed-forward),
        or None (a fixed target). It is a part of the real loop like the five above.
    law : "evs" (the paper's camera + sonar law, the default), "ibvs" (the vision-only
        baseline: bearing and depth from the target's apparent size; it runs the real loop) or
        "barrier" (the safe law of docs/safe_law.md: the camera + sonar law that keeps the
        features inside the safe set of `barrier`, in the ideal loop or the real one).
    baseline : an `evs.Baseline` (target size, assumed size, width noise, interaction at the
        current or desired features), used when ``law == "ibvs"``; None: its defaults.
    barrier : an `evs.Barrier` (the field of view and minimum range to respect), used when
        ``law == "barrier"``; None: its defaults (``camera.fov``, ``min_range``). The goal
        and the start must lie inside its safe set (else `OutOfDomainError`).
    interaction : where the law evaluates J: "current" (the paper's eq. 15), "desired"
        (J(s*), constant) or "mean" (½ (J(s) + J(s*))), as ViSP's vpServo offers them.

    Notes
    -----
    ``gain`` may also be an `evs.AdaptiveGain` (K = λ(‖s − s*‖₂) I). A scenario with a
    non-current interaction, an adaptive gain or ``Barrier(method="cbf")`` (`runs_as_stack`)
    is run by `evs.simulate` and `evs.sweep` as its equivalent stack, `as_stack()`
    (``[Bearing, Range]`` on a unicycle), by the stack's loop, ideal or real: the 2×2 engine
    has none of these.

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
    camera: Camera | None = None
    sonar: Sonar | None = None
    calibration: Calibration | None = None
    timing: Timing | None = None
    actuator: Actuator | None = None
    target_motion: TargetMotion | None = None
    baseline: Baseline | None = None
    law: str = "evs"
    barrier: Barrier | None = None
    interaction: str = "current"
    _core_scenario: _core.Scenario = field(default=None, init=False, repr=False, compare=False)  # type: ignore[assignment]
    _core_realism: _core.Realism | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "target", as_vector("target", self.target, 2))
        set_(self, "initial_pose", as_vector("initial_pose", self.initial_pose, 3))
        set_(self, "desired", as_vector("desired", self.desired, 2))
        if isinstance(self.gain, dict):
            set_(self, "gain", AdaptiveGain.from_dict(self.gain))
        if not isinstance(self.gain, AdaptiveGain):
            set_(self, "gain", as_gain(self.gain))
        for name in ("focal_length", "dt", "duration", "tolerance", "min_range"):
            set_(self, name, as_float(name, getattr(self, name)))
        for cls in PARTS:
            part = getattr(self, cls.key)
            if part is not None and not isinstance(part, cls):
                raise InvalidParameterError(
                    f"invalid {cls.key} = {part!r}: must be an evs.{cls.__name__} or None"
                )
        if not isinstance(self.law, str) or self.law not in LAWS:
            raise InvalidParameterError(f"invalid law = {self.law!r}: must be one of {list(LAWS)}")
        if self.barrier is not None and not isinstance(self.barrier, Barrier):
            raise InvalidParameterError(
                f"invalid barrier = {self.barrier!r}: must be an evs.Barrier or None"
            )
        set_(self, "_core_scenario", self._build_core())
        # After the scenario: dt is valid here, and the control period is checked against it.
        set_(self, "_core_realism", build_realism(self.dt, self._parts(), self.law))
        if self.runs_as_stack:
            self.as_stack()  # the core's checks of the interaction, the goal and the realism

    def _parts(self) -> dict[str, Any]:
        return {cls.key: getattr(self, cls.key) for cls in PARTS}

    def _law_kwargs(self) -> dict[str, Any]:
        """The core's law arguments: the barrier's safe set, with the scenario's defaults."""
        if self.law != "barrier":
            return {}
        fov, min_range = (self.barrier or Barrier()).resolve(self.camera, self.min_range)
        return dict(law="barrier", barrier_fov=fov, barrier_min_range=min_range)

    def _build_core(self) -> _core.Scenario:
        return _core.Scenario(
            np.array(self.target_start),
            np.array(self.initial_pose),
            self.focal_length,
            np.array(self.desired),
            self.gain_matrix,
            self.dt,
            self.duration,
            self.tolerance,
            self.min_range,
            **self._law_kwargs(),
        )

    def __getstate__(self) -> dict[str, Any]:
        # The core objects are rebuilt on unpickling (Dask ships scenarios to workers).
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}

    def __setstate__(self, state: dict[str, Any]) -> None:
        for cls in PARTS:  # pickles of scenarios from before the real loop existed
            state.setdefault(cls.key, None)
        state.setdefault("law", "evs")
        state.setdefault("barrier", None)
        state.setdefault("interaction", "current")
        for k, v in state.items():
            object.__setattr__(self, k, v)
        object.__setattr__(self, "_core_scenario", self._build_core())
        object.__setattr__(self, "_core_realism", build_realism(self.dt, self._parts(), self.law))

    def __repr__(self) -> str:
        # The parts of the real loop only when given: an ideal scenario reads as it always did.
        shown = [
            f
            for f in dataclasses.fields(self)
            if f.repr
            and (f.name not in self._parts() or getattr(self, f.name) is not None)
            and not (f.name == "law" and self.law == "evs")
            and not (f.name == "barrier" and self.barrier is None)
            and not (f.name == "interaction" and self.interaction == "current")
        ]
        return f"Scenario({', '.join(f'{f.name}={getattr(self, f.name)!r}' for f in shown)})"

    @property
    def target_start(self) -> tuple[float, float]:
        """The target's world position at t = 0: `target`, except for a circular
        `target_motion` with an explicit centre (its circle's point at t = 0)."""
        if self.target_motion is None:
            return self.target
        return self.target_motion.initial_position(self.target)

    def target_path(self, t: Any) -> np.ndarray:
        """The target's world positions p_w(t), (n, 2), at times t (n,)."""
        if self.target_motion is None:
            return np.tile(np.asarray(self.target, dtype=np.float64), (len(np.atleast_1d(t)), 1))
        return self.target_motion.position(t, self.target)

    @property
    def realism(self) -> _core.Realism | None:
        """The core's configuration of the real loop (sensors, calibration, timing, actuator),
        None for the ideal loop. `evs.simulate` and `evs.sweep` pass it to the core."""
        return self._core_realism

    @property
    def barrier_law(self) -> _core.BarrierLaw | None:
        """The barrier law's maps (ψ, Dψ, the safe set's bounds) when ``law == "barrier"``
        by the map method (the 2×2 law), else None (the "cbf" method runs on the stack:
        ``as_stack().barrier_values``)."""
        if self.law == "barrier" and self.runs_as_stack and self._barrier_method() == "cbf":
            return None
        return self._core_scenario.barrier_law

    def _barrier_method(self) -> str:
        """The barrier's method on this scenario: the given one, else "map" with the current
        interaction (the 2×2 law) and "cbf" with a goal interaction (which the map cannot
        take)."""
        given = None if self.barrier is None else self.barrier.method
        return given or ("map" if self.interaction == "current" else "cbf")

    @property
    def is_realistic(self) -> bool:
        """Whether any of camera, sonar, calibration, timing, actuator, target_motion, baseline
        is given, or the law is the baseline ("ibvs")."""
        return self._core_realism is not None

    @classmethod
    def paper(cls) -> Scenario:
        """The paper's Section 5 example: target (6, 3) m, robot at the origin facing +x,
        lambda = 1 m, s* = (0, 2 m).

        The paper states neither gain nor duration. We use K = I (both features decay with a
        1 s time constant) and 20 s (20 time constants: the error is e^-20 of the start).
        """
        return cls()

    @property
    def gain_matrix(self) -> np.ndarray:
        """K as a (2, 2) array (an adaptive gain's at the goal: λ₀ I)."""
        if isinstance(self.gain, AdaptiveGain):
            return np.diag([self.gain.lambda_0] * 2)
        return np.array(self.gain, dtype=np.float64)

    @property
    def runs_as_stack(self) -> bool:
        """Whether `evs.simulate` and `evs.sweep` run this scenario as `as_stack()`: its
        interaction is not "current", its gain is adaptive, or its barrier's method is
        "cbf" (the 2×2 engine has none of these)."""
        cbf = self.law == "barrier" and self.barrier is not None and self.barrier.method == "cbf"
        return self.interaction != "current" or isinstance(self.gain, AdaptiveGain) or cbf

    def as_stack(self) -> StackScenario:
        """The same closed loop as a `StackScenario`: a unicycle, the target as its landmark,
        ``[Bearing(0, focal_length), Range(0)]``, the same start, s*, K, interaction, dt,
        duration, tolerance and min_range. With a goal interaction its ``desired_pose`` is the
        pose at heading 0 whose features are s* (the target at ``(δ* λ, γ* δ*) / √(λ² + γ*²)``
        in the body frame), where J(s*) is evaluated. Under ``law="barrier"`` its law is
        the barrier of the same safe set by the scenario's method (``Barrier.method``; None:
        "map", the 2×2 law, with the current interaction and "cbf" with a goal interaction,
        which the map cannot take); under ``law="ibvs"`` the same baseline.

        A realistic scenario's parts go to the stack's sensors as the real loop reads them:
        the camera measures the bearing, the sonar the range (each the part's default if the
        scenario has none), the calibration's focal length is the bearing's, its speed of sound
        and ring radius the range's; timing, actuator limits and target motion (the landmark's)
        are the same. A camera offset has no counterpart (a stack camera sits at its mount):
        it is refused. `evs.simulate` of the stack, with the same ``seed`` and ``index``,
        equals `evs.simulate(self)` to round-off, ideal or real (tests/test_stack_real.py)."""
        from .stack import Bearing, Range, Robot, Stack, StackScenario

        real = self._core_realism is not None
        camera = self.camera or Camera()
        cal = self.calibration or Calibration()
        if real and (camera.offset != (0.0, 0.0) or cal.camera_offset not in (None, (0.0, 0.0))):
            raise InvalidParameterError(
                f"as_stack: camera.offset = {camera.offset} / calibration.camera_offset = "
                f"{cal.camera_offset} have no stack counterpart (a stack camera sits at its "
                "sensor's mount); build a StackScenario with Bearing(mount=...) instead"
            )
        sensors: dict[str, Any] = {}
        if real:
            bearing_cal = None if cal.focal_mm is None else Calibration(focal_mm=cal.focal_mm)
            sonar_cal = (cal.speed_of_sound, cal.ring_radius) != (None, None)
            sensors = dict(
                bearing=dict(measurement=camera, calibration=bearing_cal),
                range=dict(
                    measurement=self.sonar or Sonar(),
                    calibration=Calibration(
                        speed_of_sound=cal.speed_of_sound, ring_radius=cal.ring_radius
                    )
                    if sonar_cal
                    else None,
                ),
            )
        stack = Stack(
            Robot.unicycle(),
            [self.target],
            [
                Bearing(0, focal_length=self.focal_length, **sensors.get("bearing", {})),
                Range(0, **sensors.get("range", {})),
            ],
        )
        gain = self.gain if isinstance(self.gain, AdaptiveGain) else self.gain_matrix
        common: dict[str, Any] = dict(
            gain=gain,
            dt=self.dt,
            duration=self.duration,
            tolerance=self.tolerance,
            min_range=self.min_range,
            interaction=self.interaction,
            inversion="exact",  # the 2×2 law's closed-form J⁻¹
        )
        if real:
            common.update(
                timing=self.timing or Timing(),
                actuator=self.actuator,
                landmark_motion=self.target_motion,
            )
        if self.law == "barrier":
            b = self.barrier or Barrier()
            fov, min_range = b.resolve(self.camera, self.min_range)
            common.update(
                law="barrier",
                barrier=Barrier(fov=fov, min_range=min_range, method=self._barrier_method()),
            )
        elif self.law == "ibvs":
            common.update(law="ibvs", baseline=self.baseline or Baseline())
        if self.interaction == "current":
            return StackScenario(stack, self.initial_pose, desired=self.desired, **common)
        (g, d), lam = self.desired, self.focal_length
        eta = float(np.hypot(lam, g))
        x, y = d * lam / eta, g * d / eta
        goal = (self.target[0] - x, self.target[1] - y, 0.0)
        return StackScenario(stack, self.initial_pose, desired_pose=goal, **common)

    @property
    def steps(self) -> int:
        """Number of RK4 steps, round(duration / dt)."""
        return int(self._core_scenario.steps)

    # -- what a sweep needs of its scenario (the stack's `StackScenario` has the same) --

    @property
    def _layout(self) -> Layout:
        """The labels of this loop's columns (evs._schema)."""
        return BEARING_RANGE_LAYOUT

    def _default_gain(self) -> np.ndarray:
        """The scenario's gain as a sweep row: its diagonal (2,) if K is diagonal, else K."""
        g = self.gain_matrix
        return np.diag(g).copy() if g[0, 1] == 0 and g[1, 0] == 0 else g

    def _sampled_gains(self, rows: np.ndarray, sampler: Any) -> np.ndarray:
        """A gain sampler's (N, 2) rows as this loop takes them: as drawn."""
        return rows

    def _sampled_gain_shape(self, sampler: Any) -> tuple[int, ...]:
        return (2,)

    def _draw_goal(self, ax: Any) -> str:
        """Draws the target and the goal circle on a basin plot; returns what its starts are."""
        import matplotlib.patches as mpatches

        tx, ty = self.target
        ax.plot(tx, ty, "r*", ms=12, label="target")
        ax.add_patch(
            mpatches.Circle(
                (tx, ty),
                self.desired[1],
                fill=False,
                ls="--",
                ec="k",
                label=r"$\delta = \delta^*$",
            )
        )
        return "initial positions"

    def _check_recording(self, every: int) -> None:
        _core.check_recording(self._core_scenario, every)

    def _run_batch(
        self,
        poses: np.ndarray,
        gains: np.ndarray | None,
        workers: int | None,
        cancel: Any,
        seed: int,
        first_index: int,
    ) -> dict[str, np.ndarray]:
        """The batch engine's columns for these rows (the schema's outcome columns). Row j is
        trajectory first_index + j: errors name it by that index, and a realistic loop draws
        its noise from the stream (seed, that index); the ideal loop has none."""
        cols = _core.batch_simulate(
            self._core_scenario,
            poses,
            gains,
            workers=workers,
            cancel=cancel,
            realism=self.realism,
            seed=seed if self.realism is not None else 0,  # the ideal loop takes any seed
            first_index=first_index,
        )
        return cast(dict[str, np.ndarray], cols)

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain lists, numbers and nested dicts (JSON/TOML friendly). The parts
        of the real loop appear only when given, so an ideal scenario's dict (and the
        checkpoint key made from it) is what it was before they existed."""
        d = self.__getstate__()
        d["gain"] = (
            self.gain.to_dict()
            if isinstance(self.gain, AdaptiveGain)
            else [list(r) for r in self.gain]
        )
        if d["interaction"] == "current":
            del d["interaction"]  # as law: the dicts (and checkpoint keys) of before stay
        for k in ("target", "initial_pose", "desired"):
            d[k] = list(d[k])
        for cls in PARTS:
            part = d.pop(cls.key)
            if part is not None:
                d[cls.key] = part.to_dict()
        if d["law"] == "evs":
            del d["law"]  # as the parts: an EVS scenario's dict is what it was before the baseline
        if d["barrier"] is None:
            del d["barrier"]
        else:
            d["barrier"] = d["barrier"].to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Scenario:
        """The inverse of `to_dict`: the real loop's parts may be nested dicts (or the objects)."""
        if not isinstance(d, dict):
            raise InvalidParameterError(
                f"invalid scenario = {d!r}: must be a dict of Scenario fields"
            )
        check_keys("scenario", d, sorted(f.name for f in dataclasses.fields(cls) if f.init))
        d = dict(d)
        parts: tuple[type[_Part], ...] = (*PARTS, Barrier)
        for part in parts:
            if d.get(part.key) is not None:
                d[part.key] = part.from_dict(d[part.key])
        return cls(**d)


BEARING_RANGE_LAYOUT = Layout(
    loop="bearing_range",
    pose=("x", "y", "theta"),
    features=("gamma", "delta"),
    inputs=("u1", "u2"),
    gains=(((2,), ("k1", "k2")), ((2, 2), ("00", "01", "10", "11"))),
)
