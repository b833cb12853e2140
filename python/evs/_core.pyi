"""Type stub of `evs._core`, the pyo3 extension built from rust/evs-py.

Hand-written; `tests/test_stubs.py` checks it against the compiled module with
`python -m mypy.stubtest evs._core`. Arrays are float64 and are validated (shape, finiteness,
domain) by the core, which raises the `evs.errors` classes. The public API in `evs` wraps
these functions; use that.
"""

from typing import Any, Final, TypedDict, final

import numpy as np
from numpy.typing import ArrayLike, NDArray
from typing_extensions import NotRequired

__all__ = [
    "MAX_CONTROL",
    "STATUS_NAMES",
    "AdaptiveGain",
    "BarrierLaw",
    "CancelToken",
    "Controller",
    "Realism",
    "Scenario",
    "Stack",
    "StackRealism",
    "StackScenario",
    "__version__",
    "batch_simulate",
    "check_actuation",
    "check_barrier",
    "check_gain_rows",
    "check_pose_rows",
    "check_recording",
    "feature_jacobian",
    "feature_map",
    "feature_map_inverse",
    "ibvs_interaction_matrix",
    "interaction_matrix",
    "interaction_matrix_inverse",
    "landmark_jacobian",
    "landmark_map",
    "outcome_schema",
    "robot_actuation",
    "simd_target",
    "simulate",
    "stack_batch_simulate",
    "stack_check_recording",
    "stack_simulate",
]

_Array = NDArray[np.float64]

__version__: Final[str]
#: The names of the core's `Status` variants, in code order (converged = 0, ...).
STATUS_NAMES: Final[list[str]]
#: The largest control a run may record, per input; beyond it the run is a numerical failure.
MAX_CONTROL: Final[float]

@final
class Scenario:
    """A validated closed loop of the core (built by `evs.Scenario`)."""

    def __new__(
        cls,
        target: _Array,
        initial_pose: _Array,
        focal_length: float,
        desired: _Array,
        gain: _Array,
        dt: float,
        duration: float,
        tolerance: float,
        min_range: float,
        *,
        law: str = "evs",
        barrier_fov: float | None = None,
        barrier_min_range: float = 0.0,
    ) -> Scenario: ...
    @property
    def steps(self) -> int:
        """Number of RK4 steps, round(duration / dt)."""
    @property
    def barrier_law(self) -> BarrierLaw | None:
        """The barrier law of the controller (law = "barrier"), None for the proportional law."""

@final
class BarrierLaw:
    """The safe law's maps on Ω = {|γ| < γ_b, δ > δ_min}: ψ, Dψ, the feature rate (docs/safe_law.md).
    ``s`` is any array-like of 2 real numbers (`ShapeError` / `InvalidParameterError` otherwise)."""

    @property
    def bearing_bound(self) -> float:
        """γ_b = λ tan(fov/2), in the unit of λ (inf: no bound)."""
    @property
    def min_range(self) -> float:
        """δ_min, m."""
    def contains(self, s: ArrayLike) -> bool:
        """s ∈ Ω (strictly)."""
    def psi(self, s: ArrayLike) -> _Array:
        """ψ(s), (2,); NaN or inf outside Ω."""
    def psi_error(self, s: ArrayLike) -> _Array:
        """ψ(s) − ψ(s*), (2,), the reading clamped into Ω."""
    def psi_jacobian(self, s: ArrayLike) -> _Array:
        """Dψ(s), (2, 2), diagonal; the identity at s*. `OutOfDomainError` outside Ω."""
    def feature_rate(self, s: ArrayLike) -> _Array:
        """ṡ* = −Dψ(s)⁻¹ K (ψ(s) − ψ(s*)), (2,), with the scenario's (or controller's) K."""

@final
class Controller:
    """A validated controller u = J(s)⁻¹ K (s* − s) (built by `evs.Controller`)."""

    def __new__(
        cls,
        focal_length: float,
        gain: _Array,
        desired: _Array,
        *,
        law: str = "evs",
        barrier_fov: float | None = None,
        barrier_min_range: float = 0.0,
    ) -> Controller: ...
    def step(self, s: _Array) -> _Array:
        """u = (u1, u2), (2,), for features s = (γ, δ), (2,)."""

