//! PCD v0.7 (Point Cloud Library) reader for `DATA ascii`, `DATA binary` and `DATA
//! binary_compressed` (LZF, what PCL writes by default in many tools), and writer.
//!
//! Fields `x y z` are required; `intensity` (or `i`) and `normal_x normal_y normal_z` are kept
//! when present; every other field (`_` padding, `rgb`, `ring`, `time`, ...) is skipped. Field
//! types `F` (SIZE 4/8) and `I`/`U` (SIZE 1/2/4/8) with any COUNT ≥ 1 are understood.
//! `VERSION` is not checked and `VIEWPOINT` is ignored: points are returned as stored, in the
//! frame they were written in. Unknown header keys are ignored. Normals read from a file are
//! marked planar when all three components are finite (the flag itself is not stored).
//!
//! Header lines are split, and records decoded and written, by the sibling `record` module.

use std::collections::HashMap;
use std::fs;
use std::io::{BufWriter, Write};
use std::path::Path;

use super::FormatError;
use super::lzf;
use super::record::{Layout, Scalar, header_lines, write_records};
use crate::cloud::PointCloud;

/// How [`write()`] encodes the point data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PcdEncoding {
    /// `DATA ascii`: one line of decimal values per point.
    Ascii,
    /// `DATA binary`: packed little-endian records.
    Binary,
}

/// Reads a PCD file (`DATA ascii`, `binary` or `binary_compressed`).
pub fn read(path: &Path) -> Result<PointCloud, FormatError> {
    let bytes = fs::read(path).map_err(|e| FormatError::io(path, e))?;
    parse(path, &bytes)
}

/// [`read`] of bytes in memory; `path` only names the source in errors.
pub fn parse(path: &Path, bytes: &[u8]) -> Result<PointCloud, FormatError> {
    let bad = |line: usize, r: String| FormatError::malformed(path, format!("line {line}: {r}"));
    let mut keys: HashMap<String, (usize, Vec<&str>)> = HashMap::new();
    let mut data_line = None;
    for (no, text, end) in header_lines(bytes) {
        let text = text.ok_or_else(|| bad(no, "header is not text (not a PCD file?)".into()))?;
        if text.is_empty() || text.starts_with('#') {
            continue;
        }
        let mut tokens = text.split_whitespace();
        let key = tokens.next().unwrap_or_default().to_ascii_uppercase();
        let values: Vec<&str> = tokens.collect();
        if key == "DATA" {
            data_line = Some((no, values, end));
            break;
        }
        if keys.insert(key.clone(), (no, values)).is_some() {
            return Err(bad(no, format!("header key {key} appears twice")));
        }
    }
    let (data_line, data_values, data_offset) = data_line.ok_or_else(|| {
        FormatError::malformed(path, "header ends without a DATA line (not a PCD file?)")
    })?;
    let data = data_values.first().map(|v| v.to_ascii_lowercase());
    match data.as_deref() {
        Some("ascii" | "binary" | "binary_compressed") => {}
        other => {
            let found = other.unwrap_or("nothing");
            let r = format!("DATA must be ascii, binary or binary_compressed, found {found}");
            return Err(bad(data_line, r));
        }
    }
    let get = |key: &str| {
        keys.get(key)
            .ok_or_else(|| FormatError::malformed(path, format!("header has no {key}")))
    };
    let number = |key: &str| -> Result<usize, FormatError> {
        let (line, values) = get(key)?;
        let n = if let [v] = values.as_slice() {
            v.parse().ok()
        } else {
            None
        };
        n.ok_or_else(|| bad(*line, format!("{key} must be one non-negative integer")))
    };
    let (_, names) = get("FIELDS")?;
    let (size_line, sizes) = get("SIZE")?;
    let (type_line, types) = get("TYPE")?;
    let ones = vec!["1"; names.len()];
    let (count_line, counts) = keys.get("COUNT").map_or((&0, &ones), |(l, v)| (l, v));
    for (key, line, list) in [
        ("SIZE", size_line, sizes),
        ("TYPE", type_line, types),
        ("COUNT", count_line, counts),
    ] {
        if list.len() != names.len() {
            let r = format!(
                "{key} has {} entries, FIELDS has {}",
                list.len(),
                names.len()
            );
            return Err(bad(*line, r));
        }
    }
    let mut fields = Vec::with_capacity(names.len());
    // Bytes of each field in a record (SIZE × COUNT), for binary_compressed's field-major data.
    let mut widths = Vec::with_capacity(names.len());
    for (((name, ty), size), count) in names.iter().zip(types).zip(sizes).zip(counts) {
        let scalar = Scalar::from_pcd(ty, size).ok_or_else(|| {
            let r = format!(
                "field '{name}' has TYPE {ty} SIZE {size}; supported are F with SIZE 4 or 8, \
                 I and U with SIZE 1, 2, 4 or 8"
            );
            bad(*type_line, r)
        })?;
        let count = count
            .parse()
            .ok()
            .filter(|&c: &usize| c >= 1)
            .ok_or_else(|| {
                bad(
                    *count_line,
                    format!("field '{name}' has COUNT '{count}'; expected ≥ 1"),
                )
            })?;
        widths.push(size.parse::<usize>().unwrap_or(0).saturating_mul(count));
        fields.push((*name, scalar, count));
    }
    let (width, height, points) = (number("WIDTH")?, number("HEIGHT")?, number("POINTS")?);
    if width.checked_mul(height) != Some(points) {
        let r = format!("POINTS {points} does not equal WIDTH × HEIGHT = {width} × {height}");
        return Err(FormatError::malformed(path, r));
    }
    let normals = ["normal_x", "normal_y", "normal_z"];
    let layout = Layout::new(path, &fields, &["intensity", "i"], normals)?;
    let bytes_after = bytes.get(data_offset..).unwrap_or_default();
    match data.as_deref() {
        Some("ascii") => layout.decode_ascii(path, bytes_after, data_line + 1, points, true),
        Some("binary_compressed") => {
            let records = uncompress(path, bytes_after, &widths, points)?;
            layout.decode_binary(path, &records, points)
        }
        _ => layout.decode_binary(path, bytes_after, points),
    }
}

