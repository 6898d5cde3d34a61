//! A top-down trajectory coloured by a per-pose value (the paper's Fig. 3: each pose coloured by
//! tr(Σ_xy) = σ_x² + σ_y²), over the map's points, with the reference path dashed.
//!
//! Equal aspect: one metre is the same length in x and y. The view is the bounding box of the
//! finite path and reference points (the map's only when there is neither), padded, then widened
//! along one axis so the plot area is filled; map points outside it are left out — a 29 m path is
//! not a stub in a 250 m map. The reference is drawn over the estimate, dashed, so it shows where
//! the two coincide. Size stays bounded (see `decimate`): the path is merged to vertices a pixel or
//! so apart and drawn as one `<path>` per colour bin; the map is reduced to one dot per occupied
//! grid cell.

use super::colour::{Rgb, series, viridis};
use super::decimate::{finite, grid_cells, merge_vertices, polylines};
use super::frame::{self, Axis, LegendEntry, Rect, Swatch, count};
use super::scale::{self, Linear, finite_range, nice_step, pad_range};
use super::svg::{HEIGHT, Num, PathData, Svg, WIDTH};

/// Colour bins: the path is one `<path>` element per bin.
pub const COLOUR_BINS: usize = 32;

const GREY_VALUE: Rgb = Rgb([0x9a, 0x9a, 0x9a]);
const REFERENCE: Rgb = Rgb([0x22, 0x22, 0x22]);
const MAP_DOT: Rgb = Rgb([0xc8, 0xc8, 0xc8]);
const PATH_WIDTH: f64 = 2.6;

/// What to draw. Coordinates are metres in the world frame; `values` has one entry per `path`
/// point (an empty slice draws the path in one colour, without a colour bar).
#[derive(Debug, Clone, Copy, Default)]
pub struct TrajectoryPlot<'a> {
    pub title: &'a str,
    /// The estimated path, (x, y) in metres.
    pub path: &'a [[f64; 2]],
    /// One value per path point (e.g. tr(Σ_xy) in m²), shown by colour.
    pub values: &'a [f64],
    /// The colour bar's label, with units (e.g. `"tr(Σ_xy) [m²]"`).
    pub value_label: &'a str,
    /// Colour by log10(value); values ≤ 0 are then drawn grey and counted.
    pub log_colour: bool,
    /// A reference path (ground truth), drawn thin, grey and dashed.
    pub reference: Option<&'a [[f64; 2]]>,
    /// Map points, drawn as light grey dots.
    pub outline: &'a [[f64; 2]],
}

/// The plot as a standalone SVG document (800 × 600, viewBox-based).
pub fn trajectory(plot: &TrajectoryPlot<'_>) -> String {
    let plan = Plan::new(plot);
    let mut svg = frame::page(plot.title);
    let Some((x, y)) = &plan.axes else {
        frame::empty(&mut svg, plan.rect, "x [m]", "y [m]");
        frame::notes(&mut svg, &plan.notes);
        return svg.finish();
    };
    let rect = plan.rect;
    frame::grid_x(&mut svg, rect, x);
    frame::grid_y(&mut svg, rect, y);
    let to_px = |p: &[f64; 2]| [x.scale.map(p[0]), y.scale.map(p[1])];
    let inside =
        |p: &[f64; 2]| (rect.x0..=rect.x1).contains(&p[0]) && (rect.y0..=rect.y1).contains(&p[1]);
    map_dots(
        &mut svg,
        rect,
        plot.outline
            .iter()
            .filter(|p| finite(p))
            .map(to_px)
            .filter(inside),
    );
    colour_path(&mut svg, plot, &plan.colours, to_px);
    if let Some(reference) = plot.reference {
        let mut d = PathData::default();
        polylines(
            &mut d,
            reference.iter().map(|p| finite(p).then(|| to_px(p))),
        );
        svg.path(&d, &reference_attrs());
    }
    if let Some(first) = plot.path.iter().find(|p| finite(p)) {
        frame::start_marker(&mut svg, to_px(first));
    }
    if let Some(last) = plot.path.iter().rev().find(|p| finite(p)) {
        frame::end_marker(&mut svg, to_px(last));
    }
    frame::frame(&mut svg, rect);
    frame::x_axis(&mut svg, rect, x);
    frame::y_axis(&mut svg, rect, y);
    if let Some((lo, hi)) = plan.colours.range {
        let bar = Rect {
            x0: rect.x1 + 18.0,
            y0: rect.y0,
            x1: rect.x1 + 34.0,
            y1: rect.y1,
        };
        let scale = Linear::new((lo, hi), (bar.y1, bar.y0));
        let ticks = if plot.log_colour {
            scale::log(lo, hi, 6)
        } else {
            scale::inside(lo, hi, 6, None).1
        };
        frame::colour_bar(&mut svg, bar, &scale, &ticks, plot.value_label);
    }
    frame::legend(&mut svg, &plan.entries, rect);
    frame::notes(&mut svg, &plan.notes);
    svg.finish()
}

