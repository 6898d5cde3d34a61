//! Voxel-grid downsampling: one point per occupied voxel, at the centroid of its points.
//!
//! Voxels are visited in sorted key order (x, then y, then z index), so the output order is a
//! function of the input set alone — the determinism DESIGN §4 asks of labelling.

use nalgebra::{Point3, Vector3};

use super::{Normal, PointCloud};

/// Why a cloud cannot be voxelised.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VoxelError {
    #[error("voxel size must be finite and > 0, got {0}")]
    BadSize(f32),
    #[error("cloud spans more than 2^21 voxels of {size} m along an axis")]
    TooLarge { size: f32 },
}

const AXIS_BITS: u32 = 21;

/// Downsamples to voxel centroids (intensity averaged; normals averaged and renormalised,
/// planar only if every member was). Non-finite points are ignored.
pub fn voxel_downsample(cloud: &PointCloud, size: f32) -> Result<PointCloud, VoxelError> {
    if !(size.is_finite() && size > 0.0) {
        return Err(VoxelError::BadSize(size));
    }
    let inv = 1.0 / size as f64;
    // ⌊v⌋ without a libm call (baseline x86-64 has no rounding instruction): exact for the
    // finite values here; beyond ±2^62 cells the range check below refuses the grid anyway.
    let floor = |v: f64| -> i64 {
        let t = v as i64;
        if (t as f64) > v { t - 1 } else { t }
    };
    let points = cloud.points();
    let intensities = cloud.intensities();
    let normals = cloud.normals();
    // One pass in index order: each point's voxel found through an open-addressing table of
    // voxel numbers (first seen, first numbered), its coordinates added to that voxel's sums.
    // Members are summed in index order, so every centroid has the bits a per-voxel sum over
    // the points in index order gives.
    let mut voxels = Voxels::new(points.len(), intensities.is_some(), normals.is_some());
    let mut last: Option<([i64; 3], u32)> = None;
    for (i, p) in points.iter().enumerate() {
        if !p.iter().all(|c| c.is_finite()) {
            continue;
        }
        let cell = [
            floor(p.x as f64 * inv),
            floor(p.y as f64 * inv),
            floor(p.z as f64 * inv),
        ];
        // Consecutive points of a scan ring often share a voxel: skip the table then.
        let v = match last {
            Some((c, v)) if c == cell => v,
            _ => voxels.find_or_insert(cell),
        };
        last = Some((cell, v));
        voxels.add(v, p, intensities.map(|s| s[i]), normals.map(|s| &s[i]));
    }
    if voxels.cells.is_empty() {
        return Ok(PointCloud::default());
    }
    let mut lo = [i64::MAX; 3];
    let mut hi = [i64::MIN; 3];
    for c in &voxels.cells {
        for a in 0..3 {
            lo[a] = lo[a].min(c[a]);
            hi[a] = hi[a].max(c[a]);
        }
    }
    if (0..3).any(|a| hi[a] - lo[a] >= 1 << AXIS_BITS) {
        return Err(VoxelError::TooLarge { size });
    }
    // Keys ordered as (x, y, z) cells, each field as wide as that axis's span needs, so that
    // typical grids fit a few radix passes. Keys are distinct: one per voxel.
    let bits = |a: usize| u64::BITS - ((hi[a] - lo[a]) as u64).leading_zeros();
    let (by, bz) = (bits(1), bits(2));
    let mut keyed: Vec<(u64, u32)> = voxels
        .cells
        .iter()
        .enumerate()
        .map(|(v, c)| {
            let k = ((c[0] - lo[0]) as u64) << (by + bz)
                | ((c[1] - lo[1]) as u64) << bz
                | (c[2] - lo[2]) as u64;
            (k, v as u32)
        })
        .collect();
    radix_sort_by_key(&mut keyed, bits(0) + by + bz);

    let centroid = |v: usize| {
        let n = voxels.counts[v] as f64;
        Point3::from((voxels.sums[v] / n).cast::<f32>())
    };
    let mut out = PointCloud::new(keyed.iter().map(|&(_, v)| centroid(v as usize)).collect());
    if voxels.with_intensities {
        let mean = keyed
            .iter()
            .map(|&(_, v)| {
                (voxels.intensity_sums[v as usize] / voxels.counts[v as usize] as f64) as f32
            })
            .collect();
        out = out.with_intensities(mean).expect("one intensity per voxel");
    }
    if voxels.with_normals {
        let mean = keyed
            .iter()
            .map(|&(_, v)| average_normal(voxels.normal_sums[v as usize]))
            .collect();
        out = out.with_normals(mean).expect("one normal per voxel");
    }
    Ok(out)
}

