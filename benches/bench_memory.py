"""Peak memory, time and disk of `evs sweep` against N, locally and on Dask.

Each run is the CLI in a fresh process, as a user runs it:

    python -m evs sweep CONFIG --out DIR --n N --no-progress [--scheduler ADDRESS]

on the `sweep` example (`evs example sweep`: the paper's scenario, starts sampled in an annulus,
log-uniform gains, so any N is a valid sweep). Modes:

    local   the CLI alone, all cores
    dask    a LocalCluster(n_workers=2, threads_per_worker=1, processes=True) started by this
            script, a fresh one per run (so each worker's peak is that run's), the CLI with
            --scheduler ADDRESS

Measured per run: wall time; CPU time (user + sys) of the client's process tree, from wait4;
the client's peak RSS (`ru_maxrss` from wait4, see `WRAPPER`) and the peak of the summed VmRSS
of the client and its descendants, polled from /proc every `--interval` s; in dask mode each
worker's peak RSS (its `VmHWM`, the kernel's high-water mark, after the run) and CPU time
(/proc/PID/stat); the bytes of every file under DIR, whatever its layout (a single
results.parquet today, a dataset of chunks once results stream to disk). DIR is deleted after
each run unless --keep; a run whose estimated output (`--bytes-per-row` x N) does not fit on the
disk of --workdir is skipped.

    python benches/bench_memory.py                       # N = 1e5, 1e6, 1e7, both modes;
                                                         # writes benches/results/memory.md
    python benches/bench_memory.py --n 100000 1000000    # other N (1e8 works, needs ~30 GB)
    python benches/bench_memory.py --modes local --out-md ''   # local only, writes nothing
    python benches/bench_memory.py --quick                 # N = 1e4, both modes, writes nothing
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import logging
import os
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import evs

from bench_simulate import machine  # benches/ is on sys.path when a bench script runs

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "memory.md"
MIB = 1024.0  # /proc and ru_maxrss count KiB

# The CLI's parent. On Linux a child's ru_maxrss also counts the RSS its parent had when it
# forked (the kernel keeps the old address space's high-water mark at exec): started by this
# script, whose Dask scheduler and imports weigh ~100 MiB and more, the CLI would report at least
# that. This small interpreter (-I -S: no site, ~10 MiB) starts the CLI, reaps it with wait4 and
# writes its ru_maxrss (KiB) to argv[1]; its exit status is the CLI's.
WRAPPER = """\
import os, subprocess, sys
p = subprocess.Popen(sys.argv[2:])
_, status, ru = os.wait4(p.pid, 0)
with open(sys.argv[1], "w") as f:
    f.write(str(ru.ru_maxrss))
