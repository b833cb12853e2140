"""evs — extended visual servoing.

Servo a robot to a "view" stacked from several sensors (a camera's bearing and a sonar's
range) through the composed interaction matrix J = J_h J_l M (Zhang & Cowan, 2003).
The mathematics and the simulation run in a Rust core (``evs._core``).
"""

from __future__ import annotations

from . import _core, samplers
from ._keep import load_trajectory
from ._sweep import sweep
from .analysis import (
    BasinResult,
    CompareResult,
    SensitivityResult,
    TuneResult,
    basin,
    compare,
    sensitivity,
    tune,
)
from .controller import (
    Controller,
    feature_jacobian,
    feature_map,
    feature_map_inverse,
    ibvs_interaction_matrix,
    interaction_matrix,
    interaction_matrix_inverse,
    landmark_jacobian,
    landmark_map,
)
from .errors import (
    CancelledError,
    CheckpointError,
    CheckpointIOError,
    EvsError,
    InvalidParameterError,
    MissingDependencyError,
    OutOfDomainError,
    ShapeError,
)
from .laws import INTERACTIONS, AdaptiveGain
from .realism import (
    Actuator,
    Barrier,
    Baseline,
    Calibration,
    Camera,
    RangeSensor,
    Sonar,
    TargetMotion,
    Timing,
)
from .result import SweepResult
from .scenario import Scenario
from .stack import Bearing, ImagePoint, Range, Robot, Stack, StackScenario, StackTrajectory
from .trajectory import Trajectory, simulate

__version__: str = _core.__version__

#: Every value ``Trajectory.status`` (and a sweep's ``status`` column) can take.
STATUSES: tuple[str, ...] = tuple(_core.STATUS_NAMES)

#: The largest control a run may record, in each input (m/s, rad/s, or the units of a stack
#: robot's inputs): a sample beyond it is recorded and ends the run as ``numerical_failure``.
MAX_CONTROL: float = _core.MAX_CONTROL

__all__ = [
    "INTERACTIONS",
    "MAX_CONTROL",
    "STATUSES",
    "Actuator",
    "AdaptiveGain",
    "Barrier",
    "Baseline",
    "BasinResult",
    "Bearing",
    "Calibration",
    "Camera",
    "CancelledError",
    "CheckpointError",
    "CheckpointIOError",
    "CompareResult",
    "Controller",
    "EvsError",
    "ImagePoint",
    "InvalidParameterError",
    "MissingDependencyError",
    "OutOfDomainError",
    "Range",
    "RangeSensor",
    "Robot",
    "Scenario",
    "SensitivityResult",
    "ShapeError",
    "Sonar",
    "Stack",
    "StackScenario",
    "StackTrajectory",
    "SweepResult",
    "TargetMotion",
    "Timing",
    "Trajectory",
    "TuneResult",
    "basin",
    "compare",
    "feature_jacobian",
    "feature_map",
    "feature_map_inverse",
    "ibvs_interaction_matrix",
    "interaction_matrix",
    "interaction_matrix_inverse",
    "landmark_jacobian",
    "landmark_map",
    "load_trajectory",
    "samplers",
    "sensitivity",
    "simulate",
    "sweep",
    "tune",
]