class _Simulation(TypedDict):
    t: _Array
    pose: _Array
    s: _Array
    u: _Array
    landmark: _Array
    status: str
    convergence_time: float
    path_length: float
    min_range: float
    max_abs_bearing: float
    peak_input: _Array
    samples: int
    measured: NotRequired[_Array]
    target_path: NotRequired[_Array]

def check_recording(scenario: Scenario, every: int) -> None:
    """Raises what `simulate(scenario, every)` would raise for the size of its history."""

def simulate(
    scenario: Scenario,
    every: int = 1,
    *,
    realism: Realism | None = None,
    seed: int = 0,
    index: int = 0,
) -> _Simulation:
    """RK4 closed loop recording every `every`-th step and the last; releases the GIL. With
    `realism`, the digital loop with real sensors, noise from (seed, index); the dict then also
    holds `measured` (n, 2), the controller's readings, and `target_path` (n, 2), the target's
    world position."""

def feature_map(p: _Array, focal_length: float) -> _Array:
    """h(p) = (λ y / x, √(x² + y²)), (2,), for a body-frame point p with x > 0."""

def feature_map_inverse(s: _Array, focal_length: float) -> _Array:
    """h⁻¹(s), (2,): the point with x > 0 seen at s = (γ, δ)."""

def feature_jacobian(s: _Array, focal_length: float) -> _Array:
    """J_h = ∂h/∂p at h⁻¹(s), (2, 2)."""

def interaction_matrix(s: _Array, focal_length: float) -> _Array:
    """J = J_h J_ℓ M, (2, 2)."""

def interaction_matrix_inverse(s: _Array, focal_length: float) -> _Array:
    """J⁻¹ in closed form, (2, 2)."""

def landmark_map(pose: _Array, target: _Array) -> _Array:
    """ℓ(g) = g⁻¹ p_w, (2,), for pose (x, y, θ) and world target (x, y)."""

def landmark_jacobian(p: _Array) -> _Array:
    """J_ℓ on SE(2), (2, 3), acting on the body twist (ω, v_x, v_y)."""

def ibvs_interaction_matrix(s: _Array, focal_length: float) -> _Array:
    """L of the vision-only baseline, (2, 2), at s_b = (γ, Z): ṡ_b = L u."""

@final
class CancelToken:
    """Cancels a running `batch_simulate` from another thread; counts finished trajectories."""

    def __new__(cls) -> CancelToken: ...
    def cancel(self) -> None: ...
    @property
    def cancelled(self) -> bool: ...
    @property
    def completed(self) -> int:
        """Trajectories finished so far by the calls that used this token."""

class _Batch(TypedDict):
    final_pose: _Array
    final_features: _Array
    final_error: _Array
    status_code: NDArray[np.uint8]
    converged: NDArray[np.bool_]
    convergence_time: _Array
    path_length: _Array
    min_range: _Array
    max_abs_bearing: _Array
    peak_input: _Array
    samples: NDArray[np.int64]
    end_time: _Array

def batch_simulate(
    scenario: Scenario,
    poses: _Array,
    gains: _Array | None = None,
    *,
    workers: int | None = None,
    cancel: CancelToken | None = None,
    realism: Realism | None = None,
    seed: int = 0,
    first_index: int = 0,
) -> _Batch:
    """N closed loops from `poses` (N, 3) with gains (N, 2) diagonal or (N, 2, 2), or the
    scenario's; one row of outcome metrics each. GIL released, rayon over `workers` threads."""

def check_pose_rows(
    scenario: Scenario | StackScenario, poses: _Array, first_index: int = 0
) -> None:
    """Raises InvalidParameterError naming the first row of `poses` that the scenario's batch
    engine refuses, as `initial_poses[first_index + i]`, and how many are refused: non-finite
    entries, a spatial rotation vector whose norm overflows. Starts outside the domain pass."""

def check_gain_rows(
    scenario: Scenario | StackScenario, gains: _Array, first_index: int = 0
) -> None:
    """Raises InvalidParameterError naming the first gain row that is not finite or not
    positive definite (the core's one criterion), as `gains[first_index + i]`, and how many
    are. `gains` as the scenario's batch function takes them."""

