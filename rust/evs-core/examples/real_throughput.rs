//! Throughput of the real loop (`simulate_batch_real`) on the paper's scenario with random
//! starts and gains: noisy camera and sonar, a 0.05 s control period, latency 1, and
//! optionally scaled saturation.
//! `cargo run --release -p evs-core --example real_throughput -- [N] [threads] [scale|clamp|none]`

use evs_core::batch::{BatchGains, BatchOptions, simd_target};
use evs_core::realism::{Actuator, Realism, Saturation, Timing, simulate_batch_real};
use evs_core::sensors::{Camera, Sonar};
use evs_core::{Controller, Gain, Scenario};
use nalgebra::{Point2, Vector2, Vector3};
use std::time::Instant;

fn main() {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().map_or(20_000, |a| a.parse().expect("N"));
    let threads: Option<usize> = args
        .next()
        .and_then(|a| (a != "all").then(|| a.parse().expect("threads")));
    let limits = args.next().unwrap_or_else(|| "scale".into());
    let c = Controller::new(
        1.0,
        Gain::diagonal(1.0, 1.0).unwrap(),
        Vector2::new(0.0, 2.0),
    )
    .unwrap();
    let sc = Scenario::new(
        Point2::new(6.0, 3.0),
        Vector3::zeros(),
        c,
        0.01,
        20.0,
        1e-3,
        0.0,
    )
    .unwrap();
    let mode = match limits.as_str() {
        "scale" => Some(Saturation::Scale),
        "clamp" => Some(Saturation::Clamp),
        _ => None,
    };
    let real = Realism {
        camera: Camera {
            pixel_noise: 1.0,
            ..Camera::default()
        },
        sonar: Sonar {
            range_noise: 0.01,
            ..Sonar::default()
        },
        timing: Some(Timing::from_period(0.05, sc.dt, 1).unwrap()),
        actuator: mode.map_or(Actuator::default(), |mode| Actuator {
            v_max: 0.5,
            w_max: 1.0,
            mode,
        }),
        ..Realism::default()
    };
    // A low-discrepancy spread of starts on an annulus 3–8 m around the target, facing it ±0.5 rad.
    let (mut poses, mut gains) = (Vec::with_capacity(3 * n), Vec::with_capacity(2 * n));
    for i in 0..n {
        let f = |a: f64| (i as f64 * a).fract();
        let (rho, phi) = (
            3.0 + 5.0 * f(0.618_033_988_7),
            std::f64::consts::TAU * f(0.754_877_666_2),
        );
        let (x, y) = (6.0 + rho * phi.cos(), 3.0 + rho * phi.sin());
        poses.extend_from_slice(&[x, y, (3.0 - y).atan2(6.0 - x) + (f(0.569_840_290_9) - 0.5)]);
        gains.extend_from_slice(&[
            0.5 + 1.5 * f(0.412_454_033_6),
            0.5 + 1.5 * f(0.303_123_897_1),
        ]);
    }
    let opts = BatchOptions {
        threads,
        ..Default::default()
    };
    let mut times = Vec::new();
    let mut checksum = 0u64;
    for _ in 0..5 {
        let t = Instant::now();
        let out = simulate_batch_real(
            &sc,
            &real,
            &poses,
            BatchGains::Diagonal(&gains),
            0,
            0,
            &opts,
        )
        .unwrap();
        times.push(t.elapsed().as_secs_f64());
        // Every bit of every outcome, so that a change of arithmetic shows.
        checksum = out.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, o| {
            format!("{o:?}")
                .bytes()
                .fold(h, |h, b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3))
        });
        std::hint::black_box(out);
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    println!(
        "{} trajectories × {} steps on {:?} threads ({}, limits {}): median {:.3} s, \
         best {:.3} s, {:.1} M trajectory-steps/s (median); checksum {:016x}",
        n,
        sc.steps,
        threads,
        simd_target(),
        limits,
        median,
        times[0],
        (n * sc.steps) as f64 / median / 1e6,
        checksum
    );
}
