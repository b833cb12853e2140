"""`evs.sweep` and `SweepResult`: agreement with per-trajectory `evs.simulate`, reproducibility
whatever the workers, chunking or executor, every status, bad input, tables, summary, plots."""

from __future__ import annotations

import _thread
import multiprocessing
import pickle
import threading
import warnings
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
import pytest

import evs
from evs import samplers as S

from oracle import reference_batch

SC = evs.Scenario(duration=2.0)
POSES = S.Annulus(radius=(0.5, 6.0), heading_spread=1.3)
GAINS = S.LogUniformGain(k1=(0.2, 5.0), k2=(0.2, 5.0))


def same(a: evs.SweepResult, b: evs.SweepResult) -> bool:
    assert set(a.columns) == set(b.columns)
    return all(np.array_equal(a.columns[k], b.columns[k], equal_nan=True) for k in a.columns)


def run(**kw):
    kw.setdefault("progress", False)
    return evs.sweep(SC, kw.pop("initial_poses", POSES), kw.pop("gains", GAINS), **kw)


@pytest.fixture(scope="module")
def reference():
    return run(n=3000, seed=4)


# -- agreement with evs.simulate --

STATUS_CASES = {
    # start pose, gain, scenario changes -> expected status
    "converged": ((0.0, 0.0, 0.0), (1.0, 1.0), dict(duration=20.0)),
    "not_converged": ((0.0, 0.0, 0.0), (0.1, 0.1), dict(duration=5.0)),
    "target_lost_at_start": ((0.0, 0.0, np.pi), (1.0, 1.0), {}),
    "target_lost": ((0.0, 0.0, 0.0), (1e3, 1e3), {}),
    "collision_at_start": ((5.9, 3.0, 0.0), (1.0, 1.0), dict(min_range=0.5)),
    "collision": ((0.0, 0.0, 0.0), ((0.05, 8.0), (-8.0, 0.05)), dict(min_range=1.0)),
    "numerical_failure": (
        (4.5, 3.0, 0.0),
        (1e200, 1e200),
        {},
    ),  # backs off so fast that u overflows
}


@pytest.mark.parametrize("case", list(STATUS_CASES))
def test_each_status(case):
    pose, gain, changes = STATUS_CASES[case]
    sc = SC.replace(**changes)
    g = np.array([gain], dtype=np.float64)
    res = evs.sweep(sc, np.array([pose]), g, progress=False)
    expected = case.removesuffix("_at_start")
    assert res.status.tolist() == [expected]
    assert res.status_code[0] == evs.STATUSES.index(expected)
    assert res.converged[0] == (expected == "converged")
    assert np.isnan(res.convergence_time[0]) == (expected != "converged")
    if case.endswith("_at_start"):
        assert (
            res.samples[0] == 0
            and np.array_equal(res.final_pose[0], pose)
            and np.isnan(res.final_features[0]).all()
        )
    else:
        assert res.samples[0] >= 1


def test_one_bad_trajectory_does_not_spoil_the_others():
    cases = list(STATUS_CASES.values())
    poses = np.array([c[0] for c in cases] * 3)
    gains = np.array(
        [np.diag(c[1]) if np.ndim(c[1]) == 1 else c[1] for c in cases] * 3, dtype=np.float64
    )
    res = evs.sweep(SC.replace(min_range=0.5), poses, gains, progress=False, chunk_size=5)
    alone = [
        evs.sweep(SC.replace(min_range=0.5), poses[i : i + 1], gains[i : i + 1], progress=False)
        for i in range(len(cases))
    ]
    for i, r in enumerate(alone):
        for k in res.columns:
            if k != "index":
                assert np.array_equal(res.columns[k][i], r.columns[k][0], equal_nan=True), (i, k)
                assert np.array_equal(
                    res.columns[k][i + len(cases)], r.columns[k][0], equal_nan=True
                ), (i, k)


