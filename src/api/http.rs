//! REST (axum): the same service functions as gRPC, JSON in and out, errors as
//! `{"error": {"code", "message"}}` with 400 / 404 / 409 / 413 / 429 / 500 / 503 / 504.

use std::time::Duration;

use axum::extract::rejection::{JsonRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Extension, Json, Router};
use serde::Deserialize;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;

use crate::api::auth::{AuthLayer, Guard};
use crate::api::observe::{self, ObserveLayer};
use crate::auth::Caller;
use crate::evaluation::Plot;
use crate::filter::{MeasurementKind, RunMode};
use crate::geometry::covariance::rows;
use crate::geometry::{Cov6, Se3};
use crate::labelling::Scenario;
use crate::service::ServiceError;
use crate::service::covariance::CovarianceService;
use crate::service::evaluation::{EvaluationRequest, EvaluationService};
use crate::service::filter::{
    Covariances, FilterInput, FilterOutput, FilterService, FilterSettings, covariance_from_values,
    pose_from_row, pose_row,
};
use crate::service::labelling::{LabellingRequest, LabellingService};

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

fn json_error(e: JsonRejection) -> ServiceError {
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        return ServiceError::TooLarge(format!(
            "request body is larger than the limit ({MAX_BODY_BYTES} bytes; \
             {MAX_FILTER_BODY_BYTES} for /v1/filter)"
        ));
    }
    ServiceError::InvalidArgument(format!("malformed JSON body: {}", e.body_text()))
}

fn query_error(e: QueryRejection) -> ServiceError {
    ServiceError::InvalidArgument(format!("malformed query: {}", e.body_text()))
}

fn job_id(text: &str) -> Result<i64, ServiceError> {
    text.parse()
        .map_err(|_| ServiceError::InvalidArgument(format!("job id `{text}` is not an integer")))
}

async fn submit(
    State(s): State<LabellingService>,
    caller: Option<Extension<Caller>>,
    body: Result<Json<SubmitBody>, JsonRejection>,
) -> Result<Response, ServiceError> {
    let Json(body) = body.map_err(json_error)?;
    let caller = caller.map(|Extension(c)| c);
    let (view, created) = s
        .submit(
            &body.labelling,
            body.idempotency_key.as_deref(),
            caller.as_ref(),
        )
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
) -> Result<Response, ServiceError> {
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
) -> Result<Response, ServiceError> {
    Ok(Json(s.get(job_id(&id)?).await?).into_response())
}

async fn cancel(
    State(s): State<LabellingService>,
    Path(id): Path<String>,
) -> Result<Response, ServiceError> {
    Ok(Json(s.cancel(job_id(&id)?).await?).into_response())
}

async fn delete(
    State(s): State<LabellingService>,
    Path(id): Path<String>,
) -> Result<Response, ServiceError> {
    let id = job_id(&id)?;
    let labels = s.delete(id).await?;
    Ok(Json(serde_json::json!({ "id": id, "labels_deleted": labels })).into_response())
}

async fn labels(
    State(s): State<LabellingService>,
    Path(id): Path<String>,
    q: Result<Query<PageQuery>, QueryRejection>,
) -> Result<Response, ServiceError> {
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
) -> Result<Response, ServiceError> {
    Ok(Json(s.get_model(&name)?).into_response())
}

