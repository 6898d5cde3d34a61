//! What an evaluation asks for, resolved at submission and stored as the job's spec, and how it
//! can fail.

use std::collections::HashSet;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::cloud::io::FormatError;
use crate::filter::{FilterError, MeasurementKind, RunMode};
use crate::labelling::Scenario;
use crate::metrics::{self, EvalError};
use crate::model::pinned::PinnedError;
use crate::odometry::OdometryError;

/// A model version pinned when the evaluation was submitted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ModelPin {
    pub name: String,
    pub version: u64,
    pub sha256: String,
    /// The repository root the file is read from.
    #[schema(value_type = String)]
    pub root: PathBuf,
}

/// Largest evaluation window (frames).
pub const MAX_WINDOW: usize = 100_000;

/// Most scans in the odometry's local map any evaluation may ask for (each adds its points to
/// every registration's map: 500 scans of 120k points are ~700 MB); a server's `max_map_frames`
/// (default 100, [`crate::service::limits::Limits`]) is what its clients get.
pub const MAX_MAP_FRAMES: usize = 500;

/// Default window (frames), the paper's 200.
pub const DEFAULT_WINDOW: usize = metrics::DEFAULT_WINDOW;

/// Everything an evaluation needs, resolved at submission (stored as the job's spec).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct EvaluationJob {
    /// The sequence as the client named it.
    pub sequence: String,
    /// The directory it resolved to.
    #[schema(value_type = String)]
    pub sequence_dir: PathBuf,
    pub model: ModelPin,
    /// The model's scenario (`slam` for the odometry regime).
    pub scenario: Scenario,
    /// Frames per evaluation window (≥ 2).
    pub window: usize,
    /// Filter runs to compare; the improvement needs both.
    pub modes: Vec<RunMode>,
    /// Previous scans in the odometry's local map.
    pub map_frames: usize,
    /// Tune the process noise on the fixed baseline (default true).
    #[serde(default = "tune_default")]
    pub tune: bool,
    /// A two-part model's p-gated per-frame row skips frames with p ≥ this, in (0, 1]
    /// (default [`super::run::OUTLIER_GATE`]).
    #[serde(default = "outlier_gate_default")]
    pub outlier_gate: f64,
    /// How every filter row fuses the odometry: as absolute poses (default, the paper's
    /// protocol) or as increments ([`MeasurementKind`]).
    #[serde(default)]
    pub measurement: MeasurementKind,
    /// Every filter row also fuses the sequence's `wheel_speed.txt` (the vehicle's odometer:
    /// [`crate::filter::WheelSpeedNoise`]); default false, the paper's LiDAR-only filter.
    #[serde(default)]
    pub wheel_speed: bool,
}

fn tune_default() -> bool {
    true
}

fn outlier_gate_default() -> f64 {
    super::run::OUTLIER_GATE
}

impl EvaluationJob {
    pub fn validate(&self) -> Result<(), String> {
        if !(2..=MAX_WINDOW).contains(&self.window) {
            return Err(format!(
                "window must be in 2..={MAX_WINDOW} frames, got {}",
                self.window
            ));
        }
        if self.modes.is_empty() {
            return Err("modes must name at least one of per_frame, fixed".into());
        }
        let distinct: HashSet<_> = self.modes.iter().collect();
        if distinct.len() != self.modes.len() {
            return Err("modes must not repeat a mode".into());
        }
        if !(1..=MAX_MAP_FRAMES).contains(&self.map_frames) {
            return Err(format!(
                "map_frames must be in 1..={MAX_MAP_FRAMES}, got {}",
                self.map_frames
            ));
        }
        if !(self.outlier_gate > 0.0 && self.outlier_gate <= 1.0) {
            return Err(format!(
                "outlier_gate must be in (0, 1], got {}",
                self.outlier_gate
            ));
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EvaluationError {
    #[error("invalid evaluation: {0}")]
    Invalid(String),
    #[error(transparent)]
    Format(#[from] FormatError),
    #[error("odometry: {0}")]
    Odometry(#[from] OdometryError),
    #[error("prediction: {0}")]
    Model(#[from] PinnedError),
    #[error("filter: {0}")]
    Filter(#[from] FilterError),
    #[error("metrics: {0}")]
    Metrics(#[from] EvalError),
    #[error("cancelled")]
    Cancelled,
}

impl EvaluationError {
    /// Errors that a retry cannot fix: everything but an unreadable file, cancellation, and this
    /// worker's copy of the pinned model — missing, another sha256 than the pinned one, or no
    /// ONNX Runtime here — which another worker (issue 17) or a later attempt may have right.
    pub fn is_permanent(&self) -> bool {
        !matches!(
            self,
            EvaluationError::Format(_)
                | EvaluationError::Cancelled
                | EvaluationError::Odometry(OdometryError::Format(_))
                | EvaluationError::Model(
                    PinnedError::Runtime(_) | PinnedError::Model(_) | PinnedError::Changed { .. }
                )
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_worker_without_the_pinned_model_file_fails_retryably_naming_it() {
        let e = EvaluationError::Model(PinnedError::Changed {
            name: "slam".into(),
            version: 3,
            pinned: "e3f1308987cc".into(),
            found: "0ac61efe30b5".into(),
        });
        assert!(!e.is_permanent());
        assert!(e.to_string().contains("pinned e3f1308987cc"), "{e}");
        let bad_scan = EvaluationError::Model(PinnedError::Output {
            index: 4,
            message: "NaN".into(),
        });
        assert!(bad_scan.is_permanent());
        assert!(EvaluationError::Invalid("window".into()).is_permanent());
    }
}
