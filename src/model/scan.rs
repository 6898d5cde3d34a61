//! Scans as clients send them: packed little-endian float32, `stride` floats per point with x, y,
//! z first (3 = xyz, 4 = xyzi as in a KITTI `.bin`, more for other layouts). The 4th float, when
//! present, is kept as intensity; the rest is ignored.

use nalgebra::Point3;

use crate::cloud::PointCloud;

/// Decodes `bytes` as points of `stride` ≥ 3 floats. Errors say what is wrong with the layout;
/// values are not checked here (non-finite points are dropped, and counted, by preprocessing).
pub fn decode(bytes: &[u8], stride: usize) -> Result<PointCloud, String> {
    if stride < 3 {
        return Err(format!(
            "a point needs at least 3 floats (x, y, z), the stride is {stride}"
        ));
    }
    let point_bytes = 4 * stride;
    if bytes.is_empty() {
        return Err("the scan is empty (0 bytes)".into());
    }
    if !bytes.len().is_multiple_of(point_bytes) {
        return Err(format!(
            "the scan has {} bytes, not a multiple of the point size {point_bytes} bytes \
             ({stride} little-endian float32 per point)",
            bytes.len()
        ));
    }
    let f = |c: &[u8], i: usize| f32::from_le_bytes(c[4 * i..4 * i + 4].try_into().expect("4"));
    let chunks = bytes.chunks_exact(point_bytes);
    let points = chunks
        .clone()
        .map(|c| Point3::new(f(c, 0), f(c, 1), f(c, 2)))
        .collect();
    let cloud = PointCloud::new(points);
    if stride >= 4 {
        let intensity = chunks.map(|c| f(c, 3)).collect();
        return cloud
            .with_intensities(intensity)
            .map_err(|e| format!("intensity: {e}"));
    }
    Ok(cloud)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pack(values: &[f32]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    #[test]
    fn decodes_xyz_xyzi_and_wider_strides() {
        let c = decode(&pack(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), 3).unwrap();
        assert_eq!(c.len(), 2);
        assert_eq!(c.points()[1], Point3::new(4.0, 5.0, 6.0));
        let c = decode(&pack(&[1.0, 2.0, 3.0, 0.5, 4.0, 5.0, 6.0, 0.25]), 4).unwrap();
        assert_eq!(c.points()[1], Point3::new(4.0, 5.0, 6.0));
        assert_eq!(c.intensities().unwrap(), &[0.5, 0.25]);
        let c = decode(&pack(&[1.0, 2.0, 3.0, 9.0, 9.0, 9.0]), 6).unwrap();
        assert_eq!(c.len(), 1);
        assert_eq!(c.points()[0], Point3::new(1.0, 2.0, 3.0));
    }

    #[test]
    fn layout_errors_say_what_is_wrong() {
        let e = decode(&pack(&[1.0; 5]), 4).unwrap_err();
        assert!(e.contains("20 bytes") && e.contains("16 bytes"), "{e}");
        assert!(decode(&[], 3).unwrap_err().contains("empty"));
        assert!(
            decode(&pack(&[1.0; 4]), 2)
                .unwrap_err()
                .contains("at least 3")
        );
    }
}
