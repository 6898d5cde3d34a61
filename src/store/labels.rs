//! The `labels` table: one Monte Carlo label per (job, sequence, frame).

use nalgebra::{Matrix6, Vector6};
use serde::{Deserialize, Serialize};
use sqlx::any::AnyRow;
use sqlx::{AnyConnection, Row};

use super::{Store, StoreError, decode_f64s, encode_f64s};
use crate::geometry::Cov6;
use crate::geometry::se3::Tangent;
use crate::labelling::{Label, MapWindow, ReferenceStats, RunStats, Timings};

/// The per-label diagnostics kept as JSON in `labels.stats`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelStats {
    pub runs: Vec<RunStats>,
    pub reference: ReferenceStats,
    pub window: MapWindow,
    pub map_points: usize,
    pub scan_points: usize,
    pub timings: Timings,
}

/// One stored label.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelRow {
    /// Row id (0 before insertion); the page token of [`Store::list_labels`].
    pub id: i64,
    pub job_id: i64,
    pub sequence: String,
    pub frame: i64,
    pub scenario: String,
    pub covariance: Cov6,
    pub hessian_covariance: Cov6,
    pub samples: Vec<Tangent>,
    pub mean: Tangent,
    pub converged_fraction: f64,
    /// 1 − the inlier fraction (`None` for labels made before the inlier rule).
    pub outlier_fraction: Option<f64>,
    /// The scan-only H_self⁻¹ (`None` for labels made before it was stored).
    pub self_hessian_covariance: Option<Cov6>,
    pub stats: LabelStats,
    /// JSON of the [`crate::labelling::LabelSpec`].
    pub label_spec: String,
    pub created_at: i64,
}

impl LabelRow {
    pub fn from_label(
        job_id: i64,
        sequence: &str,
        scenario: &str,
        label_spec: &str,
        label: &Label,
    ) -> LabelRow {
        LabelRow {
            id: 0,
            job_id,
            sequence: sequence.to_string(),
            frame: label.frame as i64,
            scenario: scenario.to_string(),
            covariance: label.covariance,
            hessian_covariance: label.hessian_covariance,
            samples: label.samples.clone(),
            mean: label.mean,
            converged_fraction: label.converged_fraction,
            outlier_fraction: Some(label.outlier_fraction),
            self_hessian_covariance: Some(label.self_hessian_covariance),
            stats: LabelStats {
                runs: label.runs.clone(),
                reference: label.reference,
                window: label.window,
                map_points: label.map_points,
                scan_points: label.scan_points,
                timings: label.timings,
            },
            label_spec: label_spec.to_string(),
            created_at: 0,
        }
    }
}

const COLUMNS: &str = "id, job_id, sequence, frame, scenario, covariance, hessian_covariance, \
                       sample_count, samples, mean, converged_fraction, stats, label_spec, created_at, \
                       outlier_fraction, self_hessian_covariance";

fn matrix(bytes: &[u8], what: &str) -> Result<Cov6, StoreError> {
    let v = decode_f64s(bytes, what)?;
    if v.len() != 36 {
        return Err(StoreError::Corrupt(format!(
            "{what}: {} values, not 36",
            v.len()
        )));
    }
    Ok(Matrix6::from_row_slice(&v))
}

