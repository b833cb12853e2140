//! Throughput of the stack batch on the four-point free flyer (8×6 `J`, proportional law,
//! current interaction, ideal loop) from low-discrepancy starts: the SIMD engine and the general
//! loop, alternately in one run, median of 5 each.
//! `cargo run --release -p evs-core --example stack_throughput -- [N] [threads] [inversion]`
//! (`inversion`: `auto` or `pinv`). `EVS_GEOMETRY=paper` runs the paper's 2 × 2 stack instead,
//! `EVS_GEOMETRY=visp` the task of `benches/bench_stack_ibvs.py` (ViSP's `tutorial-ibvs-4pts`;
//! pass `pinv`, the bench's inversion). `EVS_DIGEST=1` (set to anything) prints a hash of each
//! engine's outcomes (their `Debug` text, which round-trips every number but a NaN's payload),
//! to check that a change kept the bits; compare builds of one toolchain (`DefaultHasher`).

use evs_core::batch::BatchOptions;
use evs_core::stack::{
    Inversion, Robot, Sensor, SensorModel, Stack, StackController, StackEngine, StackGains,
    StackScenario, simulate_stack_batch_on,
};
use nalgebra::DMatrix;
use std::hash::{DefaultHasher, Hash, Hasher};
use std::time::Instant;

fn main() {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().map_or(2_000, |a| a.parse().expect("N"));
    let threads: Option<usize> = args.next().map(|a| a.parse().expect("threads"));
    let inversion = match args.next().as_deref() {
        None | Some("auto") => Inversion::Auto,
        Some("pinv") => Inversion::PseudoInverse,
        Some(other) => panic!("inversion {other:?}: auto or pinv"),
    };
    let (sc, poses) = match std::env::var("EVS_GEOMETRY").as_deref() {
        Ok("paper") => paper(n, inversion),
        Ok("visp") => visp(n, inversion),
        _ => four_points(n, inversion),
    };
    let repeats: usize = std::env::var("EVS_REPEATS").map_or(5, |r| r.parse().expect("repeats"));
    let opts = BatchOptions {
        threads,
        ..Default::default()
    };
    let all = [StackEngine::Lanes, StackEngine::General];
    // EVS_ENGINES=lanes (or general) runs one engine alone, for profiling.
    let only = std::env::var("EVS_ENGINES").unwrap_or_default();
    let engines: Vec<_> = all
        .into_iter()
        .filter(|e| only.is_empty() || format!("{e:?}").to_lowercase().starts_with(&only))
        .collect();
    let digest = std::env::var_os("EVS_DIGEST").is_some();
    let mut times = vec![Vec::new(); engines.len()];
    for round in 0..repeats {
        for (engine, times) in engines.iter().zip(&mut times) {
            let t = Instant::now();
            let out =
                simulate_stack_batch_on(&sc, &poses, StackGains::Scenario, &opts, *engine).unwrap();
            times.push(t.elapsed().as_secs_f64());
            if digest && round == 0 {
                let mut h = DefaultHasher::new();
                format!("{out:?}").hash(&mut h);
                println!("{engine:?}: outcomes digest {:016x}", h.finish());
            }
            std::hint::black_box(out);
        }
    }
    for (engine, times) in engines.iter().zip(&mut times) {
        times.sort_by(f64::total_cmp);
        let median = times[times.len() / 2];
        println!(
            "{engine:?}: {n} trajectories × {} steps, {} ({threads:?} threads): \
             median {median:.3} s (best {:.3} s), {:.3} M trajectory-steps/s",
            sc.steps,
            inversion.name(),
            times[0],
            (n * sc.steps) as f64 / median / 1e6
        );
    }
}

/// The free flyer on four image points, low-discrepancy starts around the origin.
fn four_points(n: usize, inversion: Inversion) -> (StackScenario, Vec<f64>) {
    let landmarks: Vec<[f64; 3]> = (0..4)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / 4.0;
            [5.0 + 0.3 * (i % 2) as f64, a.cos(), 0.7 * a.sin()]
        })
        .collect();
    let goal = [0.5, 0.2, 0.1, 0.05, -0.05, 0.1];
    let task = Flyer {
        gain: 1.0,
        duration: 5.0,
        tolerance: 1e-3,
    };
    let sc = task.scenario(landmarks, &goal, inversion);
    (sc, box_starts(n, [1.0, 0.6, 0.6, 0.2, 0.2, 0.3]))
}

