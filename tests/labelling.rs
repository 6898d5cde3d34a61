//! Monte Carlo ICP labelling (Algorithm 1) on synthetic sequences written to disk in the KITTI
//! layout (`velodyne/*.bin` + `poses.txt`, no calib: the poses are sensor poses).
//!
//! The scenes are analytic rectangles sampled uniformly (`cloud::synthetic`), placed far from the
//! world origin and seen from yawed sensors, so that the map-in-scan-k's-frame construction and
//! the sensor-frame perturbation convention are both exercised.

use std::f64::consts::PI;
use std::path::Path;
use std::sync::atomic::AtomicBool;

use nalgebra::{Matrix3, Rotation3, SymmetricEigen, Vector3};
use scancov::cloud::io::kitti_bin;
use scancov::cloud::io::poses::write_poses;
use scancov::cloud::io::sequence::Sequence;
use scancov::cloud::synthetic::{Rectangle, box_faces, corridor, sample};
use scancov::cloud::{PointCloud, voxel};
use scancov::geometry::{Se3, Tangent};
use scancov::labelling::{
    Label, LabelError, LabelSpec, Labeller, Scenario, label_frame, start_offset,
};

/// Where the scenes sit in the world: far enough that world-frame f32 maps would lose mm.
const WORLD_OFFSET: Vector3<f64> = Vector3::new(3000.0, -2000.0, 40.0);

fn no_cancel() -> AtomicBool {
    AtomicBool::new(false)
}

fn shifted(surfaces: Vec<Rectangle>, by: &Vector3<f64>) -> Vec<Rectangle> {
    surfaces
        .into_iter()
        .map(|r| Rectangle {
            origin: r.origin + by,
            ..r
        })
        .collect()
}

/// The rectangle with `margin` metres taken off every edge.
fn shrunk(r: &Rectangle, margin: f64) -> Rectangle {
    let (la, lb) = (r.a.norm(), r.b.norm());
    Rectangle {
        origin: r.origin + r.a * (margin / la) + r.b * (margin / lb),
        a: r.a * (1.0 - 2.0 * margin / la),
        b: r.b * (1.0 - 2.0 * margin / lb),
    }
}

fn pose(position: Vector3<f64>, yaw: f64) -> Se3 {
    Se3::new(
        Rotation3::from_axis_angle(&Vector3::z_axis(), yaw),
        position,
    )
}

/// Writes `scans` (sensor frame) and their `poses` (world_from_sensor) as a KITTI-layout
/// sequence and opens it.
fn write_sequence(dir: &Path, scans: &[PointCloud], poses: &[Se3]) -> Sequence {
    std::fs::create_dir_all(dir.join("velodyne")).unwrap();
    for (k, scan) in scans.iter().enumerate() {
        kitti_bin::write(&dir.join(format!("velodyne/{k:06}.bin")), scan).unwrap();
    }
    write_poses(&dir.join("poses.txt"), poses).unwrap();
    Sequence::open(dir).unwrap()
}

/// A closed 24 × 16 × 4 m box room (all six DOF constrained), noise-free, seen from `frames`
/// poses 0.8 m apart along a yawed line. Scan `exact_frame` samples only the faces' interiors (1 m
/// in from every edge), so each of its points has its nearest map point on its own plane: the
/// residual is zero at the reference pose, which is then exactly ICP's minimum.
fn room_sequence(dir: &Path, frames: usize, exact_frame: usize, density: f64) -> Sequence {
    let centre = WORLD_OFFSET;
    let faces = shifted(
        box_faces(
            nalgebra::Point3::new(-12.0, -8.0, -1.5),
            nalgebra::Point3::new(12.0, 8.0, 2.5),
        ),
        &centre,
    );
    let inner: Vec<Rectangle> = faces.iter().map(|f| shrunk(f, 1.0)).collect();
    let yaw = 25f64.to_radians();
    let poses: Vec<Se3> = (0..frames)
        .map(|j| {
            let along = (j as f64 - exact_frame as f64) * 0.8;
            pose(
                centre + Vector3::new(along * yaw.cos(), along * yaw.sin(), 0.1 * j as f64),
                yaw + 0.02 * j as f64,
            )
        })
        .collect();
    let scans: Vec<PointCloud> = poses
        .iter()
        .enumerate()
        .map(|(j, p)| {
            let scene = if j == exact_frame { &inner } else { &faces };
            sample(scene, density, 0.0, p, 100 + j as u64)
        })
        .collect();
    write_sequence(dir, &scans, &poses)
}

