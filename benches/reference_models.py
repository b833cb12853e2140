"""What a user without evs would write to sweep the extended-visual-servoing closed loop.

Three independent implementations of the loop `evs.simulate` integrates, with the same outcome
metrics as an evs sweep, written from the model alone (none of them imports evs):

* `numpy_sweep`  — numpy vectorized over trajectories, one RK4 loop over time;
* `numba_sweep`  — numba ``@njit(parallel=True)``, ``prange`` over trajectories;
* `scipy_sweep`  — ``scipy.integrate.solve_ivp`` per trajectory (adaptive, with events).

The model (Zhang & Cowan 2003, §4–5). Unicycle pose q = (x, y, θ), world target p_w; the target
in the body frame p = R(θ)ᵀ(p_w − (x, y)) = (px, py); features s = (γ, δ) = (λ py/px, |p|);
η = √(γ² + λ²); the law u = J⁻¹ K (s* − s) with J⁻¹ = [[0, −η/λ], [−λ/η², −γ/(δλ)]]; the pose rate
(u1 cos θ, u1 sin θ, u2). Classic RK4 at dt with the law evaluated at every stage.

A trajectory stops early, keeping the outcome of its last valid sample, when a sample or an RK4
stage leaves the domain of the law: target lost (px ≤ 0), collision (δ ≤ max(min_range, 1e-9)),
numerical failure (a non-finite body point, control or state).

Outcome columns (dict of numpy arrays, one row per trajectory): ``final_pose`` (N,3), ``final_s``
(N,2), ``final_error`` (N,2) = s − s*, ``converged``, ``convergence_time`` (start of the last stretch
with ‖s − s*‖ < tolerance lasting to the end; NaN unless converged), ``path_length`` (sum of the
chords between samples), ``min_range``, ``max_abs_bearing``, ``peak_abs_u`` (N,2), ``status``
(int8 codes `STATUSES`), ``samples``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Status codes, in the order of ``evs.STATUSES``.
STATUSES = ("converged", "not_converged", "target_lost", "collision", "numerical_failure")
CONVERGED, NOT_CONVERGED, TARGET_LOST, COLLISION, NUMERICAL_FAILURE = range(5)

#: Ranges at or below this are a collision whatever min_range says (the law is undefined at p = 0).
RANGE_FLOOR = 1e-9


@dataclass(frozen=True)
class Model:
    """The scenario shared by every trajectory of a sweep (the paper's Section 5 by default)."""

    target: tuple[float, float] = (6.0, 3.0)
    focal_length: float = 1.0
    desired: tuple[float, float] = (0.0, 2.0)
    dt: float = 0.01
    steps: int = 2000
    tolerance: float = 1e-3
    min_range: float = 0.0

    @property
    def range_floor(self) -> float:
        return max(self.min_range, RANGE_FLOOR)


def sample_workload(n: int, seed: int, target=(6.0, 3.0), r_min=3.0, r_max=8.0,
                    heading_spread_deg=30.0, gain_low=0.5, gain_high=2.0):
    """N random starts and diagonal gains: positions uniform (by area) in the annulus r_min..r_max
    around the target, heading so that the target lies within ±heading_spread of the optical
    axis, each gain entry uniform in [gain_low, gain_high]. Returns poses (N,3), gains (N,2)."""
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.uniform(r_min**2, r_max**2, n))
    phi = rng.uniform(-np.pi, np.pi, n)
    x = target[0] + r * np.cos(phi)
    y = target[1] + r * np.sin(phi)
    bearing = np.arctan2(target[1] - y, target[0] - x)
    theta = bearing + np.radians(rng.uniform(-heading_spread_deg, heading_spread_deg, n))
    poses = np.column_stack([x, y, theta])
    gains = rng.uniform(gain_low, gain_high, (n, 2))
    return np.ascontiguousarray(poses), np.ascontiguousarray(gains)


