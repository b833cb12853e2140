"""Sweep directories of `evs.sweep(out=DIR)`: the sweep's checkpoint and its result, one set
of files.

Layout: ``DIR/_manifest.json`` describes the sweep (scenario, input fingerprints, seed, n,
chunk size) and carries the SHA-256 ``key`` of that description; ``DIR/chunk-NNNNNN.parquet``
holds the finished rows ``[i * chunk_size, (i + 1) * chunk_size)``, stamped with the key and
carrying the SHA-256 of its own bytes in its footer (`result.write_parquet_atomic`). The chunk
files are a partitioned Parquet dataset: readers of the directory (pyarrow, pandas, Dask,
DuckDB) skip the names that start with ``_`` or ``.``. Directories of earlier versions (format
versions 1 and 2) have ``DIR/manifest.json`` instead; they load and resume as before. The chunk
files may be written by the process that runs the chunk (a Dask worker): `ChunkSink`. Every
file is written to a temporary name and renamed into place, so a sweep killed at any instant
(kill -9 included) leaves only whole files. ``DIR/.evs-lock`` exists while a sweep runs: it
holds an exclusive lock (``flock``: the kernel drops it when the process dies, kill -9
included) and the pid and host of that sweep. Nothing here ever deletes or overwrites a chunk
or a manifest: a damaged chunk is renamed ``chunk-NNNNNN.parquet.corrupt`` before it is
recomputed (``_chunk-NNNNNN.parquet.corrupt``); only our own leftover temporary files are
removed.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import socket
import time
import warnings
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _core
from ._dataset import Part, flat_names
from ._files import (
    DamagedFileError,
    from_json,
    io_error,
    read_parquet,
    read_schema_metadata,
    stored_checksum,
    to_json,
    verify_checksum,
    write_atomic,
    write_parquet_atomic,
)
from ._table import columns_from_arrow, scenario_from_dict, table_metadata
from .errors import CheckpointError, EvsError

if TYPE_CHECKING:
    from .result import SweepResult

MANIFEST = "_manifest.json"
#: The manifest's name in directories of format versions 1 and 2.
LEGACY_MANIFEST = "manifest.json"
MANIFEST_FORMAT = "evs.sweep-checkpoint"
#: Version 3: the manifest is ``_manifest.json`` (the directory reads as a Parquet dataset).
#: Version 2: every chunk carries a whole-file checksum. Version 1 (no checksums) still loads
#: and resumes, with a warning that its chunks cannot be verified.
MANIFEST_VERSION = 3
MANIFEST_VERSIONS = (1, 2, 3)
LOCK = ".evs-lock"
CHUNK_RE = re.compile(r"^chunk-(\d{6,})\.parquet$")
TMP_RE = re.compile(r"^\.(chunk-\d{6,}\.parquet|_?manifest\.json)\.tmp-\d+-[0-9a-f]{8}$")


def chunk_name(i: int) -> str:
    return f"chunk-{i:06d}.parquet"


def sweep_key(description: dict[str, Any]) -> str:
    """SHA-256 of the description as Python values (whatever the manifest's encoding of them:
    the key of a sweep with ``max_condition = inf`` is the one earlier versions computed)."""
    return hashlib.sha256(
        json.dumps(description, sort_keys=True, allow_nan=True).encode()
    ).hexdigest()


def chunk_ranges(n: int, chunk_size: int) -> list[tuple[int, int]]:
    return [(a, min(n, a + chunk_size)) for a in range(0, n, chunk_size)]


def manifest_file(path: Path) -> Path | None:
    """The manifest of the sweep directory ``path`` (of any version), None if it has none."""
    for name in (MANIFEST, LEGACY_MANIFEST):
        if (path / name).is_file():
            return path / name
    return None


def read_manifest(path: Path) -> dict[str, Any]:
    f = manifest_file(path)
    if f is None:
        raise CheckpointError(
            f"{path} is not an evs checkpoint directory: no {MANIFEST} (or {LEGACY_MANIFEST})"
        )
    try:
        m = from_json(f.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path} is not an evs checkpoint directory: no {MANIFEST}") from None
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"corrupt checkpoint manifest {f}: {exc}") from exc
    if (
        not isinstance(m, dict)
        or m.get("format") != MANIFEST_FORMAT
        or m.get("version") not in MANIFEST_VERSIONS
        or (f.name == MANIFEST) != (m.get("version", 0) >= 3)
    ):
        raise CheckpointError(
            f"{f} is not an evs checkpoint manifest of version {MANIFEST_VERSIONS[0]}"
            f" to {MANIFEST_VERSIONS[-1]}"
        )
    try:
        desc = m["sweep"]
        if m["key"] != sweep_key(desc):
            raise CheckpointError(
                f"corrupt checkpoint manifest {f}: its key does not match its content"
            )
        int(desc["n"]), int(desc["chunk_size"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"corrupt checkpoint manifest {f}: {exc!r}") from exc
    return m


def _write_json_atomic(obj: Any, path: Path) -> None:
    # Standard JSON: a non-finite float (max_condition = inf) is tagged, not `Infinity`.
    text = to_json(obj, indent=1, sort_keys=True)
    write_atomic(path, "w", lambda f: f.write(text))


def _differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    return sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))


def _holder(lock: Path) -> str:
    """Who holds ``lock``, from what it wrote there."""
    try:
        info = json.loads(lock.read_text())
        return f"process {int(info['pid'])} on host {info['host']} (since {info['since']})"
    except (OSError, ValueError, KeyError, TypeError):
        return "another process"  # it has locked the file but not written to it yet


class DirectoryLock:
    """An exclusive lock on a checkpoint directory, held from `acquire` to `release`.

    POSIX: ``flock`` on ``DIR/.evs-lock`` through an open descriptor; the kernel releases it
    when the process ends however it ends, so the file a killed sweep leaves behind is no
    lock. Windows: ``msvcrt.locking`` of one byte of that file, released the same way. The
    file holds the holder's pid, host and start time, for the message of a sweep refused."""

    def __init__(self, directory: Path) -> None:
        self.path = directory / LOCK
        self.fd: int | None = None

    def acquire(self) -> None:
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise io_error("create the lock file", self.path, exc) from exc
            try:
                locked = _try_lock(fd)
            except OSError as exc:
                os.close(fd)
                if exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                    warnings.warn(
                        f"cannot lock {self.path} ({exc.strerror}): a second sweep into this"
                        " directory at the same time would not be detected",
                        RuntimeWarning,
                        stacklevel=4,
                    )
                    return
                raise io_error("lock", self.path, exc) from exc
            if not locked:
                os.close(fd)
                raise CheckpointError(
                    f"out = {str(self.path.parent)!r} is in use by another sweep:"
                    f" {_holder(self.path)}; wait for it to end or stop it, or choose another"
                    " directory (nothing was touched)"
                )
            # The previous holder unlinks the file before it lets go: if we locked a file
            # that is no longer the one at the path, try again with the current one.
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        self.fd = fd
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "since": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        try:
            os.ftruncate(fd, 0)
            os.write(fd, json.dumps(info).encode())
        except OSError as exc:
            self.release()
            raise io_error("write", self.path, exc) from exc

    def release(self) -> None:
        if self.fd is None:
            return
        if os.name != "nt":  # Windows cannot remove an open file; there it stays, unlocked
            try:
                self.path.unlink()  # while still locked: see acquire
            except OSError:
                pass
        os.close(self.fd)
        self.fd = None