fn from_row(row: &AnyRow) -> Result<LabelRow, StoreError> {
    let id: i64 = row.try_get("id")?;
    let what = |c: &str| format!("label {id} {c}");
    let samples = decode_f64s(row.try_get("samples")?, &what("samples"))?;
    let count: i64 = row.try_get("sample_count")?;
    if samples.len() != 6 * count as usize {
        return Err(StoreError::Corrupt(format!(
            "{}: {} values for {count} samples",
            what("samples"),
            samples.len()
        )));
    }
    let mean = decode_f64s(row.try_get("mean")?, &what("mean"))?;
    if mean.len() != 6 {
        return Err(StoreError::Corrupt(format!(
            "{}: not 6 values",
            what("mean")
        )));
    }
    let stats: String = row.try_get("stats")?;
    Ok(LabelRow {
        id,
        job_id: row.try_get("job_id")?,
        sequence: row.try_get("sequence")?,
        frame: row.try_get("frame")?,
        scenario: row.try_get("scenario")?,
        covariance: matrix(row.try_get("covariance")?, &what("covariance"))?,
        hessian_covariance: matrix(
            row.try_get("hessian_covariance")?,
            &what("hessian_covariance"),
        )?,
        samples: samples
            .chunks_exact(6)
            .map(Vector6::from_column_slice)
            .collect(),
        mean: Vector6::from_column_slice(&mean),
        converged_fraction: row.try_get("converged_fraction")?,
        outlier_fraction: row.try_get("outlier_fraction")?,
        self_hessian_covariance: row
            .try_get::<Option<&[u8]>, _>("self_hessian_covariance")?
            .map(|b| matrix(b, &what("self_hessian_covariance")))
            .transpose()?,
        stats: serde_json::from_str(&stats)
            .map_err(|e| StoreError::Corrupt(format!("{}: {e}", what("stats"))))?,
        label_spec: row.try_get("label_spec")?,
        created_at: row.try_get("created_at")?,
    })
}

fn row_major(m: &Cov6) -> Vec<u8> {
    encode_f64s(crate::geometry::covariance::row_major(m))
}

/// Inserts a label unless the job already has one for that frame (then nothing changes).
pub(crate) async fn insert_label(
    tx: &mut AnyConnection,
    label: &LabelRow,
    now: i64,
) -> Result<(), StoreError> {
    let stats = serde_json::to_string(&label.stats)
        .map_err(|e| StoreError::Corrupt(format!("label stats: {e}")))?;
    sqlx::query(
        "INSERT INTO labels (job_id, sequence, frame, scenario, covariance, hessian_covariance, \
         sample_count, samples, mean, converged_fraction, stats, label_spec, created_at, \
         outlier_fraction, self_hessian_covariance) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15) \
         ON CONFLICT (job_id, sequence, frame) DO NOTHING",
    )
    .bind(label.job_id)
    .bind(&label.sequence)
    .bind(label.frame)
    .bind(&label.scenario)
    .bind(row_major(&label.covariance))
    .bind(row_major(&label.hessian_covariance))
    .bind(label.samples.len() as i64)
    .bind(encode_f64s(
        label.samples.iter().flat_map(|s| s.iter().copied()),
    ))
    .bind(encode_f64s(label.mean.iter().copied()))
    .bind(label.converged_fraction)
    .bind(stats)
    .bind(&label.label_spec)
    .bind(now)
    .bind(label.outlier_fraction)
    .bind(label.self_hessian_covariance.as_ref().map(row_major))
    .execute(&mut *tx)
    .await?;
    Ok(())
}

impl Store {
    /// A job's labels in frame order after row `after` (a page token), at most `limit`.
    pub async fn list_labels(
        &self,
        job_id: i64,
        after: Option<i64>,
        limit: u32,
    ) -> Result<Vec<LabelRow>, StoreError> {
        let sql = format!(
            "SELECT {COLUMNS} FROM labels WHERE job_id = $1 AND id > $2 ORDER BY id LIMIT $3"
        );
        let rows = sqlx::query(&sql)
            .bind(job_id)
            .bind(after.unwrap_or(0))
            .bind(limit as i64)
            .fetch_all(&self.pool)
            .await?;
        rows.iter().map(from_row).collect()
    }

    /// Every label of a job, by frame.
    pub async fn job_labels(&self, job_id: i64) -> Result<Vec<LabelRow>, StoreError> {
        let sql =
            format!("SELECT {COLUMNS} FROM labels WHERE job_id = $1 ORDER BY sequence, frame");
        let rows = sqlx::query(&sql).bind(job_id).fetch_all(&self.pool).await?;
        rows.iter().map(from_row).collect()
    }
}
