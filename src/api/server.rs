//! `scancov serve`: one process with gRPC (tonic, plus health and reflection), REST (axum) and the
//! job workers, sharing one store. Shuts down gracefully on Ctrl-C or SIGTERM.

use std::net::SocketAddr;
use std::sync::Arc;

use anyhow::Context;
use tokio::net::TcpListener;
use tokio::sync::{Notify, watch};
use tokio_stream::wrappers::TcpListenerStream;

use super::grpc::{FILE_DESCRIPTOR_SET, pb::labelling_service_server::LabellingServiceServer};
use super::http;
use super::labelling::LabellingService;
use crate::config::Settings;
use crate::jobs::queue::InFlight;
use crate::jobs::worker::{WorkerConfig, WorkerPool, release_dead_local_leases};
use crate::store::Store;

/// Runs until Ctrl-C or SIGTERM.
pub async fn serve(settings: Settings) -> anyhow::Result<()> {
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
    let workers = WorkerPool::start(store.clone(), worker_config, in_flight, wake);

    let (health_reporter, health) = tonic_health::server::health_reporter();
    health_reporter
        .set_serving::<LabellingServiceServer<LabellingService>>()
        .await;
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;

    let (stop_tx, stop_rx) = watch::channel(false);
    let stopped = |mut rx: watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };
    let grpc = tonic::transport::Server::builder()
        .add_service(health)
        .add_service(reflection)
        .add_service(LabellingServiceServer::new(service.clone()))
        .serve_with_incoming_shutdown(
            TcpListenerStream::new(grpc_listener),
            stopped(stop_rx.clone()),
        );
    let rest = axum::serve(
        http_listener,
        http::router(service, settings.request_timeout()),
    )
    .with_graceful_shutdown(stopped(stop_rx));

    tracing::info!(%grpc_addr, %http_addr, db = %settings.db.display(),
                   data_root = %settings.data_root.display(), workers = settings.workers,
                   "scancov serving");
    // One machine-readable line for scripts and tests.
    println!("scancov serving grpc={grpc_addr} http={http_addr}");

    let grpc = tokio::spawn(grpc);
    let rest = tokio::spawn(async move { rest.await });
    shutdown_signal().await;
    tracing::info!("shutting down: no new work is claimed, running items are handed back");
    let _ = stop_tx.send(true);
    workers.shutdown().await;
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
