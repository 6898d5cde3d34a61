//! `scancov predict`: one scan through one model file, in-process (no server), printed as JSON
//! or text. The same preprocessing, contract checks and Σ = L Lᵀ + εI as the server.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;

use scancov::cloud::io::read_cloud;
use scancov::cloud::preprocess::MIN_SCAN_POINTS;
use scancov::icp::ScanAnalysis;
use scancov::model::onnx::{self, SessionOptions};
use scancov::model::repository::MODEL_FILE;
use scancov::model::runtime;
use scancov::service::covariance::{PredictionReport, ReportModel, Timings};

#[derive(Args, Debug)]
pub struct PredictArgs {
    /// A model file, a version directory (…/<name>/<version>/ holding model.onnx) or a model
    /// directory (…/<name>/: its highest version is used).
    #[arg(long, value_name = "DIR|FILE")]
    model: PathBuf,
    /// The scan (.bin, .pcd or .ply), sensor frame.
    #[arg(long, value_name = "FILE")]
    scan: PathBuf,
    /// ONNX Runtime intra-op threads; 0 = one per core.
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Print {"covariance", "model", "points_used", "counts", "timings_ms"} as JSON.
    #[arg(long)]
    json: bool,
}

/// (name, version, file) for `--model`: a file is named after its directories when they follow
/// the repository layout (`<name>/<version>/model.onnx`), else after its stem with version 0.
fn resolve(path: &Path) -> anyhow::Result<(String, u64, PathBuf)> {
    let dir_name = |p: &Path| {
        p.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    if path.is_file() {
        let parent = path.parent().unwrap_or(Path::new(""));
        if let Ok(version) = dir_name(parent).parse::<u64>() {
            let name = dir_name(parent.parent().unwrap_or(Path::new("")));
            return Ok((name, version, path.to_path_buf()));
        }
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        return Ok((stem, 0, path.to_path_buf()));
    }
    if !path.is_dir() {
        bail!("--model {}: no such file or directory", path.display());
    }
    if path.join(MODEL_FILE).is_file() {
        return resolve(&path.join(MODEL_FILE));
    }
    let highest = std::fs::read_dir(path)
        .with_context(|| format!("reading {}", path.display()))?
        .flatten()
        .filter_map(|e| {
            let v = e.file_name().to_str()?.parse::<u64>().ok()?;
            e.path().join(MODEL_FILE).is_file().then_some(v)
        })
        .max();
    match highest {
        Some(v) => Ok((dir_name(path), v, path.join(v.to_string()).join(MODEL_FILE))),
        None => bail!(
            "--model {}: no <version>/{MODEL_FILE} inside (expected a model file, a version \
             directory or a model directory of the repository layout)",
            path.display()
        ),
    }
}

pub fn run(args: PredictArgs) -> anyhow::Result<()> {
    let env = runtime::environment(None)?;
    let (name, version, file) = resolve(&args.model)?;
    let bytes = std::fs::read(&file).with_context(|| format!("reading {}", file.display()))?;
    let options = SessionOptions {
        sessions: 1,
        intra_op_threads: args.threads,
    };
    let mut model = onnx::load(env, &name, version, &file, &bytes, options)?;
    let info = &model.info;
    let scan = read_cloud(&args.scan)?;
    let start = Instant::now();
    let prepared = info
        .preprocess
        .apply_counted(&scan, MIN_SCAN_POINTS)
        .with_context(|| format!("preprocessing {}", args.scan.display()))?;
    // The scan diagnostics (and a v2 model's scan prior) are part of preprocessing.
    let analysis = ScanAnalysis::of(&scan);
    let priors: Vec<f32> = match info.scan_prior {
        Some(_) => analysis.prior_cholesky().to_vec(),
        None => Vec::new(),
    };
    let preprocessed = start.elapsed();
    let flat: Vec<f32> = prepared.points.iter().flatten().copied().collect();
    let t = Instant::now();
    let factors = onnx::infer(
        &mut model.sessions[0],
        &flat,
        &priors,
        info.preprocess.num_points,
    )
    .map_err(anyhow::Error::msg)?;
    let inference = t.elapsed();
    let answer = onnx::answer(&factors[0], &info.floor)
        .map_err(|e| anyhow::anyhow!("model {}: {e}", file.display()))?;
    let sigma = answer.covariance;
    let total = start.elapsed();
    let scan_constraints = analysis.diagnostics;
    let rows: Vec<Vec<f64>> = (0..6)
        .map(|i| (0..6).map(|j| sigma[(i, j)]).collect())
        .collect();
    if args.json {
        let out = PredictionReport {
            covariance: std::array::from_fn(|i| std::array::from_fn(|j| sigma[(i, j)])),
            model: ReportModel {
                name: info.name.clone(),
                version: info.version,
                sha256: info.sha256.clone(),
                arch: info.arch.clone(),
                trained_on: info.trained_on.clone(),
            },
            outlier_probability: answer.outlier_probability,
            scan_diagnostics: scan_constraints,
            points_used: prepared.counts.distinct,
            counts: prepared.counts,
            timings_ms: Timings {
                preprocess: preprocessed,
                queue: std::time::Duration::ZERO,
                inference,
                total,
            }
            .into(),
            preview: None,
        };
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "model {} v{} ({}, trained on: {}), sha256 {}",
        info.name, info.version, info.arch, info.trained_on, info.sha256
    );
    println!(
        "{} of {} points used ({} non-finite, {} at the origin, {} beyond {} m)",
        prepared.counts.distinct,
        prepared.counts.input,
        prepared.counts.non_finite,
        prepared.counts.at_origin,
        prepared.counts.beyond_range,
        info.preprocess.max_range
    );
    println!("covariance (sensor frame; x y z m, roll pitch yaw rad):");
    for r in &rows {
        let cells: Vec<String> = r.iter().map(|v| format!("{v:>12.4e}")).collect();
        println!("  {}", cells.join(" "));
    }
    let sd = |i: usize| sigma[(i, i)].sqrt();
    println!(
        "σ: x {:.3} m, y {:.3} m, z {:.3} m, roll {:.3}°, pitch {:.3}°, yaw {:.3}°",
        sd(0),
        sd(1),
        sd(2),
        sd(3).to_degrees(),
        sd(4).to_degrees(),
        sd(5).to_degrees()
    );
    if let Some(p) = answer.outlier_probability {
        println!(
            "outlier probability p = {p:.3} (scene ambiguity under the label spec's start error)"
        );
    }
    match &scan_constraints {
        Some(d) => println!(
            "scan alone: condition {:.2e}{}, weakest direction [{}] ([ρ; φ·L])",
            d.condition,
            if d.degenerate { " — DEGENERATE" } else { "" },
            d.weakest_direction
                .iter()
                .map(|v| format!("{v:.2}"))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        None => println!("scan alone: too few planar points to judge its constraints"),
    }
    println!(
        "preprocess {:.2} ms, inference {:.2} ms",
        preprocessed.as_secs_f64() * 1e3,
        inference.as_secs_f64() * 1e3
    );
    Ok(())
}
