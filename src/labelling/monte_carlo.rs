//! Algorithm 1 of the paper for one frame: n perturbed point-to-plane ICP runs of scan k against
//! its map, and Y_k = 1/(n−1) Σ ξ_i ξ_iᵀ.
//!
//! 1. The map (scans k−x … k+y except k, reference poses, voxel `map_voxel`, normals) and scan k
//!    (voxel `scan_voxel`) are built in scan k's sensor frame ([`super::map`]), so the reference
//!    pose is the identity.
//! 2. Sample i draws ξ_o ~ N(0, diag σ²) from its own stream, [`sample_seed`]`(seed, frame, i)`,
//!    starts ICP at T_init = T̄·Exp(ξ_o) (= Exp(ξ_o) in that frame: the perturbation is in the
//!    sensor frame, DESIGN §3), and records ξ_i = Log(T̄⁻¹·T̂_i). A run whose ICP fails outright
//!    keeps ξ_i = ξ_o (ICP did not move it) with the error in its [`RunStats`]. With
//!    `start = odometry` the map and the start are the odometry's ([`super::start`]): T_init =
//!    S·Exp(ξ_o), S the odometry's guess in that frame, and ξ_i the error of its increment.
//! 3. Y = 1/(n−1) Σ ξ_i ξ_iᵀ, about the reference, not the sample mean (as in the paper).
//! 4. The Censi-style σ̂²H⁻¹ of scan k at the reference pose is stored as a baseline, and so is
//!    the scan-only H_self⁻¹ ([`crate::icp::self_hessian`] of the voxelised scan k).
//! 5. Each sample gets the model-free inlier flag ([`crate::icp::is_inlier`]: its projection onto
//!    the directions the reference Hessian constrains is within the converged thresholds); the
//!    label records the observed outlier fraction.
//!
//! **Determinism.** Runs are spread over the rayon pool one sample per task, each ICP on one
//! thread (`parallel = false`), results collected in sample order and summed in that order; the
//! voxel grids iterate in sorted key order and the normals do not depend on the pool. A label is
//! therefore bit-identical for any number of threads.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

use super::map::{FrameMap, ScanCache, build_frame_map};
use super::{Label, LabelError, LabelSpec, ReferenceStats, RunStats, Start};
use crate::cloud::io::sequence::Sequence;
use crate::cloud::normals::NormalConfig;
use crate::geometry::{Cov6, Se3, Tangent};
use crate::icp::linearize::linearize;
use crate::icp::{
    Conditioning, IcpConfig, IcpError, hessian_covariance, is_inlier, register, self_hessian,
};

/// Labels frame `frame` of `sequence` with `spec` (Algorithm 1, see the module docs).
/// Reads the scans it needs; to label many frames of one sequence, a [`Labeller`] keeps the
/// scans that consecutive frames share.
///
/// `cancel` is polled (relaxed) before the map is built and before each ICP run; once it is set
/// the call returns [`LabelError::Cancelled`] as soon as the runs in flight finish.
pub fn label_frame(
    sequence: &Sequence,
    frame: usize,
    spec: &LabelSpec,
    cancel: &AtomicBool,
) -> Result<Label, LabelError> {
    let mut cache = ScanCache::new();
    label_with_cache(sequence, frame, spec, cancel, &mut cache)
}

/// Labels frames of one sequence, keeping the scans that the next frame's window can reuse
/// (frames are usually visited in increasing order with a small stride; any order is correct).
/// The result for a frame is the same as [`label_frame`]'s.
#[derive(Debug)]
pub struct Labeller {
    sequence: Sequence,
    cache: Mutex<ScanCache>,
}

impl Labeller {
    pub fn new(sequence: Sequence) -> Self {
        Self {
            sequence,
            cache: Mutex::new(ScanCache::new()),
        }
    }

    pub fn sequence(&self) -> &Sequence {
        &self.sequence
    }

    /// Like [`label_frame`]. Calls from several threads are safe; they share the cache (and wait
    /// for each other while it is in use).
    pub fn label(
        &self,
        frame: usize,
        spec: &LabelSpec,
        cancel: &AtomicBool,
    ) -> Result<Label, LabelError> {
        let mut cache = self.cache.lock().unwrap_or_else(|e| e.into_inner());
        let frame_map = prepare(&self.sequence, frame, spec, cancel, &mut cache)?;
        drop(cache);
        run(frame, spec, cancel, frame_map)
    }
}

fn label_with_cache(
    sequence: &Sequence,
    frame: usize,
    spec: &LabelSpec,
    cancel: &AtomicBool,
    cache: &mut ScanCache,
) -> Result<Label, LabelError> {
    let frame_map = prepare(sequence, frame, spec, cancel, cache)?;
    run(frame, spec, cancel, frame_map)
}

