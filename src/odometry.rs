//! LiDAR odometry: scan-to-local-map point-to-plane ICP, the "pure LiDAR SLAM regime" of the
//! paper (§IV-D) whose poses the EKF filters.
//!
//! Frame k is registered to a map of the previous `map_frames` scans placed with their
//! *estimated* poses (never the reference), expressed in frame k−1's sensor frame so that
//! coordinates stay small far from the world origin. The initial guess is constant velocity:
//! the motion k−2 → k−1, scaled by the ratio of the time steps when the sequence has times
//! (clamped to [0.5, 2]: keyframes chosen by distance, as in riverside02, can sit 20 s apart
//! after a stop without the vehicle moving faster).
//! The defaults are the `slam` scenario's labelling parameters (DESIGN §4: map voxel 1.0 m, scan
//! voxel 0.1 m, normals from 20 neighbours, ICP 2.0 m / 50 iterations / 1e-4 m / 1e-5 rad, no
//! kernel), so the covariances a model learned from `slam` labels describe exactly this ICP.
//!
//! The trajectory starts at the sequence's first reference pose, so the output shares the
//! reference's world frame; every later pose is estimated. A frame whose registration fails
//! keeps the constant-velocity prediction and is reported as failed, so one bad scan does not
//! end the run.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use nalgebra::Point3;
use serde::Serialize;

use crate::cloud::io::FormatError;
use crate::cloud::io::sequence::Sequence;
use crate::cloud::normals::NormalConfig;
use crate::cloud::{PointCloud, voxel::voxel_downsample};
use crate::geometry::{Cov6, Se3};
use crate::icp::{IcpConfig, IcpError, prepare_source, prepare_target, register};
use crate::labelling::{LabelSpec, Scenario};

/// Bounds of the time-step ratio that scales the constant-velocity guess.
const MIN_STEP_RATIO: f64 = 0.5;
const MAX_STEP_RATIO: f64 = 2.0;

/// Parameters of [`run`]. `Default` gives the `slam` labelling values and a 10-scan map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryConfig {
    /// Previous scans in the local map. 10 (the `slam` scenario's x).
    pub map_frames: usize,
    /// Voxel size of the merged map (m). 1.0.
    pub map_voxel: f64,
    /// Voxel size of the registered scan (m). 0.1.
    pub scan_voxel: f64,
    /// Neighbours for the map's normals. 20.
    pub normal_neighbours: usize,
    /// The registration itself (DESIGN §4 labelling defaults).
    pub icp: IcpConfig,
}

impl Default for OdometryConfig {
    fn default() -> Self {
        Self::of_spec(&LabelSpec::new(Scenario::Slam))
    }
}

impl OdometryConfig {
    /// The odometry whose registration problem `spec` describes: its map of `previous_scans`
    /// scans, its voxels, normals and ICP.
    pub fn of_spec(spec: &LabelSpec) -> Self {
        Self {
            map_frames: spec.previous_scans,
            map_voxel: spec.map_voxel,
            scan_voxel: spec.scan_voxel,
            normal_neighbours: spec.normal_neighbours,
            icp: spec.icp,
        }
    }
}

impl OdometryConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.map_frames == 0 {
            return Err("map_frames must be at least 1".into());
        }
        for (name, v) in [
            ("map_voxel", self.map_voxel),
            ("scan_voxel", self.scan_voxel),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be finite and > 0, got {v}"));
            }
        }
        if self.normal_neighbours < 3 {
            return Err("normal_neighbours must be at least 3".into());
        }
        self.icp.validate()
    }
}

/// How frame k's pose came about.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum FrameStatus {
    /// Frame 0: the reference's first pose.
    Start,
    /// Registered to the local map.
    Registered {
        converged: bool,
        iterations: usize,
        inliers: usize,
        rmse: f64,
    },
    /// The registration failed; the pose is the constant-velocity prediction.
    Failed { error: String },
}

/// One frame of the odometry output.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OdometryFrame {
    /// Estimated `world_from_sensor`.
    #[serde(skip)]
    pub pose: Se3,
    #[serde(flatten)]
    pub status: FrameStatus,
    /// The registration's Censi σ̂²H⁻¹ (sensor frame of scan k; [`crate::icp::IcpResult::covariance`]):
    /// the post-ICP baseline an evaluation's scaled-Hessian row fuses. `None` for frame 0 and
    /// failed frames.
    #[serde(skip)]
    pub hessian_covariance: Option<Cov6>,
    /// The constant-velocity `prev_from_k` the registration started from (the identity for
    /// frame 0): what a labelling with `start = odometry` perturbs.
    #[serde(skip)]
    pub guess: Se3,
    /// Wall time of this frame (loading, map building and ICP), s.
    pub seconds: f64,
    /// Where [`OdometryFrame::seconds`] went.
    pub stages: StageSeconds,
}

