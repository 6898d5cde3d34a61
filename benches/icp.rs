//! One point-to-plane registration of the real small_gicp pair (source voxel 0.1 m, target voxel
//! 0.25 m, normals k = 20, max correspondence distance 1.0 m, Huber δ = 0.1 m), on one thread and
//! on all: to convergence from identity (default tolerances), and exactly 30 iterations.
//! Preprocessing is outside the timed loop. Without `$SCANCOV_REAL_DATA`, a synthetic room pair.
//! A last case is the `accurate` preset (`IcpPreset::Accurate`: the same voxels and k, target
//! points of surface variation ≤ 0.03 only) on one thread; its distance from the reference is
//! printed with the real pair. `benches/icp_peers.py` times small_gicp beside it.

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Point3;
use scancov::cloud::PointCloud;
use scancov::cloud::io::read_cloud;
use scancov::cloud::io::transform::read_transform;
use scancov::cloud::normals::NormalConfig;
use scancov::cloud::synthetic::{room, sample};
use scancov::geometry::{Se3, Tangent};
use scancov::icp::{IcpConfig, IcpPreset, RobustKernel, prepare_source, prepare_target, register};

fn pair() -> (PointCloud, PointCloud) {
    match std::env::var_os("SCANCOV_REAL_DATA").map(PathBuf::from) {
        Some(dir) => {
            let d = dir.join("small_gicp_pair");
            (
                read_cloud(&d.join("source.ply")).expect("source.ply"),
                read_cloud(&d.join("target.ply")).expect("target.ply"),
            )
        }
        None => {
            eprintln!("SCANCOV_REAL_DATA not set: benchmarking a synthetic room pair instead");
            let moved = Se3::exp(&Tangent::new(0.5, -0.3, 0.05, 0.01, -0.01, 0.1));
            (
                sample(&room(), 150.0, 0.01, &moved, 2),
                sample(&room(), 150.0, 0.01, &Se3::identity(), 1),
            )
        }
    }
}

fn benches(c: &mut Criterion) {
    let (source, target) = pair();
    let src = prepare_source(&source, Some(0.1)).unwrap();
    let tgt = prepare_target(
        &target,
        Some(0.25),
        &NormalConfig::default(),
        &Point3::origin(),
    )
    .unwrap();
    let converge = IcpConfig {
        max_correspondence_distance: 1.0,
        kernel: RobustKernel::Huber { delta: 0.1 },
        ..IcpConfig::default()
    };
    let fixed_30 = IcpConfig {
        max_iterations: 30,
        translation_tolerance: 1e-300,
        rotation_tolerance: 1e-300,
        ..converge
    };
    for threads in [1, 0] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let n = pool.current_num_threads();
        for (label, config) in [("converge", converge), ("30_iterations", fixed_30)] {
            let r = pool.install(|| register(&src, &tgt, &Se3::identity(), &config).unwrap());
            eprintln!(
                "icp/{label}/threads_{n}: {} source, {} target points, {} iterations",
                src.len(),
                tgt.len(),
                r.iterations
            );
            c.bench_function(&format!("icp/real_pair/{label}/threads_{n}"), |b| {
                b.iter(|| {
                    pool.install(|| register(black_box(&src), &tgt, &Se3::identity(), &config))
                        .unwrap()
                })
            });
        }
    }
    let preset = IcpPreset::Accurate;
    let prep = preset.prepare();
    let accurate = preset.icp();
    let src = prepare_source(&source, prep.source_voxel).unwrap();
    let tgt = prepare_target(&target, prep.target_voxel, &prep.normals, &Point3::origin()).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let r = pool.install(|| register(&src, &tgt, &Se3::identity(), &accurate).unwrap());
    let from_reference = reference().map(|reference| {
        let (t, r) = (reference.inverse() * r.target_from_source).magnitude();
        format!(
            ", {:.2} cm / {:.3}° from the reference",
            t * 100.0,
            r.to_degrees()
        )
    });
    eprintln!(
        "icp/converge/preset_accurate: {} iterations{}",
        r.iterations,
        from_reference.unwrap_or_default()
    );
    c.bench_function("icp/real_pair/converge/preset_accurate/threads_1", |b| {
        b.iter(|| {
            pool.install(|| register(black_box(&src), &tgt, &Se3::identity(), &accurate))
                .unwrap()
        })
    });
}

/// The real pair's reference transform, when the real data is there.
fn reference() -> Option<Se3> {
    let dir = PathBuf::from(std::env::var_os("SCANCOV_REAL_DATA")?);
    Some(read_transform(&dir.join("small_gicp_pair/T_target_source.txt")).unwrap())
}

criterion_group! {
    name = icp;
    config = Criterion::default().sample_size(30);
    targets = benches
}
criterion_main!(icp);
