//! The closed loop of any stack under real conditions, as [`crate::realism`] is for the
//! paper's 2×2 loop: real sensors ([`super::measure`]), a controller with its own calibration
//! (focal length, principal point, sonar, the mount), a digital controller ([`Timing`]:
//! period, zero-order hold, latency in samples) and actuator limits per input
//! ([`StackActuator`]).
//!
//! The plant is the stack's landmark chart of [`super::simulate`], integrated by RK4 at `dt`
//! with the control held between controller samples. At each sample the controller reads
//! every sensor, turns the readings into its feature estimate `ŝ` and, `latency` samples
//! later, places the landmarks from `ŝ` through its believed mounts and evaluates the law
//! `u = Ĵ⁽⁻¹⁾ K (s* − ŝ)` with `Ĵ = J(p̂)` (eqs. 11, 13, 15): it never sees the truth. The
//! outcome is judged on the TRUE features by the ideal stack loop's rules (statuses, the
//! convergence test, [`MAX_CONTROL`] on the applied control, a cancel poll every
//! [`CANCEL_POLL_STEPS`] steps).
//!
//! Noise: trajectory `index` of a sweep seeded `seed` draws from
//! [`trajectory_rng`]`(seed, index)`, at every controller sample, one standard normal per
//! feature per sensor in sensor order, whether the sensor uses it or not; so results do not
//! depend on threads or chunking, zero noise adds exactly nothing, and the stack
//! `[Bearing, Range]` on a unicycle draws what the 2×2 loop draws (its camera, then its
//! sonar): the same run to round-off, proven in `tests::paper_stack_equals_the_2x2_real_loop`.
//!
//! **In lanes.** Where the stack SIMD engine holds the scenario (at most 12 features, 6
//! inputs, 12 landmarks, no barrier) and no landmark moves, the plant, the truth and the
//! outcome run in SIMD lanes and each trajectory's controller sample is the same scalar code
//! as here, with its own noise streams: [`simulate_stack_real`] is one lane, so every row of
//! [`simulate_stack_real_batch`] equals it bit for bit (design: `docs/dev/stack-real-lanes.md`).
//!
//! A camera that cannot see its landmark ends the run (`TargetLost`); a range with no reading
//! (out of reach, between beams) holds its last one, and `TargetLost` if it never had one.
//! A range estimate `≤ 0` reaching the law is a `Collision` (as the 2×2 loop).
//!
//! **The vision-only baseline** ([`StackRealism::baseline`], [`crate::baseline`] on any
//! stack). Each camera measures its landmark's apparent width `w = f_px D / Z + σ_w z` (`Z`
//! along its optical axis; one draw per camera per sample from [`stream_rng`]`(seed, index,
//! 1)`, so the pixel and range noise stay those of the EVS loop) and the controller estimates
//! `Ẑ = f̂_px D̂ / w`. It reads no range: every landmark is placed on its first camera's ray at
//! that camera's `Ẑ` (`Placement::RayAtApparentSize`), and a range's feature is replaced by
//! its landmark's `Ẑ`, its goal by the depth `Z*` of the landmark the EVS controller would
//! place from `s*` (the ray of `s*` cut by the sphere `δ*`). The law is
//! `u = Ĵ_b⁽⁻¹⁾ K (s_b* − ŝ_b)`, `Ĵ_b` the believed stack's rows with every replaced row the
//! depth's `∂Z/∂u`, at the current estimate's landmarks or the goal's ([`InteractionAt`]).
//! For `[Bearing, Range]` on a unicycle `s_b = (γ, Z)`, `s_b* = (γ*, δ* λ / η*)` and `Ĵ_b` is
//! [`crate::baseline::ibvs_interaction_matrix`]: the 2×2 `law = "ibvs"` loop, to round-off
//! (`tests::baseline::the_paper_stack_under_the_baseline_is_the_2x2_ibvs_loop`).

use super::batch::{StackGains, row_controllers, validate_rows};
use super::composition::{JacobianScratch, Stack};
use super::inversion::{LawScratch, StackController};
use super::measure::{Placement, SensorRealism, depth_along_axis, placements, reconstruct};
use super::sensor::Mount;
use super::simulate::{Chart, Eval, StackOutcome, StackScenario, StackTrajectory, Tracker};
use super::small::MAX_INPUTS;
use super::{Space, check_pose};
use crate::baseline::{Baseline, InteractionAt};
use crate::batch::BatchOptions;
use crate::error::{EvsError, Result};
use crate::realism::{Actuator, Saturation, Timing, stream_rng, trajectory_rng};
use crate::simulation::{CANCEL_POLL_STEPS, MAX_CONTROL, Status};
use nalgebra::{DMatrix, DVector, Vector3};
use rand::RngExt;
use rand_distr::StandardNormal;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};

/// Actuator limits `|u_i| ≤ limits[i]` (in each input's units; `∞`: none).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StackActuator {
    /// One limit per input, or empty for no limits.
    pub limits: Vec<f64>,
    pub mode: Saturation,
}

impl StackActuator {
    /// The 2×2 loop's limits `(v_max, ω_max)` for a two-input robot.
    pub fn from_actuator(a: &Actuator) -> StackActuator {
        StackActuator {
            limits: vec![a.v_max, a.w_max],
            mode: a.mode,
        }
    }

    pub fn validate(&self, inputs: usize) -> Result<()> {
        if !self.limits.is_empty() && self.limits.len() != inputs {
            return Err(EvsError::Shape {
                name: "actuator.limits",
                got: format!("{} values", self.limits.len()),
                expected: format!("{inputs} (one per input of the robot)"),
            });
        }
        for (i, l) in self.limits.iter().enumerate() {
            if !(*l > 0.0) {
                return Err(EvsError::invalid_field(
                    format!("actuator.limits[{i}]"),
                    *l,
                    "must be > 0 (inf for no limit)",
                ));
            }
        }
        Ok(())
    }

