//! Nearest-neighbour search over a fixed set of points: ICP's nearest-one and nearest-two
//! queries, and the k-nearest queries of normals and of the constraint analysis. A static k-d
//! tree whose leaves hold 32 points in structure-of-arrays order, so that a leaf's 32 distances
//! and their minimum are a few vector instructions even in the x86-64 baseline build; the k best
//! of a k-nearest query are kept as integer sort keys, on the stack for k ≤ 32.
//!
//! Against kiddo's tree (same bucket size), which every search went through before, it answers
//! nearest-one queries 1.2–1.9× faster, nearest-two (kiddo: `nearest_n` with n = 2) 1.7–2× and
//! k = 20 queries ~1.7× faster, by machine (`benches/cloud.rs`, `nearest/…`; issue 19, targets
//! 1, 3 and 4). The
//! same loops compiled for AVX2 or AVX-512 were measured slower on an AVX-512 machine (the search
//! is bound by the descent, not the leaf arithmetic), so there is one portable compilation and no
//! CPU dispatch.
//!
//! DESIGN §4 names kiddo's KD-tree: this tree departs from that for speed alone (the same
//! neighbours up to distance ties), and one tree over a map now serves both its normals and ICP.
//! kiddo stays a dev-dependency, for the benchmark that compares the two.

use std::num::NonZeroUsize;

use nalgebra::Point3;

/// One neighbour: index into the indexed points and squared distance (m²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour {
    pub index: usize,
    pub distance_squared: f32,
}

/// Points per leaf; the one leaf of fewer is padded with points at infinity.
const LEAF: usize = 32;

/// Pending subtrees of one search: at most one per level below the root, and a tree over
/// `u32::MAX` points (2²⁷ full leaves) is 27 levels deep.
const STACK: usize = 32;

#[derive(Debug, Clone, Copy)]
struct Node {
    /// Splitting coordinate; unused for a leaf.
    split: f32,
    /// 0, 1, 2: the split axis; [`LEAF_NODE`]: a leaf.
    axis: u32,
    /// Internal: the children (below, above). Leaf: (leaf number, unused).
    children: [u32; 2],
}

const LEAF_NODE: u32 = 3;

#[derive(Clone)]
#[repr(C, align(64))]
struct Leaf {
    x: [f32; LEAF],
    y: [f32; LEAF],
    z: [f32; LEAF],
    index: [u32; LEAF],
}

/// A static k-d tree for nearest-one, nearest-two and k-nearest queries. Items are indices into
/// the slice it was built from.
pub struct NearestTree {
    nodes: Vec<Node>,
    leaves: Vec<Leaf>,
    len: usize,
}

/// The two nearest points; `second` is `None` when the tree holds one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NearestTwo {
    pub first: Neighbour,
    pub second: Option<Neighbour>,
}

impl NearestTree {
    /// Builds the tree. Points must be finite (callers sanitise first); returns `None` for an
    /// empty slice or more than `u32::MAX` points.
    pub fn build(points: &[Point3<f32>]) -> Option<Self> {
        if points.is_empty() || points.len() > u32::MAX as usize {
            return None;
        }
        let mut order: Vec<u32> = (0..points.len() as u32).collect();
        let mut tree = Self {
            nodes: Vec::with_capacity(2 * points.len().div_ceil(LEAF)),
            leaves: Vec::with_capacity(points.len().div_ceil(LEAF)),
            len: points.len(),
        };
        tree.split(points, &mut order);
        Some(tree)
    }

