//! The composed interaction matrix `J = J_h J_ℓ M` (paper eq. 14), its closed-form
//! inverse, and the general pseudo-inverse path for non-square stacks (eq. 13).
//!
//! Derivation: `J_ℓ M = [[−1, y], [0, −x]]` (columns `u₁`, `u₂`); multiplying by `J_h`
//! and substituting `x = δλ/η`, `y = δγ/η`:
//! ```text
//!      ⎡ γη/(δλ)  −η²/λ ⎤            ⎡    0       −η/λ    ⎤
//!  J = ⎣  −λ/η      0   ⎦ ,   J⁻¹ =  ⎣ −λ/η²   −γ/(δλ)  ⎦ ,   det J = −η.
//! ```
//! `J` agrees with the paper's eq. 14. Paper's print differs for `J⁻¹`, which is garbled
//! (`[[0, −η/λ], [λ²/η, nγ/δ]]` is not an inverse); ours is proven by `J J⁻¹ = I` and against
//! the general path in the tests below.

use crate::actuation::unicycle_actuation;
use crate::feature::{Features, eta, feature_jacobian, feature_map_inverse};
use crate::landmark::landmark_jacobian;
#[cfg(feature = "alloc")]
use nalgebra::DMatrix;
use nalgebra::Matrix2;

/// `J(s)` of the camera + sonar unicycle in closed form (eq. 14). Needs only the features
/// and the focal length: no pose, no landmark position (that is the point of the method).
#[inline]
pub fn interaction_matrix(s: &Features, focal_length: f64) -> Matrix2<f64> {
    let (gamma, delta, lambda) = (s[0], s[1], focal_length);
    let eta = eta(gamma, lambda);
    Matrix2::new(
        gamma * eta / (delta * lambda),
        -eta * eta / lambda,
        -lambda / eta,
        0.0,
    )
}

/// `J(s)⁻¹` in closed form; defined for all `γ` whenever `δ > 0`, since `det J = −η ≠ 0`.
#[inline]
pub fn interaction_matrix_inverse(s: &Features, focal_length: f64) -> Matrix2<f64> {
    let (gamma, delta, lambda) = (s[0], s[1], focal_length);
    let eta = eta(gamma, lambda);
    Matrix2::new(
        0.0,
        -eta / lambda,
        -lambda / (eta * eta),
        -gamma / (delta * lambda),
    )
}

/// The same `J` assembled as the product of the three maps of the commutative diagram
/// (eq. 11) rather than the closed form; this is the path general sensor stacks use.
pub fn composed_interaction_matrix(s: &Features, focal_length: f64) -> Matrix2<f64> {
    let p = feature_map_inverse(s, focal_length);
    feature_jacobian(s, focal_length) * landmark_jacobian(&p) * unicycle_actuation()
}

