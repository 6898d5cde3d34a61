//! Server settings, layered: built-in defaults → config file (TOML) → `SCANCOV_*` environment
//! variables → command-line flags. Every key is the same in all three layers: `data_root` in the
//! file is `SCANCOV_DATA_ROOT` in the environment and `--data-root` on the command line.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::service::limits::Limits;
use serde::{Deserialize, Serialize};

/// Everything `scancov serve` can be told. See the README's configuration table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// gRPC listen address; port 0 picks a free port (the bound address is logged).
    pub grpc_addr: SocketAddr,
    /// REST (and the web dashboard at `/`) listen address; port 0 picks a free port.
    pub http_addr: SocketAddr,
    /// SQLite database file (created, and migrated, on start).
    pub db: PathBuf,
    /// Job specs name sequences relative to this directory; nothing outside it is read.
    pub data_root: PathBuf,
    /// Model repository `models/<name>/<version>/model.onnx`, for the covariance service.
    pub models: PathBuf,
    /// Work items labelled at once (each already uses every core); 0 runs none (an API-only
    /// server: jobs wait for one with workers).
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
    /// API key file (`sha256:<hex> <role> <name>` a line, `crate::auth`); empty = no keys, which
    /// is allowed on loopback addresses only.
    pub api_keys: PathBuf,
    /// PEM certificate chain and private key: both transports serve TLS; empty = plaintext.
    pub tls_cert: PathBuf,
    pub tls_key: PathBuf,
    /// PEM CA certificates: clients must present a certificate signed by one (mutual TLS).
    pub tls_client_ca: PathBuf,
    /// How log lines are written to stderr.
    pub log_format: LogFormat,
    /// Jobs one API key may have queued or running at once; 0 = no limit.
    pub max_jobs_per_key: usize,
    /// What one request may ask for ([`Limits`]): Monte Carlo samples per label, frames per
    /// labelling job, translation σ (m), evaluation map frames.
    pub max_samples: usize,
    pub max_frames_per_job: usize,
    pub max_sigma_translation: f64,
    pub max_map_frames: usize,
}

/// `text`: human-readable `key=value` lines; `json`: one JSON object a line, with the spans
/// (the request's `request_id`) of each event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    Text,
    Json,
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
            api_keys: PathBuf::new(),
            tls_cert: PathBuf::new(),
            tls_key: PathBuf::new(),
            tls_client_ca: PathBuf::new(),
            log_format: LogFormat::Text,
            max_jobs_per_key: 16,
            max_samples: Limits::default().samples,
            max_frames_per_job: Limits::default().frames_per_job,
            max_sigma_translation: Limits::default().sigma_translation,
            max_map_frames: Limits::default().map_frames,
        }
    }
}

/// How a setting is written as text (an environment variable or a flag).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TextKind {
    /// Taken as written (addresses, paths, names).
    Text,
    /// An integer or a decimal number.
    Number,
}

/// One setting: every layer names it by `key` (TOML key, `SCANCOV_<KEY>`, `--flag`). Its
/// default is [`Settings::default`]'s; `scancov serve --help` shows `help` and that default.
#[derive(Debug, Clone, Copy)]
pub struct Setting {
    pub key: &'static str,
    /// `key` with dashes (clap needs it spelled out; a test checks it).
    pub flag: &'static str,
    pub value_name: &'static str,
    pub kind: TextKind,
    pub help: &'static str,
}

impl Setting {
    /// The environment variable that sets it.
    pub fn env(&self) -> String {
        format!("SCANCOV_{}", self.key.to_ascii_uppercase())
    }

    /// `text` as the TOML value the file layer would hold.
    fn value(&self, text: &str) -> toml::Value {
        match self.kind {
            TextKind::Text => toml::Value::String(text.into()),
            TextKind::Number => text
                .parse::<i64>()
                .map(toml::Value::Integer)
                .or_else(|_| text.parse::<f64>().map(toml::Value::Float))
                .unwrap_or_else(|_| toml::Value::String(text.into())),
        }
    }
}

const fn setting(
    key: &'static str,
    flag: &'static str,
    value_name: &'static str,
    kind: TextKind,
    help: &'static str,
) -> Setting {
    Setting {
        key,
        flag,
        value_name,
        kind,
        help,
    }
}

use TextKind::{Number, Text};

