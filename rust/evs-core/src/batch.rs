//! The batch engine: many independent closed loops of one [`Scenario`], each with its own
//! initial pose and gain, integrated by the same RK4 as [`crate::simulate`] (same `dt`,
//! same stages, same stopping rules, results equal to round-off; proven in the tests).
//!
//! Layout: structure-of-arrays blocks of [`LANES`] trajectories advanced together so the
//! arithmetic vectorizes; blocks run in parallel on rayon; the block kernel is compiled for
//! AVX-512, AVX2+FMA and baseline x86-64 and picked at run time ([`simd_target`]), once per
//! law (the proportional law with any gain or with diagonal gains, the barrier law of
//! [`crate::safe`] with and without a bearing bound: `LaneLaw`), so a law never slows
//! another. Nothing per step is stored: each trajectory leaves one [`Outcome`].
//!
//! A trajectory's outcome depends only on its own inputs (and on whether the batch's gains
//! came as diagonals, which picks the kernel), so results are bit-identical whatever the
//! thread count, the chunking by the caller or the lane it lands in.
//!
//! Where the time goes, on the 2-core AMD EPYC these figures come from (AVX2): a trajectory-step is
//! four evaluations of the field, each one square root and one division (about a third of the time:
//! the unit that computes them is not fully pipelined) and some twenty multiplications, plus the
//! RK4 sums and the outcome metrics; the multipliers are the busiest units. What paid, measured on
//! one thread (36 → 49 M trajectory-steps/s): fewer multiplications in the field (λ folded into the
//! gains, `1/x` and `1/δ` from one reciprocal), a kernel for diagonal gains, slicing each stage so
//! that the roots of the next slice overlap the rest of this one, fused multiply-adds, and checking
//! stage 1's control only through the new state. A Newton square root on the multipliers was
//! measured slower than the hardware's.

// `v - v == 0.0` is the branch-free, vectorizable finiteness test (false for ±inf and NaN).
#![allow(clippy::eq_op)]

use crate::controller::{Gain, Law};
use crate::error::{EvsError, Result};
use crate::landmark::{landmark_map_xyt, pose_from_landmark};
use crate::lanes::{Group, LANES, Lane, Num};
use crate::safe::{BarrierLaw, ln_lane};
use crate::simulation::{CANCEL_POLL_STEPS, MAX_CONTROL, Outcome, RANGE_FLOOR, Scenario, Status};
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
    /// Worker threads; `None` uses rayon's global pool (all cores). The pool of `threads`
    /// workers gives each a stack of [`WORKER_STACK`] bytes.
    pub threads: Option<usize>,
    /// Set from another thread to stop the batch early with [`EvsError::Cancelled`].
    pub cancel: Option<&'a AtomicBool>,
    /// Incremented by the number of trajectories in each finished block (progress).
    pub completed: Option<&'a AtomicUsize>,
}

/// Stack of each worker of a [`BatchOptions::threads`] pool: 8 MiB, the main thread's usual
/// size (rayon's default is 2 MiB). Optimized, a pack of the stack engine needs about 0.1 MiB;
/// unoptimized (every temporary in the frame), 1.3 MiB at 8 lanes and 2.2 MiB at 16.
pub const WORKER_STACK: usize = 8 << 20;

impl BatchOptions<'_> {
    /// Runs `work` on rayon's global pool, or on a pool of `threads` workers.
    pub(crate) fn run<T: Send>(&self, work: impl FnOnce() -> Result<T> + Send) -> Result<T> {
        match self.threads {
            None => work(),
            Some(t) => rayon::ThreadPoolBuilder::new()
                .num_threads(t.max(1))
                .stack_size(WORKER_STACK)
                .build()
                .map_err(|e| EvsError::invalid("workers", t, e.to_string()))?
                .install(work),
        }
    }
}

/// The slices a stage's lane loop runs in (see `step_lanes`).
const SLICES: usize = 8;
const _: () = assert!(
    LANES.is_multiple_of(SLICES * crate::lanes::GROUP),
    "a slice is a whole number of passes"
);

/// Status codes travel as `f64` lanes so that the selects stay in vector registers.
const RUNNING: f64 = -1.0;
/// A lane that stopped in the step being taken, why not yet named (see `settle_stops`).
const STOPPING: f64 = -2.0;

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
pub fn simulate_batch(
    sc: &Scenario,
    poses: &[f64],
    gains: BatchGains<'_>,
    opts: &BatchOptions<'_>,
) -> Result<Vec<Outcome>> {
    simulate_batch_on(kernels::select().0, sc, poses, gains, opts)
}

