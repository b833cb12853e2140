"""Sweeps whose result cannot be held are refused before any work, with an
`InvalidParameterError` naming n and the memory needed; grid sizes are exact integers."""

from __future__ import annotations

import math

import numpy as np
import pytest

import evs
from evs import _sweep
from evs import samplers as S
from evs.result import column_specs

SC = evs.Scenario(duration=1.0)
POSES = S.Annulus(radius=(0.5, 6.0))


@pytest.mark.parametrize(
    "gains, gain_shape",
    [(None, (2,)), (S.UniformGain(k1=(0.5, 1.0), k2=(0.5, 1.0)), (2,)), ("matrix", (2, 2))],
)
def test_bytes_per_row_is_what_the_result_holds(gains, gain_shape):
    if gains == "matrix":
        gains = np.ascontiguousarray(
            np.broadcast_to(np.array([[1.0, 0.1], [0.0, 1.0]]), (50, 2, 2))
        )
    res = evs.sweep(SC, POSES, gains, n=50, progress=False)
    held = sum(v.nbytes for v in res.columns.values())
    assert held == 50 * _sweep.bytes_per_row(SC, gain_shape)
    inputs, outputs = column_specs(SC)
    assert set(res.columns) == {*inputs, *outputs, "gain"}


def test_n_beyond_memory_is_refused_naming_n_and_the_memory():
    with pytest.raises(evs.InvalidParameterError) as info:
        evs.sweep(SC, POSES, n=10**12, progress=False)
    msg = str(info.value)
    per = _sweep.bytes_per_row(SC, (2,))
    assert msg.startswith("invalid n = 1000000000000: the result's columns would need")
    assert f"({per} bytes per trajectory)" in msg and "of memory here" in msg
    fit = int(_sweep.MEMORY_FRACTION * _sweep.memory_bytes()) // per
    assert f"at most about {fit} trajectories fit" in msg


def test_the_limit_is_the_memory_fraction():
    mem = _sweep.memory_bytes()
    assert mem is not None and mem > 0  # Linux: sysconf, or the cgroup's limit
    per = _sweep.bytes_per_row(SC, (2,))
    fit = int(_sweep.MEMORY_FRACTION * mem) // per
    _sweep.check_fits(fit, SC, (2,))  # just fits
    with pytest.raises(evs.InvalidParameterError, match=f"invalid n = {fit + 1}"):
        _sweep.check_fits(fit + 1, SC, (2,))


def test_n_beyond_int64_is_refused():
    with pytest.raises(evs.InvalidParameterError, match=r"largest index, 2\*\*63 - 1"):
        evs.sweep(SC, POSES, n=2**63, progress=False)
    with pytest.raises(evs.InvalidParameterError, match="invalid n = 9223372036854775807"):
        evs.sweep(SC, POSES, n=2**63 - 1, progress=False)


def test_a_huge_grid_is_refused_naming_its_rows():
    grid = S.PoseGrid(x=(-1, 1, 10**6), y=(-1, 1, 10**6), theta=(0, 1, 10**6))
    assert grid.size == 10**18
    with pytest.raises(
        evs.InvalidParameterError,
        match=r"invalid n = 1000000000000000000 \(the rows of initial_poses\): the result's",
    ):
        evs.sweep(SC, grid, progress=False)
    gains = S.GainGrid(k1=(0.5, 2.0, 10**7), k2=(0.5, 2.0, 10**7))
    with pytest.raises(evs.InvalidParameterError, match=r"\(the rows of gains\)"):
        evs.sweep(SC, None, gains, progress=False)


def test_grid_sizes_do_not_wrap_around():
    # 10**21 rows wrapped to 3875820019684212736 in int64 arithmetic.
    with pytest.raises(
        evs.InvalidParameterError,
        match=r"PoseGrid: 10000000 x 10000000 x 10000000 = 10{21} rows, more than",
    ):
        S.PoseGrid(x=(-1, 1, 10**7), y=(-1, 1, 10**7), theta=(0, 1, 10**7))
    with pytest.raises(evs.InvalidParameterError, match=r"GainGrid: 4294967296 x 4294967296"):
        S.GainGrid(k1=(0.5, 2.0, 2**32), k2=(0.5, 2.0, 2**32))
    g = S.GainGrid(k1=(0.5, 2.0, 2**31), k2=(0.5, 2.0, 2**32 - 1))
    assert g.size == 2**31 * (2**32 - 1) == math.prod(g.shape)


def test_a_stack_sweep_counts_its_own_columns():
    from test_stack_sweep import PLANAR as sc  # a small planar stack
    from test_stack_sweep import POSES as stack_poses

    res = evs.sweep(sc, stack_poses, n=20, progress=False)
    gain_shape = res.columns["gain"].shape[1:]
    per = _sweep.bytes_per_row(sc, gain_shape)
    assert sum(v.nbytes for v in res.columns.values()) == 20 * per
    with pytest.raises(evs.InvalidParameterError, match=f"{per} bytes per trajectory"):
        evs.sweep(sc, stack_poses, n=10**13, progress=False)
