//! What `GET /metrics` reports about the service's state, read at scrape time: jobs and work
//! items from the database, models and the inference queue from the repository. The transport
//! renders the [`Snapshot`] (`crate::telemetry::render`).

use super::ServiceError;
use super::covariance::CovarianceService;
use super::labelling::LabellingService;
use crate::jobs::spec::JobKind;
use crate::model::repository::VersionState;
use crate::store::jobs::JobState;
use crate::telemetry::{ModelGauges, Snapshot};

/// The state gauges now; `lease_ms` dates leased items that have not heartbeated yet.
pub async fn snapshot(
    labelling: &LabellingService,
    covariance: &CovarianceService,
    lease_ms: i64,
) -> Result<Snapshot, ServiceError> {
    let now = crate::time::now_ms();
    let stats = labelling.store.queue_stats(now - 60_000, lease_ms).await?;
    let count = |kind: &str, state: &str| {
        stats
            .jobs
            .iter()
            .find(|(k, s, _)| k == kind && s == state)
            .map_or(0, |j| j.2)
    };
    let kinds = [JobKind::Labelling, JobKind::Evaluation];
    let states = [
        JobState::Queued,
        JobState::Running,
        JobState::Succeeded,
        JobState::Failed,
        JobState::Cancelled,
    ];
    let mut jobs = Vec::new();
    for kind in kinds {
        for state in states {
            jobs.push((
                kind.as_str(),
                state.as_str(),
                count(kind.as_str(), state.as_str()),
            ));
        }
    }
    let done_last_minute = kinds
        .iter()
        .map(|k| {
            let n = stats.done_since.iter().find(|(kind, _)| kind == k.as_str());
            (k.as_str(), n.map_or(0, |d| d.1))
        })
        .collect();
    let repository = covariance.repository.clone();
    let statuses = tokio::task::spawn_blocking(move || repository.statuses())
        .await
        .map_err(|e| ServiceError::Internal(format!("reading model states: {e}")))?;
    let all_states = [
        VersionState::Pending,
        VersionState::Serving,
        VersionState::Standby,
        VersionState::Failed,
    ];
    let models = statuses
        .into_iter()
        .map(|m| ModelGauges {
            versions: all_states
                .iter()
                .map(|s| {
                    (
                        s.as_str(),
                        m.versions.iter().filter(|v| v.state == *s).count(),
                    )
                })
                .collect(),
            serving: m
                .serving_version
                .zip(m.counters)
                .map(|(v, c)| (v, [c.requests, c.batches, c.bad_outputs, c.runtime_errors])),
            ready: m.ready,
            name: m.name,
        })
        .collect();
    Ok(Snapshot {
        models,
        queue_depth: covariance.in_flight(),
        queue_capacity: covariance.capacity(),
        jobs,
        leased: stats.leased,
        heartbeat_age: stats
            .oldest_heartbeat_ms
            .map(|t| std::time::Duration::from_millis(now.saturating_sub(t).max(0) as u64)),
        done_last_minute,
    })
}
