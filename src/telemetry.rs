//! Prometheus metrics (`GET /metrics`): every metric name, the recorder, and the few functions
//! the transport layers, use cases and workers record with. Events (requests, refusals,
//! predictions, work-item outcomes) are counted as they happen; state (models, the inference
//! queue, jobs by state, leases) is read when scraped ([`Snapshot`]), so it is right even when
//! another process changed the database.
//!
//! The `metrics` facade is process-global: one recorder per process, shared by every server in
//! it (the in-process test servers). Latencies are histograms with the buckets below (the
//! exporter would render summaries otherwise); names follow Prometheus' conventions.

use std::sync::OnceLock;
use std::time::Duration;

use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};

/// Requests by transport (`grpc`, `rest`), route (the gRPC method path or the REST route
/// pattern) and status (gRPC code name or HTTP status).
pub const REQUESTS: &str = "scancov_requests_total";
/// Time to the response headers (a stream's whole life is not included), same labels but status.
pub const REQUEST_DURATION: &str = "scancov_request_duration_seconds";
/// Refused calls by reason: `missing`, `malformed`, `unknown` (UNAUTHENTICATED), `forbidden`.
pub const AUTH_REFUSALS: &str = "scancov_auth_refusals_total";
/// Per successful prediction, by model: preprocessing, waiting for a batch, the batch's run.
pub const PREPROCESS_DURATION: &str = "scancov_inference_preprocess_duration_seconds";
pub const QUEUE_DURATION: &str = "scancov_inference_queue_duration_seconds";
pub const INFERENCE_DURATION: &str = "scancov_inference_run_duration_seconds";
pub const INFERENCE_REQUEST_DURATION: &str = "scancov_inference_request_duration_seconds";
/// Scans in the batch a prediction ran in.
pub const BATCH_SIZE: &str = "scancov_inference_batch_size";
/// Predictions admitted and not finished (preprocessing, queued, running), and the limit.
pub const QUEUE_DEPTH: &str = "scancov_inference_queue_depth";
pub const QUEUE_CAPACITY: &str = "scancov_inference_queue_capacity";
/// 1 while the model name has a serving version.
pub const MODEL_READY: &str = "scancov_model_ready";
/// Versions of each model by state (`pending`, `serving`, `standby`, `failed`: a load failure).
pub const MODEL_VERSIONS: &str = "scancov_model_versions";
/// The serving version's counters, by model and version.
pub const MODEL_REQUESTS: &str = "scancov_model_requests_total";
pub const MODEL_BATCHES: &str = "scancov_model_batches_total";
pub const MODEL_BAD_OUTPUTS: &str = "scancov_model_bad_outputs_total";
pub const MODEL_RUNTIME_ERRORS: &str = "scancov_model_runtime_errors_total";
/// Jobs in the database by kind and state.
pub const JOBS: &str = "scancov_jobs";
/// Work-item outcomes in this process by kind: `leased` (claimed), `done`, `retried`,
/// `failed` (for good), `handed_back` (stopped by shutdown or a lost lease).
pub const WORK_ITEMS: &str = "scancov_work_items_total";
/// Work items leased now (any process), and the longest any of them has not heartbeated.
pub const WORK_ITEMS_LEASED: &str = "scancov_work_items_leased";
pub const HEARTBEAT_AGE: &str = "scancov_work_item_heartbeat_age_seconds";
/// Work items finished in the last 60 s (any process), by kind: labelling frames per minute.
pub const ITEMS_PER_MINUTE: &str = "scancov_work_items_done_per_minute";

const SECONDS_BUCKETS: [f64; 17] = [
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
    60.0, 300.0,
];
const BATCH_BUCKETS: [f64; 8] = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0];

/// The process's recorder, installed on first use.
pub fn handle() -> &'static PrometheusHandle {
    static HANDLE: OnceLock<PrometheusHandle> = OnceLock::new();
    HANDLE.get_or_init(|| {
        let handle = PrometheusBuilder::new()
            .set_buckets_for_metric(Matcher::Suffix("_seconds".into()), &SECONDS_BUCKETS)
            .and_then(|b| {
                b.set_buckets_for_metric(Matcher::Full(BATCH_SIZE.into()), &BATCH_BUCKETS)
            })
            .expect("non-empty buckets")
            .install_recorder()
            .expect("no other metrics recorder is installed in this process");
        describe();
        handle
    })
}

