//! `evs._core.StackRealism`: the real loop of a stack (`evs_core::stack::real`), built from
//! the per-sensor dicts `evs.StackScenario` passes. Conversion only: every value is checked by
//! the core, whose messages name `sensors[i].measurement.*` / `sensors[i].calibration.*`.

use super::{PyEvsErr, PyStack};
use evs_core::EvsError;
use evs_core::realism::{Saturation, Timing};
use evs_core::sensors::Sonar;
use evs_core::stack::{
    CameraModel, LandmarkMotion, Measurement, Mount, RangeSensor, SensorCalibration, SensorRealism,
    StackActuator, StackRealism,
};
use nalgebra::Vector3;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// `d[key]` if present and not None.
fn get<'py>(d: &Bound<'py, PyDict>, key: &str) -> PyResult<Option<Bound<'py, PyAny>>> {
    Ok(d.get_item(key)?.filter(|v| !v.is_none()))
}

fn bad(name: String, value: impl std::fmt::Display, reason: &str) -> PyErr {
    PyEvsErr(EvsError::invalid_field(name, value.to_string(), reason)).into()
}

/// `d[key]` as `T`, or `default`; a value of the wrong type names `at.key`.
fn field<'py, T: FromPyObjectOwned<'py>>(
    d: &Bound<'py, PyDict>,
    at: &str,
    key: &str,
    default: T,
    what: &str,
) -> PyResult<T> {
    match get(d, key)? {
        None => Ok(default),
        Some(v) => v.extract::<T>().map_err(|_| {
            bad(
                format!("{at}.{key}"),
                v.repr().map_or(String::new(), |r| r.to_string()),
                what,
            )
        }),
    }
}

fn opt<'py, T: FromPyObjectOwned<'py>>(
    d: &Bound<'py, PyDict>,
    at: &str,
    key: &str,
    what: &str,
) -> PyResult<Option<T>> {
    match get(d, key)? {
        None => Ok(None),
        Some(v) => v.extract::<T>().map(Some).map_err(|_| {
            bad(
                format!("{at}.{key}"),
                v.repr().map_or(String::new(), |r| r.to_string()),
                what,
            )
        }),
    }
}

fn as_dict<'a, 'py>(v: &'a Bound<'py, PyAny>, at: &str) -> PyResult<&'a Bound<'py, PyDict>> {
    v.cast::<PyDict>().map_err(|_| {
        bad(
            at.to_string(),
            v.to_string(),
            "must be a dict of its fields",
        )
    })
}

const NUMBER: &str = "must be a real number";

/// The vision-only baseline from the dict of `evs.Baseline`'s fields.
fn vision_baseline(d: &Bound<'_, PyDict>) -> PyResult<evs_core::baseline::Baseline> {
    const TEXT: &str = "must be a string";
    let depth_from: String = field(d, "baseline", "depth_from", "size".into(), TEXT)?;
    let interaction: String = field(d, "baseline", "interaction", "current".into(), TEXT)?;
    Ok(crate::baseline_from(
        &depth_from,
        field(d, "baseline", "target_size", 0.5, NUMBER)?,
        opt(d, "baseline", "assumed_size", NUMBER)?,
        field(d, "baseline", "size_noise", 0.0, NUMBER)?,
        &interaction,
    )
    .map_err(PyEvsErr)?)
}

