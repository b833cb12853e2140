//! The feature map `h : L → S` of the camera + sonar sensorium (paper §2, eq. 4), its
//! inverse (eq. 12) and its Jacobian `J_h` (eq. 11).
//!
//! Frame: the camera/sonar frame, identical to the robot body frame (§4): `x` along the
//! optical axis (forward), `y` to the left. Units: `x, y, δ` in metres; `γ` has the unit of
//! the focal length `λ` (metres on the image plane; the paper scales to `λ = 1 m`).
//!
//! Paper's print differs: eq. 4 prints `λ x / y`, its body text (eq. 1, §4) says `λ y / x`,
//! which is what we use; the printed `J_h` is garbled (columns swapped, a spurious third
//! column, wrong signs). Ours is derived below and proven against finite differences in
//! `tests::jacobian_matches_finite_differences`.

use nalgebra::{Matrix2, Point2, Vector2};
// Without std, f64's sqrt/sin_cos/... come from nalgebra's `ComplexField` (libm); with std they
// are f64's own methods, so the std build's code and numbers are unchanged. Where std is
// linked anyway (test builds), f64's inherent methods win and the import goes unused.
#[cfg(not(feature = "std"))]
#[allow(unused_imports)]
use nalgebra::ComplexField as _;

/// Bearing `γ` and range `δ`, stacked as `s = [γ, δ]`.
pub type Features = Vector2<f64>;

/// `η = √(γ² + λ²)`, the length that recurs in `h⁻¹`, `J_h` and `J` (eq. 12). A plain square
/// root, not `hypot`, which is several times slower in the hot loop; bearings large
/// enough to overflow (|γ| > 1e154 λ) are outside any camera's view anyway.
#[inline]
pub fn eta(gamma: f64, focal_length: f64) -> f64 {
    (gamma * gamma + focal_length * focal_length).sqrt()
}

/// `h(p) = [λ y / x, √(x² + y²)]` (eqs. 1, 3, 4). Defined for `x > 0`.
#[inline]
pub fn feature_map(p: &Point2<f64>, focal_length: f64) -> Features {
    Vector2::new(focal_length * p.y / p.x, (p.x * p.x + p.y * p.y).sqrt())
}

/// `h⁻¹(s) = [δ λ / η, δ γ / η]` (eq. 12): the unique point with `x > 0` seen at `s`.
#[inline]
pub fn feature_map_inverse(s: &Features, focal_length: f64) -> Point2<f64> {
    let (gamma, delta) = (s[0], s[1]);
    let eta = eta(gamma, focal_length);
    Point2::new(delta * focal_length / eta, delta * gamma / eta)
}

/// `J_h = ∂h/∂p` written in feature coordinates (eq. 11, corrected):
///
/// ```text
///        ⎡ −γη/(λδ)   η/δ ⎤        from  ∂γ/∂x = −λy/x²,  ∂γ/∂y = λ/x,
///  J_h = ⎣   λ/η      γ/η ⎦              ∂δ/∂x = x/δ,     ∂δ/∂y = y/δ,
/// ```
/// with `x = δλ/η`, `y = δγ/η`. The homogeneous third column of the paper is zero and omitted.
#[inline]
pub fn feature_jacobian(s: &Features, focal_length: f64) -> Matrix2<f64> {
    let (gamma, delta, lambda) = (s[0], s[1], focal_length);
    let eta = eta(gamma, lambda);
    Matrix2::new(
        -gamma * eta / (lambda * delta),
        eta / delta,
        lambda / eta,
        gamma / eta,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_close, fd_jacobian2};
    use proptest::prelude::*;

    #[test]
    fn paper_start_features() {
        // Target (6, 3) seen from the origin facing +x: γ = 0.5 λ, δ = √45.
        let s = feature_map(&Point2::new(6.0, 3.0), 1.0);
        assert_close(s[0], 0.5, 1e-15);
        assert_close(s[1], 45f64.sqrt(), 1e-15);
    }

    proptest! {
        #[test]
        fn inverse_inverts(x in 0.05f64..50.0, y in -50.0f64..50.0, lambda in 0.01f64..10.0) {
            let p = Point2::new(x, y);
            let q = feature_map_inverse(&feature_map(&p, lambda), lambda);
            prop_assert!((q - p).norm() <= 1e-12 * (1.0 + p.coords.norm()), "{p} -> {q}");
        }

        #[test]
        fn jacobian_matches_finite_differences(
            x in 0.2f64..20.0, y in -20.0f64..20.0, lambda in 0.1f64..5.0,
        ) {
            let p = Vector2::new(x, y);
            let analytic = feature_jacobian(&feature_map(&Point2::from(p), lambda), lambda);
            let numeric = fd_jacobian2(|q| feature_map(&Point2::from(q), lambda), p);
            let scale = 1.0 + analytic.abs().max();
            prop_assert!(
                (analytic - numeric).abs().max() <= 1e-6 * scale,
                "{analytic} vs {numeric}"
            );
        }
    }
}
