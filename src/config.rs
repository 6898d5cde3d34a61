//! Server settings, layered: built-in defaults → config file (TOML) → `SCANCOV_*` environment
//! variables → command-line flags. Every key is the same in all three layers: `data_root` in the
//! file is `SCANCOV_DATA_ROOT` in the environment and `--data-root` on the command line.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

/// Everything `scancov serve` can be told. See the README's configuration table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// gRPC listen address; port 0 picks a free port (the bound address is logged).
    pub grpc_addr: SocketAddr,
    /// REST listen address; port 0 picks a free port.
    pub http_addr: SocketAddr,
    /// SQLite database file (created, and migrated, on start).
    pub db: PathBuf,
    /// Job specs name sequences relative to this directory; nothing outside it is read.
    pub data_root: PathBuf,
    /// Model repository `models/<name>/<version>/model.onnx`, for the covariance service.
    pub models: PathBuf,
    /// Work items labelled at once (each already uses every core).
    pub workers: usize,
    /// A work item whose worker stops heartbeating is taken over after this many seconds.
    pub lease_seconds: f64,
    /// Attempts per work item before it fails for good.
    pub max_attempts: u32,
    /// REST requests taking longer are answered 504.
    pub request_timeout_seconds: f64,
    /// Model name used by requests that name none.
    pub default_model: String,
    /// How often the model repository is checked for new or changed files.
    pub model_poll_ms: u64,
    /// ONNX Runtime sessions per model version, each on its own inference thread.
    pub inference_sessions: usize,
    /// ONNX Runtime intra-op threads per session; 0 = one per core.
    pub intra_op_threads: usize,
    /// Most scans run in one batch.
    pub max_batch: usize,
    /// Longest a non-full batch waits for more scans (ms).
    pub max_batch_delay_ms: f64,
    /// Predictions admitted at once (preprocessing, queued, running); more → RESOURCE_EXHAUSTED.
    pub queue_capacity: usize,
    /// Largest gRPC message accepted (bytes).
    pub max_message_bytes: usize,
    /// ONNX Runtime library file; empty = `$ORT_DYLIB_PATH`, then `.ort/` (`make onnxruntime`).
    pub onnxruntime: PathBuf,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            grpc_addr: "127.0.0.1:50051".parse().expect("valid"),
            http_addr: "127.0.0.1:8080".parse().expect("valid"),
            db: "scancov.db".into(),
            data_root: "data".into(),
            models: "models".into(),
            workers: 1,
            lease_seconds: 30.0,
            max_attempts: 3,
            request_timeout_seconds: 30.0,
            default_model: "localization".into(),
            model_poll_ms: 1000,
            inference_sessions: 1,
            intra_op_threads: 0,
            max_batch: 8,
            max_batch_delay_ms: 0.5,
            queue_capacity: 256,
            max_message_bytes: 16 << 20,
            onnxruntime: PathBuf::new(),
        }
    }
}

/// Keys, in the order the README lists them.
pub const KEYS: [&str; 18] = [
    "grpc_addr",
    "http_addr",
    "db",
    "data_root",
    "models",
    "workers",
    "lease_seconds",
    "max_attempts",
    "request_timeout_seconds",
    "default_model",
    "model_poll_ms",
    "inference_sessions",
    "intra_op_threads",
    "max_batch",
    "max_batch_delay_ms",
    "queue_capacity",
    "max_message_bytes",
    "onnxruntime",
];

fn parse<T: std::str::FromStr>(key: &str, value: &str) -> Result<T, String>
where
    T::Err: std::fmt::Display,
{
    value.parse().map_err(|e| format!("{key} = `{value}`: {e}"))
}