    /// `u` within the limits: each input clipped (`Clamp`), or all scaled by the one factor
    /// that brings the worst within its limit (`Scale`, keeping the direction), as
    /// [`Actuator::apply`] for two inputs, to the bit.
    pub fn apply(&self, u: &mut [f64]) {
        if self.limits.is_empty() {
            return;
        }
        if self.mode == Saturation::Scale {
            let f = u
                .iter()
                .zip(&self.limits)
                .map(|(u, l)| l / u.abs())
                .reduce(f64::min)
                .unwrap_or(1.0)
                .min(1.0);
            u.iter_mut().for_each(|x| *x *= f);
        }
        // After a scale, the product can round one ulp past the limit; the clamp removes that.
        for (x, l) in u.iter_mut().zip(&self.limits) {
            *x = x.clamp(-l, *l);
        }
    }
}

/// How a landmark moves in the world frame; `w₀` is the stack's landmark, its position at
/// `t = 0` (a circle with an explicit centre starts at the circle's point at `t = 0`).
/// The 3-D form of [`crate::realism::TargetMotion`] (the same arithmetic in `x, y`); a circle
/// lies in the horizontal plane of its centre.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum LandmarkMotion {
    /// `w(t) = w₀`.
    #[default]
    Static,
    /// `w(t) = w₀ + v t`, m/s (planar stacks: `v_z` is ignored).
    Linear { velocity: Vector3<f64> },
    /// `w(t) = c + ρ (cos(ω t + φ₀), sin(ω t + φ₀), 0)`; `center = None`: the circle through
    /// `w₀` at `t = 0`, `c = w₀ − ρ (cos φ₀, sin φ₀, 0)`.
    Circular {
        center: Option<Vector3<f64>>,
        radius: f64,
        rate: f64,
        phase: f64,
    },
}

impl LandmarkMotion {
    /// The 2×2 loop's target motion as a landmark motion.
    pub fn from_target(m: &crate::realism::TargetMotion) -> LandmarkMotion {
        use crate::realism::TargetMotion as T;
        match *m {
            T::Static => LandmarkMotion::Static,
            T::Linear { velocity } => LandmarkMotion::Linear {
                velocity: Vector3::new(velocity.x, velocity.y, 0.0),
            },
            T::Circular {
                center,
                radius,
                rate,
                phase,
            } => LandmarkMotion::Circular {
                center: center.map(|c| Vector3::new(c.x, c.y, 0.0)),
                radius,
                rate,
                phase,
            },
        }
    }

    fn validate(&self, i: usize) -> Result<()> {
        let name = |f: &str| format!("landmark_motion[{i}].{f}");
        let finite = |f: String, x: f64| {
            if x.is_finite() {
                Ok(())
            } else {
                Err(EvsError::invalid_field(f, x, "must be finite"))
            }
        };
        match *self {
            LandmarkMotion::Static => Ok(()),
            LandmarkMotion::Linear { velocity } => {
                (0..3).try_for_each(|k| finite(name(&format!("velocity[{k}]")), velocity[k]))
            }
            LandmarkMotion::Circular {
                center,
                radius,
                rate,
                phase,
            } => {
                if let Some(c) = center {
                    (0..3).try_for_each(|k| finite(name(&format!("center[{k}]")), c[k]))?;
                }
                if !(radius.is_finite() && radius > 0.0) {
                    return Err(EvsError::invalid_field(
                        name("radius"),
                        radius,
                        "must be finite and > 0",
                    ));
                }
                finite(name("rate"), rate)?;
                finite(name("phase"), phase)
            }
        }
    }

    /// `w(t)`, m, world frame.
    #[inline]
    pub fn position(&self, t: f64, w0: &Vector3<f64>) -> Vector3<f64> {
        match *self {
            LandmarkMotion::Static => *w0,
            LandmarkMotion::Linear { velocity } => w0 + velocity * t,
            LandmarkMotion::Circular {
                center,
                radius,
                rate,
                phase,
            } => {
                let c = center
                    .unwrap_or_else(|| w0 - Vector3::new(phase.cos(), phase.sin(), 0.0) * radius);
                let (sin, cos) = (rate * t + phase).sin_cos();
                c + Vector3::new(cos, sin, 0.0) * radius
            }
        }
    }

    /// `ẇ(t)`, m/s, world frame.
    #[inline]
    pub fn velocity(&self, t: f64) -> Vector3<f64> {
        match *self {
            LandmarkMotion::Static => Vector3::zeros(),
            LandmarkMotion::Linear { velocity } => velocity,
            LandmarkMotion::Circular {
                radius,
                rate,
                phase,
                ..
            } => {
                let (sin, cos) = (rate * t + phase).sin_cos();
                Vector3::new(-sin, cos, 0.0) * (radius * rate)
            }
        }
    }
}

/// Everything that makes a stack's loop real. The default (exact sensors, a sample every
/// step, no limits) is the ideal digital loop.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StackRealism {
    /// One per sensor of the stack, in its order; empty: every sensor exact.
    pub sensors: Vec<SensorRealism>,
    /// `None`: a sample every plant step, no latency.
    pub timing: Option<Timing>,
    pub actuator: StackActuator,
    /// The pose whose landmark depths (directions) the controller assumes where its readings
    /// do not fix them ([`super::measure`]).
    pub desired_pose: Option<Vec<f64>>,
    /// How the landmarks move: none (static), one for every landmark, or one per landmark.
    pub landmark_motion: Vec<LandmarkMotion>,
    /// Feed-forward of the estimated landmark-induced feature rate (as
    /// [`crate::realism::simulate_real`]): `u_k = Ĵ⁽⁻¹⁾ (K (s* − ŝ_k) − ŝ̇_L)`,
    /// `ŝ̇_L = (ŝ_k − ŝ_{k−1}) / T − Ĵ u_{k−1}`.
    pub feedforward: bool,
    /// `Some`: the vision-only baseline law instead of EVS (module docs, "The vision-only
    /// baseline"): depth from each camera's apparent size, no range read.
    pub baseline: Option<Baseline>,
}

/// The vision-only baseline on a stack, as the controller prepares it (module docs).
struct BaselinePlan {
    model: Baseline,
    /// Per landmark: the first camera on it (sensor order), whose apparent size gives its depth.
    cameras: Vec<Option<usize>>,
    /// Every landmark seen by a camera on that camera's ray at its estimated depth (entry
    /// `k + l` of the estimate vector).
    plan: Vec<Placement>,
    /// `(feature row, landmark)` of every range: its feature is replaced by the landmark's
    /// estimated depth.
    replaced: Vec<(usize, usize)>,
    /// `s_b*`: `s*` with every replaced row the landmark's depth at the goal.
    goal: DVector<f64>,
    /// `Ĵ_b` at the goal's landmarks (`InteractionAt::Desired`).
    goal_j: DMatrix<f64>,
}

