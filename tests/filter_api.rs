//! The filter and evaluation services through a real `scancov serve` on free ports: REST
//! `/v1/filter` and gRPC `FilterTrajectory` on a synthetic constant-velocity trajectory (the
//! same numbers over both), every bad input's status, covariances predicted by a fixture model
//! from a sequence's scans, and evaluations end to end (submit, progress, result, plots, list,
//! idempotency, every bad request).

mod support;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use nalgebra::{Cholesky, Matrix3, Matrix6, Rotation3, Vector3, Vector6};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use reqwest::StatusCode;
use serde_json::{Value, json};
use tonic::Code;
use tonic::transport::Channel;

use scancov::api::grpc::pb;
use scancov::api::grpc::pb::evaluation_service_client::EvaluationServiceClient;
use scancov::api::grpc::pb::filter_service_client::FilterServiceClient;
use scancov::cloud::io::sequence::Sequence;
use scancov::geometry::{Cov6, Se3};
use scancov::model::onnx::sha256_hex;
use support::models::{fixture, linear_preprocess, linear_reference, put_model};
use support::{Endpoint, Server, room_sequence};

type Rng = Xoshiro256PlusPlus;

/// The model name the test servers serve (the linear fixture).
const MODEL: &str = "slam";

// ---------------------------------------------------------------------------------------------
// Servers and clients

struct Fixture {
    dir: tempfile::TempDir,
    server: Server,
    http: reqwest::Client,
}

/// A server with `slam/1` = linear.onnx in its model repository and `frames` scans of the
/// synthetic room as `room` in its data root.
fn start(frames: usize) -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let (root, models) = (dir.path().join("data"), dir.path().join("models"));
    room_sequence(&root.join("room"), frames);
    put_model(&models, MODEL, 1, "linear.onnx");
    let args = [
        "--models",
        models.to_str().unwrap(),
        "--model-poll-ms",
        "200",
    ];
    let server = Server::start(&dir.path().join("scancov.db"), &root, &args);
    Fixture {
        dir,
        server,
        http: reqwest::Client::new(),
    }
}

impl Fixture {
    fn root(&self) -> PathBuf {
        self.dir.path().join("data")
    }

    async fn post(&self, path: &str, body: &Value) -> (StatusCode, Value) {
        let r = self
            .http
            .post(self.server.url(path))
            .json(body)
            .send()
            .await
            .unwrap();
        let status = r.status();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    async fn get(&self, path: &str) -> (StatusCode, Value) {
        let r = self.http.get(self.server.url(path)).send().await.unwrap();
        let status = r.status();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    async fn filter_client(&self) -> FilterServiceClient<Channel> {
        FilterServiceClient::connect(self.server.grpc_url())
            .await
            .unwrap()
            .max_decoding_message_size(64 << 20)
    }

    async fn evaluation_client(&self) -> EvaluationServiceClient<Channel> {
        EvaluationServiceClient::connect(self.server.grpc_url())
            .await
            .unwrap()
    }

    /// The in-process server logs through the test's writer (shown with a failing test).
    fn log(&self) -> &'static str {
        "(in-process server: its log is the test output above)"
    }
}

fn message(body: &Value) -> &str {
    body["error"]["message"].as_str().unwrap_or_default()
}

// ---------------------------------------------------------------------------------------------
// A synthetic trajectory

/// 10 m/s along world x, yawing at 0.2 rad/s, 10 Hz; each measurement is the truth perturbed
/// on the right by ξ ~ N(0, Σ_k) (translation first), with a different correlated Σ_k per frame.
struct Trajectory {
    times: Vec<f64>,
    truth: Vec<Se3>,
    measured: Vec<Se3>,
    covariances: Vec<Cov6>,
}

fn gauss(rng: &mut Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// D·A·Aᵀ·D with A unit lower-triangular (N(0, 0.3²) entries) and D = s·diag(σ), s ∈ [0.5, 2].
fn random_covariance(rng: &mut Rng) -> Cov6 {
    const SIGMA: [f64; 6] = [0.15, 0.1, 0.05, 0.004, 0.004, 0.008];
    let mut a = Matrix6::identity();
    for i in 0..6 {
        for j in 0..i {
            a[(i, j)] = 0.3 * gauss(rng);
        }
    }
    let d = Matrix6::from_diagonal(&(Vector6::from(SIGMA) * rng.random_range(0.5..2.0)));
    let sigma = d * a * a.transpose() * d;
    (sigma + sigma.transpose()) * 0.5
}

fn trajectory(frames: usize, seed: u64) -> Trajectory {
    let mut rng = Rng::seed_from_u64(seed);
    let mut out = Trajectory {
        times: Vec::new(),
        truth: Vec::new(),
        measured: Vec::new(),
        covariances: Vec::new(),
    };
    for k in 0..frames {
        let t = 0.1 * k as f64;
        let rotation = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.2 * t);
        let truth = Se3::new(rotation, Vector3::new(10.0 * t, 2.0, 0.5));
        let sigma = random_covariance(&mut rng);
        let l = Cholesky::new(sigma).expect("SPD").l();
        let xi = l * Vector6::from_fn(|_, _| gauss(&mut rng));
        out.times.push(t);
        out.measured.push(truth * Se3::exp(&xi));
        out.truth.push(truth);
        out.covariances.push(sigma);
    }
    out
}

/// `[R | t]` row-major.
fn row12(pose: &Se3) -> Vec<f64> {
    let m = pose.to_matrix();
    (0..12).map(|k| m[(k / 4, k % 4)]).collect()
}

fn row36(m: &Cov6) -> Vec<f64> {
    (0..36).map(|k| m[(k / 6, k % 6)]).collect()
}

fn pose_from12(v: &[f64]) -> Se3 {
    assert_eq!(v.len(), 12);
    let r = Matrix3::from_fn(|i, j| v[4 * i + j]);
    Se3::from_rotation_translation(&r, &Vector3::new(v[3], v[7], v[11])).unwrap()
}

fn rms_position_error(estimate: &[Se3], truth: &[Se3]) -> f64 {
    let sum: f64 = estimate
        .iter()
        .zip(truth)
        .map(|(e, t)| (e.translation - t.translation).norm_squared())
        .sum();
    (sum / truth.len() as f64).sqrt()
}

// ---------------------------------------------------------------------------------------------
// Requests, as one description sent over REST (JSON) or gRPC

#[derive(Debug, Clone, Default)]
struct Req {
    times: Vec<f64>,
    poses: Vec<Vec<f64>>,
    covariances: Option<Vec<Vec<f64>>>,
    predict: Option<(String, String)>,
    mode: Option<String>,
    fixed: Option<Vec<f64>>,
    wheel_speeds: Option<Vec<f64>>,
    settings: Option<Settings>,
}

/// `settings` of a request; absent fields take the server's defaults.
#[derive(Debug, Clone, Copy, Default)]
struct Settings {
    jerk_psd: Option<f64>,
    angular_jerk_psd: Option<f64>,
    average_window: Option<u64>,
    gate_chi2: Option<f64>,
    measurement: Option<&'static str>,
    wheel_speed_sigma: Option<f64>,
}

impl Req {
    fn given(t: &Trajectory, mode: &str) -> Req {
        Req {
            times: t.times.clone(),
            poses: t.measured.iter().map(row12).collect(),
            covariances: Some(t.covariances.iter().map(row36).collect()),
            mode: Some(mode.into()),
            ..Req::default()
        }
    }

