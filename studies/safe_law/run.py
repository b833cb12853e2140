"""The safe-law study (docs/safe_law.md): the barrier law against the proportional law, from the
same starts with the same gains and noise, in the ideal loop and in real ones.

    python studies/safe_law/run.py              # the full study (n = 20000 per setting)
    python studies/safe_law/run.py --n 2000     # smaller, written to --out

Every run comes from ``base.toml`` (an ``evs sweep`` config: close starts with the target up to
31.5° off the axis of a 70° field of view) with the tables of one setting of `SETTINGS` added,
under ``law = "evs"`` and under ``law = "barrier"``. The gains are non-normal 2×2 matrices
(`non_normal_gains`), the same rows for both laws. Writes ``results.md``, ``results.csv`` and
``figures/safe_law.png`` into ``--out`` (default: this directory).
"""

from __future__ import annotations

import argparse
import copy
import csv
import math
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
LAWS = ("evs", "barrier")
LAW_LABELS = {"evs": "proportional", "barrier": "barrier"}
#: (name, description, extra TOML tables). Each adds to the one before, except "scale", which
#: is "clamp" with the direction-keeping saturation.
_CAMERA = {"fov": 1.2217304763960306}  # 70°, as [barrier]
_DIGITAL = {
    "camera": {**_CAMERA, "pixel_noise": 0.5, "quantize": True},
    "sonar": {"range_noise": 0.01},
    "timing": {"control_period": 0.05, "latency": 1},
}
SETTINGS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("ideal", "ideal continuous loop (no camera: the view is not judged)", {}),
    ("camera", "70° camera, perfect sensors, sampled every dt", {"camera": _CAMERA}),
    ("digital", "20 Hz, 1 sample late, 0.5 px + 1 cm noise", _DIGITAL),
    (
        "clamp",
        "as digital, actuators clamped (0.5 m/s, 1 rad/s)",
        {**_DIGITAL, "actuator": {"v_max": 0.5, "w_max": 1.0, "mode": "clamp"}},
    ),
    (
        "scale",
        "as digital, actuators scaled (0.5 m/s, 1 rad/s)",
        {**_DIGITAL, "actuator": {"v_max": 0.5, "w_max": 1.0, "mode": "scale"}},
    ),
)
FAILURES = ("target_lost", "collision")
COLUMNS = (
    "setting",
    "law",
    "n",
    "converged",
    "not_converged",
    "target_lost",
    "collision",
    "numerical_failure",
    "failures",
    "left_view",
    "median_convergence_time",
    "median_path_length",
)


def load_toml(path: Path) -> dict[str, Any]:
    with open(path, "rb") as f:
        return tomllib.load(f)


def non_normal_gains(n: int, seed: int) -> np.ndarray:
    """(n, 2, 2) positive-definite gains far from normal: diagonal k₁, k₂ log-uniform in
    [0.5, 2], a symmetric off-diagonal part up to 0.95 √(k₁k₂) (positive definiteness needs
    less than √(k₁k₂)) and a skew part up to ±2 √(k₁k₂). Their `exp(−K t)` grows before it
    decays, the transient that carries the proportional law out of the safe set."""
    rng = np.random.default_rng([seed, 5])
    k = np.exp(rng.uniform(math.log(0.5), math.log(2.0), (n, 2)))
    g = np.sqrt(k[:, 0] * k[:, 1])
    sym = 0.95 * g * rng.uniform(-1.0, 1.0, n)
    skew = 2.0 * g * rng.uniform(-1.0, 1.0, n)
    out = np.empty((n, 2, 2))
    out[:, 0, 0], out[:, 1, 1] = k[:, 0], k[:, 1]
    out[:, 0, 1], out[:, 1, 0] = sym + skew, sym - skew
    return out


def setting_doc(base: dict[str, Any], tables: dict[str, Any], law: str) -> dict[str, Any]:
    doc = copy.deepcopy(base)
    doc["scenario"]["law"] = law
    doc.update(copy.deepcopy(tables))
    return doc


def run_setting(doc: dict[str, Any], gains: np.ndarray, n: int) -> dict[str, Any]:
    cfg = sweep_config.parse(doc)
    res = evs.sweep(
        cfg.scenario,
        initial_poses=cfg.initial_poses,
        gains=gains[:n],
        n=n,
        seed=cfg.seed,
        progress=False,
    )
    counts = res.summary()["status_counts"]
    cols = res.columns
    # The safe set's bearing bound, the same for both laws: how many runs saw the target beyond
    # it (in the ideal loop, where no camera judges the view, this is the only record of it).
    bound = float(math.tan(0.5 * doc["barrier"]["fov"]) * doc["scenario"]["focal_length"])
    conv = cols["convergence_time"][cols["converged"]]
    return {
        "n": n,
        **counts,
        "failures": sum(counts[k] for k in FAILURES),
        "left_view": int(np.sum(cols["max_abs_bearing"] >= bound)),
        "median_convergence_time": float(np.median(conv)) if len(conv) else float("nan"),
        "median_path_length": float(np.median(cols["path_length"])),
        "_result": res,
    }


