//! The law `u = J⁽⁻¹⁾ ṡ*` with `ṡ* = −K (s − s*)` (paper eqs. 13, 15): a desired feature
//! velocity that makes the error decay as `exp(−K t)`, mapped to inputs by one of four
//! inversions of the `k × m` interaction matrix `J`.
//!
//! - square, full rank: `J u = ṡ*` exactly, so `ṡ̃ = −K s̃` (eq. 16);
//! - wide (`k < m`), full row rank: `J J⁺ = I`, the same exact decay, with the least-norm `u`;
//! - tall (`k > m`): `ṡ = J J⁺ ṡ*`, the orthogonal projection of `ṡ*` on the range of `J`
//!   (the best achievable feature velocity in the least-squares sense).
//!
//! Near a singularity the pseudo-inverse blows up; damped least squares trades accuracy for
//! bounded inputs, `u = Σᵢ σᵢ/(σᵢ² + μ²) vᵢ uᵢᵀ ṡ*` (Wampler, Nakamura). `Auto` uses the exact
//! inverse while `cond(J) ≤ max_condition` and damps beyond.
//!
//! The closed loop evaluates the law at four RK4 stages per step, so the common cases skip
//! the `DMatrix` SVD (module `small`, no heap allocation): `Exact` and a well-conditioned
//! `Auto` or `PseudoInverse` solve by LU on the stack (square `J`) or Householder QR (tall:
//! least squares; wide: least norm — `J⁺ ṡ*` itself when no singular value is dropped), and
//! take `cond J` from a statically sized SVD of `J` or of its triangular factor. Where `cond J`
//! is not reported (stages 2–4), `Auto` decides on the bound `‖A‖_F ‖A⁻¹‖_F ≥ cond J` and
//! leaves what the bound cannot decide to the SVD. DLS and ill-conditioned or rank-deficient
//! `J` take the SVD path (`control_svd`), as before.

use super::barrier::{BarrierMethod, BarrierScratch, StackBarrier};
use super::composition::Stack;
use super::feature_map::FeatureMap;
use super::law::{AdaptiveGain, Interaction};
use super::small::{
    MAX_INPUTS, Qr, SVD_MAX_ITERATIONS, condition_from, condition_square, lu_solve, problem_scale,
};
use crate::controller::is_positive_definite;
use crate::error::{EvsError, Result, nonnegative};
use nalgebra::{DMatrix, DVector, SVD, Vector3};

/// How `u` is obtained from `J` and `ṡ*`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Inversion {
    /// `cond(J) ≤ max_condition`: [`Inversion::Exact`] if `J` is square, else
    /// [`Inversion::PseudoInverse`]; otherwise [`Inversion::DampedLeastSquares`].
    #[default]
    Auto,
    /// `J u = ṡ*` by LU with partial pivoting; `J` must be square (`k = m`).
    Exact,
    /// `u = J⁺ ṡ*`, Moore–Penrose by SVD, singular values below `1e-12 σ_max` dropped.
    PseudoInverse,
    /// `u = Σᵢ σᵢ/(σᵢ² + μ²) vᵢ uᵢᵀ ṡ*`, `μ` = `damping`.
    DampedLeastSquares,
}

impl Inversion {
    /// `"auto"`, `"exact"`, `"pinv"` or `"dls"`, as the Python layer spells it.
    pub const fn name(self) -> &'static str {
        match self {
            Inversion::Auto => "auto",
            Inversion::Exact => "exact",
            Inversion::PseudoInverse => "pinv",
            Inversion::DampedLeastSquares => "dls",
        }
    }
}

/// What the law reports as `cond Ĵ` at a sample (the outcome's `max_condition`, the
/// trajectory's `condition`). The inversion's decisions (`Auto`'s switch to damping, the
/// pseudo-inverse's fast path) are the exact condition number's in both modes: only the
/// reported value differs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum ConditionMode {
    /// `σ_max / σ_min` of `Ĵ`, by an SVD (the general loop) or one-sided Jacobi (the lanes).
    #[default]
    Exact,
    /// The upper bound `‖A‖_F ‖A⁻¹‖_F` of the square factor `A` of `Ĵ` (`Ĵ` itself if square,
    /// from its LU; else the triangular `R` of the QR of `Ĵ` or `Ĵᵀ`), with
    /// `cond Ĵ ≤ bound ≤ n cond Ĵ`, `n = min(k, m)`; `∞` for a singular or rank-deficient `Ĵ`.
    /// A few times cheaper than the exact value in the lanes (docs/stacks.md, "Condition
    /// number").
    Bound,
}

impl ConditionMode {
    /// `"exact"` or `"bound"`, as the Python layer spells it.
    pub const fn name(self) -> &'static str {
        match self {
            ConditionMode::Exact => "exact",
            ConditionMode::Bound => "bound",
        }
    }

    /// The mode of a name ([`ConditionMode::name`]); errors naming `condition`.
    pub fn from_name(name: &str) -> Result<ConditionMode> {
        match name {
            "exact" => Ok(ConditionMode::Exact),
            "bound" => Ok(ConditionMode::Bound),
            other => Err(EvsError::invalid(
                "condition",
                other,
                "must be \"exact\" (cond J by an SVD) or \"bound\" (the cheap upper bound \
                 ‖A‖_F ‖A⁻¹‖_F of J's square factor)",
            )),
        }
    }
}

/// Singular values below this fraction of `σ_max` count as zero in the pseudo-inverse.
pub const PINV_RCOND: f64 = 1e-12;

