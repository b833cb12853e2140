//! One sensor of a stack: its feature map `h` on one landmark and the Jacobian `J_h` (paper
//! eq. 10), through the sensor's mount on the body.
//!
//! Frames: a sensor sees its landmark at `p_s = R_mᵀ (p_b − t_m)`, with `(t_m, R_m)` the
//! sensor frame's pose in the body frame (the mount), so `J_h(body) = J_s(p_s) R_mᵀ`. The
//! models, in the sensor frame:
//!
//! | model | features | `J_s` | domain |
//! |---|---|---|---|
//! | `Bearing` (SE(2)) | `γ = λ y/x` (eq. 1) | `[−λy/x², λ/x]` | `x > 0`, within the fov |
//! | `Range` | `δ = ‖p‖` (eq. 3) | `pᵀ/δ` | `p ≠ 0` |
//! | `ImagePoint` (SE(3)) | `(λX, λY)/Z` | `[[λ/Z, 0, −λX/Z²], [0, λ/Z, −λY/Z²]]` | `Z > 0`, fov |
//!
//! The paper's print differs for eq. 4 (`λx/y`); the body text's `λy/x` (eq. 1) is the one
//! used, as in [`crate::feature`]. Proven against finite differences in
//! `composition::tests::j_matches_finite_differences_along_the_flow`.

use super::{Frame, Space, checked_frame};
use crate::error::{EvsError, Result};
use nalgebra::{Matrix2x3, Matrix3, Vector3};

/// What a sensor measures of its landmark.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SensorModel {
    /// The image-plane bearing `γ = λ y_s / x_s` of a planar camera with focal length `λ`
    /// (eq. 1); SE(2) only; 1 feature, in the unit of `λ`.
    Bearing { focal_length: f64 },
    /// The range `δ = ‖p_s‖` of a sonar (eq. 3); SE(2) or SE(3); 1 feature, metres.
    Range,
    /// The image point `(λ X/Z, λ Y/Z)` of a pinhole camera (the classic point feature of
    /// image-based visual servoing); SE(3) only; 2 features.
    ImagePoint { focal_length: f64 },
}

impl SensorModel {
    /// Number of features this model contributes to `s`.
    pub const fn features(&self) -> usize {
        match self {
            SensorModel::Bearing { .. } | SensorModel::Range => 1,
            SensorModel::ImagePoint { .. } => 2,
        }
    }

    /// `"bearing"`, `"range"` or `"image_point"`, as the Python layer spells it.
    pub const fn name(&self) -> &'static str {
        match self {
            SensorModel::Bearing { .. } => "bearing",
            SensorModel::Range => "range",
            SensorModel::ImagePoint { .. } => "image_point",
        }
    }

    pub const fn focal_length(&self) -> Option<f64> {
        match *self {
            SensorModel::Bearing { focal_length } | SensorModel::ImagePoint { focal_length } => {
                Some(focal_length)
            }
            SensorModel::Range => None,
        }
    }

    /// Whether the model is defined on robots of `space`.
    pub const fn supports(&self, space: Space) -> bool {
        matches!(
            (self, space),
            (SensorModel::Range, _)
                | (SensorModel::Bearing { .. }, Space::Planar)
                | (SensorModel::ImagePoint { .. }, Space::Spatial)
        )
    }

    /// Whether the model is a camera (a domain bounded by a view), not a range sensor.
    pub const fn is_camera(&self) -> bool {
        !matches!(self, SensorModel::Range)
    }
}

/// A sensor frame's pose in the body frame `(t_m, R_m)`: `p_s = R_mᵀ (p_b − t_m)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mount {
    frame: Frame,
    /// `None` for the identity, which fits both spaces.
    space: Option<Space>,
}

impl Mount {
    /// The sensor frame is the body frame (the paper's §4 camera and sonar).
    pub fn identity() -> Mount {
        Mount {
            frame: Frame::identity(),
            space: None,
        }
    }

    /// The optical frame of a camera looking along the body `x` axis (ROS REP-103): camera
    /// `z` = body `x`, camera `x` = −body `y`, camera `y` = −body `z`. Spatial only.
    pub fn optical() -> Mount {
        // Columns: the camera axes in the body frame.
        let rotation = Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        Mount {
            frame: Frame {
                rotation,
                translation: Vector3::zeros(),
            },
            space: Some(Space::Spatial),
        }
    }

