//! A real `scancov serve` process on free ports with a real SQLite file: labelling end to end over
//! gRPC and REST, bad input, idempotency, cancel, kill -9 and graceful shutdown.

#[path = "support/db.rs"]
mod db;
mod support;

use std::path::Path;
use std::time::{Duration, Instant};

use reqwest::StatusCode;
use serde_json::{Value, json};
use tokio_stream::StreamExt;

use scancov::api::grpc::pb;
use scancov::api::grpc::pb::labelling_service_client::LabellingServiceClient;
use scancov::store::Store;
use support::{Endpoint, Server, ServerProcess, room_sequence, wait_for};

const FRAMES: usize = 12;

fn setup() -> (tempfile::TempDir, std::path::PathBuf, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    room_sequence(&root.join("room"), FRAMES);
    let db = dir.path().join("jobs.db");
    (dir, root, db)
}

async fn post(client: &reqwest::Client, url: String, body: Value) -> (StatusCode, Value) {
    let r = client.post(url).json(&body).send().await.unwrap();
    let status = r.status();
    (status, r.json().await.unwrap())
}

async fn get(client: &reqwest::Client, url: String) -> (StatusCode, Value) {
    let r = client.get(url).send().await.unwrap();
    let status = r.status();
    (status, r.json().await.unwrap_or(Value::Null))
}

async fn job_state(client: &reqwest::Client, server: &impl Endpoint, id: i64) -> Value {
    get(client, server.url(&format!("/v1/jobs/{id}"))).await.1
}

fn labelling(extra: Value) -> Value {
    let mut body = json!({ "sequence": "room", "scenario": "slam", "stride": 1, "samples": 6 });
    for (k, v) in extra.as_object().unwrap() {
        body[k] = v.clone();
    }
    body
}

/// A labelling submission of `spec` under idempotency key `key` ("" for none).
fn labelling_request(key: &str, spec: pb::LabellingSpec) -> pb::SubmitJobRequest {
    pb::SubmitJobRequest {
        idempotency_key: key.into(),
        spec: Some(pb::submit_job_request::Spec::Labelling(spec)),
    }
}

/// A `scancov worker` child process on database `db` with `extra` flags, once it has printed
/// that it runs.
fn worker_process(db: &str, extra: &[&str]) -> std::process::Child {
    use std::io::{BufRead, BufReader};
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_scancov"))
        .args(["worker", "--db", db])
        .args(extra)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(
        line.starts_with("scancov worker workers=") && line.contains(" db="),
        "{line}"
    );
    child
}

/// Sends `signal` (`-TERM`, `-KILL`) to `child` and waits for it to exit.
fn signal(mut child: std::process::Child, signal: &str) -> std::process::ExitStatus {
    std::process::Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status()
        .unwrap();
    child.wait().unwrap()
}

/// Every (state, frames done) a WatchJob stream of job `id` reports, until it ends.
async fn watch_states(
    grpc: &mut LabellingServiceClient<tonic::transport::Channel>,
    id: i64,
) -> Vec<(pb::JobState, u64)> {
    let mut watch = grpc
        .watch_job(pb::WatchJobRequest { id })
        .await
        .unwrap()
        .into_inner();
    let mut seen = Vec::new();
    while let Some(update) = watch.next().await {
        let update = update.unwrap();
        seen.push((update.job_state(), update.progress.unwrap().done));
    }
    seen
}

