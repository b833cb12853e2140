//! The closed loop: a unicycle under the extended-visual-servoing law, integrated by RK4
//! (paper §5). The control law is evaluated at every RK4 stage, so the integrated system is
//! the continuous-time closed loop, whose features obey `s̃(t) = exp(−K t) s̃(0)` exactly
//! (eq. 16).
//!
//! The loop is integrated in the landmark chart: the state is the target in the body frame
//! `p = ℓ(g)` with the heading `θ` and the arc length travelled, evolving by the paper's
//! landmark kinematics `ṗ = J_ℓ M u` (eqs. 6, 9), `θ̇ = u₂`, `ṡ_arc = |u₁|`. For a fixed
//! target this is the unicycle in different coordinates (the world pose is recovered exactly
//! as `d = p_w − R(θ) p`), and it needs no trigonometry inside the loop, which is what makes
//! the batch engine fast.

// `!(x < b)` is deliberate: it counts NaN as outside the bound.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::controller::{Controller, Law};
use crate::error::{EvsError, Result, finite, nonnegative, positive};
use crate::feature::{Features, feature_map};
use crate::landmark::{landmark_map_xyt, pose_from_landmark};
use nalgebra::{Point2, Vector2, Vector3, Vector4};
use std::sync::atomic::AtomicBool;

/// The integrated state `[p_x, p_y, θ, arc length]`: the target in the body frame (m), the
/// heading (rad), the distance travelled (m).
pub type LoopState = Vector4<f64>;

/// Why a closed loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Status {
    /// Ran to the end with `‖s − s*‖ < tolerance` from `convergence_time` on.
    Converged = 0,
    /// Ran to the end, error still above the tolerance (or re-entered it).
    NotConverged = 1,
    /// The target left the half-plane in front of the camera (`x ≤ 0`).
    TargetLost = 2,
    /// The range fell to `min_range` or below.
    Collision = 3,
    /// The state or the control became non-finite, or the control exceeded [`MAX_CONTROL`].
    NumericalFailure = 4,
}

impl Status {
    pub const ALL: [Status; 5] = [
        Status::Converged,
        Status::NotConverged,
        Status::TargetLost,
        Status::Collision,
        Status::NumericalFailure,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Status::Converged => "converged",
            Status::NotConverged => "not_converged",
            Status::TargetLost => "target_lost",
            Status::Collision => "collision",
            Status::NumericalFailure => "numerical_failure",
        }
    }

    pub fn from_code(code: u8) -> Option<Status> {
        Status::ALL.get(code as usize).copied()
    }
}

/// The checks every closed loop (the 2×2 [`Scenario`] and the general stacks') makes of its
/// step, duration, tolerance and minimum range: `dt > 0`, `duration ≥ dt`, `tolerance > 0`,
/// `min_range ≥ 0`, all finite.
pub(crate) fn check_loop_parameters(
    dt: f64,
    duration: f64,
    tolerance: f64,
    min_range: f64,
) -> Result<()> {
    positive("dt", dt)?;
    finite("duration", duration)?;
    if duration < dt {
        return Err(EvsError::invalid(
            "duration",
            duration,
            format!("must be at least one step (dt = {dt:?})"),
        ));
    }
    positive("tolerance", tolerance)?;
    nonnegative("min_range", min_range)?;
    Ok(())
}

/// The number of RK4 steps, `round(duration / dt)`, refused above 10⁹.
pub(crate) fn step_count(dt: f64, duration: f64) -> Result<usize> {
    let steps = (duration / dt).round();
    if steps > 1e9 {
        return Err(EvsError::invalid(
            "duration",
            duration,
            format!("duration / dt = {steps:e} steps is too many"),
        ));
    }
    Ok(steps as usize)
}

/// Everything that defines one closed loop. Construct with [`Scenario::new`], which validates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scenario {
    /// Target position `p_w` in the world frame (m).
    pub target: Point2<f64>,
    /// Initial pose `[x, y, θ]` (m, m, rad).
    pub initial_pose: Vector3<f64>,
    pub controller: Controller,
    /// Integration (and recording) step (s).
    pub dt: f64,
    /// Number of RK4 steps: `round(duration / dt)`.
    pub steps: usize,
    /// Convergence tolerance on `‖s − s*‖₂`.
    pub tolerance: f64,
    /// Range at or below which the run stops as a collision (m).
    pub min_range: f64,
}