/// [`simulate_batch`] on the kernel of `isa`.
fn simulate_batch_on(
    isa: kernels::Isa,
    sc: &Scenario,
    poses: &[f64],
    gains: BatchGains<'_>,
    opts: &BatchOptions<'_>,
) -> Result<Vec<Outcome>> {
    let n = validate_poses(poses)?;
    let k = gain_rows(sc, gains, n)?;
    let diagonal = match gains {
        BatchGains::Diagonal(_) => true,
        BatchGains::Scenario => k[0][1] == 0.0 && k[0][2] == 0.0,
        BatchGains::Full(_) => false,
    };
    let mut out = vec![placeholder(sc); n];
    let run = |out: &mut [Outcome]| {
        out.par_chunks_mut(LANES)
            .enumerate()
            .try_for_each(|(b, chunk)| {
                let first = b * LANES;
                let block = Block::load(
                    sc,
                    &poses[3 * first..3 * (first + chunk.len())],
                    &k[first..first + chunk.len()],
                );
                run_block_on(isa, sc, block, diagonal, chunk, opts.cancel)?;
                for (o, pose) in chunk.iter_mut().zip(poses[3 * first..].chunks_exact(3)) {
                    let pose = Vector3::new(pose[0], pose[1], pose[2]);
                    let barrier = matches!(sc.controller.law(), Law::Barrier(_));
                    if let Some(status) = barrier
                        .then(|| sc.outside_safe_set(&landmark_map_xyt(&pose, &sc.target)))
                        .flatten()
                    {
                        // A barrier law's start outside its safe set: refused, as
                        // `Scenario::new` does.
                        *o = Outcome {
                            status,
                            ..placeholder(sc)
                        };
                    }
                    if o.samples == 0 {
                        o.final_pose = pose; // exactly the start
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
    if poses.is_empty() || !poses.len().is_multiple_of(3) {
        return Err(EvsError::Shape {
            name: "initial_poses",
            got: format!("{} values", poses.len()),
            expected: "N × 3 with N ≥ 1".into(),
        });
    }
    if let Some(i) = poses.iter().position(|v| !v.is_finite()) {
        let row = &poses[3 * (i / 3)..3 * (i / 3) + 3];
        return Err(EvsError::invalid(
            "initial_poses",
            format!("row {} {row:?}", i / 3),
            "must be finite",
        ));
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
            expected: format!(
                "{n} × {} (one row per initial pose)",
                if width == 2 { "2" } else { "2 × 2" }
            ),
        });
    }
    rows.chunks_exact(width)
        .enumerate()
        .map(|(i, r)| {
            let m = if width == 2 {
                Matrix2::new(r[0], 0.0, 0.0, r[1])
            } else {
                Matrix2::new(r[0], r[1], r[2], r[3])
            };
            Gain::new(m).map(|g| flat(g.matrix())).map_err(|e| match e {
                EvsError::InvalidParameter { reason, .. } => {
                    EvsError::invalid("gains", format!("row {i} {r:?}"), reason)
                }
                other => other,
            })
        })
        .collect()
}

fn placeholder(sc: &Scenario) -> Outcome {
    Outcome {
        status: Status::NotConverged,
        final_pose: sc.initial_pose,
        final_features: Vector2::repeat(f64::NAN),
        final_error: Vector2::repeat(f64::NAN),
        convergence_time: f64::NAN,
        path_length: 0.0,
        min_range: f64::NAN,
        max_abs_bearing: f64::NAN,
        peak_input: Vector2::repeat(f64::NAN),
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
        let mut b = Block {
            px: [0.0; LANES],
            py: [0.0; LANES],
            th: [0.0; LANES],
            k: [[0.0; LANES]; 4],
        };
        let n = gains.len();
        for i in 0..LANES {
            let j = i.min(n - 1);
            let pose = Vector3::new(poses[3 * j], poses[3 * j + 1], poses[3 * j + 2]);
            let p = landmark_map_xyt(&pose, &sc.target);
            b.px[i] = p.x;
            b.py[i] = p.y;
            b.th[i] = pose[2];
            for (lane, g) in b.k.iter_mut().zip(gains[j]) {
                lane[i] = g;
            }
        }
        b
    }
}

/// Scenario constants the kernel needs, copied out once per block.
#[derive(Clone, Copy)]
pub(crate) struct Params {
    lambda: f64,
    inv_lambda: f64,
    gamma_star: f64,
    /// `γ*/λ`, the goal's normalized bearing.
    g_star: f64,
    delta_star: f64,
    range_floor: f64,
}

/// One evaluation of the closed-loop field for a lane or a group of lanes: the features, the
/// control (negated: `w = −u`, see [`field`]) and the rates of `p` and the arc length. Where the
/// law is undefined some of them are NaN or infinite: [`in_domain`] and [`finite_control`] say
/// where, [`status_code`] says why.
#[derive(Clone, Copy)]
struct Eval<V> {
    gamma: V,
    delta: V,
    /// `−u₁`.
    w1: V,
    /// `−u₂`, which is also `−θ̇`.
    w2: V,
    dpx: V,
    dpy: V,
    darc: V,
}

/// A feature-space law as the kernel evaluates it, lane by lane: the feature rate
/// `ṡ* = (v₀, v₁)` that `u = J⁻¹ ṡ*` then realizes. Chosen once per batch, at compile time
/// (each law has its own copy of the kernel), so the proportional kernel is exactly what it
/// was before other laws existed.
pub(crate) trait LaneLaw: Copy + Send + Sync {
    /// What the kernel's lane loops compute with, whichever measured faster (AMD EPYC, AVX2): one
    /// lane (`f64`) for the proportional law, whose stage loops are sliced so that the square roots
    /// and divisions overlap other work, and for the bounded barrier, whose two logarithms per
    /// stage leave no registers for a second group; [`Group`] for the unbounded barrier.
    type V: Num;
    /// A lane's gain `[K₁₁, K₁₂, K₂₁, K₂₂]` as [`LaneLaw::scaled_rate`] takes it, once per lane.
    fn lane_gain(&self, _: &Params, k: [f64; 4]) -> [f64; 4] {
        k
    }
    /// `(ṡ*₁/λ, ṡ*₂)` from the normalized bearing `g = y/x = γ/λ`, the range and the lane's gain:
    /// the bearing rate in normalized image coordinates, which is what `J⁻¹` needs.
    fn scaled_rate<V: Num>(&self, p: &Params, k: [V; 4], g: V, delta: V) -> (V, V);
}

/// `ṡ* = K (s* − s)` (eq. 15), with any gain (`FULL`) or a diagonal one, whose kernel skips
/// the off-diagonal terms (zero for every lane of a batch given `BatchGains::Diagonal`).
#[derive(Clone, Copy)]
pub(crate) struct Proportional<const FULL: bool>;

/// With λ folded into the gain, `[K₁₁, K₁₂/λ, λK₂₁, K₂₂]`, it needs no λ at all:
/// `ṡ*₁/λ = K₁₁ (g* − g) + (K₁₂/λ)(δ* − δ)` and `ṡ*₂ = λK₂₁ (g* − g) + K₂₂ (δ* − δ)`.
impl<const FULL: bool> LaneLaw for Proportional<FULL> {
    type V = f64;
    fn lane_gain(&self, p: &Params, k: [f64; 4]) -> [f64; 4] {
        [k[0], k[1] / p.lambda, k[2] * p.lambda, k[3]]
    }
    #[inline(always)]
    fn scaled_rate<V: Num>(&self, p: &Params, k: [V; 4], g: V, delta: V) -> (V, V) {
        let (e0, e1) = (V::splat(p.g_star) - g, V::splat(p.delta_star) - delta);
        if FULL {
            (k[0].mul_add(e0, k[1] * e1), k[2].mul_add(e0, k[3] * e1))
        } else {
            (k[0] * e0, k[3] * e1)
        }
    }
}

/// The barrier law `ṡ* = −Dψ⁻¹ K (ψ(s) − ψ(s*))` of [`crate::safe`], with the bearing
/// bounded (`FOV`) or not, and the vectorizable logarithm [`ln_lane`]; lane by lane.
#[derive(Clone, Copy)]
pub(crate) struct Barrier<const FOV: bool>(BarrierLaw);

/// The barrier kernels' lane arithmetic, as measured (AMD EPYC, AVX2): the bounded barrier's two
/// logarithms per stage leave no registers for a second group (it runs at half speed with one).
macro_rules! barrier_law {
    ($fov:literal, $v:ty) => {
        impl LaneLaw for Barrier<$fov> {
            type V = $v;
            #[inline(always)]
            fn scaled_rate<V: Num>(&self, p: &Params, k: [V; 4], g: V, delta: V) -> (V, V) {
                let [v0, v1] = V::map(
                    [k[0], k[1], k[2], k[3], g, delta],
                    #[inline(always)]
                    |[k0, k1, k2, k3, g, delta]| {
                        let [w1, w2, d1, d2] =
                            self.0.parts_of::<$fov>(p.lambda * g, delta, ln_lane);
                        let v = crate::safe::barrier_rate([k0, k1, k2, k3], w1, w2, d1, d2);
                        [v[0] * p.inv_lambda, v[1]]
                    },
                );
                (v0, v1)
            }
        }
    };
}
barrier_law!(true, f64);
barrier_law!(false, Group);

/// The closed-loop vector field of [`Scenario::closed_loop_rate`] for a lane or a group of
/// lanes: `h`, the law `u = J⁻¹ ṡ*` (`ṡ* = K (s* − s)` for the proportional law), the
/// landmark kinematics `ṗ = J_ℓ M u = [−u₁ + u₂ y, −u₂ x]`. Written branch-free, so the
/// lane loop that calls it vectorizes.
///
/// `J⁻¹` (eq. 14) is evaluated in body coordinates, where it needs one square root and one
/// division: with `η = λδ/x` and `γ = λy/x`,
/// `J⁻¹ = [[0, −δ/x], [−x²/(λδ²), −y/(xδ)]]`, and with `r = 1/(xδ)` its entries are
/// `δ/x = δ·(δr)`, `x²/δ² = (x² r)²` and `y/(xδ) = y r`; the law gives `ṡ*₁/λ` rather than
/// `ṡ*₁` ([`LaneLaw::scaled_rate`]), so no λ is left. Equal to the closed form to round-off
/// (`tests::agrees_with_simulate_to_round_off`).
///
/// It computes `w = −u` rather than `u`, which saves every negation: `w₁ = (δ/x)·v₁`,
/// `w₂ = (x/δ)² · v₀/λ + (y/(xδ))·v₁`, `ṗ = [w₁ − y w₂, x w₂]` and `θ̇ = −w₂`, with fused
/// multiply-adds where a product meets a sum.
#[inline(always)]
fn field<V: Num, L: LaneLaw>(p: &Params, law: &L, k: [V; 4], x: V, y: V) -> Eval<V> {
    let (delta, r) = roots(x, y);
    field_with(p, law, k, x, y, delta, r)
}

/// `δ = √(x² + y²)` and `1/(xδ)`: the square root and the division of [`field`].
#[inline(always)]
fn roots<V: Num>(x: V, y: V) -> (V, V) {
    let delta = x.mul_add(x, y * y).sqrt();
    (delta, V::splat(1.0) / (x * delta))
}

/// [`field`] given its [`roots`].
#[inline(always)]
fn field_with<V: Num, L: LaneLaw>(
    p: &Params,
    law: &L,
    k: [V; 4],
    x: V,
    y: V,
    delta: V,
    r: V,
) -> Eval<V> {
    let inv_x = delta * r;
    let g = y * inv_x;
    let (v0, v1) = law.scaled_rate(p, k, g, delta);
    let w1 = (delta * inv_x) * v1;
    let cos = (x * x) * r;
    let w2 = (cos * cos).mul_add(v0, (y * r) * v1);
    Eval {
        gamma: V::splat(p.lambda) * g,
        delta,
        w1,
        w2,
        dpx: (-y).mul_add(w2, w1),
        dpy: x * w2,
        darc: w1.abs(),
    }
}

/// The target in front of the camera (`x > 0`) and farther than the minimum range: false
/// for NaN.
#[inline(always)]
fn in_domain<V: Num>(p: &Params, x: V, e: &Eval<V>) -> V::Mask {
    x.gt(V::splat(0.0)) & e.delta.gt(V::splat(p.range_floor))
}

/// Both inputs finite (`w − w` is 0 for finite `w`, NaN otherwise).
#[inline(always)]
fn finite_control<V: Num>(e: &Eval<V>) -> V::Mask {
    ((e.w1 - e.w1) + (e.w2 - e.w2)).eq(V::splat(0.0))
}

/// A control beyond [`MAX_CONTROL`] (`|u₁|` or `|u₂|`; false for NaN, which the status
/// codes catch): a recorded sample with it ends the run as a numerical failure.
#[inline(always)]
fn out_of_range<V: Num>(e: &Eval<V>) -> V::Mask {
    let (a, b) = (e.w1.abs(), e.w2.abs());
    V::select(a.gt(b), a, b).gt(V::splat(MAX_CONTROL))
}

/// The status code of [`Scenario::closed_loop_rate`] at `(x, y)`: `RUNNING` where the law is
/// defined, else why not, with the precedence of `Scenario::observe` then the control check.
///
/// `status_code(..) == RUNNING` is exactly `in_domain(..) & finite_control(..)`, which the
/// kernel evaluates instead (`tests::domain_masks_are_the_status_codes`): the one extra
/// condition here, a finite `p`, follows from the others, because a non-finite `x` or `y`
/// with `x > 0` and `δ > δ_min` makes `δ` infinite, `1/(xδ)` zero, `1/x = δ · 0` NaN and so `u₁`.
#[inline(always)]
fn status_code(p: &Params, x: f64, y: f64, e: &Eval<f64>) -> f64 {
    let finite_p = (x - x == 0.0) & (y - y == 0.0);
    let finite_u = (e.w1 - e.w1 == 0.0) & (e.w2 - e.w2 == 0.0);
    let c = if !finite_u {
        code(Status::NumericalFailure)
    } else {
        RUNNING
    };
    let c = if e.delta <= p.range_floor {
        code(Status::Collision)
    } else {
        c
    };
    let c = if x <= 0.0 {
        code(Status::TargetLost)
    } else {
        c
    };
    if !finite_p {
        code(Status::NumericalFailure)
    } else {
        c
    }
}

/// Stages 2–4 of one RK4 step from `q = [px, py, θ, arc]` with stage 1 `k1` (as
/// `integrator::rk4_step`: `q + (k1 + (k2 + k3)·2 + k4)·(dt/6)`, with `θ̇ = −w₂`): the points
/// the stages are evaluated at, the stages, and the new state. The lane loops of
/// [`step_lanes`] compute the same, stage by stage, with the same [`stage_point`],
/// [`rk4_partial`] and [`rk4_sum`] (a stage point that differed by a bit could be outside
/// the domain for the kernel and inside for [`settle_stops`], which would then find no
/// reason for the stop).
#[derive(Clone, Copy)]
struct Stages<V> {
    at: [(V, V); 3],
    k: [Eval<V>; 3],
    next: [V; 4],
}

/// `p + ṗ h`, the point a later stage is evaluated at. This and [`rk4_partial`], [`rk4_sum`]
/// are the kernel's RK4 arithmetic, shared with [`rk4_stages`] so that [`settle_stops`],
/// which redoes a stopped lane's step, finds the very points the kernel stopped at.
#[inline(always)]
fn stage_point<V: Num>(p: V, rate: V, h: V) -> V {
    rate.mul_add(h, p)
}

/// `k₁ + (k₂ + k₃)·2`, in `rk4_step`'s order.
#[inline(always)]
fn rk4_partial<V: Num>(k1: V, k2: V, k3: V) -> V {
    (k2 + k3).mul_add(V::splat(2.0), k1)
}

/// `q + (partial + k₄)·h` with `h = dt/6` (or `−dt/6` for `θ`, whose rate is `−w₂`).
#[inline(always)]
fn rk4_sum<V: Num>(q: V, partial: V, k4: V, h: V) -> V {
    (partial + k4).mul_add(h, q)
}

#[inline(always)]
fn rk4_stages<V: Num, L: LaneLaw>(
    sp: &StepParams<L>,
    k: [V; 4],
    q: [V; 4],
    k1: &Eval<V>,
) -> Stages<V> {
    let (p, law) = (&sp.field, &sp.law);
    let (dt, h2, h6) = (
        V::splat(sp.dt),
        V::splat(0.5 * sp.dt),
        V::splat(sp.dt / 6.0),
    );
    let [px, py, th, arc] = q;
    let at2 = (stage_point(px, k1.dpx, h2), stage_point(py, k1.dpy, h2));
    let k2 = field(p, law, k, at2.0, at2.1);
    let at3 = (stage_point(px, k2.dpx, h2), stage_point(py, k2.dpy, h2));
    let k3 = field(p, law, k, at3.0, at3.1);
    let at4 = (stage_point(px, k3.dpx, dt), stage_point(py, k3.dpy, dt));
    let k4 = field(p, law, k, at4.0, at4.1);
    let npx = rk4_sum(px, rk4_partial(k1.dpx, k2.dpx, k3.dpx), k4.dpx, h6);
    let npy = rk4_sum(py, rk4_partial(k1.dpy, k2.dpy, k3.dpy), k4.dpy, h6);
    let nth = rk4_sum(th, rk4_partial(k1.w2, k2.w2, k3.w2), k4.w2, -h6);
    let narc = rk4_sum(arc, rk4_partial(k1.darc, k2.darc, k3.darc), k4.darc, h6);
    Stages {
        at: [at2, at3, at4],
        k: [k2, k3, k4],
        next: [npx, npy, nth, narc],
    }
}

/// Whether every component of the new state is finite.
#[inline(always)]
fn finite_state<V: Num>(s: &Stages<V>) -> V::Mask {
    let [a, b, c, d] = s.next;
    ((a - a) + (b - b) + (c - c) + (d - d)).eq(V::splat(0.0))
}

/// The gains `[K₁₁, K₁₂, K₂₁, K₂₂]` of a block's lanes, fixed for the run.
type LaneGains = [Lane; 4];

/// What a block carries from step to step, lane-wise: the loop state, the status and the
/// running metrics (as `OutcomeTracker`). The last recorded sample is the current state, or,
/// for a lane that stopped, in [`Lanes::stop`].
#[derive(Clone, Copy)]
struct LaneState {
    px: Lane,
    py: Lane,
    th: Lane,
    arc: Lane,
    /// `RUNNING`, or the code of the status that stopped the lane (`STOPPING` within a step).
    status: Lane,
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
            status: [RUNNING; LANES],
            peak_u1: [0.0; LANES],
            peak_u2: [0.0; LANES],
            min_range: [f64::INFINITY; LANES],
            max_abs_gamma: [0.0; LANES],
            inside_since: [f64::NAN; LANES],
        }
    }
}

/// What one stage's lane loop hands the next, lane-wise.
#[derive(Clone, Copy)]
struct Scratch {
    /// Where the next stage is evaluated: `[x, y]`, two buffers, stage 2 reading the first
    /// and writing the second, stage 3 the reverse, so that a stage can read ahead.
    at: [[Lane; 2]; 2],
    /// Stage 1's `[ṗx, ṗy, −θ̇, arc']`, then `k1 + (k2 + k3)·2`.
    acc: [Lane; 4],
    /// Stage 2's.
    k2: [Lane; 4],
    /// 0 where the sample is recorded (stage 1 defined, lane running), NaN elsewhere.
    ok: Lane,
    /// 0 where every later stage so far is in its domain, NaN elsewhere.
    dom: Lane,
    /// The [`roots`] `[δ, 1/(xδ)]` of the stage being evaluated.
    roots: [Lane; 2],
}

/// A block's lanes in flight.
struct Lanes {
    /// The states of the step before, the current step and the next, rotating (the kernel
    /// reads one and writes another: a select that writes back where it read compiles to a
    /// masked store, slow on AMD's Zen). A lane that stops keeps its state from then on.
    states: [LaneState; 3],
    /// For each lane that stopped: its last recorded sample `[px, py, θ, arc]` and its number
    /// of samples, as they were when it stopped.
    stop: [Lane; 5],
    /// Which of `states` holds the end of the run.
    end: usize,
    scratch: Scratch,
}

impl Lanes {
    fn new(b: &Block) -> Self {
        let zero = [0.0; LANES];
        Lanes {
            states: [LaneState::new(b); 3],
            stop: [zero; 5],
            end: 0,
            scratch: Scratch {
                at: [[zero; 2]; 2],
                acc: [zero; 4],
                k2: [zero; 4],
                ok: zero,
                dom: zero,
                roots: [zero; 2],
            },
        }
    }
}

/// Step constants: the scenario's, the law's, `dt`, the tolerance and the number of steps.
#[derive(Clone, Copy)]
struct StepParams<L> {
    field: Params,
    law: L,
    dt: f64,
    tolerance: f64,
    steps: usize,
}

/// Records sample `t` of every running lane of `cur` (as `OutcomeTracker::record`) and, unless
/// this is the last sample (`LAST`), advances the lanes by one RK4 step with the law at every
/// stage (as `integrator::rk4_step` over `Scenario::closed_loop_rate`), into `next`. Lanes
/// whose law leaves its domain stop and keep their state; their status is left `STOPPING`,
/// for [`settle_stops`] to name. Returns whether any lane is still running and whether any
/// stopped.
///
/// One lane loop per RK4 stage, vectorized across lanes, branch-free (every lane computes,
/// masks select), in the law's lane arithmetic `L::V`.
///
/// Before the last sample, stage 1's control is not checked for finiteness here: where it is
/// not finite the new state is not either (`ṗ` carries `w₁` and `x w₂` with `x > 0`), so the
/// lane stops all the same, and [`settle_stops`] finds the cause and takes back the metrics
/// this sample offered.
#[inline(always)]
fn step_lanes<L: LaneLaw, const LAST: bool>(
    sp: &StepParams<L>,
    gains: &LaneGains,
    cur: &LaneState,
    next: &mut LaneState,
    sc: &mut Scratch,
    t: f64,
) -> (bool, bool) {
    type V<L> = <L as LaneLaw>::V;
    let (p, law) = (&sp.field, &sp.law);
    let (dt, h2, h6) = (
        V::<L>::splat(sp.dt),
        V::<L>::splat(0.5 * sp.dt),
        V::<L>::splat(sp.dt / 6.0),
    );
    let (tol2, t, zero, inf, nan) = (
        V::<L>::splat(sp.tolerance * sp.tolerance),
        V::<L>::splat(t),
        V::<L>::splat(0.0),
        V::<L>::splat(f64::INFINITY),
        V::<L>::splat(f64::NAN),
    );
    let get = |a: &Lane, i: usize| V::<L>::load(a, i);
    let put = |a: &mut Lane, i: usize, v: V<L>| v.store(a, i);
    let k_of = |i: usize| {
        [
            get(&gains[0], i),
            get(&gains[1], i),
            get(&gains[2], i),
            get(&gains[3], i),
        ]
    };
    let max = |a: V<L>, b: V<L>| V::<L>::select(a.gt(b), a, b);
    let min = |a: V<L>, b: V<L>| V::<L>::select(a.lt(b), a, b);
    // Each stage's lane loop runs in slices, the roots of slice q + 1 issued before the body
    // of slice q: the square roots and divisions then run while the multiplications of the
    // slice before do (measured 5 % faster than a roots loop, then a body loop).
    let Scratch {
        at: [at_a, at_b],
        acc,
        k2: k2s,
        ok: oks,
        dom: doms,
        roots: rb,
    } = sc;
    let passes = LANES / V::<L>::WIDTH / SLICES;
    let fill_roots = |buf: &mut [Lane; 2], xs: &Lane, ys: &Lane, q: usize| {
        for i in q * passes..(q + 1) * passes {
            let (d, r) = roots(get(xs, i), get(ys, i));
            put(&mut buf[0], i, d);
            put(&mut buf[1], i, r);
        }
    };
    macro_rules! stage {
        ($xs:expr, $ys:expr, |$i:ident, $x:ident, $y:ident, $d:ident, $r:ident| $body:block) => {
            fill_roots(rb, $xs, $ys, 0);
            for q in 0..SLICES {
                if q + 1 < SLICES {
                    fill_roots(rb, $xs, $ys, q + 1);
                }
                for $i in q * passes..(q + 1) * passes {
                    let ($x, $y) = (get($xs, $i), get($ys, $i));
                    let ($d, $r) = (get(&rb[0], $i), get(&rb[1], $i));
                    $body
                }
            }
        };
    }
    // Stage 1, and the sample's metrics (as `OutcomeTracker::record`).
    let (mut alive, mut stopped) = (0u64, 0u64);
    stage!(&cur.px, &cur.py, |i, px, py, delta, r| {
        let k1 = field_with(p, law, k_of(i), px, py, delta, r);
        let run = get(&cur.status, i).eq(V::<L>::splat(RUNNING));
        let ok = run & in_domain(p, px, &k1);
        let ok = if LAST { ok & finite_control(&k1) } else { ok };
        // `s* − s` is the proportional law's own error (LLVM shares it); its square is that
        // of `s − s*`.
        let (e0, e1) = (
            V::<L>::splat(p.gamma_star) - k1.gamma,
            V::<L>::splat(p.delta_star) - k1.delta,
        );
        let inside = e0.mul_add(e0, e1 * e1).lt(tol2);
        let since = get(&cur.inside_since, i);
        // Inside: the start of the stretch, `min(since, t)` (t where `since` is NaN, since
        // `since < t` is false); outside: NaN.
        put(
            &mut next.inside_since,
            i,
            V::<L>::select(ok, V::<L>::select(inside, min(since, t), nan), since),
        );
        // Running maxima and minimum as max / min: a lane that records nothing offers 0 (the
        // maxima are ≥ 0) or +∞, which never wins.
        put(
            &mut next.peak_u1,
            i,
            max(V::<L>::select(ok, k1.w1.abs(), zero), get(&cur.peak_u1, i)),
        );
        put(
            &mut next.peak_u2,
            i,
            max(V::<L>::select(ok, k1.w2.abs(), zero), get(&cur.peak_u2, i)),
        );
        put(
            &mut next.max_abs_gamma,
            i,
            max(
                V::<L>::select(ok, k1.gamma.abs(), zero),
                get(&cur.max_abs_gamma, i),
            ),
        );
        put(
            &mut next.min_range,
            i,
            min(V::<L>::select(ok, k1.delta, inf), get(&cur.min_range, i)),
        );
        // A recorded sample whose control is out of range ends the lane after it.
        let bad = out_of_range(&k1);
        put(oks, i, V::<L>::select(ok & !bad, zero, nan));
        if LAST {
            // Nothing advances; a running lane whose sample is undefined or out of range stops.
            let stops = run & (!ok | bad);
            put(
                &mut next.status,
                i,
                V::<L>::select(stops, V::<L>::splat(STOPPING), get(&cur.status, i)),
            );
            for (n, c) in [
                (&mut next.px, &cur.px),
                (&mut next.py, &cur.py),
                (&mut next.th, &cur.th),
                (&mut next.arc, &cur.arc),
            ] {
                put(n, i, get(c, i));
            }
            stopped |= V::<L>::any(stops) as u64;
            continue;
        }
        for (c, r) in [k1.dpx, k1.dpy, k1.w2, k1.darc].into_iter().enumerate() {
            put(&mut acc[c], i, r);
        }
        put(&mut at_a[0], i, stage_point(px, k1.dpx, h2));
        put(&mut at_a[1], i, stage_point(py, k1.dpy, h2));
    });
    if LAST {
        return (false, stopped != 0);
    }
    // Stage 2.
    stage!(&at_a[0], &at_a[1], |i, x, y, delta, r| {
        let k2 = field_with(p, law, k_of(i), x, y, delta, r);
        put(doms, i, V::<L>::select(in_domain(p, x, &k2), zero, nan));
        for (c, r) in [k2.dpx, k2.dpy, k2.w2, k2.darc].into_iter().enumerate() {
            put(&mut k2s[c], i, r);
        }
        put(&mut at_b[0], i, stage_point(get(&cur.px, i), k2.dpx, h2));
        put(&mut at_b[1], i, stage_point(get(&cur.py, i), k2.dpy, h2));
    });
    // Stage 3, and `k1 + (k2 + k3)·2` (the order of `rk4_step`).
    stage!(&at_b[0], &at_b[1], |i, x, y, delta, r| {
        let k3 = field_with(p, law, k_of(i), x, y, delta, r);
        // An addition rather than a select, which would write back where it read.
        let dom = get(doms, i) + V::<L>::select(in_domain(p, x, &k3), zero, nan);
        put(doms, i, dom);
        for (c, r) in [k3.dpx, k3.dpy, k3.w2, k3.darc].into_iter().enumerate() {
            let a = rk4_partial(get(&acc[c], i), get(&k2s[c], i), r);
            put(&mut acc[c], i, a);
        }
        put(&mut at_a[0], i, stage_point(get(&cur.px, i), k3.dpx, dt));
        put(&mut at_a[1], i, stage_point(get(&cur.py, i), k3.dpy, dt));
    });
    // Stage 4 and the new state. Where stage 1 is defined the state is finite, so a finite new
    // state has finite controls at every stage, and with `in_domain` at each that is exactly
    // "every stage's status is RUNNING" (see `status_code`).
    stage!(&at_a[0], &at_a[1], |i, x, y, delta, r| {
        let k4 = field_with(p, law, k_of(i), x, y, delta, r);
        let q = [
            get(&cur.px, i),
            get(&cur.py, i),
            get(&cur.th, i),
            get(&cur.arc, i),
        ];
        let n = [
            rk4_sum(q[0], get(&acc[0], i), k4.dpx, h6),
            rk4_sum(q[1], get(&acc[1], i), k4.dpy, h6),
            rk4_sum(q[2], get(&acc[2], i), k4.w2, -h6),
            rk4_sum(q[3], get(&acc[3], i), k4.darc, h6),
        ];
        let finite = ((n[0] - n[0]) + (n[1] - n[1]) + (n[2] - n[2]) + (n[3] - n[3])).eq(zero);
        let good = in_domain(p, x, &k4) & get(doms, i).eq(zero) & finite;
        let status = get(&cur.status, i);
        let (run, ok) = (status.eq(V::<L>::splat(RUNNING)), get(oks, i).eq(zero));
        // A lane stops at the first failure.
        let advance = ok & good;
        let stops = run & !advance;
        put(
            &mut next.status,
            i,
            V::<L>::select(stops, V::<L>::splat(STOPPING), status),
        );
        put(&mut next.px, i, V::<L>::select(advance, n[0], q[0]));
        put(&mut next.py, i, V::<L>::select(advance, n[1], q[1]));
        put(&mut next.th, i, V::<L>::select(advance, n[2], q[2]));
        put(&mut next.arc, i, V::<L>::select(advance, n[3], q[3]));
        alive |= V::<L>::any(advance) as u64;
        stopped |= V::<L>::any(stops) as u64;
    });
    (alive != 0, stopped != 0)
}

/// Names the status of the lanes that `step_lanes` left `STOPPING` at step `step`, by redoing
/// their step one lane at a time with the status codes (a lane stops once, so this runs at
/// most once per lane), and records their last sample: the first stage's status if the
/// sample is undefined (the last sample is then the step before's, `prev`), else a
/// numerical failure if its control is out of range ([`MAX_CONTROL`]; the sample is
/// recorded), else (as `rk4_step`) the first failing later stage's, else a non-finite new
/// state's. `last`: this is the last sample, which takes no step.
#[cold]
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn settle_stops<L: LaneLaw>(
    sp: &StepParams<L>,
    gains: &LaneGains,
    prev: &LaneState,
    cur: &LaneState,
    next: &mut LaneState,
    stop: &mut [Lane; 5],
    step: usize,
    last: bool,
) {
    let p = &sp.field;
    for i in 0..LANES {
        if next.status[i] != STOPPING {
            continue;
        }
        let k = [gains[0][i], gains[1][i], gains[2][i], gains[3][i]];
        let q = [cur.px[i], cur.py[i], cur.th[i], cur.arc[i]];
        let k1 = field(p, &sp.law, k, q[0], q[1]);
        let c1 = status_code(p, q[0], q[1], &k1);
        let (status, last, samples) = if c1 != RUNNING {
            // The sample is not recorded: its metrics (see `step_lanes`) are taken back.
            for (n, c) in [
                (&mut next.inside_since, &cur.inside_since),
                (&mut next.peak_u1, &cur.peak_u1),
                (&mut next.peak_u2, &cur.peak_u2),
                (&mut next.min_range, &cur.min_range),
                (&mut next.max_abs_gamma, &cur.max_abs_gamma),
            ] {
                n[i] = c[i];
            }
            (c1, [prev.px[i], prev.py[i], prev.th[i], prev.arc[i]], step)
        } else if out_of_range(&k1) || last {
            // Recorded, its control out of range (at the last sample nothing else stops a lane).
            (code(Status::NumericalFailure), q, step + 1)
        } else {
            let s = rk4_stages(sp, k, q, &k1);
            let c = if !finite_state(&s) {
                code(Status::NumericalFailure)
            } else {
                RUNNING
            };
            let codes = [0, 1, 2].map(|j| status_code(p, s.at[j].0, s.at[j].1, &s.k[j]));
            let c = if codes[2] != RUNNING { codes[2] } else { c };
            let c = if codes[1] != RUNNING { codes[1] } else { c };
            (if codes[0] != RUNNING { codes[0] } else { c }, q, step + 1)
        };
        debug_assert_ne!(
            status, RUNNING,
            "lane {i} stopped at step {step} for no reason the scalar path finds"
        );
        next.status[i] = status;
        for (r, v) in stop
            .iter_mut()
            .zip([last[0], last[1], last[2], last[3], samples as f64])
        {
            r[i] = v;
        }
    }
}

/// Runs a block's lanes to the end, or until every lane has stopped.
#[inline(always)]
fn run_lanes<L: LaneLaw>(
    sp: &StepParams<L>,
    gains: &LaneGains,
    lanes: &mut Lanes,
    cancel: Option<&AtomicBool>,
) -> Result<()> {
    let Lanes {
        states: [s0, s1, s2],
        stop,
        end,
        scratch,
    } = lanes;
    for step in 0..=sp.steps {
        if step % CANCEL_POLL_STEPS == 0 && cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return Err(EvsError::Cancelled);
        }
        let (prev, cur, next) = match step % 3 {
            0 => (&*s2, &*s0, &mut *s1),
            1 => (&*s0, &*s1, &mut *s2),
            _ => (&*s1, &*s2, &mut *s0),
        };
        let last = step == sp.steps;
        let t = step as f64 * sp.dt;
        let (alive, stopped) = if last {
            step_lanes::<L, true>(sp, gains, cur, next, scratch, t)
        } else {
            step_lanes::<L, false>(sp, gains, cur, next, scratch, t)
        };
        if stopped {
            settle_stops(sp, gains, prev, cur, next, stop, step, last);
        }
        if !alive || last {
            *end = (step + 1) % 3;
            break;
        }
    }
    Ok(())
}

