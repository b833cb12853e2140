//! General sensor stacks (issue 5): any robot of the paper's §3 — planar `SE(2)` or spatial
//! `SE(3)`, actuated through any constant `M` — servoing on any stack of point features,
//! several sensors on several landmarks, by `u = J⁽⁻¹⁾ ṡ*` with `ṡ* = −K (s − s*)` (eqs. 13, 15).
//!
//! The files follow the paper's commutative diagram `U --M--> TG --Tℓ--> TL --Th--> TS` (eq. 11):
//!
//! | file | map | paper |
//! |---|---|---|
//! | [`robot`] | the actuation map `M` (unicycle, omnidirectional, free flyer, custom) | §3.4, §4 |
//! | [`sensor`] | one sensor's feature map `h`, its Jacobian, through its mount | eqs. 1, 3, 10 |
//! | [`composition`] | the [`Stack`]: `s = h(ℓ(g))` and `J = J_h J_ℓ M` | eqs. 7–11 |
//! | [`inversion`] | the law `u = J⁽⁻¹⁾ ṡ*`: exact, pseudo-inverse, DLS | eqs. 13, 15 |
//! | [`law`] | where `J` is evaluated (current, desired, mean); the adaptive gain | eq. 15 |
//! | [`barrier`] | the barrier law: every camera's view, every landmark's range kept | |
//! | [`simulate`] | the closed loop integrated by RK4 in the first landmark's chart | §5 |
//! | [`measure`] | real sensors per stack sensor: pixels, noise, fov, sonar; calibration | §2 |
//! | [`real`] | the digital closed loop under real sensors, latency and limits | §2, §5 |
//! | [`batch`] | many closed loops of one scenario in parallel | |
//! | `small` | allocation-free LU, QR and SVD at the law's sizes (`m ≤ 6`) | |
//! | `simd` | the SIMD engine: packs of trajectories in vector lanes (`k ≤ 12`, `m ≤ 6`) | §5 |
//!
//! Conventions (the contract `docs/dev/stack-api.md`): body twists `ξ = (ω, v)`, ω first
//! (eq. 8); pose vectors `[x, y, θ]` (planar) and `[x, y, z, rx, ry, rz]` (spatial, rotation
//! vector); world ← body `p_w = R p_b + d`. With one landmark, a unicycle and
//! `[Bearing, Range]`, every map here reduces to the paper's §4 closed form: proven against
//! [`crate::jacobian::interaction_matrix`] and [`crate::simulation::simulate`] in the tests.

pub mod barrier;
pub mod batch;
pub mod composition;
pub mod feature_map;
pub mod inversion;
pub mod law;
pub mod measure;
pub mod real;
pub mod robot;
pub mod sensor;
pub(crate) mod simd;
pub mod simulate;
mod small;

pub use barrier::{BarrierMethod, StackBarrier};
pub use batch::{StackEngine, StackGains, simulate_stack_batch, simulate_stack_batch_on};
pub use composition::Stack;
pub use inversion::{ConditionMode, Inversion, StackController, check_gain_rows, condition_number};
pub use law::{AdaptiveGain, Interaction};
pub use measure::{CameraModel, Measurement, RangeSensor, SensorCalibration, SensorRealism};
pub use real::{
    LandmarkMotion, StackActuator, StackRealRun, StackRealism, simulate_stack_real,
    simulate_stack_real_batch, simulate_stack_real_cancellable,
};
pub use robot::Robot;
pub use sensor::{Mount, Sensor, SensorModel};
pub use simulate::{
    StackOutcome, StackScenario, StackTrajectory, recorded_samples, simulate_stack,
    simulate_stack_cancellable,
};

use crate::error::{EvsError, Result};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// The configuration space `G` of the robot (paper §3.1): `SE(2)` or `SE(3)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Space {
    /// `SE(2)`: points `[x, y]`, twists `(ω, v_x, v_y)`, poses `[x, y, θ]`.
    Planar,
    /// `SE(3)`: points `[x, y, z]`, twists `(ω_x, ω_y, ω_z, v_x, v_y, v_z)`, poses
    /// `[x, y, z, rx, ry, rz]` with `(rx, ry, rz)` the rotation vector (axis · angle).
    Spatial,
}

