"""What the analyses share: Wilson intervals, outcomes, column names, input checks, saving and
the CPU-time account of the sweeps an analysis runs."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from statistics import NormalDist
from typing import Any

import numpy as np

from .._files import io_error, to_json, write_parquet_atomic
from .._sweep import sweep
from .._table import empty_columns
from ..errors import InvalidParameterError, MissingDependencyError
from ..result import SweepResult
from ..scenario import Scenario
from ..stack import StackScenario

AnyScenario = Scenario | StackScenario


def need(module: str) -> Any:
    """Imports an optional dependency of the analyses, or says how to install it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError(
            f"this analysis needs {module}: pip install 'evs[analysis]'"
        ) from exc


def z_value(confidence: float) -> float:
    """The two-sided normal quantile of a confidence level (1.96 for 0.95)."""
    return NormalDist().inv_cdf(0.5 + confidence / 2)


def check_confidence(confidence: Any) -> float:
    if isinstance(confidence, bool) or not isinstance(confidence, (int, float)):
        raise InvalidParameterError(f"invalid confidence = {confidence!r}: must be in (0, 1)")
    if not 0 < confidence < 1:
        raise InvalidParameterError(f"invalid confidence = {confidence!r}: must be in (0, 1)")
    return float(confidence)


def wilson(k: Any, n: Any, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """The Wilson score interval of a binomial proportion, elementwise.

    Parameters
    ----------
    k : array_like
        Successes.
    n : array_like
        Trials (``n = 0`` gives the whole interval [0, 1]).
    confidence : float
        Two-sided confidence level, in (0, 1).

    Returns
    -------
    (low, high) : tuple of numpy.ndarray
        The bounds, each in [0, 1].

    Examples
    --------
    >>> from evs.analysis import wilson
    >>> lo, hi = wilson(8, 10)
    >>> round(float(lo), 4), round(float(hi), 4)
    (0.4902, 0.9433)
    """
    z = z_value(check_confidence(confidence))
    k, n = np.asarray(k, dtype=float), np.asarray(n, dtype=float)
    safe = np.maximum(n, 1.0)
    p = k / safe
    denom = 1.0 + z * z / safe
    centre = (p + z * z / (2 * safe)) / denom
    half = z / denom * np.sqrt(p * (1 - p) / safe + z * z / (4 * safe * safe))
    lo = np.where(n > 0, np.clip(centre - half, 0.0, 1.0), 0.0)
    hi = np.where(n > 0, np.clip(centre + half, 0.0, 1.0), 1.0)
    return lo, hi


# -- outcomes: one number per trajectory, named as SweepResult's columns --


def _norm(res: SweepResult) -> np.ndarray:
    e = np.asarray(res.columns["final_error"], dtype=float)
    out: np.ndarray = np.linalg.norm(e.reshape(len(e), -1), axis=1)
    return out


def _peak(res: SweepResult) -> np.ndarray:
    u = np.asarray(res.columns["peak_input"], dtype=float)
    out: np.ndarray = u.reshape(len(u), -1).max(axis=1) if len(u) else np.zeros(0)
    return out


def _time(res: SweepResult) -> np.ndarray:
    # A run that did not converge is censored at the scenario's duration.
    t = np.asarray(res.columns["convergence_time"], dtype=float)
    out: np.ndarray = np.where(np.isfinite(t), t, res.scenario.duration)
    return out


#: The outcomes an analysis can study, per trajectory: ``converged`` (0 or 1),
#: ``convergence_time`` (s; a run that did not converge counts as the duration),
#: ``final_error`` (‖s − s*‖₂ at the end), ``peak_input`` (the largest of the peak |u| of
#: each input), and the columns ``path_length``, ``min_range``, ``end_time`` as they are.
OUTCOMES: dict[str, Callable[[SweepResult], np.ndarray]] = {
    "converged": lambda r: np.asarray(r.columns["converged"], dtype=float),
    "convergence_time": _time,
    "final_error": _norm,
    "peak_input": _peak,
    "path_length": lambda r: np.asarray(r.columns["path_length"], dtype=float),
    "min_range": lambda r: np.asarray(r.columns["min_range"], dtype=float),
    "end_time": lambda r: np.asarray(r.columns["end_time"], dtype=float),
}


def check_outcome(outcome: Any) -> str:
    if not isinstance(outcome, str) or outcome not in OUTCOMES:
        raise InvalidParameterError(
            f"unknown outcome {outcome!r}: must be one of {', '.join(OUTCOMES)}"
        )
    return outcome


def check_scenario(scenario: Any) -> AnyScenario:
    if not isinstance(scenario, (Scenario, StackScenario)):
        raise InvalidParameterError(
            f"invalid scenario = {scenario!r}: must be an evs.Scenario or an evs.StackScenario"
        )
    return scenario


def check_bounds(name: str, value: Any) -> tuple[float, float]:
    """A pair (low, high) of finite numbers with low < high; errors name the value."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise InvalidParameterError(
            f"invalid bounds of {name}: {value!r}: must be a pair (low, high) of numbers"
        ) from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise InvalidParameterError(f"invalid bounds of {name}: {value!r}: must be finite")
    if lo >= hi:
        raise InvalidParameterError(
            f"invalid bounds of {name}: {value!r}: low = {lo:g} must be < high = {hi:g}"
        )
    return lo, hi


def check_int(name: str, value: Any, lo: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise InvalidParameterError(f"invalid {name} = {value!r}: must be an integer >= {lo}")
    return int(value)


def pose_names(scenario: AnyScenario) -> tuple[str, ...]:
    """The names of the scenario's pose coordinates: x, y, theta (or a spatial stack's six)."""
    return tuple(scenario._layout.pose)


def flat_names(scenario: AnyScenario, gain_shape: tuple[int, ...]) -> dict[str, str]:
    """Every column name a constraint may use, flat (``peak_input_u1``) or whole
    (``peak_input``: every component), mapped to its SweepResult column."""
    res = SweepResult(scenario, empty_columns(1, gain_shape, scenario))  # names only
    names = {n: n for n in res.columns if n not in ("status_code",)}
    names.pop("status", None)
    for flat, _ in res._flat():
        names.setdefault(flat, flat)
    return names


def column_values(res: SweepResult, name: str) -> np.ndarray:
    """A column by its whole or flat name, as (n, components) floats."""
    if name in res.columns:
        col = np.asarray(res.columns[name], dtype=float)
        return col.reshape(len(col), -1)
    flat = dict(res._flat())
    return np.asarray(flat[name], dtype=float).reshape(-1, 1)


def target_of(scenario: AnyScenario) -> np.ndarray:
    """The point a start may face (``heading="target"``): the target, or a stack's first
    landmark."""
    if isinstance(scenario, Scenario):
        return np.asarray(scenario.target, dtype=float)
    return np.asarray(scenario.stack.landmarks[0], dtype=float)[:2]


@dataclass
class Account:
    """The CPU time (all threads of this process) and the wall time of an analysis and of the
    sweeps it ran: the difference is what the analysis adds (sampling, binning, SALib's
    bootstrap, Optuna's sampler), reported in its ``timing``."""

    start: float = field(default_factory=time.process_time)
    wall_start: float = field(default_factory=time.perf_counter)
    sweeps: float = 0.0
    wall_sweeps: float = 0.0
    trajectories: int = 0

    def sweep(self, scenario: AnyScenario, *args: Any, **kwargs: Any) -> SweepResult:
        t, w = time.process_time(), time.perf_counter()
        try:
            res = sweep(scenario, *args, **kwargs)
        finally:
            self.sweeps += time.process_time() - t
            self.wall_sweeps += time.perf_counter() - w
        self.trajectories += len(res)
        return res

    def report(self) -> dict[str, float]:
        total = time.process_time() - self.start
        return {
            "cpu_total_s": total,
            "cpu_sweeps_s": self.sweeps,
            "cpu_overhead_s": total - self.sweeps,
            "overhead_fraction": (total - self.sweeps) / total if total > 0 else 0.0,
            "wall_total_s": time.perf_counter() - self.wall_start,
            "wall_sweeps_s": self.wall_sweeps,
            "trajectories": float(self.trajectories),
        }


def concat(results: list[SweepResult], scenario: AnyScenario, seed: int) -> SweepResult:
    """One SweepResult of several sweeps' rows, renumbered 0..n-1."""
    cols = {k: np.concatenate([r.columns[k] for r in results]) for k in results[0].columns}
    cols["index"] = np.arange(len(cols["index"]), dtype=np.int64)
    records = {}
    offset = 0
    for r in results:
        records.update({offset + i: tr for i, tr in r.records.items()})
        offset += len(r)
    return SweepResult(scenario, cols, seed=seed, records=records)


def save_outputs(
    out: str | os.PathLike[str],
    name: str,
    table: Any,
    meta: Mapping[str, Any],
    figure: Any = None,
    results: Mapping[str, SweepResult] | None = None,
) -> list[Path]:
    """Writes ``NAME.parquet`` (the table), ``NAME.json`` (config and headline), ``NAME.png``
    and each ``results[key]`` as ``KEY.parquet`` into ``out``; returns the paths."""
    d = Path(out)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file in the way, no permission: name the directory
        raise io_error("create the directory", d, exc) from exc
    table = table.replace_schema_metadata({"evs": to_json(dict(meta))})
    write_parquet_atomic(table, d / f"{name}.parquet")
    written = [d / f"{name}.parquet"]
    try:
        (d / f"{name}.json").write_text(to_json(dict(meta), indent=2) + "\n")
    except OSError as exc:
        raise io_error("write", d / f"{name}.json", exc) from exc
    written.append(d / f"{name}.json")
    for key, res in (results or {}).items():
        written.append(res.save(d / f"{key}.parquet"))
    if figure is not None:
        import matplotlib.pyplot as plt

        try:
            figure.savefig(d / f"{name}.png", dpi=110)
        except OSError as exc:
            raise io_error("write", d / f"{name}.png", exc) from exc
        finally:
            plt.close(figure)
        written.append(d / f"{name}.png")
    return written


def progress_bar(enabled: bool, total: int, desc: str) -> Any:
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="", disable=not enabled, leave=False)
