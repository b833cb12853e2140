//! The batch engine: many independent closed loops of one [`Scenario`], each with its own
//! initial pose and gain, integrated by the same RK4 as [`crate::simulate`] (same `dt`,
//! same stages, same stopping rules, results equal to round-off; proven in the tests).
//!
//! Layout: structure-of-arrays blocks of [`LANES`] trajectories advanced together so the
//! arithmetic vectorizes; blocks run in parallel on rayon; the block kernel is compiled for
//! AVX-512, AVX2+FMA and baseline x86-64 and picked at run time ([`simd_target`]). Nothing
//! per step is stored: each trajectory leaves one [`Outcome`].
//!
//! A trajectory's outcome depends only on its own inputs, so results are bit-identical
//! whatever the thread count, the chunking by the caller or the lane it lands in.

use crate::controller::Gain;
use crate::error::{EvsError, Result};
use crate::lanes::{LANES, Lane, sin_cos};
use crate::simulation::{Outcome, RANGE_FLOOR, Scenario, Status};
use nalgebra::{Matrix2, Vector2, Vector3};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// Per-trajectory gains of a batch, row-major.
#[derive(Debug, Clone, Copy)]
pub enum BatchGains<'a> {
    /// Every trajectory uses the scenario's gain.
    Scenario,
    /// `N × 2` rows `[k₁, k₂]`: `K = diag(k₁, k₂)`.
    Diagonal(&'a [f64]),
    /// `N × 4` rows `[K₁₁, K₁₂, K₂₁, K₂₂]`.
    Full(&'a [f64]),
}

/// How to run a batch. `Default` uses rayon's global pool and cannot be cancelled.
#[derive(Debug, Default, Clone, Copy)]
pub struct BatchOptions<'a> {
    /// Worker threads; `None` uses rayon's global pool (all cores).
    pub threads: Option<usize>,
    /// Set from another thread to stop the batch early with [`EvsError::Cancelled`].
    pub cancel: Option<&'a AtomicBool>,
    /// Incremented by the number of trajectories in each finished block (progress).
    pub completed: Option<&'a AtomicUsize>,
}

/// How often (in steps) a running block looks at the cancel flag.
const CANCEL_POLL_STEPS: usize = 64;

/// Status codes travel as `f64` lanes so that the selects stay in vector registers.
const RUNNING: f64 = -1.0;

#[inline(always)]
fn code(s: Status) -> f64 {
    s as u8 as f64
}

/// Simulates `poses.len() / 3` closed loops (rows `[x, y, θ]`) and returns one outcome each.
///
/// Errors on malformed input (lengths, non-finite entries, a gain row that is not positive
/// definite, no rows) naming the row. A start outside the law's domain (target behind the
/// camera or at the robot) is not an error: that trajectory gets status `TargetLost` or
/// `Collision` with `samples = 0`, `final_pose` = the start and NaN features.
pub fn simulate_batch(sc: &Scenario, poses: &[f64], gains: BatchGains<'_>, opts: &BatchOptions<'_>) -> Result<Vec<Outcome>> {
    let n = validate_poses(poses)?;
    let k = gain_rows(sc, gains, n)?;
    let mut out = vec![placeholder(sc); n];
    let run = |out: &mut [Outcome]| {
        out.par_chunks_mut(LANES).enumerate().try_for_each(|(b, chunk)| {
            let first = b * LANES;
            let block = Block::load(sc, &poses[3 * first..3 * (first + chunk.len())], &k[first..first + chunk.len()]);
            run_block(sc, block, chunk, opts.cancel)?;
            if let Some(c) = opts.completed {
                c.fetch_add(chunk.len(), Ordering::Relaxed);
            }
            Ok(())
        })
    };
    match opts.threads {
        None => run(&mut out)?,
        Some(t) => rayon::ThreadPoolBuilder::new()
            .num_threads(t.max(1))
            .build()
            .map_err(|e| EvsError::invalid("workers", t, e.to_string()))?
            .install(|| run(&mut out))?,
    }
    Ok(out)
}

fn validate_poses(poses: &[f64]) -> Result<usize> {
    if poses.is_empty() || poses.len() % 3 != 0 {
        return Err(EvsError::Shape { name: "initial_poses", got: format!("{} values", poses.len()), expected: "N × 3 with N ≥ 1".into() });
    }
    if let Some(i) = poses.iter().position(|v| !v.is_finite()) {
        let row = &poses[3 * (i / 3)..3 * (i / 3) + 3];
        return Err(EvsError::invalid("initial_poses", format!("row {} {row:?}", i / 3), "must be finite"));
    }
    Ok(poses.len() / 3)
}

