//! The vectorized stack engine: closed loops of one [`super::StackScenario`] advanced side by
//! side, one trajectory per SIMD lane, in fixed-size arrays with no heap allocation per step.
//!
//! | file | what |
//! |---|---|
//! | `pack` | `Pack<W>`: one value per lane, IEEE operations only |
//! | `law` | `u = Ĵ⁽⁻¹⁾ ṡ*` in lanes: LU, Householder QR, damped least squares, `cond Ĵ` |
//!
//! Bounds: `k ≤ MAX_K` features and `m ≤ MAX_M` inputs; larger stacks run the reference loop.

pub(crate) mod field;
pub(crate) mod kernel;
pub(crate) mod law;
pub(crate) mod pack;

/// Whether `simulate_stack` and the default batch run this engine where it holds the scenario:
/// yes unless the environment has `EVS_STACK_ENGINE=general` (read at every call), which runs
/// the general loop instead, for benchmarks against it in one process.
pub(crate) fn enabled() -> bool {
    std::env::var_os("EVS_STACK_ENGINE").is_none_or(|v| v != "general")
}

/// The most features the engine holds: six image points, or any mix of bearings, ranges and
/// image points up to twelve rows.
pub(crate) const MAX_K: usize = 12;

/// The most inputs: `dim se(3)`.
pub(crate) const MAX_M: usize = 6;
#[cfg(test)]
mod tests;
