//! The barrier law by a map of the feature box onto `Rᵏ` ([`super::barrier::BarrierMethod::Map`]):
//! the 2×2 safe law of [`crate::safe`] on any stack with a square `J`.
//!
//! **The safe set** is a box in the features: every bounded camera feature `c` (a bearing `γ`,
//! an image point's `x` or `y`, with `b = λ tan(fov/2)`) within `|c| < b`, every range
//! feature `δ` above `δ_min`; the other features are free.
//!
//! **The map** `w = ψ(s)`, one increasing bijection per feature, scaled so that `Dψ(s*) = I`
//! (`crate::safe`'s, feature by feature):
//!
//! ```text
//! bounded:  ψᵢ(c) = c₁ atanh(c / b),         c₁ = b (1 − (c*/b)²),   (Dψ⁻¹)ᵢᵢ = (1 − a²)/(1 − β²)
//! range:    ψᵢ(δ) = c₂ ln((δ − δ_min) / c₂), c₂ = δ* − δ_min,         (Dψ⁻¹)ᵢᵢ = (δ − δ_min)/c₂
//! free:     ψᵢ(s) = s,                                                  (Dψ⁻¹)ᵢᵢ = 1
//! ```
//!
//! (`a = c/b`, `β = c*/b`.) **The law** is the proportional law in `w`:
//! `ṡ* = −Dψ(s)⁻¹ K (ψ(s) − ψ(s*))`, then `u = J⁽⁻¹⁾ ṡ*` by the controller's inversion.
//!
//! **The guarantee.** With a square invertible `J`, the current interaction and an exact
//! solve (not damped least squares; `Auto` while `cond J ≤ max_condition`), the ideal loop has
//! `ṡ = ṡ*`, so
//! `ψ(s(t)) − ψ(s*) = exp(−K t) (ψ(s₀) − ψ(s*))` stays finite: `s` never reaches the box's
//! edge, where `ψ` is infinite, for any positive-definite `K`. That needs `k = m`: a tall `J`
//! reaches only `ṡ = J J⁺ ṡ*`, which the barrier functions of [`super::barrier`] handle. The
//! map bounds only what a feature measures: a landmark without a range sensor has no range
//! constraint. Readings outside the box are evaluated at its edge shrunk by
//! [`crate::safe::EDGE_MARGIN`], as in the 2×2 law. On `[Bearing, Range]` on a unicycle this is
//! the 2×2 law of `evs.Scenario(law="barrier")`, to round-off
//! (`tests::the_paper_stack_map_is_the_2x2_barrier_law`).

use super::SensorModel;
use super::composition::Stack;
use crate::error::{EvsError, Result};
use crate::safe::{EDGE_MARGIN, log1p_from};
use nalgebra::{DMatrix, DVector};

/// One feature's map (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Axis {
    Free {
        star: f64,
    },
    Bounded {
        star: f64,
        /// `c₁`, `1/b`, `2 / (b (1 + β))`, `1 / (1 − β²)` and `(1 − ε) b`, as [`crate::safe`].
        c1: f64,
        inv_bound: f64,
        z_scale: f64,
        inv_edge_star: f64,
        edge: f64,
    },
    Range {
        min: f64,
        c2: f64,
        inv_c2: f64,
        edge: f64,
    },
}

impl Axis {
    /// `(ψᵢ(s̄) − ψᵢ(s*), (Dψ⁻¹)ᵢᵢ)` at the reading `x`, clamped into the shrunk box.
    #[inline]
    fn parts(&self, x: f64) -> (f64, f64) {
        match *self {
            Axis::Free { star } => (x - star, 1.0),
            Axis::Bounded {
                star,
                c1,
                inv_bound,
                z_scale,
                inv_edge_star,
                edge,
            } => {
                // NaN falls through both selects (and reaches the control, which reports it).
                let g = if x > edge {
                    edge
                } else if x < -edge {
                    -edge
                } else {
                    x
                };
                let a = g * inv_bound;
                let (p, m) = (1.0 + a, 1.0 - a);
                let z = (g - star) * z_scale / m;
                (
                    0.5 * c1 * log1p_from(z, &|v: f64| v.ln()),
                    (m * p) * inv_edge_star,
                )
            }
            Axis::Range {
                min,
                c2,
                inv_c2,
                edge,
            } => {
                let d = if x < edge { edge } else { x };
                let r = (d - min) * inv_c2;
                (c2 * r.ln(), r)
            }
        }
    }
}

