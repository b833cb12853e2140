//! The closed loop under real conditions: sensors with noise, pixels, a field of view and
//! sonar physics ([`crate::sensors`]); a controller with its own calibration; a digital
//! controller (sampling period, zero-order hold, latency); actuator limits.
//!
//! The plant is the same unicycle in the landmark chart as [`crate::simulation`], integrated
//! by RK4 at `dt`, now with the control held constant between controller samples. Noise is
//! drawn per trajectory from a PCG generator seeded by `(seed, index)`, so a trajectory's
//! result depends only on its own inputs, never on threads or chunking, and zero noise adds
//! exactly nothing.
//!
//! The target may move ([`TargetMotion`]). The landmark chart then carries the target's own
//! velocity: from `p_b = R(θ)ᵀ (p_w − d)`,
//! `ṗ_b = Ṙᵀ (p_w − d) + Rᵀ (ṗ_w − ḋ) = J_ℓ M u + R(θ)ᵀ ṗ_w(t)` (the first two terms are the
//! fixed-target kinematics, eq. 6), so the loop needs the heading `θ` (in the state) and the
//! time of each RK4 stage. Proven against finite differences of `ℓ(g(t), p_w(t))` in
//! `tests::moving_target_kinematics_match_finite_differences`.
//!
//! The law is EVS by default, proportional or the barrier law of [`crate::safe`] as the
//! controller says; `Realism::baseline = Some(..)` runs the vision-only baseline of
//! [`crate::baseline`] on the same sensors, noise and calibration instead.

// `!(x > 0.0)` is deliberate: it refuses NaN along with the values it names.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::baseline::{
    Baseline, InteractionAt, ibvs_desired, ibvs_interaction_matrix,
    ibvs_interaction_matrix_inverse, ibvs_law,
};
use crate::batch::{BatchGains, BatchOptions, gain_rows, validate_poses};
use crate::controller::{Controller, Gain};
use crate::error::{EvsError, Result, finite, positive};
use crate::feature::Features;
use crate::integrator::rk4_step_t;
use crate::jacobian::{interaction_matrix, interaction_matrix_inverse};
use crate::landmark::landmark_map_xyt;
use crate::lanes::LANES;
use crate::real_lanes::{self, Row};
use crate::sensors::{Calibration, Camera, Sonar, controller_features};
use crate::simulation::{
    CANCEL_POLL_STEPS, LoopState, MAX_CONTROL, Outcome, OutcomeTracker, Scenario, Status,
    Trajectory, loop_rate,
};
use nalgebra::{Matrix2, Point2, Vector2, Vector3, Vector4};
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64Mcg;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};

/// How an actuator limit is enforced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Saturation {
    /// Clip each input to its limit (changes the direction of `u`).
    #[default]
    Clamp,
    /// Scale both inputs by one factor so that both respect their limits (keeps the
    /// direction, as ViSP does).
    Scale,
}

/// Limits `|u₁| ≤ v_max`, `|u₂| ≤ ω_max`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuator {
    pub v_max: f64,
    pub w_max: f64,
    pub mode: Saturation,
}

impl Default for Actuator {
    fn default() -> Self {
        Actuator {
            v_max: f64::INFINITY,
            w_max: f64::INFINITY,
            mode: Saturation::Clamp,
        }
    }
}

impl Actuator {
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("actuator.v_max", self.v_max),
            ("actuator.w_max", self.w_max),
        ] {
            if !(v > 0.0) {
                return Err(EvsError::invalid(name, v, "must be > 0 (inf for no limit)"));
            }
        }
        Ok(())
    }

    /// `u` within the limits.
    pub fn apply(&self, u: Vector2<f64>) -> Vector2<f64> {
        match self.mode {
            Saturation::Clamp => Vector2::new(
                u[0].clamp(-self.v_max, self.v_max),
                u[1].clamp(-self.w_max, self.w_max),
            ),
            Saturation::Scale => {
                let f = (self.v_max / u[0].abs())
                    .min(self.w_max / u[1].abs())
                    .min(1.0);
                // The product can round one ulp past the limit; the clamp removes only that.
                Vector2::new(
                    (u[0] * f).clamp(-self.v_max, self.v_max),
                    (u[1] * f).clamp(-self.w_max, self.w_max),
                )
            }
        }
    }
}

/// A digital controller: it samples the sensors every `steps_per_sample` plant steps, holds
/// its output in between (ZOH), and acts on readings `latency` samples old.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timing {
    pub steps_per_sample: usize,
    pub latency: usize,
}

impl Timing {
    /// From a controller period (s): a whole number of plant steps `dt`, at least one.
    pub fn from_period(period: f64, dt: f64, latency: usize) -> Result<Timing> {
        Timing::check_period(period)?;
        positive("dt", dt)?;
        let m = (period / dt).round();
        if m < 1.0 || (m * dt - period).abs() > 1e-9 * period.max(dt) {
            return Err(EvsError::invalid(
                "timing.control_period",
                period,
                format!("must be a whole multiple (>= 1) of the plant step dt = {dt:?}"),
            ));
        }
        Ok(Timing {
            steps_per_sample: m as usize,
            latency,
        })
    }
}

impl Timing {
    /// The checks of a controller period that need no plant step: finite and `> 0`.
    pub fn check_period(period: f64) -> Result<()> {
        if !(period.is_finite() && period > 0.0) {
            return Err(EvsError::invalid(
                "timing.control_period",
                period,
                "must be finite and > 0",
            ));
        }
        Ok(())
    }
}

/// How the target moves in the world frame. `p₀` is the scenario's target, its position at
/// `t = 0` (for `Circular` with an explicit centre the caller makes `p₀` the circle's point
/// at `t = 0`; see [`TargetMotion::initial_position`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum TargetMotion {
    /// `p_w(t) = p₀`.
    #[default]
    Static,
    /// `p_w(t) = p₀ + v t`, `v` in m/s.
    Linear { velocity: Vector2<f64> },
    /// `p_w(t) = c + ρ (cos(ω t + φ₀), sin(ω t + φ₀))`; `center = None` puts the circle
    /// through `p₀` at `t = 0`, i.e. `c = p₀ − ρ (cos φ₀, sin φ₀)`.
    Circular {
        center: Option<Point2<f64>>,
        radius: f64,
        rate: f64,
        phase: f64,
    },
}

impl TargetMotion {
    pub fn validate(&self) -> Result<()> {
        match *self {
            TargetMotion::Static => Ok(()),
            TargetMotion::Linear { velocity } => {
                finite("target_motion.velocity[0]", velocity.x)?;
                finite("target_motion.velocity[1]", velocity.y).map(|_| ())
            }
            TargetMotion::Circular {
                center,
                radius,
                rate,
                phase,
            } => {
                if let Some(c) = center {
                    finite("target_motion.center[0]", c.x)?;
                    finite("target_motion.center[1]", c.y)?;
                }
                positive("target_motion.radius", radius)?;
                finite("target_motion.rate", rate)?;
                finite("target_motion.phase", phase).map(|_| ())
            }
        }
    }