    /// From a pose-layout vector: planar `[x, y, θ]`, spatial `[x, y, z, rx, ry, rz]`.
    pub fn from_vector(space: Space, v: &[f64]) -> Result<Mount> {
        Ok(Mount {
            frame: checked_frame("mount", space, v)?,
            space: Some(space),
        })
    }

    /// `R_m`: the sensor axes as columns in the body frame.
    pub fn rotation(&self) -> &Matrix3<f64> {
        &self.frame.rotation
    }

    /// `t_m`: the sensor origin in the body frame (m).
    pub fn translation(&self) -> &Vector3<f64> {
        &self.frame.translation
    }

    /// The space the mount was built for; `None` for [`Mount::identity`].
    pub fn space(&self) -> Option<Space> {
        self.space
    }

    pub fn is_identity(&self) -> bool {
        self.frame == Frame::identity()
    }
}

/// One sensor: a model observing landmark `landmark` from `mount`, optionally with a field of
/// view `fov` (full angle, rad, in `(0, π)`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensor {
    pub model: SensorModel,
    pub landmark: usize,
    pub mount: Mount,
    pub fov: Option<f64>,
}

/// Why a sensor cannot see its landmark.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Blind {
    /// Depth (`x_s` or `Z`) ≤ 0.
    Behind(f64),
    /// The angle (rad) off the optical axis exceeds `fov/2`.
    OutsideFov(f64),
    /// A range sensor at its landmark (`p_s = 0`): `J_s` is undefined.
    AtSensor,
    /// `p_s` has a NaN entry (an overflow in `R_mᵀ (p_b − t_m)`): in no sensor's view.
    NotFinite,
}

impl Sensor {
    /// A sensor with the default mount: [`Mount::optical`] for an image point, the identity
    /// otherwise; no field-of-view limit.
    pub fn new(model: SensorModel, landmark: usize) -> Sensor {
        let mount = if matches!(model, SensorModel::ImagePoint { .. }) {
            Mount::optical()
        } else {
            Mount::identity()
        };
        Sensor {
            model,
            landmark,
            mount,
            fov: None,
        }
    }

    pub fn with_mount(self, mount: Mount) -> Sensor {
        Sensor { mount, ..self }
    }

    pub fn with_fov(self, fov: f64) -> Sensor {
        Sensor {
            fov: Some(fov),
            ..self
        }
    }

    /// Number of features this sensor contributes.
    pub fn features(&self) -> usize {
        self.model.features()
    }

    /// Checks the sensor as entry `index` of a stack on `space` with `landmarks` landmarks.
    pub(crate) fn validate(&self, index: usize, space: Space, landmarks: usize) -> Result<()> {
        let name = self.model.name();
        let field = |key: &str| format!("sensors[{index}].{key}");
        if self.landmark >= landmarks {
            return Err(EvsError::invalid_field(
                field("landmark"),
                self.landmark,
                format!(
                    "the stack has {landmarks} landmark(s) (indices 0..{}) (sensor {index}, \
                     {name}, on landmark {})",
                    landmarks.saturating_sub(1),
                    self.landmark
                ),
            ));
        }
        if !self.model.supports(space) {
            let hint = if space == Space::Planar {
                "image_point is SE(3)-only; use bearing"
            } else {
                "bearing is SE(2)-only; use image_point"
            };
            return Err(EvsError::invalid_field(
                format!("sensors[{index}]"),
                format!("sensor {index} ({name})"),
                format!("not defined on a {} robot: {hint}", space.name()),
            ));
        }
        if let Some(f) = self.model.focal_length()
            && !(f.is_finite() && f > 0.0)
        {
            return Err(EvsError::invalid_field(
                field("focal_length"),
                f,
                format!("must be finite and > 0 (sensor {index}, {name})"),
            ));
        }
        if let Some(fov) = self.fov {
            if !self.model.is_camera() {
                return Err(EvsError::invalid_field(
                    field("fov"),
                    fov,
                    format!("a range sensor has no field of view (sensor {index}, range)"),
                ));
            }
            if !(fov > 0.0 && fov < std::f64::consts::PI) {
                return Err(EvsError::invalid_field(
                    field("fov"),
                    fov,
                    format!("must be a full angle in (0, π) rad (sensor {index}, {name})"),
                ));
            }
        }
        if !self.mount.frame.is_finite() {
            return Err(EvsError::invalid_field(
                field("mount"),
                format!("sensor {index} ({name}) mount"),
                "is not finite (its rotation vector overflows)",
            ));
        }
        if let Some(s) = self.mount.space
            && s != space
        {
            return Err(EvsError::invalid_field(
                field("mount"),
                format!("sensor {index} ({name}) mount"),
                format!("is a {} mount on a {} robot", s.name(), space.name()),
            ));
        }
        Ok(())
    }

