//! The closed loop of a pack of `W` trajectories: RK4 in the landmark chart (as
//! `stack::simulate`), the outcome tracked lane by lane, lanes stopping independently; the
//! batch over packs on rayon, and the instruction-set dispatch.

use super::field::{Eval, MAX_STATE, PackGain, Plan, State};
use super::pack::{Mask, Pack};
use super::{MAX_K, MAX_M, mark_lanes, mark_non_finite, stop_lanes};
use crate::batch::BatchOptions;
use crate::batch::Isa;
use crate::error::{EvsError, Result};
use crate::simulation::{CANCEL_POLL_STEPS, MAX_CONTROL, Status, resolve_status};
use crate::stack::inversion::StackController;
use crate::stack::simulate::{StackOutcome, StackScenario};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};

/// One recorded sample of lane 0 (`simulate_stack`'s recorder).
pub(crate) struct Sample<'a> {
    pub k: usize,
    pub t: f64,
    pub state: &'a [f64; MAX_STATE],
    pub s: &'a [f64],
    pub u: &'a [f64],
    pub condition: f64,
}

/// The outcome tracker of a pack (`simulate::Tracker`, lane by lane).
struct Tracker<const W: usize> {
    final_state: [[f64; MAX_STATE]; W],
    final_s: [Pack<W>; MAX_K],
    final_error: [Pack<W>; MAX_K],
    min_range: Pack<W>,
    max_condition: Pack<W>,
    peak: [Pack<W>; MAX_M],
    samples: [usize; W],
    /// Start of the current stretch within the tolerance, NaN outside.
    inside_since: Pack<W>,
}

/// The gains of the lanes of a pack from their controllers.
pub(crate) fn pack_gain<const W: usize>(
    k: usize,
    controllers: [&StackController; W],
) -> PackGain<W> {
    let mut g = PackGain {
        full: [[Pack::zero(); MAX_K]; MAX_K],
        diagonal: Mask::splat(true),
    };
    for (lane, c) in controllers.iter().enumerate() {
        let kk = c.gain();
        g.diagonal.set(lane, c.has_diagonal_gain());
        for r in 0..k {
            for col in 0..k {
                g.full[r][col].0[lane] = kk[(r, col)];
            }
        }
    }
    g
}

/// A pack to run: the start states `q0` (lane by lane) from `poses`, the first `lanes` lanes
/// running, `on_sample` called for lane 0's samples if given.
pub(crate) struct PackArgs<'a, const W: usize> {
    pub plan: &'a Plan,
    pub q0: &'a State<W>,
    pub poses: [&'a [f64]; W],
    pub lanes: usize,
    pub gain: &'a PackGain<W>,
    pub on_sample: Option<&'a mut dyn FnMut(&Sample)>,
    pub cancel: Option<&'a AtomicBool>,
}

