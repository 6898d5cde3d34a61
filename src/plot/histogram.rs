//! Overlaid histograms on shared bin edges (the paper's Fig. 2: the distribution of the error
//! variance per axis), linear or log-spaced bins, y = count.

use super::colour::series;
use super::frame::{self, Axis, LegendEntry, Rect, Swatch, count};
use super::scale::{self, Linear, finite_range, pad_range};
use super::svg::{HEIGHT, PathData, WIDTH};

/// `bins` value asking for an automatic count: √n, clamped to [`AUTO_RANGE`].
pub const AUTO_BINS: usize = 0;
/// The range an automatic bin count is clamped to.
pub const AUTO_RANGE: std::ops::RangeInclusive<usize> = 10..=50;
/// Most bins drawn, whatever is asked.
pub const MAX_BINS: usize = 500;

/// What to draw: each series is a name and its values.
#[derive(Debug, Clone, Copy, Default)]
pub struct HistogramPlot<'a> {
    pub title: &'a str,
    /// The x-axis label, with units (e.g. `"σ²_x [m²]"`).
    pub x_label: &'a str,
    /// Overlaid series, drawn semi-transparent in distinct colours.
    pub series: &'a [(&'a str, &'a [f64])],
    /// Number of bins ([`AUTO_BINS`] = 0: √n, clamped to [`AUTO_RANGE`]; at most [`MAX_BINS`]).
    pub bins: usize,
    /// Log-spaced bins and a log x axis (for variances spanning decades); values ≤ 0 are skipped.
    pub log_x: bool,
}

/// Shared bin edges and the counts of every series.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Binned {
    /// `bins + 1` increasing edges in data units (log-spaced with `log_x`); empty when no value
    /// could be binned. The last bin includes its upper edge.
    pub edges: Vec<f64>,
    /// Per series, one count per bin.
    pub counts: Vec<Vec<u64>>,
    /// Values skipped as NaN or ±∞.
    pub non_finite: usize,
    /// Values skipped as ≤ 0 on a log axis.
    pub non_positive: usize,
}

/// Bins every series on one set of edges spanning all binnable values (finite, and > 0 with
/// `log_x`); equal values get a padded range. Counts sum to the number of binnable values.
pub fn bin(series: &[(&str, &[f64])], bins: usize, log_x: bool) -> Binned {
    let usable = |v: f64| v.is_finite() && (!log_x || v > 0.0);
    let to_axis = |v: f64| if log_x { v.log10() } else { v };
    let all = || series.iter().flat_map(|s| s.1.iter().copied());
    let non_finite = all().filter(|v| !v.is_finite()).count();
    let non_positive = if log_x {
        all().filter(|v| v.is_finite() && *v <= 0.0).count()
    } else {
        0
    };
    let Some((lo, hi)) = finite_range(all().filter(|&v| usable(v)).map(to_axis)) else {
        let counts = vec![Vec::new(); series.len()];
        return Binned {
            edges: Vec::new(),
            counts,
            non_finite,
            non_positive,
        };
    };
    let n = all().filter(|&v| usable(v)).count();
    let bins = match bins {
        AUTO_BINS => {
            ((n as f64).sqrt().round() as usize).clamp(*AUTO_RANGE.start(), *AUTO_RANGE.end())
        }
        b => b.min(MAX_BINS),
    };
    // All values equal: an odd bin count puts them in the middle of the centre bin.
    let bins = if lo == hi && bins % 2 == 0 {
        (bins + 1).min(MAX_BINS | 1)
    } else {
        bins
    };
    let (lo, hi) = pad_range(lo, hi);
    // hi/n − lo/n where the span overflows (±1e308).
    let width = if (hi - lo).is_finite() {
        (hi - lo) / bins as f64
    } else {
        hi / bins as f64 - lo / bins as f64
    };
    let edges = (0..=bins)
        .map(|i| {
            let e = if i == bins { hi } else { lo + i as f64 * width };
            if log_x { 10f64.powf(e) } else { e }
        })
        .collect();
    let counts = series
        .iter()
        .map(|(_, values)| {
            let mut c = vec![0u64; bins];
            for &v in values.iter().filter(|&&v| usable(v)) {
                let i = ((to_axis(v) - lo) / width).floor().max(0.0) as usize;
                c[i.min(bins - 1)] += 1;
            }
            c
        })
        .collect();
    Binned {
        edges,
        counts,
        non_finite,
        non_positive,
    }
}

