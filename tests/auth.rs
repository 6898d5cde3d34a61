//! API keys by role on the real server, both transports: 401 / UNAUTHENTICATED without a known
//! key, 403 / PERMISSION_DENIED for the wrong role, the open endpoints, the key file reloaded on
//! change and on SIGHUP (a bad edit keeps the old keys), `scancov keys add`, and the start-up
//! refusals (no keys on a non-loopback address, a missing key file).

mod support;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use reqwest::StatusCode;
use serde_json::{Value, json};

use scancov::api::grpc::pb;
use scancov::api::grpc::pb::covariance_service_client::CovarianceServiceClient;
use scancov::api::grpc::pb::labelling_service_client::LabellingServiceClient;
use scancov::auth::{KeyCheck, KeySet, Role, key_line};
use support::models::put_model;
use support::{Endpoint, Server, ServerProcess, read, room_sequence, wait_for};

struct Setup {
    _dir: tempfile::TempDir,
    root: PathBuf,
    db: PathBuf,
    models: PathBuf,
    keys: PathBuf,
}

/// A data root with a 4-frame room, a repository with a fixture `localization` model and a key
/// file holding `lines`.
fn setup(lines: &[String]) -> Setup {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    room_sequence(&root.join("room"), 4);
    let models = dir.path().join("models");
    put_model(&models, "localization", 1, "linear.onnx");
    let keys = dir.path().join("keys.txt");
    std::fs::write(&keys, lines.join("\n") + "\n").unwrap();
    Setup {
        db: dir.path().join("jobs.db"),
        _dir: dir,
        root,
        models,
        keys,
    }
}

/// The server over `s` with its key file, and `extra` flags.
fn start_with(s: &Setup, extra: &[&str]) -> Server {
    let mut flags = vec![
        "--models",
        s.models.to_str().unwrap(),
        "--api-keys",
        s.keys.to_str().unwrap(),
    ];
    flags.extend_from_slice(extra);
    Server::start(&s.db, &s.root, &flags)
}

fn start(s: &Setup) -> Server {
    start_with(s, &[])
}

/// (status, `error.code` or "", body) of a REST call with `key` ("" for no header).
async fn call(
    method: reqwest::Method,
    url: String,
    key: &str,
    body: Option<Value>,
) -> (StatusCode, String, Value) {
    let mut request = reqwest::Client::new().request(method, url);
    if !key.is_empty() {
        request = request.bearer_auth(key);
    }
    if let Some(body) = body {
        request = request.json(&body);
    }
    let response = request.send().await.unwrap();
    let status = response.status();
    let body: Value = response.json().await.unwrap_or(Value::Null);
    let code = body["error"]["code"].as_str().unwrap_or("").to_string();
    (status, code, body)
}

fn submission() -> Value {
    json!({ "labelling": { "sequence": "room", "scenario": "slam", "stride": 1, "samples": 2,
                           "frame_start": 1, "frame_end": 2 } })
}

/// A gRPC request carrying `authorization: Bearer key` ("" for none).
fn with_key<T>(message: T, key: &str) -> tonic::Request<T> {
    let mut request = tonic::Request::new(message);
    if !key.is_empty() {
        request
            .metadata_mut()
            .insert("authorization", format!("Bearer {key}").parse().unwrap());
    }
    request
}

async fn channel(server: &impl Endpoint) -> tonic::transport::Channel {
    tonic::transport::Endpoint::from_shared(server.grpc_url())
        .unwrap()
        .connect()
        .await
        .unwrap()
}

