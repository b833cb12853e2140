"""`SweepResult`: the per-trajectory outcome columns of a sweep, with tables, a summary, plots."""

from __future__ import annotations

import hashlib
import json
import math
import os
import uuid
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _core
from .errors import CheckpointError, CheckpointIOError, EvsError, InvalidParameterError
from .scenario import Scenario
from .stack import StackScenario

if TYPE_CHECKING:
    import pandas
    import pyarrow
    from matplotlib.axes import Axes

    from .trajectory import Trajectory

STATUSES: tuple[str, ...] = tuple(_core.STATUS_NAMES)

#: Output columns of the batch engine: trailing shape, dtype, names of the flat table columns.
OUTPUT_COLUMNS: dict[str, tuple[tuple[int, ...], Any, tuple[str, ...]]] = {
    "final_pose": ((3,), np.float64, ("x", "y", "theta")),
    "final_s": ((2,), np.float64, ("gamma", "delta")),
    "final_error": ((2,), np.float64, ("gamma", "delta")),
    "status_code": ((), np.uint8, ()),
    "converged": ((), np.bool_, ()),
    "convergence_time": ((), np.float64, ()),
    "path_length": ((), np.float64, ()),
    "min_range": ((), np.float64, ()),
    "max_abs_bearing": ((), np.float64, ()),
    "peak_abs_u": ((2,), np.float64, ("u1", "u2")),
    "samples": ((), np.int64, ()),
    "end_time": ((), np.float64, ()),
}
INPUT_COLUMNS: dict[str, tuple[tuple[int, ...], Any, tuple[str, ...]]] = {
    "index": ((), np.int64, ()),
    "initial_pose": ((3,), np.float64, ("x", "y", "theta")),
}
GAIN_FLAT = {(2,): ("k1", "k2"), (2, 2): ("00", "01", "10", "11")}


#: A flat-table column spec: name -> (trailing shape, dtype, names of the flat parts).
Spec = dict[str, tuple[tuple[int, ...], Any, tuple[str, ...]]]


def column_specs(scenario: Any) -> tuple[Spec, Spec]:
    """(input columns, output columns) of a sweep of ``scenario``: the 2×2 loop's fixed ones,
    or a stack's, sized by its pose dimension d, features k and inputs m."""
    if not isinstance(scenario, StackScenario):
        return INPUT_COLUMNS, OUTPUT_COLUMNS
    d, k, m = scenario.pose_dim, scenario.features, scenario.inputs
    pose = ("x", "y", "theta") if d == 3 else ("x", "y", "z", "rx", "ry", "rz")
    f64 = np.float64
    inputs: Spec = {"index": ((), np.int64, ()), "initial_pose": ((d,), f64, pose)}
    outputs: Spec = {
        "final_pose": ((d,), f64, pose),
        "final_s": ((k,), f64, tuple(str(i) for i in range(k))),
        "final_error": ((), f64, ()),
        "status_code": ((), np.uint8, ()),
        "converged": ((), np.bool_, ()),
        "convergence_time": ((), f64, ()),
        "path_length": ((), f64, ()),
        "min_range": ((), f64, ()),
        "max_condition": ((), f64, ()),
        "peak_u": ((m,), f64, tuple(str(i) for i in range(m))),
        "steps_run": ((), np.int64, ()),
        "end_time": ((), f64, ()),
    }
    return inputs, outputs


def gain_names(scenario: Any, trail: tuple[int, ...]) -> list[str]:
    """Flat column names of a gain of shape ``trail``: a stack's ``gain`` (scalar), ``gain_i``
    (diagonal) or ``gain_i_j`` (matrix); the 2×2 loop's ``gain_k1``, ... (`GAIN_FLAT`)."""
    if not isinstance(scenario, StackScenario):
        return [f"gain_{p}" for p in GAIN_FLAT[trail]]
    if trail == ():
        return ["gain"]
    if len(trail) == 1:
        return [f"gain_{i}" for i in range(trail[0])]
    return [f"gain_{i}_{j}" for i in range(trail[0]) for j in range(trail[1])]