/// A 80 m corridor (4 m wide, 3 m high, open ends) along world x, sensors 1 m apart along it,
/// all yawed by `yaw`: in a sensor's frame the corridor axis is (cos yaw, −sin yaw, 0). Scan
/// `labelled` sees only the middle 40 m, so a shift along the axis never takes it past the map's
/// ends (whose edges would pull it back through the normals' noise).
fn corridor_sequence(dir: &Path, frames: usize, yaw: f64, labelled: usize) -> Sequence {
    let scene = shifted(corridor(80.0, 4.0, 3.0), &WORLD_OFFSET);
    let middle = shifted(corridor(40.0, 4.0, 3.0), &WORLD_OFFSET);
    let poses: Vec<Se3> = (0..frames)
        .map(|j| pose(WORLD_OFFSET + Vector3::new(j as f64 - 3.0, 0.2, 0.0), yaw))
        .collect();
    let scans: Vec<PointCloud> = poses
        .iter()
        .enumerate()
        .map(|(j, p)| {
            let surfaces = if j == labelled { &middle } else { &scene };
            sample(surfaces, 8.0, 0.005, p, 200 + j as u64)
        })
        .collect();
    write_sequence(dir, &scans, &poses)
}

/// A spec for the small synthetic scenes: map voxel 0.25 m (a 1 m grid would leave a 3 m wall
/// two voxels high), scan voxel 0.1 m, everything else DESIGN §4.
fn spec(scenario: Scenario, samples: usize) -> LabelSpec {
    LabelSpec {
        samples,
        map_voxel: 0.25,
        ..LabelSpec::new(scenario)
    }
}

fn sci(values: &[f64]) -> String {
    let v: Vec<String> = values.iter().map(|v| format!("{v:.2e}")).collect();
    v.join(" ")
}

fn trace(label: &Label) -> f64 {
    label.covariance.trace()
}

/// Inside ICP's basin of convergence every run ends at the same fixed point ξ*, so Y = ξ*ξ*ᵀ
/// (plus the tolerance's scatter) whatever σ is: Y does not shrink further with σ — it is
/// already at its limit. In the exact, noise-free room ξ* = 0 and Y is float noise (σ ≈ 10 nm)
/// from σ ×1 (1 m, 10° yaw) down to ×0.01; at ×5 some runs fall into the room's wrong minima
/// and Y is large. (The noisy room's version: `noisy_room_label_is_the_bias_of_its_minimum`.)
#[test]
fn room_label_vanishes_inside_the_basin_and_grows_outside_it() {
    let dir = tempfile::tempdir().unwrap();
    let seq = room_sequence(dir.path(), 7, 3, 12.0);
    let mut traces = Vec::new();
    for scale in [5.0, 1.0, 0.1, 0.01] {
        let mut s = spec(Scenario::Localization, 24);
        s.sigma = s.sigma.map(|v| v * scale);
        let label = label_frame(&seq, 3, &s, &no_cancel()).unwrap();
        let sd: Vec<f64> = (0..6).map(|i| label.covariance[(i, i)].sqrt()).collect();
        eprintln!(
            "σ ×{scale}: trace(Y) {:.3e}, σ {}, converged {}, reference rmse {:.2e}",
            trace(&label),
            sci(&sd),
            label.converged_fraction,
            label.reference.rmse
        );
        assert_eq!(label.samples.len(), 24);
        assert_eq!(label.covariance, label.covariance.transpose());
        // Noise-free and exact: the scan lies on the map's planes at the reference.
        assert!(label.reference.rmse < 1e-4, "{:?}", label.reference);
        assert!(!label.reference.degenerate);
        if scale <= 1.0 {
            assert_eq!(label.converged_fraction, 1.0, "σ ×{scale}");
            assert!(
                label
                    .runs
                    .iter()
                    .all(|r| r.icp_converged && r.error.is_none())
            );
            // Below 1 µm and 1 µrad in every direction (the start spread: Σσ² ≈ 2.1 at ×1).
            assert!(
                trace(&label) < 1e-12,
                "trace(Y) at σ ×{scale} = {:e}",
                trace(&label)
            );
        } else {
            assert!(label.converged_fraction < 1.0);
        }
        traces.push(trace(&label));
    }
    assert!(traces[0] > 1e-2, "σ ×5: trace(Y) = {:e}", traces[0]);
}

