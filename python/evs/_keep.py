"""Results people can keep: a trajectory as a table (`to_pandas`), as a file with its scenario
(`save` / `load_trajectory`: Parquet or npz) and as a compact HTML summary (`_repr_html_`).

One layout for every trajectory kind (`evs.Trajectory`, `evs.StackTrajectory`): a per-sample
array field is one column (``t``, ``condition``) or one column per part, named by the scenario's
layout as in a sweep's table (``pose_x``, ``s_gamma``, ``u_1``; a stack's ``s_0``, ``u_0``).
Everything else (the outcome scalars, ``peak_input``, ``final_error``, ...) and the scenario
travel in the file's metadata as JSON, whose floats read back to the bit (`evs._files.to_json`).
"""

from __future__ import annotations

import dataclasses
import html
import io
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _core
from ._files import from_json, io_error, read_parquet, to_json, write_atomic, write_parquet_atomic
from .errors import CheckpointError, EvsError, InvalidParameterError, MissingDependencyError

if TYPE_CHECKING:
    import pandas

#: The ``format`` of a saved trajectory's metadata; ``kind`` names the class.
FORMAT = "evs.Trajectory"
FORMAT_VERSION = 1
#: File suffixes by format.
FORMATS = {".parquet": "parquet", ".pq": "parquet", ".npz": "npz"}
#: Fields with one row per sample (the columns of the table).
SAMPLE_FIELDS = ("t", "pose", "s", "u", "measured", "landmark", "target_path", "condition")
_META_KEY = "__evs__"


def _parts(tr: Any, name: str, width: int) -> tuple[str, ...]:
    """The labels of a per-sample field's columns: the scenario's layout (as in a sweep's
    table), x/y for the 2×2 loop's body-frame target and target path."""
    layout = tr.scenario._layout
    parts: tuple[str, ...] = {
        "pose": layout.pose,
        "s": layout.features,
        "measured": layout.features,
        "u": layout.inputs,
        "landmark": ("x", "y"),
        "target_path": ("x", "y"),
    }.get(name, ())
    return parts if len(parts) == width else tuple(str(j) for j in range(width))


def sample_columns(tr: Any) -> dict[str, list[tuple[str, np.ndarray]]]:
    """For each per-sample array field that is set, its (column name, 1-D array) pairs."""
    out: dict[str, list[tuple[str, np.ndarray]]] = {}
    for name in SAMPLE_FIELDS:
        arr = getattr(tr, name, None)
        if arr is None:
            continue
        arr = np.asarray(arr)
        if arr.ndim == 1:
            out[name] = [(name, arr)]
        else:
            parts = _parts(tr, name, arr.shape[1])
            out[name] = [(f"{name}_{p}", arr[:, j]) for j, p in enumerate(parts)]
    return out


def to_pandas(tr: Any) -> pandas.DataFrame:
    """One row per sample, one column per part of each per-sample array (`sample_columns`)."""
    try:
        import pandas as pd
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError("to_pandas needs pandas: pip install 'evs[pandas]'") from exc
    cols = {c: a for pairs in sample_columns(tr).values() for c, a in pairs}
    return pd.DataFrame(cols)


def _scalar(v: Any) -> Any:
    """A field value as JSON: numbers and strings as they are, arrays tagged with their dtype."""
    if isinstance(v, np.ndarray):
        return {"array": v.tolist(), "dtype": v.dtype.str, "shape": list(v.shape)}
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return v


def _unscalar(v: Any) -> Any:
    if isinstance(v, dict) and "array" in v:
        return np.array(v["array"], dtype=np.dtype(v["dtype"])).reshape(v["shape"])
    return v


def _metadata(tr: Any) -> dict[str, Any]:
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(tr):
        if f.name == "scenario" or f.name in SAMPLE_FIELDS:
            continue
        fields[f.name] = _scalar(getattr(tr, f.name))
    return {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "kind": type(tr).__name__,
        "evs_version": _core.__version__,
        "scenario": tr.scenario.to_dict(),
        "fields": fields,
        # Per-sample field -> its columns, and its rank (a 1-D field is one column).
        "columns": {
            name: {"names": [c for c, _ in pairs], "ndim": int(np.ndim(getattr(tr, name)))}
            for name, pairs in sample_columns(tr).items()
        },
        "checksum": "sha256",
    }


