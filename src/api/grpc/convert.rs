//! Domain values as their typed proto messages and enums (and the few enums clients send back).
//! Every conversion is exhaustive: a new variant fails to compile here until it has a wire form.

use super::pb;
use crate::evaluation::{
    EvaluationJob, EvaluationResult, Improvement, ModelPin, Plot, RunResult, WholeTrajectory,
};
use crate::filter::RunMode;
use crate::geometry::covariance::row_major;
use crate::icp::{IcpConfig, RobustKernel};
use crate::jobs::{JobKind, JobSpec, JobState, LabellingJob};
use crate::labelling::{LabelSpec, Scenario};
use crate::metrics::{KittiErrors, Statistics, WindowEvaluation};
use crate::model::batcher::CounterSnapshot;
use crate::model::onnx::ModelInfo;
use crate::model::repository::VersionState;
use crate::service::ServiceError;
use crate::store::labels::LabelStats;

pub fn job_kind(k: JobKind) -> pb::JobKind {
    match k {
        JobKind::Labelling => pb::JobKind::Labelling,
        JobKind::Evaluation => pb::JobKind::Evaluation,
    }
}

pub fn job_state(s: JobState) -> pb::JobState {
    match s {
        JobState::Queued => pb::JobState::Queued,
        JobState::Running => pb::JobState::Running,
        JobState::Succeeded => pb::JobState::Succeeded,
        JobState::Failed => pb::JobState::Failed,
        JobState::Cancelled => pb::JobState::Cancelled,
    }
}

pub fn scenario(s: Scenario) -> pb::Scenario {
    match s {
        Scenario::Localization => pb::Scenario::Localization,
        Scenario::Slam => pb::Scenario::Slam,
    }
}

/// A client's scenario enum: `None` when unset (the text field or the default then decides).
pub fn scenario_from(value: i32) -> Result<Option<Scenario>, ServiceError> {
    match pb::Scenario::try_from(value) {
        Ok(pb::Scenario::Unspecified) => Ok(None),
        Ok(pb::Scenario::Localization) => Ok(Some(Scenario::Localization)),
        Ok(pb::Scenario::Slam) => Ok(Some(Scenario::Slam)),
        Err(_) => Err(ServiceError::InvalidArgument(format!(
            "unknown scenario enum value {value}"
        ))),
    }
}

pub fn run_mode(m: RunMode) -> pb::RunMode {
    match m {
        RunMode::PerFrame => pb::RunMode::PerFrame,
        RunMode::Fixed => pb::RunMode::Fixed,
    }
}

pub fn run_mode_from(value: i32) -> Result<RunMode, ServiceError> {
    match pb::RunMode::try_from(value) {
        Ok(pb::RunMode::PerFrame) => Ok(RunMode::PerFrame),
        Ok(pb::RunMode::Fixed) => Ok(RunMode::Fixed),
        Ok(pb::RunMode::Unspecified) | Err(_) => Err(ServiceError::InvalidArgument(format!(
            "run mode {value} is not RUN_MODE_PER_FRAME or RUN_MODE_FIXED"
        ))),
    }
}

pub fn plot(p: Plot) -> pb::Plot {
    match p {
        Plot::Trajectory => pb::Plot::Trajectory,
        Plot::Variances => pb::Plot::Variances,
        Plot::VarianceYaw => pb::Plot::VarianceYaw,
        Plot::ApeWindows => pb::Plot::ApeWindows,
        Plot::RpeWindows => pb::Plot::RpeWindows,
    }
}

pub fn version_state(s: VersionState) -> pb::ModelVersionState {
    match s {
        VersionState::Pending => pb::ModelVersionState::Pending,
        VersionState::Serving => pb::ModelVersionState::Serving,
        VersionState::Standby => pb::ModelVersionState::Standby,
        VersionState::Failed => pb::ModelVersionState::Failed,
    }
}

fn kernel(k: &RobustKernel) -> pb::RobustKernel {
    use pb::robust_kernel::Kind;
    let (kind, parameter) = match *k {
        RobustKernel::None => (Kind::None, 0.0),
        RobustKernel::Huber { delta } => (Kind::Huber, delta),
        RobustKernel::Cauchy { c } => (Kind::Cauchy, c),
    };
    pb::RobustKernel {
        kind: kind as i32,
        parameter,
    }
}

fn icp(c: &IcpConfig) -> pb::IcpSettings {
    pb::IcpSettings {
        max_correspondence_distance: c.max_correspondence_distance,
        max_iterations: c.max_iterations as u64,
        translation_tolerance: c.translation_tolerance,
        rotation_tolerance: c.rotation_tolerance,
        kernel: Some(kernel(&c.kernel)),
        min_correspondences: c.min_correspondences as u64,
        degeneracy_ratio: c.degeneracy_ratio,
        skip_nonplanar_targets: c.skip_nonplanar_targets,
    }
}

