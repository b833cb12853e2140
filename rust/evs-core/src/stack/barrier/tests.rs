use super::*;
use crate::controller::{Controller, Gain};
use crate::safe::SafeSet;
use crate::simulation::Status;
use crate::stack::fixtures::*;
use crate::stack::simulate::{StackTrajectory, simulate_stack};
use crate::stack::{
    Frame, Inversion, Robot, Sensor, SensorModel, StackController, StackGains, StackScenario,
    simulate_stack_batch,
};
use nalgebra::{Matrix2, Vector2};

/// The projection by brute force: every subset of at most `m` constraints taken as
/// equalities, the feasible candidate nearest `u₀`.
fn oracle(a: &DMatrix<f64>, b: &DVector<f64>, u0: &DVector<f64>) -> DVector<f64> {
    let (n, m) = a.shape();
    let mut best: Option<(f64, DVector<f64>)> = None;
    for mask in 0u32..(1 << n) {
        let rows: Vec<usize> = (0..n).filter(|i| mask & (1 << i) != 0).collect();
        if rows.len() > m {
            continue;
        }
        let u = if rows.is_empty() {
            u0.clone()
        } else {
            let aw = DMatrix::from_fn(rows.len(), m, |r, c| a[(rows[r], c)]);
            let bw = DVector::from_fn(rows.len(), |r, _| b[rows[r]]);
            let Some(inv) = (&aw * aw.transpose()).try_inverse() else {
                continue;
            };
            u0 - aw.transpose() * (inv * (&aw * u0 - bw))
        };
        let feasible = (0..n).all(|i| (a.row(i) * &u)[0] >= b[i] - 1e-9);
        let cost = (&u - u0).norm_squared();
        if feasible && best.as_ref().is_none_or(|(c, _)| cost < *c) {
            best = Some((cost, u));
        }
    }
    best.expect("u = 0 is feasible").1
}

#[test]
fn the_projection_is_the_brute_force_optimum() {
    let mut r = uniform(11);
    let mut binding = 0;
    for case in 0..400 {
        let m = [1, 2, 3, 6][case % 4];
        let n = 1 + (case / 4) % 8;
        let a = DMatrix::from_fn(n, m, |_, _| 2.0 * r() - 1.0);
        // b ≤ 0 (u = 0 feasible), some exactly 0 (a constraint at its edge).
        let b = DVector::from_fn(n, |_, _| if r() < 0.15 { 0.0 } else { -2.0 * r() });
        let u0 = DVector::from_fn(m, |_, _| 6.0 * r() - 3.0);
        let flat: Vec<f64> = (0..n)
            .flat_map(|i| a.row(i).iter().copied().collect::<Vec<_>>())
            .collect();
        let mut u = vec![0.0; m];
        project(&flat, b.as_slice(), u0.as_slice(), &mut u, &mut Vec::new());
        let u = DVector::from_vec(u);
        let expected = oracle(&a, &b, &u0);
        assert!(
            (&u - &expected).amax() < 1e-9,
            "case {case}: {u} vs {expected}"
        );
        for i in 0..n {
            assert!(
                (a.row(i) * &u)[0] >= b[i] - 1e-12,
                "case {case}: row {i} violated"
            );
        }
        binding += usize::from((&u - &u0).amax() > 1e-12);
    }
    assert!(
        binding > 200,
        "only {binding} cases had a binding constraint"
    );
}

fn points_and_features(
    stack: &Stack,
    pose: &[f64],
) -> (Vec<Vector3<f64>>, DVector<f64>, DMatrix<f64>) {
    let points = stack.body_points(&Frame::from_vector(stack.space(), pose));
    let (s, j) = stack.evaluate(&points, true);
    (points, s, j)
}

/// `hᵢ` at a world pose.
fn h_at(stack: &Stack, b: &StackBarrier, pose: &[f64]) -> Vec<f64> {
    let (points, s, _) = points_and_features(stack, pose);
    b.values(&points, &s)
}

