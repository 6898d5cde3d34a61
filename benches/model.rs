//! The covariance service's per-request work without gRPC: preprocessing a 125k-point urban scan
//! (KITTI HDL-64 layout from the simulator) under the sampling choices a model can declare, the
//! scan-only diagnostics of every Predict, and inference of the committed linear fixture at batch
//! 1 and 8. A PointNet-size model's own throughput is measured by `scancov loadtest --direct`
//! (`make loadtest`).

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use scancov::icp::ScanDiagnostics;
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

criterion_group! {
    name = model;
    config = Criterion::default().sample_size(30);
    targets = benches
}
criterion_main!(model);