/// The services gRPC reflection lists, asked in reflection version `$v` (`v1` or `v1alpha`).
macro_rules! reflection_services {
    ($server:expr, $v:ident) => {{
        use tonic_reflection::pb::$v::ServerReflectionRequest;
        use tonic_reflection::pb::$v::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::$v::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::$v::server_reflection_response::MessageResponse;
        let mut client = ServerReflectionClient::new(channel($server).await);
        let request = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut responses = client
            .server_reflection_info(tokio_stream::iter([request]))
            .await
            .unwrap()
            .into_inner();
        let response = responses.next().await.unwrap().unwrap();
        match response.message_response {
            Some(MessageResponse::ListServicesResponse(list)) => list
                .service
                .into_iter()
                .map(|s| s.name)
                .collect::<Vec<String>>(),
            other => panic!("unexpected reflection response {other:?}"),
        }
    }};
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grpc_and_rest_label_a_sequence_end_to_end() {
    let (_dir, root, db) = setup();
    let server = Server::start(&db, &root, &[]);
    let mut grpc = LabellingServiceClient::connect(server.grpc_url())
        .await
        .unwrap();
    // The typed scenario (the v1 text field left empty).
    let spec = pb::LabellingSpec {
        sequence: "room".into(),
        scenario_enum: pb::Scenario::Localization as i32,
        frame_start: Some(2),
        frame_end: Some(9),
        stride: Some(3),
        samples: Some(6),
        seed: Some(3),
        ..Default::default()
    };
    let job = grpc
        .submit_job(labelling_request("", spec))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(job.progress.as_ref().unwrap().total, 3, "frames 2, 5, 8");
    // Typed fields, no JSON parser needed: kind, state and the resolved spec.
    assert_eq!(job.job_kind(), pb::JobKind::Labelling);
    assert_eq!(job.job_state(), pb::JobState::Queued);
    let Some(pb::job::Resolved::Labelling(resolved)) = &job.resolved else {
        panic!("no typed labelling spec: {:?}", job.resolved);
    };
    assert_eq!(
        (resolved.frame_start, resolved.frame_end, resolved.stride),
        (2, 9, 3)
    );
    let label_spec = resolved.label.as_ref().unwrap();
    assert_eq!(label_spec.scenario(), pb::Scenario::Localization);
    assert_eq!((label_spec.samples, label_spec.seed), (6, 3));
    assert_eq!((label_spec.previous_scans, label_spec.next_scans), (10, 20));
    assert_eq!(label_spec.sigma.len(), 6);
    assert_eq!(
        label_spec.start, "reference",
        "the paper's start by default"
    );
    let icp = label_spec.icp.as_ref().unwrap();
    assert_eq!(
        (icp.max_correspondence_distance, icp.max_iterations),
        (2.0, 50)
    );
    assert_eq!(
        icp.kernel.as_ref().unwrap().kind(),
        pb::robust_kernel::Kind::None
    );
    // The deprecated v1 strings are still filled, and agree.
    #[allow(deprecated)]
    {
        assert_eq!(
            (job.kind.as_str(), job.state.as_str()),
            ("labelling", "queued")
        );
        let v1: Value = serde_json::from_str(&job.spec_json).unwrap();
        assert_eq!(v1["label"]["samples"], 6);
    }
    let seen = watch_states(&mut grpc, job.id).await;
    assert_eq!(
        seen.last().unwrap(),
        &(pb::JobState::Succeeded, 3),
        "{seen:?}"
    );
    assert!(
        seen.windows(2).all(|w| w[0].1 <= w[1].1),
        "progress went back: {seen:?}"
    );

    let labels = grpc
        .list_labels(pb::ListLabelsRequest {
            job_id: job.id,
            page_size: 2,
            page_token: String::new(),
            include_samples: true,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(labels.labels.len(), 2);
    assert!(!labels.next_page_token.is_empty());
    let first = &labels.labels[0];
    assert_eq!(
        (first.frame, first.samples, first.covariance.len()),
        (2, 6, 36)
    );
    for i in 0..6 {
        assert!(first.covariance[i * 7] > 0.0, "Y diagonal {i} not positive");
    }
    assert_eq!(first.scenario_enum(), pb::Scenario::Localization);
    assert_eq!(
        first.sample_values.len(),
        6 * 6,
        "n = 6 samples of 6 values"
    );
    assert_eq!(first.mean.len(), 6);
    let stats = first.stats.as_ref().unwrap();
    assert_eq!(stats.runs.len(), 6);
    assert!(stats.runs.iter().all(|r| r.iterations >= 1));
    assert!(stats.window.as_ref().unwrap().scans > 0);
    assert!(stats.map_points > 0 && stats.scan_points > 0);
    assert_eq!(first.label_spec.as_ref().unwrap().samples, 6);
    #[allow(deprecated)]
    {
        let v1: Value = serde_json::from_str(&first.stats_json).unwrap();
        assert_eq!(v1["samples"].as_array().unwrap().len(), 6);
        assert_eq!(first.scenario, "localization");
    }

    // The same labels over REST, paged with the gRPC token.
    let client = reqwest::Client::new();
    let url = server.url(&format!(
        "/v1/jobs/{}/labels?page_token={}",
        job.id, labels.next_page_token
    ));
    let (status, page) = get(&client, url).await;
    assert_eq!(status, StatusCode::OK);
    let rest = page["labels"].as_array().unwrap();
    assert_eq!(rest.len(), 1);
    assert_eq!(rest[0]["frame"], 8);
    assert_eq!(rest[0]["covariance"].as_array().unwrap().len(), 6);
    let (status, all) = get(&client, server.url(&format!("/v1/jobs/{}/labels", job.id))).await;
    assert_eq!(status, StatusCode::OK);
    let y = &all["labels"][0]["covariance"];
    for r in 0..6 {
        for c in 0..6 {
            assert_eq!(
                y[r][c].as_f64().unwrap(),
                first.covariance[r * 6 + c],
                "({r},{c})"
            );
        }
    }

    // Health and reflection.
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel(&server).await);
    let status = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: "scancov.v1.LabellingService".into(),
        })
        .await
        .unwrap()
        .into_inner()
        .status;
    assert_eq!(
        status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );
    let (status, _) = get(&client, server.url("/healthz")).await;
    assert_eq!(status, StatusCode::OK);
    let r = client.get(server.url("/readyz")).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    // Both reflection versions list every service, the Open Inference Protocol's included
    // (grpcurl and Python's grpcio-reflection speak only v1alpha).
    for services in [
        reflection_services!(&server, v1),
        reflection_services!(&server, v1alpha),
    ] {
        for name in [
            "scancov.v1.LabellingService",
            "grpc.health.v1.Health",
            "inference.GRPCInferenceService",
        ] {
            assert!(services.contains(&name.to_string()), "{name}: {services:?}");
        }
    }

    // `start = odometry` travels in the typed spec and is labelled like any job.
    let spec = pb::LabellingSpec {
        sequence: "room".into(),
        scenario_enum: pb::Scenario::Slam as i32,
        frame_start: Some(4),
        frame_end: Some(5),
        samples: Some(2),
        start: "odometry".into(),
        ..Default::default()
    };
    let odometry = grpc
        .submit_job(labelling_request("", spec))
        .await
        .unwrap()
        .into_inner();
    let Some(pb::job::Resolved::Labelling(resolved)) = &odometry.resolved else {
        panic!("no typed labelling spec: {:?}", odometry.resolved);
    };
    assert_eq!(resolved.label.as_ref().unwrap().start, "odometry");
    let seen = watch_states(&mut grpc, odometry.id).await;
    assert_eq!(seen.last(), Some(&(pb::JobState::Succeeded, 1)), "{seen:?}");
}

