"""What `evs.sweep` adds over the Rust batch engine it drives, side by side in one run (issue 12).

Workload: the paper's scenario (`evs.Scenario.paper()`: dt = 0.01 s, 2000 RK4 steps) for
N = 100 000 random starts and diagonal gains (benches/bench_sweep.py's: the annulus 3-8 m around
the target, the target within ±30° of the optical axis, gains uniform in [0.5, 2]), seed 0,
every outcome metric. Rows, all on every core:

    evs._core.batch_simulate      one call of the engine on the N rows (the reference)
    batch_simulate, in chunks     the engine called on evs.sweep's default chunks, one after the
                                  other, no Python in between: what the chunking alone costs
    evs.sweep                     the public API, progress=False, its default chunking
    evs.sweep, one chunk          chunk_size = N
    evs.sweep, out=DIR            checkpointing: every chunk written to Parquet and synced

Before timing, the rows are checked: every sweep row's columns are bit-identical to the engine's
and to each other, and its first rows to `evs.simulate`. Then the rows are timed round robin
(`--repeats` rounds, every other one in reverse order; load from elsewhere falls on every row
alike), and the report gives the median, best, min and max, the ratios to the engine's row of
the medians, of the best repeats and the median of the per-round ratios, the process's CPU time
against the engine's, CPU / wall (the cores a row really got) and the CPU time of the calling
thread (the Python-side work of the row; the engine runs on its own threads).

    python benches/bench_sweep_overhead.py          # 15 rounds; writes results/sweep_overhead.md
    python benches/bench_sweep_overhead.py --quick  # N = 5000, 2 rounds, writes nothing
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

import evs
from evs import _sweep
from evs.checkpoint import chunk_ranges

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import reference_models as rm  # noqa: E402
from bench_simulate import machine  # noqa: E402

RESULTS = HERE / "results" / "sweep_overhead.md"
ENGINE = "evs._core.batch_simulate"


@dataclass
class Row:
    name: str
    run: Callable[[], Any]
    note: str
    wall: list[float] = field(default_factory=list)
    cpu: list[float] = field(default_factory=list)  # process CPU seconds
    caller: list[float] = field(default_factory=list)  # the calling thread's CPU seconds


def build_rows(sc: evs.Scenario, poses: np.ndarray, gains: np.ndarray) -> list[Row]:
    core = sc._core_scenario
    n = len(poses)
    cs = _sweep.default_chunk_size(n)

    def engine() -> Any:
        return evs._core.batch_simulate(core, poses, gains, workers=None)

    def engine_chunks() -> Any:
        return [
            evs._core.batch_simulate(core, poses[a:b], gains[a:b], workers=None, first_index=a)
            for a, b in chunk_ranges(n, cs)
        ]

    def sweep(**kw: Any) -> Callable[[], Any]:
        return lambda: evs.sweep(sc, poses, gains, seed=0, progress=False, **kw)

    def checkpointed() -> Any:
        d = tempfile.mkdtemp(prefix="evs-bench-")
        try:
            return evs.sweep(sc, poses, gains, seed=0, progress=False, out=os.path.join(d, "ck"))
        finally:
            shutil.rmtree(d, ignore_errors=True)

    chunks = len(chunk_ranges(n, cs))
    return [
        Row(ENGINE, engine, "one call, workers=None"),
        Row("batch_simulate, in chunks", engine_chunks, f"{chunks} calls of {cs}, one at a time"),
        Row("evs.sweep", sweep(), f"default chunking: {chunks} chunks of {cs}"),
        Row("evs.sweep, one chunk", sweep(chunk_size=n), f"chunk_size = {n}"),
        Row("evs.sweep, out=DIR", checkpointed, "a fresh checkpoint directory per repeat"),
    ]


def columns(res: Any) -> dict[str, np.ndarray]:
    if isinstance(res, list):  # the engine's chunks
        return {k: np.concatenate([c[k] for c in res]) for k in res[0]}
    if isinstance(res, evs.SweepResult):
        return dict(res.columns)
    return dict(res)


def check(rows: list[Row], sc: evs.Scenario, poses: np.ndarray, gains: np.ndarray) -> str:
    """Every row's outcome columns bit-identical to the engine's; the first rows to
    `evs.simulate`. Returns a line for the report; raises on a difference."""
    ref = columns(rows[0].run())
    for row in rows[1:]:
        res = row.run()
        got = columns(res)
        for k, v in ref.items():
            if not np.array_equal(got[k], v, equal_nan=True):
                raise SystemExit(f"{row.name}: column {k} differs from {ENGINE}'s")
        if isinstance(res, evs.SweepResult) and not (
            np.array_equal(res.initial_pose, poses) and np.array_equal(res.gain, gains)
        ):
            raise SystemExit(f"{row.name}: its inputs differ from the arrays passed")
    k = 16
    worst = 0.0
    for i in range(k):
        tr = evs.simulate(sc.replace(initial_pose=tuple(poses[i]), gain=gains[i].tolist()))
        worst = max(worst, float(np.max(np.abs(tr.final_pose - ref["final_pose"][i]))))
    return (
        f"every row's outcome columns are bit-identical to {ENGINE}'s (and each sweep's inputs "
        f"to the arrays passed); the first {k} final poses differ from `evs.simulate`'s by at "
        f"most {worst:.1e}"
    )


def time_rows(rows: list[Row], rounds: int) -> None:
    for r in range(rounds):
        for row in rows if r % 2 == 0 else rows[::-1]:  # no row always follows the same one
            res = None
            c0, t0, u0 = time.process_time(), time.perf_counter(), time.thread_time()
            res = row.run()
            u1, t1, c1 = time.thread_time(), time.perf_counter(), time.process_time()
            row.wall.append(t1 - t0)
            row.cpu.append(c1 - c0)
            row.caller.append(u1 - u0)
            del res
        print(f"round {r + 1}/{rounds}: " + ", ".join(f"{w.wall[-1]:.3f}" for w in rows))


def markdown(rows: list[Row], n: int, rounds: int, agreement: str, load: tuple, cmd: str) -> str:
    eng = rows[0]
    med_e, best_e = statistics.median(eng.wall), min(eng.wall)
    cpu_e = statistics.median(eng.cpu)
    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# evs.sweep against the batch engine under it (issue 12)",
        "",
        f"Measured {now} by `benches/bench_sweep_overhead.py` in one process run:",
        "",
        "```",
        cmd,
        "```",
        "",
        f"Workload: `evs.Scenario.paper()` (2000 RK4 steps at dt = 0.01 s), N = {n:,} starts "
        "in the annulus 3-8 m around the target (the target within ±30° of the optical axis), "
        "diagonal gains uniform in [0.5, 2]², seed 0, every outcome metric; all cores "
        f"(`workers=None`). {rounds} interleaved rounds (round robin over the rows, every other "
        "round in reverse order).",
        "",
        "| row | median s | best s | min-max s | median / engine | best / engine "
        "| per-round ratio (median) | CPU s (median) | CPU / engine's | CPU / wall "
        "| calling thread CPU ms | notes |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for row in rows:
        med, best = statistics.median(row.wall), min(row.wall)
        paired = statistics.median(w / e for w, e in zip(row.wall, eng.wall, strict=True))
        cpu_wall = statistics.median(c / w for c, w in zip(row.cpu, row.wall, strict=True))
        cpu = statistics.median(row.cpu)
        lines.append(
            f"| {row.name} | {med:.3f} | {best:.3f} | {min(row.wall):.3f}-{max(row.wall):.3f} "
            f"| {med / med_e:.3f} | {best / best_e:.3f} | {paired:.3f} | {cpu:.3f} "
            f"| {cpu / cpu_e:.3f} | {cpu_wall:.2f} "
            f"| {1e3 * statistics.median(row.caller):.1f} | {row.note} |"
        )
    lines += [
        "",
        "- median / engine, best / engine: the row's median (best) over the engine row's median "
        "(best); per-round ratio: the median over rounds of the row's time over the engine's in "
        "the same round (load from elsewhere that lasts a round cancels out).",
        "- CPU s: the process's CPU seconds (every thread), median; CPU / engine's: over the "
        "engine row's, the work a row adds whatever the load (an idle core costs wall time, not "
        "CPU). CPU / wall: CPU seconds over wall seconds; below 2 on this 2-core machine, "
        "something else took the rest, and every row ran slower than on a quiet machine.",
        "- calling thread CPU: what the thread that called the row spent itself (input checks, "
        "the input fingerprint, storing the chunks' columns, building the result, writing "
        "checkpoints); the engine's threads are not counted.",
        f"- Agreement, checked before timing: {agreement}.",
        "",
        "## Machine",
        "",
        f"- {machine()}; load average at start {', '.join(f'{x:.2f}' for x in load)}, at end "
        f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}",
        f"- Python {sys.version.split()[0]}, evs {evs.__version__}"
        + (f" (SIMD: {evs._core.simd_target()})" if hasattr(evs._core, "simd_target") else "")
        + f", numpy {np.__version__}",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=100_000, help="trajectories (default 100000)")
    p.add_argument("--repeats", type=int, default=15, help="round-robin rounds (default 15)")
    p.add_argument("--out", default=str(RESULTS), help="markdown report ('' to write nothing)")
    p.add_argument("--quick", action="store_true", help="N = 5000, 2 rounds, writes nothing")
    args = p.parse_args(argv)
    if args.quick:
        args.n, args.repeats, args.out = 5000, 2, ""
    load = os.getloadavg()
    sc = evs.Scenario.paper()
    poses, gains = rm.sample_workload(args.n, seed=0)
    rows = build_rows(sc, poses, gains)
    agreement = check(rows, sc, poses, gains)  # also the warm-up of every row
    print(agreement)
    time_rows(rows, args.repeats)
    cmd = "python benches/bench_sweep_overhead.py" + "".join(
        f" {a}" for a in (argv if argv is not None else sys.argv[1:])
    )
    text = markdown(rows, args.n, args.repeats, agreement, load, cmd)
    print(text)
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
