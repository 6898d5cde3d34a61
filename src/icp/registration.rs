//! Gauss-Newton point-to-plane ICP on SE(3), and the Censi-style covariance σ̂²H⁻¹ at its result.

use nalgebra::{Matrix6, Point3, Vector6};

use super::constraints::Conditioning;
use super::correspondences::CorrespondenceCache;
use super::error::require_finite;
use super::linearize::{NormalEquations, linearize_cached};
use super::{IcpConfig, IcpError, Target};
use crate::geometry::covariance::{Cov6, floored_inverse};
use crate::geometry::{Se3, Tangent};

/// Eigenvalues of H below `COVARIANCE_FLOOR_RATIO · λ_max` are raised to that floor before
/// H is inverted for the covariance: σ̂²H⁻¹ is then finite (and huge) along a direction the scene
/// does not constrain, never Inf or NaN. Small enough not to touch any constrained direction.
pub const COVARIANCE_FLOOR_RATIO: f64 = 1e-12;

/// σ̂² is at least this (m², i.e. 1 µm): a noise-free fit still gets an SPD covariance.
pub const MIN_RESIDUAL_VARIANCE: f64 = 1e-12;

/// The outcome of one registration. Covariances are over the right perturbation of
/// `target_from_source` (the source/sensor frame), translation first, SI units (DESIGN §3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpResult {
    /// The estimate: maps source points into the target frame.
    pub target_from_source: Se3,
    /// The last update was below both tolerances.
    pub converged: bool,
    /// Gauss-Newton updates applied.
    pub iterations: usize,
    /// Inlier correspondences at the returned pose. When converged, this, `rmse`, `hessian` and
    /// `covariance` come from the last linearisation, one sub-tolerance step before the returned
    /// pose; otherwise from a linearisation at the returned pose itself.
    pub inliers: usize,
    /// `inliers / source points`.
    pub inlier_ratio: f64,
    /// √(Σ r² / inliers) at the returned pose (m).
    pub rmse: f64,
    /// H = Σ w JᵀJ at the returned pose.
    pub hessian: Matrix6<f64>,
    /// Censi-style σ̂² H⁻¹ at the returned pose, see [`hessian_covariance`].
    pub covariance: Cov6,
    /// σ̂² = Σ w r² / (inliers − 6) (m²), at least [`MIN_RESIDUAL_VARIANCE`].
    pub residual_variance: f64,
    /// `condition < degeneracy_ratio`: some direction is (nearly) unconstrained — a corridor's axis.
    pub degenerate: bool,
    /// λ_min/λ_max of the range-scaled Hessian (1 = isotropic, 0 = singular).
    pub condition: f64,
    /// Unit eigenvector of λ_min of the range-scaled Hessian, `[ρ; φ·L]` (translation first).
    pub weakest_direction: Vector6<f64>,
}

/// σ̂²H⁻¹ and the conditioning of the normal equations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HessianCovariance {
    pub covariance: Cov6,
    pub residual_variance: f64,
    pub condition: f64,
    pub weakest_direction: Vector6<f64>,
    /// The range-scaled eigen-analysis behind `condition` (and the labels' inlier rule).
    pub conditioning: Conditioning,
}

/// Censi-style covariance σ̂²H⁻¹ of normal equations (`None` if H has no positive eigenvalue),
/// with H floored at [`COVARIANCE_FLOOR_RATIO`].
///
/// The conditioning is judged on the range-scaled Hessian ([`Conditioning`]), L the RMS range of
/// the inlier source points.
pub fn hessian_covariance(eq: &NormalEquations) -> Option<HessianCovariance> {
    let inv = floored_inverse(&eq.hessian, COVARIANCE_FLOOR_RATIO)?;
    let dof = eq.inliers.saturating_sub(6).max(1) as f64;
    let residual_variance = (eq.weighted_sum_squared / dof).max(MIN_RESIDUAL_VARIANCE);
    let conditioning = Conditioning::new(
        &eq.hessian,
        Conditioning::lever_of(eq.sum_range_squared, eq.inliers),
    )?;
    Some(HessianCovariance {
        covariance: inv.inverse * residual_variance,
        residual_variance,
        condition: conditioning.condition(),
        weakest_direction: conditioning.weakest_direction(),
        conditioning,
    })
}