/// A realism checked against its stack, with what the controller derives from it once.
struct Prepared {
    sensors: Vec<SensorRealism>,
    /// The stack with the believed mounts: the controller's model, where it evaluates `Ĵ`.
    believed: Stack,
    mounts: Vec<Mount>,
    plan: Vec<Placement>,
    timing: Timing,
    actuator: StackActuator,
    /// One per landmark, empty if none moves.
    motion: Vec<LandmarkMotion>,
    feedforward: bool,
    baseline: Option<BaselinePlan>,
}

impl StackRealism {
    /// Checks the realism against `stack`, naming the sensor and the field.
    pub fn validate(&self, stack: &Stack) -> Result<()> {
        self.prepare(stack).map(|_| ())
    }

    fn prepare(&self, stack: &Stack) -> Result<Prepared> {
        let n = stack.sensors().len();
        let sensors = if self.sensors.is_empty() {
            vec![SensorRealism::default(); n]
        } else if self.sensors.len() == n {
            self.sensors.clone()
        } else {
            return Err(EvsError::Shape {
                name: "realism.sensors",
                got: format!("{} sensor realisms", self.sensors.len()),
                expected: format!("{n} (one per sensor of the stack) or none"),
            });
        };
        for (i, (r, s)) in sensors.iter().zip(stack.sensors()).enumerate() {
            r.validate(i, s, stack.space())?;
        }
        self.actuator.validate(stack.inputs())?;
        let timing = self.timing.unwrap_or(Timing {
            steps_per_sample: 1,
            latency: 0,
        });
        if timing.steps_per_sample == 0 {
            return Err(EvsError::invalid(
                "timing.steps_per_sample",
                0usize,
                "must be >= 1",
            ));
        }
        if let Some(p) = &self.desired_pose {
            check_pose("realism.desired_pose", stack.space(), p)?;
        }
        let mounts: Vec<Mount> = sensors
            .iter()
            .zip(stack.sensors())
            .map(|(r, s)| r.believed_mount(s))
            .collect();
        let believed_sensors = stack
            .sensors()
            .iter()
            .zip(&mounts)
            .map(|(s, m)| s.with_mount(*m))
            .collect();
        let landmarks = stack.landmarks().iter().map(|w| [w.x, w.y, w.z]).collect();
        let believed = Stack::new(stack.robot().clone(), landmarks, believed_sensors)?;
        let calibrations: Vec<_> = sensors.iter().map(|r| r.calibration).collect();
        let plan = placements(stack, &mounts, &calibrations, self.desired_pose.as_deref())?;
        let l = stack.landmarks().len();
        let motion = match self.landmark_motion.len() {
            0 => vec![],
            1 => vec![self.landmark_motion[0]; l],
            n if n == l => self.landmark_motion.clone(),
            n => {
                return Err(EvsError::Shape {
                    name: "landmark_motion",
                    got: format!("{n} motions"),
                    expected: format!("1 (every landmark) or {l} (one per landmark)"),
                });
            }
        };
        for (i, m) in motion.iter().enumerate() {
            m.validate(i)?;
        }
        let motion = if motion.iter().all(|m| *m == LandmarkMotion::Static) {
            vec![]
        } else {
            motion
        };
        let baseline = self
            .baseline
            .map(|b| baseline_plan(stack, &b, &plan))
            .transpose()?;
        Ok(Prepared {
            sensors,
            believed,
            mounts,
            plan,
            timing,
            actuator: self.actuator.clone(),
            motion,
            feedforward: self.feedforward,
            baseline,
        })
    }

    /// `Ok` if this realism runs the scenario `sc` ([`StackRealism::validate`] against its
    /// stack, and what depends on its controller: the baseline's goal and law); the error
    /// [`simulate_stack_real`] would return.
    pub fn validate_for(&self, sc: &StackScenario) -> Result<()> {
        self.prepare_for(sc).map(|_| ())
    }

    /// [`StackRealism::prepare`] for the scenario `sc`, with the baseline's goal from its
    /// desired features.
    fn prepare_for(&self, sc: &StackScenario) -> Result<Prepared> {
        let mut prep = self.prepare(&sc.stack)?;
        if prep.baseline.is_some() {
            // The baseline is a law of its own: it evaluates its matrix where its `interaction`
            // says, and it is not filtered by the barrier.
            if sc.controller.barrier().is_some() {
                return Err(EvsError::invalid(
                    "law",
                    "barrier",
                    "the vision-only baseline and the barrier are two laws: choose one",
                ));
            }
            let at = sc.controller.interaction();
            if at != super::Interaction::Current {
                return Err(EvsError::invalid(
                    "interaction",
                    at.name(),
                    "the vision-only baseline takes its interaction from its own settings \
                     (baseline.interaction): leave the scenario's at \"current\"",
                ));
            }
            let goal = baseline_goal(&sc.stack, &prep, sc.controller.desired())?;
            if let Some(b) = prep.baseline.as_mut() {
                (b.goal, b.goal_j) = goal;
            }
        }
        Ok(prep)
    }
}