impl Scenario {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        target: Point2<f64>,
        initial_pose: Vector3<f64>,
        controller: Controller,
        dt: f64,
        duration: f64,
        tolerance: f64,
        min_range: f64,
    ) -> Result<Self> {
        finite("target[0]", target.x)?;
        finite("target[1]", target.y)?;
        for (k, name) in [
            "initial_pose[0] (x)",
            "initial_pose[1] (y)",
            "initial_pose[2] (theta)",
        ]
        .iter()
        .enumerate()
        {
            finite(name, initial_pose[k])?;
        }
        check_loop_parameters(dt, duration, tolerance, min_range)?;
        if controller.desired()[1] <= min_range {
            return Err(EvsError::invalid(
                "desired[1] (delta*)",
                controller.desired()[1],
                format!("must exceed min_range = {min_range:?}"),
            ));
        }
        let steps = step_count(dt, duration)?;
        let sc = Scenario {
            target,
            initial_pose,
            controller,
            dt,
            steps,
            tolerance,
            min_range,
        };
        sc.check_start(&initial_pose)?;
        Ok(sc)
    }

    /// Validates a start pose against this scenario: target strictly in front of the camera,
    /// farther than `min_range`, and finite features and control there (a start so extreme
    /// that they overflow is refused rather than simulated for zero samples).
    pub fn check_start(&self, pose: &Vector3<f64>) -> Result<()> {
        let p = landmark_map_xyt(pose, &self.target);
        let at = || {
            format!(
                "initial_pose = [{:?}, {:?}, {:?}]",
                pose[0], pose[1], pose[2]
            )
        };
        if !(p.x.is_finite() && p.y.is_finite()) {
            return Err(EvsError::OutOfDomain(format!(
                "the target's body-frame position overflows at the start: p = [{:?}, {:?}] ({})",
                p.x,
                p.y,
                at()
            )));
        }
        // The loop's own test of its first sample (`simulate` and the batch engine run the same
        // arithmetic), so that a start is refused here exactly where a batch row stops there.
        let range = p.x.mul_add(p.x, p.y * p.y).sqrt();
        match crate::batch::start_status(self, pose) {
            None => {}
            // At the robot is the clearer message for a start that is both.
            Some(Status::Collision | Status::TargetLost)
                if range <= self.min_range.max(RANGE_FLOOR) =>
            {
                return Err(EvsError::OutOfDomain(format!(
                    "target is at the robot at the start: range = {range:?} \
                     <= min_range = {:?} ({})",
                    self.min_range,
                    at()
                )));
            }
            Some(Status::TargetLost) => {
                return Err(EvsError::OutOfDomain(format!(
                    "target is behind the camera at the start: body x = {:?} <= 0 ({})",
                    p.x,
                    at()
                )));
            }
            Some(_) => {
                let (s, u) = match self.observe(&Vector4::new(p.x, p.y, pose[2], 0.0)) {
                    Ok((_, s)) => (s, self.controller.step_unchecked(&s)),
                    Err(_) => (Vector2::repeat(f64::NAN), Vector2::repeat(f64::NAN)),
                };
                return Err(EvsError::OutOfDomain(format!(
                    "the features or the control overflow at the start: s = [{:?}, {:?}], \
                     u = [{:?}, {:?}] ({})",
                    s[0],
                    s[1],
                    u[0],
                    u[1],
                    at()
                )));
            }
        }
        if let Some(status) = self.outside_safe_set(&p) {
            let Law::Barrier(b) = self.controller.law() else {
                unreachable!("only the barrier law has a safe set")
            };
            let set = b.set();
            let s = feature_map(&p, self.controller.focal_length());
            return Err(EvsError::OutOfDomain(format!(
                "the start is outside the barrier's safe set Ω = {{|γ| < {:?}, δ > {:?}}} \
                 ({}): s = [{:?}, {:?}] ({})",
                set.bearing_bound(),
                set.min_range(),
                if status == Status::TargetLost {
                    "bearing"
                } else {
                    "range"
                },
                s[0],
                s[1],
                at()
            )));
        }
        Ok(())
    }

    /// Under the barrier law, the status of a start whose features lie outside the safe set
    /// (seen from the body-frame target `p`): `TargetLost` for a bearing beyond the bound,
    /// `Collision` for a range at or below the minimum. `None` for the proportional law, for a
    /// start inside the set, and for one outside the feature map's domain (`observe` says why).
    /// The sweeps report such starts as they report starts behind the camera: no samples.
    pub fn outside_safe_set(&self, p: &Point2<f64>) -> Option<Status> {
        let Law::Barrier(b) = self.controller.law() else {
            return None;
        };
        let Ok((_, s)) = self.observe(&Vector4::new(p.x, p.y, 0.0, 0.0)) else {
            return None;
        };
        let set = b.set();
        if !(s[0].abs() < set.bearing_bound()) {
            Some(Status::TargetLost)
        } else if !(s[1] > set.min_range()) {
            Some(Status::Collision)
        } else {
            None
        }
    }

    pub fn duration(&self) -> f64 {
        self.steps as f64 * self.dt
    }

    /// The loop state at the start: `ℓ(g₀)`, `θ₀`, no distance travelled.
    pub fn initial_state(&self) -> LoopState {
        let p = landmark_map_xyt(&self.initial_pose, &self.target);
        Vector4::new(p.x, p.y, self.initial_pose[2], 0.0)
    }

    /// The world pose `[x, y, θ]` of a loop state.
    #[inline]
    pub fn world_pose(&self, q: &LoopState) -> Vector3<f64> {
        pose_from_landmark(&Point2::new(q[0], q[1]), q[2], &self.target)
    }

    /// The world pose `[x, y, θ]` of a loop state when the target is at `p_w`: a moving
    /// target's position at the state's time (`d = p_w(t) − R(θ) p`).
    #[inline]
    pub fn world_pose_at(&self, q: &LoopState, p_w: &Point2<f64>) -> Vector3<f64> {
        pose_from_landmark(&Point2::new(q[0], q[1]), q[2], p_w)
    }

    /// Features seen from state `q`, or why the law is undefined there.
    #[inline]
    pub fn observe(&self, q: &LoopState) -> std::result::Result<(Point2<f64>, Features), Status> {
        let p = Point2::new(q[0], q[1]);
        if !(p.x.is_finite() && p.y.is_finite()) {
            return Err(Status::NumericalFailure);
        }
        if p.x <= 0.0 {
            return Err(Status::TargetLost);
        }
        let s = feature_map(&p, self.controller.focal_length());
        if s[1] <= self.min_range.max(RANGE_FLOOR) {
            return Err(Status::Collision);
        }
        Ok((p, s))
    }

    /// The closed-loop vector field `q̇ = f(q)` with the control law in the loop:
    /// `ṗ = J_ℓ(p) M u`, `θ̇ = u₂`, arc-length rate `|u₁|`, with `u = J(s)⁻¹ K (s* − s)` (or
    /// the barrier law's `u = J(s)⁻¹ ṡ*`, [`crate::safe`]).
    #[inline]
    pub fn closed_loop_rate(&self, q: &LoopState) -> std::result::Result<LoopState, Status> {
        let (p, s) = self.observe(q)?;
        let u = self.controller.step_unchecked(&s);
        if !(u[0].is_finite() && u[1].is_finite()) {
            return Err(Status::NumericalFailure);
        }
        Ok(loop_rate(&p, &u))
    }
}

