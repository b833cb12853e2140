use super::*;

#[test]
fn adaptive_gain_has_its_three_defining_values() {
    let g = AdaptiveGain::new(4.0, 0.4, 30.0).unwrap();
    assert_eq!(g.value(0.0), 4.0);
    assert!((g.value(1e3) - 0.4).abs() < 1e-15);
    assert_eq!(g.value(f64::INFINITY), 0.4);
    // λ'(0) = −λ̇₀ by a one-sided difference (λ is defined for x ≥ 0): error λ''(0) h / 2
    // with λ''(0) = λ̇₀² / (λ₀ − λ∞) = 250.
    let h = 1e-7;
    let fd = (g.value(h) - g.value(0.0)) / h;
    assert!((fd + 30.0).abs() < 1e-4, "{fd}");
    // Second-order: (−3λ(0) + 4λ(h) − λ(2h)) / 2h.
    let h = 1e-5;
    let fd2 = (-3.0 * g.value(0.0) + 4.0 * g.value(h) - g.value(2.0 * h)) / (2.0 * h);
    assert!((fd2 + 30.0).abs() < 1e-4, "{fd2}");
    // Monotone decreasing between λ₀ and λ∞.
    let mut last = f64::INFINITY;
    for i in 0..100 {
        let v = g.value(i as f64 * 0.01);
        assert!(v < last && v > 0.4 && v <= 4.0);
        last = v;
    }
    let c = AdaptiveGain::new(2.0, 2.0, 1.0).unwrap();
    assert_eq!((c.value(0.0), c.value(5.0)), (2.0, 2.0));
}

#[test]
fn bad_adaptive_gains_name_the_value() {
    let e = |a, b, c| AdaptiveGain::new(a, b, c).unwrap_err().to_string();
    assert!(
        e(0.3, 0.4, 1.0).contains("gain.lambda_0 = 0.3"),
        "{}",
        e(0.3, 0.4, 1.0)
    );
    assert!(e(1.0, 0.0, 1.0).contains("gain.lambda_inf = 0.0"));
    assert!(e(1.0, -1.0, 1.0).contains("gain.lambda_inf"));
    assert!(e(f64::INFINITY, 1.0, 1.0).contains("gain.lambda_0 = inf"));
    assert!(e(1.0, 0.5, 0.0).contains("gain.slope_0 = 0.0"));
    assert!(e(1.0, 0.5, f64::NAN).contains("gain.slope_0 = NaN"));
    assert!(e(1.0 + 1e-15, 1.0, 1e300).contains("gain.slope_0"));
}

#[test]
fn interaction_names_round_trip() {
    for i in [
        Interaction::Current,
        Interaction::Desired,
        Interaction::Mean,
    ] {
        assert_eq!(Interaction::from_name(i.name()).unwrap(), i);
    }
    let e = Interaction::from_name("goal").unwrap_err().to_string();
    assert!(e.contains("interaction = goal"), "{e}");
}

// -- the laws in the closed loop --

use crate::simulation::Status;
use crate::stack::fixtures::*;
use crate::stack::simulate::{StackTrajectory, simulate_stack};
use crate::stack::{
    Inversion, Robot, Sensor, SensorModel, Stack, StackController, StackGains, StackScenario,
    simulate_stack_batch,
};
use nalgebra::{DMatrix, DVector};

fn image_points(landmarks: Vec<[f64; 3]>) -> Stack {
    let img = |l| Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, l);
    let sensors = (0..landmarks.len()).map(img).collect();
    Stack::new(Robot::free_flyer(), landmarks, sensors).unwrap()
}

/// Three image points on a free flyer: a square 6 × 6 `J`.
fn three_points() -> Stack {
    image_points(vec![[5.0, 0.5, 0.3], [5.5, -0.6, 0.2], [4.8, 0.1, -0.7]])
}

/// The classic four-point free flyer of docs/stacks.md: `J` is 8 × 6.
fn four_points() -> Stack {
    image_points(vec![
        [2.0, 0.5, 0.3],
        [3.0, -0.5, 0.3],
        [2.5, 0.0, -0.4],
        [2.2, -0.3, 0.5],
    ])
}

const GOAL3: [f64; 6] = [1.0, 0.2, -0.1, 0.05, -0.1, 0.1];

fn controller(stack: &Stack, k: DMatrix<f64>, goal: &[f64], at: Interaction) -> StackController {
    let desired = stack.measure(goal).unwrap();
    StackController::new(stack, k, desired, Inversion::Auto, 1e8, 1e-3)
        .unwrap()
        .with_interaction(stack, at, Some(goal))
        .unwrap()
}

