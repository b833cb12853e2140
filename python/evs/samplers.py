"""Samplers of initial poses and gains for `evs.sweep`.

Every sampler is *counter-based*: row ``i`` of a draw depends only on ``(seed, i)``, never on how
the rows are split into chunks, on the number of workers or on the executor. Random samplers
cut the index range into fixed blocks of `BLOCK` rows; block ``b`` of a stream comes from its own
PCG64 generator seeded with ``SeedSequence([seed, stream, b])``, so any chunk ``[a, b)`` is
regenerated on the worker that simulates it. Grids compute row ``i`` from ``i`` directly.

Pose samplers return ``(n, 3)`` rows ``(x, y, theta)`` in the world frame (`SpatialBox`:
``(n, 6)`` rows ``(x, y, z, rx, ry, rz)`` for a spatial stack); gain samplers return ``(n, 2)``
rows ``(k1, k2)``, the diagonal of ``K`` (a stack's sweep takes k1 alone from an isotropic one).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from ._validate import check_keys
from .errors import InvalidParameterError

if TYPE_CHECKING:
    from .scenario import Scenario

#: Rows per generator block. A constant of the format: changing it changes every draw.
BLOCK = 2**16

#: Independent streams, so that poses and gains drawn with one seed are unrelated.
POSE_STREAM = 0
GAIN_STREAM = 1


def uniforms(seed: int, stream: int, start: int, stop: int, k: int) -> np.ndarray:
    """Rows ``[start, stop)`` of the ``(∞, k)`` array of U[0, 1) numbers of ``(seed, stream)``."""
    out = np.empty((max(stop - start, 0), k))
    if stop <= start:
        return out
    for b in range(start // BLOCK, (stop - 1) // BLOCK + 1):
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, stream, b])))
        lo, hi = max(start, b * BLOCK), min(stop, (b + 1) * BLOCK)
        # A generator fills arrays in C order, so the first m rows of a block are the same
        # whether m or BLOCK rows are asked for: draw only up to the last row needed.
        block = rng.random((hi - b * BLOCK, k))
        out[lo - start : hi - start] = block[lo - b * BLOCK :]
    return out


def check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidParameterError(f"invalid seed = {seed!r}: must be an integer >= 0")
    return int(seed)


def _range(
    name: str, value: Any, *, positive: bool = False, nonneg: bool = False
) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise InvalidParameterError(
            f"invalid {name} = {value!r}: must be a pair (low, high) of real numbers"
        ) from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise InvalidParameterError(f"invalid {name} = {value!r}: must be finite with low <= high")
    if not math.isfinite(hi - lo):  # low + (high - low) u would draw inf and nan
        raise InvalidParameterError(f"invalid {name} = {value!r}: high - low overflows")
    if positive and lo <= 0:
        raise InvalidParameterError(f"invalid {name} = {value!r}: must be > 0")
    if nonneg and lo < 0:
        raise InvalidParameterError(f"invalid {name} = {value!r}: must be >= 0")
    return lo, hi


def _axis(name: str, value: Any, *, positive: bool = False) -> tuple[float, float, int]:
    """A grid axis: a number (one value) or ``(low, high, count)`` (``np.linspace``)."""
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        v = float(value)
        lo, hi, n = v, v, 1
    else:
        try:
            lo, hi, n = value
        except (TypeError, ValueError):
            raise InvalidParameterError(
                f"invalid {name} = {value!r}: must be a number or (low, high, count)"
            ) from None
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise InvalidParameterError(
                f"invalid {name} = {value!r}: count must be an integer >= 1"
            )
        lo, hi = _range(name, (lo, hi))
        n = int(n)
    if not math.isfinite(lo):
        raise InvalidParameterError(f"invalid {name} = {value!r}: must be finite")
    if positive and lo <= 0:
        raise InvalidParameterError(f"invalid {name} = {value!r}: must be > 0")
    return lo, hi, n


def _heading(value: Any) -> str:
    if value not in ("world", "target"):
        raise InvalidParameterError(
            f"invalid heading = {value!r}: must be 'world' (theta absolute) or 'target'"
            " (theta relative to the bearing to the target)"
        )
    return str(value)


def _bearing_to(target: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    out: np.ndarray = np.arctan2(target[1] - y, target[0] - x)
    return out


def _target(scenario: Scenario | None, center: Any, who: str) -> np.ndarray:
    if center is not None:
        return np.asarray(center, dtype=np.float64)
    if scenario is None:
        raise InvalidParameterError(
            f"{who} needs the scenario (its target) to draw: pass scenario="
        )
    return np.asarray(scenario.target, dtype=np.float64)


class Sampler:
    """Base class. ``size`` is the fixed number of rows of a grid, None for random samplers."""

    stream: ClassVar[int]
    width: ClassVar[int]
    name: ClassVar[str]

    @property
    def size(self) -> int | None:
        return None

    def draw(
        self, seed: int, start: int, stop: int, scenario: Scenario | None = None
    ) -> np.ndarray:
        """Rows ``[start, stop)`` of this sampler's sequence for ``seed``, float64, C-contiguous."""
        seed = check_seed(seed)
        if not (0 <= start <= stop):
            raise InvalidParameterError(f"invalid row range [{start}, {stop})")
        if self.size is not None and stop > self.size:
            raise InvalidParameterError(
                f"{self.name} has {self.size} rows, asked for rows up to {stop}"
            )
        return np.ascontiguousarray(self._draw(seed, start, stop, scenario), dtype=np.float64)

    def sample(self, n: int, seed: int = 0, scenario: Scenario | None = None) -> np.ndarray:
        """The first ``n`` rows (all rows of a grid if ``n`` is None)."""
        return self.draw(seed, 0, n if n is not None else (self.size or 0), scenario)

    def _draw(self, seed: int, start: int, stop: int, scenario: Scenario | None) -> np.ndarray:
        raise NotImplementedError

    def fingerprint(self) -> dict[str, Any]:
        """JSON-able description: the sampler's name and parameters (checkpoints hash it)."""
        d: dict[str, Any] = {"sampler": self.name}
        for f in fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            d[f.name] = list(v) if isinstance(v, tuple) else v
        return d


