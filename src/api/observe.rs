//! One tower layer around each transport that observes every request ([`ObserveLayer`]): a
//! request id (the client's `x-request-id` when it sent a usable one, else a fresh one) echoed
//! in the response headers, a `request` span carrying it (so every log line of the call names
//! it), and the count and latency per route and status (`crate::telemetry`). Also the
//! `GET /metrics` scrape.

use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Instant;

use axum::extract::{MatchedPath, State};
use axum::http::{HeaderMap, HeaderName, HeaderValue, Request, Response};
use axum::response::IntoResponse;
use tracing::Instrument;

use super::auth::{Access, grpc_access};
use crate::service::ServiceError;
use crate::service::covariance::CovarianceService;
use crate::service::labelling::LabellingService;
use crate::service::monitoring;
use crate::telemetry;

/// Observes every request the wrapped transport answers.
#[derive(Clone, Copy)]
pub struct ObserveLayer {
    transport: &'static str,
    /// The route label: bounded (a route pattern or a known method, never a raw path).
    route: fn(&axum::http::Extensions, &str) -> String,
    status: fn(&axum::http::response::Parts) -> String,
}

impl ObserveLayer {
    pub fn grpc() -> Self {
        ObserveLayer {
            transport: "grpc",
            route: |_, path| match grpc_access(path) {
                Access::AnyKey => "unknown".into(),
                Access::Open | Access::Role(_) => path.into(),
            },
            // Errors answered before a body are trailers-only: their status is a header. A
            // successful call's status comes in the trailers, after this layer has answered.
            status: |parts| {
                let code = parts
                    .headers
                    .get("grpc-status")
                    .and_then(|v| v.to_str().ok())
                    .and_then(|v| v.parse::<i32>().ok())
                    .map_or(tonic::Code::Ok, tonic::Code::from_i32);
                code_name(code).into()
            },
        }
    }

    pub fn rest() -> Self {
        ObserveLayer {
            transport: "rest",
            route: |extensions, _| {
                extensions
                    .get::<MatchedPath>()
                    .map_or_else(|| "unmatched".into(), |m| m.as_str().to_string())
            },
            status: |parts| parts.status.as_u16().to_string(),
        }
    }
}

/// The gRPC code as the REST error bodies and `ServiceError::code` spell it.
fn code_name(code: tonic::Code) -> &'static str {
    use tonic::Code::*;
    match code {
        Ok => "OK",
        Cancelled => "CANCELLED",
        Unknown => "UNKNOWN",
        InvalidArgument => "INVALID_ARGUMENT",
        DeadlineExceeded => "DEADLINE_EXCEEDED",
        NotFound => "NOT_FOUND",
        AlreadyExists => "ALREADY_EXISTS",
        PermissionDenied => "PERMISSION_DENIED",
        ResourceExhausted => "RESOURCE_EXHAUSTED",
        FailedPrecondition => "FAILED_PRECONDITION",
        Aborted => "ABORTED",
        OutOfRange => "OUT_OF_RANGE",
        Unimplemented => "UNIMPLEMENTED",
        Internal => "INTERNAL",
        Unavailable => "UNAVAILABLE",
        DataLoss => "DATA_LOSS",
        Unauthenticated => "UNAUTHENTICATED",
    }
}

impl<S> tower::Layer<S> for ObserveLayer {
    type Service = Measured<S>;

    fn layer(&self, inner: S) -> Self::Service {
        Measured {
            inner,
            layer: *self,
        }
    }
}

#[derive(Clone)]
pub struct Measured<S> {
    inner: S,
    layer: ObserveLayer,
}

/// The header a request id travels in, both ways.
pub const REQUEST_ID: HeaderName = HeaderName::from_static("x-request-id");

/// The client's id when it is 1–64 visible ASCII characters, else 16 random hex digits.
fn request_id(headers: &HeaderMap) -> String {
    let given = headers
        .get(&REQUEST_ID)
        .and_then(|v| v.to_str().ok())
        .filter(|v| (1..=64).contains(&v.len()) && v.bytes().all(|b| b.is_ascii_graphic()));
    match given {
        Some(id) => id.to_string(),
        None => format!("{:016x}", rand::random::<u64>()),
    }
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

impl<S, ReqBody, B> tower::Service<Request<ReqBody>> for Measured<S>
where
    S: tower::Service<Request<ReqBody>, Response = Response<B>>,
    S::Future: Send + 'static,
    S::Error: Send + 'static,
    B: Send + 'static,
{
    type Response = Response<B>;
    type Error = S::Error;
    type Future = BoxFuture<Result<Response<B>, S::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut request: Request<ReqBody>) -> Self::Future {
        let start = Instant::now();
        let layer = self.layer;
        let route = (layer.route)(request.extensions(), request.uri().path());
        let id = request_id(request.headers());
        let header = HeaderValue::from_str(&id).expect("request ids are visible ASCII");
        request.headers_mut().insert(REQUEST_ID, header.clone());
        let span = tracing::info_span!("request", request_id = %id, transport = layer.transport,
                                       route = %route);
        let answer = span.in_scope(|| self.inner.call(request));
        Box::pin(
            async move {
                let response = answer.await?;
                let (mut parts, body) = response.into_parts();
                parts.headers.insert(REQUEST_ID, header);
                let status = (layer.status)(&parts);
                telemetry::request(layer.transport, route, status, start.elapsed());
                Ok(Response::from_parts(parts, body))
            }
            .instrument(span),
        )
    }
}

/// `GET /metrics`: Prometheus text, open like the health endpoints.
#[utoipa::path(get, path = "/metrics", tag = "health", security(()),
    responses(
        (status = 200, description = "Prometheus text exposition (README: Running in production)",
         content_type = "text/plain", body = String),
        (status = 503, description = "The database does not answer",
         body = crate::api::http::ErrorBody),
    ))]
pub async fn scrape(
    State((labelling, covariance, lease_ms)): State<(LabellingService, CovarianceService, i64)>,
) -> Result<axum::response::Response, ServiceError> {
    let snapshot = monitoring::snapshot(&labelling, &covariance, lease_ms).await?;
    Ok((
        [(
            axum::http::header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        telemetry::render(&snapshot),
    )
        .into_response())
}
