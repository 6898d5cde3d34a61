//! Grouped bars: one bar per group per category (e.g. APE per 200-frame window for the fixed and
//! the predicted covariance, paper Tables II–III), y from 0. Category labels turn 45° or 90°
//! when they would collide, and thin out past what fits, so 60 categories stay readable.

use super::colour::series;
use super::frame::{self, Axis, LegendEntry, Rect, Swatch, count};
use super::scale::{self, Linear, finite_range};
use super::svg::{Anchor, HEIGHT, PathData, Text, WIDTH, text_width, truncate};

/// Longest category label drawn (characters); longer ones are cut with `…`.
pub const MAX_LABEL_CHARS: usize = 18;
/// Fraction of a category's slot its bars fill.
const GROUP_FILL: f64 = 0.8;
/// Category label size bounds.
const LABEL_MAX: f64 = 12.0;
const LABEL_MIN: f64 = 8.0;

/// What to draw: category labels and, per group, one value per category.
#[derive(Debug, Clone, Copy, Default)]
pub struct BarPlot<'a> {
    pub title: &'a str,
    /// The y-axis label, with units (e.g. `"APE [m]"`).
    pub y_label: &'a str,
    /// Category labels (e.g. `"0–199"` frame windows); missing ones are numbered from 1.
    pub categories: &'a [String],
    /// Groups: a name and one value per category (missing or non-finite values draw no bar).
    pub groups: &'a [(&'a str, &'a [f64])],
}

/// How the category labels are set.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LabelLayout {
    /// Rotation in degrees (0, -45 or -90).
    rotate: f64,
    size: f64,
    /// Draw every `every`-th label.
    every: usize,
    /// Space below the plot the labels need.
    height: f64,
}

/// Horizontal when the widest label fits its slot, else 45° when rotated labels do not
/// overlap, else vertical (smaller, and only every k-th label when even that is too dense).
fn label_layout(labels: &[String], slot: f64) -> LabelLayout {
    let widest = |size: f64| {
        labels
            .iter()
            .map(|l| text_width(l, size))
            .fold(0.0, f64::max)
    };
    if widest(LABEL_MAX) + 6.0 <= slot {
        return LabelLayout {
            rotate: 0.0,
            size: LABEL_MAX,
            every: 1,
            height: 24.0,
        };
    }
    let diagonal = slot * std::f64::consts::FRAC_1_SQRT_2;
    if diagonal >= LABEL_MAX * 1.2 {
        let h = widest(LABEL_MAX) * std::f64::consts::FRAC_1_SQRT_2 + LABEL_MAX + 10.0;
        return LabelLayout {
            rotate: -45.0,
            size: LABEL_MAX,
            every: 1,
            height: h,
        };
    }
    let size = (slot / 1.15).clamp(LABEL_MIN, LABEL_MAX);
    let every = (size * 1.15 / slot - 1e-9).ceil().max(1.0) as usize;
    LabelLayout {
        rotate: -90.0,
        size,
        every,
        height: widest(size) + 16.0,
    }
}

