//! # evs-core — extended visual servoing
//!
//! Sensor-based control where the "view" a robot servos to stacks several sensors: here a
//! camera's bearing `γ` and a sonar's range `δ` (Zhang & Cowan, *Extended Visual Servoing*,
//! UCB/CSD-03-1237, 2003). The modules follow the paper's commutative diagram
//! `U --M--> TG --Tℓ--> TL --Th--> TS`:
//!
//! | module | map | paper |
//! |---|---|---|
//! | [`feature`] | `h`, `h⁻¹`, `J_h` | eqs. 1–4, 11, 12 |
//! | [`landmark`] | `ℓ(g) = g⁻¹ p_w`, `J_ℓ` | eqs. 5–9 |
//! | [`actuation`] | unicycle `M` | §4 |
//! | [`jacobian`] | `J = J_h J_ℓ M`, `J⁻¹`, `J⁺` | eqs. 13, 14 |
//! | [`controller`] | `u = J⁻¹ K (s* − s)` | eqs. 15, 16 |
//! | [`integrator`] | classic RK4 | |
//! | [`simulation`] | the closed loop, outcome metrics | §5 |
//! | [`realism`], [`sensors`] | the real loop: sensors, calibration, timing, limits, moving targets | §2, issue 4 |
//! | [`baseline`] | the vision-only IBVS baseline `(γ, Z)` | issue 4 |
//!
//! Pure Rust: no Python anywhere in the dependency tree.

pub mod actuation;
pub mod baseline;
pub mod batch;
pub mod controller;
pub mod error;
pub mod feature;
pub mod integrator;
pub mod jacobian;
pub mod landmark;
pub mod realism;
pub mod sensors;
pub mod lanes;
pub mod simulation;

#[cfg(test)]
mod testing;

pub use controller::{Controller, Gain};
pub use error::{EvsError, Result};
pub use simulation::{Outcome, Scenario, Status, Trajectory, simulate, simulate_decimated};
