"""Rows of a sweep's inputs that the engine refuses are refused before the first chunk runs,
named by their index in the whole input with a count of the bad rows; a row refused inside a
chunk is named by its global index too."""

from __future__ import annotations

import numpy as np
import pytest

import evs
from evs import ImagePoint, Robot, Stack, StackScenario
from evs import samplers as S
from evs._sweep import ChunkTask, run_chunk

SPATIAL = StackScenario(
    Stack(
        Robot.free_flyer(),
        [(2.0, 0.5, 0.3), (3.0, -0.5, 0.3), (2.5, 0.0, -0.4), (2.2, -0.3, 0.5)],
        [ImagePoint(i) for i in range(4)],
    ),
    (0.0,) * 6,
    desired_pose=(0.5, 0.0, 0.0, 0.0, 0.0, 0.0),
    duration=0.05,
)
N = 3000


def _overflowing_poses() -> np.ndarray:
    poses = np.zeros((N, 6))
    poses[2500, 3] = 1e155  # |r|² overflows: the rotation is undefined
    poses[2900, 4] = -1e200
    return poses


def test_a_stack_row_whose_rotation_overflows_is_refused_before_any_chunk(tmp_path):
    out = tmp_path / "ck"
    with pytest.raises(
        evs.InvalidParameterError,
        match=r"^invalid initial_poses\[2500\] = \[0\.0, 0\.0, 0\.0, 1e155, 0\.0, 0\.0\]: its "
        r"rotation vector overflows .*\(2 of 3000 rows are refused\)$",
    ):
        evs.sweep(SPATIAL, _overflowing_poses(), chunk_size=512, out=out, progress=False)
    assert not list(out.glob("chunk-*")) if out.exists() else True


def test_a_row_refused_inside_a_chunk_is_named_by_its_global_index():
    # Chunk [2048, 2560) of the sweep: its local row 452 is row 2500 of the whole input.
    poses = _overflowing_poses()[2048:2560].copy()
    task = ChunkTask(SPATIAL, poses, None, 0, 2048, 2560, 1)
    with pytest.raises(evs.InvalidParameterError, match=r"initial_poses\[2500\]") as info:
        run_chunk(task)
    assert "row 452" not in str(info.value)
    # and gains of the 2x2 loop
    sc = evs.Scenario(duration=0.05)
    gains = np.ones((512, 2))
    gains[452] = (1.0, -1.0)
    task = ChunkTask(sc, np.zeros((512, 3)), gains, 0, 2048, 2560, 1)
    with pytest.raises(
        evs.InvalidParameterError, match=r"^invalid gains\[2500\] = \[1\.0, -1\.0\]"
    ):
        run_chunk(task)


def test_bad_gain_rows_are_counted():
    gains = np.ones((12, 2))
    gains[[3, 5, 11]] = (1.0, 0.0)
    with pytest.raises(
        evs.InvalidParameterError,
        match=r"^invalid gains\[3\] = \[1\.0, 0\.0\]: must be positive definite .*"
        r"\(3 of 12 rows are refused\)$",
    ):
        evs.sweep(evs.Scenario(duration=0.05), np.zeros((12, 3)), gains, progress=False)


def test_finite_but_overflowing_sampler_bounds_are_refused_up_front():
    with pytest.raises(evs.InvalidParameterError, match=r"invalid x = .*high - low overflows"):
        S.UniformBox(x=(-1e308, 1e308))