pub fn label_spec(s: &LabelSpec) -> pb::LabelSpec {
    pb::LabelSpec {
        scenario: scenario(s.scenario) as i32,
        previous_scans: s.previous_scans as u64,
        next_scans: s.next_scans as u64,
        map_voxel: s.map_voxel,
        scan_voxel: s.scan_voxel,
        normal_neighbours: s.normal_neighbours as u64,
        samples: s.samples as u64,
        sigma: s.sigma.to_vec(),
        icp: Some(icp(&s.icp)),
        map_surface_variation: s.map_surface_variation,
        converged_translation: s.converged_translation,
        converged_rotation: s.converged_rotation,
        seed: s.seed,
        start: s.start.as_str().to_string(),
    }
}

fn labelling_job(j: &LabellingJob) -> pb::LabellingJobSpec {
    pb::LabellingJobSpec {
        sequence: j.sequence.clone(),
        sequence_dir: j.sequence_dir.display().to_string(),
        frame_start: j.frame_start as u64,
        frame_end: j.frame_end as u64,
        stride: j.stride as u64,
        skipped: j.skipped.iter().map(|&f| f as u64).collect(),
        label: Some(label_spec(&j.label)),
    }
}

pub fn model_pin(m: &ModelPin) -> pb::ModelPin {
    pb::ModelPin {
        name: m.name.clone(),
        version: m.version,
        sha256: m.sha256.clone(),
        root: m.root.display().to_string(),
    }
}

fn evaluation_job(j: &EvaluationJob) -> pb::EvaluationJobSpec {
    pb::EvaluationJobSpec {
        sequence: j.sequence.clone(),
        sequence_dir: j.sequence_dir.display().to_string(),
        model: Some(model_pin(&j.model)),
        scenario: scenario(j.scenario) as i32,
        window: j.window as u64,
        modes: j.modes.iter().map(|&m| run_mode(m) as i32).collect(),
        map_frames: j.map_frames as u64,
        tune: j.tune,
        measurement: j.measurement.as_str().into(),
        outlier_gate: j.outlier_gate,
        wheel_speed: j.wheel_speed,
    }
}

pub fn resolved(spec: &JobSpec) -> pb::job::Resolved {
    match spec {
        JobSpec::Labelling(j) => pb::job::Resolved::Labelling(labelling_job(j)),
        JobSpec::Evaluation(j) => pb::job::Resolved::Evaluation(evaluation_job(j)),
    }
}

pub fn label_stats(s: &LabelStats) -> pb::LabelStats {
    pb::LabelStats {
        runs: s
            .runs
            .iter()
            .map(|r| pb::RunStats {
                icp_converged: r.icp_converged,
                near_reference: r.near_reference,
                iterations: r.iterations as u64,
                inliers: r.inliers as u64,
                inlier_ratio: r.inlier_ratio,
                rmse: r.rmse,
                error: r.error.clone(),
                inlier: r.inlier,
            })
            .collect(),
        reference: Some(pb::ReferenceStats {
            inliers: s.reference.inliers as u64,
            rmse: s.reference.rmse,
            residual_variance: s.reference.residual_variance,
            condition: s.reference.condition,
            degenerate: s.reference.degenerate,
            constrained_directions: s.reference.constrained_directions.map(|n| n as u64),
            self_condition: s.reference.self_condition,
        }),
        window: Some(pb::MapWindow {
            first: s.window.first as u64,
            last: s.window.last as u64,
            scans: s.window.scans as u64,
            complete: s.window.complete,
        }),
        map_points: s.map_points as u64,
        scan_points: s.scan_points as u64,
        timings: Some(pb::LabelTimings {
            load: s.timings.load,
            map_build: s.timings.map_build,
            normals: s.timings.normals,
            icp: s.timings.icp,
        }),
    }
}

fn statistics(s: &Statistics) -> pb::Statistics {
    pb::Statistics {
        rmse: s.rmse,
        mean: s.mean,
        median: s.median,
        std: s.std,
        min: s.min,
        max: s.max,
        sse: s.sse,
        count: s.count as u64,
    }
}

fn windows(w: &WindowEvaluation) -> pb::WindowEvaluation {
    pb::WindowEvaluation {
        window: w.window as u64,
        windows: w
            .windows
            .iter()
            .map(|m| pb::WindowMetrics {
                start: m.start as u64,
                len: m.len as u64,
                ape_translation: Some(statistics(&m.ape_translation)),
                ape_rotation: Some(statistics(&m.ape_rotation)),
                rpe_translation: Some(statistics(&m.rpe_translation)),
                rpe_rotation: Some(statistics(&m.rpe_rotation)),
            })
            .collect(),
        mean_ape_translation_rmse: w.mean_ape_translation_rmse,
        mean_rpe_translation_rmse: w.mean_rpe_translation_rmse,
        mean_ape_rotation_rmse: w.mean_ape_rotation_rmse,
        mean_rpe_rotation_rmse: w.mean_rpe_rotation_rmse,
    }
}

