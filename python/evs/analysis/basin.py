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
    leaves : numpy.ndarray
        (L, 3) integer ``(s, i, j)`` of each cell of the refined map: split ``s`` times from
        a first-pass cell, it is cell ``(i, j)`` of the grid ``2^min(s, d)`` times finer per
        coordinate (``d``: `depth`); without splitting, the first-pass cells in ``i * ny + j``
        order. `leaf_bounds` gives their edges.
    leaf_counts : numpy.ndarray
        (L, len(evs.STATUSES)) trajectories of each status per leaf.
    leaf : numpy.ndarray
        (n,) the leaf of each row of ``result``.
    depth : (int, int)
        The most halvings per coordinate the ``resolution`` asked for.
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
    leaves: np.ndarray | None = None
    leaf_counts: np.ndarray | None = None
    leaf: np.ndarray | None = None
    depth: tuple[int, int] = (0, 0)

    def __post_init__(self) -> None:
        if self.leaves is None:  # no splitting: the leaves are the first-pass cells
            self.leaves = _Tree(*self.cells, (0, 0)).base()
            self.leaf_counts = self.counts.reshape(-1, self.counts.shape[-1])
            self.leaf = self.cell

    @property
    def _leaves(self) -> tuple[np.ndarray, np.ndarray]:
        assert self.leaves is not None and self.leaf_counts is not None
        return self.leaves, self.leaf_counts

    @property
    def refined(self) -> bool:
        """Whether any cell was split."""
        return bool(self._leaves[0][:, 0].any())

    def leaf_bounds(self) -> np.ndarray:
        """(L, 4) edges ``low0, high0, low1, high1`` of each leaf, in the coordinates' units."""
        (x0, x1), (y0, y1) = self.bounds
        u = _Tree(*self.cells, self.depth).bounds(self._leaves[0])
        return np.stack(
            [x0 + (x1 - x0) * u[:, 0], x0 + (x1 - x0) * u[:, 1],
             y0 + (y1 - y0) * u[:, 2], y0 + (y1 - y0) * u[:, 3]], axis=1,
        )  # fmt: skip

    @property
    def leaf_n(self) -> np.ndarray:
        """(L,) trajectories per leaf."""
        out: np.ndarray = self._leaves[1].sum(axis=-1)
        return out

    def leaf_rate(self, status: str = "converged") -> np.ndarray:
        """(L,) fraction of a leaf's trajectories with this status (NaN: an empty leaf)."""
        k, n = self._leaves[1][:, _code(status)], self.leaf_n
        with np.errstate(invalid="ignore", divide="ignore"):
            out: np.ndarray = np.where(n > 0, k / np.maximum(n, 1), np.nan)
        return out

    def leaf_interval(self, status: str = "converged") -> tuple[np.ndarray, np.ndarray]:
        """(L,) Wilson bounds of `leaf_rate`."""
        return wilson(self._leaves[1][:, _code(status)], self.leaf_n, self.confidence)

    def boundary(self) -> np.ndarray:
        """(L,) the leaves on the boundary: mixed outcomes, or a touching leaf (edge or
        corner) of another rate."""
        leaves, lc = self._leaves
        return _Tree(*self.cells, self.depth).boundary(leaves, lc[:, 0], lc.sum(-1))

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

        The estimate is stratified by leaf (the cells after splitting), ``Σ A_c k_c / n_c``
        over the non-empty leaves, each weighted by its area; its interval is normal, with
        each leaf's variance taken at the Agresti–Coull estimate ``p̃ = (k + z²/2) / (n + z²)``
        (so that a cell whose few runs all agree still counts as uncertain)."""
        z = z_value(self.confidence)
        n, k = self.leaf_n.astype(float), self._leaves[1][:, 0].astype(float)
        e = self.leaf_bounds()
        size = (e[:, 1] - e[:, 0]) * (e[:, 3] - e[:, 2])
        full = n > 0
        w = np.where(full, size, 0.0) / max(float(np.sum(size[full])), 1e-300)
        frac = float(np.sum(w * np.where(full, k / np.maximum(n, 1), 0.0)))
        nt = n + z * z
        pt = (k + z * z / 2) / nt
        sd = math.sqrt(float(np.sum(w * w * pt * (1 - pt) / nt)))
        box = float(np.sum(size[full]))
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
        """One row per leaf (per cell without splitting): its centre (named by the
        coordinates), its widths ``<coordinate>_width``, ``splits`` (its ``s``), ``n``, the
        count of each status (named as `evs.STATUSES`), ``convergence_rate`` with
        ``convergence_rate_low`` and ``_high``, and ``<status>_rate`` (``_low``, ``_high``)
        of each failure status."""
        import pyarrow as pa

        e = self.leaf_bounds()
        c0, c1 = self.coordinates
        cols: dict[str, np.ndarray] = {
            c0: 0.5 * (e[:, 0] + e[:, 1]),
            c1: 0.5 * (e[:, 2] + e[:, 3]),
            f"{c0}_width": e[:, 1] - e[:, 0],
            f"{c1}_width": e[:, 3] - e[:, 2],
            "splits": self._leaves[0][:, 0],
            "n": self.leaf_n,
        }
        for code, name in enumerate(STATUSES):
            cols[name] = self._leaves[1][:, code]
        for name in STATUSES:
            key = "convergence_rate" if name == "converged" else f"{name}_rate"
            lo, hi = self.leaf_interval(name)
            cols[key] = self.leaf_rate(name)
            cols[f"{key}_low"], cols[f"{key}_high"] = lo, hi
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
            "leaves": len(self._leaves[0]),
            "trajectories": len(self.result),
            "converged_runs": int(np.sum(self.result.columns["converged"])),
            "rounds": self.rounds,
            "confidence": self.confidence,
            "convergence_rate": a["fraction"],
            "convergence_rate_low": a["fraction_low"],
            "convergence_rate_high": a["fraction_high"],
            **a,
            "max_interval_width": float(np.max(np.subtract(*self.leaf_interval()[::-1]))),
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
        rate = self.leaf_rate()
        cmap = matplotlib.colormaps["RdYlGn"].with_extremes(bad="0.85")
        mesh = self._draw_cells(ax, rate, cmap=cmap)
        fig.colorbar(mesh, ax=ax, label="P(converged) per cell")
        if min(self.cells) > 1 and np.nanmin(rate) < 0.5 < np.nanmax(rate):
            if self.refined:  # cells of several sizes: the contour through their centres
                e = self.leaf_bounds()
                ok = np.isfinite(rate)
                ax.tricontour(
                    0.5 * (e[ok, 0] + e[ok, 1]), 0.5 * (e[ok, 2] + e[ok, 3]), rate[ok],
                    levels=[0.5], colors="k", linewidths=1,
                )  # fmt: skip
            else:
                cx, cy = self.centres()
                grid = rate.reshape(self.cells).T
                ax.contour(cx, cy, grid, levels=[0.5], colors="k", linewidths=1)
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
        lo, hi = self.leaf_interval()
        n = self.leaf_n
        width = np.where(n > 0, hi - lo, np.nan)
        cmap_u = matplotlib.colormaps["magma_r"].with_extremes(bad="0.85")
        mesh_u = self._draw_cells(ax_u, width, cmap=cmap_u)
        fig.colorbar(mesh_u, ax=ax_u, label=f"{self.confidence:.0%} Wilson interval width")
        smallest = self.leaf_bounds()
        sizes = (
            f";\n{len(n)} cells, the finest {np.min(smallest[:, 1] - smallest[:, 0]):.3g} ×"
            f" {np.min(smallest[:, 3] - smallest[:, 2]):.3g}"
            if self.refined
            else ""
        )
        ax_u.set(
            xlabel=_label(c0),
            ylabel=_label(c1),
            xlim=(ex[0], ex[-1]),
            ylim=(ey[0], ey[-1]),
            title=(
                f"Uncertainty ({n.min()}–{n.max()} runs per cell, {len(self.result)} in all{sizes})"
            ),
        )
        if all(c in LENGTHS for c in (c0, c1)):
            ax_u.set_aspect("equal")
        return fig

    def _draw_cells(self, ax: Any, values: np.ndarray, cmap: Any) -> Any:
        """Each leaf filled by its value (NaN: grey): one mesh without splitting, else a
        rectangle per leaf, edged thinly so that the refined cells show."""
        if not self.refined:
            ex, ey = self.edges()
            grid = np.ma.masked_invalid(values.reshape(self.cells).T)
            return ax.pcolormesh(ex, ey, grid, cmap=cmap, vmin=0, vmax=1, rasterized=True)
        from matplotlib.collections import PolyCollection

        e = self.leaf_bounds()
        verts = np.stack([e[:, [0, 2]], e[:, [1, 2]], e[:, [1, 3]], e[:, [0, 3]]], axis=1)
        coll = PolyCollection(
            list(verts), array=np.ma.masked_invalid(values), cmap=cmap, edgecolors="0.4",
            linewidths=0.15, rasterized=True,
        )  # fmt: skip
        coll.set_clim(0, 1)
        ax.add_collection(coll)
        return coll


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


def _two_of(resolution: Any) -> tuple[float, float]:
    bad = InvalidParameterError(
        f"invalid resolution = {resolution!r}: must be a number or a pair of numbers > 0"
    )
    pair = resolution
    if isinstance(resolution, (int, float, np.integer, np.floating)):
        pair = (resolution, resolution)
    try:
        if any(isinstance(v, bool) for v in pair):
            raise bad
        a, b = (float(v) for v in pair)
    except (TypeError, ValueError):
        raise bad from None
    if not (a > 0 and b > 0 and math.isfinite(a * b)):
        raise bad
    return a, b


def _depth(
    resolution: Any, bounds: tuple[tuple[float, float], ...], cells: tuple[int, int]
) -> tuple[int, int]:
    """Halvings of a first-pass cell per coordinate until it is no coarser than the
    resolution."""
    if resolution is None:
        return 0, 0
    out = []
    for r, (a, b), n in zip(_two_of(resolution), bounds, cells, strict=True):
        d = max(0, math.ceil(math.log2((b - a) / n / r) - 1e-9))
        if d > 20 or (n << d) > 2**24:
            raise InvalidParameterError(
                f"invalid resolution = {resolution!r}: {2**d}× finer than the cells, more"
                " than 2²⁴ cells per coordinate"
            )
        out.append(d)
    return out[0], out[1]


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
    resolution: float | tuple[float, float] | None = None,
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
    `evs.sweep`. With ``resolution``, ``half_width`` or ``budget``, refinement rounds
    follow, each one sweep, on the boundary cells: those with mixed outcomes or touching
    (by an edge or a corner) a cell of another rate. With ``resolution``, a boundary cell
    coarser than it splits into four (two once one coordinate is fine enough), the coarsest
    and widest-interval cells first; its runs go to the children that hold them and every
    child gets new starts, uniform inside it, up to ``per_cell`` runs. When no boundary cell
    is coarser than the resolution (or with ``half_width`` alone), each round doubles the
    runs of the boundary cells whose interval is still wider than ``2 * half_width``. The
    rounds stop when nothing is left to do or the next would overrun the budget.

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
        Refine until every boundary cell's interval half-width is at most this (default
        0.05 without ``resolution``; with it, only if given).
    resolution : float or (float, float), optional
        The smallest cell size per coordinate (in its units) that splitting goes down to:
        a cell halves until it is no coarser than this, so the finest cells are the first
        halving of a first-pass cell at or below it.
    budget : int, optional
        The most trajectories in all (default: 4× the first pass).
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
        ``.table`` (per leaf cell), ``.area()``, ``.plot()``, ``.save(dir)``.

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
    refine = half_width is not None or budget is not None or resolution is not None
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
    depth = _depth(resolution, (ax[c0], ax[c1]), (nx, ny))
    more_runs = half_width is not None or resolution is None
    config = {
        "axes": {c: list(b) for c, b in ax.items()},
        "cells": [nx, ny],
        "starts": starts,
        "per_cell": per_cell,
        "heading": heading,
        "fixed": dict(fixed or {}),
        "sampled": {c: list(b) for c, b in rest.items()},
        "half_width": half_width,
        "resolution": None if resolution is None else list(_two_of(resolution)),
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
    results, us = [res], [u]
    tree = _Tree(nx, ny, depth)
    leaves = tree.base()
    codes = [np.asarray(res.columns["status_code"], dtype=np.int64)]
    n_status = len(STATUSES)
    rounds, spent = 1, first
    while refine and spent < cap:
        u_all, code = np.concatenate(us), np.concatenate(codes)
        lc = np.bincount(
            tree.locate(leaves, u_all) * n_status + code, minlength=len(leaves) * n_status
        ).reshape(len(leaves), n_status)
        n_l, k_l = lc.sum(-1), lc[:, 0]
        low, high = wilson(k_l, n_l, conf)
        edge = tree.boundary(leaves, k_l, n_l)
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x13A, rounds]))
        boxes = None
        split = np.flatnonzero(edge & (leaves[:, 0] < tree.top))
        if len(split):  # the coarsest first, then the widest interval
            split = split[np.lexsort((-(high - low)[split], leaves[split, 0]))]
            kids, valid = tree.children(leaves[split])
            have = tree.count_in(kids, valid, u_all)
            need = np.where(valid, np.maximum(per_cell - have, 0), 0)
            fit = np.cumsum(need.sum(1)) <= cap - spent
            if fit.any():  # a prefix: the cumulative cost grows
                take = np.flatnonzero(fit)
                kids, valid, need = kids[take], valid[take], need[take]
                keep = np.ones(len(leaves), dtype=bool)
                keep[split[take]] = False
                new = kids[valid]
                leaves = tree.sort(np.concatenate([leaves[keep], new]))
                boxes = np.repeat(new, need[valid], axis=0)
        if boxes is None:  # nothing to split: more runs in the finest boundary cells
            wide = (high - low) / 2 > hw
            chosen = np.flatnonzero(edge & wide) if more_runs else np.zeros(0, dtype=np.int64)
            if len(chosen) == 0:
                break
            chosen = chosen[np.argsort(-((high - low)[chosen]), kind="stable")]
            add = np.maximum(n_l[chosen], 1)
            fit = np.cumsum(add) <= cap - spent
            if not fit.any():  # the widest cell alone overflows: spend what is left on it
                chosen, add = chosen[:1], np.array([cap - spent])
            else:
                chosen, add = chosen[fit], add[fit]
            boxes = np.repeat(leaves[chosen], add, axis=0)
        if len(boxes) == 0:  # the parents' runs already fill every child
            continue
        off = rng.random((len(boxes), 2 + len(rest)))
        u = tree.inside(boxes, off[:, :2])
        r = account.sweep(
            scenario, poses(u, off[:, 2:]), seed=seed + rounds, progress=progress, workers=workers
        )
        results.append(r)
        us.append(u)
        codes.append(np.asarray(r.columns["status_code"], dtype=np.int64))
        spent += len(boxes)
        rounds += 1
    all_res = concat(results, scenario, seed) if len(results) > 1 else res
    u_all, code = np.concatenate(us), np.concatenate(codes)
    leaf = tree.locate(leaves, u_all)
    cell = cell_of(u_all)
    counts = np.bincount(cell * n_status + code, minlength=nx * ny * n_status).reshape(
        nx, ny, n_status
    )
    leaf_counts = np.bincount(leaf * n_status + code, minlength=len(leaves) * n_status)
    return BasinResult(
        scenario=scenario,
        coordinates=(c0, c1),
        bounds=(ax[c0], ax[c1]),
        counts=counts,
        result=all_res,
        cell=cell,
        rounds=rounds,
        confidence=conf,
        config=config,
        timing=account.report(),
        leaves=leaves,
        leaf_counts=leaf_counts.reshape(len(leaves), n_status),
        leaf=leaf,
        depth=depth,
    )


class _Tree:
    """The cells of a refined basin: a leaf ``(s, i, j)`` has been split ``s`` times; it is
    cell ``(i, j)`` of the grid of ``nx·2^lx × ny·2^ly`` cells, ``lx = min(s, dx)``,
    ``ly = min(s, dy)`` (a coordinate at its resolution splits no more)."""

    def __init__(self, nx: int, ny: int, depth: tuple[int, int]) -> None:
        self.nx, self.ny = nx, ny
        self.dx, self.dy = depth
        self.top = max(depth)
        self.fx, self.fy = nx << self.dx, ny << self.dy

    def levels(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.minimum(s, self.dx), np.minimum(s, self.dy)

    def key(self, s: Any, i: Any, j: Any) -> np.ndarray:
        out: np.ndarray = (np.asarray(s) * self.fx + i) * self.fy + j
        return out

    def base(self) -> np.ndarray:
        i, j = np.meshgrid(np.arange(self.nx), np.arange(self.ny), indexing="ij")
        return np.stack([np.zeros(i.size, np.int64), i.ravel(), j.ravel()], axis=1)

    def sort(self, leaves: np.ndarray) -> np.ndarray:
        out: np.ndarray = leaves[np.argsort(self.key(*leaves.T), kind="stable")]
        return out

    def _find(self, leaves: np.ndarray, s: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """The leaf ``(s, i, j)`` of each row, -1 where there is none."""
        keys = self.key(*leaves.T)
        k = self.key(s, i, j)
        pos = np.minimum(np.searchsorted(keys, k), len(keys) - 1)
        out: np.ndarray = np.where(keys[pos] == k, pos, -1)
        return out

    def locate(self, leaves: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The leaf holding each unit-square position."""
        out = np.full(len(u), -1, dtype=np.int64)
        for s in range(self.top + 1):
            lx, ly = self.levels(np.array(s))
            i = np.clip((u[:, 0] * (self.nx << int(lx))).astype(np.int64), 0, (self.nx << lx) - 1)
            j = np.clip((u[:, 1] * (self.ny << int(ly))).astype(np.int64), 0, (self.ny << ly) - 1)
            hit = self._find(leaves, s, i, j)
            out = np.where(hit >= 0, hit, out)
        return out

    def boundary(self, leaves: np.ndarray, k: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Leaves with mixed outcomes or a touching leaf (edge or corner) of another rate."""
        with np.errstate(invalid="ignore", divide="ignore"):
            p = np.where(n > 0, k / np.maximum(n, 1), np.nan)
        lo, hi = p.copy(), p.copy()
        s, i, j = leaves.T
        lx, ly = self.levels(s)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                if di == dj == 0:
                    continue
                ii, jj = i + di, j + dj
                ok = (ii >= 0) & (jj >= 0) & (ii < self.nx << lx) & (jj < self.ny << ly)
                for t in range(self.top + 1):  # the neighbour as coarse or coarser
                    a = np.flatnonzero(ok & (s >= t))
                    tx, ty = self.levels(np.array(t))
                    b = self._find(leaves, t, ii[a] >> (lx[a] - tx), jj[a] >> (ly[a] - ty))
                    a, b = a[b >= 0], b[b >= 0]
                    for x, y in ((a, b), (b, a)):
                        np.fmin.at(lo, x, p[y])
                        np.fmax.at(hi, x, p[y])
        out: np.ndarray = (hi - lo > 0) | ((k > 0) & (k < n))
        return out

    def children(self, parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P, 4, 3) children of each parent and which of the four exist (a coordinate at
        its resolution has one child, not two)."""
        s, i, j = parents.T
        a, b = np.array([0, 0, 1, 1]), np.array([0, 1, 0, 1])
        sx, sy = (s < self.dx)[:, None], (s < self.dy)[:, None]
        ci = np.where(sx, 2 * i[:, None] + a, i[:, None])
        cj = np.where(sy, 2 * j[:, None] + b, j[:, None])
        valid = (sx | (a == 0)) & (sy | (b == 0))
        kids = np.stack([np.broadcast_to(s[:, None] + 1, ci.shape), ci, cj], axis=-1)
        return kids, valid

    def count_in(self, kids: np.ndarray, valid: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The runs already inside each child."""
        flat = kids.reshape(-1, 3)
        order = np.argsort(self.key(*flat.T), kind="stable")
        where = self.locate(flat[order], u)
        got = np.bincount(where[where >= 0], minlength=len(flat))
        have = np.zeros(len(flat), dtype=np.int64)
        have[order] = got
        out: np.ndarray = np.where(valid, have.reshape(kids.shape[:2]), 0)
        return out

    def inside(self, boxes: np.ndarray, off: np.ndarray) -> np.ndarray:
        """Unit-square positions at offsets ``off`` (in [0, 1)²) inside each leaf."""
        s, i, j = boxes.T
        lx, ly = self.levels(s)
        return np.stack([(i + off[:, 0]) / (self.nx << lx), (j + off[:, 1]) / (self.ny << ly)], 1)

    def bounds(self, leaves: np.ndarray) -> np.ndarray:
        """(L, 4) unit-square ``u0, u1, v0, v1`` of each leaf."""
        s, i, j = leaves.T
        lx, ly = self.levels(s)
        wx, wy = 1.0 / (self.nx << lx), 1.0 / (self.ny << ly)
        return np.stack([i * wx, (i + 1) * wx, j * wy, (j + 1) * wy], axis=1)


__all__ = ["BasinResult", "basin"]
