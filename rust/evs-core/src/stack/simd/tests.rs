//! The SIMD engine against the general loop (the same closed loop to round-off, the same
//! statuses), and its rows the same bits whatever the instruction set, pack width and threads.

use super::field::Plan;
use super::kernel;
use crate::batch::{BatchOptions, Isa, available_isas};
use crate::simulation::Status;
use crate::stack::fixtures::*;
use crate::stack::law::{AdaptiveGain, Interaction};
use crate::stack::{
    ConditionMode, Inversion, Robot, Sensor, SensorModel, Stack, StackController, StackEngine,
    StackGains, StackOutcome, StackScenario, simulate_stack_batch_on,
};
use nalgebra::{DMatrix, DVector};

/// Every number of an outcome as bits, for exact comparison (NaN payloads included).
fn bits(o: &StackOutcome) -> Vec<u64> {
    let mut v = vec![
        o.status as u64,
        o.samples as u64,
        o.convergence_time.to_bits(),
        o.path_length.to_bits(),
        o.min_range.to_bits(),
        o.max_condition.to_bits(),
    ];
    for x in [
        &o.final_pose,
        &o.final_features,
        &o.final_error,
        &o.peak_input,
    ] {
        v.extend(x.iter().map(|x| x.to_bits()));
    }
    v
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a.is_nan() && b.is_nan()) || a == b || (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

/// A controller for `stack` servoing to the features at `goal`.
fn controller(stack: &Stack, goal: &[f64], inversion: Inversion) -> StackController {
    let k = stack.features();
    let desired = stack.measure(goal).unwrap();
    StackController::new(
        stack,
        DMatrix::identity(k, k),
        desired,
        inversion,
        1e6,
        1e-2,
    )
    .unwrap()
}

#[derive(Clone)]
struct Case {
    name: &'static str,
    sc: StackScenario,
    /// Starts around the scenario's initial pose, `pose_dim` each.
    poses: Vec<f64>,
}

fn starts(center: &[f64], spread: f64, n: usize, seed: u64) -> Vec<f64> {
    let mut r = uniform(seed);
    (0..n)
        .flat_map(|_| {
            center
                .iter()
                .map(|c| c + spread * (2.0 * r() - 1.0))
                .collect::<Vec<_>>()
        })
        .collect()
}

fn cases() -> Vec<Case> {
    let mut out = Vec::new();
    let mut push = |name, stack: Stack, _goal: &[f64], start: &[f64], c: StackController, dur| {
        let sc = StackScenario::new(stack, c, start, 0.02, dur * 0.5, 1e-3, 0.1).unwrap();
        let poses = starts(start, 0.3, 10, 7);
        out.push(Case { name, sc, poses });
    };
    let paper = paper_stack();
    let c = controller(&paper, &[3.0, 1.5, 0.4], Inversion::Auto);
    push("paper", paper, &[3.0, 1.5, 0.4], &[0.0, 0.0, 0.0], c, 4.0);
    for (name, robot) in [
        ("planar unicycle", Robot::unicycle()),
        ("planar custom", custom_planar()),
        ("planar omni", Robot::omnidirectional()),
    ] {
        let stack = planar_stack(robot);
        let goal = [3.0, 0.5, 0.1];
        for inv in [
            Inversion::Auto,
            Inversion::PseudoInverse,
            Inversion::DampedLeastSquares,
        ] {
            let c = controller(&stack, &goal, inv);
            push(name, stack.clone(), &goal, &[1.0, 0.0, 0.0], c, 3.0);
        }
    }
    for (name, robot) in [
        ("spatial flyer", Robot::free_flyer()),
        ("spatial custom", custom_spatial()),
    ] {
        let stack = spatial_stack(robot);
        let goal = [2.5, 0.3, 0.5, 0.05, -0.05, 0.1];
        let c = controller(&stack, &goal, Inversion::Auto);
        push(name, stack, &goal, &[1.5, 0.0, 0.2, 0.0, 0.0, 0.0], c, 3.0);
    }
    let square = square_of_points(Some(1.2));
    let goal = [0.8, 0.0, 0.0, 0.0, 0.0, 0.0];
    for inv in [Inversion::PseudoInverse, Inversion::Auto] {
        let c = controller(&square, &goal, inv);
        push(
            "square fov",
            square.clone(),
            &goal,
            &[0.2, 0.1, -0.1, 0.1, -0.1, 0.3],
            c,
            3.0,
        );
    }
    for interaction in [Interaction::Desired, Interaction::Mean] {
        let c = controller(&square, &goal, Inversion::PseudoInverse)
            .with_interaction(&square, interaction, Some(&goal))
            .unwrap();
        push(
            "square interaction",
            square.clone(),
            &goal,
            &[0.2, 0.1, -0.1, 0.1, -0.1, 0.3],
            c,
            3.0,
        );
    }
    let c = controller(&square, &goal, Inversion::PseudoInverse)
        .with_gain(skewed_gain(8, 3))
        .unwrap();
    push(
        "square full gain",
        square.clone(),
        &goal,
        &[0.2, 0.1, -0.1, 0.1, -0.1, 0.3],
        c,
        3.0,
    );
    let c = controller(&square, &goal, Inversion::PseudoInverse)
        .with_adaptive_gain(AdaptiveGain::new(4.0, 0.5, 30.0).unwrap());
    push(
        "square adaptive",
        square,
        &goal,
        &[0.2, 0.1, -0.1, 0.1, -0.1, 0.3],
        c,
        3.0,
    );
    // A square stack: the omnidirectional robot on a bearing and a range of one landmark and
    // the bearing of another (3 × 3, LU).
    let square3 = Stack::new(
        Robot::omnidirectional(),
        vec![[6.0, 1.0, 0.0], [5.0, -2.0, 0.0]],
        vec![
            Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0),
            Sensor::new(SensorModel::Range, 0),
            Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 1),
        ],
    )
    .unwrap();
    let goal = [2.0, 0.5, 0.2];
    for inv in [Inversion::Exact, Inversion::Auto] {
        let c = controller(&square3, &goal, inv);
        push(
            "square 3x3",
            square3.clone(),
            &goal,
            &[1.5, 0.3, 0.1],
            c,
            3.0,
        );
    }
    // A wide stack: one bearing for a unicycle (1 × 2, least norm).
    let wide = Stack::new(
        Robot::unicycle(),
        vec![[5.0, 1.0, 0.0]],
        vec![Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0)],
    )
    .unwrap();
    let c = StackController::new(
        &wide,
        DMatrix::identity(1, 1),
        DVector::from_vec(vec![0.0]),
        Inversion::PseudoInverse,
        1e6,
        0.0,
    )
    .unwrap();
    push("wide", wide, &[0.0; 3], &[0.0, 0.0, 0.0], c, 3.0);
    out
}

