//! `scancov import --bag`: a ROS 2 bag's `sensor_msgs/PointCloud2` topic, posed, written as a
//! sequence directory (KITTI layout, see [`crate::cloud::io::sequence`]).
//!
//! The pose written for a cloud is `world_from_sensor`, sensor = the cloud's `header.frame_id`,
//! at the cloud's `header.stamp`:
//! - from a pose topic: `world_from_child(stamp) · child_from_sensor`. A `nav_msgs/Odometry` is
//!   the pose of `child_frame_id` in `header.frame_id`; a `geometry_msgs/PoseStamped` names no
//!   child, so it needs [`PoseSource::Topic::child_frame`] or an extrinsic. `child_from_sensor`
//!   is the extrinsic given, or else composed from `/tf_static` (identity when child = sensor).
//! - from `/tf` (and `/tf_static`): the tree composed from the world frame to the sensor.
//!
//! Poses are interpolated at the cloud stamp between their bracketing samples ([`super::tf`]);
//! more than 50 ms of extrapolation is refused, or the cloud skipped when asked to.
//! Two passes: poses and transforms first, then the clouds, one at a time. Points with a
//! non-finite coordinate are dropped. The directory is written under a temporary name beside
//! `out` and renamed when complete, so a failed import leaves nothing behind.

use std::fs;
use std::path::{Path, PathBuf};

use super::bag::{Bag, BagError};
use super::msgs::{MsgError, Odometry, PointCloud2, PoseStamped, decode_tf_message};
use super::tf::{TfError, TfTree, Track, seconds};
use crate::cloud::io::{FormatError, kitti_bin, poses};
use crate::geometry::Se3;

pub const POINT_CLOUD2: &str = "sensor_msgs/msg/PointCloud2";
pub const ODOMETRY: &str = "nav_msgs/msg/Odometry";
pub const POSE_STAMPED: &str = "geometry_msgs/msg/PoseStamped";
pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";
pub const TF_STATIC_TOPIC: &str = "/tf_static";
pub const TF_TOPIC: &str = "/tf";

/// Where the clouds' poses come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PoseSource {
    /// A `nav_msgs/Odometry` or `geometry_msgs/PoseStamped` topic.
    Topic {
        topic: String,
        /// The frame a `PoseStamped` poses (an `Odometry` names its own `child_frame_id`).
        child_frame: Option<String>,
    },
    /// `/tf` and `/tf_static`, from this world frame to the cloud frame.
    Tf { world_frame: String },
}

/// What to import and where.
#[derive(Debug, Clone)]
pub struct ImportOptions {
    pub bag: PathBuf,
    pub points_topic: String,
    pub poses: PoseSource,
    /// `child_from_sensor` for a pose topic, instead of `/tf_static`.
    pub extrinsic: Option<Se3>,
    /// Skip clouds with no pose within 50 ms instead of refusing the bag.
    pub skip_unposed: bool,
    /// The sequence directory (created; refused if it exists and is not empty).
    pub out: PathBuf,
}

/// What was written.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportSummary {
    pub out: PathBuf,
    pub scans: usize,
    /// Clouds skipped for want of a pose (only with `skip_unposed`).
    pub skipped: usize,
    pub points: usize,
    /// Points dropped for a non-finite coordinate.
    pub non_finite: usize,
    /// Header stamp of the first scan written (ns); times.txt counts from it.
    pub first_stamp_ns: i64,
    pub last_stamp_ns: i64,
    pub world_frame: String,
    pub sensor_frames: Vec<String>,
}

