//! One full 64 × 2000 scan (KITTI HDL-64 defaults) in the `urban` world, on one thread and on all.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use scancov::sim::sensor::{SensorConfig, scan};
use scancov::sim::worlds::{WorldKind, WorldOptions, build};

fn benches(c: &mut Criterion) {
    let world = build(WorldKind::Urban, 1, &WorldOptions::default());
    let sensor = SensorConfig::default();
    let t = world.route.time_at_distance(150.0);
    let scene = world.scene_at(t).expect("urban has objects");
    let pose = world.route.sensor_pose_at_time(t);
    eprintln!(
        "urban: {} objects, {} points per scan",
        world.objects.len(),
        scan(&scene, &pose, &sensor, 1).len()
    );
    for threads in [1, 0] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let name = format!(
            "sim/urban_scan_64x2000/threads_{}",
            pool.current_num_threads()
        );
        c.bench_function(&name, |b| {
            b.iter(|| pool.install(|| scan(black_box(&scene), &pose, &sensor, 1)))
        });
    }
}

criterion_group! {
    name = sim;
    config = Criterion::default().sample_size(20);
    targets = benches
}
criterion_main!(sim);
