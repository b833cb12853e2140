use super::*;
use crate::stack::fixtures::*;
use crate::stack::{Robot, Sensor, SensorModel, Stack};
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;

/// A stack with `k` range features and `m` inputs, only to build controllers of that shape.
fn shaped(k: usize, m: usize) -> Stack {
    let robot = Robot::custom(crate::stack::Space::Spatial, DMatrix::identity(6, m)).unwrap();
    let sensors = (0..k).map(|_| Sensor::new(SensorModel::Range, 0)).collect();
    Stack::new(robot, vec![[1.0, 2.0, 3.0]], sensors).unwrap()
}

fn controller(
    k: usize,
    m: usize,
    inversion: Inversion,
    max_condition: f64,
    damping: f64,
) -> StackController {
    StackController::new(
        &shaped(k, m),
        skewed_gain(k, 3),
        DVector::from_element(k, 1.0),
        inversion,
        max_condition,
        damping,
    )
    .unwrap()
}

fn random(k: usize, m: usize, seed: u64) -> DMatrix<f64> {
    let mut r = uniform(seed);
    DMatrix::from_fn(k, m, |_, _| 2.0 * r() - 1.0)
}

/// Every policy for a `k × m` `J` (`Exact` only if square).
fn policies(k: usize, m: usize) -> Vec<Inversion> {
    [
        Inversion::Auto,
        Inversion::Exact,
        Inversion::PseudoInverse,
        Inversion::DampedLeastSquares,
    ]
    .into_iter()
    .filter(|&p| p != Inversion::Exact || k == m)
    .collect()
}

/// `cond J` from the eigenvalues of the Gram matrix of the smaller side, not from an SVD.
fn gram_condition(j: &DMatrix<f64>) -> f64 {
    let g = if j.nrows() <= j.ncols() {
        j * j.transpose()
    } else {
        j.transpose() * j
    };
    let ev = g.symmetric_eigenvalues();
    (ev.max() / ev.min()).sqrt()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn exact_equals_pseudo_inverse_on_square_well_conditioned(n in 1usize..7, seed in 0u64..1000) {
        let j = random(n, n, seed) + DMatrix::identity(n, n) * 3.0;
        let s = DVector::from_fn(n, |i, _| i as f64 * 0.3 - 0.5);
        let (ue, ce) = controller(n, n, Inversion::Exact, 1e8, 0.0).step(&j, &s);
        let (up, cp) = controller(n, n, Inversion::PseudoInverse, 1e8, 0.0).step(&j, &s);
        prop_assert!(vrel(&ue, &up) < 1e-12, "{ue} vs {up}");
        prop_assert!((ce - cp).abs() <= 1e-13 * cp, "{ce} vs {cp}");
        // And it solves J u = ṡ* (eq. 16).
        let c = controller(n, n, Inversion::Exact, 1e8, 0.0);
        prop_assert!(vrel(&(&j * &ue), &c.desired_rate(&s)) < 1e-12);
    }

    #[test]
    fn condition_is_sigma_max_over_sigma_min(k in 1usize..7, m in 1usize..7, seed in 0u64..1000) {
        let j = random(k, m, seed);
        let c = condition_number(&j);
        let g = gram_condition(&j);
        prop_assume!(g < 1e6); // the Gram matrix squares the condition number
        prop_assert!((c - g).abs() <= 1e-8 * g, "{c} vs {g}");
        let km = controller(k, m, Inversion::Auto, 1e8, 0.0);
        let from_step = km.step(&j, &DVector::zeros(k)).1;
        prop_assert!((from_step - c).abs() <= 1e-13 * c, "{from_step} vs {c}");
    }
}

#[test]
fn damped_least_squares_tends_to_the_pseudo_inverse() {
    for (k, m) in [(3, 3), (2, 5), (6, 2)] {
        let j = random(k, m, 11);
        let s = DVector::from_fn(k, |i, _| 0.2 * i as f64 - 0.4);
        let (up, _) = controller(k, m, Inversion::PseudoInverse, 1e8, 0.0).step(&j, &s);
        let errs: Vec<f64> = [1e-1, 1e-2, 1e-3, 1e-8]
            .iter()
            .map(|&mu| {
                vrel(
                    &controller(k, m, Inversion::DampedLeastSquares, 1e8, mu)
                        .step(&j, &s)
                        .0,
                    &up,
                )
            })
            .collect();
        // The bias is O(μ²): each decade of damping cuts it a hundredfold.
        assert!(
            errs[1] < errs[0] / 50.0 && errs[2] < errs[1] / 50.0 && errs[3] < 1e-12,
            "{k}×{m}: {errs:?}"
        );
        // Damping bounds the inputs: ‖u_dls‖ ≤ ‖u⁺‖.
        let (ud, _) = controller(k, m, Inversion::DampedLeastSquares, 1e8, 0.1).step(&j, &s);
        assert!(ud.norm() <= up.norm());
    }
}