/// With sensor noise ICP's minimum ξ* is off the reference by about a millimetre, and Y about
/// the reference is that bias: ≈ n/(n−1)·ξ*ξ*ᵀ, the same for σ ×1 and ×0.01.
#[test]
fn noisy_room_label_is_the_bias_of_its_minimum() {
    let dir = tempfile::tempdir().unwrap();
    let seq = noisy_room(dir.path(), 7);
    let n = 16;
    let labels: Vec<Label> = [1.0, 0.01]
        .iter()
        .map(|scale| {
            let mut s = spec(Scenario::Localization, n);
            s.sigma = s.sigma.map(|v| v * scale);
            label_frame(&seq, 3, &s, &no_cancel()).unwrap()
        })
        .collect();
    for label in &labels {
        let m = label.mean;
        let bias = m * m.transpose() * (n as f64 / (n - 1) as f64);
        let scale = trace(label);
        assert!(scale > 1e-8 && scale < 1e-4, "trace(Y) = {scale:e}");
        assert!(
            (label.covariance - bias).amax() < 0.02 * scale,
            "Y {} vs bias {}",
            label.covariance,
            bias
        );
    }
    let (a, b) = (trace(&labels[0]), trace(&labels[1]));
    assert!(
        (a - b).abs() < 0.05 * a,
        "trace(Y): σ ×1 {a:e}, σ ×0.01 {b:e}"
    );
}

/// Unit eigenvector of the largest eigenvalue of Y's translation block and the ratio of its
/// two largest eigenvalues.
fn dominant_translation(label: &Label) -> (Vector3<f64>, f64) {
    let t: Matrix3<f64> = label.covariance.fixed_view::<3, 3>(0, 0).into_owned();
    let eig = SymmetricEigen::new(t);
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    (
        eig.eigenvectors.column(order[0]).into_owned(),
        eig.eigenvalues[order[0]] / eig.eigenvalues[order[1]],
    )
}

/// Rotations within the corridor's basin: a 10° yaw would swing the far walls metres away.
fn corridor_spec(samples: usize, seed: u64) -> LabelSpec {
    let mut s = spec(Scenario::Localization, samples);
    s.sigma = [1.0, 1.0, 0.2, PI / 180.0, PI / 180.0, 2.0 * PI / 180.0];
    s.seed = seed;
    s
}

