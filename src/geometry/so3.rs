//! SO(3): the rotation group, as `nalgebra::Rotation3<f64>`.
//!
//! Conventions (DESIGN §3): rotation vectors φ ∈ R³ in radians; `exp(φ) = I + sinθ/θ [φ]× + (1−cosθ)/θ² [φ]×²`
//! (Rodrigues) with θ = ‖φ‖. Every function is numerically safe near θ = 0 (Taylor series below
//! `SMALL_ANGLE`) and near θ = π (`log` goes through a unit quaternion, which has no singularity there).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// Below this angle (rad) closed forms are replaced by their Taylor series.
pub const SMALL_ANGLE: f64 = 1e-4;

/// `[v]×`, the skew-symmetric matrix with `[v]× w = v × w`.
pub fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The Rodrigues coefficients (sinθ/θ, (1−cosθ)/θ², (θ − sinθ)/θ³) with their series near zero.
fn coefficients(theta: f64) -> (f64, f64, f64) {
    if theta < SMALL_ANGLE {
        let t2 = theta * theta;
        (1.0 - t2 / 6.0, 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
    } else {
        let (s, c) = theta.sin_cos();
        let t2 = theta * theta;
        (s / theta, (1.0 - c) / t2, (theta - s) / (t2 * theta))
    }
}

/// Exp: R³ → SO(3).
pub fn exp(phi: &Vector3<f64>) -> Rotation3<f64> {
    let (a, b, _) = coefficients(phi.norm());
    let k = hat(phi);
    Rotation3::from_matrix_unchecked(Matrix3::identity() + k * a + k * k * b)
}

/// Log: SO(3) → R³, with ‖φ‖ ∈ [0, π]. Goes through the unit quaternion (w, v):
/// φ = 2·atan2(‖v‖, w)·v/‖v‖ with w ≥ 0, which stays well conditioned at θ = π where the
/// matrix formula (R − Rᵀ)/(2 sinθ) is 0/0.
pub fn log(rotation: &Rotation3<f64>) -> Vector3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(rotation);
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let n = v.norm();
    if n < 0.5 * SMALL_ANGLE {
        // θ = 2 asin(n) ≈ 2n (1 + n²/6); scale = θ/n.
        v * (2.0 / w) * (1.0 - n * n / (3.0 * w * w))
    } else {
        v * (2.0 * n.atan2(w) / n)
    }
}

/// Left Jacobian `J_l(φ) = I + (1−cosθ)/θ² [φ]× + (θ−sinθ)/θ³ [φ]×²`.
/// `Exp(φ + δ) ≈ Exp(J_l(φ) δ) Exp(φ)`. It is also the V matrix of SE(3) Exp.
pub fn left_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let (_, b, c) = coefficients(phi.norm());
    let k = hat(phi);
    Matrix3::identity() + k * b + k * k * c
}

/// Right Jacobian J_r(φ) = J_l(−φ). `Exp(φ + δ) ≈ Exp(φ) Exp(J_r(φ) δ)`.
pub fn right_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    left_jacobian(&-phi)
}

/// `J_l(φ)⁻¹ = I − ½[φ]× + (1/θ² − 1/(2θ·tan(θ/2))) [φ]×²`. Singular at θ = 2π only; at θ = π the
/// last coefficient is 1/π² (written with tan(θ/2), it has no 0/0 there).
pub fn left_jacobian_inverse(phi: &Vector3<f64>) -> Matrix3<f64> {
    let theta = phi.norm();
    let k = hat(phi);
    let d = if theta < SMALL_ANGLE {
        1.0 / 12.0 + theta * theta / 720.0
    } else {
        1.0 / (theta * theta) - 1.0 / (2.0 * theta * (0.5 * theta).tan())
    };
    Matrix3::identity() - k * 0.5 + k * k * d
}

/// J_r(φ)⁻¹ = J_l(−φ)⁻¹.
pub fn right_jacobian_inverse(phi: &Vector3<f64>) -> Matrix3<f64> {
    left_jacobian_inverse(&-phi)
}

/// Rotation angle of `rotation` in [0, π] (rad).
pub fn angle(rotation: &Rotation3<f64>) -> f64 {
    log(rotation).norm()
}
