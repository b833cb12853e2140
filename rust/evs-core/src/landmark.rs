//! The landmark map `ℓ(g) = g⁻¹ p_w` (paper eq. 7) and its tangent map `J_ℓ` (eqs. 8, 9).
//!
//! Body velocities use the paper's left identification `ξ = g⁻¹ ġ` (§3.1), ordered
//! `[ω, v]`. A world-fixed point moves in the body frame as `ṗ_b = −ξ p_b` (eq. 6), i.e.
//! `ṗ_b = −ω × p_b − v = p̂_b ω − v`.
//!
//! Paper's print differs: eq. 9 prints the SE(2) column as `p̂_b = [−y_b, x_b]ᵀ`; with
//! eq. 6 it is `[y_b, −x_b]ᵀ` (`−ω × p` in the plane). Proven against finite differences of
//! `ℓ` along `g · exp(ξ t)` in `tests::se2_jacobian_matches_finite_differences`.

use nalgebra::{Isometry2, Isometry3, Matrix2x3, Matrix3x6, Point2, Point3, Vector3};
// Without std, f64's sqrt/sin_cos/... come from nalgebra's `ComplexField` (libm); with std they
// are f64's own methods, so the std build's code and numbers are unchanged. Where std is
// linked anyway (test builds), f64's inherent methods win and the import goes unused.
#[cfg(not(feature = "std"))]
#[allow(unused_imports)]
use nalgebra::ComplexField as _;

/// Planar pose `g ∈ SE(2)` from world `x, y` (metres) and heading `θ` (radians, from +x).
#[inline]
pub fn pose_se2(x: f64, y: f64, theta: f64) -> Isometry2<f64> {
    Isometry2::new(nalgebra::Vector2::new(x, y), theta)
}

/// `ℓ(g) = g⁻¹ p_w` on SE(2): the world point `p_w` in the body frame of `g` (eq. 7).
#[inline]
pub fn landmark_map(g: &Isometry2<f64>, p_world: &Point2<f64>) -> Point2<f64> {
    g.inverse_transform_point(p_world)
}

/// The same map from the state vector `[x, y, θ]` without building an isometry; this is the
/// form the integrator and the batch engine use.
#[inline]
pub fn landmark_map_xyt(pose: &Vector3<f64>, p_world: &Point2<f64>) -> Point2<f64> {
    let (sin, cos) = pose[2].sin_cos();
    let (dx, dy) = (p_world.x - pose[0], p_world.y - pose[1]);
    Point2::new(cos * dx + sin * dy, -sin * dx + cos * dy)
}

/// The inverse of [`landmark_map_xyt`] at a known heading: the world pose `[x, y, θ]` from
/// which `p_world` is seen at `p_body`, i.e. `d = p_w − R(θ) p_b`.
#[inline]
pub fn pose_from_landmark(p_body: &Point2<f64>, theta: f64, p_world: &Point2<f64>) -> Vector3<f64> {
    let (sin, cos) = theta.sin_cos();
    Vector3::new(
        p_world.x - (cos * p_body.x - sin * p_body.y),
        p_world.y - (sin * p_body.x + cos * p_body.y),
        theta,
    )
}

/// `J_ℓ` on SE(2) (eq. 9, corrected): `ṗ_b = J_ℓ [ω, v_x, v_y]ᵀ` with
/// ```text
///        ⎡  y  −1   0 ⎤
///  J_ℓ = ⎣ −x   0  −1 ⎦      (p_b = [x, y]; the homogeneous zero row omitted)
/// ```
#[inline]
pub fn landmark_jacobian(p_body: &Point2<f64>) -> Matrix2x3<f64> {
    Matrix2x3::new(p_body.y, -1.0, 0.0, -p_body.x, 0.0, -1.0)
}

/// `ℓ(g) = g⁻¹ p_w` on SE(3) (eq. 7).
#[inline]
pub fn landmark_map_se3(g: &Isometry3<f64>, p_world: &Point3<f64>) -> Point3<f64> {
    g.inverse_transform_point(p_world)
}

