//! `u = Ĵ⁽⁻¹⁾ ṡ*` in lanes: the reference law ([`StackController::control_into`]'s inversion
//! policies) over `Pack<W>`, every lane's bits a function of that lane's `Ĵ` and `ṡ*` alone.
//!
//! | policy | factor | solve |
//! |---|---|---|
//! | `Exact`, square `Auto` | LU with partial pivoting (row swaps by selects) | `L U u = P ṡ*` |
//! | `PseudoInverse`, non-square `Auto`, `k ≥ m` | Householder `J = Q R` | `R u = (Qᵀ ṡ*)[..m]` |
//! | the same, wide (`k < m`) | `Jᵀ = Q R` | least norm `u = Q [R⁻ᵀ ṡ*; 0]` |
//! | `DampedLeastSquares`, `μ > 0` | `[J; μ I] = Q R` | least squares of `[ṡ*; 0]` |
//!
//! The last is the contract's DLS: `min ‖J u − ṡ*‖² + μ² ‖u‖²` is the least-squares problem of
//! `[J; μ I] u ≈ [ṡ*; 0]`, whose normal equations `(JᵀJ + μ² I) u = Jᵀ ṡ*` are solved by
//! `u = Σ σᵢ/(σᵢ² + μ²) vᵢ uᵢᵀ ṡ*`.
//!
//! The LU is the reference's operation for operation (no fused multiply-add), so `Exact` and
//! a square `Auto` below `max_condition` give the reference's `u` bit for bit.
//!
//! `cond Ĵ = σ_max / σ_min` (the decision of `Auto` and of the pseudo-inverse's fast path):
//! - exact: one-sided (Hestenes) Jacobi on the columns of `Ĵ` (square) or on the rows of its
//!   triangular factor `R` (`n = min(k, m)` of them), no singular vectors; a lane whose pairs
//!   are all orthogonal to `ε` is frozen by the rotation `c = 1, s = 0` (an exact no-op), so
//!   the sweeps other lanes still need leave its bits alone;
//! - bound: `‖A‖_F ‖A⁻¹‖_F` of `A = Ĵ` (square, from the LU) or `A = R`, with
//!   `cond₂ ≤ bound ≤ n cond₂`; it certifies a decision when `bound (1 + 1e-4) ≤ limit` (the
//!   reference's margin); the lanes it leaves undecided get the exact `cond` (computed for the
//!   whole pack only if any lane is undecided).
//!
//! Lanes whose answer QR cannot give are handed, lane by lane, to the reference's SVD law
//! (`svd_law`, a `DMatrix` SVD of that lane's `Ĵ`): the pseudo-inverse with `cond Ĵ` above
//! `FAST_PINV_LIMIT` or a rank-deficient `R` (singular values would be dropped), a non-square
//! `Auto` between `FAST_PINV_LIMIT` and `max_condition`, and DLS with `μ` so small that
//! `[J; μ I]` may be worse conditioned than `FAST_PINV_LIMIT`
//! (`√(‖J‖_F² + μ²) / μ > FAST_PINV_LIMIT`), including `μ = 0` (the SVD's pseudo-inverse
//! without truncation).
//!
//! Each factorization solves the same problem multiplied by a power of two,
//! `2^−e Ĵ u = 2^−e ṡ*` (`2^−e [J; μ I]` and `2^−e [ṡ*; 0]` for DLS), `2^−e` the
//! [`inverse_binade`] of the largest entry of `Ĵ` (of `Ĵ` and `μ`; 1 for `Ĵ = 0`): `u` is the
//! same, and the squares of the column norms stay in the double range whatever the scale of
//! `Ĵ`. A power of two multiplying exactly, the bits are those of the unscaled arithmetic
//! wherever both stayed in range. The reference scales its LU, QR and SVD the same way.
//!
//! A lane with a non-finite `Ĵ` or `ṡ*` gets NaN inputs and NaN `cond`; it is replaced by
//! `Ĵ = I` (its leading block) and `ṡ* = 0` for the arithmetic, so it costs its neighbours
//! nothing.

// Matrix code: index loops over rows and columns read as the equations do.
#![allow(clippy::needless_range_loop)]

use super::pack::{Mask, Pack};
use super::{MAX_K, MAX_M};
use crate::stack::inversion::{
    ConditionMode, FAST_PINV_LIMIT, Inversion, StackController, svd_law,
};
#[cfg(doc)]
use crate::stack::small::{self, inverse_binade};
use nalgebra::{DMatrix, DVector};

/// `Ĵ`, row-major, `k × m` used.
pub(crate) type Jacobian<const W: usize> = [[Pack<W>; MAX_M]; MAX_K];

/// Rows of the damped problem `[J; μ I]`.
const AUGMENTED: usize = MAX_K + MAX_M;

/// Jacobi sweeps at most: an `n ≤ 6` factor converges in well under 10 from `V = I`.
const JACOBI_SWEEPS: usize = 30;

/// The Jacobi pairs of six columns in round-robin order: five rounds of three disjoint
/// pairs, so that consecutive rotations are independent (their latencies overlap); fewer
/// columns skip the pairs beyond them.
const PAIRS: [(usize, usize); 15] = [
    (0, 1),
    (2, 3),
    (4, 5),
    (0, 2),
    (1, 4),
    (3, 5),
    (0, 3),
    (2, 4),
    (1, 5),
    (0, 4),
    (1, 3),
    (2, 5),
    (1, 2),
    (3, 4),
    (0, 5),
];

/// Columns by rows: `a[c][r]`.
type Columns<const W: usize, const R: usize> = [[Pack<W>; R]; MAX_M];

