//! The actuation map `M : U → 𝔤` (paper §3.4): the constant matrix taking the robot's
//! inputs `u ∈ ℝᵐ` to its body twist `ξ = M u`, rows ordered `(ω, v)` like `J_ℓ`'s columns.
//! Fully actuated robots have `m = dim 𝔤` and `M` invertible; underactuated ones (the
//! paper's unicycle, §4) have `m < dim 𝔤`. `M` must have full column rank, otherwise two
//! inputs move the robot alike and no law can tell them apart.

use super::Space;
use crate::actuation::unicycle_actuation;
use crate::controller::{binary_exponent, times_pow2};
use crate::error::{EvsError, Result};
use nalgebra::DMatrix;

/// What kind of robot a [`Robot`] is; only its name for the bindings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Kind {
    Unicycle,
    Omnidirectional,
    FreeFlyer,
    Custom,
}

/// A kinematic robot actuated in the body frame: its configuration space and its `M`.
#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    space: Space,
    actuation: DMatrix<f64>,
    kind: Kind,
}

impl Robot {
    /// The paper's rolling penny (§4): `u = (v, ω)`, forward speed (m/s) and turn rate
    /// (rad/s); `M = [[0, 1], [1, 0], [0, 0]]`, so `ξ = (u₂, u₁, 0)`.
    pub fn unicycle() -> Robot {
        let m = unicycle_actuation();
        Robot {
            space: Space::Planar,
            actuation: DMatrix::from_column_slice(3, 2, m.as_slice()),
            kind: Kind::Unicycle,
        }
    }

    /// A planar robot that commands its body twist directly: `M = I₃`, `u = (ω, v_x, v_y)`.
    pub fn omnidirectional() -> Robot {
        Robot {
            space: Space::Planar,
            actuation: DMatrix::identity(3, 3),
            kind: Kind::Omnidirectional,
        }
    }

    /// A rigid body that commands its body twist directly: `M = I₆`, `u = (ω, v)`.
    pub fn free_flyer() -> Robot {
        Robot {
            space: Space::Spatial,
            actuation: DMatrix::identity(6, 6),
            kind: Kind::FreeFlyer,
        }
    }

    /// Any constant `M` of `twist_dim × m` with `1 ≤ m ≤ twist_dim`, finite, of full column
    /// rank: the numerical rank, by SVD with numpy's `matrix_rank` tolerance
    /// `σ_max · max(rows, cols) · ε`, of `M` with each column scaled by a power of two to a
    /// largest |entry| in `[1, 2)`. Scaling a column changes neither the rank nor (being a
    /// power of two) any digit, so the verdict is the same for `M` in any units, and no
    /// entry's size (up to `f64::MAX`) overflows the SVD; a zero column is rank-deficient.
    pub fn custom(space: Space, actuation: DMatrix<f64>) -> Result<Robot> {
        let (rows, m) = actuation.shape();
        if rows != space.twist_dim() || m == 0 || m > rows {
            return Err(EvsError::Shape {
                name: "actuation",
                got: format!("{rows} × {m}"),
                expected: format!(
                    "{} × m with 1 ≤ m ≤ {} ({} twist rows (ω, v))",
                    space.twist_dim(),
                    space.twist_dim(),
                    space.name()
                ),
            });
        }
        if actuation.iter().any(|x| !x.is_finite()) {
            return Err(EvsError::invalid(
                "actuation",
                format!("{:?}", actuation.as_slice()),
                "must be finite",
            ));
        }
        let mut unit = actuation.clone();
        for mut column in unit.column_iter_mut() {
            let top = column.amax();
            if top > 0.0 {
                let e = binary_exponent(top);
                column.apply(|x| *x = times_pow2(*x, -e));
            }
        }
        let sv = unit.singular_values();
        let tol = sv.max() * rows as f64 * f64::EPSILON;
        let rank = sv.iter().filter(|&&s| s > tol).count();
        if rank < m {
            return Err(EvsError::invalid(
                "actuation",
                format!("{:?} (column-major)", actuation.as_slice()),
                format!("singular: rank {rank} < {m} inputs (M must have full column rank)"),
            ));
        }
        Ok(Robot {
            space,
            actuation,
            kind: Kind::Custom,
        })
    }

