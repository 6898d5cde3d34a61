//! Authentication and authorization as one tower layer around each transport, never inside a
//! use case: [`AuthLayer`] looks up what a call needs ([`grpc_access`], [`rest_access`]), checks
//! the `authorization: Bearer <key>` header against the [`Guard`]'s keys and either passes the
//! request on or answers the refusal in the transport's own form (gRPC status, REST
//! `{"error"}` body with 401 / 403).
//!
//! Without a key file the guard is open (the server then binds loopback addresses only, see
//! `config::Settings::validate`). [`watch_keys`] reloads the file on change and on SIGHUP;
//! a file that no longer parses leaves the previous keys in force.

use std::future::Future;
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::{Duration, SystemTime};

use arc_swap::ArcSwapOption;
use axum::http::{HeaderMap, Method, Request, Response};

use crate::auth::{Caller, KeyCheck, KeySet, Role};
use crate::service::ServiceError;
use crate::shutdown::Shutdown;

/// What a call needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Health, readiness and reflection: answered without a key.
    Open,
    /// A key of a role that [grants](Role::grants) this one.
    Role(Role),
    /// Any known key: paths no route serves (they answer 404 / UNIMPLEMENTED to a caller with a
    /// key, and reveal nothing to one without).
    AnyKey,
}

/// The Open Inference Protocol's gRPC service.
const OIP: &str = "inference.GRPCInferenceService";

/// What each gRPC method needs, by its path `/package.Service/Method`.
pub fn grpc_access(path: &str) -> Access {
    let Some((service, method)) = path.strip_prefix('/').and_then(|p| p.split_once('/')) else {
        return Access::AnyKey;
    };
    match (service, method) {
        ("grpc.health.v1.Health", _)
        | ("grpc.reflection.v1.ServerReflection", _)
        | ("grpc.reflection.v1alpha.ServerReflection", _) => Access::Open,
        (OIP, "ServerLive" | "ServerReady" | "ModelReady") => Access::Open,
        (OIP, "RepositoryModelLoad" | "RepositoryModelUnload") => Access::Role(Role::Admin),
        (OIP, _) => Access::Role(Role::Predict),
        ("scancov.v1.CovarianceService", "ReloadModel") => Access::Role(Role::Admin),
        ("scancov.v1.CovarianceService", _) | ("scancov.v1.FilterService", _) => {
            Access::Role(Role::Predict)
        }
        ("scancov.v1.LabellingService", "DeleteJob") => Access::Role(Role::Admin),
        ("scancov.v1.LabellingService", _) | ("scancov.v1.EvaluationService", _) => {
            Access::Role(Role::Jobs)
        }
        _ => Access::AnyKey,
    }
}

/// What each REST route needs (the README's REST table has a role column).
pub fn rest_access(method: &Method, path: &str) -> Access {
    let segments: Vec<&str> = path.trim_start_matches('/').split('/').collect();
    match segments[..] {
        ["healthz"] | ["readyz"] | ["metrics"] | ["v1", "openapi.json"] => Access::Open,
        // The dashboard's static pages hold no data; what they fetch needs its key.
        [""] | ["ui", _] if method == Method::GET => Access::Open,
        // The Open Inference Protocol: health and readiness open, load / unload admin.
        ["v2", "health", ..] => Access::Open,
        ["v2", "models", _, "ready"] | ["v2", "models", _, "versions", _, "ready"] => Access::Open,
        ["v2", "repository", "models", _, "load" | "unload"] => Access::Role(Role::Admin),
        ["v2", ..] => Access::Role(Role::Predict),
        ["v1", "models", _, "reload"] if method == Method::POST => Access::Role(Role::Admin),
        ["v1", "models", ..] | ["v1", "filter"] => Access::Role(Role::Predict),
        ["v1", "jobs", _] if method == Method::DELETE => Access::Role(Role::Admin),
        ["v1", "jobs", ..] | ["v1", "evaluations", ..] => Access::Role(Role::Jobs),
        _ => Access::AnyKey,
    }
}

