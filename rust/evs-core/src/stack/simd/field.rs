//! The closed-loop field in lanes: from the chart state `q` of `W` trajectories to their
//! features `s`, `J = J_h J_ℓ M` (eq. 11), the law's inputs `u` and the state rate `q̇`, with
//! the domain checks of [`crate::stack::Stack`] in its order. The arithmetic follows the
//! general loop (`stack::simulate`) operation for operation where it can; where it differs
//! (the law's factorizations, the field-of-view test by tangent), results agree to round-off.

// Matrix loops index several arrays by row and column, as the equations do.
#![allow(clippy::needless_range_loop)]

use super::law::{Jacobian, LaneLaw, Scratch};
use super::pack::{Mask, Pack};
use super::trig::sin_cos;
use super::{MAX_K, MAX_M, mark_lanes, mark_non_finite};
use crate::simulation::Status;
use crate::stack::law::{AdaptiveGain, Interaction};
use crate::stack::{SensorModel, Space, StackScenario};

/// The most landmarks a stack of at most [`MAX_K`] features observes.
pub(crate) const MAX_LANDMARKS: usize = MAX_K;

/// Chart state length: planar `[p₀ₓ, p₀ᵧ, θ, arc]`, spatial `[p₀ (3), quaternion (i, j, k, w),
/// arc]` (`stack::simulate`'s chart).
pub(crate) const MAX_STATE: usize = 8;

pub(crate) type State<const W: usize> = [Pack<W>; MAX_STATE];

/// One sensor as the kernel evaluates it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SensorPlan {
    model: SensorModel,
    landmark: usize,
    row: usize,
    /// `(R_m, t_m)`, `None` for the identity mount.
    mount: Option<([[f64; 3]; 3], [f64; 3])>,
    /// `tan(fov / 2)` of a camera with a field of view.
    tan_half_fov: Option<f64>,
}

/// A scenario in the kernel's terms, built once per batch.
#[derive(Debug, Clone)]
pub(crate) struct Plan {
    pub space: Space,
    pub k: usize,
    pub m: usize,
    pub state_dim: usize,
    /// `w_i − w_0`.
    offsets: Vec<[f64; 3]>,
    pub w0: [f64; 3],
    sensors: Vec<SensorPlan>,
    /// Whether some sensor observes landmark `l`.
    observed: Vec<bool>,
    /// `M`, `twist_dim × m`; `None` for `M = I`.
    actuation: Option<[[f64; MAX_M]; 6]>,
    pub dt: f64,
    pub steps: usize,
    pub tolerance: f64,
    floor: f64,
    pub desired: [f64; MAX_K],
    interaction: Interaction,
    /// `J* = J(g*)` for `Desired` and `Mean`.
    desired_j: [[f64; MAX_M]; MAX_K],
    adaptive: Option<AdaptiveGain>,
    pub law: LaneLaw,
}

