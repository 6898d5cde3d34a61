//! `scancov loadtest`: drives a running server's `Predict` over gRPC at several concurrency levels
//! and reports throughput and latency percentiles (client side, preprocessing included), the
//! server-side split (preprocess / queue / inference, batch size), errors by status code,
//! optionally `ReloadModel` calls spread over the run and the server's resident memory.
//! `--direct` first measures the model's own throughput on batches run back to back, in this
//! process, without gRPC: the ceiling the server's batching is compared with.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use serde::Serialize;

use scancov::cloud::io::read_cloud;
use scancov::icp::ScanAnalysis;
use scancov::model::onnx::{self, SessionOptions};
use scancov::model::runtime;
use scancov::proto as pb;
use scancov::proto::covariance_service_client::CovarianceServiceClient;

#[derive(Args, Debug)]
pub struct LoadtestArgs {
    /// The server's gRPC address.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    grpc: String,
    /// The scan every request sends (.bin, .pcd or .ply), as packed xyz float32.
    #[arg(long, value_name = "FILE")]
    scan: PathBuf,
    /// Model name; empty: the server's default model.
    #[arg(long, default_value = "")]
    model: String,
    /// Concurrency levels, comma separated: that many requests in flight at once.
    #[arg(long, value_delimiter = ',', default_value = "1,8,64")]
    concurrency: Vec<usize>,
    /// Seconds per level (after the warm-up).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Requests per level instead of a duration.
    #[arg(long)]
    requests: Option<usize>,
    /// Seconds of unmeasured requests before each level.
    #[arg(long, default_value_t = 2.0)]
    warmup_seconds: f64,
    /// ReloadModel calls spread evenly over the measured run (all levels together).
    #[arg(long, default_value_t = 0)]
    reloads: usize,
    /// Report this process's resident memory (VmRSS) before and after each level: the server's
    /// pid, on the same machine.
    #[arg(long, value_name = "PID")]
    server_pid: Option<u32>,
    /// First measure this model file's own throughput on back-to-back batches, in-process.
    #[arg(long, value_name = "FILE")]
    direct: Option<PathBuf>,
    /// Batch sizes for --direct.
    #[arg(long, value_delimiter = ',', default_value = "1,8")]
    direct_batch: Vec<usize>,
    /// Send each worker's requests on one PredictStream (a vehicle's stream: a request, its
    /// answer, the next) instead of unary Predict calls.
    #[arg(long)]
    stream: bool,
    /// Print the results as JSON.
    #[arg(long)]
    json: bool,
    /// API key sent as `authorization: Bearer KEY` when the server has `api_keys` (role
    /// predict; admin for --reloads).
    #[arg(long, env = "SCANCOV_API_KEY", hide_env_values = true)]
    api_key: Option<String>,
}

/// Adds the `authorization` header to every call when a key was given.
#[derive(Clone)]
struct Bearer(Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>>);

impl tonic::service::Interceptor for Bearer {
    fn call(
        &mut self,
        mut request: tonic::Request<()>,
    ) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(value) = &self.0 {
            request
                .metadata_mut()
                .insert("authorization", value.clone());
        }
        Ok(request)
    }
}

type Client = CovarianceServiceClient<
    tonic::service::interceptor::InterceptedService<tonic::transport::Channel, Bearer>,
>;

#[derive(Debug, Default, Serialize)]
struct Level {
    concurrency: usize,
    ok: usize,
    errors: BTreeMap<String, usize>,
    seconds: f64,
    throughput_per_s: f64,
    latency_ms: Percentiles,
    server_mean_ms: ServerSplit,
    mean_batch_size: f64,
    rss_kib_before: Option<u64>,
    rss_kib_after: Option<u64>,
}

#[derive(Debug, Default, Serialize)]
struct Percentiles {
    p50: f64,
    p90: f64,
    p99: f64,
    max: f64,
    mean: f64,
}

#[derive(Debug, Default, Serialize)]
struct ServerSplit {
    preprocess: f64,
    queue: f64,
    inference: f64,
}

#[derive(Debug, Serialize)]
struct Direct {
    batch: usize,
    scans_per_s: f64,
    ms_per_batch: f64,
}

