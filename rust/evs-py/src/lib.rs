//! `evs._core`: the pyo3 face of `evs-core`. Converts arrays, releases the GIL around
//! simulation work and maps `EvsError` onto the `evs.errors` hierarchy. No mathematics here.

use evs_core::controller::{Controller, Gain, Law};
use evs_core::safe::SafeSet;
use evs_core::{EvsError, Scenario, feature, jacobian, landmark, simulation};
use nalgebra::{Matrix2, Point2, Vector2, Vector3};
use numpy::{
    PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

mod stack;

/// Newtype so `?` turns core errors into the matching `evs.errors` exception.
struct PyEvsErr(EvsError);

impl From<EvsError> for PyEvsErr {
    fn from(e: EvsError) -> Self {
        PyEvsErr(e)
    }
}

impl From<PyEvsErr> for PyErr {
    fn from(PyEvsErr(e): PyEvsErr) -> PyErr {
        let class = match &e {
            EvsError::InvalidParameter { .. }
            | EvsError::InvalidField { .. }
            | EvsError::InvalidRows { .. } => "InvalidParameterError",
            EvsError::Shape { .. } => "ShapeError",
            EvsError::OutOfDomain(_) => "OutOfDomainError",
            EvsError::Cancelled => "CancelledError",
        };
        py_error(class, e.to_string())
    }
}

/// An instance of `evs.errors.<class>` with message `msg`.
fn py_error(class: &str, msg: String) -> PyErr {
    Python::attach(|py| {
        match py
            .import("evs.errors")
            .and_then(|m| m.getattr(class))
            .and_then(|c| c.call1((msg.clone(),)))
        {
            Ok(exc) => PyErr::from_value(exc),
            Err(_) => PyRuntimeError::new_err(msg),
        }
    })
}

/// The core's error `e` about a field of the entry at `path` (such as `sensors[2]`), its name
/// prefixed by the path: `invalid sensors[2].mount = ...`.
fn within(path: &str, e: EvsError) -> PyErr {
    match e {
        EvsError::InvalidParameter {
            name,
            value,
            reason,
        } => PyEvsErr(EvsError::InvalidField {
            name: format!("{path}.{name}"),
            value,
            reason,
        })
        .into(),
        EvsError::Shape {
            name,
            got,
            expected,
        } => py_error(
            "ShapeError",
            format!("{path}.{name}: got {got}, expected {expected}"),
        ),
        other => PyEvsErr(other).into(),
    }
}

type EvsResult<T> = Result<T, PyEvsErr>;

/// Runs above this many steps take the interruptible path of [`run_interruptible`]; shorter
/// ones (the paper's run is 2000 steps, 0.3 ms) run on the calling thread, sparing the
/// thread spawn, and finish well within a Ctrl-C's patience.
const INTERRUPTIBLE_STEPS: usize = 100_000;

/// How long the calling thread waits, with the GIL released, between signal checks.
const SIGNAL_SLICE: std::time::Duration = std::time::Duration::from_millis(50);

/// Runs the core call `f` on a scoped thread while the calling thread waits with the GIL
/// released and runs Python's signal handlers (`py.check_signals()`) every [`SIGNAL_SLICE`].
/// If a handler raises (Ctrl-C: `KeyboardInterrupt`), the flag `f` polls is set, `f` is
/// joined (its early `Cancelled` result dropped) and the handler's exception is returned.
fn run_interruptible<T, F>(py: Python<'_>, f: F) -> PyResult<T>
where
    T: Send,
    F: FnOnce(&AtomicBool) -> T + Send,
{
    let cancel = AtomicBool::new(false);
    std::thread::scope(|s| {
        let (tx, mut rx) = std::sync::mpsc::sync_channel(1);
        let flag = &cancel;
        let worker = s.spawn(move || {
            // A closed receiver (the caller gave up) is no error here.
            let _ = tx.send(f(flag));
        });
        loop {
            // The receiver is `Send` but not `Sync`: it goes into the detached wait and back.
            let got;
            (rx, got) = py.detach(move || {
                let got = rx.recv_timeout(SIGNAL_SLICE);
                (rx, got)
            });
            match got {
                Ok(v) => {
                    // The worker has sent its result: it is returning, not panicking.
                    let _ = py.detach(|| worker.join());
                    return Ok(v);
                }
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                    if let Err(e) = py.check_signals() {
                        cancel.store(true, Ordering::Relaxed);
                        // Unwinds a panic of `f`, as the scope would.
                        if let Err(p) = py.detach(|| worker.join()) {
                            std::panic::resume_unwind(p);
                        }
                        return Err(e);
                    }
                }
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                    // `f` panicked before sending: carry its panic to this thread.
                    match py.detach(|| worker.join()) {
                        Err(p) => std::panic::resume_unwind(p),
                        Ok(()) => unreachable!("the worker sends before it returns"),
                    }
                }
            }
        }
    })
}

fn shape_err(name: &'static str, got: &[usize], expected: &str) -> PyEvsErr {
    PyEvsErr(EvsError::Shape {
        name,
        got: format!("{got:?}"),
        expected: expected.into(),
    })
}

fn vec2(name: &'static str, a: &PyReadonlyArray1<'_, f64>) -> EvsResult<Vector2<f64>> {
    match a.as_slice() {
        Ok(&[x, y]) => Ok(Vector2::new(x, y)),
        _ => Err(shape_err(name, a.shape(), "(2,)")),
    }
}

