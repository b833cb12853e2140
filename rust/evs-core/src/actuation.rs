//! The actuation map `M : U → TG` of the rolling-penny (unicycle) robot (paper §4):
//! `u = [u₁, u₂]` = forward speed (m/s) and turn rate (rad/s), mapped to the body twist
//! `[ω, v_x, v_y] = [u₂, u₁, 0]`. The robot cannot move sideways (`v_y = 0`).

use nalgebra::{Matrix3x2, Vector2, Vector3};
// Without std, f64's sqrt/sin_cos/... come from nalgebra's `ComplexField` (libm); with std they
// are f64's own methods, so the std build's code and numbers are unchanged. Where std is
// linked anyway (test builds), f64's inherent methods win and the import goes unused.
#[cfg(not(feature = "std"))]
#[allow(unused_imports)]
use nalgebra::ComplexField as _;

/// `M` with rows ordered `[ω, v_x, v_y]` like `J_ℓ`'s columns (§4).
#[inline]
pub fn unicycle_actuation() -> Matrix3x2<f64> {
    Matrix3x2::new(0.0, 1.0, 1.0, 0.0, 0.0, 0.0)
}

/// World-frame pose rate `[ẋ, ẏ, θ̇] = [u₁ cos θ, u₁ sin θ, u₂]` of the unicycle at heading `θ`:
/// `ġ = g ξ` with `ξ = M u`.
#[inline]
pub fn unicycle_pose_rate(theta: f64, u: &Vector2<f64>) -> Vector3<f64> {
    let (sin, cos) = theta.sin_cos();
    Vector3::new(u[0] * cos, u[0] * sin, u[1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_rate_is_g_times_body_twist() {
        // ġ = g ξ: the world velocity is the body velocity rotated by θ, the turn rate is ω.
        let theta = 0.7;
        let u = Vector2::new(1.3, -0.4);
        let xi = unicycle_actuation() * u;
        let r = nalgebra::Rotation2::new(theta);
        let v_world = r * Vector2::new(xi[1], xi[2]);
        let rate = unicycle_pose_rate(theta, &u);
        assert!((rate.xy() - v_world).norm() < 1e-15);
        assert_eq!(rate[2], xi[0]);
    }
}
