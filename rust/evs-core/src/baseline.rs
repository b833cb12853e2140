//! The vision-only baseline: classic image-based visual servoing of the unicycle in the style
//! of ViSP's Pioneer example. The features are `s_b = [γ, Z]`, the bearing and the target's
//! depth along the optical axis, the depth estimated from the target's apparent size.
//!
//! Frame: the body frame of [`crate::landmark`] (`x` forward, `y` left), target at
//! `p = [x, y]`, so `Z = x`, `γ = λ y / x`. Under the unicycle `ṗ = [−u₁ + u₂ y, −u₂ x]`
//! (eqs. 6, 9 with `M`):
//! ```text
//!      γ̇ = (γ/Z) u₁ − ((λ² + γ²)/λ) u₂
//!      Ż = −u₁ + (γ Z/λ) u₂
//!
//!      ⎡ γ/Z   −(λ²+γ²)/λ ⎤                          1 ⎡ γZ/λ   (λ²+γ²)/λ ⎤
//!  L = ⎣ −1       γZ/λ    ⎦ ,   det L = −λ,  L⁻¹ = − ─ ⎣  1        γ/Z    ⎦ .
//!                                                    λ
//! ```
//! Proven against finite differences of `[λ y/x, x]` along the flow in
//! `tests::interaction_matrix_matches_finite_differences`.
//!
//! The law is `u = −L̂⁻¹ K (ŝ_b − s_b*)` with `L̂` at the current estimate or at the goal.
//! The goal `s_b* = [γ*, Z*]` is the EVS goal `[γ*, δ*]` in these coordinates:
//! `Z* = δ* λ / η*`, `η* = √(γ*² + λ²)`.

use crate::error::{Result, nonnegative, positive};
use crate::feature::{Features, eta};
use nalgebra::{Matrix2, Vector2};

/// Where the baseline evaluates its interaction matrix.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum InteractionAt {
    /// At the current estimated features `ŝ_b`.
    #[default]
    Current,
    /// At the desired features `s_b*` (a constant matrix).
    Desired,
}

/// The vision-only controller's model: the true target diameter `D` (truth side: it sets the
/// apparent width), the diameter `D̂` it assumes, the width noise, where `L̂` is evaluated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Baseline {
    /// True target diameter `D`, m.
    pub target_size: f64,
    /// Assumed diameter `D̂`, m.
    pub assumed_size: f64,
    /// Standard deviation of the noise on the apparent width, px.
    pub size_noise: f64,
    pub interaction: InteractionAt,
}

impl Baseline {
    pub fn validate(&self) -> Result<()> {
        positive("baseline.target_size", self.target_size)?;
        positive("baseline.assumed_size", self.assumed_size)?;
        nonnegative("baseline.size_noise", self.size_noise)?;
        Ok(())
    }

    /// The apparent width `w = f_px D / Z` (px) of the target at depth `z`, plus
    /// `size_noise · n` (n standard normal), rounded to whole pixels if `quantize`.
    pub fn read_width(&self, focal_px: f64, z: f64, n: f64, quantize: bool) -> f64 {
        let w = focal_px * self.target_size / z + self.size_noise * n;
        if quantize { w.round() } else { w }
    }

    /// The depth estimate `Ẑ = f̂_px D̂ / w`, or `None` for a width that is not positive.
    pub fn depth(&self, est_focal_px: f64, width: f64) -> Option<f64> {
        (width > 0.0).then(|| est_focal_px * self.assumed_size / width)
    }
}

/// `L(s_b)` for `s_b = [γ, Z]` and focal length `λ` (module docs).
#[inline]
pub fn ibvs_interaction_matrix(s: &Features, focal_length: f64) -> Matrix2<f64> {
    let (g, z, l) = (s[0], s[1], focal_length);
    Matrix2::new(g / z, -(l * l + g * g) / l, -1.0, g * z / l)
}

/// `L(s_b)⁻¹` in closed form; defined whenever `Z ≠ 0` (`det L = −λ`).
#[inline]
pub fn ibvs_interaction_matrix_inverse(s: &Features, focal_length: f64) -> Matrix2<f64> {
    let (g, z, l) = (s[0], s[1], focal_length);
    Matrix2::new(g * z / l, (l * l + g * g) / l, 1.0, g / z) * (-1.0 / l)
}

/// The baseline's goal `[γ*, Z*]` for the EVS goal `[γ*, δ*]`: `Z* = δ* λ / η*`.
#[inline]
pub fn ibvs_desired(desired: &Features, focal_length: f64) -> Features {
    Vector2::new(
        desired[0],
        desired[1] * focal_length / eta(desired[0], focal_length),
    )
}