/// Registers `source` (points in the source frame, finite) to `target`, starting from
/// `initial` = target_from_source.
pub fn register(
    source: &[Point3<f32>],
    target: &Target,
    initial: &Se3,
    config: &IcpConfig,
) -> Result<IcpResult, IcpError> {
    config.validate().map_err(IcpError::InvalidConfig)?;
    check_inputs(source, target, initial, config)?;
    let mut pose = *initial;
    let mut converged = false;
    let mut iterations = 0;
    let mut cache = CorrespondenceCache::new(source.len());
    let mut eq = linearize_cached(source, target, &pose, config, &mut cache);
    loop {
        if eq.inliers < config.min_correspondences {
            return Err(IcpError::TooFewCorrespondences {
                found: eq.inliers,
                min: config.min_correspondences,
                iteration: iterations,
                max_distance: config.max_correspondence_distance,
            });
        }
        if iterations == config.max_iterations {
            break;
        }
        let delta = solve(&eq).ok_or(IcpError::NonFinite {
            what: "Gauss-Newton system",
            count: 1,
        })?;
        pose = pose * Se3::exp(&delta);
        iterations += 1;
        if delta.fixed_rows::<3>(0).norm() < config.translation_tolerance
            && delta.fixed_rows::<3>(3).norm() < config.rotation_tolerance
        {
            // The step was below tolerance: `eq` describes the returned pose to within it.
            converged = true;
            break;
        }
        eq = linearize_cached(source, target, &pose, config, &mut cache);
    }
    let hc = hessian_covariance(&eq).ok_or(IcpError::TooFewCorrespondences {
        found: eq.inliers,
        min: config.min_correspondences,
        iteration: iterations,
        max_distance: config.max_correspondence_distance,
    })?;
    Ok(IcpResult {
        target_from_source: pose,
        converged,
        iterations,
        inliers: eq.inliers,
        inlier_ratio: eq.inliers as f64 / source.len() as f64,
        rmse: (eq.sum_squared / eq.inliers as f64).sqrt(),
        hessian: eq.hessian,
        covariance: hc.covariance,
        residual_variance: hc.residual_variance,
        degenerate: hc.condition < config.degeneracy_ratio,
        condition: hc.condition,
        weakest_direction: hc.weakest_direction,
    })
}

/// δ = −H⁻¹g by Cholesky; where H is not positive definite, the truncated pseudo-inverse: no step
/// along eigen-directions with λ < `COVARIANCE_FLOOR_RATIO · λ_max` (the scene does not constrain
/// them, so any step there would be noise). `None` when H or g is not finite.
fn solve(eq: &NormalEquations) -> Option<Tangent> {
    let delta = match eq.hessian.cholesky() {
        Some(c) => -c.solve(&eq.gradient),
        None => {
            let f = floored_inverse(&eq.hessian, COVARIANCE_FLOOR_RATIO)?;
            let floor = COVARIANCE_FLOOR_RATIO * f.eigenvalues[5];
            let mut delta = Tangent::zeros();
            for (k, &lambda) in f.eigenvalues.iter().enumerate() {
                if lambda > floor {
                    let v = f.eigenvectors.column(k);
                    delta -= v * (v.dot(&eq.gradient) / lambda);
                }
            }
            delta
        }
    };
    delta.iter().all(|v| v.is_finite()).then_some(delta)
}

fn check_inputs(
    source: &[Point3<f32>],
    target: &Target,
    initial: &Se3,
    config: &IcpConfig,
) -> Result<(), IcpError> {
    if source.len() < config.min_correspondences {
        return Err(IcpError::TooFewSourcePoints {
            got: source.len(),
            min: config.min_correspondences,
        });
    }
    if target.len() < config.min_correspondences {
        return Err(IcpError::TooFewTargetPoints {
            got: target.len(),
            min: config.min_correspondences,
        });
    }
    require_finite(source, "source points")?;
    let m = initial.to_matrix();
    let bad = m.iter().filter(|v| !v.is_finite()).count();
    if bad > 0 {
        return Err(IcpError::NonFinite {
            what: "initial pose",
            count: bad,
        });
    }
    Ok(())
}
