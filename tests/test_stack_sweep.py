"""`evs.sweep` of a general stack (issue 5): rows equal per-trajectory `evs.simulate`, bit
reproducible whatever the workers, chunking or executor (a Dask cluster included), resumable
from a checkpoint whose key includes the stack, tables and plots, the TOML example end to end,
bad input named."""

from __future__ import annotations

import json
import multiprocessing
import pickle
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import evs
from evs import Bearing, ImagePoint, Range, Robot, Stack, StackScenario
from evs import samplers as S

# An omnidirectional robot on two landmarks, bearing + range on each: 4 features, 3 inputs (pinv).
PLANAR = StackScenario(
    Stack(
        Robot.omnidirectional(),
        [(6.0, 3.0), (5.0, 0.0)],
        [Bearing(0), Range(0), Bearing(1), Range(1)],
    ),
    (0.0, 0.0, 0.0),
    desired_pose=(3.0, 1.0, 0.2),
    duration=2.0,
    min_range=0.2,
    tolerance=0.05,
)
POSES = S.Annulus(radius=(1.0, 4.0), heading_spread=0.6)
GAINS = S.LogUniformGain(k1=(0.3, 3.0))  # isotropic: scalar gains K = k I
N = 400

# A free flyer on four image points (8 features, 6 inputs).
SPATIAL = StackScenario(
    Stack(
        Robot.free_flyer(),
        [(2.0, 0.5, 0.3), (3.0, -0.5, 0.3), (2.5, 0.0, -0.4), (2.2, -0.3, 0.5)],
        [ImagePoint(i) for i in range(4)],
    ),
    (0.0,) * 6,
    desired_pose=(0.5, 0.0, 0.0, 0.0, 0.0, 0.0),
    duration=2.0,
)
SPATIAL_POSES = S.SpatialBox(low=(-0.3, -0.3, -0.3), high=(0.3, 0.3, 0.3), rotation_spread=0.2)


def same(a: evs.SweepResult, b: evs.SweepResult) -> bool:
    assert set(a.columns) == set(b.columns)
    return all(np.array_equal(a.columns[k], b.columns[k], equal_nan=True) for k in a.columns)


@pytest.fixture(scope="module")
def reference():
    return evs.sweep(PLANAR, POSES, GAINS, n=N, seed=3, progress=False)


def test_columns_and_agreement_with_simulate(reference):
    res = reference
    d, k, m = 3, 4, 3
    shapes = {
        "initial_pose": (N, d),
        "gain": (N,),
        "final_pose": (N, d),
        "final_features": (N, k),
        "final_error": (N, k),
        "status_code": (N,),
        "converged": (N,),
        "convergence_time": (N,),
        "path_length": (N,),
        "min_range": (N,),
        "max_condition": (N,),
        "peak_input": (N, m),
        "samples": (N,),
        "end_time": (N,),
    }
    assert {name: res.columns[name].shape for name in shapes} == shapes
    assert set(res.status) <= set(evs.STATUSES) and res.converged.any()
    valid = np.flatnonzero(
        res.samples > 1
    )  # a start outside the domain has no trajectory to compare
    assert len(valid) > N // 2
    for i in valid[[0, 1, 7, 123, -1]]:
        tr = evs.simulate(PLANAR.replace(initial_pose=res.initial_pose[i], gain=float(res.gain[i])))
        assert tr.status == res.status[i]
        np.testing.assert_allclose(res.final_pose[i], tr.final_pose, atol=1e-12)
        np.testing.assert_allclose(res.final_features[i], tr.final_features, atol=1e-12)
        np.testing.assert_allclose(res.peak_input[i], tr.peak_input, atol=1e-12)
        for col in ("final_error", "path_length", "min_range", "max_condition", "convergence_time"):
            np.testing.assert_allclose(res.columns[col][i], getattr(tr, col), atol=1e-12)
        assert res.samples[i] == tr.samples == len(tr) and res.end_time[i] == tr.t[-1]


