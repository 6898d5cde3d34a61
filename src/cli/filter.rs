//! `scancov filter`: the EKF over a poses file, in-process, with per-frame covariances from a
//! file or predicted from a sequence's scans with a model of the repository.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;

use scancov::cloud::io::poses::{read_poses, read_times, read_wheel_speeds, write_poses};
use scancov::cloud::io::sequence::DEFAULT_FRAME_PERIOD;
use scancov::cloud::io::sequence::Sequence;
use scancov::filter::{MeasurementKind, RunMode};
use scancov::geometry::covariance::row_major;
use scancov::geometry::{Cov6, Se3};
use scancov::model::pinned::PinnedModel;
use scancov::service::filter::{
    Covariances, FilterInput, FilterOutput, FilterSettings, covariance_from_values, filter_blocking,
};

/// Arguments of `scancov filter`.
#[derive(Args, Debug)]
pub struct FilterArgs {
    /// ICP poses to filter (KITTI 3×4 rows, world_from_sensor)
    #[arg(long, value_name = "FILE")]
    poses: PathBuf,
    /// Timestamps, one per pose (s) [default: the sequence's times.txt, else 10 Hz]
    #[arg(long, value_name = "FILE")]
    times: Option<PathBuf>,
    /// Per-frame covariances: one line of 36 numbers (6×6 row-major, sensor frame, SI) per pose
    #[arg(long, value_name = "FILE", conflicts_with_all = ["model", "sequence"])]
    covariances: Option<PathBuf>,
    /// Predict the covariances with this model of --models (its highest version)
    #[arg(long, requires = "sequence")]
    model: Option<String>,
    /// The sequence whose scans the poses belong to (for --model)
    #[arg(long, value_name = "DIR", requires = "model")]
    sequence: Option<PathBuf>,
    /// Model repository
    #[arg(long, value_name = "DIR", default_value = "models")]
    models: PathBuf,
    /// per-frame (5-frame average of the per-frame covariances), fixed (their mean), or both
    #[arg(long, default_value = "per-frame")]
    mode: String,
    /// Output poses (KITTI); with --mode both, OUT's stem gets .per_frame / .fixed
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Also write the filtered pose covariances (36 numbers per line, sensor frame)
    #[arg(long, value_name = "FILE")]
    covariances_out: Option<PathBuf>,
    /// White-jerk spectral density (m²/s⁵) [default: the filter's, 1.0]
    #[arg(long)]
    jerk_psd: Option<f64>,
    /// White angular-jerk spectral density (rad²/s⁵) [default: the filter's, 0.1]
    #[arg(long)]
    angular_jerk_psd: Option<f64>,
    /// Gate measurements whose NIS exceeds this χ²₆ value [default: no gating]
    #[arg(long)]
    gate_chi2: Option<f64>,
    /// `pose`: each pose is absolute, its covariance over its own error. `increment`: the poses
    /// are an odometry, frame k's covariance is over its registration's motion T_{k−1}⁻¹T_k
    /// (what a `slam` model predicts)
    #[arg(long, value_name = "KIND", default_value = "pose")]
    measurement: MeasurementKind,
    /// Also fuse the vehicle's odometer: one speed (m/s along the sensor's x axis) per pose
    /// [default: the sequence's wheel_speed.txt with --wheel-speed-from-sequence, else none]
    #[arg(long, value_name = "FILE")]
    wheel_speeds: Option<PathBuf>,
    /// Fuse the wheel_speed.txt of --sequence
    #[arg(long, requires = "sequence", conflicts_with = "wheel_speeds")]
    wheel_speed_from_sequence: bool,
    /// σ of the wheel speed along x (m/s) [default: the filter's, 0.1]
    #[arg(long)]
    wheel_speed_sigma: Option<f64>,
}

fn read_covariances(path: &Path) -> anyhow::Result<Vec<Cov6>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, line)| {
            let values = line
                .split_whitespace()
                .map(|v| v.parse::<f64>())
                .collect::<Result<Vec<f64>, _>>()
                .with_context(|| format!("{} line {}: not numbers", path.display(), i + 1))?;
            covariance_from_values(&format!("{} line {}", path.display(), i + 1), &values)
                .map_err(anyhow::Error::msg)
        })
        .collect()
}