def test_agrees_with_per_trajectory_simulate():
    """The batch engine against a loop of evs.simulate on 60 trajectories of every kind."""
    sc = SC.replace(duration=4.0, min_range=0.3)
    poses = np.concatenate(
        [
            S.Annulus(radius=(0.1, 6.0), heading_spread=1.9).sample(50, seed=9, scenario=sc),
            [c[0] for c in STATUS_CASES.values()][:5],
        ]
    )
    gains = np.concatenate(
        [
            np.array(
                [np.diag(k) for k in S.LogUniformGain(k1=(0.1, 5), k2=(0.1, 5)).sample(50, seed=9)]
            ),
            np.array(
                [
                    [[0.05, 8.0], [-8.0, 0.05]],
                    [[0.8, 0.3], [-0.3, 0.6]],
                    [[1.2, -0.4], [0.7, 0.9]],
                    [[1e3, 0], [0, 1e3]],
                    [[1.0, 0.5], [0.0, 1.0]],
                ]
            ),
        ]
    )
    res = evs.sweep(sc, poses, gains, progress=False, chunk_size=16)
    ref = reference_batch(sc, poses, gains)
    assert len(set(res.status.tolist())) >= 4
    assert np.array_equal(res.status_code, ref["status"])
    assert np.array_equal(res.samples, ref["samples"])
    assert np.array_equal(res.end_time, ref["end_time"])
    assert np.array_equal(np.isnan(res.convergence_time), np.isnan(ref["convergence_time"]))
    for k in (
        "final_pose",
        "final_features",
        "final_error",
        "path_length",
        "min_range",
        "max_abs_bearing",
        "peak_input",
        "convergence_time",
    ):
        np.testing.assert_allclose(res.columns[k], ref[k], rtol=1e-9, atol=1e-9, err_msg=k)
    assert np.array_equal(res.initial_pose, poses) and np.array_equal(res.gain, gains)


def test_records_are_the_same_trajectories():
    res = run(n=200, seed=1, record=[0, 7, 199], record_every=5)
    assert sorted(res.records) == [0, 7, 199]
    for i, tr in res.records.items():
        assert isinstance(tr, evs.Trajectory)
        assert np.array_equal(tr.pose[0], res.initial_pose[i])
        np.testing.assert_allclose(tr.final_pose, res.final_pose[i], atol=1e-9)
        assert tr.status == res.status[i]
        assert tr.t[-1] == pytest.approx(res.end_time[i])


# -- reproducibility --


def test_bit_identical_whatever_workers_and_chunk_size(reference):
    for kw in (
        dict(workers=1),
        dict(workers=2, chunk_size=77),
        dict(chunk_size=3000),
        dict(chunk_size=1, n=40),
    ):
        n = kw.pop("n", 3000)
        r = run(n=n, seed=4, **kw)
        ref = reference if n == 3000 else run(n=n, seed=4)
        assert same(r, ref), kw
        assert np.array_equal(r.index, np.arange(n))


def test_prefix_of_a_longer_sweep(reference):
    # counter-based inputs: the first 1000 trajectories of a sweep of 3000 are a sweep of 1000
    r = run(n=1000, seed=4)
    assert all(
        np.array_equal(r.columns[k], reference.columns[k][:1000], equal_nan=True) for k in r.columns
    )


def test_seed_changes_the_draw(reference):
    assert not np.array_equal(run(n=3000, seed=5).initial_pose, reference.initial_pose)


def test_thread_pool_executor(reference):
    with ThreadPoolExecutor(3) as ex:
        assert same(run(n=3000, seed=4, executor=ex, chunk_size=500), reference)


def test_process_pool_executor(reference):
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as ex:
        assert same(run(n=3000, seed=4, executor=ex, chunk_size=400, workers=1), reference)


def test_arrays_give_the_same_result_as_the_samplers(reference):
    P, G = reference.initial_pose.copy(), reference.gain.copy()
    assert same(
        evs.sweep(SC, P, G, seed=123, progress=False, chunk_size=999), reference
    )  # seed unused by arrays


def test_progress_bar_runs(capsys):
    run(n=500, seed=0, progress=True, chunk_size=100)
    assert "500" in capsys.readouterr().err


# -- Ctrl-C (in process; the subprocess case is in test_checkpoint.py) --