/// Any array-like of 2 real numbers (a tuple, a list, an integer or strided array) as a
/// vector: a `ShapeError` naming it for another shape, an `InvalidParameterError` for values
/// that are not numbers. Non-finite entries pass (the maps say what they give for them).
fn vec2_like(name: &'static str, a: &Bound<'_, PyAny>) -> EvsResult<Vector2<f64>> {
    let arr = a
        .extract::<numpy::PyArrayLikeDyn<'_, f64, numpy::AllowTypeChange>>()
        .map_err(|_| {
            let shown = a
                .repr()
                .map(|r| r.to_string())
                .unwrap_or_else(|_| a.get_type().to_string());
            PyEvsErr(EvsError::invalid(name, shown, "must be 2 real numbers"))
        })?;
    let v = arr.as_array();
    match v.shape() {
        [2] => Ok(Vector2::new(v[[0]], v[[1]])),
        other => Err(shape_err(name, other, "(2,)")),
    }
}

fn vec3(name: &'static str, a: &PyReadonlyArray1<'_, f64>) -> EvsResult<Vector3<f64>> {
    match a.as_slice() {
        Ok(&[x, y, z]) => Ok(Vector3::new(x, y, z)),
        _ => Err(shape_err(name, a.shape(), "(3,)")),
    }
}

fn mat2(name: &'static str, a: &PyReadonlyArray2<'_, f64>) -> EvsResult<Matrix2<f64>> {
    if a.shape() != [2, 2] {
        return Err(shape_err(name, a.shape(), "(2, 2)"));
    }
    let v = a.as_array();
    Ok(Matrix2::new(v[[0, 0]], v[[0, 1]], v[[1, 0]], v[[1, 1]]))
}

/// A map's result as an array, or an `OutOfDomainError` if finite inputs overflowed.
fn finite_out<'py, const R: usize, const C: usize>(
    py: Python<'py>,
    what: &str,
    m: &nalgebra::SMatrix<f64, R, C>,
) -> EvsResult<Bound<'py, PyAny>> {
    if !m.iter().all(|v| v.is_finite()) {
        return Err(EvsError::OutOfDomain(format!(
            "{what} overflows at this input (result {:?})",
            m.as_slice()
        ))
        .into());
    }
    Ok(if C == 1 {
        PyArray1::from_slice(py, m.as_slice()).into_any()
    } else {
        let rows: Vec<Vec<f64>> = (0..R)
            .map(|i| (0..C).map(|j| m[(i, j)]).collect())
            .collect();
        PyArray2::from_vec2(py, &rows)
            .expect("rectangular by construction")
            .into_any()
    })
}

fn rows_out<'py>(
    py: Python<'py>,
    flat: Vec<f64>,
    cols: usize,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let n = flat.len() / cols;
    PyArray1::from_vec(py, flat).reshape([n, cols])
}

/// The controller of `law` ("evs": proportional; "barrier": the safe law of `evs_core::safe`
/// with the safe set of `barrier_fov` and `barrier_min_range`).
fn controller_of(
    focal_length: f64,
    gain: &PyReadonlyArray2<'_, f64>,
    desired: &PyReadonlyArray1<'_, f64>,
    law: &str,
    barrier_fov: Option<f64>,
    barrier_min_range: f64,
) -> EvsResult<Controller> {
    let c = Controller::new(
        focal_length,
        Gain::new(mat2("gain", gain)?)?,
        vec2("desired", desired)?,
    )?;
    match law {
        "evs" => Ok(c),
        "barrier" => Ok(c.with_barrier(SafeSet::from_fov(
            barrier_fov,
            focal_length,
            barrier_min_range,
        )?)?),
        other => Err(EvsError::invalid("law", other, "must be \"evs\" or \"barrier\"").into()),
    }
}

/// A validated scenario of the core (built by `evs.Scenario`).
#[pyclass(name = "Scenario", module = "evs._core", frozen)]
struct PyScenario(Scenario);

#[pymethods]
impl PyScenario {
    #[new]
    #[pyo3(signature = (target, initial_pose, focal_length, desired, gain, dt, duration, tolerance,
        min_range, *, law = "evs", barrier_fov = None, barrier_min_range = 0.0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        target: PyReadonlyArray1<'_, f64>,
        initial_pose: PyReadonlyArray1<'_, f64>,
        focal_length: f64,
        desired: PyReadonlyArray1<'_, f64>,
        gain: PyReadonlyArray2<'_, f64>,
        dt: f64,
        duration: f64,
        tolerance: f64,
        min_range: f64,
        law: &str,
        barrier_fov: Option<f64>,
        barrier_min_range: f64,
    ) -> EvsResult<Self> {
        let controller = controller_of(
            focal_length,
            &gain,
            &desired,
            law,
            barrier_fov,
            barrier_min_range,
        )?;
        let target = Point2::from(vec2("target", &target)?);
        let pose = vec3("initial_pose", &initial_pose)?;
        Ok(PyScenario(Scenario::new(
            target, pose, controller, dt, duration, tolerance, min_range,
        )?))
    }

    #[getter]
    fn steps(&self) -> usize {
        self.0.steps
    }

    /// The barrier law of this scenario's controller, None for the proportional law.
    #[getter]
    fn barrier_law(&self) -> Option<PyBarrierLaw> {
        match self.0.controller.law() {
            Law::Proportional => None,
            Law::Barrier(b) => Some(PyBarrierLaw(*b, self.0.controller)),
        }
    }
}

/// The barrier law's maps (`evs_core::safe::BarrierLaw`), for tests and plots: ψ, Dψ, the
/// safe set, the feature rate of the controller it came with.
#[pyclass(name = "BarrierLaw", module = "evs._core", frozen)]
struct PyBarrierLaw(evs_core::safe::BarrierLaw, Controller);

