use super::*;
use crate::controller::{Controller, Gain};
use crate::safe::SafeSet;
use crate::simulation::{Scenario, Status, simulate};
use crate::stack::barrier::{BarrierMethod, StackBarrier};
use crate::stack::fixtures::{paper_stack, square_of_points};
use crate::stack::simulate::{StackScenario, simulate_stack};
use crate::stack::{Inversion, Robot, Sensor, SensorModel, StackController};
use nalgebra::{Matrix2, Point2, Vector2, Vector3};

/// The 2×2 barrier scenario: target (6, 3), `K`, `s*`, a view of `fov` and `δ_min`.
fn barrier_2x2(k: [f64; 4], desired: [f64; 2], fov: Option<f64>, dmin: f64) -> Scenario {
    let c = Controller::new(
        1.0,
        Gain::new(Matrix2::new(k[0], k[1], k[2], k[3])).unwrap(),
        Vector2::new(desired[0], desired[1]),
    )
    .unwrap()
    .with_barrier(SafeSet::from_fov(fov, 1.0, dmin).unwrap())
    .unwrap();
    Scenario::new(
        Point2::new(6.0, 3.0),
        Vector3::zeros(),
        c,
        0.01,
        20.0,
        1e-3,
        dmin,
    )
    .unwrap()
}

/// The same loop as the stack `[Bearing, Range]` under the map barrier (exact inversion).
fn barrier_stack(k: [f64; 4], desired: [f64; 2], fov: Option<f64>, dmin: f64) -> StackScenario {
    let stack = paper_stack();
    let b = StackBarrier::new(&stack, fov, dmin, 1.0)
        .unwrap()
        .with_method(BarrierMethod::Map);
    let c = StackController::new(
        &stack,
        DMatrix::from_row_slice(2, 2, &k),
        DVector::from_column_slice(&desired),
        Inversion::Exact,
        f64::INFINITY,
        0.0,
    )
    .unwrap()
    .with_barrier(&stack, b)
    .unwrap();
    StackScenario::new(stack, c, &[0.0; 3], 0.01, 20.0, 1e-3, dmin).unwrap()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

#[test]
fn the_paper_stack_map_is_the_2x2_barrier_law() {
    // A non-normal K that swings the bearing out of a 70° view under the proportional law,
    // one that dips the range, a symmetric one, a free bearing: the same loop, sample by
    // sample, to round-off.
    let cases = [
        (
            [2.0, 2.5, 0.0, 1.0],
            [0.0, 2.0],
            Some(70f64.to_radians()),
            0.4,
        ),
        ([1.0, 0.0, -1.9, 1.0], [0.1, 1.0], Some(1.2), 0.4),
        ([1.5, 0.3, 0.3, 0.8], [-0.2, 2.5], Some(1.0), 0.0),
        ([1.0, 0.5, -0.5, 1.0], [0.3, 1.5], None, 0.5),
    ];
    for (k, desired, fov, dmin) in cases {
        let a = simulate(&barrier_2x2(k, desired, fov, dmin));
        let b = simulate_stack(&barrier_stack(k, desired, fov, dmin), 1);
        let name = format!("K = {k:?}, s* = {desired:?}, fov = {fov:?}, δ_min = {dmin}");
        assert_eq!(a.outcome.status, b.outcome.status, "{name}");
        assert_eq!(a.outcome.status, Status::Converged, "{name}");
        assert_eq!(a.samples(), b.samples(), "{name}");
        for i in 0..a.samples() {
            for c in 0..2 {
                let (sa, sb) = (a.s[2 * i + c], b.features[2 * i + c]);
                assert!(close(sb, sa, 1e-9), "{name}: sample {i} s{c}: {sb} vs {sa}");
                let (ua, ub) = (a.u[2 * i + c], b.controls[2 * i + c]);
                assert!(close(ub, ua, 1e-9), "{name}: sample {i} u{c}: {ub} vs {ua}");
            }
            for c in 0..3 {
                let (pa, pb) = (a.pose[3 * i + c], b.poses[3 * i + c]);
                assert!(close(pb, pa, 1e-9), "{name}: sample {i} pose{c}");
            }
        }
        let (ta, tb) = (a.outcome.convergence_time, b.outcome.convergence_time);
        assert!((ta - tb).abs() <= 0.010001, "{name}: {ta} vs {tb}");
    }
}

#[test]
fn the_map_law_makes_psi_decay_as_minus_k() {
    // d/dt (ψ(s) − ψ(s*)) = −K (ψ(s) − ψ(s*)) exactly in the ideal loop with a square J: on
    // a free flyer with three image points (J 6 × 6), every point bounded by a 0.9 rad view,
    // ψ(s(t)) − ψ(s*) follows exp(−K t) (ψ(s₀) − ψ(s*)) to the integration error.
    let stack = Stack::new(
        Robot::free_flyer(),
        vec![[5.0, 0.5, 0.3], [5.5, -0.6, 0.2], [4.8, 0.1, -0.7]],
        (0..3)
            .map(|l| Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, l).with_fov(0.9))
            .collect(),
    )
    .unwrap();
    let goal = [1.0, 0.2, -0.1, 0.05, -0.1, 0.1];
    let desired = stack.measure(&goal).unwrap();
    let k = 0.7;
    let b = StackBarrier::new(&stack, None, 0.0, 1.0)
        .unwrap()
        .with_method(BarrierMethod::Map);
    let c = StackController::new(
        &stack,
        DMatrix::from_diagonal_element(6, 6, k),
        desired.clone(),
        Inversion::Exact,
        f64::INFINITY,
        0.0,
    )
    .unwrap()
    .with_barrier(&stack, b.clone())
    .unwrap();
    let map = FeatureMap::new(&stack, b.bounds(), 0.0, &desired).unwrap();
    let psi = |s: &[f64]| -> Vec<f64> { (0..6).map(|i| map.axes[i].parts(s[i]).0).collect() };
    let sc = StackScenario::new(
        stack,
        c,
        &[0.7, 0.4, 0.1, -0.1, 0.05, 0.2],
        0.01,
        6.0,
        1e-9,
        0.0,
    )
    .unwrap();
    let tr = simulate_stack(&sc, 1);
    let w0 = psi(&tr.features[..6]);
    assert!(w0.iter().any(|w| w.abs() > 0.05), "{w0:?}");
    for i in (0..tr.samples()).step_by(50) {
        let w = psi(&tr.features[6 * i..6 * i + 6]);
        let decay = (-k * tr.time[i]).exp();
        for c in 0..6 {
            assert!(
                (w[c] - w0[c] * decay).abs() < 1e-8,
                "t = {}: w{c} = {} vs {}",
                tr.time[i],
                w[c],
                w0[c] * decay
            );
        }
    }
}

