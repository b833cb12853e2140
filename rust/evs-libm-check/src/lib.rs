//! Test-only crate: the derivations of evs-core's tests, rerun on its `no_std` + `libm`
//! build. Here evs-core and nalgebra are compiled without std (the crate has no
//! dev-dependencies to turn std back on), so every `sqrt` and `sin_cos` in the maps comes
//! from libm. Run with `cargo test -p evs-libm-check` alone (see Cargo.toml).
#![no_std]

#[cfg(test)]
extern crate std;

#[cfg(test)]
mod tests {
    use evs_core::actuation::unicycle_actuation;
    use evs_core::feature::{Features, eta, feature_jacobian, feature_map, feature_map_inverse};
    use evs_core::integrator::rk4_step;
    use evs_core::jacobian::{
        composed_interaction_matrix, interaction_matrix, interaction_matrix_inverse,
    };
    use evs_core::landmark::{
        landmark_jacobian, landmark_map, landmark_map_xyt, pose_from_landmark, pose_se2,
    };
    use evs_core::safe::{BarrierLaw, SafeSet};
    use evs_core::{Controller, Gain};
    use nalgebra::{Isometry2, Matrix2, Point2, Vector2, Vector3};

    /// A deterministic grid over `lo..hi` (proptest is a dev-dependency and would bring std).
    fn grid(lo: f64, hi: f64, n: usize) -> impl Iterator<Item = f64> + Clone {
        (0..n).map(move |i| lo + (hi - lo) * (i as f64 + 0.5) / n as f64)
    }

    /// Central-difference Jacobian of `f : R² → R²` at `p` (as in evs-core's `testing.rs`).
    fn fd_jacobian2(f: impl Fn(Vector2<f64>) -> Vector2<f64>, p: Vector2<f64>) -> Matrix2<f64> {
        let mut j = Matrix2::zeros();
        for k in 0..2 {
            let h = 1e-6 * (1.0 + p[k].abs());
            let mut e = Vector2::zeros();
            e[k] = h;
            j.set_column(k, &((f(p + e) - f(p - e)) / (2.0 * h)));
        }
        j
    }

    #[test]
    fn libm_agrees_with_std_to_round_off() {
        // The same formulas on std's f64 methods: libm's sqrt is correctly rounded like std's,
        // its sin/cos are within an ulp or so.
        for (x, y, th) in grid(0.1, 20.0, 9).flat_map(|x| {
            grid(-20.0, 20.0, 9).flat_map(move |y| grid(-7.0, 7.0, 9).map(move |t| (x, y, t)))
        }) {
            let s = feature_map(&Point2::new(x, y), 1.3);
            assert_eq!(s[1], (x * x + y * y).sqrt());
            let p = landmark_map_xyt(&Vector3::new(0.0, 0.0, th), &Point2::new(x, y));
            let (sin, cos) = th.sin_cos();
            let q = Vector2::new(cos * x + sin * y, -sin * x + cos * y);
            assert!(
                (p.coords - q).norm() <= 4.0 * f64::EPSILON * (x.abs() + y.abs()),
                "{p} vs {q}"
            );
        }
    }

    #[test]
    fn feature_inverse_inverts_and_jacobian_matches_finite_differences() {
        for (x, y, l) in grid(0.2, 20.0, 12).flat_map(|x| {
            grid(-20.0, 20.0, 12).flat_map(move |y| grid(0.1, 5.0, 5).map(move |l| (x, y, l)))
        }) {
            let p = Point2::new(x, y);
            let s = feature_map(&p, l);
            assert!((feature_map_inverse(&s, l) - p).norm() <= 1e-12 * (1.0 + p.coords.norm()));
            let analytic = feature_jacobian(&s, l);
            let numeric = fd_jacobian2(|q| feature_map(&Point2::from(q), l), p.coords);
            assert!(
                (analytic - numeric).abs().max() <= 1e-6 * (1.0 + analytic.abs().max()),
                "{analytic} vs {numeric}"
            );
        }
    }

    #[test]
    fn landmark_jacobian_matches_finite_differences_along_the_flow() {
        // For a small time h, g · exp(hξ) is g · (rotation hω, translation hv) to O(h²), which
        // the central difference cancels.
        let h = 1e-6;
        for (th, px, w) in grid(-3.0, 3.0, 7).flat_map(|t| {
            grid(-10.0, 10.0, 7).flat_map(move |p| grid(-2.0, 2.0, 5).map(move |w| (t, p, w)))
        }) {
            let g = pose_se2(0.7, -1.2, th);
            let pw = Point2::new(px, 2.5);
            let xi = Vector3::new(w, 0.8, -0.3);
            let step = |t: f64| g * Isometry2::new(Vector2::new(xi[1], xi[2]) * t, xi[0] * t);
            let fd = (landmark_map(&step(h), &pw) - landmark_map(&step(-h), &pw)) / (2.0 * h);
            let analytic = landmark_jacobian(&landmark_map(&g, &pw)) * xi;
            assert!(
                (fd - analytic).norm() <= 1e-6 * (1.0 + analytic.norm()),
                "{fd} vs {analytic}"
            );
            let q = Vector3::new(0.7, -1.2, th);
            assert!(
                (pose_from_landmark(&landmark_map_xyt(&q, &pw), th, &pw) - q).norm()
                    <= 1e-12 * (1.0 + q.norm() + pw.coords.norm())
            );
        }
    }

