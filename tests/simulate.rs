//! `scancov simulate` and `sim::output` end to end: determinism, reading the sequence back,
//! errors, and the preview PNG.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use nalgebra::Point3;
use scancov::cloud::PointCloud;
use scancov::cloud::io::sequence::Sequence;
use scancov::geometry::so3;
use scancov::sim::SimError;
use scancov::sim::output::{
    frame_time, kitti_cam_from_velo, max_frames, scan_frame, write_sequence,
};
use scancov::sim::preview::write_preview;
use scancov::sim::route::Route;
use scancov::sim::sensor::SensorConfig;
use scancov::sim::world::{Mover, Object, ObjectKind, Primitive, World};
use scancov::sim::worlds::{self, WorldKind, WorldOptions};

fn scancov(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_scancov"))
        .args(args)
        .output()
        .expect("run scancov")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn succeeded(out: &Output) {
    assert!(out.status.success(), "scancov failed: {}", stderr(out));
}

fn failed_with(out: &Output, parts: &[&str]) -> String {
    assert!(!out.status.success(), "scancov should have failed");
    let msg = stderr(out);
    for part in parts {
        assert!(msg.contains(part), "expected {part:?} in: {msg}");
    }
    msg
}

fn small_sensor() -> SensorConfig {
    SensorConfig {
        beams: 16,
        azimuth_steps: 500,
        ..SensorConfig::default()
    }
}

/// Writes a reduced sensor JSON (16 beams × 500 steps) into `dir`.
fn sensor_file(dir: &Path) -> String {
    let path = dir.join("sensor.json");
    fs::write(&path, r#"{ "beams": 16, "azimuth_steps": 500 }"#).unwrap();
    path.display().to_string()
}

fn cuboid(center: [f64; 3], half_extents: [f64; 3], yaw: f64, kind: ObjectKind) -> Object {
    Object {
        primitive: Primitive::Cuboid {
            center,
            half_extents,
            yaw,
        },
        reflectivity: 0.6,
        kind,
    }
}

/// A ground slab (top at z = 0), a wall along the road at y = 9.5, two buildings, a tree and a
/// car driving along; a straight 200 m route.
fn hand_world() -> World {
    World {
        name: "hand".into(),
        seed: 3,
        objects: vec![
            cuboid(
                [100.0, 0.0, -0.5],
                [200.0, 200.0, 0.5],
                0.0,
                ObjectKind::Ground,
            ),
            cuboid([100.0, 10.0, 2.0], [100.0, 0.5, 2.0], 0.0, ObjectKind::Wall),
            cuboid(
                [30.0, -15.0, 6.0],
                [6.0, 4.0, 6.0],
                0.3,
                ObjectKind::Building,
            ),
            cuboid(
                [60.0, -14.0, 4.0],
                [5.0, 5.0, 4.0],
                -0.2,
                ObjectKind::Building,
            ),
            Object {
                primitive: Primitive::Cylinder {
                    base: [20.0, -6.0, 0.0],
                    radius: 0.8,
                    height: 6.0,
                },
                reflectivity: 0.3,
                kind: ObjectKind::Tree,
            },
        ],
        movers: vec![Mover {
            object: cuboid([15.0, -3.5, 0.8], [2.2, 0.9, 0.8], 0.0, ObjectKind::Car),
            velocity: [8.0, 0.0, 0.0],
        }],
        route: Route::new(vec![[0.0, 0.0, 0.0], [200.0, 0.0, 0.0]], 10.0, 1.73),
    }
}

/// Every file under `dir`, by relative path, with its bytes.
fn tree(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for entry in fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(root, &path, out);
            } else {
                let rel = path.strip_prefix(root).unwrap().to_path_buf();
                out.insert(rel, fs::read(&path).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

fn assert_same_tree(a: &Path, b: &Path) {
    let (ta, tb) = (tree(a), tree(b));
    assert_eq!(
        ta.keys().collect::<Vec<_>>(),
        tb.keys().collect::<Vec<_>>(),
        "same file names"
    );
    for (name, bytes) in &ta {
        assert!(bytes == &tb[name], "{} differs", name.display());
    }
}

fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

#[test]
fn library_output_is_byte_identical_for_one_seed_and_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let world = hand_world();
    let sensor = small_sensor();
    let run = |name: &str, seed: u64, threads: usize| {
        let out = dir.path().join(name);
        in_pool(threads, || {
            write_sequence(&world, &sensor, 4, seed, &out, |_| {}).unwrap()
        });
        out
    };
    let a = run("a", 11, 1);
    let b = run("b", 11, 4);
    assert_same_tree(&a, &b);
    let names: Vec<String> = tree(&a).keys().map(|p| p.display().to_string()).collect();
    assert_eq!(
        names,
        [
            "calib.txt",
            "poses.txt",
            "times.txt",
            "velodyne/000000.bin",
            "velodyne/000001.bin",
            "velodyne/000002.bin",
            "velodyne/000003.bin",
            "wheel_speed.txt",
            "world.json"
        ]
    );
    // Another seed changes the noise, not the layout.
    let c = run("c", 12, 2);
    let (ta, tc) = (tree(&a), tree(&c));
    assert_ne!(
        ta[Path::new("velodyne/000000.bin")],
        tc[Path::new("velodyne/000000.bin")]
    );
    assert_eq!(ta[Path::new("poses.txt")], tc[Path::new("poses.txt")]);
}

#[test]
fn cli_output_is_byte_identical_for_one_seed_and_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let sensor = sensor_file(dir.path());
    let run = |name: &str, threads: &str| {
        let out = dir.path().join(name);
        let o = out.display().to_string();
        succeeded(&scancov(&[
            "simulate",
            "--world",
            "tunnel",
            "--frames",
            "3",
            "--seed",
            "5",
            "--sensor",
            &sensor,
            "--out",
            &o,
            "--threads",
            threads,
            "--moving-objects",
        ]));
        out
    };
    let (a, b) = (run("a", "1"), run("b", "4"));
    assert_same_tree(&a, &b);
    assert_eq!(tree(&a).len(), 3 + 5);
}

/// `--motion-distortion` and `--surface-roughness` change the scans, not the poses, times or
/// wheel speeds, and world.json's sensor records both.
#[test]
fn raw_and_textured_scans_keep_the_drive_and_are_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let sensor = sensor_file(dir.path());
    let run = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let o = out.display().to_string();
        let mut args = vec![
            "simulate", "--world", "urban", "--frames", "3", "--seed", "2", "--sensor", &sensor,
            "--out", &o,
        ];
        args.extend_from_slice(extra);
        succeeded(&scancov(&args));
        out
    };
    let plain = run("plain", &[]);
    let raw = run("raw", &["--motion-distortion"]);
    let rough = run("rough", &["--surface-roughness", "0.03"]);
    let (tp, tr, tt) = (tree(&plain), tree(&raw), tree(&rough));
    for file in ["poses.txt", "times.txt", "wheel_speed.txt"] {
        assert_eq!(tp[Path::new(file)], tr[Path::new(file)], "{file}");
        assert_eq!(tp[Path::new(file)], tt[Path::new(file)], "{file}");
    }
    // By frame 2 the car is moving (urban starts from rest).
    let scan = |t: &BTreeMap<PathBuf, Vec<u8>>, k: usize| {
        t[&PathBuf::from(format!("velodyne/{k:06}.bin"))].clone()
    };
    assert_ne!(scan(&tp, 2), scan(&tr, 2), "a moving raw scan is distorted");
    assert_ne!(scan(&tp, 0), scan(&tt, 0), "the texture changes every scan");
    let sensor_of = |dir: &Path| -> serde_json::Value {
        let world: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(dir.join("world.json")).unwrap()).unwrap();
        world["sensor"].clone()
    };
    assert_eq!(sensor_of(&plain)["motion_distortion"], false);
    assert_eq!(sensor_of(&raw)["motion_distortion"], true);
    assert_eq!(sensor_of(&rough)["surface_roughness"], 0.03);
}

