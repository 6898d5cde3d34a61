//! The nominal state, the 18-dimensional error state and the maps between them.
//!
//! Nominal: `R ∈ SO(3)` (`world_from_sensor`) and `[p, v, a, ω, ω̇] ∈ R¹⁵` — p, v, a in world
//! axes, ω, ω̇ in body (sensor) axes (DESIGN §4).
//!
//! Error state δx ∈ R¹⁸, in this order (the offsets below):
//! ```text
//!   δp (0..3)  δv (3..6)  δa (6..9)       world axes, additive:  p = p̂ + δp, …
//!   δθ (9..12)                            right (body) rotation: R = R̂·Exp(δθ)
//!   δω (12..15)  δω̇ (15..18)              body axes, additive:   ω = ω̂ + δω, …
//! ```
//! The pose part maps to the body-frame SE(3) perturbation of DESIGN §3 as
//! `T̂⁻¹·T = [Exp(δθ), R̂ᵀδp]`, i.e. ξ = [ρ; φ] ≈ [R̂ᵀδp; δθ] (exactly so in R³×SO(3)).

use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, Vector3};

use crate::geometry::{Se3, so3};

/// Dimension of the error state.
pub const ERROR_DIM: usize = 18;
/// Offset of δp (world axes, m).
pub const POSITION: usize = 0;
/// Offset of δv (world axes, m/s).
pub const VELOCITY: usize = 3;
/// Offset of δa (world axes, m/s²).
pub const ACCELERATION: usize = 6;
/// Offset of δθ (body axes, rad; `R = R̂·Exp(δθ)`).
pub const ROTATION: usize = 9;
/// Offset of δω (body axes, rad/s).
pub const ANGULAR_VELOCITY: usize = 12;
/// Offset of δω̇ (body axes, rad/s²).
pub const ANGULAR_ACCELERATION: usize = 15;

/// An error-state vector δx (see the module docs for the order).
pub type ErrorVector = SVector<f64, ERROR_DIM>;
/// An 18×18 error-state covariance or Jacobian.
pub type ErrorMatrix = SMatrix<f64, ERROR_DIM, ERROR_DIM>;

/// The nominal (mean) state of the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NominalState {
    /// `world_from_sensor` rotation.
    pub rotation: Rotation3<f64>,
    /// Sensor origin in the world (m).
    pub position: Vector3<f64>,
    /// World axes (m/s).
    pub velocity: Vector3<f64>,
    /// World axes (m/s²).
    pub acceleration: Vector3<f64>,
    /// Body axes (rad/s): `Ṙ = R·[ω]×`.
    pub angular_velocity: Vector3<f64>,
    /// Body axes (rad/s²).
    pub angular_acceleration: Vector3<f64>,
}

impl NominalState {
    /// A state at `pose` with all derivatives zero.
    pub fn at_rest(pose: &Se3) -> Self {
        Self {
            rotation: pose.rotation,
            position: pose.translation,
            velocity: Vector3::zeros(),
            acceleration: Vector3::zeros(),
            angular_velocity: Vector3::zeros(),
            angular_acceleration: Vector3::zeros(),
        }
    }

    /// The pose `world_from_sensor`.
    pub fn pose(&self) -> Se3 {
        Se3::new(self.rotation, self.position)
    }

    /// `x̂ ⊞ δx`: additive in p, v, a, ω, ω̇; `R = R̂·Exp(δθ)`.
    pub fn inject(&self, dx: &ErrorVector) -> Self {
        Self {
            rotation: self.rotation * so3::exp(&block(dx, ROTATION)),
            position: self.position + block(dx, POSITION),
            velocity: self.velocity + block(dx, VELOCITY),
            acceleration: self.acceleration + block(dx, ACCELERATION),
            angular_velocity: self.angular_velocity + block(dx, ANGULAR_VELOCITY),
            angular_acceleration: self.angular_acceleration + block(dx, ANGULAR_ACCELERATION),
        }
    }

    /// `x ⊟ x̂` (`self` = x): the δx with `x̂ ⊞ δx = x`, δθ = Log(R̂ᵀR).
    pub fn difference(&self, reference: &Self) -> ErrorVector {
        let mut dx = ErrorVector::zeros();
        let rot = so3::log(&(reference.rotation.inverse() * self.rotation));
        let parts = [
            (POSITION, self.position - reference.position),
            (VELOCITY, self.velocity - reference.velocity),
            (ACCELERATION, self.acceleration - reference.acceleration),
            (ROTATION, rot),
            (
                ANGULAR_VELOCITY,
                self.angular_velocity - reference.angular_velocity,
            ),
            (
                ANGULAR_ACCELERATION,
                self.angular_acceleration - reference.angular_acceleration,
            ),
        ];
        for (offset, v) in parts {
            dx.fixed_rows_mut::<3>(offset).copy_from(&v);
        }
        dx
    }

    /// Pulls the rotation back onto SO(3) after many products (one Newton–Schulz step,
    /// `R ← R·(3I − RᵀR)/2`, quadratic in the drift, which stays ~1e-15 per step).
    pub(crate) fn reorthonormalise(&mut self) {
        let r = *self.rotation.matrix();
        let fixed = r * (Matrix3::identity() * 3.0 - r.transpose() * r) * 0.5;
        self.rotation = Rotation3::from_matrix_unchecked(fixed);
    }
}

fn block(dx: &ErrorVector, offset: usize) -> Vector3<f64> {
    dx.fixed_rows::<3>(offset).into_owned()
}
