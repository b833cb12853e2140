//! Real sensors on a stack (paper §2, for any sensor of §3): what each sensor of
//! [`super::Stack`] reports, and how the controller turns the reports into its estimate of the
//! features `ŝ` and of the landmarks' body-frame positions `p̂_b`, at which it evaluates `Ĵ`.
//!
//! Every model reads in its sensor's frame (`p_s = R_mᵀ (p_b − t_m)`, the TRUE mount):
//!
//! | measurement | on | reading | controller's feature |
//! |---|---|---|---|
//! | [`Measurement::Exact`] | any | `h(p_s)` | the reading |
//! | [`CameraModel`] | bearing | `u = c_u + f_px y/x + σz` | `γ̂ = λ (u − ĉ_u) / f̂_px` |
//! | [`CameraModel`] | image point | `c + f_px (X, Y)/Z + σz` | `λ (u − ĉ_u, v − ĉ_v) / f̂_px` |
//! | [`RangeSensor`] | range | `δ + σz`, quantized | the reading |
//! | [`Sonar`] | range | `t = 2 l / c`, `l = δ − r + σz` (eq. 2) | `δ̂ = ĉ t / 2 + r̂` (eq. 3) |
//!
//! Pixels are rounded if `quantize`; `l` and the plain range to their resolution.
//! `f_px = focal_mm · pixels_per_mm`; `f̂_px`, `ĉ`, `ĉ_sound`, `r̂` are the calibration's
//! (default: the truth). A camera gives no reading behind it or outside its field of view
//! (per image axis for an image point: `|atan(X/Z)| ≤ fov_u / 2`, `|atan(Y/Z)| ≤ fov_v / 2`);
//! a range sensor none beyond `max_range`, a sonar none between its beams or below its ring
//! (the loop then holds the last range, [`super::real`]).
//!
//! The sonar in `SE(3)`: the ring lies in the sensor frame's `x–y` plane and the beams gate
//! on the azimuth `atan2(y_s, x_s)` only (fan beams, no elevation limit); `δ = ‖p_s‖` in 3-D;
//! time of flight, ring radius, noise, quantization and maximum range apply unchanged.
//!
//! **Mounts.** Features are defined in each sensor's frame, so a reading converts to its
//! feature without the mount; the controller's believed mount (`calibration.mount`, default
//! the true one) enters only where it places the landmark in the body frame and in `Ĵ`:
//! `p̂_b = t̂_m + R̂_m p̂_s`, rows `J_s(p̂_s) R̂_mᵀ J_ℓ(p̂_b) M`. A mount error thus changes the
//! law's direction, not the features it servoes to.
//!
//! **Reconstruction** of each landmark from the estimates of the sensors on it: the first
//! camera on the landmark (sensor order) gives the ray `t̂_c + ρ R̂_c d̂` (`d̂` the unit
//! direction of `(1, γ̂/λ)` or `(x̂/λ, ŷ/λ, 1)`); the first range gives `ρ` by intersecting
//! that ray with the sphere `‖p − t̂_r‖ = δ̂` (the forward root; no forward root: the
//! controller has lost the landmark, `TargetLost`). Where the readings do not fix the depth
//! (cameras and no range on the landmark) the controller assumes a constant depth `Ẑ`
//! along its optical axis, `calibration.depth`, by default the landmark's depth at the
//! scenario's desired pose (ViSP's common practice of `L` at `Z*`); a landmark seen by a range
//! alone takes its direction from the desired pose. Either needs the desired pose or the
//! depth: refused up front otherwise, naming the sensor.

// `!(x > 0.0)` is deliberate: it refuses NaN along with the values it names.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::sensor::{Mount, Sensor, SensorModel};
use super::{Frame, Space, checked_frame};
use crate::baseline::Baseline;
use crate::error::{EvsError, Result};
use crate::sensors::{Camera, MAX_NOISE, Sonar};
use nalgebra::Vector3;

