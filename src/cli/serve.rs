//! `scancov serve`: the gRPC + REST server with its job workers.

use std::path::PathBuf;

use clap::Args;

use scancov::config::Settings;
use scancov::server::Server;
use scancov::shutdown::Shutdown;

/// Arguments of `scancov serve`; each flag overrides the config file and `SCANCOV_*` variables.
#[derive(Args, Debug)]
pub struct ServeArgs {
    /// TOML config file with any of the settings below (keys as the flags, `_` for `-`).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// gRPC address [default: 127.0.0.1:50051; port 0 picks a free port]
    #[arg(long, value_name = "ADDR")]
    grpc_addr: Option<String>,
    /// REST address [default: 127.0.0.1:8080; port 0 picks a free port]
    #[arg(long, value_name = "ADDR")]
    http_addr: Option<String>,
    /// SQLite database, created and migrated on start [default: scancov.db]
    #[arg(long, value_name = "FILE")]
    db: Option<String>,
    /// Job specs name sequences relative to this directory; paths outside it are refused
    /// [default: data]
    #[arg(long, value_name = "DIR")]
    data_root: Option<String>,
    /// Model repository, models/<name>/<version>/model.onnx [default: models]
    #[arg(long, value_name = "DIR")]
    models: Option<String>,
    /// Work items labelled at once; each already uses every core [default: 1]
    #[arg(long, value_name = "N")]
    workers: Option<String>,
    /// Seconds after which a silent worker's items are taken over [default: 30]
    #[arg(long, value_name = "S")]
    lease_seconds: Option<String>,
    /// Attempts per work item before it fails for good [default: 3]
    #[arg(long, value_name = "N")]
    max_attempts: Option<String>,
    /// Seconds before a REST request is answered 504 [default: 30]
    #[arg(long, value_name = "S")]
    request_timeout_seconds: Option<String>,
    /// Model for requests that name none [default: localization]
    #[arg(long, value_name = "NAME")]
    default_model: Option<String>,
    /// How often the model repository is checked for new files, ms [default: 1000]
    #[arg(long, value_name = "MS")]
    model_poll_ms: Option<String>,
    /// ONNX Runtime sessions per model version, one inference thread each [default: 1]
    #[arg(long, value_name = "N")]
    inference_sessions: Option<String>,
    /// ONNX Runtime intra-op threads per session; 0 = one per core [default: 0]
    #[arg(long, value_name = "N")]
    intra_op_threads: Option<String>,
    /// Most scans run in one batch [default: 8]
    #[arg(long, value_name = "N")]
    max_batch: Option<String>,
    /// Longest a non-full batch waits for more scans, ms [default: 0.5]
    #[arg(long, value_name = "MS")]
    max_batch_delay_ms: Option<String>,
    /// Predictions admitted at once; more are answered RESOURCE_EXHAUSTED [default: 256]
    #[arg(long, value_name = "N")]
    queue_capacity: Option<String>,
    /// Largest gRPC message accepted, bytes [default: 16777216 = 16 MiB]
    #[arg(long, value_name = "BYTES")]
    max_message_bytes: Option<String>,
    /// ONNX Runtime library; empty = $ORT_DYLIB_PATH, then .ort/ from `make onnxruntime`
    /// [default: empty]
    #[arg(long, value_name = "FILE")]
    onnxruntime: Option<String>,
}

pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    let flags: Vec<(&str, String)> = [
        ("grpc_addr", args.grpc_addr),
        ("http_addr", args.http_addr),
        ("db", args.db),
        ("data_root", args.data_root),
        ("models", args.models),
        ("workers", args.workers),
        ("lease_seconds", args.lease_seconds),
        ("max_attempts", args.max_attempts),
        ("request_timeout_seconds", args.request_timeout_seconds),
        ("default_model", args.default_model),
        ("model_poll_ms", args.model_poll_ms),
        ("inference_sessions", args.inference_sessions),
        ("intra_op_threads", args.intra_op_threads),
        ("max_batch", args.max_batch),
        ("max_batch_delay_ms", args.max_batch_delay_ms),
        ("queue_capacity", args.queue_capacity),
        ("max_message_bytes", args.max_message_bytes),
        ("onnxruntime", args.onnxruntime),
    ]
    .into_iter()
    .filter_map(|(k, v)| v.map(|v| (k, v)))
    .collect();
    let settings = Settings::load(args.config.as_deref(), std::env::vars(), &flags)
        .map_err(anyhow::Error::msg)?;
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        // Colour only on a terminal: a log file gets plain `key=value` fields.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?
        .block_on(async move {
            let server = Server::build(settings).await?;
            let shutdown = Shutdown::new();
            shutdown.on_signals();
            // One machine-readable line for scripts and tests.
            println!(
                "scancov serving grpc={} http={}",
                server.grpc_addr(),
                server.http_addr()
            );
            server.run(shutdown).await
        })
}