/// The law on a stack: gain `K` (`k × k`, positive definite: `xᵀKx > 0`, or adaptive),
/// desired features `s*`, the inversion policy, where `J` is evaluated
/// ([`super::law`]) and, optionally, the barrier that keeps the stack safe
/// ([`super::barrier`]).
#[derive(Debug, Clone, PartialEq)]
pub struct StackController {
    gain: DMatrix<f64>,
    desired: DVector<f64>,
    inversion: Inversion,
    max_condition: f64,
    damping: f64,
    /// What `cond Ĵ` the law reports.
    condition: ConditionMode,
    inputs: usize,
    /// Whether `K` is diagonal, so that `ṡ*` needs only its diagonal.
    diagonal_gain: bool,
    interaction: Interaction,
    /// `J* = J(g*)`, for `Desired` and `Mean`.
    desired_j: Option<DMatrix<f64>>,
    /// `K = λ(‖s − s*‖) I` instead of `gain`.
    adaptive: Option<AdaptiveGain>,
    barrier: Option<StackBarrier>,
    /// The barrier's feature map (its `Map` method), built for `desired`.
    feature_map: Option<FeatureMap>,
}

impl StackController {
    /// Validates the law against `stack`: `gain` is `k × k`, finite and positive definite;
    /// `desired` has `k` finite entries, range entries > 0; `Exact` needs `k = m`;
    /// `max_condition` ≥ 1 (may be `∞`: never damp); `damping` finite, ≥ 0 and with a
    /// finite square (≤ ~1.3e154).
    pub fn new(
        stack: &Stack,
        gain: DMatrix<f64>,
        desired: DVector<f64>,
        inversion: Inversion,
        max_condition: f64,
        damping: f64,
    ) -> Result<StackController> {
        let (k, m) = (stack.features(), stack.inputs());
        check_gain(&gain, k, None)?;
        if desired.len() != k {
            return Err(EvsError::Shape {
                name: "desired",
                got: format!("{} values", desired.len()),
                expected: format!("{k} (one per feature)"),
            });
        }
        if let Some(i) = desired.iter().position(|x| !x.is_finite()) {
            return Err(EvsError::invalid(
                "desired",
                format!("{:?} (entry {i})", desired.as_slice()),
                "must be finite",
            ));
        }
        for (i, s) in stack.sensors().iter().enumerate() {
            let d = desired[stack.feature_offset(i)];
            if matches!(s.model, super::SensorModel::Range) && d <= 0.0 {
                return Err(EvsError::invalid(
                    "desired",
                    format!(
                        "entry {} = {d:?} (range of sensor {i})",
                        stack.feature_offset(i)
                    ),
                    "a range must be > 0",
                ));
            }
        }
        if inversion == Inversion::Exact && k != m {
            return Err(EvsError::Shape {
                name: "inversion",
                got: format!("exact with J of {k} × {m}"),
                expected: "a square J (features = inputs); use pinv, dls or auto".into(),
            });
        }
        if max_condition.is_nan() || max_condition < 1.0 {
            return Err(EvsError::invalid(
                "max_condition",
                max_condition,
                "must be >= 1 (inf: never damp)",
            ));
        }
        nonnegative("damping", damping)?;
        if !(damping * damping).is_finite() {
            // The law divides by σ² + μ²: an infinite μ² makes every input NaN.
            return Err(EvsError::invalid(
                "damping",
                damping,
                "is too large: damping² overflows (keep damping <= 1e154)",
            ));
        }
        let diagonal_gain = is_diagonal(&gain);
        Ok(StackController {
            gain,
            desired,
            inversion,
            max_condition,
            damping,
            condition: ConditionMode::Exact,
            inputs: m,
            diagonal_gain,
            interaction: Interaction::Current,
            desired_j: None,
            adaptive: None,
            barrier: None,
            feature_map: None,
        })
    }

    /// The same law with `J` evaluated as `interaction` says. `Desired` and `Mean` need the
    /// goal pose `desired_pose`, where `J* = J(g*)` is evaluated once; its features must be
    /// `s*` (to `1e-9` relative), and the goal must be in the sensors' domain. `Current`
    /// ignores the pose.
    pub fn with_interaction(
        self,
        stack: &Stack,
        interaction: Interaction,
        desired_pose: Option<&[f64]>,
    ) -> Result<StackController> {
        if self.feature_map.is_some() {
            map_law_fits(interaction, self.inversion)?;
        }
        if interaction == Interaction::Current {
            return Ok(StackController {
                interaction,
                desired_j: None,
                ..self
            });
        }
        let Some(pose) = desired_pose else {
            return Err(EvsError::invalid(
                "desired_pose",
                "None",
                format!(
                    "interaction = {:?} evaluates J at the goal pose: give desired_pose (the \
                     pose whose features are s*) instead of desired features alone",
                    interaction.name()
                ),
            ));
        };
        let s = stack.measure(pose)?;
        let j = stack.interaction_matrix(pose)?;
        if (stack.features(), stack.inputs()) != (self.features(), self.inputs) {
            return Err(EvsError::Shape {
                name: "controller",
                got: format!("{} features × {} inputs", self.features(), self.inputs),
                expected: format!("{} × {} (the stack's)", stack.features(), stack.inputs()),
            });
        }
        let off = (&s - &self.desired).amax();
        if !(off <= 1e-9 * (1.0 + self.desired.amax())) {
            return Err(EvsError::invalid(
                "desired_pose",
                format!("{pose:?}"),
                format!(
                    "its features {:?} are not the desired features {:?}",
                    s.as_slice(),
                    self.desired.as_slice()
                ),
            ));
        }
        Ok(StackController {
            interaction,
            desired_j: Some(j),
            ..self
        })
    }

