//! KITTI odometry `calib.txt`: lines `KEY: v1 v2 ...`. `P0:`..`P3:` are camera projection
//! matrices (unused here); `Tr:` (or `Tr_velo_to_cam:`) is `cam_from_velo`, a row-major 3×4.
//!
//! KITTI `poses.txt` holds camera poses `T_cam,i = cam0_from_cam_i`; the LiDAR poses in the
//! frame of the first LiDAR pose are `T_velo,i = Tr⁻¹ · T_cam,i · Tr` with `Tr = cam_from_velo`
//! (DESIGN).

use std::fmt::Write as _;
use std::fs;
use std::path::Path;

use super::FormatError;
use super::poses::{numbers, read_text, row_major_3x4, se3_from_row_major};
use crate::geometry::Se3;

/// Keys accepted for the LiDAR-to-camera transform.
const TR_KEYS: [&str; 2] = ["Tr", "Tr_velo_to_cam"];

/// Projection matrices of KITTI odometry sequence 00, written by [`write_calib`].
const KITTI_P: [(&str, &str); 4] = [
    (
        "P0",
        "7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 0.000000000000e+00 \
         0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 \
         0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00",
    ),
    (
        "P1",
        "7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 -3.861448000000e+02 \
         0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 \
         0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00",
    ),
    (
        "P2",
        "7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 4.538225000000e+01 \
         0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 -1.130887000000e-01 \
         0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 3.779761000000e-03",
    ),
    (
        "P3",
        "7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 -3.372877000000e+02 \
         0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 2.369057000000e+00 \
         0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 4.915215000000e-03",
    ),
];

/// Reads `cam_from_velo` from the `Tr:` (or `Tr_velo_to_cam:`) line of a `calib.txt`.
pub fn read_velo_to_cam(path: &Path) -> Result<Se3, FormatError> {
    parse_velo_to_cam(path, &read_text(path)?)
}

/// [`read_velo_to_cam`] of text in memory; `path` only names the source in errors.
pub fn parse_velo_to_cam(path: &Path, text: &str) -> Result<Se3, FormatError> {
    let mut keys = Vec::new();
    let mut found: Option<(usize, Se3)> = None;
    for (line_no, line) in (1..).zip(text.lines().map(str::trim)) {
        if line.is_empty() {
            continue;
        }
        let Some((key, values)) = line.split_once(':') else {
            let r = format!("line {line_no}: expected 'KEY: values'");
            return Err(FormatError::malformed(path, r));
        };
        let key = key.trim();
        keys.push(key);
        if !TR_KEYS.contains(&key) {
            continue;
        }
        if let Some((first, _)) = found {
            let r = format!("line {line_no}: a second {key} line (the first is line {first})");
            return Err(FormatError::malformed(path, r));
        }
        let v = numbers(path, line_no, values, 12)?;
        found = Some((line_no, se3_from_row_major(path, line_no, &v)?));
    }
    found.map(|(_, tr)| tr).ok_or_else(|| {
        let shown: Vec<&str> = keys.into_iter().take(12).collect();
        let r = format!(
            "no 'Tr:' (or 'Tr_velo_to_cam:') line; keys found: [{}]",
            shown.join(", ")
        );
        FormatError::malformed(path, r)
    })
}

/// Writes a KITTI-style `calib.txt`: fixed `P0:`..`P3:` (sequence 00) and `Tr:` = `cam_from_velo`.
pub fn write_calib(path: &Path, cam_from_velo: &Se3) -> Result<(), FormatError> {
    let mut text = String::new();
    for (key, values) in KITTI_P {
        let _ = writeln!(text, "{key}: {values}");
    }
    let tr = row_major_3x4(cam_from_velo, |v| format!("{v:e}"));
    let _ = writeln!(text, "Tr: {tr}");
    fs::write(path, text).map_err(|e| FormatError::io(path, e))
}

/// LiDAR poses from KITTI camera poses: `T_velo = Tr⁻¹ · T_cam · Tr`, `Tr = cam_from_velo`.
pub fn sensor_poses_from_camera(cam_poses: &[Se3], cam_from_velo: &Se3) -> Vec<Se3> {
    let velo_from_cam = cam_from_velo.inverse();
    cam_poses
        .iter()
        .map(|t_cam| velo_from_cam * *t_cam * *cam_from_velo)
        .collect()
}

