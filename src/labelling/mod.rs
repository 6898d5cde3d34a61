//! Monte Carlo ICP labelling (paper §III-B, Algorithm 1): the training targets Y_k.
//!
//! Synchronous and deterministic: [`spec`] holds every parameter, [`label`] what a frame yields.

pub mod label;
pub mod spec;

pub use label::{Label, MapWindow, ReferenceStats, RunStats, Timings};
pub use spec::{DEFAULT_SIGMA, LabelSpec, Scenario};
