//! The vision-only baseline as a law on a stack.

use super::*;
use crate::baseline::{Baseline, InteractionAt, ibvs_desired};
use crate::realism::{Actuator, TargetMotion};

fn baseline(target: f64, assumed: f64, noise: f64, at: InteractionAt) -> Baseline {
    Baseline {
        target_size: target,
        assumed_size: assumed,
        size_noise: noise,
        interaction: at,
    }
}

#[test]
fn the_paper_stack_under_the_baseline_is_the_2x2_ibvs_loop() {
    let sonar_out_of_reach = Sonar {
        max_range: 0.5, // never an echo: EVS would lose the target, the baseline never asks
        ..Sonar::default()
    };
    let noisy = Camera {
        pixel_noise: 2.0,
        ..Camera::default()
    };
    let mut statuses = std::collections::BTreeSet::new();
    for at in [InteractionAt::Current, InteractionAt::Desired] {
        let cases: Vec<(&str, Realism)> = vec![
            ("ideal", Realism::default()),
            (
                "size error",
                Realism {
                    baseline: Some(baseline(0.5, 0.6, 0.0, at)),
                    ..Realism::default()
                },
            ),
            (
                "width and pixel noise, no sonar echo",
                Realism {
                    camera: noisy,
                    sonar: sonar_out_of_reach,
                    baseline: Some(baseline(0.5, 0.45, 3.0, at)),
                    ..Realism::default()
                },
            ),
            (
                "quantized pixels and widths, focal error",
                Realism {
                    camera: Camera {
                        quantize: true,
                        pixels_per_mm: 20.0,
                        ..noisy
                    },
                    calibration: Calibration {
                        focal_mm: Some(5.4),
                        ..Calibration::default()
                    },
                    baseline: Some(baseline(0.5, 0.5, 1.0, at)),
                    ..Realism::default()
                },
            ),
            (
                "timing and limits",
                Realism {
                    camera: noisy,
                    timing: Some(Timing {
                        steps_per_sample: 5,
                        latency: 2,
                    }),
                    actuator: Actuator {
                        v_max: 0.6,
                        w_max: 0.4,
                        mode: Saturation::Scale,
                    },
                    baseline: Some(baseline(0.5, 0.55, 0.5, at)),
                    ..Realism::default()
                },
            ),
            (
                "moving target with feed-forward",
                Realism {
                    target: TargetMotion::Linear {
                        velocity: Vector2::new(0.1, -0.05),
                    },
                    feedforward: true,
                    timing: Some(Timing {
                        steps_per_sample: 4,
                        latency: 1,
                    }),
                    baseline: Some(baseline(0.5, 0.5, 0.2, at)),
                    ..Realism::default()
                },
            ),
            (
                "narrow fov: lost",
                Realism {
                    camera: Camera {
                        fov: Some(0.3),
                        ..Camera::default()
                    },
                    baseline: Some(baseline(0.5, 0.5, 0.0, at)),
                    ..Realism::default()
                },
            ),
        ];
        for (name, mut real) in cases {
            real.baseline.get_or_insert(baseline(0.5, 0.5, 0.0, at));
            for seed in [0, 7] {
                let name = format!("{name} {at:?} seed {seed}");
                assert_same_as_2x2(&name, &real, [1.0, 1.2], [0.2, 2.0], seed);
                let sc = paper_2x2([1.0, 1.2], [0.2, 2.0], 10.0);
                statuses.insert(
                    simulate_real(&sc, &real, &sc.controller, seed, 3, 0)
                        .outcome
                        .status as u8,
                );
            }
        }
    }
    // Converged, not converged (the size error) and lost: the statuses are compared.
    assert!(statuses.len() >= 3, "{statuses:?}");
}

