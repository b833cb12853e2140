//! The closed loop of a stack under its law, integrated by classic RK4 with the law
//! evaluated at every stage (as [`crate::simulation`]), so the integrated system is the
//! continuous-time closed loop: square or wide full-rank stacks obey `s̃(t) = exp(−K t) s̃(0)`.
//!
//! The state is the 2×2 path's landmark chart extended to many landmarks and to `SE(3)`:
//! the first landmark in the body frame `p₀ = ℓ₀(g)`, the orientation (`θ` planar, a unit
//! quaternion `q` spatial, renormalised after every step) and the arc length, evolving by
//!
//! ```text
//!   ṗ₀ = J_ℓ(p₀) ξ = p̂₀ ω − v,     θ̇ = ω   or   q̇ = ½ q ⊗ (0, ω),     ṡ_arc = ‖v‖,     ξ = M u,
//! ```
//!
//! the landmark kinematics of eqs. 6, 8, 9 and the left-invariant `ġ = g ξ` (§3.1). The
//! other landmarks follow from the rigidity of the world, `p_i = p₀ + Rᵀ (w_i − w₀)`, and the
//! world pose is `d = w₀ − R p₀`. With one landmark, a unicycle and `[Bearing, Range]` this is
//! exactly the paper's loop of [`crate::simulation::simulate`] (same state, same stages; `u`
//! by LU of the composed `J` instead of the closed-form `J⁻¹`), proven sample by sample in
//! `tests::paper_trajectory_matches_the_2x2_path`.
//!
//! [`simulate_stack`] runs this loop on the SIMD engine (module `simd`, one lane) wherever
//! that engine holds the scenario, so that batch rows equal it bit for bit; this file's
//! general loop runs the rest (a barrier, more than 12 features or 6 inputs) and the one-step
//! APIs ([`StackScenario::rk4_step`], [`StackScenario::closed_loop_rate`]). One `Workspace` per
//! trajectory holds every buffer of a field evaluation (the landmarks in the body frame, `s`,
//! `J`, `J_ℓ M`, the law's scratch) and of the RK4 step, so a run allocates nothing per step
//! unless the law needs a full SVD.
//!
//! Outcomes follow the 2×2 path's rules ([`crate::simulation::OutcomeTracker`]): a run stops
//! at the first sample or RK4 stage outside the law's domain, with the reason as its status;
//! it converged if `‖s − s*‖₂ < tolerance` held from `convergence_time` to the end. A sample
//! with an input beyond [`MAX_CONTROL`] (`|u_i|`, in that input's units) is recorded and ends
//! the run as [`Status::NumericalFailure`].

use super::composition::{JacobianScratch, Stack, pose_at};
use super::inversion::{LawScratch, StackController};
use super::{Frame, Space, check_pose, checked_frame, planar_rotation, write_spatial_pose};
use crate::error::{EvsError, Result};
use crate::simulation::{
    CANCEL_POLL_STEPS, MAX_CONTROL, RANGE_FLOOR, Status, check_loop_parameters, resolve_status,
    step_count,
};
use nalgebra::{DMatrix, DVector, Matrix3, Quaternion, UnitQuaternion, Vector3, Vector4};
use std::sync::atomic::{AtomicBool, Ordering};

/// Everything that defines one closed loop of a stack. Construct with [`StackScenario::new`].
#[derive(Debug, Clone, PartialEq)]
pub struct StackScenario {
    pub stack: Stack,
    pub controller: StackController,
    /// Pose vector at `t = 0` (planar `[x, y, θ]`, spatial `[x, y, z, rx, ry, rz]`).
    pub initial_pose: Vec<f64>,
    /// Integration (and recording) step (s).
    pub dt: f64,
    /// Number of RK4 steps: `round(duration / dt)`.
    pub steps: usize,
    /// Convergence tolerance on `‖s − s*‖₂`.
    pub tolerance: f64,
    /// A landmark at this distance from the body origin or closer is a collision (m).
    pub min_range: f64,
}

