//! docker/: the scripts the image runs, run here in a clean directory (no Docker engine on these
//! machines). `docker/build.sh` stages the binary cargo built, the ONNX Runtime library and the
//! shipped models; the staged `entrypoint.sh` refuses to serve its default 0.0.0.0 addresses
//! without API keys, and with a key file it serves the shipped models from the staged library.
//! The Dockerfile is checked to call those same scripts.

mod support;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use scancov::auth::{Role, key_line};
use support::read;

fn entrypoint(stage: &Path, state: &Path) -> Command {
    let mut c = Command::new(stage.join("bin/entrypoint.sh"));
    // Nothing from this checkout: the staged library and models only.
    c.env_remove("ORT_DYLIB_PATH")
        .env("SCANCOV_DB", state.join("scancov.db"))
        .env("SCANCOV_DATA_ROOT", state.join("data"))
        .current_dir(state);
    for (k, _) in std::env::vars() {
        if k.starts_with("SCANCOV_") && !["SCANCOV_DB", "SCANCOV_DATA_ROOT"].contains(&k.as_str()) {
            c.env_remove(k);
        }
    }
    c
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_staged_image_serves_the_shipped_models_and_needs_keys() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let stage = dir.path().join("opt/scancov");
    let out = Command::new(repo.join("docker/build.sh"))
        .arg(&stage)
        .env("SCANCOV_BIN", env!("CARGO_BIN_EXE_scancov"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for file in [
        "bin/scancov",
        "bin/entrypoint.sh",
        "lib/libonnxruntime.so.1.31.1",
        "models/localization/3/model.onnx",
        "models/slam/3/model.onnx",
    ] {
        assert!(stage.join(file).is_file(), "{file} not staged");
    }
    let state = dir.path().join("var");
    std::fs::create_dir_all(state.join("data")).unwrap();

    // The image's defaults bind 0.0.0.0: without keys the start is refused, naming the fix.
    let refused = entrypoint(&stage, &state).output().unwrap();
    assert!(!refused.status.success());
    let e = String::from_utf8_lossy(&refused.stderr);
    assert!(
        e.contains("0.0.0.0:50051 without API keys is refused"),
        "{e}"
    );

    let keys = state.join("keys.txt");
    std::fs::write(&keys, key_line("image-key", Role::Predict, "probe") + "\n").unwrap();
    let log = state.join("server.log");
    let mut child = entrypoint(&stage, &state)
        .env("SCANCOV_API_KEYS", &keys)
        // Free ports for the test; flags after the entrypoint reach `scancov serve`.
        .args(["--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let http = line
        .split_whitespace()
        .find_map(|w| w.strip_prefix("http="))
        .unwrap_or_else(|| panic!("no serving line: {line:?}; log: {}", read(&log)));
    let ready = reqwest::get(format!("http://{http}/readyz")).await.unwrap();
    assert_eq!(ready.status(), 200, "the HEALTHCHECK endpoint");
    let models: serde_json::Value = reqwest::Client::new()
        .get(format!("http://{http}/v1/models"))
        .bearer_auth("image-key")
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    for name in ["localization", "slam"] {
        let m = models["models"]
            .as_array()
            .unwrap()
            .iter()
            .find(|m| m["name"] == name)
            .unwrap_or_else(|| panic!("{name} missing: {models}"));
        assert_eq!(m["ready"], true, "{m}");
        let path = m["serving"]["path"].as_str().unwrap();
        assert!(
            path.starts_with(stage.to_str().unwrap()),
            "served from {path}"
        );
    }
    let log_text = read(&log);
    assert!(
        log_text.contains(stage.join("lib").to_str().unwrap()),
        "{log_text}"
    );
    // SIGTERM stops it cleanly (docker stop).
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = wait(&mut child, Duration::from_secs(30));
    assert!(status.success(), "{status:?}; log: {}", read(&log));
}

fn wait(child: &mut std::process::Child, limit: Duration) -> std::process::ExitStatus {
    let start = std::time::Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if start.elapsed() > limit {
            child.kill().unwrap();
            panic!("did not stop within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn the_dockerfile_runs_the_tested_scripts_as_a_non_root_user() {
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docker/Dockerfile"))
            .unwrap();
    let lines: Vec<&str> = text
        .lines()
        .filter(|l| !l.trim_start().starts_with('#'))
        .collect();
    let has = |prefix: &str, needle: &str| {
        lines
            .iter()
            .any(|l| l.trim_start().starts_with(prefix) && l.contains(needle))
    };
    assert!(
        has("RUN", "docker/build.sh /stage"),
        "the build stage runs build.sh"
    );
    assert!(has("COPY", "--from=build /stage /opt/scancov"));
    assert!(has("ENTRYPOINT", "/opt/scancov/bin/entrypoint.sh"));
    assert!(has("USER", "scancov"), "runs as the scancov user");
    assert!(text.contains("HEALTHCHECK") && text.contains("/readyz"));
    let from: Vec<&&str> = lines.iter().filter(|l| l.starts_with("FROM")).collect();
    assert_eq!(from.len(), 2, "multi-stage: {from:?}");
    assert!(from[1].contains("slim"), "{from:?}");
}