impl Plan {
    /// The plan of `sc`, `None` where the engine does not hold it (more than [`MAX_K`]
    /// features or [`MAX_M`] inputs, a barrier, a law the lanes do not compute).
    pub(crate) fn new(sc: &StackScenario) -> Option<Plan> {
        let (stack, c) = (&sc.stack, &sc.controller);
        let (k, m) = (stack.features(), stack.inputs());
        if k > MAX_K || m > MAX_M || stack.landmarks().len() > MAX_LANDMARKS {
            return None;
        }
        if c.barrier().is_some() || (c.features(), c.inputs()) != (k, m) {
            return None;
        }
        let law = LaneLaw::new(c, c.condition())?;
        let w0 = stack.landmarks()[0];
        let sensors = stack
            .sensors()
            .iter()
            .enumerate()
            .map(|(i, s)| SensorPlan {
                model: s.model,
                landmark: s.landmark,
                row: stack.feature_offset(i),
                mount: (!s.mount.is_identity()).then(|| {
                    let (r, t) = (s.mount.rotation(), s.mount.translation());
                    (
                        core::array::from_fn(|a| core::array::from_fn(|b| r[(a, b)])),
                        [t.x, t.y, t.z],
                    )
                }),
                tan_half_fov: s.fov.map(|f| (0.5 * f).tan()),
            })
            .collect();
        let ma = stack.robot().actuation();
        let identity = ma.nrows() == ma.ncols() && *ma == nalgebra::DMatrix::identity(m, m);
        let actuation = (!identity).then(|| {
            let mut a = [[0.0; MAX_M]; 6];
            for (t, row) in a.iter_mut().enumerate().take(ma.nrows()) {
                for (cc, x) in row.iter_mut().enumerate().take(m) {
                    *x = ma[(t, cc)];
                }
            }
            a
        });
        let mut desired = [0.0; MAX_K];
        desired[..k].copy_from_slice(c.desired().as_slice());
        let mut desired_j = [[0.0; MAX_M]; MAX_K];
        if let Some(js) = c.desired_interaction_matrix() {
            for (r, row) in desired_j.iter_mut().enumerate().take(k) {
                for (cc, x) in row.iter_mut().enumerate().take(m) {
                    *x = js[(r, cc)];
                }
            }
        }
        Some(Plan {
            space: stack.space(),
            k,
            m,
            state_dim: if stack.space() == Space::Planar { 4 } else { 8 },
            offsets: stack.offsets().iter().map(|o| [o.x, o.y, o.z]).collect(),
            w0: [w0.x, w0.y, w0.z],
            observed: (0..stack.landmarks().len())
                .map(|l| stack.sensors().iter().any(|s| s.landmark == l))
                .collect(),
            sensors,
            actuation,
            dt: sc.dt,
            steps: sc.steps,
            tolerance: sc.tolerance,
            floor: sc.range_floor(),
            desired,
            interaction: c.interaction(),
            desired_j,
            adaptive: c.adaptive_gain().copied(),
            law,
        })
    }

    pub(crate) fn landmarks(&self) -> usize {
        self.offsets.len()
    }
}

/// Per-lane gains of a pack: `K` row-major, and which lanes have a diagonal `K` (the
/// reference's `gain_times` multiplies those by the diagonal alone).
pub(crate) struct PackGain<const W: usize> {
    pub full: [[Pack<W>; MAX_K]; MAX_K],
    pub diagonal: Mask<W>,
}

/// One evaluation of the field for a pack.
pub(crate) struct Eval<const W: usize> {
    pub s: [Pack<W>; MAX_K],
    pub u: [Pack<W>; MAX_M],
    pub condition: Pack<W>,
    pub nearest: Pack<W>,
    j: Jacobian<W>,
    pub points: [[Pack<W>; 3]; MAX_LANDMARKS],
    /// Each sensor's landmark in its frame.
    sensor_points: [[Pack<W>; 3]; MAX_K],
    /// `J_ℓ M` of each landmark, `point_dim × m`.
    jlm: [[[Pack<W>; MAX_M]; 3]; MAX_LANDMARKS],
    /// `ṡ* = K (s* − s)`.
    sdot: [Pack<W>; MAX_K],
    /// `s* − s`.
    diff: [Pack<W>; MAX_K],
    /// The law's working arrays.
    scratch: Scratch<W>,
}

impl<const W: usize> Eval<W> {
    pub(crate) fn new() -> Self {
        let z = Pack::zero();
        Eval {
            s: [z; MAX_K],
            u: [z; MAX_M],
            condition: z,
            nearest: z,
            j: [[z; MAX_M]; MAX_K],
            points: [[z; 3]; MAX_LANDMARKS],
            sensor_points: [[z; 3]; MAX_K],
            jlm: [[[z; MAX_M]; 3]; MAX_LANDMARKS],
            sdot: [z; MAX_K],
            diff: [z; MAX_K],
            scratch: Scratch::new(),
        }
    }
}

