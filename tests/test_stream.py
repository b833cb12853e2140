"""The chunk-by-chunk tally (evs._stream) against numpy on the whole column: exact quantiles and
counts, error magnitudes within their documented bound, and the same bits whatever the
chunking and the order the chunks come in."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import evs
from evs._stream import OCTAVE_BINS, Tally, sample_mask, sample_rate

DT = 0.01


def columns(rng: np.random.Generator, n: int, k: int = 2) -> dict[str, np.ndarray]:
    """Columns as a sweep reports them: times on the grid k * dt (the core's step * dt)."""
    codes = rng.integers(0, len(evs.STATUSES), n).astype(np.uint8)
    steps = rng.integers(0, 3000, n)
    t = steps.astype(np.float64) * DT
    conv = np.where(codes == 0, t, np.nan)
    end = rng.integers(0, 3000, n).astype(np.float64) * DT
    err = rng.standard_normal((n, k)) * np.exp(rng.uniform(-30, 3, (n, 1)))
    err[rng.random(n) < 0.05] = 0.0
    err[rng.random(n) < 0.02, 0] = np.nan
    return {
        "index": np.arange(n, dtype=np.int64),
        "initial_pose": rng.uniform(-5, 5, (n, 3)),
        "status_code": codes,
        "convergence_time": conv,
        "end_time": end,
        "final_error": err,
    }


def numpy_quantiles(t: np.ndarray) -> dict[str, float]:
    q = np.quantile(t, [0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0])
    return dict(zip(("min", "q05", "q25", "median", "q75", "q95", "max"), q.tolist(), strict=True))


def split(cols: dict[str, np.ndarray], cuts: list[int]) -> list[dict[str, np.ndarray]]:
    edges = [0, *sorted(cuts), len(cols["index"])]
    return [{k: v[a:b] for k, v in cols.items()} for a, b in itertools.pairwise(edges)]


def test_quantiles_are_numpys_of_the_whole_column() -> None:
    cols = columns(np.random.default_rng(0), 20_011)
    t = Tally.of(cols, DT, 1.0)
    assert t.exact
    for code, _name in enumerate(evs.STATUSES):
        sel = cols["status_code"] == code
        times = (cols["convergence_time"] if code == 0 else cols["end_time"])[sel]
        q = t.quantiles(code)
        for key, value in numpy_quantiles(times).items():
            assert q[key] == value, (code, key)
        assert q["mean"] == pytest.approx(times.mean(), rel=1e-12)
        assert int(t.counts[code]) == int(sel.sum())


@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(1, 3000),
    cuts=st.lists(st.integers(0, 3000), max_size=6),
    seed=st.integers(0, 2**32 - 1),
    reverse=st.booleans(),
)
def test_any_chunking_gives_the_same_tally(
    n: int, cuts: list[int], seed: int, reverse: bool
) -> None:
    cols = columns(np.random.default_rng(seed), n)
    rate = 0.3
    whole = Tally.of(cols, DT, rate)
    pieces = [Tally.of(c, DT, rate) for c in split(cols, [c for c in cuts if c < n])]
    if reverse:
        pieces.reverse()
    parts = Tally(dt=DT, rate=rate)
    for piece in pieces:
        parts.merge(piece)
    assert parts.rows == whole.rows == n
    assert np.array_equal(parts.counts, whole.counts)
    assert parts.steps == whole.steps
    assert parts.errors == whole.errors
    for code in range(len(evs.STATUSES)):
        assert parts.quantiles(code) == whole.quantiles(code)
    assert whole.sample is not None and parts.sample is not None
    for k in whole.sample:
        assert np.array_equal(parts.sample[k], whole.sample[k], equal_nan=True)


def test_error_quantiles_within_their_bound() -> None:
    cols = columns(np.random.default_rng(1), 50_000, k=3)  # even n: medians interpolate
    t = Tally.of(cols, DT, 1.0)
    e = np.abs(cols["final_error"])
    norm = np.sqrt((e * e).sum(axis=1))
    for j, col in enumerate([*e.T, norm]):
        col = col[np.isfinite(col)]
        for q in (0.0, 0.1, 0.5, 0.9, 1.0):
            exact = float(np.quantile(col, q))
            approx = t.error_quantile(j, q)
            if exact == 0:
                assert approx == 0
            else:
                assert abs(approx / exact - 1) <= 1 / (2 * OCTAVE_BINS) + 1e-12, (j, q)
    # Two far-apart middle values: the median is their mean, not either one.
    two = {
        "final_error": np.array([[1e-6], [1.0]]),
        **{k: v[:2] for k, v in cols.items() if k != "final_error"},
    }
    assert abs(Tally.of(two, DT, 1.0).error_quantile(0, 0.5) / 0.5000005 - 1) <= 1 / 128


def test_off_grid_times_are_flagged() -> None:
    cols = columns(np.random.default_rng(2), 100)
    cols["end_time"] = cols["end_time"] + DT / 3
    assert not Tally.of(cols, DT, 1.0).exact


def test_sample_is_uniform_nested_and_chunk_free() -> None:
    index = np.arange(2_000_000, dtype=np.int64)
    rate = sample_rate(len(index), 20_000)
    keep = sample_mask(index, rate)
    # Binomial(2e6, 0.01): 20000 +- 141 (1 sd); 5 sd.
    assert abs(int(keep.sum()) - 20_000) < 5 * 141
    # Uniform over the index range: each tenth holds a tenth of the sample (5 sd).
    per = np.add.reduceat(keep, np.arange(0, len(index), len(index) // 10))
    assert np.all(np.abs(per - 2000) < 5 * 45)
    # Nested: a lower rate keeps a subset; a row's fate does not depend on its neighbours.
    assert not np.any(sample_mask(index, rate / 2) & ~keep)
    assert np.array_equal(sample_mask(index[12345:67890], rate), keep[12345:67890])