/// `u = −L̂⁻¹ K (ŝ_b − s_b*)`.
#[inline]
pub fn ibvs_law(
    s: &Features,
    desired: &Features,
    gain: &Matrix2<f64>,
    focal_length: f64,
    at: InteractionAt,
) -> Vector2<f64> {
    let l_at = match at {
        InteractionAt::Current => *s,
        InteractionAt::Desired => *desired,
    };
    -(ibvs_interaction_matrix_inverse(&l_at, focal_length) * (gain * (s - desired)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::actuation::unicycle_pose_rate;
    use crate::error::EvsError;
    use crate::landmark::landmark_map_xyt;
    use nalgebra::{Point2, Vector3};
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn interaction_matrix_matches_finite_differences(
            x in -3.0f64..3.0, y in -3.0f64..3.0, th in -0.3f64..0.3,
            u1 in -2.0f64..2.0, u2 in -2.0f64..2.0, l in 0.2f64..3.0,
        ) {
            let target = Point2::new(6.0, 3.0);
            let u = Vector2::new(u1, u2);
            let s_of = |q: Vector3<f64>| {
                let p = landmark_map_xyt(&q, &target);
                Vector2::new(l * p.y / p.x, p.x)
            };
            let q = Vector3::new(x, y, th);
            let h = 1e-6;
            let rate = unicycle_pose_rate(th, &u);
            let fd = (s_of(q + rate * h) - s_of(q - rate * h)) / (2.0 * h);
            let analytic = ibvs_interaction_matrix(&s_of(q), l) * u;
            prop_assert!(
                (fd - analytic).norm() <= 1e-6 * (1.0 + analytic.norm()),
                "{fd} vs {analytic}"
            );
        }

        #[test]
        fn inverse_is_inverse(g in -5.0f64..5.0, z in 0.05f64..20.0, l in 0.2f64..3.0) {
            let s = Vector2::new(g, z);
            let m = ibvs_interaction_matrix(&s, l) * ibvs_interaction_matrix_inverse(&s, l);
            prop_assert!(
                (m - Matrix2::identity()).abs().max() < 1e-10 * (1.0 + g * g) * (z + 1.0 / z)
            );
            prop_assert!(
                (ibvs_interaction_matrix(&s, l).determinant() + l).abs()
                    < 1e-9 * (1.0 + g * g) * (z + 1.0 / z)
            );
        }
    }

    #[test]
    fn desired_depth_is_the_evs_goal_and_the_law_decouples() {
        // γ* = 0.5, δ* = 2, λ = 1: the point (x, y) = δ (λ, γ)/η has depth x = Z*.
        let d = ibvs_desired(&Vector2::new(0.5, 2.0), 1.0);
        let eta = (1.25f64).sqrt();
        assert!((d[1] - 2.0 / eta).abs() < 1e-15 && d[0] == 0.5);
        // With L at the current features ṡ_b = L u = −K s̃_b exactly.
        let k = Matrix2::new(1.5, 0.0, 0.0, 0.5);
        let s = Vector2::new(-0.3, 4.0);
        let u = ibvs_law(&s, &d, &k, 1.0, InteractionAt::Current);
        assert!((ibvs_interaction_matrix(&s, 1.0) * u + k * (s - d)).norm() < 1e-13);
        assert_eq!(
            ibvs_law(&d, &d, &k, 1.0, InteractionAt::Desired),
            Vector2::zeros()
        );
    }

    #[test]
    fn width_and_depth_arithmetic() {
        let b = Baseline {
            target_size: 0.5,
            assumed_size: 0.6,
            size_noise: 2.0,
            interaction: InteractionAt::Current,
        };
        assert_eq!(b.read_width(600.0, 3.0, 0.0, false), 100.0);
        assert_eq!(b.read_width(600.0, 3.0, 0.3, true), 101.0); // 100.6
        // A 20 % larger assumed size reads a 20 % larger depth.
        assert!((b.depth(600.0, 100.0).unwrap() - 3.6).abs() < 1e-12);
        assert!(b.depth(600.0, 0.0).is_none());
        for (bad, name) in [
            (
                Baseline {
                    target_size: 0.0,
                    ..b
                },
                "baseline.target_size",
            ),
            (
                Baseline {
                    assumed_size: -1.0,
                    ..b
                },
                "baseline.assumed_size",
            ),
            (
                Baseline {
                    size_noise: -1.0,
                    ..b
                },
                "baseline.size_noise",
            ),
        ] {
            match bad.validate() {
                Err(EvsError::InvalidParameter { name: got, .. }) => assert_eq!(got, name),
                other => panic!("{other:?}"),
            }
        }
    }
}