    /// The landmark in the sensor frame, `p_s = R_mᵀ (p_b − t_m)`.
    #[inline]
    pub(crate) fn in_sensor_frame(&self, p_body: &Vector3<f64>) -> Vector3<f64> {
        if self.mount.space.is_none() {
            *p_body
        } else {
            self.mount.frame.inverse_transform(p_body)
        }
    }

    /// Whether the landmark at `p_s` is in this sensor's domain.
    #[inline(always)]
    pub(crate) fn blind(&self, p: &Vector3<f64>) -> Option<Blind> {
        if p.x.is_nan() || p.y.is_nan() || p.z.is_nan() {
            return Some(Blind::NotFinite);
        }
        match self.model {
            SensorModel::Bearing { .. } => {
                if p.x <= 0.0 {
                    return Some(Blind::Behind(p.x));
                }
                match self.fov {
                    Some(fov) if p.y.atan2(p.x).abs() > 0.5 * fov => {
                        Some(Blind::OutsideFov(p.y.atan2(p.x)))
                    }
                    _ => None,
                }
            }
            SensorModel::ImagePoint { .. } => {
                if p.z <= 0.0 {
                    return Some(Blind::Behind(p.z));
                }
                let fov = self.fov?;
                let off = (p.x / p.z).atan().abs().max((p.y / p.z).atan().abs());
                (off > 0.5 * fov).then_some(Blind::OutsideFov(off))
            }
            SensorModel::Range => {
                (p.x == 0.0 && p.y == 0.0 && p.z == 0.0).then_some(Blind::AtSensor)
            }
        }
    }

    /// `h(p_s)`; the second entry is used only by 2-feature models.
    #[inline]
    pub(crate) fn feature_values(&self, p: &Vector3<f64>) -> [f64; 2] {
        match self.model {
            SensorModel::Bearing { focal_length } => [focal_length * p.y / p.x, 0.0],
            SensorModel::Range => [p.norm(), 0.0],
            SensorModel::ImagePoint { focal_length } => {
                [focal_length * p.x / p.z, focal_length * p.y / p.z]
            }
        }
    }

    /// `J_s = ∂h/∂p_s` (rows: this sensor's features; a planar model's third column is 0).
    #[inline]
    pub(crate) fn sensor_jacobian(&self, p: &Vector3<f64>) -> Matrix2x3<f64> {
        match self.model {
            SensorModel::Bearing { focal_length: l } => {
                let inv_x = 1.0 / p.x;
                Matrix2x3::new(-l * p.y * inv_x * inv_x, l * inv_x, 0.0, 0.0, 0.0, 0.0)
            }
            SensorModel::Range => {
                let d = p.norm();
                Matrix2x3::new(p.x / d, p.y / d, p.z / d, 0.0, 0.0, 0.0)
            }
            SensorModel::ImagePoint { focal_length: l } => {
                let inv_z = 1.0 / p.z;
                Matrix2x3::new(
                    l * inv_z,
                    0.0,
                    -l * p.x * inv_z * inv_z,
                    0.0,
                    l * inv_z,
                    -l * p.y * inv_z * inv_z,
                )
            }
        }
    }