/// `R`, the body orientation in the world, row-major, from the chart state.
#[inline(always)]
fn rotation<const W: usize>(space: Space, q: &State<W>) -> [[Pack<W>; 3]; 3] {
    let (z, one) = (Pack::zero(), Pack::splat(1.0));
    match space {
        Space::Planar => {
            let (sin, cos) = sin_cos(q[2]);
            [[cos, -sin, z], [sin, cos, z], [z, z, one]]
        }
        Space::Spatial => {
            // nalgebra's `UnitQuaternion::new_normalize` then `to_rotation_matrix`.
            let n = (q[3] * q[3] + q[4] * q[4] + q[5] * q[5] + q[6] * q[6]).sqrt();
            let (i, j, k, w) = (q[3] / n, q[4] / n, q[5] / n, q[6] / n);
            let two = Pack::splat(2.0);
            let (ww, ii, jj, kk) = (w * w, i * i, j * j, k * k);
            let (ij, wk, wj, ik) = (i * j * two, w * k * two, w * j * two, i * k * two);
            let (jk, wi) = (j * k * two, w * i * two);
            [
                [ww + ii - jj - kk, ij - wk, wj + ik],
                [wk + ij, ww - ii + jj - kk, jk - wi],
                [ik - wj, wi + jk, ww - ii - jj + kk],
            ]
        }
    }
}

/// `p = Rᵀ v + o` for row-major `R` (`tr_mul`: the dot of column `a` with `v`).
#[inline(always)]
fn tr_mul_add<const W: usize>(
    r: &[[Pack<W>; 3]; 3],
    v: [Pack<W>; 3],
    o: [Pack<W>; 3],
) -> [Pack<W>; 3] {
    let mut out = o;
    for a in 0..3 {
        out[a] = o[a] + (r[0][a] * v[0] + r[1][a] * v[1] + r[2][a] * v[2]);
    }
    out
}

impl Plan {
    /// The chart's `p₀`, as a point of 3-D.
    #[inline(always)]
    pub(crate) fn p0<const W: usize>(&self, q: &State<W>) -> [Pack<W>; 3] {
        match self.space {
            Space::Planar => [q[0], q[1], Pack::zero()],
            Space::Spatial => [q[0], q[1], q[2]],
        }
    }

