//! One model file: loading it into ONNX Runtime sessions, checking it against the model contract
//! (DESIGN §5), running a batch, and turning its `cholesky` output into covariances.
//!
//! Contract: input `points` float32 [B, N, 3] (N fixed, equal to `scancov.num_points`), output
//! `cholesky` float32 [B, 6, 6], lower-triangular with a positive diagonal, SI units, sensor frame,
//! tangent order (ρ; φ), and optionally `outlier_probability` float32 [B] in [0, 1] (a two-part
//! model, DESIGN §4). A v2 model may take a second input `scan_prior_cholesky` float32 [B, 6, 6]:
//! the lower Cholesky factor of the scan prior P that [`crate::icp::ScanAnalysis`] computes from
//! the raw scan (SI units), so the network learns a correction to the scan-only information
//! instead of re-deriving normals from N sampled points (a departure from DESIGN §5's one input,
//! recorded there). Σ = L Lᵀ + Λ is formed here in f64 from the lower triangle only, so float32
//! rounding can never make a returned Σ indefinite: Λ = diag(`scancov.floor`) for a model that
//! declares it (v2), εI (ε = [`EPSILON`]) for one that does not.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::Matrix6;
use ort::environment::Environment;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef};
use serde::Serialize;
use sha2::{Digest, Sha256};

use crate::cloud::preprocess::Preprocess;
use crate::geometry::Cov6;

/// Added to the diagonal of every Σ = L Lᵀ (DESIGN §5).
pub const EPSILON: f64 = 1e-12;

pub const INPUT: &str = "points";
/// The optional second input (chol P of the scan prior).
pub const INPUT_PRIOR: &str = "scan_prior_cholesky";
pub const OUTPUT: &str = "cholesky";
/// The optional second output of a two-part model.
pub const OUTPUT_OUTLIER: &str = "outlier_probability";

pub const KEY_SCENARIO: &str = "scancov.scenario";
pub const KEY_ARCH: &str = "scancov.arch";
pub const KEY_TRAINED_ON: &str = "scancov.trained_on";
pub const KEY_LABEL_SPEC: &str = "scancov.label_spec";
pub const KEY_SENSOR: &str = "scancov.sensor";
/// JSON array of the 6 diagonal entries of Λ (m², m², m², rad², rad², rad²).
pub const KEY_FLOOR: &str = "scancov.floor";
pub const KEY_LOSS: &str = "scancov.loss";
/// JSON object, informational (already folded into the graph, never re-applied).
pub const KEY_CALIBRATION: &str = "scancov.calibration";
/// The scan prior's definition (informational; the input's presence is what counts).
pub const KEY_PRIOR: &str = "scancov.prior";

/// Λ = diag(floor), added to every L Lᵀ. Models without `scancov.floor` get εI.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Floor(pub [f64; 6]);

impl Default for Floor {
    fn default() -> Self {
        Floor([EPSILON; 6])
    }
}

impl Floor {
    /// Parses `scancov.floor`: six finite values > 0.
    pub fn parse(text: &str) -> Result<Floor, String> {
        let values: Vec<f64> = serde_json::from_str(text)
            .map_err(|e| format!("{KEY_FLOOR} is not a JSON array of numbers: {e}"))?;
        let values: [f64; 6] = values
            .try_into()
            .map_err(|v: Vec<f64>| format!("{KEY_FLOOR} has {} values, expected 6", v.len()))?;
        if let Some(bad) = values.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
            return Err(format!(
                "{KEY_FLOOR} holds {bad}: every entry must be finite and > 0"
            ));
        }
        Ok(Floor(values))
    }
}
/// What a model file declares about itself, plus where it came from.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ModelInfo {
    pub name: String,
    pub version: u64,
    #[schema(value_type = String)]
    pub path: PathBuf,
    /// Hex sha256 of the file's bytes.
    pub sha256: String,
    pub size_bytes: u64,
    #[schema(value_type = Object)]
    pub preprocess: Preprocess,
    pub scenario: String,
    pub arch: String,
    pub trained_on: String,
    pub sensor: String,
    /// The LabelSpec of the training labels (a JSON object).
    pub label_spec: serde_json::Value,
    /// Λ added to every L Lᵀ.
    pub floor: Floor,
    /// The model has the `outlier_probability` output.
    pub outlier_probability: bool,
    /// The model takes the `scan_prior_cholesky` input (`scancov.prior` names its definition).
    pub scan_prior: Option<String>,
    /// `scancov.loss`, when declared.
    pub loss: Option<String>,
    /// `scancov.calibration` (JSON object), when declared.
    pub calibration: Option<serde_json::Value>,
}

