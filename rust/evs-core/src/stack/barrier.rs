//! The barrier law on any stack: every camera keeps its landmark in its field of view and
//! every landmark stays farther than `δ_min` from the body origin, with the guarantee of the
//! continuous loop, by control barrier functions (Ames et al., "Control barrier functions:
//! theory and applications", 2019).
//!
//! **The constraints.** Each is a function `hᵢ ≥ 0` of the state whose rate is linear in the
//! inputs, `ḣᵢ = aᵢᵀ u` (in the order of [`StackBarrier::values`]):
//!
//! | what | `hᵢ` | `aᵢᵀ` |
//! |---|---|---|
//! | camera feature `c` (`γ`, image `x`, `y`) within `b` | `1 − (c/b)²` | `−2c/b² J_c` |
//! | landmark `l`'s range `ρ = ‖p_l‖` above `δ_min` | `ρ − δ_min` | `−p_lᵀ M_v / ρ` |
//!
//! (`b = λ tan(fov/2)`; `J_c` is the feature's row of `J`; `ρ` is measured from the body origin.)
//!
//! `|c| < b` is exactly `|atan(c/λ)| < fov/2`, the view of [`super::sensor`] (per image axis
//! for an image point). In the range row `M_v` is the translational rows of `M`: the rotation
//! moves `p_l` orthogonally to itself (`ṗ = p̂ ω − v`, `pᵀ p̂ ω = 0`).
//!
//! **The law.** The nominal input `u₀` (the proportional law with its interaction, gain and
//! inversion) is corrected as little as possible to satisfy every constraint's
//! `ḣᵢ ≥ −α hᵢ`:
//!
//! ```text
//!   u = argmin ½ ‖u − u₀‖²   subject to   aᵢᵀ u ≥ −α max(hᵢ, 0)  for every i,
//! ```
//!
//! solved exactly by a primal active-set method (Nocedal & Wright, Algorithm 16.3) started
//! at `u = 0`, which is always feasible. Every iterate stays feasible, so even a run capped at
//! [`QP_MAX_ITERATIONS`] keeps the constraints. Where no constraint binds, `u = u₀`.
//!
//! **The guarantee.** In the ideal loop `ḣᵢ = aᵢᵀ u ≥ −α hᵢ` exactly, so
//! `hᵢ(t) ≥ hᵢ(0) e^{−αt} > 0`: the features never leave the view and no landmark comes
//! within `δ_min`, for any gain, interaction or inversion (`J` tall, square or wide), because
//! the constraints are on the state and use the current `J`. Sampling, noise, latency and
//! model error weaken it as for the 2×2 barrier (docs/safe_law.md).
//!
//! **The 2×2 law's map**, [`BarrierMethod::Map`] ([`super::feature_map`]), is the other
//! method, where it applies.
//!
//! **Why not the 2×2 law's formula by default.** [`crate::safe`] maps `Ω` onto the plane by a
//! diffeomorphism `ψ` and asks `ṡ* = −Dψ⁻¹ K (ψ(s) − ψ(s*))`; its guarantee needs `ṡ = ṡ*`,
//! i.e. a square invertible `J`, and a safe set that is a box in the features. A general
//! stack has tall `J` (four image points on six inputs: `ṡ = J J⁺ ṡ*` only) and landmarks whose
//! range no sensor measures, so that construction does not carry over; the barrier functions
//! need only `ḣᵢ` linear in `u`. On the `[Bearing, Range]` unicycle both laws keep the same
//! set `Ω = {|γ| < γ_b, δ > δ_min}` (with the sonar at the body origin) and both equal the
//! proportional law to first order at the goal, but their paths differ: this law is the
//! proportional one wherever no constraint binds (`tests::*`).

use super::composition::Stack;
use super::small::MAX_INPUTS;
use super::{SensorModel, Space};
use crate::error::{EvsError, Result, nonnegative};
use nalgebra::{DMatrix, DVector, Vector3};

/// Iteration cap of the active-set solve: far above what `m ≤ 6` inputs need (each iteration
/// adds or drops one constraint); reaching it leaves a feasible, not minimal, `u`.
pub const QP_MAX_ITERATIONS: usize = 64;