def test_bit_identical_whatever_workers_chunks_and_executor(reference):
    assert same(
        evs.sweep(PLANAR, POSES, GAINS, n=N, seed=3, workers=1, chunk_size=100, progress=False),
        reference,
    )
    assert same(
        evs.sweep(PLANAR, POSES, GAINS, n=N, seed=3, workers=2, chunk_size=77, progress=False),
        reference,
    )
    with ThreadPoolExecutor(2) as ex:
        assert same(
            evs.sweep(
                PLANAR, POSES, GAINS, n=N, seed=3, executor=ex, chunk_size=150, progress=False
            ),
            reference,
        )
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as ex:
        assert same(
            evs.sweep(
                PLANAR, POSES, GAINS, n=N, seed=3, executor=ex, chunk_size=200, progress=False
            ),
            reference,
        )
    # the first rows of a sweep are the smaller sweep; arrays give what the samplers drew
    assert same(
        evs.sweep(PLANAR, POSES, GAINS, n=50, seed=3, progress=False),
        evs.sweep(
            PLANAR, reference.initial_pose[:50].copy(), reference.gain[:50].copy(), progress=False
        ),
    )


def test_gain_forms():
    P = POSES.sample(60, seed=1, scenario=PLANAR)
    k = np.linspace(0.5, 2.0, 60)
    scalar = evs.sweep(PLANAR, P, k, progress=False)
    diag = evs.sweep(PLANAR, P, np.repeat(k[:, None], 4, axis=1), progress=False)
    full = evs.sweep(PLANAR, P, k[:, None, None] * np.eye(4), progress=False)
    assert (
        scalar.gain.shape == (60,) and diag.gain.shape == (60, 4) and full.gain.shape == (60, 4, 4)
    )
    for other in (diag, full):
        np.testing.assert_allclose(other.final_features, scalar.final_features, atol=1e-12)
        np.testing.assert_array_equal(other.status_code, scalar.status_code)
    # None: the scenario's own gain, as given (a full matrix here)
    K = np.diag([1.0, 2.0, 1.0, 2.0]) + 0.1 * (np.eye(4, k=1) - np.eye(4, k=-1))
    own = evs.sweep(PLANAR.replace(gain=K), P, progress=False)
    assert own.gain.shape == (60, 4, 4) and np.array_equal(own.gain[5], K)


def test_resume_after_an_interrupted_sweep(tmp_path, reference):
    out = tmp_path / "ck"
    full = evs.sweep(PLANAR, POSES, GAINS, n=N, seed=3, chunk_size=100, out=out, progress=False)
    assert same(full, reference) and same(evs.SweepResult.load(out), reference)
    # a sweep killed after two of its four chunks: what is on disk is those two
    for lost in ("chunk-000001.parquet", "chunk-000003.parquet"):
        (out / lost).unlink()
    partial = evs.SweepResult.load(out)
    assert not partial.complete and len(partial) == 200
    with pytest.raises(evs.CheckpointError, match="resume=True"):
        evs.sweep(PLANAR, POSES, GAINS, n=N, seed=3, chunk_size=100, out=out, progress=False)
    resumed = evs.sweep(PLANAR, POSES, GAINS, n=N, seed=3, out=out, resume=True, progress=False)
    assert resumed.complete and same(resumed, reference)
    # the key includes the stack: another landmark is another sweep
    moved = PLANAR.replace(
        stack=Stack(Robot.omnidirectional(), [(6.0, 3.1), (5.0, 0.0)], PLANAR.stack.sensors)
    )
    with pytest.raises(evs.CheckpointError, match=r"another sweep.*scenario"):
        evs.sweep(moved, POSES, GAINS, n=N, seed=3, out=out, resume=True, progress=False)


def test_keyboard_interrupt_returns_the_finished_chunks(monkeypatch, tmp_path, reference):
    from evs import _sweep

    calls = []
    real = _sweep._batch

    def interrupted(*args, **kw):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*args, **kw)

    monkeypatch.setattr(_sweep, "_batch", interrupted)
    with pytest.warns(RuntimeWarning, match="interrupted"):
        res = evs.sweep(
            PLANAR, POSES, GAINS, n=N, seed=3, chunk_size=100, out=tmp_path / "ck", progress=False
        )
    assert not res.complete and len(res) == 200
    monkeypatch.setattr(_sweep, "_batch", real)
    resumed = evs.sweep(
        PLANAR,
        POSES,
        GAINS,
        n=N,
        seed=3,
        chunk_size=100,
        out=tmp_path / "ck",
        resume=True,
        progress=False,
    )
    assert same(resumed, reference)


