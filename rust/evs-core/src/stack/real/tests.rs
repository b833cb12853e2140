use super::*;
use crate::controller::{Controller, Gain};
use crate::realism::{Realism, simulate_real};
use crate::sensors::{Calibration, Camera, Sonar};
use crate::simulation::Scenario;
use crate::stack::fixtures::*;
use crate::stack::measure::{CameraModel, Measurement, RangeSensor, SensorCalibration};
use crate::stack::{Inversion, Robot, Sensor, SensorModel, simulate_stack};
use nalgebra::{Point2, Vector2, Vector3};

/// The paper's 2×2 scenario: target (6, 3), s* = (0, 2), `K = diag(k₁, k₂)`, dt 0.01.
fn paper_2x2(k: [f64; 2], desired: [f64; 2], duration: f64) -> Scenario {
    let c = Controller::new(
        1.0,
        Gain::diagonal(k[0], k[1]).unwrap(),
        Vector2::new(desired[0], desired[1]),
    )
    .unwrap();
    Scenario::new(
        Point2::new(6.0, 3.0),
        Vector3::zeros(),
        c,
        0.01,
        duration,
        1e-3,
        0.0,
    )
    .unwrap()
}

/// The same loop as the stack `[Bearing, Range]` on a unicycle (exact inversion: LU).
fn paper_stack_scenario(k: [f64; 2], desired: [f64; 2], duration: f64) -> StackScenario {
    let stack = paper_stack();
    let c = StackController::new(
        &stack,
        DMatrix::from_diagonal(&DVector::from_vec(k.to_vec())),
        DVector::from_vec(desired.to_vec()),
        Inversion::Exact,
        f64::INFINITY,
        0.0,
    )
    .unwrap();
    StackScenario::new(stack, c, &[0.0, 0.0, 0.0], 0.01, duration, 1e-3, 0.0).unwrap()
}

/// The 2×2 realism as a stack realism: the camera on the bearing, the sonar on the range.
fn as_stack(r: &Realism) -> StackRealism {
    assert_eq!(r.camera.offset, Vector2::zeros());
    StackRealism {
        sensors: vec![
            SensorRealism {
                measurement: Measurement::Camera(CameraModel::from_camera(&r.camera)),
                calibration: SensorCalibration {
                    focal_mm: r.calibration.focal_mm,
                    ..Default::default()
                },
            },
            SensorRealism {
                measurement: Measurement::Sonar(r.sonar),
                calibration: SensorCalibration {
                    speed_of_sound: r.calibration.speed_of_sound,
                    ring_radius: r.calibration.ring_radius,
                    ..Default::default()
                },
            },
        ],
        timing: r.timing,
        actuator: StackActuator::from_actuator(&r.actuator),
        desired_pose: None,
        landmark_motion: vec![LandmarkMotion::from_target(&r.target)],
        feedforward: r.feedforward,
        baseline: r.baseline,
    }
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a.is_nan() && b.is_nan()) || (a - b).abs() <= tol * (1.0 + b.abs())
}

/// The 2×2 real loop and the stack real loop of the same realism: same status and sample
/// count, the same numbers to round-off, sample by sample.
fn assert_same_as_2x2(name: &str, real: &Realism, k: [f64; 2], desired: [f64; 2], seed: u64) {
    assert_same_as_2x2_under(name, real, k, desired, seed, None);
}

/// [`assert_same_as_2x2`], under the barrier law of a view `fov` and `δ_min` if `barrier`
/// (the 2×2 law and the stack's map method).
fn assert_same_as_2x2_under(
    name: &str,
    real: &Realism,
    k: [f64; 2],
    desired: [f64; 2],
    seed: u64,
    barrier: Option<(Option<f64>, f64)>,
) {
    let mut sc = paper_2x2(k, desired, 10.0);
    let mut ssc = paper_stack_scenario(k, desired, 10.0);
    if let Some((fov, dmin)) = barrier {
        let set = crate::safe::SafeSet::from_fov(fov, 1.0, dmin).unwrap();
        sc.controller = sc.controller.with_barrier(set).unwrap();
        let b = crate::stack::StackBarrier::new(&ssc.stack, fov, dmin, 1.0)
            .unwrap()
            .with_method(crate::stack::BarrierMethod::Map);
        ssc.controller = ssc.controller.clone().with_barrier(&ssc.stack, b).unwrap();
    }
    let a = simulate_real(&sc, real, &sc.controller, seed, 3, 1);
    let b = simulate_stack_real(&ssc, &as_stack(real), seed, 3, 1).unwrap();
    let (oa, ob) = (a.outcome, &b.trajectory.outcome);
    assert_eq!(oa.status, ob.status, "{name}");
    assert_eq!(oa.samples, ob.samples, "{name}");
    let tol = 1e-8;
    for i in 0..3 {
        assert!(
            close(ob.final_pose[i], oa.final_pose[i], tol),
            "{name}: {oa:?} {ob:?}"
        );
    }
    for i in 0..2 {
        assert!(
            close(ob.final_features[i], oa.final_features[i], tol),
            "{name}: {oa:?} {ob:?}"
        );
        assert!(
            close(ob.peak_input[i], oa.peak_input[i], tol),
            "{name}: {oa:?} {ob:?}"
        );
    }
    for i in 0..2 {
        assert!(close(ob.final_error[i], oa.final_error[i], tol), "{name}");
    }
    assert!(close(ob.path_length, oa.path_length, tol), "{name}");
    assert!(close(ob.min_range, oa.min_range, tol), "{name}");
    assert!(
        close(ob.convergence_time, oa.convergence_time, 1e-12)
            || (ob.convergence_time - oa.convergence_time).abs() <= sc.dt * 1.000001,
        "{name}: {} vs {}",
        ob.convergence_time,
        oa.convergence_time
    );
    // Sample by sample: the controller's readings and the true features.
    let ha = a.history.unwrap();
    let hb = &b.trajectory;
    let rows = ha.t.len().min(hb.time.len());
    assert!(rows + 1 >= ha.t.len(), "{name}");
    assert_eq!(ha.t.is_empty(), hb.time.is_empty(), "{name}");
    for r in 0..rows {
        for c in 0..2 {
            assert!(
                close(hb.features[2 * r + c], ha.s[2 * r + c], tol),
                "{name} row {r}"
            );
            assert!(
                close(b.measured[2 * r + c], a.measured[2 * r + c], tol),
                "{name} row {r}"
            );
            assert!(
                close(hb.controls[2 * r + c], ha.u[2 * r + c], tol),
                "{name} row {r}"
            );
        }
    }
}

