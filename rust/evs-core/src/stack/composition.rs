//! The stack: a robot, its landmarks and its sensors, composed into the feature vector
//! `s = h(ℓ(g))` and the interaction matrix `J = J_h J_ℓ M` of the paper's eq. 11.
//!
//! - `ℓ(g) = g⁻¹ p_w` for every landmark (eq. 7), each a point `p_b` in the body frame.
//! - `J_ℓ` stacks the per-landmark `[p̂_b | −I]` (eqs. 8, 9, corrected as in
//!   [`crate::landmark`]): `(point_dim · L) × twist_dim`.
//! - `J_h` is block-sparse, `k × (point_dim · L)`: sensor `i`'s rows `J_s(p_s) R_mᵀ` sit on the
//!   columns of its landmark ([`super::sensor`]).
//! - `M` is the robot's actuation ([`super::robot`]); `J` is `k × m`.
//!
//! Features are stacked in sensor order; `J`'s row block of sensor `i` starts at
//! [`Stack::feature_offset`]`(i)`.

use super::sensor::{Blind, Sensor};
use super::small::MAX_INPUTS;
use super::{Frame, Robot, Space, checked_frame};
use crate::error::{EvsError, Result};
use crate::landmark::{landmark_jacobian, landmark_jacobian_se3};
use crate::simulation::Status;
use nalgebra::{DMatrix, DVector, Point2, Point3, Vector3};

/// A robot observing world-fixed landmarks through a stack of sensors.
#[derive(Debug, Clone, PartialEq)]
pub struct Stack {
    robot: Robot,
    /// World positions `w_i` (planar: `z = 0`).
    landmarks: Vec<Vector3<f64>>,
    /// `w_i − w_0`, for the landmark chart of the closed loop.
    offsets: Vec<Vector3<f64>>,
    sensors: Vec<Sensor>,
    /// First feature row of each sensor.
    rows: Vec<usize>,
    features: usize,
    /// Whether `M = I`, so that `J_ℓ M = J_ℓ`.
    identity_actuation: bool,
}

/// Why the law is undefined at a state: which landmark, which sensor, what went wrong.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Violation {
    /// A landmark's body-frame position is not finite.
    NonFinite { landmark: usize },
    /// A sensor cannot see its landmark.
    Blind {
        sensor: usize,
        landmark: usize,
        why: Blind,
    },
    /// A landmark within the collision range of the body origin.
    Collision {
        landmark: usize,
        range: f64,
        limit: f64,
    },
    /// The features, `J` or `u` overflowed.
    Overflow(&'static str),
}

impl Violation {
    /// The closed loop's status when a run meets this violation (as the 2×2 path).
    pub(crate) fn status(&self) -> Status {
        match self {
            Violation::Blind {
                why: Blind::Behind(_) | Blind::OutsideFov(_),
                ..
            } => Status::TargetLost,
            Violation::Collision { .. } => Status::Collision,
            Violation::NonFinite { .. }
            | Violation::Blind {
                why: Blind::AtSensor | Blind::NotFinite,
                ..
            }
            | Violation::Overflow(_) => Status::NumericalFailure,
        }
    }

    pub(crate) fn describe(&self, stack: &Stack) -> String {
        match *self {
            Violation::NonFinite { landmark } => {
                format!("landmark {landmark}'s body-frame position is not finite")
            }
            Violation::Blind {
                sensor,
                landmark,
                why,
            } => {
                let name = stack.sensors[sensor].model.name();
                match why {
                    Blind::Behind(depth) => {
                        format!(
                            "landmark {landmark} is behind sensor {sensor} ({name}): \
                             depth {depth:?} <= 0"
                        )
                    }
                    Blind::OutsideFov(angle) => format!(
                        "landmark {landmark} is outside sensor {sensor}'s ({name}) field of \
                         view: {angle:?} rad off axis > fov/2 = {:?}",
                        0.5 * stack.sensors[sensor].fov.unwrap_or(f64::NAN)
                    ),
                    Blind::AtSensor => format!(
                        "landmark {landmark} is at sensor {sensor} ({name}): the range \
                         Jacobian is undefined"
                    ),
                    Blind::NotFinite => format!(
                        "landmark {landmark}'s position in sensor {sensor}'s ({name}) frame \
                         is not finite"
                    ),
                }
            }
            Violation::Collision {
                landmark,
                range,
                limit,
            } => {
                format!(
                    "landmark {landmark} is at the robot: range {range:?} <= min_range {limit:?}"
                )
            }
            Violation::Overflow(what) => format!("the {what} overflows (not finite)"),
        }
    }