#[pymethods]
impl PyBarrierLaw {
    /// γ_b, in the unit of λ (inf: no bound).
    #[getter]
    fn bearing_bound(&self) -> f64 {
        self.0.set().bearing_bound()
    }
    /// δ_min, m.
    #[getter]
    fn min_range(&self) -> f64 {
        self.0.set().min_range()
    }
    /// s ∈ Ω (strictly).
    fn contains(&self, s: &Bound<'_, PyAny>) -> EvsResult<bool> {
        Ok(self.0.set().contains(&vec2_like("s", s)?))
    }
    /// ψ(s), (2,); NaN or inf outside Ω.
    fn psi<'py>(
        &self,
        py: Python<'py>,
        s: &Bound<'py, PyAny>,
    ) -> EvsResult<Bound<'py, PyArray1<f64>>> {
        Ok(PyArray1::from_slice(
            py,
            self.0.psi(&vec2_like("s", s)?).as_slice(),
        ))
    }
    /// ψ(s) − ψ(s*), (2,), the reading clamped into Ω.
    fn psi_error<'py>(
        &self,
        py: Python<'py>,
        s: &Bound<'py, PyAny>,
    ) -> EvsResult<Bound<'py, PyArray1<f64>>> {
        Ok(PyArray1::from_slice(
            py,
            self.0.psi_error(&vec2_like("s", s)?).as_slice(),
        ))
    }
    /// Dψ(s), (2, 2); `OutOfDomainError` outside Ω, where it means nothing.
    fn psi_jacobian<'py>(
        &self,
        py: Python<'py>,
        s: &Bound<'py, PyAny>,
    ) -> EvsResult<Bound<'py, PyAny>> {
        let s = vec2_like("s", s)?;
        let set = self.0.set();
        if !set.contains(&s) {
            return Err(EvsError::OutOfDomain(format!(
                "Dψ is defined inside the safe set Ω = {{|γ| < {:?}, δ > {:?}}} only, \
                 got s = [{:?}, {:?}]",
                set.bearing_bound(),
                set.min_range(),
                s[0],
                s[1]
            ))
            .into());
        }
        finite_out(py, "Dψ", &self.0.psi_jacobian(&s))
    }
    /// ṡ* = −Dψ(s)⁻¹ K (ψ(s) − ψ(s*)), (2,), with the scenario's K.
    fn feature_rate<'py>(
        &self,
        py: Python<'py>,
        s: &Bound<'py, PyAny>,
    ) -> EvsResult<Bound<'py, PyArray1<f64>>> {
        Ok(PyArray1::from_slice(
            py,
            self.1.feature_rate(&vec2_like("s", s)?).as_slice(),
        ))
    }
}

/// Real sensors, calibration, digital timing and actuator limits (built by `evs.Scenario`
/// from its `camera`, `sonar`, `calibration`, `timing`, `actuator` fields).
#[pyclass(name = "Realism", module = "evs._core", frozen)]
struct PyRealism {
    real: evs_core::realism::Realism,
    /// The plant step the timing was built for; it must be the scenario's. None: the parts
    /// alone, validated but bound to no plant step (the Python realism classes check
    /// themselves so), which no scenario accepts.
    dt: Option<f64>,
}

impl PyRealism {
    fn for_scenario(&self, sc: &Scenario) -> EvsResult<evs_core::realism::Realism> {
        if self.dt != Some(sc.dt) {
            return Err(EvsError::invalid(
                "realism.dt",
                self.dt.unwrap_or(f64::NAN),
                format!("must equal the scenario's dt = {:?}", sc.dt),
            )
            .into());
        }
        Ok(self.real)
    }
}

