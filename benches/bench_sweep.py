"""evs's batch sweep against what a user would write instead, side by side in one run.

Workload (issue 3): the paper's scenario (`evs.Scenario.paper()`: dt = 0.01 s, 2000 RK4 steps),
N random initial poses (uniform in the annulus 3-8 m around the target, the target within ±30° of
the optical axis) and diagonal gains (each entry uniform in [0.5, 2]), fixed seed, every outcome
metric computed. Implementations (benches/reference_models.py, which does not import evs):

    evs.sweep                  the public API (when it exists)
    evs._core.batch_simulate   the Rust batch engine it drives (when it exists)
    evs.simulate loop          one `evs.simulate` per trajectory, on a subset (full histories)
    numpy                      vectorized over trajectories, one RK4 loop over time, 1 core
    numba                      @njit(parallel=True), prange over trajectories, fastmath off
    ..., landmark chart        the same two in evs's own coordinates (no trigonometry in the loop)
    scipy DOP853 / RK45        solve_ivp per trajectory, on a subset, scaled to N x 2000 steps

numpy and numba integrate the world pose (x, y, θ), as the model is stated and as a user writes
it first; the "landmark chart" rows integrate (p, θ, arc) as evs does, to separate what the
choice of coordinates buys from what the engine does.

Before timing, every implementation is checked against `evs.simulate` on a common subset (final
pose to 1e-8, identical statuses, the other metrics reported), on the paper's workload and on a
stressed set where trajectories are lost, collide or fail to converge. Repeats are
interleaved (round robin over the implementations) so that load from elsewhere spreads over all
rows; medians are reported. numba's compile time is measured on a warm-up call and reported apart.

Run from the repository root (numpy's row wants OpenBLAS's core-type overrides unset; the
variables are unset for this command alone):

    env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE python benches/bench_sweep.py
    python benches/bench_sweep.py --quick          # smoke test, seconds, writes nothing
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import reference_models as rm  # noqa: E402

OPENBLAS_VARS = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")
COMPARED = (
    "final_pose",
    "final_features",
    "convergence_time",
    "path_length",
    "min_range",
    "max_abs_bearing",
    "peak_input",
)


# ---------------------------------------------------------------------------------------------
# evs, whichever entry points this build has
# ---------------------------------------------------------------------------------------------


def evs_entry_points() -> dict[str, bool]:
    import evs

    return {"sweep": hasattr(evs, "sweep"), "batch_simulate": hasattr(evs._core, "batch_simulate")}


def model_of(sc) -> rm.Model:
    return rm.Model(
        target=tuple(sc.target),
        focal_length=sc.focal_length,
        desired=tuple(sc.desired),
        dt=sc.dt,
        steps=sc.steps,
        tolerance=sc.tolerance,
        min_range=sc.min_range,
    )


def columns_of(res: Any) -> dict[str, np.ndarray]:
    """The outcome columns of a SweepResult or of batch_simulate's dict, in reference_models' names,
    with integer status codes."""
    import evs

    if isinstance(res, dict):
        cols = dict(res)
    elif hasattr(res, "columns") and isinstance(res.columns, dict):
        cols = dict(res.columns)
    else:
        cols = {k: getattr(res, k) for k in (*COMPARED, "status", "samples")}
    code = cols.get("status_code", cols.get("status"))
    code = np.asarray(code)
    if code.dtype.kind in "USO":
        code = np.array([evs.STATUSES.index(str(s)) for s in code], dtype=np.int8)
    cols["status"] = code.astype(np.int8)
    return {k: np.asarray(v) for k, v in cols.items()}


def evs_sweep(sc, poses, gains):
    import evs

    return columns_of(evs.sweep(sc, initial_poses=poses, gains=gains, seed=0, progress=False))


def evs_batch(sc, poses, gains):
    import evs

    return columns_of(evs._core.batch_simulate(sc._core_scenario, poses, gains, workers=None))


def evs_simulate_loop(sc, poses, gains):
    """What evs offered before the batch engine: one full-history simulation per trajectory."""
    import evs

    out = rm._empty_outcome(len(poses))
    for i, (p, g) in enumerate(zip(poses, gains, strict=True)):
        tr = evs.simulate(sc.replace(initial_pose=tuple(p), gain=np.asarray(g).tolist()))
        out["final_pose"][i] = tr.final_pose
        out["final_features"][i] = tr.final_features
        out["convergence_time"][i] = tr.convergence_time
        out["path_length"][i] = tr.path_length
        out["min_range"][i] = tr.min_range
        out["max_abs_bearing"][i] = tr.max_abs_bearing
        out["peak_input"][i] = tr.peak_input
        out["status"][i] = evs.STATUSES.index(tr.status)
        out["samples"][i] = len(tr)
    return out


# ---------------------------------------------------------------------------------------------
# the rows
# ---------------------------------------------------------------------------------------------


@dataclass
class Row:
    name: str
    run: Callable[[Any, np.ndarray, np.ndarray], dict[str, np.ndarray]]
    n: int  # trajectories timed (a subset for the slow ones)
    cores: str
    note: str = ""
    is_evs: bool = False
    tolerance: float = 1e-8  # on the final pose in the agreement check
    # "evs"; "landmark": evs's coordinates, written like evs.simulate's scalar loop (same
    # operations in the same order); "world": the world pose (x, y, θ)
    chart: str = "landmark"
    times: list[float] = field(default_factory=list)
    cpu: list[float] = field(default_factory=list)  # process CPU seconds per repeat

    def median(self) -> float:
        return statistics.median(self.times)

    def rate(self, steps: int) -> float:
        """Trajectory-steps per second, from the median time."""
        return self.n * steps / self.median()

    def best_rate(self, steps: int) -> float:
        """Trajectory-steps per second, from the fastest repeat (the least disturbed)."""
        return self.n * steps / min(self.times)


def build_rows(args, entry: dict[str, bool], n: int) -> list[Row]:
    import numba

    nt = numba.get_num_threads()
    ncpu = os.cpu_count() or 1
    rows: list[Row] = []
    if entry["sweep"]:
        rows.append(
            Row(
                "evs.sweep",
                evs_sweep,
                n,
                f"{ncpu} (workers=None)",
                "public API, progress=False",
                True,
                chart="evs",
            )
        )
    if entry["batch_simulate"]:
        rows.append(
            Row(
                "evs._core.batch_simulate",
                evs_batch,
                n,
                f"{ncpu} (workers=None)",
                "the Rust batch engine",
                True,
                chart="evs",
            )
        )
    placeholder = not (entry["sweep"] or entry["batch_simulate"])
    rows.append(
        Row(
            "evs.simulate loop",
            evs_simulate_loop,
            min(n, args.simulate_n),
            "1",
            f"subset of {min(n, args.simulate_n)}, full histories"
            + (" (placeholder evs row)" if placeholder else ""),
            placeholder,
            chart="evs",
        )
    )
    rows.append(
        Row(
            "numpy",
            lambda sc, P, G: rm.numpy_sweep(model_of(sc), P, G, "world"),
            n,
            "1",
            f"world pose (x, y, θ), blocks of {rm.NUMPY_BLOCK}",
            chart="world",
        )
    )
    rows.append(
        Row(
            "numba",
            lambda sc, P, G: rm.numba_sweep(model_of(sc), P, G, "world"),
            n,
            f"{nt} threads",
            "world pose (x, y, θ), prange, fastmath off",
            chart="world",
        )
    )
    rows.append(
        Row(
            "numpy, landmark chart",
            lambda sc, P, G: rm.numpy_sweep(model_of(sc), P, G, "landmark"),
            n,
            "1",
            f"evs's coordinates (p, θ, arc), blocks of {rm.NUMPY_BLOCK}",
        )
    )
    rows.append(
        Row(
            "numba, landmark chart",
            lambda sc, P, G: rm.numba_sweep(model_of(sc), P, G, "landmark"),
            n,
            f"{nt} threads",
            "evs's coordinates (p, θ, arc), prange, fastmath off",
        )
    )
    sn = min(n, args.scipy_n)
    rows.append(
        Row(
            "scipy solve_ivp DOP853",
            lambda sc, P, G: rm.scipy_sweep(model_of(sc), P, G, "DOP853", 1e-10, 1e-12),
            sn,
            "1",
            f"world pose, subset of {sn}, rtol 1e-10, atol 1e-12, scaled",
            chart="world",
        )
    )
    rows.append(
        Row(
            "scipy solve_ivp RK45",
            lambda sc, P, G: rm.scipy_sweep(model_of(sc), P, G, "RK45", 1e-8, 1e-10),
            sn,
            "1",
            f"world pose, subset of {sn}, rtol 1e-8, atol 1e-10, scaled; agrees to ~5e-8 only",
            tolerance=1e-6,
            chart="world",
        )
    )
    if args.only:
        keep = [s.strip().lower() for s in args.only.split(",")]
        rows = [r for r in rows if any(k in r.name.lower() for k in keep)]
    return rows


# ---------------------------------------------------------------------------------------------
# agreement
# ---------------------------------------------------------------------------------------------


@dataclass
class CheckSet:
    label: str
    scenario: Any
    poses: np.ndarray
    gains: np.ndarray
    pose_gated: tuple[
        str, ...
    ]  # row charts held to the final pose too (the others: to the statuses)
    charts: tuple[str, ...] = ("evs", "landmark", "world")  # row charts that take part
    description: str = ""


def check_sets(sc, poses, gains, k: int, seed: int) -> list[CheckSet]:
    """The paper's workload, and two sets where runs end early in every way the statuses name.

    * rotating gains: the paper's loop with min_range 1.5 m, full gains K = [[a, b], [−b, c]] (a, c
      in [0.02, 2], b in [−3, 3]; positive definite) from headings within ±60°. The feature error
      oscillates, so the range dips below min_range (collisions) and slow gains do not converge:
      events of the continuous loop, which every integrator sees. Its sensitivity lets RK4's
      truncation error in the world pose grow to ~1e-5, so world-pose rows are held to the statuses
      here.
    * large steps: dt = 0.9 s, min_range 1.5 m, diagonal gains in [0.3, 3.6], headings ±60°: RK4
      itself goes unstable and loses the target. Those events belong to the discretisation in
      evs's coordinates, so the world-pose rows sit it out; and the unstable runs amplify
      round-off by ~1e13, so only the rows that repeat evs.simulate's operations in order (the
      landmark-chart references) are held to the final pose, evs's batch engine (SIMD lanes, its
      own operation order, fused multiply-adds) to the statuses."""
    rng = np.random.default_rng(seed)
    n = 4 * k
    rp, _ = rm.sample_workload(n, seed, target=sc.target, heading_spread_deg=60)
    a, c, b = rng.uniform(0.02, 2, n), rng.uniform(0.02, 2, n), rng.uniform(-3, 3, n)
    rg = np.ascontiguousarray(np.stack([np.stack([a, b], 1), np.stack([-b, c], 1)], 1))
    lp, lg = rm.sample_workload(
        n, seed + 1, target=sc.target, heading_spread_deg=60, gain_low=0.3, gain_high=3.6
    )
    return [
        CheckSet(
            f"paper, first {k}",
            sc,
            poses[:k],
            gains[:k],
            ("evs", "landmark", "world"),
            description="the timed workload's first trajectories; every row held to the final pose",
        ),
        CheckSet(
            f"rotating gains, {n}",
            sc.replace(min_range=1.5),
            rp,
            rg,
            ("evs", "landmark"),
            description="min_range 1.5 m, K = [[a, b], [−b, c]], a, c in [0.02, 2], b in [−3, 3], "
            "headings ±60°; world-pose rows held to the statuses",
        ),
        CheckSet(
            f"large steps, {n}",
            sc.replace(dt=0.9, duration=45.0, min_range=1.5),
            lp,
            lg,
            ("landmark",),
            charts=("evs", "landmark"),
            description="dt 0.9 s (RK4 unstable), min_range 1.5 m, diagonal gains in [0.3, 3.6], "
            "headings ±60°; no world-pose rows; evs's batch engine held to the statuses "
            "(round-off amplified ~1e13)",
        ),
    ]


def compare(ref: dict[str, np.ndarray], got: dict[str, np.ndarray]) -> dict[str, float]:
    d: dict[str, float] = {}
    for k in COMPARED:
        a, b = np.asarray(ref[k], float), np.asarray(got[k], float)
        both_nan = np.isnan(a) & np.isnan(b)
        diff = np.where(both_nan, 0.0, np.abs(a - b))
        d[k] = float(np.max(diff)) if diff.size else 0.0
    d["status_mismatches"] = int(np.sum(ref["status"] != got["status"]))
    ran = np.isin(ref["status"], (rm.CONVERGED, rm.NOT_CONVERGED))
    fp = np.abs(np.asarray(ref["final_pose"], float) - np.asarray(got["final_pose"], float))
    d["final_pose_ran_to_end"] = float(np.max(fp[ran])) if ran.any() else 0.0
    return d


def agreement(rows: list[Row], cs: CheckSet) -> tuple[list[dict], dict[str, int]]:
    """Runs every row on the set and compares with the evs.simulate loop (the reference)."""
    ref = evs_simulate_loop(cs.scenario, cs.poses, cs.gains)
    counts = {rm.STATUSES[c]: int(np.sum(ref["status"] == c)) for c in range(5)}
    report = []
    for r in rows:
        if r.name == "evs.simulate loop" or r.chart not in cs.charts:
            continue
        d = compare(ref, r.run(cs.scenario, cs.poses, cs.gains))
        d["row"], d["set"] = r.name, cs.label
        gate = r.chart in cs.pose_gated
        d["tolerance"] = r.tolerance if gate else None
        d["ok"] = bool((not gate or d["final_pose"] <= r.tolerance) and d["status_mismatches"] == 0)
        report.append(d)
    return report, counts


# ---------------------------------------------------------------------------------------------
# memory: one fresh process per N
# ---------------------------------------------------------------------------------------------


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _status_kib(key: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return float(line.split()[1])
    return float("nan")


def current_rss_mib() -> float:
    return _status_kib("VmRSS") / 1024.0


def memory_child(n: int, impl: str, seed: int) -> None:
    """Prints one JSON line: resident memory before the sweep of n trajectories and its peaks.

    Peaks are read from the kernel's high-water mark `VmHWM`, which starts afresh at exec. (On Linux
    `ru_maxrss` of a process also counts the RSS its parent had when it forked: run from this
    bench, that is the bench's own size. It is recorded too; it is right when run from a shell.)"""
    import evs

    sc = evs.Scenario.paper()
    run = (
        (lambda P, G: evs.sweep(sc, initial_poses=P, gains=G, seed=0, progress=False))
        if impl == "sweep"
        else (lambda P, G: evs._core.batch_simulate(sc._core_scenario, P, G, workers=None))
    )
    poses, gains = rm.sample_workload(n, seed, target=sc.target)
    run(poses[:8], gains[:8])  # lazy imports and thread pools are not the sweep's memory
    gc.collect()
    setup_peak = _status_kib("VmHWM") / 1024.0
    try:  # reset the high-water mark so that it measures the call alone
        Path("/proc/self/clear_refs").write_text("5")
        reset = True
    except OSError:
        reset = False
    before = current_rss_mib()
    t = time.perf_counter()
    res = run(poses, gains)
    elapsed = time.perf_counter() - t
    call_peak = _status_kib("VmHWM") / 1024.0 if reset else float("nan")
    cols = columns_of(res)
    result_mib = sum(np.asarray(v).nbytes for v in cols.values()) / 2**20
    print(
        json.dumps(
            {
                "n": n,
                "impl": impl,
                "rss_before_mib": before,
                "setup_peak_mib": setup_peak,
                "call_peak_mib": call_peak,
                "peak_rss_mib": max(setup_peak, call_peak),
                "ru_maxrss_mib": peak_rss_mib(),
                "inputs_mib": (poses.nbytes + gains.nbytes) / 2**20,
                "result_mib": result_mib,
                "seconds": elapsed,
                "converged": float(np.mean(cols["status"] == 0)),
            }
        )
    )


