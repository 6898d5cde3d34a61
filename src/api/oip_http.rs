//! REST `/v2/…`: the Open Inference Protocol (KServe v2) over HTTP, with Triton's binary tensor
//! data extension as tritonclient uses it by default, and the model repository extension. The
//! same [`InferenceService`] as the gRPC `inference.GRPCInferenceService`.
//!
//! Errors are the protocol's `{"error": "<message>"}` with the HTTP status of
//! [`http_status`] (the one mapping every transport shares).
//!
//! Binary data: with an `Inference-Header-Content-Length: N` header the body is N bytes of JSON
//! followed by the inputs that declare `parameters.binary_data_size`, in order. Outputs requested
//! with `parameters.binary_data: true` (or all of them, with the request parameter
//! `binary_data_output: true`, which tritonclient sends when it names no outputs) come back the
//! same way; otherwise as JSON `data`.

use std::time::{Duration, Instant};

use axum::extract::{Path, Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::{Value, json};

use super::error::{http_status, read_body};
use super::http::MAX_BODY_BYTES;
use crate::service::ServiceError;
use crate::service::inference::{
    DataType, EXTENSIONS, InferRequest, InferenceService, ModelView, PLATFORM, SERVER_NAME, Tensor,
    TensorSpec,
};

/// The binary tensor data extension's header.
pub const HEADER_LENGTH: &str = "inference-header-content-length";

#[derive(Clone)]
struct OipState {
    service: InferenceService,
    /// Largest infer body (`max_message_bytes`, as gRPC).
    limit: usize,
    timeout: Duration,
}

/// A protocol error answer.
struct OipError(ServiceError);

impl From<ServiceError> for OipError {
    fn from(e: ServiceError) -> Self {
        OipError(e)
    }
}

impl IntoResponse for OipError {
    fn into_response(self) -> Response {
        error_response(self.0)
    }
}

/// `{"error": "<message>"}` with the error's HTTP status (a 401 names the Bearer scheme).
pub fn error_response(e: ServiceError) -> Response {
    let status = http_status(&e);
    let mut response = (status, Json(json!({ "error": e.to_string() }))).into_response();
    if status == StatusCode::UNAUTHORIZED {
        response
            .headers_mut()
            .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
    }
    response
}

fn invalid(message: String) -> OipError {
    OipError(ServiceError::InvalidArgument(message))
}

type Answer = Result<Response, OipError>;

fn tensor_json(t: &TensorSpec) -> Value {
    json!({ "name": t.name, "datatype": t.datatype.as_str(), "shape": t.shape })
}

fn metadata_json(m: &ModelView) -> Value {
    let parameters: serde_json::Map<String, Value> = m
        .parameters
        .iter()
        .map(|(k, v)| (k.clone(), Value::String(v.clone())))
        .collect();
    json!({
        "name": m.name,
        "versions": m.versions,
        "platform": PLATFORM,
        "inputs": m.inputs.iter().map(tensor_json).collect::<Vec<_>>(),
        "outputs": m.outputs.iter().map(tensor_json).collect::<Vec<_>>(),
        "parameters": parameters,
    })
}

fn config_json(m: &ModelView) -> Value {
    let config_type = |d: DataType| format!("TYPE_{}", d.as_str());
    let parameters: serde_json::Map<String, Value> = m
        .parameters
        .iter()
        .map(|(k, v)| (k.clone(), json!({ "string_value": v })))
        .collect();
    json!({
        "name": m.name,
        "platform": PLATFORM,
        "backend": crate::service::inference::BACKEND,
        "max_batch_size": 0,
        "input": m.inputs.iter().map(|t| json!({
            "name": t.name, "data_type": config_type(t.datatype), "dims": t.shape,
            "optional": t.optional,
        })).collect::<Vec<_>>(),
        "output": m.outputs.iter().map(|t| json!({
            "name": t.name, "data_type": config_type(t.datatype), "dims": t.shape,
        })).collect::<Vec<_>>(),
        "parameters": parameters,
    })
}

async fn server_metadata() -> Json<Value> {
    Json(json!({
        "name": SERVER_NAME,
        "version": env!("CARGO_PKG_VERSION"),
        "extensions": EXTENSIONS,
    }))
}

async fn live() -> StatusCode {
    StatusCode::OK
}

async fn ready(State(s): State<OipState>) -> StatusCode {
    if s.service.server_ready() {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    }
}

async fn metadata(State(s): State<OipState>, Path(name): Path<String>) -> Answer {
    Ok(Json(metadata_json(&s.service.model(&name, "")?)).into_response())
}

async fn metadata_at(
    State(s): State<OipState>,
    Path((name, version)): Path<(String, String)>,
) -> Answer {
    Ok(Json(metadata_json(&s.service.model(&name, &version)?)).into_response())
}

async fn config(State(s): State<OipState>, Path(name): Path<String>) -> Answer {
    Ok(Json(config_json(&s.service.model(&name, "")?)).into_response())
}

async fn config_at(
    State(s): State<OipState>,
    Path((name, version)): Path<(String, String)>,
) -> Answer {
    Ok(Json(config_json(&s.service.model(&name, &version)?)).into_response())
}

fn ready_answer(s: &OipState, name: &str, version: &str) -> Answer {
    Ok(if s.service.model_ready(name, version)? {
        StatusCode::OK.into_response()
    } else {
        StatusCode::SERVICE_UNAVAILABLE.into_response()
    })
}

async fn model_ready(State(s): State<OipState>, Path(name): Path<String>) -> Answer {
    ready_answer(&s, &name, "")
}

async fn model_ready_at(
    State(s): State<OipState>,
    Path((name, version)): Path<(String, String)>,
) -> Answer {
    ready_answer(&s, &name, &version)
}

#[derive(Debug, Default, Deserialize)]
struct IndexBody {
    #[serde(default)]
    ready: bool,
}

/// A small request body (index, load): at most [`MAX_BODY_BYTES`].
async fn small_body(request: Request) -> Result<axum::body::Bytes, OipError> {
    read_body(request.into_body(), MAX_BODY_BYTES, "the request body")
        .await
        .map_err(OipError)
}

async fn index(State(s): State<OipState>, request: Request) -> Answer {
    let body = small_body(request).await?;
    let body: IndexBody = if body.iter().all(u8::is_ascii_whitespace) {
        IndexBody::default()
    } else {
        serde_json::from_slice(&body)
            .map_err(|e| invalid(format!("repository index request: {e}")))?
    };
    let rows: Vec<Value> = s
        .service
        .index(body.ready)
        .into_iter()
        .map(|e| {
            json!({ "name": e.name, "version": e.version, "state": e.state, "reason": e.reason })
        })
        .collect();
    Ok(Json(rows).into_response())
}

async fn load(State(s): State<OipState>, Path(name): Path<String>, request: Request) -> Answer {
    let body = small_body(request).await?;
    if !body.iter().all(u8::is_ascii_whitespace) {
        let v: Value =
            serde_json::from_slice(&body).map_err(|e| invalid(format!("load request: {e}")))?;
        if v.get("parameters")
            .is_some_and(|p| p.as_object().is_some_and(|o| !o.is_empty()))
        {
            return Err(invalid(
                "load parameters are not supported: scancov loads the model files of its \
                 repository, never an uploaded config or file"
                    .into(),
            ));
        }
    }
    s.service.load(&name).await?;
    Ok(Json(json!({})).into_response())
}

async fn unload(State(s): State<OipState>, Path(name): Path<String>) -> Answer {
    s.service.unload(&name).await?;
    Ok(Json(json!({})).into_response())
}

/// Flattens JSON `data` (flat or nested lists) into little-endian bytes of `datatype`.
fn json_data(name: &str, datatype: &str, data: &Value) -> Result<Vec<u8>, OipError> {
    let kind = DataType::parse(datatype).ok_or_else(|| {
        invalid(format!(
            "input `{name}` has datatype {datatype:?}; scancov's inputs are FP32 (points) and \
             FP64 (pose)"
        ))
    })?;
    let mut out = Vec::new();
    let mut stack = vec![data];
    // Depth-first in order: push children reversed.
    while let Some(v) = stack.pop() {
        match v {
            Value::Array(items) => stack.extend(items.iter().rev()),
            Value::Number(n) => {
                let x = n.as_f64().ok_or_else(|| {
                    invalid(format!(
                        "input `{name}`: {n} is not a number scancov can read"
                    ))
                })?;
                match kind {
                    DataType::Fp32 => out.extend((x as f32).to_le_bytes()),
                    DataType::Fp64 => out.extend(x.to_le_bytes()),
                }
            }
            other => {
                return Err(invalid(format!(
                    "input `{name}`: data holds {other}, expected numbers (nested lists allowed)"
                )));
            }
        }
    }
    Ok(out)
}

#[derive(Debug, Deserialize)]
struct InputJson {
    name: String,
    shape: Vec<i64>,
    datatype: String,
    #[serde(default)]
    parameters: serde_json::Map<String, Value>,
    data: Option<Value>,
}

#[derive(Debug, Deserialize)]
struct OutputJson {
    name: String,
    #[serde(default)]
    parameters: serde_json::Map<String, Value>,
}

#[derive(Debug, Deserialize)]
struct InferJson {
    id: Option<String>,
    #[serde(default)]
    parameters: serde_json::Map<String, Value>,
    inputs: Vec<InputJson>,
    outputs: Option<Vec<OutputJson>>,
}

fn flag(parameters: &serde_json::Map<String, Value>, key: &str) -> Option<bool> {
    parameters.get(key).and_then(Value::as_bool)
}

/// The JSON header's length, from the extension's header.
fn header_length(headers: &HeaderMap, body: usize) -> Result<Option<usize>, OipError> {
    let Some(v) = headers.get(HEADER_LENGTH) else {
        return Ok(None);
    };
    let n: usize = v
        .to_str()
        .ok()
        .and_then(|t| t.trim().parse().ok())
        .ok_or_else(|| invalid(format!("malformed Inference-Header-Content-Length {v:?}")))?;
    if n > body {
        return Err(invalid(format!(
            "Inference-Header-Content-Length is {n}, but the body has only {body} bytes"
        )));
    }
    Ok(Some(n))
}

async fn infer_at(
    State(s): State<OipState>,
    Path((name, version)): Path<(String, String)>,
    request: Request,
) -> Answer {
    infer_request(s, name, version, request).await
}

async fn infer(State(s): State<OipState>, Path(name): Path<String>, request: Request) -> Answer {
    infer_request(s, name, String::new(), request).await
}

async fn infer_request(s: OipState, model: String, version: String, request: Request) -> Answer {
    let received = Instant::now();
    let headers = request.headers().clone();
    let body = read_body(
        request.into_body(),
        s.limit,
        "the request body (max_message_bytes)",
    )
    .await
    .map_err(OipError)?;
    let json_len = header_length(&headers, body.len())?;
    let (head, mut binary) = match json_len {
        Some(n) => (&body[..n], &body[n..]),
        None => (&body[..], &body[body.len()..]),
    };
    let r: InferJson = serde_json::from_slice(head)
        .map_err(|e| invalid(format!("the inference request's JSON: {e}")))?;
    let mut inputs = Vec::with_capacity(r.inputs.len());
    for t in r.inputs {
        let binary_size = t.parameters.get("binary_data_size");
        let data = match (binary_size, &t.data) {
            (Some(_), Some(_)) => {
                return Err(invalid(format!(
                    "input `{}` has both binary_data_size and data",
                    t.name
                )));
            }
            (Some(n), None) => {
                let n = n
                    .as_u64()
                    .and_then(|n| usize::try_from(n).ok())
                    .ok_or_else(|| {
                        invalid(format!(
                            "input `{}`: binary_data_size {n} is not a size",
                            t.name
                        ))
                    })?;
                if n > binary.len() {
                    return Err(invalid(format!(
                        "input `{}` declares {n} bytes of binary data, only {} are left in \
                         the body",
                        t.name,
                        binary.len()
                    )));
                }
                let (this, rest) = binary.split_at(n);
                binary = rest;
                this.to_vec()
            }
            (None, Some(data)) => json_data(&t.name, &t.datatype, data)?,
            (None, None) => return Err(invalid(format!("input `{}` has no data", t.name))),
        };
        inputs.push(Tensor {
            name: t.name,
            datatype: t.datatype,
            shape: t.shape,
            data,
        });
    }
    if !binary.is_empty() {
        return Err(invalid(format!(
            "{} bytes of binary data follow the inputs that no input declares",
            binary.len()
        )));
    }
    let all_binary = flag(&r.parameters, "binary_data_output").unwrap_or(false);
    let requested = r.outputs.unwrap_or_default();
    let binary_of = |name: &str| {
        requested
            .iter()
            .find(|o| o.name == name)
            .and_then(|o| flag(&o.parameters, "binary_data"))
            .unwrap_or(all_binary)
    };
    let answer = s
        .service
        .infer(InferRequest {
            model,
            version,
            inputs,
            outputs: requested.iter().map(|o| o.name.clone()).collect(),
            deadline: Some(received + s.timeout),
        })
        .await?;
    let mut outputs = Vec::new();
    let mut tail: Vec<u8> = Vec::new();
    for t in &answer.outputs {
        if binary_of(&t.name) {
            outputs.push(json!({
                "name": t.name, "datatype": t.datatype, "shape": t.shape,
                "parameters": { "binary_data_size": t.data.len() },
            }));
            tail.extend_from_slice(&t.data);
        } else {
            outputs.push(json!({
                "name": t.name, "datatype": t.datatype, "shape": t.shape,
                "data": t.values().unwrap_or_default(),
            }));
        }
    }
    let mut head = json!({
        "model_name": answer.model,
        "model_version": answer.version,
        "outputs": outputs,
    });
    if let Some(id) = r.id {
        head["id"] = Value::String(id);
    }
    let head = serde_json::to_vec(&head).expect("serialisable");
    if tail.is_empty() {
        return Ok((
            [(
                header::CONTENT_TYPE,
                HeaderValue::from_static("application/json"),
            )],
            head,
        )
            .into_response());
    }
    let length = HeaderValue::from(head.len());
    let mut body = head;
    body.extend_from_slice(&tail);
    Ok((
        [
            (
                header::CONTENT_TYPE,
                HeaderValue::from_static("application/octet-stream"),
            ),
            (header::HeaderName::from_static(HEADER_LENGTH), length),
        ],
        body,
    )
        .into_response())
}

/// The `/v2` routes; `limit`: the largest infer body, `timeout`: each inference's deadline.
pub fn router(service: InferenceService, limit: usize, timeout: Duration) -> Router {
    let state = OipState {
        service,
        limit,
        timeout,
    };
    Router::new()
        .route("/v2", get(server_metadata))
        .route("/v2/health/live", get(live))
        .route("/v2/health/ready", get(ready))
        .route("/v2/models/{name}", get(metadata))
        .route("/v2/models/{name}/ready", get(model_ready))
        .route("/v2/models/{name}/config", get(config))
        .route("/v2/models/{name}/infer", post(infer))
        .route("/v2/models/{name}/versions/{version}", get(metadata_at))
        .route(
            "/v2/models/{name}/versions/{version}/ready",
            get(model_ready_at),
        )
        .route(
            "/v2/models/{name}/versions/{version}/config",
            get(config_at),
        )
        .route("/v2/models/{name}/versions/{version}/infer", post(infer_at))
        .route("/v2/repository/index", post(index))
        .route("/v2/repository/models/{name}/load", post(load))
        .route("/v2/repository/models/{name}/unload", post(unload))
        .layer(axum::extract::DefaultBodyLimit::disable())
        .with_state(state)
}
