"""`evs.basin`: the basin of attraction of one law and gain in two pose coordinates, per cell
with a Wilson interval, refined near its boundary."""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._schema import STATUSES
from ..errors import InvalidParameterError
from ..result import STATUS_COLORS, SweepResult
from ._common import (
    Account,
    AnyScenario,
    check_bounds,
    check_confidence,
    check_int,
    check_scenario,
    concat,
    pose_names,
    save_outputs,
    target_of,
    wilson,
    z_value,
)

if TYPE_CHECKING:
    import pyarrow
    from matplotlib.figure import Figure

#: Coordinates measured in metres: a basin in two of them is drawn to scale.
LENGTHS = ("x", "y", "z")


@dataclass
class BasinResult:
    """The basin of `evs.basin`: per-cell counts of every status, with their intervals.

    Attributes
    ----------
    scenario : Scenario or StackScenario
        The law, gain and loop that were run.
    coordinates : (str, str)
        The two pose coordinates of the map (``x``, ``y``, ``theta``, ...).
    bounds : ((float, float), (float, float))
        Their ranges.
    counts : numpy.ndarray
        (nx, ny, len(evs.STATUSES)) trajectories of each status per cell.
    result : SweepResult
        Every trajectory that was run (all rounds), with ``records`` the sample paths.
    cell : numpy.ndarray
        (n,) flat cell index (``i * ny + j``) of each row of ``result``.
    rounds : int
        Sweeps run: 1 plus the refinement rounds.
    config : dict
        The arguments, JSON-able (written by `save`).
    timing : dict
        CPU time of the analysis and of its sweeps (``cpu_overhead_s``: the difference).
    """

    scenario: AnyScenario
    coordinates: tuple[str, str]
    bounds: tuple[tuple[float, float], tuple[float, float]]
    counts: np.ndarray
    result: SweepResult
    cell: np.ndarray
    rounds: int
    confidence: float = 0.95
    config: dict[str, Any] = field(default_factory=dict)
    timing: dict[str, float] = field(default_factory=dict)

    @property
    def cells(self) -> tuple[int, int]:
        return int(self.counts.shape[0]), int(self.counts.shape[1])

    @property
    def n(self) -> np.ndarray:
        """(nx, ny) trajectories per cell."""
        out: np.ndarray = self.counts.sum(axis=-1)
        return out

    def rate(self, status: str = "converged") -> np.ndarray:
        """(nx, ny) fraction of a cell's trajectories with this status (NaN: an empty cell)."""
        k = self.counts[..., _code(status)]
        with np.errstate(invalid="ignore", divide="ignore"):
            out: np.ndarray = np.where(self.n > 0, k / np.maximum(self.n, 1), np.nan)
        return out

    def interval(self, status: str = "converged") -> tuple[np.ndarray, np.ndarray]:
        """(nx, ny) Wilson bounds of `rate` at the result's confidence."""
        return wilson(self.counts[..., _code(status)], self.n, self.confidence)

    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        (x0, x1), (y0, y1) = self.bounds
        nx, ny = self.cells
        return np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1)

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        ex, ey = self.edges()
        return 0.5 * (ex[1:] + ex[:-1]), 0.5 * (ey[1:] + ey[:-1])

    def area(self) -> dict[str, float]:
        """The basin's area (in the units of the two coordinates, m² for x and y) and its
        fraction of the box, with an interval.

        The estimate is stratified by cell, ``Σ A_c k_c / n_c`` over the non-empty cells; its
        interval is normal, with each cell's variance taken at the Agresti–Coull estimate
        ``p̃ = (k + z²/2) / (n + z²)`` (so that a cell whose few runs all agree still counts
        as uncertain)."""
        z = z_value(self.confidence)
        n, k = self.n.astype(float), self.counts[..., 0].astype(float)
        full = n > 0
        w = full / max(full.sum(), 1)
        frac = float(np.sum(w * np.where(full, k / np.maximum(n, 1), 0.0)))
        nt = n + z * z
        pt = (k + z * z / 2) / nt
        sd = math.sqrt(float(np.sum(w * w * pt * (1 - pt) / nt)))
        (x0, x1), (y0, y1) = self.bounds
        box = (x1 - x0) * (y1 - y0) * float(full.mean())
        lo, hi = max(0.0, frac - z * sd), min(1.0, frac + z * sd)
        return {
            "area": frac * box,
            "area_low": lo * box,
            "area_high": hi * box,
            "fraction": frac,
            "fraction_low": lo,
            "fraction_high": hi,
            "box_area": box,
        }

    @property
    def table(self) -> pyarrow.Table:
        """One row per cell: its centre (named by the coordinates), ``n``, the count of each
        status (named as `evs.STATUSES`), ``convergence_rate`` with ``convergence_rate_low``
        and ``_high``, and ``<status>_rate`` (``_low``, ``_high``) of each failure status."""
        import pyarrow as pa

        cx, cy = self.centres()
        gx, gy = np.meshgrid(cx, cy, indexing="ij")
        cols: dict[str, np.ndarray] = {
            self.coordinates[0]: gx.ravel(),
            self.coordinates[1]: gy.ravel(),
            "n": self.n.ravel(),
        }
        for code, name in enumerate(STATUSES):
            cols[name] = self.counts[..., code].ravel()
        for name in STATUSES:
            key = "convergence_rate" if name == "converged" else f"{name}_rate"
            lo, hi = self.interval(name)
            cols[key] = self.rate(name).ravel()
            cols[f"{key}_low"], cols[f"{key}_high"] = lo.ravel(), hi.ravel()
        return pa.table(cols)

    def headline(self) -> dict[str, Any]:
        """The numbers `save` writes to ``basin.json`` besides the config.

        ``convergence_rate`` (with ``_low`` and ``_high``) is the share of the box from which
        a start converges, the stratified ``fraction`` of `area`: the refinement runs more
        starts near the boundary, so the share of all runs that converged
        (``converged_runs / trajectories``) is no estimate of it."""
        a = self.area()
        return {
            "coordinates": list(self.coordinates),
            "cells": list(self.cells),
            "trajectories": len(self.result),
            "converged_runs": int(np.sum(self.result.columns["converged"])),
            "rounds": self.rounds,
            "confidence": self.confidence,
            "convergence_rate": a["fraction"],
            "convergence_rate_low": a["fraction_low"],
            "convergence_rate_high": a["fraction_high"],
            **a,
            "max_interval_width": float(np.max(np.subtract(*self.interval()[::-1]))),
        }

    def save(self, out: str | os.PathLike[str]) -> list[Path]:
        """Writes ``basin.parquet`` (`table`), ``basin.json`` (config, headline, timing),
        ``basin.png`` (`plot`) and ``results.parquet`` (every trajectory) into ``out``."""
        meta = {"analysis": "basin", "config": self.config, **self.headline()}
        meta["timing"] = self.timing
        meta["scenario"] = self.scenario.to_dict()
        return save_outputs(out, "basin", self.table, meta, self.plot(), {"results": self.result})

    def plot(self) -> Figure:
        """The basin: P(converged) per cell with its p = ½ contour, the target, the goal and
        the sample paths (left); the width of each cell's Wilson interval (right). The legend
        sits below the map, off the data."""
        import matplotlib
        import matplotlib.pyplot as plt

        fig, (ax, ax_u) = plt.subplots(1, 2, figsize=(13, 6), constrained_layout=True)
        ex, ey = self.edges()
        rate = np.ma.masked_invalid(self.rate().T)
        cmap = matplotlib.colormaps["RdYlGn"].with_extremes(bad="0.85")
        mesh = ax.pcolormesh(ex, ey, rate, cmap=cmap, vmin=0, vmax=1, rasterized=True)
        fig.colorbar(mesh, ax=ax, label="P(converged) per cell")
        cx, cy = self.centres()
        if min(self.cells) > 1 and np.nanmin(rate) < 0.5 < np.nanmax(rate):
            ax.contour(cx, cy, rate.filled(np.nan), levels=[0.5], colors="k", linewidths=1)
            ax.plot([], [], "k-", lw=1, label="P(converged) = ½")
        c0, c1 = self.coordinates
        planar = (c0, c1) == ("x", "y")
        if planar:
            self.scenario._draw_goal(ax)
            for i, tr in sorted(self.result.records.items()):
                p = np.asarray(tr.pose)
                colour = STATUS_COLORS[str(self.result.status[i])]
                ax.plot(p[:, 0], p[:, 1], "-", color="k", lw=1.6)
                ax.plot(p[:, 0], p[:, 1], "-", color=colour, lw=0.9)
                ax.plot(p[0, 0], p[0, 1], "o", mfc="w", mec="k", ms=5)
            if self.result.records:
                ax.plot([], [], "o-", color="k", mfc="w", lw=1, ms=5, label="sample paths")
        area = self.area()
        unit = " m²" if planar else ""
        ax.set(
            xlabel=_label(c0),
            ylabel=_label(c1),
            xlim=(ex[0], ex[-1]),
            ylim=(ey[0], ey[-1]),
            title=(
                f"Basin of attraction: area {area['area']:.3g}{unit} "
                f"[{area['area_low']:.3g}, {area['area_high']:.3g}]"
            ),
        )
        if all(c in LENGTHS for c in (c0, c1)):
            ax.set_aspect("equal")
        handles, _ = ax.get_legend_handles_labels()
        if handles:
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=4, fontsize="small")
        lo, hi = self.interval()
        width = np.ma.masked_where(self.n.T == 0, (hi - lo).T)
        mesh_u = ax_u.pcolormesh(ex, ey, width, cmap="magma_r", vmin=0, vmax=1, rasterized=True)
        fig.colorbar(mesh_u, ax=ax_u, label=f"{self.confidence:.0%} Wilson interval width")
        n = self.n
        ax_u.set(
            xlabel=_label(c0),
            ylabel=_label(c1),
            title=f"Uncertainty ({n.min()}–{n.max()} runs per cell, {len(self.result)} in all)",
        )
        if all(c in LENGTHS for c in (c0, c1)):
            ax_u.set_aspect("equal")
        return fig