fn percentiles(mut v: Vec<f64>) -> Percentiles {
    if v.is_empty() {
        return Percentiles::default();
    }
    v.sort_by(f64::total_cmp);
    // Nearest rank.
    let at = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    Percentiles {
        p50: at(0.50),
        p90: at(0.90),
        p99: at(0.99),
        max: *v.last().expect("non-empty"),
        mean: v.iter().sum::<f64>() / v.len() as f64,
    }
}

fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
}

fn direct(args: &LoadtestArgs, file: &PathBuf) -> anyhow::Result<Vec<Direct>> {
    let env = runtime::environment(None)?;
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let mut model = onnx::load(env, "direct", 0, file, &bytes, SessionOptions::default())?;
    let scan = read_cloud(&args.scan)?;
    let n = model.info.preprocess.num_points;
    let prior = model
        .info
        .scan_prior
        .is_some()
        .then(|| ScanAnalysis::of(&scan).prior_cholesky());
    let one: Vec<f32> = model
        .info
        .preprocess
        .apply(&scan)?
        .iter()
        .flatten()
        .copied()
        .collect();
    let mut out = Vec::new();
    for &b in &args.direct_batch {
        let flat: Vec<f32> = one.iter().copied().cycle().take(one.len() * b).collect();
        let priors: Vec<f32> = prior
            .iter()
            .flatten()
            .copied()
            .cycle()
            .take(36 * b)
            .collect();
        let warm = Instant::now();
        while warm.elapsed().as_secs_f64() < args.warmup_seconds.min(2.0) {
            onnx::infer(&mut model.sessions[0], &flat, &priors, n).map_err(anyhow::Error::msg)?;
        }
        let start = Instant::now();
        let mut batches = 0usize;
        while start.elapsed().as_secs_f64() < args.seconds {
            onnx::infer(&mut model.sessions[0], &flat, &priors, n).map_err(anyhow::Error::msg)?;
            batches += 1;
        }
        let secs = start.elapsed().as_secs_f64();
        out.push(Direct {
            batch: b,
            scans_per_s: (batches * b) as f64 / secs,
            ms_per_batch: secs * 1e3 / batches as f64,
        });
    }
    Ok(out)
}

struct Sample {
    latency_ms: f64,
    /// The error: the gRPC code (`{:?}` of tonic's, e.g. `Unavailable`) of a failed call or
    /// stream, or a stream's error answer as the server names it (`INVALID_ARGUMENT`).
    result: Result<pb::PredictResponse, String>,
}

/// Shared by a level's workers: requests left (with `--requests`) and requests done.
struct Budget {
    until: Option<Instant>,
    remaining: std::sync::Arc<std::sync::atomic::AtomicIsize>,
    done: std::sync::Arc<std::sync::atomic::AtomicUsize>,
}

impl Budget {
    fn another(&self) -> bool {
        self.until.is_none_or(|u| Instant::now() < u)
            && self
                .remaining
                .fetch_sub(1, std::sync::atomic::Ordering::Relaxed)
                > 0
    }

    /// One request's outcome, `t` its start.
    fn record(
        &self,
        samples: &mut Vec<Sample>,
        t: Instant,
        result: Result<pb::PredictResponse, String>,
    ) {
        samples.push(Sample {
            latency_ms: t.elapsed().as_secs_f64() * 1e3,
            result,
        });
        self.done.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }
}

/// One worker's requests as unary calls.
async fn unary(mut c: Client, r: pb::PredictRequest, budget: Budget) -> Vec<Sample> {
    let mut samples = Vec::new();
    while budget.another() {
        let t = Instant::now();
        let result = c
            .predict(r.clone())
            .await
            .map(tonic::Response::into_inner)
            .map_err(|s| format!("{:?}", s.code()));
        budget.record(&mut samples, t, result);
    }
    samples
}