class PoseSampler(Sampler):
    stream = POSE_STREAM
    width = 3


class GainSampler(Sampler):
    stream = GAIN_STREAM
    width = 2


@dataclass(frozen=True)
class UniformBox(PoseSampler):
    """Poses uniform in ``x × y × theta``.

    ``heading="world"``: theta is the world heading. ``heading="target"``: theta is an offset
    from the bearing to the scenario's target (``|theta| < pi/2`` keeps it in front).
    """

    x: tuple[float, float] = (-1.0, 1.0)
    y: tuple[float, float] = (-1.0, 1.0)
    theta: tuple[float, float] = (-math.pi, math.pi)
    heading: str = "world"
    name: ClassVar[str] = "box"

    def __post_init__(self) -> None:
        for f in ("x", "y", "theta"):
            object.__setattr__(self, f, _range(f, getattr(self, f)))
        object.__setattr__(self, "heading", _heading(self.heading))

    def _draw(self, seed: int, start: int, stop: int, scenario: Scenario | None) -> np.ndarray:
        u = uniforms(seed, self.stream, start, stop, 3)
        out = np.empty_like(u)
        for j, (lo, hi) in enumerate((self.x, self.y, self.theta)):
            out[:, j] = lo + (hi - lo) * u[:, j]
        if self.heading == "target":
            out[:, 2] += _bearing_to(
                _target(scenario, None, "UniformBox(heading='target')"), out[:, 0], out[:, 1]
            )
        return out


