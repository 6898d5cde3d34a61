//! The covariance models as Open Inference Protocol (KServe v2) models, transport-free: what a
//! model looks like (metadata, config), readiness, the repository index / load / unload, and
//! inference on tensors. gRPC (`api::grpc::inference`) and REST (`api::oip_http`) decode their
//! wire forms into [`Tensor`]s of little-endian bytes and render the answers back.
//!
//! A served model takes `points` FP32 [1, P, 3] or [1, P, 4] (x y z [intensity], any P: the
//! server preprocesses as the model's metadata declares) and optionally `pose` FP64 [1, 7]
//! (`[tx, ty, tz, qx, qy, qz, qw]`, world_from_sensor); it answers `covariance` FP64 [1, 6, 6]
//! (sensor frame, tangent order x y z roll pitch yaw), `covariance_world_axes` FP64 [1, 6, 6]
//! when a pose is given, and `outlier_probability` FP32 [1] when the model has that output. The
//! covariance is exactly the one `scancov.v1.CovarianceService/Predict` answers for the same
//! scan: the same use case computes it.

use std::time::Instant;

use super::covariance::{CovarianceService, PredictInput, pose_from_values};
use super::error::ServiceError;
use crate::model::repository::{ModelStatus, VersionState};
use crate::model::scan;

pub const SERVER_NAME: &str = "scancov";
/// The protocol extensions served.
pub const EXTENSIONS: &[&str] = &["model_repository", "binary_tensor_data"];
pub const PLATFORM: &str = "onnxruntime_onnx";
pub const BACKEND: &str = "onnxruntime";

pub const INPUT_POINTS: &str = "points";
pub const INPUT_POSE: &str = "pose";
pub const OUTPUT_COVARIANCE: &str = "covariance";
pub const OUTPUT_WORLD_AXES: &str = "covariance_world_axes";
pub const OUTPUT_OUTLIER: &str = "outlier_probability";

/// The tensor element types scancov's models use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    Fp32,
    Fp64,
}

impl DataType {
    /// The protocol's name (`FP32`).
    pub fn as_str(self) -> &'static str {
        match self {
            DataType::Fp32 => "FP32",
            DataType::Fp64 => "FP64",
        }
    }

    pub fn size(self) -> usize {
        match self {
            DataType::Fp32 => 4,
            DataType::Fp64 => 8,
        }
    }

    pub fn parse(text: &str) -> Option<DataType> {
        match text {
            "FP32" => Some(DataType::Fp32),
            "FP64" => Some(DataType::Fp64),
            _ => None,
        }
    }
}

/// One tensor of a model's signature; -1 in `shape`: any size.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorSpec {
    pub name: &'static str,
    pub datatype: DataType,
    pub shape: Vec<i64>,
    /// An input a request may leave out.
    pub optional: bool,
}

/// A model as the protocol describes it.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelView {
    pub name: String,
    /// Every version in the repository (the serving one answers).
    pub versions: Vec<String>,
    pub inputs: Vec<TensorSpec>,
    pub outputs: Vec<TensorSpec>,
    /// The model's `scancov.*` properties (JSON text where structured) and its sha256.
    pub parameters: Vec<(String, String)>,
}

/// A tensor on the wire: its declared type and shape and its data as little-endian row-major
/// bytes (a transport converts typed or JSON data to this form).
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    pub name: String,
    pub datatype: String,
    pub shape: Vec<i64>,
    pub data: Vec<u8>,
}

impl Tensor {
    fn f64s(name: &str, shape: Vec<i64>, values: &[f64]) -> Tensor {
        Tensor {
            name: name.into(),
            datatype: DataType::Fp64.as_str().into(),
            shape,
            data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }

    /// The elements as numbers (for the JSON `data` form); `None` for a type scancov does not
    /// produce.
    pub fn values(&self) -> Option<Vec<f64>> {
        match DataType::parse(&self.datatype)? {
            DataType::Fp32 => Some(
                self.data
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().expect("4")) as f64)
                    .collect(),
            ),
            DataType::Fp64 => Some(
                self.data
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().expect("8")))
                    .collect(),
            ),
        }
    }
}

/// One inference request.
#[derive(Debug, Clone)]
pub struct InferRequest {
    pub model: String,
    /// Empty: the serving version.
    pub version: String,
    pub inputs: Vec<Tensor>,
    /// Empty: every output this request has.
    pub outputs: Vec<String>,
    pub deadline: Option<Instant>,
}

/// Its answer: the outputs in the order requested (or the model's order).
#[derive(Debug, Clone)]
pub struct InferResponse {
    pub model: String,
    pub version: String,
    pub outputs: Vec<Tensor>,
}

