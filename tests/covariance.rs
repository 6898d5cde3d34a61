//! The covariance service through a real `scancov serve` on free ports, with fixture models in a
//! temporary repository: predictions (also on a real riverside02 scan), every bad input's status,
//! the stream, the model endpoints, and hot reload under load.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use nalgebra::Matrix6;
use scancov::api::grpc::pb;
use scancov::api::grpc::pb::covariance_service_client::CovarianceServiceClient;
use scancov::cloud::PointCloud;
use scancov::cloud::io::read_cloud;
use scancov::model::onnx::sha256_hex;
use tonic::Code;
use tonic::transport::Channel;

mod support;
use support::models::{
    assert_close, box_scan, fixture, linear_preprocess, linear_reference, pack, put_model,
    two_part_reference,
};
use support::{Endpoint, Server, ServerProcess, wait_for};

fn args<'a>(models: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "--models",
        models.to_str().unwrap(),
        "--model-poll-ms",
        "100",
    ];
    args.extend_from_slice(extra);
    args
}

/// The server in-process.
fn start(dir: &Path, models: &Path, extra: &[&str]) -> Server {
    Server::start(&dir.join("scancov.db"), dir, &args(models, extra))
}

/// The server in-process over a repository holding one fixture model as `name` version 1.
fn serve_one(dir: &Path, name: &str, file: &str) -> Server {
    let models = dir.join("models");
    put_model(&models, name, 1, file);
    start(dir, &models, &[])
}

/// The server as a child process (its log file and pid are needed).
fn start_process(dir: &Path, models: &Path, extra: &[&str]) -> ServerProcess {
    ServerProcess::start(&dir.join("scancov.db"), dir, &args(models, extra))
}

async fn client(server: &impl Endpoint) -> CovarianceServiceClient<Channel> {
    CovarianceServiceClient::connect(server.grpc_url())
        .await
        .unwrap()
        .max_encoding_message_size(64 << 20)
}

fn request(model: &str, cloud: &PointCloud) -> pb::PredictRequest {
    pb::PredictRequest {
        model: model.into(),
        scan: Some(pb::Scan {
            data: pack(cloud, false),
            layout: pb::PointLayout::Xyz as i32,
            stride: 0,
            ..Default::default()
        }),
        pose: None,
        request_id: String::new(),
        skip_scan_diagnostics: false,
    }
}

fn matrix(values: &[f64]) -> Matrix6<f64> {
    assert_eq!(values.len(), 36);
    Matrix6::from_row_slice(values)
}

/// The linear fixture's answer for `cloud`, computed here from the fixture's formula.
fn expected_linear(cloud: &PointCloud) -> Matrix6<f64> {
    linear_reference(&linear_preprocess().apply(cloud).unwrap())
}

