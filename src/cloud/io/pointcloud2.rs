//! Point data laid out as ROS's `sensor_msgs/PointCloud2` describes it: records of `point_step`
//! bytes, each field at its byte offset with a `sensor_msgs/PointField` datatype, little- or
//! big-endian. `x y z` (FLOAT32 or FLOAT64) are required; `intensity` (or `i`), of any numeric
//! type, is kept when present; every other field is skipped. Values are not checked here
//! (non-finite points are dropped, and counted, by preprocessing).

use nalgebra::Point3;

use crate::cloud::PointCloud;

/// `sensor_msgs/PointField` datatypes.
pub const INT8: u8 = 1;
pub const UINT8: u8 = 2;
pub const INT16: u8 = 3;
pub const UINT16: u8 = 4;
pub const INT32: u8 = 5;
pub const UINT32: u8 = 6;
pub const FLOAT32: u8 = 7;
pub const FLOAT64: u8 = 8;

/// One field of a record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    pub name: String,
    /// Bytes from the start of the record.
    pub offset: usize,
    pub datatype: u8,
    /// Elements in the field; x, y, z and intensity must have one (0, proto3's unset, reads as 1).
    pub count: usize,
}

/// How the records are laid out.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    pub fields: Vec<Field>,
    pub point_step: usize,
    pub is_bigendian: bool,
}

/// Bytes of one element of `datatype`, or `None` for a datatype ROS does not define.
pub fn size_of(datatype: u8) -> Option<usize> {
    match datatype {
        INT8 | UINT8 => Some(1),
        INT16 | UINT16 => Some(2),
        INT32 | UINT32 | FLOAT32 => Some(4),
        FLOAT64 => Some(8),
        _ => None,
    }
}

/// A located, typed field to read.
#[derive(Debug, Clone, Copy)]
struct Slot {
    offset: usize,
    datatype: u8,
}

impl Slot {
    fn read(self, record: &[u8], big: bool) -> f64 {
        let b = &record[self.offset..];
        macro_rules! num {
            ($t:ty, $n:expr) => {{
                let bytes: [u8; $n] = b[..$n].try_into().expect("checked size");
                (if big {
                    <$t>::from_be_bytes(bytes)
                } else {
                    <$t>::from_le_bytes(bytes)
                }) as f64
            }};
        }
        match self.datatype {
            INT8 => b[0] as i8 as f64,
            UINT8 => b[0] as f64,
            INT16 => num!(i16, 2),
            UINT16 => num!(u16, 2),
            INT32 => num!(i32, 4),
            UINT32 => num!(u32, 4),
            FLOAT32 => num!(f32, 4),
            _ => num!(f64, 8),
        }
    }
}

impl Layout {
    fn slot(&self, names: &[&str], coordinate: bool) -> Result<Option<Slot>, String> {
        let Some(f) = self
            .fields
            .iter()
            .find(|f| names.contains(&f.name.as_str()))
        else {
            return Ok(None);
        };
        let size = size_of(f.datatype).ok_or_else(|| {
            format!(
                "field `{}` has datatype {}, not a sensor_msgs/PointField datatype (1-8)",
                f.name, f.datatype
            )
        })?;
        if f.count > 1 {
            return Err(format!(
                "field `{}` has count {}; x, y, z and intensity must be one value each",
                f.name, f.count
            ));
        }
        if coordinate && !matches!(f.datatype, FLOAT32 | FLOAT64) {
            return Err(format!(
                "field `{}` has datatype {}; coordinates must be FLOAT32 (7) or FLOAT64 (8)",
                f.name, f.datatype
            ));
        }
        if f.offset.saturating_add(size) > self.point_step {
            return Err(format!(
                "field `{}` at offset {} ({size} bytes) does not fit the point step of {} bytes",
                f.name, f.offset, self.point_step
            ));
        }
        Ok(Some(Slot {
            offset: f.offset,
            datatype: f.datatype,
        }))
    }

