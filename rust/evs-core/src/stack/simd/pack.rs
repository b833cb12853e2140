//! `Pack<W>`: `W` trajectories' values of one quantity, every operation lane by lane.
//!
//! Only correctly rounded IEEE 754 operations are used (+, −, ×, ÷, √, the fused multiply-add
//! `mul_add`, compare, select), so a lane's bits depend neither on `W` nor on the instruction
//! set the code is compiled for: inside the kernels' `#[target_feature]` functions LLVM turns
//! the element loops into AVX2 or AVX-512 instructions (`mul_add` into FMA), the baseline
//! build calls the C library's `fma` (slower, the same result). `Pack<1>` is the scalar loop
//! `simulate_stack` runs, with the same arithmetic.

use crate::stack::small::inverse_binade;
use core::ops::{Add, BitAnd, BitOr, Div, Mul, Neg, Not, Sub};

/// One value per lane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Pack<const W: usize>(pub [f64; W]);

/// One flag per lane, held as a vector compare leaves it: all ones for true, zero for false,
/// so that compares, logic and selects stay in the vector registers (a `[bool; W]` costs a
/// conversion between 64-bit and byte lanes at every use).
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) struct Mask<const W: usize>([u64; W]);

impl<const W: usize> core::fmt::Debug for Mask<W> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_tuple("Mask").field(&self.to_array()).finish()
    }
}

/// A lane's mask bits: all ones for true.
#[inline(always)]
const fn bits(b: bool) -> u64 {
    (b as u64).wrapping_neg()
}

/// `[f(0), …, f(W − 1)]` by a plain loop over a filled array: it inlines into the kernels'
/// `#[target_feature]` functions and vectorizes there, where `core::array::from_fn` can leave a
/// call to its closure outside them, compiled for the baseline instruction set.
macro_rules! lanes {
    (|$i:ident| $e:expr) => {{
        let mut out = [Default::default(); W];
        for $i in 0..W {
            out[$i] = $e;
        }
        out
    }};
}

macro_rules! lanewise {
    ($ty:ident, $($trait:ident $method:ident $op:tt),*) => {$(
        impl<const W: usize> $trait for $ty<W> {
            type Output = $ty<W>;
            #[inline(always)]
            fn $method(self, o: Self) -> Self {
                $ty(lanes!(|i| self.0[i] $op o.0[i]))
            }
        }
    )*};
}
lanewise!(Pack, Add add +, Sub sub -, Mul mul *, Div div /);
lanewise!(Mask, BitAnd bitand &, BitOr bitor |);

impl<const W: usize> Neg for Pack<W> {
    type Output = Pack<W>;
    #[inline(always)]
    fn neg(self) -> Self {
        Pack(lanes!(|i| -self.0[i]))
    }
}

impl<const W: usize> Not for Mask<W> {
    type Output = Mask<W>;
    #[inline(always)]
    fn not(self) -> Self {
        Mask(lanes!(|i| !self.0[i]))
    }
}

impl<const W: usize> Mask<W> {
    #[inline(always)]
    pub fn splat(b: bool) -> Self {
        Mask([bits(b); W])
    }

    /// The mask whose lane `i` is `f(i)`.
    #[inline(always)]
    pub fn from_fn(mut f: impl FnMut(usize) -> bool) -> Self {
        Mask(lanes!(|i| bits(f(i))))
    }

    /// Lane `i`'s flag.
    #[inline(always)]
    pub fn lane(self, i: usize) -> bool {
        self.0[i] != 0
    }

    /// Sets lane `i`'s flag.
    #[inline(always)]
    pub fn set(&mut self, i: usize, b: bool) {
        self.0[i] = bits(b);
    }

    /// The flags as booleans.
    #[inline(always)]
    pub fn to_array(self) -> [bool; W] {
        self.0.map(|x| x != 0)
    }

    /// Whether any lane is set.
    #[inline(always)]
    pub fn any(self) -> bool {
        self.0.iter().fold(0, |a, &b| a | b) != 0
    }

