//! `scancov metrics`: APE and RPE (as evo 1.38.1 defines them), the KITTI devkit's t_err /
//! r_err and, with `--window`, the per-window table of DESIGN §4, for one estimated trajectory
//! against a reference. A thin shell over `scancov::metrics`.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use serde_json::{Value, json};

use scancov::metrics::{
    Alignment, DEFAULT_MAX_TIME_DIFF, DEFAULT_WINDOW, Delta, EvalError, KittiErrors, PairsFrom,
    PoseErrors, Statistics, Trajectory, TrajectoryFormat, WindowEvaluation, align, ape, associate,
    evaluate_windows, kitti_odometry, rpe,
};

// `--window` without a value is the library's default window; keep the two in step.
const _: () = assert!(DEFAULT_WINDOW == 200);

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum FormatArg {
    /// 12 numbers of [R | t] per line (KITTI odometry poses).
    Kitti,
    /// `t x y z qx qy qz qw` per line (TUM RGB-D); poses are paired by nearest timestamp.
    Tum,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum AlignArg {
    /// No alignment (evo's default).
    None,
    /// The estimate's first pose onto the reference's (evo --align_origin).
    Origin,
    /// SE(3) Umeyama on the positions, no scale (evo --align).
    Se3,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum DeltaUnitArg {
    /// Frames (evo --delta_unit f).
    Frames,
    /// Metres of path (evo --delta_unit m).
    M,
}

/// APE / RPE of ESTIMATE against REFERENCE, as evo_ape / evo_rpe compute them.
#[derive(Args, Debug)]
pub struct MetricsArgs {
    /// Reference (ground truth) trajectory file.
    #[arg(long)]
    reference: PathBuf,
    /// Estimated trajectory file, pose i matching the reference's pose i (kitti) or paired by
    /// timestamp (tum).
    #[arg(long)]
    estimate: PathBuf,
    /// Format of both files.
    #[arg(long, value_enum, default_value_t = FormatArg::Kitti)]
    format: FormatArg,
    /// Alignment of the estimate before APE and RPE.
    #[arg(long, value_enum, default_value_t = AlignArg::None)]
    align: AlignArg,
    /// Fit the se3 alignment on the first N poses only (evo --n_to_align).
    #[arg(long, value_name = "N")]
    n_to_align: Option<usize>,
    /// RPE step between the poses of a pair, in --delta-unit (an integer for frames).
    #[arg(long, default_value_t = 1.0)]
    delta: f64,
    /// Unit of --delta.
    #[arg(long, value_enum, default_value_t = DeltaUnitArg::Frames)]
    delta_unit: DeltaUnitArg,
    /// Choose RPE pairs on the reference's path instead of the estimate's (evo
    /// --pairs_from_reference; matters for --delta-unit m).
    #[arg(long)]
    pairs_from_reference: bool,
    /// Also evaluate non-overlapping windows of N frames, each aligned at its own origin
    /// (default 200 when given without a value).
    #[arg(long, value_name = "N", num_args = 0..=1, default_missing_value = "200")]
    window: Option<usize>,
    /// Largest time difference (s) when pairing TUM poses by timestamp (evo --t_max_diff).
    #[arg(long, default_value_t = DEFAULT_MAX_TIME_DIFF)]
    t_max_diff: f64,
    /// Print one JSON object instead of text (rotations in rad and deg).
    #[arg(long)]
    json: bool,
}

pub fn run(args: MetricsArgs) -> anyhow::Result<()> {
    let format = match args.format {
        FormatArg::Kitti => TrajectoryFormat::Kitti,
        FormatArg::Tum => TrajectoryFormat::Tum,
    };
    let load = |what: &str, path: &Path| {
        Trajectory::read(path, format)
            .with_context(|| format!("reading the {what} trajectory {}", path.display()))
    };
    let mut reference = load("reference", &args.reference)?;
    let mut estimate = load("estimate", &args.estimate)?;
    let (read_ref, read_est) = (reference.len(), estimate.len());
    if format == TrajectoryFormat::Tum {
        (reference, estimate) =
            associate(&reference, &estimate, args.t_max_diff).with_context(|| {
                format!(
                    "pairing the poses of {} and {} by timestamp",
                    args.reference.display(),
                    args.estimate.display()
                )
            })?;
    }
    let pair_context = || {
        format!(
            "comparing {} with {}",
            args.estimate.display(),
            args.reference.display()
        )
    };
    let delta = match args.delta_unit {
        DeltaUnitArg::Frames => {
            if !(args.delta.fract() == 0.0 && args.delta >= 1.0) {
                bail!(
                    "--delta must be a positive integer for --delta-unit frames, got {}",
                    args.delta
                );
            }
            Delta::Frames(args.delta as usize)
        }
        DeltaUnitArg::M => Delta::Metres(args.delta),
    };
    let alignment = match args.align {
        AlignArg::None => Alignment::None,
        AlignArg::Origin => Alignment::Origin,
        AlignArg::Se3 => Alignment::Se3,
    };
    let pairs_from = if args.pairs_from_reference {
        PairsFrom::Reference
    } else {
        PairsFrom::Estimate
    };
    let aligned = align(
        &reference.poses,
        &estimate.poses,
        alignment,
        args.n_to_align,
    )
    .with_context(|| format!("aligning ({alignment}): {}", pair_context()))?;
    let ape_errors = ape(&reference.poses, &aligned.estimate)
        .with_context(|| format!("APE: {}", pair_context()))?;
    let rpe_errors = rpe(&reference.poses, &aligned.estimate, delta, pairs_from)
        .with_context(|| format!("RPE: {}", pair_context()))?;
    let kitti = match kitti_odometry(&reference.poses, &estimate.poses) {
        Ok(k) => Ok(k),
        Err(e @ EvalError::NoKittiSegments { .. }) => Err(e.to_string()),
        Err(e) => return Err(e).with_context(|| format!("KITTI devkit: {}", pair_context())),
    };
    let windows = match args.window {
        Some(w) => Some(
            evaluate_windows(&reference.poses, &estimate.poses, w)
                .with_context(|| format!("per-window evaluation: {}", pair_context()))?,
        ),
        None => None,
    };
    let report = Report {
        args: &args,
        alignment,
        delta,
        pairs_from,
        poses: (read_ref, read_est, reference.len()),
        reference_from_estimate: aligned.reference_from_estimate.to_matrix(),
        ape: &ape_errors,
        rpe: &rpe_errors,
        kitti: &kitti,
        windows: windows.as_ref(),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report.json())?);
    } else {
        report.print();
    }
    Ok(())
}