/// Per-trajectory outcome metrics (the stack analogue of [`crate::simulation::Outcome`]).
#[derive(Debug, Clone, PartialEq)]
pub struct StackOutcome {
    pub status: Status,
    pub converged: bool,
    /// Start of the last stretch with `‖s − s*‖ < tolerance` up to the end; NaN if none.
    pub convergence_time: f64,
    /// The pose vector at the last valid sample (the start if there was none).
    pub final_pose: Vec<f64>,
    /// `s` at the last valid sample (NaN if none).
    pub final_features: Vec<f64>,
    /// `s − s*` at the last valid sample (NaN if none).
    pub final_error: Vec<f64>,
    /// Length of the world path of the body origin, `∫ ‖v‖ dt` (m).
    pub path_length: f64,
    /// Least distance `‖p_b‖` from the body origin to any landmark over the samples (m).
    pub min_range: f64,
    /// Largest `cond(J)` over the samples.
    pub max_condition: f64,
    /// `max |u_i|` over the samples, per input.
    pub peak_input: Vec<f64>,
    /// Valid samples simulated (steps taken + 1): the run ended at `t = (samples − 1) · dt`.
    /// A full run has `samples = steps + 1`; 0 when not even the start was valid.
    pub samples: usize,
}

/// The recorded history of one closed loop, row-major flat arrays of `samples()` rows.
#[derive(Debug, Clone, PartialEq)]
pub struct StackTrajectory {
    /// Times (s).
    pub time: Vec<f64>,
    /// Pose vectors, `pose_dim` per row.
    pub poses: Vec<f64>,
    /// Features `s`, `k` per row.
    pub features: Vec<f64>,
    /// Inputs `u` applied at each sample, `m` per row.
    pub controls: Vec<f64>,
    /// `cond(J)` at each sample.
    pub condition: Vec<f64>,
    pub outcome: StackOutcome,
}

impl StackTrajectory {
    pub fn samples(&self) -> usize {
        self.time.len()
    }
}

