use super::*;
use crate::stack::fixtures::uniform;
use crate::stack::inversion::FAST_PINV_LIMIT as LIMIT;
use crate::stack::{Robot, Sensor, SensorModel, Space, Stack};

/// A stack with `k` range features and `m` inputs, only to build controllers of that shape.
fn shaped(k: usize, m: usize) -> Stack {
    let robot = Robot::custom(Space::Spatial, DMatrix::identity(6, m)).unwrap();
    let sensors = (0..k).map(|_| Sensor::new(SensorModel::Range, 0)).collect();
    Stack::new(robot, vec![[1.0, 2.0, 3.0]], sensors).unwrap()
}

fn controller(k: usize, m: usize, inversion: Inversion, max_c: f64, mu: f64) -> StackController {
    StackController::new(
        &shaped(k, m),
        DMatrix::identity(k, k),
        DVector::from_element(k, 1.0),
        inversion,
        max_c,
        mu,
    )
    .unwrap()
}

fn random(k: usize, m: usize, r: &mut impl FnMut() -> f64) -> DMatrix<f64> {
    DMatrix::from_fn(k, m, |_, _| 2.0 * r() - 1.0)
}

/// A random `k × m` with singular values spread over `1 .. 1 / cond` (log-spaced).
fn conditioned(k: usize, m: usize, cond: f64, seed: u64) -> DMatrix<f64> {
    let mut r = uniform(seed);
    let (u, v) = (random(k, k, &mut r).qr().q(), random(m, m, &mut r).qr().q());
    let n = k.min(m);
    let mut d = DMatrix::zeros(k, m);
    for i in 0..n {
        d[(i, i)] = cond.powf(-(i as f64) / (n.max(2) - 1) as f64);
    }
    u * d * v.transpose()
}

fn rate_of(k: usize, seed: u64) -> DVector<f64> {
    let mut r = uniform(seed ^ 0x5eed);
    DVector::from_fn(k, |_, _| 2.0 * r() - 1.0)
}

/// Lane problems solved `W` at a time: `(u, cond)` per lane, one scratch for all of them.
fn run<const W: usize>(
    law: &LaneLaw,
    problems: &[(DMatrix<f64>, DVector<f64>)],
    want: bool,
) -> Vec<(Vec<f64>, f64)> {
    run_on(law, problems, want, &mut Scratch::<W>::new())
}

fn run_on<const W: usize>(
    law: &LaneLaw,
    problems: &[(DMatrix<f64>, DVector<f64>)],
    want: bool,
    scratch: &mut Scratch<W>,
) -> Vec<(Vec<f64>, f64)> {
    let mut out = Vec::new();
    for chunk in problems.chunks(W) {
        let (j, rate) = pack::<W>(chunk);
        let mut u = [Pack::zero(); MAX_M];
        let cond = law.solve(&j, &rate, want, &mut u, scratch);
        for i in 0..chunk.len() {
            out.push(((0..law.m).map(|c| u[c].0[i]).collect(), cond.0[i]));
        }
    }
    out
}

/// The lanes of `chunk` (the last problem repeated to fill `W`).
fn pack<const W: usize>(chunk: &[(DMatrix<f64>, DVector<f64>)]) -> (Jacobian<W>, [Pack<W>; MAX_K]) {
    let mut j = [[Pack::zero(); MAX_M]; MAX_K];
    let mut rate = [Pack::zero(); MAX_K];
    for i in 0..W {
        let (jm, rm) = &chunk[i.min(chunk.len() - 1)];
        for r in 0..jm.nrows() {
            for c in 0..jm.ncols() {
                j[r][c].0[i] = jm[(r, c)];
            }
            rate[r].0[i] = rm[r];
        }
    }
    (j, rate)
}

