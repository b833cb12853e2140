//! Real sensors on the truth side (paper §2): a pinhole camera that reports a pixel column,
//! and a sonar ring that reports a time of flight; and how the controller turns those
//! readings into features with its own calibration.
//!
//! Frames: the body frame of `crate::landmark` (`x` forward, `y` left). The sonar ring is
//! centred on the body origin; the camera may sit at `offset` from it, looking along `+x`.

use crate::error::{EvsError, Result, finite, nonnegative};

/// The largest noise standard deviation a sensor takes: `σ z` stays finite for every draw
/// `|z| < 64` of the standard normal (whose draws never come near that).
pub const MAX_NOISE: f64 = f64::MAX / 64.0;

/// `Ok(x)` if `x` is finite and a normal float `>= f64::MIN_POSITIVE` (≈ 2.2e-308): a scale
/// the sensor model divides by or multiplies with, where a subnormal value overflows the
/// reading or loses its digits.
fn normal(name: &'static str, x: f64) -> Result<f64> {
    if x.is_finite() && x >= f64::MIN_POSITIVE {
        Ok(x)
    } else {
        Err(EvsError::invalid(
            name,
            x,
            "must be finite and >= 2.2250738585072014e-308 (a normal float: the model divides \
             by it, and a subnormal or zero value overflows the reading)",
        ))
    }
}

/// `Ok(σ)` for a noise standard deviation in `[0, MAX_NOISE]`.
fn noise(name: &'static str, sigma: f64) -> Result<f64> {
    nonnegative(name, sigma)?;
    if sigma > MAX_NOISE {
        return Err(EvsError::invalid(
            name,
            sigma,
            "must be <= f64::MAX / 64 (≈ 2.8e306): the noise σ z would overflow the reading",
        ));
    }
    Ok(sigma)
}
use nalgebra::{Point2, Vector2};

/// A pinhole camera: focal length `f` in mm, `pixels_per_mm` on the sensor, additive Gaussian
/// pixel noise, optional rounding to whole pixels, a horizontal field of view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// True focal length, mm (the paper: 5 mm).
    pub focal_mm: f64,
    /// Pixel density, px/mm (the paper: 120 px/mm).
    pub pixels_per_mm: f64,
    /// Standard deviation of the pixel noise, px.
    pub pixel_noise: f64,
    /// Round the reading to whole pixels.
    pub quantize: bool,
    /// Full horizontal field of view, rad, in (0, π); `None`: no limit but `x > 0`.
    pub fov: Option<f64>,
    /// The camera's optical centre in the body frame, m.
    pub offset: Vector2<f64>,
}

impl Default for Camera {
    fn default() -> Self {
        Camera {
            focal_mm: 5.0,
            pixels_per_mm: 120.0,
            pixel_noise: 0.0,
            quantize: false,
            fov: None,
            offset: Vector2::zeros(),
        }
    }
}

impl Camera {
    pub fn validate(&self) -> Result<()> {
        normal("camera.focal_mm", self.focal_mm)?;
        normal("camera.pixels_per_mm", self.pixels_per_mm)?;
        // The reading is f_px · y / x: the product must be a normal float as well.
        normal("camera.focal_mm * camera.pixels_per_mm", self.focal_px())?;
        noise("camera.pixel_noise", self.pixel_noise)?;
        if let Some(fov) = self.fov
            && !(fov > 0.0 && fov < std::f64::consts::PI)
        {
            return Err(EvsError::invalid(
                "camera.fov",
                fov,
                "must lie in (0, π) rad",
            ));
        }
        finite("camera.offset[0]", self.offset.x)?;
        finite("camera.offset[1]", self.offset.y)?;
        Ok(())
    }

    /// Focal length in pixels, `f · pixels_per_mm`.
    pub fn focal_px(&self) -> f64 {
        self.focal_mm * self.pixels_per_mm
    }

