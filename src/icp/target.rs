//! The registration target: points with normals and a nearest-neighbour tree, built once and
//! reused by every registration against it (labelling runs a hundred against the same map).

use nalgebra::{Point3, Vector3};

use super::IcpError;
use super::error::require_finite;
use crate::cloud::PointCloud;
use crate::cloud::nearest::NearestTree;
use crate::cloud::normals::{NormalConfig, estimate_with_index};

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
        if cloud.normals().is_none() {
            return Err(IcpError::TargetWithoutNormals);
        }
        require_finite(cloud.points(), "target points")?;
        let (index, cloud) = leaf_ordered(cloud)?;
        let normals = cloud.normals().expect("select keeps the normals");
        Ok(Self::from_parts(&cloud, index, normals))
    }

    /// Builds over finite points, estimating their normals with the same tree that ICP will
    /// search (one tree per map).
    pub(crate) fn with_normals(
        cloud: &PointCloud,
        config: &NormalConfig,
        viewpoint: &Point3<f32>,
    ) -> Result<Self, IcpError> {
        let (index, cloud) = leaf_ordered(cloud)?;
        let normals = estimate_with_index(cloud.points(), &index, config, viewpoint);
        Ok(Self::from_parts(&cloud, index, &normals))
    }

    /// Builds from the leaf-ordered points, the tree over them and their normals.
    fn from_parts(
        cloud: &PointCloud,
        index: NearestTree,
        normals: &[crate::cloud::Normal],
    ) -> Self {
        debug_assert_eq!(index.len(), cloud.len());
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

/// The tree over `cloud` and the cloud stored in the tree's leaf order
/// ([`NearestTree::build_in_leaf_order`]): ICP reads a correspondence's point and normal at every
/// iteration, and reads them near where the search read its leaf.
fn leaf_ordered(cloud: &PointCloud) -> Result<(NearestTree, PointCloud), IcpError> {
    let (index, order) =
        NearestTree::build_in_leaf_order(cloud.points()).ok_or(IcpError::TooFewTargetPoints {
            got: cloud.len(),
            min: 6,
        })?;
    Ok((index, cloud.select(&order)))
}
