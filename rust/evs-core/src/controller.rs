//! The proportional extended-visual-servoing law `u = J(s)⁻¹ K (s* − s)` (paper eq. 15),
//! under which the features obey `ṡ̃ = −K s̃` (eq. 16), and, selectable instead, the barrier
//! law of [`crate::safe`], `u = J(s)⁻¹ ṡ*` with `ṡ* = −Dψ(s)⁻¹ K (ψ(s) − ψ(s*))`.

use crate::error::{EvsError, Result, finite, positive};
use crate::feature::Features;
use crate::jacobian::interaction_matrix_inverse;
use crate::safe::{BarrierLaw, SafeSet};
#[cfg(not(feature = "std"))]
use alloc::{format, string::String};
use nalgebra::{Matrix2, Vector2};

/// A positive-definite 2×2 gain `K`: `xᵀ K x > 0` for all `x ≠ 0`, i.e. its symmetric part is
/// positive definite. Then every eigenvalue of `K` has a positive real part, so `exp(−K t) → 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gain(Matrix2<f64>);

impl Gain {
    pub fn new(k: Matrix2<f64>) -> Result<Self> {
        if !k.iter().all(|v| v.is_finite()) {
            return Err(EvsError::invalid("gain", fmt_matrix(&k), "must be finite"));
        }
        // Sylvester's criterion on the symmetric part, scaled to unit size first so that gains
        // of any magnitude are judged alike; the tiny floor keeps gains whose two decay rates
        // differ by more than round-off can resolve out of the "positive definite" class.
        let scale = k.abs().max();
        let unit = k / scale;
        let sym = (unit + unit.transpose()) * 0.5;
        if !(scale > 0.0 && sym[(0, 0)] > 0.0 && sym.determinant() > 1e-14) {
            return Err(EvsError::invalid(
                "gain",
                fmt_matrix(&k),
                "must be positive definite (xᵀKx > 0 for all x ≠ 0)",
            ));
        }
        Ok(Gain(k))
    }

    /// `K = diag(k₁, k₂)` with both entries > 0.
    pub fn diagonal(k1: f64, k2: f64) -> Result<Self> {
        positive("gain[0]", k1)?;
        positive("gain[1]", k2)?;
        Ok(Gain(Matrix2::new(k1, 0.0, 0.0, k2)))
    }

    #[inline]
    pub fn matrix(&self) -> &Matrix2<f64> {
        &self.0
    }
}

fn fmt_matrix(k: &Matrix2<f64>) -> String {
    format!(
        "[[{:?}, {:?}], [{:?}, {:?}]]",
        k[(0, 0)],
        k[(0, 1)],
        k[(1, 0)],
        k[(1, 1)]
    )
}

/// Which feature-space law a [`Controller`] applies.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Law {
    /// `ṡ* = K (s* − s)` (eq. 15), the paper's law.
    #[default]
    Proportional,
    /// `ṡ* = −Dψ(s)⁻¹ K (ψ(s) − ψ(s*))`, which keeps `s` inside a safe set ([`crate::safe`]).
    Barrier(BarrierLaw),
}

/// The controller: focal length `λ` it believes in, gain `K`, desired features `s* = [γ*, δ*]`,
/// and the law (proportional unless built [`Controller::with_barrier`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Controller {
    focal_length: f64,
    gain: Gain,
    desired: Features,
    law: Law,
}

impl Controller {
    /// The proportional law.
    pub fn new(focal_length: f64, gain: Gain, desired: Features) -> Result<Self> {
        positive("focal_length", focal_length)?;
        finite("desired[0] (gamma*)", desired[0])?;
        positive("desired[1] (delta*)", desired[1])?;
        Ok(Controller {
            focal_length,
            gain,
            desired,
            law: Law::Proportional,
        })
    }

    /// The same controller under the barrier law for the safe set `set`. Errors
    /// (`OutOfDomain`) if `s*` is not inside it.
    pub fn with_barrier(self, set: SafeSet) -> Result<Self> {
        Ok(Controller {
            law: Law::Barrier(BarrierLaw::new(set, self.desired)?),
            ..self
        })
    }

    /// The same controller (and law) with another gain.
    pub fn with_gain(self, gain: Gain) -> Self {
        Controller { gain, ..self }
    }

    pub fn law(&self) -> &Law {
        &self.law
    }

    pub fn focal_length(&self) -> f64 {
        self.focal_length
    }
    pub fn gain(&self) -> &Gain {
        &self.gain
    }
    pub fn desired(&self) -> &Features {
        &self.desired
    }

