//! Fixed-width lanes of `f64` for the batch engine: plain arrays whose element-wise loops
//! LLVM turns into vector instructions (SSE2, AVX2 or AVX-512, chosen at run time in
//! [`crate::batch`]). Only correctly rounded IEEE operations are used (+, −, ×, ÷, √, the
//! fused multiply-add `mul_add`, compare), so every instruction set computes the same
//! bits: the AVX2 and AVX-512 kernels fuse with FMA instructions, the baseline kernel calls
//! the C library's `fma` (slower, the same result).

use core::ops::{Add, BitAnd, BitOr, Div, Mul, Neg, Not, Sub};

/// Trajectories simulated together in one block: 64, so that a stage's lane loop splits into
/// slices of a vector or two each (see `batch::step_lanes`); measured on an AMD EPYC (AVX2)
/// 5 % faster than 32 and as fast as 128.
pub const LANES: usize = 64;

pub type Lane = [f64; LANES];

/// Lanes a [`Group`] advances side by side in one pass of a lane loop's body, operation by
/// operation: two independent vectors interleaved fill the waits of a chain of dependent
/// operations (three or four spill registers and are slower). Divides [`LANES`].
pub(crate) const GROUP: usize = 2;

/// The numbers the batch kernel computes with: one lane (`f64`; the lane loop vectorizes it)
/// or [`Group`]. The same expression gives the same bits in both, lane by lane.
pub(crate) trait Num:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    type Mask: Copy
        + BitAnd<Output = Self::Mask>
        + BitOr<Output = Self::Mask>
        + Not<Output = Self::Mask>;
    fn splat(v: f64) -> Self;
    fn sqrt(self) -> Self;
    /// `self · a + b` rounded once (IEEE 754 fused multiply-add).
    fn mul_add(self, a: Self, b: Self) -> Self;
    fn abs(self) -> Self;
    /// `f64::max` lane by lane (IEEE maxNum: the other operand where one is NaN).
    fn max(self, o: Self) -> Self;
    /// `f64::min` lane by lane.
    fn min(self, o: Self) -> Self;
    fn gt(self, o: Self) -> Self::Mask;
    fn lt(self, o: Self) -> Self::Mask;
    fn eq(self, o: Self) -> Self::Mask;
    /// `if m { a } else { b }` lane by lane, both evaluated: a select, never a branch (nor a
    /// masked load or store, which LLVM makes of a branch in a vectorized loop).
    fn select(m: Self::Mask, a: Self, b: Self) -> Self;
    /// Lanes per value.
    const WIDTH: usize;
    /// The value of pass `i` of a lane loop over `a` (lanes `i, i + LANES / WIDTH, …`).
    fn load(a: &Lane, i: usize) -> Self;
    fn store(self, a: &mut Lane, i: usize);
    fn any(m: Self::Mask) -> bool;
    /// Applies a scalar function lane by lane.
    fn map<const N: usize, const M: usize>(
        args: [Self; N],
        f: impl Fn([f64; N]) -> [f64; M],
    ) -> [Self; M];
}

impl Num for f64 {
    type Mask = bool;
    const WIDTH: usize = 1;
    #[inline(always)]
    fn load(a: &Lane, i: usize) -> Self {
        a[i]
    }
    #[inline(always)]
    fn store(self, a: &mut Lane, i: usize) {
        a[i] = self;
    }
    #[inline(always)]
    fn any(m: bool) -> bool {
        m
    }
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn mul_add(self, a: Self, b: Self) -> Self {
        f64::mul_add(self, a, b)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        f64::max(self, o)
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        f64::min(self, o)
    }
    #[inline(always)]
    fn gt(self, o: Self) -> bool {
        self > o
    }
    #[inline(always)]
    fn lt(self, o: Self) -> bool {
        self < o
    }
    #[inline(always)]
    fn eq(self, o: Self) -> bool {
        self == o
    }
    #[inline(always)]
    fn select(m: bool, a: Self, b: Self) -> Self {
        core::hint::select_unpredictable(m, a, b)
    }
    #[inline(always)]
    fn map<const N: usize, const M: usize>(
        args: [Self; N],
        f: impl Fn([f64; N]) -> [f64; M],
    ) -> [Self; M] {
        f(args)
    }
}