impl StackScenario {
    /// Validates a closed loop: the controller fits the stack (`k`, `m`), `dt > 0`,
    /// `duration ≥ dt`, `tolerance > 0`, `min_range ≥ 0`, desired ranges of sensors at the
    /// body origin beyond `min_range`, and the start (see [`StackScenario::check_start`]).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        stack: Stack,
        controller: StackController,
        initial_pose: &[f64],
        dt: f64,
        duration: f64,
        tolerance: f64,
        min_range: f64,
    ) -> Result<StackScenario> {
        if (controller.features(), controller.inputs()) != (stack.features(), stack.inputs()) {
            return Err(EvsError::Shape {
                name: "controller",
                got: format!(
                    "{} features × {} inputs",
                    controller.features(),
                    controller.inputs()
                ),
                expected: format!("{} × {} (the stack's)", stack.features(), stack.inputs()),
            });
        }
        check_pose("initial_pose", stack.space(), initial_pose)?;
        check_loop_parameters(dt, duration, tolerance, min_range)?;
        for (i, s) in stack.sensors().iter().enumerate() {
            // At the goal the body origin is within `δ* + ‖t_m‖` of the landmark (triangle
            // inequality): at or below `min_range` that is a sure collision. `‖t_m‖ = 0`
            // for a sensor at the body origin, where this is `δ* ≤ min_range`.
            let d = controller.desired()[stack.feature_offset(i)];
            let offset = s.mount.translation().norm();
            if matches!(s.model, super::SensorModel::Range) && d + offset <= min_range {
                let reason = if offset == 0.0 {
                    format!("must exceed min_range = {min_range:?}")
                } else {
                    format!(
                        "plus the mount offset ‖t_m‖ = {offset:?} must exceed \
                         min_range = {min_range:?} (else the goal is a collision)"
                    )
                };
                return Err(EvsError::invalid(
                    "desired",
                    format!(
                        "entry {} = {d:?} (range of sensor {i})",
                        stack.feature_offset(i)
                    ),
                    reason,
                ));
            }
        }
        let steps = step_count(dt, duration)?;
        let sc = StackScenario {
            stack,
            controller,
            initial_pose: initial_pose.to_vec(),
            dt,
            steps,
            tolerance,
            min_range,
        };
        sc.check_start(initial_pose)?;
        Ok(sc)
    }

    /// Validates a start pose: every landmark's body position finite and farther than
    /// `max(min_range, RANGE_FLOOR)`, every camera seeing its landmark (in front, within the
    /// fov), and finite `s`, `J` and `u` there. Errors (`OutOfDomain`) name the landmark and
    /// the sensor.
    pub fn check_start(&self, pose: &[f64]) -> Result<()> {
        let g = checked_frame("initial_pose", self.stack.space(), pose)?;
        let at = format!("at the start {}", pose_at(pose));
        let stack = &self.stack;
        let points = stack.body_points(&g);
        stack
            .check(&points, Some(self.range_floor()))
            .map_err(|v| v.into_error(stack, &at))?;
        let (s, j) = stack.evaluate(&points, true);
        for (i, sensor) in stack.sensors().iter().enumerate() {
            let rows = stack.feature_offset(i)..stack.feature_offset(i) + sensor.features();
            let bad = rows
                .clone()
                .any(|r| !s[r].is_finite() || j.row(r).iter().any(|x| !x.is_finite()));
            if bad {
                return Err(EvsError::OutOfDomain(format!(
                    "sensor {i} ({}) on landmark {}: features or Jacobian overflow \
                     (not finite) {at}",
                    sensor.model.name(),
                    sensor.landmark
                )));
            }
        }
        if let Some(b) = self.controller.barrier() {
            let h = b.values(&points, &s);
            if let Some(i) = h.iter().position(|h| !(*h > 0.0)) {
                return Err(EvsError::OutOfDomain(format!(
                    "the start is outside the barrier's safe set: {} {at}",
                    describe_constraint(&self.stack, b, i, h[i])
                )));
            }
        }
        let (u, cond) = self.controller.step_safe(&points, &j, &s);
        if !u.iter().all(|x| x.is_finite()) {
            return Err(EvsError::OutOfDomain(format!(
                "the control is not finite: u = {:?}, cond(J) = {cond:?} {at}",
                u.as_slice()
            )));
        }
        Ok(())
    }

    pub fn duration(&self) -> f64 {
        self.steps as f64 * self.dt
    }

    /// The loop state at the start: `[p₀, θ, arc]` (planar) or `[p₀, q (i, j, k, w), arc]`.
    pub fn initial_state(&self) -> DVector<f64> {
        Chart { stack: &self.stack }.initial_state(&self.initial_pose)
    }

    /// Length of the loop state: 4 (planar) or 8 (spatial).
    pub fn state_dim(&self) -> usize {
        match self.stack.space() {
            Space::Planar => 4,
            Space::Spatial => 8,
        }
    }

    /// The pose vector of a loop state.
    ///
    /// # Panics
    /// If `q` is shorter than [`StackScenario::state_dim`].
    pub fn world_pose(&self, q: &DVector<f64>) -> Vec<f64> {
        Chart { stack: &self.stack }.world_pose(q)
    }

    /// The closed-loop vector field `q̇ = f(q)` with the law in the loop, or why the law is
    /// undefined at `q`.
    pub fn closed_loop_rate(&self, q: &DVector<f64>) -> std::result::Result<DVector<f64>, Status> {
        if q.len() != self.state_dim() {
            return Err(Status::NumericalFailure);
        }
        let lp = self.closed_loop(&self.controller);
        Workspace::with_spare(&self.stack, q.len(), |ws| {
            lp.eval(q, false, &mut ws.eval, &mut ws.k[0])?;
            Ok(ws.k[0].clone())
        })
    }

    /// One RK4 step of the closed loop from `q` (law at every stage; quaternion renormalised).
    pub fn rk4_step(&self, q: &DVector<f64>) -> std::result::Result<DVector<f64>, Status> {
        if q.len() != self.state_dim() {
            return Err(Status::NumericalFailure);
        }
        let lp = self.closed_loop(&self.controller);
        Workspace::with_spare(&self.stack, q.len(), |ws| {
            lp.eval(q, false, &mut ws.eval, &mut ws.k[0])?;
            lp.step(q, ws)?;
            Ok(ws.next.clone())
        })
    }

    pub(crate) fn range_floor(&self) -> f64 {
        self.min_range.max(RANGE_FLOOR)
    }

    pub(crate) fn closed_loop<'a>(&'a self, controller: &'a StackController) -> ClosedLoop<'a> {
        ClosedLoop {
            chart: Chart { stack: &self.stack },
            controller,
            dt: self.dt,
            steps: self.steps,
            tolerance: self.tolerance,
            floor: self.range_floor(),
        }
    }
}

/// How many rows [`simulate_stack`] records for `every`: at most every `every`-th of the
/// `steps + 1` samples and the last (for the bindings' memory guard).
pub fn recorded_samples(sc: &StackScenario, every: usize) -> usize {
    sc.steps / every.max(1) + 2
}

/// Simulates one closed loop, recording every `every`-th sample (`every = 0` is 1) and
/// always the last one. Stops early (the reason in `outcome.status`) if a sample or an RK4
/// stage leaves the domain of the law; the history then ends at the last valid sample.
///
/// The scenario's fields are public; if they were edited into an inconsistent state (an
/// `initial_pose` of the wrong length, a controller of another shape), nothing is simulated
/// and the outcome is `NumericalFailure` with `samples = 0`.
pub fn simulate_stack(sc: &StackScenario, every: usize) -> StackTrajectory {
    stack_run(sc, every, None).expect("no cancel flag, so the run cannot be cancelled")
}

