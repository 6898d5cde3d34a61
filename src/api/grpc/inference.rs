//! gRPC `inference.GRPCInferenceService` (the Open Inference Protocol, as tritonclient speaks
//! it): converts messages and calls [`InferenceService`]. Inputs come in `raw_input_contents`
//! (one entry per input, in order) or as typed `contents`; every output goes back in
//! `raw_output_contents`, in `outputs` order (tritonclient's `as_numpy` reads only those).

use std::collections::HashMap;
use std::time::Instant;

use tonic::{Request, Response, Status};

use super::covariance::{deadline, grpc_timeout};
use crate::proto::oip as pb;
use crate::service::ServiceError;
use crate::service::inference::{
    BACKEND, DataType, EXTENSIONS, InferRequest, InferenceService, ModelView, PLATFORM,
    SERVER_NAME, Tensor, TensorSpec,
};

use pb::grpc_inference_service_server::GrpcInferenceService as Grpc;

/// Typed contents as little-endian bytes of `datatype`.
fn typed_bytes(
    name: &str,
    datatype: &str,
    c: &pb::InferTensorContents,
) -> Result<Vec<u8>, ServiceError> {
    match DataType::parse(datatype) {
        Some(DataType::Fp32) => Ok(c
            .fp32_contents
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect()),
        Some(DataType::Fp64) => Ok(c
            .fp64_contents
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect()),
        None => Err(ServiceError::invalid(format!(
            "input `{name}` has datatype {datatype:?}; scancov's inputs are FP32 (points) and \
             FP64 (pose)"
        ))),
    }
}

/// The request's tensors as the service takes them.
pub fn infer_request(
    r: pb::ModelInferRequest,
    deadline: Option<Instant>,
) -> Result<InferRequest, ServiceError> {
    let raw = r.raw_input_contents;
    if !raw.is_empty() && raw.len() != r.inputs.len() {
        return Err(ServiceError::invalid(format!(
            "raw_input_contents has {} entries for {} inputs (one per input, in order)",
            raw.len(),
            r.inputs.len()
        )));
    }
    let mut raw = raw.into_iter();
    let mut inputs = Vec::with_capacity(r.inputs.len());
    for t in r.inputs {
        let data = match (raw.next(), &t.contents) {
            (Some(_), Some(_)) => {
                return Err(ServiceError::invalid(format!(
                    "input `{}` has both raw_input_contents and contents",
                    t.name
                )));
            }
            (Some(bytes), None) => bytes,
            (None, Some(c)) => typed_bytes(&t.name, &t.datatype, c)?,
            (None, None) => {
                return Err(ServiceError::invalid(format!(
                    "input `{}` has no data",
                    t.name
                )));
            }
        };
        inputs.push(Tensor {
            name: t.name,
            datatype: t.datatype,
            shape: t.shape,
            data,
        });
    }
    Ok(InferRequest {
        model: r.model_name,
        version: r.model_version,
        inputs,
        outputs: r.outputs.into_iter().map(|o| o.name).collect(),
        deadline,
    })
}

fn tensor_metadata(t: &TensorSpec) -> pb::model_metadata_response::TensorMetadata {
    pb::model_metadata_response::TensorMetadata {
        name: t.name.into(),
        datatype: t.datatype.as_str().into(),
        shape: t.shape.clone(),
    }
}

fn config_type(d: DataType) -> i32 {
    match d {
        DataType::Fp32 => pb::DataType::TypeFp32 as i32,
        DataType::Fp64 => pb::DataType::TypeFp64 as i32,
    }
}

fn config(m: ModelView) -> pb::ModelConfig {
    pb::ModelConfig {
        name: m.name,
        platform: PLATFORM.into(),
        backend: BACKEND.into(),
        max_batch_size: 0,
        input: m
            .inputs
            .iter()
            .map(|t| pb::ModelInput {
                name: t.name.into(),
                data_type: config_type(t.datatype),
                dims: t.shape.clone(),
                optional: t.optional,
            })
            .collect(),
        output: m
            .outputs
            .iter()
            .map(|t| pb::ModelOutput {
                name: t.name.into(),
                data_type: config_type(t.datatype),
                dims: t.shape.clone(),
            })
            .collect(),
        parameters: m
            .parameters
            .into_iter()
            .map(|(k, v)| (k, pb::ModelParameter { string_value: v }))
            .collect::<HashMap<_, _>>(),
    }
}

#[tonic::async_trait]
impl Grpc for InferenceService {
    async fn server_live(
        &self,
        _: Request<pb::ServerLiveRequest>,
    ) -> Result<Response<pb::ServerLiveResponse>, Status> {
        Ok(Response::new(pb::ServerLiveResponse { live: true }))
    }

