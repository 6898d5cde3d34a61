//! A minimal RGB8 raster for the preview: filled polygons and circles, lines, dots, a few
//! glyphs, PNG-ready bytes; and the convex hull used for tilted footprints.

/// An RGB colour.
pub(crate) type Rgb = [u8; 3];

/// An RGB8 raster.
pub(crate) struct Image {
    pub(crate) width: u32,
    pub(crate) height: u32,
    pub(crate) data: Vec<u8>,
}

impl Image {
    pub(crate) fn new(width: u32, height: u32, color: Rgb) -> Image {
        let data = color
            .iter()
            .copied()
            .cycle()
            .take(3 * width as usize * height as usize)
            .collect();
        Image {
            width,
            height,
            data,
        }
    }

    pub(crate) fn set(&mut self, col: i64, row: i64, color: Rgb) {
        if col < 0 || row < 0 || col >= self.width as i64 || row >= self.height as i64 {
            return;
        }
        let i = 3 * (row as usize * self.width as usize + col as usize);
        self.data[i..i + 3].copy_from_slice(&color);
    }

    #[cfg(test)]
    pub(crate) fn get(&self, col: u32, row: u32) -> Rgb {
        let i = 3 * (row as usize * self.width as usize + col as usize);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Pixel range `[lo, hi)` covering `[a, b]` in one axis, clipped to `0..n`.
    pub(crate) fn span(a: f64, b: f64, n: u32) -> (i64, i64) {
        let lo = a.floor().max(0.0).min(n as f64) as i64;
        let hi = (b.ceil().max(0.0).min(n as f64)) as i64;
        (lo, hi)
    }

    /// Fills the convex polygon `poly` (pixel coordinates, either orientation): every pixel whose
    /// centre is inside; a polygon smaller than a pixel still marks the pixel of its centroid.
    pub(crate) fn fill_convex(&mut self, poly: &[[f64; 2]], color: Rgb) {
        if poly.len() < 3 || poly.iter().flatten().any(|v| !v.is_finite()) {
            return;
        }
        let area2: f64 = (0..poly.len())
            .map(|i| {
                let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
                a[0] * b[1] - b[0] * a[1]
            })
            .sum();
        let sign = if area2 < 0.0 { -1.0 } else { 1.0 };
        let (xs, ys) = (poly.iter().map(|p| p[0]), poly.iter().map(|p| p[1]));
        let (x0, x1) = (
            xs.clone().fold(f64::MAX, f64::min),
            xs.fold(f64::MIN, f64::max),
        );
        let (y0, y1) = (
            ys.clone().fold(f64::MAX, f64::min),
            ys.fold(f64::MIN, f64::max),
        );
        let (c0, c1) = Self::span(x0, x1, self.width);
        let (r0, r1) = Self::span(y0, y1, self.height);
        let mut any = false;
        for row in r0..r1 {
            for col in c0..c1 {
                let p = [col as f64 + 0.5, row as f64 + 0.5];
                let inside = (0..poly.len()).all(|i| {
                    let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
                    sign * ((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])) >= 0.0
                });
                if inside {
                    self.set(col, row, color);
                    any = true;
                }
            }
        }
        if !any {
            let n = poly.len() as f64;
            let cx = poly.iter().map(|p| p[0]).sum::<f64>() / n;
            let cy = poly.iter().map(|p| p[1]).sum::<f64>() / n;
            self.set(cx.floor() as i64, cy.floor() as i64, color);
        }
    }

    /// Fills the disc of radius `r` around `c` (pixel coordinates); at least its centre pixel.
    pub(crate) fn fill_circle(&mut self, c: [f64; 2], r: f64, color: Rgb) {
        if !(c[0].is_finite() && c[1].is_finite() && r.is_finite()) {
            return;
        }
        let (c0, c1) = Self::span(c[0] - r, c[0] + r, self.width);
        let (r0, r1) = Self::span(c[1] - r, c[1] + r, self.height);
        for row in r0..r1 {
            for col in c0..c1 {
                let (dx, dy) = (col as f64 + 0.5 - c[0], row as f64 + 0.5 - c[1]);
                if dx * dx + dy * dy <= r * r {
                    self.set(col, row, color);
                }
            }
        }
        self.set(c[0].floor() as i64, c[1].floor() as i64, color);
    }

    /// A line from `a` to `b` of about `width` pixels, stamped as squares along it.
    pub(crate) fn line(&mut self, a: [f64; 2], b: [f64; 2], width: i64, color: Rgb) {
        let outside =
            |lo: f64, hi: f64, n: u32| hi < -(width as f64) || lo > n as f64 + width as f64;
        if outside(a[0].min(b[0]), a[0].max(b[0]), self.width)
            || outside(a[1].min(b[1]), a[1].max(b[1]), self.height)
        {
            return;
        }
        let steps = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as i64).clamp(1, 100_000);
        for i in 0..=steps {
            let t = i as f64 / steps as f64;
            let (x, y) = (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]));
            self.square(x.floor() as i64, y.floor() as i64, width, color);
        }
    }

    /// A `size`×`size` block whose top-left-of-centre pixel is (col, row).
    pub(crate) fn square(&mut self, col: i64, row: i64, size: i64, color: Rgb) {
        let lo = -(size - 1) / 2;
        for dr in lo..lo + size {
            for dc in lo..lo + size {
                self.set(col + dc, row + dr, color);
            }
        }
    }

    /// `text` in a 5-row pixel font scaled by `k`, top-left at (col, row). Knows "0-9", " ", "m".
    pub(crate) fn text(&mut self, col: i64, row: i64, k: i64, text: &str, color: Rgb) {
        let mut x = col;
        for ch in text.chars() {
            // (width, rows with the leftmost column in the highest of `width` bits)
            let (width, glyph): (i64, [u8; 5]) = match ch {
                '0' => (3, [0b111, 0b101, 0b101, 0b101, 0b111]),
                '1' => (3, [0b010, 0b110, 0b010, 0b010, 0b111]),
                '2' => (3, [0b111, 0b001, 0b111, 0b100, 0b111]),
                '3' => (3, [0b111, 0b001, 0b111, 0b001, 0b111]),
                '4' => (3, [0b101, 0b101, 0b111, 0b001, 0b001]),
                '5' => (3, [0b111, 0b100, 0b111, 0b001, 0b111]),
                '6' => (3, [0b111, 0b100, 0b111, 0b101, 0b111]),
                '7' => (3, [0b111, 0b001, 0b010, 0b010, 0b010]),
                '8' => (3, [0b111, 0b101, 0b111, 0b101, 0b111]),
                '9' => (3, [0b111, 0b101, 0b111, 0b001, 0b111]),
                'm' => (5, [0b00000, 0b11010, 0b10101, 0b10101, 0b10101]),
                _ => (2, [0; 5]),
            };
            for (r, bits) in glyph.iter().enumerate() {
                for c in 0..width {
                    if bits & (1 << (width - 1 - c)) != 0 {
                        for dy in 0..k {
                            for dx in 0..k {
                                self.set(x + c * k + dx, row + r as i64 * k + dy, color);
                            }
                        }
                    }
                }
            }
            x += (width + 1) * k;
        }
    }
}

/// Convex hull (Andrew's monotone chain), counter-clockwise in the plane of the points.
pub(crate) fn convex_hull(mut points: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    points.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    points.dedup();
    if points.len() < 3 {
        return points;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * points.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(points.iter())
        } else {
            Box::new(points.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}