def file_format(path: Path, fmt: str | None) -> str:
    """The format, "parquet" or "npz", from ``fmt`` or else the suffix;
    `InvalidParameterError` naming either when it is none of these."""
    if fmt is not None:
        if fmt not in ("parquet", "npz"):
            raise InvalidParameterError(f"invalid format = {fmt!r}: must be 'parquet' or 'npz'")
        return fmt
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise InvalidParameterError(
            f"invalid path = {str(path)!r}: unknown suffix {suffix!r}; use one of "
            f"{sorted(FORMATS)} or pass format='parquet' | 'npz'"
        )
    return FORMATS[suffix]


def save(tr: Any, path: str | os.PathLike[str], fmt: str | None = None) -> Path:
    """Writes ``tr`` and its scenario to ``path`` atomically (`evs._files.write_atomic`)."""
    path = Path(path)
    kind = file_format(path, fmt)
    meta = _metadata(tr)
    if kind == "parquet":
        import pyarrow as pa

        pairs = [p for ps in sample_columns(tr).values() for p in ps]
        table = pa.Table.from_arrays(
            [pa.array(np.ascontiguousarray(a)) for _, a in pairs], names=[c for c, _ in pairs]
        ).replace_schema_metadata({"evs": to_json(meta)})
        write_parquet_atomic(table, path)
    else:
        arrays = {name: np.asarray(getattr(tr, name)) for name in meta["columns"]}
        arrays[_META_KEY] = np.array(to_json(meta))

        def write(f: Any) -> None:
            buf = io.BytesIO()  # np.savez seeks; write the finished archive in one piece
            savez: Any = np.savez  # its stubs take the keyword arrays for its own options
            savez(buf, **arrays)
            f.write(buf.getvalue())

        write_atomic(path, "wb", write)
    return path


def _check_meta(meta: Any, path: Path) -> dict[str, Any]:
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a saved evs trajectory (no evs.Trajectory metadata)")
    if meta.get("version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has trajectory format version {meta.get('version')!r}, expected "
            f"{FORMAT_VERSION}"
        )
    return meta


def load(path: str | os.PathLike[str], fmt: str | None = None) -> Any:
    """The trajectory ``save`` wrote, of its own class, with its scenario rebuilt."""
    from ._table import scenario_from_dict
    from .stack import StackTrajectory
    from .trajectory import Trajectory

    path = Path(path)
    kind = file_format(path, fmt)
    arrays: dict[str, np.ndarray] = {}
    try:
        if kind == "parquet":
            table = read_parquet(path, checksum=True)
            try:
                meta = _check_meta(from_json((table.schema.metadata or {})[b"evs"]), path)
            except (KeyError, ValueError) as exc:
                raise CheckpointError(f"{path} is not a saved evs trajectory: {exc}") from exc
            for name, spec in meta["columns"].items():
                cols = [table.column(c).to_numpy() for c in spec["names"]]
                arrays[name] = cols[0] if spec["ndim"] == 1 else np.column_stack(cols)
        else:
            try:
                with np.load(path, allow_pickle=False) as z:
                    meta = _check_meta(from_json(str(z[_META_KEY])), path)
                    for name in meta["columns"]:
                        arrays[name] = z[name]
            except (KeyError, ValueError, EOFError) as exc:
                raise CheckpointError(f"{path} is not a saved evs trajectory: {exc}") from exc
    except FileNotFoundError as exc:
        raise io_error("read", path, exc) from exc
    except OSError as exc:
        if isinstance(exc, CheckpointError):
            raise
        raise io_error("read", path, exc) from exc
    classes = {"Trajectory": Trajectory, "StackTrajectory": StackTrajectory}
    cls = classes.get(meta.get("kind", ""))
    if cls is None:
        raise CheckpointError(f"{path}: unknown trajectory kind {meta.get('kind')!r}")
    try:
        scenario = scenario_from_dict(meta["scenario"])
    except (KeyError, TypeError, EvsError) as exc:
        raise CheckpointError(f"{path}: bad scenario metadata: {exc}") from exc
    fields = {k: _unscalar(v) for k, v in meta["fields"].items()}
    return cls(scenario=scenario, **arrays, **fields)


