//! One evaluation (paper §IV-D, Table III): ICP poses from [`crate::odometry`] over a sequence
//! → each scan's covariance from a pinned model → the EKF with per-frame and with fixed
//! covariance → APE/RPE per window against the sequence's reference poses (poses.txt) and the
//! improvement of per-frame over fixed. Synchronous; the `evaluation` job kind and `scancov
//! evaluate` run it.
//!
//! Protocol (DESIGN §4, paper §IV-D): the fixed baseline is the per-sequence mean of the
//! predicted covariances; the filter's process noise is tuned once on the baseline — a grid
//! of decades of the jerk and angular-jerk densities ([`TUNING_GRID`]), keeping the pair with the lowest
//! mean window APE + RPE RMSE of the *fixed* run — and reused unchanged for the per-frame run
//! (with `tune: false`, [`FilterConfig::default`] serves both). Tuning reads the reference, as
//! the paper's does; the improvement is therefore measured against a baseline given its best
//! hyper-parameters. Windows are non-overlapping, `window` frames, each
//! aligned at its own origin; the summary is the mean over windows of each window's APE and RPE
//! (translation, delta 1 frame) RMSE. The raw odometry is evaluated the same way, as a third
//! row. Sequences without times.txt are taken at 10 Hz.

use std::collections::HashSet;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::cloud::io::FormatError;
use crate::cloud::io::sequence::Sequence;
use crate::eval::{
    self, Delta, EvalError, KittiErrors, PairsFrom, Statistics, WindowEvaluation,
    improvement_percent,
};
use crate::filter::{
    self, FilterConfig, FilterError, FilteredPose, Measurement, NoiseModel, RunMode,
};
use crate::geometry::Se3;
use crate::geometry::covariance::rows;
use crate::labelling::Scenario;
use crate::model::pinned::{PinnedError, PinnedModel};
use crate::odometry::{self, FrameStatus, OdometryConfig, OdometryError};

/// Frame period assumed for a sequence without times.txt (s): 10 Hz, as KITTI.
pub const DEFAULT_FRAME_PERIOD: f64 = 0.1;

/// Cells of the map outline drawn under the trajectory plot, at most.
const OUTLINE_CELLS: usize = 20_000;

/// A model version pinned when the evaluation was submitted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelPin {
    pub name: String,
    pub version: u64,
    pub sha256: String,
    /// The repository root the file is read from.
    pub root: PathBuf,
}

/// Default window (frames), the paper's 200.
pub const DEFAULT_WINDOW: usize = eval::DEFAULT_WINDOW;

/// Everything an evaluation needs, resolved at submission (stored as the job's spec).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationJob {
    /// The sequence as the client named it.
    pub sequence: String,
    /// The directory it resolved to.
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
}

fn tune_default() -> bool {
    true
}

/// Exponents of 10 tried for the jerk (m²/s⁵) and angular-jerk (rad²/s⁵) densities: 13 × 13
/// decades, wide because learned covariances can be orders of magnitude overconfident (the
/// filter is invariant to scaling Q and R together, so this also tunes the noise scale).
pub const TUNING_GRID: (std::ops::RangeInclusive<i32>, std::ops::RangeInclusive<i32>) =
    (-10..=2, -12..=0);

/// The process noise both filter runs used.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProcessNoiseUsed {
    pub jerk_psd: f64,
    pub angular_jerk_psd: f64,
    /// Chosen by the grid search on the fixed baseline.
    pub tuned: bool,
}