/// The occupied voxels of one [`voxel_downsample`], numbered in the order first seen, with
/// their members' sums.
struct Voxels {
    /// Power-of-two open-addressing table of voxel numbers (`EMPTY` where free).
    table: Vec<u32>,
    cells: Vec<[i64; 3]>,
    counts: Vec<u32>,
    sums: Vec<Vector3<f64>>,
    /// Empty when the cloud has no intensities.
    intensity_sums: Vec<f64>,
    /// The sum of the member normals (f32) and whether all were planar; empty without normals.
    normal_sums: Vec<(Vector3<f32>, bool)>,
    with_intensities: bool,
    with_normals: bool,
}

impl Voxels {
    const EMPTY: u32 = u32::MAX;

    fn new(points: usize, intensities: bool, normals: bool) -> Self {
        // At most one voxel per point; a load factor ≤ 1/2 keeps probes short.
        let capacity = (2 * points).next_power_of_two().max(16);
        let guess = points / 2;
        Self {
            table: vec![Self::EMPTY; capacity],
            cells: Vec::with_capacity(guess),
            counts: Vec::with_capacity(guess),
            sums: Vec::with_capacity(guess),
            intensity_sums: Vec::with_capacity(if intensities { guess } else { 0 }),
            normal_sums: Vec::with_capacity(if normals { guess } else { 0 }),
            with_intensities: intensities,
            with_normals: normals,
        }
    }