/// The law's working arrays, kept by the caller across calls so that no call zeroes or
/// copies them whole: every use writes the entries it reads before reading them, so what an
/// earlier call left there never reaches a result (`tests.rs` runs the law on arrays filled
/// with NaN and with ±1e300 and compares the bits).
#[derive(Clone)]
pub(crate) struct Scratch<const W: usize> {
    /// `J` or `Jᵀ` by columns, then its QR.
    a: Columns<W, MAX_K>,
    /// The right-hand side, then the solution, of the QR.
    x: [Pack<W>; MAX_K],
    /// `[J; μ I]` by columns, then its QR.
    augmented: Columns<W, AUGMENTED>,
    /// `[ṡ*; 0]`, then the solution of the damped problem.
    augmented_x: [Pack<W>; AUGMENTED],
    /// The reflectors' scalars of the last QR.
    tau: [Pack<W>; MAX_M],
    /// `L` and `U` of the LU, row-major.
    lu: [[Pack<W>; MAX_M]; MAX_M],
    /// The LU's solution.
    lu_x: [Pack<W>; MAX_M],
    /// The columns the Jacobi rotates.
    jacobi: [[Pack<W>; MAX_M]; MAX_M],
    /// The column of a triangular inverse that the cheap bound computes.
    inverse_column: [Pack<W>; MAX_M],
    /// The reciprocals of a triangular factor's diagonal.
    inverse_diagonal: [Pack<W>; MAX_M],
}

impl<const W: usize> Scratch<W> {
    pub(crate) fn new() -> Self {
        Self::filled(0.0)
    }

    /// Every entry `x` (the tests poison it with NaN and ±1e300).
    pub(crate) fn filled(x: f64) -> Self {
        let v = Pack::splat(x);
        Scratch {
            a: [[v; MAX_K]; MAX_M],
            x: [v; MAX_K],
            augmented: [[v; AUGMENTED]; MAX_M],
            augmented_x: [v; AUGMENTED],
            tau: [v; MAX_M],
            lu: [[v; MAX_M]; MAX_M],
            lu_x: [v; MAX_M],
            jacobi: [[v; MAX_M]; MAX_M],
            inverse_column: [v; MAX_M],
            inverse_diagonal: [v; MAX_M],
        }
    }
}

/// One controller's inversion policy, for [`LaneLaw::solve`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LaneLaw {
    k: usize,
    m: usize,
    inversion: Inversion,
    max_condition: f64,
    damping: f64,
    condition: ConditionMode,
}

/// How a lane's `u` is obtained after the decision.
#[derive(Clone, Copy)]
struct Lanes<const W: usize> {
    /// The damped problem `[J; μ I]` in lanes.
    damped: Mask<W>,
    /// The reference's SVD law, lane by lane.
    reference: Mask<W>,
}

impl LaneLaw {
    /// The law of `controller`; `None` where it does not fit: `k > MAX_K`, `m > MAX_M`, an
    /// empty `Ĵ`, or a barrier (its correction, and its feature map's rate, are not a plain
    /// inversion). The interaction (`Ĵ`) and the gain (`ṡ*`) are the caller's.
    pub(crate) fn new(controller: &StackController, condition: ConditionMode) -> Option<LaneLaw> {
        let (k, m) = (controller.features(), controller.inputs());
        if !(1..=MAX_K).contains(&k) || !(1..=MAX_M).contains(&m) || controller.barrier().is_some()
        {
            return None;
        }
        Some(LaneLaw {
            k,
            m,
            inversion: controller.inversion(),
            max_condition: controller.max_condition(),
            damping: controller.damping(),
            condition,
        })
    }

    /// `u = Ĵ⁽⁻¹⁾ rate` lane by lane (`rate = ṡ*`, `k` entries used; `j`: `k × m` used,
    /// row-major; `u`: `m` entries written, the rest untouched); returns `cond Ĵ` per lane as
    /// the [`ConditionMode`] says (NaN where `!want_condition`, and in a lane whose `Ĵ` or
    /// `ṡ*` is not finite, whose `u` is NaN too). `scratch` holds the working arrays.
    #[inline(always)]
    pub(crate) fn solve<const W: usize>(
        &self,
        j: &Jacobian<W>,
        rate: &[Pack<W>; MAX_K],
        want_condition: bool,
        u: &mut [Pack<W>; MAX_M],
        scratch: &mut Scratch<W>,
    ) -> Pack<W> {
        let (k, m) = (self.k, self.m);
        let finite = all_finite(j, rate, k, m);
        let cond = if finite.all() {
            self.solve_finite(j, rate, want_condition, u, scratch)
        } else {
            // Non-finite lanes: Ĵ = I, ṡ* = 0 for the arithmetic, NaN results.
            let mut clean_j = *j;
            let mut clean_rate = *rate;
            for r in 0..k {
                for c in 0..m {
                    let one = Pack::splat(if r == c { 1.0 } else { 0.0 });
                    clean_j[r][c] = Pack::select(finite, j[r][c], one);
                }
                clean_rate[r] = Pack::select(finite, rate[r], Pack::zero());
            }
            let cond = self.solve_finite(&clean_j, &clean_rate, want_condition, u, scratch);
            let nan = Pack::splat(f64::NAN);
            for x in u.iter_mut().take(m) {
                *x = Pack::select(finite, *x, nan);
            }
            Pack::select(finite, cond, nan)
        };
        if want_condition {
            cond
        } else {
            Pack::splat(f64::NAN)
        }
    }

