//! General stacks (issue 5): `evs._core.Stack`, `StackScenario`, `stack_simulate` and
//! `stack_batch_simulate` over `evs_core::stack`. Conversion, GIL release and error mapping
//! only (docs/dev/stack-api.md, "Python bindings").

use super::{
    CancelToken, EvsResult, INTERRUPTIBLE_STEPS, PyEvsErr, aligned_slice, batch_options, gain_rows,
    rows, rows_out, run_interruptible, shape_err,
};
use evs_core::EvsError;
use evs_core::simulation::MAX_RECORDED_SAMPLES;
use evs_core::stack::{
    AdaptiveGain, BarrierMethod, ConditionMode, Interaction, Inversion, Mount, Robot, Sensor,
    SensorModel, Space, Stack, StackBarrier, StackController, StackEngine, StackGains,
    StackOutcome, StackScenario, recorded_samples, simulate_stack_batch_on,
    simulate_stack_cancellable, simulate_stack_real_batch, simulate_stack_real_cancellable,
};
use nalgebra::{DMatrix, DVector};
use numpy::{
    IntoPyArray, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use std::sync::atomic::AtomicBool;

mod real;
use real::PyStackRealism;

fn space_from(name: &str) -> EvsResult<Space> {
    match name {
        "planar" => Ok(Space::Planar),
        "spatial" => Ok(Space::Spatial),
        other => Err(EvsError::invalid(
            "space",
            other,
            "must be \"planar\" (SE(2)) or \"spatial\" (SE(3))",
        )
        .into()),
    }
}

fn inversion_from(name: &str) -> EvsResult<Inversion> {
    match name {
        "auto" => Ok(Inversion::Auto),
        "exact" => Ok(Inversion::Exact),
        "pinv" => Ok(Inversion::PseudoInverse),
        "dls" => Ok(Inversion::DampedLeastSquares),
        other => Err(EvsError::invalid(
            "inversion",
            other,
            "must be \"auto\", \"exact\", \"pinv\" or \"dls\"",
        )
        .into()),
    }
}

/// A contiguous 1-D array as a slice, or a `ShapeError` naming it.
fn slice<'a>(
    name: &'static str,
    a: &'a PyReadonlyArray1<'_, f64>,
    len: Option<usize>,
) -> EvsResult<&'a [f64]> {
    let expected = len.map_or_else(
        || "a C-contiguous 1-D array".to_string(),
        |n| format!("({n},)"),
    );
    match a.as_slice() {
        Ok(s) if len.is_none_or(|n| s.len() == n) => Ok(s),
        _ => Err(shape_err(name, a.shape(), &expected)),
    }
}

/// A 2-D array as a `DMatrix` (row-major input).
fn matrix_in(a: &PyReadonlyArray2<'_, f64>) -> DMatrix<f64> {
    let v = a.as_array();
    DMatrix::from_fn(v.nrows(), v.ncols(), |i, j| v[[i, j]])
}

/// A `DMatrix` as a C-ordered (rows, cols) array.
fn matrix_out<'py>(py: Python<'py>, m: &DMatrix<f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (r, c) = m.shape();
    let flat: Vec<f64> = (0..r)
        .flat_map(|i| (0..c).map(move |j| m[(i, j)]))
        .collect();
    flat.into_pyarray(py).reshape([r, c])
}

fn bad_sensor(i: usize, key: &str, value: impl std::fmt::Debug, reason: &str) -> PyEvsErr {
    PyEvsErr(EvsError::invalid_field(
        format!("sensors[{i}].{key}"),
        format!("{value:?}"),
        reason.to_string(),
    ))
}

const SENSOR_KEYS: [&str; 5] = ["model", "landmark", "focal_length", "mount", "fov"];

