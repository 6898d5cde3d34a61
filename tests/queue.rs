//! The durable queue on both backends — a real SQLite file and a real PostgreSQL database (issue
//! 17; `SCANCOV_TEST_PG`, see support/db.rs), each test body run on both: claiming, leases,
//! rescue, retries, exactly-once labels, cancel, delete, idempotency, and workers keeping a long
//! item's lease by heartbeats.

#[path = "support/db.rs"]
mod db;

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use nalgebra::{Matrix6, Vector6};
use tokio::sync::Notify;

use scancov::jobs::JobState;
use scancov::jobs::queue::{InFlight, Progress, QueueError, Submitted, submit};
use scancov::jobs::spec::{JobSpec, LabellingJob};
use scancov::jobs::worker::{
    Executor, ItemError, WorkerConfig, WorkerPool, host_identity, release_dead_local_leases,
};
use scancov::labelling::{LabelSpec, MapWindow, ReferenceStats, Scenario, Timings};
use scancov::shutdown::Shutdown;
use scancov::store::jobs::Submitter;
use scancov::store::labels::LabelStats;
use scancov::store::{LabelRow, Store};

fn spec(frames: usize, seed: u64) -> JobSpec {
    let mut label = LabelSpec::new(Scenario::Localization);
    label.seed = seed;
    JobSpec::Labelling(LabellingJob {
        sequence: "seq".into(),
        sequence_dir: "/nowhere/seq".into(),
        frame_start: 0,
        frame_end: frames,
        stride: 1,
        skipped: vec![],
        label,
    })
}

fn label(job_id: i64, frame: i64) -> LabelRow {
    let y = Matrix6::from_fn(|r, c| {
        if r == c {
            0.01 * (frame + 1) as f64
        } else {
            1e-4
        }
    });
    LabelRow {
        id: 0,
        job_id,
        sequence: "seq".into(),
        frame,
        scenario: "localization".into(),
        covariance: y,
        hessian_covariance: y * 1e-4,
        samples: vec![Vector6::repeat(0.1 * frame as f64), Vector6::repeat(-0.25)],
        mean: Vector6::repeat(0.5),
        converged_fraction: 0.75,
        outlier_fraction: Some(0.5),
        self_hessian_covariance: Some(y * 1e-2),
        stats: LabelStats {
            runs: vec![],
            reference: ReferenceStats {
                inliers: 10,
                rmse: 0.01,
                residual_variance: 1e-4,
                condition: 0.3,
                degenerate: false,
                constrained_directions: Some(6),
                self_condition: Some(0.2),
            },
            window: MapWindow {
                first: 0,
                last: 2,
                scans: 2,
                complete: true,
            },
            map_points: 100,
            scan_points: 50,
            timings: Timings::default(),
        },
        label_spec: "{}".into(),
        created_at: 0,
    }
}

/// Submits a job of `frames` frames (no idempotency key) and returns it.
async fn queued(store: &Store, frames: usize, seed: u64) -> scancov::store::JobRow {
    submit(store, &spec(frames, seed), None, None)
        .await
        .unwrap()
        .job()
        .clone()
}

