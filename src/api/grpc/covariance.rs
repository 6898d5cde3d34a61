//! gRPC `scancov.v1.CovarianceService` (tonic): converts messages and calls [`CovarianceService`].

use std::pin::Pin;
use std::time::{Duration, Instant};

use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status};

use super::{convert, pb};
use crate::cloud::io::pointcloud2;
use crate::geometry::{Cov6, Se3};
use crate::model::repository::ModelStatus;
use crate::model::scan;
use crate::service::ServiceError;
use crate::service::covariance::{CovarianceService, PredictInput, Prediction, pose_from_values};

use pb::covariance_service_server::CovarianceService as Grpc;

/// Requests of one `PredictStream` in flight at once; the next message is read when one
/// finishes, so a client sending faster than the server answers is slowed by HTTP/2 flow control
/// instead of filling the server's memory.
const STREAM_IN_FLIGHT: usize = 16;

/// The request's `grpc-timeout` (e.g. `250m`, `1S`), if any.
pub(super) fn grpc_timeout(
    metadata: &tonic::metadata::MetadataMap,
) -> Result<Option<Duration>, ServiceError> {
    let Some(v) = metadata.get("grpc-timeout") else {
        return Ok(None);
    };
    let bad = || ServiceError::InvalidArgument(format!("malformed grpc-timeout header {v:?}"));
    let text = v.to_str().map_err(|_| bad())?;
    if text.len() < 2 {
        return Err(bad());
    }
    let (digits, unit) = text.split_at(text.len() - 1);
    let n: u64 = digits.parse().map_err(|_| bad())?;
    let d = match unit {
        "H" => Duration::from_secs(n.saturating_mul(3600)),
        "M" => Duration::from_secs(n.saturating_mul(60)),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return Err(bad()),
    };
    Ok(Some(d))
}

/// The deadline this service works to: a little before the client's (10%, at most 10 ms), so that
/// the client hears DEADLINE_EXCEEDED from here rather than from tonic's timers, which answer
/// CANCELLED.
pub(super) fn deadline(received: Instant, timeout: Option<Duration>) -> Option<Instant> {
    timeout.map(|t| received + t.saturating_sub((t / 10).min(Duration::from_millis(10))))
}

fn pose(p: &pb::Pose) -> Result<Se3, ServiceError> {
    pose_from_values([p.x, p.y, p.z, p.qx, p.qy, p.qz, p.qw])
}

/// A request as the covariance service takes it: every field checked (the fuzz target
/// `predict_request` runs it on arbitrary bytes).
pub fn input(
    r: pb::PredictRequest,
    deadline: Option<Instant>,
) -> Result<PredictInput, ServiceError> {
    let invalid = ServiceError::InvalidArgument;
    let s = r
        .scan
        .ok_or_else(|| invalid("the request has no scan".into()))?;
    let cloud = match pb::PointLayout::try_from(s.layout) {
        Ok(pb::PointLayout::Xyz) => scan::decode(&s.data, 3),
        Ok(pb::PointLayout::Xyzi) => scan::decode(&s.data, 4),
        Ok(pb::PointLayout::Strided) => scan::decode(&s.data, s.stride as usize),
        Ok(pb::PointLayout::Pointcloud2) => pointcloud2::Layout {
            fields: s
                .fields
                .iter()
                .map(|f| pointcloud2::Field {
                    name: f.name.clone(),
                    offset: f.offset as usize,
                    datatype: u8::try_from(f.datatype).unwrap_or(u8::MAX),
                    count: f.count as usize,
                })
                .collect(),
            point_step: s.point_step as usize,
            is_bigendian: s.is_bigendian,
        }
        .decode(&s.data),
        Ok(pb::PointLayout::Unspecified) => {
            return Err(invalid(
                "scan.layout is unset: use POINT_LAYOUT_XYZ, POINT_LAYOUT_XYZI (a KITTI .bin), \
                 POINT_LAYOUT_STRIDED with scan.stride, or POINT_LAYOUT_POINTCLOUD2 with \
                 scan.point_step and scan.fields"
                    .into(),
            ));
        }
        Err(_) => return Err(invalid(format!("unknown scan.layout {}", s.layout))),
    }
    .map_err(invalid)?;
    Ok(PredictInput {
        model: r.model,
        scan: cloud,
        pose: r.pose.as_ref().map(pose).transpose()?,
        deadline,
        scan_diagnostics: !r.skip_scan_diagnostics,
    })
}

