//! `scancov`: the command-line front end. Each subcommand is a thin shell over the library.

mod cli;

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = cli::Cli::parse();
    if !args.is_long_running() {
        end_quietly_on_closed_pipe();
    }
    match cli::run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Rust starts programs with SIGPIPE ignored, so printing to a closed pipe (`scancov metrics … |
/// head`) is an error `println!` answers with a panic and a backtrace. The report-printing
/// subcommands take the default action instead and end silently when their reader goes away, as
/// other Unix tools do. The server and the load generator keep ignoring it: a client hanging up
/// must not end them.
fn end_quietly_on_closed_pipe() {
    // SAFETY: called first thing in main, before any thread exists; SIG_DFL is a valid action.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}
