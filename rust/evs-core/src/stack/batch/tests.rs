use super::*;
use crate::simulation::{MAX_CONTROL, Status};
use crate::stack::StackBarrier;
use crate::stack::fixtures::*;
use crate::stack::simd::field::Plan;
use crate::stack::{Inversion, Robot, Sensor, SensorModel, Stack, simulate_stack};
use nalgebra::DVector;
use std::sync::atomic::{AtomicBool, AtomicUsize};

/// A unicycle on two landmarks with bearing + range each (4 × 2, pseudo-inverse / DLS).
/// The default engine: `simulate_stack`'s loop for every row, bit for bit.
fn reference_batch(
    sc: &StackScenario,
    poses: &[f64],
    gains: StackGains<'_>,
    opts: &BatchOptions<'_>,
) -> Result<Vec<StackOutcome>> {
    simulate_stack_batch_on(sc, poses, gains, opts, StackEngine::Lanes)
}

/// The general loop for every row.
fn general_batch(
    sc: &StackScenario,
    poses: &[f64],
    gains: StackGains<'_>,
    opts: &BatchOptions<'_>,
) -> Result<Vec<StackOutcome>> {
    simulate_stack_batch_on(sc, poses, gains, opts, StackEngine::General)
}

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
    let out = reference_batch(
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
            reference_batch(&sc, &poses, g, &BatchOptions::default()).unwrap()
        )
    };
    let a = run(StackGains::Scalar(&scalars));
    assert_eq!(a, run(StackGains::Diagonal(&diag)));
    assert_eq!(a, run(StackGains::Full(&full)));
    // A full, non-symmetric gain row is read row-major.
    let k = skewed_gain(4, 3);
    let rows: Vec<f64> = k.transpose().as_slice().to_vec();
    let one = reference_batch(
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
    let s = reference_batch(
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
            reference_batch(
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
    let all = reference_batch(
        &sc,
        &poses,
        StackGains::Scalar(&scalars),
        &BatchOptions::default(),
    )
    .unwrap();
    let tail = reference_batch(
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
    let out = reference_batch(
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
    let e = reference_batch(
        &sc,
        &[0.0, 0.0, 0.0, 1.0, f64::NAN, 0.0],
        StackGains::Scenario,
        &opts,
    )
    .unwrap_err();
    assert!(e.to_string().contains("row 1"), "{e}");
    let e = reference_batch(&sc, &[0.0; 6], StackGains::Scalar(&[1.0, -1.0]), &opts).unwrap_err();
    assert!(
        e.to_string().contains("row 1") && e.to_string().contains("gain"),
        "{e}"
    );
    let e = reference_batch(
        &sc,
        &[0.0; 6],
        StackGains::Diagonal(&[1.0, 1.0, 1.0, 1.0, 1.0, f64::NAN, 1.0, 1.0]),
        &opts,
    )
    .unwrap_err();
    assert!(e.to_string().contains("row 1"), "{e}");
    assert!(matches!(
        reference_batch(&sc, &[], StackGains::Scenario, &opts),
        Err(EvsError::Shape { .. })
    ));
    assert!(matches!(
        reference_batch(&sc, &[0.0; 4], StackGains::Scenario, &opts),
        Err(EvsError::Shape { .. })
    ));
    assert!(matches!(
        reference_batch(&sc, &[0.0; 6], StackGains::Diagonal(&[1.0; 4]), &opts),
        Err(EvsError::Shape { name: "gains", .. })
    ));
    assert!(matches!(
        reference_batch(&sc, &[0.0; 3], StackGains::Full(&[1.0; 4]), &opts),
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
        reference_batch(&sc, &poses, StackGains::Scalar(&scalars), &opts)
    });
    assert!(matches!(r, Err(EvsError::Cancelled)), "{r:?}");
}

#[test]
fn cancel_stops_and_progress_counts() {
    let sc = scenario(1.0);
    let (poses, scalars) = inputs(4);
    let flag = AtomicBool::new(true);
    let r = reference_batch(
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
    reference_batch(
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
    let e =
        reference_batch(&sc, &poses, StackGains::Scenario, &BatchOptions::default()).unwrap_err();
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
    let rows = reference_batch(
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

/// `a` equals `b` to `1e-9` relative (`1e-9` absolute below 1); NaN equals NaN.
fn close(a: f64, b: f64) -> bool {
    (a.is_nan() && b.is_nan()) || a == b || (a - b).abs() <= 1e-9 * b.abs().max(1.0)
}

/// Runs `poses` on the general loop and compares every row with the default engine's (which is
/// `simulate_stack`'s, bit for bit): statuses and sample counts exactly, numbers to round-off.
/// Returns the statuses seen.
fn check_general_rows(
    sc: &StackScenario,
    poses: &[f64],
    gains: StackGains<'_>,
) -> std::collections::HashSet<Status> {
    let opts = BatchOptions::default();
    let fast = reference_batch(sc, poses, gains, &opts).unwrap();
    let slow = general_batch(sc, poses, gains, &opts).unwrap();
    let mut seen = std::collections::HashSet::new();
    for (i, (f, r)) in fast.iter().zip(&slow).enumerate() {
        seen.insert(f.status);
        assert_eq!(
            (f.status, f.converged, f.samples),
            (r.status, r.converged, r.samples),
            "row {i}: {f:?} vs {r:?}"
        );
        let numbers = |o: &StackOutcome| {
            [
                o.convergence_time,
                o.path_length,
                o.min_range,
                o.max_condition,
            ]
            .into_iter()
            .chain(o.final_pose.iter().copied())
            .chain(o.final_features.iter().copied())
            .chain(o.final_error.iter().copied())
            .chain(o.peak_input.iter().copied())
            .collect::<Vec<_>>()
        };
        for (a, b) in numbers(f).into_iter().zip(numbers(r)) {
            assert!(close(a, b), "row {i}: {a:?} vs {b:?}\n{f:?}\n{r:?}");
        }
    }
    seen
}

/// Rows of poses `centre + spread · (uniform − ½)`, entry by entry.
fn around(centre: &[f64], spread: &[f64], n: usize, seed: u64) -> Vec<f64> {
    let mut r = uniform(seed);
    (0..n)
        .flat_map(|_| {
            centre
                .iter()
                .zip(spread)
                .map(|(c, s)| c + s * (r() - 0.5))
                .collect::<Vec<_>>()
        })
        .collect()
}

/// The free flyer on four image points (`J` of 8 × 6), as the bench runs it.
fn four_point_flyer(inversion: Inversion, duration: f64) -> StackScenario {
    let landmarks: Vec<[f64; 3]> = (0..4)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / 4.0;
            [5.0 + 0.3 * (i % 2) as f64, a.cos(), 0.7 * a.sin()]
        })
        .collect();
    let sensors = (0..4)
        .map(|l| Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, l))
        .collect();
    let stack = Stack::new(Robot::free_flyer(), landmarks, sensors).unwrap();
    let desired = stack.measure(&[0.5, 0.2, 0.1, 0.05, -0.05, 0.1]).unwrap();
    let c = StackController::new(
        &stack,
        DMatrix::identity(8, 8),
        desired,
        inversion,
        1e6,
        1e-3,
    )
    .unwrap();
    StackScenario::new(stack, c, &[0.0; 6], 0.02, duration, 1e-3, 0.0).unwrap()
}

#[test]
fn simd_rows_equal_the_general_loop_on_the_four_point_flyer() {
    for inversion in [Inversion::Auto, Inversion::PseudoInverse] {
        let sc = four_point_flyer(inversion, 3.0);
        assert!(Plan::new(&sc).is_some());
        // Some starts turn a landmark out of view (a large rotation): TargetLost.
        let poses = around(&[0.0; 6], &[2.0, 1.2, 1.2, 0.4, 0.4, 1.6], 24, 5);
        let scalars: Vec<f64> = (0..24).map(|i| 0.3 + 0.2 * i as f64).collect();
        let seen = check_general_rows(&sc, &poses, StackGains::Scalar(&scalars));
        assert!(seen.contains(&Status::Converged), "{seen:?}");
        // Directly against simulate_stack, too.
        let one = StackScenario {
            initial_pose: poses[..6].to_vec(),
            ..sc.clone()
        };
        let row = &reference_batch(
            &sc,
            &poses[..6],
            StackGains::Scenario,
            &BatchOptions::default(),
        )
        .unwrap()[0];
        let r = simulate_stack(&one, usize::MAX).outcome;
        assert_eq!(format!("{row:?}"), format!("{r:?}"));
    }
}

#[test]
fn simd_rows_equal_the_general_loop_on_the_paper_unicycle() {
    let sc = StackScenario {
        dt: 0.05,
        steps: 160,
        tolerance: 1e-2,
        min_range: 0.3,
        ..paper_scenario(DMatrix::identity(2, 2), 1.0)
    };
    assert!(Plan::new(&sc).is_some());
    let (poses, scalars) = inputs(40);
    let seen = check_general_rows(&sc, &poses, StackGains::Scalar(&scalars));
    assert!(seen.len() >= 3, "want several statuses, saw {seen:?}");
}

#[test]
fn simd_rows_equal_the_general_loop_on_omnidirectional_and_mixed_stacks() {
    // Planar: two bearings and two ranges on an omnidirectional robot (4 × 3).
    let planar = planar_stack(Robot::omnidirectional());
    // Spatial: two image points and two ranges, on a free flyer (6 × 6) and on a 4-input
    // custom robot (6 × 4).
    let spatial = spatial_stack(Robot::free_flyer());
    let custom = spatial_stack(custom_spatial());
    let cases = [
        (planar, vec![1.0, 0.3, 0.1], vec![1.6, 1.6, 0.8]),
        (spatial, vec![0.0; 6], vec![0.8, 0.8, 0.8, 0.3, 0.3, 0.3]),
        (custom, vec![0.0; 6], vec![0.6, 0.6, 0.6, 0.2, 0.2, 0.2]),
    ];
    for (n, (stack, centre, spread)) in cases.into_iter().enumerate() {
        let (k, m) = (stack.features(), stack.inputs());
        let goal: Vec<f64> = centre.iter().map(|c| c + 0.1).collect();
        let desired = stack.measure(&goal).unwrap();
        let c = StackController::new(
            &stack,
            skewed_gain(k, 3 + n as u64) * 3.0,
            desired,
            Inversion::Auto,
            1e6,
            1e-3,
        )
        .unwrap();
        let sc = StackScenario::new(stack, c, &goal, 0.02, 5.0, 1e-3, 0.2).unwrap();
        assert!(Plan::new(&sc).is_some(), "{k} × {m}");
        let poses = around(&centre, &spread, 16, 11 + n as u64);
        let seen = check_general_rows(&sc, &poses, StackGains::Scenario);
        // The tall planar stack servos slowly from far starts: it need not converge in 5 s.
        assert!(
            seen.contains(&Status::Converged) || (k > m && seen.contains(&Status::NotConverged)),
            "{k} × {m}: {seen:?}"
        );
    }
}

#[test]
fn simd_rows_are_the_same_bits_whatever_threads_and_chunking() {
    let sc = four_point_flyer(Inversion::Auto, 1.0);
    let poses = around(&[0.0; 6], &[1.0, 0.6, 0.6, 0.2, 0.2, 0.3], 9, 7);
    let run = |p: &[f64], threads| {
        let opts = BatchOptions {
            threads,
            ..Default::default()
        };
        format!(
            "{:?}",
            reference_batch(&sc, p, StackGains::Scenario, &opts).unwrap()
        )
    };
    let one = run(&poses, Some(1));
    assert_eq!(one, run(&poses, Some(2)));
    let all = reference_batch(&sc, &poses, StackGains::Scenario, &BatchOptions::default()).unwrap();
    let tail = run(&poses[18..], Some(2));
    assert_eq!(format!("{:?}", &all[3..]), tail);
}

#[test]
fn laws_beyond_the_simd_engine_run_the_general_loop() {
    let base = four_point_flyer(Inversion::Auto, 1.0);
    let stack = base.stack.clone();
    let goal = [0.5, 0.2, 0.1, 0.05, -0.05, 0.1];
    let c = &base.controller;
    let held = [
        c.clone()
            .with_adaptive_gain(crate::stack::AdaptiveGain::new(4.0, 1.0, 10.0).unwrap()),
        c.clone()
            .with_interaction(&stack, crate::stack::Interaction::Mean, Some(&goal))
            .unwrap(),
    ];
    for (i, controller) in held.into_iter().enumerate() {
        let sc = StackScenario {
            controller,
            ..base.clone()
        };
        assert!(Plan::new(&sc).is_some(), "law {i}");
    }
    // A barrier is beyond the engine: the default batch is the general loop, bit for bit.
    let barrier = StackBarrier::new(&stack, Some(1.2), 0.3, 1.0).unwrap();
    let sc = StackScenario {
        controller: c.clone().with_barrier(&stack, barrier).unwrap(),
        ..base.clone()
    };
    assert!(Plan::new(&sc).is_none());
    let poses = around(&[0.0; 6], &[0.6, 0.4, 0.4, 0.1, 0.1, 0.2], 4, 13);
    let opts = BatchOptions::default();
    assert_eq!(
        format!(
            "{:?}",
            reference_batch(&sc, &poses, StackGains::Scenario, &opts).unwrap()
        ),
        format!(
            "{:?}",
            general_batch(&sc, &poses, StackGains::Scenario, &opts).unwrap()
        ),
    );
}