/// One row of the repository index.
#[derive(Debug, Clone, PartialEq)]
pub struct IndexEntry {
    pub name: String,
    pub version: String,
    /// `READY` or `UNAVAILABLE` (Triton's words).
    pub state: &'static str,
    pub reason: String,
}

/// The protocol's view of the covariance service.
#[derive(Clone)]
pub struct InferenceService {
    pub covariance: CovarianceService,
}

fn shape_text(shape: &[i64]) -> String {
    let dims: Vec<String> = shape.iter().map(i64::to_string).collect();
    format!("[{}]", dims.join(", "))
}

/// Elements of `shape`, refusing negative dimensions and overflow.
fn elements(name: &str, shape: &[i64]) -> Result<usize, ServiceError> {
    shape.iter().try_fold(1usize, |n, &d| {
        let d = usize::try_from(d).map_err(|_| {
            ServiceError::invalid(format!(
                "input `{name}` has a negative dimension in its shape {}",
                shape_text(shape)
            ))
        })?;
        n.checked_mul(d).ok_or_else(|| {
            ServiceError::invalid(format!(
                "input `{name}`: shape {} overflows",
                shape_text(shape)
            ))
        })
    })
}

/// Checks `t`'s type and that its data holds exactly its shape's elements.
fn checked(t: &Tensor, want: DataType) -> Result<&[u8], ServiceError> {
    if DataType::parse(&t.datatype) != Some(want) {
        return Err(ServiceError::invalid(format!(
            "input `{}` must be {}, got datatype {:?}",
            t.name,
            want.as_str(),
            t.datatype
        )));
    }
    let n = elements(&t.name, &t.shape)?;
    let bytes = n.saturating_mul(want.size());
    if t.data.len() != bytes {
        return Err(ServiceError::invalid(format!(
            "input `{}`: shape {} of {} needs {bytes} bytes of data, got {}",
            t.name,
            shape_text(&t.shape),
            want.as_str(),
            t.data.len()
        )));
    }
    Ok(&t.data)
}

impl InferenceService {
    /// `name` (empty is refused: the protocol names every model).
    fn status(&self, name: &str) -> Result<ModelStatus, ServiceError> {
        if name.is_empty() {
            return Err(ServiceError::invalid("the model name is empty"));
        }
        self.covariance.get_model(name)
    }

    /// Refuses a `version` that is not the serving one.
    fn check_version(status: &ModelStatus, version: &str) -> Result<(), ServiceError> {
        if version.is_empty() {
            return Ok(());
        }
        let v: u64 = version.parse().map_err(|_| {
            ServiceError::invalid(format!(
                "model version {version:?} is not a number (versions are the repository's \
                 integer directories)"
            ))
        })?;
        if !status.versions.iter().any(|r| r.version == v) {
            let known: Vec<String> = status
                .versions
                .iter()
                .map(|r| r.version.to_string())
                .collect();
            return Err(ServiceError::NotFound(format!(
                "model `{}` has no version {v} (versions: {})",
                status.name,
                if known.is_empty() {
                    "none".into()
                } else {
                    known.join(", ")
                }
            )));
        }
        if status.serving_version != Some(v) {
            return Err(ServiceError::Unavailable(format!(
                "model `{}` version {v} is not serving ({}); scancov serves one version per \
                 model, the highest that loads",
                status.name,
                match status.serving_version {
                    Some(s) => format!("version {s} serves"),
                    None => "no version serves".into(),
                }
            )));
        }
        Ok(())
    }