/// Realism settings that exercise every part of the 2×2 real loop.
fn realism_cases() -> Vec<(&'static str, Realism)> {
    let noisy_cam = Camera {
        pixel_noise: 2.0,
        ..Camera::default()
    };
    let sonar = Sonar {
        speed_of_sound: 340.0,
        ring_radius: 0.1,
        transducers: 12,
        beam_width: 25f64.to_radians(),
        range_noise: 0.01,
        range_resolution: 0.005,
        max_range: 20.0,
    };
    let cases: Vec<(&'static str, Realism)> = vec![
        ("ideal digital", Realism::default()),
        (
            "pixel noise",
            Realism {
                camera: noisy_cam,
                ..Realism::default()
            },
        ),
        (
            "quantized pixels",
            Realism {
                camera: Camera {
                    quantize: true,
                    pixels_per_mm: 20.0,
                    ..noisy_cam
                },
                ..Realism::default()
            },
        ),
        (
            "focal and pixel pitch",
            Realism {
                camera: Camera {
                    focal_mm: 3.0,
                    pixels_per_mm: 200.0,
                    ..Camera::default()
                },
                ..Realism::default()
            },
        ),
        (
            "wide fov",
            Realism {
                camera: Camera {
                    fov: Some(1.2),
                    ..Camera::default()
                },
                ..Realism::default()
            },
        ),
        (
            "narrow fov: lost at the start",
            Realism {
                camera: Camera {
                    fov: Some(0.8),
                    ..Camera::default()
                },
                ..Realism::default()
            },
        ),
        (
            "sonar ToF, ring, beams, noise, quantization",
            Realism {
                sonar,
                ..Realism::default()
            },
        ),
        (
            "sonar between beams: holds its range",
            Realism {
                sonar: Sonar {
                    transducers: 6,
                    beam_width: 20f64.to_radians(),
                    ..Sonar::default()
                },
                ..Realism::default()
            },
        ),
        (
            "sonar max range: never an echo",
            Realism {
                sonar: Sonar {
                    max_range: 5.0,
                    ..Sonar::default()
                },
                ..Realism::default()
            },
        ),
        (
            "calibration errors",
            Realism {
                sonar,
                calibration: Calibration {
                    focal_mm: Some(5.6),
                    speed_of_sound: Some(351.0),
                    ring_radius: Some(0.13),
                    camera_offset: None,
                },
                ..Realism::default()
            },
        ),
        (
            "period and latency",
            Realism {
                timing: Some(Timing {
                    steps_per_sample: 5,
                    latency: 2,
                }),
                ..Realism::default()
            },
        ),
        (
            "clamp",
            Realism {
                actuator: Actuator {
                    v_max: 0.3,
                    w_max: 0.2,
                    mode: Saturation::Clamp,
                },
                ..Realism::default()
            },
        ),
        (
            "scale",
            Realism {
                actuator: Actuator {
                    v_max: 0.3,
                    w_max: 0.2,
                    mode: Saturation::Scale,
                },
                ..Realism::default()
            },
        ),
        (
            "linear target",
            Realism {
                target: crate::realism::TargetMotion::Linear {
                    velocity: Vector2::new(0.2, -0.1),
                },
                ..Realism::default()
            },
        ),
        (
            "linear target, feed-forward, period and latency",
            Realism {
                target: crate::realism::TargetMotion::Linear {
                    velocity: Vector2::new(0.2, -0.1),
                },
                feedforward: true,
                timing: Some(Timing {
                    steps_per_sample: 4,
                    latency: 1,
                }),
                ..Realism::default()
            },
        ),
        (
            "circular target about its own centre, feed-forward",
            Realism {
                target: crate::realism::TargetMotion::Circular {
                    center: None,
                    radius: 0.5,
                    rate: 0.4,
                    phase: 0.3,
                },
                feedforward: true,
                ..Realism::default()
            },
        ),
        (
            "circular target with an explicit centre",
            Realism {
                target: crate::realism::TargetMotion::Circular {
                    center: Some(Point2::new(6.5, 2.5)),
                    radius: 0.7,
                    rate: -0.3,
                    phase: 1.0,
                },
                ..Realism::default()
            },
        ),
        (
            "everything",
            Realism {
                camera: Camera {
                    quantize: true,
                    fov: Some(1.4),
                    ..noisy_cam
                },
                sonar,
                calibration: Calibration {
                    focal_mm: Some(5.2),
                    speed_of_sound: Some(345.0),
                    ring_radius: None,
                    camera_offset: None,
                },
                timing: Some(Timing {
                    steps_per_sample: 3,
                    latency: 1,
                }),
                actuator: Actuator {
                    v_max: 0.8,
                    w_max: 0.5,
                    mode: Saturation::Scale,
                },
                ..Realism::default()
            },
        ),
    ];
    cases
}