    /// The target's position at `t = 0` given the scenario's target `p₀`.
    pub fn initial_position(&self, p0: &Point2<f64>) -> Point2<f64> {
        self.position(0.0, p0)
    }

    /// `p_w(t)`, m, world frame.
    #[inline]
    pub fn position(&self, t: f64, p0: &Point2<f64>) -> Point2<f64> {
        match *self {
            TargetMotion::Static => *p0,
            TargetMotion::Linear { velocity } => p0 + velocity * t,
            TargetMotion::Circular {
                center,
                radius,
                rate,
                phase,
            } => {
                let c =
                    center.unwrap_or_else(|| p0 - Vector2::new(phase.cos(), phase.sin()) * radius);
                let (sin, cos) = (rate * t + phase).sin_cos();
                c + Vector2::new(cos, sin) * radius
            }
        }
    }

    /// `ṗ_w(t)`, m/s, world frame.
    #[inline]
    pub fn velocity(&self, t: f64) -> Vector2<f64> {
        match *self {
            TargetMotion::Static => Vector2::zeros(),
            TargetMotion::Linear { velocity } => velocity,
            TargetMotion::Circular {
                radius,
                rate,
                phase,
                ..
            } => {
                let (sin, cos) = (rate * t + phase).sin_cos();
                Vector2::new(-sin, cos) * (radius * rate)
            }
        }
    }
}

/// Everything that makes a loop real. `Realism::default()` with `Timing` at every step and
/// no latency, perfect sensors and calibration, and no limits is the ideal digital loop.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Realism {
    pub camera: Camera,
    pub sonar: Sonar,
    pub calibration: Calibration,
    pub timing: Option<Timing>,
    pub actuator: Actuator,
    /// How the target moves (static by default).
    pub target: TargetMotion,
    /// Feed-forward of the estimated target-induced feature rate (see [`simulate_real`]).
    pub feedforward: bool,
    /// `Some`: the vision-only baseline law ([`crate::baseline`]) instead of EVS; the
    /// controller's readings are then `[γ̂, Ẑ]` and the sonar is not used.
    pub baseline: Option<Baseline>,
}

impl Realism {
    pub fn validate(&self) -> Result<()> {
        self.camera.validate()?;
        self.sonar.validate()?;
        self.calibration.validate()?;
        self.target.validate()?;
        if let Some(b) = &self.baseline {
            b.validate()?;
        }
        self.actuator.validate()
    }

    pub(crate) fn timing(&self) -> Timing {
        self.timing.unwrap_or(Timing {
            steps_per_sample: 1,
            latency: 0,
        })
    }
}

/// The noise generator of trajectory `index` of a sweep seeded with `seed`.
pub fn trajectory_rng(seed: u64, index: u64) -> Pcg64Mcg {
    stream_rng(seed, index, 0)
}

/// Stream `stream` of trajectory `index` (0 is [`trajectory_rng`]). The baseline's width
/// noise has its own stream (1), so that adding it leaves the pixel and range noise of the
/// same `(seed, index)` exactly as the EVS loop sees them.
pub fn stream_rng(seed: u64, index: u64, stream: u64) -> Pcg64Mcg {
    // SplitMix64 of the pair gives well-separated 64-bit seeds for neighbouring indices.
    let mut z =
        seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ index.wrapping_add(0xD1B5_4A32_D192_ED03);
    z ^= stream.wrapping_mul(0x2545_F491_4F6C_DD1D);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    Pcg64Mcg::seed_from_u64(z ^ (z >> 31))
}

/// One realistic closed loop. `record_every = 0` keeps no history (sweeps); otherwise every
/// `record_every`-th sample and the last are recorded in the returned trajectory, whose
/// `s` rows are the true features (the controller's readings are in `measured`). A sample
/// whose applied control exceeds [`MAX_CONTROL`] is recorded and ends the run as
/// [`Status::NumericalFailure`], as in [`crate::simulate`].
///
/// With `real.feedforward` the law subtracts an estimate of the feature rate the moving
/// target causes: `u_k = J(ŝ_k)⁻¹ (K (s* − ŝ_k) − ŝ̇_target)` with
/// `ŝ̇_target = (ŝ_k − ŝ_{k−1}) / T − J(ŝ_k) u_{k−1}`, where `ŝ_k`, `ŝ_{k−1}` are the two
/// latest readings the law has acted on, `T` the controller period and `u_{k−1}` the
/// control that was applied between those two readings. The first reading has no estimate
/// (plain law). The finite difference amplifies measurement noise by `√2 / T`.
pub fn simulate_real(
    sc: &Scenario,
    real: &Realism,
    controller: &Controller,
    seed: u64,
    index: u64,
    record_every: usize,
) -> RealRun {
    run_real(sc, real, controller, seed, index, record_every, None)
        .expect("no cancel flag, so the run cannot be cancelled")
}

/// [`simulate_real`], stopping with [`EvsError::Cancelled`] within [`CANCEL_POLL_STEPS`]
/// steps of `cancel` being set (from another thread: Ctrl-C in Python). Otherwise the same
/// run to the bit (the flag is only read; the noise streams do not depend on it).
pub fn simulate_real_cancellable(
    sc: &Scenario,
    real: &Realism,
    controller: &Controller,
    seed: u64,
    index: u64,
    record_every: usize,
    cancel: &AtomicBool,
) -> Result<RealRun> {
    run_real(
        sc,
        real,
        controller,
        seed,
        index,
        record_every,
        Some(cancel),
    )
}

/// One trajectory's digital controller: its noise streams, the readings waiting out the
/// latency, the feed-forward's memory and the last valid range. [`Sampler::sample`] is
/// everything the loop does at a controller sample; the plant between samples needs none of
/// it, so one loop body serves the scalar run and the lanes of [`crate::batch`] alike.
pub(crate) struct Sampler<'a> {
    real: &'a Realism,
    controller: &'a Controller,
    timing: Timing,
    /// Samples in the run: a latency at least this long never delivers a reading.
    samples: usize,
    period: f64,
    lambda: f64,
    ibvs_goal: Features,
    est_focal_px: f64,
    rng: Pcg64Mcg,
    size_rng: Option<Pcg64Mcg>,
    /// Readings waiting out the latency, oldest first.
    pipeline: VecDeque<Features>,
    /// Feed-forward: the last reading acted on, and the controls applied at the last
    /// `latency + 1` samples (the oldest is the one applied between the two readings acted on).
    previous_used: Option<Features>,
    applied: VecDeque<Vector2<f64>>,
    /// The last valid range, held through dropouts.
    last_tof: Option<f64>,
    /// The controller's latest reading (NaN before the first).
    pub(crate) measured: Features,
}