    #[inline(always)]
    fn solve_finite<const W: usize>(
        &self,
        j: &Jacobian<W>,
        rate: &[Pack<W>; MAX_K],
        want_condition: bool,
        u: &mut [Pack<W>; MAX_M],
        s: &mut Scratch<W>,
    ) -> Pack<W> {
        let square = self.k == self.m;
        let largest = self.largest_entry(j);
        let (cond, lanes) = match self.inversion {
            Inversion::Exact => (self.square(j, rate, largest, want_condition, u, s), None),
            Inversion::Auto if square => {
                let (cond, lanes) = self.square_auto(j, rate, largest, want_condition, u, s);
                (cond, Some(lanes))
            }
            Inversion::DampedLeastSquares => {
                let reference = if self.damping > 0.0 {
                    self.damped(j, rate, largest, Mask::splat(true), u, s);
                    self.damping_unsafe(j, largest)
                } else {
                    Mask::splat(true)
                };
                let cond = if want_condition {
                    self.factor_condition(j, largest, s)
                } else {
                    Pack::splat(f64::NAN)
                };
                (
                    cond,
                    Some(Lanes {
                        damped: Mask::splat(false),
                        reference,
                    }),
                )
            }
            _ => {
                let (cond, lanes) = self.least_squares(j, rate, largest, want_condition, u, s);
                (cond, Some(lanes))
            }
        };
        if let Some(lanes) = lanes {
            if lanes.damped.any() {
                self.damped(j, rate, largest, lanes.damped, u, s);
            }
            if lanes.reference.any() {
                self.reference(j, rate, want_condition, lanes.reference, u);
            }
        }
        cond
    }

    /// The largest `|x|` of `j`'s `k × m` block, lane by lane.
    #[inline(always)]
    fn largest_entry<const W: usize>(&self, j: &Jacobian<W>) -> Pack<W> {
        let mut largest = Pack::zero();
        for row in j.iter().take(self.k) {
            for x in row.iter().take(self.m) {
                largest = largest.max(x.abs());
            }
        }
        largest
    }

    /// The lanes where `[J; μ I]` is not certified to be conditioned within
    /// `FAST_PINV_LIMIT`: `cond [J; μ I] ≤ √(σ_max² + μ²) / μ ≤ √(‖J‖_F² + μ²) / μ`, of
    /// `2^−e [J; μ I]` as [`LaneLaw::damped`] factors it.
    #[inline(always)]
    fn damping_unsafe<const W: usize>(&self, j: &Jacobian<W>, largest: Pack<W>) -> Mask<W> {
        let mu = Pack::splat(self.damping);
        let scale = problem_scale(largest.max(mu));
        let mu = mu * scale;
        let mu2 = mu * mu;
        let mut norm2 = mu2;
        for row in j.iter().take(self.k) {
            for x in row.iter().take(self.m) {
                let x = *x * scale;
                norm2 = x.mul_add(x, norm2);
            }
        }
        let limit2 = Pack::splat(FAST_PINV_LIMIT * FAST_PINV_LIMIT);
        // NaN (μ = 0 and J = 0) counts as unsafe too.
        !norm2.le(limit2 * mu2)
    }

    /// `Exact`: LU, NaN `u` where a pivot is exactly zero; `cond` where asked.
    #[inline(always)]
    fn square<const W: usize>(
        &self,
        j: &Jacobian<W>,
        rate: &[Pack<W>; MAX_K],
        largest: Pack<W>,
        want_condition: bool,
        u: &mut [Pack<W>; MAX_M],
        s: &mut Scratch<W>,
    ) -> Pack<W> {
        let lu = Lu::new(j, rate, largest, self.m, &mut s.lu, &mut s.lu_x);
        lu.write(u, Mask::splat(true));
        if !want_condition {
            return Pack::splat(f64::NAN);
        }
        match self.condition {
            ConditionMode::Exact => square_condition(j, self.m, &mut s.jacobi),
            ConditionMode::Bound => lu.bound(j, &mut s.inverse_column, &mut s.inverse_diagonal),
        }
    }

    /// Square `Auto`: LU where `cond ≤ max_condition` (NaN where singular), DLS beyond.
    #[inline(always)]
    fn square_auto<const W: usize>(
        &self,
        j: &Jacobian<W>,
        rate: &[Pack<W>; MAX_K],
        largest: Pack<W>,
        want_condition: bool,
        u: &mut [Pack<W>; MAX_M],
        s: &mut Scratch<W>,
    ) -> (Pack<W>, Lanes<W>) {
        let m = self.m;
        let lu = Lu::new(j, rate, largest, m, &mut s.lu, &mut s.lu_x);
        let limit = self.max_condition;
        let (cond, within) = if want_condition && self.condition == ConditionMode::Exact {
            let cond = square_condition(j, m, &mut s.jacobi);
            (cond, cond.le(Pack::splat(limit)))
        } else {
            let bound = lu.bound(j, &mut s.inverse_column, &mut s.inverse_diagonal);
            let sure = certified_lanes(bound, limit);
            let within = if sure.all() {
                sure
            } else {
                sure | square_condition(j, m, &mut s.jacobi).le(Pack::splat(limit))
            };
            (bound, within)
        };
        lu.write(u, within);
        (cond, self.beyond(!within))
    }

    /// Lanes beyond `max_condition`: DLS in lanes, or the reference where `μ` is too small.
    #[inline(always)]
    fn beyond<const W: usize>(&self, lanes: Mask<W>) -> Lanes<W> {
        if self.damping > 0.0 {
            Lanes {
                damped: lanes,
                reference: Mask::splat(false),
            }
        } else {
            Lanes {
                damped: Mask::splat(false),
                reference: lanes,
            }
        }
    }