/// How a stack's barrier keeps its safe set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BarrierMethod {
    /// Control barrier functions (module docs): the proportional law, corrected as little as
    /// possible; any `J`, every landmark's range.
    #[default]
    Cbf,
    /// The 2×2 law's map of the feature box onto `Rᵏ` ([`super::feature_map`]): the
    /// proportional law in mapped coordinates; a square `J`, the ranges that are features.
    Map,
}

impl BarrierMethod {
    pub fn from_name(name: &str) -> Result<BarrierMethod> {
        match name {
            "cbf" => Ok(BarrierMethod::Cbf),
            "map" => Ok(BarrierMethod::Map),
            other => Err(EvsError::invalid(
                "barrier.method",
                other,
                "must be \"cbf\" (control barrier functions, any J) or \"map\" (the 2×2 \
                 law's feature map, a square J)",
            )),
        }
    }

    pub const fn name(self) -> &'static str {
        match self {
            BarrierMethod::Cbf => "cbf",
            BarrierMethod::Map => "map",
        }
    }
}

/// The barrier of a stack: the view bound of each camera feature, `δ_min`, `α` and the method.
#[derive(Debug, Clone, PartialEq)]
pub struct StackBarrier {
    /// `(feature row, b)` for every feature of a camera with a field of view.
    bounds: Vec<(usize, f64)>,
    /// The feature rows of the range sensors (the `Map` method's range constraints).
    ranges: Vec<usize>,
    method: BarrierMethod,
    min_range: f64,
    rate: f64,
    landmarks: usize,
    inputs: usize,
    /// The translational rows of `M` (`point_dim × m`, column-major).
    translation: Vec<f64>,
    point_dim: usize,
}

impl StackBarrier {
    /// The barrier of `stack`: every camera's features within `λ tan(fov/2)`, `fov` the given
    /// one for every camera or, if `None`, each camera's own (a camera without one is left
    /// free); every landmark farther than `min_range` (m, ≥ 0) from the body origin; `rate` α
    /// (1/s, finite, > 0).
    pub fn new(stack: &Stack, fov: Option<f64>, min_range: f64, rate: f64) -> Result<StackBarrier> {
        if let Some(f) = fov
            && !(f > 0.0 && f < std::f64::consts::PI)
        {
            return Err(EvsError::invalid(
                "barrier.fov",
                f,
                "must lie in (0, π) rad (None: each camera's own)",
            ));
        }
        nonnegative("barrier.min_range", min_range)?;
        if !(rate.is_finite() && rate > 0.0) {
            return Err(EvsError::invalid(
                "barrier.rate",
                rate,
                "must be finite and > 0 (1/s: hᵢ may decay at most as exp(−rate t))",
            ));
        }
        let mut bounds = Vec::new();
        for (i, s) in stack.sensors().iter().enumerate() {
            let Some(lambda) = s.model.focal_length() else {
                continue;
            };
            if let Some(f) = fov.or(s.fov) {
                let b = lambda * (0.5 * f).tan();
                for r in 0..s.features() {
                    bounds.push((stack.feature_offset(i) + r, b));
                }
            }
        }
        let ranges = (0..stack.sensors().len())
            .filter(|&i| matches!(stack.sensors()[i].model, SensorModel::Range))
            .map(|i| stack.feature_offset(i))
            .collect();
        let m = stack.robot().actuation();
        let (pd, rot) = match stack.space() {
            Space::Planar => (2, 1),
            Space::Spatial => (3, 3),
        };
        let mut translation = vec![0.0; pd * m.ncols()];
        for c in 0..m.ncols() {
            for t in 0..pd {
                translation[t + pd * c] = m[(rot + t, c)];
            }
        }
        Ok(StackBarrier {
            bounds,
            ranges,
            method: BarrierMethod::Cbf,
            min_range,
            rate,
            landmarks: stack.landmarks().len(),
            inputs: stack.inputs(),
            translation,
            point_dim: pd,
        })
    }

