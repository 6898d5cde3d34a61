//! PLY reader (`format ascii 1.0`, `format binary_little_endian 1.0`) and writer.
//!
//! Only the `vertex` element is read: `x y z` (any scalar type) are required, intensity is taken
//! from the first of `intensity`, `scalar_intensity`, `i`, normals from `nx ny nz`; other
//! scalar properties are skipped. Elements after `vertex` (faces, ...) are ignored. Elements
//! before `vertex`, list properties inside it and big-endian data are unsupported. Normals read
//! from a file are marked planar when all three components are finite.
//!
//! This module also holds the record layout and decoding shared with the PCD reader.

use std::collections::HashMap;
use std::fs;
use std::io::{self, BufWriter, Write};
use std::path::Path;

use nalgebra::{Point3, Vector3};

use super::FormatError;
use super::pcd::{Scalar, header_lines};
use crate::cloud::point_cloud::LengthMismatch;
use crate::cloud::{Normal, PointCloud};

/// How [`write`] encodes the vertex data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    /// `format ascii 1.0`.
    Ascii,
    /// `format binary_little_endian 1.0`.
    BinaryLittleEndian,
}

/// Reads a PLY file's vertices.
pub fn read(path: &Path) -> Result<PointCloud, FormatError> {
    let bytes = fs::read(path).map_err(|e| FormatError::io(path, e))?;
    parse(path, &bytes)
}

fn parse(path: &Path, bytes: &[u8]) -> Result<PointCloud, FormatError> {
    let bad = |line: usize, r: String| FormatError::malformed(path, format!("line {line}: {r}"));
    let unsupported = |what: String| FormatError::unsupported(path, what);
    let mut lines = header_lines(bytes);
    if !matches!(lines.next(), Some((_, Some("ply"), _))) {
        return Err(FormatError::malformed(
            path,
            "not a PLY file: first line is not 'ply'",
        ));
    }
    let (mut binary, mut vertices, mut in_vertex) = (None, None, false);
    let (mut props, mut data_start) = (Vec::new(), None);
    for (no, text, end) in lines {
        let text = text.ok_or_else(|| bad(no, "header line is not text".into()))?;
        let tokens: Vec<&str> = text.split_whitespace().collect();
        match tokens.as_slice() {
            [] | ["comment" | "obj_info", ..] => {}
            ["format", "ascii", "1.0"] => binary = Some(false),
            ["format", "binary_little_endian", "1.0"] => binary = Some(true),
            ["format", "binary_big_endian", _] => {
                let what = "format binary_big_endian; re-save as binary_little_endian or ascii";
                return Err(unsupported(what.into()));
            }
            ["element", name, count] => {
                let count = count
                    .parse()
                    .map_err(|_| bad(no, format!("bad count '{count}'")))?;
                in_vertex = vertices.is_none() && *name == "vertex";
                if in_vertex {
                    vertices = Some(count);
                } else if vertices.is_none() {
                    return Err(unsupported(format!(
                        "element '{name}' before element vertex"
                    )));
                }
            }
            ["property", "list", _, _, name] if in_vertex => {
                return Err(unsupported(format!(
                    "list property '{name}' in element vertex"
                )));
            }
            ["property", "list", _, _, _] if vertices.is_some() => {}
            ["property", ty, name] if vertices.is_some() => {
                let ty = Scalar::from_ply(ty);
                let ty =
                    ty.ok_or_else(|| bad(no, format!("unknown property type '{}'", tokens[1])))?;
                if in_vertex {
                    props.push((*name, ty, 1));
                }
            }
            ["end_header"] => {
                data_start = Some((end, no + 1));
                break;
            }
            _ => {
                let shown: String = text.chars().take(60).collect();
                return Err(bad(no, format!("unexpected header line '{shown}'")));
            }
        }
    }
    let binary = binary.ok_or_else(|| FormatError::malformed(path, "no 'format ... 1.0' line"))?;
    let (start, first_line) =
        data_start.ok_or_else(|| FormatError::malformed(path, "header ends without end_header"))?;
    let n = vertices.ok_or_else(|| FormatError::malformed(path, "no 'element vertex' line"))?;
    let intensity = ["intensity", "scalar_intensity", "i"];
    let layout = Layout::new(path, &props, &intensity, ["nx", "ny", "nz"])?;
    let data = bytes.get(start..).unwrap_or_default();
    if binary {
        layout.decode_binary(path, data, n)
    } else {
        layout.decode_ascii(path, data, first_line, n, false)
    }
}