    fn json(&self) -> Value {
        let mut body = json!({ "times": self.times, "poses": self.poses });
        if let Some(c) = &self.covariances {
            body["covariances"] = json!(c);
        }
        if let Some((model, sequence)) = &self.predict {
            body["predict"] = json!({ "model": model, "sequence": sequence });
        }
        if let Some(m) = &self.mode {
            body["mode"] = json!(m);
        }
        if let Some(f) = &self.fixed {
            body["fixed_covariance"] = json!(f);
        }
        if let Some(w) = &self.wheel_speeds {
            body["wheel_speeds"] = json!(w);
        }
        if let Some(s) = &self.settings {
            let mut settings = json!({});
            let fields = [
                ("jerk_psd", s.jerk_psd.map(Value::from)),
                ("angular_jerk_psd", s.angular_jerk_psd.map(Value::from)),
                ("average_window", s.average_window.map(Value::from)),
                ("gate_chi2", s.gate_chi2.map(Value::from)),
                ("measurement", s.measurement.map(Value::from)),
                ("wheel_speed_sigma", s.wheel_speed_sigma.map(Value::from)),
            ];
            for (key, value) in fields {
                if let Some(v) = value {
                    settings[key] = v;
                }
            }
            body["settings"] = settings;
        }
        body
    }