#[test]
fn auto_switches_to_damping_above_max_condition() {
    let s = DVector::from_vec(vec![0.3, -0.2, 0.5]);
    let well = DMatrix::from_row_slice(3, 3, &[2.0, 0.1, 0.0, 0.0, 1.5, 0.2, 0.1, 0.0, 1.0]);
    let mut ill = well.clone();
    ill.set_row(
        2,
        &(well.row(0) * 1.0
            + well.row(1) * 1e-7
            + nalgebra::RowDVector::from_row_slice(&[0.0, 0.0, 1e-9])),
    );
    let (c_well, c_ill) = (condition_number(&well), condition_number(&ill));
    assert!(c_well < 10.0 && c_ill > 1e6, "{c_well} {c_ill}");
    let run = |inv, j: &DMatrix<f64>| controller(3, 3, inv, 1e4, 1e-2).step(j, &s);
    // Same inputs bit for bit; the condition numbers agree to round-off (Auto judges a square
    // J from its singular values alone, the SVD with vectors may differ in the last bits).
    let same = |(ua, ca): (DVector<f64>, f64), (ub, cb): (DVector<f64>, f64)| {
        ua == ub && (ca - cb).abs() <= 1e-12 * cb
    };
    assert!(same(
        run(Inversion::Auto, &well),
        run(Inversion::Exact, &well)
    ));
    assert!(same(
        run(Inversion::Auto, &ill),
        run(Inversion::DampedLeastSquares, &ill)
    ));
    assert!(
        run(Inversion::Auto, &ill).0.norm() < 1e3 && run(Inversion::Exact, &ill).0.norm() > 1e5
    );
    // Wide: Auto below the limit is the pseudo-inverse.
    let wide = random(2, 4, 5);
    let s2 = DVector::from_vec(vec![0.1, 0.7]);
    assert_eq!(
        controller(2, 4, Inversion::Auto, 1e4, 1e-2).step(&wide, &s2),
        controller(2, 4, Inversion::PseudoInverse, 1e4, 1e-2).step(&wide, &s2)
    );
}

#[test]
fn singular_and_malformed_steps_never_panic() {
    let c = controller(2, 2, Inversion::Exact, 1e8, 0.0);
    let singular = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 4.0]);
    let (u, cond) = c.step(&singular, &DVector::zeros(2));
    assert!(u.iter().all(|x| x.is_nan()) && cond.is_infinite());
    // The pseudo-inverse drops the null direction instead.
    let (u, _) =
        controller(2, 2, Inversion::PseudoInverse, 1e8, 0.0).step(&singular, &DVector::zeros(2));
    assert!(u.iter().all(|x| x.is_finite()));
    for (j, s) in [
        (DMatrix::zeros(3, 2), DVector::zeros(2)),
        (DMatrix::zeros(2, 2), DVector::zeros(3)),
        (DMatrix::from_element(2, 2, f64::NAN), DVector::zeros(2)),
        (
            DMatrix::identity(2, 2),
            DVector::from_element(2, f64::INFINITY),
        ),
    ] {
        let (u, cond) = c.step(&j, &s);
        assert!(u.len() == 2 && u.iter().all(|x| x.is_nan()) && cond.is_nan());
    }
    assert!(condition_number(&DMatrix::zeros(0, 0)).is_nan());
    assert!(condition_number(&DMatrix::zeros(2, 3)).is_infinite());
}