/// The baseline's plan for `stack` (module docs), refusing a stack without a camera and a
/// range on a landmark no camera sees.
fn baseline_plan(stack: &Stack, b: &Baseline, plan: &[Placement]) -> Result<BaselinePlan> {
    b.validate()?;
    let sensors = stack.sensors();
    let k = stack.features();
    let cameras: Vec<Option<usize>> = (0..stack.landmarks().len())
        .map(|l| {
            sensors
                .iter()
                .position(|s| s.landmark == l && s.model.is_camera())
        })
        .collect();
    if cameras.iter().all(Option::is_none) {
        return Err(EvsError::invalid_field(
            "baseline".to_string(),
            "a stack without a camera",
            "the vision-only baseline servoes camera features: give the stack a bearing or an \
             image point",
        ));
    }
    let mut replaced = Vec::new();
    for (i, s) in sensors.iter().enumerate() {
        if s.model.is_camera() {
            continue;
        }
        if cameras[s.landmark].is_none() {
            return Err(EvsError::invalid_field(
                format!("sensors[{i}]"),
                "a range on a landmark no camera sees",
                format!(
                    "the vision-only baseline reads no range and estimates landmark {}'s depth \
                     from a camera's apparent size: the landmark needs a camera",
                    s.landmark
                ),
            ));
        }
        replaced.push((stack.feature_offset(i), s.landmark));
    }
    let plan = cameras
        .iter()
        .zip(plan)
        .enumerate()
        .map(|(l, (c, p))| match c {
            Some(camera) => Placement::RayAtApparentSize {
                camera: *camera,
                slot: k + l,
            },
            None => *p,
        })
        .collect();
    Ok(BaselinePlan {
        model: *b,
        cameras,
        plan,
        replaced,
        goal: DVector::zeros(0),
        goal_j: DMatrix::zeros(0, 0),
    })
}

/// `(s_b*, Ĵ_b(p̂*))`: the EVS goal `s*` in the baseline's coordinates (module docs), each
/// landmark placed from `s*` as the EVS controller places it (its ray cut by its range's
/// sphere, or at the assumed depth), its depth along its camera's optical axis then `Z*`.
fn baseline_goal(
    stack: &Stack,
    prep: &Prepared,
    desired: &DVector<f64>,
) -> Result<(DVector<f64>, DMatrix<f64>)> {
    let b = prep.baseline.as_ref().expect("a baseline");
    let (k, l) = (stack.features(), stack.landmarks().len());
    let mut points = Vec::with_capacity(l);
    if !reconstruct(
        stack,
        &prep.mounts,
        &prep.plan,
        desired.as_slice(),
        &mut points,
    ) {
        return Err(EvsError::invalid(
            "desired",
            format!("{:?}", desired.as_slice()),
            "a camera's ray at the desired features misses its range's sphere: the baseline \
             cannot express the goal as a depth",
        ));
    }
    let mut extended = DVector::zeros(k + l);
    extended.rows_mut(0, k).copy_from(desired);
    for (l, c) in b.cameras.iter().enumerate() {
        if let Some(c) = *c {
            let m = &prep.mounts[c];
            let p_s = m.rotation().tr_mul(&(points[l] - m.translation()));
            extended[k + l] = depth_along_axis(&stack.sensors()[c].model, &p_s);
        }
    }
    let mut goal = desired.clone();
    for &(row, l) in &b.replaced {
        goal[row] = extended[k + l];
    }
    if !reconstruct(
        stack,
        &prep.mounts,
        &b.plan,
        extended.as_slice(),
        &mut points,
    ) {
        unreachable!("rays at a depth always place their landmark");
    }
    let mut j = DMatrix::zeros(k, stack.inputs());
    baseline_jacobian(
        &prep.believed,
        b,
        &points,
        &mut j,
        &mut JacobianScratch::new(stack),
    );
    Ok((goal, j))
}

/// `Ĵ_b` at the landmarks `points`: the believed stack's rows, every replaced range row the
/// row of its landmark's depth along its camera's optical axis ([`Stack::depth_row`]).
fn baseline_jacobian(
    believed: &Stack,
    b: &BaselinePlan,
    points: &[Vector3<f64>],
    j: &mut DMatrix<f64>,
    scratch: &mut JacobianScratch,
) {
    let mut s = DVector::zeros(believed.features());
    believed.evaluate_into(points, &mut s, Some((j, scratch)));
    fill_depth_rows(believed, b, points, j);
}

fn fill_depth_rows(
    believed: &Stack,
    b: &BaselinePlan,
    points: &[Vector3<f64>],
    j: &mut DMatrix<f64>,
) {
    let mut row = [0.0; MAX_INPUTS];
    for &(r, l) in &b.replaced {
        let camera = b.cameras[l].expect("checked by baseline_plan");
        believed.depth_row(camera, &points[l], &mut row);
        for c in 0..j.ncols() {
            j[(r, c)] = row[c];
        }
    }
}

/// The result of [`simulate_stack_real`]: the recorded history of the TRUE loop (its
/// `features` are the true `s`, its `condition` `cond Ĵ` of the law's latest evaluation) and
/// the controller's latest estimate `ŝ` at each recorded sample (`k` per row, NaN before the
/// first reading).
#[derive(Debug, Clone, PartialEq)]
pub struct StackRealRun {
    pub trajectory: StackTrajectory,
    pub measured: Vec<f64>,
}

/// One realistic closed loop of `sc` (its controller), trajectory `index` of a sweep seeded
/// `seed`, recording every `every`-th sample and the last (`every = 0`: only the outcome).
/// Errors if `real` does not fit the stack (naming the sensor and the field).
pub fn simulate_stack_real(
    sc: &StackScenario,
    real: &StackRealism,
    seed: u64,
    index: u64,
    every: usize,
) -> Result<StackRealRun> {
    simulate_one(sc, real, seed, index, every, None)
}

/// [`simulate_stack_real`], stopping with [`EvsError::Cancelled`] within
/// [`CANCEL_POLL_STEPS`] steps of `cancel` being set; otherwise the same run to the bit.
pub fn simulate_stack_real_cancellable(
    sc: &StackScenario,
    real: &StackRealism,
    seed: u64,
    index: u64,
    every: usize,
    cancel: &AtomicBool,
) -> Result<StackRealRun> {
    simulate_one(sc, real, seed, index, every, Some(cancel))
}