#[test]
fn paper_stack_equals_the_2x2_real_loop() {
    let cases = realism_cases();
    let mut statuses = std::collections::BTreeSet::new();
    for (name, real) in &cases {
        for (k, desired) in [([1.0, 1.0], [0.0, 2.0]), ([2.0, 0.7], [0.2, 1.5])] {
            assert_same_as_2x2(name, real, k, desired, 11);
        }
        let sc = paper_2x2([1.0, 1.0], [0.0, 2.0], 10.0);
        statuses.insert(
            simulate_real(&sc, real, &sc.controller, 11, 3, 0)
                .outcome
                .status
                .name(),
        );
    }
    // The cases reach more than one status, so the statuses are compared, not assumed.
    assert!(statuses.len() >= 2, "{statuses:?}");
}

#[test]
fn paper_stack_under_the_map_barrier_equals_the_2x2_barrier_real_loop() {
    // The 2×2 barrier law (crate::safe) and the stack's map method, through every part of the
    // real loop: a 1.2 rad view and δ_min = 0.3, with and without a bound on the bearing.
    for (name, real) in &realism_cases() {
        for (k, desired) in [([1.0, 1.0], [0.0, 2.0]), ([2.0, 0.7], [0.2, 1.5])] {
            for barrier in [(Some(1.2), 0.3), (None, 0.5)] {
                let label = format!("{name}, barrier {barrier:?}");
                assert_same_as_2x2_under(&label, real, k, desired, 11, Some(barrier));
            }
        }
    }
}

#[test]
fn zero_noise_is_the_noiseless_run_bit_for_bit() {
    // Noise σ = 0 adds exactly nothing: any seed gives the same run, to the bit.
    let sc = four_points(false);
    let real = four_point_realism(0.0, None);
    let a = simulate_stack_real(&sc, &real, 0, 0, 7).unwrap();
    let b = simulate_stack_real(&sc, &real, 12345, 678, 7).unwrap();
    assert_eq!(a, b);
    let noisy = simulate_stack_real(&sc, &four_point_realism(0.5, None), 12345, 678, 7).unwrap();
    assert_ne!(a.trajectory.poses, noisy.trajectory.poses);
    // And with exact sensors every step: the same as the noiseless camera up to the pixel
    // round trip λ (f y / x) / f (round-off), and a plain range of σ = 0 is exact.
    let exact = StackRealism {
        desired_pose: real.desired_pose.clone(),
        ..Default::default()
    };
    let e = simulate_stack_real(&sc, &exact, 9, 9, 7).unwrap();
    assert_eq!(e.trajectory.outcome.status, a.trajectory.outcome.status);
    for (x, y) in e.trajectory.poses.iter().zip(&a.trajectory.poses) {
        assert!((x - y).abs() < 1e-9, "{x} {y}");
    }
}

/// A free flyer facing a square of four points 1 m wide, 2 m ahead; desired pose 1 m from
/// the plane; `with_range`: a range sensor on point 0.
fn four_points(with_range: bool) -> StackScenario {
    let mut sensors: Vec<Sensor> = (0..4)
        .map(|l| Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, l))
        .collect();
    if with_range {
        sensors.push(Sensor::new(SensorModel::Range, 0));
    }
    let landmarks = vec![
        [3.0, 0.5, 0.5],
        [3.0, -0.5, 0.5],
        [3.0, -0.5, -0.5],
        [3.0, 0.5, -0.5],
    ];
    let stack = Stack::new(Robot::free_flyer(), landmarks, sensors).unwrap();
    let desired = stack.measure(&DESIRED).unwrap();
    let k = stack.features();
    let c = StackController::new(
        &stack,
        DMatrix::identity(k, k),
        desired,
        Inversion::Auto,
        1e6,
        1e-3,
    )
    .unwrap();
    let start = [-0.2, 0.15, -0.1, 0.05, -0.08, 0.1];
    StackScenario::new(stack, c, &start, 0.01, 12.0, 1e-4, 0.0).unwrap()
}

const DESIRED: [f64; 6] = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];

/// Cameras with `pixel_noise` on the four points (and an exact range if the stack has one),
/// the controller's depths from the desired pose.
fn four_point_realism(pixel_noise: f64, focal_hat: Option<f64>) -> StackRealism {
    let cam = SensorRealism {
        measurement: Measurement::Camera(CameraModel {
            pixel_noise,
            principal_point: [320.0, 240.0],
            ..CameraModel::default()
        }),
        calibration: SensorCalibration {
            focal_mm: focal_hat,
            ..Default::default()
        },
    };
    StackRealism {
        sensors: vec![cam; 4],
        desired_pose: Some(DESIRED.to_vec()),
        ..Default::default()
    }
}