/// A pinhole camera on a stack sensor (bearing or image point), in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraModel {
    /// True focal length, mm.
    pub focal_mm: f64,
    /// Pixel density, px/mm.
    pub pixels_per_mm: f64,
    /// Standard deviation of the pixel noise, px (independent per image axis).
    pub pixel_noise: f64,
    /// Round the reading to whole pixels.
    pub quantize: bool,
    /// Principal point `(c_u, c_v)`, px: the pixel of the optical axis (a bearing uses `c_u`).
    pub principal_point: [f64; 2],
    /// Full field of view per image axis `(u, v)`, rad, in `(0, π)`; `None`: no limit. A
    /// bearing has only the `u` axis.
    pub fov: [Option<f64>; 2],
}

impl Default for CameraModel {
    fn default() -> Self {
        CameraModel::from_camera(&Camera::default())
    }
}

impl CameraModel {
    /// The 2×2 loop's camera on a stack sensor: same focal length, pixels, noise, rounding and
    /// (horizontal) field of view, the principal point at 0. Its `offset` has no counterpart:
    /// a stack camera sits at its sensor's mount.
    pub fn from_camera(c: &Camera) -> CameraModel {
        CameraModel {
            focal_mm: c.focal_mm,
            pixels_per_mm: c.pixels_per_mm,
            pixel_noise: c.pixel_noise,
            quantize: c.quantize,
            principal_point: [0.0, 0.0],
            fov: [c.fov, None],
        }
    }

    /// Focal length in pixels, `f · pixels_per_mm`.
    pub fn focal_px(&self) -> f64 {
        self.focal_mm * self.pixels_per_mm
    }

    fn validate(&self, at: &Field, model: &SensorModel) -> Result<()> {
        normal(at, "focal_mm", self.focal_mm)?;
        normal(at, "pixels_per_mm", self.pixels_per_mm)?;
        normal(at, "focal_mm * pixels_per_mm", self.focal_px())?;
        noise(at, "pixel_noise", self.pixel_noise)?;
        for (i, c) in self.principal_point.iter().enumerate() {
            if !c.is_finite() {
                return Err(at.invalid(&format!("principal_point[{i}]"), *c, "must be finite"));
            }
        }
        for (i, fov) in self.fov.iter().enumerate() {
            if let Some(fov) = *fov {
                if i == 1 && matches!(model, SensorModel::Bearing { .. }) {
                    return Err(at.invalid(
                        "fov[1]",
                        fov,
                        "a bearing camera has one image axis: give one field of view",
                    ));
                }
                if !(fov > 0.0 && fov < std::f64::consts::PI) {
                    return Err(at.invalid(&format!("fov[{i}]"), fov, "must lie in (0, π) rad"));
                }
            }
        }
        Ok(())
    }

    /// The pixel reading of `p_s` with the noise draws `z`, or `None` if it is behind the
    /// camera or outside its field of view. Zero noise adds exactly nothing.
    fn read(&self, model: &SensorModel, p: &Vector3<f64>, z: [f64; 2]) -> Option<[f64; 2]> {
        let f = self.focal_px();
        // `c + f·num/den + σ z`, the 2×2 camera's `f_px · y / x + σ z` when `c = 0`.
        let pixel = |c: f64, num: f64, den: f64, z: f64| {
            let u = c + f * num / den + self.pixel_noise * z;
            if self.quantize { u.round() } else { u }
        };
        match model {
            SensorModel::Bearing { .. } => {
                // As `crate::sensors::Camera::ideal_pixel`, to the bit.
                if !(p.x > 0.0) || self.fov[0].is_some_and(|fov| p.y.atan2(p.x).abs() > 0.5 * fov) {
                    return None;
                }
                Some([pixel(self.principal_point[0], p.y, p.x, z[0]), 0.0])
            }
            SensorModel::ImagePoint { .. } => {
                if !(p.z > 0.0) {
                    return None;
                }
                let outside =
                    |fov: Option<f64>, r: f64| fov.is_some_and(|fov| r.atan().abs() > 0.5 * fov);
                if outside(self.fov[0], p.x / p.z) || outside(self.fov[1], p.y / p.z) {
                    return None;
                }
                Some([
                    pixel(self.principal_point[0], p.x, p.z, z[0]),
                    pixel(self.principal_point[1], p.y, p.z, z[1]),
                ])
            }
            SensorModel::Range => None,
        }
    }
}

