use super::*;
use crate::simulation::{MAX_CONTROL, Status};
use crate::stack::fixtures::*;
use crate::stack::{Inversion, Robot, Sensor, SensorModel, Stack, simulate_stack};
use nalgebra::DVector;
use std::sync::atomic::{AtomicBool, AtomicUsize};

/// A unicycle on two landmarks with bearing + range each (4 × 2, pseudo-inverse / DLS).
fn scenario(duration: f64) -> StackScenario {
    let sensors = (0..2)
        .flat_map(|l| {
            [
                Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, l),
                Sensor::new(SensorModel::Range, l),
            ]
        })
        .collect();
    let stack = Stack::new(
        Robot::unicycle(),
        vec![[6.0, 3.0, 0.0], [7.0, 1.0, 0.0]],
        sensors,
    )
    .unwrap();
    let desired = stack.measure(&[3.0, 2.0, 0.3]).unwrap();
    let c = StackController::new(
        &stack,
        DMatrix::identity(4, 4),
        desired,
        Inversion::Auto,
        1e3,
        1e-2,
    )
    .unwrap();
    StackScenario::new(stack, c, &[0.0, 0.0, 0.0], 0.02, duration, 1e-2, 0.3).unwrap()
}

/// Starts around the landmarks, some facing away (invalid start), and gains from gentle to
/// violent, so that several statuses occur.
fn inputs(n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut r = uniform(9);
    let (mut poses, mut gains) = (Vec::new(), Vec::new());
    for _ in 0..n {
        let (rho, phi) = (1.0 + 6.0 * r(), std::f64::consts::TAU * r());
        let (x, y) = (6.0 + rho * phi.cos(), 3.0 + rho * phi.sin());
        let heading = (3.0 - y).atan2(6.0 - x) + 4.4 * (r() - 0.5);
        poses.extend_from_slice(&[x, y, heading]);
        gains.push(0.1 + 3.0 * r());
    }
    (poses, gains)
}

/// `simulate_stack` of the scenario with pose `i` and gain `k` — by construction, through
/// the public API, as a user would (None where the start is out of the domain).
fn reference(
    sc: &StackScenario,
    pose: &[f64],
    k: DMatrix<f64>,
) -> Option<crate::stack::StackOutcome> {
    let c = StackController::new(
        &sc.stack,
        k,
        sc.controller.desired().clone(),
        sc.controller.inversion(),
        sc.controller.max_condition(),
        sc.controller.damping(),
    )
    .unwrap();
    StackScenario::new(
        sc.stack.clone(),
        c,
        pose,
        sc.dt,
        sc.duration(),
        sc.tolerance,
        sc.min_range,
    )
    .ok()
    .map(|s| simulate_stack(&s, usize::MAX).outcome)
}

#[test]
fn rows_equal_simulate_stack_bit_for_bit() {
    // The paper's stack (quick to converge) and the tall 4 × 2 stack (pseudo-inverse).
    let paper = {
        let p = paper_scenario(DMatrix::identity(2, 2), 1.0);
        StackScenario {
            dt: 0.05,
            steps: 160,
            tolerance: 1e-2,
            min_range: 0.3,
            ..p
        }
    };
    for (sc, n) in [(paper, 24), (scenario(2.0), 8)] {
        check_rows(&sc, n);
    }
}

fn check_rows(sc: &StackScenario, n: usize) {
    let k = sc.stack.features();
    let (poses, scalars) = inputs(n);
    let out = simulate_stack_batch(
        sc,
        &poses,
        StackGains::Scalar(&scalars),
        &BatchOptions::default(),
    )
    .unwrap();
    let mut seen = std::collections::HashSet::new();
    for (i, o) in out.iter().enumerate() {
        seen.insert(o.status);
        let pose = &poses[3 * i..3 * i + 3];
        match reference(sc, pose, DMatrix::identity(k, k) * scalars[i]) {
            Some(r) => assert_eq!(format!("{o:?}"), format!("{r:?}"), "row {i}"),
            None => {
                assert_eq!(o.samples, 0, "row {i}");
                assert!(o.final_features.iter().all(|x| x.is_nan()) && o.final_pose == pose);
                assert!(
                    matches!(
                        o.status,
                        Status::TargetLost | Status::Collision | Status::NumericalFailure
                    ),
                    "row {i}: {o:?}"
                );
            }
        }
    }
    if k == 2 {
        assert!(seen.len() >= 3, "want several statuses, saw {seen:?}");
    }
}