/// How sessions are built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SessionOptions {
    /// Sessions per model version, each owned by one inference thread.
    pub sessions: usize,
    /// ONNX Runtime intra-op threads per session; 0 lets ONNX Runtime choose (one per core).
    pub intra_op_threads: usize,
}

impl Default for SessionOptions {
    fn default() -> Self {
        Self {
            sessions: 1,
            intra_op_threads: 0,
        }
    }
}

/// A model file that does not load or does not follow the contract.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("reading {path}: {message}")]
    Io { path: PathBuf, message: String },
    #[error("ONNX Runtime cannot load {path}: {message}")]
    Load { path: PathBuf, message: String },
    #[error("{path} does not follow the model contract: {message}")]
    Contract { path: PathBuf, message: String },
    #[error("{path} failed the probe: {message}")]
    Probe { path: PathBuf, message: String },
}

/// Hex sha256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// A loaded model: its description and `options.sessions` sessions over the same bytes.
pub struct LoadedModel {
    pub info: ModelInfo,
    pub sessions: Vec<Session>,
}

/// Builds sessions from a model file's `bytes` (read once by the caller, so the hash, the checks
/// and the sessions all see the same content) and checks the contract.
pub fn load(
    env: &Environment,
    name: &str,
    version: u64,
    path: &Path,
    bytes: &[u8],
    options: SessionOptions,
) -> Result<LoadedModel, ModelError> {
    let load_err = |message: String| ModelError::Load {
        path: path.to_path_buf(),
        message,
    };
    let contract = |message: String| ModelError::Contract {
        path: path.to_path_buf(),
        message,
    };
    let mut sessions = Vec::with_capacity(options.sessions.max(1));
    for _ in 0..options.sessions.max(1) {
        let builder = Session::builder(env).map_err(|e| load_err(e.to_string()))?;
        let mut builder = builder
            .with_intra_threads(options.intra_op_threads)
            .map_err(|e| load_err(e.to_string()))?;
        sessions.push(
            builder
                .commit_from_memory(bytes)
                .map_err(|e| load_err(e.to_string()))?,
        );
    }
    let session = &sessions[0];
    let props = metadata(session).map_err(|e| load_err(format!("reading metadata: {e}")))?;
    let preprocess = Preprocess::from_metadata(&props).map_err(contract)?;
    let io = check_io(session, preprocess.num_points).map_err(contract)?;
    let text = |key: &str| -> Result<String, ModelError> {
        props
            .get(key)
            .map(|v| v.trim().to_string())
            .filter(|v| !v.is_empty())
            .ok_or_else(|| contract(format!("model metadata lacks {key}")))
    };
    let label_spec: serde_json::Value = serde_json::from_str(&text(KEY_LABEL_SPEC)?)
        .map_err(|e| contract(format!("{KEY_LABEL_SPEC} is not JSON: {e}")))?;
    if !label_spec.is_object() {
        return Err(contract(format!("{KEY_LABEL_SPEC} is not a JSON object")));
    }
    let optional = |key: &str| props.get(key).map(|v| v.trim()).filter(|v| !v.is_empty());
    let floor = optional(KEY_FLOOR)
        .map(Floor::parse)
        .transpose()
        .map_err(contract)?
        .unwrap_or_default();
    let calibration = optional(KEY_CALIBRATION)
        .map(
            |text| match serde_json::from_str::<serde_json::Value>(text) {
                Ok(v) if v.is_object() => Ok(v),
                Ok(_) => Err(format!("{KEY_CALIBRATION} is not a JSON object")),
                Err(e) => Err(format!("{KEY_CALIBRATION} is not JSON: {e}")),
            },
        )
        .transpose()
        .map_err(contract)?;
    let info = ModelInfo {
        name: name.to_string(),
        version,
        path: path.to_path_buf(),
        sha256: sha256_hex(bytes),
        size_bytes: bytes.len() as u64,
        preprocess,
        scenario: text(KEY_SCENARIO)?,
        arch: text(KEY_ARCH)?,
        trained_on: text(KEY_TRAINED_ON)?,
        sensor: text(KEY_SENSOR)?,
        label_spec,
        floor,
        outlier_probability: io.outlier_probability,
        scan_prior: io
            .scan_prior
            .then(|| optional(KEY_PRIOR).unwrap_or("undeclared").to_string()),
        loss: optional(KEY_LOSS).map(str::to_string),
        calibration,
    };
    Ok(LoadedModel { info, sessions })
}

