//! The KITTI odometry devkit's metric (`devkit/cpp/evaluate_odometry.cpp`, Geiger et al. 2012),
//! ported function by function: `trajectoryDistances`, `lastFrameFromSegmentLength`,
//! `rotationError`, `translationError`, `calcSequenceErrors`, and the averages of `saveStats`
//! (all segments) and `saveErrorPlots` (per length).
//!
//! For every 10th frame `first` (`step_size`) and every length L ∈ {100, …, 800} m, the segment
//! ends at the first frame whose reference path distance exceeds dist[first] + L; with
//! `ΔQ = Q_first⁻¹ Q_last`, `ΔP = P_first⁻¹ P_last` and `E = ΔP⁻¹ ΔQ`, the segment's errors are
//! `r = acos(max(min(½(tr R(E) − 1), 1), −1)) / L` (rad/m) and `t = ‖t(E)‖ / L` (m/m).
//! t_err = 100·mean(t) (%), r_err = mean(r)·180/π (deg/m), means over all segments.
//!
//! Departures, both deliberate: the arithmetic is `f64` throughout (the C++ keeps distances and
//! per-segment errors in `float`, whose `acos` near 1 resolves angles only to ~3e-4 rad), and the
//! inverses are general 4×4 inverses like the devkit's `Matrix::inv` (not `[Rᵀ, −Rᵀt]`).

use nalgebra::Matrix4;
use serde::Serialize;

use super::{EvalError, check_pair};
use crate::geometry::Se3;

/// Segment lengths (m) of the devkit.
pub const KITTI_LENGTHS: [f64; 8] = [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0];
/// Frames between segment starts (the devkit's `step_size`, "every second" at 10 Hz).
pub const KITTI_STEP: usize = 10;

/// One devkit segment.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct KittiSegment {
    pub first_frame: usize,
    pub last_frame: usize,
    /// Nominal length L (m).
    pub length: f64,
    /// Rotation error per metre (rad/m).
    pub r_err: f64,
    /// Translation error per metre (m/m).
    pub t_err: f64,
}

/// The averages over the segments of one length.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct KittiLengthErrors {
    pub length: f64,
    pub t_err_percent: f64,
    pub r_err_deg_per_m: f64,
    pub segments: usize,
}

/// The devkit's result for one sequence.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct KittiErrors {
    /// Mean over all segments of ‖t(E)‖/L, in %.
    pub t_err_percent: f64,
    /// Mean over all segments of angle(E)/L, in deg/m.
    pub r_err_deg_per_m: f64,
    pub segments: usize,
    /// The same averages per length, for the lengths that have segments.
    pub per_length: Vec<KittiLengthErrors>,
    #[serde(skip)]
    pub all_segments: Vec<KittiSegment>,
}

/// The devkit's metric of `estimate` against `reference` (unaligned; the metric is relative, so
/// a left-multiplied alignment cancels). Fails when the reference path is shorter than 100 m.
pub fn kitti_odometry(reference: &[Se3], estimate: &[Se3]) -> Result<KittiErrors, EvalError> {
    check_pair("KITTI devkit", reference, estimate, 2)?;
    let gt: Vec<Matrix4<f64>> = reference.iter().map(Se3::to_matrix).collect();
    let result: Vec<Matrix4<f64>> = estimate.iter().map(Se3::to_matrix).collect();
    let inv = |m: &Matrix4<f64>| {
        m.try_inverse()
            .expect("a pose with an orthonormal-within-tolerance rotation is invertible")
    };
    let dist = trajectory_distances(&gt);
    let mut segments = Vec::new();
    for first_frame in (0..gt.len()).step_by(KITTI_STEP) {
        for &length in &KITTI_LENGTHS {
            let Some(last_frame) = last_frame_from_segment_length(&dist, first_frame, length)
            else {
                continue;
            };
            let pose_delta_gt = inv(&gt[first_frame]) * gt[last_frame];
            let pose_delta_result = inv(&result[first_frame]) * result[last_frame];
            let pose_error = inv(&pose_delta_result) * pose_delta_gt;
            segments.push(KittiSegment {
                first_frame,
                last_frame,
                length,
                r_err: rotation_error(&pose_error) / length,
                t_err: translation_error(&pose_error) / length,
            });
        }
    }
    if segments.is_empty() {
        return Err(EvalError::NoKittiSegments {
            path_length: dist.last().copied().unwrap_or(0.0),
        });
    }
    let average = |segs: &[&KittiSegment]| {
        let n = segs.len() as f64;
        let t: f64 = segs.iter().map(|s| s.t_err).sum();
        let r: f64 = segs.iter().map(|s| s.r_err).sum();
        (100.0 * t / n, (r / n).to_degrees())
    };
    let all: Vec<&KittiSegment> = segments.iter().collect();
    let (t_err_percent, r_err_deg_per_m) = average(&all);
    let per_length = KITTI_LENGTHS
        .iter()
        .filter_map(|&length| {
            let segs: Vec<&KittiSegment> = segments.iter().filter(|s| s.length == length).collect();
            (!segs.is_empty()).then(|| {
                let (t, r) = average(&segs);
                KittiLengthErrors {
                    length,
                    t_err_percent: t,
                    r_err_deg_per_m: r,
                    segments: segs.len(),
                }
            })
        })
        .collect();
    Ok(KittiErrors {
        t_err_percent,
        r_err_deg_per_m,
        segments: segments.len(),
        per_length,
        all_segments: segments,
    })
}

