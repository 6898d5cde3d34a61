//! Workers: claim a work item with a lease, keep the lease alive while it runs, record the
//! outcome. A killed worker's items are taken over once their lease expires.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::Notify;
use tokio::task::JoinHandle;
use tokio::time::MissedTickBehavior;

use super::queue::{InFlight, parse_spec};
use super::spec::JobSpec;
use crate::cloud::io::sequence::Sequence;
use crate::evaluation::{self, EvaluationError};
use crate::labelling::{LabelError, label_frame};
use crate::shutdown::Shutdown;
use crate::store::events::QueueEvent;
use crate::store::{Backend, Claim, EvaluationRow, ItemResult, LabelRow, Store, now_ms};
use crate::telemetry;

/// How often a running item's progress line is written to its job (when it changed): often
/// enough that an item of about a second still shows its stages to a client polling the job
/// (WatchJob reads it every 200 ms).
const PROGRESS_EVERY: std::time::Duration = std::time::Duration::from_millis(250);

/// How workers run. Defaults: one worker, 30 s leases, 3 attempts, idle poll every 500 ms, items
/// run by [`execute`].
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    /// Items worked on at once in this process (each labelling item already uses every core).
    pub workers: usize,
    /// A claimed item not heartbeated for this long is taken over by another worker.
    pub lease: Duration,
    /// Attempts per item before it fails for good.
    pub max_attempts: u32,
    /// How often an idle worker looks for work (it is also woken by submissions).
    pub poll: Duration,
    /// What runs an item.
    pub executor: Executor,
    /// The rayon pool items run their parallel work on (the server's low-priority batch pool);
    /// `None`: the global pool.
    pub pool: Option<Arc<rayon::ThreadPool>>,
}

impl Default for WorkerConfig {
    fn default() -> Self {
        Self {
            workers: 1,
            lease: Duration::from_secs(30),
            max_attempts: 3,
            poll: Duration::from_millis(500),
            executor: Executor::default(),
            pool: None,
        }
    }
}

impl WorkerConfig {
    fn lease_ms(&self) -> i64 {
        self.lease.as_millis() as i64
    }

    /// How often a running item renews its lease: three times a lease, so one late or failed
    /// beat does not lose it.
    fn heartbeat_every(&self) -> Duration {
        (self.lease / 3).max(Duration::from_millis(10))
    }
}

/// What an item runner is: [`execute`]'s signature (job id, spec, item, cancel flag, progress
/// sink), for any closure that has it.
pub trait ExecuteItem:
    Fn(
        i64,
        &JobSpec,
        i64,
        &AtomicBool,
        &(dyn Fn(String) + Sync),
    ) -> Result<Option<ItemOutput>, ItemError>
    + Send
    + Sync
{
}

impl<F> ExecuteItem for F where
    F: Fn(
            i64,
            &JobSpec,
            i64,
            &AtomicBool,
            &(dyn Fn(String) + Sync),
        ) -> Result<Option<ItemOutput>, ItemError>
        + Send
        + Sync
{
}

/// What runs one work item on a blocking thread: [`execute`] in the server and `scancov label`;
/// the queue tests substitute items of a known duration.
#[derive(Clone)]
pub struct Executor(Arc<dyn ExecuteItem>);

impl Executor {
    pub fn new(run: impl ExecuteItem + 'static) -> Self {
        Executor(Arc::new(run))
    }

    /// [`execute`] with every spec's paths re-rooted ([`JobSpec::relocated`]): for a worker whose
    /// data root or model repository is mounted elsewhere than the API node's.
    pub fn relocated(data_root: Option<PathBuf>, models: Option<PathBuf>) -> Self {
        Executor::new(
            move |job_id,
                  spec: &JobSpec,
                  item,
                  cancel: &AtomicBool,
                  progress: &(dyn Fn(String) + Sync)| {
                let spec = spec
                    .relocated(data_root.as_deref(), models.as_deref())
                    .map_err(ItemError::Relocate)?;
                execute(job_id, &spec, item, cancel, progress)
            },
        )
    }
}