    /// The same barrier by `method` (`Map` is checked against the stack and the goal when a
    /// controller takes it, [`super::StackController::with_barrier`]).
    pub fn with_method(self, method: BarrierMethod) -> StackBarrier {
        StackBarrier { method, ..self }
    }

    pub fn method(&self) -> BarrierMethod {
        self.method
    }

    /// `δ_min`, m.
    pub fn min_range(&self) -> f64 {
        self.min_range
    }

    /// `α`, 1/s.
    pub fn rate(&self) -> f64 {
        self.rate
    }

    /// The number of landmarks of the stack it was built for.
    pub fn landmark_count(&self) -> usize {
        self.landmarks
    }

    /// The number of constraints: the bounded camera features, then one per landmark (`Cbf`)
    /// or one per range feature (`Map`).
    pub fn constraint_count(&self) -> usize {
        self.bounds.len()
            + match self.method {
                BarrierMethod::Cbf => self.landmarks,
                BarrierMethod::Map => self.ranges.len(),
            }
    }

    /// The feature rows of the range sensors.
    pub fn range_rows(&self) -> &[usize] {
        &self.ranges
    }

    /// `(feature row, b)` of every bounded camera feature, in constraint order.
    pub fn bounds(&self) -> &[(usize, f64)] {
        &self.bounds
    }

    /// Errors (`OutOfDomain`) unless every camera feature of `s*` lies within its bound and
    /// every range of a sensor at the body origin (whose range is its landmark's `ρ`) exceeds
    /// `δ_min`: the goal must be inside the safe set, as far as `s*` tells.
    pub(crate) fn check_goal(&self, stack: &Stack, desired: &DVector<f64>) -> Result<()> {
        for (i, sensor) in stack.sensors().iter().enumerate() {
            let r = stack.feature_offset(i);
            let at_origin = *sensor.mount.translation() == Vector3::zeros();
            if matches!(sensor.model, SensorModel::Range)
                && at_origin
                && !(desired[r] > self.min_range)
            {
                return Err(EvsError::OutOfDomain(format!(
                    "the goal's range {r} (sensor {i}) = {:?} is not beyond the barrier's \
                     min_range = {:?}",
                    desired[r], self.min_range
                )));
            }
        }
        for &(r, b) in &self.bounds {
            if !(desired[r].abs() < b) {
                return Err(EvsError::OutOfDomain(format!(
                    "the goal's feature {r} ({}) = {:?} is outside the barrier's bound ±{b:?} \
                     (λ tan(fov/2))",
                    feature_name(stack, r),
                    desired[r]
                )));
            }
        }
        Ok(())
    }

    /// `hᵢ` and `aᵢ` (row-major `n × m` into `a`) at the landmarks `points` (body frame), the
    /// features `s` and the current interaction matrix `j`.
    pub(crate) fn constraints(
        &self,
        points: &[Vector3<f64>],
        s: &DVector<f64>,
        j: &DMatrix<f64>,
        h: &mut Vec<f64>,
        a: &mut Vec<f64>,
    ) {
        let m = self.inputs;
        h.clear();
        a.clear();
        for &(r, b) in &self.bounds {
            let c = s[r] / b;
            h.push((1.0 - c) * (1.0 + c));
            let scale = -2.0 * c / b;
            a.extend((0..m).map(|col| scale * j[(r, col)]));
        }
        let pd = self.point_dim;
        for p in points {
            let rho = p.norm();
            h.push(rho - self.min_range);
            a.extend((0..m).map(|col| {
                let mv = &self.translation[pd * col..pd * (col + 1)];
                -(0..pd).fold(0.0, |acc, t| acc + p[t] * mv[t]) / rho
            }));
        }
    }

