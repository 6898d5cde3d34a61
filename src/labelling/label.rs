//! What Algorithm 1 produces for one frame.

use serde::{Deserialize, Serialize};

use crate::geometry::Cov6;
use crate::geometry::se3::Tangent;

/// Outcome of one perturbed ICP run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunStats {
    /// ICP met both tolerances (not the same as ending near the reference).
    pub icp_converged: bool,
    /// Ended within the spec's converged thresholds of the reference (DESIGN §4).
    pub near_reference: bool,
    pub iterations: usize,
    pub inliers: usize,
    pub inlier_ratio: f64,
    /// Final point-to-plane RMSE (m).
    pub rmse: f64,
    /// Set when ICP failed outright; the sample is then the start offset itself.
    pub error: Option<String>,
    /// The model-free inlier flag of DESIGN §4 ([`crate::icp::is_inlier`] with the reference
    /// Hessian's conditioning and the spec's thresholds). `None` in labels made before the rule
    /// existed (they cannot be exported for training).
    #[serde(default)]
    pub inlier: Option<bool>,
}

/// The scans that built the map of a frame. Near the sequence ends the window is short:
/// `complete` is false and `first..=last` says what was used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct MapWindow {
    pub first: usize,
    pub last: usize,
    /// Scans in the map (frame k itself is never one of them).
    pub scans: usize,
    pub complete: bool,
}

/// Diagnostics of the scan at its reference pose: the Censi-style baseline's inputs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReferenceStats {
    pub inliers: usize,
    pub rmse: f64,
    pub residual_variance: f64,
    /// λ_min/λ_max of the range-scaled Hessian.
    pub condition: f64,
    pub degenerate: bool,
    /// Directions with λ/λ_max ≥ `degeneracy_ratio`: what the inlier rule projects onto (absent in
    /// labels made before the rule).
    #[serde(default)]
    pub constrained_directions: Option<usize>,
    /// λ_min/λ_max of the scan-only self-Hessian (absent in older labels).
    #[serde(default)]
    pub self_condition: Option<f64>,
}

/// Wall-clock seconds per stage.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Reading scans from disk.
    pub load: f64,
    /// Transforming, merging and voxelising the map, voxelising the scan.
    pub map_build: f64,
    /// Map normals and k-d tree.
    pub normals: f64,
    /// The n ICP runs.
    pub icp: f64,
}

/// A Monte Carlo label Y_k of one frame, sensor frame, SI units, translation first.
#[derive(Debug, Clone, PartialEq)]
pub struct Label {
    pub frame: usize,
    /// Y_k = 1/(n−1) Σ ξ_i ξ_iᵀ, about the reference (not the sample mean).
    pub covariance: Cov6,
    /// ξ_i = Log(T̄⁻¹ T̂_i), in sample order.
    pub samples: Vec<Tangent>,
    /// Mean of the samples.
    pub mean: Tangent,
    /// Fraction of runs with [`RunStats::near_reference`].
    pub converged_fraction: f64,
    /// 1 − the fraction of runs with [`RunStats::inlier`]: the observed outlier fraction.
    pub outlier_fraction: f64,
    /// One per sample, in sample order.
    pub runs: Vec<RunStats>,
    /// σ̂² H⁻¹ of the scan at the reference pose (floored pseudo-inverse, never Inf).
    pub hessian_covariance: Cov6,
    /// The scan-only baseline H_self⁻¹ (floored pseudo-inverse, unscaled; [`crate::icp::self_hessian`]).
    pub self_hessian_covariance: Cov6,
    pub reference: ReferenceStats,
    pub window: MapWindow,
    /// Points in the voxelised map and scan.
    pub map_points: usize,
    pub scan_points: usize,
    pub timings: Timings,
}