#[test]
fn controllers_are_validated() {
    let stack = paper_stack();
    let ok = |g: DMatrix<f64>, d: Vec<f64>, inv, mc, mu| {
        StackController::new(&stack, g, DVector::from_vec(d), inv, mc, mu)
    };
    let i2 = DMatrix::identity(2, 2);
    assert!(
        ok(
            i2.clone(),
            vec![0.0, 2.0],
            Inversion::Exact,
            f64::INFINITY,
            0.0
        )
        .is_ok()
    );
    let e = ok(
        DMatrix::identity(3, 3),
        vec![0.0, 2.0],
        Inversion::Auto,
        1e6,
        0.0,
    )
    .unwrap_err();
    assert!(matches!(e, EvsError::Shape { name: "gain", .. }), "{e}");
    assert!(matches!(
        ok(i2.clone(), vec![0.0], Inversion::Auto, 1e6, 0.0),
        Err(EvsError::Shape {
            name: "desired",
            ..
        })
    ));
    assert!(
        ok(i2.clone(), vec![f64::NAN, 2.0], Inversion::Auto, 1e6, 0.0)
            .unwrap_err()
            .to_string()
            .contains("desired")
    );
    assert!(
        ok(i2.clone(), vec![0.0, -2.0], Inversion::Auto, 1e6, 0.0)
            .unwrap_err()
            .to_string()
            .contains("range")
    );
    for bad in [
        DMatrix::from_row_slice(2, 2, &[1.0, 3.0, 3.0, 1.0]), // eigenvalues 4, −2
        DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 0.0]),
        DMatrix::zeros(2, 2),
        DMatrix::from_row_slice(2, 2, &[f64::NAN, 0.0, 0.0, 1.0]),
    ] {
        assert!(
            ok(bad, vec![0.0, 2.0], Inversion::Auto, 1e6, 0.0)
                .unwrap_err()
                .to_string()
                .contains("gain")
        );
    }
    // A skew part does not matter; magnitude alone never decides.
    assert!(
        ok(
            DMatrix::from_row_slice(2, 2, &[1.0, 5.0, -5.0, 1.0]),
            vec![0.0, 2.0],
            Inversion::Auto,
            1e6,
            0.0
        )
        .is_ok()
    );
    assert!(
        ok(
            i2.clone() * 1e-300,
            vec![0.0, 2.0],
            Inversion::Auto,
            1e6,
            0.0
        )
        .is_ok()
    );
    assert!(
        ok(i2.clone(), vec![0.0, 2.0], Inversion::Auto, 0.5, 0.0)
            .unwrap_err()
            .to_string()
            .contains("max_condition")
    );
    assert!(ok(i2.clone(), vec![0.0, 2.0], Inversion::Auto, f64::NAN, 0.0).is_err());
    assert!(
        ok(i2.clone(), vec![0.0, 2.0], Inversion::Auto, 1e6, -1.0)
            .unwrap_err()
            .to_string()
            .contains("damping")
    );
    let tall = planar_stack(Robot::unicycle());
    let e = StackController::new(
        &tall,
        DMatrix::identity(4, 4),
        DVector::from_element(4, 1.0),
        Inversion::Exact,
        1e6,
        0.0,
    )
    .unwrap_err();
    assert!(
        matches!(
            e,
            EvsError::Shape {
                name: "inversion",
                ..
            }
        ),
        "{e}"
    );
    let c = ok(i2, vec![0.0, 2.0], Inversion::Auto, 1e6, 0.0).unwrap();
    assert!(c.with_gain(DMatrix::identity(2, 2) * -1.0).is_err());
    assert_eq!(
        c.with_gain(DMatrix::identity(2, 2) * 2.0).unwrap().gain()[(1, 1)],
        2.0
    );
}
/// dimforge/nalgebra#1612: the `DMatrix` SVD of this well-conditioned 2 × 2 reconstructs it
/// to ~1e-8 only; the refined pseudo-inverse and DLS solutions still agree with LU to round-off.
#[test]
fn pinv_is_accurate_where_the_svd_is_not() {
    let j = DMatrix::from_row_slice(2, 2, &[2.27, -2.5e-6, 0.0, 9.008]);
    let s = DVector::from_vec(vec![0.3, -0.7]);
    let (ue, _) = controller(2, 2, Inversion::Exact, 1e8, 0.0).step(&j, &s);
    let (up, _) = controller(2, 2, Inversion::PseudoInverse, 1e8, 0.0).step(&j, &s);
    let (ud, _) = controller(2, 2, Inversion::DampedLeastSquares, 1e8, 1e-12).step(&j, &s);
    assert!(
        vrel(&ue, &up) < 1e-15 && vrel(&ue, &ud) < 1e-15,
        "{:e} {:e}",
        vrel(&ue, &up),
        vrel(&ue, &ud)
    );
    // Tall and wide: the least-squares normal equations Jᵀ(J u − ṡ*) = 0, and J u = ṡ*.
    for (k, m) in [(5, 2), (2, 5)] {
        let j = random(k, m, 21);
        let s = DVector::from_fn(k, |i, _| 0.1 * i as f64);
        let c = controller(k, m, Inversion::PseudoInverse, 1e8, 0.0);
        let (u, _) = c.step(&j, &s);
        let r = &j * &u - c.desired_rate(&s);
        assert!(
            (j.transpose() * &r).amax() < 1e-14 && (k > m || r.amax() < 1e-14),
            "{k}×{m}: {r}"
        );
        if k < m {
            assert_least_norm(&j, &u, "2×5");
        }
    }
}