    /// `PseudoInverse`, non-square `Auto`: QR of `J` or `Jᵀ`, where no
    /// singular value would be dropped (`cond ≤ FAST_PINV_LIMIT`) and, for `Auto`,
    /// `cond ≤ max_condition`.
    #[inline(always)]
    fn least_squares<const W: usize>(
        &self,
        j: &Jacobian<W>,
        rate: &[Pack<W>; MAX_K],
        largest: Pack<W>,
        want_condition: bool,
        u: &mut [Pack<W>; MAX_M],
        s: &mut Scratch<W>,
    ) -> (Pack<W>, Lanes<W>) {
        let (k, m) = (self.k, self.m);
        let tall = k >= m;
        let (rows, n) = if tall { (k, m) } else { (m, k) };
        let Scratch {
            a,
            x,
            tau,
            jacobi,
            inverse_column,
            inverse_diagonal,
            ..
        } = s;
        let scale = problem_scale(largest);
        if tall {
            for (r, row) in j.iter().enumerate().take(k) {
                for c in 0..m {
                    a[c][r] = row[c] * scale;
                }
                x[r] = rate[r];
            }
        } else {
            for c in 0..k {
                for r in 0..m {
                    a[c][r] = j[c][r] * scale;
                }
            }
        }
        let deficient = qr(a, rows, n, if tall { Some(&mut *x) } else { None }, tau);
        let limit = match self.inversion {
            Inversion::Auto => self.max_condition.min(FAST_PINV_LIMIT),
            _ => FAST_PINV_LIMIT,
        };
        let full = !deficient;
        let by_jacobi = want_condition && self.condition == ConditionMode::Exact;
        let (bound, sure) = if by_jacobi {
            (Pack::splat(f64::NAN), Mask::splat(false))
        } else {
            let bound = triangle_bound(a, n, inverse_column, inverse_diagonal);
            let bound = Pack::select(full, bound, Pack::splat(f64::INFINITY));
            (bound, certified_lanes(bound, limit) & full)
        };
        // The exact cond, for all lanes if any lane needs it (NaN otherwise).
        let exact = if by_jacobi || !sure.all() {
            triangle_rows(a, n, jacobi);
            jacobi_condition(jacobi, n, n)
        } else {
            Pack::splat(f64::NAN)
        };
        let fast = sure | (full & exact.le(Pack::splat(limit)));
        // For `Auto`, the exact cond of the lanes the fast path does not take decides
        // between the SVD's pseudo-inverse and DLS.
        let lanes = if self.inversion == Inversion::Auto {
            let beyond = !fast & !exact.le(Pack::splat(self.max_condition));
            let damped = self.beyond(beyond);
            Lanes {
                damped: damped.damped,
                reference: damped.reference | (!fast & !beyond),
            }
        } else {
            Lanes {
                damped: Mask::splat(false),
                reference: !fast,
            }
        };
        if tall {
            // Qᵀ ṡ*'s leading n entries only, scaled after Qᵀ (what `ṡ*` has outside the
            // range of `Ĵ` need not fit in range scaled).
            for v in x.iter_mut().take(n) {
                *v = *v * scale;
            }
            back_substitute(a, n, x);
        } else {
            for r in 0..k {
                x[r] = rate[r] * scale;
            }
            forward_substitute_transposed(a, n, x);
            for v in x.iter_mut().take(rows).skip(n) {
                *v = Pack::zero();
            }
            apply_q(a, tau, rows, n, x);
        }
        for c in 0..m {
            u[c] = Pack::select(fast, x[c], u[c]);
        }
        (if by_jacobi { exact } else { bound }, lanes)
    }

    /// DLS (`μ > 0`) into the lanes of `lanes`: least squares of `[J; μ I] u ≈ [ṡ*; 0]`.
    #[inline(always)]
    fn damped<const W: usize>(
        &self,
        j: &Jacobian<W>,
        rate: &[Pack<W>; MAX_K],
        largest: Pack<W>,
        lanes: Mask<W>,
        u: &mut [Pack<W>; MAX_M],
        s: &mut Scratch<W>,
    ) {
        let (k, m) = (self.k, self.m);
        let rows = k + m;
        let (a, x) = (&mut s.augmented, &mut s.augmented_x);
        let mu = Pack::splat(self.damping);
        let scale = problem_scale(largest.max(mu));
        for (r, row) in j.iter().enumerate().take(k) {
            for c in 0..m {
                a[c][r] = row[c] * scale;
            }
        }
        let mu = mu * scale;
        for (c, col) in a.iter_mut().enumerate().take(m) {
            for (i, v) in col[k..rows].iter_mut().enumerate() {
                *v = if i == c { mu } else { Pack::zero() };
            }
        }
        x[..k].copy_from_slice(&rate[..k]);
        for v in &mut x[k..rows] {
            *v = Pack::zero();
        }
        qr(a, rows, m, Some(&mut *x), &mut s.tau);
        // The leading m entries of Qᵀ [ṡ*; 0], scaled after Qᵀ as in `least_squares`.
        for v in x.iter_mut().take(m) {
            *v = *v * scale;
        }
        back_substitute(a, m, x);
        for c in 0..m {
            u[c] = Pack::select(lanes, x[c], u[c]);
        }
    }