impl Settings {
    /// Sets one key from text (an environment variable or a flag).
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), String> {
        match key {
            "grpc_addr" => self.grpc_addr = parse(key, value)?,
            "http_addr" => self.http_addr = parse(key, value)?,
            "db" => self.db = value.into(),
            "data_root" => self.data_root = value.into(),
            "models" => self.models = value.into(),
            "workers" => self.workers = parse(key, value)?,
            "lease_seconds" => self.lease_seconds = parse(key, value)?,
            "max_attempts" => self.max_attempts = parse(key, value)?,
            "request_timeout_seconds" => self.request_timeout_seconds = parse(key, value)?,
            "default_model" => self.default_model = value.into(),
            "model_poll_ms" => self.model_poll_ms = parse(key, value)?,
            "inference_sessions" => self.inference_sessions = parse(key, value)?,
            "intra_op_threads" => self.intra_op_threads = parse(key, value)?,
            "max_batch" => self.max_batch = parse(key, value)?,
            "max_batch_delay_ms" => self.max_batch_delay_ms = parse(key, value)?,
            "queue_capacity" => self.queue_capacity = parse(key, value)?,
            "max_message_bytes" => self.max_message_bytes = parse(key, value)?,
            "onnxruntime" => self.onnxruntime = value.into(),
            _ => return Err(format!("unknown setting `{key}`")),
        }
        Ok(())
    }

    /// Defaults, then `file` (if any), then the `SCANCOV_<KEY>` variables of `env`, then `flags`.
    pub fn load(
        file: Option<&Path>,
        env: impl IntoIterator<Item = (String, String)>,
        flags: &[(&str, String)],
    ) -> Result<Settings, String> {
        let mut settings = match file {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .map_err(|e| format!("config file {}: {e}", path.display()))?;
                toml::from_str(&text).map_err(|e| format!("config file {}: {e}", path.display()))?
            }
            None => Settings::default(),
        };
        for (name, value) in env {
            let Some(key) = name.strip_prefix("SCANCOV_") else {
                continue;
            };
            let key = key.to_ascii_lowercase();
            if KEYS.contains(&key.as_str()) {
                settings
                    .set(&key, &value)
                    .map_err(|e| format!("environment {name}: {e}"))?;
            }
        }
        for (key, value) in flags {
            settings
                .set(key, value)
                .map_err(|e| format!("flag --{}: {e}", key.replace('_', "-")))?;
        }
        settings.validate()?;
        Ok(settings)
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.workers == 0 {
            return Err("workers must be ≥ 1".into());
        }
        if self.max_attempts == 0 {
            return Err("max_attempts must be ≥ 1".into());
        }
        for (key, v) in [
            ("inference_sessions", self.inference_sessions),
            ("max_batch", self.max_batch),
            ("queue_capacity", self.queue_capacity),
            ("max_message_bytes", self.max_message_bytes),
            ("model_poll_ms", self.model_poll_ms as usize),
        ] {
            if v == 0 {
                return Err(format!("{key} must be ≥ 1"));
            }
        }
        if self.default_model.is_empty() {
            return Err("default_model must not be empty".into());
        }
        let d = self.max_batch_delay_ms;
        if !(d.is_finite() && d >= 0.0) {
            return Err(format!(
                "max_batch_delay_ms must be finite and ≥ 0, got {d}"
            ));
        }
        for (key, v) in [
            ("lease_seconds", self.lease_seconds),
            ("request_timeout_seconds", self.request_timeout_seconds),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{key} must be finite and > 0, got {v}"));
            }
        }
        Ok(())
    }

    pub fn lease(&self) -> Duration {
        Duration::from_secs_f64(self.lease_seconds)
    }

    pub fn request_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.request_timeout_seconds)
    }

    /// The repository's loading and batching settings.
    pub fn repository(&self) -> crate::model::repository::RepositoryConfig {
        crate::model::repository::RepositoryConfig {
            root: self.models.clone(),
            default_model: self.default_model.clone(),
            poll: Duration::from_millis(self.model_poll_ms),
            sessions: crate::model::onnx::SessionOptions {
                sessions: self.inference_sessions,
                intra_op_threads: self.intra_op_threads,
            },
            batch: crate::model::batcher::BatchConfig {
                max_batch: self.max_batch,
                max_delay: Duration::from_secs_f64(self.max_batch_delay_ms / 1e3),
            },
        }
    }

    /// The `onnxruntime` setting, `None` when empty.
    pub fn onnxruntime_library(&self) -> Option<&Path> {
        (!self.onnxruntime.as_os_str().is_empty()).then_some(self.onnxruntime.as_path())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layers_apply_in_order_and_name_the_culprit() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("scancov.toml");
        std::fs::write(
            &file,
            "db = \"from-file.db\"\nworkers = 2\nlease_seconds = 5.0\n",
        )
        .unwrap();
        let env = vec![
            ("SCANCOV_WORKERS".to_string(), "3".to_string()),
            ("SCANCOV_REAL_DATA".to_string(), "/ignored".to_string()),
            ("PATH".to_string(), "/bin".to_string()),
        ];
        let flags = [
            ("workers", "4".to_string()),
            ("grpc_addr", "127.0.0.1:0".to_string()),
        ];
        let s = Settings::load(Some(&file), env.clone(), &flags).unwrap();
        assert_eq!(s.db, PathBuf::from("from-file.db"));
        assert_eq!(s.workers, 4);
        assert_eq!(s.lease_seconds, 5.0);
        assert_eq!(s.grpc_addr.port(), 0);
        assert_eq!(s.http_addr, Settings::default().http_addr);
        let s = Settings::load(Some(&file), env, &[]).unwrap();
        assert_eq!(s.workers, 3);

        std::fs::write(&file, "wokers = 2\n").unwrap();
        let e = Settings::load(Some(&file), vec![], &[]).unwrap_err();
        assert!(e.contains("wokers"), "{e}");
        let env = vec![("SCANCOV_GRPC_ADDR".to_string(), "nowhere".to_string())];
        let e = Settings::load(None, env, &[]).unwrap_err();
        assert!(e.contains("SCANCOV_GRPC_ADDR"), "{e}");
        let e = Settings::load(None, vec![], &[("workers", "0".into())]).unwrap_err();
        assert!(e.contains("workers"), "{e}");
    }
}
