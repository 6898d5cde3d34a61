//! Running one evaluation: odometry → pinned-model covariances → the EKF per-frame and fixed
//! → metrics per window, the map outline for the plots.

use std::collections::HashSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use crate::cloud::io::sequence::Sequence;
use crate::filter::{self, FilterConfig, FilteredPose, Measurement, NoiseModel, RunMode};
use crate::geometry::Se3;
use crate::geometry::covariance::rows;
use crate::metrics::{self, Delta, EvalError, PairsFrom, improvement_percent};
use crate::model::pinned::PinnedModel;
use crate::odometry::{self, FrameStatus, OdometryConfig};

use super::job::{EvaluationError, EvaluationJob};
use super::result::{
    EvaluationOutput, EvaluationResult, EvaluationSeries, Improvement, ProcessNoiseUsed, RunResult,
    StageSeconds, WholeTrajectory, WindowImprovement,
};
use super::tune;

/// The row of a two-part model's per-frame run with p-gating.
pub const P_GATED: &str = "per_frame_p_gated";
/// Its default outlier gate: a frame with p ≥ 0.5 (more likely a wrong minimum than not) is
/// predicted only.
pub const OUTLIER_GATE: f64 = 0.5;

/// The row of the per-frame scaled-Hessian baseline.
pub const PER_FRAME_HESSIAN: &str = "per_frame_hessian";

/// `scancov.calibration`'s `baseline_scales.hessian`: s_H fitted on the model's train split.
fn hessian_scale(calibration: Option<&serde_json::Value>) -> Option<f64> {
    calibration?["baseline_scales"]["hessian"]
        .as_f64()
        .filter(|s| s.is_finite() && *s > 0.0)
}

/// The measurements with Σ_k = s·σ̂²H⁻¹ of registration k; a frame without one (frame 0, a failed
/// registration) gets the mean of the others (the fixed baseline of this row).
fn scaled_hessian_measurements(
    measurements: &[Measurement],
    frames: &[odometry::OdometryFrame],
    s: f64,
) -> Vec<Measurement> {
    let known: Vec<_> = frames
        .iter()
        .filter_map(|f| f.hessian_covariance.map(|c| c * s))
        .collect();
    let fallback = if known.is_empty() {
        measurements[0].covariance
    } else {
        filter::mean_covariance(&known)
    };
    measurements
        .iter()
        .zip(frames)
        .map(|(m, f)| Measurement {
            covariance: f.hessian_covariance.map_or(fallback, |c| c * s),
            outlier_probability: None,
            ..*m
        })
        .collect()
}

/// Cells of the map outline drawn under the trajectory plot, at most.
const OUTLINE_CELLS: usize = 20_000;