#[pymethods]
impl PyRealism {
    #[new]
    #[pyo3(signature = (*, dt = None, focal_mm = 5.0, pixels_per_mm = 120.0, pixel_noise = 0.0,
        quantize = false, fov = None, camera_offset = (0.0, 0.0), speed_of_sound = 343.0,
        ring_radius = 0.0, transducers = 0, beam_width = 25f64.to_radians(), range_noise = 0.0,
        range_resolution = 0.0, max_range = f64::INFINITY, est_focal_mm = None,
        est_speed_of_sound = None, est_ring_radius = None, est_camera_offset = None,
        control_period = None, latency = 0, v_max = f64::INFINITY, w_max = f64::INFINITY,
        saturation = "clamp", target_motion = "static", target_velocity = (0.0, 0.0),
        target_center = None, target_radius = 1.0, target_rate = 0.0, target_phase = 0.0,
        feedforward = false, law = "evs", baseline_depth_from = "size",
        baseline_target_size = 0.5, baseline_assumed_size = None, baseline_size_noise = 0.0,
        baseline_interaction = "current"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        dt: Option<f64>,
        focal_mm: f64,
        pixels_per_mm: f64,
        pixel_noise: f64,
        quantize: bool,
        fov: Option<f64>,
        camera_offset: (f64, f64),
        speed_of_sound: f64,
        ring_radius: f64,
        transducers: u32,
        beam_width: f64,
        range_noise: f64,
        range_resolution: f64,
        max_range: f64,
        est_focal_mm: Option<f64>,
        est_speed_of_sound: Option<f64>,
        est_ring_radius: Option<f64>,
        est_camera_offset: Option<(f64, f64)>,
        control_period: Option<f64>,
        latency: usize,
        v_max: f64,
        w_max: f64,
        saturation: &str,
        target_motion: &str,
        target_velocity: (f64, f64),
        target_center: Option<(f64, f64)>,
        target_radius: f64,
        target_rate: f64,
        target_phase: f64,
        feedforward: bool,
        law: &str,
        baseline_depth_from: &str,
        baseline_target_size: f64,
        baseline_assumed_size: Option<f64>,
        baseline_size_noise: f64,
        baseline_interaction: &str,
    ) -> EvsResult<Self> {
        let baseline = baseline_from(
            baseline_depth_from,
            baseline_target_size,
            baseline_assumed_size,
            baseline_size_noise,
            baseline_interaction,
        )?;
        let baseline = match law {
            "evs" => None,
            "ibvs" => Some(baseline),
            other => {
                return Err(EvsError::invalid("law", other, "must be \"evs\" or \"ibvs\"").into());
            }
        };
        use evs_core::realism::{Actuator, Realism, Saturation, TargetMotion, Timing};
        use evs_core::sensors::{Calibration, Camera, Sonar};
        let mode = match saturation {
            "clamp" => Saturation::Clamp,
            "scale" => Saturation::Scale,
            other => {
                return Err(EvsError::invalid(
                    "actuator.mode",
                    other,
                    "must be \"clamp\" or \"scale\"",
                )
                .into());
            }
        };
        let target = match target_motion {
            "static" => TargetMotion::Static,
            "linear" => TargetMotion::Linear {
                velocity: Vector2::new(target_velocity.0, target_velocity.1),
            },
            "circular" => TargetMotion::Circular {
                center: target_center.map(|(x, y)| Point2::new(x, y)),
                radius: target_radius,
                rate: target_rate,
                phase: target_phase,
            },
            other => {
                return Err(EvsError::invalid(
                    "target_motion.kind",
                    other,
                    "must be \"static\", \"linear\" or \"circular\"",
                )
                .into());
            }
        };
        if let Some(dt) = dt {
            evs_core::error::positive("dt", dt)?;
        }
        let timing = match (control_period, dt) {
            (Some(period), Some(dt)) => Some(Timing::from_period(period, dt, latency)?),
            (period, _) => {
                if let Some(period) = period {
                    Timing::check_period(period)?;
                }
                Some(Timing {
                    steps_per_sample: 1,
                    latency,
                })
            }
        };
        let real = Realism {
            camera: Camera {
                focal_mm,
                pixels_per_mm,
                pixel_noise,
                quantize,
                fov,
                offset: Vector2::new(camera_offset.0, camera_offset.1),
            },
            sonar: Sonar {
                speed_of_sound,
                ring_radius,
                transducers,
                beam_width,
                range_noise,
                range_resolution,
                max_range,
            },
            calibration: Calibration {
                focal_mm: est_focal_mm,
                speed_of_sound: est_speed_of_sound,
                ring_radius: est_ring_radius,
                camera_offset: est_camera_offset.map(|(x, y)| Vector2::new(x, y)),
            },
            timing,
            actuator: Actuator { v_max, w_max, mode },
            target,
            feedforward,
            baseline,
        };
        real.validate()?;
        Ok(PyRealism { real, dt })
    }

    /// The target's world positions `p_w(t)` (n, 2) at times `t` (n,) by the core's
    /// `TargetMotion::position`, for a scenario whose target (its position at `t = 0`, or the
    /// point a circle with an explicit centre starts from) is `target`.
    fn target_positions<'py>(
        &self,
        py: Python<'py>,
        t: PyReadonlyArray1<'py, f64>,
        target: (f64, f64),
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let p0 = Point2::new(target.0, target.1);
        let t = t.as_slice()?;
        let flat: Vec<f64> = t
            .iter()
            .flat_map(|&t| {
                let p = self.real.target.position(t, &p0);
                [p.x, p.y]
            })
            .collect();
        rows_out(py, flat, 2)
    }
}

/// Refuses a barrier's safe set as the core builds it (`SafeSet::from_fov`): a field of view
/// outside `(0, π)`, a minimum range below 0 or not finite; `None` fields are the defaults.
#[pyfunction]
#[pyo3(signature = (fov = None, min_range = None, method = None))]
fn check_barrier(fov: Option<f64>, min_range: Option<f64>, method: Option<&str>) -> PyResult<()> {
    SafeSet::from_fov(fov, 1.0, min_range.unwrap_or(0.0)).map_err(PyEvsErr)?;
    if let Some(m) = method {
        evs_core::stack::BarrierMethod::from_name(m).map_err(PyEvsErr)?;
    }
    Ok(())
}

/// `Ok` when [`simulate`] can record every `every`-th step of `sc`: at most
/// [`simulation::MAX_RECORDED_SAMPLES`] samples.
fn recording_fits(sc: &Scenario, every: usize) -> Result<(), EvsError> {
    if every == 0 {
        return Err(EvsError::invalid("every", 0, "must be >= 1"));
    }
    let samples = simulation::recorded_samples(sc, every);
    if samples > simulation::MAX_RECORDED_SAMPLES {
        return Err(EvsError::invalid(
            "every",
            every,
            format!(
                "{} steps would record {samples} samples (over {}); decimate with a larger every= \
                 (or use evs.sweep, which keeps no history)",
                sc.steps,
                simulation::MAX_RECORDED_SAMPLES
            ),
        ));
    }
    Ok(())
}

/// Raises what `simulate(scenario, every)` would raise for the size of its recording, without
/// running it: `evs.sweep` checks its `record=` before the first chunk.
#[pyfunction]
fn check_recording(scenario: &Bound<'_, PyScenario>, every: usize) -> PyResult<()> {
    Ok(recording_fits(&scenario.get().0, every).map_err(PyEvsErr)?)
}

