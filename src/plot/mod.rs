//! SVG plots for evaluation results (`GET /v1/evaluations/{id}/plots/{name}.svg`): pure
//! functions from borrowed data to a standalone SVG 1.1 document, deterministic, no
//! dependencies.
//!
//! Three plots: [`trajectory`] (the paper's Fig. 3: the path coloured by tr(Σ_xy) over the map,
//! equal aspect, viridis colour bar), [`histogram`] (Fig. 2: overlaid distributions of the
//! error variance, linear or log bins) and [`grouped_bars`] (APE/RPE per window, one bar per
//! group). Beneath them, shared and private: `svg` (the document, escaping, two-decimal
//! numbers), `scale` (linear maps, 1-2-5 and decade ticks), `colour` (viridis, the series
//! palette), `frame` (layout, axes, legend, colour bar, "no data", footnote) and `decimate`
//! (bounded output for big inputs).
//!
//! Every plot is 800 × 600 user units with a viewBox, so it scales; text is sans-serif. Bad
//! input never panics: empty input draws an empty frame saying "no data", equal values get a
//! padded range, and non-finite values are skipped and counted in a footnote.

mod bars;
mod colour;
mod decimate;
mod frame;
mod histogram;
mod scale;
mod svg;
mod trajectory;

pub use bars::{BarPlot, MAX_LABEL_CHARS, grouped_bars};
pub use decimate::{MAP_CELL, MAX_MAP_DOTS, MAX_VERTICES, MIN_STEP};
pub use histogram::{AUTO_BINS, AUTO_RANGE, Binned, HistogramPlot, MAX_BINS, bin, histogram};
pub use trajectory::{COLOUR_BINS, TrajectoryPlot, scales, trajectory};

/// Canvas width and height in user units (also the `width`/`height` attributes).
pub const SIZE: (f64, f64) = (svg::WIDTH, svg::HEIGHT);