#[test]
fn constraint_rates_match_finite_differences_along_the_flow() {
    // ḣᵢ = aᵢᵀ u for the body twist ξ = M u held constant, for every model and mount.
    let cases = [
        (
            planar_stack(custom_planar()),
            vec![0.5, -0.4],
            Some(2.5),
            [1.0, 0.0, 0.2].to_vec(),
        ),
        (
            planar_stack(Robot::omnidirectional()),
            vec![0.5, -0.4, 0.3],
            Some(2.8),
            vec![0.3, -0.2, 0.1],
        ),
        (
            spatial_stack(custom_spatial()),
            vec![0.4, -0.3, 0.2, 0.5],
            Some(3.0),
            vec![0.2, 0.1, -0.1, 0.05, 0.1, -0.05],
        ),
        (
            spatial_stack(Robot::free_flyer()),
            vec![0.2, -0.3, 0.1, 0.4, 0.3, -0.2],
            Some(3.0),
            vec![0.1, 0.3, 0.2, 0.1, -0.05, 0.05],
        ),
    ];
    for (stack, u, fov, pose) in cases {
        let b = StackBarrier::new(&stack, fov, 0.25, 1.0).unwrap();
        assert!(b.bounds().len() >= 2);
        let u = DVector::from_vec(u);
        let xi = stack.robot().actuation() * &u;
        let (points, s, j) = points_and_features(&stack, &pose);
        let (mut h, mut a) = (Vec::new(), Vec::new());
        b.constraints(&points, &s, &j, &mut h, &mut a);
        assert_eq!(h, b.values(&points, &s));
        let fd = central(
            |t| DVector::from_vec(h_at(&stack, &b, &flow(stack.space(), &pose, &xi, t))),
            1e-6,
        );
        let m = stack.inputs();
        for (i, fd) in fd.iter().enumerate() {
            let rate: f64 = (0..m).map(|c| a[i * m + c] * u[c]).sum();
            assert!(
                (rate - fd).abs() < 1e-7 * (1.0 + fd.abs()),
                "{stack:?}: h{i} {rate} vs {fd}"
            );
        }
    }
}

/// The paper's stack with a 70° view on the bearing, through the barrier or not.
fn paper(
    fov: Option<f64>,
    gain: [f64; 4],
    desired: [f64; 2],
) -> (Stack, DVector<f64>, DMatrix<f64>) {
    let mut bearing = Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0);
    bearing.fov = fov;
    let stack = Stack::new(
        Robot::unicycle(),
        vec![[6.0, 3.0, 0.0]],
        vec![bearing, Sensor::new(SensorModel::Range, 0)],
    )
    .unwrap();
    (
        stack,
        DVector::from_column_slice(&desired),
        DMatrix::from_row_slice(2, 2, &gain),
    )
}

fn loop_of(
    stack: &Stack,
    k: &DMatrix<f64>,
    desired: &DVector<f64>,
    barrier: Option<&StackBarrier>,
    start: &[f64],
    min_range: f64,
    duration: f64,
) -> StackScenario {
    let mut c = StackController::new(
        stack,
        k.clone(),
        desired.clone(),
        Inversion::Auto,
        1e8,
        1e-3,
    )
    .unwrap();
    if let Some(b) = barrier {
        c = c.with_barrier(stack, b.clone()).unwrap();
    }
    StackScenario::new(stack.clone(), c, start, 0.01, duration, 0.02, min_range).unwrap()
}

