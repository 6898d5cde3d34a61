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
    let finite: Vec<usize> = (0..cloud.len())
        .filter(|&i| cloud.points()[i].iter().all(|c| c.is_finite()))
        .collect();
    if finite.is_empty() {
        return Ok(PointCloud::default());
    }
    // ⌊v⌋ without a libm call (baseline x86-64 has no rounding instruction): exact for the
    // finite values here; beyond ±2^62 cells the range check below refuses the grid anyway.
    let floor = |v: f64| -> i64 {
        let t = v as i64;
        if (t as f64) > v { t - 1 } else { t }
    };
    let cell = |p: &Point3<f32>| -> [i64; 3] {
        [
            floor(p.x as f64 * inv),
            floor(p.y as f64 * inv),
            floor(p.z as f64 * inv),
        ]
    };
    let cells: Vec<[i64; 3]> = finite.iter().map(|&i| cell(&cloud.points()[i])).collect();
    let mut lo = [i64::MAX; 3];
    let mut hi = [i64::MIN; 3];
    for c in &cells {
        for a in 0..3 {
            lo[a] = lo[a].min(c[a]);
            hi[a] = hi[a].max(c[a]);
        }
    }
    if (0..3).any(|a| hi[a] - lo[a] >= 1 << AXIS_BITS) {
        return Err(VoxelError::TooLarge { size });
    }
    // Keys ordered as (x, y, z) cells, each field as wide as that axis's span needs, so that
    // typical grids fit a few radix passes.
    let bits = |a: usize| u64::BITS - ((hi[a] - lo[a]) as u64).leading_zeros();
    let (by, bz) = (bits(1), bits(2));
    let mut keyed: Vec<(u64, u32)> = finite
        .iter()
        .zip(&cells)
        .map(|(&i, c)| {
            let k = ((c[0] - lo[0]) as u64) << (by + bz)
                | ((c[1] - lo[1]) as u64) << bz
                | (c[2] - lo[2]) as u64;
            (k, i as u32)
        })
        .collect();
    // (key, index) order; `keyed` is built in index order, so a stable sort by key gives it.
    radix_sort_by_key(&mut keyed, bits(0) + by + bz);

    let intensities = cloud.intensities();
    let normals = cloud.normals();
    let mut points = Vec::new();
    let mut out_i = intensities.map(|_| Vec::new());
    let mut out_n = normals.map(|_| Vec::new());
    for group in keyed.chunk_by(|a, b| a.0 == b.0) {
        let n = group.len() as f64;
        let mut sum = Vector3::<f64>::zeros();
        for &(_, i) in group {
            sum += cloud.points()[i as usize].coords.cast::<f64>();
        }
        points.push(Point3::from((sum / n).cast::<f32>()));
        if let (Some(src), Some(dst)) = (intensities, out_i.as_mut()) {
            let s: f64 = group.iter().map(|&(_, i)| src[i as usize] as f64).sum();
            dst.push((s / n) as f32);
        }
        if let (Some(src), Some(dst)) = (normals, out_n.as_mut()) {
            dst.push(average_normal(group.iter().map(|&(_, i)| &src[i as usize])));
        }
    }
    let mut out = PointCloud::new(points);
    if let Some(v) = out_i {
        out = out.with_intensities(v).expect("one intensity per voxel");
    }
    if let Some(v) = out_n {
        out = out.with_normals(v).expect("one normal per voxel");
    }
    Ok(out)
}

fn average_normal<'a>(members: impl Iterator<Item = &'a Normal>) -> Normal {
    let mut sum = Vector3::<f32>::zeros();
    let mut planar = true;
    for n in members {
        sum += n.direction;
        planar &= n.planar;
    }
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
