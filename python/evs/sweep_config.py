"""The TOML configuration of ``evs sweep`` (format documented in docs/sweep.md)."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import samplers
from ._validate import check_keys
from .errors import EvsError, InvalidParameterError
from .realism import PARTS, Barrier
from .scenario import Scenario
from .stack import StackScenario

#: The tables of the real loop (docs/realism.md), one per part of `Scenario`.
REALISM_TABLES = tuple(cls.key for cls in PARTS)
TABLES = (
    "scenario",
    "sweep",
    "initial_poses",
    "gains",
    "output",
    *REALISM_TABLES,
    "barrier",
    "stack",
)
SWEEP_KEYS = ("n", "seed", "chunk_size", "workers", "record", "record_every")
OUTPUT_KEYS = ("basin_color", "dpi")


@dataclass
class SweepConfig:
    scenario: Scenario
    initial_poses: samplers.PoseSampler | None
    gains: samplers.GainSampler | None
    n: int | None = None
    seed: int = 0
    chunk_size: int | None = None
    workers: int | None = None
    record: list[int] = field(default_factory=list)
    record_every: int = 10
    basin_color: str = "status"
    dpi: int = 120

    def sweep_kwargs(self) -> dict[str, Any]:
        return dict(
            initial_poses=self.initial_poses,
            gains=self.gains,
            n=self.n,
            seed=self.seed,
            chunk_size=self.chunk_size,
            workers=self.workers,
            record=self.record,
            record_every=self.record_every,
        )


def _table(doc: dict[str, Any], name: str) -> dict[str, Any] | None:
    v = doc.get(name)
    if v is None:
        return None
    if not isinstance(v, dict):
        raise InvalidParameterError(f"[{name}] must be a table, got {name} = {v!r}")
    return v


def _int(table: dict[str, Any], key: str, where: str, lo: int, default: Any) -> Any:
    if key not in table:
        return default
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise InvalidParameterError(f"invalid {where}.{key} = {v!r}: must be an integer >= {lo}")
    return v


def parse(doc: dict[str, Any]) -> SweepConfig:
    """Validates a parsed TOML document; every error names the key."""
    check_keys("", doc, TABLES)
    sc_table = _table(doc, "scenario") or {}
    try:
        scenario = Scenario.from_dict(sc_table)
    except EvsError as exc:
        raise type(exc)(f"[scenario]: {exc}") from None
    except TypeError as exc:
        raise InvalidParameterError(f"[scenario]: {exc}") from None
    parts = {}
    for cls in PARTS:
        table = _table(doc, cls.key)
        if table is None:
            continue
        if cls.key in sc_table:
            raise InvalidParameterError(
                f"{cls.key} is given twice, as [{cls.key}] and as scenario.{cls.key}: keep one"
            )
        parts[cls.key] = cls.from_dict(
            table
        )  # errors name the key (camera.fov, timing.latency, ...)
    barrier = _table(doc, "barrier")  # the safe set of law = "barrier" (docs/safe_law.md)
    if barrier is not None:
        if "barrier" in sc_table:
            raise InvalidParameterError(
                "barrier is given twice, as [barrier] and as scenario.barrier: keep one"
            )
        parts["barrier"] = Barrier.from_dict(barrier)  # errors name the key (barrier.fov, ...)
    if parts:
        # Apart from [scenario]: a control period that is no multiple of dt names
        # timing.control_period.
        scenario = scenario.replace(**parts)

    if doc.get("stack") is not None:
        scenario = _stack_scenario(doc)  # a general stack (docs/stacks.md) instead of the 2×2 loop

    poses_t, gains_t = _table(doc, "initial_poses"), _table(doc, "gains")
    poses = samplers.from_config("pose", poses_t, "initial_poses") if poses_t is not None else None
    gains = samplers.from_config("gain", gains_t, "gains") if gains_t is not None else None

    sw = _table(doc, "sweep") or {}
    check_keys("sweep", sw, SWEEP_KEYS)
    record = sw.get("record", [])
    if not (
        isinstance(record, list)
        and all(isinstance(r, int) and not isinstance(r, bool) and r >= 0 for r in record)
    ):
        raise InvalidParameterError(
            f"invalid sweep.record = {record!r}: must be a list of trajectory indices"
            " (integers >= 0)"
        )

    out = _table(doc, "output") or {}
    check_keys("output", out, OUTPUT_KEYS)
    color = out.get("basin_color", "status")
    if color not in ("status", "convergence_time"):
        raise InvalidParameterError(
            f"invalid output.basin_color = {color!r}: must be 'status' or 'convergence_time'"
        )
    return SweepConfig(
        scenario=scenario,
        initial_poses=poses,  # type: ignore[arg-type]
        gains=gains,  # type: ignore[arg-type]
        n=_int(sw, "n", "sweep", 1, None),
        seed=_int(sw, "seed", "sweep", 0, 0),
        chunk_size=_int(sw, "chunk_size", "sweep", 1, None),
        workers=_int(sw, "workers", "sweep", 1, None),
        record=list(record),
        record_every=_int(sw, "record_every", "sweep", 1, 10),
        basin_color=color,
        dpi=_int(out, "dpi", "output", 10, 120),
    )


def _stack_scenario(doc: dict[str, Any]) -> Any:
    """The `StackScenario` of a ``[stack]`` table (with its ``[[stack.sensors]]``); the 2×2
    loop's tables do not apply to it."""
    clash = [t for t in ("scenario", *REALISM_TABLES, "barrier") if t in doc]
    if clash:
        raise InvalidParameterError(
            "[stack] replaces the camera + sonar scenario: remove"
            f" [{'], ['.join(clash)}] (they do not apply to a stack)"
        )
    table = _table(doc, "stack")
    try:
        return StackScenario.from_config(table, "stack")
    except EvsError as exc:
        msg = str(exc)
        raise type(exc)(msg if "stack." in msg else f"[stack]: {msg}") from None
    except TypeError as exc:
        raise InvalidParameterError(f"[stack]: {exc}") from None


def load(path: str | os.PathLike[str]) -> SweepConfig:
    """Reads and validates a sweep's TOML file; every error names the file (and the key)."""
    doc = read(path)
    try:
        return parse(doc)
    except EvsError as exc:
        raise type(exc)(f"{path}: {exc}") from None


def read(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A TOML file's document; an unreadable or invalid file is an error naming it."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib  # type: ignore[import-not-found,unused-ignore]

    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
        doc: dict[str, Any] = tomllib.loads(text)
    except FileNotFoundError:
        raise InvalidParameterError(f"config file {str(path)!r} not found") from None
    except UnicodeDecodeError as exc:
        line = exc.object[: exc.start].count(b"\n") + 1
        raise InvalidParameterError(
            f"{path}: not valid TOML: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at"
            f" line {line}, offset {exc.start}); save the file as UTF-8"
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise InvalidParameterError(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise InvalidParameterError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return doc


__all__ = ["SweepConfig", "load", "parse", "read"]
