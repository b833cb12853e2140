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
//! | [`safe`] | the barrier law `ṡ* = −Dψ⁻¹ K (ψ(s) − ψ(s*))` on the safe set `Ω` | §4, issue 5 |
//! | [`integrator`] | classic RK4 | |
#![cfg_attr(
    feature = "std",
    doc = "| [`simulation`] | the closed loop, outcome metrics | §5 |"
)]
#![cfg_attr(
    feature = "std",
    doc = "| [`outcome`] | the outcome schema: every loop's fields, shapes, units | issue 11 |"
)]
#![cfg_attr(
    feature = "std",
    doc = "| [`batch`] | the vectorized, parallel batch engine | |"
)]
#![cfg_attr(
    feature = "std",
    doc = concat!(
        "| [`realism`], [`sensors`] | the real loop: sensors, calibration, timing, limits, ",
        "moving targets | §2, issue 4 |"
    )
)]
#![cfg_attr(
    feature = "std",
    doc = "| [`baseline`] | the vision-only IBVS baseline `(γ, Z)` | issue 4 |"
)]
#![cfg_attr(
    feature = "std",
    doc = concat!(
        "| [`stack`] | general stacks: SE(2)/SE(3) robots, many landmarks and sensors, ",
        "`J = J_h J_ℓ M`, exact / pinv / DLS law, RK4 loop, batch | §3, eqs. 7–13, issue 5 |"
    )
)]
//!
//! Pure Rust: no Python anywhere in the dependency tree.
//!
//! ## Embedding
//!
//! The maps and the control law build without the standard library, for a robot's
//! microcontroller or any other `no_std` target:
//!
//! | feature | default | enables |
//! |---|---|---|
//! | `std` | yes | the whole crate (below); implies `alloc` |
//! | `libm` | no | float math from the pure-Rust `libm`, for builds without `std` |
//! | `alloc` | no | the `DMatrix` pseudo-inverse `J⁺` (eq. 13) without `std` |
//!
//! `std` adds the simulation, the batch engine (rayon), the realistic loop and its sensors
//! (rand), the IBVS baseline and the general stacks. `libm` brings `sqrt`, `sin_cos`, … through
//! nalgebra's `ComplexField`.
//!
//! ```toml
//! evs-core = { path = "rust/evs-core", default-features = false, features = ["libm"] }
//! ```
//!
//! builds [`feature`], [`landmark`], [`actuation`], [`jacobian`] (the closed forms),
//! [`controller`], [`safe`], [`integrator`] and [`error`]. The crate is then
//! `no_std + alloc`, the usual setting for embedded Rust: an [`EvsError`] carries its message
//! as a `String`, so the target needs a global allocator, but only to report an error.
//!
//! **The control step never allocates.** [`Controller::step`] (on success),
//! [`Controller::step_unchecked`], the closed forms of `J` and `J⁻¹` and one
//! [`integrator::rk4_step`] of the closed loop work on stack-allocated 2×2 and 2-, 3- and
//! 4-vectors only. `tests/no_heap.rs` proves it with a counting global allocator, in both
//! feature sets. `examples/control_loop.rs` shows the law inside a 20 Hz control loop:
//! read the sensors, turn the readings into `s = [γ, δ]`, call [`Controller::step`], send `u`
//! to the wheels (the example itself uses the std-only sensor models).
//!
//! With `std` on, the float functions are `f64`'s own and `libm` changes nothing. Test
//! builds always link std, whose float methods then win, so this crate's own tests cannot
//! exercise libm; the workspace's `evs-libm-check` crate reruns the derivations on the
//! no_std build, where they do.

#![cfg_attr(not(feature = "std"), no_std)]
// `!(x > 0.0)` is written on purpose throughout: unlike `x <= 0.0` it also refuses NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

// The error type carries `String` messages, so even the no_std build needs `alloc`.
extern crate alloc;

#[cfg(not(any(feature = "std", feature = "libm")))]
compile_error!(
    "evs-core needs its `std` feature (the default) or, without std, its `libm` feature \
     for float math"
);

pub mod actuation;
#[cfg(feature = "std")]
pub mod baseline;
#[cfg(feature = "std")]
pub mod batch;
pub mod controller;
pub mod error;
pub mod feature;
pub mod integrator;
pub mod jacobian;
pub mod landmark;
#[cfg(feature = "std")]
pub mod lanes;
#[cfg(feature = "std")]
pub mod outcome;
#[cfg(feature = "std")]
mod real_lanes;
#[cfg(feature = "std")]
pub mod realism;
pub mod safe;
#[cfg(feature = "std")]
pub mod sensors;
#[cfg(feature = "std")]
pub mod simulation;
#[cfg(feature = "std")]
pub mod stack;

#[cfg(test)]
mod testing;

pub use controller::{Controller, Gain, Law};
pub use error::{EvsError, Result};
#[cfg(feature = "std")]
pub use simulation::{
    Outcome, Scenario, Status, Trajectory, simulate, simulate_decimated,
    simulate_decimated_cancellable,
};
