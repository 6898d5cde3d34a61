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
    IcpConfig, IcpPreset, IcpResult, PrepareConfig, RobustKernel, prepare_source, prepare_target,
    register,
};

/// Point-to-plane ICP of SOURCE onto TARGET with a preset's settings (default `labelling`: DESIGN
/// §4's labelling values; `accurate`: 1 m correspondences, Huber δ = 0.1 m, flat target patches
/// only). A flag given overrides its preset's value.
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
    /// Named settings: labelling (DESIGN §4, as the labels use) or accurate (one pair as
    /// accurately as the scene allows; README "ICP and its defaults").
    #[arg(long, default_value_t = IcpPreset::Labelling)]
    preset: IcpPreset,
    /// Source voxel size in metres (0 keeps every point). Both presets: 0.1.
    #[arg(long)]
    source_voxel: Option<f32>,
    /// Target voxel size in metres (0 keeps every point). Both presets: 0.25.
    #[arg(long)]
    target_voxel: Option<f32>,
    /// Neighbours for target normal estimation (PCA). Both presets: 20.
    #[arg(long)]
    normal_neighbours: Option<usize>,
    /// Target points whose surface variation λ₀/(λ₀+λ₁+λ₂) is above this are not planar and
    /// are not matched. labelling: 0.1, accurate: 0.03.
    #[arg(long)]
    max_surface_variation: Option<f64>,
    /// Correspondences farther than this are outliers (m). labelling: 2.0, accurate: 1.0.
    #[arg(long)]
    max_correspondence_distance: Option<f64>,
    /// Gauss-Newton iterations at most. Both presets: 50.
    #[arg(long)]
    max_iterations: Option<usize>,
    /// Converged when the update's translation is below this (m)… Both presets: 1e-4.
    #[arg(long)]
    translation_tolerance: Option<f64>,
    /// …and its rotation below this (rad). Both presets: 1e-5.
    #[arg(long)]
    rotation_tolerance: Option<f64>,
    /// Robust kernel: none, huber:DELTA or cauchy:C (metres). labelling: none, accurate:
    /// huber:0.1.
    #[arg(long)]
    kernel: Option<RobustKernel>,
    /// Flag the result degenerate when λ_min/λ_max of the range-scaled Hessian is below this.
    /// Both presets: 0.01.
    #[arg(long)]
    degeneracy_ratio: Option<f64>,
    /// Worker threads (0: one per core). Results are identical for any count.
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

impl IcpArgs {
    /// The preset's settings with the flags given put over them.
    fn settings(&self) -> (PrepareConfig, IcpConfig) {
        let mut prep = self.preset.prepare();
        let voxel = |v: f32| (v > 0.0).then_some(v);
        if let Some(v) = self.source_voxel {
            prep.source_voxel = voxel(v);
        }
        if let Some(v) = self.target_voxel {
            prep.target_voxel = voxel(v);
        }
        prep.normals.neighbours = self.normal_neighbours.unwrap_or(prep.normals.neighbours);
        prep.normals.max_surface_variation = self
            .max_surface_variation
            .unwrap_or(prep.normals.max_surface_variation);
        let preset = self.preset.icp();
        let icp = IcpConfig {
            max_correspondence_distance: self
                .max_correspondence_distance
                .unwrap_or(preset.max_correspondence_distance),
            max_iterations: self.max_iterations.unwrap_or(preset.max_iterations),
            translation_tolerance: self
                .translation_tolerance
                .unwrap_or(preset.translation_tolerance),
            rotation_tolerance: self.rotation_tolerance.unwrap_or(preset.rotation_tolerance),
            kernel: self.kernel.unwrap_or(preset.kernel),
            degeneracy_ratio: self.degeneracy_ratio.unwrap_or(preset.degeneracy_ratio),
            ..preset
        };
        (prep, icp)
    }
}

pub fn run(args: IcpArgs) -> anyhow::Result<()> {
    let source = read_cloud(&args.source)?;
    let target = read_cloud(&args.target)?;
    let initial = match &args.init {
        Some(path) => read_transform(path)?,
        None => Se3::identity(),
    };
    let (prep, config) = args.settings();
    config.validate().map_err(anyhow::Error::msg)?;

    let (outcome, preprocess_ms, registration_ms, counts) =
        super::with_threads(args.threads, || -> anyhow::Result<_> {
            let t0 = Instant::now();
            let src = prepare_source(&source, prep.source_voxel)
                .with_context(|| format!("preparing source {}", args.source.display()))?;
            let tgt = prepare_target(&target, prep.target_voxel, &prep.normals, &Point3::origin())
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
