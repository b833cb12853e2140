//! The real loop of a stack in SIMD lanes: the plant (RK4 in the landmark chart under the
//! held control), the true landmarks, features and domain checks, and the outcome tracker in
//! `Pack<W>` lanes (the ideal engine's `simd::field`); at a controller sample each running
//! lane calls its own [`StackSampler`] (its noise streams, latency, model and law), the code
//! the scalar loop calls. A lane's arithmetic does not depend on `W`, the instruction set or
//! the other lanes, so `simulate_stack_real` (one lane) and the rows of a batch agree to the
//! bit.
//!
//! It holds what the ideal engine's `Plan` holds (no barrier, `k ≤ 12`, `m ≤ 6`, at most 12
//! landmarks) with static landmarks; moving landmarks run the scalar loop. Design and
//! measurements: `docs/dev/stack-real-lanes.md`.

// Lane loops index several arrays by the same row, as the equations do.
#![allow(clippy::needless_range_loop)]

use super::{Prepared, StackSampler};
use crate::batch::{BatchOptions, Isa};
use crate::error::{EvsError, Result};
use crate::simulation::{CANCEL_POLL_STEPS, MAX_CONTROL, Status, resolve_status};
use crate::stack::simd::field::{Eval, MAX_LANDMARKS, MAX_STATE, Plan, State};
use crate::stack::simd::kernel::rk4_end;
use crate::stack::simd::pack::{Mask, Pack};
use crate::stack::simd::{MAX_K, MAX_M, mark_lanes, mark_non_finite, stop_lanes};
use crate::stack::simulate::{StackOutcome, StackScenario};
use crate::stack::{StackController, simd};
use nalgebra::Vector3;
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};

/// One recorded sample of lane 0 (`simulate_stack_real`'s recorder).
pub(super) struct Sample<'a> {
    pub step: usize,
    pub t: f64,
    pub state: &'a [f64; MAX_STATE],
    pub s: &'a [f64],
    pub u: &'a [f64],
    pub condition: f64,
    pub measured: &'a [f64],
}

/// The plan of `sc` under `prep` where the lanes hold it (the ideal engine's bounds, no
/// barrier, static landmarks, the engine not switched off), else `None`.
pub(super) fn plan(sc: &StackScenario, prep: &Prepared) -> Option<Plan> {
    if !prep.motion.is_empty() || !simd::enabled() {
        return None;
    }
    Plan::new(sc)
}

/// The chart state of lane `lane` of `q` from a start pose (`Chart::initial_state`).
fn start_state<const W: usize>(sc: &StackScenario, pose: &[f64], q: &mut State<W>, lane: usize) {
    let chart = crate::stack::simulate::Chart { stack: &sc.stack };
    for (i, x) in chart.initial_state(pose).iter().enumerate() {
        q[i].0[lane] = *x;
    }
}

/// A pack to run: the start states `q0` from `poses`, lane `i < samplers.len()` with
/// controller `samplers[i]` (the spare lanes never run), `on_sample` called for lane 0's
/// samples if given.
struct PackArgs<'a, 'c, const W: usize> {
    plan: &'a Plan,
    q0: &'a State<W>,
    poses: [&'a [f64]; W],
    samplers: &'a mut [StackSampler<'c>],
    steps_per_sample: usize,
    on_sample: Option<&'a mut dyn FnMut(&Sample)>,
    cancel: Option<&'a AtomicBool>,
}

