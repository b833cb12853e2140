"""Checkpoints of `evs.sweep(out=DIR)`: resume after kill -9 and after Ctrl-C to the result of an
uninterrupted run, bit for bit; corrupt or foreign directories refused without touching them."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import evs
from evs import samplers as S

SC = evs.Scenario(duration=2.0)
POSES = S.Annulus(radius=(0.5, 6.0), heading_spread=1.3)
GAINS = S.LogUniformGain(k1=(0.2, 5.0), k2=(0.2, 5.0))

# A sweep long enough to be interrupted: 200 chunks of 1000 trajectories of 1000 steps.
LONG = dict(duration=10.0, n=200_000, chunk_size=1000, seed=3)
CHILD = """
import signal, sys, evs
# even if the test runner was started with SIGINT ignored
signal.signal(signal.SIGINT, signal.default_int_handler)
from evs import samplers as S
sc = evs.Scenario(duration={duration})
res = evs.sweep(sc, S.Annulus(radius=(0.5, 6.0), heading_spread=1.3),
                S.LogUniformGain(k1=(0.2, 5.0), k2=(0.2, 5.0)), n={n}, chunk_size={chunk_size},
                seed={seed}, out=sys.argv[1], progress=False, workers=1)
print("RESULT", len(res), res.complete, flush=True)
"""


def same(a: evs.SweepResult, b: evs.SweepResult) -> bool:
    return set(a.columns) == set(b.columns) and all(
        np.array_equal(a.columns[k], b.columns[k], equal_nan=True) for k in a.columns
    )


def chunks(d: Path) -> list[Path]:
    return sorted(d.glob("chunk-*.parquet"))


def snapshot(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


def start_child(out: Path, **kw) -> subprocess.Popen:
    code = CHILD.format(**{**LONG, **kw})
    return subprocess.Popen(
        [sys.executable, "-c", code, str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for_chunks(p: subprocess.Popen, out: Path, k: int = 1, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while len(chunks(out)) < k:
        assert p.poll() is None, p.communicate()
        assert time.monotonic() - t0 < timeout, "no chunk written"
        time.sleep(0.01)


def long_sweep(**kw):
    cfg = {**LONG, **kw}
    return evs.sweep(
        evs.Scenario(duration=cfg.pop("duration")), POSES, GAINS, progress=False, **cfg
    )


def test_resume_after_kill_9(tmp_path):
    out = tmp_path / "ck"
    p = start_child(out, n=12_000)
    wait_for_chunks(p, out, 2)
    os.kill(p.pid, signal.SIGKILL)
    p.wait(10)
    kept = chunks(out)
    assert 2 <= len(kept) < 12, "the sweep should have been killed part-way"
    before = {f.name: f.read_bytes() for f in kept}
    resumed = long_sweep(n=12_000, out=out, resume=True)
    assert resumed.complete and len(chunks(out)) == 12
    assert all(
        f.read_bytes() == before[f.name] for f in kept
    )  # finished chunks were kept, not redone
    assert not list(out.glob(".*tmp*"))
    assert same(resumed, long_sweep(n=12_000))
    assert same(evs.SweepResult.load(out), resumed)


def test_ctrl_c_stops_promptly_and_keeps_the_finished_chunks(tmp_path):
    out = tmp_path / "ck"
    p = start_child(out)
    wait_for_chunks(p, out, 1)
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=30)
    elapsed = time.monotonic() - t0
    assert elapsed < 3.0, f"took {elapsed:.2f} s to stop"
    assert p.returncode == 0, stderr
    _, n_rows, complete = stdout.split()
    kept = chunks(out)
    assert complete == "False" and int(n_rows) == 1000 * len(kept) and 0 < len(kept) < 200
    assert "interrupted" in stderr and "resume=True" in stderr
    partial = evs.SweepResult.load(out)
    assert not partial.complete and partial.n_total == 200_000
    head = long_sweep(n=len(partial), chunk_size=4096)  # the same trajectories, chunked differently
    assert same(partial, head)


def test_resume_in_process_after_interrupt(tmp_path):
    out = tmp_path / "ck"
    first = evs.sweep(SC, POSES, GAINS, n=5000, chunk_size=1000, seed=1, out=out, progress=False)
    assert first.complete
    # lose three chunks, as if the run had been stopped after two
    for f in chunks(out)[2:]:
        f.unlink()
    again = evs.sweep(
        SC, POSES, GAINS, n=5000, seed=1, out=out, resume=True, progress=False
    )  # chunk_size from the manifest
    assert same(again, first)
    assert same(evs.sweep(SC, POSES, GAINS, n=5000, seed=1, progress=False), first)


def test_resume_a_complete_or_empty_directory(tmp_path):
    out = tmp_path / "ck"
    a = evs.sweep(
        SC, POSES, GAINS, n=2000, chunk_size=500, out=out, resume=True, progress=False
    )  # nothing there yet
    snap = snapshot(out)
    b = evs.sweep(SC, POSES, GAINS, n=2000, chunk_size=500, out=out, resume=True, progress=False)
    assert same(a, b) and snapshot(out) == snap
    empty = tmp_path / "empty"
    empty.mkdir()
    assert same(evs.sweep(SC, POSES, GAINS, n=2000, out=empty, progress=False), a)


def test_existing_data_without_resume_is_refused(tmp_path):
    out = tmp_path / "ck"
    evs.sweep(SC, POSES, GAINS, n=1500, chunk_size=500, out=out, progress=False)
    snap = snapshot(out)
    with pytest.raises(evs.CheckpointError, match=r"already holds a sweep checkpoint.*resume=True"):
        evs.sweep(SC, POSES, GAINS, n=1500, chunk_size=500, out=out, progress=False)
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(evs.CheckpointError, match="already holds 1 file"):
        evs.sweep(SC, POSES, GAINS, n=1500, out=other, progress=False)
    with pytest.raises(evs.CheckpointError, match="not an evs checkpoint directory"):
        evs.sweep(SC, POSES, GAINS, n=1500, out=other, resume=True, progress=False)
    assert snapshot(out) == snap and (other / "notes.txt").read_text() == "mine"
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(evs.CheckpointError, match="not a directory"):
        evs.sweep(SC, POSES, GAINS, n=10, out=f, progress=False)


@pytest.mark.parametrize(
    "change, field",
    [
        (dict(seed=2), "seed"),
        (dict(n=1600), "n"),
        (dict(chunk_size=250), "chunk_size"),
        (dict(scenario=SC.replace(duration=3.0)), "scenario"),
        (dict(gains=S.UniformGain(k1=(0.2, 5.0))), "gains"),
        (dict(initial_poses=np.zeros((1500, 3))), "initial_poses"),
    ],
)
def test_a_checkpoint_of_another_sweep_is_refused(tmp_path, change, field):
    out = tmp_path / "ck"
    base = dict(scenario=SC, initial_poses=POSES, gains=GAINS, n=1500, chunk_size=500, seed=1)
    evs.sweep(out=out, progress=False, **base)
    for f in chunks(out)[1:]:
        f.unlink()
    snap = snapshot(out)
    args = {**base, **change}
    if isinstance(args["initial_poses"], np.ndarray):
        args.pop("n")
    with pytest.raises(
        evs.CheckpointError, match=f"belongs to another sweep \\(differs in: {field}"
    ):
        evs.sweep(out=out, resume=True, progress=False, **args)
    assert snapshot(out) == snap


def test_a_truncated_chunk_is_refused_on_load_and_set_aside_and_recomputed_on_resume(tmp_path):
    out = tmp_path / "ck"
    ref = evs.sweep(SC, POSES, GAINS, n=1500, chunk_size=500, out=out, progress=False)
    c1 = out / "chunk-000001.parquet"
    damaged = c1.read_bytes()[:-100]
    c1.write_bytes(damaged)  # truncated
    (out / "chunk-000002.parquet").unlink()
    snap = snapshot(out)
    with pytest.raises(evs.CheckpointError, match=r"cannot read .*chunk-000001\.parquet"):
        evs.SweepResult.load(out)
    assert snapshot(out) == snap
    with pytest.warns(RuntimeWarning, match="kept as _chunk-000001.parquet.corrupt"):
        res = evs.sweep(
            SC, POSES, GAINS, n=1500, chunk_size=500, out=out, resume=True, progress=False
        )
    assert same(res, ref) and same(evs.SweepResult.load(out), ref)
    assert (out / "_chunk-000001.parquet.corrupt").read_bytes() == damaged  # kept, not deleted


def test_a_corrupt_manifest_is_refused_and_kept(tmp_path):
    out = tmp_path / "ck"
    evs.sweep(SC, POSES, GAINS, n=1500, chunk_size=500, out=out, progress=False)
    manifest = out / "_manifest.json"
    manifest.write_text("{ not json")
    with pytest.raises(evs.CheckpointError, match="corrupt checkpoint manifest"):
        evs.sweep(SC, POSES, GAINS, n=1500, chunk_size=500, out=out, resume=True, progress=False)
    assert manifest.read_text() == "{ not json"


def test_tampered_manifest_and_foreign_chunks_are_refused(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    evs.sweep(SC, POSES, GAINS, n=1000, chunk_size=500, seed=1, out=a, progress=False)
    evs.sweep(SC, POSES, GAINS, n=1000, chunk_size=500, seed=2, out=b, progress=False)
    (a / "chunk-000001.parquet").unlink()
    shutil.copy(b / "chunk-000001.parquet", a / "chunk-000001.parquet")
    with pytest.raises(
        evs.CheckpointError, match=r"chunk-000001\.parquet belongs to another sweep"
    ):
        evs.sweep(
            SC, POSES, GAINS, n=1000, chunk_size=500, seed=1, out=a, resume=True, progress=False
        )
    m = json.loads((b / "_manifest.json").read_text())
    m["sweep"]["seed"] = 1  # edited by hand without the key
    (b / "_manifest.json").write_text(json.dumps(m))
    with pytest.raises(evs.CheckpointError, match="key does not match"):
        evs.sweep(
            SC, POSES, GAINS, n=1000, chunk_size=500, seed=1, out=b, resume=True, progress=False
        )


def test_leftover_temporary_files_are_cleaned_on_resume(tmp_path):
    out = tmp_path / "ck"
    ref = evs.sweep(SC, POSES, GAINS, n=1000, chunk_size=500, out=out, progress=False)
    (out / "chunk-000001.parquet").unlink()
    (out / f".chunk-000001.parquet.tmp-{os.getpid()}-0123abcd").write_bytes(b"half a file")
    res = evs.sweep(SC, POSES, GAINS, n=1000, chunk_size=500, out=out, resume=True, progress=False)
    assert same(res, ref) and not list(out.glob(".*"))


def test_array_inputs_checkpoint_and_resume(tmp_path):
    P = POSES.sample(1200, seed=0, scenario=SC)
    G = np.ascontiguousarray(np.broadcast_to(np.array([[1.0, 0.1], [-0.1, 0.5]]), (1200, 2, 2)))
    out = tmp_path / "ck"
    ref = evs.sweep(SC, P, G, chunk_size=400, out=out, progress=False)
    (out / "chunk-000000.parquet").unlink()
    assert same(evs.sweep(SC, P, G, chunk_size=400, out=out, resume=True, progress=False), ref)
    P2 = P.copy()
    P2[5, 0] += 1e-12  # a different array, even by one ulp-ish, is another sweep
    with pytest.raises(evs.CheckpointError, match="initial_poses"):
        evs.sweep(SC, P2, G, chunk_size=400, out=out, resume=True, progress=False)


def _array_fingerprint(a: np.ndarray) -> dict:
    h = hashlib.sha256()
    h.update(str(a.shape).encode())
    h.update(a.tobytes())
    return {"array": h.hexdigest(), "shape": list(a.shape)}


def test_a_checkpoint_written_by_hand_in_the_manifest_format_resumes(tmp_path):
    """The manifest of a sweep of arrays, built here field by field as evs writes it (version
    2; an array's fingerprint is the SHA-256 of its shape's repr and its bytes, a sampler's its
    own dict), with one finished chunk: `evs.sweep(resume=True)` continues it to the result of
    an uninterrupted run. A change of the description or of a fingerprint would leave every
    checkpoint on disk unresumable: this test says so."""
    from evs.checkpoint import Checkpoint, sweep_key

    P = POSES.sample(1200, seed=0, scenario=SC)
    G = np.array([np.diag(k) for k in GAINS.sample(1200, seed=0)])  # (N, 2, 2)
    ref = evs.sweep(SC, P, G, chunk_size=400, progress=False)
    description = {
        "scenario": SC.to_dict(),
        "initial_poses": _array_fingerprint(P),
        "gains": _array_fingerprint(G),
        "seed": 0,
        "n": 1200,
        "chunk_size": 400,
        "gain_shape": [2, 2],
        "sampler_block": 65536,
    }
    key = hashlib.sha256(json.dumps(description, sort_keys=True).encode()).hexdigest()
    assert sweep_key(description) == key
    manifest = {
        "format": "evs.sweep-checkpoint",
        "version": 2,
        "evs_version": evs.__version__,
        "key": key,
        "sweep": description,
    }
    out = tmp_path / "ck"
    out.mkdir()
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True))
    piece = {k: v[400:800] for k, v in dict(ref.columns).items()}
    Checkpoint(out, manifest).sink().write(
        1, evs.SweepResult(SC, piece, seed=0, complete=False, n_total=1200, inputs=ref.inputs)
    )
    assert ref.inputs == {k: description[k] for k in ("initial_poses", "gains")}
    res = evs.sweep(SC, P, G, out=out, resume=True, progress=False)  # chunk_size: the manifest's
    assert same(res, ref) and res.inputs == ref.inputs
    assert same(evs.SweepResult.load(out), ref)
    assert json.loads((out / "manifest.json").read_text()) == manifest  # read, not rewritten
    fresh = tmp_path / "fresh"
    evs.sweep(SC, P, G, chunk_size=400, out=fresh, progress=False)
    written = json.loads((fresh / "_manifest.json").read_text())
    assert (written["key"], written["sweep"]) == (key, description)  # what evs writes today
