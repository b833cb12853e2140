//! Test helpers shared by the unit tests of several modules.

use nalgebra::{Matrix2, Vector2};

pub fn assert_close(a: f64, b: f64, tol: f64) {
    assert!(
        (a - b).abs() <= tol * (1.0 + b.abs()),
        "{a} vs {b} (tol {tol})"
    );
}

/// Central-difference Jacobian of `f : R² → R²` at `p`.
pub fn fd_jacobian2(f: impl Fn(Vector2<f64>) -> Vector2<f64>, p: Vector2<f64>) -> Matrix2<f64> {
    let mut j = Matrix2::zeros();
    for k in 0..2 {
        let h = 1e-6 * (1.0 + p[k].abs());
        let mut e = Vector2::zeros();
        e[k] = h;
        j.set_column(k, &((f(p + e) - f(p - e)) / (2.0 * h)));
    }
    j
}

/// Deterministic pseudo-random numbers in [0, 1) for test inputs (SplitMix64).
pub fn uniform(seed: u64) -> impl FnMut() -> f64 {
    let mut state = seed;
    move || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        (z ^ (z >> 31)) as f64 / 2f64.powi(64)
    }
}
