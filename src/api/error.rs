//! The one mapping from service errors to gRPC statuses and HTTP responses.

use axum::Json;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

use crate::filter::FilterError;
use crate::jobs::queue::QueueError;
use crate::model::pinned::PinnedError;
use crate::model::repository::LookupError;
use crate::store::StoreError;

/// What a request can fail with; every variant carries a message for the client.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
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
    /// Too many requests in flight (RESOURCE_EXHAUSTED / 429): retry with backoff.
    #[error("{0}")]
    Busy(String),
    #[error("{0}")]
    DeadlineExceeded(String),
    #[error("{0}")]
    Unavailable(String),
    #[error("{0}")]
    Internal(String),
}

impl ApiError {
    pub fn code(&self) -> &'static str {
        match self {
            ApiError::InvalidArgument(_) => "INVALID_ARGUMENT",
            ApiError::NotFound(_) => "NOT_FOUND",
            ApiError::AlreadyExists(_) => "ALREADY_EXISTS",
            ApiError::FailedPrecondition(_) => "FAILED_PRECONDITION",
            ApiError::TooLarge(_) | ApiError::Busy(_) => "RESOURCE_EXHAUSTED",
            ApiError::DeadlineExceeded(_) => "DEADLINE_EXCEEDED",
            ApiError::Unavailable(_) => "UNAVAILABLE",
            ApiError::Internal(_) => "INTERNAL",
        }
    }

    fn http_status(&self) -> StatusCode {
        match self {
            ApiError::InvalidArgument(_) => StatusCode::BAD_REQUEST,
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::AlreadyExists(_) => StatusCode::CONFLICT,
            ApiError::FailedPrecondition(_) => StatusCode::CONFLICT,
            ApiError::TooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::Busy(_) => StatusCode::TOO_MANY_REQUESTS,
            ApiError::DeadlineExceeded(_) => StatusCode::GATEWAY_TIMEOUT,
            ApiError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    pub fn job_not_found(id: i64) -> ApiError {
        ApiError::NotFound(format!("no job with id {id}"))
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        tracing::error!(error = %e, "storage error");
        ApiError::Internal(e.to_string())
    }
}

impl From<QueueError> for ApiError {
    fn from(e: QueueError) -> Self {
        match e {
            QueueError::KeyConflict { .. } => ApiError::AlreadyExists(e.to_string()),
            QueueError::BadStoredSpec { .. } => ApiError::Internal(e.to_string()),
            QueueError::Store(s) => s.into(),
        }
    }
}

impl From<FilterError> for ApiError {
    fn from(e: FilterError) -> Self {
        match e {
            FilterError::InnovationNotPositiveDefinite { .. } => ApiError::Internal(e.to_string()),
            _ => ApiError::InvalidArgument(e.to_string()),
        }
    }
}

impl From<PinnedError> for ApiError {
    fn from(e: PinnedError) -> Self {
        match e {
            PinnedError::Scan { .. } => ApiError::InvalidArgument(e.to_string()),
            PinnedError::Changed { .. } => ApiError::Unavailable(e.to_string()),
            _ => ApiError::Internal(e.to_string()),
        }
    }
}

impl From<LookupError> for ApiError {
    fn from(e: LookupError) -> Self {
        match e {
            LookupError::Unknown { .. } => ApiError::NotFound(e.to_string()),
            LookupError::NotReady { .. } => ApiError::Unavailable(e.to_string()),
        }
    }
}

impl From<ApiError> for tonic::Status {
    fn from(e: ApiError) -> Self {
        let message = e.to_string();
        match e {
            ApiError::InvalidArgument(_) => tonic::Status::invalid_argument(message),
            ApiError::NotFound(_) => tonic::Status::not_found(message),
            ApiError::AlreadyExists(_) => tonic::Status::already_exists(message),
            ApiError::FailedPrecondition(_) => tonic::Status::failed_precondition(message),
            ApiError::TooLarge(_) | ApiError::Busy(_) => tonic::Status::resource_exhausted(message),
            ApiError::DeadlineExceeded(_) => tonic::Status::deadline_exceeded(message),
            ApiError::Unavailable(_) => tonic::Status::unavailable(message),
            ApiError::Internal(_) => tonic::Status::internal(message),
        }
    }
}

/// `{"error": {"code": "NOT_FOUND", "message": "…"}}` with the matching HTTP status.
impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = serde_json::json!({
            "error": { "code": self.code(), "message": self.to_string() }
        });
        (self.http_status(), Json(body)).into_response()
    }
}