    /// The noiseless pixel column `f_px · y_c / x_c` of a body-frame point (`p_c = p − offset`),
    /// or `None` if it is behind the camera or outside the field of view.
    pub fn ideal_pixel(&self, p: &Point2<f64>) -> Option<f64> {
        let (x, y) = (p.x - self.offset.x, p.y - self.offset.y);
        if !(x > 0.0) || self.fov.is_some_and(|fov| y.atan2(x).abs() > 0.5 * fov) {
            return None;
        }
        Some(self.focal_px() * y / x)
    }

    /// A reading: the ideal column plus `pixel_noise · z` (z standard normal), rounded if
    /// `quantize`. Zero noise adds exactly nothing.
    pub fn read(&self, p: &Point2<f64>, z: f64) -> Option<f64> {
        let u = self.ideal_pixel(p)? + self.pixel_noise * z;
        Some(if self.quantize { u.round() } else { u })
    }
}

/// A ring of narrow-beam sonar transducers centred on the body origin (paper §2.2, Fig. 2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sonar {
    /// True speed of sound, m/s.
    pub speed_of_sound: f64,
    /// True ring radius `r`, m: a transducer measures `l = δ − r`, valid only for `l ≥ r`.
    pub ring_radius: f64,
    /// Transducers in the ring, equally spaced from the optical axis; 0 = one ideal
    /// omnidirectional sensor (no beam gating).
    pub transducers: u32,
    /// Full beam width `ϕ` of each transducer, rad (the paper: < 25°).
    pub beam_width: f64,
    /// Standard deviation of the noise on `l`, m.
    pub range_noise: f64,
    /// Quantization step of `l`, m; 0 = none.
    pub range_resolution: f64,
    /// No echo beyond this range `δ`, m.
    pub max_range: f64,
}

impl Default for Sonar {
    fn default() -> Self {
        Sonar {
            speed_of_sound: 343.0,
            ring_radius: 0.0,
            transducers: 0,
            beam_width: 25f64.to_radians(),
            range_noise: 0.0,
            range_resolution: 0.0,
            max_range: f64::INFINITY,
        }
    }
}

impl Sonar {
    pub fn validate(&self) -> Result<()> {
        normal("sonar.speed_of_sound", self.speed_of_sound)?;
        nonnegative("sonar.ring_radius", self.ring_radius)?;
        if !(self.beam_width > 0.0 && self.beam_width <= std::f64::consts::TAU) {
            return Err(EvsError::invalid(
                "sonar.beam_width",
                self.beam_width,
                "must lie in (0, 2π] rad",
            ));
        }
        noise("sonar.range_noise", self.range_noise)?;
        if self.range_resolution != 0.0 {
            normal("sonar.range_resolution", self.range_resolution).map_err(|_| {
                EvsError::invalid(
                    "sonar.range_resolution",
                    self.range_resolution,
                    "must be 0 (no quantization) or finite and >= 2.2250738585072014e-308 (a \
                     normal float: l / range_resolution overflows for a subnormal step)",
                )
            })?;
        }
        if !(self.max_range > 0.0) {
            return Err(EvsError::invalid(
                "sonar.max_range",
                self.max_range,
                "must be > 0 (inf for no limit)",
            ));
        }
        Ok(())
    }

    /// Whether the bearing `φ` (rad, from the optical axis) falls inside some beam.
    pub fn in_beam(&self, phi: f64) -> bool {
        if self.transducers == 0 {
            return true;
        }
        let spacing = std::f64::consts::TAU / self.transducers as f64;
        // Angle to the nearest transducer axis β_j = j · spacing.
        let off = phi - (phi / spacing).round() * spacing;
        off.abs() <= 0.5 * self.beam_width
    }

