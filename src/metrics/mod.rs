//! Evaluation metrics (DESIGN §4 Evaluation; paper Tables II and III). Pure and synchronous: no
//! async, no I/O except [`Trajectory::read`].
//!
//! Trajectory metrics, defined exactly as evo 1.38.1 defines them (`evo/core/metrics.py`,
//! `filters.py`, `trajectory.py`, `geometry.py`; checked against evo on KITTI 00 by
//! `tests/metrics.rs`):
//! - [`align()`]: none, origin (`align_origin`) or SE(3) Umeyama without scale, applied to the
//!   estimate by left multiplication;
//! - [`ape()`]: absolute pose error `E_i = Q_i⁻¹ P_i` (Q reference, P estimate);
//! - [`rpe()`]: relative pose error `E = (Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j)` over consecutive id pairs
//!   `(i, j)` a [`Delta`] apart (frames or metres of path);
//! - each reported as translation ‖t(E)‖ (m) and rotation angle |Log(R(E))| (rad), with evo's
//!   [`Statistics`] (rmse, mean, median, std, min, max, sse);
//! - [`kitti_odometry`]: the KITTI devkit's t_err (%) and r_err (deg/m);
//! - [`evaluate_windows`]: APE/RPE per non-overlapping window, each aligned at its own origin
//!   (paper §IV-D), and [`improvement_percent`].
//!
//! Covariance metrics ([`covariance_metrics`]: KL, block KLs, MAE, NLL, 95% coverage) and
//! consistency tests ([`nees`], [`nees_bounds`], [`chi2_quantile`], and a filter run's
//! [`measurement_nees`]).
//!
//! Poses are `world_from_sensor` ([`Se3`]) and are used **as read**: a rotation block from a text
//! file that is orthonormal only to its printed digits (KITTI files: ~1e-7) is kept unchanged,
//! as evo keeps it; every inverse is `[Rᵀ, −Rᵀt]` (evo's `se3_inverse`), and a rotation angle
//! projects the error's 3×3 block onto SO(3) first, as scipy does ([`rotation_angle`]).

mod align;
mod chi2;
mod consistency;
mod covariance;
mod kitti;
mod pose_error;
mod rotation;
mod stats;
mod trajectory;
mod window;

pub use align::{Aligned, Alignment, align, origin_alignment, umeyama};
pub use chi2::{chi2_cdf, chi2_quantile, nees_bounds};
pub use consistency::{MeasurementNees, NEES_CONFIDENCE, measurement_nees};
pub use covariance::{
    CHI2_6_95, CovarianceMetrics, CovarianceRow, block_kl, covariance_metrics, kl_to_label, nees,
    sample_nll,
};
pub use kitti::{
    KITTI_LENGTHS, KITTI_STEP, KittiErrors, KittiLengthErrors, KittiSegment, kitti_odometry,
};
pub use pose_error::{Delta, ErrorSeries, PairsFrom, PoseErrors, ape, id_pairs, rpe};
pub use rotation::rotation_angle;
pub use stats::Statistics;
pub use trajectory::{DEFAULT_MAX_TIME_DIFF, Trajectory, TrajectoryFormat, associate};
pub use window::{
    DEFAULT_WINDOW, WindowEvaluation, WindowMetrics, evaluate_windows, improvement_percent,
    window_ranges,
};

use crate::geometry::Se3;
use crate::geometry::covariance::CovarianceError;

/// Why a metric cannot be computed from its input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvalError {
    #[error(
        "trajectories must have the same number of poses (reference {reference}, estimate {estimate})"
    )]
    LengthMismatch { reference: usize, estimate: usize },
    #[error("{what} needs at least {needed} poses, got {count}")]
    TooFewPoses {
        what: &'static str,
        count: usize,
        needed: usize,
    },
    /// evo's `FilterException` message, word for word.
    #[error(
        "delta = {delta} produced an empty index list - try lower values or a less strict tolerance"
    )]
    NoPairs { delta: Delta },
    #[error("{trajectory} pose {index} contains a non-finite value")]
    NonFinite {
        trajectory: &'static str,
        index: usize,
    },
    #[error(
        "{trajectory} pose {index}: rotation block is not orthonormal with det +1 (‖RᵀR − I‖ = {deviation:.3e})"
    )]
    NotARotation {
        trajectory: &'static str,
        index: usize,
        deviation: f64,
    },
    /// evo's `GeometryException`: fewer than two non-zero singular values of the position
    /// cross-covariance (all positions on a line or a point).
    #[error("Degenerate covariance rank, Umeyama alignment is not possible")]
    DegenerateAlignment,
    #[error(
        "no KITTI devkit segment: the reference path is {path_length:.1} m long, the shortest segment is 100 m"
    )]
    NoKittiSegments { path_length: f64 },
    #[error(
        "no matching timestamps between reference and estimate with max. time diff {max_diff} s"
    )]
    NoMatchingTimes { max_diff: f64 },
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    #[error(transparent)]
    Covariance(#[from] CovarianceError),
}

/// Checks that every pose is finite and its rotation block within
/// [`ROTATION_TOLERANCE`](crate::geometry::se3::ROTATION_TOLERANCE) of a rotation (the loaders'
/// rule; the block itself is used as it is).
fn check_poses(trajectory: &'static str, poses: &[Se3]) -> Result<(), EvalError> {
    for (index, p) in poses.iter().enumerate() {
        let r = p.rotation.matrix();
        if !(r.iter().all(|v| v.is_finite()) && p.translation.iter().all(|v| v.is_finite())) {
            return Err(EvalError::NonFinite { trajectory, index });
        }
        let deviation = (r.transpose() * r - nalgebra::Matrix3::identity()).norm();
        if deviation > crate::geometry::se3::ROTATION_TOLERANCE || r.determinant() <= 0.0 {
            return Err(EvalError::NotARotation {
                trajectory,
                index,
                deviation,
            });
        }
    }
    Ok(())
}

/// Checks a (reference, estimate) pair: same length, at least `needed` poses, all finite.
fn check_pair(
    what: &'static str,
    reference: &[Se3],
    estimate: &[Se3],
    needed: usize,
) -> Result<(), EvalError> {
    if reference.len() != estimate.len() {
        return Err(EvalError::LengthMismatch {
            reference: reference.len(),
            estimate: estimate.len(),
        });
    }
    if reference.len() < needed {
        return Err(EvalError::TooFewPoses {
            what,
            count: reference.len(),
            needed,
        });
    }
    check_poses("reference", reference)?;
    check_poses("estimate", estimate)
}
