//! `dataset::export` end to end on tiny synthetic sequences: the arrays, index and manifest read
//! back as written, in the documented row order and splits; failures leave nothing behind.

use std::cell::RefCell;
use std::fs;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use scancov::cloud::io::poses::write_poses;
use scancov::cloud::io::sequence::Sequence;
use scancov::cloud::io::write_cloud;
use scancov::cloud::synthetic::{room, sample};
use scancov::dataset::export::IndexEntry;
use scancov::dataset::npy::{read_f32, read_f64, read_npy};
use scancov::dataset::{ExportError, ExportRow, Manifest, Split, export};
use scancov::geometry::{Cov6, Se3, Tangent};
use scancov::icp::ScanAnalysis;
use scancov::labelling::{LabelSpec, Scenario};
use scancov::model::{Preprocess, Sampling};

/// `root/name/` with `frames` scans of the synthetic room (`scans/NNNNNN.pcd`) seen from a
/// sensor moving 0.5 m per frame along x, and `poses.txt`.
fn write_sequence(root: &Path, name: &str, frames: usize) -> PathBuf {
    let dir = root.join(name);
    fs::create_dir_all(dir.join("scans")).unwrap();
    let scene = room();
    let poses: Vec<Se3> = (0..frames)
        .map(|k| Se3::from_translation(Vector3::new(0.5 * k as f64 - 3.0, 0.2, 0.0)))
        .collect();
    for (k, pose) in poses.iter().enumerate() {
        let scan = sample(&scene, 3.0, 0.01, pose, 100 + k as u64);
        write_cloud(&dir.join(format!("scans/{k:06}.pcd")), &scan).unwrap();
    }
    write_poses(&dir.join("poses.txt"), &poses).unwrap();
    dir
}

/// A covariance whose 36 entries differ from each other and from every other (job, frame, kind),
/// with full-precision bits (so a transposition or rounding shows).
fn cov(job: i64, frame: usize, kind: usize) -> Cov6 {
    Cov6::from_fn(|i, j| {
        ((job * 10_000 + frame as i64 * 100 + (i * 6 + j) as i64) as f64 + kind as f64 * 0.5) / 3.0
    })
}

/// 2 + frame % 3 distinct samples (so rows differ in count and the NaN padding shows).
fn samples(job: i64, frame: usize) -> Vec<Tangent> {
    (0..2 + frame % 3)
        .map(|i| {
            Tangent::from_fn(|k, _| {
                (job * 1000 + frame as i64 * 10 + i as i64) as f64 + k as f64 / 7.0
            })
        })
        .collect()
}

fn row(job: i64, seq: &str, dir: &Path, spec: &LabelSpec, frame: usize) -> ExportRow {
    ExportRow {
        job_id: job,
        sequence: seq.into(),
        sequence_dir: dir.to_path_buf(),
        scenario: spec.scenario,
        frame,
        covariance: cov(job, frame, 0),
        hessian_covariance: cov(job, frame, 1),
        samples: samples(job, frame),
        // Frame-dependent flags, so a row-order mistake in inliers.npy shows.
        inliers: (0..samples(job, frame).len())
            .map(|i| !(i + frame).is_multiple_of(3))
            .collect(),
        self_hessian_covariance: cov(job, frame, 2),
        label_spec: spec.clone(),
    }
}

fn preprocess(sampling: Sampling) -> Preprocess {
    Preprocess {
        num_points: 64,
        voxel_size: 0.2,
        max_range: 20.0,
        sampling,
        seed: 5,
    }
}

/// Names in `dir`, sorted.
fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

struct Fixture {
    _data: tempfile::TempDir,
    seq_a: PathBuf,
    seq_b: PathBuf,
    loc: LabelSpec,
    slam: LabelSpec,
}

fn fixture() -> Fixture {
    let data = tempfile::tempdir().unwrap();
    let seq_a = write_sequence(data.path(), "a", 10);
    let seq_b = write_sequence(data.path(), "b", 5);
    let loc = LabelSpec::new(Scenario::Localization);
    let mut slam = LabelSpec::new(Scenario::Slam);
    slam.samples = 40;
    Fixture {
        _data: data,
        seq_a,
        seq_b,
        loc,
        slam,
    }
}