def scenario_from_dict(d: Any) -> Scenario | StackScenario:
    """A `Scenario` or, for a dict with a ``stack``, a `StackScenario` (sweep metadata)."""
    if isinstance(d, dict) and "stack" in d:
        return StackScenario.from_dict(d)
    return Scenario.from_dict(d)


FORMAT = "evs.SweepResult"
FORMAT_VERSION = 1

#: Colours of the statuses in plots.
STATUS_COLORS = {
    "converged": "tab:green",
    "not_converged": "tab:orange",
    "target_lost": "tab:red",
    "collision": "tab:purple",
    "numerical_failure": "black",
}


def _flat_names(name: str, trail: tuple[int, ...], parts: tuple[str, ...]) -> list[str]:
    return [name] if not trail else [f"{name}_{p}" for p in parts]


class SweepResult:
    """The outcome of `evs.sweep`: one row per trajectory, numpy columns.

    Inputs: ``index`` (trajectory number), ``initial_pose`` (n, 3), ``gain`` (n, 2) diagonal
    or (n, 2, 2). Outputs: ``final_pose`` (n, 3), ``final_s`` (n, 2), ``final_error`` (n, 2)
    (s − s*), ``status`` (n,) names from `evs.STATUSES` and ``status_code`` (n,) uint8 indexing
    them, ``converged`` (n,) bool, ``convergence_time`` (n,) (NaN unless converged),
    ``path_length``, ``min_range``, ``max_abs_bearing`` (n,), ``peak_abs_u`` (n, 2) (|u1|, |u2|),
    ``samples`` (n,) samples simulated (0: the start itself was outside the domain),
    ``end_time`` (n,).

    ``complete`` is False for an interrupted sweep: then the rows are the finished chunks,
    ``n_total`` the planned number. ``records`` maps a trajectory index to its decimated
    `Trajectory` for the indices passed as ``record=`` (kept in memory only, not saved).

    A sweep of an `evs.StackScenario` has the stack's columns (`column_specs`): ``initial_pose``
    and ``final_pose`` (n, d), ``gain`` (n,), (n, k) or (n, k, k), ``final_s`` (n, k),
    ``final_error`` (n,) ‖s − s*‖₂, ``max_condition`` (n,) instead of ``max_abs_bearing``,
    ``peak_u`` (n, m) instead of ``peak_abs_u``, ``steps_run`` instead of ``samples``
    (docs/stacks.md).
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
        self.columns = dict(columns)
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
            col: np.ndarray = cols[name]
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
            from .checkpoint import load_checkpoint_dir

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
        import matplotlib.patches as mpatches

        if color not in ("status", "convergence_time"):
            raise InvalidParameterError(
                f"invalid color = {color!r}: must be 'status' or 'convergence_time'"
            )
        ax = _axes(ax)
        if not self._plot_basin_grid(ax, color):
            self._plot_basin_scatter(ax, color, max_points)
        if isinstance(self.scenario, StackScenario):
            return self._finish_stack_basin(ax)
        tx, ty = self.scenario.target
        ax.plot(tx, ty, "r*", ms=12, label="target")
        ax.add_patch(
            mpatches.Circle(
                (tx, ty),
                self.scenario.desired[1],
                fill=False,
                ls="--",
                ec="k",
                label=r"$\delta = \delta^*$",
            )
        )
        ax.set(title="Basin of convergence (initial positions)", xlabel="x (m)", ylabel="y (m)")
        ax.set_aspect("equal", adjustable="datalim")
        legend = ax.legend(loc="upper right", fontsize="small")
        for h in legend.legend_handles:
            if h is not None and hasattr(
                h, "set_sizes"
            ):  # scatter handles: legible whatever the marker size
                h.set_sizes([25.0])
        return ax

    def _finish_stack_basin(self, ax: Axes) -> Axes:
        """A stack's basin: its landmarks and the desired pose (if given); a spatial stack's
        starts are drawn projected on the x–y plane."""
        sc = self.scenario
        assert isinstance(sc, StackScenario)
        lm = np.array(sc.stack.landmarks)
        ax.plot(lm[:, 0], lm[:, 1], "r*", ms=12, label="landmarks")
        if sc.desired_pose is not None:
            ax.plot(
                sc.desired_pose[0], sc.desired_pose[1], "kx", ms=10, mew=2, label="desired pose"
            )
        title = "Basin of convergence (initial positions" + (
            ")" if sc.stack.space == "planar" else ", x–y projection)"
        )
        ax.set(title=title, xlabel="x (m)", ylabel="y (m)")
        ax.set_aspect("equal", adjustable="datalim")
        legend = ax.legend(loc="upper right", fontsize="small")
        for h in legend.legend_handles:
            if h is not None and hasattr(h, "set_sizes"):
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


# -- Arrow / Parquet I/O, shared with the checkpoints --


#: The whole-file checksum of every Parquet file evs writes (checkpoint chunks, results): a
#: key-value entry of the footer whose value is this marker and the SHA-256, in hex, of the file
#: with those 64 hex digits read as ``0`` (docs/sweep.md, "Integrity").
CHECKSUM_KEY = "evs_sha256"
CHECKSUM_MARKER = b"evs-sha256:"
_HEX = 64
_ZEROS = b"0" * _HEX


def io_error(what: str, path: Any, exc: OSError) -> CheckpointIOError:
    """``cannot WHAT PATH: [Errno N] STRERROR``, keeping the errno."""
    return CheckpointIOError(
        f"cannot {what} {str(path)!r}: [Errno {exc.errno}] {exc.strerror or exc}",
        exc.errno,
        exc.strerror,
        exc.filename if exc.filename is not None else str(path),
    )


class DamagedFileError(CheckpointError):
    """A Parquet file's bytes are not the ones evs wrote (checksum mismatch, truncated, not
    Parquet): a resumed sweep recomputes such a chunk."""


def write_parquet_atomic(table: pyarrow.Table, path: Path) -> None:
    """Writes to a temporary file beside ``path``, with the whole-file checksum in its footer,
    syncs it, renames it into place: a reader (or a resumed sweep after kill -9) sees the old
    file, the new one, or none, never half; any later change of a byte is detected on reading.
    """
    import pyarrow.parquet as pq

    # Dictionary-encoding float columns costs time for nothing; the status column gains.
    dictionary = ["status"] if "status" in table.column_names else False

    def write(f: Any) -> None:
        with pq.ParquetWriter(f, table.schema, use_dictionary=dictionary) as w:
            w.write_table(table)
            w.add_key_value_metadata({CHECKSUM_KEY: (CHECKSUM_MARKER + _ZEROS).decode()})
        f.flush()
        size = f.tell()
        at = _checksum_offset(f, size, path)
        if at is None:  # pragma: no cover - the writer dropped the entry
            raise CheckpointError(f"cannot write the checksum of {path}")
        digest = _sha256(f, size, at)
        f.seek(at)
        f.write(digest.encode())
        f.seek(size)

    write_atomic(path, "w+b", write)


def _checksum_offset(f: Any, size: int, path: Any) -> int | None:
    """Where the 64 hex digits of the checksum start (from the footer), None if the footer
    has no checksum entry; `DamagedFileError` if the file does not end as Parquet does."""
    if size < 12:
        raise DamagedFileError(
            f"cannot read {path}: {size} bytes is too short for a Parquet file (damaged?)"
        )
    f.seek(size - 8)
    tail: bytes = f.read(8)
    footer_len = int.from_bytes(tail[:4], "little")
    if tail[4:] != b"PAR1" or footer_len > size - 12:
        raise DamagedFileError(
            f"cannot read {path}: it does not end as a Parquet file does (damaged, truncated?)"
        )
    f.seek(size - 8 - footer_len)
    footer: bytes = f.read(footer_len)
    k = footer.rfind(CHECKSUM_MARKER)
    if k < 0 or k + len(CHECKSUM_MARKER) + _HEX > footer_len:
        return None
    return size - 8 - footer_len + k + len(CHECKSUM_MARKER)


def _sha256(f: Any, size: int, at: int) -> str:
    """SHA-256 of the file's bytes with ``[at, at + 64)`` read as ``0`` digits."""
    h = hashlib.sha256()
    f.seek(0)
    pos = 0
    block = 1 << 20
    while pos < size:
        buf = f.read(min(block, size - pos))
        if not buf:
            break
        lo, hi = max(at - pos, 0), min(at + _HEX - pos, len(buf))
        if lo < hi:
            buf = buf[:lo] + _ZEROS[: hi - lo] + buf[hi:]
        h.update(buf)
        pos += len(buf)
    return h.hexdigest()


