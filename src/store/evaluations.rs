//! The `evaluations` table: the stored result of each `evaluation` job, and the `jobs.detail`
//! line that says what a long-running item is doing.

use sqlx::{AnyConnection, Row};

use super::{Store, StoreError, now_ms};
use crate::evaluation::{EvaluationResult, EvaluationSeries};

/// One stored evaluation; the columns hold `result` and `series` as JSON.
#[derive(Debug, Clone, PartialEq)]
pub struct EvaluationRow {
    pub job_id: i64,
    pub sequence: String,
    /// The summary clients fetch.
    pub result: EvaluationResult,
    /// Per-frame data for the plots.
    pub series: EvaluationSeries,
    pub created_at: i64,
}

pub(super) async fn insert_evaluation(
    tx: &mut AnyConnection,
    row: &EvaluationRow,
    now: i64,
) -> Result<(), StoreError> {
    sqlx::query(
        "INSERT INTO evaluations (job_id, sequence, result, series, created_at) \
         VALUES ($1, $2, $3, $4, $5) ON CONFLICT (job_id) DO NOTHING",
    )
    .bind(row.job_id)
    .bind(&row.sequence)
    .bind(serde_json::to_string(&row.result).expect("a result serialises"))
    .bind(serde_json::to_string(&row.series).expect("a series serialises"))
    .bind(now)
    .execute(&mut *tx)
    .await?;
    Ok(())
}

impl Store {
    /// The evaluation of job `job_id`, once its item is done.
    pub async fn get_evaluation(&self, job_id: i64) -> Result<Option<EvaluationRow>, StoreError> {
        let row = sqlx::query(
            "SELECT job_id, sequence, result, series, created_at FROM evaluations \
             WHERE job_id = $1",
        )
        .bind(job_id)
        .fetch_optional(&self.pool)
        .await?;
        let Some(row) = row else { return Ok(None) };
        fn json<T: serde::de::DeserializeOwned>(
            row: &sqlx::any::AnyRow,
            job_id: i64,
            column: &str,
        ) -> Result<T, StoreError> {
            let text: String = row.try_get(column)?;
            serde_json::from_str(&text)
                .map_err(|e| StoreError::Corrupt(format!("evaluation {job_id} {column}: {e}")))
        }
        Ok(Some(EvaluationRow {
            job_id: row.try_get("job_id")?,
            sequence: row.try_get("sequence")?,
            result: json(&row, job_id, "result")?,
            series: json(&row, job_id, "series")?,
            created_at: row.try_get("created_at")?,
        }))
    }

    /// Sets the job's progress line (what its running item is doing).
    pub async fn set_detail(&self, job_id: i64, detail: &str) -> Result<(), StoreError> {
        sqlx::query("UPDATE jobs SET detail = $2, updated_at = $3 WHERE id = $1")
            .bind(job_id)
            .bind(detail)
            .bind(now_ms())
            .execute(&self.pool)
            .await?;
        Ok(())
    }
}