def _pick_paths(res: SweepResult, paths: int) -> dict[int, Any]:
    """Up to ``paths`` of the recorded runs: converged and failed ones in turn, skipping runs
    that ended at their start (nothing to draw)."""
    ok = [i for i in res.records if res.columns["converged"][i]]
    bad = [i for i in res.records if not res.columns["converged"][i] and res.samples[i] > 2]
    keep: list[int] = []
    while len(keep) < paths and (ok or bad):
        for group in (ok, bad):
            if group and len(keep) < paths:
                keep.append(group.pop(0))
    return {i: res.records[i] for i in sorted(keep)}


def _label(c: str) -> str:
    return f"{c} (m)" if c in LENGTHS else (f"{c} (rad)" if c.startswith(("theta", "r")) else c)


def _code(status: str) -> int:
    if status not in STATUSES:
        raise InvalidParameterError(
            f"unknown status {status!r}: must be one of {', '.join(STATUSES)}"
        )
    return STATUSES.index(status)


def _axes_of(scenario: AnyScenario, axes: Any) -> dict[str, tuple[float, float]]:
    names = pose_names(scenario)
    if not isinstance(axes, Mapping) or len(axes) != 2:
        raise InvalidParameterError(
            f"invalid axes = {axes!r}: must map two pose coordinates (of {', '.join(names)})"
            " to their bounds, e.g. {'x': (-4, 12), 'y': (-5, 11)}"
        )
    out = {}
    for c, b in axes.items():
        out[_coordinate(names, c)] = check_bounds(str(c), b)
    return out