/// Simulates one closed loop; returns a dict of arrays and the outcome.
#[pyfunction]
#[pyo3(signature = (scenario, every = 1, *, realism = None, seed = 0, index = 0))]
fn simulate<'py>(
    py: Python<'py>,
    scenario: &Bound<'py, PyScenario>,
    every: usize,
    realism: Option<&Bound<'py, PyRealism>>,
    seed: u64,
    index: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let sc = scenario.get().0;
    recording_fits(&sc, every).map_err(PyEvsErr)?;
    let real = realism.map(|r| r.get().for_scenario(&sc)).transpose()?;
    let run = |cancel: &AtomicBool| match &real {
        None => simulation::simulate_decimated_cancellable(&sc, every, cancel).map(|tr| (tr, None)),
        Some(real) => evs_core::realism::simulate_real_cancellable(
            &sc,
            real,
            &sc.controller,
            seed,
            index,
            every,
            cancel,
        )
        .map(|run| {
            (
                run.history.expect("recorded"),
                Some((run.measured, run.target_path)),
            )
        }),
    };
    let (tr, measured) = if sc.steps > INTERRUPTIBLE_STEPS {
        run_interruptible(py, run)?
    } else {
        py.detach(|| run(&AtomicBool::new(false)))
    }
    .map_err(PyEvsErr)?;
    let o = tr.outcome;
    let d = PyDict::new(py);
    if let Some((m, target_path)) = measured {
        d.set_item("measured", rows_out(py, m, 2)?)?;
        d.set_item("target_path", rows_out(py, target_path, 2)?)?;
    }
    d.set_item("t", PyArray1::from_vec(py, tr.t))?;
    d.set_item("pose", rows_out(py, tr.pose, 3)?)?;
    d.set_item("s", rows_out(py, tr.s, 2)?)?;
    d.set_item("u", rows_out(py, tr.u, 2)?)?;
    d.set_item("landmark", rows_out(py, tr.landmark, 2)?)?;
    d.set_item("status", o.status.name())?;
    d.set_item("convergence_time", o.convergence_time)?;
    d.set_item("path_length", o.path_length)?;
    d.set_item("min_range", o.min_range)?;
    d.set_item("max_abs_bearing", o.max_abs_bearing)?;
    d.set_item("samples", o.samples)?;
    d.set_item(
        "peak_input",
        PyArray1::from_slice(py, o.peak_input.as_slice()),
    )?;
    Ok(d)
}

#[pyfunction]
fn feature_map<'py>(
    py: Python<'py>,
    p: PyReadonlyArray1<'py, f64>,
    focal_length: f64,
) -> EvsResult<Bound<'py, PyAny>> {
    evs_core::error::positive("focal_length", focal_length)?;
    let p = vec2("p", &p)?;
    if !(p.x > 0.0 && p.y.is_finite() && p.x.is_finite()) {
        return Err(EvsError::OutOfDomain(format!(
            "h is defined for x > 0 (target in front of the camera), got p = [{}, {}]",
            p.x, p.y
        ))
        .into());
    }
    finite_out(
        py,
        "h(p)",
        &feature::feature_map(&Point2::from(p), focal_length),
    )
}

fn checked_features(s: &PyReadonlyArray1<'_, f64>, focal_length: f64) -> EvsResult<Vector2<f64>> {
    evs_core::error::positive("focal_length", focal_length)?;
    let s = vec2("s", s)?;
    evs_core::error::finite("s[0] (gamma)", s[0])?;
    evs_core::error::positive("s[1] (delta)", s[1])?;
    Ok(s)
}

#[pyfunction]
fn feature_map_inverse<'py>(
    py: Python<'py>,
    s: PyReadonlyArray1<'py, f64>,
    focal_length: f64,
) -> EvsResult<Bound<'py, PyAny>> {
    let s = checked_features(&s, focal_length)?;
    finite_out(
        py,
        "h⁻¹(s)",
        &feature::feature_map_inverse(&s, focal_length).coords,
    )
}

#[pyfunction]
fn feature_jacobian<'py>(
    py: Python<'py>,
    s: PyReadonlyArray1<'py, f64>,
    focal_length: f64,
) -> EvsResult<Bound<'py, PyAny>> {
    let s = checked_features(&s, focal_length)?;
    finite_out(py, "J_h", &feature::feature_jacobian(&s, focal_length))
}

#[pyfunction]
fn interaction_matrix<'py>(
    py: Python<'py>,
    s: PyReadonlyArray1<'py, f64>,
    focal_length: f64,
) -> EvsResult<Bound<'py, PyAny>> {
    let s = checked_features(&s, focal_length)?;
    finite_out(py, "J", &jacobian::interaction_matrix(&s, focal_length))
}

#[pyfunction]
fn interaction_matrix_inverse<'py>(
    py: Python<'py>,
    s: PyReadonlyArray1<'py, f64>,
    focal_length: f64,
) -> EvsResult<Bound<'py, PyAny>> {
    let s = checked_features(&s, focal_length)?;
    finite_out(
        py,
        "J⁻¹",
        &jacobian::interaction_matrix_inverse(&s, focal_length),
    )
}

#[pyfunction]
fn landmark_map<'py>(
    py: Python<'py>,
    pose: PyReadonlyArray1<'py, f64>,
    target: PyReadonlyArray1<'py, f64>,
) -> EvsResult<Bound<'py, PyAny>> {
    let pose = vec3("pose", &pose)?;
    let target = vec2("target", &target)?;
    if !(pose.iter().chain(target.iter()).all(|v| v.is_finite())) {
        return Err(EvsError::invalid(
            "pose/target",
            format!("{pose:?} {target:?}"),
            "must be finite",
        )
        .into());
    }
    finite_out(
        py,
        "ℓ(g)",
        &landmark::landmark_map_xyt(&pose, &Point2::from(target)).coords,
    )
}

#[pyfunction]
fn ibvs_interaction_matrix<'py>(
    py: Python<'py>,
    s: PyReadonlyArray1<'py, f64>,
    focal_length: f64,
) -> EvsResult<Bound<'py, PyAny>> {
    evs_core::error::positive("focal_length", focal_length)?;
    let s = vec2("s", &s)?;
    evs_core::error::finite("s[0] (gamma)", s[0])?;
    evs_core::error::positive("s[1] (Z)", s[1])?;
    finite_out(
        py,
        "L",
        &evs_core::baseline::ibvs_interaction_matrix(&s, focal_length),
    )
}

