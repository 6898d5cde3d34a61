//! Scan → the model's `points` input: exactly N points, sensor frame, metres (DESIGN §5).
//!
//! The same code makes the training set (`scancov export`) and feeds the ONNX model on the
//! server, configured there from the model's metadata ([`Preprocess::from_metadata`]), so the
//! preprocessing exists once. [`Preprocess::apply`] runs, in order:
//!
//! 1. **sanitize** — drop points with a non-finite coordinate and points at the origin
//!    ([`crate::cloud::crop::sanitize`]);
//! 2. **range crop** — keep points with ‖p‖ ≤ `max_range` (inclusive);
//! 3. **voxel filter** — when `voxel_size > 0`, one centroid per voxel, voxels in sorted key
//!    order ([`crate::cloud::voxel::voxel_downsample`]); `voxel_size = 0` skips it;
//! 4. **choose N = `num_points` points** out of the M left:
//!    - `fps`: farthest point sampling. It starts at the point nearest the centroid of the M
//!      points (mean in f64; ties → lowest index), then repeatedly takes the point whose
//!      squared distance (f32) to the chosen set is largest (ties → lowest index; points already
//!      chosen are never taken again while others remain, so duplicates come last). The output
//!      keeps selection order: its first k points are the FPS sample of size k, which PointNet++
//!      centroids rely on. At most O(N·M), usually far less: blocks of points too far
//!      from a new pick to change are skipped, exactly ([`farthest_point_order`]).
//!    - `random`: a uniform choice without replacement — a partial Fisher–Yates shuffle driven by
//!      `Xoshiro256PlusPlus::seed_from_u64(seed)` (one `random_range(i..M)` draw on u64 per pick),
//!      in the order drawn. The same seed and the same points give the same sample.
//! 5. **fewer than N points (M < N)**: all M points in selection order (the full FPS order, or a
//!    full shuffle), then repeated cyclically, `out[j] = chosen[j mod M]` — deterministic, every
//!    point appears ⌊N/M⌋ or ⌈N/M⌉ times, never zero-padded. No point left is an error
//!    ([`PreprocessError::Empty`]) that says which step removed them.
//!
//! Points are never normalised here: any centring or scaling happens inside the model's graph.

use std::collections::HashMap;
use std::fmt;
use std::str::FromStr;

use nalgebra::Point3;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::cloud::PointCloud;
use crate::cloud::voxel::{VoxelError, voxel_downsample};

/// ONNX `metadata_props` keys read by [`Preprocess::from_metadata`] (DESIGN §5).
pub const KEY_NUM_POINTS: &str = "scancov.num_points";
pub const KEY_VOXEL_SIZE: &str = "scancov.voxel_size";
pub const KEY_SAMPLING: &str = "scancov.sampling";
pub const KEY_MAX_RANGE: &str = "scancov.max_range";
/// Optional: the seed of `random` sampling. Absent means [`DEFAULT_SEED`].
pub const KEY_SEED: &str = "scancov.seed";

/// The seed used when the model metadata does not name one (0). Fixed, so a server answers the
/// same scan with the same sample every time.
pub const DEFAULT_SEED: u64 = 0;

/// A scan given to a model needs at least this many valid points within the model's
/// `max_range` (before the voxel filter); the server answers fewer with INVALID_ARGUMENT.
pub const MIN_SCAN_POINTS: usize = 100;

/// Largest `num_points` accepted (2^24), so a bad metadata value cannot ask for gigabytes.
pub const MAX_NUM_POINTS: usize = 1 << 24;

/// How the N points are chosen from what is left after the filters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sampling {
    /// Farthest point sampling, in selection order.
    Fps,
    /// Seeded uniform choice without replacement, in the order drawn.
    Random,
}

impl Sampling {
    pub fn as_str(self) -> &'static str {
        match self {
            Sampling::Fps => "fps",
            Sampling::Random => "random",
        }
    }
}

impl fmt::Display for Sampling {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Sampling {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "fps" => Ok(Sampling::Fps),
            "random" => Ok(Sampling::Random),
            _ => Err(format!(
                "unknown sampling `{s}` (expected `fps` or `random`)"
            )),
        }
    }
}

/// Why a scan could not be turned into a model input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PreprocessError {
    #[error("invalid preprocessing parameters: {0}")]
    Invalid(String),
    /// Nothing survived the filters; the message says which step removed the points.
    #[error("no points left after preprocessing: {0}")]
    Empty(String),
    /// Fewer valid points within `max_range` than the caller's minimum.
    #[error(
        "only {} of the scan's {} points are usable (non-finite: {}, at the origin: {}, beyond \
         max_range {max_range} m: {}); at least {min} are needed",
        counts.in_range, counts.input, counts.non_finite, counts.at_origin, counts.beyond_range
    )]
    TooFew {
        counts: Box<PointCounts>,
        min: usize,
        max_range: f64,
    },
    #[error("voxel filter: {0}")]
    Voxel(#[from] VoxelError),
}

