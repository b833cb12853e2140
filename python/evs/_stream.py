"""A sweep's summary computed chunk by chunk: a `Tally` of a chunk is small whatever the chunk's
size, tallies merge in any order to the same bits, and the merged tally gives `summary()` and
the standard plots without holding the rows.

Times are exact: every time a run reports (``convergence_time``, ``end_time``) is a sample
time ``k * dt`` (the core's ``step as f64 * dt``), so a tally keeps, per status, the count of
each step ``k``. Its quantiles are then numpy's (``np.quantile``, method ``"linear"``) of the
whole column, and its mean comes from the exact integer sum of the steps (so it is the same
bits whatever the chunking; it differs from ``np.mean`` by rounding only). A time off that grid
(none is, by construction) is counted at its nearest step and the tally marked ``exact=False``:
its quantiles are then within ``dt / 2`` of the true ones.

The magnitudes of the final errors, ``|s_j - s*_j|`` per feature and ``‖s - s*‖₂``, are
counted in bins of relative width 1/64 (64 equal bins per octave, from `np.frexp`: exact and
the same on every machine); a quantile read from them (`Tally.error_quantile`, numpy's linear
interpolation between bin centres) is within a factor ``1 ± 1/128`` of ``np.quantile`` of the
column it describes.

The rows kept for scatter plots are a uniform random sample fixed by the trajectory index
alone (`sample_mask`): each row is kept if a hash of its index falls below ``rate * 2**64``, so
the sample is the same whatever the chunking, executor or order of the chunks.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from ._schema import STATUSES

#: Expected number of rows kept for scatter plots (`SweepResult.plot_basin`'s ``max_points``).
SAMPLE_ROWS = 250_000
#: The columns the sample keeps: what the basin scatter draws.
SAMPLE_COLUMNS = ("index", "initial_pose", "status_code", "convergence_time")
#: The columns a tally reads.
TALLY_COLUMNS = (
    "index",
    "initial_pose",
    "status_code",
    "convergence_time",
    "end_time",
    "final_error",
)
#: Bins per octave of the error magnitudes.
OCTAVE_BINS = 64

_QUANTILES: tuple[tuple[str, float], ...] = (
    ("min", 0.0),
    ("q05", 0.05),
    ("q25", 0.25),
    ("median", 0.5),
    ("q75", 0.75),
    ("q95", 0.95),
    ("max", 1.0),
)
_M64 = (1 << 64) - 1


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64's output function of uint64 values (a bijection with good avalanche)."""
    z = x.astype(np.uint64) + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    out: np.ndarray = z ^ (z >> np.uint64(31))
    return out


def sample_rate(n_total: int, rows: int = SAMPLE_ROWS) -> float:
    """The share of rows kept so that about ``rows`` of ``n_total`` are."""
    return 1.0 if n_total <= rows else rows / n_total


def sample_mask(index: np.ndarray, rate: float) -> np.ndarray:
    """Which trajectories (by index) a sample at ``rate`` keeps: the same rows whatever chunk
    they are in; the rows kept at a lower rate are a subset of those kept at a higher one."""
    if rate >= 1.0:
        return np.ones(len(index), bool)
    with np.errstate(over="ignore"):
        h = _splitmix64(np.asarray(index, dtype=np.int64).view(np.uint64))
    mask: np.ndarray = h < np.uint64(min(_M64, int(rate * 2.0**64)))
    return mask


