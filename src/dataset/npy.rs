//! NumPy `.npy` format version 1.0: a writer for little-endian `<f4` / `<f8` arrays in C order,
//! and a small reader (enough for tests and tools).
//!
//! Layout (numpy `lib/format.py`): the magic `\x93NUMPY`, version bytes `1 0`, a little-endian
//! u16 header length, then an ASCII dict literal
//! `{'descr': '<f4', 'fortran_order': False, 'shape': (M, N, 3), }` padded with spaces and ended
//! by `\n` so that magic + version + length + header is a multiple of 64 bytes; the raw data
//! follows. [`NpyWriter`] streams the data, so a large array never has to sit in memory.

use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 6] = b"\x93NUMPY";
const ALIGN: usize = 64;

/// An `.npy` file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum NpyError {
    #[error("{}: {error}", path.display())]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{}: {reason}", path.display())]
    Malformed { path: PathBuf, reason: String },
    #[error("{}: shape {shape:?} holds {expected} values, got {got}", path.display())]
    Count {
        path: PathBuf,
        shape: Vec<usize>,
        expected: usize,
        got: usize,
    },
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> NpyError + '_ {
    move |error| NpyError::Io {
        path: path.to_path_buf(),
        error,
    }
}

/// Element types the writer supports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    F32,
    F64,
    /// `|u1`: one byte per value (flags).
    U8,
}

impl Dtype {
    /// The numpy `descr` string.
    pub fn descr(self) -> &'static str {
        match self {
            Dtype::F32 => "<f4",
            Dtype::F64 => "<f8",
            Dtype::U8 => "|u1",
        }
    }

    pub fn size(self) -> usize {
        match self {
            Dtype::F32 => 4,
            Dtype::F64 => 8,
            Dtype::U8 => 1,
        }
    }
}

/// The complete v1.0 preamble (magic through the header's newline) for `shape`.
pub fn header(dtype: Dtype, shape: &[usize]) -> Vec<u8> {
    let dims = match shape {
        [] => String::new(),
        [n] => format!("{n},"),
        _ => shape
            .iter()
            .map(|d| d.to_string())
            .collect::<Vec<_>>()
            .join(", "),
    };
    let mut dict = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': ({dims}), }}",
        dtype.descr()
    );
    // magic (6) + version (2) + length (2) + dict + padding + '\n' ≡ 0 (mod 64).
    let unpadded = MAGIC.len() + 2 + 2 + dict.len() + 1;
    dict.push_str(&" ".repeat((ALIGN - unpadded % ALIGN) % ALIGN));
    dict.push('\n');
    let len = u16::try_from(dict.len()).expect("a shape's header fits v1.0's u16 length");
    let mut out = Vec::with_capacity(10 + dict.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&len.to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    debug_assert_eq!(out.len() % ALIGN, 0);
    out
}

/// Streams one array to a file: [`NpyWriter::create`] writes the header, `push_*` append values
/// in C order, [`NpyWriter::finish`] checks that exactly the shape's count was written.
pub struct NpyWriter {
    path: PathBuf,
    out: BufWriter<File>,
    dtype: Dtype,
    shape: Vec<usize>,
    expected: usize,
    written: usize,
}

impl NpyWriter {
    pub fn create(path: &Path, dtype: Dtype, shape: &[usize]) -> Result<Self, NpyError> {
        let expected = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        let expected = expected.ok_or_else(|| NpyError::Malformed {
            path: path.to_path_buf(),
            reason: format!("shape {shape:?} overflows"),
        })?;
        let file = File::create(path).map_err(io_err(path))?;
        let mut out = BufWriter::with_capacity(1 << 20, file);
        out.write_all(&header(dtype, shape)).map_err(io_err(path))?;
        Ok(Self {
            path: path.to_path_buf(),
            out,
            dtype,
            shape: shape.to_vec(),
            expected,
            written: 0,
        })
    }

    fn check(&mut self, dtype: Dtype, n: usize) -> Result<(), NpyError> {
        assert_eq!(
            dtype,
            self.dtype,
            "{}: wrong element type",
            self.path.display()
        );
        self.written += n;
        if self.written > self.expected {
            return Err(self.count_error());
        }
        Ok(())
    }

    fn count_error(&self) -> NpyError {
        NpyError::Count {
            path: self.path.clone(),
            shape: self.shape.clone(),
            expected: self.expected,
            got: self.written,
        }
    }

    pub fn push_f32(&mut self, values: &[f32]) -> Result<(), NpyError> {
        self.check(Dtype::F32, values.len())?;
        for v in values {
            self.out
                .write_all(&v.to_le_bytes())
                .map_err(io_err(&self.path))?;
        }
        Ok(())
    }