/// [`simulate_stack`], stopping with [`EvsError::Cancelled`] within [`CANCEL_POLL_STEPS`]
/// steps of `cancel` being set (from another thread: Ctrl-C in Python). Otherwise the same
/// trajectory to the bit (the flag is only read).
pub fn simulate_stack_cancellable(
    sc: &StackScenario,
    every: usize,
    cancel: &AtomicBool,
) -> Result<StackTrajectory> {
    stack_run(sc, every, Some(cancel))
}

fn stack_run(
    sc: &StackScenario,
    every: usize,
    cancel: Option<&AtomicBool>,
) -> Result<StackTrajectory> {
    let mut rec = Recorder::new(sc, every.max(1));
    let consistent = check_pose("initial_pose", sc.stack.space(), &sc.initial_pose).is_ok()
        && (sc.controller.features(), sc.controller.inputs())
            == (sc.stack.features(), sc.stack.inputs());
    let plan = if consistent && super::simd::enabled() {
        super::simd::field::Plan::new(sc)
    } else {
        None
    };
    let outcome = if let Some(plan) = plan {
        // The engine's arithmetic on one lane: the rows of a batch, bit for bit.
        let isa = crate::batch::select_isa().0;
        let mut pose = vec![0.0; sc.stack.pose_dim()];
        let mut on_sample = |x: &super::simd::kernel::Sample| {
            plan.world_pose(x.state, &mut pose);
            rec.sample_values(x.k, x.t, &pose, x.s, x.u, x.condition);
        };
        let out = super::simd::kernel::simulate_one(
            isa,
            &plan,
            sc,
            &sc.initial_pose,
            &mut on_sample,
            cancel,
        )?;
        rec.flush();
        out
    } else if consistent {
        sc.closed_loop(&sc.controller)
            .run(&sc.initial_pose, Some(&mut rec), cancel)?
    } else {
        Tracker::new(&sc.controller, sc.tolerance, &sc.initial_pose)
            .finish(Some(Status::NumericalFailure))
    };
    Ok(StackTrajectory {
        time: rec.time,
        poses: rec.poses,
        features: rec.features,
        controls: rec.controls,
        condition: rec.condition,
        outcome,
    })
}

/// The landmark chart of the loop state (module docs).
#[derive(Clone, Copy)]
pub(crate) struct Chart<'a> {
    pub stack: &'a Stack,
}

