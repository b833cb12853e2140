//! A safe feature-space law: the proportional law run through a diffeomorphism of the safe
//! set onto the plane (issue 5, "Safe laws"; the paper's §4, last paragraph: "to avoid
//! collisions … and keep the feature within the field-of-view, one could easily introduce a
//! Navigation Function … straightforward since S = R × R⁺ is so simple").
//!
//! **The safe set.** The features `s = (γ, δ)` must keep the target in the field of view and
//! the range above a minimum:
//!
//! ```text
//! Ω = {(γ, δ) : |γ| < γ_b, δ > δ_min},     γ_b = λ tan(fov / 2)  (the bearing's unit is λ's)
//! ```
//!
//! (`γ = λ y / x`, so `|atan2(y, x)| < fov/2` ⇔ `|γ| < λ tan(fov/2)` for `x > 0`.) Without a
//! field of view `γ_b = ∞` and the bearing is free (`x > 0` is `γ` finite). `δ_min = 0` is
//! still a barrier: the target itself, where the law is undefined.
//!
//! **The diffeomorphism** `ψ : Ω → R²`, one bijection per axis:
//!
//! ```text
//! ψ₁(γ) = c₁ atanh(γ / γ_b),          c₁ = γ_b (1 − (γ*/γ_b)²)      (ψ₁ = γ when γ_b = ∞)
//! ψ₂(δ) = c₂ ln((δ − δ_min) / c₂),    c₂ = δ* − δ_min
//! Dψ(s) = diag(c₁ γ_b / (γ_b² − γ²),  c₂ / (δ − δ_min))
//! ```
//!
//! The scalings `c₁, c₂` make `Dψ(s*) = I` exactly. Then near the goal the law below *is* the
//! proportional law to first order (`ṡ̃ = −K s̃ + O(|s̃|²)`): the same gain gives the same
//! local time constants and the same convergence tolerance behaviour, and the two laws differ
//! only where the proportional one heads for the edge of `Ω`. (Any other scaling `c` would
//! conjugate `K` by `diag(c)`: the same eigenvalues, but other eigenvectors, so the first-order
//! trajectories near the goal would no longer be the proportional law's.)
//!
//! **The law.** The proportional law in the coordinates `w = ψ(s)`:
//!
//! ```text
//! ẇ = −K (ψ(s) − ψ(s*))   ⇔   ṡ* = −Dψ(s)⁻¹ K (ψ(s) − ψ(s*)),   u = J(s)⁻¹ ṡ*
//! ```
//!
//! In the ideal loop `ṡ = J u = ṡ*`, so `ψ(s(t)) − ψ(s*) = exp(−K t) (ψ(s₀) − ψ(s*))`
//! exactly: it stays finite for all `t`, so `s(t)` never reaches `∂Ω` (where `ψ` is infinite),
//! for every positive-definite `K`, non-normal ones included. The proportional law gives
//! `s̃(t) = exp(−K t) s̃₀` instead, and a non-normal `K` makes `‖exp(−K t)‖ > 1` for a while
//! (transient growth), which can carry `s` out of `Ω` although `s₀` and `s*` are inside.
//! `V = ½ ‖ψ(s) − ψ(s*)‖²` is a barrier Lyapunov function: proper on `Ω` (it blows up on `∂Ω`
//! and as `δ → ∞`), with `s*` its only critical point, and `V̇ = −w̃ᵀ K w̃ < 0` off the goal
//! for any `K` with `xᵀKx > 0` ([`crate::controller::Gain`]). `V / (1 + V)` is a navigation
//! function on `Ω` in Koditschek and Rimon's sense, up to its non-degenerate minimum.
//!
//! Near `∂Ω` the normal component of `ṡ*` goes to zero like `ε ln(1/ε)` at distance `ε`: the
//! law brakes the approach to the edge rather than pushing back hard.
//!
//! **Where the guarantee is approximate.** It is a property of the continuous loop. A digital
//! controller (sampling, zero-order hold, latency), sensor noise, a miscalibrated reading or a
//! clamping actuator can still carry the true features out of `Ω` (docs/safe_law.md measures
//! how often). Outside `Ω` the law is evaluated at the nearest point of `Ω` shrunk by the
//! relative margin [`EDGE_MARGIN`], so it stays finite and holds the feature at the edge.
//! A `Scale` actuator limit (one factor on both inputs) keeps the guarantee: it multiplies `ẇ`
//! by a factor in `(0, 1]`, and `V̇ ≤ 0` still holds.

