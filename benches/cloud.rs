//! Point-cloud preprocessing: voxel downsampling of 120k points, normals of a 50k-point map, and
//! the 20 nearest neighbours of each of its points alone (the normals' share); ICP's nearest-one
//! and nearest-two searches of 50k queries near that map; each search beside kiddo's over the
//! same points (what scancov searched with before `NearestTree`).
//!
//! Uses the real data under `$SCANCOV_REAL_DATA` (small_gicp pair, riverside02) when set, and
//! synthetic room samples of the same sizes otherwise (said on stderr).

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Point3;
use scancov::cloud::PointCloud;
use scancov::cloud::io::{read_cloud, sequence::Sequence};
use scancov::cloud::nearest::NearestTree;
use scancov::cloud::normals::{NormalConfig, estimate_normals};
use scancov::cloud::synthetic::{room, sample};
use scancov::cloud::voxel::voxel_downsample;
use scancov::geometry::Se3;

/// kiddo's immutable layout as scancov used it before `NearestTree` (Eytzinger stems, flat
/// buckets of 32).
type KiddoTree = kiddo::KdTree<
    f32,
    u32,
    kiddo::stem_strategies::Eytzinger,
    kiddo::leaf_strategies::FlatVec<f32, u32, 3, 32>,
    3,
    32,
>;

fn real_data() -> Option<PathBuf> {
    let dir = std::env::var_os("SCANCOV_REAL_DATA").map(PathBuf::from);
    if dir.is_none() {
        eprintln!("SCANCOV_REAL_DATA not set: benchmarking synthetic clouds instead");
    }
    dir
}

fn first_n(cloud: &PointCloud, n: usize) -> PointCloud {
    cloud.select(&(0..n.min(cloud.len())).collect::<Vec<_>>())
}

/// 120k points: the real pair's two scans together, or a dense synthetic room.
fn cloud_120k(real: &Option<PathBuf>) -> PointCloud {
    let mut cloud = match real {
        Some(dir) => {
            let pair = dir.join("small_gicp_pair");
            let mut c = read_cloud(&pair.join("source.ply")).expect("source.ply");
            c.extend(&read_cloud(&pair.join("target.ply")).expect("target.ply"));
            c
        }
        None => sample(&room(), 140.0, 0.01, &Se3::identity(), 1),
    };
    cloud = first_n(&cloud, 120_000);
    assert_eq!(cloud.len(), 120_000);
    cloud
}

/// A 50k-point map: riverside02 scans placed with their poses, or a synthetic room.
fn map_50k(real: &Option<PathBuf>) -> PointCloud {
    let map = match real {
        Some(dir) => {
            let seq = Sequence::open(&dir.join("riverside02")).expect("riverside02");
            let mut map = PointCloud::default();
            for (i, pose) in seq.poses.iter().enumerate().take(5) {
                map.extend(&seq.load_scan(i).expect("scan").transformed(pose));
            }
            map
        }
        None => sample(&room(), 60.0, 0.01, &Se3::identity(), 2),
    };
    let map = first_n(&map, 50_000);
    assert_eq!(map.len(), 50_000);
    map
}

fn benches(c: &mut Criterion) {
    let real = real_data();
    let dense = cloud_120k(&real);
    c.bench_function("voxel_downsample/120k_points/0.1m", |b| {
        b.iter(|| voxel_downsample(black_box(&dense), 0.1).unwrap())
    });
    let map = map_50k(&real);
    let config = NormalConfig::default();
    let points = map.points();
    let kiddo: KiddoTree =
        KiddoTree::new_from_slice(&points.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>())
            .unwrap();
    let tree = NearestTree::build(points).unwrap();
    let k = std::num::NonZeroUsize::new(20).unwrap();
    // The normals' search: the 20 nearest of every map point, collected into a reused Vec.
    c.bench_function("nearest/50k_map/k20", |b| {
        let mut out = Vec::with_capacity(20);
        b.iter(|| {
            let mut sum = 0.0f32;
            for p in points {
                tree.nearest_k(&[p.x, p.y, p.z], k, &mut out);
                sum += out[19].distance_squared;
            }
            sum
        })
    });
    c.bench_function("nearest/50k_map/kiddo/k20", |b| {
        let mut out = Vec::with_capacity(20);
        b.iter(|| {
            let mut sum = 0.0f32;
            for p in points {
                out.clear();
                out.extend(
                    kiddo
                        .query(&[p.x, p.y, p.z])
                        .nearest_n::<kiddo::SquaredEuclidean<f32>>(k)
                        .execute()
                        .into_iter()
                        .map(|n| (n.item, n.distance)),
                );
                sum += out[19].1;
            }
            sum
        })
    });
    // ICP-like queries: off the surface by a few decimetres.
    let queries: Vec<[f32; 3]> = points
        .iter()
        .map(|p| [p.x + 0.3, p.y - 0.2, p.z + 0.1])
        .collect();
    c.bench_function("nearest/50k_map/kiddo/one", |b| {
        b.iter(|| {
            let mut sum = 0.0f32;
            for q in &queries {
                sum += kiddo
                    .query(q)
                    .nearest_one::<kiddo::SquaredEuclidean<f32>>()
                    .execute()
                    .distance;
            }
            sum
        })
    });
    c.bench_function("nearest/50k_map/one", |b| {
        b.iter(|| {
            let mut sum = 0.0f32;
            for q in &queries {
                sum += tree.nearest(q).distance_squared;
            }
            sum
        })
    });
    c.bench_function("nearest/50k_map/two", |b| {
        b.iter(|| {
            let mut sum = 0.0f32;
            for q in &queries {
                sum += tree.nearest_two(q).second.unwrap().distance_squared;
            }
            sum
        })
    });
    c.bench_function("nearest/50k_map/kiddo/two", |b| {
        let two = std::num::NonZeroUsize::new(2).unwrap();
        b.iter(|| {
            let mut sum = 0.0f32;
            for q in &queries {
                sum += kiddo
                    .query(q)
                    .nearest_n::<kiddo::SquaredEuclidean<f32>>(two)
                    .execute()[1]
                    .distance;
            }
            sum
        })
    });
    c.bench_function("nearest/50k_map/build", |b| {
        b.iter(|| NearestTree::build(black_box(points)).unwrap())
    });
    for threads in [1, 0] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let name = format!("normals/50k_map/k20/threads_{}", pool.current_num_threads());
        c.bench_function(&name, |b| {
            b.iter(|| {
                pool.install(|| estimate_normals(black_box(&map), &config, &Point3::origin()))
            })
        });
    }
}

criterion_group! {
    name = cloud;
    config = Criterion::default().sample_size(30);
    targets = benches
}
criterion_main!(cloud);