def cli_child(argv: list[str]) -> None:
    """`evs sweep ARGV` in this process, then one JSON line with its peak RSS (`VmHWM`)."""
    from evs.cli import main as evs_main

    rc = evs_main(argv)
    print(json.dumps({"rc": rc, "peak_rss_mib": _status_kib("VmHWM") / 1024.0}))


def memory_table(ns: list[int], impl: str, seed: int) -> list[dict]:
    rows = []
    for n in ns:
        cmd = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--memory-child",
            str(n),
            "--memory-impl",
            impl,
            "--seed",
            str(seed),
        ]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        m = rows[-1]
        print(
            f"  memory N={n:>9,}: peak RSS {m['peak_rss_mib']:.0f} MiB, "
            f"RSS before the call {m['rss_before_mib']:.0f} MiB, "
            f"peak during the call {m['call_peak_mib']:.0f} MiB, {m['seconds']:.1f} s",
            flush=True,
        )
    return rows


def time_cli(n: int, config: str = "sweep_bench.toml") -> dict[str, Any]:
    """Wall time, CPU time and peak RSS of `evs sweep benches/CONFIG --n n` in a fresh process
    (startup, sampling, simulation, Parquet, summary and plots: `evs.cli.main`, which the `evs`
    script runs, called by `--cli-child` so that the child can report its own `VmHWM`)."""
    import shutil
    import tempfile

    out = Path(tempfile.mkdtemp(prefix="evs-bench-cli-"))
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--cli-child",
        "sweep",
        str(HERE / config),
        "--out",
        str(out / "run"),
        "--n",
        str(n),
        "--no-progress",
    ]
    try:
        c0, t = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        elapsed, c1 = time.perf_counter() - t, resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            raise RuntimeError(
                f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}"
            )
    finally:
        shutil.rmtree(out, ignore_errors=True)
    peak = json.loads(proc.stdout.strip().splitlines()[-1])["peak_rss_mib"]
    cpu = c1.ru_utime + c1.ru_stime - c0.ru_utime - c0.ru_stime
    command = f"evs sweep benches/{config} --out DIR --n {n} --no-progress"
    print(f"  cli: {command}: {elapsed:.1f} s wall, {cpu:.1f} s CPU", flush=True)
    return {
        "n": n,
        "seconds": elapsed,
        "cpu_seconds": cpu,
        "command": command,
        "peak_children_rss_mib": peak,
        "stdout_tail": proc.stdout.strip().splitlines()[-4:-1],
    }


