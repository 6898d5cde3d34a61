//! Monte Carlo ICP labelling (paper §III-B, Algorithm 1): the training targets Y_k.
//!
//! Synchronous and deterministic: [`spec`] holds every parameter, [`label`] what a frame yields,
//! [`map`] builds a frame's map (in the sensor frame of the scan being labelled) and
//! [`monte_carlo`] runs the perturbed ICP and forms Y_k; [`start`] says where the runs start
//! (the reference, or the odometry's own registration); [`error`] says why a frame failed.

pub mod error;
pub mod label;
pub mod map;
pub mod monte_carlo;
pub mod spec;
pub mod start;

pub use error::LabelError;
pub use label::{Label, MapWindow, ReferenceStats, RunStats, Timings};
pub use map::{FrameMap, ScanCache, build_frame_map, map_window};
pub use monte_carlo::{Labeller, label_frame, monte_carlo_covariance, sample_seed, start_offset};
pub use spec::{DEFAULT_SIGMA, LabelSpec, Scenario, Start};
