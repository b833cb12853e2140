"""Arrow / Parquet and JSON files written atomically, with a whole-file checksum: the file layer
that results (`evs.result`) and checkpoints (`evs.checkpoint`) share."""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import uuid
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import CheckpointError, CheckpointIOError

if TYPE_CHECKING:
    import pyarrow

#: The whole-file checksum of every Parquet file evs writes (checkpoint chunks, results): a
#: key-value entry of the footer whose value is this marker and the SHA-256, in hex, of the file
#: with those 64 hex digits read as ``0`` (docs/sweep.md, "Integrity").
CHECKSUM_KEY = "evs_sha256"
CHECKSUM_MARKER = b"evs-sha256:"
_HEX = 64
_ZEROS = b"0" * _HEX


def io_error(what: str, path: Any, exc: OSError) -> CheckpointIOError:
    """``cannot WHAT PATH: [Errno N] STRERROR``, keeping the errno."""
    return CheckpointIOError(
        f"cannot {what} {str(path)!r}: [Errno {exc.errno}] {exc.strerror or exc}",
        exc.errno,
        exc.strerror,
        exc.filename if exc.filename is not None else str(path),
    )


class DamagedFileError(CheckpointError):
    """A Parquet file's bytes are not the ones evs wrote (checksum mismatch, truncated, not
    Parquet): a resumed sweep recomputes such a chunk."""


def write_parquet_atomic(
    table: pyarrow.Table, path: Path, more: Iterable[pyarrow.Table] = (), replace: bool = True
) -> str:
    """Writes to a temporary file beside ``path``, with the whole-file checksum in its footer,
    syncs it, renames it into place: a reader (or a resumed sweep after kill -9) sees the old
    file, the new one, or none, never half; any later change of a byte is detected on reading.
    ``more``: tables of the same schema appended one at a time (a file larger than memory).
    ``replace=False``: never replace an existing file (`FileExistsError`). Returns the checksum
    (hex SHA-256)."""
    import pyarrow.parquet as pq

    # Dictionary-encoding float columns costs time for nothing; the status column gains.
    dictionary = ["status"] if "status" in table.column_names else False
    digest = ""

    def write(f: Any) -> None:
        nonlocal digest
        with pq.ParquetWriter(f, table.schema, use_dictionary=dictionary) as w:
            w.write_table(table)
            for t in more:
                w.write_table(t.cast(table.schema) if t.schema != table.schema else t)
            w.add_key_value_metadata({CHECKSUM_KEY: (CHECKSUM_MARKER + _ZEROS).decode()})
        f.flush()
        size = f.tell()
        at = _checksum_offset(f, size, path)
        if at is None:  # pragma: no cover - the writer dropped the entry
            raise CheckpointError(f"cannot write the checksum of {path}")
        digest = _sha256(f, size, at)
        f.seek(at)
        f.write(digest.encode())
        f.seek(size)

    write_atomic(path, "w+b", write, replace)
    return digest


def read_schema_metadata(path: Path) -> dict[bytes, bytes] | None:
    """A Parquet file's schema metadata, from its footer."""
    import pyarrow.parquet as pq

    try:
        meta: dict[bytes, bytes] | None = pq.read_schema(path).metadata
    except OSError:
        raise
    except Exception as exc:  # Arrow's own: not a Parquet file
        raise DamagedFileError(f"cannot read {path}: {exc}") from exc
    return meta


def stored_checksum(path: Path) -> str | None:
    """The checksum a file's footer carries (read from its last bytes only), None if none."""
    return _read_checksum(path, compute=False)[0]


def _read_checksum(path: Path, compute: bool) -> tuple[str | None, str | None]:
    """(the checksum the footer carries, the file's own if ``compute``); (None, None) for a
    file without one. An `OSError` but a missing file is a `CheckpointIOError`."""
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            at = _checksum_offset(f, size, path)
            if at is None:
                return None, None
            f.seek(at)
            stored = f.read(_HEX).decode(errors="replace")
            return stored, _sha256(f, size, at) if compute else None
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise io_error("read", path, exc) from exc


def _checksum_offset(f: Any, size: int, path: Any) -> int | None:
    """Where the 64 hex digits of the checksum start (from the footer), None if the footer
    has no checksum entry; `DamagedFileError` if the file does not end as Parquet does."""
    if size < 12:
        raise DamagedFileError(
            f"cannot read {path}: {size} bytes is too short for a Parquet file (damaged?)"
        )
    f.seek(size - 8)
    tail: bytes = f.read(8)
    footer_len = int.from_bytes(tail[:4], "little")
    if tail[4:] != b"PAR1" or footer_len > size - 12:
        raise DamagedFileError(
            f"cannot read {path}: it does not end as a Parquet file does (damaged, truncated?)"
        )
    f.seek(size - 8 - footer_len)
    footer: bytes = f.read(footer_len)
    k = footer.rfind(CHECKSUM_MARKER)
    if k < 0 or k + len(CHECKSUM_MARKER) + _HEX > footer_len:
        return None
    return size - 8 - footer_len + k + len(CHECKSUM_MARKER)