/// Runs `job`. `progress` receives a short line at each stage and every few frames.
pub fn run(
    job: &EvaluationJob,
    cancel: &AtomicBool,
    progress: &(dyn Fn(String) + Sync),
) -> Result<EvaluationOutput, EvaluationError> {
    job.validate().map_err(EvaluationError::Invalid)?;
    let sequence = Sequence::open(&job.sequence_dir)?;
    let n = sequence.len();
    if n < 2 {
        return Err(EvaluationError::Invalid(format!(
            "the sequence has {n} scans; an evaluation needs at least 2"
        )));
    }
    let mut seconds = StageSeconds::default();

    let started = Instant::now();
    let config = OdometryConfig {
        map_frames: job.map_frames,
        ..OdometryConfig::default()
    };
    let frames = odometry::run(&sequence, &config, cancel, |k| {
        if k % 10 == 0 || k + 1 == n {
            progress(format!("odometry {}/{n}", k + 1));
        }
    })?;
    let odometry_failed_frames = frames
        .iter()
        .filter(|f| matches!(f.status, FrameStatus::Failed { .. }))
        .count();
    seconds.odometry = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let pin = &job.model;
    let mut model = PinnedModel::open(&pin.root, &pin.name, pin.version, &pin.sha256)?;
    let hessian_scale = hessian_scale(model.info().calibration.as_ref());
    progress(format!("prediction 0/{n}"));
    let answers = model.predict(
        n,
        |i| -> Result<_, EvaluationError> {
            if cancel.load(Ordering::Relaxed) {
                return Err(EvaluationError::Cancelled);
            }
            Ok(sequence.load_scan(i)?)
        },
        |done| progress(format!("prediction {done}/{n}")),
    )?;
    seconds.prediction = started.elapsed().as_secs_f64();

    let started = Instant::now();
    progress("filter".into());
    let times = sequence.frame_times();
    let poses: Vec<Se3> = frames.iter().map(|f| f.pose).collect();
    let covariances: Vec<_> = answers.iter().map(|a| a.covariance).collect();
    let mut measurements = Measurement::zip(&times, &poses, &covariances)?;
    for (m, a) in measurements.iter_mut().zip(&answers) {
        m.outlier_probability = a.outlier_probability;
    }
    if job.wheel_speed {
        let speeds = sequence.wheel_speeds.as_ref().ok_or_else(|| {
            EvaluationError::Invalid(format!(
                "wheel_speed was asked for but {} has no wheel_speed.txt (one odometer speed in \
                 m/s per scan)",
                job.sequence_dir.display()
            ))
        })?;
        for (m, &v) in measurements.iter_mut().zip(speeds) {
            m.wheel_speed = Some(v);
        }
    }
    let two_part = answers.iter().any(|a| a.outlier_probability.is_some());
    let fixed = NoiseModel::fixed_mean(&measurements);
    let NoiseModel::Fixed(fixed_covariance) = fixed else {
        unreachable!("fixed_mean is Fixed")
    };
    let reference = &sequence.poses;
    let (settings, process_noise) = if job.tune {
        progress("tuning the process noise on the fixed baseline".into());
        tune::tune(
            reference,
            &measurements,
            &fixed,
            job.window,
            job.measurement,
        )?
    } else {
        let d = tune::evaluation_config(job.measurement);
        let used = ProcessNoiseUsed {
            jerk_psd: d.process.jerk_psd,
            angular_jerk_psd: d.process.angular_jerk_psd,
            tuned: false,
        };
        (d, used)
    };
    let mut filtered: Vec<(&str, Vec<FilteredPose>)> = Vec::new();
    for &mode in &job.modes {
        let noise = match mode {
            RunMode::PerFrame => NoiseModel::PerFrame,
            RunMode::Fixed => fixed,
        };
        filtered.push((
            mode.as_str(),
            filter::filter(&measurements, &noise, &settings)?,
        ));
        // A two-part model's per-frame row also runs p-gated (DESIGN §4), same settings.
        if mode == RunMode::PerFrame && two_part {
            let gated = FilterConfig {
                outlier_gate: Some(job.outlier_gate),
                ..settings
            };
            filtered.push((
                P_GATED,
                filter::filter(&measurements, &NoiseModel::PerFrame, &gated)?,
            ));
        }
        // The post-ICP baseline per frame (DESIGN §4): s_H·σ̂²H⁻¹ of the odometry's own
        // registrations, s_H fitted on the model's train split (a v2 model carries it).
        if mode == RunMode::PerFrame
            && let Some(s) = hessian_scale
        {
            let scaled = scaled_hessian_measurements(&measurements, &frames, s);
            filtered.push((
                PER_FRAME_HESSIAN,
                filter::filter(&scaled, &NoiseModel::PerFrame, &settings)?,
            ));
        }
    }
    seconds.filter = started.elapsed().as_secs_f64();

    let started = Instant::now();
    progress("metrics".into());
    let mut runs = vec![evaluate_run(
        "odometry", reference, &poses, job.window, None,
    )?];
    let mut runs_xy = vec![("odometry".to_string(), xy(&poses))];
    for (name, out) in &filtered {
        let estimate: Vec<Se3> = out.iter().map(|f| f.pose).collect();
        let mut run = evaluate_run(
            name,
            reference,
            &estimate,
            job.window,
            Some(filter::mean_nis(out)),
        )?;
        run.gated_frames = Some(out.iter().filter(|f| f.gated).count());
        if *name == P_GATED {
            run.outlier_gated_frames = Some(out.iter().filter(|f| f.outlier_gated).count());
        }
        let noise: Vec<_> = out.iter().map(|f| f.measurement_noise).collect();
        run.measurement_nees = Some(metrics::measurement_nees(reference, &poses, &noise)?);
        runs.push(run);
        runs_xy.push((name.to_string(), xy(&estimate)));
    }
    let find = |name: &str| runs.iter().find(|r| r.name == name);
    let over_fixed = |name: &str| match (find("fixed"), find(name)) {
        (Some(fixed), Some(ours)) => Some(improvement(fixed, ours)),
        _ => None,
    };
    let (improvement, improvement_p_gated) = (over_fixed("per_frame"), over_fixed(P_GATED));
    let series = EvaluationSeries {
        reference_xy: xy(reference),
        runs_xy,
        variance_x: covariances.iter().map(|c| c[(0, 0)]).collect(),
        variance_y: covariances.iter().map(|c| c[(1, 1)]).collect(),
        variance_yaw: covariances.iter().map(|c| c[(5, 5)]).collect(),
        outline_xy: outline(&sequence, cancel)?,
        windows: runs[0]
            .windows
            .windows
            .iter()
            .map(|w| (w.start, w.len))
            .collect(),
        window_ape: per_window(&runs, |w| w.ape_translation.rmse),
        window_rpe: per_window(&runs, |w| w.rpe_translation.rmse),
    };
    seconds.metrics = started.elapsed().as_secs_f64();

    Ok(EvaluationOutput {
        result: EvaluationResult {
            sequence: job.sequence.clone(),
            frames: n,
            window: job.window,
            scenario: job.scenario,
            model: job.model.clone(),
            odometry_failed_frames,
            fixed_covariance: rows(&fixed_covariance),
            process_noise,
            measurement: job.measurement,
            wheel_speed: job.wheel_speed,
            runs,
            improvement,
            improvement_p_gated,
            seconds,
        },
        series,
    })
}