    /// `cond J` as the mode says, from the QR of `J` or `Jᵀ` (DLS, which does not factor `J`).
    #[inline(always)]
    fn factor_condition<const W: usize>(
        &self,
        j: &Jacobian<W>,
        largest: Pack<W>,
        s: &mut Scratch<W>,
    ) -> Pack<W> {
        let (k, m) = (self.k, self.m);
        let (rows, n) = if k >= m { (k, m) } else { (m, k) };
        let a = &mut s.a;
        let scale = problem_scale(largest);
        for c in 0..n {
            for r in 0..rows {
                a[c][r] = scale * if k >= m { j[r][c] } else { j[c][r] };
            }
        }
        let deficient = qr(a, rows, n, None, &mut s.tau);
        match self.condition {
            ConditionMode::Exact => {
                triangle_rows(a, n, &mut s.jacobi);
                jacobi_condition(&mut s.jacobi, n, n)
            }
            ConditionMode::Bound => {
                let bound = triangle_bound(a, n, &mut s.inverse_column, &mut s.inverse_diagonal);
                Pack::select(deficient, Pack::splat(f64::INFINITY), bound)
            }
        }
    }

    /// The reference's SVD law for the lanes of `lanes`, one `DMatrix` each.
    #[cold]
    #[inline(never)]
    fn reference<const W: usize>(
        &self,
        j: &Jacobian<W>,
        rate: &[Pack<W>; MAX_K],
        want_condition: bool,
        lanes: Mask<W>,
        u: &mut [Pack<W>; MAX_M],
    ) {
        let (k, m) = (self.k, self.m);
        for i in (0..W).filter(|&i| lanes.lane(i)) {
            let jm = DMatrix::from_fn(k, m, |r, c| j[r][c].0[i]);
            let rm = DVector::from_fn(k, |r, _| rate[r].0[i]);
            let (v, _) = svd_law(
                self.inversion,
                self.max_condition,
                self.damping,
                &jm,
                &rm,
                want_condition,
            );
            for c in 0..m {
                u[c].0[i] = v[c];
            }
        }
    }
}

/// The lanes whose `k × m` block of `j` and first `k` entries of `rate` are all finite:
/// `Σ 0 · x` is `0` exactly when every `x` is finite (`0 · ±∞` and `0 · NaN` are
/// NaN), a sum the vector units run as fused multiply-adds, with one compare at the end.
#[inline(always)]
fn all_finite<const W: usize>(
    j: &Jacobian<W>,
    rate: &[Pack<W>; MAX_K],
    k: usize,
    m: usize,
) -> Mask<W> {
    let zero = Pack::zero();
    let mut probe = zero;
    for r in 0..k {
        for c in 0..m {
            probe = j[r][c].mul_add(zero, probe);
        }
        probe = rate[r].mul_add(zero, probe);
    }
    probe.eq(zero)
}

/// [`small::problem_scale`] lane by lane: [`Pack::inverse_binade`], 1 where `largest = 0`.
#[inline(always)]
fn problem_scale<const W: usize>(largest: Pack<W>) -> Pack<W> {
    Pack::select(
        largest.eq(Pack::zero()),
        Pack::splat(1.0),
        largest.inverse_binade(),
    )
}

/// The reference's `certified` lane by lane: `bound ≤ FAST_PINV_LIMIT` and
/// `bound (1 + 1e-4) ≤ limit`.
#[inline(always)]
fn certified_lanes<const W: usize>(bound: Pack<W>, limit: f64) -> Mask<W> {
    bound.le(Pack::splat(FAST_PINV_LIMIT))
        & (bound * Pack::splat(1.0 + 1e-4)).le(Pack::splat(limit))
}

/// LU with partial pivoting of the square `2^−e Ĵ` (`n × n`), nalgebra's and the reference's
/// algorithm operation for operation (the first largest pivot, multipliers by the pivot's
/// reciprocal, no fused multiply-add); `x` the solution of `2^−e Ĵ x = 2^−e ṡ*`, the rows
/// swapped and eliminated on the fly.
struct Lu<'s, const W: usize> {
    /// `L` (unit, below the diagonal) and `U`, row-major (the leading `n × n`).
    lu: &'s [[Pack<W>; MAX_M]; MAX_M],
    x: &'s [Pack<W>; MAX_M],
    /// An exactly zero pivot.
    singular: Mask<W>,
    /// `2^−e`, for the bound's `‖2^−e Ĵ‖_F`.
    scale: Pack<W>,
    n: usize,
}

