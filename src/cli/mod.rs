//! Argument parsing and dispatch for every subcommand.

mod icp;
mod simulate;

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
    /// as in KITTI, with calib.txt's Tr), calib.txt, times.txt and world.json (the world, seed and
    /// sensor). The same arguments give byte-identical output for any thread count. OUT must not
    /// exist or must be empty: nothing is ever overwritten.
    Simulate(simulate::SimulateArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Icp(args) => icp::run(args),
        Command::Simulate(args) => simulate::run(args),
    }
}

/// Runs `f` on a rayon pool of `threads` threads (0: one per core).
pub fn with_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> anyhow::Result<T> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    Ok(pool.install(f))
}