fn keys_of_every_role() -> Vec<String> {
    vec![
        "# fleet keys".to_string(),
        key_line("p-key", Role::Predict, "car7"),
        key_line("j-key", Role::Jobs, "labeller"),
        key_line("a-key", Role::Admin, "ops"),
    ]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rest_calls_need_a_key_of_their_role() {
    use reqwest::Method;
    let s = setup(&keys_of_every_role());
    let server = start(&s);
    let url = |p: &str| server.url(p);

    for open in ["/healthz", "/readyz", "/v1/openapi.json"] {
        let r = reqwest::get(url(open)).await.unwrap();
        assert_eq!(r.status(), StatusCode::OK, "{open} must stay open");
    }
    let served = reqwest::get(url("/v1/openapi.json")).await.unwrap();
    assert_eq!(served.headers()["content-type"], "application/json");
    assert_eq!(served.text().await.unwrap(), scancov::api::openapi::json());
    let r = reqwest::get(url("/v1/models")).await.unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    assert_eq!(r.headers()["www-authenticate"], "Bearer");
    let body: Value = r.json().await.unwrap();
    assert_eq!(body["error"]["code"], "UNAUTHENTICATED", "{body}");
    assert!(
        body["error"]["message"]
            .as_str()
            .unwrap()
            .contains("Bearer"),
        "{body}"
    );

    let (status, code, body) = call(Method::GET, url("/v1/models"), "not-a-key", None).await;
    assert_eq!(
        (status, code.as_str()),
        (StatusCode::UNAUTHORIZED, "UNAUTHENTICATED"),
        "{body}"
    );
    assert!(body.to_string().contains("unknown API key"), "{body}");
    // A path no route serves tells nothing to a caller without a key, 404 to one with.
    assert_eq!(
        call(Method::GET, url("/v1/nope"), "", None).await.0,
        StatusCode::UNAUTHORIZED
    );
    assert_eq!(
        call(Method::GET, url("/v1/nope"), "j-key", None).await.0,
        StatusCode::NOT_FOUND
    );

    // predict: models and the filter, not jobs.
    assert_eq!(
        call(Method::GET, url("/v1/models"), "p-key", None).await.0,
        StatusCode::OK
    );
    let (status, code, body) = call(Method::GET, url("/v1/models"), "j-key", None).await;
    assert_eq!(
        (status, code.as_str()),
        (StatusCode::FORBIDDEN, "PERMISSION_DENIED"),
        "{body}"
    );
    let message = body["error"]["message"].as_str().unwrap();
    assert!(
        message.contains("role predict") && message.contains("labeller"),
        "{message}"
    );
    assert!(
        !message.contains("j-key"),
        "a refusal must never echo the key: {message}"
    );
    let (status, _, _) = call(Method::POST, url("/v1/jobs"), "p-key", Some(submission())).await;
    assert_eq!(status, StatusCode::FORBIDDEN);
    // The refused submission wrote nothing.
    let (_, _, list) = call(Method::GET, url("/v1/jobs"), "j-key", None).await;
    assert_eq!(list["jobs"].as_array().unwrap().len(), 0, "{list}");

    // jobs: submit, read, cancel; not delete, not reload.
    let (status, _, job) = call(Method::POST, url("/v1/jobs"), "j-key", Some(submission())).await;
    assert_eq!(status, StatusCode::CREATED, "{job}");
    let id = job["id"].as_i64().unwrap();
    let job_url = url(&format!("/v1/jobs/{id}"));
    assert_eq!(
        call(Method::GET, job_url.clone(), "j-key", None).await.0,
        StatusCode::OK
    );
    let cancel = url(&format!("/v1/jobs/{id}/cancel"));
    assert_eq!(
        call(Method::POST, cancel, "j-key", None).await.0,
        StatusCode::OK
    );
    let (status, code, _) = call(Method::DELETE, job_url.clone(), "j-key", None).await;
    assert_eq!(
        (status, code.as_str()),
        (StatusCode::FORBIDDEN, "PERMISSION_DENIED")
    );
    let reload = url("/v1/models/localization/reload");
    assert_eq!(
        call(Method::POST, reload.clone(), "p-key", None).await.0,
        StatusCode::FORBIDDEN
    );
    assert_eq!(
        call(Method::GET, url("/v1/evaluations"), "p-key", None)
            .await
            .0,
        StatusCode::FORBIDDEN
    );
    assert_eq!(
        call(Method::GET, url("/v1/evaluations"), "j-key", None)
            .await
            .0,
        StatusCode::OK
    );

    // admin: everything.
    assert_eq!(
        call(Method::POST, reload, "a-key", None).await.0,
        StatusCode::OK
    );
    assert_eq!(
        call(Method::GET, url("/v1/models"), "a-key", None).await.0,
        StatusCode::OK
    );
    let (status, _, body) = call(Method::DELETE, job_url.clone(), "a-key", None).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(
        call(Method::GET, job_url, "a-key", None).await.0,
        StatusCode::NOT_FOUND
    );
    server.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grpc_calls_need_a_key_of_their_role() {
    let s = setup(&keys_of_every_role());
    let server = start(&s);
    let channel = channel(&server).await;
    let mut models = CovarianceServiceClient::new(channel.clone());
    let mut jobs = LabellingServiceClient::new(channel.clone());

    // Health and reflection stay open.
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
    let status = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: String::new(),
        })
        .await
        .expect("health needs no key")
        .into_inner()
        .status;
    assert_eq!(
        status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );

    let e = models
        .list_models(pb::ListModelsRequest {})
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unauthenticated, "{e:?}");
    assert!(e.message().contains("Bearer"), "{}", e.message());
    let e = models
        .list_models(with_key(pb::ListModelsRequest {}, "stolen"))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unauthenticated);
    let listed = models
        .list_models(with_key(pb::ListModelsRequest {}, "p-key"))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(listed.models.len(), 1);
    let reload = || pb::ReloadModelRequest {
        name: "localization".into(),
    };
    let e = models
        .reload_model(with_key(reload(), "p-key"))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::PermissionDenied, "{e:?}");
    assert!(e.message().contains("car7"), "{}", e.message());
    models
        .reload_model(with_key(reload(), "a-key"))
        .await
        .unwrap();

    let spec = pb::LabellingSpec {
        sequence: "room".into(),
        scenario: "slam".into(),
        stride: Some(1),
        samples: Some(2),
        frame_start: Some(1),
        frame_end: Some(2),
        ..Default::default()
    };
    let submit = || pb::SubmitJobRequest {
        idempotency_key: String::new(),
        spec: Some(pb::submit_job_request::Spec::Labelling(spec.clone())),
    };
    let e = jobs
        .submit_job(with_key(submit(), "p-key"))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::PermissionDenied);
    let job = jobs
        .submit_job(with_key(submit(), "j-key"))
        .await
        .unwrap()
        .into_inner();
    let e = jobs
        .delete_job(with_key(pb::DeleteJobRequest { id: job.id }, "j-key"))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::PermissionDenied);
    jobs.delete_job(with_key(pb::DeleteJobRequest { id: job.id }, "a-key"))
        .await
        .unwrap();
    server.stop();
}

