//! The EKF over 10 000 ICP poses on one thread: per-frame covariances with the 5-frame
//! rotated moving average (the paper's setting), and the fixed-covariance baseline.
//! Target: ≤ 50 ms per 10 000 poses.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Matrix6, Vector3, Vector6};
use scancov::filter::{FilterConfig, Measurement, NoiseModel, filter};
use scancov::geometry::{Cov6, Se3, Tangent, so3};

/// A car at 10 m/s on a slow S-curve, 10 Hz, each pose with its own SPD covariance (a
/// deterministic pseudo-random mix, no RNG needed) and a small deterministic "ICP error".
fn trajectory(n: usize) -> Vec<Measurement> {
    let mut out = Vec::with_capacity(n);
    let mut pose = Se3::new(
        so3::exp(&Vector3::zeros()),
        Vector3::new(1000.0, -500.0, 20.0),
    );
    for k in 0..n {
        let t = k as f64 * 0.1;
        let yaw_rate = 0.2 * (0.05 * t).sin();
        pose = pose * Se3::exp(&Tangent::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.1 * yaw_rate));
        let w = |i: usize, j: usize| (((k * 31 + i * 7 + j * 13) % 17) as f64 / 17.0 - 0.5) * 0.4;
        let a = Matrix6::from_fn(|i, j| {
            if i == j {
                1.0
            } else if j < i {
                w(i, j)
            } else {
                0.0
            }
        });
        let d = Matrix6::from_diagonal(&Vector6::new(0.08, 0.04, 0.02, 0.002, 0.001, 0.003));
        let sigma: Cov6 = d * a * a.transpose() * d;
        let noise = Tangent::from_fn(|i, _| w(i, 5 - i) * d[(i, i)]);
        out.push(Measurement {
            time: t,
            pose: pose * Se3::exp(&noise),
            covariance: (sigma + sigma.transpose()) * 0.5,
            outlier_probability: None,
            wheel_speed: None,
        });
    }
    out
}

fn benches(c: &mut Criterion) {
    let measurements = trajectory(10_000);
    let config = FilterConfig::default();
    let fixed = NoiseModel::fixed_mean(&measurements);
    c.bench_function("filter/10000_poses/per_frame_window_5", |b| {
        b.iter(|| filter(black_box(&measurements), &NoiseModel::PerFrame, &config).unwrap())
    });
    c.bench_function("filter/10000_poses/fixed", |b| {
        b.iter(|| filter(black_box(&measurements), &fixed, &config).unwrap())
    });
}

criterion_group! {
    name = filter_benches;
    config = Criterion::default().sample_size(20);
    targets = benches
}
criterion_main!(filter_benches);