#[pyfunction]
fn landmark_jacobian<'py>(
    py: Python<'py>,
    p: PyReadonlyArray1<'py, f64>,
) -> EvsResult<Bound<'py, PyAny>> {
    let p = vec2("p", &p)?;
    finite_out(py, "J_ℓ", &landmark::landmark_jacobian(&Point2::from(p)))
}

/// A validated controller (built by `evs.Controller`).
#[pyclass(name = "Controller", module = "evs._core", frozen)]
struct PyController(Controller);

#[pymethods]
impl PyController {
    #[new]
    #[pyo3(signature = (focal_length, gain, desired, *, law = "evs", barrier_fov = None,
        barrier_min_range = 0.0))]
    fn new(
        focal_length: f64,
        gain: PyReadonlyArray2<'_, f64>,
        desired: PyReadonlyArray1<'_, f64>,
        law: &str,
        barrier_fov: Option<f64>,
        barrier_min_range: f64,
    ) -> EvsResult<Self> {
        Ok(PyController(controller_of(
            focal_length,
            &gain,
            &desired,
            law,
            barrier_fov,
            barrier_min_range,
        )?))
    }

    /// `u = J(s)⁻¹ K (s* − s)`, or `u = J(s)⁻¹ ṡ*` of the barrier law.
    fn step<'py>(
        &self,
        py: Python<'py>,
        s: PyReadonlyArray1<'py, f64>,
    ) -> EvsResult<Bound<'py, PyAny>> {
        let s = vec2("s", &s)?;
        finite_out(py, "u", &self.0.step(&s)?)
    }
}

/// Cancels a running `batch_simulate` from another thread; also counts finished trajectories.
#[pyclass(name = "CancelToken", module = "evs._core", frozen)]
#[derive(Default)]
struct CancelToken {
    cancelled: Arc<AtomicBool>,
    completed: Arc<AtomicUsize>,
}

#[pymethods]
impl CancelToken {
    #[new]
    fn new() -> Self {
        Self::default()
    }
    fn cancel(&self) {
        self.cancelled.store(true, Ordering::Relaxed);
    }
    #[getter]
    fn cancelled(&self) -> bool {
        self.cancelled.load(Ordering::Relaxed)
    }
    /// Trajectories finished so far by the calls that used this token.
    #[getter]
    fn completed(&self) -> usize {
        self.completed.load(Ordering::Relaxed)
    }
}

/// A C-contiguous float64 array of the given trailing shape, as a flat slice, or a
/// `ShapeError` that says what was wrong.
fn rows<'a>(
    name: &'static str,
    a: &'a Bound<'_, PyAny>,
    trailing: &[usize],
    expected: &str,
) -> EvsResult<numpy::PyReadonlyArrayDyn<'a, f64>> {
    let arr = a.cast::<numpy::PyArrayDyn<f64>>().map_err(|_| {
        let dtype = a
            .getattr("dtype")
            .map(|d| d.to_string())
            .unwrap_or_else(|_| a.get_type().to_string());
        PyEvsErr(EvsError::Shape {
            name,
            got: format!("dtype {dtype}"),
            expected: format!("a float64 numpy array {expected}"),
        })
    })?;
    let ro = arr.readonly();
    let shape = ro.shape();
    if shape.len() != 1 + trailing.len() || &shape[1..] != trailing {
        return Err(shape_err(name, shape, expected));
    }
    if !ro.is_c_contiguous() {
        return Err(PyEvsErr(EvsError::Shape {
            name,
            got: "a non-contiguous array".into(),
            expected: format!("C-contiguous {expected} (use numpy.ascontiguousarray)"),
        }));
    }
    Ok(ro)
}

/// A batch's per-row gains: the form (an index into `forms`, the trailing shapes) chosen by
/// the array's number of dimensions (the last form if none has it), validated by [`rows`].
fn gain_rows<'a>(
    g: &'a Bound<'_, PyAny>,
    forms: &[&[usize]],
    expected: &str,
) -> EvsResult<(numpy::PyReadonlyArrayDyn<'a, f64>, usize)> {
    let ndim = g
        .getattr("ndim")
        .and_then(|d| d.extract::<usize>())
        .unwrap_or(0);
    let form = forms
        .iter()
        .position(|t| t.len() + 1 == ndim)
        .unwrap_or(forms.len() - 1);
    Ok((rows("gains", g, forms[form], expected)?, form))
}

/// The core's options of a batch: `workers` threads (None: all cores; 0 refused) and the
/// token's cancel flag and progress counter.
fn batch_options<'a>(
    workers: Option<usize>,
    cancel: Option<&'a Bound<'_, CancelToken>>,
) -> EvsResult<evs_core::batch::BatchOptions<'a>> {
    if workers == Some(0) {
        return Err(EvsError::invalid("workers", 0, "must be >= 1 or None").into());
    }
    let token = cancel.map(|c| c.get());
    Ok(evs_core::batch::BatchOptions {
        threads: workers,
        cancel: token.map(|t| &*t.cancelled),
        completed: token.map(|t| &*t.completed),
    })
}

/// The data of an array validated by [`rows`], as a slice; a `ShapeError` naming it if its
/// buffer is misaligned (the engine reads aligned float64).
fn aligned_slice<'a>(
    name: &'static str,
    a: &'a numpy::PyReadonlyArrayDyn<'_, f64>,
) -> EvsResult<&'a [f64]> {
    a.as_slice().map_err(|_| {
        PyEvsErr(EvsError::Shape {
            name,
            got: "a misaligned array".into(),
            expected: "an aligned array (use numpy.require(a, requirements='CA'))".into(),
        })
    })
}

