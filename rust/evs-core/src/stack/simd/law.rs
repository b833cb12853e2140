//! `u = Ĵ⁽⁻¹⁾ ṡ*` in lanes (placeholder: the interface the kernel calls).

use super::pack::Pack;
use super::{MAX_K, MAX_M};

/// `Ĵ`, row-major, `k × m` used.
pub(crate) type Jacobian<const W: usize> = [[Pack<W>; MAX_M]; MAX_K];
