//! The ROS 2 messages `scancov import` reads, decoded from CDR: `sensor_msgs/PointCloud2`,
//! `nav_msgs/Odometry`, `geometry_msgs/PoseStamped` and `tf2_msgs/TFMessage`. Fields the
//! import does not use are read past, never kept.

use nalgebra::{Quaternion, Rotation3, UnitQuaternion, Vector3};

use super::cdr::{CdrError, CdrReader};
use crate::cloud::PointCloud;
use crate::cloud::io::pointcloud2::{Field, Layout};
use crate::geometry::Se3;

/// Why a message could not be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MsgError {
    #[error(transparent)]
    Cdr(#[from] CdrError),
    #[error("orientation (x {x}, y {y}, z {z}, w {w}) is not a unit quaternion")]
    NotAUnitQuaternion { x: f64, y: f64, z: f64, w: f64 },
    #[error("position ({0}, {1}, {2}) is not finite")]
    NonFinitePosition(f64, f64, f64),
}

/// How far a quaternion's norm may be from 1 before it is refused (it is renormalised).
pub const QUATERNION_TOLERANCE: f64 = 1e-3;

/// `std_msgs/Header`: the stamp (ns since the epoch of the recording's clock) and frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header {
    pub stamp_ns: i64,
    pub frame_id: String,
}

fn header(r: &mut CdrReader) -> Result<Header, CdrError> {
    let sec = r.i32()?;
    let nanosec = r.u32()?;
    let frame_id = r.string()?;
    Ok(Header {
        stamp_ns: i64::from(sec) * 1_000_000_000 + i64::from(nanosec),
        frame_id,
    })
}

/// `geometry_msgs/Point` (or `Vector3`) then `Quaternion` (x y z w) as `parent_from_child`.
fn pose(r: &mut CdrReader) -> Result<Se3, MsgError> {
    let [px, py, pz, x, y, z, w] = r.f64_array::<7>()?;
    if ![px, py, pz].iter().all(|v| v.is_finite()) {
        return Err(MsgError::NonFinitePosition(px, py, pz));
    }
    let q = Quaternion::new(w, x, y, z);
    let norm = q.norm();
    if !norm.is_finite() || (norm - 1.0).abs() > QUATERNION_TOLERANCE {
        return Err(MsgError::NotAUnitQuaternion { x, y, z, w });
    }
    let rotation: Rotation3<f64> = UnitQuaternion::from_quaternion(q).to_rotation_matrix();
    Ok(Se3::new(rotation, Vector3::new(px, py, pz)))
}

/// `sensor_msgs/PointCloud2`, its point data borrowed from the message.
#[derive(Debug, Clone)]
pub struct PointCloud2<'a> {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub layout: Layout,
    pub row_step: u32,
    pub data: &'a [u8],
}

impl<'a> PointCloud2<'a> {
    pub fn decode(message: &'a [u8]) -> Result<Self, MsgError> {
        let mut r = CdrReader::new(message)?;
        let header = header(&mut r)?;
        let height = r.u32()?;
        let width = r.u32()?;
        // A PointField is at least a 4-byte name length, offset, datatype and count.
        let n = r.sequence_len(13)?;
        let mut fields = Vec::with_capacity(n);
        for _ in 0..n {
            let name = r.string()?;
            let offset = r.u32()? as usize;
            let datatype = r.u8()?;
            let count = r.u32()? as usize;
            fields.push(Field {
                name,
                offset,
                datatype,
                count,
            });
        }
        let is_bigendian = r.bool()?;
        let point_step = r.u32()?;
        let row_step = r.u32()?;
        let data = r.byte_sequence()?;
        let _is_dense = r.bool()?;
        Ok(Self {
            header,
            height,
            width,
            layout: Layout {
                fields,
                point_step: point_step as usize,
                is_bigendian,
            },
            row_step,
            data,
        })
    }

    /// The points, with intensity when the layout has one. Non-finite points are kept (the
    /// caller drops them with [`PointCloud::finite_only`]). Rows padded past
    /// `width × point_step` are cut to their points.
    pub fn points(&self) -> Result<PointCloud, String> {
        let (h, w) = (self.height as usize, self.width as usize);
        let row_points = w.saturating_mul(self.layout.point_step);
        let row_step = self.row_step as usize;
        if h > 1 && row_step < row_points {
            return Err(format!(
                "row_step {row_step} is smaller than width {w} × point_step {}",
                self.layout.point_step
            ));
        }
        let need = match h {
            0 => 0,
            _ => (h - 1).saturating_mul(row_step).saturating_add(row_points),
        };
        if self.data.len() < need {
            return Err(format!(
                "data is {} bytes, {h} rows × {w} points of {} bytes need {need}",
                self.data.len(),
                self.layout.point_step
            ));
        }
        if h == 0 || w == 0 {
            return Ok(PointCloud::new(Vec::new()));
        }
        if h == 1 || row_step == row_points {
            return self.layout.decode(&self.data[..need]);
        }
        let rows: Vec<u8> = (0..h)
            .flat_map(|k| &self.data[k * row_step..k * row_step + row_points])
            .copied()
            .collect();
        self.layout.decode(&rows)
    }
}

/// `nav_msgs/Odometry`: the pose of `child_frame_id` in `header.frame_id` (twist ignored).
#[derive(Debug, Clone, PartialEq)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    /// `frame_from_child`.
    pub pose: Se3,
}