both_backends! {
    #[tokio::test]
    async fn items_are_claimed_once_and_labels_round_trip_exactly(store) {
        let job = queued(&store, 3, 0).await;
        assert_eq!((job.state, job.total_items), (JobState::Queued, 3));
        let a = store.claim("a", 60_000, 3, None).await.unwrap().unwrap();
        let b = store.claim("b", 60_000, 3, None).await.unwrap().unwrap();
        assert_ne!(a.item, b.item, "two workers got the same item");
        assert_eq!(
            store.get_job(job.id).await.unwrap().unwrap().state,
            JobState::Running
        );
        // Someone else's lease cannot complete the item.
        assert!(
            !store
                .complete(&a, "b", Some(&label(job.id, a.item)))
                .await
                .unwrap()
        );
        let row = label(job.id, a.item);
        assert!(store.complete(&a, "a", Some(&row)).await.unwrap());
        // A second completion (e.g. after a retry) is refused and stores nothing twice.
        assert!(!store.complete(&a, "a", Some(&row)).await.unwrap());
        let stored = store.list_labels(job.id, None, 10).await.unwrap();
        assert_eq!(stored.len(), 1);
        let back = &stored[0];
        assert_eq!(back.covariance, row.covariance);
        assert_eq!(back.hessian_covariance, row.hessian_covariance);
        assert_eq!(back.samples, row.samples);
        assert_eq!(back.mean, row.mean);
        assert_eq!(back.stats, row.stats);
        assert!(
            store
                .complete(&b, "b", Some(&label(job.id, b.item)))
                .await
                .unwrap()
        );
        let c = store.claim("a", 60_000, 3, None).await.unwrap().unwrap();
        assert!(store.claim("b", 60_000, 3, None).await.unwrap().is_none());
        assert!(
            store
                .complete(&c, "a", Some(&label(job.id, c.item)))
                .await
                .unwrap()
        );
        let done = store.get_job(job.id).await.unwrap().unwrap();
        assert_eq!((done.state, done.done_items), (JobState::Succeeded, 3));
        let p = Progress::of(&done);
        assert_eq!((p.total, p.done, p.eta_seconds), (3, 3, Some(0.0)));
        // Paging by token.
        let first = store.list_labels(job.id, None, 2).await.unwrap();
        let rest = store
            .list_labels(job.id, Some(first[1].id), 2)
            .await
            .unwrap();
        assert_eq!((first.len(), rest.len()), (2, 1));
    }
}

both_backends! {
    #[tokio::test]
    async fn an_expired_lease_is_taken_over_and_the_dead_worker_cannot_complete(store) {
        let job = queued(&store, 1, 0).await;
        let dead = store.claim("dead", 50, 3, None).await.unwrap().unwrap();
        assert!(
            store
                .claim("live", 60_000, 3, None)
                .await
                .unwrap()
                .is_none(),
            "lease still valid"
        );
        tokio::time::sleep(std::time::Duration::from_millis(80)).await;
        assert!(!store.heartbeat(&dead, "live", 1000).await.unwrap());
        let live = store.claim("live", 60_000, 3, None).await.unwrap().unwrap();
        assert_eq!((live.item, live.attempt), (dead.item, 2));
        assert!(
            !store.heartbeat(&dead, "dead", 1000).await.unwrap(),
            "the dead lease was renewed"
        );
        assert!(
            !store
                .complete(&dead, "dead", Some(&label(job.id, 0)))
                .await
                .unwrap()
        );
        // Nor can it fail the item it lost, for good or for a retry: the live lease stands and the
        // job counts no failure.
        store
            .fail(&dead, "dead", "woke up late", false)
            .await
            .unwrap();
        store
            .fail(&dead, "dead", "woke up late", true)
            .await
            .unwrap();
        let item = store.work_item(job.id, live.item).await.unwrap().unwrap();
        assert_eq!(
            (item.state.as_str(), item.lease_owner.as_deref()),
            ("leased", Some("live"))
        );
        let j = store.get_job(job.id).await.unwrap().unwrap();
        assert_eq!(
            (j.state, j.failed_items, j.attempts),
            (JobState::Running, 0, 2)
        );
        assert!(
            store
                .complete(&live, "live", Some(&label(job.id, 0)))
                .await
                .unwrap()
        );
        assert_eq!(store.list_labels(job.id, None, 10).await.unwrap().len(), 1);
    }
}

both_backends! {
    /// Eight claimers racing over one job's 200 items: every item is claimed and completed
    /// exactly once, none is lost, and the job ends succeeded with 200 attempts.
    #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
    async fn eight_concurrent_claimers_take_each_item_exactly_once(store) {
        let job = queued(&store, 200, 0).await;
        let claimers: Vec<_> = (0..8)
            .map(|c| {
                let store = store.clone();
                tokio::spawn(async move {
                    let owner = format!("claimer-{c}");
                    let mut got = Vec::new();
                    while let Some(claim) = store.claim(&owner, 60_000, 3, None).await.unwrap() {
                        assert!(store.complete(&claim, &owner, None).await.unwrap());
                        got.push(claim.item);
                    }
                    got
                })
            })
            .collect();
        let mut all = Vec::new();
        for c in claimers {
            all.extend(c.await.unwrap());
        }
        all.sort_unstable();
        assert_eq!(all, (0..200).collect::<Vec<i64>>(), "each item exactly once");
        let j = store.get_job(job.id).await.unwrap().unwrap();
        assert_eq!((j.state, j.done_items, j.attempts), (JobState::Succeeded, 200, 200));
    }
}

