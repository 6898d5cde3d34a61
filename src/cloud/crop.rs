//! Range cropping and removal of unusable points.

use super::PointCloud;

/// Keeps points whose distance from the frame origin (the sensor, for a scan) lies in
/// `[min_range, max_range]` (m). Non-finite points fail the test and are dropped too.
pub fn crop_range(cloud: &PointCloud, min_range: f32, max_range: f32) -> PointCloud {
    let (lo, hi) = (min_range * min_range, max_range * max_range);
    let points = cloud.points();
    cloud.filter_indices(|i| {
        let r2 = points[i].coords.norm_squared();
        r2 >= lo && r2 <= hi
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
        } else if p.coords.norm_squared() == 0.0 {
            report.at_origin += 1;
            false
        } else {
            true
        }
    });
    (out, report)
}