#[test]
fn four_points_converge_through_the_real_loop_and_a_range_needs_no_depth() {
    let sc = four_points(false);
    let r = simulate_stack_real(&sc, &four_point_realism(0.0, None), 0, 0, 0).unwrap();
    let o = &r.trajectory.outcome;
    assert_eq!(o.status, Status::Converged, "{o:?}");
    assert!(
        o.final_pose
            .iter()
            .zip(DESIRED)
            .all(|(a, b)| (a - b).abs() < 1e-4),
        "{o:?}"
    );
    // Without a desired pose the depth of a point no range sees is unobservable: refused.
    let mut no_depth = four_point_realism(0.0, None);
    no_depth.desired_pose = None;
    let e = simulate_stack_real(&sc, &no_depth, 0, 0, 0).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("invalid sensors[0].calibration.depth"),
        "{e}"
    );
    // A range on point 0 fixes its depth; the others still need theirs.
    let sc5 = four_points(true);
    let mut real = four_point_realism(0.0, None);
    real.sensors.push(SensorRealism {
        measurement: Measurement::Range(RangeSensor::default()),
        ..Default::default()
    });
    let r5 = simulate_stack_real(&sc5, &real, 0, 0, 0).unwrap();
    assert_eq!(r5.trajectory.outcome.status, Status::Converged);
    real.desired_pose = None;
    let e = simulate_stack_real(&sc5, &real, 0, 0, 0).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("invalid sensors[1].calibration.depth"),
        "{e}"
    );
}

#[test]
fn a_sampled_loop_decays_as_the_zoh_discretisation_predicts() {
    // Near the goal with exact sensors sampled every T, the law u_k = J(s_k)⁻¹ K (s* − s_k) held
    // over T gives s_{k+1} = s_k + ∫₀ᵀ J(q(t)) dt u_k = s_k − T K s̃_k + O(T² ‖s̃_k‖²) (J moves by
    // O(T ‖u‖) over the hold): per sample, s̃_{k+1} = (I − T K) s̃_k to first order in s̃, not
    // the continuous loop's exp(−T K). Stable iff 0 < λ T < 2; λ T = 1.5 alternates in sign.
    for (k, samples) in [([1.0, 3.0], 50usize), ([0.5, 4.0], 40)] {
        let stack = paper_stack();
        let c = StackController::new(
            &stack,
            DMatrix::from_diagonal(&DVector::from_vec(k.to_vec())),
            DVector::from_vec(vec![0.0, 2.0]),
            Inversion::Exact,
            f64::INFINITY,
            0.0,
        )
        .unwrap();
        // At (4, 3, 0) the target (6, 3) is at γ = 0, δ = 2: start a hair off it.
        let start = [4.0 - 2e-5, 3.0 + 1e-5, 2e-6];
        let sc = StackScenario::new(stack, c, &start, 0.01, 3.0, 1e-12, 0.0).unwrap();
        let real = StackRealism {
            timing: Some(Timing {
                steps_per_sample: samples,
                latency: 0,
            }),
            ..Default::default()
        };
        let r = simulate_stack_real(&sc, &real, 0, 0, 1).unwrap();
        let h = &r.trajectory;
        let period = samples as f64 * sc.dt;
        let err = |j: usize, c: usize| h.features[2 * samples * j + c] - [0.0, 2.0][c];
        for c in 0..2 {
            let predicted = 1.0 - period * k[c];
            for j in 0..3 {
                let ratio = err(j + 1, c) / err(j, c);
                assert!(
                    (ratio - predicted).abs() < 2e-3,
                    "K {k:?} T {period} feature {c} sample {j}: {ratio} vs {predicted}"
                );
                if period * k[c] >= 1.0 {
                    assert!((ratio - (-period * k[c]).exp()).abs() > 0.5, "{ratio}");
                }
            }
        }
    }
}

#[test]
fn a_focal_error_scales_the_reached_image_and_a_mount_error_does_not() {
    // ŝ = λ (u − c) / f̂_px = (f / f̂) s: the law drives ŝ → s*, so the camera ends where
    // s = (f̂ / f) s*. For a square facing the camera that image is reached by moving along
    // the optical axis, to the depth Z* f / f̂.
    let mut sc = four_points(false);
    sc.steps = 3000; // 30 s: e⁻³⁰ of the start
    let s_star = sc.controller.desired().clone();
    for f_hat in [4.5, 5.5] {
        let r = simulate_stack_real(&sc, &four_point_realism(0.0, Some(f_hat)), 0, 0, 0).unwrap();
        let o = &r.trajectory.outcome;
        let scale = f_hat / 5.0;
        for (s, d) in o.final_features.iter().zip(s_star.iter()) {
            assert!(
                (s - scale * d).abs() < 1e-6,
                "{f_hat}: {s} vs {}",
                scale * d
            );
        }
        // Depth Z = 2 m f / f̂ from the plane at x = 3.
        let depth = 3.0 - o.final_pose[0];
        assert!((depth - 2.0 * 5.0 / f_hat).abs() < 1e-5, "{f_hat}: {depth}");
        assert_eq!(o.status, Status::NotConverged);
    }
    // The features live in each camera's frame, so a believed mount that is off changes Ĵ,
    // not ŝ: the loop still reaches s* (and the desired pose), along another path.
    let ideal = simulate_stack_real(&sc, &four_point_realism(0.0, None), 0, 0, 0).unwrap();
    let mut wrong = four_point_realism(0.0, None);
    for s in wrong.sensors.iter_mut() {
        s.calibration.mount = Some(tilted_optical([0.02, -0.01, 0.015], [0.04, -0.03, 0.05]));
    }
    let r = simulate_stack_real(&sc, &wrong, 0, 0, 0).unwrap();
    let o = &r.trajectory.outcome;
    assert_eq!(o.status, Status::Converged, "{o:?}");
    assert!(
        o.final_pose
            .iter()
            .zip(DESIRED)
            .all(|(a, b)| (a - b).abs() < 1e-4),
        "{o:?}"
    );
    let d = (o.path_length - ideal.trajectory.outcome.path_length).abs();
    assert!(d > 1e-4, "the path did not change: {d}");
}