impl<'s, const W: usize> Lu<'s, W> {
    /// The LU of `2^−e` times `j`'s leading `n × n` in `lu` (`largest`: its largest entry),
    /// the solution in `x`.
    #[inline(always)]
    fn new(
        j: &Jacobian<W>,
        rate: &[Pack<W>; MAX_K],
        largest: Pack<W>,
        n: usize,
        lu: &'s mut [[Pack<W>; MAX_M]; MAX_M],
        x: &'s mut [Pack<W>; MAX_M],
    ) -> Lu<'s, W> {
        let scale = problem_scale(largest);
        for (dst, src) in lu.iter_mut().zip(j).take(n) {
            for c in 0..n {
                dst[c] = src[c] * scale;
            }
        }
        for r in 0..n {
            x[r] = rate[r] * scale;
        }
        let mut singular = Mask::splat(false);
        for i in 0..n {
            let mut best = lu[i][i].abs();
            let mut pivot = Pack::splat(i as f64);
            for (r, row) in lu.iter().enumerate().take(n).skip(i + 1) {
                let larger = row[i].abs().gt(best);
                best = Pack::select(larger, row[i].abs(), best);
                pivot = Pack::select(larger, Pack::splat(r as f64), pivot);
            }
            for r in i + 1..n {
                let swap = pivot.eq(Pack::splat(r as f64));
                if !swap.any() {
                    continue;
                }
                for c in 0..n {
                    let (a, b) = (lu[i][c], lu[r][c]);
                    lu[i][c] = Pack::select(swap, b, a);
                    lu[r][c] = Pack::select(swap, a, b);
                }
                let (a, b) = (x[i], x[r]);
                x[i] = Pack::select(swap, b, a);
                x[r] = Pack::select(swap, a, b);
            }
            let diag = lu[i][i];
            singular = singular | diag.eq(Pack::zero());
            let inv = Pack::splat(1.0) / diag;
            for r in i + 1..n {
                let l = lu[r][i] * inv;
                lu[r][i] = l;
                for c in i + 1..n {
                    lu[r][c] = lu[r][c] - lu[i][c] * l;
                }
                x[r] = x[r] - x[i] * l;
            }
        }
        for i in (0..n).rev() {
            x[i] = x[i] / lu[i][i];
            for r in 0..i {
                x[r] = x[r] - x[i] * lu[r][i];
            }
        }
        Lu {
            lu,
            x,
            singular,
            scale,
            n,
        }
    }

    /// `u = x` in `lanes` (NaN where singular).
    #[inline(always)]
    fn write(&self, u: &mut [Pack<W>; MAX_M], lanes: Mask<W>) {
        let nan = Pack::splat(f64::NAN);
        for c in 0..self.n {
            u[c] = Pack::select(lanes, Pack::select(self.singular, nan, self.x[c]), u[c]);
        }
    }

    /// `‖Ĵ‖_F ‖Ĵ⁻¹‖_F` (`∞` where singular), with `‖Ĵ⁻¹‖_F = ‖U⁻¹ L⁻¹‖_F` (`P` is orthogonal):
    /// column `c` of `L⁻¹` by forward substitution of `L y = e_c` (`y` zero above `c`), then
    /// `U x = y` in place (`y` and `inv_diag`: the scratch's, overwritten).
    #[inline(always)]
    fn bound(
        &self,
        j: &Jacobian<W>,
        y: &mut [Pack<W>; MAX_M],
        inv_diag: &mut [Pack<W>; MAX_M],
    ) -> Pack<W> {
        let n = self.n;
        let lu = self.lu;
        let mut norm2 = Pack::zero();
        for row in j.iter().take(n) {
            for x in row.iter().take(n) {
                let x = *x * self.scale;
                norm2 = x.mul_add(x, norm2);
            }
        }
        for i in 0..n {
            inv_diag[i] = Pack::splat(1.0) / lu[i][i];
        }
        let mut inv2 = Pack::zero();
        for c in 0..n {
            y[c] = Pack::splat(1.0);
            for r in c + 1..n {
                let mut s = Pack::zero();
                for l in c..r {
                    s = lu[r][l].mul_add(y[l], s);
                }
                y[r] = -s;
            }
            for i in (0..n).rev() {
                // `y` is zero above `c` (what the previous column left there is not read).
                let mut s = if i < c { Pack::zero() } else { y[i] };
                for l in i + 1..n {
                    s = (-lu[i][l]).mul_add(y[l], s);
                }
                y[i] = s * inv_diag[i];
                inv2 = y[i].mul_add(y[i], inv2);
            }
        }
        Pack::select(
            self.singular,
            Pack::splat(f64::INFINITY),
            (norm2 * inv2).sqrt(),
        )
    }
}

/// Householder QR `A = Q R` of a `rows × n` matrix held by columns (`rows ≥ n`) in place,
/// LAPACK's `geqr2` layout: `R` on and above the diagonal, the reflectors' tails below
/// (leading 1 implicit), their scalars in `tau`; `Qᵀ` applied on the fly to `rhs` if given.
/// Returns the lanes where `R` has an exactly zero or non-finite diagonal entry.
#[inline(always)]
fn qr<const W: usize, const R: usize>(
    a: &mut Columns<W, R>,
    rows: usize,
    n: usize,
    mut rhs: Option<&mut [Pack<W>; R]>,
    tau: &mut [Pack<W>; MAX_M],
) -> Mask<W> {
    let mut deficient = Mask::splat(false);
    for j in 0..n {
        let (done, rest) = a.split_at_mut(j + 1);
        let col = &mut done[j];
        let alpha = col[j];
        let mut tail2 = Pack::zero();
        for x in &col[j + 1..rows] {
            tail2 = x.mul_add(*x, tail2);
        }
        // H = I − τ v vᵀ, v = (1, x_tail / (α − β)), β = −sign(α) ‖x‖; H = I where the
        // tail is already zero.
        let norm = alpha.mul_add(alpha, tail2).sqrt();
        let beta = Pack::select(alpha.lt(Pack::zero()), norm, -norm);
        let trivial = tail2.eq(Pack::zero());
        let t = Pack::select(trivial, Pack::zero(), (beta - alpha) / beta);
        let scale = Pack::splat(1.0) / (alpha - beta);
        for x in &mut col[j + 1..rows] {
            *x = Pack::select(trivial, *x, *x * scale);
        }
        col[j] = Pack::select(trivial, alpha, beta);
        tau[j] = t;
        let v = &col[j + 1..rows];
        for c in rest.iter_mut().take(n - j - 1) {
            reflect(v, t, &mut c[j..rows]);
        }
        if let Some(b) = rhs.as_deref_mut() {
            reflect(v, t, &mut b[j..rows]);
        }
        let d = col[j];
        deficient = deficient | d.eq(Pack::zero()) | !d.is_finite();
    }
    deficient
}

