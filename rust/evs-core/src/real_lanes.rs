//! The real loop of a static target in lanes: [`LANES`] trajectories advance together, the
//! plant (observation, outcome metrics, the RK4 step under the held control) in lane loops
//! that vectorize, the controller samples ([`Sampler::sample`]: noise, sensors, latency,
//! law, limits) one lane at a time with each trajectory's own noise streams.
//!
//! Every lane computes exactly what `realism::run_real` computes for its trajectory (the
//! same correctly rounded operations in the same order, no branch on a lane), so a
//! row's bits depend neither on the lanes it shares a block with, nor on the threads, nor on
//! the instruction set ([`crate::batch`] dispatches the kernel like its own).

// `x - x == 0` is the lane form of `x.is_finite()`.
#![allow(clippy::eq_op)]

use crate::Controller;
use crate::batch::{Isa, select_isa};
use crate::error::{EvsError, Result};
use crate::landmark::pose_from_landmark;
use crate::lanes::{LANES, Lane, Num};
use crate::realism::{Realism, Sampler};
use crate::simulation::{
    CANCEL_POLL_STEPS, MAX_CONTROL, Outcome, RANGE_FLOOR, Scenario, Status, resolve_status,
};
use nalgebra::{Point2, Vector2, Vector3};
use std::sync::atomic::{AtomicBool, Ordering};

/// Status codes as `f64` lanes, so that the selects stay in vector registers.
const RUNNING: f64 = -1.0;

#[inline(always)]
fn code(s: Status) -> f64 {
    s as u8 as f64
}

/// One row of a block: its start (the scenario's initial pose), its controller and the index
/// of its noise streams.
pub(crate) struct Row {
    pub pose: Vector3<f64>,
    pub controller: Controller,
    pub index: u64,
}

/// A block's lanes. The state is the current one; `rec` is the state of the last recorded
/// sample (the outcome's), which differs from it for a lane that stopped at its observation.
struct State {
    px: Lane,
    py: Lane,
    th: Lane,
    arc: Lane,
    /// The control held since the last controller sample.
    u1: Lane,
    u2: Lane,
    /// `RUNNING`, or the code of the status that stopped the lane.
    status: Lane,
    /// The features of the current state (written by the observation pass).
    gamma: Lane,
    delta: Lane,
    rec: [Lane; 4],
    samples: Lane,
    peak_u1: Lane,
    peak_u2: Lane,
    min_range: Lane,
    max_abs_gamma: Lane,
    /// Start of the current stretch inside the tolerance, NaN when outside.
    inside_since: Lane,
    /// For a lane that stopped, its metrics as they were then ([`Metric`] order): the lane
    /// loops update every lane without selects (a select that writes back where it read is
    /// a masked store, slow on AMD's Zen), and a stopped lane is parked where nothing moves.
    frozen: [Lane; METRICS],
    /// Lanes still running.
    running: usize,
}

/// The metrics a stopped lane keeps: `rec` (4), samples, peaks (2), min range, max bearing,
/// inside since.
const METRICS: usize = 10;

impl State {
    /// Lane `i`'s metrics now.
    fn metrics(&self, i: usize) -> [f64; METRICS] {
        [
            self.rec[0][i],
            self.rec[1][i],
            self.rec[2][i],
            self.rec[3][i],
            self.samples[i],
            self.peak_u1[i],
            self.peak_u2[i],
            self.min_range[i],
            self.max_abs_gamma[i],
            self.inside_since[i],
        ]
    }

    /// Stops running lane `i` with `status`, keeping its metrics as they are, and parks it
    /// (a state in the domain, no control) so that it computes nothing out of the ordinary
    /// from now on.
    #[cold]
    #[inline(never)]
    fn stop(&mut self, i: usize, status: Status) {
        debug_assert_eq!(self.status[i], RUNNING);
        self.status[i] = code(status);
        let m = self.metrics(i);
        for (f, v) in self.frozen.iter_mut().zip(m) {
            f[i] = v;
        }
        (self.px[i], self.py[i], self.u1[i], self.u2[i]) = (1.0, 0.0, 0.0, 0.0);
        self.running -= 1;
    }
}

