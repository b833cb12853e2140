"""Sweeps written to disk (`out=`): the sweep directory is the result, a partitioned Parquet
dataset; the result reads its columns on demand, its selections read only what they need, its
summary and plots come chunk by chunk, and every number equals the same sweep in memory."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

import evs
from evs import samplers
from evs.checkpoint import LEGACY_MANIFEST, MANIFEST

N, CHUNK = 3000, 700


def sweep(out: Path | None = None, **kw: object) -> evs.SweepResult:
    args: dict[str, object] = dict(
        initial_poses=samplers.Annulus(radius=(1.0, 9.0), heading_spread=2.0),
        gains=samplers.LogUniformGain(k1=(0.2, 3.0), k2=(0.2, 3.0)),
        n=N,
        seed=7,
        chunk_size=CHUNK,
        progress=False,
        out=out,
    )
    args.update(kw)
    return evs.sweep(evs.Scenario.paper().replace(duration=12.0), **args)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[evs.SweepResult, evs.SweepResult]:
    out = tmp_path_factory.mktemp("ds") / "sweep"
    return sweep(), sweep(out)


def test_the_directory_is_the_result(pair: tuple[evs.SweepResult, evs.SweepResult]) -> None:
    mem, disk = pair
    assert disk.path is not None and mem.path is None
    files = sorted(p.name for p in disk.path.iterdir())
    assert files == [MANIFEST] + [f"chunk-{i:06d}.parquet" for i in range(-(-N // CHUNK))]
    # Read back column by column, every number is the in-memory sweep's, bit for bit.
    assert len(disk) == len(mem) == N
    for name in mem.columns:
        assert np.array_equal(disk.columns[name], mem.columns[name], equal_nan=True), name
    assert disk.summary() == mem.summary()
    # Any Parquet reader reads the directory as one table (the manifest is hidden by its _).
    table = pq.read_table(disk.path)
    assert table.num_rows == N
    assert np.array_equal(table.column("index").to_numpy(), np.arange(N))
    assert table.column_names == mem.to_arrow().column_names


def test_load_is_lazy_and_equal(pair: tuple[evs.SweepResult, evs.SweepResult]) -> None:
    mem, disk = pair
    assert disk.path is not None
    again = evs.SweepResult.load(disk.path)
    assert again.path == disk.path and not dict.keys(again.columns)  # nothing read yet
    assert again.summary() == mem.summary()
    assert np.array_equal(again.final_pose, mem.final_pose)
    assert list(dict.keys(again.columns)) == ["final_pose"]  # just what was asked for
    quick = evs.SweepResult.load(disk.path, verify=False)
    assert quick.summary() == mem.summary()


def test_where_select_rows(pair: tuple[evs.SweepResult, evs.SweepResult]) -> None:
    mem, disk = pair
    for res in (mem, disk):
        for status in ("converged", "target_lost", "not_converged"):
            sel = res.where(status=status)
            keep = mem.status == status
            assert len(sel) == int(keep.sum())
            assert np.array_equal(sel.index, mem.index[keep])
            assert np.array_equal(sel.final_error, mem.final_error[keep], equal_nan=True)
            assert sel.summary()["status_counts"][status] == int(keep.sum())
        two = res.where(status=["target_lost", "collision"], converged=False)
        keep = np.isin(mem.status, ["target_lost", "collision"])
        assert np.array_equal(two.index, mem.index[keep])
        part = res.rows(650, 1450)  # across chunk boundaries
        assert len(part) == 800
        assert np.array_equal(part.gain, mem.gain[650:1450])
        assert np.array_equal(res[-10:].index, mem.index[-10:])
        sub = res.select("status", "final_error")
        assert sorted(sub.to_pandas().columns) == sorted(
            ["index", "status", "final_error_gamma", "final_error_delta"]
        )
        # A range of a filtered result is by position among the rows kept, and a filter of
        # a range keeps the rows of that range.
        conv = mem.index[mem.converged]
        assert np.array_equal(res.where(converged=True).rows(5, 25).index, conv[5:25])
        assert np.array_equal(
            res.rows(100, 2100).where(converged=True).index, conv[(conv >= 100) & (conv < 2100)]
        )


def test_tables(pair: tuple[evs.SweepResult, evs.SweepResult]) -> None:
    mem, disk = pair
    a, b = mem.to_arrow(), disk.to_arrow()
    assert a.column_names == b.column_names
    for name in a.column_names:
        if name == "status":
            assert a.column(name).to_pylist() == b.column(name).to_pylist()
        else:
            x, y = a.column(name).to_numpy(), b.column(name).to_numpy()
            assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=x.dtype.kind == "f")
    pdm, pdd = mem.to_pandas(), disk.to_pandas()
    assert list(pdd["status"].cat.categories) == list(evs.STATUSES)
    assert pdm.equals(pdd)
    saved = disk.save(disk.path.parent / "copy.parquet")  # type: ignore[union-attr]
    back = evs.SweepResult.load(saved)
    assert back.path is None and np.array_equal(back.final_pose, mem.final_pose)


def test_to_dask(pair: tuple[evs.SweepResult, evs.SweepResult]) -> None:
    pytest.importorskip("dask.dataframe")
    mem, disk = pair
    ddf = disk.where(status="converged").select("convergence_time").to_dask()
    assert ddf.npartitions == -(-N // CHUNK)
    got = ddf.compute()
    assert np.array_equal(got["convergence_time"].to_numpy(), mem.convergence_time[mem.converged])
    assert np.array_equal(mem.to_dask().compute()["index"].to_numpy(), mem.index)


def test_bad_selections_are_named(pair: tuple[evs.SweepResult, evs.SweepResult]) -> None:
    for res in pair:
        with pytest.raises(evs.InvalidParameterError, match="unknown column 'colour'"):
            res.where(colour="red")
        with pytest.raises(evs.InvalidParameterError, match="final_pose_x"):
            res.where(final_pose=1.0)
        with pytest.raises(evs.InvalidParameterError, match="invalid status 'crashed'"):
            res.where(status="crashed")
        with pytest.raises(evs.InvalidParameterError, match=r"row range \[2990, 3010\)"):
            res.rows(2990, 3010)
        with pytest.raises(evs.InvalidParameterError, match=r"row range \[-1, 5\)"):
            res.rows(-1, 5)
        with pytest.raises(evs.InvalidParameterError, match="unknown column 'speed'"):
            res.select("speed")


def test_plots_stream(pair: tuple[evs.SweepResult, evs.SweepResult]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mem, disk = pair
    for draw in ("plot_basin", "plot_convergence_time_histogram", "plot_success_vs_gain"):
        figs = []
        for res in (mem, disk):
            fig, ax = plt.subplots()
            getattr(res, draw)(ax)
            figs.append(
                [
                    (type(c).__name__, np.asarray(getattr(c, "get_offsets", lambda: [])()).tolist())
                    for c in ax.get_children()
                ]
            )
            plt.close(fig)
        assert figs[0] == figs[1], draw
    # The histogram is numpy's of the converged times.
    fig, ax = plt.subplots()
    mem.plot_convergence_time_histogram(ax, bins=20)
    counts, edges = np.histogram(mem.convergence_time[mem.converged], bins=20)
    (stairs,) = [c for c in ax.get_children() if type(c).__name__ == "StepPatch"]
    assert np.array_equal(stairs.get_data().values, counts)
    assert np.array_equal(stairs.get_data().edges, edges)
    plt.close(fig)


def test_earlier_directories_load(tmp_path: Path) -> None:
    """A directory of format version 2 (manifest.json beside the chunks) loads and resumes."""
    out = tmp_path / "old"
    full = sweep(out)
    m = json.loads((out / MANIFEST).read_text())
    m["version"] = 2
    (out / LEGACY_MANIFEST).write_text(json.dumps(m))
    (out / MANIFEST).unlink()
    old = evs.SweepResult.load(out)
    assert old.summary() == full.summary()
    (out / "chunk-000002.parquet").unlink()
    resumed = sweep(out, resume=True)
    assert resumed.complete and np.array_equal(resumed.final_pose, full.final_pose)
    assert (out / "chunk-000002.parquet").exists() and not (out / MANIFEST).exists()
    # A version-2 manifest under the version-3 name is a corrupt directory, said so.
    shutil.move(out / LEGACY_MANIFEST, out / MANIFEST)
    with pytest.raises(evs.CheckpointError, match="not an evs checkpoint manifest"):
        evs.SweepResult.load(out)


def test_out_must_be_a_path(tmp_path: Path) -> None:
    with pytest.raises(evs.InvalidParameterError, match=r"invalid out = 's3://bucket/x'"):
        sweep("s3://bucket/x")  # type: ignore[arg-type]
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(evs.CheckpointIOError, match="file"):
        sweep(blocker / "sub")


def test_an_invisible_out_is_named(tmp_path: Path) -> None:
    """A worker that does not see the sweep's manifest at out (not a shared file system)
    refuses the chunk, naming out and its host, and writes nothing."""
    from evs._sweep import ChunkTask, run_chunk
    from evs.checkpoint import ChunkSink

    sc = evs.Scenario.paper()
    sink = ChunkSink(str(tmp_path / "elsewhere"), "0" * 64, 10, 10)
    task = ChunkTask(sc, None, None, 0, 0, 10, 1, chunk=0, sink=sink, n_total=10)
    with pytest.raises(evs.CheckpointError, match="is not shared with the worker on host"):
        run_chunk(task)
    assert not (tmp_path / "elsewhere").exists()


def test_memory_refusal_points_to_out() -> None:
    with pytest.raises(evs.InvalidParameterError, match="pass out=DIR"):
        evs.sweep(evs.Scenario.paper(), n=10**13, initial_poses=samplers.Annulus(), progress=False)


def test_empty_selections_and_selected_columns(
    pair: tuple[evs.SweepResult, evs.SweepResult],
) -> None:
    mem, disk = pair
    for res in pair:
        none = res.where(status="numerical_failure")
        assert len(none) == 0 and len(none.to_pandas()) == 0 and none.to_arrow().num_rows == 0
        assert none.summary()["n"] == 0
        # A selection of columns keeps its summary and plots (they read the other columns).
        sub = res.select("final_pose")
        assert sub.summary() == mem.summary()
        assert np.array_equal(sub.where(status="converged").index, mem.index[mem.converged])
        # The scatter of a selection samples the selection, not the sweep.
        assert len(res.rows(0, 1000)._sample(1000)["status_code"]) == 1000
        with pytest.raises(evs.InvalidParameterError, match="invalid status_code 9"):
            res.where(status_code=9)
        with pytest.raises(evs.InvalidParameterError, match="invalid"):
            len(res.where(converged="yes"))
    assert disk.summary()["times_exact"]


def test_resume_is_not_held_to_memory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A sweep on disk, started or resumed, needs no memory for its rows."""
    import evs._sweep

    out = tmp_path / "big"
    sweep(out)
    (out / "chunk-000001.parquet").unlink()
    monkeypatch.setattr(evs._sweep, "memory_bytes", lambda: 100_000)  # 0.1 MB "of memory"
    with pytest.raises(evs.InvalidParameterError, match="pass out=DIR"):
        sweep()
    assert sweep(out, resume=True).complete


