use super::*;
use crate::controller::{Controller, Gain};
use crate::simulation::{Scenario, simulate, simulate_decimated};
use crate::stack::fixtures::*;
use crate::stack::{Inversion, Mount, Robot, Sensor, SensorModel};
use nalgebra::{DMatrix, Matrix2, Point2, Vector2};

fn row(v: &[f64], width: usize, i: usize) -> DVector<f64> {
    DVector::from_column_slice(&v[width * i..width * (i + 1)])
}

fn scenario(
    stack: Stack,
    gain: DMatrix<f64>,
    desired: DVector<f64>,
    inversion: Inversion,
    pose: &[f64],
    dt: f64,
    duration: f64,
) -> StackScenario {
    let c = StackController::new(&stack, gain, desired, inversion, 1e8, 1e-3).unwrap();
    StackScenario::new(stack, c, pose, dt, duration, 1e-6, 0.0).unwrap()
}

/// Max over samples of ‖s̃(t) − exp(−K t) s̃(0)‖ / ‖s̃(0)‖ (eq. 16 solved exactly).
fn deviation_from_exponential(
    tr: &StackTrajectory,
    k: &DMatrix<f64>,
    desired: &DVector<f64>,
) -> f64 {
    let n = desired.len();
    let e0 = row(&tr.features, n, 0) - desired;
    (0..tr.samples())
        .map(|i| {
            ((row(&tr.features, n, i) - desired) - (-k * tr.time[i]).exp() * &e0).norm() / e0.norm()
        })
        .fold(0.0, f64::max)
}

#[test]
fn paper_trajectory_matches_the_2x2_path() {
    for k in [
        Matrix2::new(1.0, 0.0, 0.0, 0.5),
        Matrix2::new(0.8, 0.3, -0.3, 0.6),
    ] {
        let c = Controller::new(1.0, Gain::new(k).unwrap(), Vector2::new(0.0, 2.0)).unwrap();
        let reference = simulate(
            &Scenario::new(
                Point2::new(6.0, 3.0),
                nalgebra::Vector3::zeros(),
                c,
                0.01,
                20.0,
                1e-3,
                0.0,
            )
            .unwrap(),
        );
        let sc = paper_scenario(DMatrix::from_column_slice(2, 2, k.as_slice()), 20.0);
        let tr = simulate_stack(&sc, 1);
        assert_eq!(tr.samples(), reference.samples());
        assert_eq!(tr.time, reference.t);
        let mut worst = 0.0f64;
        for i in 0..tr.samples() {
            for (a, b, w) in [
                (&tr.poses, &reference.pose, 3),
                (&tr.features, &reference.s, 2),
                (&tr.controls, &reference.u, 2),
            ] {
                worst = worst.max(vrel(&row(a, w, i), &row(b, w, i)));
            }
        }
        assert!(worst < 1e-9, "worst relative deviation {worst:e}");
        let (o, r) = (&tr.outcome, &reference.outcome);
        assert_eq!(
            (o.status, o.converged, o.samples),
            (r.status, r.converged(), r.samples)
        );
        assert_eq!(o.convergence_time, r.convergence_time);
        assert!((o.path_length - r.path_length).abs() < 1e-9 * r.path_length);
        assert!((o.min_range - r.min_range).abs() < 1e-9 * r.min_range);
        assert!(
            vrel(
                &DVector::from_vec(o.final_error.clone()),
                &DVector::from_column_slice(r.final_error.as_slice())
            ) < 1e-9
        );
        assert!(
            vrel(
                &DVector::from_vec(o.peak_input.clone()),
                &DVector::from_column_slice(r.peak_input.as_slice())
            ) < 1e-9
        );
        // cond(J) of the paper's J is finite everywhere (det J = −η ≠ 0).
        assert!(tr.condition.iter().all(|c| c.is_finite() && *c >= 1.0));
    }
}

