//! The simulator where it matters for scancov: point-to-plane ICP between consecutive simulated
//! scans is well conditioned in `urban` and degenerate along the tunnel axis in `tunnel`.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use scancov::cloud::normals::NormalConfig;
use scancov::geometry::Se3;
use scancov::icp::{IcpConfig, prepare_source, prepare_target, register};
use scancov::sim::sensor::{SensorConfig, scan};
use scancov::sim::worlds::{WorldKind, WorldOptions, build};

/// (smallest/largest eigenvalue, unit eigenvector of the smallest) of the translational 3×3 block
/// of the ICP Hessian between frames k and k+1 at `distance` metres along the route.
fn translational_conditioning(kind: WorldKind, distance: f64) -> (f64, Vector3<f64>) {
    let world = build(kind, 1, &WorldOptions::default());
    let sensor = SensorConfig::default();
    let route = &world.route;
    // The first time the vehicle is `distance` m along (with its speed profile).
    let t0 = route.time_at_distance(distance);
    let t1 = t0 + 1.0 / sensor.rate_hz;
    let (p0, p1) = (route.sensor_pose_at_time(t0), route.sensor_pose_at_time(t1));
    let s0 = scan(&world.scene_at(t0).unwrap(), &p0, &sensor, 10);
    let s1 = scan(&world.scene_at(t1).unwrap(), &p1, &sensor, 11);
    // Normals whose 20 neighbours reach beyond 1 m (4 voxels) bridge the sparse far rings of the
    // sensor and tilt along the axis the walls leave free; they are not planar fits.
    let normals = NormalConfig {
        max_radius: 1.0,
        ..NormalConfig::default()
    };
    let target = prepare_target(&s0, Some(0.25), &normals, &Point3::origin()).unwrap();
    let source = prepare_source(&s1, Some(0.1)).unwrap();
    let truth: Se3 = p0.inverse() * p1;
    let r = register(&source, &target, &truth, &IcpConfig::default()).unwrap();
    let h: Matrix3<f64> = r.hessian.fixed_view::<3, 3>(0, 0).into_owned();
    let eig = SymmetricEigen::new(h);
    let (mut lo, mut hi) = (0, 0);
    for i in 0..3 {
        if eig.eigenvalues[i] < eig.eigenvalues[lo] {
            lo = i;
        }
        if eig.eigenvalues[i] > eig.eigenvalues[hi] {
            hi = i;
        }
    }
    let ratio = eig.eigenvalues[lo] / eig.eigenvalues[hi];
    (ratio, eig.eigenvectors.column(lo).into_owned())
}

#[test]
fn tunnel_is_degenerate_along_its_axis_and_urban_is_not() {
    let (urban, _) = translational_conditioning(WorldKind::Urban, 150.0);
    let (tunnel, axis) = translational_conditioning(WorldKind::Tunnel, 300.0);
    eprintln!(
        "translational λmin/λmax: urban {urban:.3e}, tunnel {tunnel:.3e}; tunnel weakest {axis}"
    );
    // The vehicle drives along the tunnel: its axis is the sensor's x.
    assert!(
        axis.x.abs() > 0.95,
        "weakest direction {axis} is not the tunnel axis"
    );
    assert!(
        tunnel * 100.0 <= urban,
        "tunnel {tunnel:e} vs urban {urban:e}"
    );
    assert!(urban > 0.05, "urban is poorly conditioned: {urban:e}");
}