#[test]
fn gain_layouts_agree() {
    let sc = scenario(1.0);
    let (poses, scalars) = inputs(3);
    let diag: Vec<f64> = scalars.iter().flat_map(|&k| [k; 4]).collect();
    let full: Vec<f64> = scalars
        .iter()
        .flat_map(|&k| {
            DMatrix::<f64>::identity(4, 4)
                .scale(k)
                .transpose()
                .as_slice()
                .to_vec()
        })
        .collect();
    let run = |g| {
        format!(
            "{:?}",
            simulate_stack_batch(&sc, &poses, g, &BatchOptions::default()).unwrap()
        )
    };
    let a = run(StackGains::Scalar(&scalars));
    assert_eq!(a, run(StackGains::Diagonal(&diag)));
    assert_eq!(a, run(StackGains::Full(&full)));
    // A full, non-symmetric gain row is read row-major.
    let k = skewed_gain(4, 3);
    let rows: Vec<f64> = k.transpose().as_slice().to_vec();
    let one = simulate_stack_batch(
        &sc,
        &[0.0, 0.0, 0.0],
        StackGains::Full(&rows),
        &BatchOptions::default(),
    )
    .unwrap();
    assert_eq!(
        format!("{:?}", one[0]),
        format!("{:?}", reference(&sc, &[0.0, 0.0, 0.0], k).unwrap())
    );
    // The scenario's gain.
    let s = simulate_stack_batch(
        &sc,
        &[0.0, 0.0, 0.0],
        StackGains::Scenario,
        &BatchOptions::default(),
    )
    .unwrap();
    assert_eq!(
        format!("{:?}", s[0]),
        format!("{:?}", simulate_stack(&sc, 1).outcome)
    );
}

#[test]
fn bit_identical_across_threads_and_chunking() {
    let sc = scenario(1.0);
    let (poses, scalars) = inputs(9);
    let run = |p: &[f64], g: &[f64], threads| {
        format!(
            "{:?}",
            simulate_stack_batch(
                &sc,
                p,
                StackGains::Scalar(g),
                &BatchOptions {
                    threads,
                    ..Default::default()
                }
            )
            .unwrap()
        )
    };
    let one = run(&poses, &scalars, Some(1));
    assert_eq!(one, run(&poses, &scalars, Some(2)));
    let all = simulate_stack_batch(
        &sc,
        &poses,
        StackGains::Scalar(&scalars),
        &BatchOptions::default(),
    )
    .unwrap();
    let tail = simulate_stack_batch(
        &sc,
        &poses[9..],
        StackGains::Scalar(&scalars[3..]),
        &BatchOptions::default(),
    )
    .unwrap();
    assert_eq!(format!("{:?}", &all[3..]), format!("{tail:?}"));
}

#[test]
fn spatial_batch_rows_match() {
    let img = |l| Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, l);
    let stack = Stack::new(
        Robot::free_flyer(),
        vec![[5.0, 0.5, 0.3], [5.5, -0.6, 0.2], [4.8, 0.1, -0.7]],
        vec![img(0), img(1), img(2)],
    )
    .unwrap();
    let desired = stack.measure(&[1.0, 0.2, -0.1, 0.05, -0.1, 0.1]).unwrap();
    let c = StackController::new(
        &stack,
        DMatrix::identity(6, 6),
        desired,
        Inversion::Auto,
        1e6,
        1e-3,
    )
    .unwrap();
    let sc = StackScenario::new(stack, c, &[0.0; 6], 0.05, 1.0, 1e-3, 0.0).unwrap();
    let poses = [
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2, -0.1, 0.1, 0.05, 0.0, -0.05, 0.0, 0.0, 0.0, 0.0, 0.0,
        3.0,
    ];
    let diag: Vec<f64> = (0..18).map(|i| 0.5 + 0.1 * i as f64).collect();
    let out = simulate_stack_batch(
        &sc,
        &poses,
        StackGains::Diagonal(&diag),
        &BatchOptions::default(),
    )
    .unwrap();
    for i in 0..2 {
        let k = DMatrix::from_diagonal(&DVector::from_column_slice(&diag[6 * i..6 * i + 6]));
        assert_eq!(
            format!("{:?}", out[i]),
            format!("{:?}", reference(&sc, &poses[6 * i..6 * i + 6], k).unwrap())
        );
    }
    assert_eq!((out[2].status, out[2].samples), (Status::TargetLost, 0)); // facing away
}

#[test]
fn bad_input_names_the_row() {
    let sc = scenario(1.0);
    let opts = BatchOptions::default();
    let e = simulate_stack_batch(
        &sc,
        &[0.0, 0.0, 0.0, 1.0, f64::NAN, 0.0],
        StackGains::Scenario,
        &opts,
    )
    .unwrap_err();
    assert!(e.to_string().contains("row 1"), "{e}");
    let e =
        simulate_stack_batch(&sc, &[0.0; 6], StackGains::Scalar(&[1.0, -1.0]), &opts).unwrap_err();
    assert!(
        e.to_string().contains("row 1") && e.to_string().contains("gain"),
        "{e}"
    );
    let e = simulate_stack_batch(
        &sc,
        &[0.0; 6],
        StackGains::Diagonal(&[1.0, 1.0, 1.0, 1.0, 1.0, f64::NAN, 1.0, 1.0]),
        &opts,
    )
    .unwrap_err();
    assert!(e.to_string().contains("row 1"), "{e}");
    assert!(matches!(
        simulate_stack_batch(&sc, &[], StackGains::Scenario, &opts),
        Err(EvsError::Shape { .. })
    ));
    assert!(matches!(
        simulate_stack_batch(&sc, &[0.0; 4], StackGains::Scenario, &opts),
        Err(EvsError::Shape { .. })
    ));
    assert!(matches!(
        simulate_stack_batch(&sc, &[0.0; 6], StackGains::Diagonal(&[1.0; 4]), &opts),
        Err(EvsError::Shape { name: "gains", .. })
    ));
    assert!(matches!(
        simulate_stack_batch(&sc, &[0.0; 3], StackGains::Full(&[1.0; 4]), &opts),
        Err(EvsError::Shape { name: "gains", .. })
    ));
}