fn run(stack: &Stack, c: StackController, start: &[f64], duration: f64) -> StackTrajectory {
    let sc = StackScenario::new(stack.clone(), c, start, 0.01, duration, 1e-4, 0.0).unwrap();
    simulate_stack(&sc, 1)
}

fn row(v: &[f64], width: usize, i: usize) -> DVector<f64> {
    DVector::from_column_slice(&v[width * i..width * (i + 1)])
}

/// Max over samples of ‖s̃(t) − exp(−K t) s̃(0)‖ / ‖s̃(0)‖.
fn deviation_from_exponential(
    tr: &StackTrajectory,
    k: &DMatrix<f64>,
    s_star: &DVector<f64>,
) -> f64 {
    let n = s_star.len();
    let e0 = row(&tr.features, n, 0) - s_star;
    (0..tr.samples())
        .map(|i| {
            ((row(&tr.features, n, i) - s_star) - (-k * tr.time[i]).exp() * &e0).norm() / e0.norm()
        })
        .fold(0.0, f64::max)
}

const ALL: [Interaction; 3] = [
    Interaction::Current,
    Interaction::Desired,
    Interaction::Mean,
];

#[test]
fn every_interaction_is_the_current_one_where_j_is_the_goals() {
    // J(g) = J* at the goal pose: Ĵ = J* = ½ (J + J*) = J bit for bit, whatever s is.
    let stack = four_points();
    let goal = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0];
    let j = stack.interaction_matrix(&goal).unwrap();
    let s = stack.measure(&goal).unwrap() + DVector::from_fn(8, |i, _| 0.01 * (i as f64 - 3.5));
    let (u_current, c_current) =
        controller(&stack, skewed_gain(8, 1), &goal, Interaction::Current).step(&j, &s);
    for at in [Interaction::Desired, Interaction::Mean] {
        let c = controller(&stack, skewed_gain(8, 1), &goal, at);
        assert_eq!(c.desired_interaction_matrix(), Some(&j));
        let (u, cond) = c.step(&j, &s);
        assert_eq!(
            (u.as_slice(), cond),
            (u_current.as_slice(), c_current),
            "{at:?}"
        );
    }
    // Elsewhere they differ, and the desired law uses J* whatever J is given.
    let start = [-0.5, 0.4, 0.3, 0.1, -0.2, 0.3];
    let (j1, s1) = (
        stack.interaction_matrix(&start).unwrap(),
        stack.measure(&start).unwrap(),
    );
    let u: Vec<_> = ALL
        .iter()
        .map(|&at| {
            controller(&stack, skewed_gain(8, 1), &goal, at)
                .step(&j1, &s1)
                .0
        })
        .collect();
    assert!((&u[0] - &u[1]).amax() > 1e-3 && (&u[1] - &u[2]).amax() > 1e-3);
    let desired = controller(&stack, skewed_gain(8, 1), &goal, Interaction::Desired);
    assert_eq!(desired.step(&(j1.clone() * 3.0), &s1).0, u[1]);
    // Mean: Ĵ = ½ (J + J*) by the definition, checked through the current law's solve.
    let mean_j = (&j1 + &j) * 0.5;
    let by_hand = controller(&stack, skewed_gain(8, 1), &goal, Interaction::Current)
        .step(&mean_j, &s1)
        .0;
    assert!((&by_hand - &u[2]).amax() < 1e-14 * (1.0 + by_hand.amax()));
}

#[test]
fn every_interaction_linearises_to_minus_k_at_the_goal() {
    // ṡ = J(g) Ĵ⁻¹ K (s* − s) = −K s̃ + (J − Ĵ) Ĵ⁻¹ (−K s̃): the residual is O(‖s̃‖²), zero
    // for Current (square J), and for Mean half of Desired's to leading order (J − ½(J + J*)
    // = ½ (J − J*)).
    let stack = three_points();
    let k = skewed_gain(6, 3);
    let direction = [0.3, -0.2, 0.25, 0.1, 0.15, -0.2];
    let residual = |at: Interaction, eps: f64| {
        let c = controller(&stack, k.clone(), &GOAL3, at);
        let g: Vec<f64> = GOAL3
            .iter()
            .zip(direction)
            .map(|(g, d)| g + eps * d)
            .collect();
        let (j, s) = (
            stack.interaction_matrix(&g).unwrap(),
            stack.measure(&g).unwrap(),
        );
        let s_dot = &j * c.step(&j, &s).0;
        let e = &s - c.desired();
        ((s_dot + &k * &e).norm(), e.norm())
    };
    for eps in [1e-2, 5e-3] {
        let (r_current, e) = residual(Interaction::Current, eps);
        assert!(r_current < 1e-13 * (1.0 + e), "{r_current:e}");
        let (r_desired, _) = residual(Interaction::Desired, eps);
        let (r_half, _) = residual(Interaction::Desired, eps / 2.0);
        // Second order: halving the offset quarters the residual.
        assert!(
            (r_desired / r_half - 4.0).abs() < 0.1,
            "{}",
            r_desired / r_half
        );
        assert!(r_desired < 0.1 * e, "{r_desired:e} vs {e:e}");
        let (r_mean, _) = residual(Interaction::Mean, eps);
        assert!(
            (r_mean / r_desired - 0.5).abs() < 0.05,
            "{}",
            r_mean / r_desired
        );
    }
}