/// Simulates N closed loops of `scenario` from `poses` (N, 3) with per-row `gains`
/// ((N, 2) diagonal, (N, 2, 2) full, or None for the scenario's gain). GIL released.
#[pyfunction]
#[pyo3(signature = (scenario, poses, gains = None, *, workers = None, cancel = None,
    realism = None, seed = 0, first_index = 0))]
#[allow(clippy::too_many_arguments)]
fn batch_simulate<'py>(
    py: Python<'py>,
    scenario: &Bound<'py, PyScenario>,
    poses: &Bound<'py, PyAny>,
    gains: Option<&Bound<'py, PyAny>>,
    workers: Option<usize>,
    cancel: Option<&Bound<'py, CancelToken>>,
    realism: Option<&Bound<'py, PyRealism>>,
    seed: u64,
    first_index: u64,
) -> PyResult<Bound<'py, PyDict>> {
    use evs_core::batch::{BatchGains, simulate_batch};
    let sc = scenario.get().0;
    let poses = rows("initial_poses", poses, &[3], "of shape (N, 3)")?;
    let gains = gains
        .map(|g| gain_rows(g, &[&[2], &[2, 2]], "of shape (N, 2) or (N, 2, 2)"))
        .transpose()?;
    let opts = batch_options(workers, cancel)?;
    let pose_slice = aligned_slice("initial_poses", &poses)?;
    // Row faults named by their index in the whole sweep (the chunk starts at first_index).
    check_pose_slice(pose_slice, first_index as usize)?;
    if let Some((g, form)) = &gains {
        let width = if *form == 1 { 4 } else { 2 };
        check_gain_rows_2(aligned_slice("gains", g)?, width, first_index as usize)?;
    }
    let gain_sel = match &gains {
        None => BatchGains::Scenario,
        Some((g, form)) => {
            let sl = aligned_slice("gains", g)?;
            if *form == 1 {
                BatchGains::Full(sl)
            } else {
                BatchGains::Diagonal(sl)
            }
        }
    };
    let real = realism.map(|r| r.get().for_scenario(&sc)).transpose()?;
    let outcomes = py
        .detach(|| match real {
            None => simulate_batch(&sc, pose_slice, gain_sel, &opts),
            Some(real) => evs_core::realism::simulate_batch_real(
                &sc,
                &real,
                pose_slice,
                gain_sel,
                seed,
                first_index,
                &opts,
            ),
        })
        .map_err(PyEvsErr)?;
    outcome_columns(py, &outcomes, sc.dt)
}

fn check_pose_slice(poses: &[f64], first_index: usize) -> EvsResult<()> {
    Ok(evs_core::error::check_finite_rows(
        "initial_poses",
        poses,
        3,
        first_index,
    )?)
}

fn check_gain_rows_2(gains: &[f64], width: usize, first_index: usize) -> EvsResult<()> {
    Ok(evs_core::controller::check_gain_rows(
        gains,
        width,
        first_index,
    )?)
}

/// Refuses the rows of `poses` that the batch engine of `scenario` (a `Scenario` or a
/// `StackScenario`) would refuse, naming the first as `initial_poses[first_index + i]` and
/// counting them: non-finite entries, and a stack's spatial rotation vectors that overflow.
/// A start outside the domain is not refused (the batch gives it a status).
#[pyfunction]
#[pyo3(signature = (scenario, poses, first_index = 0))]
fn check_pose_rows(
    scenario: &Bound<'_, PyAny>,
    poses: &Bound<'_, PyAny>,
    first_index: usize,
) -> PyResult<()> {
    if scenario.cast::<PyScenario>().is_ok() {
        let poses = rows("initial_poses", poses, &[3], "of shape (N, 3)")?;
        return Ok(check_pose_slice(
            aligned_slice("initial_poses", &poses)?,
            first_index,
        )?);
    }
    stack::check_pose_rows(scenario, poses, first_index)
}

/// Refuses the gain rows the batch engine of `scenario` would refuse (not finite, not
/// positive definite by the core's one criterion), naming the first as
/// `gains[first_index + i]` and counting them. `gains` as `batch_simulate` or
/// `stack_batch_simulate` take them.
#[pyfunction]
#[pyo3(signature = (scenario, gains, first_index = 0))]
fn check_gain_rows(
    scenario: &Bound<'_, PyAny>,
    gains: &Bound<'_, PyAny>,
    first_index: usize,
) -> PyResult<()> {
    if scenario.cast::<PyScenario>().is_ok() {
        let (g, form) = gain_rows(gains, &[&[2], &[2, 2]], "of shape (N, 2) or (N, 2, 2)")?;
        let width = if form == 1 { 4 } else { 2 };
        return Ok(check_gain_rows_2(
            aligned_slice("gains", &g)?,
            width,
            first_index,
        )?);
    }
    stack::check_gain_rows(scenario, gains, first_index)
}