fn gain_rows(sc: &Scenario, gains: BatchGains<'_>, n: usize) -> Result<Vec<[f64; 4]>> {
    let flat = |m: &Matrix2<f64>| [m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]];
    let (rows, width) = match gains {
        BatchGains::Scenario => return Ok(vec![flat(sc.controller.gain().matrix()); n]),
        BatchGains::Diagonal(g) => (g, 2),
        BatchGains::Full(g) => (g, 4),
    };
    if rows.len() != width * n {
        return Err(EvsError::Shape {
            name: "gains",
            got: format!("{} values", rows.len()),
            expected: format!("{n} × {} (one row per initial pose)", if width == 2 { "2" } else { "2 × 2" }),
        });
    }
    rows.chunks_exact(width)
        .enumerate()
        .map(|(i, r)| {
            let m = if width == 2 { Matrix2::new(r[0], 0.0, 0.0, r[1]) } else { Matrix2::new(r[0], r[1], r[2], r[3]) };
            Gain::new(m)
                .map(|g| flat(g.matrix()))
                .map_err(|e| match e {
                    EvsError::InvalidParameter { reason, .. } => EvsError::invalid("gains", format!("row {i} {r:?}"), reason),
                    other => other,
                })
        })
        .collect()
}

fn placeholder(sc: &Scenario) -> Outcome {
    Outcome {
        status: Status::NotConverged,
        final_pose: sc.initial_pose,
        final_s: Vector2::repeat(f64::NAN),
        final_error: Vector2::repeat(f64::NAN),
        convergence_time: f64::NAN,
        path_length: 0.0,
        min_range: f64::NAN,
        max_abs_bearing: f64::NAN,
        peak_abs_u: Vector2::repeat(f64::NAN),
        samples: 0,
    }
}

/// `LANES` trajectories in structure-of-arrays form. Lanes past the end of the batch copy
/// the last real one and are discarded.
#[derive(Clone, Copy)]
struct Block {
    x: Lane,
    y: Lane,
    th: Lane,
    k: [Lane; 4],
}

impl Block {
    fn load(_sc: &Scenario, poses: &[f64], gains: &[[f64; 4]]) -> Block {
        let mut b = Block { x: [0.0; LANES], y: [0.0; LANES], th: [0.0; LANES], k: [[0.0; LANES]; 4] };
        let n = gains.len();
        for i in 0..LANES {
            let j = i.min(n - 1);
            b.x[i] = poses[3 * j];
            b.y[i] = poses[3 * j + 1];
            b.th[i] = poses[3 * j + 2];
            for c in 0..4 {
                b.k[c][i] = gains[j][c];
            }
        }
        b
    }
}

/// Scenario constants the kernel needs, copied out once per block.
#[derive(Clone, Copy)]
struct Params {
    tx: f64,
    ty: f64,
    lambda: f64,
    gamma_star: f64,
    delta_star: f64,
    range_floor: f64,
}

/// One evaluation of the closed-loop field at every lane: the features, the control, the
/// pose rate, and a status code (`RUNNING` where the law is defined).
struct Eval {
    gamma: Lane,
    delta: Lane,
    u1: Lane,
    u2: Lane,
    dx: Lane,
    dy: Lane,
    dth: Lane,
    code: Lane,
}

