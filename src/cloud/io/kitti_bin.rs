//! KITTI velodyne `.bin` scans: a flat array of little-endian `f32` records `x y z intensity`
//! (16 bytes each), no header.
//!
//! Non-finite points are kept as stored; filtering them is the caller's business
//! ([`PointCloud::finite_only`]). An empty file is a valid cloud with zero points.

use std::fs;
use std::io::{BufWriter, Write};
use std::path::Path;

use nalgebra::Point3;

use super::FormatError;
use crate::cloud::PointCloud;

/// Bytes per point record: four little-endian `f32`.
pub const RECORD_BYTES: usize = 16;

/// Reads a `.bin` scan; the cloud always carries intensities.
pub fn read(path: &Path) -> Result<PointCloud, FormatError> {
    let bytes = fs::read(path).map_err(|e| FormatError::io(path, e))?;
    parse(path, &bytes)
}

/// Parses the content of a `.bin` scan held in memory; `path_for_errors` only names the
/// source in error messages.
pub fn parse(path_for_errors: &Path, bytes: &[u8]) -> Result<PointCloud, FormatError> {
    if !bytes.len().is_multiple_of(RECORD_BYTES) {
        return Err(FormatError::malformed(
            path_for_errors,
            format!(
                "size {} bytes is not a multiple of the {RECORD_BYTES}-byte x y z intensity \
                 record ({} trailing bytes; truncated file?)",
                bytes.len(),
                bytes.len() % RECORD_BYTES
            ),
        ));
    }
    let n = bytes.len() / RECORD_BYTES;
    let mut points = Vec::with_capacity(n);
    let mut intensities = Vec::with_capacity(n);
    for record in bytes.chunks_exact(RECORD_BYTES) {
        let f =
            |k: usize| f32::from_le_bytes([record[k], record[k + 1], record[k + 2], record[k + 3]]);
        points.push(Point3::new(f(0), f(4), f(8)));
        intensities.push(f(12));
    }
    PointCloud::new(points)
        .with_intensities(intensities)
        .map_err(|e| FormatError::malformed(path_for_errors, e.to_string()))
}

/// Writes a `.bin` scan; intensity is written as 0 when the cloud has none. Normals are dropped.
pub fn write(path: &Path, cloud: &PointCloud) -> Result<(), FormatError> {
    let file = fs::File::create(path).map_err(|e| FormatError::io(path, e))?;
    let mut out = BufWriter::new(file);
    let intensities = cloud.intensities();
    for (i, p) in cloud.points().iter().enumerate() {
        let intensity = intensities.and_then(|v| v.get(i)).copied().unwrap_or(0.0);
        for value in [p.x, p.y, p.z, intensity] {
            out.write_all(&value.to_le_bytes())
                .map_err(|e| FormatError::io(path, e))?;
        }
    }
    out.flush().map_err(|e| FormatError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> PointCloud {
        PointCloud::new(vec![
            Point3::new(1.0, -2.5, 3.25),
            Point3::new(f32::NAN, 0.0, f32::INFINITY),
            Point3::new(1e-7, 4e6, -0.0),
        ])
        .with_intensities(vec![0.5, 1.0, 255.0])
        .unwrap()
    }

    #[test]
    fn round_trip_keeps_points_intensities_and_non_finite_values() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("000000.bin");
        let cloud = sample();
        write(&path, &cloud).unwrap();
        assert_eq!(fs::metadata(&path).unwrap().len(), 48);
        let back = read(&path).unwrap();
        assert_eq!(back.len(), 3);
        assert_eq!(back.intensities(), cloud.intensities());
        for (a, b) in back.points().iter().zip(cloud.points()) {
            for k in 0..3 {
                assert_eq!(a[k].to_bits(), b[k].to_bits());
            }
        }
    }

    #[test]
    fn missing_intensity_is_written_as_zero() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.bin");
        write(&path, &PointCloud::new(vec![Point3::new(1.0, 2.0, 3.0)])).unwrap();
        let back = read(&path).unwrap();
        assert_eq!(back.points(), &[Point3::new(1.0, 2.0, 3.0)]);
        assert_eq!(back.intensities(), Some(&[0.0][..]));
    }

    #[test]
    fn truncated_file_is_malformed_and_names_size_and_path() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cut.bin");
        fs::write(&path, [0u8; 37]).unwrap();
        let err = read(&path).unwrap_err();
        assert!(matches!(err, FormatError::Malformed { .. }), "{err}");
        let msg = err.to_string();
        assert!(msg.contains("37 bytes") && msg.contains("cut.bin"), "{msg}");
    }

    #[test]
    fn empty_buffer_is_an_empty_cloud_and_garbage_never_panics() {
        assert!(parse(Path::new("x.bin"), &[]).unwrap().is_empty());
        for len in [1usize, 15, 17, 33] {
            assert!(parse(Path::new("x.bin"), &vec![0xAB; len]).is_err());
        }
        let ok = parse(Path::new("x.bin"), &[0xFF; 32]).unwrap();
        assert_eq!(ok.len(), 2);
    }

    #[test]
    fn missing_file_is_an_io_error_naming_it() {
        let err = read(Path::new("/nonexistent/dir/scan.bin")).unwrap_err();
        assert!(matches!(err, FormatError::Io { .. }));
        assert!(err.to_string().contains("scan.bin"));
    }
}