#[test]
fn corridor_label_is_long_along_the_corridor_axis_in_the_sensor_frame() {
    let dir = tempfile::tempdir().unwrap();
    let yaw = 30f64.to_radians();
    let seq = corridor_sequence(dir.path(), 8, yaw, 4);
    let label = label_frame(&seq, 4, &corridor_spec(40, 0), &no_cancel()).unwrap();
    let (axis, ratio) = dominant_translation(&label);
    let want = Vector3::new(yaw.cos(), -yaw.sin(), 0.0);
    eprintln!(
        "corridor: dominant {axis:.3?} (ratio {ratio:.1}), want {want:.3?}; converged {}",
        label.converged_fraction
    );
    assert!(
        axis.dot(&want).abs() > 0.95,
        "dominant translation {axis} is not the corridor axis {want} (sensor frame)"
    );
    // The start spread is isotropic in x–y: only ICP leaves the axis alone.
    assert!(ratio > 100.0, "λ1/λ2 = {ratio}");
    assert!(label.reference.degenerate, "{:?}", label.reference);

    // The inlier rule (DESIGN §4) ignores the spread along the axis: runs that slid metres along
    // the corridor are not converged but are inliers; a run is an outlier only when its part
    // across the free axis is off.
    // The axis (and, range-scaled, possibly the weakly held roll about it) is left out.
    let constrained = label.reference.constrained_directions.unwrap();
    assert!(constrained < 6, "{constrained} constrained directions");
    let slid: Vec<usize> = (0..40)
        .filter(|&i| {
            let rho = label.samples[i].fixed_rows::<3>(0).into_owned();
            let across = rho - want * want.dot(&rho);
            rho.norm() > 0.5
                && across.norm() < 0.1
                && label.samples[i].fixed_rows::<3>(3).norm() < 0.01
        })
        .collect();
    assert!(
        slid.len() >= 5,
        "only {} runs slid along the axis",
        slid.len()
    );
    for &i in &slid {
        assert!(!label.runs[i].near_reference, "run {i}");
        assert_eq!(
            label.runs[i].inlier,
            Some(true),
            "run {i}: {:?}",
            label.samples[i]
        );
    }
    let inliers = label.runs.iter().filter(|r| r.inlier == Some(true)).count();
    assert_eq!(label.outlier_fraction, 1.0 - inliers as f64 / 40.0);
    assert!(
        label.outlier_fraction < 1.0 - label.converged_fraction,
        "outliers {} vs not converged {}",
        label.outlier_fraction,
        1.0 - label.converged_fraction
    );
    // The scan alone already shows the corridor: its self-Hessian is degenerate and its inverse
    // is largest along the axis.
    let self_condition = label.reference.self_condition.unwrap();
    assert!(self_condition < 1e-2, "self condition {self_condition}");
    let t: Matrix3<f64> = label
        .self_hessian_covariance
        .fixed_view::<3, 3>(0, 0)
        .into_owned();
    let eig = SymmetricEigen::new(t);
    let k = (0..3)
        .max_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]))
        .unwrap();
    let axis = eig.eigenvectors.column(k).into_owned();
    assert!(
        axis.dot(&want).abs() > 0.95,
        "self-Hessian's free axis {axis}"
    );
}

fn same_result(a: &Label, b: &Label) {
    assert_eq!(a.samples, b.samples);
    assert_eq!(a.covariance, b.covariance);
    assert_eq!(a.mean, b.mean);
    assert_eq!(a.runs, b.runs);
    assert_eq!(a.hessian_covariance, b.hessian_covariance);
    assert_eq!(a.reference, b.reference);
    assert_eq!(a.window, b.window);
    assert_eq!(
        (a.frame, a.map_points, a.scan_points, a.converged_fraction),
        (b.frame, b.map_points, b.scan_points, b.converged_fraction)
    );
}

fn noisy_room(dir: &Path, frames: usize) -> Sequence {
    let faces = shifted(
        box_faces(
            nalgebra::Point3::new(-10.0, -7.0, -1.5),
            nalgebra::Point3::new(10.0, 7.0, 2.5),
        ),
        &WORLD_OFFSET,
    );
    let poses: Vec<Se3> = (0..frames)
        .map(|j| {
            pose(
                WORLD_OFFSET + Vector3::new(0.7 * j as f64 - 2.0, 0.3, 0.0),
                0.1,
            )
        })
        .collect();
    let scans: Vec<PointCloud> = poses
        .iter()
        .enumerate()
        .map(|(j, p)| sample(&faces, 6.0, 0.01, p, 300 + j as u64))
        .collect();
    write_sequence(dir, &scans, &poses)
}

#[test]
fn labels_are_bit_identical_on_one_and_two_threads() {
    let dir = tempfile::tempdir().unwrap();
    let seq = noisy_room(dir.path(), 6);
    let s = spec(Scenario::Localization, 16);
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| label_frame(&seq, 2, &s, &no_cancel()).unwrap())
    };
    let (one, two) = (on(1), on(2));
    same_result(&one, &two);
    assert!(one.covariance.iter().all(|v| v.is_finite()) && trace(&one) > 0.0);
    // Samples really are different runs, not one run repeated.
    assert_ne!(one.samples[0], one.samples[1]);
}

