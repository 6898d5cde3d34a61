//! The `jobs` table.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use sqlx::Row;
use sqlx::any::AnyRow;

use super::events::{notify_cancel, notify_work};
use super::{Backend, Store, StoreError, now_ms};

/// One row of `jobs`.
#[derive(Debug, Clone, PartialEq)]
pub struct JobRow {
    pub id: i64,
    pub kind: String,
    /// JSON of the resolved [`crate::jobs::spec::JobSpec`].
    pub spec: String,
    pub state: JobState,
    pub idempotency_key: Option<String>,
    pub total_items: i64,
    pub done_items: i64,
    pub failed_items: i64,
    pub attempts: i64,
    pub error: Option<String>,
    pub created_at: i64,
    pub started_at: Option<i64>,
    pub finished_at: Option<i64>,
    pub updated_at: i64,
    /// What the running item is doing now (evaluations: "odometry 120/281").
    pub detail: Option<String>,
    /// When its latest item was done (Unix ms), from the work items.
    pub last_done_at: Option<i64>,
}

/// A job's attempts are the sum of its items' (a claim writes the item only).
const COLUMNS: &str = "id, kind, spec, state, idempotency_key, total_items, done_items, \
                       failed_items, \
                       (SELECT CAST(COALESCE(SUM(w.attempts), 0) AS BIGINT) FROM work_items w \
                        WHERE w.job_id = jobs.id) AS attempts, \
                       error, created_at, started_at, finished_at, updated_at, detail, \
                       (SELECT MAX(w.finished_at) FROM work_items w \
                        WHERE w.job_id = jobs.id AND w.state = 'done') AS last_done_at";

fn from_row(row: &AnyRow) -> Result<JobRow, StoreError> {
    let state: String = row.try_get("state")?;
    Ok(JobRow {
        id: row.try_get("id")?,
        kind: row.try_get("kind")?,
        spec: row.try_get("spec")?,
        state: state.parse().map_err(StoreError::Corrupt)?,
        idempotency_key: row.try_get("idempotency_key")?,
        total_items: row.try_get("total_items")?,
        done_items: row.try_get("done_items")?,
        failed_items: row.try_get("failed_items")?,
        attempts: row.try_get("attempts")?,
        error: row.try_get("error")?,
        created_at: row.try_get("created_at")?,
        started_at: row.try_get("started_at")?,
        finished_at: row.try_get("finished_at")?,
        updated_at: row.try_get("updated_at")?,
        detail: row.try_get("detail")?,
        last_done_at: row.try_get("last_done_at")?,
    })
}

/// What [`Store::insert_job`] did.
#[derive(Debug, Clone, PartialEq)]
pub enum Inserted {
    Created(JobRow),
    /// The idempotency key was taken; this is the job that holds it (its spec may differ).
    Existing(JobRow),
    /// The submitter already has this many jobs queued or running (the limit); nothing written.
    OverLimit {
        active: i64,
    },
}

/// Who submits a job, and how many active (queued or running) jobs they may have.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Submitter<'a> {
    /// The API key's name.
    pub name: &'a str,
    /// 0: no limit.
    pub max_active: usize,
}

impl Store {
    /// Creates a job and its work items in one transaction. With a key that is already taken,
    /// nothing is written and the existing job is returned.
    pub async fn insert_job(
        &self,
        kind: &str,
        spec: &str,
        idempotency_key: Option<&str>,
        items: &[i64],
        submitter: Option<Submitter<'_>>,
    ) -> Result<Inserted, StoreError> {
        // One write transaction: on SQLite (BEGIN IMMEDIATE) the count and the insert cannot
        // interleave with another submission's; on PostgreSQL a lock per submitter does that for
        // the count, and the key's UNIQUE constraint for the idempotency key.
        let mut tx = self.begin_write().await?;
        if let Some(key) = idempotency_key {
            let sql = format!("SELECT {COLUMNS} FROM jobs WHERE idempotency_key = $1");
            if let Some(row) = sqlx::query(&sql).bind(key).fetch_optional(&mut *tx).await? {
                return Ok(Inserted::Existing(from_row(&row)?));
            }
        }
        if let Some(s) = submitter.filter(|s| s.max_active > 0) {
            if self.backend == Backend::Postgres {
                sqlx::query("SELECT pg_advisory_xact_lock(hashtext($1))")
                    .bind(s.name)
                    .execute(&mut *tx)
                    .await?;
            }
            let active: i64 = sqlx::query(
                "SELECT COUNT(*) FROM jobs WHERE submitted_by = $1 \
                 AND state IN ('queued', 'running')",
            )
            .bind(s.name)
            .fetch_one(&mut *tx)
            .await?
            .try_get(0)?;
            if active >= s.max_active as i64 {
                return Ok(Inserted::OverLimit { active });
            }
        }
        let now = now_ms();
        let id: Option<i64> = sqlx::query_scalar(
            "INSERT INTO jobs (kind, spec, state, idempotency_key, total_items, created_at, \
             updated_at, submitted_by) VALUES ($1, $2, 'queued', $3, $4, $5, $5, $6) \
             ON CONFLICT (idempotency_key) DO NOTHING RETURNING id",
        )
        .bind(kind)
        .bind(spec)
        .bind(idempotency_key)
        .bind(items.len() as i64)
        .bind(now)
        .bind(submitter.map(|s| s.name))
        .fetch_optional(&mut *tx)
        .await?;
        let Some(id) = id else {
            // A submission with the same key committed after the lookup above (PostgreSQL:
            // another API node); its job is the answer.
            drop(tx);
            let sql = format!("SELECT {COLUMNS} FROM jobs WHERE idempotency_key = $1");
            let row = sqlx::query(&sql)
                .bind(idempotency_key)
                .fetch_one(&self.pool)
                .await?;
            return Ok(Inserted::Existing(from_row(&row)?));
        };
        for item in items {
            sqlx::query("INSERT INTO work_items (job_id, item) VALUES ($1, $2)")
                .bind(id)
                .bind(item)
                .execute(&mut *tx)
                .await?;
        }
        if items.is_empty() {
            sqlx::query(
                "UPDATE jobs SET state = 'succeeded', started_at = $2, finished_at = $2 \
                 WHERE id = $1",
            )
            .bind(id)
            .bind(now)
            .execute(&mut *tx)
            .await?;
        }
        if !items.is_empty() {
            notify_work(&mut tx, self.backend).await?;
        }
        let sql = format!("SELECT {COLUMNS} FROM jobs WHERE id = $1");
        let row = from_row(&sqlx::query(&sql).bind(id).fetch_one(&mut *tx).await?)?;
        tx.commit().await?;
        Ok(Inserted::Created(row))
    }

