//! The labelling service: the functions gRPC and REST both call.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use tokio::sync::Notify;

use super::data_root;
use super::error::ServiceError;
use super::limits::Limits;
use crate::auth::Caller;
use crate::cloud::io::sequence::Sequence;
use crate::geometry::covariance::rows;
use crate::icp::IcpPreset;
use crate::jobs::queue::{self, InFlight, Progress, Submitted};
use crate::jobs::spec::{DEFAULT_STRIDE, JobKind, JobSpec, JobState, LabellingJob};
use crate::labelling::{LabelError, LabelSpec, Scenario, Start, map_window};
use crate::store::jobs::Submitter;
use crate::store::labels::LabelStats;
use crate::store::{JobRow, LabelRow, Store};

/// A labelling submission; unset fields take DESIGN §4's defaults. The REST body.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LabellingRequest {
    /// Sequence directory (relative to the data root on the server).
    pub sequence: String,
    /// `localization` or `slam`.
    #[schema(value_type = Scenario)]
    pub scenario: String,
    /// Frames `[frame_start, frame_end)`; default the whole sequence.
    pub frame_start: Option<u64>,
    pub frame_end: Option<u64>,
    /// Every `stride`-th frame; default 50.
    #[schema(minimum = 1)]
    pub stride: Option<u64>,
    /// n ≥ 2, at most the server's `max_samples` (default 10 000); default 100.
    #[schema(minimum = 2, maximum = 1_000_000)]
    pub samples: Option<u64>,
    pub seed: Option<u64>,
    /// Six σ's (m, m, m, rad, rad, rad; translation ≤ the server's `max_sigma_translation`,
    /// default 100 m; rotation ≤ π); default (1, 1, 0.2 m,
    /// 5°, 5°, 10°).
    #[schema(min_items = 6, max_items = 6)]
    pub sigma: Option<Vec<f64>>,
    /// `reference` (default) or `odometry` (slam only; [`crate::labelling::Start`]).
    #[schema(value_type = Option<Start>)]
    pub start: Option<String>,
    /// ICP settings of every run: `labelling` (default: DESIGN §4, the paper's plain least
    /// squares) or `accurate` (1 m correspondences, Huber δ = 0.1 m, flat map patches only).
    #[schema(value_type = Option<String>, example = "labelling")]
    pub icp_preset: Option<String>,
}

impl LabellingRequest {
    /// Checks the request against the sequence at `dir` and fills in every default. Nothing is
    /// written; every failure is INVALID_ARGUMENT with a message naming the field or file.
    pub fn resolve(&self, dir: &Path, limits: &Limits) -> Result<LabellingJob, ServiceError> {
        let invalid = ServiceError::InvalidArgument;
        let scenario: Scenario = self.scenario.parse().map_err(invalid)?;
        let mut label = LabelSpec::new(scenario);
        if let Some(preset) = &self.icp_preset {
            let preset: IcpPreset = preset.parse().map_err(invalid)?;
            label = label.with_icp_preset(preset);
        }
        if let Some(n) = self.samples {
            label.samples = usize::try_from(n).unwrap_or(usize::MAX);
        }
        if let Some(seed) = self.seed {
            label.seed = seed;
        }
        if let Some(sigma) = &self.sigma {
            label.sigma = sigma.as_slice().try_into().map_err(|_| {
                invalid(format!(
                    "sigma needs 6 values (m, m, m, rad, rad, rad), got {}",
                    sigma.len()
                ))
            })?;
        }
        if let Some(start) = &self.start {
            label.start = start.parse().map_err(invalid)?;
        }
        label
            .validate()
            .map_err(|e| invalid(format!("label spec: {e}")))?;
        limits
            .check_label(&label)
            .map_err(|e| invalid(format!("label spec: {e}")))?;
        let stride = self.stride.unwrap_or(DEFAULT_STRIDE as u64);
        if stride == 0 {
            return Err(invalid("stride must be ≥ 1".into()));
        }
        let sequence = Sequence::open(dir)
            .map_err(|e| invalid(format!("sequence `{}`: {e}", self.sequence)))?;
        let len = sequence.len() as u64;
        let start = self.frame_start.unwrap_or(0);
        let end = self.frame_end.unwrap_or(len);
        if start >= end {
            return Err(invalid(format!(
                "frames {start}..{end} are empty (the range is half-open)"
            )));
        }
        let frames = (end - start).div_ceil(stride);
        limits
            .check_frames(
                frames,
                &format!("frames {start}..{end} with stride {stride}"),
            )
            .map_err(invalid)?;
        if end > len {
            return Err(invalid(format!(
                "frames {start}..{end} run past the sequence's {len} scans"
            )));
        }
        if len < 2 {
            return Err(invalid(format!(
                "sequence `{}` has {len} scan(s); a map needs at least one other",
                self.sequence
            )));
        }
        let (start, end, stride) = (start as usize, end as usize, stride as usize);
        let skipped: Vec<usize> = (start..end)
            .step_by(stride)
            .filter(|&f| {
                matches!(
                    map_window(f, len as usize, &label),
                    Err(LabelError::EmptyWindow { .. })
                )
            })
            .collect();
        if skipped.len() == (start..end).step_by(stride).len() {
            return Err(invalid(format!(
                "no frame of {start}..{end} (stride {stride}) has another scan in its {} map \
                 window",
                label.scenario
            )));
        }
        Ok(LabellingJob {
            sequence: self.sequence.clone(),
            sequence_dir: dir.to_path_buf(),
            frame_start: start,
            frame_end: end,
            stride,
            skipped,
            label,
        })
    }
}

