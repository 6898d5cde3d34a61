//! What a job asks for. One queue serves every batch workload; `kind` says which.

use std::fmt;
use std::path::{Component, Path, PathBuf};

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

    /// The spec with its paths re-rooted for a worker whose data root or model repository is
    /// mounted elsewhere than the API node's (`scancov worker --data-root --models`): the
    /// sequence directory becomes `data_root/<sequence>` (the name the client gave, which the API
    /// node checked stays inside its data root; refused here unless it is a plain relative
    /// path), the pinned model's repository `models`. `None` keeps a path as the API node
    /// resolved it.
    pub fn relocated(
        &self,
        data_root: Option<&Path>,
        models: Option<&Path>,
    ) -> Result<JobSpec, String> {
        let sequence_dir = |name: &str, resolved: &Path| -> Result<PathBuf, String> {
            let Some(root) = data_root else {
                return Ok(resolved.to_path_buf());
            };
            let relative = Path::new(name);
            if name.is_empty()
                || !relative
                    .components()
                    .all(|c| matches!(c, Component::Normal(_)))
            {
                return Err(format!(
                    "sequence {name:?} is not a path relative to the data root"
                ));
            }
            Ok(root.join(relative))
        };
        Ok(match self {
            JobSpec::Labelling(job) => JobSpec::Labelling(LabellingJob {
                sequence_dir: sequence_dir(&job.sequence, &job.sequence_dir)?,
                ..job.clone()
            }),
            JobSpec::Evaluation(job) => {
                let mut job = job.clone();
                job.sequence_dir = sequence_dir(&job.sequence, &job.sequence_dir)?;
                if let Some(models) = models {
                    job.model.root = models.to_path_buf();
                }
                JobSpec::Evaluation(job)
            }
        })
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labelling::Scenario;

    fn labelling(sequence: &str) -> JobSpec {
        JobSpec::Labelling(LabellingJob {
            sequence: sequence.into(),
            sequence_dir: PathBuf::from("/api-node/data").join(sequence),
            frame_start: 0,
            frame_end: 4,
            stride: 1,
            skipped: vec![],
            label: LabelSpec::new(Scenario::Slam),
        })
    }

    fn dir(spec: &JobSpec) -> &Path {
        match spec {
            JobSpec::Labelling(job) => &job.sequence_dir,
            JobSpec::Evaluation(job) => &job.sequence_dir,
        }
    }

    #[test]
    fn a_worker_re_roots_the_sequence_under_its_own_data_root() {
        let spec = labelling("kitti/00");
        let here = spec
            .relocated(Some(Path::new("/mnt/shared")), None)
            .unwrap();
        assert_eq!(dir(&here), Path::new("/mnt/shared/kitti/00"));
        assert_eq!(
            spec.relocated(None, None).unwrap(),
            spec,
            "no root: as resolved"
        );
        for bad in ["../etc", "/abs", "a/../../b", ""] {
            let err = labelling(bad)
                .relocated(Some(Path::new("/mnt/shared")), None)
                .unwrap_err();
            assert!(
                err.contains("not a path relative to the data root"),
                "{bad}: {err}"
            );
        }
    }
}
