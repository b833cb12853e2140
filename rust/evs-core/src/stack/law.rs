//! The choices of the stack law besides its inversion ([`super::inversion`]): where the
//! interaction matrix is evaluated and how large the gain is, as ViSP's `vpServo` and
//! `vpAdaptiveGain` offer them.
//!
//! - [`Interaction`]: `u = Ĵ⁽⁻¹⁾ ṡ*` with `Ĵ = J(s)` (the paper's eq. 15, `vpServo::CURRENT`),
//!   `Ĵ = J* = J(g*)` at the goal pose (`DESIRED`, a constant matrix) or
//!   `Ĵ = ½ (J(s) + J*)` (`MEAN`). Only `Current` gives `ṡ̃ = −K s̃` exactly (square or wide
//!   full-rank `J`): with `Desired` the loop is `ṡ = J(s) J*⁻¹ ṡ*`, which is `−K s̃` only to
//!   first order at the goal (`J(s) J*⁻¹ = I + O(s̃)`), and the same holds for `Mean`.
//! - [`AdaptiveGain`]: the scalar gain `λ(‖e‖) = (λ₀ − λ∞) exp(−λ̇₀ ‖e‖ / (λ₀ − λ∞)) + λ∞`,
//!   `K = λ(‖s − s*‖₂) I`: large near the goal (`λ₀`), bounded far from it (`λ∞`), with slope
//!   `−λ̇₀` at `e = 0`. Under `Current` the error keeps its direction and its norm obeys the
//!   scalar ODE `d‖e‖/dt = −λ(‖e‖) ‖e‖`. ViSP takes `‖e‖∞`; here the Euclidean norm, the one
//!   the convergence tolerance uses.

use crate::error::{EvsError, Result};

/// Where the law evaluates the interaction matrix (ViSP's `vpServo::CURRENT / DESIRED /
/// MEAN`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Interaction {
    /// `J(s)`, at the current state (eq. 15).
    #[default]
    Current,
    /// `J* = J(g*)`, at the goal pose: constant.
    Desired,
    /// `½ (J(s) + J*)`.
    Mean,
}

impl Interaction {
    /// `"current"`, `"desired"` or `"mean"`, as the Python layer spells it.
    pub const fn name(self) -> &'static str {
        match self {
            Interaction::Current => "current",
            Interaction::Desired => "desired",
            Interaction::Mean => "mean",
        }
    }

    /// The interaction of a name ([`Interaction::name`]); errors naming `interaction`.
    pub fn from_name(name: &str) -> Result<Interaction> {
        match name {
            "current" => Ok(Interaction::Current),
            "desired" => Ok(Interaction::Desired),
            "mean" => Ok(Interaction::Mean),
            other => Err(EvsError::invalid(
                "interaction",
                other,
                "must be \"current\", \"desired\" or \"mean\"",
            )),
        }
    }
}

/// ViSP's `vpAdaptiveGain`: `λ(x) = a exp(−b x) + λ∞` with `a = λ₀ − λ∞`, `b = λ̇₀ / a`, so
/// `λ(0) = λ₀`, `λ(∞) = λ∞` and `λ'(0) = −λ̇₀`. With `λ₀ = λ∞` it is the constant `λ₀`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptiveGain {
    lambda_0: f64,
    lambda_inf: f64,
    slope_0: f64,
    /// `λ̇₀ / (λ₀ − λ∞)`; 0 for a constant gain.
    rate: f64,
}

impl AdaptiveGain {
    /// Validates `λ₀ ≥ λ∞ > 0` (finite) and `λ̇₀ > 0` (finite), naming the bad value as
    /// `gain.lambda_0`, `gain.lambda_inf` or `gain.slope_0`.
    pub fn new(lambda_0: f64, lambda_inf: f64, slope_0: f64) -> Result<AdaptiveGain> {
        if !(lambda_inf.is_finite() && lambda_inf > 0.0) {
            return Err(EvsError::invalid(
                "gain.lambda_inf",
                lambda_inf,
                "must be finite and > 0 (the gain far from the goal)",
            ));
        }
        if !(lambda_0.is_finite() && lambda_0 >= lambda_inf) {
            return Err(EvsError::invalid(
                "gain.lambda_0",
                lambda_0,
                format!(
                    "must be finite and >= lambda_inf = {lambda_inf:?} (the gain at the goal; \
                     equal: a constant gain)"
                ),
            ));
        }
        if !(slope_0.is_finite() && slope_0 > 0.0) {
            return Err(EvsError::invalid(
                "gain.slope_0",
                slope_0,
                "must be finite and > 0 (the gain's decrease per unit of ‖e‖ at the goal)",
            ));
        }
        let a = lambda_0 - lambda_inf;
        let rate = if a > 0.0 { slope_0 / a } else { 0.0 };
        if !rate.is_finite() {
            return Err(EvsError::invalid(
                "gain.slope_0",
                slope_0,
                format!("divided by lambda_0 − lambda_inf = {a:?} overflows"),
            ));
        }
        Ok(AdaptiveGain {
            lambda_0,
            lambda_inf,
            slope_0,
            rate,
        })
    }

    /// `λ₀`, the gain at `‖e‖ = 0`.
    pub fn lambda_0(&self) -> f64 {
        self.lambda_0
    }

    /// `λ∞`, the gain as `‖e‖ → ∞`.
    pub fn lambda_inf(&self) -> f64 {
        self.lambda_inf
    }

    /// `λ̇₀`: `λ'(0) = −λ̇₀`.
    pub fn slope_0(&self) -> f64 {
        self.slope_0
    }

    /// `λ(x)` for `x = ‖e‖ ≥ 0`.
    #[inline]
    pub fn value(&self, x: f64) -> f64 {
        (self.lambda_0 - self.lambda_inf) * (-self.rate * x).exp() + self.lambda_inf
    }
}

#[cfg(test)]
mod tests;
