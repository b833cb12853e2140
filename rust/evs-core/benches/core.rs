//! Criterion benches of the core's hot paths on the paper's Section 5 scenario: one evaluation
//! of the control law, one RK4 step of the closed loop, and a whole 2000-step simulation.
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
    let controller = Controller::new(1.0, Gain::diagonal(1.0, 1.0).unwrap(), Vector2::new(0.0, 2.0)).unwrap();
    Scenario::new(Point2::new(6.0, 3.0), Vector3::zeros(), controller, 0.01, 20.0, 1e-3, 0.0).unwrap()
}

fn controller_step(c: &mut Criterion) {
    let sc = paper();
    // The features at the paper's start: γ = 0.5, δ = √45.
    let s = Vector2::new(0.5, 45f64.sqrt());
    let mut group = c.benchmark_group("controller");
    group.bench_function("step_unchecked", |b| {
        b.iter(|| black_box(&sc.controller).step_unchecked(black_box(&s)))
    });
    group.bench_function("step", |b| b.iter(|| black_box(&sc.controller).step(black_box(&s))));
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

criterion_group!(benches, controller_step, closed_loop_rk4_step, whole_simulation);
criterion_main!(benches);