/// One worker's requests on one PredictStream, each sent when the previous one's answer came;
/// a stream that breaks counts its error and a new one opens.
async fn streamed(mut c: Client, r: pb::PredictRequest, budget: Budget) -> Vec<Sample> {
    let mut samples = Vec::new();
    'streams: while budget.another() {
        let (tx, rx) = tokio::sync::mpsc::channel(1);
        let t = Instant::now();
        let mut answers = match c
            .predict_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await
        {
            Ok(r) => r.into_inner(),
            Err(s) => {
                budget.record(&mut samples, t, Err(format!("{:?}", s.code())));
                continue;
            }
        };
        let mut first = true;
        loop {
            if !first && !budget.another() {
                break 'streams;
            }
            first = false;
            let t = Instant::now();
            let sent = tx.send(r.clone()).await.is_ok();
            // An error answer leaves the stream open; its end or a failed stream does not.
            let (result, ended) = match answers.message().await {
                Ok(Some(answer)) => match answer.result {
                    Some(pb::predict_stream_response::Result::Prediction(p)) => (Ok(p), false),
                    Some(pb::predict_stream_response::Result::Error(e)) => (Err(e.code), false),
                    None => (Err("EMPTY_ANSWER".into()), false),
                },
                Ok(None) => (Err("STREAM_ENDED".into()), true),
                Err(s) => (Err(format!("{:?}", s.code())), true),
            };
            budget.record(&mut samples, t, result);
            if ended || !sent {
                continue 'streams;
            }
        }
    }
    samples
}

#[allow(clippy::too_many_arguments)]
async fn level(
    client: &Client,
    request: &pb::PredictRequest,
    stream: bool,
    concurrency: usize,
    until: Option<Instant>,
    requests: Option<usize>,
    done: &std::sync::Arc<std::sync::atomic::AtomicUsize>,
) -> (Vec<Sample>, f64) {
    let remaining = std::sync::Arc::new(std::sync::atomic::AtomicIsize::new(
        requests.map_or(isize::MAX, |r| r as isize),
    ));
    let start = Instant::now();
    let tasks: Vec<_> = (0..concurrency)
        .map(|_| {
            let budget = Budget {
                until,
                remaining: remaining.clone(),
                done: done.clone(),
            };
            let (c, r) = (client.clone(), request.clone());
            if stream {
                tokio::spawn(streamed(c, r, budget))
            } else {
                tokio::spawn(unary(c, r, budget))
            }
        })
        .collect();
    let mut all = Vec::new();
    for t in tasks {
        all.extend(t.await.expect("load task"));
    }
    (all, start.elapsed().as_secs_f64())
}