def test_ctrl_c_stops_a_running_stack_sweep(tmp_path):
    import _thread
    import signal
    import threading

    previous = signal.signal(
        signal.SIGINT, signal.default_int_handler
    )  # interrupt_main needs Python's handler
    import time

    stop = threading.Event()

    def interrupt_after_two_chunks() -> (
        None
    ):  # Ctrl-C once some chunks are on disk, however loaded the machine
        while not stop.is_set():
            if len(list((tmp_path / "ck").glob("chunk-*.parquet"))) >= 2:
                _thread.interrupt_main()
                return
            time.sleep(0.01)

    timer = threading.Thread(target=interrupt_after_two_chunks, daemon=True)
    t0 = time.monotonic()
    timer.start()
    try:
        with pytest.warns(RuntimeWarning, match="interrupted"):
            res = evs.sweep(
                PLANAR.replace(duration=20.0),
                POSES,
                GAINS,
                n=200_000,
                seed=3,
                chunk_size=20,
                out=tmp_path / "ck",
                progress=False,
            )
    finally:
        stop.set()
        timer.join()
        signal.signal(signal.SIGINT, previous)
    assert time.monotonic() - t0 < 30.0  # the running chunks were cancelled, not run to the end
    assert not res.complete and 0 < len(res) < 200_000 and len(res) % 20 == 0
    assert same(evs.SweepResult.load(tmp_path / "ck"), res)


@pytest.mark.parametrize("inversion", ["pinv", "dls", "auto"])
def test_condition_bound_brackets_cond_and_changes_nothing_else(inversion):
    """``condition="bound"`` reports ‖R‖_F ‖R⁻¹‖_F, between cond(J) and min(k, m) cond(J) of
    the same samples, recomputed here by numpy's SVD of J at each recorded pose; every other
    column is the exact mode's, and sweep rows equal `evs.simulate`."""
    exact = SPATIAL.replace(inversion=inversion, duration=1.0)
    bound = exact.replace(condition="bound")
    assert bound.to_dict()["condition"] == "bound" and "condition" not in exact.to_dict()
    assert StackScenario.from_dict(bound.to_dict()) == bound
    te, tb = evs.simulate(exact), evs.simulate(bound)
    np.testing.assert_array_equal(tb.pose, te.pose)
    np.testing.assert_array_equal(tb.u, te.u)
    cond = np.array([np.linalg.cond(bound.stack.interaction_matrix(p)) for p in tb.pose])
    n = min(bound.stack.features, bound.stack.inputs)
    assert np.all(tb.condition >= cond * (1 - 1e-9)) and np.all(
        tb.condition <= n * cond * (1 + 1e-9)
    )
    assert not np.allclose(tb.condition, cond, rtol=1e-3)  # a bound, not the value
    np.testing.assert_allclose(te.condition, cond, rtol=1e-9)
    a = evs.sweep(exact, SPATIAL_POSES, n=40, seed=5, progress=False)
    b = evs.sweep(bound, SPATIAL_POSES, n=40, seed=5, progress=False)
    for col in a.columns:
        if col != "max_condition":
            np.testing.assert_array_equal(a.columns[col], b.columns[col], err_msg=col)
    ratio = b.columns["max_condition"] / a.columns["max_condition"]
    assert np.all(ratio >= 1 - 1e-12) and np.all(ratio <= n * (1 + 1e-12))
    row = evs.simulate(bound.replace(initial_pose=tuple(b.columns["initial_pose"][7])))
    assert row.max_condition == b.columns["max_condition"][7]


def test_spatial_box_is_counter_based():
    box = S.SpatialBox(low=(-1.0, 0.0, 2.0), high=(1.0, 0.5, 2.0), rotation_spread=0.7)
    rows = box.sample(300, seed=9)
    assert rows.shape == (300, 6)
    np.testing.assert_array_equal(box.draw(9, 120, 250), rows[120:250])
    assert np.all((rows[:, :3] >= (-1.0, 0.0, 2.0)) & (rows[:, :3] <= (1.0, 0.5, 2.0)))
    angle = np.linalg.norm(rows[:, 3:], axis=1)
    assert angle.max() <= 0.7 and angle.max() > 0.6
    with pytest.raises(evs.InvalidParameterError, match="rotation_spread"):
        S.SpatialBox(rotation_spread=4.0)
    assert S.from_config(
        "pose", {"sampler": "spatial_box", "low": [0, 0, 0], "high": [1, 1, 1]}, "initial_poses"
    ) == S.SpatialBox((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))