#[test]
fn every_case_is_held_by_the_engine() {
    for case in cases() {
        assert!(Plan::new(&case.sc).is_some(), "{}", case.name);
    }
}

#[test]
fn lanes_equal_the_general_loop_to_round_off() {
    lanes_equal_the_general_loop(ConditionMode::Exact);
}

#[test]
fn lanes_equal_the_general_loop_reporting_the_bound() {
    lanes_equal_the_general_loop(ConditionMode::Bound);
}

/// `case` reporting `cond J` as `mode` says.
fn with_condition(case: &Case, mode: ConditionMode) -> StackScenario {
    let mut sc = case.sc.clone();
    sc.controller = sc.controller.with_condition(mode);
    sc
}

fn lanes_equal_the_general_loop(mode: ConditionMode) {
    let mut all = std::collections::BTreeSet::new();
    for mut case in cases() {
        case.sc = with_condition(&case, mode);
        let opts = BatchOptions::default();
        let run = |e| {
            simulate_stack_batch_on(&case.sc, &case.poses, StackGains::Scenario, &opts, e).unwrap()
        };
        let (lanes, general) = (run(StackEngine::Lanes), run(StackEngine::General));
        let mut statuses = std::collections::BTreeMap::<String, usize>::new();
        for (i, (a, b)) in lanes.iter().zip(&general).enumerate() {
            let what = format!("{} row {i}: {a:?} vs {b:?}", case.name);
            assert_eq!((a.status, a.samples), (b.status, b.samples), "{what}");
            *statuses.entry(format!("{:?}", a.status)).or_default() += 1;
            let tol = 1e-7;
            for (x, y) in [
                (a.convergence_time, b.convergence_time),
                (a.path_length, b.path_length),
                (a.min_range, b.min_range),
            ] {
                assert!(close(x, y, tol), "{what}");
            }
            assert!(
                close(a.max_condition, b.max_condition, 1e-6),
                "{what}: cond {} vs {}",
                a.max_condition,
                b.max_condition
            );
            for (x, y) in [
                (&a.final_pose, &b.final_pose),
                (&a.final_features, &b.final_features),
                (&a.final_error, &b.final_error),
                (&a.peak_input, &b.peak_input),
            ] {
                assert!(x.iter().zip(y).all(|(x, y)| close(*x, *y, tol)), "{what}");
            }
        }
        eprintln!("{}: {statuses:?}", case.name);
        all.extend(statuses.into_keys());
    }
    // The cases end in several ways (a camera's field of view is left by some starts).
    assert!(
        all.contains("TargetLost") && all.contains("NotConverged"),
        "{all:?}"
    );
}