/// The closed-loop vector field of [`Scenario::closed_loop_rate`], lane-wise: `ℓ`, `h`, the
/// law `u = J⁻¹ K (s* − s)`, the unicycle rate.
///
/// `J⁻¹` (eq. 14) is evaluated in body coordinates, where it needs one square root and one
/// division: with `η = λδ/x` and `γ = λy/x`,
/// `J⁻¹ = [[0, −δ/x], [−x²/(λδ²), −y/(xδ)]]`, and `1/x`, `1/δ` both come from `1/(xδ)`.
/// Equal to the closed form to round-off (`tests::agrees_with_simulate_to_round_off`).
#[inline(always)]
fn field(p: &Params, k: &[Lane; 4], x: &Lane, y: &Lane, th: &Lane) -> Eval {
    let (sin, cos) = sin_cos(th);
    let mut e = Eval {
        gamma: [0.0; LANES],
        delta: [0.0; LANES],
        u1: [0.0; LANES],
        u2: [0.0; LANES],
        dx: [0.0; LANES],
        dy: [0.0; LANES],
        dth: [0.0; LANES],
        code: [RUNNING; LANES],
    };
    let inv_lambda = 1.0 / p.lambda;
    for i in 0..LANES {
        let (ddx, ddy) = (p.tx - x[i], p.ty - y[i]);
        let px = cos[i] * ddx + sin[i] * ddy;
        let py = -sin[i] * ddx + cos[i] * ddy;
        let delta = (px * px + py * py).sqrt();
        let r = 1.0 / (px * delta);
        let (inv_px, inv_delta) = (delta * r, px * r);
        let gamma = p.lambda * py * inv_px;
        let (e0, e1) = (p.gamma_star - gamma, p.delta_star - delta);
        let v0 = k[0][i] * e0 + k[1][i] * e1;
        let v1 = k[2][i] * e0 + k[3][i] * e1;
        let u1 = -(delta * inv_px) * v1;
        let u2 = -(px * inv_delta) * (px * inv_delta) * inv_lambda * v0 - (py * inv_px * inv_delta) * v1;
        let finite_p = (px - px == 0.0) & (py - py == 0.0);
        let finite_u = (u1 - u1 == 0.0) & (u2 - u2 == 0.0);
        // Same precedence as `Scenario::observe` then the control check.
        let c = if !finite_u { code(Status::NumericalFailure) } else { RUNNING };
        let c = if delta <= p.range_floor { code(Status::Collision) } else { c };
        let c = if px <= 0.0 { code(Status::TargetLost) } else { c };
        e.code[i] = if !finite_p { code(Status::NumericalFailure) } else { c };
        e.gamma[i] = gamma;
        e.delta[i] = delta;
        e.u1[i] = u1;
        e.u2[i] = u2;
        e.dx[i] = u1 * cos[i];
        e.dy[i] = u1 * sin[i];
        e.dth[i] = u2;
    }
    e
}

#[inline(always)]
fn axpy(a: &Lane, h: f64, d: &Lane) -> Lane {
    std::array::from_fn(|i| a[i] + d[i] * h)
}

/// Everything a block carries from step to step, lane-wise.
#[derive(Clone, Copy)]
struct LaneState {
    x: Lane,
    y: Lane,
    th: Lane,
    k: [Lane; 4],
    /// `RUNNING`, or the code of the status that stopped the lane.
    status: Lane,
    /// The last recorded sample's pose, features and the running metrics.
    last_x: Lane,
    last_y: Lane,
    last_th: Lane,
    gamma: Lane,
    delta: Lane,
    samples: Lane,
    path: Lane,
    peak_u1: Lane,
    peak_u2: Lane,
    min_range: Lane,
    max_abs_gamma: Lane,
    /// Start of the current stretch inside the tolerance, NaN when outside.
    inside_since: Lane,
}

impl LaneState {
    fn new(b: &Block) -> Self {
        LaneState {
            x: b.x,
            y: b.y,
            th: b.th,
            k: b.k,
            status: [RUNNING; LANES],
            last_x: b.x,
            last_y: b.y,
            last_th: b.th,
            gamma: [f64::NAN; LANES],
            delta: [f64::NAN; LANES],
            samples: [0.0; LANES],
            path: [0.0; LANES],
            peak_u1: [0.0; LANES],
            peak_u2: [0.0; LANES],
            min_range: [f64::INFINITY; LANES],
            max_abs_gamma: [0.0; LANES],
            inside_since: [f64::NAN; LANES],
        }
    }
}

/// Step constants: the scenario's, plus `dt` and the tolerance.
#[derive(Clone, Copy)]
struct StepParams {
    field: Params,
    dt: f64,
    tolerance: f64,
}

