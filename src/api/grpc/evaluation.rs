//! gRPC `scancov.v1.EvaluationService` (tonic): converts messages and calls
//! [`EvaluationService`].

use tonic::{Request, Response, Status};

use super::labelling::job;
use super::pb;
use crate::api::evaluation::{EvaluationRequest, EvaluationService, EvaluationView};

use pb::evaluation_service_server::EvaluationService as Grpc;

fn evaluation(view: EvaluationView) -> pb::Evaluation {
    pb::Evaluation {
        job: Some(job(view.job)),
        result_json: view.result.map(|r| r.to_string()).unwrap_or_default(),
        plots: view.plots.iter().map(|p| p.to_string()).collect(),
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
        let r = request.into_inner();
        let request = EvaluationRequest {
            sequence: r.sequence,
            scenario: non_empty(r.scenario),
            model: non_empty(r.model),
            window: r.window,
            modes: (!r.modes.is_empty()).then_some(r.modes),
            map_frames: r.map_frames,
            tune: r.tune,
        };
        let (view, _) = self
            .submit(&request, Some(r.idempotency_key.as_str()))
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