/// [`GROUP`] lanes, every operation element-wise.
#[derive(Clone, Copy)]
pub(crate) struct Group(pub [f64; GROUP]);

/// A comparison of two [`Group`]s, lane by lane.
#[derive(Clone, Copy)]
pub(crate) struct GroupMask(pub [bool; GROUP]);

/// `[e(0), e(1), …]` for the lanes `g` of a group, written out: loops over `g` (from
/// `array::from_fn`, `map`) are not always unrolled before the loop vectorizer runs, and then
/// it vectorizes them instead of the lane loop around them.
macro_rules! per_lane {
    (|$g:ident| $e:expr) => {
        [
            {
                let $g = 0;
                $e
            },
            {
                let $g = 1;
                $e
            },
        ]
    };
}
const _: () = assert!(GROUP == 2, "per_lane! writes out GROUP lanes");

impl GroupMask {
    /// Whether any lane is set.
    #[inline(always)]
    pub fn any(self) -> bool {
        self.0[0] | self.0[1]
    }
}

macro_rules! elementwise {
    ($ty:ident, $out:ident, $($trait:ident $method:ident $op:tt),*) => {$(
        impl $trait for $ty {
            type Output = $out;
            #[inline(always)]
            fn $method(self, o: Self) -> $out {
                $out(per_lane!(|g| self.0[g] $op o.0[g]))
            }
        }
    )*};
}
elementwise!(Group, Group, Add add +, Sub sub -, Mul mul *, Div div /);
elementwise!(GroupMask, GroupMask, BitAnd bitand &, BitOr bitor |);

impl Neg for Group {
    type Output = Group;
    #[inline(always)]
    fn neg(self) -> Group {
        Group(per_lane!(|g| -self.0[g]))
    }
}

impl Not for GroupMask {
    type Output = GroupMask;
    #[inline(always)]
    fn not(self) -> GroupMask {
        GroupMask(per_lane!(|g| !self.0[g]))
    }
}

impl Num for Group {
    type Mask = GroupMask;
    const WIDTH: usize = GROUP;
    #[inline(always)]
    fn load(a: &Lane, i: usize) -> Self {
        Group(per_lane!(|g| a[i + g * (LANES / GROUP)]))
    }
    #[inline(always)]
    fn store(self, a: &mut Lane, i: usize) {
        let _ = per_lane!(|g| a[i + g * (LANES / GROUP)] = self.0[g]);
    }
    #[inline(always)]
    fn any(m: GroupMask) -> bool {
        m.any()
    }
    #[inline(always)]
    fn splat(v: f64) -> Self {
        Group([v; GROUP])
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        Group(per_lane!(|g| self.0[g].sqrt()))
    }
    #[inline(always)]
    fn mul_add(self, a: Self, b: Self) -> Self {
        Group(per_lane!(|g| self.0[g].mul_add(a.0[g], b.0[g])))
    }
    #[inline(always)]
    fn abs(self) -> Self {
        Group(per_lane!(|g| self.0[g].abs()))
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        Group(per_lane!(|g| self.0[g].max(o.0[g])))
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        Group(per_lane!(|g| self.0[g].min(o.0[g])))
    }
    #[inline(always)]
    fn gt(self, o: Self) -> GroupMask {
        GroupMask(per_lane!(|g| self.0[g] > o.0[g]))
    }
    #[inline(always)]
    fn lt(self, o: Self) -> GroupMask {
        GroupMask(per_lane!(|g| self.0[g] < o.0[g]))
    }
    #[inline(always)]
    fn eq(self, o: Self) -> GroupMask {
        GroupMask(per_lane!(|g| self.0[g] == o.0[g]))
    }
    #[inline(always)]
    fn select(m: GroupMask, a: Self, b: Self) -> Self {
        Group(per_lane!(|g| core::hint::select_unpredictable(
            m.0[g], a.0[g], b.0[g]
        )))
    }
    #[inline(always)]
    fn map<const N: usize, const M: usize>(
        args: [Self; N],
        f: impl Fn([f64; N]) -> [f64; M],
    ) -> [Self; M] {
        let per_lane: [[f64; M]; GROUP] = per_lane!(|g| f(args.map(|a| a.0[g])));
        core::array::from_fn(|m| Group(per_lane!(|g| per_lane[g][m])))
    }
}
