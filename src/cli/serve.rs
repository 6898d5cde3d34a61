//! `scancov serve`: the gRPC + REST server with its job workers.

use std::path::PathBuf;

use scancov::config::{LogFormat, SETTINGS, Settings, default_text};
use scancov::server::Server;
use scancov::shutdown::Shutdown;

/// Arguments of `scancov serve`: `--config FILE` and one flag per setting of
/// [`scancov::config::SETTINGS`] (generated from that table, defaults shown from
/// `Settings::default`); each flag overrides the config file and `SCANCOV_*` variables.
#[derive(Debug, Clone)]
pub struct ServeArgs {
    config: Option<PathBuf>,
    /// (key, text) of the flags given.
    flags: Vec<(&'static str, String)>,
}

impl clap::FromArgMatches for ServeArgs {
    fn from_arg_matches(matches: &clap::ArgMatches) -> Result<Self, clap::Error> {
        Ok(ServeArgs {
            config: matches.get_one::<PathBuf>("config").cloned(),
            flags: SETTINGS
                .iter()
                .filter_map(|s| matches.get_one::<String>(s.key).map(|v| (s.key, v.clone())))
                .collect(),
        })
    }

    fn update_from_arg_matches(&mut self, matches: &clap::ArgMatches) -> Result<(), clap::Error> {
        *self = Self::from_arg_matches(matches)?;
        Ok(())
    }
}

impl clap::Args for ServeArgs {
    fn augment_args(cmd: clap::Command) -> clap::Command {
        let config = clap::Arg::new("config")
            .long("config")
            .value_name("FILE")
            .value_parser(clap::value_parser!(PathBuf))
            .help(
                "TOML config file with any of the settings below (keys as the flags, `_` for `-`)",
            );
        cmd.arg(config).args(SETTINGS.iter().map(|s| {
            clap::Arg::new(s.key)
                .long(s.flag)
                .value_name(s.value_name)
                .help(format!(
                    "{} [default: {}; env {}]",
                    s.help,
                    default_text(s.key),
                    s.env()
                ))
        }))
    }

    fn augment_args_for_update(cmd: clap::Command) -> clap::Command {
        Self::augment_args(cmd)
    }
}

pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    let settings = Settings::load(args.config.as_deref(), std::env::vars(), &args.flags)
        .map_err(anyhow::Error::msg)?;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let logs = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match settings.log_format {
        LogFormat::Json => logs
            .json()
            .with_span_list(true)
            .with_current_span(false)
            .init(),
        // Colour only on a terminal: a log file gets plain `key=value` fields.
        LogFormat::Text => logs
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .init(),
    }
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?
        .block_on(async move {
            let server = Server::build(settings).await?;
            let shutdown = Shutdown::new();
            shutdown.on_signals();
            // One machine-readable line for scripts and tests.
            println!(
                "scancov serving grpc={} http={}",
                server.grpc_addr(),
                server.http_addr()
            );
            server.run(shutdown).await
        })
}