@dataclass(frozen=True)
class Annulus(PoseSampler):
    """Positions uniform (by area) in an annulus ``radius = (r_min, r_max)`` around the target,
    at polar angles ``angle`` (world frame, seen from the target); headings facing the target
    up to a uniform offset in ``[-heading_spread, heading_spread]`` (rad).

    With ``heading_spread < pi/2`` every start sees the target in front of the camera.
    ``center`` overrides the scenario's target as the annulus centre.
    """

    radius: tuple[float, float] = (1.0, 5.0)
    heading_spread: float = 0.0
    angle: tuple[float, float] = (-math.pi, math.pi)
    center: tuple[float, float] | None = None
    name: ClassVar[str] = "annulus"

    def __post_init__(self) -> None:
        r = _range("radius", self.radius, nonneg=True)
        if r[1] <= 0:
            raise InvalidParameterError(f"invalid radius = {self.radius!r}: r_max must be > 0")
        if not math.isfinite(r[1] * r[1]):  # draws are uniform by area: r = sqrt(r0² + ... r1²)
            raise InvalidParameterError(
                f"invalid radius = {self.radius!r}: r_max² overflows (r_max must be below "
                f"{math.sqrt(sys.float_info.max):.4g})"
            )
        object.__setattr__(self, "radius", r)
        object.__setattr__(self, "angle", _range("angle", self.angle))
        s = self.heading_spread
        if (
            isinstance(s, bool)
            or not isinstance(s, (int, float, np.integer, np.floating))
            or not (0 <= s <= math.pi)
        ):
            raise InvalidParameterError(
                f"invalid heading_spread = {s!r}: must be a number in [0, pi]"
            )
        object.__setattr__(self, "heading_spread", float(s))
        if self.center is not None:
            object.__setattr__(self, "center", _two("center", self.center))

    def _draw(self, seed: int, start: int, stop: int, scenario: Scenario | None) -> np.ndarray:
        u = uniforms(seed, self.stream, start, stop, 3)
        c = _target(scenario, self.center, "Annulus")
        r0, r1 = self.radius
        r = np.sqrt(r0 * r0 + (r1 * r1 - r0 * r0) * u[:, 0])
        phi = self.angle[0] + (self.angle[1] - self.angle[0]) * u[:, 1]
        out = np.empty_like(u)
        out[:, 0] = c[0] + r * np.cos(phi)
        out[:, 1] = c[1] + r * np.sin(phi)
        # Facing the target is phi + pi; wrap into (-pi, pi].
        offset = self.heading_spread * (2.0 * u[:, 2] - 1.0)
        out[:, 2] = np.angle(np.exp(1j * (phi + math.pi + offset)))
        return out


def _two(name: str, value: Any) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise InvalidParameterError(
            f"invalid {name} = {value!r}: must be a pair of real numbers"
        ) from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise InvalidParameterError(f"invalid {name} = {value!r}: must be finite")
    return a, b


#: Row indices are int64.
_I64_MAX = 2**63 - 1


def _check_grid_size(grid: PoseGrid | GainGrid) -> None:
    if grid.size > _I64_MAX:
        counts = " x ".join(str(c) for c in grid.shape)
        raise InvalidParameterError(
            f"invalid {type(grid).__name__}: {counts} = {grid.size} rows, more than the largest"
            " row index, 2**63 - 1"
        )


@dataclass(frozen=True)
class PoseGrid(PoseSampler):
    """A regular grid of poses, for basin-of-convergence maps. Each axis is a number or
    ``(low, high, count)``; row ``i`` is ``np.unravel_index(i, (nx, ny, ntheta))`` (theta fastest).
    ``heading`` as in `UniformBox`.
    """

    x: Any = (-1.0, 1.0, 11)
    y: Any = (-1.0, 1.0, 11)
    theta: Any = 0.0
    heading: str = "world"
    name: ClassVar[str] = "grid"

    def __post_init__(self) -> None:
        for f in ("x", "y", "theta"):
            object.__setattr__(self, f, _axis(f, getattr(self, f)))
        object.__setattr__(self, "heading", _heading(self.heading))
        _check_grid_size(self)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.x[2], self.y[2], self.theta[2])

    @property
    def size(self) -> int:
        return math.prod(self.shape)  # Python ints: no int64 wrap-around

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return tuple(np.linspace(lo, hi, n) for lo, hi, n in (self.x, self.y, self.theta))  # type: ignore[return-value]

    def _draw(self, seed: int, start: int, stop: int, scenario: Scenario | None) -> np.ndarray:
        ix, iy, it = np.unravel_index(np.arange(start, stop), self.shape)
        ax, ay, at = self.axes()
        out = np.stack([ax[ix], ay[iy], at[it]], axis=1)
        if self.heading == "target":
            out[:, 2] += _bearing_to(
                _target(scenario, None, "PoseGrid(heading='target')"), out[:, 0], out[:, 1]
            )
        return out