    /// The gRPC message; a `oneof` cannot carry both sources, so `covariances` wins.
    fn grpc(&self) -> pb::FilterRequest {
        let matrix = |v: &Vec<f64>| pb::Matrix { values: v.clone() };
        let source = match (&self.covariances, &self.predict) {
            (Some(c), _) => Some(pb::filter_request::Source::Covariances(pb::Covariances {
                covariances: c.iter().map(matrix).collect(),
            })),
            (None, Some((model, sequence))) => Some(pb::filter_request::Source::Predict(
                pb::PredictCovariances {
                    model: model.clone(),
                    sequence: sequence.clone(),
                },
            )),
            (None, None) => None,
        };
        pb::FilterRequest {
            times: self.times.clone(),
            poses: self.poses.iter().map(matrix).collect(),
            source,
            mode: self.mode.clone().unwrap_or_default(),
            fixed_covariance: self.fixed.as_ref().map(matrix),
            settings: self.settings.map(|s| pb::FilterSettings {
                jerk_psd: s.jerk_psd,
                angular_jerk_psd: s.angular_jerk_psd,
                average_window: s.average_window,
                gate_chi2: s.gate_chi2,
                measurement: s.measurement.map(String::from),
                wheel_speed_sigma: s.wheel_speed_sigma,
                wheel_lateral_sigma: None,
            }),
            wheel_speeds: self.wheel_speeds.clone().unwrap_or_default(),
            ..Default::default()
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Answers, parsed from either transport into one shape

#[derive(Debug, Clone, PartialEq)]
struct OutPose {
    time: f64,
    pose: Vec<f64>,
    covariance: Vec<f64>,
    nis: f64,
    gated: bool,
}

#[derive(Debug, Clone, PartialEq)]
struct OutRun {
    mode: String,
    mean_nis: f64,
    gated_frames: u64,
    poses: Vec<OutPose>,
}

#[derive(Debug, Clone, PartialEq)]
struct Answer {
    model: Option<(String, u64, String)>,
    fixed_covariance: Option<Vec<f64>>,
    runs: Vec<OutRun>,
}

fn numbers(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(items) => items.iter().flat_map(numbers).collect(),
        Value::Number(n) => vec![n.as_f64().unwrap()],
        other => panic!("not a number or array: {other}"),
    }
}

fn shape(v: &Value) -> (usize, usize) {
    let rows = v.as_array().unwrap();
    (rows.len(), rows[0].as_array().unwrap().len())
}

fn from_json(v: &Value) -> Answer {
    let model = (!v["model"].is_null()).then(|| {
        (
            v["model"]["name"].as_str().unwrap().to_string(),
            v["model"]["version"].as_u64().unwrap(),
            v["model"]["sha256"].as_str().unwrap().to_string(),
        )
    });
    let fixed_covariance = (!v["fixed_covariance"].is_null()).then(|| {
        assert_eq!(shape(&v["fixed_covariance"]), (6, 6));
        numbers(&v["fixed_covariance"])
    });
    let runs = v["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| OutRun {
            mode: r["mode"].as_str().unwrap().to_string(),
            mean_nis: r["mean_nis"].as_f64().unwrap(),
            gated_frames: r["gated_frames"].as_u64().unwrap(),
            poses: r["poses"]
                .as_array()
                .unwrap()
                .iter()
                .map(|p| {
                    assert_eq!(shape(&p["pose"]), (3, 4), "poses are 3 rows of 4");
                    assert_eq!(shape(&p["covariance"]), (6, 6), "6 rows of 6");
                    OutPose {
                        time: p["time"].as_f64().unwrap(),
                        pose: numbers(&p["pose"]),
                        covariance: numbers(&p["covariance"]),
                        nis: p["nis"].as_f64().unwrap(),
                        gated: p["gated"].as_bool().unwrap(),
                    }
                })
                .collect(),
        })
        .collect();
    Answer {
        model,
        fixed_covariance,
        runs,
    }
}

fn from_grpc(r: pb::FilterResponse) -> Answer {
    Answer {
        model: r.model.map(|m| (m.name, m.version, m.sha256)),
        fixed_covariance: (!r.fixed_covariance.is_empty()).then_some(r.fixed_covariance),
        runs: r
            .runs
            .into_iter()
            .map(|run| OutRun {
                gated_frames: {
                    let counted = run.poses.iter().filter(|p| p.gated).count() as u64;
                    assert_eq!(run.gated_frames, counted, "the typed gated count");
                    counted
                },
                mode: {
                    let typed = match run.run_mode() {
                        pb::RunMode::PerFrame => "per_frame",
                        pb::RunMode::Fixed => "fixed",
                        pb::RunMode::Unspecified => panic!("a run without its typed mode"),
                    };
                    #[allow(deprecated)]
                    let v1 = run.mode.clone();
                    assert_eq!(v1, typed, "the v1 mode string and the typed one agree");
                    v1
                },
                mean_nis: run.mean_nis,
                poses: run
                    .poses
                    .into_iter()
                    .map(|p| OutPose {
                        time: p.time,
                        pose: p.pose,
                        covariance: p.covariance,
                        nis: p.nis,
                        gated: p.gated,
                    })
                    .collect(),
            })
            .collect(),
    }
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

fn assert_all_close(what: &str, a: &[f64], b: &[f64], tol: f64) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(close(*x, *y, tol), "{what}[{i}]: {x} vs {y}");
    }
}

fn assert_same_answer(rest: &Answer, grpc: &Answer, tol: f64) {
    assert_eq!(rest.model, grpc.model);
    match (&rest.fixed_covariance, &grpc.fixed_covariance) {
        (Some(a), Some(b)) => assert_all_close("fixed_covariance", a, b, tol),
        (None, None) => {}
        other => panic!("fixed_covariance differs: {other:?}"),
    }
    assert_eq!(rest.runs.len(), grpc.runs.len());
    for (a, b) in rest.runs.iter().zip(&grpc.runs) {
        assert_eq!(a.mode, b.mode);
        assert_eq!(a.gated_frames, b.gated_frames);
        assert!(
            close(a.mean_nis, b.mean_nis, tol),
            "{} vs {}",
            a.mean_nis,
            b.mean_nis
        );
        assert_eq!(a.poses.len(), b.poses.len());
        for (k, (p, q)) in a.poses.iter().zip(&b.poses).enumerate() {
            let what = format!("{} pose {k}", a.mode);
            assert!(close(p.time, q.time, tol), "{what}: time");
            assert!(
                close(p.nis, q.nis, tol),
                "{what}: nis {} vs {}",
                p.nis,
                q.nis
            );
            assert_eq!(p.gated, q.gated, "{what}: gated");
            assert_all_close(&format!("{what}: pose"), &p.pose, &q.pose, tol);
            assert_all_close(
                &format!("{what}: covariance"),
                &p.covariance,
                &q.covariance,
                tol,
            );
        }
    }
}

fn assert_spd(what: &str, values: &[f64]) {
    assert_eq!(values.len(), 36, "{what}");
    let m = Matrix6::from_row_slice(values);
    let asymmetry = (m - m.transpose()).abs().max();
    assert!(
        asymmetry <= 1e-9 * m.abs().max(),
        "{what}: not symmetric\n{m}"
    );
    assert!(m.cholesky().is_some(), "{what}: not positive definite\n{m}");
}

fn mean_of(covariances: &[Cov6]) -> Vec<f64> {
    let sum: Cov6 = covariances.iter().sum();
    row36(&(sum / covariances.len() as f64))
}

// ---------------------------------------------------------------------------------------------
// 1–2: given covariances, REST and gRPC

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rest_filters_a_noisy_trajectory_and_grpc_gives_the_same_numbers() {
    let f = start(3);
    let t = trajectory(50, 7);
    let measured_rms = rms_position_error(&t.measured, &t.truth);
    let mean = mean_of(&t.covariances);

    let mut answers = Vec::new();
    for (mode, runs) in [
        ("per_frame", vec!["per_frame"]),
        ("fixed", vec!["fixed"]),
        ("both", vec!["per_frame", "fixed"]),
    ] {
        let (status, body) = f.post("/v1/filter", &Req::given(&t, mode).json()).await;
        assert_eq!(status, StatusCode::OK, "{mode}: {body}");
        let answer = from_json(&body);
        assert_eq!(answer.model, None, "{mode}: covariances were given");
        let modes: Vec<&str> = answer.runs.iter().map(|r| r.mode.as_str()).collect();
        assert_eq!(modes, runs, "{mode}");
        match mode {
            "per_frame" => assert_eq!(answer.fixed_covariance, None),
            _ => assert_all_close(
                &format!("{mode}: fixed_covariance = mean of the inputs"),
                answer.fixed_covariance.as_ref().unwrap(),
                &mean,
                1e-12,
            ),
        }
        for run in &answer.runs {
            assert_eq!(run.poses.len(), 50, "{mode}/{}", run.mode);
            assert_eq!(run.gated_frames, 0, "no gate by default");
            for (k, p) in run.poses.iter().enumerate() {
                assert_eq!(p.time, t.times[k]);
                assert_spd(
                    &format!("{mode}/{} covariance {k}", run.mode),
                    &p.covariance,
                );
                assert!(p.nis.is_finite() && p.nis >= 0.0);
            }
            assert_eq!(run.poses[0].nis, 0.0, "frame 0 initialises");
            assert!(run.mean_nis.is_finite() && run.mean_nis > 0.0);
            let filtered: Vec<Se3> = run.poses.iter().map(|p| pose_from12(&p.pose)).collect();
            let rms = rms_position_error(&filtered, &t.truth);
            eprintln!(
                "{mode}/{}: position RMS {rms:.4} m vs measured {measured_rms:.4} m, mean NIS {:.2}",
                run.mode, run.mean_nis
            );
            assert!(
                rms < 0.9 * measured_rms,
                "{mode}/{}: filtered RMS {rms} is not below the measurements' {measured_rms}",
                run.mode
            );
        }
        answers.push(answer);
    }
    // `both` is the two single runs side by side.
    assert_eq!(answers[2].runs[0], answers[0].runs[0]);
    assert_eq!(answers[2].runs[1], answers[1].runs[0]);
    assert_ne!(answers[0].runs[0].poses, answers[1].runs[0].poses);

    // Rows of 4 and rows of 6 mean the same as flat numbers.
    let mut rows = Req::given(&t, "both").json();
    rows["poses"] = json!(
        t.measured
            .iter()
            .map(|p| {
                let v = row12(p);
                vec![v[0..4].to_vec(), v[4..8].to_vec(), v[8..12].to_vec()]
            })
            .collect::<Vec<_>>()
    );
    rows["covariances"] = json!(
        t.covariances
            .iter()
            .map(|c| {
                (0..6)
                    .map(|i| (0..6).map(|j| c[(i, j)]).collect::<Vec<_>>())
                    .collect::<Vec<_>>()
            })
            .collect::<Vec<_>>()
    );
    let (status, body) = f.post("/v1/filter", &rows).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(from_json(&body), answers[2]);

    // A fixed covariance given by the client is echoed and used; the per-frame run ignores it.
    let given = row36(&(Cov6::from_diagonal(&Vector6::new(1.0, 1.0, 1.0, 0.01, 0.01, 0.01))));
    let mut req = Req::given(&t, "both");
    req.fixed = Some(given.clone());
    let (status, body) = f.post("/v1/filter", &req.json()).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    let echoed = from_json(&body);
    assert_eq!(echoed.fixed_covariance.as_ref(), Some(&given));
    assert_eq!(echoed.runs[0], answers[0].runs[0]);
    assert_ne!(echoed.runs[1].poses, answers[1].runs[0].poses);
    // Mode fixed needs no per-frame covariances when it has a fixed one.
    let req = Req {
        covariances: None,
        mode: Some("fixed".into()),
        fixed: Some(given.clone()),
        ..Req::given(&t, "fixed")
    };
    let (status, body) = f.post("/v1/filter", &req.json()).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(from_json(&body).runs[0], echoed.runs[1]);

    // Settings reach the filter: the NIS gate flags exactly the frames above it (and counts
    // them); another process noise and a 1-frame average change the answer.
    const GATE: f64 = 6.0;
    let tuned = Req {
        settings: Some(Settings {
            jerk_psd: Some(10.0),
            angular_jerk_psd: Some(0.01),
            average_window: Some(1),
            gate_chi2: Some(GATE),
            measurement: None,
            wheel_speed_sigma: None,
        }),
        ..Req::given(&t, "both")
    };
    let (status, body) = f.post("/v1/filter", &tuned.json()).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    let gated_answer = from_json(&body);
    for run in &gated_answer.runs {
        let gated = run.poses.iter().filter(|p| p.gated).count() as u64;
        eprintln!("gate {GATE}: {gated} of 49 frames gated ({})", run.mode);
        assert_eq!(run.gated_frames, gated, "{}", run.mode);
        assert!(gated > 0 && gated < 49, "{}: {gated} gated", run.mode);
        for (k, p) in run.poses.iter().enumerate().skip(1) {
            assert_eq!(
                p.gated,
                p.nis > GATE,
                "{} frame {k}: nis {}",
                run.mode,
                p.nis
            );
        }
    }
    assert_ne!(gated_answer.runs[0].poses, answers[0].runs[0].poses);
    // The poses fused as an odometry's increments: another answer; "pose" is the default.
    let fused_as = |measurement| Req {
        settings: Some(Settings {
            measurement: Some(measurement),
            ..Settings::default()
        }),
        ..Req::given(&t, "both")
    };
    let (status, body) = f.post("/v1/filter", &fused_as("increment").json()).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    let increments = from_json(&body);
    assert_ne!(increments.runs[0].poses, answers[2].runs[0].poses);
    let (status, body) = f.post("/v1/filter", &fused_as("pose").json()).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(from_json(&body), answers[2]);
    // Wheel speeds (the true body-x speed here: the trajectory moves at 10 m/s along world x
    // while yawing) reach every run, the same over both transports; their σ setting too.
    let mut grpc = f.filter_client().await;
    let speeds: Vec<f64> = t
        .truth
        .iter()
        .map(|p| (p.rotation.inverse() * Vector3::new(10.0, 0.0, 0.0)).x)
        .collect();
    let wheeled = |sigma: Option<f64>| Req {
        wheel_speeds: Some(speeds.clone()),
        settings: Some(Settings {
            wheel_speed_sigma: sigma,
            ..Settings::default()
        }),
        ..Req::given(&t, "both")
    };
    let mut with_wheel = Vec::new();
    for sigma in [None, Some(0.01)] {
        let req = wheeled(sigma);
        let (status, body) = f.post("/v1/filter", &req.json()).await;
        assert_eq!(status, StatusCode::OK, "{body}");
        let rest = from_json(&body);
        let over_grpc = from_grpc(
            grpc.filter_trajectory(req.grpc())
                .await
                .unwrap()
                .into_inner(),
        );
        assert_same_answer(&rest, &over_grpc, 1e-9);
        for (run, without) in rest.runs.iter().zip(&answers[2].runs) {
            assert_ne!(
                run.poses, without.poses,
                "{}: the wheel speeds were fused",
                run.mode
            );
        }
        with_wheel.push(rest);
    }
    assert_ne!(with_wheel[0].runs[0].poses, with_wheel[1].runs[0].poses);
    let unknown = {
        let mut body = Req::given(&t, "both").json();
        body["settings"] = json!({ "jerk": 1.0 });
        body
    };
    let (status, body) = f.post("/v1/filter", &unknown).await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    assert!(message(&body).contains("jerk"), "{body}");

    // 2. The same requests over gRPC: the same numbers.
    let mut grpc = f.filter_client().await;
    for (i, mode) in ["per_frame", "fixed", "both"].iter().enumerate() {
        let r = grpc
            .filter_trajectory(Req::given(&t, mode).grpc())
            .await
            .unwrap_or_else(|e| panic!("{mode}: {e:?}"))
            .into_inner();
        assert_same_answer(&answers[i], &from_grpc(r), 1e-9);
    }
    let mut req = Req::given(&t, "both");
    req.fixed = Some(given);
    let r = grpc
        .filter_trajectory(req.grpc())
        .await
        .unwrap()
        .into_inner();
    assert_same_answer(&echoed, &from_grpc(r), 1e-9);
    let r = grpc
        .filter_trajectory(tuned.grpc())
        .await
        .unwrap()
        .into_inner();
    assert_same_answer(&gated_answer, &from_grpc(r), 1e-9);
    let r = grpc
        .filter_trajectory(fused_as("increment").grpc())
        .await
        .unwrap()
        .into_inner();
    assert_same_answer(&increments, &from_grpc(r), 1e-9);
}

// ---------------------------------------------------------------------------------------------
// 3: bad input

/// A change to a good request.
type Edit = fn(&mut Req);

struct Case {
    what: &'static str,
    req: Req,
    http: StatusCode,
    code: Code,
    needle: String,
    /// Not expressible over one of the transports.
    rest: bool,
    grpc: bool,
}

fn case(what: &'static str, req: Req, http: StatusCode, needle: &str) -> Case {
    let code = match http {
        StatusCode::BAD_REQUEST => Code::InvalidArgument,
        StatusCode::NOT_FOUND => Code::NotFound,
        StatusCode::PAYLOAD_TOO_LARGE => Code::ResourceExhausted,
        other => panic!("{other}"),
    };
    Case {
        what,
        req,
        http,
        code,
        needle: needle.into(),
        rest: true,
        grpc: true,
    }
}

fn bad_cases(t: &Trajectory) -> Vec<Case> {
    let good = Req::given(t, "per_frame");
    let with = |edit: &dyn Fn(&mut Req)| {
        let mut r = good.clone();
        edit(&mut r);
        r
    };
    let take = |n: usize| {
        with(&|r| {
            r.times.truncate(n);
            r.poses.truncate(n);
            r.covariances.as_mut().unwrap().truncate(n);
        })
    };
    let bad = StatusCode::BAD_REQUEST;
    let mut indefinite = t.covariances[5];
    indefinite[(1, 1)] = -indefinite[(1, 1)];
    let mut cases = vec![
        case(
            "wheel speeds of the wrong count",
            with(&|r| r.wheel_speeds = Some(vec![10.0; 3])),
            bad,
            "3 wheel speeds for 50 poses: give one per pose, or none",
        ),
        case(
            "a wheel speed in km/h",
            with(&|r| {
                let mut v = vec![10.0; 50];
                v[7] = 250.0;
                r.wheel_speeds = Some(v);
            }),
            bad,
            "wheel speed 7 is 250 m/s",
        ),
        case(
            "a zero wheel-speed σ",
            with(&|r| {
                r.wheel_speeds = Some(vec![10.0; 50]);
                r.settings = Some(Settings {
                    wheel_speed_sigma: Some(0.0),
                    ..Settings::default()
                });
            }),
            bad,
            "wheel.forward = 0",
        ),
        case(
            "1 pose",
            take(1),
            bad,
            "at least 2 poses are needed to filter, got 1",
        ),
        case("0 poses", take(0), bad, "got 0"),
        case(
            "non-monotonic timestamps",
            with(&|r| r.times[7] = r.times[6]),
            bad,
            "timestamp 7",
        ),
        case(
            "a pose with 11 numbers",
            with(&|r| {
                r.poses[3].pop();
            }),
            bad,
            "pose 3: expected 12 numbers",
        ),
        case(
            "a non-rigid pose",
            with(&|r| {
                for k in [0, 1, 2, 4, 5, 6, 8, 9, 10] {
                    r.poses[4][k] *= 1.1;
                }
            }),
            bad,
            "pose 4: rotation block is not orthonormal",
        ),
        case(
            "a covariance with 35 numbers",
            with(&|r| {
                r.covariances.as_mut().unwrap()[2].pop();
            }),
            bad,
            "covariance 2: expected 36 numbers",
        ),
        case(
            "a non-SPD covariance",
            with(&|r| r.covariances.as_mut().unwrap()[5] = row36(&indefinite)),
            bad,
            "covariance 5 is invalid: covariance is not positive definite",
        ),
        case(
            "a pose 20 000 km out",
            with(&|r| r.poses[8][3] = 2e7),
            bad,
            "pose 8 is 2.000e7 m from the origin: translations must be ≤ 1e7 m",
        ),
        case(
            "a covariance entry of 1e13",
            with(&|r| r.covariances.as_mut().unwrap()[9][0] = 1e13),
            bad,
            "covariance 9 has the entry 1e13",
        ),
        case(
            "a non-symmetric covariance",
            with(&|r| r.covariances.as_mut().unwrap()[6][1] += 0.01),
            bad,
            "covariance 6 is invalid: covariance is not symmetric",
        ),
        case(
            "fewer timestamps than poses",
            with(&|r| {
                r.times.pop();
            }),
            bad,
            "49 timestamps for 50 poses",
        ),
        case(
            "fewer covariances than poses",
            with(&|r| {
                r.covariances.as_mut().unwrap().pop();
            }),
            bad,
            "49 covariances for 50 poses",
        ),
        case(
            "an unknown mode",
            with(&|r| r.mode = Some("smooth".into())),
            bad,
            "unknown mode `smooth`",
        ),
        case(
            "an unknown measurement kind",
            with(&|r| {
                r.settings = Some(Settings {
                    measurement: Some("delta"),
                    ..Settings::default()
                })
            }),
            bad,
            "unknown measurement `delta`: expected pose or increment",
        ),
        case(
            "neither covariances nor predict (per_frame)",
            with(&|r| r.covariances = None),
            bad,
            "no covariances",
        ),
        case(
            "mode fixed with neither covariances nor a fixed covariance",
            with(&|r| {
                r.covariances = None;
                r.mode = Some("fixed".into());
            }),
            bad,
            "no covariances",
        ),
        case(
            "a fixed covariance with 35 numbers",
            with(&|r| r.fixed = Some(vec![0.0; 35])),
            bad,
            "fixed_covariance: expected 36 numbers",
        ),
        case(
            "a non-SPD fixed covariance",
            with(&|r| {
                r.mode = Some("fixed".into());
                r.fixed = Some(row36(&indefinite));
            }),
            bad,
            "the fixed covariance is invalid",
        ),
        case(
            "an unknown model",
            with(&|r| {
                r.covariances = None;
                r.predict = Some(("nope".into(), "room".into()));
            }),
            StatusCode::NOT_FOUND,
            "unknown model `nope`",
        ),
        case(
            "an unknown sequence",
            with(&|r| {
                r.covariances = None;
                r.predict = Some((MODEL.into(), "missing".into()));
            }),
            StatusCode::NOT_FOUND,
            "sequence `missing` not found",
        ),
        case(
            "a sequence outside the data root",
            with(&|r| {
                r.covariances = None;
                r.predict = Some((MODEL.into(), "../x".into()));
            }),
            bad,
            "outside the data root",
        ),
    ];
    let settings = |s: Settings| with(&|r| r.settings = Some(s));
    cases.extend([
        case(
            "average_window 0",
            settings(Settings {
                average_window: Some(0),
                ..Settings::default()
            }),
            bad,
            "average_window",
        ),
        case(
            "a negative jerk_psd",
            settings(Settings {
                jerk_psd: Some(-1.0),
                ..Settings::default()
            }),
            bad,
            "process.jerk_psd",
        ),
        case(
            "gate_chi2 0",
            settings(Settings {
                gate_chi2: Some(0.0),
                ..Settings::default()
            }),
            bad,
            "gate_chi2",
        ),
    ]);
    // JSON can carry both sources; a protobuf `oneof` cannot.
    let mut both = case(
        "both covariances and predict",
        with(&|r| r.predict = Some((MODEL.into(), "room".into()))),
        bad,
        "either covariances or predict, not both",
    );
    both.grpc = false;
    cases.push(both);
    // JSON cannot carry NaN; protobuf can.
    let nan: [(&'static str, &str, Edit); 3] = [
        (
            "NaN in a pose",
            "pose 2: transform contains a non-finite value",
            |r| r.poses[2][5] = f64::NAN,
        ),
        ("NaN in a timestamp", "timestamp 3 is not finite", |r| {
            r.times[3] = f64::NAN
        }),
        (
            "NaN in a covariance",
            "covariance 4 is invalid: covariance contains a non-finite value",
            |r| r.covariances.as_mut().unwrap()[4][0] = f64::NAN,
        ),
    ];
    for (what, needle, edit) in nan {
        let mut c = case(what, with(&edit), bad, needle);
        c.rest = false;
        cases.push(c);
    }
    cases
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_bad_filter_request_is_refused_with_a_message_naming_the_problem() {
    let f = start(3);
    let t = trajectory(50, 8);
    let mut grpc = f.filter_client().await;
    for c in bad_cases(&t) {
        if c.rest {
            let (status, body) = f.post("/v1/filter", &c.req.json()).await;
            assert_eq!(status, c.http, "REST, {}: {body}", c.what);
            assert!(
                message(&body).contains(&c.needle),
                "REST, {}: `{}` lacks `{}`",
                c.what,
                message(&body),
                c.needle
            );
        }
        if c.grpc {
            let e = grpc.filter_trajectory(c.req.grpc()).await.unwrap_err();
            assert_eq!(e.code(), c.code, "gRPC, {}: {}", c.what, e.message());
            assert!(
                e.message().contains(&c.needle),
                "gRPC, {}: `{}` lacks `{}`",
                c.what,
                e.message(),
                c.needle
            );
        }
    }
    // Malformed JSON and unknown fields: 400 naming them.
    let r = f
        .http
        .post(f.server.url("/v1/filter"))
        .header("content-type", "application/json")
        .body("{\"times\": [")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::BAD_REQUEST);
    let mut body = Req::given(&t, "both").json();
    body["speed"] = json!(3);
    let (status, answer) = f.post("/v1/filter", &body).await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{answer}");
    assert!(message(&answer).contains("speed"), "{answer}");

    // More than 100 000 poses (small enough a body without per-frame covariances): 413 /
    // RESOURCE_EXHAUSTED.
    let n = scancov::service::filter::MAX_POSES + 1;
    let many = Req {
        times: (0..n).map(|k| k as f64).collect(),
        poses: (0..n)
            .map(|k| row12(&Se3::from_translation(Vector3::new(k as f64, 0.0, 0.0))))
            .collect(),
        mode: Some("fixed".into()),
        fixed: Some(row36(&Cov6::identity())),
        ..Req::default()
    };
    let (status, body) = f.post("/v1/filter", &many.json()).await;
    assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE, "{body}");
    assert!(message(&body).contains("at most 100000"), "{body}");
    let mut big_client = f.filter_client().await.max_encoding_message_size(64 << 20);
    let e = big_client.filter_trajectory(many.grpc()).await.unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{}", e.message());
    let ok = Req {
        times: many.times[..1000].to_vec(),
        poses: many.poses[..1000].to_vec(),
        ..many.clone()
    };
    let (status, body) = f.post("/v1/filter", &ok.json()).await;
    assert_eq!(
        status,
        StatusCode::OK,
        "the same without the excess: {body}"
    );

    // Over the 64 MiB limit: 413 from the announced length, before any body is sent (sending
    // 64 MiB that the server will not read races its close: broken pipe); exactly 64 MiB waits
    // for the body.
    let addr = f.server.http;
    let over = tokio::task::spawn_blocking(move || announce_body(addr, (64 << 20) + 1));
    let answer = over.await.unwrap().expect("an answer without a body");
    assert!(answer.starts_with("HTTP/1.1 413"), "{answer}");
    let at = tokio::task::spawn_blocking(move || announce_body(addr, 64 << 20));
    assert_eq!(at.await.unwrap(), None, "64 MiB is within the limit");
    // Over gRPC: a message over the server's 16 MiB limit (60 000 poses with covariances,
    // ~24 MB of protobuf) is refused by tonic with OUT_OF_RANGE, as the README says for the
    // covariance service (filter.proto says RESOURCE_EXHAUSTED).
    let over = Req::given(&trajectory(60_000, 11), "per_frame").grpc();
    let e = match big_client.filter_trajectory(over).await {
        Ok(_) => panic!("a 24 MB gRPC message was accepted"),
        Err(e) => e,
    };
    assert_eq!(e.code(), Code::OutOfRange, "{}", e.message());
    assert!(e.message().contains("too large"), "{}", e.message());

    // An ordinary large request (10 000 poses with covariances, ~10 MB of JSON) is accepted.
    let big = trajectory(10_000, 9);
    let body = serde_json::to_vec(&Req::given(&big, "per_frame").json()).unwrap();
    eprintln!("10 000 poses: {} MB of JSON", body.len() as f64 / 1e6);
    assert!(body.len() > (2 << 20), "over axum's default 2 MB limit");
    let started = Instant::now();
    let r = f
        .http
        .post(f.server.url("/v1/filter"))
        .header("content-type", "application/json")
        .body(body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let answer: Value = r.json().await.unwrap();
    eprintln!("10 000 poses filtered in {:?}", started.elapsed());
    assert_eq!(answer["runs"][0]["poses"].as_array().unwrap().len(), 10_000);
    assert_eq!(f.get("/healthz").await.0, StatusCode::OK);
}

/// Sends only the head of `POST /v1/filter` with `Content-Length: length` and returns what the
/// server answers within 1 s, if anything.
fn announce_body(addr: std::net::SocketAddr, length: usize) -> Option<String> {
    use std::io::{Read, Write};
    let mut stream = std::net::TcpStream::connect(addr).unwrap();
    let head = format!(
        "POST /v1/filter HTTP/1.1\r\nhost: {addr}\r\ncontent-type: application/json\r\n\
         content-length: {length}\r\n\r\n"
    );
    stream.write_all(head.as_bytes()).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(1)))
        .unwrap();
    let mut buf = [0u8; 4096];
    match stream.read(&mut buf) {
        Ok(n) if n > 0 => Some(String::from_utf8_lossy(&buf[..n]).into_owned()),
        _ => None,
    }
}

