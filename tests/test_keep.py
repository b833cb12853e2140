"""Results people can keep: `to_pandas`, `save` / `evs.load_trajectory` (Parquet and npz, with
the scenario) and the Jupyter summaries (`_repr_html_`) of trajectories and sweep results."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

import evs
from evs import ImagePoint, Range, Robot, Stack, StackScenario

SQUARE = [(2.0, 0.5, 0.3), (2.0, -0.5, 0.3), (2.0, -0.5, -0.3), (2.0, 0.5, -0.3)]


def _free_flyer(**kw: object) -> StackScenario:
    stack = Stack(Robot.free_flyer(), SQUARE, [*(ImagePoint(i, **kw) for i in range(4)), Range(0)])
    return StackScenario(
        stack, initial_pose=(-0.5, 0.3, 0.2, 0.1, -0.1, 0.3), desired_pose=[0.0] * 6, duration=4.0
    )


def _runs() -> dict[str, evs.Trajectory | evs.StackTrajectory]:
    paper = evs.Scenario.paper()
    real = paper.replace(tolerance=0.02, camera=evs.Camera(pixel_noise=1.0, fov=1.2))
    real_stack = _free_flyer(measurement=evs.Camera(pixel_noise=0.5))
    return {
        "paper": evs.simulate(paper, every=10),
        "paper_real": evs.simulate(real, every=10, seed=3, index=7),
        "stack_planar": evs.simulate(StackScenario.paper(), every=10),
        "stack_spatial": evs.simulate(_free_flyer(), every=5),
        "stack_real": evs.simulate(real_stack, every=5, seed=1),
    }


RUNS = _runs()


def _same(a: object, b: object) -> bool:
    """Equal to the bit: arrays by dtype, shape and bytes; floats with NaN equal to NaN."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or (
            a == b and math.copysign(1, a) == math.copysign(1, b)
        )
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("fmt", ["parquet", "npz"])
@pytest.mark.parametrize("name", sorted(RUNS))
def test_save_load_round_trip_is_bit_exact(name: str, fmt: str, tmp_path: Path) -> None:
    tr = RUNS[name]
    path = tr.save(tmp_path / f"run.{fmt}")
    back = evs.load_trajectory(path)
    assert type(back) is type(tr)
    assert back.scenario == tr.scenario
    assert back.scenario.to_dict() == tr.scenario.to_dict()
    for f in dataclasses.fields(tr):
        if f.name == "scenario":
            continue
        assert _same(getattr(back, f.name), getattr(tr, f.name)), f.name
    # The class's own loader reads it too, and refuses the other kind.
    assert type(type(tr).load(path)) is type(tr)
    other = evs.StackTrajectory if isinstance(tr, evs.Trajectory) else evs.Trajectory
    with pytest.raises(evs.CheckpointError, match=type(tr).__name__):
        other.load(path)
    # The reloaded run is the run: simulating its scenario again gives the same history.
    if name == "paper":
        assert np.array_equal(evs.simulate(back.scenario, every=10).pose, tr.pose)


def test_realistic_runs_keep_their_readings() -> None:
    assert RUNS["paper_real"].measured is not None
    assert RUNS["stack_real"].measured is not None


@pytest.mark.parametrize("name", sorted(RUNS))
def test_to_pandas_columns_are_the_arrays(name: str) -> None:
    tr = RUNS[name]
    df = tr.to_pandas()
    assert len(df) == len(tr)
    layout = tr.scenario._layout
    assert np.array_equal(df["t"].to_numpy(), tr.t)
    expect: dict[str, np.ndarray] = {}
    for j, p in enumerate(layout.pose):
        expect[f"pose_{p}"] = tr.pose[:, j]
    for j, p in enumerate(layout.features):
        expect[f"s_{p}"] = tr.s[:, j]
        if tr.measured is not None:
            expect[f"measured_{p}"] = tr.measured[:, j]
    for j, p in enumerate(layout.inputs):
        expect[f"u_{p}"] = tr.u[:, j]
    if isinstance(tr, evs.Trajectory):
        expect |= {"landmark_x": tr.landmark[:, 0], "landmark_y": tr.landmark[:, 1]}
        assert tr.target_path is not None
        expect |= {"target_path_x": tr.target_path[:, 0], "target_path_y": tr.target_path[:, 1]}
    else:
        expect["condition"] = tr.condition
    assert set(df.columns) == {"t", *expect}
    for col, arr in expect.items():
        assert _same(df[col].to_numpy(), np.ascontiguousarray(arr)), col