def verify_checksum(path: Path) -> bool:
    """True if ``path`` carries a whole-file checksum and matches it, False if it has none
    (a file of an earlier version); `DamagedFileError` if it does not match or is no Parquet."""
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            at = _checksum_offset(f, size, path)
            if at is None:
                return False
            f.seek(at)
            stored = f.read(_HEX)
            actual = _sha256(f, size, at)
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise io_error("read", path, exc) from exc
    if stored != actual.encode():
        raise DamagedFileError(
            f"{path} is damaged: its SHA-256 is {actual}, not the {stored.decode(errors='replace')}"
            " it was written with"
        )
    return True


#: How `to_json` writes a non-finite float (standard JSON has no inf or NaN): ``{"$float": "inf"}``.
_FLOAT_TAG = "$float"
_NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def _tag_non_finite(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return {_FLOAT_TAG: "nan" if math.isnan(obj) else ("inf" if obj > 0 else "-inf")}
    if isinstance(obj, dict):
        return {k: _tag_non_finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_tag_non_finite(v) for v in obj]
    return obj


def _untag_non_finite(d: dict[str, Any]) -> Any:
    if len(d) == 1 and d.get(_FLOAT_TAG) in _NON_FINITE:
        return _NON_FINITE[d[_FLOAT_TAG]]
    return d


def to_json(obj: Any, **kwargs: Any) -> str:
    """Standard JSON (no ``Infinity``/``NaN`` literals): a non-finite float is written as
    ``{"$float": "inf" | "-inf" | "nan"}``, which `from_json` reads back as the float."""
    return json.dumps(_tag_non_finite(obj), allow_nan=False, **kwargs)


def from_json(text: str | bytes) -> Any:
    """The inverse of `to_json`; also reads the ``Infinity``/``NaN`` literals that earlier
    versions wrote (``json.dumps``' default)."""
    return json.loads(text, object_hook=_untag_non_finite)


def write_atomic(path: Path, mode: str, write: Any) -> None:
    """Writes ``path`` all or nothing: ``write(file)`` into a temporary sibling, fsync, rename.
    A crash (kill -9 included) leaves either the old file or the new one, never a torn one.
    An `OSError` (read-only or full file system, ...) is a `CheckpointIOError` naming ``path``.
    """
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        with open(tmp, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except CheckpointError:
        raise
    except OSError as exc:
        raise io_error("write", path, exc) from exc
    finally:
        try:
            tmp.unlink()
        except OSError:
            pass


def read_parquet(path: Path, checksum: bool | None = None) -> pyarrow.Table:
    """The table in ``path``, after its whole-file checksum is verified. ``checksum=True``: a
    file without one is damaged; None: a table whose evs metadata does not promise one is
    accepted with a warning (written by an earlier version); False: not required."""
    import pyarrow.parquet as pq

    verified = verify_checksum(path)
    if not verified and checksum:
        raise DamagedFileError(f"{path} is damaged: its footer has no evs checksum")
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise
    except Exception as exc:
        if isinstance(exc, OSError) and exc.errno is not None:  # the system's, not Arrow's
            raise io_error("read", path, exc) from exc
        cls = CheckpointError if verified else DamagedFileError
        raise cls(f"cannot read {path}: {exc}") from exc
    if not verified and checksum is None:
        try:
            meta = (table.schema.metadata or {}).get(b"evs")
        except Exception as exc:  # a damaged metadata key
            raise DamagedFileError(f"{path} is damaged: {exc}") from exc
        if meta is not None and b'"checksum"' in meta:
            raise DamagedFileError(f"{path} is damaged: its footer has no evs checksum")
        if meta is not None:  # else not an evs file at all: the caller says so
            warnings.warn(
                f"{path} has no checksum (written by an earlier evs): it cannot be verified;"
                " save it again to add one",
                RuntimeWarning,
                stacklevel=3,
            )
    return table


def table_metadata(table: pyarrow.Table, path: Any = "table") -> dict[str, Any]:
    meta = table.schema.metadata or {}
    try:
        d = from_json(meta[b"evs"])
    except (KeyError, ValueError) as exc:
        raise CheckpointError(f"{path} is not an evs sweep result (no evs metadata)") from exc
    if not isinstance(d, dict):
        raise CheckpointError(f"{path} is not an evs sweep result (bad evs metadata)")
    if d.get("format") != FORMAT or d.get("version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has format {d.get('format')!r} version {d.get('version')!r},"
            f" expected {FORMAT!r} {FORMAT_VERSION}"
        )
    return d


def columns_from_arrow(
    table: pyarrow.Table, path: Any = "table", scenario: Any = None
) -> dict[str, np.ndarray]:
    """The numpy columns of a table written by `SweepResult.to_arrow` (of a sweep of
    ``scenario``: a `StackScenario` has its own columns; None: the 2×2 loop's)."""
    import pyarrow as pa

    names = set(table.column_names)

    def col(name: str) -> np.ndarray:
        if name not in names:
            raise CheckpointError(f"{path} lacks column {name!r}")
        arr: np.ndarray = table.column(name).to_numpy()
        return arr

    out: dict[str, np.ndarray] = {}
    inputs, outputs = column_specs(scenario)
    for name, (trail, dtype, parts) in {**inputs, **outputs}.items():
        if name == "status_code":
            status = table.column("status") if "status" in names else None
            if status is None:
                raise CheckpointError(f"{path} lacks column 'status'")
            import pyarrow.compute as pc

            # By name, not by dictionary order: a table rewritten by another tool still loads.
            status = status.combine_chunks()
            if pa.types.is_dictionary(status.type):
                status = status.cast(pa.string())
            codes = pc.index_in(status, value_set=pa.array(list(STATUSES)))
            if codes.null_count:
                raise CheckpointError(f"{path} has a status that is not one of {list(STATUSES)}")
            out[name] = codes.to_numpy(zero_copy_only=False).astype(np.uint8)
            continue
        flat = [col(f) for f in _flat_names(name, trail, parts)]
        arr = np.stack(flat, axis=1) if trail else flat[0]
        out[name] = np.ascontiguousarray(arr, dtype=dtype)
    if isinstance(scenario, StackScenario):
        k = scenario.features
        trails: list[tuple[int, ...]] = [(), (k,), (k, k)]
    else:
        trails = list(GAIN_FLAT)
    for trail in trails:
        flat_names = gain_names(scenario, trail)
        if flat_names[0] in names:
            out["gain"] = np.ascontiguousarray(
                np.stack([col(p) for p in flat_names], axis=1).reshape((-1, *trail)),
                dtype=np.float64,
            )
            break
    else:
        raise CheckpointError(f"{path} lacks the gain columns")
    return out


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


__all__ = ["STATUSES", "SweepResult"]
