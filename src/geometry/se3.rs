//! SE(3): rigid transforms `a_from_b` with tangent vectors ξ = [ρ; φ], **translation first**.
//!
//! Conventions (DESIGN §3):
//! - `Exp([ρ; φ]) = [Exp(φ), V(φ)ρ; 0, 1]` with V = J_l(φ) of SO(3).
//! - Errors and covariances are right (body-frame) perturbations: `T̂ = T̄·Exp(ξ)`, `ξ = Log(T̄⁻¹ T̂)`.
//! - `Ad_T = [[R, [t]×R], [0, R]]`, so that `T·Exp(ξ)·T⁻¹ = Exp(Ad_T ξ)`.
//! - Jacobians follow Barfoot, "State Estimation for Robotics" §7.1.5, whose ξ is also [ρ; φ]:
//!   `Exp(ξ + δ) ≈ Exp(J_l(ξ) δ)·Exp(ξ) ≈ Exp(ξ)·Exp(J_r(ξ) δ)`.

use std::ops::Mul;

use nalgebra::{Matrix3, Matrix4, Matrix6, Point3, Rotation3, Vector3, Vector6};

use super::so3;

/// A tangent vector of SE(3): `[ρ (m); φ (rad)]`.
pub type Tangent = Vector6<f64>;

/// A rigid transform. Name values by their frames: `map_from_scan`, `world_from_sensor`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Se3 {
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
}

/// Why a 4×4 matrix is not a rigid transform.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Se3Error {
    #[error("transform contains a non-finite value")]
    NonFinite,
    #[error("last row is not [0 0 0 1]")]
    BadLastRow,
    #[error("rotation block is not orthonormal with det +1 (‖RᵀR − I‖ = {deviation:.3e})")]
    NotARotation { deviation: f64 },
}

/// How far from orthonormal a rotation block read from text may be (KITTI files carry ~1e-6
/// rounding); it is re-orthonormalised on the way in.
pub const ROTATION_TOLERANCE: f64 = 1e-3;

impl Se3 {
    pub fn identity() -> Self {
        Self {
            rotation: Rotation3::identity(),
            translation: Vector3::zeros(),
        }
    }

    pub fn new(rotation: Rotation3<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    pub fn from_translation(translation: Vector3<f64>) -> Self {
        Self::new(Rotation3::identity(), translation)
    }

    /// Reads a homogeneous matrix, checking that it is rigid, and re-orthonormalises R (so that
    /// text-rounded poses stay in the group).
    pub fn from_matrix(m: &Matrix4<f64>) -> Result<Self, Se3Error> {
        if m.iter().any(|v| !v.is_finite()) {
            return Err(Se3Error::NonFinite);
        }
        let last = m.fixed_view::<1, 4>(3, 0);
        if (last - nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0)).amax() > 1e-9 {
            return Err(Se3Error::BadLastRow);
        }
        Self::from_rotation_translation(
            &m.fixed_view::<3, 3>(0, 0).into_owned(),
            &m.fixed_view::<3, 1>(0, 3).into_owned(),
        )
    }

    /// Builds from a 3×3 block (checked and re-orthonormalised) and a translation.
    pub fn from_rotation_translation(r: &Matrix3<f64>, t: &Vector3<f64>) -> Result<Self, Se3Error> {
        if r.iter().chain(t.iter()).any(|v| !v.is_finite()) {
            return Err(Se3Error::NonFinite);
        }
        let deviation = (r.transpose() * r - Matrix3::identity()).norm();
        // Written so that NaN fails: entries near f64::MAX overflow RᵀR to ∞ − ∞ (found by the
        // filter_request fuzz target, fuzz/artifacts/filter_request/).
        if !(deviation <= ROTATION_TOLERANCE && r.determinant() > 0.0) {
            return Err(Se3Error::NotARotation { deviation });
        }
        let rotation = if deviation < 1e-12 {
            Rotation3::from_matrix_unchecked(*r)
        } else {
            // Nearest rotation in the Frobenius sense: U Vᵀ of the SVD (det > 0 checked above).
            let svd = r.svd(true, true);
            let (u, v_t) = (svd.u.expect("u requested"), svd.v_t.expect("vᵀ requested"));
            Rotation3::from_matrix_unchecked(u * v_t)
        };
        Ok(Self::new(rotation, *t))
    }