#[test]
fn a_bearing_focal_error_moves_the_2x2_equilibrium_by_the_focal_ratio() {
    // γ̂ = (f / f̂) γ: with γ* = 0.3 the loop settles at γ = 0.3 f̂ / f, δ = δ*.
    let sc = paper_stack_scenario([1.0, 1.0], [0.3, 2.0], 20.0);
    let mut real = as_stack(&Realism::default());
    real.sensors[0].calibration.focal_mm = Some(6.0);
    let o = simulate_stack_real(&sc, &real, 0, 0, 0)
        .unwrap()
        .trajectory
        .outcome;
    assert!((o.final_features[0] - 0.36).abs() < 1e-6, "{o:?}");
    assert!((o.final_features[1] - 2.0).abs() < 1e-6, "{o:?}");
}

fn realism_error(real: &StackRealism, sc: &StackScenario) -> String {
    simulate_stack_real(sc, real, 0, 0, 0)
        .unwrap_err()
        .to_string()
}

#[test]
fn bad_realism_names_the_sensor_and_the_value() {
    let sc = paper_stack_scenario([1.0, 1.0], [0.0, 2.0], 1.0);
    let base = as_stack(&Realism::default());
    let with = |f: &dyn Fn(&mut StackRealism)| {
        let mut r = base.clone();
        f(&mut r);
        realism_error(&r, &sc)
    };
    let camera = |f: &dyn Fn(&mut CameraModel)| {
        with(&|r| {
            if let Measurement::Camera(c) = &mut r.sensors[0].measurement {
                f(c)
            }
        })
    };
    let e = camera(&|c| c.pixel_noise = -1.0);
    assert!(
        e.starts_with("invalid sensors[0].measurement.pixel_noise = -1.0"),
        "{e}"
    );
    for fov in [0.0, 3.2, f64::NAN] {
        let e = camera(&|c| c.fov[0] = Some(fov));
        assert!(
            e.starts_with("invalid sensors[0].measurement.fov[0] = "),
            "{e}"
        );
        assert!(e.contains("(0, π)"), "{e}");
    }
    let e = camera(&|c| c.fov[1] = Some(1.0));
    assert!(
        e.contains("sensors[0].measurement.fov[1]") && e.contains("one image axis"),
        "{e}"
    );
    let e = with(&|r| {
        r.sensors[1].measurement = Measurement::Sonar(Sonar {
            range_noise: -0.5,
            ..Sonar::default()
        })
    });
    assert!(
        e.starts_with("invalid sensors[1].measurement.range_noise = -0.5"),
        "{e}"
    );
    let e = with(&|r| {
        r.sensors[1].measurement = Measurement::Range(RangeSensor {
            noise: f64::NAN,
            ..Default::default()
        })
    });
    assert!(
        e.starts_with("invalid sensors[1].measurement.noise = NaN"),
        "{e}"
    );
    // A realism part on a sensor that has no such property.
    let e = with(&|r| r.sensors[1].measurement = Measurement::Camera(CameraModel::default()));
    assert!(
        e.starts_with("invalid sensors[1].measurement = camera: sensor 1 is a range"),
        "{e}"
    );
    let e = with(&|r| r.sensors[0].measurement = Measurement::Range(RangeSensor::default()));
    assert!(
        e.starts_with("invalid sensors[0].measurement = range sensor"),
        "{e}"
    );
    let e = with(&|r| r.sensors[1].calibration.focal_mm = Some(5.0));
    assert!(
        e.starts_with("invalid sensors[1].calibration.focal_mm = 5.0: sensor 1 (range"),
        "{e}"
    );
    let e = with(&|r| r.sensors[0].calibration.speed_of_sound = Some(340.0));
    assert!(
        e.contains("sensors[0].calibration.speed_of_sound") && e.contains("no such"),
        "{e}"
    );
    let e = with(&|r| r.sensors[1].calibration.depth = Some(2.0));
    assert!(
        e.contains("sensors[1].calibration.depth") && e.contains("range"),
        "{e}"
    );
    let e = with(&|r| r.sensors[0].calibration.focal_mm = Some(-5.0));
    assert!(
        e.starts_with("invalid sensors[0].calibration.focal_mm = -5.0"),
        "{e}"
    );
    // A mount of the wrong space.
    let e = with(&|r| r.sensors[0].calibration.mount = Some(Mount::optical()));
    assert!(
        e.starts_with("invalid sensors[0].calibration.mount = a spatial mount"),
        "{e}"
    );
    // Lists of the wrong length, limits, timing.
    let e = with(&|r| {
        r.sensors.pop();
    });
    assert!(
        e.starts_with("realism.sensors: got 1 sensor realisms"),
        "{e}"
    );
    let e = with(&|r| r.actuator.limits = vec![1.0, 0.0]);
    assert!(e.starts_with("invalid actuator.limits[1] = 0.0"), "{e}");
    let e = with(&|r| r.actuator.limits = vec![1.0]);
    assert!(e.starts_with("actuator.limits: got 1 values"), "{e}");
    let e = with(&|r| {
        r.timing = Some(Timing {
            steps_per_sample: 0,
            latency: 0,
        })
    });
    assert!(e.starts_with("invalid timing.steps_per_sample"), "{e}");
    let e = with(&|r| r.desired_pose = Some(vec![0.0; 6]));
    assert!(e.starts_with("realism.desired_pose"), "{e}");
}