def _empty_outcome(n: int) -> dict[str, np.ndarray]:
    nan = np.nan
    return {
        "final_pose": np.full((n, 3), nan),
        "final_s": np.full((n, 2), nan),
        "final_error": np.full((n, 2), nan),
        "converged": np.zeros(n, bool),
        "convergence_time": np.full(n, nan),
        "path_length": np.zeros(n),
        "min_range": np.full(n, np.inf),
        "max_abs_bearing": np.zeros(n),
        "peak_abs_u": np.zeros((n, 2)),
        "status": np.full(n, NOT_CONVERGED, np.int8),
        "samples": np.zeros(n, np.int64),
    }


# ---------------------------------------------------------------------------------------------
# numpy: vectorized over trajectories
# ---------------------------------------------------------------------------------------------

def _np_law(m: Model, x, y, th, k1, k2):
    """Features, control and the stage status code (0 = fine) at poses (x, y, th), arrays."""
    lam = m.focal_length
    c, s = np.cos(th), np.sin(th)
    dx, dy = m.target[0] - x, m.target[1] - y
    px = c * dx + s * dy
    py = -s * dx + c * dy
    gamma = lam * py / px
    delta = np.sqrt(px * px + py * py)
    eta = np.sqrt(gamma * gamma + lam * lam)
    v0 = k1 * (m.desired[0] - gamma)
    v1 = k2 * (m.desired[1] - delta)
    u1 = (-eta / lam) * v1
    u2 = (-lam / (eta * eta)) * v0 + (-gamma / (delta * lam)) * v1
    ok = (px > 0.0) & (delta > m.range_floor) & np.isfinite(u1) & np.isfinite(u2)
    code = None
    if not ok.all():
        # Rare: name the reason, in the order the checks are made.
        code = np.select(
            [~(np.isfinite(px) & np.isfinite(py)), ~(px > 0.0), ~(delta > m.range_floor), ~ok],
            [NUMERICAL_FAILURE, TARGET_LOST, COLLISION, NUMERICAL_FAILURE], 0).astype(np.int8)
    return gamma, delta, u1, u2, c, s, code


def _np_first_failure(code, new):
    if new is None:
        return code
    if code is None:
        return new
    return np.where(code != 0, code, new)


#: Trajectories per numpy block: arrays of this size stay in cache, which measured ~20% faster
#: here than one block of 10^5 (see benches/README.md).
NUMPY_BLOCK = 16384


