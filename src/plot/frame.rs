//! The chart furniture every plot shares: page layout (title, legend row, margins), axes with
//! grid lines, the legend, the colour bar, the "no data" frame and the footnote.

use super::colour::{Rgb, VIRIDIS};
use super::scale::{Linear, Ticks};
use super::svg::{Anchor, HEIGHT, Num, Svg, Text, WIDTH, text_width, truncate};

pub(crate) const TITLE_SIZE: f64 = 18.0;
pub(crate) const LABEL_SIZE: f64 = 14.0;
pub(crate) const TICK_SIZE: f64 = 12.0;
pub(crate) const LEGEND_SIZE: f64 = 13.0;
pub(crate) const NOTE_SIZE: f64 = 11.0;
/// Space below the plot for tick labels and the x-axis label.
pub(crate) const BOTTOM: f64 = 62.0;
/// Extra space below when there is a footnote.
pub(crate) const NOTE_BOTTOM: f64 = 16.0;
/// Right margin without a colour bar.
pub(crate) const RIGHT: f64 = 28.0;
/// Right margin with a colour bar.
pub(crate) const RIGHT_BAR: f64 = 118.0;
/// Fill opacity of overlaid series.
pub(crate) const FILL_OPACITY: &str = "0.45";

const AXIS_COLOUR: &str = "#444";
const GRID_COLOUR: &str = "#e6e6e6";
const LEGEND_ROW: f64 = 20.0;
const SWATCH: f64 = 22.0;

/// An axis-aligned rectangle in user units (y down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Rect {
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
}

impl Rect {
    pub(crate) fn width(&self) -> f64 {
        self.x1 - self.x0
    }

    pub(crate) fn height(&self) -> f64 {
        self.y1 - self.y0
    }
}

/// An axis: its data → user-unit map, its ticks (in the map's domain) and its label.
#[derive(Debug, Clone)]
pub(crate) struct Axis<'a> {
    pub scale: Linear,
    pub ticks: Ticks,
    pub label: &'a str,
}

/// How a legend entry is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Swatch {
    /// A semi-transparent filled box (overlaid histogram series).
    Fill(Rgb),
    /// An opaque filled box (bar groups).
    Solid(Rgb),
    /// A solid line.
    Line(Rgb),
    /// A thin dashed line.
    Dashed(Rgb),
    /// A small dot.
    Dot(Rgb),
    /// The start-of-path marker (hollow circle).
    Start,
    /// The end-of-path marker (filled square).
    End,
}

/// One legend entry.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct LegendEntry {
    pub label: String,
    pub swatch: Swatch,
}

impl LegendEntry {
    pub(crate) fn new(label: &str, swatch: Swatch) -> Self {
        Self {
            label: truncate(label, 40),
            swatch,
        }
    }

    fn width(&self) -> f64 {
        SWATCH + 6.0 + text_width(&self.label, LEGEND_SIZE) + 18.0
    }
}

/// A new document with `title` centred on top (cut to fit the width).
pub(crate) fn page(title: &str) -> Svg {
    let mut svg = Svg::new(title);
    let max_chars = ((WIDTH - 40.0) / (TITLE_SIZE * 0.6)) as usize;
    let t = Text::new([WIDTH / 2.0, 30.0], TITLE_SIZE, Anchor::Middle).attrs("font-weight=\"600\"");
    svg.text(t, false, &truncate(title, max_chars));
    svg
}

/// Legend entries split into rows that fit `width`.
fn legend_rows(entries: &[LegendEntry], width: f64) -> Vec<&[LegendEntry]> {
    let mut rows = Vec::new();
    let (mut start, mut used) = (0, 0.0);
    for (i, e) in entries.iter().enumerate() {
        if i > start && used + e.width() > width {
            rows.push(&entries[start..i]);
            (start, used) = (i, 0.0);
        }
        used += e.width();
    }
    if start < entries.len() {
        rows.push(&entries[start..]);
    }
    rows
}

