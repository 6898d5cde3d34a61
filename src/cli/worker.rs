//! `scancov worker`: a process with no API that claims and runs the queue's labelling and
//! evaluation items (issue 17), beside any number of `scancov serve` nodes on the same database.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use tokio::sync::Notify;

use scancov::jobs::queue::InFlight;
use scancov::jobs::worker::{
    Executor, WorkerConfig, WorkerPool, host_identity, release_dead_local_leases,
};
use scancov::shutdown::Shutdown;
use scancov::store::{Store, redact_url};

#[derive(Args, Debug)]
pub struct WorkerArgs {
    /// The queue's database: a postgres:// URL shared with the API nodes (or a SQLite file on
    /// this host)
    #[arg(long, value_name = "URL|FILE")]
    db: PathBuf,
    /// Where this host mounts the data root: a job's sequence is read from DIR/<sequence>
    /// (default: the directory the API node resolved, which must then exist here)
    #[arg(long, value_name = "DIR")]
    data_root: Option<PathBuf>,
    /// Where this host keeps the model repository an evaluation's pinned model is read from
    /// (its sha256 is checked; default: the API node's path)
    #[arg(long, value_name = "DIR")]
    models: Option<PathBuf>,
    /// Items worked on at once (each labelling item already uses every core)
    #[arg(long, default_value_t = 1)]
    workers: usize,
    /// An item this process stops heartbeating (every lease/3) is taken over by another worker
    /// after this many seconds
    #[arg(long, default_value_t = 30.0)]
    lease_seconds: f64,
    /// Attempts per item before it fails for good
    #[arg(long, default_value_t = 3)]
    max_attempts: u32,
    /// Threads for the items' parallel work (0: one per core)
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

pub fn run(args: WorkerArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.workers >= 1, "--workers must be at least 1");
    anyhow::ensure!(
        args.lease_seconds.is_finite() && (0.1..=86_400.0).contains(&args.lease_seconds),
        "--lease-seconds must be in 0.1..=86400"
    );
    anyhow::ensure!(args.max_attempts >= 1, "--max-attempts must be at least 1");
    rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build_global()
        .context("starting the worker threads")?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let store = Store::open(&args.db).await?;
        let rescued = release_dead_local_leases(&store).await?;
        if rescued > 0 {
            tracing::info!(
                rescued,
                "handed back work items of a crashed process on this host"
            );
        }
        let shutdown = Shutdown::new();
        shutdown.on_signals();
        let config = WorkerConfig {
            workers: args.workers,
            lease: Duration::from_secs_f64(args.lease_seconds),
            max_attempts: args.max_attempts,
            executor: Executor::relocated(absolute(args.data_root)?, absolute(args.models)?),
            ..WorkerConfig::default()
        };
        let pool = WorkerPool::start(
            store.clone(),
            config,
            InFlight::default(),
            Arc::new(Notify::new()),
            shutdown.clone(),
        );
        let db = redact_url(&args.db.to_string_lossy());
        tracing::info!(workers = args.workers, db = %db, host = %host_identity(), "worker started");
        println!("scancov worker workers={} db={db}", args.workers);
        shutdown.wait().await;
        // Running items are handed back to the queue, not counted as attempts.
        pool.join().await;
        store.close().await;
        tracing::info!("worker stopped");
        Ok(())
    })
}

/// A root as an absolute path (specs are resolved against it from any working directory).
fn absolute(dir: Option<PathBuf>) -> anyhow::Result<Option<PathBuf>> {
    dir.map(|d| std::path::absolute(&d).with_context(|| format!("{}", d.display())))
        .transpose()
}
