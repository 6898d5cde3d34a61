//! KITTI trajectory text files: `poses.txt` (one row-major 3×4 `[R | t]` per line, the pose of
//! scan i), `times.txt` (one timestamp in seconds per line) and `wheel_speed.txt` (one
//! odometer speed in m/s per line).
//!
//! Blank lines are allowed only at the end. Numbers are written in Rust's shortest round-trip
//! form, so that writing and reading back gives the same `f64`s.

use std::fmt::Write as _;
use std::fs;
use std::path::Path;

use nalgebra::Matrix4;

use super::FormatError;
use crate::geometry::Se3;

/// Reads `poses.txt`: 12 numbers per line, the rows of `[R | t]` (rotation re-orthonormalised).
pub fn read_poses(path: &Path) -> Result<Vec<Se3>, FormatError> {
    parse_poses(path, &read_text(path)?)
}

/// [`read_poses`] of text in memory; `path` only names the source in errors.
pub fn parse_poses(path: &Path, text: &str) -> Result<Vec<Se3>, FormatError> {
    let mut poses = Vec::new();
    for (line_no, line) in data_lines(path, text)? {
        let v = numbers(path, line_no, line, 12)?;
        poses.push(se3_from_row_major(path, line_no, &v)?);
    }
    if poses.is_empty() {
        return Err(FormatError::malformed(path, "no poses (empty file)"));
    }
    Ok(poses)
}

/// Writes one pose per line as the 12 numbers of `[R | t]`, row-major.
pub fn write_poses(path: &Path, poses: &[Se3]) -> Result<(), FormatError> {
    let mut text = String::new();
    for pose in poses {
        text.push_str(&row_major_3x4(pose, |v| format!("{v}")));
        text.push('\n');
    }
    fs::write(path, text).map_err(|e| FormatError::io(path, e))
}

/// Reads `times.txt`: one finite timestamp per line, non-decreasing.
pub fn read_times(path: &Path) -> Result<Vec<f64>, FormatError> {
    parse_times(path, &read_text(path)?)
}

/// [`read_times`] of text in memory; `path` only names the source in errors.
pub fn parse_times(path: &Path, text: &str) -> Result<Vec<f64>, FormatError> {
    let mut times: Vec<f64> = Vec::new();
    for (line_no, line) in data_lines(path, text)? {
        for t in numbers(path, line_no, line, 1)? {
            if let Some(&prev) = times.last().filter(|&&prev| t < prev) {
                let r =
                    format!("line {line_no}: time {t} is earlier than the previous line's {prev}");
                return Err(FormatError::malformed(path, r));
            }
            times.push(t);
        }
    }
    if times.is_empty() {
        return Err(FormatError::malformed(path, "no timestamps (empty file)"));
    }
    Ok(times)
}

/// Writes one timestamp per line.
pub fn write_times(path: &Path, times: &[f64]) -> Result<(), FormatError> {
    let mut text = String::new();
    for t in times {
        let _ = writeln!(text, "{t}");
    }
    fs::write(path, text).map_err(|e| FormatError::io(path, e))
}

/// Largest |speed| `wheel_speed.txt` may hold (m/s): 100 m/s is 360 km/h, beyond any road
/// vehicle; a larger value is a unit mix-up (km/h, mm/s) or corruption.
pub const MAX_WHEEL_SPEED: f64 = 100.0;

/// Reads `wheel_speed.txt`: one finite speed (m/s) per line, |v| ≤ [`MAX_WHEEL_SPEED`]; the
/// vehicle's odometer reading at the scan of the same line, along the sensor's x axis
/// (negative when reversing).
pub fn read_wheel_speeds(path: &Path) -> Result<Vec<f64>, FormatError> {
    parse_wheel_speeds(path, &read_text(path)?)
}