fn write_rows(path: &Path, rows: impl Iterator<Item = Vec<f64>>) -> anyhow::Result<()> {
    let text: String = rows
        .map(|r| {
            let cells: Vec<String> = r.iter().map(|v| format!("{v:e}")).collect();
            cells.join(" ") + "\n"
        })
        .collect();
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn with_stem_suffix(path: &Path, suffix: &str) -> PathBuf {
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("out");
    let name = match path.extension().and_then(|e| e.to_str()) {
        Some(ext) => format!("{stem}.{suffix}.{ext}"),
        None => format!("{stem}.{suffix}"),
    };
    path.with_file_name(name)
}

pub fn run(args: FilterArgs) -> anyhow::Result<()> {
    let modes = RunMode::parse_selection(&args.mode).map_err(anyhow::Error::msg)?;
    let poses: Vec<Se3> =
        read_poses(&args.poses).with_context(|| format!("poses {}", args.poses.display()))?;
    let sequence = args
        .sequence
        .as_ref()
        .map(|dir| Sequence::open(dir).with_context(|| format!("sequence {}", dir.display())))
        .transpose()?;
    let times = match (&args.times, &sequence) {
        (Some(path), _) => read_times(path).with_context(|| format!("times {}", path.display()))?,
        (None, Some(seq)) => seq.frame_times(),
        (None, None) => (0..poses.len())
            .map(|k| k as f64 * DEFAULT_FRAME_PERIOD)
            .collect(),
    };
    let mut model_line = None;
    let covariances = match (&args.covariances, &args.model, &sequence) {
        (Some(path), _, _) => Some(read_covariances(path)?),
        (None, Some(name), Some(seq)) => {
            anyhow::ensure!(
                seq.len() == poses.len(),
                "the sequence has {} scans but {} has {} poses",
                seq.len(),
                args.poses.display(),
                poses.len()
            );
            let mut model = PinnedModel::latest(&args.models, name)?;
            let info = model.info();
            model_line = Some(format!(
                "model {} v{} sha256 {}",
                info.name, info.version, info.sha256
            ));
            let answers = model.predict(
                seq.len(),
                |i| seq.load_scan(i).map_err(anyhow::Error::from),
                |_| {},
            )?;
            Some(answers.iter().map(|a| a.covariance).collect())
        }
        _ => anyhow::bail!("give --covariances FILE, or --model NAME with --sequence DIR"),
    };
    let wheel_speeds = match (&args.wheel_speeds, &sequence) {
        (Some(path), _) => {
            read_wheel_speeds(path).with_context(|| format!("wheel speeds {}", path.display()))?
        }
        (None, Some(seq)) if args.wheel_speed_from_sequence => seq
            .wheel_speeds
            .clone()
            .with_context(|| format!("sequence {} has no wheel_speed.txt", seq.root.display()))?,
        _ => Vec::new(),
    };
    let input = FilterInput {
        times,
        poses,
        covariances: Covariances::Absent,
        modes,
        fixed_covariance: None,
        wheel_speeds,
        config: FilterSettings {
            jerk_psd: args.jerk_psd,
            angular_jerk_psd: args.angular_jerk_psd,
            average_window: None,
            gate_chi2: args.gate_chi2,
            measurement: Some(args.measurement),
            wheel_speed_sigma: args.wheel_speed_sigma,
            wheel_lateral_sigma: None,
        }
        .config(),
    };
    let out: FilterOutput = filter_blocking(input, covariances).map_err(anyhow::Error::msg)?;
    if let Some(line) = model_line {
        eprintln!("{line}");
    }
    for run in &out.runs {
        let path = if out.runs.len() > 1 {
            with_stem_suffix(&args.out, run.mode.as_str())
        } else {
            args.out.clone()
        };
        let poses: Vec<Se3> = run.poses.iter().map(|p| p.pose).collect();
        write_poses(&path, &poses)?;
        if let Some(cov_path) = &args.covariances_out {
            let cov_path = if out.runs.len() > 1 {
                with_stem_suffix(cov_path, run.mode.as_str())
            } else {
                cov_path.clone()
            };
            write_rows(
                &cov_path,
                run.poses.iter().map(|p| row_major(&p.covariance).to_vec()),
            )?;
        }
        let gated = run.poses.iter().filter(|p| p.gated).count();
        eprintln!(
            "{}: {} poses, mean NIS {:.2} (6 when consistent), {gated} gated -> {}",
            run.mode,
            run.poses.len(),
            run.mean_nis,
            path.display()
        );
    }
    Ok(())
}
