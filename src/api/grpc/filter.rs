//! gRPC `scancov.v1.FilterService` (tonic): converts messages and calls [`FilterService`].

use tonic::{Request, Response, Status};

use super::{convert, pb};
use crate::filter::{MeasurementKind, RunMode};
use crate::service::ServiceError;
use crate::service::filter::{
    Covariances, FilterInput, FilterService, FilterSettings, covariance_from_values, pose_from_row,
    pose_row,
};

use pb::filter_service_server::FilterService as Grpc;

/// A request as the filter service takes it (the fuzz target `filter_request` runs it on
/// arbitrary bytes).
pub fn input(r: pb::FilterRequest) -> Result<FilterInput, ServiceError> {
    let poses = r
        .poses
        .iter()
        .enumerate()
        .map(|(i, p)| pose_from_row(i, &p.values))
        .collect::<Result<Vec<_>, _>>()?;
    let covariances = match r.source {
        Some(pb::filter_request::Source::Covariances(c)) => Covariances::Given(
            c.covariances
                .iter()
                .enumerate()
                .map(|(i, m)| covariance_from_values(&format!("covariance {i}"), &m.values))
                .collect::<Result<Vec<_>, _>>()?,
        ),
        Some(pb::filter_request::Source::Predict(p)) => Covariances::Predict {
            model: p.model,
            sequence: p.sequence,
        },
        None => Covariances::Absent,
    };
    let fixed_covariance = r
        .fixed_covariance
        .map(|m| covariance_from_values("fixed_covariance", &m.values))
        .transpose()?;
    let settings = match r.settings {
        None => FilterSettings::default(),
        Some(s) => FilterSettings {
            jerk_psd: s.jerk_psd,
            angular_jerk_psd: s.angular_jerk_psd,
            average_window: s.average_window.map(|w| w as usize),
            gate_chi2: s.gate_chi2,
            measurement: s
                .measurement
                .map(|m| m.parse::<MeasurementKind>())
                .transpose()
                .map_err(ServiceError::InvalidArgument)?,
            wheel_speed_sigma: s.wheel_speed_sigma,
            wheel_lateral_sigma: s.wheel_lateral_sigma,
        },
    };
    Ok(FilterInput {
        times: r.times,
        poses,
        covariances,
        modes: if r.run_modes.is_empty() {
            RunMode::parse_selection(&r.mode).map_err(ServiceError::InvalidArgument)?
        } else {
            r.run_modes
                .iter()
                .map(|&m| convert::run_mode_from(m))
                .collect::<Result<_, _>>()?
        },
        fixed_covariance,
        wheel_speeds: r.wheel_speeds,
        config: settings.config(),
    })
}

fn row_major(m: &crate::geometry::Cov6) -> Vec<f64> {
    crate::geometry::covariance::row_major(m).to_vec()
}

#[tonic::async_trait]
impl Grpc for FilterService {
    async fn filter_trajectory(
        &self,
        request: Request<pb::FilterRequest>,
    ) -> Result<Response<pb::FilterResponse>, Status> {
        let out = self.filter(input(request.into_inner())?).await?;
        Ok(Response::new(pb::FilterResponse {
            model: out.model.map(|m| pb::ModelRef {
                name: m.name,
                version: m.version,
                sha256: m.sha256,
            }),
            fixed_covariance: out
                .fixed_covariance
                .as_ref()
                .map(row_major)
                .unwrap_or_default(),
            runs: out
                .runs
                .iter()
                .map(|run| {
                    #[allow(deprecated)]
                    pb::FilterRun {
                        mode: run.mode.as_str().into(),
                        run_mode: convert::run_mode(run.mode) as i32,
                        gated_frames: run.poses.iter().filter(|p| p.gated).count() as u64,
                        mean_nis: run.mean_nis,
                        poses: run
                            .poses
                            .iter()
                            .map(|p| pb::FilteredPose {
                                time: p.time,
                                pose: pose_row(&p.pose).to_vec(),
                                covariance: row_major(&p.covariance),
                                nis: p.nis,
                                gated: p.gated,
                            })
                            .collect(),
                    }
                })
                .collect(),
        }))
    }
}