    pub(crate) fn into_error(self, stack: &Stack, at: &str) -> EvsError {
        EvsError::OutOfDomain(format!("{} {at}", self.describe(stack)))
    }
}

impl Stack {
    /// Validates and builds a stack. `landmarks` are world points `[x, y, z]` (planar: `z` is
    /// ignored); every sensor must name an existing landmark, be defined on the robot's space
    /// (bearing planar, image point spatial), have a positive focal length, a fov in `(0, π)`
    /// and a mount of the robot's space.
    pub fn new(robot: Robot, landmarks: Vec<[f64; 3]>, sensors: Vec<Sensor>) -> Result<Stack> {
        let space = robot.space();
        if landmarks.is_empty() {
            return Err(EvsError::Shape {
                name: "landmarks",
                got: "0 rows".into(),
                expected: "at least one landmark".into(),
            });
        }
        let landmarks: Vec<Vector3<f64>> = landmarks
            .iter()
            .enumerate()
            .map(|(i, w)| {
                let w = if space == Space::Planar {
                    Vector3::new(w[0], w[1], 0.0)
                } else {
                    Vector3::from(*w)
                };
                if w.iter().all(|x| x.is_finite()) {
                    Ok(w)
                } else {
                    Err(EvsError::invalid(
                        "landmarks",
                        format!("row {i} {:?}", &w.as_slice()[..space.point_dim()]),
                        "must be finite",
                    ))
                }
            })
            .collect::<Result<_>>()?;
        if sensors.is_empty() {
            return Err(EvsError::Shape {
                name: "sensors",
                got: "0 sensors".into(),
                expected: "at least one sensor".into(),
            });
        }
        for (i, s) in sensors.iter().enumerate() {
            s.validate(i, space, landmarks.len())?;
        }
        let mut rows = Vec::with_capacity(sensors.len());
        let mut features = 0;
        for s in &sensors {
            rows.push(features);
            features += s.features();
        }
        let offsets = landmarks.iter().map(|w| w - landmarks[0]).collect();
        let identity_actuation = robot.actuation().is_square()
            && *robot.actuation() == DMatrix::identity(robot.inputs(), robot.inputs());
        Ok(Stack {
            robot,
            landmarks,
            offsets,
            sensors,
            rows,
            features,
            identity_actuation,
        })
    }

    /// `k`, the number of features.
    pub fn features(&self) -> usize {
        self.features
    }

    /// `m`, the number of inputs.
    pub fn inputs(&self) -> usize {
        self.robot.inputs()
    }

    pub fn space(&self) -> Space {
        self.robot.space()
    }

    pub fn pose_dim(&self) -> usize {
        self.space().pose_dim()
    }

    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    pub fn sensors(&self) -> &[Sensor] {
        &self.sensors
    }

    /// World positions of the landmarks (planar: `z = 0`).
    pub fn landmarks(&self) -> &[Vector3<f64>] {
        &self.landmarks
    }

    /// Index in `s` of sensor `i`'s first feature.
    ///
    /// # Panics
    /// If `sensor` is not an index into [`Stack::sensors`].
    pub fn feature_offset(&self, sensor: usize) -> usize {
        self.rows[sensor]
    }

    pub(crate) fn offsets(&self) -> &[Vector3<f64>] {
        &self.offsets
    }

