//! Dynamic batching over a pool of sessions.
//!
//! `Session::run` needs `&mut`, so each session is owned by one dedicated thread. Requests go into
//! one shared queue; a free thread takes the oldest request, then everything already queued behind
//! it up to `max_batch`, and — if the batch is still not full — waits at most `max_delay` for more.
//! While a batch runs, new requests pile up and form the next one, so under load batches grow by
//! themselves and at low load a request waits at most `max_delay`. A request whose deadline has
//! passed by the time it is taken is answered [`InferError::DeadlineExceeded`] without running.
//! Each request gets exactly one answer through its callback, also when the batcher is dropped
//! (queued requests are still run: dropping only closes the queue).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TryRecvError};
use ort::session::Session;
use serde::Serialize;

use super::onnx::{Floor, answer, infer};
use crate::geometry::Cov6;

/// Batch size and wait limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchConfig {
    /// Most requests run together.
    pub max_batch: usize,
    /// Longest a non-full batch waits for more requests after its first one was taken.
    pub max_delay: Duration,
}

impl Default for BatchConfig {
    fn default() -> Self {
        Self {
            max_batch: 8,
            max_delay: Duration::from_micros(500),
        }
    }
}

/// One answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Inference {
    /// Σ = L Lᵀ + Λ, sensor frame, SI units.
    pub covariance: Cov6,
    /// p, for a two-part model.
    pub outlier_probability: Option<f64>,
    /// From [`Batcher::submit`] until its batch started.
    pub queued: Duration,
    /// The batch's `Session::run`.
    pub inference: Duration,
    /// Requests in that batch.
    pub batch_size: usize,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InferError {
    #[error("the deadline passed while the request waited for inference")]
    DeadlineExceeded,
    /// The model's output for this request was not a valid Cholesky factor or probability.
    #[error("the model returned an invalid output: {0}")]
    BadOutput(String),
    #[error("ONNX Runtime failed: {0}")]
    Runtime(String),
}

/// Reply callback; called exactly once.
pub type Reply = Box<dyn FnOnce(Result<Inference, InferError>) + Send>;

struct Request {
    points: Vec<[f32; 3]>,
    /// chol P, for a model with the `scan_prior_cholesky` input.
    prior: Option<[f32; 36]>,
    deadline: Option<Instant>,
    submitted: Instant,
    reply: Reply,
}

/// Counters a model version exposes.
#[derive(Debug, Default)]
pub struct Counters {
    pub requests: AtomicU64,
    pub batches: AtomicU64,
    pub bad_outputs: AtomicU64,
    pub runtime_errors: AtomicU64,
    pub deadline_exceeded: AtomicU64,
}

/// A snapshot of [`Counters`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, utoipa::ToSchema)]
pub struct CounterSnapshot {
    pub requests: u64,
    pub batches: u64,
    pub bad_outputs: u64,
    pub runtime_errors: u64,
    pub deadline_exceeded: u64,
}

impl Counters {
    pub fn snapshot(&self) -> CounterSnapshot {
        CounterSnapshot {
            requests: self.requests.load(Ordering::Relaxed),
            batches: self.batches.load(Ordering::Relaxed),
            bad_outputs: self.bad_outputs.load(Ordering::Relaxed),
            runtime_errors: self.runtime_errors.load(Ordering::Relaxed),
            deadline_exceeded: self.deadline_exceeded.load(Ordering::Relaxed),
        }
    }
}

/// The queue and its session threads. Dropping it closes the queue; the threads finish what is
/// queued and exit.
pub struct Batcher {
    tx: Option<Sender<Request>>,
    counters: Arc<Counters>,
}