    /// `h(p_s)` and `J_h(body)` together (a range's `‖p_s‖` once): the same numbers as
    /// [`Sensor::feature_values`] and [`Sensor::body_jacobian`].
    #[inline(always)]
    pub(crate) fn values_and_body_jacobian(&self, p: &Vector3<f64>) -> ([f64; 2], Matrix2x3<f64>) {
        let (values, js) = match self.model {
            SensorModel::Range => {
                let d = p.norm();
                (
                    [d, 0.0],
                    Matrix2x3::new(p.x / d, p.y / d, p.z / d, 0.0, 0.0, 0.0),
                )
            }
            _ => (self.feature_values(p), self.sensor_jacobian(p)),
        };
        (
            values,
            if self.mount.space.is_none() {
                js
            } else {
                js * self.mount.frame.rotation.transpose()
            },
        )
    }

    /// `J_h(body) = J_s(p_s) R_mᵀ`: feature rates per body-frame landmark velocity `ṗ_b`.
    #[inline]
    pub(crate) fn body_jacobian(&self, p_sensor: &Vector3<f64>) -> Matrix2x3<f64> {
        let js = self.sensor_jacobian(p_sensor);
        if self.mount.space.is_none() {
            js
        } else {
            js * self.mount.frame.rotation.transpose()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::assert_close;

    #[test]
    fn optical_mount_looks_along_body_x() {
        // A point 6 m ahead, 3 m to the left and 1 m up appears at X = −3, Y = −1, Z = 6.
        let s = Sensor::new(SensorModel::ImagePoint { focal_length: 2.0 }, 0);
        let p = s.in_sensor_frame(&Vector3::new(6.0, 3.0, 1.0));
        assert_eq!(p, Vector3::new(-3.0, -1.0, 6.0));
        assert_eq!(s.feature_values(&p), [-1.0, -1.0 / 3.0]);
        assert!(s.mount.rotation().is_orthogonal(0.0) && s.mount.rotation().determinant() == 1.0);
    }

    #[test]
    fn mounted_sensor_sees_the_point_in_its_frame() {
        // A sonar 0.5 m ahead of the body origin, turned left by 90°: a point at body (0.5, 2)
        // is 2 m straight ahead of it.
        let m =
            Mount::from_vector(Space::Planar, &[0.5, 0.0, std::f64::consts::FRAC_PI_2]).unwrap();
        let s = Sensor::new(SensorModel::Range, 0).with_mount(m);
        let p = s.in_sensor_frame(&Vector3::new(0.5, 2.0, 0.0));
        assert!((p - Vector3::new(2.0, 0.0, 0.0)).norm() < 1e-15);
        assert_close(s.feature_values(&p)[0], 2.0, 1e-15);
    }

    #[test]
    fn fields_of_view() {
        let cam = Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0).with_fov(1.0);
        assert_eq!(cam.blind(&Vector3::new(1.0, 0.5, 0.0)), None); // atan 0.5 = 0.46 < 0.5
        assert!(matches!(
            cam.blind(&Vector3::new(1.0, 0.6, 0.0)),
            Some(Blind::OutsideFov(_))
        ));
        assert!(matches!(
            cam.blind(&Vector3::new(-1.0, 0.0, 0.0)),
            Some(Blind::Behind(_))
        ));
        let img = Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, 0).with_fov(1.0);
        assert_eq!(img.blind(&Vector3::new(0.5, -0.5, 1.0)), None);
        assert!(matches!(
            img.blind(&Vector3::new(0.1, -0.6, 1.0)),
            Some(Blind::OutsideFov(_))
        ));
        assert!(matches!(
            img.blind(&Vector3::new(0.0, 0.0, 0.0)),
            Some(Blind::Behind(_))
        ));
        assert_eq!(
            Sensor::new(SensorModel::Range, 0).blind(&Vector3::zeros()),
            Some(Blind::AtSensor)
        );
    }