both_backends! {
    #[tokio::test]
    async fn only_a_jobs_first_claim_writes_its_row_and_its_attempts_are_its_items(store) {
        // Claimers of one job must not queue on its row (PostgreSQL's row locks, issue 17): the
        // first claim starts the job, later ones touch their item alone.
        let job = queued(&store, 3, 0).await;
        store.claim("a", 60_000, 3, None).await.unwrap().unwrap();
        let started = store.get_job(job.id).await.unwrap().unwrap();
        assert_eq!((started.state, started.attempts), (JobState::Running, 1));
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
        let b = store.claim("b", 60_000, 3, None).await.unwrap().unwrap();
        store.claim("c", 60_000, 3, None).await.unwrap().unwrap();
        let j = store.get_job(job.id).await.unwrap().unwrap();
        assert_eq!(
            (j.started_at, j.updated_at),
            (started.started_at, started.updated_at)
        );
        assert_eq!(j.attempts, 3);
        store.release(&b, "b").await.unwrap();
        assert_eq!(store.get_job(job.id).await.unwrap().unwrap().attempts, 2);
    }
}

both_backends! {
    #[tokio::test]
    async fn only_this_hosts_dead_processes_lose_their_leases_at_start_up(store) {
        let job = queued(&store, 4, 0).await;
        // A PID that no longer runs here: a child that has exited.
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let host = host_identity();
        assert_eq!(host.matches('~').count(), 2, "{host}");
        assert!(!host.contains('/'), "{host}");
        let owners = [
            format!("{host}/{dead}/w0"),                 // this host, dead: released
            format!("{host}/{}/w0", std::process::id()), // this process: kept
            format!("{host}x/{dead}/w0"),                // another host identity: kept
            format!("{}/{dead}/w0", host.split('~').next().unwrap()), // a bare hostname: kept
        ];
        for owner in &owners {
            store.claim(owner, 60_000, 3, None).await.unwrap().unwrap();
        }
        assert_eq!(release_dead_local_leases(&store).await.unwrap(), 1);
        let mut left = store.lease_owners().await.unwrap();
        left.sort();
        let mut want = owners[1..].to_vec();
        want.sort();
        assert_eq!(left, want);
        assert_eq!(
            store.item_counts(job.id).await.unwrap()[0],
            1,
            "one item pending again"
        );
    }
}

both_backends! {
    #[tokio::test]
    async fn failures_are_retried_up_to_the_limit_and_the_error_is_kept(store) {
        let job = queued(&store, 1, 0).await;
        for attempt in 1..=3 {
            let c = store.claim("w", 60_000, 3, None).await.unwrap().unwrap();
            assert_eq!(c.attempt, attempt);
            store
                .fail(&c, "w", "disk on fire", attempt < 3)
                .await
                .unwrap();
        }
        assert!(store.claim("w", 60_000, 3, None).await.unwrap().is_none());
        let j = store.get_job(job.id).await.unwrap().unwrap();
        assert_eq!(
            (j.state, j.failed_items, j.attempts),
            (JobState::Failed, 1, 3)
        );
        assert!(j.error.unwrap().contains("disk on fire"));

        // An item whose worker keeps dying fails once its attempts are used up.
        let job = queued(&store, 1, 1).await;
        for _ in 0..2 {
            store.claim("w", 1, 2, None).await.unwrap().unwrap();
            tokio::time::sleep(std::time::Duration::from_millis(5)).await;
        }
        assert!(store.claim("w", 1, 2, None).await.unwrap().is_none());
        let j = store.get_job(job.id).await.unwrap().unwrap();
        assert_eq!(j.state, JobState::Failed);
        assert!(j.error.unwrap().contains("lease expired"), "error kept");
    }
}