def numpy_sweep(m: Model, poses: np.ndarray, gains: np.ndarray, block: int = NUMPY_BLOCK) -> dict[str, np.ndarray]:
    """The trajectories in blocks of `block`, each block vectorized over its trajectories."""
    n = len(poses)
    parts = [_numpy_block(m, poses[i:i + block], gains[i:i + block]) for i in range(0, n, block)]
    if len(parts) == 1:
        return parts[0]
    if not parts:
        out = _empty_outcome(0)
        _finish(m, out)
        return out
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _numpy_block(m: Model, poses: np.ndarray, gains: np.ndarray) -> dict[str, np.ndarray]:
    """All trajectories advance together; one that stops is written out and leaves the arrays."""
    n = len(poses)
    out = _empty_outcome(n)
    st = {  # working state, one entry per running trajectory
        "idx": np.arange(n),
        "x": np.array(poses[:, 0], dtype=np.float64),
        "y": np.array(poses[:, 1], dtype=np.float64),
        "th": np.array(poses[:, 2], dtype=np.float64),
        "k1": np.array(gains[:, 0], dtype=np.float64),
        "k2": np.array(gains[:, 1], dtype=np.float64),
        # what was recorded at the last sample (the outcome if the run stops now)
        "qx": np.array(poses[:, 0], dtype=np.float64),
        "qy": np.array(poses[:, 1], dtype=np.float64),
        "qt": np.array(poses[:, 2], dtype=np.float64),
        "gamma": np.zeros(n), "delta": np.zeros(n),
        "path": np.zeros(n), "rmin": np.full(n, np.inf), "gmax": np.zeros(n),
        "u1max": np.zeros(n), "u2max": np.zeros(n),
        "since": np.full(n, np.nan),  # start of the current stretch inside the tolerance
        "samples": np.zeros(n, np.int64),
    }

    def retire(keep: np.ndarray, status: np.ndarray) -> None:
        """Writes the outcome of the trajectories not in `keep` and drops them from the state."""
        gone = ~keep
        i = st["idx"][gone]
        out["final_pose"][i] = np.column_stack([st["qx"][gone], st["qy"][gone], st["qt"][gone]])
        out["final_s"][i] = np.column_stack([st["gamma"][gone], st["delta"][gone]])
        out["path_length"][i] = st["path"][gone]
        out["min_range"][i] = st["rmin"][gone]
        out["max_abs_bearing"][i] = st["gmax"][gone]
        out["peak_abs_u"][i] = np.column_stack([st["u1max"][gone], st["u2max"][gone]])
        out["status"][i] = status[gone]
        out["convergence_time"][i] = np.where(status[gone] == CONVERGED, st["since"][gone], np.nan)
        out["samples"][i] = st["samples"][gone]
        for key in st:
            st[key] = st[key][keep]

    h, dt, w = 0.5 * m.dt, m.dt, m.dt / 6.0
    g_star, d_star, tol = m.desired[0], m.desired[1], m.tolerance
    with np.errstate(all="ignore"):
        for k in range(m.steps + 1):
            if len(st["idx"]) == 0:
                break
            x, y, th, k1, k2 = st["x"], st["y"], st["th"], st["k1"], st["k2"]
            gamma, delta, u1, u2, c, s, code = _np_law(m, x, y, th, k1, k2)
            if code is not None:  # the sample is out of the domain: stop before recording it
                keep = code == 0
                retire(keep, code)
                x, y, th, k1, k2 = st["x"], st["y"], st["th"], st["k1"], st["k2"]
                gamma, delta, u1, u2, c, s = gamma[keep], delta[keep], u1[keep], u2[keep], c[keep], s[keep]
            # record the sample
            t = k * dt
            cx, cy = x - st["qx"], y - st["qy"]
            st["path"] += np.sqrt(cx * cx + cy * cy)
            st["qx"], st["qy"], st["qt"] = x, y, th
            st["gamma"], st["delta"] = gamma, delta
            np.minimum(st["rmin"], delta, out=st["rmin"])
            np.maximum(st["gmax"], np.abs(gamma), out=st["gmax"])
            np.maximum(st["u1max"], np.abs(u1), out=st["u1max"])
            np.maximum(st["u2max"], np.abs(u2), out=st["u2max"])
            e0, e1 = gamma - g_star, delta - d_star
            inside = np.sqrt(e0 * e0 + e1 * e1) < tol
            since = st["since"]
            st["since"] = np.where(inside, np.where(np.isnan(since), t, since), np.nan)
            st["samples"] += 1
            if k == m.steps:
                break
            # one RK4 step; stage 1 is the law at the sample just recorded
            r1x, r1y, r1t = u1 * c, u1 * s, u2
            _, _, b1, b2, c2, s2, e2 = _np_law(m, x + r1x * h, y + r1y * h, th + r1t * h, k1, k2)
            r2x, r2y, r2t = b1 * c2, b1 * s2, b2
            _, _, b1, b2, c3, s3, e3 = _np_law(m, x + r2x * h, y + r2y * h, th + r2t * h, k1, k2)
            r3x, r3y, r3t = b1 * c3, b1 * s3, b2
            _, _, b1, b2, c4, s4, e4 = _np_law(m, x + r3x * dt, y + r3y * dt, th + r3t * dt, k1, k2)
            r4x, r4y, r4t = b1 * c4, b1 * s4, b2
            nx = x + (r1x + (r2x + r3x) * 2.0 + r4x) * w
            ny = y + (r1y + (r2y + r3y) * 2.0 + r4y) * w
            nt = th + (r1t + (r2t + r3t) * 2.0 + r4t) * w
            code = _np_first_failure(_np_first_failure(e2, e3), e4)
            finite = np.isfinite(nx) & np.isfinite(ny) & np.isfinite(nt)
            if code is not None or not finite.all():
                code = np.zeros(len(nx), np.int8) if code is None else code
                code = np.where((code == 0) & ~finite, np.int8(NUMERICAL_FAILURE), code)
                keep = code == 0
                retire(keep, code)
                nx, ny, nt = nx[keep], ny[keep], nt[keep]
            st["x"], st["y"], st["th"] = nx, ny, nt
    # the rest ran to the end
    status = np.where(np.isnan(st["since"]), NOT_CONVERGED, CONVERGED).astype(np.int8)
    retire(np.zeros(len(status), bool), status)
    _finish(m, out)
    return out