def test_to_pandas_names_of_the_paper_loop() -> None:
    cols = list(RUNS["paper"].to_pandas().columns)
    assert cols[:8] == ["t", "pose_x", "pose_y", "pose_theta", "s_gamma", "s_delta", "u_u1", "u_u2"]


def test_bad_format_and_paths_are_typed_errors(tmp_path: Path) -> None:
    tr = RUNS["paper"]
    with pytest.raises(evs.InvalidParameterError, match=r"'\.csv'"):
        tr.save(tmp_path / "run.csv")
    with pytest.raises(evs.InvalidParameterError, match="'xlsx'"):
        tr.save(tmp_path / "run.parquet", format="xlsx")
    with pytest.raises(evs.InvalidParameterError, match=r"'\.csv'"):
        evs.load_trajectory(tmp_path / "run.csv")
    missing_dir = tmp_path / "no" / "such" / "dir" / "run.parquet"
    with pytest.raises(evs.CheckpointIOError, match=r"run\.parquet") as err:
        tr.save(missing_dir)
    assert err.value.errno is not None
    with pytest.raises(evs.CheckpointIOError, match=r"gone\.npz"):
        evs.load_trajectory(tmp_path / "gone.npz")
    # Another format than asked: a saved npz read as Parquet is a damaged Parquet file.
    tr.save(tmp_path / "run.npz")
    with pytest.raises(evs.CheckpointError):
        evs.load_trajectory(tmp_path / "run.npz", format="parquet")


def test_damaged_or_foreign_files_are_refused(tmp_path: Path) -> None:
    tr = RUNS["paper"]
    path = tr.save(tmp_path / "run.parquet")
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0xFF
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(bytes(data))
    with pytest.raises(evs.CheckpointError, match=r"bad\.parquet"):
        evs.load_trajectory(bad)
    res = evs.sweep(evs.Scenario.paper(), n=10, progress=False)
    sweep = res.save(tmp_path / "sweep.parquet")
    with pytest.raises(evs.CheckpointError, match="not a saved evs trajectory"):
        evs.load_trajectory(sweep)
    np.savez(tmp_path / "plain.npz", t=np.arange(3.0))
    with pytest.raises(evs.CheckpointError, match="not a saved evs trajectory"):
        evs.load_trajectory(tmp_path / "plain.npz")


def test_trajectory_html_summary() -> None:
    for tr in RUNS.values():
        h = tr._repr_html_()
        assert f"evs.{type(tr).__name__}" in h
        assert tr.status in h
        assert f">{len(tr)}<" in h


def test_sweep_html_has_the_status_counts() -> None:
    from evs import samplers

    res = evs.sweep(
        evs.Scenario.paper(),
        initial_poses=samplers.Annulus(radius=(0.3, 8.0), heading_spread=2.5),
        gains=samplers.LogUniformGain(k1=(0.2, 5.0), k2=(0.2, 5.0)),
        n=400,
        seed=0,
        progress=False,
    )
    h = res._repr_html_()
    counts = res.summary()["status_counts"]
    assert sum(1 for c in counts.values() if c) >= 2  # more than one outcome to show
    for name, count in counts.items():
        assert f"<td>{name}</td><td style='text-align:right'>{count}</td>" in h
    assert "evs.SweepResult" in h and f"{res.summary()['convergence_rate']:.6g}" in h


def test_one_vocabulary_across_trajectory_kinds() -> None:
    for cls in (evs.Trajectory, evs.StackTrajectory):
        assert all(callable(getattr(cls, n)) for n in ("to_pandas", "save", "load", "_repr_html_"))
