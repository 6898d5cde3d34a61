//! Point clouds and what is done to them before registration: formats, range cropping,
//! voxel-grid downsampling, nearest-neighbour search and normal estimation.

pub mod crop;
pub mod io;
pub mod nearest;
pub mod normals;
pub mod point_cloud;
pub mod preprocess;
pub mod synthetic;
pub mod voxel;

pub use point_cloud::{Normal, PointCloud};
