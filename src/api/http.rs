//! REST (axum): the same service functions as gRPC, JSON in and out, errors as
//! `{"error": {"code", "message"}}` with 400 / 404 / 409 / 413 / 429 / 500 / 503 / 504.

use std::time::Duration;

use axum::extract::rejection::{JsonRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Extension, Json, Router};
use serde::{Deserialize, Serialize};
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;
use utoipa::{IntoParams, ToSchema};

use crate::api::auth::{AuthLayer, Guard};
use crate::api::error::read_body;
use crate::api::observe::{self, ObserveLayer};
use crate::auth::Caller;
use crate::evaluation::Plot;
use crate::filter::{MeasurementKind, RunMode};
use crate::geometry::covariance::rows;
use crate::geometry::{Cov6, Se3};
use crate::labelling::Scenario;
use crate::model::repository::ModelStatus;
use crate::service::ServiceError;
use crate::service::covariance::{
    CovarianceService, ModelRef, PredictInput, PredictionReport, ScanPreview,
};
use crate::service::evaluation::{EvaluationRequest, EvaluationService, EvaluationView};
use crate::service::filter::{
    Covariances, FilterInput, FilterOutput, FilterService, FilterSettings, covariance_from_values,
    pose_from_row, pose_row,
};
use crate::service::inference::InferenceService;
use crate::service::labelling::{JobView, LabelView, LabellingRequest, LabellingService};

/// Largest accepted request body (a job submission is a few hundred bytes).
pub const MAX_BODY_BYTES: usize = 1 << 20;

/// Largest accepted `POST /v1/filter` body: 10 000 poses with covariances are ~10 MB of JSON.
pub const MAX_FILTER_BODY_BYTES: usize = 64 << 20;

/// `POST /v1/jobs`: a labelling job.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub(super) struct SubmitBody {
    /// A resubmission with the same key and request answers the first job (200, not 201); the
    /// same key with another request is 409.
    idempotency_key: Option<String>,
    labelling: LabellingRequest,
}

/// One page of a list.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub(super) struct PageQuery {
    /// Items per page; 0 or absent: the default (50; the most is 500).
    page_size: Option<u32>,
    /// The previous page's `next_page_token`.
    #[param(pattern = "^[0-9]*$")]
    page_token: Option<String>,
}

/// One page of a job's labels.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub(super) struct LabelsQuery {
    /// Labels per page; 0 or absent: the default (100; the most is 1000).
    page_size: Option<u32>,
    /// The previous page's `next_page_token`.
    #[param(pattern = "^[0-9]*$")]
    page_token: Option<String>,
    /// Include each label's Monte Carlo samples ξ_i (default false).
    include_samples: Option<bool>,
}

/// `GET /v1/jobs`.
#[derive(Debug, Serialize, ToSchema)]
pub(super) struct JobPage {
    jobs: Vec<JobView>,
    /// Absent (null) on the last page.
    next_page_token: Option<String>,
}

/// `GET /v1/jobs/{id}/labels`.
#[derive(Debug, Serialize, ToSchema)]
pub(super) struct LabelPage {
    labels: Vec<LabelView>,
    next_page_token: Option<String>,
}

/// `GET /v1/evaluations`.
#[derive(Debug, Serialize, ToSchema)]
pub(super) struct EvaluationPage {
    evaluations: Vec<EvaluationView>,
    next_page_token: Option<String>,
}

/// `DELETE /v1/jobs/{id}`.
#[derive(Debug, Serialize, ToSchema)]
pub(super) struct DeletedJob {
    id: i64,
    labels_deleted: u64,
}

/// `GET /v1/models`.
#[derive(Debug, Serialize, ToSchema)]
pub(super) struct ModelList {
    models: Vec<ModelStatus>,
}

/// Every error answer: `{"error": {"code", "message"}}`.
#[derive(Debug, Serialize, ToSchema)]
pub(super) struct ErrorBody {
    error: ErrorDetail,
}