/// The constants of a step.
#[derive(Clone, Copy)]
pub(crate) struct Params {
    lambda: f64,
    range_floor: f64,
    gamma_star: f64,
    delta_star: f64,
    tolerance: f64,
    dt: f64,
    steps: usize,
    steps_per_sample: usize,
}

/// The observation of every lane (as `Scenario::observe`): its features, and the running
/// lanes it stops (not finite, target behind the camera, collision, in that order).
#[inline(always)]
fn observe<V: Num>(p: &Params, st: &mut State) {
    let (lambda, floor) = (V::splat(p.lambda), V::splat(p.range_floor));
    let (zero, run) = (V::splat(0.0), V::splat(RUNNING));
    let mut stops = false;
    for i in 0..LANES / V::WIDTH {
        let (x, y) = (V::load(&st.px, i), V::load(&st.py, i));
        let gamma = lambda * y / x;
        let delta = (x * x + y * y).sqrt();
        let finite = (x - x).eq(zero) & (y - y).eq(zero);
        // `!(δ > floor)` with finite `x > 0` is `δ <= floor`.
        let defined = finite & x.gt(zero) & delta.gt(floor);
        stops |= V::any(V::load(&st.status, i).eq(run) & !defined);
        gamma.store(&mut st.gamma, i);
        delta.store(&mut st.delta, i);
    }
    if stops {
        for i in 0..LANES {
            let (x, y) = (st.px[i], st.py[i]);
            if st.status[i] != RUNNING {
                continue;
            }
            if !(x.is_finite() && y.is_finite()) {
                st.stop(i, Status::NumericalFailure);
            } else if x <= 0.0 {
                st.stop(i, Status::TargetLost);
            } else if st.delta[i] <= p.range_floor {
                st.stop(i, Status::Collision);
            }
        }
    }
}