/// `DATA binary_compressed` as PCL writes it: u32 compressed size, u32 uncompressed size, then
/// the LZF-compressed data, which holds the fields one after another (every point's first field,
/// then every point's second, …). Answers the packed records `DATA binary` would hold.
fn uncompress(
    path: &Path,
    data: &[u8],
    widths: &[usize],
    points: usize,
) -> Result<Vec<u8>, FormatError> {
    let bad = |r: String| FormatError::malformed(path, format!("binary_compressed data: {r}"));
    let word = |at: usize| {
        data.get(at..at + 4)
            .map(|b| u32::from_le_bytes(b.try_into().expect("4")) as usize)
            .ok_or_else(|| bad("the 8-byte size header is cut short (truncated file?)".into()))
    };
    let (packed, unpacked) = (word(0)?, word(4)?);
    let record: usize = widths.iter().sum();
    let needed = points.saturating_mul(record);
    if unpacked != needed {
        return Err(bad(format!(
            "the block says it holds {unpacked} bytes, but {points} points of {record} bytes \
             are {needed}"
        )));
    }
    let body = data.get(8..8 + packed).ok_or_else(|| {
        bad(format!(
            "the block says {packed} compressed bytes, but {} follow its header (truncated file?)",
            data.len().saturating_sub(8)
        ))
    })?;
    let fields = lzf::decompress(body, unpacked).map_err(bad)?;
    // Field-major to record-major.
    let mut records = vec![0u8; needed];
    let mut offset = 0;
    for &w in widths {
        let column = &fields[points * offset..points * (offset + w)];
        for (i, value) in column.chunks_exact(w.max(1)).enumerate().take(points) {
            records[i * record + offset..i * record + offset + w].copy_from_slice(value);
        }
        offset += w;
    }
    Ok(records)
}

/// Writes `x y z [intensity] [normal_x normal_y normal_z]` as `F 4` fields, `HEIGHT 1`.
pub fn write(path: &Path, cloud: &PointCloud, encoding: PcdEncoding) -> Result<(), FormatError> {
    let mut names = vec!["x", "y", "z"];
    if cloud.intensities().is_some() {
        names.push("intensity");
    }
    if cloud.normals().is_some() {
        names.extend(["normal_x", "normal_y", "normal_z"]);
    }
    let k = names.len();
    let n = cloud.len();
    let data = match encoding {
        PcdEncoding::Ascii => "ascii",
        PcdEncoding::Binary => "binary",
    };
    let header = format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {}\nSIZE {}\nTYPE {}\n\
         COUNT {}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n",
        names.join(" "),
        vec!["4"; k].join(" "),
        vec!["F"; k].join(" "),
        vec!["1"; k].join(" "),
    );
    let io = |e| FormatError::io(path, e);
    let mut out = BufWriter::new(fs::File::create(path).map_err(io)?);
    out.write_all(header.as_bytes()).map_err(io)?;
    write_records(&mut out, cloud, encoding == PcdEncoding::Ascii).map_err(io)?;
    out.flush().map_err(io)
}

#[cfg(test)]
mod tests {
    use super::super::record::tests::{rich_cloud, same};
    use super::*;
    use nalgebra::Point3;

