//! Why a frame could not be labelled.

use crate::cloud::io::FormatError;
use crate::icp::IcpError;

/// A labelling failure. A perturbed run whose ICP fails is *not* one: it is kept as a sample
/// (see [`super::RunStats::error`]); only a failure at the reference pose (a scan or map with too
/// few points to register at all) fails the frame.
#[derive(Debug, thiserror::Error)]
pub enum LabelError {
    /// The cancel flag was set (checked before the map is built and before each ICP run).
    #[error("cancelled")]
    Cancelled,
    #[error("invalid label spec: {0}")]
    InvalidSpec(String),
    #[error("frame {frame} is out of range: the sequence has {len} scans")]
    FrameOutOfRange { frame: usize, len: usize },
    #[error("frame {frame}: the map window is empty (no other scan in the sequence)")]
    EmptyWindow { frame: usize },
    /// Fewer than six of the scan's own points have a planar normal: no self-Hessian exists.
    #[error(
        "frame {frame}: only {planar} of the scan's {points} voxels have a planar normal; the scan-only self-Hessian needs 6"
    )]
    ScanUnconstrained {
        frame: usize,
        planar: usize,
        points: usize,
    },
    /// A scan file could not be read.
    #[error(transparent)]
    Format(#[from] FormatError),
    /// The scan cannot be registered to its map even at the reference pose (too few points or
    /// correspondences, a map too large for the voxel grid, …).
    #[error("frame {frame}: {source}")]
    Icp {
        frame: usize,
        #[source]
        source: IcpError,
    },
}