/// `b ← Q b` for the QR [`qr`] left in `a` and `tau`.
#[inline(always)]
fn apply_q<const W: usize, const R: usize>(
    a: &Columns<W, R>,
    tau: &[Pack<W>; MAX_M],
    rows: usize,
    n: usize,
    b: &mut [Pack<W>; R],
) {
    for j in (0..n).rev() {
        reflect(&a[j][j + 1..rows], tau[j], &mut b[j..rows]);
    }
}

/// `b ← (I − τ v vᵀ) b` with `v = (1, tail)`.
#[inline(always)]
fn reflect<const W: usize>(tail: &[Pack<W>], tau: Pack<W>, b: &mut [Pack<W>]) {
    let (head, rest) = b
        .split_first_mut()
        .expect("a reflector acts on one entry at least");
    let mut w = *head;
    for (v, x) in tail.iter().zip(rest.iter()) {
        w = v.mul_add(*x, w);
    }
    let tw = -(tau * w);
    *head = *head + tw;
    for (v, x) in tail.iter().zip(rest.iter_mut()) {
        *x = tw.mul_add(*v, *x);
    }
}

/// `R x = b` in place on `b[..n]`.
#[inline(always)]
fn back_substitute<const W: usize, const R: usize>(
    a: &Columns<W, R>,
    n: usize,
    b: &mut [Pack<W>; R],
) {
    for i in (0..n).rev() {
        let mut s = b[i];
        for c in i + 1..n {
            s = (-a[c][i]).mul_add(b[c], s);
        }
        b[i] = s / a[i][i];
    }
}

/// `Rᵀ y = b` in place on `b[..n]`.
#[inline(always)]
fn forward_substitute_transposed<const W: usize, const R: usize>(
    a: &Columns<W, R>,
    n: usize,
    b: &mut [Pack<W>; R],
) {
    for i in 0..n {
        let mut s = b[i];
        for l in 0..i {
            s = (-a[i][l]).mul_add(b[l], s);
        }
        b[i] = s / a[i][i];
    }
}

/// The rows of `R` (the upper triangle of the factor) as columns into `rt`: `Rᵀ`, zeros
/// above the diagonal. `σ(Rᵀ) = σ(R)`, and one-sided Jacobi needs fewer sweeps on the rows of
/// `R` than on its columns (measured: docs/dev/stack-simd.md; Drmač and Veselić, 2008, show it
/// for a column-pivoted QR).
#[inline(always)]
fn triangle_rows<const W: usize, const R: usize>(
    a: &Columns<W, R>,
    n: usize,
    rt: &mut [[Pack<W>; MAX_M]; MAX_M],
) {
    for (i, row) in rt.iter_mut().enumerate().take(n) {
        for c in 0..n {
            row[c] = if c < i { Pack::zero() } else { a[c][i] };
        }
    }
}

/// `‖R‖_F ‖R⁻¹‖_F`: column `c` of `R⁻¹` by back substitution of `R x = e_c` (`x` and
/// `inv_diag`: the scratch's, overwritten; only `x[..=c]` is read, after it is written).
#[inline(always)]
fn triangle_bound<const W: usize, const R: usize>(
    a: &Columns<W, R>,
    n: usize,
    x: &mut [Pack<W>; MAX_M],
    inv_diag: &mut [Pack<W>; MAX_M],
) -> Pack<W> {
    let mut norm2 = Pack::zero();
    for c in 0..n {
        for x in &a[c][..=c] {
            norm2 = x.mul_add(*x, norm2);
        }
        inv_diag[c] = Pack::splat(1.0) / a[c][c];
    }
    let mut inv2 = Pack::zero();
    for c in 0..n {
        x[c] = inv_diag[c];
        inv2 = x[c].mul_add(x[c], inv2);
        for i in (0..c).rev() {
            let mut s = Pack::zero();
            for l in i + 1..=c {
                s = a[l][i].mul_add(x[l], s);
            }
            x[i] = -(s * inv_diag[i]);
            inv2 = x[i].mul_add(x[i], inv2);
        }
    }
    (norm2 * inv2).sqrt()
}

/// `Σ x_r y_r` over the first `rows` entries.
#[inline(always)]
fn dot<const W: usize>(x: &[Pack<W>; MAX_M], y: &[Pack<W>; MAX_M], rows: usize) -> Pack<W> {
    let mut s = Pack::zero();
    for r in 0..rows {
        s = x[r].mul_add(y[r], s);
    }
    s
}

/// `cond Ĵ` of a square `Ĵ` (`n × n`) by Jacobi on its columns (copied into `cols`).
#[inline(always)]
fn square_condition<const W: usize>(
    j: &Jacobian<W>,
    n: usize,
    cols: &mut [[Pack<W>; MAX_M]; MAX_M],
) -> Pack<W> {
    for (r, row) in j.iter().enumerate().take(n) {
        for c in 0..n {
            cols[c][r] = row[c];
        }
    }
    jacobi_condition(cols, n, n)
}