/// Every setting, once, in the order `--help` and the README list them.
pub const SETTINGS: [Setting; 28] = [
    setting(
        "grpc_addr",
        "grpc-addr",
        "ADDR",
        Text,
        "gRPC listen address; port 0 picks a free port",
    ),
    setting(
        "http_addr",
        "http-addr",
        "ADDR",
        Text,
        "REST (and the web dashboard at /) listen address; port 0 picks a free port",
    ),
    setting(
        "db",
        "db",
        "FILE|URL",
        Text,
        "SQLite file, or a postgres:// URL (one queue for many hosts); created or migrated on start",
    ),
    setting(
        "data_root",
        "data-root",
        "DIR",
        Text,
        "Job specs name sequences relative to this directory; paths outside it are refused",
    ),
    setting(
        "models",
        "models",
        "DIR",
        Text,
        "Model repository, models/<name>/<version>/model.onnx",
    ),
    setting(
        "workers",
        "workers",
        "N",
        Number,
        "Work items labelled at once; each already uses every core",
    ),
    setting(
        "lease_seconds",
        "lease-seconds",
        "S",
        Number,
        "Seconds after which a silent worker's items are taken over (heartbeat every third)",
    ),
    setting(
        "max_attempts",
        "max-attempts",
        "N",
        Number,
        "Attempts per work item before it fails for good",
    ),
    setting(
        "request_timeout_seconds",
        "request-timeout-seconds",
        "S",
        Number,
        "Seconds before a REST request is answered 504",
    ),
    setting(
        "default_model",
        "default-model",
        "NAME",
        Text,
        "Model for requests that name none",
    ),
    setting(
        "model_poll_ms",
        "model-poll-ms",
        "MS",
        Number,
        "How often the model repository is checked for new files, ms",
    ),
    setting(
        "inference_sessions",
        "inference-sessions",
        "N",
        Number,
        "ONNX Runtime sessions per model version, one inference thread each",
    ),
    setting(
        "intra_op_threads",
        "intra-op-threads",
        "N",
        Number,
        "ONNX Runtime intra-op threads per session; 0 = one per core",
    ),
    setting(
        "max_batch",
        "max-batch",
        "N",
        Number,
        "Most scans run in one batch",
    ),
    setting(
        "max_batch_delay_ms",
        "max-batch-delay-ms",
        "MS",
        Number,
        "Longest a non-full batch waits for more scans, ms",
    ),
    setting(
        "queue_capacity",
        "queue-capacity",
        "N",
        Number,
        "Predictions admitted at once; more are answered RESOURCE_EXHAUSTED",
    ),
    setting(
        "max_message_bytes",
        "max-message-bytes",
        "BYTES",
        Number,
        "Largest gRPC message accepted or sent, bytes",
    ),
    setting(
        "onnxruntime",
        "onnxruntime",
        "FILE",
        Text,
        "ONNX Runtime library; empty = $ORT_DYLIB_PATH, then .ort/ from `make onnxruntime`",
    ),
    setting(
        "api_keys",
        "api-keys",
        "FILE",
        Text,
        "API key file (`scancov keys add`), reloaded on change and SIGHUP; empty = no keys, \
         allowed only when both addresses are loopback",
    ),
    setting(
        "tls_cert",
        "tls-cert",
        "FILE",
        Text,
        "PEM certificate chain: gRPC and REST serve TLS (with tls_key); empty = plaintext",
    ),
    setting(
        "tls_key",
        "tls-key",
        "FILE",
        Text,
        "PEM private key of tls_cert",
    ),
    setting(
        "tls_client_ca",
        "tls-client-ca",
        "FILE",
        Text,
        "PEM CA certificates: clients must present a certificate they signed (mutual TLS)",
    ),
    setting(
        "log_format",
        "log-format",
        "text|json",
        Text,
        "Log lines on stderr: text, or json (one object a line, with the request_id of each call)",
    ),
    setting(
        "max_jobs_per_key",
        "max-jobs-per-key",
        "N",
        Number,
        "Jobs one API key may have queued or running; more are answered RESOURCE_EXHAUSTED; 0 = no limit",
    ),
    setting(
        "max_samples",
        "max-samples",
        "N",
        Number,
        "Monte Carlo samples a labelling job may ask for per frame (at most 1000000)",
    ),
    setting(
        "max_frames_per_job",
        "max-frames-per-job",
        "N",
        Number,
        "Frames one labelling job may cover after its stride (at most 10000000)",
    ),
    setting(
        "max_sigma_translation",
        "max-sigma-translation",
        "M",
        Number,
        "Largest translation sigma (m) a labelling job may ask for (at most 10000)",
    ),
    setting(
        "max_map_frames",
        "max-map-frames",
        "N",
        Number,
        "Previous scans an evaluation's odometry map may hold (at most 500)",
    ),
];