/// [`read_wheel_speeds`] of text in memory; `path` only names the source in errors.
pub fn parse_wheel_speeds(path: &Path, text: &str) -> Result<Vec<f64>, FormatError> {
    let mut speeds = Vec::new();
    for (line_no, line) in data_lines(path, text)? {
        for v in numbers(path, line_no, line, 1)? {
            if v.abs() > MAX_WHEEL_SPEED {
                let r = format!(
                    "line {line_no}: speed {v} m/s is beyond ±{MAX_WHEEL_SPEED} m/s \
                     (speeds are in m/s)"
                );
                return Err(FormatError::malformed(path, r));
            }
            speeds.push(v);
        }
    }
    if speeds.is_empty() {
        return Err(FormatError::malformed(path, "no speeds (empty file)"));
    }
    Ok(speeds)
}

/// Writes one speed (m/s) per line, round-trip exact.
pub fn write_wheel_speeds(path: &Path, speeds: &[f64]) -> Result<(), FormatError> {
    write_times(path, speeds)
}

/// The whole file as UTF-8 text.
pub(super) fn read_text(path: &Path) -> Result<String, FormatError> {
    let bytes = fs::read(path).map_err(|e| FormatError::io(path, e))?;
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        FormatError::malformed(path, format!("not UTF-8 text (bad byte at offset {at})"))
    })
}

/// `(1-based line number, trimmed line)` of every line up to the last non-blank one; a blank
/// line before that is an error.
fn data_lines<'a>(path: &Path, text: &'a str) -> Result<Vec<(usize, &'a str)>, FormatError> {
    let lines: Vec<(usize, &str)> = (1..).zip(text.lines().map(str::trim)).collect();
    let end = lines
        .iter()
        .rposition(|(_, l)| !l.is_empty())
        .map_or(0, |i| i + 1);
    let lines = lines.get(..end).unwrap_or_default();
    if let Some((no, _)) = lines.iter().find(|(_, l)| l.is_empty()) {
        let r = format!("line {no} is blank but more lines follow");
        return Err(FormatError::malformed(path, r));
    }
    Ok(lines.to_vec())
}

/// Exactly `count` finite whitespace-separated numbers from one line.
pub(super) fn numbers(
    path: &Path,
    line_no: usize,
    line: &str,
    count: usize,
) -> Result<Vec<f64>, FormatError> {
    let bad = |r: String| FormatError::malformed(path, format!("line {line_no}: {r}"));
    let tokens: Vec<&str> = line.split_whitespace().collect();
    if tokens.len() != count {
        return Err(bad(format!(
            "expected {count} numbers, found {}",
            tokens.len()
        )));
    }
    tokens
        .iter()
        .map(|t| match t.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(bad(format!("'{t}' is not finite"))),
            Err(_) => Err(bad(format!("'{t}' is not a number"))),
        })
        .collect()
}

/// A rigid transform from the 12 row-major numbers of `[R | t]`.
pub(super) fn se3_from_row_major(
    path: &Path,
    line_no: usize,
    v: &[f64],
) -> Result<Se3, FormatError> {
    let bad = |r: String| FormatError::malformed(path, format!("line {line_no}: {r}"));
    let [r00, r01, r02, t0, r10, r11, r12, t1, r20, r21, r22, t2] = v[..] else {
        return Err(bad(format!("expected 12 numbers, found {}", v.len())));
    };
    #[rustfmt::skip]
    let m = Matrix4::new(
        r00, r01, r02, t0,
        r10, r11, r12, t1,
        r20, r21, r22, t2,
        0.0, 0.0, 0.0, 1.0,
    );
    Se3::from_matrix(&m).map_err(|e| bad(format!("not a rigid transform: {e}")))
}

