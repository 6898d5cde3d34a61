//! `scancov keys add`: makes an API key, prints it once and appends its hash to the key file.

use std::io::{Read, Seek, Write};
use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};

use scancov::auth::{KeySet, Role, check_new_name, key_line, new_key};

#[derive(Args, Debug)]
pub struct KeysArgs {
    #[command(subcommand)]
    command: KeysCommand,
}

#[derive(Subcommand, Debug)]
enum KeysCommand {
    /// Make a new random key with a role, print it on stdout (the only time it is shown) and
    /// append `sha256:<hex> ROLE NAME` to FILE (created with mode 0600).
    ///
    /// Roles: predict (predictions, filter, reading models), jobs (labelling and evaluation
    /// jobs, labels), admin (everything, model reload and job delete included). A running
    /// server picks the new key up within a second (or at once on SIGHUP).
    Add(AddArgs),
}

#[derive(Args, Debug)]
struct AddArgs {
    /// The key file: the server's `api_keys` setting.
    #[arg(long, value_name = "FILE")]
    file: PathBuf,
    /// predict, jobs or admin.
    #[arg(long)]
    role: Role,
    /// One word naming the key's holder; refusals are logged with it.
    #[arg(long)]
    name: String,
}

pub fn run(args: KeysArgs) -> anyhow::Result<()> {
    match args.command {
        KeysCommand::Add(a) => add(a),
    }
}

fn add(args: AddArgs) -> anyhow::Result<()> {
    let shown = args.file.display();
    let mut options = std::fs::OpenOptions::new();
    options.read(true).append(true).create(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    let mut file = options
        .open(&args.file)
        .with_context(|| format!("opening the key file {shown}"))?;
    let mut text = String::new();
    file.read_to_string(&mut text)
        .with_context(|| format!("reading the key file {shown}"))?;
    // Never append to a file the server would refuse.
    let keys = KeySet::parse(&text)
        .map_err(|(line, m)| anyhow::anyhow!("the key file {shown} line {line}: {m}"))?;
    check_new_name(&keys, &args.name).map_err(anyhow::Error::msg)?;
    let key = new_key();
    let mut line = key_line(&key, args.role, &args.name);
    if !text.is_empty() && !text.ends_with('\n') {
        line.insert(0, '\n');
    }
    file.seek(std::io::SeekFrom::End(0))?;
    writeln!(file, "{line}").with_context(|| format!("writing the key file {shown}"))?;
    file.sync_all()?;
    println!("{key}");
    eprintln!(
        "added key `{}` (role {}) to {shown}: the key above is shown only now, the file holds \
         its SHA-256",
        args.name, args.role
    );
    Ok(())
}
