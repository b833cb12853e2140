"""What a user without evs would write to sweep the extended-visual-servoing closed loop.

Independent implementations of the loop that `evs.simulate` integrates, with the same outcome
metrics as an evs sweep, written from the model alone (none of them imports evs):

* `numpy_sweep`  — numpy vectorized over trajectories, one RK4 loop over time;
* `numba_sweep`  — numba ``@njit(parallel=True)``, ``prange`` over trajectories, fastmath off;
* `scipy_sweep`  — ``scipy.integrate.solve_ivp`` per trajectory (adaptive, with events).

The model (Zhang & Cowan 2003, §4–5). World target p_w; the target in the body frame
p = R(θ)ᵀ(p_w − (x, y)) = (px, py); features s = (γ, δ) = (λ py/px, |p|); η = √(γ² + λ²); the law
u = J⁻¹ K (s* − s), J⁻¹ = [[0, −η/λ], [−λ/η², −γ/(δλ)]]; classic RK4 at dt, the law evaluated at
every stage. Two sets of coordinates for the same loop (``chart=``):

* ``"world"`` (what the model states, and what a user writes first): the unicycle pose
  q = (x, y, θ) with q̇ = (u1 cos θ, u1 sin θ, u2); the path length is the sum of the chords
  between samples. Two trigonometric calls per RK4 stage.
* ``"landmark"`` (the coordinates evs integrates in): q = (px, py, θ, arc) with the landmark
  kinematics ṗ = J_ℓ M u = (py u2 − u1, −px u2), θ̇ = u2, arc' = |u1|; the world pose is
  recovered as (x, y) = p_w − R(θ) p; the path length is the arc length. No trigonometry in
  the loop. Same flow, so the two agree to RK4's truncation error (~1e-9 at dt = 0.01).

A trajectory stops early, keeping the outcome of its last valid sample, when a sample or an RK4
stage leaves the domain of the law: target lost (px ≤ 0), collision (δ ≤ max(min_range, 1e-9)),
numerical failure (a non-finite body point, control or state).

Gains are rows of K: (N, 2) for K = diag(k1, k2), or (N, 2, 2) full matrices.

Outcome columns (dict of numpy arrays, one row per trajectory): ``final_pose`` (N,3),
``final_features`` (N,2), ``final_error`` (N,2) = s − s*, ``converged``, ``convergence_time``
(start of the last stretch with ‖s − s*‖ < tolerance lasting to the end; NaN unless converged),
``path_length``,
``min_range``, ``max_abs_bearing``, ``peak_input`` (N,2), ``status`` (int8 codes `STATUSES`),
``samples`` (samples simulated; 0 if the start itself is outside the domain, and then the
feature metrics are NaN).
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

CHARTS = ("world", "landmark")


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


def sample_workload(
    n: int,
    seed: int,
    target=(6.0, 3.0),
    r_min=3.0,
    r_max=8.0,
    heading_spread_deg=30.0,
    gain_low=0.5,
    gain_high=2.0,
):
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


def gain_rows(gains: np.ndarray) -> np.ndarray:
    """(N, 4) rows (K00, K01, K10, K11) of (N, 2) diagonal or (N, 2, 2) full gains."""
    g = np.asarray(gains, dtype=np.float64)
    if g.ndim == 2 and g.shape[1] == 2:
        z = np.zeros(len(g))
        return np.column_stack([g[:, 0], z, z, g[:, 1]])
    if g.ndim == 3 and g.shape[1:] == (2, 2):
        return np.ascontiguousarray(g.reshape(len(g), 4))
    raise ValueError(f"gains must be (N, 2) or (N, 2, 2), got {g.shape}")


def _empty_outcome(n: int) -> dict[str, np.ndarray]:
    nan = np.nan
    return {
        "final_pose": np.full((n, 3), nan),
        "final_features": np.full((n, 2), nan),
        "final_error": np.full((n, 2), nan),
        "converged": np.zeros(n, bool),
        "convergence_time": np.full(n, nan),
        "path_length": np.zeros(n),
        "min_range": np.full(n, np.inf),
        "max_abs_bearing": np.zeros(n),
        "peak_input": np.zeros((n, 2)),
        "status": np.full(n, NOT_CONVERGED, np.int8),
        "samples": np.zeros(n, np.int64),
    }


def _finish(m: Model, out: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    none = out["samples"] == 0  # nothing observed: no feature metrics
    for k in ("final_features", "min_range", "max_abs_bearing", "peak_input"):
        out[k][none] = np.nan
    out["final_error"] = out["final_features"] - np.asarray(m.desired)
    out["converged"] = out["status"] == CONVERGED
    return out


def _check_chart(chart: str) -> None:
    if chart not in CHARTS:
        raise ValueError(f"chart must be one of {CHARTS}, got {chart!r}")


# ---------------------------------------------------------------------------------------------
# numpy: vectorized over trajectories
# ---------------------------------------------------------------------------------------------


def _np_law(m: Model, px, py, k):
    """Features, control and the status code (None: all fine) at body-frame targets (px, py)."""
    lam = m.focal_length
    gamma = lam * py / px
    delta = np.sqrt(px * px + py * py)
    eta = np.sqrt(gamma * gamma + lam * lam)
    e0, e1 = m.desired[0] - gamma, m.desired[1] - delta
    if k[1] is None:  # diagonal K
        v0, v1 = k[0] * e0, k[3] * e1
    else:
        v0, v1 = k[0] * e0 + k[1] * e1, k[2] * e0 + k[3] * e1
    u1 = (-eta / lam) * v1
    u2 = (-lam / (eta * eta)) * v0 + (-gamma / (delta * lam)) * v1
    ok = (px > 0.0) & (delta > m.range_floor) & np.isfinite(u1) & np.isfinite(u2)
    code = None
    if not ok.all():  # rare: name the reason, in the order the checks are made
        code = np.select(
            [~(np.isfinite(px) & np.isfinite(py)), ~(px > 0.0), ~(delta > m.range_floor), ~ok],
            [NUMERICAL_FAILURE, TARGET_LOST, COLLISION, NUMERICAL_FAILURE],
            0,
        ).astype(np.int8)
    return gamma, delta, u1, u2, code


def _np_body(m: Model, x, y, th):
    c, s = np.cos(th), np.sin(th)
    dx, dy = m.target[0] - x, m.target[1] - y
    return c * dx + s * dy, -s * dx + c * dy, c, s


class _WorldRate:
    """q = (x, y, θ); q̇ = (u1 cos θ, u1 sin θ, u2)."""

    size = 3

    @staticmethod
    def start(m, poses):
        return [np.array(poses[:, j], dtype=np.float64) for j in range(3)]

    @staticmethod
    def rate(m, q, k):
        px, py, c, s = _np_body(m, q[0], q[1], q[2])
        gamma, delta, u1, u2, code = _np_law(m, px, py, k)
        return (u1 * c, u1 * s, u2), gamma, delta, u1, u2, code

    @staticmethod
    def pose(m, q):
        return q[0], q[1], q[2]


class _LandmarkRate:
    """q = (px, py, θ, arc); q̇ = (py u2 − u1, −px u2, u2, |u1|)."""

    size = 4

    @staticmethod
    def start(m, poses):
        x, y, th = (np.array(poses[:, j], dtype=np.float64) for j in range(3))
        px, py, _, _ = _np_body(m, x, y, th)
        return [px, py, th, np.zeros(len(x))]

    @staticmethod
    def rate(m, q, k):
        px, py = q[0], q[1]
        gamma, delta, u1, u2, code = _np_law(m, px, py, k)
        return (py * u2 - u1, -px * u2, u2, np.abs(u1)), gamma, delta, u1, u2, code

    @staticmethod
    def pose(m, q):
        c, s = np.cos(q[2]), np.sin(q[2])
        return m.target[0] - (c * q[0] - s * q[1]), m.target[1] - (s * q[0] + c * q[1]), q[2]


def _first_failure(code, new):
    if new is None:
        return code
    if code is None:
        return new
    return np.where(code != 0, code, new)


#: Trajectories per numpy block: arrays of this size stay in cache, which measured ~20% faster
#: here than one block of 10^5 (see benches/README.md).
NUMPY_BLOCK = 16384


def numpy_sweep(
    m: Model, poses: np.ndarray, gains: np.ndarray, chart: str = "world", block: int = NUMPY_BLOCK
) -> dict[str, np.ndarray]:
    """The trajectories in blocks of `block`, each block vectorized over its trajectories."""
    _check_chart(chart)
    n = len(poses)
    parts = [
        _numpy_block(m, poses[i : i + block], gains[i : i + block], chart)
        for i in range(0, n, block)
    ]
    if len(parts) == 1:
        return parts[0]
    if not parts:
        return _finish(m, _empty_outcome(0))
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _numpy_block(
    m: Model, poses: np.ndarray, gains: np.ndarray, chart: str
) -> dict[str, np.ndarray]:
    """All trajectories advance together; one that stops is written out and leaves the arrays."""
    f = _WorldRate if chart == "world" else _LandmarkRate
    n = len(poses)
    out = _empty_outcome(n)
    kr = gain_rows(gains)
    full = bool(np.any(kr[:, 1] != 0) or np.any(kr[:, 2] != 0))
    q = f.start(m, poses)
    st = {  # per running trajectory
        "idx": np.arange(n),
        "k0": kr[:, 0].copy(),
        "k1": kr[:, 1].copy(),
        "k2": kr[:, 2].copy(),
        "k3": kr[:, 3].copy(),
        # the state at the last sample recorded (the outcome if the run stops now)
        "r0": q[0].copy(),
        "r1": q[1].copy(),
        "r2": q[2].copy(),
        "gamma": np.zeros(n),
        "delta": np.zeros(n),
        "path": np.zeros(n),
        "rmin": np.full(n, np.inf),
        "gmax": np.zeros(n),
        "u1max": np.zeros(n),
        "u2max": np.zeros(n),
        "since": np.full(n, np.nan),  # start of the current stretch inside the tolerance
        "samples": np.zeros(n, np.int64),
    }

    def retire(keep: np.ndarray, status: np.ndarray) -> None:
        """Writes the outcome of the trajectories not in `keep` and drops them from the state."""
        nonlocal q
        gone = ~keep
        i = st["idx"][gone]
        out["final_pose"][i] = np.column_stack(
            f.pose(m, [st["r0"][gone], st["r1"][gone], st["r2"][gone]])
        )
        out["final_features"][i] = np.column_stack([st["gamma"][gone], st["delta"][gone]])
        out["path_length"][i] = st["path"][gone]
        out["min_range"][i] = st["rmin"][gone]
        out["max_abs_bearing"][i] = st["gmax"][gone]
        out["peak_input"][i] = np.column_stack([st["u1max"][gone], st["u2max"][gone]])
        out["status"][i] = status[gone]
        out["convergence_time"][i] = np.where(status[gone] == CONVERGED, st["since"][gone], np.nan)
        out["samples"][i] = st["samples"][gone]
        for key in st:
            st[key] = st[key][keep]
        q = [c[keep] for c in q]

    h, dt, w = 0.5 * m.dt, m.dt, m.dt / 6.0
    g_star, d_star, tol2 = m.desired[0], m.desired[1], m.tolerance * m.tolerance
    with np.errstate(all="ignore"):
        for step in range(m.steps + 1):
            if len(st["idx"]) == 0:
                break
            k = (st["k0"], st["k1"] if full else None, st["k2"], st["k3"])
            r1, gamma, delta, u1, u2, code = f.rate(m, q, k)
            if code is not None:  # the sample is out of the domain: stop before recording it
                keep = code == 0
                retire(keep, code)
                k = (st["k0"], st["k1"] if full else None, st["k2"], st["k3"])
                r1 = [c[keep] for c in r1]
                gamma, delta, u1, u2 = gamma[keep], delta[keep], u1[keep], u2[keep]
            # record the sample
            if chart == "world":  # chords between samples
                cx, cy = q[0] - st["r0"], q[1] - st["r1"]
                st["path"] += np.sqrt(cx * cx + cy * cy)
            else:  # the integrated arc length
                st["path"] = q[3]
            st["r0"], st["r1"], st["r2"] = q[0], q[1], q[2]
            st["gamma"], st["delta"] = gamma, delta
            np.minimum(st["rmin"], delta, out=st["rmin"])
            np.maximum(st["gmax"], np.abs(gamma), out=st["gmax"])
            np.maximum(st["u1max"], np.abs(u1), out=st["u1max"])
            np.maximum(st["u2max"], np.abs(u2), out=st["u2max"])
            e0, e1 = gamma - g_star, delta - d_star
            inside = e0 * e0 + e1 * e1 < tol2
            since = st["since"]
            st["since"] = np.where(inside, np.where(np.isnan(since), step * dt, since), np.nan)
            st["samples"] += 1
            if step == m.steps:
                break
            # one RK4 step; stage 1 is the law at the sample just recorded
            r2, _, _, _, _, e2 = f.rate(m, [a + b * h for a, b in zip(q, r1, strict=True)], k)
            r3, _, _, _, _, e3 = f.rate(m, [a + b * h for a, b in zip(q, r2, strict=True)], k)
            r4, _, _, _, _, e4 = f.rate(m, [a + b * dt for a, b in zip(q, r3, strict=True)], k)
            nq = [
                a + (b1 + (b2 + b3) * 2.0 + b4) * w
                for a, b1, b2, b3, b4 in zip(q, r1, r2, r3, r4, strict=True)
            ]
            code = _first_failure(_first_failure(e2, e3), e4)
            finite = np.logical_and.reduce([np.isfinite(c) for c in nq])
            if code is not None or not finite.all():
                code = np.zeros(len(finite), np.int8) if code is None else code
                code = np.where((code == 0) & ~finite, np.int8(NUMERICAL_FAILURE), code)
                keep = code == 0
                retire(keep, code)
                nq = [c[keep] for c in nq]
            q = nq
    # the rest ran to the end
    status = np.where(np.isnan(st["since"]), NOT_CONVERGED, CONVERGED).astype(np.int8)
    retire(np.zeros(len(status), bool), status)
    return _finish(m, out)


# ---------------------------------------------------------------------------------------------
# numba: one scalar loop per trajectory, prange over trajectories
# ---------------------------------------------------------------------------------------------


def _build_numba():
    from numba import njit, prange

    @njit(fastmath=False, inline="always")
    def law(lam, g_star, d_star, floor, k0, k1, k2, k3, full, px, py):
        """(code, γ, δ, u1, u2) at the body-frame target (px, py)."""
        if not (math.isfinite(px) and math.isfinite(py)):
            return NUMERICAL_FAILURE, 0.0, 0.0, 0.0, 0.0
        if not px > 0.0:
            return TARGET_LOST, 0.0, 0.0, 0.0, 0.0
        gamma = lam * py / px
        delta = math.sqrt(px * px + py * py)
        if not delta > floor:
            return COLLISION, gamma, delta, 0.0, 0.0
        eta = math.sqrt(gamma * gamma + lam * lam)
        e0 = g_star - gamma
        e1 = d_star - delta
        if full:
            v0 = k0 * e0 + k1 * e1
            v1 = k2 * e0 + k3 * e1
        else:
            v0 = k0 * e0
            v1 = k3 * e1
        u1 = (-eta / lam) * v1
        u2 = (-lam / (eta * eta)) * v0 + (-gamma / (delta * lam)) * v1
        if not (math.isfinite(u1) and math.isfinite(u2)):
            return NUMERICAL_FAILURE, gamma, delta, u1, u2
        return 0, gamma, delta, u1, u2

    @njit(fastmath=False, inline="always")
    def world_rate(tx, ty, lam, g_star, d_star, floor, k0, k1, k2, k3, full, x, y, th):
        """(code, ẋ, ẏ, θ̇, γ, δ, u1, u2) of the world pose."""
        c = math.cos(th)
        s = math.sin(th)
        dx = tx - x
        dy = ty - y
        code, gamma, delta, u1, u2 = law(
            lam, g_star, d_star, floor, k0, k1, k2, k3, full, c * dx + s * dy, -s * dx + c * dy
        )
        return code, u1 * c, u1 * s, u2, gamma, delta, u1, u2

    @njit(parallel=True, fastmath=False)
    def sweep_world(
        poses,
        k,
        full,
        tx,
        ty,
        lam,
        g_star,
        d_star,
        dt,
        steps,
        tol,
        floor,
        final_pose,
        final_features,
        convergence_time,
        path_length,
        min_range,
        max_abs_bearing,
        peak_input,
        status,
        samples,
    ):
        h = 0.5 * dt
        w = dt / 6.0
        for i in prange(poses.shape[0]):
            x, y, th = poses[i, 0], poses[i, 1], poses[i, 2]
            k0, k1, k2, k3 = k[i, 0], k[i, 1], k[i, 2], k[i, 3]
            rx, ry, rt = x, y, th  # last recorded sample
            gamma_r, delta_r = math.nan, math.nan
            path, rmin, gmax, u1max, u2max = 0.0, math.inf, 0.0, 0.0, 0.0
            since = math.nan
            stopped = 0
            count = 0
            for step in range(steps + 1):
                code, ax, ay, at, gamma, delta, u1, u2 = world_rate(
                    tx, ty, lam, g_star, d_star, floor, k0, k1, k2, k3, full, x, y, th
                )
                if code != 0:
                    stopped = code
                    break
                cx = x - rx
                cy = y - ry
                path += math.sqrt(cx * cx + cy * cy)
                rx, ry, rt = x, y, th
                gamma_r, delta_r = gamma, delta
                rmin = min(rmin, delta)
                gmax = max(gmax, abs(gamma))
                u1max = max(u1max, abs(u1))
                u2max = max(u2max, abs(u2))
                e0 = gamma - g_star
                e1 = delta - d_star
                if e0 * e0 + e1 * e1 < tol * tol:
                    if math.isnan(since):
                        since = step * dt
                else:
                    since = math.nan
                count += 1
                if step == steps:
                    break
                code, bx, by, bt, _, _, _, _ = world_rate(
                    tx,
                    ty,
                    lam,
                    g_star,
                    d_star,
                    floor,
                    k0,
                    k1,
                    k2,
                    k3,
                    full,
                    x + ax * h,
                    y + ay * h,
                    th + at * h,
                )
                if code != 0:
                    stopped = code
                    break
                code, cx_, cy_, ct, _, _, _, _ = world_rate(
                    tx,
                    ty,
                    lam,
                    g_star,
                    d_star,
                    floor,
                    k0,
                    k1,
                    k2,
                    k3,
                    full,
                    x + bx * h,
                    y + by * h,
                    th + bt * h,
                )
                if code != 0:
                    stopped = code
                    break
                code, dx_, dy_, dt_, _, _, _, _ = world_rate(
                    tx,
                    ty,
                    lam,
                    g_star,
                    d_star,
                    floor,
                    k0,
                    k1,
                    k2,
                    k3,
                    full,
                    x + cx_ * dt,
                    y + cy_ * dt,
                    th + ct * dt,
                )
                if code != 0:
                    stopped = code
                    break
                nx = x + (ax + (bx + cx_) * 2.0 + dx_) * w
                ny = y + (ay + (by + cy_) * 2.0 + dy_) * w
                nt = th + (at + (bt + ct) * 2.0 + dt_) * w
                if not (math.isfinite(nx) and math.isfinite(ny) and math.isfinite(nt)):
                    stopped = NUMERICAL_FAILURE
                    break
                x, y, th = nx, ny, nt
            final_pose[i, 0], final_pose[i, 1], final_pose[i, 2] = rx, ry, rt
            final_features[i, 0], final_features[i, 1] = gamma_r, delta_r
            path_length[i] = path
            min_range[i], max_abs_bearing[i] = rmin, gmax
            peak_input[i, 0], peak_input[i, 1] = u1max, u2max
            samples[i] = count
            status[i] = (
                stopped if stopped != 0 else (NOT_CONVERGED if math.isnan(since) else CONVERGED)
            )
            convergence_time[i] = since if status[i] == CONVERGED else math.nan

    @njit(parallel=True, fastmath=False)
    def sweep_landmark(
        poses,
        k,
        full,
        tx,
        ty,
        lam,
        g_star,
        d_star,
        dt,
        steps,
        tol,
        floor,
        final_pose,
        final_features,
        convergence_time,
        path_length,
        min_range,
        max_abs_bearing,
        peak_input,
        status,
        samples,
    ):
        h = 0.5 * dt
        w = dt / 6.0
        for i in prange(poses.shape[0]):
            th = poses[i, 2]
            c0 = math.cos(th)
            s0 = math.sin(th)
            dx = tx - poses[i, 0]
            dy = ty - poses[i, 1]
            px, py, arc = c0 * dx + s0 * dy, -s0 * dx + c0 * dy, 0.0
            k0, k1, k2, k3 = k[i, 0], k[i, 1], k[i, 2], k[i, 3]
            rpx, rpy, rt, rarc = px, py, th, 0.0  # last recorded sample
            recorded = False
            gamma_r, delta_r = math.nan, math.nan
            rmin, gmax, u1max, u2max = math.inf, 0.0, 0.0, 0.0
            since = math.nan
            stopped = 0
            count = 0
            for step in range(steps + 1):
                code, gamma, delta, u1, u2 = law(
                    lam, g_star, d_star, floor, k0, k1, k2, k3, full, px, py
                )
                if code != 0:
                    stopped = code
                    break
                rpx, rpy, rt, rarc = px, py, th, arc
                recorded = True
                gamma_r, delta_r = gamma, delta
                rmin = min(rmin, delta)
                gmax = max(gmax, abs(gamma))
                u1max = max(u1max, abs(u1))
                u2max = max(u2max, abs(u2))
                e0 = gamma - g_star
                e1 = delta - d_star
                if e0 * e0 + e1 * e1 < tol * tol:
                    if math.isnan(since):
                        since = step * dt
                else:
                    since = math.nan
                count += 1
                if step == steps:
                    break
                a0, a1, a2, a3 = py * u2 - u1, -px * u2, u2, abs(u1)
                bpx, bpy = px + a0 * h, py + a1 * h
                code, _, _, u1, u2 = law(lam, g_star, d_star, floor, k0, k1, k2, k3, full, bpx, bpy)
                if code != 0:
                    stopped = code
                    break
                b0, b1, b2, b3 = bpy * u2 - u1, -bpx * u2, u2, abs(u1)
                cpx, cpy = px + b0 * h, py + b1 * h
                code, _, _, u1, u2 = law(lam, g_star, d_star, floor, k0, k1, k2, k3, full, cpx, cpy)
                if code != 0:
                    stopped = code
                    break
                c0_, c1, c2, c3 = cpy * u2 - u1, -cpx * u2, u2, abs(u1)
                dpx, dpy = px + c0_ * dt, py + c1 * dt
                code, _, _, u1, u2 = law(lam, g_star, d_star, floor, k0, k1, k2, k3, full, dpx, dpy)
                if code != 0:
                    stopped = code
                    break
                d0, d1, d2, d3 = dpy * u2 - u1, -dpx * u2, u2, abs(u1)
                npx = px + (a0 + (b0 + c0_) * 2.0 + d0) * w
                npy = py + (a1 + (b1 + c1) * 2.0 + d1) * w
                nth = th + (a2 + (b2 + c2) * 2.0 + d2) * w
                narc = arc + (a3 + (b3 + c3) * 2.0 + d3) * w
                if not (
                    math.isfinite(npx)
                    and math.isfinite(npy)
                    and math.isfinite(nth)
                    and math.isfinite(narc)
                ):
                    stopped = NUMERICAL_FAILURE
                    break
                px, py, th, arc = npx, npy, nth, narc
            if recorded:
                c = math.cos(rt)
                s = math.sin(rt)
                final_pose[i, 0] = tx - (c * rpx - s * rpy)
                final_pose[i, 1] = ty - (s * rpx + c * rpy)
                final_pose[i, 2] = rt
            else:
                final_pose[i, 0], final_pose[i, 1], final_pose[i, 2] = (
                    poses[i, 0],
                    poses[i, 1],
                    poses[i, 2],
                )
            final_features[i, 0], final_features[i, 1] = gamma_r, delta_r
            path_length[i] = rarc
            min_range[i], max_abs_bearing[i] = rmin, gmax
            peak_input[i, 0], peak_input[i, 1] = u1max, u2max
            samples[i] = count
            status[i] = (
                stopped if stopped != 0 else (NOT_CONVERGED if math.isnan(since) else CONVERGED)
            )
            convergence_time[i] = since if status[i] == CONVERGED else math.nan

    return {"world": sweep_world, "landmark": sweep_landmark}


_NUMBA_KERNELS = None


def numba_sweep(
    m: Model, poses: np.ndarray, gains: np.ndarray, chart: str = "world"
) -> dict[str, np.ndarray]:
    """The first call of each chart compiles its kernel (see the bench's warm-up)."""
    global _NUMBA_KERNELS
    _check_chart(chart)
    if _NUMBA_KERNELS is None:
        _NUMBA_KERNELS = _build_numba()
    n = len(poses)
    out = _empty_outcome(n)
    kr = gain_rows(gains)
    full = bool(np.any(kr[:, 1] != 0) or np.any(kr[:, 2] != 0))
    _NUMBA_KERNELS[chart](
        np.ascontiguousarray(poses, dtype=np.float64),
        kr,
        full,
        float(m.target[0]),
        float(m.target[1]),
        float(m.focal_length),
        float(m.desired[0]),
        float(m.desired[1]),
        float(m.dt),
        int(m.steps),
        float(m.tolerance),
        float(m.range_floor),
        out["final_pose"],
        out["final_features"],
        out["convergence_time"],
        out["path_length"],
        out["min_range"],
        out["max_abs_bearing"],
        out["peak_input"],
        out["status"],
        out["samples"],
    )
    return _finish(m, out)


# ---------------------------------------------------------------------------------------------
# scipy: solve_ivp per trajectory (adaptive step), outcome sampled on the fixed grid k·dt
# ---------------------------------------------------------------------------------------------


def scipy_sweep(
    m: Model,
    poses: np.ndarray,
    gains: np.ndarray,
    method: str = "DOP853",
    rtol: float = 1e-10,
    atol: float = 1e-12,
) -> dict[str, np.ndarray]:
    """One `solve_ivp` of the world-pose loop per trajectory, with terminal events for the
    target leaving the half-plane in front of the camera and for the range reaching the floor.
    The solver picks its own steps; the metrics are computed on the samples t = k·dt,
    k = 0..steps, as for the fixed-step runs (path length: chords between them)."""
    from scipy.integrate import solve_ivp

    tx, ty = m.target
    lam, (g_star, d_star), floor = m.focal_length, m.desired, m.range_floor
    t_end = m.steps * m.dt
    t_eval = np.arange(m.steps + 1) * m.dt
    t_eval[-1] = t_end
    n = len(poses)
    out = _empty_outcome(n)
    kr = gain_rows(gains)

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
        k0, k1, k2, k3 = (float(v) for v in kr[i])

        def rhs(t, q, k0=k0, k1=k1, k2=k2, k3=k3):
            c, s = math.cos(q[2]), math.sin(q[2])
            dx, dy = tx - q[0], ty - q[1]
            px, py = c * dx + s * dy, -s * dx + c * dy
            if px == 0.0:
                return (math.nan, math.nan, math.nan)
            gamma = lam * py / px
            delta = math.sqrt(px * px + py * py)
            eta = math.sqrt(gamma * gamma + lam * lam)
            e0, e1 = g_star - gamma, d_star - delta
            v0, v1 = k0 * e0 + k1 * e1, k2 * e0 + k3 * e1
            u1 = (-eta / lam) * v1
            u2 = (-lam / (eta * eta)) * v0 + (-gamma / (delta * lam)) * v1
            return (u1 * c, u1 * s, u2)

        with np.errstate(all="ignore"):
            sol = solve_ivp(
                rhs,
                (0.0, t_end),
                poses[i],
                method=method,
                t_eval=t_eval,
                rtol=rtol,
                atol=atol,
                events=(lost, collision),
            )
        q = sol.y.T
        ok = np.all(np.isfinite(q), axis=1)
        q = q[: len(q) if ok.all() else int(np.argmin(ok))]
        if sol.status == -1 or len(q) < len(sol.t):
            stopped = NUMERICAL_FAILURE
        elif sol.status == 1:
            stopped = TARGET_LOST if len(sol.t_events[0]) else COLLISION
        else:
            stopped = 0
        _scipy_outcome(m, out, i, q, kr[i], stopped)
    return _finish(m, out)


def _scipy_outcome(m: Model, out, i, q, k, stopped) -> None:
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
    e0, e1 = g_star - gamma, d_star - delta
    v0, v1 = k[0] * e0 + k[1] * e1, k[2] * e0 + k[3] * e1
    u1 = (-eta / lam) * v1
    u2 = (-lam / (eta * eta)) * v0 + (-gamma / (delta * lam)) * v1
    out["final_pose"][i] = q[-1]
    out["final_features"][i] = gamma[-1], delta[-1]
    cx, cy = np.diff(q[:, 0]), np.diff(q[:, 1])
    out["path_length"][i] = np.sqrt(cx * cx + cy * cy).sum()
    out["min_range"][i] = delta.min()
    out["max_abs_bearing"][i] = np.abs(gamma).max()
    out["peak_input"][i] = np.abs(u1).max(), np.abs(u2).max()
    out["samples"][i] = len(q)
    inside = e0 * e0 + e1 * e1 < m.tolerance * m.tolerance
    if stopped:
        out["status"][i] = stopped
    elif inside[-1]:
        outside = np.flatnonzero(~inside)
        first = outside[-1] + 1 if len(outside) else 0
        out["status"][i] = CONVERGED
        out["convergence_time"][i] = first * m.dt
    else:
        out["status"][i] = NOT_CONVERGED