    /// `hᵢ` at the landmarks `points` (body frame) and features `s`: all `≥ 0` inside the safe
    /// set. `Map`: the bounded camera features' `1 − (c/b)²`, then each range feature's
    /// `δ − δ_min`.
    pub fn values(&self, points: &[Vector3<f64>], s: &DVector<f64>) -> Vec<f64> {
        if self.method == BarrierMethod::Map {
            // The feature box: the bounded camera features, then each range feature.
            let view = self.bounds.iter().map(|&(r, b)| {
                let c = s[r] / b;
                (1.0 - c) * (1.0 + c)
            });
            return view
                .chain(self.ranges.iter().map(|&r| s[r] - self.min_range))
                .collect();
        }
        let (mut h, mut a) = (Vec::new(), Vec::new());
        let j = DMatrix::zeros(s.len(), self.inputs);
        self.constraints(points, s, &j, &mut h, &mut a);
        h
    }

    /// Corrects the nominal `u` in place to the least change that satisfies every
    /// `aᵢᵀ u ≥ −α max(hᵢ, 0)` (module docs). Returns `false` only if `u` was not finite.
    pub(crate) fn filter(
        &self,
        points: &[Vector3<f64>],
        s: &DVector<f64>,
        j: &DMatrix<f64>,
        u: &mut DVector<f64>,
        ws: &mut BarrierScratch,
    ) -> bool {
        if !u.iter().all(|x| x.is_finite()) {
            return false;
        }
        if self.method == BarrierMethod::Map {
            return true; // the map law is already safe (the controller's rate)
        }
        self.constraints(points, s, j, &mut ws.h, &mut ws.a);
        if !ws.h.iter().chain(&ws.a).all(|x| x.is_finite()) {
            return false;
        }
        let m = self.inputs;
        // Unit rows: the same feasible set, better conditioned working-set systems.
        ws.b.clear();
        for (row, h) in ws.a.chunks_exact_mut(m).zip(&ws.h) {
            let norm = row.iter().map(|x| x * x).sum::<f64>().sqrt();
            let bound = -self.rate * h.max(0.0);
            if norm > 0.0 {
                row.iter_mut().for_each(|x| *x /= norm);
                ws.b.push(bound / norm);
            } else {
                ws.b.push(bound.min(0.0)); // 0 ≥ b: never binds
            }
        }
        ws.u0.clear();
        ws.u0.extend_from_slice(u.as_slice());
        project(&ws.a, &ws.b, &ws.u0, u.as_mut_slice(), &mut ws.active);
        true
    }
}

/// A readable name of feature row `r` of `stack`, for messages.
fn feature_name(stack: &Stack, r: usize) -> String {
    let i = (0..stack.sensors().len())
        .rev()
        .find(|&i| stack.feature_offset(i) <= r)
        .unwrap_or(0);
    let s = &stack.sensors()[i];
    let axis = match s.model {
        SensorModel::ImagePoint { .. } => ["x", "y"][r - stack.feature_offset(i)],
        _ => "",
    };
    format!("sensor {i} {}{axis}", s.model.name())
}

/// The buffers of [`StackBarrier::filter`], reused across calls.
#[derive(Debug, Clone, Default)]
pub(crate) struct BarrierScratch {
    h: Vec<f64>,
    a: Vec<f64>,
    b: Vec<f64>,
    u0: Vec<f64>,
    active: Vec<usize>,
}