#[test]
fn other_seeds_give_other_samples_and_the_same_covariance() {
    let dir = tempfile::tempdir().unwrap();
    let yaw = -20f64.to_radians();
    let seq = corridor_sequence(dir.path(), 8, yaw, 4);
    let n = 200;
    let a = label_frame(&seq, 4, &corridor_spec(n, 1), &no_cancel()).unwrap();
    let b = label_frame(&seq, 4, &corridor_spec(n, 2), &no_cancel()).unwrap();
    assert!(
        a.samples.iter().zip(&b.samples).all(|(x, y)| x != y),
        "a seed change must change every sample"
    );
    // Y in corridor axes (x along it): rotate the translation and rotation blocks by R_z(yaw).
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
    let bd = scancov::geometry::covariance::rotation_blockdiag(r.matrix());
    let (ya, yb) = (
        bd * a.covariance * bd.transpose(),
        bd * b.covariance * bd.transpose(),
    );
    let da: Vec<f64> = (0..6).map(|i| ya[(i, i)]).collect();
    let db: Vec<f64> = (0..6).map(|i| yb[(i, i)]).collect();
    eprintln!(
        "diag Y (corridor axes): seed 1 {}; seed 2 {}",
        sci(&da),
        sci(&db)
    );
    // Along the axis ICP keeps the start offset (σ² = 1 m² in any horizontal direction) and adds
    // a random walk of its own (the axis is constrained only by the normals' noise, so each run
    // ends after 50 iterations, ~0.2 m from where it started). Y_xx is a variance estimate with
    // relative standard error ≈ √(2/n) = 0.1 for n = 200: two seeds agree within 40% (≈ 3 s.e.
    // of their difference), and both lie in [0.6, 1.6] m².
    for y in [da[0], db[0]] {
        assert!((0.6..1.6).contains(&y), "Y_xx = {y}, want ≈ 1 m²");
    }
    assert!(
        (da[0] - db[0]).abs() < 0.4 * da[0].max(db[0]),
        "{da:?} vs {db:?}"
    );
    // Every constrained direction is corrected by ICP to far below its start spread, for both.
    let start = [1.0, 1.0, 0.04, (PI / 180.0).powi(2), (PI / 180.0).powi(2)];
    for i in 1..6 {
        for y in [da[i], db[i]] {
            assert!(y < 1e-2 * start[i.min(4)], "Y_{i}{i} = {y:e}");
        }
        // Same order of magnitude (these are ICP's end scatter, not Gaussian draws).
        assert!(da[i] < 10.0 * db[i] && db[i] < 10.0 * da[i], "Y_{i}{i}");
    }
}

#[test]
fn windows_are_clipped_and_bad_requests_are_typed_errors() {
    let dir = tempfile::tempdir().unwrap();
    let seq = room_sequence(dir.path(), 6, 3, 3.0);
    let cancel = no_cancel();
    let s = spec(Scenario::Slam, 2);
    let at_start = label_frame(&seq, 3, &s, &cancel).unwrap();
    let w = at_start.window;
    assert_eq!((w.first, w.last, w.scans, w.complete), (0, 2, 3, false));
    let l = spec(Scenario::Localization, 2);
    let w = label_frame(&seq, 5, &l, &cancel).unwrap().window;
    assert_eq!((w.first, w.last, w.scans, w.complete), (0, 4, 5, false));
    let w = label_frame(&seq, 0, &l, &cancel).unwrap().window;
    assert_eq!((w.first, w.last, w.scans, w.complete), (1, 5, 5, false));
    let short = LabelSpec {
        previous_scans: 2,
        next_scans: 1,
        ..l.clone()
    };
    let w = label_frame(&seq, 3, &short, &cancel).unwrap().window;
    assert_eq!((w.first, w.last, w.scans, w.complete), (1, 4, 3, true));

    let err = label_frame(&seq, 6, &s, &cancel).unwrap_err();
    assert!(
        matches!(err, LabelError::FrameOutOfRange { frame: 6, len: 6 }),
        "{err:?}"
    );
    assert!(err.to_string().contains("has 6 scans"), "{err}");
    let err = label_frame(&seq, 0, &s, &cancel).unwrap_err();
    assert!(
        matches!(err, LabelError::EmptyWindow { frame: 0 }),
        "{err:?}"
    );
    let bad = LabelSpec {
        samples: 1,
        ..s.clone()
    };
    let err = label_frame(&seq, 3, &bad, &cancel).unwrap_err();
    assert!(
        matches!(&err, LabelError::InvalidSpec(m) if m.contains("samples")),
        "{err:?}"
    );
    let cancelled = AtomicBool::new(true);
    let err = label_frame(&seq, 3, &s, &cancelled).unwrap_err();
    assert!(matches!(err, LabelError::Cancelled), "{err:?}");

    // A scan too sparse to register even at the reference is an ICP error naming the frame.
    let sparse = LabelSpec {
        scan_voxel: 50.0,
        ..s.clone()
    };
    let err = label_frame(&seq, 3, &sparse, &cancel).unwrap_err();
    assert!(
        matches!(err, LabelError::Icp { frame: 3, .. }) && err.to_string().starts_with("frame 3:"),
        "{err:?}"
    );
}

