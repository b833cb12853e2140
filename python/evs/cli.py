"""The ``evs`` command line: ``evs paper --out DIR``, ``evs sweep CONFIG.toml --out DIR``, the
analyses ``evs basin | sensitivity | tune | compare CONFIG.toml --out DIR`` and
``evs example NAME --out DIR`` (also as ``python -m evs ...``)."""

from __future__ import annotations

import argparse
import shlex
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes


def _paper(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .scenario import Scenario
    from .trajectory import simulate

    sc = Scenario.paper()
    tr = simulate(sc)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig5, fig6 = tr.plot()
    fig5.suptitle("Figure 5: control inputs and controlled sensor features")
    fig6.suptitle("Figure 6: target in the body frame, robot in the global frame")
    paths = [out / "figure5.png", out / "figure6.png"]
    fig5.savefig(paths[0], dpi=args.dpi)
    fig6.savefig(paths[1], dpi=args.dpi)
    plt.close("all")

    x, y, th = tr.final_pose
    g, d = tr.final_features
    eg, ed = tr.final_error
    print(f"evs paper: {sc}")
    print(
        f"status: {tr.status} after {tr.t[-1]:g} s ({len(tr)} samples), "
        f"convergence time {tr.convergence_time:.3f} s"
    )
    print(
        f"final pose:     x = {x:.6f} m, y = {y:.6f} m, "
        f"theta = {th:.6f} rad ({np.degrees(th):.3f} deg)"
    )
    print(
        f"final features: gamma = {g:.3e} (= {tr.bearing_pixels()[-1]:.3e} px), delta = {d:.9f} m"
    )
    print(f"final errors:   gamma - gamma* = {eg:.3e}, delta - delta* = {ed:.3e} m")
    for p in paths:
        print(f"wrote {p}")
    return 0


#: Where `evs sweep` keeps the sweep's rows in --out: the checkpoint and the result, one
#: partitioned Parquet dataset (`SweepResult.load(OUT / "results")`).
RESULTS_DIR = "results"
#: Where earlier versions kept the checkpoint (beside a copy of it, results.parquet).
LEGACY_CHECKPOINT_DIR = "checkpoint"
#: What `evs sweep` writes into --out, besides the results directory (results.parquet: by
#: earlier versions).
SWEEP_OUTPUTS = (
    "results.parquet",
    "summary.json",
    "basin.png",
    "convergence_time.png",
    "success_vs_gain.png",
)


#: The analyses' verbs (docs/analyses.md) and what each does.
ANALYSIS_COMMANDS = {
    "basin": "basin of attraction of one law and gain in two pose coordinates",
    "sensitivity": "Sobol indices of an outcome with respect to chosen inputs (SALib)",
    "tune": "gain design with Optuna, checked against the scenario's gain on fresh starts",
    "compare": "the same starts under several laws or stacks, side by side",
}


def _raise_keyboard_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _resume_command(args: argparse.Namespace) -> str:
    """The command that continues the interrupted `evs sweep` of `args`: the same config, out
    and overrides, plus --resume (a resume with another n, seed or chunk size is refused)."""
    argv = ["evs", "sweep", str(args.config), "--out", str(args.out)]
    overrides = {
        "--n": args.n,
        "--seed": args.seed,
        "--workers": args.workers,
        "--chunk-size": args.chunk_size,
        "--scheduler": args.scheduler,
    }
    for flag, value in overrides.items():
        if value is not None:
            argv += [flag, str(value)]
    if args.no_progress:
        argv.append("--no-progress")
    return shlex.join([*argv, "--resume"])


def _sweep(args: argparse.Namespace) -> int:
    import warnings

    from . import sweep_config
    from ._files import to_json
    from ._sweep import sweep
    from .errors import EvsError, InvalidParameterError

    cfg = sweep_config.load(args.config)
    if args.n is not None:
        cfg.n = args.n
    if args.seed is not None:
        cfg.seed = args.seed
    if args.workers is not None:
        cfg.workers = args.workers
    if args.chunk_size is not None:
        cfg.chunk_size = args.chunk_size
    out = Path(args.out)
    data = out / RESULTS_DIR
    if args.resume and not data.exists() and (out / LEGACY_CHECKPOINT_DIR).is_dir():
        data = out / LEGACY_CHECKPOINT_DIR  # a sweep started by an earlier version
    existing = [f for f in SWEEP_OUTPUTS if (out / f).exists()]
    if existing and not args.resume:
        raise InvalidParameterError(
            f"--out {out} already holds sweep outputs ({', '.join(existing)}); pass --resume to "
            "continue or redo that sweep, or choose another directory (nothing was overwritten)"
        )

    client = None
    if args.scheduler:
        try:
            from dask.distributed import Client
        except ImportError as exc:
            raise EvsError("--scheduler needs Dask: pip install 'evs[dask]'") from exc
        try:
            # distributed's Client is not annotated.
            client = Client(args.scheduler, timeout=args.scheduler_timeout)  # type: ignore[no-untyped-call]
        except (OSError, TimeoutError) as exc:
            raise EvsError(f"cannot reach the Dask scheduler at {args.scheduler}: {exc}") from exc
    # SIGTERM (a batch scheduler's "time is up") stops like Ctrl-C: finished chunks are kept.
    on_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_keyboard_interrupt) if on_main_thread else None
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="sweep interrupted", category=RuntimeWarning)
            res = sweep(
                cfg.scenario,
                executor=client,
                out=data,
                resume=args.resume,
                progress=not args.no_progress,
                **cfg.sweep_kwargs(),
            )
    finally:
        if on_main_thread:
            signal.signal(signal.SIGTERM, previous)
        if client is not None:
            client.close()  # type: ignore[no-untyped-call]
    if not res.complete:
        print(
            f"evs sweep: interrupted after {len(res)} of {res.n_total} trajectories; the finished "
            f"chunks are kept in {data}; "
            f"continue with: {_resume_command(args)}",
            file=sys.stderr,
        )
        return 130

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = [data]
    summary = res.summary()
    summary["scenario"] = cfg.scenario.to_dict()
    summary["inputs"] = res.inputs
    # Standard JSON, as the checkpoint manifest: max_condition = inf is written {"$float": "inf"}.
    (out / "summary.json").write_text(to_json(summary, indent=2) + "\n")
    written.append(out / "summary.json")
    plots: list[tuple[str, Callable[[Axes], object]]] = [
        ("basin.png", lambda ax: res.plot_basin(ax, color=cfg.basin_color)),
        ("convergence_time.png", res.plot_convergence_time_histogram),
    ]
    if cfg.gains is not None:
        plots.append(("success_vs_gain.png", res.plot_success_vs_gain))
    for name, draw in plots:
        fig, ax = plt.subplots(figsize=(7, 6), constrained_layout=True)
        draw(ax)
        fig.savefig(out / name, dpi=cfg.dpi)
        plt.close(fig)
        written.append(out / name)
    title = config_title(Path(args.config).read_text(encoding="utf-8", errors="replace"))
    print(f"evs sweep {args.config}" + (f": {title}" if title else ""))
    print(res.summary_text())
    # From the tally's error histograms (evs._stream): within 1/128 of the median.
    tally = res._tally_of_all()
    k = len(tally.errors) - 1
    if k > 0 and not np.isnan(tally.error_quantile(k, 0.5)):
        paper = k == 2 and len(cfg.scenario._layout.pose) == 3
        picks = [(n, j) for j, n in enumerate(("gamma", "delta"))] if paper else [("||s - s*||", k)]
        parts = [f"{a} {tally.error_quantile(j, 0.5):.3g}" for a, j in picks]
        print(f"final error |s - s*|, median over the runs: {', '.join(parts)}")
    for p in written:
        print(f"wrote {p}")
    return 0