both_backends! {
    #[tokio::test]
    async fn release_hands_back_without_counting_and_claims_can_be_scoped_to_a_job(store) {
        let first = queued(&store, 1, 0).await;
        let second = queued(&store, 1, 1).await;
        let c = store
            .claim("w", 60_000, 3, Some(second.id))
            .await
            .unwrap()
            .unwrap();
        assert_eq!(c.job_id, second.id);
        store.release(&c, "w").await.unwrap();
        let again = store
            .claim("w", 60_000, 3, Some(second.id))
            .await
            .unwrap()
            .unwrap();
        assert_eq!(again.attempt, 1, "a released attempt was counted");
        let other = store.claim("w", 60_000, 3, None).await.unwrap().unwrap();
        assert_eq!(other.job_id, first.id);
    }
}

both_backends! {
    #[tokio::test]
    async fn cancel_and_delete(store) {
        let job = queued(&store, 4, 0).await;
        let c = store.claim("w", 60_000, 3, None).await.unwrap().unwrap();
        assert!(
            store
                .complete(&c, "w", Some(&label(job.id, c.item)))
                .await
                .unwrap()
        );
        let running = store.claim("w", 60_000, 3, None).await.unwrap().unwrap();
        let cancelled = store.cancel_job(job.id).await.unwrap().unwrap();
        assert_eq!(cancelled.state, JobState::Cancelled);
        assert!(
            store.claim("w", 60_000, 3, None).await.unwrap().is_none(),
            "claimed after cancel"
        );
        assert!(
            !store.heartbeat(&running, "w", 1000).await.unwrap(),
            "lease survived cancel"
        );
        assert!(
            !store
                .complete(&running, "w", Some(&label(job.id, running.item)))
                .await
                .unwrap()
        );
        assert_eq!(store.item_counts(job.id).await.unwrap(), [0, 0, 1, 0, 3]);
        assert_eq!(
            store.list_labels(job.id, None, 10).await.unwrap().len(),
            1,
            "labels kept"
        );

        assert_eq!(store.delete_job(job.id).await.unwrap(), Some(1));
        assert!(store.get_job(job.id).await.unwrap().is_none());
        assert!(
            store
                .list_labels(job.id, None, 10)
                .await
                .unwrap()
                .is_empty()
        );
        assert_eq!(store.item_counts(job.id).await.unwrap(), [0; 5]);
        assert_eq!(store.delete_job(job.id).await.unwrap(), None);
        assert!(store.cancel_job(job.id).await.unwrap().is_none());
    }
}

both_backends! {
    #[tokio::test]
    async fn idempotent_submission(store) {
        let a = submit(&store, &spec(2, 0), Some("k"), None).await.unwrap();
        let Submitted::Created(job) = a else {
            panic!("not created")
        };
        let b = submit(&store, &spec(2, 0), Some("k"), None).await.unwrap();
        assert_eq!(b, Submitted::Existing(job.clone()));
        match submit(&store, &spec(2, 9), Some("k"), None).await {
            Err(QueueError::KeyConflict { job_id, .. }) => assert_eq!(job_id, job.id),
            other => panic!("expected a key conflict, got {other:?}"),
        }
        assert_eq!(
            store.list_jobs(None, 10).await.unwrap().len(),
            1,
            "a second job was written"
        );
    }
}