#[test]
fn a_labeller_reuses_scans_and_gives_label_frame_s_result() {
    let dir = tempfile::tempdir().unwrap();
    let seq = noisy_room(dir.path(), 7);
    let s = LabelSpec {
        previous_scans: 2,
        next_scans: 2,
        ..spec(Scenario::Localization, 4)
    };
    let labeller = Labeller::new(seq.clone());
    for frame in [2, 3, 5, 1] {
        let cached = labeller.label(frame, &s, &no_cancel()).unwrap();
        same_result(
            &cached,
            &label_frame(&seq, frame, &s, &no_cancel()).unwrap(),
        );
    }
}

#[test]
fn a_failed_run_keeps_its_start_offset() {
    let dir = tempfile::tempdir().unwrap();
    let seq = noisy_room(dir.path(), 5);
    let mut s = spec(Scenario::Localization, 12);
    let reference = label_frame(&seq, 2, &s, &no_cancel()).unwrap().reference;
    // As many inliers as at the reference are required: almost any offset start has fewer, and
    // its ICP fails at iteration 0.
    s.icp.min_correspondences = reference.inliers;
    s.sigma = s.sigma.map(|v| v * 0.5);
    let label = label_frame(&seq, 2, &s, &no_cancel()).unwrap();
    let failed: Vec<usize> = (0..12).filter(|&i| label.runs[i].error.is_some()).collect();
    assert!(failed.len() >= 6, "only {} runs failed", failed.len());
    for &i in &failed {
        let run = &label.runs[i];
        assert_eq!(label.samples[i], start_offset(&s, 2, i), "sample {i}");
        assert!(!run.icp_converged && run.iterations == 0);
        assert!(
            run.error.as_deref().unwrap().contains("correspondences"),
            "{run:?}"
        );
    }
    let mean: Tangent = label.samples.iter().sum::<Tangent>() / 12.0;
    assert!((label.mean - mean).amax() < 1e-15);
    let near = label.runs.iter().filter(|r| r.near_reference).count();
    assert_eq!(label.converged_fraction, near as f64 / 12.0);
    // Every run has an inlier flag; in a room every direction is constrained, so the rule is the
    // converged test.
    assert_eq!(label.reference.constrained_directions, Some(6));
    for (i, run) in label.runs.iter().enumerate() {
        assert_eq!(run.inlier, Some(run.near_reference), "run {i}");
    }
}

/// The map is the window's scans placed in scan k's frame, merged, then voxelised once at
/// `map_voxel` (not voxelised scan by scan); the scan is voxelised at `scan_voxel`.
#[test]
fn map_and_scan_are_voxelised_as_specified() {
    let dir = tempfile::tempdir().unwrap();
    let seq = noisy_room(dir.path(), 4);
    let k = 1;
    let s = spec(Scenario::Localization, 2);
    let label = label_frame(&seq, k, &s, &no_cancel()).unwrap();
    let k_from_world = seq.poses[k].inverse();
    let mut merged = Vec::new();
    for j in [0, 2, 3] {
        let k_from_j = k_from_world * seq.poses[j];
        let (r, t) = (k_from_j.rotation.matrix(), k_from_j.translation);
        let scan = seq.load_scan(j).unwrap();
        merged.extend(
            scan.points()
                .iter()
                .map(|p| nalgebra::Point3::from((r * p.coords.cast::<f64>() + t).cast::<f32>())),
        );
    }
    let map = voxel::voxel_downsample(&PointCloud::new(merged), 0.25).unwrap();
    assert_eq!(label.map_points, map.len());
    let scan = voxel::voxel_downsample(&seq.load_scan(k).unwrap(), 0.1).unwrap();
    assert_eq!(label.scan_points, scan.len());
    assert_eq!(label.window.scans, 3);
}