/// Records sample `t` of every running lane (as `OutcomeTracker::record`) and, unless this
/// is the last sample, advances the lanes by one RK4 step with the law at every stage
/// (as `integrator::rk4_step` over `Scenario::closed_loop_rate`). Lanes whose law leaves
/// its domain stop with the reason and keep their last valid state. Returns whether any
/// lane is still running.
#[inline(always)]
fn step_lanes(sp: &StepParams, st: &mut LaneState, t: f64, last: bool) -> bool {
    let p = &sp.field;
    let dt = sp.dt;
    let k1 = field(p, &st.k, &st.x, &st.y, &st.th);
    // Branch-free so that it vectorizes: every lane computes, `ok` selects.
    let mut alive = 0u64;
    for i in 0..LANES {
        let run = st.status[i] == RUNNING;
        let ok = run & (k1.code[i] == RUNNING);
        st.status[i] = if run & !ok { k1.code[i] } else { st.status[i] };
        let (cx, cy) = (st.x[i] - st.last_x[i], st.y[i] - st.last_y[i]);
        let chord = (cx * cx + cy * cy).sqrt();
        let (e0, e1) = (k1.gamma[i] - p.gamma_star, k1.delta[i] - p.delta_star);
        let inside = (e0 * e0 + e1 * e1).sqrt() < sp.tolerance;
        let was_outside = st.inside_since[i] != st.inside_since[i];
        let since = if !inside { f64::NAN } else if was_outside { t } else { st.inside_since[i] };
        let (u1, u2, g) = (k1.u1[i].abs(), k1.u2[i].abs(), k1.gamma[i].abs());
        st.path[i] += if ok { chord } else { 0.0 };
        st.last_x[i] = if ok { st.x[i] } else { st.last_x[i] };
        st.last_y[i] = if ok { st.y[i] } else { st.last_y[i] };
        st.last_th[i] = if ok { st.th[i] } else { st.last_th[i] };
        st.gamma[i] = if ok { k1.gamma[i] } else { st.gamma[i] };
        st.delta[i] = if ok { k1.delta[i] } else { st.delta[i] };
        st.peak_u1[i] = if ok & (u1 > st.peak_u1[i]) { u1 } else { st.peak_u1[i] };
        st.peak_u2[i] = if ok & (u2 > st.peak_u2[i]) { u2 } else { st.peak_u2[i] };
        st.min_range[i] = if ok & (k1.delta[i] < st.min_range[i]) { k1.delta[i] } else { st.min_range[i] };
        st.max_abs_gamma[i] = if ok & (g > st.max_abs_gamma[i]) { g } else { st.max_abs_gamma[i] };
        st.inside_since[i] = if ok { since } else { st.inside_since[i] };
        st.samples[i] += if ok { 1.0 } else { 0.0 };
        alive |= ok as u64;
    }
    if last || alive == 0 {
        return false;
    }
    let k2 = field(p, &st.k, &axpy(&st.x, 0.5 * dt, &k1.dx), &axpy(&st.y, 0.5 * dt, &k1.dy), &axpy(&st.th, 0.5 * dt, &k1.dth));
    let k3 = field(p, &st.k, &axpy(&st.x, 0.5 * dt, &k2.dx), &axpy(&st.y, 0.5 * dt, &k2.dy), &axpy(&st.th, 0.5 * dt, &k2.dth));
    let k4 = field(p, &st.k, &axpy(&st.x, dt, &k3.dx), &axpy(&st.y, dt, &k3.dy), &axpy(&st.th, dt, &k3.dth));
    let h6 = dt / 6.0;
    for i in 0..LANES {
        let nx = st.x[i] + ((k1.dx[i] + (k2.dx[i] + k3.dx[i]) * 2.0) + k4.dx[i]) * h6;
        let ny = st.y[i] + ((k1.dy[i] + (k2.dy[i] + k3.dy[i]) * 2.0) + k4.dy[i]) * h6;
        let nth = st.th[i] + ((k1.dth[i] + (k2.dth[i] + k3.dth[i]) * 2.0) + k4.dth[i]) * h6;
        let finite = (nx - nx == 0.0) & (ny - ny == 0.0) & (nth - nth == 0.0);
        let c = if !finite { code(Status::NumericalFailure) } else { RUNNING };
        let c = if k4.code[i] != RUNNING { k4.code[i] } else { c };
        let c = if k3.code[i] != RUNNING { k3.code[i] } else { c };
        let c = if k2.code[i] != RUNNING { k2.code[i] } else { c };
        let run = st.status[i] == RUNNING;
        let advance = run & (c == RUNNING);
        st.status[i] = if run & !advance { c } else { st.status[i] };
        st.x[i] = if advance { nx } else { st.x[i] };
        st.y[i] = if advance { ny } else { st.y[i] };
        st.th[i] = if advance { nth } else { st.th[i] };
    }
    true
}

