//! Covariance helpers: SPD checks, symmetrisation, KL divergence, transport between frames.
//!
//! All 6×6 covariances are over ξ = [ρ; φ] (translation first), right (body-frame) perturbations,
//! in SI units (m², rad², m·rad) — DESIGN §3.

use nalgebra::{Cholesky, Const, Matrix3, Matrix6, SMatrix, SymmetricEigen};

use super::se3::Se3;

/// A 6×6 covariance of a body-frame SE(3) perturbation.
pub type Cov6 = Matrix6<f64>;

/// KL regulariser added to a Monte Carlo label before it is inverted (DESIGN §4):
/// `Ȳ_reg = Ȳ + diag(λ_t I₃, λ_r I₃)`. The training code uses the same numbers.
pub const LABEL_REGULARISER_TRANSLATION: f64 = 1e-6; // m²
pub const LABEL_REGULARISER_ROTATION: f64 = 1e-8; // rad²

/// Why a matrix is not a usable covariance.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CovarianceError {
    #[error("covariance contains a non-finite value")]
    NonFinite,
    #[error("covariance is not symmetric (max |A − Aᵀ| = {asymmetry:.3e})")]
    NotSymmetric { asymmetry: f64 },
    #[error("covariance is not positive definite (Cholesky failed)")]
    NotPositiveDefinite,
}