// ---------------------------------------------------------------------------------------------
// 4: covariances predicted from a sequence's scans

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn predicted_covariances_come_from_the_pinned_model_on_each_scan() {
    const FRAMES: usize = 12;
    let f = start(FRAMES);
    let sequence = Sequence::open(&f.root().join("room")).unwrap();
    assert_eq!(sequence.len(), FRAMES);
    let req = Req {
        times: (0..FRAMES).map(|k| 0.1 * k as f64).collect(),
        poses: sequence.poses.iter().map(row12).collect(),
        predict: Some((MODEL.into(), "room".into())),
        mode: Some("both".into()),
        ..Req::default()
    };
    let (status, body) = f.post("/v1/filter", &req.json()).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    let answer = from_json(&body);
    let sha = sha256_hex(&std::fs::read(fixture("linear.onnx")).unwrap());
    assert_eq!(answer.model, Some((MODEL.to_string(), 1, sha)));
    assert_eq!(answer.runs.len(), 2);
    for run in &answer.runs {
        assert_eq!(run.poses.len(), FRAMES, "one pose per scan");
        for (k, p) in run.poses.iter().enumerate() {
            assert_spd(&format!("{} {k}", run.mode), &p.covariance);
        }
    }
    // The fixed baseline is the mean of the model's answers for the scans, recomputed here
    // from the fixture's formula.
    let preprocess = linear_preprocess();
    let expected: Vec<Cov6> = (0..FRAMES)
        .map(|i| linear_reference(&preprocess.apply(&sequence.load_scan(i).unwrap()).unwrap()))
        .collect();
    assert_all_close(
        "fixed_covariance = mean of the predictions",
        answer.fixed_covariance.as_ref().unwrap(),
        &mean_of(&expected),
        1e-5,
    );
    // gRPC agrees.
    let mut grpc = f.filter_client().await;
    let r = grpc
        .filter_trajectory(req.grpc())
        .await
        .unwrap()
        .into_inner();
    assert_same_answer(&answer, &from_grpc(r), 1e-9);

    // One pose fewer than scans: 400 naming both counts.
    let mut short = req.clone();
    short.times.pop();
    short.poses.pop();
    let (status, body) = f.post("/v1/filter", &short.json()).await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    let m = message(&body);
    assert!(m.contains("12 scans") && m.contains("11 poses"), "{m}");
    let e = grpc.filter_trajectory(short.grpc()).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{}", e.message());
}

