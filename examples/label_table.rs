//! Labels a few frames of a sequence and prints one Markdown row per frame: the diagonal σ's of
//! Y_k (cm and degrees), the converged fraction, the σ's of the converged runs alone (about the
//! reference, like Y: a few runs that end metres away dominate Y), the mean ICP iterations and
//! the seconds taken.
//!
//! `cargo run --release --example label_table -- SEQUENCE_DIR [slam|localization] [N] [FRAME...]`
//!
//! Defaults: slam, n = 100, frames 20, 40, …, 200. Frames are labelled in order through one
//! [`Labeller`], so consecutive windows share their scans.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::Context;
use scancov::cloud::io::sequence::Sequence;
use scancov::labelling::{LabelSpec, Labeller, Scenario};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(
        args.next()
            .context("usage: label_table SEQUENCE_DIR [slam|localization] [N] [FRAME...]")?,
    );
    let scenario: Scenario = match args.next() {
        Some(s) => s.parse().map_err(anyhow::Error::msg)?,
        None => Scenario::Slam,
    };
    let samples: usize = match args.next() {
        Some(s) => s.parse().context("N must be a number")?,
        None => 100,
    };
    let mut frames: Vec<usize> = args
        .map(|s| s.parse().context("frames must be numbers"))
        .collect::<anyhow::Result<_>>()?;
    if frames.is_empty() {
        frames = (1..=10).map(|i| 20 * i).collect();
    }
    let sequence = Sequence::open(&dir)?;
    let spec = LabelSpec {
        samples,
        ..LabelSpec::new(scenario)
    };
    let labeller = Labeller::new(sequence);
    let cancel = AtomicBool::new(false);
    println!(
        "{} ({} scans), {scenario}, n = {samples}, {} threads\n",
        dir.display(),
        labeller.sequence().len(),
        rayon::current_num_threads()
    );
    println!(
        "| frame | σx cm | σy cm | σz cm | σroll ° | σpitch ° | σyaw ° | converged | \
         converged runs: σx σy σz cm, σyaw ° | iterations | map pts | scan pts | s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let started = Instant::now();
    for &frame in &frames {
        let t = Instant::now();
        let label = labeller.label(frame, &spec, &cancel)?;
        let seconds = t.elapsed().as_secs_f64();
        let sd = |i: usize| label.covariance[(i, i)].sqrt();
        let iterations =
            label.runs.iter().map(|r| r.iterations).sum::<usize>() as f64 / label.runs.len() as f64;
        let near: Vec<_> = (label.samples.iter().zip(&label.runs))
            .filter(|(_, r)| r.near_reference)
            .map(|(xi, _)| *xi)
            .collect();
        let near_sd = |i: usize| {
            let m = near.len().saturating_sub(1).max(1) as f64;
            (near.iter().map(|xi| xi[i] * xi[i]).sum::<f64>() / m).sqrt()
        };
        let near_cell = if near.is_empty() {
            "—".to_string()
        } else {
            format!(
                "{:.2} {:.2} {:.2}, {:.3}",
                near_sd(0) * 100.0,
                near_sd(1) * 100.0,
                near_sd(2) * 100.0,
                near_sd(5).to_degrees()
            )
        };
        println!(
            "| {frame} | {:.2} | {:.2} | {:.2} | {:.3} | {:.3} | {:.3} | {:.2} | {near_cell} | \
             {:.1} | {} | {} | {:.2} |",
            sd(0) * 100.0,
            sd(1) * 100.0,
            sd(2) * 100.0,
            sd(3).to_degrees(),
            sd(4).to_degrees(),
            sd(5).to_degrees(),
            label.converged_fraction,
            iterations,
            label.map_points,
            label.scan_points,
            seconds,
        );
        let tm = label.timings;
        eprintln!(
            "frame {frame}: load {:.3} s, map {:.3} s, normals {:.3} s, icp {:.3} s; window {:?}",
            tm.load, tm.map_build, tm.normals, tm.icp, label.window
        );
    }
    let total = started.elapsed().as_secs_f64();
    println!(
        "\n{} frames in {total:.1} s: {:.2} s/frame, {:.1} frames/min",
        frames.len(),
        total / frames.len() as f64,
        60.0 * frames.len() as f64 / total
    );
    Ok(())
}