/// Records the sample at time `t` of every lane (as `OutcomeTracker::record_sample`), stops
/// the running lanes whose control is out of range, and, unless `LAST`, takes the RK4 step of
/// the plant under the held control (as `rk4_step_t` over `realism::plant_rate`), stopping
/// the running lanes whose new state is not finite (they keep the state they had).
#[inline(always)]
fn record_and_step<V: Num, const LAST: bool>(p: &Params, st: &mut State, t: f64) {
    let (zero, one, run, nan) = (
        V::splat(0.0),
        V::splat(1.0),
        V::splat(RUNNING),
        V::splat(f64::NAN),
    );
    let (tol2, tv) = (V::splat(p.tolerance * p.tolerance), V::splat(t));
    let (g_star, d_star) = (V::splat(p.gamma_star), V::splat(p.delta_star));
    let (h2, dt, h6) = (V::splat(0.5 * p.dt), V::splat(p.dt), V::splat(p.dt / 6.0));
    let (max_u, two) = (V::splat(MAX_CONTROL), V::splat(2.0));
    let (mut bad_u, mut bad_q) = (false, false);
    for i in 0..LANES / V::WIDTH {
        let on = V::load(&st.status, i).eq(run);
        let q = [
            V::load(&st.px, i),
            V::load(&st.py, i),
            V::load(&st.th, i),
            V::load(&st.arc, i),
        ];
        let (u1, u2) = (V::load(&st.u1, i), V::load(&st.u2, i));
        let (gamma, delta) = (V::load(&st.gamma, i), V::load(&st.delta, i));
        // The sample's metrics. Inside: the start of the stretch, `min(since, t)` (t where
        // `since` is NaN); outside: NaN.
        let (e0, e1) = (gamma - g_star, delta - d_star);
        let inside = (e0 * e0 + e1 * e1).lt(tol2);
        let since = V::load(&st.inside_since, i);
        V::select(inside, since.min(tv), nan).store(&mut st.inside_since, i);
        let (a1, a2) = (u1.abs(), u2.abs());
        V::load(&st.peak_u1, i).max(a1).store(&mut st.peak_u1, i);
        V::load(&st.peak_u2, i).max(a2).store(&mut st.peak_u2, i);
        V::load(&st.min_range, i)
            .min(delta)
            .store(&mut st.min_range, i);
        let g = V::load(&st.max_abs_gamma, i).max(gamma.abs());
        g.store(&mut st.max_abs_gamma, i);
        (V::load(&st.samples, i) + one).store(&mut st.samples, i);
        for (c, v) in q.into_iter().enumerate() {
            v.store(&mut st.rec[c], i);
        }
        // A recorded control beyond the bound ends the run after its sample.
        bad_u |= V::any(on & (a1.gt(max_u) | a2.gt(max_u)));
        if LAST {
            continue;
        }
        // `ṗ = [−u₁ + y u₂, −x u₂]`, `θ̇ = u₂`, arc `|u₁|` at the stages of `rk4_step_t`.
        let rate = |x: V, y: V| (-u1 + y * u2, -x * u2);
        let k1 = rate(q[0], q[1]);
        let k2 = rate(q[0] + k1.0 * h2, q[1] + k1.1 * h2);
        let k3 = rate(q[0] + k2.0 * h2, q[1] + k2.1 * h2);
        let k4 = rate(q[0] + k3.0 * dt, q[1] + k3.1 * dt);
        let sum = |q: V, k1: V, k2: V, k3: V, k4: V| q + (k1 + (k2 + k3) * two + k4) * h6;
        let n = [
            sum(q[0], k1.0, k2.0, k3.0, k4.0),
            sum(q[1], k1.1, k2.1, k3.1, k4.1),
            sum(q[2], u2, u2, u2, u2),
            sum(q[3], a1, a1, a1, a1),
        ];
        let finite = ((n[0] - n[0]) + (n[1] - n[1]) + (n[2] - n[2]) + (n[3] - n[3])).eq(zero);
        bad_q |= V::any(on & !finite);
        n[0].store(&mut st.px, i);
        n[1].store(&mut st.py, i);
        n[2].store(&mut st.th, i);
        n[3].store(&mut st.arc, i);
    }
    if bad_u || bad_q {
        for i in 0..LANES {
            if st.status[i] != RUNNING {
                continue;
            }
            if st.u1[i].abs() > MAX_CONTROL || st.u2[i].abs() > MAX_CONTROL {
                st.stop(i, Status::NumericalFailure);
            } else if !LAST
                && ![st.px[i], st.py[i], st.th[i], st.arc[i]]
                    .iter()
                    .all(|v| v.is_finite())
            {
                // The run stops where it was recorded.
                st.stop(i, Status::NumericalFailure);
            }
        }
    }
}

/// Runs a block to the end, or until every lane has stopped.
#[inline(always)]
fn run_lanes(
    p: &Params,
    st: &mut State,
    samplers: &mut [Option<Sampler<'_>>; LANES],
    cancel: Option<&AtomicBool>,
) -> Result<()> {
    let mut until_sample = 0;
    for k in 0..=p.steps {
        if k % CANCEL_POLL_STEPS == 0 && cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return Err(EvsError::Cancelled);
        }
        observe::<f64>(p, st);
        if until_sample == 0 {
            for (i, s) in samplers.iter_mut().enumerate() {
                let Some(s) = s.as_mut().filter(|_| st.status[i] == RUNNING) else {
                    continue;
                };
                match s.sample(&Point2::new(st.px[i], st.py[i])) {
                    Ok(u) => (st.u1[i], st.u2[i]) = (u[0], u[1]),
                    Err(status) => st.stop(i, status),
                }
            }
            until_sample = p.steps_per_sample;
        }
        until_sample -= 1;
        let t = k as f64 * p.dt;
        if k == p.steps {
            record_and_step::<f64, true>(p, st, t);
        } else {
            record_and_step::<f64, false>(p, st, t);
        }
        if st.running == 0 {
            break;
        }
    }
    Ok(())
}

