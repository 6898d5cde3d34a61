//! Nearest-neighbour search over a fixed set of points, through kiddo's immutable k-d tree.

use std::num::NonZeroUsize;

use kiddo::leaf_strategies::FlatVec;
use kiddo::stem_strategies::Eytzinger;
use kiddo::{KdTree, SquaredEuclidean};
use nalgebra::Point3;

/// kiddo's immutable layout (Eytzinger stems, buckets of 32) with flat leaf storage, which
/// answered ICP's nearest-one queries ~25% faster than the default arenas on the real scan pair
/// (`benches/icp.rs`).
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

    /// The nearest indexed point to `query`.
    #[inline]
    pub fn nearest(&self, query: &[f32; 3]) -> Neighbour {
        let r = self
            .tree
            .query(query)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        Neighbour {
            index: r.item as usize,
            distance_squared: r.distance,
        }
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
