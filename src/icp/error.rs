//! Why a registration could not produce a result.

/// A typed ICP failure; a degenerate (but solvable) problem is not an error, see
/// [`super::IcpResult::degenerate`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IcpError {
    #[error("invalid ICP configuration: {0}")]
    InvalidConfig(String),
    #[error("source has {got} points, at least {min} are needed")]
    TooFewSourcePoints { got: usize, min: usize },
    #[error("target has {got} points, at least {min} are needed")]
    TooFewTargetPoints { got: usize, min: usize },
    #[error("target has no normals (point-to-plane ICP needs them)")]
    TargetWithoutNormals,
    #[error("{what} contains {count} non-finite values")]
    NonFinite { what: &'static str, count: usize },
    #[error(
        "only {found} correspondences within {max_distance} m at iteration {iteration} (need {min})"
    )]
    TooFewCorrespondences {
        found: usize,
        min: usize,
        iteration: usize,
        max_distance: f64,
    },
}