def test_tables_summary_and_plots(tmp_path, reference):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = reference
    res.save(tmp_path / "r.parquet")
    back = evs.SweepResult.load(tmp_path / "r.parquet")
    assert same(back, res) and back.scenario == PLANAR
    df = res.to_pandas()
    assert {"final_features_3", "peak_input_2", "gain", "max_condition", "status"} <= set(
        df.columns
    ) and len(df) == N
    s = res.summary()
    assert s["n"] == N and sum(s["status_counts"].values()) == N
    json.dumps(s)
    assert "convergence rate" in res.summary_text()
    for plot in (res.plot_basin, res.plot_convergence_time_histogram, res.plot_success_vs_gain):
        assert plot() is not None
    res.plot_basin(color="convergence_time")
    grid = evs.sweep(
        PLANAR.replace(duration=0.5),
        S.PoseGrid(x=(0.0, 4.0, 5), y=(-1.0, 2.0, 4), theta=0.0, heading="target"),
        progress=False,
    )
    grid.plot_basin()
    plt.close("all")
    # a checkpoint of full-matrix gains reads back too
    P = POSES.sample(20, seed=0, scenario=PLANAR)
    full = evs.sweep(
        PLANAR,
        P,
        np.broadcast_to(np.eye(4), (20, 4, 4)).copy(),
        out=tmp_path / "full",
        progress=False,
    )
    assert same(evs.SweepResult.load(tmp_path / "full"), full)


def test_spatial_stack_sweep(tmp_path):
    res = evs.sweep(
        SPATIAL,
        SPATIAL_POSES,
        S.UniformGain(k1=(0.5, 2.0)),
        n=40,
        seed=1,
        chunk_size=16,
        out=tmp_path / "ck",
        record=[0, 5],
        progress=False,
    )
    assert (
        res.initial_pose.shape == (40, 6)
        and res.final_features.shape == (40, 8)
        and res.peak_input.shape == (40, 6)
    )
    assert np.all(np.linalg.norm(res.initial_pose[:, 3:], axis=1) <= 0.2 + 1e-12)
    start_error = np.array(
        [
            np.linalg.norm(SPATIAL.stack.measure(p) - SPATIAL.desired_features)
            for p in res.initial_pose
        ]
    )
    assert np.all(
        np.linalg.norm(res.final_error, axis=1) < 0.6 * start_error
    )  # K ≥ 0.5 I for 2 s: e^-1 of the start, about
    assert same(evs.SweepResult.load(tmp_path / "ck"), res)
    assert set(res.records) == {0, 5} and isinstance(res.records[5], evs.StackTrajectory)
    np.testing.assert_array_equal(res.records[5].final_features, res.final_features[5])
    import matplotlib

    matplotlib.use("Agg")
    res.plot_basin()  # projected on x–y
    # pickles for the workers (Dask ships scenarios)
    assert pickle.loads(pickle.dumps(SPATIAL)) == SPATIAL


def test_start_outside_the_domain_is_a_row_not_an_error():
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, np.pi], [6.0, 3.0, 0.0]])
    res = evs.sweep(PLANAR, poses, progress=False)
    assert res.status[0] not in ("target_lost", "collision") and res.status[1] == "target_lost"
    assert res.status[2] in ("target_lost", "collision") and res.samples[2] == 0
    assert (
        np.isnan(res.final_features[1]).all()
        and np.array_equal(res.final_pose[1], poses[1])
        and res.samples[1] == 0
    )