fn outcome_columns<'py>(
    py: Python<'py>,
    outcomes: &[evs_core::Outcome],
    dt: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let col =
        |f: &dyn Fn(&evs_core::Outcome) -> f64| -> Vec<f64> { outcomes.iter().map(f).collect() };
    let col2 = |f: &dyn Fn(&evs_core::Outcome) -> [f64; 2]| -> Vec<f64> {
        outcomes.iter().flat_map(f).collect()
    };
    let d = PyDict::new(py);
    d.set_item(
        "final_pose",
        rows_out(
            py,
            outcomes
                .iter()
                .flat_map(|o| o.final_pose.iter().copied())
                .collect(),
            3,
        )?,
    )?;
    d.set_item(
        "final_features",
        rows_out(py, col2(&|o| [o.final_features[0], o.final_features[1]]), 2)?,
    )?;
    d.set_item(
        "final_error",
        rows_out(py, col2(&|o| [o.final_error[0], o.final_error[1]]), 2)?,
    )?;
    d.set_item(
        "status_code",
        PyArray1::from_vec(
            py,
            outcomes.iter().map(|o| o.status as u8).collect::<Vec<u8>>(),
        ),
    )?;
    d.set_item(
        "converged",
        PyArray1::from_vec(
            py,
            outcomes
                .iter()
                .map(|o| o.converged())
                .collect::<Vec<bool>>(),
        ),
    )?;
    d.set_item(
        "convergence_time",
        PyArray1::from_vec(py, col(&|o| o.convergence_time)),
    )?;
    d.set_item(
        "path_length",
        PyArray1::from_vec(py, col(&|o| o.path_length)),
    )?;
    d.set_item("min_range", PyArray1::from_vec(py, col(&|o| o.min_range)))?;
    d.set_item(
        "max_abs_bearing",
        PyArray1::from_vec(py, col(&|o| o.max_abs_bearing)),
    )?;
    d.set_item(
        "peak_input",
        rows_out(py, col2(&|o| [o.peak_input[0], o.peak_input[1]]), 2)?,
    )?;
    d.set_item(
        "samples",
        PyArray1::from_vec(
            py,
            outcomes
                .iter()
                .map(|o| o.samples as i64)
                .collect::<Vec<i64>>(),
        ),
    )?;
    d.set_item(
        "end_time",
        PyArray1::from_vec(py, col(&|o| evs_core::outcome::end_time(o.samples, dt))),
    )?;
    Ok(d)
}

/// The outcome schema (`evs_core::outcome::OUTCOME_FIELDS`): one dict per column of a sweep,
/// in table order, with its `name`, `role` (input / outcome), `shape` (scalar, pose, feature,
/// input, gain), numpy `dtype`, `unit`, the `loops` that report it and a `description`.
#[pyfunction]
fn outcome_schema(py: Python<'_>) -> PyResult<Vec<Bound<'_, PyDict>>> {
    evs_core::outcome::OUTCOME_FIELDS
        .iter()
        .map(|f| {
            let d = PyDict::new(py);
            d.set_item("name", f.name)?;
            d.set_item("role", f.role.name())?;
            d.set_item("shape", f.shape.name())?;
            d.set_item("dtype", f.dtype.name())?;
            d.set_item("unit", f.unit)?;
            d.set_item("loops", f.loops.names().to_vec())?;
            d.set_item("description", f.description)?;
            Ok(d)
        })
        .collect()
}

/// The vector instruction set the batch kernel uses on this machine.
#[pyfunction]
fn simd_target() -> &'static str {
    evs_core::batch::simd_target()
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyScenario>()?;
    m.add_class::<PyController>()?;
    m.add_class::<PyBarrierLaw>()?;
    m.add_class::<PyRealism>()?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(check_recording, m)?)?;
    m.add_class::<CancelToken>()?;
    m.add_function(wrap_pyfunction!(batch_simulate, m)?)?;
    m.add_function(wrap_pyfunction!(check_pose_rows, m)?)?;
    m.add_function(wrap_pyfunction!(check_gain_rows, m)?)?;
    m.add_function(wrap_pyfunction!(simd_target, m)?)?;
    m.add_function(wrap_pyfunction!(outcome_schema, m)?)?;
    m.add_function(wrap_pyfunction!(check_barrier, m)?)?;
    m.add_function(wrap_pyfunction!(feature_map, m)?)?;
    m.add_function(wrap_pyfunction!(feature_map_inverse, m)?)?;
    m.add_function(wrap_pyfunction!(feature_jacobian, m)?)?;
    m.add_function(wrap_pyfunction!(interaction_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(interaction_matrix_inverse, m)?)?;
    m.add_function(wrap_pyfunction!(landmark_map, m)?)?;
    m.add_function(wrap_pyfunction!(landmark_jacobian, m)?)?;
    m.add_function(wrap_pyfunction!(ibvs_interaction_matrix, m)?)?;
    stack::register(m)?;
    m.add(
        "STATUS_NAMES",
        simulation::Status::ALL.map(|s| s.name()).to_vec(),
    )?;
    m.add("MAX_CONTROL", simulation::MAX_CONTROL)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}

/// The vision-only baseline from the binding's arguments (`evs.Baseline`'s fields), validated:
/// `depth_from` must be `"size"`, `interaction` `"current"` or `"desired"`; `assumed_size`
/// `None` is the true size.
pub(crate) fn baseline_from(
    depth_from: &str,
    target_size: f64,
    assumed_size: Option<f64>,
    size_noise: f64,
    interaction: &str,
) -> Result<evs_core::baseline::Baseline, EvsError> {
    use evs_core::baseline::{Baseline, InteractionAt};
    if depth_from != "size" {
        return Err(EvsError::invalid(
            "baseline.depth_from",
            depth_from,
            "must be \"size\" (depth from the apparent size)",
        ));
    }
    let interaction = match interaction {
        "current" => InteractionAt::Current,
        "desired" => InteractionAt::Desired,
        other => {
            return Err(EvsError::invalid(
                "baseline.interaction",
                other,
                "must be \"current\" or \"desired\"",
            ));
        }
    };
    let baseline = Baseline {
        target_size,
        assumed_size: assumed_size.unwrap_or(target_size),
        size_noise,
        interaction,
    };
    baseline.validate()?;
    Ok(baseline)
}