/// The inverse of [`sensor_poses_from_camera`]: `T_cam = Tr · T_velo · Tr⁻¹`.
pub fn camera_poses_from_sensor(sensor_poses: &[Se3], cam_from_velo: &Se3) -> Vec<Se3> {
    let velo_from_cam = cam_from_velo.inverse();
    sensor_poses
        .iter()
        .map(|t_velo| *cam_from_velo * *t_velo * velo_from_cam)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Rotation3, Vector3};

    const KITTI00_TR: &str = "Tr: 4.276802385584e-04 -9.999672484946e-01 -8.084491683471e-03 \
        -1.198459927713e-02 -7.210626507497e-03 8.081198471645e-03 -9.999413164504e-01 \
        -5.403984729748e-02 9.999738645903e-01 4.859485810390e-04 -7.206933692422e-03 \
        -2.921968648686e-01";

    /// Velodyne x (forward) = camera z, velodyne y (left) = camera −x, velodyne z (up) = −y.
    fn axis_swap_tr() -> Se3 {
        let r = Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0);
        Se3::from_rotation_translation(&r, &Vector3::new(0.1, -0.08, -0.27)).unwrap()
    }

    fn close(a: &Se3, b: &Se3) -> bool {
        (a.to_matrix() - b.to_matrix()).amax() < 1e-12
    }

    #[test]
    fn camera_motion_maps_to_lidar_axes_and_back() {
        let tr = axis_swap_tr();
        let theta = 0.3;
        let cam = [
            Se3::identity(),
            Se3::from_translation(Vector3::new(0.0, 0.0, 1.0)),
            Se3::new(
                Rotation3::from_axis_angle(&Vector3::y_axis(), theta),
                Vector3::zeros(),
            ),
        ];
        let velo = sensor_poses_from_camera(&cam, &tr);
        assert!(close(&velo[0], &Se3::identity()));
        assert!(close(
            &velo[1],
            &Se3::from_translation(Vector3::new(1.0, 0.0, 0.0))
        ));
        let yaw_right = Rotation3::from_axis_angle(&-Vector3::z_axis(), theta);
        assert!((velo[2].rotation.matrix() - yaw_right.matrix()).amax() < 1e-12);
        let back = camera_poses_from_sensor(&velo, &tr);
        assert!(back.iter().zip(&cam).all(|(a, b)| close(a, b)));
    }

    #[test]
    fn calib_round_trip_and_kitti_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("calib.txt");
        write_calib(&path, &axis_swap_tr()).unwrap();
        let text = fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("P0: 7.188560000000e+02") && text.contains("\nP3: "));
        assert!(close(&read_velo_to_cam(&path).unwrap(), &axis_swap_tr()));

        let kitti = format!("P0: 1 0 0 0 0 1 0 0 0 0 1 0\n{KITTI00_TR}\n");
        for text in [kitti.clone(), kitti.replace("Tr:", "Tr_velo_to_cam:")] {
            fs::write(&path, text).unwrap();
            let tr = read_velo_to_cam(&path).unwrap();
            assert!((tr.translation.z + 0.2921968648686).abs() < 1e-12);
            assert!((tr.rotation.matrix()[(2, 0)] - 0.99997386).abs() < 1e-6);
        }
    }

    #[test]
    fn missing_duplicate_or_bad_tr_is_malformed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("calib.txt");
        let ok_tr = "Tr: 1 0 0 0 0 1 0 0 0 0 1 0";
        let cases = [
            ("P0: 1 2 3\nP1: 4 5 6\n".to_owned(), "keys found: [P0, P1]"),
            (String::new(), "no 'Tr:'"),
            (
                format!("{ok_tr}\n{ok_tr}\n"),
                "line 2: a second Tr line (the first is line 1)",
            ),
            (
                "Tr: 1 0 0 0 0 1 0 0 0 0 1\n".to_owned(),
                "line 1: expected 12 numbers",
            ),
            (
                "Tr: 2 0 0 0 0 1 0 0 0 0 1 0\n".to_owned(),
                "line 1: not a rigid transform",
            ),
            ("P0 1 2 3\n".to_owned(), "line 1: expected 'KEY: values'"),
        ];
        for (text, expected) in cases {
            fs::write(&path, text).unwrap();
            let err = read_velo_to_cam(&path).unwrap_err();
            let msg = err.to_string();
            assert!(matches!(err, FormatError::Malformed { .. }), "{msg}");
            assert!(msg.contains(expected) && msg.contains("calib.txt"), "{msg}");
        }
        fs::write(&path, [0x80u8, 0x81, 0x00, 0xFF]).unwrap();
        assert!(read_velo_to_cam(&path).is_err());
    }
}