impl Default for Executor {
    fn default() -> Self {
        Executor::new(execute)
    }
}

impl std::fmt::Debug for Executor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Executor")
    }
}

/// Why an item did not produce a result.
#[derive(Debug, thiserror::Error)]
pub enum ItemError {
    /// The cancel flag was raised (job cancelled or deleted, lease lost, shutdown).
    #[error("cancelled")]
    Cancelled,
    /// The spec's paths cannot be re-rooted on this worker ([`JobSpec::relocated`]).
    #[error("{0}")]
    Relocate(String),
    #[error("sequence: {0}")]
    Sequence(#[from] crate::cloud::io::FormatError),
    #[error("frame {0} is negative")]
    NegativeFrame(i64),
    #[error(transparent)]
    Label(LabelError),
    #[error(transparent)]
    Evaluation(EvaluationError),
}

impl ItemError {
    /// Worth another attempt: only what a retry can change (a file that could not be read).
    /// An invalid spec, a frame out of range or an empty map window fail the same way every
    /// time and are not retried.
    pub fn is_retryable(&self) -> bool {
        match self {
            ItemError::Cancelled => false,
            ItemError::Relocate(_) => false,
            ItemError::Sequence(_) => true,
            ItemError::NegativeFrame(_) => false,
            ItemError::Label(e) => match e {
                LabelError::Format(_) => true,
                LabelError::Cancelled
                | LabelError::InvalidSpec(_)
                | LabelError::FrameOutOfRange { .. }
                | LabelError::EmptyWindow { .. }
                | LabelError::ScanUnconstrained { .. }
                | LabelError::Icp { .. } => false,
            },
            ItemError::Evaluation(e) => !e.is_permanent(),
        }
    }
}

impl From<LabelError> for ItemError {
    fn from(e: LabelError) -> Self {
        match e {
            LabelError::Cancelled => ItemError::Cancelled,
            e @ (LabelError::InvalidSpec(_)
            | LabelError::FrameOutOfRange { .. }
            | LabelError::EmptyWindow { .. }
            | LabelError::Format(_)
            | LabelError::ScanUnconstrained { .. }
            | LabelError::Icp { .. }) => ItemError::Label(e),
        }
    }
}

impl From<EvaluationError> for ItemError {
    fn from(e: EvaluationError) -> Self {
        match e {
            EvaluationError::Cancelled => ItemError::Cancelled,
            e @ (EvaluationError::Invalid(_)
            | EvaluationError::Format(_)
            | EvaluationError::Odometry(_)
            | EvaluationError::Model(_)
            | EvaluationError::Filter(_)
            | EvaluationError::Metrics(_)) => ItemError::Evaluation(e),
        }
    }
}

/// What a work item produced.
#[derive(Debug, Clone)]
pub enum ItemOutput {
    Label(Box<LabelRow>),
    Evaluation(Box<EvaluationRow>),
}

impl ItemOutput {
    fn stored(&self) -> ItemResult<'_> {
        match self {
            ItemOutput::Label(row) => ItemResult::Label(row),
            ItemOutput::Evaluation(row) => ItemResult::Evaluation(row),
        }
    }
}

/// Runs one work item to completion on the calling (blocking) thread. `progress` receives what
/// a long item is doing (evaluations); the caller stores the latest line with the job.
pub fn execute(
    job_id: i64,
    spec: &JobSpec,
    item: i64,
    cancel: &AtomicBool,
    progress: &(dyn Fn(String) + Sync),
) -> Result<Option<ItemOutput>, ItemError> {
    match spec {
        JobSpec::Evaluation(job) => {
            let output = evaluation::run(job, cancel, progress)?;
            Ok(Some(ItemOutput::Evaluation(Box::new(EvaluationRow {
                job_id,
                sequence: job.sequence.clone(),
                result: output.result,
                series: output.series,
                created_at: now_ms(),
            }))))
        }
        JobSpec::Labelling(job) => {
            let sequence = Sequence::open(&job.sequence_dir)?;
            let frame = usize::try_from(item).map_err(|_| ItemError::NegativeFrame(item))?;
            let label = label_frame(&sequence, frame, &job.label, cancel)?;
            let label_spec = serde_json::to_string(&job.label).expect("a label spec serialises");
            Ok(Some(ItemOutput::Label(Box::new(LabelRow::from_label(
                job_id,
                &job.sequence,
                job.label.scenario.as_str(),
                &label_spec,
                &label,
            )))))
        }
    }
}

