//! ROS 2 bags in, sequence directories out (`scancov import --bag`): a CDR reader, the few
//! messages the import decodes, MCAP and rosbag2 SQLite3 storage, tf interpolation and the import
//! itself. Synchronous, like the rest of the core.

pub mod bag;
pub mod cdr;
pub mod import;
pub mod msgs;
pub mod tf;

pub use bag::{Bag, BagError, Topic};
pub use import::{CloudRef, ImportError, ImportOptions, ImportSummary, PoseSource, import};
