"""`evs.sensitivity`: Sobol indices (first order and total, with intervals) of an outcome with
respect to chosen inputs, by SALib's sampling and ``analyze.sobol``."""

from __future__ import annotations

import dataclasses
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import EvsError, InvalidParameterError
from ..realism import PARTS, Barrier
from ..samplers import Sampler, check_seed
from ..scenario import Scenario
from ._common import (
    OUTCOMES,
    Account,
    AnyScenario,
    check_bounds,
    check_confidence,
    check_int,
    check_outcome,
    check_scenario,
    need,
    pose_names,
    progress_bar,
    save_outputs,
)

if TYPE_CHECKING:
    import pyarrow
    from matplotlib.figure import Figure

#: The part classes of a scenario by their key, for the defaults of dotted inputs.
_PART_CLASSES: dict[str, Any] = {cls.key: cls for cls in PARTS}
_PART_CLASSES[Barrier.key] = Barrier


@dataclass
class SensitivityResult:
    """Sobol indices of `evs.sensitivity`.

    Attributes
    ----------
    inputs : dict
        Each input's bounds, in the order of the indices.
    outcome : str
        The outcome analysed (a key of `evs.analysis.OUTCOMES`).
    S1, S1_conf, ST, ST_conf : numpy.ndarray
        First-order and total indices and the half-widths of their intervals (SALib's
        bootstrap at ``confidence``).
    X : numpy.ndarray
        The sample, (rows, inputs).
    Y : numpy.ndarray
        The outcome of each row: the mean over its ``starts_per_sample`` trajectories.
    config, timing : dict
        The arguments and the CPU time of the analysis and of its sweeps.
    """

    inputs: dict[str, tuple[float, float]]
    outcome: str
    S1: np.ndarray
    S1_conf: np.ndarray
    ST: np.ndarray
    ST_conf: np.ndarray
    X: np.ndarray
    Y: np.ndarray
    scenario: AnyScenario
    confidence: float = 0.95
    config: dict[str, Any] = field(default_factory=dict)
    timing: dict[str, float] = field(default_factory=dict)

    @property
    def table(self) -> pyarrow.Table:
        """One row per input: ``input``, ``low``, ``high``, ``S1``, ``S1_conf``, ``S1_low``,
        ``S1_high``, ``ST``, ``ST_conf``, ``ST_low``, ``ST_high``."""
        import pyarrow as pa

        lows = [b[0] for b in self.inputs.values()]
        highs = [b[1] for b in self.inputs.values()]
        return pa.table(
            {
                "input": list(self.inputs),
                "low": lows,
                "high": highs,
                "S1": self.S1,
                "S1_conf": self.S1_conf,
                "S1_low": self.S1 - self.S1_conf,
                "S1_high": self.S1 + self.S1_conf,
                "ST": self.ST,
                "ST_conf": self.ST_conf,
                "ST_low": self.ST - self.ST_conf,
                "ST_high": self.ST + self.ST_conf,
            }
        )

    def headline(self) -> dict[str, Any]:
        names = list(self.inputs)
        top = int(np.nanargmax(self.ST)) if np.isfinite(self.ST).any() else None
        return {
            "outcome": self.outcome,
            "rows": len(self.Y),
            "outcome_mean": float(np.mean(self.Y)),
            "outcome_std": float(np.std(self.Y)),
            "largest_total": names[top] if top is not None else None,
            "largest_total_ST": float(self.ST[top]) if top is not None else None,
            "indices": {
                n: {"S1": float(a), "S1_conf": float(b), "ST": float(c), "ST_conf": float(d)}
                for n, a, b, c, d in zip(
                    names, self.S1, self.S1_conf, self.ST, self.ST_conf, strict=True
                )
            },
        }

    def save(self, out: str | os.PathLike[str]) -> list[Path]:
        """Writes ``sensitivity.parquet`` (`table`), ``sensitivity.json`` (config, indices,
        timing), ``sensitivity.png`` (`plot`) and ``samples.parquet`` (X and Y)."""
        import pyarrow as pa

        from .._files import write_parquet_atomic

        meta = {"analysis": "sensitivity", "config": self.config, **self.headline()}
        meta["timing"] = self.timing
        meta["scenario"] = self.scenario.to_dict()
        paths = save_outputs(out, "sensitivity", self.table, meta, self.plot())
        cols = {n: self.X[:, j] for j, n in enumerate(self.inputs)}
        cols[self.outcome] = self.Y
        write_parquet_atomic(pa.table(cols), Path(out) / "samples.parquet")
        return [*paths, Path(out) / "samples.parquet"]

    def plot(self) -> Figure:
        """Bars of the first-order and total indices, with their intervals."""
        import matplotlib.pyplot as plt

        names = list(self.inputs)
        fig, ax = plt.subplots(figsize=(max(6.0, 1.3 * len(names) + 2), 4.5), layout="constrained")
        x = np.arange(len(names))
        ax.bar(x - 0.2, self.S1, 0.4, yerr=self.S1_conf, capsize=4, label="first order $S_1$")
        ax.bar(x + 0.2, self.ST, 0.4, yerr=self.ST_conf, capsize=4, label="total $S_T$")
        ax.set_xticks(x, names, rotation=20, ha="right")
        ax.axhline(0, color="k", lw=0.6)
        ax.set(
            ylabel=f"Sobol index ({self.confidence:.0%} interval)",
            title=f"Sensitivity of {self.outcome} ({len(self.Y)} samples)",
            ylim=self._ylim(),
        )
        ax.legend(loc="upper right", fontsize="small")
        ax.grid(True, axis="y", alpha=0.3)
        return fig

    def _ylim(self) -> tuple[float, float]:
        """From below the lowest interval (S1 or ST, minus its conf) to above the highest."""
        low = np.concatenate([self.S1 - self.S1_conf, self.ST - self.ST_conf])
        high = np.concatenate([self.S1 + self.S1_conf, self.ST + self.ST_conf])
        with warnings.catch_warnings():  # an index that is NaN throughout (no input matters)
            warnings.simplefilter("ignore", RuntimeWarning)
            lo, hi = float(np.nanmin(low, initial=0)), float(np.nanmax(high, initial=1))
        return min(-0.05, lo - 0.05), max(1.1, hi + 0.05)