#[test]
fn the_baseline_goal_is_the_2x2_goal() {
    // s_b* = (γ*, Z*) with Z* = δ* λ / η*, through the ray of γ* cut by the sphere δ*.
    let sc = paper_stack_scenario([1.0, 1.0], [0.4, 2.5], 1.0);
    let real = StackRealism {
        baseline: Some(baseline(0.5, 0.5, 0.0, InteractionAt::Desired)),
        ..Default::default()
    };
    let prep = real.prepare_for(&sc).unwrap();
    let goal = &prep.baseline.as_ref().unwrap().goal;
    let expected = ibvs_desired(&Vector2::new(0.4, 2.5), 1.0);
    assert_eq!(goal[0], expected[0]);
    assert!(
        (goal[1] - expected[1]).abs() < 1e-15 * expected[1],
        "{goal} {expected}"
    );
}

#[test]
fn depth_from_apparent_size_is_the_true_depth_and_scales_with_the_size_error() {
    // w = f D / Z, Ẑ = f̂ D̂ / w = (f̂ / f)(D̂ / D) Z: the true depth for f̂ = f, D̂ = D, and
    // D̂ / D times it otherwise (to round-off: two roundings of each quotient).
    let cam = SensorRealism {
        measurement: Measurement::Camera(CameraModel::default()),
        ..Default::default()
    };
    let exact = SensorRealism::default();
    let point = Sensor::new(SensorModel::ImagePoint { focal_length: 0.8 }, 0);
    let bearing = Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0);
    for (sensor, p, z) in [
        (&point, Vector3::new(0.3, -0.2, 2.7), 2.7),
        (&point, Vector3::new(-1.0, 0.5, 0.4), 0.4),
        (&bearing, Vector3::new(5.5, 1.0, 0.0), 5.5),
    ] {
        for real in [&cam, &exact] {
            for (d, d_hat) in [(0.5, 0.5), (0.5, 0.6), (0.2, 0.13)] {
                let b = baseline(d, d_hat, 0.0, InteractionAt::Current);
                let z_hat = real.apparent_depth(sensor, &p, &b, 0.0).unwrap();
                let want = d_hat / d * z;
                assert!(
                    (z_hat - want).abs() <= 4.0 * f64::EPSILON * want,
                    "{z_hat} {want}"
                );
            }
        }
        // The noise adds σ z px to the width: Ẑ = f̂ D̂ / (f D / Z + σ z).
        let b = baseline(0.5, 0.5, 2.0, InteractionAt::Current);
        let z_hat = cam.apparent_depth(sensor, &p, &b, 0.5).unwrap();
        let want = 600.0 * 0.5 / (600.0 * 0.5 / z + 1.0);
        assert!((z_hat - want).abs() < 1e-12 * want, "{z_hat} {want}");
    }
    // A focal error scales it too: f̂ / f.
    let biased = SensorRealism {
        calibration: SensorCalibration {
            focal_mm: Some(5.5),
            ..Default::default()
        },
        ..cam
    };
    let b = baseline(0.5, 0.5, 0.0, InteractionAt::Current);
    let z_hat = biased
        .apparent_depth(&point, &Vector3::new(0.0, 0.0, 2.0), &b, 0.0)
        .unwrap();
    assert!((z_hat - 2.2).abs() < 1e-14, "{z_hat}");
}

