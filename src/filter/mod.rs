//! SE(3) error-state EKF that smooths a trajectory of ICP poses with per-frame (predicted) or
//! fixed measurement covariances (paper §IV-D, DESIGN §4). Pure and synchronous.
//!
//! - [`state`]: nominal state R ∈ SO(3), [p, v, a, ω, ω̇], and the 18-dim error state
//!   (δp, δv, δa world; δθ right/body; δω, δω̇ body).
//! - [`motion`]: constant acceleration / constant angular acceleration, exact F, white-jerk Q.
//! - [`ekf`]: [`Ekf::predict`] / [`Ekf::update`] (body-frame residual, Joseph form), and
//!   [`Ekf::update_increment`] for an odometry's increments (stochastic cloning,
//!   [`MeasurementKind::Increment`]).
//! - [`noise`]: the moving average of the last N covariances rotated into the current frame,
//!   and the fixed baseline [`mean_covariance`].
//! - [`filter`]: checks a whole trajectory and runs it, one [`FilteredPose`] per input.
//!
//! **Wheel speed** (a departure from DESIGN §4, whose filter fuses ICP alone): a measurement
//! may carry the vehicle's odometer speed, fused after its pose or increment as a body-frame
//! velocity [speed, 0, 0] (the non-holonomic constraint: no sideways or vertical motion) with
//! [`FilterConfig::wheel`]'s noise ([`Ekf::update_body_velocity`]). Along a tunnel or a
//! featureless road LiDAR does not see the motion; a vehicle's odometer does. That is the
//! filter a per-frame covariance is for: it says which of the two to trust, frame by frame.
//!
//! Conventions are DESIGN §3: poses `world_from_sensor`, covariances over ξ = [ρ; φ]
//! (translation first) of a right (body-frame) perturbation, in the sensor frame of their pose.
//! The paper maps the covariances to the world frame with the SE(3) adjoint; with the body-frame
//! residual used here that would be wrong (a lever arm of ‖t‖ on every rotation σ), so no
//! world-origin adjoint appears anywhere.
//!
//! Per-frame vs fixed: call [`filter`] twice on the same measurements, once with
//! [`NoiseModel::PerFrame`] and once with [`NoiseModel::fixed_mean`]; each call is O(n) with no
//! per-step allocation (≈ 27 ms per 10 000 poses on one core, `benches/filter.rs`).

pub mod ekf;
pub mod error;
mod mode;
pub mod motion;
pub mod noise;
mod run;
pub mod state;

pub use ekf::{Ekf, InitialUncertainty, Update};
pub use error::FilterError;
pub use mode::{MeasurementKind, RunMode};
pub use motion::ProcessNoise;
pub use noise::{MovingAverage, mean_covariance};
pub use run::filter;
pub use state::NominalState;

use crate::geometry::{Cov6, Se3};

/// χ²₆ quantile at 0.999: a conservative NIS gate (rejects 1 in 1000 consistent frames).
pub const CHI2_6_P999: f64 = 22.457_744_484_825_32;

/// Filter settings. Defaults: [`ProcessNoise::default`], [`InitialUncertainty::default`], the
/// paper's 5-frame average, no gating.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterConfig {
    pub process: ProcessNoise,
    pub initial: InitialUncertainty,
    /// Frames in the measurement-noise moving average (≥ 1; 1 = each frame's own Σ).
    /// Ignored by [`NoiseModel::Fixed`].
    pub average_window: usize,
    /// NIS gate: a frame with rᵀS⁻¹r above this (e.g. [`CHI2_6_P999`]) is predicted only and
    /// flagged `gated`. `None` (default) applies every frame.
    pub gate_chi2: Option<f64>,
    /// Outlier gate (DESIGN §4, p-gating): a frame whose measurement has an
    /// `outlier_probability` ≥ this (in (0, 1]) is predicted only and flagged `gated` and
    /// `outlier_gated`. `None` (default) ignores p.
    pub outlier_gate: Option<f64>,
    /// Whether each pose is fused as an absolute pose (default) or the poses as an odometry,
    /// one increment per frame ([`MeasurementKind`]).
    pub measurement: MeasurementKind,
    /// The noise of [`Measurement::wheel_speed`] (used only by measurements that carry one).
    pub wheel: WheelSpeedNoise,
}

/// σ of a wheel speed fused as the body-frame velocity [speed, 0, 0]. Defaults: 0.1 m/s
/// along x (an odometer's white noise plus a 0.5 % scale error at 15–20 m/s; the simulator's
/// is [`crate::sim::WheelOdometer::default`]), 0.1 m/s sideways and vertically (the slip and
/// pitch of a car on a road; 0 in the simulator).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct WheelSpeedNoise {
    /// σ along the sensor's x axis (m/s).
    pub forward: f64,
    /// σ along its y and z axes (m/s).
    pub lateral: f64,
}