    /// `s = h(ℓ(g))` at the pose vector `pose`. Errors if the pose is malformed or some
    /// sensor cannot see its landmark there (`OutOfDomain`, naming both).
    pub fn measure(&self, pose: &[f64]) -> Result<DVector<f64>> {
        let points = self.points_at(pose)?;
        let s = self.evaluate(&points, false).0;
        if s.iter().all(|x| x.is_finite()) {
            Ok(s)
        } else {
            Err(Violation::Overflow("feature vector").into_error(self, &pose_at(pose)))
        }
    }

    /// `(J_h, J_ℓ, M)` at `pose`: `k × (point_dim·L)`, `(point_dim·L) × twist_dim`,
    /// `twist_dim × m`. Their product is [`Stack::interaction_matrix`].
    pub fn jacobians(&self, pose: &[f64]) -> Result<(DMatrix<f64>, DMatrix<f64>, DMatrix<f64>)> {
        let points = self.points_at(pose)?;
        let (pd, td) = (self.space().point_dim(), self.space().twist_dim());
        let mut jh = DMatrix::zeros(self.features, pd * self.landmarks.len());
        let mut jl = DMatrix::zeros(pd * self.landmarks.len(), td);
        for (l, p) in points.iter().enumerate() {
            jl.view_mut((pd * l, 0), (pd, td))
                .copy_from(&self.landmark_jacobian(p));
        }
        for (i, s) in self.sensors.iter().enumerate() {
            let block = s.body_jacobian(&s.in_sensor_frame(&points[s.landmark]));
            jh.view_mut((self.rows[i], pd * s.landmark), (s.features(), pd))
                .copy_from(&block.view((0, 0), (s.features(), pd)));
        }
        self.check_finite(&jh, pose)?;
        Ok((jh, jl, self.robot.actuation().clone()))
    }

    /// `J = J_h J_ℓ M` at `pose` (eq. 11), `k × m`: `ṡ = J u`.
    pub fn interaction_matrix(&self, pose: &[f64]) -> Result<DMatrix<f64>> {
        let points = self.points_at(pose)?;
        let j = self.evaluate(&points, true).1;
        self.check_finite(&j, pose)?;
        Ok(j)
    }

    fn check_finite(&self, j: &DMatrix<f64>, pose: &[f64]) -> Result<()> {
        if j.iter().all(|x| x.is_finite()) {
            Ok(())
        } else {
            Err(Violation::Overflow("interaction matrix").into_error(self, &pose_at(pose)))
        }
    }

    /// The landmarks in the body frame at a validated pose, in the sensors' domain.
    fn points_at(&self, pose: &[f64]) -> Result<Vec<Vector3<f64>>> {
        let g = checked_frame("pose", self.space(), pose)?;
        let points: Vec<_> = self
            .landmarks
            .iter()
            .map(|w| g.inverse_transform(w))
            .collect();
        self.check(&points, None)
            .map_err(|v| v.into_error(self, &pose_at(pose)))?;
        Ok(points)
    }

    /// `ℓ(g)` for every landmark, given the body frame's pose `(R, d)`: `p_i = Rᵀ (w_i − d)`.
    pub(crate) fn body_points(&self, g: &Frame) -> Vec<Vector3<f64>> {
        self.landmarks
            .iter()
            .map(|w| g.inverse_transform(w))
            .collect()
    }

    /// `J_ℓ(p)` of one landmark: `point_dim × twist_dim`.
    fn landmark_jacobian(&self, p: &Vector3<f64>) -> DMatrix<f64> {
        match self.space() {
            Space::Planar => DMatrix::from_column_slice(
                2,
                3,
                landmark_jacobian(&Point2::new(p.x, p.y)).as_slice(),
            ),
            Space::Spatial => DMatrix::from_column_slice(
                3,
                6,
                landmark_jacobian_se3(&Point3::from(*p)).as_slice(),
            ),
        }
    }