    /// A time of flight `t = 2 l / c` (eq. 2) for the body-frame target `p`, with
    /// `l = δ − r + range_noise · z` quantized to `range_resolution`; `None` when there is no
    /// valid echo (outside every beam, beyond `max_range`, or `l < r`). A step finer than
    /// `l`'s own resolution (`|l| / step ≥ 2⁵²`, where every float is already a whole number
    /// of steps) leaves `l` as it is.
    pub fn read(&self, p: &Point2<f64>, z: f64) -> Option<f64> {
        let delta = (p.x * p.x + p.y * p.y).sqrt();
        let l_true = delta - self.ring_radius;
        // Without transducers every bearing is in the beam: no `atan2` (a libm call).
        if !(l_true >= self.ring_radius)
            || delta > self.max_range
            || (self.transducers != 0 && !self.in_beam(p.y.atan2(p.x)))
        {
            return None;
        }
        let mut l = l_true + self.range_noise * z;
        if self.range_resolution > 0.0 {
            let steps = l / self.range_resolution;
            if steps.abs() < 4503599627370496.0 {
                l = steps.round() * self.range_resolution;
            }
        }
        Some(2.0 * l / self.speed_of_sound)
    }
}

/// What the controller believes about its sensors. `None` fields mean "the truth".
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Calibration {
    pub focal_mm: Option<f64>,
    pub speed_of_sound: Option<f64>,
    pub ring_radius: Option<f64>,
    /// The camera offset the controller assumes (default: the paper's collocated camera, 0).
    pub camera_offset: Option<Vector2<f64>>,
}

impl Calibration {
    /// The focal length in pixels the controller believes `camera` has.
    pub fn focal_px(&self, camera: &Camera) -> f64 {
        self.focal_mm.unwrap_or(camera.focal_mm) * camera.pixels_per_mm
    }

    pub fn validate(&self) -> Result<()> {
        if let Some(f) = self.focal_mm {
            normal("calibration.focal_mm", f)?;
        }
        if let Some(c) = self.speed_of_sound {
            normal("calibration.speed_of_sound", c)?;
        }
        if let Some(r) = self.ring_radius {
            nonnegative("calibration.ring_radius", r)?;
        }
        if let Some(o) = self.camera_offset {
            finite("calibration.camera_offset[0]", o.x)?;
            finite("calibration.camera_offset[1]", o.y)?;
        }
        Ok(())
    }
}