    /// Whether every lane is set.
    #[inline(always)]
    pub fn all(self) -> bool {
        self.0.iter().fold(u64::MAX, |a, &b| a & b) == u64::MAX
    }
}

impl<const W: usize> Pack<W> {
    #[inline(always)]
    pub fn splat(v: f64) -> Self {
        Pack([v; W])
    }

    #[inline(always)]
    pub fn zero() -> Self {
        Pack([0.0; W])
    }

    #[inline(always)]
    pub fn sqrt(self) -> Self {
        Pack(lanes!(|i| self.0[i].sqrt()))
    }

    /// `self · a + b` rounded once (IEEE 754 fused multiply-add).
    #[inline(always)]
    pub fn mul_add(self, a: Self, b: Self) -> Self {
        Pack(lanes!(|i| self.0[i].mul_add(a.0[i], b.0[i])))
    }

    #[inline(always)]
    pub fn abs(self) -> Self {
        Pack(lanes!(|i| self.0[i].abs()))
    }

    #[inline(always)]
    pub fn lt(self, o: Self) -> Mask<W> {
        Mask(lanes!(|i| bits(self.0[i] < o.0[i])))
    }

    #[inline(always)]
    pub fn le(self, o: Self) -> Mask<W> {
        Mask(lanes!(|i| bits(self.0[i] <= o.0[i])))
    }

    #[inline(always)]
    pub fn gt(self, o: Self) -> Mask<W> {
        Mask(lanes!(|i| bits(self.0[i] > o.0[i])))
    }

    #[inline(always)]
    pub fn eq(self, o: Self) -> Mask<W> {
        Mask(lanes!(|i| bits(self.0[i] == o.0[i])))
    }

    /// The lanes that are NaN.
    #[inline(always)]
    pub fn is_nan(self) -> Mask<W> {
        Mask(lanes!(|i| bits(self.0[i].is_nan())))
    }

    /// The lanes that are finite.
    #[inline(always)]
    pub fn is_finite(self) -> Mask<W> {
        Mask(lanes!(|i| bits(self.0[i].is_finite())))
    }

    /// `if m { a } else { b }` lane by lane, by the mask's bits: a blend, never a branch.
    #[inline(always)]
    pub fn select(m: Mask<W>, a: Self, b: Self) -> Self {
        Pack(lanes!(|i| {
            let lane = m.0[i];
            f64::from_bits((a.0[i].to_bits() & lane) | (b.0[i].to_bits() & !lane))
        }))
    }

    /// `max(self, o)` with `f64::max`'s NaN rule (a NaN operand gives the other).
    #[inline(always)]
    pub fn max(self, o: Self) -> Self {
        Pack(lanes!(|i| self.0[i].max(o.0[i])))
    }

    /// `min(self, o)` with `f64::min`'s NaN rule.
    #[inline(always)]
    pub fn min(self, o: Self) -> Self {
        Pack(lanes!(|i| self.0[i].min(o.0[i])))
    }

    /// [`inverse_binade`] lane by lane: a power of two that brings `|self|` into `[1, 2)`.
    #[inline(always)]
    pub fn inverse_binade(self) -> Self {
        Pack(lanes!(|i| inverse_binade(self.0[i])))
    }