/// Runs the pack `a` to the end. Returns the outcomes, or `Cancelled`. The order of the checks
/// at a step is the scalar loop's: the truth, the features, the controller sample, the
/// tracker, the applied control's bound, the step.
#[inline(always)]
fn run_pack<const W: usize>(a: &mut PackArgs<'_, '_, W>) -> Result<[StackOutcome; W]> {
    let PackArgs {
        plan,
        q0,
        poses,
        steps_per_sample,
        cancel,
        ..
    } = *a;
    let samplers = &mut *a.samplers;
    let mut on_sample = a.on_sample.as_deref_mut();
    let (k, m, sd) = (plan.k, plan.m, plan.state_dim);
    let nl = plan.landmarks();
    let nan = Pack::splat(f64::NAN);
    let mut final_state = [[f64::NAN; MAX_STATE]; W];
    let mut final_s = [nan; MAX_K];
    let mut final_error = [nan; MAX_K];
    let mut min_range = Pack::splat(f64::INFINITY);
    let mut max_condition = Pack::splat(f64::NEG_INFINITY);
    let mut peak = [Pack::<W>::zero(); MAX_M];
    let mut samples = [0usize; W];
    // Start of the current stretch within the tolerance, NaN outside.
    let mut inside_since = nan;
    let mut q = *q0;
    let mut stopped: [Option<Status>; W] = [None; W];
    let mut alive = Mask::from_fn(|lane| lane < samplers.len());
    let mut e = Eval::<W>::new();
    let mut u = [Pack::<W>::zero(); MAX_M];
    let mut condition = nan;
    let mut points = Vec::with_capacity(MAX_LANDMARKS);
    let mut kr: [State<W>; 4] = [[Pack::zero(); MAX_STATE]; 4];
    let (dt, tol2) = (plan.dt, plan.tolerance * plan.tolerance);
    for step in 0..=plan.steps {
        if step % CANCEL_POLL_STEPS == 0 && cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return Err(EvsError::Cancelled);
        }
        // The truth at this sample.
        let mut fail = [None; W];
        plan.observe(&q, &mut e, &mut fail);
        mark_non_finite(&mut fail, &e.s[..k]);
        alive = stop_lanes(&mut stopped, alive, &fail);
        if !alive.any() {
            break;
        }
        if step % steps_per_sample == 0 {
            let mut fail = [None; W];
            for (lane, sampler) in samplers.iter_mut().enumerate() {
                if !alive.lane(lane) {
                    continue;
                }
                points.clear();
                points.extend(
                    e.points[..nl]
                        .iter()
                        .map(|p| Vector3::new(p[0].0[lane], p[1].0[lane], p[2].0[lane])),
                );
                match sampler.sample(&points) {
                    Err(s) => fail[lane] = Some(s),
                    Ok(()) => {
                        for (c, x) in sampler.u.iter().enumerate() {
                            u[c].0[lane] = *x;
                        }
                        condition.0[lane] = sampler.condition;
                    }
                }
            }
            alive = stop_lanes(&mut stopped, alive, &fail);
            if !alive.any() {
                break;
            }
        }
        // Record the sample in the running lanes.
        let t = step as f64 * dt;
        let mut err2 = Pack::zero();
        for r in 0..k {
            let d = e.s[r] - Pack::splat(plan.desired[r]);
            err2 = err2 + d * d;
            final_s[r] = Pack::select(alive, e.s[r], final_s[r]);
            final_error[r] = Pack::select(alive, d, final_error[r]);
        }
        min_range = Pack::select(alive, min_range.min(e.nearest), min_range);
        max_condition = Pack::select(alive, max_condition.max(condition), max_condition);
        let mut beyond = Mask::splat(false);
        for c in 0..m {
            let a = u[c].abs();
            peak[c] = Pack::select(alive, peak[c].max(a), peak[c]);
            beyond = beyond | a.gt(Pack::splat(MAX_CONTROL));
        }
        let inside = err2.lt(Pack::splat(tol2));
        let since = Pack::select(inside_since.is_nan(), Pack::splat(t), inside_since);
        inside_since = Pack::select(alive, Pack::select(inside, since, nan), inside_since);
        for lane in 0..W {
            if alive.lane(lane) {
                samples[lane] += 1;
                for (i, x) in final_state[lane].iter_mut().enumerate().take(sd) {
                    *x = q[i].0[lane];
                }
            }
        }
        if let Some(f) = on_sample.as_deref_mut()
            && alive.lane(0)
        {
            let s: [f64; MAX_K] = core::array::from_fn(|r| e.s[r].0[0]);
            let u0: [f64; MAX_M] = core::array::from_fn(|c| u[c].0[0]);
            f(&Sample {
                step,
                t,
                state: &final_state[0],
                s: &s[..k],
                u: &u0[..m],
                condition: condition.0[0],
                measured: samplers[0].measured.as_slice(),
            });
        }
        // On the applied control, after the limits.
        let mut over = [None; W];
        mark_lanes(&mut over, beyond, Status::NumericalFailure);
        alive = stop_lanes(&mut stopped, alive, &over);
        if !alive.any() || step == plan.steps {
            break;
        }
        // RK4 under the held control (`run`'s plant).
        let p0 = plan.p0(&q);
        plan.rate(&q, p0, &u, &mut kr[0]);
        let mut stage = q;
        for (i, h) in [(1, 0.5 * dt), (2, 0.5 * dt), (3, dt)] {
            let h = Pack::splat(h);
            for x in 0..sd {
                stage[x] = q[x] + kr[i - 1][x] * h;
            }
            let p0 = plan.p0(&stage);
            plan.rate(&stage, p0, &u, &mut kr[i]);
        }
        alive = rk4_end(&mut q, &kr, sd, dt, alive, &mut stopped);
        if !alive.any() {
            break;
        }
    }
    Ok(core::array::from_fn(|lane| {
        let n = samples[lane];
        let mut final_pose = poses[lane].to_vec();
        if n > 0 {
            plan.world_pose(&final_state[lane], &mut final_pose);
        }
        let lane_of = |p: &[Pack<W>]| p.iter().map(|x| x.0[lane]).collect::<Vec<_>>();
        let (min_range, max_condition, peak_input) = if n == 0 {
            (f64::NAN, f64::NAN, vec![f64::NAN; m])
        } else {
            (
                min_range.0[lane],
                max_condition.0[lane],
                lane_of(&peak[..m]),
            )
        };
        let since = inside_since.0[lane];
        let (status, since) = resolve_status(stopped[lane], (!since.is_nan()).then_some(since));
        StackOutcome {
            status,
            converged: status == Status::Converged,
            convergence_time: since.unwrap_or(f64::NAN),
            final_pose,
            final_features: lane_of(&final_s[..k]),
            final_error: lane_of(&final_error[..k]),
            path_length: if n > 0 {
                final_state[lane][sd - 1]
            } else {
                0.0
            },
            min_range,
            max_condition,
            peak_input,
            samples: n,
        }
    }))
}

