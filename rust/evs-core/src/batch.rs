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
use crate::landmark::{landmark_map_xyt, pose_from_landmark};
use crate::lanes::{LANES, Lane};
use crate::simulation::{Outcome, RANGE_FLOOR, Scenario, Status};
use nalgebra::{Matrix2, Point2, Vector2, Vector3};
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

impl BatchOptions<'_> {
    /// Runs `work` on rayon's global pool, or on a pool of `threads` workers.
    pub(crate) fn run<T: Send>(&self, work: impl FnOnce() -> Result<T> + Send) -> Result<T> {
        match self.threads {
            None => work(),
            Some(t) => rayon::ThreadPoolBuilder::new()
                .num_threads(t.max(1))
                .build()
                .map_err(|e| EvsError::invalid("workers", t, e.to_string()))?
                .install(work),
        }
    }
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
            for (o, pose) in chunk.iter_mut().zip(poses[3 * first..].chunks_exact(3)) {
                if o.samples == 0 {
                    o.final_pose = Vector3::new(pose[0], pose[1], pose[2]); // exactly the start
                }
            }
            if let Some(c) = opts.completed {
                c.fetch_add(chunk.len(), Ordering::Relaxed);
            }
            Ok(())
        })
    };
    opts.run(|| run(&mut out))?;
    Ok(out)
}

pub(crate) fn validate_poses(poses: &[f64]) -> Result<usize> {
    if poses.is_empty() || poses.len() % 3 != 0 {
        return Err(EvsError::Shape { name: "initial_poses", got: format!("{} values", poses.len()), expected: "N × 3 with N ≥ 1".into() });
    }
    if let Some(i) = poses.iter().position(|v| !v.is_finite()) {
        let row = &poses[3 * (i / 3)..3 * (i / 3) + 3];
        return Err(EvsError::invalid("initial_poses", format!("row {} {row:?}", i / 3), "must be finite"));
    }
    Ok(poses.len() / 3)
}

