//! Range cropping and removal of unusable points.

use super::PointCloud;

/// Keeps points whose distance from the frame origin (the sensor, for a scan) lies in
/// `[min_range, max_range]` (m). Non-finite points fail the test and are dropped too.
pub fn crop_range(cloud: &PointCloud, min_range: f32, max_range: f32) -> PointCloud {
    let lo = min_range.max(0.0).powi(2);
    let hi = max_range * max_range;
    let points = cloud.points();
    cloud.filter_indices(|i| {
        let r2 = points[i].coords.norm_squared();
        // NaN fails both comparisons, but ±∞ would pass an infinite `max_range`.
        points[i].iter().all(|c| c.is_finite()) && r2 >= lo && r2 <= hi
    })
}

/// What [`sanitize`] removed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Sanitized {
    pub non_finite: usize,
    pub at_origin: usize,
}

/// Drops points with a non-finite coordinate and points at the origin (how many drivers mark
/// "no return"), and says how many of each it dropped.
pub fn sanitize(cloud: &PointCloud) -> (PointCloud, Sanitized) {
    let mut report = Sanitized::default();
    let points = cloud.points();
    let out = cloud.filter_indices(|i| {
        let p = points[i];
        if !p.iter().all(|c| c.is_finite()) {
            report.non_finite += 1;
            false
        } else if p.x == 0.0 && p.y == 0.0 && p.z == 0.0 {
            report.at_origin += 1;
            false
        } else {
            true
        }
    });
    (out, report)
}

#[cfg(test)]
mod tests {
    use nalgebra::{Point3, Vector3};

    use super::{Sanitized, crop_range, sanitize};
    use crate::cloud::{Normal, PointCloud};

    fn p(x: f32, y: f32, z: f32) -> Point3<f32> {
        Point3::new(x, y, z)
    }

    /// Points tagged by intensity = their position in the input, with a normal whose x is the
    /// same tag, so that misaligned attributes show.
    fn tagged(points: Vec<Point3<f32>>) -> PointCloud {
        let n = points.len();
        PointCloud::new(points)
            .with_intensities((0..n).map(|i| i as f32).collect())
            .unwrap()
            .with_normals(
                (0..n)
                    .map(|i| Normal {
                        direction: Vector3::new(i as f32, 0.0, 0.0),
                        planar: i % 2 == 0,
                    })
                    .collect(),
            )
            .unwrap()
    }

    fn tags(cloud: &PointCloud) -> Vec<usize> {
        let from_i: Vec<usize> = cloud
            .intensities()
            .unwrap()
            .iter()
            .map(|&t| t as usize)
            .collect();
        let from_n: Vec<usize> = cloud
            .normals()
            .unwrap()
            .iter()
            .map(|n| n.direction.x as usize)
            .collect();
        assert_eq!(from_i, from_n, "intensities and normals disagree");
        for (k, &t) in from_i.iter().enumerate() {
            assert_eq!(cloud.normals().unwrap()[k].planar, t % 2 == 0);
        }
        from_i
    }

    #[test]
    fn crop_range_keeps_both_bounds_and_drops_non_finite() {
        let input = vec![
            p(1.0, 0.0, 0.0),           // 0: exactly min
            p(0.0, 0.999, 0.0),         // 1: below
            p(0.0, 0.0, -2.0),          // 2: exactly max
            p(1.5, 0.0, 0.0),           // 3: inside
            p(0.0, 2.001, 0.0),         // 4: beyond
            p(f32::NAN, 1.5, 0.0),      // 5
            p(0.0, f32::INFINITY, 0.0), // 6
            p(-1.2, 0.9, 0.0),          // 7: 1.5 m
            p(0.0, 0.0, 0.0),           // 8: origin
            p(0.0, -2.0, 0.0),          // 9: exactly max, negative axis
        ];
        let cloud = tagged(input.clone());
        let out = crop_range(&cloud, 1.0, 2.0);
        let kept = tags(&out);
        assert_eq!(kept, vec![0, 2, 3, 7, 9]);
        let want: Vec<_> = kept.iter().map(|&i| input[i]).collect();
        assert_eq!(out.points(), &want[..]);

        // Zero min keeps the origin; NaN and ∞ stay out even with an infinite max.
        let all = crop_range(&cloud, 0.0, f32::INFINITY);
        assert_eq!(tags(&all), vec![0, 1, 2, 3, 4, 7, 8, 9]);
        // An empty interval keeps nothing.
        assert!(crop_range(&cloud, 3.0, 2.0).is_empty());
    }

    #[test]
    fn sanitize_counts_non_finite_and_origin_points_separately() {
        let input = vec![
            p(1.0, 2.0, 3.0),                // 0
            p(f32::NAN, 0.0, 0.0),           // 1: non-finite
            p(0.0, 0.0, 0.0),                // 2: origin
            p(f32::NAN, f32::INFINITY, 0.0), // 3: non-finite once
            p(-0.0, 0.0, -0.0),              // 4: origin
            p(0.0, 0.0, 0.5),                // 5
            p(0.0, f32::NEG_INFINITY, 0.0),  // 6: non-finite
            p(0.0, 0.0, 0.0),                // 7: origin
            p(-4.0, 1e-3, 0.0),              // 8
        ];
        let cloud = tagged(input.clone());
        let (out, report) = sanitize(&cloud);
        assert_eq!(
            report,
            Sanitized {
                non_finite: 3,
                at_origin: 3
            }
        );
        assert_eq!(tags(&out), vec![0, 5, 8]);
        assert_eq!(out.points(), &[input[0], input[5], input[8]]);

        // Intensities only (no normals) stay aligned too.
        let plain = PointCloud::new(input)
            .with_intensities((0..9).map(|i| i as f32 * 10.0).collect())
            .unwrap();
        let (out, report) = sanitize(&plain);
        assert_eq!(report.non_finite + report.at_origin, 6);
        assert_eq!(out.intensities().unwrap(), &[0.0, 50.0, 80.0]);
        assert!(out.normals().is_none());

        let (empty, report) = sanitize(&PointCloud::default());
        assert!(empty.is_empty());
        assert_eq!(report, Sanitized::default());
    }
}