#[cfg(test)]
pub(crate) use kernels::available as available_isas;
/// The instruction sets and the run-time choice among them, for the real loop's lanes and the
/// stack engine too.
pub(crate) use kernels::{Isa, select as select_isa};

/// The kernel of one instruction set (see [`kernels`]) for the law `L`.
type KernelFn<L> = fn(&StepParams<L>, &LaneGains, &mut Lanes, Option<&AtomicBool>) -> Result<()>;

/// One copy of the kernel per instruction set and per law, each compiled with its target
/// features and chosen at run time, so one wheel runs on any x86-64 and uses AVX2 or AVX-512
/// where the CPU has them.
mod kernels {
    use super::*;

    pub fn portable<L: LaneLaw>(
        sp: &StepParams<L>,
        gains: &LaneGains,
        lanes: &mut Lanes,
        cancel: Option<&AtomicBool>,
    ) -> Result<()> {
        run_lanes(sp, gains, lanes, cancel)
    }

    pub fn portable_scalar<L: LaneLaw>(
        sp: &StepParams<L>,
        k: [f64; 4],
        q: [f64; 4],
        on_sample: &mut dyn FnMut(&Sample),
        cancel: Option<&AtomicBool>,
    ) -> Result<ScalarEnd> {
        scalar_loop(sp, k, q, on_sample, cancel)
    }