    /// A header from `"FIELDS|SIZE|TYPE|COUNT"`, `POINTS` and `DATA`.
    fn pcd(spec: &str, points: usize, data: &str) -> String {
        let v: Vec<&str> = spec.split('|').collect();
        format!(
            "# c\nVERSION .7\nFIELDS {}\nSIZE {}\nTYPE {}\nCOUNT {}\nWIDTH {points}\nHEIGHT 1\n\
             VIEWPOINT 1 2 3 1 0 0 0\nPOINTS {points}\nDATA {data}\n",
            v[0], v[1], v[2], v[3]
        )
    }

    fn parse_err(header: &str, data: &[u8]) -> FormatError {
        parse(Path::new("t.pcd"), &[header.as_bytes(), data].concat()).unwrap_err()
    }

    const XYZ: &str = "x y z|4 4 4|F F F|1 1 1";

    #[test]
    fn round_trip_ascii_and_binary_with_intensity_and_normals() {
        let dir = tempfile::tempdir().unwrap();
        let plain = PointCloud::new(vec![Point3::new(1.0, 2.0, 3.0)]);
        for cloud in [rich_cloud(), plain, PointCloud::default()] {
            for encoding in [PcdEncoding::Ascii, PcdEncoding::Binary] {
                let path = dir.path().join("c.pcd");
                write(&path, &cloud, encoding).unwrap();
                let back = read(&path).unwrap();
                assert!(same(&back, &cloud), "{encoding:?}: {back:?}");
            }
        }
    }

    #[test]
    fn binary_skips_padding_rgb_ring_time_and_reads_int_types() {
        let spec =
            "x y z _ rgb intensity ring time|8 4 4 1 4 2 2 8|F F F U U U U F|1 1 1 3 1 1 1 1";
        let mut data = Vec::new();
        for (k, x) in [(0u16, -1.25f64), (1, 9.5)] {
            data.extend(x.to_le_bytes());
            data.extend([2.0f32.to_le_bytes(), 3.0f32.to_le_bytes()].concat());
            data.extend([0xAA, 0xAA, 0xAA, 0, 0, 0xFF, 0]);
            data.extend([(1000 + k).to_le_bytes(), k.to_le_bytes()].concat());
            data.extend(0.5f64.to_le_bytes());
        }
        data.extend([0u8; 5]);
        let cloud = parse(
            Path::new("t.pcd"),
            &[pcd(spec, 2, "binary").as_bytes(), &data].concat(),
        );
        let cloud = cloud.unwrap();
        assert_eq!(
            cloud.points(),
            &[Point3::new(-1.25, 2.0, 3.0), Point3::new(9.5, 2.0, 3.0)]
        );
        assert_eq!(cloud.intensities(), Some(&[1000.0, 1001.0][..]));
        assert!(cloud.normals().is_none());
    }

    #[test]
    fn ascii_with_i_field_signed_ints_and_nan() {
        let text = pcd("x y z rgb i|4 4 4 4 1|F F F F I|1 1 1 1 1", 2, "ascii")
            + "1 2 3 4.2e6 -5\r\n\nnan 0 -1 0 127\n\n";
        let cloud = parse(Path::new("t.pcd"), text.as_bytes()).unwrap();
        assert_eq!(cloud.intensities(), Some(&[-5.0, 127.0][..]));
        assert!(cloud.points()[1].x.is_nan());
    }

    #[test]
    fn wrong_points_counts_are_malformed_with_expected_and_found() {
        let (bin, asc) = (pcd(XYZ, 3, "binary"), pcd(XYZ, 3, "ascii"));
        let wide = bin.replace("WIDTH 3", "WIDTH 2");
        let cases: [(&str, &[u8], &str); 6] = [
            (&wide, &[0; 36], "POINTS 3 does not equal WIDTH × HEIGHT"),
            (&bin, &[0; 35], "need 36 bytes of data, but 35"),
            (
                &asc,
                b"1 2 3\n4 5 6\n",
                "declares 3 points but the ascii data has 2",
            ),
            (&asc, b"1 2 3\n4 5 6\n1 1 1\n2 2 2\n", "data has 4 lines"),
            (
                &asc,
                b"1 2 3\n4 5\n1 1 1\n",
                "line 13: expected 3 values, found 2",
            ),
            (
                &asc,
                b"1 2 3\n4 5 x\n1 1 1\n",
                "line 13: a value is not a number",
            ),
        ];
        for (header, data, expected) in cases {
            let err = parse_err(header, data);
            assert!(matches!(err, FormatError::Malformed { .. }), "{err}");
            let msg = err.to_string();
            assert!(msg.contains("t.pcd") && msg.contains(expected), "{msg}");
        }
    }