/// The map law of one controller: a map per feature, built for its `s*`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct FeatureMap {
    axes: Vec<Axis>,
}

impl FeatureMap {
    /// The map of `stack` for the goal `desired`: the camera features of `bounds`
    /// (`(row, b)`) and every range feature above `min_range`. Errors unless `J` is square
    /// (`k = m`), or if `s*` is outside the box.
    pub(crate) fn new(
        stack: &Stack,
        bounds: &[(usize, f64)],
        min_range: f64,
        desired: &DVector<f64>,
    ) -> Result<FeatureMap> {
        let (k, m) = (stack.features(), stack.inputs());
        if k != m {
            return Err(EvsError::invalid(
                "barrier.method",
                "map",
                format!(
                    "needs a square J (k = m) for its guarantee; this stack has k = {k} \
                     features and m = {m} inputs: use method = \"cbf\""
                ),
            ));
        }
        let mut axes: Vec<Axis> = desired.iter().map(|&star| Axis::Free { star }).collect();
        for &(r, b) in bounds {
            let star = desired[r];
            if !(star.abs() < b) {
                return Err(EvsError::OutOfDomain(format!(
                    "the goal's feature {r} = {star:?} is outside the barrier's bound ±{b:?} \
                     (λ tan(fov/2))"
                )));
            }
            let beta = star / b;
            axes[r] = Axis::Bounded {
                star,
                c1: b * ((1.0 - beta) * (1.0 + beta)),
                inv_bound: 1.0 / b,
                z_scale: 2.0 / (b * (1.0 + beta)),
                inv_edge_star: 1.0 / ((1.0 - beta) * (1.0 + beta)),
                edge: (1.0 - EDGE_MARGIN) * b,
            };
        }
        for (i, s) in stack.sensors().iter().enumerate() {
            if !matches!(s.model, SensorModel::Range) {
                continue;
            }
            let r = stack.feature_offset(i);
            let c2 = desired[r] - min_range;
            if !(c2 > 0.0) {
                return Err(EvsError::OutOfDomain(format!(
                    "the goal's range {r} (sensor {i}) = {:?} is not beyond the barrier's \
                     min_range = {min_range:?}",
                    desired[r]
                )));
            }
            axes[r] = Axis::Range {
                min: min_range,
                c2,
                inv_c2: 1.0 / c2,
                edge: min_range + EDGE_MARGIN * c2,
            };
        }
        Ok(FeatureMap { axes })
    }

    /// `ṡ* = −Dψ(s̄)⁻¹ K (ψ(s̄) − ψ(s*))` into `rate` (`K` column-major `k × k`, or `λ I` with
    /// `lambda`); `w` is a buffer of `k`.
    pub(crate) fn rate_into(
        &self,
        gain: &DMatrix<f64>,
        lambda: Option<f64>,
        s: &[f64],
        w: &mut [f64],
        rate: &mut [f64],
    ) {
        let k = self.axes.len();
        for (i, axis) in self.axes.iter().enumerate() {
            let (wi, di) = axis.parts(s[i]);
            w[i] = wi;
            rate[i] = di;
        }
        for (i, out) in rate.iter_mut().enumerate() {
            let kw = match lambda {
                Some(l) => l * w[i],
                None => (0..k).fold(0.0, |acc, j| acc + gain[(i, j)] * w[j]),
            };
            *out = -(*out * kw);
        }
    }
}

#[cfg(test)]
mod tests;