    pub async fn get_job(&self, id: i64) -> Result<Option<JobRow>, StoreError> {
        let sql = format!("SELECT {COLUMNS} FROM jobs WHERE id = $1");
        let row = sqlx::query(&sql)
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(from_row).transpose()
    }

    /// Jobs newest first, with ids below `before` when given.
    pub async fn list_jobs(
        &self,
        before: Option<i64>,
        limit: u32,
    ) -> Result<Vec<JobRow>, StoreError> {
        let sql = format!("SELECT {COLUMNS} FROM jobs WHERE id < $1 ORDER BY id DESC LIMIT $2");
        let rows = sqlx::query(&sql)
            .bind(before.unwrap_or(i64::MAX))
            .bind(limit as i64)
            .fetch_all(&self.pool)
            .await?;
        rows.iter().map(from_row).collect()
    }

    /// Jobs of one kind, newest first, with ids below `before` when given.
    pub async fn list_jobs_of_kind(
        &self,
        kind: &str,
        before: Option<i64>,
        limit: u32,
    ) -> Result<Vec<JobRow>, StoreError> {
        let sql = format!(
            "SELECT {COLUMNS} FROM jobs WHERE kind = $1 AND id < $2 ORDER BY id DESC LIMIT $3"
        );
        let rows = sqlx::query(&sql)
            .bind(kind)
            .bind(before.unwrap_or(i64::MAX))
            .bind(limit as i64)
            .fetch_all(&self.pool)
            .await?;
        rows.iter().map(from_row).collect()
    }

    /// Marks a queued or running job cancelled and every unfinished item with it. Returns the
    /// job as it now is (unchanged if it had already finished), `None` if there is none.
    pub async fn cancel_job(&self, id: i64) -> Result<Option<JobRow>, StoreError> {
        let mut tx = self.begin_write().await?;
        let now = now_ms();
        let changed = sqlx::query(
            "UPDATE jobs SET state = 'cancelled', finished_at = $2, updated_at = $2 \
             WHERE id = $1 AND state IN ('queued', 'running')",
        )
        .bind(id)
        .bind(now)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if changed > 0 {
            sqlx::query(
                "UPDATE work_items SET state = 'cancelled', lease_owner = NULL, \
                 lease_expires_at = NULL, finished_at = $2 \
                 WHERE job_id = $1 AND state IN ('pending', 'leased')",
            )
            .bind(id)
            .bind(now)
            .execute(&mut *tx)
            .await?;
            notify_cancel(&mut tx, self.backend, id).await?;
        }
        let sql = format!("SELECT {COLUMNS} FROM jobs WHERE id = $1");
        let row = sqlx::query(&sql).bind(id).fetch_optional(&mut *tx).await?;
        tx.commit().await?;
        row.as_ref().map(from_row).transpose()
    }

    /// Deletes a job with its work items and labels; returns how many labels went with it, or
    /// `None` if there was no such job.
    pub async fn delete_job(&self, id: i64) -> Result<Option<u64>, StoreError> {
        let mut tx = self.begin_write().await?;
        let labels: i64 = sqlx::query("SELECT COUNT(*) AS n FROM labels WHERE job_id = $1")
            .bind(id)
            .fetch_one(&mut *tx)
            .await?
            .try_get("n")?;
        let deleted = sqlx::query("DELETE FROM jobs WHERE id = $1")
            .bind(id)
            .execute(&mut *tx)
            .await?
            .rows_affected();
        if deleted > 0 {
            notify_cancel(&mut tx, self.backend, id).await?;
        }
        tx.commit().await?;
        Ok((deleted > 0).then_some(labels as u64))
    }
}

/// Where a job is in its life: queued → running → succeeded | failed | cancelled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobState {
    pub fn as_str(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Running => "running",
            JobState::Succeeded => "succeeded",
            JobState::Failed => "failed",
            JobState::Cancelled => "cancelled",
        }
    }

    pub fn is_finished(self) -> bool {
        matches!(
            self,
            JobState::Succeeded | JobState::Failed | JobState::Cancelled
        )
    }
}

impl fmt::Display for JobState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for JobState {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s {
            "queued" => JobState::Queued,
            "running" => JobState::Running,
            "succeeded" => JobState::Succeeded,
            "failed" => JobState::Failed,
            "cancelled" => JobState::Cancelled,
            _ => return Err(format!("unknown job state `{s}`")),
        })
    }
}