    /// A scalar function lane by lane (transcendentals: the same scalar code on every
    /// instruction set).
    #[inline(always)]
    pub fn map(self, f: impl Fn(f64) -> f64) -> Self {
        Pack(lanes!(|i| f(self.0[i])))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lanes_compute_what_scalars_compute() {
        let a = Pack([1.5, -0.0, f64::NAN, 3.0]);
        let b = Pack([2.0, 0.0, 1.0, f64::INFINITY]);
        let c = Pack([0.1, 0.2, 0.3, -0.4]);
        for i in 0..4 {
            let (x, y, z) = (a.0[i], b.0[i], c.0[i]);
            let same = |p: f64, q: f64| p.to_bits() == q.to_bits() || (p.is_nan() && q.is_nan());
            assert!(same((a + b).0[i], x + y));
            assert!(same((a - b).0[i], x - y));
            assert!(same((a * b).0[i], x * y));
            assert!(same((a / b).0[i], x / y));
            assert!(same(a.mul_add(b, c).0[i], x.mul_add(y, z)));
            // `f64::max` / `min` may return either zero of `max(−0, +0)` (IEEE 754 maxNum),
            // and a vector and a scalar build may differ there: the engine takes maxima of
            // values whose zero has no sign that matters (|u|, cond ≥ 1).
            let same_value = |p: f64, q: f64| same(p, q) || (p == 0.0 && q == 0.0);
            assert!(same_value(a.max(b).0[i], x.max(y)));
            assert!(same_value(a.min(b).0[i], x.min(y)));
            assert!(same(b.sqrt().0[i], y.sqrt()));
            assert_eq!(a.lt(b).lane(i), x < y);
            assert_eq!(a.is_nan().lane(i), x.is_nan());
            assert_eq!(
                Pack::select(a.lt(b), a, c).0[i].to_bits(),
                if x < y { x } else { z }.to_bits()
            );
        }
        assert!(
            a.is_nan().any()
                && !a.is_nan().all()
                && a.eq(a).to_array() == [true, true, false, true]
        );
    }

    #[test]
    fn masks_select_the_exact_bits_and_read_back_as_set() {
        // A NaN with a payload, both zeros, a subnormal: select passes each through unchanged.
        let odd = [f64::from_bits(0x7ff8_0000_dead_beef), -0.0, 0.0, 5e-324];
        let (a, b) = (Pack(odd), Pack([1.0, 2.0, 3.0, 4.0]));
        let mut m = Mask::from_fn(|i| i % 2 == 0);
        m.set(1, true);
        assert_eq!(m.to_array(), [true, true, true, false]);
        assert!(m.lane(0) && !m.lane(3) && m.any() && !m.all() && (m | !m).all());
        assert!(!(m & !m).any() && format!("{m:?}") == "Mask([true, true, true, false])");
        let s = Pack::select(m, a, b);
        for i in 0..4 {
            let want = if m.lane(i) { a.0[i] } else { b.0[i] };
            assert_eq!(s.0[i].to_bits(), want.to_bits());
        }
        assert_eq!(Pack::select(!m, a, b).0[3].to_bits(), odd[3].to_bits());
    }

    #[test]
    fn inverse_binade_is_a_normal_power_of_two_that_scales_into_one_to_two() {
        let normal = [
            1.0,
            1.5,
            2.0,
            3.0e-300,
            7.9e300,
            f64::MIN_POSITIVE,
            0.999_999,
            -3.0,
        ];
        for x in normal {
            let s = Pack([x; 1]).inverse_binade().0[0];
            assert!(
                s.is_normal() && s.to_bits() & ((1 << 52) - 1) == 0,
                "{x:e}: {s:e}"
            );
            assert!(
                (1.0..2.0).contains(&(x.abs() * s)),
                "{x:e}: {s:e} · |x| = {:e}",
                x.abs() * s
            );
        }
        // |x| ≥ 2^1023: the smallest normal power, |x| · s in [2, 4).
        let s = Pack([f64::MAX; 1]).inverse_binade().0[0];
        assert_eq!(s, f64::MIN_POSITIVE);
        assert!((2.0..4.0).contains(&(f64::MAX * s)));
        // Zero, subnormals, non-finite: clamped to the normal range.
        let ends = Pack([-0.0, 5e-324, f64::INFINITY, f64::NAN]).inverse_binade();
        assert_eq!(
            ends.0,
            [
                2f64.powi(1023),
                2f64.powi(1023),
                f64::MIN_POSITIVE,
                f64::MIN_POSITIVE
            ]
        );
    }
}