/// One sensor from its dict (`model`, `landmark`, `focal_length`, `mount`, `fov`).
fn sensor_from(i: usize, d: &Bound<'_, PyAny>, space: Space) -> PyResult<Sensor> {
    let d = d.cast::<PyDict>().map_err(|_| {
        bad_sensor(
            i,
            "",
            d.to_string(),
            "must be a dict of model, landmark, ...",
        )
    })?;
    for key in d.keys() {
        let k: String = key.extract().unwrap_or_default();
        if !SENSOR_KEYS.contains(&k.as_str()) {
            return Err(bad_sensor(
                i,
                &k,
                key.to_string(),
                &format!("unknown key; known: {SENSOR_KEYS:?}"),
            )
            .into());
        }
    }
    let get = |key: &str| -> PyResult<Option<Bound<'_, PyAny>>> {
        Ok(d.get_item(key)?.filter(|v| !v.is_none()))
    };
    let model: String = match get("model")? {
        Some(v) => v
            .extract()
            .map_err(|_| bad_sensor(i, "model", v.to_string(), "must be a string"))?,
        None => {
            return Err(bad_sensor(
                i,
                "model",
                "missing",
                "is required (\"bearing\", \"range\" or \"image_point\")",
            )
            .into());
        }
    };
    let landmark: usize = match get("landmark")? {
        Some(v) => v
            .extract()
            .map_err(|_| bad_sensor(i, "landmark", v.to_string(), "must be an integer >= 0"))?,
        None => 0,
    };
    let focal_length: f64 = match get("focal_length")? {
        Some(v) => v
            .extract()
            .map_err(|_| bad_sensor(i, "focal_length", v.to_string(), "must be a real number"))?,
        None => 1.0,
    };
    let model = match model.as_str() {
        "bearing" => SensorModel::Bearing { focal_length },
        "range" => SensorModel::Range,
        "image_point" => SensorModel::ImagePoint { focal_length },
        other => {
            return Err(bad_sensor(
                i,
                "model",
                other,
                "must be \"bearing\", \"range\" or \"image_point\"",
            )
            .into());
        }
    };
    let mut sensor = Sensor::new(model, landmark);
    if let Some(v) = get("mount")? {
        let m: Vec<f64> = v
            .extract()
            .map_err(|_| bad_sensor(i, "mount", v.to_string(), "must be a list of real numbers"))?;
        sensor.mount = Mount::from_vector(space, &m)
            .map_err(|e| crate::within(&format!("sensors[{i}]"), e))?;
    }
    if let Some(v) = get("fov")? {
        sensor.fov = Some(
            v.extract()
                .map_err(|_| bad_sensor(i, "fov", v.to_string(), "must be a real number"))?,
        );
    }
    Ok(sensor)
}

/// A validated stack of the core: robot, landmarks, sensors (built by `evs.Stack`).
#[pyclass(name = "Stack", module = "evs._core", frozen)]
struct PyStack(Stack);

impl PyStack {
    fn pose<'a>(&self, pose: &'a PyReadonlyArray1<'_, f64>) -> EvsResult<&'a [f64]> {
        slice("pose", pose, Some(self.0.space().pose_dim()))
    }
}

#[pymethods]
impl PyStack {
    #[new]
    #[pyo3(signature = (robot, actuation, space, landmarks, sensors))]
    fn new(
        robot: &str,
        actuation: Option<PyReadonlyArray2<'_, f64>>,
        space: &str,
        landmarks: PyReadonlyArray2<'_, f64>,
        sensors: Vec<Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let space = space_from(space)?;
        let named = |r: Robot| -> EvsResult<Robot> {
            if actuation.is_some() {
                return Err(EvsError::invalid(
                    "actuation",
                    "given",
                    format!("only a \"custom\" robot takes an actuation matrix, not {robot:?}"),
                )
                .into());
            }
            if r.space() != space {
                return Err(EvsError::invalid(
                    "space",
                    space.name(),
                    format!("the {robot} robot is {}", r.space().name()),
                )
                .into());
            }
            Ok(r)
        };
        let robot = match robot {
            "unicycle" => named(Robot::unicycle())?,
            "omnidirectional" => named(Robot::omnidirectional())?,
            "free_flyer" => named(Robot::free_flyer())?,
            "custom" => match &actuation {
                Some(m) => Robot::custom(space, matrix_in(m)).map_err(PyEvsErr)?,
                None => {
                    return Err(PyEvsErr(EvsError::invalid(
                        "actuation",
                        "None",
                        "a \"custom\" robot needs its actuation matrix M",
                    ))
                    .into());
                }
            },
            other => {
                return Err(PyEvsErr(EvsError::invalid(
                    "robot",
                    other,
                    "must be \"unicycle\", \"omnidirectional\", \"free_flyer\" or \"custom\"",
                ))
                .into());
            }
        };
        let width = if space == Space::Planar { 2 } else { 3 };
        if landmarks.shape()[1] != width || landmarks.shape()[0] == 0 {
            return Err(shape_err(
                "landmarks",
                landmarks.shape(),
                &format!("(L, {width}) with L >= 1 for a {} stack", space.name()),
            )
            .into());
        }
        let lm = landmarks.as_array();
        let points: Vec<[f64; 3]> = (0..lm.nrows())
            .map(|i| {
                [
                    lm[[i, 0]],
                    lm[[i, 1]],
                    if width == 3 { lm[[i, 2]] } else { 0.0 },
                ]
            })
            .collect();
        let sensors = sensors
            .iter()
            .enumerate()
            .map(|(i, d)| sensor_from(i, d, space))
            .collect::<PyResult<Vec<_>>>()?;
        // A bad index is a bad value (as in the core), named the way `evs.Stack` names it.
        if let Some((i, s)) = sensors
            .iter()
            .enumerate()
            .find(|(_, s)| s.landmark >= points.len())
        {
            let reason = format!(
                "the stack has {} landmark(s) (indices 0..{})",
                points.len(),
                points.len() - 1
            );
            return Err(bad_sensor(i, "landmark", s.landmark, &reason).into());
        }
        Ok(PyStack(
            Stack::new(robot, points, sensors).map_err(PyEvsErr)?,
        ))
    }