/// `J_ℓ = [p̂_b  −I₃]` on SE(3) (eq. 8), acting on `[ω, v]`; `p̂` is the cross-product matrix.
#[inline]
pub fn landmark_jacobian_se3(p_body: &Point3<f64>) -> Matrix3x6<f64> {
    let mut j = Matrix3x6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&p_body.coords.cross_matrix());
    j.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-nalgebra::Matrix3::identity()));
    j
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector2, Vector6};
    use proptest::prelude::*;

    /// `g · exp(t ξ)` for a constant body twist `ξ = [ω, v_x, v_y]` on SE(2), in closed form.
    fn flow_se2(g: &Isometry2<f64>, xi: &Vector3<f64>, t: f64) -> Isometry2<f64> {
        let (w, v) = (xi[0] * t, Vector2::new(xi[1], xi[2]) * t);
        // exp of se(2): translation V(w) v with V = [[sin w, -(1-cos w)], [1-cos w, sin w]] / w.
        let (a, b) = if w.abs() < 1e-9 {
            (1.0, 0.0)
        } else {
            (w.sin() / w, (1.0 - w.cos()) / w)
        };
        let step = Isometry2::new(Vector2::new(a * v.x - b * v.y, b * v.x + a * v.y), w);
        g * step
    }

    proptest! {
        #[test]
        fn se2_jacobian_matches_finite_differences(
            x in -5.0f64..5.0, y in -5.0f64..5.0, th in -3.0f64..3.0,
            px in -10.0f64..10.0, py in -10.0f64..10.0,
            w in -2.0f64..2.0, vx in -2.0f64..2.0, vy in -2.0f64..2.0,
        ) {
            let g = pose_se2(x, y, th);
            let pw = Point2::new(px, py);
            let xi = Vector3::new(w, vx, vy);
            let h = 1e-6;
            let fd = (landmark_map(&flow_se2(&g, &xi, h), &pw)
                - landmark_map(&flow_se2(&g, &xi, -h), &pw))
                / (2.0 * h);
            let analytic = landmark_jacobian(&landmark_map(&g, &pw)) * xi;
            prop_assert!(
                (fd - analytic).norm() <= 1e-6 * (1.0 + analytic.norm()),
                "{fd} vs {analytic}"
            );
        }

        #[test]
        fn pose_from_landmark_inverts_the_map(
            x in -5.0f64..5.0, y in -5.0f64..5.0, th in -7.0f64..7.0,
            px in -10.0f64..10.0, py in -10.0f64..10.0,
        ) {
            let pw = Point2::new(px, py);
            let q = Vector3::new(x, y, th);
            let back = pose_from_landmark(&landmark_map_xyt(&q, &pw), th, &pw);
            prop_assert!((back - q).norm() <= 1e-12 * (1.0 + q.norm() + pw.coords.norm()));
        }

        #[test]
        fn xyt_form_agrees_with_isometry(x in -5.0f64..5.0, y in -5.0f64..5.0, th in -7.0f64..7.0,
                                         px in -10.0f64..10.0, py in -10.0f64..10.0) {
            let pw = Point2::new(px, py);
            let a = landmark_map(&pose_se2(x, y, th), &pw);
            let b = landmark_map_xyt(&Vector3::new(x, y, th), &pw);
            prop_assert!((a - b).norm() <= 1e-12 * (1.0 + a.coords.norm()));
        }

        #[test]
        fn se3_jacobian_matches_finite_differences(
            t in prop::array::uniform3(-5.0f64..5.0), r in prop::array::uniform3(-1.5f64..1.5),
            p in prop::array::uniform3(-10.0f64..10.0), xi in prop::array::uniform6(-2.0f64..2.0),
        ) {
            let g = Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]),
                                          UnitQuaternion::from_scaled_axis(Vector3::from(r)));
            let pw = Point3::from(p);
            let xi = Vector6::from(xi);
            let h = 1e-6;
            // For small h, g · exp(hξ) ≈ g · (rotation hω, translation hv) to O(h²), which the
            // central difference cancels.
            let step =
                |s: f64| g * Isometry3::new(xi.fixed_rows::<3>(3) * s, xi.fixed_rows::<3>(0) * s);
            let fd =
                (landmark_map_se3(&step(h), &pw) - landmark_map_se3(&step(-h), &pw)) / (2.0 * h);
            let analytic = landmark_jacobian_se3(&landmark_map_se3(&g, &pw)) * xi;
            prop_assert!(
                (fd - analytic).norm() <= 1e-5 * (1.0 + analytic.norm()),
                "{fd} vs {analytic}"
            );
        }
    }
}