// ---------------------------------------------------------------------------------------------
// 5–6: evaluations

fn is_finished(state: &Value) -> bool {
    matches!(state.as_str(), Some("succeeded" | "failed" | "cancelled"))
}

/// Polls evaluation `id` every 50 ms until it succeeded (failing on any other end, with the job's
/// error and the server log); returns the last view and each distinct `progress.detail` seen.
async fn finish(f: &Fixture, id: i64) -> (Value, Vec<String>) {
    let mut details: Vec<String> = Vec::new();
    let path = format!("/v1/evaluations/{id}");
    let started = Instant::now();
    let done = loop {
        let (status, view) = f.get(&path).await;
        assert_eq!(status, StatusCode::OK, "{view}");
        if let Some(d) = view["progress"]["detail"].as_str()
            && details.last().map(String::as_str) != Some(d)
        {
            details.push(d.to_string());
        }
        if is_finished(&view["state"]) {
            break view;
        }
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "evaluation {id} did not finish in 120 s: {view}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert_eq!(
        done["state"],
        "succeeded",
        "job error: {}\nlog: {}",
        done["error"],
        f.log()
    );
    (done, details)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn evaluations_run_end_to_end_with_progress_results_plots_and_idempotency() {
    // Long enough that the run outlasts the worker's 1 s progress tick on a fast machine.
    const FRAMES: usize = 60;
    let f = start(FRAMES);
    let request = json!({ "sequence": "room", "model": MODEL, "window": 10 });
    let mut keyed = request.clone();
    keyed["idempotency_key"] = json!("eval-1");
    let (status, job) = f.post("/v1/evaluations", &keyed).await;
    assert_eq!(status, StatusCode::CREATED, "{job}");
    assert_eq!(job["kind"], "evaluation");
    assert!(
        matches!(job["state"].as_str(), Some("queued" | "running")),
        "{job}"
    );
    assert!(job["result"].is_null());
    let id = job["id"].as_i64().unwrap();

    // A labelling job beside it, which the evaluation endpoints must not show.
    let labelling = json!({ "labelling": {
        "sequence": "room", "scenario": "slam", "frame_start": 1, "frame_end": 2,
        "stride": 1, "samples": 6
    }});
    let (status, label_job) = f.post("/v1/jobs", &labelling).await;
    assert_eq!(status, StatusCode::CREATED, "{label_job}");
    let label_id = label_job["id"].as_i64().unwrap();

    // Before it has a result: no plots (409, FAILED_PRECONDITION), a null result; a labelling
    // job cannot take the evaluation's idempotency key.
    let (status, body) = f
        .get(&format!("/v1/evaluations/{id}/plots/trajectory.svg"))
        .await;
    assert_eq!(status, StatusCode::CONFLICT, "{body}");
    assert_eq!(body["error"]["code"], "FAILED_PRECONDITION");
    let (status, early) = f.get(&format!("/v1/evaluations/{id}")).await;
    assert_eq!(status, StatusCode::OK, "{early}");
    assert!(
        early["result"].is_null() && early["plots"] == json!([]),
        "{early}"
    );
    let mut stolen = labelling.clone();
    stolen["idempotency_key"] = json!("eval-1");
    let (status, body) = f.post("/v1/jobs", &stolen).await;
    assert_eq!(status, StatusCode::CONFLICT, "{body}");

    // 6. Poll until done; the running stage shows at least once.
    let (done, details) = finish(&f, id).await;
    let seconds = (done["finished_at_ms"].as_i64().unwrap()
        - done["started_at_ms"].as_i64().unwrap()) as f64
        / 1e3;
    eprintln!("evaluation ran {seconds:.1} s; details seen: {details:?}");
    assert!(
        !details.is_empty(),
        "progress.detail never shown during a {seconds:.1} s run"
    );
    let stages = ["odometry ", "prediction ", "filter", "tuning", "metrics"];
    assert!(
        details
            .iter()
            .all(|d| stages.iter().any(|s| d.starts_with(s))),
        "{details:?}"
    );
    assert!(
        done["progress"]["detail"].is_null(),
        "cleared once finished"
    );
    assert_eq!(done["kind"], "evaluation");

    // 5. The result.
    let result = &done["result"];
    assert_eq!(result["frames"], FRAMES);
    assert_eq!(result["window"], 10);
    assert_eq!(result["scenario"], "slam");
    let names: Vec<&str> = result["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["odometry", "per_frame", "fixed"]);
    for run in result["runs"].as_array().unwrap() {
        let windows = run["windows"]["windows"].as_array().unwrap();
        assert_eq!(
            windows.len(),
            FRAMES / 10,
            "{}: {FRAMES} frames in windows of 10",
            run["name"]
        );
        for (k, w) in windows.iter().enumerate() {
            assert_eq!(w["start"], 10 * k);
            assert_eq!(w["len"], 10);
            assert!(w["ape_translation"]["rmse"].as_f64().unwrap().is_finite());
        }
        let mean = run["windows"]["mean_ape_translation_rmse"]
            .as_f64()
            .unwrap();
        assert!(mean.is_finite() && mean >= 0.0, "{}", run["name"]);
        // Filter rows carry the gated count and the measurement NEES with its bounds.
        let nees = &run["measurement_nees"];
        if run["name"] == "odometry" {
            assert!(nees.is_null() && run["gated_frames"].is_null());
        } else {
            assert_eq!(nees["frames"], FRAMES - 1, "{}", run["name"]);
            let (m, lo, hi) = (
                nees["mean"].as_f64().unwrap(),
                nees["lower"].as_f64().unwrap(),
                nees["upper"].as_f64().unwrap(),
            );
            assert!(m.is_finite() && m > 0.0 && lo < 6.0 && 6.0 < hi, "{nees}");
            assert!(run["gated_frames"].as_u64().unwrap() < FRAMES as u64);
        }
    }
    let improvement = &result["improvement"];
    for key in ["ape_percent", "rpe_percent"] {
        let v = improvement[key].as_f64();
        assert!(
            v.is_some_and(f64::is_finite),
            "improvement.{key}: {improvement}"
        );
    }
    assert_eq!(
        improvement["windows"].as_array().unwrap().len(),
        FRAMES / 10
    );
    let noise = &result["process_noise"];
    assert_eq!(noise["tuned"], true);
    assert_eq!(result["measurement"], "pose");
    assert!(noise["jerk_psd"].as_f64().unwrap() > 0.0);
    assert!(noise["angular_jerk_psd"].as_f64().unwrap() > 0.0);
    let (status, model) = f.get(&format!("/v1/models/{MODEL}")).await;
    assert_eq!(status, StatusCode::OK, "{model}");
    assert_eq!(result["model"]["name"], MODEL);
    assert_eq!(result["model"]["version"], model["serving_version"]);
    assert_eq!(result["model"]["sha256"], model["serving"]["sha256"]);
    assert_eq!(
        result["model"]["sha256"],
        sha256_hex(&std::fs::read(fixture("linear.onnx")).unwrap())
    );

    // Plots.
    let plots: Vec<String> = done["plots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap().to_string())
        .collect();
    assert_eq!(plots.len(), 5, "{plots:?}");
    for name in &plots {
        let r = f
            .http
            .get(
                f.server
                    .url(&format!("/v1/evaluations/{id}/plots/{name}.svg")),
            )
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK, "{name}");
        let kind = r.headers()["content-type"].to_str().unwrap().to_string();
        assert!(kind.starts_with("image/svg+xml"), "{name}: {kind}");
        let svg = r.text().await.unwrap();
        let head = svg.trim_start();
        assert!(
            head.starts_with("<?xml") || head.starts_with("<svg"),
            "{name}: {}",
            &svg[..svg.len().min(80)]
        );
        assert!(svg.contains("</svg>"), "{name}: complete");
    }
    for path in [
        format!("/v1/evaluations/{id}/plots/nope.svg"),
        format!("/v1/evaluations/{id}/plots/trajectory.png"),
        format!("/v1/evaluations/{label_id}/plots/trajectory.svg"),
        format!("/v1/evaluations/{label_id}"),
        "/v1/evaluations/9999".into(),
    ] {
        let (status, body) = f.get(&path).await;
        assert_eq!(status, StatusCode::NOT_FOUND, "{path}: {body}");
        assert_eq!(body["error"]["code"], "NOT_FOUND", "{path}");
    }
    let (status, body) = f.get("/v1/evaluations/abc").await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");

    // The list: evaluations only, without results.
    let (status, list) = f.get("/v1/evaluations").await;
    assert_eq!(status, StatusCode::OK, "{list}");
    let items = list["evaluations"].as_array().unwrap();
    let ids: Vec<i64> = items.iter().map(|e| e["id"].as_i64().unwrap()).collect();
    assert_eq!(ids, [id], "labelling job {label_id} must not be listed");
    assert!(items.iter().all(|e| e["kind"] == "evaluation"));
    assert!(items.iter().all(|e| e["result"].is_null()), "{list}");
    let (_, jobs) = f.get("/v1/jobs").await;
    assert!(
        jobs["jobs"]
            .as_array()
            .unwrap()
            .iter()
            .any(|j| j["id"] == label_id),
        "{jobs}"
    );

    // gRPC: the same result document; the list.
    let mut grpc = f.evaluation_client().await;
    let e = grpc
        .get_evaluation(pb::GetEvaluationRequest { id })
        .await
        .unwrap()
        .into_inner();
    #[allow(deprecated)]
    {
        let stored: Value = serde_json::from_str(&e.result_json).unwrap();
        assert_eq!(&stored, result);
        assert_eq!(e.plots, plots);
    }
    // The typed result: the REST document's numbers, no JSON parser needed.
    let typed = e.result.as_ref().expect("a typed result");
    assert_eq!(typed.sequence, result["sequence"].as_str().unwrap());
    assert_eq!(typed.frames, result["frames"].as_u64().unwrap());
    assert_eq!(typed.window, result["window"].as_u64().unwrap());
    assert_eq!(typed.scenario(), pb::Scenario::Slam);
    assert_eq!(
        typed.model.as_ref().unwrap().version,
        result["model"]["version"].as_u64().unwrap()
    );
    let fixed: Vec<f64> = result["fixed_covariance"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|row| row.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()))
        .collect();
    assert_eq!(typed.fixed_covariance, fixed);
    let names: Vec<&str> = typed.runs.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, ["odometry", "per_frame", "fixed"]);
    for (run, want) in typed.runs.iter().zip(result["runs"].as_array().unwrap()) {
        let w = run.windows.as_ref().unwrap();
        assert_eq!(
            w.mean_ape_translation_rmse,
            want["windows"]["mean_ape_translation_rmse"]
                .as_f64()
                .unwrap()
        );
        assert_eq!(
            w.windows.len(),
            want["windows"]["windows"].as_array().unwrap().len()
        );
        let whole = run.whole.as_ref().unwrap();
        assert_eq!(
            whole.ape_translation.as_ref().unwrap().rmse,
            want["whole"]["ape_translation"]["rmse"].as_f64().unwrap()
        );
    }
    let improvement = typed.improvement.as_ref().unwrap();
    assert_eq!(
        improvement.ape_percent,
        result["improvement"]["ape_percent"].as_f64().unwrap()
    );
    assert_eq!(e.plot_kinds.len(), 5);
    assert_eq!(e.plot_kinds[0], pb::Plot::Trajectory as i32);
    let j = e.job.unwrap();
    assert_eq!((j.id, j.job_state()), (id, pb::JobState::Succeeded));
    assert_eq!(j.job_kind(), pb::JobKind::Evaluation);
    let Some(pb::job::Resolved::Evaluation(spec)) = &j.resolved else {
        panic!("no typed evaluation spec: {:?}", j.resolved);
    };
    assert_eq!(
        spec.modes,
        [pb::RunMode::PerFrame as i32, pb::RunMode::Fixed as i32]
    );
    assert_eq!(spec.measurement, "pose");
    assert_eq!(spec.outlier_gate, scancov::evaluation::OUTLIER_GATE);
    assert_eq!(spec.model.as_ref().unwrap().name, MODEL);
    let e = grpc
        .get_evaluation(pb::GetEvaluationRequest { id: label_id })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    let listed = grpc
        .list_evaluations(pb::ListEvaluationsRequest::default())
        .await
        .unwrap()
        .into_inner();
    let grpc_ids: Vec<i64> = listed
        .evaluations
        .iter()
        .map(|e| e.job.as_ref().unwrap().id)
        .collect();
    assert_eq!(grpc_ids, [id]);

    // Idempotency: the same key and request → the same job (200, now with its result); the same
    // key with another request → 409; gRPC with the same key and request → the same job.
    let (status, again) = f.post("/v1/evaluations", &keyed).await;
    assert_eq!(status, StatusCode::OK, "{again}");
    assert_eq!(again["id"], id);
    assert_eq!(&again["result"], result);
    let mut other = keyed.clone();
    other["window"] = json!(15);
    let (status, conflict) = f.post("/v1/evaluations", &other).await;
    assert_eq!(status, StatusCode::CONFLICT, "{conflict}");
    assert_eq!(conflict["error"]["code"], "ALREADY_EXISTS");
    let same = grpc
        .submit_evaluation(pb::SubmitEvaluationRequest {
            sequence: "room".into(),
            model: MODEL.into(),
            window: Some(10),
            idempotency_key: "eval-1".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(same.job.unwrap().id, id);

    // Bad requests: nothing is queued.
    let with = |extra: Value| {
        let mut body = request.clone();
        for (k, v) in extra.as_object().unwrap() {
            body[k] = v.clone();
        }
        body
    };
    let cases = [
        (
            with(json!({"window": 1})),
            StatusCode::BAD_REQUEST,
            "window must be in 2..=100000 frames, got 1",
        ),
        (
            with(json!({"window": 100_001})),
            StatusCode::BAD_REQUEST,
            "window must be in 2..=100000 frames",
        ),
        (
            with(json!({"map_frames": 501})),
            StatusCode::BAD_REQUEST,
            "map_frames must be in 1..=500, got 501",
        ),
        (
            with(json!({"map_frames": 101})),
            StatusCode::BAD_REQUEST,
            "map_frames must be ≤ 100, got 101 (this server's max_map_frames",
        ),
        (
            with(json!({"modes": ["nope"]})),
            StatusCode::BAD_REQUEST,
            "unknown mode `nope`",
        ),
        (
            with(json!({"modes": ["fixed", "fixed"]})),
            StatusCode::BAD_REQUEST,
            "must not repeat",
        ),
        (
            with(json!({"modes": []})),
            StatusCode::BAD_REQUEST,
            "at least one",
        ),
        (
            with(json!({"scenario": "localization"})),
            StatusCode::BAD_REQUEST,
            "scenario `localization` is not supported",
        ),
        (
            with(json!({"map_frames": 0})),
            StatusCode::BAD_REQUEST,
            "map_frames",
        ),
        (
            with(json!({"measurement": "delta"})),
            StatusCode::BAD_REQUEST,
            "unknown measurement `delta`: expected pose or increment",
        ),
        (
            with(json!({"outlier_gate": 1.5})),
            StatusCode::BAD_REQUEST,
            "outlier_gate must be in (0, 1], got 1.5",
        ),
        (
            with(json!({"speed": 3})),
            StatusCode::BAD_REQUEST,
            "unknown field `speed`",
        ),
        (
            json!({"model": MODEL}),
            StatusCode::BAD_REQUEST,
            "missing field `sequence`",
        ),
        (
            with(json!({"idempotency_key": 7})),
            StatusCode::BAD_REQUEST,
            "idempotency_key",
        ),
        (
            with(json!({"sequence": "missing"})),
            StatusCode::NOT_FOUND,
            "sequence `missing` not found",
        ),
        (
            with(json!({"sequence": "../x"})),
            StatusCode::BAD_REQUEST,
            "outside the data root",
        ),
        (
            with(json!({"model": "nope"})),
            StatusCode::NOT_FOUND,
            "unknown model `nope`",
        ),
        (
            with(json!({"wheel_speed": true})),
            StatusCode::BAD_REQUEST,
            "wheel_speed: sequence `room` has no wheel_speed.txt",
        ),
    ];
    for (body, status, needle) in &cases {
        let (got, answer) = f.post("/v1/evaluations", body).await;
        assert_eq!(got, *status, "{body}: {answer}");
        assert!(
            message(&answer).contains(needle),
            "{body}: `{}` lacks `{needle}`",
            message(&answer)
        );
    }
    let r = f
        .http
        .post(f.server.url("/v1/evaluations"))
        .header("content-type", "application/json")
        .body("{\"sequence\": ")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::BAD_REQUEST);
    for (r, code) in [
        (
            pb::SubmitEvaluationRequest {
                sequence: "room".into(),
                window: Some(1),
                model: MODEL.into(),
                ..Default::default()
            },
            Code::InvalidArgument,
        ),
        (
            pb::SubmitEvaluationRequest {
                sequence: "room".into(),
                model: MODEL.into(),
                measurement: "delta".into(),
                ..Default::default()
            },
            Code::InvalidArgument,
        ),
        (
            pb::SubmitEvaluationRequest {
                sequence: "room".into(),
                model: MODEL.into(),
                outlier_gate: Some(0.0),
                ..Default::default()
            },
            Code::InvalidArgument,
        ),
        (
            pb::SubmitEvaluationRequest {
                sequence: "room".into(),
                model: MODEL.into(),
                wheel_speed: Some(true),
                ..Default::default()
            },
            Code::InvalidArgument,
        ),
        (
            pb::SubmitEvaluationRequest {
                sequence: "missing".into(),
                model: MODEL.into(),
                ..Default::default()
            },
            Code::NotFound,
        ),
        (
            pb::SubmitEvaluationRequest {
                sequence: "room".into(),
                model: "nope".into(),
                ..Default::default()
            },
            Code::NotFound,
        ),
    ] {
        let e = grpc.submit_evaluation(r.clone()).await.unwrap_err();
        assert_eq!(e.code(), code, "{r:?}: {}", e.message());
    }
    let (_, list) = f.get("/v1/evaluations").await;
    assert_eq!(list["evaluations"].as_array().unwrap().len(), 1, "{list}");

    // One mode, no tuning, increments, with the wheel speed (the reference's body-x speed):
    // no improvement, the filter's default process noise.
    let room = Sequence::open(&f.root().join("room")).unwrap();
    let times = room.frame_times();
    let speeds: Vec<f64> = (0..room.len())
        .map(|k| {
            let (a, b) = if k + 1 < room.len() {
                (k, k + 1)
            } else {
                (k - 1, k)
            };
            let step = room.poses[a].inverse() * room.poses[b];
            step.translation.x / (times[b] - times[a])
        })
        .collect();
    scancov::cloud::io::poses::write_wheel_speeds(&f.root().join("room/wheel_speed.txt"), &speeds)
        .unwrap();
    let (status, job) = f
        .post(
            "/v1/evaluations",
            &json!({ "sequence": "room", "model": MODEL, "window": 20, "modes": ["per_frame"],
                     "tune": false, "map_frames": 5, "measurement": "increment",
                     "outlier_gate": 0.7, "wheel_speed": true }),
        )
        .await;
    assert_eq!(status, StatusCode::CREATED, "{job}");
    let (done, _) = finish(&f, job["id"].as_i64().unwrap()).await;
    let result = &done["result"];
    let names: Vec<&str> = result["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["odometry", "per_frame"]);
    assert_eq!(
        result["runs"][1]["windows"]["windows"]
            .as_array()
            .unwrap()
            .len(),
        FRAMES / 20
    );
    assert!(result["improvement"].is_null(), "{}", result["improvement"]);
    assert_eq!(
        result["process_noise"],
        json!({ "jerk_psd": 1.0, "angular_jerk_psd": 0.1, "tuned": false })
    );
    assert_eq!(result["measurement"], "increment");
    assert_eq!(result["wheel_speed"], true);
    assert_eq!(job["spec"]["measurement"], "increment", "{job}");
    assert_eq!(job["spec"]["wheel_speed"], true, "{job}");
    assert_eq!(job["spec"]["outlier_gate"], 0.7, "{job}");
}

/// "12 numbers row-major or 3 rows of 4" / "36 numbers or 6 rows of 6": other shapes with the
/// right count (2 rows of 6 for a pose, 4 rows of 9 for a covariance) must be refused, not
/// flattened.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn matrices_given_as_rows_must_have_the_documented_shape() {
    let f = start(3);
    let t = trajectory(10, 10);
    let mut body = Req::given(&t, "per_frame").json();
    let v = row12(&t.measured[1]);
    body["poses"][1] = json!([v[..6].to_vec(), v[6..].to_vec()]);
    let (status, answer) = f.post("/v1/filter", &body).await;
    assert_eq!(
        status,
        StatusCode::BAD_REQUEST,
        "a pose as 2 rows of 6 was accepted"
    );
    assert!(message(&answer).contains("pose 1"), "{}", message(&answer));
    let mut body = Req::given(&t, "per_frame").json();
    let c = row36(&t.covariances[2]);
    body["covariances"][2] = json!(
        (0..4)
            .map(|i| c[9 * i..9 * i + 9].to_vec())
            .collect::<Vec<_>>()
    );
    let (status, answer) = f.post("/v1/filter", &body).await;
    assert_eq!(
        status,
        StatusCode::BAD_REQUEST,
        "a covariance as 4 rows of 9 was accepted"
    );
    assert!(
        message(&answer).contains("covariance 2"),
        "{}",
        message(&answer)
    );
}