impl EvaluationJob {
    pub fn validate(&self) -> Result<(), String> {
        if self.window < 2 {
            return Err(format!(
                "window must be at least 2 frames, got {}",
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
        if self.map_frames == 0 {
            return Err("map_frames must be at least 1".into());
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
    /// Errors that a retry cannot fix (everything but an unreadable file or cancellation).
    pub fn is_permanent(&self) -> bool {
        !matches!(
            self,
            EvaluationError::Format(_)
                | EvaluationError::Cancelled
                | EvaluationError::Odometry(OdometryError::Format(_))
        )
    }
}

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
    /// `odometry`, `fixed` or `per_frame`.
    pub name: String,
    pub windows: WindowEvaluation,
    pub whole: WholeTrajectory,
    /// Mean normalised innovation squared (χ²₆: 6 when the noise is consistent); filter runs.
    pub mean_nis: Option<f64>,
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
    pub runs: Vec<RunResult>,
    /// Present when both modes ran.
    pub improvement: Option<Improvement>,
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

/// The plots of an evaluation, named as in `GET /v1/evaluations/{id}/plots/{name}.svg`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Plot {
    /// The filtered path coloured by the predicted log tr(Σxy), over the map outline.
    Trajectory,
    /// Histograms of the predicted σ²x and σ²y.
    Variances,
    /// Histogram of the predicted σ²yaw.
    VarianceYaw,
    /// Fixed vs per-frame APE per window.
    ApeWindows,
    /// Fixed vs per-frame RPE per window.
    RpeWindows,
}

impl Plot {
    pub const ALL: [Plot; 5] = [
        Plot::Trajectory,
        Plot::Variances,
        Plot::VarianceYaw,
        Plot::ApeWindows,
        Plot::RpeWindows,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Plot::Trajectory => "trajectory",
            Plot::Variances => "variances",
            Plot::VarianceYaw => "variance_yaw",
            Plot::ApeWindows => "ape_windows",
            Plot::RpeWindows => "rpe_windows",
        }
    }
}

impl std::str::FromStr for Plot {
    type Err = String;

    fn from_str(name: &str) -> Result<Self, String> {
        Plot::ALL
            .into_iter()
            .find(|p| p.as_str() == name)
            .ok_or_else(|| {
                let names: Vec<&str> = Plot::ALL.iter().map(|p| p.as_str()).collect();
                format!("no plot `{name}`: evaluations have {}", names.join(", "))
            })
    }
}

/// Draws `plot` of an evaluation's series as SVG.
pub fn plot(plot: Plot, sequence: &str, series: &EvaluationSeries) -> String {
    use crate::plot::{
        BarPlot, HistogramPlot, TrajectoryPlot, grouped_bars, histogram, trajectory,
    };
    let run = |wanted: &str| {
        series
            .runs_xy
            .iter()
            .find(|(n, _)| n == wanted)
            .map(|(_, xy)| xy.as_slice())
    };
    let categories: Vec<String> = series
        .windows
        .iter()
        .map(|&(start, len)| format!("{start}–{}", start + len - 1))
        .collect();
    let bars = |title: &str, groups: &[(String, Vec<f64>)]| {
        let groups: Vec<(&str, &[f64])> = groups
            .iter()
            .filter(|(n, _)| n != "odometry")
            .map(|(n, v)| (n.as_str(), v.as_slice()))
            .collect();
        grouped_bars(&BarPlot {
            title,
            y_label: "translation RMSE (m)",
            categories: &categories,
            groups: &groups,
        })
    };
    match plot {
        Plot::Trajectory => {
            let trace: Vec<f64> = series
                .variance_x
                .iter()
                .zip(&series.variance_y)
                .map(|(x, y)| x + y)
                .collect();
            let path = run("per_frame")
                .or_else(|| run("fixed"))
                .unwrap_or(&series.reference_xy);
            trajectory(&TrajectoryPlot {
                title: &format!("{sequence}: filtered trajectory coloured by predicted tr(Σxy)"),
                path,
                values: &trace,
                value_label: "tr(Σxy) (m²)",
                log_colour: true,
                reference: Some(&series.reference_xy),
                outline: &series.outline_xy,
            })
        }
        Plot::Variances => histogram(&HistogramPlot {
            title: &format!("{sequence}: predicted translation variances"),
            x_label: "variance (m²)",
            series: &[
                ("σ²x", series.variance_x.as_slice()),
                ("σ²y", series.variance_y.as_slice()),
            ],
            bins: 0,
            log_x: true,
        }),
        Plot::VarianceYaw => histogram(&HistogramPlot {
            title: &format!("{sequence}: predicted yaw variance"),
            x_label: "σ²yaw (rad²)",
            series: &[("σ²yaw", series.variance_yaw.as_slice())],
            bins: 0,
            log_x: true,
        }),
        Plot::ApeWindows => bars(
            &format!("{sequence}: APE per window (aligned at each window's origin)"),
            &series.window_ape,
        ),
        Plot::RpeWindows => bars(
            &format!("{sequence}: RPE per window (delta 1 frame)"),
            &series.window_rpe,
        ),
    }
}

/// A finished evaluation.
pub struct EvaluationOutput {
    pub result: EvaluationResult,
    pub series: EvaluationSeries,
}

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
    progress(format!("prediction 0/{n}"));
    let covariances = model.predict(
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
    let times = frame_times(&sequence);
    let poses: Vec<Se3> = frames.iter().map(|f| f.pose).collect();
    let measurements = Measurement::zip(&times, &poses, &covariances)?;
    let fixed = NoiseModel::fixed_mean(&measurements);
    let NoiseModel::Fixed(fixed_covariance) = fixed else {
        unreachable!("fixed_mean is Fixed")
    };
    let reference = &sequence.poses;
    let (settings, process_noise) = if job.tune {
        progress("tuning the process noise on the fixed baseline".into());
        tune(reference, &measurements, &fixed, job.window)?
    } else {
        let d = FilterConfig::default();
        let used = ProcessNoiseUsed {
            jerk_psd: d.process.jerk_psd,
            angular_jerk_psd: d.process.angular_jerk_psd,
            tuned: false,
        };
        (d, used)
    };
    let mut filtered: Vec<(RunMode, Vec<FilteredPose>)> = Vec::new();
    for &mode in &job.modes {
        let noise = match mode {
            RunMode::PerFrame => NoiseModel::PerFrame,
            RunMode::Fixed => fixed,
        };
        filtered.push((mode, filter::filter(&measurements, &noise, &settings)?));
    }
    seconds.filter = started.elapsed().as_secs_f64();

    let started = Instant::now();
    progress("metrics".into());
    let mut runs = vec![evaluate_run(
        "odometry", reference, &poses, job.window, None,
    )?];
    let mut runs_xy = vec![("odometry".to_string(), xy(&poses))];
    for (mode, out) in &filtered {
        let estimate: Vec<Se3> = out.iter().map(|f| f.pose).collect();
        let nis = filter::mean_nis(out);
        runs.push(evaluate_run(
            mode.as_str(),
            reference,
            &estimate,
            job.window,
            Some(nis),
        )?);
        runs_xy.push((mode.as_str().to_string(), xy(&estimate)));
    }
    let find = |name: &str| runs.iter().find(|r| r.name == name);
    let improvement = match (find("fixed"), find("per_frame")) {
        (Some(fixed), Some(ours)) => Some(improvement(fixed, ours)),
        _ => None,
    };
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
            runs,
            improvement,
            seconds,
        },
        series,
    })
}

