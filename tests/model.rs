//! The model core with a real ONNX Runtime session on the fixture models of tests/fixtures/models
//! (made by `python -m scancov_train.fixtures fixtures`): the contract checks, inference against an
//! independent f64 recomputation of the fixture's formula, batching, bad outputs, the
//! repository's hot-reload rules, and the covariance service's admission slots.

use std::path::Path;
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use nalgebra::Matrix6;

use scancov::model::batcher::{BatchConfig, Batcher, InferError, Inference};
use scancov::model::onnx::{self, Floor, ModelError, SessionOptions};
use scancov::model::repository::{
    LookupError, Repository, RepositoryConfig, VersionState, probe_scan,
};
use scancov::model::runtime;
use scancov::service::ServiceError;
use scancov::service::covariance::{CovarianceService, PredictInput};

mod support;
use support::models::{assert_close, box_scan, fixture, linear_reference, put_model};

fn env() -> &'static ort::environment::Environment {
    runtime::environment(None).expect("ONNX Runtime: run `make onnxruntime`")
}

fn load(name: &str) -> Result<onnx::LoadedModel, ModelError> {
    let path = fixture(name);
    let bytes = std::fs::read(&path).unwrap();
    onnx::load(env(), "test", 1, &path, &bytes, SessionOptions::default())
}

fn run_one(batcher: &Batcher, points: Vec<[f32; 3]>) -> Result<Inference, InferError> {
    let (tx, rx) = mpsc::channel();
    batcher.submit(
        points,
        None,
        None,
        Box::new(move |r| {
            tx.send(r).unwrap();
        }),
    );
    rx.recv_timeout(Duration::from_secs(30)).unwrap()
}

#[test]
fn linear_fixture_matches_its_formula_through_preprocessing_and_batching() {
    let model = load("linear.onnx").unwrap();
    let info = model.info.clone();
    assert_eq!(info.preprocess.num_points, 256);
    assert_eq!(info.arch, "fixture-linear");
    assert_eq!(info.trained_on, "nothing: untrained test fixture");
    assert_eq!(
        info.sha256,
        onnx::sha256_hex(&std::fs::read(fixture("linear.onnx")).unwrap())
    );
    let batcher = Batcher::start(
        "t",
        model.sessions,
        256,
        Floor::default(),
        BatchConfig {
            max_batch: 4,
            max_delay: Duration::from_millis(50),
        },
    )
    .unwrap();
    // Three different scans: each answer must be its own scan's, also inside one batch.
    let scans: Vec<Vec<[f32; 3]>> = [1.0f32, 2.0, 3.5]
        .iter()
        .map(|&s| info.preprocess.apply(&box_scan(s, 5000)).unwrap())
        .collect();
    let (tx, rx) = mpsc::channel();
    for (i, s) in scans.iter().enumerate() {
        let tx = tx.clone();
        batcher.submit(
            s.clone(),
            None,
            None,
            Box::new(move |r| tx.send((i, r)).unwrap()),
        );
    }
    let mut got: Vec<(usize, Inference)> = (0..3)
        .map(|_| {
            let (i, r) = rx.recv_timeout(Duration::from_secs(30)).unwrap();
            (i, r.unwrap())
        })
        .collect();
    got.sort_by_key(|(i, _)| *i);
    assert!(
        got.iter().any(|(_, r)| r.batch_size > 1),
        "the 50 ms delay should have batched them"
    );
    for ((i, r), s) in got.iter().zip(&scans) {
        let want = linear_reference(s);
        assert_close(&r.covariance, &want, 1e-5);
        assert!(r.covariance.cholesky().is_some(), "scan {i}: SPD");
        // Alone it gives the same.
        let alone = run_one(&batcher, s.clone()).unwrap();
        assert_close(&alone.covariance, &r.covariance, 1e-6);
    }
    // The scans differ, so must their answers.
    assert!((got[0].1.covariance - got[2].1.covariance).abs().max() > 1e-6);
    let c = batcher.counters().snapshot();
    assert_eq!(c.requests, 6);
    assert_eq!(c.bad_outputs, 0);
}