/// Space above the plot: the title and, when there are entries, the legend rows.
pub(crate) fn top_margin(entries: &[LegendEntry], plot_width: f64) -> f64 {
    let rows = legend_rows(entries, plot_width).len();
    if rows == 0 {
        48.0
    } else {
        50.0 + rows as f64 * LEGEND_ROW
    }
}

/// Bottom margin for a plot with (or without) a footnote.
pub(crate) fn bottom_margin(has_notes: bool) -> f64 {
    BOTTOM + if has_notes { NOTE_BOTTOM } else { 0.0 }
}

/// Left margin that fits the y tick labels and the rotated y-axis label.
pub(crate) fn left_margin(y_ticks: &Ticks) -> f64 {
    let widest = y_ticks
        .major
        .iter()
        .map(|t| text_width(&t.label, TICK_SIZE))
        .fold(0.0, f64::max);
    (widest + 48.0).max(64.0)
}

/// The legend rows, centred over `plot`, between the title and the plot.
pub(crate) fn legend(svg: &mut Svg, entries: &[LegendEntry], plot: Rect) {
    let centre = 0.5 * (plot.x0 + plot.x1);
    for (r, row) in legend_rows(entries, plot.width()).into_iter().enumerate() {
        let total: f64 = row.iter().map(LegendEntry::width).sum::<f64>() - 18.0;
        let mut x = (centre - total / 2.0).max(8.0);
        let y = 50.0 + (r as f64 + 0.5) * LEGEND_ROW;
        for e in row {
            swatch(svg, e.swatch, [x, y]);
            svg.text(
                Text::new([x + SWATCH + 6.0, y], LEGEND_SIZE, Anchor::Start),
                true,
                &e.label,
            );
            x += e.width();
        }
    }
}

fn swatch(svg: &mut Svg, s: Swatch, [x, y]: [f64; 2]) {
    let mid = [x + SWATCH / 2.0, y];
    match s {
        Swatch::Fill(c) => svg.rect(
            x + 3.0,
            y - 6.0,
            SWATCH - 6.0,
            12.0,
            &format!("fill=\"{c}\" fill-opacity=\"{FILL_OPACITY}\" stroke=\"{c}\""),
        ),
        Swatch::Solid(c) => svg.rect(
            x + 3.0,
            y - 6.0,
            SWATCH - 6.0,
            12.0,
            &format!("fill=\"{c}\""),
        ),
        Swatch::Line(c) => svg.line([x, y], [x + SWATCH, y], &line_attrs(c, 3.0)),
        Swatch::Dashed(c) => svg.line([x, y], [x + SWATCH, y], &dashed_attrs(c)),
        Swatch::Dot(c) => svg.circle(mid, 2.5, &format!("fill=\"{c}\"")),
        Swatch::Start => start_marker(svg, mid),
        Swatch::End => end_marker(svg, mid),
    }
}

/// Stroke attributes of a solid data line.
pub(crate) fn line_attrs(c: Rgb, width: f64) -> String {
    format!(
        "fill=\"none\" stroke=\"{c}\" stroke-width=\"{}\" stroke-linecap=\"round\" \
         stroke-linejoin=\"round\"",
        Num(width)
    )
}

/// Stroke attributes of a thin dashed reference line.
pub(crate) fn dashed_attrs(c: Rgb) -> String {
    format!("fill=\"none\" stroke=\"{c}\" stroke-width=\"1.2\" stroke-dasharray=\"5 3\"")
}

/// The start-of-path marker: a hollow circle.
pub(crate) fn start_marker(svg: &mut Svg, at: [f64; 2]) {
    svg.circle(at, 5.5, "fill=\"#fff\" stroke=\"#111\" stroke-width=\"2\"");
}

/// The end-of-path marker: a filled square.
pub(crate) fn end_marker(svg: &mut Svg, [x, y]: [f64; 2]) {
    svg.rect(
        x - 5.0,
        y - 5.0,
        10.0,
        10.0,
        "fill=\"#111\" stroke=\"#fff\" stroke-width=\"1\"",
    );
}

