//! Keeping big inputs small: path points merged into vertices a minimum distance apart (and a
//! bounded number of them), polylines without sub-pixel steps, and point clouds reduced to one
//! dot per occupied grid cell. All in user units, all deterministic.

use super::frame::Rect;
use super::svg::PathData;

/// Path vertices closer than this (user units) are merged.
pub const MIN_STEP: f64 = 0.8;
/// Most path vertices drawn, whatever the input length.
pub const MAX_VERTICES: usize = 20_000;
/// Map grid cell (user units); doubled until at most [`MAX_MAP_DOTS`] cells are occupied.
pub const MAP_CELL: f64 = 2.5;
/// Most map dots drawn.
pub const MAX_MAP_DOTS: usize = 25_000;

/// Both coordinates finite.
pub(crate) fn finite(p: &[f64; 2]) -> bool {
    p[0].is_finite() && p[1].is_finite()
}

/// A path vertex in user units with its colour position; `None` marks a gap.
pub(crate) type Vertex = Option<([f64; 2], Option<f64>)>;

/// Consecutive finite points merged into vertices at least [`MIN_STEP`] apart (and at most
/// about [`MAX_VERTICES`] of them); a vertex's colour position is the mean over its points.
/// Non-finite points become gaps. The last point of each run is always kept.
pub(crate) fn merge_vertices(
    path: &[[f64; 2]],
    t: &[Option<f64>],
    to_px: impl Fn(&[f64; 2]) -> [f64; 2],
) -> Vec<Vertex> {
    let stride = path.len().div_ceil(MAX_VERTICES).max(1);
    let mut out: Vec<Vertex> = Vec::new();
    // The open group: anchor position, point count, sum and count of colour positions.
    let mut group: Option<([f64; 2], usize, f64, usize)> = None;
    let close = |g: ([f64; 2], usize, f64, usize)| Some((g.0, (g.3 > 0).then(|| g.2 / g.3 as f64)));
    for (i, p) in path.iter().enumerate() {
        if !finite(p) {
            if let Some(g) = group.take() {
                out.push(close(g));
            }
            out.push(None);
            continue;
        }
        let px = to_px(p);
        let ti = t.get(i).copied().flatten();
        let last_in_run = path.get(i + 1).is_none_or(|q| !finite(q));
        match &mut group {
            Some(g) if (g.1 < stride || dist(g.0, px) < MIN_STEP) && !last_in_run => {
                g.1 += 1;
                if let Some(ti) = ti {
                    (g.2, g.3) = (g.2 + ti, g.3 + 1);
                }
            }
            _ => {
                if let Some(g) = group.take() {
                    out.push(close(g));
                }
                group = Some((px, 1, ti.unwrap_or(0.0), usize::from(ti.is_some())));
            }
        }
    }
    if let Some(g) = group {
        out.push(close(g));
    }
    out
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Polylines through the points, broken at `None`.
pub(crate) fn polylines(d: &mut PathData, points: impl Iterator<Item = Option<[f64; 2]>>) {
    let mut last: Option<[f64; 2]> = None;
    for p in points {
        match (p, last) {
            (None, _) => last = None,
            (Some(p), None) => {
                d.move_to(p);
                last = Some(p);
            }
            (Some(p), Some(l)) => {
                if dist(l, p) >= MIN_STEP {
                    d.line_to(p);
                    last = Some(p);
                }
            }
        }
    }
}

/// The centres of the occupied cells of a grid over `rect` (row-major, so deterministic) and the
/// cell size: [`MAP_CELL`], doubled until at most [`MAX_MAP_DOTS`] cells are occupied.
pub(crate) fn grid_cells(
    rect: Rect,
    points: impl Iterator<Item = [f64; 2]> + Clone,
) -> (f64, Vec<[f64; 2]>) {
    let mut cell = MAP_CELL;
    loop {
        let cols = (rect.width() / cell).ceil().max(1.0) as usize;
        let rows = (rect.height() / cell).ceil().max(1.0) as usize;
        let mut occupied = vec![false; cols * rows];
        for [px, py] in points.clone() {
            let c = (((px - rect.x0) / cell) as usize).min(cols - 1);
            let r = (((py - rect.y0) / cell) as usize).min(rows - 1);
            occupied[r * cols + c] = true;
        }
        if occupied.iter().filter(|&&o| o).count() > MAX_MAP_DOTS {
            cell *= 2.0;
            continue;
        }
        let centres = occupied
            .iter()
            .enumerate()
            .filter(|(_, o)| **o)
            .map(|(i, _)| {
                let (r, c) = (i / cols, i % cols);
                [
                    rect.x0 + (c as f64 + 0.5) * cell,
                    rect.y0 + (r as f64 + 0.5) * cell,
                ]
            })
            .collect();
        return (cell, centres);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merging_keeps_ends_and_bounds_the_vertex_count() {
        let path: Vec<[f64; 2]> = (0..100_000).map(|i| [f64::from(i) * 1e-3, 0.0]).collect();
        let t = vec![Some(0.5); path.len()];
        let v = merge_vertices(&path, &t, |p| [p[0] * 10.0, p[1]]);
        assert!(v.len() <= MAX_VERTICES + 1, "{}", v.len());
        assert!(v.len() > 100);
        let last = v.last().unwrap().unwrap();
        assert!((last.0[0] - 99_999.0 * 1e-2).abs() < 1e-9);
        assert_eq!(last.1, Some(0.5));
        // A gap splits the path.
        let gap = [[0.0, 0.0], [f64::NAN, 0.0], [10.0, 0.0]];
        let v = merge_vertices(&gap, &[None; 3], |p| *p);
        assert_eq!(v.len(), 3);
        assert!(v[1].is_none());
    }

    #[test]
    fn polylines_drop_sub_step_moves_and_break_at_gaps() {
        let mut d = PathData::default();
        let pts = [
            Some([0.0, 0.0]),
            Some([0.1, 0.0]),
            Some([5.0, 0.0]),
            None,
            Some([9.0, 9.0]),
        ];
        polylines(&mut d, pts.into_iter());
        assert_eq!(d.as_str(), "M0 0L5 0M9 9");
    }

    #[test]
    fn grid_cells_dedup_and_stay_bounded() {
        let rect = Rect {
            x0: 0.0,
            y0: 0.0,
            x1: 100.0,
            y1: 100.0,
        };
        let same = std::iter::repeat_n([10.0, 10.0], 1000);
        let (cell, dots) = grid_cells(rect, same);
        assert_eq!((cell, dots.len()), (MAP_CELL, 1));
        assert_eq!(dots[0], [11.25, 11.25]);
        let big = Rect {
            x0: 0.0,
            y0: 0.0,
            x1: 1000.0,
            y1: 1000.0,
        };
        let everywhere =
            (0..400_000).map(|i| [f64::from(i % 632) * 1.58, f64::from(i / 632) * 1.58]);
        let (cell, dots) = grid_cells(big, everywhere);
        assert!(
            cell > MAP_CELL && dots.len() <= MAX_MAP_DOTS,
            "{cell} {}",
            dots.len()
        );
    }
}