#[test]
fn scale_keeps_the_direction_and_clamp_does_not() {
    let a = StackActuator {
        limits: vec![1.0, 2.0, f64::INFINITY],
        mode: Saturation::Scale,
    };
    let mut u = [3.0, -2.0, 7.0];
    a.apply(&mut u);
    let f = 1.0 / 3.0;
    assert_eq!(u, [3.0 * f, -2.0 * f, 7.0 * f]);
    let mut u = [3.0, -2.0, 7.0];
    StackActuator {
        mode: Saturation::Clamp,
        ..a.clone()
    }
    .apply(&mut u);
    assert_eq!(u, [1.0, -2.0, 7.0]);
    // Two inputs: the 2×2 actuator's numbers, to the bit.
    for mode in [Saturation::Clamp, Saturation::Scale] {
        let old = Actuator {
            v_max: 0.3,
            w_max: 0.7,
            mode,
        };
        for u in [[0.1, 0.2], [-1.3, 0.4], [0.5, -2.9], [1e10, 1e-10]] {
            let mut v = u;
            StackActuator::from_actuator(&old).apply(&mut v);
            let w = old.apply(Vector2::new(u[0], u[1]));
            assert_eq!(v, [w[0], w[1]]);
        }
    }
}

#[test]
fn a_range_out_of_reach_holds_its_last_reading() {
    // A plain range sensor with max_range between the start's range and the goal's: the range
    // estimate freezes while the target is beyond it, then follows it again; the loop still
    // converges. Beyond it from the start: no reading ever, TargetLost.
    let sc = paper_stack_scenario([1.0, 1.0], [0.0, 2.0], 10.0);
    let start_range = 45f64.sqrt();
    let mut real = StackRealism {
        sensors: vec![
            SensorRealism::default(),
            SensorRealism {
                measurement: Measurement::Range(RangeSensor {
                    max_range: start_range + 1e-9,
                    ..Default::default()
                }),
                ..Default::default()
            },
        ],
        ..Default::default()
    };
    let r = simulate_stack_real(&sc, &real, 0, 0, 1).unwrap();
    assert_eq!(r.trajectory.outcome.status, Status::Converged);
    real.sensors[1].measurement = Measurement::Range(RangeSensor {
        max_range: start_range - 1e-9,
        ..Default::default()
    });
    let r = simulate_stack_real(&sc, &real, 0, 0, 1).unwrap();
    assert_eq!(r.trajectory.outcome.status, Status::TargetLost);
    assert_eq!(r.trajectory.outcome.samples, 0);
}

#[test]
fn resolution_and_noise_of_a_plain_range_sensor() {
    let r = RangeSensor {
        noise: 0.1,
        resolution: 0.25,
        max_range: 10.0,
    };
    let s = SensorRealism {
        measurement: Measurement::Range(r),
        ..Default::default()
    };
    let sensor = Sensor::new(SensorModel::Range, 0);
    let mut out = [0.0];
    // δ = 5, + 0.1 · 1.3 = 5.13 → 5.25; − 0.1 · 1.3 → 4.87 → 4.75 (the nearest multiples).
    assert!(
        s.estimate(&sensor, &Vector3::new(3.0, 4.0, 0.0), [1.3, 0.0], &mut out)
            .unwrap()
    );
    assert_eq!(out[0], 5.25);
    assert!(
        s.estimate(&sensor, &Vector3::new(3.0, 0.0, 4.0), [-1.3, 0.0], &mut out)
            .unwrap()
    );
    assert_eq!(out[0], 4.75);
    assert!(
        !s.estimate(&sensor, &Vector3::new(30.0, 0.0, 4.0), [0.0, 0.0], &mut out)
            .unwrap()
    );
}

