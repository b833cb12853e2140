//! Stacks, flows and helpers shared by the stack module's tests.

use super::*;
use nalgebra::{
    DMatrix, DVector, Isometry2, Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion,
    Vector2, Vector3,
};

/// The paper's §4–5 stack: unicycle, target (6, 3), `[Bearing(λ = 1), Range]`.
pub fn paper_stack() -> Stack {
    let sensors = vec![
        Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0),
        Sensor::new(SensorModel::Range, 0),
    ];
    Stack::new(Robot::unicycle(), vec![[6.0, 3.0, 0.0]], sensors).unwrap()
}

/// The paper's scenario through the general path: s* = (0, 2), dt 0.01, tolerance 1e-3.
pub fn paper_scenario(gain: DMatrix<f64>, duration: f64) -> StackScenario {
    let stack = paper_stack();
    let c = StackController::new(
        &stack,
        gain,
        DVector::from_vec(vec![0.0, 2.0]),
        Inversion::Auto,
        1e8,
        1e-3,
    )
    .unwrap();
    StackScenario::new(stack, c, &[0.0, 0.0, 0.0], 0.01, duration, 1e-3, 0.0).unwrap()
}

/// A planar custom robot: `ξ = (u₁/2 + u₂, u₁, u₁/5 − 0.3 u₂)`.
pub fn custom_planar() -> Robot {
    Robot::custom(
        Space::Planar,
        DMatrix::from_row_slice(3, 2, &[0.5, 1.0, 1.0, 0.0, 0.2, -0.3]),
    )
    .unwrap()
}

/// A spatial custom robot with 4 inputs mixing rotation and translation.
pub fn custom_spatial() -> Robot {
    #[rustfmt::skip]
    let m = DMatrix::from_row_slice(6, 4, &[
        0.0, 1.0, 0.0, 0.2,
        0.3, 0.0, 1.0, 0.0,
        1.0, 0.0, 0.0, -0.4,
        1.0, 0.0, 0.5, 0.0,
        0.0, 0.2, 0.0, 1.0,
        0.0, -0.5, 0.3, 0.0,
    ]);
    Robot::custom(Space::Spatial, m).unwrap()
}

/// The optical mount turned by a further small rotation `r` (body axes) and moved to `t`.
pub fn tilted_optical(t: [f64; 3], r: [f64; 3]) -> Mount {
    let rm = Rotation3::from_scaled_axis(Vector3::from(r))
        * Rotation3::from_matrix_unchecked(*Mount::optical().rotation());
    let a = rm.scaled_axis();
    Mount::from_vector(Space::Spatial, &[t[0], t[1], t[2], a.x, a.y, a.z]).unwrap()
}

/// Every planar model, each with the identity and a non-identity mount, on two landmarks.
pub fn planar_stack(robot: Robot) -> Stack {
    let m1 = Mount::from_vector(Space::Planar, &[0.3, -0.1, 0.2]).unwrap();
    let m2 = Mount::from_vector(Space::Planar, &[-0.2, 0.5, 1.0]).unwrap();
    let sensors = vec![
        Sensor::new(SensorModel::Bearing { focal_length: 1.0 }, 0),
        Sensor::new(SensorModel::Bearing { focal_length: 0.8 }, 1).with_mount(m1),
        Sensor::new(SensorModel::Range, 0),
        Sensor::new(SensorModel::Range, 1).with_mount(m2),
    ];
    Stack::new(robot, vec![[8.0, 3.0, 0.0], [7.0, -2.0, 99.0]], sensors).unwrap()
}

/// Every spatial model, with the default optical, a tilted-and-offset optical, the identity
/// and a general mount, on three landmarks.
pub fn spatial_stack(robot: Robot) -> Stack {
    let sensors = vec![
        Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, 0),
        Sensor::new(SensorModel::ImagePoint { focal_length: 1.5 }, 1)
            .with_mount(tilted_optical([0.2, 0.1, 0.3], [0.1, -0.2, 0.15])),
        Sensor::new(SensorModel::Range, 2).with_mount(
            Mount::from_vector(Space::Spatial, &[0.1, -0.3, 0.2, 0.3, -0.2, 0.1]).unwrap(),
        ),
        Sensor::new(SensorModel::Range, 0),
    ];
    Stack::new(
        robot,
        vec![[6.0, 3.0, 1.0], [5.0, -2.0, -1.0], [7.0, 0.5, 2.0]],
        sensors,
    )
    .unwrap()
}

