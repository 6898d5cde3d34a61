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
use super::evaluation::{EvaluationRequest, EvaluationService};
use super::filter::{
    Covariances, FilterInput, FilterMode, FilterOutput, FilterService, FilterSettings,
    covariance_from_values, pose_from_row,
};
use super::labelling::{LabellingRequest, LabellingService};
use crate::geometry::covariance::rows;
use crate::geometry::{Cov6, Se3};

/// Largest accepted request body (a job submission is a few hundred bytes).
pub const MAX_BODY_BYTES: usize = 1 << 20;

/// Largest accepted `POST /v1/filter` body: 10 000 poses with covariances are ~10 MB of JSON.
pub const MAX_FILTER_BODY_BYTES: usize = 64 << 20;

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
            "request body is larger than the limit ({MAX_BODY_BYTES} bytes; \
             {MAX_FILTER_BODY_BYTES} for /v1/filter)"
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

/// A matrix in JSON: flat row-major numbers or a list of rows.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum MatrixBody {
    Flat(Vec<f64>),
    Rows(Vec<Vec<f64>>),
}

impl MatrixBody {
    /// The numbers row-major; rows must be `rows` × `cols` (flat lists are checked by the
    /// caller, which names the expected count).
    fn values(&self, what: &str, rows: usize, cols: usize) -> Result<Vec<f64>, ApiError> {
        match self {
            MatrixBody::Flat(v) => Ok(v.clone()),
            MatrixBody::Rows(r) if r.len() == rows && r.iter().all(|row| row.len() == cols) => {
                Ok(r.iter().flatten().copied().collect())
            }
            MatrixBody::Rows(r) => Err(ApiError::InvalidArgument(format!(
                "{what}: expected {rows} rows of {cols} numbers (or {} numbers), got rows of \
                 lengths {:?}",
                rows * cols,
                r.iter().map(Vec::len).collect::<Vec<_>>()
            ))),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PredictBody {
    model: String,
    sequence: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FilterBody {
    /// Seconds, strictly increasing, one per pose.
    times: Vec<f64>,
    /// world_from_sensor, [R | t]: 12 numbers row-major or 3 rows of 4.
    poses: Vec<MatrixBody>,
    /// Sensor-frame covariances, 36 numbers or 6 rows of 6, one per pose.
    covariances: Option<Vec<MatrixBody>>,
    /// Predict the covariances from a sequence's scans instead.
    predict: Option<PredictBody>,
    /// per_frame (default), fixed or both.
    mode: Option<String>,
    /// The fixed mode's covariance; default the mean of the per-frame ones.
    fixed_covariance: Option<MatrixBody>,
    settings: Option<FilterSettings>,
}

fn filter_input(body: FilterBody) -> Result<FilterInput, ApiError> {
    let poses = body
        .poses
        .iter()
        .enumerate()
        .map(|(i, p)| pose_from_row(i, &p.values(&format!("pose {i}"), 3, 4)?))
        .collect::<Result<Vec<Se3>, _>>()?;
    let covariances = match (body.covariances, body.predict) {
        (Some(_), Some(_)) => {
            return Err(ApiError::InvalidArgument(
                "give either covariances or predict, not both".into(),
            ));
        }
        (Some(c), None) => Covariances::Given(
            c.iter()
                .enumerate()
                .map(|(i, m)| {
                    let what = format!("covariance {i}");
                    covariance_from_values(&what, &m.values(&what, 6, 6)?)
                })
                .collect::<Result<Vec<Cov6>, _>>()?,
        ),
        (None, Some(p)) => Covariances::Predict {
            model: p.model,
            sequence: p.sequence,
        },
        (None, None) => Covariances::Absent,
    };
    let fixed_covariance = body
        .fixed_covariance
        .map(|m| covariance_from_values("fixed_covariance", &m.values("fixed_covariance", 6, 6)?))
        .transpose()?;
    Ok(FilterInput {
        times: body.times,
        poses,
        covariances,
        mode: FilterMode::parse(body.mode.as_deref().unwrap_or(""))?,
        fixed_covariance,
        config: body.settings.unwrap_or_default().config(),
    })
}

fn rows34(p: &Se3) -> [[f64; 4]; 3] {
    let m = p.to_matrix();
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

/// The JSON of a filter answer: poses as 3 rows of 4, covariances as 6 rows of 6.
pub fn filter_json(out: &FilterOutput) -> serde_json::Value {
    let runs: Vec<serde_json::Value> = out
        .runs
        .iter()
        .map(|run| {
            let poses: Vec<serde_json::Value> = run
                .poses
                .iter()
                .map(|p| {
                    serde_json::json!({
                        "time": p.time, "pose": rows34(&p.pose),
                        "covariance": rows(&p.covariance), "nis": p.nis, "gated": p.gated,
                    })
                })
                .collect();
            serde_json::json!({
                "mode": run.mode, "mean_nis": run.mean_nis,
                "gated_frames": run.poses.iter().filter(|p| p.gated).count(),
                "poses": poses,
            })
        })
        .collect();
    serde_json::json!({
        "model": out.model.as_ref().map(|m| serde_json::json!({
            "name": m.name, "version": m.version, "sha256": m.sha256,
        })),
        "fixed_covariance": out.fixed_covariance.as_ref().map(rows),
        "runs": runs,
    })
}

async fn filter(
    State(s): State<FilterService>,
    body: Result<Json<FilterBody>, JsonRejection>,
) -> Result<Response, ApiError> {
    let Json(body) = body.map_err(json_error)?;
    let out = s.filter(filter_input(body)?).await?;
    Ok(Json(filter_json(&out)).into_response())
}

async fn submit_evaluation(
    State(s): State<EvaluationService>,
    body: Result<Json<serde_json::Value>, JsonRejection>,
) -> Result<Response, ApiError> {
    let Json(value) = body.map_err(json_error)?;
    let mut value = value;
    let key = match value.as_object_mut() {
        Some(map) => map.remove("idempotency_key"),
        None => None,
    };
    let key = match key {
        None | Some(serde_json::Value::Null) => None,
        Some(serde_json::Value::String(k)) => Some(k),
        Some(_) => {
            return Err(ApiError::InvalidArgument(
                "idempotency_key must be a string".into(),
            ));
        }
    };
    let request: EvaluationRequest = serde_json::from_value(value)
        .map_err(|e| ApiError::InvalidArgument(format!("malformed evaluation request: {e}")))?;
    let (view, created) = s.submit(&request, key.as_deref()).await?;
    let status = if created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    Ok((status, Json(view)).into_response())
}

async fn list_evaluations(
    State(s): State<EvaluationService>,
    q: Result<Query<PageQuery>, QueryRejection>,
) -> Result<Response, ApiError> {
    let Query(q) = q.map_err(query_error)?;
    let page = s.list(q.page_size, q.page_token.as_deref()).await?;
    Ok(Json(serde_json::json!({
        "evaluations": page.items, "next_page_token": page.next_page_token
    }))
    .into_response())
}

async fn get_evaluation(
    State(s): State<EvaluationService>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    Ok(Json(s.get(job_id(&id)?).await?).into_response())
}

async fn evaluation_plot(
    State(s): State<EvaluationService>,
    Path((id, file)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    let name = file.strip_suffix(".svg").ok_or_else(|| {
        ApiError::NotFound(format!("no plot `{file}`: plots are served as NAME.svg"))
    })?;
    let svg = s.plot(job_id(&id)?, name).await?;
    Ok((
        [(
            axum::http::header::CONTENT_TYPE,
            "image/svg+xml; charset=utf-8",
        )],
        svg,
    )
        .into_response())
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
    filter_service: FilterService,
    evaluations: EvaluationService,
    timeout: Duration,
) -> Router {
    let models = Router::new()
        .route("/v1/models", get(list_models))
        .route("/v1/models/{name}", get(get_model))
        .route("/v1/models/{name}/reload", post(reload_model))
        .with_state(covariance);
    let filtering = Router::new()
        .route("/v1/filter", post(filter))
        // axum's own 2 MB default for `Json` would otherwise cut in first.
        .layer(axum::extract::DefaultBodyLimit::disable())
        .layer(RequestBodyLimitLayer::new(MAX_FILTER_BODY_BYTES))
        .with_state(filter_service);
    let evaluations = Router::new()
        .route(
            "/v1/evaluations",
            post(submit_evaluation).get(list_evaluations),
        )
        .route("/v1/evaluations/{id}", get(get_evaluation))
        .route("/v1/evaluations/{id}/plots/{file}", get(evaluation_plot))
        .layer(RequestBodyLimitLayer::new(MAX_BODY_BYTES))
        .with_state(evaluations);
    Router::new()
        .route("/v1/jobs", post(submit).get(list))
        .route("/v1/jobs/{id}", get(get_job).delete(delete))
        .route("/v1/jobs/{id}/cancel", post(cancel))
        .route("/v1/jobs/{id}/labels", get(labels))
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .with_state(service)
        .merge(models)
        .layer(RequestBodyLimitLayer::new(MAX_BODY_BYTES))
        .merge(evaluations)
        .merge(filtering)
        .fallback(no_route)
        .layer(TimeoutLayer::with_status_code(
            StatusCode::GATEWAY_TIMEOUT,
            timeout,
        ))
        .layer(TraceLayer::new_for_http())
}
