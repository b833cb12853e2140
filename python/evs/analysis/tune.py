"""`evs.tune`: gain design by Optuna, each trial one batch sweep over the same starts."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import EvsError, InvalidParameterError
from ..laws import AdaptiveGain
from ..result import SweepResult
from ..samplers import Annulus, PoseSampler, Sampler, SpatialBox, check_seed
from ..scenario import Scenario
from ..stack import StackScenario
from ._common import (
    Account,
    AnyScenario,
    check_bounds,
    check_confidence,
    check_int,
    check_scenario,
    column_values,
    flat_names,
    need,
    progress_bar,
    save_outputs,
    wilson,
)

if TYPE_CHECKING:
    import pyarrow
    from matplotlib.figure import Figure

#: The parameters of each gain family and their default bounds; positive ones are searched
#: on a log scale. ``diagonal``: K = diag(k1, k2); ``full``: K = [[k11, k12], [k21, k22]]
#: (a trial whose K is not positive definite fails every start); ``adaptive``:
#: `evs.AdaptiveGain` (λ₀ ≥ λ∞ > 0, else the trial fails every start).
GAINS: dict[str, dict[str, tuple[float, float]]] = {
    "diagonal": {"k1": (0.1, 10.0), "k2": (0.1, 10.0)},
    "full": {"k11": (0.1, 10.0), "k22": (0.1, 10.0), "k12": (-2.0, 2.0), "k21": (-2.0, 2.0)},
    "adaptive": {"lambda_0": (0.1, 10.0), "lambda_inf": (0.1, 10.0), "slope_0": (0.1, 100.0)},
}
LINEAR = ("k12", "k21")
OBJECTIVES = ("convergence_rate", "convergence_time")
OPS = {"<=": np.less_equal, ">=": np.greater_equal, "<": np.less, ">": np.greater}


@dataclass
class TuneResult:
    """The outcome of `evs.tune`.

    Attributes
    ----------
    best_params : dict
        The best trial's parameters.
    best_value : float
        Its objective on the tuning starts.
    best_gain : list or dict
        The gain as a `Scenario` takes it (a 2×2 matrix, or an `AdaptiveGain`'s dict).
    history : list of dict
        Every trial: ``trial``, its parameters, ``value``, ``convergence_rate``,
        ``feasible`` (K positive definite / a valid adaptive gain).
    validation : dict
        ``tuned`` and ``baseline`` (the scenario's own gain) on fresh starts: ``n``,
        ``convergence_rate`` with ``_low`` / ``_high`` (Wilson), ``converged``,
        ``mean_convergence_time`` (censored at the duration), ``constraint_violations``.
    results : dict of SweepResult
        The validation sweeps, ``tuned`` and ``baseline``.
    starts : numpy.ndarray
        The ``n`` starts every trial ran (the validation's are disjoint from them).
    config, timing : dict
    """

    best_params: dict[str, float]
    best_value: float
    best_gain: Any
    history: list[dict[str, Any]]
    validation: dict[str, dict[str, Any]]
    results: dict[str, SweepResult]
    scenario: AnyScenario
    objective: str = "convergence_rate"
    config: dict[str, Any] = field(default_factory=dict)
    timing: dict[str, float] = field(default_factory=dict)
    starts: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def table(self) -> pyarrow.Table:
        """The trials, one row each (the `history`)."""
        import pyarrow as pa

        keys = list(self.history[0]) if self.history else ["trial", "value"]
        return pa.table({k: [h.get(k) for h in self.history] for k in keys})

    def headline(self) -> dict[str, Any]:
        return {
            "objective": self.objective,
            "best_params": self.best_params,
            "best_value": self.best_value,
            "best_gain": self.best_gain,
            "trials": len(self.history),
            "validation": self.validation,
        }

    def save(self, out: str | os.PathLike[str]) -> list[Path]:
        """Writes ``tune.parquet`` (the trials), ``tune.json`` (config, best gain, validation,
        timing), ``tune.png`` (`plot`) and the validation sweeps ``tuned.parquet`` and
        ``baseline.parquet``."""
        meta = {"analysis": "tune", "config": self.config, **self.headline()}
        meta["timing"] = self.timing
        meta["scenario"] = self.scenario.to_dict()
        return save_outputs(out, "tune", self.table, meta, self.plot(), self.results)

    def plot(self) -> Figure:
        """The study's history (each trial's objective and the best so far) and the tuned
        gain against the baseline on fresh starts."""
        import matplotlib.pyplot as plt

        fig, (ax, ax_v) = plt.subplots(
            1, 2, figsize=(12, 4.5), layout="constrained", width_ratios=(2, 1)
        )
        t = np.array([h["trial"] for h in self.history])
        v = np.array([h["value"] for h in self.history], dtype=float)
        ok = np.array([h["feasible"] for h in self.history], dtype=bool)
        best = (
            np.maximum.accumulate(v)
            if self.objective == "convergence_rate"
            else (np.minimum.accumulate(v))
        )
        ax.plot(t[ok], v[ok], "o", color="tab:blue", ms=4, label="trial")
        if (~ok).any():
            ax.plot(t[~ok], v[~ok], "x", color="tab:red", ms=5, label="infeasible gain")
        ax.step(t, best, where="post", color="k", label="best so far")
        label = {
            "convergence_rate": "convergence rate (constraints met)",
            "convergence_time": "mean convergence time (s, censored)",
        }[self.objective]
        ax.set(xlabel="trial", ylabel=label, title=f"Gain search ({len(t)} trials)")
        ax.legend(fontsize="small", loc="best")
        ax.grid(True, alpha=0.3)
        names = list(self.validation)
        rate = [self.validation[k]["convergence_rate"] for k in names]
        err = np.array(
            [
                [
                    r - self.validation[k]["convergence_rate_low"]
                    for k, r in zip(names, rate, strict=True)
                ],
                [
                    self.validation[k]["convergence_rate_high"] - r
                    for k, r in zip(names, rate, strict=True)
                ],
            ]
        )
        ax_v.bar(names, rate, yerr=np.maximum(err, 0), capsize=6, color=["tab:green", "tab:gray"])
        n = self.validation[names[0]]["n"]
        conf = float(self.config.get("confidence", 0.95))
        ax_v.set(ylim=(0, 1.05), ylabel=f"convergence rate ({conf:.0%} Wilson)",
                 title=f"Fresh starts (n = {n})")  # fmt: skip
        ax_v.grid(True, axis="y", alpha=0.3)
        return fig


def _constraints(
    scenario: AnyScenario, gain_shape: tuple[int, ...], constraints: Any
) -> list[tuple[str, str, float]]:
    if constraints is None:
        return []
    if not isinstance(constraints, Mapping):
        raise InvalidParameterError(
            f"invalid constraints = {constraints!r}: must map column names to (op, bound),"
            " e.g. {'min_range': ('>=', 0.5)}"
        )
    names = flat_names(scenario, gain_shape)
    out = []
    for col, spec in constraints.items():
        if col not in names:
            raise InvalidParameterError(
                f"constraint on unknown column {col!r}: the columns are {', '.join(names)}"
            )
        try:
            op, bound = spec
            bound = float(bound)
        except (TypeError, ValueError):
            raise InvalidParameterError(
                f"invalid constraint {col} = {spec!r}: must be (op, bound), op one of"
                f" {', '.join(OPS)}"
            ) from None
        if op not in OPS or not math.isfinite(bound):
            raise InvalidParameterError(
                f"invalid constraint {col} = {spec!r}: op must be one of {', '.join(OPS)} and"
                " the bound finite"
            )
        out.append((str(col), str(op), bound))
    return out


def default_starts(scenario: AnyScenario) -> PoseSampler:
    """The start distribution of `tune` without ``initial_poses``: the sweep's samplers,
    spread around the scenario's own start so that it lies inside.

    A `Scenario` or a planar stack: `samplers.Annulus` around the target (a stack's first
    landmark), radius d/2 to 3d/2 for the start's distance d to it (1 m if it is 0), facing
    the target up to ``heading_spread`` = the start's own offset from facing it. A spatial
    stack: `samplers.SpatialBox`, the start's position ± d/4 per axis (d to the first
    landmark; ± 0.25 m if 0), rotations up to max(0.25, the start's rotation angle) rad.
    """
    pose = np.asarray(scenario.initial_pose, dtype=float)
    if isinstance(scenario, Scenario) or scenario.stack.space == "planar":
        target = np.asarray(scenario.target, dtype=float)
        gap = target - pose[:2]
        d = float(np.hypot(*gap)) or 1.0
        offset = abs(float(np.angle(np.exp(1j * (math.atan2(gap[1], gap[0]) - pose[2])))))
        return Annulus(radius=(d / 2, 3 * d / 2), heading_spread=min(math.pi, offset))
    landmark = np.asarray(scenario.stack.landmarks[0], dtype=float)
    h = float(np.linalg.norm(landmark - pose[:3])) / 4 or 0.25
    angle = float(np.linalg.norm(pose[3:]))
    return SpatialBox(
        low=tuple(pose[:3] - h),
        high=tuple(pose[:3] + h),
        rotation_spread=min(math.pi, max(0.25, angle)),
    )


def _score(
    res: SweepResult, constraints: list[tuple[str, str, float]]
) -> tuple[np.ndarray, np.ndarray, int]:
    """Per trajectory: success (converged and every constraint met) and the censored time;
    and how many runs broke a constraint."""
    ok = np.ones(len(res), dtype=bool)
    for col, op, bound in constraints:
        ok &= OPS[op](column_values(res, col), bound).all(axis=1)
    success = np.asarray(res.columns["converged"], dtype=bool) & ok
    t = np.asarray(res.columns["convergence_time"], dtype=float)
    time = np.where(success, t, res.scenario.duration)
    return success, time, int((~ok).sum())


def tune(
    scenario: AnyScenario,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    *,
    gain: str = "diagonal",
    objective: str = "convergence_rate",
    constraints: Mapping[str, tuple[str, float]] | None = None,
    initial_poses: Any = None,
    n: int = 500,
    trials: int = 40,
    sampler: str = "tpe",
    initial: Mapping[str, float] | None = None,
    validate_n: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
    progress: bool = True,
    workers: int | None = None,
) -> TuneResult:
    """Searches a gain that maximises the convergence rate (or minimises the mean convergence
    time) over a start distribution, subject to constraints, with Optuna.

    Every trial is one `evs.sweep` of the same ``n`` starts. A run counts as a success when
    it converged and meets every constraint; ``convergence_time`` averages the convergence
    time with every other run counted as the duration. The best gain and the scenario's own
    gain (the paper's K = I) are then run on ``validate_n`` fresh starts.

    Parameters
    ----------
    scenario : Scenario or StackScenario
        The loop; its gain is the baseline.
    bounds : mapping, optional
        Search bounds of the gain family's parameters (default `GAINS`), a subset allowed:
        the others keep their defaults.
    gain : {"diagonal", "full", "adaptive"}
        K = diag(k1, k2) (a stack: k1 ... one per feature), a full 2×2 K (a `Scenario`
        only), or an `evs.AdaptiveGain`.
    objective : {"convergence_rate", "convergence_time"}
        Maximise the rate of successes, or minimise the censored mean convergence time.
    constraints : mapping, optional
        Column → (op, bound) per trajectory, op in ``<=``, ``>=``, ``<``, ``>``; columns by
        their SweepResult names, whole (``peak_input``: every input) or flat
        (``peak_input_u1``, ``max_abs_bearing``, ``min_range``).
    initial_poses : sampler or array, optional
        The start distribution (default: `default_starts`, around the scenario's start).
        An array needs at least ``n + validate_n`` rows: rows 0..n-1 tune, the next
        ``validate_n`` check, so that the check never reuses a tuning start.
    n : int
        Starts per trial (rows 0..n-1 of the sampler or array).
    trials : int
        Optuna trials (the budget).
    sampler : {"tpe", "cmaes"}
        Optuna's TPE or CMA-ES sampler, seeded.
    initial : mapping, optional
        Parameters of a first trial to enqueue (a gain to start from).
    validate_n : int
        Fresh starts of the comparison (rows n..n+validate_n-1 of the sampler or array).
    confidence : float
        Level of the Wilson intervals of the comparison.
    seed : int
        Fixes the starts, the noise and the search.
    progress : bool
        A tqdm bar over the trials.
    workers : int, optional
        Threads per sweep chunk.

    Returns
    -------
    TuneResult
        ``.best_gain``, ``.validation``, ``.table``, ``.plot()``, ``.save(dir)``.

    Examples
    --------
    >>> import evs
    >>> from evs import samplers
    >>> t = evs.tune(evs.Scenario.paper(), initial_poses=samplers.Annulus(radius=(1, 6)),
    ...              n=32, trials=3, validate_n=32, progress=False)
    >>> sorted(t.validation)
    ['baseline', 'tuned']
    """
    optuna = need("optuna")
    scenario = check_scenario(scenario)
    if gain not in GAINS:
        raise InvalidParameterError(f"invalid gain = {gain!r}: must be one of {', '.join(GAINS)}")
    stack = not isinstance(scenario, Scenario)
    if stack and gain == "full":
        raise InvalidParameterError(
            "gain = 'full' is the 2×2 K of an evs.Scenario; a stack's gain is tuned as"
            " 'diagonal' (k1 ... one per feature) or 'adaptive'"
        )
    if objective not in OBJECTIVES:
        raise InvalidParameterError(
            f"unknown objective {objective!r}: must be one of {', '.join(OBJECTIVES)}"
        )
    if sampler not in ("tpe", "cmaes"):
        raise InvalidParameterError(f"invalid sampler = {sampler!r}: must be 'tpe' or 'cmaes'")
    space = dict(GAINS[gain])
    if isinstance(scenario, StackScenario) and gain == "diagonal":  # one per feature
        space = {f"k{i + 1}": (0.1, 10.0) for i in range(scenario.features)}
    for k, b in (bounds or {}).items():
        if k not in space:
            raise InvalidParameterError(
                f"unknown gain parameter {k!r} of gain = {gain!r}: the parameters are"
                f" {', '.join(space)}"
            )
        lo, hi = check_bounds(str(k), b)
        if k not in LINEAR and lo <= 0:
            raise InvalidParameterError(f"invalid bounds of {k}: {list(b)!r}: must be > 0")
        space[k] = (lo, hi)
    for k, v in (initial or {}).items():
        if k not in space:
            raise InvalidParameterError(
                f"unknown gain parameter {k!r} in initial: the parameters are {', '.join(space)}"
            )
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InvalidParameterError(f"invalid initial {k} = {v!r}: must be a number")
        if not space[k][0] <= float(v) <= space[k][1]:
            raise InvalidParameterError(f"invalid initial {k} = {v!r}: outside {list(space[k])}")
    n = check_int("n", n)
    trials = check_int("trials", trials)
    validate_n = check_int("validate_n", validate_n)
    conf = check_confidence(confidence)
    seed = check_seed(seed)
    gain_shape = (len(space),) if gain == "diagonal" else (2, 2)
    cons = _constraints(scenario, gain_shape, constraints)

    source: Any = default_starts(scenario) if initial_poses is None else initial_poses
    if isinstance(source, Sampler):
        origin: Any = source.fingerprint()
    else:
        try:
            source = np.asarray(source, dtype=float)
        except (TypeError, ValueError):
            raise InvalidParameterError(
                f"invalid initial_poses = {initial_poses!r}: must be a pose sampler or an"
                " array of pose rows"
            ) from None
        if source.ndim != 2 or len(source) < n + validate_n:
            raise InvalidParameterError(
                f"invalid initial_poses: an array of shape {source.shape} must have at least"
                f" n + validate_n = {n} + {validate_n} = {n + validate_n} rows (rows 0..{n - 1}"
                " tune, the rest give the fresh starts of the check); pass fewer n or"
                " validate_n, or a sampler"
            )
        origin = {"array": list(source.shape)}

    def rows(a: int, b: int) -> np.ndarray:
        """Rows [a, b) of the starts: the check's (a = n) never overlap the trials'."""
        if isinstance(source, Sampler):
            return source.draw(seed, a, b, scenario)  # type: ignore[arg-type]
        return np.array(source[a:b])

    def make(params: Mapping[str, float]) -> tuple[AnyScenario, np.ndarray | None] | None:
        """The scenario and gain rows of a parameter set, None if the gain is invalid."""
        if gain == "adaptive":
            try:
                return scenario.replace(gain=AdaptiveGain(**params)), None
            except EvsError:
                return None
        if gain == "diagonal":
            return scenario, np.array([params[k] for k in space])
        k = np.array([[params["k11"], params["k12"]], [params["k21"], params["k22"]]])
        if np.linalg.eigvalsh(0.5 * (k + k.T)).min() <= 0:  # xᵀKx > 0 fails
            return None
        return scenario, k

    account = Account()
    maximise = objective == "convergence_rate"
    starts = rows(0, n)
    history: list[dict[str, Any]] = []

    def run(sc: AnyScenario, g: np.ndarray | None, poses: np.ndarray) -> SweepResult:
        gains = None if g is None else np.repeat(g[None], len(poses), axis=0)
        return account.sweep(sc, poses, gains, seed=seed, progress=False, workers=workers)

    def objective_fn(trial: Any) -> float:
        params = {
            k: trial.suggest_float(k, lo, hi, log=k not in LINEAR) for k, (lo, hi) in space.items()
        }
        made = make(params)
        if made is None:  # an invalid gain fails every start
            rate, feasible = 0.0, False
            value = 0.0 if maximise else scenario.duration
        else:
            success, t, _ = _score(run(made[0], made[1], starts), cons)
            rate, feasible = float(success.mean()), True
            value = rate if objective == "convergence_rate" else float(t.mean())
        history.append(
            {
                "trial": trial.number,
                **params,
                "value": value,
                "convergence_rate": rate,
                "feasible": feasible,
            }
        )
        values = [h["value"] for h in history]
        bar.update(1)
        bar.set_postfix(best=f"{max(values) if maximise else min(values):.4g}")
        return value

    if sampler == "cmaes":
        need("cmaes")  # Optuna's CMA-ES sampler runs on the cmaes package
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    smp = (
        optuna.samplers.TPESampler(seed=seed)
        if sampler == "tpe"
        else optuna.samplers.CmaEsSampler(seed=seed)
    )
    study = optuna.create_study(
        direction="maximize" if objective == "convergence_rate" else "minimize", sampler=smp
    )
    if initial:
        study.enqueue_trial({k: float(v) for k, v in initial.items()})
    bar = progress_bar(progress, trials, "tune")
    try:
        study.optimize(objective_fn, n_trials=trials)
    finally:
        bar.close()
    best = {k: float(v) for k, v in study.best_params.items()}
    made = make(best)
    if made is None:
        raise EvsError(f"no trial of the {trials} found a valid gain in {space}: widen the bounds")
    tuned_sc, tuned_g = made
    best_gain: Any
    if tuned_g is None:  # an adaptive gain: its parameters
        assert isinstance(tuned_sc.gain, AdaptiveGain)
        best_gain = tuned_sc.gain.to_dict()
    else:
        best_gain = (np.diag(tuned_g) if tuned_g.ndim == 1 else tuned_g).tolist()
    baseline_gain = (
        np.asarray(scenario.gain_matrix).tolist()
        if isinstance(scenario, Scenario)
        else scenario.to_dict()["gain"]
    )
    fresh = rows(n, n + validate_n)
    results = {"tuned": run(tuned_sc, tuned_g, fresh), "baseline": run(scenario, None, fresh)}
    validation = {}
    for name, res in results.items():
        success, t, broke = _score(res, cons)
        low, high = wilson(success.sum(), len(res), conf)
        validation[name] = {
            "gain": best_gain if name == "tuned" else baseline_gain,
            "n": len(res),
            "converged": int(success.sum()),
            "convergence_rate": float(success.mean()),
            "convergence_rate_low": float(low),
            "convergence_rate_high": float(high),
            "mean_convergence_time": float(t.mean()),
            "constraint_violations": broke,
        }
    config = {
        "gain": gain,
        "bounds": {k: list(b) for k, b in space.items()},
        "objective": objective,
        "constraints": {c: [op, b] for c, op, b in cons},
        "n": n,
        "trials": trials,
        "sampler": sampler,
        "initial": dict(initial or {}),
        "validate_n": validate_n,
        "initial_poses": origin,
        "confidence": conf,
        "seed": seed,
    }
    return TuneResult(
        best_params=best,
        best_value=float(study.best_value),
        best_gain=best_gain,
        history=history,
        validation=validation,
        results=results,
        scenario=scenario,
        objective=objective,
        config=config,
        timing=account.report(),
        starts=starts,
    )


__all__ = ["GAINS", "OBJECTIVES", "TuneResult", "default_starts", "tune"]
