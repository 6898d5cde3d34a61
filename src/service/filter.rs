//! The filter service: timestamped ICP poses plus per-frame covariances (given, or predicted
//! from a sequence's scans with one pinned model version) → the EKF's filtered poses and
//! covariances, per-frame, fixed, or both. REST and gRPC parse their bodies into a
//! [`FilterInput`] with the helpers here and call [`FilterService::filter`].

use std::path::PathBuf;
use std::sync::Arc;

use nalgebra::{Matrix3, Matrix6, Vector3};
use serde::{Deserialize, Serialize};

use super::covariance::ModelRef;
use super::data_root;
use super::error::ServiceError;
use crate::cloud::io::sequence::Sequence;
use crate::filter::{
    self, FilterConfig, FilteredPose, Measurement, MeasurementKind, NoiseModel, ProcessNoise,
    RunMode, WheelSpeedNoise,
};
use crate::geometry::{Cov6, Se3};
use crate::model::pinned::PinnedModel;
use crate::model::repository::Repository;

/// Poses one request may carry.
pub const MAX_POSES: usize = 100_000;

/// Where the per-frame covariances come from.
#[derive(Debug, Clone, PartialEq)]
pub enum Covariances {
    /// One per pose, sensor frame.
    Given(Vec<Cov6>),
    /// Predicted from the scans of `sequence` (relative to the data root) with `model`'s
    /// serving version, pinned for the whole request.
    Predict { model: String, sequence: String },
    /// None: only valid with mode `fixed` and a fixed covariance.
    Absent,
}

/// Optional overrides of [`FilterConfig::default`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FilterSettings {
    /// White-jerk spectral density (m²/s⁵).
    pub jerk_psd: Option<f64>,
    /// White angular-jerk spectral density (rad²/s⁵).
    pub angular_jerk_psd: Option<f64>,
    /// Frames in the measurement-noise moving average.
    pub average_window: Option<usize>,
    /// NIS gate (χ²₆ value); absent: no gating.
    pub gate_chi2: Option<f64>,
    /// `pose` (default: each pose absolute) or `increment` (the poses are an odometry, each
    /// frame's covariance over its registration's motion).
    pub measurement: Option<MeasurementKind>,
    /// σ of the wheel speeds along the sensor's x axis (m/s); default 0.1.
    pub wheel_speed_sigma: Option<f64>,
    /// σ of the non-holonomic constraint (no sideways or vertical speed, m/s); default 0.1.
    pub wheel_lateral_sigma: Option<f64>,
}

impl FilterSettings {
    pub fn config(&self) -> FilterConfig {
        let d = FilterConfig::default();
        FilterConfig {
            process: ProcessNoise {
                jerk_psd: self.jerk_psd.unwrap_or(d.process.jerk_psd),
                angular_jerk_psd: self.angular_jerk_psd.unwrap_or(d.process.angular_jerk_psd),
            },
            average_window: self.average_window.unwrap_or(d.average_window),
            gate_chi2: self.gate_chi2.or(d.gate_chi2),
            measurement: self.measurement.unwrap_or(d.measurement),
            wheel: WheelSpeedNoise {
                forward: self.wheel_speed_sigma.unwrap_or(d.wheel.forward),
                lateral: self.wheel_lateral_sigma.unwrap_or(d.wheel.lateral),
            },
            ..d
        }
    }
}

/// One request, parsed.
#[derive(Debug, Clone)]
pub struct FilterInput {
    pub times: Vec<f64>,
    pub poses: Vec<Se3>,
    pub covariances: Covariances,
    /// The runs to return, in this order: one or both of per-frame and fixed.
    pub modes: Vec<RunMode>,
    /// The fixed mode's covariance; default: the mean of the per-frame ones.
    pub fixed_covariance: Option<Cov6>,
    /// The vehicle's odometer speed at each pose (m/s along the sensor's x axis), fused in
    /// every run ([`crate::filter::WheelSpeedNoise`]); empty: none.
    pub wheel_speeds: Vec<f64>,
    pub config: FilterConfig,
}

