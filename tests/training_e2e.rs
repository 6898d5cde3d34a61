//! The learning loop end to end, with every real component: `scancov simulate` → `scancov label`
//! → `scancov export` → `python -m scancov_train train` (a few steps of PyTorch, ONNX export
//! validated in onnxruntime) → a real `scancov serve` loads the model from its repository and
//! serves SPD covariances for scans of the sequence — the same numbers onnxruntime gives in
//! Python on the exported training rows, so preprocessing exists once.
//!
//! Needs the project's Python environment (`.venv`, which `make test` creates; or set
//! `SCANCOV_PYTHON` to an interpreter with `training/` installed).

use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::Matrix6;
use scancov::api::grpc::pb;
use scancov::api::grpc::pb::covariance_service_client::CovarianceServiceClient;
use scancov::cloud::io::kitti_bin;
use scancov::model::onnx::sha256_hex;

mod support;
use support::models::{assert_close, pack};
use support::{Endpoint, Server};

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("SCANCOV_PYTHON") {
        return p.into();
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    assert!(
        venv.exists(),
        "{} is missing: run `make test` (it creates the project's Python environment with \
         training/'s dependencies) or set SCANCOV_PYTHON",
        venv.display()
    );
    venv
}

/// Runs a command, panicking with its output if it fails; returns stdout.
fn run(cmd: &mut Command) -> String {
    let out = cmd.output().expect("starting a command");
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn scancov(dir: &Path, args: &[&str]) -> String {
    run(Command::new(env!("CARGO_BIN_EXE_scancov"))
        .current_dir(dir)
        .args(args))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simulate_label_export_train_serve() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // A sparse sensor keeps the labelling of a debug build to seconds.
    std::fs::write(
        d.join("sensor.json"),
        r#"{"beams": 16, "azimuth_steps": 360}"#,
    )
    .unwrap();
    scancov(
        d,
        &[
            "simulate",
            "--world",
            "mixed",
            "--frames",
            "16",
            "--seed",
            "5",
            "--sensor",
            "sensor.json",
            "--out",
            "seq",
        ],
    );
    let labelled = scancov(
        d,
        &[
            "label",
            "--sequence",
            "seq",
            "--scenario",
            "slam",
            "--stride",
            "3",
            "--samples",
            "6",
            "--db",
            "labels.db",
            "--json",
            "--threads",
            "2",
        ],
    );
    let labelled: serde_json::Value = serde_json::from_str(&labelled).unwrap();
    let job = labelled["job_id"].as_i64().unwrap().to_string();
    scancov(
        d,
        &[
            "export",
            "--db",
            "labels.db",
            "--job",
            &job,
            "--out",
            "ds",
            "--num-points",
            "256",
            "--voxel",
            "0.3",
            "--max-range",
            "60",
            "--sampling",
            "fps",
        ],
    );

    // Train a few steps straight into the repository layout the server watches.
    let version = d.join("models/slam/1");
    run(Command::new(python())
        .current_dir(d)
        .args([
            "-m",
            "scancov_train",
            "train",
            "--data",
            "ds",
            "--arch",
            "pointnet2",
        ])
        .arg("--out")
        .arg(&version)
        .args([
            "--epochs",
            "2",
            "--max-steps",
            "3",
            "--seed",
            "1",
            "--threads",
            "2",
        ]));
    let model_file = version.join("model.onnx");
    let record: serde_json::Value =
        serde_json::from_slice(&std::fs::read(version.join("training.json")).unwrap()).unwrap();
    assert_eq!(record["export"]["ir_version"].as_i64().unwrap(), 10);
    assert!(record["history"].as_array().unwrap().len() <= 2);

    // What onnxruntime gives in Python for the exported rows (points.npy, made by Rust's export):
    // Σ = L Lᵀ + diag(scancov.floor) and p, the default (mixture) loss's two outputs.
    let index: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(d.join("ds/index.json")).unwrap()).unwrap();
    let reference = run(Command::new(python()).current_dir(d).args([
        "-c",
        "import json, numpy as np, onnxruntime as ort, sys\n\
         s = ort.InferenceSession(sys.argv[1], providers=['CPUExecutionProvider'])\n\
         l, p = s.run(['cholesky', 'outlier_probability'], {'points': np.load('ds/points.npy')})\n\
         floor = json.loads(s.get_modelmeta().custom_metadata_map['scancov.floor'])\n\
         sigma = l.astype(np.float64) @ np.swapaxes(l, 1, 2).astype(np.float64) + np.diag(floor)\n\
         print(json.dumps({'sigma': sigma.reshape(len(l), 36).tolist(), 'p': p.tolist()}))",
        model_file.to_str().unwrap(),
    ]));
    let reference: serde_json::Value = serde_json::from_str(&reference).unwrap();
    let sigmas: Vec<Vec<f64>> = serde_json::from_value(reference["sigma"].clone()).unwrap();
    let probabilities: Vec<f64> = serde_json::from_value(reference["p"].clone()).unwrap();
    assert_eq!(sigmas.len(), index.len());

    let server = Server::start(
        &d.join("scancov.db"),
        d,
        &[
            "--models",
            d.join("models").to_str().unwrap(),
            "--default-model",
            "slam",
        ],
    );
    let mut client = CovarianceServiceClient::connect(server.grpc_url())
        .await
        .unwrap();
    let sha = sha256_hex(&std::fs::read(&model_file).unwrap());
    for (row, entry) in index.iter().enumerate() {
        let frame = entry["frame"].as_u64().unwrap();
        let scan = kitti_bin::read(&d.join(format!("seq/velodyne/{frame:06}.bin"))).unwrap();
        let r = client
            .predict(pb::PredictRequest {
                model: "slam".into(),
                scan: Some(pb::Scan {
                    data: pack(&scan, false),
                    layout: pb::PointLayout::Xyz as i32,
                    stride: 0,
                    ..Default::default()
                }),
                pose: None,
                request_id: String::new(),
                skip_scan_diagnostics: false,
            })
            .await
            .unwrap()
            .into_inner();
        let sigma = Matrix6::from_row_slice(&r.covariance);
        assert!(sigma.iter().all(|v| v.is_finite()));
        assert_eq!(sigma, sigma.transpose());
        assert!(
            sigma.cholesky().is_some(),
            "frame {frame}: not SPD: {sigma}"
        );
        let m = r.model.unwrap();
        assert_eq!((m.name.as_str(), m.version), ("slam", 1));
        assert_eq!(m.sha256, sha);
        // Float32 inference may differ in the last bits.
        let want = Matrix6::from_row_slice(&sigmas[row]);
        assert_close(&sigma, &want, 1e-4);
        let p = r
            .outlier_probability
            .expect("the default loss is the two-part mixture");
        assert!(
            (p - probabilities[row]).abs() < 1e-5,
            "frame {frame}: p {p} vs {}",
            probabilities[row]
        );
    }

    // The model the server reports is the trained one, with the dataset's preprocessing.
    let status: serde_json::Value = reqwest::get(server.url("/v1/models/slam"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(status["serving_version"], 1, "{status}");
    assert_eq!(status["serving"]["arch"], "pointnet2", "{status}");
    assert_eq!(status["serving"]["loss"], "mixture", "{status}");
    assert_eq!(status["serving"]["outlier_probability"], true, "{status}");
}