async fn expect_status(
    c: &mut CovarianceServiceClient<Channel>,
    r: tonic::Request<pb::PredictRequest>,
    code: Code,
    text: &str,
) {
    let e = c.predict(r).await.expect_err("should fail");
    assert_eq!(e.code(), code, "{e:?}");
    assert!(
        e.message().contains(text),
        "message {:?} lacks {text:?}",
        e.message()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn predictions_and_every_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    put_model(&models, "slam", 1, "linear.onnx");
    put_model(&models, "fragile", 1, "negative_diagonal.onnx");
    let server = start(dir.path(), &models, &["--max-message-bytes", "1000000"]);
    let mut c = client(&server).await;

    // A good scan: the fixture's formula, SPD, the model's identity.
    let scan = box_scan(1.5, 4000);
    let r = c
        .predict(request("slam", &scan))
        .await
        .unwrap()
        .into_inner();
    let sigma = matrix(&r.covariance);
    assert_close(&sigma, &expected_linear(&scan), 1e-5);
    assert!(sigma.cholesky().is_some());
    let m = r.model.unwrap();
    assert_eq!((m.name.as_str(), m.version), ("slam", 1));
    assert_eq!(
        m.sha256,
        sha256_hex(&std::fs::read(fixture("linear.onnx")).unwrap())
    );
    assert_eq!(r.points_used, 256);
    assert_eq!(r.counts.unwrap().input, 4000);
    assert!(r.covariance_world_axes.is_empty());
    // A one-output model has no p; every answer carries the scan-only diagnostics.
    assert_eq!(r.outlier_probability, None);
    let d = r.scan_diagnostics.expect("a box has planar walls");
    assert!(!d.degenerate && d.condition > 1e-2, "{d:?}");
    assert_eq!(d.weakest_direction.len(), 6);
    let t = r.timings.unwrap();
    assert!(t.total_ms >= t.inference_ms && t.inference_ms > 0.0);

    // With a pose (90° about z at 1 km): world axes at the pose = B Σ Bᵀ, no lever arm.
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let mut with_pose = request("slam", &scan);
    with_pose.pose = Some(pb::Pose {
        x: 1000.0,
        y: -500.0,
        qz: h,
        qw: h,
        ..Default::default()
    });
    let r = c.predict(with_pose).await.unwrap().into_inner();
    let world = matrix(&r.covariance_world_axes);
    let rz = nalgebra::Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let b = scancov::geometry::covariance::rotation_blockdiag(&rz);
    assert_close(&world, &(b * matrix(&r.covariance) * b.transpose()), 1e-12);
    assert!((world[(0, 0)] - sigma[(1, 1)]).abs() < 1e-12, "x ↔ y swap");

    // xyzi (a KITTI .bin as is) and a wider stride give the same answer as xyz.
    let mut xyzi = request("slam", &scan);
    xyzi.scan = Some(pb::Scan {
        data: pack(&scan, true),
        layout: pb::PointLayout::Xyzi as i32,
        stride: 0,
        ..Default::default()
    });
    let r4 = c.predict(xyzi).await.unwrap().into_inner();
    assert_eq!(r4.covariance, r.covariance);
    let mut strided = request("slam", &scan);
    strided.scan = Some(pb::Scan {
        data: pack(&scan, true),
        layout: pb::PointLayout::Strided as i32,
        stride: 4,
        ..Default::default()
    });
    assert_eq!(
        c.predict(strided).await.unwrap().into_inner().covariance,
        r.covariance
    );
    // PointCloud2 records as a ROS driver lays them out (big-endian, padding, a u16 ring) give
    // the same answer; a field list without z is refused naming it.
    let mut records = Vec::new();
    for p in scan.points() {
        for v in [p.x, p.y, p.z] {
            records.extend(v.to_be_bytes());
        }
        records.extend([0u8; 4]);
        records.extend(7u16.to_be_bytes());
        records.extend([0u8; 2]);
    }
    let field = |name: &str, offset: u32, datatype: u32| pb::PointField {
        name: name.into(),
        offset,
        datatype,
        count: 1,
    };
    let mut ros = request("slam", &scan);
    ros.scan = Some(pb::Scan {
        data: records,
        layout: pb::PointLayout::Pointcloud2 as i32,
        point_step: 20,
        fields: vec![
            field("x", 0, 7),
            field("y", 4, 7),
            field("z", 8, 7),
            field("ring", 16, 4),
        ],
        is_bigendian: true,
        ..Default::default()
    });
    assert_eq!(
        c.predict(ros.clone())
            .await
            .unwrap()
            .into_inner()
            .covariance,
        r.covariance
    );
    ros.scan.as_mut().unwrap().fields.remove(2);
    let e = c.predict(ros).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert!(e.message().contains("no `z`"), "{}", e.message());

    // Bad inputs: each gets its own code and a message that says what is wrong.
    let mut odd = request("slam", &scan);
    odd.scan.as_mut().unwrap().data.truncate(4000 * 12 - 2);
    let nan = PointCloud::new(vec![nalgebra::Point3::new(f32::NAN, 0.0, 1.0); 500]);
    let mut unset = request("slam", &scan);
    unset.scan.as_mut().unwrap().layout = 0;
    let mut bad_pose = request("slam", &scan);
    bad_pose.pose = Some(pb::Pose {
        qw: 3.0,
        ..Default::default()
    });
    let cases = [
        (odd, Code::InvalidArgument, "not a multiple"),
        (request("slam", &nan), Code::InvalidArgument, "non-finite"),
        (
            request("slam", &PointCloud::new(vec![])),
            Code::InvalidArgument,
            "empty",
        ),
        (
            request("slam", &box_scan(1.0, 50)),
            Code::InvalidArgument,
            "at least 100",
        ),
        (unset, Code::InvalidArgument, "layout is unset"),
        (bad_pose, Code::InvalidArgument, "unit quaternion"),
        // Over --max-message-bytes (1 MB): 100k points × 12 bytes.
        (
            request("slam", &box_scan(1.0, 100_000)),
            Code::OutOfRange,
            "too large",
        ),
        (
            request("nope", &scan),
            Code::NotFound,
            "unknown model `nope`",
        ),
        // The default name (localization) has no file: UNAVAILABLE, saying so.
        (request("", &scan), Code::Unavailable, "no trained model"),
    ];
    for (r, code, text) in cases {
        expect_status(&mut c, tonic::Request::new(r), code, text).await;
    }

    // A model whose factor is invalid for this scan: INTERNAL for it alone, counted.
    let far = box_scan(8.0, 4000);
    expect_status(
        &mut c,
        tonic::Request::new(request("fragile", &far)),
        Code::Internal,
        "invalid output for this scan: model output L[0][0]",
    )
    .await;
    assert!(c.predict(request("fragile", &scan)).await.is_ok());
    let http = reqwest::Client::new();
    let fragile: serde_json::Value = http
        .get(server.url("/v1/models/fragile"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(fragile["counters"]["bad_outputs"], 1, "{fragile}");

    // Model endpoints over REST and gRPC.
    let list: serde_json::Value = http
        .get(server.url("/v1/models"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let names: Vec<&str> = list["models"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["fragile", "localization", "slam"]);
    let loc = &list["models"][1];
    assert_eq!(loc["ready"], false);
    assert!(
        loc["message"]
            .as_str()
            .unwrap()
            .contains("no trained model")
    );
    let slam = &list["models"][2];
    assert_eq!(slam["serving_version"], 1);
    assert_eq!(slam["serving"]["arch"], "fixture-linear");
    assert_eq!(
        slam["serving"]["trained_on"],
        "nothing: untrained test fixture"
    );
    assert_eq!(slam["versions"][0]["state"], "serving");
    let resp = http
        .get(server.url("/v1/models/nope"))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 404);
    let reloaded: serde_json::Value = http
        .post(server.url("/v1/models/slam/reload"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(reloaded["serving_version"], 1);
    assert_eq!(reloaded["versions"][0]["state"], "serving");
    let g = c
        .get_model(pb::GetModelRequest {
            name: "slam".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert!(g.ready && g.serving_version == 1);
    // Typed status fields: the serving version, its metadata and counters, version states.
    let serving = g.serving.as_ref().expect("a typed serving model");
    assert_eq!((serving.name.as_str(), serving.version), ("slam", 1));
    assert_eq!(serving.sha256.len(), 64);
    let pre = serving.preprocess.as_ref().unwrap();
    assert!(pre.num_points > 0 && !pre.sampling.is_empty());
    assert!(g.counters.is_some());
    assert_eq!(
        g.versions[0].version_state(),
        pb::ModelVersionState::Serving
    );
    #[allow(deprecated)]
    {
        let v1: serde_json::Value = serde_json::from_str(&g.serving_json).unwrap();
        assert_eq!(v1["sha256"].as_str().unwrap(), serving.sha256);
        assert_eq!(g.versions[0].state, "serving");
    }
    let e = c
        .reload_model(pb::ReloadModelRequest {
            name: "nope".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);

    // gRPC health: the covariance service is not serving while the default model is missing.
    let channel = Channel::from_shared(server.grpc_url())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    let h = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: "scancov.v1.CovarianceService".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        h.status,
        tonic_health::pb::health_check_response::ServingStatus::NotServing as i32
    );
    drop(server);
}

/// A model with the scan-prior input through the server: its Σ = 4·P + Λ with P the scan prior
/// of the request's own scan (ScanAnalysis, recomputed here), also when the client skips the
/// diagnostics (the prior is computed for the model all the same); the status names the prior.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_scan_prior_model_gets_the_prior_of_each_scan() {
    use scancov::icp::ScanAnalysis;
    let dir = tempfile::tempdir().unwrap();
    let server = serve_one(dir.path(), "localization", "prior_scaled.onnx");
    let mut c = client(&server).await;
    let floor = Matrix6::from_diagonal(&nalgebra::Vector6::new(1e-6, 1e-6, 1e-6, 1e-8, 1e-8, 1e-8));
    let mut answers = Vec::new();
    for (size, skip) in [(1.5, false), (3.0, true)] {
        let scan = box_scan(size, 4000);
        let mut req = request("localization", &scan);
        req.skip_scan_diagnostics = skip;
        let r = c.predict(req).await.unwrap().into_inner();
        assert_eq!(r.scan_diagnostics.is_some(), !skip);
        // The prior as the server sends it: chol P in float32.
        let l = ScanAnalysis::of(&scan).prior_cholesky();
        let l = Matrix6::from_row_slice(&l.map(f64::from));
        let want = l * l.transpose() * 4.0 + floor;
        assert_close(&matrix(&r.covariance), &want, 1e-5);
        answers.push(matrix(&r.covariance));
    }
    // A bigger box, a different prior: the answer is each scan's own.
    assert!((answers[0] - answers[1]).abs().max() > 1e-3 * answers[0].abs().max());
    let status = c
        .get_model(pb::GetModelRequest {
            name: "localization".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(status.serving.unwrap().scan_prior, "scan_self_hessian_v1");
    drop(server);
}

/// A two-part model (DESIGN §5 v2): Σ = L Lᵀ + Λ with Λ from `scancov.floor`, p beside it, both
/// in the model status; a model whose p is outside [0, 1] (for every scan) fails its probe and is
/// never served. (Per request, a bad p goes through the same check as a bad factor, whose
/// INTERNAL answer `predictions_and_every_bad_input` shows.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_two_part_model_adds_its_floor_and_returns_its_outlier_probability() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    put_model(&models, "localization", 1, "two_part.onnx");
    put_model(&models, "broken", 1, "bad_probability.onnx");
    let server = start(dir.path(), &models, &[]);
    let mut c = client(&server).await;
    let scan = box_scan(1.5, 4000);
    let r = c
        .predict(request("localization", &scan))
        .await
        .unwrap()
        .into_inner();
    let (want_sigma, want_p) = two_part_reference(&linear_preprocess().apply(&scan).unwrap());
    assert_close(&matrix(&r.covariance), &want_sigma, 1e-5);
    // The floor is added: each rotation variance matches L Lᵀ + 1e-8 to a tenth of the floor
    // (float32 rounding of L is ~1e-11 rad² here), so a missing or ε-sized floor fails.
    let sigma = matrix(&r.covariance);
    for i in 3..6 {
        let d = (sigma[(i, i)] - want_sigma[(i, i)]).abs();
        assert!(d < 1e-9, "Σ[{i}][{i}] off by {d:e}");
    }
    let p = r.outlier_probability.expect("a two-part model answers p");
    assert!((p - want_p).abs() < 1e-5, "p {p}, expected {want_p}");
    assert!(r.scan_diagnostics.is_some());

    let status = c
        .get_model(pb::GetModelRequest {
            name: "localization".into(),
        })
        .await
        .unwrap()
        .into_inner();
    let serving = status.serving.unwrap();
    assert_eq!(serving.floor, vec![1e-6, 1e-6, 1e-6, 1e-8, 1e-8, 1e-8]);
    assert!(serving.outlier_probability);
    assert_eq!(serving.loss, "mixture");
    let calibration: serde_json::Value = serde_json::from_str(&serving.calibration_json).unwrap();
    assert!(calibration.is_object(), "{calibration}");

    expect_status(
        &mut c,
        tonic::Request::new(request("broken", &scan)),
        Code::Unavailable,
        "outlier_probability = 1.",
    )
    .await;
    let broken = c
        .get_model(pb::GetModelRequest {
            name: "broken".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert!(!broken.ready);
    assert!(
        broken.versions[0]
            .error
            .contains("not a probability in [0, 1]"),
        "{:?}",
        broken.versions[0]
    );
}

/// The scan-only diagnostics tell a tunnel from a room without any trusted model: a corridor
/// along x (two walls, floor and ceiling, open ends) is degenerate along x.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn diagnostics_flag_a_corridor_and_name_its_free_axis() {
    use scancov::cloud::synthetic::{corridor, sample};
    let dir = tempfile::tempdir().unwrap();
    let server = serve_one(dir.path(), "slam", "linear.onnx");
    let mut c = client(&server).await;
    let tunnel = sample(
        &corridor(60.0, 4.0, 3.0),
        20.0,
        0.002,
        &scancov::geometry::Se3::identity(),
        3,
    );
    let r = c
        .predict(request("slam", &tunnel))
        .await
        .unwrap()
        .into_inner();
    let d = r.scan_diagnostics.expect("the corridor's walls are planar");
    assert!(d.degenerate, "{d:?}");
    assert!(d.condition < 1e-2, "{d:?}");
    assert!(d.weakest_direction[0].abs() > 0.95, "{d:?}");
    assert!(d.planar_points > d.points / 2, "{d:?}");
    // A client at sensor rate may skip them; the covariance is the same.
    let mut skip = request("slam", &tunnel);
    skip.skip_scan_diagnostics = true;
    let s = c.predict(skip).await.unwrap().into_inner();
    assert!(s.scan_diagnostics.is_none());
    assert_eq!(s.covariance, r.covariance);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stream_answers_each_message_and_survives_bad_ones() {
    let dir = tempfile::tempdir().unwrap();
    let server = serve_one(dir.path(), "localization", "linear.onnx");
    let mut c = client(&server).await;
    let scans = [box_scan(1.0, 3000), box_scan(2.0, 3000)];
    let mut messages = Vec::new();
    for (i, s) in scans.iter().enumerate() {
        let mut r = request("", s);
        r.request_id = format!("good-{i}");
        messages.push(r);
    }
    let mut bad = request("", &scans[0]);
    bad.request_id = "bad".into();
    bad.scan.as_mut().unwrap().data.pop();
    messages.insert(1, bad);
    // More messages than the stream's 16 in flight: all answered, none lost.
    for i in 0..40 {
        let mut r = request("", &scans[1]);
        r.request_id = format!("extra-{i}");
        messages.push(r);
    }
    let mut out = c
        .predict_stream(tokio_stream::iter(messages))
        .await
        .unwrap()
        .into_inner();
    let mut got = std::collections::BTreeMap::new();
    while let Some(m) = out.message().await.unwrap() {
        got.insert(m.request_id.clone(), m.result.unwrap());
    }
    assert_eq!(got.len(), 43, "one answer per message");
    assert!(
        got.iter().all(|(id, r)| id == "bad"
            || matches!(r, pb::predict_stream_response::Result::Prediction(_)))
    );
    match &got["bad"] {
        pb::predict_stream_response::Result::Error(e) => {
            assert_eq!(e.code, "INVALID_ARGUMENT");
            assert!(e.message.contains("not a multiple"), "{}", e.message);
        }
        other => panic!("{other:?}"),
    }
    for (i, s) in scans.iter().enumerate() {
        match &got[&format!("good-{i}")] {
            pb::predict_stream_response::Result::Prediction(p) => {
                assert_close(&matrix(&p.covariance), &expected_linear(s), 1e-5);
                assert_eq!(p.request_id, format!("good-{i}"));
            }
            other => panic!("{other:?}"),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_queue_answers_resource_exhausted() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    put_model(&models, "localization", 1, "linear.onnx");
    // Each admitted request then waits up to 300 ms in the batcher, holding its slot.
    let server = start(
        dir.path(),
        &models,
        &[
            "--queue-capacity",
            "1",
            "--max-batch",
            "64",
            "--max-batch-delay-ms",
            "300",
        ],
    );
    let c = client(&server).await;
    let scan = box_scan(1.0, 3000);
    let calls: Vec<_> = (0..12)
        .map(|_| {
            let mut c = c.clone();
            let r = request("", &scan);
            tokio::spawn(async move { c.predict(r).await })
        })
        .collect();
    let mut results = Vec::new();
    for h in calls {
        results.push(h.await.unwrap());
    }
    let busy: Vec<_> = results.iter().filter_map(|r| r.as_ref().err()).collect();
    assert!(!busy.is_empty(), "12 at once with capacity 1");
    for e in &busy {
        assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
        assert!(e.message().contains("queue_capacity"), "{}", e.message());
    }
    assert!(results.iter().any(|r| r.is_ok()));

    // A deadline shorter than the work (the 300 ms batch wait): DEADLINE_EXCEEDED from the server,
    // before the client's own timer.
    let mut c = c.clone();
    let mut late = tonic::Request::new(request("", &scan));
    late.set_timeout(Duration::from_millis(200));
    expect_status(&mut c, late, Code::DeadlineExceeded, "deadline exceeded").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hot_reload_under_load_never_fails_a_request() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    put_model(&models, "localization", 1, "linear.onnx");
    let server = start_process(dir.path(), &models, &[]);
    let c = client(&server).await;
    let stop = Arc::new(AtomicBool::new(false));
    let scan = box_scan(1.0, 3000);
    let clients: Vec<_> = (0..4)
        .map(|_| {
            let mut c = c.clone();
            let stop = stop.clone();
            let r = request("", &scan);
            tokio::spawn(async move {
                let mut versions = Vec::new();
                while !stop.load(Ordering::Relaxed) {
                    match c.predict(r.clone()).await {
                        Ok(p) => versions.push(p.into_inner().model.unwrap().version),
                        Err(e) => return Err(e),
                    }
                }
                Ok(versions)
            })
        })
        .collect();
    let http = reqwest::Client::new();
    let state = |http: reqwest::Client, url: String| async move {
        let v: serde_json::Value = http.get(url).send().await.ok()?.json().await.ok()?;
        Some(v)
    };
    let url = server.url("/v1/models/localization");
    tokio::time::sleep(Duration::from_millis(300)).await;

    // v2 dropped in → serves.
    put_model(&models, "localization", 2, "linear.onnx");
    wait_for(Duration::from_secs(20), "v2 serving", || {
        let f = state(http.clone(), url.clone());
        async move { f.await.filter(|v| v["serving_version"] == 2) }
    })
    .await;
    tokio::time::sleep(Duration::from_millis(300)).await;

    // A corrupt v3: v2 keeps serving, v3 reports its error.
    put_model(&models, "localization", 3, "corrupt.onnx");
    let v = wait_for(Duration::from_secs(20), "v3 failed", || {
        let f = state(http.clone(), url.clone());
        async move {
            f.await.filter(|v| {
                v["versions"].as_array().is_some_and(|a| {
                    a.iter()
                        .any(|x| x["version"] == 3 && x["state"] == "failed")
                })
            })
        }
    })
    .await;
    assert_eq!(v["serving_version"], 2);
    let v3 = v["versions"]
        .as_array()
        .unwrap()
        .iter()
        .find(|x| x["version"] == 3)
        .unwrap();
    assert!(
        v3["error"].as_str().unwrap().contains("cannot load"),
        "{v3}"
    );

    // The serving version's file removed: still serving from memory.
    std::fs::remove_file(models.join("localization/2/model.onnx")).unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    let v = state(http.clone(), url.clone()).await.unwrap();
    assert_eq!(v["serving_version"], 2);
    tokio::time::sleep(Duration::from_millis(300)).await;

    stop.store(true, Ordering::Relaxed);
    let mut all = Vec::new();
    for h in clients {
        let versions = h
            .await
            .unwrap()
            .unwrap_or_else(|e| panic!("a request failed during reloads: {e:?}"));
        assert!(
            versions.windows(2).all(|w| w[0] <= w[1]),
            "never back to an older version"
        );
        all.extend(versions);
    }
    assert!(
        all.contains(&1) && all.contains(&2),
        "both versions answered"
    );
    assert!(!all.contains(&3));
    assert!(
        support::read(&server.log).contains("model version failed"),
        "the failure is logged"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn predicts_on_a_real_riverside02_scan() {
    let Some(root) = std::env::var_os("SCANCOV_REAL_DATA") else {
        eprintln!("SCANCOV_REAL_DATA not set; skipping the real-scan prediction test");
        return;
    };
    let scan = read_cloud(&Path::new(&root).join("riverside02/scans/000100.pcd")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let server = serve_one(dir.path(), "localization", "linear.onnx");
    let mut c = client(&server).await;
    let mut r = request("localization", &scan);
    r.scan = Some(pb::Scan {
        data: pack(&scan, true),
        layout: pb::PointLayout::Xyzi as i32,
        stride: 0,
        ..Default::default()
    });
    let p = c.predict(r).await.unwrap().into_inner();
    let sigma = matrix(&p.covariance);
    assert!(sigma.cholesky().is_some(), "SPD");
    assert_eq!(sigma, sigma.transpose());
    assert_close(&sigma, &expected_linear(&scan), 1e-5);
    let m = p.model.unwrap();
    assert_eq!((m.name.as_str(), m.version), ("localization", 1));
    assert_eq!(
        m.sha256,
        sha256_hex(&std::fs::read(fixture("linear.onnx")).unwrap())
    );
    let counts = p.counts.unwrap();
    assert_eq!(counts.input as usize, scan.len());
    assert_eq!(p.points_used, 256);
}

fn predict_cli(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_scancov"))
        .arg("predict")
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn predict_cli_prints_the_documented_json() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    put_model(&models, "localization", 2, "linear.onnx");
    let scan = box_scan(1.5, 4000);
    let scan_file = dir.path().join("scan.pcd");
    scancov::cloud::io::write_cloud(&scan_file, &scan).unwrap();
    let sha = sha256_hex(&std::fs::read(fixture("linear.onnx")).unwrap());
    let want = expected_linear(&scan);
    let by_name = models.join("localization");
    let by_version = by_name.join("2");
    let by_file = by_version.join("model.onnx");
    let fixture_file = fixture("linear.onnx");
    for (model, name, version) in [
        (&by_name, "localization", 2),
        (&by_version, "localization", 2),
        (&by_file, "localization", 2),
        (&fixture_file, "linear", 0),
    ] {
        let out = predict_cli(&[
            "--model",
            model.to_str().unwrap(),
            "--scan",
            scan_file.to_str().unwrap(),
            "--json",
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let rows: Vec<f64> = v["covariance"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
            .collect();
        assert_close(&matrix(&rows), &want, 1e-5);
        assert_eq!(v["model"]["name"], name);
        assert_eq!(v["model"]["version"], version);
        assert_eq!(v["model"]["sha256"], sha.as_str());
        assert_eq!(v["points_used"], 256);
        assert!(
            v["outlier_probability"].is_null(),
            "a one-output model has no p"
        );
        assert_eq!(v["scan_diagnostics"]["degenerate"], false);
        assert!(v["scan_diagnostics"]["condition"].as_f64().unwrap() > 1e-2);
        for key in ["preprocess", "queue", "inference", "total"] {
            assert!(v["timings_ms"][key].is_number(), "timings_ms.{key}");
        }
    }
    let out = predict_cli(&["--model", "/nonexistent", "--scan", "x.pcd"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no such file or directory"));
    let nan_file = dir.path().join("nan.pcd");
    let nan = PointCloud::new(vec![nalgebra::Point3::new(f32::NAN, 0.0, 1.0); 500]);
    scancov::cloud::io::write_cloud(&nan_file, &nan).unwrap();
    let out = predict_cli(&[
        "--model",
        by_name.to_str().unwrap(),
        "--scan",
        nan_file.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("non-finite"), "{err}");
}

#[test]
fn server_without_onnxruntime_refuses_to_start_and_names_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_scancov"))
        .args([
            "serve",
            "--grpc-addr",
            "127.0.0.1:0",
            "--http-addr",
            "127.0.0.1:0",
        ])
        .arg("--db")
        .arg(dir.path().join("db"))
        .arg("--onnxruntime")
        .arg(dir.path().join("libonnxruntime.so.1.31.1"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("ONNX Runtime 1.31.1 not found") && err.contains("make onnxruntime"),
        "{err}"
    );
    assert!(
        !dir.path().join("db").exists(),
        "fails before touching anything"
    );
}

#[test]
fn loadtest_reports_every_request_and_the_reloads() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    put_model(&models, "localization", 1, "linear.onnx");
    let server = start_process(dir.path(), &models, &[]);
    let scan_file = dir.path().join("scan.pcd");
    scancov::cloud::io::write_cloud(&scan_file, &box_scan(1.0, 3000)).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_scancov"))
        .args(["loadtest", "--grpc", &server.grpc_url(), "--scan"])
        .arg(&scan_file)
        .args(["--concurrency", "1,4", "--requests", "40", "--reloads", "3"])
        .args(["--warmup-seconds", "0.2", "--json", "--server-pid"])
        .arg(server.child.id().to_string())
        .arg("--direct")
        .arg(fixture("linear.onnx"))
        .args(["--direct-batch", "1,8", "--seconds", "0.3"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let levels = v["levels"].as_array().unwrap();
    assert_eq!(levels.len(), 2);
    for (l, c) in levels.iter().zip([1, 4]) {
        assert_eq!(l["concurrency"], c);
        assert_eq!(l["ok"], 40, "{l}");
        assert_eq!(l["errors"], serde_json::json!({}));
        let p = &l["latency_ms"];
        assert!(p["p50"].as_f64() <= p["p99"].as_f64() && p["p99"].as_f64() <= p["max"].as_f64());
        assert!(l["rss_kib_after"].as_u64().unwrap() > 0);
    }
    assert_eq!(
        v["reloads"],
        serde_json::json!({"requested": 3, "failed": 0})
    );
    let direct = v["direct"].as_array().unwrap();
    assert_eq!(direct.len(), 2);
    assert!(
        direct
            .iter()
            .all(|d| d["scans_per_s"].as_f64().unwrap() > 0.0)
    );
    assert_eq!(v["scan_points"], 3000);
}

/// `POST /v1/models/{name}/predict` with raw bytes: floats, a PCD or PLY file (the same points
/// give the same covariance), the preview, and each bad query or body refused with its reason.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_raw_rest_predict_takes_files_and_names_bad_queries() {
    use scancov::cloud::io::{pcd, ply};
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    put_model(&models, "localization", 1, "linear.onnx");
    let server = start(dir.path(), &models, &["--max-message-bytes", "2000000"]);
    let scan = box_scan(1.5, 3000);
    let want = expected_linear(&scan);
    let pcd_file = dir.path().join("scan.pcd");
    pcd::write(&pcd_file, &scan, pcd::PcdEncoding::Binary).unwrap();
    let ply_file = dir.path().join("scan.ply");
    ply::write(&ply_file, &scan, ply::PlyEncoding::BinaryLittleEndian).unwrap();
    let http = reqwest::Client::new();
    let post = |query: &str, body: Vec<u8>| {
        let request = http
            .post(server.url(&format!("/v1/models/localization/predict{query}")))
            .header("content-type", "application/octet-stream")
            .body(body);
        async move {
            let r = request.send().await.unwrap();
            let status = r.status().as_u16();
            (status, r.json::<serde_json::Value>().await.unwrap())
        }
    };
    let covariance =
        |v: &serde_json::Value| Matrix6::from_fn(|i, j| v["covariance"][i][j].as_f64().unwrap());
    let (status, floats) = post("?layout=xyz", pack(&scan, false)).await;
    assert_eq!(status, 200, "{floats}");
    assert_close(&covariance(&floats), &want, 1e-5);
    assert!(
        floats.get("preview").is_none(),
        "a preview only when asked: {floats}"
    );
    for (query, file) in [("?layout=pcd", &pcd_file), ("?layout=ply", &ply_file)] {
        let (status, v) = post(query, std::fs::read(file).unwrap()).await;
        assert_eq!(status, 200, "{query}: {v}");
        assert_eq!(covariance(&v), covariance(&floats), "{query}");
    }
    let (status, v) = post("?layout=xyz&preview=1000", pack(&scan, false)).await;
    assert_eq!(status, 200, "{v}");
    let xs = v["preview"]["x"].as_array().unwrap();
    assert!(xs.len() <= 1000 && xs.len() >= 900, "{}", xs.len());
    assert_eq!(v["preview"]["y"].as_array().unwrap().len(), xs.len());
    assert_eq!(v["preview"]["of"], 3000);
    assert_eq!(xs[1].as_f64().unwrap() as f32, scan.points()[3].x);

    for (query, body, code, needle) in [
        ("?layout=nope", vec![0; 12], 400, "unknown layout \"nope\""),
        ("?layout=strided", vec![0; 12], 400, "needs stride=N"),
        (
            "?layout=xyz&stride=3",
            vec![0; 12],
            400,
            "only for layout=strided",
        ),
        (
            "?layout=strided&stride=2",
            vec![0; 8],
            400,
            "at least 3 floats",
        ),
        (
            "?layout=xyzi",
            vec![0; 20],
            400,
            "not a multiple of the point size 16",
        ),
        ("?layout=xyzi", vec![], 400, "empty"),
        (
            "?layout=pcd",
            b"VERSION .7\nFIELDS x y\n".to_vec(),
            400,
            "not a readable PCD",
        ),
        (
            "?layout=ply",
            b"ply\nformat nonsense\n".to_vec(),
            400,
            "not a readable PLY",
        ),
        (
            "?layout=xyz&preview=50001",
            pack(&scan, false),
            400,
            "more than 50000",
        ),
        ("?colour=red", pack(&scan, false), 400, "colour"),
        (
            "?layout=xyz",
            vec![0; 2_000_012],
            413,
            "larger than the limit (2000000 bytes)",
        ),
    ] {
        let (status, v) = post(query, body).await;
        let message = v["error"]["message"].as_str().unwrap_or_default();
        assert_eq!(status, code, "{query}: {v}");
        assert!(message.contains(needle), "{query}: {message}");
    }
}

/// A scan body that ends before its Content-Length is a 400 naming it, not a 413.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cut_off_raw_predict_body_is_a_bad_request() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let dir = tempfile::tempdir().unwrap();
    let server = serve_one(dir.path(), "localization", "linear.onnx");
    let mut socket = tokio::net::TcpStream::connect(server.http_addr())
        .await
        .unwrap();
    let head = "POST /v1/models/localization/predict?layout=xyz HTTP/1.1\r\nhost: scancov\r\n\
                content-type: application/octet-stream\r\ncontent-length: 1200\r\n\r\n";
    socket.write_all(head.as_bytes()).await.unwrap();
    socket.write_all(&[0; 120]).await.unwrap();
    socket.shutdown().await.unwrap();
    let mut answer = String::new();
    socket.read_to_string(&mut answer).await.unwrap();
    assert!(answer.starts_with("HTTP/1.1 400"), "{answer}");
    assert!(answer.contains("could not be read whole"), "{answer}");
}