def test_a_chunk_written_twice_is_kept_once(tmp_path: Path) -> None:
    """A worker of a stopped sweep may finish a chunk after the sweep was resumed: the second
    writer keeps the valid file there; a file of another sweep is refused, and a chunk the
    client cannot see (out not shared) is named."""
    from evs.checkpoint import Checkpoint, read_manifest

    out = tmp_path / "ck"
    res = sweep(out)
    ck = Checkpoint(out, read_manifest(out))
    sink = ck.sink()
    f = out / "chunk-000001.parquet"
    before = f.read_bytes()
    rows = res.rows(CHUNK, 2 * CHUNK)
    piece = evs.SweepResult(
        res.scenario, dict(rows.columns.items()), seed=7, complete=False, n_total=N
    )
    from evs._files import stored_checksum

    assert sink.write(1, piece) == stored_checksum(f) and f.read_bytes() == before
    other = tmp_path / "other"
    sweep(other, seed=8)
    shutil.copy(other / "chunk-000002.parquet", out / "chunk-000002.parquet")
    with pytest.raises(evs.CheckpointError, match="refusing to overwrite"):
        sink.write(2, piece)  # chunk 2's file is another sweep's
    ck.confirm(1, stored_checksum(f), "here")
    with pytest.raises(evs.CheckpointError, match="not shared with the worker on host 'node7'"):
        ck.confirm(1, "0" * 64, "node7")


def test_a_damaged_chunk_read_unverified_is_named(tmp_path: Path) -> None:
    out = tmp_path / "ck"
    sweep(out)
    f = out / "chunk-000002.parquet"
    f.write_bytes(f.read_bytes()[:-50])
    res = evs.SweepResult.load(out, verify=False)
    with pytest.raises(evs.CheckpointError, match=r"cannot read .*chunk-000002\.parquet"):
        _ = res.final_pose


def test_file_urls(tmp_path: Path) -> None:
    res = sweep(f"file://localhost{tmp_path}/u", n=CHUNK)  # type: ignore[arg-type]
    assert res.path == tmp_path / "u"
    with pytest.raises(evs.InvalidParameterError, match="other hosts"):
        sweep(f"file://node7{tmp_path}/v", n=CHUNK)  # type: ignore[arg-type]