    pub fn to_matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(self.rotation.matrix());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// `Exp: R⁶ → SE(3)`, ξ = [ρ; φ].
    pub fn exp(xi: &Tangent) -> Self {
        let rho = xi.fixed_rows::<3>(0).into_owned();
        let phi = xi.fixed_rows::<3>(3).into_owned();
        Self::new(so3::exp(&phi), so3::left_jacobian(&phi) * rho)
    }

    /// `Log: SE(3) → R⁶`, the inverse of [`Se3::exp`] for rotation angles in [0, π].
    pub fn log(&self) -> Tangent {
        let phi = so3::log(&self.rotation);
        let rho = so3::left_jacobian_inverse(&phi) * self.translation;
        Tangent::new(rho.x, rho.y, rho.z, phi.x, phi.y, phi.z)
    }

    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.inverse();
        Self::new(r_inv, -(r_inv * self.translation))
    }

    pub fn transform_point(&self, p: &Point3<f64>) -> Point3<f64> {
        self.rotation * p + self.translation
    }

    pub fn transform_vector(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * v
    }

    /// `Ad_T = [[R, [t]×R], [0, R]]` (translation-first ordering).
    pub fn adjoint(&self) -> Matrix6<f64> {
        let r = *self.rotation.matrix();
        let mut ad = Matrix6::zeros();
        ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        ad.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(so3::hat(&self.translation) * r));
        ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
        ad
    }

    /// Translation distance ‖t‖ (m) and rotation angle (rad) of this transform, e.g. of an error
    /// `reference⁻¹ · estimate`.
    pub fn magnitude(&self) -> (f64, f64) {
        (self.translation.norm(), so3::angle(&self.rotation))
    }
}

impl Mul for Se3 {
    type Output = Se3;
    /// Composition: `a_from_c = a_from_b * b_from_c`.
    fn mul(self, rhs: Se3) -> Se3 {
        Se3::new(
            self.rotation * rhs.rotation,
            self.rotation * rhs.translation + self.translation,
        )
    }
}

impl Mul<&Se3> for &Se3 {
    type Output = Se3;
    fn mul(self, rhs: &Se3) -> Se3 {
        *self * *rhs
    }
}

/// The Q(ρ, φ) block of the SE(3) left Jacobian (Barfoot eq. 7.86).
fn q_block(rho: &Vector3<f64>, phi: &Vector3<f64>) -> Matrix3<f64> {
    let theta = phi.norm();
    let (c1, c2, c3) = if theta < so3::SMALL_ANGLE {
        let t2 = theta * theta;
        (
            1.0 / 6.0 - t2 / 120.0,
            1.0 / 24.0 - t2 / 720.0,
            1.0 / 120.0 - t2 / 2520.0,
        )
    } else {
        let (s, c) = theta.sin_cos();
        let t2 = theta * theta;
        let t4 = t2 * t2;
        (
            (theta - s) / (t2 * theta),
            (t2 + 2.0 * c - 2.0) / (2.0 * t4),
            (2.0 * theta - 3.0 * s + theta * c) / (2.0 * t4 * theta),
        )
    };
    let p = so3::hat(phi);
    let r = so3::hat(rho);
    let pr = p * r;
    let rp = r * p;
    let prp = pr * p;
    r * 0.5 + (pr + rp + prp) * c1 + (p * pr + rp * p - prp * 3.0) * c2 + (prp * p + p * prp) * c3
}

/// SE(3) left Jacobian: `Exp(ξ + δ) ≈ Exp(J_l(ξ) δ)·Exp(ξ)`; `J_l = [[J_l(φ), Q], [0, J_l(φ)]]`.
pub fn left_jacobian(xi: &Tangent) -> Matrix6<f64> {
    let rho = xi.fixed_rows::<3>(0).into_owned();
    let phi = xi.fixed_rows::<3>(3).into_owned();
    let j = so3::left_jacobian(&phi);
    let mut out = Matrix6::zeros();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&j);
    out.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&q_block(&rho, &phi));
    out.fixed_view_mut::<3, 3>(3, 3).copy_from(&j);
    out
}

/// SE(3) right Jacobian: `Exp(ξ + δ) ≈ Exp(ξ)·Exp(J_r(ξ) δ)`; `J_r(ξ) = J_l(−ξ)`.
pub fn right_jacobian(xi: &Tangent) -> Matrix6<f64> {
    left_jacobian(&-xi)
}