#[test]
fn image_point_pixels_principal_point_and_per_axis_fov() {
    let cam = CameraModel {
        focal_mm: 4.0,
        pixels_per_mm: 100.0,
        principal_point: [320.0, 240.0],
        fov: [Some(1.0), Some(0.6)],
        ..CameraModel::default()
    };
    let model = SensorModel::ImagePoint { focal_length: 2.0 };
    let s = SensorRealism {
        measurement: Measurement::Camera(cam),
        calibration: SensorCalibration {
            principal_point: Some([322.0, 240.0]),
            ..Default::default()
        },
    };
    let sensor = Sensor::new(model, 0);
    let mut out = [0.0; 2];
    // X/Z = 0.4 (atan 0.38 < 0.5), Y/Z = −0.2 (atan 0.197 < 0.3): u = 320 + 160, v = 240 − 80.
    assert!(
        s.estimate(&sensor, &Vector3::new(0.8, -0.4, 2.0), [0.0; 2], &mut out)
            .unwrap()
    );
    // The controller subtracts its principal point (2 px off in u) and divides by f̂ = 400 px.
    assert_eq!(
        out,
        [2.0 * (480.0 - 322.0) / 400.0, 2.0 * (160.0 - 240.0) / 400.0]
    );
    // Y/Z = 0.35: atan 0.337 > 0.3 is outside the v field of view, inside the u one.
    assert!(
        s.estimate(&sensor, &Vector3::new(0.0, 0.7, 2.0), [0.0; 2], &mut out)
            .is_err()
    );
    assert!(
        s.estimate(&sensor, &Vector3::new(0.7, 0.0, 2.0), [0.0; 2], &mut out)
            .is_ok()
    );
    assert!(
        s.estimate(&sensor, &Vector3::new(0.0, 0.0, -1.0), [0.0; 2], &mut out)
            .is_err()
    );
}

#[test]
fn sonar_in_3d_gates_on_azimuth_and_ranges_in_3d() {
    let sonar = Sonar {
        transducers: 4,
        beam_width: 0.4,
        ring_radius: 0.1,
        ..Sonar::default()
    };
    let s = SensorRealism {
        measurement: Measurement::Sonar(sonar),
        ..Default::default()
    };
    let sensor = Sensor::new(SensorModel::Range, 0);
    let mut out = [0.0];
    // On the x axis, 2 m up: in the beam (azimuth 0), δ = ‖(3, 0, 2)‖.
    assert!(
        s.estimate(&sensor, &Vector3::new(3.0, 0.0, 2.0), [0.0; 2], &mut out)
            .unwrap()
    );
    assert!((out[0] - 13f64.sqrt()).abs() < 1e-12);
    // Azimuth 45°, between the beams at 0° and 90°: no echo.
    assert!(
        !s.estimate(&sensor, &Vector3::new(1.0, 1.0, 0.0), [0.0; 2], &mut out)
            .unwrap()
    );
}

#[test]
fn batch_rows_are_their_own_trajectories_whatever_the_chunks_and_threads() {
    let sc = four_points(true);
    let mut real = four_point_realism(0.8, None);
    real.sensors.push(SensorRealism {
        measurement: Measurement::Range(RangeSensor {
            noise: 0.01,
            ..Default::default()
        }),
        ..Default::default()
    });
    real.timing = Some(Timing {
        steps_per_sample: 2,
        latency: 1,
    });
    let n = 6;
    let mut r = uniform(4);
    let poses: Vec<f64> = (0..n)
        .flat_map(|_| {
            [
                0.3 * (r() - 0.5),
                0.3 * (r() - 0.5),
                0.3 * (r() - 0.5),
                0.2 * (r() - 0.5),
                0.2 * (r() - 0.5),
                0.2 * (r() - 0.5),
            ]
        })
        .collect();
    let gains: Vec<f64> = (0..n).map(|i| 0.5 + 0.2 * i as f64).collect();
    let opts = |threads| BatchOptions {
        threads: Some(threads),
        ..Default::default()
    };
    let whole = simulate_stack_real_batch(
        &sc,
        &real,
        &poses,
        StackGains::Scalar(&gains),
        7,
        100,
        &opts(2),
    )
    .unwrap();
    let mut chunks = simulate_stack_real_batch(
        &sc,
        &real,
        &poses[..6 * 2],
        StackGains::Scalar(&gains[..2]),
        7,
        100,
        &opts(1),
    )
    .unwrap();
    chunks.extend(
        simulate_stack_real_batch(
            &sc,
            &real,
            &poses[6 * 2..],
            StackGains::Scalar(&gains[2..]),
            7,
            102,
            &opts(3),
        )
        .unwrap(),
    );
    // Debug strings: NaN fields (no convergence time) compare equal there.
    let show = |v: &[StackOutcome]| format!("{v:?}");
    assert_eq!(show(&whole), show(&chunks));
    for i in 0..n {
        let mut row = sc.clone();
        row.initial_pose = poses[6 * i..6 * (i + 1)].to_vec();
        row.controller = sc
            .controller
            .with_gain(DMatrix::identity(9, 9) * gains[i])
            .unwrap();
        let single = simulate_stack_real(&row, &real, 7, 100 + i as u64, 0).unwrap();
        assert_eq!(
            show(&[single.trajectory.outcome]),
            show(&whole[i..=i]),
            "row {i}"
        );
    }
}

#[test]
fn cancel_stops_a_long_real_stack_run() {
    let mut sc = paper_stack_scenario([1.0, 1.0], [0.0, 2.0], 1.0);
    sc.steps = 1_000_000_000;
    let real = as_stack(&Realism::default());
    let r =
        crate::batch::cancel_mid_run(|f| simulate_stack_real_cancellable(&sc, &real, 0, 0, 0, f));
    assert!(matches!(r, Err(EvsError::Cancelled)), "{r:?}");
}

