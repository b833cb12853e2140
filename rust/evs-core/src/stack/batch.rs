//! Many closed loops of one [`StackScenario`], each with its own start pose and gain, in
//! parallel on rayon. Each row runs exactly the loop [`simulate_stack`](super::simulate_stack)
//! runs (same code, same arithmetic), so row `i` equals `simulate_stack` of the scenario with
//! pose `i` and gain `i` bit for bit, whatever the thread count (proven in the tests).
//!
//! That loop is the SIMD engine (module `simd`: packs of trajectories in vector lanes) wherever
//! it holds the scenario, the general loop elsewhere ([`StackEngine`]); the general loop for
//! every row is [`StackEngine::General`] of [`simulate_stack_batch_on`].
//!
//! Malformed input is refused up front, naming the row; a start outside the sensors' domain
//! is not an error (as [`crate::batch::simulate_batch`]): that row gets its status with
//! `samples = 0` and NaN features. A row that fails mid-run just gets its status.

use super::inversion::{StackController, check_gain};
use super::simulate::{StackOutcome, StackScenario};
use super::{Frame, Space};
use crate::batch::BatchOptions;
use crate::error::{EvsError, Result};
use nalgebra::DMatrix;
use rayon::prelude::*;
use std::sync::atomic::Ordering;

/// Per-trajectory gains of a stack batch, row-major.
#[derive(Debug, Clone, Copy)]
pub enum StackGains<'a> {
    /// Every trajectory uses the scenario's gain.
    Scenario,
    /// `N` values: `K = k I`.
    Scalar(&'a [f64]),
    /// `N × k` rows: `K = diag(k₁, …, k_k)`.
    Diagonal(&'a [f64]),
    /// `N × k × k`, each `K` row-major.
    Full(&'a [f64]),
}

/// Which loop a stack batch runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StackEngine {
    /// The loop [`simulate_stack`](super::simulate_stack) runs, so that every row equals it
    /// bit for bit (the default, and `evs.sweep`'s): the SIMD engine (module `simd`: packs of
    /// trajectories in vector lanes, the instruction set chosen at run time) wherever it holds
    /// the scenario (at most 12 features, 6 inputs and 12 landmarks, no barrier), the general
    /// loop elsewhere.
    #[default]
    Lanes,
    /// The general loop (heap matrices, one trajectory per task) for every row: the engine
    /// of stacks beyond the SIMD engine's bounds, for comparison. Its rows equal the SIMD
    /// engine's to round-off.
    General,
}

/// Simulates `poses.len() / pose_dim` closed loops (rows of pose vectors) and returns one
/// outcome each, in row order. Errors on malformed input (no rows, a length that is not a
/// multiple, a non-finite entry, a gain row of the wrong size or not positive definite),
/// naming the row, and with [`EvsError::Cancelled`] if `opts.cancel` is set.
pub fn simulate_stack_batch(
    sc: &StackScenario,
    poses: &[f64],
    gains: StackGains<'_>,
    opts: &BatchOptions<'_>,
) -> Result<Vec<StackOutcome>> {
    simulate_stack_batch_on(sc, poses, gains, opts, StackEngine::Lanes)
}

/// [`simulate_stack_batch`] on the given engine.
pub fn simulate_stack_batch_on(
    sc: &StackScenario,
    poses: &[f64],
    gains: StackGains<'_>,
    opts: &BatchOptions<'_>,
    engine: StackEngine,
) -> Result<Vec<StackOutcome>> {
    let d = sc.stack.pose_dim();
    let n = validate_rows(poses, sc.stack.space())?;
    let controllers = row_controllers(&sc.controller, gains, n)?;
    let controller = |i: usize| controllers.as_ref().map_or(&sc.controller, |c| &c[i]);
    if engine == StackEngine::Lanes
        && super::simd::enabled()
        && let Some(plan) = super::simd::field::Plan::new(sc)
    {
        let isa = crate::batch::select_isa().0;
        return super::simd::kernel::batch(isa, &plan, sc, poses, &controller, opts);
    }
    let work = || {
        (0..n)
            .into_par_iter()
            .map(|i| {
                if opts.cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                    return Err(EvsError::Cancelled);
                }
                let c = controller(i);
                let lp = sc.closed_loop(c);
                let out = lp.run(&poses[d * i..d * (i + 1)], None, opts.cancel)?;
                if let Some(c) = opts.completed {
                    c.fetch_add(1, Ordering::Relaxed);
                }
                Ok(out)
            })
            .collect::<Result<Vec<_>>>()
    };
    opts.run(work)
}

pub(super) fn validate_rows(poses: &[f64], space: Space) -> Result<usize> {
    let d = space.pose_dim();
    if poses.is_empty() || !poses.len().is_multiple_of(d) {
        return Err(EvsError::Shape {
            name: "initial_poses",
            got: format!("{} values", poses.len()),
            expected: format!("N × {d} with N ≥ 1"),
        });
    }
    if let Some(i) = poses.iter().position(|v| !v.is_finite()) {
        let row = &poses[d * (i / d)..d * (i / d + 1)];
        return Err(EvsError::invalid(
            "initial_poses",
            format!("row {} {row:?}", i / d),
            "must be finite",
        ));
    }
    if let Some(i) = poses
        .chunks_exact(d)
        .position(|row| !Frame::from_vector(space, row).is_finite())
    {
        let row = &poses[d * i..d * (i + 1)];
        return Err(EvsError::invalid(
            "initial_poses",
            format!("row {i} {row:?}"),
            "its rotation vector overflows (the norm is not finite): the rotation is undefined",
        ));
    }
    Ok(poses.len() / d)
}

/// One validated controller per row, or `None` for the scenario's.
pub(super) fn row_controllers(
    base: &StackController,
    gains: StackGains<'_>,
    n: usize,
) -> Result<Option<Vec<StackController>>> {
    let k = base.features();
    let (values, width, what) = match gains {
        StackGains::Scenario => return Ok(None),
        StackGains::Scalar(g) => (g, 1, "N".to_string()),
        StackGains::Diagonal(g) => (g, k, format!("N × {k}")),
        StackGains::Full(g) => (g, k * k, format!("N × {k} × {k}")),
    };
    if base.adaptive_gain().is_some() {
        return Err(EvsError::invalid(
            "gains",
            what.clone() + " rows",
            "the scenario's gain is adaptive, and an adaptive gain is fixed per sweep: give no \
             gain rows (gains=None), or a constant scenario gain to sweep constant gains",
        ));
    }
    if values.len() != width * n {
        return Err(EvsError::Shape {
            name: "gains",
            got: format!("{} values", values.len()),
            expected: format!("{what} with N = {n} (one per initial pose)"),
        });
    }
    values
        .chunks_exact(width)
        .enumerate()
        .map(|(i, r)| {
            let gain = match gains {
                StackGains::Scalar(_) => DMatrix::from_diagonal_element(k, k, r[0]),
                StackGains::Diagonal(_) => {
                    DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(r))
                }
                _ => DMatrix::from_row_slice(k, k, r),
            };
            check_gain(&gain, k, Some(i))?;
            Ok(base.with_gain_unchecked(gain))
        })
        .collect::<Result<Vec<_>>>()
        .map(Some)
}

#[cfg(test)]
mod tests;