    /// Builds the tree and renumbers its items in leaf order: item j is point `order[j]` of
    /// `points`, and points of one leaf are consecutive items. Data kept per point in that order
    /// (`PointCloud::select(&order)`) is then read near where the search reads its leaves: ICP
    /// fetching a correspondence's point and normal from a map stored in scan order misses the
    /// cache far more often. The searches' answers are the same points as from [`Self::build`].
    pub fn build_in_leaf_order(points: &[Point3<f32>]) -> Option<(Self, Vec<usize>)> {
        let mut tree = Self::build(points)?;
        let mut order = Vec::with_capacity(points.len());
        for leaf in &mut tree.leaves {
            for slot in leaf.index.iter_mut().take_while(|i| **i != u32::MAX) {
                order.push(*slot as usize);
                *slot = (order.len() - 1) as u32;
            }
        }
        debug_assert_eq!(order.len(), points.len());
        Some((tree, order))
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Appends the subtree over `order` (indices into `points`) and returns its node number.
    /// Splits the axis of largest extent near its median, at a multiple of [`LEAF`] points.
    fn split(&mut self, points: &[Point3<f32>], order: &mut [u32]) -> u32 {
        let node = self.nodes.len() as u32;
        if order.len() <= LEAF {
            let mut leaf = Leaf {
                x: [f32::INFINITY; LEAF],
                y: [f32::INFINITY; LEAF],
                z: [f32::INFINITY; LEAF],
                index: [u32::MAX; LEAF],
            };
            for (slot, &i) in order.iter().enumerate() {
                let p = &points[i as usize];
                (leaf.x[slot], leaf.y[slot], leaf.z[slot]) = (p.x, p.y, p.z);
                leaf.index[slot] = i;
            }
            self.nodes.push(Node {
                split: 0.0,
                axis: LEAF_NODE,
                children: [self.leaves.len() as u32, 0],
            });
            self.leaves.push(leaf);
            return node;
        }
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for &i in order.iter() {
            let p = &points[i as usize];
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let axis = (0..3)
            .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
            .expect("three axes");
        // The lower half gets the first ⌈leaves / 2⌉ leaves' worth of points, so every leaf but
        // the last of the tree is full.
        let mid = LEAF * order.len().div_ceil(LEAF).div_ceil(2);
        order.select_nth_unstable_by(mid, |&a, &b| {
            points[a as usize][axis].total_cmp(&points[b as usize][axis])
        });
        // Everything before `mid` is ≤ the split, everything from it on ≥: the bound
        // |q − split| holds for either side, ties on the plane included.
        let split = points[order[mid] as usize][axis];
        self.nodes.push(Node {
            split,
            axis: axis as u32,
            children: [0, 0],
        });
        let (below, above) = order.split_at_mut(mid);
        let below = self.split(points, below);
        let above = self.split(points, above);
        self.nodes[node as usize].children = [below, above];
        node
    }

    /// The nearest indexed point to `query`.
    #[inline]
    pub fn nearest(&self, query: &[f32; 3]) -> Neighbour {
        self.search::<false>(query).first
    }

    /// The two nearest indexed points to `query`, closest first.
    #[inline]
    pub fn nearest_two(&self, query: &[f32; 3]) -> NearestTwo {
        self.search::<true>(query)
    }

    /// The `k` nearest indexed points to `query`, closest first (all of them when the tree holds
    /// fewer), written into `out`. Of equal distances the lower item ranks first. A query that
    /// finds nothing (NaN coordinates) gets none.
    pub fn nearest_k(&self, query: &[f32; 3], k: NonZeroUsize, out: &mut Vec<Neighbour>) {
        out.clear();
        let k = k.get().min(self.len);
        // Room for 2k candidates and one more leaf: on the stack up to k = 32.
        let mut stack = [0u64; 3 * LEAF];
        let mut heap = Vec::new();
        let keys = if k <= LEAF {
            &mut stack[..]
        } else {
            heap.resize(2 * k + LEAF, 0);
            &mut heap[..]
        };
        let mut best = Candidates {
            keys,
            len: 0,
            k,
            reach: f32::INFINITY,
        };
        self.search_k(query, &mut best);
        let found = best.write(out);
        debug_assert_eq!(found, out.len());
    }

    /// [`Self::search`]'s descent for k best: the same pruning against the k-th best so far.
    /// Written twice on purpose: one descent generic over its best-so-far made the nearest-one
    /// and nearest-two searches ~17 % slower (measured), whose two bests stay in registers here.
    #[inline]
    fn search_k(&self, q: &[f32; 3], best: &mut Candidates<'_>) {
        let mut stack = [Pending {
            node: 0,
            bound: 0.0,
            offset: [0.0; 3],
        }; STACK];
        let mut depth = 1;
        while depth > 0 {
            depth -= 1;
            let Pending {
                mut node,
                bound,
                offset,
            } = stack[depth];
            if bound >= best.reach {
                continue;
            }
            loop {
                let n = self.nodes[node as usize];
                if n.axis == LEAF_NODE {
                    let leaf = &self.leaves[n.children[0] as usize];
                    let (d, min) = leaf_distances(leaf, q);
                    if min < best.reach {
                        best.add_leaf(&d, &leaf.index);
                    }
                    break;
                }
                let axis = n.axis as usize;
                let diff = q[axis] - n.split;
                let (near, far) = if diff < 0.0 {
                    (n.children[0], n.children[1])
                } else {
                    (n.children[1], n.children[0])
                };
                let far_bound = bound - offset[axis] * offset[axis] + diff * diff;
                if far_bound < best.reach {
                    let mut far_offset = offset;
                    far_offset[axis] = diff;
                    stack[depth] = Pending {
                        node: far,
                        bound: far_bound,
                        offset: far_offset,
                    };
                    depth += 1;
                }
                node = near;
            }
        }
    }

    /// Depth-first search, nearer child first, pruning a subtree whose lower bound on the
    /// squared distance (Arya & Mount's incremental distance to its cell) is no better than the
    /// current best (`TWO`: second best).
    #[inline]
    fn search<const TWO: bool>(&self, q: &[f32; 3]) -> NearestTwo {
        let mut best = [(f32::INFINITY, u32::MAX); 2];
        // The root (node 0) first, at distance 0 from its cell.
        let mut stack = [Pending {
            node: 0,
            bound: 0.0,
            offset: [0.0; 3],
        }; STACK];
        let mut depth = 1;
        while depth > 0 {
            depth -= 1;
            let Pending {
                mut node,
                bound,
                offset,
            } = stack[depth];
            let reach = if TWO { best[1].0 } else { best[0].0 };
            if bound >= reach {
                continue;
            }
            loop {
                let n = self.nodes[node as usize];
                if n.axis == LEAF_NODE {
                    scan_leaf::<TWO>(&self.leaves[n.children[0] as usize], q, &mut best);
                    break;
                }
                let axis = n.axis as usize;
                let diff = q[axis] - n.split;
                let (near, far) = if diff < 0.0 {
                    (n.children[0], n.children[1])
                } else {
                    (n.children[1], n.children[0])
                };
                let far_bound = bound - offset[axis] * offset[axis] + diff * diff;
                let reach = if TWO { best[1].0 } else { best[0].0 };
                if far_bound < reach {
                    let mut far_offset = offset;
                    far_offset[axis] = diff;
                    stack[depth] = Pending {
                        node: far,
                        bound: far_bound,
                        offset: far_offset,
                    };
                    depth += 1;
                }
                // The near cell keeps the parent's offsets.
                node = near;
            }
        }
        let neighbour = |(d, i): (f32, u32)| Neighbour {
            index: i as usize,
            distance_squared: d,
        };
        // A query that finds nothing (NaN coordinates, or so far out that every squared distance
        // overflows) gets point 0 at infinity, as from kiddo: a valid index that no
        // correspondence gate accepts.
        let first = if best[0].1 == u32::MAX {
            (f32::INFINITY, 0)
        } else {
            best[0]
        };
        NearestTwo {
            first: neighbour(first),
            second: (best[1].1 != u32::MAX).then(|| neighbour(best[1])),
        }
    }
}

/// A subtree still to search: its root, the lower bound on the squared distance to its cell and
/// the per-axis offsets that bound is made of.
#[derive(Clone, Copy)]
struct Pending {
    node: u32,
    bound: f32,
    offset: [f32; 3],
}

/// Candidates for the k best of a k-nearest search: the squared distance's bits (non-negative
/// floats order as their bits do) above the item, so that one integer sort ranks by distance and
/// then by item. A leaf's points are appended without branching, those no closer than `reach`
/// overwritten by the next; when the buffer is full, or first holds k, it is sorted and cut to
/// the k best, whose last sets `reach`. Against keeping the k best sorted by insertion, this is
/// ~1.3× faster at k = 20 (its insertions' unpredictable branches were most of the search).
struct Candidates<'a> {
    keys: &'a mut [u64],
    len: usize,
    k: usize,
    /// The k-th best squared distance once k are known, else infinity: what a point or cell
    /// must beat.
    reach: f32,
}

impl Candidates<'_> {
    #[inline(always)]
    fn add_leaf(&mut self, distance: &[f32; LEAF], index: &[u32; LEAF]) {
        let mut len = self.len;
        for (&d, &i) in distance.iter().zip(index) {
            self.keys[len] = (u64::from(d.to_bits()) << 32) | u64::from(i);
            len += usize::from(d < self.reach);
        }
        self.len = len;
        if len + LEAF > self.keys.len() || (self.reach == f32::INFINITY && len >= self.k) {
            self.cut();
        }
    }