async fn reload_model(
    State(s): State<CovarianceService>,
    Path(name): Path<String>,
) -> Result<Response, ServiceError> {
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
    fn values(&self, what: &str, rows: usize, cols: usize) -> Result<Vec<f64>, ServiceError> {
        match self {
            MatrixBody::Flat(v) => Ok(v.clone()),
            MatrixBody::Rows(r) if r.len() == rows && r.iter().all(|row| row.len() == cols) => {
                Ok(r.iter().flatten().copied().collect())
            }
            MatrixBody::Rows(r) => Err(ServiceError::InvalidArgument(format!(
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

fn filter_input(body: FilterBody) -> Result<FilterInput, ServiceError> {
    let poses = body
        .poses
        .iter()
        .enumerate()
        .map(|(i, p)| pose_from_row(i, &p.values(&format!("pose {i}"), 3, 4)?))
        .collect::<Result<Vec<Se3>, _>>()?;
    let covariances = match (body.covariances, body.predict) {
        (Some(_), Some(_)) => {
            return Err(ServiceError::InvalidArgument(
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
        modes: RunMode::parse_selection(body.mode.as_deref().unwrap_or(""))
            .map_err(ServiceError::InvalidArgument)?,
        fixed_covariance,
        config: body.settings.unwrap_or_default().config(),
    })
}

fn rows34(p: &Se3) -> [[f64; 4]; 3] {
    let v = pose_row(p);
    std::array::from_fn(|i| std::array::from_fn(|j| v[4 * i + j]))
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
) -> Result<Response, ServiceError> {
    let Json(body) = body.map_err(json_error)?;
    let out = s.filter(filter_input(body)?).await?;
    Ok(Json(filter_json(&out)).into_response())
}

/// `POST /v1/evaluations`: the request's fields, as text where the service takes enums.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EvaluationBody {
    idempotency_key: Option<String>,
    sequence: String,
    scenario: Option<String>,
    model: Option<String>,
    window: Option<u64>,
    modes: Option<Vec<String>>,
    map_frames: Option<u64>,
    tune: Option<bool>,
    measurement: Option<String>,
    outlier_gate: Option<f64>,
}

impl EvaluationBody {
    fn request(self) -> Result<(EvaluationRequest, Option<String>), ServiceError> {
        let invalid = ServiceError::InvalidArgument;
        let request = EvaluationRequest {
            sequence: self.sequence,
            scenario: self
                .scenario
                .map(|s| s.parse::<Scenario>())
                .transpose()
                .map_err(invalid)?,
            model: self.model,
            window: self.window,
            modes: self
                .modes
                .map(|list| list.iter().map(|m| m.parse::<RunMode>()).collect())
                .transpose()
                .map_err(invalid)?,
            map_frames: self.map_frames,
            tune: self.tune,
            measurement: self
                .measurement
                .map(|m| m.parse::<MeasurementKind>())
                .transpose()
                .map_err(invalid)?,
            outlier_gate: self.outlier_gate,
        };
        Ok((request, self.idempotency_key))
    }
}

async fn submit_evaluation(
    State(s): State<EvaluationService>,
    caller: Option<Extension<Caller>>,
    body: Result<Json<EvaluationBody>, JsonRejection>,
) -> Result<Response, ServiceError> {
    let Json(body) = body.map_err(json_error)?;
    let (request, key) = body.request()?;
    let caller = caller.map(|Extension(c)| c);
    let (view, created) = s.submit(&request, key.as_deref(), caller.as_ref()).await?;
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
) -> Result<Response, ServiceError> {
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
) -> Result<Response, ServiceError> {
    Ok(Json(s.get(job_id(&id)?).await?).into_response())
}

async fn evaluation_plot(
    State(s): State<EvaluationService>,
    Path((id, file)): Path<(String, String)>,
) -> Result<Response, ServiceError> {
    let name = file.strip_suffix(".svg").ok_or_else(|| {
        ServiceError::NotFound(format!("no plot `{file}`: plots are served as NAME.svg"))
    })?;
    let plot: Plot = name.parse().map_err(ServiceError::NotFound)?;
    let svg = s.plot(job_id(&id)?, plot).await?;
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
async fn readyz(State(s): State<LabellingService>) -> Result<&'static str, ServiceError> {
    sqlx::query("SELECT 1")
        .execute(s.store.pool())
        .await
        .map_err(|e| ServiceError::Unavailable(format!("database: {e}")))?;
    Ok("ready\n")
}

async fn no_route() -> ServiceError {
    ServiceError::NotFound("no such endpoint (see the README's REST table)".into())
}

/// `{"error": {code, message}}` for what the transport itself answers before any handler runs
/// (tower-http's 413 for a body over the limit, the router's 405, the timeout's 504), which
/// would otherwise be plain text or empty.
async fn plain_errors_as_json(response: Response) -> Response {
    let json = response
        .headers()
        .get(axum::http::header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if json || !(response.status().is_client_error() || response.status().is_server_error()) {
        return response;
    }
    let (code, message) = match response.status() {
        StatusCode::PAYLOAD_TOO_LARGE => (
            "RESOURCE_EXHAUSTED",
            format!(
                "request body is larger than the limit ({MAX_BODY_BYTES} bytes; \
                 {MAX_FILTER_BODY_BYTES} for /v1/filter)"
            ),
        ),
        StatusCode::METHOD_NOT_ALLOWED => (
            "UNIMPLEMENTED",
            "this endpoint does not take that method (see the README's REST table)".into(),
        ),
        StatusCode::GATEWAY_TIMEOUT | StatusCode::REQUEST_TIMEOUT => (
            "DEADLINE_EXCEEDED",
            "the request took longer than request_timeout_seconds".into(),
        ),
        other => return (other, error_body("UNKNOWN", other.to_string())).into_response(),
    };
    (response.status(), error_body(code, message)).into_response()
}

fn error_body(code: &str, message: String) -> Json<serde_json::Value> {
    Json(serde_json::json!({ "error": { "code": code, "message": message } }))
}

pub fn router(
    service: LabellingService,
    covariance: CovarianceService,
    filter_service: FilterService,
    evaluations: EvaluationService,
    guard: Guard,
    timeout: Duration,
    lease: Duration,
) -> Router {
    let scrape = Router::new()
        .route("/metrics", get(observe::scrape))
        .with_state((
            service.clone(),
            covariance.clone(),
            lease.as_millis() as i64,
        ));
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
        .merge(scrape)
        .fallback(no_route)
        .layer(AuthLayer::rest(guard))
        // Outside the key check: refusals have a request id and are measured too.
        .layer(ObserveLayer::rest())
        .layer(TimeoutLayer::with_status_code(
            StatusCode::GATEWAY_TIMEOUT,
            timeout,
        ))
        .layer(axum::middleware::map_response(plain_errors_as_json))
        .layer(TraceLayer::new_for_http())
}
