//! Shared by the integration tests: a small synthetic sequence on disk, and the real server on
//! free ports — in-process ([`Server`]: `spawn_app` in zero-to-production's words) or as a
//! `scancov serve` child process ([`ServerProcess`]) where a test needs signals or `kill -9`.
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
use scancov::config::Settings;
use scancov::geometry::Se3;
use scancov::shutdown::Shutdown;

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

/// The addresses of a running server, in-process or not.
pub trait Endpoint {
    fn http_addr(&self) -> SocketAddr;
    fn grpc_addr(&self) -> SocketAddr;

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.http_addr())
    }

    fn grpc_url(&self) -> String {
        format!("http://{}", self.grpc_addr())
    }
}

/// The real server (`Server::build` + `run`, as `scancov serve` runs it) in this process, on
/// free ports, on a runtime of its own (so a test may block its own thread freely). `extra` are
/// `scancov serve` flags (`--models DIR`, …). Dropping it triggers the shutdown and waits for the
/// server to stop: running items are handed back, the database is closed.
pub struct Server {
    pub grpc: SocketAddr,
    pub http: SocketAddr,
    shutdown: Shutdown,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Server {
    pub fn start(db: &Path, data_root: &Path, extra: &[&str]) -> Server {
        let _ = tracing_subscriber::fmt()
            .with_env_filter(
                tracing_subscriber::EnvFilter::try_from_default_env()
                    .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
            )
            .with_test_writer()
            .try_init();
        let mut flags: Vec<(&str, String)> = vec![
            ("grpc_addr", "127.0.0.1:0".into()),
            ("http_addr", "127.0.0.1:0".into()),
            ("db", db.display().to_string()),
            ("data_root", data_root.display().to_string()),
        ];
        let keys: Vec<String> = extra
            .chunks(2)
            .map(|pair| {
                assert!(pair.len() == 2, "flags come in pairs: {extra:?}");
                let key = pair[0].strip_prefix("--").expect("a --flag");
                key.replace('-', "_")
            })
            .collect();
        for (key, pair) in keys.iter().zip(extra.chunks(2)) {
            flags.push((key.as_str(), pair[1].to_string()));
        }
        let settings = Settings::load(None, Vec::<(String, String)>::new(), &flags)
            .unwrap_or_else(|e| panic!("settings {flags:?}: {e}"));
        let shutdown = Shutdown::new();
        let stop = shutdown.clone();
        let (tx, rx) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()
                .expect("a runtime");
            runtime.block_on(async move {
                let server = match scancov::server::Server::build(settings).await {
                    Ok(server) => server,
                    Err(e) => {
                        let _ = tx.send(Err(format!("{e:#}")));
                        return;
                    }
                };
                let _ = tx.send(Ok((server.grpc_addr(), server.http_addr())));
                if let Err(e) = server.run(stop).await {
                    panic!("the server failed: {e:#}");
                }
            });
        });
        let (grpc, http) = rx
            .recv()
            .expect("the server thread ended before it started")
            .unwrap_or_else(|e| panic!("the server did not start: {e}"));
        Server {
            grpc,
            http,
            shutdown,
            thread: Some(thread),
        }
    }

    /// Stops the server as SIGTERM would and waits until it has.
    pub fn stop(mut self) {
        self.shutdown.trigger();
        if let Some(t) = self.thread.take() {
            t.join().expect("the server thread panicked");
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.shutdown.trigger();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Endpoint for Server {
    fn http_addr(&self) -> SocketAddr {
        self.http
    }
    fn grpc_addr(&self) -> SocketAddr {
        self.grpc
    }
}

impl Endpoint for ServerProcess {
    fn http_addr(&self) -> SocketAddr {
        self.http
    }
    fn grpc_addr(&self) -> SocketAddr {
        self.grpc
    }
}

/// A `scancov serve` child process, for what needs a process of its own: signals, `kill -9`,
/// the start-up refusals, the server's RSS.
pub struct ServerProcess {
    pub child: Child,
    pub grpc: SocketAddr,
    pub http: SocketAddr,
    pub log: PathBuf,
}

impl ServerProcess {
    /// Starts the server on free ports and waits for its `scancov serving` line.
    pub fn start(db: &Path, data_root: &Path, extra: &[&str]) -> ServerProcess {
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
        ServerProcess {
            child,
            grpc,
            http,
            log,
        }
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

impl Drop for ServerProcess {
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
