//! `scancov icp` end to end: the binary on files it reads, its JSON, its help and its errors.

use std::path::Path;
use std::process::{Command, Output};

use scancov::cloud::PointCloud;
use scancov::cloud::io::{transform::write_transform, write_cloud};
use scancov::cloud::synthetic::{room, sample};
use scancov::geometry::{Se3, Tangent};

fn scancov(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_scancov"))
        .args(args)
        .output()
        .expect("run scancov")
}

fn truth() -> Se3 {
    Se3::exp(&Tangent::new(0.5, -0.3, 0.05, 0.01, -0.01, 0.1))
}

/// Writes a synthetic pair in `ext` format and returns (source, target) paths.
fn write_pair(dir: &Path, ext: &str) -> (String, String) {
    let source = dir.join(format!("source.{ext}"));
    let target = dir.join(format!("target.{ext}"));
    write_cloud(&source, &sample(&room(), 100.0, 0.01, &truth(), 2)).unwrap();
    write_cloud(&target, &sample(&room(), 100.0, 0.01, &Se3::identity(), 1)).unwrap();
    (source.display().to_string(), target.display().to_string())
}

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "scancov failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON object")
}

fn matrix(v: &serde_json::Value, rows: usize) -> Vec<Vec<f64>> {
    let m: Vec<Vec<f64>> = serde_json::from_value(v.clone()).unwrap();
    assert_eq!(m.len(), rows);
    assert!(m.iter().all(|r| r.len() == rows));
    m
}

#[test]
fn icp_prints_the_documented_json_and_recovers_the_transform() {
    let dir = tempfile::tempdir().unwrap();
    for ext in ["ply", "pcd", "bin"] {
        let (s, t) = write_pair(dir.path(), ext);
        let v = json(&scancov(&["icp", "--source", &s, "--target", &t, "--json"]));
        let m = matrix(&v["transform"], 4);
        let expected = truth().to_matrix();
        for r in 0..4 {
            for c in 0..4 {
                assert!((m[r][c] - expected[(r, c)]).abs() < 5e-3, "{ext}: {m:?}");
            }
        }
        assert_eq!(v["converged"], true);
        assert!(v["iterations"].as_u64().unwrap() >= 2);
        assert!(v["inliers"].as_u64().unwrap() > 1000);
        assert!(v["inlier_ratio"].as_f64().unwrap() > 0.9);
        assert!(v["rmse"].as_f64().unwrap() < 0.03);
        let h = matrix(&v["hessian"], 6);
        let cov = matrix(&v["covariance"], 6);
        assert!(h[0][0] > 0.0 && cov[0][0] > 0.0 && cov[5][5] > 0.0);
        assert!(v["preprocess_ms"].as_f64().unwrap() > 0.0);
        assert!(v["registration_ms"].as_f64().unwrap() > 0.0);
        assert_eq!(v["degenerate"], false);
    }
}

#[test]
fn init_file_and_thread_count_do_not_change_the_answer() {
    let dir = tempfile::tempdir().unwrap();
    let (s, t) = write_pair(dir.path(), "ply");
    let init = dir.path().join("init.txt");
    write_transform(
        &init,
        &Se3::exp(&Tangent::new(0.4, -0.2, 0.0, 0.0, 0.0, 0.08)),
    )
    .unwrap();
    let init = init.display().to_string();
    let run = |threads: &str| {
        let v = json(&scancov(&[
            "icp",
            "--source",
            &s,
            "--target",
            &t,
            "--init",
            &init,
            "--threads",
            threads,
            "--json",
        ]));
        (
            v["transform"].clone(),
            v["hessian"].clone(),
            v["iterations"].clone(),
        )
    };
    assert_eq!(run("1"), run("2"));
}

#[test]
fn help_shows_every_default() {
    let out = scancov(&["icp", "--help"]);
    let help = String::from_utf8_lossy(&out.stdout);
    for expected in [
        "--preset <PRESET>",
        "[default: labelling]",
        "--max-correspondence-distance <MAX_CORRESPONDENCE_DISTANCE>",
        "labelling: 2.0, accurate: 1.0",
        "Both presets: 50",
        "Both presets: 1e-4",
        "Both presets: 1e-5",
        "labelling: none, accurate: huber:0.1",
        "labelling: 0.1, accurate: 0.03",
        "Both presets: 0.1",
        "Both presets: 0.25",
        "Both presets: 20",
    ] {
        assert!(help.contains(expected), "missing `{expected}` in:\n{help}");
    }
}