/// Runs the pack `a` to the end. Returns the outcomes, or `Cancelled`.
#[inline(always)]
pub(crate) fn run_pack<const W: usize>(a: &mut PackArgs<'_, W>) -> Result<[StackOutcome; W]> {
    let PackArgs {
        plan,
        q0,
        poses,
        lanes,
        gain,
        cancel,
        ..
    } = *a;
    let mut on_sample = a.on_sample.as_deref_mut();
    let (k, m, sd) = (plan.k, plan.m, plan.state_dim);
    let nan = Pack::splat(f64::NAN);
    let mut tr = Tracker::<W> {
        final_state: [[f64::NAN; MAX_STATE]; W],
        final_s: [nan; MAX_K],
        final_error: [nan; MAX_K],
        min_range: Pack::splat(f64::INFINITY),
        max_condition: Pack::splat(f64::NEG_INFINITY),
        peak: [Pack::zero(); MAX_M],
        samples: [0; W],
        inside_since: nan,
    };
    let mut q = *q0;
    let mut stopped: [Option<Status>; W] = [None; W];
    // Lanes still running; a stopped lane keeps its last state, computed but unused. The
    // spare lanes of a batch's last pack (from `lanes` on) never run.
    let mut alive = Mask::from_fn(|lane| lane < lanes);
    let mut e = Eval::<W>::new();
    let mut kr: [State<W>; 4] = [[Pack::zero(); MAX_STATE]; 4];
    let (dt, tol2) = (plan.dt, plan.tolerance * plan.tolerance);
    for step in 0..=plan.steps {
        if step % CANCEL_POLL_STEPS == 0 && cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return Err(EvsError::Cancelled);
        }
        let mut fail = [None; W];
        plan.eval(&q, alive, gain, true, &mut e, &mut kr[0], &mut fail);
        alive = stop_lanes(&mut stopped, alive, &fail);
        if !alive.any() {
            break;
        }
        // Record the sample in the running lanes.
        let t = step as f64 * dt;
        let tp = Pack::splat(t);
        let mut err2 = Pack::zero();
        for r in 0..k {
            let d = e.s[r] - Pack::splat(plan.desired[r]);
            err2 = err2 + d * d;
            tr.final_s[r] = Pack::select(alive, e.s[r], tr.final_s[r]);
            tr.final_error[r] = Pack::select(alive, d, tr.final_error[r]);
        }
        tr.min_range = Pack::select(alive, tr.min_range.min(e.nearest), tr.min_range);
        tr.max_condition = Pack::select(alive, tr.max_condition.max(e.condition), tr.max_condition);
        let mut beyond = Mask::splat(false);
        for c in 0..m {
            let a = e.u[c].abs();
            tr.peak[c] = Pack::select(alive, tr.peak[c].max(a), tr.peak[c]);
            beyond = beyond | a.gt(Pack::splat(MAX_CONTROL));
        }
        let inside = err2.lt(Pack::splat(tol2));
        let since = Pack::select(tr.inside_since.is_nan(), tp, tr.inside_since);
        tr.inside_since = Pack::select(alive, Pack::select(inside, since, nan), tr.inside_since);
        for lane in 0..W {
            if alive.lane(lane) {
                tr.samples[lane] += 1;
                for (i, x) in tr.final_state[lane].iter_mut().enumerate().take(sd) {
                    *x = q[i].0[lane];
                }
            }
        }
        if let Some(f) = on_sample.as_deref_mut()
            && alive.lane(0)
        {
            let s: [f64; MAX_K] = core::array::from_fn(|r| e.s[r].0[0]);
            let u: [f64; MAX_M] = core::array::from_fn(|c| e.u[c].0[0]);
            f(&Sample {
                k: step,
                t,
                state: &tr.final_state[0],
                s: &s[..k],
                u: &u[..m],
                condition: e.condition.0[0],
            });
        }
        let mut over = [None; W];
        mark_lanes(&mut over, beyond, Status::NumericalFailure);
        alive = stop_lanes(&mut stopped, alive, &over);
        if !alive.any() || step == plan.steps {
            break;
        }
        // RK4 (`ClosedLoop::step`): three more stages from the known first.
        let mut stage = q;
        for (i, h) in [(1, 0.5 * dt), (2, 0.5 * dt), (3, dt)] {
            let h = Pack::splat(h);
            for x in 0..sd {
                stage[x] = q[x] + kr[i - 1][x] * h;
            }
            let (done, rest) = kr.split_at_mut(i);
            let _ = done;
            let mut fail = [None; W];
            plan.eval(&stage, alive, gain, false, &mut e, &mut rest[0], &mut fail);
            alive = stop_lanes(&mut stopped, alive, &fail);
        }
        alive = rk4_end(&mut q, &kr, sd, dt, alive, &mut stopped);
        if !alive.any() {
            break;
        }
    }
    Ok(core::array::from_fn(|lane| {
        let samples = tr.samples[lane];
        let mut final_pose = poses[lane].to_vec();
        if samples > 0 {
            plan.world_pose(&tr.final_state[lane], &mut final_pose);
        }
        let lane_of = |p: &[Pack<W>]| p.iter().map(|x| x.0[lane]).collect::<Vec<_>>();
        let (min_range, max_condition, peak_input) = if samples == 0 {
            (f64::NAN, f64::NAN, vec![f64::NAN; m])
        } else {
            (
                tr.min_range.0[lane],
                tr.max_condition.0[lane],
                lane_of(&tr.peak[..m]),
            )
        };
        let since = tr.inside_since.0[lane];
        let (status, since) = resolve_status(stopped[lane], (!since.is_nan()).then_some(since));
        StackOutcome {
            status,
            converged: status == Status::Converged,
            convergence_time: since.unwrap_or(f64::NAN),
            final_pose,
            final_features: lane_of(&tr.final_s[..k]),
            final_error: lane_of(&tr.final_error[..k]),
            path_length: if samples > 0 {
                tr.final_state[lane][sd - 1]
            } else {
                0.0
            },
            min_range,
            max_condition,
            peak_input,
            samples,
        }
    }))
}

