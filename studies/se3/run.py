"""The SE(3) study (docs/study_se3.md): a free flyer on ViSP's four image points (classic IBVS)
against the same points plus one range sensor (extended visual servoing), under pixel noise,
focal-length error, mount (extrinsic) error and latency.

    python studies/se3/run.py                    # the full study: 10^4 starts per setting
    python studies/se3/run.py --n 64 --out DIR   # a smoke test (tests/test_study_se3.py)

Every number comes from the arms' ``evs sweep`` configs (``ibvs_zstar.toml``, ``evs.toml``) with
the overrides ``factors.toml`` names, parsed by ``evs.sweep_config.parse`` and run by
``evs.sweep``. The script writes ``results.csv``, ``results.md`` and
``figures/<factor>.png`` into ``--out`` (default: this directory). Identical settings (the
nominal one appears in every factor) run once.
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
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
FACTORS = ("pixel_noise", "focal_error", "mount_rotation", "mount_translation", "latency")
#: Statuses of runs that lasted the whole duration: their final pose says where the loop settled.
FINISHED = ("converged", "not_converged")
#: `evs.ImagePoint`'s default mount (docs/stacks.md): camera z = body x, x = -body y,
#: y = -body z, at the body origin; a rotation of 2π/3 about (-1, 1, -1)/√3.
OPTICAL_MOUNT = (0.0, 0.0, 0.0, *(-2 * math.pi / 3 / math.sqrt(3) * np.array([1, -1, 1])))
F_PX = 600.0  # the cameras' true focal length in pixels (5 mm × 120 px/mm)
#: A run "reaches the goal pose" if it lasted the whole duration and ends within these.
POSE_TOLERANCE_MM, POSE_TOLERANCE_DEG = 10.0, 1.0
Z95 = 1.959963984540054
#: The interval columns of each plotted quantity.
INTERVALS = {
    "rate": ("rate_lo", "rate_hi"),
    "pose_rate": ("pose_rate_lo", "pose_rate_hi"),
    "position": ("position_lo_mm", "position_hi_mm"),
    "rotation": ("rotation_lo_deg", "rotation_hi_deg"),
}
COLUMNS = (
    "factor",
    "value",
    "arm",
    "n",
    "convergence_rate",
    "rate_lo",
    "rate_hi",
    *evs.STATUSES,
    "finished",
    "pose_rate",
    "pose_rate_lo",
    "pose_rate_hi",
    "median_position_error_mm",
    "position_lo_mm",
    "position_hi_mm",
    "p90_position_error_mm",
    "median_rotation_error_deg",
    "rotation_lo_deg",
    "rotation_hi_deg",
    "p90_rotation_error_deg",
    "median_image_error_px",
    "image_lo_px",
    "image_hi_px",
    "median_final_error",
    "median_convergence_time",
    "time_lo",
    "time_hi",
)


# --- geometry: ViSP's tutorial-ibvs-4pts in evs's frames -------------------------------------


def rotation(r: Any) -> np.ndarray:
    """Rotation matrices of rotation vectors `r` (..., 3) (Rodrigues)."""
    r = np.asarray(r, dtype=np.float64)
    th = np.linalg.norm(r, axis=-1)[..., None, None]
    k = np.divide(r, th[..., 0], out=np.zeros_like(r), where=th[..., 0] > 0)
    kx = np.zeros((*r.shape[:-1], 3, 3))
    kx[..., 0, 1], kx[..., 0, 2], kx[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    kx = kx - np.swapaxes(kx, -1, -2)
    return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx


def rotation_vector(m: np.ndarray) -> np.ndarray:
    """The rotation vector of one rotation matrix (angle below π)."""
    th = math.acos(max(-1.0, min(1.0, (np.trace(m) - 1) / 2)))
    if th < 1e-12:
        return np.zeros(3)
    w = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    return w * th / (2 * math.sin(th))


def rotation_angle(r: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """The angle (rad) of R(goal)ᵀ R(r) for each row of `r` (N, 3)."""
    c = (np.einsum("ij,nij->n", rotation(goal), rotation(r)) - 1) / 2
    return np.arccos(np.clip(c, -1.0, 1.0))


def geometry() -> dict[str, np.ndarray]:
    """The study's world: world frame = the body frame of ViSP's start pose.

    ViSP gives the object in the camera frame, ``p_c = cRo p_o + cto``, with the start
    cMo = (0.15, -0.1, 1 m, θu = (10°, -10°, 50°)) and the goal cdMo = (0, 0, 0.75 m, 0). The
    body frame holds the camera by the optical mount R_m (``p_b = R_m p_c``). So the landmarks
    are ``R_m (cRo p_o + cto)`` and the goal body pose is ``R_m cRo R_mᵀ``,
    ``R_m (cto - cRo cdto)``. Returns the landmarks (5, 3) (the fifth is the square's centre),
    the goal pose (6,) and R_m.
    """
    r_m = rotation(np.asarray(OPTICAL_MOUNT[3:]))
    square = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])
    points = np.vstack([square, np.zeros(3)])
    c_r_o = rotation(np.radians([10.0, -10.0, 50.0]))
    c_t_o, cd_t_o = np.array([0.15, -0.1, 1.0]), np.array([0.0, 0.0, 0.75])
    landmarks = (r_m @ (c_r_o @ points.T + c_t_o[:, None])).T
    goal_r = r_m @ c_r_o @ r_m.T
    goal = np.concatenate([r_m @ (c_t_o - c_r_o @ cd_t_o), rotation_vector(goal_r)])
    return {"landmarks": landmarks, "goal": goal, "mount_rotation": r_m}


# --- the settings ----------------------------------------------------------------------------


def load_toml(path: Path) -> dict[str, Any]:
    with open(path, "rb") as f:
        return tomllib.load(f)


def believed_mount(true_mount: Any, spec: dict[str, Any], value: float) -> list[float]:
    """`true_mount` composed, in its own frame, with the factor's rotation (deg) or
    translation (mm) of size `value`."""
    t, r = np.asarray(true_mount[:3], dtype=np.float64), rotation(np.asarray(true_mount[3:]))
    if "rotation_axis" in spec:
        a = np.asarray(spec["rotation_axis"], dtype=np.float64)
        r = r @ rotation(math.radians(value) * a / np.linalg.norm(a))
    else:
        d = np.asarray(spec["translation_direction"], dtype=np.float64)
        t = t + r @ (value * 1e-3 * d / np.linalg.norm(d))
    return [*map(float, t), *map(float, rotation_vector(r))]


def override(doc: dict[str, Any], factor: dict[str, Any], value: float) -> dict[str, Any]:
    """An arm's config with one factor at `value` (factors.toml says how)."""
    out = copy.deepcopy(doc)
    stack = out["stack"]
    for dotted, mult in factor.get("set", {}).items():
        head, *rest = dotted.split(".")
        v = value * mult
        if head == "timing":
            stack.setdefault("timing", {})[rest[0]] = type(mult)(v)
            continue
        if head == "baseline":  # the law = "ibvs" arms only: the blobs' width noise
            if "baseline" in stack:
                stack["baseline"][rest[0]] = v
            continue
        for s in stack["sensors"]:
            if s["model"] == head:
                s.setdefault(rest[0], {})[rest[1]] = v
    if "mount" in factor and value != 0:
        for s in stack["sensors"]:
            true = s.get("mount", OPTICAL_MOUNT if s["model"] == "image_point" else (0.0,) * 6)
            cal = s.setdefault("calibration", {})
            cal["mount"] = believed_mount(true, factor["mount"], value)
    return out


# --- statistics ------------------------------------------------------------------------------


def wilson(k: int, n: int) -> tuple[float, float]:
    """The Wilson score 95 % interval of a rate k/n."""
    if n == 0:
        return (math.nan, math.nan)
    p, z2 = k / n, Z95 * Z95
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = Z95 * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return (centre - half, centre + half)


def median_ci(x: np.ndarray) -> tuple[float, float, float]:
    """The median and its distribution-free 95 % interval: the order statistics of ranks
    n/2 ∓ 1.96 √n / 2 (the binomial(n, 1/2) quantiles, normal approximation)."""
    n = len(x)
    if n == 0:
        return (math.nan, math.nan, math.nan)
    s = np.sort(x)
    half = Z95 * math.sqrt(n) / 2
    lo, hi = max(0, math.floor(n / 2 - half) - 1), min(n - 1, math.ceil(n / 2 + half))
    return (float(np.median(s)), float(s[lo]), float(s[hi]))


def p90(x: np.ndarray) -> float:
    return float(np.quantile(x, 0.9)) if len(x) else math.nan


def metrics(res: evs.SweepResult, sc: Any, goal: np.ndarray) -> dict[str, Any]:
    c = res.columns
    n = len(c["status_code"])
    status = np.asarray(evs.STATUSES)[c["status_code"]]
    counts = {s: int(np.sum(status == s)) for s in evs.STATUSES}
    done = np.isin(status, FINISHED)
    pose = c["final_pose"][done]
    pos = 1e3 * np.linalg.norm(pose[:, :3] - goal[:3], axis=1)
    rot = np.degrees(rotation_angle(pose[:, 3:], goal[3:]))
    s_star = np.asarray(sc.desired_features)[:8]
    img = F_PX * np.linalg.norm(c["final_s"][done][:, :8] - s_star, axis=1)
    t = c["convergence_time"][c["converged"]]
    rate_lo, rate_hi = wilson(counts["converged"], n)
    at_goal = int(np.sum((pos < POSE_TOLERANCE_MM) & (rot < POSE_TOLERANCE_DEG)))
    pose_lo, pose_hi = wilson(at_goal, n)
    p, p_lo, p_hi = median_ci(pos)
    r, r_lo, r_hi = median_ci(rot)
    i, i_lo, i_hi = median_ci(img)
    tm, t_lo, t_hi = median_ci(t)
    return {
        "n": n,
        "convergence_rate": counts["converged"] / n,
        "rate_lo": rate_lo,
        "rate_hi": rate_hi,
        **counts,
        "finished": int(done.sum()),
        "pose_rate": at_goal / n,
        "pose_rate_lo": pose_lo,
        "pose_rate_hi": pose_hi,
        "median_position_error_mm": p,
        "position_lo_mm": p_lo,
        "position_hi_mm": p_hi,
        "p90_position_error_mm": p90(pos),
        "median_rotation_error_deg": r,
        "rotation_lo_deg": r_lo,
        "rotation_hi_deg": r_hi,
        "p90_rotation_error_deg": p90(rot),
        "median_image_error_px": i,
        "image_lo_px": i_lo,
        "image_hi_px": i_hi,
        "median_final_error": float(np.median(c["final_error"][done])) if done.any() else math.nan,
        "median_convergence_time": tm,
        "time_lo": t_lo,
        "time_hi": t_hi,
    }


# --- the study -------------------------------------------------------------------------------


def run(out: Path, n: int | None, factors_path: Path) -> list[dict[str, Any]]:
    spec = load_toml(factors_path)
    arms = {name: load_toml(factors_path.parent / a["file"]) for name, a in spec["arms"].items()}
    goal = geometry()["goal"]
    cache: dict[str, dict[str, Any]] = {}
    rows = []
    for factor in FACTORS:
        f = spec[factor]
        for value in f["values"]:
            for arm, doc in arms.items():
                d = override(doc, f, value)
                key = json.dumps(d, sort_keys=True)
                if key not in cache:
                    cfg = sweep_config.parse(d)
                    if n is not None:
                        cfg.n = n
                    res = evs.sweep(cfg.scenario, progress=False, **cfg.sweep_kwargs())
                    cache[key] = metrics(res, cfg.scenario, goal)
                row = {"factor": factor, "value": value, "arm": arm, **cache[key]}
                rows.append(row)
                print(
                    f"{factor:17s} {value:>6g} {arm:10s} rate {row['convergence_rate']:.3f}  "
                    f"pos {row['median_position_error_mm']:8.3f} mm  "
                    f"rot {row['median_rotation_error_deg']:7.3f} deg  "
                    f"img {row['median_image_error_px']:7.3f} px",
                    flush=True,
                )
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k]) for k in COLUMNS})
    (out / "results.md").write_text(table(rows, spec))
    plot(rows, spec, out / "figures")
    return rows


