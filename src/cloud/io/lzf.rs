//! LZF decompression (Marc Lehmann's liblzf format, which PCL's `DATA binary_compressed` uses).
//!
//! The stream is a sequence of chunks, each opened by a control byte `c`:
//! - `c < 32`: a literal run, the next `c + 1` bytes copied as they are;
//! - otherwise a back reference: length `(c >> 5) + 2` (when `c >> 5` is 7, the next byte adds to
//!   it), distance `((c & 31) << 8) + next byte + 1` back from the end of the output; the copy
//!   may overlap what it writes (a run of one byte repeated).

/// Decompresses `input`, which must expand to exactly `expected` bytes.
pub fn decompress(input: &[u8], expected: usize) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(expected);
    let mut ip = 0;
    let cut = |at: usize| format!("the compressed data ends inside the chunk at byte {at}");
    while ip < input.len() {
        let start = ip;
        let ctrl = input[ip] as usize;
        ip += 1;
        if ctrl < 32 {
            let run = ctrl + 1;
            let literal = input.get(ip..ip + run).ok_or_else(|| cut(start))?;
            if out.len() + run > expected {
                return Err(too_long(expected));
            }
            out.extend_from_slice(literal);
            ip += run;
            continue;
        }
        let mut len = ctrl >> 5;
        if len == 7 {
            len += *input.get(ip).ok_or_else(|| cut(start))? as usize;
            ip += 1;
        }
        len += 2;
        let low = *input.get(ip).ok_or_else(|| cut(start))? as usize;
        ip += 1;
        let distance = ((ctrl & 31) << 8) + low + 1;
        if distance > out.len() {
            return Err(format!(
                "a back reference at byte {start} reaches {distance} bytes back, but only {} \
                 bytes are decompressed so far (corrupt data)",
                out.len()
            ));
        }
        if out.len() + len > expected {
            return Err(too_long(expected));
        }
        let from = out.len() - distance;
        for k in 0..len {
            out.push(out[from + k]);
        }
    }
    if out.len() != expected {
        return Err(format!(
            "the data decompresses to {} bytes, the header of the compressed block says {expected}",
            out.len()
        ));
    }
    Ok(out)
}

fn too_long(expected: usize) -> String {
    format!("the data decompresses to more than the {expected} bytes its block header says")
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A small LZF compressor for tests: greedy longest matches within the format's 8 KiB window
    /// (quadratic, fine for test sizes). Independent of [`decompress`], so a round trip checks it.
    pub(crate) fn compress(input: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        let mut literal: Vec<u8> = Vec::new();
        let flush = |out: &mut Vec<u8>, literal: &mut Vec<u8>| {
            for chunk in literal.chunks(32) {
                out.push(chunk.len() as u8 - 1);
                out.extend_from_slice(chunk);
            }
            literal.clear();
        };
        let mut i = 0;
        while i < input.len() {
            let (mut best_len, mut best_dist) = (0, 0);
            for dist in 1..=i.min(8192) {
                let from = i - dist;
                let mut len = 0;
                while len < 264 && i + len < input.len() && input[from + len] == input[i + len] {
                    len += 1;
                }
                if len > best_len {
                    (best_len, best_dist) = (len, dist);
                }
            }
            if best_len >= 3 {
                flush(&mut out, &mut literal);
                let (len, off) = (best_len - 2, best_dist - 1);
                if len < 7 {
                    out.push(((len << 5) | (off >> 8)) as u8);
                } else {
                    out.push(((7 << 5) | (off >> 8)) as u8);
                    out.push((len - 7) as u8);
                }
                out.push((off & 255) as u8);
                i += best_len;
            } else {
                literal.push(input[i]);
                i += 1;
            }
        }
        flush(&mut out, &mut literal);
        out
    }

    #[test]
    fn a_hand_encoded_stream_decodes() {
        // 'a' as a literal, 9 bytes from 1 back (overlapping: a run), the literal "bc", then 3
        // bytes from 3 back (the "abc" just written).
        let stream = [0x00, b'a', 0xE0, 0x00, 0x00, 0x01, b'b', b'c', 0x20, 0x02];
        let out = decompress(&stream, 15).unwrap();
        assert_eq!(out, b"aaaaaaaaaabcabc");
    }

    #[test]
    fn round_trips_and_compresses_repetitive_records() {
        let mut data = Vec::new();
        for i in 0..2000u32 {
            data.extend_from_slice(&(i as f32 * 0.01).to_le_bytes());
            data.extend_from_slice(&[0, 0, 128, 63]);
        }
        let packed = compress(&data);
        assert!(
            packed.len() < data.len() * 3 / 4,
            "{} of {}",
            packed.len(),
            data.len()
        );
        assert_eq!(decompress(&packed, data.len()).unwrap(), data);
    }

    #[test]
    fn corrupt_streams_are_errors_not_panics() {
        assert!(
            decompress(&[0x05, 1, 2], 6)
                .unwrap_err()
                .contains("ends inside")
        );
        assert!(
            decompress(&[0x20, 0x00], 3)
                .unwrap_err()
                .contains("reaches 1 bytes back")
        );
        assert!(decompress(&[0x00, 1], 2).unwrap_err().contains("says 2"));
        assert!(
            decompress(&[0x01, 1, 2], 1)
                .unwrap_err()
                .contains("more than")
        );
        assert!(decompress(&[0xE0], 9).unwrap_err().contains("ends inside"));
        let packed = compress(&[7; 100]);
        assert!(decompress(&packed, 50).is_err());
        assert_eq!(decompress(&[], 0).unwrap(), Vec::<u8>::new());
    }
}