/// A plain range sensor: `δ + σ z`, quantized, no reading beyond `max_range`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeSensor {
    /// Standard deviation of the noise, m.
    pub noise: f64,
    /// Quantization step, m; 0 = none.
    pub resolution: f64,
    /// No reading beyond this range, m.
    pub max_range: f64,
}

impl Default for RangeSensor {
    fn default() -> Self {
        RangeSensor {
            noise: 0.0,
            resolution: 0.0,
            max_range: f64::INFINITY,
        }
    }
}

impl RangeSensor {
    fn validate(&self, at: &Field) -> Result<()> {
        noise(at, "noise", self.noise)?;
        if self.resolution != 0.0 {
            normal(at, "resolution", self.resolution)?;
        }
        if !(self.max_range > 0.0) {
            return Err(at.invalid(
                "max_range",
                self.max_range,
                "must be > 0 (inf for no limit)",
            ));
        }
        Ok(())
    }

    fn read(&self, p: &Vector3<f64>, z: f64) -> Option<f64> {
        let delta = p.norm();
        if delta > self.max_range {
            return None;
        }
        Some(quantize(delta + self.noise * z, self.resolution))
    }
}

/// `x` rounded to a multiple of `step` (0: none); a step finer than `x`'s own resolution
/// leaves `x` as it is (as [`Sonar::read`]).
fn quantize(x: f64, step: f64) -> f64 {
    if step > 0.0 {
        let steps = x / step;
        if steps.abs() < 4503599627370496.0 {
            return steps.round() * step;
        }
    }
    x
}

/// [`Sonar::read`] for a point of the sensor frame in 3-D (module docs): the same arithmetic
/// for a planar point (`z = 0` adds exactly nothing to `δ²`).
fn sonar_read(sonar: &Sonar, p: &Vector3<f64>, z: f64) -> Option<f64> {
    let delta = (p.x * p.x + p.y * p.y + p.z * p.z).sqrt();
    let l_true = delta - sonar.ring_radius;
    if !(l_true >= sonar.ring_radius) || delta > sonar.max_range || !sonar.in_beam(p.y.atan2(p.x)) {
        return None;
    }
    let l = quantize(l_true + sonar.range_noise * z, sonar.range_resolution);
    Some(2.0 * l / sonar.speed_of_sound)
}

/// What a stack sensor reports.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Measurement {
    /// The true feature `h(p_s)`, exactly.
    #[default]
    Exact,
    /// A pinhole camera in pixels (bearings and image points).
    Camera(CameraModel),
    /// A plain noisy range sensor.
    Range(RangeSensor),
    /// The paper's sonar ring (time of flight).
    Sonar(Sonar),
}

impl Measurement {
    fn name(&self) -> &'static str {
        match self {
            Measurement::Exact => "exact",
            Measurement::Camera(_) => "camera",
            Measurement::Range(_) => "range sensor",
            Measurement::Sonar(_) => "sonar",
        }
    }
}

/// What the controller believes about one sensor. `None` fields mean "the truth".
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SensorCalibration {
    /// Focal length, mm (a camera measurement).
    pub focal_mm: Option<f64>,
    /// Principal point, px (a camera measurement).
    pub principal_point: Option<[f64; 2]>,
    /// Speed of sound, m/s (a sonar).
    pub speed_of_sound: Option<f64>,
    /// Ring radius, m (a sonar).
    pub ring_radius: Option<f64>,
    /// The mount the controller believes (extrinsic calibration), of the robot's space.
    pub mount: Option<Mount>,
    /// Depth `Ẑ` the controller assumes for this camera's landmark where no range sees it
    /// (m, along the optical axis); default: the depth at the desired pose.
    pub depth: Option<f64>,
}