/// How many points each step of [`Preprocess::apply_counted`] saw or removed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct PointCounts {
    /// Points in the scan.
    pub input: usize,
    /// Dropped: a coordinate is NaN or infinite.
    pub non_finite: usize,
    /// Dropped: exactly (0, 0, 0), how many drivers mark "no return".
    pub at_origin: usize,
    /// Dropped: farther than `max_range`.
    pub beyond_range: usize,
    /// Valid points within `max_range`.
    pub in_range: usize,
    /// Left after the voxel filter (= `in_range` without one).
    pub after_voxel: usize,
    /// Distinct points in the model input (min(N, after_voxel); the rest are repeats).
    pub distinct: usize,
}

/// A model input and how it was made.
#[derive(Debug, Clone, PartialEq)]
pub struct Prepared {
    /// Exactly `num_points` points.
    pub points: Vec<[f32; 3]>,
    pub counts: PointCounts,
}

/// The preprocessing parameters a model declares (and an export records in its manifest).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Preprocess {
    /// N: points per scan in the output, 1 ≤ N ≤ 2^24.
    pub num_points: usize,
    /// Voxel edge (m), finite and ≥ 0; 0 disables the voxel filter.
    pub voxel_size: f64,
    /// Points farther than this from the sensor are dropped (m). Finite and > 0: "no limit" is
    /// written as a range beyond the sensor's reach (e.g. 1000), because JSON (the export
    /// manifest) cannot hold an infinity.
    pub max_range: f64,
    pub sampling: Sampling,
    /// Seed of `random` sampling (unused by `fps`).
    pub seed: u64,
}

