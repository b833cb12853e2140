"""Checkpoint directories of `evs.sweep(out=DIR)`.

Layout: ``DIR/manifest.json`` describes the sweep (scenario, input fingerprints, seed, n,
chunk size) and carries the SHA-256 ``key`` of that description; ``DIR/chunk-NNNNNN.parquet``
holds the finished rows ``[i * chunk_size, (i + 1) * chunk_size)``, stamped with the key. Every
file is written to a temporary name and renamed into place, so a sweep killed at any instant
(kill -9 included) leaves only whole files. Nothing here ever deletes or overwrites a chunk or
a manifest; only our own leftover temporary files are removed.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from . import _core
from .errors import CheckpointError, EvsError
from .result import (
    SweepResult,
    columns_from_arrow,
    from_json,
    read_parquet,
    scenario_from_dict,
    table_metadata,
    to_json,
    write_atomic,
    write_parquet_atomic,
)

MANIFEST = "manifest.json"
MANIFEST_FORMAT = "evs.sweep-checkpoint"
MANIFEST_VERSION = 1
CHUNK_RE = re.compile(r"^chunk-(\d{6,})\.parquet$")
TMP_RE = re.compile(r"^\.(chunk-\d{6,}\.parquet|manifest\.json)\.tmp-\d+-[0-9a-f]{8}$")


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


def read_manifest(path: Path) -> dict[str, Any]:
    f = path / MANIFEST
    try:
        m = from_json(f.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path} is not an evs checkpoint directory: no {MANIFEST}") from None
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"corrupt checkpoint manifest {f}: {exc}") from exc
    if (
        not isinstance(m, dict)
        or m.get("format") != MANIFEST_FORMAT
        or m.get("version") != MANIFEST_VERSION
    ):
        raise CheckpointError(
            f"{f} is not an evs checkpoint manifest of version {MANIFEST_VERSION}"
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


class Checkpoint:
    """An open checkpoint directory for one sweep description."""

    def __init__(self, path: Path, manifest: dict[str, Any]) -> None:
        self.path = path
        self.manifest = manifest
        self.key: str = manifest["key"]
        desc = manifest["sweep"]
        self.ranges = chunk_ranges(int(desc["n"]), int(desc["chunk_size"]))
        self._scenario: Any = None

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
    ) -> "Checkpoint":
        """Creates the directory for a new sweep, or reopens it to resume the same sweep.

        Refuses (`CheckpointError`) a non-empty directory without ``resume``, and a directory
        holding another sweep or corrupt files whatever ``resume`` says."""
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise CheckpointError(f"out = {str(path)!r} exists and is not a directory")
        entries = [e for e in os.listdir(path) if not TMP_RE.match(e)] if path.is_dir() else []
        manifest = {
            "format": MANIFEST_FORMAT,
            "version": MANIFEST_VERSION,
            "evs_version": _core.__version__,
            "key": sweep_key(description),
            "sweep": description,
        }
        if not entries:
            path.mkdir(parents=True, exist_ok=True)
            cls._remove_temporaries(path)
            _write_json_atomic(manifest, path / MANIFEST)
            return cls(path, manifest)
        if not resume:
            what = "a sweep checkpoint" if MANIFEST in entries else f"{len(entries)} file(s)"
            raise CheckpointError(
                f"out = {str(path)!r} already holds {what}; pass resume=True (evs sweep --resume) to continue "
                "that sweep, or choose an empty or new directory (nothing was overwritten)"
            )
        old = read_manifest(path)
        if old["key"] != manifest["key"]:
            diff = _differences(old["sweep"], description)
            raise CheckpointError(
                f"checkpoint {str(path)!r} belongs to another sweep (differs in: {', '.join(diff) or 'format'}); "
                "resume with the same scenario, inputs, seed, n and chunk_size, or choose another directory"
            )
        cls._remove_temporaries(path)
        return cls(path, old)

    @staticmethod
    def _remove_temporaries(path: Path) -> None:
        # Only files of our own temporary pattern: the remains of a write killed mid-way.
        for e in os.listdir(path):
            if TMP_RE.match(e):
                try:
                    (path / e).unlink()
                except FileNotFoundError:
                    pass

    def finished(self) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        """(chunk number, columns) of every chunk already on disk, validated against the
        manifest, one at a time (a resumed sweep copies each into place as it is read)."""
        for e in sorted(os.listdir(self.path)):
            m = CHUNK_RE.match(e)
            if m:
                i = int(m.group(1))
                yield i, self.read_chunk(i)

    def read_chunk(self, i: int) -> dict[str, np.ndarray]:
        f = self.path / chunk_name(i)
        if i >= len(self.ranges):
            raise CheckpointError(
                f"corrupt checkpoint: {f} is beyond the sweep's {len(self.ranges)} chunks"
            )
        table = read_parquet(f)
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
        cols = columns_from_arrow(table, f, self.scenario)
        if not np.array_equal(cols["index"], np.arange(start, stop)):
            raise CheckpointError(
                f"corrupt checkpoint chunk {f}: its index column is not {start}..{stop - 1}"
            )
        return cols

    def write_chunk(self, i: int, piece: SweepResult) -> None:
        start, stop = self.ranges[i]
        table = piece.to_arrow()
        meta = dict(table.schema.metadata or {})
        meta[b"evs_chunk"] = json.dumps(
            {"key": self.key, "chunk": i, "start": start, "stop": stop}
        ).encode()
        f = self.path / chunk_name(i)
        if f.exists():  # never overwrite data; a resumed sweep only writes missing chunks
            raise CheckpointError(f"refusing to overwrite existing checkpoint chunk {f}")
        write_parquet_atomic(table.replace_schema_metadata(meta), f)


def load_checkpoint_dir(path: Path) -> SweepResult:
    """A `SweepResult` of the chunks in a checkpoint directory (``complete`` if all are there)."""
    manifest = read_manifest(path)
    desc = manifest["sweep"]
    ck = Checkpoint(path, manifest)
    scenario = ck.scenario
    chunks = dict(ck.finished())
    order = sorted(chunks)
    if order:
        cols = {k: np.concatenate([chunks[i][k] for i in order]) for k in chunks[order[0]]}
    else:
        from ._sweep import empty_columns

        cols = empty_columns(0, desc["gain_shape"], scenario)
    return SweepResult(
        scenario,
        cols,
        seed=desc.get("seed"),
        complete=len(order) == len(ck.ranges),
        n_total=int(desc["n"]),
        inputs={"initial_poses": desc.get("initial_poses"), "gains": desc.get("gains")},
    )