@pytest.mark.parametrize(
    "poses, gains, sc, exc, match",
    [
        (
            np.zeros((4, 6)),
            None,
            PLANAR,
            evs.ShapeError,
            r"initial_poses has shape \(4, 6\), expected \(N, 3\)",
        ),
        (np.zeros((4, 3)), None, SPATIAL, evs.ShapeError, r"expected \(N, 6\)"),
        (
            np.zeros((4, 3)),
            np.ones((4, 3)),
            PLANAR,
            evs.ShapeError,
            r"gains has shape \(4, 3\), expected \(N,\) or \(N, 4\) or \(N, 4, 4\)",
        ),
        (
            np.zeros((4, 3)),
            np.array([1.0, 1.0, -1.0, 1.0]),
            PLANAR,
            evs.InvalidParameterError,
            r"gains\[2\].*positive definite",
        ),
        (
            np.zeros((2, 3)),
            np.array([np.eye(4), -np.eye(4)]),
            PLANAR,
            evs.InvalidParameterError,
            r"gains\[1\].*positive definite",
        ),
        (
            np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]),
            None,
            PLANAR,
            evs.InvalidParameterError,
            r"initial_poses\[1\].*finite",
        ),
        (POSES, None, SPATIAL, evs.InvalidParameterError, "SpatialBox"),
        (SPATIAL_POSES, None, PLANAR, evs.InvalidParameterError, "6-value poses"),
        (
            POSES,
            S.UniformGain(k1=(1.0, 2.0), k2=(1.0, 2.0)),
            PLANAR,
            evs.InvalidParameterError,
            "leave k2 out",
        ),
    ],
)
def test_bad_input(poses, gains, sc, exc, match):
    with pytest.raises(exc, match=match):
        evs.sweep(sc, poses, gains, n=4, progress=False)


def test_a_gain_row_the_core_refuses_is_named_up_front():
    # The core refuses diag(1, -1e-20, 1, 1) when that row's chunk runs; the sweep names it by
    # its index in gains before any chunk runs.
    poses = np.tile(PLANAR.initial_pose, (12, 1))
    gains = np.ones((12, 4))
    gains[9] = (1.0, -1e-20, 1.0, 1.0)
    with pytest.raises(
        evs.InvalidParameterError,
        match=r"^invalid gains\[9\] = \[1\.0, -1e-20, 1\.0, 1\.0\]: must be positive definite",
    ) as info:
        evs.sweep(PLANAR, poses, gains, chunk_size=4, progress=False)
    assert "trajectories" not in str(info.value) and "row 1" not in str(info.value)


def _core_accepts(sc: StackScenario, gain: np.ndarray) -> bool:
    try:
        evs._core.stack_batch_simulate(
            sc._core_scenario,
            np.array([sc.initial_pose]),
            np.ascontiguousarray(gain[None]),
            workers=1,
        )
    except evs.InvalidParameterError:
        return False
    return True


def _sweep_accepts(sc: StackScenario, gain: np.ndarray) -> bool:
    try:
        evs.sweep(sc, np.array([sc.initial_pose]), gain[None], progress=False)
    except evs.InvalidParameterError:
        return False
    return True


@pytest.mark.parametrize("form", ["scalar", "diagonal", "full"])
def test_gain_row_check_is_the_cores(form):
    # Rows positive definite exactly when low > 0 (the symmetric part is diag(1, low, 0.5, 1)
    # times the scale), scaled down and up, with antisymmetric parts (which do not count):
    # the sweep's up-front check, the batch engine and that verdict agree on every one.
    sc = PLANAR.replace(duration=0.02)
    rows, expected = [], []
    for low in (-1.0, 0.0, 1e-20, 5e-15, 9e-15, 1.2e-14, 2e-14, 1e-13, 1e-3, 1.0):
        for scale in (1e-200, 1.0, 1e150):
            d = scale * np.array([1.0, low, 0.5, 1.0])
            if form == "scalar":
                rows.append(np.array(scale * low))
            elif form == "diagonal":
                rows.append(d)
            else:
                rows.append(np.diag(d) + scale * 3.0 * (np.eye(4, k=1) - np.eye(4, k=-1)))
            expected.append(low > 0)
    verdicts = [(_sweep_accepts(sc, g), _core_accepts(sc, g)) for g in rows]
    assert verdicts == [(e, e) for e in expected], [
        (g.tolist(), v) for g, v, e in zip(rows, verdicts, expected, strict=True) if v != (e, e)
    ]


