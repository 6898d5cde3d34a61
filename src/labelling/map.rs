//! The registration problem of one frame: the map built from its window of scans, and the scan.
//!
//! **Frame of the map.** The map is built in the sensor frame of scan k: scan j is placed with
//! `sensor_k_from_scan_j = T_k⁻¹·T_j` (T = `world_from_sensor`, the reference poses), computed
//! in f64. The reference pose of scan k in that map is then the identity, and Algorithm 1's
//! quantities become
//!
//! ```text
//! T_init = T̄·Exp(ξ_o)            →  Exp(ξ_o)        (k_from_world · T̄ · Exp(ξ_o))
//! ξ_i    = Log(T̄⁻¹·T̂_i)          →  Log(T̂_i)
//! ```
//!
//! which is the same problem because the perturbation is on the right (body frame, DESIGN §3):
//! left-multiplying every pose and the map by `T_k⁻¹` leaves `T̄⁻¹·T̂` unchanged. Doing it this
//! way keeps the f32 map coordinates within the sensor's range (tens of metres) instead of
//! kilometres from a world origin, where f32 has only millimetre resolution.
//!
//! **Normals.** Map normals are PCA over `normal_neighbours` neighbours of the voxelised map,
//! turned toward the origin of scan k (the map is a union of many scans, so no single viewpoint
//! is right; the sign does not matter to point-to-plane ICP — r = nᵀ(q − m) and its Jacobian both
//! flip with n, so H, g and the step do not change — and scan k's own sensor sits in the middle
//! of the map).

use std::collections::HashMap;
use std::ops::RangeInclusive;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use nalgebra::Point3;
use rayon::prelude::*;

use super::start::placement;
use super::{LabelError, LabelSpec, MapWindow, Timings};
use crate::cloud::PointCloud;
use crate::cloud::crop::sanitize;
use crate::cloud::io::sequence::Sequence;
use crate::cloud::voxel::voxel_downsample;
use crate::geometry::Se3;
use crate::icp::{IcpError, Target, prepare_source};

/// The map window of `frame`: scans `frame − previous_scans … frame + next_scans` except `frame`
/// itself, clipped to the sequence. `first`/`last` are the lowest and highest scans used.
///
/// Errors: [`LabelError::FrameOutOfRange`], and [`LabelError::EmptyWindow`] when no other scan
/// falls in the window (a one-scan sequence, or frame 0 in the `slam` scenario).
pub fn map_window(frame: usize, len: usize, spec: &LabelSpec) -> Result<MapWindow, LabelError> {
    if frame >= len {
        return Err(LabelError::FrameOutOfRange { frame, len });
    }
    let lo = frame.saturating_sub(spec.previous_scans);
    let hi = frame.saturating_add(spec.next_scans).min(len - 1);
    if hi == lo {
        return Err(LabelError::EmptyWindow { frame });
    }
    // lo ≤ frame ≤ hi and lo < hi: at least one other scan, and frame − 1 exists when hi = frame.
    Ok(MapWindow {
        first: if lo == frame { frame + 1 } else { lo },
        last: if hi == frame { frame - 1 } else { hi },
        scans: hi - lo,
        complete: frame >= spec.previous_scans && frame.saturating_add(spec.next_scans) < len,
    })
}

/// The scans of a window, in order, frame k excluded.
pub fn window_scans(window: &MapWindow, frame: usize) -> impl Iterator<Item = usize> {
    (window.first..=window.last).filter(move |&j| j != frame)
}

/// Scans already read from disk, sanitised (non-finite points and points at the origin dropped),
/// points only, in their sensor frame. With a frame stride of 1–5, consecutive frames share most
/// of their map windows; [`ScanCache::retain`] keeps only what the next frame can still use.
#[derive(Debug, Default)]
pub struct ScanCache {
    scans: HashMap<usize, CachedScan>,
}

