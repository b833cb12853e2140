//! `sin θ` and `cos θ` in lanes, for the planar heading: the FreeBSD / musl kernels
//! (`__kernel_sin`, `__kernel_cos`, minimax polynomials on `[−π/4, π/4]`, error below one ulp)
//! after a Cody–Waite reduction by `π/2` in three parts of 33 bits, all in IEEE operations of
//! `Pack`, so every lane gets the same bits on every instruction set. A lane beyond the
//! reduction's range (`|θ| ≥ 2²⁰ π/2`, or not finite) takes the scalar `f64::sin_cos`. The
//! constants are musl's bits (`k_sin.c`, `k_cos.c`, `__rem_pio2.c`).

// The kernels and the reduction are FreeBSD msun's, whose notice follows:
// ====================================================
// Copyright (C) 1993 by Sun Microsystems, Inc. All rights reserved.
//
// Developed at SunPro, a Sun Microsystems, Inc. business.
// Permission to use, copy, modify, and distribute this
// software is freely granted, provided that this notice
// is preserved.
// ====================================================

use super::pack::{Mask, Pack};

/// `2/π`, 53 bits.
const INV_PIO2: f64 = f64::from_bits(0x3FE45F30_6DC9C883);
/// `1.5 / ε`: `x + TO_INT − TO_INT` rounds `x` (`|x| < 2⁵¹`) to the nearest integer.
const TO_INT: f64 = 1.5 / f64::EPSILON;
/// `π/2 = PIO2_1 + PIO2_2 + PIO2_3 + PIO2_3T`, the first three of 33 bits each, so that
/// `n · PIO2_i` is exact for `|n| ≤ 2²⁰`; `PIO2_iT = π/2 − (PIO2_1 + … + PIO2_i)`.
const PIO2_1: f64 = f64::from_bits(0x3FF921FB_54400000);
const PIO2_2: f64 = f64::from_bits(0x3DD0B461_1A600000);
const PIO2_2T: f64 = f64::from_bits(0x3BA3198A_2E037073);
const PIO2_3: f64 = f64::from_bits(0x3BA3198A_2E000000);
const PIO2_3T: f64 = f64::from_bits(0x397B839A_252049C1);
/// `2⁻⁴⁹`: the cancellation beyond which the third round is taken.
const THIRD_ROUND: f64 = 1.0 / (1u64 << 49) as f64;
/// Where the reduction holds: `|θ| < 2²⁰ π/2`.
const REDUCTION_LIMIT: f64 = 1_048_576.0 * core::f64::consts::FRAC_PI_2;

const S1: f64 = f64::from_bits(0xBFC55555_55555549);
const S2: f64 = f64::from_bits(0x3F811111_1110F8A6);
const S3: f64 = f64::from_bits(0xBF2A01A0_19C161D5);
const S4: f64 = f64::from_bits(0x3EC71DE3_57B1FE7D);
const S5: f64 = f64::from_bits(0xBE5AE5E6_8A2B9CEB);
const S6: f64 = f64::from_bits(0x3DE5D93A_5ACFD57C);

const C1: f64 = f64::from_bits(0x3FA55555_5555554C);
const C2: f64 = f64::from_bits(0xBF56C16C_16C15177);
const C3: f64 = f64::from_bits(0x3EFA01A0_19CB1590);
const C4: f64 = f64::from_bits(0xBE927E4F_809C52AD);
const C5: f64 = f64::from_bits(0x3E21EE9E_BDB4B1C4);
const C6: f64 = f64::from_bits(0xBDA8FAE9_BE8838D4);