/// The sequence's times, or 10 Hz frame times when it has none.
pub fn frame_times(sequence: &Sequence) -> Vec<f64> {
    match &sequence.times {
        Some(t) => t.clone(),
        None => (0..sequence.len())
            .map(|k| k as f64 * DEFAULT_FRAME_PERIOD)
            .collect(),
    }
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
    let windows = eval::evaluate_windows(reference, estimate, window)?;
    let aligned = eval::align(reference, estimate, eval::Alignment::Origin, None)?.estimate;
    let ape = eval::ape(reference, &aligned)?;
    let rpe = eval::rpe(reference, &aligned, Delta::Frames(1), PairsFrom::Estimate)?;
    Ok(RunResult {
        name: name.to_string(),
        windows,
        whole: WholeTrajectory {
            ape_translation: ape.translation.stats,
            ape_rotation: ape.rotation.stats,
            rpe_translation: rpe.translation.stats,
            rpe_rotation: rpe.rotation.stats,
            kitti: eval::kitti_odometry(reference, estimate)
                .ok()
                .filter(|k| k.segments > 0),
        },
        mean_nis,
    })
}

/// The grid search of [`TUNING_GRID`] on the fixed baseline.
fn tune(
    reference: &[Se3],
    measurements: &[Measurement],
    fixed: &NoiseModel,
    window: usize,
) -> Result<(FilterConfig, ProcessNoiseUsed), EvaluationError> {
    let mut best: Option<(f64, FilterConfig)> = None;
    for a in TUNING_GRID.0 {
        for b in TUNING_GRID.1.clone() {
            let mut config = FilterConfig::default();
            config.process.jerk_psd = 10f64.powi(a);
            config.process.angular_jerk_psd = 10f64.powi(b);
            let out = filter::filter(measurements, fixed, &config)?;
            let estimate: Vec<Se3> = out.iter().map(|f| f.pose).collect();
            let w = eval::evaluate_windows(reference, &estimate, window)?;
            let score = w.mean_ape_translation_rmse + w.mean_rpe_translation_rmse;
            if score.is_finite() && best.as_ref().is_none_or(|(s, _)| score < *s) {
                best = Some((score, config));
            }
        }
    }
    let (_, config) = best.ok_or_else(|| {
        EvaluationError::Invalid("no process noise of the tuning grid gave finite errors".into())
    })?;
    let used = ProcessNoiseUsed {
        jerk_psd: config.process.jerk_psd,
        angular_jerk_psd: config.process.angular_jerk_psd,
        tuned: true,
    };
    Ok((config, used))
}

fn per_window(
    runs: &[RunResult],
    metric: fn(&eval::WindowMetrics) -> f64,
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