impl Default for WheelSpeedNoise {
    fn default() -> Self {
        Self {
            forward: 0.1,
            lateral: 0.1,
        }
    }
}

impl WheelSpeedNoise {
    /// The 3×3 body-velocity covariance.
    pub fn covariance(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::from_diagonal(&nalgebra::Vector3::new(
            self.forward * self.forward,
            self.lateral * self.lateral,
            self.lateral * self.lateral,
        ))
    }
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            process: ProcessNoise::default(),
            initial: InitialUncertainty::default(),
            average_window: 5,
            gate_chi2: None,
            outlier_gate: None,
            measurement: MeasurementKind::Pose,
            wheel: WheelSpeedNoise::default(),
        }
    }
}

/// One ICP pose to filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Seconds, strictly increasing along the trajectory (any origin).
    pub time: f64,
    /// `world_from_sensor` from ICP.
    pub pose: Se3,
    /// The (predicted) covariance of this ICP pose, sensor frame, translation first. Only
    /// [`NoiseModel::PerFrame`] reads (and checks) it.
    pub covariance: Cov6,
    /// The model's probability that this registration is an outlier (a two-part model), read
    /// by [`FilterConfig::outlier_gate`].
    pub outlier_probability: Option<f64>,
    /// The vehicle's odometer speed at this frame (m/s along the sensor's x axis), fused with
    /// [`FilterConfig::wheel`] when present.
    pub wheel_speed: Option<f64>,
}

impl Measurement {
    /// Zips parallel arrays (as an API request carries them), checking their lengths.
    pub fn zip(
        times: &[f64],
        poses: &[Se3],
        covariances: &[Cov6],
    ) -> Result<Vec<Measurement>, FilterError> {
        if times.len() != poses.len() || times.len() != covariances.len() {
            return Err(FilterError::LengthMismatch {
                times: times.len(),
                poses: poses.len(),
                covariances: covariances.len(),
            });
        }
        Ok(times
            .iter()
            .zip(poses)
            .zip(covariances)
            .map(|((&time, &pose), &covariance)| Measurement {
                time,
                pose,
                covariance,
                outlier_probability: None,
                wheel_speed: None,
            })
            .collect())
    }
}

/// Where the measurement noise comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
#[expect(
    clippy::large_enum_variant,
    reason = "one per filter call, passed by reference; a Box would only complicate matching"
)]
pub enum NoiseModel {
    /// Each frame's covariance, averaged over the last `average_window` frames in the current
    /// sensor frame ([`MovingAverage`]).
    PerFrame,
    /// One constant body-frame covariance for every frame (no averaging).
    Fixed(Cov6),
}

impl NoiseModel {
    /// The baseline of DESIGN §4: `Fixed` with the mean of the measurements' covariances.
    pub fn fixed_mean(measurements: &[Measurement]) -> Self {
        let covariances: Vec<Cov6> = measurements.iter().map(|m| m.covariance).collect();
        Self::Fixed(mean_covariance(&covariances))
    }
}

/// Mean NIS over the frames whose measurement was applied (frame 0 initialises the filter,
/// gated frames were not applied); 0 when there are none. 6 when the noise is consistent.
pub fn mean_nis(poses: &[FilteredPose]) -> f64 {
    let applied: Vec<f64> = poses
        .iter()
        .skip(1)
        .filter(|p| !p.gated)
        .map(|p| p.nis)
        .collect();
    if applied.is_empty() {
        0.0
    } else {
        applied.iter().sum::<f64>() / applied.len() as f64
    }
}

/// The filter's output for one input frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilteredPose {
    pub time: f64,
    /// Posterior `world_from_sensor` (the prediction where `gated`).
    pub pose: Se3,
    /// Covariance of `pose` over ξ = [ρ; φ] in `pose`'s own sensor frame (DESIGN §3).
    pub covariance: Cov6,
    /// rᵀS⁻¹r of this frame's innovation; 0 for the first frame, which initialises the filter.
    pub nis: f64,
    /// The measurement was not applied: the NIS gate or the outlier gate rejected it.
    pub gated: bool,
    /// The outlier gate rejected it (p ≥ `outlier_gate`; its NIS is still reported).
    pub outlier_gated: bool,
    /// R̃: the measurement covariance the filter used for this frame (its sensor frame).
    pub measurement_noise: Cov6,
}