def _analysis(args: argparse.Namespace) -> int:
    """``evs basin | sensitivity | tune | compare CONFIG.toml --out DIR``."""
    import matplotlib

    matplotlib.use("Agg")
    from .analysis import config as analysis_config
    from .errors import InvalidParameterError, OutOfDomainError, ShapeError

    kind = args.command
    cfg = analysis_config.load(args.config, kind)
    out = Path(args.out)
    if (out / f"{kind}.json").exists() and not args.force:
        raise InvalidParameterError(
            f"--out {out} already holds the results of an `evs {kind}` ({kind}.json); pass"
            " --force to overwrite them, or choose another directory (nothing was overwritten)"
        )
    if args.workers is not None:
        cfg.sweep.workers = args.workers
    try:
        result = analysis_config.run(cfg, seed=args.seed, progress=not args.no_progress)
    except (InvalidParameterError, ShapeError, OutOfDomainError) as exc:  # name the file too
        raise type(exc)(f"{args.config}: [{kind}]: {exc}") from None
    written = result.save(out)
    title = config_title(Path(args.config).read_text(encoding="utf-8", errors="replace"))
    print(f"evs {kind} {args.config}" + (f": {title}" if title else ""))
    print(_headline(kind, result))
    t = result.timing
    print(
        f"CPU time {t['cpu_total_s']:.2f} s, of which the {int(t['trajectories'])} trajectories'"
        f" sweeps {t['cpu_sweeps_s']:.2f} s (analysis overhead {t['overhead_fraction']:.1%})"
    )
    for p in written:
        print(f"wrote {p}")
    return 0


