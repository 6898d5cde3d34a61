//! Planar polylines (x, y in the world frame): the ego path, lanes, kerbs and rails are built
//! from them.

use rand::RngExt;
use rand::rngs::Xoshiro256PlusPlus;

/// A point or direction in the ground plane.
pub(super) type P2 = [f64; 2];

pub(super) fn add(a: P2, b: P2) -> P2 {
    [a[0] + b[0], a[1] + b[1]]
}

pub(super) fn sub(a: P2, b: P2) -> P2 {
    [a[0] - b[0], a[1] - b[1]]
}

pub(super) fn scale(a: P2, k: f64) -> P2 {
    [a[0] * k, a[1] * k]
}

/// `a + d·k`.
pub(super) fn along(a: P2, d: P2, k: f64) -> P2 {
    add(a, scale(d, k))
}

pub(super) fn norm(a: P2) -> f64 {
    a[0].hypot(a[1])
}

pub(super) fn unit(a: P2) -> P2 {
    scale(a, 1.0 / norm(a))
}

/// `d` turned 90° to the left.
pub(super) fn left(d: P2) -> P2 {
    [-d[1], d[0]]
}

/// `d` turned 90° to the right.
pub(super) fn right(d: P2) -> P2 {
    [d[1], -d[0]]
}

/// A polyline with its cumulative arc length.
#[derive(Debug, Clone)]
pub(super) struct Polyline {
    pub points: Vec<P2>,
    cumulative: Vec<f64>,
}

impl Polyline {
    pub fn new(points: Vec<P2>) -> Self {
        assert!(points.len() >= 2, "a polyline needs two points");
        let mut cumulative = Vec::with_capacity(points.len());
        let mut s = 0.0;
        cumulative.push(0.0);
        for w in points.windows(2) {
            s += norm(sub(w[1], w[0]));
            cumulative.push(s);
        }
        Self { points, cumulative }
    }

    pub fn length(&self) -> f64 {
        *self.cumulative.last().expect("two points")
    }

    /// The point at arc length `s` (clamped to the polyline).
    pub fn at(&self, s: f64) -> P2 {
        let s = s.clamp(0.0, self.length());
        let i = self
            .cumulative
            .partition_point(|&c| c <= s)
            .clamp(1, self.points.len() - 1);
        let (a, b) = (self.points[i - 1], self.points[i]);
        let len = self.cumulative[i] - self.cumulative[i - 1];
        if len <= 0.0 {
            return a;
        }
        let u = (s - self.cumulative[i - 1]) / len;
        [a[0] + (b[0] - a[0]) * u, a[1] + (b[1] - a[1]) * u]
    }

    /// Unit direction at `s`: the chord from `s − 5` to `s + 5` m.
    pub fn direction(&self, s: f64) -> P2 {
        let (a, b) = (self.at(s - 5.0), self.at(s + 5.0));
        if norm(sub(b, a)) > 1e-9 {
            unit(sub(b, a))
        } else {
            unit(sub(self.points[1], self.points[0]))
        }
    }