/// The plot as a standalone SVG document (800 × 600, viewBox-based).
pub fn histogram(plot: &HistogramPlot<'_>) -> String {
    let binned = bin(plot.series, plot.bins, plot.log_x);
    let mut notes = Vec::new();
    if binned.non_finite > 0 {
        notes.push(format!(
            "{} skipped",
            count(binned.non_finite, "non-finite value")
        ));
    }
    if binned.non_positive > 0 {
        notes.push(format!(
            "{} ≤ 0 skipped (log axis)",
            count(binned.non_positive, "value")
        ));
    }
    let entries: Vec<LegendEntry> = plot
        .series
        .iter()
        .zip(&binned.counts)
        .enumerate()
        .map(|(i, ((name, _), counts))| {
            let name = if name.is_empty() {
                format!("series {}", i + 1)
            } else {
                (*name).to_owned()
            };
            let n: u64 = counts.iter().sum();
            LegendEntry::new(&format!("{name} (n = {n})"), Swatch::Fill(series(i)))
        })
        .collect();
    let top = frame::top_margin(&entries, WIDTH - 80.0 - frame::RIGHT);
    let bottom = frame::bottom_margin(!notes.is_empty());

    let mut svg = frame::page(plot.title);
    let max_count = binned.counts.iter().flatten().copied().max().unwrap_or(0);
    if binned.edges.is_empty() {
        let rect = Rect {
            x0: 80.0,
            y0: top,
            x1: WIDTH - frame::RIGHT,
            y1: HEIGHT - bottom,
        };
        frame::empty(&mut svg, rect, plot.x_label, "count");
        frame::notes(&mut svg, &notes);
        return svg.finish();
    }

    let ((y0, y1), _, y_ticks) = scale::covering_with_headroom(0.0, (max_count as f64).max(5.0), 6);
    let left = frame::left_margin(&y_ticks);
    let rect = Rect {
        x0: left,
        y0: top,
        x1: WIDTH - frame::RIGHT,
        y1: HEIGHT - bottom,
    };
    let y = Axis {
        scale: Linear::new((y0, y1), (rect.y1, rect.y0)),
        ticks: y_ticks,
        label: "count",
    };
    let to_axis = |v: f64| if plot.log_x { v.log10() } else { v };
    let (e0, e1) = (
        to_axis(binned.edges[0]),
        to_axis(binned.edges[binned.edges.len() - 1]),
    );
    let target = (rect.width() / 90.0) as usize;
    let x = if plot.log_x {
        let pad = 0.02 * (e1 - e0);
        let (d0, d1) = (e0 - pad, e1 + pad);
        Axis {
            scale: Linear::new((d0, d1), (rect.x0, rect.x1)),
            ticks: scale::log(d0, d1, target),
            label: plot.x_label,
        }
    } else {
        let (domain, _, ticks) = scale::covering(e0, e1, target);
        Axis {
            scale: Linear::new(domain, (rect.x0, rect.x1)),
            ticks,
            label: plot.x_label,
        }
    };

    frame::grid_y(&mut svg, rect, &y);
    let base = y.scale.map(0.0);
    for (i, counts) in binned.counts.iter().enumerate() {
        if counts.iter().all(|&c| c == 0) {
            continue;
        }
        // One step outline per series: up and across each bin, back down to the baseline.
        let mut d = PathData::default();
        d.move_to([x.scale.map(e0), base]);
        for (b, &c) in counts.iter().enumerate() {
            let h = y.scale.map(c as f64);
            d.line_to([x.scale.map(to_axis(binned.edges[b])), h]);
            d.line_to([x.scale.map(to_axis(binned.edges[b + 1])), h]);
        }
        d.line_to([x.scale.map(e1), base]);
        d.close();
        let c = series(i);
        let attrs = format!(
            "fill=\"{c}\" fill-opacity=\"{}\" stroke=\"{c}\" stroke-width=\"1.2\" \
             stroke-linejoin=\"round\"",
            frame::FILL_OPACITY
        );
        svg.path(&d, &attrs);
    }
    frame::frame(&mut svg, rect);
    frame::x_axis(&mut svg, rect, &x);
    frame::y_axis(&mut svg, rect, &y);
    frame::legend(&mut svg, &entries, rect);
    frame::notes(&mut svg, &notes);
    svg.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_sum_to_the_finite_values_on_shared_edges() {
        let a = [0.0, 1.0, 2.0, 3.0, f64::NAN, 10.0];
        let b = [5.0, f64::INFINITY, -2.0];
        let binned = bin(&[("a", &a), ("b", &b)], 6, false);
        assert_eq!(binned.edges.len(), 7);
        assert_eq!(binned.edges[0], -2.0);
        assert_eq!(binned.edges[6], 10.0);
        assert_eq!(binned.counts[0].iter().sum::<u64>(), 5);
        assert_eq!(binned.counts[1].iter().sum::<u64>(), 2);
        assert_eq!(binned.non_finite, 2);
        // Edges -2, 0, 2, …, 10: a's 10 lands in the last bin (its upper edge is included).
        assert_eq!(binned.counts[0], [0, 2, 2, 0, 0, 1]);
        assert_eq!(binned.counts[1], [1, 0, 0, 1, 0, 0]);
    }

    #[test]
    fn log_bins_are_log_spaced_and_skip_non_positive() {
        let v = [1e-4, 1e-3, 1e-2, 1e-1, 0.0, -1.0];
        let binned = bin(&[("v", &v)], 3, true);
        assert_eq!(binned.non_positive, 2);
        assert_eq!(binned.counts[0].iter().sum::<u64>(), 4);
        for (e, want) in binned.edges.iter().zip([1e-4, 1e-3, 1e-2, 1e-1]) {
            assert!((e / want - 1.0).abs() < 1e-9, "{e} vs {want}");
        }
        assert_eq!(binned.counts[0], [1, 1, 2]);
    }

    #[test]
    fn equal_values_and_auto_bins() {
        let v = [3.0; 100];
        let binned = bin(&[("v", &v)], 0, false);
        // √100 = 10 bins, made odd so the value sits in the middle of the centre bin.
        assert_eq!(binned.edges.len(), 12);
        assert!(binned.edges[5] < 3.0 && binned.edges[6] > 3.0);
        assert_eq!(binned.counts[0][5], 100);
        let empty = bin(&[("v", &[f64::NAN])], 10, false);
        assert!(empty.edges.is_empty());
        assert_eq!(empty.counts, [Vec::<u64>::new()]);
        assert_eq!(empty.non_finite, 1);
    }
}
