"""What the stable ABI (abi3) costs: per-call overhead of an abi3 build against a version-specific
build of the same source, in two interpreters (venvs) that each have one installed.

Both wheels come from the same commit; only the evs-py feature `abi3` (default) differs:

    maturin build --release --zig --compatibility manylinux_2_28 --out /tmp/abi3   # cp310-abi3
    maturin build --release --no-default-features --out /tmp/native              # cp311-cp311
    python3 -m venv /tmp/v-abi3 && /tmp/v-abi3/bin/pip install /tmp/abi3/*.whl
    python3 -m venv /tmp/v-native && /tmp/v-native/bin/pip install /tmp/native/*.whl
    python benches/bench_abi3.py --abi3 /tmp/v-abi3/bin/python --native /tmp/v-native/bin/python

The cases are the calls whose cost is mostly the boundary: `Controller.step` (two floats in,
an array out) and `evs.simulate(Scenario.paper())` (2000 RK4 steps, seven history arrays out).
Each repeat runs both builds, alternating, in fresh processes; the table gives the median over
repeats of each process's best-of-blocks time per call, and the abi3 / native ratio.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

#: Run inside each interpreter: best per-call time of each case, in seconds.
CHILD = r"""
import json, sys, time, evs
ctl = evs.Controller(focal_length=1.0, gain=(1.0, 1.0), desired=(0.0, 2.0))
sc = evs.Scenario.paper()
s = (0.5, 6.7)
ext = evs._core.__file__

def best(f, calls, blocks):
    out = float("inf")
    for _ in range(blocks):
        t = time.perf_counter()
        for _ in range(calls):
            f()
        out = min(out, (time.perf_counter() - t) / calls)
    return out

for _ in range(2000):
    ctl.step(s)
evs.simulate(sc)
print(json.dumps({
    "ext": ext,
    "Controller.step": best(lambda: ctl.step(s), 20000, 15),
    "simulate(Scenario.paper())": best(lambda: evs.simulate(sc), 100, 15),
}))
"""


def run(python: str) -> dict[str, float | str]:
    out = subprocess.run([python, "-c", CHILD], capture_output=True, text=True, check=True)
    result: dict[str, float | str] = json.loads(out.stdout)
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--abi3", required=True, help="python of the venv with the abi3 wheel")
    ap.add_argument("--native", required=True, help="python of the venv with the cp3XX wheel")
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    builds = {"abi3": args.abi3, "native": args.native}
    samples: dict[str, dict[str, list[float]]] = {b: {} for b in builds}
    exts = {}
    for r in range(args.repeats):
        order = list(builds) if r % 2 == 0 else list(reversed(builds))
        for b in order:
            res = run(builds[b])
            exts[b] = res.pop("ext")
            for case, t in res.items():
                assert isinstance(t, float)
                samples[b].setdefault(case, []).append(t)
    for b, ext in exts.items():
        print(f"{b}: {ext}")
    assert str(exts["abi3"]).endswith(".abi3.so"), exts["abi3"]
    assert not str(exts["native"]).endswith(".abi3.so"), exts["native"]
    print(f"\nmedian over {args.repeats} interleaved repeats of each process's best of 15 blocks")
    print("\n| call | native (cp3XX) | abi3 | abi3 / native |")
    print("| --- | ---: | ---: | ---: |")
    for case in samples["abi3"]:
        a = statistics.median(samples["abi3"][case])
        n = statistics.median(samples["native"][case])
        unit, scale = ("µs", 1e6) if n < 1e-3 else ("ms", 1e3)
        print(f"| `{case}` | {n * scale:.3g} {unit} | {a * scale:.3g} {unit} | {a / n:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
