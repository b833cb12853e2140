"""Per-trajectory reference of ``_core.batch_simulate`` for the tests: loops over `evs.simulate`.

Slow but independent of the batch engine: the oracle the sweep tests compare against. Same columns
and conventions as the binding (a start outside the domain: status target_lost/collision,
samples 0, final pose = the start, final features NaN).
"""

from __future__ import annotations

import threading

import numpy as np

from evs import Scenario, _core, simulate
from evs.errors import CancelledError, OutOfDomainError

STATUSES = tuple(_core.STATUS_NAMES)


class StandinToken:
    def __init__(self) -> None:
        self._event = threading.Event()
        self.completed = 0

    def cancel(self) -> None:
        self._event.set()

    @property
    def cancelled(self) -> bool:
        return self._event.is_set()


def reference_batch(
    scenario: Scenario,
    poses: np.ndarray,
    gains: np.ndarray | None,
    cancel: StandinToken | None = None,
) -> dict[str, np.ndarray]:
    n = len(poses)
    out = {
        "final_pose": np.empty((n, 3)),
        "final_features": np.empty((n, 2)),
        "final_error": np.empty((n, 2)),
        "status": np.empty(n, np.uint8),
        "converged": np.empty(n, bool),
        "convergence_time": np.empty(n),
        "path_length": np.empty(n),
        "min_range": np.empty(n),
        "max_abs_bearing": np.empty(n),
        "peak_input": np.empty((n, 2)),
        "samples": np.empty(n, np.int64),
        "end_time": np.empty(n),
    }
    desired = np.asarray(scenario.desired)
    for i in range(n):
        if cancel is not None and cancel.cancelled:
            raise CancelledError("cancelled")
        changes: dict[str, object] = {"initial_pose": poses[i]}
        if gains is not None:
            changes["gain"] = gains[i]
        try:
            tr = simulate(scenario.replace(**changes))
        except OutOfDomainError as exc:
            status = "target_lost" if "behind" in str(exc) else "collision"
            row = dict(
                final_pose=poses[i],
                final_features=np.nan,
                final_error=np.nan,
                status=STATUSES.index(status),
                converged=False,
                convergence_time=np.nan,
                path_length=0.0,
                min_range=np.nan,
                max_abs_bearing=np.nan,
                peak_input=np.nan,
                samples=0,
                end_time=0.0,
            )
        else:
            row = dict(
                final_pose=tr.final_pose,
                final_features=tr.final_features,
                final_error=tr.final_features - desired,
                status=STATUSES.index(tr.status),
                converged=tr.converged,
                convergence_time=tr.convergence_time,
                path_length=tr.path_length,
                min_range=tr.min_range,
                max_abs_bearing=tr.max_abs_bearing,
                peak_input=tr.peak_input,
                samples=len(tr),
                end_time=tr.t[-1],
            )
        for k, v in row.items():
            out[k][i] = v
        if cancel is not None:
            cancel.completed = i + 1
    return out