    #[test]
    fn validation_names_the_sensor() {
        let bearing = Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0);
        assert!(bearing.validate(0, Space::Planar, 1).is_ok());
        let e = bearing.validate(3, Space::Spatial, 1).unwrap_err();
        assert!(
            e.to_string().contains("sensor 3 (bearing)") && e.to_string().contains("spatial"),
            "{e}"
        );
        let e = Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, 0)
            .validate(1, Space::Planar, 1)
            .unwrap_err();
        assert!(e.to_string().contains("sensor 1 (image_point)"), "{e}");
        let e = Sensor::new(SensorModel::Range, 2)
            .validate(0, Space::Planar, 2)
            .unwrap_err();
        assert!(
            matches!(
                e,
                EvsError::InvalidField { ref name, .. } if name == "sensors[0].landmark"
            ) && e.to_string().contains("indices 0..1"),
            "{e}"
        );
        let e = Sensor::new(SensorModel::Bearing { focal_length: -1.0 }, 0)
            .validate(0, Space::Planar, 1)
            .unwrap_err();
        assert!(
            e.to_string()
                .starts_with("invalid sensors[0].focal_length = -1.0: must be finite and > 0"),
            "{e}"
        );
        assert!(
            Sensor::new(
                SensorModel::Bearing {
                    focal_length: f64::NAN
                },
                0
            )
            .validate(0, Space::Planar, 1)
            .is_err()
        );
        for fov in [0.0, -1.0, 3.2, f64::NAN, f64::INFINITY] {
            assert!(
                bearing.with_fov(fov).validate(0, Space::Planar, 1).is_err(),
                "fov {fov}"
            );
        }
        assert!(
            Sensor::new(SensorModel::Range, 0)
                .with_fov(1.0)
                .validate(0, Space::Planar, 1)
                .is_err()
        );
        // The default optical mount is spatial: a range sensor with it on a planar robot is
        // refused.
        let e = Sensor::new(SensorModel::Range, 0)
            .with_mount(Mount::optical())
            .validate(0, Space::Planar, 1)
            .unwrap_err();
        assert!(
            e.to_string().contains("spatial mount on a planar robot"),
            "{e}"
        );
        assert!(
            Mount::from_vector(Space::Planar, &[0.0, f64::INFINITY, 0.0])
                .unwrap_err()
                .to_string()
                .contains("mount")
        );
        assert!(matches!(
            Mount::from_vector(Space::Spatial, &[0.0; 3]),
            Err(EvsError::Shape { .. })
        ));
    }

    #[test]
    fn overflowing_mount_rotation_is_refused() {
        // ‖r‖ overflows beyond ~1.3e154 and the rotation matrix would be NaN.
        let e = Mount::from_vector(Space::Spatial, &[0.0, 0.0, 0.0, 2e154, 0.0, 0.0]).unwrap_err();
        assert!(
            matches!(&e, EvsError::InvalidParameter { name: "mount", .. })
                && e.to_string().contains("overflows"),
            "{e}"
        );
        assert!(
            Mount::from_vector(Space::Spatial, &[0.0, 0.0, 0.0, 1e150, 0.0, 0.0])
                .unwrap()
                .rotation()
                .iter()
                .all(|x| x.is_finite())
        );
        // A mount that is not finite however it was made is refused by the stack, by sensor.
        let nan = Mount {
            frame: Frame {
                rotation: Matrix3::from_element(f64::NAN),
                translation: Vector3::zeros(),
            },
            space: Some(Space::Spatial),
        };
        let e = Sensor::new(SensorModel::Range, 0)
            .with_mount(nan)
            .validate(2, Space::Spatial, 1)
            .unwrap_err();
        assert!(
            matches!(
                &e,
                EvsError::InvalidField { name, .. } if name == "sensors[2].mount"
            ) && e.to_string().contains("sensor 2 (range) mount"),
            "{e}"
        );
    }

    #[test]
    fn nan_points_are_never_in_view() {
        let nan = f64::NAN;
        let models = [
            SensorModel::Bearing { focal_length: 1.0 },
            SensorModel::ImagePoint { focal_length: 1.0 },
            SensorModel::Range,
        ];
        for model in models {
            let sensors = if model.is_camera() {
                vec![Sensor::new(model, 0), Sensor::new(model, 0).with_fov(1.0)]
            } else {
                vec![Sensor::new(model, 0)]
            };
            for s in sensors {
                for p in [
                    Vector3::new(nan, 0.1, 1.0),
                    Vector3::new(1.0, nan, 1.0),
                    Vector3::new(1.0, 0.1, nan),
                    Vector3::repeat(nan),
                ] {
                    assert_eq!(
                        s.blind(&p),
                        Some(Blind::NotFinite),
                        "{model:?} fov {:?} at {p}",
                        s.fov
                    );
                }
            }
        }
    }
}