/// The allocation-free law (`control_fast`: LU, QR, statically sized SVD) against the
/// `DMatrix` SVD law it stands in for, at every size the stacks meet (`m ≤ 6`), for every
/// policy it serves, with and without `cond J`.
#[test]
fn fast_law_agrees_with_the_svd_law() {
    let shapes = [
        (1, 1),
        (2, 2),
        (3, 3),
        (4, 4),
        (5, 5),
        (6, 6),
        (3, 1),
        (6, 2),
        (5, 3),
        (8, 6),
        (16, 6),
        (1, 3),
        (2, 5),
        (4, 6),
    ];
    for (k, m) in shapes {
        for seed in 0..5 {
            let j = random(k, m, 100 + seed) + DMatrix::identity(k, m) * 2.0;
            let s = DVector::from_fn(k, |i, _| 0.2 * i as f64 - 0.3);
            let policies: &[Inversion] = if k == m {
                &[Inversion::Auto, Inversion::Exact, Inversion::PseudoInverse]
            } else {
                &[Inversion::Auto, Inversion::PseudoInverse]
            };
            for &inv in policies {
                let c = controller(k, m, inv, 1e8, 1e-3);
                for want in [true, false] {
                    let mut ws = LawScratch::new(k, m);
                    let mut u = DVector::zeros(m);
                    let cond = c.control_into(&j, &s, want, &mut ws, &mut u);
                    let mut again = DVector::zeros(m);
                    assert!(
                        c.control_fast(&j, want, &mut ws, again.as_mut_slice())
                            .is_some(),
                        "{k}×{m} {inv:?}: not on the fast path"
                    );
                    let (u_svd, cond_svd) = c.control_svd(&j, &c.desired_rate(&s), true);
                    assert!(
                        vrel(&u, &u_svd) < 1e-12,
                        "{k}×{m} {inv:?} want {want}: {u} vs {u_svd}"
                    );
                    if want {
                        assert!(
                            (cond - cond_svd).abs() <= 1e-12 * cond_svd,
                            "{k}×{m} {inv:?}: {cond} vs {cond_svd}"
                        );
                        assert_eq!(cond, condition_number(&j), "{k}×{m} {inv:?}");
                    }
                }
            }
        }
    }
}

/// Without `cond J`, `Auto` decides on the bound `‖J‖_F ‖J⁻¹‖_F ≥ cond J`; where the bound
/// cannot decide (`cond J ≤ max_condition < bound`), the SVD does, so the policy is the
/// contract's either way.
#[test]
fn undecided_bounds_defer_to_the_svd() {
    let rotation = random(3, 3, 8).qr().q();
    let j = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 1.0, 0.01])) * &rotation;
    let cond = condition_number(&j);
    assert!((cond - 100.0).abs() < 1e-9, "{cond}");
    let s = DVector::from_vec(vec![0.3, -0.2, 0.5]);
    let exact = controller(3, 3, Inversion::Exact, 1e8, 1e-3).step(&j, &s).0;
    let dls = controller(3, 3, Inversion::DampedLeastSquares, 1e8, 1e-3)
        .step(&j, &s)
        .0;
    assert!(
        vrel(&exact, &dls) > 1e-6,
        "the test needs DLS to differ from LU"
    );
    // cond = 100 ≤ 120 < bound ≈ 141: exact, decided by the SVD without cond; cond = 100 > 90: DLS.
    for (max_condition, expected) in [(120.0, &exact), (90.0, &dls)] {
        let c = controller(3, 3, Inversion::Auto, max_condition, 1e-3);
        let mut ws = LawScratch::new(3, 3);
        let mut u = DVector::zeros(3);
        c.control_into(&j, &s, false, &mut ws, &mut u);
        assert!(
            c.control_fast(&j, false, &mut ws, DVector::zeros(3).as_mut_slice())
                .is_none(),
            "max_condition {max_condition}: decided by the bound"
        );
        assert!(
            vrel(&u, expected) < 1e-14,
            "max_condition {max_condition}: {u} vs {expected}"
        );
        assert!(
            vrel(&c.step(&j, &s).0, expected) < 1e-14,
            "max_condition {max_condition} with cond"
        );
    }
}