    /// `u = J(s)⁻¹ K (s* − s)` (eq. 15) for a measured `s = [γ, δ]`, or `u = J(s)⁻¹ ṡ*` of the
    /// barrier law. Errors if `s` is not finite or `δ ≤ 0` (the law is undefined there); the
    /// barrier law holds a reading outside its safe set at the set's edge
    /// ([`crate::safe::EDGE_MARGIN`]). Allocation-free.
    #[inline]
    pub fn step(&self, s: &Features) -> Result<Vector2<f64>> {
        if !(s[0].is_finite() && s[1].is_finite()) {
            return Err(EvsError::invalid(
                "s",
                format!("[{:?}, {:?}]", s[0], s[1]),
                "features must be finite",
            ));
        }
        if s[1] <= 0.0 {
            return Err(EvsError::invalid("s[1] (delta)", s[1], "range must be > 0"));
        }
        Ok(self.step_unchecked(s))
    }

    /// [`Controller::step`] without the domain checks, for callers that have done them.
    #[inline]
    pub fn step_unchecked(&self, s: &Features) -> Vector2<f64> {
        match &self.law {
            Law::Proportional => {
                interaction_matrix_inverse(s, self.focal_length)
                    * (self.gain.0 * (self.desired - s))
            }
            Law::Barrier(b) => {
                interaction_matrix_inverse(s, self.focal_length) * b.feature_rate(&self.gain.0, s)
            }
        }
    }

    /// The feature rate the law asks for, `ṡ* = J(s) u`: `K (s* − s)`, or the barrier's.
    #[inline]
    pub fn feature_rate(&self, s: &Features) -> Vector2<f64> {
        match &self.law {
            Law::Proportional => self.gain.0 * (self.desired - s),
            Law::Barrier(b) => b.feature_rate(&self.gain.0, s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::jacobian::interaction_matrix;

    #[test]
    fn feature_rate_is_minus_k_times_error() {
        // ṡ = J u = J J⁻¹ K (s* − s) = −K s̃ (eq. 16), for a non-symmetric K too.
        let k = Matrix2::new(1.5, 0.4, -0.2, 0.7);
        let c = Controller::new(1.3, Gain::new(k).unwrap(), Vector2::new(0.1, 2.0)).unwrap();
        let s = Vector2::new(-0.7, 5.5);
        let sdot = interaction_matrix(&s, 1.3) * c.step(&s).unwrap();
        let expected = -k * (s - Vector2::new(0.1, 2.0));
        assert!((sdot - expected).norm() < 1e-13);
    }

    #[test]
    fn gain_validation() {
        assert!(Gain::new(Matrix2::new(1.0, 0.0, 0.0, 1.0)).is_ok());
        // Skew part does not matter for definiteness.
        assert!(Gain::new(Matrix2::new(1.0, 5.0, -5.0, 1.0)).is_ok());
        assert!(Gain::new(Matrix2::new(1.0, 0.0, 0.0, 0.0)).is_err());
        assert!(Gain::new(Matrix2::new(1.0, 3.0, 3.0, 1.0)).is_err()); // eigenvalues 4, −2
        assert!(Gain::new(Matrix2::new(f64::NAN, 0.0, 0.0, 1.0)).is_err());
        assert!(Gain::diagonal(1.0, -1.0).is_err());
        // Magnitude alone never decides: tiny and huge gains are judged after scaling.
        assert!(Gain::diagonal(1e200, 1e200).is_ok());
        assert!(Gain::diagonal(f64::MAX, f64::MAX).is_ok());
        assert!(Gain::diagonal(1e-300, 1e-300).is_ok());
        assert!(Gain::new(Matrix2::zeros()).is_err());
    }

    #[test]
    fn step_rejects_bad_features() {
        let c = Controller::new(
            1.0,
            Gain::diagonal(1.0, 1.0).unwrap(),
            Vector2::new(0.0, 2.0),
        )
        .unwrap();
        assert!(c.step(&Vector2::new(0.0, 0.0)).is_err());
        assert!(c.step(&Vector2::new(f64::NAN, 1.0)).is_err());
        assert!(c.step(&Vector2::new(0.0, 2.0)).unwrap().norm() == 0.0);
        assert!(
            Controller::new(
                0.0,
                Gain::diagonal(1.0, 1.0).unwrap(),
                Vector2::new(0.0, 2.0)
            )
            .is_err()
        );
        assert!(
            Controller::new(
                1.0,
                Gain::diagonal(1.0, 1.0).unwrap(),
                Vector2::new(0.0, 0.0)
            )
            .is_err()
        );
    }
}
