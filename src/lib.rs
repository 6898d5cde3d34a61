//! scancov: predicts, from one LiDAR scan and before ICP runs, the 6×6 covariance of the ICP
//! registration error (Dolatabadi et al., arXiv 2509.18954).
//!
//! The synchronous core: [`geometry`] (SE(3), covariances), [`cloud`] (point clouds, formats,
//! voxel grids, normals, the model-input preprocessing shared by export and inference), [`icp`]
//! (point-to-plane ICP), [`labelling`] (Monte Carlo labels, Algorithm 1), [`dataset`] (the
//! training export), [`metrics`] (APE/RPE as evo, the KITTI devkit, covariance metrics, NEES),
//! [`sim`] (synthetic LiDAR), [`odometry`] (scan-to-local-map ICP), [`filter`] (the SE(3) EKF
//! over ICP poses), [`ros`] (ROS 2 bags imported as sequences), [`evaluation`] (odometry → covariances → EKF → metrics, paper Table III) and
//! [`plot`] (the evaluation plots as standalone SVG); [`model`] runs ONNX models on threads.
//! Around it, async and thin: [`store`] (SQLite), [`jobs`] (the durable queue and its workers),
//! [`service`] (the use cases, one `ServiceError`), [`api`] (gRPC and REST render them),
//! [`proto`] (the wire types), [`auth`] (API keys and roles), [`server`] (build and run), [`telemetry`] (Prometheus metrics), [`shutdown`] and [`config`] (one
//! settings table).

pub mod api;
pub mod auth;
pub mod cloud;
pub mod config;
pub mod dataset;
pub mod evaluation;
pub mod filter;
pub mod fuzzing;
pub mod geometry;
pub mod icp;
pub mod jobs;
pub mod labelling;
pub mod metrics;
pub mod model;
pub mod odometry;
pub mod plot;
pub mod proto;
pub mod ros;
pub mod server;
pub mod service;
pub mod shutdown;
pub mod sim;
pub mod store;
pub mod telemetry;
pub mod time;