/// `damping²` overflows beyond ~1.3e154 (every input would be NaN): refused naming
/// `damping`; just below, the law is still finite.
#[test]
fn overflowing_damping_is_refused() {
    let stack = paper_stack();
    let mk = |mu| {
        StackController::new(
            &stack,
            DMatrix::identity(2, 2),
            DVector::from_vec(vec![0.0, 2.0]),
            Inversion::DampedLeastSquares,
            1e8,
            mu,
        )
    };
    for mu in [1.4e154, 1e200, f64::MAX] {
        let e = mk(mu).unwrap_err();
        assert!(
            matches!(
                &e,
                EvsError::InvalidParameter {
                    name: "damping",
                    ..
                }
            ),
            "{mu:e}: {e}"
        );
    }
    let j = stack.interaction_matrix(&[0.0; 3]).unwrap();
    let s = stack.measure(&[0.0; 3]).unwrap();
    for mu in [1e150, 1e154] {
        let (u, _) = mk(mu).unwrap().step(&j, &s);
        assert!(u.iter().all(|x| x.is_finite()), "{mu:e}: {u}");
    }
    // And a scenario with a large damping is accepted at the start.
    let c = mk(1e154).unwrap();
    assert!(
        crate::stack::StackScenario::new(stack.clone(), c, &[0.0; 3], 0.01, 1.0, 1e-3, 0.0).is_ok()
    );
}

/// `u` lies in the row space of `J` (`u = Jᵀ y`): no component in the null space of a
/// wide `J`, so `u` is the least-norm solution of `J u = ṡ*`.
fn assert_least_norm(j: &DMatrix<f64>, u: &DVector<f64>, what: &str) {
    let y = (j * j.transpose())
        .lu()
        .solve(&(j * u))
        .expect("full row rank");
    let off = (u - j.transpose() * y).amax();
    assert!(
        off <= 1e-13 * (1.0 + u.amax()),
        "{what}: u has a null-space component {off:e}: {u}"
    );
    // Equivalently ‖u‖ ≤ ‖u + n‖ for a null-space direction n.
    let n = DMatrix::identity(j.ncols(), j.ncols())
        - j.transpose() * (j * j.transpose()).try_inverse().unwrap() * j;
    let dir = n * DVector::from_fn(j.ncols(), |i, _| 1.0 + i as f64);
    for t in [-1e-3, 1e-3] {
        assert!(u.norm() <= (u + &dir * t).norm(), "{what}: not least-norm");
    }
}

#[test]
fn wide_pseudo_inverse_is_least_norm() {
    for (k, m) in [(1, 3), (2, 5), (4, 6), (2, 3), (3, 6)] {
        for seed in 0..5 {
            let j = random(k, m, 300 + seed);
            let s = DVector::from_fn(k, |i, _| 0.3 * i as f64 - 0.2);
            for inv in [Inversion::PseudoInverse, Inversion::Auto] {
                let c = controller(k, m, inv, 1e8, 1e-3);
                // The fast (QR) law with and without cond J, and the SVD law.
                for want in [true, false] {
                    let mut u = DVector::zeros(m);
                    c.control_into(&j, &s, want, &mut LawScratch::new(k, m), &mut u);
                    assert!(vrel(&(&j * &u), &c.desired_rate(&s)) < 1e-13);
                    assert_least_norm(&j, &u, &format!("{k}×{m} {inv:?} want {want}"));
                }
                let (u, _) = c.control_svd(&j, &c.desired_rate(&s), true);
                assert_least_norm(&j, &u, &format!("{k}×{m} {inv:?} svd"));
            }
        }
    }
}

