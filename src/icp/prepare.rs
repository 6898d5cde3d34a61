//! Preprocessing of a source and a target for registration: sanitise, voxel-downsample, and for
//! the target normals and the k-d tree.

use nalgebra::Point3;

use super::{IcpError, Target};
use crate::cloud::PointCloud;
use crate::cloud::crop::sanitize;
use crate::cloud::normals::NormalConfig;
use crate::cloud::voxel::voxel_downsample;

/// How a pair of clouds is prepared before ICP. `Default` gives the values of the foundation's
/// golden test (and `scancov icp`'s defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrepareConfig {
    /// Source voxel size (m); `None` keeps every point. 0.1 (DESIGN §4 scan voxel).
    pub source_voxel: Option<f32>,
    /// Target voxel size (m); `None` keeps every point. 0.25.
    pub target_voxel: Option<f32>,
    /// Target normal estimation (k = 20).
    pub normals: NormalConfig,
}

impl Default for PrepareConfig {
    fn default() -> Self {
        Self {
            source_voxel: Some(0.1),
            target_voxel: Some(0.25),
            normals: NormalConfig::default(),
        }
    }
}

fn downsample(cloud: &PointCloud, voxel: Option<f32>) -> Result<PointCloud, IcpError> {
    let (clean, _) = sanitize(cloud);
    match voxel {
        Some(size) => {
            voxel_downsample(&clean, size).map_err(|e| IcpError::InvalidConfig(e.to_string()))
        }
        None => Ok(clean),
    }
}

/// Source points ready for [`super::register`]: finite, non-zero, voxel-downsampled.
pub fn prepare_source(
    cloud: &PointCloud,
    voxel: Option<f32>,
) -> Result<Vec<Point3<f32>>, IcpError> {
    Ok(downsample(cloud, voxel)?.points().to_vec())
}

/// A [`Target`] from a raw cloud: sanitised, downsampled, with normals estimated over
/// `config.normals.neighbours` neighbours and oriented toward `viewpoint` (the target's sensor
/// origin when the target is a scan in its own frame).
pub fn prepare_target(
    cloud: &PointCloud,
    voxel: Option<f32>,
    normals: &NormalConfig,
    viewpoint: &Point3<f32>,
) -> Result<Target, IcpError> {
    Target::with_normals(&downsample(cloud, voxel)?, normals, viewpoint)
}