/// A batcher with the default configuration and no floor over a fixture's sessions (N = 256).
fn default_batcher(sessions: Vec<ort::session::Session>) -> Batcher {
    Batcher::start("t", sessions, 256, Floor::default(), BatchConfig::default()).unwrap()
}

#[test]
fn expired_requests_are_answered_without_running() {
    let model = load("linear.onnx").unwrap();
    let batcher = default_batcher(model.sessions);
    let (tx, rx) = mpsc::channel();
    batcher.submit(
        vec![[1.0, 2.0, 3.0]; 256],
        None,
        Some(Instant::now() - Duration::from_millis(1)),
        Box::new(move |r| tx.send(r).unwrap()),
    );
    assert_eq!(
        rx.recv_timeout(Duration::from_secs(10)).unwrap(),
        Err(InferError::DeadlineExceeded)
    );
    assert_eq!(batcher.counters().snapshot().deadline_exceeded, 1);
    assert_eq!(batcher.counters().snapshot().batches, 0);
}

#[test]
fn bad_factor_fails_only_that_request_and_is_counted() {
    let model = load("negative_diagonal.onnx").unwrap();
    let batcher = default_batcher(model.sessions);
    // Near scans (mean |p|² < 2000 m²) get a positive diagonal, far ones a negative one.
    let near = model.info.preprocess.apply(&box_scan(1.0, 3000)).unwrap();
    let far = model.info.preprocess.apply(&box_scan(8.0, 3000)).unwrap();
    assert!(run_one(&batcher, near.clone()).is_ok());
    match run_one(&batcher, far) {
        Err(InferError::BadOutput(m)) => assert!(m.contains("not positive"), "{m}"),
        other => panic!("expected a bad output, got {other:?}"),
    }
    assert!(run_one(&batcher, near).is_ok());
    assert_eq!(batcher.counters().snapshot().bad_outputs, 1);
}

/// A model with the second input `scan_prior_cholesky` (the fixture: L = 2·L_p, so
/// Σ = 4·P + Λ): the input is found and declared, infer feeds it per batch item, and running it
/// without a prior (or a model without that input with one) is an error naming the input.
#[test]
fn a_scan_prior_model_takes_chol_p_per_item() {
    let mut model = load("prior_scaled.onnx").unwrap();
    assert_eq!(
        model.info.scan_prior.as_deref(),
        Some("scan_self_hessian_v1")
    );
    let n = model.info.preprocess.num_points;
    let reference: serde_json::Value =
        serde_json::from_slice(&std::fs::read(fixture("prior_scaled.json")).unwrap()).unwrap();
    let floor = Floor(
        serde_json::from_value::<Vec<f64>>(reference["floor"].clone())
            .unwrap()
            .try_into()
            .unwrap(),
    );
    let numbers = |key: &str| -> Vec<f32> {
        serde_json::from_value(reference["example"][key].clone()).unwrap()
    };
    let example = numbers("scan_prior_cholesky");
    // Two items with different priors: each answer is its own.
    let twice: Vec<f32> = example
        .iter()
        .copied()
        .chain(example.iter().map(|v| 0.5 * v))
        .collect();
    let points = vec![0.5f32; 2 * n * 3];
    let out = onnx::infer(&mut model.sessions[0], &points, &twice, n).unwrap();
    let l = Matrix6::from_row_slice(&example.iter().map(|&v| v as f64).collect::<Vec<_>>());
    let p = l * l.transpose();
    for (raw, k) in out.iter().zip([4.0, 1.0]) {
        let got = onnx::answer(raw, &floor).unwrap().covariance;
        let want = p * k + Matrix6::from_diagonal(&nalgebra::Vector6::from(floor.0));
        assert_close(&got, &want, 1e-5);
    }
    let e = onnx::infer(&mut model.sessions[0], &points, &[], n).unwrap_err();
    assert!(
        e.contains("scan_prior_cholesky") && e.contains("takes"),
        "{e}"
    );
    let e = onnx::infer(&mut model.sessions[0], &points, &example, n).unwrap_err();
    assert!(e.contains("72") || e.contains("36"), "{e}");
    let mut linear = load("linear.onnx").unwrap();
    assert_eq!(linear.info.scan_prior, None);
    let e = onnx::infer(&mut linear.sessions[0], &points[..n * 3], &example, n).unwrap_err();
    assert!(e.contains("does not take"), "{e}");
    // The same graph with its prior declared [batch, 36] (reshaped inside): refused at load,
    // naming the input and the shape the contract wants.
    let e = load("prior_flat.onnx").err().unwrap().to_string();
    assert!(
        e.contains("second input `scan_prior_cholesky` has shape [?, 36], expected [batch, 6, 6]"),
        "{e}"
    );
}