/// Vertical grid lines at the x axis's major ticks.
pub(crate) fn grid_x(svg: &mut Svg, plot: Rect, x: &Axis<'_>) {
    for t in &x.ticks.major {
        let px = x.scale.map(t.at);
        svg.line(
            [px, plot.y0],
            [px, plot.y1],
            &format!("stroke=\"{GRID_COLOUR}\""),
        );
    }
}

/// Horizontal grid lines at the y axis's major ticks.
pub(crate) fn grid_y(svg: &mut Svg, plot: Rect, y: &Axis<'_>) {
    for t in &y.ticks.major {
        let py = y.scale.map(t.at);
        svg.line(
            [plot.x0, py],
            [plot.x1, py],
            &format!("stroke=\"{GRID_COLOUR}\""),
        );
    }
}

/// The plot's frame.
pub(crate) fn frame(svg: &mut Svg, plot: Rect) {
    svg.rect(
        plot.x0,
        plot.y0,
        plot.width(),
        plot.height(),
        &format!("fill=\"none\" stroke=\"{AXIS_COLOUR}\""),
    );
}

/// Ticks, tick labels and the axis label below `plot`.
pub(crate) fn x_axis(svg: &mut Svg, plot: Rect, x: &Axis<'_>) {
    let stroke = format!("stroke=\"{AXIS_COLOUR}\"");
    for t in &x.ticks.major {
        let px = x.scale.map(t.at);
        svg.line([px, plot.y1], [px, plot.y1 + 5.0], &stroke);
        svg.text(
            Text::new([px, plot.y1 + 19.0], TICK_SIZE, Anchor::Middle),
            false,
            &t.label,
        );
    }
    for &m in &x.ticks.minor {
        let px = x.scale.map(m);
        svg.line([px, plot.y1], [px, plot.y1 + 3.0], &stroke);
    }
    x_label(svg, plot, x.label, plot.y1 + 44.0);
}

/// The x-axis label centred under `plot` at baseline `y`.
pub(crate) fn x_label(svg: &mut Svg, plot: Rect, label: &str, y: f64) {
    let t = Text::new([0.5 * (plot.x0 + plot.x1), y], LABEL_SIZE, Anchor::Middle);
    svg.text(t, false, label);
}

/// Ticks, tick labels and the rotated axis label left of `plot`.
pub(crate) fn y_axis(svg: &mut Svg, plot: Rect, y: &Axis<'_>) {
    let stroke = format!("stroke=\"{AXIS_COLOUR}\"");
    for t in &y.ticks.major {
        let py = y.scale.map(t.at);
        svg.line([plot.x0 - 5.0, py], [plot.x0, py], &stroke);
        svg.text(
            Text::new([plot.x0 - 8.0, py], TICK_SIZE, Anchor::End),
            true,
            &t.label,
        );
    }
    for &m in &y.ticks.minor {
        let py = y.scale.map(m);
        svg.line([plot.x0 - 3.0, py], [plot.x0, py], &stroke);
    }
    let x = plot.x0 - left_margin(&y.ticks) + 18.0;
    let t = Text::new([x, 0.5 * (plot.y0 + plot.y1)], LABEL_SIZE, Anchor::Middle).rotated(-90.0);
    svg.text(t, false, y.label);
}