impl Preprocess {
    /// Rejects parameters [`Preprocess::apply`] cannot run with, naming the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.num_points == 0 {
            return Err("num_points must be ≥ 1, got 0".into());
        }
        if self.num_points > MAX_NUM_POINTS {
            return Err(format!(
                "num_points must be ≤ {MAX_NUM_POINTS}, got {}",
                self.num_points
            ));
        }
        let v = self.voxel_size;
        if !(v.is_finite() && v >= 0.0) {
            return Err(format!(
                "voxel_size must be finite and ≥ 0 m (0 = no voxel filter), got {v}"
            ));
        }
        if v > 0.0 && !((v as f32) > 0.0 && (v as f32).is_finite()) {
            return Err(format!(
                "voxel_size {v} m is not representable as a 32-bit float"
            ));
        }
        let r = self.max_range;
        if !(r.is_finite() && r > 0.0) {
            return Err(format!(
                "max_range must be finite and > 0 m, got {r} (for no limit use a range beyond \
                 the sensor's reach, e.g. 1000)"
            ));
        }
        Ok(())
    }

    /// Exactly `num_points` points of `cloud` (sensor frame, metres), by the steps of the module
    /// documentation. Deterministic: the same cloud and parameters give the same bits.
    pub fn apply(&self, cloud: &PointCloud) -> Result<Vec<[f32; 3]>, PreprocessError> {
        Ok(self.apply_counted(cloud, 1)?.points)
    }

    /// [`Preprocess::apply`], also saying how many points each step removed, and refusing a scan
    /// with fewer than `min_points` valid points inside `max_range` (before the voxel filter) —
    /// the server's guard against answering for a scan that holds almost nothing.
    pub fn apply_counted(
        &self,
        cloud: &PointCloud,
        min_points: usize,
    ) -> Result<Prepared, PreprocessError> {
        self.validate().map_err(PreprocessError::Invalid)?;
        let (points, counts) = self.filter(cloud)?;
        if counts.in_range < min_points {
            return Err(PreprocessError::TooFew {
                counts: Box::new(counts),
                min: min_points,
                max_range: self.max_range,
            });
        }
        let k = self.num_points.min(points.len());
        let chosen = match self.sampling {
            Sampling::Fps => farthest_point_order(&points, k),
            Sampling::Random => random_order(points.len(), k, self.seed),
        };
        debug_assert_eq!(chosen.len(), k);
        let points = (0..self.num_points)
            .map(|j| points[chosen[j % k]])
            .collect();
        Ok(Prepared {
            points,
            counts: PointCounts {
                distinct: k,
                ..counts
            },
        })
    }

    /// Steps 1–3 (sanitize, range crop, voxel filter); never empty on success.
    fn filter(&self, cloud: &PointCloud) -> Result<(Vec<[f32; 3]>, PointCounts), PreprocessError> {
        if cloud.is_empty() {
            return Err(PreprocessError::Empty("the scan has no points".into()));
        }
        // Steps 1 and 2 in one pass (the same tests as `sanitize` then `crop_range`).
        let hi = (self.max_range as f32) * (self.max_range as f32);
        let mut counts = PointCounts {
            input: cloud.len(),
            ..PointCounts::default()
        };
        let mut kept: Vec<Point3<f32>> = Vec::with_capacity(cloud.len());
        for p in cloud.points() {
            if !p.iter().all(|c| c.is_finite()) {
                counts.non_finite += 1;
            } else if p.x == 0.0 && p.y == 0.0 && p.z == 0.0 {
                counts.at_origin += 1;
            } else if p.coords.norm_squared() > hi {
                counts.beyond_range += 1;
            } else {
                kept.push(*p);
            }
        }
        counts.in_range = kept.len();
        let invalid = counts.non_finite + counts.at_origin;
        if invalid == cloud.len() {
            return Err(PreprocessError::Empty(format!(
                "all {} points are non-finite ({}) or at the origin ({})",
                cloud.len(),
                counts.non_finite,
                counts.at_origin
            )));
        }
        if kept.is_empty() {
            let also = if invalid > 0 {
                format!(" (and {invalid} more were non-finite or at the origin)")
            } else {
                String::new()
            };
            return Err(PreprocessError::Empty(format!(
                "all {} valid points are beyond max_range {} m{also}",
                counts.beyond_range, self.max_range
            )));
        }
        let cropped = PointCloud::new(kept);
        let reduced = if self.voxel_size > 0.0 {
            voxel_downsample(&cropped, self.voxel_size as f32)?
        } else {
            cropped
        };
        debug_assert!(!reduced.is_empty(), "a voxel filter keeps ≥ 1 point");
        counts.after_voxel = reduced.len();
        Ok((
            reduced.points().iter().map(|p| [p.x, p.y, p.z]).collect(),
            counts,
        ))
    }

    /// Reads the parameters from ONNX `metadata_props`: `scancov.num_points`,
    /// `scancov.voxel_size` (m), `scancov.sampling` (`fps` | `random`), `scancov.max_range` (m),
    /// all required, and the optional `scancov.seed` (default [`DEFAULT_SEED`]). Other keys are
    /// ignored. Errors name the key.
    pub fn from_metadata(props: &HashMap<String, String>) -> Result<Self, String> {
        let get = |key: &str| -> Result<&str, String> {
            props
                .get(key)
                .map(|v| v.trim())
                .ok_or_else(|| format!("model metadata lacks {key}"))
        };
        let num = |key: &str, what: &str| -> Result<f64, String> {
            let v = get(key)?;
            v.parse::<f64>()
                .map_err(|_| format!("{key}: `{v}` is not a number ({what})"))
        };
        let n = get(KEY_NUM_POINTS)?;
        let num_points = n
            .parse::<usize>()
            .map_err(|_| format!("{KEY_NUM_POINTS}: `{n}` is not a non-negative integer"))?;
        let voxel_size = num(KEY_VOXEL_SIZE, "metres")?;
        let max_range = num(KEY_MAX_RANGE, "metres")?;
        let sampling = get(KEY_SAMPLING)?
            .parse::<Sampling>()
            .map_err(|e| format!("{KEY_SAMPLING}: {e}"))?;
        let seed = match props.get(KEY_SEED).map(|v| v.trim()) {
            None => DEFAULT_SEED,
            Some(v) => v
                .parse::<u64>()
                .map_err(|_| format!("{KEY_SEED}: `{v}` is not a non-negative integer"))?,
        };
        let p = Preprocess {
            num_points,
            voxel_size,
            max_range,
            sampling,
            seed,
        };
        p.validate().map_err(|e| format!("scancov.{e}"))?;
        Ok(p)
    }

    /// The metadata entries [`Preprocess::from_metadata`] reads back to `self` (the seed
    /// included). Numbers use Rust's shortest round-trip formatting (`0.1`, `80`).
    pub fn to_metadata(&self) -> Vec<(String, String)> {
        vec![
            (KEY_NUM_POINTS.into(), self.num_points.to_string()),
            (KEY_VOXEL_SIZE.into(), self.voxel_size.to_string()),
            (KEY_SAMPLING.into(), self.sampling.to_string()),
            (KEY_MAX_RANGE.into(), self.max_range.to_string()),
            (KEY_SEED.into(), self.seed.to_string()),
        ]
    }
}

/// Farthest point sampling: `k ≤ points.len()` indices in selection order (see the module
/// documentation for the start and the tie rules).
///
/// Exact, and bit for bit the O(k·M) textbook loop (`dist[i] = min(dist[i], ‖p_i − q‖²)` in f32
/// after each pick q, then the largest `dist`), made fast by skipping work that loop would do
/// for nothing: the points are split into blocks of ≤ [`LEAF`] by a median k-d split, and a block
/// whose bounding box is provably no nearer to q than its largest `dist` is left alone — none of
/// its distances could shrink. Late picks have small radii and touch few blocks.
pub fn farthest_point_order(points: &[[f32; 3]], k: usize) -> Vec<usize> {
    let m = points.len();
    assert!(k <= m, "farthest point sampling of {k} out of {m} points");
    let mut order = Vec::with_capacity(k);
    if k == 0 {
        return order;
    }
    let mut blocks = Blocks::new(points);
    let mut next = nearest_to_centroid(points);
    loop {
        order.push(next);
        if order.len() == k {
            return order;
        }
        blocks.take(next, points[next]);
        next = blocks.argmax();
    }
}

