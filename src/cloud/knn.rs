//! k-nearest search over a fixed set of points (normals, constraint analysis), through kiddo's
//! immutable k-d tree. ICP's nearest-one and nearest-two searches are [`super::nearest`]'s.

use std::num::NonZeroUsize;

use kiddo::leaf_strategies::FlatVec;
use kiddo::stem_strategies::Eytzinger;
use kiddo::{KdTree, SquaredEuclidean};
use nalgebra::Point3;

/// kiddo's immutable layout (Eytzinger stems, buckets of 32) with flat leaf storage, which
/// answered ICP's nearest-one queries ~25% faster than the default arenas on the real scan pair
/// (`benches/icp.rs`) when those still ran on kiddo.
type Tree = KdTree<f32, u32, Eytzinger, FlatVec<f32, u32, 3, 32>, 3, 32>;

/// A k-d tree over points (f32). Items are indices into the slice it was built from.
pub struct PointIndex {
    tree: Tree,
    len: usize,
}

/// One neighbour: index into the indexed points and squared distance (m²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour {
    pub index: usize,
    pub distance_squared: f32,
}

impl PointIndex {
    /// Builds the tree. Points must be finite (callers sanitise first); returns `None` for an
    /// empty slice or more than `u32::MAX` points.
    pub fn build(points: &[Point3<f32>]) -> Option<Self> {
        if points.is_empty() || points.len() > u32::MAX as usize {
            return None;
        }
        let coords: Vec<[f32; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree = Tree::new_from_slice(&coords).ok()?;
        Some(Self {
            tree,
            len: points.len(),
        })
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The `k` nearest indexed points to `query`, closest first, written into `out`.
    pub fn nearest_k(&self, query: &[f32; 3], k: NonZeroUsize, out: &mut Vec<Neighbour>) {
        out.clear();
        let found = self
            .tree
            .query(query)
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .execute();
        out.extend(found.into_iter().map(|r| Neighbour {
            index: r.item as usize,
            distance_squared: r.distance,
        }));
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use std::num::NonZeroUsize;

    use nalgebra::Point3;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::{RngExt, SeedableRng};

    use super::{Neighbour, PointIndex};

    pub(crate) fn random_points(
        n: usize,
        half: f32,
        rng: &mut Xoshiro256PlusPlus,
    ) -> Vec<Point3<f32>> {
        (0..n)
            .map(|_| {
                Point3::new(
                    rng.random_range(-half..half),
                    rng.random_range(-half..half),
                    rng.random_range(-half..half),
                )
            })
            .collect()
    }

    /// Voxel centroids on a 12 × 12 × 3 lattice at 0.5 m (ties along every axis), `pile` copies
    /// of one of them and 3 copies of a point off the lattice.
    pub(crate) fn lattice_with_piles(pile: usize) -> Vec<Point3<f32>> {
        let mut points = Vec::new();
        for x in 0..12 {
            for y in 0..12 {
                for z in 0..3 {
                    points.push(Point3::new(x as f32 * 0.5, y as f32 * 0.5, z as f32 * 0.5));
                }
            }
        }
        points.extend(std::iter::repeat_n(Point3::new(2.0f32, 2.0, 0.5), pile));
        points.extend(std::iter::repeat_n(Point3::new(-3.0f32, 0.0, 0.0), 3));
        points
    }

    /// Every point as (squared distance in f64, index), closest first, ties by index.
    pub(crate) fn brute_force(points: &[Point3<f32>], q: &Point3<f32>) -> Vec<(f64, usize)> {
        let mut d: Vec<(f64, usize)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| ((p.cast::<f64>() - q.cast::<f64>()).norm_squared(), i))
            .collect();
        d.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        d
    }

    /// f32 distances agree with f64 ones to this relative tolerance.
    fn same_distance(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-5 * b.max(1e-6)
    }

    /// Checks `got` (closest first) against the first `want.len()` of the brute-force ranking
    /// `all`: same distances, same indices except among equal distances (a tie may reach past
    /// rank k).
    fn check(points: &[Point3<f32>], q: &Point3<f32>, got: &[Neighbour], want: &[(f64, usize)]) {
        check_ranked(points, q, got, want.len(), &brute_force(points, q));
    }

    pub(crate) fn check_ranked(
        points: &[Point3<f32>],
        q: &Point3<f32>,
        got: &[Neighbour],
        k: usize,
        all: &[(f64, usize)],
    ) {
        let want = &all[..k];
        assert_eq!(got.len(), want.len());
        for (k, (g, &(d, i))) in got.iter().zip(want).enumerate() {
            let true_d = (points[g.index].cast::<f64>() - q.cast::<f64>()).norm_squared();
            assert!(
                same_distance(g.distance_squared as f64, true_d),
                "reported distance {} of index {} is really {true_d}",
                g.distance_squared,
                g.index
            );
            assert!(
                same_distance(true_d, d),
                "rank {k} for {q:?}: got index {} at {true_d}, brute force {i} at {d}",
                g.index
            );
            if g.index != i {
                // Only acceptable for a tie.
                assert!(
                    all.iter()
                        .any(|&(dd, ii)| ii == g.index && same_distance(dd, d)),
                    "rank {k}: index {} instead of {i} without a tie",
                    g.index
                );
            }
        }
        for w in got.windows(2) {
            assert!(
                w[0].distance_squared <= w[1].distance_squared,
                "not sorted: {got:?}"
            );
        }
        let mut idx: Vec<usize> = got.iter().map(|n| n.index).collect();
        idx.sort_unstable();
        idx.dedup();
        assert_eq!(idx.len(), got.len(), "repeated index in {got:?}");
    }

    #[test]
    fn nearest_k_matches_brute_force() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(12);
        let points = random_points(2000, 10.0, &mut rng);
        let index = PointIndex::build(&points).unwrap();
        assert_eq!(index.len(), 2000);
        assert!(!index.is_empty());
        let mut queries = random_points(190, 12.0, &mut rng);
        // Queries on indexed points: distance 0, the point itself first.
        queries.extend(points.iter().step_by(200).copied());
        let mut out = vec![
            Neighbour {
                index: 7,
                distance_squared: -1.0
            };
            50
        ];
        for (n, q) in queries.iter().enumerate() {
            let k = [1, 2, 5, 20, 33][n % 5];
            index.nearest_k(&[q.x, q.y, q.z], NonZeroUsize::new(k).unwrap(), &mut out);
            let want = brute_force(&points, q);
            check(&points, q, &out, &want[..k]);
        }
    }

    /// Voxel centroids sit on a lattice (ties along every axis) and scans repeat points: the
    /// tree's splits and pruning stay exact there, and a pile of identical points larger than a
    /// leaf is one leaf.
    #[test]
    fn nearest_k_is_exact_on_lattices_and_repeated_points() {
        let points = lattice_with_piles(40);
        let index = PointIndex::build(&points).unwrap();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(14);
        let mut queries = random_points(150, 4.0, &mut rng);
        queries.extend(points.iter().step_by(7).copied());
        let mut out = Vec::new();
        for (n, q) in queries.iter().enumerate() {
            let k = [1, 2, 3, 16, 17, 20, 45, 60][n % 8];
            index.nearest_k(&[q.x, q.y, q.z], NonZeroUsize::new(k).unwrap(), &mut out);
            check(&points, q, &out, &brute_force(&points, q)[..k]);
        }
    }

    #[test]
    fn nearest_k_beyond_the_point_count_returns_all() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(13);
        let points = random_points(7, 1.0, &mut rng);
        let index = PointIndex::build(&points).unwrap();
        let q = Point3::new(0.1f32, -0.2, 0.3);
        let mut out = Vec::new();
        index.nearest_k(&[q.x, q.y, q.z], NonZeroUsize::new(20).unwrap(), &mut out);
        check(&points, &q, &out, &brute_force(&points, &q));
    }

    #[test]
    fn single_point_and_empty_slices() {
        assert!(PointIndex::build(&[]).is_none());
        let one = [Point3::new(1.0f32, 2.0, 3.0)];
        let index = PointIndex::build(&one).unwrap();
        let mut out = Vec::new();
        index.nearest_k(&[0.0, 0.0, 0.0], NonZeroUsize::new(3).unwrap(), &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].index, 0);
        assert_eq!(out[0].distance_squared, 14.0);
    }
}
