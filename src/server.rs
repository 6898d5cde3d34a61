//! The server process (mini-redis / zero-to-production seam): [`Server::build`] opens the
//! database, binds both listeners and loads the model repository; [`Server::run`] serves gRPC
//! (tonic, plus health and reflection) and REST (axum), runs the job workers and the model
//! watcher until a [`Shutdown`] is triggered, then stops claiming, hands running items back to
//! the queue and returns. `scancov serve` triggers it on Ctrl-C / SIGTERM; tests start the same
//! server in-process on port 0 and trigger it when they are done.

use std::net::SocketAddr;
use std::sync::Arc;

use anyhow::Context;
use tokio::net::TcpListener;
use tokio::sync::Notify;

use crate::api::auth::{AuthLayer, Guard, KeyFileStamp, key_file_stamp, watch_keys};
use crate::api::grpc::FILE_DESCRIPTOR_SET;
use crate::api::grpc::pb::covariance_service_server::CovarianceServiceServer;
use crate::api::grpc::pb::evaluation_service_server::EvaluationServiceServer;
use crate::api::grpc::pb::filter_service_server::FilterServiceServer;
use crate::api::grpc::pb::labelling_service_server::LabellingServiceServer;
use crate::api::grpc::pb::oip::grpc_inference_service_server::GrpcInferenceServiceServer;
use crate::api::http;
use crate::api::observe::ObserveLayer;
use crate::api::tls::Tls;
use crate::auth::KeySet;
use crate::config::Settings;
use crate::jobs::queue::InFlight;
use crate::jobs::worker::{WorkerConfig, WorkerPool, release_dead_local_leases};
use crate::model::repository::Repository;
use crate::model::runtime;
use crate::service::covariance::CovarianceService;
use crate::service::evaluation::EvaluationService;
use crate::service::filter::FilterService;
use crate::service::inference::InferenceService;
use crate::service::labelling::LabellingService;
use crate::service::pools;
use crate::shutdown::Shutdown;
use crate::store::Store;

/// A built server: listeners bound, database migrated, models loaded; nothing served yet.
pub struct Server {
    settings: Settings,
    /// The key file's stamp when the guard's keys were read (see [`key_file_stamp`]).
    key_stamp: KeyFileStamp,
    store: Store,
    grpc_listener: TcpListener,
    http_listener: TcpListener,
    repository: Arc<Repository>,
    guard: Guard,
    tls: Option<Tls>,
    in_flight: InFlight,
    wake: Arc<Notify>,
    labelling: LabellingService,
    covariance: CovarianceService,
    filter: FilterService,
    evaluations: EvaluationService,
}