#[test]
fn contract_violations_are_named() {
    let e = load("wrong_metadata.onnx").err().unwrap().to_string();
    assert!(e.contains("shape") && e.contains("128"), "{e}");
    let e = load("missing_metadata.onnx").err().unwrap().to_string();
    assert!(e.contains("scancov.num_points"), "{e}");
    let e = load("corrupt.onnx").err().unwrap();
    assert!(matches!(e, ModelError::Load { .. }), "{e}");
}

fn repository(root: &Path) -> Repository {
    Repository::new(
        RepositoryConfig {
            root: root.to_path_buf(),
            default_model: "localization".into(),
            poll: Duration::from_millis(100),
            sessions: SessionOptions::default(),
            batch: BatchConfig::default(),
        },
        env(),
    )
}

fn version_state(repo: &Repository, name: &str, v: u64) -> (VersionState, Option<String>, bool) {
    let s = repo.status(name).unwrap();
    let v = s.versions.iter().find(|x| x.version == v).unwrap();
    (v.state, v.error.clone(), v.file_present)
}

#[test]
fn repository_serves_the_highest_healthy_version() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let repo = repository(root);
    repo.poll();
    // No model: the default name is listed, not ready, and says why.
    match repo.serving("") {
        Err(LookupError::NotReady { name, reason }) => {
            assert_eq!(name, "localization");
            assert!(reason.contains("no trained model"), "{reason}");
        }
        other => panic!("{:?}", other.err()),
    }
    assert!(matches!(
        repo.serving("nope"),
        Err(LookupError::Unknown { .. })
    ));

    put_model(root, "localization", 1, "linear.onnx");
    put_model(root, "localization", 2, "nan_output.onnx");
    put_model(root, "slam", 1, "linear.onnx");
    // Files just written are not loaded until they have settled (seen unchanged twice).
    repo.poll();
    assert!(repo.serving("localization").is_err());
    repo.poll();
    let served = repo.serving("localization").unwrap();
    assert_eq!(served.info.version, 1, "v2 fails its probe, v1 serves");
    let (state, error, _) = version_state(&repo, "localization", 2);
    assert_eq!(state, VersionState::Failed);
    let error = error.unwrap();
    assert!(
        error.contains("probe") && error.contains("not finite"),
        "{error}"
    );
    assert_eq!(repo.serving("slam").unwrap().info.version, 1);

    // A good v3 replaces v1; the old Arc stays usable for a request in flight.
    put_model(root, "localization", 3, "linear.onnx");
    repo.poll();
    repo.poll();
    let now = repo.serving("localization").unwrap();
    assert_eq!(now.info.version, 3);
    assert_eq!(
        version_state(&repo, "localization", 1).0,
        VersionState::Standby
    );
    let points = served.info.preprocess.apply(&box_scan(1.0, 2000)).unwrap();
    assert!(
        run_one(&served.batcher, points).is_ok(),
        "old version finishes"
    );

    // A corrupt v4: v3 keeps serving, v4 reports its error.
    put_model(root, "localization", 4, "corrupt.onnx");
    repo.poll();
    repo.poll();
    assert_eq!(repo.serving("localization").unwrap().info.version, 3);
    let (state, error, _) = version_state(&repo, "localization", 4);
    assert_eq!(state, VersionState::Failed);
    assert!(error.unwrap().contains("ONNX Runtime cannot load"));

    // Removing the serving file keeps the version in memory.
    std::fs::remove_file(root.join("localization/3/model.onnx")).unwrap();
    repo.poll();
    assert_eq!(repo.serving("localization").unwrap().info.version, 3);
    let (state, _, present) = version_state(&repo, "localization", 3);
    assert_eq!(state, VersionState::Serving);
    assert!(!present);

    // A reload cannot reload a vanished file and never goes below the serving version: v3 stays.
    let s = repo.reload("localization").unwrap();
    assert_eq!(s.serving_version, Some(3));
    assert_eq!(
        version_state(&repo, "localization", 3).0,
        VersionState::Serving
    );
    // With the file back, a reload builds v3 afresh.
    let before = repo.serving("localization").unwrap();
    put_model(root, "localization", 3, "linear.onnx");
    let s = repo.reload("localization").unwrap();
    assert_eq!(s.serving_version, Some(3));
    let after = repo.serving("localization").unwrap();
    assert!(!std::sync::Arc::ptr_eq(&before, &after), "a new instance");
    assert!(version_state(&repo, "localization", 3).2);
    assert!(matches!(
        repo.reload("nope"),
        Err(LookupError::Unknown { .. })
    ));
}