fn keys_add(file: &Path, role: &str, name: &str) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_scancov"))
        .args(["keys", "add", "--file"])
        .arg(file)
        .args(["--role", role, "--name", name])
        .output()
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn keys_added_to_a_running_server_work_and_a_bad_edit_keeps_the_old_keys() {
    let s = setup(&[key_line("a-key", Role::Admin, "ops")]);
    let server = start(&s);
    let jobs = server.url("/v1/jobs");

    let out = keys_add(&s.keys, "jobs", "ci-runner");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let key = String::from_utf8(out.stdout).unwrap().trim().to_string();
    assert!(key.starts_with("scancov_"), "{key}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("shown only now"));
    let text = read(&s.keys);
    assert!(
        !text.contains(&key),
        "the file must hold the hash, never the key"
    );
    match KeySet::load(&s.keys).unwrap().authenticate(&key) {
        KeyCheck::Known(e) => assert_eq!((e.role, e.name.as_str()), (Role::Jobs, "ci-runner")),
        KeyCheck::Unknown => panic!("the added key is not in the file"),
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        // The file existed (written by the test); a new one is created 0600.
        let fresh = s.keys.with_file_name("fresh-keys.txt");
        assert!(keys_add(&fresh, "admin", "root").status.success());
        let mode = std::fs::metadata(&fresh).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
    }
    let out = keys_add(&s.keys, "jobs", "ci-runner");
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("already"),
        "{out:?}"
    );
    let out = keys_add(&s.keys, "root", "x");
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("unknown role `root`"),
        "{out:?}"
    );

    wait_for(
        Duration::from_secs(10),
        "the added key to be accepted",
        || {
            let jobs = jobs.clone();
            let key = key.clone();
            async move {
                (call(reqwest::Method::GET, jobs, &key, None).await.0 == StatusCode::OK)
                    .then_some(())
            }
        },
    )
    .await;

    // A file the server cannot parse changes nothing.
    std::fs::write(&s.keys, "sha256:oops admin everyone\n").unwrap();
    tokio::time::sleep(Duration::from_millis(2500)).await;
    assert_eq!(
        call(reqwest::Method::GET, jobs.clone(), &key, None).await.0,
        StatusCode::OK
    );
    assert_eq!(
        call(reqwest::Method::GET, jobs.clone(), "a-key", None)
            .await
            .0,
        StatusCode::OK
    );

    // A removed key is refused once the file is fixed.
    std::fs::write(&s.keys, key_line(&key, Role::Jobs, "ci-runner") + "\n").unwrap();
    wait_for(
        Duration::from_secs(10),
        "the removed key to be refused",
        || {
            let jobs = jobs.clone();
            async move {
                (call(reqwest::Method::GET, jobs, "a-key", None).await.0
                    == StatusCode::UNAUTHORIZED)
                    .then_some(())
            }
        },
    )
    .await;
    assert_eq!(
        call(reqwest::Method::GET, jobs, &key, None).await.0,
        StatusCode::OK
    );
    server.stop();
}