    /// The same law with the adaptive gain `K = λ(‖s − s*‖₂) I` ([`AdaptiveGain`]);
    /// [`StackController::gain`] is then `λ₀ I`, its value at the goal.
    pub fn with_adaptive_gain(self, gain: AdaptiveGain) -> StackController {
        let k = self.features();
        StackController {
            gain: DMatrix::from_diagonal_element(k, k, gain.lambda_0()),
            diagonal_gain: true,
            adaptive: Some(gain),
            ..self
        }
    }

    /// The same law reporting `cond Ĵ` as `condition` says ([`ConditionMode`]).
    pub fn with_condition(self, condition: ConditionMode) -> StackController {
        StackController { condition, ..self }
    }

    pub fn condition(&self) -> ConditionMode {
        self.condition
    }

    /// The same law filtered by `barrier` (built for `stack`). Errors (`OutOfDomain`) if a
    /// camera feature of `s*` is outside its bound.
    /// With [`BarrierMethod::Map`] the law's rate becomes the map law's
    /// ([`super::feature_map`]); that errors unless `J` is square and the law delivers
    /// `ṡ = ṡ*`: the current interaction and an inversion other than damped least squares.
    pub fn with_barrier(self, stack: &Stack, barrier: StackBarrier) -> Result<StackController> {
        barrier.check_goal(stack, &self.desired)?;
        if barrier.method() == BarrierMethod::Map {
            map_law_fits(self.interaction, self.inversion)?;
        }
        let feature_map = match barrier.method() {
            BarrierMethod::Cbf => None,
            BarrierMethod::Map => Some(FeatureMap::new(
                stack,
                barrier.bounds(),
                barrier.min_range(),
                &self.desired,
            )?),
        };
        Ok(StackController {
            barrier: Some(barrier),
            feature_map,
            ..self
        })
    }

    pub fn interaction(&self) -> Interaction {
        self.interaction
    }

    /// `J*`, where the law evaluates `J` at the goal (`Desired`, `Mean`).
    pub fn desired_interaction_matrix(&self) -> Option<&DMatrix<f64>> {
        self.desired_j.as_ref()
    }

    pub fn adaptive_gain(&self) -> Option<&AdaptiveGain> {
        self.adaptive.as_ref()
    }

    pub fn barrier(&self) -> Option<&StackBarrier> {
        self.barrier.as_ref()
    }

    /// [`StackController::step`], then the barrier's correction (if any) at the landmarks
    /// `points` (body frame, one per landmark of the stack the barrier was built for); `j` is
    /// the current interaction matrix. Without a barrier, `step` itself.
    pub fn step_safe(
        &self,
        points: &[Vector3<f64>],
        j: &DMatrix<f64>,
        s: &DVector<f64>,
    ) -> (DVector<f64>, f64) {
        let (mut u, cond) = self.step(j, s);
        if let Some(b) = &self.barrier {
            let ok = points.len() == b.landmark_count()
                && s.len() == self.features()
                && j.shape() == (self.features(), self.inputs)
                && b.filter(points, s, j, &mut u, &mut BarrierScratch::default());
            if !ok {
                u.fill(f64::NAN);
            }
        }
        (u, cond)
    }

    /// The same law with another gain (validated): one row of a batch.
    pub fn with_gain(&self, gain: DMatrix<f64>) -> Result<StackController> {
        check_gain(&gain, self.desired.len(), None)?;
        Ok(self.with_gain_unchecked(gain))
    }

    pub(crate) fn with_gain_unchecked(&self, gain: DMatrix<f64>) -> StackController {
        StackController {
            diagonal_gain: is_diagonal(&gain),
            gain,
            adaptive: None,
            ..self.clone()
        }
    }

    /// The same law servoing to other desired features (the vision-only baseline's goal in
    /// its own coordinates, [`super::real`]); `desired` has the same length.
    pub(crate) fn with_desired_unchecked(&self, desired: DVector<f64>) -> StackController {
        debug_assert_eq!(desired.len(), self.desired.len());
        StackController {
            desired,
            ..self.clone()
        }
    }

    pub fn gain(&self) -> &DMatrix<f64> {
        &self.gain
    }
    pub fn desired(&self) -> &DVector<f64> {
        &self.desired
    }
    /// Whether `K` is diagonal (the law multiplies by its diagonal alone).
    pub(crate) fn has_diagonal_gain(&self) -> bool {
        self.diagonal_gain
    }

    pub fn inversion(&self) -> Inversion {
        self.inversion
    }
    pub fn max_condition(&self) -> f64 {
        self.max_condition
    }
    pub fn damping(&self) -> f64 {
        self.damping
    }
    /// `k`.
    pub fn features(&self) -> usize {
        self.desired.len()
    }
    /// `m`.
    pub fn inputs(&self) -> usize {
        self.inputs
    }

    /// `ṡ* = K (s* − s)`: the feature velocity under which `s̃ = s − s*` obeys `ṡ̃ = −K s̃`
    /// (with an adaptive gain `K = λ(‖s − s*‖₂) I`).
    /// Under a barrier's map ([`BarrierMethod::Map`]) it is the map law's rate instead.
    pub fn desired_rate(&self, s: &DVector<f64>) -> DVector<f64> {
        let e = &self.desired - s;
        if let Some(map) = &self.feature_map
            && s.len() == self.desired.len()
        {
            let lambda = self.adaptive.as_ref().map(|a| a.value(e.norm()));
            let (mut w, mut rate) = (vec![0.0; s.len()], DVector::zeros(s.len()));
            map.rate_into(
                &self.gain,
                lambda,
                s.as_slice(),
                &mut w,
                rate.as_mut_slice(),
            );
            return rate;
        }
        match &self.adaptive {
            Some(a) => {
                let lambda = a.value(e.norm());
                e * lambda
            }
            None => &self.gain * e,
        }
    }

