//! `u = Ĵ⁽⁻¹⁾ ṡ*` in lanes (temporary: normal equations, for the kernel's first tests).

use super::pack::Pack;
use super::{MAX_K, MAX_M};
use crate::stack::inversion::StackController;

/// `Ĵ`, row-major, `k × m` used.
pub(crate) type Jacobian<const W: usize> = [[Pack<W>; MAX_M]; MAX_K];

/// What `cond Ĵ` reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ConditionMode {
    Exact,
    Bound,
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct LaneLaw {
    k: usize,
    m: usize,
}

impl LaneLaw {
    pub(crate) fn new(c: &StackController, _mode: ConditionMode) -> Option<LaneLaw> {
        (c.features() <= MAX_K && c.inputs() <= MAX_M && c.barrier().is_none()).then_some(LaneLaw {
            k: c.features(),
            m: c.inputs(),
        })
    }

    #[inline(always)]
    pub(crate) fn solve<const W: usize>(
        &self,
        j: &Jacobian<W>,
        rate: &[Pack<W>; MAX_K],
        _want_condition: bool,
        u: &mut [Pack<W>; MAX_M],
    ) -> Pack<W> {
        let (k, m) = (self.k, self.m);
        let z = Pack::zero();
        let mut a = [[z; MAX_M]; MAX_M];
        let mut b = [z; MAX_M];
        for r in 0..m {
            for c in 0..m {
                let mut acc = z;
                for i in 0..k {
                    acc = acc + j[i][r] * j[i][c];
                }
                a[r][c] = acc;
            }
            let mut acc = z;
            for i in 0..k {
                acc = acc + j[i][r] * rate[i];
            }
            b[r] = acc;
        }
        for p in 0..m {
            for r in p + 1..m {
                let f = a[r][p] / a[p][p];
                for c in p..m {
                    a[r][c] = a[r][c] - f * a[p][c];
                }
                b[r] = b[r] - f * b[p];
            }
        }
        for r in (0..m).rev() {
            let mut acc = b[r];
            for c in r + 1..m {
                acc = acc - a[r][c] * u[c];
            }
            u[r] = acc / a[r][r];
        }
        Pack::splat(f64::NAN)
    }
}