#[derive(Debug, Serialize, ToSchema)]
pub(super) struct ErrorDetail {
    /// The gRPC status name of the same error.
    #[schema(value_type = ErrorCode)]
    code: String,
    /// What went wrong, naming the field, id or limit.
    message: String,
}

/// The codes an error may carry (gRPC status names).
#[derive(Debug, Serialize, ToSchema)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
#[allow(dead_code)] // a schema: the codes are written by `ServiceError::code`
pub(super) enum ErrorCode {
    InvalidArgument,
    NotFound,
    AlreadyExists,
    FailedPrecondition,
    ResourceExhausted,
    DeadlineExceeded,
    Unavailable,
    Internal,
    Unauthenticated,
    PermissionDenied,
    Unimplemented,
    Unknown,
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

#[utoipa::path(post, path = "/v1/jobs", tag = "jobs", request_body = SubmitBody,
    responses(
        (status = 201, description = "Queued", body = JobView),
        (status = 200, description = "An idempotent resubmission: the first job", body = JobView),
        (status = 400, description = "A field out of range, or frames the sequence does not have", body = ErrorBody),
        (status = 404, description = "No such sequence under the data root", body = ErrorBody),
        (status = 409, description = "The idempotency key names another request", body = ErrorBody),
        (status = 429, description = "The key's active-job limit (max_jobs_per_key)", body = ErrorBody),
    ))]
pub(super) async fn submit(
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

#[utoipa::path(get, path = "/v1/jobs", tag = "jobs", params(PageQuery),
    responses(
        (status = 200, description = "Jobs, newest first", body = JobPage),
        (status = 400, description = "A malformed page token or page size", body = ErrorBody),
    ))]
pub(super) async fn list(
    State(s): State<LabellingService>,
    q: Result<Query<PageQuery>, QueryRejection>,
) -> Result<Response, ServiceError> {
    let Query(q) = q.map_err(query_error)?;
    let page = s.list(q.page_size, q.page_token.as_deref()).await?;
    Ok(Json(JobPage {
        jobs: page.items,
        next_page_token: page.next_page_token,
    })
    .into_response())
}

#[utoipa::path(get, path = "/v1/jobs/{id}", tag = "jobs", params(("id" = i64, Path, description = "Job id")),
    responses(
        (status = 200, description = "The job", body = JobView),
        (status = 400, description = "The id is not an integer", body = ErrorBody),
        (status = 404, description = "No such job", body = ErrorBody),
    ))]
pub(super) async fn get_job(
    State(s): State<LabellingService>,
    Path(id): Path<String>,
) -> Result<Response, ServiceError> {
    Ok(Json(s.get(job_id(&id)?).await?).into_response())
}

#[utoipa::path(post, path = "/v1/jobs/{id}/cancel", tag = "jobs", params(("id" = i64, Path, description = "Job id")),
    responses(
        (status = 200, description = "The job, cancelled (or already finished)", body = JobView),
        (status = 400, description = "The id is not an integer", body = ErrorBody),
        (status = 404, description = "No such job", body = ErrorBody),
    ))]
pub(super) async fn cancel(
    State(s): State<LabellingService>,
    Path(id): Path<String>,
) -> Result<Response, ServiceError> {
    Ok(Json(s.cancel(job_id(&id)?).await?).into_response())
}

#[utoipa::path(delete, path = "/v1/jobs/{id}", tag = "jobs", params(("id" = i64, Path, description = "Job id")),
    responses(
        (status = 200, description = "Deleted with its labels (admin keys)", body = DeletedJob),
        (status = 400, description = "The id is not an integer", body = ErrorBody),
        (status = 404, description = "No such job", body = ErrorBody),
    ))]
pub(super) async fn delete(
    State(s): State<LabellingService>,
    Path(id): Path<String>,
) -> Result<Response, ServiceError> {
    let id = job_id(&id)?;
    let labels = s.delete(id).await?;
    Ok(Json(DeletedJob {
        id,
        labels_deleted: labels,
    })
    .into_response())
}