#[test]
fn gain_definiteness_is_scale_invariant() {
    // P S P with S positive definite (or indefinite) and P = diag(pᵢ) of wildly different
    // scales has the definiteness of S (a congruence), whatever the scales do to the entries.
    let scales = [1e150, 1e-150, 1.0, 3e-100, 7e120];
    let mut r = uniform(11);
    let mut verdicts = [0, 0];
    for trial in 0..200 {
        let k = 2 + trial % 4;
        let a = DMatrix::from_fn(k, k, |_, _| 2.0 * r() - 1.0);
        // Eigenvalues of S kept away from 0 (|λ| ≥ 0.05), of either sign in half the trials.
        let shift = if trial % 2 == 0 { 0.05 } else { -0.5 };
        let mut s = &a * a.transpose() + DMatrix::identity(k, k) * shift;
        let ev = s.clone().symmetric_eigenvalues();
        if ev.iter().any(|l| l.abs() < 0.05) {
            continue;
        }
        let definite = ev.min() > 0.0;
        // A skew part changes nothing.
        s += DMatrix::from_fn(k, k, |i, j| (i as f64 - j as f64) * 0.3);
        let p = DMatrix::from_fn(
            k,
            k,
            |i, j| if i == j { scales[(i + trial) % 5] } else { 0.0 },
        );
        let g = &p * &s * &p;
        assert!(g.iter().all(|x| x.is_finite()), "{g}");
        assert_eq!(
            check_gain(&g, k, None).is_ok(),
            definite,
            "{s} scaled by {p}"
        );
        verdicts[usize::from(definite)] += 1;
    }
    assert!(verdicts[0] > 20 && verdicts[1] > 20, "{verdicts:?}");
    let diag = |d: &[f64]| DMatrix::from_diagonal(&DVector::from_column_slice(d));
    assert!(check_gain(&diag(&[1e300, 1e-300, 1.0, 5e-324]), 4, None).is_ok());
    assert!(check_gain(&diag(&[1e300, 1e-300, 0.0, 1.0]), 4, None).is_err());
    // Rank one at any scale: xᵀKx = 0 for x ⟂ v.
    let v = DVector::from_column_slice(&[1e150, 2e-150, 3.0]);
    assert!(check_gain(&(&v * v.transpose()), 3, None).is_err());
}

/// `ConditionMode::Bound` reports `‖A‖_F ‖A⁻¹‖_F` of `J`'s square factor, within
/// `[cond J, n cond J]` (`n = min(k, m)`), `∞` for a singular `J`, and leaves `u` the exact
/// mode's bits (the decisions are the exact `cond`'s), on every shape and inversion, across
/// `max_condition`.
#[test]
fn the_condition_bound_brackets_cond_and_leaves_u_alone() {
    for (k, m) in [(3, 3), (6, 6), (8, 6), (2, 5), (6, 2), (13, 6), (4, 6)] {
        for inversion in policies(k, m) {
            for seed in 0..8 {
                let mut j = random(k, m, 100 + seed);
                if seed == 7 {
                    // An ill-conditioned J (cond ~1e6): auto damps it (max_condition 1e3).
                    let c = j.column(0) + j.column(1) * 1e-6;
                    j.column_mut(1).copy_from(&c);
                }
                let s = DVector::from_fn(k, |i, _| 0.3 * i as f64 - 0.5);
                let exact = controller(k, m, inversion, 1e3, 1e-2);
                let bound = exact.clone().with_condition(ConditionMode::Bound);
                let ((ue, ce), (ub, cb)) = (exact.step(&j, &s), bound.step(&j, &s));
                let n = k.min(m) as f64;
                let what = format!("{k}×{m} {inversion:?} seed {seed}: {cb} vs {ce}");
                assert!(
                    cb >= ce * (1.0 - 1e-9) && cb <= n * ce * (1.0 + 1e-9),
                    "{what}"
                );
                let bits = |u: &DVector<f64>| u.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&ub), bits(&ue), "{what}: {ub} vs {ue}");
            }
        }
    }
    let singular = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 4.0]);
    let c = controller(2, 2, Inversion::Exact, 1e6, 0.0).with_condition(ConditionMode::Bound);
    assert_eq!(
        c.step(&singular, &DVector::from_vec(vec![0.1, 0.2])).1,
        f64::INFINITY
    );
}

