"""The ``evs`` command line: ``evs paper --out DIR`` (and ``python -m evs paper``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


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
    g, d = tr.final_s
    eg, ed = tr.final_error
    print(f"evs paper: {sc}")
    print(f"status: {tr.status} after {tr.t[-1]:g} s ({len(tr)} samples), convergence time {tr.convergence_time:.3f} s")
    print(f"final pose:     x = {x:.6f} m, y = {y:.6f} m, theta = {th:.6f} rad ({np.degrees(th):.3f} deg)")
    print(f"final features: gamma = {g:.3e} (= {tr.bearing_pixels()[-1]:.3e} px), delta = {d:.9f} m")
    print(f"final errors:   gamma - gamma* = {eg:.3e}, delta - delta* = {ed:.3e} m")
    for p in paths:
        print(f"wrote {p}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="evs", description="Extended visual servoing (camera + sonar).")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("paper", help="reproduce the paper's Section 5 example (Figures 5 and 6)")
    p.add_argument("--out", default="figures", help="directory for figure5.png and figure6.png (default: figures)")
    p.add_argument("--dpi", type=int, default=120)
    p.set_defaults(func=_paper)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .errors import EvsError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except EvsError as exc:
        print(f"evs: error: {exc}", file=sys.stderr)
        return 2