def _per_row(scenario: AnyScenario) -> dict[str, tuple[str, int]]:
    """The inputs a sweep takes per trajectory, by their flat column names: the start's
    coordinates (``initial_pose_x``, ...) and, for the 2×2 loop, the diagonal gain
    (``gain_k1``, ``gain_k2``)."""
    out = {f"initial_pose_{c}": ("pose", j) for j, c in enumerate(pose_names(scenario))}
    if isinstance(scenario, Scenario) and not scenario.runs_as_stack:
        out.update({"gain_k1": ("gain", 0), "gain_k2": ("gain", 1)})
    return out


def _set(d: dict[str, Any], dotted: str, value: Any) -> None:
    """Sets the dotted key of a scenario's dict (``calibration.focal_mm``), creating a part
    that was not given."""
    *path, key = dotted.split(".")
    for p in path:
        if d.get(p) is None:
            d[p] = {}
        d = d[p]
        if not isinstance(d, dict):
            raise InvalidParameterError(f"unknown input {dotted!r}: {p!r} is not a table")
    d[key] = value


def _is_int(d: dict[str, Any], dotted: str) -> bool:
    """Whether a dotted field takes integers (``timing.latency``): by its current value, or the
    default of its part."""
    *path, key = dotted.split(".")
    cur: Any = d
    for p in path:
        cur = cur.get(p) if isinstance(cur, dict) else None
    if isinstance(cur, dict) and key in cur:
        v = cur[key]
        return isinstance(v, int) and not isinstance(v, bool)
    if len(path) == 1 and path[0] in _PART_CLASSES:
        for f in dataclasses.fields(_PART_CLASSES[path[0]]):
            if f.name == key:
                return isinstance(f.default, int) and not isinstance(f.default, bool)
    return False


def _with(scenario: AnyScenario, values: Mapping[str, float], ints: set[str]) -> AnyScenario:
    d = scenario.to_dict()
    for k, v in values.items():
        _set(d, k, round(v) if k in ints else float(v))
    return type(scenario).from_dict(d)


def _rows(value: Any, m: int, seed: int, scenario: AnyScenario, name: str) -> np.ndarray | None:
    if value is None:
        return None
    if isinstance(value, Sampler):
        rows: np.ndarray = value.sample(m, seed, scenario)  # type: ignore[arg-type]
        # A gain sampler's rows as this loop takes them (a stack: scalars from isotropic K).
        return scenario._sampled_gains(rows, value) if name == "gains" else rows
    rows = np.asarray(value, dtype=float)
    if len(rows) != m:
        raise InvalidParameterError(
            f"invalid {name}: {len(rows)} rows, but starts_per_sample = {m}"
        )
    return rows


