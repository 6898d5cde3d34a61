//! Trajectories for evaluation, and their loaders (KITTI poses, TUM), kept **as read**.
//!
//! evo uses the matrices of a KITTI file exactly as printed; their rotation blocks are
//! orthonormal only to the printed digits (KITTI 00's ORB-SLAM file: ‖RᵀR − I‖ up to 8e-7). The
//! shared reader `cloud::io::poses::read_poses` re-orthonormalises them, which moves evo's
//! statistics by up to 5e-5 relative (RPE min) — so this loader keeps the raw block in the
//! [`Se3`] (`Rotation3::from_matrix_unchecked`), after checking it is within
//! [`ROTATION_TOLERANCE`](crate::geometry::se3::ROTATION_TOLERANCE) of a rotation. The metrics only compose, invert as `[Rᵀ, −Rᵀt]` and
//! take angles, exactly as evo does with its matrices.

use std::fs;
use std::path::Path;

use nalgebra::{Matrix3, Rotation3, Vector3};

use super::EvalError;
use crate::cloud::io::FormatError;
use crate::geometry::Se3;

/// evo's default `--t_max_diff` for associating timestamps (s).
pub const DEFAULT_MAX_TIME_DIFF: f64 = 0.01;

/// Trajectory file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrajectoryFormat {
    /// One pose per line: the 12 numbers of `[R | t]`, row-major (KITTI odometry poses).
    Kitti,
    /// One pose per line: `t x y z qx qy qz qw` (TUM RGB-D); `#` starts a comment line.
    Tum,
}

/// A sequence of `world_from_sensor` poses, with timestamps (s) when the format has them.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub poses: Vec<Se3>,
    pub times: Option<Vec<f64>>,
}

impl Trajectory {
    pub fn new(poses: Vec<Se3>) -> Self {
        Self { poses, times: None }
    }

    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Reads a trajectory file. Every error names the file and, for bad content, the line.
    /// Blank lines are skipped in both formats, `#` comment lines in TUM.
    pub fn read(path: &Path, format: TrajectoryFormat) -> Result<Self, FormatError> {
        let bytes = fs::read(path).map_err(|e| FormatError::io(path, e))?;
        let text = String::from_utf8(bytes).map_err(|e| {
            let at = e.utf8_error().valid_up_to();
            FormatError::malformed(path, format!("not UTF-8 text (bad byte at offset {at})"))
        })?;
        let mut poses = Vec::new();
        let mut times = Vec::new();
        for (line_no, line) in (1..).zip(text.lines()) {
            let line = line.trim();
            if line.is_empty() || (format == TrajectoryFormat::Tum && line.starts_with('#')) {
                continue;
            }
            let bad = |r: String| FormatError::malformed(path, format!("line {line_no}: {r}"));
            match format {
                TrajectoryFormat::Kitti => {
                    let v = numbers(line, 12).map_err(bad)?;
                    #[rustfmt::skip]
                    let r = Matrix3::new(
                        v[0], v[1], v[2],
                        v[4], v[5], v[6],
                        v[8], v[9], v[10],
                    );
                    let t = Vector3::new(v[3], v[7], v[11]);
                    poses.push(raw_pose(&r, &t).map_err(bad)?);
                }
                TrajectoryFormat::Tum => {
                    let v = numbers(line, 8).map_err(bad)?;
                    let r = quaternion_matrix(v[7], v[4], v[5], v[6]).map_err(bad)?;
                    poses.push(raw_pose(&r, &Vector3::new(v[1], v[2], v[3])).map_err(bad)?);
                    times.push(v[0]);
                }
            }
        }
        if poses.is_empty() {
            return Err(FormatError::malformed(path, "no poses (empty file)"));
        }
        Ok(Self {
            poses,
            times: (format == TrajectoryFormat::Tum).then_some(times),
        })
    }
}

/// Exactly `count` finite whitespace-separated numbers.
fn numbers(line: &str, count: usize) -> Result<Vec<f64>, String> {
    let tokens: Vec<&str> = line.split_whitespace().collect();
    if tokens.len() != count {
        return Err(format!("expected {count} numbers, found {}", tokens.len()));
    }
    tokens
        .iter()
        .map(|t| match t.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(format!("'{t}' is not finite")),
            Err(_) => Err(format!("'{t}' is not a number")),
        })
        .collect()
}

/// The pose with this exact rotation block, once it is checked to be near a rotation.
fn raw_pose(r: &Matrix3<f64>, t: &Vector3<f64>) -> Result<Se3, String> {
    // The shared check (tolerance, det > 0); its re-orthonormalised result is not used.
    Se3::from_rotation_translation(r, t).map_err(|e| format!("not a rigid transform: {e}"))?;
    Ok(Se3::new(Rotation3::from_matrix_unchecked(*r), *t))
}

