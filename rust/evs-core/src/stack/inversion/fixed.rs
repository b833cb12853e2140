//! The law `u = J⁽⁻¹⁾ K (s* − s)` (eqs. 13, 15) in fixed-size arrays, for the batch: `J` of
//! `k × m` with `m ≤ k ≤ MAX_FEATURES` and `m ≤ 6`, copied into `[[f64; K]; M]` (const `M`
//! and a size class `K ∈ {4, 8, 12}` of `k`, its rows beyond `k` zero, so the loops have fixed
//! trip counts), factored `J = Q R` by Householder QR and solved
//! as `R u = (Qᵀ ṡ*)[..m]`: the least-squares `J⁺ ṡ*` of a full-rank tall `J`, and `J⁻¹ ṡ*`
//! of a square one.
//!
//! The inversion policy is [`StackController::control_into`]'s, decided on `cond J = cond R`:
//! - where the loop records `cond J` (a sample), it is `σ_max / σ_min` of `R` by one-sided
//!   (Hestenes) Jacobi, which finds the singular values to high relative accuracy; it agrees
//!   with the reference's SVD to round-off (`~ 1e-15 cond J` relative), so `Auto` decides as
//!   the reference except where `cond J` is within round-off of `max_condition`;
//! - at the RK4 stages (no `cond J` recorded), the certified bound `‖R‖_F ‖R⁻¹‖_F ≥ cond J`
//!   decides, as in the reference.
//!
//! Whatever this path cannot decide (a rank-deficient or non-finite `R`, `cond J` beyond the
//! fast limit, an undecided bound) is handed to [`StackController::control_into`] itself, so
//! the policy's semantics are the reference's.

use super::{FAST_PINV_LIMIT, Inversion, LawScratch, MAX_INPUTS, StackController, certified};
use crate::stack::law::Interaction;
use nalgebra::{DMatrix, DVector};

/// The most features this path takes.
pub(crate) const MAX_FEATURES: usize = 12;

/// Jacobi sweeps before giving up (a `6 × 6` `R` converges in well under 10).
const JACOBI_SWEEPS: usize = 40;

/// Whether this path evaluates `controller`'s law: `m ≤ k ≤ MAX_FEATURES`, `m ≤ 6`, the
/// proportional law with a constant gain on the current `J`, no barrier, and an inversion
/// other than damped least squares (which always needs the full SVD).
pub(crate) fn fits(c: &StackController) -> bool {
    let (k, m) = (c.features(), c.inputs());
    (1..=6).contains(&m)
        && m <= k
        && k <= MAX_FEATURES
        && c.interaction == Interaction::Current
        && c.adaptive.is_none()
        && c.barrier.is_none()
        && c.feature_map.is_none()
        && c.desired_j.is_none()
        && c.inversion != Inversion::DampedLeastSquares
}

/// [`StackController::control_into`] for a controller that [`fits`]: `u` and `cond J` (NaN
/// unless `want_condition`).
pub(crate) fn control_into(
    c: &StackController,
    j: &DMatrix<f64>,
    s: &DVector<f64>,
    want_condition: bool,
    ws: &mut LawScratch,
    u: &mut DVector<f64>,
) -> f64 {
    debug_assert!(fits(c));
    // Size classes of k (rows padded with zeros, which change no sum) times each m.
    macro_rules! by_inputs {
        ($k:expr) => {
            match c.inputs() {
                1 => solve::<$k, 1>(c, j, s, want_condition, ws, u),
                2 => solve::<$k, 2>(c, j, s, want_condition, ws, u),
                3 => solve::<$k, 3>(c, j, s, want_condition, ws, u),
                4 => solve::<$k, 4>(c, j, s, want_condition, ws, u),
                5 => solve::<$k, 5>(c, j, s, want_condition, ws, u),
                6 => solve::<$k, 6>(c, j, s, want_condition, ws, u),
                _ => None,
            }
        };
    }
    let solved = match c.features() {
        0..=4 => by_inputs!(4),
        5..=8 => by_inputs!(8),
        _ => by_inputs!(MAX_FEATURES),
    };
    solved.unwrap_or_else(|| c.control_into(j, s, want_condition, ws, u))
}

