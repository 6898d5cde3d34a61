//! What a job asks for. One queue serves every batch workload; `kind` says which.

use std::fmt;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::evaluation::EvaluationJob;
use crate::labelling::LabelSpec;
pub use crate::store::jobs::JobState;

/// Default frame stride of a labelling job (paper: every 50th scan).
pub const DEFAULT_STRIDE: usize = 50;

/// A labelling job over one sequence: frames `frame_start, frame_start + stride, … < frame_end`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LabellingJob {
    /// The sequence as the client named it (relative to the data root for the server).
    pub sequence: String,
    /// The directory it resolved to.
    #[schema(value_type = String)]
    pub sequence_dir: PathBuf,
    pub frame_start: usize,
    pub frame_end: usize,
    pub stride: usize,
    /// Frames of the range left out because their map window holds no other scan (frame 0 in
    /// the `slam` scenario).
    #[serde(default)]
    pub skipped: Vec<usize>,
    pub label: LabelSpec,
}

impl LabellingJob {
    /// The frames to label: the strided range without [`LabellingJob::skipped`].
    pub fn frames(&self) -> impl Iterator<Item = usize> + '_ {
        (self.frame_start..self.frame_end)
            .step_by(self.stride.max(1))
            .filter(|f| !self.skipped.contains(f))
    }
}

/// The spec stored with a job, tagged by kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum JobSpec {
    Labelling(LabellingJob),
    /// Odometry → covariances → EKF → APE/RPE of one sequence: a single work item.
    Evaluation(EvaluationJob),
}

impl JobSpec {
    pub fn kind(&self) -> JobKind {
        match self {
            JobSpec::Labelling(_) => JobKind::Labelling,
            JobSpec::Evaluation(_) => JobKind::Evaluation,
        }
    }

    /// The work items: one per frame for labelling, one (item 0) for an evaluation.
    pub fn items(&self) -> Vec<i64> {
        match self {
            JobSpec::Labelling(job) => job.frames().map(|f| f as i64).collect(),
            JobSpec::Evaluation(_) => vec![0],
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JobKind {
    Labelling,
    Evaluation,
}

impl JobKind {
    pub fn as_str(self) -> &'static str {
        match self {
            JobKind::Labelling => "labelling",
            JobKind::Evaluation => "evaluation",
        }
    }
}

impl fmt::Display for JobKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}