/// min over the recorded samples and the constraints of `hᵢ`.
fn min_h(stack: &Stack, b: &StackBarrier, tr: &StackTrajectory) -> f64 {
    let d = stack.pose_dim();
    (0..tr.samples())
        .flat_map(|i| h_at(stack, b, &tr.poses[d * i..d * (i + 1)]))
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn the_barrier_keeps_the_view_where_the_proportional_law_loses_it() {
    // tests/test_barrier.py's case: a non-normal K swings the bearing out of a 1.2 rad view.
    let (stack, desired, k) = paper(Some(1.2), [2.0, 2.5, 0.0, 1.0], [0.0, 2.0]);
    let b = StackBarrier::new(&stack, None, 0.5, 1.0).unwrap();
    let prop = simulate_stack(
        &loop_of(&stack, &k, &desired, None, &[0.0; 3], 0.5, 20.0),
        1,
    );
    assert_eq!(prop.outcome.status, Status::TargetLost);
    assert!(min_h(&stack, &b, &prop) < 0.0 || prop.outcome.samples < 2001);
    let safe = simulate_stack(
        &loop_of(&stack, &k, &desired, Some(&b), &[0.0; 3], 0.5, 20.0),
        1,
    );
    assert_eq!(safe.outcome.status, Status::Converged, "{:?}", safe.outcome);
    let h = min_h(&stack, &b, &safe);
    assert!(h > 0.0, "{h:e}");
    let bound = (0.6f64).tan();
    assert!(safe.features.chunks(2).all(|s| s[0].abs() < bound));
    // The guarantee's rate: every hᵢ(t) ≥ hᵢ(0) e^{−αt} (to the integration error).
    let h0 = h_at(&stack, &b, &safe.poses[..3]);
    for i in 0..safe.samples() {
        let hi = h_at(&stack, &b, &safe.poses[3 * i..3 * i + 3]);
        for (c, (h, h0)) in hi.iter().zip(&h0).enumerate() {
            let floor = h0 * (-b.rate() * safe.time[i]).exp();
            assert!(*h >= floor - 1e-9, "sample {i} h{c}: {h} < {floor}");
        }
    }
}

#[test]
fn the_barrier_keeps_the_range_where_the_proportional_law_collides() {
    // δ̃(t) = e^{−t} (δ̃₀ + 1.9 t γ̃₀) under the proportional law dips below 0.4 m.
    let (stack, desired, k) = paper(None, [1.0, 0.0, -1.9, 1.0], [0.0, 1.0]);
    let start = [5.0, 3.0, 0.9];
    let b = StackBarrier::new(&stack, None, 0.4, 1.0).unwrap();
    assert_eq!(b.constraint_count(), 1); // no view bound: only the range
    let prop = simulate_stack(&loop_of(&stack, &k, &desired, None, &start, 0.4, 15.0), 1);
    assert_eq!(prop.outcome.status, Status::Collision);
    let safe = simulate_stack(
        &loop_of(&stack, &k, &desired, Some(&b), &start, 0.4, 15.0),
        1,
    );
    assert_eq!(safe.outcome.status, Status::Converged, "{:?}", safe.outcome);
    assert!(min_h(&stack, &b, &safe) > 0.0 && safe.outcome.min_range > 0.4);
}

#[test]
fn on_the_paper_stack_the_barrier_keeps_the_2x2_safe_set() {
    // What equals crate::safe's law: the set Ω = {|γ| < γ_b, δ > δ_min} (h ≥ 0 ⇔ s ∈ Ω), and
    // the law to first order at the goal (both are the proportional law there).
    let fov = 70f64.to_radians();
    let (stack, desired, k) = paper(Some(fov), [2.0, 2.5, 0.0, 1.0], [0.1, 2.0]);
    let b = StackBarrier::new(&stack, None, 0.4, 1.0).unwrap();
    let set = SafeSet::from_fov(Some(fov), 1.0, 0.4).unwrap();
    assert_eq!(b.bounds(), &[(0, set.bearing_bound())]);
    // The body point of features (γ, δ): x = δ λ / √(λ² + γ²), y = γ x / λ.
    let point = |s: &Vector2<f64>| {
        let x = s[1] / (1.0 + s[0] * s[0]).sqrt();
        Vector3::new(x, s[0] * x, 0.0)
    };
    let mut r = uniform(5);
    for _ in 0..2000 {
        let s = Vector2::new(2.0 * r() - 1.0, 1.2 * r());
        let h = b.values(&[point(&s)], &DVector::from_column_slice(s.as_slice()));
        assert_eq!(h.iter().all(|h| *h > 0.0), set.contains(&s), "{s}");
    }
    let two = Controller::new(
        1.0,
        Gain::new(Matrix2::new(2.0, 2.5, 0.0, 1.0)).unwrap(),
        Vector2::new(0.1, 2.0),
    )
    .unwrap()
    .with_barrier(set)
    .unwrap();
    let c = StackController::new(&stack, k, desired, Inversion::Exact, 1e8, 0.0)
        .unwrap()
        .with_barrier(&stack, b)
        .unwrap();
    let u_stack = |s: &Vector2<f64>| {
        let p = point(s);
        let (_, j) = stack.evaluate(&[p], true);
        c.step_safe(&[p], &j, &DVector::from_column_slice(s.as_slice()))
            .0
    };
    let dir = Vector2::new(0.6, -0.8);
    let gap = |eps: f64| {
        let s = Vector2::new(0.1, 2.0) + dir * eps;
        let (a, b) = (u_stack(&s), two.step(&s).unwrap());
        (a[0] - b[0]).abs().max((a[1] - b[1]).abs()) / eps
    };
    // |u − u_2×2| = O(ε²): the gap per unit offset shrinks linearly.
    let (g1, g2) = (gap(1e-3), gap(5e-4));
    assert!(g1 < 1e-2 && (g1 / g2 - 2.0).abs() < 0.05, "{g1:e} {g2:e}");
    // Far from the goal and the edges they differ: different laws, same set.
    let s = Vector2::new(0.3, 4.0);
    assert!(
        (u_stack(&s) - DVector::from_column_slice(two.step(&s).unwrap().as_slice())).amax() > 1e-2
    );
}

#[test]
fn the_four_point_flyer_keeps_every_point_in_view() {
    // The classic IBVS flyer with a 0.85 rad view and J at the goal (ViSP's DESIRED): a
    // rotation about the optical axis swings the points out of view under the proportional
    // law; the barrier keeps all eight image coordinates and four ranges, to convergence.
    use crate::stack::Interaction;
    let stack = square_of_points(Some(0.85));
    let goal = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0];
    let desired = stack.measure(&goal).unwrap();
    let b = StackBarrier::new(&stack, None, 0.3, 2.0).unwrap();
    assert_eq!(b.constraint_count(), 12);
    let scenario = |start: &[f64], barrier: bool| {
        let mut c = StackController::new(
            &stack,
            DMatrix::identity(8, 8),
            desired.clone(),
            Inversion::Auto,
            1e8,
            1e-3,
        )
        .unwrap()
        .with_interaction(&stack, Interaction::Desired, Some(&goal))
        .unwrap();
        if barrier {
            c = c.with_barrier(&stack, b.clone()).unwrap();
        }
        StackScenario::new(stack.clone(), c, start, 0.01, 15.0, 0.02, 0.3).unwrap()
    };
    for start in [
        [0.5, 0.0, 0.0, 2.0, 0.0, 0.0],
        [0.2, 0.3, 0.2, 1.5, 0.0, 0.0],
    ] {
        let prop = simulate_stack(&scenario(&start, false), 1);
        assert_eq!(
            prop.outcome.status,
            Status::TargetLost,
            "{:?}",
            prop.outcome
        );
        assert!(prop.outcome.samples > 1); // it started in view
        let safe = simulate_stack(&scenario(&start, true), 1);
        assert_eq!(safe.outcome.status, Status::Converged, "{:?}", safe.outcome);
        let h = min_h(&stack, &b, &safe);
        assert!(h > 0.0, "{h:e}");
    }
}

