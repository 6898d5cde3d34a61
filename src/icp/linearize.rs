//! Correspondences and the Gauss-Newton normal equations of point-to-plane ICP.
//!
//! For a source point p, the current estimate T = target_from_source = (R, t), its nearest target
//! point m with normal n: the scalar residual is r = nᵀ(R p + t − m). Under the right perturbation
//! `T·Exp(δ)`, `δ = [δρ; δφ]`, `R p + t` moves by `R δρ − R[p]× δφ`, so
//!
//!   ∂r/∂δ = J = [ Rᵀn ; p × Rᵀn ]      (1×6, translation first)
//!
//! and the weighted normal equations are H = Σ w JᵀJ, g = Σ w Jᵀ r (KISS-ICP / small_gicp write
//! the same for point-to-plane, ours with the scalar nᵀr residual).
//!
//! Correspondences come from [`super::correspondences`] (with a cache across iterations) or from a
//! plain nearest-neighbour search (one-off linearisations).
//!
//! Determinism: the source is cut into fixed chunks of [`CHUNK`] points; each chunk is summed in
//! order, and the chunk sums are added in chunk order — the same floating-point operations in the
//! same order whatever the number of threads.

use nalgebra::{Matrix6, Point3, Vector6};
use rayon::prelude::*;

use super::correspondences::{CorrespondenceCache, Memory, nearest_cached};
use super::{IcpConfig, Target};
use crate::geometry::Se3;

/// Source points per partial sum (fixed, so results do not depend on the thread count).
pub const CHUNK: usize = 256;

/// The normal equations at one pose, with the statistics of its correspondences.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalEquations {
    /// H = Σ w JᵀJ (6×6, translation first).
    pub hessian: Matrix6<f64>,
    /// g = Σ w Jᵀ r.
    pub gradient: Vector6<f64>,
    /// Σ r² over inliers (unweighted, m²).
    pub sum_squared: f64,
    /// Σ w r² over inliers.
    pub weighted_sum_squared: f64,
    /// Σ ‖p‖² of the inlier source points (m²): the lever arm that scales rotation against
    /// translation in [`super::registration::hessian_covariance`].
    pub sum_range_squared: f64,
    /// Correspondences within the maximum distance (to a planar target point when so configured).
    pub inliers: usize,
}

#[derive(Clone, Copy)]
struct Partial {
    h: [f64; 21],
    g: [f64; 6],
    sum_sq: f64,
    wsum_sq: f64,
    range_sq: f64,
    inliers: usize,
}

impl Partial {
    const ZERO: Partial = Partial {
        h: [0.0; 21],
        g: [0.0; 6],
        sum_sq: 0.0,
        wsum_sq: 0.0,
        range_sq: 0.0,
        inliers: 0,
    };

    fn add(&mut self, o: &Partial) {
        for (a, b) in self.h.iter_mut().zip(o.h.iter()) {
            *a += b;
        }
        for (a, b) in self.g.iter_mut().zip(o.g.iter()) {
            *a += b;
        }
        self.sum_sq += o.sum_sq;
        self.wsum_sq += o.wsum_sq;
        self.range_sq += o.range_sq;
        self.inliers += o.inliers;
    }
}

/// Builds the normal equations of `source` (points in the source frame) against `target` at
/// `target_from_source`, searching every correspondence afresh.
pub fn linearize(
    source: &[Point3<f32>],
    target: &Target,
    target_from_source: &Se3,
    config: &IcpConfig,
) -> NormalEquations {
    let max_d2 = config.max_correspondence_distance * config.max_correspondence_distance;
    let chunk = |c: &[Point3<f32>]| {
        accumulate(c, target, target_from_source, config, |_, q| {
            let nn = target.index.nearest(&[q.x as f32, q.y as f32, q.z as f32]);
            let m = target.points[nn.index].coords.cast::<f64>();
            let d2 = (q - m).norm_squared();
            (d2 <= max_d2).then_some((nn.index, d2))
        })
    };
    let total = if config.parallel {
        sum(source.par_chunks(CHUNK).map(chunk).collect())
    } else {
        sum(source.chunks(CHUNK).map(chunk).collect())
    };
    total.into_equations()
}