/// Validates the spec and builds the frame's map through `cache`, which then keeps only this
/// frame's window (and the frame).
fn prepare(
    sequence: &Sequence,
    frame: usize,
    spec: &LabelSpec,
    cancel: &AtomicBool,
    cache: &mut ScanCache,
) -> Result<FrameMap, LabelError> {
    spec.validate().map_err(LabelError::InvalidSpec)?;
    if cancel.load(Ordering::Relaxed) {
        return Err(LabelError::Cancelled);
    }
    let frame_map = build_frame_map(sequence, frame, spec, cache, cancel)?;
    let w = &frame_map.window;
    cache.retain(w.first.min(frame)..=w.last.max(frame));
    Ok(frame_map)
}

/// The reference statistics, the n runs and Y. `timings.icp` covers both.
fn run(
    frame: usize,
    spec: &LabelSpec,
    cancel: &AtomicBool,
    frame_map: FrameMap,
) -> Result<Label, LabelError> {
    let icp_started = Instant::now();
    let FrameMap {
        start: nominal,
        target,
        source,
        window,
        mut timings,
    } = frame_map;
    let (hessian_covariance, conditioning, mut reference) =
        reference_statistics(&source, &target, &spec.icp)
            .map_err(|source| LabelError::Icp { frame, source })?;
    let normals = NormalConfig {
        neighbours: spec.normal_neighbours,
        ..NormalConfig::default()
    };
    let scan = self_hessian(&source, &normals, spec.icp.degeneracy_ratio).map_err(|u| {
        LabelError::ScanUnconstrained {
            frame,
            planar: u.planar,
            points: u.points,
        }
    })?;
    reference.self_condition = Some(scan.condition);

    let config = IcpConfig {
        parallel: false,
        ..spec.icp
    };
    let runs: Vec<(Tangent, RunStats)> = (0..spec.samples)
        .into_par_iter()
        .map(|i| {
            if cancel.load(Ordering::Relaxed) {
                return Err(LabelError::Cancelled);
            }
            let offset = start_offset(spec, frame, i);
            let start = nominal * Se3::exp(&offset);
            let (xi, mut stats) = match register(&source, &target, &start, &config) {
                Ok(r) => (
                    r.target_from_source.log(),
                    RunStats {
                        icp_converged: r.converged,
                        near_reference: false,
                        iterations: r.iterations,
                        inliers: r.inliers,
                        inlier_ratio: r.inlier_ratio,
                        rmse: r.rmse,
                        error: None,
                        inlier: None,
                    },
                ),
                // ICP did not move it: the sample is where it started.
                Err(e) => match spec.start {
                    Start::Reference => (offset, failed_run(&e)),
                    Start::Odometry => (start.log(), failed_run(&e)),
                },
            };
            stats.near_reference = near_reference(&xi, spec);
            stats.inlier = Some(is_inlier(
                &xi,
                &conditioning,
                spec.icp.degeneracy_ratio,
                spec.converged_translation,
                spec.converged_rotation,
            ));
            Ok((xi, stats))
        })
        .collect::<Result<_, LabelError>>()?;
    timings.icp = icp_started.elapsed().as_secs_f64();

    let (samples, runs): (Vec<Tangent>, Vec<RunStats>) = runs.into_iter().unzip();
    let n = samples.len() as f64;
    let mean = samples.iter().fold(Tangent::zeros(), |acc, xi| acc + xi) / n;
    let converged = runs.iter().filter(|r| r.near_reference).count();
    let inliers = runs.iter().filter(|r| r.inlier == Some(true)).count();
    Ok(Label {
        frame,
        covariance: monte_carlo_covariance(&samples),
        mean,
        converged_fraction: converged as f64 / n,
        outlier_fraction: 1.0 - inliers as f64 / n,
        samples,
        runs,
        hessian_covariance,
        self_hessian_covariance: scan.covariance,
        reference,
        window,
        map_points: target.len(),
        scan_points: source.len(),
        timings,
    })
}

/// Y = 1/(n−1) Σ ξ_i ξ_iᵀ (about zero — the reference — not the sample mean), summed in sample
/// order. Exactly symmetric (each ξ ξᵀ is). Zero for fewer than two samples.
pub fn monte_carlo_covariance(samples: &[Tangent]) -> Cov6 {
    if samples.len() < 2 {
        return Cov6::zeros();
    }
    let sum = samples
        .iter()
        .fold(Cov6::zeros(), |acc, xi| acc + xi * xi.transpose());
    sum / (samples.len() - 1) as f64
}

