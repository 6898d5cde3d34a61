//! The model repository `<root>/<name>/<version>/model.onnx` (version = integer; DESIGN §5) and
//! its hot reload.
//!
//! [`Repository::poll`] (run every `poll` interval by [`Repository::watch`]) lists the files and,
//! per model name, walks the versions from the highest down: the first one that loads, follows the
//! contract and passes the probe becomes the serving version, swapped in atomically (arc-swap).
//! Requests already holding the old version finish on it; it is dropped with its last request.
//! Rules:
//! - **Half-written files are not loaded.** A file is loaded once its size and modification time
//!   were the same at two polls in a row, or its modification time is older than [`SETTLE`]
//!   (the first poll, at start, loads what is there: a file still being written then fails, and
//!   is tried again once it changes). The
//!   bytes are read once, hashed (sha256) and loaded from memory; if the file changed while being
//!   read, the attempt is dropped and retried at the next poll. Writing to a temporary name and
//!   renaming it into place is still the recommended way to publish a model.
//! - **Failures are remembered, not retried,** until the file changes: a version that fails to
//!   load, breaks the contract or fails the probe is marked `failed` with the error, and the
//!   previous version keeps serving. Nothing lower than the serving version is loaded.
//! - **A removed file does not stop the version in memory**; its state says `file_present: false`.
//! - The probe: a synthetic scan (points on the walls of a 16 × 10 × 3 m box around the sensor,
//!   shrunk to fit `max_range`), preprocessed as the metadata says and run as a batch of two; both
//!   answers must be valid covariances and agree to 1e-4 relative.
//! - [`Repository::reload`] reloads a name now, including its serving version, skipping the
//!   settle wait.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime};

use arc_swap::ArcSwapOption;
use nalgebra::Point3;
use ort::environment::Environment;
use serde::Serialize;

use super::batcher::{BatchConfig, Batcher, CounterSnapshot};
use super::onnx::{self, ModelError, ModelInfo, SessionOptions};
use crate::cloud::PointCloud;
use crate::icp::ScanAnalysis;

/// A file whose modification time is older than this is taken as completely written.
pub const SETTLE: Duration = Duration::from_secs(2);

/// The file name inside a version directory.
pub const MODEL_FILE: &str = "model.onnx";

/// How the repository loads and serves models.
#[derive(Debug, Clone)]
pub struct RepositoryConfig {
    pub root: PathBuf,
    /// The name requests without a model name get; listed even before it has a file.
    pub default_model: String,
    pub poll: Duration,
    pub sessions: SessionOptions,
    pub batch: BatchConfig,
}

/// A serving model version: what it is and the batcher in front of its sessions.
pub struct Served {
    pub info: ModelInfo,
    pub batcher: Batcher,
    /// Unix milliseconds.
    pub loaded_at_ms: i64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum VersionState {
    /// Seen, waiting for the file to settle (or for a higher version's outcome).
    Pending,
    /// Loaded, probed, answering requests.
    Serving,
    /// Healthy but not serving: a higher version serves (or it served before and was replaced).
    Standby,
    /// Failed to load, breaks the contract, or failed the probe: see `error`.
    Failed,
}

impl VersionState {
    pub fn as_str(self) -> &'static str {
        match self {
            VersionState::Pending => "pending",
            VersionState::Serving => "serving",
            VersionState::Standby => "standby",
            VersionState::Failed => "failed",
        }
    }
}

/// One version as the API reports it.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct VersionStatus {
    pub version: u64,
    pub state: VersionState,
    #[schema(value_type = String)]
    pub path: PathBuf,
    pub file_present: bool,
    pub sha256: Option<String>,
    pub error: Option<String>,
    /// When it was last loaded (Unix ms).
    pub loaded_at_ms: Option<i64>,
}

/// One model name as the API reports it.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ModelStatus {
    pub name: String,
    /// A version is serving.
    pub ready: bool,
    pub serving_version: Option<u64>,
    /// The serving version's description (metadata, sha256, …).
    pub serving: Option<ModelInfo>,
    /// The serving version's request counters.
    pub counters: Option<CounterSnapshot>,
    pub versions: Vec<VersionStatus>,
    /// Why it is not ready, when it is not.
    pub message: Option<String>,
}

/// Why a name cannot answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LookupError {
    #[error("unknown model `{name}` (models in the repository: {})", list(known))]
    Unknown { name: String, known: Vec<String> },
    #[error("model `{name}` is not ready: {reason}")]
    NotReady { name: String, reason: String },
}

