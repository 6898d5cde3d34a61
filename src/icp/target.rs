//! The registration target: points with normals and a k-d tree, built once and reused by every
//! registration against it (labelling runs a hundred against the same map).

use nalgebra::{Point3, Vector3};

use super::IcpError;
use super::error::require_finite;
use crate::cloud::PointCloud;
use crate::cloud::knn::PointIndex;

/// A target cloud ready for point-to-plane ICP.
pub struct Target {
    pub(crate) points: Vec<Point3<f32>>,
    pub(crate) normals: Vec<Vector3<f32>>,
    pub(crate) planar: Vec<bool>,
    pub(crate) index: PointIndex,
}

impl Target {
    /// Builds the index over a cloud that already has normals. Points must be finite.
    pub fn new(cloud: &PointCloud) -> Result<Self, IcpError> {
        let normals = cloud.normals().ok_or(IcpError::TargetWithoutNormals)?;
        require_finite(cloud.points(), "target points")?;
        let index = PointIndex::build(cloud.points()).ok_or(IcpError::TooFewTargetPoints {
            got: cloud.len(),
            min: 6,
        })?;
        Ok(Self::from_parts(cloud, normals, index))
    }

    /// Builds from a cloud with normals and an index already built over its points.
    pub(crate) fn from_parts(
        cloud: &PointCloud,
        normals: &[crate::cloud::Normal],
        index: PointIndex,
    ) -> Self {
        Self {
            points: cloud.points().to_vec(),
            normals: normals.iter().map(|n| n.direction).collect(),
            planar: normals.iter().map(|n| n.planar).collect(),
            index,
        }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}
