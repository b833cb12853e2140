//! Throughput of the real loop of a stack (`simulate_stack_real_batch`) on the workloads of
//! `benches/bench_stack_real.py`: the paper's `[Bearing, Range]` unicycle (pixel noise 1 px,
//! sonar noise 1 cm, a 0.05 s control period, latency 1, 2000 steps) or the four-point free
//! flyer (pixel noise 0.5 px, principal point (320, 240), a 0.02 s period, latency 1, depths
//! at the desired pose, 600 steps), from low-discrepancy starts; median of `EVS_REPEATS` (5).
//! `cargo run --release -p evs-core --example stack_real_throughput -- [paper|flyer] [N]
//! [threads]`. `EVS_STACK_ENGINE=general` runs the scalar loop instead of the lanes.

use evs_core::batch::BatchOptions;
use evs_core::realism::Timing;
use evs_core::sensors::{Camera, Sonar};
use evs_core::stack::measure::{CameraModel, Measurement, SensorRealism};
use evs_core::stack::{
    Inversion, Robot, Sensor, SensorModel, Stack, StackController, StackGains, StackRealism,
    StackScenario, simulate_stack_real_batch,
};
use nalgebra::{DMatrix, DVector};
use std::time::Instant;

fn main() {
    let mut args = std::env::args().skip(1);
    let workload = args.next().unwrap_or_else(|| "paper".into());
    let n: usize = args.next().map_or(2_000, |a| a.parse().expect("N"));
    let threads: Option<usize> = args.next().map(|a| a.parse().expect("threads"));
    let (sc, real, poses) = match workload.as_str() {
        "paper" => paper(n),
        "flyer" => flyer(n),
        other => panic!("workload {other:?}: paper or flyer"),
    };
    let repeats: usize = std::env::var("EVS_REPEATS").map_or(5, |r| r.parse().expect("repeats"));
    let opts = BatchOptions {
        threads,
        ..Default::default()
    };
    let mut times = Vec::new();
    for _ in 0..repeats {
        let t = Instant::now();
        let out = simulate_stack_real_batch(&sc, &real, &poses, StackGains::Scenario, 0, 0, &opts)
            .unwrap();
        times.push(t.elapsed().as_secs_f64());
        std::hint::black_box(out);
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let engine = std::env::var("EVS_STACK_ENGINE").unwrap_or_else(|_| "lanes".into());
    println!(
        "{workload} ({engine}): {n} trajectories × {} steps ({threads:?} threads): median \
         {median:.3} s (best {:.3} s), {:.3} M trajectory-steps/s",
        sc.steps,
        times[0],
        (n * sc.steps) as f64 / median / 1e6
    );
}

/// `(f(i a) − ½)` for the low-discrepancy starts.
fn weyl(i: usize, a: f64) -> f64 {
    (i as f64 * a).fract() - 0.5
}

fn paper(n: usize) -> (StackScenario, StackRealism, Vec<f64>) {
    let sensors = vec![
        Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0),
        Sensor::new(SensorModel::Range, 0),
    ];
    let stack = Stack::new(Robot::unicycle(), vec![[6.0, 3.0, 0.0]], sensors).unwrap();
    let controller = StackController::new(
        &stack,
        DMatrix::identity(2, 2),
        DVector::from_vec(vec![0.0, 2.0]),
        Inversion::Auto,
        1e8,
        1e-3,
    )
    .unwrap();
    let sc = StackScenario::new(stack, controller, &[0.0; 3], 0.01, 20.0, 1e-3, 0.0).unwrap();
    let cam = Camera {
        pixel_noise: 1.0,
        ..Camera::default()
    };
    let sonar = Sonar {
        range_noise: 0.01,
        ..Sonar::default()
    };
    let real = StackRealism {
        sensors: vec![
            SensorRealism {
                measurement: Measurement::Camera(CameraModel::from_camera(&cam)),
                ..Default::default()
            },
            SensorRealism {
                measurement: Measurement::Sonar(sonar),
                ..Default::default()
            },
        ],
        timing: Some(Timing {
            steps_per_sample: 5,
            latency: 1,
        }),
        ..Default::default()
    };
    // Starts 3–8 m from the target, facing it within ±30°.
    let mut poses = Vec::with_capacity(3 * n);
    for i in 0..n {
        let r = 5.5 + 5.0 * weyl(i, 0.618_033_988_7);
        let a = std::f64::consts::TAU * (weyl(i, 0.754_877_666_2) + 0.5);
        let (x, y) = (6.0 - r * a.cos(), 3.0 - r * a.sin());
        let heading = a + 60f64.to_radians() * weyl(i, 0.569_840_290_9);
        poses.extend_from_slice(&[x, y, heading]);
    }
    (sc, real, poses)
}

fn flyer(n: usize) -> (StackScenario, StackRealism, Vec<f64>) {
    let landmarks = vec![
        [3.0, 0.5, 0.5],
        [3.0, -0.5, 0.5],
        [3.0, -0.5, -0.5],
        [3.0, 0.5, -0.5],
    ];
    let sensors = (0..4)
        .map(|l| Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, l))
        .collect();
    let stack = Stack::new(Robot::free_flyer(), landmarks, sensors).unwrap();
    let goal = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let desired = stack.measure(&goal).unwrap();
    let controller = StackController::new(
        &stack,
        DMatrix::identity(8, 8),
        desired,
        Inversion::PseudoInverse,
        1e6,
        1e-3,
    )
    .unwrap();
    let sc = StackScenario::new(stack, controller, &[0.0; 6], 0.01, 6.0, 0.01, 0.0).unwrap();
    let cam = SensorRealism {
        measurement: Measurement::Camera(CameraModel {
            pixel_noise: 0.5,
            principal_point: [320.0, 240.0],
            ..CameraModel::default()
        }),
        ..Default::default()
    };
    let real = StackRealism {
        sensors: vec![cam; 4],
        timing: Some(Timing {
            steps_per_sample: 2,
            latency: 1,
        }),
        desired_pose: Some(goal.to_vec()),
        ..Default::default()
    };
    let mut poses = Vec::with_capacity(6 * n);
    for i in 0..n {
        poses.extend_from_slice(&[
            0.6 * weyl(i, 0.618_033_988_7),
            0.6 * weyl(i, 0.754_877_666_2),
            0.6 * weyl(i, 0.569_840_290_9),
            0.2 * weyl(i, 0.412_454_033_6),
            0.2 * weyl(i, 0.303_123_897_1),
            0.2 * weyl(i, 0.245_122_333_9),
        ]);
    }
    (sc, real, poses)
}
