//! `scancov export`: labels of one or more jobs plus their preprocessed scans → the training
//! dataset directory of DESIGN §5.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use scancov::cloud::preprocess::{Preprocess, Sampling};
use scancov::dataset::export::{ExportRow, FORMAT_VERSION, export};
use scancov::jobs::queue::parse_spec;
use scancov::jobs::spec::JobSpec;
use scancov::labelling::LabelSpec;
use scancov::store::Store;

/// Arguments of `scancov export`.
#[derive(Args, Debug)]
pub struct ExportArgs {
    /// Database holding the labels: a SQLite file or a postgres:// URL
    #[arg(long, value_name = "FILE|URL")]
    db: PathBuf,
    /// Labelling job to export (repeat to gather several sequences or scenarios)
    #[arg(long = "job", value_name = "ID", required = true)]
    jobs: Vec<i64>,
    /// Output directory; must not exist or be empty
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Points per scan (N of the model input)
    #[arg(long, value_name = "N")]
    num_points: usize,
    /// Voxel size before sampling (m; 0 keeps every point)
    #[arg(long, value_name = "M")]
    voxel: f64,
    /// Points farther from the sensor are dropped (m)
    #[arg(long, value_name = "M")]
    max_range: f64,
    /// How N points are chosen: `fps` (farthest point, selection order kept) or `random`
    #[arg(long)]
    sampling: Sampling,
    /// Seed of `random` sampling
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

pub fn run(args: ExportArgs) -> anyhow::Result<()> {
    let preprocess = Preprocess {
        num_points: args.num_points,
        voxel_size: args.voxel,
        max_range: args.max_range,
        sampling: args.sampling,
        seed: args.seed,
    };
    preprocess.validate().map_err(anyhow::Error::msg)?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let rows = runtime.block_on(async {
        let store = Store::open(&args.db).await?;
        let mut rows = Vec::new();
        for &id in &args.jobs {
            let job = store
                .get_job(id)
                .await?
                .with_context(|| format!("no job with id {id}"))?;
            let JobSpec::Labelling(spec) = parse_spec(&job)? else {
                anyhow::bail!("job {} is not a labelling job (kind {})", job.id, job.kind);
            };
            let labels = store.job_labels(id).await?;
            anyhow::ensure!(
                !labels.is_empty(),
                "job {id} has no labels ({} job)",
                job.state
            );
            for label in labels {
                let label_spec: LabelSpec = serde_json::from_str(&label.label_spec)
                    .with_context(|| format!("job {id} frame {}: label spec", label.frame))?;
                let frame = label.frame;
                let old = |what: &str| {
                    anyhow::anyhow!(
                        "job {id} frame {frame}: the label has no {what}: it was made before \
                         scancov stored them (dataset format {FORMAT_VERSION} needs them); \
                         relabel the job with this scancov"
                    )
                };
                let inliers: Vec<bool> = label
                    .stats
                    .runs
                    .iter()
                    .map(|r| r.inlier)
                    .collect::<Option<_>>()
                    .ok_or_else(|| old("per-sample inlier flags"))?;
                let self_hessian_covariance = label
                    .self_hessian_covariance
                    .ok_or_else(|| old("self_hessian_covariance"))?;
                rows.push(ExportRow {
                    job_id: id,
                    sequence: spec.sequence.clone(),
                    sequence_dir: spec.sequence_dir.clone(),
                    scenario: label_spec.scenario,
                    frame: label.frame as usize,
                    covariance: label.covariance,
                    hessian_covariance: label.hessian_covariance,
                    samples: label.samples,
                    inliers,
                    self_hessian_covariance,
                    label_spec,
                });
            }
        }
        anyhow::Ok(rows)
    })?;
    let bar = ProgressBar::new(rows.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} rows {pos}/{len} [{elapsed_precise} / eta {eta}]")
            .expect("valid template"),
    );
    let summary = export(&rows, &preprocess, &args.out, &|done, _| {
        bar.set_position(done as u64)
    })?;
    bar.finish_and_clear();
    println!(
        "{} rows ({} train, {} test, {} val) → {}",
        summary.rows,
        summary.train,
        summary.test,
        summary.val,
        summary.out.display()
    );
    Ok(())
}