pub fn iso3(pose: &[f64]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(pose[0], pose[1], pose[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(pose[3], pose[4], pose[5])),
    )
}

/// `g · exp(t ξ̂)` for a constant body twist `ξ = (ω, v)`, in closed form, as a pose vector.
pub fn flow(space: Space, pose: &[f64], xi: &DVector<f64>, t: f64) -> Vec<f64> {
    match space {
        Space::Planar => {
            let (w, v) = (xi[0] * t, Vector2::new(xi[1], xi[2]) * t);
            let (a, b) = if w.abs() < 1e-12 {
                (1.0, 0.0)
            } else {
                (w.sin() / w, (1.0 - w.cos()) / w)
            };
            let step = Isometry2::new(Vector2::new(a * v.x - b * v.y, b * v.x + a * v.y), w);
            let g = Isometry2::new(Vector2::new(pose[0], pose[1]), pose[2]) * step;
            // Keep the heading continuous with the start (no wrap), like the loop's θ.
            vec![g.translation.x, g.translation.y, pose[2] + w]
        }
        Space::Spatial => {
            let (w, v) = (
                Vector3::new(xi[0], xi[1], xi[2]) * t,
                Vector3::new(xi[3], xi[4], xi[5]) * t,
            );
            // exp on se(3): translation V(ω) v with V = I + (1 − cos θ)/θ² ω̂ + (θ − sin θ)/θ³ ω̂².
            let th = w.norm();
            let wh = w.cross_matrix();
            let vm = if th < 1e-9 {
                Matrix3::identity() + wh * 0.5
            } else {
                Matrix3::identity()
                    + wh * ((1.0 - th.cos()) / (th * th))
                    + wh * wh * ((th - th.sin()) / (th * th * th))
            };
            let step = Isometry3::from_parts(
                Translation3::from(vm * v),
                UnitQuaternion::from_scaled_axis(w),
            );
            let g = iso3(pose) * step;
            spatial_pose_vector(&g.rotation, &g.translation.vector)
        }
    }
}

/// Central difference of `f` along `t`.
pub fn central(f: impl Fn(f64) -> DVector<f64>, h: f64) -> DVector<f64> {
    (f(h) - f(-h)) / (2.0 * h)
}

/// Max |a − b| / (1 + max |b|).
pub fn rel(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    (a - b).amax() / (1.0 + b.amax())
}

pub fn vrel(a: &DVector<f64>, b: &DVector<f64>) -> f64 {
    (a - b).amax() / (1.0 + b.amax())
}

/// Deterministic pseudo-random numbers in [0, 1) (SplitMix64), shared with the other tests.
pub use crate::testing::uniform;

/// A non-symmetric positive-definite `n × n` gain: `diag(d) + skew`, symmetric part `diag(d)`
/// plus a small symmetric perturbation.
pub fn skewed_gain(n: usize, seed: u64) -> DMatrix<f64> {
    let mut r = uniform(seed);
    let mut k = DMatrix::zeros(n, n);
    for i in 0..n {
        k[(i, i)] = 0.6 + 0.8 * r();
        for j in 0..i {
            let (skew, sym) = (0.6 * (r() - 0.5), 0.1 * (r() - 0.5));
            k[(i, j)] = sym + skew;
            k[(j, i)] = sym - skew;
        }
    }
    k
}

/// The free flyer facing a 0.6 m square of four image points 2 m ahead (λ = 1), each with
/// the field of view `fov` if given.
pub fn square_of_points(fov: Option<f64>) -> Stack {
    let point = |l| {
        let s = Sensor::new(SensorModel::ImagePoint { focal_length: 1.0 }, l);
        match fov {
            Some(f) => s.with_fov(f),
            None => s,
        }
    };
    Stack::new(
        Robot::free_flyer(),
        vec![
            [2.0, 0.3, 0.3],
            [2.0, -0.3, 0.3],
            [2.0, -0.3, -0.3],
            [2.0, 0.3, -0.3],
        ],
        (0..4).map(point).collect(),
    )
    .unwrap()
}