/// A job as clients see it.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct JobView {
    pub id: i64,
    pub kind: JobKind,
    pub state: JobState,
    pub progress: Progress,
    /// Every default resolved; tagged by `kind` like the stored spec.
    pub spec: JobSpec,
    pub idempotency_key: Option<String>,
    pub error: Option<String>,
    pub attempts: i64,
    pub created_at_ms: i64,
    pub started_at_ms: Option<i64>,
    pub finished_at_ms: Option<i64>,
}

impl JobView {
    /// The view of a stored job; a row whose spec cannot be read is an internal error, never a
    /// silently empty field.
    pub fn new(job: &JobRow) -> Result<JobView, ServiceError> {
        let spec = queue::parse_spec(job)?;
        Ok(JobView {
            id: job.id,
            kind: spec.kind(),
            state: job.state,
            progress: Progress::of(job),
            spec,
            idempotency_key: job.idempotency_key.clone(),
            error: job.error.clone(),
            attempts: job.attempts,
            created_at_ms: job.created_at,
            started_at_ms: job.started_at,
            finished_at_ms: job.finished_at,
        })
    }
}

/// A label as clients see it: matrices as 6 rows of 6, sensor frame, SI units.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct LabelView {
    pub job_id: i64,
    pub sequence: String,
    pub frame: i64,
    pub scenario: Scenario,
    pub covariance: [[f64; 6]; 6],
    pub hessian_covariance: [[f64; 6]; 6],
    pub sample_count: usize,
    pub converged_fraction: f64,
    /// 1 − the inlier fraction (absent for labels made before the inlier rule).
    pub outlier_fraction: Option<f64>,
    /// The scan-only H_self⁻¹ (absent for older labels).
    pub self_hessian_covariance: Option<[[f64; 6]; 6]>,
    pub mean: [f64; 6],
    #[schema(value_type = Object)]
    pub stats: LabelStats,
    pub label_spec: LabelSpec,
    /// The ξ_i, when asked for.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub samples: Option<Vec<[f64; 6]>>,
}