/// One sensor's realism: its measurement model and the controller's calibration of it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SensorRealism {
    pub measurement: Measurement,
    pub calibration: SensorCalibration,
}

/// The path of a field of sensor `index`, for error messages (`sensors[1].measurement`).
pub(crate) struct Field {
    prefix: String,
}

impl Field {
    fn new(index: usize, part: &str) -> Field {
        Field {
            prefix: format!("sensors[{index}].{part}"),
        }
    }

    fn invalid(&self, field: &str, value: impl crate::error::ShowValue, reason: &str) -> EvsError {
        EvsError::invalid_field(format!("{}.{field}", self.prefix), value, reason)
    }

    fn whole(&self, value: impl crate::error::ShowValue, reason: String) -> EvsError {
        EvsError::invalid_field(self.prefix.clone(), value, reason)
    }
}

fn normal(at: &Field, name: &str, x: f64) -> Result<()> {
    if x.is_finite() && x >= f64::MIN_POSITIVE {
        Ok(())
    } else {
        Err(at.invalid(
            name,
            x,
            "must be finite and >= 2.2250738585072014e-308 (a normal float: the model divides \
             by it)",
        ))
    }
}

fn noise(at: &Field, name: &str, sigma: f64) -> Result<()> {
    if !(sigma.is_finite() && sigma >= 0.0) {
        return Err(at.invalid(name, sigma, "must be finite and >= 0"));
    }
    if sigma > MAX_NOISE {
        return Err(at.invalid(
            name,
            sigma,
            "must be <= f64::MAX / 64 (≈ 2.8e306): the noise σ z would overflow the reading",
        ));
    }
    Ok(())
}

/// The core's `sonar.*` names rewritten as `sensors[i].measurement.*`.
fn renamed(at: &Field, r: Result<()>) -> Result<()> {
    r.map_err(|e| match e {
        EvsError::InvalidParameter {
            name,
            value,
            reason,
        } => EvsError::InvalidField {
            name: format!("{}.{}", at.prefix, name.trim_start_matches("sonar.")),
            value,
            reason,
        },
        other => other,
    })
}

impl SensorRealism {
    /// Checks this realism as sensor `index` (`sensor`) of a stack on `space`: a measurement
    /// that fits the model (a camera on a bearing or image point, a range sensor or sonar on
    /// a range), its values, and calibration fields that the measurement has.
    pub(crate) fn validate(&self, index: usize, sensor: &Sensor, space: Space) -> Result<()> {
        let at = Field::new(index, "measurement");
        let model = sensor.model.name();
        match (&self.measurement, sensor.model.is_camera()) {
            (Measurement::Exact, _) => {}
            (Measurement::Camera(c), true) => c.validate(&at, &sensor.model)?,
            (Measurement::Range(r), false) => r.validate(&at)?,
            (Measurement::Sonar(s), false) => renamed(&at, s.validate())?,
            (m, _) => {
                return Err(at.whole(
                    m.name(),
                    format!(
                        "sensor {index} is a {model}: {}",
                        if sensor.model.is_camera() {
                            "a camera sensor takes a camera measurement"
                        } else {
                            "a range takes a range sensor or a sonar"
                        }
                    ),
                ));
            }
        }
        let cal = &self.calibration;
        let at = Field::new(index, "calibration");
        let needs = |field: &str, value: f64, what: &str, has: bool| -> Result<()> {
            if has {
                Ok(())
            } else {
                Err(at.invalid(
                    field,
                    value,
                    &format!(
                        "sensor {index} ({model}, {} measurement) has no such property: it \
                         needs {what}",
                        self.measurement.name()
                    ),
                ))
            }
        };
        let camera = matches!(self.measurement, Measurement::Camera(_));
        let sonar = matches!(self.measurement, Measurement::Sonar(_));
        if let Some(f) = cal.focal_mm {
            needs("focal_mm", f, "a camera measurement", camera)?;
            normal(&at, "focal_mm", f)?;
            if let Measurement::Camera(c) = self.measurement {
                normal(&at, "focal_mm * pixels_per_mm", f * c.pixels_per_mm)?;
            }
        }
        if let Some(pp) = cal.principal_point {
            needs("principal_point", pp[0], "a camera measurement", camera)?;
            for (i, c) in pp.iter().enumerate() {
                if !c.is_finite() {
                    return Err(at.invalid(&format!("principal_point[{i}]"), *c, "must be finite"));
                }
            }
        }
        if let Some(c) = cal.speed_of_sound {
            needs("speed_of_sound", c, "a sonar measurement", sonar)?;
            normal(&at, "speed_of_sound", c)?;
        }
        if let Some(r) = cal.ring_radius {
            needs("ring_radius", r, "a sonar measurement", sonar)?;
            if !(r.is_finite() && r >= 0.0) {
                return Err(at.invalid("ring_radius", r, "must be finite and >= 0"));
            }
        }
        if let Some(z) = cal.depth {
            if !sensor.model.is_camera() {
                return Err(at.invalid(
                    "depth",
                    z,
                    &format!("sensor {index} is a range: it measures its depth"),
                ));
            }
            if !(z.is_finite() && z > 0.0) {
                return Err(at.invalid("depth", z, "must be finite and > 0"));
            }
        }
        if let Some(m) = cal.mount {
            if let Some(s) = m.space()
                && s != space
            {
                return Err(at.invalid(
                    "mount",
                    format!("a {} mount", s.name()),
                    &format!(
                        "the robot is {}: the mount must be a {} pose",
                        space.name(),
                        space.name()
                    ),
                ));
            }
            if !(m
                .rotation()
                .iter()
                .chain(m.translation().iter())
                .all(|x| x.is_finite()))
            {
                return Err(at.invalid("mount", "a non-finite mount", "must be finite"));
            }
        }
        Ok(())
    }

