//! scancov: predicts, from one LiDAR scan and before ICP runs, the 6×6 covariance of the ICP
//! registration error (Dolatabadi et al., arXiv 2509.18954).
//!
//! The synchronous core lives here: [`geometry`] (SE(3), covariances), [`cloud`] (point clouds,
//! formats, voxel grids, normals) and [`icp`] (point-to-plane ICP).

pub mod cloud;
pub mod geometry;
pub mod icp;
pub mod labelling;
pub mod dataset;
pub mod model;
pub mod sim;
pub mod jobs;
pub mod store;
pub mod api;
pub mod config;