/// The scenario's own start through [`run`], cancellable if `cancel` is given.
fn simulate_one(
    sc: &StackScenario,
    real: &StackRealism,
    seed: u64,
    index: u64,
    every: usize,
    cancel: Option<&AtomicBool>,
) -> Result<StackRealRun> {
    let prep = real.prepare_for(sc)?;
    let pose = &sc.initial_pose;
    let consistent = check_pose("initial_pose", sc.stack.space(), pose).is_ok()
        && (sc.controller.features(), sc.controller.inputs())
            == (sc.stack.features(), sc.stack.inputs());
    let Some(plan) = lanes::plan(sc, &prep).filter(|_| consistent) else {
        return run(sc, &sc.controller, &prep, pose, seed, index, every, cancel);
    };
    // One lane of the lane kernel: the rows of a batch, bit for bit.
    let isa = crate::batch::select_isa().0;
    let mut rec = (every > 0).then(|| Recorder::new(sc, every));
    let mut world = vec![0.0; sc.stack.pose_dim()];
    let sampler = StackSampler::new(sc, &sc.controller, &prep, seed, index);
    let outcome = {
        let mut record = |x: &lanes::Sample| {
            if let Some(r) = rec.as_mut() {
                plan.world_pose(x.state, &mut world);
                r.sample(x.step, x.t, &world, x.s, x.u, x.condition, x.measured);
            }
        };
        let on_sample = (every > 0).then_some(&mut record as &mut dyn FnMut(&lanes::Sample));
        lanes::simulate_one(isa, &plan, sc, &prep, pose, sampler, on_sample, cancel)?
    };
    Ok(Recorder::finish(rec, outcome))
}

/// Realistic loops of `sc` from many starts (rows of pose vectors) with per-row gains, as
/// [`super::simulate_stack_batch`]: in packs of SIMD lanes where the lane kernel holds the
/// scenario (every row then equals [`simulate_stack_real`] of its start to the bit), else one
/// trajectory per rayon task. Row `i` draws its noise
/// from `trajectory_rng(seed, first_index + i)`, so chunks of a sweep reproduce the whole,
/// whatever the threads.
pub fn simulate_stack_real_batch(
    sc: &StackScenario,
    real: &StackRealism,
    poses: &[f64],
    gains: StackGains<'_>,
    seed: u64,
    first_index: u64,
    opts: &BatchOptions<'_>,
) -> Result<Vec<StackOutcome>> {
    use rayon::prelude::*;
    let prep = real.prepare_for(sc)?;
    let d = sc.stack.pose_dim();
    let n = validate_rows(poses, sc.stack.space())?;
    let controllers = row_controllers(&sc.controller, gains, n)?;
    let controller = |i: usize| controllers.as_ref().map_or(&sc.controller, |c| &c[i]);
    if let Some(plan) = lanes::plan(sc, &prep) {
        let isa = crate::batch::select_isa().0;
        return lanes::batch::<{ lanes::PACK }>(
            isa,
            &plan,
            sc,
            &prep,
            poses,
            &controller,
            seed,
            first_index,
            opts,
        );
    }
    let work = || {
        (0..n)
            .into_par_iter()
            .with_max_len(1)
            .map(|i| {
                if opts.cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                    return Err(EvsError::Cancelled);
                }
                let index = first_index + i as u64;
                let pose = &poses[d * i..d * (i + 1)];
                let out = run(sc, controller(i), &prep, pose, seed, index, 0, opts.cancel)?;
                if let Some(c) = opts.completed {
                    c.fetch_add(1, Ordering::Relaxed);
                }
                Ok(out.trajectory.outcome)
            })
            .collect::<Result<Vec<_>>>()
    };
    opts.run(work)
}

/// The controller of one trajectory: its noise streams, latency pipeline, model and law
/// buffers, and the control it holds between samples. [`StackSampler::sample`] is the whole
/// controller sample; the scalar loop ([`run`]) and the lane kernel (`lanes`) call the same
/// code, so a lane and the scalar loop draw and compute the same at every sample.
struct StackSampler<'a> {
    stack: &'a Stack,
    prep: &'a Prepared,
    /// The scenario's controller, and the baseline's law (its own goal) if it runs.
    controller: &'a StackController,
    baseline_law: Option<StackController>,
    plan: &'a [Placement],
    rng: rand_pcg::Pcg64Mcg,
    /// The baseline's width noise, on its own stream.
    size_rng: Option<rand_pcg::Pcg64Mcg>,
    period: f64,
    /// Samples in the run: a latency at least this long never delivers a reading.
    samples: usize,
    /// Readings waiting out the latency, oldest first, and spent buffers to reuse.
    pipeline: VecDeque<DVector<f64>>,
    spare: Vec<DVector<f64>>,
    s_hat: DVector<f64>,
    seen: Vec<bool>,
    /// `ŝ` of the latest sample (NaN before the first reading), the recorder's.
    measured: DVector<f64>,
    // The controller's model: its landmarks, `Ĵ` and the law's buffers.
    points_hat: Vec<Vector3<f64>>,
    j_hat: DMatrix<f64>,
    s_model: DVector<f64>,
    s_law: DVector<f64>,
    jacobian: JacobianScratch,
    law: LawScratch,
    /// `cond Ĵ` of the law's latest evaluation (NaN before the first).
    condition: f64,
    // Feed-forward: the last estimate acted on, the controls applied at the last
    // `latency + 1` samples (the oldest was applied between the two estimates acted on).
    previous_used: Option<DVector<f64>>,
    applied: VecDeque<DVector<f64>>,
    drift: DVector<f64>,
    u_ff: DVector<f64>,
    /// Feature rows of the ranges.
    ranges: Vec<usize>,
    /// The control held until the next sample.
    u: DVector<f64>,
}

