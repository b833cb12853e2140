//! Fixed-width lanes of `f64` for the batch engine: plain arrays whose element-wise loops
//! LLVM turns into vector instructions (SSE2, AVX2 or AVX-512, chosen at run time in
//! [`crate::batch`]). Only IEEE-exact operations (+, −, ×, ÷, √, compare) are used, and no
//! fused multiply-add, so every instruction set computes the same bits.

/// Trajectories simulated together in one block. Eight fills two AVX2 registers per
/// quantity, which measured fastest here (benches/README.md).
pub const LANES: usize = 8;

pub type Lane = [f64; LANES];