def _coordinate(names: tuple[str, ...], c: Any) -> str:
    if c not in names:
        raise InvalidParameterError(
            f"unknown coordinate {c!r}: the pose coordinates are {', '.join(names)}"
        )
    return str(c)


def _pair(name: str, value: Any) -> tuple[int, int]:
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        value = (value, value)
    try:
        a, b = value
    except (TypeError, ValueError):
        raise InvalidParameterError(
            f"invalid {name} = {value!r}: must be an integer or a pair of integers >= 1"
        ) from None
    return check_int(name, a), check_int(name, b)


def _sobol(d: int, n: int, seed: int) -> np.ndarray:
    from scipy.stats import qmc

    with warnings.catch_warnings():  # a count that is no power of 2 is only less balanced
        warnings.filterwarnings("ignore", category=UserWarning)
        out: np.ndarray = qmc.Sobol(d=d, scramble=True, seed=seed).random(n)
    return out


def basin(
    scenario: AnyScenario,
    axes: Mapping[str, tuple[float, float]],
    *,
    cells: int | tuple[int, int] = 32,
    starts: str = "grid",
    per_cell: int = 1,
    heading: str = "target",
    fixed: Mapping[str, float] | None = None,
    sampled: Mapping[str, tuple[float, float]] | None = None,
    half_width: float | None = None,
    budget: int | None = None,
    paths: int = 4,
    confidence: float = 0.95,
    seed: int = 0,
    progress: bool = True,
    workers: int | None = None,
) -> BasinResult:
    """The probability of converging (and of each failure status) from a grid or a
    scrambled Sobol set of starts in two pose coordinates, per cell with a Wilson interval.

    The law, the gain and everything else are the scenario's. Every batch of starts is one
    `evs.sweep`. With ``half_width`` or ``budget``, refinement rounds follow: each doubles
    the runs of the cells on the boundary (a cell whose 3×3 neighbourhood holds different
    rates) whose interval is still wider than ``2 * half_width``, until none is or the
    budget of trajectories is spent.

    Parameters
    ----------
    scenario : Scenario or StackScenario
        The loop, law and gain.
    axes : mapping
        Two pose coordinates (``x``, ``y``, ``theta``; a spatial stack's ``x`` … ``rz``) and
        their bounds, ``{"x": (-4, 12), "y": (-5, 11)}``; the mapping's order is the map's.
    cells : int or (int, int)
        Cells per coordinate.
    starts : {"grid", "sobol"}
        ``"grid"``: ``per_cell`` starts on a regular sub-grid of each cell (a square number);
        ``"sobol"``: ``per_cell × cells`` scrambled Sobol points (`scipy.stats.qmc.Sobol`).
    per_cell : int
        Starts per cell of the first pass.
    heading : {"target", "world"}
        ``"target"``: ``theta`` is the offset from facing the target (0: facing it);
        ``"world"``: the absolute heading.
    fixed : mapping, optional
        Values of other pose coordinates (default: the scenario's ``initial_pose``; with
        ``heading="target"``, ``theta`` = 0).
    sampled : mapping, optional
        Other pose coordinates drawn uniformly in their bounds per start.
    half_width : float, optional
        Refine until every boundary cell's interval half-width is at most this.
    budget : int, optional
        The most trajectories in all (default with ``half_width``: 4× the first pass).
    paths : int
        Sample paths recorded and drawn.
    confidence : float
        Level of the Wilson intervals.
    seed : int
        Fixes the Sobol scramble, the sampled coordinates, the refinement and the noise.
    progress : bool
        tqdm bars of the sweeps.
    workers : int, optional
        Threads per sweep chunk (default: all cores).

    Returns
    -------
    BasinResult
        ``.table`` (per cell), ``.area()``, ``.plot()``, ``.save(dir)``.

    Examples
    --------
    >>> import evs
    >>> b = evs.basin(evs.Scenario.paper(), {"x": (-4, 12), "y": (-5, 11)}, cells=8,
    ...               progress=False)
    >>> b.counts.shape
    (8, 8, 5)
    >>> 0 <= b.area()["fraction"] <= 1
    True
    """
    scenario = check_scenario(scenario)
    names = pose_names(scenario)
    ax = _axes_of(scenario, axes)
    coords = tuple(ax)
    (c0, c1) = coords
    nx, ny = _pair("cells", cells)
    if starts not in ("grid", "sobol"):
        raise InvalidParameterError(f"invalid starts = {starts!r}: must be 'grid' or 'sobol'")
    per_cell = check_int("per_cell", per_cell)
    m = math.isqrt(per_cell)
    if starts == "grid" and m * m != per_cell:
        raise InvalidParameterError(
            f"invalid per_cell = {per_cell}: a grid needs a square number (1, 4, 9, ...)"
        )
    if heading not in ("target", "world"):
        raise InvalidParameterError(f"invalid heading = {heading!r}: must be 'target' or 'world'")
    if heading == "target" and "theta" not in names:
        raise InvalidParameterError(
            "heading = 'target' needs a planar pose (x, y, theta); use heading = 'world'"
        )
    conf = check_confidence(confidence)
    paths = check_int("paths", paths, 0)
    from ..samplers import check_seed

    seed = check_seed(seed)
    base = np.asarray(scenario.initial_pose, dtype=float).copy()
    if heading == "target":
        base[names.index("theta")] = 0.0
    for c, v in (fixed or {}).items():
        c = _coordinate(names, c)
        if c in coords:
            raise InvalidParameterError(f"coordinate {c!r} is both an axis and fixed")
        try:
            base[names.index(c)] = float(v)
        except (TypeError, ValueError):
            raise InvalidParameterError(f"invalid fixed {c} = {v!r}: must be a number") from None
    rest = {}
    for c, b in (sampled or {}).items():
        c = _coordinate(names, c)
        if c in coords or c in (fixed or {}):
            raise InvalidParameterError(f"coordinate {c!r} is sampled and an axis or fixed")
        rest[c] = check_bounds(c, b)
    first = nx * ny * per_cell
    refine = half_width is not None or budget is not None
    if half_width is not None and (
        isinstance(half_width, bool)
        or not isinstance(half_width, (int, float))
        or not 0 < half_width <= 0.5
    ):
        raise InvalidParameterError(f"invalid half_width = {half_width!r}: must be in (0, 0.5]")
    if budget is not None:
        budget = check_int("budget", budget, 1)
        if budget < first:
            raise InvalidParameterError(
                f"invalid budget = {budget}: the first pass alone runs {first} trajectories"
                f" ({nx}×{ny} cells × {per_cell})"
            )
    hw = 0.05 if half_width is None else float(half_width)
    cap = budget if budget is not None else 4 * first
    config = {
        "axes": {c: list(b) for c, b in ax.items()},
        "cells": [nx, ny],
        "starts": starts,
        "per_cell": per_cell,
        "heading": heading,
        "fixed": dict(fixed or {}),
        "sampled": {c: list(b) for c, b in rest.items()},
        "half_width": half_width,
        "budget": budget,
        "paths": paths,
        "confidence": conf,
        "seed": seed,
    }
    lo = np.array([ax[c0][0], ax[c1][0]])
    span = np.array([ax[c0][1] - ax[c0][0], ax[c1][1] - ax[c1][0]])
    target = target_of(scenario)

    def poses(u: np.ndarray, extra: np.ndarray) -> np.ndarray:
        """Pose rows from unit-square positions ``u`` (n, 2) and unit draws ``extra``."""
        p = np.tile(base, (len(u), 1))
        p[:, names.index(c0)] = lo[0] + span[0] * u[:, 0]
        p[:, names.index(c1)] = lo[1] + span[1] * u[:, 1]
        for j, (c, (a, b)) in enumerate(rest.items()):
            p[:, names.index(c)] = a + (b - a) * extra[:, j]
        if heading == "target":
            t = names.index("theta")
            x, y = p[:, names.index("x")], p[:, names.index("y")]
            p[:, t] += np.arctan2(target[1] - y, target[0] - x)
        return p

    def cell_of(u: np.ndarray) -> np.ndarray:
        i = np.clip((u[:, 0] * nx).astype(np.int64), 0, nx - 1)
        j = np.clip((u[:, 1] * ny).astype(np.int64), 0, ny - 1)
        out: np.ndarray = i * ny + j
        return out

    # The first pass: a sub-grid of each cell, or scrambled Sobol points over the box.
    if starts == "grid":
        gi, gj, sa, sb = np.meshgrid(
            np.arange(nx), np.arange(ny), np.arange(m), np.arange(m), indexing="ij"
        )
        u = np.stack(
            [
                (gi.ravel() + (sa.ravel() + 0.5) / m) / nx,
                (gj.ravel() + (sb.ravel() + 0.5) / m) / ny,
            ],
            axis=1,
        )
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x13A]))
        extra = rng.random((first, len(rest)))
    else:
        pts = _sobol(2 + len(rest), first, seed)
        u, extra = pts[:, :2], pts[:, 2:]
    account = Account()
    # Candidates for the sample paths: a few of each outcome are kept after the first pass.
    record = (
        sorted(np.random.default_rng(seed).choice(first, min(8 * paths, first), replace=False))
        if paths
        else []
    )
    res = account.sweep(
        scenario,
        poses(u, extra),
        seed=seed,
        progress=progress,
        workers=workers,
        record=[int(r) for r in record],
    )
    res.records = _pick_paths(res, paths)
    results, cell_ids = [res], [cell_of(u)]
    n_status = len(STATUSES)
    counts = np.bincount(
        cell_ids[0] * n_status + res.columns["status_code"], minlength=nx * ny * n_status
    ).reshape(nx, ny, n_status)
    rounds, spent = 1, first
    while refine and spent < cap:
        n_c, k = counts.sum(-1), counts[..., 0]
        low, high = wilson(k, n_c, conf)
        p = np.where(n_c > 0, k / np.maximum(n_c, 1), np.nan)
        padded = np.pad(p, 1, mode="edge")
        window = np.stack(
            [padded[a : a + nx, b : b + ny] for a in range(3) for b in range(3)], axis=0
        )
        spread = np.nanmax(window, axis=0) - np.nanmin(window, axis=0)
        wide = (high - low) / 2 > hw
        chosen = np.flatnonzero(((spread > 0) & wide).ravel())
        if len(chosen) == 0:
            break
        chosen = chosen[np.argsort(-((high - low).ravel()[chosen]), kind="stable")]
        add = np.maximum(n_c.ravel()[chosen], 1)
        fit = np.cumsum(add) <= cap - spent
        if not fit.any():  # the widest cell alone overflows: spend what is left on it
            chosen, add = chosen[:1], np.array([cap - spent])
        else:
            chosen, add = chosen[fit], add[fit]
        where: np.ndarray = np.repeat(chosen, add)
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x13A, rounds]))
        off = rng.random((len(where), 2 + len(rest)))
        u = np.stack([(where // ny + off[:, 0]) / nx, (where % ny + off[:, 1]) / ny], axis=1)
        r = account.sweep(
            scenario, poses(u, off[:, 2:]), seed=seed + rounds, progress=progress, workers=workers
        )
        results.append(r)
        cell_ids.append(where)
        counts += np.bincount(
            where * n_status + r.columns["status_code"], minlength=nx * ny * n_status
        ).reshape(nx, ny, n_status)
        spent += len(where)
        rounds += 1
    all_res = concat(results, scenario, seed) if len(results) > 1 else res
    return BasinResult(
        scenario=scenario,
        coordinates=(c0, c1),
        bounds=(ax[c0], ax[c1]),
        counts=counts,
        result=all_res,
        cell=np.concatenate(cell_ids),
        rounds=rounds,
        confidence=conf,
        config=config,
        timing=account.report(),
    )


__all__ = ["BasinResult", "basin"]