fn kitti(k: &KittiErrors) -> pb::KittiErrors {
    pb::KittiErrors {
        t_err_percent: k.t_err_percent,
        r_err_deg_per_m: k.r_err_deg_per_m,
        segments: k.segments as u64,
        per_length: k
            .per_length
            .iter()
            .map(|l| pb::KittiLengthErrors {
                length: l.length,
                t_err_percent: l.t_err_percent,
                r_err_deg_per_m: l.r_err_deg_per_m,
                segments: l.segments as u64,
            })
            .collect(),
    }
}

fn whole(w: &WholeTrajectory) -> pb::WholeTrajectory {
    pb::WholeTrajectory {
        ape_translation: Some(statistics(&w.ape_translation)),
        ape_rotation: Some(statistics(&w.ape_rotation)),
        rpe_translation: Some(statistics(&w.rpe_translation)),
        rpe_rotation: Some(statistics(&w.rpe_rotation)),
        kitti: w.kitti.as_ref().map(kitti),
    }
}

fn run_result(r: &RunResult) -> pb::RunResult {
    pb::RunResult {
        name: r.name.clone(),
        windows: Some(windows(&r.windows)),
        whole: Some(whole(&r.whole)),
        mean_nis: r.mean_nis,
        gated_frames: r.gated_frames.map(|n| n as u64),
        outlier_gated_frames: r.outlier_gated_frames.map(|n| n as u64),
        measurement_nees: r.measurement_nees.map(|n| pb::MeasurementNees {
            mean: n.mean,
            frames: n.frames as u64,
            lower: n.lower,
            upper: n.upper,
            above_p999: n.above_p999 as u64,
        }),
    }
}

fn improvement(i: &Improvement) -> pb::Improvement {
    pb::Improvement {
        ape_percent: i.ape_percent,
        rpe_percent: i.rpe_percent,
        windows: i
            .windows
            .iter()
            .map(|w| pb::WindowImprovement {
                start: w.start as u64,
                len: w.len as u64,
                ape_percent: w.ape_percent,
                rpe_percent: w.rpe_percent,
            })
            .collect(),
        windows_better_ape: i.windows_better_ape as u64,
        windows_better_rpe: i.windows_better_rpe as u64,
    }
}

pub fn evaluation_result(r: &EvaluationResult) -> pb::EvaluationResult {
    pb::EvaluationResult {
        sequence: r.sequence.clone(),
        frames: r.frames as u64,
        window: r.window as u64,
        scenario: scenario(r.scenario) as i32,
        model: Some(model_pin(&r.model)),
        odometry_failed_frames: r.odometry_failed_frames as u64,
        fixed_covariance: r.fixed_covariance.iter().flatten().copied().collect(),
        process_noise: Some(pb::ProcessNoiseUsed {
            jerk_psd: r.process_noise.jerk_psd,
            angular_jerk_psd: r.process_noise.angular_jerk_psd,
            tuned: r.process_noise.tuned,
        }),
        runs: r.runs.iter().map(run_result).collect(),
        improvement: r.improvement.as_ref().map(improvement),
        improvement_p_gated: r.improvement_p_gated.as_ref().map(improvement),
        measurement: r.measurement.as_str().into(),
        wheel_speed: r.wheel_speed,
        seconds: Some(pb::StageSeconds {
            odometry: r.seconds.odometry,
            prediction: r.seconds.prediction,
            filter: r.seconds.filter,
            metrics: r.seconds.metrics,
        }),
    }
}

pub fn serving_model(i: &ModelInfo) -> pb::ServingModel {
    pb::ServingModel {
        name: i.name.clone(),
        version: i.version,
        path: i.path.display().to_string(),
        sha256: i.sha256.clone(),
        size_bytes: i.size_bytes,
        preprocess: Some(pb::Preprocessing {
            num_points: i.preprocess.num_points as u64,
            voxel_size: i.preprocess.voxel_size,
            max_range: i.preprocess.max_range,
            sampling: i.preprocess.sampling.as_str().into(),
            seed: i.preprocess.seed,
        }),
        scenario: i.scenario.clone(),
        arch: i.arch.clone(),
        trained_on: i.trained_on.clone(),
        sensor: i.sensor.clone(),
        // Metadata written by another version of the trainer may not parse as this server's
        // LabelSpec; the REST view still carries it as written.
        label_spec: serde_json::from_value::<LabelSpec>(i.label_spec.clone())
            .ok()
            .as_ref()
            .map(label_spec),
        floor: i.floor.0.to_vec(),
        outlier_probability: i.outlier_probability,
        loss: i.loss.clone().unwrap_or_default(),
        calibration_json: i
            .calibration
            .as_ref()
            .map(|c| c.to_string())
            .unwrap_or_default(),
        scan_prior: i.scan_prior.clone().unwrap_or_default(),
    }
}

pub fn counters(c: &CounterSnapshot) -> pb::ModelCounters {
    pb::ModelCounters {
        requests: c.requests,
        batches: c.batches,
        bad_outputs: c.bad_outputs,
        runtime_errors: c.runtime_errors,
        deadline_exceeded: c.deadline_exceeded,
    }
}

/// Row-major 36 values.
pub fn matrix(m: &crate::geometry::Cov6) -> Vec<f64> {
    row_major(m).to_vec()
}