fn measurement(d: &Bound<'_, PyDict>, at: &str) -> PyResult<Measurement> {
    let kind: String = field(d, at, "kind", String::new(), "must be a string")?;
    Ok(match kind.as_str() {
        "camera" => {
            let offset: (f64, f64) = field(d, at, "offset", (0.0, 0.0), "must be (x, y)")?;
            if offset != (0.0, 0.0) {
                return Err(bad(
                    format!("{at}.offset"),
                    format!("{offset:?}"),
                    "a stack camera sits at its sensor's mount: give the position as the \
                     sensor's mount",
                ));
            }
            let fov = match get(d, "fov")? {
                None => [None, None],
                Some(v) => match v.extract::<f64>() {
                    Ok(f) => [Some(f), None],
                    Err(_) => {
                        let (a, b): (f64, f64) = v.extract().map_err(|_| {
                            bad(
                                format!("{at}.fov"),
                                v.to_string(),
                                "must be a number or a pair",
                            )
                        })?;
                        [Some(a), Some(b)]
                    }
                },
            };
            let pp: (f64, f64) = field(d, at, "principal_point", (0.0, 0.0), "must be (u, v)")?;
            let c = CameraModel::default();
            Measurement::Camera(CameraModel {
                focal_mm: field(d, at, "focal_mm", c.focal_mm, NUMBER)?,
                pixels_per_mm: field(d, at, "pixels_per_mm", c.pixels_per_mm, NUMBER)?,
                pixel_noise: field(d, at, "pixel_noise", c.pixel_noise, NUMBER)?,
                quantize: field(d, at, "quantize", false, "must be True or False")?,
                principal_point: [pp.0, pp.1],
                fov,
            })
        }
        "sonar" => {
            let s = Sonar::default();
            Measurement::Sonar(Sonar {
                speed_of_sound: field(d, at, "speed_of_sound", s.speed_of_sound, NUMBER)?,
                ring_radius: field(d, at, "ring_radius", s.ring_radius, NUMBER)?,
                transducers: field(d, at, "transducers", s.transducers, "must be an integer")?,
                beam_width: field(d, at, "beam_width", s.beam_width, NUMBER)?,
                range_noise: field(d, at, "range_noise", s.range_noise, NUMBER)?,
                range_resolution: field(d, at, "range_resolution", s.range_resolution, NUMBER)?,
                max_range: field(d, at, "max_range", s.max_range, NUMBER)?,
            })
        }
        "range_sensor" => {
            let r = RangeSensor::default();
            Measurement::Range(RangeSensor {
                noise: field(d, at, "noise", r.noise, NUMBER)?,
                resolution: field(d, at, "resolution", r.resolution, NUMBER)?,
                max_range: field(d, at, "max_range", r.max_range, NUMBER)?,
            })
        }
        other => {
            return Err(bad(
                format!("{at}.kind"),
                other,
                "must be \"camera\", \"sonar\" or \"range_sensor\"",
            ));
        }
    })
}

fn calibration(
    d: &Bound<'_, PyDict>,
    at: &str,
    space: evs_core::stack::Space,
) -> PyResult<SensorCalibration> {
    if let Some(v) = get(d, "camera_offset")? {
        return Err(bad(
            format!("{at}.camera_offset"),
            v.to_string(),
            "a stack sensor's believed position is its calibration.mount",
        ));
    }
    let mount = match opt::<Vec<f64>>(d, at, "mount", "must be a pose vector")? {
        None => None,
        Some(v) => {
            let expected = space.pose_dim();
            if v.len() != expected {
                let other = if v.len() == 3 {
                    "a planar"
                } else if v.len() == 6 {
                    "a spatial"
                } else {
                    "no"
                };
                return Err(bad(
                    format!("{at}.mount"),
                    format!("{v:?}"),
                    &format!(
                        "is {other} pose vector; the robot is {} (a mount of {expected} values)",
                        space.name()
                    ),
                ));
            }
            Some(
                Mount::from_vector(space, &v)
                    .map_err(|e| bad(format!("{at}.mount"), format!("{v:?}"), &e.to_string()))?,
            )
        }
    };
    let pp: Option<(f64, f64)> = opt(d, at, "principal_point", "must be (u, v)")?;
    Ok(SensorCalibration {
        focal_mm: opt(d, at, "focal_mm", NUMBER)?,
        principal_point: pp.map(|(u, v)| [u, v]),
        speed_of_sound: opt(d, at, "speed_of_sound", NUMBER)?,
        ring_radius: opt(d, at, "ring_radius", NUMBER)?,
        mount,
        depth: opt(d, at, "depth", NUMBER)?,
    })
}

/// A 2- or 3-vector (planar motions give 2; `z = 0`).
fn vector3(d: &Bound<'_, PyDict>, at: &str, key: &str) -> PyResult<Option<Vector3<f64>>> {
    match opt::<Vec<f64>>(d, at, key, "must be 2 or 3 real numbers")? {
        None => Ok(None),
        Some(v) if v.len() == 2 => Ok(Some(Vector3::new(v[0], v[1], 0.0))),
        Some(v) if v.len() == 3 => Ok(Some(Vector3::new(v[0], v[1], v[2]))),
        Some(v) => Err(bad(
            format!("{at}.{key}"),
            format!("{v:?}"),
            "must be 2 or 3 values",
        )),
    }
}

