//! Reads the real data sets under `$SCANCOV_REAL_DATA` (skipped when the variable is unset):
//! the riverside02 sequence (PCD scans, poses, times) and the small_gicp PLY pair.

use std::path::PathBuf;

use scancov::cloud::io::read_cloud;
use scancov::cloud::io::sequence::Sequence;

fn real_data() -> Option<PathBuf> {
    match std::env::var_os("SCANCOV_REAL_DATA") {
        Some(dir) => Some(PathBuf::from(dir)),
        None => {
            eprintln!("SCANCOV_REAL_DATA not set; skipping real-data format test");
            None
        }
    }
}

#[test]
fn riverside02_sequence_opens_with_matching_poses_and_times() {
    let Some(root) = real_data() else { return };
    let seq = Sequence::open(&root.join("riverside02")).unwrap();
    assert_eq!(seq.len(), 281);
    assert_eq!(seq.poses.len(), 281);
    assert_eq!(seq.times.as_ref().map(Vec::len), Some(281));
    assert!(seq.calib.is_none());
    assert!(
        seq.scans
            .windows(2)
            .all(|w| w[0].file_name() < w[1].file_name())
    );
    let first = seq.load_scan(0).unwrap();
    assert_eq!(first.len(), 12999);
    let intensities = first
        .intensities()
        .expect("riverside02 scans carry intensity");
    assert!(intensities.iter().all(|i| i.is_finite()));
    let last = seq.load_scan(280).unwrap();
    assert!(!last.is_empty());
    let travelled = (seq.poses[280].translation - seq.poses[0].translation).norm();
    assert!(
        travelled > 1.0,
        "the trajectory should move; moved {travelled} m"
    );
}

#[test]
fn small_gicp_source_ply_has_points_and_intensities() {
    let Some(root) = real_data() else { return };
    let cloud = read_cloud(&root.join("small_gicp_pair/source.ply")).unwrap();
    assert_eq!(cloud.len(), 69792);
    assert_eq!(cloud.intensities().map(<[f32]>::len), Some(69792));
    let finite = cloud
        .points()
        .iter()
        .filter(|p| p.iter().all(|c| c.is_finite()))
        .count();
    assert!(finite > 69000, "only {finite} finite points");
}