fn list(names: &[String]) -> String {
    if names.is_empty() {
        "none".into()
    } else {
        names.join(", ")
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Fingerprint {
    len: u64,
    modified: SystemTime,
}

fn fingerprint(path: &Path) -> Option<Fingerprint> {
    let meta = std::fs::metadata(path).ok()?;
    meta.is_file().then(|| Fingerprint {
        len: meta.len(),
        modified: meta.modified().unwrap_or(SystemTime::UNIX_EPOCH),
    })
}

#[derive(Debug, Clone)]
struct Record {
    status: VersionStatus,
    seen: Option<Fingerprint>,
    /// `seen` was the same at the previous poll.
    unchanged: bool,
    /// The fingerprint of the last load attempt (success or failure).
    attempted: Option<Fingerprint>,
}

#[derive(Default)]
struct Entry {
    serving: ArcSwapOption<Served>,
    versions: Mutex<BTreeMap<u64, Record>>,
    /// Unloaded through the API: polls leave it unloaded until a reload (an explicit load).
    unloaded: AtomicBool,
}

/// The repository, its loaded versions and their states.
pub struct Repository {
    config: RepositoryConfig,
    env: &'static Environment,
    entries: Mutex<BTreeMap<String, Arc<Entry>>>,
    /// Serialises polls and reloads (loading happens under it, reading state never waits on it).
    load_lock: Mutex<()>,
    /// The first poll has run.
    polled: AtomicBool,
}

use crate::time::now_ms;

/// Why an unloaded model does not answer.
const UNLOADED: &str = "it was unloaded through the repository API (load or reload it to serve \
                        again)";

/// `<root>/<name>/<version>/model.onnx` files: hidden names and non-integer versions are skipped.
pub(crate) fn scan(root: &Path) -> BTreeMap<String, BTreeMap<u64, PathBuf>> {
    let mut out = BTreeMap::new();
    let Ok(names) = std::fs::read_dir(root) else {
        return out;
    };
    for name in names.flatten() {
        let Ok(name_str) = name.file_name().into_string() else {
            continue;
        };
        if name_str.starts_with('.') || !name.path().is_dir() {
            continue;
        }
        let mut versions = BTreeMap::new();
        if let Ok(dirs) = std::fs::read_dir(name.path()) {
            for v in dirs.flatten() {
                let Some(version) = v.file_name().to_str().and_then(|s| s.parse::<u64>().ok())
                else {
                    continue;
                };
                let file = v.path().join(MODEL_FILE);
                if file.is_file() {
                    versions.insert(version, file);
                }
            }
        }
        out.insert(name_str, versions);
    }
    out
}

impl Repository {
    /// An empty repository; call [`Repository::poll`] (or [`Repository::watch`]) to load.
    pub fn new(config: RepositoryConfig, env: &'static Environment) -> Repository {
        Repository {
            config,
            env,
            entries: Mutex::new(BTreeMap::new()),
            load_lock: Mutex::new(()),
            polled: AtomicBool::new(false),
        }
    }

    /// One pass over the repository (see the module documentation). Blocks while loading.
    pub fn poll(&self) {
        let _guard = self.load_lock.lock().expect("load lock");
        let found = scan(&self.config.root);
        let mut names: BTreeSet<String> = found.keys().cloned().collect();
        names.extend(self.entries.lock().expect("entries").keys().cloned());
        names.insert(self.config.default_model.clone());
        let empty = BTreeMap::new();
        let initial = !self.polled.swap(true, Ordering::AcqRel);
        for name in names {
            self.sync(&name, found.get(&name).unwrap_or(&empty), initial);
        }
    }

    /// Reloads `name` (empty → the default model) now: its highest version that loads, the
    /// serving one included.
    pub fn reload(&self, name: &str) -> Result<ModelStatus, LookupError> {
        let name = self.resolve(name);
        let _guard = self.load_lock.lock().expect("load lock");
        let found = scan(&self.config.root);
        let known = self.entries.lock().expect("entries").contains_key(name);
        let Some(files) = found.get(name) else {
            if known || name == self.config.default_model {
                self.sync_forced(name, &BTreeMap::new());
                return self.status(name);
            }
            return Err(self.unknown(name));
        };
        self.sync_forced(name, files);
        self.status(name)
    }

    /// Stops serving `name` (empty → the default model): requests for it answer UNAVAILABLE, and
    /// polls leave it unloaded, until [`Repository::reload`] loads it again. Requests already
    /// holding the serving version finish on it.
    pub fn unload(&self, name: &str) -> Result<ModelStatus, LookupError> {
        let name = self.resolve(name);
        let _guard = self.load_lock.lock().expect("load lock");
        let entry = self.entries.lock().expect("entries").get(name).cloned();
        let Some(entry) = entry else {
            if name == self.config.default_model {
                return self.status(name);
            }
            return Err(self.unknown(name));
        };
        entry.unloaded.store(true, Ordering::Release);
        if let Some(served) = entry.serving.swap(None) {
            tracing::info!(
                model = name,
                version = served.info.version,
                "model unloaded"
            );
        }
        for rec in entry.versions.lock().expect("versions").values_mut() {
            if rec.status.state == VersionState::Serving {
                rec.status.state = VersionState::Standby;
            }
        }
        self.status(name)
    }

    fn entry(&self, name: &str) -> Arc<Entry> {
        self.entries
            .lock()
            .expect("entries")
            .entry(name.to_string())
            .or_default()
            .clone()
    }

    fn sync_forced(&self, name: &str, files: &BTreeMap<u64, PathBuf>) {
        self.sync_with(name, files, true, true);
    }

    /// `initial`: every file counts as settled.
    fn sync(&self, name: &str, files: &BTreeMap<u64, PathBuf>, initial: bool) {
        self.sync_with(name, files, initial, false);
    }

    fn sync_with(&self, name: &str, files: &BTreeMap<u64, PathBuf>, initial: bool, force: bool) {
        let entry = self.entry(name);
        if force {
            entry.unloaded.store(false, Ordering::Release);
        } else if entry.unloaded.load(Ordering::Acquire) {
            return;
        }
        let serving_version = entry.serving.load().as_ref().map(|s| s.info.version);
        // Update what is on disk, then decide what to load (without holding the lock).
        let order: Vec<(u64, PathBuf, Fingerprint, bool)> = {
            let mut versions = entry.versions.lock().expect("versions");
            for (&version, path) in files {
                let fp = fingerprint(path);
                let rec = versions.entry(version).or_insert_with(|| Record {
                    status: VersionStatus {
                        version,
                        state: VersionState::Pending,
                        path: path.clone(),
                        file_present: true,
                        sha256: None,
                        error: None,
                        loaded_at_ms: None,
                    },
                    seen: None,
                    unchanged: false,
                    attempted: None,
                });
                rec.unchanged = fp.is_some() && rec.seen == fp;
                rec.seen = fp;
                rec.status.file_present = fp.is_some();
                if rec.attempted.is_some() && rec.attempted != fp && !force {
                    // The file changed since it was tried: try again once it settles.
                    if rec.status.state == VersionState::Failed {
                        rec.status.state = VersionState::Pending;
                    }
                }
            }
            versions.retain(|v, rec| {
                let present = files.contains_key(v);
                if !present {
                    rec.status.file_present = false;
                }
                present || Some(*v) == serving_version
            });
            versions
                .iter()
                .rev()
                .filter_map(|(&v, rec)| {
                    // A vanished file cannot be loaded (its version may still serve from memory).
                    if !rec.status.file_present {
                        return None;
                    }
                    let fp = rec.seen?;
                    let settled = initial
                        || rec.unchanged
                        || SystemTime::now()
                            .duration_since(fp.modified)
                            .is_ok_and(|age| age >= SETTLE);
                    let untried = rec.attempted != Some(fp);
                    Some((
                        v,
                        rec.status.path.clone(),
                        fp,
                        force || (settled && untried),
                    ))
                })
                .collect()
        };
        for (version, path, fp, load) in order {
            // Nothing lower than the serving version is loaded, not even by a reload.
            if serving_version.is_some_and(|s| version < s) {
                break;
            }
            if !load {
                if Some(version) == serving_version {
                    break;
                }
                continue;
            }
            match self.load_version(name, version, &path, fp) {
                Ok(Some(served)) => {
                    let served = Arc::new(served);
                    tracing::info!(model = name, version, sha256 = %served.info.sha256,
                                   "model version serving");
                    self.mark(&entry, version, fp, Ok(&served));
                    entry.serving.store(Some(served));
                    break;
                }
                Ok(None) => continue, // changed while being read: next poll
                Err(e) => {
                    tracing::warn!(model = name, version, error = %e,
                                   "model version failed; the previous version keeps serving");
                    self.mark(&entry, version, fp, Err(e.to_string()));
                }
            }
        }
    }

    fn mark(&self, entry: &Entry, version: u64, fp: Fingerprint, outcome: Result<&Served, String>) {
        let mut versions = entry.versions.lock().expect("versions");
        let Some(rec) = versions.get_mut(&version) else {
            return;
        };
        rec.attempted = Some(fp);
        match outcome {
            Ok(served) => {
                for other in versions.values_mut() {
                    if other.status.state == VersionState::Serving {
                        other.status.state = VersionState::Standby;
                    }
                }
                let rec = versions.get_mut(&version).expect("present");
                rec.status.state = VersionState::Serving;
                rec.status.sha256 = Some(served.info.sha256.clone());
                rec.status.error = None;
                rec.status.loaded_at_ms = Some(served.loaded_at_ms);
            }
            Err(e) => {
                rec.status.state = VersionState::Failed;
                rec.status.error = Some(e);
            }
        }
    }

    /// Reads, loads and probes one file. `Ok(None)`: it changed while being read.
    fn load_version(
        &self,
        name: &str,
        version: u64,
        path: &Path,
        fp: Fingerprint,
    ) -> Result<Option<Served>, ModelError> {
        let bytes = std::fs::read(path).map_err(|e| ModelError::Io {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        if fingerprint(path) != Some(fp) || bytes.len() as u64 != fp.len {
            return Ok(None);
        }
        let loaded = onnx::load(self.env, name, version, path, &bytes, self.config.sessions)?;
        let mut sessions = loaded.sessions;
        probe(&mut sessions[0], &loaded.info).map_err(|message| ModelError::Probe {
            path: path.to_path_buf(),
            message,
        })?;
        let num_points = loaded.info.preprocess.num_points;
        let batcher = Batcher::start(
            &format!("{name}-{version}"),
            sessions,
            num_points,
            loaded.info.floor,
            self.config.batch,
        )
        .map_err(|e| ModelError::Load {
            path: path.to_path_buf(),
            message: format!("starting inference threads: {e}"),
        })?;
        Ok(Some(Served {
            info: loaded.info,
            batcher,
            loaded_at_ms: now_ms(),
        }))
    }

    fn unknown(&self, name: &str) -> LookupError {
        LookupError::Unknown {
            name: name.to_string(),
            known: self.names(),
        }
    }

    /// Every name: the repository's directories and the default name.
    pub fn names(&self) -> Vec<String> {
        let mut names: BTreeSet<String> = self
            .entries
            .lock()
            .expect("entries")
            .keys()
            .cloned()
            .collect();
        names.insert(self.config.default_model.clone());
        names.into_iter().collect()
    }

    /// The version serving `name` (empty → the default model), held for as long as the caller
    /// keeps the `Arc` — a swap never cuts a request short.
    pub fn serving(&self, name: &str) -> Result<Arc<Served>, LookupError> {
        let name = self.resolve(name);
        let entry = self.entries.lock().expect("entries").get(name).cloned();
        let Some(entry) = entry else {
            if name == self.config.default_model {
                return Err(LookupError::NotReady {
                    name: name.into(),
                    reason: self.not_ready_reason(name, &BTreeMap::new()),
                });
            }
            return Err(self.unknown(name));
        };
        if let Some(served) = entry.serving.load_full() {
            return Ok(served);
        }
        if entry.unloaded.load(Ordering::Acquire) {
            return Err(LookupError::NotReady {
                name: name.into(),
                reason: UNLOADED.into(),
            });
        }
        let versions = entry.versions.lock().expect("versions").clone();
        Err(LookupError::NotReady {
            name: name.into(),
            reason: self.not_ready_reason(name, &versions),
        })
    }

    fn not_ready_reason(&self, name: &str, versions: &BTreeMap<u64, Record>) -> String {
        let dir = self.config.root.join(name);
        if versions.is_empty() {
            return format!(
                "no trained model in the repository: {}/<version>/{MODEL_FILE} does not exist \
                 (train one with training/ or copy one there; the server loads it within {} ms)",
                dir.display(),
                self.config.poll.as_millis()
            );
        }
        let failed: Vec<String> = versions
            .values()
            .filter_map(|r| {
                r.status
                    .error
                    .as_ref()
                    .map(|e| format!("version {} failed: {e}", r.status.version))
            })
            .collect();
        if failed.is_empty() {
            "its model file is still being loaded".into()
        } else {
            failed.join("; ")
        }
    }

    fn resolve<'a>(&'a self, name: &'a str) -> &'a str {
        if name.is_empty() {
            &self.config.default_model
        } else {
            name
        }
    }

    /// The state of `name` (empty → the default model) for the API.
    pub fn status(&self, name: &str) -> Result<ModelStatus, LookupError> {
        let name = self.resolve(name);
        let entry = self.entries.lock().expect("entries").get(name).cloned();
        let entry = match entry {
            Some(e) => e,
            None if name == self.config.default_model => Arc::new(Entry::default()),
            None => return Err(self.unknown(name)),
        };
        let served = entry.serving.load_full();
        let records = entry.versions.lock().expect("versions").clone();
        let message = served.is_none().then(|| {
            if entry.unloaded.load(Ordering::Acquire) {
                UNLOADED.to_string()
            } else {
                self.not_ready_reason(name, &records)
            }
        });
        Ok(ModelStatus {
            name: name.to_string(),
            ready: served.is_some(),
            serving_version: served.as_ref().map(|s| s.info.version),
            serving: served.as_ref().map(|s| s.info.clone()),
            counters: served.as_ref().map(|s| s.batcher.counters().snapshot()),
            versions: records.into_values().map(|r| r.status).collect(),
            message,
        })
    }

    /// Every name's state.
    pub fn statuses(&self) -> Vec<ModelStatus> {
        self.names()
            .iter()
            .filter_map(|n| self.status(n).ok())
            .collect()
    }

    /// Polls every `poll` interval on a thread of its own until the returned handle is stopped.
    pub fn watch(self: &Arc<Self>) -> Watcher {
        let stop = Arc::new(AtomicBool::new(false));
        let repo = self.clone();
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name("model-watcher".into())
            .spawn(move || {
                let tick = Duration::from_millis(50).min(repo.config.poll);
                while !flag.load(Ordering::Relaxed) {
                    let mut waited = Duration::ZERO;
                    while waited < repo.config.poll && !flag.load(Ordering::Relaxed) {
                        std::thread::sleep(tick);
                        waited += tick;
                    }
                    if !flag.load(Ordering::Relaxed) {
                        repo.poll();
                    }
                }
            })
            .expect("spawning the model watcher");
        Watcher {
            stop,
            thread: Some(thread),
        }
    }
}

/// Stops the watcher thread when dropped.
pub struct Watcher {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Drop for Watcher {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The probe's synthetic scan: points on the walls, floor and ceiling of a 16 × 10 × 3 m box
/// around the sensor (scaled down to fit `max_range`), deterministic.
pub fn probe_scan(max_range: f64, count: usize) -> PointCloud {
    let scale = (max_range * 0.9 / 9.5).min(1.0) as f32;
    let (hx, hy, z0, z1) = (8.0f32, 5.0f32, -1.5f32, 1.5f32);
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 40) as f32) / ((1u64 << 24) as f32)
    };
    let points = (0..count)
        .map(|i| {
            let (u, v) = (next(), next());
            let p = match i % 6 {
                0 => [-hx + 2.0 * hx * u, hy, z0 + (z1 - z0) * v],
                1 => [-hx + 2.0 * hx * u, -hy, z0 + (z1 - z0) * v],
                2 => [hx, -hy + 2.0 * hy * u, z0 + (z1 - z0) * v],
                3 => [-hx, -hy + 2.0 * hy * u, z0 + (z1 - z0) * v],
                4 => [-hx + 2.0 * hx * u, -hy + 2.0 * hy * v, z0],
                _ => [-hx + 2.0 * hx * u, -hy + 2.0 * hy * v, z1],
            };
            Point3::new(p[0] * scale, p[1] * scale, p[2] * scale)
        })
        .collect();
    PointCloud::new(points)
}

fn probe(session: &mut ort::session::Session, info: &ModelInfo) -> Result<(), String> {
    let n = info.preprocess.num_points;
    let scan = probe_scan(info.preprocess.max_range, (4 * n).max(6000));
    let points = info
        .preprocess
        .apply(&scan)
        .map_err(|e| format!("preprocessing the synthetic scan: {e}"))?;
    let mut flat: Vec<f32> = points.iter().flatten().copied().collect();
    flat.extend_from_within(..);
    let mut priors = Vec::new();
    if info.scan_prior.is_some() {
        let prior = ScanAnalysis::of(&scan).prior_cholesky();
        priors.extend(prior.iter().chain(&prior));
    }
    let out = onnx::infer(session, &flat, &priors, n).map_err(|e| format!("inference: {e}"))?;
    let a = onnx::answer(&out[0], &info.floor)?;
    let b = onnx::answer(&out[1], &info.floor)?;
    let (a, b) = (a.covariance, b.covariance);
    // Batched kernels may round the two rows differently; more than float32 noise is a bug.
    let diff = (a - b).abs().max();
    if diff > 1e-4 * a.abs().max() {
        return Err(format!(
            "two copies of the same scan in one batch gave different outputs (by {diff:e})"
        ));
    }
    Ok(())
}
