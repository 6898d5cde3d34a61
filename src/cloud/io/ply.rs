//! PLY reader (`format ascii 1.0`, `format binary_little_endian 1.0`) and writer.
//!
//! Only the `vertex` element is read: `x y z` (any scalar type) are required, intensity is taken
//! from the first of `intensity`, `scalar_intensity`, `i`, normals from `nx ny nz`; other
//! scalar properties are skipped. Elements after `vertex` (faces, ...) are ignored. Elements
//! before `vertex`, list properties inside it and big-endian data are unsupported. Normals read
//! from a file are marked planar when all three components are finite.
//!
//! Header lines are split, and records decoded and written, by the sibling `record` module.

use std::fs;
use std::io::{BufWriter, Write};
use std::path::Path;

use super::FormatError;
use super::record::{Layout, Scalar, header_lines, write_records};
use crate::cloud::PointCloud;

/// How [`write()`] encodes the vertex data.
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

/// [`read`] of bytes in memory; `path` only names the source in errors.
pub fn parse(path: &Path, bytes: &[u8]) -> Result<PointCloud, FormatError> {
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

#[cfg(test)]
mod tests {
    use super::super::record::tests::{rich_cloud, same};
    use super::*;
    use crate::cloud::Normal;
    use nalgebra::{Point3, Vector3};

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