#[test]
fn sequence_reads_back_with_world_poses_times_and_scans() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("seq");
    let world = hand_world();
    let sensor = SensorConfig {
        range_noise: 0.001,
        ..small_sensor()
    };
    let frames = 6;
    let summary = write_sequence(&world, &sensor, frames, 9, &out, |_| {}).unwrap();
    assert_eq!(summary.frames, frames);
    assert_eq!(summary.route_length, 200.0);
    assert_eq!(summary.max_frames, 201);

    let seq = Sequence::open(&out).unwrap();
    assert_eq!(seq.len(), frames);
    let times = seq.times.as_ref().expect("times.txt");
    let tr = seq.calib.expect("calib.txt");
    let expected_tr = kitti_cam_from_velo();
    assert!((tr.to_matrix() - expected_tr.to_matrix()).amax() < 1e-12);
    assert!(
        (tr.rotation.matrix() - nalgebra::Matrix3::identity()).amax() > 0.5,
        "Tr must not be the identity"
    );
    let mut total = 0;
    assert_eq!(times.len(), frames);
    // The odometer: the route's speed, off by its 0.5 % scale and 0.05 m/s noise, recorded in
    // world.json with the scale error it drew.
    let speeds = seq.wheel_speeds.as_ref().expect("wheel_speed.txt");
    let manifest: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(out.join("world.json")).unwrap()).unwrap();
    let scale = manifest["odometer"]["scale_error"].as_f64().unwrap();
    assert!(scale.abs() < 0.03, "{scale}");
    for (k, &v) in speeds.iter().enumerate() {
        let truth = world.route.speed_at_time(times[k]) * (1.0 + scale);
        assert!((v - truth).abs() < 0.25, "frame {k}: {v} m/s vs {truth}");
    }
    for (k, &time) in times.iter().enumerate() {
        let t = k as f64 / 10.0;
        assert_eq!(time, t);
        let truth = world.route.sensor_pose_at_time(t);
        let got = &seq.poses[k];
        assert!(
            (got.translation - truth.translation).amax() < 1e-6,
            "frame {k}: {got:?} vs {truth:?}"
        );
        let angle = so3::angle(&(got.rotation.inverse() * truth.rotation));
        assert!(angle < 1e-6, "frame {k}: rotation off by {angle} rad");

        let scan = seq.load_scan(k).unwrap();
        let scene = world.scene_at(frame_time(&sensor, k));
        let (_, expected) = scan_frame(&world, scene.as_ref(), &sensor, 9, k);
        assert_eq!(scan.len(), expected.len(), "frame {k}");
        assert_eq!(scan.points(), expected.points());
        assert_eq!(scan.intensities(), expected.intensities());
        assert!(scan.len() > 1000, "frame {k}: {} points", scan.len());
        total += scan.len();

        // The scan is in the sensor frame: moved to the world it lies on the ground, the wall
        // face, or an object away from both.
        let on_ground_or_wall = scan
            .transformed(got)
            .points()
            .iter()
            .filter(|p| p.z.abs() < 0.01 || (p.y - 9.5).abs() < 0.01)
            .count();
        assert!(
            on_ground_or_wall as f64 > 0.8 * scan.len() as f64,
            "frame {k}: {on_ground_or_wall} of {}",
            scan.len()
        );
    }
    assert_eq!(summary.points_total, total);

    let manifest: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(out.join("world.json")).unwrap()).unwrap();
    assert_eq!(manifest["frames"], frames);
    assert_eq!(manifest["seed"], 9);
    assert_eq!(manifest["rate_hz"], 10.0);
    assert_eq!(manifest["scancov_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(manifest["sensor"]["beams"], 16);
    assert!(manifest["note"].as_str().unwrap().contains("CAMERA-frame"));
    let back: World = serde_json::from_value(manifest["world"].clone()).unwrap();
    assert_eq!(back.name, "hand");
    assert_eq!(back.objects.len(), world.objects.len());
    assert_eq!(back.movers.len(), 1);
}

#[test]
fn movers_move_between_frames() {
    let world = hand_world();
    let sensor = small_sensor();
    // The car drives at 8 m/s beside a sensor at 10 m/s: after 1 s it is 2 m further behind.
    let car_points = |k: usize| {
        let scene = world.scene_at(frame_time(&sensor, k));
        let (pose, cloud) = scan_frame(&world, scene.as_ref(), &sensor, 0, k);
        let pts: Vec<Point3<f32>> = cloud
            .transformed(&pose)
            .points()
            .iter()
            .copied()
            .filter(|p| p.y < -2.4 && p.y > -4.5 && p.z > 0.05 && p.x.abs() < 60.0)
            .collect();
        let mean_x = pts.iter().map(|p| p.x as f64).sum::<f64>() / pts.len() as f64;
        (pts.len(), mean_x)
    };
    let (n0, x0) = car_points(0);
    let (n1, x1) = car_points(10);
    assert!(n0 > 20 && n1 > 20, "{n0} {n1}");
    assert!((x1 - x0 - 8.0).abs() < 1.0, "car moved {} m", x1 - x0);
}

#[test]
fn cli_tunnel_sequence_reads_back_against_the_built_world() {
    let dir = tempfile::tempdir().unwrap();
    let sensor = sensor_file(dir.path());
    let out = dir.path().join("tunnel");
    let o = out.display().to_string();
    let result = scancov(&[
        "simulate", "--world", "tunnel", "--frames", "4", "--seed", "2", "--sensor", &sensor,
        "--out", &o,
    ]);
    succeeded(&result);
    assert!(
        stderr(&result).contains("wrote 4 frames"),
        "{}",
        stderr(&result)
    );
    let world = worlds::build(
        WorldKind::Tunnel,
        2,
        &WorldOptions {
            moving_objects: false,
            constant_speed: false,
        },
    );
    let seq = Sequence::open(&out).unwrap();
    assert_eq!(seq.len(), 4);
    for k in 0..4 {
        let truth = world.route.sensor_pose_at_time(k as f64 / 10.0);
        assert!((seq.poses[k].translation - truth.translation).amax() < 1e-6);
        let angle = so3::angle(&(seq.poses[k].rotation.inverse() * truth.rotation));
        assert!(angle < 1e-6);
        assert!(!seq.load_scan(k).unwrap().is_empty());
    }
}

#[test]
fn non_empty_output_is_refused_and_left_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let sensor = sensor_file(dir.path());
    let out = dir.path().join("mine");
    fs::create_dir(&out).unwrap();
    fs::write(out.join("poses.txt"), "precious\n").unwrap();
    let o = out.display().to_string();
    let result = scancov(&[
        "simulate", "--world", "tunnel", "--frames", "2", "--sensor", &sensor, "--out", &o,
    ]);
    failed_with(&result, &["mine", "not empty", "refusing"]);
    assert_eq!(
        fs::read_to_string(out.join("poses.txt")).unwrap(),
        "precious\n"
    );
    assert_eq!(fs::read_dir(&out).unwrap().count(), 1);

    let err = write_sequence(&hand_world(), &small_sensor(), 2, 0, &out, |_| {}).unwrap_err();
    assert!(matches!(err, SimError::OutputNotEmpty { .. }), "{err}");
    // An existing empty directory is fine.
    let empty = dir.path().join("empty");
    fs::create_dir(&empty).unwrap();
    write_sequence(&hand_world(), &small_sensor(), 2, 0, &empty, |_| {}).unwrap();
}