/// One filter run.
#[derive(Debug, Clone, PartialEq)]
pub struct FilterRun {
    pub mode: RunMode,
    pub poses: Vec<FilteredPose>,
    /// Mean NIS over the updated frames (6 when the noise is consistent).
    pub mean_nis: f64,
}

/// One answer.
#[derive(Debug, Clone, PartialEq)]
pub struct FilterOutput {
    /// The model version that predicted the covariances, when the request asked for that.
    pub model: Option<ModelRef>,
    /// The fixed mode's covariance, when it ran.
    pub fixed_covariance: Option<Cov6>,
    pub runs: Vec<FilterRun>,
}

/// A pose from the 12 numbers of a KITTI row: `[R | t]` row-major (world_from_sensor).
pub fn pose_from_row(index: usize, values: &[f64]) -> Result<Se3, ServiceError> {
    let bad = |why: String| ServiceError::InvalidArgument(format!("pose {index}: {why}"));
    if values.len() != 12 {
        return Err(bad(format!(
            "expected 12 numbers (3×4 [R | t], row-major), got {}",
            values.len()
        )));
    }
    let r = Matrix3::from_fn(|i, j| values[4 * i + j]);
    let t = Vector3::new(values[3], values[7], values[11]);
    Se3::from_rotation_translation(&r, &t).map_err(|e| bad(e.to_string()))
}

/// The 12 numbers of [`pose_from_row`].
pub fn pose_row(pose: &Se3) -> [f64; 12] {
    let m = pose.to_matrix();
    std::array::from_fn(|k| m[(k / 4, k % 4)])
}

/// A covariance from 36 row-major numbers; `what` names it in errors ("covariance 3").
pub fn covariance_from_values(what: &str, values: &[f64]) -> Result<Cov6, ServiceError> {
    if values.len() != 36 {
        return Err(ServiceError::InvalidArgument(format!(
            "{what}: expected 36 numbers (6×6 row-major), got {}",
            values.len()
        )));
    }
    Ok(Matrix6::from_fn(|i, j| values[6 * i + j]))
}

/// Shared by every connection.
#[derive(Clone)]
pub struct FilterService {
    pub repository: Arc<Repository>,
    pub data_root: PathBuf,
    pub model_root: PathBuf,
}

impl FilterService {
    /// Validates, predicts the covariances if asked (on a blocking thread), filters.
    pub async fn filter(&self, input: FilterInput) -> Result<FilterOutput, ServiceError> {
        let given = match &input.covariances {
            Covariances::Given(c) => Some(c.len()),
            // Checked against the scans once predicted.
            Covariances::Predict { .. } => Some(input.poses.len()),
            Covariances::Absent => None,
        };
        check(&input, given)?;
        let n = input.poses.len();
        let mut model = None;
        let covariances = match &input.covariances {
            Covariances::Given(c) => Some(c.clone()),
            Covariances::Absent => None,
            Covariances::Predict {
                model: name,
                sequence,
            } => {
                let dir = data_root::resolve(&self.data_root, sequence)?;
                let served = self.repository.serving(name)?;
                let pin = ModelRef {
                    name: served.info.name.clone(),
                    version: served.info.version,
                    sha256: served.info.sha256.clone(),
                };
                drop(served);
                let root = self.model_root.clone();
                let p = pin.clone();
                let predicted = tokio::task::spawn_blocking(move || predict(&root, &p, &dir, n))
                    .await
                    .map_err(|e| ServiceError::Internal(format!("prediction task: {e}")))??;
                model = Some(pin);
                Some(predicted)
            }
        };
        let output = tokio::task::spawn_blocking(move || filter_blocking(input, covariances))
            .await
            .map_err(|e| ServiceError::Internal(format!("filter task: {e}")))??;
        Ok(FilterOutput { model, ..output })
    }
}