    macro_rules! featured_scalar {
        ($unchecked:ident, $safe:ident, $features:literal) => {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = $features)]
            #[inline(never)]
            unsafe fn $unchecked<L: LaneLaw>(
                sp: &StepParams<L>,
                k: [f64; 4],
                q: [f64; 4],
                on_sample: &mut dyn FnMut(&Sample),
                cancel: Option<&AtomicBool>,
            ) -> Result<ScalarEnd> {
                scalar_loop(sp, k, q, on_sample, cancel)
            }
            #[cfg(target_arch = "x86_64")]
            pub fn $safe<L: LaneLaw>(
                sp: &StepParams<L>,
                k: [f64; 4],
                q: [f64; 4],
                on_sample: &mut dyn FnMut(&Sample),
                cancel: Option<&AtomicBool>,
            ) -> Result<ScalarEnd> {
                // SAFETY: `select` hands this function out only when the CPU has the features.
                unsafe { $unchecked(sp, k, q, on_sample, cancel) }
            }
        };
    }
    featured_scalar!(avx2_scalar_unchecked, avx2_scalar, "avx2,fma");

    /// The scalar loop of `isa` for the law `L` (AVX-512 brings a single lane nothing).
    pub fn scalar_kernel<L: LaneLaw>(isa: Isa) -> ScalarFn<L> {
        debug_assert!(isa.detected(), "{isa:?} is not on this CPU");
        match isa {
            Isa::Portable => portable_scalar::<L>,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 | Isa::Avx512 => avx2_scalar::<L>,
        }
    }

    macro_rules! featured {
        ($unchecked:ident, $safe:ident, $features:literal) => {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = $features)]
            #[inline(never)]
            unsafe fn $unchecked<L: LaneLaw>(
                sp: &StepParams<L>,
                gains: &LaneGains,
                lanes: &mut Lanes,
                cancel: Option<&AtomicBool>,
            ) -> Result<()> {
                run_lanes(sp, gains, lanes, cancel)
            }
            #[cfg(target_arch = "x86_64")]
            pub fn $safe<L: LaneLaw>(
                sp: &StepParams<L>,
                gains: &LaneGains,
                lanes: &mut Lanes,
                cancel: Option<&AtomicBool>,
            ) -> Result<()> {
                // SAFETY: `select` hands this function out only when the CPU has the features.
                unsafe { $unchecked(sp, gains, lanes, cancel) }
            }
        };
    }
    featured!(avx2_unchecked, avx2, "avx2,fma");
    featured!(
        avx512_unchecked,
        avx512,
        "avx512f,avx512dq,avx512vl,avx2,fma"
    );

    /// The instruction sets a kernel is compiled for.
    #[derive(Clone, Copy, PartialEq, Eq, Debug)]
    pub enum Isa {
        Portable,
        #[cfg(target_arch = "x86_64")]
        Avx2,
        #[cfg(target_arch = "x86_64")]
        Avx512,
    }

    impl Isa {
        /// Whether this CPU has the features the kernels of `self` are compiled with.
        pub fn detected(self) -> bool {
            match self {
                Isa::Portable => true,
                #[cfg(target_arch = "x86_64")]
                Isa::Avx2 => is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
                #[cfg(target_arch = "x86_64")]
                Isa::Avx512 => {
                    Isa::Avx2.detected()
                        && is_x86_feature_detected!("avx512f")
                        && is_x86_feature_detected!("avx512dq")
                        && is_x86_feature_detected!("avx512vl")
                }
            }
        }
    }

    /// The instruction sets this CPU runs, for the tests of bit identity across them.
    #[cfg(test)]
    pub fn available() -> Vec<Isa> {
        #[allow(unused_mut)]
        let mut v = vec![Isa::Portable];
        #[cfg(target_arch = "x86_64")]
        v.extend(
            [Isa::Avx2, Isa::Avx512]
                .into_iter()
                .filter(|i| i.detected()),
        );
        v
    }

    /// The kernel of `isa` for the law `L`.
    pub fn kernel<L: LaneLaw>(isa: Isa) -> KernelFn<L> {
        debug_assert!(isa.detected(), "{isa:?} is not on this CPU");
        match isa {
            Isa::Portable => portable::<L>,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => avx2::<L>,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => avx512::<L>,
        }
    }

    /// The best instruction set this CPU runs, detected once. `EVS_SIMD=portable` (or `avx2`)
    /// in the environment caps the choice, for benchmarks and for checking results across
    /// machines.
    pub fn select() -> (Isa, &'static str) {
        static CHOICE: std::sync::OnceLock<(Isa, &'static str)> = std::sync::OnceLock::new();
        *CHOICE.get_or_init(|| {
            let cap = std::env::var("EVS_SIMD").unwrap_or_default();
            #[cfg(target_arch = "x86_64")]
            {
                if Isa::Avx512.detected() && cap != "avx2" && cap != "portable" {
                    return (Isa::Avx512, "x86_64+avx512");
                }
                if Isa::Avx2.detected() && cap != "portable" {
                    return (Isa::Avx2, "x86_64+avx2");
                }
            }
            let _ = cap;
            (
                Isa::Portable,
                if cfg!(target_arch = "x86_64") {
                    "x86_64 (baseline)"
                } else {
                    std::env::consts::ARCH
                },
            )
        })
    }
}