/// The step of one instruction set (see [`kernels`]).
type StepFn = fn(&StepParams, &mut LaneState, f64, bool) -> bool;

/// One copy of the step per instruction set, each compiled with its target features and
/// chosen at run time, so one wheel runs on any x86-64 and uses AVX2 or AVX-512 where the
/// CPU has them.
mod kernels {
    use super::*;

    pub fn portable(sp: &StepParams, st: &mut LaneState, t: f64, last: bool) -> bool {
        step_lanes(sp, st, t, last)
    }

    macro_rules! featured {
        ($unchecked:ident, $safe:ident, $features:literal) => {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = $features)]
            #[inline(never)]
            unsafe fn $unchecked(sp: &StepParams, st: &mut LaneState, t: f64, last: bool) -> bool {
                step_lanes(sp, st, t, last)
            }
            #[cfg(target_arch = "x86_64")]
            pub fn $safe(sp: &StepParams, st: &mut LaneState, t: f64, last: bool) -> bool {
                // SAFETY: `select` hands this function out only when the CPU has the features.
                unsafe { $unchecked(sp, st, t, last) }
            }
        };
    }
    featured!(avx2_unchecked, avx2, "avx2,fma");
    featured!(avx512_unchecked, avx512, "avx512f,avx512dq,avx512vl,avx2,fma");

    /// The best step this CPU runs, detected once.
    pub fn select() -> (StepFn, &'static str) {
        static CHOICE: std::sync::OnceLock<(StepFn, &'static str)> = std::sync::OnceLock::new();
        *CHOICE.get_or_init(|| {
            #[cfg(target_arch = "x86_64")]
            {
                let has_avx2 = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
                if has_avx2 && is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512dq") && is_x86_feature_detected!("avx512vl") {
                    return (avx512 as StepFn, "x86_64+avx512");
                }
                if has_avx2 {
                    return (avx2 as StepFn, "x86_64+avx2");
                }
            }
            (portable as StepFn, if cfg!(target_arch = "x86_64") { "x86_64 (baseline)" } else { std::env::consts::ARCH })
        })
    }
}

/// Runs one block to the end (or until every lane has stopped) and writes its outcomes.
fn run_block(sc: &Scenario, b: Block, out: &mut [Outcome], cancel: Option<&AtomicBool>) -> Result<()> {
    run_block_with(kernels::select().0, sc, b, out, cancel)
}

fn run_block_with(step_fn: StepFn, sc: &Scenario, b: Block, out: &mut [Outcome], cancel: Option<&AtomicBool>) -> Result<()> {
    let desired = sc.controller.desired();
    let sp = StepParams {
        field: Params {
            tx: sc.target.x,
            ty: sc.target.y,
            lambda: sc.controller.focal_length(),
            gamma_star: desired[0],
            delta_star: desired[1],
            range_floor: sc.min_range.max(RANGE_FLOOR),
        },
        dt: sc.dt,
        tolerance: sc.tolerance,
    };
    let mut st = LaneState::new(&b);
    for step in 0..=sc.steps {
        if step % CANCEL_POLL_STEPS == 0 && cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return Err(EvsError::Cancelled);
        }
        if !step_fn(&sp, &mut st, step as f64 * sc.dt, step == sc.steps) {
            break;
        }
    }
    for (i, o) in out.iter_mut().enumerate() {
        let stopped = if st.status[i] == RUNNING { None } else { Status::from_code(st.status[i] as u8) };
        o.final_pose = Vector3::new(st.last_x[i], st.last_y[i], st.last_th[i]);
        o.samples = st.samples[i] as usize;
        o.path_length = st.path[i];
        if o.samples == 0 {
            o.status = stopped.unwrap_or(Status::NumericalFailure);
            continue;
        }
        o.final_s = Vector2::new(st.gamma[i], st.delta[i]);
        o.final_error = Vector2::new(st.gamma[i] - sp.field.gamma_star, st.delta[i] - sp.field.delta_star);
        o.peak_abs_u = Vector2::new(st.peak_u1[i], st.peak_u2[i]);
        o.min_range = st.min_range[i];
        o.max_abs_bearing = st.max_abs_gamma[i];
        (o.status, o.convergence_time) = match stopped {
            Some(s) => (s, f64::NAN),
            None if !st.inside_since[i].is_nan() => (Status::Converged, st.inside_since[i]),
            None => (Status::NotConverged, f64::NAN),
        };
    }
    Ok(())
}