def table(rows: list[dict[str, Any]], spec: dict[str, Any]) -> str:
    """The headline table (markdown): per setting and arm, the rate and the median errors."""
    arms = list(spec["arms"])
    lines = [
        "| factor | value | arm | converged [95 % CI] | at goal pose [95 % CI] | "
        "median position error (mm) [95 % CI] | median rotation error (deg) | "
        "median image error (px) | median time (s) | not converged / lost / other |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for factor in FACTORS:
        for value in spec[factor]["values"]:
            for arm in arms:
                (r,) = [
                    r
                    for r in rows
                    if r["factor"] == factor and r["value"] == value and r["arm"] == arm
                ]
                other = r["n"] - r["converged"] - r["not_converged"] - r["target_lost"]
                fails = f"{r['not_converged']} / {r['target_lost']} / {other}"
                lines.append(
                    f"| {factor} | {value:g} | {spec['arms'][arm]['label']} | "
                    f"{r['convergence_rate']:.3f} [{r['rate_lo']:.3f}, {r['rate_hi']:.3f}] | "
                    f"{r['pose_rate']:.3f} [{r['pose_rate_lo']:.3f}, {r['pose_rate_hi']:.3f}] | "
                    f"{r['median_position_error_mm']:.3g} "
                    f"[{r['position_lo_mm']:.3g}, {r['position_hi_mm']:.3g}] | "
                    f"{r['median_rotation_error_deg']:.3g} | {r['median_image_error_px']:.3g} | "
                    f"{r['median_convergence_time']:.3g} | {fails} |"
                )
    n = rows[0]["n"] if rows else 0
    return (
        f"# SE(3) study: results (n = {n} starts per setting, seed 0)\n\n"
        "Written by `python studies/se3/run.py`; docs/study_se3.md explains the columns. "
        "Errors are over the runs that lasted the whole duration (converged or not_converged); "
        "intervals are Wilson (rates) and order-statistic (medians) 95 % intervals.\n\n"
        + "\n".join(lines)
        + "\n"
    )


def plot(rows: list[dict[str, Any]], spec: dict[str, Any], figdir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figdir.mkdir(parents=True, exist_ok=True)
    # (column, interval columns, y label, the floor of a log scale or 0 for a rate)
    panels = (
        ("convergence_rate", "rate", "convergence rate (true features)", 0.0),
        (
            "pose_rate",
            "pose_rate",
            f"at the goal (< {POSE_TOLERANCE_MM:g} mm, < {POSE_TOLERANCE_DEG:g}°)",
            0.0,
        ),
        ("median_position_error_mm", "position", "median position error (mm)", 1e-2),
        ("median_rotation_error_deg", "rotation", "median rotation error (deg)", 1e-3),
    )
    n = rows[0]["n"] if rows else 0
    for factor in FACTORS:
        fig, axes = plt.subplots(2, 2, figsize=(10, 7), constrained_layout=True)
        for arm, a in spec["arms"].items():
            sel = [r for r in rows if r["factor"] == factor and r["arm"] == arm]
            x = np.array([r["value"] for r in sel], dtype=float)
            for ax, (key, ci, label, _) in zip(axes.flat, panels, strict=True):
                lo, hi = INTERVALS[ci]
                y = np.array([r[key] for r in sel], dtype=float)
                err = np.abs(np.array([[r[lo] for r in sel], [r[hi] for r in sel]]) - y)
                ax.errorbar(x, y, yerr=err, capsize=3, label=a["label"], **a["style"])
                ax.set_ylabel(label)
        for ax, (_, _, _, floor) in zip(axes.flat, panels, strict=True):
            if floor:
                ax.set_yscale("log")
                ax.set_ylim(bottom=floor)
            else:
                ax.set_ylim(-0.03, 1.03)
            ax.set_xlabel(spec[factor]["label"])
            ax.grid(True, alpha=0.3)
        axes[0, 0].legend(loc="best", fontsize=8)
        fig.suptitle(
            f"{factor.replace('_', ' ')}: n = {n} starts per point, 95 % intervals\n"
            "errors: the final pose against the goal, over the runs that lasted the whole duration"
        )
        fig.savefig(figdir / f"{factor}.png", dpi=72)
        plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--out", type=Path, default=HERE, help="output directory (default: %(default)s)")
    p.add_argument("--n", type=int, help="starts per setting (default: sweep.n of the configs)")
    p.add_argument("--factors", type=Path, default=HERE / "factors.toml")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    run(args.out, args.n, args.factors)
    print(
        f"wrote {args.out / 'results.csv'}, results.md and figures/*.png "
        f"in {time.perf_counter() - t0:.1f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