#[test]
fn square_planar_stacks_decay_exponentially() {
    // Omnidirectional robot (m = 3), bearing + range on landmark 0 and a third feature on
    // landmark 1: a range, or a bearing. Bearing₀, range₀, bearing₁ lose rank where the angle
    // robot–L₁–L₀ is 90° (∇(φ₀ − φ₁) ∥ ∇δ₀), on the line through L₁ perpendicular to L₀L₁;
    // range₀, range₁ where the robot is on the line L₀L₁. Both lines are kept off the path.
    let b = |l| Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, l);
    let r = |l| Sensor::new(SensorModel::Range, l);
    for (third, l1, goal) in [
        (r(1), [5.0, -2.0, 0.0], [2.0, 1.0, 0.2]),
        (b(1), [3.0, 5.0, 0.0], [1.0, -0.5, -0.1]),
    ] {
        let stack = Stack::new(
            Robot::omnidirectional(),
            vec![[6.0, 1.0, 0.0], l1],
            vec![b(0), r(0), third],
        )
        .unwrap();
        let desired = stack.measure(&goal).unwrap();
        let k = skewed_gain(3, 1);
        let tr = simulate_stack(
            &scenario(
                stack,
                k.clone(),
                desired.clone(),
                Inversion::Exact,
                &[0.0, 0.0, 0.0],
                0.01,
                25.0,
            ),
            1,
        );
        assert_eq!(tr.outcome.status, Status::Converged, "{:?}", tr.outcome);
        assert!(tr.outcome.max_condition < 500.0, "{:?}", tr.outcome);
        let dev = deviation_from_exponential(&tr, &k, &desired);
        assert!(dev < 1e-8, "{dev:e}");
        // Fully determined: it ends at the pose that defines s*.
        assert!(
            vrel(
                &DVector::from_vec(tr.outcome.final_pose.clone()),
                &DVector::from_row_slice(&goal)
            ) < 1e-5,
            "{:?}",
            tr.outcome.final_pose
        );
    }
}

#[test]
fn square_spatial_stack_decays_exponentially() {
    // Free flyer, three image points: 6 × 6.
    let img = |l| Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, l);
    let stack = Stack::new(
        Robot::free_flyer(),
        vec![[5.0, 0.5, 0.3], [5.5, -0.6, 0.2], [4.8, 0.1, -0.7]],
        vec![img(0), img(1), img(2)],
    )
    .unwrap();
    let goal = [1.0, 0.2, -0.1, 0.05, -0.1, 0.1];
    let desired = stack.measure(&goal).unwrap();
    let k = skewed_gain(6, 2);
    let tr = simulate_stack(
        &scenario(
            stack,
            k.clone(),
            desired.clone(),
            Inversion::Auto,
            &[0.0; 6],
            0.01,
            6.0,
        ),
        1,
    );
    assert!(tr.outcome.samples == 601, "{:?}", tr.outcome);
    let dev = deviation_from_exponential(&tr, &k, &desired);
    assert!(dev < 1e-8, "{dev:e}");
}

#[test]
fn wide_stacks_decay_exponentially() {
    // k < m, full row rank: J J⁺ = I. A free flyer keeping two image points (4 × 6), and an
    // omnidirectional robot on bearing + range (2 × 3).
    let img = |l| Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, l);
    let flyer = Stack::new(
        Robot::free_flyer(),
        vec![[5.0, 0.5, 0.3], [5.5, -0.6, 0.2]],
        vec![img(0), img(1)],
    )
    .unwrap();
    let d1 = flyer.measure(&[1.0, 0.2, -0.1, 0.05, -0.1, 0.1]).unwrap();
    let planar = Stack::new(
        Robot::omnidirectional(),
        vec![[6.0, 3.0, 0.0]],
        vec![
            Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0),
            Sensor::new(SensorModel::Range, 0),
        ],
    )
    .unwrap();
    let d2 = DVector::from_vec(vec![0.1, 2.0]);
    for (stack, desired, pose, inv) in [
        (flyer, d1, vec![0.0; 6], Inversion::Auto),
        (planar, d2, vec![0.0; 3], Inversion::PseudoInverse),
    ] {
        let k = skewed_gain(desired.len(), 4);
        let tr = simulate_stack(
            &scenario(stack, k.clone(), desired.clone(), inv, &pose, 0.01, 6.0),
            1,
        );
        assert_eq!(tr.outcome.samples, 601);
        let dev = deviation_from_exponential(&tr, &k, &desired);
        assert!(dev < 1e-8, "{dev:e}");
    }
}