/// `u = argmin ½‖u − u₀‖²` subject to `A u ≥ b` (`A` row-major `n × m`, `b ≤ 0` so that
/// `u = 0` is feasible), by the primal active-set method from `u = 0`: on the working set
/// `W`, the step `p` is `u₀ − u` projected on the null space of `A_W`; a blocking constraint
/// joins `W`; at the minimiser on `W`, a constraint whose multiplier (`u − u₀ = A_Wᵀ μ`) is
/// negative leaves it; all `μ ≥ 0` is the optimum (KKT). `W` stays linearly independent: a
/// blocking row has `aᵢᵀ p < 0` while `p ⊥ A_W`. Every iterate is feasible.
pub(crate) fn project(a: &[f64], b: &[f64], u0: &[f64], u: &mut [f64], active: &mut Vec<usize>) {
    let m = u0.len();
    let n = b.len();
    let row = |i: usize| &a[m * i..m * (i + 1)];
    let dot = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(a, b)| a * b).sum::<f64>();
    // The nominal input, if it satisfies everything (the common case).
    if (0..n).all(|i| dot(row(i), u0) >= b[i]) {
        u.copy_from_slice(u0);
        return;
    }
    u.fill(0.0);
    active.clear();
    let mut d = [0.0; MAX_INPUTS];
    let mut p = [0.0; MAX_INPUTS];
    let mut mu = [0.0; MAX_INPUTS];
    let scale = 1.0 + u0.iter().fold(0.0f64, |acc, x| acc.max(x.abs()));
    for _ in 0..QP_MAX_ITERATIONS {
        d.iter_mut()
            .zip(u0.iter().zip(u.iter()))
            .for_each(|(d, (a, b))| *d = a - b);
        // p = d − A_Wᵀ μ with (A_W A_Wᵀ) μ = A_W d.
        p[..m].copy_from_slice(&d[..m]);
        if !active.is_empty() {
            if !solve_normal(a, m, active, &d[..m], &mut mu) {
                return; // a numerically dependent W: keep the feasible u
            }
            for (w, &i) in active.iter().enumerate() {
                p.iter_mut().zip(row(i)).for_each(|(p, a)| *p -= mu[w] * a);
            }
        }
        let p_norm = p[..m].iter().fold(0.0f64, |acc, x| acc.max(x.abs()));
        if p_norm <= 1e-14 * scale {
            // The minimiser on W: μ from u − u₀ = A_Wᵀ μ, i.e. μ = −(the μ above).
            let Some((w, worst)) = (0..active.len())
                .map(|w| (w, -mu[w]))
                .min_by(|x, y| x.1.total_cmp(&y.1))
            else {
                return; // W empty: u = u₀
            };
            if worst >= 0.0 {
                return;
            }
            active.remove(w);
            continue;
        }
        let mut step = 1.0;
        let mut blocking = None;
        for i in (0..n).filter(|i| !active.contains(i)) {
            let ap = dot(row(i), &p[..m]);
            if ap < -1e-12 * p_norm {
                let t = ((b[i] - dot(row(i), u)) / ap).max(0.0);
                if t < step {
                    step = t;
                    blocking = Some(i);
                }
            }
        }
        u.iter_mut().zip(&p).for_each(|(u, p)| *u += step * p);
        match blocking {
            Some(i) if active.len() < m => active.push(i),
            Some(_) => return, // m independent rows: u is their vertex (never reached)
            None => {
                // A full step: u minimises on W; p is now zero up to rounding.
            }
        }
    }
}

/// `(A_W A_Wᵀ) μ = A_W d` by Cholesky (`|W| ≤ 6`); `false` if it is not positive definite.
fn solve_normal(a: &[f64], m: usize, active: &[usize], d: &[f64], mu: &mut [f64]) -> bool {
    let w = active.len();
    let row = |i: usize| &a[m * active[i]..m * (active[i] + 1)];
    let dot = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(a, b)| a * b).sum::<f64>();
    let mut g = [0.0; MAX_INPUTS * MAX_INPUTS];
    for r in 0..w {
        for c in 0..=r {
            g[r * w + c] = dot(row(r), row(c));
        }
        mu[r] = dot(row(r), d);
    }
    // L Lᵀ in place (lower triangle).
    for r in 0..w {
        for c in 0..=r {
            let mut v = g[r * w + c];
            for k in 0..c {
                v -= g[r * w + k] * g[c * w + k];
            }
            if r == c {
                if !(v > 0.0) {
                    return false;
                }
                g[r * w + r] = v.sqrt();
            } else {
                g[r * w + c] = v / g[c * w + c];
            }
        }
    }
    for r in 0..w {
        let mut v = mu[r];
        for k in 0..r {
            v -= g[r * w + k] * mu[k];
        }
        mu[r] = v / g[r * w + r];
    }
    for r in (0..w).rev() {
        let mut v = mu[r];
        for k in r + 1..w {
            v -= g[k * w + r] * mu[k];
        }
        mu[r] = v / g[r * w + r];
    }
    true
}

#[cfg(test)]
mod tests;