    /// The truth at `q`: the landmarks in the body frame (`e.points`), each sensor's landmark
    /// in its frame, the domain checks in `Stack::check`'s order (the first failure of a lane
    /// into `fail`) and the nearest range `e.nearest`. Returns `p₀`.
    #[inline(always)]
    fn truth<const W: usize>(
        &self,
        q: &State<W>,
        e: &mut Eval<W>,
        fail: &mut [Option<Status>; W],
    ) -> [Pack<W>; 3] {
        let r = rotation(self.space, q);
        let p0 = self.p0(q);
        let nl = self.landmarks();
        for (l, o) in self.offsets.iter().enumerate() {
            let o = o.map(Pack::splat);
            e.points[l] = if l == 0 { p0 } else { tr_mul_add(&r, o, p0) };
        }
        // The domain, in `Stack::check`'s order.
        mark_non_finite(fail, e.points[..nl].iter().flatten());
        let sensor_points = &mut e.sensor_points;
        for (i, sp) in self.sensors.iter().enumerate() {
            sensor_points[i] = in_sensor_frame(sp, e.points[sp.landmark]);
        }
        for (i, sp) in self.sensors.iter().enumerate() {
            if sp.model.is_camera() {
                camera_domain(sp, &sensor_points[i], fail);
            }
        }
        // √ is monotone and correctly rounded: √(min ‖p‖²) = min √‖p‖², so one root gives the
        // nearest range and every landmark's collision test.
        let mut nearest2 = Pack::splat(f64::INFINITY);
        for p in &e.points[..nl] {
            nearest2 = nearest2.min(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
        }
        e.nearest = nearest2.sqrt();
        mark_lanes(
            fail,
            e.nearest.le(Pack::splat(self.floor)),
            Status::Collision,
        );
        for (i, sp) in self.sensors.iter().enumerate() {
            if !sp.model.is_camera() {
                let p = &sensor_points[i];
                let nan = p[0].is_nan() | p[1].is_nan() | p[2].is_nan();
                let z = Pack::zero();
                let at = p[0].eq(z) & p[1].eq(z) & p[2].eq(z);
                mark_lanes(fail, nan | at, Status::NumericalFailure);
            }
        }
        p0
    }

    /// The true features of the real loop's plant at `q` (its truth and domain checks, as
    /// [`Plan::eval`], without `J` or the law): `e.points`, `e.nearest`, `e.s`. Returns `p₀`.
    #[inline(always)]
    pub(crate) fn observe<const W: usize>(
        &self,
        q: &State<W>,
        e: &mut Eval<W>,
        fail: &mut [Option<Status>; W],
    ) -> [Pack<W>; 3] {
        let p0 = self.truth(q, e, fail);
        for (i, sp) in self.sensors.iter().enumerate() {
            let (values, _) = values_and_body_jacobian(sp, &e.sensor_points[i]);
            let n = sp.model.features();
            e.s[sp.row..sp.row + n].copy_from_slice(&values[..n]);
        }
        p0
    }

    /// The field at `q` (`want_condition`: report `cond Ĵ`, the sampled stage) into `e` and
    /// its rate into `rate`; the lanes whose state is outside the law's domain get the status
    /// the general loop gives them in `fail` (their values are garbage). Lanes not `alive`
    /// (stopped, or padding) solve `I u = 0`, so that their stale state never sends the law
    /// down its slow paths.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn eval<const W: usize>(
        &self,
        q: &State<W>,
        alive: Mask<W>,
        gain: &PackGain<W>,
        want_condition: bool,
        e: &mut Eval<W>,
        rate: &mut State<W>,
        fail: &mut [Option<Status>; W],
    ) {
        let p0 = self.truth(q, e, fail);
        let (nl, k, m) = (self.landmarks(), self.k, self.m);
        // s and J = J_h(body) (J_ℓ M), sensor by sensor (`Stack::evaluate_with`).
        // The current J even for the desired interaction: the general loop refuses a
        // non-finite one there too.
        for l in 0..nl {
            if self.observed[l] {
                self.landmark_actuation(e.points[l], &mut e.jlm[l]);
            }
        }
        let pd = self.space.point_dim();
        for (i, sp) in self.sensors.iter().enumerate() {
            let (values, jh) = values_and_body_jacobian(sp, &e.sensor_points[i]);
            let n = sp.model.features();
            e.s[sp.row..sp.row + n].copy_from_slice(&values[..n]);
            let col = &e.jlm[sp.landmark];
            for rr in 0..n {
                for c in 0..m {
                    let mut acc = Pack::zero();
                    for a in 0..pd {
                        acc = acc + jh[rr][a] * col[a][c];
                    }
                    e.j[sp.row + rr][c] = acc;
                }
            }
        }
        // ṡ* = K (s* − s): the adaptive gain's λ(‖s* − s‖), or the pack's K.
        let diff = &mut e.diff;
        for (r, d) in diff.iter_mut().enumerate().take(k) {
            *d = Pack::splat(self.desired[r]) - e.s[r];
        }
        let sdot = &mut e.sdot;
        if let Some(a) = &self.adaptive {
            let norm = diff[..k]
                .iter()
                .fold(Pack::zero(), |acc, d| acc + *d * *d)
                .sqrt();
            let lambda = norm.map(|x| a.value(x));
            for r in 0..k {
                sdot[r] = lambda * diff[r];
            }
        } else {
            for r in 0..k {
                sdot[r] = gain.full[r][r] * diff[r];
            }
            if !gain.diagonal.all() {
                // `gemv_columns`: the first column sets, the others accumulate.
                let mut full = [Pack::zero(); MAX_K];
                for (r, f) in full.iter_mut().enumerate().take(k) {
                    *f = gain.full[r][0] * diff[0];
                }
                for c in 1..k {
                    for r in 0..k {
                        full[r] = full[r] + gain.full[r][c] * diff[c];
                    }
                }
                for r in 0..k {
                    sdot[r] = Pack::select(gain.diagonal, sdot[r], full[r]);
                }
            }
        }
        match self.interaction {
            Interaction::Current => {}
            Interaction::Desired => {
                mark_non_finite(fail, e.j[..k].iter().flat_map(|row| &row[..m]));
                for r in 0..k {
                    for c in 0..m {
                        e.j[r][c] = Pack::splat(self.desired_j[r][c]);
                    }
                }
            }
            Interaction::Mean => {
                let half = Pack::splat(0.5);
                for r in 0..k {
                    for c in 0..m {
                        e.j[r][c] = half * (e.j[r][c] + Pack::splat(self.desired_j[r][c]));
                    }
                }
            }
        }
        if !alive.all() {
            let (zero, one) = (Pack::zero(), Pack::splat(1.0));
            for r in 0..k {
                for c in 0..m {
                    let eye = if r == c { one } else { zero };
                    e.j[r][c] = Pack::select(alive, e.j[r][c], eye);
                }
                e.sdot[r] = Pack::select(alive, e.sdot[r], zero);
            }
        }
        e.condition = self
            .law
            .solve(&e.j, &e.sdot, want_condition, &mut e.u, &mut e.scratch);
        mark_non_finite(fail, &e.u[..m]);
        self.rate(q, p0, &e.u, rate);
    }

