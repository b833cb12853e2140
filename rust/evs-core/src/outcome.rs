//! The outcome schema: the one vocabulary of what a closed loop reports.
//!
//! Every loop (the 2×2 ideal and real loops, the general stacks' loop and their batch engines)
//! fills records with these field names ([`crate::Outcome`], [`crate::stack::StackOutcome`]),
//! and the bindings derive every column, table, Parquet file and checkpoint from
//! [`OUTCOME_FIELDS`]: adding a metric means a row here, the field in the records and the
//! loops that compute it, and the binding's column for it.

/// How many values a field holds per trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Shape {
    /// One value.
    Scalar,
    /// One per pose coordinate: 3 (`x, y, θ`) planar, 6 spatial.
    PerPoseCoordinate,
    /// One per feature of `s`: 2 (`γ, δ`) for the 2×2 loop, `k` for a stack.
    PerFeature,
    /// One per input of `u`: 2 (`u₁, u₂`) for the 2×2 loop, `m` for a stack.
    PerInput,
    /// A gain row as the sweep gave it: a scalar, one per feature or a `k × k` matrix.
    Gain,
}

impl Shape {
    pub fn name(self) -> &'static str {
        match self {
            Shape::Scalar => "scalar",
            Shape::PerPoseCoordinate => "pose",
            Shape::PerFeature => "feature",
            Shape::PerInput => "input",
            Shape::Gain => "gain",
        }
    }
}

/// The element type of a field's column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Dtype {
    F64,
    I64,
    U8,
    Bool,
}

impl Dtype {
    /// numpy's name for it.
    pub fn name(self) -> &'static str {
        match self {
            Dtype::F64 => "float64",
            Dtype::I64 => "int64",
            Dtype::U8 => "uint8",
            Dtype::Bool => "bool",
        }
    }
}

/// Which loops report a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Loops {
    /// Every loop.
    All,
    /// Only the 2×2 loop (the stack `[Bearing, Range]` on a unicycle), ideal or real.
    BearingRange,
    /// Only the general stacks' loop.
    Stack,
}

impl Loops {
    /// The loop names (`"bearing_range"`, `"stack"`) that report the field.
    pub fn names(self) -> &'static [&'static str] {
        match self {
            Loops::All => &["bearing_range", "stack"],
            Loops::BearingRange => &["bearing_range"],
            Loops::Stack => &["stack"],
        }
    }
}

/// What a sweep's row of a field is: given (an input) or computed by the loop (an outcome).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    Input,
    Outcome,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Input => "input",
            Role::Outcome => "outcome",
        }
    }
}

/// One column of a sweep's table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    pub name: &'static str,
    pub role: Role,
    pub shape: Shape,
    pub dtype: Dtype,
    /// SI units; `"feature"` / `"input"` / `"pose"`: those of the feature, input or pose
    /// coordinate (m, rad, m/s, ...); empty: dimensionless.
    pub unit: &'static str,
    pub loops: Loops,
    /// One line.
    pub description: &'static str,
}

const fn field(
    name: &'static str,
    role: Role,
    shape: Shape,
    dtype: Dtype,
    unit: &'static str,
    loops: Loops,
    description: &'static str,
) -> Field {
    Field {
        name,
        role,
        shape,
        dtype,
        unit,
        loops,
        description,
    }
}

use Dtype::{Bool, F64, I64, U8};
use Loops::{All, BearingRange, Stack};
use Role::{Input, Outcome};
use Shape::{Gain, PerFeature, PerInput, PerPoseCoordinate, Scalar};