/// Index of the point nearest the centroid (f64; ties → lowest index).
fn nearest_to_centroid(points: &[[f32; 3]]) -> usize {
    let mut sum = [0.0f64; 3];
    for p in points {
        for a in 0..3 {
            sum[a] += p[a] as f64;
        }
    }
    let c = sum.map(|s| s / points.len() as f64);
    let mut best = (f64::INFINITY, 0);
    for (i, p) in points.iter().enumerate() {
        let d: f64 = (0..3).map(|a| (p[a] as f64 - c[a]).powi(2)).sum();
        if d < best.0 {
            best = (d, i);
        }
    }
    best.1
}

/// Most points in one block of the FPS partition.
const LEAF: usize = 256;

/// A block is skipped only when its box lower bound, shrunk by this relative margin (far above
/// f32 rounding, ~1e-6), still reaches its largest distance — so skipping never changes a bit.
const SKIP_MARGIN: f32 = 1e-4;

/// Below this squared bound (m²) rounding is no longer relative (subnormals): never skip there.
const SKIP_FLOOR: f32 = 1e-20;

/// `(value, original index)`, larger value first, then lower index: FPS's argmax order.
fn better(a: (f32, u32), b: (f32, u32)) -> bool {
    a.0 > b.0 || (a.0 == b.0 && a.1 < b.1)
}

#[derive(Debug, Clone)]
struct Block {
    start: usize,
    end: usize,
    lo: [f32; 3],
    hi: [f32; 3],
    /// Largest `dist` in the block and its lowest original index.
    max: (f32, u32),
}

/// FPS state in block order (structure of arrays, so the distance update vectorises).
struct Blocks {
    /// Original index of each slot.
    index: Vec<u32>,
    /// Slot of each original index.
    slot: Vec<u32>,
    /// Block of each slot.
    block: Vec<u32>,
    xs: Vec<f32>,
    ys: Vec<f32>,
    zs: Vec<f32>,
    /// Squared distance to the chosen set; −1 marks a chosen point, so it loses every argmax
    /// while an unchosen point (distance ≥ 0) remains — duplicates are taken last.
    dist: Vec<f32>,
    blocks: Vec<Block>,
}

impl Blocks {
    fn new(points: &[[f32; 3]]) -> Self {
        let m = points.len();
        assert!(u32::try_from(m).is_ok(), "{m} points exceed u32 indices");
        let mut index: Vec<u32> = (0..m as u32).collect();
        let mut ranges = Vec::with_capacity(m / LEAF * 2 + 1);
        kd_split(points, &mut index, 0, &mut ranges);
        let mut slot = vec![0u32; m];
        let mut block = vec![0u32; m];
        let mut blocks = Vec::with_capacity(ranges.len());
        for (b, &(start, end)) in ranges.iter().enumerate() {
            let mut lo = [f32::INFINITY; 3];
            let mut hi = [f32::NEG_INFINITY; 3];
            let mut first = u32::MAX;
            for s in start..end {
                let i = index[s];
                slot[i as usize] = s as u32;
                block[s] = b as u32;
                first = first.min(i);
                for a in 0..3 {
                    lo[a] = lo[a].min(points[i as usize][a]);
                    hi[a] = hi[a].max(points[i as usize][a]);
                }
            }
            blocks.push(Block {
                start,
                end,
                lo,
                hi,
                max: (f32::INFINITY, first),
            });
        }
        let coord =
            |a: usize| -> Vec<f32> { index.iter().map(|&i| points[i as usize][a]).collect() };
        Self {
            xs: coord(0),
            ys: coord(1),
            zs: coord(2),
            dist: vec![f32::INFINITY; m],
            index,
            slot,
            block,
            blocks,
        }
    }