    /// Decodes `data`, a whole number of records.
    pub fn decode(&self, data: &[u8]) -> Result<PointCloud, String> {
        if self.point_step == 0 {
            return Err("point_step is 0".into());
        }
        let names: Vec<&str> = self.fields.iter().map(|f| f.name.as_str()).collect();
        let mut xyz = [None; 3];
        for (slot, axis) in xyz.iter_mut().zip(["x", "y", "z"]) {
            *slot = Some(self.slot(&[axis], true)?.ok_or_else(|| {
                format!(
                    "the point fields have no `{axis}` (fields: {})",
                    if names.is_empty() {
                        "none".into()
                    } else {
                        names.join(", ")
                    }
                )
            })?);
        }
        let [x, y, z] = xyz.map(|s| s.expect("set above"));
        let intensity = self.slot(&["intensity", "i"], false)?;
        if data.is_empty() {
            return Err("the scan is empty (0 bytes)".into());
        }
        if !data.len().is_multiple_of(self.point_step) {
            return Err(format!(
                "the scan has {} bytes, not a multiple of the point step {} bytes",
                data.len(),
                self.point_step
            ));
        }
        let big = self.is_bigendian;
        let records = data.chunks_exact(self.point_step);
        let points = records
            .clone()
            .map(|r| {
                Point3::new(
                    x.read(r, big) as f32,
                    y.read(r, big) as f32,
                    z.read(r, big) as f32,
                )
            })
            .collect();
        let cloud = PointCloud::new(points);
        match intensity {
            None => Ok(cloud),
            Some(i) => cloud
                .with_intensities(records.map(|r| i.read(r, big) as f32).collect())
                .map_err(|e| format!("intensity: {e}")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field(name: &str, offset: usize, datatype: u8) -> Field {
        Field {
            name: name.into(),
            offset,
            datatype,
            count: 1,
        }
    }

    /// An Ouster-like record: x y z f32, 4 bytes padding, intensity f32, t u32, reflectivity u16,
    /// ring u16 … 32 bytes in all.
    fn ouster(big: bool) -> (Layout, Vec<u8>) {
        let layout = Layout {
            fields: vec![
                field("x", 0, FLOAT32),
                field("y", 4, FLOAT32),
                field("z", 8, FLOAT32),
                field("intensity", 16, FLOAT32),
                field("t", 20, UINT32),
                field("ring", 26, UINT16),
            ],
            point_step: 32,
            is_bigendian: big,
        };
        let mut data = Vec::new();
        for k in 0..3u16 {
            let mut r = vec![0u8; 32];
            let put = |r: &mut Vec<u8>, at: usize, v: f32| {
                let b = if big {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                };
                r[at..at + 4].copy_from_slice(&b);
            };
            put(&mut r, 0, 1.0 + k as f32);
            put(&mut r, 4, -2.0);
            put(&mut r, 8, 0.5);
            put(&mut r, 16, 10.0 * k as f32);
            r[26..28].copy_from_slice(&k.to_le_bytes());
            data.extend(r);
        }
        (layout, data)
    }

    #[test]
    fn decodes_offsets_padding_and_both_endiannesses() {
        for big in [false, true] {
            let (layout, data) = ouster(big);
            let c = layout.decode(&data).unwrap();
            assert_eq!(c.len(), 3);
            assert_eq!(c.points()[2], Point3::new(3.0, -2.0, 0.5), "big {big}");
            assert_eq!(c.intensities().unwrap(), &[0.0, 10.0, 20.0]);
        }
        // The same bytes read with the wrong endianness are not the same points.
        let (mut layout, data) = ouster(true);
        layout.is_bigendian = false;
        assert_ne!(
            layout.decode(&data).unwrap().points()[2],
            Point3::new(3.0, -2.0, 0.5)
        );
    }

    #[test]
    fn float64_coordinates_and_integer_intensity() {
        let layout = Layout {
            fields: vec![
                field("x", 0, FLOAT64),
                field("y", 8, FLOAT64),
                field("z", 16, FLOAT64),
                field("i", 24, UINT8),
            ],
            point_step: 25,
            is_bigendian: false,
        };
        let mut data = Vec::new();
        for v in [1.5f64, 2.5, -3.5] {
            data.extend(v.to_le_bytes());
        }
        data.push(200);
        let c = layout.decode(&data).unwrap();
        assert_eq!(c.points()[0], Point3::new(1.5, 2.5, -3.5));
        assert_eq!(c.intensities().unwrap(), &[200.0]);
    }

    #[test]
    fn bad_layouts_name_what_is_wrong() {
        let (layout, data) = ouster(false);
        let mut no_z = layout.clone();
        no_z.fields.retain(|f| f.name != "z");
        let e = no_z.decode(&data).unwrap_err();
        assert!(e.contains("no `z`") && e.contains("x, y, intensity"), "{e}");
        let mut int_x = layout.clone();
        int_x.fields[0].datatype = INT16;
        assert!(int_x.decode(&data).unwrap_err().contains("FLOAT32 (7)"));
        let mut outside = layout.clone();
        outside.fields[3].offset = 30;
        assert!(outside.decode(&data).unwrap_err().contains("does not fit"));
        let mut unknown = layout.clone();
        unknown.fields[1].datatype = 9;
        assert!(unknown.decode(&data).unwrap_err().contains("datatype 9"));
        assert!(layout.decode(&data[..40]).unwrap_err().contains("multiple"));
        assert!(layout.decode(&[]).unwrap_err().contains("empty"));
        let zero = Layout {
            point_step: 0,
            ..layout
        };
        assert!(zero.decode(&data).unwrap_err().contains("0"));
    }

    #[test]
    fn a_coordinate_of_several_elements_is_refused() {
        let (mut layout, data) = ouster(false);
        layout.fields[2].count = 3;
        let e = layout.decode(&data).unwrap_err();
        assert!(e.contains("`z` has count 3"), "{e}");
        // Unset (proto3's 0) reads as one element.
        let (mut layout, data) = ouster(false);
        layout.fields.iter_mut().for_each(|f| f.count = 0);
        assert_eq!(layout.decode(&data).unwrap().len(), 3);
    }
}
