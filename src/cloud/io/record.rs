//! Point records shared by the PCD and PLY readers and writers.
//!
//! Owns what both formats need once their header is parsed: splitting a text header that may
//! be followed by binary data into lines ([`header_lines`]), the scalar types of stored values
//! ([`Scalar`], built from PCD `TYPE`/`SIZE` pairs or PLY property types), which values of a
//! record are kept ([`Layout`]), decoding ascii and little-endian binary records into a
//! [`PointCloud`], and writing a cloud's records ([`write_records`]). The format modules only
//! parse and write their own headers.

use std::collections::HashMap;
use std::io::{self, Write};
use std::path::Path;

use nalgebra::{Point3, Vector3};

use super::FormatError;
use crate::cloud::point_cloud::LengthMismatch;
use crate::cloud::{Normal, PointCloud};

/// Lines of a text header that may be followed by binary data: yields
/// `(line number, trimmed text or None if not UTF-8, byte offset just past the line)`.
pub(super) fn header_lines(bytes: &[u8]) -> impl Iterator<Item = (usize, Option<&str>, usize)> {
    let (mut pos, mut line_no) = (0usize, 0usize);
    std::iter::from_fn(move || {
        let rest = bytes.get(pos..).filter(|r| !r.is_empty())?;
        let len = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
        line_no += 1;
        pos += len + 1;
        let text = rest.get(..len).and_then(|l| std::str::from_utf8(l).ok());
        Some((line_no, text.map(str::trim), pos.min(bytes.len())))
    })
}

/// A scalar type of a stored value (PCD `TYPE`/`SIZE` pairs, PLY property types).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Scalar {
    kind: Kind,
    size: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Float,
    Int,
    Uint,
}

impl Scalar {
    /// PCD `TYPE` and `SIZE`: F 4/8, I or U 1/2/4/8.
    pub(super) fn from_pcd(ty: &str, size: &str) -> Option<Self> {
        let size = size.parse().ok()?;
        let kind = match (ty, size) {
            ("F", 4 | 8) => Kind::Float,
            ("I", 1 | 2 | 4 | 8) => Kind::Int,
            ("U", 1 | 2 | 4 | 8) => Kind::Uint,
            _ => return None,
        };
        Some(Self { kind, size })
    }

    /// PLY property type names, including the sized aliases (`float32`, `uint8`, ...).
    pub(super) fn from_ply(name: &str) -> Option<Self> {
        let (kind, size) = match name {
            "char" | "int8" => (Kind::Int, 1),
            "uchar" | "uint8" => (Kind::Uint, 1),
            "short" | "int16" => (Kind::Int, 2),
            "ushort" | "uint16" => (Kind::Uint, 2),
            "int" | "int32" => (Kind::Int, 4),
            "uint" | "uint32" => (Kind::Uint, 4),
            "float" | "float32" => (Kind::Float, 4),
            "double" | "float64" => (Kind::Float, 8),
            _ => return None,
        };
        Some(Self { kind, size })
    }

    pub(super) fn size(self) -> usize {
        self.size
    }

    /// The value at the start of `bytes`, little-endian; `None` if `bytes` is too short.
    pub(super) fn decode_le(self, bytes: &[u8]) -> Option<f64> {
        let mut buf = [0u8; 8];
        buf.get_mut(..self.size)?
            .copy_from_slice(bytes.get(..self.size)?);
        let raw = u64::from_le_bytes(buf);
        let shift = 64 - 8 * self.size as u32;
        Some(match (self.kind, self.size) {
            (Kind::Float, 4) => f32::from_bits(raw as u32).into(),
            (Kind::Float, _) => f64::from_bits(raw),
            (Kind::Int, _) => (((raw << shift) as i64) >> shift) as f64,
            (Kind::Uint, _) => raw as f64,
        })
    }

    /// Parses a text value; 4-byte floats are parsed as `f32` so that they round-trip exactly.
    pub(super) fn parse_text(self, token: &str) -> Option<f64> {
        match (self.kind, self.size) {
            (Kind::Float, 4) => token.parse::<f32>().ok().map(f64::from),
            _ => token.parse().ok(),
        }
    }
}

/// Where a kept value lives: byte offset in a binary record, token index in an ascii line.
#[derive(Clone, Copy, Debug)]
struct Slot {
    ty: Scalar,
    offset: usize,
    token: usize,
}