/// One landmark's motion from `evs.TargetMotion`'s fields.
fn motion(d: &Bound<'_, PyDict>, at: &str) -> PyResult<LandmarkMotion> {
    let kind: String = field(d, at, "kind", "static".to_string(), "must be a string")?;
    Ok(match kind.as_str() {
        "static" => LandmarkMotion::Static,
        "linear" => LandmarkMotion::Linear {
            velocity: vector3(d, at, "velocity")?.unwrap_or_else(Vector3::zeros),
        },
        "circular" => LandmarkMotion::Circular {
            center: vector3(d, at, "center")?,
            radius: field(d, at, "radius", 1.0, NUMBER)?,
            rate: field(d, at, "rate", 0.0, NUMBER)?,
            phase: field(d, at, "phase", 0.0, NUMBER)?,
        },
        other => {
            return Err(bad(
                format!("{at}.kind"),
                other,
                "must be \"static\", \"linear\" or \"circular\"",
            ));
        }
    })
}

/// The realism of a stack's loop (built by `evs.StackScenario`): per-sensor measurements and
/// calibrations, timing, actuator limits, the desired pose whose depths the controller
/// assumes where its readings do not fix them.
#[pyclass(name = "StackRealism", module = "evs._core", frozen)]
pub(crate) struct PyStackRealism {
    pub(crate) real: StackRealism,
    dt: f64,
}

impl PyStackRealism {
    /// The realism, if it was built for a plant step of `dt`.
    pub(crate) fn for_dt(&self, dt: f64) -> Result<&StackRealism, PyEvsErr> {
        if self.dt != dt {
            return Err(PyEvsErr(EvsError::invalid(
                "realism.dt",
                self.dt,
                format!("must equal the scenario's dt = {dt:?}"),
            )));
        }
        Ok(&self.real)
    }
}

#[pymethods]
impl PyStackRealism {
    #[new]
    #[pyo3(signature = (stack, *, dt, sensors, control_period = None, latency = 0,
        limits = None, saturation = "clamp", desired_pose = None, landmark_motion = None,
        feedforward = false, baseline = None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        stack: &Bound<'_, PyStack>,
        dt: f64,
        sensors: Vec<Bound<'_, PyAny>>,
        control_period: Option<f64>,
        latency: usize,
        limits: Option<Vec<f64>>,
        saturation: &str,
        desired_pose: Option<Vec<f64>>,
        landmark_motion: Option<Vec<Bound<'_, PyAny>>>,
        feedforward: bool,
        baseline: Option<Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let stack = &stack.get().0;
        evs_core::error::positive("dt", dt).map_err(PyEvsErr)?;
        let space = stack.space();
        let mut parts = Vec::with_capacity(sensors.len());
        for (i, s) in sensors.iter().enumerate() {
            let mut part = SensorRealism::default();
            if !s.is_none() {
                let d = as_dict(s, &format!("sensors[{i}]"))?;
                if let Some(m) = get(d, "measurement")? {
                    let at = format!("sensors[{i}].measurement");
                    part.measurement = measurement(as_dict(&m, &at)?, &at)?;
                }
                if let Some(c) = get(d, "calibration")? {
                    let at = format!("sensors[{i}].calibration");
                    part.calibration = calibration(as_dict(&c, &at)?, &at, space)?;
                }
            }
            parts.push(part);
        }
        let mode = match saturation {
            "clamp" => Saturation::Clamp,
            "scale" => Saturation::Scale,
            other => {
                return Err(PyEvsErr(EvsError::invalid(
                    "actuator.mode",
                    other,
                    "must be \"clamp\" or \"scale\"",
                ))
                .into());
            }
        };
        let timing = match control_period {
            Some(p) => Timing::from_period(p, dt, latency).map_err(PyEvsErr)?,
            None => Timing {
                steps_per_sample: 1,
                latency,
            },
        };
        let real = StackRealism {
            sensors: parts,
            timing: Some(timing),
            actuator: StackActuator {
                limits: limits.unwrap_or_default(),
                mode,
            },
            desired_pose,
            landmark_motion: landmark_motion
                .unwrap_or_default()
                .iter()
                .enumerate()
                .map(|(i, m)| {
                    let at = format!("landmark_motion[{i}]");
                    motion(as_dict(m, &at)?, &at)
                })
                .collect::<PyResult<_>>()?,
            feedforward,
            baseline: baseline
                .map(|b| vision_baseline(as_dict(&b, "baseline")?))
                .transpose()?,
        };
        real.validate(stack).map_err(PyEvsErr)?;
        Ok(PyStackRealism { real, dt })
    }

    /// Raises the error `simulate` would for this realism on `scenario` (its dt, its stack,
    /// and what depends on its controller: the baseline's goal and law).
    fn validate_for(&self, scenario: &Bound<'_, super::PyStackScenario>) -> PyResult<()> {
        let sc = &scenario.get().0;
        self.for_dt(sc.dt)?.validate_for(sc).map_err(PyEvsErr)?;
        Ok(())
    }
}