#[test]
fn the_ideal_digital_loop_tracks_the_continuous_stack_loop() {
    // Exact sensors sampled every step, depths assumed at the desired pose (J at Z*): another
    // path to the same goal as the continuous loop with the true depths.
    let sc = four_points(false);
    let real = simulate_stack_real(
        &sc,
        &StackRealism {
            desired_pose: Some(DESIRED.to_vec()),
            ..Default::default()
        },
        0,
        0,
        0,
    )
    .unwrap();
    let ideal = simulate_stack(&sc, 0).outcome;
    assert_eq!(real.trajectory.outcome.status, ideal.status);
    for (a, b) in real
        .trajectory
        .outcome
        .final_pose
        .iter()
        .zip(&ideal.final_pose)
    {
        assert!((a - b).abs() < 1e-4, "{a} {b}");
    }
}

/// The four points and a range on point 0, all moving with `motion`.
fn moving_flyer(motion: LandmarkMotion, feedforward: bool, timing: Option<Timing>) -> StackRealism {
    let mut real = four_point_realism(0.0, None);
    real.sensors.push(SensorRealism::default());
    real.landmark_motion = vec![motion];
    real.feedforward = feedforward;
    real.timing = timing;
    real
}

#[test]
fn moving_landmarks_in_se3_are_where_their_motion_puts_them() {
    // The robot held still (no reading reaches the law): the recorded true features at t are
    // the stack's features at the start pose with every landmark moved to w(t).
    let sc = four_points(true);
    let motions = [
        LandmarkMotion::Linear {
            velocity: Vector3::new(-0.1, 0.05, 0.08),
        },
        LandmarkMotion::Circular {
            center: None,
            radius: 0.3,
            rate: 0.7,
            phase: 0.2,
        },
    ];
    let still = Some(Timing {
        steps_per_sample: 1,
        latency: 100_000,
    });
    for motion in motions {
        let r = simulate_stack_real(&sc, &moving_flyer(motion, false, still), 0, 0, 1).unwrap();
        let h = &r.trajectory;
        assert!(h.controls.iter().all(|u| *u == 0.0));
        for step in [0usize, 150, 600, 1200] {
            let t = h.time[step];
            let moved: Vec<[f64; 3]> = sc
                .stack
                .landmarks()
                .iter()
                .map(|w| {
                    let p = motion.position(t, w);
                    [p.x, p.y, p.z]
                })
                .collect();
            let stack =
                Stack::new(sc.stack.robot().clone(), moved, sc.stack.sensors().to_vec()).unwrap();
            let s = stack.measure(&sc.initial_pose).unwrap();
            let got = &h.features[9 * step..9 * step + 9];
            for (a, b) in got.iter().zip(s.iter()) {
                assert!((a - b).abs() < 1e-10, "{motion:?} t {t}: {a} vs {b}");
            }
            let pose = &h.poses[6 * step..6 * step + 6];
            for (a, b) in pose.iter().zip(&sc.initial_pose) {
                assert!((a - b).abs() < 1e-10, "{motion:?} t {t}: pose {pose:?}");
            }
        }
    }
}

#[test]
fn feedforward_removes_the_lag_behind_a_moving_square() {
    // Without feed-forward the error settles where K s̃ = ṡ_L (the landmark-induced feature
    // rate, constant when chasing a constant velocity head-on): a lag. With it, the estimate
    // of ṡ_L from the last two readings cancels it, up to its O(T) error.
    let motion = LandmarkMotion::Linear {
        velocity: Vector3::new(0.0, 0.05, 0.03),
    };
    let timing = Some(Timing {
        steps_per_sample: 2,
        latency: 0,
    });
    let mut sc = four_points(true);
    sc.steps = 2000;
    let plain = simulate_stack_real(&sc, &moving_flyer(motion, false, timing), 0, 0, 0).unwrap();
    let ff = simulate_stack_real(&sc, &moving_flyer(motion, true, timing), 0, 0, 0).unwrap();
    let (a, b) = (plain.trajectory.outcome, ff.trajectory.outcome);
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let (ea, eb) = (norm(&a.final_error), norm(&b.final_error));
    assert!(ea > 1e-3, "{a:?}");
    assert!(eb < 1e-2 * ea, "{eb} vs {ea}");
    let e = simulate_stack_real(
        &sc,
        &StackRealism {
            landmark_motion: vec![motion; 3],
            ..moving_flyer(motion, false, timing)
        },
        0,
        0,
        0,
    )
    .unwrap_err();
    assert!(
        e.to_string().starts_with("landmark_motion: got 3 motions"),
        "{e}"
    );
    let e = simulate_stack_real(
        &sc,
        &moving_flyer(
            LandmarkMotion::Circular {
                center: None,
                radius: -1.0,
                rate: 0.0,
                phase: 0.0,
            },
            false,
            timing,
        ),
        0,
        0,
        0,
    )
    .unwrap_err();
    assert!(
        e.to_string()
            .starts_with("invalid landmark_motion[0].radius = -1.0"),
        "{e}"
    );
}

mod baseline;
mod lanes;