/// The accurate preset changes the registration, and flags given put over it give back the
/// labelling preset's answer bit for bit.
#[test]
fn presets_are_flags_underneath() {
    let dir = tempfile::tempdir().unwrap();
    let (s, t) = write_pair(dir.path(), "ply");
    let run = |extra: &[&str]| {
        let mut args = vec!["icp", "--source", &s, "--target", &t, "--json"];
        args.extend_from_slice(extra);
        let v = json(&scancov(&args));
        (
            v["transform"].clone(),
            v["inliers"].clone(),
            v["hessian"].clone(),
        )
    };
    let labelling = run(&[]);
    assert_eq!(run(&["--preset", "labelling"]), labelling);
    let accurate = run(&["--preset", "accurate"]);
    assert_ne!(accurate, labelling);
    let overridden = run(&[
        "--preset",
        "accurate",
        "--kernel",
        "none",
        "--max-correspondence-distance",
        "2",
        "--max-surface-variation",
        "0.1",
    ]);
    assert_eq!(overridden, labelling);
    fails_with(
        &["icp", "--source", &s, "--target", &t, "--preset", "fast"],
        &["unknown ICP preset `fast`", "labelling, accurate"],
    );
}

fn fails_with(args: &[&str], needles: &[&str]) {
    let out = scancov(args);
    assert!(!out.status.success(), "{args:?} should fail");
    let err = String::from_utf8_lossy(&out.stderr);
    for n in needles {
        assert!(err.contains(n), "stderr lacks `{n}`: {err}");
    }
}

#[test]
fn bad_input_gets_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let (s, t) = write_pair(dir.path(), "ply");
    let d = |name: &str| dir.path().join(name).display().to_string();

    fails_with(
        &["icp", "--source", &d("missing.ply"), "--target", &t],
        &["missing.ply"],
    );

    std::fs::write(d("truncated.bin"), [0u8; 20]).unwrap();
    fails_with(
        &["icp", "--source", &d("truncated.bin"), "--target", &t],
        &["truncated.bin", "16"],
    );

    write_cloud(Path::new(&d("empty.ply")), &PointCloud::default()).unwrap();
    fails_with(
        &["icp", "--source", &d("empty.ply"), "--target", &t],
        &["source has 0 points"],
    );

    std::fs::write(d("init.txt"), "1 0 0").unwrap();
    fails_with(
        &[
            "icp",
            "--source",
            &s,
            "--target",
            &t,
            "--init",
            &d("init.txt"),
        ],
        &["init.txt", "found 3"],
    );

    std::fs::write(d("cloud.xyz"), "0 0 0").unwrap();
    fails_with(
        &["icp", "--source", &d("cloud.xyz"), "--target", &t],
        &["cloud.xyz", "extension"],
    );

    fails_with(
        &["icp", "--source", &s, "--target", &t, "--kernel", "tukey:1"],
        &["unknown kernel"],
    );
    fails_with(
        &[
            "icp",
            "--source",
            &s,
            "--target",
            &t,
            "--max-correspondence-distance=-1",
        ],
        &["max_correspondence_distance"],
    );
}

#[test]
fn serve_help_shows_the_settings_defaults() {
    let out = scancov(&["serve", "--help"]);
    let help = String::from_utf8_lossy(&out.stdout).replace(char::is_whitespace, "");
    let d = scancov::config::Settings::default();
    // Each flag's text is `HELP [default: VALUE; env SCANCOV_KEY]`, VALUE from the real
    // defaults (spaces removed above).
    for (value, env) in [
        (d.grpc_addr.to_string(), "GRPC_ADDR"),
        (d.http_addr.to_string(), "HTTP_ADDR"),
        (d.db.display().to_string(), "DB"),
        (d.data_root.display().to_string(), "DATA_ROOT"),
        (d.models.display().to_string(), "MODELS"),
        (d.workers.to_string(), "WORKERS"),
        (d.lease_seconds.to_string(), "LEASE_SECONDS"),
        (d.max_attempts.to_string(), "MAX_ATTEMPTS"),
        (
            d.request_timeout_seconds.to_string(),
            "REQUEST_TIMEOUT_SECONDS",
        ),
        (d.default_model.clone(), "DEFAULT_MODEL"),
        (d.model_poll_ms.to_string(), "MODEL_POLL_MS"),
        (d.inference_sessions.to_string(), "INFERENCE_SESSIONS"),
        (d.intra_op_threads.to_string(), "INTRA_OP_THREADS"),
        (d.max_batch.to_string(), "MAX_BATCH"),
        (d.max_batch_delay_ms.to_string(), "MAX_BATCH_DELAY_MS"),
        (d.queue_capacity.to_string(), "QUEUE_CAPACITY"),
        (d.max_message_bytes.to_string(), "MAX_MESSAGE_BYTES"),
        ("empty".to_string(), "ONNXRUNTIME"),
    ] {
        let shown = format!("[default:{value};envSCANCOV_{env}]");
        assert!(
            help.contains(&shown),
            "`scancov serve --help` lacks {shown}"
        );
    }
}
