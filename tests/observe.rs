//! What an operator observes on the real server. `GET /metrics`: request counts and latency
//! histograms per route and status on both transports, auth refusals, prediction stages and
//! batch sizes, model states, jobs by state, work-item outcomes and the labelling rate — each
//! checked after the traffic that must have produced it. Request ids on both transports and
//! `log_format = json` lines that carry them.

mod support;

use std::time::Duration;

use reqwest::StatusCode;
use serde_json::json;

use scancov::api::grpc::pb;
use scancov::api::grpc::pb::covariance_service_client::CovarianceServiceClient;
use scancov::auth::{Role, key_line};
use support::models::{box_scan, pack, put_model};
use support::{Endpoint, Server, ServerProcess, read, room_sequence, wait_for};

/// The value of the sample `name{labels}` whose labels include every `want` pair.
fn sample(text: &str, name: &str, want: &[(&str, &str)]) -> Option<f64> {
    text.lines().find_map(|line| {
        let (head, value) = line.rsplit_once(' ')?;
        let (metric, labels) = match head.split_once('{') {
            Some((m, l)) => (m, l.trim_end_matches('}')),
            None => (head, ""),
        };
        (metric == name
            && want
                .iter()
                .all(|(k, v)| labels.split(',').any(|l| l == format!("{k}=\"{v}\""))))
        .then(|| value.parse().ok())?
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_count_what_the_server_did() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    room_sequence(&root.join("room"), 4);
    let models = dir.path().join("models");
    put_model(&models, "localization", 1, "linear.onnx");
    put_model(&models, "broken", 1, "corrupt.onnx");
    let keys = dir.path().join("keys.txt");
    std::fs::write(&keys, key_line("k", Role::Admin, "ops") + "\n").unwrap();
    let server = Server::start(
        &dir.path().join("jobs.db"),
        &root,
        &[
            "--models",
            models.to_str().unwrap(),
            "--api-keys",
            keys.to_str().unwrap(),
        ],
    );
    let http = reqwest::Client::new();

    // /metrics needs no key.
    let r = http.get(server.url("/metrics")).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    assert!(
        r.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/plain")
    );

    // Traffic: a refused call, three predictions, a labelling job run to the end.
    let refused = http.get(server.url("/v1/models")).send().await.unwrap();
    assert_eq!(refused.status(), StatusCode::UNAUTHORIZED);
    let mut grpc = CovarianceServiceClient::connect(server.grpc_url())
        .await
        .unwrap();
    for _ in 0..3 {
        let mut request = tonic::Request::new(pb::PredictRequest {
            scan: Some(pb::Scan {
                data: pack(&box_scan(1.0, 2000), false),
                layout: pb::PointLayout::Xyz as i32,
                stride: 0,
                ..Default::default()
            }),
            ..Default::default()
        });
        request
            .metadata_mut()
            .insert("authorization", "Bearer k".parse().unwrap());
        grpc.predict(request).await.unwrap();
    }
    let job: serde_json::Value = http
        .post(server.url("/v1/jobs"))
        .bearer_auth("k")
        .json(
            &json!({ "labelling": { "sequence": "room", "scenario": "slam", "stride": 1,
                                      "samples": 2, "frame_start": 1, "frame_end": 3 } }),
        )
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let id = job["id"].as_i64().unwrap();
    let frames = job["progress"]["total"].as_f64().unwrap();
    assert!(frames >= 2.0, "{job}");
    wait_for(Duration::from_secs(60), "the job to succeed", || {
        let (http, url) = (http.clone(), server.url(&format!("/v1/jobs/{id}")));
        async move {
            let job: serde_json::Value = http
                .get(url)
                .bearer_auth("k")
                .send()
                .await
                .ok()?
                .json()
                .await
                .ok()?;
            (job["state"] == "succeeded").then_some(())
        }
    })
    .await;
    http.get(server.url("/v1/jobs/424242"))
        .bearer_auth("k")
        .send()
        .await
        .unwrap();

    let text = http
        .get(server.url("/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    let at_least = |name: &str, labels: &[(&str, &str)], min: f64| {
        let v = sample(&text, name, labels)
            .unwrap_or_else(|| panic!("no {name} {labels:?} in\n{text}"));
        assert!(v >= min, "{name} {labels:?} = {v} < {min}");
        v
    };
    let predict = ("route", "/scancov.v1.CovarianceService/Predict");
    at_least(
        "scancov_requests_total",
        &[("transport", "grpc"), predict, ("status", "OK")],
        3.0,
    );
    // Real histograms, not summaries.
    let le = at_least(
        "scancov_request_duration_seconds_bucket",
        &[predict, ("le", "+Inf")],
        3.0,
    );
    assert_eq!(
        le,
        sample(&text, "scancov_request_duration_seconds_count", &[predict]).unwrap()
    );
    let job_route = ("route", "/v1/jobs/{id}");
    at_least(
        "scancov_requests_total",
        &[("transport", "rest"), job_route, ("status", "200")],
        1.0,
    );
    at_least(
        "scancov_requests_total",
        &[job_route, ("status", "404")],
        1.0,
    );
    at_least(
        "scancov_requests_total",
        &[("route", "/v1/models"), ("status", "401")],
        1.0,
    );
    at_least("scancov_auth_refusals_total", &[("reason", "missing")], 1.0);
    let model = ("model", "localization");
    at_least(
        "scancov_inference_batch_size_bucket",
        &[model, ("le", "+Inf")],
        3.0,
    );
    for stage in ["preprocess", "queue", "run", "request"] {
        let name = format!("scancov_inference_{stage}_duration_seconds_count");
        at_least(&name, &[model], 3.0);
    }
    assert_eq!(
        sample(&text, "scancov_inference_queue_depth", &[]),
        Some(0.0)
    );
    assert_eq!(sample(&text, "scancov_model_ready", &[model]), Some(1.0));
    assert_eq!(
        sample(&text, "scancov_model_ready", &[("model", "broken")]),
        Some(0.0)
    );
    let failed = [("model", "broken"), ("state", "failed")];
    assert_eq!(sample(&text, "scancov_model_versions", &failed), Some(1.0));
    at_least(
        "scancov_model_requests_total",
        &[model, ("version", "1")],
        3.0,
    );
    let labelling = ("kind", "labelling");
    assert_eq!(
        sample(&text, "scancov_jobs", &[labelling, ("state", "succeeded")]),
        Some(1.0)
    );
    assert_eq!(
        sample(&text, "scancov_jobs", &[labelling, ("state", "queued")]),
        Some(0.0)
    );
    at_least(
        "scancov_work_items_total",
        &[labelling, ("outcome", "leased")],
        frames,
    );
    at_least(
        "scancov_work_items_total",
        &[labelling, ("outcome", "done")],
        frames,
    );
    assert_eq!(
        sample(&text, "scancov_work_items_done_per_minute", &[labelling]),
        Some(frames)
    );
    assert_eq!(sample(&text, "scancov_work_items_leased", &[]), Some(0.0));
    // Raw paths never become labels: an id in the URL is the route pattern.
    assert!(!text.contains("424242"), "a raw path leaked into a label");
    server.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn request_ids_come_back_and_json_logs_carry_them() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    std::fs::create_dir_all(&root).unwrap();
    let keys = dir.path().join("keys.txt");
    std::fs::write(&keys, key_line("k", Role::Admin, "ops") + "\n").unwrap();
    let flags = ["--api-keys", keys.to_str().unwrap(), "--log-format", "json"];
    let server = ServerProcess::start(&dir.path().join("jobs.db"), &root, &flags);
    let http = reqwest::Client::new();

    // The client's id is echoed (on a refusal too); a missing or unusable one is replaced.
    let r = http
        .get(server.url("/v1/jobs"))
        .header("x-request-id", "trip-42/frame-7")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    assert_eq!(r.headers()["x-request-id"], "trip-42/frame-7");
    let mut fresh = Vec::new();
    for given in [None, Some("has space"), Some(&"x".repeat(65)[..])] {
        let mut request = http.get(server.url("/healthz"));
        if let Some(g) = given {
            request = request.header("x-request-id", g);
        }
        let r = request.send().await.unwrap();
        let id = r.headers()["x-request-id"].to_str().unwrap().to_string();
        assert!(
            id.len() == 16 && id.bytes().all(|b| b.is_ascii_hexdigit()),
            "{given:?} → {id}"
        );
        fresh.push(id);
    }
    assert!(fresh[0] != fresh[1] && fresh[1] != fresh[2], "{fresh:?}");
    let mut grpc = CovarianceServiceClient::connect(server.grpc_url())
        .await
        .unwrap();
    let mut request = tonic::Request::new(pb::ListModelsRequest {});
    request
        .metadata_mut()
        .insert("x-request-id", "grpc-call-1".parse().unwrap());
    let e = grpc.list_models(request).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unauthenticated);
    assert_eq!(e.metadata().get("x-request-id").unwrap(), "grpc-call-1");

    // Every line is one JSON object; the refusals name their request ids.
    let log = wait_for(Duration::from_secs(10), "both refusals in the log", || {
        let log = read(&server.log);
        async move { (log.contains("grpc-call-1") && log.contains("trip-42")).then_some(log) }
    })
    .await;
    let mut refusals = 0;
    for line in log.lines().filter(|l| !l.trim().is_empty()) {
        let v: serde_json::Value =
            serde_json::from_str(line).unwrap_or_else(|e| panic!("not JSON ({e}): {line}"));
        if v["fields"]["message"] == "request refused" {
            let spans = v["spans"].as_array().expect("the request span");
            let id = spans.iter().find_map(|s| s["request_id"].as_str()).unwrap();
            assert!(["trip-42/frame-7", "grpc-call-1"].contains(&id), "{line}");
            refusals += 1;
        }
    }
    assert_eq!(refusals, 2, "{log}");
    server.terminate(Duration::from_secs(20));
}
