//! Allocation-free dense linear algebra at the law's sizes: `J` is `k × m` with `m ≤ 6` inputs
//! (the twist dimension of `SE(3)`), so every square problem the law meets is `n × n` with
//! `n = min(k, m) ≤ 6`. Square kernels dispatch on `n` to nalgebra's statically sized LU and
//! SVD (stack-allocated, the same generic code as on a `DMatrix`); a tall or wide `J` is first
//! reduced to its `n × n` triangular factor `R` by Householder QR in a caller-owned buffer.
//!
//! Matrices are column-major slices, like nalgebra's storage.

use nalgebra::{SMatrix, SVD};

/// The most inputs of any robot: `dim se(3)`.
pub(crate) const MAX_INPUTS: usize = 6;

/// Iteration cap of the SVD; a finite `J` of this size converges in far fewer.
pub(crate) const SVD_MAX_ITERATIONS: usize = 10_000;

/// `2^−e` for the binary exponent `e` of `x` (so that `|x| · it` is in `[1, 2)` for a normal
/// `x`), kept within the normal range (`2^1023` for zeros and subnormals, `2^−1022` for
/// `|x| ≥ 2^1023` and non-finite `x`): a scale factor that multiplies exactly. The
/// factorizations below scale their problem by it, taken of the matrix's largest entry
/// (`A x = b` becomes `2^−e A x = 2^−e b`: the same `x`), so that their squares stay in the
/// double range whatever the matrix's scale; every operation of theirs scales exactly with a
/// power of two, so the bits are those of the unscaled arithmetic wherever both stayed in
/// range. Exact operations on the bits (`abs`, `min`, an integer subtraction), the same on
/// every instruction set.
#[inline(always)]
pub(crate) fn inverse_binade(x: f64) -> f64 {
    // `|x|` clamped to 2^1022 (`f64::min` takes it for NaN too), so that its biased exponent
    // `b` is at most 2045 and `(2046 − b) << 52` a plain subtraction: four vector operations
    // under AVX2, against nine for the saturating form (no 64-bit integer max there).
    const EXPONENT: u64 = 0x7ff << 52;
    let clamped = x.abs().min(f64::from_bits(2045 << 52));
    f64::from_bits((2046 << 52) - (clamped.to_bits() & EXPONENT))
}

/// The power of two a law's problem is scaled by, of its matrix's largest `|entry|`:
/// [`inverse_binade`], or 1 for a zero matrix (its solution needs no scaling, and its
/// right-hand side must not be multiplied by `2^1023`).
pub(crate) fn problem_scale(largest: f64) -> f64 {
    if largest == 0.0 {
        1.0
    } else {
        inverse_binade(largest)
    }
}

/// [`problem_scale`] of `a`.
fn scale_of(a: &[f64]) -> f64 {
    problem_scale(a.iter().fold(0.0, |m, x| x.abs().max(m)))
}

/// `σ_max / σ_min`, `∞` if `σ_min = 0`.
pub(crate) fn condition_from(sv: &[f64]) -> f64 {
    let max = sv.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let min = sv.iter().copied().fold(f64::INFINITY, f64::min);
    if min > 0.0 { max / min } else { f64::INFINITY }
}

/// `cond(A)` of the `n × n` matrix `a` (`1 ≤ n ≤ 6`), by nalgebra's SVD of a statically sized
/// copy, padded with one zero row for `n = 2, 3`. The padding keeps nalgebra off its
/// closed-form `Matrix2` / `Matrix3` special cases (the 3 × 3 one goes through `AᵀA` and
/// loses half the digits), so this runs the general bidiagonal SVD a `DMatrix` runs: the
/// same singular values, bit for bit (`tests::square_condition_is_the_dynamic_svds`). `None`
/// if `n` is out of range or the SVD does not converge.
pub(crate) fn condition_square(a: &[f64], n: usize) -> Option<f64> {
    macro_rules! padded {
        ($n:literal, $rows:literal) => {{
            let m =
                SMatrix::<f64, $rows, $n>::from_fn(|i, j| if i < $n { a[i + $n * j] } else { 0.0 });
            SVD::try_new(m, false, false, f64::EPSILON, SVD_MAX_ITERATIONS)
                .map(|svd| condition_from(svd.singular_values.as_slice()))
        }};
    }
    // Only 2 × 2 and 3 × 3 have special cases; the other sizes run the general SVD as they are.
    match n {
        1 => padded!(1, 1),
        2 => padded!(2, 3),
        3 => padded!(3, 4),
        4 => padded!(4, 4),
        5 => padded!(5, 5),
        6 => padded!(6, 6),
        _ => None,
    }
}

