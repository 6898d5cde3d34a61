//! The one mapping per transport of [`ServiceError`]: to a gRPC status, and to an HTTP status
//! with the body `{"error": {"code", "message"}}`. Both matches are exhaustive.

use axum::Json;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

use crate::service::ServiceError;

/// Reads a request body whole, at most `limit` bytes. Over the limit is RESOURCE_EXHAUSTED
/// (413); a body that is cut off or cannot be read is INVALID_ARGUMENT (400). `what` names the
/// body and its limit in the message ("the scan (max_message_bytes)").
pub async fn read_body(
    body: axum::body::Body,
    limit: usize,
    what: &str,
) -> Result<axum::body::Bytes, ServiceError> {
    axum::body::to_bytes(body, limit).await.map_err(|e| {
        let mut cause: Option<&(dyn std::error::Error + 'static)> = Some(&e);
        while let Some(c) = cause {
            if c.is::<http_body_util::LengthLimitError>() {
                return ServiceError::TooLarge(format!(
                    "{what} is larger than the limit ({limit} bytes)"
                ));
            }
            cause = c.source();
        }
        ServiceError::invalid(format!("{what} could not be read whole: {e}"))
    })
}

impl From<ServiceError> for tonic::Status {
    fn from(e: ServiceError) -> Self {
        let message = e.to_string();
        match e {
            ServiceError::InvalidArgument(_) => tonic::Status::invalid_argument(message),
            ServiceError::NotFound(_) => tonic::Status::not_found(message),
            ServiceError::AlreadyExists(_) => tonic::Status::already_exists(message),
            ServiceError::FailedPrecondition(_) => tonic::Status::failed_precondition(message),
            ServiceError::TooLarge(_) | ServiceError::Busy(_) => {
                tonic::Status::resource_exhausted(message)
            }
            ServiceError::DeadlineExceeded(_) => tonic::Status::deadline_exceeded(message),
            ServiceError::Unavailable(_) => tonic::Status::unavailable(message),
            ServiceError::Internal(_) => tonic::Status::internal(message),
            ServiceError::Unauthenticated(_) => tonic::Status::unauthenticated(message),
            ServiceError::PermissionDenied(_) => tonic::Status::permission_denied(message),
        }
    }
}

/// The HTTP status of each error.
pub fn http_status(e: &ServiceError) -> StatusCode {
    match e {
        ServiceError::InvalidArgument(_) => StatusCode::BAD_REQUEST,
        ServiceError::NotFound(_) => StatusCode::NOT_FOUND,
        ServiceError::AlreadyExists(_) => StatusCode::CONFLICT,
        ServiceError::FailedPrecondition(_) => StatusCode::CONFLICT,
        ServiceError::TooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
        ServiceError::Busy(_) => StatusCode::TOO_MANY_REQUESTS,
        ServiceError::DeadlineExceeded(_) => StatusCode::GATEWAY_TIMEOUT,
        ServiceError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
        ServiceError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        ServiceError::Unauthenticated(_) => StatusCode::UNAUTHORIZED,
        ServiceError::PermissionDenied(_) => StatusCode::FORBIDDEN,
    }
}

/// `{"error": {"code": "NOT_FOUND", "message": "…"}}` with the matching HTTP status.
impl IntoResponse for ServiceError {
    fn into_response(self) -> Response {
        let body = serde_json::json!({
            "error": { "code": self.code(), "message": self.to_string() }
        });
        let status = http_status(&self);
        let mut response = (status, Json(body)).into_response();
        if status == StatusCode::UNAUTHORIZED {
            // RFC 6750 §3: a 401 names the scheme the client should use.
            response.headers_mut().insert(
                axum::http::header::WWW_AUTHENTICATE,
                axum::http::HeaderValue::from_static("Bearer"),
            );
        }
        response
    }
}