type PackFn<const W: usize> = fn(&mut PackArgs<'_, '_, W>) -> Result<[StackOutcome; W]>;

/// One pack on the plain build (no `#[target_feature]`).
fn pack_portable<const W: usize>(a: &mut PackArgs<'_, '_, W>) -> Result<[StackOutcome; W]> {
    run_pack(a)
}

macro_rules! featured_pack {
    ($unchecked:ident, $safe:ident, $features:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        #[inline(never)]
        unsafe fn $unchecked<const W: usize>(
            a: &mut PackArgs<'_, '_, W>,
        ) -> Result<[StackOutcome; W]> {
            run_pack(a)
        }
        #[cfg(target_arch = "x86_64")]
        fn $safe<const W: usize>(a: &mut PackArgs<'_, '_, W>) -> Result<[StackOutcome; W]> {
            // SAFETY: `batch::select_isa` names this instruction set only where the CPU has
            // it, and the tests call it only after detecting the features.
            unsafe { $unchecked(a) }
        }
    };
}
featured_pack!(pack_avx2_unchecked, pack_avx2, "avx2,fma");
featured_pack!(
    pack_avx512_unchecked,
    pack_avx512,
    "avx512f,avx512dq,avx512vl,avx2,fma"
);

fn pack_kernel<const W: usize>(isa: Isa) -> PackFn<W> {
    debug_assert!(isa.detected(), "{isa:?} is not on this CPU");
    match isa {
        Isa::Portable => pack_portable::<W>,
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => pack_avx2::<W>,
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => pack_avx512::<W>,
    }
}

