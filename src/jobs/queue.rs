//! Submitting jobs and reporting on them; the bookkeeping shared by the server and the CLI.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use serde::Serialize;

use super::spec::JobSpec;
use crate::store::jobs::{Inserted, Submitter};
use crate::store::{JobRow, Store, StoreError, now_ms};

#[derive(Debug, thiserror::Error)]
pub enum QueueError {
    #[error("idempotency key `{key}` is already used by job {job_id} with a different spec")]
    KeyConflict { key: String, job_id: i64 },
    #[error("job {job_id} holds an unreadable spec: {reason}")]
    BadStoredSpec { job_id: i64, reason: String },
    #[error(
        "key `{key}` already has {active} jobs queued or running (max_jobs_per_key = {limit}): \
         wait for one to finish or cancel one"
    )]
    TooManyJobs {
        key: String,
        active: i64,
        limit: usize,
    },
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// Frames done out of total, the rate and the time left.
///
/// The rate is measured up to the latest item done (not up to now), so it holds still between
/// completions instead of sagging; the time left counts down from that moment at that rate (at
/// least 1 s while items are left). Both are rounded: the rate to 4 significant digits, the time
/// left to whole seconds.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Progress {
    pub total: u64,
    pub done: u64,
    pub failed: u64,
    /// Items per second from the job's start to its latest item done (0 before the first).
    pub rate: f64,
    /// Seconds left at `rate`, counted down since the latest item done; `None` until it is
    /// known, 0 once finished.
    pub eta_seconds: Option<f64>,
    /// What the running item is doing (an evaluation's stage and frame), while it runs.
    pub detail: Option<String>,
}

/// `x` to 4 significant digits.
fn significant(x: f64) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let scale = 10f64.powi(3 - x.abs().log10().floor() as i32);
    (x * scale).round() / scale
}

impl Progress {
    pub fn of(job: &JobRow) -> Progress {
        Self::at(job, now_ms())
    }

    /// The progress as of `now` (Unix ms).
    pub fn at(job: &JobRow, now: i64) -> Progress {
        let total = job.total_items.max(0) as u64;
        let done = job.done_items.max(0) as u64;
        let failed = job.failed_items.max(0) as u64;
        let end = job.finished_at.unwrap_or(now);
        // Up to the latest item done: between completions nothing new is known.
        let measured_to = job.last_done_at.unwrap_or(end).min(end);
        let rate = match job.started_at {
            Some(start) if done > 0 && measured_to > start => {
                done as f64 / ((measured_to - start) as f64 / 1e3)
            }
            _ => 0.0,
        };
        let left = total.saturating_sub(done + failed);
        let eta_seconds = if job.state.is_finished() {
            Some(0.0)
        } else if rate > 0.0 {
            let since = (now - measured_to).max(0) as f64 / 1e3;
            let eta = left as f64 / rate - since;
            Some(if left > 0 { eta.max(1.0) } else { 0.0 }.round())
        } else {
            None
        };
        Progress {
            total,
            done,
            failed,
            rate: significant(rate),
            eta_seconds,
            detail: job.detail.clone().filter(|_| !job.state.is_finished()),
        }
    }
}

#[cfg(test)]
mod progress_tests {
    use super::*;
    use crate::store::jobs::JobState;

    fn running(done: i64, last_done_at: Option<i64>) -> JobRow {
        JobRow {
            id: 1,
            kind: "labelling".into(),
            spec: "{}".into(),
            state: JobState::Running,
            idempotency_key: None,
            total_items: 5,
            done_items: done,
            failed_items: 0,
            attempts: done,
            error: None,
            created_at: 0,
            started_at: Some(0),
            finished_at: None,
            updated_at: 0,
            detail: None,
            last_done_at,
        }
    }

    #[test]
    fn eta_counts_down_between_completions_and_is_rounded() {
        // 2 of 5 done, the second at 30 s: 1/15 items/s, 45 s left at that moment.
        let job = running(2, Some(30_000));
        let at = |s: i64| Progress::at(&job, s * 1000);
        assert_eq!(at(30).eta_seconds, Some(45.0));
        assert_eq!(at(40).eta_seconds, Some(35.0));
        assert_eq!(at(60).eta_seconds, Some(15.0));
        // Overdue: at least 1 s while items are left, never negative or growing.
        assert_eq!(at(200).eta_seconds, Some(1.0));
        // The rate holds still between completions (the old since-start rate sagged).
        assert_eq!(at(31).rate, at(59).rate);
        assert_eq!(at(31).rate, 0.06667);
        // The third item at 45 s: 1/15 items/s again, 30 s left from then.
        let next = running(3, Some(45_000));
        assert_eq!(Progress::at(&next, 45_000).eta_seconds, Some(30.0));
        // Nothing done yet: unknown.
        assert_eq!(Progress::at(&running(0, None), 10_000).eta_seconds, None);
    }