impl<'a> Sampler<'a> {
    pub(crate) fn new(
        sc: &Scenario,
        real: &'a Realism,
        controller: &'a Controller,
        seed: u64,
        index: u64,
    ) -> Self {
        let timing = real.timing();
        let samples = sc.steps / timing.steps_per_sample + 1;
        let lambda = controller.focal_length();
        Sampler {
            real,
            controller,
            timing,
            samples,
            period: timing.steps_per_sample as f64 * sc.dt,
            lambda,
            ibvs_goal: ibvs_desired(controller.desired(), lambda),
            est_focal_px: real.calibration.focal_px(&real.camera),
            rng: trajectory_rng(seed, index),
            size_rng: real.baseline.map(|_| stream_rng(seed, index, 1)),
            pipeline: VecDeque::with_capacity(timing.latency.min(samples) + 1),
            previous_used: None,
            applied: VecDeque::new(),
            last_tof: None,
            measured: Vector2::repeat(f64::NAN),
        }
    }

    /// The controller's sample with the body-frame target at `p`: draws the noise, reads the
    /// sensors, runs the law on the reading `latency` samples old, applies the limits.
    /// Returns the control to hold until the next sample, or why the run stops. Inlined, so
    /// that the lane kernel of each instruction set compiles it with that set's instructions.
    #[inline(always)]
    pub(crate) fn sample(&mut self, p: &Point2<f64>) -> std::result::Result<Vector2<f64>, Status> {
        let (real, timing, lambda) = (self.real, self.timing, self.lambda);
        // Noise is drawn at every controller sample, used or not, so that the stream
        // does not depend on what the sensors saw.
        let (zc, zs): (f64, f64) = (
            self.rng.sample(StandardNormal),
            self.rng.sample(StandardNormal),
        );
        // The baseline's width noise comes from its own stream: both laws see the same
        // pixel and range noise for the same (seed, index).
        let zw: f64 = self
            .size_rng
            .as_mut()
            .map_or(0.0, |r| r.sample(StandardNormal));
        let pixel = real.camera.read(p, zc).ok_or(Status::TargetLost)?;
        let s_hat = if let Some(b) = real.baseline {
            // Vision only: bearing and depth from the apparent width, no sonar.
            let width = b.read_width(
                real.camera.focal_px(),
                p.x - real.camera.offset.x,
                zw,
                real.camera.quantize,
            );
            let depth = b
                .depth(self.est_focal_px, width)
                .ok_or(Status::TargetLost)?;
            Vector2::new(lambda * pixel / self.est_focal_px, depth)
        } else {
            // No echo (between beams, out of range): hold the last range.
            let tof = real
                .sonar
                .read(p, zs)
                .or(self.last_tof)
                .ok_or(Status::TargetLost)?;
            self.last_tof = Some(tof);
            controller_features(
                pixel,
                tof,
                lambda,
                &real.camera,
                &real.sonar,
                &real.calibration,
            )
            .ok_or(Status::TargetLost)?
        };
        self.measured = s_hat;
        if timing.latency < self.samples {
            self.pipeline.push_back(s_hat);
        }
        let u = if self.pipeline.len() > timing.latency {
            let s_used = self.pipeline.pop_front().expect("non-empty");
            if !(s_used[1] > 0.0) {
                return Err(Status::Collision);
            }
            let mut law = match real.baseline {
                None => self.controller.step_unchecked(&s_used),
                Some(b) => ibvs_law(
                    &s_used,
                    &self.ibvs_goal,
                    self.controller.gain().matrix(),
                    lambda,
                    b.interaction,
                ),
            };
            if real.feedforward {
                if let (Some(prev), Some(u_between)) = (
                    self.previous_used,
                    self.applied
                        .front()
                        .filter(|_| self.applied.len() > timing.latency),
                ) {
                    let (l, l_inv) = match real.baseline {
                        None => (
                            interaction_matrix(&s_used, lambda),
                            interaction_matrix_inverse(&s_used, lambda),
                        ),
                        Some(b) => {
                            let at = if b.interaction == InteractionAt::Current {
                                s_used
                            } else {
                                self.ibvs_goal
                            };
                            (
                                ibvs_interaction_matrix(&s_used, lambda),
                                ibvs_interaction_matrix_inverse(&at, lambda),
                            )
                        }
                    };
                    let target_rate = (s_used - prev) / self.period - l * u_between;
                    law -= l_inv * target_rate;
                }
                self.previous_used = Some(s_used);
            }
            real.actuator.apply(law)
        } else {
            Vector2::zeros() // nothing to act on yet: stand still
        };
        if !(u[0].is_finite() && u[1].is_finite()) {
            return Err(Status::NumericalFailure);
        }
        if real.feedforward && timing.latency < self.samples {
            self.applied.push_back(u);
            if self.applied.len() > timing.latency + 1 {
                self.applied.pop_front();
            }
        }
        Ok(u)
    }
}