fn predict(
    root: &std::path::Path,
    pin: &ModelRef,
    dir: &std::path::Path,
    poses: usize,
) -> Result<Vec<Cov6>, ServiceError> {
    let sequence = Sequence::open(dir).map_err(|e| ServiceError::InvalidArgument(e.to_string()))?;
    if sequence.len() != poses {
        return Err(ServiceError::InvalidArgument(format!(
            "the sequence has {} scans but the request has {poses} poses: give one pose per scan",
            sequence.len()
        )));
    }
    let mut model = PinnedModel::open(root, &pin.name, pin.version, &pin.sha256)?;
    let answers = model.predict(
        sequence.len(),
        |i| -> Result<_, ServiceError> {
            sequence
                .load_scan(i)
                .map_err(|e| ServiceError::InvalidArgument(e.to_string()))
        },
        |_| {},
    )?;
    Ok(answers.iter().map(|a| a.covariance).collect())
}

/// The request's counts: at most [`MAX_POSES`], at least 2, one timestamp and one covariance
/// (`covariances`: how many there are) per pose — or none, in fixed mode with a fixed covariance.
fn check(input: &FilterInput, covariances: Option<usize>) -> Result<(), ServiceError> {
    let n = input.poses.len();
    if n > MAX_POSES {
        return Err(ServiceError::TooLarge(format!(
            "{n} poses: at most {MAX_POSES} per request"
        )));
    }
    if n < 2 {
        return Err(filter::FilterError::TooFewMeasurements { count: n }.into());
    }
    let distinct = input.modes.first() != input.modes.get(1);
    if input.modes.is_empty() || input.modes.len() > 2 || !distinct {
        return Err(ServiceError::InvalidArgument(format!(
            "modes {:?}: ask for per_frame, fixed or both, each once",
            input.modes.iter().map(|m| m.as_str()).collect::<Vec<_>>()
        )));
    }
    if input.times.len() != n {
        return Err(ServiceError::InvalidArgument(format!(
            "{} timestamps for {n} poses: give one timestamp per pose",
            input.times.len()
        )));
    }
    let speeds = input.wheel_speeds.len();
    if speeds != 0 && speeds != n {
        return Err(ServiceError::InvalidArgument(format!(
            "{speeds} wheel speeds for {n} poses: give one per pose, or none"
        )));
    }
    match covariances {
        Some(c) if c != n => Err(ServiceError::InvalidArgument(format!(
            "{c} covariances for {n} poses: give one covariance per pose"
        ))),
        None if !(input.modes == [RunMode::Fixed] && input.fixed_covariance.is_some()) => {
            Err(ServiceError::InvalidArgument(
                "no covariances: give one per pose, ask for a prediction (model and sequence), \
                 or use mode fixed with a fixed_covariance"
                    .into(),
            ))
        }
        _ => Ok(()),
    }
}

/// The synchronous part (also `scancov filter`'s): measurements, the fixed covariance, one or
/// two filter runs. `covariances` are the per-frame ones, when there are any.
pub fn filter_blocking(
    input: FilterInput,
    covariances: Option<Vec<Cov6>>,
) -> Result<FilterOutput, ServiceError> {
    check(&input, covariances.as_ref().map(Vec::len))?;
    let n = input.poses.len();
    let fixed = match (input.fixed_covariance, &covariances) {
        (Some(c), _) => c,
        (None, Some(c)) => filter::mean_covariance(c),
        (None, None) => unreachable!("check: no covariances only with a fixed covariance"),
    };
    // Fixed mode never reads the per-frame covariances; identity fills their place.
    let covariances = covariances.unwrap_or_else(|| vec![Cov6::identity(); n]);
    let mut measurements = Measurement::zip(&input.times, &input.poses, &covariances)?;
    for (m, &v) in measurements.iter_mut().zip(&input.wheel_speeds) {
        m.wheel_speed = Some(v);
    }
    let mut runs = Vec::new();
    for &mode in &input.modes {
        let noise = match mode {
            RunMode::PerFrame => NoiseModel::PerFrame,
            RunMode::Fixed => NoiseModel::Fixed(fixed),
        };
        let poses = filter::filter(&measurements, &noise, &input.config)?;
        let mean_nis = filter::mean_nis(&poses);
        runs.push(FilterRun {
            mode,
            poses,
            mean_nis,
        });
    }
    Ok(FilterOutput {
        model: None,
        fixed_covariance: input.modes.contains(&RunMode::Fixed).then_some(fixed),
        runs,
    })
}