#[utoipa::path(get, path = "/v1/jobs/{id}/labels", tag = "jobs",
    params(("id" = i64, Path, description = "Job id"), LabelsQuery),
    responses(
        (status = 200, description = "Labels in frame order", body = LabelPage),
        (status = 400, description = "The id is not an integer, or a malformed page", body = ErrorBody),
        (status = 404, description = "No such job", body = ErrorBody),
    ))]
pub(super) async fn labels(
    State(s): State<LabellingService>,
    Path(id): Path<String>,
    q: Result<Query<LabelsQuery>, QueryRejection>,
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
    Ok(Json(LabelPage {
        labels: page.items,
        next_page_token: page.next_page_token,
    })
    .into_response())
}

#[utoipa::path(get, path = "/v1/models", tag = "models",
    responses((status = 200, description = "Every model name in the repository", body = ModelList)))]
pub(super) async fn list_models(State(s): State<CovarianceService>) -> Response {
    Json(ModelList {
        models: s.list_models(),
    })
    .into_response()
}

#[utoipa::path(get, path = "/v1/models/{name}", tag = "models", params(("name" = String, Path, description = "Model name")),
    responses(
        (status = 200, description = "The model's versions and their states", body = ModelStatus),
        (status = 404, description = "No such model", body = ErrorBody),
    ))]
pub(super) async fn get_model(
    State(s): State<CovarianceService>,
    Path(name): Path<String>,
) -> Result<Response, ServiceError> {
    Ok(Json(s.get_model(&name)?).into_response())
}

#[utoipa::path(post, path = "/v1/models/{name}/reload", tag = "models", params(("name" = String, Path, description = "Model name")),
    responses(
        (status = 200, description = "Rescanned and reloaded (admin keys): the new state", body = ModelStatus),
        (status = 404, description = "No such model", body = ErrorBody),
    ))]
pub(super) async fn reload_model(
    State(s): State<CovarianceService>,
    Path(name): Path<String>,
) -> Result<Response, ServiceError> {
    Ok(Json(s.reload_model(&name).await?).into_response())
}

/// `POST /v1/models/{name}/predict`'s query.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub(super) struct PredictQuery {
    /// `xyzi` (default: 4 floats a point, a KITTI `.bin`), `xyz`, `strided` with `stride`, or a
    /// whole file: `pcd` (ascii, binary, binary_compressed) or `ply`.
    layout: Option<String>,
    /// Floats per point for `layout=strided` (x, y, z first; a 4th is the intensity).
    stride: Option<usize>,
    /// Also answer up to this many of the scan's points, x and y in the sensor frame (m), as
    /// `preview`, evenly thinned: what the dashboard draws (default 0: none; at most 50000).
    #[param(maximum = 50000)]
    preview: Option<usize>,
}

/// The most points `preview` answers.
const MAX_PREVIEW_POINTS: usize = 50_000;

/// How a raw predict body holds its scan (the query's `layout` and `stride`).
#[derive(Debug, Clone, Copy, PartialEq)]
enum RawLayout {
    /// Packed little-endian float32, this many a point.
    Floats(usize),
    Pcd,
    Ply,
}

impl RawLayout {
    /// Checked before the body is read, so a bad query is refused at once.
    fn of(q: &PredictQuery) -> Result<RawLayout, ServiceError> {
        match (q.layout.as_deref().unwrap_or("xyzi"), q.stride) {
            ("xyzi", None) => Ok(RawLayout::Floats(4)),
            ("xyz", None) => Ok(RawLayout::Floats(3)),
            ("strided", Some(n)) => Ok(RawLayout::Floats(n)),
            ("pcd", None) => Ok(RawLayout::Pcd),
            ("ply", None) => Ok(RawLayout::Ply),
            ("strided", None) => Err(ServiceError::invalid(
                "layout=strided needs stride=N (floats per point)",
            )),
            ("xyz" | "xyzi" | "pcd" | "ply", Some(_)) => {
                Err(ServiceError::invalid("stride is only for layout=strided"))
            }
            (other, _) => Err(ServiceError::invalid(format!(
                "unknown layout {other:?}: use xyzi (a KITTI .bin), xyz, strided&stride=N, pcd or ply"
            ))),
        }
    }

