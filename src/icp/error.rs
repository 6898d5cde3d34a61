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

/// `NonFinite { what }` when any point has a non-finite coordinate.
pub(crate) fn require_finite(
    points: &[nalgebra::Point3<f32>],
    what: &'static str,
) -> Result<(), IcpError> {
    let count = points
        .iter()
        .filter(|p| !p.iter().all(|c| c.is_finite()))
        .count();
    if count > 0 {
        Err(IcpError::NonFinite { what, count })
    } else {
        Ok(())
    }
}