impl Server {
    /// Everything that can fail at start-up fails here, with a message naming the fix: a
    /// missing ONNX Runtime library, an unopenable database, a taken port.
    pub async fn build(settings: Settings) -> anyhow::Result<Server> {
        let mut key_stamp = None;
        let guard = match settings.api_keys_file() {
            Some(path) => {
                key_stamp = key_file_stamp(path);
                let keys = KeySet::load(path)?;
                tracing::info!(keys = keys.entries().len(), path = %path.display(),
                               "API keys required (reloaded on change and SIGHUP)");
                Guard::with_keys(keys)
            }
            None => {
                // `Settings::validate` has refused any non-loopback address without keys.
                tracing::warn!("no api_keys: serving without authentication, loopback only");
                Guard::open()
            }
        };
        crate::telemetry::handle();
        let tls = match settings.tls_files() {
            Some((cert, key, client_ca)) => {
                let tls = Tls::load(cert, key, client_ca)?;
                tracing::info!(cert = %cert.display(), mutual = tls.mutual(),
                               "TLS on both ports");
                Some(tls)
            }
            None => None,
        };
        let env = runtime::environment(settings.onnxruntime_library())?;
        let store = Store::open(&settings.db).await?;
        if !settings.data_root.is_dir() {
            std::fs::create_dir_all(&settings.data_root).with_context(|| {
                format!("creating the data root {}", settings.data_root.display())
            })?;
        }
        let grpc_listener = TcpListener::bind(settings.grpc_addr)
            .await
            .with_context(|| format!("binding gRPC to {}", settings.grpc_addr))?;
        let http_listener = TcpListener::bind(settings.http_addr)
            .await
            .with_context(|| format!("binding REST to {}", settings.http_addr))?;

        let rescued = release_dead_local_leases(&store).await?;
        if rescued > 0 {
            tracing::info!(
                rescued,
                "handed back work items of a crashed process on this host"
            );
        }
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

        let in_flight = InFlight::default();
        let wake = Arc::new(Notify::new());
        let labelling = LabellingService {
            store: store.clone(),
            data_root: settings.data_root.clone(),
            in_flight: in_flight.clone(),
            wake: wake.clone(),
            max_jobs_per_key: settings.max_jobs_per_key,
            limits: settings.limits(),
        };
        let covariance = CovarianceService::new(
            repository.clone(),
            settings.queue_capacity,
            pools::prediction_pool(),
        );
        // Evaluation specs store the model root: absolute, so a spec means the same file later.
        let model_root = std::path::absolute(&settings.models).unwrap_or(settings.models.clone());
        let filter = FilterService {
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
            max_jobs_per_key: settings.max_jobs_per_key,
            limits: settings.limits(),
        };
        Ok(Server {
            settings,
            key_stamp,
            store,
            grpc_listener,
            http_listener,
            repository,
            guard,
            tls,
            in_flight,
            wake,
            labelling,
            covariance,
            filter,
            evaluations,
        })
    }

    /// The bound gRPC address (the real port when the setting asked for port 0).
    pub fn grpc_addr(&self) -> SocketAddr {
        self.grpc_listener
            .local_addr()
            .expect("a bound listener has an address")
    }

    /// The bound REST address.
    pub fn http_addr(&self) -> SocketAddr {
        self.http_listener
            .local_addr()
            .expect("a bound listener has an address")
    }

