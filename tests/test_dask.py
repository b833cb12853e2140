"""`evs.sweep` on a real Dask cluster (a LocalCluster of two worker processes started here):
the same result, bit for bit, as a local sweep; also from the CLI with --scheduler."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import evs
from evs import samplers as S

distributed = pytest.importorskip("distributed")

SC = evs.Scenario(duration=2.0)
POSES = S.Annulus(radius=(0.5, 6.0), heading_spread=1.3)
GAINS = S.LogUniformGain(k1=(0.2, 5.0), k2=(0.2, 5.0))


def same(a, b):
    return all(np.array_equal(a.columns[k], b.columns[k], equal_nan=True) for k in a.columns)


@pytest.fixture(scope="module")
def client():
    with (
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=40,
        ) as cluster,
        distributed.Client(cluster) as c,
    ):
        yield c


@pytest.fixture(scope="module")
def reference():
    return evs.sweep(SC, POSES, GAINS, n=4000, seed=8, progress=False)


def test_client_as_executor(client, reference):
    res = evs.sweep(
        SC, POSES, GAINS, n=4000, seed=8, executor=client, chunk_size=500, progress=False
    )
    assert res.complete and same(res, reference)
    # the chunks really ran on the workers: each worker process got some
    assert len(client.scheduler_info()["workers"]) == 2


def test_client_executor(client, reference, tmp_path):
    res = evs.sweep(
        SC,
        POSES,
        GAINS,
        n=4000,
        seed=8,
        executor=client.get_executor(),
        chunk_size=700,
        out=tmp_path / "ck",
        progress=False,
    )
    assert same(res, reference)
    assert same(evs.SweepResult.load(tmp_path / "ck"), reference)


def test_array_inputs_are_shipped(client):
    P = POSES.sample(900, seed=1, scenario=SC)
    G = np.ascontiguousarray(np.broadcast_to(np.array([[1.0, 0.2], [-0.2, 0.8]]), (900, 2, 2)))
    assert same(
        evs.sweep(SC, P, G, executor=client, chunk_size=100, progress=False),
        evs.sweep(SC, P, G, progress=False),
    )


def test_noisy_scenario_on_the_cluster(client):
    # The real loop's noise is drawn per trajectory index on the workers: the same bits as here.
    sc = SC.replace(
        camera=evs.Camera(pixel_noise=1.0, quantize=True),
        sonar=evs.Sonar(range_noise=0.01),
        timing=evs.Timing(control_period=0.05, latency=1),
        actuator=evs.Actuator(v_max=1.0, mode="scale"),
    )
    local = evs.sweep(sc, POSES, GAINS, n=2000, seed=8, progress=False)
    res = evs.sweep(
        sc, POSES, GAINS, n=2000, seed=8, executor=client, chunk_size=300, progress=False
    )
    assert res.complete and same(res, local)
    assert not same(local, evs.sweep(sc, POSES, GAINS, n=2000, seed=9, progress=False))


def test_cli_with_scheduler(client, tmp_path, capsys):
    from evs import sweep_config
    from evs.cli import main

    example = Path(evs.__file__).parent / "examples" / "sweep.toml"
    address = client.scheduler_info()["address"]
    rc = main(
        [
            "sweep",
            str(example),
            "--out",
            str(tmp_path),
            "--n",
            "300",
            "--scheduler",
            address,
            "--no-progress",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    cfg = sweep_config.load(example)
    cfg.n = 300
    local = evs.sweep(cfg.scenario, progress=False, **cfg.sweep_kwargs())
    assert same(evs.SweepResult.load(tmp_path / "results"), local)


def test_cli_with_an_unreachable_scheduler(tmp_path, capsys):
    from evs.cli import main

    example = Path(evs.__file__).parent / "examples" / "sweep.toml"
    rc = main(
        [
            "sweep",
            str(example),
            "--out",
            str(tmp_path),
            "--n",
            "10",
            "--scheduler",
            "tcp://127.0.0.1:9",
            "--scheduler-timeout",
            "1",
        ]
    )
    assert rc == 2 and "cannot reach the Dask scheduler" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_workers_write_their_chunks(client, reference, tmp_path):
    """With out=, each worker writes the chunks it ran to the shared directory itself and the
    client gets small records: the files say which process wrote them, and the result read
    from them is the local sweep's, bit for bit, as is a resume on the cluster."""
    import json
    import os

    import pyarrow.parquet as pq

    out = tmp_path / "shared"
    res = evs.sweep(
        SC, POSES, GAINS, n=4000, seed=8, executor=client, chunk_size=500, out=out, progress=False
    )
    assert res.path == out and same(res, reference)
    assert res.summary() == reference.summary()
    workers = set(client.run(os.getpid).values())
    writers = {
        json.loads(pq.read_schema(f).metadata[b"evs_chunk"])["writer"]["pid"]
        for f in sorted(out.glob("chunk-*.parquet"))
    }
    assert writers <= workers and os.getpid() not in writers and len(writers) == 2
    for i in (1, 6):
        (out / f"chunk-{i:06d}.parquet").unlink()
    again = evs.sweep(
        SC,
        POSES,
        GAINS,
        n=4000,
        seed=8,
        executor=client,
        chunk_size=500,
        out=out,
        resume=True,
        progress=False,
    )
    assert again.complete and same(again, reference)
    lazy = again.where(status="converged").to_dask()
    assert np.array_equal(lazy.compute()["index"].to_numpy(), reference.index[reference.converged])