    /// `records` (packed, `widths` bytes per field) as PCL's binary_compressed block.
    fn compressed_block(records: &[u8], widths: &[usize], points: usize) -> Vec<u8> {
        let record: usize = widths.iter().sum();
        let mut columns = Vec::new();
        let mut offset = 0;
        for &w in widths {
            for i in 0..points {
                columns.extend_from_slice(&records[i * record + offset..i * record + offset + w]);
            }
            offset += w;
        }
        let packed = super::lzf::tests::compress(&columns);
        let mut block = (packed.len() as u32).to_le_bytes().to_vec();
        block.extend((columns.len() as u32).to_le_bytes());
        block.extend(packed);
        block
    }

    #[test]
    fn binary_compressed_reads_like_binary() {
        // Padding, a double x and an intensity: the columns have different widths.
        let spec = "x y z _ intensity|8 4 4 1 2|F F F U U|1 1 1 3 1";
        let widths = [8, 4, 4, 3, 2];
        let n = 500;
        let mut records = Vec::new();
        for k in 0..n {
            records.extend((k as f64 * 0.25 - 40.0).to_le_bytes());
            records.extend((2.0f32 + (k % 7) as f32).to_le_bytes());
            records.extend((-1.5f32).to_le_bytes());
            records.extend([0xAA, 0xBB, 0xCC]);
            records.extend(((k % 256) as u16).to_le_bytes());
        }
        let binary = parse(
            Path::new("t.pcd"),
            &[pcd(spec, n, "binary").as_bytes(), &records].concat(),
        )
        .unwrap();
        let block = compressed_block(&records, &widths, n);
        assert!(block.len() < records.len(), "the test data should compress");
        let text = pcd(spec, n, "binary_compressed");
        let compressed = parse(Path::new("t.pcd"), &[text.as_bytes(), &block].concat()).unwrap();
        assert_eq!(compressed.points(), binary.points());
        assert_eq!(compressed.intensities(), binary.intensities());
        assert_eq!(compressed.points()[3], Point3::new(-39.25, 5.0, -1.5));
        assert_eq!(compressed.intensities().unwrap()[300], 44.0);

        // Truncated, resized or corrupt blocks are errors naming what is wrong.
        let err = |data: &[u8]| parse_err(&text, data).to_string();
        assert!(err(&block[..5]).contains("size header is cut short"));
        assert!(err(&block[..block.len() - 3]).contains("truncated"));
        let mut wrong = block.clone();
        wrong[4..8].copy_from_slice(&100u32.to_le_bytes());
        assert!(err(&wrong).contains("are 10500"), "{}", err(&wrong));
        let mut corrupt = block.clone();
        corrupt[8] = 0xFF;
        assert!(err(&corrupt).contains("binary_compressed data"));
    }

    #[test]
    fn bad_headers_and_garbage_are_errors_not_panics() {
        let h = |spec| pcd(spec, 1, "binary");
        let x = h(XYZ);
        let cases = [
            (h("x y z|4 4|F F F|1 1 1"), "SIZE has 2 entries"),
            (h("x y z|4 4 2|F F F|1 1 1"), "'z' has TYPE F SIZE 2"),
            (h("x y z|4 4 4|F F F|1 1 0"), "COUNT '0'"),
            (h("x y z|4 4 4|F F F|1 1 2"), "'z' has COUNT 2"),
            (h("x y q|4 4 4|F F F|1 1 1"), "x, y and z are"),
            (h("x y z|4 4 4|F F F|1 1 99999999999999999999"), "COUNT '9"),
            (h("x y z|8 8 8|F F F|1 1 2305843009213693952"), "overflows"),
            (x.replace("DATA binary", "DATA zip"), "found zip"),
            (x.replace("DATA binary\n", ""), "without a DATA line"),
            (x.replace("POINTS 1", "POINTS -1"), "POINTS must be"),
            (
                x.replace("HEIGHT 1", "HEIGHT 1\nWIDTH 1"),
                "WIDTH appears twice",
            ),
            (x.replace("SIZE 4 4 4\n", ""), "header has no SIZE"),
            (pcd(XYZ, usize::MAX, "binary"), "truncated"),
            (String::new(), "without a DATA line"),
        ];
        for (text, expected) in cases {
            let msg = parse_err(&text, &[0; 12]).to_string();
            assert!(msg.contains(expected), "{expected}: {msg}");
        }
        for garbage in [
            &b"\xff\xfe\x00garbage\n"[..],
            b"\0\0\0",
            b"DATA ascii\n1 2 3\n",
        ] {
            assert!(parse(Path::new("g.pcd"), garbage).is_err());
        }
    }
}