    /// The mount the controller believes.
    pub(crate) fn believed_mount(&self, sensor: &Sensor) -> Mount {
        self.calibration.mount.unwrap_or(sensor.mount)
    }

    /// The controller's feature estimate from sensor `sensor` seeing `p_s` (true sensor frame)
    /// with noise draws `z`, into `out` (its `features()` entries). `Ok(false)`: no reading
    /// (a range out of reach or between beams: the caller holds the last). `Err(())`: a camera
    /// that cannot see its landmark (`TargetLost`).
    pub(crate) fn estimate(
        &self,
        sensor: &Sensor,
        p: &Vector3<f64>,
        z: [f64; 2],
        out: &mut [f64],
    ) -> std::result::Result<bool, ()> {
        let cal = &self.calibration;
        match &self.measurement {
            Measurement::Exact => {
                let v = sensor.feature_values(p);
                out.copy_from_slice(&v[..out.len()]);
                Ok(true)
            }
            Measurement::Camera(c) => {
                let px = c.read(&sensor.model, p, z).ok_or(())?;
                let lambda = sensor.model.focal_length().unwrap_or(1.0);
                let f_hat = cal.focal_mm.unwrap_or(c.focal_mm) * c.pixels_per_mm;
                let pp = cal.principal_point.unwrap_or(c.principal_point);
                for (i, o) in out.iter_mut().enumerate() {
                    *o = lambda * (px[i] - pp[i]) / f_hat;
                }
                Ok(true)
            }
            Measurement::Range(r) => Ok(r.read(p, z[0]).map(|d| out[0] = d).is_some()),
            Measurement::Sonar(s) => Ok(sonar_read(s, p, z[0])
                .map(|tof| {
                    let c = cal.speed_of_sound.unwrap_or(s.speed_of_sound);
                    let r = cal.ring_radius.unwrap_or(s.ring_radius);
                    out[0] = c * tof / 2.0 + r;
                })
                .is_some()),
        }
    }
}