@dataclass(frozen=True)
class UniformGain(GainSampler):
    """Diagonal gains with ``k1`` and ``k2`` uniform in their ranges (> 0). ``k2=None``: an
    isotropic gain ``K = k1 I``."""

    k1: tuple[float, float] = (0.5, 2.0)
    k2: tuple[float, float] | None = None
    name: ClassVar[str] = "uniform"

    def __post_init__(self) -> None:
        object.__setattr__(self, "k1", _range("k1", self.k1, positive=True))
        if self.k2 is not None:
            object.__setattr__(self, "k2", _range("k2", self.k2, positive=True))

    def _map(self, u: np.ndarray, lo: float, hi: float) -> np.ndarray:
        return lo + (hi - lo) * u

    def _draw(self, seed: int, start: int, stop: int, scenario: Scenario | None) -> np.ndarray:
        u = uniforms(seed, self.stream, start, stop, 2)
        out = np.empty_like(u)
        out[:, 0] = self._map(u[:, 0], *self.k1)
        out[:, 1] = out[:, 0] if self.k2 is None else self._map(u[:, 1], *self.k2)
        return out


@dataclass(frozen=True)
class LogUniformGain(UniformGain):
    """As `UniformGain`, with ``log k`` uniform (gains spanning decades)."""

    name: ClassVar[str] = "log_uniform"

    def _map(self, u: np.ndarray, lo: float, hi: float) -> np.ndarray:
        return np.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * u)


@dataclass(frozen=True)
class GainGrid(GainSampler):
    """A grid of diagonal gains: ``k1`` (and ``k2``) a number or ``(low, high, count)``, spaced
    geometrically if ``log``. ``k2=None``: isotropic, ``K = k1 I``. Row ``i`` is
    ``np.unravel_index(i, (n1, n2))``."""

    k1: Any = (0.5, 2.0, 4)
    k2: Any = None
    log: bool = False
    name: ClassVar[str] = "grid"

    def __post_init__(self) -> None:
        object.__setattr__(self, "k1", _axis("k1", self.k1, positive=True))
        if self.k2 is not None:
            object.__setattr__(self, "k2", _axis("k2", self.k2, positive=True))
        if not isinstance(self.log, bool):
            raise InvalidParameterError(f"invalid log = {self.log!r}: must be true or false")
        _check_grid_size(self)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.k1[2], 1 if self.k2 is None else self.k2[2])

    @property
    def size(self) -> int:
        return math.prod(self.shape)  # Python ints: no int64 wrap-around

    def _values(self, axis: tuple[float, float, int]) -> np.ndarray:
        lo, hi, n = axis
        return np.geomspace(lo, hi, n) if self.log else np.linspace(lo, hi, n)

    def _draw(self, seed: int, start: int, stop: int, scenario: Scenario | None) -> np.ndarray:
        i1, i2 = np.unravel_index(np.arange(start, stop), self.shape)
        v1 = self._values(self.k1)
        k1 = v1[i1]
        k2 = k1 if self.k2 is None else self._values(self.k2)[i2]
        return np.stack([k1, k2], axis=1)