/// One frame's wall time by stage, s: what `scancov odometry --json` reports per frame so a
/// slow run can be profiled without a profiler. On a pool of two or more threads `target` runs
/// beside `source`, and `window` beside everything from `merge` to `icp`, so the stages can add
/// up to more than the frame's wall time.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageSeconds {
    /// Reading and decoding the scan file.
    pub load: f64,
    /// Placing the previous scans in frame k−1 and merging them.
    pub merge: f64,
    /// The merged map's voxel filter, k-d tree and normals ([`prepare_target`]).
    pub target: f64,
    /// The scan's voxel filter ([`prepare_source`]).
    pub source: f64,
    /// The registration ([`register`]).
    pub icp: f64,
    /// Voxelising scan k for the maps of the frames after it.
    pub window: f64,
}

impl StageSeconds {
    /// Each stage's mean over `frames` (zeros for none).
    pub fn mean<'a>(frames: impl IntoIterator<Item = &'a StageSeconds>) -> Self {
        let mut sum = StageSeconds::default();
        let mut n = 0usize;
        for s in frames {
            sum.load += s.load;
            sum.merge += s.merge;
            sum.target += s.target;
            sum.source += s.source;
            sum.icp += s.icp;
            sum.window += s.window;
            n += 1;
        }
        let n = n.max(1) as f64;
        StageSeconds {
            load: sum.load / n,
            merge: sum.merge / n,
            target: sum.target / n,
            source: sum.source / n,
            icp: sum.icp / n,
            window: sum.window / n,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum OdometryError {
    #[error("invalid odometry configuration: {0}")]
    InvalidConfig(String),
    #[error("the sequence has {0} scans; odometry needs at least 2")]
    TooShort(usize),
    #[error(transparent)]
    Format(#[from] FormatError),
    #[error("cancelled")]
    Cancelled,
}

/// Runs odometry over the whole sequence. `progress(k)` is called after frame k.
pub fn run(
    sequence: &Sequence,
    config: &OdometryConfig,
    cancel: &AtomicBool,
    mut progress: impl FnMut(usize),
) -> Result<Vec<OdometryFrame>, OdometryError> {
    config.validate().map_err(OdometryError::InvalidConfig)?;
    if sequence.len() < 2 {
        return Err(OdometryError::TooShort(sequence.len()));
    }
    // Previous scans, each voxelised once at the map voxel in its own sensor frame.
    let mut window: VecDeque<Vec<Point3<f32>>> = VecDeque::with_capacity(config.map_frames);
    let mut frames: Vec<OdometryFrame> = Vec::with_capacity(sequence.len());
    for k in 0..sequence.len() {
        if cancel.load(Ordering::Relaxed) {
            return Err(OdometryError::Cancelled);
        }
        let started = Instant::now();
        let scan = sequence.load_scan(k)?;
        let mut stages = StageSeconds {
            load: started.elapsed().as_secs_f64(),
            ..StageSeconds::default()
        };
        let guess = constant_velocity(&frames, sequence.times.as_deref(), k);
        // Scan k's own map voxels (for the frames after it) are independent of its
        // registration, and the map's normals of the scan's voxel filter: on a pool of two or
        // more threads each pair runs side by side ([`StageSeconds`] then overlap).
        let ((pose, status, hessian_covariance), (windowed, window_seconds)) = rayon::join(
            || {
                if k == 0 {
                    return (sequence.poses[0], FrameStatus::Start, None);
                }
                let previous = frames[k - 1].pose;
                match register_to_map(&scan, &window, &frames, k, &guess, config, &mut stages) {
                    Ok((prev_from_k, status, covariance)) => {
                        (previous * prev_from_k, status, Some(covariance))
                    }
                    Err(e) => (
                        previous * guess,
                        FrameStatus::Failed {
                            error: e.to_string(),
                        },
                        None,
                    ),
                }
            },
            || timed(|| map_points(&scan, config.map_voxel)),
        );
        stages.window = window_seconds;
        if window.len() == config.map_frames {
            window.pop_front();
        }
        window.push_back(windowed);
        frames.push(OdometryFrame {
            pose,
            status,
            hessian_covariance,
            guess,
            seconds: started.elapsed().as_secs_f64(),
            stages,
        });
        progress(k);
    }
    Ok(frames)
}

/// `prev_from_k` predicted by constant velocity: the last motion, scaled by dt_k / dt_{k−1}.
fn constant_velocity(frames: &[OdometryFrame], times: Option<&[f64]>, k: usize) -> Se3 {
    if k < 2 {
        return Se3::identity();
    }
    let last = frames[k - 2].pose.inverse() * frames[k - 1].pose;
    let ratio = match times {
        Some(t) => {
            let (dt_prev, dt) = (t[k - 1] - t[k - 2], t[k] - t[k - 1]);
            if dt_prev > 0.0 && dt > 0.0 {
                (dt / dt_prev).clamp(MIN_STEP_RATIO, MAX_STEP_RATIO)
            } else {
                1.0
            }
        }
        None => 1.0,
    };
    Se3::exp(&(last.log() * ratio))
}

fn map_points(scan: &PointCloud, voxel: f64) -> Vec<Point3<f32>> {
    match voxel_downsample(&scan.finite_only(), voxel as f32) {
        Ok(cloud) => cloud.points().to_vec(),
        Err(_) => Vec::new(),
    }
}

/// `f`'s result and its wall time, s.
fn timed<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let clock = Instant::now();
    let out = f();
    (out, clock.elapsed().as_secs_f64())
}

/// Registers scan k to the previous scans, placed in frame k−1 with their estimated poses.
fn register_to_map(
    scan: &PointCloud,
    window: &VecDeque<Vec<Point3<f32>>>,
    frames: &[OdometryFrame],
    k: usize,
    guess: &Se3,
    config: &OdometryConfig,
    stages: &mut StageSeconds,
) -> Result<(Se3, FrameStatus, Cov6), IcpError> {
    let (merged, merge_seconds) = timed(|| {
        let prev_from_world = frames[k - 1].pose.inverse();
        let first = k - window.len();
        let mut merged = Vec::with_capacity(window.iter().map(Vec::len).sum());
        for (offset, points) in window.iter().enumerate() {
            let prev_from_j = prev_from_world * frames[first + offset].pose;
            let cloud = PointCloud::new(points.clone()).transformed(&prev_from_j);
            merged.extend_from_slice(cloud.points());
        }
        PointCloud::new(merged)
    });
    stages.merge = merge_seconds;
    let normals = NormalConfig {
        neighbours: config.normal_neighbours,
        ..NormalConfig::default()
    };
    let ((target, target_seconds), (source, source_seconds)) = rayon::join(
        || {
            timed(|| {
                let voxel = Some(config.map_voxel as f32);
                prepare_target(&merged, voxel, &normals, &Point3::origin())
            })
        },
        || timed(|| prepare_source(scan, Some(config.scan_voxel as f32))),
    );
    stages.target = target_seconds;
    stages.source = source_seconds;
    let (target, source) = (target?, source?);
    let (result, icp_seconds) = timed(|| register(&source, &target, guess, &config.icp));
    stages.icp = icp_seconds;
    let result = result?;
    Ok((
        result.target_from_source,
        FrameStatus::Registered {
            converged: result.converged,
            iterations: result.iterations,
            inliers: result.inliers,
            rmse: result.rmse,
        },
        result.covariance,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Tangent;

    fn frame(pose: Se3) -> OdometryFrame {
        OdometryFrame {
            pose,
            status: FrameStatus::Start,
            hessian_covariance: None,
            guess: Se3::identity(),
            seconds: 0.0,
            stages: StageSeconds::default(),
        }
    }

    #[test]
    fn constant_velocity_repeats_the_last_motion_scaled_by_the_time_steps() {
        let step = Se3::exp(&Tangent::new(1.0, 0.2, 0.0, 0.0, 0.0, 0.05));
        let a = Se3::from_translation([100.0, -50.0, 2.0].into());
        let frames = [frame(a), frame(a * step)];
        let same = constant_velocity(&frames, None, 2);
        assert!((same.log() - step.log()).norm() < 1e-12);
        let times = [0.0, 0.1, 0.3];
        let doubled = constant_velocity(&frames, Some(&times), 2);
        assert!((doubled.log() - step.log() * 2.0).norm() < 1e-9);
        let after_a_stop = [0.0, 1.0, 21.0];
        let capped = constant_velocity(&frames, Some(&after_a_stop), 2);
        assert!((capped.log() - step.log() * MAX_STEP_RATIO).norm() < 1e-9);
        assert_eq!(constant_velocity(&frames, None, 1), Se3::identity());
    }

    #[test]
    fn bad_configs_are_refused() {
        let mut c = OdometryConfig::default();
        assert!(c.validate().is_ok());
        c.map_frames = 0;
        assert!(c.validate().unwrap_err().contains("map_frames"));
        let c = OdometryConfig {
            scan_voxel: f64::NAN,
            ..OdometryConfig::default()
        };
        assert!(c.validate().unwrap_err().contains("scan_voxel"));
    }
}