impl Space {
    /// Dimension of a landmark point: 2 or 3.
    pub const fn point_dim(self) -> usize {
        match self {
            Space::Planar => 2,
            Space::Spatial => 3,
        }
    }

    /// Dimension of a body twist `ξ ∈ 𝔤`: 3 or 6.
    pub const fn twist_dim(self) -> usize {
        match self {
            Space::Planar => 3,
            Space::Spatial => 6,
        }
    }

    /// Length of a pose vector: 3 or 6.
    pub const fn pose_dim(self) -> usize {
        self.twist_dim()
    }

    /// `"planar"` or `"spatial"`, as the Python layer spells it.
    pub const fn name(self) -> &'static str {
        match self {
            Space::Planar => "planar",
            Space::Spatial => "spatial",
        }
    }
}

/// A rigid frame `(R, d)`: the rotation and origin of one frame expressed in another. Planar
/// frames are embedded in 3-D as rotations about `z` with `d_z = 0`, so planar points are
/// `[x, y, 0]` and the 3-D arithmetic reduces to the planar one exactly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Frame {
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl Frame {
    pub(crate) fn identity() -> Frame {
        Frame {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// The frame of a pose vector of `space` (length checked by the caller).
    pub(crate) fn from_vector(space: Space, v: &[f64]) -> Frame {
        match space {
            Space::Planar => Frame {
                rotation: planar_rotation(v[2]),
                translation: Vector3::new(v[0], v[1], 0.0),
            },
            Space::Spatial => Frame {
                rotation: *Rotation3::from_scaled_axis(Vector3::new(v[3], v[4], v[5])).matrix(),
                translation: Vector3::new(v[0], v[1], v[2]),
            },
        }
    }

    /// Whether every entry of `R` and `d` is finite.
    pub(crate) fn is_finite(&self) -> bool {
        self.rotation
            .iter()
            .chain(self.translation.iter())
            .all(|x| x.is_finite())
    }

    /// A point of the outer frame in this frame: `Rᵀ (p − d)` (eq. 7 for the robot's pose).
    #[inline]
    pub(crate) fn inverse_transform(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation.tr_mul(&(p - self.translation))
    }
}

/// `R(θ)` about `z`, built entry by entry so that planar arithmetic stays exactly planar.
#[inline]
pub(crate) fn planar_rotation(theta: f64) -> Matrix3<f64> {
    let (sin, cos) = theta.sin_cos();
    Matrix3::new(cos, -sin, 0.0, sin, cos, 0.0, 0.0, 0.0, 1.0)
}

/// The pose vector `[x, y, z, rx, ry, rz]` of a spatial frame `(q, d)`, into `out`.
pub(crate) fn write_spatial_pose(q: &UnitQuaternion<f64>, d: &Vector3<f64>, out: &mut [f64]) {
    let r = q.scaled_axis();
    out.copy_from_slice(&[d.x, d.y, d.z, r.x, r.y, r.z]);
}

/// [`write_spatial_pose`] into a new vector.
#[cfg(test)]
pub(crate) fn spatial_pose_vector(q: &UnitQuaternion<f64>, d: &Vector3<f64>) -> Vec<f64> {
    let mut v = vec![0.0; 6];
    write_spatial_pose(q, d, &mut v);
    v
}

/// Checks a pose-like vector of `space`: its length and that every entry is finite.
pub(crate) fn check_pose(name: &'static str, space: Space, v: &[f64]) -> Result<()> {
    if v.len() != space.pose_dim() {
        return Err(EvsError::Shape {
            name,
            got: format!("{} values", v.len()),
            expected: format!("{} ({} pose vector)", space.pose_dim(), space.name()),
        });
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(EvsError::invalid(
            name,
            format!("{v:?} (entry {i})"),
            "must be finite",
        ));
    }
    Ok(())
}

/// [`check_pose`], then the frame of `v`, refused if it is not finite: a spatial rotation
/// vector whose norm overflows (entries beyond ~1.3e154) has a NaN rotation matrix.
pub(crate) fn checked_frame(name: &'static str, space: Space, v: &[f64]) -> Result<Frame> {
    check_pose(name, space, v)?;
    let frame = Frame::from_vector(space, v);
    if frame.is_finite() {
        Ok(frame)
    } else {
        Err(EvsError::invalid(
            name,
            format!("{v:?}"),
            "its rotation vector overflows (the norm is not finite): the rotation is undefined",
        ))
    }
}

/// Checks rows of pose vectors of `space` (`poses.len()` a multiple of the pose length, the
/// caller's to ensure): every entry finite and, for a spatial pose, a rotation vector whose
/// norm does not overflow (the rotation is undefined there) — what a stack batch refuses.
/// Errors naming the first bad row as `initial_poses[first_index + i]` and how many are bad
/// ([`EvsError::InvalidRows`]). A start outside the sensors' domain is not refused: the batch
/// gives it a status.
pub fn check_pose_rows(space: Space, poses: &[f64], first_index: usize) -> Result<()> {
    crate::error::check_rows(
        "initial_poses",
        poses,
        space.pose_dim(),
        first_index,
        |row| {
            if !row.iter().all(|x| x.is_finite()) {
                Err("must be finite".into())
            } else if !Frame::from_vector(space, row).is_finite() {
                Err(
                    "its rotation vector overflows (the norm is not finite): the rotation is \
                     undefined"
                        .into(),
                )
            } else {
                Ok(())
            }
        },
    )
}

#[cfg(test)]
mod fixtures;

#[cfg(test)]
mod row_tests {
    use super::*;

    #[test]
    fn pose_rows_are_named_by_their_global_index() {
        let mut poses = vec![0.0; 6 * 3000];
        poses[6 * 2500 + 3] = 1e155; // |r|² overflows
        poses[6 * 2700 + 1] = f64::NAN;
        let e = check_pose_rows(Space::Spatial, &poses, 0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "invalid initial_poses[2500] = [0.0, 0.0, 0.0, 1e155, 0.0, 0.0]: its rotation vector \
             overflows (the norm is not finite): the rotation is undefined (2 of 3000 rows are \
             refused)"
        );
        // The rows of a chunk are named by their index in the whole input.
        let e = check_pose_rows(Space::Spatial, &poses[6 * 2048..], 2048).unwrap_err();
        assert!(
            e.to_string().starts_with("invalid initial_poses[2500] = "),
            "{e}"
        );
        assert!(check_pose_rows(Space::Spatial, &poses[..6 * 2500], 0).is_ok());
        // Planar rows: only finiteness.
        assert!(check_pose_rows(Space::Planar, &[1e300, -1e300, 1e300], 0).is_ok());
    }

    #[test]
    fn gain_rows_follow_the_gain_criterion() {
        // k = 2: scalars, diagonals, matrices; diag(1e300, 1e-300) is positive definite.
        assert!(check_gain_rows(2, &[1e300, 1e-300, 1.0, 2.0], 2, 0).is_ok());
        let e = check_gain_rows(2, &[1.0, 1.0, 1.0, -1.0, 0.0, 1.0], 2, 7).unwrap_err();
        assert_eq!(
            e.to_string(),
            "invalid gains[8] = [1.0, -1.0]: must be positive definite (xᵀKx > 0 for all \
             x ≠ 0) (2 of 3 rows are refused)"
        );
        assert!(check_gain_rows(2, &[0.5, -0.0], 1, 0).is_err());
        let full = [1e300, 1.0, -1.0, 1e-300, 1.0, 1.0, 1.0, 1.0];
        let e = check_gain_rows(2, &full, 4, 0).unwrap_err().to_string();
        assert!(
            e.starts_with("invalid gains[1] = [1.0, 1.0, 1.0, 1.0]"),
            "{e}"
        );
        let e = check_gain_rows(3, &[1.0, f64::INFINITY, 1.0], 3, 0).unwrap_err();
        assert!(e.to_string().contains("must be finite"), "{e}");
    }
}