    /// (arc length, distance) of the point of the polyline nearest to `p`.
    pub fn project(&self, p: P2) -> (f64, f64) {
        let mut best = (0.0, f64::INFINITY);
        for (i, w) in self.points.windows(2).enumerate() {
            let d = sub(w[1], w[0]);
            let len2 = d[0] * d[0] + d[1] * d[1];
            let q = sub(p, w[0]);
            let u = if len2 > 0.0 {
                ((q[0] * d[0] + q[1] * d[1]) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let dist = norm(sub(q, scale(d, u)));
            if dist < best.1 {
                best = (self.cumulative[i] + u * len2.sqrt(), dist);
            }
        }
        best
    }

    /// Distance from `p` to the polyline.
    pub fn distance(&self, p: P2) -> f64 {
        self.project(p).1
    }

    /// Points every `step` m of arc length, plus the last point.
    pub fn resampled(&self, step: f64) -> Vec<P2> {
        let n = (self.length() / step).ceil().max(1.0) as usize;
        let step = self.length() / n as f64;
        (0..=n).map(|k| self.at(k as f64 * step)).collect()
    }

    /// The polyline moved `d` m to its left (negative: right), point by point.
    pub fn offset(&self, d: f64) -> Polyline {
        let n = self.points.len();
        let points = (0..n)
            .map(|i| {
                let (a, b) = (
                    self.points[i.saturating_sub(1)],
                    self.points[(i + 1).min(n - 1)],
                );
                along(self.points[i], left(unit(sub(b, a))), d)
            })
            .collect();
        Polyline::new(points)
    }

    /// The same points in the opposite order (a lane in the other direction).
    pub fn reversed(&self) -> Polyline {
        Polyline::new(self.points.iter().rev().copied().collect())
    }

    pub fn translated(&self, t: P2) -> Polyline {
        Polyline::new(self.points.iter().map(|&p| add(p, t)).collect())
    }
}

/// A path through `corners` with each interior corner rounded by a circular arc of `radius`
/// (sampled every ≤ `step` m). The straight legs must be longer than the arcs' tangent lengths.
pub(super) fn fillet(corners: &[P2], radius: f64, step: f64) -> Vec<P2> {
    let mut out = vec![corners[0]];
    for i in 1..corners.len() - 1 {
        let d1 = unit(sub(corners[i], corners[i - 1]));
        let d2 = unit(sub(corners[i + 1], corners[i]));
        let cross = d1[0] * d2[1] - d1[1] * d2[0];
        let angle = cross.atan2(d1[0] * d2[0] + d1[1] * d2[1]);
        if angle.abs() < 1e-6 {
            out.push(corners[i]);
            continue;
        }
        let tangent = radius * (0.5 * angle.abs()).tan();
        let start = along(corners[i], d1, -tangent);
        let centre = along(start, left(d1), radius * angle.signum());
        let a0 = (start[1] - centre[1]).atan2(start[0] - centre[0]);
        let n = ((radius * angle.abs() / step).ceil() as usize).max(2);
        for k in 0..=n {
            let a = a0 + angle * k as f64 / n as f64;
            out.push([centre[0] + radius * a.cos(), centre[1] + radius * a.sin()]);
        }
    }
    out.push(*corners.last().expect("two corners"));
    out
}

/// A gently curving line along +x from (0, 0) to x ≈ `length`, sampled every `step` m: straight
/// stretches alternating with smooth lateral shifts `y += dy·(1 − cos πu)/2` over a length `L`,
/// `|dy|` in `shift`, `L` in `shift_length` — so the curvature stays below `π²|dy|/(2L²)`. It
/// starts and ends with straight stretches of `lead` m heading +x and stays within ±`max_y`.
pub(super) fn wavy(
    rng: &mut Xoshiro256PlusPlus,
    length: f64,
    lead: f64,
    shift: (f64, f64),
    shift_length: (f64, f64),
    max_y: f64,
    step: f64,
) -> Vec<P2> {
    // (x where the shift starts, its length, dy)
    let mut shifts = Vec::new();
    let mut x = lead;
    let mut y = 0.0;
    loop {
        let len = rng.random_range(shift_length.0..shift_length.1);
        if x + len + lead > length {
            break;
        }
        let mut dy: f64 = rng.random_range(shift.0..shift.1);
        if rng.random_bool(0.5) {
            dy = -dy;
        }
        if (y + dy).abs() > max_y {
            dy = -dy;
        }
        shifts.push((x, len, dy));
        y += dy;
        x += len + rng.random_range(0.5 * lead..2.0 * lead);
    }
    let y_at = |x: f64| -> f64 {
        let mut y = 0.0;
        for &(x0, len, dy) in &shifts {
            let u = ((x - x0) / len).clamp(0.0, 1.0);
            y += dy * 0.5 * (1.0 - (std::f64::consts::PI * u).cos());
        }
        y
    };
    let n = (length / step).ceil() as usize;
    (0..=n)
        .map(|k| {
            let x = length * k as f64 / n as f64;
            [x, y_at(x)]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fillet_rounds_a_right_angle() {
        let path = fillet(&[[0.0, 0.0], [50.0, 0.0], [50.0, -50.0]], 10.0, 1.0);
        let line = Polyline::new(path);
        // Quarter circle instead of the corner: 100 − 2·10 + π·10/2.
        let expected = 80.0 + std::f64::consts::FRAC_PI_2 * 10.0;
        assert!((line.length() - expected).abs() < 0.05, "{}", line.length());
        assert!(line.distance([50.0, 0.0]) > 4.0);
    }

    #[test]
    fn offset_and_projection() {
        let line = Polyline::new(vec![[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]);
        let off = line.offset(-1.75);
        assert_eq!(off.points[1], [10.0, -1.75]);
        assert_eq!(line.project([12.0, 3.0]), (12.0, 3.0));
        assert_eq!(line.at(25.0), [20.0, 0.0]);
        assert_eq!(line.resampled(4.0).len(), 6);
    }
}
