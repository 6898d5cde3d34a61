//! Writes a synthetic scan pair with a known answer, for the README's run command:
//! `DIR/target.ply` (a room seen from the origin), `DIR/source.ply` (the same room sampled anew
//! from a sensor moved by a known transform) and `DIR/T_target_source.txt` (that transform).
//!
//! `cargo run --release --example demo_pair -- DIR`

use std::path::PathBuf;

use anyhow::Context;
use scancov::cloud::io::{transform::write_transform, write_cloud};
use scancov::cloud::synthetic::{room, sample};
use scancov::geometry::{Se3, Tangent};

fn main() -> anyhow::Result<()> {
    let dir = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "out/demo".into()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let target_from_source = Se3::exp(&Tangent::new(0.6, -0.4, 0.05, 0.01, -0.02, 0.12));
    let scene = room();
    let target = sample(&scene, 150.0, 0.01, &Se3::identity(), 1);
    let source = sample(&scene, 150.0, 0.01, &target_from_source, 2);
    write_cloud(&dir.join("target.ply"), &target)?;
    write_cloud(&dir.join("source.ply"), &source)?;
    write_transform(&dir.join("T_target_source.txt"), &target_from_source)?;
    eprintln!(
        "wrote {} ({} + {} points) and T_target_source.txt",
        dir.display(),
        source.len(),
        target.len()
    );
    Ok(())
}
