//! The `evaluations` table: the stored result of each `evaluation` job, and the `jobs.detail`
//! line that says what a long-running item is doing.

use sqlx::{Row, SqliteConnection};

use super::{Store, StoreError, now_ms};

/// One stored evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct EvaluationRow {
    pub job_id: i64,
    pub sequence: String,
    /// The summary clients fetch (JSON object).
    pub result: serde_json::Value,
    /// Per-frame data for the plots (JSON object).
    pub series: serde_json::Value,
    pub created_at: i64,
}

pub(super) async fn insert_evaluation(
    tx: &mut SqliteConnection,
    row: &EvaluationRow,
    now: i64,
) -> Result<(), StoreError> {
    sqlx::query(
        "INSERT INTO evaluations (job_id, sequence, result, series, created_at) \
         VALUES (?1, ?2, ?3, ?4, ?5) ON CONFLICT (job_id) DO NOTHING",
    )
    .bind(row.job_id)
    .bind(&row.sequence)
    .bind(row.result.to_string())
    .bind(row.series.to_string())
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
             WHERE job_id = ?1",
        )
        .bind(job_id)
        .fetch_optional(&self.pool)
        .await?;
        let Some(row) = row else { return Ok(None) };
        let json = |column: &str| -> Result<serde_json::Value, StoreError> {
            let text: String = row.try_get(column)?;
            serde_json::from_str(&text)
                .map_err(|e| StoreError::Corrupt(format!("evaluation {job_id} {column}: {e}")))
        };
        Ok(Some(EvaluationRow {
            job_id: row.try_get("job_id")?,
            sequence: row.try_get("sequence")?,
            result: json("result")?,
            series: json("series")?,
            created_at: row.try_get("created_at")?,
        }))
    }

    /// Sets the job's progress line (what its running item is doing).
    pub async fn set_detail(&self, job_id: i64, detail: &str) -> Result<(), StoreError> {
        sqlx::query("UPDATE jobs SET detail = ?2, updated_at = ?3 WHERE id = ?1")
            .bind(job_id)
            .bind(detail)
            .bind(now_ms())
            .execute(&self.pool)
            .await?;
        Ok(())
    }
}
