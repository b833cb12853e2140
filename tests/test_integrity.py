"""Integrity of what a sweep writes: every checkpoint chunk and every saved result carries a
SHA-256 of its own bytes; a flipped bit anywhere is a `CheckpointError` naming the file on
load, and a resumed sweep sets the damaged chunk aside and recomputes it to the bits of an
uninterrupted run. Files of earlier versions (no checksum) still load, with a warning."""

from __future__ import annotations

import json
import random
import warnings
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import evs
from evs import samplers as S

SC = evs.Scenario(duration=2.0)
POSES = S.Annulus(radius=(0.5, 6.0), heading_spread=1.3)
GAINS = S.LogUniformGain(k1=(0.2, 5.0), k2=(0.2, 5.0))
KW = dict(n=600, chunk_size=300, seed=5, progress=False)


def same(a: evs.SweepResult, b: evs.SweepResult) -> bool:
    return set(a.columns) == set(b.columns) and all(
        np.array_equal(a.columns[k], b.columns[k], equal_nan=True) for k in a.columns
    )


def flip(data: bytes, bit: int) -> bytes:
    b = bytearray(data)
    b[bit // 8] ^= 1 << (bit % 8)
    return bytes(b)


def footer_start(data: bytes) -> int:
    return len(data) - 8 - int.from_bytes(data[-8:-4], "little")


def positions(data: bytes, k: int, seed: int) -> list[int]:
    """``k`` bit positions: random over the file, and as many again in the footer (the
    metadata, the checksum entry) and its last 8 bytes."""
    rng = random.Random(seed)
    n = len(data) * 8
    f = footer_start(data) * 8
    picks = [rng.randrange(n) for _ in range(k)] + [rng.randrange(f, n) for _ in range(k)]
    return picks + list(range(n - 64, n))  # footer length and magic, bit by bit


@pytest.fixture(scope="module")
def reference():
    return evs.sweep(SC, POSES, GAINS, **KW)


def test_every_flipped_bit_of_a_chunk_is_detected_on_load(tmp_path, reference):
    out = tmp_path / "ck"
    evs.sweep(SC, POSES, GAINS, out=out, **KW)
    c = out / "chunk-000001.parquet"
    data = c.read_bytes()
    assert same(evs.SweepResult.load(out), reference)
    missed = []
    for bit in positions(data, 200, seed=0):
        c.write_bytes(flip(data, bit))
        try:
            evs.SweepResult.load(out)
        except evs.CheckpointError as exc:
            assert "chunk-000001.parquet" in str(exc), exc
        else:
            missed.append(bit)
    assert not missed, f"{len(missed)} flipped bits loaded silently: {missed[:10]}"
    c.write_bytes(data)
    assert same(evs.SweepResult.load(out), reference)


@pytest.mark.parametrize("where", ["data", "footer", "checksum", "magic"])
def test_resume_sets_a_damaged_chunk_aside_and_recomputes_it(tmp_path, reference, where):
    out = tmp_path / "ck"
    evs.sweep(SC, POSES, GAINS, out=out, **KW)
    c = out / "chunk-000000.parquet"
    data = c.read_bytes()
    k = data.rfind(b"evs-sha256:") + len(b"evs-sha256:")
    byte = {
        "data": 100,
        "footer": footer_start(data) + 10,
        "checksum": k + 7,
        "magic": len(data) - 2,
    }[where]
    bad = flip(data, 8 * byte + 3)
    c.write_bytes(bad)
    with pytest.raises(evs.CheckpointError, match=r"chunk-000000\.parquet.*resume"):
        evs.SweepResult.load(out)
    with pytest.warns(RuntimeWarning, match="_chunk-000000.parquet.corrupt"):
        res = evs.sweep(SC, POSES, GAINS, out=out, resume=True, **KW)
    assert same(res, reference)
    assert c.read_bytes() == data  # recomputed to the same bytes
    assert (out / "_chunk-000000.parquet.corrupt").read_bytes() == bad  # kept, never deleted
    assert same(evs.SweepResult.load(out), reference)


def test_a_second_damaged_copy_is_kept_under_another_name(tmp_path, reference):
    out = tmp_path / "ck"
    evs.sweep(SC, POSES, GAINS, out=out, **KW)
    c = out / "chunk-000001.parquet"
    data = c.read_bytes()
    for k in (1, 2):
        c.write_bytes(flip(data, 8 * 200 + k))
        with pytest.warns(RuntimeWarning, match="damaged"):
            assert same(evs.sweep(SC, POSES, GAINS, out=out, resume=True, **KW), reference)
    assert (out / "_chunk-000001.parquet.corrupt").read_bytes() == flip(data, 8 * 200 + 1)
    assert (out / "_chunk-000001.parquet.corrupt-2").read_bytes() == flip(data, 8 * 200 + 2)


def test_every_flipped_bit_of_a_saved_result_is_detected(tmp_path, reference):
    f = reference.save(tmp_path / "results.parquet")
    data = f.read_bytes()
    missed = []
    for bit in positions(data, 100, seed=1):
        f.write_bytes(flip(data, bit))
        try:
            evs.SweepResult.load(f)
        except evs.CheckpointError as exc:
            assert "results.parquet" in str(exc), exc
        else:
            missed.append(bit)
    assert not missed, f"{len(missed)} flipped bits loaded silently: {missed[:10]}"
    f.write_bytes(data)
    assert same(evs.SweepResult.load(f), reference)


def _without_checksum(table: pa.Table) -> pa.Table:
    """The table as an earlier evs wrote it: no checksum promised in its metadata."""
    meta = dict(table.schema.metadata)
    evs_meta = json.loads(meta[b"evs"])
    del evs_meta["checksum"]
    meta[b"evs"] = json.dumps(evs_meta).encode()
    return table.replace_schema_metadata(meta)


def test_files_of_an_earlier_version_load_with_a_warning(tmp_path, reference):
    f = tmp_path / "old.parquet"
    pq.write_table(_without_checksum(reference.to_arrow()), f)
    with pytest.warns(RuntimeWarning, match="old.parquet has no checksum"):
        assert same(evs.SweepResult.load(f), reference)
    # A file of this version that lost its checksum entry is damaged, not old.
    g = tmp_path / "stripped.parquet"
    pq.write_table(reference.to_arrow(), g)
    with pytest.raises(evs.CheckpointError, match=r"stripped\.parquet is damaged"):
        evs.SweepResult.load(g)


def test_checkpoints_of_an_earlier_version_load_and_resume_with_a_warning(tmp_path, reference):
    out = tmp_path / "ck"
    evs.sweep(SC, POSES, GAINS, out=out, **KW)
    for c in sorted(out.glob("chunk-*.parquet")):
        pq.write_table(_without_checksum(pq.read_table(c)), c)  # as version 1 wrote them
    m = json.loads((out / "_manifest.json").read_text())
    m["version"] = 1
    (out / "manifest.json").write_text(json.dumps(m))  # as version 1 named it
    (out / "_manifest.json").unlink()
    with pytest.warns(RuntimeWarning, match="without checksums"):
        assert same(evs.SweepResult.load(out), reference)
    (out / "chunk-000001.parquet").unlink()
    with pytest.warns(RuntimeWarning, match="without checksums"):
        assert same(evs.sweep(SC, POSES, GAINS, out=out, resume=True, **KW), reference)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # the chunk written now carries a checksum
        assert evs.result.verify_checksum(out / "chunk-000001.parquet")
    assert not evs.result.verify_checksum(out / "chunk-000000.parquet")


def test_the_checksum_is_the_sha256_of_the_file_with_its_digits_zeroed(tmp_path, reference):
    """An independent recomputation of the format docs/sweep.md describes."""
    import hashlib

    data = reference.save(tmp_path / "r.parquet").read_bytes()
    k = data.rfind(b"evs-sha256:") + len(b"evs-sha256:")
    assert k > footer_start(data)
    stored = data[k : k + 64].decode()
    zeroed = data[:k] + b"0" * 64 + data[k + 64 :]
    assert hashlib.sha256(zeroed).hexdigest() == stored
    kv = pq.ParquetFile(tmp_path / "r.parquet").metadata.metadata
    assert kv[b"evs_sha256"] == b"evs-sha256:" + stored.encode()


def test_a_foreign_chunk_with_a_valid_checksum_is_refused_not_recomputed(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    evs.sweep(SC, POSES, GAINS, out=a, **KW)
    evs.sweep(SC, POSES, GAINS, out=b, **{**KW, "seed": 6})
    Path(a / "chunk-000001.parquet").write_bytes((b / "chunk-000001.parquet").read_bytes())
    with pytest.raises(evs.CheckpointError, match="belongs to another sweep"):
        evs.sweep(SC, POSES, GAINS, out=a, resume=True, **KW)
    assert not list(a.glob("*.corrupt"))