sys.exit(os.waitstatus_to_exitcode(status))
"""


def status_kib(pid: int, key: str) -> int:
    """`key` (VmRSS, VmHWM) of /proc/PID/status in KiB; 0 for a process gone or a zombie."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def cpu_seconds(pid: int) -> float:
    """User + sys CPU seconds of a live process, every thread (/proc/PID/stat)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()  # after the command name, which may hold ')'
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def descendants(pid: int) -> list[int]:
    """Every live descendant of `pid` (from each thread's /proc/PID/task/TID/children)."""
    found, todo = [], [pid]
    while todo:
        p = todo.pop()
        with contextlib.suppress(OSError):
            for tid in os.listdir(f"/proc/{p}/task"):
                with contextlib.suppress(OSError), open(f"/proc/{p}/task/{tid}/children") as f:
                    kids = [int(k) for k in f.read().split()]
                    found += kids
                    todo += kids
    return found


class Poller(threading.Thread):
    """Every `interval` s: the summed VmRSS of the descendants of `root` (the client and what it
    starts, not the wrapper) and the VmRSS of each of `pids`; keeps the peaks (KiB) and a
    timeline of the client's sum."""

    def __init__(self, root: int, pids: list[int], interval: float) -> None:
        super().__init__(daemon=True)
        self.root, self.pids, self.interval = root, pids, interval
        self.done = threading.Event()
        self.tree_peak, self.tree_peak_at = 0, 0.0
        self.peaks = dict.fromkeys(pids, 0)
        self.timeline: list[tuple[float, int]] = []

    def run(self) -> None:
        t0 = time.perf_counter()
        while True:
            t = time.perf_counter() - t0
            tree = sum(status_kib(p, "VmRSS") for p in descendants(self.root))
            self.timeline.append((round(t, 2), tree))
            if tree > self.tree_peak:
                self.tree_peak, self.tree_peak_at = tree, t
            for p in self.pids:
                self.peaks[p] = max(self.peaks[p], status_kib(p, "VmRSS"))
            if self.done.wait(self.interval):
                return


def measure(
    cmd: list[str], workdir: Path, worker_pids: list[int], interval: float
) -> dict[str, Any]:
    """Runs `cmd` (the CLI) under `WRAPPER` and returns what it measured."""
    report, log = workdir / "maxrss.txt", workdir / "cli.log"
    cpu0 = [cpu_seconds(p) for p in worker_pids]
    t0 = time.perf_counter()
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-I", "-S", "-c", WRAPPER, str(report), *cmd],
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    poller = Poller(proc.pid, worker_pids, interval)
    poller.start()
    _, status, ru = os.wait4(proc.pid, 0)  # the wrapper and the CLI it reaped
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here, not by Popen
    poller.done.set()
    poller.join()
    run: dict[str, Any] = {
        "rc": proc.returncode,
        "wall_s": wall,
        "cpu_s": ru.ru_utime + ru.ru_stime,
        "client_maxrss_mib": int(report.read_text()) / MIB if report.exists() else None,
        "client_tree_peak_mib": poller.tree_peak / MIB,
        "client_tree_peak_at_s": poller.tree_peak_at,
        # The kernel's high-water mark misses nothing between polls; a worker that its nanny
        # restarted is gone by now and leaves its polled peak.
        "worker_peak_mib": [
            max(status_kib(p, "VmHWM"), poller.peaks[p]) / MIB for p in worker_pids
        ],
        "worker_cpu_s": [cpu_seconds(p) - c for p, c in zip(worker_pids, cpu0, strict=True)],
        # (t s, KiB) of the client's tree, at most ~200 points.
        "timeline": poller.timeline[:: max(1, len(poller.timeline) // 200)],
    }
    if proc.returncode != 0:
        tail = log.read_text(errors="replace").strip().splitlines()[-5:]
        run["error"] = tail[-1] if tail else f"exit status {proc.returncode}"
        print("\n".join(f"    {line}" for line in tail), file=sys.stderr)
    report.unlink(missing_ok=True)
    return run


@contextlib.contextmanager
def dask_cluster(workdir: Path) -> Iterator[tuple[str, list[int]]]:
    """A fresh LocalCluster: its scheduler's address and its two workers' pids."""
    from dask.distributed import Client, LocalCluster

    with (  # distributed is not annotated: the type: ignores
        LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,  # no fixed port: other work on this machine may hold it
            silence_logs=logging.ERROR,
            local_directory=str(workdir),
        ) as cluster,
        Client(cluster) as client,  # type: ignore[no-untyped-call]
    ):
        pids = client.run(os.getpid)  # {worker address: pid}
        yield cluster.scheduler_address, [pids[a] for a in sorted(pids)]


def dir_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def one(n: int, mode: str, config: Path, args: argparse.Namespace) -> dict[str, Any]:
    """The median wall and CPU times and the largest peaks of `args.repeats` runs."""
    runs = []
    for _ in range(args.repeats):
        out = args.workdir / f"out-{mode}-{n}"
        need, free = args.bytes_per_row * n, shutil.disk_usage(args.workdir).free
        if need > free:
            msg = f"skipped: ~{need / 1e9:.1f} GB of output, {free / 1e9:.1f} GB free"
            print(f"  N = {n:,} {mode}: {msg}", file=sys.stderr)
            return {"n": n, "mode": mode, "error": msg}
        cmd = [sys.executable, "-m", "evs", "sweep", str(config), "--out", str(out)]
        cmd += ["--n", str(n), "--no-progress"]
        if mode == "dask":
            with dask_cluster(args.workdir) as (address, pids):
                run = measure([*cmd, "--scheduler", address], args.workdir, pids, args.interval)
        else:
            run = measure(cmd, args.workdir, [], args.interval)
        run["disk_bytes"] = dir_bytes(out) if out.exists() else 0
        if not args.keep:
            shutil.rmtree(out, ignore_errors=True)
        print(
            f"  N = {n:,} {mode}: {run['wall_s']:.1f} s, client tree peak "
            f"{run['client_tree_peak_mib']:.0f} MiB"
            + (f", {run['error']}" if "error" in run else ""),
            file=sys.stderr,
        )
        runs.append(run)
        if "error" in run:
            break
    ok = [r for r in runs if "error" not in r] or runs

    def peak(key: str) -> Any:
        vals = [r[key] for r in ok if r[key] is not None]
        return max(vals) if vals else None

    return {
        "n": n,
        "mode": mode,
        "wall_s": statistics.median(r["wall_s"] for r in ok),
        "cpu_s": statistics.median(r["cpu_s"] for r in ok),
        "client_maxrss_mib": peak("client_maxrss_mib"),
        "client_tree_peak_mib": peak("client_tree_peak_mib"),
        "worker_peak_mib": [max(w) for w in zip(*(r["worker_peak_mib"] for r in ok), strict=True)],
        "worker_cpu_s": [
            statistics.median(w) for w in zip(*(r["worker_cpu_s"] for r in ok), strict=True)
        ],
        "disk_bytes": ok[-1]["disk_bytes"],
        **({"error": runs[-1]["error"]} if "error" in runs[-1] else {}),
        "runs": runs,
    }


def markdown(
    rows: list[dict[str, Any]],
    config: str,
    repeats: int,
    interval: float,
    cmd: str,
    load: tuple[float, ...],
    note: str,
) -> str:
    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# Peak memory, time and disk of `evs sweep` against N",
        "",
        f"Measured {now} by `benches/bench_memory.py`:",
        "",
        "```",
        cmd,
        "```",
        "",
        f"Each run: `python -m evs sweep {config} --out DIR --n N --no-progress` in a fresh "
        "process (dask: a fresh `LocalCluster(n_workers=2, threads_per_worker=1, "
        "processes=True)` per run and `--scheduler ADDRESS`)"
        + (f"; medians of {repeats} runs, the largest peaks" if repeats > 1 else "")
        + ".",
        "",
        *([note, ""] if note else []),
        "| N | mode | wall s | CPU s | client peak RSS MiB | client tree peak MiB (at s) "
        "| workers' peak RSS MiB | workers' CPU s | out dir MB | out B/row | rows/s |",
        "| ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        if "wall_s" not in r or "error" in r:
            lines.append(f"| {r['n']:,} | {r['mode']} | {r.get('error', '')} |" + " |" * 8)
            continue
        run = r["runs"][-1]
        workers = ", ".join(f"{w:.0f}" for w in r["worker_peak_mib"]) or "-"
        wcpu = ", ".join(f"{c:.1f}" for c in r["worker_cpu_s"]) or "-"
        maxrss = r["client_maxrss_mib"]
        lines.append(
            f"| {r['n']:,} | {r['mode']} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} "
            f"| {maxrss:.0f} | {r['client_tree_peak_mib']:.0f} "
            f"({run['client_tree_peak_at_s']:.1f}) | {workers} | {wcpu} "
            f"| {r['disk_bytes'] / 1e6:.1f} | {r['disk_bytes'] / r['n']:.0f} "
            f"| {r['n'] / r['wall_s']:,.0f} |"
        )
    # What each further row costs the client: the slope of its peak between consecutive N.
    slopes = []
    for mode in dict.fromkeys(r["mode"] for r in rows):
        ok = [r for r in rows if r["mode"] == mode and "error" not in r and "wall_s" in r]
        slopes += [
            f"{mode} {a['n']:,} → {b['n']:,}: "
            f"{(b['client_maxrss_mib'] - a['client_maxrss_mib']) * 2**20 / (b['n'] - a['n']):.0f}"
            for a, b in itertools.pairwise(ok)
        ]
    lines += [
        "",
        "- wall s: from start to exit of the CLI's process; CPU s: user + sys of the client's "
        "process tree (wait4), so in dask mode the client alone; workers' CPU s: each worker "
        "process's user + sys during the run (/proc/PID/stat).",
        "- client peak RSS: the CLI process's `ru_maxrss` (wait4), reaped by a ~10 MiB wrapper "
        "so that it does not count this script's own RSS (on Linux a child's `ru_maxrss` "
        "includes its parent's at fork). client tree peak: the largest sum of VmRSS over the "
        f"client and its descendants, polled every {interval} s, and when in the run (s after "
        "the start) it was reached.",
        "- workers' peak RSS: each Dask worker process's `VmHWM` after the run (its peak since "
        "it started, with a fresh cluster per run; the polled peak if the worker is gone).",
        "- out dir: the bytes of every file under `--out` (results, checkpoints, summary, "
        "plots), whatever the layout; out B/row: over N.",
        "- client peak growth per trajectory, bytes (the slope of client peak RSS between "
        "consecutive N): " + ("; ".join(slopes) if slopes else "one N only") + ".",
        "",
        "## Machine",
        "",
        f"- {machine()}; load average at start {', '.join(f'{x:.2f}' for x in load)}, at end "
        f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}",
        f"- Python {sys.version.split()[0]}, evs {evs.__version__}"
        + (f" (SIMD: {evs._core.simd_target()})" if hasattr(evs._core, "simd_target") else ""),
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--n",
        type=int,
        nargs="+",
        default=[100_000, 1_000_000, 10_000_000],
        help="trajectories per run (default 100000 1000000 10000000)",
    )
    p.add_argument("--modes", nargs="+", choices=["local", "dask"], default=["local", "dask"])
    p.add_argument("--config", type=Path, help="sweep TOML (default: `evs example sweep`)")
    p.add_argument("--repeats", type=int, default=1, help="runs per N and mode (default 1)")
    p.add_argument("--workdir", type=Path, help="output dirs go here (default: a tempdir in /tmp)")
    p.add_argument("--keep", action="store_true", help="keep each run's output dir")
    p.add_argument("--interval", type=float, default=0.05, help="RSS poll period, s")
    p.add_argument(
        "--bytes-per-row",
        type=float,
        default=300.0,
        help="output size estimate for the free-space check (default 300)",
    )
    p.add_argument("--out-md", default=str(RESULTS), help="markdown report ('' to write nothing)")
    p.add_argument("--out-json", help="JSON of every run (default: --out-md with .json)")
    p.add_argument("--note", default="", help="a paragraph for the report (which evs, ...)")
    p.add_argument("--quick", action="store_true", help="N = 10000, both modes, writes nothing")
    args = p.parse_args(argv)
    if args.quick:
        args.n, args.out_md = [10_000], ""
    load = os.getloadavg()
    own_workdir = args.workdir is None  # a tempdir of ours, removed at the end unless --keep
    args.workdir = Path(args.workdir or tempfile.mkdtemp(prefix="evs-membench-", dir="/tmp"))
    args.workdir.mkdir(parents=True, exist_ok=True)
    config = args.config
    if config is None:  # the shipped example, written by the CLI under test
        subprocess.run(
            [sys.executable, "-m", "evs", "example", "sweep", "--out", str(args.workdir)],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        config = args.workdir / "sweep.toml"
    print(f"workdir {args.workdir}", file=sys.stderr)
    rows = [one(n, mode, config, args) for n in args.n for mode in args.modes]
    shown_argv = list(argv if argv is not None else sys.argv[1:])
    if "--note" in shown_argv:  # the note is in the report already, not in its command line
        i = shown_argv.index("--note")
        del shown_argv[i : i + 2]
    cmd = shlex.join(["python", "benches/bench_memory.py", *shown_argv])
    shown = "CONFIG" if args.config else "sweep.toml"  # `evs example sweep` writes sweep.toml
    text = markdown(rows, shown, args.repeats, args.interval, cmd, load, args.note)
    print(text)
    if args.out_md:
        Path(args.out_md).write_text(text)
        json_path = Path(args.out_json or Path(args.out_md).with_suffix(".json"))
        json_path.write_text(json.dumps({"command": cmd, "rows": rows}, indent=1) + "\n")
        print(f"wrote {args.out_md}, {json_path}", file=sys.stderr)
    if own_workdir and not args.keep:
        shutil.rmtree(args.workdir, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