impl LabelView {
    /// The view of a stored label; a row whose scenario or spec cannot be read is an internal
    /// error.
    pub fn new(row: &LabelRow, include_samples: bool) -> Result<Self, ServiceError> {
        let corrupt = |what: &str, e: String| {
            ServiceError::Internal(format!(
                "label of job {} frame {} holds an unreadable {what}: {e}",
                row.job_id, row.frame
            ))
        };
        Ok(LabelView {
            job_id: row.job_id,
            sequence: row.sequence.clone(),
            frame: row.frame,
            scenario: row.scenario.parse().map_err(|e| corrupt("scenario", e))?,
            covariance: rows(&row.covariance),
            hessian_covariance: rows(&row.hessian_covariance),
            sample_count: row.samples.len(),
            converged_fraction: row.converged_fraction,
            outlier_fraction: row.outlier_fraction,
            self_hessian_covariance: row.self_hessian_covariance.as_ref().map(rows),
            mean: row.mean.into(),
            stats: row.stats.clone(),
            label_spec: serde_json::from_str(&row.label_spec)
                .map_err(|e| corrupt("label spec", e.to_string()))?,
            samples: include_samples.then(|| row.samples.iter().map(|s| (*s).into()).collect()),
        })
    }
}

/// A page of results and the token of the next (absent at the end).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Page<T> {
    pub items: Vec<T>,
    pub next_page_token: Option<String>,
}

pub(super) const JOBS_PAGE: (u32, u32) = (50, 500);
const LABELS_PAGE: (u32, u32) = (100, 1000);

/// The page size asked for (0 or none: the default), refused above the maximum.
pub(super) fn page_size(
    asked: Option<u32>,
    (default, max): (u32, u32),
) -> Result<u32, ServiceError> {
    match asked {
        None | Some(0) => Ok(default),
        Some(n) if n <= max => Ok(n),
        Some(n) => Err(ServiceError::InvalidArgument(format!(
            "page_size must be ≤ {max} (0 = the default {default}), got {n}"
        ))),
    }
}

pub(super) fn page_token(token: Option<&str>) -> Result<Option<i64>, ServiceError> {
    match token.filter(|t| !t.is_empty()) {
        None => Ok(None),
        Some(t) => t
            .parse::<i64>()
            .map(Some)
            .map_err(|_| ServiceError::InvalidArgument(format!("malformed page token `{t}`"))),
    }
}

/// Shared state of the labelling endpoints.
#[derive(Clone)]
pub struct LabellingService {
    pub store: Store,
    pub data_root: PathBuf,
    pub in_flight: InFlight,
    /// Wakes idle workers after a submission.
    pub wake: Arc<Notify>,
    /// Jobs one API key may have queued or running (labelling and evaluation together); 0 = no
    /// limit.
    pub max_jobs_per_key: usize,
    /// What a submission may ask for (the `max_samples`, … settings).
    pub limits: Limits,
}

impl LabellingService {
    /// Validates and queues a job; `true` when it was created, `false` when an idempotent
    /// resubmission found it.
    pub async fn submit(
        &self,
        request: &LabellingRequest,
        idempotency_key: Option<&str>,
        caller: Option<&Caller>,
    ) -> Result<(JobView, bool), ServiceError> {
        let key = idempotency_key.filter(|k| !k.is_empty());
        if key.is_some_and(|k| k.len() > 256) {
            return Err(ServiceError::InvalidArgument(
                "idempotency_key is longer than 256 bytes".into(),
            ));
        }
        let dir = data_root::resolve(&self.data_root, &request.sequence)?;
        let job = request.resolve(&dir, &self.limits)?;
        let submitter = caller.map(|c| Submitter {
            name: &c.0,
            max_active: self.max_jobs_per_key,
        });
        let submitted =
            queue::submit(&self.store, &JobSpec::Labelling(job), key, submitter).await?;
        self.wake.notify_waiters();
        Ok(match submitted {
            Submitted::Created(job) => {
                tracing::info!(job = job.id, items = job.total_items, "job queued");
                (JobView::new(&job)?, true)
            }
            Submitted::Existing(job) => (JobView::new(&job)?, false),
        })
    }

    pub async fn get(&self, id: i64) -> Result<JobView, ServiceError> {
        let job = self.store.get_job(id).await?;
        JobView::new(
            job.as_ref()
                .ok_or_else(|| ServiceError::job_not_found(id))?,
        )
    }