/// Like [`linearize`], reusing and updating `cache` (one memory per source point, see
/// [`super::correspondences`]); same result, far fewer tree searches once ICP has settled.
pub fn linearize_cached(
    source: &[Point3<f32>],
    target: &Target,
    target_from_source: &Se3,
    config: &IcpConfig,
    cache: &mut CorrespondenceCache,
) -> NormalEquations {
    assert_eq!(
        cache.memory.len(),
        source.len(),
        "one cache entry per source point"
    );
    let max_d = config.max_correspondence_distance;
    let max_d2 = max_d * max_d;
    let chunk = |(c, mem): (&[Point3<f32>], &mut [Memory])| {
        accumulate(c, target, target_from_source, config, |i, q| {
            nearest_cached(target, q, max_d, &mut mem[i]).filter(|&(_, d2)| d2 <= max_d2)
        })
    };
    let total = if config.parallel {
        sum(source
            .par_chunks(CHUNK)
            .zip(cache.memory.par_chunks_mut(CHUNK))
            .map(chunk)
            .collect())
    } else {
        sum(source
            .chunks(CHUNK)
            .zip(cache.memory.chunks_mut(CHUNK))
            .map(chunk)
            .collect())
    };
    total.into_equations()
}

/// Adds chunk sums in chunk order.
fn sum(partials: Vec<Partial>) -> Partial {
    partials.iter().fold(Partial::ZERO, |mut acc, p| {
        acc.add(p);
        acc
    })
}

impl Partial {
    fn into_equations(self) -> NormalEquations {
        let mut hessian = Matrix6::zeros();
        let mut k = 0;
        for i in 0..6 {
            for j in i..6 {
                hessian[(i, j)] = self.h[k];
                hessian[(j, i)] = self.h[k];
                k += 1;
            }
        }
        NormalEquations {
            hessian,
            gradient: Vector6::from_column_slice(&self.g),
            sum_squared: self.sum_sq,
            weighted_sum_squared: self.wsum_sq,
            sum_range_squared: self.range_sq,
            inliers: self.inliers,
        }
    }
}

/// Sums one chunk. `correspond(i, q)` gives the target point for source point i of the chunk at
/// q (target frame) with its squared distance, or `None` for an outlier.
fn accumulate(
    points: &[Point3<f32>],
    target: &Target,
    target_from_source: &Se3,
    config: &IcpConfig,
    mut correspond: impl FnMut(usize, &nalgebra::Vector3<f64>) -> Option<(usize, f64)>,
) -> Partial {
    let r_mat = target_from_source.rotation.matrix();
    let t = &target_from_source.translation;
    let mut acc = Partial::ZERO;
    for (i, p) in points.iter().enumerate() {
        let p = p.coords.cast::<f64>();
        let q = r_mat * p + t;
        let Some((nearest, _)) = correspond(i, &q) else {
            continue;
        };
        if config.skip_nonplanar_targets && !target.planar[nearest] {
            continue;
        }
        let m = target.points[nearest].coords.cast::<f64>();
        let n = target.normals[nearest].cast::<f64>();
        let r = n.dot(&(q - m));
        let nb = r_mat.tr_mul(&n);
        let pxn = p.cross(&nb);
        let j = [nb.x, nb.y, nb.z, pxn.x, pxn.y, pxn.z];
        let w = config.kernel.weight(r);
        let mut k = 0;
        for a in 0..6 {
            let wa = w * j[a];
            for jb in &j[a..] {
                acc.h[k] += wa * jb;
                k += 1;
            }
            acc.g[a] += wa * r;
        }
        acc.sum_sq += r * r;
        acc.wsum_sq += w * r * r;
        acc.range_sq += p.norm_squared();
        acc.inliers += 1;
    }
    acc
}