impl Chart<'_> {
    fn space(&self) -> Space {
        self.stack.space()
    }

    pub(super) fn initial_state(&self, pose: &[f64]) -> DVector<f64> {
        let g = Frame::from_vector(self.space(), pose);
        let p0 = g.inverse_transform(&self.stack.landmarks()[0]);
        match self.space() {
            Space::Planar => DVector::from_vec(vec![p0.x, p0.y, pose[2], 0.0]),
            Space::Spatial => {
                let q = UnitQuaternion::from_scaled_axis(Vector3::new(pose[3], pose[4], pose[5]));
                let c = q.coords;
                DVector::from_vec(vec![p0.x, p0.y, p0.z, c[0], c[1], c[2], c[3], 0.0])
            }
        }
    }

    pub(super) fn p0(&self, q: &DVector<f64>) -> Vector3<f64> {
        match self.space() {
            Space::Planar => Vector3::new(q[0], q[1], 0.0),
            Space::Spatial => Vector3::new(q[0], q[1], q[2]),
        }
    }

    pub(super) fn quaternion(q: &DVector<f64>) -> UnitQuaternion<f64> {
        UnitQuaternion::new_normalize(Quaternion::from(Vector4::new(q[3], q[4], q[5], q[6])))
    }

    /// `R`, the body orientation in the world.
    pub(super) fn rotation(&self, q: &DVector<f64>) -> Matrix3<f64> {
        match self.space() {
            Space::Planar => planar_rotation(q[2]),
            Space::Spatial => *Self::quaternion(q).to_rotation_matrix().matrix(),
        }
    }

    /// `p_i = p₀ + Rᵀ (w_i − w₀)`, into `out`.
    pub(super) fn body_points_into(&self, q: &DVector<f64>, out: &mut Vec<Vector3<f64>>) {
        let (r, p0) = (self.rotation(q), self.p0(q));
        out.clear();
        out.extend(self.stack.offsets().iter().map(|o| p0 + r.tr_mul(o)));
    }

    /// `d = w₀ − R p₀` and the orientation, as a pose vector.
    fn world_pose(&self, q: &DVector<f64>) -> Vec<f64> {
        let mut pose = vec![0.0; self.space().pose_dim()];
        self.world_pose_into(q, &mut pose);
        pose
    }

    /// [`Chart::world_pose`] into `out` (`pose_dim` entries).
    pub(super) fn world_pose_into(&self, q: &DVector<f64>, out: &mut [f64]) {
        let d = self.stack.landmarks()[0] - self.rotation(q) * self.p0(q);
        match self.space() {
            Space::Planar => out.copy_from_slice(&[d.x, d.y, q[2]]),
            Space::Spatial => write_spatial_pose(&Self::quaternion(q), &d, out),
        }
    }

    pub(super) fn arc(q: &DVector<f64>) -> f64 {
        q[q.len() - 1]
    }

    /// `q̇` for the body twist `ξ = M u` (module docs), into `out` (state length).
    pub(super) fn rate_into(
        &self,
        q: &DVector<f64>,
        p0: &Vector3<f64>,
        u: &DVector<f64>,
        out: &mut DVector<f64>,
    ) {
        let m = self.stack.robot().actuation();
        let mut xi = [0.0; 6];
        for (t, x) in xi.iter_mut().enumerate().take(m.nrows()) {
            *x = (0..m.ncols()).fold(0.0, |acc, c| acc + m[(t, c)] * u[c]);
        }
        match self.space() {
            Space::Planar => {
                let p_dot = crate::landmark::landmark_jacobian(&nalgebra::Point2::new(p0.x, p0.y))
                    * Vector3::new(xi[0], xi[1], xi[2]);
                out.copy_from_slice(&[
                    p_dot[0],
                    p_dot[1],
                    xi[0],
                    (xi[1] * xi[1] + xi[2] * xi[2]).sqrt(),
                ]);
            }
            Space::Spatial => {
                let xi6 = nalgebra::Vector6::from_column_slice(&xi);
                let p_dot =
                    crate::landmark::landmark_jacobian_se3(&nalgebra::Point3::from(*p0)) * xi6;
                let quat = Quaternion::from(Vector4::new(q[3], q[4], q[5], q[6]));
                let q_dot =
                    (quat * Quaternion::from_imag(xi6.fixed_rows::<3>(0).into_owned())) * 0.5;
                let c = q_dot.coords;
                let v = (xi[3] * xi[3] + xi[4] * xi[4] + xi[5] * xi[5]).sqrt();
                out.copy_from_slice(&[p_dot[0], p_dot[1], p_dot[2], c[0], c[1], c[2], c[3], v]);
            }
        }
    }

    /// Back onto the unit sphere after a step (spatial).
    pub(super) fn renormalise(&self, q: &mut DVector<f64>) {
        if self.space() == Space::Spatial {
            let n = q.rows(3, 4).norm();
            q.rows_mut(3, 4).unscale_mut(n);
        }
    }
}

/// One evaluation of the closed-loop field: the features, the inputs, `cond J` and the least
/// landmark distance, with the buffers that produce them (the landmarks in the body frame,
/// `J`, the law's scratch), reused by every stage of a trajectory so that a stage allocates
/// nothing unless the law needs a full SVD.
pub(crate) struct Eval {
    pub s: DVector<f64>,
    pub u: DVector<f64>,
    pub condition: f64,
    pub nearest: f64,
    pub(super) points: Vec<Vector3<f64>>,
    j: DMatrix<f64>,
    jacobian: JacobianScratch,
    law: LawScratch,
}

impl Eval {
    pub(super) fn new(stack: &Stack) -> Eval {
        let (k, m) = (stack.features(), stack.inputs());
        Eval {
            s: DVector::zeros(k),
            u: DVector::zeros(m),
            condition: f64::NAN,
            nearest: f64::NAN,
            points: Vec::with_capacity(stack.landmarks().len()),
            j: DMatrix::zeros(k, m),
            jacobian: JacobianScratch::new(stack),
            law: LawScratch::new(k, m),
        }
    }
}

/// A trajectory's buffers: the field evaluation, the four RK4 stage rates, the stage state
/// and the next state.
pub(crate) struct Workspace {
    eval: Eval,
    k: Vec<DVector<f64>>,
    stage: DVector<f64>,
    next: DVector<f64>,
    pose: Vec<f64>,
}

