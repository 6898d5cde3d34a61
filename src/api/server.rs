//! `scancov serve`: one process with gRPC (tonic, plus health and reflection), REST (axum), the
//! job workers sharing one store, and the model repository with its watcher. Shuts down
//! gracefully on Ctrl-C or SIGTERM.

use std::net::SocketAddr;
use std::sync::Arc;

use anyhow::Context;
use tokio::net::TcpListener;
use tokio::sync::{Notify, watch};

use super::covariance::CovarianceService;
use super::evaluation::EvaluationService;
use super::filter::FilterService;
use super::grpc::FILE_DESCRIPTOR_SET;
use super::grpc::pb::covariance_service_server::CovarianceServiceServer;
use super::grpc::pb::evaluation_service_server::EvaluationServiceServer;
use super::grpc::pb::filter_service_server::FilterServiceServer;
use super::grpc::pb::labelling_service_server::LabellingServiceServer;
use super::http;
use super::labelling::LabellingService;
use crate::config::Settings;
use crate::jobs::queue::InFlight;
use crate::jobs::worker::{WorkerConfig, WorkerPool, release_dead_local_leases};
use crate::model::repository::Repository;
use crate::model::runtime;
use crate::store::Store;

/// Runs until Ctrl-C or SIGTERM.
pub async fn serve(settings: Settings) -> anyhow::Result<()> {
    // Fail before anything else if ONNX Runtime is missing: the message names the fix.
    let env = runtime::environment(settings.onnxruntime_library())?;
    let store = Store::open(&settings.db).await?;
    if !settings.data_root.is_dir() {
        std::fs::create_dir_all(&settings.data_root)
            .with_context(|| format!("creating the data root {}", settings.data_root.display()))?;
    }
    let grpc_listener = TcpListener::bind(settings.grpc_addr)
        .await
        .with_context(|| format!("binding gRPC to {}", settings.grpc_addr))?;
    let http_listener = TcpListener::bind(settings.http_addr)
        .await
        .with_context(|| format!("binding REST to {}", settings.http_addr))?;
    let grpc_addr: SocketAddr = grpc_listener.local_addr()?;
    let http_addr: SocketAddr = http_listener.local_addr()?;

    let in_flight = InFlight::default();
    let wake = Arc::new(Notify::new());
    let service = LabellingService {
        store: store.clone(),
        data_root: settings.data_root.clone(),
        in_flight: in_flight.clone(),
        wake: wake.clone(),
    };
    let worker_config = WorkerConfig {
        workers: settings.workers,
        lease: settings.lease(),
        max_attempts: settings.max_attempts,
        ..WorkerConfig::default()
    };
    let rescued = release_dead_local_leases(&store).await?;
    if rescued > 0 {
        tracing::info!(
            rescued,
            "handed back work items of a crashed process on this host"
        );
    }
    let workers = WorkerPool::start(store.clone(), worker_config, in_flight, wake.clone());

    let repository = Arc::new(Repository::new(settings.repository(), env));
    {
        let repo = repository.clone();
        tokio::task::spawn_blocking(move || repo.poll()).await?;
    }
    for status in repository.statuses() {
        match status.serving {
            Some(info) => tracing::info!(model = %status.name, version = info.version,
                arch = %info.arch, trained_on = %info.trained_on, sha256 = %info.sha256,
                "model serving"),
            None => tracing::warn!(model = %status.name,
                reason = status.message.as_deref().unwrap_or(""),
                "model not ready: predictions for it answer UNAVAILABLE until a version loads"),
        }
    }
    let watcher = repository.watch();
    let covariance = CovarianceService::new(repository.clone(), settings.queue_capacity);
    // Evaluation specs store the model root: absolute, so a spec means the same file later.
    let model_root = std::path::absolute(&settings.models).unwrap_or(settings.models.clone());
    let filter_service = FilterService {
        repository: repository.clone(),
        data_root: settings.data_root.clone(),
        model_root: model_root.clone(),
    };
    let evaluations = EvaluationService {
        store: store.clone(),
        data_root: settings.data_root.clone(),
        model_root,
        repository: repository.clone(),
        wake: wake.clone(),
    };

    let (health_reporter, health) = tonic_health::server::health_reporter();
    health_reporter
        .set_serving::<LabellingServiceServer<LabellingService>>()
        .await;
    health_reporter
        .set_serving::<FilterServiceServer<FilterService>>()
        .await;
    health_reporter
        .set_serving::<EvaluationServiceServer<EvaluationService>>()
        .await;
    // The covariance service is SERVING while the default model has a serving version.
    let health_task = {
        let repo = repository.clone();
        let reporter = health_reporter.clone();
        let default_model = settings.default_model.clone();
        tokio::spawn(async move {
            let mut last = None;
            loop {
                let ready = repo.serving(&default_model).is_ok();
                if last != Some(ready) {
                    if ready {
                        reporter
                            .set_serving::<CovarianceServiceServer<CovarianceService>>()
                            .await;
                    } else {
                        reporter
                            .set_not_serving::<CovarianceServiceServer<CovarianceService>>()
                            .await;
                    }
                    last = Some(ready);
                }
                tokio::time::sleep(std::time::Duration::from_millis(250)).await;
            }
        })
    };
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;

    let (stop_tx, stop_rx) = watch::channel(false);
    let stopped = |mut rx: watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };
    // Scans are megabytes: HTTP/2's default 64 KiB flow-control window would make every request
    // wait for a dozen window updates. One scan fits the stream window.
    let window = u32::try_from(settings.max_message_bytes.min(64 << 20)).unwrap_or(u32::MAX);
    let grpc = tonic::transport::Server::builder()
        .initial_stream_window_size(window)
        .initial_connection_window_size(window.saturating_mul(4))
        .add_service(health)
        .add_service(reflection)
        .add_service(
            LabellingServiceServer::new(service.clone())
                .max_decoding_message_size(settings.max_message_bytes),
        )
        .add_service(
            CovarianceServiceServer::new(covariance.clone())
                .max_decoding_message_size(settings.max_message_bytes),
        )
        .add_service(
            FilterServiceServer::new(filter_service.clone())
                .max_decoding_message_size(settings.max_message_bytes)
                .max_encoding_message_size(usize::MAX),
        )
        .add_service(EvaluationServiceServer::new(evaluations.clone()))
        .serve_with_incoming_shutdown(
            // Small responses must not wait for Nagle's algorithm (40 ms with delayed ACKs).
            tonic::transport::server::TcpIncoming::from(grpc_listener).with_nodelay(Some(true)),
            stopped(stop_rx.clone()),
        );
    let rest = axum::serve(
        http_listener,
        http::router(
            service,
            covariance,
            filter_service,
            evaluations,
            settings.request_timeout(),
        ),
    )
    .with_graceful_shutdown(stopped(stop_rx));

    tracing::info!(%grpc_addr, %http_addr, db = %settings.db.display(),
                   data_root = %settings.data_root.display(), workers = settings.workers,
                   models = %settings.models.display(),
                   onnxruntime = %runtime::loaded_library().map_or(String::new(), |p| p.display().to_string()),
                   "scancov serving");
    // One machine-readable line for scripts and tests.
    println!("scancov serving grpc={grpc_addr} http={http_addr}");

    let grpc = tokio::spawn(grpc);
    let rest = tokio::spawn(async move { rest.await });
    shutdown_signal().await;
    tracing::info!("shutting down: no new work is claimed, running items are handed back");
    let _ = stop_tx.send(true);
    workers.shutdown().await;
    health_task.abort();
    drop(watcher);
    grpc.await?.context("gRPC server")?;
    rest.await?.context("REST server")?;
    store.close().await;
    tracing::info!("stopped");
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .expect("installing the SIGTERM handler");
        tokio::select! {
            _ = ctrl_c => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    let _ = ctrl_c.await;
}