    /// Number of features k.
    #[getter]
    fn features(&self) -> usize {
        self.0.features()
    }

    /// Number of inputs m.
    #[getter]
    fn inputs(&self) -> usize {
        self.0.inputs()
    }

    #[getter]
    fn pose_dim(&self) -> usize {
        self.0.space().pose_dim()
    }

    #[getter]
    fn space(&self) -> &'static str {
        self.0.space().name()
    }

    /// s = h(ℓ(g)), (k,), at a world pose.
    fn measure<'py>(
        &self,
        py: Python<'py>,
        pose: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let s = self.0.measure(self.pose(&pose)?).map_err(PyEvsErr)?;
        Ok(s.as_slice().to_vec().into_pyarray(py).into_any())
    }

    /// (J_h, J_ℓ, M) at a world pose.
    fn jacobians<'py>(
        &self,
        py: Python<'py>,
        pose: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let (jh, jl, m) = self.0.jacobians(self.pose(&pose)?).map_err(PyEvsErr)?;
        PyTuple::new(
            py,
            [
                matrix_out(py, &jh)?,
                matrix_out(py, &jl)?,
                matrix_out(py, &m)?,
            ],
        )
    }

    /// J = J_h J_ℓ M, (k, m), at a world pose.
    fn interaction_matrix<'py>(
        &self,
        py: Python<'py>,
        pose: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let j = self
            .0
            .interaction_matrix(self.pose(&pose)?)
            .map_err(PyEvsErr)?;
        matrix_out(py, &j)
    }
}

/// The adaptive gain `λ(x) = (λ₀ − λ∞) exp(−λ̇₀ x / (λ₀ − λ∞)) + λ∞` of the core,
/// validated on construction (built by `evs.AdaptiveGain`).
#[pyclass(name = "AdaptiveGain", module = "evs._core", frozen)]
struct PyAdaptiveGain(AdaptiveGain);

#[pymethods]
impl PyAdaptiveGain {
    #[new]
    fn new(lambda_0: f64, lambda_inf: f64, slope_0: f64) -> EvsResult<Self> {
        Ok(PyAdaptiveGain(AdaptiveGain::new(
            lambda_0, lambda_inf, slope_0,
        )?))
    }

    /// λ(x) for x = ‖e‖ ≥ 0.
    fn value(&self, x: f64) -> f64 {
        self.0.value(x)
    }
}

/// A validated closed loop of a stack (built by `evs.StackScenario`).
#[pyclass(name = "StackScenario", module = "evs._core", frozen)]
struct PyStackScenario(StackScenario);

