//! Criterion benches of the core's hot paths on the paper's Section 5 scenario: one evaluation
//! of the control law, one RK4 step of the closed loop, and a whole 2000-step simulation; and
//! the same two steps through the general-stack path (`stack` group) at several stack sizes.
//!
//! `cargo bench -p evs-core` (add `-- --warm-up-time 1 --measurement-time 3` for a quick run).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use evs_core::controller::{Controller, Gain};
use evs_core::integrator::rk4_step;
use evs_core::simulation::{Scenario, simulate, simulate_decimated};
use nalgebra::{Point2, Vector2, Vector3};
use std::hint::black_box;

/// Target (6, 3) m, robot at the origin facing +x, λ = 1 m, s* = (0, 2 m), K = I, 0.01 s × 2000.
fn paper() -> Scenario {
    let controller = Controller::new(
        1.0,
        Gain::diagonal(1.0, 1.0).unwrap(),
        Vector2::new(0.0, 2.0),
    )
    .unwrap();
    Scenario::new(
        Point2::new(6.0, 3.0),
        Vector3::zeros(),
        controller,
        0.01,
        20.0,
        1e-3,
        0.0,
    )
    .unwrap()
}

fn controller_step(c: &mut Criterion) {
    let sc = paper();
    // The features at the paper's start: γ = 0.5, δ = √45.
    let s = Vector2::new(0.5, 45f64.sqrt());
    let mut group = c.benchmark_group("controller");
    group.bench_function("step_unchecked", |b| {
        b.iter(|| black_box(&sc.controller).step_unchecked(black_box(&s)))
    });
    group.bench_function("step", |b| {
        b.iter(|| black_box(&sc.controller).step(black_box(&s)))
    });
    group.finish();
}

fn closed_loop_rk4_step(c: &mut Criterion) {
    let sc = paper();
    let q = sc.initial_state();
    let mut group = c.benchmark_group("closed_loop");
    // Four evaluations of h, the control law and the landmark kinematics.
    group.bench_function("rk4_step", |b| {
        b.iter(|| {
            let sc = black_box(&sc);
            rk4_step(|x| sc.closed_loop_rate(x), black_box(&q), black_box(sc.dt))
        })
    });
    group.finish();
}

fn whole_simulation(c: &mut Criterion) {
    let sc = paper();
    let mut group = c.benchmark_group("simulate");
    group.throughput(Throughput::Elements(sc.steps as u64));
    group.bench_function("paper_2000_steps", |b| b.iter(|| simulate(black_box(&sc))));
    // The same loop recording only the first and last samples: what the history costs.
    group.bench_function("paper_2000_steps_no_history", |b| {
        b.iter(|| simulate_decimated(black_box(&sc), sc.steps + 1))
    });
    group.finish();
}

/// The general-stack path (`evs_core::stack`) at four sizes `k × m`: the paper's 2×2 through
/// the general code, a unicycle on 3 landmarks with bearing + range each (6×2, pseudo-inverse),
/// a free flyer on 4 and on 8 image points (8×6, 16×6). One controller step is `s = h(ℓ(g))`,
/// `J = J_h J_ℓ M` and the inversion with `cond J` (through the public, allocating API); one
/// RK4 step is four of them (without `cond J`) plus the chart; a 200-step simulation (`cond J`
/// at every sample) is what one batch row of 200 steps costs.
fn stack_paths(c: &mut Criterion) {
    use evs_core::stack::{
        Inversion, Robot, Sensor, SensorModel, Stack, StackController, StackScenario,
        simulate_stack,
    };
    use nalgebra::{DMatrix, DVector};

    let bearing_range = |landmarks: &[[f64; 3]]| {
        let sensors = (0..landmarks.len())
            .flat_map(|l| {
                [
                    Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, l),
                    Sensor::new(SensorModel::Range, l),
                ]
            })
            .collect();
        Stack::new(Robot::unicycle(), landmarks.to_vec(), sensors).unwrap()
    };
    let image_points = |n: usize| {
        let landmarks: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / n as f64;
                [5.0 + 0.3 * (i % 2) as f64, a.cos(), 0.7 * a.sin()]
            })
            .collect();
        let sensors = (0..n)
            .map(|l| Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, l))
            .collect();
        Stack::new(Robot::free_flyer(), landmarks, sensors).unwrap()
    };
    let cases = [
        (
            "paper_2x2",
            bearing_range(&[[6.0, 3.0, 0.0]]),
            vec![0.0, 2.0],
            vec![0.0; 3],
        ),
        (
            "planar_3_landmarks_6x2",
            bearing_range(&[[6.0, 3.0, 0.0], [7.0, -1.0, 0.0], [5.0, 0.5, 0.0]]),
            vec![],
            vec![0.0; 3],
        ),
        (
            "free_flyer_4_points_8x6",
            image_points(4),
            vec![],
            vec![0.0; 6],
        ),
        (
            "free_flyer_8_points_16x6",
            image_points(8),
            vec![],
            vec![0.0; 6],
        ),
    ];
    let mut group = c.benchmark_group("stack");
    for (name, stack, desired, pose) in cases {
        let k = stack.features();
        let goal: Vec<f64> = pose
            .iter()
            .enumerate()
            .map(|(i, p)| p + [0.5, 0.2, 0.1, 0.05, -0.05, 0.1][i])
            .collect();
        let desired = if desired.is_empty() {
            stack.measure(&goal).unwrap()
        } else {
            DVector::from_vec(desired)
        };
        let controller = StackController::new(
            &stack,
            DMatrix::identity(k, k),
            desired,
            Inversion::Auto,
            1e6,
            1e-3,
        )
        .unwrap();
        let sc = StackScenario::new(stack, controller, &pose, 0.01, 20.0, 1e-3, 0.0).unwrap();
        group.bench_function(format!("{name}/controller_step"), |b| {
            b.iter(|| {
                let (stack, pose) = (black_box(&sc.stack), black_box(&pose));
                let s = stack.measure(pose).unwrap();
                let j = stack.interaction_matrix(pose).unwrap();
                sc.controller.step(&j, &s)
            })
        });
        let q = sc.initial_state();
        group.bench_function(format!("{name}/rk4_step"), |b| {
            b.iter(|| black_box(&sc).rk4_step(black_box(&q)))
        });
        // A whole 200-step closed loop as a batch row runs it (cond J at every sample, only
        // the first and last samples recorded).
        let short = StackScenario {
            steps: 200,
            ..sc.clone()
        };
        group.bench_function(format!("{name}/simulate_200_steps"), |b| {
            b.iter(|| simulate_stack(black_box(&short), usize::MAX))
        });
    }
    group.finish();
}

criterion_group!(
    benches,
    controller_step,
    closed_loop_rk4_step,
    whole_simulation,
    stack_paths
);
criterion_main!(benches);