/// The 6 rows of `m` (row-major nesting, as the JSON APIs write matrices).
pub fn rows(m: &Cov6) -> [[f64; 6]; 6] {
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

/// The 36 entries of `m` row-major, as the proto fields and the store write matrices.
pub fn row_major(m: &Cov6) -> [f64; 36] {
    std::array::from_fn(|k| m[(k / 6, k % 6)])
}

/// `(A + Aᵀ)/2`.
pub fn symmetrize<const D: usize>(a: &SMatrix<f64, D, D>) -> SMatrix<f64, D, D> {
    (a + a.transpose()) * 0.5
}

/// Checks that `a` is finite, symmetric (to `1e-9·max|a|`) and positive definite, returning its
/// Cholesky factor.
pub fn check_spd<const D: usize>(
    a: &SMatrix<f64, D, D>,
) -> Result<Cholesky<f64, Const<D>>, CovarianceError> {
    if a.iter().any(|v| !v.is_finite()) {
        return Err(CovarianceError::NonFinite);
    }
    let asymmetry = (a - a.transpose()).amax();
    if asymmetry > 1e-9 * a.amax().max(f64::MIN_POSITIVE) {
        return Err(CovarianceError::NotSymmetric { asymmetry });
    }
    Cholesky::new(symmetrize(a)).ok_or(CovarianceError::NotPositiveDefinite)
}

pub fn is_spd<const D: usize>(a: &SMatrix<f64, D, D>) -> bool {
    check_spd(a).is_ok()
}

/// KL(N(0, P) ‖ N(0, Q)) = ½ [tr(Q⁻¹P) − D + ln det Q − ln det P], for SPD P and Q (nats).
pub fn kl_divergence<const D: usize>(
    p: &SMatrix<f64, D, D>,
    q: &SMatrix<f64, D, D>,
) -> Result<f64, CovarianceError> {
    let lp = check_spd(p)?;
    let lq = check_spd(q)?;
    let log_det = |c: &Cholesky<f64, Const<D>>| {
        2.0 * c.l_dirty().diagonal().iter().map(|v| v.ln()).sum::<f64>()
    };
    let trace = lq.solve(p).trace();
    Ok(0.5 * (trace - D as f64 + log_det(&lq) - log_det(&lp)))
}

/// `Ȳ_reg = Ȳ + diag(λ_t I₃, λ_r I₃)` (DESIGN §4), the form in which a Monte Carlo label is
/// inverted by the KL metric and by the training loss.
pub fn regularise_label(label: &Cov6) -> Cov6 {
    let mut out = *label;
    for i in 0..3 {
        out[(i, i)] += LABEL_REGULARISER_TRANSLATION;
        out[(i + 3, i + 3)] += LABEL_REGULARISER_ROTATION;
    }
    out
}

/// `A Σ Aᵀ`, symmetrised against rounding.
pub fn transform(sigma: &Cov6, a: &Matrix6<f64>) -> Cov6 {
    symmetrize(&(a * sigma * a.transpose()))
}

/// Body-frame covariance of `world_from_body` → covariance of the left perturbation about the
/// **world origin**: `Ad_T Σ Ad_Tᵀ`, since `T·Exp(ξ) = Exp(Ad_T ξ)·T`. Only right where a residual
/// is defined about the world origin; far from it this adds the lever arm `[t]× Σ_φφ [t]×ᵀ`.
pub fn body_to_world_origin(world_from_body: &Se3, sigma_body: &Cov6) -> Cov6 {
    transform(sigma_body, &world_from_body.adjoint())
}

/// Inverse of [`body_to_world_origin`]: `Ad_T⁻¹ Σ Ad_T⁻ᵀ`.
pub fn world_origin_to_body(world_from_body: &Se3, sigma_world: &Cov6) -> Cov6 {
    transform(sigma_world, &world_from_body.inverse().adjoint())
}

/// `blockdiag(R, R)`.
pub fn rotation_blockdiag(r: &Matrix3<f64>) -> Matrix6<f64> {
    let mut b = Matrix6::zeros();
    b.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
    b.fixed_view_mut::<3, 3>(3, 3).copy_from(r);
    b
}

/// Body-frame covariance → the same uncertainty expressed in **world axes at the pose** (the ROS
/// `PoseWithCovariance` convention): `B Σ Bᵀ`, `B = blockdiag(R, R)`. No lever arm.
pub fn body_to_world_axes(world_from_body: &Se3, sigma_body: &Cov6) -> Cov6 {
    transform(
        sigma_body,
        &rotation_blockdiag(world_from_body.rotation.matrix()),
    )
}

/// Inverse of [`body_to_world_axes`].
pub fn world_axes_to_body(world_from_body: &Se3, sigma_world_axes: &Cov6) -> Cov6 {
    transform(
        sigma_world_axes,
        &rotation_blockdiag(&world_from_body.rotation.matrix().transpose()),
    )
}

/// The inverse of a symmetric positive semi-definite matrix with its eigenvalues raised to at
/// least `floor_ratio · λ_max` first: finite and SPD even where `h` is singular. Along a direction
/// that `h` does not constrain, the result is large (`1 / (floor_ratio·λ_max)`) instead of Inf.
#[derive(Debug, Clone, Copy)]
pub struct FlooredInverse {
    pub inverse: Cov6,
    /// Eigenvalues of `h`, ascending.
    pub eigenvalues: [f64; 6],
    /// Eigenvectors of `h` (columns), in the order of `eigenvalues`.
    pub eigenvectors: Matrix6<f64>,
    /// How many eigenvalues were raised to the floor.
    pub floored: usize,
}

/// See [`FlooredInverse`]. Returns `None` when `h` is not finite or has no positive eigenvalue.
pub fn floored_inverse(h: &Cov6, floor_ratio: f64) -> Option<FlooredInverse> {
    if h.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let eig = SymmetricEigen::new(symmetrize(h));
    let mut order: [usize; 6] = [0, 1, 2, 3, 4, 5];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let lambda_max = eig.eigenvalues[order[5]];
    if lambda_max <= 0.0 {
        return None;
    }
    let floor = floor_ratio * lambda_max;
    let mut eigenvalues = [0.0; 6];
    let mut eigenvectors = Matrix6::zeros();
    let mut inverse = Cov6::zeros();
    let mut floored = 0;
    for (k, &i) in order.iter().enumerate() {
        let v = eig.eigenvectors.column(i);
        eigenvalues[k] = eig.eigenvalues[i];
        eigenvectors.set_column(k, &v);
        let lambda = if eig.eigenvalues[i] < floor {
            floored += 1;
            floor
        } else {
            eig.eigenvalues[i]
        };
        inverse += v * v.transpose() / lambda;
    }
    Some(FlooredInverse {
        inverse: symmetrize(&inverse),
        eigenvalues,
        eigenvectors,
        floored,
    })
}