#[pymethods]
impl PyStackScenario {
    #[new]
    #[pyo3(signature = (stack, initial_pose, gain, desired, dt, duration, tolerance, min_range,
        inversion, max_condition, damping, *, interaction = "current", desired_pose = None,
        adaptive_gain = None, law = "evs", barrier_fov = None, barrier_min_range = None,
        barrier_rate = 1.0, barrier_method = "cbf", condition = "exact"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        stack: &Bound<'_, PyStack>,
        initial_pose: PyReadonlyArray1<'_, f64>,
        gain: PyReadonlyArray2<'_, f64>,
        desired: PyReadonlyArray1<'_, f64>,
        dt: f64,
        duration: f64,
        tolerance: f64,
        min_range: f64,
        inversion: &str,
        max_condition: f64,
        damping: f64,
        interaction: &str,
        desired_pose: Option<PyReadonlyArray1<'_, f64>>,
        adaptive_gain: Option<&Bound<'_, PyAdaptiveGain>>,
        law: &str,
        barrier_fov: Option<f64>,
        barrier_min_range: Option<f64>,
        barrier_rate: f64,
        barrier_method: &str,
        condition: &str,
    ) -> EvsResult<Self> {
        let stack = stack.get().0.clone();
        let k = stack.features();
        if gain.shape() != [k, k] {
            return Err(shape_err(
                "gain",
                gain.shape(),
                &format!("({k}, {k}) (one row and column per feature)"),
            ));
        }
        let desired = DVector::from_column_slice(slice("desired", &desired, Some(k))?);
        let pose = slice(
            "initial_pose",
            &initial_pose,
            Some(stack.space().pose_dim()),
        )?;
        let goal = desired_pose
            .as_ref()
            .map(|p| slice("desired_pose", p, Some(stack.space().pose_dim())))
            .transpose()?;
        let mut controller = StackController::new(
            &stack,
            matrix_in(&gain),
            desired,
            inversion_from(inversion)?,
            max_condition,
            damping,
        )?
        .with_interaction(&stack, Interaction::from_name(interaction)?, goal)?
        .with_condition(ConditionMode::from_name(condition)?);
        if let Some(g) = adaptive_gain {
            controller = controller.with_adaptive_gain(g.get().0);
        }
        match law {
            // "ibvs" runs the vision-only baseline of the real loop: the `StackRealism` carries it.
            "evs" | "ibvs" => {}
            "barrier" => {
                let b = StackBarrier::new(
                    &stack,
                    barrier_fov,
                    barrier_min_range.unwrap_or(min_range),
                    barrier_rate,
                )?
                .with_method(BarrierMethod::from_name(barrier_method)?);
                controller = controller.with_barrier(&stack, b)?;
            }
            other => {
                return Err(EvsError::invalid(
                    "law",
                    other,
                    "must be \"evs\" (the proportional law), \"barrier\" (the safe law) or \
                     \"ibvs\" (the vision-only baseline) for a stack",
                )
                .into());
            }
        }
        Ok(PyStackScenario(StackScenario::new(
            stack, controller, pose, dt, duration, tolerance, min_range,
        )?))
    }

    /// The barrier's constraint values hᵢ at a world pose (bounded camera features, then one
    /// range per landmark, or per range feature under the map method; all > 0 inside the safe
    /// set), or None without a barrier.
    fn barrier_values<'py>(
        &self,
        py: Python<'py>,
        pose: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Option<Bound<'py, PyAny>>> {
        let sc = &self.0;
        let Some(b) = sc.controller.barrier() else {
            return Ok(None);
        };
        let pose = slice("pose", &pose, Some(sc.stack.space().pose_dim()))?;
        let s = sc.stack.measure(pose).map_err(PyEvsErr)?;
        let points = sc.stack.body_points_at(pose).map_err(PyEvsErr)?;
        Ok(Some(b.values(&points, &s).into_pyarray(py).into_any()))
    }

    /// Number of RK4 steps, round(duration / dt).
    #[getter]
    fn steps(&self) -> usize {
        self.0.steps
    }
}

/// The memory a recorded history may take: the 2×2 loop's budget,
/// `simulation::MAX_RECORDED_SAMPLES` samples of 88 bytes (about 4.4 GB).
const RECORD_BUDGET_BYTES: usize = MAX_RECORDED_SAMPLES * 88;

/// Bytes of one recorded sample of a stack: `t`, the pose (`d`), `s` (`k`), `u` (`m`) and
/// `cond J`, float64 each.
fn sample_bytes(d: usize, k: usize, m: usize) -> usize {
    (2 + d + k + m) * std::mem::size_of::<f64>()
}

/// The most samples [`stack_simulate`] records for a stack of this shape: the 2×2 loop's
/// byte budget divided by the row width.
fn max_recorded_samples(d: usize, k: usize, m: usize) -> usize {
    RECORD_BUDGET_BYTES / sample_bytes(d, k, m)
}

