//! The one error of the use cases, free of any transport: every domain error converts into it by
//! an exhaustive `From` (a new variant anywhere fails to compile here until it is classified),
//! and each transport maps it exhaustively once (`api::error`).

use crate::filter::FilterError;
use crate::jobs::queue::QueueError;
use crate::model::pinned::PinnedError;
use crate::model::repository::LookupError;
use crate::store::StoreError;

/// What a use case can fail with; every variant carries a message for the client. Validation
/// errors (the caller can fix the request) are kept apart from internal ones.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error("{0}")]
    InvalidArgument(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    AlreadyExists(String),
    #[error("{0}")]
    FailedPrecondition(String),
    #[error("{0}")]
    TooLarge(String),
    /// Too many requests in flight: retry with backoff.
    #[error("{0}")]
    Busy(String),
    #[error("{0}")]
    DeadlineExceeded(String),
    #[error("{0}")]
    Unavailable(String),
    #[error("{0}")]
    Internal(String),
    /// No key, or a key the server does not know.
    #[error("{0}")]
    Unauthenticated(String),
    /// A known key whose role does not allow the call.
    #[error("{0}")]
    PermissionDenied(String),
}

impl ServiceError {
    /// A request the caller must change: [`ServiceError::InvalidArgument`].
    pub fn invalid(message: impl Into<String>) -> Self {
        ServiceError::InvalidArgument(message.into())
    }

    /// The gRPC status code name, also the REST body's `error.code`.
    pub fn code(&self) -> &'static str {
        match self {
            ServiceError::InvalidArgument(_) => "INVALID_ARGUMENT",
            ServiceError::NotFound(_) => "NOT_FOUND",
            ServiceError::AlreadyExists(_) => "ALREADY_EXISTS",
            ServiceError::FailedPrecondition(_) => "FAILED_PRECONDITION",
            ServiceError::TooLarge(_) | ServiceError::Busy(_) => "RESOURCE_EXHAUSTED",
            ServiceError::DeadlineExceeded(_) => "DEADLINE_EXCEEDED",
            ServiceError::Unavailable(_) => "UNAVAILABLE",
            ServiceError::Internal(_) => "INTERNAL",
            ServiceError::Unauthenticated(_) => "UNAUTHENTICATED",
            ServiceError::PermissionDenied(_) => "PERMISSION_DENIED",
        }
    }

    pub fn job_not_found(id: i64) -> ServiceError {
        ServiceError::NotFound(format!("no job with id {id}"))
    }
}

impl From<StoreError> for ServiceError {
    fn from(e: StoreError) -> Self {
        tracing::error!(error = %e, "storage error");
        match e {
            StoreError::Open { .. }
            | StoreError::Migrate { .. }
            | StoreError::Sql(_)
            | StoreError::Corrupt(_) => ServiceError::Internal(e.to_string()),
        }
    }
}

impl From<QueueError> for ServiceError {
    fn from(e: QueueError) -> Self {
        match e {
            QueueError::KeyConflict { .. } => ServiceError::AlreadyExists(e.to_string()),
            QueueError::TooManyJobs { .. } => ServiceError::Busy(e.to_string()),
            QueueError::BadStoredSpec { .. } => ServiceError::Internal(e.to_string()),
            QueueError::Store(s) => s.into(),
        }
    }
}

impl From<FilterError> for ServiceError {
    fn from(e: FilterError) -> Self {
        match e {
            FilterError::TooFewMeasurements { .. }
            | FilterError::LengthMismatch { .. }
            | FilterError::NonFiniteTime { .. }
            | FilterError::NonIncreasingTime { .. }
            | FilterError::InvalidPose { .. }
            | FilterError::PoseOutOfRange { .. }
            | FilterError::CovarianceOutOfRange { .. }
            | FilterError::InvalidCovariance { .. }
            | FilterError::InvalidFixedCovariance { .. }
            | FilterError::InvalidWheelSpeed { .. }
            | FilterError::InvalidConfig { .. }
            | FilterError::InvalidTimeStep { .. } => ServiceError::InvalidArgument(e.to_string()),
            FilterError::InnovationNotPositiveDefinite { .. } => {
                ServiceError::Internal(e.to_string())
            }
        }
    }
}

impl From<PinnedError> for ServiceError {
    fn from(e: PinnedError) -> Self {
        match e {
            PinnedError::Scan { .. } => ServiceError::InvalidArgument(e.to_string()),
            PinnedError::Changed { .. } => ServiceError::Unavailable(e.to_string()),
            PinnedError::Runtime(_)
            | PinnedError::Model(_)
            | PinnedError::Output { .. }
            | PinnedError::Infer(_) => ServiceError::Internal(e.to_string()),
        }
    }
}

impl From<LookupError> for ServiceError {
    fn from(e: LookupError) -> Self {
        match e {
            LookupError::Unknown { .. } => ServiceError::NotFound(e.to_string()),
            LookupError::NotReady { .. } => ServiceError::Unavailable(e.to_string()),
        }
    }
}