/// The keys in force (`None`: the server is open), swapped whole on reload.
#[derive(Clone, Default)]
pub struct Guard {
    keys: Arc<ArcSwapOption<KeySet>>,
}

impl Guard {
    /// A guard that lets every call through (no key file).
    pub fn open() -> Guard {
        Guard::default()
    }

    pub fn with_keys(keys: KeySet) -> Guard {
        let guard = Guard::default();
        guard.replace(keys);
        guard
    }

    pub fn replace(&self, keys: KeySet) {
        self.keys.store(Some(Arc::new(keys)));
    }

    pub fn is_open(&self) -> bool {
        self.keys.load().is_none()
    }

    /// Admits or refuses a call needing `access` with these request headers; `call` names it
    /// in the log line of a refusal (which names the key by its name, never the key).
    pub fn check(
        &self,
        access: Access,
        headers: &HeaderMap,
        call: &str,
    ) -> Result<Option<Caller>, ServiceError> {
        let keys = self.keys.load();
        let (Some(keys), Access::Role(_) | Access::AnyKey) = (keys.as_deref(), access) else {
            return Ok(None);
        };
        let refuse = |reason: &'static str, key: &str, e: ServiceError| {
            tracing::warn!(reason, key, call, "request refused");
            crate::telemetry::refusal(reason);
            Err(e)
        };
        let Some(value) = headers.get(axum::http::header::AUTHORIZATION) else {
            return refuse(
                "missing",
                "",
                ServiceError::Unauthenticated(format!(
                    "{call} needs an API key: send the header `authorization: Bearer <key>`"
                )),
            );
        };
        let Some(key) = value.to_str().ok().and_then(bearer) else {
            return refuse(
                "malformed",
                "",
                ServiceError::Unauthenticated(
                    "the authorization header must be `Bearer <key>`".into(),
                ),
            );
        };
        let entry = match keys.authenticate(key) {
            KeyCheck::Known(entry) => entry,
            KeyCheck::Unknown => {
                return refuse(
                    "unknown",
                    "",
                    ServiceError::Unauthenticated("unknown API key".into()),
                );
            }
        };
        match access {
            Access::Role(required) if !entry.role.grants(required) => refuse(
                "forbidden",
                &entry.name,
                ServiceError::PermissionDenied(format!(
                    "{call} needs a key of role {required} (or admin); key `{}` has role {}",
                    entry.name, entry.role
                )),
            ),
            Access::Role(_) | Access::AnyKey | Access::Open => Ok(Some(Caller(entry.name.clone()))),
        }
    }
}

/// The key of `Bearer <key>` (the scheme is case-insensitive, RFC 7235 §2.1).
fn bearer(value: &str) -> Option<&str> {
    let (scheme, key) = value.trim().split_once(' ')?;
    let key = key.trim();
    (scheme.eq_ignore_ascii_case("bearer") && !key.is_empty()).then_some(key)
}

/// The tower layer that runs [`Guard::check`] before the wrapped transport sees a request.
pub struct AuthLayer<B> {
    guard: Guard,
    policy: fn(&Method, &str) -> Access,
    refuse: fn(&str, ServiceError) -> Response<B>,
}

impl<B> Clone for AuthLayer<B> {
    fn clone(&self) -> Self {
        AuthLayer {
            guard: self.guard.clone(),
            policy: self.policy,
            refuse: self.refuse,
        }
    }
}

impl AuthLayer<tonic::body::Body> {
    /// For the tonic server: refusals are trailers-only gRPC statuses.
    pub fn grpc(guard: Guard) -> Self {
        AuthLayer {
            guard,
            policy: |_, path| grpc_access(path),
            refuse: |_, e| tonic::Status::from(e).into_http(),
        }
    }
}

impl AuthLayer<axum::body::Body> {
    /// For the axum router: refusals are the `{"error"}` JSON of every other REST error (the
    /// Open Inference Protocol's form under `/v2`).
    pub fn rest(guard: Guard) -> Self {
        AuthLayer {
            guard,
            policy: rest_access,
            refuse: |path, e| {
                if path == "/v2" || path.starts_with("/v2/") {
                    super::oip_http::error_response(e)
                } else {
                    axum::response::IntoResponse::into_response(e)
                }
            },
        }
    }
}