/// `Ok` when [`stack_simulate`] can record every `every`-th step of `sc` within the byte
/// budget; the real loop (`real`) also records the controller's `k` estimates per sample.
fn stack_recording_fits(sc: &StackScenario, every: usize, real: bool) -> Result<(), EvsError> {
    if every == 0 {
        return Err(EvsError::invalid("every", 0, "must be >= 1"));
    }
    let (d, k, m) = (
        sc.stack.space().pose_dim(),
        sc.stack.features() * if real { 2 } else { 1 },
        sc.stack.inputs(),
    );
    let samples = recorded_samples(sc, every);
    let limit = max_recorded_samples(d, k, m);
    if samples > limit {
        let bytes = samples.saturating_mul(sample_bytes(d, k, m));
        return Err(EvsError::invalid(
            "every",
            every,
            format!(
                "duration / dt = {} steps would record {samples} samples of {} bytes ({:.1} GB, \
                 over the {:.1} GB budget: {limit} samples of this stack); \
                 decimate with every >= {} or shorten duration \
                 (or use evs.sweep, which keeps no history)",
                sc.steps,
                sample_bytes(d, k, m),
                bytes as f64 / 1e9,
                RECORD_BUDGET_BYTES as f64 / 1e9,
                sc.steps.div_ceil(limit.saturating_sub(2).max(1)),
            ),
        ));
    }
    Ok(())
}

/// Raises what `stack_simulate(scenario, every)` would raise for the size of its recording,
/// without running it: `evs.sweep` checks its `record=` before the first chunk.
#[pyfunction]
#[pyo3(signature = (scenario, every, *, realism = None))]
fn stack_check_recording(
    scenario: &Bound<'_, PyStackScenario>,
    every: usize,
    realism: Option<&Bound<'_, PyStackRealism>>,
) -> PyResult<()> {
    Ok(stack_recording_fits(&scenario.get().0, every, realism.is_some()).map_err(PyEvsErr)?)
}

/// Simulates one closed loop of a stack, recording every `every`-th step and the last; with
/// `realism`, the real loop of trajectory `index` of a sweep seeded `seed` (its dict has the
/// controller's estimates `measured` too).
#[pyfunction]
#[pyo3(signature = (scenario, every = 1, *, realism = None, seed = 0, index = 0))]
fn stack_simulate<'py>(
    py: Python<'py>,
    scenario: &Bound<'py, PyStackScenario>,
    every: usize,
    realism: Option<&Bound<'py, PyStackRealism>>,
    seed: u64,
    index: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let sc = &scenario.get().0;
    stack_recording_fits(sc, every, realism.is_some()).map_err(PyEvsErr)?;
    let (d, k, m) = (
        sc.stack.space().pose_dim(),
        sc.stack.features(),
        sc.stack.inputs(),
    );
    let real = realism.map(|r| r.get().for_dt(sc.dt)).transpose()?;
    let run = |cancel: &AtomicBool| match real {
        None => simulate_stack_cancellable(sc, every, cancel).map(|tr| (tr, None)),
        Some(real) => simulate_stack_real_cancellable(sc, real, seed, index, every, cancel)
            .map(|run| (run.trajectory, Some(run.measured))),
    };
    let (tr, measured) = if sc.steps > INTERRUPTIBLE_STEPS {
        run_interruptible(py, run)?
    } else {
        py.detach(|| run(&AtomicBool::new(false)))
    }
    .map_err(PyEvsErr)?;
    let out = PyDict::new(py);
    if let Some(m) = measured {
        out.set_item("measured", rows_out(py, m, k)?)?;
    }
    out.set_item("t", tr.time.into_pyarray(py))?;
    out.set_item("pose", rows_out(py, tr.poses, d)?)?;
    out.set_item("s", rows_out(py, tr.features, k)?)?;
    out.set_item("u", rows_out(py, tr.controls, m)?)?;
    out.set_item("condition", tr.condition.into_pyarray(py))?;
    let o = tr.outcome;
    out.set_item("status", o.status as u8)?;
    out.set_item("converged", o.converged)?;
    out.set_item("convergence_time", o.convergence_time)?;
    out.set_item("samples", o.samples)?;
    out.set_item("path_length", o.path_length)?;
    out.set_item("min_range", o.min_range)?;
    out.set_item("max_condition", o.max_condition)?;
    out.set_item("final_pose", o.final_pose.into_pyarray(py))?;
    out.set_item("final_features", o.final_features.into_pyarray(py))?;
    out.set_item("final_error", o.final_error.into_pyarray(py))?;
    out.set_item("peak_input", o.peak_input.into_pyarray(py))?;
    Ok(out)
}