pub(crate) fn gain_rows(sc: &Scenario, gains: BatchGains<'_>, n: usize) -> Result<Vec<[f64; 4]>> {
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

/// `LANES` trajectories in structure-of-arrays form, as loop states (see
/// [`crate::simulation::LoopState`]). Lanes past the end of the batch copy the last real one
/// and are discarded.
#[derive(Clone, Copy)]
struct Block {
    px: Lane,
    py: Lane,
    th: Lane,
    k: [Lane; 4],
}

impl Block {
    fn load(sc: &Scenario, poses: &[f64], gains: &[[f64; 4]]) -> Block {
        let mut b = Block { px: [0.0; LANES], py: [0.0; LANES], th: [0.0; LANES], k: [[0.0; LANES]; 4] };
        let n = gains.len();
        for i in 0..LANES {
            let j = i.min(n - 1);
            let pose = Vector3::new(poses[3 * j], poses[3 * j + 1], poses[3 * j + 2]);
            let p = landmark_map_xyt(&pose, &sc.target);
            b.px[i] = p.x;
            b.py[i] = p.y;
            b.th[i] = pose[2];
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
    lambda: f64,
    inv_lambda: f64,
    gamma_star: f64,
    delta_star: f64,
    range_floor: f64,
}

/// One evaluation of the closed-loop field for one lane: the features, the control, the
/// state rate, and a status code (`RUNNING` where the law is defined).
#[derive(Clone, Copy)]
struct Eval {
    gamma: f64,
    delta: f64,
    u1: f64,
    u2: f64,
    dpx: f64,
    dpy: f64,
    dth: f64,
    darc: f64,
    code: f64,
}

/// The closed-loop vector field of [`Scenario::closed_loop_rate`] for one lane: `h`, the
/// law `u = J⁻¹ K (s* − s)`, the landmark kinematics `ṗ = J_ℓ M u = [−u₁ + u₂ y, −u₂ x]`.
/// Written branch-free, so the lane loop that calls it vectorizes.
///
/// `J⁻¹` (eq. 14) is evaluated in body coordinates, where it needs one square root and one
/// division: with `η = λδ/x` and `γ = λy/x`,
/// `J⁻¹ = [[0, −δ/x], [−x²/(λδ²), −y/(xδ)]]`, and `1/x`, `1/δ` both come from `1/(xδ)`.
/// Equal to the closed form to round-off (`tests::agrees_with_simulate_to_round_off`).
#[inline(always)]
fn field(p: &Params, k: [f64; 4], x: f64, y: f64) -> Eval {
    let delta = (x * x + y * y).sqrt();
    let r = 1.0 / (x * delta);
    let (inv_x, inv_delta) = (delta * r, x * r);
    let gamma = p.lambda * y * inv_x;
    let (e0, e1) = (p.gamma_star - gamma, p.delta_star - delta);
    let v0 = k[0] * e0 + k[1] * e1;
    let v1 = k[2] * e0 + k[3] * e1;
    let u1 = -(delta * inv_x) * v1;
    let u2 = -(x * inv_delta) * (x * inv_delta) * p.inv_lambda * v0 - (y * inv_x * inv_delta) * v1;
    let finite_p = (x - x == 0.0) & (y - y == 0.0);
    let finite_u = (u1 - u1 == 0.0) & (u2 - u2 == 0.0);
    // Same precedence as `Scenario::observe` then the control check.
    let c = if !finite_u { code(Status::NumericalFailure) } else { RUNNING };
    let c = if delta <= p.range_floor { code(Status::Collision) } else { c };
    let c = if x <= 0.0 { code(Status::TargetLost) } else { c };
    let c = if !finite_p { code(Status::NumericalFailure) } else { c };
    Eval { gamma, delta, u1, u2, dpx: -u1 + y * u2, dpy: -x * u2, dth: u2, darc: u1.abs(), code: c }
}

/// Everything a block carries from step to step, lane-wise.
#[derive(Clone, Copy)]
struct LaneState {
    px: Lane,
    py: Lane,
    th: Lane,
    arc: Lane,
    k: [Lane; 4],
    /// `RUNNING`, or the code of the status that stopped the lane.
    status: Lane,
    /// The last recorded sample's state, features and the running metrics.
    last_px: Lane,
    last_py: Lane,
    last_th: Lane,
    last_arc: Lane,
    gamma: Lane,
    delta: Lane,
    samples: Lane,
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
            px: b.px,
            py: b.py,
            th: b.th,
            arc: [0.0; LANES],
            k: b.k,
            status: [RUNNING; LANES],
            last_px: b.px,
            last_py: b.py,
            last_th: b.th,
            last_arc: [0.0; LANES],
            gamma: [f64::NAN; LANES],
            delta: [f64::NAN; LANES],
            samples: [0.0; LANES],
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
    let (dt, h2, h6) = (sp.dt, 0.5 * sp.dt, sp.dt / 6.0);
    let tol2 = sp.tolerance * sp.tolerance;
    // One loop over the lanes with the whole step in its body: LLVM vectorizes it across
    // lanes and keeps the stages in registers. Branch-free: every lane computes, masks select.
    let mut alive = 0u64;
    for i in 0..LANES {
        let k = [st.k[0][i], st.k[1][i], st.k[2][i], st.k[3][i]];
        let (px, py, th, arc) = (st.px[i], st.py[i], st.th[i], st.arc[i]);
        let k1 = field(p, k, px, py);
        // Record sample `t` (as `OutcomeTracker::record`).
        let run = st.status[i] == RUNNING;
        let ok = run & (k1.code == RUNNING);
        let (e0, e1) = (k1.gamma - p.gamma_star, k1.delta - p.delta_star);
        let inside = e0 * e0 + e1 * e1 < tol2;
        let was_outside = st.inside_since[i] != st.inside_since[i];
        let since = if !inside { f64::NAN } else if was_outside { t } else { st.inside_since[i] };
        let (u1, u2, g) = (k1.u1.abs(), k1.u2.abs(), k1.gamma.abs());
        st.last_px[i] = if ok { px } else { st.last_px[i] };
        st.last_py[i] = if ok { py } else { st.last_py[i] };
        st.last_th[i] = if ok { th } else { st.last_th[i] };
        st.last_arc[i] = if ok { arc } else { st.last_arc[i] };
        st.gamma[i] = if ok { k1.gamma } else { st.gamma[i] };
        st.delta[i] = if ok { k1.delta } else { st.delta[i] };
        st.peak_u1[i] = if ok & (u1 > st.peak_u1[i]) { u1 } else { st.peak_u1[i] };
        st.peak_u2[i] = if ok & (u2 > st.peak_u2[i]) { u2 } else { st.peak_u2[i] };
        st.min_range[i] = if ok & (k1.delta < st.min_range[i]) { k1.delta } else { st.min_range[i] };
        st.max_abs_gamma[i] = if ok & (g > st.max_abs_gamma[i]) { g } else { st.max_abs_gamma[i] };
        st.inside_since[i] = if ok { since } else { st.inside_since[i] };
        st.samples[i] += if ok { 1.0 } else { 0.0 };
        // Advance by one RK4 step (as `rk4_step`: q + (k1 + (k2 + k3)·2 + k4)·(dt/6)).
        let k2 = field(p, k, px + k1.dpx * h2, py + k1.dpy * h2);
        let k3 = field(p, k, px + k2.dpx * h2, py + k2.dpy * h2);
        let k4 = field(p, k, px + k3.dpx * dt, py + k3.dpy * dt);
        let npx = px + ((k1.dpx + (k2.dpx + k3.dpx) * 2.0) + k4.dpx) * h6;
        let npy = py + ((k1.dpy + (k2.dpy + k3.dpy) * 2.0) + k4.dpy) * h6;
        let nth = th + ((k1.dth + (k2.dth + k3.dth) * 2.0) + k4.dth) * h6;
        let narc = arc + ((k1.darc + (k2.darc + k3.darc) * 2.0) + k4.darc) * h6;
        let finite = (npx - npx == 0.0) & (npy - npy == 0.0) & (nth - nth == 0.0) & (narc - narc == 0.0);
        let c = if !finite { code(Status::NumericalFailure) } else { RUNNING };
        let c = if k4.code != RUNNING { k4.code } else { c };
        let c = if k3.code != RUNNING { k3.code } else { c };
        let c = if k2.code != RUNNING { k2.code } else { c };
        // On the last sample nothing advances; a lane stops at the first failure.
        let advance = ok & (c == RUNNING) & !last;
        st.status[i] = if !ok { if run { k1.code } else { st.status[i] } } else if !advance & !last { c } else { st.status[i] };
        st.px[i] = if advance { npx } else { px };
        st.py[i] = if advance { npy } else { py };
        st.th[i] = if advance { nth } else { th };
        st.arc[i] = if advance { narc } else { arc };
        alive |= advance as u64;
    }
    alive != 0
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

    /// The best step this CPU runs, detected once. `EVS_SIMD=portable` (or `avx2`) in the
    /// environment caps the choice, for benchmarks and for checking results across machines.
    pub fn select() -> (StepFn, &'static str) {
        static CHOICE: std::sync::OnceLock<(StepFn, &'static str)> = std::sync::OnceLock::new();
        *CHOICE.get_or_init(|| {
            let cap = std::env::var("EVS_SIMD").unwrap_or_default();
            #[cfg(target_arch = "x86_64")]
            {
                let has_avx2 = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
                let has_avx512 = has_avx2
                    && is_x86_feature_detected!("avx512f")
                    && is_x86_feature_detected!("avx512dq")
                    && is_x86_feature_detected!("avx512vl");
                if has_avx512 && cap != "avx2" && cap != "portable" {
                    return (avx512 as StepFn, "x86_64+avx512");
                }
                if has_avx2 && cap != "portable" {
                    return (avx2 as StepFn, "x86_64+avx2");
                }
            }
            let _ = cap;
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
            lambda: sc.controller.focal_length(),
            inv_lambda: 1.0 / sc.controller.focal_length(),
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
        o.final_pose = pose_from_landmark(&Point2::new(st.last_px[i], st.last_py[i]), st.last_th[i], &sc.target);
        o.samples = st.samples[i] as usize;
        o.path_length = st.last_arc[i];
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