async fn channel(server: &impl Endpoint) -> tonic::transport::Channel {
    tonic::transport::Endpoint::from_shared(server.grpc_url())
        .unwrap()
        .connect()
        .await
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_gets_a_clear_error_and_writes_nothing() {
    let (dir, root, db) = setup();
    // A sequence with one pose too few, and one without scans.
    let short = root.join("short");
    room_sequence(&short, 3);
    let poses = std::fs::read_to_string(short.join("poses.txt")).unwrap();
    let two: Vec<&str> = poses.lines().take(2).collect();
    std::fs::write(short.join("poses.txt"), two.join("\n") + "\n").unwrap();
    std::fs::create_dir_all(root.join("empty")).unwrap();
    std::fs::create_dir_all(dir.path().join("outside")).unwrap();
    let server = Server::start(&db, &root, &[]);
    let client = reqwest::Client::new();
    let (status, body) = get(&client, server.url("/v1/jobs?page_size=501")).await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    assert!(
        body.to_string().contains("page_size must be ≤ 500"),
        "{body}"
    );
    let cases: Vec<(Value, StatusCode, &str)> = vec![
        (
            labelling(json!({"scenario": "tunnel"})),
            StatusCode::BAD_REQUEST,
            "unknown scenario `tunnel`",
        ),
        (
            labelling(json!({"samples": 1})),
            StatusCode::BAD_REQUEST,
            "samples must be ≥ 2",
        ),
        (
            labelling(json!({"sigma": [1, 1, 0.2, -0.1, 0.1, 0.1]})),
            StatusCode::BAD_REQUEST,
            "sigma.roll",
        ),
        (
            labelling(json!({"sigma": [1, 1]})),
            StatusCode::BAD_REQUEST,
            "sigma needs 6 values",
        ),
        (
            labelling(json!({"sequence": "missing"})),
            StatusCode::NOT_FOUND,
            "not found",
        ),
        (
            labelling(json!({"sequence": "empty"})),
            StatusCode::BAD_REQUEST,
            "no scan directory",
        ),
        (
            labelling(json!({"sequence": "short"})),
            StatusCode::BAD_REQUEST,
            "poses",
        ),
        (
            labelling(json!({"sequence": "../outside"})),
            StatusCode::BAD_REQUEST,
            "outside the data root",
        ),
        (
            labelling(json!({"sequence": root.join("room").display().to_string()})),
            StatusCode::BAD_REQUEST,
            "outside the data root",
        ),
        (
            labelling(json!({"frame_start": 5, "frame_end": 99})),
            StatusCode::BAD_REQUEST,
            "run past",
        ),
        (
            labelling(json!({"stride": 0})),
            StatusCode::BAD_REQUEST,
            "stride",
        ),
        (
            labelling(json!({"samples": 20_000})),
            StatusCode::BAD_REQUEST,
            "samples must be ≤ 10000, got 20000 (this server's max_samples",
        ),
        (
            labelling(json!({"samples": 100_000_000})),
            StatusCode::BAD_REQUEST,
            "samples must be ≤ 1000000",
        ),
        (
            labelling(json!({"sigma": [150, 1, 0.2, 0.1, 0.1, 0.1]})),
            StatusCode::BAD_REQUEST,
            "sigma.x must be ≤ 100 m, got 150 (this server's max_sigma_translation",
        ),
        (
            labelling(json!({"sigma": [1e300, 1, 0.2, 0.1, 0.1, 0.1]})),
            StatusCode::BAD_REQUEST,
            "sigma.x must be ≤ 10000 m",
        ),
        (
            labelling(json!({"start": "truth"})),
            StatusCode::BAD_REQUEST,
            "unknown start `truth` (expected `reference` or `odometry`)",
        ),
        (
            labelling(json!({"scenario": "localization", "start": "odometry"})),
            StatusCode::BAD_REQUEST,
            "start odometry needs the slam window",
        ),
        (
            labelling(json!({"frame_end": 200_001})),
            StatusCode::BAD_REQUEST,
            "200001 frames: at most 100000 per job (split it, or raise the stride) (this \
             server's max_frames_per_job",
        ),
        (
            labelling(json!({"speed": 3})),
            StatusCode::BAD_REQUEST,
            "unknown field `speed`",
        ),
    ];
    for (body, status, needle) in &cases {
        let (got, answer) = post(
            &client,
            server.url("/v1/jobs"),
            json!({ "labelling": body }),
        )
        .await;
        let message = answer["error"]["message"].as_str().unwrap_or_default();
        assert_eq!(got, *status, "{body}: {answer}");
        assert!(
            message.contains(needle),
            "{body}: `{message}` lacks `{needle}`"
        );
    }
    let r = client
        .post(server.url("/v1/jobs"))
        .header("content-type", "application/json")
        .body("{\"labelling\": {")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::BAD_REQUEST);
    let body: Value = r.json().await.unwrap();
    assert!(
        body["error"]["message"]
            .as_str()
            .unwrap()
            .contains("malformed JSON"),
        "{body}"
    );
    // One byte over the 1 MiB limit. The server answers from the Content-Length and closes
    // without reading the body, so the client can see a broken pipe or a reset before it reads
    // the 413 (a race of the transport, not of the server's answer): retry those, each on a
    // fresh connection; any answer that arrives must be the 413.
    let too_big = "x".repeat((1 << 20) + 1);
    let mut attempts = 0;
    let r = loop {
        attempts += 1;
        let sent = reqwest::Client::new()
            .post(server.url("/v1/jobs"))
            .header("content-type", "application/json")
            .body(too_big.clone())
            .send()
            .await;
        match sent {
            Ok(r) => break r,
            Err(e) if e.is_request() && attempts < 20 => continue,
            Err(e) => panic!("no answer to an oversized body after {attempts} tries: {e:?}"),
        }
    };
    assert_eq!(r.status(), StatusCode::PAYLOAD_TOO_LARGE);
    // tower-http's 413 and the router's 405 carry the same JSON error body as everything else.
    let body: Value = r.json().await.expect("a JSON 413 body");
    assert_eq!(body["error"]["code"], "RESOURCE_EXHAUSTED", "{body}");
    assert!(
        body["error"]["message"].as_str().unwrap().contains("limit"),
        "{body}"
    );
    // The server closes the connection after a 413 without reading the body; a pooled client
    // may not have seen the close yet and would resend on it (hyper's IncompleteMessage): the
    // requests after it get a fresh connection.
    let client = reqwest::Client::new();
    let r = client.put(server.url("/v1/jobs/1")).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::METHOD_NOT_ALLOWED);
    let body: Value = r.json().await.expect("a JSON 405 body");
    assert_eq!(body["error"]["code"], "UNIMPLEMENTED", "{body}");
    for path in ["/v1/jobs/41", "/v1/jobs/41/labels"] {
        let (status, body) = get(&client, server.url(path)).await;
        assert_eq!(status, StatusCode::NOT_FOUND, "{path}: {body}");
        assert!(
            body["error"]["message"]
                .as_str()
                .unwrap()
                .contains("no job with id 41")
        );
    }
    let (status, _) = get(&client, server.url("/v1/jobs/abc")).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    let r = client
        .delete(server.url("/v1/jobs/41"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::NOT_FOUND);
    let (status, _) = post(&client, server.url("/v1/jobs/41/cancel"), json!({})).await;
    assert_eq!(status, StatusCode::NOT_FOUND);

    // The same over gRPC.
    let mut grpc = LabellingServiceClient::connect(server.grpc_url())
        .await
        .unwrap();
    let base = pb::LabellingSpec {
        sequence: "room".into(),
        scenario: "slam".into(),
        ..Default::default()
    };
    let cases = [
        (
            pb::LabellingSpec {
                scenario: "tunnel".into(),
                ..base.clone()
            },
            tonic::Code::InvalidArgument,
        ),
        (
            pb::LabellingSpec {
                samples: Some(1),
                ..base.clone()
            },
            tonic::Code::InvalidArgument,
        ),
        (
            pb::LabellingSpec {
                sigma: vec![1.0, 1.0, 0.2, 0.1, -1.0, 0.1],
                ..base.clone()
            },
            tonic::Code::InvalidArgument,
        ),
        (
            pb::LabellingSpec {
                sequence: "missing".into(),
                ..base.clone()
            },
            tonic::Code::NotFound,
        ),
        (
            pb::LabellingSpec {
                sequence: "short".into(),
                ..base.clone()
            },
            tonic::Code::InvalidArgument,
        ),
        (
            pb::LabellingSpec {
                sequence: "../outside".into(),
                ..base.clone()
            },
            tonic::Code::InvalidArgument,
        ),
        (
            pb::LabellingSpec {
                start: "truth".into(),
                ..base.clone()
            },
            tonic::Code::InvalidArgument,
        ),
    ];
    for (spec, code) in cases {
        let e = grpc
            .submit_job(labelling_request("", spec.clone()))
            .await
            .unwrap_err();
        assert_eq!(e.code(), code, "{spec:?}: {}", e.message());
        assert!(!e.message().is_empty());
    }
    let e = grpc
        .submit_job(pb::SubmitJobRequest {
            idempotency_key: String::new(),
            spec: None,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    let e = grpc
        .get_job(pb::GetJobRequest { id: 41 })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::NotFound);
    let e = grpc
        .watch_job(pb::WatchJobRequest { id: 41 })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::NotFound);
    let e = grpc
        .delete_job(pb::DeleteJobRequest { id: 41 })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::NotFound);

    // Nothing was written.
    let (_, jobs) = get(&client, server.url("/v1/jobs")).await;
    assert_eq!(jobs["jobs"].as_array().unwrap().len(), 0, "{jobs}");
}