/// The running workers of a server.
pub struct WorkerPool {
    in_flight: InFlight,
    handles: Vec<JoinHandle<()>>,
}

impl WorkerPool {
    /// Starts `config.workers` workers. `wake` is notified on submission so idle workers start
    /// at once; `shutdown` stops them (see [`WorkerPool::join`]). On PostgreSQL one more task
    /// listens for other hosts' events ([`listen`]).
    pub fn start(
        store: Store,
        config: WorkerConfig,
        in_flight: InFlight,
        wake: Arc<Notify>,
        shutdown: Shutdown,
    ) -> Self {
        let mut handles: Vec<JoinHandle<()>> = (0..config.workers)
            .map(|i| {
                let worker = Worker {
                    owner: lease_owner(&format!("w{i}")),
                    store: store.clone(),
                    config: config.clone(),
                    in_flight: in_flight.clone(),
                    wake: wake.clone(),
                    shutdown: shutdown.clone(),
                };
                tokio::spawn(worker.run())
            })
            .collect();
        if config.workers > 0 && store.backend() == Backend::Postgres {
            handles.push(tokio::spawn(listen(
                store,
                in_flight.clone(),
                wake,
                shutdown,
            )));
        }
        WorkerPool { in_flight, handles }
    }

    /// Waits for every worker to exit once the shutdown was triggered: they stop claiming,
    /// in-flight items stop and are handed back to the queue (a later start picks them up).
    pub async fn join(self) {
        self.in_flight.cancel_all();
        for handle in self.handles {
            let _ = handle.await;
        }
    }
}

/// Until shutdown: other hosts' queue events (PostgreSQL `LISTEN`) wake this process's idle
/// workers and raise the cancel flags of a cancelled or deleted job's running items, so a cancel
/// on any API node stops the work here at once rather than at the next refused heartbeat. A lost
/// connection is retried every second; the poll and the heartbeat cover the gap.
async fn listen(store: Store, in_flight: InFlight, wake: Arc<Notify>, shutdown: Shutdown) {
    while !shutdown.is_triggered() {
        let events = tokio::select! {
            events = store.listen() => events,
            _ = shutdown.wait() => return,
        };
        let mut events = match events {
            Ok(Some(events)) => events,
            Ok(None) => return,
            Err(e) => {
                tracing::warn!(error = %e, "listening for queue events failed; retrying in 1 s");
                tokio::select! {
                    _ = tokio::time::sleep(Duration::from_secs(1)) => continue,
                    _ = shutdown.wait() => return,
                }
            }
        };
        loop {
            let event = tokio::select! {
                event = events.next() => event,
                _ = shutdown.wait() => return,
            };
            match event {
                Ok(QueueEvent::Work) => wake.notify_waiters(),
                Ok(QueueEvent::Cancel(job_id)) => in_flight.cancel_job(job_id),
                Err(e) => {
                    tracing::warn!(error = %e, "queue events: connection lost; reconnecting");
                    break;
                }
            }
        }
    }
}

struct Worker {
    owner: String,
    store: Store,
    config: WorkerConfig,
    in_flight: InFlight,
    wake: Arc<Notify>,
    shutdown: Shutdown,
}

impl Worker {
    async fn run(self) {
        while !self.shutdown.is_triggered() {
            let claimed = self
                .store
                .claim(
                    &self.owner,
                    self.config.lease_ms(),
                    self.config.max_attempts as i64,
                    None,
                )
                .await;
            match claimed {
                Ok(Some(claim)) => self.work(claim).await,
                Ok(None) => self.idle().await,
                Err(e) => {
                    tracing::error!(worker = %self.owner, error = %e, "claiming work failed");
                    self.idle().await;
                }
            }
        }
        tracing::debug!(worker = %self.owner, "worker stopped");
    }

