"""The column schema of every sweep, table, Parquet file and checkpoint, read from the core
(`evs._core.outcome_schema()`, defined once in rust/evs-core/src/outcome.rs).

A scenario describes its columns by a `Layout` (the loop that runs it and the labels of its pose
coordinates, features, inputs and gains); everything else is the schema's.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _core

#: The schema's fields (dicts: name, role, shape, dtype, unit, loops, description), in table
#: order.
FIELDS: tuple[dict[str, Any], ...] = tuple(_core.outcome_schema())

#: The statuses a run can end with, by code (`status_code` indexes them).
STATUSES: tuple[str, ...] = tuple(_core.STATUS_NAMES)

#: A flat-table column spec: name -> (trailing shape, dtype, names of the flat parts).
Spec = dict[str, tuple[tuple[int, ...], Any, tuple[str, ...]]]

#: Column names of earlier versions -> the schema's (read with a DeprecationWarning).
RENAMED: dict[str, str] = {
    "final_s": "final_features",
    "peak_abs_u": "peak_input",
    "peak_u": "peak_input",
}


def renamed(old: str, new: str, stacklevel: int = 3) -> None:
    warnings.warn(
        f"{old!r} is deprecated: use {new!r}",
        DeprecationWarning,
        stacklevel=stacklevel,
    )


@dataclass(frozen=True)
class Layout:
    """The shape of one scenario's columns: the ``loop`` that runs it (a name in the schema's
    ``loops``) and the labels of its pose coordinates, features and inputs, by which vector
    columns are split in flat tables (``final_pose_x``); ``gains`` maps each gain row shape
    the scenario accepts to the labels of its flat columns (none: the one column ``gain``)."""

    loop: str
    pose: tuple[str, ...]
    features: tuple[str, ...]
    inputs: tuple[str, ...]
    gains: tuple[tuple[tuple[int, ...], tuple[str, ...]], ...]

    def _parts(self, shape: str) -> tuple[str, ...]:
        return {"pose": self.pose, "feature": self.features, "input": self.inputs}.get(shape, ())

    def fields(self, role: str | None = None) -> list[dict[str, Any]]:
        """The schema's fields this loop reports (of one ``role``, input or outcome)."""
        return [
            f for f in FIELDS if self.loop in f["loops"] and (role is None or f["role"] == role)
        ]

    def specs(self) -> tuple[Spec, Spec]:
        """(input columns but the gain, outcome columns): trailing shape, dtype, flat parts."""
        out: tuple[Spec, Spec] = ({}, {})
        for f in self.fields():
            if f["shape"] == "gain":
                continue
            parts = self._parts(f["shape"])
            trail = (len(parts),) if parts else ()
            out[f["role"] != "input"][f["name"]] = (trail, np.dtype(f["dtype"]), parts)
        return out

    @property
    def gain_shapes(self) -> list[tuple[int, ...]]:
        return [shape for shape, _ in self.gains]

    def gain_names(self, trail: tuple[int, ...]) -> list[str]:
        """Flat column names of a gain row of shape ``trail``."""
        parts = dict(self.gains)[tuple(trail)]
        return [f"gain_{p}" for p in parts] if parts else ["gain"]


def flat_names(name: str, trail: tuple[int, ...], parts: tuple[str, ...]) -> list[str]:
    return [name] if not trail else [f"{name}_{p}" for p in parts]


class Columns(dict[str, np.ndarray]):
    """A result's columns by the schema's names; the names of earlier versions still read,
    with a DeprecationWarning (``steps_run``: ``samples − 1``, at least 0)."""

    def _has(self, key: str) -> bool:
        return dict.__contains__(self, key)

    def _old(self, key: object) -> str | None:
        if isinstance(key, str) and not self._has(key):
            if key in RENAMED and self._has(RENAMED[key]):
                return RENAMED[key]
            if key == "steps_run" and self._has("samples"):
                return key
        return None

    def __missing__(self, key: str) -> np.ndarray:
        new = self._old(key)
        if new is None:
            raise KeyError(key)
        if new == "steps_run":
            renamed("steps_run", "samples", 4)
            steps: np.ndarray = np.maximum(self["samples"] - 1, 0)
            return steps
        renamed(key, new, 4)
        col: np.ndarray = self[new]
        return col

    def __contains__(self, key: object) -> bool:
        return (isinstance(key, str) and self._has(key)) or self._old(key) is not None

    def get(self, key: str, default: Any = None) -> Any:
        return self[key] if key in self else default


def markdown_table() -> str:
    """The schema as the Markdown table of docs/outcomes.md (a test keeps the two equal)."""
    loops = {"bearing_range": "2×2", "stack": "stack"}
    rows = [
        "| column | role | shape | dtype | unit | loops | description |",
        "|---|---|---|---|---|---|---|",
    ]
    for f in FIELDS:
        where = ", ".join(loops[x] for x in f["loops"])
        rows.append(
            f"| `{f['name']}` | {f['role']} | {f['shape']} | {f['dtype']} | {f['unit'] or '–'} "
            f"| {where} | {f['description']} |"
        )
    return "\n".join(rows) + "\n"
