"""A checkpoint directory or result file that cannot be written (read-only or full file
system, a file where a directory should be) is a `CheckpointError` naming the path, with the
system's errno kept (it is an `OSError` too), and leaves no temporary file behind."""

from __future__ import annotations

import errno
import json
import shutil
import subprocess
import sys
import textwrap

import pytest

import evs
from evs import samplers as S

SC = evs.Scenario(duration=1.0)
POSES = S.Annulus(radius=(0.5, 6.0))

# Runs inside a private mount namespace, as root: `ro` is a read-only tmpfs, `full` a 48 KiB one
# (the manifest fits, a chunk does not). Root ignores permission bits, not these. The sweep's
# check of the free space up front is switched off in the child: this is the disk filling up
# once the sweep runs (another writer), which it must survive without a torn file.
CHILD = textwrap.dedent(
    """
    import json, os, sys, warnings
    import evs
    import evs._sweep
    from evs import samplers as S
    evs._sweep._free_bytes = lambda out: None
    root = sys.argv[1]
    sc = evs.Scenario(duration=1.0)
    poses = S.Annulus(radius=(0.5, 6.0))
    res = evs.sweep(sc, poses, n=1500, progress=False)
    report = {}

    def attempt(name, f, path):
        try:
            f()
        except evs.CheckpointError as exc:
            report[name] = dict(
                errno=exc.errno, oserror=isinstance(exc, OSError), msg=str(exc),
                names_path=path in str(exc),
            )
        except Exception as exc:
            report[name] = dict(other=f"{type(exc).__name__}: {exc}")
        else:
            report[name] = dict(other="no error")

    ro, full = os.path.join(root, "ro"), os.path.join(root, "full")
    attempt("sweep_ro", lambda: evs.sweep(sc, poses, n=1500, chunk_size=500,
            out=os.path.join(ro, "ck"), progress=False), os.path.join(ro, "ck"))
    attempt("save_ro", lambda: res.save(os.path.join(ro, "r.parquet")),
            os.path.join(ro, "r.parquet"))
    attempt("sweep_full", lambda: evs.sweep(sc, poses, n=1500, chunk_size=500,
            out=os.path.join(full, "ck"), progress=False), os.path.join(full, "ck"))
    report["full_ck_left"] = sorted(os.listdir(os.path.join(full, "ck")))
    attempt("save_full", lambda: res.save(os.path.join(full, "r.parquet")),
            os.path.join(full, "r.parquet"))
    report["full_left"] = sorted(os.listdir(full))
    print(json.dumps(report))
    """
)


def _namespaces_work() -> bool:
    if shutil.which("unshare") is None:
        return False
    try:
        r = subprocess.run(
            ["unshare", "-m", "sh", "-c", "mount -t tmpfs -o size=4k tmpfs /mnt"],
            capture_output=True,
            timeout=30,
        )
    except OSError:
        return False
    return r.returncode == 0


@pytest.mark.skipif(not _namespaces_work(), reason="needs root and unshare -m to mount a tmpfs")
def test_read_only_and_full_file_systems(tmp_path):
    (tmp_path / "ro").mkdir()
    (tmp_path / "full").mkdir()
    script = (
        f"mount -t tmpfs -o ro tmpfs {tmp_path}/ro && "
        f"mount -t tmpfs -o size=48k tmpfs {tmp_path}/full && "
        f'exec "{sys.executable}" -c "$0" {tmp_path}'
    )
    r = subprocess.run(
        ["unshare", "-m", "sh", "-c", script, CHILD], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    for case, code in [
        ("sweep_ro", errno.EROFS),
        ("save_ro", errno.EROFS),
        ("sweep_full", errno.ENOSPC),
        ("save_full", errno.ENOSPC),
    ]:
        got = rep[case]
        assert "other" not in got, (case, got)
        assert got["errno"] == code and got["oserror"] and got["names_path"], (case, got)
        assert f"[Errno {code}] " in got["msg"], got["msg"]
        assert got["msg"].startswith("cannot "), got["msg"]
    assert "Read-only file system" in rep["sweep_ro"]["msg"]
    assert "No space left on device" in rep["sweep_full"]["msg"]
    # The manifest fitted; the chunk that did not fit left nothing, nor did the lock.
    assert rep["full_ck_left"] == ["_manifest.json"]
    assert rep["full_left"] == ["ck"]


def test_a_file_where_a_directory_should_be(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(
        evs.CheckpointError, match=f"cannot create the checkpoint directory '{f}/ck'"
    ) as info:
        evs.sweep(SC, POSES, n=10, out=f / "ck", progress=False)
    assert info.value.errno == errno.ENOTDIR and isinstance(info.value, OSError)
    res = evs.sweep(SC, POSES, n=10, progress=False)
    with pytest.raises(evs.CheckpointError, match="cannot write") as info:
        res.save(f / "r.parquet")
    assert info.value.errno == errno.ENOTDIR
    assert f.read_text() == "x"


def test_the_error_pickles_with_its_errno():
    import pickle

    from evs import CheckpointIOError

    e = CheckpointIOError("cannot write 'x': [Errno 28] No space left", 28, "No space left", "x")
    back = pickle.loads(pickle.dumps(e))
    assert type(back) is CheckpointIOError and str(back) == str(e) and back.errno == 28