    /// Marks original point `i` (at `q`) chosen and lowers every distance to it.
    fn take(&mut self, i: usize, q: [f32; 3]) {
        let s = self.slot[i] as usize;
        self.dist[s] = -1.0;
        let own = self.block[s] as usize;
        let [qx, qy, qz] = q;
        for (b, blk) in self.blocks.iter_mut().enumerate() {
            if b != own {
                let mut lb = 0.0f32;
                for ((&lo, &hi), &qa) in blk.lo.iter().zip(&blk.hi).zip(&q) {
                    let gap = (lo - qa).max(qa - hi).max(0.0);
                    lb += gap * gap;
                }
                let all_chosen = blk.max.0 < 0.0;
                if all_chosen || (lb >= SKIP_FLOOR && lb * (1.0 - SKIP_MARGIN) >= blk.max.0) {
                    continue;
                }
            }
            let range = blk.start..blk.end;
            let (x, y, z) = (
                &self.xs[range.clone()],
                &self.ys[range.clone()],
                &self.zs[range.clone()],
            );
            let d = &mut self.dist[range.clone()];
            for l in 0..d.len() {
                let (dx, dy, dz) = (x[l] - qx, y[l] - qy, z[l] - qz);
                let e = dx * dx + dy * dy + dz * dz;
                d[l] = if e < d[l] { e } else { d[l] };
            }
            let mut best = (f32::NEG_INFINITY, u32::MAX);
            for (l, &v) in d.iter().enumerate() {
                let cand = (v, self.index[blk.start + l]);
                if better(cand, best) {
                    best = cand;
                }
            }
            blk.max = best;
        }
    }

    /// The original index of the largest distance (lowest index among equals).
    fn argmax(&self) -> usize {
        let mut best = (f32::NEG_INFINITY, u32::MAX);
        for blk in &self.blocks {
            if better(blk.max, best) {
                best = blk.max;
            }
        }
        best.1 as usize
    }
}

/// Splits `index` (slots `offset..`) at the median of its bounding box's longest axis until a
/// part holds ≤ [`LEAF`] points, appending each leaf's slot range. Ties in a coordinate are
/// broken by index, so the partition is a function of the points alone.
fn kd_split(points: &[[f32; 3]], index: &mut [u32], offset: usize, out: &mut Vec<(usize, usize)>) {
    if index.len() <= LEAF {
        out.push((offset, offset + index.len()));
        return;
    }
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for &i in index.iter() {
        for a in 0..3 {
            lo[a] = lo[a].min(points[i as usize][a]);
            hi[a] = hi[a].max(points[i as usize][a]);
        }
    }
    let mut axis = 0;
    for a in 1..3 {
        if hi[a] - lo[a] > hi[axis] - lo[axis] {
            axis = a;
        }
    }
    let mid = index.len() / 2;
    index.select_nth_unstable_by(mid, |&a, &b| {
        points[a as usize][axis]
            .total_cmp(&points[b as usize][axis])
            .then(a.cmp(&b))
    });
    let (left, right) = index.split_at_mut(mid);
    kd_split(points, left, offset, out);
    kd_split(points, right, offset + mid, out);
}

/// The textbook O(k·M) loop [`farthest_point_order`] must equal bit for bit (tests only).
#[cfg(test)]
fn farthest_point_order_plain(points: &[[f32; 3]], k: usize) -> Vec<usize> {
    let m = points.len();
    let mut dist = vec![f32::INFINITY; m];
    let mut order = vec![nearest_to_centroid(points)];
    dist[order[0]] = -1.0;
    while order.len() < k {
        let q = points[*order.last().unwrap()];
        let mut best = (f32::NEG_INFINITY, 0);
        for i in 0..m {
            let (dx, dy, dz) = (
                points[i][0] - q[0],
                points[i][1] - q[1],
                points[i][2] - q[2],
            );
            let e = dx * dx + dy * dy + dz * dz;
            if e < dist[i] {
                dist[i] = e;
            }
            if dist[i] > best.0 {
                best = (dist[i], i);
            }
        }
        order.push(best.1);
        dist[best.1] = -1.0;
    }
    order.truncate(k);
    order
}

/// `k ≤ m` distinct indices of `0..m`, uniformly without replacement, in the order drawn
/// (partial Fisher–Yates on a seeded Xoshiro256++).
pub fn random_order(m: usize, k: usize, seed: u64) -> Vec<usize> {
    assert!(k <= m, "random choice of {k} out of {m} points");
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut idx: Vec<usize> = (0..m).collect();
    for i in 0..k {
        let j = rng.random_range(i as u64..m as u64) as usize;
        idx.swap(i, j);
    }
    idx.truncate(k);
    idx
}

#[cfg(test)]
mod tests {
    use std::collections::{HashMap, HashSet};

    use super::*;

    fn params(num_points: usize, sampling: Sampling) -> Preprocess {
        Preprocess {
            num_points,
            voxel_size: 0.0,
            max_range: 100.0,
            sampling,
            seed: 3,
        }
    }

    fn cloud(points: &[[f32; 3]]) -> PointCloud {
        PointCloud::new(
            points
                .iter()
                .map(|p| Point3::new(p[0], p[1], p[2]))
                .collect(),
        )
    }