/// [`simulate_real`], stopping with [`EvsError::Cancelled`] within [`CANCEL_POLL_STEPS`]
/// steps of `cancel` being set (a sweep's trajectories may be 10⁹ steps long).
fn run_real(
    sc: &Scenario,
    real: &Realism,
    controller: &Controller,
    seed: u64,
    index: u64,
    record_every: usize,
    cancel: Option<&AtomicBool>,
) -> Result<RealRun> {
    let timing = real.timing();
    let mut sampler = Sampler::new(sc, real, controller, seed, index);
    let mut tracker = OutcomeTracker::new(sc);
    let motion = real.target;
    let p0 = sc.target;
    let moving = motion != TargetMotion::Static;
    let mut q = if moving {
        let p = landmark_map_xyt(&sc.initial_pose, &motion.initial_position(&p0));
        Vector4::new(p.x, p.y, sc.initial_pose[2], 0.0)
    } else {
        sc.initial_state()
    };
    let mut history = (record_every > 0).then(|| Trajectory {
        t: Vec::new(),
        pose: Vec::new(),
        s: Vec::new(),
        u: Vec::new(),
        landmark: Vec::new(),
        outcome: tracker.finish(None),
    });
    let mut measured_rows = Vec::new();
    let mut target_rows = Vec::new();
    let mut u = Vector2::zeros();
    let mut stopped = None;
    // Steps to the next controller sample (a count rather than `k % steps_per_sample`, an
    // integer division per step); the time and state of the last recorded sample, whose world
    // pose is worked out once, at the end.
    let mut until_sample = 0;
    let mut last_recorded = None;
    for k in 0..=sc.steps {
        if k % CANCEL_POLL_STEPS == 0 && cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return Err(EvsError::Cancelled);
        }
        let t = k as f64 * sc.dt;
        // The truth at this sample.
        let p = Point2::new(q[0], q[1]);
        let s_true = match sc.observe(&q) {
            Ok((_, s)) => s,
            Err(status) => {
                stopped = Some(status);
                break;
            }
        };
        if until_sample == 0 {
            match sampler.sample(&p) {
                Ok(next) => u = next,
                Err(status) => {
                    stopped = Some(status);
                    break;
                }
            }
            until_sample = timing.steps_per_sample;
        }
        until_sample -= 1;
        tracker.record_sample(t, q[3], &s_true, &u);
        last_recorded = Some((t, q));
        if let Some(h) = history.as_mut()
            && (k % record_every == 0 || k == sc.steps)
        {
            let p_w = motion.position(t, &p0);
            let pose = sc.world_pose_at(&q, &p_w);
            h.t.push(t);
            h.pose.extend_from_slice(pose.as_slice());
            h.s.extend_from_slice(s_true.as_slice());
            h.u.extend_from_slice(u.as_slice());
            h.landmark.extend_from_slice(&[p.x, p.y]);
            measured_rows.extend_from_slice(sampler.measured.as_slice());
            target_rows.extend_from_slice(&[p_w.x, p_w.y]);
        }
        // On the applied control, after the limits: only it drives the plant, and a law's
        // demand beyond a finite limit is what saturation is for, not a numerical failure.
        if u[0].abs() > MAX_CONTROL || u[1].abs() > MAX_CONTROL {
            stopped = Some(Status::NumericalFailure);
            break;
        }
        if k == sc.steps {
            break;
        }
        // The plant under the held control: the unicycle needs no features, so no domain.
        let held = u;
        let next = if moving {
            rk4_step_t(
                |ts, x: &LoopState| Ok::<_, ()>(moving_plant_rate(x, &held, &motion.velocity(ts))),
                t,
                &q,
                sc.dt,
            )
        } else {
            rk4_step_t(
                |_, x: &LoopState| Ok::<_, ()>(plant_rate(x, &held)),
                t,
                &q,
                sc.dt,
            )
        }
        .expect("infallible");
        if !next.iter().all(|v| v.is_finite()) {
            stopped = Some(Status::NumericalFailure);
            break;
        }
        q = next;
    }
    if let Some((t, q)) = last_recorded {
        tracker.set_final_pose(&sc.world_pose_at(&q, &motion.position(t, &p0)));
    }
    let outcome = tracker.finish(stopped);
    if let Some(h) = history.as_mut() {
        h.outcome = outcome;
    }
    Ok(RealRun {
        outcome,
        history,
        measured: measured_rows,
        target_path: target_rows,
    })
}

/// The result of [`simulate_real`].
#[derive(Debug, Clone)]
pub struct RealRun {
    pub outcome: Outcome,
    pub history: Option<Trajectory>,
    /// The controller's latest readings `[γ̂, δ̂]` at each recorded sample (row-major).
    pub measured: Vec<f64>,
    /// The target's world position `[x, y]` at each recorded sample (row-major).
    pub target_path: Vec<f64>,
}

/// The loop state's rate under a constant control: `ṗ = J_ℓ M u`, `θ̇ = u₂`, `|u₁|`.
#[inline]
fn plant_rate(q: &LoopState, u: &Vector2<f64>) -> LoopState {
    loop_rate(&Point2::new(q[0], q[1]), u)
}

/// The loop state's rate with a moving target of world velocity `v_w`:
/// `ṗ = J_ℓ M u + R(θ)ᵀ v_w`, `θ̇ = u₂`, `|u₁|`.
#[inline]
fn moving_plant_rate(q: &LoopState, u: &Vector2<f64>, v_w: &Vector2<f64>) -> LoopState {
    let (sin, cos) = q[2].sin_cos();
    let r_t_v = Vector2::new(cos * v_w.x + sin * v_w.y, -sin * v_w.x + cos * v_w.y);
    plant_rate(q, u) + Vector4::new(r_t_v.x, r_t_v.y, 0.0, 0.0)
}

