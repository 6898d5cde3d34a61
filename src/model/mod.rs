//! The learned covariance model: scan preprocessing now; ONNX sessions, the model repository
//! watcher and batching later (DESIGN §5 "ONNX model").
//!
//! [`preprocess`] is the one place where a scan becomes the `points` tensor a model sees. It is
//! used by `scancov export` to make the training set and by the server, configured from the
//! model's metadata, so the two can never drift apart.

pub mod preprocess;

pub use preprocess::{Preprocess, PreprocessError, Sampling};