@dataclass
class Tally:
    """Counts, exact time histograms and a row sample of some rows of a sweep (see module)."""

    dt: float
    rate: float
    rows: int = 0
    counts: np.ndarray = field(default_factory=lambda: np.zeros(len(STATUSES), np.int64))
    #: Per status code: {step k: number of runs whose time is k * dt}.
    steps: list[dict[int, int]] = field(default_factory=lambda: [{} for _ in STATUSES])
    exact: bool = True
    #: The sampled rows, in pieces (joined, in index order, by `sample`).
    pieces: list[dict[str, np.ndarray]] = field(default_factory=list)
    #: Per feature, then the norm: {bin: count} of |s_j - s*_j| (bin -1: exactly zero).
    errors: list[dict[int, int]] = field(default_factory=list)

    @classmethod
    def of(cls, cols: Mapping[str, np.ndarray], dt: float, rate: float) -> Tally:
        """The tally of a chunk's columns (``status_code``, ``convergence_time``,
        ``end_time``, and the sample's columns where present)."""
        t = cls(dt=float(dt), rate=float(rate))
        t.add(cols)
        return t

    def add(self, cols: Mapping[str, np.ndarray]) -> None:
        codes = np.asarray(cols["status_code"], dtype=np.int64)
        self.rows += len(codes)
        self.counts += np.bincount(codes, minlength=len(STATUSES))[: len(STATUSES)]
        conv = codes == 0
        times = np.where(conv, cols["convergence_time"], cols["end_time"])
        finite = np.isfinite(times)
        k = np.rint(times[finite] / self.dt)
        if self.exact and not np.array_equal(k * self.dt, times[finite]):
            self.exact = False
        ks = k.astype(np.int64)
        for code in np.unique(codes[finite]):
            vals, n = np.unique(ks[codes[finite] == code], return_counts=True)
            hist = self.steps[int(code)]
            for v, c in zip(vals.tolist(), n.tolist(), strict=True):
                hist[v] = hist.get(v, 0) + c
        if "final_error" in cols:
            e = np.abs(np.asarray(cols["final_error"], dtype=np.float64))
            e = e[:, None] if e.ndim == 1 else e
            mags = np.concatenate([e, np.sqrt((e * e).sum(axis=1))[:, None]], axis=1)
            if not self.errors:
                self.errors = [{} for _ in range(mags.shape[1])]
            for j, hist in enumerate(self.errors):
                _count(hist, _bins(mags[:, j]))
        if all(c in cols for c in SAMPLE_COLUMNS):
            keep = sample_mask(cols["index"], self.rate)
            self.pieces.append({c: np.asarray(cols[c])[keep] for c in SAMPLE_COLUMNS})

    def merge(self, other: Tally) -> None:
        """Adds ``other``'s rows (rows of other chunks of the same sweep)."""
        self.rows += other.rows
        self.counts += other.counts
        self.exact &= other.exact
        for mine, theirs in zip(self.steps, other.steps, strict=True):
            for k, c in theirs.items():
                mine[k] = mine.get(k, 0) + c
        if not self.errors:
            self.errors = [{} for _ in other.errors]
        for mine, theirs in zip(self.errors, other.errors, strict=False):
            for k, c in theirs.items():
                mine[k] = mine.get(k, 0) + c
        self.pieces += other.pieces

    @property
    def sample(self) -> dict[str, np.ndarray] | None:
        """The sampled rows in index order, whatever order the chunks came in (None: the rows
        tallied carried no sample columns)."""
        if not self.pieces:
            return None
        if len(self.pieces) > 1:
            joined = {k: np.concatenate([p[k] for p in self.pieces]) for k in SAMPLE_COLUMNS}
            order = np.argsort(joined["index"], kind="stable")
            self.pieces = [{k: v[order] for k, v in joined.items()}]
        return self.pieces[0]

    # -- what the summary and the plots read --

    def times(self, code: int) -> tuple[np.ndarray, np.ndarray]:
        """(sorted distinct times, their counts) of the runs with status ``code``."""
        hist = self.steps[code]
        ks = np.array(sorted(hist), dtype=np.int64)
        counts = np.array([hist[k] for k in ks.tolist()], dtype=np.int64)
        return ks.astype(np.float64) * self.dt, counts

    def quantiles(self, code: int) -> dict[str, float]:
        """Mean and quantiles of the times of status ``code`` ({} if none): numpy's linear
        quantiles of the whole column, from the histogram."""
        values, counts = self.times(code)
        n = int(counts.sum())
        if n == 0:
            return {}
        ends = np.cumsum(counts)  # rows [ends[j-1], ends[j]) of the sorted column hold values[j]

        def order_stat(i: int) -> float:
            return float(values[int(np.searchsorted(ends, i, side="right"))])

        ks = np.array(sorted(self.steps[code]), dtype=np.int64)
        total = sum(int(k) * int(c) for k, c in zip(ks.tolist(), counts.tolist(), strict=True))
        out = {"mean": float(total) * self.dt / n}
        for name, q in _QUANTILES:
            h = q * (n - 1)  # numpy's "linear" method, with its rounding
            lo = int(np.floor(h))
            g = h - lo
            a = order_stat(lo)
            b = order_stat(min(lo + 1, n - 1))
            diff = b - a
            out[name] = float(b - diff * (1 - g)) if g >= 0.5 else float(a + diff * g)
        return out

    def error_quantile(self, j: int, q: float) -> float:
        """The ``q`` quantile of the final error magnitude ``j`` (a feature, or the norm: the
        last), numpy's linear interpolation between the two order statistics, each read as its
        bin's centre: within a factor ``1 ± 1/128`` of ``np.quantile`` (module doc); NaN if no
        run has one."""
        hist = self.errors[j] if j < len(self.errors) else {}
        n = sum(hist.values())
        if n == 0:
            return float("nan")
        bins = sorted(hist)
        ends = np.cumsum([hist[b] for b in bins])
        h = q * (n - 1)
        lo = int(np.floor(h))

        def value(i: int) -> float:
            b = bins[int(np.searchsorted(ends, i, side="right"))]
            if b < 0:
                return 0.0
            e, sub = divmod(b - _BIAS, OCTAVE_BINS)
            return float(np.ldexp(0.5 + (sub + 0.5) / (2 * OCTAVE_BINS), e))

        a, b = value(lo), value(min(lo + 1, n - 1))
        return a + (h - lo) * (b - a)

    def histogram(self, code: int, bins: int) -> tuple[np.ndarray, np.ndarray]:
        """(counts, edges) of the times of status ``code`` in ``bins`` equal bins, as
        ``np.histogram`` of the whole column would give."""
        values, counts = self.times(code)
        if len(values) == 0:
            return np.zeros(bins, np.int64), np.linspace(0.0, 1.0, bins + 1)
        hist, edges = np.histogram(values, bins=bins, weights=counts)
        return hist.astype(np.int64), edges


#: Offsets the bins of positive magnitudes above -1 (the bin of zero).
_BIAS = 1100 * OCTAVE_BINS


def _bins(x: np.ndarray) -> np.ndarray:
    """The bin of each finite magnitude (NaN left out): ``x = m 2**e``, m in [0.5, 1), in
    bin ``e * OCTAVE_BINS + floor((2 m - 1) OCTAVE_BINS)`` (+ `_BIAS`); zero in bin -1."""
    x = x[np.isfinite(x)]
    m, e = np.frexp(x)
    b = e.astype(np.int64) * OCTAVE_BINS + np.floor((2 * m - 1) * OCTAVE_BINS).astype(np.int64)
    out: np.ndarray = np.where(x > 0, b + _BIAS, -1)
    return out


def _count(hist: dict[int, int], bins: np.ndarray) -> None:
    vals, n = np.unique(bins, return_counts=True)
    for v, c in zip(vals.tolist(), n.tolist(), strict=True):
        hist[v] = hist.get(v, 0) + c


__all__ = ["SAMPLE_COLUMNS", "SAMPLE_ROWS", "TALLY_COLUMNS", "Tally", "sample_mask", "sample_rate"]