    fn decode(self, body: &[u8]) -> Result<crate::cloud::PointCloud, ServiceError> {
        use crate::cloud::io::{pcd, ply};
        let file = |what: &str, e: crate::cloud::io::FormatError| {
            ServiceError::invalid(format!("the body is not a readable {what} file: {e}"))
        };
        match self {
            RawLayout::Floats(stride) => {
                crate::model::scan::decode(body, stride).map_err(ServiceError::invalid)
            }
            RawLayout::Pcd => {
                pcd::parse(std::path::Path::new("body.pcd"), body).map_err(|e| file("PCD", e))
            }
            RawLayout::Ply => {
                ply::parse(std::path::Path::new("body.ply"), body).map_err(|e| file("PLY", e))
            }
        }
    }
}

#[utoipa::path(post, path = "/v1/models/{name}/predict", tag = "models",
    params(("name" = String, Path, description = "Model name"), PredictQuery),
    request_body(content = Vec<u8>, content_type = "application/octet-stream",
        description = "The scan: packed little-endian float32, `layout` floats a point, or a PCD / PLY file"),
    responses(
        (status = 200, description = "The prediction, as `scancov predict --json` prints it", body = Object),
        (status = 400, description = "Malformed scan or query", body = ErrorBody),
        (status = 404, description = "No such model", body = ErrorBody),
        (status = 413, description = "Larger than max_message_bytes", body = ErrorBody),
        (status = 429, description = "The model's queue is full (queue_capacity)", body = ErrorBody),
        (status = 503, description = "The model is not ready", body = ErrorBody),
        (status = 504, description = "Not answered within request_timeout_seconds", body = ErrorBody),
    ))]
pub(super) async fn predict_raw(
    State((s, limit, timeout)): State<(CovarianceService, usize, Duration)>,
    Path(name): Path<String>,
    query: Result<Query<PredictQuery>, QueryRejection>,
    request: axum::extract::Request,
) -> Result<Response, ServiceError> {
    let received = std::time::Instant::now();
    let Query(q) = query.map_err(|e| ServiceError::InvalidArgument(e.body_text()))?;
    let preview = q.preview.unwrap_or(0);
    if preview > MAX_PREVIEW_POINTS {
        return Err(ServiceError::invalid(format!(
            "preview={preview} is more than {MAX_PREVIEW_POINTS} points"
        )));
    }
    let layout = RawLayout::of(&q)?;
    let body = read_body(request.into_body(), limit, "the scan (max_message_bytes)").await?;
    let scan = layout.decode(&body)?;
    let preview = (preview > 0).then(|| ScanPreview::of(&scan, preview));
    let prediction = s
        .predict(PredictInput {
            model: name,
            scan,
            pose: None,
            deadline: Some(received + timeout),
            scan_diagnostics: true,
        })
        .await?;
    let mut report = PredictionReport::from(&prediction);
    report.preview = preview;
    Ok(Json(report).into_response())
}

/// A matrix in JSON: flat row-major numbers or a list of rows.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub(super) enum MatrixBody {
    Flat(Vec<f64>),
    Rows(Vec<Vec<f64>>),
}

/// Written by hand: the flat form holds 12 (a pose) or 36 (a covariance) numbers and the row
/// form 3 or 6 rows, so that no value matches both (the derive would leave `[]` in both).
impl utoipa::PartialSchema for MatrixBody {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{ArrayBuilder, ObjectBuilder, OneOfBuilder, Type};
        let number = || ObjectBuilder::new().schema_type(Type::Number);
        let flat = ArrayBuilder::new()
            .items(number())
            .min_items(Some(12))
            .max_items(Some(36))
            .description(Some(
                "Row-major numbers: 12 for a pose, 36 for a covariance",
            ));
        let rows = ArrayBuilder::new()
            .items(ArrayBuilder::new().items(number()).min_items(Some(1)))
            .min_items(Some(3))
            .max_items(Some(6))
            .description(Some("Rows: 3 of 4 for a pose, 6 of 6 for a covariance"));
        OneOfBuilder::new().item(flat).item(rows).into()
    }
}