/// The x and y scales [`trajectory`] draws `plot` with, in user units per metre (y is negative:
/// up on screen); `None` when there is nothing to draw. Equal aspect means `x == -y`.
pub fn scales(plot: &TrajectoryPlot<'_>) -> Option<(f64, f64)> {
    let (x, y) = Plan::new(plot).axes?;
    Some((x.scale.scale(), y.scale.scale()))
}

/// Everything [`trajectory`] decides before drawing.
struct Plan {
    colours: Colouring,
    notes: Vec<String>,
    entries: Vec<LegendEntry>,
    rect: Rect,
    /// `None` when no point is finite ("no data").
    axes: Option<(Axis<'static>, Axis<'static>)>,
}

impl Plan {
    fn new(plot: &TrajectoryPlot<'_>) -> Self {
        let reference = plot.reference.unwrap_or(&[]);
        let colours = Colouring::new(plot);
        let mut notes = colours.notes.clone();
        let skipped_path = plot.path.iter().filter(|p| !finite(p)).count();
        if skipped_path > 0 {
            notes.insert(
                0,
                format!(
                    "{} with non-finite x/y skipped",
                    count(skipped_path, "path point")
                ),
            );
        }
        let skipped_other = reference
            .iter()
            .chain(plot.outline)
            .filter(|p| !finite(p))
            .count();
        if skipped_other > 0 {
            notes.push(format!(
                "{} skipped",
                count(skipped_other, "non-finite reference/map point")
            ));
        }

        let has_path = plot.path.iter().any(finite);
        let mut entries = Vec::new();
        if has_path {
            entries.push(LegendEntry::new(
                "estimate",
                Swatch::Line(colours.legend_colour()),
            ));
        }
        if reference.iter().any(finite) {
            entries.push(LegendEntry::new("reference", Swatch::Dashed(REFERENCE)));
        }
        if plot.outline.iter().any(finite) {
            entries.push(LegendEntry::new("map", Swatch::Dot(MAP_DOT)));
        }
        if has_path {
            entries.push(LegendEntry::new("start", Swatch::Start));
            entries.push(LegendEntry::new("end", Swatch::End));
        }

        let right = if colours.range.is_some() {
            frame::RIGHT_BAR
        } else {
            frame::RIGHT
        };
        let top = frame::top_margin(&entries, WIDTH - 80.0 - right);
        let bottom = frame::bottom_margin(!notes.is_empty());
        let mut rect = Rect {
            x0: 80.0,
            y0: top,
            x1: WIDTH - right,
            y1: HEIGHT - bottom,
        };
        // The path and the reference decide the view; the map only when there is neither.
        let axes = bounding_box(plot.path.iter().chain(reference))
            .or_else(|| bounding_box(plot.outline.iter()))
            .map(|bbox| {
                // Two passes: the left margin depends on the y tick labels, which depend on the view.
                rect.x0 = 72.0;
                let (mut x, mut y) = fit_axes(bbox, rect);
                let needed = frame::left_margin(&y.ticks);
                if needed > rect.x0 {
                    rect.x0 = needed;
                    (x, y) = fit_axes(bbox, rect);
                }
                (x, y)
            });
        Self {
            colours,
            notes,
            entries,
            rect,
            axes,
        }
    }
}

/// `((x_lo, x_hi), (y_lo, y_hi))` of the finite points.
fn bounding_box<'p>(points: impl Iterator<Item = &'p [f64; 2]> + Clone) -> Option<BBox> {
    let finite_points = points.filter(|p| finite(p));
    let xs = finite_range(finite_points.clone().map(|p| p[0]))?;
    let ys = finite_range(finite_points.map(|p| p[1]))?;
    Some((xs, ys))
}

type BBox = ((f64, f64), (f64, f64));