#[test]
fn bad_sensor_files_name_the_file_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out").display().to_string();
    let cases = [
        (
            "unknown.json",
            r#"{ "beams": 16, "bogus_field": 1 }"#,
            "bogus_field",
        ),
        ("zero.json", r#"{ "beams": 0 }"#, "beams"),
        (
            "broken.json",
            r#"{ "beams": 16 "#,
            "not a valid sensor config",
        ),
        ("dropout.json", r#"{ "dropout": 1.5 }"#, "dropout"),
    ];
    for (name, text, field) in cases {
        let path = dir.path().join(name);
        fs::write(&path, text).unwrap();
        let p = path.display().to_string();
        let result = scancov(&[
            "simulate", "--world", "open", "--frames", "1", "--sensor", &p, "--out", &out,
        ]);
        failed_with(&result, &[name, field]);
    }
    let result = scancov(&[
        "simulate",
        "--world",
        "open",
        "--frames",
        "1",
        "--sensor",
        "/nonexistent/s.json",
        "--out",
        &out,
    ]);
    failed_with(&result, &["s.json"]);
    assert!(!Path::new(&out).exists(), "nothing written on bad input");

    let bad = SensorConfig {
        beams: 0,
        ..small_sensor()
    };
    let err = write_sequence(&hand_world(), &bad, 1, 0, Path::new(&out), |_| {}).unwrap_err();
    assert!(matches!(err, SimError::InvalidSensor(_)), "{err}");
}

#[test]
fn zero_or_too_many_frames_and_bad_worlds_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let sensor = sensor_file(dir.path());
    let out = dir.path().join("out");
    let o = out.display().to_string();
    let result = scancov(&[
        "simulate", "--world", "urban", "--frames", "0", "--sensor", &sensor, "--out", &o,
    ]);
    failed_with(&result, &["frames must be at least 1"]);
    let result = scancov(&[
        "simulate",
        "--world",
        "urban",
        "--frames",
        "100000000",
        "--sensor",
        &sensor,
        "--out",
        &o,
    ]);
    failed_with(&result, &["100000000 frames", "at most", "route"]);
    let result = scancov(&["simulate", "--world", "mars", "--frames", "1", "--out", &o]);
    failed_with(&result, &["mars"]);
    assert!(!out.exists(), "nothing written on bad input");

    // The hand world: 200 m at 10 m/s and 10 Hz holds frames at 0, 1, …, 200 m.
    let world = hand_world();
    let err = write_sequence(&world, &small_sensor(), 202, 0, &out, |_| {}).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(
            err,
            SimError::RouteTooShort {
                max_frames: 201,
                ..
            }
        ),
        "{msg}"
    );
    assert!(
        msg.contains("at most 201 frames") && msg.contains("200.0 m"),
        "{msg}"
    );
    assert!(matches!(
        write_sequence(&world, &small_sensor(), 0, 0, &out, |_| {}),
        Err(SimError::NoFrames)
    ));
    assert!(!out.exists());
}

