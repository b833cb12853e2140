"""The four-point free flyer side by side with ViSP (issue 12): what one step of classic IBVS
costs in ViSP, in evs's general stack, and in what a user would write instead.

The task is ViSP's ``tutorial-ibvs-4pts``: a free-flying camera servoed on the four corners of a
0.2 m square, start cMo = (0.15, -0.1, 1 m, θu = (10°, -10°, 50°)), goal
cdMo = (0, 0, 0.75 m, no rotation), λ = 0.5, the interaction matrix at the current features
(true depths), the pseudo-inverse, dt = 0.01 s. In evs's frames (``studies/se3/run.py``,
``geometry()``): the world is the body frame of the start, the camera sits on the body by
`evs.ImagePoint`'s optical mount. Rows:

    ViSP 3.5            ``benches/visp/ibvs_4pts.cpp`` (built here with g++ and pkg-config):
                        one law evaluation (4 ``vpPoint::track``, 4 ``vpFeatureBuilder::create``,
                        ``vpServo::computeControlLaw``), one thread; and its whole loop step
                        (the law and ``vpExponentialMap::direct``)
    evs.sweep           the task as an `evs.StackScenario` (RK4, the law at each of the 4
                        stages), starts perturbed around ViSP's start, ``workers=1`` and all cores
                        (the SIMD stack engine); and one worker on the general loop
                        (``EVS_STACK_ENGINE=general`` around the call); the SIMD engine
                        again with ``condition="bound"`` (cond J reported as the cheap bound)
    paper 2×2           ``evs.StackScenario.paper()`` on the stack engine and
                        ``evs.Scenario.paper()`` on the dedicated 2×2 kernel, the same starts,
                        one worker
    numpy               the tutorial's loop vectorized over the starts: projection, the 8 × 6
                        interaction matrix, ``np.linalg.pinv``, the SE(3) exponential map
    numba               the same as ``@njit`` loops over starts and steps, one thread
    mvtb IBVS           machinevision-toolbox-python's ``IBVS`` class, ``step()`` per sample
                        (gain λ dt: its step is a displacement, ``SE3.Delta(v)``)

Before timing, each row is checked on ViSP's nominal start: numpy and numba (ViSP's discrete
loop) against ViSP's first velocities and final pose; evs's RK4 loop against ViSP's first
velocity (the same law at the same state) and against the discrete loop's final pose (the two
integrators part by O(λ² dt t)); mvtb's first velocity. Evs's real loop (a law sampled and
held, as ViSP's) is not a row: on a camera-only stack it assumes the depths at the goal, not
the true ones. Then the rows are timed round robin, ``--repeats`` times; medians and best.

    python benches/bench_stack_ibvs.py          # writes benches/results/stack_ibvs.md
    python benches/bench_stack_ibvs.py --quick  # smaller N, one repeat, writes nothing
    python benches/bench_stack_ibvs.py --cli-n 1000000  # and the 10⁶-start CLI sweep (+17 min)

ViSP comes from Debian (``apt-get install -y libvisp-dev``); without it the ViSP row is skipped
and the command is printed.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import resource
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path
from types import ModuleType
from typing import Any

import numba
import numpy as np

import evs
import evs.sweep_config

from bench_simulate import machine  # benches/ is on sys.path when a bench script runs

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
VISP_SOURCE = HERE / "visp" / "ibvs_4pts.cpp"
VISP_BUILD = ROOT / "target" / "visp"
RESULTS = HERE / "results" / "stack_ibvs.md"
CLI_CONFIG = "ibvs_4pts_sweep.toml"  # in benches/: the four-point task as the CLI reads it
INSTALL_VISP = "apt-get install -y libvisp-dev"
CMAKE_FIND_VISP = ("cmake", "--find-package", "-DNAME=VISP", "-DCOMPILER_ID=GNU", "-DLANGUAGE=CXX")

LAMBDA, DT = 0.5, 0.01
SQUARE = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])
C_T_O, C_THETA_U_O = np.array([0.15, -0.1, 1.0]), np.radians([10.0, -10.0, 50.0])
CD_T_O = np.array([0.0, 0.0, 0.75])
CHECK_STEPS = 5  # velocities compared
#: Perturbations of the start (evs's body frame): a 10 cm cube, rotations up to 5°.
BOX, SPREAD = 0.05, math.radians(5.0)
PAPER_N = 20_000  # starts of the paper's 2×2 rows (annulus 3-8 m, target within ±30°)


def se3_study() -> ModuleType:
    """studies/se3/run.py, whose ``geometry()`` puts ViSP's task in evs's frames."""
    spec = importlib.util.spec_from_file_location("se3_study", ROOT / "studies/se3/run.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


STUDY = se3_study()
GEOMETRY = STUDY.geometry()
R_M = GEOMETRY["mount_rotation"]  # p_body = R_M p_camera
rotation = STUDY.rotation


# --- ViSP ---------------------------------------------------------------------------------------


def build_visp() -> Path | None:
    """Compiles ibvs_4pts.cpp against the installed ViSP (pkg-config, else its cmake config);
    None, with the install command printed, if ViSP is not there."""
    exe = VISP_BUILD / "ibvs_4pts"
    if exe.exists() and exe.stat().st_mtime > VISP_SOURCE.stat().st_mtime:
        return exe
    flags = visp_flags()
    if flags is None:
        print(f"ViSP not found: install it with `{INSTALL_VISP}`; skipping the ViSP row")
        return None
    VISP_BUILD.mkdir(parents=True, exist_ok=True)
    cmd = ["g++", "-O3", "-std=c++17", str(VISP_SOURCE), "-o", str(exe), *flags]
    print("building:", shlex.join(cmd))
    subprocess.run(cmd, check=True)
    return exe


def visp_flags() -> list[str] | None:
    if shutil.which("g++") is None:
        return None
    if shutil.which("pkg-config"):
        r = subprocess.run(
            ["pkg-config", "--cflags", "--libs", "visp"], capture_output=True, text=True
        )
        if r.returncode == 0:
            return shlex.split(r.stdout)
    # Without pkg-config: ask cmake for the flags of ViSP's cmake config.
    if shutil.which("cmake"):
        flags = []
        for mode in ("COMPILE", "LINK"):
            with tempfile.TemporaryDirectory() as scratch:  # cmake leaves CMakeFiles/ in its cwd
                r = subprocess.run(
                    [*CMAKE_FIND_VISP, f"-DMODE={mode}"],
                    capture_output=True,
                    text=True,
                    cwd=scratch,
                )
            if r.returncode != 0 or "not found" in r.stdout:
                return None
            flags += shlex.split(r.stdout)
        return flags
    return None


def run_visp(exe: Path, steps: int, repeats: int, velocities: int = 0) -> dict[str, Any]:
    out = subprocess.run(
        [str(exe), str(steps), str(repeats), str(velocities)],
        env={**os.environ, "OMP_NUM_THREADS": "1"},  # ViSP is built with OpenMP: one thread
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    vel, parsed = [], {}
    for line in out.splitlines():
        key, *vals = line.split()
        if key == "velocity":
            vel.append([float(v) for v in vals[1:]])
        else:
            parsed[key] = [float(v) for v in vals]
    parsed["velocity"] = np.array(vel)
    return parsed


# --- the task in evs ----------------------------------------------------------------------------


def scenario(steps: int) -> evs.StackScenario:
    stack = evs.Stack(
        evs.Robot.free_flyer(),
        [tuple(p) for p in GEOMETRY["landmarks"][:4]],
        [evs.ImagePoint(i) for i in range(4)],  # focal length 1: normalized coordinates
    )
    return evs.StackScenario(
        stack,
        (0.0,) * 6,
        desired_pose=tuple(float(g) for g in GEOMETRY["goal"]),
        gain=LAMBDA,
        dt=DT,
        duration=steps * DT,
        tolerance=1e-9,  # so that no run counts as converged early; none stops early anyway
        inversion="pinv",
        interaction="current",
    )


def starts(n: int, seed: int = 0) -> np.ndarray:
    """(n, 6) body poses around the start (the identity): row 0 is the start itself."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-BOX, BOX, (n, 3))
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    rot = axis * rng.uniform(0.0, SPREAD, (n, 1))
    poses = np.hstack([pos, rot])
    poses[0] = 0.0
    return poses