type KernelFn =
    fn(&Params, &mut State, &mut [Option<Sampler<'_>>; LANES], Option<&AtomicBool>) -> Result<()>;

/// One copy of the kernel per instruction set, chosen at run time as [`crate::batch`]'s.
mod isa {
    use super::*;

    pub fn portable(
        p: &Params,
        st: &mut State,
        samplers: &mut [Option<Sampler<'_>>; LANES],
        cancel: Option<&AtomicBool>,
    ) -> Result<()> {
        run_lanes(p, st, samplers, cancel)
    }

    macro_rules! featured {
        ($unchecked:ident, $safe:ident, $features:literal) => {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = $features)]
            #[inline(never)]
            unsafe fn $unchecked(
                p: &Params,
                st: &mut State,
                samplers: &mut [Option<Sampler<'_>>; LANES],
                cancel: Option<&AtomicBool>,
            ) -> Result<()> {
                run_lanes(p, st, samplers, cancel)
            }
            #[cfg(target_arch = "x86_64")]
            pub fn $safe(
                p: &Params,
                st: &mut State,
                samplers: &mut [Option<Sampler<'_>>; LANES],
                cancel: Option<&AtomicBool>,
            ) -> Result<()> {
                // SAFETY: `kernel` hands this function out only for an instruction set that
                // `batch::select_isa` found on this CPU (or that a test checked it has).
                unsafe { $unchecked(p, st, samplers, cancel) }
            }
        };
    }
    featured!(avx2_unchecked, avx2, "avx2,fma");
    featured!(
        avx512_unchecked,
        avx512,
        "avx512f,avx512dq,avx512vl,avx2,fma"
    );

    pub fn kernel(isa: Isa) -> KernelFn {
        debug_assert!(isa.detected(), "{isa:?} is not on this CPU");
        match isa {
            Isa::Portable => portable,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => avx2,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => avx512,
        }
    }
}

/// The outcomes of up to [`LANES`] rows of a static target's real loop, on the kernel of
/// `isa` (the best of this CPU for `None`), each exactly as `realism::simulate_real` of its
/// row: same status, same bits.
pub(crate) fn run_block(
    isa: Option<Isa>,
    sc: &Scenario,
    real: &Realism,
    rows: &[Row],
    seed: u64,
    cancel: Option<&AtomicBool>,
) -> Result<Vec<Outcome>> {
    assert!(rows.len() <= LANES && real.target == Default::default());
    let timing = real.timing();
    let desired = sc.controller.desired();
    let p = Params {
        lambda: sc.controller.focal_length(),
        range_floor: sc.min_range.max(RANGE_FLOOR),
        gamma_star: desired[0],
        delta_star: desired[1],
        tolerance: sc.tolerance,
        dt: sc.dt,
        steps: sc.steps,
        steps_per_sample: timing.steps_per_sample,
    };
    let zero = [0.0; LANES];
    let mut st = Box::new(State {
        px: zero,
        py: zero,
        th: zero,
        arc: zero,
        u1: zero,
        u2: zero,
        // Lanes without a row never run.
        status: [code(Status::NumericalFailure); LANES],
        gamma: zero,
        delta: zero,
        rec: [zero; 4],
        samples: zero,
        peak_u1: zero,
        peak_u2: zero,
        min_range: [f64::INFINITY; LANES],
        max_abs_gamma: zero,
        inside_since: [f64::NAN; LANES],
        frozen: [zero; METRICS],
        running: rows.len(),
    });
    // Lanes without a row are parked (see `State::stop`).
    st.px = [1.0; LANES];
    let mut samplers: [Option<Sampler<'_>>; LANES] = std::array::from_fn(|_| None);
    for (i, r) in rows.iter().enumerate() {
        let row = Scenario {
            initial_pose: r.pose,
            controller: r.controller,
            ..*sc
        };
        let q = row.initial_state();
        (st.px[i], st.py[i], st.th[i], st.arc[i]) = (q[0], q[1], q[2], q[3]);
        st.status[i] = RUNNING;
        samplers[i] = Some(Sampler::new(&row, real, &r.controller, seed, r.index));
    }
    let isa = isa.unwrap_or_else(|| select_isa().0);
    isa::kernel(isa)(&p, &mut st, &mut samplers, cancel)?;
    Ok(rows
        .iter()
        .enumerate()
        .map(|(i, r)| outcome(sc, &p, &st, i, r))
        .collect())
}

/// Lane `i`'s outcome (as `OutcomeTracker::finish`).
fn outcome(sc: &Scenario, p: &Params, st: &State, i: usize, r: &Row) -> Outcome {
    let stopped = (st.status[i] != RUNNING)
        .then(|| Status::from_code(st.status[i] as u8).expect("a status code"));
    let m = if stopped.is_some() {
        st.frozen.map(|f| f[i])
    } else {
        st.metrics(i)
    };
    let samples = m[4] as usize;
    let nan2 = Vector2::repeat(f64::NAN);
    let mut o = Outcome {
        status: Status::NotConverged,
        final_pose: r.pose,
        final_features: nan2,
        final_error: nan2,
        convergence_time: f64::NAN,
        path_length: 0.0,
        min_range: f64::NAN,
        max_abs_bearing: f64::NAN,
        peak_input: nan2,
        samples,
    };
    if samples > 0 {
        let [x, y, th, arc] = [m[0], m[1], m[2], m[3]];
        let s = crate::feature::feature_map(&Point2::new(x, y), p.lambda);
        o.final_pose = pose_from_landmark(&Point2::new(x, y), th, &sc.target);
        o.final_features = s;
        o.final_error = s - Vector2::new(p.gamma_star, p.delta_star);
        o.path_length = arc;
        o.peak_input = Vector2::new(m[5], m[6]);
        o.min_range = m[7];
        o.max_abs_bearing = m[8];
    }
    let since = m[9];
    let (status, since) = resolve_status(stopped, (!since.is_nan()).then_some(since));
    o.status = status;
    if let Some(t) = since {
        o.convergence_time = t;
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::baseline::{Baseline, InteractionAt};
    use crate::batch::{BatchGains, BatchOptions, available_isas};
    use crate::realism::{Actuator, Saturation, Timing, simulate_batch_real, simulate_real};
    use crate::safe::SafeSet;
    use crate::sensors::{Calibration, Camera, Sonar};
    use crate::{Gain, Law};

    fn scenario(controller: Controller, dt: f64, duration: f64, min_range: f64) -> Scenario {
        Scenario::new(
            Point2::new(6.0, 3.0),
            Vector3::zeros(),
            controller,
            dt,
            duration,
            1e-3,
            min_range,
        )
        .unwrap()
    }

    fn paper(k: f64) -> Controller {
        Controller::new(1.0, Gain::diagonal(k, k).unwrap(), Vector2::new(0.0, 2.0)).unwrap()
    }

    /// Starts all around the target, some facing away, some almost on it; gains in [0.3, 3].
    fn rows(sc: &Scenario, n: usize) -> Vec<Row> {
        (0..n)
            .map(|i| {
                let f = |a: f64| (i as f64 * a).fract();
                let (rho, phi) = (
                    0.5 + 8.0 * f(0.618_034),
                    std::f64::consts::TAU * f(0.754_878),
                );
                let (x, y) = (6.0 + rho * phi.cos(), 3.0 + rho * phi.sin());
                let th = (3.0 - y).atan2(6.0 - x) + 2.0 * (f(0.569_840) - 0.5);
                let k = 0.3 + 2.7 * f(0.412_454);
                let g = Gain::new(nalgebra::Matrix2::new(k, 0.1 * k, 0.0, 1.0)).unwrap();
                Row {
                    pose: Vector3::new(x, y, th),
                    controller: sc.controller.with_gain(g),
                    index: 1000 + i as u64,
                }
            })
            .collect()
    }

    /// Realisms that stop runs every way: noise, quantized pixels, a field of view, sonar
    /// beams and range limits (dropouts), latency, both saturations, feed-forward, the
    /// baseline law, a miscalibrated offset camera.
    fn realisms() -> Vec<Realism> {
        let noisy = Realism {
            camera: Camera {
                pixel_noise: 1.0,
                ..Camera::default()
            },
            sonar: Sonar {
                range_noise: 0.01,
                ..Sonar::default()
            },
            timing: Some(Timing {
                steps_per_sample: 5,
                latency: 1,
            }),
            actuator: Actuator {
                v_max: 0.5,
                w_max: 1.0,
                mode: Saturation::Scale,
            },
            ..Realism::default()
        };
        vec![
            Realism::default(),
            noisy,
            Realism {
                camera: Camera {
                    pixel_noise: 3.0,
                    quantize: true,
                    fov: Some(70f64.to_radians()),
                    offset: Vector2::new(0.2, -0.05),
                    ..Camera::default()
                },
                sonar: Sonar {
                    range_noise: 0.05,
                    range_resolution: 0.01,
                    transducers: 8,
                    ring_radius: 0.1,
                    max_range: 7.0,
                    ..Sonar::default()
                },
                calibration: Calibration {
                    focal_mm: Some(5.2),
                    camera_offset: Some(Vector2::new(0.15, 0.0)),
                    ..Calibration::default()
                },
                timing: Some(Timing {
                    steps_per_sample: 3,
                    latency: 2,
                }),
                actuator: Actuator {
                    v_max: 0.8,
                    w_max: 0.6,
                    mode: Saturation::Clamp,
                },
                feedforward: true,
                ..Realism::default()
            },
            Realism {
                baseline: Some(Baseline {
                    target_size: 0.5,
                    assumed_size: 0.55,
                    size_noise: 0.5,
                    interaction: InteractionAt::Desired,
                }),
                feedforward: true,
                ..noisy
            },
        ]
    }

    /// Every row of every block, on every instruction set, is `simulate_real` of it to the bit.
    fn assert_rows_are_simulate_real(sc: &Scenario, real: &Realism, rows: &[Row], what: &str) {
        let want: Vec<String> = rows
            .iter()
            .map(|r| {
                let row = Scenario {
                    initial_pose: r.pose,
                    controller: r.controller,
                    ..*sc
                };
                let o = simulate_real(&row, real, &r.controller, 7, r.index, 0).outcome;
                format!("{o:?}")
            })
            .collect();
        for isa in available_isas() {
            for block in rows.chunks(LANES) {
                let got = run_block(Some(isa), sc, real, block, 7, None).unwrap();
                for (j, o) in got.iter().enumerate() {
                    let i = (block.as_ptr() as usize - rows.as_ptr() as usize)
                        / std::mem::size_of::<Row>()
                        + j;
                    assert_eq!(format!("{o:?}"), want[i], "{what}, {isa:?}, row {i}");
                }
            }
        }
    }

    #[test]
    fn every_row_is_simulate_real_on_every_instruction_set() {
        let sc = scenario(paper(1.0), 0.01, 6.0, 0.7);
        let rows = rows(&sc, 150);
        for (j, real) in realisms().iter().enumerate() {
            assert_rows_are_simulate_real(&sc, real, &rows, &format!("realism {j}"));
        }
        // The statuses the rows end with: every way a run stops is exercised.
        let statuses: std::collections::BTreeSet<_> = realisms()
            .iter()
            .flat_map(|real| run_block(None, &sc, real, &rows[..LANES], 7, None).unwrap())
            .map(|o| o.status as u8)
            .collect();
        for s in [
            Status::Converged,
            Status::NotConverged,
            Status::TargetLost,
            Status::Collision,
        ] {
            assert!(statuses.contains(&(s as u8)), "{s:?} in {statuses:?}");
        }
    }

    #[test]
    fn barrier_law_and_numerical_failures_are_simulate_real() {
        let barrier = paper(1.0)
            .with_barrier(SafeSet::new(0.9, 0.5).unwrap())
            .unwrap();
        assert!(matches!(barrier.law(), Law::Barrier(_)));
        let sc = scenario(barrier, 0.01, 4.0, 0.0);
        let rows: Vec<Row> = rows(&sc, 70)
            .into_iter()
            .filter(|r| {
                let p = crate::landmark::landmark_map_xyt(&r.pose, &sc.target);
                Scenario {
                    controller: r.controller,
                    ..sc
                }
                .outside_safe_set(&p)
                .is_none()
            })
            .collect();
        assert!(rows.len() > 10);
        for real in realisms() {
            assert_rows_are_simulate_real(&sc, &real, &rows, "barrier");
        }
        // K = 1e10 at dt = 1e-12: |u| ≈ 5e10 at the first sample, recorded, a numerical
        // failure; within limits of 1 only saturated. And a target 1.2e-7 m off the image
        // plane.
        let stiff = scenario(paper(1e10), 1e-12, 1e-10, 0.0);
        let mut rows = rows_at(&stiff, &[[0.0, 0.0, 0.0], [-1.192092896e-07, -6.0, 0.0]]);
        rows.extend(rows_at(&stiff, &[[5.9999999, 3.0, 0.0]]));
        for real in [
            Realism::default(),
            Realism {
                actuator: Actuator {
                    v_max: 1.0,
                    w_max: 1.0,
                    mode: Saturation::Clamp,
                },
                ..Realism::default()
            },
        ] {
            assert_rows_are_simulate_real(&stiff, &real, &rows, "stiff");
        }
        let o = run_block(None, &stiff, &Realism::default(), &rows, 7, None).unwrap();
        assert_eq!(o[0].status, Status::NumericalFailure);
    }

    fn rows_at(sc: &Scenario, poses: &[[f64; 3]]) -> Vec<Row> {
        poses
            .iter()
            .enumerate()
            .map(|(i, p)| Row {
                pose: Vector3::new(p[0], p[1], p[2]),
                controller: sc.controller,
                index: i as u64,
            })
            .collect()
    }

    #[test]
    fn sweep_rows_do_not_depend_on_chunks_or_threads() {
        // 150 rows: blocks of 64, 64 and 22; a chunk from row 37 puts every row in another
        // lane of another block, and must reproduce the rows.
        let sc = scenario(paper(1.0), 0.01, 5.0, 0.0);
        let rows = rows(&sc, 150);
        let poses: Vec<f64> = rows.iter().flat_map(|r| r.pose.iter().copied()).collect();
        let gains: Vec<f64> = rows
            .iter()
            .flat_map(|r| {
                r.controller
                    .gain()
                    .matrix()
                    .transpose()
                    .iter()
                    .copied()
                    .collect::<Vec<_>>()
            })
            .collect();
        for real in realisms() {
            let run = |from: usize, threads: usize| {
                let opts = BatchOptions {
                    threads: Some(threads),
                    ..Default::default()
                };
                let out = simulate_batch_real(
                    &sc,
                    &real,
                    &poses[3 * from..],
                    BatchGains::Full(&gains[4 * from..]),
                    7,
                    1000 + from as u64,
                    &opts,
                )
                .unwrap();
                out.iter().map(|o| format!("{o:?}")).collect::<Vec<_>>()
            };
            let whole = run(0, 1);
            assert_eq!(whole, run(0, 2));
            assert_eq!(whole[37..], run(37, 2)[..]);
            // And a sweep row is `simulate_real` of its start.
            let r = &rows[41];
            let row = Scenario {
                initial_pose: r.pose,
                controller: r.controller,
                ..sc
            };
            let o = simulate_real(&row, &real, &r.controller, 7, r.index, 0).outcome;
            assert_eq!(whole[41], format!("{o:?}"));
        }
    }
}
