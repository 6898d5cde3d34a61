//! The `work_items` table: claiming with a lease, heartbeats, completion, retries, release.
//!
//! Claiming is the one statement that differs per backend: PostgreSQL selects the row with
//! `FOR UPDATE OF w SKIP LOCKED`, so concurrent claimers each take another item without waiting;
//! on SQLite the single writer (`BEGIN IMMEDIATE`) makes the subquery-and-update atomic.
//! The claim writes the work item only: the job row is touched once, when its first item is
//! claimed (guarded by its state), and a job's attempts are summed from its items, so claimers of
//! one job never queue on its row. Every statement guards on the item's state and lease owner,
//! so none relies on the single writer to be correct (issue 17).

use sqlx::{AnyConnection, Row};

use super::evaluations::insert_evaluation;
use super::events::notify_work;
use super::labels::insert_label;
use super::{Backend, EvaluationRow, LabelRow, Store, StoreError, now_ms};

/// SQLite's claim: one writer at a time, so the item the subquery picks is still claimable.
const CLAIM_SQLITE: &str = "UPDATE work_items SET state = 'leased', lease_owner = $1, \
     lease_expires_at = $2, attempts = attempts + 1, heartbeats = 0, heartbeat_at = NULL \
     WHERE id = (SELECT w.id FROM work_items w JOIN jobs j ON j.id = w.job_id \
                 WHERE j.state IN ('queued', 'running') \
                   AND ($4 IS NULL OR j.id = $4) \
                   AND (w.state = 'pending' \
                        OR (w.state = 'leased' AND w.lease_expires_at < $3 \
                            AND w.attempts < $5)) \
                 ORDER BY w.job_id, w.item LIMIT 1) \
     RETURNING id, job_id, item, attempts";

/// PostgreSQL's claim: the item row alone is locked, and one another claimer holds is skipped,
/// so claimers never wait on each other (the job row is only read).
const CLAIM_POSTGRES: &str = "WITH next AS ( \
       SELECT w.id FROM work_items w JOIN jobs j ON j.id = w.job_id \
        WHERE j.state IN ('queued', 'running') \
          AND ($4::BIGINT IS NULL OR w.job_id = $4) \
          AND (w.state = 'pending' \
               OR (w.state = 'leased' AND w.lease_expires_at < $3 AND w.attempts < $5)) \
        ORDER BY w.job_id, w.item LIMIT 1 \
        FOR UPDATE OF w SKIP LOCKED) \
     UPDATE work_items w SET state = 'leased', lease_owner = $1, lease_expires_at = $2, \
            attempts = w.attempts + 1, heartbeats = 0, heartbeat_at = NULL \
       FROM next WHERE w.id = next.id \
     RETURNING w.id, w.job_id, w.item, w.attempts";

/// What a finished work item produced, stored in the transaction that marks it done.
#[derive(Debug, Clone, Copy)]
pub enum ItemResult<'a> {
    Label(&'a LabelRow),
    Evaluation(&'a EvaluationRow),
}

/// A work item as stored (for operators and tests).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WorkItemRow {
    /// pending | leased | done | failed | cancelled
    pub state: String,
    pub lease_owner: Option<String>,
    /// Attempts so far (an attempt handed back at shutdown is not counted).
    pub attempts: i64,
    /// Heartbeats of the current (or last) attempt.
    pub heartbeats: i64,
    pub heartbeat_at: Option<i64>,
    pub error: Option<String>,
}

/// A work item leased to one worker.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Claim {
    pub item_id: i64,
    pub job_id: i64,
    /// The frame, for labelling; 0 for an evaluation's single item.
    pub item: i64,
    /// This attempt's number, from 1.
    pub attempt: i64,
}

impl Store {
    /// Leases the next item (oldest job first, then item order) of a queued or running job to
    /// `owner` for `lease_ms`. Items whose lease has expired are taken over (their worker died);
    /// those that have used all `max_attempts` are failed instead.
    ///
    /// With `only_job`, only that job's items are considered (the CLI labelling in-process).
    pub async fn claim(
        &self,
        owner: &str,
        lease_ms: i64,
        max_attempts: i64,
        only_job: Option<i64>,
    ) -> Result<Option<Claim>, StoreError> {
        let mut tx = self.begin_write().await?;
        let now = now_ms();
        let mut sweep = String::from(
            "SELECT id, job_id, attempts FROM work_items \
             WHERE state = 'leased' AND lease_expires_at < $1 AND attempts >= $2",
        );
        if self.backend == Backend::Postgres {
            // Another claimer sweeping the same item holds it: leave it to that one.
            sweep.push_str(" FOR UPDATE SKIP LOCKED");
        }
        let exhausted = sqlx::query(&sweep)
            .bind(now)
            .bind(max_attempts)
            .fetch_all(&mut *tx)
            .await?;
        for row in exhausted {
            let (id, job_id, attempts): (i64, i64, i64) =
                (row.try_get(0)?, row.try_get(1)?, row.try_get(2)?);
            let error = format!("lease expired on all {attempts} attempts (worker died?)");
            fail_item(&mut tx, id, job_id, None, &error, now).await?;
        }
        let claim_sql = match self.backend {
            Backend::Sqlite => CLAIM_SQLITE,
            Backend::Postgres => CLAIM_POSTGRES,
        };
        let claimed = sqlx::query(claim_sql)
            .bind(owner)
            .bind(now + lease_ms)
            .bind(now)
            .bind(only_job)
            .bind(max_attempts)
            .fetch_optional(&mut *tx)
            .await?;
        let claim = match claimed {
            Some(row) => Claim {
                item_id: row.try_get(0)?,
                job_id: row.try_get(1)?,
                item: row.try_get(2)?,
                attempt: row.try_get(3)?,
            },
            None => {
                tx.commit().await?;
                return Ok(None);
            }
        };
        sqlx::query(
            "UPDATE jobs SET state = 'running', started_at = COALESCE(started_at, $2), \
             updated_at = $2 WHERE id = $1 AND state = 'queued'",
        )
        .bind(claim.job_id)
        .bind(now)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(Some(claim))
    }