    async fn idle(&self) {
        tokio::select! {
            _ = tokio::time::sleep(self.config.poll) => {}
            _ = self.wake.notified() => {}
            _ = self.shutdown.wait() => {}
        }
    }

    async fn work(&self, claim: Claim) {
        let outcome = run_claim(
            &self.store,
            &self.owner,
            &self.config,
            &self.in_flight,
            &claim,
            Some(&self.shutdown),
        )
        .await;
        if let Err(e) = outcome {
            tracing::error!(worker = %self.owner, job = claim.job_id, item = claim.item,
                            error = %e, "recording a work item failed");
        }
    }
}

/// Runs a claimed item on a blocking thread while heartbeating its lease, then records the
/// outcome: label stored and item done, a failed attempt (retried up to the maximum), or — when
/// cancelled by shutdown — the item handed back. Shared by the server's workers and `scancov
/// label`.
pub async fn run_claim(
    store: &Store,
    owner: &str,
    config: &WorkerConfig,
    in_flight: &InFlight,
    claim: &Claim,
    shutdown: Option<&Shutdown>,
) -> Result<Option<ItemOutput>, crate::store::StoreError> {
    let max_attempts = config.max_attempts as i64;
    let job = match store.get_job(claim.job_id).await? {
        Some(job) => job,
        None => return Ok(None), // deleted meanwhile
    };
    let spec = match parse_spec(&job) {
        Ok(spec) => spec,
        Err(e) => {
            store.fail(claim, owner, &e.to_string(), false).await?;
            return Ok(None);
        }
    };
    let kind = job.kind.clone();
    telemetry::work_item(&kind, "leased");
    let guard = in_flight.register(claim.job_id);
    let flag = guard.flag();
    let (job_id, item) = (claim.job_id, claim.item);
    let task_flag = flag.clone();
    let detail: Arc<Mutex<Option<String>>> = Arc::default();
    let task_detail = detail.clone();
    let executor = config.executor.clone();
    let pool = config.pool.clone();
    let mut task = tokio::task::spawn_blocking(move || {
        let progress = |line: String| *task_detail.lock().expect("detail lock") = Some(line);
        let run = || (executor.0)(job_id, &spec, item, &task_flag, &progress);
        match pool {
            Some(pool) => pool.install(run),
            None => run(),
        }
    });
    let mut ticker = tokio::time::interval(PROGRESS_EVERY);
    ticker.set_missed_tick_behavior(MissedTickBehavior::Skip);
    // One interval for the whole item, first beat one period in: a timer made anew inside the
    // loop would restart every time the progress ticker won the select, and never fire.
    let beat = config.heartbeat_every();
    let mut heartbeat = tokio::time::interval_at(tokio::time::Instant::now() + beat, beat);
    heartbeat.set_missed_tick_behavior(MissedTickBehavior::Delay);
    let mut shutting_down = false;
    let result = loop {
        tokio::select! {
            joined = &mut task => break joined,
            _ = ticker.tick() => {
                let line = detail.lock().expect("detail lock").take();
                if let Some(line) = line
                    && let Err(e) = store.set_detail(job_id, &line).await
                {
                    tracing::warn!(error = %e, "storing job progress failed");
                }
            }
            _ = heartbeat.tick() => {
                match store.heartbeat(claim, owner, config.lease_ms()).await {
                    Ok(true) => {}
                    Ok(false) => {
                        tracing::warn!(job = job_id, item, "lease lost (taken over, cancelled \
                                       or deleted): stopping the item");
                        flag.store(true, Ordering::Relaxed);
                    }
                    Err(e) => tracing::warn!(error = %e, "heartbeat failed; retrying"),
                }
            }
            _ = async {
                match shutdown {
                    Some(s) => s.wait().await,
                    None => std::future::pending::<()>().await,
                }
            }, if !shutting_down => {
                shutting_down = true;
                flag.store(true, Ordering::Relaxed);
            }
        }
    };
    drop(guard);
    match result {
        Ok(Ok(output)) => {
            let stored = store
                .complete_with(claim, owner, output.as_ref().map(ItemOutput::stored))
                .await?;
            telemetry::work_item(&kind, if stored { "done" } else { "handed_back" });
            Ok(if stored { output } else { None })
        }
        Ok(Err(ItemError::Cancelled)) => {
            // Cancelled or deleted jobs have no leased items left, so this only hands back work
            // stopped by shutdown or by a lost lease that is still ours.
            store.release(claim, owner).await?;
            telemetry::work_item(&kind, "handed_back");
            Ok(None)
        }
        Ok(Err(error)) => {
            let retry = error.is_retryable() && claim.attempt < max_attempts;
            tracing::warn!(job = job_id, item, %error, attempt = claim.attempt, retry,
                           retryable = error.is_retryable(), "work item failed");
            store.fail(claim, owner, &error.to_string(), retry).await?;
            telemetry::work_item(&kind, if retry { "retried" } else { "failed" });
            Ok(None)
        }
        Err(panic) => {
            let error = format!("worker panicked: {panic}");
            let retry = claim.attempt < max_attempts;
            store.fail(claim, owner, &error, retry).await?;
            telemetry::work_item(&kind, if retry { "retried" } else { "failed" });
            Ok(None)
        }
    }
}