def sensitivity(
    scenario: AnyScenario,
    inputs: Mapping[str, tuple[float, float]],
    outcome: str = "converged",
    *,
    n: int = 64,
    initial_poses: Any = None,
    gains: Any = None,
    starts_per_sample: int = 16,
    sampling: str = "sobol",
    confidence: float = 0.95,
    num_resamples: int = 200,
    seed: int = 0,
    progress: bool = True,
    workers: int | None = None,
) -> SensitivityResult:
    """Sobol indices of an outcome with respect to chosen inputs (SALib).

    Each row of SALib's sample (``n × (inputs + 2)`` rows) sets the inputs; its outcome is the
    mean over ``starts_per_sample`` trajectories whose starts and gains are the same for every
    row (common random numbers). The real loop's noise is not common: each trajectory of a
    sweep draws its own stream ``(seed, index in the sweep)``, so in a noisy scenario the
    noise adds to the rows' variance (reproducibly). Rows that share the scenario-level inputs
    run in one `evs.sweep` (all rows at once when every input is a start coordinate or a
    gain).

    Parameters
    ----------
    scenario : Scenario or StackScenario
        The nominal loop: every input not named keeps its value.
    inputs : mapping
        Input name → (low, high), sampled uniformly. Names: a start coordinate or a gain entry
        by its column name (``initial_pose_x``, ``initial_pose_theta``, ``gain_k1``,
        ``gain_k2``), or a scenario field by its dotted key as in the TOML file
        (``calibration.focal_mm``, ``sonar.range_noise``, ``timing.latency``,
        ``camera.pixel_noise``, ``tolerance``; integer fields are rounded).
    outcome : str
        One of `evs.analysis.OUTCOMES`: ``converged``, ``convergence_time``,
        ``final_error``, ``peak_input``, ``path_length``, ``min_range``, ``end_time``.
    n : int
        SALib's base sample size (``sampling="sobol"``: a power of 2).
    initial_poses, gains : sampler or array, optional
        The ``starts_per_sample`` starts and gains of every row (default: the scenario's).
    starts_per_sample : int
        Trajectories averaged per row.
    sampling : {"sobol", "saltelli"}
        SALib's ``sample.sobol`` (scrambled Sobol, the default) or ``sample.saltelli``.
    confidence : float
        Level of the bootstrap intervals.
    num_resamples : int
        Bootstrap resamples of ``analyze.sobol``.
    seed : int
        Fixes the sample, the starts, the noise and the bootstrap.
    progress : bool
        A tqdm bar over the sweeps.
    workers : int, optional
        Threads per sweep chunk.

    Returns
    -------
    SensitivityResult
        ``.S1``, ``.ST`` (with ``_conf``), ``.table``, ``.plot()``, ``.save(dir)``.

    Examples
    --------
    >>> import evs
    >>> from evs import samplers
    >>> r = evs.sensitivity(evs.Scenario.paper(), {"gain_k1": (0.5, 2.0), "gain_k2": (0.5, 2.0)},
    ...                     "convergence_time", n=32, starts_per_sample=1, progress=False)
    >>> sorted(r.inputs)
    ['gain_k1', 'gain_k2']
    """
    salib_sample = need("SALib.sample.sobol")
    salib_analyze = need("SALib.analyze.sobol")
    scenario = check_scenario(scenario)
    outcome = check_outcome(outcome)
    if not isinstance(inputs, Mapping) or not inputs:
        raise InvalidParameterError(
            f"invalid inputs = {inputs!r}: must map input names to (low, high) bounds"
        )
    n = check_int("n", n, 2)
    m = check_int("starts_per_sample", starts_per_sample)
    num_resamples = check_int("num_resamples", num_resamples)
    conf = check_confidence(confidence)
    seed = check_seed(seed)
    if sampling not in ("sobol", "saltelli"):
        raise InvalidParameterError(
            f"invalid sampling = {sampling!r}: must be 'sobol' or 'saltelli'"
        )
    if sampling == "sobol" and n & (n - 1):
        raise InvalidParameterError(f"invalid n = {n}: Sobol sampling needs a power of 2")
    per_row = _per_row(scenario)
    bounds = {str(k): check_bounds(str(k), b) for k, b in inputs.items()}
    level = [k for k in bounds if k not in per_row]
    d0 = scenario.to_dict()
    ints = {k for k in level if _is_int(d0, k)}
    for k in level:  # an unknown input is named before any work
        if k.startswith(("initial_pose", "gain_")) and "." not in k:
            raise InvalidParameterError(
                f"unknown input {k!r}: the per-trajectory inputs are {', '.join(per_row)}"
            )
        try:
            _with(scenario, {k: bounds[k][0]}, ints)
        except (EvsError, TypeError, KeyError) as exc:
            raise InvalidParameterError(f"unknown or invalid input {k!r}: {exc}") from None
    problem = {"num_vars": len(bounds), "names": list(bounds), "bounds": list(bounds.values())}
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", category=FutureWarning)
        if sampling == "sobol":
            X = salib_sample.sample(problem, n, calc_second_order=False, seed=seed)
        else:
            X = need("SALib.sample.saltelli").sample(problem, n, calc_second_order=False, seed=seed)
    X = np.asarray(X, dtype=float)
    rows = len(X)
    base_poses = _rows(initial_poses, m, seed, scenario, "initial_poses")
    if base_poses is None:
        base_poses = np.tile(np.asarray(scenario.initial_pose, dtype=float), (m, 1))
    base_gains = _rows(gains, m, seed, scenario, "gains")
    gain_cols = [per_row[k][1] for k in bounds if k in per_row and per_row[k][0] == "gain"]
    if gain_cols and base_gains is None:
        assert isinstance(scenario, Scenario)  # gain_k inputs are the 2×2 loop's
        base_gains = np.tile(np.diag(np.asarray(scenario.gain_matrix)), (m, 1))
    if base_gains is not None and gain_cols and base_gains.ndim != 2:
        raise InvalidParameterError("gain_k1 and gain_k2 inputs need diagonal gains (n, 2)")

    def trajectories(sel: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The poses and gains of rows ``sel``: m trajectories per row, inputs applied."""
        poses = np.tile(base_poses, (len(sel), 1))
        g = None if base_gains is None else np.concatenate([base_gains] * len(sel))
        for j, k in enumerate(bounds):
            if k not in per_row:
                continue
            kind, col = per_row[k]
            target = poses if kind == "pose" else g
            assert target is not None
            target[:, col] = np.repeat(X[sel, j], m)
        return poses, g

    account = Account()
    Y = np.empty(rows)
    groups: dict[tuple[float, ...], list[int]] = {}
    level_j = [list(bounds).index(k) for k in level]
    for r in range(rows):
        key = tuple(
            float(round(X[r, j])) if k in ints else float(X[r, j])
            for j, k in zip(level_j, level, strict=True)
        )
        groups.setdefault(key, []).append(r)
    one = len(groups) == 1
    bar = progress_bar(progress and not one, len(groups), "sensitivity")
    try:
        for key, members in groups.items():
            sel = np.asarray(members)
            sc = _with(scenario, dict(zip(level, key, strict=True)), ints) if level else scenario
            poses, g = trajectories(sel)
            res = account.sweep(sc, poses, g, seed=seed, progress=progress and one, workers=workers)
            y = OUTCOMES[outcome](res).reshape(len(sel), m)
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", category=RuntimeWarning)
                Y[sel] = np.nanmean(y, axis=1)
            bar.update(1)
    finally:
        bar.close()
    if not np.isfinite(Y).all():
        raise InvalidParameterError(
            f"outcome {outcome!r} is undefined for {int((~np.isfinite(Y)).sum())} rows (every"
            " trajectory of the row started outside the domain): narrow the inputs' bounds"
        )
    if np.var(Y) == 0:
        warnings.warn(
            f"outcome {outcome!r} is the same ({Y[0]:g}) in every row: no input matters, the"
            " indices are undefined (NaN)",
            RuntimeWarning,
            stacklevel=2,
        )
        nan = np.full(len(bounds), np.nan)
        S: dict[str, np.ndarray] = {"S1": nan, "S1_conf": nan, "ST": nan, "ST_conf": nan}
    else:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=RuntimeWarning)
            S = salib_analyze.analyze(
                problem,
                Y,
                calc_second_order=False,
                num_resamples=num_resamples,
                conf_level=conf,
                print_to_console=False,
                # SALib seeds its bootstrap only for a truthy seed (`if seed:`): 0 would
                # leave the intervals unseeded. A nonzero seed derived from ours fixes them.
                seed=int(np.random.SeedSequence([seed, 0x5A1B]).generate_state(1)[0]) or 1,
            )
    config = {
        "inputs": {k: list(b) for k, b in bounds.items()},
        "outcome": outcome,
        "n": n,
        "starts_per_sample": m,
        "sampling": sampling,
        "confidence": conf,
        "num_resamples": num_resamples,
        "seed": seed,
        "sweeps": len(groups),
    }
    return SensitivityResult(
        inputs=bounds,
        outcome=outcome,
        S1=np.asarray(S["S1"], dtype=float),
        S1_conf=np.asarray(S["S1_conf"], dtype=float),
        ST=np.asarray(S["ST"], dtype=float),
        ST_conf=np.asarray(S["ST_conf"], dtype=float),
        X=X,
        Y=Y,
        scenario=scenario,
        confidence=conf,
        config=config,
        timing=account.report(),
    )


__all__ = ["SensitivityResult", "sensitivity"]