/// evo's `transformations.quaternion_matrix` (w, x, y, z): the quaternion is normalised on the
/// way (a non-unit quaternion is accepted, as in evo); a zero one is refused (evo would silently
/// give the identity).
fn quaternion_matrix(w: f64, x: f64, y: f64, z: f64) -> Result<Matrix3<f64>, String> {
    let n = w * w + x * x + y * y + z * z;
    if n < 4.0 * f64::EPSILON {
        return Err(format!(
            "quaternion (qx qy qz qw) = ({x} {y} {z} {w}) has no orientation (norm ≈ 0)"
        ));
    }
    let s = (2.0 / n).sqrt();
    let q = [w * s, x * s, y * s, z * s];
    let o = |i: usize, j: usize| q[i] * q[j];
    #[rustfmt::skip]
    let m = Matrix3::new(
        1.0 - o(2, 2) - o(3, 3), o(1, 2) - o(3, 0),       o(1, 3) + o(2, 0),
        o(1, 2) + o(3, 0),       1.0 - o(1, 1) - o(3, 3), o(2, 3) - o(1, 0),
        o(1, 3) - o(2, 0),       o(2, 3) + o(1, 0),       1.0 - o(1, 1) - o(2, 2),
    );
    Ok(m)
}

/// Pairs the poses of two timestamped trajectories as evo's `sync.associate_trajectories`
/// (nearest time, `max_diff` s, no offset): each pose of the shorter trajectory is matched to
/// the nearest-in-time pose of the longer one within `max_diff`, unmatched poses are dropped.
/// Returns `(reference, estimate)` restricted to the matches, pose for pose.
pub fn associate(
    reference: &Trajectory,
    estimate: &Trajectory,
    max_diff: f64,
) -> Result<(Trajectory, Trajectory), EvalError> {
    let (Some(t_ref), Some(t_est)) = (&reference.times, &estimate.times) else {
        return Err(EvalError::InvalidArgument(
            "associating trajectories needs timestamps on both".into(),
        ));
    };
    if t_ref.len() != reference.len() || t_est.len() != estimate.len() {
        return Err(EvalError::InvalidArgument(
            "a trajectory has a different number of timestamps and poses".into(),
        ));
    }
    if let Some(i) = t_ref.iter().chain(t_est).position(|t| !t.is_finite()) {
        return Err(EvalError::InvalidArgument(format!(
            "timestamp {i} is not finite"
        )));
    }
    let second_longer = estimate.len() > reference.len();
    let (short, long) = if second_longer {
        (reference, estimate)
    } else {
        (estimate, reference)
    };
    let (s_times, l_times) = (
        short.times.as_deref().unwrap_or_default(),
        long.times.as_deref().unwrap_or_default(),
    );
    let (ids_short, ids_long) = matching_time_indices(s_times, l_times, max_diff);
    if ids_short.is_empty() {
        return Err(EvalError::NoMatchingTimes { max_diff });
    }
    let pick = |t: &Trajectory, ids: &[usize]| Trajectory {
        poses: ids.iter().map(|&i| t.poses[i]).collect(),
        times: t
            .times
            .as_ref()
            .map(|ts| ids.iter().map(|&i| ts[i]).collect()),
    };
    let (short, long) = (pick(short, &ids_short), pick(long, &ids_long));
    Ok(if second_longer {
        (short, long)
    } else {
        (long, short)
    })
}