def _sha256(f: Any, size: int, at: int) -> str:
    """SHA-256 of the file's bytes with ``[at, at + 64)`` read as ``0`` digits."""
    h = hashlib.sha256()
    f.seek(0)
    pos = 0
    block = 1 << 20
    while pos < size:
        buf = f.read(min(block, size - pos))
        if not buf:
            break
        lo, hi = max(at - pos, 0), min(at + _HEX - pos, len(buf))
        if lo < hi:
            buf = buf[:lo] + _ZEROS[: hi - lo] + buf[hi:]
        h.update(buf)
        pos += len(buf)
    return h.hexdigest()


def verify_checksum(path: Path) -> bool:
    """True if ``path`` carries a whole-file checksum and matches it, False if it has none
    (a file of an earlier version); `DamagedFileError` if it does not match or is no Parquet."""
    stored, actual = _read_checksum(path, compute=True)
    if stored is None:
        return False
    if stored != actual:
        raise DamagedFileError(
            f"{path} is damaged: its SHA-256 is {actual}, not the {stored} it was written with"
        )
    return True


#: How `to_json` writes a non-finite float (standard JSON has no inf or NaN): ``{"$float": "inf"}``.
_FLOAT_TAG = "$float"
_NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def _tag_non_finite(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return {_FLOAT_TAG: "nan" if math.isnan(obj) else ("inf" if obj > 0 else "-inf")}
    if isinstance(obj, dict):
        return {k: _tag_non_finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_tag_non_finite(v) for v in obj]
    return obj


def _untag_non_finite(d: dict[str, Any]) -> Any:
    if len(d) == 1 and d.get(_FLOAT_TAG) in _NON_FINITE:
        return _NON_FINITE[d[_FLOAT_TAG]]
    return d


def to_json(obj: Any, **kwargs: Any) -> str:
    """Standard JSON (no ``Infinity``/``NaN`` literals): a non-finite float is written as
    ``{"$float": "inf" | "-inf" | "nan"}``, which `from_json` reads back as the float."""
    return json.dumps(_tag_non_finite(obj), allow_nan=False, **kwargs)


def from_json(text: str | bytes) -> Any:
    """The inverse of `to_json`; also reads the ``Infinity``/``NaN`` literals that earlier
    versions wrote (``json.dumps``' default)."""
    return json.loads(text, object_hook=_untag_non_finite)


def write_atomic(path: Path, mode: str, write: Any, replace: bool = True) -> None:
    """Writes ``path`` all or nothing: ``write(file)`` into a temporary sibling, fsync, rename.
    A crash (kill -9 included) leaves either the old file or the new one, never a torn one.
    ``replace=False``: an existing ``path`` is kept and `FileExistsError` raised (a hard link,
    atomic; a rename where the file system has no hard links). An `OSError` (read-only or full
    file system, ...) is a `CheckpointIOError` naming ``path``.
    """
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        with open(tmp, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        if replace:
            os.replace(tmp, path)
        else:
            _link_no_replace(tmp, path)
    except (CheckpointError, FileExistsError):
        raise
    except OSError as exc:
        raise io_error("write", path, exc) from exc
    finally:
        try:
            tmp.unlink()
        except OSError:
            pass


def _link_no_replace(tmp: Path, path: Path) -> None:
    try:
        os.link(tmp, path)  # FileExistsError if path exists: never replaced
    except FileExistsError:
        raise
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOSYS, errno.EXDEV):
            raise
        if path.exists():
            raise FileExistsError(errno.EEXIST, "exists", str(path)) from None
        os.rename(tmp, path)


def read_parquet(
    path: Path, checksum: bool | None = None, columns: Sequence[str] | None = None
) -> pyarrow.Table:
    """The table in ``path`` (only ``columns``, if given), after its whole-file checksum is
    verified. ``checksum=True``: a file without one is damaged; None: a table whose evs metadata
    does not promise one is accepted with a warning (written by an earlier version); False: not
    required."""
    import pyarrow.parquet as pq

    verified = verify_checksum(path)
    if not verified and checksum:
        raise DamagedFileError(f"{path} is damaged: its footer has no evs checksum")
    try:
        table = pq.read_table(path, columns=None if columns is None else list(columns))
    except FileNotFoundError:
        raise
    except Exception as exc:
        if isinstance(exc, OSError) and exc.errno is not None:  # the system's, not Arrow's
            raise io_error("read", path, exc) from exc
        cls = CheckpointError if verified else DamagedFileError
        raise cls(f"cannot read {path}: {exc}") from exc
    if not verified and checksum is None:
        try:
            meta = (table.schema.metadata or {}).get(b"evs")
        except Exception as exc:  # a damaged metadata key
            raise DamagedFileError(f"{path} is damaged: {exc}") from exc
        if meta is not None and b'"checksum"' in meta:
            raise DamagedFileError(f"{path} is damaged: its footer has no evs checksum")
        if meta is not None:  # else not an evs file at all: the caller says so
            warnings.warn(
                f"{path} has no checksum (written by an earlier evs): it cannot be verified;"
                " save it again to add one",
                RuntimeWarning,
                stacklevel=3,
            )
    return table
