//! The training dataset `scancov export` writes (DESIGN §5 "Training dataset"): preprocessed
//! points and Monte Carlo covariance labels as NumPy arrays, plus an index and a manifest.
//!
//! [`npy`] writes (and reads back) `.npy` files; [`export`] gathers labelled rows of one or more
//! jobs into a dataset directory, all or nothing.

pub mod export;
pub mod npy;

pub use export::{
    ExportError, ExportRow, ExportSummary, FORMAT_VERSION, Manifest, Split, export, split_bounds,
};