def test_checkpoint_manifest_is_standard_json_with_an_infinite_max_condition(tmp_path):
    from evs.checkpoint import read_manifest, sweep_key

    sc = PLANAR.replace(max_condition=np.inf, duration=0.5)
    out = tmp_path / "ck"
    res = evs.sweep(sc, POSES, GAINS, n=40, seed=3, chunk_size=20, out=out, progress=False)
    text = (out / "_manifest.json").read_text()

    def refuse(name: str) -> None:
        raise ValueError(f"not standard JSON: {name}")

    manifest = json.loads(text, parse_constant=refuse)  # no Infinity / NaN literals
    assert manifest["sweep"]["scenario"]["max_condition"] == {"$float": "inf"}
    decoded = read_manifest(out)
    assert decoded["sweep"]["scenario"]["max_condition"] == np.inf and decoded["key"] == sweep_key(
        decoded["sweep"]
    )
    # the Parquet metadata of the chunks too
    import pyarrow.parquet as pq

    json.loads(pq.read_schema(out / "chunk-000000.parquet").metadata[b"evs"], parse_constant=refuse)
    loaded = evs.SweepResult.load(out)
    assert loaded.scenario == sc and same(loaded, res)
    # resumable: the key of the same sweep is the same
    (out / "chunk-000001.parquet").unlink()
    assert same(
        evs.sweep(sc, POSES, GAINS, n=40, seed=3, out=out, resume=True, progress=False), res
    )


def test_a_checkpoint_written_with_infinity_literals_is_still_read_and_resumed(tmp_path):
    # Earlier versions wrote json.dumps' default, `Infinity`; its key is the same.
    sc = PLANAR.replace(max_condition=np.inf, duration=0.5)
    out = tmp_path / "ck"
    res = evs.sweep(sc, POSES, GAINS, n=40, seed=3, chunk_size=20, out=out, progress=False)
    from evs.checkpoint import read_manifest

    old = read_manifest(out)
    (out / "_manifest.json").write_text(json.dumps(old, indent=1, sort_keys=True))
    assert "Infinity" in (out / "_manifest.json").read_text()
    (out / "chunk-000001.parquet").unlink()
    assert same(
        evs.sweep(sc, POSES, GAINS, n=40, seed=3, out=out, resume=True, progress=False), res
    )
    # a finite max_condition: the manifest and its key are what they were
    fin = tmp_path / "fin"
    evs.sweep(PLANAR.replace(duration=0.5), POSES, GAINS, n=20, seed=3, out=fin, progress=False)
    m = json.loads((fin / "_manifest.json").read_text())
    assert (fin / "_manifest.json").read_text() == json.dumps(m, indent=1, sort_keys=True)


# -- the TOML example and the CLI --

EXAMPLE = Path(evs.__file__).parent / "examples" / "stack_sweep.toml"


def test_example_config_end_to_end(tmp_path, capsys):
    from evs import sweep_config
    from evs.cli import main

    out = tmp_path / "out"
    assert (
        main(
            [
                "sweep",
                str(EXAMPLE),
                "--out",
                str(out),
                "--n",
                "24",
                "--chunk-size",
                "8",
                "--no-progress",
            ]
        )
        == 0
    )
    assert "convergence rate" in capsys.readouterr().out
    for f in ("results/_manifest.json", "summary.json", "basin.png", "convergence_time.png"):
        assert (out / f).is_file()
    cfg = sweep_config.load(EXAMPLE)
    assert isinstance(cfg.scenario, StackScenario)
    cfg.n, cfg.chunk_size = 24, 8
    res = evs.SweepResult.load(out / "results")
    assert res.scenario == cfg.scenario and same(
        res, evs.sweep(cfg.scenario, progress=False, **cfg.sweep_kwargs())
    )
    assert (
        json.loads((out / "summary.json").read_text())["scenario"]["stack"]["robot"]
        == cfg.scenario.stack.robot.name
    )


# -- a real Dask cluster (two worker processes) --


def test_dask_cluster_gives_the_same_bits(reference):
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=40,
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        res = evs.sweep(
            PLANAR, POSES, GAINS, n=N, seed=3, executor=client, chunk_size=100, progress=False
        )
    assert res.complete and same(res, reference)