def _headline(kind: str, result: Any) -> str:
    """The analysis's result in a few lines, for the terminal."""
    if kind == "basin":
        h = result.headline()
        c0, c1 = h["coordinates"]
        return (
            f"basin in ({c0}, {c1}), {h['cells'][0]}x{h['cells'][1]} cells,"
            f" {h['trajectories']} trajectories in {h['rounds']} sweeps\n"
            f"area {h['area']:.4g} [{h['area_low']:.4g}, {h['area_high']:.4g}]"
            f" ({h['confidence']:.0%}) of {h['box_area']:.4g}: fraction {h['fraction']:.4f}"
            f" [{h['fraction_low']:.4f}, {h['fraction_high']:.4f}]"
        )
    if kind == "sensitivity":
        lines = [f"Sobol indices of {result.outcome} ({len(result.Y)} samples):"]
        for name, s1, c1, st, ct in zip(
            result.inputs, result.S1, result.S1_conf, result.ST, result.ST_conf, strict=True
        ):
            lines.append(f"  {name:<28} S1 {s1:7.3f} ± {c1:.3f}   ST {st:7.3f} ± {ct:.3f}")
        return "\n".join(lines)
    if kind == "tune":
        v = result.validation
        lines = [f"best of {len(result.history)} trials: {result.best_params}"]
        lines.append(f"gain {result.best_gain}; {result.objective} {result.best_value:.4g}")
        for name in ("tuned", "baseline"):
            r = v[name]
            lines.append(
                f"  {name:<8} on {r['n']} fresh starts: convergence rate"
                f" {r['convergence_rate']:.4f} [{r['convergence_rate_low']:.4f},"
                f" {r['convergence_rate_high']:.4f}], mean time {r['mean_convergence_time']:.3g} s"
            )
        return "\n".join(lines)
    text: str = result.table_text()
    return text


def example_names() -> list[str]:
    """The example sweep configs shipped in the package (``evs/examples/NAME.toml``)."""
    from importlib.resources import files

    return sorted(
        f.name.removesuffix(".toml")
        for f in (files("evs") / "examples").iterdir()
        if f.name.endswith(".toml")
    )


def config_title(text: str) -> str:
    """A sweep config's title: its first line, when that is a comment (as in every example)."""
    first = text.split("\n", 1)[0]
    return first.lstrip("#").strip() if first.startswith("#") else ""


