//! Normal estimation by PCA over the k nearest neighbours.
//!
//! For each point, the covariance C of its k nearest neighbours (the point included) has
//! eigenvalues λ₀ ≤ λ₁ ≤ λ₂; the normal is the eigenvector of λ₀, turned toward the viewpoint.
//! The fit is flagged non-planar when the surface variation λ₀/(λ₀+λ₁+λ₂) exceeds
//! `max_surface_variation` (not flat), when λ₁ < `min_spread_ratio`·λ₂ (the neighbours lie on a
//! line, e.g. a single scan ring, so the normal is undetermined), with fewer than 3 neighbours, or
//! when the k-th neighbour is beyond `max_radius`.

use std::num::NonZeroUsize;

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use rayon::prelude::*;

use super::nearest::NearestTree;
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
    /// Neighbourhoods reaching farther than this from the point (m) are not planar fits. Off
    /// (∞) by default. Far from a spinning LiDAR, k neighbours span sparse rings and their
    /// "normal" tilts along the ring spacing; in a simulated tunnel such fits pin the axis that
    /// the walls leave free (`tests/sim_physics.rs` uses 1 m for a 0.25 m voxel).
    pub max_radius: f64,
}

impl Default for NormalConfig {
    fn default() -> Self {
        Self {
            neighbours: 20,
            max_surface_variation: 0.1,
            min_spread_ratio: 0.01,
            max_radius: f64::INFINITY,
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
    let Some(index) = NearestTree::build(points) else {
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
    index: &NearestTree,
    config: &NormalConfig,
    viewpoint: &Point3<f32>,
) -> Vec<Normal> {
    estimate_at(points, index, points, config, viewpoint)
}

/// The normals at `queries` only, each fitted over its neighbours among all of `points` (which
/// `index` indexes): a subset of a cloud at a fraction of the cost.
pub fn estimate_at(
    points: &[Point3<f32>],
    index: &NearestTree,
    queries: &[Point3<f32>],
    config: &NormalConfig,
    viewpoint: &Point3<f32>,
) -> Vec<Normal> {
    let k = NonZeroUsize::new(config.neighbours.max(1)).expect("k ≥ 1");
    queries
        .par_iter()
        .map_init(
            || Vec::with_capacity(k.get()),
            |neighbours, p| {
                index.nearest_k(&[p.x, p.y, p.z], k, neighbours);
                let members = neighbours.iter().map(|n| &points[n.index]);
                let mut normal = fit_normal(members, neighbours.len(), p, config, viewpoint);
                let reach = neighbours.last().map_or(0.0, |n| n.distance_squared as f64);
                normal.planar &= reach <= config.max_radius * config.max_radius;
                normal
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

#[cfg(test)]
mod tests {
    use nalgebra::{Point3, Vector3};
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::{RngExt, SeedableRng};
    use rand_distr::{Distribution, Normal as Gauss};

    use super::{NormalConfig, estimate_normals};
    use crate::cloud::synthetic::{room, sample};
    use crate::cloud::{Normal, PointCloud};
    use crate::geometry::Se3;

    /// The true normal of the tilted test plane.
    fn plane_normal() -> Vector3<f64> {
        Vector3::new(0.3, -0.5, 0.8).normalize()
    }

    /// `n` points uniform over a 4 × 4 m patch of the plane through `centre` with normal
    /// [`plane_normal`], with Gaussian noise σ = `noise` m along the normal.
    fn tilted_plane(centre: Point3<f64>, n: usize, noise: f64, seed: u64) -> PointCloud {
        let normal = plane_normal();
        let u = normal.cross(&Vector3::x()).normalize();
        let v = normal.cross(&u);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let gauss = Gauss::new(0.0, noise).unwrap();
        PointCloud::new(
            (0..n)
                .map(|_| {
                    let (a, b): (f64, f64) =
                        (rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0));
                    (centre + u * a + v * b + normal * gauss.sample(&mut rng)).cast::<f32>()
                })
                .collect(),
        )
    }

    fn normals_of(cloud: &PointCloud, viewpoint: &Point3<f64>) -> Vec<Normal> {
        let out = estimate_normals(cloud, &NormalConfig::default(), &viewpoint.cast::<f32>());
        assert_eq!(out.points(), cloud.points(), "points unchanged");
        out.normals().expect("normals set").to_vec()
    }

    fn angle_deg(a: &Vector3<f32>, b: &Vector3<f64>) -> f64 {
        let a = a.cast::<f64>();
        (a.dot(b) / (a.norm() * b.norm()))
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    }

    /// Every normal within 2° of `want` (signed) and flagged planar.
    fn assert_plane_normals(normals: &[Normal], want: &Vector3<f64>) {
        for (i, n) in normals.iter().enumerate() {
            assert!(
                (n.direction.norm() - 1.0).abs() < 1e-5,
                "point {i}: not unit {n:?}"
            );
            let a = angle_deg(&n.direction, want);
            assert!(a < 2.0, "point {i}: {a}° from the true normal ({n:?})");
            assert!(n.planar, "point {i} not planar: {n:?}");
        }
    }

    #[test]
    fn tilted_plane_normals_face_a_viewpoint_above() {
        let centre = Point3::new(1.0, -2.0, 0.5);
        let cloud = tilted_plane(centre, 800, 0.002, 1);
        let normals = normals_of(&cloud, &(centre + plane_normal() * 10.0));
        assert_eq!(normals.len(), cloud.len());
        assert_plane_normals(&normals, &plane_normal());
    }

    #[test]
    fn tilted_plane_normals_face_a_viewpoint_below() {
        let centre = Point3::new(1.0, -2.0, 0.5);
        let cloud = tilted_plane(centre, 800, 0.002, 1);
        let normals = normals_of(&cloud, &(centre - plane_normal() * 10.0));
        assert_plane_normals(&normals, &-plane_normal());
        // Seen from the origin: the origin's side of the plane decides.
        let side = (Point3::origin() - centre).dot(&plane_normal()).signum();
        let normals = normals_of(&cloud, &Point3::origin());
        assert_plane_normals(&normals, &(plane_normal() * side));
    }

    #[test]
    fn plane_far_from_the_origin_keeps_accurate_normals() {
        // f32 coordinates at ~1e4 m have a 1 mm grid; the centring keeps the fit accurate.
        let centre = Point3::new(12_000.0, -8_000.0, 3_000.0);
        let cloud = tilted_plane(centre, 800, 0.002, 2);
        let normals = normals_of(&cloud, &(centre + plane_normal() * 50.0));
        assert_plane_normals(&normals, &plane_normal());
        let normals = normals_of(&cloud, &Point3::origin());
        let side = (Point3::origin() - centre).dot(&plane_normal()).signum();
        assert_plane_normals(&normals, &(plane_normal() * side));
    }

    #[test]
    fn collinear_points_are_not_planar() {
        let dir = Vector3::new(1.0, 2.0, -0.5).normalize();
        let origin = Point3::new(3.0, -1.0, 2.0);
        let exact = PointCloud::new(
            (0..200)
                .map(|i| (origin + dir * (i as f64 * 0.05)).cast::<f32>())
                .collect(),
        );
        // A scan ring: points along a line with 0.1 mm jitter across it.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        let jittered = PointCloud::new(
            (0..200)
                .map(|i| {
                    let jitter = Vector3::new(
                        rng.random_range(-1e-4..1e-4),
                        rng.random_range(-1e-4..1e-4),
                        rng.random_range(-1e-4..1e-4),
                    );
                    (origin + dir * (i as f64 * 0.05) + jitter).cast::<f32>()
                })
                .collect(),
        );
        for cloud in [exact, jittered] {
            let normals = normals_of(&cloud, &Point3::new(0.0, 0.0, 10.0));
            assert_eq!(normals.len(), cloud.len());
            for (i, n) in normals.iter().enumerate() {
                assert!(!n.planar, "point {i} on a line flagged planar: {n:?}");
                assert!(n.direction.iter().all(|c| c.is_finite()));
            }
        }
    }

    #[test]
    fn points_filling_a_volume_are_not_planar() {
        // A jittered 14³ grid at 0.1 m: every neighbourhood is a 3D blob (surface variation
        // near 1/3 inside, ≥ ~0.13 on a face).
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(4);
        let mut grid = Vec::new();
        for x in 0..14 {
            for y in 0..14 {
                for z in 0..14 {
                    let mut j = || rng.random_range(-0.02..0.02);
                    grid.push(Point3::new(
                        x as f32 * 0.1 + j(),
                        y as f32 * 0.1 + j(),
                        z as f32 * 0.1 + j(),
                    ));
                }
            }
        }
        let normals = normals_of(&PointCloud::new(grid.clone()), &Point3::new(0.5, 0.5, 5.0));
        let inner = |p: &Point3<f32>| p.iter().all(|&c| (0.15..1.15).contains(&c));
        let mut planar = 0;
        for (p, n) in grid.iter().zip(&normals) {
            assert!(
                !(n.planar && inner(p)),
                "interior point {p:?} flagged planar"
            );
            planar += n.planar as usize;
        }
        assert!(
            planar * 100 < grid.len(),
            "{planar} of {} planar",
            grid.len()
        );

        // Uniform random points in a unit cube: 20 random neighbours are occasionally flat
        // enough (~3% here, mostly on the faces), never the bulk.
        let random: Vec<Point3<f32>> = (0..3000)
            .map(|_| {
                Point3::new(
                    rng.random_range(0.0..1.0),
                    rng.random_range(0.0..1.0),
                    rng.random_range(0.0..1.0),
                )
            })
            .collect();
        let normals = normals_of(&PointCloud::new(random), &Point3::new(0.5, 0.5, 5.0));
        let planar = normals.iter().filter(|n| n.planar).count();
        assert!(
            planar * 10 < normals.len(),
            "{planar} of {} planar",
            normals.len()
        );
    }

    #[test]
    fn neighbourhoods_beyond_max_radius_are_not_planar() {
        // 2000 points on 16 m² (≈ 2.2 cm apart): 20 neighbours lie within ~0.25 m.
        let dense = tilted_plane(Point3::origin(), 2000, 0.0, 3);
        // 40 points on the same 16 m²: the 20th neighbour is ~1.5 m away.
        let sparse = tilted_plane(Point3::origin(), 40, 0.0, 4);
        let limited = NormalConfig {
            max_radius: 0.5,
            ..NormalConfig::default()
        };
        let view = Point3::new(0.0f32, 0.0, 10.0);
        let planar = |c: &PointCloud, config: &NormalConfig| {
            let out = estimate_normals(c, config, &view);
            out.normals().unwrap().iter().filter(|n| n.planar).count()
        };
        assert_eq!(planar(&dense, &limited), dense.len());
        assert_eq!(planar(&sparse, &limited), 0);
        assert_eq!(planar(&sparse, &NormalConfig::default()), sparse.len());
    }

    #[test]
    fn fewer_than_three_points_are_not_planar() {
        let view = Point3::new(0.0, 0.0, 10.0);
        for pts in [
            vec![Point3::new(1.0, 2.0, 3.0)],
            vec![Point3::new(1.0, 2.0, 3.0), Point3::new(1.5, 2.0, 3.0)],
        ] {
            let cloud = PointCloud::new(pts);
            let normals = normals_of(&cloud, &view);
            assert_eq!(normals.len(), cloud.len());
            assert!(normals.iter().all(|n| !n.planar), "{normals:?}");
            assert!(
                normals
                    .iter()
                    .all(|n| (n.direction.norm() - 1.0).abs() < 1e-6)
            );
        }
        // Also when k itself is below 3, on an otherwise perfect plane.
        let cloud = tilted_plane(Point3::origin(), 100, 0.0, 5);
        for k in [0, 1, 2] {
            let config = NormalConfig {
                neighbours: k,
                ..NormalConfig::default()
            };
            let out = estimate_normals(&cloud, &config, &view.cast());
            assert!(out.normals().unwrap().iter().all(|n| !n.planar), "k = {k}");
        }
        // Three non-collinear points are enough.
        let tri = PointCloud::new(vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
        ]);
        let normals = normals_of(&tri, &view);
        for n in &normals {
            assert!(n.planar, "{n:?}");
            assert!((n.direction - Vector3::z()).norm() < 1e-6, "{n:?}");
        }
    }

    #[test]
    fn empty_cloud_does_not_panic() {
        let out = estimate_normals(
            &PointCloud::default(),
            &NormalConfig::default(),
            &Point3::origin(),
        );
        assert!(out.is_empty());
    }

    #[test]
    fn existing_normals_are_replaced() {
        let cloud = tilted_plane(Point3::origin(), 300, 0.001, 6);
        let wrong = vec![
            Normal {
                direction: Vector3::x(),
                planar: false
            };
            cloud.len()
        ];
        let cloud = cloud.with_normals(wrong).unwrap();
        let view = (Point3::origin() + plane_normal() * 5.0).cast::<f32>();
        let out = estimate_normals(&cloud, &NormalConfig::default(), &view);
        assert_plane_normals(out.normals().unwrap(), &plane_normal());
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let mut cloud = sample(&room(), 5.0, 0.01, &Se3::identity(), 9);
        cloud.extend(&tilted_plane(Point3::new(2.0, 1.0, 0.0), 500, 0.01, 10));
        let view = Point3::new(0.5f32, -0.3, 0.2);
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| estimate_normals(&cloud, &NormalConfig::default(), &view))
        };
        let one = run(1);
        let two = run(2);
        assert_eq!(one.normals().unwrap().len(), cloud.len());
        assert_eq!(one, two);
        assert_eq!(one, run(4));
    }
}