/// `q̇` of the loop state for the body-frame target `p` under control `u`:
/// `ṗ = J_ℓ(p) M u = [−u₁ + y u₂, −x u₂]` (eq. 9 with the unicycle's `M`), `θ̇ = u₂` and the
/// speed `|u₁|`. Written out, because the product of the 2 × 3 and 3 × 2 matrices spends
/// 16 multiplications on zeros and ones (it made the real loop 15 % slower); equal to the
/// composed maps (`tests::loop_rate_is_the_composed_maps`).
#[inline]
pub(crate) fn loop_rate(p: &Point2<f64>, u: &Vector2<f64>) -> LoopState {
    Vector4::new(-u[0] + p.y * u[1], -p.x * u[1], u[1], u[0].abs())
}

/// The largest control a run may record, in each input (`|u₁|` in m/s, `|u₂|` in rad/s; in a
/// stack, every `|u_i|` in the units of that robot's input): a sample whose control exceeds
/// it is recorded and ends the run with [`Status::NumericalFailure`]. Every loop applies it,
/// in `simulate` and in the batch paths alike: the ideal 2×2 loop ([`simulate`],
/// [`crate::batch`]), the realistic one ([`crate::realism`], on the control the actuator
/// applies) and the stack loop ([`crate::stack`]). 10⁹ is three times the speed of light,
/// and a thousand km/s in millimetres: no robot's command in any unit of length, only the
/// mark of a loop that has left every physically meaningful range (a target almost on the
/// image plane, `x → 0`, asks for `|u| ∝ (y/x)²`, and the rates that come from it are
/// round-off).
pub const MAX_CONTROL: f64 = 1e9;