impl<S, B> tower::Layer<S> for AuthLayer<B> {
    type Service = Authorized<S, B>;

    fn layer(&self, inner: S) -> Self::Service {
        Authorized {
            inner,
            layer: self.clone(),
        }
    }
}

/// A service behind [`AuthLayer`].
pub struct Authorized<S, B> {
    inner: S,
    layer: AuthLayer<B>,
}

impl<S: Clone, B> Clone for Authorized<S, B> {
    fn clone(&self) -> Self {
        Authorized {
            inner: self.inner.clone(),
            layer: self.layer.clone(),
        }
    }
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

impl<S, ReqBody, B> tower::Service<Request<ReqBody>> for Authorized<S, B>
where
    S: tower::Service<Request<ReqBody>, Response = Response<B>>,
    S::Future: Send + 'static,
    S::Error: Send + 'static,
    B: Send + 'static,
{
    type Response = Response<B>;
    type Error = S::Error;
    type Future = BoxFuture<Result<Response<B>, S::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut request: Request<ReqBody>) -> Self::Future {
        let access = (self.layer.policy)(request.method(), request.uri().path());
        let call = format!("{} {}", request.method(), request.uri().path());
        match self.layer.guard.check(access, request.headers(), &call) {
            Ok(caller) => {
                if let Some(caller) = caller {
                    request.extensions_mut().insert(caller);
                }
                Box::pin(self.inner.call(request))
            }
            Err(e) => {
                let response = (self.layer.refuse)(request.uri().path(), e);
                Box::pin(async move { Ok(response) })
            }
        }
    }
}

/// A key file's modification time and length: what [`watch_keys`] compares.
pub type KeyFileStamp = Option<(SystemTime, u64)>;

/// `path`'s [`KeyFileStamp`] now. Take it *before* loading the keys the guard starts with, and
/// hand it to [`watch_keys`]: an edit landing between that load and the watcher's start is then
/// seen as a change (a stamp taken when the watcher starts would hide it for good).
pub fn key_file_stamp(path: &Path) -> KeyFileStamp {
    let meta = std::fs::metadata(path).ok()?;
    Some((meta.modified().ok()?, meta.len()))
}