/// Simulates N closed loops of a stack from `poses` (N, d) with per-row gains ((N,) scalar,
/// (N, k) diagonal, (N, k, k) full, or None for the scenario's). GIL released.
/// `first_index`: the index of the first row in the whole sweep, by which a bad row is named.
/// With `realism`, the real loop: row `i` draws its noise from `(seed, first_index + i)`.
#[pyfunction]
#[pyo3(signature = (scenario, poses, gains = None, *, workers = None, cancel = None,
    first_index = 0, realism = None, seed = 0))]
#[allow(clippy::too_many_arguments)]
fn stack_batch_simulate<'py>(
    py: Python<'py>,
    scenario: &Bound<'py, PyStackScenario>,
    poses: &Bound<'py, PyAny>,
    gains: Option<&Bound<'py, PyAny>>,
    workers: Option<usize>,
    cancel: Option<&Bound<'py, CancelToken>>,
    first_index: usize,
    realism: Option<&Bound<'py, PyStackRealism>>,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let sc = &scenario.get().0;
    let (d, k, m) = (
        sc.stack.space().pose_dim(),
        sc.stack.features(),
        sc.stack.inputs(),
    );
    let poses = rows("initial_poses", poses, &[d], &format!("of shape (N, {d})"))?;
    let expected = format!("of shape (N,), (N, {k}) or (N, {k}, {k})");
    let gains = gains
        .map(|g| gain_rows(g, &[&[], &[k], &[k, k]], &expected))
        .transpose()?;
    let opts = batch_options(workers, cancel)?;
    let pose_slice = aligned_slice("initial_poses", &poses)?;
    evs_core::stack::check_pose_rows(sc.stack.space(), pose_slice, first_index)
        .map_err(PyEvsErr)?;
    let gain_sel = match &gains {
        None => StackGains::Scenario,
        Some((g, form)) => {
            let sl = aligned_slice("gains", g)?;
            let width = [1, k, k * k][*form];
            evs_core::stack::check_gain_rows(k, sl, width, first_index).map_err(PyEvsErr)?;
            match form {
                0 => StackGains::Scalar(sl),
                1 => StackGains::Diagonal(sl),
                _ => StackGains::Full(sl),
            }
        }
    };
    let real = realism.map(|r| r.get().for_dt(sc.dt)).transpose()?;
    let outcomes = py
        .detach(|| match real {
            // `simulate_stack`'s engine: `evs.sweep` rows are `evs.simulate` bit for bit.
            None => simulate_stack_batch_on(sc, pose_slice, gain_sel, &opts, StackEngine::Lanes),
            Some(real) => simulate_stack_real_batch(
                sc,
                real,
                pose_slice,
                gain_sel,
                seed,
                first_index as u64,
                &opts,
            ),
        })
        .map_err(PyEvsErr)?;
    stack_columns(py, &outcomes, sc.dt, d, k, m)
}

/// [`super::check_pose_rows`] for a `StackScenario`.
pub(crate) fn check_pose_rows(
    scenario: &Bound<'_, PyAny>,
    poses: &Bound<'_, PyAny>,
    first_index: usize,
) -> PyResult<()> {
    let sc = &stack_scenario(scenario)?.get().0;
    let d = sc.stack.space().pose_dim();
    let poses = rows("initial_poses", poses, &[d], &format!("of shape (N, {d})"))?;
    let slice = aligned_slice("initial_poses", &poses)?;
    evs_core::stack::check_pose_rows(sc.stack.space(), slice, first_index).map_err(PyEvsErr)?;
    Ok(())
}

/// [`super::check_gain_rows`] for a `StackScenario`.
pub(crate) fn check_gain_rows(
    scenario: &Bound<'_, PyAny>,
    gains: &Bound<'_, PyAny>,
    first_index: usize,
) -> PyResult<()> {
    let sc = &stack_scenario(scenario)?.get().0;
    let k = sc.stack.features();
    let expected = format!("of shape (N,), (N, {k}) or (N, {k}, {k})");
    let (g, form) = gain_rows(gains, &[&[], &[k], &[k, k]], &expected)?;
    let slice = aligned_slice("gains", &g)?;
    evs_core::stack::check_gain_rows(k, slice, [1, k, k * k][form], first_index)
        .map_err(PyEvsErr)?;
    Ok(())
}