#[test]
fn the_map_needs_a_square_j_and_a_goal_inside_the_box() {
    let four = square_of_points(None);
    let desired = four.measure(&[0.5, 0.0, 0.0, 0.0, 0.0, 0.0]).unwrap();
    let e = FeatureMap::new(&four, &[], 0.0, &desired)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("barrier.method = map") && e.contains("k = 8"),
        "{e}"
    );
    let paper = paper_stack();
    let e = FeatureMap::new(&paper, &[(0, 0.5)], 0.0, &DVector::from_vec(vec![0.6, 2.0]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("outside the barrier's bound"), "{e}");
    let e = FeatureMap::new(&paper, &[], 2.0, &DVector::from_vec(vec![0.0, 2.0]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("not beyond the barrier's min_range"), "{e}");
    let e = BarrierMethod::from_name("qp").unwrap_err().to_string();
    assert!(
        e.starts_with("invalid barrier.method = ") && e.contains("qp"),
        "{e}"
    );
}

#[test]
fn dpsi_inverse_is_the_derivative_of_psi() {
    // (Dψ⁻¹)ᵢᵢ against finite differences of ψ, for a bounded, a range and a free axis.
    let paper = paper_stack();
    let desired = DVector::from_vec(vec![0.2, 2.0]);
    let map = FeatureMap::new(&paper, &[(0, 0.8)], 0.5, &desired).unwrap();
    for (axis, xs) in [
        (0, [-0.7, -0.2, 0.0, 0.5, 0.75]),
        (1, [0.6, 1.0, 2.0, 4.0, 9.0]),
    ] {
        for x in xs {
            let h = 1e-6;
            let fd = (map.axes[axis].parts(x + h).0 - map.axes[axis].parts(x - h).0) / (2.0 * h);
            let d = map.axes[axis].parts(x).1;
            assert!(
                (fd * d - 1.0).abs() < 1e-6,
                "axis {axis} at {x}: {fd} · {d}"
            );
        }
    }
    // Dψ(s*) = I and ψ(s*) − ψ(s*) = 0.
    for axis in 0..2 {
        let (w, d) = map.axes[axis].parts(desired[axis]);
        assert!(w.abs() < 1e-15 && (d - 1.0).abs() < 1e-15, "{w} {d}");
    }
    let free = FeatureMap::new(&paper, &[], 0.0, &desired).unwrap();
    assert_eq!(free.axes[0].parts(0.7), (0.7 - 0.2, 1.0));
}

#[test]
fn the_map_refuses_a_goal_interaction_and_damping() {
    // Its guarantee is ṡ = J u = ṡ*: J* or ½(J + J*) and damped least squares break it.
    let stack = paper_stack();
    let map = || {
        StackBarrier::new(&stack, Some(1.0), 0.0, 1.0)
            .unwrap()
            .with_method(BarrierMethod::Map)
    };
    let law = |inversion| {
        StackController::new(
            &stack,
            DMatrix::identity(2, 2),
            DVector::from_vec(vec![0.0, 2.0]),
            inversion,
            1e6,
            0.01,
        )
        .unwrap()
    };
    let goal = [4.0, 3.0, 0.0];
    let desired = law(Inversion::Exact)
        .with_interaction(&stack, crate::stack::Interaction::Desired, Some(&goal))
        .unwrap();
    let e = desired
        .clone()
        .with_barrier(&stack, map())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("invalid interaction = ") && e.contains("desired"),
        "{e}"
    );
    // In the other order too.
    let e = law(Inversion::Exact)
        .with_barrier(&stack, map())
        .unwrap()
        .with_interaction(&stack, crate::stack::Interaction::Mean, Some(&goal))
        .unwrap_err()
        .to_string();
    assert!(e.contains("mean"), "{e}");
    let e = law(Inversion::DampedLeastSquares)
        .with_barrier(&stack, map())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("invalid inversion = ") && e.contains("dls"),
        "{e}"
    );
    // The barrier functions take both.
    assert!(
        desired
            .with_barrier(
                &stack,
                StackBarrier::new(&stack, Some(1.0), 0.0, 1.0).unwrap()
            )
            .is_ok()
    );
}