/// Writes `x y z [intensity] [nx ny nz]` as `float` vertex properties.
pub fn write(path: &Path, cloud: &PointCloud, encoding: PlyEncoding) -> Result<(), FormatError> {
    let format = match encoding {
        PlyEncoding::Ascii => "ascii",
        PlyEncoding::BinaryLittleEndian => "binary_little_endian",
    };
    let mut header = format!(
        "ply\nformat {format} 1.0\ncomment written by scancov\nelement vertex {}\n",
        cloud.len()
    );
    let mut names = vec!["x", "y", "z"];
    if cloud.intensities().is_some() {
        names.push("intensity");
    }
    if cloud.normals().is_some() {
        names.extend(["nx", "ny", "nz"]);
    }
    for name in names {
        header.push_str(&format!("property float {name}\n"));
    }
    header.push_str("end_header\n");
    let io = |e| FormatError::io(path, e);
    let mut out = BufWriter::new(fs::File::create(path).map_err(io)?);
    out.write_all(header.as_bytes()).map_err(io)?;
    write_records(&mut out, cloud, encoding == PlyEncoding::Ascii).map_err(io)?;
    out.flush().map_err(io)
}

/// Where a kept value lives: byte offset in a binary record, token index in an ascii line.
#[derive(Clone, Copy, Debug)]
struct Slot {
    ty: Scalar,
    offset: usize,
    token: usize,
}

/// Which values of a record are kept, and the record's size; shared with the PCD reader.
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

#[cfg(test)]
mod tests {
    use super::super::pcd::tests::{rich_cloud, same};
    use super::*;

    fn parse_bytes(header: &str, data: &[u8]) -> Result<PointCloud, FormatError> {
        parse(Path::new("t.ply"), &[header.as_bytes(), data].concat())
    }

    fn message(result: Result<PointCloud, FormatError>) -> String {
        result.expect_err("expected an error").to_string()
    }

