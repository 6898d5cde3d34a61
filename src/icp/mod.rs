//! Point-to-plane ICP: Gauss-Newton on SE(3) over a k-d tree of the target (DESIGN §4).
//!
//! One stage per file: [`config`] (every default), [`kernel`] (robust weights), [`target`]
//! (normals + tree, built once), [`correspondences`] (nearest neighbours, cached across
//! iterations), [`linearize`] (correspondences → normal equations), [`constraints`] (how well a
//! Hessian pins the pose: degeneracy, the labels' inlier rule, the scan-only self-Hessian),
//! [`registration`] (the iteration and the Censi-style covariance), [`prepare`] (voxel/normals),
//! [`preset`] (named settings of both: `labelling`, `accurate`).

pub mod config;
pub mod constraints;
pub mod correspondences;
pub mod error;
pub mod kernel;
pub mod linearize;
pub mod prepare;
pub mod preset;
pub mod registration;
pub mod target;

pub use config::IcpConfig;
pub use constraints::{
    Conditioning, ScanAnalysis, ScanConstraints, ScanDiagnostics, Unconstrained, is_inlier,
    self_hessian,
};
pub use error::IcpError;
pub use kernel::RobustKernel;
pub use prepare::{PrepareConfig, prepare_source, prepare_target};
pub use preset::IcpPreset;
pub use registration::{HessianCovariance, IcpResult, hessian_covariance, register};
pub use target::Target;