def _finish(m: Model, out: dict[str, np.ndarray]) -> None:
    out["final_error"] = out["final_s"] - np.asarray(m.desired)
    out["converged"] = out["status"] == CONVERGED


# ---------------------------------------------------------------------------------------------
# numba: one scalar loop per trajectory, prange over trajectories
# ---------------------------------------------------------------------------------------------

def _build_numba():
    from numba import njit, prange

    @njit(fastmath=False, inline="always")
    def law(tx, ty, lam, g_star, d_star, floor, k1, k2, x, y, th):
        c = math.cos(th)
        s = math.sin(th)
        dx = tx - x
        dy = ty - y
        px = c * dx + s * dy
        py = -s * dx + c * dy
        if not (math.isfinite(px) and math.isfinite(py)):
            return NUMERICAL_FAILURE, 0.0, 0.0, 0.0, 0.0, c, s
        if not px > 0.0:
            return TARGET_LOST, 0.0, 0.0, 0.0, 0.0, c, s
        gamma = lam * py / px
        delta = math.sqrt(px * px + py * py)
        if not delta > floor:
            return COLLISION, gamma, delta, 0.0, 0.0, c, s
        eta = math.sqrt(gamma * gamma + lam * lam)
        v0 = k1 * (g_star - gamma)
        v1 = k2 * (d_star - delta)
        u1 = (-eta / lam) * v1
        u2 = (-lam / (eta * eta)) * v0 + (-gamma / (delta * lam)) * v1
        if not (math.isfinite(u1) and math.isfinite(u2)):
            return NUMERICAL_FAILURE, gamma, delta, u1, u2, c, s
        return 0, gamma, delta, u1, u2, c, s

    @njit(parallel=True, fastmath=False)
    def sweep(poses, gains, tx, ty, lam, g_star, d_star, dt, steps, tol, floor,
              final_pose, final_s, convergence_time, path_length, min_range, max_abs_bearing,
              peak_abs_u, status, samples):
        n = poses.shape[0]
        h = 0.5 * dt
        w = dt / 6.0
        for i in prange(n):
            x, y, th = poses[i, 0], poses[i, 1], poses[i, 2]
            k1, k2 = gains[i, 0], gains[i, 1]
            qx, qy, qt = x, y, th  # last recorded sample
            gamma_r, delta_r = 0.0, 0.0
            path, rmin, gmax, u1max, u2max = 0.0, math.inf, 0.0, 0.0, 0.0
            since = math.nan
            stopped = 0
            count = 0
            for k in range(steps + 1):
                code, gamma, delta, u1, u2, c, s = law(tx, ty, lam, g_star, d_star, floor, k1, k2, x, y, th)
                if code != 0:
                    stopped = code
                    break
                t = k * dt
                cx, cy = x - qx, y - qy
                path += math.sqrt(cx * cx + cy * cy)
                qx, qy, qt = x, y, th
                gamma_r, delta_r = gamma, delta
                rmin = min(rmin, delta)
                gmax = max(gmax, abs(gamma))
                u1max = max(u1max, abs(u1))
                u2max = max(u2max, abs(u2))
                e0, e1 = gamma - g_star, delta - d_star
                if math.sqrt(e0 * e0 + e1 * e1) < tol:
                    if math.isnan(since):
                        since = t
                else:
                    since = math.nan
                count += 1
                if k == steps:
                    break
                r1x, r1y, r1t = u1 * c, u1 * s, u2
                code, _, _, b1, b2, c2, s2 = law(tx, ty, lam, g_star, d_star, floor, k1, k2,
                                                 x + r1x * h, y + r1y * h, th + r1t * h)
                if code != 0:
                    stopped = code
                    break
                r2x, r2y, r2t = b1 * c2, b1 * s2, b2
                code, _, _, b1, b2, c3, s3 = law(tx, ty, lam, g_star, d_star, floor, k1, k2,
                                                 x + r2x * h, y + r2y * h, th + r2t * h)
                if code != 0:
                    stopped = code
                    break
                r3x, r3y, r3t = b1 * c3, b1 * s3, b2
                code, _, _, b1, b2, c4, s4 = law(tx, ty, lam, g_star, d_star, floor, k1, k2,
                                                 x + r3x * dt, y + r3y * dt, th + r3t * dt)
                if code != 0:
                    stopped = code
                    break
                r4x, r4y, r4t = b1 * c4, b1 * s4, b2
                nx = x + (r1x + (r2x + r3x) * 2.0 + r4x) * w
                ny = y + (r1y + (r2y + r3y) * 2.0 + r4y) * w
                nt = th + (r1t + (r2t + r3t) * 2.0 + r4t) * w
                if not (math.isfinite(nx) and math.isfinite(ny) and math.isfinite(nt)):
                    stopped = NUMERICAL_FAILURE
                    break
                x, y, th = nx, ny, nt
            final_pose[i, 0], final_pose[i, 1], final_pose[i, 2] = qx, qy, qt
            final_s[i, 0], final_s[i, 1] = gamma_r, delta_r
            path_length[i] = path
            min_range[i] = rmin
            max_abs_bearing[i] = gmax
            peak_abs_u[i, 0], peak_abs_u[i, 1] = u1max, u2max
            samples[i] = count
            if stopped != 0:
                status[i] = stopped
                convergence_time[i] = math.nan
            elif math.isnan(since):
                status[i] = NOT_CONVERGED
                convergence_time[i] = math.nan
            else:
                status[i] = CONVERGED
                convergence_time[i] = since

    return sweep