#[test]
fn ideal_baseline_on_four_points_is_the_evs_law_with_j_at_the_true_landmarks() {
    // Exact sensors, D̂ = D, no noise: Ẑ = Z, so the landmarks the controller places are the
    // true ones and every sample's control is the EVS law u = J(p)⁽⁻¹⁾ K (s* − s) there.
    let sc = four_points(false);
    let real = StackRealism {
        desired_pose: Some(DESIRED.to_vec()),
        baseline: Some(baseline(0.3, 0.3, 0.0, InteractionAt::Current)),
        ..Default::default()
    };
    let r = simulate_stack_real(&sc, &real, 4, 2, 1).unwrap();
    let h = &r.trajectory;
    assert_eq!(h.outcome.status, Status::Converged, "{:?}", h.outcome);
    let (d, k, m) = (6, 8, 6);
    let mut worst = 0.0f64;
    for row in (0..h.time.len() - 1).step_by(37) {
        let pose = &h.poses[d * row..d * (row + 1)];
        let j = sc.stack.interaction_matrix(pose).unwrap();
        let s = sc.stack.measure(pose).unwrap();
        let (u, _) = sc.controller.step(&j, &s);
        for c in 0..m {
            let got = h.controls[m * row + c];
            worst = worst.max((got - u[c]).abs() / (1.0 + u[c].abs()));
        }
        for c in 0..k {
            assert!((r.measured[k * row + c] - s[c]).abs() < 1e-12);
        }
    }
    assert!(worst < 1e-9, "{worst}");
    // The EVS real loop places the points at the desired pose's depth instead: another path.
    let evs = StackRealism {
        baseline: None,
        ..real.clone()
    };
    let e = simulate_stack_real(&sc, &evs, 4, 2, 0)
        .unwrap()
        .trajectory
        .outcome;
    assert!((e.path_length - h.outcome.path_length).abs() > 1e-4);
    // With L at the goal: the constant J*, the classic IBVS with L(s*, Z*).
    let at_goal = StackRealism {
        baseline: Some(baseline(0.3, 0.3, 0.0, InteractionAt::Desired)),
        ..real.clone()
    };
    let r = simulate_stack_real(&sc, &at_goal, 4, 2, 1).unwrap();
    let h = &r.trajectory;
    assert_eq!(h.outcome.status, Status::Converged, "{:?}", h.outcome);
    let j_star = sc.stack.interaction_matrix(&DESIRED).unwrap();
    for row in (0..h.time.len() - 1).step_by(53) {
        let pose = &h.poses[d * row..d * (row + 1)];
        let s = sc.stack.measure(pose).unwrap();
        let (u, _) = sc.controller.step(&j_star, &s);
        for c in 0..m {
            let got = h.controls[m * row + c];
            assert!(
                (got - u[c]).abs() < 1e-9 * (1.0 + u[c].abs()),
                "{got} {}",
                u[c]
            );
        }
    }
}

#[test]
fn a_range_under_the_baseline_servoes_the_depth_and_a_size_error_moves_it() {
    // [Bearing, Range] on a unicycle: the baseline drives Ẑ = (D̂/D) Z to Z* = δ* λ / η*, so
    // with γ* = 0 the true range settles at δ* D / D̂.
    let sc = paper_stack_scenario([1.0, 1.0], [0.0, 2.0], 20.0);
    for ratio in [1.2, 0.8] {
        let real = StackRealism {
            baseline: Some(baseline(0.5, 0.5 * ratio, 0.0, InteractionAt::Current)),
            ..Default::default()
        };
        let o = simulate_stack_real(&sc, &real, 0, 0, 0)
            .unwrap()
            .trajectory
            .outcome;
        assert!(o.final_features[0].abs() < 1e-6, "{o:?}");
        assert!(
            (o.final_features[1] - 2.0 / ratio).abs() < 1e-6,
            "{ratio}: {o:?}"
        );
        assert_eq!(o.status, Status::NotConverged);
    }
}

