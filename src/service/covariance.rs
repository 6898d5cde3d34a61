//! The covariance service: the functions gRPC (and the CLI's load test through gRPC) call.
//!
//! A prediction: admission (at most `queue_capacity` requests in flight, else RESOURCE_EXHAUSTED)
//! → the serving version of the model, pinned for the whole request → preprocessing as its
//! metadata declares, on the rayon pool → the model's batcher → Σ = L Lᵀ + Λ, p for a two-part
//! model (and B Σ Bᵀ at the pose, if any). Beside it, on the same pool and concurrently, the
//! model-free scan analysis ([`ScanAnalysis`]: the diagnostics, and the scan prior that a model with
//! that input waits for before inference). The deadline is honoured at every step.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use nalgebra::{Quaternion, Rotation3, UnitQuaternion, Vector3};
use tokio::sync::oneshot;

use super::error::ServiceError;
use crate::cloud::PointCloud;
use crate::cloud::preprocess::{PointCounts, PreprocessError};
use crate::geometry::covariance::body_to_world_axes;
use crate::geometry::{Cov6, Se3};
use crate::icp::{ScanAnalysis, ScanDiagnostics};
use crate::model::batcher::InferError;
use crate::model::repository::{ModelStatus, Repository};

use crate::cloud::preprocess::MIN_SCAN_POINTS;

/// A unit quaternion may be off by this much in norm (it is normalised); more is an error.
const QUATERNION_TOLERANCE: f64 = 1e-3;

/// `world_from_sensor` from `[tx, ty, tz, qx, qy, qz, qw]`: finite, the quaternion of unit norm
/// (within 1e-3, then normalised).
pub fn pose_from_values(values: [f64; 7]) -> Result<Se3, ServiceError> {
    if !values.iter().all(|v| v.is_finite()) {
        return Err(ServiceError::InvalidArgument(
            "pose has a non-finite value".into(),
        ));
    }
    let [x, y, z, qx, qy, qz, qw] = values;
    let q = Quaternion::new(qw, qx, qy, qz);
    let norm = q.norm();
    if (norm - 1.0).abs() > QUATERNION_TOLERANCE {
        return Err(ServiceError::InvalidArgument(format!(
            "pose quaternion (qx, qy, qz, qw) has norm {norm}, expected a unit quaternion"
        )));
    }
    let rotation: Rotation3<f64> = UnitQuaternion::from_quaternion(q).into();
    Ok(Se3::new(rotation, Vector3::new(x, y, z)))
}

/// One request.
#[derive(Debug, Clone)]
pub struct PredictInput {
    /// Empty: the default model.
    pub model: String,
    pub scan: PointCloud,
    /// `world_from_sensor`, for the world-axes covariance.
    pub pose: Option<Se3>,
    pub deadline: Option<Instant>,
    /// Compute the scan-only diagnostics (the default; a client may skip them).
    pub scan_diagnostics: bool,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct ModelRef {
    pub name: String,
    pub version: u64,
    pub sha256: String,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timings {
    pub preprocess: Duration,
    pub queue: Duration,
    pub inference: Duration,
    pub total: Duration,
}

/// One answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// Sensor frame, SI units.
    pub covariance: Cov6,
    /// `B Σ Bᵀ`, B = blockdiag(R, R) of the pose: world axes at the pose.
    pub covariance_world_axes: Option<Cov6>,
    /// p in [0, 1], when the model is a two-part model.
    pub outlier_probability: Option<f64>,
    /// What the scan alone says about its constraints (`None`: too few planar points).
    pub scan_diagnostics: Option<ScanDiagnostics>,
    pub model: ModelRef,
    /// The serving version's `scancov.arch` and `scancov.trained_on`.
    pub arch: String,
    pub trained_on: String,
    pub counts: PointCounts,
    pub timings: Timings,
    pub batch_size: usize,
}

/// A prediction as JSON: what `scancov predict --json` prints and `POST
/// /v1/models/{name}/predict` answers, field for field.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PredictionReport {
    /// Sensor frame, rows of Σ (x y z m, roll pitch yaw rad).
    pub covariance: [[f64; 6]; 6],
    pub model: ReportModel,
    pub outlier_probability: Option<f64>,
    pub scan_diagnostics: Option<ScanDiagnostics>,
    pub points_used: usize,
    pub counts: PointCounts,
    pub timings_ms: ReportTimings,
    /// Some of the scan's points, for drawing; only when the REST predict is asked for them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub preview: Option<ScanPreview>,
}

/// At most `limit` of a scan's finite points, evenly thinned, x and y in the sensor frame (m).
#[derive(Debug, Clone, serde::Serialize)]
pub struct ScanPreview {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    /// The scan's points (finite or not), of which these are a thinned subset.
    pub of: usize,
}

