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
    /// `K` if its entries are finite and it is positive definite by [`is_positive_definite`].
    pub fn new(k: Matrix2<f64>) -> Result<Self> {
        match gain_fault(&k) {
            Some(why) => Err(EvsError::invalid("gain", fmt_matrix(&k), why)),
            None => Ok(Gain(k)),
        }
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

/// The reason a finite-or-not 2×2 gain is refused, by [`Gain::new`]'s criterion.
fn gain_fault(k: &Matrix2<f64>) -> Option<&'static str> {
    if !k.iter().all(|v| v.is_finite()) {
        Some("must be finite")
    } else if !is_positive_definite_2(k) {
        Some("must be positive definite (xᵀKx > 0 for all x ≠ 0)")
    } else {
        None
    }
}

/// Checks rows of 2×2 gains by [`Gain::new`]'s criterion: `width` 2 (diagonals `[k₁, k₂]`)
/// or 4 (matrices, row-major). Errors naming the first bad row as `gains[first_index + i]`
/// and how many are bad ([`EvsError::InvalidRows`]).
pub fn check_gain_rows(gains: &[f64], width: usize, first_index: usize) -> Result<()> {
    crate::error::check_rows("gains", gains, width, first_index, |r| {
        let k = if width == 2 {
            Matrix2::new(r[0], 0.0, 0.0, r[1])
        } else {
            Matrix2::new(r[0], r[1], r[2], r[3])
        };
        gain_fault(&k).map_or(Ok(()), |why| Err(why.into()))
    })
}

/// Whether a finite 2×2 `K` is positive definite: [`is_positive_definite`] with `k = 2`.
fn is_positive_definite_2(k: &Matrix2<f64>) -> bool {
    is_positive_definite(2, |i, j| k[(i, j)], &mut [0.0; 4])
}

/// Whether the finite `n × n` matrix `K` (`entry(i, j)`) is positive definite, `xᵀ K x > 0` for
/// all `x ≠ 0`: the criterion of every gain of the crate ([`Gain`], the stacks' k × k gains).
///
/// It is judged on the symmetric part `S = (K + Kᵀ)/2`: every diagonal entry must be > 0, and
/// `C = P⁻¹ S P⁻¹`, with `P = diag(2^pᵢ)` the powers of two that bring `C`'s diagonal into
/// `[1, 4)`, must have a square-root-free Cholesky factorization `C = L D Lᵀ` with every pivot
/// of `D` > 0. The congruence keeps definiteness and is exact (powers of two), so the test is
/// exact up to the rounding of the factorization of `C`, whose entries are below 4 in size: a
/// matrix within a few ulps of singular (relative to its own scale) may go either way, none
/// other, whatever the magnitude of its entries (`diag(1e300, 1e-300)` is positive definite,
/// `[[1, 1], [1, 1]]` is not). `scratch` holds `n²` values.
pub fn is_positive_definite(
    n: usize,
    entry: impl Fn(usize, usize) -> f64,
    scratch: &mut [f64],
) -> bool {
    let c = &mut scratch[..n * n];
    for i in 0..n {
        let a = entry(i, i);
        if !(a > 0.0 && a.is_finite()) {
            return false;
        }
        c[i * n + i] = a; // scaled once the off-diagonal entries are, which need its exponent
    }
    let half_exponent = |a: f64| binary_exponent(a).div_euclid(2);
    for i in 0..n {
        let pi = half_exponent(c[i * n + i]);
        for j in 0..i {
            let pj = half_exponent(c[j * n + j]);
            // sᵢⱼ = (kᵢⱼ + kⱼᵢ)/2, halved by the exact scaling (halving first would flush
            // subnormal entries to 0); halved first only where the sum overflows.
            let (x, y) = (entry(i, j), entry(j, i));
            let v = match x + y {
                sum if sum.is_finite() => times_pow2(sum, -(pi + pj) - 1),
                _ => times_pow2(0.5 * x + 0.5 * y, -(pi + pj)),
            };
            // |cᵢⱼ|² < cᵢᵢ cⱼⱼ < 16 in a positive-definite C (this also refuses NaN).
            if !(v.abs() < 4.0) {
                return false;
            }
            c[i * n + j] = v;
        }
    }
    for i in 0..n {
        c[i * n + i] = times_pow2(c[i * n + i], -2 * half_exponent(c[i * n + i]));
    }
    // L D Lᵀ in place, row by row: the strict lower triangle holds L, the diagonal D.
    for i in 0..n {
        for j in 0..=i {
            let mut v = c[i * n + j];
            for m in 0..j {
                v -= c[i * n + m] * c[j * n + m] * c[m * n + m];
            }
            if i == j {
                if !(v > 0.0) {
                    return false;
                }
                c[i * n + i] = v;
            } else {
                c[i * n + j] = v / c[j * n + j];
            }
        }
    }
    true
}