# -- HTML summaries (Jupyter) --


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "—" if math.isnan(v) else f"{v:.6g}"
    return html.escape(str(v))


def html_table(title: str, rows: list[tuple[str, Any]], extra: str = "") -> str:
    """A small two-column table with a bold caption."""
    body = "".join(
        f"<tr><th style='text-align:left'>{html.escape(k)}</th>"
        f"<td style='text-align:right'>{_fmt(v)}</td></tr>"
        for k, v in rows
    )
    return f"<div><b>{html.escape(title)}</b><table>{body}</table>{extra}</div>"


def trajectory_html(tr: Any) -> str:
    """What a trajectory's ``_repr_html_`` shows: how it ended and its outcome metrics."""
    err = np.asarray(tr.final_error)
    rows: list[tuple[str, Any]] = [
        ("status", tr.status),
        ("samples", len(tr)),
        ("t end (s)", float(tr.t[-1]) if len(tr) else math.nan),
        ("convergence time (s)", float(tr.convergence_time)),
        ("‖s − s*‖ at the end", float(np.linalg.norm(err))),
        ("path length (m)", float(tr.path_length)),
        ("min range (m)", float(tr.min_range)),
        ("peak |u|", np.array2string(np.asarray(tr.peak_input), precision=4)),
    ]
    return html_table(f"evs.{type(tr).__name__}", rows)


def sweep_html(res: Any) -> str:
    """What ``SweepResult._repr_html_`` shows: the size, the convergence rate and, per status,
    its count, share and median time (convergence time for converged runs, end time else)."""
    s = res.summary()
    head: list[tuple[str, Any]] = [
        ("trajectories", s["n"] if s["complete"] else f"{s['n']} of {s['n_total']} (incomplete)"),
        ("seed", s["seed"]),
        (
            "convergence rate",
            math.nan if s["convergence_rate"] is None else float(s["convergence_rate"]),
        ),
    ]
    lines = [
        "<tr><th style='text-align:left'>status</th><th>count</th><th>share</th>"
        "<th>median time (s)</th></tr>"
    ]
    for name, count in s["status_counts"].items():
        q = s["time_by_status"].get(name) or {}
        share = f"{count / s['n']:.2%}" if s["n"] else "—"
        median = _fmt(float(q["median"])) if q else "—"
        lines.append(
            f"<tr><td>{html.escape(name)}</td><td style='text-align:right'>{count}</td>"
            f"<td style='text-align:right'>{share}</td>"
            f"<td style='text-align:right'>{median}</td></tr>"
        )
    return html_table("evs.SweepResult", head, "<table>" + "".join(lines) + "</table>")


def load_trajectory(path: str | os.PathLike[str], format: str | None = None) -> Any:
    """Reads a trajectory written by ``Trajectory.save`` or ``StackTrajectory.save``.

    Parameters
    ----------
    path : a ``.parquet`` or ``.npz`` file.
    format : "parquet" or "npz" to override the suffix.

    Returns
    -------
    evs.Trajectory or evs.StackTrajectory
        The saved trajectory, of its own class, equal to it bit for bit, with its scenario.

    Raises
    ------
    InvalidParameterError
        An unknown suffix or ``format``.
    CheckpointError
        The file is damaged (its checksum), or not a saved trajectory.
    CheckpointIOError
        The file cannot be read.

    Examples
    --------
    >>> import evs
    >>> tr = evs.simulate(evs.Scenario.paper(), every=100)
    >>> tr.save("paper.parquet")  # doctest: +SKIP
    >>> evs.load_trajectory("paper.parquet").status  # doctest: +SKIP
    'converged'
    """
    return load(path, format)
