//! Why a trajectory cannot be filtered. Every variant names the offending input, so its message
//! can be returned as-is in an HTTP 400 / gRPC INVALID_ARGUMENT body; only
//! [`FilterError::InnovationNotPositiveDefinite`] is an internal failure.

use crate::geometry::Se3Error;
use crate::geometry::covariance::CovarianceError;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FilterError {
    #[error("at least 2 poses are needed to filter, got {count}")]
    TooFewMeasurements { count: usize },
    #[error("input lengths differ: {times} timestamps, {poses} poses, {covariances} covariances")]
    LengthMismatch {
        times: usize,
        poses: usize,
        covariances: usize,
    },
    #[error("timestamp {index} is not finite ({time})")]
    NonFiniteTime { index: usize, time: f64 },
    #[error(
        "timestamp {index} ({time} s) is not after timestamp {previous_index} ({previous} s); \
         timestamps must strictly increase"
    )]
    NonIncreasingTime {
        index: usize,
        previous_index: usize,
        previous: f64,
        time: f64,
    },
    #[error("pose {index} is invalid: {source}")]
    InvalidPose { index: usize, source: Se3Error },
    #[error(
        "pose {index} is {distance:.3e} m from the origin: translations must be ≤ 1e7 m \
         (express the trajectory in a local frame)"
    )]
    PoseOutOfRange { index: usize, distance: f64 },
    #[error(
        "covariance {index} has the entry {value:e}: entries must be ≤ 1e12 in magnitude \
         (σ ≤ 10⁶ m or rad)"
    )]
    CovarianceOutOfRange { index: usize, value: f64 },
    #[error("covariance {index} is invalid: {source}")]
    InvalidCovariance {
        index: usize,
        source: CovarianceError,
    },
    #[error(
        "wheel speed {index} is {value} m/s: speeds must be finite and within ±100 m/s \
         (speeds are in m/s)"
    )]
    InvalidWheelSpeed { index: usize, value: f64 },
    #[error("the fixed covariance is invalid: {source}")]
    InvalidFixedCovariance { source: CovarianceError },
    #[error("invalid filter config: {field} = {value} ({requirement})")]
    InvalidConfig {
        field: &'static str,
        value: f64,
        requirement: &'static str,
    },
    #[error("time step {dt} s is invalid (must be finite and > 0)")]
    InvalidTimeStep { dt: f64 },
    #[error("innovation covariance at frame {index} is not positive definite (internal error)")]
    InnovationNotPositiveDefinite { index: usize },
}
