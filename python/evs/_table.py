"""A sweep's numpy columns and its flat Arrow table, by the core's outcome schema
(`evs._schema`); the scenario a table's metadata describes."""

from __future__ import annotations

from collections.abc import Collection, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ._files import from_json
from ._schema import RENAMED, STATUSES, Layout, Spec, flat_names
from .errors import CheckpointError
from .scenario import BEARING_RANGE_LAYOUT, Scenario
from .stack import StackScenario

if TYPE_CHECKING:
    import pyarrow


def _layout(scenario: Any) -> Layout:
    """The column layout of ``scenario`` (None: the 2×2 loop's)."""
    layout: Layout = BEARING_RANGE_LAYOUT if scenario is None else scenario._layout
    return layout


def column_specs(scenario: Any) -> tuple[Spec, Spec]:
    """(input columns but the gain, outcome columns) of a sweep of ``scenario``, from the
    core's outcome schema (evs._schema): trailing shape, dtype, names of the flat parts."""
    return _layout(scenario).specs()


def gain_names(scenario: Any, trail: tuple[int, ...]) -> list[str]:
    """Flat column names of a gain of shape ``trail``: a stack's ``gain`` (scalar), ``gain_i``
    (diagonal) or ``gain_i_j`` (matrix); the 2×2 loop's ``gain_k1``, ... or ``gain_00``, ..."""
    return _layout(scenario).gain_names(trail)


def scenario_from_dict(d: Any) -> Scenario | StackScenario:
    """A `Scenario` or, for a dict with a ``stack``, a `StackScenario` (sweep metadata)."""
    if isinstance(d, dict) and "stack" in d:
        return StackScenario.from_dict(d)
    return Scenario.from_dict(d)


FORMAT = "evs.SweepResult"
FORMAT_VERSION = 1

#: Colours of the statuses in plots.


def empty_columns(n: int, gain_shape: Sequence[int], scenario: Any = None) -> dict[str, np.ndarray]:
    inputs, outputs = column_specs(scenario)
    cols = {name: np.empty((n, *trail), dtype) for name, (trail, dtype, _) in inputs.items()}
    cols["gain"] = np.empty((n, *gain_shape))
    for name, (trail, dtype, _) in outputs.items():
        cols[name] = np.empty((n, *trail), dtype)
    return cols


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
    table: pyarrow.Table,
    path: Any = "table",
    scenario: Any = None,
    only: Collection[str] | None = None,
) -> dict[str, np.ndarray]:
    """The numpy columns of a table written by `SweepResult.to_arrow` (of a sweep of
    ``scenario``: a `StackScenario` has its own columns; None: the 2×2 loop's); ``only``: just
    these columns (the table may then hold just their flat columns)."""
    import pyarrow as pa

    names = set(table.column_names)

    def col(name: str) -> np.ndarray:
        if name not in names:
            raise CheckpointError(f"{path} lacks column {name!r}")
        arr: np.ndarray = table.column(name).to_numpy()
        return arr

    out: dict[str, np.ndarray] = {}
    inputs, outputs = column_specs(scenario)
    legacy: list[str] = []
    for name, (trail, dtype, parts) in {**inputs, **outputs}.items():
        if only is not None and name not in only:
            continue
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
        flat_cols = flat_names(name, trail, parts)
        if flat_cols[0] not in names:
            # A table of an earlier version: the column under its old name, or derived below.
            old = [o for o, new in RENAMED.items() if new == name]
            found = [o for o in old if flat_names(o, trail, parts)[0] in names]
            if not found:
                legacy.append(name)
                continue
            flat_cols = flat_names(found[0], trail, parts)
        flat = [col(f) for f in flat_cols]
        arr = np.stack(flat, axis=1) if trail else flat[0]
        out[name] = np.ascontiguousarray(arr, dtype=dtype)
    for name in legacy:
        out[name] = _legacy_column(name, out, table, names, scenario, path)
    if only is not None and "gain" not in only:
        return out
    layout = _layout(scenario)
    for trail in layout.gain_shapes:
        gain_cols = layout.gain_names(trail)
        if gain_cols[0] in names:
            out["gain"] = np.ascontiguousarray(
                np.stack([col(p) for p in gain_cols], axis=1).reshape((-1, *trail)),
                dtype=np.float64,
            )
            break
    else:
        raise CheckpointError(f"{path} lacks the gain columns")
    return out


def _legacy_column(
    name: str,
    out: dict[str, np.ndarray],
    table: pyarrow.Table,
    names: set[str],
    scenario: Any,
    path: Any,
) -> np.ndarray:
    """A schema column that a stack table of an earlier version stored otherwise: ``samples``
    as ``steps_run`` (the index of the last valid sample, 0 also for an invalid start: told
    apart by its NaN features), ``final_error`` as ‖s − s*‖₂ (recomputed per feature)."""
    if name == "samples" and "steps_run" in names and "final_features" in out:
        steps = table.column("steps_run").to_numpy().astype(np.int64)
        ran = ~np.isnan(out["final_features"]).any(axis=1)
        samples: np.ndarray = np.where(ran, steps + 1, 0)
        return samples
    if name == "final_error" and "final_features" in out and scenario is not None:
        error: np.ndarray = out["final_features"] - scenario.desired_features
        return error
    raise CheckpointError(f"{path} lacks column {name!r}")