    /// Serves until `shutdown` is triggered, then stops gracefully: no new work is claimed,
    /// running items are handed back, open requests finish, the database is closed.
    pub async fn run(self, shutdown: Shutdown) -> anyhow::Result<()> {
        let (grpc_addr, http_addr) = (self.grpc_addr(), self.http_addr());
        let settings = &self.settings;
        let worker_config = WorkerConfig {
            workers: settings.workers,
            lease: settings.lease(),
            max_attempts: settings.max_attempts,
            pool: Some(pools::batch_pool()),
            ..WorkerConfig::default()
        };
        let workers = WorkerPool::start(
            self.store.clone(),
            worker_config,
            self.in_flight.clone(),
            self.wake.clone(),
            shutdown.clone(),
        );
        let watcher = self.repository.watch();
        let key_watch = settings.api_keys_file().map(|path| {
            tokio::spawn(watch_keys(
                self.guard.clone(),
                path.to_path_buf(),
                self.key_stamp,
                KEY_FILE_POLL,
                shutdown.clone(),
            ))
        });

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
        let health_task = tokio::spawn(covariance_health(
            self.repository.clone(),
            health_reporter,
            settings.default_model.clone(),
        ));
        let reflection = tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .build_v1()?;
        // Many clients (grpcurl, Python's grpcio-reflection) still speak only v1alpha.
        let reflection_v1alpha = tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .build_v1alpha()?;
        let inference = InferenceService {
            covariance: self.covariance.clone(),
        };

        // Scans are megabytes: HTTP/2's default 64 KiB flow-control window would make every
        // request wait for a dozen window updates. One scan fits the stream window.
        let limit = settings.max_message_bytes;
        let window = u32::try_from(limit.min(64 << 20)).unwrap_or(u32::MAX);
        let mut builder = tonic::transport::Server::builder();
        if let Some(tls) = &self.tls {
            builder = builder.tls_config(tls.grpc())?;
        }
        let grpc = builder
            .initial_stream_window_size(window)
            .initial_connection_window_size(window.saturating_mul(4))
            // Outermost first: every answer has a request id and is measured, refusals included.
            .layer(ObserveLayer::grpc())
            .layer(AuthLayer::grpc(self.guard.clone()))
            .add_service(health)
            .add_service(reflection)
            .add_service(reflection_v1alpha)
            .add_service(
                GrpcInferenceServiceServer::new(inference)
                    .max_decoding_message_size(limit)
                    .max_encoding_message_size(limit),
            )
            .add_service(
                LabellingServiceServer::new(self.labelling.clone())
                    .max_decoding_message_size(limit)
                    .max_encoding_message_size(limit),
            )
            .add_service(
                CovarianceServiceServer::new(self.covariance.clone())
                    .max_decoding_message_size(limit)
                    .max_encoding_message_size(limit),
            )
            .add_service(
                // A filtered trajectory of MAX_POSES poses with covariances is ~45 MB.
                FilterServiceServer::new(self.filter.clone())
                    .max_decoding_message_size(limit)
                    .max_encoding_message_size(limit.max(FILTER_RESPONSE_BYTES)),
            )
            .add_service(
                EvaluationServiceServer::new(self.evaluations.clone())
                    .max_decoding_message_size(limit)
                    .max_encoding_message_size(limit),
            )
            .serve_with_incoming_shutdown(
                // Small responses must not wait for Nagle's algorithm (40 ms with delayed ACKs).
                tonic::transport::server::TcpIncoming::from(self.grpc_listener)
                    .with_nodelay(Some(true)),
                {
                    let s = shutdown.clone();
                    async move { s.wait().await }
                },
            );
        let router = http::router(
            http::Services {
                labelling: self.labelling,
                covariance: self.covariance.clone(),
                filter: self.filter,
                evaluations: self.evaluations,
                inference: InferenceService {
                    covariance: self.covariance,
                },
            },
            self.guard.clone(),
            settings.request_timeout(),
            settings.lease(),
            limit,
        );
        let stop = {
            let s = shutdown.clone();
            async move { s.wait().await }
        };
        let rest: std::pin::Pin<Box<dyn Future<Output = std::io::Result<()>> + Send>> =
            match &self.tls {
                Some(tls) => Box::pin(
                    axum::serve(tls.listener(self.http_listener)?, router)
                        .with_graceful_shutdown(stop)
                        .into_future(),
                ),
                None => Box::pin(
                    axum::serve(self.http_listener, router)
                        .with_graceful_shutdown(stop)
                        .into_future(),
                ),
            };

        tracing::info!(%grpc_addr, %http_addr, tls = self.tls.is_some(),
                       db = %settings.db.display(),
                       data_root = %settings.data_root.display(), workers = settings.workers,
                       models = %settings.models.display(),
                       onnxruntime = %runtime::loaded_library().map_or(String::new(), |p| p.display().to_string()),
                       "scancov serving");
        let grpc = tokio::spawn(grpc);
        let rest = tokio::spawn(rest);
        shutdown.wait().await;
        tracing::info!("shutting down: no new work is claimed, running items are handed back");
        workers.join().await;
        health_task.abort();
        drop(watcher);
        if let Some(task) = key_watch {
            task.await?;
        }
        grpc.await?.context("gRPC server")?;
        rest.await?.context("REST server")?;
        self.store.close().await;
        tracing::info!("stopped");
        Ok(())
    }
}

/// How often the API key file is checked for changes (SIGHUP reloads at once).
const KEY_FILE_POLL: std::time::Duration = std::time::Duration::from_secs(1);

/// Largest encoded `FilterTrajectory` response: `MAX_POSES` poses × (12 + 36 doubles + NIS, time)
/// × two runs, with room to spare.
const FILTER_RESPONSE_BYTES: usize = 128 << 20;

/// Keeps the covariance service's health SERVING while the default model has a serving version.
async fn covariance_health(
    repository: Arc<Repository>,
    reporter: tonic_health::server::HealthReporter,
    default_model: String,
) {
    let mut last = None;
    loop {
        let ready = repository.serving(&default_model).is_ok();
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
}