    async fn server_ready(
        &self,
        _: Request<pb::ServerReadyRequest>,
    ) -> Result<Response<pb::ServerReadyResponse>, Status> {
        Ok(Response::new(pb::ServerReadyResponse {
            ready: self.server_ready(),
        }))
    }

    async fn model_ready(
        &self,
        r: Request<pb::ModelReadyRequest>,
    ) -> Result<Response<pb::ModelReadyResponse>, Status> {
        let r = r.into_inner();
        Ok(Response::new(pb::ModelReadyResponse {
            ready: self.model_ready(&r.name, &r.version)?,
        }))
    }

    async fn server_metadata(
        &self,
        _: Request<pb::ServerMetadataRequest>,
    ) -> Result<Response<pb::ServerMetadataResponse>, Status> {
        Ok(Response::new(pb::ServerMetadataResponse {
            name: SERVER_NAME.into(),
            version: env!("CARGO_PKG_VERSION").into(),
            extensions: EXTENSIONS.iter().map(|e| e.to_string()).collect(),
        }))
    }

    async fn model_metadata(
        &self,
        r: Request<pb::ModelMetadataRequest>,
    ) -> Result<Response<pb::ModelMetadataResponse>, Status> {
        let r = r.into_inner();
        let m = self.model(&r.name, &r.version)?;
        Ok(Response::new(pb::ModelMetadataResponse {
            name: m.name.clone(),
            versions: m.versions.clone(),
            platform: PLATFORM.into(),
            inputs: m.inputs.iter().map(tensor_metadata).collect(),
            outputs: m.outputs.iter().map(tensor_metadata).collect(),
        }))
    }

    async fn model_config(
        &self,
        r: Request<pb::ModelConfigRequest>,
    ) -> Result<Response<pb::ModelConfigResponse>, Status> {
        let r = r.into_inner();
        let m = self.model(&r.name, &r.version)?;
        Ok(Response::new(pb::ModelConfigResponse {
            config: Some(config(m)),
        }))
    }

    async fn model_infer(
        &self,
        request: Request<pb::ModelInferRequest>,
    ) -> Result<Response<pb::ModelInferResponse>, Status> {
        let received = Instant::now();
        let deadline = deadline(received, grpc_timeout(request.metadata())?);
        let r = request.into_inner();
        let id = r.id.clone();
        let answer = self.infer(infer_request(r, deadline)?).await?;
        let mut outputs = Vec::with_capacity(answer.outputs.len());
        let mut raw = Vec::with_capacity(answer.outputs.len());
        for t in answer.outputs {
            outputs.push(pb::model_infer_response::InferOutputTensor {
                name: t.name,
                datatype: t.datatype,
                shape: t.shape,
                parameters: HashMap::new(),
                contents: None,
            });
            raw.push(t.data);
        }
        Ok(Response::new(pb::ModelInferResponse {
            model_name: answer.model,
            model_version: answer.version,
            id,
            parameters: HashMap::new(),
            outputs,
            raw_output_contents: raw,
        }))
    }

    async fn repository_index(
        &self,
        r: Request<pb::RepositoryIndexRequest>,
    ) -> Result<Response<pb::RepositoryIndexResponse>, Status> {
        let models = self
            .index(r.into_inner().ready)
            .into_iter()
            .map(|e| pb::repository_index_response::ModelIndex {
                name: e.name,
                version: e.version,
                state: e.state.into(),
                reason: e.reason,
            })
            .collect();
        Ok(Response::new(pb::RepositoryIndexResponse { models }))
    }

    async fn repository_model_load(
        &self,
        r: Request<pb::RepositoryModelLoadRequest>,
    ) -> Result<Response<pb::RepositoryModelLoadResponse>, Status> {
        let r = r.into_inner();
        if !r.parameters.is_empty() {
            let names: Vec<&String> = r.parameters.keys().collect();
            return Err(ServiceError::invalid(format!(
                "load parameters are not supported (got {names:?}): scancov loads the model \
                 files of its repository, never an uploaded config or file"
            ))
            .into());
        }
        self.load(&r.model_name).await?;
        Ok(Response::new(pb::RepositoryModelLoadResponse {}))
    }

    async fn repository_model_unload(
        &self,
        r: Request<pb::RepositoryModelUnloadRequest>,
    ) -> Result<Response<pb::RepositoryModelUnloadResponse>, Status> {
        // `unload_dependents` (tritonclient sends it) has no meaning here: no ensembles.
        self.unload(&r.into_inner().model_name).await?;
        Ok(Response::new(pb::RepositoryModelUnloadResponse {}))
    }
}