def run(
    out: Path,
    n: int | None,
    base_path: Path,
    settings: tuple[str, ...] | None = None,
    figure: bool = True,
) -> list[dict[str, Any]]:
    base = load_toml(base_path)
    n = n or base["sweep"]["n"]
    gains = non_normal_gains(n, base["sweep"]["seed"])
    rows = []
    for name, label, tables in SETTINGS:
        if settings is not None and name not in settings:
            continue
        for law in LAWS:
            t0 = time.perf_counter()
            row = {
                "setting": name,
                "label": label,
                "law": law,
                **run_setting(setting_doc(base, tables, law), gains, n),
            }
            rows.append(row)
            print(
                f"{name:8s} {LAW_LABELS[law]:12s} lost {row['target_lost']:6d}  "
                f"collision {row['collision']:6d}  converged {row['converged']:6d}  "
                f"left view {row['left_view']:6d}  ({time.perf_counter() - t0:.1f} s)",
                flush=True,
            )
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in COLUMNS})
    (out / "results.md").write_text(markdown(rows, n))
    if figure:
        plot(rows, out / "figures" / "safe_law.png")
    return rows


def markdown(rows: list[dict[str, Any]], n: int) -> str:
    pct = lambda c: f"{c} ({100.0 * c / n:.1f} %)"  # noqa: E731
    lines = [
        f"Outcomes of the same {n} starts and non-normal gains under each law "
        "(`python studies/safe_law/run.py`; docs/safe_law.md).",
        "",
        "| setting | law | target lost | collision | lost + collision | converged "
        "| not converged | beyond the bearing bound | median convergence time (s) |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r['setting']}: {r['label']} | {LAW_LABELS[r['law']]} | {r['target_lost']} "
            f"| {r['collision']} | {pct(r['failures'])} | {pct(r['converged'])} "
            f"| {r['not_converged']} | {r['left_view']} | {r['median_convergence_time']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def example(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The first start of the ideal-loop sweep where the proportional law collides (or, failing
    that, leaves the bearing bound), simulated under both laws."""
    evs_row = next(r for r in rows if r["setting"] == rows[0]["setting"] and r["law"] == "evs")
    res = evs_row["_result"]
    cols = res.columns
    bad = np.flatnonzero(cols["status_code"] == evs.STATUSES.index("collision"))
    i = int(bad[0]) if len(bad) else int(np.argmax(cols["max_abs_bearing"]))
    sc = res.scenario.replace(initial_pose=tuple(cols["initial_pose"][i]), gain=cols["gain"][i])
    return {
        "barrier": evs.simulate(sc.replace(law="barrier")),
        "evs": evs.simulate(sc),
        "scenario": sc.replace(law="barrier"),
    }


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax, bx) = plt.subplots(
        1, 2, figsize=(14, 4.8), constrained_layout=True, gridspec_kw={"width_ratios": [1.4, 1]}
    )
    names = list(dict.fromkeys(r["setting"] for r in rows))
    x = np.arange(len(names))
    colors = {"evs": "tab:red", "barrier": "tab:blue"}
    for j, law in enumerate(LAWS):
        sel = {r["setting"]: r for r in rows if r["law"] == law}
        lost = np.array([100.0 * sel[s]["target_lost"] / sel[s]["n"] for s in names])
        coll = np.array([100.0 * sel[s]["collision"] / sel[s]["n"] for s in names])
        xs = x + (j - 0.5) * 0.38
        ax.bar(xs, lost, 0.36, color=colors[law], label=f"{LAW_LABELS[law]}: target lost")
        ax.bar(
            xs,
            coll,
            0.36,
            bottom=lost,
            color=colors[law],
            alpha=0.45,
            hatch="//",
            label=f"{LAW_LABELS[law]}: collision",
        )
        for xi, v in zip(xs, lost + coll, strict=True):
            ax.text(xi, v + 0.3, f"{v:.1f}", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x, names)
    ax.set_ylabel("% of runs: target lost + collision")
    n = rows[0]["n"]
    ax.set_title(f"same {n} starts and non-normal gains per setting")
    ax.legend(fontsize=8)
    ax.grid(True, axis="y", alpha=0.3)

    ex = example(rows)
    sc = ex["scenario"]
    law = sc.barrier_law
    for key, style in (
        ("evs", dict(color="tab:red", label="proportional")),
        ("barrier", dict(color="tab:blue", label="barrier")),
    ):
        tr = ex[key]
        bx.plot(tr.s[:, 0], tr.s[:, 1], **style)
        bx.plot(*tr.s[-1], "x", color=style["color"])
    g, dmin = law.bearing_bound, law.min_range
    bx.axhline(dmin, color="k", lw=1)
    bx.axvline(g, color="k", lw=1)
    bx.axvline(-g, color="k", lw=1)
    bx.axhspan(0, dmin, color="gray", alpha=0.2)
    bx.plot(*sc.desired, "k*", ms=10, label="s*")
    bx.set_xlabel("bearing γ (units of λ)")
    bx.set_ylabel("range δ (m)")
    k = np.round(np.asarray(sc.gain), 2).tolist()
    bx.set_title(
        f"one start of '{rows[0]['setting']}': proportional {ex['evs'].status}, "
        f"barrier {ex['barrier'].status}\n"
        f"K = {k}; Ω = {{|γ| < {g:.2f}, δ > {dmin:g}}}",
        fontsize=10,
    )
    bx.legend(fontsize=8)
    bx.grid(True, alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--out",
        type=Path,
        default=HERE,
        help="directory for results.md, results.csv and figures/ (default: %(default)s)",
    )
    p.add_argument("--n", type=int, help="trajectories per setting (default: sweep.n of base.toml)")
    p.add_argument("--base", type=Path, default=HERE / "base.toml")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    run(args.out, args.n, args.base)
    print(
        f"wrote {args.out / 'results.md'} and {args.out / 'figures' / 'safe_law.png'} "
        f"in {time.perf_counter() - t0:.1f} s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