#[test]
fn tall_stack_projects_the_desired_rate() {
    // A unicycle on three landmarks with bearing + range each: J is 6 × 2. The law achieves
    // ṡ = J J⁺ ṡ*, the orthogonal projection of ṡ* on range(J): Jᵀ (ṡ* − ṡ) = 0.
    let sensors = (0..3)
        .flat_map(|l| {
            [
                Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, l),
                Sensor::new(SensorModel::Range, l),
            ]
        })
        .collect();
    let stack = Stack::new(
        Robot::unicycle(),
        vec![[6.0, 3.0, 0.0], [7.0, -1.0, 0.0], [5.0, 0.5, 0.0]],
        sensors,
    )
    .unwrap();
    let desired = stack.measure(&[1.0, 0.5, 0.1]).unwrap() + DVector::from_element(6, 0.05);
    let sc = scenario(
        stack,
        skewed_gain(6, 5),
        desired,
        Inversion::Auto,
        &[0.0, 0.0, 0.0],
        0.01,
        1.0,
    );
    let pose = sc.initial_pose.clone();
    let stack = &sc.stack;
    let (j, s) = (
        stack.interaction_matrix(&pose).unwrap(),
        stack.measure(&pose).unwrap(),
    );
    let (u, _) = sc.controller.step(&j, &s);
    let xi = stack.robot().actuation() * &u;
    let s_dot = central(
        |t| stack.measure(&flow(Space::Planar, &pose, &xi, t)).unwrap(),
        1e-6,
    );
    let target = sc.controller.desired_rate(&s);
    let projected = &j * crate::jacobian::pseudo_inverse(&j, 1e-12).unwrap() * &target;
    assert!(vrel(&s_dot, &projected) < 1e-6, "{s_dot} vs {projected}");
    assert!((j.transpose() * (&target - &s_dot)).amax() < 1e-6 * target.amax());
    assert!(
        (&target - &s_dot).norm() > 1e-3,
        "the test needs ṡ* outside range(J)"
    );
    // One RK4 step of the closed loop moves s by ≈ dt · ṡ.
    let q1 = sc.rk4_step(&sc.initial_state()).unwrap();
    let s1 = stack.measure(&sc.world_pose(&q1)).unwrap();
    assert!(vrel(&((s1 - &s) / sc.dt), &s_dot) < 1e-1);
}

#[test]
fn spatial_chart_recovers_the_world_pose() {
    // The loop integrates p₀ and a quaternion; the recorded pose vectors must reproduce the
    // recorded features through the forward model at every sample.
    let stack = spatial_stack(Robot::free_flyer());
    let desired = stack.measure(&[0.5, 0.3, -0.2, 0.1, 0.05, -0.1]).unwrap();
    let sc = scenario(
        stack,
        skewed_gain(6, 7),
        desired,
        Inversion::Auto,
        &[0.0, 0.1, 0.0, 0.0, 0.0, 0.05],
        0.02,
        4.0,
    );
    let tr = simulate_stack(&sc, 10);
    for i in 0..tr.samples() {
        let s = sc.stack.measure(&tr.poses[6 * i..6 * i + 6]).unwrap();
        assert!(vrel(&s, &row(&tr.features, 6, i)) < 1e-12, "sample {i}");
    }
    let q = sc.rk4_step(&sc.initial_state()).unwrap();
    assert!((q.rows(3, 4).norm() - 1.0).abs() < 1e-15);
    // Path length is the world distance travelled: at least the chord.
    let (a, b) = (&tr.poses[..3], &tr.outcome.final_pose[..3]);
    let chord = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    assert!(tr.outcome.path_length >= chord * (1.0 - 1e-9) && tr.outcome.path_length > 0.1);
}

