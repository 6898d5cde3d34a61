//! A reader of OMG CDR (XCDR1), the serialization ROS 2 bags store messages in.
//!
//! A message starts with a 4-byte encapsulation header: `00 00` is CDR big-endian, `00 01` CDR
//! little-endian, then two option bytes. Every primitive is aligned to its own size (1, 2, 4 or
//! 8 bytes), counted from the end of the header. A string is a `u32` length that counts its
//! terminating NUL, then the bytes and the NUL; a sequence is a `u32` element count, then the
//! elements; fixed-size arrays have no count.

/// Why bytes are not the CDR this reader expects.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    #[error("message is {len} bytes, shorter than the 4-byte CDR encapsulation header")]
    NoHeader { len: usize },
    #[error(
        "encapsulation {0:#04x} {1:#04x} is not plain CDR (00 00 big-endian or 00 01 little-endian)"
    )]
    Encapsulation(u8, u8),
    #[error("truncated: {what} needs {need} bytes at offset {at}, the message has {len}")]
    Truncated {
        what: &'static str,
        at: usize,
        need: usize,
        len: usize,
    },
    #[error("string at offset {at} is not NUL-terminated UTF-8")]
    BadString { at: usize },
}

/// Reads primitives in order from one CDR message.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    /// The bytes after the encapsulation header; alignment is relative to their start.
    body: &'a [u8],
    pos: usize,
    big_endian: bool,
}

macro_rules! primitive {
    ($name:ident, $t:ty) => {
        #[doc = concat!("Reads an aligned `", stringify!($t), "`.")]
        pub fn $name(&mut self) -> Result<$t, CdrError> {
            const N: usize = std::mem::size_of::<$t>();
            self.align(N);
            let b: [u8; N] = self
                .take(N, stringify!($t))?
                .try_into()
                .expect("took N bytes");
            Ok(if self.big_endian {
                <$t>::from_be_bytes(b)
            } else {
                <$t>::from_le_bytes(b)
            })
        }
    };
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header of `message` and positions the reader after it.
    pub fn new(message: &'a [u8]) -> Result<Self, CdrError> {
        let [a, b, _, _, ..] = *message else {
            return Err(CdrError::NoHeader { len: message.len() });
        };
        let big_endian = match (a, b) {
            (0, 0) => true,
            (0, 1) => false,
            _ => return Err(CdrError::Encapsulation(a, b)),
        };
        Ok(Self {
            body: &message[4..],
            pos: 0,
            big_endian,
        })
    }

    /// Whether the message is big-endian (encapsulation `00 00`).
    pub fn is_big_endian(&self) -> bool {
        self.big_endian
    }

    /// Offset from the end of the header.
    pub fn position(&self) -> usize {
        self.pos
    }

    /// Bytes left after the current position.
    pub fn remaining(&self) -> usize {
        self.body.len().saturating_sub(self.pos)
    }

    /// Skips padding up to the next multiple of `n`. Padding past the end is not an error by
    /// itself; the read that needs the bytes reports it.
    fn align(&mut self, n: usize) {
        self.pos = self.pos.next_multiple_of(n);
    }

    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], CdrError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.body.len());
        let Some(end) = end else {
            return Err(CdrError::Truncated {
                what,
                at: self.pos,
                need: n,
                len: self.body.len(),
            });
        };
        let bytes = &self.body[self.pos..end];
        self.pos = end;
        Ok(bytes)
    }

    /// Reads one byte.
    pub fn u8(&mut self) -> Result<u8, CdrError> {
        Ok(self.take(1, "u8")?[0])
    }

    /// Reads a `bool` (one byte, nonzero is true).
    pub fn bool(&mut self) -> Result<bool, CdrError> {
        Ok(self.take(1, "bool")?[0] != 0)
    }

    primitive!(u16, u16);
    primitive!(u32, u32);
    primitive!(i32, i32);
    primitive!(u64, u64);
    primitive!(i64, i64);
    primitive!(f32, f32);
    primitive!(f64, f64);

    /// Reads a sequence length, checking that `count` elements of at least `min_element_bytes`
    /// each can still follow (so a corrupt count cannot ask for gigabytes).
    pub fn sequence_len(&mut self, min_element_bytes: usize) -> Result<usize, CdrError> {
        let at = self.pos;
        let count = self.u32()? as usize;
        let need = count.saturating_mul(min_element_bytes);
        if need > self.remaining() {
            return Err(CdrError::Truncated {
                what: "sequence",
                at,
                need,
                len: self.body.len(),
            });
        }
        Ok(count)
    }

    /// Reads a string: `u32` length including the NUL, the bytes, the NUL.
    pub fn string(&mut self) -> Result<String, CdrError> {
        let len = self.u32()? as usize;
        let at = self.pos;
        if len == 0 {
            return Ok(String::new());
        }
        let bytes = self.take(len, "string")?;
        match bytes.split_last() {
            Some((0, text)) => std::str::from_utf8(text)
                .map(str::to_owned)
                .map_err(|_| CdrError::BadString { at }),
            _ => Err(CdrError::BadString { at }),
        }
    }

    /// Reads a `uint8[]` sequence, borrowed from the message.
    pub fn byte_sequence(&mut self) -> Result<&'a [u8], CdrError> {
        let len = self.u32()? as usize;
        self.take(len, "byte sequence")
    }

    /// Reads `N` aligned `f64` (a fixed-size array).
    pub fn f64_array<const N: usize>(&mut self) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64()?;
        }
        Ok(out)
    }
}