impl ToSchema for MatrixBody {}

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

/// Predict the covariances from a sequence's scans.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub(super) struct PredictBody {
    model: String,
    sequence: String,
}

/// `POST /v1/filter`: a trajectory and its covariances (given, or predicted from a sequence).
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub(super) struct FilterBody {
    /// Seconds, strictly increasing, one per pose.
    times: Vec<f64>,
    /// world_from_sensor, [R | t]: 12 numbers row-major or 3 rows of 4.
    poses: Vec<MatrixBody>,
    /// Sensor-frame covariances, 36 numbers or 6 rows of 6, one per pose.
    covariances: Option<Vec<MatrixBody>>,
    /// Predict the covariances from a sequence's scans instead.
    predict: Option<PredictBody>,
    /// per_frame (default), fixed or both.
    #[schema(pattern = "^(|per_frame|fixed|both)$")]
    mode: Option<String>,
    /// The fixed mode's covariance; default the mean of the per-frame ones.
    fixed_covariance: Option<MatrixBody>,
    /// The vehicle's odometer speed at each pose (m/s along the sensor's x axis, within ±100),
    /// fused in every run; one per pose, or none.
    wheel_speeds: Option<Vec<f64>>,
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
        wheel_speeds: body.wheel_speeds.unwrap_or_default(),
        config: body.settings.unwrap_or_default().config(),
    })
}

fn rows34(p: &Se3) -> [[f64; 4]; 3] {
    let v = pose_row(p);
    std::array::from_fn(|i| std::array::from_fn(|j| v[4 * i + j]))
}

/// A filter answer: poses as 3 rows of 4, covariances as 6 rows of 6.
#[derive(Debug, Serialize, ToSchema)]
pub(super) struct FilterAnswer {
    /// The model version that predicted the covariances, when the request asked for that.
    model: Option<ModelRef>,
    /// The fixed run's covariance, when it ran.
    fixed_covariance: Option<[[f64; 6]; 6]>,
    runs: Vec<FilterRunAnswer>,
}

#[derive(Debug, Serialize, ToSchema)]
pub(super) struct FilterRunAnswer {
    mode: RunMode,
    /// Mean NIS over the updated frames (6 when the noise is consistent); null when no frame
    /// was updated.
    mean_nis: Option<f64>,
    gated_frames: usize,
    poses: Vec<FilteredPoseAnswer>,
}

#[derive(Debug, Serialize, ToSchema)]
pub(super) struct FilteredPoseAnswer {
    time: f64,
    /// Posterior world_from_sensor, [R | t].
    pose: [[f64; 4]; 3],
    /// Over ξ = [ρ; φ] in the pose's own sensor frame.
    covariance: [[f64; 6]; 6],
    /// rᵀS⁻¹r of the innovation (0 for the first frame); null when not finite.
    nis: Option<f64>,
    /// The measurement was not applied (NIS or outlier gate).
    gated: bool,
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

impl FilterAnswer {
    pub(super) fn new(out: &FilterOutput) -> FilterAnswer {
        let runs = out
            .runs
            .iter()
            .map(|run| FilterRunAnswer {
                mode: run.mode,
                mean_nis: finite(run.mean_nis),
                gated_frames: run.poses.iter().filter(|p| p.gated).count(),
                poses: run
                    .poses
                    .iter()
                    .map(|p| FilteredPoseAnswer {
                        time: p.time,
                        pose: rows34(&p.pose),
                        covariance: rows(&p.covariance),
                        nis: finite(p.nis),
                        gated: p.gated,
                    })
                    .collect(),
            })
            .collect();
        FilterAnswer {
            model: out.model.clone(),
            fixed_covariance: out.fixed_covariance.as_ref().map(rows),
            runs,
        }
    }
}

#[utoipa::path(post, path = "/v1/filter", tag = "filter", request_body = FilterBody,
    responses(
        (status = 200, description = "The filtered trajectory of each run", body = FilterAnswer),
        (status = 400, description = "Malformed poses, covariances, times or settings", body = ErrorBody),
        (status = 404, description = "The model or sequence to predict with does not exist", body = ErrorBody),
        (status = 429, description = "The inference queue is full", body = ErrorBody),
    ))]