fn flat(c: &Cov6) -> Vec<f64> {
    convert::matrix(c)
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn response(p: Prediction, request_id: String) -> pb::PredictResponse {
    pb::PredictResponse {
        covariance: flat(&p.covariance),
        covariance_world_axes: p
            .covariance_world_axes
            .as_ref()
            .map(flat)
            .unwrap_or_default(),
        model: Some(pb::ModelRef {
            name: p.model.name,
            version: p.model.version,
            sha256: p.model.sha256,
        }),
        points_used: p.counts.distinct as u64,
        counts: Some(pb::PointCounts {
            input: p.counts.input as u64,
            non_finite: p.counts.non_finite as u64,
            at_origin: p.counts.at_origin as u64,
            beyond_range: p.counts.beyond_range as u64,
            after_voxel: p.counts.after_voxel as u64,
        }),
        timings: Some(pb::Timings {
            preprocess_ms: ms(p.timings.preprocess),
            queue_ms: ms(p.timings.queue),
            inference_ms: ms(p.timings.inference),
            total_ms: ms(p.timings.total),
        }),
        request_id,
        batch_size: p.batch_size as u32,
        outlier_probability: p.outlier_probability,
        scan_diagnostics: p.scan_diagnostics.map(|d| pb::ScanDiagnostics {
            condition: d.condition,
            degenerate: d.degenerate,
            weakest_direction: d.weakest_direction.to_vec(),
            planar_points: d.planar_points as u64,
            points: d.points as u64,
        }),
    }
}

fn status(s: ModelStatus) -> pb::ModelStatus {
    #[allow(deprecated)]
    pb::ModelStatus {
        name: s.name,
        ready: s.ready,
        serving_version: s.serving_version.unwrap_or(0),
        serving_json: s
            .serving
            .as_ref()
            .map(|i| serde_json::to_string(i).expect("serialisable"))
            .unwrap_or_default(),
        serving: s.serving.as_ref().map(convert::serving_model),
        versions: s
            .versions
            .into_iter()
            .map(|v| pb::ModelVersion {
                version: v.version,
                state: v.state.as_str().into(),
                version_state: convert::version_state(v.state) as i32,
                path: v.path.display().to_string(),
                file_present: v.file_present,
                sha256: v.sha256.unwrap_or_default(),
                error: v.error.unwrap_or_default(),
                loaded_at_ms: v.loaded_at_ms.unwrap_or(0),
            })
            .collect(),
        message: s.message.unwrap_or_default(),
        counters_json: s
            .counters
            .as_ref()
            .map(|c| serde_json::to_string(c).expect("serialisable"))
            .unwrap_or_default(),
        counters: s.counters.as_ref().map(convert::counters),
    }
}

async fn predict_one(
    service: &CovarianceService,
    r: pb::PredictRequest,
    deadline: Option<Instant>,
) -> Result<pb::PredictResponse, ServiceError> {
    let id = r.request_id.clone();
    let prediction = service.predict(input(r, deadline)?).await?;
    Ok(response(prediction, id))
}

#[tonic::async_trait]
impl Grpc for CovarianceService {
    async fn predict(
        &self,
        request: Request<pb::PredictRequest>,
    ) -> Result<Response<pb::PredictResponse>, Status> {
        let received = Instant::now();
        let deadline = deadline(received, grpc_timeout(request.metadata())?);
        Ok(Response::new(
            predict_one(self, request.into_inner(), deadline).await?,
        ))
    }

    type PredictStreamStream =
        Pin<Box<dyn Stream<Item = Result<pb::PredictStreamResponse, Status>> + Send>>;

    async fn predict_stream(
        &self,
        request: Request<tonic::Streaming<pb::PredictRequest>>,
    ) -> Result<Response<Self::PredictStreamStream>, Status> {
        let mut incoming = request.into_inner();
        let (tx, rx) = tokio::sync::mpsc::channel(64);
        let service = self.clone();
        let slots = std::sync::Arc::new(tokio::sync::Semaphore::new(STREAM_IN_FLIGHT));
        tokio::spawn(async move {
            loop {
                let Ok(permit) = slots.clone().acquire_owned().await else {
                    return;
                };
                let Some(message) = incoming.next().await else {
                    return;
                };
                let r = match message {
                    Ok(r) => r,
                    Err(status) => {
                        // The transport failed (e.g. a message over the size limit): say so and
                        // end, nothing more can be read from this stream.
                        let _ = tx.send(Err(status)).await;
                        return;
                    }
                };
                let service = service.clone();
                let tx = tx.clone();
                tokio::spawn(async move {
                    let _permit = permit;
                    let id = r.request_id.clone();
                    let result = match predict_one(&service, r, None).await {
                        Ok(p) => pb::predict_stream_response::Result::Prediction(p),
                        Err(e) => pb::predict_stream_response::Result::Error(pb::PredictError {
                            code: e.code().to_string(),
                            message: e.to_string(),
                        }),
                    };
                    let _ = tx
                        .send(Ok(pb::PredictStreamResponse {
                            request_id: id,
                            result: Some(result),
                        }))
                        .await;
                });
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn list_models(
        &self,
        _: Request<pb::ListModelsRequest>,
    ) -> Result<Response<pb::ListModelsResponse>, Status> {
        Ok(Response::new(pb::ListModelsResponse {
            models: self.list_models().into_iter().map(status).collect(),
        }))
    }

    async fn get_model(
        &self,
        r: Request<pb::GetModelRequest>,
    ) -> Result<Response<pb::ModelStatus>, Status> {
        Ok(Response::new(status(self.get_model(&r.into_inner().name)?)))
    }

    async fn reload_model(
        &self,
        r: Request<pb::ReloadModelRequest>,
    ) -> Result<Response<pb::ModelStatus>, Status> {
        Ok(Response::new(status(
            self.reload_model(&r.into_inner().name).await?,
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grpc_timeout_units() {
        let mut m = tonic::metadata::MetadataMap::new();
        assert_eq!(grpc_timeout(&m).unwrap(), None);
        for (text, want) in [
            ("250m", Duration::from_millis(250)),
            ("3S", Duration::from_secs(3)),
            ("7u", Duration::from_micros(7)),
            ("1n", Duration::from_nanos(1)),
            ("2M", Duration::from_secs(120)),
        ] {
            m.insert("grpc-timeout", text.parse().unwrap());
            assert_eq!(grpc_timeout(&m).unwrap(), Some(want), "{text}");
        }
        m.insert("grpc-timeout", "12x".parse().unwrap());
        assert!(grpc_timeout(&m).is_err());
    }

    #[test]
    fn pose_quaternion_must_be_unit() {
        let p = pb::Pose {
            qw: 2.0,
            ..Default::default()
        };
        assert!(pose(&p).unwrap_err().to_string().contains("norm 2"));
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let p = pb::Pose {
            x: 1.0,
            qz: h,
            qw: h,
            ..Default::default()
        };
        let t = pose(&p).unwrap();
        let r = t.rotation.matrix();
        assert!((r[(1, 0)] - 1.0).abs() < 1e-12, "90° about z: {r}");
        assert_eq!(t.translation.x, 1.0);
    }
}
