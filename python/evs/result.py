"""`SweepResult`: the per-trajectory outcome columns of a sweep, with tables, a summary, plots.

A result is held in memory (numpy columns) or backed by a sweep directory on disk (the chunk
files of ``evs.sweep(out=DIR)``, `evs._dataset`): then its columns are read on demand, its
selections (`SweepResult.where`, `select`, `rows`) read only what they need, and its summary and
plots are computed chunk by chunk (`evs._stream`), in memory that does not grow with the rows.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _core
from ._dataset import ChunkDataset, View, filter_expression, flat_names
from ._files import read_parquet, to_json, verify_checksum, write_parquet_atomic
from ._schema import STATUSES, Columns
from ._stream import SAMPLE_COLUMNS, TALLY_COLUMNS, Tally, sample_mask, sample_rate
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
from .errors import CheckpointError, EvsError, InvalidParameterError, MissingDependencyError
from .scenario import Scenario
from .stack import StackScenario

if TYPE_CHECKING:
    from collections.abc import Iterator

    import dask.dataframe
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
        self._data: ChunkDataset | None = None
        self._view = View()
        self._cols: Columns = Columns(columns)
        self._shown: tuple[str, ...] | None = None  # a selection of the columns (in memory)
        self._len: int | None = len(self._cols["index"])
        self._tally: Tally | None = None
        self.seed = seed
        self.complete = bool(complete)
        self.n_total = self._len if n_total is None else int(n_total)
        self.inputs = dict(inputs or {})
        self.records = dict(records or {})

    @classmethod
    def _of_dataset(
        cls,
        data: ChunkDataset,
        *,
        seed: int | None,
        complete: bool,
        n_total: int,
        inputs: dict[str, Any] | None,
        records: dict[int, Trajectory] | None = None,
        tally: Tally | None = None,
        view: View | None = None,
    ) -> SweepResult:
        """A result backed by the chunk files of ``data``, seen through ``view``; ``tally``:
        the tally of all its rows, if known (else computed when first needed)."""
        self = cls.__new__(cls)
        self.scenario = data.scenario
        self._data = data
        self._view = View() if view is None else view
        self._cols = LazyColumns(self)
        self._shown = None
        self._len = None
        self._tally = tally
        self.seed = seed
        self.complete = bool(complete)
        self.n_total = int(n_total)
        self.inputs = dict(inputs or {})
        self.records = dict(records or {})
        return self

    # -- columns --

    @property
    def columns(self) -> Columns:
        """The columns by name (numpy arrays). A result on disk reads each column when it is
        first asked for (the whole column: select rows first for less)."""
        if self._shown is not None:
            return Columns({n: dict.__getitem__(self._cols, n) for n in self._names()})
        return self._cols

    @property
    def path(self) -> Path | None:
        """The sweep directory this result reads its rows from; None if held in memory."""
        return None if self._data is None else self._data.path

    def _names(self) -> list[str]:
        """The columns this result shows, in table order (``index`` first)."""
        if self._data is None:
            every, shown = list(dict.keys(self._cols)), self._shown
            return every if shown is None else [n for n in every if n == "index" or n in shown]
        every = list(self._data.flat)
        shown = self._view.names
        return every if shown is None else [n for n in every if n == "index" or n in shown]

    def __len__(self) -> int:
        if self._len is None:
            assert self._data is not None
            self._len = self._data.count(self._view)
        return self._len

    def __getattr__(self, name: str) -> np.ndarray:
        cols = self.__dict__.get("_cols")
        if cols is not None and name in cols:
            col: np.ndarray = cols[name]  # an old name warns
            return col
        raise AttributeError(f"SweepResult has no attribute or column {name!r}")

    def __dir__(self) -> list[str]:
        return sorted(set(super().__dir__()) | set(self._names()))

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
        where = "" if self.path is None else f", path={str(self.path)!r}"
        # A result on disk shows its rate once known: a repr does not read the whole sweep.
        t = self._tally if self._data is not None else self._tally_of_all()
        rate = "" if t is None else f", convergence_rate={t.counts[0] / max(t.rows, 1):.4f}"
        return f"SweepResult(n={len(self)}{flag}{rate}, seed={self.seed}{where})"

    def _repr_html_(self) -> str:
        """A compact summary for Jupyter: size, seed, convergence rate, and per status its
        count, share and median time (`summary`)."""
        from ._keep import sweep_html

        return sweep_html(self)

    def _batches(self, names: Sequence[str]) -> Iterator[dict[str, np.ndarray]]:
        """The rows' columns ``names`` (and ``index``), a chunk at a time (one batch in memory)."""
        if self._data is None:
            yield {n: self._cols[n] for n in {"index", *names}}
        else:
            yield from self._data.batches(self._view, names)

    # -- selections --

    def where(self, expression: Any = None, /, **criteria: Any) -> SweepResult:
        """The rows whose columns equal the given values: ``where(status="collision")``,
        ``where(status=["target_lost", "collision"], converged=False)``; a value or a list of
        values per column; a vector column by its flat parts (``final_pose_x``). ``expression``:
        a ``pyarrow.compute`` expression on the flat columns, for anything else. A result on
        disk reads only the rows kept (the filter is pushed down to the Parquet reader)."""
        if expression is None and not criteria:
            raise InvalidParameterError("where() needs a column to filter on, e.g. status=...")
        flat = self._data.flat if self._data is not None else self._flat_names()
        expr = filter_expression(flat, criteria) if criteria else None
        if expression is not None:
            expr = expression if expr is None else expression & expr
        if self._data is None:
            needed = (
                None if expression is not None else [f for c in criteria for f in flat.get(c, [c])]
            )
            return self._memory_subset(self._memory_mask(expr, needed))
        view = self._view
        if view.rows is not None:
            if view.filter is not None:
                raise InvalidParameterError(
                    "where() after rows() of a filtered result: call where() first"
                )
            expr = self._rows_as_filter() & expr
            view = replace(view, rows=None)
        self._data.check_filter(expr)
        new = expr if view.filter is None else view.filter & expr
        return self._derived(replace(view, filter=new))

    def select(self, *names: str) -> SweepResult:
        """The result with only these columns (and ``index``): a result on disk then reads
        only those columns' bytes."""
        bad = [n for n in names if not isinstance(n, str)]
        if bad or not names:
            raise InvalidParameterError(f"invalid select{names!r}: give column names")
        known = self._names()
        unknown = [n for n in names if n not in known and n != "status"]
        if unknown:
            listed = ", ".join("status" if n == "status_code" else n for n in known)
            raise InvalidParameterError(f"unknown column {unknown[0]!r}: the columns are {listed}")
        keep = tuple("status_code" if n == "status" else n for n in names)
        if self._data is None:
            out = self._with_columns(dict(dict.items(self._cols)))
            out._shown = keep  # the summary and plots still read the other columns
            return out
        return self._derived(replace(self._view, names=keep))

    def rows(self, start: int, stop: int | None = None) -> SweepResult:
        """Rows ``[start, stop)`` of this result, by position (as a slice; ``stop`` None: to
        the end). A result on disk reads only the chunk files that hold them."""
        n = len(self)
        for name, v in (("start", start), ("stop", stop)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer))):
                raise InvalidParameterError(f"invalid {name} = {v!r}: must be an integer")
        stop = n if stop is None else int(stop)
        start = int(start)
        if not 0 <= start <= stop <= n:
            raise InvalidParameterError(
                f"invalid row range [{start}, {stop}): the result has rows [0, {n})"
            )
        if self._data is None:
            return self._with_columns({k: v[start:stop] for k, v in dict.items(self._cols)})
        lo = 0 if self._view.rows is None else self._view.rows[0]
        return self._derived(replace(self._view, rows=(lo + start, lo + stop)), length=stop - start)

    def __getitem__(self, key: slice) -> SweepResult:
        """``res[a:b]`` is ``res.rows(a, b)`` (negative bounds count from the end)."""
        if not isinstance(key, slice) or key.step not in (None, 1):
            raise InvalidParameterError(
                f"invalid index {key!r}: a SweepResult takes a slice of rows, res[a:b]"
                " (a column: res.columns[name])"
            )
        a, b, _ = key.indices(len(self))
        return self.rows(a, max(a, b))

    def _rows_as_filter(self) -> Any:
        """The view's row range (no filter) as a filter on ``index``."""
        import pyarrow.compute as pc

        assert self._data is not None and self._view.rows is not None
        lo, hi = self._view.rows
        seen, expr = 0, None
        for p in self._data.parts:
            n = p.stop - p.start
            a, b = max(lo, seen), min(hi, seen + n)
            if b > a:
                term = (pc.field("index") >= p.start + a - seen) & (
                    pc.field("index") < p.start + b - seen
                )
                expr = term if expr is None else expr | term
            seen += n
        return expr if expr is not None else pc.field("index") < 0

    def _derived(self, view: View, length: int | None = None) -> SweepResult:
        assert self._data is not None
        out = SweepResult._of_dataset(
            self._data,
            seed=self.seed,
            complete=self.complete,
            n_total=self.n_total,
            inputs=self.inputs,
            view=view,
            tally=self._tally if view.filter is None and view.rows is None else None,
        )
        out._len = length
        return out

    def _with_columns(self, cols: dict[str, np.ndarray]) -> SweepResult:
        out = SweepResult(
            self.scenario,
            cols,
            seed=self.seed,
            complete=self.complete,
            n_total=self.n_total,
            inputs=self.inputs,
        )
        out._shown = self._shown
        return out

    def _flat_names(self) -> dict[str, list[str]]:
        shape = self._cols["gain"].shape[1:] if "gain" in dict.keys(self._cols) else ()
        every = flat_names(self.scenario, shape)
        return {n: every[n] for n in dict.keys(self._cols) if n in every}

    def _memory_mask(self, expr: Any, flat: list[str] | None = None) -> np.ndarray:
        """Which rows of a result in memory ``expr`` keeps (pyarrow evaluates it on the flat
        columns ``flat``, None: all)."""
        import pyarrow.dataset as ds

        table = self._arrow_of_memory(None if flat is None else {"index", *flat})
        try:
            kept = ds.dataset(table).to_table(filter=expr, columns=["index"])
        except Exception as exc:  # pyarrow's own errors: a bad expression
            raise InvalidParameterError(f"invalid where() expression {expr!r}: {exc}") from exc
        mask: np.ndarray = np.isin(self._cols["index"], kept.column("index").to_numpy())
        return mask

    def _memory_subset(self, mask: np.ndarray) -> SweepResult:
        return self._with_columns({k: v[mask] for k, v in dict.items(self._cols)})

    # -- tables --

    def _flat(self, every: bool = False) -> list[tuple[str, np.ndarray]]:
        """The flat columns shown (``every``: of every column held)."""
        out: list[tuple[str, np.ndarray]] = []
        inputs, outputs = column_specs(self.scenario)
        specs = {**inputs, "gain": None, **outputs}
        shown = set(dict.keys(self._cols) if every else self._names())
        for name, spec in specs.items():
            if name not in shown:
                continue
            col = self._cols[name]
            if name == "gain":
                names = gain_names(self.scenario, col.shape[1:])
                flat = col.reshape(len(col), math.prod(col.shape[1:]))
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

    def _arrow_tables(self) -> Iterator[pyarrow.Table]:
        """The flat table a chunk at a time (one table in memory), with this result's metadata."""
        meta = {"evs": to_json(self.metadata())}
        if self._data is None:
            yield self._arrow_of_memory().replace_schema_metadata(meta)
            return
        import pyarrow as pa

        status = pa.dictionary(pa.int8(), pa.string())
        for t in self._data.tables(self._view):
            if "status" in t.column_names:  # one dictionary, in STATUSES order, in every chunk
                at = t.column_names.index("status")
                codes = pa.compute.index_in(
                    t.column("status").cast(pa.string()), value_set=pa.array(list(STATUSES))
                )
                col = pa.DictionaryArray.from_arrays(
                    codes.cast(pa.int8()), pa.array(list(STATUSES))
                )
                t = t.set_column(at, pa.field("status", status), col)
            yield t.replace_schema_metadata(meta)

    def to_arrow(self) -> pyarrow.Table:
        """A flat Arrow table (vector columns split, e.g. ``final_pose_x``; ``status`` a
        dictionary column), with the scenario, seed and inputs in the schema metadata."""
        if self._data is None:
            return self._arrow_of_memory().replace_schema_metadata(
                {"evs": to_json(self.metadata())}
            )
        import pyarrow as pa

        tables = list(self._arrow_tables())
        if not tables:
            return self._empty_memory().to_arrow()
        return pa.concat_tables(tables)

    def _arrow_of_memory(self, only: set[str] | None = None) -> pyarrow.Table:
        import pyarrow as pa

        arrays, names = [], []
        for name, col in self._flat(every=only is not None):
            if only is None or name in only:
                arrays.append(pa.array(np.ascontiguousarray(col)))
                names.append(name)
        held = dict.keys(self._cols) if only is not None else self._names()
        if "status_code" in held and (only is None or "status" in only):
            status = pa.DictionaryArray.from_arrays(
                pa.array(self._cols["status_code"].astype(np.int8)), pa.array(list(STATUSES))
            )
            at = names.index("converged") if "converged" in names else len(names)
            arrays.insert(at, status)
            names.insert(at, "status")
        return pa.Table.from_arrays(arrays, names=names)

    def _empty_memory(self) -> SweepResult:
        assert self._data is not None
        cols = empty_columns(0, self._data.gain_shape, self.scenario)
        return self._with_columns({n: cols[n] for n in self._names()})

    def to_pandas(self) -> pandas.DataFrame:
        """A flat DataFrame (as `to_arrow`), ``status`` categorical; needs pandas."""
        try:
            import pandas as pd
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise EvsError("to_pandas needs pandas: pip install 'evs[pandas]'") from exc
        if self._data is not None:
            df = self.to_arrow().to_pandas()
            if "status" in df:
                df["status"] = df["status"].cat.set_categories(list(STATUSES))
            return df
        df = pd.DataFrame({name: col for name, col in self._flat()})
        if "status_code" in self._names():
            df.insert(
                df.columns.get_loc("converged") if "converged" in df else len(df.columns),
                "status",
                pd.Categorical.from_codes(self.columns["status_code"], categories=list(STATUSES)),
            )
        return df

    def to_dask(self) -> dask.dataframe.DataFrame:
        """A Dask DataFrame of the flat table (as `to_pandas`): one partition per chunk file of
        a result on disk, read by the workers (the directory must be shared with them); a
        result in memory becomes one partition. Needs ``evs[dask]``."""
        try:
            import dask.dataframe
        except ImportError as exc:
            raise MissingDependencyError("to_dask needs Dask: pip install 'evs[dask]'") from exc
        dd: Any = dask.dataframe  # not annotated
        view = self._view
        if view.rows is not None and view.filter is None:  # positions: a filter on index
            view = replace(view, filter=self._rows_as_filter(), rows=None)
        if self._data is None or not self._data.parts or view.rows is not None:
            whole: dask.dataframe.DataFrame = dd.from_pandas(self.to_pandas(), npartitions=1)
            return whole
        flat = self._data.flat_of(list(view.names or self._data.flat))
        files = [str(p.path) for p in self._data.parts]
        parts: dask.dataframe.DataFrame = dd.from_map(
            _read_part, files, names=flat, filter=view.filter
        )
        return parts

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Writes a Parquet file atomically (a temporary file renamed into place), with a
        whole-file checksum that `load` verifies. A result on disk is copied a chunk at a time
        (in flat memory)."""
        path = Path(path)
        tables = self._arrow_tables()
        first = next(tables, None)
        if first is None:
            first = self._empty_memory().to_arrow()
        write_parquet_atomic(first, path, tables)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str], verify: bool = True) -> SweepResult:
        """Reads a file written by `save` (into memory), or a sweep directory (``out=``) as a
        result backed by its chunk files, after verifying every file's checksum
        (`CheckpointError` naming a damaged file). ``verify=False`` skips reading a sweep
        directory's files whole for their checksums (its summary is then computed when first
        needed)."""
        path = Path(path)
        if path.is_dir():
            return load_checkpoint_dir(path, verify=verify)
        return from_arrow(read_parquet(path), path)

    # -- summary --

    def _tally_of_all(self) -> Tally:
        """The tally of every row of this result (counts, exact time histograms, a sample)."""
        if self._tally is None:
            rate = sample_rate(len(self))
            t = Tally(dt=self.scenario.dt, rate=rate)
            for b in self._batches(list(TALLY_COLUMNS)):
                t.add(b)
            self._tally = t
        return self._tally

    def summary(self) -> dict[str, Any]:
        """Convergence rate, counts per status and time quantiles by status, JSON-able.

        ``time_by_status[status]`` holds quantiles of the convergence time for ``converged``
        and of the time the run ended (``end_time``) for the others: exact (numpy's linear
        quantiles of the whole column), computed chunk by chunk (`evs._stream`).
        """
        t = self._tally_of_all()
        counts = t.counts
        n = t.rows
        times: dict[str, Any] = {}
        for code, name in enumerate(STATUSES):
            q = t.quantiles(code)
            if q:
                times[name] = q
        return {
            "n": n,
            "n_total": self.n_total,
            "complete": self.complete,
            "seed": self.seed,
            "converged": int(counts[0]),
            "convergence_rate": float(counts[0] / n) if n else None,
            "status_counts": {name: int(c) for name, c in zip(STATUSES, counts, strict=True)},
            "time_by_status": times,
            # False only for times off the sample grid (not a sweep's): then within dt / 2.
            "times_exact": t.exact,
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
        sweeps as points: about ``max_points`` of them, a uniform sample fixed by the trajectory
        indices (`evs._stream.sample_mask`) when there are more."""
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
        """A complete `PoseGrid` sweep with one heading per position: draw it as an image (at
        most `GRID_PIXELS` cells a side: a larger grid is drawn at every k-th cell)."""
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
        if len(self) != nx * ny or self._view.filter is not None or self._view.rows is not None:
            return False
        sx, sy = -(-nx // GRID_PIXELS), -(-ny // GRID_PIXELS)
        xs, ys = np.linspace(x0, x1, nx)[::sx], np.linspace(y0, y1, ny)[::sy]
        name = "status_code" if color == "status" else "convergence_time"
        image = np.full((len(xs), len(ys)), np.nan)
        for b in self._batches([name]):
            ix, iy = np.divmod(b["index"], ny)  # a grid's index runs over y fastest
            keep = (ix % sx == 0) & (iy % sy == 0)
            image[ix[keep] // sx, iy[keep] // sy] = b[name][keep]
        if color == "status":
            cmap = ListedColormap([STATUS_COLORS[s] for s in STATUSES])
            ax.pcolormesh(
                xs,
                ys,
                image.T,
                shading="nearest",
                cmap=cmap,
                norm=BoundaryNorm(np.arange(len(STATUSES) + 1) - 0.5, len(STATUSES)),
                rasterized=True,
            )
            counts = self._tally_of_all().counts
            for code, status in enumerate(STATUSES):
                if counts[code]:
                    ax.add_patch(
                        mpatches.Rectangle(
                            (np.nan, np.nan),
                            0,
                            0,
                            color=STATUS_COLORS[status],
                            label=f"{status} ({counts[code]})",
                        )
                    )
        else:
            import matplotlib

            t = np.ma.masked_invalid(image.T)
            grey_bad = matplotlib.colormaps["viridis"].with_extremes(bad="0.8")
            mesh = ax.pcolormesh(xs, ys, t, shading="nearest", cmap=grey_bad, rasterized=True)
            ax.figure.colorbar(mesh, ax=ax, label="convergence time (s) (grey: not converged)")
        return True

    def _sample(self, max_points: int) -> dict[str, np.ndarray]:
        """About ``max_points`` rows drawn uniformly, fixed by their indices (`sample_mask`):
        from the tally's sample where it has enough, else read a chunk at a time."""
        rate = sample_rate(len(self), max_points)
        t = self._tally_of_all()
        if t.sample is not None and rate <= t.rate:
            s = t.sample
        else:
            pieces = []
            for b in self._batches(list(SAMPLE_COLUMNS)):
                keep = sample_mask(b["index"], rate)
                pieces.append({k: np.asarray(v)[keep] for k, v in b.items()})
            s = (
                {k: np.concatenate([p[k] for p in pieces]) for k in SAMPLE_COLUMNS}
                if pieces
                else {}
            )
        if not s:
            return {
                "initial_pose": np.empty((0, 2)),
                "status_code": np.empty(0, np.uint8),
                "convergence_time": np.empty(0),
            }
        keep = sample_mask(s["index"], rate)
        return {k: v[keep] for k, v in s.items()}

    def _plot_basin_scatter(self, ax: Axes, color: str, max_points: int) -> None:
        s = self._sample(max_points)
        p, codes = s["initial_pose"], s["status_code"]
        counts = self._tally_of_all().counts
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
                        label=f"{name} ({counts[code]})",
                        marker="s",
                        linewidths=0,
                        rasterized=True,
                    )
        else:
            t = s["convergence_time"]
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
        """Histogram of the convergence time of the converged runs (from the exact time
        histogram of the tally: ``np.histogram`` of the column)."""
        ax = _axes(ax)
        t = self._tally_of_all()
        hist, edges = t.histogram(0, bins)
        ax.stairs(hist, edges, fill=True, color="tab:green")
        ax.set(
            title=f"Convergence time ({t.counts[0]} of {t.rows} converged)",
            xlabel="convergence time (s)",
            ylabel="trajectories",
        )
        ax.grid(True, alpha=0.3)
        return ax

    def plot_success_vs_gain(self, ax: Axes | None = None, bins: int = 15) -> Axes:
        """Convergence rate against the gain: one curve per diagonal entry of K (one curve if
        K is isotropic). Grids are grouped by value; random gains binned (log bins when they
        span more than a decade). Two passes over the rows, a chunk at a time."""
        ax = _axes(ax)
        rates = _GainRates(bins)
        for b in self._batches(["gain", "converged"]):
            rates.scan(b["gain"])
        for b in self._batches(["gain", "converged"]):
            rates.count(b["gain"], b["converged"])
        logx = False
        for label, x, rate, logv in rates.curves():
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


def _read_part(path: str, names: list[str], filter: Any) -> pandas.DataFrame:
    """One chunk file as a DataFrame (a partition of `SweepResult.to_dask`)."""
    import pandas as pd
    import pyarrow.parquet as pq

    df = pq.read_table(path, columns=names, filters=filter).to_pandas()
    if "status" in df:
        df["status"] = df["status"].astype(str).astype(pd.CategoricalDtype(list(STATUSES)))
    return df


#: The largest side, in cells, of a grid basin's image.
GRID_PIXELS = 2048


def _diagonal(g: np.ndarray) -> np.ndarray:
    """One column per diagonal entry of K: a stack's scalar gains are one column."""
    d: np.ndarray = (
        g[:, None] if g.ndim == 1 else g if g.ndim == 2 else np.diagonal(g, axis1=1, axis2=2)
    )
    return d


class _GainRates:
    """The convergence rate per gain value (few distinct values) or per bin, in two passes."""

    def __init__(self, bins: int) -> None:
        self.bins = bins
        self.values: list[np.ndarray] | None = None  # per entry: distinct values (None: many)
        self.lo: np.ndarray | None = None
        self.hi: np.ndarray | None = None
        self.isotropic = True
        self.total: list[np.ndarray] = []
        self.good: list[np.ndarray] = []

    def scan(self, g: np.ndarray) -> None:
        k = _diagonal(g)
        if len(k) == 0:
            return
        self.isotropic &= all(np.array_equal(k[:, 0], k[:, j]) for j in range(1, k.shape[1]))
        lo, hi = k.min(axis=0), k.max(axis=0)
        self.lo = lo if self.lo is None else np.minimum(self.lo, lo)
        self.hi = hi if self.hi is None else np.maximum(self.hi, hi)
        cap = 2 * self.bins
        if self.values is None:
            self.values = [np.unique(k[:, j]) for j in range(k.shape[1])]
        else:
            self.values = [
                v if len(v) > cap else np.union1d(v, np.unique(k[:, j]))
                for j, v in enumerate(self.values)
            ]

    def _edges(self, j: int) -> tuple[np.ndarray, bool, bool]:
        """(centres or edges, log, grouped by value) of diagonal entry j."""
        assert self.values is not None and self.lo is not None and self.hi is not None
        lo, hi = float(self.lo[j]), float(self.hi[j])
        log = bool(lo > 0 and hi / lo > 10)
        if len(self.values[j]) <= 2 * self.bins:
            return self.values[j], log, True
        edges = np.geomspace(lo, hi, self.bins + 1) if log else np.linspace(lo, hi, self.bins + 1)
        return edges, log, False

    def count(self, g: np.ndarray, conv: np.ndarray) -> None:
        k = _diagonal(g)
        if self.values is None or len(k) == 0:
            return
        for j in range(len(self.values)):
            edges, _, grouped = self._edges(j)
            if grouped:
                idx = np.searchsorted(edges, k[:, j])
                size = len(edges)
            else:
                idx = np.clip(np.searchsorted(edges, k[:, j], side="right") - 1, 0, self.bins - 1)
                size = self.bins
            t = np.bincount(idx, minlength=size)
            c = np.bincount(idx, weights=conv.astype(float), minlength=size)
            if len(self.total) <= j:
                self.total.append(t)
                self.good.append(c)
            else:
                self.total[j] += t
                self.good[j] += c

    def curves(self) -> list[tuple[str, np.ndarray, np.ndarray, bool]]:
        out = []
        for j in range(len(self.total)):
            if self.isotropic and j > 0:
                break
            edges, log, grouped = self._edges(j)
            if grouped:
                centres = edges
            elif log:
                centres = np.sqrt(edges[:-1] * edges[1:])
            else:
                centres = 0.5 * (edges[:-1] + edges[1:])
            keep = self.total[j] > 0
            label = "k" if self.isotropic else f"$k_{j + 1}$"
            out.append((label, centres[keep], self.good[j][keep] / self.total[j][keep], log))
        return out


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


def load_checkpoint_dir(path: Path, verify: bool = True) -> SweepResult:
    """A `SweepResult` backed by the chunk files of a sweep directory (``complete`` if all are
    there). ``verify``: read each file whole, one at a time, to check its checksum, its
    metadata and its index column (the summary's tally is computed on the way)."""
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
    n_total = int(desc["n"])
    tally = None
    if verify:
        rate = sample_rate(n_total)
        tally = Tally(dt=scenario.dt, rate=rate)
        chunks = []
        for i, cols in ck.finished(only=TALLY_COLUMNS):
            tally.add(cols)
            chunks.append(i)
    else:
        chunks = ck.chunk_numbers()
    data = ChunkDataset(path, scenario, desc["gain_shape"], ck.parts(chunks))
    return SweepResult._of_dataset(
        data,
        seed=desc.get("seed"),
        complete=len(chunks) == len(ck.ranges),
        n_total=n_total,
        inputs={"initial_poses": desc.get("initial_poses"), "gains": desc.get("gains")},
        tally=tally,
    )


class LazyColumns(Columns):
    """The columns of a result on disk: each read (whole, a chunk file at a time) and kept
    when first asked for."""

    def __init__(self, owner: SweepResult) -> None:
        super().__init__()
        self._owner = owner

    def _has(self, key: str) -> bool:
        return key in self._owner._names()

    def __missing__(self, key: str) -> np.ndarray:
        if not (isinstance(key, str) and self._has(key)):
            return super().__missing__(key)
        o = self._owner
        assert o._data is not None
        parts = [b[key] for b in o._data.batches(o._view, [key])]
        if parts:
            col = np.concatenate(parts)
        else:
            col = empty_columns(0, o._data.gain_shape, o.scenario)[key]
        dict.__setitem__(self, key, col)
        return col

    def __iter__(self) -> Iterator[str]:
        return iter(self._owner._names())

    def __len__(self) -> int:
        return len(self._owner._names())

    def keys(self) -> Any:
        return list(self)

    def items(self) -> Any:
        return [(k, self[k]) for k in self]

    def values(self) -> Any:
        return [self[k] for k in self]


__all__ = ["STATUSES", "SweepResult", "column_specs", "gain_names", "verify_checksum"]