impl Workspace {
    fn new(stack: &Stack, state_dim: usize) -> Workspace {
        Workspace {
            eval: Eval::new(stack),
            k: vec![DVector::zeros(state_dim); 4],
            stage: DVector::zeros(state_dim),
            next: DVector::zeros(state_dim),
            pose: vec![0.0; stack.pose_dim()],
        }
    }

    /// Whether this workspace has the buffer sizes of `stack` and a state of `state_dim`.
    fn fits(&self, stack: &Stack, state_dim: usize) -> bool {
        let e = &self.eval;
        e.j.shape() == (stack.features(), stack.inputs())
            && e.jacobian.landmarks() == stack.landmarks().len()
            && self.next.len() == state_dim
            && self.pose.len() == stack.pose_dim()
    }

    /// Runs `f` with this thread's spare workspace if it fits `stack`, else a new one, and
    /// keeps it for the next call: the one-step APIs ([`StackScenario::rk4_step`],
    /// [`StackScenario::closed_loop_rate`]) called in a user's loop allocate only their result.
    fn with_spare<R>(stack: &Stack, state_dim: usize, f: impl FnOnce(&mut Workspace) -> R) -> R {
        thread_local! {
            static SPARE: std::cell::RefCell<Option<Workspace>> =
                const { std::cell::RefCell::new(None) };
        }
        let spare = SPARE
            .with(|s| s.borrow_mut().take())
            .filter(|ws| ws.fits(stack, state_dim));
        let mut ws = spare.unwrap_or_else(|| Workspace::new(stack, state_dim));
        let out = f(&mut ws);
        SPARE.with(|s| *s.borrow_mut() = Some(ws));
        out
    }
}

/// A closed loop with one controller: what `simulate_stack` and each batch row run.
pub(crate) struct ClosedLoop<'a> {
    pub chart: Chart<'a>,
    pub controller: &'a StackController,
    pub dt: f64,
    pub steps: usize,
    pub tolerance: f64,
    pub floor: f64,
}