/// The law by QR in fixed arrays; `None` where [`StackController::control_into`] decides.
#[inline(always)]
fn solve<const K: usize, const M: usize>(
    c: &StackController,
    j: &DMatrix<f64>,
    s: &DVector<f64>,
    want_condition: bool,
    ws: &mut LawScratch,
    u: &mut DVector<f64>,
) -> Option<f64> {
    let k = c.features();
    if M > K || k > K || j.shape() != (k, M) || s.len() != k || u.len() != M {
        return None;
    }
    // J by columns; non-finite entries are left to the reference (NaN inputs).
    let mut a = [[0.0; K]; M];
    for (col, src) in a.iter_mut().zip(j.as_slice().chunks_exact(k)) {
        col[..k].copy_from_slice(src);
    }
    if !a.iter().flatten().chain(s.iter()).all(|x| x.is_finite()) {
        return None;
    }
    // ṡ* = K (s* − s), as the reference law computes it; the padding rows stay 0.
    let mut rate = [0.0; K];
    let mut diff = [0.0; MAX_FEATURES];
    for (d, (star, s)) in diff.iter_mut().zip(c.desired.iter().zip(s.iter())) {
        *d = star - s;
    }
    c.gain_times(&diff[..k], &mut rate[..k]);
    let tau = householder::<K, M>(&mut a)?;
    let limit = match c.inversion {
        Inversion::Exact => f64::INFINITY,
        Inversion::Auto if k == M => c.max_condition,
        Inversion::Auto => c.max_condition.min(FAST_PINV_LIMIT),
        _ => FAST_PINV_LIMIT,
    };
    let cond = if want_condition {
        let cond = jacobi_condition(&a, &mut ws.singular_basis)?;
        if c.inversion != Inversion::Exact && !(cond <= limit) {
            return None;
        }
        cond
    } else {
        if c.inversion != Inversion::Exact && !certified(condition_bound(&a), limit) {
            return None;
        }
        f64::NAN
    };
    // Qᵀ ṡ*, then R u = (Qᵀ ṡ*)[..m].
    for (i, t) in tau.iter().enumerate() {
        let v = &a[i];
        let w = rate[i] + (i + 1..K).map(|r| v[r] * rate[r]).sum::<f64>();
        let tw = t * w;
        rate[i] -= tw;
        for r in i + 1..K {
            rate[r] -= tw * v[r];
        }
    }
    for i in (0..M).rev() {
        let sum = (i + 1..M).map(|c| a[c][i] * rate[c]).sum::<f64>();
        rate[i] = (rate[i] - sum) / a[i][i];
    }
    u.as_mut_slice().copy_from_slice(&rate[..M]);
    Some(cond)
}

/// Householder QR of the `k × M` matrix `a` in place (LAPACK's `geqr2` layout: `R` on and
/// above the diagonal, the reflectors' tails below it, their leading 1 implicit), returning
/// the reflectors' `τ`. `None` if `R` has a zero or non-finite diagonal entry.
#[inline(always)]
fn householder<const K: usize, const M: usize>(a: &mut [[f64; K]; M]) -> Option<[f64; M]> {
    let mut tau = [0.0; M];
    for j in 0..M {
        let (done, rest) = a.split_at_mut(j + 1);
        let col = &mut done[j];
        let alpha = col[j];
        let tail2 = (j + 1..K).map(|r| col[r] * col[r]).sum::<f64>();
        if tail2 != 0.0 {
            // H = I − τ v vᵀ with v = (1, x_tail / (α − β)), β = −sign(α) ‖x‖.
            let beta = -alpha.signum() * (alpha * alpha + tail2).sqrt();
            tau[j] = (beta - alpha) / beta;
            let scale = 1.0 / (alpha - beta);
            col[j + 1..].iter_mut().for_each(|x| *x *= scale);
            col[j] = beta;
            for c in rest.iter_mut() {
                let w = c[j] + (j + 1..K).map(|r| col[r] * c[r]).sum::<f64>();
                let tw = tau[j] * w;
                c[j] -= tw;
                for r in j + 1..K {
                    c[r] -= tw * col[r];
                }
            }
        }
        if !(col[j] != 0.0 && col[j].is_finite()) {
            return None;
        }
    }
    Some(tau)
}

