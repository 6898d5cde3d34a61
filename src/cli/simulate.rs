//! `scancov simulate`: a synthetic world driven by a simulated LiDAR, written as a KITTI
//! odometry sequence (and optionally a top-down preview of the first scan).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use scancov::cloud::io::kitti_bin;
use scancov::sim::output::{SequenceSummary, frame_time, write_sequence};
use scancov::sim::preview::write_preview;
use scancov::sim::sensor::SensorConfig;
use scancov::sim::worlds::{self, WorldKind, WorldOptions};

/// The `--help` line listing the sensor defaults (from `SensorConfig::default()`).
fn sensor_defaults_help() -> String {
    let d = SensorConfig::default();
    let signed = |v: f64| {
        if v < 0.0 {
            format!("−{:.1}", -v)
        } else {
            format!("+{v:.1}")
        }
    };
    format!(
        "sensor defaults: {} beams, {}°..{}°, {} steps, {} Hz, {} m, σ {} cm, {}% dropout \
         (min range {} m).\n--sensor FILE.json may set any of: beams, fov_up_deg, fov_down_deg, \
         azimuth_steps, rate_hz, max_range, min_range, range_noise (m), dropout (0..1), \
         surface_roughness (m), motion_distortion (bool); missing fields keep the defaults, unknown fields are \
         errors.\n\n{TEXTURE_HELP}\n\n{SPEED_HELP}",
        d.beams,
        signed(d.fov_up_deg),
        signed(d.fov_down_deg),
        d.azimuth_steps,
        d.rate_hz,
        d.max_range,
        d.range_noise * 100.0,
        d.dropout * 100.0,
        d.min_range,
    )
}

/// The `--help` paragraph on the surface texture.
const TEXTURE_HELP: &str = "Surface texture: by default every surface is an exact plane, so the \
    rings of returns on the ground and the walls move with the sensor and scan-to-map ICP is \
    pulled toward zero motion on a featureless highway or in a tunnel. --surface-roughness M \
    (or surface_roughness in --sensor) raises every surface along its normal by a height field \
    fixed in the world, RMS M metres (32 plane waves, wavelengths 0.3–3 m); 0.02 is asphalt- or \
    concrete-like; it removes the pull on the highway, not in a tunnel (README). Off by default: \
    the shipped models were trained on exact planes.\n\n\
    Motion distortion: by default each turn is a snapshot at the frame's pose (a deskewed scan, as \
    riverside02's and nuScenes' are). --motion-distortion (or motion_distortion in --sensor) fires \
    each azimuth step from the pose at its own time in the turn and keeps its point in that \
    instant's sensor frame, uncompensated, as raw KITTI scans are; poses.txt stays the pose at the \
    turn's start, when the sensor faces forward.";

/// The `--help` paragraph on how the route is driven.
const SPEED_HELP: &str = "Speed: by default each world's route is driven by a speed profile \
    drawn from the seed (0–25 m/s, |acceleration| < 3 m/s²): urban starts from rest, cruises at \
    8–13.5 m/s, slows for turns and stops before some junctions (2–12 s); highway cruises at \
    11–18 m/s with gentle changes and slowdowns; tunnel 8–12.5 m/s; open starts from rest, \
    4–10 m/s with a few stops. Frames stay 1/rate_hz s apart, so a waiting vehicle gives \
    identical consecutive poses. world.json's world.route.profile records the plan and its \
    segments of constant acceleration. --constant-speed drives at the world's fixed speed \
    instead (urban 10, tunnel 12, highway 15, open 8, mixed 12 m/s), as before profiles existed.\n\n\
    Wheel speed: beside the scans, wheel_speed.txt holds the vehicle odometer's speed at each \
    frame (m/s along the sensor's x axis): the true speed times (1 + a scale error drawn from the \
    seed, σ 0.5 %) plus white noise (σ 0.05 m/s), recorded in world.json's odometer. `scancov \
    evaluate --wheel-speed` fuses it.";

fn parse_world(s: &str) -> Result<WorldKind, String> {
    s.parse::<WorldKind>().map_err(|e| e.to_string())
}

