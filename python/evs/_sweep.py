"""`evs.sweep`: Monte-Carlo sweeps of the closed loop over initial poses and gains.

The trajectories are cut into chunks of consecutive indices. Each chunk is one call of the
Rust batch engine (``_core.batch_simulate``: GIL released, parallel over cores), run in a
worker thread of this process or on any `concurrent.futures.Executor` (a process pool, a
Dask cluster). Sampled inputs are regenerated on the worker from ``(seed, index)``, so every
number of the result is fixed by the seed whatever the chunking, ``workers`` or executor.
Python here only plans chunks, waits for them and stores them; it never loops over
trajectories or time steps.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import math
import os
import signal
import socket
import threading
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from . import _core
from ._dataset import ChunkDataset
from ._stream import TALLY_COLUMNS, Tally, sample_rate
from ._table import column_specs, empty_columns
from .checkpoint import Checkpoint, ChunkSink, chunk_ranges, manifest_file, read_manifest
from .errors import CheckpointError, EvsError, InvalidParameterError, ShapeError
from .realism import U64_MAX
from .result import STATUSES, SweepResult
from .samplers import BLOCK, GainSampler, PoseSampler, Sampler, check_seed
from .scenario import Scenario
from .stack import StackScenario
from .trajectory import simulate

#: Upper bound of the default chunk size (one sampler block).
DEFAULT_MAX_CHUNK = BLOCK
#: The wait loop's period: how fast Ctrl-C and progress are noticed, s.
POLL = 0.1

Input = np.ndarray | Sampler | None


def default_chunk_size(n: int) -> int:
    """A function of ``n`` only (so a resumed sweep finds the same chunks): about 16 chunks,
    each between 1024 and 65536 trajectories."""
    return int(min(DEFAULT_MAX_CHUNK, max(1024, math.ceil(n / 16))))


# -- sizes --

#: The result's columns may take at most this fraction of the machine's memory (the rest:
#: the interpreter, the chunks in flight, the copies a save makes, the system).
MEMORY_FRACTION = 0.9
#: Trajectory indices are int64.
I64_MAX = 2**63 - 1


def bytes_per_row(scenario: Scenario | StackScenario, gain_shape: Sequence[int]) -> int:
    """Bytes one trajectory takes in the result's columns (`result.column_specs` + the gain)."""
    inputs, outputs = column_specs(scenario)
    total = 8 * math.prod(gain_shape)
    for trail, dtype, _ in (*inputs.values(), *outputs.values()):
        total += math.prod(trail) * np.dtype(dtype).itemsize
    return total


def memory_bytes() -> int | None:
    """The memory this process can use: the physical memory, or the cgroup's limit if lower
    (a container); None where neither is known."""
    sizes = []
    try:
        sizes.append(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):  # not POSIX
        pass
    for f in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            sizes.append(int(Path(f).read_text().split()[0]))  # "max": no limit
        except (OSError, ValueError, IndexError):
            pass
    sizes = [v for v in sizes if v > 0]
    return min(sizes) if sizes else None


