//! Argument parsing and dispatch for every subcommand.

mod evaluate;
mod export;
mod filter;
mod icp;
mod import;
mod keys;
mod label;
mod loadtest;
mod metrics;
mod odometry;
mod predict;
mod serve;
mod simulate;
mod worker;

use clap::{Parser, Subcommand};

/// Predicts, from one LiDAR scan, the 6×6 covariance of point-to-plane ICP — and the tools
/// around it.
#[derive(Parser, Debug)]
#[command(name = "scancov", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Register a source cloud to a target cloud with point-to-plane ICP.
    Icp(icp::IcpArgs),
    /// Generate a synthetic LiDAR sequence in the KITTI layout.
    ///
    /// Writes OUT/velodyne/NNNNNN.bin (scans in the sensor frame), poses.txt (camera-frame poses
    /// as in KITTI, with calib.txt's Tr), calib.txt, times.txt and world.json (the world, seed,
    /// sensor and the route's speed profile). The same arguments give byte-identical output for any thread count. OUT must not
    /// exist or must be empty: nothing is ever overwritten.
    Simulate(simulate::SimulateArgs),
    /// Run the server: gRPC (LabellingService, CovarianceService, health, reflection) and REST,
    /// with job workers and the hot-reloaded model repository.
    ///
    /// Settings come from built-in defaults, then --config FILE (TOML), then SCANCOV_* variables
    /// (SCANCOV_GRPC_ADDR, SCANCOV_DB, …), then these flags. Logs the addresses it bound and
    /// prints `scancov serving grpc=ADDR http=ADDR`. Needs ONNX Runtime 1.31.1 (`make
    /// onnxruntime`). Ctrl-C or SIGTERM stops claiming work, hands running frames back to the
    /// queue and exits.
    Serve(Box<serve::ServeArgs>),
    /// Claim and run the queue's labelling and evaluation items, with no API (issue 17).
    ///
    /// For many hosts on one PostgreSQL queue: run `scancov serve --workers 0` (or with workers)
    /// as the API nodes and `scancov worker --db postgres://…` on every host that labels. Every
    /// worker reads the same data root and model repository (a shared filesystem): at the paths
    /// the API node resolved, or where --data-root and --models say this host mounts them. An
    /// item whose sequence is missing here fails retryably, naming the path; an evaluation whose
    /// pinned model this host lacks (or has with another sha256) too, naming the sha256.
    /// Prints `scancov worker workers=N db=…` once running; Ctrl-C or SIGTERM hands running items
    /// back (not counted as attempts) and exits; after `kill -9` another worker takes them over
    /// when their lease expires.
    Worker(worker::WorkerArgs),
    /// Monte Carlo ICP labelling (Algorithm 1) of a sequence, in-process, into a database (a
    /// SQLite file or a postgres:// URL).
    ///
    /// Writes the same jobs, work items and labels tables as the server's workers and prints the
    /// job id (or, with --json, {"job_id", "frames": [{frame, covariance, converged_fraction,
    /// outlier_fraction, seconds}]}). Defaults (DESIGN §4): map voxel 1.0 m, scan voxel 0.1 m, normals k = 20,
    /// start σ = (1 m, 1 m, 0.2 m, 5°, 5°, 10°) applied in the sensor frame, ICP 2.0 m / 50
    /// iterations / 1e-4 m / 1e-5 rad, no kernel. Labels are bit-identical for any --threads.
    Label(label::LabelArgs),
    /// Predict one scan's covariance with a model file, in-process (no server).
    ///
    /// Applies the preprocessing the model's metadata declares (the server's code), runs ONNX
    /// Runtime and prints Σ (sensor frame, SI units) with the model's identity, the points used
    /// and timings; --json prints {"covariance", "model", "points_used", "counts",
    /// "timings_ms"}.
    Predict(predict::PredictArgs),
    /// Load generator for a running server's Predict: throughput and p50/p90/p99 latency per
    /// concurrency, optionally with reloads during the run and the server's RSS.
    Loadtest(loadtest::LoadtestArgs),
    /// Trajectory metrics of an estimate against a reference: APE and RPE exactly as evo
    /// 1.38.1 (translation m, rotation angle), the KITTI devkit's t_err % and r_err deg/m and,
    /// with --window, APE/RPE per window.
    ///
    /// Defaults: --format kitti, --align none (evo's default; origin or se3 = Umeyama without
    /// scale), RPE --delta 1 --delta-unit frames over consecutive pairs chosen on the estimate,
    /// TUM poses paired by nearest timestamp within 0.01 s; --window alone means 200 frames,
    /// each window aligned at its own origin. The devkit runs on the unaligned poses. --json
    /// prints one object (rotations in rad and deg).
    Metrics(metrics::MetricsArgs),
    /// Write the training dataset (points.npy, covariance.npy, hessian_covariance.npy,
    /// index.json, manifest.json) from labelling jobs.
    Export(export::ExportArgs),
    /// Import a ROS 2 bag as a sequence directory: OUT/velodyne/NNNNNN.bin (x y z intensity,
    /// sensor frame, non-finite points dropped), poses.txt (world_from_sensor, KITTI 3×4 rows)
    /// and times.txt (s since the first cloud, from header stamps).
    ///
    /// The bag is a .mcap file or a rosbag2 directory (MCAP or SQLite3 storage, CDR messages).
    /// The sensor is each sensor_msgs/PointCloud2's header.frame_id. With --pose-topic, a
    /// nav_msgs/Odometry (the pose of child_frame_id) or a geometry_msgs/PoseStamped (of
    /// --pose-child) is composed with child_from_sensor from /tf_static or --extrinsic. With
    /// --tf PARENT, the /tf + /tf_static tree is composed from PARENT to the sensor. Poses are
    /// interpolated at each cloud stamp (linear translation, slerp rotation) and extrapolated
    /// by at most 50 ms: a cloud further outside is refused, or skipped with --skip-unposed.
    /// OUT is written under a temporary name and renamed when complete.
    Import(import::ImportArgs),
    /// LiDAR odometry: register each scan to a local map of the previous --map-frames scans
    /// (placed with estimated poses) by point-to-plane ICP from a constant-velocity guess.
    ///
    /// Starts at the sequence's first reference pose; writes a KITTI poses file in the frame
    /// poses.txt uses. Defaults are the `slam` labelling parameters (map voxel 1.0 m, scan
    /// voxel 0.1 m, normals k = 20, ICP 2.0 m / 50 iterations / 1e-4 m / 1e-5 rad): the ICP
    /// whose error the `slam` model predicts. A failed registration keeps the prediction and is
    /// counted in the summary.
    Odometry(odometry::OdometryArgs),
    /// Filter ICP poses with the SE(3) EKF (constant acceleration / angular acceleration) using
    /// per-frame covariances, a fixed one, or both.
    ///
    /// Covariances come from --covariances FILE (36 numbers per line, sensor frame) or are
    /// predicted from --sequence's scans with --model (highest version in --models). Per-frame
    /// mode uses the 5-frame moving average rotated into the current sensor frame; fixed mode
    /// their mean. Times: --times FILE, else the sequence's times.txt, else 10 Hz. Writes
    /// KITTI poses (and --covariances-out) and prints each run's mean NIS.
    Filter(filter::FilterArgs),
    /// One evaluation in-process (paper Table III): odometry → covariances from --model → EKF
    /// per-frame vs fixed → APE/RPE per --window frames against poses.txt, improvement %.
    ///
    /// The process noise is tuned on the fixed baseline (17×17 decades, lowest sum of the mean
    /// window APE and RPE) and reused for per-frame, unless --no-tune. The server runs the same as an
    /// `evaluation` job (POST /v1/evaluations) and stores it.
    Evaluate(evaluate::EvaluateArgs),
    /// API keys for `scancov serve --api-keys FILE`: `scancov keys add --file FILE --role R
    /// --name N` prints a new key once and appends its SHA-256 to FILE.
    Keys(keys::KeysArgs),
}