/// `A x = b` for the `n × n` matrix `a` by LU with partial pivoting (nalgebra's algorithm:
/// the first largest pivot of the column, multipliers by the pivot's reciprocal), on the stack.
/// `None` if `A` is singular (an exact zero pivot) or `n` is out of range. With `bound`, also
/// `‖A‖_F ‖A⁻¹‖_F`, an upper bound of `cond(A)` within a factor `n` of it
/// (`‖A‖₂ ≤ ‖A‖_F ≤ √n ‖A‖₂`); NaN otherwise. It factors `2^−e A` and solves
/// `2^−e A x = 2^−e b` ([`inverse_binade`]), so that the bound's squares stay in range.
pub(crate) fn lu_solve(a: &[f64], n: usize, b: &[f64], x: &mut [f64], bound: bool) -> Option<f64> {
    match n {
        1 => lu_solve_n::<1>(a, b, x, bound),
        2 => lu_solve_n::<2>(a, b, x, bound),
        3 => lu_solve_n::<3>(a, b, x, bound),
        4 => lu_solve_n::<4>(a, b, x, bound),
        5 => lu_solve_n::<5>(a, b, x, bound),
        6 => lu_solve_n::<6>(a, b, x, bound),
        _ => None,
    }
}

fn lu_solve_n<const N: usize>(a: &[f64], b: &[f64], x: &mut [f64], bound: bool) -> Option<f64> {
    // lu[c][r]: column-major, L's multipliers below the diagonal, U on and above; of
    // 2^−e A, and 2^−e A x = 2^−e b solved.
    let scale = scale_of(&a[..N * N]);
    let mut lu = [[0.0; N]; N];
    for (c, col) in lu.iter_mut().enumerate() {
        col.iter_mut()
            .zip(&a[N * c..N * (c + 1)])
            .for_each(|(x, v)| *x = v * scale);
    }
    let norm = if bound {
        frobenius(lu.as_flattened())
    } else {
        f64::NAN
    };
    let mut swaps = [0usize; N];
    for i in 0..N {
        let mut piv = i;
        for (r, x) in lu[i].iter().enumerate().skip(i + 1) {
            if x.abs() > lu[i][piv].abs() {
                piv = r;
            }
        }
        swaps[i] = piv;
        let diag = lu[i][piv];
        if diag == 0.0 {
            return None;
        }
        if piv != i {
            lu.iter_mut().for_each(|col| col.swap(i, piv));
        }
        let inv = 1.0 / diag;
        lu[i][i + 1..].iter_mut().for_each(|x| *x *= inv);
        let (done, rest) = lu.split_at_mut(i + 1);
        let multipliers = &done[i][i + 1..];
        for col in rest {
            let p = col[i];
            col[i + 1..]
                .iter_mut()
                .zip(multipliers)
                .for_each(|(x, l)| *x -= p * l);
        }
    }
    let solve = |v: &mut [f64; N]| {
        for (i, &p) in swaps.iter().enumerate() {
            v.swap(i, p);
        }
        for i in 0..N {
            let vi = v[i];
            for r in i + 1..N {
                v[r] -= vi * lu[i][r];
            }
        }
        for i in (0..N).rev() {
            v[i] /= lu[i][i];
            let vi = v[i];
            for r in 0..i {
                v[r] -= vi * lu[i][r];
            }
        }
    };
    let mut v = [0.0; N];
    v.iter_mut().zip(&b[..N]).for_each(|(v, b)| *v = b * scale);
    solve(&mut v);
    x[..N].copy_from_slice(&v);
    if !bound {
        return Some(f64::NAN);
    }
    let mut inv2 = 0.0;
    for j in 0..N {
        let mut e = [0.0; N];
        e[j] = 1.0;
        solve(&mut e);
        inv2 += e.iter().map(|x| x * x).sum::<f64>();
    }
    Some((norm.powi(2) * inv2).sqrt())
}

