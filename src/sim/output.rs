//! Writes a simulated drive as a KITTI odometry sequence directory:
//!
//! ```text
//! out/
//!   velodyne/NNNNNN.bin   one scan per frame, sensor frame, x y z intensity (f32)
//!   calib.txt             KITTI sequence 00 P0..P3 and Tr (cam_from_velo)
//!   times.txt             k / rate_hz
//!   wheel_speed.txt       the odometer's speed at each frame (m/s, [`super::odometer`])
//!   world.json            the whole world, seed, sensor, frames, rate, scancov version
//!   poses.txt             camera poses T_cam,k = Tr · world_from_sensor_k · Tr⁻¹
//! ```
//!
//! Frame k is taken at t = k / rate_hz: the sensor at `route.sensor_pose_at_time(t)` (at the
//! distance its speed profile, or constant speed, has reached by then) scans
//! `world.scene_at(t)` with its own seed [`frame_seed`]`(seed, k)`, so the output is the same,
//! byte for byte, for the same inputs and any thread count.
//!
//! `poses.txt` is in the camera frame as in KITTI, but expressed in the world frame of
//! `world.json` (the first pose is not the identity): reading the directory back with
//! [`crate::cloud::io::sequence::Sequence::open`] gives `world_from_sensor` exactly.
//!
//! Every file is written to a hidden temporary name and renamed into place; the scans come
//! first and `poses.txt` (what makes the directory a sequence) last, so a killed run never
//! leaves a `poses.txt` that claims scans that are not there.

use std::fs;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nalgebra::Matrix4;
use serde::Serialize;

use super::error::SimError;
use super::odometer::{OdometerReadings, WheelOdometer};
use super::sensor::{SensorConfig, scan, scan_moving};
use super::world::{Scene, World};
use crate::cloud::PointCloud;
use crate::cloud::io::{FormatError, calib, kitti_bin, poses};
use crate::geometry::Se3;

/// What [`write_sequence`] wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SequenceSummary {
    /// The output directory.
    pub out: PathBuf,
    pub frames: usize,
    /// Points written over all scans.
    pub points_total: usize,
    pub points_per_frame_mean: f64,
    pub points_per_frame_min: usize,
    pub points_per_frame_max: usize,
    /// Length of the world's route (m).
    pub route_length: f64,
    /// Distance driven from the first frame to the last (m).
    pub distance: f64,
    /// Simulated time of the last frame (s).
    pub duration: f64,
    /// The most frames this world's route allows at its speed (profile) and this rate.
    pub max_frames: usize,
    /// Wall-clock time the run took.
    pub elapsed: Duration,
}

/// KITTI odometry sequence 00's `Tr` (velodyne → camera 0), re-orthonormalised.
pub fn kitti_cam_from_velo() -> Se3 {
    #[rustfmt::skip]
    let m = Matrix4::new(
        4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02,
        -7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02,
        9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01,
        0.0, 0.0, 0.0, 1.0,
    );
    Se3::from_matrix(&m).expect("KITTI sequence 00 Tr is a rigid transform")
}

/// SplitMix64's finaliser: a bijective, well-mixed hash of a 64-bit value.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The scan seed of frame `k` of a run with `seed`.
pub fn frame_seed(seed: u64, k: usize) -> u64 {
    splitmix64(splitmix64(seed) ^ splitmix64(k as u64 ^ 0x5CA7_C0F5_0000_0000))
}

/// Time of frame `k` (s).
pub fn frame_time(sensor: &SensorConfig, k: usize) -> f64 {
    k as f64 / sensor.rate_hz
}

/// The most frames the world's route holds at the sensor's rate: the last one must not be
/// beyond the route's end, reached at [`Route::duration`](super::route::Route::duration). A
/// route that never gets there (constant speed ≤ 0: standing still) holds any number.
pub fn max_frames(world: &World, sensor: &SensorConfig) -> usize {
    let route = &world.route;
    let intervals = match &route.profile {
        None if !(route.speed.is_finite() && route.speed > 0.0) => return usize::MAX,
        None => route.length() * sensor.rate_hz / route.speed,
        Some(profile) => profile.duration * sensor.rate_hz,
    };
    if !intervals.is_finite() {
        return usize::MAX;
    }
    // A hair of slack so that a route exactly N intervals long holds N + 1 frames.
    let intervals = (intervals * (1.0 + 1e-12) + 1e-9).floor();
    if intervals >= (usize::MAX / 2) as f64 {
        usize::MAX
    } else {
        intervals as usize + 1
    }
}

