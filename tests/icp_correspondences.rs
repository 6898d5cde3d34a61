//! The correspondence cache (`icp::correspondences`) must give exactly what a fresh search gives:
//! `linearize_cached` along a converging sequence of poses, with one persistent cache, against
//! the uncached `linearize` at every pose; and bit-identical results across thread counts.

use nalgebra::{Point3, Vector3};
use scancov::cloud::normals::NormalConfig;
use scancov::cloud::synthetic::{room, sample};
use scancov::geometry::{Se3, Tangent};
use scancov::icp::correspondences::{CorrespondenceCache, SETTLED};
use scancov::icp::linearize::{NormalEquations, linearize, linearize_cached};
use scancov::icp::{IcpConfig, RobustKernel, Target, prepare_source, prepare_target};

/// The pose the sequences converge to (the true target_from_source of the pair).
fn truth() -> Se3 {
    Se3::exp(&Tangent::new(0.6, -0.4, 0.05, 0.01, -0.02, 0.12))
}

/// A room target (voxel 0.25, normals toward the origin) and a source (voxel 0.1) scanned from
/// `truth()`.
fn pair() -> (Vec<Point3<f32>>, Target) {
    let scene = room();
    let target = sample(&scene, 60.0, 0.01, &Se3::identity(), 1);
    let source = sample(&scene, 60.0, 0.01, &truth(), 2);
    let target = prepare_target(
        &target,
        Some(0.25),
        &NormalConfig::default(),
        &Point3::origin(),
    )
    .unwrap();
    (prepare_source(&source, Some(0.1)).unwrap(), target)
}

/// Initial error: 0.5 m and 5° about a tilted axis.
fn offset() -> Tangent {
    let t = Vector3::new(0.3, -0.4, 0.0).normalize() * 0.5;
    let r = Vector3::new(0.2, 0.3, 1.0).normalize() * 5f64.to_radians();
    Tangent::new(t.x, t.y, t.z, r.x, r.y, r.z)
}

/// `truth · Exp(s · offset)`.
fn pose(s: f64) -> Se3 {
    truth() * Se3::exp(&(offset() * s))
}

/// Largest motion of a source point between two poses (m).
fn max_motion(source: &[Point3<f32>], a: &Se3, b: &Se3) -> f64 {
    source
        .iter()
        .map(|p| {
            let p = p.cast::<f64>();
            (a.transform_point(&p) - b.transform_point(&p)).norm()
        })
        .fold(0.0, f64::max)
}

fn rel_close(a: f64, b: f64, scale: f64) -> bool {
    (a - b).abs() <= 1e-9 * scale.max(1e-300)
}

/// The cached result must match the fresh one: same inlier count, H and g within 1e-9 of
/// their largest entry (exactly equal barring distance ties).
fn assert_same(cached: &NormalEquations, fresh: &NormalEquations, what: &str) {
    assert_eq!(
        cached.inliers, fresh.inliers,
        "{what}: inlier counts differ"
    );
    let h_scale = fresh.hessian.amax();
    for (a, b) in cached.hessian.iter().zip(fresh.hessian.iter()) {
        assert!(rel_close(*a, *b, h_scale), "{what}: H {a} vs {b}");
    }
    let g_scale = fresh.gradient.amax();
    for (a, b) in cached.gradient.iter().zip(fresh.gradient.iter()) {
        assert!(rel_close(*a, *b, g_scale), "{what}: g {a} vs {b}");
    }
    assert!(rel_close(
        cached.sum_squared,
        fresh.sum_squared,
        fresh.sum_squared
    ));
    assert!(rel_close(
        cached.weighted_sum_squared,
        fresh.weighted_sum_squared,
        fresh.weighted_sum_squared
    ));
    assert!(rel_close(
        cached.sum_range_squared,
        fresh.sum_range_squared,
        fresh.sum_range_squared
    ));
}

/// Scales along a converging path: 1, 0.6, 0.36, … (15 poses), then the same pose again,
/// a jump back to the start, and a second, faster convergence.
fn path() -> Vec<f64> {
    let mut s: Vec<f64> = (0..15).map(|k| 0.6f64.powi(k)).collect();
    s.push(*s.last().unwrap()); // no motion at all
    s.push(1.0); // jump back far away after convergence
    s.extend([0.5, 0.1, 0.02, 0.004, 0.0]);
    s.push(-0.8); // and far to the other side
    s
}

fn configs() -> Vec<(&'static str, IcpConfig)> {
    let base = IcpConfig {
        parallel: false,
        ..IcpConfig::default()
    };
    vec![
        (
            "1 m, planar only",
            IcpConfig {
                max_correspondence_distance: 1.0,
                ..base
            },
        ),
        (
            "0.15 m, Huber, all targets",
            IcpConfig {
                max_correspondence_distance: 0.15,
                kernel: RobustKernel::Huber { delta: 0.05 },
                skip_nonplanar_targets: false,
                ..base
            },
        ),
        ("defaults (2 m), parallel", IcpConfig::default()),
    ]
}