/// The end of an RK4 step from the stages `kr` (`ClosedLoop::step`): `q + dt/6 (k₀ + 2k₁ +
/// 2k₂ + k₃)` in the first `sd` rows, the quaternion (rows 3..7 of a free flyer's state)
/// renormalised. A running lane whose new state is not finite stops with `NumericalFailure`
/// and keeps its state, as do the stopped lanes; the others take the new state. Returns the
/// lanes still running.
#[inline(always)]
pub(crate) fn rk4_end<const W: usize>(
    q: &mut State<W>,
    kr: &[State<W>; 4],
    sd: usize,
    dt: f64,
    alive: Mask<W>,
    stopped: &mut [Option<Status>; W],
) -> Mask<W> {
    let (two, sixth) = (Pack::splat(2.0), Pack::splat(dt / 6.0));
    let mut next = *q;
    for x in 0..sd {
        next[x] = q[x] + (kr[0][x] + (kr[1][x] + kr[2][x]) * two + kr[3][x]) * sixth;
    }
    if sd == 8 {
        let n =
            (next[3] * next[3] + next[4] * next[4] + next[5] * next[5] + next[6] * next[6]).sqrt();
        for x in &mut next[3..7] {
            *x = *x / n;
        }
    }
    let mut bad = [None; W];
    mark_non_finite(&mut bad, &next[..sd]);
    let alive = stop_lanes(stopped, alive, &bad);
    for x in 0..sd {
        q[x] = Pack::select(alive, next[x], q[x]);
    }
    alive
}

/// Lanes per pack, on every instruction set: 16 (four AVX2 vectors, two AVX-512 vectors, per
/// operation), which measured under AVX2 1.1–1.3× faster than 8 (docs/dev/stack-simd.md).
/// Builds with debug assertions take 8, the flag standing in for "unoptimized": there a pack of
/// 16 is a 2.2 MiB stack frame, more than a thread of rayon's global pool (2 MiB) holds. A
/// lane's numbers do not depend on the width.
const PACK_WIDTH: usize = if cfg!(debug_assertions) { 8 } else { 16 };

/// The chart state of lane `lane` of `q` from a start pose (`Chart::initial_state`).
fn start_state<const W: usize>(sc: &StackScenario, pose: &[f64], q: &mut State<W>, lane: usize) {
    let chart = crate::stack::simulate::Chart { stack: &sc.stack };
    for (i, x) in chart.initial_state(pose).iter().enumerate() {
        q[i].0[lane] = *x;
    }
}

/// One pack of the batch on the plain build (no `#[target_feature]`).
fn pack_portable<const W: usize>(a: &mut PackArgs<'_, W>) -> Result<[StackOutcome; W]> {
    run_pack(a)
}