pub(super) async fn filter(
    State(s): State<FilterService>,
    body: Result<Json<FilterBody>, JsonRejection>,
) -> Result<Response, ServiceError> {
    let Json(body) = body.map_err(json_error)?;
    let out = s.filter(filter_input(body)?).await?;
    Ok(Json(FilterAnswer::new(&out)).into_response())
}

/// `POST /v1/evaluations`: the request's fields, as text where the service takes enums (absent
/// fields take the defaults of the README's evaluation table).
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub(super) struct EvaluationBody {
    /// As for jobs: a resubmission with the same key and request answers the first evaluation.
    idempotency_key: Option<String>,
    /// A sequence directory relative to the data root, with poses.txt as the reference.
    sequence: String,
    /// `slam` (default; the only one evaluations run).
    #[schema(value_type = Option<Scenario>)]
    scenario: Option<String>,
    /// Model name; default the scenario's name.
    model: Option<String>,
    /// Frames per window, 2..=100 000; default 200.
    #[schema(minimum = 2, maximum = 100_000)]
    window: Option<u64>,
    /// Filter runs to compare; default both.
    #[schema(value_type = Option<Vec<RunMode>>)]
    modes: Option<Vec<String>>,
    /// Previous scans in the odometry's local map, at least 1 and at most the server's
    /// `max_map_frames` (default 100); default 10.
    #[schema(minimum = 1, maximum = 500)]
    map_frames: Option<u64>,
    /// Tune the process noise on the fixed baseline; default true.
    tune: Option<bool>,
    /// `pose` (default) or `increment`.
    #[schema(value_type = Option<MeasurementKind>)]
    measurement: Option<String>,
    /// A two-part model's p-gated row skips frames with p ≥ this, in (0, 1]; default 0.5.
    #[schema(exclusive_minimum = 0.0, maximum = 1.0)]
    outlier_gate: Option<f64>,
    /// Every filter row also fuses the sequence's wheel_speed.txt (the vehicle's odometer);
    /// default false. A sequence without one is a 400.
    wheel_speed: Option<bool>,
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
            wheel_speed: self.wheel_speed,
        };
        Ok((request, self.idempotency_key))
    }
}

#[utoipa::path(post, path = "/v1/evaluations", tag = "evaluations", request_body = EvaluationBody,
    responses(
        (status = 201, description = "Queued", body = EvaluationView),
        (status = 200, description = "An idempotent resubmission: the first evaluation", body = EvaluationView),
        (status = 400, description = "A field out of range", body = ErrorBody),
        (status = 404, description = "No such sequence under the data root, or no such model", body = ErrorBody),
        (status = 409, description = "The idempotency key names another request", body = ErrorBody),
        (status = 429, description = "The key's active-job limit (max_jobs_per_key)", body = ErrorBody),
        (status = 503, description = "The model has no serving version", body = ErrorBody),
    ))]
pub(super) async fn submit_evaluation(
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

#[utoipa::path(get, path = "/v1/evaluations", tag = "evaluations", params(PageQuery),
    responses(
        (status = 200, description = "Evaluations, newest first", body = EvaluationPage),
        (status = 400, description = "A malformed page token or page size", body = ErrorBody),
    ))]
pub(super) async fn list_evaluations(
    State(s): State<EvaluationService>,
    q: Result<Query<PageQuery>, QueryRejection>,
) -> Result<Response, ServiceError> {
    let Query(q) = q.map_err(query_error)?;
    let page = s.list(q.page_size, q.page_token.as_deref()).await?;
    Ok(Json(EvaluationPage {
        evaluations: page.items,
        next_page_token: page.next_page_token,
    })
    .into_response())
}