/// The bounds are settings: a server started with wider ones accepts what the defaults refuse,
/// and still refuses beyond them (no workers: the accepted job is only queued).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn operators_can_widen_the_bounds() {
    let (_dir, root, db) = setup();
    let server = Server::start(
        &db,
        &root,
        &[
            "--workers",
            "0",
            "--max-samples",
            "20000",
            "--max-sigma-translation",
            "200",
            "--max-frames-per-job",
            "5",
        ],
    );
    let client = reqwest::Client::new();
    let wide = labelling(
        json!({"samples": 20_000, "sigma": [150, 1, 0.2, 0.1, 0.1, 0.1],
                                "frame_end": 5}),
    );
    let (status, job) = post(
        &client,
        server.url("/v1/jobs"),
        json!({ "labelling": wide }),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{job}");
    assert_eq!(job["spec"]["label"]["samples"], 20_000, "{job}");
    assert_eq!(job["state"], "queued", "{job}");
    for (extra, needle) in [
        (
            json!({"samples": 20_001, "frame_end": 5}),
            "samples must be ≤ 20000",
        ),
        (
            json!({"sigma": [201, 1, 0.2, 0.1, 0.1, 0.1], "frame_end": 5}),
            "sigma.x must be ≤ 200 m",
        ),
        // Narrowed too: 6 frames are over this server's 5.
        (json!({"frame_end": 6}), "at most 5 per job"),
    ] {
        let (status, answer) = post(
            &client,
            server.url("/v1/jobs"),
            json!({ "labelling": labelling(extra) }),
        )
        .await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{answer}");
        let message = answer["error"]["message"].as_str().unwrap();
        assert!(message.contains(needle), "`{message}` lacks `{needle}`");
    }
    // A limit above the core's ceiling is refused at start, naming the setting.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_scancov"))
        .args(["serve", "--db"])
        .arg(&db)
        .arg("--data-root")
        .arg(&root)
        .args(["--max-samples", "2000000"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("max_samples must be in 2..=1000000"),
        "{stderr}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn resubmitting_with_the_same_key_returns_the_same_job() {
    let (_dir, root, db) = setup();
    let server = Server::start(&db, &root, &[]);
    let client = reqwest::Client::new();
    let body =
        json!({ "idempotency_key": "batch-7", "labelling": labelling(json!({"frame_end": 4})) });
    let (status, first) = post(&client, server.url("/v1/jobs"), body.clone()).await;
    assert_eq!(status, StatusCode::CREATED, "{first}");
    let (status, again) = post(&client, server.url("/v1/jobs"), body).await;
    assert_eq!(status, StatusCode::OK, "{again}");
    assert_eq!(first["id"], again["id"]);
    let other =
        json!({ "idempotency_key": "batch-7", "labelling": labelling(json!({"frame_end": 5})) });
    let (status, conflict) = post(&client, server.url("/v1/jobs"), other).await;
    assert_eq!(status, StatusCode::CONFLICT, "{conflict}");
    assert_eq!(conflict["error"]["code"], "ALREADY_EXISTS");
    // And over gRPC, the same key gives the same job.
    let mut grpc = LabellingServiceClient::connect(server.grpc_url())
        .await
        .unwrap();
    let spec = pb::LabellingSpec {
        sequence: "room".into(),
        scenario: "slam".into(),
        frame_end: Some(4),
        stride: Some(1),
        samples: Some(6),
        ..Default::default()
    };
    let job = grpc
        .submit_job(labelling_request("batch-7", spec))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(Value::from(job.id), first["id"]);
    let (_, jobs) = get(&client, server.url("/v1/jobs")).await;
    assert_eq!(jobs["jobs"].as_array().unwrap().len(), 1);
}

/// Two API nodes (no workers) on one PostgreSQL database (issue 17): a job submitted on one is
/// listed on the other, and its idempotency key holds across them — the same job id back, a
/// different spec refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_api_nodes_on_one_postgres_database_share_jobs_and_idempotency() {
    let Some((pg, store)) = db::postgres().await else {
        return;
    };
    store.close().await;
    let url = pg.postgres_url().unwrap();
    let (_dir, root, _) = setup();
    let a = Server::start(Path::new(&url), &root, &["--workers", "0"]);
    let b = Server::start(Path::new(&url), &root, &["--workers", "0"]);
    let client = reqwest::Client::new();
    let body =
        json!({ "idempotency_key": "fleet-3", "labelling": labelling(json!({"frame_end": 4})) });
    let (status, first) = post(&client, a.url("/v1/jobs"), body.clone()).await;
    assert_eq!(status, StatusCode::CREATED, "{first}");
    let (status, again) = post(&client, b.url("/v1/jobs"), body).await;
    assert_eq!(status, StatusCode::OK, "{again}");
    assert_eq!(first["id"], again["id"]);
    let (status, seen) = get(&client, b.url(&format!("/v1/jobs/{}", first["id"]))).await;
    assert_eq!(status, StatusCode::OK, "{seen}");
    assert_eq!(seen["state"], "queued", "no node runs workers: {seen}");
    let other =
        json!({ "idempotency_key": "fleet-3", "labelling": labelling(json!({"frame_end": 5})) });
    let (status, conflict) = post(&client, b.url("/v1/jobs"), other).await;
    assert_eq!(status, StatusCode::CONFLICT, "{conflict}");
    let (_, jobs) = get(&client, a.url("/v1/jobs")).await;
    assert_eq!(jobs["jobs"].as_array().unwrap().len(), 1);
}

/// `scancov worker` (issue 17): an API node with no workers queues a job on PostgreSQL, a worker
/// process on the same database — its data root mounted at another path — labels every frame,
/// and SIGTERM stops it cleanly.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_process_labels_what_an_api_node_queues_on_postgres() {
    let Some((pg, store)) = db::postgres().await else {
        return;
    };
    let url = pg.postgres_url().unwrap();
    let (dir, root, _) = setup();
    let api = Server::start(Path::new(&url), &root, &["--workers", "0"]);
    let client = reqwest::Client::new();
    let body = json!({ "labelling": labelling(json!({"frame_end": 3})) });
    let (status, job) = post(&client, api.url("/v1/jobs"), body).await;
    assert_eq!(status, StatusCode::CREATED, "{job}");
    let id = job["id"].as_i64().unwrap();

    // The worker's host mounts the data root elsewhere: the API node's copy is gone, so the job
    // succeeds only if the worker reads DIR/<sequence> under its own --data-root.
    let elsewhere = dir.path().join("mounted-here");
    room_sequence(&elsewhere.join("room"), FRAMES);
    std::fs::remove_dir_all(root.join("room")).unwrap();
    let worker = worker_process(
        &url,
        &["--threads", "1", "--data-root", elsewhere.to_str().unwrap()],
    );
    let done = wait_for(
        Duration::from_secs(120),
        "the worker to finish the job",
        || async {
            let view = job_state(&client, &api, id).await;
            (view["state"] != "queued" && view["state"] != "running").then_some(view)
        },
    )
    .await;
    assert_eq!(done["state"], "succeeded", "{done}");
    let labels = store.list_labels(id, None, 100).await.unwrap();
    assert_eq!(
        labels.len() as i64,
        done["progress"]["total"].as_i64().unwrap()
    );
    assert_eq!(store.lease_owners().await.unwrap(), Vec::<String>::new());

    let status = signal(worker, "-TERM");
    assert!(status.success(), "the worker exited with {status}");
}