/// The instruction set the batch kernel dispatches to on this machine.
pub fn simd_target() -> &'static str {
    kernels::select().1
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::Controller;
    use crate::simulation::simulate;
    use nalgebra::Point2;

    fn scenario(duration: f64) -> Scenario {
        let c = Controller::new(1.0, Gain::diagonal(1.0, 1.0).unwrap(), Vector2::new(0.0, 2.0)).unwrap();
        Scenario::new(Point2::new(6.0, 3.0), Vector3::zeros(), c, 0.01, duration, 1e-3, 0.1).unwrap()
    }

    /// Deterministic pseudo-random numbers in [0, 1) for test inputs (SplitMix64).
    fn uniform(seed: u64) -> impl FnMut() -> f64 {
        let mut state = seed;
        move || {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            (z ^ (z >> 31)) as f64 / 2f64.powi(64)
        }
    }

    /// Starts around the target, some with the target far off-axis or behind, and gains
    /// ranging from gentle to violent, so that every status occurs.
    fn inputs(n: usize) -> (Vec<f64>, Vec<f64>) {
        let mut r = uniform(7);
        let mut poses = Vec::new();
        let mut gains = Vec::new();
        for _ in 0..n {
            let (rho, phi) = (0.3 + 8.0 * r(), std::f64::consts::TAU * r());
            let (x, y) = (6.0 + rho * phi.cos(), 3.0 + rho * phi.sin());
            let heading = (3.0 - y).atan2(6.0 - x) + 2.2 * (r() - 0.5) * std::f64::consts::PI / 1.6;
            poses.extend_from_slice(&[x, y, heading]);
            // A skew part makes the feature error spiral, so the range can dip to a collision.
            let w = if r() < 0.4 { 6.0 * (r() - 0.5) } else { 0.0 };
            gains.extend_from_slice(&[0.05 + 4.0 * r(), w, -w, 0.05 + 4.0 * r()]);
        }
        (poses, gains)
    }

    fn reference(sc: &Scenario, pose: &[f64], k: &[f64]) -> Option<Outcome> {
        let c = Controller::new(1.0, Gain::new(Matrix2::new(k[0], k[1], k[2], k[3])).unwrap(), Vector2::new(0.0, 2.0)).unwrap();
        Scenario::new(sc.target, Vector3::new(pose[0], pose[1], pose[2]), c, sc.dt, sc.duration(), sc.tolerance, sc.min_range)
            .ok()
            .map(|s| simulate(&s).outcome)
    }

    fn close(a: f64, b: f64) -> bool {
        (a.is_nan() && b.is_nan()) || (a - b).abs() <= 1e-9 * (1.0 + b.abs())
    }

    #[test]
    fn agrees_with_simulate_to_round_off() {
        let sc = scenario(8.0);
        let (poses, gains) = inputs(203);
        let out = simulate_batch(&sc, &poses, BatchGains::Full(&gains), &BatchOptions::default()).unwrap();
        let mut seen = std::collections::HashSet::new();
        for (i, o) in out.iter().enumerate() {
            seen.insert(o.status);
            let Some(r) = reference(&sc, &poses[3 * i..3 * i + 3], &gains[4 * i..4 * i + 4]) else {
                assert_eq!(o.samples, 0, "row {i}: invalid start must not be simulated");
                assert!(matches!(o.status, Status::TargetLost | Status::Collision));
                continue;
            };
            assert_eq!(o.status, r.status, "row {i}");
            assert_eq!(o.samples, r.samples, "row {i}");
            for (a, b) in o.final_pose.iter().zip(r.final_pose.iter()) {
                assert!(close(*a, *b), "row {i} pose {} vs {}", o.final_pose, r.final_pose);
            }
            for (a, b) in [
                (o.final_s[0], r.final_s[0]),
                (o.final_s[1], r.final_s[1]),
                (o.path_length, r.path_length),
                (o.min_range, r.min_range),
                (o.max_abs_bearing, r.max_abs_bearing),
                (o.peak_abs_u[0], r.peak_abs_u[0]),
                (o.peak_abs_u[1], r.peak_abs_u[1]),
                (o.convergence_time, r.convergence_time),
            ] {
                assert!(close(a, b), "row {i}: {a} vs {b}\n{o:?}\n{r:?}");
            }
        }
        for s in [Status::Converged, Status::NotConverged, Status::TargetLost, Status::Collision] {
            assert!(seen.contains(&s), "no trajectory ended {s:?}: {seen:?}");
        }
    }

    #[test]
    fn bit_identical_across_threads_and_chunking() {
        let sc = scenario(3.0);
        let (poses, gains) = inputs(77);
        let all = simulate_batch(&sc, &poses, BatchGains::Full(&gains), &BatchOptions { threads: Some(1), ..Default::default() }).unwrap();
        let two = simulate_batch(&sc, &poses, BatchGains::Full(&gains), &BatchOptions { threads: Some(2), ..Default::default() }).unwrap();
        assert_eq!(format!("{all:?}"), format!("{two:?}"));
        // Shifting the rows by 3 changes every trajectory's lane; the outcomes must not move.
        let tail = simulate_batch(&sc, &poses[9..], BatchGains::Full(&gains[12..]), &BatchOptions::default()).unwrap();
        assert_eq!(format!("{:?}", &all[3..]), format!("{tail:?}"));
    }

    #[test]
    fn every_instruction_set_computes_the_same_bits() {
        let sc = scenario(3.0);
        let (poses, gains) = inputs(LANES);
        let rows: Vec<[f64; 4]> = gains.chunks(4).map(|g| [g[0], g[1], g[2], g[3]]).collect();
        let run = |f: StepFn| {
            let mut out = vec![placeholder(&sc); LANES];
            run_block_with(f, &sc, Block::load(&sc, &poses, &rows), &mut out, None).unwrap();
            format!("{out:?}")
        };
        let portable = run(kernels::portable);
        #[cfg(target_arch = "x86_64")]
        {
            if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                assert_eq!(run(kernels::avx2), portable);
            }
            if is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512dq") && is_x86_feature_detected!("avx512vl") {
                assert_eq!(run(kernels::avx512), portable);
            }
        }
        assert_eq!(run(kernels::select().0), portable);
    }

    #[test]
    fn full_gain_rows_equal_diagonal_rows() {
        let sc = scenario(2.0);
        let (poses, gains) = inputs(10);
        let diag: Vec<f64> = gains.chunks(4).flat_map(|g| [g[0], g[3]]).collect();
        let full: Vec<f64> = gains.chunks(4).flat_map(|g| [g[0], 0.0, 0.0, g[3]]).collect();
        let a = simulate_batch(&sc, &poses, BatchGains::Diagonal(&diag), &BatchOptions::default()).unwrap();
        let b = simulate_batch(&sc, &poses, BatchGains::Full(&full), &BatchOptions::default()).unwrap();
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
    }

    #[test]
    fn bad_input_names_the_row() {
        let sc = scenario(1.0);
        let opts = BatchOptions::default();
        let err = simulate_batch(&sc, &[0.0, 0.0, 0.0, 1.0, f64::NAN, 0.0], BatchGains::Scenario, &opts).unwrap_err();
        assert!(err.to_string().contains("row 1"), "{err}");
        let err = simulate_batch(&sc, &[0.0; 6], BatchGains::Diagonal(&[1.0, 1.0, 1.0, -1.0]), &opts).unwrap_err();
        assert!(err.to_string().contains("row 1"), "{err}");
        assert!(matches!(simulate_batch(&sc, &[], BatchGains::Scenario, &opts), Err(EvsError::Shape { .. })));
        assert!(matches!(simulate_batch(&sc, &[0.0; 6], BatchGains::Diagonal(&[1.0; 2]), &opts), Err(EvsError::Shape { .. })));
    }

    #[test]
    fn cancel_stops_early() {
        let sc = scenario(20.0);
        let (poses, gains) = inputs(64);
        let flag = AtomicBool::new(true);
        let r = simulate_batch(&sc, &poses, BatchGains::Full(&gains), &BatchOptions { cancel: Some(&flag), ..Default::default() });
        assert!(matches!(r, Err(EvsError::Cancelled)));
        let done = AtomicUsize::new(0);
        simulate_batch(&sc, &poses[..30], BatchGains::Full(&gains[..40]), &BatchOptions { completed: Some(&done), ..Default::default() }).unwrap();
        assert_eq!(done.load(Ordering::Relaxed), 10);
    }
}