    /// `(u, cond J)` for the interaction matrix `j` (`k × m`) and the measured `s` (`k`):
    /// the nominal law, with the controller's interaction and gain but without a barrier's
    /// correction, which needs the landmarks ([`StackController::step_safe`]). Never panics:
    /// a `j` or `s` of the wrong shape or not finite, or a singular `J` under `Exact`, gives
    /// NaN inputs (and NaN condition for bad shapes or values), which the
    /// closed loop reports as `NumericalFailure`.
    pub fn step(&self, j: &DMatrix<f64>, s: &DVector<f64>) -> (DVector<f64>, f64) {
        self.control(j, s, true)
    }

    /// [`StackController::step`]; `want_condition = false` lets the law skip `cond J` where
    /// it does not decide anything (the condition is then NaN), as the RK4 stages need only `u`.
    pub(crate) fn control(
        &self,
        j: &DMatrix<f64>,
        s: &DVector<f64>,
        want_condition: bool,
    ) -> (DVector<f64>, f64) {
        thread_local! {
            // The last call's buffers on this thread (`fit` resizes them for another shape),
            // so that a user's loop over `step` allocates only `u`.
            static SPARE: std::cell::RefCell<Option<LawScratch>> =
                const { std::cell::RefCell::new(None) };
        }
        let mut scratch = SPARE
            .with(|c| c.borrow_mut().take())
            .unwrap_or_else(|| LawScratch::new(self.features(), self.inputs));
        let mut u = DVector::zeros(self.inputs);
        let cond = self.control_into(j, s, want_condition, &mut scratch, &mut u);
        SPARE.with(|c| *c.borrow_mut() = Some(scratch));
        (u, cond)
    }

    /// [`StackController::control`] into `u` (length `m`) with the caller's buffers: no heap
    /// allocation unless the law needs a full SVD (DLS, or `cond J` beyond what the fast path
    /// certifies). Returns `cond J`.
    pub(crate) fn control_into(
        &self,
        j: &DMatrix<f64>,
        s: &DVector<f64>,
        want_condition: bool,
        ws: &mut LawScratch,
        u: &mut DVector<f64>,
    ) -> f64 {
        let m = self.inputs;
        if !self.law_inputs_fit(j, s, u) {
            u.fill(f64::NAN);
            return f64::NAN;
        }
        ws.fit(self.desired.len(), m);
        // ṡ* = K (s* − s), in the order of `desired_rate`'s `gemv` (same bits).
        ws.diff.copy_from(&self.desired);
        ws.diff -= s;
        let (diff, rate) = (ws.diff.as_slice(), ws.rate.as_mut_slice());
        if let Some(map) = &self.feature_map {
            // The barrier's map law: ṡ* = −Dψ⁻¹ K (ψ(s̄) − ψ(s*)).
            let lambda = self.adaptive.as_ref().map(|a| a.value(ws.diff.norm()));
            map.rate_into(&self.gain, lambda, s.as_slice(), &mut ws.mapped, rate);
        } else if let Some(a) = &self.adaptive {
            let lambda = a.value(ws.diff.norm());
            rate.iter_mut()
                .zip(diff)
                .for_each(|(out, d)| *out = lambda * d);
        } else {
            self.gain_times(diff, rate);
        }
        let Some(star) = &self.desired_j else {
            return self.solve(j, want_condition, ws, u);
        };
        // Ĵ = J* or ½ (J + J*), in a buffer taken out of `ws` for the solve.
        let mut law_j = std::mem::replace(&mut ws.law_j, DMatrix::zeros(0, 0));
        if law_j.shape() != j.shape() {
            law_j = DMatrix::zeros(j.nrows(), j.ncols());
        }
        match self.interaction {
            Interaction::Mean => law_j
                .iter_mut()
                .zip(j.iter().zip(star.iter()))
                .for_each(|(out, (a, b))| *out = 0.5 * (a + b)),
            _ => law_j.copy_from(star),
        }
        let cond = self.solve(&law_j, want_condition, ws, u);
        ws.law_j = law_j;
        cond
    }

    /// Whether `j` (`k × m`), the feature vector or rate `v` (`k`) and `u` (`m`) have the law's
    /// shapes and `j`, `v` are finite: what the law needs to give finite inputs.
    fn law_inputs_fit(&self, j: &DMatrix<f64>, v: &DVector<f64>, u: &DVector<f64>) -> bool {
        let (k, m) = (self.desired.len(), self.inputs);
        u.len() == m
            && j.shape() == (k, m)
            && v.len() == k
            && j.as_slice()
                .iter()
                .chain(v.as_slice())
                .all(|x| x.is_finite())
    }

    /// `rate = K diff` for the constant gain, in the order of `desired_rate`'s `gemv` (same
    /// bits); a diagonal `K` by its diagonal alone (the off-diagonal terms are exact zeros for
    /// a finite `diff`: the same sums).
    pub(crate) fn gain_times(&self, diff: &[f64], rate: &mut [f64]) {
        let gain = self.gain.as_slice();
        if self.diagonal_gain {
            let k = rate.len();
            rate.iter_mut()
                .zip(diff)
                .enumerate()
                .for_each(|(r, (out, d))| *out = gain[r * (k + 1)] * d);
        } else {
            gemv_columns(gain, diff, rate);
        }
    }