#[test]
fn bad_baselines_are_named() {
    let sc = paper_stack_scenario([1.0, 1.0], [0.0, 2.0], 1.0);
    let with = |b: Baseline| {
        realism_error(
            &StackRealism {
                baseline: Some(b),
                ..Default::default()
            },
            &sc,
        )
    };
    let good = baseline(0.5, 0.5, 0.0, InteractionAt::Current);
    for (b, name) in [
        (
            Baseline {
                size_noise: -1.0,
                ..good
            },
            "baseline.size_noise = -1.0",
        ),
        (
            Baseline {
                target_size: 0.0,
                ..good
            },
            "baseline.target_size = 0.0",
        ),
        (
            Baseline {
                assumed_size: f64::NAN,
                ..good
            },
            "baseline.assumed_size = NaN",
        ),
    ] {
        let e = with(b);
        assert!(e.starts_with(&format!("invalid {name}")), "{e}");
    }
    // A stack with no camera: nothing to servo by vision.
    let ranges = Stack::new(
        Robot::omnidirectional(),
        vec![[2.0, 0.0, 0.0], [0.0, 2.0, 0.0]],
        vec![
            Sensor::new(SensorModel::Range, 0),
            Sensor::new(SensorModel::Range, 1),
        ],
    )
    .unwrap();
    let c = StackController::new(
        &ranges,
        DMatrix::identity(2, 2),
        DVector::from_vec(vec![1.0, 1.0]),
        Inversion::Auto,
        1e6,
        1e-3,
    )
    .unwrap();
    let rsc = StackScenario::new(ranges, c, &[0.0, 0.0, 0.0], 0.01, 1.0, 1e-3, 0.0).unwrap();
    let real = StackRealism {
        desired_pose: Some(vec![0.5, 0.5, 0.0]),
        baseline: Some(good),
        ..Default::default()
    };
    let e = realism_error(&real, &rsc);
    assert!(
        e.starts_with("invalid baseline = a stack without a camera"),
        "{e}"
    );
    // A range on a landmark no camera sees: its depth has no vision estimate.
    let mixed = Stack::new(
        Robot::unicycle(),
        vec![[6.0, 3.0, 0.0], [4.0, -2.0, 0.0]],
        vec![
            Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0),
            Sensor::new(SensorModel::Range, 1),
        ],
    )
    .unwrap();
    let c = StackController::new(
        &mixed,
        DMatrix::identity(2, 2),
        DVector::from_vec(vec![0.0, 2.0]),
        Inversion::Auto,
        1e6,
        1e-3,
    )
    .unwrap();
    let msc = StackScenario::new(mixed, c, &[0.0, 0.0, 0.0], 0.01, 1.0, 1e-3, 0.0).unwrap();
    let real = StackRealism {
        desired_pose: Some(vec![1.0, 1.0, 0.3]),
        baseline: Some(good),
        ..Default::default()
    };
    let e = realism_error(&real, &msc);
    assert!(
        e.starts_with("invalid sensors[1] = a range on a landmark no camera sees"),
        "{e}"
    );
    assert!(e.contains("landmark 1"), "{e}");
}

#[test]
fn baseline_batches_are_their_own_trajectories() {
    // Row i of a batch is trajectory first_index + i, width noise included.
    let sc = paper_stack_scenario([1.0, 1.0], [0.0, 2.0], 3.0);
    let mut real = as_stack(&Realism {
        camera: Camera {
            pixel_noise: 1.0,
            ..Camera::default()
        },
        ..Realism::default()
    });
    real.baseline = Some(baseline(0.5, 0.5, 2.0, InteractionAt::Current));
    let poses = [0.0, 0.0, 0.0, 0.5, -0.3, 0.2, -0.4, 0.1, 0.0];
    let rows = simulate_stack_real_batch(
        &sc,
        &real,
        &poses,
        StackGains::Scenario,
        11,
        5,
        &BatchOptions::default(),
    )
    .unwrap();
    for (i, row) in rows.iter().enumerate() {
        let one = StackScenario {
            initial_pose: poses[3 * i..3 * i + 3].to_vec(),
            ..sc.clone()
        };
        let alone = simulate_stack_real(&one, &real, 11, 5 + i as u64, 0).unwrap();
        assert_eq!(
            format!("{:?}", alone.trajectory.outcome),
            format!("{row:?}")
        );
    }
    // The width noise is drawn: a noiseless width gives another run.
    real.baseline = Some(baseline(0.5, 0.5, 0.0, InteractionAt::Current));
    let quiet = simulate_stack_real(&sc, &real, 11, 5, 0)
        .unwrap()
        .trajectory
        .outcome;
    assert_ne!(quiet.final_pose, rows[0].final_pose);
}