/// How often (in steps) every running loop (a trajectory, or a block of the batch kernel)
/// looks at its cancel flag: a relaxed load every 64 steps costs nothing measurable, and 64
/// steps of the slowest loop take well under a millisecond.
pub const CANCEL_POLL_STEPS: usize = 64;

/// Ranges at or below this are a collision whatever `min_range` says: the bearing and the
/// law are undefined at the target itself.
pub const RANGE_FLOOR: f64 = 1e-9;

/// Per-trajectory outcome metrics, updated once per recorded sample. Shared by `simulate`
/// and the batch engine's reference tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    pub status: Status,
    pub final_pose: Vector3<f64>,
    pub final_features: Features,
    /// `s − s*` at the end.
    pub final_error: Features,
    /// Start of the last stretch during which `‖s̃‖ < tolerance` held up to the end; NaN if none.
    pub convergence_time: f64,
    /// Length of the world path (the integrated arc length `∫|u₁| dt`), m.
    pub path_length: f64,
    pub min_range: f64,
    pub max_abs_bearing: f64,
    pub peak_input: Vector2<f64>,
    /// Samples simulated (steps taken + 1).
    pub samples: usize,
}

impl Outcome {
    pub fn converged(&self) -> bool {
        self.status == Status::Converged
    }
}

/// Tracks an [`Outcome`] sample by sample.
#[derive(Debug, Clone, Copy)]
pub struct OutcomeTracker {
    tolerance: f64,
    desired: Features,
    inside_since: Option<f64>,
    out: Outcome,
}

impl OutcomeTracker {
    pub fn new(sc: &Scenario) -> Self {
        OutcomeTracker {
            tolerance: sc.tolerance,
            desired: *sc.controller.desired(),
            inside_since: None,
            out: Outcome {
                status: Status::NotConverged,
                final_pose: sc.initial_pose,
                final_features: Features::zeros(),
                final_error: Features::zeros(),
                convergence_time: f64::NAN,
                path_length: 0.0,
                min_range: f64::INFINITY,
                max_abs_bearing: 0.0,
                peak_input: Vector2::zeros(),
                samples: 0,
            },
        }
    }

    /// Records the sample at time `t`: world pose, arc length so far, features, control.
    pub fn record(
        &mut self,
        t: f64,
        pose: &Vector3<f64>,
        arc: f64,
        s: &Features,
        u: &Vector2<f64>,
    ) {
        self.record_sample(t, arc, s, u);
        self.out.final_pose = *pose;
    }

    /// [`OutcomeTracker::record`] without the world pose, for a loop that works the pose out
    /// (a `sin_cos`) only for its last sample and gives it to
    /// [`OutcomeTracker::set_final_pose`].
    #[inline]
    pub fn record_sample(&mut self, t: f64, arc: f64, s: &Features, u: &Vector2<f64>) {
        let o = &mut self.out;
        o.path_length = arc;
        o.final_features = *s;
        o.final_error = s - self.desired;
        o.min_range = o.min_range.min(s[1]);
        o.max_abs_bearing = o.max_abs_bearing.max(s[0].abs());
        o.peak_input = o.peak_input.sup(&u.abs());
        o.samples += 1;
        if o.final_error.norm_squared() < self.tolerance * self.tolerance {
            self.inside_since.get_or_insert(t);
        } else {
            self.inside_since = None;
        }
    }

    /// The world pose of the last recorded sample (see [`OutcomeTracker::record_sample`]).
    pub fn set_final_pose(&mut self, pose: &Vector3<f64>) {
        self.out.final_pose = *pose;
    }

    /// Closes the record: `stopped` is the reason the run ended early, if it did.
    pub fn finish(mut self, stopped: Option<Status>) -> Outcome {
        if self.out.samples == 0 {
            // Nothing was observed: no features, no metrics (as the batch engine reports).
            let o = &mut self.out;
            o.final_features = Vector2::repeat(f64::NAN);
            o.final_error = Vector2::repeat(f64::NAN);
            o.min_range = f64::NAN;
            o.max_abs_bearing = f64::NAN;
            o.peak_input = Vector2::repeat(f64::NAN);
        }
        let (status, since) = resolve_status(stopped, self.inside_since);
        self.out.status = status;
        if let Some(t) = since {
            self.out.convergence_time = t;
        }
        self.out
    }
}