    /// `J_ℓ(p) M`, `point_dim × m` (`Stack::landmark_actuation`).
    #[inline(always)]
    fn landmark_actuation<const W: usize>(&self, p: [Pack<W>; 3], out: &mut [[Pack<W>; MAX_M]; 3]) {
        let Some(ma) = &self.actuation else {
            // M = I: `J_ℓ` itself, straight into `out` (no temporary to copy).
            self.write_landmark_jacobian(p, out);
            return;
        };
        let mut jl = [[Pack::zero(); MAX_M]; 3];
        self.write_landmark_jacobian(p, &mut jl);
        let (pd, td) = (self.space.point_dim(), self.space.twist_dim());
        for a in 0..pd {
            for c in 0..self.m {
                let mut acc = Pack::zero();
                for t in 0..td {
                    acc = acc + jl[a][t] * Pack::splat(ma[t][c]);
                }
                out[a][c] = acc;
            }
        }
    }

    /// `J_ℓ(p)`, `point_dim × twist_dim`, entry by entry into `rows` (`landmark_jacobian`,
    /// `landmark_jacobian_se3`), whose `MAX_M` columns hold a twist (`MAX_M = dim se(3)`);
    /// the entries outside `point_dim × twist_dim` (the planar third row) are left as they are.
    #[inline(always)]
    fn write_landmark_jacobian<const W: usize>(
        &self,
        p: [Pack<W>; 3],
        rows: &mut [[Pack<W>; MAX_M]; 3],
    ) {
        let (z, neg) = (Pack::zero(), Pack::splat(-1.0));
        let [r0, r1, r2] = rows;
        match self.space {
            Space::Planar => {
                // [[p_y, −1, 0], [−p_x, 0, −1]] on (ω, v_x, v_y).
                (r0[0], r0[1], r0[2]) = (p[1], neg, z);
                (r1[0], r1[1], r1[2]) = (-p[0], z, neg);
            }
            Space::Spatial => {
                // [p̂  −I₃] on (ω, v).
                (r0[0], r0[1], r0[2], r0[3], r0[4], r0[5]) = (z, -p[2], p[1], neg, z, z);
                (r1[0], r1[1], r1[2], r1[3], r1[4], r1[5]) = (p[2], z, -p[0], z, neg, z);
                (r2[0], r2[1], r2[2], r2[3], r2[4], r2[5]) = (-p[1], p[0], z, z, z, neg);
            }
        }
    }

