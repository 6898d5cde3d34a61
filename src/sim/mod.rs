//! A LiDAR simulator: deterministic synthetic worlds, a spinning multi-beam sensor ray-cast
//! against them (parry3d), and sequences written in the KITTI odometry layout.
//!
//! [`world`] (primitives, scene), [`route`] (the vehicle's path), [`speed`] (how fast it drives
//! along it), [`odometer`] (the wheel speed beside the scans), [`sensor`] (the beams), [`output`] (KITTI sequence writer), [`preview`] (top-down
//! PNG), [`error`].

pub mod error;
pub mod odometer;
pub mod output;
pub mod preview;
mod raster;
pub mod route;
pub mod sensor;
pub mod speed;
pub mod world;
pub mod worlds;

pub use error::SimError;
pub use odometer::WheelOdometer;