#[test]
fn starts_outside_the_barrier_are_refused_or_get_their_status() {
    let (stack, desired, k) = paper(Some(1.2), [1.0, 0.0, 0.0, 1.0], [0.0, 2.0]);
    // A tighter barrier view (0.8 rad) than the camera's: a start seen at 0.5 rad is outside.
    let b = StackBarrier::new(&stack, Some(0.8), 0.5, 1.0).unwrap();
    let c = StackController::new(&stack, k, desired, Inversion::Auto, 1e8, 1e-3)
        .unwrap()
        .with_barrier(&stack, b)
        .unwrap();
    let start = [0.0, 0.0, 0.46 - 0.5]; // bearing atan(0.5) + 0.04 off the target's 0.46
    let e = StackScenario::new(stack.clone(), c.clone(), &start, 0.01, 5.0, 0.02, 0.5)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("outside the barrier's safe set") && e.contains("view bound"),
        "{e}"
    );
    let inside = [0.0, 0.0, 0.46];
    let sc = StackScenario::new(stack.clone(), c.clone(), &inside, 0.01, 10.0, 0.02, 0.5).unwrap();
    let near = [5.5, 2.8, 0.38]; // 0.54 m from the target: within barrier.min_range 0.6 below
    let poses = [inside.to_vec(), start.to_vec(), near.to_vec()].concat();
    let opts = crate::batch::BatchOptions::default();
    let out = simulate_stack_batch(&sc, &poses, StackGains::Scenario, &opts).unwrap();
    assert_eq!(out[0].status, Status::Converged);
    assert_eq!((out[1].status, out[1].samples), (Status::TargetLost, 0));
    let b2 = StackBarrier::new(&stack, None, 0.6, 1.0).unwrap();
    let c2 = c.clone().with_barrier(&stack, b2).unwrap();
    let sc2 = StackScenario::new(stack.clone(), c2, &inside, 0.01, 10.0, 0.02, 0.5).unwrap();
    let out = simulate_stack_batch(&sc2, &poses, StackGains::Scenario, &opts).unwrap();
    assert_eq!((out[2].status, out[2].samples), (Status::Collision, 0));
    assert!(out[2].final_features[0].is_nan());
    // A goal outside the view bound is refused.
    let e = StackController::new(
        &stack,
        DMatrix::identity(2, 2),
        DVector::from_vec(vec![0.5, 2.0]),
        Inversion::Auto,
        1e8,
        0.0,
    )
    .unwrap()
    .with_barrier(
        &stack,
        StackBarrier::new(&stack, Some(0.8), 0.0, 1.0).unwrap(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("outside the barrier's bound"), "{e}");
    // So is a goal range (of a sonar at the body origin) within barrier.min_range.
    let e = c
        .with_barrier(&stack, StackBarrier::new(&stack, None, 2.5, 1.0).unwrap())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("not beyond the barrier's min_range = 2.5"),
        "{e}"
    );
}