#[test]
fn decimation_keeps_every_kth_and_the_last() {
    let sc = paper_scenario(DMatrix::identity(2, 2), 1.0);
    let full = simulate_stack(&sc, 1);
    let dec = simulate_stack(&sc, 30);
    assert_eq!(
        dec.time,
        [0, 30, 60, 90, 100]
            .iter()
            .map(|&k| full.time[k])
            .collect::<Vec<_>>()
    );
    assert_eq!(format!("{:?}", dec.outcome), format!("{:?}", full.outcome)); // NaN-safe equality
    assert_eq!(&dec.poses[12..15], &full.poses[300..303]);
    assert_eq!(simulate_stack(&sc, 0).time, full.time);
    // Same as the 2×2 path's decimation.
    let c = Controller::new(
        1.0,
        Gain::diagonal(1.0, 1.0).unwrap(),
        Vector2::new(0.0, 2.0),
    )
    .unwrap();
    let r = simulate_decimated(
        &Scenario::new(
            Point2::new(6.0, 3.0),
            nalgebra::Vector3::zeros(),
            c,
            0.01,
            1.0,
            1e-3,
            0.0,
        )
        .unwrap(),
        30,
    );
    assert_eq!(dec.time, r.t);
    assert_eq!(recorded_samples(&sc, 30), 5);
}

#[test]
fn target_lost_stops_without_nan_rows() {
    // A strong, oscillatory gain swings the bearing out of a 60° field of view.
    let sensors = vec![
        Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0).with_fov(60f64.to_radians()),
        Sensor::new(SensorModel::Range, 0),
    ];
    let stack = Stack::new(Robot::unicycle(), vec![[6.0, 3.0, 0.0]], sensors).unwrap();
    let k = DMatrix::from_row_slice(2, 2, &[0.05, 8.0, -8.0, 0.05]);
    let sc = scenario(
        stack,
        k,
        DVector::from_vec(vec![0.0, 2.0]),
        Inversion::Auto,
        &[0.0, 0.0, 0.4],
        0.01,
        20.0,
    );
    let tr = simulate_stack(&sc, 1);
    assert_eq!(tr.outcome.status, Status::TargetLost);
    assert!(!tr.outcome.converged && tr.outcome.convergence_time.is_nan());
    assert_eq!(tr.samples(), tr.outcome.samples);
    assert!(
        tr.poses
            .iter()
            .chain(&tr.features)
            .chain(&tr.controls)
            .all(|v| v.is_finite())
    );
    // Every recorded sample is in view.
    assert!(
        tr.features
            .chunks(2)
            .all(|s| s[0].atan().abs() <= 30f64.to_radians())
    );
}

#[test]
fn collision_with_an_offset_sonar() {
    // The sonar sits 1 m behind the body origin, so δ* = 1.5 puts the origin 0.5 m from the
    // landmark, inside min_range = 1: the run must stop as a collision.
    let sonar = Sensor::new(SensorModel::Range, 0)
        .with_mount(Mount::from_vector(Space::Planar, &[-1.0, 0.0, 0.0]).unwrap());
    let stack = Stack::new(
        Robot::unicycle(),
        vec![[6.0, 3.0, 0.0]],
        vec![
            Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0),
            sonar,
        ],
    )
    .unwrap();
    let c = StackController::new(
        &stack,
        DMatrix::identity(2, 2),
        DVector::from_vec(vec![0.0, 1.5]),
        Inversion::Auto,
        1e8,
        0.0,
    )
    .unwrap();
    let sc = StackScenario::new(stack, c, &[0.0, 0.0, 0.0], 0.01, 20.0, 1e-3, 1.0).unwrap();
    let tr = simulate_stack(&sc, 1);
    assert_eq!(tr.outcome.status, Status::Collision);
    assert!(
        tr.outcome.min_range > 1.0 && tr.outcome.min_range < 1.1,
        "{}",
        tr.outcome.min_range
    );
}

