//! Trajectory metrics on a KITTI-00-sized trajectory (4541 poses): SE(3) Umeyama alignment +
//! APE + RPE (delta 1 frame), translation and rotation — what `scancov metrics` does per
//! estimate — and each stage alone. Uses `$SCANCOV_REAL_DATA/kitti00_trajectories` (gt vs
//! ORB-SLAM) when set, else a synthetic 4541-pose trajectory; the bench names say which.

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use scancov::geometry::{Se3, Tangent};
use scancov::metrics::{
    Alignment, Delta, PairsFrom, Trajectory, TrajectoryFormat, align, ape, kitti_odometry, rpe,
};

/// (reference, estimate, source label).
fn trajectories() -> (Vec<Se3>, Vec<Se3>, &'static str) {
    if let Some(root) = std::env::var_os("SCANCOV_REAL_DATA") {
        let dir = PathBuf::from(root).join("kitti00_trajectories");
        let read = |name: &str| {
            Trajectory::read(&dir.join(name), TrajectoryFormat::Kitti)
                .unwrap()
                .poses
        };
        return (
            read("KITTI_00_gt.txt"),
            read("KITTI_00_ORB.txt"),
            "kitti00_orb",
        );
    }
    eprintln!("SCANCOV_REAL_DATA not set: benchmarking a synthetic 4541-pose trajectory");
    let (mut reference, mut estimate) = (vec![Se3::identity()], vec![Se3::identity()]);
    for k in 1..4541 {
        let s = k as f64;
        let step = Se3::exp(&Tangent::new(
            1.0,
            0.0,
            0.01,
            0.0,
            0.003 * (0.01 * s).sin(),
            0.0,
        ));
        let noise = Se3::exp(&Tangent::new(
            0.01 * (0.7 * s).sin(),
            0.005 * (1.3 * s).cos(),
            0.01 * (0.3 * s).sin(),
            1e-4 * (0.9 * s).cos(),
            2e-4 * (1.1 * s).sin(),
            1e-4 * (0.2 * s).cos(),
        ));
        reference.push(reference[k - 1] * step);
        estimate.push(estimate[k - 1] * step * noise);
    }
    (reference, estimate, "synthetic")
}

fn benches(c: &mut Criterion) {
    let (reference, estimate, source) = trajectories();
    let n = reference.len();
    c.bench_function(&format!("eval/{source}_{n}/se3_align+ape+rpe_1f"), |b| {
        b.iter(|| {
            let aligned = align(
                black_box(&reference),
                black_box(&estimate),
                Alignment::Se3,
                None,
            )
            .unwrap()
            .estimate;
            let a = ape(&reference, &aligned).unwrap();
            let r = rpe(&reference, &aligned, Delta::Frames(1), PairsFrom::Estimate).unwrap();
            (a.translation.stats.rmse, r.rotation.stats.rmse)
        })
    });
    let aligned = align(&reference, &estimate, Alignment::Se3, None)
        .unwrap()
        .estimate;
    c.bench_function(&format!("eval/{source}_{n}/se3_align"), |b| {
        b.iter(|| {
            align(
                black_box(&reference),
                black_box(&estimate),
                Alignment::Se3,
                None,
            )
        })
    });
    c.bench_function(&format!("eval/{source}_{n}/ape"), |b| {
        b.iter(|| ape(black_box(&reference), black_box(&aligned)))
    });
    c.bench_function(&format!("eval/{source}_{n}/rpe_1f"), |b| {
        b.iter(|| {
            rpe(
                black_box(&reference),
                black_box(&aligned),
                Delta::Frames(1),
                PairsFrom::Estimate,
            )
        })
    });
    c.bench_function(&format!("eval/{source}_{n}/kitti_devkit"), |b| {
        b.iter(|| kitti_odometry(black_box(&reference), black_box(&estimate)))
    });
}

criterion_group! {
    name = eval;
    config = Criterion::default().sample_size(30);
    targets = benches
}
criterion_main!(eval);
