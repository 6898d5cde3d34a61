//! The learned covariance model (DESIGN §5 "ONNX model", "Model repository").
//!
//! - The scan → `points` tensor step is [`crate::cloud::preprocess`] (pure, in the core): used by
//!   `scancov export` for the training set and by the server, configured from the model's
//!   metadata, so the two can never drift apart.
//! - [`runtime`]: finding and loading the ONNX Runtime library.
//! - [`onnx`]: one model file — sessions, the contract check, a batch run, Σ from the Cholesky
//!   factor.
//! - [`batcher`]: the session threads and the dynamic batcher in front of them.
//! - [`pinned`]: one pinned version run synchronously over a whole sequence (evaluations).
//! - [`repository`]: `models/<name>/<version>/model.onnx`, hot reload, the serving versions.
//! - [`scan`]: packed float32 scans as clients send them.
//!
//! Everything here is synchronous (threads, no async runtime); the use cases in `service/` wrap
//! it.

pub mod batcher;
pub mod onnx;
pub mod pinned;
pub mod repository;
pub mod runtime;
pub mod scan;

pub use crate::cloud::preprocess::{Preprocess, PreprocessError, Sampling};
