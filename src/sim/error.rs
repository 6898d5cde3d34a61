//! Why a simulation could not be written: bad inputs (sensor, frame count, output directory)
//! or a file that could not be written. Every file error names the file.

use std::path::{Path, PathBuf};

use crate::cloud::io::FormatError;

/// Errors of [`super::output::write_sequence`] and [`super::preview::write_preview`].
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("invalid sensor config: {0}")]
    InvalidSensor(String),
    #[error("frames must be at least 1, got 0")]
    NoFrames,
    #[error(
        "{frames} frames need {time:.1} s of driving ({} frame intervals at {rate_hz} Hz) but \
         world '{world}' drives its {length:.1} m route {speed} in {route_time:.1} s: at most \
         {max_frames} frames",
        frames - 1
    )]
    RouteTooShort {
        world: String,
        frames: usize,
        /// Time of the last frame asked for (s).
        time: f64,
        length: f64,
        /// Time to drive the whole route (s).
        route_time: f64,
        /// How the route is driven ("at 10 m/s", "by its speed profile, 0.0–13.2 m/s").
        speed: String,
        rate_hz: f64,
        max_frames: usize,
    },
    #[error(
        "{}: output directory exists and is not empty; refusing to write into it so as not to \
         overwrite anything (choose a new or empty directory)",
        path.display()
    )]
    OutputNotEmpty { path: PathBuf },
    #[error("{}: output path exists and is not a directory", path.display())]
    OutputNotADirectory { path: PathBuf },
    #[error("invalid preview: {0}")]
    InvalidPreview(String),
    #[error("{}: {error}", path.display())]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{}: {reason}", path.display())]
    Encode { path: PathBuf, reason: String },
    #[error(transparent)]
    Format(#[from] FormatError),
}

impl SimError {
    pub fn io(path: &Path, error: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            error,
        }
    }
}