fn inversions(k: usize, m: usize) -> Vec<(Inversion, f64, f64)> {
    let mut v = vec![
        (Inversion::PseudoInverse, 1e8, 0.0),
        (Inversion::DampedLeastSquares, 1e8, 0.05),
        (Inversion::DampedLeastSquares, 1e8, 0.0),
        (Inversion::Auto, 1e4, 0.05),
        (Inversion::Auto, 1e4, 0.0),
        (Inversion::Auto, f64::INFINITY, 0.05),
    ];
    if k == m {
        v.push((Inversion::Exact, 1e8, 0.0));
    }
    v
}

fn norm(x: &[f64]) -> f64 {
    x.iter().fold(0.0, |a, &b| a.max(b.abs()))
}

fn same_bits(a: &(Vec<f64>, f64), b: &(Vec<f64>, f64)) -> bool {
    let eq = |x: f64, y: f64| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan());
    a.0.len() == b.0.len() && a.0.iter().zip(&b.0).all(|(x, y)| eq(*x, *y)) && eq(a.1, b.1)
}

/// Problems of `k × m` at each `cond`: a random `ṡ*` and one in the range of `J`.
fn problems(k: usize, m: usize, conds: &[f64]) -> Vec<(DMatrix<f64>, DVector<f64>, f64)> {
    let mut out = Vec::new();
    for (i, &cond) in conds.iter().enumerate() {
        if k.min(m) == 1 && cond > 1.0 {
            continue;
        }
        for consistent in [false, true] {
            let seed = (1000 * k + 100 * m + 2 * i + consistent as usize) as u64;
            let j = conditioned(k, m, cond, seed);
            let rate = if consistent {
                &j * rate_of(m, seed + 7)
            } else {
                rate_of(k, seed)
            };
            out.push((j, rate, cond));
        }
    }
    out
}

fn lanes_of(p: &[(DMatrix<f64>, DVector<f64>, f64)]) -> Vec<(DMatrix<f64>, DVector<f64>)> {
    p.iter().map(|(j, r, _)| (j.clone(), r.clone())).collect()
}

fn has_nan(u: &[f64]) -> bool {
    u.iter().any(|x| x.is_nan())
}

