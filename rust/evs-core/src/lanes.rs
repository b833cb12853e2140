//! Fixed-width lanes of `f64` for the batch engine: plain arrays whose element-wise loops
//! LLVM turns into vector instructions (SSE2, AVX2 or AVX-512, chosen at run time by
//! run-time detection in [`crate::batch`]). Only IEEE-exact operations (+, −, ×, ÷, √, compare)
//! are used, and no fused multiply-add, so every target computes the same bits.

/// Trajectories simulated together in one block.
pub const LANES: usize = 8;

pub type Lane = [f64; LANES];

/// `sin x` and `cos x` for every lane, branch-free so it vectorizes: Cody–Waite reduction
/// by `π/2` to `[−π/4, π/4]` and Cephes' minimax polynomials (≈1 ulp there). Accurate for
/// `|x| < 1e9`; headings never come near that.
#[inline(always)]
pub fn sin_cos(x: &Lane) -> (Lane, Lane) {
    // π/2 split in three so that m·P1 and m·P2 are exact for |m| < 2^26.
    const P1: f64 = 2.0 * 7.853_981_256_484_985_351_56e-1;
    const P2: f64 = 2.0 * 3.774_894_707_930_798_176_68e-8;
    const P3: f64 = 2.0 * 2.695_151_429_079_059_526_45e-15;
    // Adding 1.5·2^52 rounds to an integer and leaves it in the low mantissa bits.
    const ROUNDER: f64 = 6_755_399_441_055_744.0;
    const S: [f64; 6] = [
        1.589_623_015_765_465_680_60e-10,
        -2.505_074_776_285_780_728_66e-8,
        2.755_731_362_138_572_452_13e-6,
        -1.984_126_982_958_953_859_96e-4,
        8.333_333_333_322_118_588_78e-3,
        -1.666_666_666_666_663_072_95e-1,
    ];
    const C: [f64; 6] = [
        -1.135_853_652_138_768_173_00e-11,
        2.087_570_084_197_473_167_78e-9,
        -2.755_731_417_929_673_881_12e-7,
        2.480_158_728_885_170_453_48e-5,
        -1.388_888_888_887_305_641_16e-3,
        4.166_666_666_666_659_292_18e-2,
    ];
    let mut sin = [0.0; LANES];
    let mut cos = [0.0; LANES];
    for i in 0..LANES {
        let t = x[i] * std::f64::consts::FRAC_2_PI + ROUNDER;
        let quadrant = t.to_bits() & 3;
        let m = t - ROUNDER;
        let r = ((x[i] - m * P1) - m * P2) - m * P3;
        let z = r * r;
        let ps = ((((S[0] * z + S[1]) * z + S[2]) * z + S[3]) * z + S[4]) * z + S[5];
        let pc = ((((C[0] * z + C[1]) * z + C[2]) * z + C[3]) * z + C[4]) * z + C[5];
        let sr = r + r * z * ps;
        let cr = 1.0 - 0.5 * z + z * z * pc;
        let swap = quadrant & 1 == 1;
        let (s, c) = if swap { (cr, sr) } else { (sr, cr) };
        // sin is negative in quadrants 2, 3; cos in quadrants 1, 2.
        let sin_sign = (quadrant & 2) << 62;
        let cos_sign = ((quadrant + 1) & 2) << 62;
        sin[i] = f64::from_bits(s.to_bits() ^ sin_sign);
        cos[i] = f64::from_bits(c.to_bits() ^ cos_sign);
    }
    (sin, cos)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn check(xs: Lane) {
        let (s, c) = sin_cos(&xs);
        for i in 0..LANES {
            let (es, ec) = xs[i].sin_cos();
            assert!((s[i] - es).abs() <= 2.5e-16 * (1.0 + xs[i].abs() * 1e-6), "sin {} {} {}", xs[i], s[i], es);
            assert!((c[i] - ec).abs() <= 2.5e-16 * (1.0 + xs[i].abs() * 1e-6), "cos {} {} {}", xs[i], c[i], ec);
        }
    }

    #[test]
    fn quadrant_boundaries_and_special_values() {
        use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};
        check([0.0, -0.0, FRAC_PI_4, FRAC_PI_2, PI, -PI, 3.0 * FRAC_PI_2, 2.0 * PI]);
        check([FRAC_PI_4 + 1e-12, FRAC_PI_4 - 1e-12, -FRAC_PI_4, 1e-300, 100.0, -1000.0, 12345.678, 1e6]);
        let (s, c) = sin_cos(&[f64::NAN, f64::INFINITY, 0., 0., 0., 0., 0., 0.]);
        assert!(s[0].is_nan() && c[0].is_nan() && !s[1].is_finite());
    }

    proptest! {
        #[test]
        fn matches_std(xs in prop::array::uniform8(-200.0f64..200.0)) {
            check(xs);
        }
    }
}
