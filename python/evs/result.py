"""`SweepResult`: the per-trajectory outcome columns of a sweep, with tables, a summary, plots."""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _core
from ._files import read_parquet, to_json, verify_checksum, write_parquet_atomic
from ._schema import STATUSES, Columns
from ._table import (
    FORMAT,
    FORMAT_VERSION,
    column_specs,
    columns_from_arrow,
    empty_columns,
    gain_names,
    scenario_from_dict,
    table_metadata,
)
from .checkpoint import Checkpoint, read_manifest
from .errors import CheckpointError, EvsError, InvalidParameterError
from .scenario import Scenario
from .stack import StackScenario

if TYPE_CHECKING:
    import pandas
    import pyarrow
    from matplotlib.axes import Axes

    from .trajectory import Trajectory


STATUS_COLORS = {
    "converged": "tab:green",
    "not_converged": "tab:orange",
    "target_lost": "tab:red",
    "collision": "tab:purple",
    "numerical_failure": "black",
}


class SweepResult:
    """The outcome of `evs.sweep`: one row per trajectory, numpy columns.

    The columns are the core's outcome schema (docs/outcomes.md, `evs._core.outcome_schema`).
    Inputs: ``index`` (trajectory number), ``initial_pose`` (n, 3), ``gain`` (n, 2) diagonal
    or (n, 2, 2). Outputs: ``final_pose`` (n, 3), ``final_features`` (n, 2), ``final_error``
    (n, 2) (s − s*), ``status`` (n,) names from `evs.STATUSES` and ``status_code`` (n,) uint8
    indexing them, ``converged`` (n,) bool, ``convergence_time`` (n,) (NaN unless converged),
    ``path_length``, ``min_range``, ``max_abs_bearing`` (n,), ``peak_input`` (n, 2)
    (|u1|, |u2|), ``samples`` (n,) samples simulated (0: the start itself was outside the
    domain), ``end_time`` (n,). The names of earlier versions (``final_s``, ``peak_abs_u``,
    ``peak_u``, ``steps_run``) still read, with a DeprecationWarning.

    ``complete`` is False for an interrupted sweep: then the rows are the finished chunks,
    ``n_total`` the planned number. ``records`` maps a trajectory index to its decimated
    `Trajectory` for the indices passed as ``record=`` (kept in memory only, not saved).

    A sweep of an `evs.StackScenario` has the same columns sized by the stack
    (`column_specs`): ``initial_pose`` and ``final_pose`` (n, d), ``gain`` (n,), (n, k) or
    (n, k, k), ``final_features`` and ``final_error`` (n, k), ``peak_input`` (n, m), and
    ``max_condition`` (n,) instead of ``max_abs_bearing`` (docs/stacks.md).
    """

    def __init__(
        self,
        scenario: Scenario | StackScenario,
        columns: dict[str, np.ndarray],
        *,
        seed: int | None = None,
        complete: bool = True,
        n_total: int | None = None,
        inputs: dict[str, Any] | None = None,
        records: dict[int, Trajectory] | None = None,
    ) -> None:
        self.scenario = scenario
        self.columns = Columns(columns)
        self.seed = seed
        self.complete = bool(complete)
        self.n_total = len(self) if n_total is None else int(n_total)
        self.inputs = dict(inputs or {})
        self.records = dict(records or {})

    # -- columns --

    def __len__(self) -> int:
        return len(self.columns["index"])

    def __getattr__(self, name: str) -> np.ndarray:
        cols = self.__dict__.get("columns")
        if cols is not None and name in cols:
            col: np.ndarray = cols[name]  # an old name warns
            return col
        raise AttributeError(f"SweepResult has no attribute or column {name!r}")

    def __dir__(self) -> list[str]:
        return sorted(set(super().__dir__()) | set(self.columns))

    @property
    def status(self) -> np.ndarray:
        """Status names, (n,) array of str."""
        names: np.ndarray = np.asarray(STATUSES)[self.columns["status_code"]]
        return names

    @property
    def n(self) -> int:
        return len(self)

    def __repr__(self) -> str:
        flag = "" if self.complete else f", complete=False (of {self.n_total})"
        rate = float(np.mean(self.columns["converged"])) if len(self) else float("nan")
        return f"SweepResult(n={len(self)}{flag}, convergence_rate={rate:.4f}, seed={self.seed})"

    def _repr_html_(self) -> str:
        """A compact summary for Jupyter: size, seed, convergence rate, and per status its
        count, share and median time (`summary`)."""
        from ._keep import sweep_html

        return sweep_html(self)

    # -- tables --

    def _flat(self) -> list[tuple[str, np.ndarray]]:
        out: list[tuple[str, np.ndarray]] = []
        inputs, outputs = column_specs(self.scenario)
        specs = {**inputs, "gain": None, **outputs}
        for name, spec in specs.items():
            col = self.columns[name]
            if name == "gain":
                names = gain_names(self.scenario, col.shape[1:])
                flat = col.reshape(len(col), -1)
                out += [(p, flat[:, j]) for j, p in enumerate(names)]
            elif name == "status_code":
                continue
            else:
                assert spec is not None
                trail, _, parts = spec
                if trail:
                    out += [(f"{name}_{p}", col[:, j]) for j, p in enumerate(parts)]
                else:
                    out.append((name, col))
        return out

    def metadata(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "evs_version": _core.__version__,
            "scenario": self.scenario.to_dict(),
            "seed": self.seed,
            "complete": self.complete,
            "n_total": self.n_total,
            "inputs": self.inputs,
            # The file carries a whole-file checksum (`write_parquet_atomic`): a reader that
            # finds none knows the file is damaged, not old.
            "checksum": "sha256",
        }

    def to_arrow(self) -> pyarrow.Table:
        """A flat Arrow table (vector columns split, e.g. ``final_pose_x``; ``status`` a
        dictionary column), with the scenario, seed and inputs in the schema metadata."""
        import pyarrow as pa

        arrays, names = [], []
        for name, col in self._flat():
            arrays.append(pa.array(np.ascontiguousarray(col)))
            names.append(name)
        status = pa.DictionaryArray.from_arrays(
            pa.array(self.columns["status_code"].astype(np.int8)), pa.array(list(STATUSES))
        )
        at = names.index("converged")
        arrays.insert(at, status)
        names.insert(at, "status")
        return pa.Table.from_arrays(arrays, names=names).replace_schema_metadata(
            {"evs": to_json(self.metadata())}
        )

    def to_pandas(self) -> pandas.DataFrame:
        """A flat DataFrame (as `to_arrow`), ``status`` categorical; needs pandas."""
        try:
            import pandas as pd
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise EvsError("to_pandas needs pandas: pip install 'evs[pandas]'") from exc
        df = pd.DataFrame({name: col for name, col in self._flat()})
        df.insert(
            df.columns.get_loc("converged"),
            "status",
            pd.Categorical.from_codes(self.columns["status_code"], categories=list(STATUSES)),
        )
        return df

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Writes a Parquet file atomically (a temporary file renamed into place), with a
        whole-file checksum that `load` verifies."""
        path = Path(path)
        write_parquet_atomic(self.to_arrow(), path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SweepResult:
        """Reads a file written by `save`, or a sweep's checkpoint directory (``out=``), after
        verifying every file's checksum (`CheckpointError` naming a damaged file)."""
        path = Path(path)
        if path.is_dir():
            return load_checkpoint_dir(path)
        return from_arrow(read_parquet(path), path)

    # -- summary --

    def summary(self) -> dict[str, Any]:
        """Convergence rate, counts per status and time quantiles by status, JSON-able.

        ``time_by_status[status]`` holds quantiles of the convergence time for ``converged``
        and of the time the run ended (``end_time``) for the others.
        """
        codes = self.columns["status_code"]
        counts = (
            np.bincount(codes, minlength=len(STATUSES))
            if len(codes)
            else np.zeros(len(STATUSES), int)
        )
        n = len(self)
        times: dict[str, Any] = {}
        for code, name in enumerate(STATUSES):
            sel = codes == code
            if not sel.any():
                continue
            t = self.columns["convergence_time" if name == "converged" else "end_time"][sel]
            times[name] = _quantiles(t)
        return {
            "n": n,
            "n_total": self.n_total,
            "complete": self.complete,
            "seed": self.seed,
            "converged": int(counts[0]),
            "convergence_rate": float(counts[0] / n) if n else None,
            "status_counts": {name: int(c) for name, c in zip(STATUSES, counts, strict=True)},
            "time_by_status": times,
        }

    def summary_text(self) -> str:
        """`summary` as aligned lines, for printing."""
        s = self.summary()
        lines = [
            f"trajectories: {s['n']}"
            + ("" if s["complete"] else f" of {s['n_total']} (incomplete)")
        ]
        if s["n"]:
            lines.append(
                f"convergence rate: {s['convergence_rate']:.4f} ({s['converged']} converged)"
            )
        for name in STATUSES:
            c = s["status_counts"][name]
            line = f"  {name:<18} {c:>10}  {c / s['n'] if s['n'] else 0:7.2%}"
            q = s["time_by_status"].get(name)
            if q:
                label = "convergence time" if name == "converged" else "end time"
                line += (
                    f"   {label} median {q['median']:.3g} s"
                    f" [q05 {q['q05']:.3g}, q95 {q['q95']:.3g}]"
                )
            lines.append(line)
        return "\n".join(lines)

    # -- plots (matplotlib imported lazily) --

    def plot_basin(
        self, ax: Axes | None = None, color: str = "status", max_points: int = 250_000
    ) -> Axes:
        """Basin of convergence: initial positions coloured by status or by convergence time
        (``color="convergence_time"``; runs that did not converge in grey), with the target
        and the goal circle. A `PoseGrid` sweep with one heading is drawn as an image; other
        sweeps as points, an evenly strided subset above ``max_points`` rows."""
        if color not in ("status", "convergence_time"):
            raise InvalidParameterError(
                f"invalid color = {color!r}: must be 'status' or 'convergence_time'"
            )
        ax = _axes(ax)
        if not self._plot_basin_grid(ax, color):
            self._plot_basin_scatter(ax, color, max_points)
        title = self.scenario._draw_goal(ax)
        ax.set(title=f"Basin of convergence ({title})", xlabel="x (m)", ylabel="y (m)")
        ax.set_aspect("equal", adjustable="datalim")
        # Below the axes: inside, the legend hid the starts it describes.
        legend = ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, fontsize="small")
        for h in legend.legend_handles:
            if h is not None and hasattr(
                h, "set_sizes"
            ):  # scatter handles: legible whatever the marker size
                h.set_sizes([25.0])
        return ax

    def _plot_basin_grid(self, ax: Axes, color: str) -> bool:
        """A complete `PoseGrid` sweep with one heading per position: draw it as an image."""
        import matplotlib.patches as mpatches
        from matplotlib.colors import BoundaryNorm, ListedColormap

        fp = self.inputs.get("initial_poses") or {}
        if not (
            self.complete
            and fp.get("sampler") == "grid"
            and fp["theta"][2] == 1
            and fp["x"][2] > 1
            and fp["y"][2] > 1
        ):
            return False
        (x0, x1, nx), (y0, y1, ny) = fp["x"], fp["y"]
        if len(self) != nx * ny:
            return False
        xs, ys = np.linspace(x0, x1, nx), np.linspace(y0, y1, ny)
        if color == "status":
            cmap = ListedColormap([STATUS_COLORS[s] for s in STATUSES])
            codes = self.columns["status_code"].reshape(nx, ny).T
            ax.pcolormesh(
                xs,
                ys,
                codes,
                shading="nearest",
                cmap=cmap,
                norm=BoundaryNorm(np.arange(len(STATUSES) + 1) - 0.5, len(STATUSES)),
                rasterized=True,
            )
            counts = np.bincount(codes.ravel(), minlength=len(STATUSES))
            for code, name in enumerate(STATUSES):
                if counts[code]:
                    ax.add_patch(
                        mpatches.Rectangle(
                            (np.nan, np.nan),
                            0,
                            0,
                            color=STATUS_COLORS[name],
                            label=f"{name} ({counts[code]})",
                        )
                    )
        else:
            import matplotlib

            t = np.ma.masked_invalid(self.columns["convergence_time"].reshape(nx, ny).T)
            grey_bad = matplotlib.colormaps["viridis"].with_extremes(bad="0.8")
            mesh = ax.pcolormesh(xs, ys, t, shading="nearest", cmap=grey_bad, rasterized=True)
            ax.figure.colorbar(mesh, ax=ax, label="convergence time (s) (grey: not converged)")
        return True

    def _plot_basin_scatter(self, ax: Axes, color: str, max_points: int) -> None:
        stride = max(1, -(-len(self) // max_points))
        p = self.columns["initial_pose"][::stride]
        codes = self.columns["status_code"][::stride]
        size = float(np.clip(4e4 / max(len(p), 1), 0.3, 25.0))
        if color == "status":
            for code, name in enumerate(STATUSES):
                sel = codes == code
                if sel.any():
                    ax.scatter(
                        p[sel, 0],
                        p[sel, 1],
                        s=size,
                        c=STATUS_COLORS[name],
                        label=f"{name} ({sel.sum() * stride if stride > 1 else sel.sum()})",
                        marker="s",
                        linewidths=0,
                        rasterized=True,
                    )
        else:
            t = self.columns["convergence_time"][::stride]
            ok = np.isfinite(t)
            ax.scatter(
                p[~ok, 0],
                p[~ok, 1],
                s=size,
                c="0.8",
                marker="s",
                linewidths=0,
                rasterized=True,
                label="not converged",
            )
            sc = ax.scatter(
                p[ok, 0],
                p[ok, 1],
                s=size,
                c=t[ok],
                cmap="viridis",
                marker="s",
                linewidths=0,
                rasterized=True,
            )
            ax.figure.colorbar(sc, ax=ax, label="convergence time (s)")

    def plot_convergence_time_histogram(self, ax: Axes | None = None, bins: int = 50) -> Axes:
        """Histogram of the convergence time of the converged runs."""
        ax = _axes(ax)
        t = self.columns["convergence_time"]
        t = t[np.isfinite(t)]
        ax.hist(t, bins=bins, color="tab:green")
        ax.set(
            title=f"Convergence time ({len(t)} of {len(self)} converged)",
            xlabel="convergence time (s)",
            ylabel="trajectories",
        )
        ax.grid(True, alpha=0.3)
        return ax

    def plot_success_vs_gain(self, ax: Axes | None = None, bins: int = 15) -> Axes:
        """Convergence rate against the gain: one curve per diagonal entry of K (one curve if
        K is isotropic). Grids are grouped by value; random gains binned (log bins when they
        span more than a decade)."""
        ax = _axes(ax)
        g = self.columns["gain"]
        # One column per diagonal entry of K: a stack's scalar gains are one column.
        k = g[:, None] if g.ndim == 1 else g if g.ndim == 2 else np.diagonal(g, axis1=1, axis2=2)
        conv = self.columns["converged"]
        isotropic = all(np.array_equal(k[:, 0], k[:, j]) for j in range(1, k.shape[1]))
        curves = (
            [("k", k[:, 0])]
            if isotropic
            else [(f"$k_{j + 1}$", k[:, j]) for j in range(k.shape[1])]
        )
        logx = False
        for label, v in curves:
            x, rate, logv = _binned_rate(v, conv, bins)
            logx |= logv
            ax.plot(x, rate, "o-", label=label)
        if logx:
            ax.set_xscale("log")
        ax.set(
            title="Convergence rate against gain",
            xlabel="gain",
            ylabel="convergence rate",
            ylim=(-0.03, 1.03),
        )
        ax.legend()
        ax.grid(True, alpha=0.3)
        return ax


def _binned_rate(v: np.ndarray, conv: np.ndarray, bins: int) -> tuple[np.ndarray, np.ndarray, bool]:
    if len(v) == 0:
        return np.array([]), np.array([]), False
    uniq, inv = np.unique(v, return_inverse=True)
    log = bool(uniq[0] > 0 and uniq[-1] / uniq[0] > 10)
    if len(uniq) <= 2 * bins:
        centres, idx = uniq, inv
    else:
        edges = (
            np.geomspace(uniq[0], uniq[-1], bins + 1)
            if log
            else np.linspace(uniq[0], uniq[-1], bins + 1)
        )
        idx = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, bins - 1)
        centres = np.sqrt(edges[:-1] * edges[1:]) if log else 0.5 * (edges[:-1] + edges[1:])
    total = np.bincount(idx, minlength=len(centres))
    good = np.bincount(idx, weights=conv.astype(float), minlength=len(centres))
    keep = total > 0
    return centres[keep], good[keep] / total[keep], log


def _quantiles(t: np.ndarray) -> dict[str, float | None]:
    t = t[np.isfinite(t)]
    if len(t) == 0:
        return {}
    q = np.quantile(t, [0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0])
    return {
        "mean": float(t.mean()),
        "min": float(q[0]),
        "q05": float(q[1]),
        "q25": float(q[2]),
        "median": float(q[3]),
        "q75": float(q[4]),
        "q95": float(q[5]),
        "max": float(q[6]),
    }


def _axes(ax: Axes | None) -> Axes:
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    return plt.figure().add_subplot()


def from_arrow(table: pyarrow.Table, path: Any = "table") -> SweepResult:
    meta = table_metadata(table, path)
    try:
        scenario = scenario_from_dict(meta["scenario"])
    except (KeyError, TypeError, EvsError) as exc:
        raise CheckpointError(f"{path}: bad scenario metadata: {exc}") from exc
    return SweepResult(
        scenario,
        columns_from_arrow(table, path, scenario),
        seed=meta.get("seed"),
        complete=meta.get("complete", True),
        n_total=meta.get("n_total"),
        inputs=meta.get("inputs"),
    )


def load_checkpoint_dir(path: Path) -> SweepResult:
    """A `SweepResult` of the chunks in a checkpoint directory (``complete`` if all are there)."""
    manifest = read_manifest(path)
    desc = manifest["sweep"]
    ck = Checkpoint(path, manifest)
    if not ck.checksums:
        warnings.warn(
            f"checkpoint {str(path)!r} was written by an earlier evs without checksums: its"
            " chunks cannot be verified",
            RuntimeWarning,
            stacklevel=3,
        )
    scenario = ck.scenario
    chunks = dict(ck.finished())
    order = sorted(chunks)
    if order:
        cols = {k: np.concatenate([chunks[i][k] for i in order]) for k in chunks[order[0]]}
    else:
        cols = empty_columns(0, desc["gain_shape"], scenario)
    return SweepResult(
        scenario,
        cols,
        seed=desc.get("seed"),
        complete=len(order) == len(ck.ranges),
        n_total=int(desc["n"]),
        inputs={"initial_poses": desc.get("initial_poses"), "gains": desc.get("gains")},
    )


__all__ = ["STATUSES", "SweepResult", "column_specs", "gain_names", "verify_checksum"]
