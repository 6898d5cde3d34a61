//! `scancov::metrics` against evo 1.38.1 on real data: KITTI 00 ground truth vs ORB-SLAM and S-PTAM
//! (`$SCANCOV_REAL_DATA/kitti00_trajectories`, 4541 poses). The reference numbers are
//! `tests/fixtures/evo_kitti00.json`, written by `tests/fixtures/evo_kitti00.py` through evo's
//! Python API (the code path of `evo_ape` / `evo_rpe`) and a numpy port of the KITTI devkit.
//! Every statistic must agree within 1e-6 relative. Without `SCANCOV_REAL_DATA` the test says
//! so and passes (CI sets it).
//!
//! One exception to "relative": an error that is exactly zero in exact arithmetic (APE rotation
//! of the first pose, where the reference's first rotation block is a symmetric matrix whose
//! nearest rotation is the identity) comes out as rounding noise, 7e-17 rad in evo and 4e-18 rad
//! here; the comparison divides by max(|evo|, 1e-6), so such values must agree to 1e-12 absolute
//! (m or rad) instead.

use std::path::{Path, PathBuf};

use scancov::metrics::{
    Alignment, Delta, PairsFrom, PoseErrors, Statistics, Trajectory, TrajectoryFormat, align, ape,
    evaluate_windows, kitti_odometry, rpe,
};
use serde_json::Value;

const REL_TOL: f64 = 1e-6;
/// Below this magnitude (m, rad or their squares) the deviation is measured absolutely:
/// `REL_TOL · FLOOR` = 1e-12.
const FLOOR: f64 = 1e-6;

fn data_dir() -> Option<PathBuf> {
    match std::env::var_os("SCANCOV_REAL_DATA") {
        Some(root) => Some(PathBuf::from(root).join("kitti00_trajectories")),
        None => {
            eprintln!("SCANCOV_REAL_DATA not set: skipping the evo comparison on KITTI 00");
            None
        }
    }
}

fn fixture() -> Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/evo_kitti00.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn read(dir: &Path, name: &str) -> Trajectory {
    let path = dir.join(format!("KITTI_00_{name}.txt"));
    let t = Trajectory::read(&path, TrajectoryFormat::Kitti).unwrap();
    assert_eq!(t.len(), 4541, "{}", path.display());
    t
}

/// Relative deviation, absolute below [`FLOOR`].
fn rel(got: f64, want: f64) -> f64 {
    if got == want {
        0.0
    } else {
        (got - want).abs() / want.abs().max(FLOOR)
    }
}

/// The largest relative deviation over the statistics, and which statistic it is.
fn compare(got: &Statistics, want: &Value) -> (f64, &'static str) {
    assert_eq!(got.count as u64, want["count"].as_u64().unwrap(), "count");
    let fields = [
        ("rmse", got.rmse),
        ("mean", got.mean),
        ("median", got.median),
        ("std", got.std),
        ("min", got.min),
        ("max", got.max),
        ("sse", got.sse),
    ];
    fields
        .iter()
        .map(|&(name, v)| (rel(v, want[name].as_f64().unwrap()), name))
        .fold((0.0, "-"), |a, b| if b.0 > a.0 { b } else { a })
}

