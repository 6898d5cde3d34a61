//! ICP against synthetic scenes with a known answer: convergence, determinism across thread
//! counts, degeneracy in a corridor, and typed errors on bad input.

use nalgebra::{Point3, Vector3};
use scancov::cloud::PointCloud;
use scancov::cloud::normals::NormalConfig;
use scancov::cloud::synthetic::{corridor, room, sample};
use scancov::geometry::{Se3, Tangent};
use scancov::icp::{IcpConfig, IcpError, Target, prepare_source, prepare_target, register};

fn target_of(cloud: &PointCloud) -> Target {
    prepare_target(
        cloud,
        Some(0.25),
        &NormalConfig::default(),
        &Point3::origin(),
    )
    .unwrap()
}

/// The error of `estimate` against `reference`: (translation m, rotation deg).
fn error(estimate: &Se3, reference: &Se3) -> (f64, f64) {
    let (t, r) = (reference.inverse() * *estimate).magnitude();
    (t, r.to_degrees())
}

/// Target scan at the world origin; source scan (an independent sample, other noise) from a
/// sensor moved by `target_from_source`.
fn room_pair(target_from_source: &Se3) -> (PointCloud, PointCloud) {
    let scene = room();
    let target = sample(&scene, 150.0, 0.01, &Se3::identity(), 1);
    let source = sample(&scene, 150.0, 0.01, target_from_source, 2);
    (source, target)
}

fn truth() -> Se3 {
    Se3::exp(&Tangent::new(0.6, -0.4, 0.05, 0.01, -0.02, 0.12))
}

#[test]
fn recovers_a_known_transform_in_a_room() {
    let truth = truth();
    let (source, target) = room_pair(&truth);
    let src = prepare_source(&source, Some(0.1)).unwrap();
    let tgt = target_of(&target);
    let config = IcpConfig {
        max_correspondence_distance: 1.0,
        ..IcpConfig::default()
    };
    let r = register(&src, &tgt, &Se3::identity(), &config).unwrap();
    let (dt, dr) = error(&r.target_from_source, &truth);
    assert!(
        r.converged,
        "did not converge in {} iterations",
        r.iterations
    );
    assert!(dt < 0.01 && dr < 0.05, "error {dt} m, {dr}°");
    assert!(!r.degenerate, "condition {}", r.condition);
    assert!(r.inlier_ratio > 0.9, "inlier ratio {}", r.inlier_ratio);
    assert!(
        (r.rmse - 0.01).abs() < 0.01,
        "rmse {} vs noise 0.01",
        r.rmse
    );
    assert!(r.covariance.iter().all(|v| v.is_finite()));
    // Identity start is 0.72 m and 7° away; the initial pose must not be returned as is.
    assert!(r.iterations >= 3);
}

#[test]
fn same_result_on_one_and_two_threads_and_serially() {
    let truth = truth();
    let (source, target) = room_pair(&truth);
    let src = prepare_source(&source, Some(0.1)).unwrap();
    let tgt = target_of(&target);
    let config = IcpConfig::default();
    let run = |threads: usize, parallel: bool| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            register(
                &src,
                &tgt,
                &Se3::identity(),
                &IcpConfig { parallel, ..config },
            )
            .unwrap()
        })
    };
    let one = run(1, true);
    let two = run(2, true);
    let four = run(4, true);
    let serial = run(2, false);
    assert_eq!(one, two);
    assert_eq!(one, four);
    assert_eq!(one, serial);
}

#[test]
fn corridor_is_degenerate_along_its_axis() {
    let scene = corridor(60.0, 3.0, 3.0);
    let target = sample(&scene, 100.0, 0.01, &Se3::identity(), 3);
    let moved = Se3::from_translation(Vector3::new(0.3, 0.05, 0.0));
    let source = sample(&scene, 100.0, 0.01, &moved, 4);
    let src = prepare_source(&source, Some(0.1)).unwrap();
    let tgt = target_of(&target);
    let r = register(&src, &tgt, &Se3::identity(), &IcpConfig::default()).unwrap();
    assert!(r.degenerate, "condition {}", r.condition);
    let w = r.weakest_direction;
    assert!(
        w[0].abs() > 0.99,
        "weakest direction {w} is not the corridor axis x"
    );
    // Along the axis the Hessian covariance is large but finite; across it, small.
    let c = r.covariance;
    assert!(c.iter().all(|v| v.is_finite()));
    assert!(
        c[(0, 0)] > 100.0 * c[(1, 1)],
        "σ²x {} vs σ²y {}",
        c[(0, 0)],
        c[(1, 1)]
    );
    // The constrained axes are still recovered.
    let t = r.target_from_source.translation;
    assert!((t.y - 0.05).abs() < 0.01 && t.z.abs() < 0.01, "{t}");
}