    #[test]
    fn round_trip_ascii_and_binary_with_intensity_and_normals() {
        let dir = tempfile::tempdir().unwrap();
        let plain = PointCloud::new(vec![Point3::new(1.0, 2.0, 3.0)]);
        for cloud in [rich_cloud(), plain, PointCloud::default()] {
            for encoding in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian] {
                let path = dir.path().join("c.ply");
                write(&path, &cloud, encoding).unwrap();
                let back = read(&path).unwrap();
                assert!(same(&back, &cloud), "{encoding:?}: {back:?}");
            }
        }
    }

    #[test]
    fn binary_skips_extra_properties_and_ignores_faces() {
        let header = "ply\r\nformat binary_little_endian 1.0\r\ncomment c\r\nobj_info o\r\n\
                      element vertex 2\r\nproperty double x\r\nproperty float32 y\r\n\
                      property int16 z\r\nproperty uchar red\r\nproperty float intensity\r\n\
                      property float nx\r\nproperty float ny\r\nproperty float nz\r\n\
                      element face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n";
        let mut data = Vec::new();
        for k in 0..2i16 {
            data.extend((0.5 + f64::from(k)).to_le_bytes());
            data.extend((-2.0f32).to_le_bytes());
            data.extend((-300 + k).to_le_bytes());
            data.push(200);
            data.extend((10.0 * f32::from(k)).to_le_bytes());
            for c in [0.0f32, 1.0, 0.0] {
                data.extend(c.to_le_bytes());
            }
        }
        data.extend([3, 0, 0, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0]);
        let cloud = parse_bytes(header, &data).unwrap();
        let (p, q) = (
            Point3::new(0.5, -2.0, -300.0),
            Point3::new(1.5, -2.0, -299.0),
        );
        assert_eq!(cloud.points(), &[p, q]);
        assert_eq!(cloud.intensities(), Some(&[0.0, 10.0][..]));
        let up = |n: &Normal| n.planar && n.direction == Vector3::y();
        assert!(cloud.normals().unwrap().iter().all(up));
    }

    #[test]
    fn ascii_reads_scalar_intensity_and_stops_before_faces() {
        let header = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n\
                      property float y\nproperty float z\nproperty uchar red\n\
                      property float scalar_intensity\nelement face 1\n\
                      property list uchar int vertex_indices\nend_header\n";
        let cloud = parse_bytes(header, b"1 2 3 255 0.5\n4 5 6 0 1.5\n3 0 1 1\n").unwrap();
        assert_eq!(cloud.points()[1], Point3::new(4.0, 5.0, 6.0));
        assert_eq!(cloud.intensities(), Some(&[0.5, 1.5][..]));
        let msg = message(parse_bytes(header, b"1 2 3 255 0.5\n4 5 6\n"));
        assert!(msg.contains("line 13: expected 5 values, found 3"), "{msg}");
        let msg = message(parse_bytes(header, b"1 2 3 255 0.5\n"));
        assert!(msg.contains("declares 2 points but the ascii data has 1 lines"));
    }

    #[test]
    fn big_endian_lists_in_vertex_and_leading_elements_are_unsupported() {
        let cases = [
            "ply\nformat binary_big_endian 1.0\nelement vertex 0\nend_header\n",
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
             property float z\nproperty list uchar float extra\nend_header\n",
            "ply\nformat ascii 1.0\nelement camera 1\nproperty float f\nelement vertex 1\n\
             property float x\nproperty float y\nproperty float z\nend_header\n",
        ];
        for header in cases {
            let err = parse_bytes(header, b"1 2 3\n").unwrap_err();
            assert!(matches!(err, FormatError::Unsupported { .. }), "{err}");
        }
    }

    #[test]
    fn short_binary_data_and_garbage_headers_are_malformed() {
        let header = "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n\
                      property float y\nproperty float z\nend_header\n";
        let msg = message(parse_bytes(header, &[0; 35]));
        assert!(msg.contains("t.ply") && msg.contains("need 36 bytes") && msg.contains("but 35"));
        let huge = header.replace("vertex 3", &format!("vertex {}", usize::MAX));
        assert!(message(parse_bytes(&huge, &[0; 12])).contains("truncated"));
        let a = |rest: &str| format!("ply\nformat ascii 1.0\n{rest}");
        let cases = [
            (String::new(), "not a PLY file"),
            ("\u{0}\u{1}garbage".into(), "not a PLY file"),
            (a(""), "without end_header"),
            ("ply\nend_header\n".into(), "no 'format"),
            (
                a("end_header\n").replace("1.0", "2.0"),
                "line 2: unexpected header",
            ),
            (
                a("property float x\nend_header\n"),
                "line 3: unexpected header",
            ),
            (a("element vertex -1\nend_header\n"), "line 3: bad count"),
            (
                a("element vertex 1\nproperty half x\n"),
                "unknown property type",
            ),
            (a("end_header\n"), "no 'element vertex' line"),
            (
                a("element vertex 1\nproperty float x\nend_header\n"),
                "x, y and z",
            ),
        ];
        for (text, expected) in cases {
            let msg = message(parse_bytes(&text, b""));
            assert!(msg.contains(expected), "{expected}: {msg}");
        }
    }
}
