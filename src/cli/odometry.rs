//! `scancov odometry`: scan-to-local-map ICP over a sequence, written as a KITTI poses file.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use scancov::cloud::io::calib::camera_poses_from_sensor;
use scancov::cloud::io::poses::write_poses;
use scancov::cloud::io::sequence::Sequence;
use scancov::geometry::Se3;
use scancov::odometry::{self, FrameStatus, OdometryConfig, StageSeconds};

fn defaults() -> OdometryConfig {
    OdometryConfig::default()
}

/// Arguments of `scancov odometry`. Defaults: the `slam` labelling parameters (DESIGN §4).
#[derive(Args, Debug)]
pub struct OdometryArgs {
    /// Sequence directory (velodyne/*.bin or scans/*.pcd|ply, poses.txt [, calib.txt, times.txt]);
    /// only the first pose of poses.txt is used, to start in the reference's world frame
    #[arg(long, value_name = "DIR")]
    sequence: PathBuf,
    /// Output poses file (KITTI 3×4 rows, the frame poses.txt uses: camera poses when the
    /// sequence has calib.txt, sensor poses otherwise); written atomically
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Previous scans in the local map
    #[arg(long, default_value_t = defaults().map_frames)]
    map_frames: usize,
    /// Voxel size of the local map (m)
    #[arg(long, default_value_t = defaults().map_voxel)]
    map_voxel: f64,
    /// Voxel size of the registered scan (m)
    #[arg(long, default_value_t = defaults().scan_voxel)]
    scan_voxel: f64,
    /// ICP maximum correspondence distance (m)
    #[arg(long, default_value_t = defaults().icp.max_correspondence_distance)]
    max_correspondence_distance: f64,
    /// Print a JSON summary to stdout: per frame the ICP status, wall time and its stages (load,
    /// merge, target, source, icp, window), and the stages' means
    #[arg(long)]
    json: bool,
    /// Threads for ICP correspondences, normals and the stages that run side by side (0: one per
    /// core); the poses do not depend on it
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

pub fn run(args: OdometryArgs) -> anyhow::Result<()> {
    let mut config = defaults();
    config.map_frames = args.map_frames;
    config.map_voxel = args.map_voxel;
    config.scan_voxel = args.scan_voxel;
    config.icp.max_correspondence_distance = args.max_correspondence_distance;
    config.validate().map_err(anyhow::Error::msg)?;
    let sequence = Sequence::open(&args.sequence)
        .with_context(|| format!("sequence {}", args.sequence.display()))?;

    let bar = ProgressBar::new(sequence.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} frames {pos}/{len} [{elapsed_precise} / eta {eta}]",
        )
        .expect("valid template"),
    );
    bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
    let cancel = Arc::new(AtomicBool::new(false));
    let flag = cancel.clone();
    ctrlc_flag(flag);
    let frames = super::with_threads(args.threads, || {
        odometry::run(&sequence, &config, &cancel, |_| bar.inc(1))
    })?;
    bar.finish_and_clear();
    let frames = match frames {
        Err(odometry::OdometryError::Cancelled) => anyhow::bail!("interrupted: nothing written"),
        other => other?,
    };

    let sensor: Vec<Se3> = frames.iter().map(|f| f.pose).collect();
    let poses = match &sequence.calib {
        Some(cam_from_velo) => camera_poses_from_sensor(&sensor, cam_from_velo),
        None => sensor,
    };
    let tmp = args.out.with_extension("tmp");
    write_poses(&tmp, &poses)?;
    std::fs::rename(&tmp, &args.out).with_context(|| format!("writing {}", args.out.display()))?;

    let failed = frames
        .iter()
        .filter(|f| matches!(f.status, FrameStatus::Failed { .. }))
        .count();
    let seconds: f64 = frames.iter().map(|f| f.seconds).sum();
    let mean = StageSeconds::mean(frames.iter().map(|f| &f.stages));
    eprintln!(
        "{} frames, {failed} failed registration(s), {:.1} ms/frame (load {:.1}, merge {:.1}, \
         target {:.1}, source {:.1}, icp {:.1}, window {:.1}) -> {}",
        frames.len(),
        1e3 * seconds / frames.len() as f64,
        1e3 * mean.load,
        1e3 * mean.merge,
        1e3 * mean.target,
        1e3 * mean.source,
        1e3 * mean.icp,
        1e3 * mean.window,
        args.out.display()
    );
    if args.json {
        let summary = serde_json::json!({
            "frames": frames.len(),
            "failed": failed,
            "seconds": seconds,
            "mean_stages": mean,
            "out": args.out,
            "per_frame": frames,
        });
        println!("{summary}");
    }
    Ok(())
}

/// Raises `flag` on Ctrl-C, so the run stops between frames and writes nothing.
fn ctrlc_flag(flag: Arc<AtomicBool>) {
    std::thread::spawn(move || {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build();
        if let Ok(rt) = runtime
            && rt.block_on(tokio::signal::ctrl_c()).is_ok()
        {
            flag.store(true, Ordering::Relaxed);
        }
    });
}