fn xy(poses: &[Se3]) -> Vec<[f64; 2]> {
    poses
        .iter()
        .map(|p| [p.translation.x, p.translation.y])
        .collect()
}

fn evaluate_run(
    name: &str,
    reference: &[Se3],
    estimate: &[Se3],
    window: usize,
    mean_nis: Option<f64>,
) -> Result<RunResult, EvalError> {
    let windows = metrics::evaluate_windows(reference, estimate, window)?;
    let aligned = metrics::align(reference, estimate, metrics::Alignment::Origin, None)?.estimate;
    let ape = metrics::ape(reference, &aligned)?;
    let rpe = metrics::rpe(reference, &aligned, Delta::Frames(1), PairsFrom::Estimate)?;
    Ok(RunResult {
        name: name.to_string(),
        windows,
        whole: WholeTrajectory {
            ape_translation: ape.translation.stats,
            ape_rotation: ape.rotation.stats,
            rpe_translation: rpe.translation.stats,
            rpe_rotation: rpe.rotation.stats,
            kitti: metrics::kitti_odometry(reference, estimate)
                .ok()
                .filter(|k| k.segments > 0),
        },
        mean_nis,
        gated_frames: None,
        measurement_nees: None,
        outlier_gated_frames: None,
    })
}

fn per_window(
    runs: &[RunResult],
    metric: fn(&metrics::WindowMetrics) -> f64,
) -> Vec<(String, Vec<f64>)> {
    runs.iter()
        .map(|r| {
            (
                r.name.clone(),
                r.windows.windows.iter().map(metric).collect(),
            )
        })
        .collect()
}