impl ClosedLoop<'_> {
    /// The field at `q` into `e` and its rate into `rate`; `want_condition` asks for `cond J`
    /// even where the law does not need it.
    pub(crate) fn eval(
        &self,
        q: &DVector<f64>,
        want_condition: bool,
        e: &mut Eval,
        rate: &mut DVector<f64>,
    ) -> std::result::Result<(), Status> {
        let stack = self.chart.stack;
        self.chart.body_points_into(q, &mut e.points);
        e.nearest = stack
            .check(&e.points, Some(self.floor))
            .map_err(|v| v.status())?;
        stack.evaluate_into(&e.points, &mut e.s, Some((&mut e.j, &mut e.jacobian)));
        // A non-finite s or J (an overflow) gives NaN inputs: NumericalFailure either way.
        e.condition =
            self.controller
                .control_into(&e.j, &e.s, want_condition, &mut e.law, &mut e.u);
        if let Some(b) = self.controller.barrier()
            && !b.filter(&e.points, &e.s, &e.j, &mut e.u, &mut e.law.barrier)
        {
            return Err(Status::NumericalFailure);
        }
        if !e.u.as_slice().iter().all(|x| x.is_finite()) {
            return Err(Status::NumericalFailure);
        }
        self.chart.rate_into(q, &e.points[0], &e.u, rate);
        Ok(())
    }

    /// Why the state `q` is outside the barrier's safe set (`hᵢ ≤ 0`), if it is; `None`
    /// without a barrier or where the law's domain is left anyway (the loop reports that).
    fn outside_barrier(&self, q: &DVector<f64>, e: &mut Eval) -> Option<Status> {
        let b = self.controller.barrier()?;
        let stack = self.chart.stack;
        self.chart.body_points_into(q, &mut e.points);
        stack.check(&e.points, Some(self.floor)).ok()?;
        stack.evaluate_into(&e.points, &mut e.s, None);
        let h = b.values(&e.points, &e.s);
        let i = h.iter().position(|h| !(*h > 0.0))?;
        Some(if i < b.bounds().len() {
            Status::TargetLost
        } else {
            Status::Collision
        })
    }

    /// One RK4 step from `q` whose first stage `ws.k[0]` is known (as
    /// `integrator::rk4_step_from`, same arithmetic) into `ws.next`, then the quaternion
    /// renormalised; a non-finite result is a failure.
    pub(crate) fn step(
        &self,
        q: &DVector<f64>,
        ws: &mut Workspace,
    ) -> std::result::Result<(), Status> {
        let dt = self.dt;
        let Workspace {
            eval,
            k,
            stage,
            next,
            ..
        } = ws;
        for (i, h) in [(1, 0.5 * dt), (2, 0.5 * dt), (3, dt)] {
            let (done, rest) = k.split_at_mut(i);
            stage
                .iter_mut()
                .zip(q.iter().zip(done[i - 1].iter()))
                .for_each(|(x, (q, r))| *x = q + r * h);
            self.eval(stage, false, eval, &mut rest[0])?;
        }
        let (k1, k2, k3, k4) = (&k[0], &k[1], &k[2], &k[3]);
        for i in 0..q.len() {
            next[i] = q[i] + (k1[i] + (k2[i] + k3[i]) * 2.0 + k4[i]) * (dt / 6.0);
        }
        self.chart.renormalise(next);
        if next.iter().all(|x| x.is_finite()) {
            Ok(())
        } else {
            Err(Status::NumericalFailure)
        }
    }

    /// Runs the loop from `pose` (validated by the caller) to the end or the first failure
    /// (a recorded sample with an input beyond [`MAX_CONTROL`] is one). `Err` only if
    /// `cancel` was set. A start outside the barrier's safe set stops before the first sample,
    /// as `TargetLost` (a camera feature beyond its bound) or `Collision` (a range).
    pub(crate) fn run(
        &self,
        pose: &[f64],
        mut rec: Option<&mut Recorder>,
        cancel: Option<&AtomicBool>,
    ) -> Result<StackOutcome> {
        let mut tracker = Tracker::new(self.controller, self.tolerance, pose);
        let mut q = self.chart.initial_state(pose);
        let mut ws = Workspace::new(self.chart.stack, q.len());
        let mut stopped = self.outside_barrier(&q, &mut ws.eval);
        for k in 0..=self.steps {
            if stopped.is_some() {
                break;
            }
            if k % CANCEL_POLL_STEPS == 0 && cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                return Err(EvsError::Cancelled);
            }
            if let Err(status) = self.eval(&q, true, &mut ws.eval, &mut ws.k[0]) {
                stopped = Some(status);
                break;
            }
            let t = k as f64 * self.dt;
            self.chart.world_pose_into(&q, &mut ws.pose);
            tracker.record(t, &ws.pose, Chart::arc(&q), &ws.eval);
            if let Some(r) = rec.as_deref_mut() {
                r.sample(k, t, &ws.pose, &ws.eval);
            }
            if ws.eval.u.iter().any(|x| x.abs() > MAX_CONTROL) {
                stopped = Some(Status::NumericalFailure);
                break;
            }
            if k == self.steps {
                break;
            }
            match self.step(&q, &mut ws) {
                Ok(()) => std::mem::swap(&mut q, &mut ws.next),
                Err(status) => {
                    stopped = Some(status);
                    break;
                }
            }
        }
        if let Some(r) = rec {
            r.flush();
        }
        Ok(tracker.finish(stopped))
    }
}

/// Constraint `i` of barrier `b` with its value `h`, for messages.
fn describe_constraint(stack: &Stack, b: &super::StackBarrier, i: usize, h: f64) -> String {
    match b.bounds().get(i) {
        Some(&(r, bound)) => {
            format!("feature {r} is beyond the view bound ±{bound:?} (h = 1 − (s/b)² = {h:?})")
        }
        None if b.method() == super::BarrierMethod::Map => {
            let r = b.range_rows()[i - b.bounds().len()];
            format!(
                "range feature {r} is within barrier.min_range = {:?} (h = δ − δ_min = {h:?})",
                b.min_range()
            )
        }
        None => {
            let l = i - b.bounds().len();
            format!(
                "landmark {l} of {} is within barrier.min_range = {:?} (h = ρ − δ_min = {h:?})",
                stack.landmarks().len(),
                b.min_range()
            )
        }
    }
}

/// Records the history: every `every`-th sample, and the last one however the run ends.
pub(crate) struct Recorder {
    every: usize,
    time: Vec<f64>,
    poses: Vec<f64>,
    features: Vec<f64>,
    controls: Vec<f64>,
    condition: Vec<f64>,
    /// The latest sample not recorded yet (`pending`), kept in place of a copy per step.
    pending: bool,
    last: (f64, Vec<f64>, Vec<f64>, Vec<f64>, f64),
}