both_backends! {
    /// The per-key limit on active jobs holds under concurrent submissions (the count and the insert
    /// are one write transaction), counts only queued and running jobs, and only the key's own.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_submitter_gets_at_most_its_limit_of_active_jobs(store) {
        let car = Some(Submitter {
            name: "car7",
            max_active: 2,
        });
        let tasks: Vec<_> = (0..6)
            .map(|seed| {
                let store = store.clone();
                tokio::spawn(async move { submit(&store, &spec(2, seed), None, car).await })
            })
            .collect();
        let (mut created, mut refused) = (Vec::new(), 0);
        for t in tasks {
            match t.await.unwrap() {
                Ok(Submitted::Created(job)) => created.push(job.id),
                Err(QueueError::TooManyJobs { key, active, limit }) => {
                    assert_eq!((key.as_str(), active, limit), ("car7", 2, 2));
                    refused += 1;
                }
                other => panic!("{other:?}"),
            }
        }
        assert_eq!((created.len(), refused), (2, 4));
        let e = submit(&store, &spec(2, 99), None, car).await.unwrap_err();
        assert!(
            e.to_string()
                .contains("key `car7` already has 2 jobs queued or running"),
            "{e}"
        );
        // Another key, no key, or no limit: not counted against car7.
        let other = Some(Submitter {
            name: "car8",
            max_active: 2,
        });
        assert!(submit(&store, &spec(2, 7), None, other).await.is_ok());
        assert!(submit(&store, &spec(2, 8), None, None).await.is_ok());
        let unlimited = Some(Submitter {
            name: "car7",
            max_active: 0,
        });
        assert!(submit(&store, &spec(2, 9), None, unlimited).await.is_ok());
        // A cancelled job frees its slot.
        store.cancel_job(created[0]).await.unwrap();
        assert!(
            submit(&store, &spec(2, 10), None, car).await.is_err(),
            "the unlimited one counts"
        );
        store.cancel_job(created[1]).await.unwrap();
        assert!(submit(&store, &spec(2, 11), None, car).await.is_ok());
    }
}

#[tokio::test]
async fn reopening_keeps_everything_and_migrations_are_idempotent() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("q.db");
    let id = {
        let store = Store::open(&path).await.unwrap();
        let id = submit(&store, &spec(2, 0), None, None)
            .await
            .unwrap()
            .job()
            .id;
        store.close().await;
        id
    };
    let store = Store::open(&path).await.unwrap();
    let job = store.get_job(id).await.unwrap().unwrap();
    assert_eq!(job.total_items, 2);
    let mode: String = sqlx::query_scalar("PRAGMA journal_mode")
        .fetch_one(store.pool())
        .await
        .unwrap();
    assert_eq!(mode, "wal");
    let fk: i64 = sqlx::query_scalar("PRAGMA foreign_keys")
        .fetch_one(store.pool())
        .await
        .unwrap();
    assert_eq!(fk, 1);
}