/// The bound changes what is reported, not the law: in the lanes every other number is the
/// same bits, and `max_condition` lies in `[cond, n cond]`, `n = min(k, m)`.
#[test]
fn the_bound_is_reported_within_its_limits_and_changes_nothing_else() {
    let opts = BatchOptions::default();
    for case in cases() {
        let run = |mode| {
            let sc = with_condition(&case, mode);
            simulate_stack_batch_on(
                &sc,
                &case.poses,
                StackGains::Scenario,
                &opts,
                StackEngine::Lanes,
            )
            .unwrap()
        };
        let (exact, bound) = (run(ConditionMode::Exact), run(ConditionMode::Bound));
        let n = case.sc.stack.features().min(case.sc.stack.inputs()) as f64;
        for (i, (a, b)) in exact.iter().zip(&bound).enumerate() {
            let what = format!("{} row {i}: {a:?} vs {b:?}", case.name);
            let (mut x, mut y) = (bits(a), bits(b));
            x.remove(5);
            y.remove(5);
            assert_eq!(x, y, "{what}");
            let (c, e) = (b.max_condition, a.max_condition);
            assert!(
                (c >= e * (1.0 - 1e-12) && c <= n * e * (1.0 + 1e-12))
                    || (a.samples == 0 && c.is_nan()),
                "{what}: bound {c} against cond {e}"
            );
        }
    }
}

#[test]
fn rows_are_the_same_bits_on_every_isa_width_and_thread_count() {
    for (mut case, mode) in cases()
        .into_iter()
        .flat_map(|c| [(c.clone(), ConditionMode::Exact), (c, ConditionMode::Bound)])
    {
        case.sc = with_condition(&case, mode);
        // 20 starts (the case's 10 and 0.9 × each of them): two packs of 16 and three of 8,
        // the last ones partial.
        let scaled: Vec<f64> = case.poses.iter().map(|x| 0.9 * x).collect();
        case.poses.extend(scaled);
        let plan = Plan::new(&case.sc).unwrap();
        let c = |_: usize| &case.sc.controller;
        let reference: Vec<_> = kernel::batch_width(
            Isa::Portable,
            1,
            &plan,
            &case.sc,
            &case.poses,
            &c,
            &BatchOptions::default(),
        )
        .unwrap()
        .iter()
        .map(bits)
        .collect();
        for isa in available_isas() {
            for w in [1, 4, 8, 16] {
                for threads in if w >= 8 { vec![1, 2] } else { vec![1] } {
                    let opts = BatchOptions {
                        threads: Some(threads),
                        ..BatchOptions::default()
                    };
                    let out = kernel::batch_width(isa, w, &plan, &case.sc, &case.poses, &c, &opts)
                        .unwrap();
                    let got: Vec<_> = out.iter().map(bits).collect();
                    assert_eq!(
                        got, reference,
                        "{} {isa:?} W = {w}, {threads} threads",
                        case.name
                    );
                }
            }
        }
    }
}