#[test]
fn bad_barriers_name_the_value() {
    let stack = paper_stack();
    let e = |fov, dmin, rate| {
        StackBarrier::new(&stack, fov, dmin, rate)
            .unwrap_err()
            .to_string()
    };
    assert!(e(Some(3.2), 0.0, 1.0).contains("barrier.fov = 3.2"));
    assert!(e(Some(0.0), 0.0, 1.0).contains("barrier.fov"));
    assert!(e(None, -0.1, 1.0).contains("barrier.min_range = -0.1"));
    assert!(e(None, 0.0, 0.0).contains("barrier.rate = 0.0"));
    assert!(e(None, 0.0, f64::INFINITY).contains("barrier.rate = inf"));
}

#[test]
fn the_guarantee_holds_for_a_wide_j_and_every_inversion() {
    // [Bearing, Range] on an omnidirectional robot: J is 2 × 3 (least-norm u), and the
    // features follow the 2×2 loop's ṡ = ṡ*, so the non-normal K loses the view again.
    let mut bearing = Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0);
    bearing.fov = Some(1.2);
    let stack = Stack::new(
        Robot::omnidirectional(),
        vec![[6.0, 3.0, 0.0]],
        vec![bearing, Sensor::new(SensorModel::Range, 0)],
    )
    .unwrap();
    let k = DMatrix::from_row_slice(2, 2, &[2.0, 2.5, 0.0, 1.0]);
    let desired = DVector::from_vec(vec![0.0, 2.0]);
    let b = StackBarrier::new(&stack, None, 0.5, 1.0).unwrap();
    for inversion in [
        Inversion::Auto,
        Inversion::PseudoInverse,
        Inversion::DampedLeastSquares,
    ] {
        let scenario = |barrier: bool| {
            let mut c =
                StackController::new(&stack, k.clone(), desired.clone(), inversion, 1e8, 1e-3)
                    .unwrap();
            if barrier {
                c = c.with_barrier(&stack, b.clone()).unwrap();
            }
            StackScenario::new(stack.clone(), c, &[0.0; 3], 0.01, 20.0, 0.02, 0.5).unwrap()
        };
        let prop = simulate_stack(&scenario(false), 1);
        assert_eq!(prop.outcome.status, Status::TargetLost, "{inversion:?}");
        let safe = simulate_stack(&scenario(true), 1);
        assert_eq!(safe.outcome.status, Status::Converged, "{inversion:?}");
        assert!(min_h(&stack, &b, &safe) > 0.0, "{inversion:?}");
    }
}