    #[test]
    fn closed_form_j_is_the_product_of_the_maps_and_inverts() {
        for (g, d, l) in grid(-20.0, 20.0, 15).flat_map(|g| {
            grid(0.01, 50.0, 15).flat_map(move |d| grid(0.05, 10.0, 5).map(move |l| (g, d, l)))
        }) {
            let s = Vector2::new(g, d);
            let j = interaction_matrix(&s, l);
            let b = composed_interaction_matrix(&s, l);
            assert!(
                (j - b).abs().max() <= 1e-12 * (1.0 + j.abs().max()),
                "{j} vs {b}"
            );
            let ji = interaction_matrix_inverse(&s, l);
            let cond = j.norm() * ji.norm();
            assert!((j * ji - Matrix2::identity()).abs().max() <= 1e-14 * cond);
            assert!((j.determinant() + eta(g, l)).abs() <= 1e-12 * (1.0 + eta(g, l)) * cond);
        }
    }

    #[test]
    fn the_law_makes_the_error_decay_as_minus_k() {
        // ṡ = J u = −K s̃ (eq. 16), for a non-symmetric K too.
        let k = Matrix2::new(1.5, 0.4, -0.2, 0.7);
        let law = Controller::new(1.3, Gain::new(k).unwrap(), Vector2::new(0.1, 2.0)).unwrap();
        for (g, d) in grid(-5.0, 5.0, 11).flat_map(|g| grid(0.1, 20.0, 11).map(move |d| (g, d))) {
            let s = Vector2::new(g, d);
            let sdot = interaction_matrix(&s, 1.3) * law.step(&s).unwrap();
            let expected = -k * (s - law.desired());
            assert!(
                (sdot - expected).norm() <= 1e-12 * (1.0 + expected.norm()),
                "{sdot} vs {expected}"
            );
        }
    }

    #[test]
    fn barrier_law_makes_psi_decay_as_minus_k() {
        // Dψ matches finite differences of ψ, and Dψ ṡ* = −K (ψ(s) − ψ(s*)) inside Ω.
        let k = Matrix2::new(1.5, 0.4, -0.2, 0.7);
        let law = BarrierLaw::new(SafeSet::new(1.0, 0.5).unwrap(), Vector2::new(0.1, 2.0)).unwrap();
        for (g, d) in grid(-0.95, 0.95, 13).flat_map(|g| grid(0.6, 20.0, 13).map(move |d| (g, d))) {
            let s = Vector2::new(g, d);
            let dpsi = law.psi_jacobian(&s);
            let numeric = fd_jacobian2(|q| law.psi(&q), s);
            assert!(
                (dpsi - numeric).abs().max() <= 1e-5 * (1.0 + dpsi.abs().max()),
                "{dpsi} vs {numeric}"
            );
            let lhs = dpsi * law.feature_rate(&k, &s);
            let rhs = -k * law.psi_error(&s);
            assert!(
                (lhs - rhs).norm() <= 1e-12 * (1.0 + rhs.norm()),
                "{lhs} vs {rhs}"
            );
        }
    }

    #[test]
    fn rk4_closed_loop_follows_the_exponential() {
        // The paper's loop in the landmark chart from the no_std maps: ṗ = J_ℓ M u, θ̇ = u₂.
        // With K = diag(k₁, k₂) the features obey s̃(t) = e^{−Kt} s̃(0) exactly; RK4 at
        // dt = 0.01 s follows it to 1e-8.
        let (k1, k2) = (1.0, 0.6);
        let law =
            Controller::new(1.0, Gain::diagonal(k1, k2).unwrap(), Vector2::new(0.0, 2.0)).unwrap();
        let rate = |q: &Vector3<f64>| -> Result<Vector3<f64>, evs_core::EvsError> {
            let p = Point2::new(q[0], q[1]);
            let u = law.step(&feature_map(&p, 1.0))?;
            let p_dot = landmark_jacobian(&p) * unicycle_actuation() * u;
            Ok(Vector3::new(p_dot[0], p_dot[1], u[1]))
        };
        let mut q = Vector3::new(6.0, 3.0, 0.0);
        let s0: Features = feature_map(&Point2::new(6.0, 3.0), 1.0);
        for i in 1..=500 {
            q = rk4_step(rate, &q, 0.01).unwrap();
            let t = i as f64 * 0.01;
            let s = feature_map(&Point2::new(q[0], q[1]), 1.0);
            let exact = Vector2::new(
                s0[0] * (-k1 * t).exp(),
                2.0 + (s0[1] - 2.0) * (-k2 * t).exp(),
            );
            assert!((s - exact).norm() < 1e-8, "t = {t}: {s} vs {exact}");
        }
    }
}
