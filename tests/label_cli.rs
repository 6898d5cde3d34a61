//! `scancov label` and `scancov export` as a user runs them.

mod support;

use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

use scancov::store::Store;
use support::room_sequence;

fn scancov(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_scancov"))
        .args(args)
        .output()
        .unwrap()
}

fn export(db: &Path, jobs: &[&str], out: &Path) -> Output {
    let mut args = vec![
        "export",
        "--db",
        db.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    for job in jobs {
        args.extend(["--job", job]);
    }
    args.extend(["--num-points", "128", "--voxel", "0.2", "--max-range", "40"]);
    args.extend(["--sampling", "fps"]);
    scancov(&args)
}

/// `scancov label --sequence SEQ --db DB --json EXTRA…`, which must succeed; its JSON.
fn label_json(seq: &Path, db: &Path, extra: &[&str]) -> Value {
    let mut args = vec!["label", "--sequence", seq.to_str().unwrap()];
    args.extend_from_slice(extra);
    args.extend(["--db", db.to_str().unwrap(), "--json"]);
    let out = scancov(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The thread-count run: slam, frames 1..9 every 4th, n = 6, seed 5.
fn label_threads(seq: &Path, db: &Path, threads: &str) -> Value {
    label_json(
        seq,
        db,
        &[
            "--scenario",
            "slam",
            "--stride",
            "4",
            "--samples",
            "6",
            "--frames",
            "1..9",
            "--seed",
            "5",
            "--threads",
            threads,
        ],
    )
}

#[tokio::test]
async fn label_writes_the_tables_and_prints_json_identical_for_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("room");
    room_sequence(&seq, 10);
    let db = dir.path().join("labels.db");
    let two = label_threads(&seq, &db, "2");
    let one = label_threads(&seq, &db, "1");
    assert_eq!(
        (two["job_id"].as_i64(), one["job_id"].as_i64()),
        (Some(1), Some(2))
    );
    let frames = two["frames"].as_array().unwrap();
    let numbers: Vec<i64> = frames
        .iter()
        .map(|f| f["frame"].as_i64().unwrap())
        .collect();
    assert_eq!(numbers, [1, 5], "frames 1..9 with stride 4");
    for f in frames {
        assert_eq!(f["covariance"].as_array().unwrap().len(), 6);
        assert!(f["seconds"].as_f64().unwrap() > 0.0);
        let c = f["converged_fraction"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&c));
    }
    for (a, b) in frames.iter().zip(one["frames"].as_array().unwrap()) {
        assert_eq!(
            a["covariance"], b["covariance"],
            "labels differ across thread counts"
        );
    }
    let store = Store::open(&db).await.unwrap();
    let labels = store.job_labels(1).await.unwrap();
    assert_eq!(labels.len(), 2);
    assert_eq!(labels[0].samples.len(), 6);
    let y = &frames[0]["covariance"];
    assert_eq!(y[3][3].as_f64().unwrap(), labels[0].covariance[(3, 3)]);
    let job = store.get_job(1).await.unwrap().unwrap();
    assert_eq!(job.state.as_str(), "succeeded");

    // The plain form prints the job id alone; --sigma is the start perturbation stored.
    let out = scancov(&[
        "label",
        "--sequence",
        seq.to_str().unwrap(),
        "--scenario",
        "localization",
        "--stride",
        "50",
        "--samples",
        "2",
        "--frames",
        "0..1",
        "--sigma",
        "0.05,0.04,0.02,0.005,0.004,0.01",
        "--db",
        db.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "3");
    let spec: Value = serde_json::from_str(&store.get_job(3).await.unwrap().unwrap().spec).unwrap();
    assert_eq!(
        spec["label"]["sigma"],
        serde_json::json!([0.05, 0.04, 0.02, 0.005, 0.004, 0.01]),
        "{spec}"
    );
    let default: Value =
        serde_json::from_str(&store.get_job(1).await.unwrap().unwrap().spec).unwrap();
    assert_eq!(
        default["label"]["sigma"][0], 1.0,
        "the paper's σ by default: {default}"
    );
    assert_eq!(default["label"]["start"], "reference", "{default}");

    // --start odometry: stored in the spec, and its labels are the odometry's problem (other
    // samples than the same frame's from the reference, with the same seed and σ).
    let start = |start: &str| {
        label_json(
            &seq,
            &db,
            &[
                "--scenario",
                "slam",
                "--samples",
                "2",
                "--frames",
                "6..7",
                "--sigma",
                "0.05,0.04,0.02,0.005,0.004,0.01",
                "--start",
                start,
            ],
        )
    };
    let (odometry, reference) = (start("odometry"), start("reference"));
    let id = odometry["job_id"].as_i64().unwrap();
    let spec: Value =
        serde_json::from_str(&store.get_job(id).await.unwrap().unwrap().spec).unwrap();
    assert_eq!(spec["label"]["start"], "odometry", "{spec}");
    assert_ne!(
        odometry["frames"][0]["covariance"], reference["frames"][0]["covariance"],
        "the odometry's map and start give other runs"
    );

    // Export those labels.
    let out_dir = dir.path().join("dataset");
    let out = export(&db, &["1", "3"], &out_dir);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let index: Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("index.json")).unwrap())
            .unwrap();
    assert_eq!(index.as_array().unwrap().len(), 3);
    for file in [
        "points.npy",
        "covariance.npy",
        "hessian_covariance.npy",
        "manifest.json",
    ] {
        assert!(out_dir.join(file).is_file(), "{file} missing");
    }
    let again = export(&db, &["1"], &out_dir);
    assert!(
        !again.status.success(),
        "exported over a non-empty directory"
    );
    let unknown = export(&db, &["99"], &dir.path().join("x"));
    assert!(String::from_utf8_lossy(&unknown.stderr).contains("no job with id 99"));
}

