//! `scancov icp`: one registration, printed as JSON or text.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use nalgebra::{Matrix4, Matrix6, Point3};
use serde_json::json;

use scancov::cloud::io::{read_cloud, transform::read_transform};
use scancov::geometry::Se3;
use scancov::icp::{
    IcpConfig, IcpResult, PrepareConfig, RobustKernel, prepare_source, prepare_target, register,
};

fn icp_defaults() -> IcpConfig {
    IcpConfig::default()
}

fn prep_defaults() -> PrepareConfig {
    PrepareConfig::default()
}

/// Point-to-plane ICP of SOURCE onto TARGET. Defaults are `IcpConfig::default()` (DESIGN §4
/// labelling values) and `PrepareConfig::default()`.
#[derive(Args, Debug)]
pub struct IcpArgs {
    /// Source cloud (.bin, .pcd or .ply), in its sensor frame.
    #[arg(long)]
    source: PathBuf,
    /// Target cloud (.bin, .pcd or .ply); normals are estimated toward its frame origin.
    #[arg(long)]
    target: PathBuf,
    /// Initial target_from_source: a text file with a 4×4 (or 3×4) row-major matrix. Default: identity.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Source voxel size in metres (0 keeps every point).
    #[arg(long, default_value_t = prep_defaults().source_voxel.unwrap_or(0.0))]
    source_voxel: f32,
    /// Target voxel size in metres (0 keeps every point).
    #[arg(long, default_value_t = prep_defaults().target_voxel.unwrap_or(0.0))]
    target_voxel: f32,
    /// Neighbours for target normal estimation (PCA).
    #[arg(long, default_value_t = prep_defaults().normals.neighbours)]
    normal_neighbours: usize,
    /// Correspondences farther than this are outliers (m).
    #[arg(long, default_value_t = icp_defaults().max_correspondence_distance)]
    max_correspondence_distance: f64,
    /// Gauss-Newton iterations at most.
    #[arg(long, default_value_t = icp_defaults().max_iterations)]
    max_iterations: usize,
    /// Converged when the update's translation is below this (m)…
    #[arg(long, default_value_t = icp_defaults().translation_tolerance)]
    translation_tolerance: f64,
    /// …and its rotation below this (rad).
    #[arg(long, default_value_t = icp_defaults().rotation_tolerance)]
    rotation_tolerance: f64,
    /// Robust kernel: none, huber:DELTA or cauchy:C (metres).
    #[arg(long, default_value_t = icp_defaults().kernel)]
    kernel: RobustKernel,
    /// Flag the result degenerate when λ_min/λ_max of the range-scaled Hessian is below this.
    #[arg(long, default_value_t = icp_defaults().degeneracy_ratio)]
    degeneracy_ratio: f64,
    /// Worker threads (0: one per core). Results are identical for any count.
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(args: IcpArgs) -> anyhow::Result<()> {
    let source = read_cloud(&args.source)?;
    let target = read_cloud(&args.target)?;
    let initial = match &args.init {
        Some(path) => read_transform(path)?,
        None => Se3::identity(),
    };
    let voxel = |v: f32| (v > 0.0).then_some(v);
    let mut prep = prep_defaults();
    prep.normals.neighbours = args.normal_neighbours;
    let config = IcpConfig {
        max_correspondence_distance: args.max_correspondence_distance,
        max_iterations: args.max_iterations,
        translation_tolerance: args.translation_tolerance,
        rotation_tolerance: args.rotation_tolerance,
        kernel: args.kernel,
        degeneracy_ratio: args.degeneracy_ratio,
        ..icp_defaults()
    };

    let (outcome, preprocess_ms, registration_ms, counts) =
        super::with_threads(args.threads, || -> anyhow::Result<_> {
            let t0 = Instant::now();
            let src = prepare_source(&source, voxel(args.source_voxel))
                .with_context(|| format!("preparing source {}", args.source.display()))?;
            let tgt = prepare_target(
                &target,
                voxel(args.target_voxel),
                &prep.normals,
                &Point3::origin(),
            )
            .with_context(|| format!("preparing target {}", args.target.display()))?;
            let t1 = Instant::now();
            let result = register(&src, &tgt, &initial, &config)?;
            let t2 = Instant::now();
            let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
            Ok((result, ms(t1 - t0), ms(t2 - t1), (src.len(), tgt.len())))
        })??;

    if args.json {
        print_json(&report(&outcome, preprocess_ms, registration_ms, counts));
    } else {
        print_text(&outcome, preprocess_ms, registration_ms, counts);
    }
    Ok(())
}

fn rows4(m: &Matrix4<f64>) -> Vec<Vec<f64>> {
    (0..4)
        .map(|r| (0..4).map(|c| m[(r, c)]).collect())
        .collect()
}

fn rows6(m: &Matrix6<f64>) -> Vec<Vec<f64>> {
    (0..6)
        .map(|r| (0..6).map(|c| m[(r, c)]).collect())
        .collect()
}

/// One JSON object, a field a line (matrices as nested arrays on their line), fields in the
/// order the README documents them.
fn print_json(fields: &[(&str, serde_json::Value)]) {
    println!("{{");
    for (i, (key, value)) in fields.iter().enumerate() {
        let comma = if i + 1 < fields.len() { "," } else { "" };
        println!("  {}: {value}{comma}", serde_json::Value::from(*key));
    }
    println!("}}");
}

fn report(
    r: &IcpResult,
    pre: f64,
    reg: f64,
    (ns, nt): (usize, usize),
) -> Vec<(&'static str, serde_json::Value)> {
    vec![
        ("transform", json!(rows4(&r.target_from_source.to_matrix()))),
        ("converged", json!(r.converged)),
        ("iterations", json!(r.iterations)),
        ("inliers", json!(r.inliers)),
        ("inlier_ratio", json!(r.inlier_ratio)),
        ("rmse", json!(r.rmse)),
        ("hessian", json!(rows6(&r.hessian))),
        ("covariance", json!(rows6(&r.covariance))),
        (
            "covariance_frame",
            json!(
                "source frame, right perturbation of target_from_source; [x y z roll pitch yaw]; m, rad"
            ),
        ),
        ("residual_variance", json!(r.residual_variance)),
        ("degenerate", json!(r.degenerate)),
        ("condition", json!(r.condition)),
        ("weakest_direction", json!(r.weakest_direction.as_slice())),
        ("source_points", json!(ns)),
        ("target_points", json!(nt)),
        ("preprocess_ms", json!(pre)),
        ("registration_ms", json!(reg)),
    ]
}

fn print_text(r: &IcpResult, pre: f64, reg: f64, (ns, nt): (usize, usize)) {
    let m = r.target_from_source.to_matrix();
    println!("target_from_source:");
    for row in 0..4 {
        println!(
            "  {:>12.6} {:>12.6} {:>12.6} {:>12.6}",
            m[(row, 0)],
            m[(row, 1)],
            m[(row, 2)],
            m[(row, 3)]
        );
    }
    println!(
        "converged: {}  iterations: {}  inliers: {} ({:.1}%)  rmse: {:.4} m  degenerate: {}",
        r.converged,
        r.iterations,
        r.inliers,
        100.0 * r.inlier_ratio,
        r.rmse,
        r.degenerate
    );
    let sd: Vec<String> = (0..6)
        .map(|i| format!("{:.2e}", r.covariance[(i, i)].sqrt()))
        .collect();
    println!("Hessian σ (x y z m, roll pitch yaw rad): {}", sd.join(" "));
    println!("points: source {ns}, target {nt}; preprocess {pre:.1} ms, registration {reg:.1} ms");
}
