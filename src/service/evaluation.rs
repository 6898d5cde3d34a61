//! The evaluation service: evaluations are `evaluation` jobs on the labelling queue (one work
//! item each), their results stored in SQLite and served with plots.
//!
//! Submission resolves everything once: the sequence inside the data root, and the model's
//! serving version, pinned (name, version, sha256) for the whole evaluation.

use std::path::PathBuf;
use std::sync::Arc;

use serde::Serialize;
use tokio::sync::Notify;

use super::data_root;
use super::error::ServiceError;
use super::labelling::{JOBS_PAGE, JobView, Page, page_size, page_token};
use super::limits::Limits;
use crate::auth::Caller;
use crate::evaluation::{self, DEFAULT_WINDOW, EvaluationJob, EvaluationResult, ModelPin, Plot};
use crate::filter::{MeasurementKind, RunMode};
use crate::jobs::JobKind;
use crate::jobs::queue::{self, Submitted};
use crate::jobs::spec::JobSpec;
use crate::labelling::Scenario;
use crate::model::repository::Repository;
use crate::odometry::OdometryConfig;
use crate::store::jobs::Submitter;
use crate::store::{JobRow, Store};

/// What a client asks for; absent fields take the documented defaults.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EvaluationRequest {
    /// A sequence directory relative to the data root, with poses.txt as the reference.
    pub sequence: String,
    /// `slam` (default): the odometry regime of the paper's Table III.
    pub scenario: Option<Scenario>,
    /// Model name in the repository; default: the scenario's name (`slam`).
    pub model: Option<String>,
    /// Frames per window; default 200 (use 50 for short sequences such as riverside02).
    pub window: Option<u64>,
    /// Filter runs to compare; default both `per_frame` and `fixed`.
    pub modes: Option<Vec<RunMode>>,
    /// Previous scans in the odometry's local map; default 10.
    pub map_frames: Option<u64>,
    /// Tune the filter's process noise on the fixed baseline (default true); false uses the
    /// filter's defaults for both runs.
    pub tune: Option<bool>,
    /// How the filter rows fuse the odometry; default `pose` (the paper's protocol).
    pub measurement: Option<MeasurementKind>,
    /// A two-part model's p-gated row skips frames with p ≥ this, in (0, 1]; default 0.5.
    pub outlier_gate: Option<f64>,
    /// Every filter row also fuses the sequence's wheel_speed.txt; default false.
    pub wheel_speed: Option<bool>,
}

/// An evaluation as clients see it: the job, and its result once it succeeded.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct EvaluationView {
    #[serde(flatten)]
    pub job: JobView,
    /// The stored result (per-window tables, summary, improvement %); null until it succeeded.
    #[schema(value_type = Option<Object>)]
    pub result: Option<EvaluationResult>,
    /// What `GET /v1/evaluations/{id}/plots/{name}.svg` serves, once there is a result.
    pub plots: Vec<Plot>,
}

/// Shared state of the evaluation endpoints.
#[derive(Clone)]
pub struct EvaluationService {
    pub store: Store,
    pub data_root: PathBuf,
    pub model_root: PathBuf,
    pub repository: Arc<Repository>,
    pub wake: Arc<Notify>,
    /// As [`super::labelling::LabellingService::max_jobs_per_key`].
    pub max_jobs_per_key: usize,
    /// As [`super::labelling::LabellingService::limits`].
    pub limits: Limits,
}

fn not_an_evaluation(id: i64) -> ServiceError {
    ServiceError::NotFound(format!("no evaluation with id {id}"))
}