#[test]
fn a_failing_lane_leaves_its_neighbours_alone() {
    // The square of points, one start behind the square: its lane stops at once.
    let square = square_of_points(None);
    let goal = [0.8, 0.0, 0.0, 0.0, 0.0, 0.0];
    let c = controller(&square, &goal, Inversion::PseudoInverse);
    let sc = StackScenario::new(square, c, &[0.0; 6], 0.02, 2.0, 1e-3, 0.1).unwrap();
    let good = [0.2, 0.1, -0.1, 0.1, -0.1, 0.3];
    let behind = [3.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let alone = simulate_stack_batch_on(
        &sc,
        &good,
        StackGains::Scenario,
        &BatchOptions::default(),
        StackEngine::Lanes,
    )
    .unwrap();
    let mut poses = good.to_vec();
    poses.extend_from_slice(&behind);
    poses.extend_from_slice(&good);
    let out = simulate_stack_batch_on(
        &sc,
        &poses,
        StackGains::Scenario,
        &BatchOptions::default(),
        StackEngine::Lanes,
    )
    .unwrap();
    assert_eq!(out[1].status, Status::TargetLost);
    assert_eq!(out[1].samples, 0);
    assert_eq!(bits(&out[0]), bits(&alone[0]));
    assert_eq!(bits(&out[2]), bits(&alone[0]));
}

/// One row per gain form and failure, in one pack: each equals `simulate_stack` of its start
/// and gain alone, bit for bit, and the general loop's status and sample count.
#[test]
fn mixed_gains_and_mid_run_failures_share_a_pack() {
    // The goal's image is wider than the 1 rad field of view (the square 0.5 m ahead): every
    // run that closes in loses a point on the way.
    let goal = [1.5, 0.0, 0.0, 0.0, 0.0, 0.0];
    let desired = square_of_points(None).measure(&goal).unwrap();
    let square = square_of_points(Some(1.0));
    let c = StackController::new(
        &square,
        DMatrix::identity(8, 8),
        desired,
        Inversion::PseudoInverse,
        1e6,
        1e-2,
    )
    .unwrap();
    let sc = StackScenario::new(square, c, &[0.0; 6], 0.02, 2.0, 1e-3, 0.1).unwrap();
    let good = [0.2, 0.05, 0.0, 0.0, 0.0, 0.1];
    let (l1, l2, l3) = (
        [0.3, 0.0, 0.0, 0.0, 0.0, -0.1],
        [0.0, 0.1, 0.1, 0.1, 0.0, 0.05],
        [0.5, -0.1, 0.0, 0.0, 0.1, 0.0],
    );
    let diagonal = DMatrix::identity(8, 8) * 1.5;
    let full = skewed_gain(8, 5);
    let violent = DMatrix::identity(8, 8) * 1e12; // u beyond MAX_CONTROL at the first sample
    let rows: Vec<(&[f64], &DMatrix<f64>)> = vec![
        (&good, &diagonal),
        (&l1, &full),
        (&good, &full),
        (&good, &violent),
        (&l2, &diagonal),
        (&good, &diagonal),
        (&good, &full),
        (&l3, &full),
        (&l1, &diagonal),
        (&l2, &full),
    ];
    let poses: Vec<f64> = rows.iter().flat_map(|(p, _)| p.to_vec()).collect();
    let gains: Vec<f64> = rows
        .iter()
        .flat_map(|(_, g)| g.transpose().as_slice().to_vec())
        .collect();
    let opts = BatchOptions::default();
    let run = |e| simulate_stack_batch_on(&sc, &poses, StackGains::Full(&gains), &opts, e).unwrap();
    let (lanes, general) = (run(StackEngine::Lanes), run(StackEngine::General));
    let mut seen = std::collections::BTreeSet::new();
    for (i, (pose, gain)) in rows.iter().enumerate() {
        let one = StackScenario {
            controller: sc.controller.with_gain((*gain).clone()).unwrap(),
            initial_pose: pose.to_vec(),
            ..sc.clone()
        };
        let alone = crate::stack::simulate_stack(&one, usize::MAX).outcome;
        assert_eq!(bits(&lanes[i]), bits(&alone), "row {i}");
        assert_eq!(
            (lanes[i].status, lanes[i].samples),
            (general[i].status, general[i].samples),
            "row {i}"
        );
        seen.insert((format!("{:?}", lanes[i].status), lanes[i].samples > 0));
    }
    for want in ["TargetLost", "NumericalFailure"] {
        assert!(
            seen.contains(&(want.to_string(), true)),
            "{want} mid-run: {seen:?}"
        );
    }
}

/// A collision (a landmark within `min_range`) ends the lane as the general loop ends it.
#[test]
fn collisions_match_the_general_loop() {
    // The paper's sensors on the target (6, 3), and an unobserved obstacle on the way there.
    let sensors = vec![
        Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0),
        Sensor::new(SensorModel::Range, 0),
    ];
    let stack = Stack::new(
        Robot::unicycle(),
        vec![[6.0, 3.0, 0.0], [2.0, 3.1, 0.0]],
        sensors,
    )
    .unwrap();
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
    let sc = StackScenario::new(stack, c, &[0.0, 3.0, 0.0], 0.02, 6.0, 1e-3, 0.5).unwrap();
    let poses = starts(&[0.0, 3.0, 0.0], 0.1, 9, 3);
    let opts = BatchOptions::default();
    let run = |e| simulate_stack_batch_on(&sc, &poses, StackGains::Scenario, &opts, e).unwrap();
    let (lanes, general) = (run(StackEngine::Lanes), run(StackEngine::General));
    for (i, (a, b)) in lanes.iter().zip(&general).enumerate() {
        assert_eq!(a.status, Status::Collision, "row {i}: {a:?}");
        assert_eq!((a.status, a.samples), (b.status, b.samples), "row {i}");
        assert!(
            a.samples > 1 && close(a.min_range, b.min_range, 1e-9),
            "row {i}"
        );
    }
}