/// A little CDR writer for tests: aligned primitives relative to the end of the header.
#[cfg(test)]
pub(crate) struct CdrWriter {
    pub bytes: Vec<u8>,
    big: bool,
}

#[cfg(test)]
impl CdrWriter {
    pub fn new(big: bool) -> Self {
        Self {
            bytes: vec![0, u8::from(!big), 0, 0],
            big,
        }
    }
    fn align(&mut self, n: usize) {
        while !(self.bytes.len() - 4).is_multiple_of(n) {
            self.bytes.push(0xAA); // padding is never read
        }
    }
    fn put(&mut self, le: &[u8], be: &[u8]) {
        self.align(le.len());
        self.bytes.extend_from_slice(if self.big { be } else { le });
    }
    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.bytes.push(v);
        self
    }
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.put(&v.to_le_bytes(), &v.to_be_bytes());
        self
    }
    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.put(&v.to_le_bytes(), &v.to_be_bytes());
        self
    }
    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.put(&v.to_le_bytes(), &v.to_be_bytes());
        self
    }
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.u32(s.len() as u32 + 1);
        self.bytes.extend_from_slice(s.as_bytes());
        self.bytes.push(0);
        self
    }
    pub fn bytes(&mut self, b: &[u8]) -> &mut Self {
        self.u32(b.len() as u32);
        self.bytes.extend_from_slice(b);
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    type Writer = CdrWriter;

    #[test]
    fn reads_aligned_primitives_strings_and_sequences_in_both_endiannesses() {
        for big in [false, true] {
            let mut w = Writer::new(big);
            w.bytes.push(7); // u8 at 0
            w.f64(-1.25); // padded to 8
            w.string("lidar"); // u32 at 16, 6 bytes
            w.u32(3); // sequence of 3 f64, count at 28
            for v in [1.0, 2.0, 3.0] {
                w.f64(v); // first one padded to 32
            }
            w.bytes(&[9, 8]);
            let mut r = CdrReader::new(&w.bytes).unwrap();
            assert_eq!(r.is_big_endian(), big);
            assert_eq!(r.u8().unwrap(), 7);
            assert_eq!(r.f64().unwrap(), -1.25);
            assert_eq!(r.position(), 16);
            assert_eq!(r.string().unwrap(), "lidar");
            let n = r.sequence_len(8).unwrap();
            assert_eq!(n, 3);
            let v: Vec<f64> = (0..n).map(|_| r.f64().unwrap()).collect();
            assert_eq!(v, [1.0, 2.0, 3.0]);
            assert_eq!(r.byte_sequence().unwrap(), &[9, 8]);
            assert_eq!(r.remaining(), 0);
        }
    }

    #[test]
    fn alignment_is_relative_to_the_end_of_the_header() {
        // u32 1 then f64 at body offset 8 (absolute 12): a reader aligning on absolute offsets
        // would read the padding.
        let mut w = Writer::new(false);
        w.u32(1);
        w.f64(0.5);
        assert_eq!(w.bytes.len(), 4 + 16);
        let mut r = CdrReader::new(&w.bytes).unwrap();
        r.u32().unwrap();
        assert_eq!(r.f64().unwrap(), 0.5);
    }

    #[test]
    fn empty_strings_with_and_without_the_nul() {
        let mut w = Writer::new(false);
        w.string("");
        w.u32(0);
        let mut r = CdrReader::new(&w.bytes).unwrap();
        assert_eq!(r.string().unwrap(), "");
        assert_eq!(r.string().unwrap(), "");
    }

    #[test]
    fn bad_input_is_an_error_naming_what_is_wrong() {
        assert_eq!(
            CdrReader::new(&[0, 1]).unwrap_err(),
            CdrError::NoHeader { len: 2 }
        );
        let e = CdrReader::new(&[0, 3, 0, 0]).unwrap_err();
        assert!(e.to_string().contains("0x03"), "{e}");
        let mut w = Writer::new(false);
        w.f64(1.0);
        let mut r = CdrReader::new(&w.bytes[..10]).unwrap();
        let e = r.f64().unwrap_err();
        assert!(
            e.to_string().contains("f64 needs 8 bytes at offset 0"),
            "{e}"
        );
        // A count larger than what is left.
        let mut w = Writer::new(true);
        w.u32(1_000_000);
        let mut r = CdrReader::new(&w.bytes).unwrap();
        assert!(matches!(
            r.sequence_len(4),
            Err(CdrError::Truncated {
                what: "sequence",
                ..
            })
        ));
        // A string without its NUL, and one longer than the message.
        let mut w = Writer::new(false);
        w.u32(2);
        w.bytes.extend_from_slice(b"ab");
        assert_eq!(
            CdrReader::new(&w.bytes).unwrap().string().unwrap_err(),
            CdrError::BadString { at: 4 }
        );
        let mut w = Writer::new(false);
        w.u32(50);
        assert!(matches!(
            CdrReader::new(&w.bytes).unwrap().string(),
            Err(CdrError::Truncated { what: "string", .. })
        ));
    }
}