/// evo's `sync.matching_time_indices` (offset 0): binary search when `stamps_2` is sorted,
/// else a linear nearest search.
fn matching_time_indices(
    stamps_1: &[f64],
    stamps_2: &[f64],
    max_diff: f64,
) -> (Vec<usize>, Vec<usize>) {
    let (mut out_1, mut out_2) = (Vec::new(), Vec::new());
    if stamps_2.is_empty() {
        return (out_1, out_2);
    }
    let sorted = stamps_2.windows(2).all(|w| w[1] >= w[0]);
    for (index_1, &stamp_1) in stamps_1.iter().enumerate() {
        if !sorted {
            let (index_2, diff) = stamps_2
                .iter()
                .map(|s| (s - stamp_1).abs())
                .enumerate()
                .fold(
                    (0, f64::INFINITY),
                    |best, (i, d)| if d < best.1 { (i, d) } else { best },
                );
            if diff <= max_diff {
                out_1.push(index_1);
                out_2.push(index_2);
            }
            continue;
        }
        if stamp_1 < stamps_2[0] - max_diff || stamp_1 > stamps_2[stamps_2.len() - 1] + max_diff {
            continue;
        }
        // numpy searchsorted(side="right"): the first index with stamps_2[i] > stamp_1.
        let index_2 = stamps_2
            .partition_point(|&s| s <= stamp_1)
            .min(stamps_2.len() - 1);
        let diff_ub = stamps_2[index_2] - stamp_1;
        let diff_lb = if index_2 > 0 {
            stamp_1 - stamps_2[index_2 - 1]
        } else {
            f64::INFINITY
        };
        let best = if diff_ub <= max_diff && diff_ub < diff_lb {
            index_2
        } else if diff_lb <= max_diff && diff_lb <= diff_ub {
            index_2 - 1
        } else {
            continue;
        };
        out_1.push(index_1);
        out_2.push(best);
    }
    (out_1, out_2)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(text: &str) -> (tempfile::TempDir, std::path::PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("traj.txt");
        fs::write(&path, text).unwrap();
        (dir, path)
    }

    #[test]
    fn kitti_rotation_blocks_are_kept_as_printed() {
        let (_d, path) = write(
            "1.000000000 -0.000000000 0.000000000 -0.000000004 -0.000000000 0.999999940 \
             0.000000000 0.000000000 0.000000000 0.000000000 0.999999940 0.000000000\n\n",
        );
        let t = Trajectory::read(&path, TrajectoryFormat::Kitti).unwrap();
        assert_eq!(t.len(), 1);
        assert_eq!(t.poses[0].rotation.matrix()[(1, 1)], 0.999999940);
        assert_eq!(t.poses[0].translation.x, -0.000000004);
        assert!(t.times.is_none());
    }

    #[test]
    fn tum_quaternions_are_normalised_like_evo() {
        // qw = 2 (norm 2): the same rotation as the unit quaternion, the identity here.
        let (_d, path) = write(
            "# timestamp tx ty tz qx qy qz qw\n\
             0.5 1 2 3 0 0 0 2\n\
             1.0 0 0 0 0 0 0.7071067811865476 0.7071067811865476\n",
        );
        let t = Trajectory::read(&path, TrajectoryFormat::Tum).unwrap();
        assert_eq!(t.times.as_deref(), Some(&[0.5, 1.0][..]));
        assert!((t.poses[0].rotation.matrix() - Matrix3::identity()).amax() < 1e-15);
        assert_eq!(t.poses[0].translation, Vector3::new(1.0, 2.0, 3.0));
        // 90° about z.
        let r = t.poses[1].rotation.matrix();
        assert!((r[(1, 0)] - 1.0).abs() < 1e-15 && (r[(0, 1)] + 1.0).abs() < 1e-15);
    }

    #[test]
    fn bad_lines_name_the_file_and_line() {
        let cases = [
            (
                TrajectoryFormat::Tum,
                "0 0 0 0 0 0 0 1\n0 0 0 0 0 0 1\n",
                "line 2: expected 8 numbers, found 7",
            ),
            (
                TrajectoryFormat::Tum,
                "0 0 0 nan 0 0 0 1\n",
                "line 1: 'nan' is not finite",
            ),
            (
                TrajectoryFormat::Tum,
                "0 0 0 0 0 0 0 0\n",
                "line 1: quaternion",
            ),
            (TrajectoryFormat::Tum, "# only a comment\n", "no poses"),
            (
                TrajectoryFormat::Kitti,
                "1 0 0 0 0 1 0 0 0 0 1\n",
                "line 1: expected 12 numbers, found 11",
            ),
            (
                TrajectoryFormat::Kitti,
                "1 0 0 0 0 1 0 0 0 0 1 x\n",
                "line 1: 'x' is not a number",
            ),
            (
                TrajectoryFormat::Kitti,
                "\n2 0 0 0 0 1 0 0 0 0 1 0\n",
                "line 2: not a rigid transform",
            ),
        ];
        for (format, text, want) in cases {
            let (_d, path) = write(text);
            let msg = Trajectory::read(&path, format).unwrap_err().to_string();
            assert!(msg.contains(want) && msg.contains("traj.txt"), "{msg}");
        }
        let missing = Trajectory::read(Path::new("/nonexistent/traj.txt"), TrajectoryFormat::Kitti);
        assert!(
            missing
                .unwrap_err()
                .to_string()
                .contains("/nonexistent/traj.txt")
        );
    }

    #[test]
    fn association_keeps_nearest_stamps_within_max_diff() {
        let traj = |times: &[f64]| Trajectory {
            poses: times
                .iter()
                .map(|&t| Se3::from_translation(Vector3::new(t, 0.0, 0.0)))
                .collect(),
            times: Some(times.to_vec()),
        };
        let reference = traj(&[0.0, 0.1, 0.2, 0.3, 0.4, 0.5]);
        let estimate = traj(&[0.104, 0.295, 0.9]);
        let (r, e) = associate(&reference, &estimate, DEFAULT_MAX_TIME_DIFF).unwrap();
        assert_eq!(r.times.as_deref(), Some(&[0.1, 0.3][..]));
        assert_eq!(e.times.as_deref(), Some(&[0.104, 0.295][..]));
        assert_eq!(r.len(), e.len());
        assert!(matches!(
            associate(&reference, &traj(&[5.0]), 0.01),
            Err(EvalError::NoMatchingTimes { .. })
        ));
        // Unsorted stamps on the longer side use evo's linear search, with the same matches.
        let shuffled = traj(&[0.0, 0.2, 0.1, 0.3, 0.5, 0.4]);
        let (r, e) = associate(&shuffled, &estimate, 0.01).unwrap();
        assert_eq!(r.times.as_deref(), Some(&[0.1, 0.3][..]));
        assert_eq!(e.times.as_deref(), Some(&[0.104, 0.295][..]));
    }
}