    /// `u = Ĵ⁽⁻¹⁾ ṡ*` for `ṡ*` in `ws.rate` (module docs); returns `cond Ĵ`.
    fn solve(
        &self,
        j: &DMatrix<f64>,
        want_condition: bool,
        ws: &mut LawScratch,
        u: &mut DVector<f64>,
    ) -> f64 {
        if want_condition && self.condition == ConditionMode::Bound {
            // `u` as the exact mode gives it: the fast path where the bound certifies it, else
            // where the exact `cond` allows it, else the SVD; then the bound.
            if self.control_fast(j, false, ws, u.as_mut_slice()).is_none()
                && self.control_fast(j, true, ws, u.as_mut_slice()).is_none()
            {
                let (v, _) = self.control_svd(j, &ws.rate, false);
                u.copy_from(&v);
            }
            return condition_bound(j, ws);
        }
        if let Some(cond) = self.control_fast(j, want_condition, ws, u.as_mut_slice()) {
            return cond;
        }
        let (v, cond) = self.control_svd(j, &ws.rate, want_condition);
        u.copy_from(&v);
        cond
    }

    /// `u = J⁽⁻¹⁾ rate` into `u` by this law's inversion policy, for a given feature rate (a
    /// real loop's feed-forward of a moving landmark): the map [`StackController::control_into`]
    /// applies to `K (s* − s)`. NaN inputs for a `j` or `rate` of the wrong shape or not finite.
    pub(crate) fn invert_rate_into(
        &self,
        j: &DMatrix<f64>,
        rate: &DVector<f64>,
        ws: &mut LawScratch,
        u: &mut DVector<f64>,
    ) {
        let m = self.inputs;
        if !self.law_inputs_fit(j, rate, u) {
            u.fill(f64::NAN);
            return;
        }
        ws.fit(self.desired.len(), m);
        ws.rate.copy_from(rate);
        if self.control_fast(j, false, ws, u.as_mut_slice()).is_some() {
            return;
        }
        let (v, _) = self.control_svd(j, &ws.rate, false);
        u.copy_from(&v);
    }

    /// The law without a `DMatrix` SVD, where that gives the contract's answer (module
    /// [`super::small`]): `Exact`, and `Auto` / `PseudoInverse` on a full-rank `J` whose
    /// condition number is known to be within the policy's limit (`max_condition` for `Auto`;
    /// [`FAST_PINV_LIMIT`] for the pseudo-inverse, far below `1 / PINV_RCOND`, so that no
    /// singular value would be dropped and `J⁺ ṡ*` is the least-squares / least-norm solution,
    /// computed by Householder QR). With `want_condition`, `cond J` is the SVD's, so `Auto`
    /// decides exactly as [`StackController::control_svd`]; without it, `Auto` decides on the
    /// upper bound `‖A‖_F ‖A⁻¹‖_F` of the square factor and leaves the rare undecided cases to
    /// the SVD. `None` hands the step to [`StackController::control_svd`].
    fn control_fast(
        &self,
        j: &DMatrix<f64>,
        want_condition: bool,
        ws: &mut LawScratch,
        u: &mut [f64],
    ) -> Option<f64> {
        let (k, m) = j.shape();
        let square = k == m;
        if m > MAX_INPUTS {
            return None;
        }
        let limit = match self.inversion {
            Inversion::DampedLeastSquares => return None,
            Inversion::Exact => f64::INFINITY,
            Inversion::Auto if square => self.max_condition,
            Inversion::Auto => self.max_condition.min(FAST_PINV_LIMIT),
            Inversion::PseudoInverse => FAST_PINV_LIMIT,
        };
        let rate = ws.rate.as_slice();
        let exact =
            self.inversion == Inversion::Exact || (self.inversion == Inversion::Auto && square);
        if exact {
            let cond = if want_condition {
                condition_square(j.as_slice(), m)
            } else {
                Some(f64::NAN)
            };
            if self.inversion == Inversion::Exact {
                // Never damped: LU whatever cond J is; NaN if singular (or the SVD failed).
                let Some(cond) = cond else {
                    u.fill(f64::NAN);
                    return Some(f64::NAN);
                };
                if lu_solve(j.as_slice(), m, rate, u, false).is_none() {
                    u.fill(f64::NAN);
                }
                return Some(cond);
            }
            let cond = cond?;
            if want_condition {
                if cond.is_nan() || cond > limit {
                    return None;
                }
                // cond ≤ max_condition: LU, NaN if singular (cond = ∞ ≤ max_condition = ∞).
                if lu_solve(j.as_slice(), m, rate, u, false).is_none() {
                    u.fill(f64::NAN);
                }
                return Some(cond);
            }
            let bound = lu_solve(j.as_slice(), m, rate, u, true)?;
            return certified(bound, limit).then_some(f64::NAN);
        }
        // Pseudo-inverse of a full-rank J: QR of J (tall or square) or of Jᵀ (wide).
        let (rows, cols) = if k >= m { (k, m) } else { (m, k) };
        let buffer = &mut ws.qr[..rows * cols];
        if k >= m {
            buffer.copy_from_slice(j.as_slice());
        } else {
            for (c, col) in buffer.chunks_exact_mut(rows).enumerate() {
                col.iter_mut()
                    .zip(j.row(c).iter())
                    .for_each(|(x, v)| *x = *v);
            }
        }
        let qr = Qr::new(buffer, rows, cols)?;
        let cond = if want_condition {
            let cond = if square {
                condition_square(j.as_slice(), m)?
            } else {
                qr.r_dense(&mut ws.square[..cols * cols]);
                condition_square(&ws.square[..cols * cols], cols)?
            };
            if cond.is_nan() || cond > limit {
                return None;
            }
            cond
        } else {
            if !certified(qr.condition_bound(), limit) {
                return None;
            }
            f64::NAN
        };
        let x = &mut ws.work[..rows];
        if k >= m {
            // min ‖J u − ṡ*‖: R u = (Qᵀ ṡ*)[..m].
            x.copy_from_slice(rate);
            qr.apply_qt(x);
            qr.solve_r(x);
            u.copy_from_slice(&x[..m]);
        } else {
            // J = Rᵀ Qᵀ: the least-norm u = Q [R⁻ᵀ ṡ*; 0].
            x[..k].copy_from_slice(rate);
            qr.solve_rt(x);
            x[k..].fill(0.0);
            qr.apply_q(x);
            u.copy_from_slice(x);
        }
        Some(cond)
    }

