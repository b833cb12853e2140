//! Classic fixed-step fourth-order Runge–Kutta.

use nalgebra::SVector;

/// One RK4 step of `q̇ = f(q)` over `dt`. `f` may fail (a stage leaving the domain of the
/// control law); the first failure is returned and the step is not taken.
#[inline]
pub fn rk4_step<const N: usize, E>(
    mut f: impl FnMut(&SVector<f64, N>) -> Result<SVector<f64, N>, E>,
    q: &SVector<f64, N>,
    dt: f64,
) -> Result<SVector<f64, N>, E> {
    let k1 = f(q)?;
    rk4_step_from(f, q, k1, dt)
}

/// [`rk4_step`] when the caller already has the first stage `k1 = f(q)` (a closed loop that
/// evaluated its law at `q` to record it need not evaluate it again).
#[inline]
pub fn rk4_step_from<const N: usize, E>(
    mut f: impl FnMut(&SVector<f64, N>) -> Result<SVector<f64, N>, E>,
    q: &SVector<f64, N>,
    k1: SVector<f64, N>,
    dt: f64,
) -> Result<SVector<f64, N>, E> {
    let k2 = f(&(q + k1 * (0.5 * dt)))?;
    let k3 = f(&(q + k2 * (0.5 * dt)))?;
    let k4 = f(&(q + k3 * dt))?;
    Ok(q + (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0))
}

/// One RK4 step of the time-varying `q̇ = f(t, q)` from `t` over `dt`: the stages are
/// evaluated at `t`, `t + dt/2`, `t + dt/2`, `t + dt` (a moving target's position and
/// velocity are those of the stage's time). Same arithmetic as [`rk4_step_from`].
#[inline]
pub fn rk4_step_t<const N: usize, E>(
    mut f: impl FnMut(f64, &SVector<f64, N>) -> Result<SVector<f64, N>, E>,
    t: f64,
    q: &SVector<f64, N>,
    dt: f64,
) -> Result<SVector<f64, N>, E> {
    let k1 = f(t, q)?;
    let k2 = f(t + 0.5 * dt, &(q + k1 * (0.5 * dt)))?;
    let k3 = f(t + 0.5 * dt, &(q + k2 * (0.5 * dt)))?;
    let k4 = f(t + dt, &(q + k3 * dt))?;
    Ok(q + (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    #[test]
    fn order_four_on_a_rotation() {
        // q̇ = A q with A a rotation generator: exact solution is a rotation; the global error
        // at fixed T must shrink by 2⁴ = 16 when dt halves.
        let f = |q: &Vector2<f64>| Ok::<_, ()>(Vector2::new(-q[1], q[0]));
        let err = |n: usize| {
            let dt = 2.0 / n as f64;
            let mut q = Vector2::new(1.0, 0.0);
            for _ in 0..n {
                q = rk4_step(f, &q, dt).unwrap();
            }
            (q - Vector2::new(2f64.cos(), 2f64.sin())).norm()
        };
        let ratio = err(40) / err(80);
        assert!((ratio - 16.0).abs() < 0.5, "ratio {ratio}");
    }

    #[test]
    fn time_varying_stages_see_their_time() {
        // q̇ = cos t from 0: q(T) = sin T, fourth order in dt.
        let err = |n: usize| {
            let dt = 2.0 / n as f64;
            let mut q = nalgebra::Vector1::new(0.0);
            for i in 0..n {
                q = rk4_step_t(
                    |t, _q: &nalgebra::Vector1<f64>| Ok::<_, ()>(nalgebra::Vector1::new(t.cos())),
                    i as f64 * dt,
                    &q,
                    dt,
                )
                .unwrap();
            }
            (q[0] - 2f64.sin()).abs()
        };
        let ratio = err(20) / err(40);
        assert!((ratio - 16.0).abs() < 1.0, "ratio {ratio}");
    }
}