impl Odometry {
    pub fn decode(message: &[u8]) -> Result<Self, MsgError> {
        let mut r = CdrReader::new(message)?;
        let header = header(&mut r)?;
        let child_frame_id = r.string()?;
        let pose = pose(&mut r)?;
        Ok(Self {
            header,
            child_frame_id,
            pose,
        })
    }
}

/// `geometry_msgs/PoseStamped`: a pose in `header.frame_id` of a frame it does not name.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Se3,
}

impl PoseStamped {
    pub fn decode(message: &[u8]) -> Result<Self, MsgError> {
        let mut r = CdrReader::new(message)?;
        let header = header(&mut r)?;
        let pose = pose(&mut r)?;
        Ok(Self { header, pose })
    }
}

/// `geometry_msgs/TransformStamped`: `header.frame_id` from `child_frame_id`.
#[derive(Debug, Clone, PartialEq)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    /// `parent_from_child`.
    pub transform: Se3,
}

/// `tf2_msgs/TFMessage`: the transforms of one `/tf` or `/tf_static` message.
pub fn decode_tf_message(message: &[u8]) -> Result<Vec<TransformStamped>, MsgError> {
    let mut r = CdrReader::new(message)?;
    // Header (8 + 4) + child name length (4) + 7 f64.
    let n = r.sequence_len(16 + 56)?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let header = header(&mut r)?;
        let child_frame_id = r.string()?;
        let transform = pose(&mut r)?;
        out.push(TransformStamped {
            header,
            child_frame_id,
            transform,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn le_header(bytes: &mut Vec<u8>, sec: i32, nsec: u32, frame: &str) {
        bytes.extend_from_slice(&[0, 1, 0, 0]);
        bytes.extend(sec.to_le_bytes());
        bytes.extend(nsec.to_le_bytes());
        bytes.extend((frame.len() as u32 + 1).to_le_bytes());
        bytes.extend(frame.as_bytes());
        bytes.push(0);
    }

    fn pad_to(bytes: &mut Vec<u8>, n: usize) {
        while !(bytes.len() - 4).is_multiple_of(n) {
            bytes.push(0);
        }
    }

    #[test]
    fn decodes_a_pose_stamped_and_refuses_a_zero_quaternion() {
        let mut m = Vec::new();
        le_header(&mut m, 3, 500, "map"); // 4 + 8 + 4 + 4 = body 16
        pad_to(&mut m, 8);
        for v in [1.0f64, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0] {
            m.extend(v.to_le_bytes());
        }
        let p = PoseStamped::decode(&m).unwrap();
        assert_eq!(p.header.stamp_ns, 3_000_000_500);
        assert_eq!(p.header.frame_id, "map");
        assert_eq!(p.pose.translation, Vector3::new(1.0, 2.0, 3.0));
        let n = m.len();
        m[n - 8..].copy_from_slice(&0.0f64.to_le_bytes());
        let e = PoseStamped::decode(&m).unwrap_err();
        assert!(e.to_string().contains("not a unit quaternion"), "{e}");
    }

    #[test]
    fn rows_padded_past_their_points_are_cut() {
        let mut m = Vec::new();
        le_header(&mut m, 0, 0, "lidar"); // body 4 + 4 + 10 = 18
        pad_to(&mut m, 4);
        for v in [2u32, 1, 3] {
            m.extend(v.to_le_bytes()); // height 2, width 1, 3 fields
        }
        for (name, offset) in [("x", 0u32), ("y", 4), ("z", 8)] {
            pad_to(&mut m, 4);
            m.extend(2u32.to_le_bytes());
            m.extend(name.as_bytes());
            m.push(0);
            pad_to(&mut m, 4);
            m.extend(offset.to_le_bytes());
            m.push(7);
            pad_to(&mut m, 4);
            m.extend(1u32.to_le_bytes());
        }
        m.push(0); // is_bigendian
        pad_to(&mut m, 4);
        m.extend(12u32.to_le_bytes()); // point_step
        m.extend(16u32.to_le_bytes()); // row_step: 4 bytes of padding after each row
        m.extend(32u32.to_le_bytes());
        for row in [[1.0f32, 2.0, 3.0, -9.0], [4.0, 5.0, 6.0, -9.0]] {
            m.extend(row.iter().flat_map(|v| v.to_le_bytes()));
        }
        m.push(1);
        let msg = PointCloud2::decode(&m).unwrap();
        assert_eq!((msg.height, msg.width, msg.row_step), (2, 1, 16));
        let cloud = msg.points().unwrap();
        assert_eq!(cloud.len(), 2);
        assert_eq!(cloud.points()[1], nalgebra::Point3::new(4.0, 5.0, 6.0));
        let short = PointCloud2 {
            data: &msg.data[..20],
            ..msg.clone()
        };
        assert!(short.points().unwrap_err().contains("need 28"));
    }

    #[test]
    fn a_truncated_cloud_is_an_error() {
        let mut m = Vec::new();
        le_header(&mut m, 0, 0, "lidar");
        m.extend(1u32.to_le_bytes());
        let e = PointCloud2::decode(&m).unwrap_err();
        assert!(
            matches!(e, MsgError::Cdr(CdrError::Truncated { .. })),
            "{e}"
        );
    }
}
