//! Normal estimation by PCA over the k nearest neighbours.
//!
//! For each point, the covariance C of its k nearest neighbours (the point included) has
//! eigenvalues λ₀ ≤ λ₁ ≤ λ₂; the normal is the eigenvector of λ₀, turned toward the viewpoint.
//! The fit is flagged non-planar when the surface variation λ₀/(λ₀+λ₁+λ₂) exceeds
//! `max_surface_variation` (not flat), when λ₁ < `min_spread_ratio`·λ₂ (the neighbours lie on a
//! line, e.g. a single scan ring, so the normal is undetermined), or with fewer than 3 neighbours.

use std::num::NonZeroUsize;

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use rayon::prelude::*;

use super::knn::PointIndex;
use super::{Normal, PointCloud};

/// Parameters of [`estimate_normals`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalConfig {
    /// Neighbours per PCA, the point itself included (DESIGN §4: 20).
    pub neighbours: usize,
    /// Largest λ₀/(λ₀+λ₁+λ₂) still called planar (0 for a perfect plane, 1/3 for isotropic).
    pub max_surface_variation: f64,
    /// Smallest λ₁/λ₂ for which the neighbourhood is not a line.
    pub min_spread_ratio: f64,
}

impl Default for NormalConfig {
    fn default() -> Self {
        Self {
            neighbours: 20,
            max_surface_variation: 0.1,
            min_spread_ratio: 0.01,
        }
    }
}

/// Estimates a normal for every point of `cloud`, oriented toward `viewpoint` (the sensor origin
/// for a scan in its own frame). Uses the current rayon pool; the result does not depend on its
/// size. Returns the cloud with normals set (an existing set is replaced).
pub fn estimate_normals(
    cloud: &PointCloud,
    config: &NormalConfig,
    viewpoint: &Point3<f32>,
) -> PointCloud {
    let points = cloud.points();
    let Some(index) = PointIndex::build(points) else {
        return cloud.clone();
    };
    let normals = estimate_with_index(points, &index, config, viewpoint);
    cloud
        .clone()
        .with_normals(normals)
        .expect("one normal per point")
}

/// Like [`estimate_normals`] with a prebuilt index over `points` (ICP targets keep theirs).
pub fn estimate_with_index(
    points: &[Point3<f32>],
    index: &PointIndex,
    config: &NormalConfig,
    viewpoint: &Point3<f32>,
) -> Vec<Normal> {
    let k = NonZeroUsize::new(config.neighbours.max(1)).expect("k ≥ 1");
    points
        .par_iter()
        .map_init(
            || Vec::with_capacity(k.get()),
            |neighbours, p| {
                index.nearest_k(&[p.x, p.y, p.z], k, neighbours);
                let members = neighbours.iter().map(|n| &points[n.index]);
                fit_normal(members, neighbours.len(), p, config, viewpoint)
            },
        )
        .collect()
}

fn fit_normal<'a>(
    members: impl Iterator<Item = &'a Point3<f32>> + Clone,
    count: usize,
    at: &Point3<f32>,
    config: &NormalConfig,
    viewpoint: &Point3<f32>,
) -> Normal {
    let undetermined = Normal {
        direction: Vector3::z(),
        planar: false,
    };
    if count < 3 {
        return undetermined;
    }
    // Centre on the query point first: coordinates of a map can be hundreds of metres, and
    // E[xxᵀ] − μμᵀ in those units loses the centimetre-scale spread.
    let origin = at.coords.cast::<f64>();
    let mut mean = Vector3::zeros();
    for p in members.clone() {
        mean += p.coords.cast::<f64>() - origin;
    }
    mean /= count as f64;
    let mut cov = Matrix3::zeros();
    for p in members {
        let d = p.coords.cast::<f64>() - origin - mean;
        cov += d * d.transpose();
    }
    cov /= count as f64;
    let eig = SymmetricEigen::new(cov);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let [l0, l1, l2] = order.map(|i| eig.eigenvalues[i].max(0.0));
    let total = l0 + l1 + l2;
    if total.is_nan() || total <= 0.0 {
        return undetermined;
    }
    let mut n: Vector3<f64> = eig.eigenvectors.column(order[0]).into_owned();
    if n.dot(&(viewpoint.coords.cast::<f64>() - origin)) < 0.0 {
        n = -n;
    }
    let planar = l0 / total <= config.max_surface_variation && l1 >= config.min_spread_ratio * l2;
    Normal {
        direction: n.normalize().cast::<f32>(),
        planar,
    }
}