@dataclass(frozen=True)
class SpatialBox(PoseSampler):
    """Spatial poses ``[x, y, z, rx, ry, rz]`` (a stack on a spatial robot, docs/stacks.md):
    the position uniform in the box ``low``–``high`` (world frame, m), the rotation vector
    with an axis uniform on the sphere and an angle uniform in ``[0, rotation_spread]`` (rad,
    at most π) about the identity (a free flyer's body x axis along world x)."""

    low: tuple[float, float, float] = (-1.0, -1.0, -1.0)
    high: tuple[float, float, float] = (1.0, 1.0, 1.0)
    rotation_spread: float = 0.0
    name: ClassVar[str] = "spatial_box"
    width: ClassVar[int] = 6

    def __post_init__(self) -> None:
        for f in ("low", "high"):
            v = getattr(self, f)
            try:
                t = tuple(float(x) for x in v)
            except (TypeError, ValueError):
                raise InvalidParameterError(
                    f"invalid {f} = {v!r}: must be three real numbers (x, y, z)"
                ) from None
            if len(t) != 3 or not all(math.isfinite(x) for x in t):
                raise InvalidParameterError(
                    f"invalid {f} = {v!r}: must be three finite numbers (x, y, z)"
                )
            object.__setattr__(self, f, t)
        if any(lo > hi for lo, hi in zip(self.low, self.high, strict=True)):
            raise InvalidParameterError(
                f"invalid low = {list(self.low)}, high = {list(self.high)}: must have low <= high"
            )
        s = self.rotation_spread
        if (
            isinstance(s, bool)
            or not isinstance(s, (int, float, np.integer, np.floating))
            or not (0 <= s <= math.pi)
        ):
            raise InvalidParameterError(
                f"invalid rotation_spread = {s!r}: must be an angle in [0, pi] rad"
            )
        object.__setattr__(self, "rotation_spread", float(s))

    def _draw(self, seed: int, start: int, stop: int, scenario: Scenario | None) -> np.ndarray:
        u = uniforms(seed, self.stream, start, stop, 6)
        lo, hi = np.array(self.low), np.array(self.high)
        out = np.empty_like(u)
        out[:, :3] = lo + (hi - lo) * u[:, :3]
        z = 2.0 * u[:, 3] - 1.0  # the axis: uniform on the sphere (Archimedes)
        phi = 2.0 * math.pi * u[:, 4]
        rho = np.sqrt(np.maximum(0.0, 1.0 - z * z))
        angle = self.rotation_spread * u[:, 5]
        out[:, 3] = angle * rho * np.cos(phi)
        out[:, 4] = angle * rho * np.sin(phi)
        out[:, 5] = angle * z
        return out


POSE_SAMPLERS: dict[str, type[PoseSampler]] = {
    c.name: c for c in (UniformBox, Annulus, PoseGrid, SpatialBox)
}
GAIN_SAMPLERS: dict[str, type[GainSampler]] = {
    c.name: c for c in (UniformGain, LogUniformGain, GainGrid)
}


def from_config(kind: str, d: dict[str, Any], where: str) -> Sampler:
    """Builds a sampler from a config table ``{"sampler": NAME, **params}``; errors name the key."""
    table = POSE_SAMPLERS if kind == "pose" else GAIN_SAMPLERS
    d = dict(d)
    name = d.pop("sampler", None)
    if name not in table:
        raise InvalidParameterError(f"{where}.sampler = {name!r}: must be one of {sorted(table)}")
    cls = table[name]
    check_keys(where, d, [f.name for f in fields(cls)], f" for sampler {name!r}")  # type: ignore[arg-type]
    try:
        return cls(**d)
    except InvalidParameterError as exc:
        raise InvalidParameterError(f"{where}: {exc}") from None


__all__ = [
    "BLOCK",
    "Annulus",
    "GainGrid",
    "GainSampler",
    "LogUniformGain",
    "PoseGrid",
    "PoseSampler",
    "Sampler",
    "SpatialBox",
    "UniformBox",
    "UniformGain",
    "from_config",
    "uniforms",
]