#[cfg(unix)]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sighup_reloads_the_key_file() {
    let s = setup(&[key_line("old-key", Role::Jobs, "one")]);
    let extra = ["--api-keys", s.keys.to_str().unwrap()];
    let server = ServerProcess::start(&s.db, &s.root, &extra);
    let jobs = server.url("/v1/jobs");
    assert_eq!(
        call(reqwest::Method::GET, jobs.clone(), "old-key", None)
            .await
            .0,
        StatusCode::OK
    );

    // Same length, same modification time: only the signal can tell the server.
    let before = std::fs::metadata(&s.keys).unwrap().modified().unwrap();
    let replaced = key_line("new-key", Role::Jobs, "two") + "\n";
    assert_eq!(
        replaced.len() as u64,
        std::fs::metadata(&s.keys).unwrap().len()
    );
    // Written beside it with the old time, then renamed over it: the watch never sees a
    // moment where the time or the size differ.
    let staged = s.keys.with_extension("new");
    std::fs::write(&staged, &replaced).unwrap();
    std::fs::File::options()
        .write(true)
        .open(&staged)
        .unwrap()
        .set_modified(before)
        .unwrap();
    std::fs::rename(&staged, &s.keys).unwrap();
    tokio::time::sleep(Duration::from_millis(2500)).await;
    assert_eq!(
        call(reqwest::Method::GET, jobs.clone(), "new-key", None)
            .await
            .0,
        StatusCode::UNAUTHORIZED,
        "the file watch alone must not have seen this edit"
    );
    let pid = server.child.id() as i32;
    assert_eq!(unsafe { libc::kill(pid, libc::SIGHUP) }, 0);
    wait_for(
        Duration::from_secs(10),
        "SIGHUP to load the new key",
        || {
            let jobs = jobs.clone();
            async move {
                (call(reqwest::Method::GET, jobs, "new-key", None).await.0 == StatusCode::OK)
                    .then_some(())
            }
        },
    )
    .await;
    assert_eq!(
        call(reqwest::Method::GET, jobs, "old-key", None).await.0,
        StatusCode::UNAUTHORIZED
    );
    let log = read(&server.log);
    assert!(
        log.contains("API keys reloaded") && log.contains("SIGHUP"),
        "{log}"
    );
    assert!(
        log.contains("request refused"),
        "refusals are logged: {log}"
    );
    assert!(
        !log.contains("new-key") && !log.contains("old-key"),
        "keys never reach the log"
    );
    let status = server.terminate(Duration::from_secs(20));
    assert!(status.success(), "{status:?}");
}

