//! What an evaluation produces: the stored summary (per-run window and whole-trajectory
//! metrics, the improvement of per-frame over fixed) and the per-frame series the plots use.

use serde::{Deserialize, Serialize};

use crate::filter::MeasurementKind;
use crate::labelling::Scenario;
use crate::metrics::{KittiErrors, MeasurementNees, Statistics, WindowEvaluation};

use super::job::ModelPin;

/// APE and RPE (translation and rotation) over a whole trajectory, aligned at its origin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WholeTrajectory {
    pub ape_translation: Statistics,
    pub ape_rotation: Statistics,
    pub rpe_translation: Statistics,
    pub rpe_rotation: Statistics,
    /// The KITTI devkit metric; absent when the path is shorter than 100 m.
    pub kitti: Option<KittiErrors>,
}

/// One filter run (or the raw odometry) and its metrics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// `odometry`, `fixed`, `per_frame` or (a two-part model) `per_frame_p_gated`.
    pub name: String,
    pub windows: WindowEvaluation,
    pub whole: WholeTrajectory,
    /// Mean normalised innovation squared (χ²₆: 6 when the noise is consistent); filter runs.
    pub mean_nis: Option<f64>,
    /// Frames the NIS gate skipped; filter runs (absent in results stored before it was kept).
    #[serde(default)]
    pub gated_frames: Option<usize>,
    /// Whether the fused covariances describe the registrations' errors; filter runs (absent in
    /// older results).
    #[serde(default)]
    pub measurement_nees: Option<MeasurementNees>,
    /// Of `gated_frames`, those the outlier gate (p ≥ 0.5) skipped; the p-gated run only.
    #[serde(default)]
    pub outlier_gated_frames: Option<usize>,
}

/// Per-frame over fixed, in % (positive: per-frame is better).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Improvement {
    pub ape_percent: f64,
    pub rpe_percent: f64,
    /// Per window, in window order.
    pub windows: Vec<WindowImprovement>,
    /// Windows where per-frame has the lower APE / RPE RMSE.
    pub windows_better_ape: usize,
    pub windows_better_rpe: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WindowImprovement {
    pub start: usize,
    pub len: usize,
    pub ape_percent: f64,
    pub rpe_percent: f64,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StageSeconds {
    pub odometry: f64,
    pub prediction: f64,
    pub filter: f64,
    pub metrics: f64,
}

/// The stored summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvaluationResult {
    pub sequence: String,
    pub frames: usize,
    pub window: usize,
    pub scenario: Scenario,
    pub model: ModelPin,
    /// Frames whose odometry registration failed (they keep the constant-velocity guess).
    pub odometry_failed_frames: usize,
    /// The fixed baseline's covariance (mean of the predictions), sensor frame, SI, row-major.
    pub fixed_covariance: [[f64; 6]; 6],
    pub process_noise: ProcessNoiseUsed,
    /// How the filter rows fused the odometry (results stored before this field: `pose`).
    #[serde(default)]
    pub measurement: MeasurementKind,
    /// Every filter row also fused the sequence's wheel speeds (results stored before this
    /// field: false).
    #[serde(default)]
    pub wheel_speed: bool,
    pub runs: Vec<RunResult>,
    /// Present when both modes ran.
    pub improvement: Option<Improvement>,
    /// `per_frame_p_gated` over fixed: present for a two-part model when both modes ran.
    #[serde(default)]
    pub improvement_p_gated: Option<Improvement>,
    pub seconds: StageSeconds,
}

/// Per-frame data for the plots.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvaluationSeries {
    /// Reference x, y (m, world frame).
    pub reference_xy: Vec<[f64; 2]>,
    /// Each run's x, y, by run name.
    pub runs_xy: Vec<(String, Vec<[f64; 2]>)>,
    /// Predicted σ²x, σ²y (m²), σ²yaw (rad²) per frame, sensor frame.
    pub variance_x: Vec<f64>,
    pub variance_y: Vec<f64>,
    pub variance_yaw: Vec<f64>,
    /// Map points (x, y), one per occupied cell.
    pub outline_xy: Vec<[f64; 2]>,
    /// First frame and length of each window.
    pub windows: Vec<(usize, usize)>,
    /// Each run's APE and RPE translation RMSE per window (m), by run name.
    pub window_ape: Vec<(String, Vec<f64>)>,
    pub window_rpe: Vec<(String, Vec<f64>)>,
}

/// The process noise both filter runs used.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProcessNoiseUsed {
    pub jerk_psd: f64,
    pub angular_jerk_psd: f64,
    /// Chosen by the grid search on the fixed baseline.
    pub tuned: bool,
}

/// A finished evaluation.
pub struct EvaluationOutput {
    pub result: EvaluationResult,
    pub series: EvaluationSeries,
}