#[test]
fn desired_j_converges_but_not_exactly_exponentially() {
    let stack = three_points();
    let k = skewed_gain(6, 2);
    let s_star = stack.measure(&GOAL3).unwrap();
    let start = [0.7, 0.4, 0.1, -0.1, 0.05, 0.2];
    let dev = |at| {
        let tr = run(
            &stack,
            controller(&stack, k.clone(), &GOAL3, at),
            &start,
            12.0,
        );
        assert_eq!(
            tr.outcome.status,
            Status::Converged,
            "{at:?}: {:?}",
            tr.outcome
        );
        deviation_from_exponential(&tr, &k, &s_star)
    };
    let (current, desired, mean) = (
        dev(Interaction::Current),
        dev(Interaction::Desired),
        dev(Interaction::Mean),
    );
    assert!(current < 1e-8, "{current:e}");
    assert!(desired > 1e-3 && mean > 1e-4, "{desired:e} {mean:e}");
}

#[test]
fn the_classic_four_point_flyer_takes_three_paths() {
    let stack = four_points();
    let goal = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0];
    let start = [-0.5, 0.4, 0.3, 0.1, -0.2, 0.3];
    let k = DMatrix::identity(8, 8);
    let trs: Vec<_> = ALL
        .iter()
        .map(|&at| {
            run(
                &stack,
                controller(&stack, k.clone(), &goal, at),
                &start,
                12.0,
            )
        })
        .collect();
    for (tr, at) in trs.iter().zip(ALL) {
        assert_eq!(
            tr.outcome.status,
            Status::Converged,
            "{at:?}: {:?}",
            tr.outcome
        );
        let off = tr
            .outcome
            .final_pose
            .iter()
            .zip(goal)
            .map(|(a, b)| (a - b).abs());
        assert!(off.fold(0.0, f64::max) < 1e-3, "{at:?}");
    }
    // The same ends by different paths: the mid-run poses differ by centimetres.
    let mid = |tr: &StackTrajectory| row(&tr.poses, 6, 100);
    for (a, b) in [(0, 1), (1, 2), (0, 2)] {
        let d = (mid(&trs[a]) - mid(&trs[b])).amax();
        assert!(d > 1e-2, "{:?} vs {:?}: {d:e}", ALL[a], ALL[b]);
    }
}

#[test]
fn goal_interactions_need_a_consistent_desired_pose() {
    let stack = three_points();
    let desired = stack.measure(&GOAL3).unwrap();
    let base = StackController::new(
        &stack,
        DMatrix::identity(6, 6),
        desired,
        Inversion::Auto,
        1e8,
        0.0,
    )
    .unwrap();
    let e = base
        .clone()
        .with_interaction(&stack, Interaction::Desired, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("desired_pose") && e.contains("\"desired\""),
        "{e}"
    );
    let e = base
        .clone()
        .with_interaction(
            &stack,
            Interaction::Mean,
            Some(&[1.1, 0.2, -0.1, 0.05, -0.1, 0.1]),
        )
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("invalid desired_pose") && e.contains("not the desired"),
        "{e}"
    );
    // Current needs no pose; a goal a camera cannot see is refused.
    assert!(
        base.clone()
            .with_interaction(&stack, Interaction::Current, None)
            .is_ok()
    );
    let behind = [9.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert!(
        base.with_interaction(&stack, Interaction::Desired, Some(&behind))
            .is_err()
    );
}

/// `‖e(t)‖` of the scalar ODE `ẋ = −λ(x) x` by RK4 at `dt / n`, sampled every `dt`.
fn scalar_norm(g: &AdaptiveGain, x0: f64, dt: f64, samples: usize, n: usize) -> Vec<f64> {
    let f = |x: f64| -g.value(x) * x;
    let h = dt / n as f64;
    let mut x = x0;
    let mut out = vec![x0];
    for _ in 1..samples {
        for _ in 0..n {
            let k1 = f(x);
            let k2 = f(x + 0.5 * h * k1);
            let k3 = f(x + 0.5 * h * k2);
            let k4 = f(x + h * k3);
            x += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        }
        out.push(x);
    }
    out
}