impl Cli {
    /// Subcommands that serve or hold network connections rather than print a report.
    pub fn is_long_running(&self) -> bool {
        match self.command {
            Command::Serve(_) | Command::Loadtest(_) | Command::Worker(_) => true,
            Command::Icp(_)
            | Command::Simulate(_)
            | Command::Label(_)
            | Command::Export(_)
            | Command::Import(_)
            | Command::Predict(_)
            | Command::Metrics(_)
            | Command::Odometry(_)
            | Command::Filter(_)
            | Command::Evaluate(_)
            | Command::Keys(_) => false,
        }
    }
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Icp(args) => icp::run(args),
        Command::Simulate(args) => simulate::run(args),
        Command::Serve(args) => serve::run(*args),
        Command::Worker(args) => worker::run(args),
        Command::Label(args) => label::run(args),
        Command::Export(args) => export::run(args),
        Command::Import(args) => import::run(args),
        Command::Predict(args) => predict::run(args),
        Command::Loadtest(args) => loadtest::run(args),
        Command::Metrics(args) => metrics::run(args),
        Command::Odometry(args) => odometry::run(args),
        Command::Filter(args) => filter::run(args),
        Command::Evaluate(args) => evaluate::run(args),
        Command::Keys(args) => keys::run(args),
    }
}

/// Runs `f` on a rayon pool of `threads` threads (0: one per core).
pub fn with_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> anyhow::Result<T> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    Ok(pool.install(f))
}