/// Distance driven from the first frame to frame `k` (m).
fn distance_at_frame(world: &World, sensor: &SensorConfig, k: usize) -> f64 {
    let route = &world.route;
    match &route.profile {
        None => route.speed.max(0.0) * frame_time(sensor, k),
        Some(_) => route.distance_at_time(frame_time(sensor, k)),
    }
}

/// Checks the inputs of a run (sensor config, frame count, route length) without writing.
pub fn check_inputs(world: &World, sensor: &SensorConfig, frames: usize) -> Result<(), SimError> {
    sensor.validate().map_err(SimError::InvalidSensor)?;
    if frames == 0 {
        return Err(SimError::NoFrames);
    }
    let max = max_frames(world, sensor);
    if frames > max {
        let route = &world.route;
        return Err(SimError::RouteTooShort {
            world: world.name.clone(),
            frames,
            time: frame_time(sensor, frames - 1),
            length: route.length(),
            route_time: route.duration(),
            speed: match &route.profile {
                None => format!("at {} m/s", route.speed),
                Some(p) => {
                    let (lo, hi, _) = p.extremes();
                    format!("by its speed profile, {lo:.1}–{hi:.1} m/s")
                }
            },
            rate_hz: sensor.rate_hz,
            max_frames: max,
        });
    }
    Ok(())
}

/// Frame `k`'s pose (`world_from_sensor`) and scan (sensor frame), as [`write_sequence`]
/// writes them. `scene` must be `world.scene_at(frame_time(sensor, k))`; `None` (a world with
/// no objects) scans nothing.
pub fn scan_frame(
    world: &World,
    scene: Option<&Scene>,
    sensor: &SensorConfig,
    seed: u64,
    k: usize,
) -> (Se3, PointCloud) {
    let pose = world.route.sensor_pose_at_time(frame_time(sensor, k));
    let cloud = match scene {
        Some(scene) if sensor.motion_distortion => scan_moving(
            scene,
            |t| world.route.sensor_pose_at_time(t),
            frame_time(sensor, k),
            sensor,
            frame_seed(seed, k),
        ),
        Some(scene) => scan(scene, &pose, sensor, frame_seed(seed, k)),
        None => PointCloud::new(Vec::new())
            .with_intensities(Vec::new())
            .expect("empty"),
    };
    (pose, cloud)
}

/// The content of `world.json`.
#[derive(Serialize)]
struct Manifest<'a> {
    scancov_version: &'static str,
    note: String,
    seed: u64,
    frames: usize,
    rate_hz: f64,
    route_length: f64,
    /// `cam_from_velo`, row-major 3×4, as in calib.txt.
    calib_tr: Vec<[f64; 4]>,
    sensor: &'a SensorConfig,
    /// How wheel_speed.txt was drawn.
    odometer: &'a OdometerReadings,
    world: &'a World,
}

const NOTE: &str = "Synthetic LiDAR sequence in the KITTI odometry layout. \
    velodyne/NNNNNN.bin: scans in the sensor frame (x forward, y left, z up; x y z intensity f32). \
    poses.txt: CAMERA-frame poses T_cam,k = Tr * world_from_sensor_k * Tr^-1 with Tr = \
    cam_from_velo from calib.txt (calib_tr here), expressed in this file's world frame (x east, \
    y north, z up; the first pose is not the identity); world_from_sensor_k = Tr^-1 * T_cam,k * \
    Tr. times.txt: k / rate_hz. wheel_speed.txt: the odometer's speed at frame k (m/s along \
    the sensor's x axis), true speed * (1 + odometer.scale_error) plus white noise of \
    odometer.noise_sigma. Frame k is at t = k / rate_hz along the route, scanning the \
    world with movers moved to t; with sensor.motion_distortion each azimuth step is fired \
    from the pose at its own time in the turn and left uncompensated (a raw scan).";

/// Added to [`NOTE`] for a route with a speed profile (a constant-speed world.json is as it was).
const PROFILE_NOTE: &str = " The distance along the route at t is s(t) of world.route.profile's \
    segments (from time t, at distance s and speed v, constant acceleration a for duration \
    seconds: s + v*tau + a*tau^2/2), not world.route.speed * t; plan holds what shaped them \
    (start, speed limits, stops with their waits). A stopped vehicle gives identical \
    consecutive poses.";

