//! One evaluation (paper §IV-D, Table III): ICP poses from [`crate::odometry`] over a sequence
//! → each scan's covariance from a pinned model → the EKF with per-frame and with fixed
//! covariance → APE/RPE per window against the sequence's reference poses (poses.txt) and the
//! improvement of per-frame over fixed. Synchronous; the `evaluation` job kind and `scancov
//! evaluate` run it.
//!
//! Protocol (DESIGN §4, paper §IV-D): the fixed baseline is the per-sequence mean of the
//! predicted covariances; the filter's process noise is tuned once on the baseline — a grid
//! of decades of the jerk and angular-jerk densities ([`TUNING_GRID`]), keeping the pair with the lowest
//! mean window APE + RPE RMSE of the *fixed* run — and reused unchanged for the per-frame run
//! (with `tune: false`, [`FilterConfig::default`] serves both). Tuning reads the reference, as
//! the paper's does; the improvement is therefore measured against a baseline given its best
//! hyper-parameters. Windows are non-overlapping, `window` frames, each
//! aligned at its own origin; the summary is the mean over windows of each window's APE and RPE
//! (translation, delta 1 frame) RMSE. The raw odometry is evaluated the same way, as a third
//! row. Sequences without times.txt are taken at 10 Hz.

mod job;
mod plot;
mod result;
mod run;
mod tune;

pub use job::{DEFAULT_WINDOW, EvaluationError, EvaluationJob, MAX_MAP_FRAMES, ModelPin};
pub use plot::{Plot, plot};
pub use result::{
    EvaluationOutput, EvaluationResult, EvaluationSeries, Improvement, ProcessNoiseUsed, RunResult,
    StageSeconds, WholeTrajectory, WindowImprovement,
};
pub use run::{OUTLIER_GATE, P_GATED, run};
pub use tune::TUNING_GRID;
