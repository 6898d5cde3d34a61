//! The durable job queue: one queue for every batch workload (labelling now, evaluations later).
//!
//! [`spec`] says what a job asks for; [`queue`] submits, cancels and reports on jobs;
//! [`worker`] claims work items with a lease, heartbeats, runs them and records the outcome.

pub mod queue;
pub mod spec;
pub mod worker;

pub use spec::{JobKind, JobSpec, JobState, LabellingJob};