fn png_size(path: &Path) -> (u32, u32) {
    let bytes = fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().unwrap();
    let info = reader.info();
    let (w, h) = (info.width, info.height);
    assert_eq!(info.color_type, png::ColorType::Rgb);
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    reader.next_frame(&mut buf).unwrap();
    (w, h)
}

#[test]
fn preview_is_a_valid_png_of_the_declared_size() {
    let dir = tempfile::tempdir().unwrap();
    let sensor = sensor_file(dir.path());
    let out = dir.path().join("seq").display().to_string();
    let png_path = dir.path().join("preview.png");
    let p = png_path.display().to_string();
    succeeded(&scancov(&[
        "simulate",
        "--world",
        "urban",
        "--frames",
        "1",
        "--seed",
        "1",
        "--sensor",
        &sensor,
        "--out",
        &out,
        "--preview",
        &p,
        "--preview-size",
        "300",
    ]));
    assert_eq!(png_size(&png_path), (300, 300));

    let lib_png = dir.path().join("lib.png");
    let world = hand_world();
    let scene = world.scene_at(0.0);
    let (pose, cloud) = scan_frame(&world, scene.as_ref(), &small_sensor(), 0, 0);
    write_preview(&lib_png, &world, &cloud.transformed(&pose), 200).unwrap();
    assert_eq!(png_size(&lib_png), (200, 200));
    write_preview(&lib_png, &world, &PointCloud::new(vec![]), 64).unwrap();
    assert_eq!(png_size(&lib_png), (64, 64));
}

