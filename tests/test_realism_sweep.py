"""The real loop in `evs.sweep`, its checkpoints and its TOML config: the noise of trajectory i
comes from (seed, i), so a noisy sweep is bit-identical whatever the workers, chunking or
executor, and each row is `evs.simulate(..., seed=seed, index=i)` exactly."""

from __future__ import annotations

import dataclasses
import math
import re
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import evs
from evs import samplers as S
from evs import sweep_config
from evs.cli import main

NOISY = evs.Scenario(
    duration=4.0,
    tolerance=0.05,
    camera=evs.Camera(pixel_noise=1.0, quantize=True, fov=1.4),
    sonar=evs.Sonar(range_noise=0.01, ring_radius=0.05, range_resolution=0.002),
    calibration=evs.Calibration(focal_mm=5.2),
    timing=evs.Timing(control_period=0.02, latency=1),
    actuator=evs.Actuator(v_max=1.0, w_max=1.0, mode="scale"),
)
QUIET = NOISY.replace(
    camera=dataclasses.replace(NOISY.camera, pixel_noise=0.0),
    sonar=dataclasses.replace(NOISY.sonar, range_noise=0.0),
)
POSES = S.Annulus(radius=(0.5, 6.0), heading_spread=1.0)
GAINS = S.LogUniformGain(k1=(0.2, 5.0), k2=(0.2, 5.0))
N = 1200
EXAMPLE = Path(evs.__file__).parent / "examples" / "realism.toml"
OUTCOMES = (
    "status_code",
    "samples",
    "final_pose",
    "final_features",
    "convergence_time",
    "path_length",
    "min_range",
    "max_abs_bearing",
    "peak_input",
    "end_time",
)


def same(a: evs.SweepResult, b: evs.SweepResult) -> bool:
    assert set(a.columns) == set(b.columns)
    return all(np.array_equal(a.columns[k], b.columns[k], equal_nan=True) for k in a.columns)


def run(sc: evs.Scenario = NOISY, **kw) -> evs.SweepResult:
    kw.setdefault("progress", False)
    return evs.sweep(sc, kw.pop("initial_poses", POSES), kw.pop("gains", GAINS), **kw)


@pytest.fixture(scope="module")
def reference() -> evs.SweepResult:
    return run(n=N, seed=3)


def test_the_reference_has_every_kind_of_run(reference):
    counts = reference.summary()["status_counts"]
    assert counts["converged"] > 50 and counts["not_converged"] > 50 and counts["target_lost"] > 50
    assert (reference.samples == 0).sum() > 50  # starts outside the 80° field of view