@pytest.fixture
def sigint_raises():
    """`_thread.interrupt_main` needs Python's SIGINT handler (absent if the runner ignores
    SIGINT)."""
    import signal

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_keyboard_interrupt_returns_the_finished_chunks(reference, sigint_raises):
    sc = SC.replace(duration=20.0)
    full_n = 400_000  # far more than can finish in the second before the interrupt
    timer = threading.Timer(1.0, _thread.interrupt_main)
    timer.start()
    try:
        with pytest.warns(RuntimeWarning, match="interrupted"):
            res = evs.sweep(sc, POSES, GAINS, n=full_n, seed=4, chunk_size=500, progress=False)
    finally:
        timer.cancel()
    assert not res.complete and res.n_total == full_n
    assert 0 < len(res) < full_n and len(res) % 500 == 0
    assert np.array_equal(res.index, np.arange(len(res)))
    again = evs.sweep(sc, POSES, GAINS, n=len(res), seed=4, progress=False)
    assert all(
        np.array_equal(res.columns[k], again.columns[k], equal_nan=True) for k in res.columns
    )


def test_keyboard_interrupt_with_a_thread_pool(sigint_raises):
    timer = threading.Timer(0.5, _thread.interrupt_main)
    timer.start()
    try:
        with ThreadPoolExecutor(2) as ex, pytest.warns(RuntimeWarning, match="interrupted"):
            res = evs.sweep(
                SC.replace(duration=20.0),
                POSES,
                GAINS,
                n=400_000,
                executor=ex,
                chunk_size=2000,
                workers=1,
                progress=False,
            )
    finally:
        timer.cancel()
    assert not res.complete and len(res) < 400_000


# -- bad input --

P3 = np.zeros((4, 3))
G2 = np.ones((4, 2))


@pytest.mark.parametrize(
    "poses, gains, kw, exc, match",
    [
        (
            np.zeros((4, 2)),
            G2,
            {},
            evs.ShapeError,
            r"initial_poses has shape \(4, 2\), expected \(N, 3\)",
        ),
        (np.zeros(3), G2, {}, evs.ShapeError, "initial_poses has shape"),
        (np.zeros((4, 3), np.float32), G2, {}, evs.ShapeError, "dtype float32"),
        (np.zeros((4, 3), np.int64), G2, {}, evs.ShapeError, "dtype int64"),
        (np.zeros((3, 4)).T, G2, {}, evs.ShapeError, "C-contiguous"),
        (np.zeros((4, 6))[:, ::2], G2, {}, evs.ShapeError, "C-contiguous"),
        (
            np.array([[0, 0, 0], [0, np.nan, 0.0]]),
            None,
            {},
            evs.InvalidParameterError,
            r"initial_poses\[1\].*finite",
        ),
        (np.zeros((0, 3)), None, {}, evs.InvalidParameterError, "N = 0"),
        (P3, np.ones((4, 3)), {}, evs.ShapeError, r"gains has shape \(4, 3\)"),
        (P3, np.ones((3, 2)), {}, evs.ShapeError, "4 rows but gains has 3"),
        (
            P3,
            np.array([[1, 1], [1, 1], [1, -1], [1, 1.0]]),
            {},
            evs.InvalidParameterError,
            r"gains\[2\].*positive definite",
        ),
        (
            P3,
            np.array([np.eye(2), np.eye(2), np.eye(2), [[0, 1], [-1, 0]]]),
            {},
            evs.InvalidParameterError,
            r"gains\[3\].*positive definite",
        ),
        (
            P3,
            np.array([np.eye(2)] * 3 + [[[1, 0], [0, np.inf]]]),
            {},
            evs.InvalidParameterError,
            r"gains\[3\].*finite",
        ),
        (P3, G2, dict(n=5), evs.ShapeError, "n = 5 but initial_poses has 4"),
        (POSES, GAINS, {}, evs.InvalidParameterError, "n is required"),
        (POSES, None, dict(n=0), evs.InvalidParameterError, "invalid n = 0"),
        (GAINS, None, dict(n=3), evs.InvalidParameterError, "initial_poses got a gain sampler"),
        (P3, POSES, {}, evs.InvalidParameterError, "gains got a pose sampler"),
        (P3, G2, dict(executor=object()), evs.InvalidParameterError, "invalid executor"),
        (
            P3,
            G2,
            dict(executor="tcp://127.0.0.1:8786"),
            evs.InvalidParameterError,
            "invalid executor",
        ),
        (P3, G2, dict(seed=-1), evs.InvalidParameterError, "seed"),
        (P3, G2, dict(seed=1.5), evs.InvalidParameterError, "seed"),
        (P3, G2, dict(chunk_size=0), evs.InvalidParameterError, "chunk_size"),
        (P3, G2, dict(workers=0), evs.InvalidParameterError, "workers"),
        (P3, G2, dict(record=[4]), evs.InvalidParameterError, "record"),
        ("abc", None, {}, evs.InvalidParameterError, "initial_poses"),
    ],
)
def test_bad_input(poses, gains, kw, exc, match):
    with pytest.raises(exc, match=match) as info:
        evs.sweep(SC, poses, gains, progress=False, **kw)
    assert isinstance(info.value, evs.EvsError)


