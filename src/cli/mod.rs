//! Argument parsing and dispatch for every subcommand.

mod icp;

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
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Icp(args) => icp::run(args),
    }
}

/// Runs `f` on a rayon pool of `threads` threads (0: one per core).
pub fn with_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> anyhow::Result<T> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    Ok(pool.install(f))
}