    /// Sorts the candidates and keeps the k best.
    fn cut(&mut self) {
        self.keys[..self.len].sort_unstable();
        if self.len >= self.k {
            self.len = self.k;
            self.reach = f32::from_bits((self.keys[self.k - 1] >> 32) as u32);
        }
    }

    /// Writes the best (at most k) into `out`, closest first, and returns how many.
    fn write(&mut self, out: &mut Vec<Neighbour>) -> usize {
        self.cut();
        out.extend(self.keys[..self.len].iter().map(|&key| Neighbour {
            index: key as u32 as usize,
            distance_squared: f32::from_bits((key >> 32) as u32),
        }));
        self.len
    }
}

/// The leaf's 32 squared distances (padding: infinity) and their minimum.
#[inline(always)]
fn leaf_distances(leaf: &Leaf, q: &[f32; 3]) -> ([f32; LEAF], f32) {
    // Eight running minima, one per lane of two SSE registers, then theirs.
    const LANES: usize = 8;
    let mut d = [0.0f32; LEAF];
    let mut lanes = [f32::INFINITY; LANES];
    for c in 0..LEAF / LANES {
        for (j, lane) in lanes.iter_mut().enumerate() {
            let i = c * LANES + j;
            let dx = leaf.x[i] - q[0];
            let dy = leaf.y[i] - q[1];
            let dz = leaf.z[i] - q[2];
            let v = dx * dx + dy * dy + dz * dz;
            d[i] = v;
            *lane = if v < *lane { v } else { *lane };
        }
    }
    let mut min = f32::INFINITY;
    for &v in &lanes {
        min = if v < min { v } else { min };
    }
    (d, min)
}