use crate::error::{EvsError, Result, nonnegative, positive};
use crate::feature::Features;
#[cfg(not(feature = "std"))]
use alloc::format;
use nalgebra::{Matrix2, Vector2};
// Without std, f64's tan/atanh/ln come from nalgebra's `ComplexField` (libm), as in the other
// math modules; with std they are f64's own. Where std is linked anyway (test builds), f64's
// inherent methods win and the import goes unused.
#[cfg(not(feature = "std"))]
#[allow(unused_imports)]
use nalgebra::ComplexField as _;

/// The relative margin inside `∂Ω` at which readings outside `Ω` are evaluated: `|γ|` is
/// clamped to `(1 − ε) γ_b` and `δ` to `δ_min + ε (δ* − δ_min)`.
pub const EDGE_MARGIN: f64 = 1e-9;

/// The safe set `Ω = {|γ| < γ_b, δ > δ_min}` of the feature space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafeSet {
    bearing_bound: f64,
    min_range: f64,
}

impl SafeSet {
    /// `Ω` with bearing bound `γ_b > 0` (`f64::INFINITY`: none) and minimum range `δ_min ≥ 0`.
    pub fn new(bearing_bound: f64, min_range: f64) -> Result<Self> {
        if bearing_bound.is_nan() || bearing_bound <= 0.0 {
            return Err(EvsError::invalid(
                "barrier.bearing_bound",
                bearing_bound,
                "must be > 0 (inf for no bound)",
            ));
        }
        nonnegative("barrier.min_range", min_range)?;
        Ok(SafeSet {
            bearing_bound,
            min_range,
        })
    }

    /// `Ω` for a camera of full horizontal field of view `fov` (rad, in `(0, π)`; `None`: no
    /// bound) and a law of focal length `λ`: `γ_b = λ tan(fov / 2)`.
    pub fn from_fov(fov: Option<f64>, focal_length: f64, min_range: f64) -> Result<Self> {
        positive("focal_length", focal_length)?;
        let bound = match fov {
            None => f64::INFINITY,
            Some(f) if f > 0.0 && f < core::f64::consts::PI => focal_length * (0.5 * f).tan(),
            Some(f) => {
                return Err(EvsError::invalid(
                    "barrier.fov",
                    f,
                    "must lie in (0, π) rad",
                ));
            }
        };
        SafeSet::new(bound, min_range)
    }

    /// `γ_b`, in the unit of `λ` (infinite when the bearing is free).
    pub fn bearing_bound(&self) -> f64 {
        self.bearing_bound
    }

    /// `δ_min`, m.
    pub fn min_range(&self) -> f64 {
        self.min_range
    }

    /// Whether the bearing is bounded (a field of view).
    pub fn bounds_bearing(&self) -> bool {
        self.bearing_bound.is_finite()
    }

    /// `s ∈ Ω` (strictly inside; false for NaN).
    pub fn contains(&self, s: &Features) -> bool {
        s[0].abs() < self.bearing_bound && s[1] > self.min_range
    }
}

/// The barrier law for a safe set `Ω` and a goal `s* ∈ Ω`: `ψ`, `Dψ` and
/// `ṡ* = −Dψ(s)⁻¹ K (ψ(s) − ψ(s*))` (see the module documentation). Copy, allocation-free.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BarrierLaw {
    set: SafeSet,
    desired: Features,
    /// `c₁ = γ_b (1 − b²)`, `b = γ*/γ_b`.
    c1: f64,
    /// `1 / γ_b`.
    inv_bound: f64,
    /// `2 / (γ_b (1 + b))`: `atanh(a) − atanh(b) = ½ log1p(z)` with
    /// `z = 2 (γ − γ*) / (γ_b (1 + b) (1 − a))`.
    z_scale: f64,
    /// `1 / (1 − b²)`.
    inv_edge_star: f64,
    /// `c₂ = δ* − δ_min`.
    c2: f64,
    inv_c2: f64,
    /// `(1 − ε) γ_b` and `δ_min + ε c₂`: where readings outside `Ω` are evaluated.
    gamma_edge: f64,
    delta_edge: f64,
}