/// Writes `frames` frames of `sensor` driving `world`'s route into `out` (created if missing;
/// refused if it exists and is not empty). `progress` is called with the number of frames
/// written after each one.
pub fn write_sequence(
    world: &World,
    sensor: &SensorConfig,
    frames: usize,
    seed: u64,
    out: &Path,
    progress: impl Fn(usize) + Sync,
) -> Result<SequenceSummary, SimError> {
    let started = Instant::now();
    check_inputs(world, sensor, frames)?;
    prepare_output_dir(out)?;
    let velodyne = out.join("velodyne");
    fs::create_dir(&velodyne).map_err(|e| SimError::io(&velodyne, e))?;

    // Without movers every frame sees the same scene: build its BVH once.
    let static_scene = world.movers.is_empty().then(|| world.scene_at(0.0));
    let mut sensor_poses = Vec::with_capacity(frames);
    let mut counts = Vec::with_capacity(frames);
    for k in 0..frames {
        let moving_scene;
        let scene = match &static_scene {
            Some(scene) => scene.as_ref(),
            None => {
                moving_scene = world.scene_at(frame_time(sensor, k));
                moving_scene.as_ref()
            }
        };
        let (pose, cloud) = scan_frame(world, scene, sensor, seed, k);
        let path = velodyne.join(format!("{k:06}.bin"));
        atomically(&path, |tmp| kitti_bin::write(tmp, &cloud))?;
        sensor_poses.push(pose);
        counts.push(cloud.len());
        progress(k + 1);
    }

    let tr = kitti_cam_from_velo();
    atomically(&out.join("calib.txt"), |tmp| calib::write_calib(tmp, &tr))?;
    let times: Vec<f64> = (0..frames).map(|k| frame_time(sensor, k)).collect();
    atomically(&out.join("times.txt"), |tmp| {
        poses::write_times(tmp, &times)
    })?;
    let odometer = WheelOdometer::default().read(&world.route, &times, seed);
    atomically(&out.join("wheel_speed.txt"), |tmp| {
        poses::write_wheel_speeds(tmp, &odometer.speeds)
    })?;
    let m = tr.to_matrix();
    let manifest = Manifest {
        scancov_version: env!("CARGO_PKG_VERSION"),
        note: match world.route.profile {
            None => NOTE.to_string(),
            Some(_) => format!("{NOTE}{PROFILE_NOTE}"),
        },
        seed,
        frames,
        rate_hz: sensor.rate_hz,
        route_length: world.route.length(),
        calib_tr: (0..3)
            .map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)], m[(r, 3)]])
            .collect(),
        sensor,
        odometer: &odometer,
        world,
    };
    let world_json = out.join("world.json");
    let mut json = serde_json::to_string_pretty(&manifest).map_err(|e| SimError::Encode {
        path: world_json.clone(),
        reason: e.to_string(),
    })?;
    json.push('\n');
    atomically(&world_json, |tmp| {
        fs::write(tmp, &json).map_err(|e| FormatError::io(tmp, e))
    })?;
    let camera_poses = calib::camera_poses_from_sensor(&sensor_poses, &tr);
    atomically(&out.join("poses.txt"), |tmp| {
        poses::write_poses(tmp, &camera_poses)
    })?;

    let points_total: usize = counts.iter().sum();
    Ok(SequenceSummary {
        out: out.to_path_buf(),
        frames,
        points_total,
        points_per_frame_mean: points_total as f64 / frames as f64,
        points_per_frame_min: counts.iter().copied().min().unwrap_or(0),
        points_per_frame_max: counts.iter().copied().max().unwrap_or(0),
        route_length: world.route.length(),
        distance: distance_at_frame(world, sensor, frames - 1),
        duration: frame_time(sensor, frames - 1),
        max_frames: max_frames(world, sensor),
        elapsed: started.elapsed(),
    })
}

