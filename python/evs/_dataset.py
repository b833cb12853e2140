"""A sweep directory's chunk files read as one table, on demand: the lazy side of `SweepResult`.

A directory written by ``evs.sweep(out=DIR)`` is a partitioned Parquet dataset: one file per
chunk of consecutive trajectories, ``DIR/chunk-NNNNNN.parquet``, in index order, beside the
manifest (``DIR/_manifest.json``; the leading ``_`` makes pyarrow, pandas, Dask and DuckDB
readers of the directory skip it). Reads project columns and push filters down to pyarrow, one
file at a time, so a selection reads only what it needs and memory holds one chunk.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ._schema import STATUSES
from ._schema import flat_names as schema_flat_names
from ._table import column_specs, columns_from_arrow, gain_names
from .errors import CheckpointError, InvalidParameterError

if TYPE_CHECKING:
    import pyarrow
    import pyarrow.dataset as pads


@dataclass(frozen=True)
class Part:
    """One chunk file: rows [start, stop) of the sweep."""

    chunk: int
    start: int
    stop: int
    path: Path


def flat_names(scenario: Any, gain_shape: Sequence[int]) -> dict[str, list[str]]:
    """Each column's flat table columns (``final_pose`` -> ``final_pose_x``, ...), in table
    order; ``status_code`` is the table's ``status``."""
    inputs, outputs = column_specs(scenario)
    out = {n: schema_flat_names(n, trail, parts) for n, (trail, _, parts) in inputs.items()}
    out["gain"] = gain_names(scenario, tuple(gain_shape))
    for name, (trail, _, parts) in outputs.items():
        out[name] = ["status"] if name == "status_code" else schema_flat_names(name, trail, parts)
    return out


@dataclass(frozen=True)
class View:
    """What of a dataset a result shows: some columns (None: all), the rows a filter keeps
    (None: all), then a range of positions among those."""

    names: tuple[str, ...] | None = None
    filter: Any = None  # a pyarrow.compute.Expression
    rows: tuple[int, int] | None = None


class ChunkDataset:
    """The chunk files of one sweep (a checkpoint directory), with its scenario."""

    def __init__(self, path: Path, scenario: Any, gain_shape: Sequence[int], parts: list[Part]):
        self.path = path
        self.scenario = scenario
        self.gain_shape = tuple(int(g) for g in gain_shape)
        self.parts = sorted(parts, key=lambda p: p.start)
        self.flat = flat_names(scenario, self.gain_shape)

    @property
    def rows(self) -> int:
        return sum(p.stop - p.start for p in self.parts)

    def check_filter(self, expr: Any) -> None:
        """`InvalidParameterError` for a filter the table cannot evaluate (a column compared
        with a value of another type, an unknown field), before any file is read."""
        if not self.parts:
            return
        import pyarrow.dataset as ds
        import pyarrow.parquet as pq

        try:
            ds.dataset(pq.read_schema(self.parts[0].path).empty_table()).to_table(filter=expr)
        except Exception as exc:  # pyarrow's own errors
            raise InvalidParameterError(f"invalid where() filter {expr}: {exc}") from exc

    def arrow_dataset(self) -> pads.Dataset:
        import pyarrow.dataset as ds

        return ds.dataset([str(p.path) for p in self.parts], format="parquet")

    def flat_of(self, names: Sequence[str]) -> list[str]:
        """The flat table columns of ``names`` (``index`` first)."""
        cols = ["index"]
        for n in names:
            for f in self.flat["status_code" if n == "status" else n]:
                if f not in cols:
                    cols.append(f)
        return cols

    def tables(self, view: View, names: Sequence[str] | None = None) -> Iterator[pyarrow.Table]:
        """The view's flat tables, one per chunk file (of the view's columns, or ``names``)."""
        import pyarrow.parquet as pq

        want = list(names if names is not None else (view.names or self.flat))
        flat = self.flat_of(want)
        lo, hi = view.rows if view.rows is not None else (0, None)
        seen = 0
        for p in self.parts:
            if hi is not None and seen >= hi:
                return
            n = p.stop - p.start
            if view.filter is None and seen + n <= lo:
                seen += n
                continue
            try:
                t = pq.read_table(p.path, columns=flat, filters=view.filter)
            except FileNotFoundError:
                raise CheckpointError(
                    f"{p.path} is missing: the sweep's directory changed since it was opened"
                ) from None
            except Exception as exc:  # OSError, or pyarrow's own: a damaged file
                raise CheckpointError(
                    f"cannot read {p.path}: {exc}; SweepResult.load(DIR) names the damaged files"
                    " and resume=True recomputes them"
                ) from exc
            n = t.num_rows
            a, b = max(0, lo - seen), n if hi is None else min(n, hi - seen)
            seen += n
            if b > a:
                yield t.slice(a, b - a)

    def batches(
        self, view: View, names: Sequence[str] | None = None
    ) -> Iterator[dict[str, np.ndarray]]:
        """The view's numpy columns (evs names: ``initial_pose`` (n, d), ...), per chunk."""
        want = list(names if names is not None else (view.names or self.flat))
        want = ["status_code" if n == "status" else n for n in want]
        if "index" not in want:
            want.insert(0, "index")
        for t in self.tables(view, want):
            yield columns_from_arrow(t, self.path, self.scenario, only=want)

    def count(self, view: View) -> int:
        if view.filter is None:
            n = self.rows
        else:
            n = self.arrow_dataset().count_rows(filter=view.filter)
        if view.rows is not None:
            lo, hi = view.rows
            n = max(0, min(n, hi) - lo)
        return n


def filter_expression(flat: dict[str, list[str]], criteria: dict[str, Any]) -> Any:
    """A pyarrow filter of ``where(**criteria)`` on a table of the flat columns ``flat`` (by
    column): a column equal to a value, or one of a list of values; ``status`` by name.
    Unknown columns and statuses are errors naming them."""
    import pyarrow.compute as pc

    flat_all = [f for fs in flat.values() for f in fs]
    expr = None
    for name, value in criteria.items():
        if name == "status_code":
            name, value = "status", _names_of_codes(value)
        if name not in flat_all:
            parts = flat.get(name, [])
            hint = f" (a vector column: filter on one of {', '.join(parts)})" if parts else ""
            raise InvalidParameterError(
                f"unknown column {name!r} in where(){hint}: the columns are {', '.join(flat_all)}"
            )
        many = isinstance(value, (list, tuple, set, frozenset, np.ndarray))
        values = list(value) if many else [value]
        if name == "status":
            bad = [v for v in values if v not in STATUSES]
            if bad:
                raise InvalidParameterError(
                    f"invalid status {bad[0]!r} in where(): must be one of {list(STATUSES)}"
                )
        term = pc.field(name).isin(values) if many else pc.field(name) == values[0]
        expr = term if expr is None else expr & term
    return expr


def _names_of_codes(value: Any) -> Any:
    many = isinstance(value, (list, tuple, set, frozenset, np.ndarray))
    codes = list(value) if many else [value]
    for c in codes:
        if (
            isinstance(c, bool)
            or not isinstance(c, (int, np.integer))
            or not 0 <= c < len(STATUSES)
        ):
            raise InvalidParameterError(
                f"invalid status_code {c!r} in where(): must be an integer in [0, {len(STATUSES)})"
            )
    names = [STATUSES[int(c)] for c in codes]
    return names if many else names[0]


__all__ = ["ChunkDataset", "Part", "View", "filter_expression", "flat_names"]