/// Moore–Penrose pseudo-inverse `J⁺` of any `m × n` interaction matrix (eq. 13), by SVD.
/// Singular values below `rcond · σ_max` are treated as zero. Returns `None` only if the
/// SVD fails to converge (non-finite input). Needs the `alloc` feature (on with `std`).
#[cfg(feature = "alloc")]
pub fn pseudo_inverse(j: &DMatrix<f64>, rcond: f64) -> Option<DMatrix<f64>> {
    if !j.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = j.clone().svd(true, true);
    let smax = svd.singular_values.max();
    svd.pseudo_inverse(rcond * smax.max(f64::MIN_POSITIVE)).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::actuation::unicycle_pose_rate;
    use crate::feature::feature_map;
    use crate::landmark::landmark_map_xyt;
    use crate::testing::fd_jacobian2;
    use nalgebra::{Point2, Vector2, Vector3};
    use proptest::prelude::*;

    fn features(gamma: f64, delta: f64) -> Features {
        Vector2::new(gamma, delta)
    }

    proptest! {
        #[test]
        fn closed_form_equals_product_of_maps(
            g in -20.0f64..20.0, d in 0.01f64..50.0, l in 0.05f64..10.0,
        ) {
            let s = features(g, d);
            let a = interaction_matrix(&s, l);
            let b = composed_interaction_matrix(&s, l);
            prop_assert!((a - b).abs().max() <= 1e-12 * (1.0 + a.abs().max()), "{a} vs {b}");
        }

        #[test]
        fn inverse_is_inverse(g in -20.0f64..20.0, d in 0.01f64..50.0, l in 0.05f64..10.0) {
            let s = features(g, d);
            let j = interaction_matrix(&s, l);
            let ji = interaction_matrix_inverse(&s, l);
            let cond = j.norm() * ji.norm();
            prop_assert!((j * ji - Matrix2::identity()).abs().max() <= 1e-14 * cond);
            prop_assert!((ji * j - Matrix2::identity()).abs().max() <= 1e-14 * cond);
            prop_assert!((j.determinant() + eta(g, l)).abs() <= 1e-12 * (1.0 + eta(g, l)) * cond);
        }

        #[cfg(feature = "alloc")]
        #[test]
        fn pseudo_inverse_of_square_is_inverse(
            g in -5.0f64..5.0, d in 0.1f64..20.0, l in 0.2f64..5.0,
        ) {
            let s = features(g, d);
            let j = interaction_matrix(&s, l);
            let jp =
                pseudo_inverse(&DMatrix::from_column_slice(2, 2, j.as_slice()), 1e-12).unwrap();
            let ji = interaction_matrix_inverse(&s, l);
            prop_assert!(
                (DMatrix::from_column_slice(2, 2, ji.as_slice()) - jp).abs().max()
                    <= 1e-9 * (1.0 + ji.abs().max())
            );
        }

        /// `ṡ = J u` for the full chain: differentiate `s(t) = h(ℓ(g(t)))` along the unicycle
        /// flow numerically and compare with `J(s) u`.
        #[test]
        fn j_maps_inputs_to_feature_rates(x in -3.0f64..3.0, y in -3.0f64..3.0, th in -0.3f64..0.3,
                                          u1 in -2.0f64..2.0, u2 in -2.0f64..2.0) {
            let target = Point2::new(6.0, 3.0);
            let lambda = 1.0;
            let u = Vector2::new(u1, u2);
            let s_of = |q: Vector3<f64>| feature_map(&landmark_map_xyt(&q, &target), lambda);
            let q = Vector3::new(x, y, th);
            let h = 1e-6;
            let rate = unicycle_pose_rate(th, &u);
            let fd = (s_of(q + rate * h) - s_of(q - rate * h)) / (2.0 * h);
            let s = s_of(q);
            let analytic = interaction_matrix(&s, lambda) * u;
            prop_assert!(
                (fd - analytic).norm() <= 1e-6 * (1.0 + analytic.norm()),
                "{fd} vs {analytic}"
            );
        }
    }

    #[test]
    fn printed_inverse_is_not_an_inverse() {
        // Documents the typo: the paper's printed J⁻¹ fails J J⁻¹ = I at a generic point.
        let (g, d, l) = (0.5, 3.0, 1.0);
        let s = features(g, d);
        let eta = eta(g, l);
        let printed = Matrix2::new(0.0, -eta / l, l * l / eta, eta * g / d);
        assert!(
            (interaction_matrix(&s, l) * printed - Matrix2::identity())
                .abs()
                .max()
                > 0.1
        );
    }

    #[test]
    fn fd_of_feature_map_through_inverse_is_j_h() {
        // Cross-check of the helper used by the feature tests: FD of h at h⁻¹(s).
        let s = features(0.3, 4.0);
        let p = feature_map_inverse(&s, 2.0);
        let fd = fd_jacobian2(|q| feature_map(&Point2::from(q), 2.0), p.coords);
        assert!((fd - feature_jacobian(&s, 2.0)).abs().max() < 1e-7);
    }
}