fn frobenius(a: &[f64]) -> f64 {
    a.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// A Householder QR `2^−e A = Q R` of a `rows × cols` matrix (`rows ≥ cols`, `cols ≤ 6`) held
/// in a caller's buffer, LAPACK's `geqr2` layout: `R` on and above the diagonal, the
/// reflectors' tails below it (their leading 1 implicit), the scalars in `tau`. The power of
/// two `2^−e` ([`inverse_binade`] of the largest entry) keeps the column norms' squares in
/// range at any scale of `A`; the solves scale their right-hand side by it too.
pub(crate) struct Qr<'a> {
    a: &'a mut [f64],
    rows: usize,
    cols: usize,
    tau: [f64; MAX_INPUTS],
    /// `2^−e`.
    scale: f64,
}

impl<'a> Qr<'a> {
    /// Factors `2^−e a` in place. `None` if `cols` is out of range or `R` has a zero diagonal
    /// entry (rank-deficient) or a non-finite one.
    pub(crate) fn new(a: &'a mut [f64], rows: usize, cols: usize) -> Option<Qr<'a>> {
        if cols == 0 || cols > MAX_INPUTS || rows < cols || a.len() < rows * cols {
            return None;
        }
        let a_used = &mut a[..rows * cols];
        let scale = scale_of(a_used);
        a_used.iter_mut().for_each(|x| *x *= scale);
        let mut tau = [0.0; MAX_INPUTS];
        for j in 0..cols {
            let (col, rest) = a[j * rows..rows * cols].split_at_mut(rows);
            let alpha = col[j];
            let tail2 = col[j + 1..].iter().map(|x| x * x).sum::<f64>();
            if tail2 == 0.0 {
                // Already triangular in this column: H = I.
                tau[j] = 0.0;
            } else {
                // The largest entry is scaled to about 1: no need for hypot's overflow guard
                // (an overflow, from a non-finite entry, shows as a non-finite R, refused
                // below).
                let beta = -alpha.signum() * (alpha * alpha + tail2).sqrt();
                tau[j] = (beta - alpha) / beta;
                let scale = 1.0 / (alpha - beta);
                col[j + 1..].iter_mut().for_each(|v| *v *= scale);
                col[j] = beta;
                // H = I − τ v vᵀ on the remaining columns.
                for c in rest.chunks_exact_mut(rows) {
                    let w = c[j]
                        + col[j + 1..]
                            .iter()
                            .zip(&c[j + 1..])
                            .map(|(v, x)| v * x)
                            .sum::<f64>();
                    let tw = tau[j] * w;
                    c[j] -= tw;
                    c[j + 1..]
                        .iter_mut()
                        .zip(&col[j + 1..])
                        .for_each(|(x, v)| *x -= tw * v);
                }
            }
            if !(col[j] != 0.0 && col[j].is_finite()) {
                return None;
            }
        }
        Some(Qr {
            a,
            rows,
            cols,
            tau,
            scale,
        })
    }

    #[inline(always)]
    fn reflect(&self, j: usize, b: &mut [f64]) {
        let v = &self.a[j * self.rows + j + 1..(j + 1) * self.rows];
        let w = b[j] + v.iter().zip(&b[j + 1..]).map(|(v, x)| v * x).sum::<f64>();
        let tw = self.tau[j] * w;
        b[j] -= tw;
        b[j + 1..self.rows]
            .iter_mut()
            .zip(v)
            .for_each(|(x, v)| *x -= tw * v);
    }

    /// `b ← Qᵀ b` (`b` of length `rows`).
    pub(crate) fn apply_qt(&self, b: &mut [f64]) {
        (0..self.cols).for_each(|j| self.reflect(j, b));
    }

    /// `b ← Q b` (`b` of length `rows`).
    pub(crate) fn apply_q(&self, b: &mut [f64]) {
        (0..self.cols).rev().for_each(|j| self.reflect(j, b));
    }

    fn r(&self, i: usize, j: usize) -> f64 {
        self.a[i + self.rows * j]
    }

    /// `R x = 2^−e b` in place on the first `cols` entries of `b` (`A = Q 2^e R`).
    pub(crate) fn solve_r(&self, b: &mut [f64]) {
        b[..self.cols].iter_mut().for_each(|x| *x *= self.scale);
        for i in (0..self.cols).rev() {
            let sum = (i + 1..self.cols).map(|j| self.r(i, j) * b[j]).sum::<f64>();
            b[i] = (b[i] - sum) / self.r(i, i);
        }
    }

    /// `Rᵀ y = 2^−e b` in place on the first `cols` entries of `b`.
    pub(crate) fn solve_rt(&self, b: &mut [f64]) {
        b[..self.cols].iter_mut().for_each(|x| *x *= self.scale);
        for i in 0..self.cols {
            let sum = (0..i).map(|j| self.r(j, i) * b[j]).sum::<f64>();
            b[i] = (b[i] - sum) / self.r(i, i);
        }
    }

    /// `R` (of `2^−e A`: the same `cond`) as a dense `cols × cols` column-major matrix (zeros
    /// below the diagonal).
    pub(crate) fn r_dense(&self, out: &mut [f64]) {
        let n = self.cols;
        for j in 0..n {
            for i in 0..n {
                out[i + n * j] = if i <= j { self.r(i, j) } else { 0.0 };
            }
        }
    }

    /// `‖R‖_F ‖R⁻¹‖_F ≥ cond(R) = cond(A)`, within a factor `cols` of it.
    pub(crate) fn condition_bound(&self) -> f64 {
        let n = self.cols;
        // R by columns on the stack; column j of R⁻¹ by back substitution of R x = e_j
        // (x_i = 0 below row j).
        let mut r = [[0.0; MAX_INPUTS]; MAX_INPUTS];
        let mut r_norm2 = 0.0;
        for (j, col) in r.iter_mut().enumerate().take(n) {
            col[..=j].copy_from_slice(&self.a[self.rows * j..self.rows * j + j + 1]);
            r_norm2 += col[..=j].iter().map(|x| x * x).sum::<f64>();
        }
        let mut inv_norm2 = 0.0;
        for j in 0..n {
            let mut x = [0.0; MAX_INPUTS];
            x[j] = 1.0 / r[j][j];
            for i in (0..j).rev() {
                let sum = (i + 1..=j).fold(0.0, |acc, l| acc + r[l][i] * x[l]);
                x[i] = -sum / r[i][i];
            }
            inv_norm2 += x[..=j].iter().map(|x| x * x).sum::<f64>();
        }
        (r_norm2 * inv_norm2).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stack::fixtures::uniform;
    use nalgebra::{DMatrix, DVector};

    fn random(k: usize, m: usize, seed: u64) -> DMatrix<f64> {
        let mut r = uniform(seed);
        DMatrix::from_fn(k, m, |_, _| 2.0 * r() - 1.0)
    }

    /// A random `n × n` with singular values spread over `10^-decades .. 1`.
    fn conditioned(n: usize, decades: f64, seed: u64) -> DMatrix<f64> {
        let (u, v) = (random(n, n, seed).qr().q(), random(n, n, seed + 1).qr().q());
        let d = DVector::from_fn(n, |i, _| {
            10f64.powf(-decades * i as f64 / (n.max(2) - 1) as f64)
        });
        u * DMatrix::from_diagonal(&d) * v
    }

    fn dynamic_condition(j: &DMatrix<f64>) -> f64 {
        let svd = SVD::try_new(j.clone(), false, false, f64::EPSILON, SVD_MAX_ITERATIONS).unwrap();
        condition_from(svd.singular_values.as_slice())
    }

    #[test]
    fn square_condition_is_the_dynamic_svds() {
        for n in 1..=MAX_INPUTS {
            for seed in 0..40 {
                let j = conditioned(n, (seed % 9) as f64, 100 * seed);
                let (fast, slow) = (
                    condition_square(j.as_slice(), n).unwrap(),
                    dynamic_condition(&j),
                );
                assert!(
                    (fast - slow).abs() <= 1e-14 * slow,
                    "{n}×{n} seed {seed}: {fast} vs {slow}"
                );
            }
        }
        assert_eq!(condition_square(&[0.0], 1), Some(f64::INFINITY));
        assert_eq!(condition_square(&[1.0; 49], 7), None);
    }

    #[test]
    fn lu_is_the_dynamic_lu_and_bounds_the_condition() {
        for n in 1..=MAX_INPUTS {
            for seed in 0..20 {
                let j = conditioned(n, (seed % 7) as f64, 7 * seed + 3);
                let b = DVector::from_fn(n, |i, _| 0.3 * i as f64 - 0.4);
                let mut x = [0.0; MAX_INPUTS];
                let bound = lu_solve(j.as_slice(), n, b.as_slice(), &mut x, true).unwrap();
                let reference = j.clone().lu().solve(&b).unwrap();
                let err =
                    (DVector::from_column_slice(&x[..n]) - &reference).amax() / reference.amax();
                assert!(err <= 1e-12, "{n}×{n} seed {seed}: {err:e}");
                let cond = dynamic_condition(&j);
                assert!(
                    bound >= cond * (1.0 - 1e-9) && bound <= n as f64 * cond * (1.0 + 1e-9),
                    "{n}: {bound} vs {cond}"
                );
            }
        }
        assert_eq!(
            lu_solve(&[1.0, 2.0, 2.0, 4.0], 2, &[1.0, 1.0], &mut [0.0; 2], false),
            None
        );
    }

    /// Every biased exponent `b`, both signs, several mantissas (NaN and ∞ at `b = 2047`):
    /// `2^(1023 − b)` clamped to the normal range, `2^1023` for zeros and subnormals.
    #[test]
    fn inverse_binade_of_every_exponent() {
        for b in 0u64..=2047 {
            let want = f64::from_bits(2046u64.saturating_sub(b).max(1) << 52);
            for mantissa in [0, 1, 0x8_0000_0000_0000, (1 << 52) - 1] {
                for sign in [0, 1u64 << 63] {
                    let x = f64::from_bits(sign | b << 52 | mantissa);
                    let got = inverse_binade(x);
                    assert_eq!(got.to_bits(), want.to_bits(), "{x:e} (b = {b}): {got:e}");
                }
            }
        }
    }

    #[test]
    fn qr_solves_least_squares_and_keeps_the_singular_values() {
        for (k, m) in [
            (1, 1),
            (3, 1),
            (2, 2),
            (6, 2),
            (5, 3),
            (8, 6),
            (16, 6),
            (6, 6),
        ] {
            let j = random(k, m, (k * 10 + m) as u64);
            let b = DVector::from_fn(k, |i, _| 0.1 * i as f64 - 0.3);
            let mut buf = j.as_slice().to_vec();
            let qr = Qr::new(&mut buf, k, m).unwrap();
            let mut x = b.as_slice().to_vec();
            qr.apply_qt(&mut x);
            qr.solve_r(&mut x);
            let x = DVector::from_column_slice(&x[..m]);
            // Normal equations Jᵀ (J x − b) = 0.
            assert!((j.transpose() * (&j * &x - &b)).amax() < 1e-13, "{k}×{m}");
            let mut r = vec![0.0; m * m];
            qr.r_dense(&mut r);
            let (cr, cj) = (condition_square(&r, m).unwrap(), dynamic_condition(&j));
            assert!((cr - cj).abs() <= 1e-12 * cj, "{k}×{m}: {cr} vs {cj}");
            let bound = qr.condition_bound();
            assert!(
                bound >= cj * (1.0 - 1e-9) && bound <= m as f64 * cj * (1.0 + 1e-9),
                "{k}×{m}: {bound} vs {cj}"
            );
            // Q is orthogonal: Q Qᵀ b = b.
            let mut y = b.as_slice().to_vec();
            qr.apply_qt(&mut y);
            qr.apply_q(&mut y);
            assert!((DVector::from_vec(y) - &b).amax() < 1e-15);
        }
        // Wide: the least-norm solution through the QR of Jᵀ.
        let j = random(2, 5, 4);
        let b = DVector::from_vec(vec![0.4, -0.2]);
        let mut buf = j.transpose().as_slice().to_vec();
        let qr = Qr::new(&mut buf, 5, 2).unwrap();
        let mut x = vec![0.0; 5];
        x[..2].copy_from_slice(b.as_slice());
        qr.solve_rt(&mut x);
        x[2..].fill(0.0);
        qr.apply_q(&mut x);
        let x = DVector::from_vec(x);
        let pinv = crate::jacobian::pseudo_inverse(&j, 1e-12).unwrap() * &b;
        assert!((&x - pinv).amax() < 1e-14 && (&j * &x - &b).amax() < 1e-15);
        // Rank-deficient: refused, or its bound flags it.
        let mut singular = vec![1.0, 2.0, 3.0, 2.0, 4.0, 6.0];
        assert!(Qr::new(&mut singular, 3, 2).is_none_or(|qr| qr.condition_bound() > 1e12));
        assert!(Qr::new(&mut [0.0; 6], 3, 2).is_none());
    }
}
