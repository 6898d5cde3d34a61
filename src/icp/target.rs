//! The registration target: points with normals and a nearest-neighbour tree, built once and
//! reused by every registration against it (labelling runs a hundred against the same map).

use nalgebra::{Point3, Vector3};

use super::IcpError;
use super::error::require_finite;
use crate::cloud::PointCloud;
use crate::cloud::nearest::NearestTree;

/// A target cloud ready for point-to-plane ICP.
pub struct Target {
    pub(crate) points: Vec<Point3<f32>>,
    pub(crate) normals: Vec<Vector3<f32>>,
    pub(crate) planar: Vec<bool>,
    pub(crate) index: NearestTree,
}

impl Target {
    /// Builds the index over a cloud that already has normals. Points must be finite.
    pub fn new(cloud: &PointCloud) -> Result<Self, IcpError> {
        let normals = cloud.normals().ok_or(IcpError::TargetWithoutNormals)?;
        require_finite(cloud.points(), "target points")?;
        Self::from_parts(cloud, normals)
    }

    /// Builds from finite points and their normals (estimated by the caller, which may have
    /// indexed the points for that with kiddo: ICP's own searches use [`NearestTree`]).
    pub(crate) fn from_parts(
        cloud: &PointCloud,
        normals: &[crate::cloud::Normal],
    ) -> Result<Self, IcpError> {
        let index = NearestTree::build(cloud.points()).ok_or(IcpError::TooFewTargetPoints {
            got: cloud.len(),
            min: 6,
        })?;
        Ok(Self {
            points: cloud.points().to_vec(),
            normals: normals.iter().map(|n| n.direction).collect(),
            planar: normals.iter().map(|n| n.planar).collect(),
            index,
        })
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}