def camera_poses(body_poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ViSP's wMc (world = the start camera frame) of evs body poses: R_Mᵀ R R_M, R_Mᵀ d."""
    r = rotation(body_poses[:, 3:])
    return R_M.T @ r @ R_M, body_poses[:, :3] @ R_M  # (N, 3, 3), (N, 3)


def body_pose(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """evs's body pose (6,) of one ViSP camera pose wMc."""
    return np.concatenate([R_M @ pos, STUDY.rotation_vector(R_M @ rot @ R_M.T)])


def camera_velocity(u: np.ndarray) -> np.ndarray:
    """ViSP's camera velocity (v, ω) of evs body twists (ω, v)."""
    return np.hstack([u[..., 3:] @ R_M, u[..., :3] @ R_M])


def task_numbers() -> tuple[np.ndarray, np.ndarray]:
    """The square in ViSP's world frame (4, 3) and the desired features s* (8,)."""
    world = SQUARE @ rotation(C_THETA_U_O).T + C_T_O
    goal = SQUARE + CD_T_O
    return world, (goal[:, :2] / goal[:, 2:]).ravel()


# --- numpy: the tutorial's loop, vectorized over starts -------------------------------------------


def numpy_ibvs(
    rot: np.ndarray, pos: np.ndarray, points: np.ndarray, s_star: np.ndarray, steps: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs `steps` samples from camera poses (N, 3, 3), (N, 3); returns the final poses and
    the first CHECK_STEPS velocities (N, CHECK_STEPS, 6)."""
    rot, pos = rot.copy(), pos.copy()
    n = len(rot)
    first = np.zeros((n, CHECK_STEPS, 6))
    big_l = np.zeros((n, 8, 6))
    eye = np.eye(3)
    for k in range(steps):
        pc = np.einsum("nji,npj->npi", rot, points[None] - pos[:, None, :])  # Rᵀ (P − t)
        iz = 1.0 / pc[..., 2]
        x, y = pc[..., 0] * iz, pc[..., 1] * iz
        big_l[:, 0::2, 0] = -iz
        big_l[:, 0::2, 2] = x * iz
        big_l[:, 0::2, 3] = x * y
        big_l[:, 0::2, 4] = -(1.0 + x * x)
        big_l[:, 0::2, 5] = y
        big_l[:, 1::2, 1] = -iz
        big_l[:, 1::2, 2] = y * iz
        big_l[:, 1::2, 3] = 1.0 + y * y
        big_l[:, 1::2, 4] = -x * y
        big_l[:, 1::2, 5] = -x
        err = np.stack([x, y], axis=-1).reshape(n, 8) - s_star
        v = -LAMBDA * np.einsum("nij,nj->ni", np.linalg.pinv(big_l), err)
        if k < CHECK_STEPS:
            first[:, k] = v
        # wMc ← wMc exp(v dt): Rodrigues for the rotation, V (v dt) for the translation
        w = v[:, 3:] * DT
        th = np.sqrt(np.einsum("ni,ni->n", w, w))[:, None, None]
        wx = np.zeros((n, 3, 3))
        wx[:, 0, 1], wx[:, 0, 2], wx[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
        wx -= np.swapaxes(wx, 1, 2)
        wx2 = wx @ wx
        small = th < 1e-8
        ths = np.where(small, 1.0, th)
        a = np.where(small, 1.0, np.sin(ths) / ths)
        b = np.where(small, 0.5, (1.0 - np.cos(ths)) / ths**2)
        c = np.where(small, 1.0 / 6.0, (1.0 - a) / ths**2)
        d_rot = eye + a * wx + b * wx2
        d_pos = np.einsum("nij,nj->ni", eye + b * wx + c * wx2, v[:, :3] * DT)
        pos = pos + np.einsum("nij,nj->ni", rot, d_pos)
        rot = rot @ d_rot
    return rot, pos, first


# --- numba: the same loop, one start at a time -------------------------------------------------


@numba.njit(cache=False)
def _numba_ibvs(rot, pos, points, s_star, steps, first):  # type: ignore[no-untyped-def]
    n = rot.shape[0]
    big_l = np.zeros((8, 6))
    err = np.zeros(8)
    for i in range(n):
        r = rot[i].copy()
        t = pos[i].copy()
        for k in range(steps):
            for p in range(4):
                dx = points[p, 0] - t[0]
                dy = points[p, 1] - t[1]
                dz = points[p, 2] - t[2]
                xc = r[0, 0] * dx + r[1, 0] * dy + r[2, 0] * dz
                yc = r[0, 1] * dx + r[1, 1] * dy + r[2, 1] * dz
                zc = r[0, 2] * dx + r[1, 2] * dy + r[2, 2] * dz
                iz = 1.0 / zc
                x, y = xc * iz, yc * iz
                big_l[2 * p, 0], big_l[2 * p, 1], big_l[2 * p, 2] = -iz, 0.0, x * iz
                big_l[2 * p, 3], big_l[2 * p, 4], big_l[2 * p, 5] = x * y, -(1.0 + x * x), y
                big_l[2 * p + 1, 0], big_l[2 * p + 1, 1], big_l[2 * p + 1, 2] = 0.0, -iz, y * iz
                big_l[2 * p + 1, 3], big_l[2 * p + 1, 4] = 1.0 + y * y, -x * y
                big_l[2 * p + 1, 5] = -x
                err[2 * p] = x - s_star[2 * p]
                err[2 * p + 1] = y - s_star[2 * p + 1]
            v = -LAMBDA * (np.linalg.pinv(big_l) @ err)
            if k < first.shape[1]:
                first[i, k] = v
            wx, wy, wz = v[3] * DT, v[4] * DT, v[5] * DT
            th = math.sqrt(wx * wx + wy * wy + wz * wz)
            if th < 1e-8:
                a, b, c = 1.0, 0.5, 1.0 / 6.0
            else:
                a = math.sin(th) / th
                b = (1.0 - math.cos(th)) / (th * th)
                c = (1.0 - a) / (th * th)
            k_mat = np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])
            k2 = k_mat @ k_mat
            d_rot = np.eye(3) + a * k_mat + b * k2
            d_pos = (np.eye(3) + b * k_mat + c * k2) @ (v[:3] * DT)
            t = t + r @ d_pos
            r = r @ d_rot
        rot[i] = r
        pos[i] = t


def numba_ibvs(
    rot: np.ndarray, pos: np.ndarray, points: np.ndarray, s_star: np.ndarray, steps: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rot, pos = rot.copy(), pos.copy()
    first = np.zeros((len(rot), CHECK_STEPS, 6))
    _numba_ibvs(rot, pos, points, s_star, steps, first)
    return rot, pos, first


# --- machinevision-toolbox-python ---------------------------------------------------------------


def mvtb_ibvs() -> tuple[Any, str]:
    """machinevision-toolbox-python's IBVS on the task (None and why, if it cannot run)."""
    try:
        from machinevisiontoolbox import IBVS, CentralCamera
        from spatialmath import SE3
    except Exception as e:  # the package or one of its dependencies is missing or broken
        return None, f"machinevision-toolbox-python does not import here: {e!r}"
    # Focal length 1 px at a principal point (0, 0): image coordinates are normalized ones.
    camera = CentralCamera(f=1.0, rho=1.0, pp=(0.0, 0.0), imagesize=(2000, 2000))
    goal = SQUARE + CD_T_O
    p_star = (goal[:, :2] / goal[:, 2:]).T
    start = SE3(C_T_O) * SE3.EulerVec(C_THETA_U_O)
    try:
        ibvs = IBVS(
            camera,
            P=(start * SQUARE.T),  # the object in the world, the camera at the identity
            p_d=p_star,
            pose_0=SE3(),
            lmbda=LAMBDA * DT,  # its v is a displacement per step
            depth=None,  # the true depths, as ViSP's CURRENT
            graphics=False,
            verbose=False,
        )
    except Exception as e:
        return None, f"machinevision-toolbox-python's IBVS cannot be built here: {e!r}"
    return ibvs, ""


# --- timing -------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--n", type=int, default=4000, help="starts of the evs and numpy rows")
    ap.add_argument("--steps", type=int, default=1000, help="steps per trajectory (dt = 0.01)")
    ap.add_argument("--quick", action="store_true", help="N = 400, one repeat, no file")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument(
        "--cli-n",
        type=int,
        default=0,
        help=f"also time `evs sweep benches/{CLI_CONFIG} --n CLI_N` (checkpointed) in a fresh "
        "process; issue 12's target is 10⁶ starts in under 10 min",
    )
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    n, steps, repeats = (400, 300, 1) if args.quick else (args.n, args.steps, args.repeats)
    n_numba = max(n // 10, 1)  # one thread: fewer starts, the same cost per trajectory-step
    steps_numpy = min(steps, 200)  # its cost per step does not depend on how many follow
    mvtb_steps = 20 if args.quick else 400

    load_start = os.getloadavg()[0]
    exe = build_visp()
    world, s_star = task_numbers()
    poses = starts(n)
    rot0, pos0 = camera_poses(poses)

    # --- agreement on the nominal start (row 0) ---
    ev = evs.simulate(scenario(steps))
    ev_v = camera_velocity(ev.u[:CHECK_STEPS])
    np_rot, np_pos, np_first = numpy_ibvs(rot0[:1], pos0[:1], world, s_star, steps)
    t0 = time.perf_counter()
    nb_rot, nb_pos, nb_first = numba_ibvs(rot0[:1], pos0[:1], world, s_star, steps)
    numba_compile = time.perf_counter() - t0
    reference = np_first[0]
    notes: list[str] = []
    if exe is not None:
        visp = run_visp(exe, steps, 1, CHECK_STEPS)
        reference = visp["velocity"]
        fin = np.asarray(visp["final_cMo"])
        np_cmo = np_rot[0].T @ (world[0] - np_pos[0])  # the square's corner 0 in the camera
        visp_cmo = rotation(fin[3:]) @ SQUARE[0] + fin[:3]
        checks = {"numpy final corner vs ViSP": float(np.abs(np_cmo - visp_cmo).max())}
    else:
        notes.append(f"ViSP not installed (`{INSTALL_VISP}`): its row is skipped.")
        checks = {}
    checks |= {
        "evs RK4 first velocity": float(np.abs(ev_v[0] - reference[0]).max()),
        "numpy first velocities": float(np.abs(np_first[0] - reference).max()),
        "numba first velocities": float(np.abs(nb_first[0] - reference).max()),
    }
    # RK4 of the continuous loop and the sampled loop part after the first sample.
    ev_end = ev.final_pose
    checks["evs RK4 final pose vs numpy"] = float(
        np.abs(ev_end - body_pose(np_rot[0], np_pos[0])).max()
    )
    checks["numba vs numpy final pose"] = float(
        max(np.abs(nb_rot - np_rot).max(), np.abs(nb_pos - np_pos).max())
    )
    ibvs, why = mvtb_ibvs()
    if ibvs is not None:
        try:
            ibvs.init()
            mv = []
            for _ in range(CHECK_STEPS):
                ibvs.step(0)
                mv.append(np.asarray(ibvs.history[-1].vel, dtype=float) / DT)
            # mvtb records Td.delta() of its normalized SE3.Delta(v dt): apply that to ours.
            from spatialmath import SE3

            ours = np.asarray(SE3.Delta(reference[0] * DT).delta()) / DT
            checks["mvtb first velocity"] = float(np.abs(mv[0] - ours).max())
        except Exception as e:
            ibvs, why = None, f"machinevision-toolbox-python's IBVS.step fails here: {e!r}"
    if ibvs is None:
        notes.append(why)
        print(why)
    tol = {"evs RK4 final pose vs numpy": 1e-2}
    bad = []
    for name, err in checks.items():
        ok = err <= tol.get(name, 1e-9)
        print(f"check {name:34s} {err:.2e} {'ok' if ok else 'FAILED'}")
        if not ok:
            bad.append(name)
    if bad:
        print("agreement failed:", ", ".join(bad), "- no timings")
        return 1

    # --- the rows: (label, unit, workers, count of the unit, run) ---
    ncpu = os.cpu_count() or 1
    sc = scenario(steps)

    def sweep(s: evs.StackScenario, workers: int | None) -> Callable[[], evs.SweepResult]:
        return lambda: evs.sweep(s, poses, workers=workers, progress=False)

    def general(s: evs.StackScenario, workers: int | None) -> Callable[[], evs.SweepResult]:
        # The general loop (heap matrices, one trajectory per task) in the same process.
        def run() -> evs.SweepResult:
            os.environ["EVS_STACK_ENGINE"] = "general"
            try:
                return evs.sweep(s, poses[:n_general], workers=workers, progress=False)
            finally:
                del os.environ["EVS_STACK_ENGINE"]

        return run

    # The paper's 2×2 case through the stack engine and through its dedicated kernel.
    paper_starts = evs.samplers.Annulus(radius=(3.0, 8.0), heading_spread=math.radians(30.0))
    paper_steps = evs.Scenario.paper().steps

    def paper(s: Any) -> Callable[[], evs.SweepResult]:
        return lambda: evs.sweep(s, paper_starts, n=PAPER_N, seed=0, workers=1, progress=False)

    n_general = max(n // 10, 8)  # about 15 times slower: fewer starts, the same cost per step
    rows: list[tuple[str, str, str, int, Callable[[], Any]]] = [
        ("evs.sweep, RK4", "trajectory-step", "1", n * steps, sweep(sc, 1)),
        ("evs.sweep, RK4", "trajectory-step", str(ncpu), n * steps, sweep(sc, None)),
        (
            'evs.sweep, RK4, condition="bound"',
            "trajectory-step",
            "1",
            n * steps,
            sweep(sc.replace(condition="bound"), 1),
        ),
        (
            'evs.sweep, RK4, condition="bound"',
            "trajectory-step",
            str(ncpu),
            n * steps,
            sweep(sc.replace(condition="bound"), None),
        ),
        ("evs.sweep, RK4, general loop", "trajectory-step", "1", n_general * steps, general(sc, 1)),
        (
            "paper 2×2, evs.StackScenario.paper()",
            "trajectory-step",
            "1",
            PAPER_N * paper_steps,
            paper(evs.StackScenario.paper()),
        ),
        (
            "paper 2×2, evs.Scenario.paper() (2×2 kernel)",
            "trajectory-step",
            "1",
            PAPER_N * paper_steps,
            paper(evs.Scenario.paper()),
        ),
        (
            "numpy (vectorized over starts)",
            "trajectory-step",
            "1",
            n * steps_numpy,
            lambda: numpy_ibvs(rot0, pos0, world, s_star, steps_numpy),
        ),
        (
            "numba (@njit, loop over starts)",
            "trajectory-step",
            "1",
            n_numba * steps,
            lambda: numba_ibvs(rot0[:n_numba], pos0[:n_numba], world, s_star, steps),
        ),
    ]
    if ibvs is not None:

        def mvtb() -> None:
            ibvs.init()
            for _ in range(mvtb_steps):
                ibvs.step(0)

        rows.append(("mvtb IBVS.step", "trajectory-step", "1", mvtb_steps, mvtb))
    times: dict[int, list[float]] = {i: [] for i in range(len(rows) + 2)}
    # CPU / wall of each call: the cores a row really got on a shared machine.
    load: dict[int, list[float]] = {i: [] for i in range(len(rows) + 2)}
    for _, _, _, _, fn in rows:  # warm-up: thread pool, first calls
        fn()
    for rep in range(repeats):
        if exe is not None:
            c0, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
            out = run_visp(exe, steps, 3)
            wall, c1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = c1.ru_utime + c1.ru_stime - c0.ru_utime - c0.ru_stime
            for i, key in ((len(rows), "median_law_ns"), (len(rows) + 1, "median_step_ns")):
                times[i].append(out[key][0] * 1e-9)
                load[i].append(cpu / wall)
        for i, (_, _, _, count, fn) in enumerate(rows):
            c, t0 = time.process_time(), time.perf_counter()
            fn()
            wall = time.perf_counter() - t0
            times[i].append(wall / count)
            load[i].append((time.process_time() - c) / wall)
        print(f"repeat {rep + 1}/{repeats} done")

    cli = None
    if args.cli_n > 0:
        from bench_sweep import time_cli

        cli = time_cli(args.cli_n, CLI_CONFIG)

    table: list[tuple[str, str, str, float, float, float]] = []
    if exe is not None:
        for i, unit in ((len(rows), "law evaluation"), (len(rows) + 1, "loop step")):
            t, u = times[i], statistics.median(load[i])
            table.append((f"ViSP 3.5, {unit}", unit, "1", statistics.median(t), min(t), u))
    for i, (label, unit, workers, _, _) in enumerate(rows):
        t, u = times[i], statistics.median(load[i])
        table.append((label, unit, workers, statistics.median(t), min(t), u))
    visp_law = table[0][3] if exe is not None else math.nan
    evs_one = next(r[3] for r in table if r[0] == "evs.sweep, RK4" and r[2] == "1")
    lines = [
        "# The four-point free flyer against ViSP (issue 12)",
        "",
        "ViSP's `tutorial-ibvs-4pts` (λ = 0.5, current interaction, pseudo-inverse, dt = 0.01 s) "
        f"in each row; medians and best of {repeats} interleaved repeats. evs and numpy: "
        f"N = {n} starts around ViSP's start (±{BOX * 100:.0f} cm, ≤ {math.degrees(SPREAD):.0f}°), "
        f"{steps} steps (numpy {steps_numpy}); numba {n_numba} starts; ViSP one loop of {steps} "
        "steps (3 repeats inside each).",
        "",
        "| row | per | workers | CPU / wall | median | best | × ViSP law | × evs RK4, 1 worker |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for label, unit, workers, med, best, used in table:
        lines.append(
            f"| {label} | {unit} | {workers} | {used:.2f} | {fmt(med)} | {fmt(best)} | "
            f"{med / visp_law:.2f} | {med / evs_one:.2f} |"
        )
        print(f"{label:36s} {workers:>2s} worker(s) {fmt(med):>10s} per {unit} (best {fmt(best)})")
    if cli is not None:
        cli_scenario = evs.sweep_config.load(HERE / CLI_CONFIG).scenario
        cli_steps = cli["n"] * cli_scenario.steps
        lines += [
            "",
            f"`{cli['command']}` in a fresh process ({cli_scenario.duration:g} s starts, "
            "checkpointed Parquet, summary "
            f"and plots): {cli['seconds']:.0f} s wall ({cli['seconds'] / 60:.1f} min), "
            f"{cli['cpu_seconds']:.0f} s CPU "
            f"(CPU / wall {cli['cpu_seconds'] / cli['seconds']:.2f}), "
            f"{cli_steps / cli['seconds'] / 1e6:.2f} M trajectory-steps/s, "
            f"peak RSS {cli['peak_children_rss_mib']:.0f} MiB.",
        ]
    lines += [
        "",
        "The × columns are time ratios (median over median): above 1, the row is slower. "
        "CPU / wall is the median over repeats of the call's CPU time over its wall time (ViSP: "
        "the whole process, warm-up included); below the worker count, the machine was busy.",
        "",
        "Agreement on ViSP's start (max abs difference; velocities in m/s and rad/s, poses in m "
        "and rad):",
        "",
        *[f"- {name}: {err:.1e}" for name, err in checks.items()],
        "",
        "- ViSP's law evaluation: 4 `vpPoint::track` + 4 `vpFeatureBuilder::create` + "
        "`vpServo::computeControlLaw`; its loop step adds `vpExponentialMap::direct` and the "
        "pose update. Built with g++ -O3 against Debian's libvisp-dev.",
        "- evs's RK4 step evaluates the law at the 4 stages (4 projections, 4 8 × 6 QR solves, "
        "a Jacobi `cond` at the sample) and "
        "keeps every outcome metric, so its law costs at most a quarter of its step "
        f"({fmt(evs_one / 4)} on one worker); ViSP, numpy, numba and mvtb evaluate it once per "
        "step and hold it (ViSP's loop). evs's real loop, which samples and holds the law too, "
        "assumes the depths at the goal on a camera-only stack, so it is not this task.",
        f"- numba: compile time {numba_compile:.1f} s, excluded.",
        *[f"- {note}" for note in notes],
        f"- command: `{shlex.join(['python', 'benches/bench_stack_ibvs.py', *argv])}`",
        f"- load average (1 min) at the start and the end: {load_start:.1f}, "
        f"{os.getloadavg()[0]:.1f}",
        f"- instruction set dispatched: {evs._core.simd_target()}",
        f"- machine: {machine()}; {datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}",
        "",
    ]
    if not args.quick and args.out:
        args.out.write_text("\n".join(lines))
        print(f"wrote {args.out}")
    return 0


def fmt(seconds: float) -> str:
    if seconds >= 1e-3:
        return f"{seconds * 1e3:.2f} ms"
    if seconds >= 1e-6:
        return f"{seconds * 1e6:.2f} µs"
    return f"{seconds * 1e9:.0f} ns"


if __name__ == "__main__":
    sys.exit(main())
