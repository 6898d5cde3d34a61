//! A sequence directory: scans plus their poses, optional timestamps and optional calibration.
//!
//! ```text
//! root/
//!   velodyne/*.bin          KITTI layout, or else
//!   scans/*.pcd | *.ply     one format per sequence
//!   poses.txt               required, one pose per scan (KITTI 3×4 rows)
//!   times.txt               optional, one timestamp per scan
//!   wheel_speed.txt         optional, one odometer speed (m/s, along the sensor's x) per scan
//!   calib.txt               optional; when present poses.txt holds KITTI camera poses
//! ```
//!
//! Scans are ordered by file name. Files whose names start with `.` and files without a point
//! cloud extension are ignored.

use std::fs;
use std::path::{Path, PathBuf};

use super::calib::{read_velo_to_cam, sensor_poses_from_camera};
use super::poses::{read_poses, read_times, read_wheel_speeds};
use super::{FormatError, read_cloud};
use crate::cloud::PointCloud;
use crate::geometry::Se3;

const CLOUD_EXTENSIONS: [&str; 3] = ["bin", "pcd", "ply"];

/// A sequence opened from disk; scans are loaded on demand with [`Sequence::load_scan`].
#[derive(Debug, Clone)]
pub struct Sequence {
    /// The directory the sequence was opened from.
    pub root: PathBuf,
    /// Scan files, sorted by file name.
    pub scans: Vec<PathBuf>,
    /// `world_from_sensor` of each scan (converted from camera poses when `calib.txt` exists).
    pub poses: Vec<Se3>,
    /// Timestamp of each scan (s), from `times.txt` when present.
    pub times: Option<Vec<f64>>,
    /// `cam_from_velo` from `calib.txt` when present.
    pub calib: Option<Se3>,
    /// The vehicle's odometer speed at each scan (m/s along the sensor's x axis), from
    /// `wheel_speed.txt` when present (the simulator writes one; see
    /// [`crate::sim::WheelOdometer`]).
    pub wheel_speeds: Option<Vec<f64>>,
}

/// Frame period assumed for a sequence without times.txt (s): 10 Hz, as KITTI.
pub const DEFAULT_FRAME_PERIOD: f64 = 0.1;

impl Sequence {
    /// The sequence's times, or [`DEFAULT_FRAME_PERIOD`] frame times when it has none.
    pub fn frame_times(&self) -> Vec<f64> {
        match &self.times {
            Some(t) => t.clone(),
            None => (0..self.len())
                .map(|k| k as f64 * DEFAULT_FRAME_PERIOD)
                .collect(),
        }
    }

    /// Opens `dir`, checking that poses (and times, if any) match the scans one to one.
    pub fn open(dir: &Path) -> Result<Sequence, FormatError> {
        let velodyne = dir.join("velodyne");
        let scans_dir = dir.join("scans");
        let (scan_dir, name, allowed) = if velodyne.is_dir() {
            (velodyne, "velodyne/", &["bin"][..])
        } else if scans_dir.is_dir() {
            (scans_dir, "scans/", &["pcd", "ply"][..])
        } else {
            let r = "no scan directory: expected velodyne/ (KITTI .bin scans) or scans/ (.pcd or \
                     .ply scans)";
            return Err(FormatError::malformed(dir, r));
        };
        let scans = list_scans(&scan_dir, allowed)?;

        let poses_path = dir.join("poses.txt");
        if !poses_path.is_file() {
            let r = "missing: a sequence needs poses.txt with one pose per scan";
            return Err(FormatError::malformed(&poses_path, r));
        }
        let mut poses = read_poses(&poses_path)?;
        let calib_path = dir.join("calib.txt");
        let calib = if calib_path.is_file() {
            Some(read_velo_to_cam(&calib_path)?)
        } else {
            None
        };
        if let Some(cam_from_velo) = &calib {
            poses = sensor_poses_from_camera(&poses, cam_from_velo);
        }
        let times_path = dir.join("times.txt");
        let times = if times_path.is_file() {
            Some(read_times(&times_path)?)
        } else {
            None
        };

        let speeds_path = dir.join("wheel_speed.txt");
        let wheel_speeds = if speeds_path.is_file() {
            Some(read_wheel_speeds(&speeds_path)?)
        } else {
            None
        };

        let counts = [
            Some(("poses.txt", "poses", poses.len())),
            times.as_ref().map(|t| ("times.txt", "times", t.len())),
            wheel_speeds
                .as_ref()
                .map(|v| ("wheel_speed.txt", "speeds", v.len())),
        ];
        for (file, what, count) in counts.into_iter().flatten() {
            if count != scans.len() {
                let r = format!(
                    "{file} has {count} {what} but {name} has {} scans",
                    scans.len()
                );
                return Err(FormatError::malformed(dir, r));
            }
        }
        Ok(Sequence {
            root: dir.to_path_buf(),
            scans,
            poses,
            times,
            calib,
            wheel_speeds,
        })
    }

