//! Readers and writers for the formats users hand us: KITTI velodyne `.bin`, PCD v0.7, PLY,
//! KITTI `poses.txt` / `calib.txt` / `times.txt`, and whole sequence directories.
//!
//! Every error names the file and what is wrong with it; malformed input never panics.

use std::path::{Path, PathBuf};

pub mod calib;
pub mod kitti_bin;
mod lzf;
pub mod pcd;
pub mod ply;
pub mod pointcloud2;
pub mod poses;
mod record;
pub mod sequence;
pub mod transform;

use super::PointCloud;

/// A file could not be read or written, or its content is not what the format requires.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    #[error("{}: {error}", path.display())]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{}: {reason}", path.display())]
    Malformed { path: PathBuf, reason: String },
    #[error("{}: unsupported: {what}", path.display())]
    Unsupported { path: PathBuf, what: String },
}

impl FormatError {
    pub fn io(path: &Path, error: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            error,
        }
    }

    pub fn malformed(path: &Path, reason: impl Into<String>) -> Self {
        Self::Malformed {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }

    pub fn unsupported(path: &Path, what: impl Into<String>) -> Self {
        Self::Unsupported {
            path: path.to_path_buf(),
            what: what.into(),
        }
    }
}

/// Reads a point cloud, choosing the format by extension (`.bin`, `.pcd`, `.ply`).
pub fn read_cloud(path: &Path) -> Result<PointCloud, FormatError> {
    match extension(path).as_deref() {
        Some("bin") => kitti_bin::read(path),
        Some("pcd") => pcd::read(path),
        Some("ply") => ply::read(path),
        _ => Err(FormatError::unsupported(
            path,
            "point cloud extension (expected .bin, .pcd or .ply)",
        )),
    }
}

/// Writes a point cloud, choosing the format by extension (`.bin`, `.pcd` binary, `.ply` binary).
pub fn write_cloud(path: &Path, cloud: &PointCloud) -> Result<(), FormatError> {
    match extension(path).as_deref() {
        Some("bin") => kitti_bin::write(path, cloud),
        Some("pcd") => pcd::write(path, cloud, pcd::PcdEncoding::Binary),
        Some("ply") => ply::write(path, cloud, ply::PlyEncoding::BinaryLittleEndian),
        _ => Err(FormatError::unsupported(
            path,
            "point cloud extension (expected .bin, .pcd or .ply)",
        )),
    }
}

fn extension(path: &Path) -> Option<String> {
    path.extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
}