/// Why a bag cannot be imported.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error(transparent)]
    Bag(#[from] BagError),
    #[error(transparent)]
    Format(#[from] FormatError),
    #[error("{topic} message {index}: {error}")]
    Message {
        topic: String,
        index: usize,
        error: MsgError,
    },
    #[error("{topic}: {error}")]
    Tf { topic: String, error: TfError },
    #[error("{cloud}: {reason}")]
    Cloud { cloud: CloudRef, reason: String },
    #[error("{cloud} has no pose: {reason} (pass --skip-unposed to skip such clouds)")]
    Unposed { cloud: CloudRef, reason: String },
    #[error(
        "no transform from the pose frame `{child}` to the cloud frame `{sensor}` in /tf_static \
         ({reason}); pass --extrinsic FILE with {child}_from_{sensor}"
    )]
    NoExtrinsic {
        child: String,
        sensor: String,
        reason: String,
    },
    #[error(
        "{topic} is a geometry_msgs/PoseStamped, which does not name the frame it poses: pass \
         --pose-child FRAME (then /tf_static gives FRAME → cloud frame) or --extrinsic FILE"
    )]
    PoseChildUnknown { topic: String },
    #[error(
        "{topic} is a nav_msgs/Odometry of `{child}` (its child_frame_id); --pose-child \
         `{given}` is only for geometry_msgs/PoseStamped"
    )]
    PoseChildGiven {
        topic: String,
        child: String,
        given: String,
    },
    /// `found` and `first` are "`child` in `frame`".
    #[error("{topic} message {index} poses {found}, the first message {first}")]
    MixedPoseFrames {
        topic: String,
        index: usize,
        found: String,
        first: String,
    },
    #[error("{topic} has no messages")]
    Empty { topic: String },
    #[error(
        "{topic} cloud {index} has stamp {} s, earlier than the previous cloud's {} s",
        seconds(*stamp_ns), seconds(*previous_ns)
    )]
    OutOfOrder {
        topic: String,
        index: usize,
        stamp_ns: i64,
        previous_ns: i64,
    },
    #[error("all {skipped} clouds of {topic} lie outside the poses (more than 50 ms)")]
    AllSkipped { topic: String, skipped: usize },
    #[error("{}: the output directory exists and is not empty", path.display())]
    OutputNotEmpty { path: PathBuf },
}

/// Which cloud an error is about.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CloudRef {
    pub topic: String,
    /// Its position on the topic, from 0.
    pub index: usize,
    pub stamp_ns: i64,
    pub frame: String,
}

impl std::fmt::Display for CloudRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} cloud {} (stamp {} s, frame `{}`)",
            self.topic,
            self.index,
            seconds(self.stamp_ns),
            self.frame
        )
    }
}

/// How a cloud's sensor frame is posed.
enum Poser {
    Topic {
        world_from_child: Track,
        child: Option<String>,
        tf_static: TfTree,
        extrinsic: Option<Se3>,
    },
    Tf {
        world_frame: String,
        tree: TfTree,
    },
}

/// Why one cloud got no pose: extrapolation (skippable) or a broken setup (never).
enum PoseFailure {
    Unposed(String),
    Fatal(ImportError),
}

impl Poser {
    fn world_from_sensor(&self, sensor: &str, stamp_ns: i64) -> Result<Se3, PoseFailure> {
        match self {
            Poser::Topic {
                world_from_child,
                child,
                tf_static,
                extrinsic,
            } => {
                let world_from_child = world_from_child
                    .at(stamp_ns)
                    .map_err(|e| PoseFailure::Unposed(format!("pose topic: {e}")))?;
                let child_from_sensor = match (extrinsic, child) {
                    (Some(e), _) => *e,
                    (None, Some(child)) if child == sensor => Se3::identity(),
                    (None, Some(child)) => {
                        tf_static.lookup(child, sensor, stamp_ns).map_err(|e| {
                            PoseFailure::Fatal(ImportError::NoExtrinsic {
                                child: child.clone(),
                                sensor: sensor.to_owned(),
                                reason: e.to_string(),
                            })
                        })?
                    }
                    (None, None) => unreachable!("checked when the poses were read"),
                };
                Ok(world_from_child * child_from_sensor)
            }
            Poser::Tf { world_frame, tree } => {
                tree.lookup(world_frame, sensor, stamp_ns)
                    .map_err(|e| match e {
                        TfError::Extrapolation { .. } => PoseFailure::Unposed(e.to_string()),
                        e => PoseFailure::Fatal(ImportError::Tf {
                            topic: TF_TOPIC.into(),
                            error: e,
                        }),
                    })
            }
        }
    }
}

fn message_error(topic: &str, index: usize) -> impl Fn(MsgError) -> ImportError + '_ {
    move |error| ImportError::Message {
        topic: topic.to_owned(),
        index,
        error,
    }
}