struct Report<'a> {
    args: &'a MetricsArgs,
    alignment: Alignment,
    delta: Delta,
    pairs_from: PairsFrom,
    /// (read from the reference, read from the estimate, evaluated pairs).
    poses: (usize, usize, usize),
    reference_from_estimate: nalgebra::Matrix4<f64>,
    ape: &'a PoseErrors,
    rpe: &'a PoseErrors,
    kitti: &'a Result<KittiErrors, String>,
    windows: Option<&'a WindowEvaluation>,
}

/// The statistics of a rotation series in degrees (sse scales with the square).
fn to_degrees(s: &Statistics) -> Statistics {
    let k = 180.0 / std::f64::consts::PI;
    Statistics {
        rmse: s.rmse * k,
        mean: s.mean * k,
        median: s.median * k,
        std: s.std * k,
        min: s.min * k,
        max: s.max * k,
        sse: s.sse * k * k,
        count: s.count,
    }
}

impl Report<'_> {
    fn json(&self) -> Value {
        let relations = |e: &PoseErrors| {
            json!({
                "translation_m": e.translation.stats,
                "rotation_rad": e.rotation.stats,
                "rotation_deg": to_degrees(&e.rotation.stats),
            })
        };
        let m = &self.reference_from_estimate;
        let matrix: Vec<Vec<f64>> = (0..4)
            .map(|r| (0..4).map(|c| m[(r, c)]).collect())
            .collect();
        let mut rpe = relations(self.rpe);
        rpe["delta"] = json!(self.delta);
        rpe["pairs_from"] = json!(self.pairs_from);
        let (kitti, kitti_note) = match self.kitti {
            Ok(k) => (json!(k), Value::Null),
            Err(reason) => (Value::Null, json!(reason)),
        };
        let mut out = json!({
            "reference": {"path": self.args.reference, "poses": self.poses.0},
            "estimate": {"path": self.args.estimate, "poses": self.poses.1},
            "evaluated_poses": self.poses.2,
            "alignment": {
                "method": self.alignment,
                "n_to_align": self.args.n_to_align,
                "reference_from_estimate": matrix,
            },
            "ape": relations(self.ape),
            "rpe": rpe,
            "kitti": kitti,
        });
        if !kitti_note.is_null() {
            out["kitti_note"] = kitti_note;
        }
        if let Some(w) = self.windows {
            out["windows"] = json!(w);
        }
        out
    }

    fn print(&self) {
        let a = self.args;
        println!(
            "reference  {} ({} poses)",
            a.reference.display(),
            self.poses.0
        );
        println!(
            "estimate   {} ({} poses)",
            a.estimate.display(),
            self.poses.1
        );
        if self.poses.2 != self.poses.0 || self.poses.2 != self.poses.1 {
            println!(
                "paired     {} poses by timestamp (≤ {} s apart)",
                self.poses.2, a.t_max_diff
            );
        }
        let how = match self.alignment {
            Alignment::None => "none".to_string(),
            Alignment::Origin => "origin (first pose onto the reference's)".to_string(),
            Alignment::Se3 => match a.n_to_align {
                Some(n) => format!("se3 (Umeyama, no scale, first {n} poses)"),
                None => "se3 (Umeyama, no scale)".to_string(),
            },
        };
        println!("alignment  {how}");
        println!();
        println!(
            "{:<24} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>12} {:>6}",
            "", "rmse", "mean", "median", "std", "min", "max", "sse", "count"
        );
        let row = |name: &str, s: &Statistics| {
            println!(
                "{name:<24} {:>10.6} {:>10.6} {:>10.6} {:>10.6} {:>10.6} {:>10.6} {:>12.6} {:>6}",
                s.rmse, s.mean, s.median, s.std, s.min, s.max, s.sse, s.count
            );
        };
        row("APE translation (m)", &self.ape.translation.stats);
        row("APE rotation (deg)", &to_degrees(&self.ape.rotation.stats));
        row("RPE translation (m)", &self.rpe.translation.stats);
        row("RPE rotation (deg)", &to_degrees(&self.rpe.rotation.stats));
        let pairs = match self.pairs_from {
            PairsFrom::Estimate => "estimate",
            PairsFrom::Reference => "reference",
        };
        println!(
            "RPE: delta = {}, consecutive pairs chosen on the {pairs}",
            self.delta
        );
        println!();
        match self.kitti {
            Ok(k) => {
                println!(
                    "KITTI devkit (unaligned): t_err {:.4} %  r_err {:.6} deg/m  ({} segments)",
                    k.t_err_percent, k.r_err_deg_per_m, k.segments
                );
                println!(
                    "  {:>8} {:>10} {:>14} {:>9}",
                    "length", "t_err %", "r_err deg/m", "segments"
                );
                for l in &k.per_length {
                    println!(
                        "  {:>8} {:>10.4} {:>14.6} {:>9}",
                        format!("{} m", l.length),
                        l.t_err_percent,
                        l.r_err_deg_per_m,
                        l.segments
                    );
                }
            }
            Err(reason) => println!("KITTI devkit: not available ({reason})"),
        }
        if let Some(w) = self.windows {
            println!();
            println!(
                "windows of {} frames, each aligned at its own origin (RPE delta 1 frame):",
                w.window
            );
            println!(
                "  {:>6} {:>5} {:>12} {:>12} {:>14} {:>14}",
                "start", "len", "APE t rmse m", "RPE t rmse m", "APE r rmse deg", "RPE r rmse deg"
            );
            for r in &w.windows {
                println!(
                    "  {:>6} {:>5} {:>12.6} {:>12.6} {:>14.6} {:>14.6}",
                    r.start,
                    r.len,
                    r.ape_translation.rmse,
                    r.rpe_translation.rmse,
                    r.ape_rotation.rmse.to_degrees(),
                    r.rpe_rotation.rmse.to_degrees()
                );
            }
            println!(
                "  {:>12} {:>12.6} {:>12.6} {:>14.6} {:>14.6}",
                "mean",
                w.mean_ape_translation_rmse,
                w.mean_rpe_translation_rmse,
                w.mean_ape_rotation_rmse.to_degrees(),
                w.mean_rpe_rotation_rmse.to_degrees()
            );
        }
    }
}
