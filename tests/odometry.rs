//! `scancov odometry` on a simulated urban sequence: the estimated trajectory stays close to
//! the simulator's ground truth, in the frame poses.txt uses (KITTI camera poses there).

use std::path::Path;
use std::process::Command;

use scancov::cloud::io::poses::read_poses;
use scancov::geometry::so3;

fn scancov(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_scancov"))
        .args(args)
        .output()
        .expect("scancov runs")
}

fn ok(out: &std::process::Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn odometry_tracks_a_simulated_urban_drive() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("urban");
    let out = dir.path().join("odometry.txt");
    let seq_s = seq.to_str().unwrap();
    ok(&scancov(&[
        "simulate", "--world", "urban", "--frames", "40", "--seed", "3", "--out", seq_s,
    ]));
    let run = scancov(&[
        "odometry",
        "--sequence",
        seq_s,
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    ok(&run);
    let summary: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(summary["frames"], 40);
    assert_eq!(summary["failed"], 0, "{summary}");
    assert_eq!(summary["per_frame"][0]["status"], "start");
    // Each frame's stages: load, merge, target or source (side by side), then icp run one after
    // another inside the frame, so they fit in its wall time; the window runs beside them.
    for (k, frame) in summary["per_frame"].as_array().unwrap().iter().enumerate() {
        let stage = |name: &str| frame["stages"][name].as_f64().unwrap();
        let seconds = frame["seconds"].as_f64().unwrap();
        for name in ["load", "merge", "target", "source", "icp", "window"] {
            assert!(stage(name) >= 0.0, "frame {k}: {frame}");
        }
        assert!(
            stage("load") > 0.0 && stage("window") > 0.0,
            "frame {k}: {frame}"
        );
        let chain = stage("load") + stage("merge") + stage("target").max(stage("source"));
        assert!(chain + stage("icp") <= seconds, "frame {k}: {frame}");
        assert!(stage("window") <= seconds, "frame {k}: {frame}");
        if k > 0 {
            assert!(
                stage("icp") > 0.0 && stage("target") > 0.0,
                "frame {k}: {frame}"
            );
        }
    }
    let frames = summary["per_frame"].as_array().unwrap();
    let mean_icp = frames
        .iter()
        .map(|f| f["stages"]["icp"].as_f64().unwrap())
        .sum::<f64>()
        / frames.len() as f64;
    let reported = summary["mean_stages"]["icp"].as_f64().unwrap();
    assert!(
        (reported - mean_icp).abs() <= 1e-12 * mean_icp.max(1.0),
        "{reported} vs {mean_icp}"
    );

    let reference = read_poses(&seq.join("poses.txt")).unwrap();
    let estimate = read_poses(&out).unwrap();
    assert_eq!(estimate.len(), reference.len());
    // Same start (the reference's first pose, in the camera frame of poses.txt)…
    let e0 = reference[0].inverse() * estimate[0];
    assert!(e0.translation.norm() < 1e-9);
    // …and small drift: the sensor moves ~1 m per frame, 40 m in all.
    let mut worst_step: f64 = 0.0;
    for k in 1..reference.len() {
        let dr = reference[k - 1].inverse() * reference[k];
        let de = estimate[k - 1].inverse() * estimate[k];
        let e = dr.inverse() * de;
        worst_step = worst_step.max(e.translation.norm());
    }
    let last = reference.last().unwrap().inverse() * *estimate.last().unwrap();
    let (drift, angle) = (
        last.translation.norm(),
        so3::angle(&last.rotation).to_degrees(),
    );
    assert!(
        worst_step < 0.05,
        "worst relative step error {worst_step} m"
    );
    assert!(drift < 0.5 && angle < 1.0, "end drift {drift} m, {angle}°");
    assert!(Path::new(&out).is_file() && !out.with_extension("tmp").exists());
}

#[test]
fn odometry_refuses_a_missing_sequence_and_bad_parameters() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o.txt");
    let missing = scancov(&[
        "odometry",
        "--sequence",
        "/nonexistent/seq",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!missing.status.success());
    let err = String::from_utf8_lossy(&missing.stderr);
    assert!(err.contains("/nonexistent/seq"), "{err}");

    let seq = dir.path().join("room");
    std::fs::create_dir_all(seq.join("scans")).unwrap();
    let bad = scancov(&[
        "odometry",
        "--sequence",
        seq.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--map-frames",
        "0",
    ]);
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("map_frames must be at least 1"), "{err}");
    assert!(!out.exists());
}

/// The simulator's exact planes: on a featureless highway the rings of ground returns move with
/// the sensor and pull scan-to-map ICP toward zero motion (the odometry ends metres behind);
/// `--surface-roughness` textures every surface in the world frame and the pull goes. world.json
/// records the texture, and a negative one is refused.
#[test]
fn surface_texture_removes_the_ring_pull_on_a_featureless_highway() {
    let dir = tempfile::tempdir().unwrap();
    let end_error = |roughness: &str| {
        let seq = dir.path().join(format!("highway-{roughness}"));
        let out = dir.path().join(format!("odometry-{roughness}.txt"));
        let seq_s = seq.to_str().unwrap();
        ok(&scancov(&[
            "simulate",
            "--world",
            "highway",
            "--frames",
            "60",
            "--seed",
            "5",
            "--surface-roughness",
            roughness,
            "--out",
            seq_s,
        ]));
        let world: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(seq.join("world.json")).unwrap())
                .unwrap();
        assert_eq!(
            world["sensor"]["surface_roughness"].as_f64(),
            Some(roughness.parse().unwrap())
        );
        ok(&scancov(&[
            "odometry",
            "--sequence",
            seq_s,
            "--out",
            out.to_str().unwrap(),
        ]));
        let reference = read_poses(&seq.join("poses.txt")).unwrap();
        let estimate = read_poses(&out).unwrap();
        let travelled = (reference[0].inverse() * reference[59]).translation.norm();
        assert!(travelled > 50.0, "{travelled} m");
        (reference[59].inverse() * estimate[59]).translation.norm()
    };
    let (flat, textured) = (end_error("0"), end_error("0.02"));
    assert!(flat > 5.0, "exact planes: the odometry ends {flat} m off");
    assert!(
        textured < 0.4 * flat,
        "textured: {textured} m off, exact planes {flat} m"
    );

    let bad = scancov(&[
        "simulate",
        "--world",
        "highway",
        "--frames",
        "2",
        "--surface-roughness=-0.1",
        "--out",
        dir.path().join("bad").to_str().unwrap(),
    ]);
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("surface_roughness must be in [0, 1] m"),
        "{err}"
    );
}