#[test]
fn adaptive_gain_makes_the_error_norm_obey_its_scalar_ode() {
    // Current J, square: ė = J u = −λ(‖e‖) e, so e keeps its direction and ‖e‖ obeys
    // d‖e‖/dt = −λ(‖e‖) ‖e‖, integrated here independently.
    let stack = three_points();
    let g = AdaptiveGain::new(4.0, 0.4, 30.0).unwrap();
    let c = controller(
        &stack,
        DMatrix::identity(6, 6),
        &GOAL3,
        Interaction::Current,
    )
    .with_adaptive_gain(g);
    assert_eq!(c.gain(), &(DMatrix::identity(6, 6) * 4.0));
    let tr = run(&stack, c, &[0.7, 0.4, 0.1, -0.1, 0.05, 0.2], 6.0);
    assert_eq!(tr.outcome.status, Status::Converged, "{:?}", tr.outcome);
    let s_star = stack.measure(&GOAL3).unwrap();
    let e: Vec<f64> = (0..tr.samples())
        .map(|i| (row(&tr.features, 6, i) - &s_star).norm())
        .collect();
    let ode = scalar_norm(&g, e[0], 0.01, e.len(), 20);
    let worst = e
        .iter()
        .zip(&ode)
        .map(|(a, b)| (a - b).abs() / e[0])
        .fold(0.0, f64::max);
    assert!(worst < 1e-8, "{worst:e}");
    // The gain did adapt: the decay is neither exp(−λ∞ t) nor exp(−λ₀ t).
    let t = 100;
    assert!(
        e[t] < e[0] * (-0.4f64).exp() && e[t] > e[0] * (-4.0f64).exp(),
        "{}",
        e[t] / e[0]
    );
    // And the direction of e is kept.
    let d0 = (row(&tr.features, 6, 0) - &s_star) / e[0];
    let dt = (row(&tr.features, 6, t) - &s_star) / e[t];
    assert!((d0 - dt).amax() < 1e-8);
}

#[test]
fn adaptive_gains_are_fixed_per_sweep() {
    let stack = three_points();
    let c = controller(
        &stack,
        DMatrix::identity(6, 6),
        &GOAL3,
        Interaction::Desired,
    )
    .with_adaptive_gain(AdaptiveGain::new(2.0, 0.5, 4.0).unwrap());
    let start = [0.7, 0.4, 0.1, -0.1, 0.05, 0.2];
    let sc = StackScenario::new(stack, c, &start, 0.01, 4.0, 1e-6, 0.0).unwrap();
    let opts = crate::batch::BatchOptions::default();
    let poses = [start, [0.9, 0.1, 0.0, 0.0, 0.0, 0.1]].concat();
    let rows = simulate_stack_batch(&sc, &poses, StackGains::Scenario, &opts).unwrap();
    for (i, o) in rows.iter().enumerate() {
        let one = StackScenario {
            initial_pose: poses[6 * i..6 * i + 6].to_vec(),
            ..sc.clone()
        };
        assert_eq!(
            format!("{o:?}"),
            format!("{:?}", simulate_stack(&one, 1).outcome),
            "row {i}"
        );
    }
    let e = simulate_stack_batch(&sc, &poses, StackGains::Scalar(&[1.0, 2.0]), &opts)
        .unwrap_err()
        .to_string();
    assert!(e.contains("invalid gains") && e.contains("adaptive"), "{e}");
}

#[test]
fn the_adaptive_law_asks_for_lambda_of_the_error_norm() {
    // ṡ* = λ(‖s* − s‖) (s* − s), and a square J achieves it: J u = ṡ*.
    let stack = three_points();
    let g = AdaptiveGain::new(3.0, 0.5, 6.0).unwrap();
    let c = controller(
        &stack,
        DMatrix::identity(6, 6),
        &GOAL3,
        Interaction::Current,
    )
    .with_adaptive_gain(g);
    let pose = [0.7, 0.4, 0.1, -0.1, 0.05, 0.2];
    let (j, s) = (
        stack.interaction_matrix(&pose).unwrap(),
        stack.measure(&pose).unwrap(),
    );
    let e = c.desired() - &s;
    let expected = &e * g.value(e.norm());
    assert_eq!(c.desired_rate(&s), expected);
    let achieved = &j * c.step(&j, &s).0;
    assert!((achieved - &expected).amax() < 1e-12 * (1.0 + expected.amax()));
}