    /// Metadata of `name` (at `version`, empty: the serving one).
    pub fn model(&self, name: &str, version: &str) -> Result<ModelView, ServiceError> {
        let status = self.status(name)?;
        if !version.is_empty() {
            Self::check_version(&status, version)?;
        }
        let mut outputs = vec![
            TensorSpec {
                name: OUTPUT_COVARIANCE,
                datatype: DataType::Fp64,
                shape: vec![1, 6, 6],
                optional: false,
            },
            TensorSpec {
                name: OUTPUT_WORLD_AXES,
                datatype: DataType::Fp64,
                shape: vec![1, 6, 6],
                optional: true,
            },
        ];
        let mut parameters = Vec::new();
        if let Some(info) = &status.serving {
            if info.outlier_probability {
                outputs.push(TensorSpec {
                    name: OUTPUT_OUTLIER,
                    datatype: DataType::Fp32,
                    shape: vec![1],
                    optional: false,
                });
            }
            let p = &info.preprocess;
            parameters = vec![
                ("scancov.sha256".into(), info.sha256.clone()),
                ("scancov.scenario".into(), info.scenario.clone()),
                ("scancov.arch".into(), info.arch.clone()),
                ("scancov.trained_on".into(), info.trained_on.clone()),
                ("scancov.sensor".into(), info.sensor.clone()),
                ("scancov.num_points".into(), p.num_points.to_string()),
                ("scancov.max_range".into(), p.max_range.to_string()),
                ("scancov.preprocess".into(), json(p)),
                ("scancov.floor".into(), json(&info.floor.0)),
                ("scancov.label_spec".into(), json(&info.label_spec)),
            ];
            if let Some(loss) = &info.loss {
                parameters.push(("scancov.loss".into(), loss.clone()));
            }
            if let Some(prior) = &info.scan_prior {
                parameters.push(("scancov.prior".into(), prior.clone()));
            }
            if let Some(c) = &info.calibration {
                parameters.push(("scancov.calibration".into(), json(c)));
            }
        }
        Ok(ModelView {
            name: status.name.clone(),
            versions: status
                .versions
                .iter()
                .map(|v| v.version.to_string())
                .collect(),
            inputs: vec![
                TensorSpec {
                    name: INPUT_POINTS,
                    datatype: DataType::Fp32,
                    shape: vec![1, -1, -1],
                    optional: false,
                },
                TensorSpec {
                    name: INPUT_POSE,
                    datatype: DataType::Fp64,
                    shape: vec![1, 7],
                    optional: true,
                },
            ],
            outputs,
            parameters,
        })
    }

    /// The model serves (at `version`, if given). An unknown model is NOT_FOUND.
    pub fn model_ready(&self, name: &str, version: &str) -> Result<bool, ServiceError> {
        let status = self.status(name)?;
        Ok(status.ready && Self::check_version(&status, version).is_ok())
    }

    /// Every model of the repository serves a version (an unloaded one counts as not ready).
    pub fn server_ready(&self) -> bool {
        let models = self.covariance.list_models();
        !models.is_empty() && models.iter().all(|m| m.ready)
    }

    /// The repository index: one row per version on disk (a model without any: one row).
    pub fn index(&self, ready_only: bool) -> Vec<IndexEntry> {
        let mut rows = Vec::new();
        for m in self.covariance.list_models() {
            if m.versions.is_empty() && !ready_only {
                rows.push(IndexEntry {
                    name: m.name.clone(),
                    version: String::new(),
                    state: "UNAVAILABLE",
                    reason: m.message.clone().unwrap_or_default(),
                });
            }
            for v in &m.versions {
                let ready = m.serving_version == Some(v.version);
                if ready_only && !ready {
                    continue;
                }
                let reason = match v.state {
                    VersionState::Serving if ready => String::new(),
                    VersionState::Failed => v.error.clone().unwrap_or_default(),
                    VersionState::Pending => "waiting for the file to settle".into(),
                    _ => m
                        .message
                        .clone()
                        .unwrap_or_else(|| "a higher version serves".into()),
                };
                rows.push(IndexEntry {
                    name: m.name.clone(),
                    version: v.version.to_string(),
                    state: if ready { "READY" } else { "UNAVAILABLE" },
                    reason,
                });
            }
        }
        rows
    }

    /// Loads (or reloads) `name`: its highest version that loads. Fails when none does.
    pub async fn load(&self, name: &str) -> Result<(), ServiceError> {
        self.status(name)?;
        let status = self.covariance.reload_model(name).await?;
        if !status.ready {
            return Err(ServiceError::Unavailable(format!(
                "model `{name}` did not load: {}",
                status.message.unwrap_or_default()
            )));
        }
        Ok(())
    }

    /// Unloads `name` until the next load.
    pub async fn unload(&self, name: &str) -> Result<(), ServiceError> {
        self.status(name)?;
        self.covariance.unload_model(name).await?;
        Ok(())
    }