/// The 12 numbers of `[R | t]`, row-major, space-separated, each formatted by `fmt`.
pub(super) fn row_major_3x4(pose: &Se3, fmt: impl Fn(f64) -> String) -> String {
    let m = pose.to_matrix();
    let values: Vec<String> = (0..3)
        .flat_map(|r| (0..4).map(move |c| (r, c)))
        .map(|(r, c)| fmt(m[(r, c)]))
        .collect();
    values.join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Tangent;
    use nalgebra::Vector3;

    fn write_text(name: &str, text: &str) -> (tempfile::TempDir, std::path::PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(name);
        fs::write(&path, text).unwrap();
        (dir, path)
    }

    fn malformed_message(result: Result<impl std::fmt::Debug, FormatError>) -> String {
        match result {
            Err(e @ FormatError::Malformed { .. }) => e.to_string(),
            other => panic!("expected Malformed, got {other:?}"),
        }
    }

    #[test]
    fn poses_round_trip_exactly_enough() {
        let poses: Vec<Se3> = (0..5)
            .map(|k| {
                let k = k as f64;
                Se3::exp(&Tangent::new(
                    k,
                    -0.5 * k,
                    1e-3,
                    0.1 * k,
                    -0.2,
                    3.0 - k * 0.3,
                ))
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("poses.txt");
        write_poses(&path, &poses).unwrap();
        let back = read_poses(&path).unwrap();
        assert_eq!(back.len(), poses.len());
        for (a, b) in back.iter().zip(&poses) {
            assert!((a.to_matrix() - b.to_matrix()).amax() < 1e-9);
        }
    }

    #[test]
    fn kitti_rounded_poses_and_trailing_blank_lines_are_accepted() {
        let text = "1 -0.00027712 -0.000361418 -0.00824249 0.000277152 1 8.90307e-05 -0.0142656 \
                    0.000361394 -8.91309e-05 1 -0.0215974\n1 0 0 0 0 1 0 0 0 0 1 5\n\n  \n";
        let (_dir, path) = write_text("poses.txt", text);
        let poses = read_poses(&path).unwrap();
        assert_eq!(poses.len(), 2);
        assert_eq!(poses[1].translation, Vector3::new(0.0, 0.0, 5.0));
    }

    #[test]
    fn bad_pose_lines_name_the_line() {
        let cases = [
            (
                "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n",
                "line 2: expected 12",
            ),
            ("1 0 0 0 0 1 0 0 0 0 1 x\n", "line 1: 'x' is not a number"),
            ("1 0 0 0 0 1 0 0 0 0 1 nan\n", "line 1: 'nan' is not finite"),
            ("1 0 0 0\n\n1 0 0 0 0 1 0 0 0 0 1 0\n", "line 2 is blank"),
            (
                "1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 1 0 0 0 0 1 0\n",
                "line 2: not a rigid",
            ),
            ("-1 0 0 0 0 1 0 0 0 0 1 0\n", "line 1: not a rigid"),
            ("", "no poses"),
            ("\u{1F600} garbage", "line 1: expected 12"),
        ];
        for (text, expected) in cases {
            let (_dir, path) = write_text("poses.txt", text);
            let msg = malformed_message(read_poses(&path));
            assert!(msg.contains(expected) && msg.contains("poses.txt"), "{msg}");
        }
        let (_dir, path) = write_text("poses.txt", "");
        fs::write(&path, [0xFFu8, 0xFE, 0x00]).unwrap();
        assert!(malformed_message(read_poses(&path)).contains("not UTF-8"));
    }

    #[test]
    fn times_round_trip_and_allow_equal_stamps() {
        let times = [
            1565943695.2280283,
            1565943701.1278062,
            1565943701.1278062,
            2e9,
        ];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("times.txt");
        write_times(&path, &times).unwrap();
        assert_eq!(read_times(&path).unwrap(), times);
    }

    #[test]
    fn non_monotonic_or_bad_times_name_the_line() {
        let cases = [
            (
                "0.0\n0.1\n0.05\n",
                "line 3: time 0.05 is earlier than the previous line's 0.1",
            ),
            ("0.0\ninf\n", "line 2: 'inf' is not finite"),
            ("0.0 1.0\n", "line 1: expected 1 numbers, found 2"),
            ("\n\n", "no timestamps"),
        ];
        for (text, expected) in cases {
            let (_dir, path) = write_text("times.txt", text);
            let msg = malformed_message(read_times(&path));
            assert!(msg.contains(expected), "{msg}");
        }
    }
}