def check_barrier(
    fov: float | None = None, min_range: float | None = None, method: str | None = None
) -> None:
    """Raises what the core's `SafeSet::from_fov` raises for this field of view and minimum
    range (None: the defaults), and `BarrierMethod::from_name` for ``method``."""

def robot_actuation(name: str) -> tuple[str, _Array]:
    """A named robot's space ("planar" / "spatial") and actuation matrix M (twist_dim × m)."""

def outcome_schema() -> list[dict[str, Any]]:
    """The columns of a sweep (the core's outcome schema), in table order: dicts with name,
    role, shape, dtype, unit, loops and description."""

def simd_target() -> str:
    """The vector instruction set the batch kernel dispatches to on this machine."""

@final
class Realism:
    """Real sensors, calibration, digital timing, actuator limits and target motion of a loop.
    ``dt`` None: the parts alone, validated but bound to no plant step (no scenario takes it)."""

    def __new__(
        cls,
        *,
        dt: float | None = None,
        focal_mm: float = 5.0,
        pixels_per_mm: float = 120.0,
        pixel_noise: float = 0.0,
        quantize: bool = False,
        fov: float | None = None,
        camera_offset: tuple[float, float] = ...,
        speed_of_sound: float = 343.0,
        ring_radius: float = 0.0,
        transducers: int = 0,
        beam_width: float = ...,
        range_noise: float = 0.0,
        range_resolution: float = 0.0,
        max_range: float = ...,
        est_focal_mm: float | None = None,
        est_speed_of_sound: float | None = None,
        est_ring_radius: float | None = None,
        est_camera_offset: tuple[float, float] | None = None,
        control_period: float | None = None,
        latency: int = 0,
        v_max: float = ...,
        w_max: float = ...,
        saturation: str = "clamp",
        target_motion: str = "static",
        target_velocity: tuple[float, float] = ...,
        target_center: tuple[float, float] | None = None,
        target_radius: float = 1.0,
        target_rate: float = 0.0,
        target_phase: float = 0.0,
        feedforward: bool = False,
        law: str = "evs",
        baseline_depth_from: str = "size",
        baseline_target_size: float = 0.5,
        baseline_assumed_size: float | None = None,
        baseline_size_noise: float = 0.0,
        baseline_interaction: str = "current",
    ) -> Realism: ...
    def target_positions(self, t: _Array, target: tuple[float, float]) -> _Array:
        """p_w(t), (n, 2), of a target whose position at t = 0 is ``target``."""

# -- general stacks (issue 5, docs/stacks.md; the public API is evs.Stack, evs.StackScenario) --

@final
class Stack:
    """A validated robot + landmarks + sensors of the core (built by `evs.Stack`)."""

    def __new__(
        cls,
        robot: str,
        actuation: _Array | None,
        space: str,
        landmarks: _Array,
        sensors: list[dict[str, Any]],
    ) -> Stack: ...
    @property
    def features(self) -> int:
        """Number of features k."""
    @property
    def inputs(self) -> int:
        """Number of inputs m."""
    @property
    def pose_dim(self) -> int: ...
    @property
    def space(self) -> str: ...
    def measure(self, pose: _Array) -> _Array:
        """s = h(ℓ(g)), (k,), at a world pose."""
    def jacobians(self, pose: _Array) -> tuple[_Array, _Array, _Array]:
        """(J_h, J_ℓ, M) at a world pose."""
    def interaction_matrix(self, pose: _Array) -> _Array:
        """J = J_h J_ℓ M, (k, m), at a world pose."""

@final
class StackScenario:
    """A validated closed loop of a stack (built by `evs.StackScenario`)."""

    def __new__(
        cls,
        stack: Stack,
        initial_pose: _Array,
        gain: _Array,
        desired: _Array,
        dt: float,
        duration: float,
        tolerance: float,
        min_range: float,
        inversion: str,
        max_condition: float,
        damping: float,
        *,
        interaction: str = "current",
        desired_pose: _Array | None = None,
        adaptive_gain: AdaptiveGain | None = None,
        law: str = "evs",
        barrier_fov: float | None = None,
        barrier_min_range: float | None = None,
        barrier_rate: float = 1.0,
        barrier_method: str = "cbf",
        condition: str = "exact",
    ) -> StackScenario: ...
    @property
    def steps(self) -> int:
        """Number of RK4 steps, round(duration / dt)."""
    def barrier_values(self, pose: _Array) -> _Array | None:
        """The barrier's constraint values hᵢ at a world pose, or None without a barrier."""

