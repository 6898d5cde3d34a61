//! REST (axum): the same service functions as gRPC, JSON in and out, errors as
//! `{"error": {"code", "message"}}` with 400 / 404 / 409 / 413 / 429 / 500 / 503 / 504.

use std::time::Duration;

use axum::extract::rejection::{JsonRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;

use super::covariance::CovarianceService;
use super::error::ApiError;
use super::labelling::{LabellingRequest, LabellingService};

/// Largest accepted request body (a job submission is a few hundred bytes).
pub const MAX_BODY_BYTES: usize = 1 << 20;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SubmitBody {
    idempotency_key: Option<String>,
    labelling: LabellingRequest,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct PageQuery {
    page_size: Option<u32>,
    page_token: Option<String>,
    include_samples: Option<bool>,
}

fn json_error(e: JsonRejection) -> ApiError {
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        return ApiError::TooLarge(format!(
            "request body is larger than {MAX_BODY_BYTES} bytes"
        ));
    }
    ApiError::InvalidArgument(format!("malformed JSON body: {}", e.body_text()))
}

fn query_error(e: QueryRejection) -> ApiError {
    ApiError::InvalidArgument(format!("malformed query: {}", e.body_text()))
}

fn job_id(text: &str) -> Result<i64, ApiError> {
    text.parse()
        .map_err(|_| ApiError::InvalidArgument(format!("job id `{text}` is not an integer")))
}

async fn submit(
    State(s): State<LabellingService>,
    body: Result<Json<SubmitBody>, JsonRejection>,
) -> Result<Response, ApiError> {
    let Json(body) = body.map_err(json_error)?;
    let (view, created) = s
        .submit(&body.labelling, body.idempotency_key.as_deref())
        .await?;
    let status = if created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    Ok((status, Json(view)).into_response())
}

async fn list(
    State(s): State<LabellingService>,
    q: Result<Query<PageQuery>, QueryRejection>,
) -> Result<Response, ApiError> {
    let Query(q) = q.map_err(query_error)?;
    let page = s.list(q.page_size, q.page_token.as_deref()).await?;
    Ok(
        Json(serde_json::json!({ "jobs": page.items, "next_page_token": page.next_page_token }))
            .into_response(),
    )
}

async fn get_job(
    State(s): State<LabellingService>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    Ok(Json(s.get(job_id(&id)?).await?).into_response())
}

async fn cancel(
    State(s): State<LabellingService>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    Ok(Json(s.cancel(job_id(&id)?).await?).into_response())
}

async fn delete(
    State(s): State<LabellingService>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let id = job_id(&id)?;
    let labels = s.delete(id).await?;
    Ok(Json(serde_json::json!({ "id": id, "labels_deleted": labels })).into_response())
}

async fn labels(
    State(s): State<LabellingService>,
    Path(id): Path<String>,
    q: Result<Query<PageQuery>, QueryRejection>,
) -> Result<Response, ApiError> {
    let Query(q) = q.map_err(query_error)?;
    let page = s
        .labels(
            job_id(&id)?,
            q.page_size,
            q.page_token.as_deref(),
            q.include_samples.unwrap_or(false),
        )
        .await?;
    Ok(
        Json(serde_json::json!({ "labels": page.items, "next_page_token": page.next_page_token }))
            .into_response(),
    )
}

async fn list_models(State(s): State<CovarianceService>) -> Response {
    Json(serde_json::json!({ "models": s.list_models() })).into_response()
}

async fn get_model(
    State(s): State<CovarianceService>,
    Path(name): Path<String>,
) -> Result<Response, ApiError> {
    Ok(Json(s.get_model(&name)?).into_response())
}

async fn reload_model(
    State(s): State<CovarianceService>,
    Path(name): Path<String>,
) -> Result<Response, ApiError> {
    Ok(Json(s.reload_model(&name).await?).into_response())
}

async fn healthz() -> &'static str {
    "ok\n"
}

/// Ready when the database answers.
async fn readyz(State(s): State<LabellingService>) -> Result<&'static str, ApiError> {
    sqlx::query("SELECT 1")
        .execute(s.store.pool())
        .await
        .map_err(|e| ApiError::Unavailable(format!("database: {e}")))?;
    Ok("ready\n")
}

async fn no_route() -> ApiError {
    ApiError::NotFound("no such endpoint (see the README's REST table)".into())
}

pub fn router(
    service: LabellingService,
    covariance: CovarianceService,
    timeout: Duration,
) -> Router {
    let models = Router::new()
        .route("/v1/models", get(list_models))
        .route("/v1/models/{name}", get(get_model))
        .route("/v1/models/{name}/reload", post(reload_model))
        .with_state(covariance);
    Router::new()
        .route("/v1/jobs", post(submit).get(list))
        .route("/v1/jobs/{id}", get(get_job).delete(delete))
        .route("/v1/jobs/{id}/cancel", post(cancel))
        .route("/v1/jobs/{id}/labels", get(labels))
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .with_state(service)
        .merge(models)
        .fallback(no_route)
        .layer(RequestBodyLimitLayer::new(MAX_BODY_BYTES))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::GATEWAY_TIMEOUT,
            timeout,
        ))
        .layer(TraceLayer::new_for_http())
}