#[test]
fn room_is_not_degenerate_and_the_corridor_ratio_is_far_smaller() {
    let ratio = |scene: &[scancov::cloud::synthetic::Rectangle]| {
        let cloud = sample(scene, 100.0, 0.01, &Se3::identity(), 5);
        let src = prepare_source(&cloud, Some(0.1)).unwrap();
        let tgt = target_of(&cloud);
        let r = register(&src, &tgt, &Se3::identity(), &IcpConfig::default()).unwrap();
        r.condition
    };
    let room_ratio = ratio(&room());
    let corridor_ratio = ratio(&corridor(60.0, 3.0, 3.0));
    assert!(
        room_ratio > 100.0 * corridor_ratio,
        "room {room_ratio:e}, corridor {corridor_ratio:e}"
    );
}

#[test]
fn typed_errors_for_bad_input() {
    let (source, target) = room_pair(&truth());
    let tgt = target_of(&target);
    let src = prepare_source(&source, Some(0.1)).unwrap();
    let config = IcpConfig::default();

    let empty: Vec<Point3<f32>> = vec![];
    assert!(matches!(
        register(&empty, &tgt, &Se3::identity(), &config),
        Err(IcpError::TooFewSourcePoints { got: 0, .. })
    ));

    let mut nan = src.clone();
    nan[10] = Point3::new(f32::NAN, 0.0, 0.0);
    assert!(matches!(
        register(&nan, &tgt, &Se3::identity(), &config),
        Err(IcpError::NonFinite {
            what: "source points",
            count: 1
        })
    ));

    // All-NaN clouds are sanitised away by the preparation step: nothing is left to register.
    let all_nan = PointCloud::new(vec![Point3::new(f32::NAN, f32::NAN, f32::NAN); 1000]);
    let prepared = prepare_source(&all_nan, Some(0.1)).unwrap();
    assert!(prepared.is_empty());
    assert!(matches!(
        prepare_target(
            &all_nan,
            Some(0.25),
            &NormalConfig::default(),
            &Point3::origin()
        ),
        Err(IcpError::TooFewTargetPoints { .. })
    ));

    // A source 1 km away from the target finds no correspondences.
    let far = Se3::from_translation(Vector3::new(1000.0, 0.0, 0.0));
    assert!(matches!(
        register(&src, &tgt, &far, &config),
        Err(IcpError::TooFewCorrespondences {
            found: 0,
            iteration: 0,
            ..
        })
    ));

    let mut bad_pose = Se3::identity();
    bad_pose.translation.x = f64::INFINITY;
    assert!(matches!(
        register(&src, &tgt, &bad_pose, &config),
        Err(IcpError::NonFinite {
            what: "initial pose",
            ..
        })
    ));

    let bad_config = IcpConfig {
        max_correspondence_distance: -1.0,
        ..config
    };
    assert!(matches!(
        register(&src, &tgt, &Se3::identity(), &bad_config),
        Err(IcpError::InvalidConfig(_))
    ));

    assert!(matches!(
        Target::new(&target),
        Err(IcpError::TargetWithoutNormals)
    ));
}

#[test]
fn a_single_plane_moves_only_along_what_it_constrains() {
    use scancov::cloud::synthetic::Rectangle;
    // One flat floor: z, roll and pitch are observable; x, y and yaw are not at all.
    let floor = [Rectangle {
        origin: Point3::new(-20.0, -20.0, -1.5),
        a: Vector3::x() * 40.0,
        b: Vector3::y() * 40.0,
    }];
    let target = sample(&floor, 20.0, 0.0, &Se3::identity(), 7);
    let source = sample(&floor, 20.0, 0.0, &Se3::identity(), 8);
    let src = prepare_source(&source, Some(0.1)).unwrap();
    let tgt = target_of(&target);
    let start = Se3::exp(&Tangent::new(0.3, -0.2, 0.1, 0.0, 0.0, 0.05));
    let r = register(&src, &tgt, &start, &IcpConfig::default()).unwrap();
    assert!(r.degenerate, "condition {}", r.condition);
    let t = r.target_from_source.translation;
    assert!(t.z.abs() < 1e-3, "z not recovered: {t}");
    // The unobservable directions stay where they started instead of drifting on noise.
    assert!((t.x - start.translation.x).abs() < 1e-2 && (t.y - start.translation.y).abs() < 1e-2);
    assert!(scancov::geometry::covariance::is_spd(&r.covariance));
    assert!(
        r.covariance[(0, 0)] > 1e6 * r.covariance[(2, 2)],
        "{:.3e} vs {:.3e}, σ̂² {:.3e}",
        r.covariance[(0, 0)],
        r.covariance[(2, 2)],
        r.residual_variance
    );
}
