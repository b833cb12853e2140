"""The robustness study (docs/study.md): EVS against the vision-only baseline under focal-length
error, sonar (or apparent-size) noise and latency.

    python studies/robustness/run.py              # the full study, a minute or two on 2 cores
    python studies/robustness/run.py --quick      # a smoke test (tiny n), written to --out

Every number comes from ``base.toml`` (an ``evs sweep`` config) with the overrides that
``factors.toml`` names, run through ``evs.sweep``. The script writes ``results.csv`` and
``figures/{focal_error,sonar_noise,latency}.png`` into ``--out`` (default: this directory).
"""

from __future__ import annotations

import argparse
import copy
import csv
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import evs
from evs import sweep_config

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

HERE = Path(__file__).resolve().parent
FACTORS = ("focal_error", "sonar_noise", "latency")
#: Statuses of runs that lasted the whole duration: their final error says where the loop settled.
FINISHED = ("converged", "not_converged")
COLUMNS = (
    "factor",
    "value",
    "law",
    "n",
    "convergence_rate",
    "converged",
    "not_converged",
    "target_lost",
    "collision",
    "numerical_failure",
    "median_abs_delta_error",
    "median_abs_gamma_error",
    "p90_abs_delta_error",
    "median_convergence_time",
)


def load_toml(path: Path) -> dict[str, Any]:
    with open(path, "rb") as f:
        return tomllib.load(f)


def override(doc: dict[str, Any], law: str, set_: dict[str, Any], value: Any) -> dict[str, Any]:
    """base.toml with ``scenario.law = law``, each dotted key of ``set_`` = value * multiplier."""
    out = copy.deepcopy(doc)
    out["scenario"]["law"] = law
    for dotted, mult in set_.items():
        table, key = dotted.split(".")
        out.setdefault(table, {})[key] = value * mult
    return out


def run_setting(doc: dict[str, Any], n: int | None) -> dict[str, Any]:
    cfg = sweep_config.parse(doc)
    if n is not None:
        cfg.n = n
    res = evs.sweep(cfg.scenario, progress=False, **cfg.sweep_kwargs())
    s = res.summary()
    status = np.asarray(evs.STATUSES)[res.columns["status_code"]]
    done = np.isin(status, FINISHED)
    err = np.abs(
        res.columns["final_error"][done]
    )  # true features: (|gamma - gamma*|, |delta - delta*|)
    med = np.median(err, axis=0) if done.any() else np.array([np.nan, np.nan])
    t = res.columns["convergence_time"][res.columns["converged"]]
    return {
        "n": s["n"],
        "convergence_rate": s["convergence_rate"],
        **s["status_counts"],
        "median_abs_gamma_error": float(med[0]),
        "median_abs_delta_error": float(med[1]),
        "p90_abs_delta_error": float(np.quantile(err[:, 1], 0.9)) if done.any() else float("nan"),
        "median_convergence_time": float(np.median(t)) if len(t) else float("nan"),
    }


def run(out: Path, n: int | None, base: Path, factors: Path) -> list[dict[str, Any]]:
    doc, spec = load_toml(base), load_toml(factors)
    rows = []
    for factor in FACTORS:
        f = spec[factor]
        for value in f["values"]:
            for law in spec["laws"]:
                row = {
                    "factor": factor,
                    "value": value,
                    "law": law,
                    **run_setting(override(doc, law, f["set"], value), n),
                }
                rows.append(row)
                print(
                    f"{factor:12s} {value:>6g} {law:5s} rate {row['convergence_rate']:.3f}  "
                    f"|d-d*| {row['median_abs_delta_error']:.4f} m  "
                    f"|g-g*| {row['median_abs_gamma_error']:.2e}",
                    flush=True,
                )
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in COLUMNS})
    plot(rows, spec, doc, out / "figures")
    return rows


def plot(
    rows: list[dict[str, Any]], spec: dict[str, Any], doc: dict[str, Any], figdir: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figdir.mkdir(parents=True, exist_ok=True)
    tol = doc["scenario"]["tolerance"]
    style = {
        "evs": dict(color="tab:blue", marker="o", label="EVS (camera + sonar)"),
        "ibvs": dict(color="tab:red", marker="s", label="IBVS baseline (camera, depth from size)"),
    }
    for factor in FACTORS:
        fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), constrained_layout=True)
        for law in spec["laws"]:
            sel = [r for r in rows if r["factor"] == factor and r["law"] == law]
            x = [r["value"] for r in sel]
            axes[0].plot(x, [r["convergence_rate"] for r in sel], **style[law])
            axes[1].plot(x, [r["median_abs_delta_error"] for r in sel], **style[law])
            axes[2].plot(x, [r["median_abs_gamma_error"] for r in sel], **style[law])
        axes[0].set_ylim(-0.03, 1.03)
        axes[0].set_ylabel(f"convergence rate (||s - s*|| < {tol:g} to the end)")
        axes[1].set_ylabel("median |δ − δ*| at the end (m)")
        axes[2].set_ylabel("median |γ − γ*| at the end")
        for ax in axes[1:]:
            ax.set_yscale("log")
            ax.axhline(tol, color="gray", ls=":", lw=1, label=f"tolerance {tol:g}")
        for ax in axes:
            ax.set_xlabel(spec[factor]["label"])
            if factor == "latency":  # 0, 1, 2, 4, ... samples: spread them evenly
                ax.set_xscale("symlog", base=2, linthresh=1)
                ax.set_xticks(spec[factor]["values"], [str(v) for v in spec[factor]["values"]])
                ax.set_xlim(-0.2, 1.15 * max(spec[factor]["values"]))
            ax.grid(True, alpha=0.3)
        axes[0].legend(loc="lower left", fontsize=8)
        axes[1].legend(loc="best", fontsize=8)
        n = sel[0]["n"] if sel else 0
        fig.suptitle(
            f"{factor.replace('_', ' ')}: EVS vs IBVS, n = {n} random starts per point "
            "(true features)"
        )
        fig.savefig(figdir / f"{factor}.png", dpi=110)
        plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--out",
        type=Path,
        default=HERE,
        help="directory for results.csv and figures/ (default: %(default)s)",
    )
    p.add_argument("--n", type=int, help="trajectories per setting (default: sweep.n of base.toml)")
    p.add_argument(
        "--quick", action="store_true", help="a smoke test: n = 64 per setting unless --n is given"
    )
    p.add_argument("--base", type=Path, default=HERE / "base.toml")
    p.add_argument("--factors", type=Path, default=HERE / "factors.toml")
    args = p.parse_args(argv)
    n = args.n if args.n is not None else (64 if args.quick else None)
    t0 = time.perf_counter()
    run(args.out, n, args.base, args.factors)
    print(
        f"wrote {args.out / 'results.csv'} and {args.out / 'figures'}/*.png "
        f"in {time.perf_counter() - t0:.1f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