#[test]
fn help_lists_the_sensor_defaults() {
    let result = scancov(&["simulate", "--help"]);
    succeeded(&result);
    let text = String::from_utf8_lossy(&result.stdout);
    for part in [
        "sensor defaults: 64 beams, +2.0°..−24.8°, 2000 steps, 10 Hz, 120 m, σ 2 cm, 2% dropout",
        "--world",
        "--moving-objects",
        "--constant-speed",
        "speed profile",
        "world.route.profile",
        "--preview",
        "KITTI",
    ] {
        assert!(text.contains(part), "{part:?} not in:\n{text}");
    }
}

/// A sensor so small that a whole route of frames is quick to write (2 beams × 8 steps).
fn tiny_sensor_file(dir: &Path) -> String {
    let path = dir.join("tiny.json");
    fs::write(&path, r#"{ "beams": 2, "azimuth_steps": 8 }"#).unwrap();
    path.display().to_string()
}

fn world_json(out: &Path) -> serde_json::Value {
    serde_json::from_str(&fs::read_to_string(out.join("world.json")).unwrap()).unwrap()
}

/// `scancov simulate` into `dir/name` with `extra` arguments; the sequence read back.
fn simulate(dir: &Path, name: &str, args: &[&str]) -> (PathBuf, Sequence) {
    let out = dir.join(name);
    let o = out.display().to_string();
    let mut all = vec!["simulate", "--out", &o];
    all.extend_from_slice(args);
    succeeded(&scancov(&all));
    let seq = Sequence::open(&out).unwrap();
    (out, seq)
}

/// Speeds (m/s) and accelerations (m/s²) by finite differences of the sensor positions of
/// frames `1/rate` s apart.
fn finite_differences(seq: &Sequence, rate: f64) -> (Vec<f64>, Vec<f64>) {
    let v: Vec<f64> = seq
        .poses
        .windows(2)
        .map(|w| (w[1].translation - w[0].translation).norm() * rate)
        .collect();
    let a = v.windows(2).map(|w| (w[1] - w[0]) * rate).collect();
    (v, a)
}

#[test]
fn cli_urban_speed_profile_keeps_its_bounds_stops_and_is_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let sensor = tiny_sensor_file(dir.path());
    // The whole route: as many frames as it holds.
    let world = worlds::build(WorldKind::Urban, 1, &WorldOptions::default());
    let tiny = SensorConfig {
        beams: 2,
        azimuth_steps: 8,
        ..SensorConfig::default()
    };
    let frames = max_frames(&world, &tiny);
    assert!(frames >= 1000, "{frames}");
    let n = frames.to_string();
    let (out, seq) = simulate(
        dir.path(),
        "urban",
        &[
            "--world", "urban", "--frames", &n, "--seed", "1", "--sensor", &sensor,
        ],
    );
    assert_eq!(seq.len(), frames);
    // Frame times stay at the sensor period.
    let times = seq.times.as_ref().unwrap();
    for (k, &t) in times.iter().enumerate() {
        assert!((t - k as f64 / 10.0).abs() < 1e-9, "frame {k} at {t} s");
    }

    let (v, a) = finite_differences(&seq, 10.0);
    let v_max = v.iter().copied().fold(0.0, f64::max);
    let v_min = v.iter().copied().fold(f64::INFINITY, f64::min);
    let a_max = a.iter().map(|a| a.abs()).fold(0.0, f64::max);
    eprintln!("urban seed 1: {frames} frames, {v_min:.3}–{v_max:.2} m/s, |a| ≤ {a_max:.3} m/s²");
    assert!(v_max <= 25.0 + 0.01, "{v_max} m/s");
    assert!(a_max <= 3.0 + 0.05, "{a_max} m/s²");
    assert!(
        v_max - v_min > 5.0,
        "the speed hardly varies: {v_min}–{v_max} m/s"
    );
    // It starts from rest, and waits: frames with (next to) no motion, a second and more.
    assert!(v[0] < 0.5, "first step {} m/s", v[0]);
    let still = v.iter().filter(|&&v| v < 1e-3).count();
    assert!(still >= 15, "{still} still frame intervals");
    let longest_wait = v.split(|&v| v >= 1e-3).map(|run| run.len()).max().unwrap();
    assert!(longest_wait >= 15, "longest wait {longest_wait} intervals");

    // world.json records the profile, and the world it holds reproduces every pose.
    let manifest = world_json(&out);
    let profile = &manifest["world"]["route"]["profile"];
    let segments = profile["segments"].as_array().expect("segments");
    assert!(segments.len() > 10, "{} segments", segments.len());
    for g in segments {
        for field in ["t", "s", "v", "a", "duration"] {
            assert!(g[field].is_number(), "segment field {field}: {g}");
        }
        let (v, a) = (g["v"].as_f64().unwrap(), g["a"].as_f64().unwrap());
        assert!((0.0..=25.0).contains(&v) && a.abs() <= 3.0, "{g}");
    }
    let stops = profile["plan"]["stops"].as_array().expect("plan.stops");
    assert!(!stops.is_empty());
    assert!(stops.iter().all(|s| s["wait"].as_f64().unwrap() >= 2.0));
    assert!(profile["plan"]["limits"].as_array().unwrap().len() > 5);
    assert!(profile["duration"].as_f64().unwrap() * 10.0 >= (frames - 1) as f64);
    assert!(manifest["note"].as_str().unwrap().contains("profile"));
    let back: World = serde_json::from_value(manifest["world"].clone()).unwrap();
    for (k, pose) in seq.poses.iter().enumerate() {
        let truth = back.route.sensor_pose_at_time(k as f64 / 10.0);
        assert!(
            (pose.translation - truth.translation).amax() < 1e-6,
            "frame {k}: {pose:?} vs {truth:?}"
        );
    }
    // Where the plan says it stops, it stands still.
    for stop in stops {
        let s = stop["s"].as_f64().unwrap();
        let at = back.route.world_from_sensor(s).translation;
        let standing = seq
            .poses
            .iter()
            .filter(|p| (p.translation - at).norm() < 1e-6)
            .count();
        let wait = stop["wait"].as_f64().unwrap();
        assert!(
            standing as f64 >= wait * 10.0 - 1.0,
            "{standing} frames at the stop {s} m for {wait} s"
        );
    }
}

