//! Pure, synchronous SE(3) and covariance math (DESIGN §3). No I/O, no async.

pub mod covariance;
pub mod se3;
pub mod so3;

pub use covariance::Cov6;
pub use se3::{Se3, Se3Error, Tangent};