def _bytes(b: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if b < 1024 or unit == "PiB":
            return f"{b:.3g} {unit}"
        b /= 1024
    raise AssertionError  # pragma: no cover


def check_fits(
    n: int,
    scenario: Scenario | StackScenario,
    gain_shape: Sequence[int],
    source: str = "n",
    out: Path | None = None,
    resume: bool = False,
) -> None:
    """Refuses (`InvalidParameterError`) before any work a sweep whose result cannot be held:
    more rows than int64 indices; in memory (no ``out``), columns larger than `MEMORY_FRACTION`
    of the memory; on disk, a new sweep's files larger than the free space at ``out`` (before
    compression, which saves little on these columns; a resumed sweep's are partly there)."""
    what = f"n = {n}" + ("" if source == "n" else f" (the rows of {source})")
    if n > I64_MAX:
        raise InvalidParameterError(
            f"invalid {what}: more trajectories than the largest index, 2**63 - 1"
        )
    per = bytes_per_row(scenario, gain_shape)
    need = n * per
    if out is not None:
        free = None if resume else _free_bytes(out)
        if free is not None and need > free:
            raise InvalidParameterError(
                f"invalid {what}: the sweep's files would need about {_bytes(need)} ({per} bytes"
                f" per trajectory before compression), more than the {_bytes(free)} free at"
                f" out = {str(out)!r}; at most about {free // per} trajectories fit: free some"
                " space or choose another out"
            )
        return
    mem = memory_bytes()
    if mem is not None and need > MEMORY_FRACTION * mem:
        fit = int(MEMORY_FRACTION * mem) // per
        raise InvalidParameterError(
            f"invalid {what}: the result's columns would need {_bytes(need)} ({per} bytes per"
            f" trajectory), more than {MEMORY_FRACTION:.0%} of the {_bytes(mem)} of memory here;"
            f" at most about {fit} trajectories fit: pass out=DIR to keep the rows on disk"
            " (evs sweep always does)"
        )


# -- inputs --


def _as_rows(name: str, value: Any, shapes: Sequence[tuple[int, ...]]) -> np.ndarray:
    """An input array of shape (N, *trail) for one of ``shapes``: float64, C-contiguous."""
    expected = " or ".join(str(("N", *t)).replace("'", "") for t in shapes)
    if isinstance(value, np.ndarray):
        if value.dtype != np.float64:
            raise ShapeError(
                f"{name} has dtype {value.dtype}, expected float64 "
                f"(use np.asarray({name}, dtype=np.float64))"
            )
        if not value.flags.c_contiguous:
            raise ShapeError(f"{name} is not C-contiguous (use np.ascontiguousarray({name}))")
        arr = value
    else:
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InvalidParameterError(
                f"invalid {name}: must be an array of real numbers of shape {expected}, "
                "or a sampler"
            ) from exc
    if arr.ndim == 0 or arr.shape[1:] not in shapes:
        raise ShapeError(f"{name} has shape {arr.shape}, expected {expected}")
    if len(arr) == 0:
        raise InvalidParameterError(f"{name} has no rows (N = 0): nothing to simulate")
    return arr  # finiteness and each row's domain: the core's, in _prepare


def _fingerprint(value: Input) -> dict[str, Any]:
    if value is None:
        return {"from": "scenario"}
    if isinstance(value, Sampler):
        return value.fingerprint()
    h = hashlib.sha256()
    h.update(str(value.shape).encode())
    h.update(value.data.cast("B"))
    return {"array": h.hexdigest(), "shape": list(value.shape)}


def _prepare(
    name: str,
    value: Any,
    kind: type[Sampler],
    shapes: Sequence[tuple[int, ...]],
    scenario: Any = None,
) -> Input:
    if isinstance(value, PoseSampler) and kind is PoseSampler:
        width = len(scenario._layout.pose)
        if value.width != width:
            raise InvalidParameterError(
                f"{name}: {type(value).__name__} draws {value.width}-value poses, "
                f"but the scenario's poses have {width} values"
                + (" (use samplers.SpatialBox for a spatial stack)" if width == 6 else "")
            )
    if (
        isinstance(value, GainSampler)
        and kind is GainSampler
        and getattr(value, "k2", None) is not None
        and len(scenario._layout.features) != 2
    ):
        raise InvalidParameterError(
            f"{name}: {type(value).__name__} with k2 draws 2 diagonal entries, but the stack "
            f"has {scenario.features} features; leave k2 out (K = k1 I) or pass an (N, k) array"
        )
    if value is None or isinstance(value, kind):
        return value
    if isinstance(value, Sampler):
        own, other = ("pose", "gain") if kind is PoseSampler else ("gain", "pose")
        raise InvalidParameterError(
            f"{name} got a {other} sampler ({type(value).__name__}); "
            f"use evs.samplers' {own} samplers"
        )
    arr = _as_rows(name, value, shapes)
    # Every row the engine would refuse, named by its index before any chunk runs (the core's
    # criteria: finite poses, rotations that do not overflow, positive-definite gains).
    check = _core.check_gain_rows if kind is GainSampler else _core.check_pose_rows
    check(scenario._core_scenario, np.require(arr, np.float64, ["C", "A"]))
    return arr


def _rows(
    value: Input,
    start: int,
    stop: int,
    seed: int,
    scenario: Scenario | StackScenario,
    default: np.ndarray,
) -> np.ndarray:
    """Rows [start, stop) of an input (an array holding exactly those rows, a sampler, None)."""
    if value is None:
        return np.ascontiguousarray(np.broadcast_to(default, (stop - start, *default.shape)))
    if isinstance(value, Sampler):
        rows = value.draw(seed, start, stop, cast(Any, scenario))  # a stack's too
        if isinstance(value, GainSampler):
            rows = scenario._sampled_gains(rows, value)
        return rows
    return value


# -- one chunk (runs on the worker: module-level, picklable) --


@dataclass(frozen=True)
class ChunkTask:
    """Rows [start, stop) of a sweep. ``poses``/``gains`` are the rows themselves (arrays) or
    a sampler that regenerates them from ``seed``; None means the scenario's own. With a
    ``sink`` (a sweep directory), the process that runs the chunk writes it there as chunk
    number ``chunk`` and returns only a `ChunkRecord`."""

    scenario: Scenario | StackScenario
    poses: Input
    gains: Input
    seed: int
    start: int
    stop: int
    workers: int | None
    chunk: int = 0
    sink: ChunkSink | None = None
    n_total: int = 0
    inputs: dict[str, Any] | None = None


@dataclass(frozen=True)
class ChunkRecord:
    """What a chunk written to a sweep directory sends back: which rows, the file's checksum,
    and the tally the summary and plots are made of (small whatever the chunk's size)."""

    chunk: int
    start: int
    stop: int
    sha256: str
    tally: Tally
    host: str


def run_chunk(task: ChunkTask, cancel: Any = None) -> dict[str, np.ndarray] | ChunkRecord:
    """Simulates one chunk; returns its columns, or writes them to ``task.sink`` and returns
    its `ChunkRecord`."""
    sc = task.scenario
    poses = _rows(task.poses, task.start, task.stop, task.seed, sc, np.asarray(sc.initial_pose))
    gains = (
        None
        if task.gains is None
        else _rows(task.gains, task.start, task.stop, task.seed, sc, sc.gain_matrix)
    )
    # Arrays shipped by Dask can arrive in unaligned or read-only buffers; the engine reads
    # aligned C-contiguous float64 (a copy only when needed).
    poses = np.require(poses, np.float64, ["C", "A"])
    gains = None if gains is None else np.require(gains, np.float64, ["C", "A"])
    if task.sink is not None:
        task.sink.check_visible()  # before the work: a worker that cannot see out says so
    engine = _batch(sc, poses, gains, task.workers, cancel, task.seed, task.start)
    m = task.stop - task.start
    default = sc._default_gain()
    gain_rows = gains if gains is not None else np.broadcast_to(default, (m, *default.shape))
    piece = {
        "index": np.arange(task.start, task.stop, dtype=np.int64),
        "initial_pose": poses,
        "gain": np.ascontiguousarray(gain_rows, dtype=np.float64),
    }
    for name, (trail, dtype, _) in column_specs(sc)[1].items():
        piece[name] = np.asarray(engine[name], dtype=dtype).reshape(m, *trail)
    if task.sink is None:
        return piece
    digest = task.sink.write(
        task.chunk,
        SweepResult(
            sc, piece, seed=task.seed, complete=False, n_total=task.n_total, inputs=task.inputs
        ),
    )
    tally = Tally.of(piece, sc.dt, sample_rate(task.n_total))
    return ChunkRecord(task.chunk, task.start, task.stop, digest, tally, socket.gethostname())


def _batch(
    sc: Scenario | StackScenario,
    poses: np.ndarray,
    gains: np.ndarray | None,
    workers: int | None,
    cancel: Any,
    seed: int = 0,
    first_index: int = 0,
) -> dict[str, np.ndarray]:
    return sc._run_batch(poses, gains, workers, cancel, seed, first_index)


def _new_token() -> Any:
    return _core.CancelToken()


# -- executors --


def _coerce_executor(executor: Any) -> tuple[cf.Executor | None, bool]:
    """(executor, owned): a Dask client becomes its `get_executor()`, which we then own."""
    if executor is None or isinstance(executor, cf.Executor):
        return executor, False
    if type(executor).__module__.split(".")[0] == "distributed" and hasattr(
        executor, "get_executor"
    ):
        # pure=False: every chunk is a distinct computation; no hashing of the task arguments.
        return executor.get_executor(pure=False), True
    raise InvalidParameterError(
        f"invalid executor = {executor!r}: must be None, a concurrent.futures.Executor "
        "(ThreadPoolExecutor, ProcessPoolExecutor, ...) or a dask.distributed.Client"
    )


def _parallelism(ex: cf.Executor) -> int:
    n = getattr(ex, "_max_workers", None)
    if isinstance(n, int) and n > 0:
        return n
    client = getattr(ex, "_client", None)
    if client is not None:
        try:
            return max(1, int(sum(client.nthreads().values())))
        except Exception:  # pragma: no cover - depends on the cluster
            pass
    return os.cpu_count() or 4


class _Interrupted(Exception):
    pass


@contextmanager
def _signals_deferred() -> Iterator[None]:
    """Holds back SIGINT and SIGTERM (where a Python handler is installed) while a finished
    chunk is stored, then delivers them to their own handlers: a Ctrl-C between writing a
    chunk's file and recording it would otherwise leave a checkpoint that holds more than the
    returned result."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signals are delivered to the main thread only
        return
    caught: list[tuple[int, Any]] = []
    previous: dict[int, Any] = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        handler = signal.getsignal(sig)
        if callable(handler):
            previous[sig] = handler
            signal.signal(sig, lambda signum, frame: caught.append((signum, frame)))
    try:
        yield
    finally:
        for restored, handler in previous.items():
            signal.signal(restored, handler)
        for signum, frame in caught[:1]:
            previous[signum](signum, frame)


def _run_tasks(
    ex: cf.Executor,
    tasks: Iterable[tuple[int, ChunkTask]],
    window: int,
    tokens: bool,
    on_done: Callable[[int, ChunkTask, Any], None],
    on_poll: Callable[[int], None],
) -> None:
    """Keeps up to ``window`` chunks in flight, handing each result to ``on_done`` as it
    finishes. Waits in short slices so Ctrl-C lands within ``POLL``; then cancels what is
    queued, cancels the running chunks through their tokens (in-process executors) and
    raises `_Interrupted`."""
    pending: dict[cf.Future[Any], tuple[int, ChunkTask, Any]] = {}
    it = iter(tasks)
    exhausted = False
    try:
        while True:
            while not exhausted and len(pending) < window:
                nxt = next(it, None)
                if nxt is None:
                    exhausted = True
                    break
                i, task = nxt
                token = _new_token() if tokens else None
                fut = ex.submit(run_chunk, task, token) if tokens else ex.submit(run_chunk, task)
                pending[fut] = (i, task, token)
            if not pending:
                return
            done, _ = cf.wait(pending, timeout=POLL, return_when=cf.FIRST_COMPLETED)
            for fut in sorted(done, key=lambda f: pending[f][0]):
                i, task, _ = pending.pop(fut)
                try:
                    cols = fut.result()
                except CheckpointError:
                    raise  # a chunk file that could not be written: the message names it
                except EvsError as exc:
                    raise type(exc)(f"trajectories [{task.start}, {task.stop}): {exc}") from exc
                with _signals_deferred():
                    on_done(i, task, cols)
            on_poll(sum(tok.completed for _, _, tok in pending.values() if tok is not None))
    except KeyboardInterrupt:
        _cancel(pending)
        raise _Interrupted from None
    except BaseException:
        _cancel(pending)
        raise


def _cancel(pending: dict[cf.Future[Any], tuple[int, ChunkTask, Any]]) -> None:
    for fut, (_, _, token) in pending.items():
        fut.cancel()
        if token is not None:
            token.cancel()
    running = [f for f, (_, _, tok) in pending.items() if tok is not None and not f.done()]
    # In-process chunks stop within ~POLL once cancelled; let them, so no Rust work outlives us.
    cf.wait(running, timeout=5.0)
    for f in running:
        if f.done() and not f.cancelled():
            f.exception()  # retrieve (CancelledError): no "never retrieved" noise


# -- the sweep --


def _int_or_none(name: str, v: Any, lo: int) -> int | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
        raise InvalidParameterError(f"invalid {name} = {v!r}: must be an integer >= {lo}")
    return int(v)


def sweep(
    scenario: Scenario | StackScenario,
    initial_poses: Any = None,
    gains: Any = None,
    *,
    seed: int = 0,
    n: int | None = None,
    workers: int | None = None,
    executor: Any = None,
    out: str | os.PathLike[str] | None = None,
    resume: bool = False,
    progress: bool = True,
    chunk_size: int | None = None,
    record: Sequence[int] | None = (),
    record_every: int = 10,
) -> SweepResult:
    """Simulates N closed loops that share ``scenario`` but start from their own initial pose
    and use their own gain; returns a `SweepResult`.

    ``initial_poses``: an (N, 3) array of (x, y, theta), a pose sampler from `evs.samplers`, or
    None (the scenario's ``initial_pose`` for every row). ``gains``: an (N, 2) array of
    diagonals, an (N, 2, 2) array of matrices, a gain sampler, or None (the scenario's gain).
    N comes from the arrays or grids, else from ``n``. Samplers draw from ``seed``.

    For an `evs.StackScenario` (docs/stacks.md): ``initial_poses`` is (N, d) (d = 3 planar,
    6 spatial; the planar samplers, or `samplers.SpatialBox`), ``gains`` (N,) scalars
    (K = k I), (N, k) diagonals or (N, k, k) matrices (an isotropic gain sampler gives
    scalars), and the result has the stack's columns (`result.column_specs`).

    ``workers``: threads per chunk (None: all cores without an executor, 1 with one).
    ``executor``: a `concurrent.futures.Executor` or a ``dask.distributed.Client`` to run the
    chunks on. ``chunk_size``: trajectories per chunk (default: `default_chunk_size`).
    ``out``: a checkpoint directory, each finished chunk written there atomically;
    ``resume=True`` continues the sweep found there (after Ctrl-C, a crash or kill -9) to the
    same result as an uninterrupted run. ``progress``: a tqdm bar. ``record``: indices whose
    decimated trajectories (every ``record_every`` steps) are kept in ``result.records``.

    Ctrl-C stops within about a second and returns the finished chunks as a result with
    ``complete=False`` (with ``out``, they are on disk too). The result is bit-identical
    whatever ``workers``, ``chunk_size`` or ``executor``.

    A realistic scenario (`Scenario.is_realistic`: sensors, calibration, timing, actuator;
    docs/realism.md) runs the real loop; trajectory i draws its noise from the stream
    ``(seed, i)``, so the same ``seed`` fixes the samplers and the noise (it must then be
    below 2**64), and row i is ``evs.simulate(..., seed=seed, index=i)`` exactly.

    Returns
    -------
    evs.SweepResult
        One row per trajectory: the inputs (``initial_pose``, ``gain``) and the outcome
        columns (``status``, ``converged``, ``convergence_time``, ``final_error``, ...;
        docs/outcomes.md), with ``summary()``, ``to_pandas()``, ``save(path)`` and plots
        (``plot_basin``). ``complete`` is False if the sweep was interrupted.

    Raises
    ------
    InvalidParameterError
        A parameter outside its domain (the message names it, and the row for a bad row of
        ``initial_poses`` or ``gains``).
    ShapeError
        ``initial_poses`` or ``gains`` of the wrong shape.
    CheckpointError
        ``out`` holds another sweep, is in use, or a file in it is damaged.

    Examples
    --------
    >>> import evs
    >>> from evs import samplers
    >>> res = evs.sweep(
    ...     evs.Scenario.paper(),
    ...     initial_poses=samplers.Annulus(radius=(1.0, 6.0), heading_spread=0.5),
    ...     n=200,
    ...     seed=0,
    ...     progress=False,
    ... )
    >>> len(res), res.status.shape
    (200, (200,))
    >>> sorted(res.summary()["status_counts"]) == sorted(evs.STATUSES)
    True
    """
    if not isinstance(scenario, (Scenario, StackScenario)):
        raise InvalidParameterError(
            f"invalid scenario = {scenario!r}: must be an evs.Scenario or an evs.StackScenario"
        )
    if isinstance(scenario, Scenario) and scenario.runs_as_stack:
        scenario = scenario.as_stack()  # interaction, adaptive gain: the stack's loop runs them
    seed = check_seed(seed)
    if scenario.is_realistic and seed > U64_MAX:
        raise InvalidParameterError(
            f"invalid seed = {seed!r}: a realistic scenario's noise needs a seed below 2**64"
        )
    n = _int_or_none("n", n, 1)
    workers = _int_or_none("workers", workers, 1)
    chunk_size = _int_or_none("chunk_size", chunk_size, 1)
    record_every = _int_or_none("record_every", record_every, 1) or 10
    if not isinstance(resume, bool):
        raise InvalidParameterError(f"invalid resume = {resume!r}: must be True or False")
    layout = scenario._layout
    pose_shapes: list[tuple[int, ...]] = [(len(layout.pose),)]
    gain_shapes = layout.gain_shapes
    poses = _prepare("initial_poses", initial_poses, PoseSampler, pose_shapes, scenario)
    gain_in = _prepare("gains", gains, GainSampler, gain_shapes, scenario)

    sizes = {
        name: (len(v) if isinstance(v, np.ndarray) else v.size)
        for name, v in (("initial_poses", poses), ("gains", gain_in))
        if v is not None and (isinstance(v, np.ndarray) or v.size is not None)
    }
    if len(set(sizes.values())) > 1:
        raise ShapeError(
            f"initial_poses has {sizes['initial_poses']} rows but gains has {sizes['gains']}:"
            " they must agree"
        )
    n_source = "n"
    if sizes:
        (fixed_name, fixed), *_ = sizes.items()
        n_source = fixed_name
        if n is not None and n != fixed:
            raise ShapeError(f"n = {n} but {fixed_name} has {fixed} rows")
        n = fixed
    elif n is None:
        raise InvalidParameterError(
            "n is required when neither initial_poses nor gains is an array or a grid"
            " (how many trajectories?)"
        )
    assert n is not None
    try:
        record = sorted({int(r) for r in (record or ())})
    except (TypeError, ValueError):
        raise InvalidParameterError(
            f"invalid record = {record!r}: must be a sequence of trajectory indices"
        ) from None
    if record and not (0 <= record[0] and record[-1] < n):
        raise InvalidParameterError(f"invalid record = {record!r}: indices must lie in [0, {n})")
    if record:
        # The recorded histories are `evs.simulate(..., every=record_every)` once the chunks are
        # done: what it would refuse for their size is refused before the first chunk runs.
        every = min(record_every, scenario.steps + 1)
        scenario._check_recording(every)

    if gain_in is None:
        gain_default = scenario._default_gain()
        gain_shape: tuple[int, ...] = gain_default.shape
    else:
        gain_shape = (
            gain_in.shape[1:]
            if isinstance(gain_in, np.ndarray)
            else scenario._sampled_gain_shape(gain_in)
        )
        gain_default = np.zeros(gain_shape)

    ck: Checkpoint | None = None
    if out is not None:
        out = _local_path(out)
        if resume and chunk_size is None and manifest_file(out) is not None:
            chunk_size = int(read_manifest(out)["sweep"]["chunk_size"])  # resume what was started
    check_fits(n, scenario, gain_shape, n_source, out, resume)
    chunk_size = chunk_size or default_chunk_size(n)
    inputs = {"initial_poses": _fingerprint(poses), "gains": _fingerprint(gain_in)}
    if out is not None:
        description = {
            "scenario": scenario.to_dict(),
            **inputs,
            "seed": seed,
            "n": n,
            "chunk_size": chunk_size,
            "gain_shape": list(gain_shape),
            "sampler_block": BLOCK,
        }
        ck = Checkpoint.open(out, description, resume)

    ranges = chunk_ranges(n, chunk_size)
    done = np.zeros(len(ranges), bool)
    # In memory: the columns. On disk: one small tally per finished chunk.
    cols = empty_columns(n, gain_shape, scenario) if ck is None else {}
    rate = sample_rate(n)
    tally = Tally(dt=scenario.dt, rate=rate)  # of the finished chunks
    try:
        if ck is not None:
            for i, piece in ck.finished(repair=True, only=TALLY_COLUMNS):
                tally.merge(Tally.of(piece, scenario.dt, rate))
                done[i] = True

        def store(i: int, result: dict[str, np.ndarray] | ChunkRecord) -> None:
            if isinstance(result, ChunkRecord):
                assert ck is not None
                ck.confirm(i, result.sha256, result.host)  # the file is where the client looks
                tally.merge(result.tally)
            else:
                a, b = ranges[i]
                for k, v in result.items():
                    cols[k][a:b] = v
            done[i] = True

        ex, owned = _coerce_executor(executor)
        in_process = ex is None or isinstance(ex, cf.ThreadPoolExecutor)
        local = ex is None
        if local:
            ex = cf.ThreadPoolExecutor(1, thread_name_prefix="evs-sweep")
        per_task_workers = workers if workers is not None or local else 1
        assert ex is not None
        todo = [i for i in range(len(ranges)) if not done[i]]
        sink = None if ck is None else ck.sink()

        def task(i: int) -> ChunkTask:
            a, b = ranges[i]
            return ChunkTask(
                scenario,
                poses[a:b] if isinstance(poses, np.ndarray) else poses,
                gain_in[a:b] if isinstance(gain_in, np.ndarray) else gain_in,
                seed,
                a,
                b,
                per_task_workers,
                chunk=i,
                sink=sink,
                n_total=n,
                inputs=inputs,
            )

        bar = _progress_bar(
            progress, n, int(sum(b - a for (a, b), d in zip(ranges, done, strict=True) if d))
        )
        finished_rows = [bar.n if bar is not None else 0]

        def on_done(i: int, _task: ChunkTask, result: Any) -> None:
            store(i, result)
            a, b = ranges[i]
            finished_rows[0] += b - a

        def on_poll(running: int) -> None:
            if bar is not None:
                bar.n = min(n, finished_rows[0] + running)
                bar.refresh()

        try:
            window = 2 if local else 2 * _parallelism(ex) + 1
            _run_tasks(ex, ((i, task(i)) for i in todo), window, in_process, on_done, on_poll)
        except _Interrupted:
            pass
        finally:
            on_poll(0)
            if bar is not None:
                bar.close()
            if local:
                ex.shutdown(wait=True, cancel_futures=True)
            elif owned:
                ex.shutdown(
                    wait=False
                )  # the Dask client's executor: cancels what is left; the client stays open
        if ck is not None and not done.all():
            # Chunks written while the sweep was being stopped are whole files: count them.
            for i in ck.chunk_numbers():
                if not done[i]:
                    try:
                        piece = ck.read_chunk(i, TALLY_COLUMNS)
                        tally.merge(Tally.of(piece, scenario.dt, rate))
                        done[i] = True
                    except CheckpointError:
                        pass  # being written or damaged: a resumed sweep sorts it out
    finally:
        if ck is not None:
            ck.close()  # the directory's lock

    complete = bool(done.all())
    if ck is not None:
        data = ChunkDataset(ck.path, scenario, gain_shape, ck.parts(np.flatnonzero(done).tolist()))
        res = SweepResult._of_dataset(
            data,
            seed=seed,
            complete=complete,
            n_total=n,
            inputs=inputs,
            tally=tally,
        )
    else:
        if not complete:
            rows = np.concatenate(
                [np.arange(a, b) for (a, b), d in zip(ranges, done, strict=True) if d]
                or [np.arange(0)]
            )
            cols = {k: v[rows] for k, v in cols.items()}
        res = SweepResult(scenario, cols, seed=seed, complete=complete, n_total=n, inputs=inputs)
    if not complete:
        where = (
            f"; finished chunks are in {str(out)!r}, continue with resume=True"
            if out is not None
            else ""
        )
        warnings.warn(
            f"sweep interrupted: returning {len(res)} of {n} trajectories (complete=False){where}",
            RuntimeWarning,
            stacklevel=2,
        )
    if record:
        picked = (
            res if ck is None else res.where(index=record).select("samples", "initial_pose", "gain")
        )
        res.records = _record(
            scenario, dict(picked.columns.items()), record, record_every, gain_in is not None, seed
        )
    return res


def _local_path(out: str | os.PathLike[str]) -> Path:
    """``out`` as an absolute path (workers may run elsewhere, in another directory); a URL
    is refused: chunks are renamed into place and the directory locked, which needs a file
    system (a shared one for a cluster)."""
    text = os.fspath(out)
    if isinstance(text, str) and "://" in text:
        from urllib.parse import urlsplit
        from urllib.request import url2pathname

        url = urlsplit(text)
        if url.scheme != "file" or url.netloc not in ("", "localhost"):
            raise InvalidParameterError(
                f"invalid out = {text!r}: evs writes sweeps to a file system path (for a Dask"
                " cluster, one that the client and every worker mount at the same place); object"
                " stores, other hosts and other fsspec URLs are not supported yet"
            )
        text = url2pathname(url.path)
    return Path(text).absolute()


def _free_bytes(out: Path) -> int | None:
    """Free bytes on the file system that holds (or will hold) ``out``; None if unknown."""
    import shutil

    where = out
    while not where.exists() and where.parent != where:
        where = where.parent
    try:
        return shutil.disk_usage(where).free
    except OSError:
        return None


def _record(
    scenario: Scenario | StackScenario,
    cols: dict[str, np.ndarray],
    record: list[int],
    every: int,
    own_gain: bool,
    seed: int,
) -> dict[int, Any]:
    """Decimated histories of a few chosen trajectories, by `evs.simulate` (a handful of calls)."""
    if not record:
        return {}
    index = cols["index"]  # increasing
    out = {}
    # A start outside the domain has no sample (a stack's row then has NaN features).
    ran = cols["samples"] > 0
    for r in record:
        j = int(np.searchsorted(index, r))
        if j == len(index) or index[j] != r or not ran[j]:
            continue  # not finished (interrupted), or a start outside the domain: nothing to record
        changes: dict[str, Any] = {"initial_pose": cols["initial_pose"][j]}
        if own_gain:
            changes["gain"] = cols["gain"][j]
        noise = (
            dict(seed=seed, index=r) if scenario.is_realistic else {}
        )  # the ideal loop takes any seed
        out[r] = simulate(scenario.replace(**changes), every=every, **noise)
    return out


def _progress_bar(progress: bool, total: int, initial: int) -> Any:
    if not progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(
        total=total, initial=initial, unit="traj", unit_scale=True, desc="evs sweep", smoothing=0.1
    )


__all__ = ["STATUSES", "ChunkRecord", "ChunkTask", "default_chunk_size", "run_chunk", "sweep"]