fn metadata(session: &Session) -> Result<HashMap<String, String>, String> {
    let meta = session.metadata().map_err(|e| e.to_string())?;
    let keys = meta.custom_keys().map_err(|e| e.to_string())?;
    Ok(keys
        .into_iter()
        .filter_map(|k| meta.custom(&k).map(|v| (k, v)))
        .collect())
}

/// What [`check_io`] found beyond the required input and output.
struct Io {
    scan_prior: bool,
    outlier_probability: bool,
}

/// The float32 input `points` [B, N, 3] (and optionally `scan_prior_cholesky` [B, 6, 6]), the
/// float32 output `cholesky` [B, 6, 6] and optionally the float32 output `outlier_probability` [B].
fn check_io(session: &Session, n: usize) -> Result<Io, String> {
    let describe = |dims: &[i64]| {
        let d: Vec<String> = dims
            .iter()
            .map(|&d| if d < 0 { "?".into() } else { d.to_string() })
            .collect();
        format!("[{}]", d.join(", "))
    };
    let check = |outlet: &ort::value::Outlet, what: &str, want: &str, dims: [i64; 2]| {
        if outlet.name() != want {
            return Err(format!(
                "the {what} is named `{}`, expected `{want}`",
                outlet.name()
            ));
        }
        let dtype = outlet.dtype();
        if dtype.tensor_type() != Some(TensorElementType::Float32) {
            return Err(format!("{what} `{want}` is not a float32 tensor"));
        }
        let shape = dtype.tensor_shape().map(|s| s.to_vec()).unwrap_or_default();
        let fits = shape.len() == 3
            && shape[1..]
                .iter()
                .zip(dims)
                .all(|(&have, want)| have == want || have < 0);
        if !fits {
            return Err(format!(
                "{what} `{want}` has shape {}, expected [batch, {}, {}]",
                describe(&shape),
                dims[0],
                dims[1]
            ));
        }
        Ok(())
    };
    let scan_prior = match session.inputs() {
        [input] => {
            check(input, "input", INPUT, [n as i64, 3])?;
            false
        }
        [input, prior] => {
            check(input, "input", INPUT, [n as i64, 3])?;
            check(prior, "second input", INPUT_PRIOR, [6, 6])?;
            true
        }
        other => {
            return Err(format!(
                "expected the input `{INPUT}` and optionally `{INPUT_PRIOR}`, found {} inputs",
                other.len()
            ));
        }
    };
    let outputs = session.outputs();
    let names: Vec<&str> = outputs.iter().map(|o| o.name()).collect();
    let Some(cholesky) = outputs.iter().find(|o| o.name() == OUTPUT) else {
        return Err(format!("expected the output `{OUTPUT}`, found {names:?}"));
    };
    check(cholesky, "output", OUTPUT, [6, 6])?;
    let rest: Vec<&ort::value::Outlet> = outputs.iter().filter(|o| o.name() != OUTPUT).collect();
    let outlier_probability = match rest.as_slice() {
        [] => false,
        [p] if p.name() == OUTPUT_OUTLIER => {
            let dtype = p.dtype();
            if dtype.tensor_type() != Some(TensorElementType::Float32) {
                return Err(format!("output `{OUTPUT_OUTLIER}` is not a float32 tensor"));
            }
            let shape = dtype.tensor_shape().map(|s| s.to_vec()).unwrap_or_default();
            if shape.len() != 1 {
                return Err(format!(
                    "output `{OUTPUT_OUTLIER}` has shape {}, expected [batch]",
                    describe(&shape)
                ));
            }
            true
        }
        other => {
            let names: Vec<&str> = other.iter().map(|o| o.name()).collect();
            return Err(format!(
                "unexpected outputs {names:?}: a model has `{OUTPUT}` and optionally \
                 `{OUTPUT_OUTLIER}`"
            ));
        }
    };
    Ok(Io {
        scan_prior,
        outlier_probability,
    })
}