    /// Number of scans.
    pub fn len(&self) -> usize {
        self.scans.len()
    }

    /// True when the sequence has no scans (never for one made by [`Sequence::open`]).
    pub fn is_empty(&self) -> bool {
        self.scans.is_empty()
    }

    /// Reads scan `index` (in the sensor frame, as stored).
    pub fn load_scan(&self, index: usize) -> Result<PointCloud, FormatError> {
        let path = self.scans.get(index).ok_or_else(|| {
            let r = format!(
                "scan index {index} is out of range: the sequence has {} scans",
                self.len()
            );
            FormatError::malformed(&self.root, r)
        })?;
        read_cloud(path)
    }
}

/// The point cloud files of `dir`, all with one extension from `allowed`, sorted by name.
fn list_scans(dir: &Path, allowed: &[&str]) -> Result<Vec<PathBuf>, FormatError> {
    let io = |e| FormatError::io(dir, e);
    let mut by_ext: Vec<(String, Vec<PathBuf>)> = Vec::new();
    for entry in fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        let hidden = path
            .file_name()
            .and_then(|n| n.to_str())
            .is_none_or(|n| n.starts_with('.'));
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        let Some(ext) = ext.filter(|e| CLOUD_EXTENSIONS.contains(&e.as_str())) else {
            continue;
        };
        if hidden || !path.is_file() {
            continue;
        }
        match by_ext.iter_mut().find(|(e, _)| *e == ext) {
            Some((_, files)) => files.push(path),
            None => by_ext.push((ext, vec![path])),
        }
    }
    let expected: Vec<String> = allowed.iter().map(|e| format!(".{e}")).collect();
    let expected = expected.join(" or ");
    match by_ext.as_mut_slice() {
        [] => Err(FormatError::malformed(
            dir,
            format!("no scans: expected {expected} files"),
        )),
        [(ext, files)] if allowed.contains(&ext.as_str()) => {
            files.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
            Ok(std::mem::take(files))
        }
        [(ext, files)] => {
            let r = format!("holds {} .{ext} files; expected {expected}", files.len());
            Err(FormatError::malformed(dir, r))
        }
        mixed => {
            let kinds: Vec<String> = mixed
                .iter()
                .map(|(e, f)| format!("{} .{e}", f.len()))
                .collect();
            let r = format!(
                "mixes scan formats ({}); use one format per sequence",
                kinds.join(", ")
            );
            Err(FormatError::malformed(dir, r))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::io::{calib, kitti_bin, pcd, ply, poses};
    use nalgebra::{Point3, Vector3};

    fn cloud(k: usize) -> PointCloud {
        let points = (0..=k)
            .map(|i| Point3::new(i as f32, k as f32, 1.0))
            .collect();
        PointCloud::new(points)
    }

    fn trajectory(n: usize) -> Vec<Se3> {
        (0..n)
            .map(|k| Se3::from_translation(Vector3::new(0.0, 0.0, k as f64)))
            .collect()
    }

    fn kitti_dir(scans: usize, poses: usize) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        fs::create_dir(dir.path().join("velodyne")).unwrap();
        for k in 0..scans {
            let path = dir.path().join(format!("velodyne/{k:06}.bin"));
            kitti_bin::write(&path, &cloud(k)).unwrap();
        }
        poses::write_poses(&dir.path().join("poses.txt"), &trajectory(poses)).unwrap();
        dir
    }

    fn malformed_message(result: Result<Sequence, FormatError>) -> String {
        match result {
            Err(e @ FormatError::Malformed { .. }) => e.to_string(),
            other => panic!("expected Malformed, got {other:?}"),
        }
    }

    #[test]
    fn kitti_layout_with_calib_converts_camera_poses_to_sensor_poses() {
        let dir = kitti_dir(3, 3);
        let r = nalgebra::Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0);
        let tr = Se3::from_rotation_translation(&r, &Vector3::new(0.0, -0.08, -0.27)).unwrap();
        calib::write_calib(&dir.path().join("calib.txt"), &tr).unwrap();
        poses::write_times(&dir.path().join("times.txt"), &[0.0, 0.1, 0.2]).unwrap();
        let seq = Sequence::open(dir.path()).unwrap();
        assert_eq!(seq.len(), 3);
        assert_eq!(seq.times.as_deref(), Some(&[0.0, 0.1, 0.2][..]));
        assert!(seq.calib.is_some());
        let forward = seq.poses[2].translation - Vector3::new(2.0, 0.0, 0.0);
        assert!(forward.amax() < 1e-9, "{:?}", seq.poses[2]);
        assert_eq!(seq.load_scan(2).unwrap().len(), 3);
        let msg = seq.load_scan(3).unwrap_err().to_string();
        assert!(msg.contains("scan index 3 is out of range"), "{msg}");
    }

    #[test]
    fn scans_dir_is_sorted_by_name_and_ignores_other_files() {
        let dir = tempfile::tempdir().unwrap();
        let scans = dir.path().join("scans");
        fs::create_dir(&scans).unwrap();
        pcd::write(&scans.join("b.pcd"), &cloud(1), pcd::PcdEncoding::Binary).unwrap();
        pcd::write(&scans.join("a.pcd"), &cloud(0), pcd::PcdEncoding::Ascii).unwrap();
        fs::write(scans.join("README.txt"), "not a scan").unwrap();
        fs::write(scans.join("._a.ply"), "resource fork").unwrap();
        poses::write_poses(&dir.path().join("poses.txt"), &trajectory(2)).unwrap();
        let seq = Sequence::open(dir.path()).unwrap();
        assert_eq!(
            seq.scans
                .iter()
                .map(|p| p.file_name().unwrap())
                .collect::<Vec<_>>(),
            ["a.pcd", "b.pcd"]
        );
        assert_eq!((seq.times.is_none(), seq.calib.is_none()), (true, true));
        assert_eq!(seq.poses, trajectory(2));
        assert_eq!(seq.load_scan(1).unwrap(), cloud(1));
    }

    #[test]
    fn fewer_poses_than_scans_names_both_counts_and_files() {
        let msg = malformed_message(Sequence::open(kitti_dir(3, 2).path()));
        assert!(
            msg.contains("poses.txt has 2 poses but velodyne/ has 3 scans"),
            "{msg}"
        );
        let dir = kitti_dir(3, 3);
        poses::write_times(&dir.path().join("times.txt"), &[0.0; 4]).unwrap();
        let msg = malformed_message(Sequence::open(dir.path()));
        assert!(
            msg.contains("times.txt has 4 times but velodyne/ has 3 scans"),
            "{msg}"
        );
        let dir = kitti_dir(3, 3);
        poses::write_wheel_speeds(&dir.path().join("wheel_speed.txt"), &[9.5, 10.0]).unwrap();
        let msg = malformed_message(Sequence::open(dir.path()));
        assert!(
            msg.contains("wheel_speed.txt has 2 speeds but velodyne/ has 3 scans"),
            "{msg}"
        );
        fs::write(dir.path().join("wheel_speed.txt"), "9.5\nNaN\n10\n").unwrap();
        let msg = malformed_message(Sequence::open(dir.path()));
        assert!(msg.contains("line 2: 'NaN' is not finite"), "{msg}");
        poses::write_wheel_speeds(&dir.path().join("wheel_speed.txt"), &[9.5, -1.0, 10.0]).unwrap();
        let seq = Sequence::open(dir.path()).unwrap();
        assert_eq!(seq.wheel_speeds, Some(vec![9.5, -1.0, 10.0]));
    }

    #[test]
    fn missing_parts_and_mixed_or_empty_scan_dirs_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        assert!(malformed_message(Sequence::open(dir.path())).contains("expected velodyne/"));
        fs::create_dir(dir.path().join("scans")).unwrap();
        assert!(
            malformed_message(Sequence::open(dir.path()))
                .contains("no scans: expected .pcd or .ply")
        );
        let scans = dir.path().join("scans");
        pcd::write(&scans.join("0.pcd"), &cloud(0), pcd::PcdEncoding::Binary).unwrap();
        assert!(malformed_message(Sequence::open(dir.path())).contains("poses.txt: missing"));
        ply::write(&scans.join("1.ply"), &cloud(1), ply::PlyEncoding::Ascii).unwrap();
        poses::write_poses(&dir.path().join("poses.txt"), &trajectory(2)).unwrap();
        let msg = malformed_message(Sequence::open(dir.path()));
        assert!(
            msg.contains("mixes scan formats") && msg.contains("1 .ply"),
            "{msg}"
        );
        let kitti = kitti_dir(1, 1);
        fs::write(kitti.path().join("poses.txt"), "garbage\n").unwrap();
        assert!(malformed_message(Sequence::open(kitti.path())).contains("line 1"));
    }
}
