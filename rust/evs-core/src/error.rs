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
    /// A field of one entry of a list is outside its domain: `name` is its path, such as
    /// `sensors[2].focal_length`.
    #[error("invalid {name} = {value}: {reason}")]
    InvalidField {
        name: String,
        value: String,
        reason: String,
    },
    /// Rows of a batch input are outside their domain: the first, `name[row]` (its index in
    /// the whole input), and how many of the `rows` are.
    #[error("invalid {name}[{row}] = {value}: {reason} ({bad} of {rows} rows are refused)")]
    InvalidRows {
        name: &'static str,
        row: usize,
        value: String,
        reason: String,
        bad: usize,
        rows: usize,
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

    /// [`EvsError::InvalidField`]: `name` is the field's path (`sensors[2].fov`).
    pub fn invalid_field(
        name: impl Into<String>,
        value: impl ShowValue,
        reason: impl Into<String>,
    ) -> Self {
        EvsError::InvalidField {
            name: name.into(),
            value: value.show(),
            reason: reason.into(),
        }
    }
}

/// Checks every row of `values` (rows of `width`, `first_index` the index of the first in the
/// whole input) with `check`, which gives the reason a row is refused; errors with
/// [`EvsError::InvalidRows`] naming the first bad row and counting them all.
pub fn check_rows(
    name: &'static str,
    values: &[f64],
    width: usize,
    first_index: usize,
    mut check: impl FnMut(&[f64]) -> core::result::Result<(), String>,
) -> Result<()> {
    let mut first = None;
    let mut bad = 0;
    let rows = values.chunks_exact(width.max(1));
    let n = rows.len();
    for (i, row) in rows.enumerate() {
        if let Err(reason) = check(row) {
            bad += 1;
            first.get_or_insert((i, row, reason));
        }
    }
    match first {
        None => Ok(()),
        Some((i, row, reason)) => Err(EvsError::InvalidRows {
            name,
            row: first_index + i,
            value: format!("{row:?}"),
            reason,
            bad,
            rows: n,
        }),
    }
}

/// [`check_rows`] for finiteness alone: every entry of every row finite.
pub fn check_finite_rows(
    name: &'static str,
    values: &[f64],
    width: usize,
    first_index: usize,
) -> Result<()> {
    check_rows(name, values, width, first_index, |row| {
        if row.iter().all(|x| x.is_finite()) {
            Ok(())
        } else {
            Err("must be finite".into())
        }
    })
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
