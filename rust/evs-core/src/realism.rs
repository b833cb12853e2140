//! The closed loop under real conditions: sensors with noise, pixels, a field of view and
//! sonar physics ([`crate::sensors`]); a controller with its own calibration; a digital
//! controller (sampling period, zero-order hold, latency); actuator limits.
//!
//! The plant is the same unicycle in the landmark chart as [`crate::simulation`], integrated
//! by RK4 at `dt`, now with the control held constant between controller samples. Noise is
//! drawn per trajectory from a PCG generator seeded by `(seed, index)`, so a trajectory's
//! result depends only on its own inputs, never on threads or chunking, and zero noise adds
//! exactly nothing.

use crate::batch::{BatchGains, BatchOptions, gain_rows, validate_poses};
use crate::controller::{Controller, Gain};
use crate::error::{EvsError, Result, positive};
use crate::feature::{Features, feature_map};
use crate::integrator::rk4_step;
use crate::sensors::{Calibration, Camera, Sonar, controller_features};
use crate::simulation::{LoopState, Outcome, OutcomeTracker, RANGE_FLOOR, Scenario, Status, Trajectory};
use nalgebra::{Matrix2, Point2, Vector2, Vector3, Vector4};
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64Mcg;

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
        Actuator { v_max: f64::INFINITY, w_max: f64::INFINITY, mode: Saturation::Clamp }
    }
}