/// The two axes fitted to `bbox` in `rect` with equal aspect, ticked with one shared step.
fn fit_axes(bbox: BBox, rect: Rect) -> (Axis<'static>, Axis<'static>) {
    let (sx, sy) = fit_equal(bbox, rect);
    let (xd, yd) = ((sx.d0, sx.d1), (sy.d0, sy.d1));
    let step = nice_step(f64::max(
        (xd.1 - xd.0) / (rect.width() / 90.0).max(1.0),
        (yd.1 - yd.0) / (rect.height() / 70.0).max(1.0),
    ));
    let x = Axis {
        scale: sx,
        ticks: scale::inside(xd.0, xd.1, 0, Some(step)).1,
        label: "x [m]",
    };
    let y = Axis {
        scale: sy,
        ticks: scale::inside(yd.0, yd.1, 0, Some(step)).1,
        label: "y [m]",
    };
    (x, y)
}

/// Linear maps for x (left → right) and y (up on screen) with one shared scale: `bbox` padded
/// by 4 % of its larger side, then widened along the axis that would leave the plot unfilled.
fn fit_equal(bbox: BBox, rect: Rect) -> (Linear, Linear) {
    let (x, y) = (pad_range(bbox.0.0, bbox.0.1), pad_range(bbox.1.0, bbox.1.1));
    let pad = 0.04 * f64::max(x.1 - x.0, y.1 - y.0);
    let (x, y) = ((x.0 - pad, x.1 + pad), (y.0 - pad, y.1 + pad));
    let s = f64::min(rect.width() / (x.1 - x.0), rect.height() / (y.1 - y.0));
    let (half_w, half_h) = (0.5 * rect.width() / s, 0.5 * rect.height() / s);
    let (cx, cy) = (0.5 * (x.0 + x.1), 0.5 * (y.0 + y.1));
    (
        Linear::new((cx - half_w, cx + half_w), (rect.x0, rect.x1)),
        Linear::new((cy - half_h, cy + half_h), (rect.y1, rect.y0)),
    )
}

/// The value → colour position map and what it could not colour.
#[derive(Debug, Clone)]
struct Colouring {
    /// Colour position t ∈ [0, 1] per path point; `None` where the value is missing, non-finite
    /// or (log) ≤ 0.
    t: Vec<Option<f64>>,
    /// The colour bar's domain (log10 units when colouring by log); `None` without values.
    range: Option<(f64, f64)>,
    notes: Vec<String>,
}

impl Colouring {
    fn new(plot: &TrajectoryPlot<'_>) -> Self {
        let n = plot.path.len();
        if plot.values.is_empty() {
            return Self {
                t: vec![None; n],
                range: None,
                notes: Vec::new(),
            };
        }
        let (mut non_finite, mut non_positive) = (0, 0);
        let c: Vec<Option<f64>> = (0..n)
            .map(|i| {
                let v = *plot.values.get(i)?;
                if !v.is_finite() {
                    non_finite += 1;
                    None
                } else if plot.log_colour && v <= 0.0 {
                    non_positive += 1;
                    None
                } else {
                    Some(if plot.log_colour { v.log10() } else { v })
                }
            })
            .collect();
        let missing = n.saturating_sub(plot.values.len());
        let mut notes = Vec::new();
        if non_finite > 0 {
            notes.push(format!(
                "{} skipped (grey)",
                count(non_finite, "non-finite value")
            ));
        }
        if non_positive > 0 {
            notes.push(format!(
                "{} ≤ 0 not shown on the log scale (grey)",
                count(non_positive, "value")
            ));
        }
        if missing > 0 {
            notes.push(format!(
                "{} without a value (grey)",
                count(missing, "path point")
            ));
        }
        let Some((lo, hi)) = finite_range(c.iter().flatten().copied()) else {
            return Self {
                t: vec![None; n],
                range: None,
                notes,
            };
        };
        let (lo, hi) = pad_range(lo, hi);
        let t = c
            .into_iter()
            .map(|v| v.map(|v| (v - lo) / (hi - lo)))
            .collect();
        Self {
            t,
            range: Some((lo, hi)),
            notes,
        }
    }

    /// The colour of a path drawn without a colour scale: blue without values, grey when no
    /// value could be coloured.
    fn plain(&self) -> Rgb {
        if self.notes.is_empty() {
            series(0)
        } else {
            GREY_VALUE
        }
    }