/// Realistic loops for a batch, as [`crate::batch::simulate_batch`] (same inputs, same
/// outcomes). Row `i` draws its noise from `trajectory_rng(seed, first_index + i)`, so
/// chunks of a sweep reproduce the whole. A static target's rows run in SIMD lanes of
/// trajectories, one block of lanes per rayon task (the plant in vector instructions, the
/// controller samples one lane at a time); a moving target's one trajectory per task. Either
/// way row `i` is [`simulate_real`] of its start to the bit, on every instruction set.
pub fn simulate_batch_real(
    sc: &Scenario,
    real: &Realism,
    poses: &[f64],
    gains: BatchGains<'_>,
    seed: u64,
    first_index: u64,
    opts: &BatchOptions<'_>,
) -> Result<Vec<Outcome>> {
    use rayon::prelude::*;
    real.validate()?;
    let n = validate_poses(poses)?;
    let k = gain_rows(sc, gains, n)?;
    let row_of = |i: usize| -> Result<(Scenario, Option<Status>)> {
        let pose = Vector3::new(poses[3 * i], poses[3 * i + 1], poses[3 * i + 2]);
        let g = Gain::new(Matrix2::new(k[i][0], k[i][1], k[i][2], k[i][3]))?;
        let controller = sc.controller.with_gain(g); // the scenario's law, this row's gain
        let row = Scenario {
            initial_pose: pose,
            controller,
            ..*sc
        };
        let p = landmark_map_xyt(&pose, &real.target.initial_position(&sc.target));
        // A barrier law's start outside its safe set: refused, as `Scenario::new` does.
        Ok((row, row.outside_safe_set(&p)))
    };
    if real.target == TargetMotion::Static {
        // Lanes of trajectories (`crate::real_lanes`), each row as `simulate_real` of it.
        let run = || -> Result<Vec<Outcome>> {
            let mut out = vec![OutcomeTracker::new(sc).finish(None); n];
            out.par_chunks_mut(LANES)
                .enumerate()
                .try_for_each(|(b, chunk)| -> Result<()> {
                    let (mut rows, mut slots) = (Vec::with_capacity(LANES), Vec::new());
                    for (j, o) in chunk.iter_mut().enumerate() {
                        let i = b * LANES + j;
                        match row_of(i)? {
                            (row, Some(status)) => {
                                *o = OutcomeTracker::new(&row).finish(Some(status));
                            }
                            (row, None) => {
                                rows.push(Row {
                                    pose: row.initial_pose,
                                    controller: row.controller,
                                    index: first_index + i as u64,
                                });
                                slots.push(j);
                            }
                        }
                    }
                    let outs = real_lanes::run_block(None, sc, real, &rows, seed, opts.cancel)?;
                    for (j, o) in slots.into_iter().zip(outs) {
                        chunk[j] = o;
                    }
                    if let Some(c) = opts.completed {
                        c.fetch_add(chunk.len(), Ordering::Relaxed);
                    }
                    Ok(())
                })?;
            Ok(out)
        };
        return opts.run(run);
    }
    let run = || -> Result<Vec<Outcome>> {
        (0..n)
            .into_par_iter()
            .with_min_len(16)
            .map(|i| {
                if opts.cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                    return Err(EvsError::Cancelled);
                }
                let out = match row_of(i)? {
                    (row, Some(status)) => OutcomeTracker::new(&row).finish(Some(status)),
                    (row, None) => {
                        let index = first_index + i as u64;
                        let c = row.controller;
                        run_real(&row, real, &c, seed, index, 0, opts.cancel)?.outcome
                    }
                };
                if let Some(c) = opts.completed {
                    c.fetch_add(1, Ordering::Relaxed);
                }
                Ok(out)
            })
            .collect()
    };
    opts.run(run)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::Gain;
    use crate::simulation::simulate;

    fn paper() -> Scenario {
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
            10.0,
            1e-3,
            0.0,
        )
        .unwrap()
    }

    fn run(real: &Realism, seed: u64) -> RealRun {
        let sc = paper();
        simulate_real(&sc, real, &sc.controller, seed, 0, 1)
    }

    #[test]
    fn cancel_stops_a_realistic_trajectory_mid_run() {
        // 10⁹ steps with a noisy camera, one row per thread: the flag is read inside the run.
        let sc = Scenario::new(
            Point2::new(6.0, 3.0),
            Vector3::zeros(),
            paper().controller,
            0.01,
            1e7,
            1e-3,
            0.0,
        )
        .unwrap();
        let real = Realism {
            camera: Camera {
                pixel_noise: 1.0,
                ..Camera::default()
            },
            ..Realism::default()
        };
        let r = crate::batch::cancel_mid_run(|flag| {
            let opts = BatchOptions {
                cancel: Some(flag),
                ..Default::default()
            };
            simulate_batch_real(&sc, &real, &[0.0; 6], BatchGains::Scenario, 0, 0, &opts)
        });
        assert!(matches!(r, Err(EvsError::Cancelled)), "{r:?}");
    }

    #[test]
    fn ideal_digital_loop_tracks_the_continuous_one() {
        // Perfect sensors sampled at every step: the law held over one RK4 step instead of
        // re-evaluated at its stages, an O(dt) difference that vanishes as dt → 0.
        let sc = paper();
        let cont = simulate(&sc).outcome;
        let dig = run(&Realism::default(), 0).outcome;
        assert_eq!(dig.status, Status::Converged);
        assert!(
            (dig.final_pose - cont.final_pose).norm() < 1e-2,
            "{} vs {}",
            dig.final_pose,
            cont.final_pose
        );
    }

    #[test]
    fn zero_noise_is_exactly_noiseless() {
        let quiet = Realism {
            camera: Camera {
                pixel_noise: 0.0,
                ..Camera::default()
            },
            ..Realism::default()
        };
        let a = run(&quiet, 1).history.unwrap();
        let b = run(&Realism::default(), 99).history.unwrap();
        assert_eq!(a.pose, b.pose);
        assert_eq!(a.u, b.u);
    }

    #[test]
    fn zero_order_hold_and_latency() {
        let sc = paper();
        let zoh = Realism {
            timing: Some(Timing {
                steps_per_sample: 5,
                latency: 0,
            }),
            ..Realism::default()
        };
        let r = simulate_real(&sc, &zoh, &sc.controller, 0, 0, 1);
        let (h, m) = (r.history.unwrap(), r.measured);
        // u changes only at controller samples, and then equals the law at that reading.
        for k in 1..h.t.len() {
            let same = h.u[2 * k..2 * k + 2] == h.u[2 * k - 2..2 * k];
            assert_eq!(same, k % 5 != 0, "sample {k}");
        }
        for k in (0..h.t.len()).step_by(5) {
            let s = Vector2::new(m[2 * k], m[2 * k + 1]);
            let u = sc.controller.step_unchecked(&s);
            assert_eq!(&h.u[2 * k..2 * k + 2], u.as_slice());
        }
        // A latency of 3 samples: zero control until the first reading comes through, then
        // the law at the reading taken 3 samples earlier.
        let late = Realism {
            timing: Some(Timing {
                steps_per_sample: 5,
                latency: 3,
            }),
            ..Realism::default()
        };
        let r = simulate_real(&sc, &late, &sc.controller, 0, 0, 1);
        let (h, m) = (r.history.unwrap(), r.measured);
        assert!(h.u[..2 * 15].iter().all(|&v| v == 0.0));
        for j in 3..20 {
            let k = 5 * j;
            let s = Vector2::new(m[2 * (k - 15)], m[2 * (k - 15) + 1]);
            assert_eq!(
                &h.u[2 * k..2 * k + 2],
                sc.controller.step_unchecked(&s).as_slice(),
                "sample {k}"
            );
        }
    }

    #[test]
    fn saturation_modes() {
        let clamp = Actuator {
            v_max: 1.0,
            w_max: 0.5,
            mode: Saturation::Clamp,
        };
        assert_eq!(
            clamp.apply(Vector2::new(3.0, -0.2)),
            Vector2::new(1.0, -0.2)
        );
        assert_eq!(
            clamp.apply(Vector2::new(-3.0, 2.0)),
            Vector2::new(-1.0, 0.5)
        );
        let scale = Actuator {
            mode: Saturation::Scale,
            ..clamp
        };
        // 2.34 · (0.3 / 2.34) rounds to 0.30000000000000004 without the final clamp.
        let tight = Actuator {
            v_max: 0.3,
            w_max: f64::INFINITY,
            mode: Saturation::Scale,
        };
        assert_eq!(tight.apply(Vector2::new(2.34, 0.0))[0], 0.3);
        let u = scale.apply(Vector2::new(3.0, -0.2));
        assert!((u - Vector2::new(1.0, -0.2 / 3.0)).norm() < 1e-15);
        let u = scale.apply(Vector2::new(0.5, 2.0)); // ω binds: factor 1/4
        assert!((u - Vector2::new(0.125, 0.5)).norm() < 1e-15);
        assert_eq!(scale.apply(Vector2::new(0.5, 0.1)), Vector2::new(0.5, 0.1));
        // In the loop: the applied control never exceeds the limits.
        let real = Realism {
            actuator: clamp,
            ..Realism::default()
        };
        let h = run(&real, 0).history.unwrap();
        assert!(
            h.u.chunks(2)
                .all(|u| u[0].abs() <= 1.0 && u[1].abs() <= 0.5)
        );
        assert!(h.u.chunks(2).any(|u| u[0].abs() == 1.0));
    }

    #[test]
    fn pixel_noise_has_the_stated_spread() {
        // Hold the robot still (huge latency): the readings are the truth plus noise.
        let cam = Camera {
            pixel_noise: 3.0,
            ..Camera::default()
        };
        let real = Realism {
            camera: cam,
            timing: Some(Timing {
                steps_per_sample: 1,
                latency: 5000,
            }),
            ..Realism::default()
        };
        let r = run(&real, 7);
        let px: Vec<f64> = r
            .measured
            .chunks(2)
            .map(|s| s[0] * cam.focal_px() - 300.0)
            .collect();
        let n = px.len() as f64;
        let mean = px.iter().sum::<f64>() / n;
        let sd = (px.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        assert!(n > 1000.0);
        assert!(mean.abs() < 4.0 * 3.0 / n.sqrt(), "mean {mean}");
        assert!((sd - 3.0).abs() < 4.0 * 3.0 / (2.0 * n).sqrt(), "sd {sd}");
    }

    #[test]
    fn field_of_view_loses_the_target() {
        // The target starts 26.6° off the axis: a 40° field of view does not contain it.
        let real = Realism {
            camera: Camera {
                fov: Some(40f64.to_radians()),
                ..Camera::default()
            },
            ..Realism::default()
        };
        let r = run(&real, 0);
        assert_eq!(r.outcome.status, Status::TargetLost);
        assert_eq!(r.outcome.samples, 0);
        let wide = Realism {
            camera: Camera {
                fov: Some(60f64.to_radians()),
                ..Camera::default()
            },
            ..Realism::default()
        };
        assert_eq!(run(&wide, 0).outcome.status, Status::Converged);
    }

    #[test]
    fn batch_rows_equal_single_runs_whatever_the_threads() {
        let sc = paper();
        let real = Realism {
            camera: Camera {
                pixel_noise: 2.0,
                quantize: true,
                fov: Some(100f64.to_radians()),
                ..Camera::default()
            },
            sonar: Sonar {
                range_noise: 0.02,
                range_resolution: 0.005,
                ..Sonar::default()
            },
            timing: Some(Timing {
                steps_per_sample: 2,
                latency: 1,
            }),
            ..Realism::default()
        };
        let poses: Vec<f64> = (0..40)
            .flat_map(|i| [0.1 * i as f64, -0.05 * i as f64, 0.01 * i as f64])
            .collect();
        let gains: Vec<f64> = (0..40).flat_map(|i| [0.5 + 0.05 * i as f64, 1.0]).collect();
        let one = BatchOptions {
            threads: Some(1),
            ..Default::default()
        };
        let two = BatchOptions {
            threads: Some(2),
            ..Default::default()
        };
        let a = simulate_batch_real(
            &sc,
            &real,
            &poses,
            BatchGains::Diagonal(&gains),
            3,
            100,
            &one,
        )
        .unwrap();
        let b = simulate_batch_real(
            &sc,
            &real,
            &poses,
            BatchGains::Diagonal(&gains),
            3,
            100,
            &two,
        )
        .unwrap();
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        // Row i of the batch is trajectory 100 + i: a chunk starting at row 10 reproduces it.
        let tail = simulate_batch_real(
            &sc,
            &real,
            &poses[30..],
            BatchGains::Diagonal(&gains[20..]),
            3,
            110,
            &one,
        )
        .unwrap();
        assert_eq!(format!("{:?}", &a[10..]), format!("{tail:?}"));
        let c = Controller::new(
            1.0,
            Gain::diagonal(gains[14], gains[15]).unwrap(),
            Vector2::new(0.0, 2.0),
        )
        .unwrap();
        let row = Scenario {
            initial_pose: Vector3::new(poses[21], poses[22], poses[23]),
            controller: c,
            ..sc
        };
        let single = simulate_real(&row, &real, &c, 3, 107, 0).outcome;
        assert_eq!(format!("{:?}", a[7]), format!("{single:?}"));
    }

    #[test]
    fn a_control_beyond_the_bound_is_a_numerical_failure() {
        // The paper's start with K = 1e10 I at dt = 1e-12 (k dt = 0.01, RK4 stable): |u₁| is
        // ~5e10 at the first sample, which is recorded, and the run stops there, in a batch
        // row as in `simulate_real`. Within limits of 1 the same law is only saturated; limits
        // of 1e12 let the excess through. K = 1e8 I stays below the bound.
        let limits = |v: f64| Realism {
            actuator: Actuator {
                v_max: v,
                w_max: v,
                mode: Saturation::Clamp,
            },
            ..Realism::default()
        };
        let cases = [
            (1e10, Realism::default(), Status::NumericalFailure, 1),
            (1e10, limits(1e12), Status::NumericalFailure, 1),
            (1e10, limits(1.0), Status::NotConverged, 101),
            (1e8, Realism::default(), Status::NotConverged, 101),
        ];
        for (k, real, status, samples) in cases {
            let c = Controller::new(1.0, Gain::diagonal(k, k).unwrap(), Vector2::new(0.0, 2.0))
                .unwrap();
            let sc = Scenario {
                controller: c,
                ..Scenario::new(
                    Point2::new(6.0, 3.0),
                    Vector3::zeros(),
                    c,
                    1e-12,
                    1e-10,
                    1e-3,
                    0.0,
                )
                .unwrap()
            };
            let r = simulate_real(&sc, &real, &c, 0, 0, 1);
            let o = r.outcome;
            assert_eq!((o.status, o.samples), (status, samples), "{k} {real:?}");
            let h = r.history.unwrap();
            assert_eq!(h.t.len(), samples);
            let peak = o.peak_input.max();
            assert_eq!(
                peak > MAX_CONTROL,
                status == Status::NumericalFailure,
                "{peak}"
            );
            // The history records the control that ended the run.
            assert_eq!(h.u.iter().map(|u| u.abs()).fold(0.0, f64::max), peak);
            let row = simulate_batch_real(
                &sc,
                &real,
                &[0.0; 3],
                BatchGains::Diagonal(&[k, k]),
                0,
                0,
                &BatchOptions::default(),
            )
            .unwrap();
            assert_eq!(format!("{:?}", row[0]), format!("{o:?}"));
        }
    }

    #[test]
    fn a_target_almost_on_the_image_plane_is_a_numerical_failure() {
        // The target 1.2e-7 m off the image plane and 9 m to the side: |u₁| ≈ 2.8e15 m/s at the
        // first sample. The loop used to run on to a pose of ~1e12 m and end not converged.
        let c = Controller::new(
            1.0,
            Gain::new(Matrix2::new(1.0, 0.5, 0.5, 1.0)).unwrap(),
            Vector2::new(0.0, 1.0),
        )
        .unwrap();
        let pose = Vector3::new(-1.192092896e-07, 0.0, 0.0);
        let sc = Scenario::new(Point2::new(0.0, 9.0), pose, c, 0.125, 0.125, 1e-3, 0.0).unwrap();
        let o = simulate_real(&sc, &Realism::default(), &c, 0, 0, 0).outcome;
        assert_eq!((o.status, o.samples), (Status::NumericalFailure, 1));
        assert!(o.peak_input[0] > 1e15, "{}", o.peak_input);
        assert_eq!(o.final_pose, pose);
        let opts = BatchOptions::default();
        let rows = simulate_batch_real(
            &sc,
            &Realism::default(),
            pose.as_slice(),
            BatchGains::Scenario,
            0,
            0,
            &opts,
        )
        .unwrap();
        assert_eq!(format!("{:?}", rows[0]), format!("{o:?}"));
    }

    #[test]
    fn seeds_are_per_trajectory() {
        let real = Realism {
            camera: Camera {
                pixel_noise: 1.0,
                ..Camera::default()
            },
            ..Realism::default()
        };
        let sc = paper();
        let a = simulate_real(&sc, &real, &sc.controller, 5, 17, 0).outcome;
        let b = simulate_real(&sc, &real, &sc.controller, 5, 17, 0).outcome;
        let c = simulate_real(&sc, &real, &sc.controller, 5, 18, 0).outcome;
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        assert_ne!(a.final_pose, c.final_pose);
    }

    fn moving(target: TargetMotion, feedforward: bool) -> Realism {
        Realism {
            target,
            feedforward,
            ..Realism::default()
        }
    }

    #[test]
    fn linear_target_at_rest_is_the_static_loop_bit_for_bit() {
        let still = moving(
            TargetMotion::Linear {
                velocity: Vector2::zeros(),
            },
            false,
        );
        let a = run(&still, 0);
        let b = run(&Realism::default(), 0);
        let (ha, hb) = (a.history.unwrap(), b.history.unwrap());
        assert_eq!(ha, hb);
        assert_eq!(a.measured, b.measured);
        assert!(a.target_path.chunks(2).all(|w| w == [6.0, 3.0]));
        // Feed-forward of a static target estimates a rate of (nearly) zero: same destination.
        let ff = run(&moving(TargetMotion::Static, true), 0);
        assert_eq!(ff.outcome.status, Status::Converged);
        assert!((ff.outcome.final_pose - b.outcome.final_pose).norm() < 1e-3);
    }

    #[test]
    fn moving_target_kinematics_match_finite_differences() {
        // d/dt ℓ(g(t), p_w(t)) along the unicycle flow and the target's motion equals
        // J_ℓ M u + R(θ)ᵀ ṗ_w(t).
        use crate::actuation::unicycle_pose_rate;
        let motions = [
            TargetMotion::Linear {
                velocity: Vector2::new(0.4, -0.7),
            },
            TargetMotion::Circular {
                center: Some(Point2::new(1.0, 2.0)),
                radius: 1.5,
                rate: 0.8,
                phase: 0.3,
            },
            TargetMotion::Circular {
                center: None,
                radius: 0.5,
                rate: -2.0,
                phase: -1.0,
            },
        ];
        let p0 = Point2::new(6.0, 3.0);
        for motion in motions {
            for (pose, u, t) in [
                (Vector3::new(0.3, -0.2, 0.4), Vector2::new(0.7, -0.3), 1.3),
                (Vector3::new(-1.0, 2.0, -2.5), Vector2::new(-0.2, 1.1), 0.0),
                (Vector3::new(4.0, 1.0, 3.0), Vector2::new(1.5, 0.2), 7.9),
            ] {
                let h = 1e-6;
                let rate = unicycle_pose_rate(pose[2], &u);
                let l = |s: f64| landmark_map_xyt(&(pose + rate * s), &motion.position(t + s, &p0));
                let fd = (l(h) - l(-h)) / (2.0 * h);
                let p = landmark_map_xyt(&pose, &motion.position(t, &p0));
                let q = Vector4::new(p.x, p.y, pose[2], 0.0);
                let analytic = moving_plant_rate(&q, &u, &motion.velocity(t));
                let err = (fd - Vector2::new(analytic[0], analytic[1])).norm();
                assert!(err < 1e-7, "{motion:?} {pose} {u}: {fd} vs {analytic}");
                // And the target's velocity is the derivative of its position.
                let v_fd = (motion.position(t + h, &p0) - motion.position(t - h, &p0)) / (2.0 * h);
                assert!((v_fd - motion.velocity(t)).norm() < 1e-7);
            }
        }
    }

    /// The paper's loop after a transient, chasing a target that moves at 0.3 m/s along +x.
    fn chase(feedforward: bool, k2: f64) -> RealRun {
        let c = Controller::new(
            1.0,
            Gain::diagonal(1.0, k2).unwrap(),
            Vector2::new(0.0, 2.0),
        )
        .unwrap();
        let sc = Scenario::new(
            Point2::new(6.0, 3.0),
            Vector3::zeros(),
            c,
            0.01,
            40.0,
            1e-3,
            0.0,
        )
        .unwrap();
        let real = moving(
            TargetMotion::Linear {
                velocity: Vector2::new(0.3, 0.0),
            },
            feedforward,
        );
        simulate_real(&sc, &real, &c, 0, 0, 1)
    }

    #[test]
    fn constant_velocity_target_lags_without_feedforward_and_not_with_it() {
        // Without feed-forward the error obeys ṡ̃ = −K s̃ + ṡ_target. Trailing the target at
        // γ = 0 the target-induced rate is (0, |v|): the steady state is γ̃ = 0, δ̃ = |v| / k₂.
        for k2 in [0.5, 1.0, 2.0] {
            let plain = chase(false, k2).outcome;
            let lag = 0.3 / k2;
            assert!(
                plain.final_error[0].abs() < 5e-3 * lag,
                "{k2}: {}",
                plain.final_error
            );
            assert!(
                (plain.final_error[1] - lag).abs() < 0.02 * lag,
                "{k2}: {} vs {lag}",
                plain.final_error
            );
            // With it the error decays to the O(T) error of the estimator (here ~1e-6, 4 orders
            // below the lag).
            let ff = chase(true, k2).outcome;
            assert!(
                ff.final_error.norm() < 1e-4 * lag,
                "{k2}: {}",
                ff.final_error
            );
        }
    }

    #[test]
    fn circular_target_draws_its_circle() {
        let motion = TargetMotion::Circular {
            center: Some(Point2::new(6.0, 2.0)),
            radius: 1.0,
            rate: 0.5,
            phase: std::f64::consts::FRAC_PI_2,
        };
        let sc = paper(); // target (6, 3): the circle's point at t = 0
        assert_eq!(
            motion.initial_position(&sc.target),
            Point2::new(6.0 + std::f64::consts::FRAC_PI_2.cos(), 3.0)
        );
        let r = simulate_real(&sc, &moving(motion, true), &sc.controller, 0, 0, 1);
        let h = r.history.unwrap();
        assert_eq!(r.target_path.len(), 2 * h.t.len());
        for (w, t) in r.target_path.chunks(2).zip(&h.t) {
            assert!(((w[0] - 6.0).hypot(w[1] - 2.0) - 1.0).abs() < 1e-12);
            assert!((w[1] - 2.0 - (0.5 * t + std::f64::consts::FRAC_PI_2).sin()).abs() < 1e-12);
        }
        // The recorded world pose sees the target where the landmark chart says it is.
        for k in (0..h.t.len()).step_by(97) {
            let pose = Vector3::new(h.pose[3 * k], h.pose[3 * k + 1], h.pose[3 * k + 2]);
            let p_w = Point2::new(r.target_path[2 * k], r.target_path[2 * k + 1]);
            let p = landmark_map_xyt(&pose, &p_w);
            assert!(
                (p.x - h.landmark[2 * k]).abs() < 1e-9
                    && (p.y - h.landmark[2 * k + 1]).abs() < 1e-9
            );
        }
    }

    #[test]
    fn bad_target_motion_names_the_field() {
        let bad = [
            (
                TargetMotion::Linear {
                    velocity: Vector2::new(f64::NAN, 0.0),
                },
                "target_motion.velocity[0]",
            ),
            (
                TargetMotion::Circular {
                    center: None,
                    radius: 0.0,
                    rate: 1.0,
                    phase: 0.0,
                },
                "target_motion.radius",
            ),
            (
                TargetMotion::Circular {
                    center: None,
                    radius: 1.0,
                    rate: f64::INFINITY,
                    phase: 0.0,
                },
                "target_motion.rate",
            ),
            (
                TargetMotion::Circular {
                    center: Some(Point2::new(0.0, f64::NAN)),
                    radius: 1.0,
                    rate: 1.0,
                    phase: 0.0,
                },
                "target_motion.center[1]",
            ),
        ];
        for (m, name) in bad {
            match moving(m, false).validate() {
                Err(EvsError::InvalidParameter { name: got, .. }) => assert_eq!(got, name),
                other => panic!("{m:?}: {other:?}"),
            }
        }
    }

    fn ibvs(assumed: f64, at: InteractionAt) -> Realism {
        let b = Baseline {
            target_size: 0.5,
            assumed_size: assumed,
            size_noise: 0.0,
            interaction: at,
        };
        Realism {
            baseline: Some(b),
            ..Realism::default()
        }
    }

    #[test]
    fn noiseless_baseline_converges_to_the_goal() {
        let sc = paper();
        let goal = ibvs_desired(sc.controller.desired(), 1.0);
        for at in [InteractionAt::Current, InteractionAt::Desired] {
            let r = simulate_real(&sc, &ibvs(0.5, at), &sc.controller, 0, 0, 1);
            assert_eq!(r.outcome.status, Status::Converged, "{at:?}");
            let m = &r.measured[r.measured.len() - 2..];
            assert!(
                (m[0] - goal[0]).abs() < 1e-3 && (m[1] - goal[1]).abs() < 1e-3,
                "{at:?}: {m:?}"
            ); // e⁻¹⁰ of the start after 10 s
            assert!(r.outcome.final_error.norm() < 1e-3);
        }
        // With L at the current features the estimated features decay as exp(−K t) up to the
        // O(dt) of the held control: after 1 s the error is e⁻¹ of the start.
        let r = simulate_real(
            &sc,
            &ibvs(0.5, InteractionAt::Current),
            &sc.controller,
            0,
            0,
            1,
        );
        let (m0, m1) = (
            Vector2::new(r.measured[0], r.measured[1]),
            Vector2::new(r.measured[200], r.measured[201]),
        );
        let ratio = (m1 - goal).norm() / (m0 - goal).norm();
        assert!((ratio - (-1.0f64).exp()).abs() < 0.01, "{ratio}");
    }

    #[test]
    fn a_size_error_biases_the_baseline_and_not_evs() {
        // D̂ = 1.2 D reads Ẑ = 1.2 Z: the baseline stops where Ẑ = Z*, i.e. at Z = Z* / 1.2.
        let sc = paper();
        let b = simulate_real(
            &sc,
            &ibvs(0.6, InteractionAt::Current),
            &sc.controller,
            0,
            0,
            1,
        )
        .outcome;
        assert_eq!(b.status, Status::NotConverged);
        assert!(
            (b.final_features[1] - 2.0 / 1.2).abs() < 1e-4 && b.final_features[0].abs() < 1e-4,
            "{}",
            b.final_features
        );
        let evs = simulate_real(&sc, &Realism::default(), &sc.controller, 0, 0, 1).outcome;
        assert_eq!(evs.status, Status::Converged);
        assert!((evs.final_features[1] - 2.0).abs() < 1e-3);
    }

    #[test]
    fn the_baseline_sees_the_same_pixel_noise() {
        // Same (seed, index): the first bearing reading is the same for both laws.
        let sc = paper();
        let cam = Camera {
            pixel_noise: 3.0,
            ..Camera::default()
        };
        // The robot held still (no reading reaches the law), so both see the same target.
        let still = Some(Timing {
            steps_per_sample: 1,
            latency: 5000,
        });
        let mut noisy = ibvs(0.5, InteractionAt::Current);
        noisy.baseline.as_mut().unwrap().size_noise = 1.0;
        let a = simulate_real(
            &sc,
            &Realism {
                camera: cam,
                timing: still,
                ..Realism::default()
            },
            &sc.controller,
            9,
            4,
            1,
        );
        let b = simulate_real(
            &sc,
            &Realism {
                camera: cam,
                timing: still,
                ..noisy
            },
            &sc.controller,
            9,
            4,
            1,
        );
        let gammas = |m: &[f64]| m.chunks(2).map(|r| r[0]).collect::<Vec<_>>();
        assert_eq!(gammas(&a.measured), gammas(&b.measured));
        assert!(a.measured[0] != 0.5);
    }

    #[test]
    fn cancellable_realistic_run_stops_on_the_flag_and_otherwise_matches() {
        let real = Realism {
            camera: Camera {
                pixel_noise: 1.0,
                ..Camera::default()
            },
            ..Realism::default()
        };
        let sc = paper();
        let flag = AtomicBool::new(false);
        let r = simulate_real_cancellable(&sc, &real, &sc.controller, 3, 1, 5, &flag).unwrap();
        let plain = simulate_real(&sc, &real, &sc.controller, 3, 1, 5);
        assert_eq!(format!("{r:?}"), format!("{plain:?}"));
        flag.store(true, Ordering::Relaxed);
        let r = simulate_real_cancellable(&sc, &real, &sc.controller, 3, 1, 5, &flag);
        assert!(matches!(r, Err(EvsError::Cancelled)), "{r:?}");
        // 10⁹ steps: the flag is read inside the run.
        let long = Scenario::new(
            Point2::new(6.0, 3.0),
            Vector3::zeros(),
            sc.controller,
            0.01,
            1e7,
            1e-3,
            0.0,
        )
        .unwrap();
        let r = crate::batch::cancel_mid_run(|f| {
            simulate_real_cancellable(&long, &real, &long.controller, 0, 0, 1_000_000, f)
        });
        assert!(matches!(r, Err(EvsError::Cancelled)), "{r:?}");
    }
}