/// An executor whose items take `length` (checking the cancel flag every 20 ms, as labelling
/// does between ICP runs); counts the runs started and those stopped by the flag.
fn timed_items(length: Duration) -> (Executor, Arc<AtomicUsize>, Arc<AtomicUsize>) {
    let (started, stopped) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
    let (s, t) = (started.clone(), stopped.clone());
    let executor = Executor::new(move |_, _, _, cancel, _| {
        s.fetch_add(1, Ordering::SeqCst);
        let start = Instant::now();
        while start.elapsed() < length {
            if cancel.load(Ordering::Relaxed) {
                t.fetch_add(1, Ordering::SeqCst);
                return Err(ItemError::Cancelled);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(None)
    });
    (executor, started, stopped)
}

fn pool(
    store: &Store,
    workers: usize,
    lease: Duration,
    executor: Executor,
) -> (WorkerPool, Shutdown) {
    let shutdown = Shutdown::new();
    let config = WorkerConfig {
        workers,
        lease,
        max_attempts: 3,
        poll: Duration::from_millis(50),
        executor,
        pool: None,
    };
    let pool = WorkerPool::start(
        store.clone(),
        config,
        InFlight::default(),
        Arc::new(Notify::new()),
        shutdown.clone(),
    );
    (pool, shutdown)
}

both_backends! {
    /// Issue 14's bug: the heartbeat timer was made anew on every turn of the item's select loop,
    /// which the 1 s progress ticker always won, so no heartbeat was ever sent and an item longer
    /// than its lease was taken over and run again. Lease 3 s, two idle-hungry workers, an item of
    /// 10 s: one attempt, done once, its lease renewed all along.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_long_item_keeps_its_lease_and_runs_exactly_once(store) {
        let job = queued(&store, 1, 0).await;
        let (executor, started, stopped) = timed_items(Duration::from_secs(10));
        let (workers, shutdown) = pool(&store, 2, Duration::from_secs(3), executor);
        let begun = Instant::now();
        let done = loop {
            let row = store.get_job(job.id).await.unwrap().unwrap();
            if row.state.is_finished() {
                break row;
            }
            assert!(
                begun.elapsed() < Duration::from_secs(40),
                "job still {}",
                row.state
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        };
        shutdown.trigger();
        workers.join().await;
        assert_eq!(done.state, JobState::Succeeded, "{:?}", done.error);
        assert_eq!(
            started.load(Ordering::SeqCst),
            1,
            "the item ran more than once"
        );
        assert_eq!(stopped.load(Ordering::SeqCst), 0);
        assert_eq!(done.attempts, 1);
        assert_eq!(done.done_items, 1);
        let item = store.work_item(job.id, 0).await.unwrap().unwrap();
        assert_eq!(item.state, "done");
        assert_eq!(item.attempts, 1);
        // A beat every lease/3 = 1 s over 10 s.
        assert!(
            (7..=11).contains(&item.heartbeats),
            "{} heartbeats in 10 s at one a second",
            item.heartbeats
        );
        assert!(item.heartbeat_at.is_some());
    }
}

both_backends! {
    /// A worker whose heartbeat is refused (another worker holds the lease now) stops its item at
    /// the next beat instead of running it to the end, and leaves the other's lease alone.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_refused_heartbeat_stops_the_item(store) {
        let job = queued(&store, 1, 0).await;
        let (executor, started, stopped) = timed_items(Duration::from_secs(60));
        let lease = Duration::from_secs(3);
        let (workers, shutdown) = pool(&store, 1, lease, executor);
        let begun = Instant::now();
        while store.work_item(job.id, 0).await.unwrap().unwrap().state != "leased" {
            assert!(begun.elapsed() < Duration::from_secs(10), "never claimed");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        // Another host takes the item over (as after an expired lease), far into the future.
        sqlx::query(
            "UPDATE work_items SET lease_owner = 'elsewhere/1/w0', \
             lease_expires_at = lease_expires_at + 3600000 WHERE job_id = $1",
        )
        .bind(job.id)
        .execute(store.pool())
        .await
        .unwrap();
        let taken = Instant::now();
        while stopped.load(Ordering::SeqCst) == 0 {
            assert!(
                taken.elapsed() < lease,
                "the item was not stopped within one lease of losing it"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        shutdown.trigger();
        workers.join().await;
        assert_eq!(started.load(Ordering::SeqCst), 1);
        let item = store.work_item(job.id, 0).await.unwrap().unwrap();
        assert_eq!(item.state, "leased");
        assert_eq!(item.lease_owner.as_deref(), Some("elsewhere/1/w0"));
        let row = store.get_job(job.id).await.unwrap().unwrap();
        assert_eq!(row.done_items, 0);
    }
}

both_backends! {
    /// An item handed back at shutdown is not counted as an attempt: not on the item, and not on
    /// the job's view either.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_item_handed_back_at_shutdown_is_not_counted_on_the_job(store) {
        let job = queued(&store, 1, 0).await;
        let (executor, started, stopped) = timed_items(Duration::from_secs(60));
        let (workers, shutdown) = pool(&store, 1, Duration::from_secs(30), executor);
        let begun = Instant::now();
        while started.load(Ordering::SeqCst) == 0 {
            assert!(begun.elapsed() < Duration::from_secs(10), "never started");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        shutdown.trigger();
        workers.join().await;
        assert_eq!(stopped.load(Ordering::SeqCst), 1);
        let item = store.work_item(job.id, 0).await.unwrap().unwrap();
        assert_eq!((item.state.as_str(), item.attempts), ("pending", 0));
        let row = store.get_job(job.id).await.unwrap().unwrap();
        assert_eq!(
            row.attempts, 0,
            "the job still counts the handed-back attempt"
        );
    }
}