/// The law of `(2^e J, 2^e μ)` is `2^−e` times the law of `(J, μ)`, bit for bit, and `cond` the
/// same bits, for every policy and condition mode, far beyond where `J`'s squares leave the
/// double range (`|J| ≲ 1e-154` underflows them, `≳ 1e154` overflows them; `μ ≤ 1e154` keeps
/// the damped policies to `2^500`): the LU, the QR and the SVD's weights all work on `J`
/// scaled by a power of two. Without it, at `2^−600` the QR took every column for triangular
/// (`‖tail‖² = 0`): the pseudo-inverse's `u` was 20 % off and `cond J` of an 8 × 6 came out
/// 3.64 for 4.55; the SVD's weights `σ / (σ² + μ²)` were 0 there (pseudo-inverse and DLS), and
/// at `2^600` (pseudo-inverse), so its `u` was 0. With `ṡ*` scaled as `J`, `u` is the same
/// bits: the scaled problem is the same problem, not `u` times a factor that could overflow.
#[test]
fn the_law_is_scale_free() {
    let bits = |u: &DVector<f64>| u.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for (k, m) in [
        (3, 3),
        (6, 6),
        (8, 6),
        (2, 5),
        (6, 2),
        (13, 6),
        (4, 6),
        (1, 1),
    ] {
        for inversion in policies(k, m) {
            for seed in 0..4 {
                let mut j = random(k, m, 200 + seed) + DMatrix::identity(k, m) * 2.0;
                if seed == 3 && m > 1 {
                    // cond ~1e6: auto damps it (max_condition 1e3).
                    let c = j.column(0) + j.column(1) * 1e-6;
                    j.column_mut(1).copy_from(&c);
                }
                let rate = DVector::from_fn(k, |i, _| 0.3 * i as f64 - 0.5);
                // μ is at most 1e154 (its square must not overflow).
                let damped = matches!(inversion, Inversion::Auto | Inversion::DampedLeastSquares);
                let scales: &[i32] = if damped {
                    &[-900, -600, 500]
                } else {
                    &[-900, -600, 600, 900]
                };
                let mu = |e: i32| if damped { 1e-2 * 2f64.powi(e) } else { 1e-2 };
                for mode in [ConditionMode::Exact, ConditionMode::Bound] {
                    let law = |e: i32| controller(k, m, inversion, 1e3, mu(e)).with_condition(mode);
                    for want in [true, false] {
                        let (u, cond) = law(0).control_rate(&j, &rate, want);
                        assert!(
                            u.iter().all(|x| x.is_finite()),
                            "{k}×{m} {inversion:?}: {u}"
                        );
                        for &e in scales {
                            let s = 2f64.powi(e);
                            let (us, cs) = law(e).control_rate(&(&j * s), &rate, want);
                            let what = format!("{k}×{m} {inversion:?} {mode:?} {want} 2^{e}");
                            assert_eq!(bits(&(us * s)), bits(&u), "{what}");
                            assert_eq!(cs.to_bits(), cond.to_bits(), "{what}");
                            // ṡ* at J's scale: the same u (|ṡ*| cond J far out of range).
                            let (ur, cr) = law(e).control_rate(&(&j * s), &(&rate * s), want);
                            assert_eq!(bits(&ur), bits(&u), "{what}, ṡ* scaled");
                            assert_eq!(cr.to_bits(), cond.to_bits(), "{what}, ṡ* scaled");
                        }
                    }
                }
                // The SVD law itself (which the fast path defers to), its LU included.
                for want in [true, false] {
                    let (u, cond) = svd_law(inversion, 1e3, mu(0), &j, &rate, want);
                    for &e in scales {
                        let s = 2f64.powi(e);
                        let (us, cs) = svd_law(inversion, 1e3, mu(e), &(&j * s), &rate, want);
                        let what = format!("SVD law {k}×{m} {inversion:?} {want} 2^{e}");
                        assert_eq!(bits(&(us * s)), bits(&u), "{what}");
                        assert_eq!(cs.to_bits(), cond.to_bits(), "{what}");
                    }
                }
                for e in [-900, 600] {
                    let s = 2f64.powi(e);
                    assert_eq!(
                        condition_number(&(&j * s)).to_bits(),
                        condition_number(&j).to_bits(),
                        "{k}×{m} 2^{e}"
                    );
                }
            }
        }
    }
}

#[test]
fn the_condition_mode_is_named() {
    for mode in [ConditionMode::Exact, ConditionMode::Bound] {
        assert_eq!(ConditionMode::from_name(mode.name()).unwrap(), mode);
    }
    let e = ConditionMode::from_name("estimate")
        .unwrap_err()
        .to_string();
    assert!(e.contains("condition") && e.contains("estimate"), "{e}");
}