_NUMBA_KERNEL = None


def numba_sweep(m: Model, poses: np.ndarray, gains: np.ndarray) -> dict[str, np.ndarray]:
    """The first call compiles the kernel (see the bench's warm-up)."""
    global _NUMBA_KERNEL
    if _NUMBA_KERNEL is None:
        _NUMBA_KERNEL = _build_numba()
    n = len(poses)
    out = _empty_outcome(n)
    _NUMBA_KERNEL(np.ascontiguousarray(poses, dtype=np.float64), np.ascontiguousarray(gains, dtype=np.float64),
                  float(m.target[0]), float(m.target[1]), float(m.focal_length), float(m.desired[0]),
                  float(m.desired[1]), float(m.dt), int(m.steps), float(m.tolerance), float(m.range_floor),
                  out["final_pose"], out["final_s"], out["convergence_time"], out["path_length"],
                  out["min_range"], out["max_abs_bearing"], out["peak_abs_u"], out["status"], out["samples"])
    _finish(m, out)
    return out


# ---------------------------------------------------------------------------------------------
# scipy: solve_ivp per trajectory (adaptive step), outcome sampled on the fixed grid k·dt
# ---------------------------------------------------------------------------------------------

def scipy_sweep(m: Model, poses: np.ndarray, gains: np.ndarray, method: str = "DOP853",
                rtol: float = 1e-10, atol: float = 1e-12) -> dict[str, np.ndarray]:
    """One `solve_ivp` per trajectory with terminal events for the target leaving the half-plane
    in front of the camera and for the range reaching the floor. The solver picks its own steps;
    the metrics are computed on the samples t = k·dt, k = 0..steps, as for the fixed-step runs."""
    from scipy.integrate import solve_ivp

    tx, ty = m.target
    lam, (g_star, d_star), floor = m.focal_length, m.desired, m.range_floor
    t_end = m.steps * m.dt
    t_eval = np.arange(m.steps + 1) * m.dt
    t_eval[-1] = t_end
    n = len(poses)
    out = _empty_outcome(n)

    def body(q):
        c, s = math.cos(q[2]), math.sin(q[2])
        dx, dy = tx - q[0], ty - q[1]
        return c * dx + s * dy, -s * dx + c * dy

    def lost(t, q):
        return body(q)[0]

    def collision(t, q):
        px, py = body(q)
        return math.sqrt(px * px + py * py) - floor

    lost.terminal = collision.terminal = True
    lost.direction = collision.direction = -1.0

    for i in range(n):
        k1, k2 = float(gains[i, 0]), float(gains[i, 1])

        def rhs(t, q):
            c, s = math.cos(q[2]), math.sin(q[2])
            dx, dy = tx - q[0], ty - q[1]
            px, py = c * dx + s * dy, -s * dx + c * dy
            if px == 0.0:
                return (math.nan, math.nan, math.nan)
            gamma = lam * py / px
            delta = math.sqrt(px * px + py * py)
            eta = math.sqrt(gamma * gamma + lam * lam)
            v0, v1 = k1 * (g_star - gamma), k2 * (d_star - delta)
            u1 = (-eta / lam) * v1
            u2 = (-lam / (eta * eta)) * v0 + (-gamma / (delta * lam)) * v1
            return (u1 * c, u1 * s, u2)

        with np.errstate(all="ignore"):
            sol = solve_ivp(rhs, (0.0, t_end), poses[i], method=method, t_eval=t_eval, rtol=rtol, atol=atol,
                            events=(lost, collision))
        q = sol.y.T
        ok = np.all(np.isfinite(q), axis=1)
        q = q[: len(q) if ok.all() else int(np.argmin(ok))]
        if sol.status == -1 or len(q) < len(sol.t):
            stopped = NUMERICAL_FAILURE
        elif sol.status == 1:
            stopped = TARGET_LOST if len(sol.t_events[0]) else COLLISION
        else:
            stopped = 0
        _scipy_outcome(m, out, i, q, k1, k2, stopped)
    _finish(m, out)
    return out


