//! What the fuzz targets run (`fuzz/fuzz_targets/`, `make fuzz`), one function per parser of
//! untrusted input: arbitrary bytes in, never a panic out, and what a parser accepts holds the
//! invariants its callers rely on (each `assert!` here is a finding when it fails). The same
//! functions replay the committed corpus and crash artifacts as ordinary tests
//! (`tests/fuzz_corpus.rs`), so `make test` keeps every input the fuzzers found.

use std::path::Path;

use prost::Message;

use crate::api::grpc::{self, pb};
use crate::cloud::PointCloud;
use crate::cloud::io::{calib, kitti_bin, pcd, ply, poses};
use crate::config::Settings;
use crate::geometry::Se3;

/// One target: arbitrary bytes in; a panic is a finding.
pub type Target = fn(&[u8]);

/// The targets by name, as `fuzz/fuzz_targets/<name>.rs` and `fuzz/corpus/<name>/` call them.
pub const TARGETS: [(&str, Target); 9] = [
    ("kitti_bin", kitti_bin_scan),
    ("pcd", pcd_file),
    ("ply", ply_file),
    ("poses", poses_file),
    ("times", times_file),
    ("calib", calib_file),
    ("config", config_file),
    ("predict_request", predict_request),
    ("filter_request", filter_request),
];

fn source() -> &'static Path {
    Path::new("fuzz-input")
}

fn check_cloud(cloud: &PointCloud) {
    if let Some(intensities) = cloud.intensities() {
        assert_eq!(intensities.len(), cloud.len(), "an intensity per point");
    }
}

fn check_pose(pose: &Se3) {
    let m = pose.to_matrix();
    assert!(
        m.iter().all(|v| v.is_finite()),
        "a parsed pose is finite: {m}"
    );
    let r = m.fixed_view::<3, 3>(0, 0);
    let off = (r * r.transpose() - nalgebra::Matrix3::identity())
        .abs()
        .max();
    assert!(
        off < 1e-6,
        "a parsed rotation is orthonormal (off by {off})"
    );
}

pub fn kitti_bin_scan(data: &[u8]) {
    if let Ok(cloud) = kitti_bin::parse(source(), data) {
        assert_eq!(cloud.len() * kitti_bin::RECORD_BYTES, data.len());
        check_cloud(&cloud);
    }
}

pub fn pcd_file(data: &[u8]) {
    if let Ok(cloud) = pcd::parse(source(), data) {
        check_cloud(&cloud);
    }
}

pub fn ply_file(data: &[u8]) {
    if let Ok(cloud) = ply::parse(source(), data) {
        check_cloud(&cloud);
    }
}

pub fn poses_file(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(list) = poses::parse_poses(source(), text) {
        assert!(!list.is_empty());
        list.iter().for_each(check_pose);
    }
}

pub fn times_file(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(times) = poses::parse_times(source(), text) {
        assert!(!times.is_empty());
        assert!(times.iter().all(|t| t.is_finite()), "times are finite");
        assert!(
            times.windows(2).all(|w| w[0] <= w[1]),
            "times never decrease"
        );
    }
}

pub fn calib_file(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(pose) = calib::parse_velo_to_cam(source(), text) {
        check_pose(&pose);
    }
}

pub fn config_file(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(settings) = Settings::load_text(Some((source(), text)), [], &[]) {
        assert_eq!(
            settings.validate(),
            Ok(()),
            "loaded settings pass their own check"
        );
    }
}

pub fn predict_request(data: &[u8]) {
    let Ok(request) = pb::PredictRequest::decode(data) else {
        return;
    };
    if let Ok(input) = grpc::covariance::input(request, None) {
        // Non-finite points stay in the cloud: preprocessing counts and drops them.
        check_cloud(&input.scan);
        if let Some(pose) = &input.pose {
            check_pose(pose);
        }
    }
}

pub fn filter_request(data: &[u8]) {
    let Ok(request) = pb::FilterRequest::decode(data) else {
        return;
    };
    if let Ok(input) = grpc::filter::input(request) {
        input.poses.iter().for_each(check_pose);
    }
}
