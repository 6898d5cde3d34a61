//! A single rigid transform as text: a 4×4 (or 3×4) row-major matrix, whitespace separated.

use std::path::Path;

use nalgebra::Matrix4;

use super::FormatError;
use crate::geometry::Se3;

/// Reads 16 numbers (4×4, last row `0 0 0 1`) or 12 numbers (3×4) in row-major order.
pub fn read_transform(path: &Path) -> Result<Se3, FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    parse_transform(path, &text)
}

/// Parses the text of [`read_transform`]; `path` only names the source in errors.
pub fn parse_transform(path: &Path, text: &str) -> Result<Se3, FormatError> {
    let mut values = Vec::with_capacity(16);
    for token in text.split_whitespace() {
        let v: f64 = token
            .parse()
            .map_err(|_| FormatError::malformed(path, format!("`{token}` is not a number")))?;
        values.push(v);
    }
    if values.len() == 12 {
        values.extend_from_slice(&[0.0, 0.0, 0.0, 1.0]);
    }
    if values.len() != 16 {
        return Err(FormatError::malformed(
            path,
            format!(
                "expected 16 (4×4) or 12 (3×4) numbers, found {}",
                values.len()
            ),
        ));
    }
    let m = Matrix4::from_row_slice(&values);
    Se3::from_matrix(&m).map_err(|e| FormatError::malformed(path, e.to_string()))
}

/// Writes a 4×4 row-major matrix, one row a line, with round-trip precision.
pub fn write_transform(path: &Path, transform: &Se3) -> Result<(), FormatError> {
    let m = transform.to_matrix();
    let mut text = String::new();
    for r in 0..4 {
        let row: Vec<String> = (0..4).map(|c| format!("{:e}", m[(r, c)])).collect();
        text.push_str(&row.join(" "));
        text.push('\n');
    }
    std::fs::write(path, text).map_err(|e| FormatError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Tangent;

    #[test]
    fn round_trips_and_rejects_bad_text() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.txt");
        let t = Se3::exp(&Tangent::new(1.0, -2.0, 0.5, 0.1, -0.2, 3.0));
        write_transform(&path, &t).unwrap();
        let back = read_transform(&path).unwrap();
        assert!((back.to_matrix() - t.to_matrix()).amax() < 1e-15);
        let p = Path::new("init.txt");
        assert!(parse_transform(p, "1 0 0 0 0 1 0 0 0 0 1 0").is_ok());
        let err = parse_transform(p, "1 0 0").unwrap_err().to_string();
        assert!(err.contains("init.txt") && err.contains("found 3"), "{err}");
        let err = parse_transform(p, "1 0 0 x 0 1 0 0 0 0 1 0")
            .unwrap_err()
            .to_string();
        assert!(err.contains("`x`"), "{err}");
        let err = parse_transform(p, "2 0 0 0 0 1 0 0 0 0 1 0")
            .unwrap_err()
            .to_string();
        assert!(err.contains("orthonormal"), "{err}");
    }
}