    /// The contract's law by a `DMatrix` SVD: `cond J` ([`condition_number`]) to decide,
    /// then LU, or the pseudo-inverse or DLS from the SVD with its singular vectors.
    fn control_svd(
        &self,
        j: &DMatrix<f64>,
        rate: &DVector<f64>,
        want_condition: bool,
    ) -> (DVector<f64>, f64) {
        svd_law(
            self.inversion,
            self.max_condition,
            self.damping,
            j,
            rate,
            want_condition,
        )
    }

    /// `(u, cond Ĵ)` for a given `ṡ*` = `rate`: what [`StackController::control_into`] does
    /// once it has the rate (the fast path, else the SVD). NaN for bad shapes or values.
    #[cfg(test)]
    pub(crate) fn control_rate(
        &self,
        j: &DMatrix<f64>,
        rate: &DVector<f64>,
        want_condition: bool,
    ) -> (DVector<f64>, f64) {
        let mut u = DVector::zeros(self.inputs);
        if !self.law_inputs_fit(j, rate, &u) {
            u.fill(f64::NAN);
            return (u, f64::NAN);
        }
        let mut ws = LawScratch::new(self.features(), self.inputs);
        ws.rate.copy_from(rate);
        let cond = self.solve(j, want_condition, &mut ws, &mut u);
        (u, cond)
    }
}

/// [`ConditionMode::Bound`]'s value for a finite `j` (`k × m`): `‖J‖_F ‖J⁻¹‖_F` from the LU of
/// a square `J`, `‖R‖_F ‖R⁻¹‖_F` from the QR of a tall `J` or of a wide `Jᵀ`; `∞` where the
/// factor is singular. (`min(k, m) ≤ MAX_INPUTS`: a robot has at most six inputs.)
fn condition_bound(j: &DMatrix<f64>, ws: &mut LawScratch) -> f64 {
    let (k, m) = j.shape();
    let (rows, cols) = if k >= m { (k, m) } else { (m, k) };
    if cols > MAX_INPUTS {
        return condition_number(j);
    }
    if k == m {
        let zero = [0.0; MAX_INPUTS];
        let mut x = [0.0; MAX_INPUTS];
        return lu_solve(j.as_slice(), m, &zero[..m], &mut x[..m], true).unwrap_or(f64::INFINITY);
    }
    let buffer = &mut ws.qr[..rows * cols];
    if k >= m {
        buffer.copy_from_slice(j.as_slice());
    } else {
        for (c, col) in buffer.chunks_exact_mut(rows).enumerate() {
            col.iter_mut()
                .zip(j.row(c).iter())
                .for_each(|(x, v)| *x = *v);
        }
    }
    Qr::new(buffer, rows, cols).map_or(f64::INFINITY, |qr| qr.condition_bound())
}

/// [`StackController`]'s SVD law (its `control_svd`) for `inversion`, `max_condition` and
/// `damping`: `cond J` ([`condition_number`]) to decide, then LU, or the pseudo-inverse or
/// DLS from the SVD with its singular vectors. `j` is `k × m` and finite, `rate` has `k`
/// finite entries.
pub(crate) fn svd_law(
    inversion: Inversion,
    max_condition: f64,
    damping: f64,
    j: &DMatrix<f64>,
    rate: &DVector<f64>,
    want_condition: bool,
) -> (DVector<f64>, f64) {
    let m = j.ncols();
    let bad = || (DVector::from_element(m, f64::NAN), f64::NAN);
    let (policy, mut cond) = match inversion {
        Inversion::Auto => {
            let cond = condition_number(j);
            if cond.is_nan() {
                return bad();
            }
            let policy = match (cond <= max_condition, j.is_square()) {
                (true, true) => Inversion::Exact,
                (true, false) => Inversion::PseudoInverse,
                (false, _) => Inversion::DampedLeastSquares,
            };
            (policy, cond)
        }
        Inversion::Exact if want_condition => match condition_number(j) {
            c if c.is_nan() => return bad(),
            c => (Inversion::Exact, c),
        },
        other => (other, f64::NAN),
    };
    let u = match policy {
        Inversion::Exact => solve_exact(j, rate),
        _ => {
            // The SVD of 2^−e J, and 2^−e ṡ*, 2^−e μ: the same u, and the weights' σ² + μ²
            // stay in range whatever the scale of J.
            let mu = if policy == Inversion::PseudoInverse {
                0.0
            } else {
                damping
            };
            let scale = problem_scale(j.amax().max(mu));
            let j = j * scale;
            let Some(svd) = SVD::try_new(j.clone(), true, true, f64::EPSILON, SVD_MAX_ITERATIONS)
            else {
                return bad();
            };
            if cond.is_nan() {
                cond = condition_from(svd.singular_values.as_slice());
            }
            let rate = rate * scale;
            if policy == Inversion::PseudoInverse {
                regularised(&j, &svd, &rate, 0.0, PINV_RCOND * svd.singular_values.max())
            } else {
                regularised(&j, &svd, &rate, mu * scale, 0.0)
            }
        }
    };
    (u, cond)
}