impl<'a> StackSampler<'a> {
    /// The controller of trajectory `index` of a sweep seeded `seed`.
    fn new(
        sc: &'a StackScenario,
        controller: &'a StackController,
        prep: &'a Prepared,
        seed: u64,
        index: u64,
    ) -> StackSampler<'a> {
        let stack = &sc.stack;
        let (k, m) = (stack.features(), stack.inputs());
        let timing = prep.timing;
        let baseline = prep.baseline.as_ref();
        let slots = k + baseline.map_or(0, |_| stack.landmarks().len());
        StackSampler {
            stack,
            prep,
            controller,
            baseline_law: baseline.map(|b| controller.with_desired_unchecked(b.goal.clone())),
            plan: baseline.map_or(&prep.plan, |b| &b.plan),
            rng: trajectory_rng(seed, index),
            size_rng: baseline.map(|_| stream_rng(seed, index, 1)),
            period: timing.steps_per_sample as f64 * sc.dt,
            samples: sc.steps / timing.steps_per_sample + 1,
            pipeline: VecDeque::new(),
            spare: Vec::new(),
            s_hat: DVector::zeros(slots),
            seen: vec![false; stack.sensors().len()],
            measured: DVector::from_element(k, f64::NAN),
            points_hat: Vec::with_capacity(stack.landmarks().len()),
            j_hat: DMatrix::zeros(k, m),
            s_model: DVector::zeros(k),
            s_law: DVector::zeros(k),
            jacobian: JacobianScratch::new(&prep.believed),
            law: LawScratch::new(k, m),
            condition: f64::NAN,
            previous_used: None,
            applied: VecDeque::new(),
            drift: DVector::zeros(k),
            u_ff: DVector::zeros(m),
            ranges: (0..stack.sensors().len())
                .filter(|&i| !stack.sensors()[i].model.is_camera())
                .map(|i| stack.feature_offset(i))
                .collect(),
            u: DVector::zeros(m),
        }
    }

    /// The law the controller runs: the baseline's if any, else the scenario's.
    fn law_controller(&self) -> &StackController {
        self.baseline_law.as_ref().unwrap_or(self.controller)
    }

    /// One controller sample at the true landmarks `points` (body frame): read every sensor,
    /// queue the reading, and once the latency is served place the landmarks, evaluate the
    /// law (feed-forward, barrier, limits) into [`StackSampler::u`]. `Err` is the run's
    /// status (a lost target, a collision, a non-finite control).
    fn sample(&mut self, points: &[Vector3<f64>]) -> std::result::Result<(), Status> {
        let (stack, prep) = (self.stack, self.prep);
        let k = stack.features();
        let timing = prep.timing;
        let baseline = prep.baseline.as_ref();
        read_sensors(
            stack,
            prep,
            points,
            &mut self.rng,
            &mut self.s_hat,
            &mut self.seen,
        )?;
        if let (Some(b), Some(r)) = (baseline, self.size_rng.as_mut()) {
            read_sizes(stack, prep, b, points, r, &mut self.s_hat)?;
        }
        self.measured.copy_from(&self.s_hat.rows(0, k));
        if timing.latency < self.samples {
            let slots = self.s_hat.len();
            let mut v = self.spare.pop().unwrap_or_else(|| DVector::zeros(slots));
            v.copy_from(&self.s_hat);
            self.pipeline.push_back(v);
        }
        let law_controller = self.baseline_law.as_ref().unwrap_or(self.controller);
        if self.pipeline.len() > timing.latency {
            let s_used = self.pipeline.pop_front().expect("non-empty");
            if self.ranges.iter().any(|&r| !(s_used[r] > 0.0)) {
                return Err(Status::Collision);
            }
            if !reconstruct(
                stack,
                &prep.mounts,
                self.plan,
                s_used.as_slice(),
                &mut self.points_hat,
            ) {
                return Err(Status::TargetLost);
            }
            prep.believed.evaluate_into(
                &self.points_hat,
                &mut self.s_model,
                Some((&mut self.j_hat, &mut self.jacobian)),
            );
            // The law's features and matrix: the baseline's (`ŝ_b`, `Ĵ_b` at the current
            // or the goal's landmarks), else `ŝ` and `Ĵ`.
            if let Some(b) = baseline {
                fill_depth_rows(&prep.believed, b, &self.points_hat, &mut self.j_hat);
                self.s_law.copy_from(&s_used.rows(0, k));
            }
            let (s_now, j_law) = match baseline {
                None => (&s_used, &self.j_hat),
                Some(b) => {
                    let j = match b.model.interaction {
                        InteractionAt::Current => &self.j_hat,
                        InteractionAt::Desired => &b.goal_j,
                    };
                    (&self.s_law, j)
                }
            };
            self.condition =
                law_controller.control_into(j_law, s_now, true, &mut self.law, &mut self.u);
            if prep.feedforward {
                let between = self
                    .applied
                    .front()
                    .filter(|_| self.applied.len() > timing.latency);
                if let (Some(prev), Some(u_between)) = (&self.previous_used, between) {
                    // ŝ̇_L = (ŝ_k − ŝ_{k−1}) / T − Ĵ u_{k−1}, and u −= Ĵ⁽⁻¹⁾ ŝ̇_L (`Ĵ` the
                    // current matrix, `Ĵ⁽⁻¹⁾` the law's).
                    self.drift.copy_from(s_now);
                    self.drift -= prev;
                    self.drift /= self.period;
                    self.drift.gemv(-1.0, &self.j_hat, u_between, 1.0);
                    law_controller.invert_rate_into(
                        j_law,
                        &self.drift,
                        &mut self.law,
                        &mut self.u_ff,
                    );
                    self.u -= &self.u_ff;
                }
                match self.previous_used.as_mut() {
                    Some(p) => p.copy_from(s_now),
                    None => self.previous_used = Some(s_now.clone()),
                }
            }
            // The barrier corrects the law at the controller's estimates (p̂, ŝ, Ĵ): its
            // guarantee is the continuous loop's; sampled, held and noisy it is approximate.
            if let Some(b) = law_controller.barrier()
                && !b.filter(
                    &self.points_hat,
                    &s_used,
                    &self.j_hat,
                    &mut self.u,
                    &mut self.law.barrier,
                )
            {
                return Err(Status::NumericalFailure);
            }
            prep.actuator.apply(self.u.as_mut_slice());
            self.spare.push(s_used);
        } else {
            self.u.fill(0.0); // nothing to act on yet: stand still
        }
        if !self.u.iter().all(|x| x.is_finite()) {
            return Err(Status::NumericalFailure);
        }
        if prep.feedforward && timing.latency < self.samples {
            self.applied.push_back(self.u.clone());
            if self.applied.len() > timing.latency + 1 {
                self.applied.pop_front();
            }
        }
        Ok(())
    }
}