def test_rows_are_simulate_with_the_same_seed_and_index(reference):
    rows = [i for i in range(N) if reference.samples[i] > 0][:: N // 12]
    for i in rows:
        sc = NOISY.replace(
            initial_pose=tuple(reference.initial_pose[i]), gain=tuple(reference.gain[i])
        )
        tr = evs.simulate(sc, seed=3, index=i)
        assert tr.status == reference.status[i] and len(tr) == reference.samples[i]
        assert np.array_equal(tr.final_pose, reference.final_pose[i]), (
            i
        )  # the same code, the same bits
        assert np.array_equal(tr.peak_input, reference.peak_input[i])
        assert tr.path_length == reference.path_length[i]
        assert np.array_equal(tr.convergence_time, reference.convergence_time[i], equal_nan=True)
        other = evs.simulate(sc, seed=3, index=i + 1)  # another trajectory's noise: another run
        assert not np.array_equal(other.final_pose, tr.final_pose)
    lost = int(np.flatnonzero(reference.samples == 0)[0])
    with pytest.raises(evs.OutOfDomainError, match="target_lost"):
        evs.simulate(
            NOISY.replace(initial_pose=tuple(reference.initial_pose[lost])), seed=3, index=lost
        )


def test_records_replay_their_rows(reference):
    res = run(n=300, seed=3, record=[1, 2, 299], record_every=7)
    kept = [i for i in (1, 2, 299) if res.samples[i] > 0]
    assert sorted(res.records) == kept and kept
    for i in kept:
        tr = res.records[i]
        assert tr.measured is not None and np.array_equal(tr.final_pose, res.final_pose[i])
        np.testing.assert_allclose(
            tr.pose[0], res.initial_pose[i], rtol=0, atol=1e-12
        )  # via the landmark chart
        assert tr.status == res.status[i]


@pytest.mark.parametrize(
    "kw",
    [
        dict(workers=1),
        dict(workers=2, chunk_size=77),
        dict(chunk_size=N),
        dict(chunk_size=1, n=40),
        dict(chunk_size=500, n=500),
    ],
)
def test_bit_identical_whatever_workers_and_chunk_size(reference, kw):
    n = kw.pop("n", N)
    r = run(n=n, seed=3, **kw)
    ref = reference if n == N else run(n=n, seed=3)
    assert same(r, ref), kw
    # and a shorter sweep is the first rows of a longer one: noise is per index, not per chunk
    assert all(
        np.array_equal(r.columns[k], reference.columns[k][:n], equal_nan=True) for k in r.columns
    )


def test_thread_pool_executor(reference):
    with ThreadPoolExecutor(3) as ex:
        assert same(run(n=N, seed=3, executor=ex, chunk_size=250), reference)


def test_the_seed_fixes_the_noise():
    P, G = POSES.sample(200, seed=1, scenario=NOISY), GAINS.sample(200, seed=1)
    a, b = (
        evs.sweep(NOISY, P, G, seed=0, progress=False),
        evs.sweep(NOISY, P, G, seed=1, progress=False),
    )
    assert np.array_equal(
        a.initial_pose, b.initial_pose
    )  # array inputs: the seed only drives the noise
    moved = a.samples > 0
    assert not np.array_equal(a.final_pose[moved], b.final_pose[moved])
    # without noise the seed changes nothing
    assert same(
        evs.sweep(QUIET, P, G, seed=0, progress=False),
        evs.sweep(QUIET, P, G, seed=1, progress=False),
    )


def test_the_noise_spreads_identical_starts():
    # 400 trajectories from one start with one gain differ only in their noise; held still (the
    # latency never lets a reading through), they all end where they began.
    P = np.zeros((400, 3))
    res = evs.sweep(NOISY.replace(duration=10.0, tolerance=0.05), P, progress=False, seed=9)
    assert len(np.unique(res.final_pose[:, 0])) == 400
    spread = res.final_features[:, 1].std()
    assert 0 < spread < 0.1  # the quantized, noisy readings spread the runs a little, not a lot
    still = evs.sweep(NOISY.replace(timing=evs.Timing(latency=10**4)), P, progress=False, seed=9)
    assert np.all(still.final_pose == 0.0)


def test_seeds_beyond_64_bits_are_refused_for_the_real_loop():
    with pytest.raises(
        evs.InvalidParameterError, match=r"seed = 18446744073709551616.*below 2\*\*64"
    ):
        run(n=3, seed=2**64)
    run(n=3, seed=2**64 - 1)


def test_checkpoint_and_load_keep_the_real_loop(tmp_path, reference):
    res = run(n=N, seed=3, out=tmp_path / "ck", chunk_size=400)
    assert same(res, reference)
    back = evs.SweepResult.load(tmp_path / "ck")
    assert same(back, reference) and back.scenario == NOISY and back.scenario.is_realistic
    saved = evs.SweepResult.load(res.save(tmp_path / "r.parquet"))
    assert same(saved, reference) and saved.scenario == NOISY
    # resuming with other noise is another sweep
    with pytest.raises(evs.CheckpointError, match="differs in: scenario"):
        run(QUIET, n=N, seed=3, out=tmp_path / "ck", chunk_size=400, resume=True)
    # the ideal loop's checkpoints are not those of the real one
    with pytest.raises(evs.CheckpointError, match="differs in: scenario"):
        run(
            evs.Scenario(duration=4.0, tolerance=0.05),
            n=N,
            seed=3,
            out=tmp_path / "ck",
            chunk_size=400,
            resume=True,
        )


# -- the TOML config -------------------------------------------------------------------------------


def test_example_config_end_to_end(tmp_path, capsys):
    cfg = sweep_config.load(EXAMPLE)
    sc = cfg.scenario
    assert sc.is_realistic
    assert sc.camera == evs.Camera(pixel_noise=1.0, quantize=True, fov=math.radians(60))
    assert sc.sonar.transducers == 16 and sc.calibration.speed_of_sound == 345.0
    assert sc.timing == evs.Timing(control_period=0.05, latency=1) and sc.actuator == evs.Actuator(
        0.5, 1.0, "scale"
    )
    out = tmp_path / "out"
    assert (
        main(
            ["sweep", str(EXAMPLE), "--out", str(out), "--n", "300", "--seed", "2", "--no-progress"]
        )
        == 0
    )
    assert "convergence rate" in capsys.readouterr().out
    res = evs.SweepResult.load(out / "results")
    cfg.n, cfg.seed = 300, 2
    direct = evs.sweep(sc, progress=False, **cfg.sweep_kwargs())
    assert same(res, direct) and res.scenario == sc
    assert set(res.status) >= {"converged", "target_lost"}


REALISTIC = "[sweep]\nn = 3\n"


@pytest.mark.parametrize(
    "text, match",
    [
        ("[camera]\nfov = 3.2\n", r"invalid camera\.fov = 3\.2: must lie in \(0, π\) rad"),
        ("[camera]\npixel_nois = 1.0\n", r"unknown key\(s\) camera\.pixel_nois"),
        ("[camera]\nquantize = 'yes'\n", r"camera\.quantize = 'yes'"),
        ("[camera]\noffset = [0.1]\n", r"camera\.offset has shape"),
        ("camera = 3\n", r"\[camera\] must be a table"),
        ("[sonar]\ntransducers = 2.5\n", r"sonar\.transducers = 2\.5"),
        ("[sonar]\nbeam_width = 0.0\n", r"sonar\.beam_width"),
        ("[sonar]\nrange_noise = -0.1\n", r"sonar\.range_noise"),
        ("[calibration]\nspeed_of_sound = 0.0\n", r"calibration\.speed_of_sound"),
        ("[calibration]\nfocus = 5.0\n", r"calibration\.focus"),
        ("[timing]\nlatency = -1\n", r"timing\.latency = -1"),
        ("[timing]\nlatency = 1.5\n", r"timing\.latency = 1\.5"),
        (
            "[timing]\ncontrol_period = 0.015\n",
            r"timing\.control_period = 0\.015: must be a whole multiple .*dt = 0\.01",
        ),
        ("[actuator]\nmode = 'clip'\n", r"actuator\.mode = clip"),
        ("[actuator]\nv_max = 0\n", r"actuator\.v_max = 0\.0"),
        (
            "[scenario.camera]\npixel_noise = 1.0\n[camera]\npixel_noise = 2.0\n",
            r"camera is given twice",
        ),
        ("[scenario.camera]\npixel_nois = 1.0\n", r"\[scenario\].*camera\.pixel_nois"),
    ],
)
def test_config_errors_name_the_key(tmp_path, capsys, text, match):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text + REALISTIC)
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("evs: error:") and re.search(match, err), err
    assert not (tmp_path / "o").exists()


def test_config_tables_and_scenario_subtables_agree(tmp_path):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text("[camera]\npixel_noise = 2.0\nfov = 1.0\n[timing]\nlatency = 2\n" + REALISTIC)
    b.write_text(
        "[scenario.camera]\npixel_noise = 2.0\nfov = 1.0\n[scenario.timing]\nlatency = 2\n"
        + REALISTIC
    )
    sa, sb = sweep_config.load(a).scenario, sweep_config.load(b).scenario
    assert (
        sa
        == sb
        == evs.Scenario(camera=evs.Camera(pixel_noise=2.0, fov=1.0), timing=evs.Timing(latency=2))
    )
    (tmp_path / "c.toml").write_text("[sonar]\nmax_range = inf\n" + REALISTIC)
    assert sweep_config.load(tmp_path / "c.toml").scenario.sonar == evs.Sonar()