/// Every column of a sweep, inputs first, in table order.
pub const OUTCOME_FIELDS: &[Field] = &[
    field(
        "index",
        Input,
        Scalar,
        I64,
        "",
        All,
        "the trajectory's index in the sweep (with the seed, its noise stream)",
    ),
    field(
        "initial_pose",
        Input,
        PerPoseCoordinate,
        F64,
        "pose",
        All,
        "the start pose (x, y, θ planar; x, y, z and a rotation vector spatial)",
    ),
    field(
        "gain",
        Input,
        Gain,
        F64,
        "1/s",
        All,
        "the gain K of the row: scalar (K = k I), diagonal or full",
    ),
    field(
        "final_pose",
        Outcome,
        PerPoseCoordinate,
        F64,
        "pose",
        All,
        "the pose at the last valid sample (the start if there was none)",
    ),
    field(
        "final_features",
        Outcome,
        PerFeature,
        F64,
        "feature",
        All,
        "the features s at the last valid sample (NaN if there was none)",
    ),
    field(
        "final_error",
        Outcome,
        PerFeature,
        F64,
        "feature",
        All,
        "s − s* at the last valid sample (NaN if there was none)",
    ),
    field(
        "status_code",
        Outcome,
        Scalar,
        U8,
        "",
        All,
        "why the run ended: an index into STATUS_NAMES (the tables store the name, status)",
    ),
    field(
        "converged",
        Outcome,
        Scalar,
        Bool,
        "",
        All,
        "status is converged: ‖s − s*‖₂ < tolerance from convergence_time to the end",
    ),
    field(
        "convergence_time",
        Outcome,
        Scalar,
        F64,
        "s",
        All,
        "start of the last stretch within tolerance up to the end (NaN if none)",
    ),
    field(
        "path_length",
        Outcome,
        Scalar,
        F64,
        "m",
        All,
        "length of the world path of the body origin",
    ),
    field(
        "min_range",
        Outcome,
        Scalar,
        F64,
        "m",
        All,
        "least distance from the body origin to a landmark over the samples",
    ),
    field(
        "max_abs_bearing",
        Outcome,
        Scalar,
        F64,
        "rad",
        BearingRange,
        "largest absolute bearing γ over the samples",
    ),
    field(
        "max_condition",
        Outcome,
        Scalar,
        F64,
        "",
        Stack,
        "largest condition number cond(J) over the samples",
    ),
    field(
        "peak_input",
        Outcome,
        PerInput,
        F64,
        "input",
        All,
        "largest absolute value of each input u_i over the samples",
    ),
    field(
        "samples",
        Outcome,
        Scalar,
        I64,
        "",
        All,
        "valid samples simulated (steps taken + 1; 0: the start itself was invalid)",
    ),
    field(
        "end_time",
        Outcome,
        Scalar,
        F64,
        "s",
        All,
        "time of the last valid sample, (samples − 1) dt (0 if samples = 0)",
    ),
];

/// The field called `name`, if any.
pub fn outcome_field(name: &str) -> Option<&'static Field> {
    OUTCOME_FIELDS.iter().find(|f| f.name == name)
}

/// The time of the last valid sample of a run of `samples` samples at step `dt`.
pub fn end_time(samples: usize, dt: f64) -> f64 {
    samples.saturating_sub(1) as f64 * dt
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simulation::{Outcome as BearingRangeOutcome, Status};
    use crate::stack::StackOutcome;

    #[test]
    fn names_are_unique_and_lowercase() {
        for (i, f) in OUTCOME_FIELDS.iter().enumerate() {
            assert!(
                f.name.chars().all(|c| c.is_ascii_lowercase() || c == '_'),
                "{}",
                f.name
            );
            assert!(
                OUTCOME_FIELDS[..i].iter().all(|g| g.name != f.name),
                "{} twice",
                f.name
            );
            assert!(!f.description.is_empty() && !f.description.contains('\n'));
        }
    }

    /// Every outcome field of the schema that a loop reports is a field of its record (by the
    /// record's Debug output, which names every field), and the record has no other metric.
    #[test]
    fn records_carry_exactly_their_loops_fields() {
        let br = format!(
            "{:?}",
            BearingRangeOutcome {
                status: Status::Converged,
                final_pose: Default::default(),
                final_features: Default::default(),
                final_error: Default::default(),
                convergence_time: 0.0,
                path_length: 0.0,
                min_range: 0.0,
                max_abs_bearing: 0.0,
                peak_input: Default::default(),
                samples: 0,
            }
        );
        let st = format!(
            "{:?}",
            StackOutcome {
                status: Status::Converged,
                converged: true,
                convergence_time: 0.0,
                final_pose: vec![],
                final_features: vec![],
                final_error: vec![],
                path_length: 0.0,
                min_range: 0.0,
                max_condition: 0.0,
                peak_input: vec![],
                samples: 0,
            }
        );
        // Columns derived by the bindings rather than stored: the status code is `status`, the
        // end time follows from `samples`, a 2×2 record's `converged` from its status.
        let derived = |name: &str| matches!(name, "status_code" | "end_time" | "converged");
        for (debug, loop_name, own) in [
            (&br, "bearing_range", &["status"][..]),
            (&st, "stack", &["status", "converged"][..]),
        ] {
            let fields: Vec<&str> = debug
                .split(['{', ','])
                .skip(1)
                .filter_map(|p| p.split(':').next())
                .map(str::trim)
                .filter(|n| !n.is_empty() && n.chars().all(|c| c.is_ascii_lowercase() || c == '_'))
                .collect();
            for f in OUTCOME_FIELDS {
                let reported = f.loops.names().contains(&loop_name);
                if f.role == Role::Outcome && reported && !derived(f.name) {
                    assert!(fields.contains(&f.name), "{loop_name} lacks {}", f.name);
                }
            }
            for name in fields {
                let in_schema =
                    outcome_field(name).is_some_and(|f| f.loops.names().contains(&loop_name));
                assert!(
                    in_schema || own.contains(&name),
                    "{loop_name}: {name} not in the schema"
                );
            }
        }
    }

    #[test]
    fn end_time_counts_steps() {
        assert_eq!(end_time(0, 0.01), 0.0);
        assert_eq!(end_time(1, 0.01), 0.0);
        assert_eq!(end_time(601, 0.5), 300.0);
    }
}