    pub fn push_f64(&mut self, values: &[f64]) -> Result<(), NpyError> {
        self.check(Dtype::F64, values.len())?;
        for v in values {
            self.out
                .write_all(&v.to_le_bytes())
                .map_err(io_err(&self.path))?;
        }
        Ok(())
    }

    pub fn push_u8(&mut self, values: &[u8]) -> Result<(), NpyError> {
        self.check(Dtype::U8, values.len())?;
        self.out.write_all(values).map_err(io_err(&self.path))
    }

    /// Flushes and syncs the file; an error if fewer values than the shape holds were written.
    pub fn finish(self) -> Result<(), NpyError> {
        if self.written != self.expected {
            return Err(self.count_error());
        }
        let file = self.out.into_inner().map_err(|e| NpyError::Io {
            path: self.path.clone(),
            error: e.into_error(),
        })?;
        file.sync_all().map_err(io_err(&self.path))
    }
}

/// Writes a whole `<f4` array (`data` in C order, `shape`'s product long).
pub fn write_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<(), NpyError> {
    let mut w = NpyWriter::create(path, Dtype::F32, shape)?;
    w.push_f32(data)?;
    w.finish()
}

/// Writes a whole `<f8` array (`data` in C order, `shape`'s product long).
pub fn write_f64(path: &Path, shape: &[usize], data: &[f64]) -> Result<(), NpyError> {
    let mut w = NpyWriter::create(path, Dtype::F64, shape)?;
    w.push_f64(data)?;
    w.finish()
}

/// Writes a whole `|u1` array (`data` in C order, `shape`'s product long).
pub fn write_u8(path: &Path, shape: &[usize], data: &[u8]) -> Result<(), NpyError> {
    let mut w = NpyWriter::create(path, Dtype::U8, shape)?;
    w.push_u8(data)?;
    w.finish()
}

/// Reads a v1.0/v2.0 `.npy` file in C order: `(descr, shape, raw data bytes)`. The data length
/// is checked against the shape for the fixed-size `<f4`, `<f8`, `<i4`, `<i8`, `|u1` and `|b1`.
pub fn read_npy(path: &Path) -> Result<(String, Vec<usize>, Vec<u8>), NpyError> {
    let bad = |reason: String| NpyError::Malformed {
        path: path.to_path_buf(),
        reason,
    };
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(io_err(path))?;
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err(bad("not a .npy file (no \\x93NUMPY magic)".into()));
    }
    let (len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(bad(format!("unsupported .npy version {v}.{}", bytes[7]))),
    };
    let end = start + len;
    let dict = bytes
        .get(start..end)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| bad("truncated or non-UTF-8 header".into()))?;
    let field = |key: &str| -> Result<&str, NpyError> {
        let at = dict
            .find(&format!("'{key}':"))
            .ok_or_else(|| bad(format!("header lacks '{key}': {dict}")))?;
        Ok(dict[at + key.len() + 3..].trim_start())
    };
    let descr = field("descr")?;
    let descr = descr
        .strip_prefix('\'')
        .and_then(|d| d.split('\'').next())
        .ok_or_else(|| bad(format!("bad descr in {dict}")))?
        .to_string();
    if field("fortran_order")?.starts_with("True") {
        return Err(bad("Fortran-order arrays are not supported".into()));
    }
    let shape_text = field("shape")?;
    let shape_text = shape_text
        .strip_prefix('(')
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| bad(format!("bad shape in {dict}")))?;
    let shape = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|_| bad(format!("bad shape ({shape_text})")))?;
    let data = bytes.split_off(end);
    let item = match descr.as_str() {
        "<f4" | "<i4" => Some(4),
        "<f8" | "<i8" => Some(8),
        "|u1" | "|b1" => Some(1),
        _ => None,
    };
    if let Some(item) = item {
        let want = shape.iter().product::<usize>() * item;
        if data.len() != want {
            return Err(bad(format!(
                "shape {shape:?} of {descr} needs {want} data bytes, file has {}",
                data.len()
            )));
        }
    }
    Ok((descr, shape, data))
}

/// Reads an `<f4` array: `(shape, values)`.
pub fn read_f32(path: &Path) -> Result<(Vec<usize>, Vec<f32>), NpyError> {
    let (descr, shape, data) = read_npy(path)?;
    expect_descr(path, &descr, "<f4")?;
    let v = data
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect();
    Ok((shape, v))
}

