"""Coercion of user input into the float arrays the core expects, with errors naming the value."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .errors import InvalidParameterError, ShapeError


def as_float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InvalidParameterError(f"invalid {name} = {value!r}: must be a real number")
    return float(value)


def as_vector(name: str, value: Any, n: int) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(
            f"invalid {name} = {value!r}: must be {n} real numbers"
        ) from exc
    if arr.shape != (n,):
        raise ShapeError(f"{name} has shape {arr.shape}, expected ({n},)")
    if not np.all(np.isfinite(arr)):
        raise InvalidParameterError(f"invalid {name} = {value!r}: must be finite")
    return tuple(float(v) for v in arr)


def as_gain(value: Any) -> tuple[tuple[float, float], tuple[float, float]]:
    """A pair (diagonal K) or a 2×2 matrix, as a nested tuple. Definiteness is checked by the
    core."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(
            f"invalid gain = {value!r}: must be a pair or a 2x2 matrix"
        ) from exc
    if arr.shape == (2,):
        arr = np.diag(arr)
    elif arr.shape == ():
        arr = np.diag([float(arr)] * 2)  # not eye * k: inf * 0 would warn and turn into nan
    if arr.shape != (2, 2):
        raise ShapeError(f"gain has shape {np.shape(value)}, expected (2,) or (2, 2)")
    if not np.all(np.isfinite(arr)):
        raise InvalidParameterError(f"invalid gain = {value!r}: must be finite")
    return ((float(arr[0, 0]), float(arr[0, 1])), (float(arr[1, 0]), float(arr[1, 1])))


def check_keys(where: str, d: Any, known: Any, context: str = "") -> None:
    """Refuses keys of the dict ``d`` that are not in ``known``: an `InvalidParameterError`
    naming each as ``where.key`` (``where`` is the table or object, e.g. ``"stack"``,
    ``"sensors[1]"``; empty: the bare key), then ``context`` (e.g. ``" for a range sensor"``),
    then the known keys in the order given."""
    known = list(known)
    unknown = sorted((k for k in d if k not in known), key=str)
    if unknown:
        names = ", ".join(f"{where}.{k}" if where else str(k) for k in unknown)
        raise InvalidParameterError(f"unknown key(s) {names}{context}; known: {known}")


def finite_or_nan(x: float) -> float:
    return x if math.isfinite(x) else math.nan