/// Which values of a record are kept, and the record's size.
pub(super) struct Layout {
    xyz: [Slot; 3],
    intensity: Option<Slot>,
    normal: Option<[Slot; 3]>,
    record_bytes: usize,
    tokens: usize,
}

impl Layout {
    /// `fields` are `(name, type, count)` in record order (the first field of a name wins);
    /// intensity comes from the first of `intensity` present, normals need all three names.
    pub(super) fn new(
        path: &Path,
        fields: &[(&str, Scalar, usize)],
        intensity: &[&str],
        normal: [&str; 3],
    ) -> Result<Self, FormatError> {
        let mut found = HashMap::new();
        let (mut offset, mut token) = (0usize, 0usize);
        for &(name, ty, count) in fields {
            found
                .entry(name)
                .or_insert((Slot { ty, offset, token }, count));
            offset = count
                .checked_mul(ty.size())
                .and_then(|b| b.checked_add(offset))
                .ok_or_else(|| FormatError::malformed(path, "record size overflows"))?;
            token = token.saturating_add(count);
        }
        let slot = |name: &str| match found.get(name) {
            None => Ok(None),
            Some(&(s, 1)) => Ok(Some(s)),
            Some(&(_, c)) => Err(FormatError::malformed(
                path,
                format!("field '{name}' has COUNT {c}; expected 1"),
            )),
        };
        let (Some(x), Some(y), Some(z)) = (slot("x")?, slot("y")?, slot("z")?) else {
            let names: Vec<&str> = fields.iter().map(|f| f.0).collect();
            let r = format!(
                "x, y and z are required; the fields are: {}",
                names.join(" ")
            );
            return Err(FormatError::malformed(path, r));
        };
        let mut kept = None;
        for name in intensity {
            kept = kept.or(slot(name)?);
        }
        let normal = match (slot(normal[0])?, slot(normal[1])?, slot(normal[2])?) {
            (Some(a), Some(b), Some(c)) => Some([a, b, c]),
            _ => None,
        };
        Ok(Self {
            xyz: [x, y, z],
            intensity: kept,
            normal,
            record_bytes: offset,
            tokens: token,
        })
    }

    /// Decodes `n` little-endian records from the start of `data` (bytes after them are ignored).
    pub(super) fn decode_binary(
        &self,
        path: &Path,
        data: &[u8],
        n: usize,
    ) -> Result<PointCloud, FormatError> {
        let size = self.record_bytes.max(1);
        let needed = n.saturating_mul(size);
        if data.len() < needed {
            let r = format!(
                "header declares {n} points of {size} bytes, which need {needed} bytes of data, \
                 but {} bytes follow the header (truncated file?)",
                data.len()
            );
            return Err(FormatError::malformed(path, r));
        }
        let rows = data.chunks_exact(size).take(n).map(Ok);
        self.collect(path, n, rows, |record, s| {
            let value = s.ty.decode_le(record.get(s.offset..).unwrap_or_default());
            value.ok_or_else(|| FormatError::malformed(path, "record cut short"))
        })
    }

    /// Decodes `n` whitespace-separated lines of `data`, whose first line is line `first_line`
    /// of the file; blank lines are skipped. With `exact`, further lines are an error too.
    pub(super) fn decode_ascii(
        &self,
        path: &Path,
        data: &[u8],
        first_line: usize,
        n: usize,
        exact: bool,
    ) -> Result<PointCloud, FormatError> {
        let text = std::str::from_utf8(data)
            .map_err(|_| FormatError::malformed(path, "ascii data is not UTF-8 text"))?;
        let bad = |no: usize, r: String| FormatError::malformed(path, format!("line {no}: {r}"));
        let lines_instead = |found: usize| {
            let r = format!("header declares {n} points but the ascii data has {found} lines");
            FormatError::malformed(path, r)
        };
        let mut lines = (first_line..)
            .zip(text.lines().map(str::trim))
            .filter(|(_, l)| !l.is_empty());
        let rows = (0..n).map(|k| {
            let (no, line) = lines.next().ok_or_else(|| lines_instead(k))?;
            let tokens: Vec<&str> = line.split_whitespace().collect();
            if tokens.len() != self.tokens {
                return Err(bad(
                    no,
                    format!("expected {} values, found {}", self.tokens, tokens.len()),
                ));
            }
            Ok((no, tokens))
        });
        let cloud = self.collect(path, 0, rows, |(no, tokens), s| {
            let value = tokens.get(s.token).and_then(|t| s.ty.parse_text(t));
            value.ok_or_else(|| bad(*no, "a value is not a number".into()))
        })?;
        let extra = lines.count();
        if exact && extra > 0 {
            return Err(lines_instead(n.saturating_add(extra)));
        }
        Ok(cloud)
    }