fn describe() {
    use metrics::{Unit, describe_counter, describe_gauge, describe_histogram};
    describe_counter!(REQUESTS, "Requests by transport, route and status");
    describe_histogram!(
        REQUEST_DURATION,
        Unit::Seconds,
        "Time to the response headers"
    );
    describe_counter!(
        AUTH_REFUSALS,
        "Calls refused by the API-key check, by reason"
    );
    describe_histogram!(
        PREPROCESS_DURATION,
        Unit::Seconds,
        "Scan preprocessing per prediction"
    );
    describe_histogram!(
        QUEUE_DURATION,
        Unit::Seconds,
        "Wait for a batch per prediction"
    );
    describe_histogram!(
        INFERENCE_DURATION,
        Unit::Seconds,
        "The batch's ONNX run per prediction"
    );
    describe_histogram!(
        INFERENCE_REQUEST_DURATION,
        Unit::Seconds,
        "Whole prediction"
    );
    describe_histogram!(BATCH_SIZE, "Scans in the batch of each prediction");
    describe_gauge!(QUEUE_DEPTH, "Predictions admitted and not finished");
    describe_gauge!(QUEUE_CAPACITY, "The queue_capacity setting");
    describe_gauge!(MODEL_READY, "1 while the model has a serving version");
    describe_gauge!(
        MODEL_VERSIONS,
        "Model versions by state (failed: did not load)"
    );
    describe_counter!(MODEL_REQUESTS, "Requests the serving version answered");
    describe_counter!(MODEL_BATCHES, "Batches the serving version ran");
    describe_counter!(
        MODEL_BAD_OUTPUTS,
        "Outputs refused as invalid (not SPD, NaN, p outside [0, 1])"
    );
    describe_counter!(MODEL_RUNTIME_ERRORS, "ONNX Runtime errors");
    describe_gauge!(JOBS, "Jobs in the database by kind and state");
    describe_counter!(WORK_ITEMS, "Work-item outcomes in this process by kind");
    describe_gauge!(WORK_ITEMS_LEASED, "Work items leased now");
    describe_gauge!(
        HEARTBEAT_AGE,
        Unit::Seconds,
        "Longest time since a leased item's heartbeat"
    );
    describe_gauge!(
        ITEMS_PER_MINUTE,
        "Work items finished in the last 60 s by kind"
    );
}

/// One answered request.
pub fn request(transport: &'static str, route: String, status: String, elapsed: Duration) {
    metrics::histogram!(REQUEST_DURATION, "transport" => transport, "route" => route.clone())
        .record(elapsed.as_secs_f64());
    metrics::counter!(REQUESTS, "transport" => transport, "route" => route, "status" => status)
        .increment(1);
}

/// One refused call.
pub fn refusal(reason: &'static str) {
    metrics::counter!(AUTH_REFUSALS, "reason" => reason).increment(1);
}

/// The stages of one successful prediction.
pub fn prediction(model: &str, stages: [Duration; 4], batch_size: usize) {
    let [preprocess, queue, inference, total] = stages;
    for (name, d) in [
        (PREPROCESS_DURATION, preprocess),
        (QUEUE_DURATION, queue),
        (INFERENCE_DURATION, inference),
        (INFERENCE_REQUEST_DURATION, total),
    ] {
        metrics::histogram!(name, "model" => model.to_string()).record(d.as_secs_f64());
    }
    metrics::histogram!(BATCH_SIZE, "model" => model.to_string()).record(batch_size as f64);
}

/// One work-item outcome (see [`WORK_ITEMS`]).
pub fn work_item(kind: &str, outcome: &'static str) {
    metrics::counter!(WORK_ITEMS, "kind" => kind.to_string(), "outcome" => outcome).increment(1);
}

/// One model name's state at scrape time.
pub struct ModelGauges {
    pub name: String,
    pub ready: bool,
    /// (state, versions in it) for every state.
    pub versions: Vec<(&'static str, usize)>,
    /// (version, requests, batches, bad outputs, runtime errors) of the serving version.
    pub serving: Option<(u64, [u64; 4])>,
}

/// The state read at scrape time.
pub struct Snapshot {
    pub models: Vec<ModelGauges>,
    pub queue_depth: usize,
    pub queue_capacity: usize,
    /// (kind, state, jobs) for every kind and state, zeros included.
    pub jobs: Vec<(&'static str, &'static str, i64)>,
    pub leased: i64,
    pub heartbeat_age: Option<Duration>,
    /// (kind, items finished in the last minute) for every kind.
    pub done_last_minute: Vec<(&'static str, i64)>,
}

/// Sets the scrape-time gauges from `snapshot` and renders everything as Prometheus text.
pub fn render(snapshot: &Snapshot) -> String {
    let handle = handle();
    for m in &snapshot.models {
        let name = m.name.clone();
        metrics::gauge!(MODEL_READY, "model" => name.clone()).set(f64::from(u8::from(m.ready)));
        for &(state, n) in &m.versions {
            metrics::gauge!(MODEL_VERSIONS, "model" => name.clone(), "state" => state)
                .set(n as f64);
        }
        if let Some((version, [requests, batches, bad, errors])) = m.serving {
            let labels = [("model", name.clone()), ("version", version.to_string())];
            metrics::counter!(MODEL_REQUESTS, &labels).absolute(requests);
            metrics::counter!(MODEL_BATCHES, &labels).absolute(batches);
            metrics::counter!(MODEL_BAD_OUTPUTS, &labels).absolute(bad);
            metrics::counter!(MODEL_RUNTIME_ERRORS, &labels).absolute(errors);
        }
    }
    metrics::gauge!(QUEUE_DEPTH).set(snapshot.queue_depth as f64);
    metrics::gauge!(QUEUE_CAPACITY).set(snapshot.queue_capacity as f64);
    for &(kind, state, n) in &snapshot.jobs {
        metrics::gauge!(JOBS, "kind" => kind, "state" => state).set(n as f64);
    }
    metrics::gauge!(WORK_ITEMS_LEASED).set(snapshot.leased as f64);
    metrics::gauge!(HEARTBEAT_AGE).set(snapshot.heartbeat_age.map_or(0.0, |d| d.as_secs_f64()));
    for &(kind, n) in &snapshot.done_last_minute {
        metrics::gauge!(ITEMS_PER_MINUTE, "kind" => kind).set(n as f64);
    }
    handle.run_upkeep();
    handle.render()
}