# ---------------------------------------------------------------------------------------------
# environment
# ---------------------------------------------------------------------------------------------


def environment() -> dict[str, Any]:
    import numba
    import scipy

    import evs

    env: dict[str, Any] = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "evs": evs.__version__,
        "numpy": np.__version__,
        "numba": numba.__version__,
        "scipy": scipy.__version__,
        "numba_threads": numba.get_num_threads(),
        "openblas_env": {v: os.environ.get(v) for v in OPENBLAS_VARS},
        "loadavg_start": os.getloadavg(),
    }
    if hasattr(evs._core, "simd_target"):
        env["evs_simd_target"] = evs._core.simd_target()
    try:
        from threadpoolctl import threadpool_info

        env["blas"] = [
            f"{i.get('internal_api')} {i.get('version')} ({i.get('architecture')}), "
            f"{i.get('num_threads')} threads"
            for i in threadpool_info()
        ]
    except ImportError:
        env["blas"] = ["threadpoolctl not installed"]
    return env


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


# ---------------------------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------------------------


def fmt_rate(r: float) -> str:
    return f"{r / 1e6:,.2f} M" if r >= 1e5 else f"{r / 1e3:,.1f} k"


def markdown(res: dict[str, Any]) -> str:
    steps, n = res["steps"], res["n"]
    lines = [
        "# Sweep throughput: evs against numpy, numba and scipy",
        "",
        f"Measured {res['date']} by `benches/bench_sweep.py` in one process run:",
        "",
        "```",
        res["command"],
        "```",
        "",
        f"Workload: `evs.Scenario.paper()` (target (6, 3) m, s* = (0, 2 m), lambda = 1, "
        f"dt = {res['dt']} s, {steps} RK4 steps), N = {n:,} trajectories, initial positions "
        "uniform in the annulus 3-8 m around the target, heading with the target within ±30° of "
        f"the optical axis, diagonal gains uniform in [0.5, 2]², seed {res['seed']}; all outcome "
        "metrics. Throughput is trajectory-steps per second, "
        f"trajectories × {steps} / median wall time of {res['repeats']} interleaved repeats.",
        "",
        "| implementation | trajectories timed | cores | median s | min s | max s | CPU / wall "
        "| trajectory-steps/s (median) | best repeat | notes |",
        "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for r in res["rows"]:
        util = statistics.median(c / t for c, t in zip(r["cpu"], r["times"], strict=True))
        lines.append(
            f"| {r['name']} | {r['n']:,} | {r['cores']} | {r['median']:.3f} "
            f"| {min(r['times']):.3f} | {max(r['times']):.3f} | {util:.2f} | {fmt_rate(r['rate'])} "
            f"| {fmt_rate(r['best_rate'])} | {r['note']} |"
        )
    lines += [
        "",
        "CPU / wall: the process's CPU seconds over wall seconds (median over repeats), i.e. the "
        "cores a row actually got; below its core count, something else on the machine took the "
        "rest.",
    ]
    starved = []
    for r in res["rows"]:
        want = int(r["cores"].split()[0])
        got = [c / t for c, t in zip(r["cpu"], r["times"], strict=True)]
        short = sum(g < 0.9 * want for g in got)
        if short:
            starved.append(
                f"{r['name']} ({short} of {len(got)} repeats, as low as {min(got):.2f} of {want})"
            )
    if starved:
        lines += [
            "",
            "Repeats that got fewer cores than they use: "
            + "; ".join(starved)
            + ". Their medians are "
            "slower than on a quiet machine; the best-repeat column is the closer estimate there.",
        ]
    lines += [
        "",
        f"Ratios of throughput, {res['evs_row']} over each: of the medians, and of the best "
        "repeats (interference from elsewhere only ever slows a run down, so the best repeat is "
        "the least disturbed one):",
        "",
        "| ratio | medians | best repeats |",
        "| --- | ---: | ---: |",
    ]
    for k, v in res["ratios"].items():
        lines.append(f"| {k} | {v:,.1f}x | {res['best_ratios'][k]:,.1f}x |")
    lines += [
        "",
        "numba compile time (first call on 4 trajectories, excluded above): "
        + ", ".join(f"{k} {v:.1f} s" for k, v in res["numba_compile_s"].items())
        + ".",
        "",
    ]
    lines += (
        [
            "## Agreement (checked before timing)",
            "",
            "Each implementation against `evs.simulate` (one call per trajectory) on the same "
            "trajectories; max absolute differences; the bench stops if a final pose differs by "
            "more than the row's tolerance (where it has one) or a status differs. The "
            "landmark-chart rows repeat evs.simulate's operations in order and match it to the "
            "bit. Rows integrating the world pose differ from it by RK4's truncation error (~1e-9 "
            "on the paper's workload) and are held to the final pose there, to the statuses "
            "elsewhere. Path lengths differ by design: evs integrates the arc length, the "
            "world-pose rows sum chords between samples (~1e-5 apart). Sets:",
            "",
        ]
        + [
            f"- {c['label']}: {c['description']}; statuses {c['statuses']}"
            for c in res["check_sets"]
        ]
        + [
            "",
            "| set | implementation | final pose | ran to the end | tolerance | final s "
            "| convergence time | path length | min range | max abs bearing | peak abs u "
            "| status mismatches |",
            "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
    )
    for d in res["agreement"]:
        gate = "statuses only" if d["tolerance"] is None else f"{d['tolerance']:.0e}"
        lines.append(
            f"| {d['set']} | {d['row']} | {d['final_pose']:.1e} "
            f"| {d['final_pose_ran_to_end']:.1e} | {gate} | {d['final_features']:.1e} "
            f"| {d['convergence_time']:.1e} | {d['path_length']:.1e} | {d['min_range']:.1e} "
            f"| {d['max_abs_bearing']:.1e} | {d['peak_input']:.1e} | {d['status_mismatches']} |"
        )
    if res.get("full_agreement"):
        lines += [
            "",
            f"On the timed N = {n:,} runs, max |final pose difference| against "
            f"{res['full_agreement_base']}: "
            + ", ".join(f"{k} {v:.1e}" for k, v in res["full_agreement"].items())
            + ".",
        ]
    if res.get("cli"):
        c = res["cli"]
        lines += [
            "",
            "## The CLI",
            "",
            f"`{c['command']}` (the same workload, drawn by evs's samplers from seed 0; a fresh "
            "process: startup, sampling, simulation, Parquet, summary, plots): "
            f"**{c['seconds']:.1f} s** wall, "
            f"{c['n'] * res['steps'] / c['seconds'] / 1e6:,.1f} M trajectory-steps/s end to end, "
            f"peak RSS {c['peak_children_rss_mib']:.0f} MiB.",
        ]
    if res.get("memory"):
        lines += [
            "",
            f"## Peak memory of {res['memory_impl']} against N",
            "",
            "Each N in a fresh process (`bench_sweep.py --memory-child N`), after a warm-up call "
            "on 8 trajectories. RSS before: `VmRSS` just before the call (interpreter, evs and "
            "its imports, numpy, the inputs). Call peak: the kernel's high-water mark `VmHWM` "
            "after the call, reset just before it (`/proc/self/clear_refs`); growth = call peak "
            "− RSS before, what the call added at its worst. Process peak: the larger of the "
            "high-water marks "
            "before and during the call, the process's peak RSS since it started. "
            "(`resource.getrusage(RUSAGE_SELF).ru_maxrss` gives the same when the child is started "
            "from a shell, but on Linux it also counts the RSS of the parent at fork, here the "
            "bench's own, so the bench reads `VmHWM`.)",
            "",
            "| N | inputs MiB | result columns MiB | RSS before MiB | call peak MiB | growth MiB "
            "| bytes / trajectory | process peak RSS MiB | seconds |",
            "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
        for m in res["memory"]:
            growth = m["call_peak_mib"] - m["rss_before_mib"]
            lines.append(
                f"| {m['n']:,} | {m['inputs_mib']:.1f} | {m['result_mib']:.1f} "
                f"| {m['rss_before_mib']:.0f} | {m['call_peak_mib']:.0f} | {growth:.1f} "
                f"| {growth * 2**20 / m['n']:.0f} | {m['peak_rss_mib']:.0f} | {m['seconds']:.1f} |"
            )
    env = res["env"]
    lines += [
        "",
        "## Machine",
        "",
        f"- {env['cpu']}, {env['cores']} cores ({env['machine']}); load average at start "
        f"{', '.join(f'{x:.2f}' for x in env['loadavg_start'])}, at end "
        f"{', '.join(f'{x:.2f}' for x in res['loadavg_end'])}",
        f"- Python {env['python']}, evs {env['evs']}"
        + (f" (SIMD: {env['evs_simd_target']})" if "evs_simd_target" in env else "")
        + f", numpy {env['numpy']}, numba {env['numba']} ({env['numba_threads']} threads), "
        f"scipy {env['scipy']}",
        f"- OpenBLAS overrides in this process: {env['openblas_env']}; "
        f"BLAS: {'; '.join(env['blas'])}",
        "- numpy and scipy run on one core (elementwise ufuncs, one solve_ivp at a time); numba "
        "and evs on all.",
        "",
    ]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# main
# ---------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--quick",
        action="store_true",
        help="small N, one repeat, small memory table; writes nothing unless --out",
    )
    p.add_argument("--n", type=int, default=100_000, help="trajectories (default 100000)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--scipy-n", type=int, default=200, help="trajectories for the scipy rows (default 200)"
    )
    p.add_argument(
        "--simulate-n",
        type=int,
        default=2000,
        help="trajectories for the evs.simulate loop (default 2000)",
    )
    p.add_argument(
        "--check-n", type=int, default=64, help="trajectories in the agreement check (default 64)"
    )
    p.add_argument(
        "--memory",
        default="10000,100000,1000000",
        help="N values for the memory table ('' to skip)",
    )
    p.add_argument(
        "--cli-n",
        type=int,
        default=1_000_000,
        help="N for timing `evs sweep` from the CLI (0: skip)",
    )
    p.add_argument("--only", default="", help="comma-separated substrings of row names to run")
    p.add_argument(
        "--out",
        default=None,
        help="markdown report (default benches/results/sweep.md; none with --quick)",
    )
    p.add_argument(
        "--render",
        metavar="JSON",
        help="rewrite the markdown report from a results JSON, run nothing",
    )
    p.add_argument("--memory-child", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--cli-child", nargs=argparse.REMAINDER, default=None, help=argparse.SUPPRESS)
    p.add_argument("--memory-impl", default="sweep", help=argparse.SUPPRESS)
    args = p.parse_args(argv)

    if args.render:
        res = json.loads(Path(args.render).read_text())
        target = Path(args.out) if args.out else Path(args.render).with_suffix(".md")
        target.write_text(markdown(res))
        print(f"wrote {target}")
        return 0
    if args.cli_child is not None:
        cli_child(args.cli_child)
        return 0
    if args.memory_child is not None:
        memory_child(args.memory_child, args.memory_impl, args.seed)
        return 0

    if args.quick:
        args.n, args.repeats, args.scipy_n, args.simulate_n, args.check_n = (
            min(args.n, 1000),
            1,
            5,
            100,
            16,
        )
        if args.memory == p.get_default("memory"):
            args.memory = "1000,10000"
        if args.cli_n == p.get_default("cli_n"):
            args.cli_n = 10_000
    out_path = (
        Path(args.out) if args.out else (None if args.quick else HERE / "results" / "sweep.md")
    )

    import evs

    for v in OPENBLAS_VARS:
        if os.environ.get(v) is not None:
            print(
                f"warning: {v}={os.environ[v]} is set; numpy may run a slower kernel. "
                f"Run with: env -u {' -u '.join(OPENBLAS_VARS)} python {' '.join(sys.argv)}",
                file=sys.stderr,
            )
    env = environment()
    entry = evs_entry_points()
    print(
        f"evs {env['evs']}: sweep={entry['sweep']} batch_simulate={entry['batch_simulate']}; "
        f"numpy {env['numpy']}, numba {env['numba']} ({env['numba_threads']} threads), "
        f"scipy {env['scipy']}; "
        f"BLAS {env['blas']}; OpenBLAS env {env['openblas_env']}",
        flush=True,
    )

    sc = evs.Scenario.paper()
    steps = sc.steps
    poses, gains = rm.sample_workload(args.n, args.seed, target=sc.target)
    rows = build_rows(args, entry, args.n)

    # Warm-up: numba's compile time (reported apart), evs's thread pool.
    numba_compile = {}
    for chart in rm.CHARTS:
        t = time.perf_counter()
        rm.numba_sweep(model_of(sc), poses[:4], gains[:4], chart)
        numba_compile[chart] = time.perf_counter() - t
    print(f"numba compile (first call, N=4): {numba_compile}", flush=True)
    for r in rows:
        if r.is_evs or r.name == "numpy":
            r.run(sc, poses[:8], gains[:8])

    # Agreement before any timing.
    k = min(args.check_n, args.n)
    report, check_info = [], []
    for cs in check_sets(sc, poses, gains, k, args.seed + 1):
        rep, counts = agreement(rows, cs)
        report += rep
        check_info.append({"label": cs.label, "description": cs.description, "statuses": counts})
        print(
            f"check set [{cs.label}] ({cs.description}): statuses by evs.simulate {counts}",
            flush=True,
        )
    for d in report:
        print(
            f"  agree [{d['set']}] {d['row']:<26} final pose {d['final_pose']:.1e} (ran to the end "
            f"{d['final_pose_ran_to_end']:.1e}, gate {d['tolerance']})  "
            f"statuses differ {d['status_mismatches']}  "
            f"{'ok' if d['ok'] else 'FAIL'}",
            flush=True,
        )
    if not all(d["ok"] for d in report):
        print("implementations disagree; not reporting speeds", file=sys.stderr)
        return 1

    # Timing, round robin.
    outputs: dict[str, dict] = {}
    for rep in range(args.repeats):
        for r in rows:
            P, G = poses[: r.n], gains[: r.n]
            gc.collect()
            c, t = time.process_time(), time.perf_counter()
            o = r.run(sc, P, G)
            r.times.append(time.perf_counter() - t)
            r.cpu.append(time.process_time() - c)
            if rep == 0 and r.n == args.n:
                outputs[r.name] = {"final_pose": o["final_pose"], "status": o["status"]}
            print(
                f"  repeat {rep + 1}/{args.repeats} {r.name:<26} {r.times[-1]:8.3f} s  "
                f"{fmt_rate(r.n * steps / r.times[-1])} trajectory-steps/s  "
                f"(CPU {r.cpu[-1] / r.times[-1]:.2f} cores, "
                f"load {os.getloadavg()[0]:.2f})",
                flush=True,
            )

    full_agreement = {}
    base_name = (
        "numba, landmark chart" if "numba, landmark chart" in outputs else next(iter(outputs), None)
    )
    if base_name is not None:
        base = outputs[base_name]["final_pose"]
        for name, o in outputs.items():
            if name != base_name:
                full_agreement[name] = float(np.max(np.abs(o["final_pose"] - base)))

    by_name = {r.name: r for r in rows}
    evs_row = next((r for r in rows if r.is_evs), None)
    ratios, best_ratios = {}, {}
    if evs_row is not None:
        others = [
            "numpy",
            "numba",
            "numpy, landmark chart",
            "numba, landmark chart",
            "scipy solve_ivp DOP853",
            "scipy solve_ivp RK45",
            "evs.simulate loop",
        ]
        if evs_row.name == "evs.sweep":
            others.append("evs._core.batch_simulate")
        for other in others:
            if other in by_name and other != evs_row.name:
                ratios[f"{evs_row.name} / {other}"] = evs_row.rate(steps) / by_name[other].rate(
                    steps
                )
                best_ratios[f"{evs_row.name} / {other}"] = evs_row.best_rate(steps) / by_name[
                    other
                ].best_rate(steps)

    print()
    for r in rows:
        print(
            f"{r.name:<26} N={r.n:>8,}  median {r.median():8.3f} s  "
            f"{fmt_rate(r.rate(steps)):>10} trajectory-steps/s  {r.note}"
        )
    for k_, v in ratios.items():
        print(f"{k_:<48} {v:8.1f}x   (best-of: {best_ratios[k_]:.1f}x)")
    if full_agreement:
        print(
            f"full-N final pose vs {base_name}: "
            + ", ".join(f"{k_} {v:.1e}" for k_, v in full_agreement.items())
        )

    cli = time_cli(args.cli_n) if args.cli_n > 0 and hasattr(evs, "sweep") else None
    memory = []
    memory_impl = (
        "evs.sweep"
        if entry["sweep"]
        else "evs._core.batch_simulate"
        if entry["batch_simulate"]
        else None
    )
    if args.memory and memory_impl:
        ns = [int(float(x)) for x in args.memory.split(",") if x.strip()]
        memory = memory_table(ns, "sweep" if entry["sweep"] else "batch", args.seed)
    elif args.memory:
        print(
            "memory table skipped: neither evs.sweep nor evs._core.batch_simulate exists "
            "in this build"
        )

    res = {
        "cli": cli,
        "date": time.strftime("%Y-%m-%d %H:%M %Z"),
        "command": " ".join(_command_line()),
        "n": args.n,
        "steps": steps,
        "dt": sc.dt,
        "seed": args.seed,
        "repeats": args.repeats,
        "rows": [
            {
                "name": r.name,
                "n": r.n,
                "cores": r.cores,
                "note": r.note,
                "times": r.times,
                "cpu": r.cpu,
                "median": r.median(),
                "rate": r.rate(steps),
                "best_rate": r.best_rate(steps),
            }
            for r in rows
        ],
        "evs_row": evs_row.name if evs_row else None,
        "ratios": ratios,
        "best_ratios": best_ratios,
        "numba_compile_s": numba_compile,
        "agreement": report,
        "check_sets": check_info,
        "full_agreement": full_agreement,
        "full_agreement_base": base_name,
        "memory": memory,
        "memory_impl": memory_impl,
        "env": env,
        "loadavg_end": os.getloadavg(),
    }
    if out_path is not None:
        out_path.parent.mkdir(parents=True, exist_ok=True)
        out_path.write_text(markdown(res))
        out_path.with_suffix(".json").write_text(json.dumps(res, indent=1, default=str) + "\n")
        print(f"wrote {out_path} and {out_path.with_suffix('.json')}")
    return 0


def _command_line() -> list[str]:
    unset = [f"-u {v}" for v in OPENBLAS_VARS if v not in os.environ]
    prefix = ["env", *unset] if len(unset) == len(OPENBLAS_VARS) else []
    return [*prefix, "python", "benches/bench_sweep.py", *sys.argv[1:]]


if __name__ == "__main__":
    raise SystemExit(main())