/// `R` (the upper triangle of `a`) as an `M × M` array of columns.
#[inline(always)]
fn triangle<const K: usize, const M: usize>(a: &[[f64; K]; M]) -> [[f64; M]; M] {
    let mut r = [[0.0; M]; M];
    for (j, col) in r.iter_mut().enumerate() {
        col[..=j].copy_from_slice(&a[j][..=j]);
    }
    r
}

/// `‖R‖_F ‖R⁻¹‖_F ≥ cond R`, within a factor `M` of it; `R⁻¹` column by column by back
/// substitution of `R x = e_j`.
#[inline(always)]
fn condition_bound<const K: usize, const M: usize>(a: &[[f64; K]; M]) -> f64 {
    let r = triangle(a);
    let r_norm2 = r.iter().flatten().map(|x| x * x).sum::<f64>();
    let mut inv_diag = [0.0; M];
    for (i, d) in inv_diag.iter_mut().enumerate() {
        *d = 1.0 / r[i][i];
    }
    let mut inv_norm2 = 0.0;
    for j in 0..M {
        let mut x = [0.0; M];
        x[j] = inv_diag[j];
        for i in (0..j).rev() {
            let sum = (i + 1..=j).fold(0.0, |acc, l| acc + r[l][i] * x[l]);
            x[i] = -sum * inv_diag[i];
        }
        inv_norm2 += x.iter().map(|x| x * x).sum::<f64>();
    }
    (r_norm2 * inv_norm2).sqrt()
}