#[test]
fn half_written_file_is_not_loaded_until_complete() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let repo = repository(root);
    repo.poll(); // the server is running (its first poll loads whatever is there)
    let vdir = root.join("localization/1");
    std::fs::create_dir_all(&vdir).unwrap();
    let bytes = std::fs::read(fixture("linear.onnx")).unwrap();
    let file = vdir.join("model.onnx");
    // First half, then a poll, then the rest before the next poll: never tried half-way.
    std::fs::write(&file, &bytes[..bytes.len() / 2]).unwrap();
    repo.poll();
    std::fs::write(&file, &bytes).unwrap();
    repo.poll();
    assert!(
        repo.serving("localization").is_err(),
        "changed since last poll"
    );
    let (state, error, _) = version_state(&repo, "localization", 1);
    assert_eq!(state, VersionState::Pending);
    assert!(error.is_none(), "{error:?}");
    repo.poll();
    assert_eq!(repo.serving("localization").unwrap().info.version, 1);
}

#[test]
fn probe_scan_stays_inside_the_range() {
    let c = probe_scan(5.0, 600);
    assert_eq!(c.len(), 600);
    assert!(c.points().iter().all(|p| p.coords.norm() <= 5.0));
    let c = probe_scan(80.0, 600);
    let far = c
        .points()
        .iter()
        .map(|p| p.coords.norm())
        .fold(0.0, f32::max);
    assert!(far > 8.0 && far < 10.0, "{far}");
}

/// An admission slot stays taken until the CPU work it admitted has ended, even when the request
/// gave up at its deadline (issue 14): with one slot and the prediction pool's only thread busy, a
/// request times out waiting for preprocessing; its slot is still held (a second request is
/// refused as busy) until the queued preprocessing has run.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_admission_slot_is_held_until_its_cpu_work_ends() {
    let dir = tempfile::tempdir().unwrap();
    put_model(dir.path(), "localization", 1, "linear.onnx");
    let repo = Arc::new(repository(dir.path()));
    repo.poll();
    let pool = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap(),
    );
    let service = CovarianceService::new(repo, 1, pool.clone());
    let (release, blocked) = mpsc::channel::<()>();
    pool.spawn(move || {
        let _ = blocked.recv();
    });
    let input = |deadline| PredictInput {
        model: String::new(),
        scan: box_scan(1.0, 3000),
        pose: None,
        deadline,
        scan_diagnostics: true,
    };
    let e = service
        .predict(input(Some(Instant::now() + Duration::from_millis(50))))
        .await
        .unwrap_err();
    assert!(matches!(e, ServiceError::DeadlineExceeded(_)), "{e}");
    assert_eq!(
        service.in_flight(),
        1,
        "the timed-out request's queued preprocessing holds its slot"
    );
    let e = service.predict(input(None)).await.unwrap_err();
    assert!(matches!(e, ServiceError::Busy(_)), "{e}");
    release.send(()).unwrap();
    let start = Instant::now();
    while service.in_flight() > 0 {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "the slot was never released"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let p = service.predict(input(None)).await.unwrap();
    assert_eq!(p.model.version, 1);
    assert_eq!(service.in_flight(), 0);
}
