//! `scancov label`: Monte Carlo labelling of a sequence in-process, into the same tables the
//! server's workers write.

use std::ops::Range;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use scancov::geometry::covariance::rows;
use scancov::jobs::JobState;
use scancov::jobs::queue::{self, InFlight};
use scancov::jobs::spec::JobSpec;
use scancov::jobs::worker::{ItemOutput, WorkerConfig, lease_owner, run_claim};
use scancov::service::labelling::LabellingRequest;
use scancov::service::limits::Limits;
use scancov::shutdown::Shutdown;
use scancov::store::Store;

/// Arguments of `scancov label`.
#[derive(Args, Debug)]
pub struct LabelArgs {
    /// Sequence directory (velodyne/*.bin or scans/*.pcd|ply, poses.txt [, calib.txt, times.txt])
    #[arg(long, value_name = "DIR")]
    sequence: PathBuf,
    /// `localization` (map of scans k−10…k+20) or `slam` (k−10…k−1)
    #[arg(long)]
    scenario: String,
    /// Label every STRIDE-th frame
    #[arg(long, default_value_t = 50)]
    stride: u64,
    /// Perturbed ICP runs per frame (2 ≤ n ≤ 10 000)
    #[arg(long, default_value_t = 100)]
    samples: u64,
    /// Frames A..B, half-open as a Rust range [default: the whole sequence]
    #[arg(long, value_name = "A..B", value_parser = parse_range)]
    frames: Option<Range<u64>>,
    /// Seed of the per-(frame, sample) RNG streams
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// σ of the start perturbation, six comma-separated values: x, y, z (m), roll, pitch, yaw
    /// (rad) [default: the paper's 1, 1, 0.2 m, 5°, 5°, 10°]. An odometry starts centimetres
    /// from the truth; the default models the scan-to-map start error of the paper
    #[arg(long, value_name = "X,Y,Z,ROLL,PITCH,YAW", value_delimiter = ',')]
    sigma: Option<Vec<f64>>,
    /// Where the runs start: `reference` (the paper's: the reference pose perturbed by σ) or
    /// `odometry` (slam only: the odometry's own registration — its map from its estimated
    /// poses, its constant-velocity guess perturbed by σ — so each sample is the error of its
    /// increment k−1 → k; pair it with a small --sigma)
    #[arg(long, default_value = "reference")]
    start: String,
    /// ICP settings of every run: `labelling` (DESIGN §4, plain least squares as in the paper)
    /// or `accurate` (1 m correspondences, Huber δ = 0.1 m, flat map patches only; README "ICP
    /// and its defaults")
    #[arg(long, default_value = "labelling")]
    icp_preset: String,
    /// Database to write: a SQLite file or a postgres:// URL (created or migrated if needed)
    #[arg(long, value_name = "FILE|URL")]
    db: PathBuf,
    /// Print one JSON object (job_id, frames) instead of the job id
    #[arg(long)]
    json: bool,
    /// Worker threads (0: one per core); labels are identical for any value
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

fn parse_range(s: &str) -> Result<Range<u64>, String> {
    let (a, b) = s
        .split_once("..")
        .ok_or_else(|| format!("`{s}` is not a range A..B"))?;
    let a = a
        .trim()
        .parse()
        .map_err(|_| format!("`{a}` is not a frame number"))?;
    let b = b
        .trim()
        .parse()
        .map_err(|_| format!("`{b}` is not a frame number"))?;
    Ok(a..b)
}

pub fn run(args: LabelArgs) -> anyhow::Result<()> {
    let dir = args
        .sequence
        .canonicalize()
        .with_context(|| format!("sequence {}", args.sequence.display()))?;
    let request = LabellingRequest {
        sequence: args.sequence.display().to_string(),
        scenario: args.scenario.clone(),
        frame_start: args.frames.as_ref().map(|r| r.start),
        frame_end: args.frames.as_ref().map(|r| r.end),
        stride: Some(args.stride),
        samples: Some(args.samples),
        seed: Some(args.seed),
        sigma: args.sigma.clone(),
        start: Some(args.start.clone()),
        icp_preset: Some(args.icp_preset.clone()),
    };
    // A local run: only the core's ceilings apply, no server's settings.
    let job = request
        .resolve(&dir, &Limits::ceilings())
        .map_err(anyhow::Error::msg)?;
    let spec = JobSpec::Labelling(job);
    let total = spec.items().len() as u64;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build_global();
    pool.context("starting the worker threads")?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let store = Store::open(&args.db).await?;
        let job = queue::submit(&store, &spec, None, None)
            .await?
            .job()
            .clone();
        let bar = ProgressBar::new(total);
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} frames {pos}/{len} [{elapsed_precise} / eta {eta}] {msg}",
            )
            .expect("valid template"),
        );
        if args.json {
            bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
        }
        let shutdown = Shutdown::new();
        shutdown.on_signals();
        let owner = lease_owner("cli");
        let config = WorkerConfig {
            max_attempts: 1,
            ..WorkerConfig::default()
        };
        let in_flight = InFlight::default();
        let mut frames = Vec::new();
        while !shutdown.is_triggered() {
            let claim = match store
                .claim(&owner, config.lease.as_millis() as i64, 1, Some(job.id))
                .await?
            {
                Some(c) => c,
                None => break,
            };
            if let Some(ItemOutput::Label(label)) =
                run_claim(&store, &owner, &config, &in_flight, &claim, Some(&shutdown)).await?
            {
                let t = label.stats.timings;
                bar.set_message(format!(
                    "frame {}: {:.0}% converged, {:.0}% outliers",
                    label.frame,
                    label.converged_fraction * 100.0,
                    label.outlier_fraction.unwrap_or(f64::NAN) * 100.0
                ));
                frames.push(serde_json::json!({
                    "frame": label.frame,
                    "covariance": rows(&label.covariance),
                    "converged_fraction": label.converged_fraction,
                    "outlier_fraction": label.outlier_fraction,
                    "seconds": t.load + t.map_build + t.normals + t.icp,
                }));
            }
            bar.inc(1);
        }
        bar.finish_and_clear();
        let job = store.get_job(job.id).await?.context("the job vanished")?;
        if shutdown.is_triggered() {
            anyhow::bail!(
                "interrupted: job {} keeps its {} labelled frame(s); its remaining frames are \
                 queued for a server on this database",
                job.id,
                job.done_items
            );
        }
        if job.state == JobState::Failed {
            anyhow::bail!(
                "job {}: {} frame(s) failed: {}",
                job.id,
                job.failed_items,
                job.error.unwrap_or_default()
            );
        }
        if args.json {
            println!(
                "{}",
                serde_json::json!({ "job_id": job.id, "frames": frames })
            );
        } else {
            println!("{}", job.id);
        }
        Ok(())
    })
}