impl ScanPreview {
    pub fn of(scan: &PointCloud, limit: usize) -> ScanPreview {
        let points = scan.points();
        let step = points.len().div_ceil(limit.max(1)).max(1);
        let (x, y) = points
            .iter()
            .step_by(step)
            .filter(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite())
            .map(|p| (p.x, p.y))
            .unzip();
        ScanPreview {
            x,
            y,
            of: points.len(),
        }
    }
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct ReportModel {
    pub name: String,
    pub version: u64,
    pub sha256: String,
    pub arch: String,
    pub trained_on: String,
}

#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct ReportTimings {
    pub preprocess: f64,
    pub queue: f64,
    pub inference: f64,
    pub total: f64,
}

impl From<Timings> for ReportTimings {
    fn from(t: Timings) -> Self {
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        ReportTimings {
            preprocess: ms(t.preprocess),
            queue: ms(t.queue),
            inference: ms(t.inference),
            total: ms(t.total),
        }
    }
}

impl From<&Prediction> for PredictionReport {
    fn from(p: &Prediction) -> Self {
        PredictionReport {
            covariance: std::array::from_fn(|i| std::array::from_fn(|j| p.covariance[(i, j)])),
            model: ReportModel {
                name: p.model.name.clone(),
                version: p.model.version,
                sha256: p.model.sha256.clone(),
                arch: p.arch.clone(),
                trained_on: p.trained_on.clone(),
            },
            outlier_probability: p.outlier_probability,
            scan_diagnostics: p.scan_diagnostics,
            points_used: p.counts.distinct,
            counts: p.counts,
            timings_ms: p.timings.into(),
            preview: None,
        }
    }
}

/// Shared by every connection.
#[derive(Clone)]
pub struct CovarianceService {
    pub repository: Arc<Repository>,
    in_flight: Arc<AtomicUsize>,
    capacity: usize,
    /// Preprocessing runs here, never on the pool labelling uses ([`super::pools`]).
    pool: Arc<rayon::ThreadPool>,
}

/// Releases one admission slot when the last clone is dropped: the request's answer and the CPU
/// work it started (preprocessing, inference) each hold one, so a request that gave up at its
/// deadline keeps its slot until that work has ended.
struct Admitted(Arc<AtomicUsize>);

impl Drop for Admitted {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

fn expired(deadline: Option<Instant>, start: Instant, stage: &str) -> ServiceError {
    let budget = deadline.map_or(Duration::ZERO, |d| d.saturating_duration_since(start));
    ServiceError::DeadlineExceeded(format!(
        "deadline exceeded {stage} (the request allowed {:.1} ms)",
        budget.as_secs_f64() * 1e3
    ))
}

/// The scan analysis of a request, honouring its deadline.
async fn await_analysis(
    rx: oneshot::Receiver<Option<ScanAnalysis>>,
    deadline: Option<Instant>,
    start: Instant,
) -> Result<Option<ScanAnalysis>, ServiceError> {
    until(deadline, rx)
        .await
        .ok_or_else(|| expired(deadline, start, "during the scan analysis"))?
        .map_err(|_| ServiceError::Internal("the scan analysis stopped".into()))
}

impl CovarianceService {
    /// `queue_capacity`: requests admitted at once (preprocessing, queued or running);
    /// `pool`: where preprocessing runs.
    pub fn new(
        repository: Arc<Repository>,
        queue_capacity: usize,
        pool: Arc<rayon::ThreadPool>,
    ) -> Self {
        Self {
            repository,
            in_flight: Arc::new(AtomicUsize::new(0)),
            capacity: queue_capacity.max(1),
            pool,
        }
    }

    /// Requests admitted and not yet finished (their CPU work included).
    pub fn in_flight(&self) -> usize {
        self.in_flight.load(Ordering::Acquire)
    }

    /// The `queue_capacity` setting.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    fn admit(&self) -> Result<Admitted, ServiceError> {
        let before = self.in_flight.fetch_add(1, Ordering::AcqRel);
        let slot = Admitted(self.in_flight.clone());
        if before >= self.capacity {
            return Err(ServiceError::Busy(format!(
                "the server is busy: {} requests are in flight (queue_capacity); retry with \
                 backoff",
                self.capacity
            )));
        }
        Ok(slot)
    }

