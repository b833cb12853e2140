//! The control step and the closed-loop RK4 step never touch the heap, so they can run in an
//! interrupt handler or a hard real-time loop. A counting global allocator proves it: it
//! counts every allocation made by the current thread, and each test asserts that many steps
//! add none. The counter is per thread, so the test harness's own threads cannot disturb it.
//!
//! Runs with the default features and in the no_std configuration
//! (`cargo test -p evs-core --no-default-features --features libm --test no_heap`); the
//! `Scenario` closed loop exists only with `std`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::hint::black_box;

use evs_core::actuation::unicycle_actuation;
use evs_core::feature::{Features, feature_map};
use evs_core::integrator::rk4_step;
use evs_core::landmark::landmark_jacobian;
use evs_core::{Controller, Gain};
use nalgebra::{Matrix2, Point2, Vector2, Vector3};

struct CountingAllocator;

thread_local! {
    // `const` and `Copy`: no lazy initialisation and no destructor, so reading it from inside
    // the allocator cannot itself allocate or recurse.
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    // `try_with`: the slot is gone while a thread is being torn down; those calls don't matter.
    let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
}

unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Heap allocations made by this thread while running `f`.
fn allocations_in<T>(f: impl FnOnce() -> T) -> (T, u64) {
    let before = ALLOCATIONS.with(Cell::get);
    let out = f();
    (out, ALLOCATIONS.with(Cell::get) - before)
}

fn paper_controller(gain: Matrix2<f64>) -> Controller {
    Controller::new(1.0, Gain::new(gain).unwrap(), Vector2::new(0.0, 2.0)).unwrap()
}

/// The closed loop of the paper in the landmark chart, from the no_std maps alone: the state
/// `[x, y, θ]` (target in the body frame, heading), `ṗ = J_ℓ(p) M u`, `θ̇ = u₂`.
fn embedded_rate(law: &Controller, q: &Vector3<f64>) -> Result<Vector3<f64>, ()> {
    let p = Point2::new(q[0], q[1]);
    if !p.x.is_finite() || p.x <= 0.0 {
        return Err(()); // target lost: the bearing is undefined
    }
    let s: Features = feature_map(&p, law.focal_length());
    let u = law.step(&s).map_err(drop)?;
    let p_dot = landmark_jacobian(&p) * unicycle_actuation() * u;
    Ok(Vector3::new(p_dot[0], p_dot[1], u[1]))
}

#[test]
fn the_counter_sees_allocations() {
    // Without this the zero counts below would prove nothing.
    let (_, n) = allocations_in(|| {
        let mut v: Vec<f64> = black_box(Vec::new());
        v.push(black_box(1.0));
        black_box(v)
    });
    assert!(n >= 1, "a Vec push was not counted");
    // An error of the law carries a formatted message, so it allocates: also counted.
    let law = paper_controller(Matrix2::identity());
    let (r, n) = allocations_in(|| law.step(black_box(&Vector2::new(0.5, -1.0))).is_err());
    assert!(r && n >= 1, "the error path's message was not counted");
}

#[test]
fn controller_step_does_not_allocate() {
    let law = paper_controller(Matrix2::new(1.5, 0.4, -0.2, 0.7));
    let (sum, n) = allocations_in(|| {
        let mut sum = Vector2::zeros();
        for i in 0..10_000 {
            let s = Vector2::new(-2.0 + 4e-4 * i as f64, 0.5 + 1e-3 * i as f64);
            sum += law.step(black_box(&s)).unwrap();
            sum += law.step_unchecked(black_box(&s));
        }
        sum
    });
    assert!(sum.iter().all(|v| v.is_finite()));
    assert_eq!(
        n, 0,
        "Controller::step / step_unchecked allocated {n} times in 10 000 calls each"
    );
}

#[test]
fn barrier_law_step_does_not_allocate() {
    let set = evs_core::safe::SafeSet::new(1.0, 0.5).unwrap(); // |γ| < λ, δ > 0.5 m
    let law = paper_controller(Matrix2::new(1.5, 0.4, -0.2, 0.7))
        .with_barrier(set)
        .unwrap();
    let (sum, n) = allocations_in(|| {
        let mut sum = Vector2::zeros();
        for i in 0..10_000 {
            let s = Vector2::new(-0.9 + 1.8e-4 * i as f64, 0.6 + 1e-3 * i as f64);
            sum += law.step(black_box(&s)).unwrap();
            sum += law.step_unchecked(black_box(&s));
        }
        sum
    });
    assert!(sum.iter().all(|v| v.is_finite()));
    assert_eq!(
        n, 0,
        "the barrier law's step allocated {n} times in 10 000 calls each"
    );
}