    /// `q̇` for the body twist `ξ = M u` (`Chart::rate_into`).
    #[inline(always)]
    pub(crate) fn rate<const W: usize>(
        &self,
        q: &State<W>,
        p0: [Pack<W>; 3],
        u: &[Pack<W>; MAX_M],
        out: &mut State<W>,
    ) {
        let td = self.space.twist_dim();
        // ξ = M u (u itself where M = I).
        let twist;
        let xi: &[Pack<W>] = match &self.actuation {
            None => &u[..td],
            Some(ma) => {
                let mut m_u = [Pack::zero(); 6];
                for (t, x) in m_u.iter_mut().enumerate().take(td) {
                    let mut acc = Pack::zero();
                    for c in 0..self.m {
                        acc = acc + Pack::splat(ma[t][c]) * u[c];
                    }
                    *x = acc;
                }
                twist = m_u;
                &twist[..td]
            }
        };
        match self.space {
            Space::Planar => {
                // J_ℓ(p₀) ξ with J_ℓ = [[p_y, −1, 0], [−p_x, 0, −1]].
                out[0] = p0[1] * xi[0] - xi[1];
                out[1] = -p0[0] * xi[0] - xi[2];
                out[2] = xi[0];
                out[3] = (xi[1] * xi[1] + xi[2] * xi[2]).sqrt();
            }
            Space::Spatial => {
                // ṗ = p × ω... as [p̂ −I] ξ: p̂ ω − v.
                let (w, v) = ([xi[0], xi[1], xi[2]], [xi[3], xi[4], xi[5]]);
                out[0] = (p0[1] * w[2] - p0[2] * w[1]) - v[0];
                out[1] = (p0[2] * w[0] - p0[0] * w[2]) - v[1];
                out[2] = (p0[0] * w[1] - p0[1] * w[0]) - v[2];
                // q̇ = ½ q ⊗ (0, ω), q = (i, j, k, w).
                let half = Pack::splat(0.5);
                let (qi, qj, qk, qw) = (q[3], q[4], q[5], q[6]);
                out[3] = (qw * w[0] + (qj * w[2] - qk * w[1])) * half;
                out[4] = (qw * w[1] + (qk * w[0] - qi * w[2])) * half;
                out[5] = (qw * w[2] + (qi * w[1] - qj * w[0])) * half;
                out[6] = -(qi * w[0] + qj * w[1] + qk * w[2]) * half;
                out[7] = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            }
        }
    }

    /// The world pose of one lane's chart state (`Chart::world_pose_into`), into `out`.
    pub(crate) fn world_pose(&self, q: &[f64; MAX_STATE], out: &mut [f64]) {
        let qp: State<1> = q.map(|x| Pack([x]));
        let r = rotation(self.space, &qp).map(|row| row.map(|x| x.0[0]));
        let p0 = [
            q[0],
            q[1],
            if self.space == Space::Planar {
                0.0
            } else {
                q[2]
            },
        ];
        let d: [f64; 3] = core::array::from_fn(|a| {
            self.w0[a] - (r[a][0] * p0[0] + r[a][1] * p0[1] + r[a][2] * p0[2])
        });
        match self.space {
            Space::Planar => out.copy_from_slice(&[d[0], d[1], q[2]]),
            Space::Spatial => {
                let quat = nalgebra::UnitQuaternion::new_normalize(nalgebra::Quaternion::new(
                    q[6], q[3], q[4], q[5],
                ));
                crate::stack::write_spatial_pose(&quat, &nalgebra::Vector3::from(d), out);
            }
        }
    }
}