impl SensorRealism {
    /// The vision-only baseline's depth estimate from camera sensor `sensor` seeing `p_s`
    /// (true sensor frame) with the width noise draw `z`: the apparent width
    /// `w = f_px D / Z + σ_w z` (rounded if the camera quantizes), `Ẑ = f̂_px D̂ / w`
    /// ([`Baseline::read_width`], [`Baseline::depth`]). `Z` is the depth along the optical
    /// axis (`x_s` for a bearing, `z_s` for an image point); an exact sensor has
    /// `f_px = f̂_px = λ`. `None` for a width that is not positive (the blob is lost).
    pub(crate) fn apparent_depth(
        &self,
        sensor: &Sensor,
        p: &Vector3<f64>,
        baseline: &Baseline,
        z: f64,
    ) -> Option<f64> {
        let depth = depth_along_axis(&sensor.model, p);
        let (f_px, f_hat, quantize) = match &self.measurement {
            Measurement::Camera(c) => (
                c.focal_px(),
                self.calibration.focal_mm.unwrap_or(c.focal_mm) * c.pixels_per_mm,
                c.quantize,
            ),
            _ => {
                let lambda = sensor.model.focal_length().unwrap_or(1.0);
                (lambda, lambda, false)
            }
        };
        baseline.depth(f_hat, baseline.read_width(f_px, depth, z, quantize))
    }
}

/// A camera's depth coordinate of `p_s`: along its optical axis (`x` for a bearing, `z` for
/// an image point).
pub(crate) fn depth_along_axis(model: &SensorModel, p: &Vector3<f64>) -> f64 {
    match model {
        SensorModel::Bearing { .. } => p.x,
        _ => p.z,
    }
}

/// How the controller places one landmark (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Placement {
    /// The ray of camera `camera` cut by the sphere of range `range`.
    RayAndRange { camera: usize, range: usize },
    /// The ray of camera `camera` at the assumed depth along its optical axis.
    RayAtDepth { camera: usize, depth: f64 },
    /// The ray of camera `camera` at the depth estimated from the landmark's apparent size
    /// (the vision-only baseline, [`crate::baseline`]), entry `slot` of the estimate vector.
    RayAtApparentSize { camera: usize, slot: usize },
    /// Range `range` along the direction (unit, in the believed frame of that range
    /// sensor) the landmark has at the desired pose.
    RangeAlong {
        range: usize,
        direction: Vector3<f64>,
    },
    /// No sensor on the landmark: its position at the desired pose (body frame).
    Fixed(Vector3<f64>),
}

/// The controller's plan for placing every landmark: from the stack, the believed mounts and
/// the desired pose (`None`: every unobservable depth must be given).
pub(crate) fn placements(
    stack: &super::Stack,
    believed: &[Mount],
    calibrations: &[SensorCalibration],
    desired_pose: Option<&[f64]>,
) -> Result<Vec<Placement>> {
    let space = stack.space();
    let goal = desired_pose
        .map(|p| checked_frame("realism.desired_pose", space, p))
        .transpose()?;
    let at_goal = |l: usize| goal.map(|g: Frame| g.inverse_transform(&stack.landmarks()[l]));
    let in_believed = |i: usize, p: &Vector3<f64>| {
        let m = &believed[i];
        m.rotation().tr_mul(&(p - m.translation()))
    };
    let sensors = stack.sensors();
    (0..stack.landmarks().len())
        .map(|l| {
            let camera = sensors
                .iter()
                .position(|s| s.landmark == l && s.model.is_camera());
            let range = sensors
                .iter()
                .position(|s| s.landmark == l && !s.model.is_camera());
            Ok(match (camera, range) {
                (Some(camera), Some(range)) => Placement::RayAndRange { camera, range },
                (Some(camera), None) => {
                    let depth = match (calibrations[camera].depth, at_goal(l)) {
                        (Some(d), _) => d,
                        (None, Some(p)) => {
                            let d =
                                depth_along_axis(&sensors[camera].model, &in_believed(camera, &p));
                            if !(d > 0.0 && d.is_finite()) {
                                return Err(EvsError::invalid_field(
                                    format!("sensors[{camera}].calibration.depth"),
                                    d,
                                    format!(
                                        "the depth of landmark {l} at the desired pose must \
                                         be > 0; give the depth the controller assumes"
                                    ),
                                ));
                            }
                            d
                        }
                        (None, None) => {
                            return Err(EvsError::invalid_field(
                                format!("sensors[{camera}].calibration.depth"),
                                "None",
                                format!(
                                    "landmark {l} has no range sensor, so its depth is \
                                     unobservable: give the depth the controller assumes, or \
                                     a desired pose (its depth there is used)"
                                ),
                            ));
                        }
                    };
                    Placement::RayAtDepth { camera, depth }
                }
                (None, Some(range)) => {
                    let Some(p) = at_goal(l) else {
                        return Err(EvsError::invalid_field(
                            format!("sensors[{range}]"),
                            "a range alone on its landmark",
                            format!(
                                "landmark {l} has no camera, so its direction is unobservable: \
                                 give a desired pose (its direction there is used)"
                            ),
                        ));
                    };
                    let ps = in_believed(range, &p);
                    Placement::RangeAlong {
                        range,
                        direction: ps / ps.norm(),
                    }
                }
                (None, None) => Placement::Fixed(at_goal(l).unwrap_or_else(Vector3::zeros)),
            })
        })
        .collect()
}