#[test]
fn embedded_rk4_closed_loop_does_not_allocate() {
    let law = paper_controller(Matrix2::identity());
    let (q, n) = allocations_in(|| {
        let mut q = Vector3::new(6.0, 3.0, 0.0); // the paper's start, target at (6, 3)
        for _ in 0..2000 {
            q = rk4_step(|x| embedded_rate(&law, x), black_box(&q), 0.01).unwrap();
        }
        q
    });
    assert_eq!(
        n, 0,
        "2000 RK4 steps of the closed loop allocated {n} times"
    );
    // And it is the paper's loop: 20 time constants later the target is 2 m straight ahead.
    let s = feature_map(&Point2::new(q[0], q[1]), 1.0);
    assert!((s - Vector2::new(0.0, 2.0)).norm() < 1e-6, "{s}");
}

#[cfg(feature = "std")]
#[test]
fn scenario_rk4_closed_loop_does_not_allocate() {
    use evs_core::Scenario;
    let law = paper_controller(Matrix2::new(1.5, 0.4, -0.2, 0.7));
    let sc = Scenario::new(
        Point2::new(6.0, 3.0),
        Vector3::zeros(),
        law,
        0.01,
        20.0,
        1e-3,
        0.0,
    )
    .unwrap();
    let (q, n) = allocations_in(|| {
        let mut q = sc.initial_state();
        for _ in 0..sc.steps {
            q = rk4_step(|x| sc.closed_loop_rate(x), black_box(&q), sc.dt).unwrap();
        }
        q
    });
    assert_eq!(
        n, 0,
        "{} RK4 steps of Scenario::closed_loop_rate allocated {n} times",
        sc.steps
    );
    assert!(q.iter().all(|v| v.is_finite()));
}

/// The general stack path allocates its workspace once per trajectory, never per step: a run
/// ten times longer (recording only its first and last samples) makes as many allocations.
#[cfg(feature = "std")]
#[test]
fn stack_simulation_allocates_per_trajectory_not_per_step() {
    use evs_core::stack::{
        Inversion, Robot, Sensor, SensorModel, Stack, StackController, StackScenario,
        simulate_stack,
    };
    use nalgebra::{DMatrix, DVector};
    let run = |duration: f64,
               robot: Robot,
               landmarks: Vec<[f64; 3]>,
               sensors: Vec<Sensor>,
               desired: Vec<f64>,
               pose: &[f64]| {
        let stack = Stack::new(robot, landmarks, sensors).unwrap();
        let k = stack.features();
        let c = StackController::new(
            &stack,
            DMatrix::identity(k, k),
            DVector::from_vec(desired),
            Inversion::Auto,
            1e8,
            1e-3,
        )
        .unwrap();
        let sc = StackScenario::new(stack, c, pose, 0.01, duration, 1e-3, 0.0).unwrap();
        let (tr, n) = allocations_in(|| simulate_stack(&sc, sc.steps + 1));
        assert_eq!(
            tr.outcome.samples,
            sc.steps + 1,
            "the run must not stop early"
        );
        n
    };
    let paper = |duration| {
        let sensors = vec![
            Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0),
            Sensor::new(SensorModel::Range, 0),
        ];
        run(
            duration,
            Robot::unicycle(),
            vec![[6.0, 3.0, 0.0]],
            sensors,
            vec![0.0, 2.0],
            &[0.0, 0.0, 0.0],
        )
    };
    // A tall stack (6×2): the QR least-squares path.
    let tall = |duration| {
        let landmarks = vec![[6.0, 3.0, 0.0], [7.0, 2.0, 0.0], [6.5, 4.0, 0.0]];
        let sensors = (0..3)
            .flat_map(|i| {
                [
                    Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, i),
                    Sensor::new(SensorModel::Range, i),
                ]
            })
            .collect();
        let s0 = [
            0.5,
            45f64.sqrt(),
            2.0 / 7.0,
            53f64.sqrt(),
            4.0 / 6.5,
            58.25f64.sqrt(),
        ];
        run(
            duration,
            Robot::unicycle(),
            landmarks,
            sensors,
            s0.to_vec(),
            &[0.0, 0.0, 0.0],
        )
    };
    assert_eq!(
        paper(2.0),
        paper(20.0),
        "paper stack: allocations grew with the number of steps"
    );
    assert_eq!(
        tall(2.0),
        tall(20.0),
        "tall stack: allocations grew with the number of steps"
    );
}