    #[test]
    fn four_significant_digits() {
        assert_eq!(significant(0.223363859727496), 0.2234);
        assert_eq!(significant(1234.5678), 1235.0);
        assert_eq!(significant(0.0), 0.0);
    }
}

/// Whether a submission created a job or found the one its idempotency key names.
#[derive(Debug, Clone, PartialEq)]
pub enum Submitted {
    Created(JobRow),
    Existing(JobRow),
}

impl Submitted {
    pub fn job(&self) -> &JobRow {
        match self {
            Submitted::Created(j) | Submitted::Existing(j) => j,
        }
    }
}

/// Queues `spec`. With a key already in use, the same spec returns that job and a different one
/// is refused with [`QueueError::KeyConflict`].
pub async fn submit(
    store: &Store,
    spec: &JobSpec,
    idempotency_key: Option<&str>,
    submitter: Option<Submitter<'_>>,
) -> Result<Submitted, QueueError> {
    let text = serde_json::to_string(spec).expect("a job spec serialises");
    let items = spec.items();
    match store
        .insert_job(
            spec.kind().as_str(),
            &text,
            idempotency_key,
            &items,
            submitter,
        )
        .await?
    {
        Inserted::OverLimit { active } => {
            let s = submitter.expect("only a submitter has a limit");
            Err(QueueError::TooManyJobs {
                key: s.name.to_string(),
                active,
                limit: s.max_active,
            })
        }
        Inserted::Created(job) => Ok(Submitted::Created(job)),
        Inserted::Existing(job) => {
            if parse_spec(&job)? == *spec {
                Ok(Submitted::Existing(job))
            } else {
                Err(QueueError::KeyConflict {
                    key: idempotency_key.unwrap_or_default().to_string(),
                    job_id: job.id,
                })
            }
        }
    }
}

/// The spec a job row holds.
pub fn parse_spec(job: &JobRow) -> Result<JobSpec, QueueError> {
    serde_json::from_str(&job.spec).map_err(|e| QueueError::BadStoredSpec {
        job_id: job.id,
        reason: e.to_string(),
    })
}

/// Cancel flags of the work items running in this process, by job, so that cancelling or
/// deleting a job stops its work at once rather than at the next heartbeat.
#[derive(Debug, Clone, Default)]
pub struct InFlight {
    flags: Arc<Mutex<HashMap<i64, Vec<Arc<AtomicBool>>>>>,
}

impl InFlight {
    /// Registers a running item of `job_id`; dropping the guard deregisters it.
    pub fn register(&self, job_id: i64) -> InFlightGuard {
        let flag = Arc::new(AtomicBool::new(false));
        self.lock().entry(job_id).or_default().push(flag.clone());
        InFlightGuard {
            owner: self.clone(),
            job_id,
            flag,
        }
    }

    /// Raises the cancel flag of every running item of `job_id`.
    pub fn cancel_job(&self, job_id: i64) {
        if let Some(flags) = self.lock().get(&job_id) {
            flags.iter().for_each(|f| f.store(true, Ordering::Relaxed));
        }
    }

    /// Raises every flag (shutdown).
    pub fn cancel_all(&self) {
        for flags in self.lock().values() {
            flags.iter().for_each(|f| f.store(true, Ordering::Relaxed));
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<i64, Vec<Arc<AtomicBool>>>> {
        self.flags.lock().unwrap_or_else(|p| p.into_inner())
    }
}

pub struct InFlightGuard {
    owner: InFlight,
    job_id: i64,
    flag: Arc<AtomicBool>,
}

impl InFlightGuard {
    pub fn flag(&self) -> Arc<AtomicBool> {
        self.flag.clone()
    }
}

impl Drop for InFlightGuard {
    fn drop(&mut self) {
        let mut map = self.owner.lock();
        if let Some(flags) = map.get_mut(&self.job_id) {
            flags.retain(|f| !Arc::ptr_eq(f, &self.flag));
            if flags.is_empty() {
                map.remove(&self.job_id);
            }
        }
    }
}