@final
class AdaptiveGain:
    """λ(x) = (λ₀ − λ∞) exp(−λ̇₀ x / (λ₀ − λ∞)) + λ∞, validated (built by `evs.AdaptiveGain`)."""

    def __new__(cls, lambda_0: float, lambda_inf: float, slope_0: float) -> AdaptiveGain: ...
    def value(self, x: float) -> float:
        """λ(x) for x = ‖e‖ ≥ 0."""

@final
class StackRealism:
    """The real loop of a stack (built by `evs.StackScenario`): one dict per sensor (None: an
    exact sensor) with its ``measurement`` (``{"kind": "camera" | "sonar" | "range_sensor",
    ...}``) and ``calibration``; timing, per-input limits and the desired pose."""

    def __new__(
        cls,
        stack: Stack,
        *,
        dt: float,
        sensors: list[dict[str, Any] | None],
        control_period: float | None = None,
        latency: int = 0,
        limits: list[float] | None = None,
        saturation: str = "clamp",
        desired_pose: list[float] | None = None,
        landmark_motion: list[dict[str, Any]] | None = None,
        feedforward: bool = False,
        baseline: dict[str, Any] | None = None,
    ) -> StackRealism: ...
    def validate_for(self, scenario: StackScenario) -> None:
        """Raises what `stack_simulate` would for this realism on ``scenario``."""

class _StackSimulation(TypedDict):
    t: _Array
    pose: _Array
    s: _Array
    u: _Array
    condition: _Array
    status: int
    converged: bool
    convergence_time: float
    final_error: _Array
    path_length: float
    min_range: float
    max_condition: float
    samples: int
    final_pose: _Array
    final_features: _Array
    peak_input: _Array
    measured: NotRequired[_Array]

def stack_check_recording(
    scenario: StackScenario, every: int, *, realism: StackRealism | None = None
) -> None:
    """Raises what `stack_simulate(scenario, every)` would raise for the size of its history."""

def stack_simulate(
    scenario: StackScenario,
    every: int = 1,
    *,
    realism: StackRealism | None = None,
    seed: int = 0,
    index: int = 0,
) -> _StackSimulation:
    """RK4 closed loop of a stack recording every `every`-th step and the last; releases the GIL.
    With `realism`, the real loop of trajectory `index` of a sweep seeded `seed` (and
    `measured`, the controller's estimates).
    `InvalidParameterError` if the history would exceed the 2×2 loop's byte budget (50 M samples
    of 88 bytes) at this stack's row width (t, pose, s, u, cond J)."""

class _StackBatch(TypedDict):
    final_pose: _Array
    final_features: _Array
    final_error: _Array
    status_code: NDArray[np.uint8]
    converged: NDArray[np.bool_]
    convergence_time: _Array
    path_length: _Array
    min_range: _Array
    max_condition: _Array
    peak_input: _Array
    samples: NDArray[np.int64]
    end_time: _Array

def stack_batch_simulate(
    scenario: StackScenario,
    poses: _Array,
    gains: _Array | None = None,
    *,
    workers: int | None = None,
    cancel: CancelToken | None = None,
    first_index: int = 0,
    realism: StackRealism | None = None,
    seed: int = 0,
) -> _StackBatch:
    """N closed loops of a stack from `poses` (N, d) with gains (N,), (N, k), (N, k, k) or the
    scenario's; one row of outcome metrics each. GIL released, rayon over `workers` threads.
    A bad row is named by its index in the sweep, `first_index` + its index here."""

def check_actuation(space: str, actuation: _Array) -> None:
    """Refuses a custom robot's M (twist_dim, m) that is malformed, not finite or not of full
    column rank (judged with each column scaled to unit size: any units, any magnitude)."""