#[test]
fn cancel_stops_a_trajectory_mid_run() {
    // 10⁹ steps: the flag is read inside the run, not only between rows.
    let sc = scenario(2e7);
    let (poses, scalars) = inputs(2);
    let r = crate::batch::cancel_mid_run(|flag| {
        let opts = BatchOptions {
            cancel: Some(flag),
            ..Default::default()
        };
        simulate_stack_batch(&sc, &poses, StackGains::Scalar(&scalars), &opts)
    });
    assert!(matches!(r, Err(EvsError::Cancelled)), "{r:?}");
}

#[test]
fn cancel_stops_and_progress_counts() {
    let sc = scenario(1.0);
    let (poses, scalars) = inputs(4);
    let flag = AtomicBool::new(true);
    let r = simulate_stack_batch(
        &sc,
        &poses,
        StackGains::Scalar(&scalars),
        &BatchOptions {
            cancel: Some(&flag),
            ..Default::default()
        },
    );
    assert!(matches!(r, Err(EvsError::Cancelled)));
    let done = AtomicUsize::new(0);
    simulate_stack_batch(
        &sc,
        &poses,
        StackGains::Scalar(&scalars),
        &BatchOptions {
            completed: Some(&done),
            threads: Some(2),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(done.load(Ordering::Relaxed), 4);
}

#[test]
fn overflowing_rotation_rows_are_refused() {
    // A rotation vector whose norm overflows has no rotation: malformed, naming the row.
    let img = |l| Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, l);
    let stack = Stack::new(
        Robot::free_flyer(),
        vec![[5.0, 0.5, 0.3], [5.5, -0.6, 0.2], [4.8, 0.1, -0.7]],
        vec![img(0), img(1), img(2)],
    )
    .unwrap();
    let desired = stack.measure(&[1.0, 0.2, -0.1, 0.05, -0.1, 0.1]).unwrap();
    let c = StackController::new(
        &stack,
        DMatrix::identity(6, 6),
        desired,
        Inversion::Auto,
        1e6,
        1e-3,
    )
    .unwrap();
    let sc = StackScenario::new(stack, c, &[0.0; 6], 0.05, 1.0, 1e-3, 0.0).unwrap();
    let poses = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2e154];
    let e = simulate_stack_batch(&sc, &poses, StackGains::Scenario, &BatchOptions::default())
        .unwrap_err();
    assert!(
        matches!(
            &e,
            EvsError::InvalidParameter {
                name: "initial_poses",
                ..
            }
        ) && e.to_string().contains("row 1")
            && e.to_string().contains("overflows"),
        "{e}"
    );
}

#[test]
fn a_control_beyond_the_bound_is_a_numerical_failure_in_rows_and_simulate() {
    // The paper's stack with K = 1e10 I at dt = 1e-12 (k dt = 0.01, RK4 stable): |u₁| is ~5e10
    // at the first sample, which is recorded, and the run stops there. K = 1e8 I stays below
    // the bound and runs to the end. A row of each gain equals `simulate_stack` of it.
    let stack = paper_stack();
    let desired = DVector::from_vec(vec![0.0, 2.0]);
    let c = StackController::new(
        &stack,
        DMatrix::identity(2, 2),
        desired,
        Inversion::Auto,
        1e8,
        1e-3,
    )
    .unwrap();
    let base = StackScenario::new(stack, c, &[0.0; 3], 1e-12, 1e-10, 1e-3, 0.0).unwrap();
    let rows = simulate_stack_batch(
        &base,
        &[0.0; 6],
        StackGains::Scalar(&[1e10, 1e8]),
        &BatchOptions::default(),
    )
    .unwrap();
    for (row, (k, status, samples)) in rows.iter().zip([
        (1e10, Status::NumericalFailure, 1),
        (1e8, Status::NotConverged, 101),
    ]) {
        let sc = StackScenario {
            controller: base
                .controller
                .with_gain_unchecked(DMatrix::from_diagonal_element(2, 2, k)),
            ..base.clone()
        };
        let tr = simulate_stack(&sc, 1);
        let o = &tr.outcome;
        assert_eq!((o.status, o.samples), (status, samples), "{k}");
        assert_eq!(tr.samples(), samples);
        let peak = o.peak_input.iter().copied().fold(0.0, f64::max);
        assert_eq!(
            peak > MAX_CONTROL,
            status == Status::NumericalFailure,
            "{peak}"
        );
        // The history records the control that ended the run.
        assert_eq!(
            tr.controls.iter().map(|u| u.abs()).fold(0.0, f64::max),
            peak
        );
        assert_eq!(format!("{row:?}"), format!("{o:?}"));
    }
}