impl BarrierLaw {
    /// Errors (`OutOfDomain`) if the goal `s*` is not inside `Ω`.
    pub fn new(set: SafeSet, desired: Features) -> Result<Self> {
        if !set.contains(&desired) {
            return Err(EvsError::OutOfDomain(format!(
                "the goal s* = [{:?}, {:?}] is outside the barrier's safe set \
                 Ω = {{|γ| < {:?}, δ > {:?}}}",
                desired[0], desired[1], set.bearing_bound, set.min_range
            )));
        }
        let (gb, dmin) = (set.bearing_bound, set.min_range);
        let (c1, inv_bound, z_scale, inv_edge_star) = if gb.is_finite() {
            let b = desired[0] / gb;
            (
                gb * ((1.0 - b) * (1.0 + b)),
                1.0 / gb,
                2.0 / (gb * (1.0 + b)),
                1.0 / ((1.0 - b) * (1.0 + b)),
            )
        } else {
            (1.0, 0.0, 0.0, 1.0)
        };
        let c2 = desired[1] - dmin;
        Ok(BarrierLaw {
            set,
            desired,
            c1,
            inv_bound,
            z_scale,
            inv_edge_star,
            c2,
            inv_c2: 1.0 / c2,
            gamma_edge: (1.0 - EDGE_MARGIN) * gb,
            delta_edge: dmin + EDGE_MARGIN * c2,
        })
    }

    pub fn set(&self) -> &SafeSet {
        &self.set
    }

    pub fn desired(&self) -> &Features {
        &self.desired
    }

    /// `ψ(s)`; NaN or infinite outside `Ω`.
    pub fn psi(&self, s: &Features) -> Vector2<f64> {
        let w1 = if self.set.bounds_bearing() {
            self.c1 * (s[0] * self.inv_bound).atanh()
        } else {
            s[0]
        };
        Vector2::new(
            w1,
            self.c2 * ((s[1] - self.set.min_range) * self.inv_c2).ln(),
        )
    }

    /// `Dψ(s) = diag(c₁ γ_b / (γ_b² − γ²), c₂ / (δ − δ_min))`
    /// `= diag((1 − b²)/(1 − a²), c₂ / (δ − δ_min))` with `a = γ/γ_b`, `b = γ*/γ_b`;
    /// `Dψ(s*) = I`.
    pub fn psi_jacobian(&self, s: &Features) -> Matrix2<f64> {
        let d11 = if self.set.bounds_bearing() {
            let a = s[0] * self.inv_bound;
            1.0 / (((1.0 - a) * (1.0 + a)) * self.inv_edge_star)
        } else {
            1.0
        };
        Matrix2::new(d11, 0.0, 0.0, self.c2 / (s[1] - self.set.min_range))
    }

    /// `ψ(s̄) − ψ(s*)`, `s̄` the reading clamped into `Ω` shrunk by [`EDGE_MARGIN`].
    pub fn psi_error(&self, s: &Features) -> Vector2<f64> {
        let [w1, w2, _, _] = self.parts(s[0], s[1], |x: f64| x.ln());
        Vector2::new(w1, w2)
    }

    /// The feature rate the law asks for, `ṡ* = −Dψ(s̄)⁻¹ K (ψ(s̄) − ψ(s*))`; the control
    /// is `u = J(s)⁻¹ ṡ*`.
    #[inline]
    pub fn feature_rate(&self, gain: &Matrix2<f64>, s: &Features) -> Vector2<f64> {
        let [w1, w2, d1, d2] = self.parts(s[0], s[1], |x: f64| x.ln());
        barrier_rate(
            [gain[(0, 0)], gain[(0, 1)], gain[(1, 0)], gain[(1, 1)]],
            w1,
            w2,
            d1,
            d2,
        )
    }

    #[inline(always)]
    fn parts(&self, gamma: f64, delta: f64, ln: impl Fn(f64) -> f64) -> [f64; 4] {
        if self.set.bounds_bearing() {
            self.parts_of::<true>(gamma, delta, ln)
        } else {
            self.parts_of::<false>(gamma, delta, ln)
        }
    }