/// `σ_max / σ_min` (`∞` if `σ_min = 0`) of the `rows × n` matrix of columns `w` (rotated in
/// place) by one-sided (Hestenes) Jacobi: plane rotations of column pairs until every pair is
/// orthogonal to `ε` (`(w_pᵀ w_q)² ≤ ε² ‖w_p‖² ‖w_q‖²`); the singular values are then the
/// column norms, each to a few ulps relative. A pair already orthogonal gets `c = 1, s = 0`
/// (no change), so a converged lane stays as it is while other lanes sweep on.
///
/// `w` is first scaled by a power of two (exactly) so that its largest entry is in `[1, 2)`:
/// the squares and products below then stay in the double range whatever the scale of `w`
/// (`cond` does not depend on it). Every operation below scales exactly with it, so the bits
/// are those of the unscaled arithmetic wherever that stayed in range and every rotation keeps
/// its path (the `ζ` path's thresholds are absolute; realistic `Ĵ` is far from them).
#[inline(always)]
fn jacobi_condition<const W: usize>(
    w: &mut [[Pack<W>; MAX_M]; MAX_M],
    rows: usize,
    n: usize,
) -> Pack<W> {
    let eps2 = Pack::splat(f64::EPSILON * f64::EPSILON);
    let (one, zero) = (Pack::splat(1.0), Pack::zero());
    let mut largest = zero;
    for col in w.iter().take(n) {
        for x in &col[..rows] {
            largest = largest.max(x.abs());
        }
    }
    let scale = largest.inverse_binade();
    for col in w.iter_mut().take(n) {
        for x in &mut col[..rows] {
            *x = *x * scale;
        }
    }
    let mut norm2 = [zero; MAX_M];
    for _ in 0..JACOBI_SWEEPS {
        for (s, col) in norm2.iter_mut().zip(w.iter()).take(n) {
            *s = dot(col, col, rows);
        }
        let mut rotated = Mask::splat(false);
        for &(p, q) in PAIRS.iter().filter(|&&(_, q)| q < n) {
            let (alpha, beta) = (norm2[p], norm2[q]);
            let gamma = dot(&w[p], &w[q], rows);
            let rotate = (gamma * gamma).gt(eps2 * alpha * beta);
            if !rotate.any() {
                continue;
            }
            rotated = rotated | rotate;
            // t = tan θ, the smaller root of t² + 2ζ t − 1 = 0, ζ = (β − α) / 2γ, zeroes
            // w_pᵀ w_q; then ‖w_p‖² −= t γ, ‖w_q‖² += t γ. With d = β − α, g = 2γ,
            // r = √(d² + g²) and h = |d| + r: t = sign(ζ) / (|ζ| + √(1 + ζ²)) = sign(ζ) |g| / h
            // (sign(ζ) = 1 at d = 0, either root will do there), and since h² + g² = 2 r h,
            // with κ = 1 / √(2 r h): cos θ = h κ, sin θ = sign(ζ) |g| κ, t = sin θ · 2 r κ.
            // Two roots and one division. Lanes that do not rotate get t = 0: c = 1, s = 0 and
            // unchanged norms, exactly.
            let (d, g) = (beta - alpha, gamma + gamma);
            let negative = (d.lt(zero) & g.gt(zero)) | (d.gt(zero) & g.lt(zero));
            let size_g = g.abs();
            let r2 = d.mul_add(d, g * g);
            let r = r2.sqrt();
            let h = d.abs() + r;
            let kappa = one / ((r + r) * h).sqrt();
            let signed_g = Pack::select(negative, -size_g, size_g);
            let (mut cs, mut sn) = (h * kappa, signed_g * kappa);
            let mut t = sn * ((r + r) * kappa);
            // 2 r h, between 2 r² and 4 r², overflows where r² = d² + g² is beyond 4e307 and
            // is subnormal below 1e-308: ζ where r² is beyond 1e300 or below 1e-290, a margin
            // on both sides, and c, s from t. After the scaling r² ≤ (4 rows n)², so the upper
            // cut only guards non-finite lanes; r² is below 1e-290 only for a rotating pair of
            // columns both ≲ 1e-65 of the largest entry (depending on their angle). Lanes that
            // do not rotate (d = g = 0 in a stopped lane) stay here.
            let representable = (r2.lt(Pack::splat(1e300)) & r2.gt(Pack::splat(1e-290))) | !rotate;
            if !representable.all() {
                let zeta = d / g;
                let size = zeta.abs();
                let sign = Pack::select(zeta.lt(zero), -one, one);
                let by_zeta = Pack::select(
                    size.gt(Pack::splat(1e8)),
                    Pack::splat(0.5) / zeta,
                    sign / (size + zeta.mul_add(zeta, one).sqrt()),
                );
                let c_zeta = one / by_zeta.mul_add(by_zeta, one).sqrt();
                t = Pack::select(representable, t, by_zeta);
                cs = Pack::select(representable, cs, c_zeta);
                sn = Pack::select(representable, sn, c_zeta * by_zeta);
            }
            let t = Pack::select(rotate, t, zero);
            let cs = Pack::select(rotate, cs, one);
            let sn = Pack::select(rotate, sn, zero);
            let (lo, hi) = w.split_at_mut(q);
            for (x, y) in lo[p].iter_mut().zip(hi[0].iter_mut()).take(rows) {
                let (xp, xq) = (*x, *y);
                *x = cs.mul_add(xp, -(sn * xq));
                *y = sn.mul_add(xp, cs * xq);
            }
            norm2[p] = (-t).mul_add(gamma, alpha);
            norm2[q] = t.mul_add(gamma, beta);
        }
        if !rotated.any() {
            break;
        }
    }
    let mut max = Pack::splat(f64::NEG_INFINITY);
    let mut min = Pack::splat(f64::INFINITY);
    for col in w.iter().take(n) {
        let sigma = dot(col, col, rows).sqrt();
        max = max.max(sigma);
        min = min.min(sigma);
    }
    Pack::select(min.gt(zero), max / min, Pack::splat(f64::INFINITY))
}

#[cfg(test)]
mod tests;