#[test]
fn bad_scenarios_are_refused() {
    let stack = planar_stack(Robot::unicycle());
    let c = StackController::new(
        &stack,
        DMatrix::identity(4, 4),
        stack.measure(&[0.0; 3]).unwrap(),
        Inversion::Auto,
        1e6,
        1e-2,
    )
    .unwrap();
    let mk = |pose: &[f64], dt: f64, dur: f64, tol: f64, min_range: f64| {
        StackScenario::new(stack.clone(), c.clone(), pose, dt, dur, tol, min_range)
    };
    assert!(mk(&[0.0; 3], 0.01, 1.0, 1e-3, 0.0).is_ok());
    // Facing away: landmark 0 behind sensor 0.
    let e = mk(&[0.0, 0.0, 3.0], 0.01, 1.0, 1e-3, 0.0).unwrap_err();
    assert!(
        matches!(e, EvsError::OutOfDomain(_))
            && e.to_string().contains("landmark 0 is behind sensor 0"),
        "{e}"
    );
    // At a landmark.
    let e = mk(&[7.0, -2.0, 0.0], 0.01, 1.0, 1e-3, 0.0).unwrap_err();
    assert!(e.to_string().contains("landmark 1"), "{e}");
    // Landmark 1 (7.28 m away) is within min_range = 8 m; landmark 0 (8.54 m) is not.
    let e = mk(&[0.0; 3], 0.01, 1.0, 1e-3, 8.0).unwrap_err();
    assert!(
        e.to_string()
            .contains("landmark 1 is at the robot: range 7.28"),
        "{e}"
    );
    for (pose, dt, dur, tol, mr, what) in [
        (
            vec![f64::NAN, 0.0, 0.0],
            0.01,
            1.0,
            1e-3,
            0.0,
            "initial_pose",
        ),
        (vec![0.0; 2], 0.01, 1.0, 1e-3, 0.0, "initial_pose"),
        (vec![0.0; 3], 0.0, 1.0, 1e-3, 0.0, "dt"),
        (vec![0.0; 3], f64::NAN, 1.0, 1e-3, 0.0, "dt"),
        (vec![0.0; 3], 0.1, 0.05, 1e-3, 0.0, "duration"),
        (vec![0.0; 3], 0.1, f64::INFINITY, 1e-3, 0.0, "duration"),
        (vec![0.0; 3], 0.1, 1.0, 0.0, 0.0, "tolerance"),
        (vec![0.0; 3], 0.1, 1.0, 1e-3, -1.0, "min_range"),
        (vec![0.0; 3], 1e-12, 1e3, 1e-3, 0.0, "duration"),
    ] {
        let e = mk(&pose, dt, dur, tol, mr).unwrap_err();
        assert!(e.to_string().contains(what), "{what}: {e}");
    }
    // A controller of another stack.
    let e =
        StackScenario::new(paper_stack(), c.clone(), &[0.0; 3], 0.01, 1.0, 1e-3, 0.0).unwrap_err();
    assert!(
        matches!(
            e,
            EvsError::Shape {
                name: "controller",
                ..
            }
        ),
        "{e}"
    );
    // The desired range of a sonar at the body origin must lie outside min_range.
    let p = paper_stack();
    let c2 = StackController::new(
        &p,
        DMatrix::identity(2, 2),
        DVector::from_vec(vec![0.0, 0.5]),
        Inversion::Auto,
        1e6,
        0.0,
    )
    .unwrap();
    assert!(
        StackScenario::new(p, c2, &[0.0; 3], 0.01, 1.0, 1e-3, 1.0)
            .unwrap_err()
            .to_string()
            .contains("min_range")
    );
    // Exact on a J that is singular at the start: a unicycle with two bearings on one
    // landmark has rank-1 J; the start is refused, naming the control.
    let two = Stack::new(
        Robot::unicycle(),
        vec![[6.0, 0.0, 0.0]],
        vec![
            Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0),
            Sensor::new(SensorModel::Bearing { focal_length: 2.0 }, 0),
        ],
    )
    .unwrap();
    let c3 = StackController::new(
        &two,
        DMatrix::identity(2, 2),
        DVector::from_vec(vec![0.1, 0.2]),
        Inversion::Exact,
        1e6,
        0.0,
    )
    .unwrap();
    let e = StackScenario::new(two, c3, &[0.0; 3], 0.01, 1.0, 1e-3, 0.0).unwrap_err();
    assert!(e.to_string().contains("control is not finite"), "{e}");
}