/// Reads `/tf_static` (and `/tf` when `dynamic`) into a tree; absent topics give no edges.
fn read_tf(bag: &Bag, dynamic: bool) -> Result<TfTree, ImportError> {
    let mut tree = TfTree::default();
    let mut topics = vec![];
    for (topic, wanted) in [(TF_STATIC_TOPIC, true), (TF_TOPIC, dynamic)] {
        if wanted && bag.has_topic(topic) {
            bag.topic(topic, &[TF_MESSAGE])?;
            topics.push(topic);
        }
    }
    let mut counts = [0usize; 2];
    bag.for_each(&topics, |topic, data| -> Result<(), ImportError> {
        let is_static = topic == TF_STATIC_TOPIC;
        let index = &mut counts[usize::from(!is_static)];
        let transforms = decode_tf_message(data).map_err(message_error(topic, *index))?;
        *index += 1;
        for t in transforms {
            let (parent, child) = (&t.header.frame_id, &t.child_frame_id);
            let inserted = if is_static {
                tree.insert_static(parent, child, t.transform)
            } else {
                tree.insert_dynamic(parent, child, t.header.stamp_ns, t.transform)
            };
            inserted.map_err(|error| ImportError::Tf {
                topic: topic.to_owned(),
                error,
            })?;
        }
        Ok(())
    })?;
    tree.finish();
    Ok(tree)
}

/// Reads the pose topic: `world_from_child` over time, the world frame and the child frame.
fn read_pose_topic(
    bag: &Bag,
    topic: &str,
    child_frame: Option<&str>,
    extrinsic: bool,
) -> Result<(Track, String, Option<String>), ImportError> {
    let msg_type = bag
        .topic(topic, &[ODOMETRY, POSE_STAMPED])?
        .msg_type
        .clone();
    let odometry = msg_type == ODOMETRY;
    let mut track = Track::default();
    let mut frames: Option<(String, String)> = None;
    let mut index = 0;
    bag.for_each(&[topic], |_, data| -> Result<(), ImportError> {
        let (header, child, pose) = if odometry {
            let m = Odometry::decode(data).map_err(message_error(topic, index))?;
            (m.header, m.child_frame_id, m.pose)
        } else {
            let m = PoseStamped::decode(data).map_err(message_error(topic, index))?;
            (m.header, String::new(), m.pose)
        };
        match &frames {
            None => frames = Some((header.frame_id.clone(), child.clone())),
            Some((frame, first_child)) if *frame != header.frame_id || *first_child != child => {
                let child_in = |c: &str, f: &str| format!("`{c}` in `{f}`");
                return Err(ImportError::MixedPoseFrames {
                    topic: topic.to_owned(),
                    index,
                    found: child_in(&child, &header.frame_id),
                    first: child_in(first_child, frame),
                });
            }
            Some(_) => {}
        }
        track.push(header.stamp_ns, pose);
        index += 1;
        Ok(())
    })?;
    let Some((world_frame, child)) = frames else {
        return Err(ImportError::Empty {
            topic: topic.to_owned(),
        });
    };
    track.finish();
    let child = match (odometry, child_frame) {
        (true, Some(given)) if given != child => {
            return Err(ImportError::PoseChildGiven {
                topic: topic.to_owned(),
                child,
                given: given.to_owned(),
            });
        }
        (true, _) => Some(child),
        (false, Some(given)) => Some(given.to_owned()),
        (false, None) if extrinsic => None,
        (false, None) => {
            return Err(ImportError::PoseChildUnknown {
                topic: topic.to_owned(),
            });
        }
    };
    Ok((track, world_frame, child))
}

/// Creates a fresh temporary directory beside `out`, refusing an `out` that holds anything.
fn staging_dir(out: &Path) -> Result<PathBuf, ImportError> {
    if let Ok(mut entries) = fs::read_dir(out)
        && entries.next().is_some()
    {
        return Err(ImportError::OutputNotEmpty {
            path: out.to_path_buf(),
        });
    }
    if out.exists() && !out.is_dir() {
        return Err(FormatError::malformed(out, "exists and is not a directory").into());
    }
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "sequence".into());
    let staging = out.with_file_name(format!(".{name}.importing"));
    if staging.exists() {
        fs::remove_dir_all(&staging).map_err(|e| FormatError::io(&staging, e))?;
    }
    fs::create_dir_all(staging.join("velodyne")).map_err(|e| FormatError::io(&staging, e))?;
    Ok(staging)
}