/// Arguments of `scancov simulate` (its help text is the `Simulate` variant's doc comment).
#[derive(Args, Debug)]
#[command(after_help = sensor_defaults_help())]
pub struct SimulateArgs {
    /// World to build: urban, tunnel, highway, open or mixed.
    #[arg(long, value_parser = parse_world)]
    world: WorldKind,
    /// Number of frames (scans), one every 1/rate_hz s along the route.
    #[arg(long)]
    frames: usize,
    /// Seed of the world and of the sensor noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output directory (created; refused if it exists and is not empty).
    #[arg(long)]
    out: PathBuf,
    /// Sensor model as JSON (fields of SensorConfig; see below for the defaults).
    #[arg(long)]
    sensor: Option<PathBuf>,
    /// RMS height of the surface texture (m; see below). Overrides the sensor file's.
    #[arg(long, value_name = "M")]
    surface_roughness: Option<f64>,
    /// Raw scans: fire each azimuth step from the pose at its own time in the turn, not
    /// motion-compensated (see below). Overrides the sensor file's motion_distortion.
    #[arg(long)]
    motion_distortion: bool,
    /// Add moving objects (cars driving) to the world.
    #[arg(long)]
    moving_objects: bool,
    /// Drive at the world's constant speed instead of its speed profile (see below).
    #[arg(long)]
    constant_speed: bool,
    /// Also write a top-down PNG of the first frame's scan over the world.
    #[arg(long)]
    preview: Option<PathBuf>,
    /// Side of the preview image (px).
    #[arg(long, default_value_t = 1024)]
    preview_size: u32,
    /// Worker threads (0: one per core). Output is identical for any count.
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

/// Reads a sensor JSON file; errors name the file (and serde names the field).
pub fn read_sensor(path: &Path) -> anyhow::Result<SensorConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading sensor config {}", path.display()))?;
    let config: SensorConfig = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a valid sensor config", path.display()))?;
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: invalid sensor config: {e}", path.display()))?;
    Ok(config)
}

pub fn run(args: SimulateArgs) -> anyhow::Result<()> {
    let mut sensor = match &args.sensor {
        Some(path) => read_sensor(path)?,
        None => SensorConfig::default(),
    };
    sensor.motion_distortion |= args.motion_distortion;
    if let Some(rms) = args.surface_roughness {
        sensor.surface_roughness = rms;
        sensor
            .validate()
            .map_err(|e| anyhow::anyhow!("--surface-roughness: {e}"))?;
    }
    let options = WorldOptions {
        moving_objects: args.moving_objects,
        constant_speed: args.constant_speed,
    };
    let world = worlds::build(args.world, args.seed, &options);

    let bar = ProgressBar::new(args.frames as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} simulating {bar:40} {pos}/{len} frames  {per_sec}  ETA {eta}",
        )
        .expect("valid template"),
    );
    let summary = super::with_threads(args.threads, || {
        write_sequence(&world, &sensor, args.frames, args.seed, &args.out, |done| {
            bar.set_position(done as u64)
        })
    })?;
    bar.finish_and_clear();
    let summary = summary?;

    if let Some(png) = &args.preview {
        let first = args.out.join("velodyne/000000.bin");
        let scan = kitti_bin::read(&first)?;
        let world_from_sensor = world.route.sensor_pose_at_time(frame_time(&sensor, 0));
        write_preview(
            png,
            &world,
            &scan.transformed(&world_from_sensor),
            args.preview_size,
        )?;
    }
    eprintln!("{}", summary_line(&args, &summary));
    Ok(())
}

fn summary_line(args: &SimulateArgs, s: &SequenceSummary) -> String {
    let preview = args
        .preview
        .as_ref()
        .map(|p| format!("; preview {}", p.display()))
        .unwrap_or_default();
    format!(
        "wrote {} frames ({} world, seed {}) to {}: {:.0} points/frame (min {}, max {}), \
         {:.1} m of a {:.1} m route in {:.1} s simulated; {:.2} s{preview}",
        s.frames,
        args.world,
        args.seed,
        s.out.display(),
        s.points_per_frame_mean,
        s.points_per_frame_min,
        s.points_per_frame_max,
        s.distance,
        s.route_length,
        s.duration,
        s.elapsed.as_secs_f64(),
    )
}
