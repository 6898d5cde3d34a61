//! `scancov evaluate`: one evaluation in-process — odometry, covariances from a model, the EKF
//! per-frame vs fixed, APE/RPE per window — printed as the paper's Table III.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use scancov::evaluation::{self, EvaluationJob, ModelPin, Plot};
use scancov::filter::{MeasurementKind, RunMode};
use scancov::model::pinned::PinnedModel;
use scancov::odometry::OdometryConfig;

/// Arguments of `scancov evaluate`.
#[derive(Args, Debug)]
pub struct EvaluateArgs {
    /// Sequence directory; its poses.txt is the reference
    #[arg(long, value_name = "DIR")]
    sequence: PathBuf,
    /// Model of --models predicting the covariances (its highest version)
    #[arg(long, default_value = "slam")]
    model: String,
    /// Model repository
    #[arg(long, value_name = "DIR", default_value = "models")]
    models: PathBuf,
    /// Frames per evaluation window (the paper: 200; riverside02: 50)
    #[arg(long, default_value_t = evaluation::DEFAULT_WINDOW)]
    window: usize,
    /// Previous scans in the odometry's local map
    #[arg(long, default_value_t = OdometryConfig::default().map_frames)]
    map_frames: usize,
    /// Use the filter's default process noise instead of tuning it on the fixed baseline
    #[arg(long)]
    no_tune: bool,
    /// A two-part model's p-gated row skips frames whose outlier probability is at least this
    #[arg(long, value_name = "P", default_value_t = scancov::evaluation::OUTLIER_GATE)]
    outlier_gate: f64,
    /// How the filter rows fuse the odometry: `pose` (each pose absolute, the paper's protocol)
    /// or `increment` (each registration's motion, the error a `slam` covariance describes)
    #[arg(long, value_name = "KIND", default_value = "pose")]
    measurement: MeasurementKind,
    /// Every filter row also fuses the sequence's wheel_speed.txt (the vehicle's odometer, as
    /// the simulator writes it) as a body-frame velocity
    #[arg(long)]
    wheel_speed: bool,
    /// Write the full result (JSON) here
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Write the plots (SVG) into this directory
    #[arg(long, value_name = "DIR")]
    plots: Option<PathBuf>,
    /// Write the per-frame data behind the plots (JSON: trajectories, predicted σ²x, σ²y, σ²yaw
    /// per frame, windows) here
    #[arg(long, value_name = "FILE")]
    series: Option<PathBuf>,
    /// Print the full result as JSON instead of the table
    #[arg(long)]
    json: bool,
}

pub fn run(args: EvaluateArgs) -> anyhow::Result<()> {
    let dir = std::path::absolute(&args.sequence)?;
    let model = PinnedModel::latest(&args.models, &args.model)?;
    let info = model.info().clone();
    drop(model);
    let job = EvaluationJob {
        sequence: dir.file_name().map_or_else(
            || dir.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        ),
        sequence_dir: dir,
        model: ModelPin {
            name: info.name.clone(),
            version: info.version,
            sha256: info.sha256.clone(),
            root: args.models.clone(),
        },
        scenario: info.scenario.parse().map_err(|e| {
            anyhow::anyhow!("model {} v{}: its scenario: {e}", info.name, info.version)
        })?,
        window: args.window,
        modes: RunMode::BOTH.to_vec(),
        map_frames: args.map_frames,
        tune: !args.no_tune,
        outlier_gate: args.outlier_gate,
        measurement: args.measurement,
        wheel_speed: args.wheel_speed,
    };
    let bar = ProgressBar::new_spinner();
    bar.set_style(ProgressStyle::with_template(
        "{spinner} [{elapsed_precise}] {msg}",
    )?);
    bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    let cancel = AtomicBool::new(false);
    let progress = |line: String| bar.set_message(line);
    let output = evaluation::run(&job, &cancel, &progress)?;
    bar.finish_and_clear();
    let result = &output.result;
    let json = serde_json::to_value(result)?;
    if let Some(path) = &args.out {
        std::fs::write(path, serde_json::to_string_pretty(&json)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &args.series {
        std::fs::write(path, serde_json::to_string(&output.series)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(dir) = &args.plots {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for plot in Plot::ALL {
            let svg = evaluation::plot(plot, &result.sequence, &output.series);
            let path = dir.join(format!("{}.svg", plot.as_str()));
            std::fs::write(&path, svg).with_context(|| format!("writing {}", path.display()))?;
        }
    }
    if args.json {
        println!("{json}");
        return Ok(());
    }
    println!(
        "{}: {} frames, {} windows of {}, model {} v{} ({}), {} odometry failures",
        result.sequence,
        result.frames,
        result.runs[0].windows.windows.len(),
        result.window,
        info.name,
        info.version,
        &info.sha256[..12],
        result.odometry_failed_frames
    );
    let p = result.process_noise;
    println!(
        "process noise: jerk {:.0e} m²/s⁵, angular jerk {:.0e} rad²/s⁵{}; odometry fused as {}s{}",
        p.jerk_psd,
        p.angular_jerk_psd,
        if p.tuned { " (tuned on fixed)" } else { "" },
        result.measurement,
        if result.wheel_speed {
            ", with the wheel speed"
        } else {
            ""
        }
    );
    println!(
        "{:<18} {:>14} {:>14} {:>10} {:>7} {:>24}",
        "run", "mean APE (m)", "mean RPE (m)", "mean NIS", "gated", "meas. NEES [95% bounds]"
    );
    for run in &result.runs {
        println!(
            "{:<18} {:>14.4} {:>14.4} {:>10} {:>7} {:>24}",
            run.name,
            run.windows.mean_ape_translation_rmse,
            run.windows.mean_rpe_translation_rmse,
            run.mean_nis.map_or("-".into(), |n| format!("{n:.1}")),
            run.gated_frames.map_or("-".into(), |n| n.to_string()),
            run.measurement_nees.map_or("-".into(), |n| format!(
                "{:.3} [{:.2}, {:.2}]",
                n.mean, n.lower, n.upper
            ))
        );
    }
    let improvements = [
        ("per-frame", &result.improvement),
        ("per-frame p-gated", &result.improvement_p_gated),
    ];
    for (name, imp) in improvements {
        let Some(imp) = imp else { continue };
        println!(
            "improvement of {name} over fixed: APE {:+.2} %, RPE {:+.2} % (better in {}/{} \
             and {}/{} windows)",
            imp.ape_percent,
            imp.rpe_percent,
            imp.windows_better_ape,
            imp.windows.len(),
            imp.windows_better_rpe,
            imp.windows.len()
        );
    }
    Ok(())
}
