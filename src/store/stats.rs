//! What `/metrics` reads from the database at scrape time: jobs by kind and state, leased work
//! items and their oldest heartbeat, items finished recently. Correct across processes sharing
//! the file, since it is read, not counted.

use sqlx::Row;

use super::{Store, StoreError};

#[derive(Debug, Clone, Default, PartialEq)]
pub struct QueueStats {
    /// (kind, state, jobs), only the pairs present.
    pub jobs: Vec<(String, String, i64)>,
    /// Work items leased now.
    pub leased: i64,
    /// Unix ms of the oldest sign of life among leased items: the last heartbeat, or the claim
    /// for an item not heartbeated yet.
    pub oldest_heartbeat_ms: Option<i64>,
    /// (kind, items done since `since_ms`).
    pub done_since: Vec<(String, i64)>,
}

impl Store {
    /// `lease_ms` recovers an un-heartbeated item's claim time from its lease expiry.
    pub async fn queue_stats(
        &self,
        since_ms: i64,
        lease_ms: i64,
    ) -> Result<QueueStats, StoreError> {
        let jobs = sqlx::query("SELECT kind, state, COUNT(*) FROM jobs GROUP BY kind, state")
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(|r| Ok((r.try_get(0)?, r.try_get(1)?, r.try_get(2)?)))
            .collect::<Result<Vec<_>, sqlx::Error>>()?;
        let leased = sqlx::query(
            "SELECT COUNT(*), MIN(COALESCE(heartbeat_at, lease_expires_at - $1)) \
             FROM work_items WHERE state = 'leased'",
        )
        .bind(lease_ms)
        .fetch_one(&self.pool)
        .await?;
        let done_since = sqlx::query(
            "SELECT j.kind, COUNT(*) FROM work_items w JOIN jobs j ON j.id = w.job_id \
             WHERE w.state = 'done' AND w.finished_at >= $1 GROUP BY j.kind",
        )
        .bind(since_ms)
        .fetch_all(&self.pool)
        .await?
        .iter()
        .map(|r| Ok((r.try_get(0)?, r.try_get(1)?)))
        .collect::<Result<Vec<_>, sqlx::Error>>()?;
        Ok(QueueStats {
            jobs,
            leased: leased.try_get(0)?,
            oldest_heartbeat_ms: leased.try_get(1)?,
            done_since,
        })
    }
}