pub fn run(args: LoadtestArgs) -> anyhow::Result<()> {
    let directs = match &args.direct {
        Some(file) => direct(&args, file)?,
        None => Vec::new(),
    };
    let scan = read_cloud(&args.scan)?;
    let mut data = Vec::with_capacity(scan.len() * 12);
    for p in scan.points() {
        for v in [p.x, p.y, p.z] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    let request = pb::PredictRequest {
        model: args.model.clone(),
        scan: Some(pb::Scan {
            data,
            layout: pb::PointLayout::Xyz as i32,
            ..Default::default()
        }),
        pose: None,
        request_id: String::new(),
        skip_scan_diagnostics: false,
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let levels = runtime.block_on(async {
        let bearer = match &args.api_key {
            Some(key) => Some(
                format!("Bearer {key}")
                    .parse()
                    .context("the API key must be printable ASCII")?,
            ),
            None => None,
        };
        let channel = tonic::transport::Endpoint::from_shared(args.grpc.clone())
            .with_context(|| format!("the address {}", args.grpc))?
            .connect()
            .await
            .with_context(|| format!("connecting to {}", args.grpc))?;
        let client: Client = CovarianceServiceClient::with_interceptor(channel, Bearer(bearer))
            .max_encoding_message_size(usize::MAX);
        // Reloads spread evenly over the measured run: by completed requests with --requests,
        // by time otherwise.
        let done = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let reloader = (args.reloads > 0).then(|| {
            let mut c = client.clone();
            let levels = args.concurrency.len();
            let total_requests = args.requests.map(|r| r * levels);
            let total_time = args.seconds * levels as f64;
            let (name, count, done) = (args.model.clone(), args.reloads, done.clone());
            tokio::spawn(async move {
                let start = Instant::now();
                let mut failed = 0usize;
                for k in 1..=count {
                    let due = k as f64 / (count + 1) as f64;
                    loop {
                        let progress = match total_requests {
                            Some(t) => {
                                done.load(std::sync::atomic::Ordering::Relaxed) as f64
                                    / t.max(1) as f64
                            }
                            None => start.elapsed().as_secs_f64() / total_time,
                        };
                        if progress >= due {
                            break;
                        }
                        tokio::time::sleep(Duration::from_millis(10)).await;
                    }
                    let r = c
                        .reload_model(pb::ReloadModelRequest { name: name.clone() })
                        .await;
                    if r.is_err() {
                        failed += 1;
                    }
                }
                (count, failed)
            })
        });
        let mut levels = Vec::new();
        for &c in &args.concurrency {
            let c = c.max(1);
            let warm = Instant::now() + Duration::from_secs_f64(args.warmup_seconds);
            let unmeasured = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
            level(
                &client,
                &request,
                args.stream,
                c,
                Some(warm),
                None,
                &unmeasured,
            )
            .await;
            let rss_kib_before = args.server_pid.and_then(rss_kib);
            let until = args
                .requests
                .is_none()
                .then(|| Instant::now() + Duration::from_secs_f64(args.seconds));
            let (samples, seconds) = level(
                &client,
                &request,
                args.stream,
                c,
                until,
                args.requests,
                &done,
            )
            .await;
            let mut out = Level {
                concurrency: c,
                seconds,
                rss_kib_before,
                rss_kib_after: args.server_pid.and_then(rss_kib),
                ..Level::default()
            };
            let mut latencies = Vec::new();
            let (mut pre, mut queue, mut inf, mut batch) = (0.0, 0.0, 0.0, 0.0);
            for s in samples {
                match s.result {
                    Ok(r) => {
                        latencies.push(s.latency_ms);
                        let t = r.timings.unwrap_or_default();
                        pre += t.preprocess_ms;
                        queue += t.queue_ms;
                        inf += t.inference_ms;
                        batch += r.batch_size as f64;
                    }
                    Err(code) => *out.errors.entry(code).or_default() += 1,
                }
            }
            out.ok = latencies.len();
            let k = out.ok.max(1) as f64;
            out.throughput_per_s = out.ok as f64 / seconds;
            out.server_mean_ms = ServerSplit {
                preprocess: pre / k,
                queue: queue / k,
                inference: inf / k,
            };
            out.mean_batch_size = batch / k;
            out.latency_ms = percentiles(latencies);
            levels.push(out);
        }
        let reloads = match reloader {
            Some(h) => Some(h.await?),
            None => None,
        };
        anyhow::Ok((levels, reloads))
    })?;
    let (levels, reloads) = levels;
    if args.json {
        let out = serde_json::json!({
            "direct": directs,
            "levels": levels,
            "reloads": reloads.map(|(n, failed)| serde_json::json!({"requested": n, "failed": failed})),
            "scan_points": scan.len(),
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!("scan: {} points, {}", scan.len(), args.scan.display());
    for d in &directs {
        println!(
            "direct (no gRPC) batch {:>3}: {:>7.1} scans/s ({:.1} ms per batch)",
            d.batch, d.scans_per_s, d.ms_per_batch
        );
    }
    println!(
        "{:>5} {:>7} {:>8} {:>8} {:>8} {:>8} {:>8}   server: pre / queue / infer ms, batch   errors",
        "conc", "ok", "req/s", "p50 ms", "p90 ms", "p99 ms", "max ms"
    );
    for l in &levels {
        println!(
            "{:>5} {:>7} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1}   {:.1} / {:.1} / {:.1}, {:.1}   {:?}",
            l.concurrency,
            l.ok,
            l.throughput_per_s,
            l.latency_ms.p50,
            l.latency_ms.p90,
            l.latency_ms.p99,
            l.latency_ms.max,
            l.server_mean_ms.preprocess,
            l.server_mean_ms.queue,
            l.server_mean_ms.inference,
            l.mean_batch_size,
            l.errors
        );
        if let (Some(a), Some(b)) = (l.rss_kib_before, l.rss_kib_after) {
            println!(
                "      server RSS {:.1} → {:.1} MiB",
                a as f64 / 1024.0,
                b as f64 / 1024.0
            );
        }
    }
    if let Some((n, failed)) = reloads {
        println!("reloads: {n} requested, {failed} failed");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let p = percentiles((1..=100).map(f64::from).collect());
        assert_eq!((p.p50, p.p90, p.p99, p.max), (50.0, 90.0, 99.0, 100.0));
        assert_eq!(p.mean, 50.5);
        let p = percentiles(vec![3.0]);
        assert_eq!((p.p50, p.p99), (3.0, 3.0));
    }
}