/// A vertical viridis colour bar in `bar` (low at the bottom) with `ticks` on its right
/// (positions in the `lo..hi` domain of `scale`) and `label` rotated beside them.
pub(crate) fn colour_bar(svg: &mut Svg, bar: Rect, scale: &Linear, ticks: &Ticks, label: &str) {
    let mut defs =
        String::from("<defs><linearGradient id=\"viridis\" x1=\"0\" y1=\"1\" x2=\"0\" y2=\"0\">");
    let last = (VIRIDIS.len() - 1) as f64;
    for (i, c) in VIRIDIS.iter().enumerate() {
        defs.push_str(&format!(
            "<stop offset=\"{}\" stop-color=\"{c}\"/>",
            Num(i as f64 / last)
        ));
    }
    defs.push_str("</linearGradient></defs>\n");
    svg.raw(&defs);
    svg.rect(
        bar.x0,
        bar.y0,
        bar.width(),
        bar.height(),
        &format!("fill=\"url(#viridis)\" stroke=\"{AXIS_COLOUR}\""),
    );
    let stroke = format!("stroke=\"{AXIS_COLOUR}\"");
    let mut widest: f64 = 0.0;
    for t in &ticks.major {
        let py = scale.map(t.at);
        svg.line([bar.x1, py], [bar.x1 + 5.0, py], &stroke);
        svg.text(
            Text::new([bar.x1 + 8.0, py], TICK_SIZE, Anchor::Start),
            true,
            &t.label,
        );
        widest = widest.max(text_width(&t.label, TICK_SIZE));
    }
    for &m in &ticks.minor {
        let py = scale.map(m);
        svg.line([bar.x1, py], [bar.x1 + 3.0, py], &stroke);
    }
    let x = (bar.x1 + 14.0 + widest + 6.0).min(WIDTH - 8.0);
    let t = Text::new([x, 0.5 * (bar.y0 + bar.y1)], LABEL_SIZE, Anchor::Middle).rotated(90.0);
    svg.text(t, false, &truncate(label, 50));
}

/// The frame of a plot with nothing to draw: its box, axis labels and "no data".
pub(crate) fn empty(svg: &mut Svg, plot: Rect, x_label_text: &str, y_label_text: &str) {
    frame(svg, plot);
    x_label(svg, plot, x_label_text, plot.y1 + 44.0);
    let y = Axis {
        scale: Linear::new((0.0, 1.0), (plot.y1, plot.y0)),
        ticks: Ticks::default(),
        label: y_label_text,
    };
    y_axis(svg, plot, &y);
    no_data(svg, plot);
}

/// "no data" in the middle of `plot`.
fn no_data(svg: &mut Svg, plot: Rect) {
    let at = [0.5 * (plot.x0 + plot.x1), 0.5 * (plot.y0 + plot.y1)];
    let t = Text::new(at, 16.0, Anchor::Middle).attrs("fill=\"#888\"");
    svg.text(t, true, "no data");
}

/// `n` and a noun, plural with an `s` unless `n` is 1: `1 value`, `3 values`.
pub(crate) fn count(n: usize, noun: &str) -> String {
    format!("{n} {noun}{}", if n == 1 { "" } else { "s" })
}

/// The footnote (notes joined with "; ") at the bottom left.
pub(crate) fn notes(svg: &mut Svg, notes: &[String]) {
    if notes.is_empty() {
        return;
    }
    let t = Text::new([10.0, HEIGHT - 8.0], NOTE_SIZE, Anchor::Start).attrs("fill=\"#666\"");
    svg.text(t, false, &notes.join("; "));
}

/// Stroke attributes of axis lines and tick marks, for callers that draw their own ticks.
pub(crate) fn axis_stroke() -> String {
    format!("stroke=\"{AXIS_COLOUR}\"")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn legend_wraps_into_rows_that_fit() {
        let entries: Vec<LegendEntry> = (0..12)
            .map(|i| LegendEntry::new(&format!("series number {i}"), Swatch::Line(Rgb([0; 3]))))
            .collect();
        let rows = legend_rows(&entries, 600.0);
        assert!(rows.len() > 1);
        assert_eq!(rows.iter().map(|r| r.len()).sum::<usize>(), 12);
        for r in &rows {
            assert!(r.len() == 1 || r.iter().map(LegendEntry::width).sum::<f64>() <= 600.0);
        }
        assert_eq!(top_margin(&[], 600.0), 48.0);
        assert!(top_margin(&entries, 600.0) > top_margin(&entries[..1], 600.0));
    }
}