/// Only a leaf with something better than the current best (second best) is looked at lane by
/// lane. A lane ties with the best only if strictly closer, so the first of equal points found
/// stays.
#[inline(always)]
fn scan_leaf<const TWO: bool>(leaf: &Leaf, q: &[f32; 3], best: &mut [(f32, u32); 2]) {
    let (d, min) = leaf_distances(leaf, q);
    let reach = if TWO { best[1].0 } else { best[0].0 };
    if min >= reach {
        return;
    }
    if TWO {
        for (i, &v) in d.iter().enumerate() {
            if v < best[1].0 {
                let item = (v, leaf.index[i]);
                if v < best[0].0 {
                    best[1] = best[0];
                    best[0] = item;
                } else {
                    best[1] = item;
                }
            }
        }
    } else {
        let lane = d
            .iter()
            .position(|&v| v == min)
            .expect("the minimum is a lane");
        best[0] = (min, leaf.index[lane]);
    }
}

#[cfg(test)]
mod tests {
    use std::num::NonZeroUsize;

    use nalgebra::Point3;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::{RngExt, SeedableRng};

    use super::{NearestTree, Neighbour};

    fn random_points(n: usize, half: f32, rng: &mut Xoshiro256PlusPlus) -> Vec<Point3<f32>> {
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
    fn lattice_with_piles(pile: usize) -> Vec<Point3<f32>> {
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
    fn brute_force(points: &[Point3<f32>], q: &Point3<f32>) -> Vec<(f64, usize)> {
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

    fn check_ranked(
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

    /// Both queries against the brute-force ranking: the nearest, and the two nearest as
    /// distinct points closest first (ties may swap indices, not distances).
    fn check(points: &[Point3<f32>], queries: &[Point3<f32>]) {
        let tree = NearestTree::build(points).unwrap();
        assert_eq!(tree.len(), points.len());
        for q in queries {
            let all = brute_force(points, q);
            let one = tree.nearest(&[q.x, q.y, q.z]);
            check_ranked(points, q, &[one], 1, &all);
            let two = tree.nearest_two(&[q.x, q.y, q.z]);
            assert_eq!(two.first.distance_squared, one.distance_squared);
            let got: Vec<_> = std::iter::once(two.first).chain(two.second).collect();
            check_ranked(points, q, &got, points.len().min(2), &all);
        }
    }

    #[test]
    fn nearest_and_nearest_two_match_brute_force() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(21);
        // Sizes around a leaf (32), an odd split (33 = 32 + 1), and a few levels deep.
        for n in [1, 2, 31, 32, 33, 65, 500, 3000] {
            let points = random_points(n, 10.0, &mut rng);
            let mut queries = random_points(120, 13.0, &mut rng);
            queries.extend(points.iter().step_by(n.div_ceil(20)).copied());
            check(&points, &queries);
        }
    }

    /// Voxel centroids on a lattice (ties on every split plane) and piles of identical points
    /// larger than a leaf.
    #[test]
    fn exact_on_lattices_and_repeated_points() {
        let points = lattice_with_piles(70);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(22);
        let mut queries = random_points(150, 4.0, &mut rng);
        queries.extend(points.iter().step_by(7).copied());
        check(&points, &queries);
        // On a pile the two nearest are two distinct copies at distance 0.
        let tree = NearestTree::build(&points).unwrap();
        let two = tree.nearest_two(&[-3.0, 0.0, 0.0]);
        let second = two.second.unwrap();
        assert_eq!(
            (two.first.distance_squared, second.distance_squared),
            (0.0, 0.0)
        );
        assert_ne!(two.first.index, second.index);
    }

    /// A scan-sized tree (many levels, most subtrees pruned): the two smallest distances of a
    /// linear scan, for queries near the points and far outside them.
    #[test]
    fn deep_trees_prune_nothing_they_need() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(23);
        let points = random_points(20_000, 30.0, &mut rng);
        let tree = NearestTree::build(&points).unwrap();
        for q in random_points(300, 40.0, &mut rng) {
            let mut d: Vec<f64> = points
                .iter()
                .map(|p| (p.cast::<f64>() - q.cast::<f64>()).norm_squared())
                .collect();
            d.select_nth_unstable_by(1, f64::total_cmp);
            let (first, second) = (d[0].min(d[1]), d[0].max(d[1]));
            let two = tree.nearest_two(&[q.x, q.y, q.z]);
            let close = |a: f32, b: f64| (a as f64 - b).abs() <= 1e-5 * b.max(1e-6);
            assert!(close(two.first.distance_squared, first), "{q:?}");
            assert!(close(two.second.unwrap().distance_squared, second), "{q:?}");
        }
    }

    #[test]
    fn a_query_that_finds_nothing_gets_a_valid_index_at_infinity() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(24);
        let tree = NearestTree::build(&random_points(100, 1.0, &mut rng)).unwrap();
        for q in [[f32::NAN, 0.0, 0.0], [3e19, 0.0, 0.0]] {
            let one = tree.nearest(&q);
            assert_eq!(
                (one.index, one.distance_squared),
                (0, f32::INFINITY),
                "{q:?}"
            );
            let two = tree.nearest_two(&q);
            assert_eq!(two.first, one);
            assert_eq!(two.second, None);
        }
    }

    #[test]
    fn one_point_has_no_second_and_nothing_is_no_tree() {
        assert!(NearestTree::build(&[]).is_none());
        let tree = NearestTree::build(&[Point3::new(1.0f32, 2.0, 3.0)]).unwrap();
        let two = tree.nearest_two(&[1.0, 2.0, 5.0]);
        assert_eq!((two.first.index, two.first.distance_squared), (0, 4.0));
        assert_eq!(two.second, None);
        assert!(!tree.is_empty());
    }

    #[test]
    fn nearest_k_matches_brute_force() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(12);
        let points = random_points(2000, 10.0, &mut rng);
        let tree = NearestTree::build(&points).unwrap();
        assert_eq!(tree.len(), 2000);
        assert!(!tree.is_empty());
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
            let k = [1, 2, 5, 20, 32, 33, 120][n % 7];
            tree.nearest_k(&[q.x, q.y, q.z], NonZeroUsize::new(k).unwrap(), &mut out);
            let want = brute_force(&points, q);
            check_ranked(&points, q, &out, k, &want);
        }
    }

    /// Voxel centroids sit on a lattice (ties along every axis) and scans repeat points: the
    /// tree's splits and pruning stay exact there, and a pile of identical points larger than a
    /// leaf is one leaf.
    #[test]
    fn nearest_k_is_exact_on_lattices_and_repeated_points() {
        let points = lattice_with_piles(40);
        let tree = NearestTree::build(&points).unwrap();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(14);
        let mut queries = random_points(150, 4.0, &mut rng);
        queries.extend(points.iter().step_by(7).copied());
        let mut out = Vec::new();
        for (n, q) in queries.iter().enumerate() {
            let k = [1, 2, 3, 16, 17, 20, 45, 60][n % 8];
            tree.nearest_k(&[q.x, q.y, q.z], NonZeroUsize::new(k).unwrap(), &mut out);
            check_ranked(&points, q, &out, k, &brute_force(&points, q));
        }
    }

    #[test]
    fn nearest_k_beyond_the_point_count_returns_all() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(13);
        let points = random_points(7, 1.0, &mut rng);
        let tree = NearestTree::build(&points).unwrap();
        let q = Point3::new(0.1f32, -0.2, 0.3);
        let mut out = Vec::new();
        tree.nearest_k(&[q.x, q.y, q.z], NonZeroUsize::new(20).unwrap(), &mut out);
        check_ranked(&points, &q, &out, points.len(), &brute_force(&points, &q));
    }

    #[test]
    fn single_point_and_empty_slices() {
        assert!(NearestTree::build(&[]).is_none());
        let one = [Point3::new(1.0f32, 2.0, 3.0)];
        let tree = NearestTree::build(&one).unwrap();
        let mut out = Vec::new();
        tree.nearest_k(&[0.0, 0.0, 0.0], NonZeroUsize::new(3).unwrap(), &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].index, 0);
        assert_eq!(out[0].distance_squared, 14.0);
    }

    #[test]
    fn nearest_k_of_a_nan_query_is_empty() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(15);
        let tree = NearestTree::build(&random_points(100, 1.0, &mut rng)).unwrap();
        let mut out = vec![Neighbour {
            index: 3,
            distance_squared: 1.0,
        }];
        for k in [5, 40] {
            tree.nearest_k(
                &[f32::NAN, 0.0, 0.0],
                NonZeroUsize::new(k).unwrap(),
                &mut out,
            );
            assert!(out.is_empty(), "{out:?}");
        }
    }

    /// Renumbered in leaf order: `order` is a permutation, and every search over the renumbered
    /// tree answers items of the reordered points, exactly as the brute force over them.
    #[test]
    fn leaf_order_renumbers_items_into_a_permutation_of_the_points() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(16);
        let points = random_points(1000, 5.0, &mut rng);
        let (tree, order) = NearestTree::build_in_leaf_order(&points).unwrap();
        let mut seen = order.clone();
        seen.sort_unstable();
        assert_eq!(seen, (0..points.len()).collect::<Vec<_>>());
        assert_ne!(order, seen, "1000 random points already in leaf order");
        let reordered: Vec<_> = order.iter().map(|&i| points[i]).collect();
        let mut out = Vec::new();
        for q in random_points(60, 6.0, &mut rng) {
            let all = brute_force(&reordered, &q);
            let query = [q.x, q.y, q.z];
            check_ranked(&reordered, &q, &[tree.nearest(&query)], 1, &all);
            tree.nearest_k(&query, NonZeroUsize::new(20).unwrap(), &mut out);
            check_ranked(&reordered, &q, &out, 20, &all);
        }
    }
}