/// One batch item's raw outputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawOutput {
    /// L, row-major 6×6.
    pub cholesky: [f32; 36],
    /// Present when the model has `outlier_probability`.
    pub outlier_probability: Option<f32>,
}

/// One batch item's answer, as every caller serves it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelAnswer {
    /// Σ = L Lᵀ + Λ, sensor frame, SI units.
    pub covariance: Cov6,
    /// p in [0, 1], for a two-part model.
    pub outlier_probability: Option<f64>,
}

/// Σ = L Lᵀ + Λ and a checked p: the one place raw outputs become an answer. A bad factor (see
/// [`covariance_from_cholesky`]) or a p that is not finite or outside [0, 1] is an error naming it.
pub fn answer(raw: &RawOutput, floor: &Floor) -> Result<ModelAnswer, String> {
    let covariance = covariance_from_cholesky(&raw.cholesky, floor)?;
    let outlier_probability = match raw.outlier_probability {
        None => None,
        Some(p) if p.is_finite() && (0.0..=1.0).contains(&p) => Some(p as f64),
        Some(p) => {
            return Err(format!(
                "model output {OUTPUT_OUTLIER} = {p} is not a probability in [0, 1]"
            ));
        }
    };
    Ok(ModelAnswer {
        covariance,
        outlier_probability,
    })
}

/// Runs `points` (B·N·3 floats, batch-major) through `session`; one L (36 floats, row-major) per
/// batch item, with p when the model has `outlier_probability`. `priors` holds B·36 floats (chol P
/// of each item, [`crate::icp::ScanAnalysis::prior_cholesky`]) for a model with the
/// `scan_prior_cholesky` input and is empty otherwise.
pub fn infer(
    session: &mut Session,
    points: &[f32],
    priors: &[f32],
    n: usize,
) -> Result<Vec<RawOutput>, String> {
    let per = n * 3;
    if per == 0 || !points.len().is_multiple_of(per) {
        return Err(format!(
            "{} floats are not a whole batch of {n}×3",
            points.len()
        ));
    }
    let batch = points.len() / per;
    let wants_prior = session.inputs().len() == 2;
    if wants_prior == priors.is_empty() || (wants_prior && priors.len() != 36 * batch) {
        return Err(format!(
            "the model {} `{INPUT_PRIOR}`, given {} floats for a batch of {batch}",
            if wants_prior {
                "takes"
            } else {
                "does not take"
            },
            priors.len()
        ));
    }
    let input = TensorRef::from_array_view(([batch, n, 3], points)).map_err(|e| e.to_string())?;
    let outputs = if wants_prior {
        let prior =
            TensorRef::from_array_view(([batch, 6, 6], priors)).map_err(|e| e.to_string())?;
        session.run(ort::inputs![INPUT => input, INPUT_PRIOR => prior])
    } else {
        session.run(ort::inputs![INPUT => input])
    }
    .map_err(|e| e.to_string())?;
    let (shape, data) = outputs[OUTPUT]
        .try_extract_tensor::<f32>()
        .map_err(|e| format!("output `{OUTPUT}`: {e}"))?;
    if **shape != [batch as i64, 6, 6] {
        return Err(format!(
            "output `{OUTPUT}` has shape {:?} for a batch of {batch}, expected [{batch}, 6, 6]",
            &**shape
        ));
    }
    let probabilities = match outputs.get(OUTPUT_OUTLIER) {
        None => None,
        Some(value) => {
            let (shape, p) = value
                .try_extract_tensor::<f32>()
                .map_err(|e| format!("output `{OUTPUT_OUTLIER}`: {e}"))?;
            if **shape != [batch as i64] {
                return Err(format!(
                    "output `{OUTPUT_OUTLIER}` has shape {:?} for a batch of {batch}, expected \
                     [{batch}]",
                    &**shape
                ));
            }
            Some(p.to_vec())
        }
    };
    Ok(data
        .chunks_exact(36)
        .enumerate()
        .map(|(i, c)| RawOutput {
            cholesky: c.try_into().expect("36 floats"),
            outlier_probability: probabilities.as_ref().map(|p| p[i]),
        })
        .collect())
}

