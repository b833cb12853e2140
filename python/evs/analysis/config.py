"""The TOML files of ``evs basin | sensitivity | tune | compare``: an ``evs sweep`` config (the
scenario or stack, the real loop's tables, ``[initial_poses]``, ``[gains]``, ``[sweep]``) plus
one table named after the analysis (docs/analyses.md)."""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass
from typing import Any

from .. import sweep_config
from .._validate import check_keys
from ..errors import EvsError, InvalidParameterError
from ..sweep_config import SweepConfig

#: The keys of each analysis's table; they are the keyword arguments of its function.
KEYS: dict[str, tuple[str, ...]] = {
    "basin": (
        "axes", "cells", "starts", "per_cell", "heading", "fixed", "sampled", "half_width",
        "resolution", "budget", "paths", "confidence", "seed",
    ),
    "sensitivity": (
        "inputs", "outcome", "n", "starts_per_sample", "sampling", "confidence",
        "num_resamples", "seed",
    ),
    "tune": (
        "gain", "bounds", "objective", "constraints", "n", "trials", "sampler", "initial",
        "validate_n", "confidence", "seed",
    ),
    "compare": ("laws", "variants", "n", "confidence", "seed"),
}  # fmt: skip
ANALYSES = tuple(KEYS)


@dataclass
class AnalysisConfig:
    """A parsed analysis file: the sweep config of its other tables, the analysis's table
    (``options``) and, for ``compare``, the scenario of each variant."""

    kind: str
    sweep: SweepConfig
    options: dict[str, Any]
    variants: dict[str, Any] | None = None


def _override(doc: dict[str, Any], changes: dict[str, Any], where: str) -> dict[str, Any]:
    out = copy.deepcopy(doc)
    for dotted, value in changes.items():
        parts = str(dotted).split(".")
        if len(parts) != 2:
            raise InvalidParameterError(
                f"invalid {where}.{dotted!r}: a variant sets dotted keys 'table.key', such as"
                " 'scenario.law' or 'stack.inversion'"
            )
        table, key = parts
        if not isinstance(out.setdefault(table, {}), dict):
            raise InvalidParameterError(f"invalid {where}.{dotted!r}: {table} is not a table")
        out[table][key] = value
    return out


def parse(doc: dict[str, Any], kind: str) -> AnalysisConfig:
    """Validates a parsed document for the analysis ``kind``; every error names the key."""
    if kind not in KEYS:
        raise InvalidParameterError(f"unknown analysis {kind!r}: one of {', '.join(ANALYSES)}")
    doc = dict(doc)
    others = [k for k in ANALYSES if k in doc and k != kind]
    if others:
        raise InvalidParameterError(
            f"[{others[0]}] is the table of `evs {others[0]}`, not of `evs {kind}`"
        )
    table = doc.pop(kind, None)
    if not isinstance(table, dict):
        raise InvalidParameterError(
            f"no [{kind}] table: `evs {kind}` reads its options from it (evs example {kind})"
        )
    check_keys(kind, table, KEYS[kind])
    cfg = sweep_config.parse(doc)
    variants = None
    if kind == "compare":
        given = table.get("variants")
        if given is not None and "laws" in table:
            raise InvalidParameterError("give compare.laws or [compare.variants.NAME], not both")
        if given is not None:
            if not isinstance(given, dict) or not given:
                raise InvalidParameterError(
                    f"invalid compare.variants = {given!r}: must hold tables"
                    " [compare.variants.NAME]"
                )
            variants = {}
            for name, changes in given.items():
                where = f"compare.variants.{name}"
                if not isinstance(changes, dict):
                    raise InvalidParameterError(f"invalid {where} = {changes!r}: must be a table")
                try:
                    variants[name] = sweep_config.parse(_override(doc, changes, where)).scenario
                except EvsError as exc:
                    raise type(exc)(f"[{where}]: {exc}") from None
    return AnalysisConfig(kind=kind, sweep=cfg, options=dict(table), variants=variants)


def load(path: str | os.PathLike[str], kind: str) -> AnalysisConfig:
    """Reads and validates an analysis's TOML file; errors name the file and the key."""
    doc = sweep_config.read(path)
    try:
        return parse(doc, kind)
    except EvsError as exc:
        raise type(exc)(f"{path}: {exc}") from None


def run(cfg: AnalysisConfig, *, seed: int | None = None, progress: bool = True) -> Any:
    """Runs the analysis of a parsed file: its function with the table's keys, the sweep
    config's scenario, starts and gains (``[sweep] seed`` and ``workers`` as defaults)."""
    from . import basin, compare, sensitivity, tune

    sw = cfg.sweep
    opts = dict(cfg.options)
    opts["seed"] = seed if seed is not None else opts.get("seed", sw.seed)
    common: dict[str, Any] = {"progress": progress, "workers": sw.workers}
    try:
        if cfg.kind == "basin":
            if "axes" not in opts:
                raise InvalidParameterError(
                    "basin.axes missing: e.g. axes = { x = [-4, 12], y = [-5, 11] }"
                )
            return basin(sw.scenario, opts.pop("axes"), **opts, **common)
        if cfg.kind == "sensitivity":
            if "inputs" not in opts:
                raise InvalidParameterError(
                    'sensitivity.inputs missing: e.g. inputs = { "timing.latency" = [0, 16] }'
                )
            return sensitivity(
                sw.scenario, opts.pop("inputs"), initial_poses=sw.initial_poses,
                gains=sw.gains, **opts, **common,
            )  # fmt: skip
        if cfg.kind == "tune":
            opts.setdefault("n", sw.n or 500)
            return tune(sw.scenario, initial_poses=sw.initial_poses, **opts, **common)
        variants = cfg.variants
        laws = opts.pop("laws", None)
        opts.pop("variants", None)
        opts.setdefault("n", sw.n)
        if variants is None:
            if laws is None:
                raise InvalidParameterError(
                    "compare needs laws = [...] or [compare.variants.NAME] tables"
                )
            return compare(sw.scenario, sw.initial_poses, sw.gains, laws=laws, **opts, **common)
        return compare(variants, sw.initial_poses, sw.gains, **opts, **common)
    except TypeError as exc:  # a value of the wrong kind for a keyword
        raise InvalidParameterError(f"[{cfg.kind}]: {exc}") from None


__all__ = ["ANALYSES", "KEYS", "AnalysisConfig", "load", "parse", "run"]