/// A run's status from the reason it stopped early (`stopped`) and the start of its last
/// stretch within tolerance (`inside_since`): the stop reason if any, else `Converged` (with
/// its convergence time, the second entry) if the run ended within tolerance, else
/// `NotConverged`. Shared by [`OutcomeTracker::finish`] and the stack loop's tracker.
pub(crate) fn resolve_status(
    stopped: Option<Status>,
    inside_since: Option<f64>,
) -> (Status, Option<f64>) {
    match (stopped, inside_since) {
        (Some(reason), _) => (reason, None),
        (None, Some(t)) => (Status::Converged, Some(t)),
        (None, None) => (Status::NotConverged, None),
    }
}

/// The recorded time history of one closed loop, row-major flat arrays of `samples` rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Times (s), `samples` entries.
    pub t: Vec<f64>,
    /// World pose rows `[x, y, θ]`.
    pub pose: Vec<f64>,
    /// Feature rows `[γ, δ]`.
    pub s: Vec<f64>,
    /// Control rows `[u₁, u₂]` applied at each sample.
    pub u: Vec<f64>,
    /// Target in the body frame, rows `[x, y]`.
    pub landmark: Vec<f64>,
    pub outcome: Outcome,
}

impl Trajectory {
    pub fn samples(&self) -> usize {
        self.t.len()
    }
}

/// The most samples [`simulate_decimated`] may record (each takes 88 bytes: about 4.4 GB).
/// Longer histories must be decimated; outcome metrics need no history at all (`batch`).
pub const MAX_RECORDED_SAMPLES: usize = 50_000_000;

/// How many samples [`simulate_decimated`] records for `every`: every `every`-th of the
/// `steps + 1` and the last, at most.
pub fn recorded_samples(sc: &Scenario, every: usize) -> usize {
    sc.steps / every.max(1) + 2
}

/// Simulates one closed loop, recording every step. Stops early (with the reason in
/// `outcome.status`) if an RK4 stage or a sample leaves the domain of the law; the history
/// then ends at the last valid sample, with no NaN rows.
pub fn simulate(sc: &Scenario) -> Trajectory {
    simulate_decimated(sc, 1)
}

/// As [`simulate`], recording every `every`-th sample (and always the last one).
///
/// The loop is the batch engine's in one lane ([`crate::batch`]: the same field, stages,
/// stopping rules and metrics, the same instruction-set independent arithmetic), so the
/// outcome equals a batch row of the same start and gain to the bit.
pub fn simulate_decimated(sc: &Scenario, every: usize) -> Trajectory {
    decimated(sc, every, None).expect("no cancel flag, so the run cannot be cancelled")
}

/// [`simulate_decimated`], stopping with [`EvsError::Cancelled`] within a few dozen steps of
/// `cancel` being set (from another thread: Ctrl-C in Python). Otherwise the same trajectory
/// to the bit (the flag is only read).
pub fn simulate_decimated_cancellable(
    sc: &Scenario,
    every: usize,
    cancel: &AtomicBool,
) -> Result<Trajectory> {
    decimated(sc, every, Some(cancel))
}

fn decimated(sc: &Scenario, every: usize, cancel: Option<&AtomicBool>) -> Result<Trajectory> {
    let every = every.max(1);
    let cap = sc.steps / every + 2;
    let mut tr = Trajectory {
        t: Vec::with_capacity(cap),
        pose: Vec::with_capacity(3 * cap),
        s: Vec::with_capacity(2 * cap),
        u: Vec::with_capacity(2 * cap),
        landmark: Vec::with_capacity(2 * cap),
        outcome: OutcomeTracker::new(sc).out,
    };
    let mut pending = None;
    let outcome = crate::batch::simulate_scalar(
        sc,
        &mut |x| {
            if x.step % every == 0 {
                push_sample(&mut tr, sc, x);
                pending = None;
            } else {
                pending = Some((x.step, x.q, x.s, x.u));
            }
        },
        cancel,
    )?;
    if let Some((step, q, s, u)) = pending {
        let x = crate::batch::Sample { step, q, s, u };
        push_sample(&mut tr, sc, &x);
    }
    tr.outcome = outcome;
    Ok(tr)
}