/// Reloads `path` into `guard` when its modification time or length differs from `loaded` (the
/// stamp of the keys in force; checked every `poll`) and on SIGHUP, until `shutdown`. A file
/// that cannot be read or parsed is logged and the keys in force stay: a bad edit never opens the
/// server or locks everyone out.
pub async fn watch_keys(
    guard: Guard,
    path: PathBuf,
    loaded: KeyFileStamp,
    poll: Duration,
    shutdown: Shutdown,
) {
    let mut last = loaded;
    #[cfg(unix)]
    let mut hangup = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup()).ok();
    loop {
        let signalled = async {
            #[cfg(unix)]
            if let Some(h) = hangup.as_mut() {
                h.recv().await;
                return;
            }
            std::future::pending::<()>().await
        };
        let why = tokio::select! {
            _ = shutdown.wait() => return,
            _ = signalled => "SIGHUP",
            _ = tokio::time::sleep(poll) => {
                let now = key_file_stamp(&path);
                if now == last { continue; }
                last = now;
                "file changed"
            }
        };
        match KeySet::load(&path) {
            Ok(keys) => {
                tracing::info!(keys = keys.entries().len(), path = %path.display(), why,
                               "API keys reloaded");
                guard.replace(keys);
            }
            Err(e) => tracing::error!(error = %e, why,
                                      "API keys not reloaded: the previous keys stay in force"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::auth::key_line;

    /// A key added right after the server read the file, before its watcher started (a test
    /// running `scancov keys add` at once, on a loaded machine), is picked up: the watcher
    /// compares with the stamp of the keys in force, not with the file as it first sees it.
    #[tokio::test]
    async fn an_edit_between_the_first_load_and_the_watcher_is_not_missed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.txt");
        let old = key_line("old-key", Role::Admin, "ops") + "\n";
        std::fs::write(&path, &old).unwrap();
        let loaded = key_file_stamp(&path);
        let guard = Guard::with_keys(KeySet::load(&path).unwrap());
        std::fs::write(&path, old + &key_line("new-key", Role::Jobs, "ci") + "\n").unwrap();

        let shutdown = Shutdown::new();
        let watcher = tokio::spawn(watch_keys(
            guard.clone(),
            path,
            loaded,
            Duration::from_millis(20),
            shutdown.clone(),
        ));
        let mut headers = HeaderMap::new();
        headers.insert(
            axum::http::header::AUTHORIZATION,
            "Bearer new-key".parse().unwrap(),
        );
        let started = std::time::Instant::now();
        while guard
            .check(Access::Role(Role::Jobs), &headers, "GET /v1/jobs")
            .is_err()
        {
            assert!(
                started.elapsed() < Duration::from_secs(5),
                "the new key never loaded"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        shutdown.trigger();
        watcher.await.unwrap();
    }

    #[test]
    fn every_rpc_in_the_protos_has_its_own_role() {
        let protos = [
            (
                "CovarianceService",
                include_str!("../../proto/scancov/v1/covariance.proto"),
            ),
            (
                "FilterService",
                include_str!("../../proto/scancov/v1/filter.proto"),
            ),
            (
                "LabellingService",
                include_str!("../../proto/scancov/v1/labelling.proto"),
            ),
            (
                "EvaluationService",
                include_str!("../../proto/scancov/v1/evaluation.proto"),
            ),
        ];
        let mut seen = 0;
        for (service, text) in protos {
            for line in text.lines() {
                let Some(rest) = line.trim().strip_prefix("rpc ") else {
                    continue;
                };
                let method = rest.split('(').next().unwrap().trim();
                let access = grpc_access(&format!("/scancov.v1.{service}/{method}"));
                let expected = match method {
                    "ReloadModel" | "DeleteJob" => Role::Admin,
                    _ if service == "CovarianceService" || service == "FilterService" => {
                        Role::Predict
                    }
                    _ => Role::Jobs,
                };
                assert_eq!(access, Access::Role(expected), "{service}/{method}");
                seen += 1;
            }
        }
        assert!(seen >= 15, "only {seen} rpcs found in the protos");
        assert_eq!(grpc_access("/grpc.health.v1.Health/Check"), Access::Open);
        assert_eq!(grpc_access("/scancov.v1.Nope/X"), Access::AnyKey);
        assert_eq!(grpc_access("garbage"), Access::AnyKey);
    }

    #[test]
    fn every_open_inference_protocol_rpc_has_its_access() {
        let text = include_str!("../../proto/inference/grpc_service.proto");
        let mut seen = 0;
        for line in text.lines() {
            let Some(rest) = line.trim().strip_prefix("rpc ") else {
                continue;
            };
            let method = rest.split('(').next().unwrap().trim();
            let expected = match method {
                "ServerLive" | "ServerReady" | "ModelReady" => Access::Open,
                "RepositoryModelLoad" | "RepositoryModelUnload" => Access::Role(Role::Admin),
                _ => Access::Role(Role::Predict),
            };
            assert_eq!(
                grpc_access(&format!("/inference.GRPCInferenceService/{method}")),
                expected,
                "{method}"
            );
            seen += 1;
        }
        assert_eq!(seen, 10);
        assert_eq!(
            grpc_access("/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo"),
            Access::Open
        );
        let r = |m: Method, p: &str| rest_access(&m, p);
        assert_eq!(r(Method::GET, "/v2/health/ready"), Access::Open);
        assert_eq!(r(Method::GET, "/v2/models/slam/ready"), Access::Open);
        assert_eq!(
            r(Method::GET, "/v2/models/slam/versions/2/ready"),
            Access::Open
        );
        assert_eq!(r(Method::GET, "/v2"), Access::Role(Role::Predict));
        assert_eq!(
            r(Method::POST, "/v2/models/slam/infer"),
            Access::Role(Role::Predict)
        );
        assert_eq!(
            r(Method::POST, "/v2/repository/index"),
            Access::Role(Role::Predict)
        );
        assert_eq!(
            r(Method::POST, "/v2/repository/models/slam/unload"),
            Access::Role(Role::Admin)
        );
        assert_eq!(
            r(Method::POST, "/v1/models/slam/predict"),
            Access::Role(Role::Predict)
        );
    }

    #[test]
    fn rest_routes_need_their_roles() {
        let r = |m: Method, p: &str| rest_access(&m, p);
        assert_eq!(r(Method::GET, "/healthz"), Access::Open);
        assert_eq!(r(Method::GET, "/"), Access::Open);
        assert_eq!(r(Method::GET, "/ui/app.js"), Access::Open);
        assert_eq!(r(Method::POST, "/"), Access::AnyKey);
        assert_eq!(r(Method::GET, "/metrics"), Access::Open);
        assert_eq!(r(Method::GET, "/v1/models"), Access::Role(Role::Predict));
        assert_eq!(
            r(Method::GET, "/v1/models/slam"),
            Access::Role(Role::Predict)
        );
        assert_eq!(
            r(Method::POST, "/v1/models/slam/reload"),
            Access::Role(Role::Admin)
        );
        assert_eq!(r(Method::POST, "/v1/filter"), Access::Role(Role::Predict));
        assert_eq!(r(Method::POST, "/v1/jobs"), Access::Role(Role::Jobs));
        assert_eq!(
            r(Method::POST, "/v1/jobs/3/cancel"),
            Access::Role(Role::Jobs)
        );
        assert_eq!(r(Method::DELETE, "/v1/jobs/3"), Access::Role(Role::Admin));
        assert_eq!(
            r(Method::GET, "/v1/evaluations/3/plots/ape.svg"),
            Access::Role(Role::Jobs)
        );
        assert_eq!(r(Method::GET, "/etc/passwd"), Access::AnyKey);
    }

    #[test]
    fn the_guard_admits_by_role_and_names_the_reason() {
        let keys = KeySet::parse(&format!(
            "{}\n{}\n",
            key_line("p-key", Role::Predict, "car7"),
            key_line("a-key", Role::Admin, "ops")
        ))
        .unwrap();
        let guard = Guard::with_keys(keys);
        let headers = |v: &str| {
            let mut h = HeaderMap::new();
            h.insert("authorization", v.parse().unwrap());
            h
        };
        let jobs = Access::Role(Role::Jobs);
        assert!(guard.check(Access::Open, &HeaderMap::new(), "x").is_ok());
        let e = guard
            .check(jobs, &HeaderMap::new(), "POST /v1/jobs")
            .unwrap_err();
        assert!(
            matches!(e, ServiceError::Unauthenticated(ref m) if m.contains("Bearer")),
            "{e}"
        );
        let e = guard
            .check(jobs, &headers("Basic cDprZXk="), "x")
            .unwrap_err();
        assert!(
            matches!(e, ServiceError::Unauthenticated(ref m) if m.contains("must be")),
            "{e}"
        );
        let e = guard.check(jobs, &headers("Bearer nope"), "x").unwrap_err();
        assert!(
            matches!(e, ServiceError::Unauthenticated(ref m) if m.contains("unknown")),
            "{e}"
        );
        let e = guard
            .check(jobs, &headers("Bearer p-key"), "POST /v1/jobs")
            .unwrap_err();
        match e {
            ServiceError::PermissionDenied(m) => {
                assert!(
                    m.contains("car7") && m.contains("role jobs") && !m.contains("p-key"),
                    "{m}"
                )
            }
            other => panic!("{other}"),
        }
        assert!(guard.check(jobs, &headers("bearer  a-key "), "x").is_ok());
        assert!(
            guard
                .check(Access::AnyKey, &headers("Bearer p-key"), "x")
                .is_ok()
        );
        assert!(Guard::open().check(jobs, &HeaderMap::new(), "x").is_ok());
    }
}
