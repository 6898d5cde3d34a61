//! gRPC `scancov.v1.LabellingService` (tonic): converts messages and calls [`LabellingService`].

use crate::auth::Caller;
use std::pin::Pin;

use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status};

use super::{convert, pb};
use crate::service::labelling::{JobView, LabelView, LabellingRequest, LabellingService};

use pb::labelling_service_server::LabellingService as Grpc;

pub(super) fn job(view: JobView) -> pb::Job {
    #[allow(deprecated)]
    pb::Job {
        id: view.id,
        kind: view.kind.as_str().into(),
        state: view.state.as_str().into(),
        job_kind: convert::job_kind(view.kind) as i32,
        job_state: convert::job_state(view.state) as i32,
        progress: Some(pb::Progress {
            total: view.progress.total,
            done: view.progress.done,
            failed: view.progress.failed,
            rate: view.progress.rate,
            eta_seconds: view.progress.eta_seconds,
            detail: view.progress.detail.clone(),
        }),
        spec_json: serde_json::to_string(&view.spec).expect("a job spec serialises"),
        resolved: Some(convert::resolved(&view.spec)),
        idempotency_key: view.idempotency_key.unwrap_or_default(),
        error: view.error.unwrap_or_default(),
        attempts: view.attempts.max(0) as u64,
        created_at_ms: view.created_at_ms,
        started_at_ms: view.started_at_ms.unwrap_or(0),
        finished_at_ms: view.finished_at_ms.unwrap_or(0),
    }
}

fn label(view: LabelView) -> pb::Label {
    // The v1 JSON field, kept for one release.
    let stats_json = serde_json::json!({
        "stats": view.stats,
        "mean": view.mean,
        "label_spec": view.label_spec,
        "samples": view.samples,
    })
    .to_string();
    #[allow(deprecated)]
    pb::Label {
        job_id: view.job_id,
        sequence: view.sequence,
        frame: view.frame.max(0) as u64,
        scenario: view.scenario.as_str().into(),
        scenario_enum: convert::scenario(view.scenario) as i32,
        covariance: view.covariance.iter().flatten().copied().collect(),
        hessian_covariance: view.hessian_covariance.iter().flatten().copied().collect(),
        samples: view.sample_count as u64,
        converged_fraction: view.converged_fraction,
        outlier_fraction: view.outlier_fraction,
        self_hessian_covariance: view
            .self_hessian_covariance
            .iter()
            .flatten()
            .flatten()
            .copied()
            .collect(),
        stats_json,
        stats: Some(convert::label_stats(&view.stats)),
        mean: view.mean.to_vec(),
        label_spec: Some(convert::label_spec(&view.label_spec)),
        sample_values: view
            .samples
            .iter()
            .flatten()
            .flat_map(|s| s.iter().copied())
            .collect(),
    }
}

fn page_token(token: &str) -> Option<&str> {
    (!token.is_empty()).then_some(token)
}

#[tonic::async_trait]
impl Grpc for LabellingService {
    async fn submit_job(
        &self,
        request: Request<pb::SubmitJobRequest>,
    ) -> Result<Response<pb::Job>, Status> {
        let caller = request.extensions().get::<Caller>().cloned();
        let r = request.into_inner();
        let spec = match r.spec {
            Some(pb::submit_job_request::Spec::Labelling(s)) => s,
            None => {
                return Err(Status::invalid_argument(
                    "the job needs a spec: set `labelling`",
                ));
            }
        };
        let scenario = match convert::scenario_from(spec.scenario_enum)? {
            Some(s) => s.as_str().to_string(),
            None => spec.scenario,
        };
        let request = LabellingRequest {
            sequence: spec.sequence,
            scenario,
            frame_start: spec.frame_start,
            frame_end: spec.frame_end,
            stride: spec.stride,
            samples: spec.samples,
            seed: spec.seed,
            sigma: (!spec.sigma.is_empty()).then_some(spec.sigma),
            start: (!spec.start.is_empty()).then_some(spec.start),
            icp_preset: (!spec.icp_preset.is_empty()).then_some(spec.icp_preset),
        };
        let key = page_token(&r.idempotency_key);
        let (view, _) = self.submit(&request, key, caller.as_ref()).await?;
        Ok(Response::new(job(view)))
    }

    async fn get_job(&self, r: Request<pb::GetJobRequest>) -> Result<Response<pb::Job>, Status> {
        Ok(Response::new(job(self.get(r.into_inner().id).await?)))
    }

    async fn list_jobs(
        &self,
        r: Request<pb::ListJobsRequest>,
    ) -> Result<Response<pb::ListJobsResponse>, Status> {
        let r = r.into_inner();
        let page = self
            .list(Some(r.page_size), page_token(&r.page_token))
            .await?;
        Ok(Response::new(pb::ListJobsResponse {
            jobs: page.items.into_iter().map(job).collect(),
            next_page_token: page.next_page_token.unwrap_or_default(),
        }))
    }

    async fn cancel_job(
        &self,
        r: Request<pb::CancelJobRequest>,
    ) -> Result<Response<pb::Job>, Status> {
        Ok(Response::new(job(self.cancel(r.into_inner().id).await?)))
    }

    async fn delete_job(
        &self,
        r: Request<pb::DeleteJobRequest>,
    ) -> Result<Response<pb::DeleteJobResponse>, Status> {
        let id = r.into_inner().id;
        let labels_deleted = self.delete(id).await?;
        Ok(Response::new(pb::DeleteJobResponse { id, labels_deleted }))
    }

    type WatchJobStream = Pin<Box<dyn Stream<Item = Result<pb::Job, Status>> + Send>>;

    async fn watch_job(
        &self,
        r: Request<pb::WatchJobRequest>,
    ) -> Result<Response<Self::WatchJobStream>, Status> {
        let id = r.into_inner().id;
        self.get(id).await?;
        let stream = self
            .watch(id)
            .map(|item| item.map(job).map_err(Status::from));
        Ok(Response::new(Box::pin(stream)))
    }

    async fn list_labels(
        &self,
        r: Request<pb::ListLabelsRequest>,
    ) -> Result<Response<pb::ListLabelsResponse>, Status> {
        let r = r.into_inner();
        let page = self
            .labels(
                r.job_id,
                Some(r.page_size),
                page_token(&r.page_token),
                r.include_samples,
            )
            .await?;
        Ok(Response::new(pb::ListLabelsResponse {
            labels: page.items.into_iter().map(label).collect(),
            next_page_token: page.next_page_token.unwrap_or_default(),
        }))
    }
}