/// `trajectoryDistances`: dist[0] = 0, dist[i] = dist[i−1] + ‖t_{i−1} − t_i‖.
fn trajectory_distances(poses: &[Matrix4<f64>]) -> Vec<f64> {
    let mut dist = Vec::with_capacity(poses.len());
    dist.push(0.0);
    for i in 1..poses.len() {
        let (p1, p2) = (&poses[i - 1], &poses[i]);
        let dx = p1[(0, 3)] - p2[(0, 3)];
        let dy = p1[(1, 3)] - p2[(1, 3)];
        let dz = p1[(2, 3)] - p2[(2, 3)];
        dist.push(dist[i - 1] + (dx * dx + dy * dy + dz * dz).sqrt());
    }
    dist
}

/// `lastFrameFromSegmentLength`: the first i ≥ first with dist[i] > dist[first] + len.
fn last_frame_from_segment_length(dist: &[f64], first_frame: usize, len: f64) -> Option<usize> {
    (first_frame..dist.len()).find(|&i| dist[i] > dist[first_frame] + len)
}

/// `rotationError`: acos of ½(tr − 1), clamped to [−1, 1].
fn rotation_error(pose_error: &Matrix4<f64>) -> f64 {
    let a = pose_error[(0, 0)];
    let b = pose_error[(1, 1)];
    let c = pose_error[(2, 2)];
    let d = 0.5 * (a + b + c - 1.0);
    d.clamp(-1.0, 1.0).acos()
}

/// `translationError`: ‖t(E)‖.
fn translation_error(pose_error: &Matrix4<f64>) -> f64 {
    let dx = pose_error[(0, 3)];
    let dy = pose_error[(1, 3)];
    let dz = pose_error[(2, 3)];
    (dx * dx + dy * dy + dz * dz).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Tangent;
    use nalgebra::Vector3;

    /// A straight 1-m-per-frame path along x, `n` poses.
    fn straight(n: usize) -> Vec<Se3> {
        (0..n)
            .map(|i| Se3::from_translation(Vector3::new(i as f64, 0.0, 0.0)))
            .collect()
    }

    #[test]
    fn segments_follow_the_devkit_rules() {
        // 251 poses over 250 m: from frame 0, L = 100 ends at frame 101 (dist > 100 strictly),
        // L = 200 at 201; starts every 10 frames while a 100-m segment fits (first ≤ 140).
        let reference = straight(251);
        let errors = kitti_odometry(&reference, &reference).unwrap();
        let first: Vec<_> = errors
            .all_segments
            .iter()
            .filter(|s| s.first_frame == 0)
            .map(|s| (s.length, s.last_frame))
            .collect();
        assert_eq!(first, vec![(100.0, 101), (200.0, 201)]);
        let n100 = errors
            .all_segments
            .iter()
            .filter(|s| s.length == 100.0)
            .count();
        let n200 = errors
            .all_segments
            .iter()
            .filter(|s| s.length == 200.0)
            .count();
        assert_eq!((n100, n200), (15, 5)); // first ∈ {0, …, 140} and {0, …, 40}
        assert_eq!(errors.t_err_percent, 0.0);
        assert_eq!(errors.r_err_deg_per_m, 0.0);
    }

    #[test]
    fn a_constant_scale_error_gives_its_percentage() {
        // The estimate travels 1.01 m per reference metre: every segment's t_err is
        // (1.01 L' − L') / L with L' = last − first, the frames actually spanned.
        let reference = straight(400);
        let estimate: Vec<Se3> = (0..400)
            .map(|i| Se3::from_translation(Vector3::new(1.01 * i as f64, 0.0, 0.0)))
            .collect();
        let errors = kitti_odometry(&reference, &estimate).unwrap();
        for s in &errors.all_segments {
            let spanned = (s.last_frame - s.first_frame) as f64;
            assert!((s.t_err - 0.01 * spanned / s.length).abs() < 1e-12);
        }
        // A yaw drift of 1e-4 rad per frame on the estimate gives r = 1e-4·spanned / L.
        let step = Se3::exp(&Tangent::new(1.0, 0.0, 0.0, 0.0, 0.0, 1e-4));
        let mut drifting = vec![Se3::identity()];
        for k in 1..400 {
            drifting.push(drifting[k - 1] * step);
        }
        let errors = kitti_odometry(&reference, &drifting).unwrap();
        for s in &errors.all_segments {
            let spanned = (s.last_frame - s.first_frame) as f64;
            assert!((s.r_err - 1e-4 * spanned / s.length).abs() < 1e-9, "{s:?}");
        }
        assert_eq!(errors.per_length.len(), 3);
    }

    #[test]
    fn short_paths_have_no_segment() {
        let reference = straight(50);
        assert!(matches!(
            kitti_odometry(&reference, &reference),
            Err(EvalError::NoKittiSegments { .. })
        ));
    }
}
