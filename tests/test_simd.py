"""The batch kernel's run-time instruction-set dispatch: every instruction set computes the
same bits, so a seed fixes a sweep whatever machine (or Dask worker) runs it."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import numpy as np

import evs
from evs import _core, samplers

SCRIPT = """
import sys, numpy as np, evs
from evs import _core, samplers
sc = evs.Scenario.paper().replace(duration=3.0, min_range=0.3)
res = evs.sweep(
    sc,
    samplers.Annulus(radius=(0.2, 8.0), heading_spread=1.5),
    samplers.LogUniformGain(k1=(0.05, 20.0), k2=(0.05, 20.0)),
    n=3001,
    seed=11,
    progress=False,
)
np.savez(sys.argv[1], target=_core.simd_target(), **{k: v for k, v in res.columns.items()})
"""


def run_with(env_simd: str | None, path: str) -> dict[str, np.ndarray]:
    env = dict(os.environ)
    env.pop("EVS_SIMD", None)
    if env_simd is not None:
        env["EVS_SIMD"] = env_simd
    subprocess.run([sys.executable, "-c", SCRIPT, path], check=True, env=env, timeout=300)
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


X86 = {"x86_64+avx512", "x86_64+avx2", "x86_64 (baseline)"}


def test_simd_target_names_a_known_instruction_set():
    if platform.machine() in ("x86_64", "AMD64"):
        assert _core.simd_target() in X86
    else:
        assert _core.simd_target() == platform.machine().lower()


def test_portable_and_vector_kernels_agree_bit_for_bit(tmp_path):
    best = run_with(None, str(tmp_path / "best.npz"))
    portable = run_with("portable", str(tmp_path / "portable.npz"))
    if platform.machine() in ("x86_64", "AMD64"):
        assert str(portable.pop("target")) == "x86_64 (baseline)"
    else:
        portable.pop("target")
    best_target = str(best.pop("target"))
    assert best.keys() == portable.keys()
    for k in best:
        assert np.array_equal(best[k], portable[k], equal_nan=True), (k, best_target)
    # The statuses are varied enough for the comparison to mean something.
    assert len(np.unique(best["status_code"])) >= 3


def test_sweep_in_process_equals_the_subprocess(tmp_path):
    sc = evs.Scenario.paper().replace(duration=3.0, min_range=0.3)
    res = evs.sweep(
        sc,
        samplers.Annulus(radius=(0.2, 8.0), heading_spread=1.5),
        samplers.LogUniformGain(k1=(0.05, 20.0), k2=(0.05, 20.0)),
        n=3001,
        seed=11,
        progress=False,
    )
    other = run_with(None, str(tmp_path / "sub.npz"))
    other.pop("target")
    for k, v in res.columns.items():
        assert np.array_equal(v, other[k], equal_nan=True), k