/// Reads an `<f8` array: `(shape, values)`.
pub fn read_f64(path: &Path) -> Result<(Vec<usize>, Vec<f64>), NpyError> {
    let (descr, shape, data) = read_npy(path)?;
    expect_descr(path, &descr, "<f8")?;
    let v = data
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect();
    Ok((shape, v))
}

fn expect_descr(path: &Path, got: &str, want: &str) -> Result<(), NpyError> {
    if got == want {
        return Ok(());
    }
    Err(NpyError::Malformed {
        path: path.to_path_buf(),
        reason: format!("dtype is {got}, expected {want}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_padded_to_64_bytes_and_ends_with_a_newline() {
        for shape in [
            &[][..],
            &[5],
            &[2, 3],
            &[1000, 4096, 3],
            &[usize::MAX, 6, 6],
        ] {
            for dtype in [Dtype::F32, Dtype::F64] {
                let h = header(dtype, shape);
                assert_eq!(h.len() % 64, 0, "{shape:?}");
                assert_eq!(&h[..8], b"\x93NUMPY\x01\x00");
                assert_eq!(u16::from_le_bytes([h[8], h[9]]) as usize, h.len() - 10);
                assert_eq!(*h.last().unwrap(), b'\n');
            }
        }
        let h = header(Dtype::F32, &[2, 3]);
        let text = std::str::from_utf8(&h[10..]).unwrap();
        assert!(
            text.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }"),
            "{text}"
        );
        let one = header(Dtype::F64, &[7]);
        assert!(
            std::str::from_utf8(&one[10..])
                .unwrap()
                .contains("'shape': (7,)")
        );
        let scalar = header(Dtype::F64, &[]);
        assert!(
            std::str::from_utf8(&scalar[10..])
                .unwrap()
                .contains("'shape': ()")
        );
    }

    #[test]
    fn f32_and_f64_round_trip_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.npy");
        let data: Vec<f32> = vec![1.5, -0.0, f32::MIN_POSITIVE, 3.25e7, f32::NAN, 6.0];
        write_f32(&a, &[2, 3], &data).unwrap();
        let (shape, back) = read_f32(&a).unwrap();
        assert_eq!(shape, vec![2, 3]);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&data));
        let raw = std::fs::read(&a).unwrap();
        // The dict needs more than 54 bytes, so the header is 128 bytes, as numpy's own.
        assert_eq!(raw.len(), 128 + 6 * 4);
        assert_eq!(&raw[128..132], &1.5f32.to_le_bytes());

        let b = dir.path().join("b.npy");
        let data: Vec<f64> = (0..36).map(|i| i as f64 * 0.1 - 1e-300).collect();
        write_f64(&b, &[1, 6, 6], &data).unwrap();
        let (descr, shape, bytes) = read_npy(&b).unwrap();
        assert_eq!((descr.as_str(), shape.as_slice()), ("<f8", &[1, 6, 6][..]));
        assert_eq!(bytes.len(), 36 * 8);
        assert_eq!(read_f64(&b).unwrap().1, data);
        let msg = read_f32(&b).unwrap_err().to_string();
        assert!(
            msg.contains("b.npy") && msg.contains("dtype is <f8"),
            "{msg}"
        );
    }

    #[test]
    fn a_wrong_value_count_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("short.npy");
        let msg = write_f32(&p, &[2, 2], &[1.0; 3]).unwrap_err().to_string();
        assert!(
            msg.contains("short.npy") && msg.contains("4 values, got 3"),
            "{msg}"
        );
        let msg = write_f64(&p, &[2], &[1.0; 3]).unwrap_err().to_string();
        assert!(msg.contains("2 values, got 3"), "{msg}");
        let missing = dir.path().join("nope/x.npy");
        assert!(
            write_f32(&missing, &[1], &[0.0])
                .unwrap_err()
                .to_string()
                .contains("nope")
        );
        std::fs::write(&p, b"not numpy").unwrap();
        let msg = read_npy(&p).unwrap_err().to_string();
        assert!(msg.contains("short.npy") && msg.contains("magic"), "{msg}");
    }

    #[test]
    fn streaming_in_pieces_equals_one_write() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.npy"), dir.path().join("b.npy"));
        let data: Vec<f32> = (0..24).map(|i| i as f32).collect();
        write_f32(&a, &[2, 4, 3], &data).unwrap();
        let mut w = NpyWriter::create(&b, Dtype::F32, &[2, 4, 3]).unwrap();
        for chunk in data.chunks(5) {
            w.push_f32(chunk).unwrap();
        }
        w.finish().unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    }
}