    /// Extends the lease; `false` when it is no longer `owner`'s (cancelled, deleted, or taken
    /// over after expiring) and the work should stop.
    pub async fn heartbeat(
        &self,
        claim: &Claim,
        owner: &str,
        lease_ms: i64,
    ) -> Result<bool, StoreError> {
        let now = now_ms();
        let held = sqlx::query(
            "UPDATE work_items SET lease_expires_at = $3, heartbeats = heartbeats + 1, \
             heartbeat_at = $4 \
             WHERE id = $1 AND lease_owner = $2 AND state = 'leased'",
        )
        .bind(claim.item_id)
        .bind(owner)
        .bind(now + lease_ms)
        .bind(now)
        .execute(&self.pool)
        .await?
        .rows_affected();
        Ok(held > 0)
    }

    /// Stores the item's label and marks it done, in one transaction. `false` (nothing written)
    /// when the lease is no longer `owner`'s; the label table's unique key makes a frame's label
    /// land at most once per job either way.
    pub async fn complete(
        &self,
        claim: &Claim,
        owner: &str,
        label: Option<&LabelRow>,
    ) -> Result<bool, StoreError> {
        self.complete_with(claim, owner, label.map(ItemResult::Label))
            .await
    }

    /// [`Store::complete`] for any kind of item result.
    pub async fn complete_with(
        &self,
        claim: &Claim,
        owner: &str,
        result: Option<ItemResult<'_>>,
    ) -> Result<bool, StoreError> {
        let mut tx = self.begin_write().await?;
        let now = now_ms();
        let held = sqlx::query(
            "UPDATE work_items SET state = 'done', lease_owner = NULL, lease_expires_at = NULL, \
             error = NULL, finished_at = $3 \
             WHERE id = $1 AND lease_owner = $2 AND state = 'leased'",
        )
        .bind(claim.item_id)
        .bind(owner)
        .bind(now)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if held == 0 {
            tx.rollback().await?;
            return Ok(false);
        }
        match result {
            Some(ItemResult::Label(label)) => insert_label(&mut tx, label, now).await?,
            Some(ItemResult::Evaluation(row)) => insert_evaluation(&mut tx, row, now).await?,
            None => {}
        }
        sqlx::query("UPDATE jobs SET done_items = done_items + 1, updated_at = $2 WHERE id = $1")
            .bind(claim.job_id)
            .bind(now)
            .execute(&mut *tx)
            .await?;
        finish_job_if_complete(&mut tx, claim.job_id, now).await?;
        tx.commit().await?;
        Ok(true)
    }

    /// Records a failed attempt: with `retry` the item goes back to the queue, else it fails
    /// for good (and the job with it, once every item has ended). The error is kept.
    pub async fn fail(
        &self,
        claim: &Claim,
        owner: &str,
        error: &str,
        retry: bool,
    ) -> Result<(), StoreError> {
        let mut tx = self.begin_write().await?;
        let now = now_ms();
        if retry {
            sqlx::query(
                "UPDATE work_items SET state = 'pending', lease_owner = NULL, \
                 lease_expires_at = NULL, error = $3 \
                 WHERE id = $1 AND lease_owner = $2 AND state = 'leased'",
            )
            .bind(claim.item_id)
            .bind(owner)
            .bind(error)
            .execute(&mut *tx)
            .await?;
            notify_work(&mut tx, self.backend).await?;
        } else {
            let error = format!("{error} (attempt {})", claim.attempt);
            fail_item(
                &mut tx,
                claim.item_id,
                claim.job_id,
                Some(owner),
                &error,
                now,
            )
            .await?;
        }
        tx.commit().await?;
        Ok(())
    }