/// One scan's sanitised points, shared between the cache and the frames that use it.
pub type CachedScan = Arc<Vec<Point3<f32>>>;

impl ScanCache {
    pub fn new() -> Self {
        Self::default()
    }

    /// Scans held.
    pub fn len(&self) -> usize {
        self.scans.len()
    }

    pub fn is_empty(&self) -> bool {
        self.scans.is_empty()
    }

    /// The scans `indices` (in that order), reading the missing ones in parallel. Returns them
    /// and the seconds spent reading.
    pub fn get(
        &mut self,
        sequence: &Sequence,
        indices: &[usize],
    ) -> Result<(Vec<CachedScan>, f64), LabelError> {
        let started = Instant::now();
        let mut missing: Vec<usize> = indices
            .iter()
            .copied()
            .filter(|j| !self.scans.contains_key(j))
            .collect();
        missing.sort_unstable();
        missing.dedup();
        let loaded: Vec<(usize, CachedScan)> = missing
            .par_iter()
            .map(|&j| {
                let (clean, _) = sanitize(&sequence.load_scan(j)?);
                Ok((j, Arc::new(clean.points().to_vec())))
            })
            .collect::<Result<_, LabelError>>()?;
        let load = if loaded.is_empty() {
            0.0
        } else {
            started.elapsed().as_secs_f64()
        };
        self.scans.extend(loaded);
        let scans = indices.iter().map(|j| Arc::clone(&self.scans[j])).collect();
        Ok((scans, load))
    }

    /// Drops every scan outside `keep`.
    pub fn retain(&mut self, keep: RangeInclusive<usize>) {
        self.scans.retain(|j, _| keep.contains(j));
    }
}

/// Scan k and its map, ready for the Monte Carlo runs (reference pose: the identity).
pub struct FrameMap {
    /// The nominal start of the runs in the map's frame ([`super::start`]; the identity for
    /// `start = reference`).
    pub start: Se3,
    /// The voxelised map with normals and k-d tree, in scan k's sensor frame.
    pub target: Target,
    /// Scan k voxelised at `scan_voxel` (sensor frame).
    pub source: Vec<Point3<f32>>,
    pub window: MapWindow,
    /// `load`, `map_build` and `normals` (`icp` is 0).
    pub timings: Timings,
}

/// Builds frame `frame`'s problem: reads (or takes from `cache`) the window's scans and scan k,
/// places them in scan k's reference frame as `spec.start` says ([`super::start::placement`]),
/// merges and voxelises the map at `map_voxel`, estimates its normals, and voxelises scan k at
/// `scan_voxel`. The spec is assumed valid. `cancel` stops a `start = odometry` run.
pub fn build_frame_map(
    sequence: &Sequence,
    frame: usize,
    spec: &LabelSpec,
    cache: &mut ScanCache,
    cancel: &AtomicBool,
) -> Result<FrameMap, LabelError> {
    let window = map_window(frame, sequence.len(), spec)?;
    let icp_error = |source| LabelError::Icp { frame, source };
    let mut indices: Vec<usize> = window_scans(&window, frame).collect();
    indices.push(frame);
    let (mut scans, load) = cache.get(sequence, &indices)?;
    let scan_k = scans.pop().expect("frame k was requested");

    let placement = placement(sequence, frame, &indices[..scans.len()], spec, cancel)?;
    let started = Instant::now();
    let placed: Vec<Vec<Point3<f32>>> = placement
        .k_from_j
        .par_iter()
        .zip(scans.par_iter())
        .map(|(k_from_j, points)| transform_points(points, k_from_j))
        .collect();
    let mut merged = Vec::with_capacity(placed.iter().map(Vec::len).sum());
    for points in placed {
        merged.extend(points);
    }
    let map = voxel_downsample(&PointCloud::new(merged), spec.map_voxel as f32)
        .map_err(|e| icp_error(IcpError::InvalidConfig(format!("map voxel grid: {e}"))))?;
    let source = prepare_source(
        &PointCloud::new(scan_k.to_vec()),
        Some(spec.scan_voxel as f32),
    )
    .map_err(icp_error)?;
    let map_build = started.elapsed().as_secs_f64();

    let min = spec.icp.min_correspondences;
    if source.len() < min {
        let got = source.len();
        return Err(icp_error(IcpError::TooFewSourcePoints { got, min }));
    }
    if map.len() < min {
        let got = map.len();
        return Err(icp_error(IcpError::TooFewTargetPoints { got, min }));
    }
    let started = Instant::now();
    let target =
        Target::with_normals(&map, &spec.map_normals(), &Point3::origin()).map_err(icp_error)?;
    let normals_seconds = started.elapsed().as_secs_f64();

    Ok(FrameMap {
        start: placement.start,
        target,
        source,
        window,
        timings: Timings {
            load,
            map_build,
            normals: normals_seconds,
            icp: 0.0,
        },
    })
}