def _scipy_outcome(m: Model, out, i, q, k1, k2, stopped) -> None:
    """Metrics of one trajectory from its samples q (n,3), numpy over the samples."""
    if len(q) == 0:
        out["status"][i] = stopped or NUMERICAL_FAILURE
        return
    lam, (g_star, d_star) = m.focal_length, m.desired
    c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
    dx, dy = m.target[0] - q[:, 0], m.target[1] - q[:, 1]
    px, py = c * dx + s * dy, -s * dx + c * dy
    gamma, delta = lam * py / px, np.sqrt(px * px + py * py)
    eta = np.sqrt(gamma * gamma + lam * lam)
    v0, v1 = k1 * (g_star - gamma), k2 * (d_star - delta)
    u1 = (-eta / lam) * v1
    u2 = (-lam / (eta * eta)) * v0 + (-gamma / (delta * lam)) * v1
    out["final_pose"][i] = q[-1]
    out["final_s"][i] = gamma[-1], delta[-1]
    cx, cy = np.diff(q[:, 0]), np.diff(q[:, 1])
    out["path_length"][i] = np.sqrt(cx * cx + cy * cy).sum()
    out["min_range"][i] = delta.min()
    out["max_abs_bearing"][i] = np.abs(gamma).max()
    out["peak_abs_u"][i] = np.abs(u1).max(), np.abs(u2).max()
    out["samples"][i] = len(q)
    e0, e1 = gamma - g_star, delta - d_star
    inside = np.sqrt(e0 * e0 + e1 * e1) < m.tolerance
    if stopped:
        out["status"][i] = stopped
    elif inside[-1]:
        outside = np.flatnonzero(~inside)
        first = outside[-1] + 1 if len(outside) else 0
        out["status"][i] = CONVERGED
        out["convergence_time"][i] = first * m.dt
    else:
        out["status"][i] = NOT_CONVERGED