    /// Hands an unfinished item back to the queue without counting the attempt (shutdown): the
    /// item's count goes back down, and with it its job's (the sum over its items).
    pub async fn release(&self, claim: &Claim, owner: &str) -> Result<(), StoreError> {
        let mut tx = self.begin_write().await?;
        let released = sqlx::query(
            "UPDATE work_items SET state = 'pending', lease_owner = NULL, lease_expires_at = NULL, \
             attempts = CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END \
             WHERE id = $1 AND lease_owner = $2 AND state = 'leased'",
        )
        .bind(claim.item_id)
        .bind(owner)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if released > 0 {
            notify_work(&mut tx, self.backend).await?;
        }
        tx.commit().await?;
        Ok(())
    }

    /// One work item as stored, by job and item (frame); `None` when there is no such item.
    pub async fn work_item(
        &self,
        job_id: i64,
        item: i64,
    ) -> Result<Option<WorkItemRow>, StoreError> {
        let row = sqlx::query(
            "SELECT state, lease_owner, attempts, heartbeats, heartbeat_at, error \
             FROM work_items WHERE job_id = $1 AND item = $2",
        )
        .bind(job_id)
        .bind(item)
        .fetch_optional(&self.pool)
        .await?;
        row.map(|r| -> Result<WorkItemRow, StoreError> {
            Ok(WorkItemRow {
                state: r.try_get("state")?,
                lease_owner: r.try_get("lease_owner")?,
                attempts: r.try_get("attempts")?,
                heartbeats: r.try_get("heartbeats")?,
                heartbeat_at: r.try_get("heartbeat_at")?,
                error: r.try_get("error")?,
            })
        })
        .transpose()
    }

    /// Distinct owners of leased items.
    pub async fn lease_owners(&self) -> Result<Vec<String>, StoreError> {
        Ok(sqlx::query_scalar(
            "SELECT DISTINCT lease_owner FROM work_items \
             WHERE state = 'leased' AND lease_owner IS NOT NULL",
        )
        .fetch_all(&self.pool)
        .await?)
    }

    /// Returns every item leased by `owner` to the queue (the attempt stays counted); how many.
    pub async fn release_owner(&self, owner: &str) -> Result<u64, StoreError> {
        let mut tx = self.begin_write().await?;
        let released = sqlx::query(
            "UPDATE work_items SET state = 'pending', lease_owner = NULL, lease_expires_at = NULL \
             WHERE state = 'leased' AND lease_owner = $1",
        )
        .bind(owner)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if released > 0 {
            notify_work(&mut tx, self.backend).await?;
        }
        tx.commit().await?;
        Ok(released)
    }

    /// Item counts of a job by state: (pending, leased, done, failed, cancelled).
    pub async fn item_counts(&self, job_id: i64) -> Result<[i64; 5], StoreError> {
        let rows = sqlx::query(
            "SELECT state, COUNT(*) AS n FROM work_items WHERE job_id = $1 GROUP BY state",
        )
        .bind(job_id)
        .fetch_all(&self.pool)
        .await?;
        let mut counts = [0; 5];
        for row in rows {
            let state: String = row.try_get("state")?;
            let n: i64 = row.try_get("n")?;
            let slot = ["pending", "leased", "done", "failed", "cancelled"]
                .iter()
                .position(|s| *s == state)
                .ok_or_else(|| StoreError::Corrupt(format!("work item state `{state}`")))?;
            counts[slot] = n;
        }
        Ok(counts)
    }
}

/// Fails a leased item for good (held by `owner`, when given) and counts it on its job; nothing
/// when the item is no longer leased (or no longer `owner`'s), so it is never counted twice.
async fn fail_item(
    tx: &mut AnyConnection,
    item_id: i64,
    job_id: i64,
    owner: Option<&str>,
    error: &str,
    now: i64,
) -> Result<(), StoreError> {
    let item: Option<i64> = sqlx::query_scalar(
        "UPDATE work_items SET state = 'failed', lease_owner = NULL, lease_expires_at = NULL, \
         error = $2, finished_at = $3 \
         WHERE id = $1 AND state = 'leased' AND ($4 IS NULL OR lease_owner = $4) \
         RETURNING item",
    )
    .bind(item_id)
    .bind(error)
    .bind(now)
    .bind(owner)
    .fetch_optional(&mut *tx)
    .await?;
    let Some(item) = item else {
        return Ok(());
    };
    sqlx::query(
        "UPDATE jobs SET failed_items = failed_items + 1, updated_at = $3, \
         error = COALESCE(error, $2) WHERE id = $1",
    )
    .bind(job_id)
    .bind(format!("item {item}: {error}"))
    .bind(now)
    .execute(&mut *tx)
    .await?;
    finish_job_if_complete(tx, job_id, now).await
}

async fn finish_job_if_complete(
    tx: &mut AnyConnection,
    job_id: i64,
    now: i64,
) -> Result<(), StoreError> {
    sqlx::query(
        "UPDATE jobs SET state = CASE WHEN failed_items > 0 THEN 'failed' ELSE 'succeeded' END, \
         finished_at = $2, updated_at = $2 \
         WHERE id = $1 AND state IN ('queued', 'running') \
           AND done_items + failed_items >= total_items",
    )
    .bind(job_id)
    .bind(now)
    .execute(&mut *tx)
    .await?;
    Ok(())
}