    /// Builds the cloud from records, `get` reading one slot of a record.
    fn collect<R>(
        &self,
        path: &Path,
        capacity: usize,
        rows: impl Iterator<Item = Result<R, FormatError>>,
        get: impl Fn(&R, Slot) -> Result<f64, FormatError>,
    ) -> Result<PointCloud, FormatError> {
        let mut points = Vec::with_capacity(capacity);
        let (mut intensities, mut normals) = (Vec::new(), Vec::new());
        for row in rows {
            let row = row?;
            let vec3 = |s: [Slot; 3]| -> Result<Vector3<f32>, FormatError> {
                Ok(Vector3::new(get(&row, s[0])?, get(&row, s[1])?, get(&row, s[2])?).cast())
            };
            points.push(Point3::from(vec3(self.xyz)?));
            if let Some(s) = self.intensity {
                intensities.push(get(&row, s)? as f32);
            }
            if let Some(s) = self.normal {
                let direction = vec3(s)?;
                let planar = direction.iter().all(|c| c.is_finite());
                normals.push(Normal { direction, planar });
            }
        }
        let err = |e: LengthMismatch| FormatError::malformed(path, e.to_string());
        let mut cloud = PointCloud::new(points);
        if self.intensity.is_some() {
            cloud = cloud.with_intensities(intensities).map_err(err)?;
        }
        if self.normal.is_some() {
            cloud = cloud.with_normals(normals).map_err(err)?;
        }
        Ok(cloud)
    }
}

/// Writes each point as `x y z [intensity] [n_x n_y n_z]` f32 values: space-separated lines
/// (shortest round-trip decimal) or little-endian bytes.
pub(super) fn write_records(
    out: &mut impl Write,
    cloud: &PointCloud,
    ascii: bool,
) -> io::Result<()> {
    let mut values = Vec::with_capacity(7);
    for (k, p) in cloud.points().iter().enumerate() {
        values.clear();
        values.extend([p.x, p.y, p.z]);
        values.extend(cloud.intensities().and_then(|v| v.get(k)));
        if let Some(n) = cloud.normals().and_then(|v| v.get(k)) {
            values.extend(n.direction.iter());
        }
        if ascii {
            let line: Vec<String> = values.iter().map(ToString::to_string).collect();
            writeln!(out, "{}", line.join(" "))?;
        } else {
            for v in &values {
                out.write_all(&v.to_le_bytes())?;
            }
        }
    }
    Ok(())
}

/// Test helpers shared by the PCD and PLY tests.
#[cfg(test)]
pub(super) mod tests {
    use super::*;

    /// Two points with intensities and normals, one point non-finite.
    pub(crate) fn rich_cloud() -> PointCloud {
        let (p, q) = (
            Point3::new(1.5, -2.0, 0.1),
            Point3::new(f32::NAN, 3e-8, -4e5),
        );
        let n = |x, y, z| Normal {
            direction: Vector3::new(x, y, z),
            planar: true,
        };
        let cloud = PointCloud::new(vec![p, q]).with_intensities(vec![7.0, 0.25]);
        let normals = vec![n(0.0, 0.0, 1.0), n(0.6, -0.8, 0.0)];
        cloud.and_then(|c| c.with_normals(normals)).unwrap()
    }

    /// Bitwise equality of all values (NaN equals NaN), planar flags and presence of attributes.
    pub(crate) fn same(a: &PointCloud, b: &PointCloud) -> bool {
        let bits = |c: &PointCloud| -> Vec<u32> {
            let p = c.points().iter().flat_map(|p| p.coords.iter().copied());
            let i = c.intensities().into_iter().flatten().copied();
            let n = c.normals().into_iter().flatten();
            p.chain(i)
                .chain(n.flat_map(|n| n.direction.iter().copied()))
                .map(f32::to_bits)
                .collect()
        };
        let flags = |c: &PointCloud| -> Option<Vec<bool>> {
            c.normals().map(|v| v.iter().map(|n| n.planar).collect())
        };
        bits(a) == bits(b) && flags(a) == flags(b) && a.len() == b.len()
    }
}