/// `scancov worker` refuses bad flags and an unreachable database with a message naming the
/// problem (the password redacted), before claiming anything.
#[test]
fn a_worker_refuses_bad_flags_and_an_unreachable_database() {
    let run = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_scancov"))
            .arg("worker")
            .args(args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} was accepted");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("q.db");
    let db = db.to_str().unwrap();
    assert!(run(&["--db", db, "--workers", "0"]).contains("--workers must be at least 1"));
    assert!(run(&["--db", db, "--lease-seconds", "NaN"]).contains("--lease-seconds must be in"));
    assert!(run(&["--db", db, "--max-attempts", "0"]).contains("--max-attempts must be"));
    // Port 1 refuses connections: the error names the database, never its password.
    let err = run(&["--db", "postgres://scancov:s3cret@127.0.0.1:1/queue"]);
    assert!(
        err.contains("postgres://scancov:***@127.0.0.1:1/queue"),
        "{err}"
    );
    assert!(!err.contains("s3cret"), "{err}");
}

/// A cancel on an API node reaches a worker process on another connection through PostgreSQL's
/// NOTIFY: the worker leaves a frame of 10 000 samples within 3 s, well before its next
/// heartbeat (lease 30 s: every 10 s) could have told it, and takes the next job.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cancel_on_an_api_node_stops_a_remote_worker_at_once() {
    let Some((pg, _store)) = db::postgres().await else {
        return;
    };
    let url = pg.postgres_url().unwrap();
    let (_dir, root, _) = setup();
    let api = Server::start(Path::new(&url), &root, &["--workers", "0"]);
    let worker = worker_process(&url, &["--lease-seconds", "30"]);
    let client = reqwest::Client::new();
    let big =
        json!({ "labelling": labelling(json!({"samples": 10000, "scenario": "localization"})) });
    let (status, job) = post(&client, api.url("/v1/jobs"), big).await;
    assert_eq!(status, StatusCode::CREATED, "{job}");
    let id = job["id"].as_i64().unwrap();
    wait_for(
        Duration::from_secs(30),
        "the worker to start the job",
        || async { (job_state(&client, &api, id).await["state"] == "running").then_some(()) },
    )
    .await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (status, cancelled) = post(
        &client,
        api.url(&format!("/v1/jobs/{id}/cancel")),
        json!({}),
    )
    .await;
    assert_eq!(
        (status, &cancelled["state"]),
        (StatusCode::OK, &json!("cancelled"))
    );
    let cancelled_at = Instant::now();
    // One worker: the next job starts only once the cancelled frame has stopped.
    let small = json!({ "labelling": labelling(json!({"frame_start": 1, "frame_end": 2})) });
    let (_, next) = post(&client, api.url("/v1/jobs"), small).await;
    let next_id = next["id"].as_i64().unwrap();
    wait_for(
        Duration::from_secs(3),
        "the worker to leave the cancelled frame",
        || async { (job_state(&client, &api, next_id).await["state"] != "queued").then_some(()) },
    )
    .await;
    assert!(cancelled_at.elapsed() < Duration::from_secs(3));
    assert_eq!(job_state(&client, &api, id).await["progress"]["done"], 0);
    assert!(signal(worker, "-TERM").success());
}