/// Runs one block to the end (or until every lane has stopped) and writes its outcomes, with
/// the kernel of the scenario's law on `isa`.
///
/// `diagonal`: every gain of the batch is diagonal, so the proportional law may skip the
/// off-diagonal terms (a property of the batch, not of the block, so that the lanes a
/// trajectory shares a block with never change its bits).
fn run_block_on(
    isa: kernels::Isa,
    sc: &Scenario,
    b: Block,
    diagonal: bool,
    out: &mut [Outcome],
    cancel: Option<&AtomicBool>,
) -> Result<()> {
    match *sc.controller.law() {
        Law::Proportional if diagonal => run_block_with(
            kernels::kernel(isa),
            Proportional::<false>,
            sc,
            b,
            out,
            cancel,
        ),
        Law::Proportional => run_block_with(
            kernels::kernel(isa),
            Proportional::<true>,
            sc,
            b,
            out,
            cancel,
        ),
        Law::Barrier(law) if law.set().bounds_bearing() => run_block_with(
            kernels::kernel(isa),
            Barrier::<true>(law),
            sc,
            b,
            out,
            cancel,
        ),
        Law::Barrier(law) => run_block_with(
            kernels::kernel(isa),
            Barrier::<false>(law),
            sc,
            b,
            out,
            cancel,
        ),
    }
}

/// The step constants of `sc` under the lane law `law`.
fn step_params<L: LaneLaw>(law: L, sc: &Scenario) -> StepParams<L> {
    let desired = sc.controller.desired();
    StepParams {
        law,
        field: Params {
            lambda: sc.controller.focal_length(),
            inv_lambda: 1.0 / sc.controller.focal_length(),
            gamma_star: desired[0],
            g_star: desired[0] / sc.controller.focal_length(),
            delta_star: desired[1],
            range_floor: sc.min_range.max(RANGE_FLOOR),
        },
        dt: sc.dt,
        tolerance: sc.tolerance,
        steps: sc.steps,
    }
}

fn run_block_with<L: LaneLaw>(
    kernel: KernelFn<L>,
    law: L,
    sc: &Scenario,
    b: Block,
    out: &mut [Outcome],
    cancel: Option<&AtomicBool>,
) -> Result<()> {
    let sp = step_params(law, sc);
    let mut gains: LaneGains = [[0.0; LANES]; 4];
    for i in 0..LANES {
        let k = sp.law.lane_gain(&sp.field, [0, 1, 2, 3].map(|c| b.k[c][i]));
        for (lane, g) in gains.iter_mut().zip(k) {
            lane[i] = g;
        }
    }
    let mut lanes = Box::new(Lanes::new(&b));
    kernel(&sp, &gains, &mut lanes, cancel)?;
    let st = &lanes.states[lanes.end];
    for (i, o) in out.iter_mut().enumerate() {
        let stopped = if st.status[i] == RUNNING {
            None
        } else {
            Status::from_code(st.status[i] as u8)
        };
        // The last recorded sample: where the lane stopped, or the end of the run.
        let (q, samples) = match stopped {
            Some(_) => (
                [0, 1, 2, 3].map(|c| lanes.stop[c][i]),
                lanes.stop[4][i] as usize,
            ),
            None => ([st.px[i], st.py[i], st.th[i], st.arc[i]], sc.steps + 1),
        };
        o.final_pose = pose_from_landmark(&Point2::new(q[0], q[1]), q[2], &sc.target);
        o.samples = samples;
        o.path_length = q[3];
        if o.samples == 0 {
            o.status = stopped.unwrap_or(Status::NumericalFailure);
            continue;
        }
        // Its features, evaluated again (the same operations as the kernel's, so the same bits).
        let s = field(
            &sp.field,
            &sp.law,
            [0, 1, 2, 3].map(|c| gains[c][i]),
            q[0],
            q[1],
        );
        o.final_features = Vector2::new(s.gamma, s.delta);
        o.final_error = Vector2::new(s.gamma - sp.field.gamma_star, s.delta - sp.field.delta_star);
        o.peak_input = Vector2::new(st.peak_u1[i], st.peak_u2[i]);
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

/// Runs `$body` with `$law` bound to the lane law of `sc`'s controller: the proportional law
/// with a diagonal gain (no off-diagonal terms) or any, the barrier law with or without a
/// bearing bound. A batch of the scenario's gain picks the same (see `simulate_batch`).
macro_rules! with_law {
    ($sc:expr, |$law:ident| $body:expr) => {{
        let m = $sc.controller.gain().matrix();
        match *$sc.controller.law() {
            Law::Proportional if m[(0, 1)] == 0.0 && m[(1, 0)] == 0.0 => {
                let $law = Proportional::<false>;
                $body
            }
            Law::Proportional => {
                let $law = Proportional::<true>;
                $body
            }
            Law::Barrier(b) if b.set().bounds_bearing() => {
                let $law = Barrier::<true>(b);
                $body
            }
            Law::Barrier(b) => {
                let $law = Barrier::<false>(b);
                $body
            }
        }
    }};
}

/// What [`simulate_scalar`] hands its caller at each recorded sample: the step, the loop
/// state `[px, py, θ, arc]`, the features `[γ, δ]` and the control `u`.
pub(crate) struct Sample {
    pub step: usize,
    pub q: [f64; 4],
    pub s: [f64; 2],
    pub u: [f64; 2],
}

/// One closed loop of `sc` in the kernel's arithmetic, one trajectory at a time: the same
/// [`field`], [`status_code`], [`rk4_stages`], stopping rules and metrics as a lane of the
/// batch kernel, so that [`crate::simulate`], which runs this, and a batch row of the same
/// start and gain agree to the bit (`tests::simulate_is_a_batch_row_to_the_bit`). Calls
/// `on_sample` at every recorded sample. A gain with zero off-diagonal terms uses the
/// diagonal kernel's arithmetic, as a batch given the scenario's gain does.
///
/// Compiled for AVX2 + FMA where the CPU has them (the fused multiply-adds are then single
/// instructions rather than calls to the C library's `fma`): the same bits either way.
///
/// `Err(Cancelled)` within [`CANCEL_POLL_STEPS`] steps of `cancel` being set; the flag is
/// only read, so the arithmetic (and the outcome) is the same with or without one.
pub(crate) fn simulate_scalar(
    sc: &Scenario,
    on_sample: &mut dyn FnMut(&Sample),
    cancel: Option<&AtomicBool>,
) -> Result<Outcome> {
    simulate_scalar_on(kernels::select().0, sc, on_sample, cancel)
}

/// [`simulate_scalar`] on the loop of `isa`.
fn simulate_scalar_on(
    isa: kernels::Isa,
    sc: &Scenario,
    on_sample: &mut dyn FnMut(&Sample),
    cancel: Option<&AtomicBool>,
) -> Result<Outcome> {
    with_law!(sc, |law| scalar_with(
        isa,
        law,
        sc,
        flat_gain(sc),
        on_sample,
        cancel
    ))
}

/// The status [`simulate_scalar`] stops with at the start `pose`, if it stops there
/// (`None`: the first sample is recorded): what [`Scenario::check_start`] refuses.
pub(crate) fn start_status(sc: &Scenario, pose: &Vector3<f64>) -> Option<Status> {
    let p = landmark_map_xyt(pose, &sc.target);
    let code = with_law!(sc, |law| {
        let sp = step_params(law, sc);
        let k1 = field(
            &sp.field,
            &sp.law,
            sp.law.lane_gain(&sp.field, flat_gain(sc)),
            p.x,
            p.y,
        );
        status_code(&sp.field, p.x, p.y, &k1)
    });
    (code != RUNNING).then(|| Status::from_code(code as u8).unwrap_or(Status::NumericalFailure))
}

fn flat_gain(sc: &Scenario) -> [f64; 4] {
    let m = sc.controller.gain().matrix();
    [m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]]
}

fn scalar_with<L: LaneLaw>(
    isa: kernels::Isa,
    law: L,
    sc: &Scenario,
    k: [f64; 4],
    on_sample: &mut dyn FnMut(&Sample),
    cancel: Option<&AtomicBool>,
) -> Result<Outcome> {
    let sp = step_params(law, sc);
    let k = sp.law.lane_gain(&sp.field, k);
    let q = sc.initial_state();
    let (m, q, samples, stopped) =
        kernels::scalar_kernel(isa)(&sp, k, [q[0], q[1], q[2], q[3]], on_sample, cancel)?;
    let mut o = placeholder(sc);
    o.samples = samples;
    if samples == 0 {
        o.status = stopped.unwrap_or(Status::NumericalFailure);
        return Ok(o);
    }
    // As `run_block_with` assembles a lane's outcome.
    o.final_pose = pose_from_landmark(&Point2::new(q[0], q[1]), q[2], &sc.target);
    o.path_length = q[3];
    let s = field(&sp.field, &sp.law, k, q[0], q[1]);
    o.final_features = Vector2::new(s.gamma, s.delta);
    o.final_error = Vector2::new(s.gamma - sp.field.gamma_star, s.delta - sp.field.delta_star);
    o.peak_input = Vector2::new(m.peak_u1, m.peak_u2);
    o.min_range = m.min_range;
    o.max_abs_bearing = m.max_abs_gamma;
    (o.status, o.convergence_time) = match stopped {
        Some(s) => (s, f64::NAN),
        None if !m.inside_since.is_nan() => (Status::Converged, m.inside_since),
        None => (Status::NotConverged, f64::NAN),
    };
    Ok(o)
}

/// The running metrics of one trajectory, as a lane of [`LaneState`] carries them.
#[derive(Clone, Copy)]
struct Metrics {
    peak_u1: f64,
    peak_u2: f64,
    min_range: f64,
    max_abs_gamma: f64,
    inside_since: f64,
}

/// The kernel of [`simulate_scalar`]: the metrics, the last recorded sample's state, the
/// number of samples and the stop reason.
type ScalarEnd = (Metrics, [f64; 4], usize, Option<Status>);

type ScalarFn<L> = fn(
    &StepParams<L>,
    [f64; 4],
    [f64; 4],
    &mut dyn FnMut(&Sample),
    Option<&AtomicBool>,
) -> Result<ScalarEnd>;

/// One trajectory to the end or its first stop, with the expressions of `step_lanes`
/// (metrics, stage 1) and `settle_stops` (the reason of a stop, its precedence).
#[inline(always)]
fn scalar_loop<L: LaneLaw>(
    sp: &StepParams<L>,
    k: [f64; 4],
    mut q: [f64; 4],
    on_sample: &mut dyn FnMut(&Sample),
    cancel: Option<&AtomicBool>,
) -> Result<ScalarEnd> {
    let p = &sp.field;
    let tol2 = sp.tolerance * sp.tolerance;
    let max = |a: f64, b: f64| if a > b { a } else { b };
    let min = |a: f64, b: f64| if a < b { a } else { b };
    let mut m = Metrics {
        peak_u1: 0.0,
        peak_u2: 0.0,
        min_range: f64::INFINITY,
        max_abs_gamma: 0.0,
        inside_since: f64::NAN,
    };
    let mut last = q;
    for step in 0..=sp.steps {
        if step % CANCEL_POLL_STEPS == 0 && cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return Err(EvsError::Cancelled);
        }
        let k1 = field(p, &sp.law, k, q[0], q[1]);
        let c1 = status_code(p, q[0], q[1], &k1);
        if c1 != RUNNING {
            return Ok((m, last, step, Status::from_code(c1 as u8)));
        }
        let t = step as f64 * sp.dt;
        let (e0, e1) = (p.gamma_star - k1.gamma, p.delta_star - k1.delta);
        let inside = e0.mul_add(e0, e1 * e1) < tol2;
        m.inside_since = if inside {
            min(m.inside_since, t)
        } else {
            f64::NAN
        };
        m.peak_u1 = max(k1.w1.abs(), m.peak_u1);
        m.peak_u2 = max(k1.w2.abs(), m.peak_u2);
        m.max_abs_gamma = max(k1.gamma.abs(), m.max_abs_gamma);
        m.min_range = min(k1.delta, m.min_range);
        last = q;
        on_sample(&Sample {
            step,
            q,
            s: [k1.gamma, k1.delta],
            u: [-k1.w1, -k1.w2],
        });
        if out_of_range(&k1) {
            return Ok((m, q, step + 1, Some(Status::NumericalFailure)));
        }
        if step == sp.steps {
            break;
        }
        let s = rk4_stages(sp, k, q, &k1);
        for j in 0..3 {
            let c = status_code(p, s.at[j].0, s.at[j].1, &s.k[j]);
            if c != RUNNING {
                return Ok((m, q, step + 1, Status::from_code(c as u8)));
            }
        }
        if !finite_state(&s) {
            return Ok((m, q, step + 1, Some(Status::NumericalFailure)));
        }
        q = s.next;
    }
    Ok((m, last, sp.steps + 1, None))
}