#[test]
fn inconsistent_edits_do_not_panic() {
    let mut sc = paper_scenario(DMatrix::identity(2, 2), 1.0);
    sc.initial_pose = vec![0.0; 6];
    let tr = simulate_stack(&sc, 1);
    assert_eq!(
        (tr.outcome.status, tr.outcome.samples, tr.samples()),
        (Status::NumericalFailure, 0, 0)
    );
    let sc = paper_scenario(DMatrix::identity(2, 2), 1.0);
    assert_eq!(
        sc.rk4_step(&DVector::zeros(3)),
        Err(Status::NumericalFailure)
    );
    assert_eq!(
        sc.closed_loop_rate(&DVector::from_element(4, f64::NAN)),
        Err(Status::NumericalFailure)
    );
}

#[test]
fn offset_sonar_goal_inside_min_range_is_refused() {
    // The reviewer's case: δ* = 0.3 from a sonar 0.1 m off the body origin puts the origin
    // within 0.4 m of the landmark at the goal, inside min_range = 0.5: a sure collision.
    let make = |offset: f64, range: f64, min_range: f64| {
        let sonar = Sensor::new(SensorModel::Range, 0)
            .with_mount(Mount::from_vector(Space::Planar, &[offset, 0.0, 0.0]).unwrap());
        let stack = Stack::new(
            Robot::unicycle(),
            vec![[6.0, 3.0, 0.0]],
            vec![
                Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0),
                sonar,
            ],
        )
        .unwrap();
        let c = StackController::new(
            &stack,
            DMatrix::identity(2, 2),
            DVector::from_vec(vec![0.0, range]),
            Inversion::Auto,
            1e8,
            0.0,
        )
        .unwrap();
        StackScenario::new(stack, c, &[0.0, 0.0, 0.0], 0.01, 20.0, 1e-3, min_range)
    };
    let e = make(0.1, 0.3, 0.5).unwrap_err();
    assert!(
        matches!(
            &e,
            EvsError::InvalidParameter {
                name: "desired",
                ..
            }
        ) && e.to_string().contains("entry 1 = 0.3 (range of sensor 1)")
            && e.to_string().contains("min_range = 0.5"),
        "{e}"
    );
    assert!(make(-0.1, 0.3, 0.5).is_err() && make(0.1, 0.4, 0.5).is_err());
    // Beyond the bound the goal may be clear of min_range: accepted as before.
    assert!(make(0.1, 0.45, 0.5).is_ok() && make(0.0, 0.51, 0.5).is_ok());
    assert!(
        make(0.0, 0.5, 0.5)
            .unwrap_err()
            .to_string()
            .contains("must exceed min_range = 0.5")
    );
}