/// One trajectory (a pack of one lane) from `pose` with `sampler`, calling `on_sample` (if
/// given) at every sample: what `simulate_stack_real` runs where the lanes hold the scenario.
#[allow(clippy::too_many_arguments)]
pub(super) fn simulate_one(
    isa: Isa,
    plan: &Plan,
    sc: &StackScenario,
    prep: &Prepared,
    pose: &[f64],
    sampler: StackSampler<'_>,
    on_sample: Option<&mut dyn FnMut(&Sample)>,
    cancel: Option<&AtomicBool>,
) -> Result<StackOutcome> {
    let mut q0: State<1> = [Pack::zero(); MAX_STATE];
    start_state(sc, pose, &mut q0, 0);
    let mut samplers = [sampler];
    let [out] = pack_kernel::<1>(isa)(&mut PackArgs {
        plan,
        q0: &q0,
        poses: [pose],
        samplers: &mut samplers,
        steps_per_sample: prep.timing.steps_per_sample,
        // Shortens the trait object's lifetime to the locals' (`&mut` holds it invariant).
        on_sample: on_sample.map(|f| f as &mut dyn FnMut(&Sample)),
        cancel,
    })?;
    Ok(out)
}

/// Lanes per pack: 8. Unlike the ideal engine's, these packs timed the same at 16
/// (docs/dev/stack-real-lanes.md).
pub(super) const PACK: usize = 8;

/// The batch in packs of `W` lanes: row `i` starts at pose `i` with controller `i` and draws
/// from `trajectory_rng(seed, first_index + i)`.
#[allow(clippy::too_many_arguments)]
pub(super) fn batch<'c, const W: usize>(
    isa: Isa,
    plan: &Plan,
    sc: &StackScenario,
    prep: &Prepared,
    poses: &[f64],
    controller: &(dyn Fn(usize) -> &'c StackController + Sync),
    seed: u64,
    first_index: u64,
    opts: &BatchOptions<'_>,
) -> Result<Vec<StackOutcome>> {
    let d = sc.stack.pose_dim();
    let n = poses.len() / d;
    let kernel = pack_kernel::<W>(isa);
    let sps = prep.timing.steps_per_sample;
    let work = || {
        let packs = (0..n.div_ceil(W))
            .into_par_iter()
            .map(|p| {
                if opts.cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                    return Err(EvsError::Cancelled);
                }
                // The last pack repeats its last row in the spare lanes (which never run).
                let rows: [usize; W] = core::array::from_fn(|lane| (p * W + lane).min(n - 1));
                let row_poses = rows.map(|i| &poses[d * i..d * (i + 1)]);
                let mut q0: State<W> = [Pack::zero(); MAX_STATE];
                for (lane, pose) in row_poses.iter().enumerate() {
                    start_state(sc, pose, &mut q0, lane);
                }
                let real = W.min(n - p * W);
                let mut samplers: Vec<StackSampler> = rows[..real]
                    .iter()
                    .map(|&i| {
                        let index = first_index + i as u64;
                        StackSampler::new(sc, controller(i), prep, seed, index)
                    })
                    .collect();
                let out = kernel(&mut PackArgs {
                    plan,
                    q0: &q0,
                    poses: row_poses,
                    samplers: &mut samplers,
                    steps_per_sample: sps,
                    on_sample: None,
                    cancel: opts.cancel,
                })?;
                if let Some(c) = opts.completed {
                    c.fetch_add(real, Ordering::Relaxed);
                }
                Ok(out.into_iter().take(real).collect::<Vec<_>>())
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(packs.into_iter().flatten().collect())
    };
    opts.run(work)
}
