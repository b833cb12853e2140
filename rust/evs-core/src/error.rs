//! The one error type of the core. Every variant names the offending quantity so the
//! Python layer can raise an exception that says exactly what was wrong.

#[cfg(not(feature = "std"))]
use alloc::{
    format,
    string::{String, ToString},
};
use thiserror::Error;

/// Errors raised by the core. The bindings map each variant to one class of the
/// `evs.EvsError` hierarchy.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EvsError {
    /// A scalar or vector parameter is outside its domain (non-finite, non-positive, ...).
    #[error("invalid {name} = {value}: {reason}")]
    InvalidParameter {
        name: &'static str,
        value: String,
        reason: String,
    },
    /// An input array has the wrong shape or length.
    #[error("{name}: got {got}, expected {expected}")]
    Shape {
        name: &'static str,
        got: String,
        expected: String,
    },
    /// The feature map is undefined at this point (target behind the camera, at the robot).
    #[error("{0}")]
    OutOfDomain(String),
    /// A batch was cancelled from outside (Ctrl-C in Python).
    #[error("cancelled")]
    Cancelled,
}

pub type Result<T> = core::result::Result<T, EvsError>;

impl EvsError {
    pub fn invalid(name: &'static str, value: impl ShowValue, reason: impl Into<String>) -> Self {
        EvsError::InvalidParameter {
            name,
            value: value.show(),
            reason: reason.into(),
        }
    }
}

/// How a bad value is written in an error message: floats in their shortest round-trip form
/// (`-1e-300`, not three hundred digits), everything else as displayed.
pub trait ShowValue {
    fn show(&self) -> String;
}

impl ShowValue for f64 {
    fn show(&self) -> String {
        format!("{self:?}")
    }
}

macro_rules! show_by_display {
    ($($t:ty),*) => { $(impl ShowValue for $t { fn show(&self) -> String { self.to_string() } })* };
}
show_by_display!(usize, u64, i64, i32, &str, String);

/// `Ok(x)` if `x` is finite, else an `InvalidParameter` naming it.
pub fn finite(name: &'static str, x: f64) -> Result<f64> {
    if x.is_finite() {
        Ok(x)
    } else {
        Err(EvsError::invalid(name, x, "must be finite"))
    }
}

/// `Ok(x)` if `x` is finite and strictly positive.
pub fn positive(name: &'static str, x: f64) -> Result<f64> {
    if x.is_finite() && x > 0.0 {
        Ok(x)
    } else {
        Err(EvsError::invalid(name, x, "must be finite and > 0"))
    }
}

/// `Ok(x)` if `x` is finite and `>= 0`.
pub fn nonnegative(name: &'static str, x: f64) -> Result<f64> {
    if x.is_finite() && x >= 0.0 {
        Ok(x)
    } else {
        Err(EvsError::invalid(name, x, "must be finite and >= 0"))
    }
}