/// ViSP's four-point task as `benches/bench_stack_ibvs.py`'s `scenario()` states it at its
/// default 1000 steps (`λ = 0.5`, 10 s, tolerance 1e-9; landmarks and goal as in
/// `benches/ibvs_4pts_sweep.toml`), starts in the bench's 5 cm box around the start with
/// rotations up to 5°.
fn visp(n: usize, inversion: Inversion) -> (StackScenario, Vec<f64>) {
    let landmarks = vec![
        [
            0.9696853718904258,
            -0.16416751942597954,
            0.23740562112189115,
        ],
        [1.0142151663526089, -0.2902486543924129, 0.08867551384454211],
        [
            1.030314628109574,
            -0.13583248057402023,
            -0.03740562112189118,
        ],
        [
            0.985784833647391,
            -0.009751345607586922,
            0.11132448615545787,
        ],
    ];
    let goal = [
        0.27132274952891344,
        -0.21037298158861942,
        -0.06698672923318683,
        0.8726646259971648,
        -0.17453292519943298,
        0.17453292519943306,
    ];
    let task = Flyer {
        gain: 0.5,
        duration: 10.0,
        tolerance: 1e-9,
    };
    let sc = task.scenario(landmarks, &goal, inversion);
    let spread = 2.0 * 5f64.to_radians() / 3f64.sqrt();
    (sc, box_starts(n, [0.1, 0.1, 0.1, spread, spread, spread]))
}

/// The free flyer servoing four image points to their view from `goal` (proportional law,
/// scalar gain, current interaction, dt = 0.01, start at the origin).
struct Flyer {
    gain: f64,
    duration: f64,
    tolerance: f64,
}

impl Flyer {
    fn scenario(
        &self,
        landmarks: Vec<[f64; 3]>,
        goal: &[f64],
        inversion: Inversion,
    ) -> StackScenario {
        let sensors = (0..4)
            .map(|l| Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, l))
            .collect();
        let stack = Stack::new(Robot::free_flyer(), landmarks, sensors).unwrap();
        let desired = stack.measure(goal).unwrap();
        let gain = DMatrix::identity(8, 8) * self.gain;
        let controller = StackController::new(&stack, gain, desired, inversion, 1e6, 1e-3).unwrap();
        StackScenario::new(
            stack,
            controller,
            &[0.0; 6],
            0.01,
            self.duration,
            self.tolerance,
            0.0,
        )
        .unwrap()
    }
}

/// `n` low-discrepancy 6-dof starts (additive recurrences) in the box `±widths / 2` around the
/// origin.
fn box_starts(n: usize, widths: [f64; 6]) -> Vec<f64> {
    const STEPS: [f64; 6] = [
        0.618_033_988_7,
        0.754_877_666_2,
        0.569_840_290_9,
        0.412_454_033_6,
        0.303_123_897_1,
        0.245_122_333_9,
    ];
    (0..n)
        .flat_map(|i| (0..6).map(move |k| widths[k] * ((i as f64 * STEPS[k]).fract() - 0.5)))
        .collect()
}

/// The paper's unicycle with a bearing and a range of one target (2 × 2), 20 s at dt = 0.01,
/// starts in the 3–8 m annulus around the target facing it within ±30°.
fn paper(n: usize, inversion: Inversion) -> (StackScenario, Vec<f64>) {
    let sensors = vec![
        Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0),
        Sensor::new(SensorModel::Range, 0),
    ];
    let stack = Stack::new(Robot::unicycle(), vec![[6.0, 3.0, 0.0]], sensors).unwrap();
    let desired = nalgebra::DVector::from_vec(vec![0.0, 2.0]);
    let controller = StackController::new(
        &stack,
        DMatrix::identity(2, 2),
        desired,
        inversion,
        1e8,
        1e-3,
    )
    .unwrap();
    let sc = StackScenario::new(stack, controller, &[0.0; 3], 0.01, 20.0, 1e-3, 0.0).unwrap();
    let mut poses = Vec::with_capacity(3 * n);
    for i in 0..n {
        let f = |a: f64| (i as f64 * a).fract();
        let (r, phi) = (
            (9.0 + 55.0 * f(0.618_033_988_7)).sqrt(),
            std::f64::consts::TAU * f(0.754_877_666_2),
        );
        let (x, y) = (6.0 + r * phi.cos(), 3.0 + r * phi.sin());
        let heading = (3.0 - y).atan2(6.0 - x) + (f(0.569_840_290_9) - 0.5) * 60f64.to_radians();
        poses.extend_from_slice(&[x, y, heading]);
    }
    (sc, poses)
}
