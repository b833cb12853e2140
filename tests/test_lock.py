"""The lock on a checkpoint directory: a second sweep into a directory in use is refused with
one clear `CheckpointError` naming the process that holds it, whatever the timing; the lock of
a sweep killed with kill -9 is gone with it, so a resume just works."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import evs
from test_checkpoint import long_sweep, same, start_child, wait_for_chunks

SECOND = textwrap.dedent(
    """
    import sys, evs
    from evs import samplers as S
    try:
        evs.sweep(evs.Scenario(duration=10.0), S.Annulus(radius=(0.5, 6.0), heading_spread=1.3),
                  S.LogUniformGain(k1=(0.2, 5.0), k2=(0.2, 5.0)), n=200_000, chunk_size=1000,
                  seed=3, out=sys.argv[1], resume=True, progress=False, workers=1)
    except evs.CheckpointError as exc:
        print("REFUSED", exc)
    else:
        print("RAN")
    """
)

CONFIG = """
[scenario]
duration = 10.0
[initial_poses]
sampler = "annulus"
radius = [0.5, 6.0]
heading_spread = 1.3
[sweep]
n = 200000
chunk_size = 1000
workers = 1
seed = 3
"""


def test_a_second_process_is_refused_while_a_sweep_runs(tmp_path):
    out = tmp_path / "ck"
    first = start_child(out)  # 200 chunks: still running when the second one starts
    try:
        wait_for_chunks(first, out, 1)
        snap = {p.name: p.read_bytes() for p in out.glob("chunk-*.parquet")}
        second = subprocess.run(
            [sys.executable, "-c", SECOND, str(out)], capture_output=True, text=True, timeout=120
        )
        assert second.returncode == 0, second.stderr
        msg = second.stdout
        assert msg.startswith("REFUSED"), msg
        assert "is in use by another sweep" in msg
        assert f"process {first.pid} on host {socket.gethostname()}" in msg
        assert first.poll() is None  # the first sweep goes on, its files untouched
        assert all((out / name).read_bytes() == b for name, b in snap.items())
    finally:
        first.kill()
        first.wait(10)


def test_the_lock_of_a_killed_sweep_is_stale_and_resume_takes_over(tmp_path):
    out = tmp_path / "ck"
    p = start_child(out, n=12_000)
    wait_for_chunks(p, out, 1)
    os.kill(p.pid, signal.SIGKILL)
    p.wait(10)
    lock = out / ".evs-lock"
    assert json.loads(lock.read_text())["pid"] == p.pid  # the file stays, the lock does not
    resumed = long_sweep(n=12_000, out=out, resume=True)
    assert resumed.complete and same(resumed, long_sweep(n=12_000))
    assert not lock.exists()  # released (and removed) when the sweep returned


def test_two_cli_sweeps_into_one_directory(tmp_path):
    cfg = tmp_path / "s.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "evs", "sweep", str(cfg), "--out", str(out), "--no-progress"]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_chunks(first, out / "results", 1)
        for extra in ([], ["--resume"]):
            second = subprocess.run(cmd + extra, capture_output=True, text=True, timeout=120)
            assert second.returncode == 2, second.stderr
            assert second.stderr.startswith("evs: error: "), second.stderr
            assert f"in use by another sweep: process {first.pid}" in second.stderr
            assert "Traceback" not in second.stderr
    finally:
        first.kill()
        first.wait(10)
    # The killed sweep's lock is stale: a resume takes over (stopped by SIGTERM after a chunk).
    kept = len(list((out / "results").glob("chunk-*.parquet")))
    resumed = subprocess.Popen(
        [*cmd, "--resume"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    wait_for_chunks(resumed, out / "results", kept + 1)
    resumed.send_signal(signal.SIGTERM)  # the CLI stops on it as on Ctrl-C
    _, stderr = resumed.communicate(timeout=60)
    assert resumed.returncode == 130, stderr
    assert "interrupted after" in stderr and "in use" not in stderr


def test_the_lock_is_released_when_a_sweep_fails_or_is_refused(tmp_path):
    out = tmp_path / "ck"
    ref = long_sweep(n=2000, duration=1.0, out=out)
    assert not (out / ".evs-lock").exists()
    with pytest.raises(evs.CheckpointError, match="already holds"):
        long_sweep(n=2000, duration=1.0, out=out)
    with pytest.raises(evs.CheckpointError, match="another sweep"):
        long_sweep(n=2000, duration=1.0, seed=4, out=out, resume=True)
    assert not (out / ".evs-lock").exists()
    assert same(long_sweep(n=2000, duration=1.0, out=out, resume=True), ref)


def test_the_lock_is_exclusive_within_a_process_too(tmp_path):
    from evs.checkpoint import DirectoryLock

    a = DirectoryLock(tmp_path)
    a.acquire()
    try:
        with pytest.raises(evs.CheckpointError, match=f"process {os.getpid()} on host"):
            DirectoryLock(tmp_path).acquire()
    finally:
        a.release()
    b = DirectoryLock(tmp_path)
    b.acquire()  # free again
    b.release()
    assert not Path(tmp_path / ".evs-lock").exists()
