//! `scancov import --bag`: a ROS 2 bag's point cloud topic, posed, as a sequence directory.

use std::path::PathBuf;

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use scancov::cloud::io::transform::read_transform;
use scancov::ros::tf::seconds;
use scancov::ros::{ImportOptions, ImportSummary, PoseSource, import};

/// Arguments of `scancov import` (its help text is the `Import` variant's doc comment).
#[derive(Args, Debug)]
pub struct ImportArgs {
    /// The bag: a .mcap file, or a rosbag2 directory of .mcap or .db3 (SQLite3) files.
    #[arg(long, value_name = "FILE.mcap|DIR")]
    bag: PathBuf,
    /// The sensor_msgs/PointCloud2 topic; each cloud's header.frame_id is the sensor frame.
    #[arg(long, value_name = "TOPIC")]
    points_topic: String,
    /// Poses from a nav_msgs/Odometry or geometry_msgs/PoseStamped topic.
    #[arg(
        long,
        value_name = "TOPIC",
        required_unless_present = "tf",
        conflicts_with = "tf"
    )]
    pose_topic: Option<String>,
    /// Poses from /tf (and /tf_static): the cloud frame in PARENT at each cloud's stamp.
    #[arg(long, value_name = "PARENT")]
    tf: Option<String>,
    /// The frame a PoseStamped topic poses (Odometry names it in child_frame_id).
    #[arg(long, value_name = "FRAME", requires = "pose_topic")]
    pose_child: Option<String>,
    /// CHILD_from_SENSOR (the pose topic's child frame to the cloud frame) as a 4×4 or 3×4
    /// row-major matrix, instead of /tf_static.
    #[arg(long, value_name = "FILE", requires = "pose_topic")]
    extrinsic: Option<PathBuf>,
    /// Skip clouds more than 50 ms outside the poses instead of refusing the bag.
    #[arg(long)]
    skip_unposed: bool,
    /// The sequence directory to write (created; refused if it exists and is not empty).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

pub fn run(args: ImportArgs) -> anyhow::Result<()> {
    let poses = match (args.pose_topic, args.tf) {
        (Some(topic), _) => PoseSource::Topic {
            topic,
            child_frame: args.pose_child,
        },
        (None, Some(world_frame)) => PoseSource::Tf { world_frame },
        (None, None) => unreachable!("clap requires --pose-topic or --tf"),
    };
    let extrinsic = args.extrinsic.as_deref().map(read_transform).transpose()?;
    let options = ImportOptions {
        bag: args.bag,
        points_topic: args.points_topic,
        poses,
        extrinsic,
        skip_unposed: args.skip_unposed,
        out: args.out,
    };
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("{spinner} importing {bar:40} {pos}/{len} clouds  {per_sec}")
            .expect("valid template"),
    );
    let summary = import(&options, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    });
    bar.finish_and_clear();
    eprintln!("{}", summary_line(&summary?));
    Ok(())
}

fn summary_line(s: &ImportSummary) -> String {
    let skipped = match s.skipped {
        0 => String::new(),
        n => format!("; skipped {n} clouds more than 50 ms outside the poses"),
    };
    format!(
        "wrote {} scans ({} points, {} non-finite dropped) to {}: poses of `{}` in `{}`, \
         times.txt from the first stamp {} s ({:.3} s long){skipped}",
        s.scans,
        s.points,
        s.non_finite,
        s.out.display(),
        s.sensor_frames.join("`, `"),
        s.world_frame,
        seconds(s.first_stamp_ns),
        (s.last_stamp_ns - s.first_stamp_ns) as f64 * 1e-9,
    )
}