#[test]
fn the_server_refuses_to_start_open_on_a_network_address_or_with_a_missing_key_file() {
    let dir = tempfile::tempdir().unwrap();
    let serve = |extra: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_scancov"))
            .args(["serve", "--db"])
            .arg(dir.path().join("x.db"))
            .args(extra)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{extra:?} must not start");
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    // Refused before anything is bound or opened: the defaults' ports are never touched.
    let e = serve(&["--grpc-addr", "127.0.0.1:0", "--http-addr", "0.0.0.0:0"]);
    assert!(
        e.contains("0.0.0.0:0 without API keys is refused") && e.contains("--api-keys"),
        "{e}"
    );
    let missing = dir.path().join("nope.txt");
    let e = serve(&["--api-keys", missing.to_str().unwrap()]);
    assert!(e.contains("api key file") && e.contains("nope.txt"), "{e}");
    let bad = dir.path().join("bad.txt");
    std::fs::write(&bad, "my-secret-key admin ops\n").unwrap();
    let e = serve(&["--api-keys", bad.to_str().unwrap()]);
    assert!(e.contains("line 1") && e.contains("sha256:"), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_key_may_have_max_jobs_per_key_active_jobs() {
    use reqwest::Method;
    let mut lines = keys_of_every_role();
    lines.push(key_line("j2-key", Role::Jobs, "labeller-2"));
    let s = setup(&lines);
    let server = start_with(&s, &["--max-jobs-per-key", "1"]);
    // Long enough to stay running while the test submits again.
    let long = || {
        json!({ "labelling": { "sequence": "room", "scenario": "slam", "stride": 1,
                               "samples": 10000 } })
    };
    let jobs = server.url("/v1/jobs");
    let (status, _, first) = call(Method::POST, jobs.clone(), "j-key", Some(long())).await;
    assert_eq!(status, StatusCode::CREATED, "{first}");
    let (status, code, body) = call(Method::POST, jobs.clone(), "j-key", Some(long())).await;
    assert_eq!(
        (status, code.as_str()),
        (StatusCode::TOO_MANY_REQUESTS, "RESOURCE_EXHAUSTED")
    );
    let message = body["error"]["message"].as_str().unwrap();
    assert!(
        message.contains("key `labeller` already has 1 jobs queued or running"),
        "{message}"
    );
    // An evaluation counts too; another key is not held back.
    let evaluation = json!({ "sequence": "room", "model": "localization" });
    let (status, _, _) = call(
        Method::POST,
        server.url("/v1/evaluations"),
        "j-key",
        Some(evaluation),
    )
    .await;
    assert_eq!(status, StatusCode::TOO_MANY_REQUESTS);
    let (status, _, second) = call(Method::POST, jobs.clone(), "j2-key", Some(long())).await;
    assert_eq!(status, StatusCode::CREATED, "{second}");
    // Cancelling frees the slot.
    for (job, key) in [(&first, "j-key"), (&second, "j2-key")] {
        let cancel = server.url(&format!("/v1/jobs/{}/cancel", job["id"]));
        assert_eq!(
            call(Method::POST, cancel, key, None).await.0,
            StatusCode::OK
        );
    }
    let (status, _, third) = call(Method::POST, jobs.clone(), "j-key", Some(submission())).await;
    assert_eq!(status, StatusCode::CREATED, "{third}");
    server.stop();
}