/// The binary exponent `e` of a finite `x > 0`: `2^e ≤ x < 2^(e+1)`, subnormals included.
pub(crate) fn binary_exponent(x: f64) -> i32 {
    if x < f64::MIN_POSITIVE {
        binary_exponent(x * pow2(54)) - 54
    } else {
        ((x.to_bits() >> 52) & 0x7ff) as i32 - 1023
    }
}

/// `2^e` for `−1022 ≤ e ≤ 1023`.
fn pow2(e: i32) -> f64 {
    f64::from_bits(((e + 1023) as u64) << 52)
}

/// `x · 2^e`, exact unless the result overflows or is subnormal, in steps of normal powers.
pub(crate) fn times_pow2(mut x: f64, mut e: i32) -> f64 {
    while e > 1000 {
        x *= pow2(1000);
        e -= 1000;
    }
    while e < -1000 {
        x *= pow2(-1000);
        e += 1000;
    }
    x * pow2(e)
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
    fn gain_definiteness_is_scale_invariant() {
        // Positive definite whatever the spread of the scales: the diagonal decides alone.
        assert!(Gain::diagonal(1e300, 1e-300).is_ok());
        assert!(Gain::diagonal(f64::MAX, f64::MIN_POSITIVE * f64::EPSILON).is_ok());
        // Congruent to [[1, ρ], [ρ, 1]] under D = diag(1e300, 1e-300): accepted iff |ρ| < 1.
        let congruent = |rho: f64| Gain::new(Matrix2::new(1e300, rho, rho, 1e-300));
        assert!(congruent(0.999).is_ok());
        assert!(congruent(-0.999).is_ok());
        assert!(congruent(1.0).is_err());
        assert!(congruent(1.001).is_err());
        // A skew part of any size does not matter, even next to f64::MAX.
        let m = f64::MAX;
        assert!(Gain::new(Matrix2::new(1e-300, m, -m, 1e-300)).is_ok());
        assert!(Gain::new(Matrix2::new(m, m, m, m)).is_err()); // rank 1: xᵀKx = 0 at (1, −1)
        assert!(Gain::new(Matrix2::new(m, 0.9 * m, 0.9 * m, m)).is_ok());
        assert!(Gain::new(Matrix2::new(1e-300, 0.0, 0.0, -1e-300)).is_err());
        // Subnormal entries: singular at the smallest scale too.
        let t = 5e-324;
        assert!(Gain::new(Matrix2::new(t, t, t, t)).is_err());
        assert!(Gain::new(Matrix2::new(4.0 * t, t, 0.0, t)).is_ok());
        assert!(Gain::new(Matrix2::new(4.0 * t, 3.0 * t, t, t)).is_err()); // 4ad = (b + c)²
        // Independent: xᵀKx at x = (√d, −sign(b)√a) is 2√(ad)(√(ad) − |b|), negative iff |ρ| > 1.
        let k = Matrix2::new(4.0, 2.0 + 1e-12, 2.0 + 1e-12, 1.0);
        assert!(Gain::new(k).is_err());
        let x = Vector2::new(1.0, -2.0);
        assert!(x.dot(&(k * x)) < 0.0);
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