/// `rate = K diff` for a column-major `K`, column by column in the order of nalgebra's `gemv`
/// (so the same bits as `desired_rate`'s `K * (s* − s)`).
fn gemv_columns(gain: &[f64], diff: &[f64], rate: &mut [f64]) {
    let mut columns = gain.chunks_exact(rate.len()).zip(diff);
    if let Some((first, d)) = columns.next() {
        rate.iter_mut().zip(first).for_each(|(out, g)| *out = g * d);
    }
    for (column, d) in columns {
        rate.iter_mut()
            .zip(column)
            .for_each(|(out, g)| *out += g * d);
    }
}

fn is_diagonal(k: &DMatrix<f64>) -> bool {
    k.is_square()
        && k.iter()
            .enumerate()
            .all(|(i, &x)| x == 0.0 || i % (k.nrows() + 1) == 0)
}

/// Above this `cond J` the pseudo-inverse is left to the SVD (which drops singular values
/// below `PINV_RCOND σ_max`); below it none is dropped and QR gives the same `J⁺ ṡ*`.
pub(crate) const FAST_PINV_LIMIT: f64 = 1e10;

/// Whether a computed upper bound of `cond J` proves `cond J ≤ limit`: the bound carries the
/// inverse's rounding (`~ n ε cond`), hence the margin, and is trusted only up to
/// [`FAST_PINV_LIMIT`].
pub(crate) fn certified(bound: f64, limit: f64) -> bool {
    bound <= FAST_PINV_LIMIT && bound * (1.0 + 1e-4) <= limit
}

/// The law's buffers for one `k × m` shape, reused across calls.
#[derive(Debug, Clone)]
pub(crate) struct LawScratch {
    /// `s* − s`.
    diff: DVector<f64>,
    /// `ṡ*`.
    rate: DVector<f64>,
    /// The QR factor of `J` or `Jᵀ`.
    qr: Vec<f64>,
    /// A right-hand side of length `max(k, m)`.
    work: Vec<f64>,
    /// The square factor `R`.
    square: [f64; MAX_INPUTS * MAX_INPUTS],
    /// `Ĵ` of the `Mean` (and `Desired`) interaction.
    law_j: DMatrix<f64>,
    /// The barrier's constraints and active set.
    pub(crate) barrier: BarrierScratch,
    /// `ψ(s̄) − ψ(s*)` of the barrier's map law.
    mapped: Vec<f64>,
}

impl LawScratch {
    pub(crate) fn new(k: usize, m: usize) -> LawScratch {
        LawScratch {
            diff: DVector::zeros(k),
            rate: DVector::zeros(k),
            qr: vec![0.0; k * m],
            work: vec![0.0; k.max(m)],
            square: [0.0; MAX_INPUTS * MAX_INPUTS],
            law_j: DMatrix::zeros(k, m),
            barrier: BarrierScratch::default(),
            mapped: vec![0.0; k],
        }
    }

    fn fit(&mut self, k: usize, m: usize) {
        if self.diff.len() != k || self.qr.len() != k * m {
            *self = LawScratch::new(k, m);
        }
    }
}

/// `Ok` if the map law's guarantee can hold under `interaction` and `inversion`: it needs
/// `ṡ = J u = ṡ*`, which a goal interaction (`J*` or a mean instead of `J`) and damping break.
fn map_law_fits(interaction: Interaction, inversion: Inversion) -> Result<()> {
    if interaction != Interaction::Current {
        return Err(EvsError::invalid(
            "interaction",
            interaction.name(),
            "the barrier's map method needs the current J (its guarantee is ṡ = J u = ṡ*): \
             use interaction = \"current\" or barrier.method = \"cbf\"",
        ));
    }
    if inversion == Inversion::DampedLeastSquares {
        return Err(EvsError::invalid(
            "inversion",
            "dls",
            "the barrier's map method needs ṡ = J u = ṡ*, which damping breaks: use \
             \"exact\", \"auto\" or barrier.method = \"cbf\"",
        ));
    }
    Ok(())
}

/// `J u = b` by LU, as `2^−e J u = 2^−e b` ([`problem_scale`], as [`lu_solve`] does); NaN
/// if `J` is singular.
fn solve_exact(j: &DMatrix<f64>, b: &DVector<f64>) -> DVector<f64> {
    let scale = problem_scale(j.amax());
    (j * scale)
        .lu()
        .solve(&(b * scale))
        .unwrap_or_else(|| DVector::from_element(j.ncols(), f64::NAN))
}