/// `p_s = R_mᵀ (p_b − t_m)`.
#[inline(always)]
fn in_sensor_frame<const W: usize>(sp: &SensorPlan, p: [Pack<W>; 3]) -> [Pack<W>; 3] {
    match &sp.mount {
        None => p,
        Some((r, t)) => {
            let mut d = p;
            for a in 0..3 {
                d[a] = p[a] - Pack::splat(t[a]);
            }
            let mut out = d;
            for a in 0..3 {
                out[a] = Pack::splat(r[0][a]) * d[0]
                    + Pack::splat(r[1][a]) * d[1]
                    + Pack::splat(r[2][a]) * d[2];
            }
            out
        }
    }
}

/// A camera's domain (`Sensor::blind`): `NumericalFailure` where `p_s` is NaN, `TargetLost`
/// behind the camera or outside its field of view. The view is tested as `|y/x| > tan(fov/2)`
/// (bearing) or `max(|X/Z|, |Y/Z|) > tan(fov/2)` (image point), the reference's angle test
/// without its arc tangents: the verdicts differ only within an ulp of the boundary.
#[inline(always)]
fn camera_domain<const W: usize>(
    sp: &SensorPlan,
    p: &[Pack<W>; 3],
    fail: &mut [Option<Status>; W],
) {
    let nan = p[0].is_nan() | p[1].is_nan() | p[2].is_nan();
    mark_lanes(fail, nan, Status::NumericalFailure);
    let bearing = matches!(sp.model, SensorModel::Bearing { .. });
    let depth = if bearing { p[0] } else { p[2] };
    let mut lost = depth.le(Pack::zero());
    if let Some(t) = sp.tan_half_fov {
        let off = if bearing {
            (p[1] / p[0]).abs()
        } else {
            (p[0] / p[2]).abs().max((p[1] / p[2]).abs())
        };
        lost = lost | off.gt(Pack::splat(t));
    }
    mark_lanes(fail, lost, Status::TargetLost);
}

/// `h(p_s)` and `J_h(body) = J_s R_mᵀ` (`Sensor::values_and_body_jacobian`).
#[inline(always)]
#[allow(clippy::type_complexity)]
fn values_and_body_jacobian<const W: usize>(
    sp: &SensorPlan,
    p: &[Pack<W>; 3],
) -> ([Pack<W>; 2], [[Pack<W>; 3]; 2]) {
    let z = Pack::zero();
    let (values, js) = match sp.model {
        SensorModel::Bearing { focal_length } => {
            let l = Pack::splat(focal_length);
            let inv_x = Pack::splat(1.0) / p[0];
            (
                [l * p[1] * inv_x, z],
                [[-l * p[1] * inv_x * inv_x, l * inv_x, z], [z; 3]],
            )
        }
        SensorModel::Range => {
            let d = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            let inv = Pack::splat(1.0) / d;
            ([d, z], [[p[0] * inv, p[1] * inv, p[2] * inv], [z; 3]])
        }
        SensorModel::ImagePoint { focal_length } => {
            let l = Pack::splat(focal_length);
            let inv_z = Pack::splat(1.0) / p[2];
            let (x, y) = (p[0] * inv_z, p[1] * inv_z);
            (
                [l * x, l * y],
                [
                    [l * inv_z, z, -l * x * inv_z],
                    [z, l * inv_z, -l * y * inv_z],
                ],
            )
        }
    };
    let jh = match &sp.mount {
        None => js,
        Some((r, _)) => {
            // J_s R_mᵀ: entry (i, a) = Σ_b J_s[i][b] R_m[a][b].
            let mut jh = js;
            for i in 0..2 {
                for a in 0..3 {
                    jh[i][a] = js[i][0] * Pack::splat(r[a][0])
                        + js[i][1] * Pack::splat(r[a][1])
                        + js[i][2] * Pack::splat(r[a][2]);
                }
            }
            jh
        }
    };
    (values, jh)
}