    /// Runs one request through [`CovarianceService::predict`].
    pub async fn infer(&self, r: InferRequest) -> Result<InferResponse, ServiceError> {
        let status = self.status(&r.model)?;
        Self::check_version(&status, &r.version)?;
        let mut points = None;
        let mut pose = None;
        for t in &r.inputs {
            match t.name.as_str() {
                INPUT_POINTS if points.is_none() => points = Some(t),
                INPUT_POSE if pose.is_none() => pose = Some(t),
                INPUT_POINTS | INPUT_POSE => {
                    return Err(ServiceError::invalid(format!(
                        "input `{}` is given twice",
                        t.name
                    )));
                }
                other => {
                    return Err(ServiceError::invalid(format!(
                        "model `{}` has no input `{other}` (its inputs: {INPUT_POINTS}, \
                         {INPUT_POSE})",
                        status.name
                    )));
                }
            }
        }
        let points = points.ok_or_else(|| {
            ServiceError::invalid(format!(
                "the request has no `{INPUT_POINTS}` input (FP32 [1, P, 3] or [1, P, 4])"
            ))
        })?;
        let data = checked(points, DataType::Fp32)?;
        let stride = match points.shape[..] {
            [1, _, c @ (3 | 4)] => c as usize,
            _ => {
                return Err(ServiceError::invalid(format!(
                    "input `{INPUT_POINTS}` has shape {}; expected [1, P, 3] (x y z) or \
                     [1, P, 4] (x y z intensity)",
                    shape_text(&points.shape)
                )));
            }
        };
        let cloud = scan::decode(data, stride)
            .map_err(|e| ServiceError::invalid(format!("input `{INPUT_POINTS}`: {e}")))?;
        let pose = match pose {
            None => None,
            Some(t) => {
                let data = checked(t, DataType::Fp64)?;
                if t.shape != [1, 7] {
                    return Err(ServiceError::invalid(format!(
                        "input `{INPUT_POSE}` has shape {}; expected [1, 7] \
                         ([tx, ty, tz, qx, qy, qz, qw])",
                        shape_text(&t.shape)
                    )));
                }
                let v: [f64; 7] = std::array::from_fn(|i| {
                    f64::from_le_bytes(data[8 * i..8 * i + 8].try_into().expect("8"))
                });
                Some(pose_from_values(v)?)
            }
        };
        let outlier = status
            .serving
            .as_ref()
            .is_some_and(|i| i.outlier_probability);
        let available: Vec<&str> = [
            Some(OUTPUT_COVARIANCE),
            pose.is_some().then_some(OUTPUT_WORLD_AXES),
            outlier.then_some(OUTPUT_OUTLIER),
        ]
        .into_iter()
        .flatten()
        .collect();
        let wanted: Vec<&str> = if r.outputs.is_empty() {
            available.clone()
        } else {
            let mut wanted = Vec::new();
            for name in &r.outputs {
                let name = name.as_str();
                if !available.contains(&name) {
                    return Err(ServiceError::invalid(match name {
                        OUTPUT_WORLD_AXES => {
                            format!("output `{OUTPUT_WORLD_AXES}` needs the `{INPUT_POSE}` input")
                        }
                        OUTPUT_OUTLIER if !outlier => format!(
                            "model `{}` has no `{OUTPUT_OUTLIER}` output (it is not a \
                             two-part model)",
                            status.name
                        ),
                        _ => format!(
                            "model `{}` has no output `{name}` (this request can have: {})",
                            status.name,
                            available.join(", ")
                        ),
                    }));
                }
                wanted.push(name);
            }
            wanted
        };
        let prediction = self
            .covariance
            .predict(PredictInput {
                model: status.name.clone(),
                scan: cloud,
                pose,
                deadline: r.deadline,
                scan_diagnostics: false,
            })
            .await?;
        let flat = |c: &crate::geometry::Cov6| -> Vec<f64> {
            (0..36).map(|k| c[(k / 6, k % 6)]).collect()
        };
        let mut outputs = Vec::new();
        for name in wanted {
            outputs.push(match name {
                OUTPUT_COVARIANCE => {
                    Tensor::f64s(name, vec![1, 6, 6], &flat(&prediction.covariance))
                }
                OUTPUT_WORLD_AXES => {
                    let c = prediction
                        .covariance_world_axes
                        .as_ref()
                        .ok_or_else(|| ServiceError::Internal("no world-axes covariance".into()))?;
                    Tensor::f64s(name, vec![1, 6, 6], &flat(c))
                }
                _ => {
                    let p = prediction.outlier_probability.ok_or_else(|| {
                        ServiceError::Internal(format!(
                            "model `{}` v{} answered no outlier probability",
                            prediction.model.name, prediction.model.version
                        ))
                    })?;
                    Tensor {
                        name: name.into(),
                        datatype: DataType::Fp32.as_str().into(),
                        shape: vec![1],
                        data: (p as f32).to_le_bytes().to_vec(),
                    }
                }
            });
        }
        Ok(InferResponse {
            model: prediction.model.name,
            version: prediction.model.version.to_string(),
            outputs,
        })
    }
}

/// JSON text of a metadata value.
fn json<T: serde::Serialize>(value: &T) -> String {
    serde_json::to_string(value).unwrap_or_default()
}