def _example(args: argparse.Namespace) -> int:
    from importlib.resources import files

    from .errors import InvalidParameterError

    names = example_names()
    if args.list or args.name is None:
        for name in names:
            text = (files("evs") / "examples" / f"{name}.toml").read_text(encoding="utf-8")
            print(f"{name:15} {config_title(text)}")
        if not args.list:
            print("write one with: evs example NAME --out DIR", file=sys.stderr)
        return 0
    name = args.name.removesuffix(".toml")
    if name not in names:
        raise InvalidParameterError(
            f"no example named {args.name!r}; the examples are: {', '.join(names)}"
        )
    out = Path(args.out)
    target = out / f"{name}.toml"
    if target.exists() and not args.force:
        raise InvalidParameterError(f"{target} exists; pass --force to overwrite it")
    out.mkdir(parents=True, exist_ok=True)
    data = (files("evs") / "examples" / f"{name}.toml").read_bytes()
    target.write_bytes(data)
    # An analysis's example runs with its own verb: the file holds its table.
    verb = next((k for k in ANALYSIS_COMMANDS if f"\n[{k}]".encode() in b"\n" + data), "sweep")
    print(f"wrote {target}; run it with: evs {verb} {target} --out {out / (name + '-out')}")
    return 0


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("evs")
    except PackageNotFoundError:  # imported from a source tree that was never installed
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="evs", description="Extended visual servoing (camera + sonar)."
    )
    parser.add_argument("--version", action="version", version=f"evs {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("paper", help="reproduce the paper's Section 5 example (Figures 5 and 6)")
    p.add_argument(
        "--out",
        default="figures",
        help="directory for figure5.png and figure6.png (default: figures)",
    )
    p.add_argument("--dpi", type=int, default=120)
    p.set_defaults(func=_paper)

    q = sub.add_parser(
        "sweep",
        help="Monte-Carlo sweep over initial poses and gains from a TOML config (docs/sweep.md)",
    )
    q.add_argument("config", help="the sweep's TOML file (evs example --list shows examples)")
    q.add_argument(
        "--out",
        required=True,
        help="directory for results/ (the rows, a Parquet dataset), summary.json and the plots",
    )
    q.add_argument("--n", type=int, help="number of trajectories (overrides sweep.n)")
    q.add_argument("--seed", type=int, help="seed of the samplers (overrides sweep.seed)")
    q.add_argument(
        "--workers",
        type=int,
        help="threads per chunk (overrides sweep.workers; default: all cores)",
    )
    q.add_argument(
        "--chunk-size", type=int, help="trajectories per chunk (overrides sweep.chunk_size)"
    )
    q.add_argument("--resume", action="store_true", help="continue the interrupted sweep in --out")
    q.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the chunks on this Dask scheduler (e.g. tcp://host:8786)",
    )
    q.add_argument("--scheduler-timeout", type=float, default=30.0, help=argparse.SUPPRESS)
    q.add_argument("--no-progress", action="store_true", help="no progress bar")
    q.set_defaults(func=_sweep)

    for kind, what in ANALYSIS_COMMANDS.items():
        a = sub.add_parser(kind, help=f"{what} from a TOML config (docs/analyses.md)")
        a.add_argument("config", help=f"the TOML file, a sweep config with a [{kind}] table")
        a.add_argument(
            "--out",
            required=True,
            help=f"directory for {kind}.parquet, {kind}.json, {kind}.png and the trajectories",
        )
        a.add_argument("--seed", type=int, help=f"seed (overrides {kind}.seed and sweep.seed)")
        a.add_argument("--workers", type=int, help="threads per sweep chunk (default: all cores)")
        a.add_argument("--force", action="store_true", help="overwrite results in --out")
        a.add_argument("--no-progress", action="store_true", help="no progress bar")
        a.set_defaults(func=_analysis)

    e = sub.add_parser(
        "example",
        help="write one of the example sweep configs shipped with evs (evs example --list)",
    )
    e.add_argument("name", nargs="?", help="the example's name (e.g. sweep)")
    e.add_argument("--out", default=".", help="directory to write NAME.toml into (default: .)")
    e.add_argument("--list", action="store_true", help="list the examples and what they show")
    e.add_argument("--force", action="store_true", help="overwrite an existing NAME.toml")
    e.set_defaults(func=_example)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .errors import EvsError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (EvsError, OSError) as exc:  # OSError: an --out that is a file, unwritable, ...
        print(f"evs: error: {exc}", file=sys.stderr)
        return 2
