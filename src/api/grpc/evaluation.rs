//! gRPC `scancov.v1.EvaluationService` (tonic): converts messages and calls
//! [`EvaluationService`].

use crate::auth::Caller;
use tonic::{Request, Response, Status};

use super::labelling::job;
use super::{convert, pb};
use crate::filter::{MeasurementKind, RunMode};
use crate::labelling::Scenario;
use crate::service::ServiceError;
use crate::service::evaluation::{EvaluationRequest, EvaluationService, EvaluationView};

use pb::evaluation_service_server::EvaluationService as Grpc;

fn evaluation(view: EvaluationView) -> pb::Evaluation {
    #[allow(deprecated)]
    pb::Evaluation {
        job: Some(job(view.job)),
        result_json: view
            .result
            .as_ref()
            .map(|r| serde_json::to_string(r).expect("a result serialises"))
            .unwrap_or_default(),
        result: view.result.as_ref().map(convert::evaluation_result),
        plots: view.plots.iter().map(|p| p.as_str().to_string()).collect(),
        plot_kinds: view
            .plots
            .iter()
            .map(|&p| convert::plot(p) as i32)
            .collect(),
    }
}

fn non_empty(s: String) -> Option<String> {
    (!s.is_empty()).then_some(s)
}

#[tonic::async_trait]
impl Grpc for EvaluationService {
    async fn submit_evaluation(
        &self,
        request: Request<pb::SubmitEvaluationRequest>,
    ) -> Result<Response<pb::Evaluation>, Status> {
        let caller = request.extensions().get::<Caller>().cloned();
        let r = request.into_inner();
        let invalid = ServiceError::InvalidArgument;
        let scenario = match convert::scenario_from(r.scenario_enum)? {
            Some(s) => Some(s),
            None => non_empty(r.scenario)
                .map(|s| s.parse::<Scenario>())
                .transpose()
                .map_err(invalid)?,
        };
        let modes = if !r.run_modes.is_empty() {
            Some(
                r.run_modes
                    .iter()
                    .map(|&m| convert::run_mode_from(m))
                    .collect::<Result<Vec<_>, _>>()?,
            )
        } else if !r.modes.is_empty() {
            Some(
                r.modes
                    .iter()
                    .map(|m| m.parse::<RunMode>())
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(invalid)?,
            )
        } else {
            None
        };
        let request = EvaluationRequest {
            sequence: r.sequence,
            scenario,
            model: non_empty(r.model),
            window: r.window,
            modes,
            map_frames: r.map_frames,
            tune: r.tune,
            measurement: non_empty(r.measurement)
                .map(|m| m.parse::<MeasurementKind>())
                .transpose()
                .map_err(invalid)?,
            outlier_gate: r.outlier_gate,
            wheel_speed: r.wheel_speed,
        };
        let (view, _) = self
            .submit(&request, Some(r.idempotency_key.as_str()), caller.as_ref())
            .await?;
        Ok(Response::new(evaluation(view)))
    }

    async fn get_evaluation(
        &self,
        r: Request<pb::GetEvaluationRequest>,
    ) -> Result<Response<pb::Evaluation>, Status> {
        Ok(Response::new(evaluation(
            self.get(r.into_inner().id).await?,
        )))
    }

    async fn list_evaluations(
        &self,
        r: Request<pb::ListEvaluationsRequest>,
    ) -> Result<Response<pb::ListEvaluationsResponse>, Status> {
        let r = r.into_inner();
        let token = (!r.page_token.is_empty()).then_some(r.page_token.as_str());
        let page = self.list(Some(r.page_size), token).await?;
        Ok(Response::new(pb::ListEvaluationsResponse {
            evaluations: page.items.into_iter().map(evaluation).collect(),
            next_page_token: page.next_page_token.unwrap_or_default(),
        }))
    }
}