/// Creates `out` if it is missing; refuses one that holds anything, or is not a directory.
fn prepare_output_dir(out: &Path) -> Result<(), SimError> {
    match fs::read_dir(out) {
        Ok(mut entries) => {
            if entries.next().is_some() {
                return Err(SimError::OutputNotEmpty {
                    path: out.to_path_buf(),
                });
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            fs::create_dir_all(out).map_err(|e| SimError::io(out, e))
        }
        Err(_) if out.exists() && !out.is_dir() => Err(SimError::OutputNotADirectory {
            path: out.to_path_buf(),
        }),
        Err(e) => Err(SimError::io(out, e)),
    }
}

/// Runs `write` on a hidden temporary next to `path`, then renames it onto `path`.
fn atomically(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), FormatError>,
) -> Result<(), SimError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    if let Err(e) = write(&tmp) {
        let _ = fs::remove_file(&tmp);
        return Err(e.into());
    }
    fs::rename(&tmp, path).map_err(|e| {
        let _ = fs::remove_file(&tmp);
        SimError::io(path, e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::route::Route;
    use crate::sim::world::{Object, ObjectKind, Primitive};

    fn world(length: f64) -> World {
        World {
            name: "test".into(),
            seed: 0,
            objects: vec![Object {
                primitive: Primitive::Cuboid {
                    center: [20.0, 10.0, 2.0],
                    half_extents: [5.0, 1.0, 2.0],
                    yaw: 0.0,
                },
                reflectivity: 0.5,
                kind: ObjectKind::Building,
            }],
            movers: vec![],
            route: Route::new(vec![[0.0, 0.0, 0.0], [length, 0.0, 0.0]], 10.0, 1.73),
        }
    }

    #[test]
    fn frame_seeds_differ_between_frames_and_seeds() {
        let mut seen = std::collections::HashSet::new();
        for seed in 0..20 {
            for k in 0..50 {
                assert!(seen.insert(frame_seed(seed, k)), "{seed} {k}");
            }
        }
    }

    #[test]
    fn max_frames_counts_the_last_frame_at_the_route_end() {
        let sensor = SensorConfig::default();
        // 200 m at 10 m/s and 10 Hz: one frame per metre, frames at 0..=200 m.
        assert_eq!(max_frames(&world(200.0), &sensor), 201);
        assert!(check_inputs(&world(200.0), &sensor, 201).is_ok());
        let msg = check_inputs(&world(200.0), &sensor, 202)
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("at most 201 frames") && msg.contains("'test'"),
            "{msg}"
        );
        assert!(matches!(
            check_inputs(&world(200.0), &sensor, 0),
            Err(SimError::NoFrames)
        ));
        let bad = SensorConfig { beams: 0, ..sensor };
        let msg = check_inputs(&world(200.0), &bad, 1)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("beams"), "{msg}");
    }

    #[test]
    fn kitti_tr_is_a_proper_rotation_close_to_the_file() {
        let tr = kitti_cam_from_velo();
        assert!((tr.rotation.matrix()[(0, 1)] + 0.9999672484946).abs() < 1e-6);
        assert!((tr.translation.z + 0.2921968648686).abs() < 1e-15);
        assert!((tr.rotation.matrix().determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn refuses_non_empty_and_non_directory_outputs() {
        let dir = tempfile::tempdir().unwrap();
        fs::write(dir.path().join("keep.txt"), "mine").unwrap();
        let sensor = SensorConfig {
            beams: 4,
            azimuth_steps: 50,
            ..SensorConfig::default()
        };
        let err = write_sequence(&world(50.0), &sensor, 2, 0, dir.path(), |_| {}).unwrap_err();
        assert!(matches!(err, SimError::OutputNotEmpty { .. }), "{err}");
        assert_eq!(
            fs::read_to_string(dir.path().join("keep.txt")).unwrap(),
            "mine"
        );
        let file = dir.path().join("keep.txt");
        let err = write_sequence(&world(50.0), &sensor, 2, 0, &file, |_| {}).unwrap_err();
        assert!(
            matches!(
                err,
                SimError::OutputNotEmpty { .. } | SimError::OutputNotADirectory { .. }
            ),
            "{err}"
        );
    }

    #[test]
    fn writes_every_file_and_no_temporaries() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("seq");
        let sensor = SensorConfig {
            beams: 8,
            azimuth_steps: 100,
            ..SensorConfig::default()
        };
        let done = std::sync::atomic::AtomicUsize::new(0);
        let summary = write_sequence(&world(50.0), &sensor, 3, 7, &out, |k| {
            done.store(k, std::sync::atomic::Ordering::Relaxed)
        })
        .unwrap();
        assert_eq!(done.into_inner(), 3);
        assert_eq!(summary.frames, 3);
        assert!(summary.points_total > 0);
        let mut names: Vec<String> = fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(
            names,
            [
                "calib.txt",
                "poses.txt",
                "times.txt",
                "velodyne",
                "wheel_speed.txt",
                "world.json"
            ]
        );
        let scans: Vec<_> = fs::read_dir(out.join("velodyne")).unwrap().collect();
        assert_eq!(scans.len(), 3);
        let sequence = crate::cloud::io::sequence::Sequence::open(&out).unwrap();
        let speeds = sequence.wheel_speeds.expect("wheel_speed.txt is read back");
        assert_eq!(speeds.len(), 3);
        // The route's 10 m/s, within the odometer's error (0.5 % scale, 0.05 m/s noise).
        assert!(speeds.iter().all(|v| (v - 10.0).abs() < 0.5), "{speeds:?}");
    }
}
