//! The vectorized stack engine: closed loops of one [`super::StackScenario`] advanced side by
//! side, one trajectory per SIMD lane, in fixed-size arrays with no heap allocation per step.
//!
//! | file | what |
//! |---|---|
//! | `pack` | `Pack<W>`: one value per lane, IEEE operations only |
//! | `field` | the scenario as a `Plan`; landmarks, domain checks, `s`, `J = J_h J_ℓ M`, `q̇` |
//! | `law` | `u = Ĵ⁽⁻¹⁾ ṡ*` in lanes: LU, Householder QR, damped least squares, `cond Ĵ` |
//! | `trig` | `sin θ`, `cos θ` of the planar heading in lanes |
//! | `kernel` | RK4 over a pack, outcomes lane by lane, the batch, the instruction-set dispatch |
//!
//! Bounds: `k ≤ MAX_K` features, `m ≤ MAX_M` inputs and `MAX_K` landmarks, no barrier; other
//! scenarios run the general loop (`stack::simulate`). Design and measurements:
//! `docs/dev/stack-simd.md`.

pub(crate) mod field;
pub(crate) mod kernel;
pub(crate) mod law;
pub(crate) mod pack;
pub(crate) mod trig;

use crate::simulation::Status;
use pack::{Mask, Pack};

/// Whether `simulate_stack` and the default batch run this engine where it holds the scenario:
/// yes unless the environment has `EVS_STACK_ENGINE=general` (read at every call), which runs
/// the general loop instead, for benchmarks against it in one process (a benchmark switch:
/// set it before the calls, not from another thread during one).
pub(crate) fn enabled() -> bool {
    std::env::var_os("EVS_STACK_ENGINE").is_none_or(|v| v != "general")
}

/// The most features the engine holds: six image points, or any mix of bearings, ranges and
/// image points up to twelve rows.
pub(crate) const MAX_K: usize = 12;

/// The most inputs: `dim se(3)`.
pub(crate) const MAX_M: usize = 6;

/// Sets `status` to `s` in the lanes of `m` that have none yet: the first violation counts.
#[inline(always)]
pub(crate) fn mark_lanes<const W: usize>(status: &mut [Option<Status>; W], m: Mask<W>, s: Status) {
    if !m.any() {
        return;
    }
    for (st, hit) in status.iter_mut().zip(m.to_array()) {
        if hit && st.is_none() {
            *st = Some(s);
        }
    }
}

/// `NumericalFailure` (if they have no status yet) in the lanes where any of `values` is not
/// finite.
#[inline(always)]
pub(crate) fn mark_non_finite<'a, const W: usize>(
    status: &mut [Option<Status>; W],
    values: impl IntoIterator<Item = &'a Pack<W>>,
) {
    let mut finite = Mask::splat(true);
    for v in values {
        finite = finite & v.is_finite();
    }
    mark_lanes(status, !finite, Status::NumericalFailure);
}

/// Sets the status of the running lanes that failed, and returns the lanes still running.
#[inline(always)]
pub(crate) fn stop_lanes<const W: usize>(
    stopped: &mut [Option<Status>; W],
    alive: Mask<W>,
    fail: &[Option<Status>; W],
) -> Mask<W> {
    let mut out = alive;
    for lane in 0..W {
        if alive.lane(lane)
            && let Some(s) = fail[lane]
        {
            stopped[lane] = Some(s);
            out.set(lane, false);
        }
    }
    out
}

#[cfg(test)]
mod tests;