impl Recorder {
    fn new(sc: &StackScenario, every: usize) -> Recorder {
        // Reserve what is cheap; a huge history grows as it is recorded.
        let cap = (sc.steps / every + 2).min(1 << 16);
        let (d, k, m) = (sc.stack.pose_dim(), sc.stack.features(), sc.stack.inputs());
        Recorder {
            every,
            time: Vec::with_capacity(cap),
            poses: Vec::with_capacity(d * cap),
            features: Vec::with_capacity(k * cap),
            controls: Vec::with_capacity(m * cap),
            condition: Vec::with_capacity(cap),
            pending: false,
            last: (f64::NAN, vec![0.0; d], vec![0.0; k], vec![0.0; m], f64::NAN),
        }
    }

    fn sample(&mut self, k: usize, t: f64, pose: &[f64], e: &Eval) {
        self.sample_values(k, t, pose, e.s.as_slice(), e.u.as_slice(), e.condition);
    }

    pub(super) fn sample_values(
        &mut self,
        k: usize,
        t: f64,
        pose: &[f64],
        s: &[f64],
        u: &[f64],
        condition: f64,
    ) {
        if k.is_multiple_of(self.every) {
            self.pending = false;
            self.push(t, pose, s, u, condition);
        } else {
            self.pending = true;
            let last = &mut self.last;
            last.0 = t;
            last.1.copy_from_slice(pose);
            last.2.copy_from_slice(s);
            last.3.copy_from_slice(u);
            last.4 = condition;
        }
    }

    fn push(&mut self, t: f64, pose: &[f64], s: &[f64], u: &[f64], c: f64) {
        self.time.push(t);
        self.poses.extend_from_slice(pose);
        self.features.extend_from_slice(s);
        self.controls.extend_from_slice(u);
        self.condition.push(c);
    }

    pub(super) fn flush(&mut self) {
        if std::mem::take(&mut self.pending) {
            let (t, pose, s, u, c) = std::mem::take(&mut self.last);
            self.push(t, &pose, &s, &u, c);
        }
    }
}

/// Outcome metrics sample by sample, by the rules of [`crate::simulation::OutcomeTracker`]
/// (which is specific to the 2×2 features, hence this twin).
pub(super) struct Tracker {
    tolerance: f64,
    desired: DVector<f64>,
    /// `s − s*`.
    diff: DVector<f64>,
    inside_since: Option<f64>,
    samples: usize,
    out: StackOutcome,
}

impl Tracker {
    pub(super) fn new(controller: &StackController, tolerance: f64, pose: &[f64]) -> Tracker {
        Tracker {
            tolerance,
            desired: controller.desired().clone(),
            diff: DVector::zeros(controller.features()),
            inside_since: None,
            samples: 0,
            out: StackOutcome {
                status: Status::NotConverged,
                converged: false,
                convergence_time: f64::NAN,
                final_pose: pose.to_vec(),
                final_features: vec![f64::NAN; controller.features()],
                final_error: vec![f64::NAN; controller.features()],
                path_length: 0.0,
                min_range: f64::INFINITY,
                max_condition: f64::NEG_INFINITY,
                peak_input: vec![0.0; controller.inputs()],
                samples: 0,
            },
        }
    }

    pub(super) fn record(&mut self, t: f64, pose: &[f64], arc: f64, e: &Eval) {
        let o = &mut self.out;
        o.path_length = arc;
        o.final_pose.copy_from_slice(pose);
        o.final_features.copy_from_slice(e.s.as_slice());
        self.diff.copy_from(&e.s);
        self.diff -= &self.desired;
        let err2 = self.diff.norm_squared();
        o.final_error.copy_from_slice(self.diff.as_slice());
        o.min_range = o.min_range.min(e.nearest);
        o.max_condition = o.max_condition.max(e.condition);
        for (p, u) in o.peak_input.iter_mut().zip(e.u.iter()) {
            *p = p.max(u.abs());
        }
        self.samples += 1;
        if err2 < self.tolerance * self.tolerance {
            self.inside_since.get_or_insert(t);
        } else {
            self.inside_since = None;
        }
    }

    pub(super) fn finish(mut self, stopped: Option<Status>) -> StackOutcome {
        let o = &mut self.out;
        if self.samples == 0 {
            // Nothing was observed: no features, no metrics (as the 2×2 path reports).
            o.min_range = f64::NAN;
            o.max_condition = f64::NAN;
            o.peak_input.fill(f64::NAN);
        }
        o.samples = self.samples;
        let (status, since) = resolve_status(stopped, self.inside_since);
        o.status = status;
        if let Some(t) = since {
            o.convergence_time = t;
        }
        o.converged = o.status == Status::Converged;
        self.out
    }
}

#[cfg(test)]
mod tests;