#[test]
fn ape_and_rpe_match_evo_on_kitti00_for_every_alignment() {
    let Some(dir) = data_dir() else { return };
    let fixture = fixture();
    assert_eq!(fixture["evo_version"], "v1.38.1");
    let reference = read(&dir, "gt");
    let mut worst = 0.0_f64;
    let mut checked = 0;
    for name in ["ORB", "SPTAM"] {
        let estimate = read(&dir, name);
        for (alignment, key) in [
            (Alignment::None, "none"),
            (Alignment::Origin, "origin"),
            (Alignment::Se3, "se3"),
        ] {
            let aligned = align(&reference.poses, &estimate.poses, alignment, None)
                .unwrap()
                .estimate;
            let ape_errors = ape(&reference.poses, &aligned).unwrap();
            let mut rpes: Vec<(Value, PoseErrors)> = Vec::new();
            for (delta, delta_json) in [
                (Delta::Frames(1), (Value::from(1), "frames")),
                (Delta::Frames(10), (Value::from(10), "frames")),
                (Delta::Metres(100.0), (Value::from(100.0), "m")),
            ] {
                let r = rpe(&reference.poses, &aligned, delta, PairsFrom::Estimate).unwrap();
                rpes.push((
                    serde_json::json!({"delta": delta_json.0, "delta_unit": delta_json.1}),
                    r,
                ));
            }
            for case in fixture["cases"].as_array().unwrap() {
                if case["estimate"] != name || case["align"] != key {
                    continue;
                }
                let errors = if case["metric"] == "ape" {
                    &ape_errors
                } else {
                    let (_, r) = rpes
                        .iter()
                        .find(|(d, _)| {
                            d["delta"].as_f64() == case["delta"].as_f64()
                                && d["delta_unit"] == case["delta_unit"]
                        })
                        .expect("a computed delta for every fixture case");
                    r
                };
                let got = if case["relation"] == "translation" {
                    &errors.translation.stats
                } else {
                    &errors.rotation.stats
                };
                let (dev, stat) = compare(got, &case["stats"]);
                eprintln!(
                    "{name:5} align {key:6} {:3} {:11} delta {:>5} {:6}: max rel. deviation {dev:.1e} ({stat})",
                    case["metric"].as_str().unwrap(),
                    case["relation"].as_str().unwrap(),
                    case["delta"].to_string().replace("null", "-"),
                    case["delta_unit"].as_str().unwrap_or("-"),
                );
                assert!(dev <= REL_TOL, "{case}: {got:?}");
                worst = worst.max(dev);
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 48);
    eprintln!("48 evo cases, worst relative deviation {worst:.1e}");
}

#[test]
fn kitti_devkit_matches_the_python_port() {
    let Some(dir) = data_dir() else { return };
    let fixture = fixture();
    let reference = read(&dir, "gt");
    for name in ["ORB", "SPTAM"] {
        let want = &fixture["devkit"][name];
        let got = kitti_odometry(&reference.poses, &read(&dir, name).poses).unwrap();
        assert_eq!(got.segments as u64, want["segments"].as_u64().unwrap());
        let mut worst = rel(got.t_err_percent, want["t_err_percent"].as_f64().unwrap()).max(rel(
            got.r_err_deg_per_m,
            want["r_err_deg_per_m"].as_f64().unwrap(),
        ));
        let lengths = want["per_length"].as_array().unwrap();
        assert_eq!(got.per_length.len(), lengths.len());
        for (g, w) in got.per_length.iter().zip(lengths) {
            assert_eq!(g.length, w["length"].as_f64().unwrap());
            assert_eq!(g.segments as u64, w["segments"].as_u64().unwrap());
            worst = worst
                .max(rel(g.t_err_percent, w["t_err_percent"].as_f64().unwrap()))
                .max(rel(
                    g.r_err_deg_per_m,
                    w["r_err_deg_per_m"].as_f64().unwrap(),
                ));
        }
        eprintln!(
            "{name:5} devkit t_err {:.4} % r_err {:.6} deg/m ({} segments): max rel. deviation {worst:.1e}",
            got.t_err_percent, got.r_err_deg_per_m, got.segments
        );
        assert!(worst <= REL_TOL);
    }
}

#[test]
fn per_window_evaluation_matches_evo_on_each_slice() {
    let Some(dir) = data_dir() else { return };
    let fixture = fixture();
    let reference = read(&dir, "gt");
    for name in ["ORB", "SPTAM"] {
        let want = &fixture["windows"][name];
        let estimate = read(&dir, name);
        let got = evaluate_windows(&reference.poses, &estimate.poses, 200).unwrap();
        let rows = want["windows"].as_array().unwrap();
        assert_eq!(got.windows.len(), rows.len());
        assert_eq!(
            got.windows.len(),
            23,
            "22 full windows and the 141-frame tail"
        );
        let mut worst = 0.0_f64;
        for (g, w) in got.windows.iter().zip(rows) {
            assert_eq!(g.start as u64, w["start"].as_u64().unwrap());
            assert_eq!(g.len as u64, w["len"].as_u64().unwrap());
            worst = worst
                .max(rel(
                    g.ape_translation.rmse,
                    w["ape_translation_rmse"].as_f64().unwrap(),
                ))
                .max(rel(
                    g.ape_rotation.rmse,
                    w["ape_rotation_rmse"].as_f64().unwrap(),
                ))
                .max(rel(
                    g.rpe_translation.rmse,
                    w["rpe_translation_rmse"].as_f64().unwrap(),
                ));
            // evo refuses the windowed RPE rotation on some ORB windows (see the fixture
            // script); check it against the full-trajectory code path on the same slice.
            let range = g.start..g.start + g.len;
            let (q, p) = (&reference.poses[range.clone()], &estimate.poses[range]);
            let aligned = align(q, p, Alignment::Origin, None).unwrap().estimate;
            let r = rpe(q, &aligned, Delta::Frames(1), PairsFrom::Estimate).unwrap();
            assert_eq!(r.rotation.stats, g.rpe_rotation);
        }
        let mean = &want["mean"];
        worst = worst
            .max(rel(
                got.mean_ape_translation_rmse,
                mean["ape_translation_rmse"].as_f64().unwrap(),
            ))
            .max(rel(
                got.mean_rpe_translation_rmse,
                mean["rpe_translation_rmse"].as_f64().unwrap(),
            ))
            .max(rel(
                got.mean_ape_rotation_rmse,
                mean["ape_rotation_rmse"].as_f64().unwrap(),
            ));
        eprintln!(
            "{name:5} windows: mean APE {:.4} m, mean RPE {:.5} m over {} windows: max rel. deviation {worst:.1e}",
            got.mean_ape_translation_rmse,
            got.mean_rpe_translation_rmse,
            got.windows.len()
        );
        assert!(worst <= REL_TOL);
    }
}

/// The covariance metrics give the trainer's numbers (`training/scancov_train/metrics.py`, run
/// by `tests/fixtures/eval_covariance.py`) on the same rows; no data needed.
#[test]
fn covariance_metrics_match_the_trainer() {
    use nalgebra::Matrix6;
    use scancov::geometry::Tangent;
    use scancov::metrics::{CovarianceRow, covariance_metrics};

    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/eval_covariance.json");
    let fixture: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let matrix = |v: &Value| {
        let rows = v.as_array().unwrap();
        Matrix6::from_fn(|i, j| rows[i][j].as_f64().unwrap())
    };
    let rows = fixture["rows"].as_array().unwrap();
    let data: Vec<(Matrix6<f64>, Matrix6<f64>, Vec<Tangent>)> = rows
        .iter()
        .map(|r| {
            let samples = r["samples"]
                .as_array()
                .unwrap()
                .iter()
                .map(|s| Tangent::from_fn(|i, _| s[i].as_f64().unwrap()))
                .collect();
            (matrix(&r["prediction"]), matrix(&r["label"]), samples)
        })
        .collect();
    let input: Vec<CovarianceRow<'_>> = data
        .iter()
        .map(|(p, y, s)| CovarianceRow {
            prediction: p,
            label: y,
            samples: s,
        })
        .collect();
    let got = covariance_metrics(&input).unwrap();
    let want = &fixture["metrics"];
    let pairs = [
        ("kl", got.kl),
        ("kl_t", got.kl_translation),
        ("kl_r", got.kl_rotation),
        ("mae_xx", got.mae_xx),
        ("mae_yy", got.mae_yy),
        ("mae_yawyaw", got.mae_yawyaw),
        ("nll", got.nll),
        ("coverage95", got.coverage95),
    ];
    let mut worst = 0.0_f64;
    for (name, value) in pairs {
        let w = want[name].as_f64().unwrap();
        assert!(
            (value - w).abs() <= 1e-9 * w.abs(),
            "{name}: {value} vs the trainer's {w}"
        );
        worst = worst.max(rel(value, w));
    }
    eprintln!("covariance metrics vs the trainer: max rel. deviation {worst:.1e}");
    assert_eq!(got.rows as u64, want["rows"].as_u64().unwrap());
}

/// `scancov metrics` end to end on small synthetic KITTI files: the JSON report, and errors
/// that name the file.
#[test]
fn metrics_cli_reports_json_and_names_bad_files() {
    use scancov::geometry::{Se3, Tangent};
    use std::process::Command;

    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, poses: &[Se3]| {
        let text: String = poses
            .iter()
            .map(|p| {
                let m = p.to_matrix();
                let v: Vec<String> = (0..3)
                    .flat_map(|r| (0..4).map(move |c| (r, c)))
                    .map(|(r, c)| format!("{:.9}", m[(r, c)]))
                    .collect();
                v.join(" ") + "\n"
            })
            .collect();
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        path
    };
    let (mut reference, mut estimate) = (vec![Se3::identity()], vec![Se3::identity()]);
    for k in 1..300 {
        let s = k as f64;
        let step = Se3::exp(&Tangent::new(
            1.0,
            0.0,
            0.0,
            0.0,
            0.01 * (0.05 * s).sin(),
            0.0,
        ));
        let noise = Se3::exp(&Tangent::new(
            0.01 * (0.7 * s).sin(),
            0.0,
            0.0,
            0.0,
            1e-4,
            0.0,
        ));
        reference.push(reference[k - 1] * step);
        estimate.push(estimate[k - 1] * step * noise);
    }
    let ref_path = write("gt.txt", &reference);
    let est_path = write("est.txt", &estimate);
    {
        // A reader that went away (`scancov metrics … | head` after head exits): no panic, no
        // backtrace; the process ends as other Unix tools do (SIGPIPE) or quietly.
        use std::os::unix::process::ExitStatusExt;
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        let out = Command::new(env!("CARGO_BIN_EXE_scancov"))
            .arg("metrics")
            .arg("--reference")
            .arg(&ref_path)
            .arg("--estimate")
            .arg(&est_path)
            .stdout(writer)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(
            out.status.success() || out.status.signal() == Some(libc::SIGPIPE),
            "{:?}: {stderr}",
            out.status
        );
    }
    let short_path = write("short.txt", &estimate[..299]);
    let scancov = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_scancov"))
            .arg("metrics")
            .args(args)
            .output()
            .unwrap()
    };
    let (r, e) = (ref_path.to_str().unwrap(), est_path.to_str().unwrap());
    let out = scancov(&[
        "--reference",
        r,
        "--estimate",
        e,
        "--align",
        "se3",
        "--window",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["ape"]["translation_m"]["count"], 300);
    assert_eq!(report["rpe"]["translation_m"]["count"], 299);
    assert_eq!(
        report["rpe"]["delta"],
        serde_json::json!({"unit": "frames", "value": 1})
    );
    assert_eq!(report["alignment"]["method"], "se3");
    let rad = report["ape"]["rotation_rad"]["rmse"].as_f64().unwrap();
    let deg = report["ape"]["rotation_deg"]["rmse"].as_f64().unwrap();
    assert!((deg - rad.to_degrees()).abs() < 1e-12);
    assert!(report["kitti"]["segments"].as_u64().unwrap() > 0);
    assert_eq!(report["windows"]["window"], 200);
    assert_eq!(report["windows"]["windows"].as_array().unwrap().len(), 2);
    // Text output, with the RPE delta in metres.
    let out = scancov(&[
        "--reference",
        r,
        "--estimate",
        e,
        "--delta",
        "50",
        "--delta-unit",
        "m",
    ]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("APE translation (m)") && text.contains("delta = 50 (m)"),
        "{text}"
    );
    // Errors: mismatched lengths, a malformed file, a delta too large; each names its cause.
    let out = scancov(&["--reference", r, "--estimate", short_path.to_str().unwrap()]);
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(!out.status.success());
    assert!(
        err.contains("same number of poses") && err.contains("short.txt"),
        "{err}"
    );
    std::fs::write(dir.path().join("bad.txt"), "1 0 0 0 0 1 0 0 0 0 1\n").unwrap();
    let bad = dir.path().join("bad.txt");
    let out = scancov(&["--reference", r, "--estimate", bad.to_str().unwrap()]);
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("bad.txt") && err.contains("line 1: expected 12 numbers"),
        "{err}"
    );
    let out = scancov(&[
        "--reference",
        r,
        "--estimate",
        e,
        "--delta",
        "1000",
        "--delta-unit",
        "m",
    ]);
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("delta = 1000 (m) produced an empty index list"),
        "{err}"
    );
    let out = scancov(&["--reference", r, "--estimate", e, "--delta", "1.5"]);
    assert!(
        String::from_utf8(out.stderr)
            .unwrap()
            .contains("positive integer")
    );
}