fn improvement(fixed: &RunResult, ours: &RunResult) -> Improvement {
    let windows: Vec<WindowImprovement> = fixed
        .windows
        .windows
        .iter()
        .zip(&ours.windows.windows)
        .map(|(f, o)| WindowImprovement {
            start: f.start,
            len: f.len,
            ape_percent: improvement_percent(f.ape_translation.rmse, o.ape_translation.rmse),
            rpe_percent: improvement_percent(f.rpe_translation.rmse, o.rpe_translation.rmse),
        })
        .collect();
    Improvement {
        ape_percent: improvement_percent(
            fixed.windows.mean_ape_translation_rmse,
            ours.windows.mean_ape_translation_rmse,
        ),
        rpe_percent: improvement_percent(
            fixed.windows.mean_rpe_translation_rmse,
            ours.windows.mean_rpe_translation_rmse,
        ),
        windows_better_ape: windows.iter().filter(|w| w.ape_percent > 0.0).count(),
        windows_better_rpe: windows.iter().filter(|w| w.rpe_percent > 0.0).count(),
        windows,
    }
}

/// The map under the trajectory: points of every few scans placed with the reference poses,
/// one per occupied cell (the cell grows until at most [`OUTLINE_CELLS`] remain).
fn outline(sequence: &Sequence, cancel: &AtomicBool) -> Result<Vec<[f64; 2]>, EvaluationError> {
    let step = (sequence.len() / 100).max(1);
    let mut points: Vec<[f64; 2]> = Vec::new();
    for k in (0..sequence.len()).step_by(step) {
        if cancel.load(Ordering::Relaxed) {
            return Err(EvaluationError::Cancelled);
        }
        let scan = sequence.load_scan(k)?;
        let pose = &sequence.poses[k];
        for p in scan.points().iter().step_by(7) {
            let w = pose.transform_point(&p.cast::<f64>());
            if w.iter().all(|c| c.is_finite()) {
                points.push([w.x, w.y]);
            }
        }
    }
    let mut cell = 0.5;
    loop {
        let mut seen = HashSet::new();
        let kept: Vec<[f64; 2]> = points
            .iter()
            .filter(|p| seen.insert(((p[0] / cell).floor() as i64, (p[1] / cell).floor() as i64)))
            .map(|p| [(p[0] / cell).floor() * cell, (p[1] / cell).floor() * cell])
            .collect();
        if kept.len() <= OUTLINE_CELLS {
            return Ok(kept);
        }
        cell *= 1.5;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Cov6;
    use crate::odometry::{FrameStatus, OdometryFrame};

    #[test]
    fn the_scaled_hessian_row_reads_the_train_scale_and_fills_frames_without_one() {
        let calibration = serde_json::json!({"baseline_scales": {"hessian": 4.0}});
        assert_eq!(hessian_scale(Some(&calibration)), Some(4.0));
        assert_eq!(hessian_scale(None), None);
        for bad in [
            serde_json::json!({}),
            serde_json::json!({"baseline_scales": {"hessian": -1.0}}),
            serde_json::json!({"baseline_scales": {"hessian": "4"}}),
        ] {
            assert_eq!(hessian_scale(Some(&bad)), None, "{bad}");
        }
        let frame = |c: Option<Cov6>| OdometryFrame {
            pose: Se3::identity(),
            status: FrameStatus::Start,
            hessian_covariance: c,
            guess: Se3::identity(),
            seconds: 0.0,
            stages: Default::default(),
        };
        let (a, b) = (Cov6::identity() * 1e-4, Cov6::identity() * 3e-4);
        let frames = [frame(None), frame(Some(a)), frame(Some(b))];
        let measurements: Vec<Measurement> = (0..3)
            .map(|k| Measurement {
                time: k as f64,
                pose: Se3::identity(),
                covariance: Cov6::identity(),
                outlier_probability: Some(0.9),
                wheel_speed: None,
            })
            .collect();
        let scaled = scaled_hessian_measurements(&measurements, &frames, 4.0);
        assert_eq!(scaled[1].covariance, a * 4.0);
        assert_eq!(scaled[2].covariance, b * 4.0);
        assert!((scaled[0].covariance - Cov6::identity() * 8e-4).abs().max() < 1e-15);
        assert!(scaled.iter().all(|m| m.outlier_probability.is_none()));
        assert_eq!(scaled[2].time, 2.0);
    }
}