/// Many worker processes on one PostgreSQL queue (issue 17): three workers label a 32-frame job;
/// one is killed with `kill -9` mid-frame and another started, one is stopped with SIGTERM
/// mid-frame. Every frame is labelled exactly once, the killed frame is attempted twice (taken
/// over when its 2 s lease expires), the SIGTERM'd frame is handed back without counting, and no
/// item is left leased.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn worker_processes_survive_kill_and_sigterm_with_every_frame_labelled_once() {
    use std::process::Child;

    const JOB_FRAMES: usize = 32;
    let Some((pg, store)) = db::postgres().await else {
        return;
    };
    let url = pg.postgres_url().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    room_sequence(&root.join("room"), JOB_FRAMES);
    let api = Server::start(Path::new(&url), &root, &["--workers", "0"]);
    let start_worker = || worker_process(&url, &["--lease-seconds", "2", "--threads", "1"]);
    let mut workers: Vec<Child> = (0..3).map(|_| start_worker()).collect();
    let client = reqwest::Client::new();
    let body = json!({ "labelling": labelling(json!({"frame_end": JOB_FRAMES, "samples": 20})) });
    let (status, job) = post(&client, api.url("/v1/jobs"), body).await;
    assert_eq!(status, StatusCode::CREATED, "{job}");
    let id = job["id"].as_i64().unwrap();
    let total = job["progress"]["total"].as_i64().unwrap();
    assert!(total >= 30, "{job}");

    // The item a worker process holds now, and that process's index in `workers`.
    let held = |store: Store, workers: Vec<u32>| async move {
        wait_for(
            Duration::from_secs(60),
            "a worker to hold an item",
            || async {
                for owner in store.lease_owners().await.unwrap() {
                    let pid: u32 = owner.split('/').nth(1)?.parse().ok()?;
                    if let Some(i) = workers.iter().position(|&p| p == pid) {
                        return Some((i, owner));
                    }
                }
                None
            },
        )
        .await
    };
    let leased_items = |store: Store, owner: String| async move {
        sqlx::query_scalar::<_, i64>(
            "SELECT item FROM work_items WHERE lease_owner = $1 AND state = 'leased'",
        )
        .bind(owner)
        .fetch_all(store.pool())
        .await
        .unwrap()
    };

    let (victim, owner) = held(store.clone(), workers.iter().map(Child::id).collect()).await;
    signal(workers.remove(victim), "-KILL");
    let killed = leased_items(store.clone(), owner).await;
    assert_eq!(
        killed.len(),
        1,
        "the killed worker held one item: {killed:?}"
    );
    workers.push(start_worker());

    let (stopped, owner) = held(store.clone(), workers.iter().map(Child::id).collect()).await;
    assert!(signal(workers.remove(stopped), "-TERM").success());
    assert_eq!(
        leased_items(store.clone(), owner).await,
        Vec::<i64>::new(),
        "handed back"
    );

    let done = wait_for(Duration::from_secs(180), "the job to finish", || async {
        let view = job_state(&client, &api, id).await;
        (view["state"] != "queued" && view["state"] != "running").then_some(view)
    })
    .await;
    assert_eq!(done["state"], "succeeded", "{done}");
    let labels = store.list_labels(id, None, 1000).await.unwrap();
    let mut frames: Vec<i64> = labels.iter().map(|l| l.frame).collect();
    frames.sort_unstable();
    frames.dedup();
    assert_eq!((labels.len() as i64, frames.len() as i64), (total, total));
    let item = store.work_item(id, killed[0]).await.unwrap().unwrap();
    assert_eq!(
        (item.state.as_str(), item.attempts),
        ("done", 2),
        "the killed frame"
    );
    // One attempt per frame, plus the killed one's second; the SIGTERM'd one did not count.
    let job = store.get_job(id).await.unwrap().unwrap();
    assert_eq!(job.attempts, total + 1);
    assert_eq!(store.lease_owners().await.unwrap(), Vec::<String>::new());
    for w in workers {
        assert!(signal(w, "-TERM").success());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_stops_work_promptly_and_delete_removes_the_labels() {
    let (_dir, root, db) = setup();
    let server = Server::start(&db, &root, &[]);
    let client = reqwest::Client::new();
    // The most samples a job may ask for, so that finishing the frame would take many seconds: a
    // worker that left it within 3 s stopped it (a limit with room for a loaded 2-core machine).
    let big =
        json!({ "labelling": labelling(json!({"samples": 10000, "scenario": "localization"})) });
    let (status, job) = post(&client, server.url("/v1/jobs"), big).await;
    assert_eq!(status, StatusCode::CREATED, "{job}");
    let id = job["id"].as_i64().unwrap();
    wait_for(Duration::from_secs(30), "the job to start", || async {
        (job_state(&client, &server, id).await["state"] == "running").then_some(())
    })
    .await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (status, cancelled) = post(
        &client,
        server.url(&format!("/v1/jobs/{id}/cancel")),
        json!({}),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{cancelled}");
    assert_eq!(cancelled["state"], "cancelled");
    let cancelled_at = Instant::now();
    // With one worker, the next job can only start once the cancelled frame has stopped.
    let small = json!({ "labelling": labelling(json!({"frame_start": 1, "frame_end": 2})) });
    let (_, next) = post(&client, server.url("/v1/jobs"), small).await;
    let next_id = next["id"].as_i64().unwrap();
    wait_for(
        Duration::from_secs(3),
        "the worker to leave the cancelled frame",
        || async {
            (job_state(&client, &server, next_id).await["state"] != "queued").then_some(())
        },
    )
    .await;
    assert!(cancelled_at.elapsed() < Duration::from_secs(3));
    let after = job_state(&client, &server, id).await;
    assert_eq!(after["state"], "cancelled");
    assert_eq!(after["progress"]["done"], 0, "{after}");
    let (status, again) = post(
        &client,
        server.url(&format!("/v1/jobs/{id}/cancel")),
        json!({}),
    )
    .await;
    assert_eq!(
        (status, &again["state"]),
        (StatusCode::OK, &json!("cancelled"))
    );

    wait_for(Duration::from_secs(60), "the small job", || async {
        (job_state(&client, &server, next_id).await["state"] == "succeeded").then_some(())
    })
    .await;
    let (status, _) = post(
        &client,
        server.url(&format!("/v1/jobs/{next_id}/cancel")),
        json!({}),
    )
    .await;
    assert_eq!(
        status,
        StatusCode::CONFLICT,
        "a finished job cannot be cancelled"
    );
    let r = client
        .delete(server.url(&format!("/v1/jobs/{next_id}")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let body: Value = r.json().await.unwrap();
    assert_eq!(body["labels_deleted"], 1);
    let (status, _) = get(&client, server.url(&format!("/v1/jobs/{next_id}/labels"))).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
}

/// Work items of `job` leased right now.
async fn leased_in_db(db: &Path, job: i64) -> i64 {
    let store = Store::open(db).await.unwrap();
    let n = sqlx::query_scalar(
        "SELECT COUNT(*) FROM work_items WHERE job_id = $1 AND state = 'leased'",
    )
    .bind(job)
    .fetch_one(store.pool())
    .await
    .unwrap();
    store.close().await;
    n
}

async fn labels_in_db(db: &Path, job: i64) -> Vec<i64> {
    let store = Store::open(db).await.unwrap();
    let frames = store
        .job_labels(job)
        .await
        .unwrap()
        .iter()
        .map(|l| l.frame)
        .collect();
    store.close().await;
    frames
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_server_restarts_and_labels_every_frame_exactly_once() {
    let (_dir, root, db) = setup();
    // The default 30 s lease: the restarted server hands back the dead process's frame at once
    // (same host, its pid gone) instead of waiting for the lease.
    let server = ServerProcess::start(&db, &root, &[]);
    let client = reqwest::Client::new();
    let body = json!({ "labelling": labelling(json!({"samples": 40})) });
    let (_, job) = post(&client, server.url("/v1/jobs"), body).await;
    let id = job["id"].as_i64().unwrap();
    let total = job["progress"]["total"].as_u64().unwrap();
    assert_eq!(total as usize, FRAMES - 1, "frame 0 has no slam map");
    // Kill while a frame is leased (the worker leases the next frame right after finishing one;
    // a kill in that gap would leave nothing to hand back, so wait until the store shows a lease).
    wait_for(
        Duration::from_secs(60),
        "two frames and one leased",
        || async {
            let done = job_state(&client, &server, id).await["progress"]["done"]
                .as_u64()
                .unwrap();
            (done >= 2 && leased_in_db(&db, id).await > 0).then_some(())
        },
    )
    .await;
    server.kill9();
    assert_eq!(
        leased_in_db(&db, id).await,
        1,
        "the kill landed between two frames"
    );
    let before = labels_in_db(&db, id).await;
    assert!(
        before.len() >= 2 && before.len() < total as usize,
        "{before:?}"
    );

    let restarted = Instant::now();
    let server = ServerProcess::start(&db, &root, &[]);
    let finished = wait_for(Duration::from_secs(120), "the job to finish", || async {
        let j = job_state(&client, &server, id).await;
        (j["state"] != "running" && j["state"] != "queued").then_some(j)
    })
    .await;
    assert_eq!(finished["state"], "succeeded", "{finished}");
    assert_eq!(finished["progress"]["done"].as_u64(), Some(total));
    let mut frames = labels_in_db(&db, id).await;
    let n = frames.len();
    frames.sort();
    frames.dedup();
    assert_eq!(frames.len(), n, "a frame was labelled twice");
    assert_eq!(frames, (1..FRAMES as i64).collect::<Vec<_>>());
    // Handed back at start-up (not after its 30 s lease): timing alone cannot show it on a
    // loaded 2-core machine, the restarted server's own account does.
    let log = support::read(&server.log);
    assert!(
        log.contains("handed back work items of a crashed process on this host")
            && log.contains("rescued=1"),
        "the killed server's frame was not handed back at start-up: {log}"
    );
    eprintln!(
        "restart to finish: {:.1} s",
        restarted.elapsed().as_secs_f64()
    );
    // The frame in flight at the kill was attempted again.
    let store = Store::open(&db).await.unwrap();
    let retried: i64 =
        sqlx::query_scalar("SELECT COUNT(*) FROM work_items WHERE job_id = $1 AND attempts > 1")
            .bind(id)
            .fetch_one(store.pool())
            .await
            .unwrap();
    assert!(retried >= 1, "no item was rescued");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_hands_running_work_back_and_a_restart_finishes_it() {
    let (_dir, root, db) = setup();
    let server = ServerProcess::start(&db, &root, &[]);
    let client = reqwest::Client::new();
    let body = json!({ "labelling": labelling(json!({"samples": 150, "frame_end": 3})) });
    let (_, job) = post(&client, server.url("/v1/jobs"), body).await;
    let id = job["id"].as_i64().unwrap();
    wait_for(Duration::from_secs(30), "the job to start", || async {
        (job_state(&client, &server, id).await["state"] == "running").then_some(())
    })
    .await;
    let log = server.log.clone();
    let status = server.terminate(Duration::from_secs(10));
    assert!(
        status.success(),
        "exit status {status:?}: {}",
        support::read(&log)
    );
    let store = Store::open(&db).await.unwrap();
    let leased: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM work_items WHERE state = 'leased'")
        .fetch_one(store.pool())
        .await
        .unwrap();
    assert_eq!(leased, 0, "an item was left leased");
    store.close().await;
    let server = Server::start(&db, &root, &[]);
    let finished = wait_for(Duration::from_secs(120), "the job to finish", || async {
        let j = job_state(&client, &server, id).await;
        (j["state"] == "succeeded").then_some(j)
    })
    .await;
    assert_eq!(finished["progress"]["done"], 2);
}
