//! The covariance service's per-request work without gRPC: preprocessing a 125k-point urban scan
//! (KITTI HDL-64 layout from the simulator) under the sampling choices a model can declare, the
//! scan-only diagnostics of every Predict, and inference of the committed linear fixture at batch
//! 1 and 8. A PointNet-size model's own throughput is measured by `scancov loadtest --direct`
//! (`make loadtest`).
//!
//! With `SCANCOV_REAL_DATA` set, the same steps for the shipped `localization` model on real
//! riverside02 frame 100 (13 655 points): each part of one Predict's CPU work (`serving/…`),
//! so the throughput limit of issue 19's target 4 can be read off as a sum.

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use scancov::icp::{ScanAnalysis, ScanDiagnostics};
use scancov::model::onnx::{self, SessionOptions};
use scancov::model::{Preprocess, Sampling};
use scancov::sim::sensor::{SensorConfig, scan};
use scancov::sim::worlds::{WorldKind, WorldOptions, build};

fn benches(c: &mut Criterion) {
    let world = build(WorldKind::Urban, 1, &WorldOptions::default());
    let t = world.route.time_at_distance(150.0);
    let scene = world.scene_at(t).expect("urban has objects");
    let cloud = scan(
        &scene,
        &world.route.sensor_pose_at_time(t),
        &SensorConfig::default(),
        1,
    );
    eprintln!("urban scan: {} points", cloud.len());
    for (label, voxel_size, sampling) in [
        ("voxel0.2_random", 0.2, Sampling::Random),
        ("voxel0.2_fps", 0.2, Sampling::Fps),
        ("novoxel_random", 0.0, Sampling::Random),
    ] {
        let p = Preprocess {
            num_points: 4096,
            voxel_size,
            max_range: 80.0,
            sampling,
            seed: 0,
        };
        c.bench_function(&format!("preprocess/urban_scan/n4096_{label}"), |b| {
            b.iter(|| p.apply(black_box(&cloud)).unwrap())
        });
    }

    // The model-free diagnostics every Predict computes beside preprocessing (0.1 m voxels,
    // k = 20 normals, the self-Hessian's eigen-analysis).
    c.bench_function("scan_diagnostics/urban_scan", |b| {
        b.iter(|| ScanDiagnostics::of(black_box(&cloud)).unwrap())
    });

    let env = scancov::model::runtime::environment(None).expect("run `make onnxruntime`");
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/models/linear.onnx");
    let bytes = std::fs::read(&path).unwrap();
    let options = SessionOptions {
        sessions: 1,
        intra_op_threads: 1,
    };
    let mut model = onnx::load(env, "linear", 1, &path, &bytes, options).unwrap();
    let one: Vec<f32> = model
        .info
        .preprocess
        .apply(&cloud)
        .unwrap()
        .iter()
        .flatten()
        .copied()
        .collect();
    let n = model.info.preprocess.num_points;
    for batch in [1, 8] {
        let flat: Vec<f32> = one
            .iter()
            .copied()
            .cycle()
            .take(one.len() * batch)
            .collect();
        c.bench_function(&format!("infer/linear_fixture/batch_{batch}"), |b| {
            b.iter(|| onnx::infer(&mut model.sessions[0], black_box(&flat), &[], n).unwrap())
        });
    }
}

/// One Predict's CPU work for the shipped model on a real scan, step by step.
fn serving(c: &mut Criterion) {
    let Some(root) = std::env::var_os("SCANCOV_REAL_DATA") else {
        eprintln!(
            "SCANCOV_REAL_DATA is not set: the serving/… benchmarks on riverside02 are skipped"
        );
        return;
    };
    let scan_path = Path::new(&root).join("riverside02/scans/000100.pcd");
    let scan = scancov::cloud::io::pcd::read(&scan_path).expect("riverside02 frame 100");
    // What `scancov loadtest` sends: packed xyz float32.
    let packed: Vec<u8> = scan
        .points()
        .iter()
        .flat_map(|p| [p.x, p.y, p.z])
        .flat_map(f32::to_le_bytes)
        .collect();
    eprintln!("riverside02 frame 100: {} points", scan.len());
    let env = scancov::model::runtime::environment(None).expect("run `make onnxruntime`");
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/localization/3/model.onnx");
    let model_bytes = std::fs::read(&path).unwrap();
    let options = SessionOptions {
        sessions: 1,
        intra_op_threads: 1,
    };
    let mut model = onnx::load(env, "localization", 3, &path, &model_bytes, options).unwrap();
    let preprocess = model.info.preprocess.clone();
    c.bench_function("serving/riverside02/decode_xyz", |b| {
        b.iter(|| scancov::model::scan::decode(black_box(&packed), 3).unwrap())
    });
    c.bench_function("serving/riverside02/preprocess", |b| {
        b.iter(|| preprocess.apply(black_box(&scan)).unwrap())
    });
    c.bench_function("serving/riverside02/scan_analysis", |b| {
        b.iter(|| ScanAnalysis::of(black_box(&scan)))
    });
    let one: Vec<f32> = preprocess.apply(&scan).unwrap().concat();
    let prior = ScanAnalysis::of(&scan).prior_cholesky();
    let n = preprocess.num_points;
    for batch in [1, 8] {
        let flat: Vec<f32> = one.repeat(batch);
        let priors: Vec<f32> = prior.repeat(batch);
        c.bench_function(&format!("serving/riverside02/infer_batch_{batch}"), |b| {
            b.iter(|| onnx::infer(&mut model.sessions[0], black_box(&flat), &priors, n).unwrap())
        });
    }
}

criterion_group! {
    name = model;
    config = Criterion::default().sample_size(30);
    targets = benches, serving
}
criterion_main!(model);