/// The plot as a standalone SVG document (800 × 600, viewBox-based).
pub fn grouped_bars(plot: &BarPlot<'_>) -> String {
    let n = plot
        .groups
        .iter()
        .map(|g| g.1.len())
        .max()
        .unwrap_or(0)
        .max(plot.categories.len());
    let labels: Vec<String> = (0..n)
        .map(|i| match plot.categories.get(i) {
            Some(c) => truncate(c, MAX_LABEL_CHARS),
            None => (i + 1).to_string(),
        })
        .collect();
    let all = || plot.groups.iter().flat_map(|g| g.1.iter().copied());
    let non_finite = all().filter(|v| !v.is_finite()).count();
    let missing: usize = plot.groups.iter().map(|g| n - g.1.len()).sum();
    let mut notes = Vec::new();
    if non_finite > 0 {
        notes.push(format!("{} skipped", count(non_finite, "non-finite value")));
    }
    if missing > 0 {
        notes.push(count(missing, "missing value"));
    }
    let entries: Vec<LegendEntry> = plot
        .groups
        .iter()
        .enumerate()
        .map(|(i, (name, _))| {
            let name = if name.is_empty() {
                format!("group {}", i + 1)
            } else {
                (*name).to_owned()
            };
            LegendEntry::new(&name, Swatch::Solid(series(i)))
        })
        .collect();
    let top = frame::top_margin(&entries, WIDTH - 80.0 - frame::RIGHT);
    let notes_h = frame::bottom_margin(!notes.is_empty()) - frame::BOTTOM;

    let mut svg = frame::page(plot.title);
    let Some((lo, hi)) = finite_range(all()) else {
        let rect = Rect {
            x0: 80.0,
            y0: top,
            x1: WIDTH - frame::RIGHT,
            y1: HEIGHT - frame::BOTTOM - notes_h,
        };
        frame::empty(&mut svg, rect, "", plot.y_label);
        frame::notes(&mut svg, &notes);
        return svg.finish();
    };

    let ((y0, y1), _, y_ticks) = scale::covering_with_headroom(lo.min(0.0), hi.max(0.0), 6);
    let left = frame::left_margin(&y_ticks);
    let slot = (WIDTH - frame::RIGHT - left) / n as f64;
    let layout = label_layout(&labels, slot);
    let bottom = (layout.height + 12.0).min(HEIGHT * 0.4) + notes_h;
    let rect = Rect {
        x0: left,
        y0: top,
        x1: WIDTH - frame::RIGHT,
        y1: HEIGHT - bottom,
    };
    let y = Axis {
        scale: Linear::new((y0, y1), (rect.y1, rect.y0)),
        ticks: y_ticks,
        label: plot.y_label,
    };

    frame::grid_y(&mut svg, rect, &y);
    let base = y.scale.map(0.0);
    let groups = plot.groups.len().max(1) as f64;
    let bar_w = slot * GROUP_FILL / groups;
    for (j, (_, values)) in plot.groups.iter().enumerate() {
        let mut d = PathData::default();
        for (i, &v) in values.iter().enumerate().filter(|(_, v)| v.is_finite()) {
            let x0 = rect.x0 + i as f64 * slot + slot * (1.0 - GROUP_FILL) / 2.0 + j as f64 * bar_w;
            let top = y.scale.map(v);
            d.move_to([x0, base]);
            d.line_to([x0, top]);
            d.line_to([x0 + bar_w, top]);
            d.line_to([x0 + bar_w, base]);
            d.close();
        }
        svg.path(&d, &format!("fill=\"{}\"", series(j)));
    }
    if y0 < 0.0 {
        svg.line([rect.x0, base], [rect.x1, base], &frame::axis_stroke());
    }
    frame::frame(&mut svg, rect);
    frame::y_axis(&mut svg, rect, &y);
    let stroke = frame::axis_stroke();
    for (i, label) in labels.iter().enumerate() {
        let cx = rect.x0 + (i as f64 + 0.5) * slot;
        svg.line([cx, rect.y1], [cx, rect.y1 + 4.0], &stroke);
        if i % layout.every != 0 {
            continue;
        }
        let t = if layout.rotate == 0.0 {
            Text::new([cx, rect.y1 + 18.0], layout.size, Anchor::Middle)
        } else {
            Text::new([cx, rect.y1 + 8.0], layout.size, Anchor::End).rotated(layout.rotate)
        };
        svg.text(t, layout.rotate != 0.0, label);
    }
    frame::legend(&mut svg, &entries, rect);
    frame::notes(&mut svg, &notes);
    svg.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn windows(n: usize) -> Vec<String> {
        (0..n)
            .map(|i| format!("{}–{}", i * 200, i * 200 + 199))
            .collect()
    }

    #[test]
    fn labels_rotate_as_categories_multiply() {
        let few = label_layout(&windows(4), 170.0);
        assert_eq!(few.rotate, 0.0);
        let some = label_layout(&windows(20), 34.0);
        assert_eq!(some.rotate, -45.0);
        let many = label_layout(&windows(60), 11.5);
        assert_eq!(many.rotate, -90.0);
        assert_eq!(many.every, 1);
        assert!(many.size >= LABEL_MIN && many.size * 1.15 <= 11.5 + 1e-9);
        let too_many = label_layout(&windows(200), 3.4);
        assert!(too_many.every >= 3 && too_many.size == LABEL_MIN);
    }
}