/// Σ = L Lᵀ + Λ in f64 from the lower triangle of `l` (row-major 6×6). A non-finite entry in the
/// lower triangle or a diagonal ≤ 0 is an error naming the entry, never a covariance.
pub fn covariance_from_cholesky(l: &[f32; 36], floor: &Floor) -> Result<Cov6, String> {
    let mut m = Matrix6::<f64>::zeros();
    for i in 0..6 {
        for j in 0..=i {
            let v = l[6 * i + j];
            if !v.is_finite() {
                return Err(format!("model output L[{i}][{j}] = {v} is not finite"));
            }
            m[(i, j)] = v as f64;
        }
        if l[7 * i] <= 0.0 {
            return Err(format!(
                "model output L[{i}][{i}] = {} is not positive",
                l[7 * i]
            ));
        }
    }
    let mut sigma = m * m.transpose();
    for i in 0..6 {
        sigma[(i, i)] += floor.0[i];
    }
    // Exactly symmetric (the product already is up to rounding order).
    for i in 0..6 {
        for j in 0..i {
            let v = 0.5 * (sigma[(i, j)] + sigma[(j, i)]);
            sigma[(i, j)] = v;
            sigma[(j, i)] = v;
        }
    }
    Ok(sigma)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn covariance_uses_the_lower_triangle_and_rejects_bad_factors() {
        let mut l = [0.0f32; 36];
        for i in 0..6 {
            l[7 * i] = 0.5 + i as f32;
        }
        l[6] = 0.25; // L[1][0]
        l[1] = 99.0; // upper triangle: ignored
        let eps = Floor::default();
        let s = covariance_from_cholesky(&l, &eps).unwrap();
        assert!((s[(0, 0)] - (0.25 + EPSILON)).abs() < 1e-15);
        assert!((s[(1, 0)] - 0.125).abs() < 1e-15);
        assert_eq!(s[(1, 0)], s[(0, 1)]);
        assert!((s[(1, 1)] - (0.0625 + 2.25 + EPSILON)).abs() < 1e-12);
        assert!(s.cholesky().is_some());

        let mut bad = l;
        bad[14] = -1.0;
        let e = covariance_from_cholesky(&bad, &eps).unwrap_err();
        assert!(e.contains("L[2][2]") && e.contains("not positive"), "{e}");
        let mut bad = l;
        bad[12] = f32::NAN;
        let e = covariance_from_cholesky(&bad, &eps).unwrap_err();
        assert!(e.contains("L[2][0]") && e.contains("not finite"), "{e}");
        let mut zero = l;
        zero[0] = 0.0;
        assert!(covariance_from_cholesky(&zero, &eps).is_err());
    }

    #[test]
    fn the_declared_floor_is_added_and_probabilities_are_checked() {
        let mut l = [0.0f32; 36];
        for i in 0..6 {
            l[7 * i] = 1e-3;
        }
        let floor = Floor::parse("[1e-6, 1e-6, 1e-6, 1e-8, 1e-8, 1e-8]").unwrap();
        let raw = RawOutput {
            cholesky: l,
            outlier_probability: Some(0.25),
        };
        let a = answer(&raw, &floor).unwrap();
        let l2 = (1e-3f32 as f64).powi(2);
        assert!((a.covariance[(0, 0)] - (l2 + 1e-6)).abs() < 1e-18);
        assert!((a.covariance[(5, 5)] - (l2 + 1e-8)).abs() < 1e-18);
        assert_eq!(a.outlier_probability, Some(0.25));
        let without = answer(
            &RawOutput {
                outlier_probability: None,
                ..raw
            },
            &Floor::default(),
        )
        .unwrap();
        assert_eq!(without.outlier_probability, None);
        assert!((without.covariance[(0, 0)] - (l2 + EPSILON)).abs() < 1e-18);
        for bad in [1.5f32, -0.1, f32::NAN, f32::INFINITY] {
            let e = answer(
                &RawOutput {
                    outlier_probability: Some(bad),
                    ..raw
                },
                &floor,
            )
            .unwrap_err();
            assert!(e.contains("outlier_probability"), "{e}");
        }
        for text in [
            "[1e-6]",
            "{}",
            "[1e-6, 1e-6, 1e-6, 1e-8, 1e-8, 0]",
            "[1,2,3,4,5,NaN]",
        ] {
            assert!(Floor::parse(text).is_err(), "{text}");
        }
    }

    #[test]
    fn sha256_is_the_standard_digest() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