def _try_lock(fd: int) -> bool:
    """True if the lock was taken, False if another process holds it."""
    try:
        import fcntl
    except ImportError:  # Windows
        import msvcrt

        try:
            os.lseek(
                fd, 1 << 30, os.SEEK_SET
            )  # a byte past the holder's info, so it stays readable
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)  # type: ignore[attr-defined,unused-ignore]
        except PermissionError:
            return False
        except OSError as exc:
            if exc.errno in (errno.EACCES, errno.EDEADLK):
                return False
            raise
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


class Checkpoint:
    """An open checkpoint directory for one sweep description, locked until `close`."""

    def __init__(
        self, path: Path, manifest: dict[str, Any], lock: DirectoryLock | None = None
    ) -> None:
        self.path = path
        self.manifest = manifest
        self.key: str = manifest["key"]
        desc = manifest["sweep"]
        self.ranges = chunk_ranges(int(desc["n"]), int(desc["chunk_size"]))
        self._scenario: Any = None
        self.lock = lock
        #: Chunks of a version-1 directory carry no checksum.
        self.checksums = manifest.get("version") != 1

    def close(self) -> None:
        """Releases the directory's lock."""
        if self.lock is not None:
            self.lock.release()
            self.lock = None

    @property
    def scenario(self) -> Any:
        """The manifest's scenario (a `Scenario` or a `StackScenario`: it fixes the columns)."""
        if self._scenario is None:
            try:
                self._scenario = scenario_from_dict(self.manifest["sweep"]["scenario"])
            except (KeyError, TypeError, EvsError) as exc:
                raise CheckpointError(f"{self.path}: bad scenario in the manifest: {exc}") from exc
        return self._scenario

    @classmethod
    def open(
        cls, path: str | os.PathLike[str], description: dict[str, Any], resume: bool
    ) -> Checkpoint:
        """Creates the directory for a new sweep, or reopens it to resume the same sweep.

        Refuses (`CheckpointError`) a non-empty directory without ``resume``, a directory
        another sweep is using (locked), and one holding another sweep or a corrupt manifest
        whatever ``resume`` says. The directory stays locked until `close`."""
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise CheckpointError(f"out = {str(path)!r} exists and is not a directory")
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise io_error("create the checkpoint directory", path, exc) from exc
        lock = DirectoryLock(path)
        lock.acquire()
        try:
            return cls._open_locked(path, description, resume, lock)
        except BaseException:
            lock.release()
            raise

    @classmethod
    def _open_locked(
        cls, path: Path, description: dict[str, Any], resume: bool, lock: DirectoryLock
    ) -> Checkpoint:
        try:
            entries = [e for e in os.listdir(path) if not TMP_RE.match(e) and e != LOCK]
        except OSError as exc:
            raise io_error("list", path, exc) from exc
        manifest = {
            "format": MANIFEST_FORMAT,
            "version": MANIFEST_VERSION,
            "evs_version": _core.__version__,
            "key": sweep_key(description),
            "sweep": description,
        }
        if not entries:
            cls._remove_temporaries(path)
            _write_json_atomic(manifest, path / MANIFEST)
            return cls(path, manifest, lock)
        if not resume:
            what = (
                "a sweep checkpoint"
                if MANIFEST in entries or LEGACY_MANIFEST in entries
                else f"{len(entries)} file(s)"
            )
            raise CheckpointError(
                f"out = {str(path)!r} already holds {what}; pass resume=True (evs sweep --resume)"
                " to continue that sweep, or choose an empty or new directory (nothing was"
                " overwritten)"
            )
        old = read_manifest(path)
        if old["key"] != manifest["key"]:
            diff = _differences(old["sweep"], description)
            raise CheckpointError(
                f"checkpoint {str(path)!r} belongs to another sweep (differs in:"
                f" {', '.join(diff) or 'format'}); resume with the same scenario, inputs, seed,"
                " n and chunk_size, or choose another directory"
            )
        if old.get("version") == 1:
            warnings.warn(
                f"checkpoint {str(path)!r} was written by an earlier evs without checksums: its"
                " chunks cannot be verified (the chunks written now carry one)",
                RuntimeWarning,
                stacklevel=4,
            )
        cls._remove_temporaries(path)
        return cls(path, old, lock)

    @staticmethod
    def _remove_temporaries(path: Path) -> None:
        # Only files of our own temporary pattern: the remains of a write killed mid-way. The
        # lock guarantees no live sweep writes them, but a Dask worker of a stopped sweep may
        # still be finishing a chunk: its write then fails, and the chunk is computed again.
        for e in os.listdir(path):
            if TMP_RE.match(e):
                try:
                    (path / e).unlink()
                except FileNotFoundError:
                    pass
                except OSError as exc:
                    raise io_error("remove", path / e, exc) from exc

    def finished(
        self, repair: bool = False, only: Sequence[str] | None = None
    ) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        """(chunk number, columns) of every chunk already on disk, verified against its
        checksum and validated against the manifest, one at a time; ``only``: just these
        columns (and ``index``). A damaged chunk is a `CheckpointError`; with
        ``repair`` it is renamed ``*.corrupt`` instead, with a warning, and left out (to be
        recomputed)."""
        for e in sorted(os.listdir(self.path)):
            m = CHUNK_RE.match(e)
            if m:
                i = int(m.group(1))
                try:
                    cols = self.read_chunk(i, only)
                except DamagedFileError as exc:
                    if not repair:
                        raise CheckpointError(
                            f"{exc}; resume the sweep (resume=True, evs sweep --resume) to"
                            " recompute it"
                        ) from exc
                    moved = self._set_aside(self.path / e)
                    warnings.warn(
                        f"{exc}; kept as {moved.name}, recomputing its trajectories",
                        RuntimeWarning,
                        stacklevel=3,
                    )
                    continue
                yield i, cols

    @staticmethod
    def _set_aside(f: Path) -> Path:
        """Renames a damaged file to ``_NAME.corrupt`` (``_NAME.corrupt-2``, ... if taken): out
        of the dataset, kept."""
        k = 1
        while True:
            dest = f.with_name("_" + f.name + (".corrupt" if k == 1 else f".corrupt-{k}"))
            if not dest.exists():
                break
            k += 1
        try:
            os.replace(f, dest)
        except OSError as exc:
            raise io_error("rename the damaged chunk", f, exc) from exc
        return dest

    def read_chunk(self, i: int, only: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        f = self.path / chunk_name(i)
        if i >= len(self.ranges):
            raise CheckpointError(
                f"corrupt checkpoint: {f} is beyond the sweep's {len(self.ranges)} chunks"
            )
        names = None
        if only is not None:
            only = ["index", *(c for c in only if c != "index")]
            flat = flat_names(self.scenario, self.manifest["sweep"]["gain_shape"])
            names = [c for n in only for c in flat[n]]
        table = read_parquet(f, checksum=self.checksums, columns=names)
        table_metadata(table, f)
        try:
            info = json.loads((table.schema.metadata or {})[b"evs_chunk"])
        except (KeyError, ValueError) as exc:
            raise CheckpointError(f"corrupt checkpoint chunk {f}: no chunk metadata") from exc
        start, stop = self.ranges[i]
        if info.get("key") != self.key:
            raise CheckpointError(f"checkpoint chunk {f} belongs to another sweep (key mismatch)")
        if (info.get("chunk"), info.get("start"), info.get("stop")) != (
            i,
            start,
            stop,
        ) or table.num_rows != stop - start:
            raise CheckpointError(f"corrupt checkpoint chunk {f}: expected rows [{start}, {stop})")
        cols = columns_from_arrow(table, f, self.scenario, only=only)
        if not np.array_equal(cols["index"], np.arange(start, stop)):
            raise CheckpointError(
                f"corrupt checkpoint chunk {f}: its index column is not {start}..{stop - 1}"
            )
        return cols

    def chunk_numbers(self) -> list[int]:
        """The chunks whose files are in the directory (not verified)."""
        try:
            names = os.listdir(self.path)
        except OSError as exc:
            raise io_error("list", self.path, exc) from exc
        found = sorted(int(m.group(1)) for m in map(CHUNK_RE.match, names) if m)
        if found and found[-1] >= len(self.ranges):
            raise CheckpointError(
                f"corrupt checkpoint: {self.path / chunk_name(found[-1])} is beyond the sweep's"
                f" {len(self.ranges)} chunks"
            )
        return found

    def sink(self) -> ChunkSink:
        """What a worker needs to write this sweep's chunks itself."""
        desc = self.manifest["sweep"]
        return ChunkSink(str(self.path), self.key, int(desc["n"]), int(desc["chunk_size"]))

    def confirm(self, i: int, sha256: str, host: str) -> None:
        """Checks that the file a worker on ``host`` reports for chunk ``i`` is the one this
        process sees (from its footer alone): else ``out`` is not shared with that worker."""
        f = self.path / chunk_name(i)
        try:
            seen = stored_checksum(f)
        except (FileNotFoundError, DamagedFileError):
            seen = None
        if seen != sha256:
            raise CheckpointError(
                f"out = {str(self.path)!r} is not shared with the worker on host {host!r}: it"
                f" wrote {chunk_name(i)} there, but this process (host {socket.gethostname()!r})"
                f" {'finds no such file' if seen is None else 'finds another file'}; with a Dask"
                " cluster, out must be a path that the client and every worker mount at the same"
                " place (a shared file system: NFS, Lustre, ...)"
            )

    def parts(self, chunks: Iterable[int]) -> list[Part]:
        """The dataset parts of the given chunk numbers."""
        return [Part(i, *self.ranges[i], self.path / chunk_name(i)) for i in sorted(chunks)]


@dataclass(frozen=True)
class ChunkSink:
    """A sweep directory as the process that runs a chunk sees it: where to write chunk i.

    ``path`` must name the same directory on every worker as on the client (a shared file
    system mounted at the same path); `write` refuses one where it finds no manifest of this
    sweep, rather than writing chunks nobody collects."""

    path: str
    key: str
    n: int
    chunk_size: int

    def check_visible(self) -> None:
        where = Path(self.path)
        if _visible.get(self.path) == self.key:
            return
        try:
            manifest = read_manifest(where)
        except CheckpointError:
            manifest = None
        if manifest is None or manifest["key"] != self.key:
            raise CheckpointError(
                f"out = {self.path!r} is not shared with the worker on host"
                f" {socket.gethostname()!r} (pid {os.getpid()}): it finds"
                f" {'no sweep manifest' if manifest is None else 'another sweep'} there; with a"
                " Dask cluster, out must be a path that the client and every worker mount at the"
                " same place (a shared file system: NFS, Lustre, ...)"
            )
        _visible[self.path] = self.key

    def write(self, i: int, piece: SweepResult) -> str:
        """Writes chunk ``i`` (all or nothing); returns its checksum. A valid file of this chunk
        already there (written by a worker of a stopped sweep after it was stopped) is kept."""
        self.check_visible()
        start, stop = i * self.chunk_size, min(self.n, (i + 1) * self.chunk_size)
        table = piece.to_arrow()
        meta = dict(table.schema.metadata or {})
        writer = {"host": socket.gethostname(), "pid": os.getpid()}  # provenance
        meta[b"evs_chunk"] = json.dumps(
            {"key": self.key, "chunk": i, "start": start, "stop": stop, "writer": writer}
        ).encode()
        f = Path(self.path) / chunk_name(i)
        try:  # never replace data: a resumed sweep only writes missing chunks
            return write_parquet_atomic(table.replace_schema_metadata(meta), f, replace=False)
        except FileExistsError:
            pass
        try:
            ok = verify_checksum(f)
            info = json.loads((read_schema_metadata(f) or {})[b"evs_chunk"])
        except (CheckpointError, KeyError, ValueError, OSError) as exc:
            raise CheckpointError(
                f"refusing to overwrite existing checkpoint chunk {f}, which is not this"
                f" chunk's ({exc}); resume the sweep to set it aside"
            ) from exc
        if not ok or (info.get("key"), info.get("chunk"), info.get("start"), info.get("stop")) != (
            self.key,
            i,
            start,
            stop,
        ):
            raise CheckpointError(
                f"refusing to overwrite existing checkpoint chunk {f}, which is not this"
                " chunk's; resume the sweep to set it aside"
            )
        digest = stored_checksum(f)
        assert digest is not None
        return digest


#: Sweep directories this process has found shared (path -> key).
_visible: dict[str, str] = {}