fn push_sample(tr: &mut Trajectory, sc: &Scenario, x: &crate::batch::Sample) {
    let q = Vector4::from(x.q);
    let p = Point2::new(x.q[0], x.q[1]);
    push_row(
        tr,
        x.step as f64 * sc.dt,
        &sc.world_pose(&q),
        &p,
        &Vector2::from(x.s),
        &Vector2::from(x.u),
    );
}

fn push_row(
    tr: &mut Trajectory,
    t: f64,
    q: &Vector3<f64>,
    p: &Point2<f64>,
    s: &Features,
    u: &Vector2<f64>,
) {
    tr.t.push(t);
    tr.pose.extend_from_slice(q.as_slice());
    tr.s.extend_from_slice(s.as_slice());
    tr.u.extend_from_slice(u.as_slice());
    tr.landmark.extend_from_slice(&[p.x, p.y]);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::Gain;
    use nalgebra::Matrix2;

    fn paper(gain: Gain, dt: f64, duration: f64) -> Scenario {
        let c = Controller::new(1.0, gain, Vector2::new(0.0, 2.0)).unwrap();
        Scenario::new(
            Point2::new(6.0, 3.0),
            Vector3::zeros(),
            c,
            dt,
            duration,
            1e-3,
            0.0,
        )
        .unwrap()
    }

    #[test]
    fn loop_rate_is_the_composed_maps() {
        use crate::actuation::unicycle_actuation;
        use crate::landmark::landmark_jacobian;
        // The written-out ṗ against J_ℓ(p) M u, to the bit (the matrix product's extra terms
        // are exact zeros), over a spread of points and controls.
        let mut r = crate::testing::uniform(3);
        for _ in 0..2000 {
            let p = Point2::new(20.0 * r() - 10.0, 20.0 * r() - 10.0);
            let u = Vector2::new(10.0 * r() - 5.0, 10.0 * r() - 5.0);
            let p_dot = landmark_jacobian(&p) * unicycle_actuation() * u;
            let q = loop_rate(&p, &u);
            assert_eq!(
                [q[0], q[1], q[2], q[3]],
                [p_dot[0], p_dot[1], u[1], u[0].abs()],
                "p {p:?} u {u:?}"
            );
        }
    }

    fn row<const N: usize>(v: &[f64], k: usize) -> [f64; N] {
        v[N * k..N * k + N].try_into().unwrap()
    }

    /// Max over samples of ‖s̃(t) − exp(−K t) s̃(0)‖.
    fn deviation_from_exponential(tr: &Trajectory, k: &Matrix2<f64>, desired: Features) -> f64 {
        let e0 = Vector2::from(row::<2>(&tr.s, 0)) - desired;
        (0..tr.samples())
            .map(|i| {
                let exact = (-k * tr.t[i]).exp() * e0;
                (Vector2::from(row::<2>(&tr.s, i)) - desired - exact).norm()
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn features_decay_as_exact_exponentials() {
        let k = Matrix2::new(1.0, 0.0, 0.0, 0.5);
        let tr = simulate(&paper(Gain::new(k).unwrap(), 0.01, 20.0));
        assert_eq!(tr.outcome.status, Status::Converged);
        assert_eq!(tr.samples(), 2001);
        assert!(deviation_from_exponential(&tr, &k, Vector2::new(0.0, 2.0)) < 1e-8);
    }

    #[test]
    fn non_diagonal_gain_follows_matrix_exponential() {
        let k = Matrix2::new(0.8, 0.3, -0.3, 0.6);
        let tr = simulate(&paper(Gain::new(k).unwrap(), 0.01, 15.0));
        assert!(deviation_from_exponential(&tr, &k, Vector2::new(0.0, 2.0)) < 1e-8);
    }

    #[test]
    fn rk4_global_error_is_fourth_order() {
        // The feature error against the exact exponential at T shrinks ≈16× per halving of dt.
        let k = Matrix2::new(1.0, 0.0, 0.0, 1.0);
        let err = |dt: f64| {
            let tr = simulate(&paper(Gain::new(k).unwrap(), dt, 4.0));
            let n = tr.samples() - 1;
            let e0 = Vector2::from(row::<2>(&tr.s, 0)) - Vector2::new(0.0, 2.0);
            let exact = (-k * tr.t[n]).exp() * e0;
            (Vector2::from(row::<2>(&tr.s, n)) - Vector2::new(0.0, 2.0) - exact).norm()
        };
        let (e1, e2, e3) = (err(0.2), err(0.1), err(0.05));
        let (r1, r2) = (e1 / e2, e2 / e3);
        assert!(
            (12.0..20.0).contains(&r1) && (14.0..18.0).contains(&r2),
            "ratios {r1} {r2} ({e1} {e2} {e3})"
        );
    }

    #[test]
    fn ends_on_the_goal_circle_facing_the_target() {
        let tr = simulate(&paper(Gain::diagonal(1.0, 1.0).unwrap(), 0.01, 20.0));
        let q = tr.outcome.final_pose;
        let to_target = Vector2::new(6.0 - q[0], 3.0 - q[1]);
        assert!((to_target.norm() - 2.0).abs() < 1e-6);
        assert!((to_target.y.atan2(to_target.x) - q[2]).abs() < 1e-6);
        assert!(tr.outcome.convergence_time > 0.0 && tr.outcome.convergence_time < 20.0);
    }

    #[test]
    fn target_lost_stops_without_nan_rows() {
        // A strong, oscillatory gain drives the bearing through the image edge.
        let c = Controller::new(
            1.0,
            Gain::new(Matrix2::new(0.05, 8.0, -8.0, 0.05)).unwrap(),
            Vector2::new(0.0, 2.0),
        )
        .unwrap();
        let sc = Scenario::new(
            Point2::new(6.0, 3.0),
            Vector3::zeros(),
            c,
            0.01,
            20.0,
            1e-3,
            0.0,
        )
        .unwrap();
        let tr = simulate(&sc);
        assert_ne!(tr.outcome.status, Status::Converged);
        assert!(tr.samples() < 2001);
        assert!(
            tr.pose
                .iter()
                .chain(&tr.s)
                .chain(&tr.u)
                .all(|v| v.is_finite())
        );
        assert!(tr.landmark.chunks(2).all(|p| p[0] > 0.0));
    }

    #[test]
    fn rejects_bad_scenarios() {
        let c = Controller::new(
            1.0,
            Gain::diagonal(1.0, 1.0).unwrap(),
            Vector2::new(0.0, 2.0),
        )
        .unwrap();
        let mk = |pose: Vector3<f64>, dt: f64, dur: f64| {
            Scenario::new(Point2::new(6.0, 3.0), pose, c, dt, dur, 1e-3, 0.0)
        };
        assert!(mk(Vector3::new(0.0, 0.0, std::f64::consts::PI), 0.01, 1.0).is_err()); // behind
        assert!(mk(Vector3::new(6.0, 3.0, 0.0), 0.01, 1.0).is_err()); // at the target
        assert!(mk(Vector3::zeros(), 0.0, 1.0).is_err());
        assert!(mk(Vector3::zeros(), 0.1, 0.05).is_err());
        assert!(mk(Vector3::new(f64::NAN, 0.0, 0.0), 0.01, 1.0).is_err());
    }

    /// Max over samples of ‖(ψ(s(t)) − ψ(s*)) − exp(−K t) (ψ(s₀) − ψ(s*))‖ under the barrier law.
    fn barrier_deviation(tr: &Trajectory, k: &Matrix2<f64>, b: &crate::safe::BarrierLaw) -> f64 {
        let w0 = b.psi_error(&Vector2::from(row::<2>(&tr.s, 0)));
        (0..tr.samples())
            .map(|i| {
                (b.psi_error(&Vector2::from(row::<2>(&tr.s, i))) - (-k * tr.t[i]).exp() * w0).norm()
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn barrier_law_makes_psi_decay_as_exact_exponentials() {
        use crate::safe::SafeSet;
        // A 90° field of view (γ_b = 1 > γ₀ = 0.5) and a 0.5 m minimum range; diagonal and
        // non-normal gains (the second with transient growth: ‖exp(−K t)‖ > 1).
        for k in [
            Matrix2::new(1.0, 0.0, 0.0, 0.5),
            Matrix2::new(2.0, 2.5, 0.0, 1.0),
            Matrix2::new(0.8, 0.3, -0.3, 0.6),
        ] {
            for fov in [Some(std::f64::consts::FRAC_PI_2), None] {
                let c =
                    Controller::new(1.0, Gain::new(k).unwrap(), Vector2::new(0.1, 2.0)).unwrap();
                let c = c
                    .with_barrier(SafeSet::from_fov(fov, 1.0, 0.5).unwrap())
                    .unwrap();
                // dt = 5 ms: the non-normal gain runs close to the bearing bound, where ψ bends
                // most.
                let sc = Scenario::new(
                    Point2::new(6.0, 3.0),
                    Vector3::zeros(),
                    c,
                    0.005,
                    15.0,
                    1e-2,
                    0.5,
                )
                .unwrap();
                let tr = simulate(&sc);
                let Law::Barrier(b) = sc.controller.law() else {
                    unreachable!()
                };
                assert_eq!(tr.outcome.status, Status::Converged, "{k} {fov:?}");
                let dev = barrier_deviation(&tr, &k, b);
                assert!(dev < 1e-8, "{k} {fov:?}: {dev}");
                assert!(
                    tr.s.chunks(2)
                        .all(|s| b.set().contains(&Vector2::new(s[0], s[1])))
                );
            }
        }
    }

    #[test]
    fn barrier_start_outside_the_safe_set_is_refused() {
        use crate::safe::SafeSet;
        // The paper's start sees γ₀ = 0.5: outside a 40° field of view (γ_b = 0.364).
        let c = Controller::new(
            1.0,
            Gain::diagonal(1.0, 1.0).unwrap(),
            Vector2::new(0.0, 2.0),
        )
        .unwrap();
        let narrow = c
            .with_barrier(SafeSet::from_fov(Some(40f64.to_radians()), 1.0, 0.0).unwrap())
            .unwrap();
        let err = Scenario::new(
            Point2::new(6.0, 3.0),
            Vector3::zeros(),
            narrow,
            0.01,
            1.0,
            1e-3,
            0.0,
        )
        .unwrap_err();
        assert!(
            matches!(err, EvsError::OutOfDomain(ref m) if m.contains("safe set")),
            "{err}"
        );
        let sc = Scenario {
            controller: c,
            ..Scenario::new(
                Point2::new(6.0, 3.0),
                Vector3::zeros(),
                c,
                0.01,
                1.0,
                1e-3,
                0.0,
            )
            .unwrap()
        };
        // The proportional law has no safe set.
        assert_eq!(sc.outside_safe_set(&Point2::new(6.0, 3.0)), None);
        let sc = Scenario {
            controller: narrow,
            ..sc
        };
        assert_eq!(
            sc.outside_safe_set(&Point2::new(6.0, 3.0)),
            Some(Status::TargetLost)
        );
        assert_eq!(sc.outside_safe_set(&Point2::new(6.0, 0.0)), None);
    }

    #[test]
    fn decimation_keeps_every_kth_and_the_last() {
        let sc = paper(Gain::diagonal(1.0, 1.0).unwrap(), 0.01, 1.0);
        let full = simulate(&sc);
        let dec = simulate_decimated(&sc, 30);
        assert_eq!(
            dec.t,
            [0.0, 0.3, 0.6, 0.9, 1.0]
                .iter()
                .map(|t| (t / 0.01f64).round() * 0.01)
                .collect::<Vec<_>>()
        );
        // NaN-safe equality.
        assert_eq!(format!("{:?}", dec.outcome), format!("{:?}", full.outcome));
        assert_eq!(row::<3>(&dec.pose, 4), row::<3>(&full.pose, 100));
    }

    #[test]
    fn cancellable_run_stops_on_the_flag_and_otherwise_matches() {
        let sc = paper(Gain::diagonal(1.0, 1.0).unwrap(), 0.01, 20.0);
        let flag = AtomicBool::new(false);
        let r = simulate_decimated_cancellable(&sc, 7, &flag).unwrap();
        // NaN-safe equality of every recorded number and the outcome.
        assert_eq!(
            format!("{r:?}"),
            format!("{:?}", simulate_decimated(&sc, 7))
        );
        flag.store(true, std::sync::atomic::Ordering::Relaxed);
        let r = simulate_decimated_cancellable(&sc, 7, &flag);
        assert!(matches!(r, Err(EvsError::Cancelled)), "{r:?}");
        // 10⁹ steps, which would take minutes: the flag is read inside the run.
        let long = paper(Gain::diagonal(1.0, 1.0).unwrap(), 0.01, 1e7);
        let r =
            crate::batch::cancel_mid_run(|f| simulate_decimated_cancellable(&long, 1_000_000, f));
        assert!(matches!(r, Err(EvsError::Cancelled)), "{r:?}");
    }
}