#[test]
fn bad_arguments_are_explained() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("room");
    room_sequence(&seq, 3);
    let db = dir.path().join("x.db");
    let (s, d) = (seq.to_str().unwrap(), db.to_str().unwrap());
    let cases: [(&[&str], &str); 9] = [
        (
            &["--scenario", "slam", "--start", "truth"],
            "unknown start `truth` (expected `reference` or `odometry`)",
        ),
        (
            &["--scenario", "localization", "--start", "odometry"],
            "start odometry needs the slam window",
        ),
        (&["--scenario", "tunnel"], "unknown scenario `tunnel`"),
        (
            &["--scenario", "slam", "--samples", "1"],
            "samples must be ≥ 2",
        ),
        (&["--scenario", "slam", "--frames", "2..1"], "are empty"),
        (&["--scenario", "slam", "--frames", "0..7"], "run past"),
        (&["--scenario", "slam", "--frames", "0-3"], "not a range"),
        (
            &["--scenario", "slam", "--sigma", "0.1,0.1,0.1,0.01,0.01"],
            "sigma needs 6 values (m, m, m, rad, rad, rad), got 5",
        ),
        (
            &[
                "--scenario",
                "slam",
                "--sigma",
                "0.1,0.1,0.1,-0.01,0.01,0.01",
            ],
            "sigma.roll must be finite and ≥ 0",
        ),
    ];
    for (extra, needle) in cases {
        let mut args = vec!["label", "--sequence", s, "--db", d];
        args.extend_from_slice(extra);
        let out = scancov(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{extra:?} succeeded");
        assert!(err.contains(needle), "{extra:?}: `{err}` lacks `{needle}`");
    }
    let out = scancov(&[
        "label",
        "--sequence",
        "/no/such/dir",
        "--scenario",
        "slam",
        "--db",
        d,
    ]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("/no/such/dir"));
    assert!(!db.exists(), "a failed submission created the database");
}

/// Labels stored before migration 0004 have no inlier flags or self-Hessian: export refuses them,
/// naming the job, the frame and what to do, and writes nothing.
#[tokio::test]
async fn export_refuses_labels_made_before_the_inlier_flags() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("room");
    room_sequence(&seq, 10);
    let db = dir.path().join("labels.db");
    let labelled = label_threads(&seq, &db, "2");
    for f in labelled["frames"].as_array().unwrap() {
        let o = f["outlier_fraction"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&o), "{f}");
    }
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", db.display()))
        .await
        .unwrap();
    let refused = |what: &'static str| {
        let out_dir = dir.path().join("dataset");
        let out = export(&db, &["1"], &out_dir);
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(!out.status.success(), "exported labels without {what}");
        assert!(
            err.contains("job 1 frame 1") && err.contains(what) && err.contains("relabel"),
            "{err}"
        );
        assert!(
            !out_dir.exists(),
            "a refused export left {}",
            out_dir.display()
        );
    };
    sqlx::query("UPDATE labels SET self_hessian_covariance = NULL")
        .execute(&pool)
        .await
        .unwrap();
    refused("self_hessian_covariance");
    sqlx::query(
        "UPDATE labels SET stats = replace(replace(stats, '\"inlier\":true', '\"inlier\":null'), \
         '\"inlier\":false', '\"inlier\":null'), outlier_fraction = NULL",
    )
    .execute(&pool)
    .await
    .unwrap();
    refused("per-sample inlier flags");
}