/// Imports `options.bag`; `progress(done, total)` is called after each cloud.
pub fn import(
    options: &ImportOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<ImportSummary, ImportError> {
    let bag = Bag::open(&options.bag)?;
    let topic = options.points_topic.as_str();
    let total = bag.topic(topic, &[POINT_CLOUD2])?.messages as usize;
    let (poser, world_frame) = match &options.poses {
        PoseSource::Topic {
            topic: pose_topic,
            child_frame,
        } => {
            let (track, world_frame, child) = read_pose_topic(
                &bag,
                pose_topic,
                child_frame.as_deref(),
                options.extrinsic.is_some(),
            )?;
            let tf_static = match options.extrinsic {
                Some(_) => TfTree::default(),
                None => read_tf(&bag, false)?,
            };
            let poser = Poser::Topic {
                world_from_child: track,
                child,
                tf_static,
                extrinsic: options.extrinsic,
            };
            (poser, world_frame)
        }
        PoseSource::Tf { world_frame } => {
            bag.topic(TF_TOPIC, &[TF_MESSAGE])?;
            let tree = read_tf(&bag, true)?;
            let poser = Poser::Tf {
                world_frame: world_frame.clone(),
                tree,
            };
            (poser, world_frame.clone())
        }
    };

    let staging = staging_dir(&options.out)?;
    let written = write_clouds(
        &bag,
        topic,
        &poser,
        options.skip_unposed,
        &staging,
        total,
        &mut progress,
    )
    .and_then(|w| {
        finish(&staging, &options.out, &w)?;
        Ok(w)
    });
    let w = match written {
        Ok(w) => w,
        Err(e) => {
            let _ = fs::remove_dir_all(&staging);
            return Err(e);
        }
    };
    Ok(ImportSummary {
        out: options.out.clone(),
        scans: w.stamps.len(),
        skipped: w.skipped,
        points: w.points,
        non_finite: w.non_finite,
        first_stamp_ns: w.stamps[0],
        last_stamp_ns: *w.stamps.last().expect("at least one scan"),
        world_frame,
        sensor_frames: w.sensor_frames,
    })
}

/// The scans written to the staging directory.
struct Written {
    stamps: Vec<i64>,
    poses: Vec<Se3>,
    skipped: usize,
    points: usize,
    non_finite: usize,
    sensor_frames: Vec<String>,
}

fn write_clouds(
    bag: &Bag,
    topic: &str,
    poser: &Poser,
    skip_unposed: bool,
    staging: &Path,
    total: usize,
    progress: &mut impl FnMut(usize, usize),
) -> Result<Written, ImportError> {
    let mut w = Written {
        stamps: Vec::new(),
        poses: Vec::new(),
        skipped: 0,
        points: 0,
        non_finite: 0,
        sensor_frames: Vec::new(),
    };
    let mut index = 0;
    bag.for_each(&[topic], |_, data| -> Result<(), ImportError> {
        let msg = PointCloud2::decode(data).map_err(message_error(topic, index))?;
        let (stamp_ns, frame) = (msg.header.stamp_ns, msg.header.frame_id.clone());
        let cloud = || CloudRef {
            topic: topic.to_owned(),
            index,
            stamp_ns,
            frame: frame.clone(),
        };
        let cloud_error = |reason: String| ImportError::Cloud {
            cloud: cloud(),
            reason,
        };
        if frame.is_empty() {
            return Err(cloud_error("header.frame_id is empty".into()));
        }
        if let Some(&previous_ns) = w.stamps.last().filter(|&&p| stamp_ns < p) {
            return Err(ImportError::OutOfOrder {
                topic: topic.to_owned(),
                index,
                stamp_ns,
                previous_ns,
            });
        }
        let pose = match poser.world_from_sensor(&frame, stamp_ns) {
            Ok(pose) => Some(pose),
            Err(PoseFailure::Unposed(_)) if skip_unposed => None,
            Err(PoseFailure::Unposed(reason)) => {
                return Err(ImportError::Unposed {
                    cloud: cloud(),
                    reason,
                });
            }
            Err(PoseFailure::Fatal(e)) => return Err(e),
        };
        let cloud = msg.points().map_err(cloud_error)?;
        index += 1;
        progress(index, total);
        let Some(pose) = pose else {
            w.skipped += 1;
            return Ok(());
        };
        let finite = cloud.finite_only();
        w.non_finite += cloud.len() - finite.len();
        w.points += finite.len();
        let path = staging
            .join("velodyne")
            .join(format!("{:06}.bin", w.stamps.len()));
        kitti_bin::write(&path, &finite)?;
        w.stamps.push(stamp_ns);
        w.poses.push(pose);
        if !w.sensor_frames.contains(&frame) {
            w.sensor_frames.push(frame);
        }
        Ok(())
    })?;
    if w.stamps.is_empty() {
        return Err(if w.skipped > 0 {
            ImportError::AllSkipped {
                topic: topic.to_owned(),
                skipped: w.skipped,
            }
        } else {
            ImportError::Empty {
                topic: topic.to_owned(),
            }
        });
    }
    Ok(w)
}

/// Writes poses.txt and times.txt (s since the first scan) and moves the staging directory
/// onto `out`.
fn finish(staging: &Path, out: &Path, w: &Written) -> Result<(), ImportError> {
    poses::write_poses(&staging.join("poses.txt"), &w.poses)?;
    let first = w.stamps[0];
    let times: Vec<f64> = w
        .stamps
        .iter()
        .map(|&t| (t - first) as f64 * 1e-9)
        .collect();
    poses::write_times(&staging.join("times.txt"), &times)?;
    if out.is_dir() {
        // Checked empty before the import started.
        fs::remove_dir(out).map_err(|e| FormatError::io(out, e))?;
    }
    fs::rename(staging, out).map_err(|e| FormatError::io(out, e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use nalgebra::{Rotation3, UnitQuaternion, Vector3};

    use super::*;
    use crate::cloud::io::sequence::Sequence;
    use crate::ros::cdr::CdrWriter;

    const MS: i64 = 1_000_000;
    const T0: i64 = 1_600_000_000 * 1_000 * MS;

    fn header(w: &mut CdrWriter, ns: i64, frame: &str) {
        w.i32((ns / 1_000_000_000) as i32)
            .u32((ns % 1_000_000_000) as u32)
            .string(frame);
    }

    fn pose(w: &mut CdrWriter, p: &Se3) {
        let q = UnitQuaternion::from_rotation_matrix(&p.rotation);
        let t = p.translation;
        for v in [t.x, t.y, t.z, q.i, q.j, q.k, q.w] {
            w.f64(v);
        }
    }

    fn cloud(ns: i64, points: &[[f32; 3]]) -> Vec<u8> {
        let mut w = CdrWriter::new(false);
        header(&mut w, ns, "lidar");
        w.u32(1).u32(points.len() as u32).u32(3);
        for (name, offset) in [("x", 0), ("y", 4), ("z", 8)] {
            w.string(name).u32(offset).u8(7).u32(1);
        }
        let data: Vec<u8> = points
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        w.u8(0).u32(12).u32(data.len() as u32).bytes(&data).u8(1);
        w.bytes
    }

    fn odometry(ns: i64, odom_from_base: &Se3) -> Vec<u8> {
        let mut w = CdrWriter::new(true); // big-endian CDR
        header(&mut w, ns, "odom");
        w.string("base_link");
        pose(&mut w, odom_from_base);
        w.bytes
    }

    fn tf_static(base_from_lidar: &Se3) -> Vec<u8> {
        let mut w = CdrWriter::new(false);
        w.u32(1);
        header(&mut w, T0, "base_link");
        w.string("lidar");
        pose(&mut w, base_from_lidar);
        w.bytes
    }

    fn yaw(angle: f64, x: f64) -> Se3 {
        Se3::new(
            Rotation3::from_axis_angle(&Vector3::z_axis(), angle),
            Vector3::new(x, 1.0, 0.0),
        )
    }

    /// (topic, schema, stamp, message), in log order.
    fn write_mcap(
        path: &Path,
        compression: Option<mcap::Compression>,
        messages: &[(&str, &str, i64, Vec<u8>)],
    ) {
        let file = std::io::BufWriter::new(fs::File::create(path).unwrap());
        let mut w = mcap::WriteOptions::new()
            .compression(compression)
            .create(file)
            .unwrap();
        let mut channels = BTreeMap::new();
        for (k, (topic, schema, ns, data)) in messages.iter().enumerate() {
            let channel = *channels.entry(*topic).or_insert_with(|| {
                let s = w.add_schema(schema, "ros2msg", b"").unwrap();
                w.add_channel(s, topic, "cdr", &BTreeMap::new()).unwrap()
            });
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: k as u32,
                log_time: *ns as u64,
                publish_time: *ns as u64,
            };
            w.write_to_known_channel(&header, data).unwrap();
        }
        w.finish().unwrap();
    }

    #[test]
    fn imports_mcap_bags_of_any_chunk_compression_into_a_sequence_that_opens() {
        for compression in [
            None,
            Some(mcap::Compression::Zstd),
            Some(mcap::Compression::Lz4),
        ] {
            import_mcap(compression);
        }
    }

    fn import_mcap(compression: Option<mcap::Compression>) {
        let dir = tempfile::tempdir().unwrap();
        let base_from_lidar = yaw(0.5, 0.3);
        let nan = f32::NAN;
        let bag = dir.path().join("run.mcap");
        write_mcap(
            &bag,
            compression,
            &[
                ("/tf_static", TF_MESSAGE, T0, tf_static(&base_from_lidar)),
                ("/odom", ODOMETRY, T0, odometry(T0, &yaw(0.0, 0.0))),
                (
                    "/points",
                    POINT_CLOUD2,
                    T0 + 50 * MS,
                    cloud(T0 + 50 * MS, &[[1.0, 2.0, 3.0], [nan, 0.0, 0.0]]),
                ),
                (
                    "/odom",
                    ODOMETRY,
                    T0 + 100 * MS,
                    odometry(T0 + 100 * MS, &yaw(0.2, 1.0)),
                ),
                (
                    "/points",
                    POINT_CLOUD2,
                    T0 + 150 * MS,
                    cloud(T0 + 150 * MS, &[[4.0, 5.0, 6.0]]),
                ),
                (
                    "/odom",
                    ODOMETRY,
                    T0 + 200 * MS,
                    odometry(T0 + 200 * MS, &yaw(0.4, 2.0)),
                ),
            ],
        );
        let out = dir.path().join("seq");
        let options = ImportOptions {
            bag: bag.clone(),
            points_topic: "/points".into(),
            poses: PoseSource::Topic {
                topic: "/odom".into(),
                child_frame: None,
            },
            extrinsic: None,
            skip_unposed: false,
            out: out.clone(),
        };
        let mut calls = Vec::new();
        let summary = import(&options, |done, total| calls.push((done, total))).unwrap();
        assert_eq!(calls, [(1, 2), (2, 2)]);
        assert_eq!(
            (summary.scans, summary.points, summary.non_finite),
            (2, 2, 1)
        );
        assert_eq!(summary.first_stamp_ns, T0 + 50 * MS);
        assert_eq!(summary.world_frame, "odom");

        let seq = Sequence::open(&out).unwrap();
        assert_eq!(seq.len(), 2);
        assert_eq!(seq.times.as_deref(), Some(&[0.0, 0.1][..]));
        for (pose, expected) in seq.poses.iter().zip([yaw(0.1, 0.5), yaw(0.3, 1.5)]) {
            let expected = expected * base_from_lidar;
            assert!((pose.inverse() * expected).log().norm() < 1e-9);
        }
        let scan = seq.load_scan(0).unwrap();
        assert_eq!(scan.len(), 1);
        assert_eq!(scan.points()[0], nalgebra::Point3::new(1.0, 2.0, 3.0));

        // The same bag into the same, now full, directory is refused and leaves it alone.
        let e = import(&options, |_, _| {}).unwrap_err();
        assert!(matches!(e, ImportError::OutputNotEmpty { .. }), "{e}");
        assert_eq!(Sequence::open(&out).unwrap().len(), 2);
    }
}