fn stack_scenario<'a, 'py>(
    scenario: &'a Bound<'py, PyAny>,
) -> PyResult<&'a Bound<'py, PyStackScenario>> {
    scenario.cast::<PyStackScenario>().map_err(|_| {
        PyEvsErr(EvsError::invalid(
            "scenario",
            scenario.to_string(),
            "must be an evs._core.Scenario or an evs._core.StackScenario",
        ))
        .into()
    })
}

/// A named robot of the core: its space (`"planar"` / `"spatial"`) and its actuation matrix
/// `M` (twist_dim × m), the one `Stack` uses.
#[pyfunction]
fn robot_actuation<'py>(
    py: Python<'py>,
    name: &str,
) -> PyResult<(&'static str, Bound<'py, PyArray2<f64>>)> {
    let robot = match name {
        "unicycle" => Robot::unicycle(),
        "omnidirectional" => Robot::omnidirectional(),
        "free_flyer" => Robot::free_flyer(),
        other => {
            return Err(PyEvsErr(EvsError::invalid(
                "robot",
                other,
                "must be \"unicycle\", \"omnidirectional\" or \"free_flyer\"",
            ))
            .into());
        }
    };
    Ok((robot.space().name(), matrix_out(py, robot.actuation())?))
}

/// Validates a custom robot's actuation matrix `M` in `space` as `Robot.custom` of the core
/// does (shape, finite, full column rank).
#[pyfunction]
fn check_actuation(space: &str, actuation: PyReadonlyArray2<'_, f64>) -> PyResult<()> {
    let space = space_from(space)?;
    Robot::custom(space, matrix_in(&actuation)).map_err(PyEvsErr)?;
    Ok(())
}

fn stack_columns<'py>(
    py: Python<'py>,
    outcomes: &[StackOutcome],
    dt: f64,
    d: usize,
    k: usize,
    m: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let col = |f: &dyn Fn(&StackOutcome) -> f64| -> Vec<f64> { outcomes.iter().map(f).collect() };
    let flat = |f: &dyn Fn(&StackOutcome) -> &[f64]| -> Vec<f64> {
        outcomes.iter().flat_map(|o| f(o).iter().copied()).collect()
    };
    let out = PyDict::new(py);
    out.set_item("final_pose", rows_out(py, flat(&|o| &o.final_pose), d)?)?;
    out.set_item(
        "final_features",
        rows_out(py, flat(&|o| &o.final_features), k)?,
    )?;
    out.set_item("final_error", rows_out(py, flat(&|o| &o.final_error), k)?)?;
    out.set_item(
        "status_code",
        outcomes
            .iter()
            .map(|o| o.status as u8)
            .collect::<Vec<u8>>()
            .into_pyarray(py),
    )?;
    out.set_item(
        "converged",
        outcomes
            .iter()
            .map(|o| o.converged)
            .collect::<Vec<bool>>()
            .into_pyarray(py),
    )?;
    out.set_item(
        "convergence_time",
        col(&|o| o.convergence_time).into_pyarray(py),
    )?;
    out.set_item("path_length", col(&|o| o.path_length).into_pyarray(py))?;
    out.set_item("min_range", col(&|o| o.min_range).into_pyarray(py))?;
    out.set_item("max_condition", col(&|o| o.max_condition).into_pyarray(py))?;
    out.set_item("peak_input", rows_out(py, flat(&|o| &o.peak_input), m)?)?;
    out.set_item(
        "samples",
        outcomes
            .iter()
            .map(|o| o.samples as i64)
            .collect::<Vec<i64>>()
            .into_pyarray(py),
    )?;
    out.set_item(
        "end_time",
        col(&|o| evs_core::outcome::end_time(o.samples, dt)).into_pyarray(py),
    )?;
    Ok(out)
}

/// Adds the stack classes and functions to `evs._core`.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyStack>()?;
    m.add_class::<PyStackScenario>()?;
    m.add_class::<PyAdaptiveGain>()?;
    m.add_class::<PyStackRealism>()?;
    m.add_function(wrap_pyfunction!(stack_simulate, m)?)?;
    m.add_function(wrap_pyfunction!(stack_check_recording, m)?)?;
    m.add_function(wrap_pyfunction!(stack_batch_simulate, m)?)?;
    m.add_function(wrap_pyfunction!(check_actuation, m)?)?;
    m.add_function(wrap_pyfunction!(robot_actuation, m)?)?;
    Ok(())
}