impl EvaluationService {
    /// Resolves and pins the request into a job spec.
    pub fn resolve(&self, request: &EvaluationRequest) -> Result<EvaluationJob, ServiceError> {
        let invalid = |m: String| ServiceError::InvalidArgument(m);
        let scenario = request.scenario.unwrap_or(Scenario::Slam);
        match scenario {
            Scenario::Slam => {}
            Scenario::Localization => {
                return Err(invalid(format!(
                    "scenario `{scenario}` is not supported: evaluations run odometry, the \
                     `slam` regime (scan-to-local-map ICP)"
                )));
            }
        }
        let dir = data_root::resolve(&self.data_root, &request.sequence)?;
        let name = request
            .model
            .clone()
            .unwrap_or_else(|| scenario.as_str().into());
        let served = self.repository.serving(&name)?;
        let modes = request.modes.clone().unwrap_or(RunMode::BOTH.to_vec());
        let job = EvaluationJob {
            sequence: request.sequence.clone(),
            sequence_dir: dir,
            model: ModelPin {
                name: served.info.name.clone(),
                version: served.info.version,
                sha256: served.info.sha256.clone(),
                root: self.model_root.clone(),
            },
            scenario,
            window: request.window.unwrap_or(DEFAULT_WINDOW as u64) as usize,
            modes,
            map_frames: request
                .map_frames
                .unwrap_or(OdometryConfig::default().map_frames as u64)
                as usize,
            tune: request.tune.unwrap_or(true),
            outlier_gate: request
                .outlier_gate
                .unwrap_or(crate::evaluation::OUTLIER_GATE),
            measurement: request.measurement.unwrap_or_default(),
            wheel_speed: request.wheel_speed.unwrap_or(false),
        };
        if job.wheel_speed && !job.sequence_dir.join("wheel_speed.txt").is_file() {
            return Err(invalid(format!(
                "wheel_speed: sequence `{}` has no wheel_speed.txt (one odometer speed in m/s \
                 per scan)",
                request.sequence
            )));
        }
        job.validate().map_err(invalid)?;
        self.limits
            .check_map_frames(job.map_frames)
            .map_err(invalid)?;
        Ok(job)
    }

    /// Queues an evaluation; `true` when created, `false` when an idempotent resubmission found it.
    pub async fn submit(
        &self,
        request: &EvaluationRequest,
        idempotency_key: Option<&str>,
        caller: Option<&Caller>,
    ) -> Result<(EvaluationView, bool), ServiceError> {
        let key = idempotency_key.filter(|k| !k.is_empty());
        let job = self.resolve(request)?;
        let spec = JobSpec::Evaluation(job);
        let submitter = caller.map(|c| Submitter {
            name: &c.0,
            max_active: self.max_jobs_per_key,
        });
        let submitted = queue::submit(&self.store, &spec, key, submitter).await?;
        self.wake.notify_waiters();
        Ok(match submitted {
            Submitted::Created(job) => {
                tracing::info!(job = job.id, sequence = %request.sequence, "evaluation queued");
                (self.view(&job, false).await?, true)
            }
            Submitted::Existing(job) => (self.view(&job, true).await?, false),
        })
    }

    async fn view(&self, job: &JobRow, with_result: bool) -> Result<EvaluationView, ServiceError> {
        let stored = if with_result {
            self.store.get_evaluation(job.id).await?
        } else {
            None
        };
        let plots = if stored.is_some() {
            Plot::ALL.to_vec()
        } else {
            Vec::new()
        };
        Ok(EvaluationView {
            job: JobView::new(job)?,
            result: stored.map(|s| s.result),
            plots,
        })
    }

    async fn job(&self, id: i64) -> Result<JobRow, ServiceError> {
        match self.store.get_job(id).await? {
            Some(job) if job.kind == JobKind::Evaluation.as_str() => Ok(job),
            _ => Err(not_an_evaluation(id)),
        }
    }

    pub async fn get(&self, id: i64) -> Result<EvaluationView, ServiceError> {
        let job = self.job(id).await?;
        self.view(&job, true).await
    }

    /// Evaluations newest first, without their results (fetch one for its result).
    pub async fn list(
        &self,
        page_size_asked: Option<u32>,
        token: Option<&str>,
    ) -> Result<Page<EvaluationView>, ServiceError> {
        let size = page_size(page_size_asked, JOBS_PAGE)?;
        let jobs = self
            .store
            .list_jobs_of_kind(JobKind::Evaluation.as_str(), page_token(token)?, size)
            .await?;
        let next = (jobs.len() == size as usize)
            .then(|| jobs.last().map(|j| j.id.to_string()))
            .flatten();
        let mut items = Vec::with_capacity(jobs.len());
        for job in &jobs {
            items.push(self.view(job, false).await?);
        }
        Ok(Page {
            items,
            next_page_token: next,
        })
    }

    /// `plot` of evaluation `id` as SVG.
    pub async fn plot(&self, id: i64, plot: Plot) -> Result<String, ServiceError> {
        let job = self.job(id).await?;
        let stored = self.store.get_evaluation(id).await?.ok_or_else(|| {
            ServiceError::FailedPrecondition(format!(
                "evaluation {id} has no result yet (state {})",
                job.state
            ))
        })?;
        let (sequence, series) = (stored.sequence, stored.series);
        tokio::task::spawn_blocking(move || evaluation::plot(plot, &sequence, &series))
            .await
            .map_err(|e| ServiceError::Internal(format!("plot task: {e}")))
    }
}