def test_bad_scenario():
    with pytest.raises(evs.InvalidParameterError, match="scenario"):
        evs.sweep({"target": (6, 3)}, P3, G2)


def test_errors_from_the_engine_name_the_trajectories(monkeypatch):
    import evs._sweep as sweep_module

    def failing(*a, **k):
        raise evs.InvalidParameterError("row 1 is bad")

    monkeypatch.setattr(sweep_module, "_batch", failing)
    with pytest.raises(evs.InvalidParameterError, match=r"trajectories \[0, 4\): row 1 is bad"):
        evs.sweep(SC, P3 + np.array([0.0, 0.0, 0.0]), G2, progress=False)


# -- SweepResult --


def test_columns_and_status(reference):
    r = reference
    n = len(r)
    shapes = dict(
        index=(n,),
        initial_pose=(n, 3),
        gain=(n, 2),
        final_pose=(n, 3),
        final_features=(n, 2),
        final_error=(n, 2),
        status_code=(n,),
        converged=(n,),
        convergence_time=(n,),
        path_length=(n,),
        min_range=(n,),
        max_abs_bearing=(n,),
        peak_input=(n, 2),
        samples=(n,),
        end_time=(n,),
    )
    assert {k: v.shape for k, v in r.columns.items()} == shapes
    assert r.status.dtype.kind == "U" and set(r.status) <= set(evs.STATUSES)
    assert np.array_equal(r.converged, r.status == "converged")
    np.testing.assert_allclose(r.final_error, r.final_features - np.asarray(SC.desired))
    assert r.complete and r.n_total == n and r.seed == 4
    assert "SweepResult(n=3000" in repr(r)
    with pytest.raises(AttributeError):
        _ = r.no_such_column


def test_summary(reference):
    s = reference.summary()
    counts = {name: int((reference.status == name).sum()) for name in evs.STATUSES}
    assert s["status_counts"] == counts and s["n"] == 3000
    assert s["convergence_rate"] == pytest.approx(counts["converged"] / 3000)
    q = s["time_by_status"]["converged"]
    t = reference.convergence_time[reference.converged]
    assert (
        q["median"] == pytest.approx(np.median(t)) and q["min"] <= q["q05"] <= q["q95"] <= q["max"]
    )
    import json

    json.dumps(s, allow_nan=False)  # JSON-able as is
    assert "convergence rate" in reference.summary_text()


def test_save_load_roundtrip(tmp_path, reference):
    f = reference.save(tmp_path / "r.parquet")
    back = evs.SweepResult.load(f)
    assert same(back, reference)
    assert back.scenario == reference.scenario and back.seed == 4 and back.complete
    assert back.inputs == reference.inputs and back.inputs["initial_poses"]["sampler"] == "annulus"
    assert not list(tmp_path.glob(".*tmp*"))


def test_save_load_full_gain_matrices(tmp_path):
    gains = np.array([[[1.0, 0.2], [-0.2, 0.7]]] * 5)
    r = evs.sweep(SC, np.zeros((5, 3)), gains, progress=False)
    assert r.gain.shape == (5, 2, 2)
    assert same(evs.SweepResult.load(r.save(tmp_path / "g.parquet")), r)
    assert "gain_01" in r.to_pandas().columns


def test_scenario_gain_when_gains_is_none():
    r = evs.sweep(SC.replace(gain=(0.5, 2.0)), np.zeros((3, 3)), progress=False)
    assert np.array_equal(r.gain, [[0.5, 2.0]] * 3)
    r2 = evs.sweep(
        SC.replace(gain=(0.5, 2.0)), np.zeros((3, 3)), np.array([[0.5, 2.0]] * 3), progress=False
    )
    assert same(r, r2)