/// The seed of sample `sample`'s stream: SplitMix64 applied through (seed, frame, sample), so
/// each triple has its own, well-separated stream (part of the label's reproducibility contract:
/// do not change it).
pub fn sample_seed(seed: u64, frame: usize, sample: usize) -> u64 {
    let h = splitmix64(seed ^ 0x4C41_4245_4C00_0000); // "LABEL"
    let h = splitmix64(h ^ frame as u64);
    splitmix64(h ^ (sample as u64).rotate_left(32))
}

/// ξ_o of sample `sample` of `frame`: six independent N(0, σ_j²) draws, translation first, from
/// `Xoshiro256PlusPlus::seed_from_u64(sample_seed(..))`.
pub fn start_offset(spec: &LabelSpec, frame: usize, sample: usize) -> Tangent {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(sample_seed(spec.seed, frame, sample));
    Tangent::from_fn(|j, _| {
        let z: f64 = StandardNormal.sample(&mut rng);
        spec.sigma[j] * z
    })
}

fn near_reference(xi: &Tangent, spec: &LabelSpec) -> bool {
    xi.fixed_rows::<3>(0).norm() < spec.converged_translation
        && xi.fixed_rows::<3>(3).norm() < spec.converged_rotation
}

/// A run whose ICP failed: no iterations, no inliers, rmse 0 (finite, so it serialises), and
/// the error.
fn failed_run(e: &IcpError) -> RunStats {
    RunStats {
        icp_converged: false,
        near_reference: false,
        iterations: 0,
        inliers: 0,
        inlier_ratio: 0.0,
        rmse: 0.0,
        error: Some(e.to_string()),
        inlier: None,
    }
}

/// σ̂²H⁻¹ of the scan against the map at the reference (identity) pose, with the conditioning the
/// inlier rule projects with, and its diagnostics.
fn reference_statistics(
    source: &[nalgebra::Point3<f32>],
    target: &crate::icp::Target,
    config: &IcpConfig,
) -> Result<(Cov6, Conditioning, ReferenceStats), IcpError> {
    let eq = linearize(source, target, &Se3::identity(), config);
    let too_few = IcpError::TooFewCorrespondences {
        found: eq.inliers,
        min: config.min_correspondences,
        iteration: 0,
        max_distance: config.max_correspondence_distance,
    };
    if eq.inliers < config.min_correspondences {
        return Err(too_few);
    }
    let hc = hessian_covariance(&eq).ok_or(too_few)?;
    Ok((
        hc.covariance,
        hc.conditioning,
        ReferenceStats {
            inliers: eq.inliers,
            rmse: (eq.sum_squared / eq.inliers as f64).sqrt(),
            residual_variance: hc.residual_variance,
            condition: hc.condition,
            degenerate: hc.condition < config.degeneracy_ratio,
            constrained_directions: Some(
                hc.conditioning
                    .constrained_directions(config.degeneracy_ratio),
            ),
            self_condition: None,
        },
    ))
}

/// SplitMix64's finaliser (the same mixer as the simulator's frame seeds).
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labelling::Scenario;

    #[test]
    fn start_offsets_are_reproducible_distinct_and_scaled_by_sigma() {
        let spec = LabelSpec::new(Scenario::Localization);
        assert_eq!(start_offset(&spec, 3, 7), start_offset(&spec, 3, 7));
        assert_ne!(start_offset(&spec, 3, 7), start_offset(&spec, 7, 3));
        assert_ne!(start_offset(&spec, 3, 7), start_offset(&spec, 3, 8));
        let mut other = spec.clone();
        other.seed = 1;
        assert_ne!(start_offset(&spec, 3, 7), start_offset(&other, 3, 7));
        // Empirical σ per axis over 4000 draws within 5% (relative sd of a sample σ: 1/√8000).
        let n = 4000;
        let draws: Vec<Tangent> = (0..n).map(|i| start_offset(&spec, 11, i)).collect();
        for j in 0..6 {
            let var = draws.iter().map(|x| x[j] * x[j]).sum::<f64>() / n as f64;
            let ratio = var.sqrt() / spec.sigma[j];
            assert!((ratio - 1.0).abs() < 0.05, "axis {j}: σ ratio {ratio}");
        }
        let mut zero = spec.clone();
        zero.sigma = [0.0; 6];
        assert_eq!(start_offset(&zero, 0, 0), Tangent::zeros());
    }

    #[test]
    fn covariance_is_about_zero_not_the_mean() {
        let a = Tangent::new(1.0, 2.0, 0.0, 0.0, 0.0, 3.0);
        let y = monte_carlo_covariance(&[a, a, a]);
        // Three identical samples: the sample covariance would be 0; about zero it is 3/2 aaᵀ.
        assert!((y - a * a.transpose() * 1.5).amax() < 1e-12);
        assert_eq!(y, y.transpose());
        assert_eq!(monte_carlo_covariance(&[a]), Cov6::zeros());
    }
}