    /// `[ψ₁(s̄) − ψ₁(s*), ψ₂(s̄) − ψ₂(s*), (Dψ⁻¹)₁₁, (Dψ⁻¹)₂₂]`, branch-free (selects only), with
    /// the logarithm given: `f64::ln` here, the batch engine's vectorizable
    /// [`ln_lane`]. `FOV` says whether the bearing is bounded. NaN readings give NaN.
    ///
    /// `atanh(a) − atanh(b)` is one logarithm, `½ ln((1+a)/(1−a) · (1−b)/(1+b)) = ½ log1p(z)`
    /// with `z = 2 (a − b) / ((1 − a)(1 + b))`, and `(Dψ⁻¹)₁₁ = (1 − a²)/(1 − b²)` with
    /// `a = γ/γ_b`, `b = γ*/γ_b`. The `log1p` form keeps its digits however wide the field of
    /// view (`ln` of the product would cancel to 0 once `|γ − γ*| / γ_b` nears round-off).
    #[inline(always)]
    pub(crate) fn parts_of<const FOV: bool>(
        &self,
        gamma: f64,
        delta: f64,
        ln: impl Fn(f64) -> f64,
    ) -> [f64; 4] {
        let (w1, d1) = if FOV {
            // NaN falls through both selects, so it reaches the control (and is reported).
            let g = if gamma > self.gamma_edge {
                self.gamma_edge
            } else if gamma < -self.gamma_edge {
                -self.gamma_edge
            } else {
                gamma
            };
            let a = g * self.inv_bound;
            let (p, m) = (1.0 + a, 1.0 - a);
            let z = (g - self.desired[0]) * self.z_scale / m;
            (
                0.5 * self.c1 * log1p_from(z, &ln),
                (m * p) * self.inv_edge_star,
            )
        } else {
            (gamma - self.desired[0], 1.0)
        };
        let d = if delta < self.delta_edge {
            self.delta_edge
        } else {
            delta
        };
        let r = (d - self.set.min_range) * self.inv_c2;
        [w1, self.c2 * ln(r), d1, r]
    }
}

/// `log1p(z) = ln(1 + z)` to a few ulps from any accurate `ln` (Goldberg's trick: `u = 1 + z`
/// is rounded, `u − 1` is exact, and `z / (u − 1)` corrects the rounding). Branch-free.
#[inline(always)]
pub(crate) fn log1p_from(z: f64, ln: &impl Fn(f64) -> f64) -> f64 {
    let u = 1.0 + z;
    let d = u - 1.0;
    // `d == 0` (|z| below half an ulp of 1): log1p(z) = z to within z²/2.
    let l = ln(u) * (z / d);
    if d == 0.0 { z } else { l }
}

/// `ṡ* = −diag(d₁, d₂) K w̃` for `K = [k₀ k₁; k₂ k₃]`.
#[inline(always)]
pub(crate) fn barrier_rate(k: [f64; 4], w1: f64, w2: f64, d1: f64, d2: f64) -> Vector2<f64> {
    Vector2::new(
        -(d1 * (k[0] * w1 + k[1] * w2)),
        -(d2 * (k[2] * w1 + k[3] * w2)),
    )
}