/// Job 1: sequence a, localization, frames 0–9; job 2: b, slam, 0–4; job 3: a, slam, 0–2 (the
/// same spec as job 2). Given in a scrambled order.
fn rows(f: &Fixture) -> Vec<ExportRow> {
    let mut rows = Vec::new();
    for k in [3, 1, 4, 0, 2] {
        rows.push(row(2, "seq-b", &f.seq_b, &f.slam, k));
    }
    for k in (0..3).rev() {
        rows.push(row(3, "seq-a", &f.seq_a, &f.slam, k));
    }
    for k in [9, 0, 5, 1, 8, 2, 7, 3, 6, 4] {
        rows.push(row(1, "seq-a", &f.seq_a, &f.loc, k));
    }
    rows
}

#[test]
fn export_writes_arrays_index_and_manifest_in_the_documented_order() {
    let f = fixture();
    let out_root = tempfile::tempdir().unwrap();
    let out = out_root.path().join("ds");
    let pre = preprocess(Sampling::Fps);
    let input = rows(&f);
    let calls = RefCell::new(Vec::new());
    let summary = export(&input, &pre, &out, &|d, t| calls.borrow_mut().push((d, t))).unwrap();
    assert_eq!(
        (summary.rows, summary.train, summary.test, summary.val),
        (18, 13, 4, 1)
    );
    assert_eq!(summary.out, out);
    assert_eq!(
        *calls.borrow(),
        (1..=18).map(|d| (d, 18)).collect::<Vec<_>>()
    );
    assert_eq!(listing(out_root.path()), ["ds"], "no partial dir left");
    assert_eq!(
        listing(&out),
        [
            "covariance.npy",
            "hessian_covariance.npy",
            "index.json",
            "inliers.npy",
            "manifest.json",
            "points.npy",
            "samples.npy",
            "scan_prior_cholesky.npy",
            "self_hessian_covariance.npy"
        ]
    );

    // Documented order: (job, sequence, scenario, frame).
    let mut want: Vec<(i64, &str, Scenario, usize, Split)> = Vec::new();
    let splits_10 = [7, 2, 1];
    for k in 0..10 {
        let s = if k < splits_10[0] {
            Split::Train
        } else if k < 9 {
            Split::Test
        } else {
            Split::Val
        };
        want.push((1, "seq-a", Scenario::Localization, k, s));
    }
    for k in 0..5 {
        let s = if k < 4 { Split::Train } else { Split::Test }; // 5 frames: 4/1/0
        want.push((2, "seq-b", Scenario::Slam, k, s));
    }
    for k in 0..3 {
        let s = if k < 2 { Split::Train } else { Split::Test }; // 3 frames: 2/1/0
        want.push((3, "seq-a", Scenario::Slam, k, s));
    }

    let index: Vec<IndexEntry> =
        serde_json::from_slice(&fs::read(out.join("index.json")).unwrap()).unwrap();
    let got: Vec<_> = index
        .iter()
        .map(|e| (e.job_id, e.sequence.as_str(), e.scenario, e.frame, e.split))
        .collect();
    assert_eq!(got, want);
    // The JSON spells the enums in lowercase.
    let raw: serde_json::Value =
        serde_json::from_slice(&fs::read(out.join("index.json")).unwrap()).unwrap();
    assert_eq!(
        raw[0],
        serde_json::json!({"job_id": 1, "sequence": "seq-a", "frame": 0, "split": "train",
                           "scenario": "localization", "sample_count": 2,
                           "outlier_fraction": 0.5})
    );

    // Covariances: bit for bit, row-major, in that order.
    for (file, kind) in [
        ("covariance.npy", 0),
        ("hessian_covariance.npy", 1),
        ("self_hessian_covariance.npy", 2),
    ] {
        let (shape, values) = read_f64(&out.join(file)).unwrap();
        assert_eq!(shape, vec![18, 6, 6], "{file}");
        for (m, &(job, _, _, frame, _)) in want.iter().enumerate() {
            let c = cov(job, frame, kind);
            for i in 0..6 {
                for j in 0..6 {
                    let v = values[m * 36 + i * 6 + j];
                    assert_eq!(v.to_bits(), c[(i, j)].to_bits(), "{file} row {m} ({i},{j})");
                }
            }
        }
    }

    // Samples: bit for bit in sample order, NaN after each row's count (S = 4, the largest).
    let (shape, values) = read_f64(&out.join("samples.npy")).unwrap();
    assert_eq!(shape, vec![18, 4, 6]);
    for (m, &(job, _, _, frame, _)) in want.iter().enumerate() {
        let expect = samples(job, frame);
        assert_eq!(index[m].sample_count, expect.len(), "row {m}");
        for i in 0..4 {
            for k in 0..6 {
                let v = values[(m * 4 + i) * 6 + k];
                match expect.get(i) {
                    Some(xi) => assert_eq!(v.to_bits(), xi[k].to_bits(), "row {m} sample {i}"),
                    None => assert!(v.is_nan(), "row {m} padding {i}"),
                }
            }
        }
    }

    // Inlier flags: one byte per sample in sample order, 0 in the padding; the index's
    // outlier fraction agrees with them.
    let (descr, shape, flags) = read_npy(&out.join("inliers.npy")).unwrap();
    assert_eq!((descr.as_str(), shape), ("|u1", vec![18, 4]));
    for (m, &(job, _, _, frame, _)) in want.iter().enumerate() {
        let n = samples(job, frame).len();
        let expect: Vec<u8> = (0..4)
            .map(|i| (i < n && !(i + frame).is_multiple_of(3)) as u8)
            .collect();
        assert_eq!(flags[m * 4..(m + 1) * 4], expect[..], "row {m}");
        let inliers = expect.iter().filter(|&&f| f == 1).count();
        let fraction = 1.0 - inliers as f64 / n as f64;
        assert!(
            (index[m].outlier_fraction - fraction).abs() < 1e-12,
            "row {m}"
        );
    }

    // Points: exactly `preprocess.apply` of that frame's scan.
    let (descr, _, _) = read_npy(&out.join("points.npy")).unwrap();
    assert_eq!(descr, "<f4");
    let (shape, points) = read_f32(&out.join("points.npy")).unwrap();
    assert_eq!(shape, vec![18, 64, 3]);
    let seq_a = Sequence::open(&f.seq_a).unwrap();
    let seq_b = Sequence::open(&f.seq_b).unwrap();
    for (m, &(_, name, _, frame, _)) in want.iter().enumerate() {
        let seq = if name == "seq-a" { &seq_a } else { &seq_b };
        let expect = pre.apply(&seq.load_scan(frame).unwrap()).unwrap();
        let got = &points[m * 64 * 3..(m + 1) * 64 * 3];
        let expect: Vec<u32> = expect.iter().flatten().map(|v| v.to_bits()).collect();
        let got: Vec<u32> = got.iter().map(|v| v.to_bits()).collect();
        assert_eq!(got, expect, "row {m}");
    }

    // Scan priors: exactly what the server computes for that frame's raw scan.
    let (shape, priors) = read_f32(&out.join("scan_prior_cholesky.npy")).unwrap();
    assert_eq!(shape, vec![18, 6, 6]);
    for (m, &(_, name, _, frame, _)) in want.iter().enumerate() {
        let seq = if name == "seq-a" { &seq_a } else { &seq_b };
        let expect = ScanAnalysis::of(&seq.load_scan(frame).unwrap()).prior_cholesky();
        let got = &priors[m * 36..(m + 1) * 36];
        assert_eq!(
            got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            expect.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            "row {m}"
        );
        assert!(
            got[0] > 0.0 && got[1] == 0.0,
            "row {m}: lower-triangular, positive diagonal"
        );
    }

    // Manifest.
    let manifest: Manifest =
        serde_json::from_slice(&fs::read(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest.format, "scancov-dataset");
    assert_eq!(manifest.format_version, scancov::dataset::FORMAT_VERSION);
    assert_eq!(manifest.rows, 18);
    assert_eq!(
        (
            manifest.splits.train,
            manifest.splits.test,
            manifest.splits.val
        ),
        (13, 4, 1)
    );
    assert_eq!(manifest.preprocess, pre);
    assert_eq!(manifest.job_ids, vec![1, 2, 3]);
    assert_eq!(manifest.label_specs.len(), 2);
    assert_eq!(manifest.label_specs[0].job_ids, vec![1]);
    assert_eq!(manifest.label_specs[0].spec, f.loc);
    assert_eq!(manifest.label_specs[1].job_ids, vec![2, 3]);
    assert_eq!(manifest.label_specs[1].spec, f.slam);
    let seqs: Vec<_> = manifest
        .sequences
        .iter()
        .map(|s| (s.name.as_str(), s.dir.clone(), s.rows))
        .collect();
    assert_eq!(
        seqs,
        [
            ("seq-a", f.seq_a.clone(), 13),
            ("seq-b", f.seq_b.clone(), 5)
        ]
    );
    assert_eq!(manifest.files.points.shape, vec![18, 64, 3]);
    assert_eq!(manifest.files.points.dtype, "<f4");
    assert_eq!(manifest.files.covariance.dtype, "<f8");
    assert!(manifest.conventions.frame.starts_with("sensor"));
    assert!(manifest.conventions.tangent.contains("translation first"));
    assert!(manifest.conventions.units.starts_with("SI"));
    let raw: serde_json::Value =
        serde_json::from_slice(&fs::read(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(raw["preprocess"]["sampling"], "fps");
    assert_eq!(raw["label_specs"][1]["spec"]["samples"], 40);
    assert_eq!(manifest.files.inliers.dtype, "|u1");
    assert_eq!(manifest.files.self_hessian_covariance.shape, vec![18, 6, 6]);
    let prior = manifest.files.scan_prior_cholesky.as_ref().unwrap();
    assert_eq!(
        (prior.dtype.as_str(), &prior.shape),
        ("<f4", &vec![18, 6, 6])
    );
    let defs = &manifest.label_definitions;
    assert_eq!(
        defs.version,
        scancov::dataset::export::LABEL_DEFINITIONS_VERSION
    );
    assert_eq!(defs.degeneracy_ratio, f.loc.icp.degeneracy_ratio);
    assert_eq!(defs.converged_translation, f.loc.converged_translation);
    assert!(
        defs.inlier_rule.contains("range-scaled"),
        "{}",
        defs.inlier_rule
    );
}

#[test]
fn the_same_rows_give_byte_identical_datasets() {
    let f = fixture();
    let out_root = tempfile::tempdir().unwrap();
    let pre = preprocess(Sampling::Random);
    let mut input = rows(&f);
    let a = out_root.path().join("a");
    export(&input, &pre, &a, &|_, _| {}).unwrap();
    input.reverse();
    let b = out_root.path().join("b");
    export(&input, &pre, &b, &|_, _| {}).unwrap();
    for file in [
        "points.npy",
        "covariance.npy",
        "hessian_covariance.npy",
        "self_hessian_covariance.npy",
        "scan_prior_cholesky.npy",
        "inliers.npy",
        "index.json",
    ] {
        assert_eq!(
            fs::read(a.join(file)).unwrap(),
            fs::read(b.join(file)).unwrap(),
            "{file}"
        );
    }
}

#[test]
fn a_non_empty_out_is_refused_and_an_empty_one_is_used() {
    let f = fixture();
    let out_root = tempfile::tempdir().unwrap();
    let out = out_root.path().join("ds");
    fs::create_dir(&out).unwrap();
    fs::write(out.join("keep.txt"), "mine").unwrap();
    let input = rows(&f);
    let pre = preprocess(Sampling::Fps);
    let err = export(&input, &pre, &out, &|_, _| {}).unwrap_err();
    assert!(matches!(err, ExportError::OutNotEmpty(_)), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains("ds") && msg.contains("not empty"), "{msg}");
    assert_eq!(listing(&out), ["keep.txt"], "untouched");
    assert_eq!(listing(out_root.path()), ["ds"]);

    let file = out_root.path().join("file");
    fs::write(&file, "x").unwrap();
    let err = export(&input, &pre, &file, &|_, _| {}).unwrap_err();
    assert!(matches!(err, ExportError::OutNotDir(_)), "{err:?}");

    let empty = out_root.path().join("empty");
    fs::create_dir(&empty).unwrap();
    let summary = export(&input, &pre, &empty, &|_, _| {}).unwrap();
    assert_eq!(summary.rows, 18);
    assert!(empty.join("manifest.json").is_file());

    // A missing parent is created.
    let nested = out_root.path().join("x/y/ds");
    export(&input, &pre, &nested, &|_, _| {}).unwrap();
    assert!(nested.join("points.npy").is_file());
}

#[test]
fn a_failing_export_leaves_no_out_and_no_partial_dir() {
    let f = fixture();
    let out_root = tempfile::tempdir().unwrap();
    let out = out_root.path().join("ds");
    let pre = preprocess(Sampling::Fps);

    // A frame beyond the sequence, sorted last: 18 rows are written before it fails.
    let mut input = rows(&f);
    input.push(row(9, "seq-a", &f.seq_a, &f.loc, 99));
    let done = RefCell::new(0);
    let err = export(&input, &pre, &out, &|d, _| *done.borrow_mut() = d).unwrap_err();
    assert!(matches!(err, ExportError::LoadScan { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(
        msg.contains("job 9") && msg.contains("frame 99") && msg.contains("out of range"),
        "{msg}"
    );
    assert_eq!(*done.borrow(), 18, "the rows before it were written");
    assert!(
        listing(out_root.path()).is_empty(),
        "{:?}",
        listing(out_root.path())
    );

    // A scan with nothing within max_range: the error names the scan file.
    let mut near = preprocess(Sampling::Fps);
    near.max_range = 0.05;
    let err = export(&rows(&f), &near, &out, &|_, _| {}).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, ExportError::Preprocess { .. }), "{err:?}");
    assert!(
        msg.contains("000000.pcd") && msg.contains("beyond max_range 0.05 m"),
        "{msg}"
    );
    assert!(listing(out_root.path()).is_empty());

    // A sequence directory that is not one.
    let mut input = rows(&f);
    input[0].sequence_dir = out_root.path().join("missing");
    input[0].sequence = "ghost".into();
    let err = export(&input, &pre, &out, &|_, _| {}).unwrap_err();
    assert!(matches!(err, ExportError::OpenSequence { .. }), "{err:?}");
    assert!(err.to_string().contains("ghost"), "{err}");
    assert!(listing(out_root.path()).is_empty());
}

#[test]
fn bad_inputs_are_clear_errors() {
    let f = fixture();
    let out_root = tempfile::tempdir().unwrap();
    let out = out_root.path().join("ds");
    let pre = preprocess(Sampling::Fps);
    let fail = |rows: &[ExportRow], pre: &Preprocess| {
        let e = export(rows, pre, &out, &|_, _| {}).unwrap_err();
        assert!(!out.exists());
        e.to_string()
    };

    assert!(fail(&[], &pre).contains("nothing to export"));

    let mut zero = pre.clone();
    zero.num_points = 0;
    assert!(fail(&rows(&f), &zero).contains("num_points must be ≥ 1"));

    let mut dup = rows(&f);
    dup.push(row(1, "seq-a", &f.seq_a, &f.loc, 4));
    let msg = fail(&dup, &pre);
    assert!(
        msg.contains("job 1, sequence `seq-a` (localization) frame 4: appears twice"),
        "{msg}"
    );

    let mut mismatch = rows(&f);
    mismatch[0].scenario = Scenario::Localization; // its spec is slam
    let msg = fail(&mismatch, &pre);
    assert!(msg.contains("label spec is for scenario slam"), "{msg}");

    let mut nan = rows(&f);
    nan[2].hessian_covariance[(1, 3)] = f64::NAN;
    let msg = fail(&nan, &pre);
    assert!(
        msg.contains("hessian_covariance has a non-finite entry"),
        "{msg}"
    );

    let mut no_samples = rows(&f);
    no_samples[1].samples.clear();
    let msg = fail(&no_samples, &pre);
    assert!(msg.contains("has no Monte Carlo samples"), "{msg}");

    let mut nan_sample = rows(&f);
    nan_sample[1].samples[1][4] = f64::INFINITY;
    let msg = fail(&nan_sample, &pre);
    assert!(
        msg.contains("a Monte Carlo sample has a non-finite entry"),
        "{msg}"
    );

    let mut renamed = rows(&f);
    renamed[0].sequence = "seq-a".into(); // seq-b's directory under seq-a's name
    let msg = fail(&renamed, &pre);
    assert!(msg.contains("`seq-a` names both"), "{msg}");

    let mut two_names = rows(&f);
    two_names[0].sequence = "other".into();
    let msg = fail(&two_names, &pre);
    assert!(msg.contains("is named both"), "{msg}");
    assert!(listing(out_root.path()).is_empty());
}