    pub async fn predict(&self, input: PredictInput) -> Result<Prediction, ServiceError> {
        let start = Instant::now();
        let deadline = input.deadline;
        if deadline.is_some_and(|d| d <= start) {
            return Err(expired(deadline, start, "before the request was read"));
        }
        let slot = Arc::new(self.admit()?);
        let served = self.repository.serving(&input.model)?;
        let preprocess = served.info.preprocess.clone();
        let scan = Arc::new(input.scan);
        // The scan analysis (diagnostics, and the scan prior a v2 model takes as input) runs
        // beside preprocessing; a model with the prior input waits for it before inference.
        let needs_prior = served.info.scan_prior.is_some();
        let (analysis_tx, analysis_rx) = oneshot::channel();
        if input.scan_diagnostics || needs_prior {
            let (held, for_analysis) = (slot.clone(), scan.clone());
            self.pool.spawn(move || {
                let analysis = ScanAnalysis::of(&for_analysis);
                drop(held);
                let _ = analysis_tx.send(Some(analysis));
            });
        } else {
            let _ = analysis_tx.send(None);
        }
        let mut analysis_rx = Some(analysis_rx);
        let mut analysis = None;
        let (tx, rx) = oneshot::channel();
        let held = slot.clone();
        self.pool.spawn(move || {
            let prepared = preprocess.apply_counted(&scan, MIN_SCAN_POINTS);
            // The work has ended: free the slot before the answer can reach anyone, so a client
            // that got its reply never finds its own slot still taken.
            drop(held);
            let _ = tx.send(prepared);
        });
        let prepared = until(deadline, rx)
            .await
            .ok_or_else(|| expired(deadline, start, "during preprocessing"))?
            .map_err(|_| ServiceError::Internal("preprocessing stopped".into()))?
            .map_err(|e| match e {
                PreprocessError::Invalid(m) => ServiceError::Internal(format!(
                    "model {} v{} declares invalid preprocessing: {m}",
                    served.info.name, served.info.version
                )),
                PreprocessError::Empty(_)
                | PreprocessError::TooFew { .. }
                | PreprocessError::Voxel(_) => ServiceError::InvalidArgument(e.to_string()),
            })?;
        let mut prior = None;
        if needs_prior {
            let rx = analysis_rx.take().expect("not awaited yet");
            let got = await_analysis(rx, deadline, start).await?;
            prior = got.as_ref().map(ScanAnalysis::prior_cholesky);
            analysis = got;
        }
        let preprocessed = start.elapsed();
        let (tx, rx) = oneshot::channel();
        let held = slot.clone();
        served.batcher.submit(
            prepared.points,
            prior,
            deadline,
            Box::new(move |r| {
                drop(held);
                let _ = tx.send(r);
            }),
        );
        let inference = until(deadline, rx)
            .await
            .ok_or_else(|| expired(deadline, start, "while queued for inference"))?
            .map_err(|_| ServiceError::Internal("the inference thread stopped".into()))?
            .map_err(|e| match e {
                InferError::DeadlineExceeded => {
                    expired(deadline, start, "while queued for inference")
                }
                InferError::BadOutput(m) => ServiceError::Internal(format!(
                    "model {} v{} returned an invalid output for this scan: {m}",
                    served.info.name, served.info.version
                )),
                InferError::Runtime(m) => ServiceError::Internal(format!(
                    "model {} v{}: ONNX Runtime failed: {m}",
                    served.info.name, served.info.version
                )),
            })?;
        if let Some(rx) = analysis_rx {
            analysis = await_analysis(rx, deadline, start).await?;
        }
        let scan_diagnostics = if input.scan_diagnostics {
            analysis.and_then(|a| a.diagnostics)
        } else {
            None
        };
        let covariance_world_axes = input
            .pose
            .map(|pose| body_to_world_axes(&pose, &inference.covariance));
        let timings = Timings {
            preprocess: preprocessed,
            queue: inference.queued,
            inference: inference.inference,
            total: start.elapsed(),
        };
        crate::telemetry::prediction(
            &served.info.name,
            [
                timings.preprocess,
                timings.queue,
                timings.inference,
                timings.total,
            ],
            inference.batch_size,
        );
        Ok(Prediction {
            covariance: inference.covariance,
            covariance_world_axes,
            outlier_probability: inference.outlier_probability,
            scan_diagnostics,
            model: ModelRef {
                name: served.info.name.clone(),
                version: served.info.version,
                sha256: served.info.sha256.clone(),
            },
            arch: served.info.arch.clone(),
            trained_on: served.info.trained_on.clone(),
            counts: prepared.counts,
            timings,
            batch_size: inference.batch_size,
        })
    }

    pub fn list_models(&self) -> Vec<ModelStatus> {
        self.repository.statuses()
    }

    pub fn get_model(&self, name: &str) -> Result<ModelStatus, ServiceError> {
        Ok(self.repository.status(name)?)
    }

    /// Reloads on a blocking thread (loading takes a while); answers with the new state.
    pub async fn reload_model(&self, name: &str) -> Result<ModelStatus, ServiceError> {
        let repo = self.repository.clone();
        let name = name.to_string();
        tokio::task::spawn_blocking(move || repo.reload(&name))
            .await
            .map_err(|e| ServiceError::Internal(format!("reload task: {e}")))?
            .map_err(ServiceError::from)
    }

    /// Stops serving `name` until it is reloaded ([`Repository::unload`]).
    pub async fn unload_model(&self, name: &str) -> Result<ModelStatus, ServiceError> {
        let repo = self.repository.clone();
        let name = name.to_string();
        tokio::task::spawn_blocking(move || repo.unload(&name))
            .await
            .map_err(|e| ServiceError::Internal(format!("unload task: {e}")))?
            .map_err(ServiceError::from)
    }
}

/// `rx`'s value, or `None` once `deadline` passes.
async fn until<T>(deadline: Option<Instant>, rx: oneshot::Receiver<T>) -> Option<Result<T, ()>> {
    let rx = async { rx.await.map_err(|_| ()) };
    match deadline {
        None => Some(rx.await),
        Some(d) => tokio::time::timeout_at(d.into(), rx).await.ok(),
    }
}