    /// An `n × n` grid in the z = 1 plane, spacing 1 m, row by row.
    fn grid(n: usize) -> Vec<[f32; 3]> {
        let mut v = Vec::new();
        for i in 0..n {
            for j in 0..n {
                v.push([i as f32 - n as f32 / 2.0, j as f32 - n as f32 / 2.0, 1.0]);
            }
        }
        v
    }

    fn bits(p: &[f32; 3]) -> [u32; 3] {
        p.map(f32::to_bits)
    }

    fn min_pairwise(points: &[[f32; 3]]) -> f32 {
        let mut best = f32::INFINITY;
        for (i, a) in points.iter().enumerate() {
            for b in &points[i + 1..] {
                let d = (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>().sqrt();
                best = best.min(d);
            }
        }
        best
    }

    #[test]
    fn output_has_exactly_num_points_points_from_the_input() {
        let input = grid(30);
        let set: HashSet<[u32; 3]> = input.iter().map(bits).collect();
        for sampling in [Sampling::Fps, Sampling::Random] {
            for n in [1, 7, 100, 900] {
                let out = params(n, sampling).apply(&cloud(&input)).unwrap();
                assert_eq!(out.len(), n, "{sampling} {n}");
                assert!(out.iter().all(|p| set.contains(&bits(p))));
                let distinct: HashSet<[u32; 3]> = out.iter().map(bits).collect();
                assert_eq!(
                    distinct.len(),
                    n,
                    "{sampling}: no repeats while enough points"
                );
            }
        }
    }

    #[test]
    fn fewer_points_than_n_are_repeated_cyclically_never_zero_padded() {
        let input = [
            [1.0, 2.0, 3.0],
            [-4.0, 0.5, 0.0],
            [0.0, 0.0, 7.0],
            [2.0, -2.0, 1.0],
            [9.0, 9.0, 9.0],
        ];
        for sampling in [Sampling::Fps, Sampling::Random] {
            let out = params(12, sampling).apply(&cloud(&input)).unwrap();
            assert_eq!(out.len(), 12);
            assert!(out.iter().all(|p| *p != [0.0; 3]), "{out:?}");
            // The first M are every input point once, then the same order again.
            let first: HashSet<[u32; 3]> = out[..5].iter().map(bits).collect();
            assert_eq!(first, input.iter().map(bits).collect());
            for j in 5..12 {
                assert_eq!(out[j], out[j % 5], "{sampling} {j}");
            }
        }
        // One point left: N copies of it.
        let out = params(4, Sampling::Fps)
            .apply(&cloud(&[[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]))
            .unwrap();
        assert_eq!(out, vec![[3.0, 0.0, 0.0]; 4]);
    }

    #[test]
    fn range_crop_is_inclusive_and_an_empty_result_says_why() {
        let input = [
            [1.0, 0.0, 0.0],
            [0.0, 10.0, 0.0], // exactly max_range
            [0.0, 0.0, -10.5],
            [30.0, 40.0, 0.0], // 50 m
        ];
        let mut p = params(8, Sampling::Fps);
        p.max_range = 10.0;
        let out = p.apply(&cloud(&input)).unwrap();
        let kept: HashSet<[u32; 3]> = out.iter().map(bits).collect();
        assert_eq!(kept, [input[0], input[1]].iter().map(bits).collect());

        p.max_range = 0.5;
        let mut far = input.to_vec();
        far.push([f32::NAN, 0.0, 0.0]);
        let err = p.apply(&cloud(&far)).unwrap_err();
        assert!(matches!(err, PreprocessError::Empty(_)));
        let msg = err.to_string();
        assert!(
            msg.contains("all 4 valid points are beyond max_range 0.5 m")
                && msg.contains("1 more were non-finite"),
            "{msg}"
        );
    }

    #[test]
    fn non_finite_and_origin_points_never_reach_the_output() {
        let input = [
            [f32::NAN, 1.0, 1.0],
            [0.0, 0.0, 0.0],
            [2.0, 0.0, 0.0],
            [f32::INFINITY, 0.0, 0.0],
            [0.0, -3.0, 0.0],
        ];
        for sampling in [Sampling::Fps, Sampling::Random] {
            let out = params(6, sampling).apply(&cloud(&input)).unwrap();
            assert!(
                out.iter()
                    .all(|p| *p == [2.0, 0.0, 0.0] || *p == [0.0, -3.0, 0.0])
            );
        }
        let msg = params(6, Sampling::Fps)
            .apply(&cloud(&input[..2]))
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("all 2 points are non-finite (1) or at the origin (1)"),
            "{msg}"
        );
        let msg = params(6, Sampling::Fps)
            .apply(&PointCloud::default())
            .unwrap_err()
            .to_string();
        assert!(msg.contains("the scan has no points"), "{msg}");
    }

    #[test]
    fn voxel_filter_runs_before_sampling() {
        // Three clusters of 1 m voxels; with a 1 m voxel each becomes its centroid.
        let input = [
            [0.25, 0.25, 0.25],
            [0.75, 0.75, 0.75],
            [5.5, 0.5, 0.5],
            [5.25, 0.25, 0.25],
            [5.75, 0.75, 0.75],
            [0.5, 9.5, 0.5],
        ];
        let mut p = params(3, Sampling::Random);
        p.voxel_size = 1.0;
        let out = p.apply(&cloud(&input)).unwrap();
        let got: HashSet<[u32; 3]> = out.iter().map(bits).collect();
        let want = [[0.5, 0.5, 0.5], [5.5, 0.5, 0.5], [0.5, 9.5, 0.5]];
        assert_eq!(got, want.iter().map(bits).collect());
    }

    #[test]
    fn fps_starts_near_the_centroid_and_keeps_selection_order() {
        let input = grid(16);
        let full = params(64, Sampling::Fps).apply(&cloud(&input)).unwrap();
        // The grid's centroid is (−0.5, −0.5, 1): four points tie at √0.5, lowest index wins.
        assert_eq!(full[0], [-1.0, -1.0, 1.0]);
        // The second point is the farthest from the first: a corner.
        assert_eq!(full[1], [7.0, 7.0, 1.0]);
        for k in [1, 2, 3, 5, 17, 40, 63] {
            let prefix = params(k, Sampling::Fps).apply(&cloud(&input)).unwrap();
            assert_eq!(prefix[..], full[..k], "k = {k}");
        }
        // Each next point is the farthest from those before it (the FPS definition).
        for j in 1..full.len() {
            let gap = |p: &[f32; 3]| {
                full[..j]
                    .iter()
                    .map(|c| (0..3).map(|a| (p[a] - c[a]).powi(2)).sum::<f32>())
                    .fold(f32::INFINITY, f32::min)
            };
            let chosen = gap(&full[j]);
            assert!(input.iter().all(|p| gap(p) <= chosen), "step {j}");
        }
    }

    #[test]
    fn fps_spreads_points_at_least_as_well_as_random() {
        let input = grid(20);
        let fps = params(50, Sampling::Fps).apply(&cloud(&input)).unwrap();
        let d_fps = min_pairwise(&fps);
        for seed in 0..10 {
            let mut p = params(50, Sampling::Random);
            p.seed = seed;
            let rnd = p.apply(&cloud(&input)).unwrap();
            assert!(d_fps >= min_pairwise(&rnd), "seed {seed}");
        }
        // 50 points on a 20 × 20 grid of spacing 1: FPS keeps them ≥ 2 m apart.
        assert!(d_fps >= 2.0, "{d_fps}");
    }

    #[test]
    fn fps_takes_every_distinct_point_before_a_duplicate() {
        // Without a voxel filter duplicates survive; FPS must not pick the same index twice.
        let input = [
            [1.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [2.0, 0.0, 0.0],
            [2.0, 0.0, 0.0],
            [3.0, 0.0, 0.0],
        ];
        let idx = farthest_point_order(&input, 5);
        assert_eq!(idx.iter().collect::<HashSet<_>>().len(), 5, "{idx:?}");
        let first3: HashSet<[u32; 3]> = idx[..3].iter().map(|&i| bits(&input[i])).collect();
        assert_eq!(first3.len(), 3, "{idx:?}");
    }

    #[test]
    fn block_fps_equals_the_plain_loop_bit_for_bit() {
        use rand::rngs::Xoshiro256PlusPlus;
        use rand::{RngExt, SeedableRng};
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        // Small and large, with exact ties (grids, duplicates) and spread-out clouds.
        let mut clouds: Vec<Vec<[f32; 3]>> = vec![grid(3), grid(12), grid(40)];
        for m in [1, 2, 255, 256, 257, 513, 1000, 5000, 20000] {
            clouds.push(
                (0..m)
                    .map(|_| {
                        [
                            rng.random_range(-50.0..50.0f32),
                            rng.random_range(-50.0..50.0f32),
                            rng.random_range(-2.0..4.0f32),
                        ]
                    })
                    .collect(),
            );
        }
        let mut dups: Vec<[f32; 3]> = (0..300)
            .map(|i| [(i % 7) as f32, 0.0, (i % 3) as f32])
            .collect();
        dups.push([1e-12, 0.0, 0.0]);
        clouds.push(dups);
        for pts in &clouds {
            let k = pts.len().min(300);
            let got = farthest_point_order(pts, k);
            assert_eq!(got, farthest_point_order_plain(pts, k), "m = {}", pts.len());
            assert_eq!(
                got.iter().collect::<HashSet<_>>().len(),
                k,
                "distinct indices"
            );
        }
    }

    #[test]
    fn same_parameters_give_the_same_bits_and_seeds_differ() {
        let input = grid(25);
        for sampling in [Sampling::Fps, Sampling::Random] {
            let p = params(100, sampling);
            assert_eq!(p.apply(&cloud(&input)), p.apply(&cloud(&input)));
        }
        let draw = |seed| {
            let mut p = params(100, Sampling::Random);
            p.seed = seed;
            p.apply(&cloud(&input)).unwrap()
        };
        assert_ne!(draw(1), draw(2));
        // FPS ignores the seed.
        let mut a = params(100, Sampling::Fps);
        let b = a.clone();
        a.seed = 99;
        assert_eq!(a.apply(&cloud(&input)), b.apply(&cloud(&input)));
        // The random draw is pinned (partial Fisher–Yates on Xoshiro256++ seeded with 0).
        assert_eq!(random_order(10, 10, 0).len(), 10);
        assert_eq!(random_order(10, 4, 0), random_order(10, 10, 0)[..4]);
    }

    #[test]
    fn metadata_round_trips_and_errors_name_the_key() {
        let p = Preprocess {
            num_points: 4096,
            voxel_size: 0.1,
            max_range: 80.0,
            sampling: Sampling::Fps,
            seed: 7,
        };
        let mut props: HashMap<String, String> = p.to_metadata().into_iter().collect();
        assert_eq!(props["scancov.num_points"], "4096");
        assert_eq!(props["scancov.voxel_size"], "0.1");
        assert_eq!(props["scancov.max_range"], "80");
        assert_eq!(props["scancov.sampling"], "fps");
        props.insert("scancov.arch".into(), "pointnet2".into());
        assert_eq!(Preprocess::from_metadata(&props).unwrap(), p);

        // No seed key: the fixed default.
        props.remove(KEY_SEED);
        assert_eq!(
            Preprocess::from_metadata(&props).unwrap().seed,
            DEFAULT_SEED
        );

        let with = |key: &str, value: Option<&str>| {
            let mut q = props.clone();
            match value {
                Some(v) => q.insert(key.into(), v.into()),
                None => q.remove(key),
            };
            Preprocess::from_metadata(&q).unwrap_err()
        };
        let msg = with(KEY_NUM_POINTS, None);
        assert!(msg.contains("lacks scancov.num_points"), "{msg}");
        let msg = with(KEY_NUM_POINTS, Some("-3"));
        assert!(msg.contains("scancov.num_points: `-3`"), "{msg}");
        let msg = with(KEY_NUM_POINTS, Some("0"));
        assert!(msg.contains("scancov.num_points must be ≥ 1"), "{msg}");
        let msg = with(KEY_SAMPLING, Some("uniform"));
        assert!(
            msg.contains("scancov.sampling: unknown sampling `uniform`"),
            "{msg}"
        );
        let msg = with(KEY_MAX_RANGE, Some("inf"));
        assert!(msg.contains("scancov.max_range must be finite"), "{msg}");
        let msg = with(KEY_VOXEL_SIZE, Some("ten"));
        assert!(
            msg.contains("scancov.voxel_size: `ten` is not a number"),
            "{msg}"
        );
        let msg = with(KEY_SEED, Some("x"));
        assert!(msg.contains("scancov.seed"), "{msg}");
    }

    #[test]
    fn validation_names_the_field() {
        let ok = params(10, Sampling::Fps);
        ok.validate().unwrap();
        let check = |f: &dyn Fn(&mut Preprocess), want: &str| {
            let mut p = ok.clone();
            f(&mut p);
            let msg = p.validate().unwrap_err();
            assert!(msg.contains(want), "{msg}");
            let err = p.apply(&cloud(&grid(3))).unwrap_err();
            assert!(matches!(err, PreprocessError::Invalid(_)), "{err}");
        };
        check(&|p| p.num_points = 0, "num_points must be ≥ 1");
        check(
            &|p| p.num_points = MAX_NUM_POINTS + 1,
            "num_points must be ≤",
        );
        check(
            &|p| p.voxel_size = -0.1,
            "voxel_size must be finite and ≥ 0",
        );
        check(&|p| p.voxel_size = f64::NAN, "voxel_size must be finite");
        check(&|p| p.voxel_size = 1e-300, "voxel_size");
        check(&|p| p.max_range = 0.0, "max_range must be finite and > 0");
        check(&|p| p.max_range = f64::INFINITY, "max_range must be finite");
        assert!(
            "FPS"
                .parse::<Sampling>()
                .unwrap_err()
                .contains("expected `fps` or `random`")
        );
        assert_eq!("random".parse::<Sampling>(), Ok(Sampling::Random));
        assert_eq!(Sampling::Fps.to_string(), "fps");
    }

    #[test]
    fn serde_uses_lowercase_sampling_names() {
        let p = params(16, Sampling::Random);
        let text = serde_json::to_string(&p).unwrap();
        assert!(text.contains("\"sampling\":\"random\""), "{text}");
        assert_eq!(serde_json::from_str::<Preprocess>(&text).unwrap(), p);
    }
}