def test_load_rejects_foreign_files(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"a": [1, 2]}), tmp_path / "x.parquet")
    with pytest.raises(evs.CheckpointError, match="not an evs sweep result"):
        evs.SweepResult.load(tmp_path / "x.parquet")
    (tmp_path / "y.parquet").write_bytes(b"not parquet at all")
    with pytest.raises(evs.CheckpointError, match="cannot read"):
        evs.SweepResult.load(tmp_path / "y.parquet")


def test_to_pandas(reference):
    df = reference.to_pandas()
    assert len(df) == 3000
    assert list(df.columns[:6]) == [
        "index",
        "initial_pose_x",
        "initial_pose_y",
        "initial_pose_theta",
        "gain_k1",
        "gain_k2",
    ]
    assert str(df["status"].dtype) == "category" and list(df["status"].cat.categories) == list(
        evs.STATUSES
    )
    assert np.array_equal(df["status"].astype(str).to_numpy(), reference.status)
    assert np.array_equal(
        df["final_features_delta"].to_numpy(), reference.final_features[:, 1], equal_nan=True
    )


def test_plots(reference):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for draw in (
        lambda ax: reference.plot_basin(ax),
        lambda ax: reference.plot_basin(ax, color="convergence_time"),
        reference.plot_convergence_time_histogram,
        reference.plot_success_vs_gain,
    ):
        fig, ax = plt.subplots()
        assert draw(ax) is ax
        fig.canvas.draw()
        plt.close(fig)
    grid = evs.sweep(
        SC,
        S.PoseGrid(x=(0, 4, 5), y=(0, 2, 3)),
        S.GainGrid(k1=(0.5, 2, 3), k2=(0.5, 2, 5)),
        progress=False,
    )
    ax = grid.plot_success_vs_gain()
    assert len(ax.lines) == 2
    from matplotlib.collections import QuadMesh

    for color in ("status", "convergence_time"):  # a complete grid is drawn as an image
        ax = grid.plot_basin(color=color)
        assert any(isinstance(c, QuadMesh) for c in ax.collections)
        ax.figure.canvas.draw()
    plt.close("all")
    with pytest.raises(evs.InvalidParameterError, match="color"):
        reference.plot_basin(color="rainbow")


def test_grids_set_n():
    r = evs.sweep(SC, S.PoseGrid(x=(0, 4, 5), y=(0, 2, 3)), progress=False)
    assert len(r) == 15
    with pytest.raises(evs.ShapeError, match="must agree"):
        evs.sweep(
            SC, S.PoseGrid(x=(0, 4, 5), y=(0, 2, 3)), S.GainGrid(k1=(1, 2, 4)), progress=False
        )
    r = evs.sweep(
        SC, S.PoseGrid(x=(0, 4, 2), y=(0, 2, 2)), S.GainGrid(k1=(1, 2, 4)), progress=False
    )
    assert len(r) == 4


def test_scenario_pickles_for_the_workers():
    sc = pickle.loads(pickle.dumps(SC))
    assert sc == SC
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert same(evs.sweep(sc, P3, G2, progress=False), evs.sweep(SC, P3, G2, progress=False))


def test_a_signal_while_a_chunk_is_stored_is_delivered_after_it():
    # A Ctrl-C between writing a chunk's file and recording it would leave a checkpoint holding
    # more than the returned result: storing is never interrupted, the signal lands after.
    import os
    import signal
    import time

    from evs._sweep import _signals_deferred

    stored = []
    with pytest.raises(KeyboardInterrupt):
        with _signals_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            stored.append("chunk")
    assert stored == ["chunk"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


@pytest.mark.parametrize("kind", ["ideal", "stack"])
def test_a_record_too_long_to_hold_is_refused_before_any_chunk(tmp_path, kind):
    # record= replays rows with evs.simulate once the chunks are done: a history it would
    # refuse must be refused up front, before hours of chunks are computed and lost.
    sc = (
        evs.Scenario(duration=1e7, dt=0.01)
        if kind == "ideal"
        else evs.StackScenario.paper().replace(duration=1e7, dt=0.01)
    )
    out = tmp_path / "ck"
    with pytest.raises(evs.InvalidParameterError, match="every = 10") as info:
        evs.sweep(sc, n=2, record=[0], progress=False, out=out)
    with pytest.raises(evs.InvalidParameterError) as direct:
        evs.simulate(sc.replace(duration=1e7), every=10)
    assert str(info.value) == str(direct.value)  # the same check, the same words
    assert not list(out.glob("chunk-*"))
