//! Monte Carlo labelling throughput (Algorithm 1, DESIGN §4) on a KITTI-like simulated sequence:
//! 40 frames of the `urban` world (seed 1) with the default 64-beam × 2000-step sensor (~125k
//! points a scan, 10 Hz, 10 m/s), written once to a temporary directory; `localization`
//! scenario (30-scan map windows), n = 100, every other LabelSpec default.
//!
//! Prints the frames per minute of `label_frame` over frames 10–19 (the frames with complete
//! windows) with the mean breakdown (load, map build, normals, ICP runs), then benchmarks the map
//! build alone and one whole frame. `benches/labelling_peers.py` runs the same problem with
//! Open3D's ICP (or, `--engine small_gicp`, small_gicp's) for a side-by-side ratio.
//!
//! Under `cargo test --benches` (criterion's test mode: no `--bench` argument) the sequence uses a
//! 16 × 500 sensor and n = 4, so the check takes a few seconds.

use std::hint::black_box;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use scancov::cloud::io::sequence::Sequence;
use scancov::labelling::{LabelSpec, ScanCache, Scenario, Timings, build_frame_map, label_frame};
use scancov::sim::output::write_sequence;
use scancov::sim::sensor::SensorConfig;
use scancov::sim::worlds::{self, WorldKind, WorldOptions};

const FRAMES: usize = 40;

fn bench_mode() -> bool {
    std::env::args().any(|a| a == "--bench")
}

fn simulated_sequence(dir: &std::path::Path, full: bool) -> Sequence {
    let world = worlds::build(WorldKind::Urban, 1, &WorldOptions::default());
    let sensor = if full {
        SensorConfig::default()
    } else {
        SensorConfig {
            beams: 16,
            azimuth_steps: 500,
            ..SensorConfig::default()
        }
    };
    let started = Instant::now();
    let out = dir.join("urban");
    let summary = write_sequence(&world, &sensor, FRAMES, 1, &out, |_| {}).expect("simulate");
    eprintln!(
        "labelling bench: simulated {FRAMES} frames of urban ({:.0} points/frame) in {:.1} s",
        summary.points_per_frame_mean,
        started.elapsed().as_secs_f64()
    );
    Sequence::open(&out).expect("open the simulated sequence")
}

fn benches(c: &mut Criterion) {
    let full = bench_mode();
    let dir = tempfile::tempdir().expect("tempdir");
    let sequence = simulated_sequence(dir.path(), full);
    let spec = LabelSpec {
        samples: if full { 100 } else { 4 },
        ..LabelSpec::new(Scenario::Localization)
    };
    let cancel = AtomicBool::new(false);
    let frames: Vec<usize> = if full { (10..20).collect() } else { vec![15] };

    let started = Instant::now();
    let mut sum = Timings::default();
    let mut iterations = 0usize;
    for &frame in &frames {
        let label = label_frame(&sequence, frame, &spec, &cancel).expect("label");
        let t = label.timings;
        sum.load += t.load;
        sum.map_build += t.map_build;
        sum.normals += t.normals;
        sum.icp += t.icp;
        iterations += label.runs.iter().map(|r| r.iterations).sum::<usize>();
        if frame == frames[0] {
            eprintln!(
                "labelling bench: frame {frame}: {} map points, {} scan points, converged {:.2}",
                label.map_points, label.scan_points, label.converged_fraction
            );
        }
    }
    let seconds = started.elapsed().as_secs_f64();
    let n = frames.len() as f64;
    eprintln!(
        "labelling bench: {} threads, localization, n = {}: {:.2} s/frame, {:.2} frames/min \
         (mean: load {:.3} s, map build {:.3} s, normals {:.3} s, ICP {:.2} s; {:.1} iterations/run)",
        rayon::current_num_threads(),
        spec.samples,
        seconds / n,
        60.0 * n / seconds,
        sum.load / n,
        sum.map_build / n,
        sum.normals / n,
        sum.icp / n,
        iterations as f64 / (n * spec.samples as f64),
    );

    // Ten samples of each (criterion's minimum); the times fit a 2-core machine.
    let mut group = c.benchmark_group("labelling");
    group.sample_size(10);
    group.warm_up_time(Duration::from_millis(500));
    group.measurement_time(Duration::from_secs(5));
    group.bench_function("map_and_normals/localization", |b| {
        b.iter(|| {
            let mut cache = ScanCache::new();
            build_frame_map(
                &sequence,
                black_box(15),
                &spec,
                &mut cache,
                &AtomicBool::new(false),
            )
            .expect("map")
        })
    });
    group.measurement_time(Duration::from_secs(60));
    group.bench_function(format!("frame/localization_n{}", spec.samples), |b| {
        b.iter(|| label_frame(&sequence, black_box(15), &spec, &cancel).expect("label"))
    });
    group.finish();
}

criterion_group!(labelling, benches);
criterion_main!(labelling);