    fn legend_colour(&self) -> Rgb {
        if self.range.is_some() {
            viridis(0.5)
        } else {
            self.plain()
        }
    }
}

/// The path as one `<path>` per colour bin (plus one for grey), each segment coloured by the
/// mean colour position of its two vertices.
fn colour_path(
    svg: &mut Svg,
    plot: &TrajectoryPlot<'_>,
    colours: &Colouring,
    to_px: impl Fn(&[f64; 2]) -> [f64; 2],
) {
    let vertices = merge_vertices(plot.path, &colours.t, to_px);
    let grey = COLOUR_BINS;
    let mut bins: Vec<PathData> = (0..=COLOUR_BINS).map(|_| PathData::default()).collect();
    let mut current: Option<usize> = None;
    for w in vertices.windows(2) {
        let (Some(a), Some(b)) = (w[0], w[1]) else {
            current = None;
            continue;
        };
        let bin = match (a.1, b.1) {
            _ if colours.range.is_none() => 0,
            (Some(ta), Some(tb)) => ((0.5 * (ta + tb) * COLOUR_BINS as f64) as usize).min(grey - 1),
            _ => grey,
        };
        if current != Some(bin) {
            bins[bin].move_to(a.0);
            current = Some(bin);
        }
        bins[bin].line_to(b.0);
    }
    for (bin, d) in bins.iter().enumerate() {
        let c = match colours.range {
            None => colours.plain(),
            Some(_) if bin == grey => GREY_VALUE,
            Some(_) => viridis((bin as f64 + 0.5) / COLOUR_BINS as f64),
        };
        svg.path(d, &frame::line_attrs(c, PATH_WIDTH));
    }
}

/// The map as one dot per occupied grid cell.
/// The reference path: dark, dashed, over the estimate.
fn reference_attrs() -> String {
    format!(
        "fill=\"none\" stroke=\"{REFERENCE}\" stroke-width=\"1.6\" stroke-dasharray=\"6 4\" \
         stroke-linecap=\"butt\""
    )
}

fn map_dots(svg: &mut Svg, rect: Rect, points: impl Iterator<Item = [f64; 2]> + Clone) {
    let (cell, centres) = grid_cells(rect, points);
    let mut d = PathData::default();
    for c in centres {
        d.dot(c);
    }
    let attrs = format!(
        "fill=\"none\" stroke=\"{MAP_DOT}\" stroke-width=\"{}\" stroke-linecap=\"round\"",
        Num(cell.min(4.0) * 0.9)
    );
    svg.path(&d, &attrs);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_equal_uses_one_scale_and_covers_the_box() {
        let rect = Rect {
            x0: 80.0,
            y0: 60.0,
            x1: 680.0,
            y1: 540.0,
        };
        for bbox in [
            ((0.0, 1000.0), (0.0, 10.0)),
            ((-5.0, 5.0), (0.0, 400.0)),
            ((3.0, 3.0), (7.0, 7.0)),
        ] {
            let (x, y) = fit_equal(bbox, rect);
            assert!((x.scale() + y.scale()).abs() < 1e-9 * x.scale(), "{bbox:?}");
            assert!(x.scale() > 0.0 && y.scale() < 0.0);
            assert!(x.d0 <= bbox.0.0 && x.d1 >= bbox.0.1);
            assert!(y.d0 <= bbox.1.0 && y.d1 >= bbox.1.1);
            // The plot area is filled: the domain maps onto the whole rectangle.
            assert!((x.map(x.d1) - rect.x1).abs() < 1e-9 && (y.map(y.d1) - rect.y0).abs() < 1e-9);
        }
    }

    #[test]
    fn colouring_counts_what_it_cannot_colour() {
        let path = [[0.0, 0.0]; 5];
        let values = [1.0, f64::NAN, -1.0, 100.0];
        let plot = TrajectoryPlot {
            path: &path,
            values: &values,
            log_colour: true,
            ..Default::default()
        };
        let c = Colouring::new(&plot);
        assert_eq!(c.t.iter().filter(|t| t.is_some()).count(), 2);
        assert_eq!(c.notes.len(), 3, "{:?}", c.notes);
        let (lo, hi) = c.range.unwrap();
        assert!((lo - 0.0).abs() < 1e-12 && (hi - 2.0).abs() < 1e-12);
        assert_eq!(c.t[0], Some(0.0));
        assert_eq!(c.t[3], Some(1.0));
    }
}