/// `b_from_a · p` for every point, in f64, rounded once to f32.
fn transform_points(points: &[Point3<f32>], b_from_a: &Se3) -> Vec<Point3<f32>> {
    let r = b_from_a.rotation.matrix();
    let t = b_from_a.translation;
    points
        .iter()
        .map(|p| Point3::from((r * p.coords.cast::<f64>() + t).cast::<f32>()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labelling::Scenario;

    fn window(frame: usize, len: usize, scenario: Scenario) -> Result<MapWindow, LabelError> {
        map_window(frame, len, &LabelSpec::new(scenario))
    }

    #[test]
    fn windows_are_clipped_to_the_sequence_and_exclude_the_frame() {
        let w = window(50, 100, Scenario::Localization).unwrap();
        assert_eq!((w.first, w.last, w.scans, w.complete), (40, 70, 30, true));
        let w = window(50, 100, Scenario::Slam).unwrap();
        assert_eq!((w.first, w.last, w.scans, w.complete), (40, 49, 10, true));
        let w = window(0, 100, Scenario::Localization).unwrap();
        assert_eq!((w.first, w.last, w.scans, w.complete), (1, 20, 20, false));
        let w = window(99, 100, Scenario::Localization).unwrap();
        assert_eq!((w.first, w.last, w.scans, w.complete), (89, 98, 10, false));
        let w = window(3, 100, Scenario::Slam).unwrap();
        assert_eq!((w.first, w.last, w.scans, w.complete), (0, 2, 3, false));
        let w = window(10, 100, Scenario::Slam).unwrap();
        assert_eq!((w.first, w.last, w.scans, w.complete), (0, 9, 10, true));
        let w = window(79, 100, Scenario::Localization).unwrap();
        assert!(w.complete && w.last == 99);
        assert!(!window(80, 100, Scenario::Localization).unwrap().complete);
        assert_eq!(
            window_scans(&window(2, 5, Scenario::Localization).unwrap(), 2).collect::<Vec<_>>(),
            [0, 1, 3, 4]
        );
    }

    #[test]
    fn empty_windows_and_out_of_range_frames_are_errors() {
        assert!(matches!(
            window(0, 100, Scenario::Slam),
            Err(LabelError::EmptyWindow { frame: 0 })
        ));
        assert!(matches!(
            window(0, 1, Scenario::Localization),
            Err(LabelError::EmptyWindow { frame: 0 })
        ));
        assert!(matches!(
            window(5, 5, Scenario::Slam),
            Err(LabelError::FrameOutOfRange { frame: 5, len: 5 })
        ));
        let mut spec = LabelSpec::new(Scenario::Slam);
        spec.previous_scans = usize::MAX;
        spec.next_scans = usize::MAX;
        let w = map_window(1, 3, &spec).unwrap();
        assert_eq!((w.first, w.last, w.scans, w.complete), (0, 2, 2, false));
    }
}