/// The unit direction, in the camera's frame, of a camera estimate `e` (1 or 2 features) of
/// focal length `lambda`, and the depth coordinate's scale: `p_s = depth · ray`.
fn camera_ray(model: &SensorModel, e: &[f64]) -> Vector3<f64> {
    match *model {
        SensorModel::Bearing { focal_length } => Vector3::new(1.0, e[0] / focal_length, 0.0),
        SensorModel::ImagePoint { focal_length } => {
            Vector3::new(e[0] / focal_length, e[1] / focal_length, 1.0)
        }
        SensorModel::Range => Vector3::zeros(),
    }
}

/// The landmarks' estimated body-frame positions from the feature estimate `s_hat`, into
/// `out`; `false` if a ray misses its range's sphere (the controller has lost the landmark).
pub(crate) fn reconstruct(
    stack: &super::Stack,
    believed: &[Mount],
    plan: &[Placement],
    s_hat: &[f64],
    out: &mut Vec<Vector3<f64>>,
) -> bool {
    out.clear();
    let sensors = stack.sensors();
    let est =
        |i: usize| &s_hat[stack.feature_offset(i)..stack.feature_offset(i) + sensors[i].features()];
    for p in plan {
        let point = match *p {
            Placement::RayAndRange { camera, range } => {
                let ray = camera_ray(&sensors[camera].model, est(camera));
                let (mc, mr) = (&believed[camera], &believed[range]);
                let e = mc.rotation() * (ray / ray.norm());
                let delta = est(range)[0];
                let a = mc.translation() - mr.translation();
                let rho = if a == Vector3::zeros() {
                    delta
                } else {
                    // ‖a + ρ e‖ = δ̂: ρ² + 2 ρ (a·e) + ‖a‖² − δ̂² = 0, the forward root.
                    let b = a.dot(&e);
                    let disc = b * b - a.norm_squared() + delta * delta;
                    if !(disc >= 0.0) {
                        return false;
                    }
                    -b + disc.sqrt()
                };
                if !(rho > 0.0) {
                    return false;
                }
                mc.translation() + e * rho
            }
            Placement::RayAtDepth { camera, depth } => {
                let ray = camera_ray(&sensors[camera].model, est(camera));
                let m = &believed[camera];
                m.translation() + m.rotation() * (ray * depth)
            }
            Placement::RayAtApparentSize { camera, slot } => {
                let ray = camera_ray(&sensors[camera].model, est(camera));
                let m = &believed[camera];
                m.translation() + m.rotation() * (ray * s_hat[slot])
            }
            Placement::RangeAlong { range, direction } => {
                let m = &believed[range];
                m.translation() + m.rotation() * (direction * est(range)[0])
            }
            Placement::Fixed(p) => p,
        };
        out.push(point);
    }
    true
}