#[test]
fn the_path_mixes_large_and_settled_steps() {
    let (source, _) = pair();
    let s = path();
    let steps: Vec<f64> = s
        .windows(2)
        .map(|w| max_motion(&source, &pose(w[0]), &pose(w[1])))
        .collect();
    let large = steps.iter().filter(|&&d| d > SETTLED).count();
    let settled = steps.iter().filter(|&&d| d < SETTLED).count();
    assert!(large >= 4 && settled >= 8, "steps {steps:?}");
}

#[test]
fn cached_linearization_equals_a_fresh_search_along_a_converging_path() {
    let (source, target) = pair();
    assert!(source.len() > 10_000 && target.len() > 5_000);
    for (name, config) in configs() {
        let mut cache = CorrespondenceCache::new(source.len());
        let mut exact = 0;
        for (k, &s) in path().iter().enumerate() {
            let at = pose(s);
            let cached = linearize_cached(&source, &target, &at, &config, &mut cache);
            let fresh = linearize(&source, &target, &at, &config);
            assert!(
                fresh.inliers > 100,
                "{name}, pose {k}: {} inliers",
                fresh.inliers
            );
            assert_same(&cached, &fresh, &format!("{name}, pose {k} (s = {s})"));
            exact += (cached == fresh) as usize;
        }
        // Ties are rare: nearly every pose should be bit-identical.
        assert!(exact + 2 >= path().len(), "{name}: only {exact} exact");
    }
}

#[test]
fn a_jump_after_convergence_is_noticed() {
    let (source, target) = pair();
    let config = IcpConfig {
        max_correspondence_distance: 0.5,
        parallel: false,
        ..IcpConfig::default()
    };
    let mut cache = CorrespondenceCache::new(source.len());
    // Settle at the truth, several times, so that every memory holds two neighbours.
    for s in [0.01, 0.003, 0.001, 0.0, 0.0] {
        linearize_cached(&source, &target, &pose(s), &config, &mut cache);
    }
    let settled = linearize(&source, &target, &pose(0.0), &config);
    // A small step (well under SETTLED), then jumps of increasing size, each back to settled.
    for s in [0.002, 0.3, 0.0, 1.0, 0.0, 2.0, 0.0, -1.5] {
        let at = pose(s);
        let cached = linearize_cached(&source, &target, &at, &config, &mut cache);
        let fresh = linearize(&source, &target, &at, &config);
        assert_same(&cached, &fresh, &format!("s = {s}"));
        if s.abs() >= 1.0 {
            // Far off, the statistics really changed (the cache did not return stale pairs).
            assert!(
                fresh.sum_squared / fresh.inliers as f64
                    > 2.0 * settled.sum_squared / settled.inliers as f64
            );
        }
    }
    // A translation-only jump (every point moves by the same 1 m).
    let shifted = Se3::from_translation(Vector3::new(0.0, 0.0, 1.0)) * pose(0.0);
    let cached = linearize_cached(&source, &target, &shifted, &config, &mut cache);
    assert_same(
        &cached,
        &linearize(&source, &target, &shifted, &config),
        "shift",
    );
}

#[test]
fn cached_and_uncached_are_bit_identical_across_thread_counts() {
    let (source, target) = pair();
    let config = IcpConfig {
        max_correspondence_distance: 1.0,
        parallel: true,
        ..IcpConfig::default()
    };
    let run = |threads: usize| -> Vec<(NormalEquations, NormalEquations)> {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                let mut cache = CorrespondenceCache::new(source.len());
                path()
                    .iter()
                    .map(|&s| {
                        let at = pose(s);
                        (
                            linearize_cached(&source, &target, &at, &config, &mut cache),
                            linearize(&source, &target, &at, &config),
                        )
                    })
                    .collect()
            })
    };
    let one = run(1);
    let two = run(2);
    assert_eq!(one.len(), two.len());
    for (k, (a, b)) in one.iter().zip(&two).enumerate() {
        assert_eq!(a.0, b.0, "cached, pose {k}");
        assert_eq!(a.1, b.1, "uncached, pose {k}");
    }
    // Parallel and sequential sum the same chunks in the same order.
    let sequential = IcpConfig {
        parallel: false,
        ..config
    };
    let mut cache = CorrespondenceCache::new(source.len());
    for (k, &s) in path().iter().enumerate() {
        let at = pose(s);
        assert_eq!(linearize(&source, &target, &at, &sequential), one[k].1);
        assert_eq!(
            linearize_cached(&source, &target, &at, &sequential, &mut cache),
            one[k].0
        );
    }
}

#[test]
#[should_panic(expected = "one cache entry per source point")]
fn a_cache_of_the_wrong_size_is_refused() {
    let (source, target) = pair();
    let mut cache = CorrespondenceCache::new(source.len() - 1);
    linearize_cached(
        &source,
        &target,
        &pose(0.0),
        &IcpConfig::default(),
        &mut cache,
    );
}