/// The setting named `key`.
pub fn lookup(key: &str) -> Option<&'static Setting> {
    SETTINGS.iter().find(|s| s.key == key)
}

/// The default of `key` as `--help` and the README show it (`empty` for an empty text).
pub fn default_text(key: &str) -> String {
    let defaults = toml::Table::try_from(Settings::default()).expect("the defaults serialise");
    match defaults.get(key) {
        Some(toml::Value::String(s)) if s.is_empty() => "empty".into(),
        Some(toml::Value::String(s)) => s.clone(),
        Some(toml::Value::Float(f)) => format!("{f}"),
        Some(other) => other.to_string(),
        None => panic!("`{key}` has no default: SETTINGS and Settings disagree"),
    }
}

impl Settings {
    /// Defaults, then `file` (if any), then the `SCANCOV_<KEY>` variables of `env`, then `flags`
    /// (by key): the layers are merged into one table, which is deserialised once. An error
    /// names the layer that set the offending key.
    pub fn load(
        file: Option<&Path>,
        env: impl IntoIterator<Item = (String, String)>,
        flags: &[(&str, String)],
    ) -> Result<Settings, String> {
        let text = file
            .map(|path| {
                std::fs::read_to_string(path)
                    .map_err(|e| format!("config file {}: {e}", path.display()))
            })
            .transpose()?;
        Settings::load_text(file.zip(text.as_deref()), env, flags)
    }

    /// [`Settings::load`] with the config file's text in memory: `(path, text)`, the path only
    /// naming it in errors.
    pub fn load_text(
        file: Option<(&Path, &str)>,
        env: impl IntoIterator<Item = (String, String)>,
        flags: &[(&str, String)],
    ) -> Result<Settings, String> {
        let mut merged = toml::Table::new();
        let mut origin: BTreeMap<String, String> = BTreeMap::new();
        if let Some((path, text)) = file {
            let shown = path.display();
            let table: toml::Table =
                toml::from_str(text).map_err(|e| format!("config file {shown}: {e}"))?;
            for (key, value) in table {
                if lookup(&key).is_none() {
                    return Err(format!("config file {shown}: unknown setting `{key}`"));
                }
                origin.insert(key.clone(), format!("config file {shown}"));
                merged.insert(key, value);
            }
        }
        for (name, text) in env {
            let Some(key) = name.strip_prefix("SCANCOV_") else {
                continue;
            };
            if let Some(s) = lookup(&key.to_ascii_lowercase()) {
                merged.insert(s.key.into(), s.value(&text));
                origin.insert(s.key.into(), format!("environment {name}"));
            }
        }
        for (key, text) in flags {
            let s = lookup(key).ok_or_else(|| format!("unknown setting `{key}`"))?;
            merged.insert(s.key.into(), s.value(text));
            origin.insert(s.key.into(), format!("flag --{}", s.flag));
        }
        let settings = deserialize(&merged).map_err(|e| {
            // Name the culprit: the first key that does not deserialise on its own.
            merged
                .iter()
                .find_map(|(key, value)| {
                    let one = toml::Table::from_iter([(key.clone(), value.clone())]);
                    deserialize(&one)
                        .err()
                        .map(|e| format!("{}: {key} = {value}: {}", origin[key], e.message()))
                })
                .unwrap_or_else(|| e.to_string())
        })?;
        settings.validate()?;
        Ok(settings)
    }