#[test]
fn the_real_loop_applies_the_barrier_at_its_estimates() {
    use crate::stack::measure::{CameraModel, Measurement, SensorRealism};
    use crate::stack::real::{StackRealism, simulate_stack_real};
    // The view case above, through the real loop: exact sensors read every step, then a
    // camera of 0.5 px noise with rounding, sampled every 2 steps. The proportional law
    // loses the landmark in both; the barrier, applied to the controller's estimates, keeps
    // it and converges, and without noise its view margin stays positive at every sample.
    let (stack, desired, k) = paper(Some(1.2), [2.0, 2.5, 0.0, 1.0], [0.0, 2.0]);
    let b = StackBarrier::new(&stack, None, 0.5, 1.0).unwrap();
    let prop = loop_of(&stack, &k, &desired, None, &[0.0; 3], 0.5, 20.0);
    let safe = loop_of(&stack, &k, &desired, Some(&b), &[0.0; 3], 0.5, 20.0);
    let exact = StackRealism::default();
    let noisy = StackRealism {
        sensors: vec![
            SensorRealism {
                measurement: Measurement::Camera(CameraModel {
                    pixel_noise: 0.5,
                    quantize: true,
                    ..CameraModel::default()
                }),
                ..Default::default()
            },
            SensorRealism::default(),
        ],
        timing: Some(crate::realism::Timing::from_period(0.02, 0.01, 0).unwrap()),
        ..Default::default()
    };
    for (name, real) in [("exact", &exact), ("noisy", &noisy)] {
        let p = simulate_stack_real(&prop, real, 3, 0, 1)
            .unwrap()
            .trajectory;
        assert_eq!(p.outcome.status, Status::TargetLost, "{name}");
        let s = simulate_stack_real(&safe, real, 3, 0, 1)
            .unwrap()
            .trajectory;
        assert_eq!(
            s.outcome.status,
            Status::Converged,
            "{name}: {:?}",
            s.outcome
        );
        let bound = (0.6f64).tan();
        assert!(s.features.chunks(2).all(|f| f[0].abs() < bound), "{name}");
        if name == "exact" {
            assert!(min_h(&stack, &b, &s) > 0.0);
        }
    }
    // A true start outside the safe set is that row's status with no sample, as in the
    // ideal loop (from the origin γ = 0.5: beyond a 0.5 rad barrier, inside the 1.2 rad view;
    // the scenario is built facing the landmark, where the start is inside).
    let narrow = StackBarrier::new(&stack, Some(0.5), 0.5, 1.0).unwrap();
    let facing = [0.0, 0.0, 0.5f64.atan()];
    let mut outside = loop_of(&stack, &k, &desired, Some(&narrow), &facing, 0.5, 20.0);
    outside.initial_pose = vec![0.0; 3];
    for real in [&exact, &noisy] {
        let o = simulate_stack_real(&outside, real, 3, 0, 1)
            .unwrap()
            .trajectory
            .outcome;
        assert_eq!((o.status, o.samples), (Status::TargetLost, 0));
    }
    // The real loop refuses the barrier together with the vision-only baseline.
    let ibvs = StackRealism {
        baseline: Some(crate::baseline::Baseline {
            target_size: 0.2,
            assumed_size: 0.2,
            size_noise: 0.0,
            interaction: Default::default(),
        }),
        ..Default::default()
    };
    let e = simulate_stack_real(&safe, &ibvs, 3, 0, 1)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("law = \"barrier\"") || e.contains("law = barrier"),
        "{e}"
    );
}