#[test]
fn cli_same_seed_same_poses_and_another_seed_another_profile() {
    let dir = tempfile::tempdir().unwrap();
    let sensor = tiny_sensor_file(dir.path());
    // The tunnel's route is the same straight line for every seed: only the profile differs.
    let run = |name: &str, seed: &str| {
        simulate(
            dir.path(),
            name,
            &[
                "--world", "tunnel", "--frames", "1000", "--seed", seed, "--sensor", &sensor,
            ],
        )
    };
    let (out_a, a) = run("a", "2");
    let (_, b) = run("b", "2");
    let (out_c, c) = run("c", "3");
    let gap = |x: &Sequence, y: &Sequence| {
        x.poses
            .iter()
            .zip(&y.poses)
            .map(|(p, q)| (p.translation - q.translation).norm())
            .fold(0.0, f64::max)
    };
    assert!(
        gap(&a, &b) < 1e-9,
        "same seed, poses differ by {} m",
        gap(&a, &b)
    );
    assert!(
        gap(&a, &c) > 1.0,
        "another seed, poses differ by {} m only",
        gap(&a, &c)
    );
    let (wa, wc) = (world_json(&out_a), world_json(&out_c));
    assert_eq!(
        wa["world"]["route"]["waypoints"],
        wc["world"]["route"]["waypoints"]
    );
    assert_ne!(
        wa["world"]["route"]["profile"],
        wc["world"]["route"]["profile"]
    );
    // Both change speed along the way.
    for seq in [&a, &c] {
        let (v, a) = finite_differences(seq, 10.0);
        let spread =
            v.iter().copied().fold(0.0, f64::max) - v.iter().copied().fold(f64::INFINITY, f64::min);
        assert!(spread > 0.5, "tunnel speed spread {spread} m/s in 100 s");
        assert!(a.iter().all(|a| a.abs() <= 3.05));
    }
}

