//! Golden ICP test on the real small_gicp scan pair (`$SCANCOV_REAL_DATA/small_gicp_pair`):
//! source voxel 0.1 m, target voxel 0.25 m, normals k = 20, correspondences within 1.0 m, and a
//! Huber kernel (δ = 0.1 m); and the `accurate` preset. Plain least squares — like Open3D, which lands 2.6 cm / 0.42° away
//! here — settles 2.5–2.9 cm / 0.35–0.43° from the reference, outside the 0.3° bar.

use std::path::PathBuf;

use nalgebra::Point3;
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use rand_distr::{Distribution, Normal};
use scancov::cloud::io::{read_cloud, transform::read_transform};
use scancov::cloud::normals::NormalConfig;
use scancov::geometry::{Se3, Tangent};
use scancov::icp::{IcpConfig, RobustKernel, Target, prepare_source, prepare_target, register};

struct Pair {
    source: Vec<Point3<f32>>,
    target: Target,
    reference: Se3,
}

fn pair() -> Option<Pair> {
    let Some(root) = std::env::var_os("SCANCOV_REAL_DATA").map(PathBuf::from) else {
        eprintln!("SCANCOV_REAL_DATA not set; skipping the real-data ICP golden test");
        return None;
    };
    let dir = root.join("small_gicp_pair");
    let source = read_cloud(&dir.join("source.ply")).expect("source.ply");
    let target = read_cloud(&dir.join("target.ply")).expect("target.ply");
    Some(Pair {
        source: prepare_source(&source, Some(0.1)).unwrap(),
        target: prepare_target(
            &target,
            Some(0.25),
            &NormalConfig::default(),
            &Point3::origin(),
        )
        .unwrap(),
        reference: read_transform(&dir.join("T_target_source.txt")).unwrap(),
    })
}

fn golden_config() -> IcpConfig {
    IcpConfig {
        max_correspondence_distance: 1.0,
        kernel: RobustKernel::Huber { delta: 0.1 },
        ..IcpConfig::default()
    }
}

fn error_cm_deg(estimate: &Se3, reference: &Se3) -> (f64, f64) {
    let (t, r) = (reference.inverse() * *estimate).magnitude();
    (t * 100.0, r.to_degrees())
}

#[test]
fn recovers_the_reference_from_identity() {
    let Some(p) = pair() else { return };
    let r = register(&p.source, &p.target, &Se3::identity(), &golden_config()).unwrap();
    let (cm, deg) = error_cm_deg(&r.target_from_source, &p.reference);
    eprintln!(
        "real pair from identity: {cm:.2} cm, {deg:.3}°, {} iterations, inliers {:.3}",
        r.iterations, r.inlier_ratio
    );
    assert!(r.converged);
    assert!(cm < 3.0 && deg < 0.3, "{cm:.2} cm, {deg:.3}°");
    assert!(!r.degenerate, "condition {}", r.condition);
    assert!(r.inlier_ratio > 0.8);
    // The identity start is 50 cm and 1° away: a returned initial guess would fail above.
    let (start_cm, _) = error_cm_deg(&Se3::identity(), &p.reference);
    assert!(start_cm > 40.0);
}

#[test]
fn converges_from_random_starts_around_the_reference() {
    let Some(p) = pair() else { return };
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(2026);
    let along = Normal::new(0.0, 0.5).unwrap();
    let about = Normal::new(0.0, 5f64.to_radians()).unwrap();
    let mut good = 0;
    let mut report = Vec::new();
    for _ in 0..50 {
        let xi = Tangent::new(
            along.sample(&mut rng),
            along.sample(&mut rng),
            along.sample(&mut rng),
            about.sample(&mut rng),
            about.sample(&mut rng),
            about.sample(&mut rng),
        );
        let start = p.reference * Se3::exp(&xi);
        match register(&p.source, &p.target, &start, &golden_config()) {
            Ok(r) => {
                let (cm, deg) = error_cm_deg(&r.target_from_source, &p.reference);
                if cm < 5.0 && deg < 0.5 {
                    good += 1;
                } else {
                    report.push(format!("{cm:.1} cm / {deg:.2}°"));
                }
            }
            Err(e) => report.push(e.to_string()),
        }
    }
    eprintln!("random starts: {good}/50 within 5 cm / 0.5°; misses: {report:?}");
    assert!(good >= 45, "{good}/50 converged; misses: {report:?}");
}

/// Issue 19's accuracy bar for the `accurate` preset: within 1 cm and 0.15° of the reference
/// from identity (the labelling preset ends 2.5–2.9 cm / 0.35–0.43° away, see the header).
#[test]
fn the_accurate_preset_lands_within_1_cm_and_0_15_degrees() {
    use scancov::icp::IcpPreset;
    let Some(root) = std::env::var_os("SCANCOV_REAL_DATA").map(PathBuf::from) else {
        eprintln!("SCANCOV_REAL_DATA not set; skipping the accurate preset's real-pair test");
        return;
    };
    let dir = root.join("small_gicp_pair");
    let preset = IcpPreset::Accurate;
    let prep = preset.prepare();
    let source = prepare_source(
        &read_cloud(&dir.join("source.ply")).unwrap(),
        prep.source_voxel,
    )
    .unwrap();
    let target = prepare_target(
        &read_cloud(&dir.join("target.ply")).unwrap(),
        prep.target_voxel,
        &prep.normals,
        &Point3::origin(),
    )
    .unwrap();
    let reference = read_transform(&dir.join("T_target_source.txt")).unwrap();
    let r = register(&source, &target, &Se3::identity(), &preset.icp()).unwrap();
    let (cm, deg) = error_cm_deg(&r.target_from_source, &reference);
    eprintln!(
        "accurate preset from identity: {cm:.2} cm, {deg:.3}°, {} iterations",
        r.iterations
    );
    assert!(r.converged);
    assert!(cm <= 1.0 && deg <= 0.15, "{cm:.2} cm, {deg:.3}°");
}