    /// Checks the landmarks in the body frame against the domain of the law, in the 2×2
    /// path's order: finite state, then every camera's view (`TargetLost`), then the
    /// collision range `range_floor` if given (`Collision`), then range sensors at their
    /// landmark. Returns the least landmark distance `min ‖p_b‖`.
    pub(crate) fn check(
        &self,
        points: &[Vector3<f64>],
        range_floor: Option<f64>,
    ) -> std::result::Result<f64, Violation> {
        if let Some(landmark) = points.iter().position(|p| !p.iter().all(|x| x.is_finite())) {
            return Err(Violation::NonFinite { landmark });
        }
        let blind = |i: usize, s: &Sensor| {
            s.blind(&s.in_sensor_frame(&points[s.landmark]))
                .map(|why| Violation::Blind {
                    sensor: i,
                    landmark: s.landmark,
                    why,
                })
        };
        for (i, s) in self
            .sensors
            .iter()
            .enumerate()
            .filter(|(_, s)| s.model.is_camera())
        {
            if let Some(v) = blind(i, s) {
                return Err(v);
            }
        }
        let mut nearest = f64::INFINITY;
        for (landmark, p) in points.iter().enumerate() {
            let range = p.norm();
            if let Some(limit) = range_floor
                && range <= limit
            {
                return Err(Violation::Collision {
                    landmark,
                    range,
                    limit,
                });
            }
            nearest = nearest.min(range);
        }
        for (i, s) in self
            .sensors
            .iter()
            .enumerate()
            .filter(|(_, s)| !s.model.is_camera())
        {
            if let Some(v) = blind(i, s) {
                return Err(v);
            }
        }
        Ok(nearest)
    }

    /// `s` and, if `with_j`, `J = J_h J_ℓ M` (else an empty matrix) from the landmarks in the
    /// body frame, assumed checked ([`Stack::evaluate_into`] into new buffers).
    pub(crate) fn evaluate(
        &self,
        points: &[Vector3<f64>],
        with_j: bool,
    ) -> (DVector<f64>, DMatrix<f64>) {
        let mut s = DVector::zeros(self.features);
        if !with_j {
            self.evaluate_into(points, &mut s, None);
            return (s, DMatrix::zeros(0, 0));
        }
        let mut j = DMatrix::zeros(self.features, self.inputs());
        self.evaluate_into(
            points,
            &mut s,
            Some((&mut j, &mut JacobianScratch::new(self))),
        );
        (s, j)
    }

    /// `s` and, if given, `J = J_h J_ℓ M` (`k × m`) into the caller's buffers, from the
    /// landmarks in the body frame, assumed checked. One pass over the sensors: each sensor's
    /// rows are `J_s(p_s) R_mᵀ (J_ℓ(p) M)`, with `J_ℓ M` (`point_dim × m`) computed once per
    /// landmark; `J_h` and `J_ℓ` are never formed.
    pub(crate) fn evaluate_into(
        &self,
        points: &[Vector3<f64>],
        s: &mut DVector<f64>,
        with_j: Option<(&mut DMatrix<f64>, &mut JacobianScratch)>,
    ) {
        match self.space() {
            Space::Planar => self.evaluate_with::<2>(points, s, with_j),
            Space::Spatial => self.evaluate_with::<3>(points, s, with_j),
        }
    }

    /// [`Stack::evaluate_into`] for points of dimension `PD`.
    fn evaluate_with<const PD: usize>(
        &self,
        points: &[Vector3<f64>],
        s: &mut DVector<f64>,
        mut with_j: Option<(&mut DMatrix<f64>, &mut JacobianScratch)>,
    ) {
        let inputs = self.inputs();
        if let Some((_, scratch)) = with_j.as_mut() {
            scratch.jlm.iter_mut().for_each(|(ready, _)| *ready = false);
        }
        for (i, sensor) in self.sensors.iter().enumerate() {
            let p = sensor.in_sensor_frame(&points[sensor.landmark]);
            let (row, n) = (self.rows[i], sensor.features());
            let Some((j, scratch)) = with_j.as_mut() else {
                s.rows_mut(row, n)
                    .copy_from_slice(&sensor.feature_values(&p)[..n]);
                continue;
            };
            let (v, jh) = sensor.values_and_body_jacobian(&p);
            for (r, value) in v.iter().enumerate().take(n) {
                s[row + r] = *value;
            }
            {
                let l = sensor.landmark;
                let (ready, jlm) = &mut scratch.jlm[l];
                if !*ready {
                    self.landmark_actuation(&points[l], jlm);
                    *ready = true;
                }
                for r in 0..n {
                    for c in 0..inputs {
                        let column: &[f64; PD] =
                            jlm[PD * c..PD * (c + 1)].try_into().expect("PD entries");
                        j[(row + r, c)] = (0..PD).fold(0.0, |acc, a| acc + jh[(r, a)] * column[a]);
                    }
                }
            }
        }
    }

