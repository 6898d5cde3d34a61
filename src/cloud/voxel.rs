//! Voxel-grid downsampling: one point per occupied voxel, at the centroid of its points.
//!
//! Voxels are visited in sorted key order (x, then y, then z index), so the output order is a
//! function of the input set alone — the determinism DESIGN §4 asks of labelling.

use nalgebra::{Point3, Vector3};

use super::{Normal, PointCloud};

/// Why a cloud cannot be voxelised.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VoxelError {
    #[error("voxel size must be finite and > 0, got {0}")]
    BadSize(f32),
    #[error("cloud spans more than 2^21 voxels of {size} m along an axis")]
    TooLarge { size: f32 },
}

const AXIS_BITS: u32 = 21;

/// Downsamples to voxel centroids (intensity averaged; normals averaged and renormalised,
/// planar only if every member was). Non-finite points are ignored.
pub fn voxel_downsample(cloud: &PointCloud, size: f32) -> Result<PointCloud, VoxelError> {
    if !(size.is_finite() && size > 0.0) {
        return Err(VoxelError::BadSize(size));
    }
    let inv = 1.0 / size as f64;
    let finite: Vec<usize> = (0..cloud.len())
        .filter(|&i| cloud.points()[i].iter().all(|c| c.is_finite()))
        .collect();
    if finite.is_empty() {
        return Ok(PointCloud::default());
    }
    let cell = |p: &Point3<f32>| -> [i64; 3] {
        [
            (p.x as f64 * inv).floor() as i64,
            (p.y as f64 * inv).floor() as i64,
            (p.z as f64 * inv).floor() as i64,
        ]
    };
    let mut lo = [i64::MAX; 3];
    let mut hi = [i64::MIN; 3];
    for &i in &finite {
        let c = cell(&cloud.points()[i]);
        for a in 0..3 {
            lo[a] = lo[a].min(c[a]);
            hi[a] = hi[a].max(c[a]);
        }
    }
    if (0..3).any(|a| hi[a] - lo[a] >= 1 << AXIS_BITS) {
        return Err(VoxelError::TooLarge { size });
    }
    let mut keyed: Vec<(u64, u32)> = finite
        .iter()
        .map(|&i| {
            let c = cell(&cloud.points()[i]);
            let k = ((c[0] - lo[0]) as u64) << (2 * AXIS_BITS)
                | ((c[1] - lo[1]) as u64) << AXIS_BITS
                | (c[2] - lo[2]) as u64;
            (k, i as u32)
        })
        .collect();
    keyed.sort_unstable();

    let intensities = cloud.intensities();
    let normals = cloud.normals();
    let mut points = Vec::new();
    let mut out_i = intensities.map(|_| Vec::new());
    let mut out_n = normals.map(|_| Vec::new());
    for group in keyed.chunk_by(|a, b| a.0 == b.0) {
        let n = group.len() as f64;
        let mut sum = Vector3::<f64>::zeros();
        for &(_, i) in group {
            sum += cloud.points()[i as usize].coords.cast::<f64>();
        }
        points.push(Point3::from((sum / n).cast::<f32>()));
        if let (Some(src), Some(dst)) = (intensities, out_i.as_mut()) {
            let s: f64 = group.iter().map(|&(_, i)| src[i as usize] as f64).sum();
            dst.push((s / n) as f32);
        }
        if let (Some(src), Some(dst)) = (normals, out_n.as_mut()) {
            dst.push(average_normal(group.iter().map(|&(_, i)| &src[i as usize])));
        }
    }
    let mut out = PointCloud::new(points);
    if let Some(v) = out_i {
        out = out.with_intensities(v).expect("one intensity per voxel");
    }
    if let Some(v) = out_n {
        out = out.with_normals(v).expect("one normal per voxel");
    }
    Ok(out)
}

fn average_normal<'a>(members: impl Iterator<Item = &'a Normal>) -> Normal {
    let mut sum = Vector3::<f32>::zeros();
    let mut planar = true;
    for n in members {
        sum += n.direction;
        planar &= n.planar;
    }
    let norm = sum.norm();
    if norm > 1e-6 {
        Normal {
            direction: sum / norm,
            planar,
        }
    } else {
        Normal {
            direction: Vector3::z(),
            planar: false,
        }
    }
}
