//! Queue claim throughput and latency (issue 17): C concurrent claimers (1 and 8) drain one job of
//! N items, each claim followed by its completion, on SQLite and — when `SCANCOV_TEST_PG` names a
//! server (`make bench-claims` sets the local one) — on PostgreSQL, each in a fresh database.
//! Prints items/s (a claim and its completion each) and the p50/p99 latency of one claim.
//!
//! `cargo bench --bench claims` measures N = 2000; under `cargo test` (no `--bench` argument) it
//! runs N = 40 once as a smoke test.

#[path = "../tests/support/db.rs"]
mod db;

use std::time::{Duration, Instant};

use scancov::jobs::queue::submit;
use scancov::jobs::spec::{JobSpec, LabellingJob};
use scancov::labelling::{LabelSpec, Scenario};
use scancov::store::Store;

fn spec(frames: usize) -> JobSpec {
    JobSpec::Labelling(LabellingJob {
        sequence: "seq".into(),
        sequence_dir: "/nowhere/seq".into(),
        frame_start: 0,
        frame_end: frames,
        stride: 1,
        skipped: vec![],
        label: LabelSpec::new(Scenario::Localization),
    })
}

/// Drains one job of `items` with `claimers` tasks: (seconds, claim latencies).
async fn drain(store: &Store, items: usize, claimers: usize) -> (f64, Vec<Duration>) {
    submit(store, &spec(items), None, None).await.unwrap();
    let started = Instant::now();
    let tasks: Vec<_> = (0..claimers)
        .map(|c| {
            let store = store.clone();
            tokio::spawn(async move {
                let owner = format!("bench-{c}");
                let mut latencies = Vec::new();
                loop {
                    let t0 = Instant::now();
                    let Some(claim) = store.claim(&owner, 60_000, 3, None).await.unwrap() else {
                        break;
                    };
                    latencies.push(t0.elapsed());
                    assert!(store.complete(&claim, &owner, None).await.unwrap());
                }
                latencies
            })
        })
        .collect();
    let mut all = Vec::new();
    for t in tasks {
        all.extend(t.await.unwrap());
    }
    assert_eq!(all.len(), items, "every item claimed once");
    (started.elapsed().as_secs_f64(), all)
}

fn quantile(sorted: &[Duration], q: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i].as_secs_f64() * 1e3
}

fn main() {
    let measure = std::env::args().any(|a| a == "--bench");
    let items = if measure { 2000 } else { 40 };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(8)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        println!("backend     claimers  items   items/s  claim p50 (ms)  claim p99 (ms)");
        for backend in ["sqlite", "postgres"] {
            for claimers in [1, 8] {
                let (_db, store) = match backend {
                    "sqlite" => db::sqlite().await,
                    _ => match db::postgres().await {
                        Some(found) => found,
                        None => continue,
                    },
                };
                let (seconds, mut latencies) = drain(&store, items, claimers).await;
                latencies.sort_unstable();
                println!(
                    "{backend:<10}  {claimers:>8}  {items:>5}  {:>8.0}  {:>14.2}  {:>14.2}",
                    items as f64 / seconds,
                    quantile(&latencies, 0.5),
                    quantile(&latencies, 0.99)
                );
                store.close().await;
            }
        }
    });
}