    fn find_or_insert(&mut self, cell: [i64; 3]) -> u32 {
        let mask = self.table.len() - 1;
        let h = (cell[0] as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (cell[1] as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
            ^ (cell[2] as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
        let mut slot = (h ^ (h >> 29)) as usize & mask;
        loop {
            let v = self.table[slot];
            if v == Self::EMPTY {
                let v = self.cells.len() as u32;
                self.table[slot] = v;
                self.cells.push(cell);
                self.counts.push(0);
                self.sums.push(Vector3::zeros());
                if self.with_intensities {
                    self.intensity_sums.push(0.0);
                }
                if self.with_normals {
                    self.normal_sums.push((Vector3::zeros(), true));
                }
                return v;
            }
            if self.cells[v as usize] == cell {
                return v;
            }
            slot = (slot + 1) & mask;
        }
    }

    fn add(&mut self, v: u32, p: &Point3<f32>, intensity: Option<f32>, normal: Option<&Normal>) {
        let v = v as usize;
        self.counts[v] += 1;
        self.sums[v] += p.coords.cast::<f64>();
        if let Some(i) = intensity {
            self.intensity_sums[v] += i as f64;
        }
        if let Some(n) = normal {
            let (sum, planar) = &mut self.normal_sums[v];
            *sum += n.direction;
            *planar &= n.planar;
        }
    }
}

/// The mean of a voxel's normals from their sum and whether all were planar.
fn average_normal((sum, planar): (Vector3<f32>, bool)) -> Normal {
    let norm = sum.norm();
    if norm > 1e-6 {
        Normal {
            direction: sum / norm,
            planar,
        }
    } else {
        Normal {
            direction: Vector3::z(),
            planar: false,
        }
    }
}

/// Stable LSD radix sort of `v` by its key, which has at most `key_bits` significant bits; falls
/// back to a comparison sort of the pairs (the same order, pairs being distinct) for wide keys.
fn radix_sort_by_key(v: &mut Vec<(u64, u32)>, key_bits: u32) {
    const DIGIT: u32 = 11;
    const BUCKETS: usize = 1 << DIGIT;
    let passes = key_bits.div_ceil(DIGIT);
    if passes > 4 {
        v.sort_unstable();
        return;
    }
    let mut buf = vec![(0u64, 0u32); v.len()];
    for pass in 0..passes {
        let shift = pass * DIGIT;
        let digit = |k: u64| ((k >> shift) as usize) & (BUCKETS - 1);
        let mut start = vec![0usize; BUCKETS];
        for &(k, _) in v.iter() {
            start[digit(k)] += 1;
        }
        let mut sum = 0;
        for c in start.iter_mut() {
            let n = *c;
            *c = sum;
            sum += n;
        }
        for &e in v.iter() {
            let d = digit(e.0);
            buf[start[d]] = e;
            start[d] += 1;
        }
        std::mem::swap(v, &mut buf);
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn radix_sort_matches_the_comparison_sort() {
        let mut state = 7u64;
        for bits in [0u32, 1, 10, 11, 12, 33, 44, 45, 63] {
            let mask = if bits == 0 {
                0
            } else {
                u64::MAX >> (64 - bits)
            };
            let mut v: Vec<(u64, u32)> = (0..5000u32)
                .map(|i| {
                    state = state
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    // Few distinct keys, so that ties (resolved by index) are common.
                    (
                        ((state >> 7) % 97).wrapping_mul(0x9E37_79B9_7F4A_7C15) & mask,
                        i,
                    )
                })
                .collect();
            let mut want = v.clone();
            want.sort_unstable();
            let max = v.iter().map(|e| e.0).max().unwrap();
            super::radix_sort_by_key(&mut v, u64::BITS - max.leading_zeros());
            assert_eq!(v, want, "{bits} bits");
        }
    }

    use nalgebra::{Point3, Vector3};
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::seq::SliceRandom;
    use rand::{RngExt, SeedableRng};

    use super::{VoxelError, voxel_downsample};
    use crate::cloud::{Normal, PointCloud};

    fn p(x: f32, y: f32, z: f32) -> Point3<f32> {
        Point3::new(x, y, z)
    }

    fn close(a: &Point3<f32>, b: &Point3<f32>) -> bool {
        (a - b).norm() < 1e-6
    }

    fn normal(x: f32, y: f32, z: f32, planar: bool) -> Normal {
        Normal {
            direction: Vector3::new(x, y, z),
            planar,
        }
    }

    /// Seven points in four 1 m voxels; two of them at negative x inside (−1, 0), which
    /// truncation toward zero would merge with the voxel (0, 0, 0).
    fn example() -> PointCloud {
        PointCloud::new(vec![
            p(0.25, 0.25, 0.25),    // (0, 0, 0)
            p(-0.25, 0.5, 0.5),     // (-1, 0, 0)
            p(1.5, -0.5, 0.0),      // (1, -1, 0)
            p(0.75, 0.5, 0.375),    // (0, 0, 0)
            p(0.125, -0.125, -2.5), // (0, -1, -3)
            p(-0.75, 0.125, 0.875), // (-1, 0, 0)
            p(0.5, 0.75, 0.125),    // (0, 0, 0)
        ])
        .with_intensities(vec![3.0, 10.0, 7.0, 6.0, 1.0, 20.0, 0.0])
        .unwrap()
        .with_normals(vec![
            normal(1.0, 0.0, 0.0, true),
            normal(0.0, 0.0, 1.0, true),
            normal(0.0, -1.0, 0.0, false),
            normal(0.0, 1.0, 0.0, true),
            normal(0.0, 0.0, -1.0, true),
            normal(0.0, 0.0, 1.0, false),
            normal(1.0, 0.0, 0.0, true),
        ])
        .unwrap()
    }

    /// The voxels of `example`, in sorted key order (x, then y, then z index).
    fn expected_points() -> Vec<Point3<f32>> {
        vec![
            p(-0.5, 0.3125, 0.6875), // (-1, 0, 0)
            p(0.125, -0.125, -2.5),  // (0, -1, -3)
            p(0.5, 0.5, 0.25),       // (0, 0, 0)
            p(1.5, -0.5, 0.0),       // (1, -1, 0)
        ]
    }

    /// The textbook definition: points grouped by voxel in sorted key order, each voxel's
    /// members summed in index order (f64), intensities likewise, normals summed in f32.
    fn reference(cloud: &PointCloud, size: f32) -> PointCloud {
        let inv = 1.0 / size as f64;
        let mut members: std::collections::BTreeMap<[i64; 3], Vec<usize>> = Default::default();
        for (i, q) in cloud.points().iter().enumerate() {
            if q.iter().all(|c| c.is_finite()) {
                let c = [q.x, q.y, q.z].map(|v| (v as f64 * inv).floor() as i64);
                members.entry(c).or_default().push(i);
            }
        }
        let groups: Vec<&Vec<usize>> = members.values().collect();
        let mut out = PointCloud::new(
            groups
                .iter()
                .map(|g| {
                    let mut sum = Vector3::<f64>::zeros();
                    for &i in g.iter() {
                        sum += cloud.points()[i].coords.cast::<f64>();
                    }
                    Point3::from((sum / g.len() as f64).cast::<f32>())
                })
                .collect(),
        );
        if let Some(src) = cloud.intensities() {
            let v = groups
                .iter()
                .map(|g| {
                    let mut s = 0.0f64;
                    for &i in g.iter() {
                        s += src[i] as f64;
                    }
                    (s / g.len() as f64) as f32
                })
                .collect();
            out = out.with_intensities(v).unwrap();
        }
        if let Some(src) = cloud.normals() {
            let v = groups
                .iter()
                .map(|g| {
                    let mut sum = Vector3::<f32>::zeros();
                    let mut planar = true;
                    for &i in g.iter() {
                        sum += src[i].direction;
                        planar &= src[i].planar;
                    }
                    super::average_normal((sum, planar))
                })
                .collect();
            out = out.with_normals(v).unwrap();
        }
        out
    }

    /// The one-pass table gives the definition's voxels, order and bits, attributes included,
    /// on scan-like clouds (runs of points in one voxel, gaps, negative cells, NaNs).
    #[test]
    fn the_one_pass_table_gives_the_definitions_bits() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(21);
        for (n, size) in [
            (1usize, 0.1f32),
            (50, 1.0),
            (3000, 0.1),
            (20_000, 0.37),
            (20_000, 2.0),
        ] {
            let mut points = Vec::with_capacity(n);
            let mut at = Point3::new(0.0f32, 0.0, 0.0);
            for i in 0..n {
                // A walk with small steps (scan rings) and jumps (the next ring, a gap).
                if i % 97 == 0 {
                    at = Point3::new(
                        rng.random_range(-40.0..40.0),
                        rng.random_range(-40.0..40.0),
                        rng.random_range(-3.0..5.0),
                    );
                } else {
                    at += Vector3::new(
                        rng.random_range(-0.05..0.05),
                        rng.random_range(-0.05..0.05),
                        rng.random_range(-0.01..0.01),
                    );
                }
                points.push(if i % 501 == 3 {
                    p(f32::NAN, 0.0, 1.0)
                } else {
                    at
                });
            }
            let intensities: Vec<f32> = (0..n).map(|_| rng.random_range(0.0..255.0)).collect();
            let normals: Vec<Normal> = (0..n)
                .map(|_| {
                    let d = Vector3::new(
                        rng.random_range(-1.0f32..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                    );
                    Normal {
                        direction: d.normalize(),
                        planar: rng.random_range(0.0..1.0) < 0.9,
                    }
                })
                .collect();
            let bare = PointCloud::new(points);
            let full = bare
                .clone()
                .with_intensities(intensities)
                .unwrap()
                .with_normals(normals)
                .unwrap();
            for cloud in [&bare, &full] {
                let got = voxel_downsample(cloud, size).unwrap();
                let want = reference(cloud, size);
                assert_eq!(got.len(), want.len(), "n {n}, size {size}");
                assert_eq!(got.points(), want.points(), "n {n}, size {size}");
                assert_eq!(got.intensities(), want.intensities());
                assert_eq!(got.normals(), want.normals());
            }
        }
    }

    #[test]
    fn centroids_use_floor_and_sorted_voxel_order() {
        let out = voxel_downsample(&example(), 1.0).unwrap();
        let want = expected_points();
        assert_eq!(out.len(), want.len(), "{:?}", out.points());
        for (got, want) in out.points().iter().zip(&want) {
            assert!(close(got, want), "got {got:?}, want {want:?}");
        }
    }

    #[test]
    fn voxel_size_scales_the_grid() {
        // The same layout scaled by 0.1 with a 0.1 m voxel gives the same voxels, scaled.
        let scaled = PointCloud::new(example().points().iter().map(|q| q * 0.1).collect());
        let out = voxel_downsample(&scaled, 0.1).unwrap();
        let want = expected_points();
        assert_eq!(out.len(), want.len());
        for (got, want) in out.points().iter().zip(&want) {
            assert!((got - want * 0.1).norm() < 1e-6, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn intensities_are_averaged_per_voxel() {
        let out = voxel_downsample(&example(), 1.0).unwrap();
        let got = out.intensities().expect("intensities kept");
        let want = [15.0, 1.0, 3.0, 7.0];
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-6, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn normals_are_averaged_and_planar_only_if_all_members_are() {
        let out = voxel_downsample(&example(), 1.0).unwrap();
        let got = out.normals().expect("normals kept");
        let third = 1.0 / 5.0f32.sqrt();
        let want = [
            normal(0.0, 0.0, 1.0, false), // one member non-planar
            normal(0.0, 0.0, -1.0, true),
            normal(2.0 * third, third, 0.0, true), // (1,0,0)+(0,1,0)+(1,0,0)
            normal(0.0, -1.0, 0.0, false),
        ];
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(&want) {
            assert!(
                (g.direction - w.direction).norm() < 1e-6,
                "{got:?} vs {want:?}"
            );
            assert_eq!(g.planar, w.planar, "{got:?} vs {want:?}");
            assert!((g.direction.norm() - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn opposite_normals_cancel_to_an_undetermined_normal() {
        let cloud = PointCloud::new(vec![p(0.1, 0.1, 0.1), p(0.2, 0.2, 0.2)])
            .with_normals(vec![
                normal(0.0, 1.0, 0.0, true),
                normal(0.0, -1.0, 0.0, true),
            ])
            .unwrap();
        let out = voxel_downsample(&cloud, 1.0).unwrap();
        let n = out.normals().unwrap();
        assert_eq!(n.len(), 1);
        assert!(!n[0].planar);
        assert!(n[0].direction.iter().all(|c| c.is_finite()));
    }

    #[test]
    fn clouds_without_attributes_stay_without() {
        let out = voxel_downsample(&PointCloud::new(example().points().to_vec()), 1.0).unwrap();
        assert_eq!(out.len(), 4);
        assert!(out.intensities().is_none());
        assert!(out.normals().is_none());
    }

    #[test]
    fn output_does_not_depend_on_input_order() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        let n = 5000;
        let axes = [Vector3::x(), Vector3::y(), Vector3::z()];
        let mut records: Vec<(Point3<f32>, f32, Normal)> = (0..n)
            .map(|_| {
                let q = p(
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-1.0..1.0),
                );
                let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
                // Axis-aligned unit normals: their f32 sums are exact in any order.
                let d = axes[rng.random_range(0..3)] * sign;
                (
                    q,
                    rng.random_range(0.0..1.0),
                    Normal {
                        direction: d,
                        planar: rng.random_range(0.0..1.0) < 0.9,
                    },
                )
            })
            .collect();
        let build = |r: &[(Point3<f32>, f32, Normal)]| {
            PointCloud::new(r.iter().map(|x| x.0).collect())
                .with_intensities(r.iter().map(|x| x.1).collect())
                .unwrap()
                .with_normals(r.iter().map(|x| x.2).collect())
                .unwrap()
        };
        let reference = voxel_downsample(&build(&records), 0.5).unwrap();
        assert!(reference.len() > 100 && reference.len() < n);
        for _ in 0..3 {
            records.shuffle(&mut rng);
            let out = voxel_downsample(&build(&records), 0.5).unwrap();
            assert_eq!(out, reference);
        }
    }

    #[test]
    fn non_finite_points_are_ignored() {
        let base = example();
        let mut points = base.points().to_vec();
        let mut intensities = base.intensities().unwrap().to_vec();
        let mut normals = base.normals().unwrap().to_vec();
        for (i, bad) in [
            p(f32::NAN, 0.5, 0.5),
            p(0.5, f32::INFINITY, 0.5),
            p(0.5, 0.5, f32::NEG_INFINITY),
            // Far away but non-finite: must neither create a voxel nor trigger TooLarge.
            p(f32::NAN, 1e30, -1e30),
        ]
        .into_iter()
        .enumerate()
        {
            points.insert(2 * i, bad);
            intensities.insert(2 * i, 1000.0);
            normals.insert(2 * i, normal(0.0, 0.0, -1.0, false));
        }
        let cloud = PointCloud::new(points)
            .with_intensities(intensities)
            .unwrap()
            .with_normals(normals)
            .unwrap();
        let out = voxel_downsample(&cloud, 1.0).unwrap();
        let clean = voxel_downsample(&base, 1.0).unwrap();
        assert_eq!(out, clean);

        let only_bad = PointCloud::new(vec![p(f32::NAN, 0.0, 0.0), p(0.0, f32::INFINITY, 0.0)]);
        assert!(voxel_downsample(&only_bad, 1.0).unwrap().is_empty());
    }

    #[test]
    fn bad_sizes_are_rejected() {
        let cloud = example();
        for size in [0.0, -0.0, -1.0, f32::INFINITY, f32::NEG_INFINITY] {
            assert_eq!(
                voxel_downsample(&cloud, size),
                Err(VoxelError::BadSize(size)),
                "size {size}"
            );
        }
        assert!(matches!(
            voxel_downsample(&cloud, f32::NAN),
            Err(VoxelError::BadSize(s)) if s.is_nan()
        ));
        // Checked before anything else, even for an empty cloud.
        assert!(matches!(
            voxel_downsample(&PointCloud::default(), 0.0),
            Err(VoxelError::BadSize(_))
        ));
    }

    #[test]
    fn spans_beyond_2_pow_21_voxels_are_too_large() {
        let span = (1u32 << 21) as f32;
        // Exactly 2^21 voxels along x (indices 0 ..= 2^21 − 1): fits.
        let fits = PointCloud::new(vec![p(0.5, 0.0, 0.0), p(span - 0.5, 0.0, 0.0)]);
        let out = voxel_downsample(&fits, 1.0).unwrap();
        assert_eq!(out.points(), &[p(0.5, 0.0, 0.0), p(span - 0.5, 0.0, 0.0)]);
        // One voxel more, along each axis in turn, and with negative coordinates.
        for axis in 0..3 {
            let mut far = Point3::origin();
            far[axis] = span + 0.5;
            let cloud = PointCloud::new(vec![p(0.5, 0.5, 0.5), far]);
            assert_eq!(
                voxel_downsample(&cloud, 1.0),
                Err(VoxelError::TooLarge { size: 1.0 }),
                "axis {axis}"
            );
        }
        let negative = PointCloud::new(vec![p(-1500.0, 0.0, 0.0), p(1500.0, 0.0, 0.0)]);
        assert_eq!(
            voxel_downsample(&negative, 1e-3),
            Err(VoxelError::TooLarge { size: 1e-3 })
        );
        assert_eq!(voxel_downsample(&negative, 1e-2).unwrap().len(), 2);
    }

    #[test]
    fn empty_cloud_gives_empty_cloud() {
        let out = voxel_downsample(&PointCloud::default(), 0.1).unwrap();
        assert!(out.is_empty());
        assert_eq!(out, PointCloud::default());
    }
}