#[test]
fn cli_constant_speed_spaces_frames_evenly_and_records_no_profile() {
    let dir = tempfile::tempdir().unwrap();
    let sensor = tiny_sensor_file(dir.path());
    let args = [
        "--world",
        "urban",
        "--frames",
        "60",
        "--seed",
        "1",
        "--sensor",
        &sensor,
        "--moving-objects",
    ];
    let (out, seq) = simulate(
        dir.path(),
        "constant",
        &[&args[..], &["--constant-speed"]].concat(),
    );
    let (v, _) = finite_differences(&seq, 10.0);
    // Urban at 10 m/s, 10 Hz: 1 m of route between frames. (The chord of a 1 m step on a turn
    // of 12 m radius is 0.3 mm shorter, and the curve's arc-length table is good to a few
    // tenths of a millimetre: hence 1 cm/s, against ≥ 1 m/s of change with a profile.)
    for (k, v) in v.iter().enumerate() {
        assert!((v - 10.0).abs() < 0.01, "interval {k}: {v} m/s");
    }
    let manifest = world_json(&out);
    assert!(manifest["world"]["route"].get("profile").is_none());
    assert!(!manifest["note"].as_str().unwrap().contains("profile"));
    assert_eq!(manifest["world"]["route"]["speed"], 10.0);
    let built = worlds::build(
        WorldKind::Urban,
        1,
        &WorldOptions {
            moving_objects: true,
            constant_speed: true,
        },
    );
    let back: World = serde_json::from_value(manifest["world"].clone()).unwrap();
    assert_eq!(back, built);
    for (k, pose) in seq.poses.iter().enumerate() {
        let truth = built.route.world_from_sensor(10.0 * (k as f64 / 10.0));
        assert!(
            (pose.translation - truth.translation).amax() < 1e-6,
            "frame {k}"
        );
    }
    // The same world with its profile: the same objects, another drive (from rest).
    let (out_p, profiled) = simulate(dir.path(), "profile", &args);
    let (v, _) = finite_differences(&profiled, 10.0);
    let first = v[0];
    assert!(first < 0.5 && v.iter().any(|&v| (v - first).abs() > 1.0));
    let with_profile: World = serde_json::from_value(world_json(&out_p)["world"].clone()).unwrap();
    assert_eq!(with_profile.objects, back.objects);
    assert!(with_profile.route.profile.is_some());
}