    /// The row `∂Z/∂u = (R_m a)ᵀ J_ℓ(p) M` (`m` entries, into `out`) of the depth
    /// `Z = aᵀ R_mᵀ (p − t_m)` of the body-frame landmark `p` along the optical axis `a` of
    /// camera sensor `sensor` (`x` for a bearing, `z` for an image point): the vision-only
    /// baseline's depth feature ([`super::real`]).
    pub(crate) fn depth_row(&self, sensor: usize, p: &Vector3<f64>, out: &mut [f64]) {
        let s = &self.sensors[sensor];
        let axis = match s.model {
            super::SensorModel::Bearing { .. } => Vector3::x(),
            _ => Vector3::z(),
        };
        let a = s.mount.rotation() * axis;
        let mut jlm = [0.0; 3 * MAX_INPUTS];
        self.landmark_actuation(p, &mut jlm);
        let pd = self.space().point_dim();
        for (c, o) in out.iter_mut().enumerate().take(self.inputs()) {
            *o = (0..pd).fold(0.0, |acc, i| acc + a[i] * jlm[i + pd * c]);
        }
    }

    /// `J_ℓ(p) M`, `point_dim × m`, column-major into `out`.
    fn landmark_actuation(&self, p: &Vector3<f64>, out: &mut [f64; 3 * MAX_INPUTS]) {
        fn product<const R: usize, const T: usize>(
            jl: &nalgebra::SMatrix<f64, R, T>,
            m: &DMatrix<f64>,
            identity: bool,
            out: &mut [f64],
        ) {
            if identity {
                // M = I (omnidirectional, free flyer): J_ℓ M = J_ℓ, the same numbers.
                out[..R * T].copy_from_slice(jl.as_slice());
                return;
            }
            for (c, column) in m.as_slice().chunks_exact(T).enumerate() {
                let column: &[f64; T] = column.try_into().expect("M has twist_dim rows");
                for a in 0..R {
                    out[a + R * c] = (0..T).fold(0.0, |acc, t| acc + jl[(a, t)] * column[t]);
                }
            }
        }
        let (m, identity) = (self.robot.actuation(), self.identity_actuation);
        match self.space() {
            Space::Planar => product(&landmark_jacobian(&Point2::new(p.x, p.y)), m, identity, out),
            Space::Spatial => product(&landmark_jacobian_se3(&Point3::from(*p)), m, identity, out),
        }
    }
}

/// Buffers of [`Stack::evaluate_into`]: `J_ℓ M` per landmark and whether it is computed yet.
#[derive(Debug, Clone)]
pub(crate) struct JacobianScratch {
    jlm: Vec<(bool, [f64; 3 * MAX_INPUTS])>,
}

impl JacobianScratch {
    pub(crate) fn new(stack: &Stack) -> JacobianScratch {
        let l = stack.landmarks.len();
        JacobianScratch {
            jlm: vec![(false, [0.0; 3 * MAX_INPUTS]); l],
        }
    }

    /// The number of landmarks it has room for.
    pub(crate) fn landmarks(&self) -> usize {
        self.jlm.len()
    }
}

/// `"at pose = [...]"`, for error messages.
pub(crate) fn pose_at(pose: &[f64]) -> String {
    format!("(at pose = {pose:?})")
}

#[cfg(test)]
mod tests;