macro_rules! featured_pack {
    ($unchecked:ident, $safe:ident, $features:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        #[inline(never)]
        unsafe fn $unchecked<const W: usize>(a: &mut PackArgs<'_, W>) -> Result<[StackOutcome; W]> {
            run_pack(a)
        }
        #[cfg(target_arch = "x86_64")]
        fn $safe<const W: usize>(a: &mut PackArgs<'_, W>) -> Result<[StackOutcome; W]> {
            // SAFETY: `kernels::select` names this instruction set only where the CPU has it,
            // and the tests call it only after detecting the features.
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

type PackFn<const W: usize> = fn(&mut PackArgs<'_, W>) -> Result<[StackOutcome; W]>;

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

/// One trajectory (a pack of one lane) from `pose`, calling `on_sample` at every sample:
/// what `simulate_stack` runs where the engine holds the scenario.
pub(crate) fn simulate_one(
    isa: Isa,
    plan: &Plan,
    sc: &StackScenario,
    pose: &[f64],
    on_sample: &mut dyn FnMut(&Sample),
    cancel: Option<&AtomicBool>,
) -> Result<StackOutcome> {
    let mut q0: State<1> = [Pack::zero(); MAX_STATE];
    start_state(sc, pose, &mut q0, 0);
    let gain = pack_gain::<1>(plan.k, [&sc.controller]);
    let [out] = pack_kernel::<1>(isa)(&mut PackArgs {
        plan,
        q0: &q0,
        poses: [pose],
        lanes: 1,
        gain: &gain,
        on_sample: Some(on_sample),
        cancel,
    })?;
    Ok(out)
}

/// The batch in packs of `W` lanes: row `i` starts at pose `i` with controller `i`.
fn batch_packs<'c, const W: usize>(
    isa: Isa,
    plan: &Plan,
    sc: &StackScenario,
    poses: &[f64],
    controller: &(dyn Fn(usize) -> &'c StackController + Sync),
    opts: &BatchOptions<'_>,
) -> Result<Vec<StackOutcome>> {
    let d = sc.stack.pose_dim();
    let n = poses.len() / d;
    let kernel = pack_kernel::<W>(isa);
    let work = || {
        let packs = (0..n.div_ceil(W))
            .into_par_iter()
            .map(|p| {
                if opts.cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                    return Err(EvsError::Cancelled);
                }
                // The last pack repeats its last row in the spare lanes.
                let rows: [usize; W] = core::array::from_fn(|lane| (p * W + lane).min(n - 1));
                let row_poses = rows.map(|i| &poses[d * i..d * (i + 1)]);
                let mut q0: State<W> = [Pack::zero(); MAX_STATE];
                for (lane, pose) in row_poses.iter().enumerate() {
                    start_state(sc, pose, &mut q0, lane);
                }
                let gain = pack_gain::<W>(plan.k, rows.map(controller));
                let real = W.min(n - p * W);
                let out = kernel(&mut PackArgs {
                    plan,
                    q0: &q0,
                    poses: row_poses,
                    lanes: real,
                    gain: &gain,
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

/// The batch in packs of [`PACK_WIDTH`] lanes on `isa`.
pub(crate) fn batch<'c>(
    isa: Isa,
    plan: &Plan,
    sc: &StackScenario,
    poses: &[f64],
    controller: &(dyn Fn(usize) -> &'c StackController + Sync),
    opts: &BatchOptions<'_>,
) -> Result<Vec<StackOutcome>> {
    batch_packs::<PACK_WIDTH>(isa, plan, sc, poses, controller, opts)
}

/// [`batch`] with packs of `w` lanes, for the tests of width independence.
#[cfg(test)]
pub(crate) fn batch_width<'c>(
    isa: Isa,
    w: usize,
    plan: &Plan,
    sc: &StackScenario,
    poses: &[f64],
    controller: &(dyn Fn(usize) -> &'c StackController + Sync),
    opts: &BatchOptions<'_>,
) -> Result<Vec<StackOutcome>> {
    match w {
        1 => batch_packs::<1>(isa, plan, sc, poses, controller, opts),
        4 => batch_packs::<4>(isa, plan, sc, poses, controller, opts),
        8 => batch_packs::<8>(isa, plan, sc, poses, controller, opts),
        16 => batch_packs::<16>(isa, plan, sc, poses, controller, opts),
        _ => panic!("no packs of {w} lanes"),
    }
}