/// The lease owner name of a worker of this process: `HOST/PID/SUFFIX`, HOST being
/// [`host_identity`].
pub fn lease_owner(suffix: &str) -> String {
    format!("{}/{}/{suffix}", host_identity(), std::process::id())
}

/// Hands back at once the items leased by processes of this host that no longer run (a crash or
/// `kill -9` of an earlier server or `scancov label`), rather than waiting for their leases to
/// expire. Their attempt stays counted. Owners of any other host identity — another machine,
/// another container's PID namespace, this machine before a reboot, or a name from before
/// identities (a bare hostname) — are left to their leases: their PIDs mean nothing here.
pub async fn release_dead_local_leases(store: &Store) -> Result<u64, crate::store::StoreError> {
    let host = host_identity();
    let mut released = 0;
    for owner in store.lease_owners().await? {
        let mut parts = owner.split('/');
        let (Some(h), Some(pid)) = (parts.next(), parts.next()) else {
            continue;
        };
        let Ok(pid) = pid.parse::<u32>() else {
            continue;
        };
        let alive = std::path::Path::new(&format!("/proc/{pid}")).exists();
        if h == host && pid != std::process::id() && !alive {
            released += store.release_owner(&owner).await?;
        }
    }
    Ok(released)
}

/// Which processes a PID in a lease owner can be checked against: `HOSTNAME~BOOT~PIDNS`, the
/// kernel's hostname, the first 8 hex digits of this boot's id and the inode of this process's
/// PID namespace. A hostname alone is not enough: two machines, or two containers with the same
/// hostname in different PID namespaces, would each take the other's live PIDs for dead ones.
pub fn host_identity() -> String {
    let read = |path: &str| {
        std::fs::read_to_string(path)
            .ok()
            .map(|s| s.trim().to_string())
    };
    let hostname = read("/proc/sys/kernel/hostname")
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "host".into());
    let boot: String = read("/proc/sys/kernel/random/boot_id")
        .unwrap_or_default()
        .chars()
        .filter(char::is_ascii_hexdigit)
        .take(8)
        .collect();
    // "pid:[4026531836]" → "4026531836"
    let pid_ns: String = std::fs::read_link("/proc/self/ns/pid")
        .map(|l| {
            l.to_string_lossy()
                .chars()
                .filter(char::is_ascii_digit)
                .collect()
        })
        .unwrap_or_default();
    format!("{}~{boot}~{pid_ns}", hostname.replace(['/', '~'], "_"))
}