    /// The request limits these settings set.
    pub fn limits(&self) -> Limits {
        Limits {
            samples: self.max_samples,
            frames_per_job: self.max_frames_per_job,
            sigma_translation: self.max_sigma_translation,
            map_frames: self.max_map_frames,
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        self.limits().validate()?;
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
        if self.api_keys.as_os_str().is_empty() {
            for (key, addr) in [("grpc_addr", self.grpc_addr), ("http_addr", self.http_addr)] {
                if !addr.ip().is_loopback() {
                    return Err(format!(
                        "{key} = {addr} without API keys is refused: anyone who can reach it \
                         could delete jobs and reload models. Set api_keys (--api-keys FILE, \
                         SCANCOV_API_KEYS; `scancov keys add` writes one) or bind a loopback \
                         address (127.0.0.1, ::1)"
                    ));
                }
            }
        }
        let set = |p: &PathBuf| !p.as_os_str().is_empty();
        if set(&self.tls_cert) != set(&self.tls_key) {
            return Err("tls_cert and tls_key go together: set both (TLS) or neither".into());
        }
        if set(&self.tls_client_ca) && !set(&self.tls_cert) {
            return Err("tls_client_ca needs tls_cert and tls_key (mutual TLS is TLS)".into());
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

    /// The `api_keys` setting, `None` when empty.
    pub fn api_keys_file(&self) -> Option<&Path> {
        (!self.api_keys.as_os_str().is_empty()).then_some(self.api_keys.as_path())
    }

    /// (certificate, key, client CA) when TLS is configured.
    pub fn tls_files(&self) -> Option<(&Path, &Path, Option<&Path>)> {
        if self.tls_cert.as_os_str().is_empty() {
            return None;
        }
        let ca =
            (!self.tls_client_ca.as_os_str().is_empty()).then_some(self.tls_client_ca.as_path());
        Some((self.tls_cert.as_path(), self.tls_key.as_path(), ca))
    }

    /// The `onnxruntime` setting, `None` when empty.
    pub fn onnxruntime_library(&self) -> Option<&Path> {
        (!self.onnxruntime.as_os_str().is_empty()).then_some(self.onnxruntime.as_path())
    }
}

fn deserialize(table: &toml::Table) -> Result<Settings, toml::de::Error> {
    toml::Value::Table(table.clone()).try_into()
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
        let e = Settings::load(None, vec![], &[("max_attempts", "0".into())]).unwrap_err();
        assert!(e.contains("max_attempts"), "{e}");
        // No workers is an API-only server.
        let s = Settings::load(None, vec![], &[("workers", "0".into())]).unwrap();
        assert_eq!(s.workers, 0);

        // No keys: loopback only (IPv4 and IPv6); any other address needs a key file.
        let e = Settings::load(None, vec![], &[("http_addr", "0.0.0.0:8080".into())]).unwrap_err();
        assert!(
            e.contains("http_addr = 0.0.0.0:8080 without API keys"),
            "{e}"
        );
        let flags = [("grpc_addr", "[::1]:0".into())];
        assert!(Settings::load(None, vec![], &flags).is_ok());
        let flags = [
            ("grpc_addr", "10.1.2.3:50051".into()),
            ("api_keys", "keys.txt".into()),
        ];
        let s = Settings::load(None, vec![], &flags).unwrap();
        assert_eq!(s.api_keys_file(), Some(Path::new("keys.txt")));

        let e = Settings::load(None, vec![], &[("tls_cert", "c.pem".into())]).unwrap_err();
        assert!(e.contains("tls_cert and tls_key go together"), "{e}");
        let e = Settings::load(None, vec![], &[("tls_client_ca", "ca.pem".into())]).unwrap_err();
        assert!(e.contains("tls_client_ca needs"), "{e}");
    }

    #[test]
    fn every_field_is_declared_once_with_its_flag_and_env_name() {
        let defaults = toml::Table::try_from(Settings::default()).unwrap();
        let mut fields: Vec<&str> = defaults.keys().map(String::as_str).collect();
        let mut declared: Vec<&str> = SETTINGS.iter().map(|s| s.key).collect();
        fields.sort();
        declared.sort();
        assert_eq!(
            fields, declared,
            "Settings and SETTINGS list different keys"
        );
        for s in &SETTINGS {
            assert_eq!(s.flag, s.key.replace('_', "-"), "{}", s.key);
            assert_eq!(s.env(), format!("SCANCOV_{}", s.key.to_uppercase()));
            let numeric = matches!(
                defaults[s.key],
                toml::Value::Integer(_) | toml::Value::Float(_)
            );
            assert_eq!(numeric, s.kind == TextKind::Number, "{}", s.key);
        }
    }

    /// The README's settings tables list every key with the default `--help` shows.
    #[test]
    fn the_readme_documents_every_setting_and_its_default() {
        let readme = include_str!("../README.md");
        for s in &SETTINGS {
            let key = format!("`{}`", s.key);
            let row = readme
                .lines()
                .find(|l| {
                    l.starts_with('|') && l.split('|').nth(1).is_some_and(|c| c.contains(&key))
                })
                .unwrap_or_else(|| panic!("no README table row for {key}"));
            let default = default_text(s.key);
            assert!(
                row.contains(&default),
                "README row for {key} lacks its default {default}: {row}"
            );
        }
    }
}