/// `(sin θ, cos θ)` lane by lane, within one ulp of the C library's (the tests below).
#[inline(always)]
pub(crate) fn sin_cos<const W: usize>(theta: Pack<W>) -> (Pack<W>, Pack<W>) {
    let c = Pack::splat;
    // θ = n π/2 + (y₀ + y₁), n = rint(2θ/π), the remainder in two parts (`__rem_pio2`'s
    // medium case).
    let n = (theta * c(INV_PIO2) + c(TO_INT)) - c(TO_INT);
    // The first round, `θ − n PIO2_1`, is exact; the second, always taken, is good to 118
    // bits; the third replaces the second's tail by `PIO2_3`, `PIO2_3T` in the lanes where
    // `|y₀| < 2⁻⁴⁹ |θ|` (a superset of musl's lanes, `e(θ) − e(y₀) > 49`, where the
    // second's subtraction is exact).
    let r1 = theta - n * c(PIO2_1);
    let w = n * c(PIO2_2);
    let r2 = r1 - w;
    let w2 = n * c(PIO2_2T) - ((r1 - r2) - w);
    let y2 = r2 - w2;
    let w = n * c(PIO2_3);
    let r3 = r2 - w;
    let w3 = n * c(PIO2_3T) - ((r2 - r3) - w);
    let third = y2.abs().lt(theta.abs() * c(THIRD_ROUND));
    let r = Pack::select(third, r3, r2);
    let w = Pack::select(third, w3, w2);
    let y0 = r - w;
    let y1 = (r - y0) - w;
    // The kernels at y₀ + y₁.
    let z = y0 * y0;
    let zz = z * z;
    let v = z * y0;
    let rs = c(S2) + z * (c(S3) + z * c(S4)) + z * zz * (c(S5) + z * c(S6));
    let sin = y0 - ((z * (c(0.5) * y1 - v * rs) - y1) - v * c(S1));
    let rc = z * (c(C1) + z * (c(C2) + z * c(C3))) + zz * zz * (c(C4) + z * (c(C5) + z * c(C6)));
    let hz = c(0.5) * z;
    let one_hz = c(1.0) - hz;
    let cos = one_hz + (((c(1.0) - one_hz) - hz) + (z * rc - y0 * y1));
    // The quadrant n mod 4 as q = n − 4 rint(n/4) ∈ {−2, …, 2}, exact.
    let q = n - c(4.0) * ((n * c(0.25) + c(TO_INT)) - c(TO_INT));
    let (q0, q1, q3) = (q.eq(c(0.0)), q.eq(c(1.0)), q.eq(c(-1.0)));
    let mut out_sin = Pack::select(q0, sin, Pack::select(q1, cos, Pack::select(q3, -cos, -sin)));
    let mut out_cos = Pack::select(q0, cos, Pack::select(q1, -sin, Pack::select(q3, sin, -cos)));
    let beyond: Mask<W> = !theta.abs().lt(c(REDUCTION_LIMIT));
    if beyond.any() {
        for lane in (0..W).filter(|&l| beyond.lane(l)) {
            (out_sin.0[lane], out_cos.0[lane]) = theta.0[lane].sin_cos();
        }
    }
    (out_sin, out_cos)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stack::fixtures::uniform;

    /// The distance in ulps between two finite values of one sign (or both zero).
    fn ulps(a: f64, b: f64) -> u64 {
        if a == b {
            return 0;
        }
        assert_eq!(a.is_sign_negative(), b.is_sign_negative(), "{a} {b}");
        a.to_bits().abs_diff(b.to_bits())
    }

    fn check(thetas: &[f64]) {
        for chunk in thetas.chunks(4) {
            let mut p = Pack::<4>::splat(chunk[0]);
            p.0[..chunk.len()].copy_from_slice(chunk);
            let (s, c) = sin_cos(p);
            for (i, &t) in chunk.iter().enumerate() {
                let (es, ec) = t.sin_cos();
                if es.is_nan() {
                    assert!(s.0[i].is_nan() && c.0[i].is_nan(), "{t}");
                    continue;
                }
                assert!(ulps(s.0[i], es) <= 1, "sin {t}: {} against {es}", s.0[i]);
                assert!(ulps(c.0[i], ec) <= 1, "cos {t}: {} against {ec}", c.0[i]);
                // Each lane alone: the same bits as in any pack.
                let (s1, c1) = sin_cos(Pack::<1>::splat(t));
                assert_eq!(s1.0[0].to_bits(), s.0[i].to_bits(), "{t}");
                assert_eq!(c1.0[0].to_bits(), c.0[i].to_bits(), "{t}");
            }
        }
    }

    #[test]
    fn within_one_ulp_of_the_c_library() {
        let mut r = uniform(17);
        let mut thetas = Vec::new();
        for scale in [1e-9, 0.5, 1.0, 4.0, 40.0, 1e3, 1e5, 1.6e6] {
            thetas.extend((0..4000).map(|_| scale * (2.0 * r() - 1.0)));
        }
        check(&thetas);
    }

    #[test]
    fn near_multiples_of_a_right_angle_and_special_values() {
        let mut thetas = vec![0.0, -0.0, 1e-300, -5e-324, f64::MIN_POSITIVE];
        for n in -2000..=2000 {
            let x = n as f64 * core::f64::consts::FRAC_PI_2;
            thetas.extend([x, x.next_up(), x.next_down(), x + 1e-9, x - 1e-9]);
        }
        // Large multiples, where the reduction cancels most.
        let mut r = uniform(5);
        for _ in 0..4000 {
            let x = (r() * 1e6).round() * core::f64::consts::FRAC_PI_2;
            thetas.extend([x, x.next_up(), x.next_down()]);
        }
        for n in [1e6, 1e7, 1e12, 1e300] {
            thetas.extend([n * core::f64::consts::FRAC_PI_2, -n]);
        }
        thetas.extend([
            REDUCTION_LIMIT,
            REDUCTION_LIMIT.next_down(),
            -REDUCTION_LIMIT,
        ]);
        thetas.extend([f64::INFINITY, f64::NEG_INFINITY, f64::NAN, f64::MAX]);
        check(&thetas);
        let (s, c) = sin_cos(Pack::<2>(core::array::from_fn(|i| [0.0, -0.0][i])));
        assert_eq!(
            s.0.map(f64::to_bits),
            [0.0f64.to_bits(), (-0.0f64).to_bits()]
        );
        assert_eq!(c.0, [1.0, 1.0]);
    }
}