impl Batcher {
    /// One thread per session (named `infer-<label>-<i>`); every input has `num_points` points;
    /// every answer's Σ gets `floor` (the model's Λ).
    pub fn start(
        label: &str,
        sessions: Vec<Session>,
        num_points: usize,
        floor: Floor,
        config: BatchConfig,
    ) -> std::io::Result<Batcher> {
        let (tx, rx) = crossbeam_channel::unbounded::<Request>();
        let counters = Arc::new(Counters::default());
        for (i, session) in sessions.into_iter().enumerate() {
            let rx = rx.clone();
            let counters = counters.clone();
            // Detached: it exits once the queue is closed and drained.
            std::thread::Builder::new()
                .name(format!("infer-{label}-{i}"))
                .spawn(move || run_thread(session, rx, num_points, floor, config, &counters))?;
        }
        Ok(Batcher {
            tx: Some(tx),
            counters,
        })
    }

    /// Queues one input of exactly `num_points` points (with chol P of its scan prior when the
    /// model takes one); `reply` is called once with the answer.
    pub fn submit(
        &self,
        points: Vec<[f32; 3]>,
        prior: Option<[f32; 36]>,
        deadline: Option<Instant>,
        reply: Reply,
    ) {
        let request = Request {
            points,
            prior,
            deadline,
            submitted: Instant::now(),
            reply,
        };
        let tx = self.tx.as_ref().expect("open until dropped");
        if let Err(e) = tx.send(request) {
            // Only if every thread died (a panic in ONNX Runtime): answer instead of hanging.
            (e.into_inner().reply)(Err(InferError::Runtime(
                "the inference threads of this model have stopped".into(),
            )));
        }
    }

    pub fn counters(&self) -> &Counters {
        &self.counters
    }
}

impl Drop for Batcher {
    fn drop(&mut self) {
        // Closing the queue is enough: the threads drain it and exit on their own.
        self.tx = None;
    }
}

fn run_thread(
    mut session: Session,
    rx: Receiver<Request>,
    num_points: usize,
    floor: Floor,
    config: BatchConfig,
    counters: &Counters,
) {
    let max_batch = config.max_batch.max(1);
    let mut flat: Vec<f32> = Vec::new();
    let mut priors: Vec<f32> = Vec::new();
    while let Ok(first) = rx.recv() {
        let mut batch = vec![first];
        // What is already waiting, then a short wait for more.
        while batch.len() < max_batch {
            match rx.try_recv() {
                Ok(r) => batch.push(r),
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => break,
            }
        }
        if batch.len() < max_batch && !config.max_delay.is_zero() {
            let until = Instant::now() + config.max_delay;
            while batch.len() < max_batch {
                match rx.recv_deadline(until) {
                    Ok(r) => batch.push(r),
                    Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => break,
                }
            }
        }
        let started = Instant::now();
        let mut live = Vec::with_capacity(batch.len());
        for r in batch {
            counters.requests.fetch_add(1, Ordering::Relaxed);
            if r.deadline.is_some_and(|d| d <= started) {
                counters.deadline_exceeded.fetch_add(1, Ordering::Relaxed);
                (r.reply)(Err(InferError::DeadlineExceeded));
            } else {
                debug_assert_eq!(r.points.len(), num_points);
                live.push(r);
            }
        }
        if live.is_empty() {
            continue;
        }
        flat.clear();
        priors.clear();
        for r in &live {
            flat.extend(r.points.iter().flatten());
            priors.extend(r.prior.iter().flatten());
        }
        counters.batches.fetch_add(1, Ordering::Relaxed);
        let result = infer(&mut session, &flat, &priors, num_points);
        let inference = started.elapsed();
        let batch_size = live.len();
        match result {
            Ok(factors) => {
                for (r, raw) in live.into_iter().zip(factors) {
                    let answer = answer(&raw, &floor)
                        .map(|a| Inference {
                            covariance: a.covariance,
                            outlier_probability: a.outlier_probability,
                            queued: started - r.submitted,
                            inference,
                            batch_size,
                        })
                        .map_err(|e| {
                            counters.bad_outputs.fetch_add(1, Ordering::Relaxed);
                            InferError::BadOutput(e)
                        });
                    (r.reply)(answer);
                }
            }
            Err(e) => {
                counters.runtime_errors.fetch_add(1, Ordering::Relaxed);
                tracing::error!(error = %e, batch_size, "inference failed");
                for r in live {
                    (r.reply)(Err(InferError::Runtime(e.clone())));
                }
            }
        }
    }
}