/// The loop (module docs), every trajectory's plant in scalars. `Err` only if cancelled.
#[allow(clippy::too_many_arguments)]
fn run(
    sc: &StackScenario,
    controller: &StackController,
    prep: &Prepared,
    pose: &[f64],
    seed: u64,
    index: u64,
    every: usize,
    cancel: Option<&AtomicBool>,
) -> Result<StackRealRun> {
    let stack = &sc.stack;
    let (k, m) = (stack.features(), stack.inputs());
    let mut rec = (every > 0).then(|| Recorder::new(sc, every));
    let mut tracker = Tracker::new(controller, sc.tolerance, pose);
    let consistent = check_pose("initial_pose", stack.space(), pose).is_ok()
        && (controller.features(), controller.inputs()) == (k, m);
    if !consistent {
        let outcome = tracker.finish(Some(Status::NumericalFailure));
        return Ok(Recorder::finish(rec, outcome));
    }
    let chart = Chart { stack };
    let moving = (!prep.motion.is_empty()).then_some(Moving {
        chart,
        motion: &prep.motion,
    });
    let timing = prep.timing;
    let mut sampler = StackSampler::new(sc, controller, prep, seed, index);
    let mut q = chart.initial_state(pose);
    if let Some(mv) = &moving {
        let p0 =
            super::Frame::from_vector(stack.space(), pose).inverse_transform(&mv.world(0, 0.0));
        let pd = stack.space().point_dim();
        q.rows_mut(0, pd).copy_from_slice(&p0.as_slice()[..pd]);
    }
    let mut e = Eval::new(stack);
    let floor = sc.range_floor();
    let mut world = vec![0.0; stack.pose_dim()];
    let n = q.len();
    let mut ks = vec![DVector::zeros(n); 4];
    let mut stage = DVector::zeros(n);
    let mut next = DVector::zeros(n);
    e.u.fill(0.0);
    let mut stopped = None;
    for step in 0..=sc.steps {
        if step % CANCEL_POLL_STEPS == 0 && cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return Err(EvsError::Cancelled);
        }
        let t = step as f64 * sc.dt;
        // The truth at this sample.
        match &moving {
            None => chart.body_points_into(&q, &mut e.points),
            Some(mv) => mv.body_points_into(&q, t, &mut e.points),
        }
        match stack.check(&e.points, Some(floor)) {
            Ok(nearest) => e.nearest = nearest,
            Err(v) => {
                stopped = Some(v.status());
                break;
            }
        }
        stack.evaluate_into(&e.points, &mut e.s, None);
        if !e.s.iter().all(|x| x.is_finite()) {
            stopped = Some(Status::NumericalFailure);
            break;
        }
        if step == 0
            && let Some(b) = sampler.law_controller().barrier()
            && let Some(i) = b.values(&e.points, &e.s).iter().position(|h| !(*h > 0.0))
        {
            // A true start outside the barrier's safe set: the row's status, no sample (as
            // the ideal loop and the 2×2 real loop give it).
            stopped = Some(if i < b.bounds().len() {
                Status::TargetLost
            } else {
                Status::Collision
            });
            break;
        }
        if step % timing.steps_per_sample == 0 {
            if let Err(status) = sampler.sample(&e.points) {
                stopped = Some(status);
                break;
            }
            e.u.copy_from(&sampler.u);
        }
        e.condition = sampler.condition;
        match &moving {
            None => chart.world_pose_into(&q, &mut world),
            Some(mv) => mv.world_pose_into(&q, t, &mut world),
        }
        tracker.record(t, &world, Chart::arc(&q), &e);
        if let Some(r) = rec.as_mut() {
            let (s, u) = (e.s.as_slice(), e.u.as_slice());
            r.sample(
                step,
                t,
                &world,
                s,
                u,
                e.condition,
                sampler.measured.as_slice(),
            );
        }
        // On the applied control, after the limits (as the 2×2 real loop).
        if e.u.iter().any(|x| x.abs() > MAX_CONTROL) {
            stopped = Some(Status::NumericalFailure);
            break;
        }
        if step == sc.steps {
            break;
        }
        // The plant under the held control.
        let (k1, rest) = ks.split_at_mut(1);
        chart.rate_into(&q, &chart.p0(&q), &e.u, &mut k1[0]);
        if let Some(mv) = &moving {
            mv.add_drift(&q, t, &mut k1[0]);
        }
        for (i, h) in [(1, 0.5 * sc.dt), (2, 0.5 * sc.dt), (3, sc.dt)] {
            let prev = if i == 1 { &k1[0] } else { &rest[i - 2] };
            stage
                .iter_mut()
                .zip(q.iter().zip(prev.iter()))
                .for_each(|(x, (q, r))| *x = q + r * h);
            chart.rate_into(&stage, &chart.p0(&stage), &e.u, &mut rest[i - 1]);
            if let Some(mv) = &moving {
                mv.add_drift(&stage, t + h, &mut rest[i - 1]);
            }
        }
        let (k1, k2, k3, k4) = (&ks[0], &ks[1], &ks[2], &ks[3]);
        for i in 0..n {
            next[i] = q[i] + (k1[i] + (k2[i] + k3[i]) * 2.0 + k4[i]) * (sc.dt / 6.0);
        }
        chart.renormalise(&mut next);
        if !next.iter().all(|x| x.is_finite()) {
            stopped = Some(Status::NumericalFailure);
            break;
        }
        std::mem::swap(&mut q, &mut next);
    }
    let outcome = tracker.finish(stopped);
    Ok(Recorder::finish(rec, outcome))
}

/// The chart with moving landmarks: landmark 0 in the body frame evolves by
/// `ṗ₀ = J_ℓ(p₀) ξ + Rᵀ ẇ₀(t)` (the fixed-landmark kinematics of [`super::simulate`] plus the
/// landmark's own velocity, as [`crate::realism`]'s moving target), the others are
/// `p_i = p₀ + Rᵀ (w_i(t) − w₀(t))` and the world pose is `d = w₀(t) − R p₀`.
struct Moving<'a> {
    chart: Chart<'a>,
    motion: &'a [LandmarkMotion],
}