    pub async fn list(
        &self,
        page_size_asked: Option<u32>,
        token: Option<&str>,
    ) -> Result<Page<JobView>, ServiceError> {
        let size = page_size(page_size_asked, JOBS_PAGE)?;
        let jobs = self.store.list_jobs(page_token(token)?, size).await?;
        let next = (jobs.len() == size as usize)
            .then(|| jobs.last().map(|j| j.id.to_string()))
            .flatten();
        Ok(Page {
            items: jobs.iter().map(JobView::new).collect::<Result<_, _>>()?,
            next_page_token: next,
        })
    }

    /// Cancels a queued or running job: its items running here stop at once (between ICP
    /// runs), stored labels stay. Cancelling a cancelled job returns it; a finished one is
    /// FAILED_PRECONDITION.
    pub async fn cancel(&self, id: i64) -> Result<JobView, ServiceError> {
        let job = self
            .store
            .cancel_job(id)
            .await?
            .ok_or_else(|| ServiceError::job_not_found(id))?;
        self.in_flight.cancel_job(id);
        match job.state {
            JobState::Succeeded | JobState::Failed => Err(ServiceError::FailedPrecondition(
                format!("job {id} has already {}", job.state),
            )),
            JobState::Queued | JobState::Running | JobState::Cancelled => {
                tracing::info!(job = id, "job cancelled");
                JobView::new(&job)
            }
        }
    }

    /// Deletes a job and its labels; returns how many labels were deleted.
    pub async fn delete(&self, id: i64) -> Result<u64, ServiceError> {
        self.in_flight.cancel_job(id);
        let labels = self
            .store
            .delete_job(id)
            .await?
            .ok_or_else(|| ServiceError::job_not_found(id))?;
        tracing::info!(job = id, labels, "job deleted");
        Ok(labels)
    }

    pub async fn labels(
        &self,
        job_id: i64,
        page_size_asked: Option<u32>,
        token: Option<&str>,
        include_samples: bool,
    ) -> Result<Page<LabelView>, ServiceError> {
        self.get(job_id).await?;
        let size = page_size(page_size_asked, LABELS_PAGE)?;
        let labels = self
            .store
            .list_labels(job_id, page_token(token)?, size)
            .await?;
        let next = (labels.len() == size as usize)
            .then(|| labels.last().map(|l| l.id.to_string()))
            .flatten();
        Ok(Page {
            items: labels
                .iter()
                .map(|l| LabelView::new(l, include_samples))
                .collect::<Result<_, _>>()?,
            next_page_token: next,
        })
    }

    /// The job now, then each time its progress or state changes, ending after it finishes.
    pub fn watch(
        &self,
        id: i64,
    ) -> impl tokio_stream::Stream<Item = Result<JobView, ServiceError>> + Send + 'static {
        let service = self.clone();
        async_stream(move |tx| async move {
            let mut last: Option<(JobState, u64, u64)> = None;
            loop {
                let view = match service.get(id).await {
                    Ok(v) => v,
                    Err(e) => {
                        let _ = tx.send(Err(e)).await;
                        return;
                    }
                };
                let key = (view.state, view.progress.done, view.progress.failed);
                let finished = view.state.is_finished();
                if last.as_ref() != Some(&key) {
                    last = Some(key);
                    if tx.send(Ok(view)).await.is_err() {
                        return;
                    }
                }
                if finished {
                    return;
                }
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        })
    }
}

/// A stream fed by a task through a small channel.
fn async_stream<T, F, Fut>(body: F) -> tokio_stream::wrappers::ReceiverStream<T>
where
    T: Send + 'static,
    F: FnOnce(tokio::sync::mpsc::Sender<T>) -> Fut,
    Fut: std::future::Future<Output = ()> + Send + 'static,
{
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tokio::spawn(body(tx));
    tokio_stream::wrappers::ReceiverStream::new(rx)
}