impl Actuator {
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [("actuator.v_max", self.v_max), ("actuator.w_max", self.w_max)] {
            if !(v > 0.0) {
                return Err(EvsError::invalid(name, v, "must be > 0 (inf for no limit)"));
            }
        }
        Ok(())
    }

    /// `u` within the limits.
    pub fn apply(&self, u: Vector2<f64>) -> Vector2<f64> {
        match self.mode {
            Saturation::Clamp => Vector2::new(u[0].clamp(-self.v_max, self.v_max), u[1].clamp(-self.w_max, self.w_max)),
            Saturation::Scale => {
                let f = (self.v_max / u[0].abs()).min(self.w_max / u[1].abs()).min(1.0);
                // The product can round one ulp past the limit; the clamp removes only that.
                Vector2::new((u[0] * f).clamp(-self.v_max, self.v_max), (u[1] * f).clamp(-self.w_max, self.w_max))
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
        if !(period.is_finite() && period > 0.0) {
            return Err(EvsError::invalid("timing.control_period", period, "must be finite and > 0"));
        }
        positive("dt", dt)?;
        let m = (period / dt).round();
        if m < 1.0 || (m * dt - period).abs() > 1e-9 * period.max(dt) {
            return Err(EvsError::invalid(
                "timing.control_period",
                period,
                format!("must be a whole multiple (>= 1) of the plant step dt = {dt:?}"),
            ));
        }
        Ok(Timing { steps_per_sample: m as usize, latency })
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
}

impl Realism {
    pub fn validate(&self) -> Result<()> {
        self.camera.validate()?;
        self.sonar.validate()?;
        self.calibration.validate()?;
        self.actuator.validate()
    }

    fn timing(&self) -> Timing {
        self.timing.unwrap_or(Timing { steps_per_sample: 1, latency: 0 })
    }
}

/// The noise generator of trajectory `index` of a sweep seeded with `seed`.
pub fn trajectory_rng(seed: u64, index: u64) -> Pcg64Mcg {
    // SplitMix64 of the pair gives well-separated 64-bit seeds for neighbouring indices.
    let mut z = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ index.wrapping_add(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    Pcg64Mcg::seed_from_u64(z ^ (z >> 31))
}

/// One realistic closed loop. `record_every = 0` keeps no history (sweeps); otherwise every
/// `record_every`-th sample and the last are recorded in the returned trajectory, whose
/// `s` rows are the true features (the controller's readings are in `measured`).
pub fn simulate_real(sc: &Scenario, real: &Realism, controller: &Controller, seed: u64, index: u64, record_every: usize) -> RealRun {
    let timing = real.timing();
    let mut rng = trajectory_rng(seed, index);
    let mut tracker = OutcomeTracker::new(sc);
    let mut q = sc.initial_state();
    let mut history = (record_every > 0).then(|| Trajectory {
        t: Vec::new(),
        pose: Vec::new(),
        s: Vec::new(),
        u: Vec::new(),
        landmark: Vec::new(),
        outcome: tracker.clone().finish(None),
    });
    let mut measured_rows = Vec::new();
    // Readings waiting out the latency, oldest first; the last valid range for dropouts.
    // A latency longer than the run never delivers a reading: no need to hold more than that.
    let samples = sc.steps / timing.steps_per_sample + 1;
    let mut pipeline: std::collections::VecDeque<Features> = std::collections::VecDeque::with_capacity(timing.latency.min(samples) + 1);
    let mut last_tof: Option<f64> = None;
    let mut u = Vector2::zeros();
    let mut measured = Vector2::repeat(f64::NAN);
    let mut stopped = None;
    let lambda = controller.focal_length();
    for k in 0..=sc.steps {
        // The truth at this sample.
        let p = Point2::new(q[0], q[1]);
        let s_true = match truth(sc, &p) {
            Ok(s) => s,
            Err(status) => {
                stopped = Some(status);
                break;
            }
        };
        if k % timing.steps_per_sample == 0 {
            // Noise is drawn at every controller sample, used or not, so that the stream
            // does not depend on what the sensors saw.
            let (zc, zs): (f64, f64) = (rng.sample(StandardNormal), rng.sample(StandardNormal));
            let Some(pixel) = real.camera.read(&p, zc) else {
                stopped = Some(Status::TargetLost);
                break;
            };
            // No echo (between beams, out of range): hold the last range.
            let tof = real.sonar.read(&p, zs).or(last_tof);
            let Some(tof) = tof else {
                stopped = Some(Status::TargetLost);
                break;
            };
            last_tof = Some(tof);
            let Some(s_hat) = controller_features(pixel, tof, lambda, &real.camera, &real.sonar, &real.calibration) else {
                stopped = Some(Status::TargetLost);
                break;
            };
            measured = s_hat;
            if timing.latency < samples {
                pipeline.push_back(s_hat);
            }
            u = if pipeline.len() > timing.latency {
                let s_used = pipeline.pop_front().expect("non-empty");
                if !(s_used[1] > 0.0) {
                    stopped = Some(Status::Collision);
                    break;
                }
                real.actuator.apply(controller.step_unchecked(&s_used))
            } else {
                Vector2::zeros() // nothing to act on yet: stand still
            };
            if !(u[0].is_finite() && u[1].is_finite()) {
                stopped = Some(Status::NumericalFailure);
                break;
            }
        }
        let t = k as f64 * sc.dt;
        let pose = sc.world_pose(&q);
        tracker.record(t, &pose, q[3], &s_true, &u);
        if let Some(h) = history.as_mut() {
            if k % record_every == 0 || k == sc.steps {
                h.t.push(t);
                h.pose.extend_from_slice(pose.as_slice());
                h.s.extend_from_slice(s_true.as_slice());
                h.u.extend_from_slice(u.as_slice());
                h.landmark.extend_from_slice(&[p.x, p.y]);
                measured_rows.extend_from_slice(measured.as_slice());
            }
        }
        if k == sc.steps {
            break;
        }
        // The plant under the held control: the unicycle needs no features, so no domain.
        let held = u;
        let next = rk4_step(|x: &LoopState| Ok::<_, ()>(plant_rate(x, &held)), &q, sc.dt).expect("infallible");
        if !next.iter().all(|v| v.is_finite()) {
            stopped = Some(Status::NumericalFailure);
            break;
        }
        q = next;
    }
    let outcome = tracker.finish(stopped);
    if let Some(h) = history.as_mut() {
        h.outcome = outcome;
    }
    RealRun { outcome, history, measured: measured_rows }
}

/// The result of [`simulate_real`].
#[derive(Debug, Clone)]
pub struct RealRun {
    pub outcome: Outcome,
    pub history: Option<Trajectory>,
    /// The controller's latest readings `[γ̂, δ̂]` at each recorded sample (row-major).
    pub measured: Vec<f64>,
}

/// The true features at body-frame point `p`, or why the loop cannot go on.
fn truth(sc: &Scenario, p: &Point2<f64>) -> std::result::Result<Features, Status> {
    if !(p.x.is_finite() && p.y.is_finite()) {
        return Err(Status::NumericalFailure);
    }
    if p.x <= 0.0 {
        return Err(Status::TargetLost);
    }
    let s = feature_map(p, sc.controller.focal_length());
    if s[1] <= sc.min_range.max(RANGE_FLOOR) {
        return Err(Status::Collision);
    }
    Ok(s)
}

/// The loop state's rate under a constant control: `ṗ = J_ℓ M u`, `θ̇ = u₂`, `|u₁|`.
#[inline]
fn plant_rate(q: &LoopState, u: &Vector2<f64>) -> LoopState {
    Vector4::new(-u[0] + q[1] * u[1], -q[0] * u[1], u[1], u[0].abs())
}

/// Realistic loops for a batch, as [`crate::batch::simulate_batch`] (same inputs, same
/// outcomes), one trajectory per rayon task. Row `i` draws its noise from
/// `trajectory_rng(seed, first_index + i)`, so chunks of a sweep reproduce the whole.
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
    use std::sync::atomic::Ordering;
    real.validate()?;
    let n = validate_poses(poses)?;
    let k = gain_rows(sc, gains, n)?;
    let run = || -> Result<Vec<Outcome>> {
        (0..n)
            .into_par_iter()
            .with_min_len(16)
            .map(|i| {
                if opts.cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                    return Err(EvsError::Cancelled);
                }
                let pose = Vector3::new(poses[3 * i], poses[3 * i + 1], poses[3 * i + 2]);
                let g = Gain::new(Matrix2::new(k[i][0], k[i][1], k[i][2], k[i][3]))?;
                let controller = Controller::new(sc.controller.focal_length(), g, *sc.controller.desired())?;
                let row = Scenario { initial_pose: pose, controller, ..*sc };
                let out = simulate_real(&row, real, &controller, seed, first_index + i as u64, 0).outcome;
                if let Some(c) = opts.completed {
                    c.fetch_add(1, Ordering::Relaxed);
                }
                Ok(out)
            })
            .collect()
    };
    match opts.threads {
        None => run(),
        Some(t) => rayon::ThreadPoolBuilder::new()
            .num_threads(t.max(1))
            .build()
            .map_err(|e| EvsError::invalid("workers", t, e.to_string()))?
            .install(run),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::Gain;
    use crate::simulation::simulate;

    fn paper() -> Scenario {
        let c = Controller::new(1.0, Gain::diagonal(1.0, 1.0).unwrap(), Vector2::new(0.0, 2.0)).unwrap();
        Scenario::new(Point2::new(6.0, 3.0), Vector3::zeros(), c, 0.01, 10.0, 1e-3, 0.0).unwrap()
    }

    fn run(real: &Realism, seed: u64) -> RealRun {
        let sc = paper();
        simulate_real(&sc, real, &sc.controller, seed, 0, 1)
    }

    #[test]
    fn ideal_digital_loop_tracks_the_continuous_one() {
        // Perfect sensors sampled at every step: the law held over one RK4 step instead of
        // re-evaluated at its stages, an O(dt) difference that vanishes as dt → 0.
        let sc = paper();
        let cont = simulate(&sc).outcome;
        let dig = run(&Realism::default(), 0).outcome;
        assert_eq!(dig.status, Status::Converged);
        assert!((dig.final_pose - cont.final_pose).norm() < 1e-2, "{} vs {}", dig.final_pose, cont.final_pose);
    }

    #[test]
    fn zero_noise_is_exactly_noiseless() {
        let quiet = Realism { camera: Camera { pixel_noise: 0.0, ..Camera::default() }, ..Realism::default() };
        let a = run(&quiet, 1).history.unwrap();
        let b = run(&Realism::default(), 99).history.unwrap();
        assert_eq!(a.pose, b.pose);
        assert_eq!(a.u, b.u);
    }

    #[test]
    fn zero_order_hold_and_latency() {
        let sc = paper();
        let zoh = Realism { timing: Some(Timing { steps_per_sample: 5, latency: 0 }), ..Realism::default() };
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
        let late = Realism { timing: Some(Timing { steps_per_sample: 5, latency: 3 }), ..Realism::default() };
        let r = simulate_real(&sc, &late, &sc.controller, 0, 0, 1);
        let (h, m) = (r.history.unwrap(), r.measured);
        assert!(h.u[..2 * 15].iter().all(|&v| v == 0.0));
        for j in 3..20 {
            let k = 5 * j;
            let s = Vector2::new(m[2 * (k - 15)], m[2 * (k - 15) + 1]);
            assert_eq!(&h.u[2 * k..2 * k + 2], sc.controller.step_unchecked(&s).as_slice(), "sample {k}");
        }
    }

    #[test]
    fn saturation_modes() {
        let clamp = Actuator { v_max: 1.0, w_max: 0.5, mode: Saturation::Clamp };
        assert_eq!(clamp.apply(Vector2::new(3.0, -0.2)), Vector2::new(1.0, -0.2));
        assert_eq!(clamp.apply(Vector2::new(-3.0, 2.0)), Vector2::new(-1.0, 0.5));
        let scale = Actuator { mode: Saturation::Scale, ..clamp };
        // 2.34 · (0.3 / 2.34) rounds to 0.30000000000000004 without the final clamp.
        let tight = Actuator { v_max: 0.3, w_max: f64::INFINITY, mode: Saturation::Scale };
        assert_eq!(tight.apply(Vector2::new(2.34, 0.0))[0], 0.3);
        let u = scale.apply(Vector2::new(3.0, -0.2));
        assert!((u - Vector2::new(1.0, -0.2 / 3.0)).norm() < 1e-15);
        let u = scale.apply(Vector2::new(0.5, 2.0)); // ω binds: factor 1/4
        assert!((u - Vector2::new(0.125, 0.5)).norm() < 1e-15);
        assert_eq!(scale.apply(Vector2::new(0.5, 0.1)), Vector2::new(0.5, 0.1));
        // In the loop: the applied control never exceeds the limits.
        let real = Realism { actuator: clamp, ..Realism::default() };
        let h = run(&real, 0).history.unwrap();
        assert!(h.u.chunks(2).all(|u| u[0].abs() <= 1.0 && u[1].abs() <= 0.5));
        assert!(h.u.chunks(2).any(|u| u[0].abs() == 1.0));
    }

    #[test]
    fn pixel_noise_has_the_stated_spread() {
        // Hold the robot still (huge latency): the readings are the truth plus noise.
        let cam = Camera { pixel_noise: 3.0, ..Camera::default() };
        let real = Realism { camera: cam, timing: Some(Timing { steps_per_sample: 1, latency: 5000 }), ..Realism::default() };
        let r = run(&real, 7);
        let px: Vec<f64> = r.measured.chunks(2).map(|s| s[0] * cam.focal_px() - 300.0).collect();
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
        let real = Realism { camera: Camera { fov: Some(40f64.to_radians()), ..Camera::default() }, ..Realism::default() };
        let r = run(&real, 0);
        assert_eq!(r.outcome.status, Status::TargetLost);
        assert_eq!(r.outcome.samples, 0);
        let wide = Realism { camera: Camera { fov: Some(60f64.to_radians()), ..Camera::default() }, ..Realism::default() };
        assert_eq!(run(&wide, 0).outcome.status, Status::Converged);
    }

    #[test]
    fn batch_rows_equal_single_runs_whatever_the_threads() {
        let sc = paper();
        let real = Realism {
            camera: Camera { pixel_noise: 2.0, quantize: true, fov: Some(100f64.to_radians()), ..Camera::default() },
            sonar: Sonar { range_noise: 0.02, range_resolution: 0.005, ..Sonar::default() },
            timing: Some(Timing { steps_per_sample: 2, latency: 1 }),
            ..Realism::default()
        };
        let poses: Vec<f64> = (0..40).flat_map(|i| [0.1 * i as f64, -0.05 * i as f64, 0.01 * i as f64]).collect();
        let gains: Vec<f64> = (0..40).flat_map(|i| [0.5 + 0.05 * i as f64, 1.0]).collect();
        let one = BatchOptions { threads: Some(1), ..Default::default() };
        let two = BatchOptions { threads: Some(2), ..Default::default() };
        let a = simulate_batch_real(&sc, &real, &poses, BatchGains::Diagonal(&gains), 3, 100, &one).unwrap();
        let b = simulate_batch_real(&sc, &real, &poses, BatchGains::Diagonal(&gains), 3, 100, &two).unwrap();
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        // Row i of the batch is trajectory 100 + i: a chunk starting at row 10 reproduces it.
        let tail = simulate_batch_real(&sc, &real, &poses[30..], BatchGains::Diagonal(&gains[20..]), 3, 110, &one).unwrap();
        assert_eq!(format!("{:?}", &a[10..]), format!("{tail:?}"));
        let c = Controller::new(1.0, Gain::diagonal(gains[14], gains[15]).unwrap(), Vector2::new(0.0, 2.0)).unwrap();
        let row = Scenario { initial_pose: Vector3::new(poses[21], poses[22], poses[23]), controller: c, ..sc };
        let single = simulate_real(&row, &real, &c, 3, 107, 0).outcome;
        assert_eq!(format!("{:?}", a[7]), format!("{single:?}"));
    }

    #[test]
    fn seeds_are_per_trajectory() {
        let real = Realism { camera: Camera { pixel_noise: 1.0, ..Camera::default() }, ..Realism::default() };
        let sc = paper();
        let a = simulate_real(&sc, &real, &sc.controller, 5, 17, 0).outcome;
        let b = simulate_real(&sc, &real, &sc.controller, 5, 17, 0).outcome;
        let c = simulate_real(&sc, &real, &sc.controller, 5, 18, 0).outcome;
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        assert_ne!(a.final_pose, c.final_pose);
    }
}