impl Moving<'_> {
    fn planar(&self) -> bool {
        self.chart.stack.space() == Space::Planar
    }

    /// `w_l(t)` (planar: `z = 0`).
    fn world(&self, l: usize, t: f64) -> Vector3<f64> {
        let mut w = self.motion[l].position(t, &self.chart.stack.landmarks()[l]);
        if self.planar() {
            w.z = 0.0;
        }
        w
    }

    fn body_points_into(&self, q: &DVector<f64>, t: f64, out: &mut Vec<Vector3<f64>>) {
        let (r, p0, w0) = (self.chart.rotation(q), self.chart.p0(q), self.world(0, t));
        out.clear();
        let n = self.chart.stack.landmarks().len();
        out.extend((0..n).map(|l| p0 + r.tr_mul(&(self.world(l, t) - w0))));
    }

    fn world_pose_into(&self, q: &DVector<f64>, t: f64, out: &mut [f64]) {
        let d = self.world(0, t) - self.chart.rotation(q) * self.chart.p0(q);
        if self.planar() {
            out.copy_from_slice(&[d.x, d.y, q[2]]);
        } else {
            super::write_spatial_pose(&Chart::quaternion(q), &d, out);
        }
    }

    /// Adds `Rᵀ ẇ₀(t)` to the rate of `p₀`.
    fn add_drift(&self, q: &DVector<f64>, t: f64, rate: &mut DVector<f64>) {
        let mut v = self.motion[0].velocity(t);
        if self.planar() {
            v.z = 0.0;
        }
        let rv = self.chart.rotation(q).tr_mul(&v);
        let pd = if self.planar() { 2 } else { 3 };
        for i in 0..pd {
            rate[i] += rv[i];
        }
    }
}

/// Every sensor's reading at a controller sample into `s_hat` (a range without a reading
/// keeps its last), drawing one normal per feature per sensor in sensor order.
fn read_sensors(
    stack: &Stack,
    prep: &Prepared,
    points: &[Vector3<f64>],
    rng: &mut rand_pcg::Pcg64Mcg,
    s_hat: &mut DVector<f64>,
    seen: &mut [bool],
) -> std::result::Result<(), Status> {
    let vision_only = prep.baseline.is_some();
    for (i, (sensor, real)) in stack.sensors().iter().zip(&prep.sensors).enumerate() {
        let n = sensor.features();
        let mut z = [0.0; 2];
        for z in z.iter_mut().take(n) {
            *z = rng.sample(StandardNormal);
        }
        if vision_only && !sensor.model.is_camera() {
            continue; // the baseline reads no range (its noise is drawn all the same)
        }
        let p = sensor.in_sensor_frame(&points[sensor.landmark]);
        let row = stack.feature_offset(i);
        match real.estimate(sensor, &p, z, &mut s_hat.as_mut_slice()[row..row + n]) {
            Err(()) => return Err(Status::TargetLost),
            Ok(true) => seen[i] = true,
            Ok(false) if !seen[i] => return Err(Status::TargetLost),
            Ok(false) => {} // hold the last reading
        }
    }
    Ok(())
}

/// The baseline's readings at a controller sample: every camera's apparent width, one normal
/// of the width stream per camera in sensor order; the depth of each landmark from its first
/// camera into entry `k + l` of `s_hat`, and into every range's row. `TargetLost` for a width
/// that is not positive.
fn read_sizes(
    stack: &Stack,
    prep: &Prepared,
    b: &BaselinePlan,
    points: &[Vector3<f64>],
    rng: &mut rand_pcg::Pcg64Mcg,
    s_hat: &mut DVector<f64>,
) -> std::result::Result<(), Status> {
    let k = stack.features();
    for (i, (sensor, real)) in stack.sensors().iter().zip(&prep.sensors).enumerate() {
        if !sensor.model.is_camera() {
            continue;
        }
        let z: f64 = rng.sample(StandardNormal);
        let p = sensor.in_sensor_frame(&points[sensor.landmark]);
        let depth = real
            .apparent_depth(sensor, &p, &b.model, z)
            .ok_or(Status::TargetLost)?;
        if b.cameras[sensor.landmark] == Some(i) {
            s_hat[k + sensor.landmark] = depth;
        }
    }
    for &(row, l) in &b.replaced {
        s_hat[row] = s_hat[k + l];
    }
    Ok(())
}

/// A sample kept aside: `(time, pose, s, u, cond, ŝ)`.
type Row = (f64, Vec<f64>, Vec<f64>, Vec<f64>, f64, Vec<f64>);

/// Records every `every`-th sample and the last, with the controller's estimate.
struct Recorder {
    every: usize,
    traj: StackTrajectory,
    measured: Vec<f64>,
    /// The latest sample if it was not recorded.
    pending: Option<Row>,
}

impl Recorder {
    fn new(sc: &StackScenario, every: usize) -> Recorder {
        Recorder {
            every,
            traj: StackTrajectory {
                time: Vec::new(),
                poses: Vec::new(),
                features: Vec::new(),
                controls: Vec::new(),
                condition: Vec::new(),
                outcome: Tracker::new(&sc.controller, sc.tolerance, &sc.initial_pose).finish(None),
            },
            measured: Vec::new(),
            pending: None,
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn sample(
        &mut self,
        step: usize,
        t: f64,
        pose: &[f64],
        s: &[f64],
        u: &[f64],
        condition: f64,
        measured: &[f64],
    ) {
        if step.is_multiple_of(self.every) {
            self.pending = None;
            self.push(t, pose, s, u, condition, measured);
        } else {
            let row = (
                t,
                pose.to_vec(),
                s.to_vec(),
                u.to_vec(),
                condition,
                measured.to_vec(),
            );
            self.pending = Some(row);
        }
    }

    fn push(&mut self, t: f64, pose: &[f64], s: &[f64], u: &[f64], c: f64, measured: &[f64]) {
        let h = &mut self.traj;
        h.time.push(t);
        h.poses.extend_from_slice(pose);
        h.features.extend_from_slice(s);
        h.controls.extend_from_slice(u);
        h.condition.push(c);
        self.measured.extend_from_slice(measured);
    }

    /// The run's result: the history (if recorded) with the outcome.
    fn finish(rec: Option<Recorder>, outcome: StackOutcome) -> StackRealRun {
        let Some(mut r) = rec else {
            return StackRealRun {
                trajectory: StackTrajectory {
                    time: Vec::new(),
                    poses: Vec::new(),
                    features: Vec::new(),
                    controls: Vec::new(),
                    condition: Vec::new(),
                    outcome,
                },
                measured: Vec::new(),
            };
        };
        if let Some((t, pose, s, u, c, m)) = r.pending.take() {
            r.push(t, &pose, &s, &u, c, &m);
        }
        r.traj.outcome = outcome;
        StackRealRun {
            trajectory: r.traj,
            measured: r.measured,
        }
    }
}

mod lanes;

#[cfg(test)]
mod tests;