/// `x = Σᵢ σᵢ/(σᵢ² + μ²) vᵢ (uᵢᵀ b)` over the singular values `σᵢ > eps` (the others, and a
/// zero `σᵢ` at `μ = 0`, contribute nothing): the pseudo-inverse at `μ = 0`, damped least
/// squares otherwise, i.e. the solution of `(JᵀJ + μ²I) x = Jᵀ b` on the kept directions.
///
/// Then one step of iterative refinement on those normal equations,
/// `x += V diag(1/(σᵢ² + μ²)) Vᵀ (Jᵀ (b − J x) − μ² x)`: nalgebra's `DMatrix` SVD can lose
/// digits on well-conditioned matrices (dimforge/nalgebra#1612: a 2 × 2 with `cond ≈ 4` solved
/// to 7e-10 only), and the refinement restores them with three products by `J` and `V`
/// (`tests::pinv_is_accurate_where_the_svd_is_not`).
fn regularised(
    j: &DMatrix<f64>,
    svd: &SVD<f64, nalgebra::Dyn, nalgebra::Dyn>,
    b: &DVector<f64>,
    mu: f64,
    eps: f64,
) -> DVector<f64> {
    let (Some(u), Some(v_t)) = (&svd.u, &svd.v_t) else {
        unreachable!("SVD computed with U and Vᵀ")
    };
    let weights: Vec<(f64, f64)> = svd
        .singular_values
        .iter()
        .map(|&sigma| {
            let d = sigma * sigma + mu * mu;
            if sigma > eps && d > 0.0 {
                (sigma / d, 1.0 / d)
            } else {
                (0.0, 0.0)
            }
        })
        .collect();
    let mut c = u.tr_mul(b);
    c.iter_mut().zip(&weights).for_each(|(ci, w)| *ci *= w.0);
    let mut x = v_t.tr_mul(&c);
    let g = j.tr_mul(&(b - j * &x)) - &x * (mu * mu);
    let mut d = v_t * g;
    d.iter_mut().zip(&weights).for_each(|(di, w)| *di *= w.1);
    x += v_t.tr_mul(&d);
    x
}

/// `cond(J) = σ_max / σ_min` over the `min(k, m)` singular values; `∞` if `σ_min = 0`, NaN
/// if `J` is not finite or empty. Up to `min(k, m) = 6` without allocating much: the SVD of a
/// square `J` itself (statically sized, the `DMatrix` SVD's values bit for bit), of a tall
/// or wide one through its QR factor `R` (same singular values; the law reports this same
/// number); beyond, or if `R` is singular, the `DMatrix` SVD.
pub fn condition_number(j: &DMatrix<f64>) -> f64 {
    if j.is_empty() || !j.iter().all(|x| x.is_finite()) {
        return f64::NAN;
    }
    let (k, m) = j.shape();
    if k == m && m <= MAX_INPUTS {
        return condition_square(j.as_slice(), m).unwrap_or(f64::NAN);
    }
    if k.min(m) <= MAX_INPUTS {
        let (rows, cols) = (k.max(m), k.min(m));
        let mut buffer = if k >= m {
            j.as_slice().to_vec()
        } else {
            j.transpose().as_slice().to_vec()
        };
        if let Some(qr) = Qr::new(&mut buffer, rows, cols) {
            let mut r = [0.0; MAX_INPUTS * MAX_INPUTS];
            qr.r_dense(&mut r[..cols * cols]);
            if let Some(c) = condition_square(&r[..cols * cols], cols) {
                return c;
            }
        }
    }
    match SVD::try_new(j.clone(), false, false, f64::EPSILON, SVD_MAX_ITERATIONS) {
        Some(svd) => condition_from(svd.singular_values.as_slice()),
        None => f64::NAN,
    }
}

/// Checks rows of `k × k` stack gains by [`crate::controller::is_positive_definite`]:
/// `width` 1 (scalars, `K = g I`), `k` (diagonals) or `k²` (matrices, row-major). Errors
/// naming the first bad row as `gains[first_index + i]` and how many are bad
/// ([`EvsError::InvalidRows`]).
pub fn check_gain_rows(k: usize, gains: &[f64], width: usize, first_index: usize) -> Result<()> {
    let mut scratch = vec![0.0; k * k];
    crate::error::check_rows("gains", gains, width, first_index, |r| {
        if !r.iter().all(|x| x.is_finite()) {
            return Err("must be finite".into());
        }
        let entry = |i: usize, j: usize| {
            if width == k * k {
                r[i * k + j]
            } else if i != j {
                0.0
            } else if width == 1 {
                r[0]
            } else {
                r[i]
            }
        };
        if is_positive_definite(k, entry, &mut scratch) {
            Ok(())
        } else {
            Err("must be positive definite (xᵀKx > 0 for all x ≠ 0)".into())
        }
    })
}

/// A positive-definite `k × k` gain: finite, `xᵀ K x > 0` for all `x ≠ 0`, by
/// [`crate::controller::is_positive_definite`] (the criterion of the 2×2 [`crate::Gain`] too:
/// scale-invariant, exact up to rounding). `row` names a batch row in errors.
pub(crate) fn check_gain(k: &DMatrix<f64>, n: usize, row: Option<usize>) -> Result<()> {
    let at = || row.map(|r| format!("row {r} ")).unwrap_or_default();
    if k.shape() != (n, n) {
        return Err(EvsError::Shape {
            name: "gain",
            got: format!("{}{} × {}", at(), k.nrows(), k.ncols()),
            expected: format!("{n} × {n} (features × features)"),
        });
    }
    let show = || format!("{}{:?} (column-major)", at(), k.as_slice());
    if !k.iter().all(|x| x.is_finite()) {
        return Err(EvsError::invalid("gain", show(), "must be finite"));
    }
    let mut scratch = vec![0.0; n * n];
    if !is_positive_definite(n, |i, j| k[(i, j)], &mut scratch) {
        return Err(EvsError::invalid(
            "gain",
            show(),
            "must be positive definite (xᵀKx > 0 for all x ≠ 0)",
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests;
