//! Shared by the integration tests: a small synthetic sequence on disk and a real `scancov
//! serve` process on free ports.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use nalgebra::Vector3;

use scancov::cloud::io::poses::write_poses;
use scancov::cloud::io::write_cloud;
use scancov::cloud::synthetic::{room, sample};
use scancov::geometry::Se3;

pub mod models;

/// Writes `frames` scans of the synthetic room (every direction constrained) taken 0.4 m apart
/// along x, as `dir/scans/NNNNNN.pcd` + `dir/poses.txt`.
pub fn room_sequence(dir: &Path, frames: usize) {
    std::fs::create_dir_all(dir.join("scans")).unwrap();
    let poses: Vec<Se3> = (0..frames)
        .map(|i| Se3::from_translation(Vector3::new(-3.0 + 0.4 * i as f64, 0.3, 0.0)))
        .collect();
    for (i, pose) in poses.iter().enumerate() {
        let cloud = sample(&room(), 40.0, 0.005, pose, i as u64 + 1);
        write_cloud(&dir.join(format!("scans/{i:06}.pcd")), &cloud).unwrap();
    }
    write_poses(&dir.join("poses.txt"), &poses).unwrap();
}

/// A `scancov serve` child process.
pub struct Server {
    pub child: Child,
    pub grpc: SocketAddr,
    pub http: SocketAddr,
    pub log: PathBuf,
}

impl Server {
    /// Starts the server on free ports and waits for its `scancov serving` line.
    pub fn start(db: &Path, data_root: &Path, extra: &[&str]) -> Server {
        let log = db.with_extension(format!("{}.log", std::process::id()));
        let log = unique(log);
        let stderr = std::fs::File::create(&log).unwrap();
        let mut child = Command::new(env!("CARGO_BIN_EXE_scancov"))
            .arg("serve")
            .args(["--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0"])
            .arg("--db")
            .arg(db)
            .arg("--data-root")
            .arg(data_root)
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .expect("starting scancov serve");
        let stdout = child.stdout.take().unwrap();
        let mut line = String::new();
        BufReader::new(stdout).read_line(&mut line).unwrap();
        let addr = |key: &str| -> SocketAddr {
            let field = line
                .split_whitespace()
                .find_map(|w| w.strip_prefix(key))
                .unwrap_or_else(|| panic!("no {key} in {line:?}; log: {}", read(&log)));
            field.parse().unwrap()
        };
        let (grpc, http) = (addr("grpc="), addr("http="));
        Server {
            child,
            grpc,
            http,
            log,
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.http)
    }

    pub fn grpc_url(&self) -> String {
        format!("http://{}", self.grpc)
    }

    /// SIGKILL: no chance to release anything.
    pub fn kill9(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }

    /// SIGTERM, then waits (at most `limit`) for the exit status.
    pub fn terminate(mut self, limit: Duration) -> std::process::ExitStatus {
        let pid = self.child.id().to_string();
        Command::new("kill").args(["-TERM", &pid]).status().unwrap();
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            assert!(
                start.elapsed() < limit,
                "server did not exit within {limit:?}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn unique(path: PathBuf) -> PathBuf {
    let mut n = 0;
    loop {
        let p = path.with_extension(format!("{n}.log"));
        if !p.exists() {
            return p;
        }
        n += 1;
    }
}

pub fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_default()
}

/// Polls `f` every 50 ms until it returns `Some`, failing after `limit`.
pub async fn wait_for<T, F, Fut>(limit: Duration, what: &str, mut f: F) -> T
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Option<T>>,
{
    let start = Instant::now();
    loop {
        if let Some(v) = f().await {
            return v;
        }
        assert!(
            start.elapsed() < limit,
            "timed out after {limit:?} waiting for {what}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}