/// `cond R = σ_max / σ_min` by one-sided (Hestenes) Jacobi on `W = R V`: plane rotations of
/// `W`'s columns (and of `V`'s) make every pair orthogonal (`(w_pᵀ w_q)² ≤ ε² ‖w_p‖² ‖w_q‖²`);
/// the singular values are then the column norms of `W`, each to a few ulps relative.
/// `V` is orthonormal: the last call's right singular vectors (re-orthonormalised by modified
/// Gram–Schmidt), kept in `basis`, or `I`. Along a trajectory `R` changes little between
/// samples, so `R V` is nearly orthogonal already and two or three sweeps converge.
/// `None` if the sweeps do not converge.
#[inline(always)]
fn jacobi_condition<const K: usize, const M: usize>(
    a: &[[f64; K]; M],
    basis: &mut Option<[[f64; MAX_INPUTS]; MAX_INPUTS]>,
) -> Option<f64> {
    let dot = |x: &[f64; M], y: &[f64; M]| x.iter().zip(y).map(|(x, y)| x * y).sum::<f64>();
    let r = triangle(a);
    let mut v = [[0.0; M]; M];
    match basis {
        Some(b) => {
            for (vc, bc) in v.iter_mut().zip(b.iter()) {
                vc.copy_from_slice(&bc[..M]);
            }
            for j in 0..M {
                let (done, rest) = v.split_at_mut(j);
                let col = &mut rest[0];
                for d in done.iter() {
                    let p = dot(d, col);
                    col.iter_mut().zip(d).for_each(|(x, d)| *x -= p * d);
                }
                let n = dot(col, col).sqrt();
                col.iter_mut().for_each(|x| *x /= n);
            }
        }
        None => (0..M).for_each(|j| v[j][j] = 1.0),
    }
    // W = R V, column j = Σ_l R[:, l] v_j[l] (R upper triangular).
    let mut w = [[0.0; M]; M];
    for (wc, vc) in w.iter_mut().zip(&v) {
        for (l, rc) in r.iter().enumerate() {
            for i in 0..=l {
                wc[i] += rc[i] * vc[l];
            }
        }
    }
    if !w
        .iter()
        .flatten()
        .chain(v.iter().flatten())
        .all(|x| x.is_finite())
    {
        *basis = None;
        return None;
    }
    let mut norm2 = [0.0; M];
    let mut converged = false;
    for _ in 0..JACOBI_SWEEPS {
        for (n, col) in norm2.iter_mut().zip(&w) {
            *n = dot(col, col);
        }
        let mut rotated = false;
        for p in 0..M {
            for q in p + 1..M {
                let (alpha, beta) = (norm2[p], norm2[q]);
                let gamma = dot(&w[p], &w[q]);
                if gamma * gamma <= f64::EPSILON * f64::EPSILON * alpha * beta {
                    continue;
                }
                rotated = true;
                // The rotation that zeroes w_pᵀ w_q: t = tan θ, the smaller root of
                // t² + 2ζ t − 1 = 0 with ζ = (β − α) / 2γ; then ‖w_p‖² −= t γ, ‖w_q‖² += t γ.
                let zeta = (beta - alpha) / (2.0 * gamma);
                let t = if zeta.abs() > 1e8 {
                    // √(1 + ζ²) = |ζ| to rounding.
                    0.5 / zeta
                } else {
                    zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt())
                };
                // 1 + t² rounds to 1 below t² = ε/2: cos θ = 1 exactly.
                let cs = if t * t < 0.5 * f64::EPSILON {
                    1.0
                } else {
                    1.0 / (1.0 + t * t).sqrt()
                };
                let sn = cs * t;
                for m in [&mut w, &mut v] {
                    let (lo, hi) = m.split_at_mut(q);
                    for (x, y) in lo[p].iter_mut().zip(hi[0].iter_mut()) {
                        let (xp, xq) = (*x, *y);
                        *x = cs * xp - sn * xq;
                        *y = sn * xp + cs * xq;
                    }
                }
                norm2[p] = alpha - t * gamma;
                norm2[q] = beta + t * gamma;
            }
        }
        if !rotated {
            converged = true;
            break;
        }
    }
    if !converged {
        *basis = None;
        return None;
    }
    let mut b = [[0.0; MAX_INPUTS]; MAX_INPUTS];
    for (bc, vc) in b.iter_mut().zip(&v) {
        bc[..M].copy_from_slice(vc);
    }
    *basis = Some(b);
    let (mut max, mut min) = (f64::NEG_INFINITY, f64::INFINITY);
    for col in &w {
        let sigma = dot(col, col).sqrt();
        max = max.max(sigma);
        min = min.min(sigma);
    }
    let cond = if min > 0.0 { max / min } else { f64::INFINITY };
    (!cond.is_nan()).then_some(cond)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stack::condition_number;
    use crate::stack::fixtures::uniform;

    #[test]
    fn jacobi_condition_is_the_svds() {
        let mut r = uniform(41);
        let mut warm_basis = None;
        for trial in 0..200 {
            let (k, m) = (6 + trial % 7, 6);
            // Columns of decaying scale: cond from ~1 to ~1e6.
            let decay = 10f64.powf(-((trial % 7) as f64));
            let j = DMatrix::from_fn(k, m, |_, c| {
                (r() - 0.5) * decay.powf(c as f64 / (m - 1) as f64)
            });
            let mut a = [[0.0; MAX_FEATURES]; 6];
            for (col, src) in a.iter_mut().zip(j.as_slice().chunks_exact(k)) {
                col[..k].copy_from_slice(src);
            }
            householder(&mut a).unwrap();
            // Cold, then warm-started from a basis of another matrix.
            let mut basis = None;
            let (ours, svd) = (
                jacobi_condition(&a, &mut basis).unwrap(),
                condition_number(&j),
            );
            assert!(basis.is_some());
            let warm = jacobi_condition(&a, &mut warm_basis).unwrap();
            assert!(
                (warm - svd).abs() <= 1e-12 * svd,
                "trial {trial}: warm {warm} vs {svd}"
            );
            assert!(
                (ours - svd).abs() <= 1e-12 * svd,
                "trial {trial}: {ours} vs {svd}"
            );
            assert!(condition_bound(&a) >= ours * (1.0 - 1e-12));
        }
    }
}