/// The natural logarithm with only IEEE-exact operations (+, −, ×, ÷) and integer bit
/// operations, branch-free, so that a loop over lanes vectorizes and every instruction set
/// computes the same bits (no FMA is ever formed from it). fdlibm's / musl's `log`: reduce
/// `x = 2ᵏ m` with `m ∈ [√2/2, √2)`, then `ln m = f − f²/2 + s (f²/2 + R(s²))` with
/// `f = m − 1`, `s = f / (2 + f)` and the minimax polynomial `R`; error below 1 ulp.
/// For positive normal `x`; `0` gives `-inf`, `+inf` gives `+inf`, NaN and negatives NaN
/// (subnormals, which the law never produces, lose accuracy).
#[inline(always)]
pub fn ln_lane(x: f64) -> f64 {
    // fdlibm's constants (e_log.c), bit for bit.
    const LN2_HI: f64 = 0.693_147_180_369_123_8; // 0x3fe62e42_fee00000
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10; // 0x3dea39ef_35793c76
    const LG1: f64 = 0.666_666_666_666_673_5; // 0x3fe55555_55555593
    const LG2: f64 = 0.399_999_999_994_094_2; // 0x3fd99999_9997fa04
    const LG3: f64 = 0.285_714_287_436_623_9; // 0x3fd24924_94229359
    const LG4: f64 = 0.222_221_984_321_497_84; // 0x3fcc71c5_1d8e78af
    const LG5: f64 = 0.181_835_721_616_180_5; // 0x3fc74664_96cb03de
    const LG6: f64 = 0.153_138_376_992_093_73; // 0x3fc39a09_d078c69f
    const LG7: f64 = 0.147_981_986_051_165_86; // 0x3fc2f112_df3e5244
    // Shift the exponent so that the mantissa lands in [√2/2, √2) (musl: on the high word).
    let ix = x
        .to_bits()
        .wrapping_add((0x3ff0_0000u64 - 0x3fe6_a09e) << 32);
    let e = ix >> 52; // biased exponent (x > 0: 0 ..= 2047)
    // e as f64 without an int→float conversion (not vectorizable before AVX-512): 2⁵² + e.
    let k = f64::from_bits(0x4330_0000_0000_0000 | e) - 4_503_599_627_370_496.0 - 1023.0;
    let m = f64::from_bits((ix & 0x000f_ffff_ffff_ffff) + (0x3fe6_a09eu64 << 32));
    let f = m - 1.0;
    let hfsq = 0.5 * f * f;
    let s = f / (2.0 + f);
    let z = s * s;
    let w = z * z;
    let t1 = w * (LG2 + w * (LG4 + w * LG6));
    let t2 = z * (LG1 + w * (LG3 + w * (LG5 + w * LG7)));
    let r = t2 + t1;
    let y = s * (hfsq + r) + k * LN2_LO - hfsq + f + k * LN2_HI;
    // The special cases, as selects.
    let y = if x == f64::INFINITY { x } else { y };
    let y = if x == 0.0 { f64::NEG_INFINITY } else { y };
    if x >= 0.0 { y } else { f64::NAN }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::{Controller, Gain};
    use crate::jacobian::interaction_matrix;

    fn law(fov: Option<f64>, min_range: f64, desired: (f64, f64)) -> BarrierLaw {
        BarrierLaw::new(
            SafeSet::from_fov(fov, 1.0, min_range).unwrap(),
            Vector2::new(desired.0, desired.1),
        )
        .unwrap()
    }

    fn laws() -> [BarrierLaw; 3] {
        [
            law(Some(1.0471975511965976), 0.5, (0.1, 2.0)),
            law(None, 0.0, (-0.2, 1.5)),
            law(Some(2.5), 0.25, (0.0, 2.0)),
        ]
    }

    #[test]
    fn psi_jacobian_matches_finite_differences() {
        for b in laws() {
            for s in [
                Vector2::new(0.3, 3.0),
                Vector2::new(-0.5, 0.9),
                Vector2::new(0.55, 7.0),
                Vector2::new(0.0, 2.0),
            ] {
                let h = 1e-6;
                let mut fd = Matrix2::zeros();
                for j in 0..2 {
                    let e = Vector2::from_fn(|i, _| if i == j { h } else { 0.0 });
                    fd.set_column(j, &((b.psi(&(s + e)) - b.psi(&(s - e))) / (2.0 * h)));
                }
                let dpsi = b.psi_jacobian(&s);
                assert!(
                    (fd - dpsi).norm() < 1e-7 * (1.0 + dpsi.norm()),
                    "{b:?} {s}: {fd} vs {dpsi}"
                );
            }
            // The scaling makes Dψ(s*) = I (so the law is the proportional one to first order).
            assert!((b.psi_jacobian(b.desired()) - Matrix2::identity()).norm() < 1e-15);
        }
    }

    #[test]
    fn psi_error_is_psi_minus_psi_of_the_goal() {
        for b in laws() {
            for s in [
                Vector2::new(0.3, 3.0),
                Vector2::new(-0.5, 0.9),
                Vector2::new(0.55, 7.0),
            ] {
                let direct = b.psi(&s) - b.psi(b.desired());
                assert!(
                    (b.psi_error(&s) - direct).norm() < 1e-14 * (1.0 + direct.norm()),
                    "{s}"
                );
            }
            assert!(b.psi_error(b.desired()).norm() < 1e-15);
        }
    }

    #[test]
    fn law_makes_psi_decay_as_minus_k() {
        // d/dt ψ(s) = Dψ ṡ = Dψ J u = −K (ψ(s) − ψ(s*)), for a non-normal K too.
        let k = Matrix2::new(1.0, 1.8, 0.0, 1.0);
        for b in laws() {
            let c = Controller::new(1.0, Gain::new(k).unwrap(), *b.desired())
                .unwrap()
                .with_barrier(*b.set())
                .unwrap();
            for s in [Vector2::new(0.3, 3.0), Vector2::new(-0.5, 0.9)] {
                let wdot = b.psi_jacobian(&s) * interaction_matrix(&s, 1.0) * c.step(&s).unwrap();
                assert!(
                    (wdot + k * b.psi_error(&s)).norm() < 1e-12 * (1.0 + wdot.norm()),
                    "{s}"
                );
            }
        }
    }

    #[test]
    fn readings_outside_the_set_give_a_finite_holding_law() {
        let b = law(Some(1.0471975511965976), 0.5, (0.0, 2.0));
        let k = Matrix2::new(1.0, 0.3, 0.3, 1.0);
        let (gb, dmin) = (b.set().bearing_bound(), b.set().min_range());
        let (g_edge, d_edge) = ((1.0 - EDGE_MARGIN) * gb, dmin + EDGE_MARGIN * (2.0 - dmin));
        for s in [
            Vector2::new(0.8, 3.0),
            Vector2::new(-5.0, 3.0),
            Vector2::new(0.1, 0.4),
            Vector2::new(2.0, 0.1),
        ] {
            assert!(!b.set().contains(&s));
            let v = b.feature_rate(&k, &s);
            assert!(v.iter().all(|x| x.is_finite()), "{s}: {v}");
            // Evaluated at the edge-clamped reading, exactly.
            let clamped = Vector2::new(s[0].clamp(-g_edge, g_edge), s[1].max(d_edge));
            assert_eq!(v, b.feature_rate(&k, &clamped), "{s}");
            // And it holds there: the rate of each out-of-bounds coordinate is ~ε of its size
            // inside (Dψ⁻¹ ∝ the distance to the edge), so the feature barely moves.
            if s[0].abs() > gb {
                assert!(v[0].abs() < 1e-6, "{s}: {v}");
            }
            if s[1] <= dmin {
                assert!(v[1].abs() < 1e-6, "{s}: {v}");
            }
        }
        assert!(
            b.feature_rate(&k, &Vector2::new(f64::NAN, 3.0))
                .iter()
                .any(|x| x.is_nan())
        );
    }

    #[test]
    fn psi_error_keeps_its_digits_for_a_field_of_view_near_pi() {
        // ψ₁(γ) − ψ₁(γ*) → γ − γ* as γ_b → ∞; the one-logarithm form must not cancel to 0.
        for fov in [
            3.0,
            core::f64::consts::PI - 1e-9,
            core::f64::consts::PI - 1e-15,
        ] {
            let b = law(Some(fov), 0.0, (0.0, 2.0));
            let w = b.psi_error(&Vector2::new(1e-3, 2.0));
            let gb = b.set().bearing_bound();
            let exact = gb * (1e-3 / gb).atanh(); // c₁ = γ_b when γ* = 0
            assert!(
                (w[0] - exact).abs() <= 1e-12 * exact,
                "fov {fov}: {} vs {exact}",
                w[0]
            );
        }
    }

    #[test]
    fn bad_sets_and_goals_are_refused() {
        assert!(SafeSet::new(0.0, 0.0).is_err());
        assert!(SafeSet::new(f64::NAN, 0.0).is_err());
        assert!(SafeSet::new(1.0, -0.1).is_err());
        assert!(SafeSet::from_fov(Some(3.2), 1.0, 0.0).is_err());
        assert!(SafeSet::from_fov(Some(0.0), 1.0, 0.0).is_err());
        let set = SafeSet::from_fov(Some(1.0471975511965976), 1.0, 0.5).unwrap();
        assert!((set.bearing_bound() - 1.0 / 3f64.sqrt()).abs() < 1e-15);
        assert!(matches!(
            BarrierLaw::new(set, Vector2::new(0.6, 2.0)),
            Err(EvsError::OutOfDomain(_))
        ));
        assert!(matches!(
            BarrierLaw::new(set, Vector2::new(0.0, 0.5)),
            Err(EvsError::OutOfDomain(_))
        ));
    }

    #[test]
    fn lane_logarithm_is_within_an_ulp_of_ln() {
        let mut worst = 0.0f64;
        let mut x = 1e-12;
        while x < 1e12 {
            for y in [x, x * (1.0 + 1e-15), 1.0 + (x - 1.0) * 1e-9] {
                let (a, b) = (ln_lane(y), y.ln());
                let ulp = (b.abs() * f64::EPSILON).max(f64::MIN_POSITIVE);
                worst = worst.max((a - b).abs() / ulp);
            }
            x *= 1.013;
        }
        assert!(worst <= 2.0, "worst {worst} ulp"); // both are within 1 ulp of the truth
        assert_eq!(ln_lane(1.0), 0.0);
        assert_eq!(ln_lane(2.0), core::f64::consts::LN_2);
        assert_eq!(ln_lane(f64::INFINITY), f64::INFINITY);
        assert_eq!(ln_lane(0.0), f64::NEG_INFINITY);
        assert!(ln_lane(-1.0).is_nan() && ln_lane(f64::NAN).is_nan());
    }
}