/// The controller's view of a pair of readings: the features `ŝ = [γ̂, δ̂]` at the body
/// origin, in the units of the law's focal length `λ`.
///
/// `δ̂ = ĉ t / 2 + r̂` (eqs. 2, 3) with the estimated speed of sound and ring radius.
/// `γ_c = λ u / f̂_px` is the bearing seen from the camera; with an estimated camera offset
/// `ĉ_o ≠ 0` the controller intersects that ray with the circle `|p| = δ̂` to place the
/// target, `p̂ = ĉ_o + t (λ, γ_c)/η`, and reports `γ̂ = λ p̂_y / p̂_x`. With `ĉ_o = 0` that
/// is `γ_c` itself.
pub fn controller_features(
    pixel: f64,
    tof: f64,
    lambda: f64,
    camera: &Camera,
    sonar: &Sonar,
    cal: &Calibration,
) -> Option<Vector2<f64>> {
    let focal_px = cal.focal_px(camera);
    let c = cal.speed_of_sound.unwrap_or(sonar.speed_of_sound);
    let r = cal.ring_radius.unwrap_or(sonar.ring_radius);
    let delta = c * tof / 2.0 + r;
    let gamma_c = lambda * pixel / focal_px;
    let offset = cal.camera_offset.unwrap_or_else(Vector2::zeros);
    if offset == Vector2::zeros() {
        return Some(Vector2::new(gamma_c, delta));
    }
    // |o + t d| = δ for the unit ray d: t² + 2 t (o·d) + |o|² − δ² = 0, the forward root.
    let eta = (gamma_c * gamma_c + lambda * lambda).sqrt();
    let d = Vector2::new(lambda / eta, gamma_c / eta);
    let b = offset.dot(&d);
    let disc = b * b - offset.norm_squared() + delta * delta;
    if !(disc >= 0.0) {
        return None;
    }
    let t = -b + disc.sqrt();
    let p = offset + d * t;
    if !(p.x > 0.0) {
        return None;
    }
    Some(Vector2::new(lambda * p.y / p.x, delta))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_of_flight_arithmetic_is_exact() {
        // l = c t / 2 (eq. 2), δ = l + r (eq. 3): with the true calibration the controller
        // recovers δ; a wrong speed of sound scales l, a wrong ring radius shifts δ.
        let sonar = Sonar {
            speed_of_sound: 340.0,
            ring_radius: 0.2,
            ..Sonar::default()
        };
        let p = Point2::new(3.0, 4.0); // δ = 5
        let t = sonar.read(&p, 0.0).unwrap();
        assert_eq!(t, 2.0 * (5.0 - 0.2) / 340.0);
        let cam = Camera::default();
        let s = controller_features(0.0, t, 1.0, &cam, &sonar, &Calibration::default()).unwrap();
        assert!((s[1] - 5.0).abs() < 1e-15);
        let cal = Calibration {
            speed_of_sound: Some(357.0),
            ring_radius: Some(0.25),
            ..Default::default()
        };
        let s = controller_features(0.0, t, 1.0, &cam, &sonar, &cal).unwrap();
        assert!((s[1] - (357.0 / 340.0 * 4.8 + 0.25)).abs() < 1e-14);
    }

    #[test]
    fn sonar_validity_beams_and_range() {
        let sonar = Sonar {
            ring_radius: 0.3,
            transducers: 8,
            beam_width: 20f64.to_radians(),
            max_range: 6.0,
            ..Sonar::default()
        };
        assert!(sonar.read(&Point2::new(0.5, 0.0), 0.0).is_none()); // l = 0.2 < r
        assert!(sonar.read(&Point2::new(0.6, 0.0), 0.0).is_some()); // l = r
        assert!(sonar.read(&Point2::new(6.5, 0.0), 0.0).is_none()); // beyond max range
        let at = |deg: f64| Point2::new(3.0 * deg.to_radians().cos(), 3.0 * deg.to_radians().sin());
        assert!(sonar.read(&at(9.9), 0.0).is_some()); // inside the 0° beam (±10°)
        assert!(sonar.read(&at(10.1), 0.0).is_none()); // between beams (next at 45°)
        assert!(sonar.read(&at(45.0 - 9.9), 0.0).is_some());
        assert!(sonar.read(&at(-135.0), 0.0).is_some());
    }

    #[test]
    fn range_quantization_steps() {
        let sonar = Sonar {
            range_resolution: 0.01,
            ..Sonar::default()
        };
        let t = sonar.read(&Point2::new(2.0, 0.0044), 0.0).unwrap(); // δ = 2.0000048…
        assert_eq!(t * sonar.speed_of_sound / 2.0, 2.0);
        let t = sonar.read(&Point2::new(2.0, 0.0), 0.7).unwrap(); // noise 0.7 σ = 0: exact
        assert_eq!(t, 4.0 / 343.0);
    }

    #[test]
    fn scales_that_overflow_the_model_are_refused() {
        // A subnormal step: l / step overflowed, and the run measured an infinite range.
        let sonar = |f: fn(&mut Sonar)| {
            let mut s = Sonar::default();
            f(&mut s);
            s.validate()
        };
        let named = |r: Result<()>, name: &str, value: &str| {
            let e = r.unwrap_err().to_string();
            assert!(e.starts_with(&format!("invalid {name} = {value}:")), "{e}");
        };
        named(
            sonar(|s| s.range_resolution = 2.2e-311),
            "sonar.range_resolution",
            "2.2e-311",
        );
        named(
            sonar(|s| s.range_resolution = -0.01),
            "sonar.range_resolution",
            "-0.01",
        );
        named(
            sonar(|s| s.speed_of_sound = 5e-324),
            "sonar.speed_of_sound",
            "5e-324",
        );
        named(
            sonar(|s| s.range_noise = 1e308),
            "sonar.range_noise",
            "1e308",
        );
        assert!(sonar(|s| s.range_resolution = 0.0).is_ok());
        assert!(sonar(|s| s.range_resolution = f64::MIN_POSITIVE).is_ok());
        assert!(sonar(|s| s.range_noise = MAX_NOISE).is_ok());
        let camera = |f: fn(&mut Camera)| {
            let mut c = Camera::default();
            f(&mut c);
            c.validate()
        };
        named(camera(|c| c.focal_mm = 5e-324), "camera.focal_mm", "5e-324");
        named(
            camera(|c| c.pixels_per_mm = 1e-310),
            "camera.pixels_per_mm",
            "1e-310",
        );
        named(
            camera(|c| (c.focal_mm, c.pixels_per_mm) = (1e200, 1e200)),
            "camera.focal_mm * camera.pixels_per_mm",
            "inf",
        );
        named(
            camera(|c| (c.focal_mm, c.pixels_per_mm) = (1e-200, 1e-200)),
            "camera.focal_mm * camera.pixels_per_mm",
            "0.0",
        );
        named(
            camera(|c| c.pixel_noise = 1e308),
            "camera.pixel_noise",
            "1e308",
        );
        let cal = Calibration {
            speed_of_sound: Some(1e-320),
            ..Default::default()
        };
        named(cal.validate(), "calibration.speed_of_sound", "1e-320");
    }

    #[test]
    fn the_finest_steps_read_finite_ranges() {
        // The smallest normal step, at ranges up to 1e150 m: l / step overflows from l ≈ 4 m
        // on; the reading is then l itself (already a whole number of steps).
        let sonar = Sonar {
            range_resolution: f64::MIN_POSITIVE,
            ..Sonar::default()
        };
        for x in [1e-100, 1e-3, 1.0, 5.0, 1e150] {
            let t = sonar.read(&Point2::new(x, 0.0), 0.0).unwrap();
            assert_eq!(t, 2.0 * x / 343.0, "{x}");
        }
        // A coarse step still quantizes: 2.0000048 m on a 1 cm grid reads 2 m.
        let coarse = Sonar {
            range_resolution: 0.01,
            ..Sonar::default()
        };
        let t = coarse.read(&Point2::new(2.0, 0.0044), 0.0).unwrap();
        assert_eq!(t * 343.0 / 2.0, 2.0);
    }

    #[test]
    fn camera_pixels_field_of_view_and_quantization() {
        let cam = Camera {
            fov: Some(60f64.to_radians()),
            quantize: true,
            pixel_noise: 2.0,
            ..Camera::default()
        };
        // The paper's figure scaling: 5 mm · 120 px/mm = 600 px per unit of y/x.
        assert_eq!(cam.ideal_pixel(&Point2::new(6.0, 3.0)), Some(300.0));
        assert_eq!(cam.read(&Point2::new(6.0, 3.0), 0.3), Some(301.0)); // 300.6 rounds up
        assert_eq!(cam.read(&Point2::new(6.0, 3.0), -0.2), Some(300.0)); // 299.6
        assert!(cam.ideal_pixel(&Point2::new(1.0, 0.577)).is_some()); // 29.98°
        assert!(cam.ideal_pixel(&Point2::new(1.0, 0.578)).is_none()); // 30.02°
        assert!(cam.ideal_pixel(&Point2::new(-1.0, 0.0)).is_none());
    }

    #[test]
    fn known_offset_is_compensated_exactly() {
        // A camera 0.3 m ahead and 0.1 m left of the sonar: the controller that knows it
        // recovers the body-origin bearing; the one that assumes the paper's collocated
        // camera does not.
        let cam = Camera {
            offset: Vector2::new(0.3, 0.1),
            ..Camera::default()
        };
        let sonar = Sonar::default();
        let p = Point2::new(4.0, 1.5);
        let (u, t) = (cam.read(&p, 0.0).unwrap(), sonar.read(&p, 0.0).unwrap());
        let known = Calibration {
            camera_offset: Some(cam.offset),
            ..Default::default()
        };
        let s = controller_features(u, t, 1.0, &cam, &sonar, &known).unwrap();
        assert!(
            (s[0] - 1.5 / 4.0).abs() < 1e-12 && (s[1] - p.coords.norm()).abs() < 1e-12,
            "{s}"
        );
        let naive = controller_features(u, t, 1.0, &cam, &sonar, &Calibration::default()).unwrap();
        assert!((naive[0] - 1.4 / 3.7).abs() < 1e-12);
    }
}
