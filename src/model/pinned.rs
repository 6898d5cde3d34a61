//! One pinned model version, run synchronously over many scans: what evaluations and filter
//! requests that predict a whole sequence use (DESIGN §5: "Jobs and evaluations pin the version
//! they started with").
//!
//! The file `<root>/<name>/<version>/model.onnx` is read once and its sha256 compared with the
//! pinned one, so a file replaced after pinning is refused rather than silently used.

use std::path::Path;

use rayon::prelude::*;

use super::onnx::{self, LoadedModel, ModelAnswer, ModelError, ModelInfo, SessionOptions};
use super::repository::MODEL_FILE;
use crate::cloud::PointCloud;
use crate::cloud::preprocess::{MIN_SCAN_POINTS, PreprocessError};
use crate::icp::ScanAnalysis;

/// Scans per ONNX Runtime run.
const BATCH: usize = 16;

/// Why a pinned prediction failed.
#[derive(Debug, thiserror::Error)]
pub enum PinnedError {
    #[error(transparent)]
    Runtime(#[from] super::runtime::RuntimeError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(
        "model {name} v{version} changed on disk since it was pinned (sha256 {found}, pinned \
         {pinned})"
    )]
    Changed {
        name: String,
        version: u64,
        pinned: String,
        found: String,
    },
    #[error("scan {index}: {source}")]
    Scan {
        index: usize,
        source: PreprocessError,
    },
    #[error("scan {index}: model output: {message}")]
    Output { index: usize, message: String },
    #[error("ONNX Runtime failed: {0}")]
    Infer(String),
}

/// A loaded model version with one session.
pub struct PinnedModel {
    model: LoadedModel,
}

/// One scan's model inputs: its preprocessed points, and chol P for a model with the prior input.
type ItemInputs = (Vec<[f32; 3]>, Option<[f32; 36]>);

impl PinnedModel {
    /// Loads `root/name/version/model.onnx`, refusing it unless its sha256 is `sha256`.
    pub fn open(root: &Path, name: &str, version: u64, sha256: &str) -> Result<Self, PinnedError> {
        let env = super::runtime::environment(None)?;
        let path = root.join(name).join(version.to_string()).join(MODEL_FILE);
        let bytes = std::fs::read(&path).map_err(|e| ModelError::Io {
            path: path.clone(),
            message: e.to_string(),
        })?;
        let found = onnx::sha256_hex(&bytes);
        if found != sha256 {
            return Err(PinnedError::Changed {
                name: name.into(),
                version,
                pinned: sha256.into(),
                found,
            });
        }
        let options = SessionOptions {
            sessions: 1,
            intra_op_threads: 0,
        };
        let model = onnx::load(env, name, version, &path, &bytes, options)?;
        Ok(Self { model })
    }

    /// The highest version of `name` under `root`, pinned to its file's current sha256 (the
    /// CLI's choice; the server pins its serving version instead).
    pub fn latest(root: &Path, name: &str) -> Result<Self, PinnedError> {
        let versions = super::repository::scan(root)
            .remove(name)
            .unwrap_or_default();
        let Some((&version, path)) = versions.iter().next_back() else {
            return Err(PinnedError::Model(ModelError::Io {
                path: root.join(name),
                message: format!("no model named `{name}` (no {name}/<version>/{MODEL_FILE})"),
            }));
        };
        let bytes = std::fs::read(path).map_err(|e| ModelError::Io {
            path: path.clone(),
            message: e.to_string(),
        })?;
        Self::open(root, name, version, &onnx::sha256_hex(&bytes))
    }

    pub fn info(&self) -> &ModelInfo {
        &self.model.info
    }

    /// Σ (sensor frame, SI) and, for a two-part model, p of each scan, in order. `scan(i)` yields scan i; `progress(done)`
    /// follows each batch.
    pub fn predict<E>(
        &mut self,
        count: usize,
        scan: impl Fn(usize) -> Result<PointCloud, E> + Sync,
        mut progress: impl FnMut(usize),
    ) -> Result<Vec<ModelAnswer>, E>
    where
        E: From<PinnedError> + Send,
    {
        let preprocess = self.model.info.preprocess.clone();
        let n = preprocess.num_points;
        let mut out = Vec::with_capacity(count);
        for start in (0..count).step_by(BATCH) {
            let end = (start + BATCH).min(count);
            let with_prior = self.model.info.scan_prior.is_some();
            let inputs: Vec<ItemInputs> = (start..end)
                .into_par_iter()
                .map(|i| {
                    let cloud = scan(i)?;
                    let points = preprocess
                        .apply_counted(&cloud, MIN_SCAN_POINTS)
                        .map(|p| p.points)
                        .map_err(|source| PinnedError::Scan { index: i, source })?;
                    let prior = with_prior.then(|| ScanAnalysis::of(&cloud).prior_cholesky());
                    Ok((points, prior))
                })
                .collect::<Result<_, E>>()?;
            let flat: Vec<f32> = inputs
                .iter()
                .flat_map(|i| &i.0)
                .flatten()
                .copied()
                .collect();
            let priors: Vec<f32> = inputs
                .iter()
                .flat_map(|i| i.1.iter().flatten())
                .copied()
                .collect();
            let factors = onnx::infer(&mut self.model.sessions[0], &flat, &priors, n)
                .map_err(PinnedError::Infer)?;
            let floor = self.model.info.floor;
            for (offset, raw) in factors.iter().enumerate() {
                let answer = onnx::answer(raw, &floor).map_err(|message| PinnedError::Output {
                    index: start + offset,
                    message,
                })?;
                out.push(answer);
            }
            progress(end);
        }
        Ok(out)
    }
}