    pub fn space(&self) -> Space {
        self.space
    }

    /// `M`, `twist_dim × inputs`.
    pub fn actuation(&self) -> &DMatrix<f64> {
        &self.actuation
    }

    /// `m = dim U`.
    pub fn inputs(&self) -> usize {
        self.actuation.ncols()
    }

    /// `"unicycle"`, `"omnidirectional"`, `"free_flyer"` or `"custom"`.
    pub fn name(&self) -> &'static str {
        match self.kind {
            Kind::Unicycle => "unicycle",
            Kind::Omnidirectional => "omnidirectional",
            Kind::FreeFlyer => "free_flyer",
            Kind::Custom => "custom",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn named_robots_have_the_papers_maps() {
        let u = Robot::unicycle();
        assert_eq!((u.space(), u.inputs()), (Space::Planar, 2));
        // ξ = M (v, ω) = (ω, v, 0).
        assert_eq!(
            (u.actuation() * nalgebra::DVector::from_vec(vec![2.0, 3.0])).as_slice(),
            &[3.0, 2.0, 0.0]
        );
        assert_eq!(
            Robot::omnidirectional().actuation(),
            &DMatrix::identity(3, 3)
        );
        assert_eq!(Robot::free_flyer().actuation(), &DMatrix::identity(6, 6));
        assert_eq!(Robot::free_flyer().name(), "free_flyer");
    }

    #[test]
    fn custom_actuation_is_validated() {
        // A planar robot that can only turn and drive sideways.
        let m = DMatrix::from_row_slice(3, 2, &[1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        assert_eq!(Robot::custom(Space::Planar, m).unwrap().inputs(), 2);
        let shape =
            |r, c| Robot::custom(Space::Planar, DMatrix::from_element(r, c, 1.0)).unwrap_err();
        assert!(matches!(
            shape(2, 2),
            EvsError::Shape {
                name: "actuation",
                ..
            }
        ));
        assert!(matches!(shape(3, 4), EvsError::Shape { .. }));
        assert!(matches!(shape(3, 0), EvsError::Shape { .. }));
        let singular = Robot::custom(
            Space::Planar,
            DMatrix::from_row_slice(3, 2, &[1.0, 2.0, 0.0, 0.0, 1.0, 2.0]),
        )
        .unwrap_err();
        assert!(singular.to_string().contains("singular"), "{singular}");
        assert!(
            Robot::custom(Space::Spatial, DMatrix::zeros(6, 1))
                .unwrap_err()
                .to_string()
                .contains("singular")
        );
        // Full column rank at any scale, in any units: entries up to f64::MAX and columns
        // 1e600 apart in size.
        let big = DMatrix::from_row_slice(3, 2, &[1e308, 0.0, 0.0, 1e308, 1e308, -1e308]);
        assert_eq!(Robot::custom(Space::Planar, big).unwrap().inputs(), 2);
        let m = f64::MAX;
        let spread = DMatrix::from_row_slice(3, 2, &[m, 3e-300, 0.0, 1e-300, m, 0.0]);
        assert!(Robot::custom(Space::Planar, spread).is_ok());
        assert!(Robot::custom(Space::Planar, DMatrix::from_element(3, 1, 5e-324)).is_ok());
        // Rank-deficient at any scale: the second column is twice the first.
        for scale in [1e-300, 1.0, 1e300] {
            let two = DMatrix::from_row_slice(3, 2, &[1.0, 2.0, 0.0, 0.0, 1.5, 3.0]) * scale;
            let e = Robot::custom(Space::Planar, two).unwrap_err().to_string();
            assert!(e.contains("singular: rank 1 < 2"), "{e}");
        }
        let mut zero_column = DMatrix::identity(6, 6);
        zero_column[(4, 4)] = 0.0;
        assert!(Robot::custom(Space::Spatial, zero_column).is_err());
        let mut nan = DMatrix::identity(6, 6);
        nan[(2, 3)] = f64::NAN;
        assert!(
            Robot::custom(Space::Spatial, nan)
                .unwrap_err()
                .to_string()
                .contains("finite")
        );
    }
}