#[utoipa::path(get, path = "/v1/evaluations/{id}", tag = "evaluations", params(("id" = i64, Path, description = "Evaluation (job) id")),
    responses(
        (status = 200, description = "The evaluation; `result` once it succeeded", body = EvaluationView),
        (status = 400, description = "The id is not an integer", body = ErrorBody),
        (status = 404, description = "No such evaluation", body = ErrorBody),
    ))]
pub(super) async fn get_evaluation(
    State(s): State<EvaluationService>,
    Path(id): Path<String>,
) -> Result<Response, ServiceError> {
    Ok(Json(s.get(job_id(&id)?).await?).into_response())
}

#[utoipa::path(get, path = "/v1/evaluations/{id}/plots/{file}", tag = "evaluations",
    params(("id" = i64, Path, description = "Evaluation (job) id"),
           ("file" = Plot, Path, description = "The plot, as NAME.svg")),
    responses(
        (status = 200, description = "The plot", content_type = "image/svg+xml", body = String),
        (status = 400, description = "The id is not an integer", body = ErrorBody),
        (status = 404, description = "No such evaluation or plot", body = ErrorBody),
        (status = 409, description = "The evaluation has no result yet", body = ErrorBody),
    ))]
pub(super) async fn evaluation_plot(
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

#[utoipa::path(get, path = "/healthz", tag = "health", security(()),
    responses((status = 200, description = "The process answers", content_type = "text/plain", body = String)))]
pub(super) async fn healthz() -> &'static str {
    "ok\n"
}

/// Ready when the database answers.
#[utoipa::path(get, path = "/readyz", tag = "health", security(()),
    responses(
        (status = 200, description = "The database answers", content_type = "text/plain", body = String),
        (status = 503, description = "The database does not answer", body = ErrorBody),
    ))]
pub(super) async fn readyz(
    State(s): State<LabellingService>,
) -> Result<&'static str, ServiceError> {
    s.store
        .ping()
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
        other => ("UNKNOWN", other.to_string()),
    };
    // The router's headers stay (a 405's `Allow`); the body and its type are replaced.
    let (mut parts, _) = response.into_parts();
    parts.headers.remove(axum::http::header::CONTENT_LENGTH);
    parts.headers.remove(axum::http::header::CONTENT_TYPE);
    (parts, error_body(code, message)).into_response()
}

fn error_body(code: &str, message: String) -> Json<serde_json::Value> {
    Json(serde_json::json!({ "error": { "code": code, "message": message } }))
}

/// The use cases REST serves.
pub struct Services {
    pub labelling: LabellingService,
    pub covariance: CovarianceService,
    pub filter: FilterService,
    pub evaluations: EvaluationService,
    pub inference: InferenceService,
}

/// Every REST route behind the API-key layer; `max_message_bytes` bounds the scan bodies
/// (`/v1/models/{name}/predict`, `/v2/…/infer`) as it bounds gRPC messages.
pub fn router(
    services: Services,
    guard: Guard,
    timeout: Duration,
    lease: Duration,
    max_message_bytes: usize,
) -> Router {
    let Services {
        labelling: service,
        covariance,
        filter: filter_service,
        evaluations,
        inference,
    } = services;
    let predicting = Router::new()
        .route("/v1/models/{name}/predict", post(predict_raw))
        .layer(axum::extract::DefaultBodyLimit::disable())
        .with_state((covariance.clone(), max_message_bytes, timeout));
    let oip = super::oip_http::router(inference, max_message_bytes, timeout);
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
        .route("/v1/openapi.json", get(super::openapi::openapi_json))
        .route("/readyz", get(readyz))
        .with_state(service)
        .merge(models)
        .layer(RequestBodyLimitLayer::new(MAX_BODY_BYTES))
        .merge(evaluations)
        .merge(filtering)
        .merge(predicting)
        .merge(oip)
        .merge(scrape)
        .merge(super::dashboard::router())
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