/// Every shape, inversion, mode and stage against `control_rate`, to round-off scaled by the
/// problem's condition (`κ (1 + κ tan θ)` for least squares, `θ` the angle of `ṡ*` to the
/// range of `J`); `cond` to `1e-14 cond` relative; the bound within `[cond, n cond]`.
#[test]
fn lanes_agree_with_the_reference_law() {
    let conds = [1.0, 1e3, 1e6, 1e9];
    for m in 1..=MAX_M {
        for k in 1..=MAX_K {
            let n = k.min(m);
            let problems = problems(k, m, &conds);
            let lanes = lanes_of(&problems);
            for (inversion, max_c, mu) in inversions(k, m) {
                let c = controller(k, m, inversion, max_c, mu);
                for mode in [ConditionMode::Exact, ConditionMode::Bound] {
                    let law = LaneLaw::new(&c, mode).unwrap();
                    for want in [true, false] {
                        let got = run::<4>(&law, &lanes, want);
                        for ((j, rate, cond), (u, lane_cond)) in problems.iter().zip(&got) {
                            let (u_ref, c_ref) = c.control_rate(j, rate, want);
                            let what = format!(
                                "{k}×{m} {inversion:?} max {max_c:e} μ {mu} {mode:?} want \
                                 {want} cond {cond:e}"
                            );
                            assert_eq!(has_nan(u), has_nan(u_ref.as_slice()), "{what}");
                            let damped = inversion == Inversion::DampedLeastSquares
                                || (inversion == Inversion::Auto && *cond > max_c);
                            let kappa = if damped && mu > 0.0 {
                                cond.min((1.0 + mu * mu).sqrt() / mu)
                            } else {
                                *cond
                            };
                            let fit = j * &u_ref;
                            let tan = (rate - &fit).norm() / fit.norm().max(1e-300);
                            let scale = norm(u_ref.as_slice());
                            let err = u
                                .iter()
                                .zip(u_ref.iter())
                                .fold(0.0f64, |a, (x, y)| a.max((x - y).abs()));
                            let tol = 1e-13 * kappa * (1.0 + kappa * tan) * scale;
                            assert!(err <= tol, "{what}: {u:?} vs {u_ref} ({err:e} > {tol:e})");
                            if !want {
                                assert!(lane_cond.is_nan(), "{what}");
                                continue;
                            }
                            match mode {
                                ConditionMode::Exact => assert!(
                                    (lane_cond - c_ref).abs() <= 1e-14 * cond * c_ref,
                                    "{what}: cond {lane_cond:e} vs {c_ref:e}"
                                ),
                                ConditionMode::Bound => assert!(
                                    *lane_cond >= c_ref * (1.0 - 1e-14 * cond)
                                        && *lane_cond <= n as f64 * c_ref * (1.0 + 1e-14 * cond),
                                    "{what}: bound {lane_cond:e} vs {c_ref:e}"
                                ),
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Jacobi's `cond` of `s A` is `cond A`, against nalgebra's SVD of `A`, from `s = 1e-300` to
/// `1e308` (`|A| ≤ 1`: the entries of `s A` stay normal and finite), lanes of all scales in one
/// pack; and for `s` a power of two, the same bits as at `s = 1`. Without the scaling, below
/// `s ≈ 1e-78` or above `2e84` the convergence test never rotates (`γ²` underflows, `ε² α β`
/// overflows) and `cond` comes out as the ratio of the column norms, far too small; where the
/// squared norms round to zero it is `∞`, above `1.3e154` NaN.
#[test]
fn jacobi_condition_is_scale_free() {
    const W: usize = 4;
    for n in 2..=MAX_M {
        for cond in [1.0, 10.0, 1e3, 1e6] {
            let mats: Vec<_> = (0..W)
                .map(|i| conditioned(n, n, cond, 40 + i as u64))
                .collect();
            let want: Vec<f64> = mats
                .iter()
                .map(|a| {
                    let s = a.singular_values();
                    s.max() / s.min()
                })
                .collect();
            // `s A` by columns, lane `i` scaled by `scales[i]`.
            let packed = |scales: [f64; W]| {
                let mut w = [[Pack::<W>::zero(); MAX_M]; MAX_M];
                for (lane, (a, s)) in mats.iter().zip(scales).enumerate() {
                    for c in 0..n {
                        for r in 0..n {
                            w[c][r].0[lane] = a[(r, c)] * s;
                        }
                    }
                }
                w
            };
            let huge = 1e308;
            for scales in [
                [1.0; W],
                [1e-300, 1e-80, 1e80, huge],
                [huge, 1.0, 1e-300, 1e-150],
                [1e150, 1e-72, 1e76, 1e-200],
            ] {
                let got = jacobi_condition(&mut packed(scales), n, n);
                for lane in 0..W {
                    let (g, c) = (got.0[lane], want[lane]);
                    assert!(
                        (g - c).abs() <= 1e-13 * cond * c,
                        "n {n} cond {cond:e} scale {:e}: {g:e} vs {c:e}",
                        scales[lane]
                    );
                }
            }
            // Powers of two: after the scaling, the same matrix.
            let of_power = |k: i32| {
                jacobi_condition(&mut packed([2f64.powi(k); W]), n, n)
                    .0
                    .map(f64::to_bits)
            };
            for k in [-960, -500, 500, 1000] {
                assert_eq!(of_power(k), of_power(0), "n {n} cond {cond:e} 2^{k}");
            }
        }
    }
}

/// The `ζ` path of the rotation (`d² + g²` below 1e-290 even after the scaling: a rotating pair
/// of columns ≲ 1e-65 of the largest entry, depending on their angle), in lanes of one pack
/// with the direct path: `A = Q D T` with orthonormal `Q`, `D = diag(1, ½, …, 1/(n − 2), δ, 2δ)`
/// and `T` the identity but for `T[n−2][n−1] = ½`, whose last two columns (both about `δ`) are
/// not orthogonal. Its singular values are those of `D T`: the leading entries of `D` and `δ`
/// times those of `[[1, ½], [0, 2]]`, so `cond A = 1 / (δ σ_min)` unless `δ` is large.
/// `δ = 1e-80` and `1e-75` take the `ζ` path, `1e-70` and `1e-3` the direct one. (Below
/// `δ ≈ 1e-81` the pair's `γ²` underflows to zero and the pair is left unrotated.)
#[test]
fn jacobi_condition_of_tiny_columns() {
    const W: usize = 4;
    let block = nalgebra::Matrix2::new(1.0, 0.5, 0.0, 2.0).singular_values();
    for n in 3..=MAX_M {
        let deltas = [1e-80, 1e-3, 1e-75, 1e-70];
        let mut w = [[Pack::<W>::zero(); MAX_M]; MAX_M];
        let mut want = [0.0; W];
        for (lane, delta) in deltas.into_iter().enumerate() {
            let q = conditioned(n, n, 1.0, 60 + lane as u64).qr().q();
            let mut dt = DMatrix::<f64>::zeros(n, n);
            for i in 0..n - 2 {
                dt[(i, i)] = 1.0 / (1.0 + i as f64);
            }
            dt[(n - 2, n - 2)] = delta;
            dt[(n - 2, n - 1)] = 0.5 * delta;
            dt[(n - 1, n - 1)] = 2.0 * delta;
            let a = &q * &dt;
            for c in 0..n {
                for r in 0..n {
                    w[c][r].0[lane] = a[(r, c)];
                }
            }
            let s = dt.singular_values();
            want[lane] = if delta < 1e-20 {
                1.0 / (delta * block.min())
            } else {
                s.max() / s.min()
            };
        }
        let got = jacobi_condition(&mut w, n, n);
        for lane in 0..W {
            let (g, c) = (got.0[lane], want[lane]);
            assert!(
                (g - c).abs() <= 1e-12 * c,
                "n {n} δ {:e}: {g:e} vs {c:e}",
                deltas[lane]
            );
        }
    }
}

/// Rank-deficient and beyond `FAST_PINV_LIMIT`: NaN exactly where the reference is NaN, the
/// reference's own SVD answer (bit for bit) where singular values would be dropped, DLS in
/// lanes to round-off.
#[test]
fn singular_lanes_follow_the_contract() {
    for m in 1..=MAX_M {
        for k in 1..=MAX_K {
            if k.min(m) == 1 {
                continue;
            }
            let mut problems = problems(k, m, &[1e12, 1e17]);
            // A zero column (row for wide), and two equal ones.
            let mut zero = conditioned(k, m, 10.0, 5);
            if k >= m {
                zero.column_mut(m - 1).fill(0.0);
            } else {
                zero.row_mut(k - 1).fill(0.0);
            }
            let mut twice = conditioned(k, m, 10.0, 6);
            if k >= m {
                let c0 = twice.column(0).clone_owned();
                twice.set_column(1, &c0);
            } else {
                let r0 = twice.row(0).clone_owned();
                twice.set_row(1, &r0);
            }
            for j in [zero, twice] {
                problems.push((j, rate_of(k, 3), f64::INFINITY));
            }
            let lanes = lanes_of(&problems);
            for (inversion, max_c, mu) in inversions(k, m) {
                let c = controller(k, m, inversion, max_c, mu);
                for mode in [ConditionMode::Exact, ConditionMode::Bound] {
                    let law = LaneLaw::new(&c, mode).unwrap();
                    for want in [true, false] {
                        let got = run::<8>(&law, &lanes, want);
                        for ((j, rate, cond), (u, _)) in problems.iter().zip(&got) {
                            let (u_ref, _) = c.control_rate(j, rate, want);
                            let what = format!(
                                "{k}×{m} {inversion:?} max {max_c:e} μ {mu} {mode:?} want \
                                 {want} cond {cond:e}"
                            );
                            assert_eq!(has_nan(u), has_nan(u_ref.as_slice()), "{what}");
                            let svd = match inversion {
                                Inversion::PseudoInverse => true,
                                Inversion::DampedLeastSquares => mu == 0.0,
                                Inversion::Auto => (k != m && max_c > LIMIT) || mu == 0.0,
                                Inversion::Exact => false,
                            };
                            if svd {
                                let bits = u.iter().zip(u_ref.iter()).all(|(x, y)| {
                                    x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan())
                                });
                                assert!(bits, "{what}: {u:?} vs {u_ref}");
                            } else if inversion == Inversion::DampedLeastSquares
                                || (inversion == Inversion::Auto && max_c < LIMIT)
                            {
                                // DLS (Auto beyond max_condition): against the normal
                                // equations (JᵀJ + μ² I) u = Jᵀ ṡ* (cond ≤ (1 + μ²) / μ²);
                                // the reference's SVD misses them on rank-deficient J.
                                let a = j.transpose() * j + DMatrix::identity(m, m) * (mu * mu);
                                let truth = a.lu().solve(&(j.transpose() * rate)).unwrap();
                                let kappa = (1.0 + mu * mu) / (mu * mu);
                                let err = u
                                    .iter()
                                    .zip(truth.iter())
                                    .fold(0.0f64, |a, (x, y)| a.max((x - y).abs()));
                                let tol = 1e-14 * kappa * (1.0 + norm(truth.as_slice()));
                                assert!(err <= tol, "{what}: {u:?} vs {truth}");
                            }
                        }
                    }
                }
            }
        }
    }
}

/// A mix of lanes: well and ill-conditioned, beyond the fast limit, singular, not finite.
fn mixed(k: usize, m: usize) -> Vec<(DMatrix<f64>, DVector<f64>)> {
    let mut lanes = lanes_of(&problems(k, m, &[1.0, 1e5, 1e12]));
    let mut nan = conditioned(k, m, 2.0, 9);
    nan[(0, 0)] = f64::NAN;
    lanes.push((nan, rate_of(k, 1)));
    let mut inf_rate = rate_of(k, 2);
    inf_rate[k - 1] = f64::INFINITY;
    lanes.push((conditioned(k, m, 2.0, 10), inf_rate));
    let mut neg_inf = conditioned(k, m, 2.0, 12);
    neg_inf[(k - 1, m - 1)] = f64::NEG_INFINITY;
    lanes.push((neg_inf, rate_of(k, 6)));
    lanes.push((DMatrix::zeros(k, m), rate_of(k, 3)));
    lanes.push((DMatrix::from_element(k, m, 1.0), rate_of(k, 4)));
    lanes.push((conditioned(k, m, 3e4, 11), rate_of(k, 5)));
    lanes
}

fn shapes() -> Vec<(usize, usize)> {
    vec![
        (8, 6),
        (6, 6),
        (3, 3),
        (12, 6),
        (2, 5),
        (4, 1),
        (1, 4),
        (7, 3),
    ]
}

/// Every law of the lane tests: each shape, inversion, condition mode and `want_condition`,
/// with the shape's mixed lanes: `f(what, law, lanes, want)`.
fn each_law(mut f: impl FnMut(&str, &LaneLaw, &[(DMatrix<f64>, DVector<f64>)], bool)) {
    for (k, m) in shapes() {
        let lanes = mixed(k, m);
        for (inversion, max_c, mu) in inversions(k, m) {
            let c = controller(k, m, inversion, max_c, mu);
            for mode in [ConditionMode::Exact, ConditionMode::Bound] {
                let law = LaneLaw::new(&c, mode).unwrap();
                for want in [true, false] {
                    let what = format!("{k}×{m} {inversion:?} {mode:?} {want}");
                    f(&what, &law, &lanes, want);
                }
            }
        }
    }
}

/// Each lane's bits are the same at `W = 1, 4, 8` and whatever its neighbours hold.
#[test]
fn lanes_are_independent_of_width_and_neighbours() {
    each_law(|what, law, lanes, want| {
        let one = run::<1>(law, lanes, want);
        let four = run::<4>(law, lanes, want);
        let eight = run::<8>(law, lanes, want);
        for i in 0..lanes.len() {
            assert!(same_bits(&one[i], &four[i]), "{what} lane {i}");
            assert!(same_bits(&one[i], &eight[i]), "{what} lane {i}");
            // Lane i alone among copies of each other lane.
            for other in lanes {
                let mut pack = vec![other.clone(); 8];
                pack[i % 8] = lanes[i].clone();
                let got = run::<8>(law, &pack, want);
                assert!(same_bits(&one[i], &got[i % 8]), "{what} lane {i}");
            }
        }
    });
}

/// The law of `(2^e Ĵ, 2^e μ)` is `2^−e` times the law of `(Ĵ, μ)` in every lane, bit for bit,
/// and `cond` the same bits: every shape's mixed lanes, every policy and mode, far beyond where
/// `Ĵ`'s squares leave the double range (`μ ≤ 1e154` keeps the damped laws to `2^500`); with
/// `ṡ*` scaled as `Ĵ`, the same bits. The LU, the QR, the damped QR and the reference's SVD
/// each solve a power-of-two multiple of the problem.
#[test]
fn lanes_are_scale_free() {
    let (mut compared, mut skipped) = (0, 0);
    for (k, m) in shapes() {
        let lanes = mixed(k, m);
        for (inversion, max_c, mu) in inversions(k, m) {
            let scales: &[i32] = if mu > 0.0 {
                &[-900, -600, 500]
            } else {
                &[-900, -600, 600, 900]
            };
            let law = |e: i32, mode| {
                let c = controller(k, m, inversion, max_c, mu * 2f64.powi(e));
                LaneLaw::new(&c, mode).unwrap()
            };
            for mode in [ConditionMode::Exact, ConditionMode::Bound] {
                for want in [true, false] {
                    let unscaled = run::<4>(&law(0, mode), &lanes, want);
                    for &e in scales {
                        let s = 2f64.powi(e);
                        let scaled: Vec<_> =
                            lanes.iter().map(|(j, r)| (j * s, r.clone())).collect();
                        let got = run::<4>(&law(e, mode), &scaled, want);
                        // ṡ* at Ĵ's scale: the same problem, the same bits.
                        let both: Vec<_> = lanes.iter().map(|(j, r)| (j * s, r * s)).collect();
                        let same = run::<4>(&law(e, mode), &both, want);
                        for (i, (got, want_bits)) in same.iter().zip(&unscaled).enumerate() {
                            assert!(
                                same_bits(got, want_bits),
                                "{k}×{m} {inversion:?} μ {mu} {mode:?} {want} 2^{e} lane {i}, \
                                 ṡ* scaled: {got:?} vs {want_bits:?}"
                            );
                        }
                        for (i, ((u, cond), want_bits)) in
                            got.into_iter().zip(&unscaled).enumerate()
                        {
                            // Where `2^−e u` itself leaves the double range (the undamped
                            // pseudo-inverse of a rank-one `Ĵ` has `|u| ~ 1e199`), there is
                            // nothing to compare.
                            let normal =
                                |x: &f64| !x.is_finite() || *x == 0.0 || (x / s).is_normal();
                            if !want_bits.0.iter().all(normal) {
                                skipped += 1;
                                continue;
                            }
                            compared += 1;
                            let back = (u.iter().map(|x| x * s).collect(), cond);
                            assert!(
                                same_bits(&back, want_bits),
                                "{k}×{m} {inversion:?} μ {mu} {mode:?} {want} 2^{e} lane {i}: \
                                 {back:?} vs {want_bits:?}"
                            );
                        }
                    }
                }
            }
        }
    }
    assert!(
        skipped * 100 < compared,
        "{skipped} lanes out of range, {compared} compared"
    );
}

/// A residual (the part of `ṡ*` outside the range of `Ĵ`) that would overflow scaled with `Ĵ`
/// does not reach `u`: `Qᵀ ṡ*` is scaled after `Qᵀ`, so `u = J⁺ ṡ*` is right, in the lanes
/// as in the reference. `J = 2^−20 (1, 1)ᵀ`, `ṡ* = (2^1010 + 2^1000, −2^1010)`: `u = 2^1019`,
/// with a residual of `2^1010.5` that `2^20` would overflow (`tan θ ≈ 2^10`, hence the
/// tolerance).
#[test]
fn a_residual_out_of_range_when_scaled_stays_out_of_u() {
    let j = DMatrix::from_element(2, 1, 2f64.powi(-20));
    let rate = DVector::from_vec(vec![2f64.powi(1010) + 2f64.powi(1000), -2f64.powi(1010)]);
    let want = 2f64.powi(1019);
    for inversion in [Inversion::PseudoInverse, Inversion::Auto] {
        let c = controller(2, 1, inversion, 1e8, 0.0);
        let (u_ref, _) = c.control_rate(&j, &rate, true);
        assert!(
            (u_ref[0] - want).abs() <= 1e-12 * want,
            "{inversion:?}: {u_ref}"
        );
        for mode in [ConditionMode::Exact, ConditionMode::Bound] {
            let law = LaneLaw::new(&c, mode).unwrap();
            let got = run::<4>(&law, &[(j.clone(), rate.clone())], true);
            let u = got[0].0[0];
            assert!(
                (u - want).abs() <= 1e-12 * want,
                "{inversion:?} {mode:?}: {u:e}"
            );
            assert_eq!(got[0].1, 1.0, "{inversion:?} {mode:?}");
        }
    }
}

/// What the scratch holds before a call never reaches its result: every problem solved
/// alone on a scratch of NaN or of ±1e300 (NaN is lost in a compare, a large value is not),
/// and all of them in turn on one scratch, give the bits of a fresh scratch per problem.
#[test]
fn results_do_not_depend_on_the_scratch() {
    each_law(|what, law, lanes, want| {
        let shared = run::<4>(law, lanes, want);
        for (i, lane) in lanes.iter().enumerate() {
            let one = std::slice::from_ref(lane);
            let fresh = run_on::<4>(law, one, want, &mut Scratch::new());
            for poison in [f64::NAN, 1e300, -1e300] {
                let poisoned = run_on::<4>(law, one, want, &mut Scratch::filled(poison));
                assert!(
                    same_bits(&fresh[0], &poisoned[0]),
                    "{what} lane {i} {poison}"
                );
            }
            assert!(same_bits(&fresh[0], &shared[i]), "{what} lane {i}");
        }
    });
}

/// The 8-lane law compiled for AVX2 and FMA: the plain build's bits.
#[test]
fn avx2_build_gives_the_same_bits() {
    #[cfg(target_arch = "x86_64")]
    {
        if !(is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")) {
            return;
        }
        #[target_feature(enable = "avx2,fma")]
        fn solve_avx2(
            law: &LaneLaw,
            j: &Jacobian<8>,
            rate: &[Pack<8>; MAX_K],
            want: bool,
            u: &mut [Pack<8>; MAX_M],
        ) -> Pack<8> {
            law.solve(j, rate, want, u, &mut Scratch::new())
        }
        each_law(|what, law, lanes, want| {
            let plain = run::<8>(law, lanes, want);
            for (n, chunk) in lanes.chunks(8).enumerate() {
                let (j, rate) = pack::<8>(chunk);
                let mut u = [Pack::zero(); MAX_M];
                // SAFETY: the CPU has AVX2 and FMA (checked above).
                let cond = unsafe { solve_avx2(law, &j, &rate, want, &mut u) };
                for i in 0..chunk.len() {
                    let lane = ((0..law.m).map(|c| u[c].0[i]).collect(), cond.0[i]);
                    let at = 8 * n + i;
                    assert!(same_bits(&lane, &plain[at]), "{what} lane {at}");
                }
            }
        });
    }
}

#[test]
fn controllers_that_do_not_fit_are_refused() {
    assert!(
        LaneLaw::new(
            &controller(13, 6, Inversion::Auto, 1e8, 0.1),
            ConditionMode::Exact
        )
        .is_none()
    );
    assert!(
        LaneLaw::new(
            &controller(12, 6, Inversion::Auto, 1e8, 0.1),
            ConditionMode::Exact
        )
        .is_some()
    );
}

/// ns per lane of `solve` at `W = 8` under AVX2 + FMA (run with `--release --ignored
/// --nocapture`); prints, asserts nothing.
#[test]
#[ignore]
fn timing() {
    #[cfg(target_arch = "x86_64")]
    {
        if !(is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")) {
            return;
        }
        #[target_feature(enable = "avx2,fma")]
        fn repeat(
            law: &LaneLaw,
            j: &[Jacobian<8>],
            rate: &[[Pack<8>; MAX_K]],
            want: bool,
            calls: usize,
        ) -> f64 {
            let mut u = [Pack::zero(); MAX_M];
            let mut scratch = Scratch::new();
            let mut sum = 0.0;
            for i in 0..calls {
                let n = i % j.len();
                let cond = law.solve(
                    std::hint::black_box(&j[n]),
                    std::hint::black_box(&rate[n]),
                    want,
                    &mut u,
                    &mut scratch,
                );
                sum += u[0].0[0] + cond.0[7];
            }
            sum
        }
        let cases = [
            ("8×6 pinv", 8, 6, Inversion::PseudoInverse, 1e8, 0.0),
            ("8×6 auto", 8, 6, Inversion::Auto, 1e8, 0.05),
            ("8×6 dls", 8, 6, Inversion::DampedLeastSquares, 1e8, 0.05),
            ("6×6 exact", 6, 6, Inversion::Exact, 1e8, 0.0),
            ("6×6 auto", 6, 6, Inversion::Auto, 1e8, 0.05),
            ("12×6 pinv", 12, 6, Inversion::PseudoInverse, 1e8, 0.0),
            ("3×6 pinv", 3, 6, Inversion::PseudoInverse, 1e8, 0.0),
        ];
        for (name, k, m, inversion, max_c, mu) in cases {
            let c = controller(k, m, inversion, max_c, mu);
            let lanes: Vec<_> = (0..64)
                .map(|s| (conditioned(k, m, 10.0 + s as f64, s), rate_of(k, s)))
                .collect();
            let packs: Vec<_> = lanes.chunks(8).map(pack::<8>).collect();
            let (j, rate): (Vec<_>, Vec<_>) = packs.into_iter().unzip();
            for mode in [ConditionMode::Exact, ConditionMode::Bound] {
                let law = LaneLaw::new(&c, mode).unwrap();
                for want in [false, true] {
                    if !want && mode == ConditionMode::Bound {
                        continue;
                    }
                    // The fastest of 40 runs of 2000 calls: the machine is shared.
                    let calls = 2000;
                    let mut best = f64::INFINITY;
                    let mut s = 0.0;
                    for _ in 0..40 {
                        let t = std::time::Instant::now();
                        // SAFETY: the CPU has AVX2 and FMA (checked above).
                        s += unsafe { repeat(&law, &j, &rate, want, calls) };
                        best = best.min(t.elapsed().as_nanos() as f64);
                    }
                    let ns = best / (calls * 8) as f64;
                    let cond = if want {
                        format!("{mode:?} cond")
                    } else {
                        "no cond".into()
                    };
                    eprintln!("{name:>10} {cond:>12}: {ns:6.1} ns per lane ({s:.1e})");
                }
            }
        }
    }
}