#[test]
fn overflowing_initial_rotation_is_refused_naming_the_pose() {
    let stack = spatial_stack(Robot::free_flyer());
    let c = StackController::new(
        &stack,
        DMatrix::identity(6, 6),
        stack.measure(&[0.0; 6]).unwrap(),
        Inversion::Auto,
        1e8,
        1e-3,
    )
    .unwrap();
    let sc = StackScenario::new(stack.clone(), c.clone(), &[0.0; 6], 0.01, 1.0, 1e-3, 0.0).unwrap();
    let bad = [0.0, 0.0, 0.0, 1e155, 1e155, 0.0];
    for e in [
        StackScenario::new(stack, c, &bad, 0.01, 1.0, 1e-3, 0.0).unwrap_err(),
        sc.check_start(&bad).unwrap_err(),
    ] {
        assert!(
            matches!(
                &e,
                EvsError::InvalidParameter {
                    name: "initial_pose",
                    ..
                }
            ) && e.to_string().contains("rotation vector overflows"),
            "{e}"
        );
    }
}

#[test]
fn too_many_steps_are_shown_in_scientific_notation() {
    let stack = paper_stack();
    let c = StackController::new(
        &stack,
        DMatrix::identity(2, 2),
        DVector::from_vec(vec![0.0, 2.0]),
        Inversion::Auto,
        1e8,
        0.0,
    )
    .unwrap();
    let e = StackScenario::new(stack, c, &[0.0; 3], 1.0, 1e300, 1e-3, 0.0)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("duration / dt = 1e300 steps is too many") && e.len() < 200,
        "{e}"
    );
    // The 2×2 path's message alike.
    let c = Controller::new(
        1.0,
        Gain::diagonal(1.0, 1.0).unwrap(),
        Vector2::new(0.0, 2.0),
    )
    .unwrap();
    let e = Scenario::new(
        Point2::new(6.0, 3.0),
        nalgebra::Vector3::zeros(),
        c,
        1.0,
        1e300,
        1e-3,
        0.0,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("duration / dt = 1e300 steps is too many") && e.len() < 200,
        "{e}"
    );
}

#[test]
fn status_resolution_is_shared() {
    // The stack tracker and the 2×2 tracker resolve a run's status by one rule.
    use crate::simulation::resolve_status;
    assert_eq!(
        resolve_status(Some(Status::Collision), Some(1.0)),
        (Status::Collision, None)
    );
    assert_eq!(
        resolve_status(None, Some(1.5)),
        (Status::Converged, Some(1.5))
    );
    assert_eq!(resolve_status(None, None), (Status::NotConverged, None));
    let o = simulate_stack(&paper_scenario(DMatrix::identity(2, 2), 20.0), 1).outcome;
    assert!(o.converged && o.status == Status::Converged && o.convergence_time > 0.0);
    let o = simulate_stack(&paper_scenario(DMatrix::identity(2, 2), 0.5), 1).outcome;
    assert!(!o.converged && o.status == Status::NotConverged && o.convergence_time.is_nan());
}

#[test]
fn cancellable_run_stops_on_the_flag_and_otherwise_matches() {
    let sc = paper_scenario(DMatrix::identity(2, 2), 20.0);
    let flag = AtomicBool::new(false);
    let r = simulate_stack_cancellable(&sc, 7, &flag).unwrap();
    // NaN-safe equality of every recorded number and the outcome.
    assert_eq!(format!("{r:?}"), format!("{:?}", simulate_stack(&sc, 7)));
    flag.store(true, Ordering::Relaxed);
    let r = simulate_stack_cancellable(&sc, 7, &flag);
    assert!(matches!(r, Err(EvsError::Cancelled)), "{r:?}");
    // 10⁹ steps, which would take minutes: the flag is read inside the run.
    let long = paper_scenario(DMatrix::identity(2, 2), 1e7);
    let r = crate::batch::cancel_mid_run(|f| simulate_stack_cancellable(&long, 1_000_000, f));
    assert!(matches!(r, Err(EvsError::Cancelled)), "{r:?}");
}
