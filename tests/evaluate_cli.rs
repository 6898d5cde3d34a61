//! `scancov filter` and `scancov evaluate` end to end on a small synthetic sequence with the
//! fixture model: files written, the table printed, bad input refused with a clear message.

mod support;

use std::path::PathBuf;
use std::process::Command;

use scancov::cloud::io::poses::{read_poses, write_poses, write_wheel_speeds};

fn scancov(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_scancov"))
        .args(args)
        .output()
        .expect("scancov runs")
}

/// `scancov evaluate --sequence SEQ --models MODELS` with `extra` arguments.
fn evaluate(seq: &str, models: &str, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["evaluate", "--sequence", seq, "--models", models];
    args.extend_from_slice(extra);
    scancov(&args)
}

/// A 24-scan room sequence and a model repository whose `slam` v1 is the fixture `model`, in a
/// temporary directory (kept alive by the first element).
fn room_with_model(model: &str) -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("room");
    support::room_sequence(&seq, 24);
    let models = dir.path().join("models");
    support::models::put_model(&models, "slam", 1, model);
    (dir, seq, models)
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn filter_and_evaluate_run_on_a_room_sequence_with_the_fixture_model() {
    let (dir, seq, models) = room_with_model("linear.onnx");
    let (seq_s, models_s) = (seq.to_str().unwrap(), models.to_str().unwrap());

    // filter: poses (the reference itself) + predicted covariances, both modes.
    let out = dir.path().join("filtered.txt");
    let run = scancov(&[
        "filter",
        "--poses",
        &format!("{seq_s}/poses.txt"),
        "--model",
        "slam",
        "--sequence",
        seq_s,
        "--models",
        models_s,
        "--mode",
        "both",
        "--out",
        out.to_str().unwrap(),
        "--covariances-out",
        dir.path().join("cov.txt").to_str().unwrap(),
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    let log = stderr(&run);
    assert!(log.contains("model slam v1 sha256"), "{log}");
    for mode in ["per_frame", "fixed"] {
        let poses = read_poses(&dir.path().join(format!("filtered.{mode}.txt"))).unwrap();
        assert_eq!(poses.len(), 24);
        let cov = std::fs::read_to_string(dir.path().join(format!("cov.{mode}.txt"))).unwrap();
        assert_eq!(cov.lines().count(), 24);
        assert!(cov.lines().all(|l| l.split_whitespace().count() == 36));
        assert!(
            log.contains(&format!("{mode}: 24 poses, mean NIS")),
            "{log}"
        );
    }

    // evaluate: the table, the JSON result and the plots.
    let result = dir.path().join("result.json");
    let plots = dir.path().join("plots");
    let series = dir.path().join("series.json");
    let run = scancov(&[
        "evaluate",
        "--sequence",
        seq_s,
        "--models",
        models_s,
        "--window",
        "8",
        "--out",
        result.to_str().unwrap(),
        "--plots",
        plots.to_str().unwrap(),
        "--series",
        series.to_str().unwrap(),
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    let table = String::from_utf8_lossy(&run.stdout);
    assert!(table.contains("room: 24 frames, 3 windows of 8"), "{table}");
    // --series: the per-frame data behind the plots, one entry per frame and run.
    let series: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&series).unwrap()).unwrap();
    assert_eq!(series["reference_xy"].as_array().unwrap().len(), 24);
    assert_eq!(series["variance_x"].as_array().unwrap().len(), 24);
    assert!(
        series["variance_x"][5].as_f64().unwrap() > 0.0,
        "{}",
        series["variance_x"]
    );
    let runs: Vec<&str> = series["runs_xy"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r[0].as_str().unwrap())
        .collect();
    assert!(
        runs.contains(&"odometry") && runs.contains(&"per_frame"),
        "{runs:?}"
    );
    assert_eq!(series["windows"].as_array().unwrap().len(), 3);
    assert!(
        table.contains("improvement of per-frame over fixed"),
        "{table}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&result).unwrap()).unwrap();
    let names: Vec<&str> = json["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["odometry", "per_frame", "fixed"]);
    assert_eq!(json["model"]["version"], 1);
    assert!(json["process_noise"]["tuned"].as_bool().unwrap());
    for plot in scancov::evaluation::Plot::ALL {
        let name = plot.as_str();
        let svg = std::fs::read_to_string(plots.join(format!("{name}.svg"))).unwrap();
        assert!(svg.contains("<svg"), "{name}");
    }
    assert_eq!(json["measurement"], "pose");

    // --measurement increment: every filter row fuses the odometry's increments instead (other
    // numbers, the same odometry row), and says so; an unknown kind is refused by name.
    let increments = dir.path().join("increments.json");
    let run = evaluate(
        seq_s,
        models_s,
        &[
            "--window",
            "8",
            "--measurement",
            "increment",
            "--out",
            increments.to_str().unwrap(),
        ],
    );
    assert!(run.status.success(), "{}", stderr(&run));
    let table = String::from_utf8_lossy(&run.stdout);
    assert!(table.contains("odometry fused as increments"), "{table}");
    let inc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&increments).unwrap()).unwrap();
    assert_eq!(inc["measurement"], "increment");
    let ape = |j: &serde_json::Value, run: usize| {
        j["runs"][run]["windows"]["mean_ape_translation_rmse"]
            .as_f64()
            .unwrap()
    };
    assert_eq!(ape(&inc, 0), ape(&json, 0));
    assert_ne!(ape(&inc, 1), ape(&json, 1));
    let run = evaluate(seq_s, models_s, &["--measurement", "delta"]);
    assert!(!run.status.success());
    assert!(
        stderr(&run).contains("unknown measurement `delta`"),
        "{}",
        stderr(&run)
    );
}

/// The odometer: `evaluate --wheel-speed` and `filter --wheel-speeds FILE` /
/// `--wheel-speed-from-sequence` fuse one speed per scan (other numbers, and the table says so);
/// a sequence without wheel_speed.txt, a file of the wrong count or a speed in km/h is refused
/// with a message naming it.
#[test]
fn the_wheel_speed_is_fused_when_asked_and_refused_when_missing_or_wrong() {
    let (dir, seq, models) = room_with_model("linear.onnx");
    let (seq_s, models_s) = (seq.to_str().unwrap(), models.to_str().unwrap());
    let evaluate = |extra: &[&str], out: &std::path::Path| {
        let mut args = vec![
            "--window",
            "8",
            "--measurement",
            "increment",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        evaluate(seq_s, models_s, &args)
    };
    let run = evaluate(&["--wheel-speed"], &dir.path().join("x.json"));
    assert!(!run.status.success());
    assert!(
        stderr(&run).contains("has no wheel_speed.txt"),
        "{}",
        stderr(&run)
    );

    // The reference's own body-x speed, one per scan.
    let poses = read_poses(&seq.join("poses.txt")).unwrap();
    let calib = scancov::cloud::io::sequence::Sequence::open(&seq).unwrap();
    let speeds: Vec<f64> = (0..24)
        .map(|k| {
            let (a, b) = if k < 23 { (k, k + 1) } else { (22, 23) };
            (calib.poses[a].inverse() * calib.poses[b]).translation.x / 0.1
        })
        .collect();
    write_wheel_speeds(&seq.join("wheel_speed.txt"), &speeds).unwrap();
    let (plain, wheel) = (dir.path().join("plain.json"), dir.path().join("wheel.json"));
    assert!(evaluate(&[], &plain).status.success());
    let run = evaluate(&["--wheel-speed"], &wheel);
    assert!(run.status.success(), "{}", stderr(&run));
    let table = String::from_utf8_lossy(&run.stdout);
    assert!(
        table.contains("odometry fused as increments, with the wheel speed"),
        "{table}"
    );
    let read = |p: &std::path::Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    let (plain, wheel) = (read(&plain), read(&wheel));
    assert_eq!(plain["wheel_speed"], false);
    assert_eq!(wheel["wheel_speed"], true);
    let ape = |j: &serde_json::Value, run: usize| {
        j["runs"][run]["windows"]["mean_ape_translation_rmse"]
            .as_f64()
            .unwrap()
    };
    assert_eq!(
        ape(&plain, 0),
        ape(&wheel, 0),
        "the odometry row is the same"
    );
    assert_ne!(ape(&plain, 1), ape(&wheel, 1));

    // filter: from a file, from the sequence, refused when the count or the unit is wrong.
    let filter = |extra: &[&str], out: &str| {
        let mut args: Vec<String> = vec![
            "filter".into(),
            "--poses".into(),
            seq.join("poses.txt").to_str().unwrap().to_owned(),
            "--model".into(),
            "slam".into(),
            "--sequence".into(),
            seq_s.into(),
            "--models".into(),
            models_s.into(),
            "--out".into(),
            dir.path().join(out).to_str().unwrap().to_owned(),
        ];
        args.extend(extra.iter().map(|s| s.to_string()));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        scancov(&args)
    };
    assert!(filter(&[], "none.txt").status.success());
    let file = seq.join("wheel_speed.txt");
    let file_s = file.to_str().unwrap();
    assert!(
        filter(&["--wheel-speeds", file_s], "file.txt")
            .status
            .success()
    );
    assert!(
        filter(&["--wheel-speed-from-sequence"], "seq.txt")
            .status
            .success()
    );
    let read_out = |name: &str| read_poses(&dir.path().join(name)).unwrap();
    assert_eq!(read_out("file.txt"), read_out("seq.txt"));
    assert_ne!(read_out("file.txt"), read_out("none.txt"));
    assert_eq!(poses.len(), 24);

    let short = dir.path().join("short.txt");
    write_wheel_speeds(&short, &speeds[..5]).unwrap();
    let kmh = dir.path().join("kmh.txt");
    std::fs::write(&kmh, "36\n".repeat(23) + "360\n").unwrap();
    for (file, message) in [
        (&short, "5 wheel speeds for 24 poses"),
        (&kmh, "line 24: speed 360 m/s is beyond ±100 m/s"),
    ] {
        let run = filter(&["--wheel-speeds", file.to_str().unwrap()], "bad.txt");
        assert!(!run.status.success());
        assert!(stderr(&run).contains(message), "{}", stderr(&run));
    }
    assert!(!dir.path().join("bad.txt").exists());
}

/// A two-part model's evaluation adds the p-gated per-frame row (and, as its metadata carries
/// `baseline_scales.hessian`, the per-frame scaled-Hessian row) (same settings, outlier gate at
/// p ≥ `--outlier-gate`, 0.5 by default) with its own improvement over fixed; the frames it gated
/// for p are exactly those whose p (the fixture's formula, recomputed here) is at or above the gate.
#[test]
fn a_two_part_model_is_also_evaluated_p_gated() {
    let (dir, seq, models) = room_with_model("two_part.onnx");
    // The fixture's p of every frame; the gate at their median gates about half of them.
    let sequence = scancov::cloud::io::sequence::Sequence::open(&seq).unwrap();
    let preprocess = support::models::linear_preprocess();
    let p: Vec<f64> = (0..sequence.len())
        .map(|k| {
            let points = preprocess.apply(&sequence.load_scan(k).unwrap()).unwrap();
            support::models::two_part_reference(&points).1
        })
        .collect();
    let mut sorted = p.clone();
    sorted.sort_by(f64::total_cmp);
    // Midway between two neighbours (the server's p is float32, this one f64).
    let (below, above) = (sorted[sorted.len() / 2 - 1], sorted[sorted.len() / 2]);
    assert!(above - below > 1e-5, "p {sorted:?}");
    let gate = 0.5 * (below + above);
    // Frame 0 initialises the filter and is never gated.
    let want = p[1..].iter().filter(|&&v| v >= gate).count();
    assert!(want > 0 && want < p.len() - 1, "p {p:?}");
    let result = dir.path().join("result.json");
    let run = scancov(&[
        "evaluate",
        "--sequence",
        seq.to_str().unwrap(),
        "--models",
        models.to_str().unwrap(),
        "--window",
        "8",
        "--no-tune",
        "--outlier-gate",
        &gate.to_string(),
        "--out",
        result.to_str().unwrap(),
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    let table = String::from_utf8_lossy(&run.stdout);
    assert!(
        table.contains("improvement of per-frame p-gated over fixed"),
        "{table}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&result).unwrap()).unwrap();
    let runs = json["runs"].as_array().unwrap();
    let names: Vec<&str> = runs.iter().map(|r| r["name"].as_str().unwrap()).collect();
    // The fixture carries baseline_scales.hessian, so the scaled-Hessian row runs as well.
    assert_eq!(
        names,
        [
            "odometry",
            "per_frame",
            "per_frame_p_gated",
            "per_frame_hessian",
            "fixed"
        ]
    );
    assert!(runs[3]["measurement_nees"]["mean"].as_f64().unwrap() > 0.0);
    assert!(json["improvement_p_gated"]["ape_percent"].is_number());
    let gated = &runs[2];
    assert_eq!(gated["outlier_gated_frames"], want as u64);
    assert!(gated["gated_frames"].as_u64().unwrap() >= want as u64);
    assert!(runs[1]["outlier_gated_frames"].is_null());

    // A gate outside (0, 1] is refused before any work, naming the field.
    let bad = scancov(&[
        "evaluate",
        "--sequence",
        seq.to_str().unwrap(),
        "--models",
        models.to_str().unwrap(),
        "--outlier-gate",
        "1.5",
    ]);
    assert!(!bad.status.success());
    assert!(
        stderr(&bad).contains("outlier_gate must be in (0, 1], got 1.5"),
        "{}",
        stderr(&bad)
    );
}

#[test]
fn filter_refuses_bad_covariance_files_and_counts() {
    let dir = tempfile::tempdir().unwrap();
    let poses = dir.path().join("poses.txt");
    let identity = scancov::geometry::Se3::identity();
    let moved = scancov::geometry::Se3::from_translation([1.0, 0.0, 0.0].into());
    write_poses(&poses, &[identity, moved, moved * moved]).unwrap();
    let cov = dir.path().join("cov.txt");
    let eye: Vec<String> = (0..36)
        .map(|k| if k % 7 == 0 { "0.01" } else { "0" }.to_string())
        .collect();
    std::fs::write(&cov, format!("{}\n{}\n", eye.join(" "), eye.join(" "))).unwrap();
    let out = dir.path().join("o.txt");
    let args = |cov: &str| {
        scancov(&[
            "filter",
            "--poses",
            poses.to_str().unwrap(),
            "--covariances",
            cov,
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let run = args(cov.to_str().unwrap());
    assert!(!run.status.success());
    assert!(
        stderr(&run).contains("2 covariances for 3 poses"),
        "{}",
        stderr(&run)
    );

    std::fs::write(
        &cov,
        format!("{}\n{}\n1 2 3\n", eye.join(" "), eye.join(" ")),
    )
    .unwrap();
    let run = args(cov.to_str().unwrap());
    assert!(!run.status.success());
    assert!(
        stderr(&run).contains("line 3: expected 36 numbers"),
        "{}",
        stderr(&run)
    );

    let mut bad = eye.clone();
    bad[0] = "-1".into();
    std::fs::write(
        &cov,
        format!("{}\n{}\n{}\n", eye.join(" "), bad.join(" "), eye.join(" ")),
    )
    .unwrap();
    let run = args(cov.to_str().unwrap());
    assert!(!run.status.success());
    assert!(
        stderr(&run).contains("covariance 1 is invalid"),
        "{}",
        stderr(&run)
    );
    assert!(!out.exists());
}