/// The instruction set the batch kernel dispatches to on this machine.
pub fn simd_target() -> &'static str {
    kernels::select().1
}

/// Runs `f` with a cancel flag that another thread sets 50 ms later: the tests that a run of
/// 10⁹ steps, which would take minutes, stops with [`EvsError::Cancelled`] once it is set.
#[cfg(test)]
pub(crate) fn cancel_mid_run<T>(f: impl FnOnce(&AtomicBool) -> T) -> T {
    let flag = AtomicBool::new(false);
    std::thread::scope(|s| {
        s.spawn(|| {
            std::thread::sleep(std::time::Duration::from_millis(50));
            flag.store(true, Ordering::Relaxed);
        });
        f(&flag)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::Controller;
    use crate::simulation::simulate;
    use crate::testing::uniform;
    use nalgebra::Point2;

    fn scenario(duration: f64) -> Scenario {
        let c = Controller::new(
            1.0,
            Gain::diagonal(1.0, 1.0).unwrap(),
            Vector2::new(0.0, 2.0),
        )
        .unwrap();
        Scenario::new(
            Point2::new(6.0, 3.0),
            Vector3::zeros(),
            c,
            0.01,
            duration,
            1e-3,
            0.1,
        )
        .unwrap()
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
        let c = Controller::new(
            1.0,
            Gain::new(Matrix2::new(k[0], k[1], k[2], k[3])).unwrap(),
            Vector2::new(0.0, 2.0),
        )
        .unwrap();
        Scenario::new(
            sc.target,
            Vector3::new(pose[0], pose[1], pose[2]),
            c,
            sc.dt,
            sc.duration(),
            sc.tolerance,
            sc.min_range,
        )
        .ok()
        .map(|s| simulate(&s).outcome)
    }

    fn close(a: f64, b: f64) -> bool {
        (a.is_nan() && b.is_nan()) || (a - b).abs() <= 1e-9 * (1.0 + b.abs())
    }

    /// A batch outcome `o` against `simulate`'s `r`: the same status and samples, every
    /// number within [`close`].
    fn assert_outcomes_close(o: &Outcome, r: &Outcome, what: &str) {
        assert_eq!(o.status, r.status, "{what}");
        assert_eq!(o.samples, r.samples, "{what}");
        for (a, b) in o.final_pose.iter().zip(r.final_pose.iter()) {
            assert!(
                close(*a, *b),
                "{what} pose {} vs {}",
                o.final_pose,
                r.final_pose
            );
        }
        for (a, b) in [
            (o.final_features[0], r.final_features[0]),
            (o.final_features[1], r.final_features[1]),
            (o.path_length, r.path_length),
            (o.min_range, r.min_range),
            (o.max_abs_bearing, r.max_abs_bearing),
            (o.peak_input[0], r.peak_input[0]),
            (o.peak_input[1], r.peak_input[1]),
            (o.convergence_time, r.convergence_time),
        ] {
            assert!(close(a, b), "{what}: {a} vs {b}\n{o:?}\n{r:?}");
        }
    }

    #[test]
    fn agrees_with_simulate_to_round_off() {
        let sc = scenario(8.0);
        let (poses, gains) = inputs(203);
        let out = simulate_batch(
            &sc,
            &poses,
            BatchGains::Full(&gains),
            &BatchOptions::default(),
        )
        .unwrap();
        let mut seen = std::collections::HashSet::new();
        for (i, o) in out.iter().enumerate() {
            seen.insert(o.status);
            let Some(r) = reference(&sc, &poses[3 * i..3 * i + 3], &gains[4 * i..4 * i + 4]) else {
                assert_eq!(o.samples, 0, "row {i}: invalid start must not be simulated");
                assert!(matches!(o.status, Status::TargetLost | Status::Collision));
                continue;
            };
            assert_outcomes_close(o, &r, &format!("row {i}"));
        }
        for s in [
            Status::Converged,
            Status::NotConverged,
            Status::TargetLost,
            Status::Collision,
        ] {
            assert!(seen.contains(&s), "no trajectory ended {s:?}: {seen:?}");
        }
    }

    /// The field constants of the awkward-coordinate tests: λ ≠ 1, the goal off the axis.
    fn awkward_params() -> Params {
        Params {
            lambda: 0.7,
            inv_lambda: 1.0 / 0.7,
            gamma_star: 0.1,
            g_star: 0.1 / 0.7,
            delta_star: 2.0,
            range_floor: 0.1,
        }
    }

    /// Gains from vanishing to overflowing, one of them rotating.
    const AWKWARD_GAINS: [[f64; 4]; 4] = [
        [1.0, 0.0, 0.0, 1.0],
        [2.0, 3.0, -3.0, 0.5],
        [1e300, 0.0, 0.0, 1e300],
        [1e-300, 0.0, 0.0, 1e-300],
    ];

    /// Each coordinate and its negation.
    fn signed(coords: &[f64]) -> Vec<f64> {
        coords.iter().flat_map(|&c| [c, -c]).collect()
    }

    /// The barrier law of `barrier_scenario` with a 1.2 rad field of view.
    fn fov_barrier() -> BarrierLaw {
        match *barrier_scenario(1.0, Some(1.2)).controller.law() {
            Law::Barrier(b) => b,
            _ => unreachable!(),
        }
    }

    #[test]
    fn domain_masks_are_the_status_codes() {
        // The kernel's masks against `status_code` (the precedence of `Scenario::observe`) on
        // every combination of awkward coordinates and gains, under both laws' fields.
        let (p, barrier) = (awkward_params(), fov_barrier());
        let coords = signed(&[
            0.0,
            1e-320,
            1e-200,
            0.05,
            0.1,
            1.0,
            3.0,
            1e154,
            1e200,
            1.7e308,
            f64::INFINITY,
            f64::NAN,
        ]);
        let mut defined = 0;
        for &x in &coords {
            for &y in &coords {
                for k in AWKWARD_GAINS {
                    for e in [
                        field(&p, &Proportional::<true>, k, x, y),
                        field(&p, &Proportional::<false>, k, x, y),
                        field(&p, &Barrier::<true>(barrier), k, x, y),
                        field(&p, &Barrier::<false>(barrier), k, x, y),
                    ] {
                        let mask = in_domain(&p, x, &e) & finite_control(&e);
                        assert_eq!(
                            mask,
                            status_code(&p, x, y, &e) == RUNNING,
                            "x {x:e} y {y:e} k {k:?}"
                        );
                        defined += mask as usize;
                    }
                }
            }
        }
        assert!(defined > 100, "{defined}");
    }

    #[test]
    fn bit_identical_across_threads_and_chunking() {
        let sc = scenario(3.0);
        let (poses, gains) = inputs(77);
        let all = simulate_batch(
            &sc,
            &poses,
            BatchGains::Full(&gains),
            &BatchOptions {
                threads: Some(1),
                ..Default::default()
            },
        )
        .unwrap();
        let two = simulate_batch(
            &sc,
            &poses,
            BatchGains::Full(&gains),
            &BatchOptions {
                threads: Some(2),
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(format!("{all:?}"), format!("{two:?}"));
        // Shifting the rows by 3 changes every trajectory's lane; the outcomes must not move.
        let tail = simulate_batch(
            &sc,
            &poses[9..],
            BatchGains::Full(&gains[12..]),
            &BatchOptions::default(),
        )
        .unwrap();
        assert_eq!(format!("{:?}", &all[3..]), format!("{tail:?}"));
    }

    #[test]
    fn every_instruction_set_computes_the_same_bits() {
        use kernels::Isa;
        // The proportional law, and the barrier law with and without a bearing bound.
        let base = scenario(3.0);
        let fov = barrier_scenario(3.0, Some(1.2));
        let free = barrier_scenario(3.0, None);
        // The proportional law's kernels for full and for diagonal gains.
        for (sc, diagonal) in [(base, false), (base, true), (fov, false), (free, false)] {
            let (poses, gains) = inputs(LANES);
            let rows: Vec<[f64; 4]> = gains
                .chunks(4)
                .map(|g| {
                    if diagonal {
                        [g[0], 0.0, 0.0, g[3]]
                    } else {
                        [g[0], g[1], g[2], g[3]]
                    }
                })
                .collect();
            let run = |isa: Isa| {
                let mut out = vec![placeholder(&sc); LANES];
                run_block_on(
                    isa,
                    &sc,
                    Block::load(&sc, &poses, &rows),
                    diagonal,
                    &mut out,
                    None,
                )
                .unwrap();
                format!("{out:?}")
            };
            let portable = run(Isa::Portable);
            for isa in available_isas() {
                assert_eq!(run(isa), portable, "{isa:?}");
            }
            assert_eq!(run(kernels::select().0), portable);
        }
    }

    /// The paper's scenario under the barrier law: `fov` (rad) or no bearing bound, a 0.1 m
    /// minimum range (the scenario's), starts and gains as `inputs`.
    fn barrier_scenario(duration: f64, fov: Option<f64>) -> Scenario {
        use crate::safe::SafeSet;
        let sc = scenario(duration);
        let c = sc
            .controller
            .with_barrier(SafeSet::from_fov(fov, 1.0, sc.min_range).unwrap())
            .unwrap();
        Scenario {
            controller: c,
            ..sc
        }
    }

    #[test]
    fn barrier_law_agrees_with_simulate_to_round_off() {
        // Some starts lie outside the safe set (refused by `Scenario::new`, skipped by the batch
        // with no samples), the others must match `simulate` row for row.
        for fov in [Some(1.6), None] {
            let sc = barrier_scenario(8.0, fov);
            let (poses, gains) = inputs(203);
            let out = simulate_batch(
                &sc,
                &poses,
                BatchGains::Full(&gains),
                &BatchOptions::default(),
            )
            .unwrap();
            let mut compared = 0;
            for (i, o) in out.iter().enumerate() {
                let k = &gains[4 * i..4 * i + 4];
                let c = sc
                    .controller
                    .with_gain(Gain::new(Matrix2::new(k[0], k[1], k[2], k[3])).unwrap());
                let pose = Vector3::new(poses[3 * i], poses[3 * i + 1], poses[3 * i + 2]);
                let Ok(row) = Scenario::new(
                    sc.target,
                    pose,
                    c,
                    sc.dt,
                    sc.duration(),
                    sc.tolerance,
                    sc.min_range,
                ) else {
                    assert_eq!(
                        o.samples, 0,
                        "{fov:?} row {i}: a refused start must not be simulated"
                    );
                    assert!(matches!(o.status, Status::TargetLost | Status::Collision));
                    assert_eq!(o.final_pose, pose);
                    continue;
                };
                let r = simulate(&row).outcome;
                compared += 1;
                assert_outcomes_close(o, &r, &format!("{fov:?} row {i}"));
            }
            assert!(compared > 50, "{compared}");
        }
    }

    #[test]
    fn an_undefined_first_stage_makes_the_new_state_non_finite() {
        // `step_lanes` checks stage 1's control for finiteness only through the new state: on
        // every awkward coordinate where the law is in its domain but the control is not
        // finite, one RK4 step from there must give a non-finite state, under every law.
        let (p, barrier) = (awkward_params(), fov_barrier());
        let coords = signed(&[
            1e-320, 1e-300, 1e-200, 1e-160, 0.05, 0.1, 1.0, 3.0, 1e150, 1e154, 1e200, 1e300,
            1.7e308,
        ]);
        fn check<L: LaneLaw>(p: &Params, law: L, k: [f64; 4], x: f64, y: f64) -> bool {
            let k = law.lane_gain(p, k);
            let k1 = field(p, &law, k, x, y);
            let undefined = in_domain(p, x, &k1) && !finite_control(&k1);
            for dt in [1e-3, 0.01, 1.0] {
                let sp = StepParams {
                    field: *p,
                    law,
                    dt,
                    tolerance: 1e-3,
                    steps: 1,
                };
                let s = rk4_stages(&sp, k, [x, y, 0.3, 1.0], &k1);
                assert!(
                    !undefined || !finite_state(&s),
                    "x {x:e} y {y:e} k {k:?} dt {dt}"
                );
            }
            undefined
        }
        let mut cases = 0;
        for &x in &coords {
            for &y in &coords {
                for k in AWKWARD_GAINS {
                    cases += check(&p, Proportional::<true>, k, x, y) as usize;
                    cases +=
                        check(&p, Proportional::<false>, [k[0], 0.0, 0.0, k[3]], x, y) as usize;
                    cases += check(&p, Barrier::<true>(barrier), k, x, y) as usize;
                    cases += check(&p, Barrier::<false>(barrier), k, x, y) as usize;
                }
            }
        }
        assert!(cases > 20, "{cases}");
    }

    #[test]
    fn a_stop_at_a_stage_point_on_the_domain_edge_is_named() {
        // Step 0's stage-4 range here is 1.5 m, the minimum, exactly by the kernel's fused
        // arithmetic (a collision) and 1.5 m + 1 ulp by unfused arithmetic (which converges).
        // `settle_stops` must redo the step with the kernel's arithmetic and name the
        // collision; before it shared the kernel's `stage_point` / `rk4_sum` it found no
        // reason for the stop and the lane froze at its start (found in review). `simulate`
        // runs the kernel's arithmetic and agrees.
        let c = Controller::new(
            1.0,
            Gain::diagonal(1.0, 17.1).unwrap(),
            Vector2::new(0.0, 2.0),
        )
        .unwrap();
        let pose = [-3.004010520022227, 0.0, 0.0];
        let sc = Scenario::new(
            Point2::new(0.0, 0.0),
            Vector3::from(pose),
            c,
            0.1,
            1.0,
            1e-3,
            1.5,
        )
        .unwrap();
        assert_eq!(simulate(&sc).outcome.status, Status::Collision);
        for gains in [
            BatchGains::Diagonal(&[1.0, 17.1]),
            BatchGains::Full(&[1.0, 0.0, 0.0, 17.1]),
        ] {
            let o = simulate_batch(&sc, &pose, gains, &BatchOptions::default()).unwrap()[0];
            assert_eq!((o.status, o.samples), (Status::Collision, 1), "{o:?}");
        }
    }

    /// Runs rows `[x, y, θ]` with gains `[K₁₁, K₁₂, K₂₁, K₂₂]` of `sc` through the batch (the
    /// diagonal rows as `BatchGains::Diagonal`, the others as `Full`) and through `simulate`
    /// on every instruction set, and asserts that each row is `simulate` of its start to the
    /// bit (`Debug` strings, NaN-safe), or, where `Scenario::new` refuses the start, a row
    /// with no samples. Returns how often each status occurred.
    fn assert_rows_are_simulate(
        sc: &Scenario,
        poses: &[f64],
        gains: &[[f64; 4]],
    ) -> std::collections::HashMap<Status, usize> {
        let diag: Vec<usize> = (0..gains.len())
            .filter(|&i| gains[i][1] == 0.0 && gains[i][2] == 0.0)
            .collect();
        let full: Vec<usize> = (0..gains.len()).filter(|i| !diag.contains(i)).collect();
        let mut seen = std::collections::HashMap::new();
        for isa in available_isas() {
            let mut rows = vec![None; gains.len()];
            for (idx, diagonal) in [(&diag, true), (&full, false)] {
                if idx.is_empty() {
                    continue;
                }
                let p: Vec<f64> = idx
                    .iter()
                    .flat_map(|&i| poses[3 * i..3 * i + 3].to_vec())
                    .collect();
                let g: Vec<f64> = idx
                    .iter()
                    .flat_map(|&i| {
                        let k = gains[i];
                        if diagonal {
                            vec![k[0], k[3]]
                        } else {
                            k.to_vec()
                        }
                    })
                    .collect();
                let g = if diagonal {
                    BatchGains::Diagonal(&g)
                } else {
                    BatchGains::Full(&g)
                };
                let out = simulate_batch_on(isa, sc, &p, g, &BatchOptions::default()).unwrap();
                for (&i, o) in idx.iter().zip(out) {
                    rows[i] = Some(o);
                }
            }
            for (i, o) in rows.into_iter().map(Option::unwrap).enumerate() {
                let k = gains[i];
                let c = sc
                    .controller
                    .with_gain(Gain::new(Matrix2::new(k[0], k[1], k[2], k[3])).unwrap());
                let pose = Vector3::new(poses[3 * i], poses[3 * i + 1], poses[3 * i + 2]);
                let what = format!("{isa:?} row {i} pose {pose:?} k {k:?} dt {}", sc.dt);
                match Scenario::new(
                    sc.target,
                    pose,
                    c,
                    sc.dt,
                    sc.duration(),
                    sc.tolerance,
                    sc.min_range,
                ) {
                    Ok(row) => {
                        let r = simulate_scalar_on(isa, &row, &mut |_| {}, None).unwrap();
                        assert_eq!(format!("{o:?}"), format!("{r:?}"), "{what}");
                        if isa == kernels::select().0 {
                            let r = simulate(&row).outcome;
                            assert_eq!(format!("{o:?}"), format!("{r:?}"), "{what}");
                        }
                    }
                    Err(e) => {
                        assert!(matches!(e, EvsError::OutOfDomain(_)), "{what}: {e}");
                        assert_eq!(
                            o.samples, 0,
                            "{what}: a refused start must not be simulated"
                        );
                        assert_eq!(o.final_pose, pose, "{what}");
                    }
                }
                *seen.entry(o.status).or_insert(0) += 1;
            }
        }
        seen
    }

    #[test]
    fn simulate_is_a_batch_row_to_the_bit() {
        // `simulate` runs the kernel's arithmetic in one lane: every status and every number
        // of a row equals it, under each law and on every instruction set.
        let (poses, gains) = inputs(203);
        let gains: Vec<[f64; 4]> = gains.chunks(4).map(|g| [g[0], g[1], g[2], g[3]]).collect();
        for sc in [
            scenario(8.0),
            barrier_scenario(8.0, Some(1.6)),
            barrier_scenario(8.0, None),
        ] {
            let seen = assert_rows_are_simulate(&sc, &poses, &gains);
            assert!(seen.len() >= 3, "{seen:?}");
        }
    }

    /// The example of a start with the target almost on the image plane (body x = 2⁻²³ m,
    /// y = 9 m): a bearing γ = 7.5·10⁷ asks for |u₁| = 2.8·10¹⁵ m/s.
    fn image_plane_scenario(pose_x: f64) -> Scenario {
        let c = Controller::new(
            1.0,
            Gain::new(Matrix2::new(1.0, 0.5, 0.5, 1.0)).unwrap(),
            Vector2::new(0.0, 1.0),
        )
        .unwrap();
        Scenario::new(
            Point2::new(0.0, 9.0),
            Vector3::new(pose_x, 0.0, 0.0),
            c,
            0.125,
            0.125,
            1e-3,
            0.0,
        )
        .unwrap()
    }

    #[test]
    fn a_target_on_the_image_plane_ends_as_simulate_says() {
        // Its rates are round-off (`ṗ₁ = −u₁ + y u₂` cancels to x/δ · v₁ from 10¹⁵): the
        // batch's fused arithmetic and `simulate`'s unfused one put the stage points on
        // either side of x = 0 (not_converged at (−2e6, 2.6e6) against target_lost). Both
        // now run the same arithmetic, and the first control, beyond `MAX_CONTROL`, ends
        // the run after its first sample.
        let sc = image_plane_scenario(-1.192092896e-07);
        let r = simulate(&sc).outcome;
        assert_eq!(
            (r.status, r.samples),
            (Status::NumericalFailure, 1),
            "{r:?}"
        );
        assert!(r.peak_input[0] > 1e15, "{r:?}");
        assert_eq!(r.final_pose, sc.initial_pose);
        let pose = [sc.initial_pose[0], 0.0, 0.0];
        for isa in available_isas() {
            let o = simulate_batch_on(
                isa,
                &sc,
                &pose,
                BatchGains::Scenario,
                &BatchOptions::default(),
            )
            .unwrap()[0];
            assert_eq!(format!("{o:?}"), format!("{r:?}"), "{isa:?}");
        }
    }

    #[test]
    fn a_control_beyond_the_bound_is_a_numerical_failure() {
        // The paper's start under a gain of 10¹⁰: |u₁| ≈ 5·10¹⁰ at the first sample, recorded,
        // then the run stops; 10⁸ (|u₁| ≈ 5·10⁸) stays below the bound and converges.
        for (k, status, samples) in [
            (1e10, Status::NumericalFailure, 1),
            (1e8, Status::Converged, 101),
        ] {
            let c = Controller::new(1.0, Gain::diagonal(k, k).unwrap(), Vector2::new(0.0, 2.0))
                .unwrap();
            let sc = Scenario::new(
                Point2::new(6.0, 3.0),
                Vector3::zeros(),
                c,
                1e-8,
                1e-6,
                1e-3,
                0.0,
            )
            .unwrap();
            let r = simulate(&sc).outcome;
            assert_eq!((r.status, r.samples), (status, samples), "{k:e}: {r:?}");
            assert_eq!(
                r.peak_input[0] > MAX_CONTROL,
                status == Status::NumericalFailure
            );
            let o = simulate_batch(
                &sc,
                &[0.0; 3],
                BatchGains::Scenario,
                &BatchOptions::default(),
            )
            .unwrap()[0];
            assert_eq!(format!("{o:?}"), format!("{r:?}"), "{k:e}");
        }
    }

    #[test]
    fn starts_with_the_target_almost_on_the_image_plane_agree_with_simulate() {
        // Seeded property: body x in [1e-9, 2e-8] (log-uniform), body y from 1e-10 to 20 m
        // either side, any heading; full and diagonal gains, three steps dt, two minimum
        // ranges, the proportional and the barrier law. Every row equals `simulate`.
        let mut r = uniform(17);
        let target = Point2::new(0.0, 9.0);
        let n = 300;
        let mut poses = Vec::new();
        for _ in 0..n {
            let x = 1e-9 * 20f64.powf(r());
            let y = (if r() < 0.5 { -1.0 } else { 1.0 }) * 1e-10 * 2e11f64.powf(r());
            let theta = std::f64::consts::TAU * (r() - 0.5);
            let pose = crate::landmark::pose_from_landmark(&Point2::new(x, y), theta, &target);
            poses.extend_from_slice(pose.as_slice());
        }
        let kinds: [[f64; 4]; 4] = [
            [1.0, 0.5, 0.5, 1.0],
            [1.0, 0.0, 0.0, 1.0],
            [2.0, 0.0, 0.0, 0.3],
            [0.5, 2.0, -2.0, 0.5],
        ];
        let gains: Vec<[f64; 4]> = (0..n).map(|i| kinds[i % kinds.len()]).collect();
        let mut total = std::collections::HashMap::new();
        for (dt, duration) in [(0.125, 0.125), (0.01, 0.3), (0.05, 2.0)] {
            for min_range in [0.0, 0.1] {
                let c = Controller::new(
                    1.0,
                    Gain::diagonal(1.0, 1.0).unwrap(),
                    Vector2::new(0.0, 1.0),
                )
                .unwrap();
                let c_barrier = c
                    .with_barrier(crate::safe::SafeSet::from_fov(None, 1.0, min_range).unwrap())
                    .unwrap();
                for c in [c, c_barrier] {
                    let sc = Scenario::new(
                        target,
                        Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2),
                        c,
                        dt,
                        duration,
                        1e-3,
                        min_range,
                    )
                    .unwrap();
                    for (s, k) in assert_rows_are_simulate(&sc, &poses, &gains) {
                        *total.entry(s).or_insert(0) += k;
                    }
                }
            }
        }
        for s in [
            Status::NumericalFailure,
            Status::TargetLost,
            Status::NotConverged,
        ] {
            assert!(total.contains_key(&s), "no row ended {s:?}: {total:?}");
        }
    }

    #[test]
    fn full_gain_rows_equal_diagonal_rows() {
        // Two kernels: the proportional law's for diagonal gains and for any gain.
        let sc = scenario(8.0);
        let (poses, gains) = inputs(203);
        let diag: Vec<f64> = gains.chunks(4).flat_map(|g| [g[0], g[3]]).collect();
        let full: Vec<f64> = gains
            .chunks(4)
            .flat_map(|g| [g[0], 0.0, 0.0, g[3]])
            .collect();
        let a = simulate_batch(
            &sc,
            &poses,
            BatchGains::Diagonal(&diag),
            &BatchOptions::default(),
        )
        .unwrap();
        let b = simulate_batch(
            &sc,
            &poses,
            BatchGains::Full(&full),
            &BatchOptions::default(),
        )
        .unwrap();
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
    }

    #[test]
    fn bad_input_names_the_row() {
        let sc = scenario(1.0);
        let opts = BatchOptions::default();
        let err = simulate_batch(
            &sc,
            &[0.0, 0.0, 0.0, 1.0, f64::NAN, 0.0],
            BatchGains::Scenario,
            &opts,
        )
        .unwrap_err();
        assert!(err.to_string().contains("row 1"), "{err}");
        let err = simulate_batch(
            &sc,
            &[0.0; 6],
            BatchGains::Diagonal(&[1.0, 1.0, 1.0, -1.0]),
            &opts,
        )
        .unwrap_err();
        assert!(err.to_string().contains("row 1"), "{err}");
        assert!(matches!(
            simulate_batch(&sc, &[], BatchGains::Scenario, &opts),
            Err(EvsError::Shape { .. })
        ));
        assert!(matches!(
            simulate_batch(&sc, &[0.0; 6], BatchGains::Diagonal(&[1.0; 2]), &opts),
            Err(EvsError::Shape { .. })
        ));
    }

    #[test]
    fn cancel_stops_a_trajectory_mid_run() {
        // 10⁹ steps (the most a scenario takes), under each law's kernel.
        for sc in [
            scenario(1e7),
            barrier_scenario(1e7, Some(1.6)),
            barrier_scenario(1e7, None),
        ] {
            assert_eq!(sc.steps, 1_000_000_000);
            let r = cancel_mid_run(|flag| {
                let opts = BatchOptions {
                    cancel: Some(flag),
                    ..Default::default()
                };
                // The scenario's start converges, and its lanes run on.
                simulate_batch(&sc, &[0.0; 6], BatchGains::Scenario, &opts)
            });
            assert!(matches!(r, Err(EvsError::Cancelled)), "{r:?}");
        }
    }

    #[test]
    fn cancel_stops_early() {
        let sc = scenario(20.0);
        let (poses, gains) = inputs(64);
        let flag = AtomicBool::new(true);
        let r = simulate_batch(
            &sc,
            &poses,
            BatchGains::Full(&gains),
            &BatchOptions {
                cancel: Some(&flag),
                ..Default::default()
            },
        );
        assert!(matches!(r, Err(EvsError::Cancelled)));
        let done = AtomicUsize::new(0);
        simulate_batch(
            &sc,
            &poses[..30],
            BatchGains::Full(&gains[..40]),
            &BatchOptions {
                completed: Some(&done),
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(done.load(Ordering::Relaxed), 10);
    }
}
