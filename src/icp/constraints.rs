//! How well a point-to-plane Hessian pins the pose, judged on the *range-scaled* Hessian
//! S H S, S = diag(I₃, I₃/L), L the RMS range of the points: a rotation δφ moves points by about
//! L·δφ metres, so in the coordinates u = S⁻¹ξ = [ρ; L·φ] all six eigenvalues are in the same
//! units and their ratios do not depend on the scene's size.
//!
//! Three users, one analysis (DESIGN §4):
//! - the degeneracy flag of every ICP result (`condition < degeneracy_ratio`);
//! - the model-free **inlier rule** of the labels: a Monte Carlo sample ξ is an inlier when its
//!   projection onto the well-constrained directions (λ/λ_max ≥ `degeneracy_ratio`) is within the
//!   converged thresholds — spread along a tunnel's axis is never an outlier;
//! - the **scan-only self-Hessian** H_self = Σ JᵢᵀJᵢ, Jᵢ = [nᵢ; pᵢ × nᵢ] over a scan's own voxels
//!   with PCA normals (planar points only): what a pre-ICP method can know about the scene's
//!   constraints, a baseline (`self_hessian_covariance`) and the diagnostics of every Predict.

use nalgebra::{Matrix6, Point3, SymmetricEigen, Vector6};
use rayon::prelude::*;

use crate::cloud::nearest::NearestTree;
use crate::cloud::normals::{NormalConfig, estimate_at};
use crate::geometry::covariance::{Cov6, floored_inverse, symmetrize};
use crate::geometry::se3::Tangent;

/// Below this the lever arm L is clamped (m): a scene of points at the origin still gets a finite S.
const MIN_LEVER: f64 = 1e-3;

/// The eigen-analysis of a range-scaled Hessian.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conditioning {
    /// L (m).
    pub lever: f64,
    /// Eigenvalues of S H S, ascending (m² per m² of motion, any negative rounding kept).
    pub eigenvalues: [f64; 6],
    /// Unit eigenvectors (columns, in `eigenvalues`' order), in u = [ρ; L·φ] coordinates.
    pub eigenvectors: Matrix6<f64>,
}

impl Conditioning {
    /// `None` when `hessian` is not finite or has no positive eigenvalue.
    pub fn new(hessian: &Matrix6<f64>, lever: f64) -> Option<Self> {
        if hessian.iter().any(|v| !v.is_finite()) || !lever.is_finite() {
            return None;
        }
        let lever = lever.max(MIN_LEVER);
        let s = scaling(lever);
        let eig = SymmetricEigen::new(symmetrize(&(s * hessian * s)));
        let mut order: [usize; 6] = [0, 1, 2, 3, 4, 5];
        order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
        if eig.eigenvalues[order[5]] <= 0.0 {
            return None;
        }
        let mut eigenvectors = Matrix6::zeros();
        for (k, &i) in order.iter().enumerate() {
            eigenvectors.set_column(k, &eig.eigenvectors.column(i));
        }
        Some(Self {
            lever,
            eigenvalues: order.map(|i| eig.eigenvalues[i]),
            eigenvectors,
        })
    }

    /// The lever arm of points with Σ‖p‖² = `sum_range_squared` over `count` points.
    pub fn lever_of(sum_range_squared: f64, count: usize) -> f64 {
        (sum_range_squared / count.max(1) as f64).sqrt()
    }

    /// λ_min/λ_max (1 = isotropic, 0 = singular).
    pub fn condition(&self) -> f64 {
        self.eigenvalues[0].max(0.0) / self.eigenvalues[5]
    }

    /// Unit eigenvector of λ_min, `[ρ; L·φ]` (translation first).
    pub fn weakest_direction(&self) -> Vector6<f64> {
        self.eigenvectors.column(0).into_owned()
    }

    /// How many directions have λ/λ_max ≥ `ratio`.
    pub fn constrained_directions(&self, ratio: f64) -> usize {
        let max = self.eigenvalues[5];
        self.eigenvalues
            .iter()
            .filter(|&&l| l >= ratio * max)
            .count()
    }

    /// P_c ξ: the part of `xi` along the eigenvectors with λ/λ_max ≥ `ratio`, projected in
    /// u-coordinates and mapped back to ξ = [ρ; φ].
    pub fn constrained_part(&self, xi: &Tangent, ratio: f64) -> Tangent {
        let max = self.eigenvalues[5];
        let u = scaling(self.lever)
            .try_inverse()
            .expect("diagonal, positive")
            * xi;
        let mut projected = Vector6::zeros();
        for (k, &l) in self.eigenvalues.iter().enumerate() {
            if l >= ratio * max {
                let v = self.eigenvectors.column(k);
                projected += v * v.dot(&u);
            }
        }
        scaling(self.lever) * projected
    }
}

/// S = diag(I₃, I₃/L).
fn scaling(lever: f64) -> Matrix6<f64> {
    let mut s = Matrix6::identity();
    for i in 3..6 {
        s[(i, i)] = 1.0 / lever;
    }
    s
}

/// The model-free inlier rule of DESIGN §4: ‖P_c ρ‖ < `max_translation` (m) and
/// ‖P_c φ‖ < `max_rotation` (rad), P_c from `conditioning` with λ/λ_max ≥ `ratio`.
pub fn is_inlier(
    xi: &Tangent,
    conditioning: &Conditioning,
    ratio: f64,
    max_translation: f64,
    max_rotation: f64,
) -> bool {
    let c = conditioning.constrained_part(xi, ratio);
    c.fixed_rows::<3>(0).norm() < max_translation && c.fixed_rows::<3>(3).norm() < max_rotation
}

/// Eigenvalues of H_self below this fraction of λ_max are floored before inversion (as for the
/// Censi covariance: finite, huge, never Inf along what the scan leaves free).
pub const SELF_HESSIAN_FLOOR_RATIO: f64 = 1e-12;

/// What a scan alone says about the constraints on its pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanConstraints {
    /// H_self = Σ JᵢᵀJᵢ over the planar points (m⁰ / m / m² blocks; unit-free weights).
    pub hessian: Matrix6<f64>,
    /// The floored pseudo-inverse H_self⁻¹ (unscaled: a baseline multiplies it by one fitted s).
    pub covariance: Cov6,
    pub condition: f64,
    /// `condition < degeneracy_ratio`.
    pub degenerate: bool,
    /// Unit eigenvector of the weakest direction, `[ρ; L·φ]`.
    pub weakest_direction: Vector6<f64>,
    /// Points with a planar normal (the ones in H_self), and all points summed over.
    pub planar_points: usize,
    pub points: usize,
}

/// Too few of a scan's points are planar for a self-Hessian.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Unconstrained {
    pub planar: usize,
    pub points: usize,
}

/// H_self of `points` (one scan in its sensor frame, already voxelised — DESIGN §4 uses the
/// 0.1 m scan voxel), normals by PCA over `normals.neighbours` neighbours. [`Unconstrained`] when
/// fewer than six points are planar (or H_self has no positive eigenvalue).
///
/// Deterministic for any thread count: normals are per point, and the sum runs in point order.
pub fn self_hessian(
    points: &[Point3<f32>],
    normals: &NormalConfig,
    degeneracy_ratio: f64,
) -> Result<ScanConstraints, Unconstrained> {
    self_hessian_over(points, points, normals, degeneracy_ratio)
}

/// [`self_hessian`] summed over `queries` only (points of `points`, whose neighbours fit the
/// normals): the same conditioning from a subset, H_self scaled by about |queries|/|points|.
fn self_hessian_over(
    points: &[Point3<f32>],
    queries: &[Point3<f32>],
    normals: &NormalConfig,
    degeneracy_ratio: f64,
) -> Result<ScanConstraints, Unconstrained> {
    let unconstrained = |planar| Unconstrained {
        planar,
        points: queries.len(),
    };
    let index = NearestTree::build(points).ok_or(unconstrained(0))?;
    let fitted = estimate_at(points, &index, queries, normals, &Point3::origin());
    let mut hessian = Matrix6::zeros();
    let mut range_squared = 0.0;
    let mut planar = 0usize;
    let jacobians: Vec<Option<Vector6<f64>>> = queries
        .par_iter()
        .zip(fitted.par_iter())
        .map(|(p, n)| {
            n.planar.then(|| {
                let n = n.direction.cast::<f64>();
                let p = p.coords.cast::<f64>();
                let m = p.cross(&n);
                Vector6::new(n.x, n.y, n.z, m.x, m.y, m.z)
            })
        })
        .collect();
    for (p, j) in queries.iter().zip(&jacobians) {
        if let Some(j) = j {
            hessian += j * j.transpose();
            range_squared += p.coords.cast::<f64>().norm_squared();
            planar += 1;
        }
    }
    if planar < 6 {
        return Err(unconstrained(planar));
    }
    let conditioning = Conditioning::new(&hessian, Conditioning::lever_of(range_squared, planar))
        .ok_or(unconstrained(planar))?;
    let inverse =
        floored_inverse(&hessian, SELF_HESSIAN_FLOOR_RATIO).ok_or(unconstrained(planar))?;
    let condition = conditioning.condition();
    Ok(ScanConstraints {
        hessian,
        covariance: inverse.inverse,
        condition,
        degenerate: condition < degeneracy_ratio,
        weakest_direction: conditioning.weakest_direction(),
        planar_points: planar,
        points: queries.len(),
    })
}

/// The scan-only diagnostics every Predict answer carries, as `scancov icp` reports its own
/// conditioning: from the raw scan with DESIGN §4's defaults (0.1 m voxels, k = 20 PCA normals,
/// `degeneracy_ratio` 1e-2), whatever the model. To stay cheap at sensor rate the sum runs over
/// every m-th voxel (at most [`DIAGNOSTICS_MAX_POINTS`]), each normal still fitted over all the
/// voxels: the condition and weakest direction are ratios, which the subsample keeps (a 124k-point
/// scan: 138 ms over every voxel, see `benches/model.rs`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ScanDiagnostics {
    /// λ_min/λ_max of the range-scaled self-Hessian.
    pub condition: f64,
    /// `condition` < 1e-2: the scan leaves some direction (nearly) free — a tunnel's axis.
    pub degenerate: bool,
    /// Unit eigenvector of the weakest direction, `[ρ; φ·L]` (translation first).
    pub weakest_direction: [f64; 6],
    pub planar_points: usize,
    /// Voxels (0.1 m) summed over (every m-th of the scan's).
    pub points: usize,
}

/// Voxel, neighbours and degeneracy ratio of [`ScanDiagnostics`] (DESIGN §4).
pub const DIAGNOSTICS_VOXEL: f32 = 0.1;
pub const DIAGNOSTICS_DEGENERACY_RATIO: f64 = 1e-2;
/// Most voxels the diagnostics sum over.
pub const DIAGNOSTICS_MAX_POINTS: usize = 4096;

impl ScanDiagnostics {
    /// `None` when the scan has fewer than six planar voxels (nothing to judge).
    pub fn of(cloud: &crate::cloud::PointCloud) -> Option<Self> {
        ScanAnalysis::of(cloud).diagnostics
    }
}

/// Variance of the scan prior of a scan with nothing to judge (fewer than six planar voxels):
/// σ = 10 m, 1 rad on every axis.
pub const UNCONSTRAINED_PRIOR: [f64; 6] = [100.0, 100.0, 100.0, 1.0, 1.0, 1.0];

/// One pass over a scan for what the server knows without a model: the [`ScanDiagnostics`] and
/// the **scan prior** P, the floored inverse of the self-Hessian summed over the same every m-th
/// voxel and scaled by m (an estimate of the full sum's inverse, the label's
/// `self_hessian_covariance`). A model with the `scan_prior_cholesky` input (DESIGN §5, a
/// departure recorded there) gets chol(P); `scancov export` writes the same chol(P) for training,
/// from this function, so training and serving see one definition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanAnalysis {
    pub diagnostics: Option<ScanDiagnostics>,
    /// m², m·rad, rad²; [`UNCONSTRAINED_PRIOR`] without diagnostics.
    pub prior: Cov6,
}

impl ScanAnalysis {
    pub fn of(cloud: &crate::cloud::PointCloud) -> Self {
        let unconstrained = ScanAnalysis {
            diagnostics: None,
            prior: Cov6::from_diagonal(&Vector6::from(UNCONSTRAINED_PRIOR)),
        };
        let Ok(points) = super::prepare_source(cloud, Some(DIAGNOSTICS_VOXEL)) else {
            return unconstrained;
        };
        let stride = points.len().div_ceil(DIAGNOSTICS_MAX_POINTS).max(1);
        let queries: Vec<Point3<f32>> = points.iter().step_by(stride).copied().collect();
        let Ok(c) = self_hessian_over(
            &points,
            &queries,
            &NormalConfig::default(),
            DIAGNOSTICS_DEGENERACY_RATIO,
        ) else {
            return unconstrained;
        };
        let share = queries.len() as f64 / points.len() as f64;
        ScanAnalysis {
            diagnostics: Some(ScanDiagnostics {
                condition: c.condition,
                degenerate: c.degenerate,
                weakest_direction: c.weakest_direction.into(),
                planar_points: c.planar_points,
                points: c.points,
            }),
            prior: c.covariance * share,
        }
    }

    /// The lower Cholesky factor of P, row-major, as the model input `scan_prior_cholesky` takes
    /// it (float32; factored in f64, where P's condition of up to 1e12 is harmless).
    pub fn prior_cholesky(&self) -> [f32; 36] {
        let p = symmetrize(&self.prior);
        // P is SPD by construction (a floored inverse); the jitter only guards rounding.
        let mut jitter = 0.0;
        let l = loop {
            let mut q = p;
            for i in 0..6 {
                q[(i, i)] += jitter;
            }
            if let Some(c) = nalgebra::Cholesky::new(q) {
                break c.l();
            }
            jitter = if jitter == 0.0 {
                1e-15 * p.trace()
            } else {
                jitter * 10.0
            };
        };
        let mut out = [0.0f32; 36];
        for i in 0..6 {
            for j in 0..=i {
                out[6 * i + j] = l[(i, j)] as f32;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points on the two walls and the floor of a corridor along x (no end walls): x is free.
    fn corridor() -> Vec<Point3<f32>> {
        let mut out = Vec::new();
        for i in 0..200 {
            let x = -10.0 + i as f32 * 0.1;
            for k in 0..20 {
                let z = k as f32 * 0.1;
                out.push(Point3::new(x, -2.0, z));
                out.push(Point3::new(x, 2.0, z));
                let y = -2.0 + 0.2 * k as f32;
                out.push(Point3::new(x, y, -0.5));
            }
        }
        out
    }

    /// A closed box: every direction is pinned.
    fn room() -> Vec<Point3<f32>> {
        let mut out = corridor();
        for j in 0..40 {
            for k in 0..20 {
                let y = -2.0 + j as f32 * 0.1;
                let z = k as f32 * 0.1;
                out.push(Point3::new(-10.0, y, z));
                out.push(Point3::new(8.0, y, z + 0.05));
            }
        }
        out
    }

    #[test]
    fn a_corridor_leaves_its_axis_free_and_a_room_does_not() {
        let normals = NormalConfig::default();
        let c = self_hessian(&corridor(), &normals, 1e-2).unwrap();
        assert!(c.degenerate, "condition {}", c.condition);
        assert!(
            c.weakest_direction[0].abs() > 0.99,
            "weakest {:?}",
            c.weakest_direction
        );
        assert!(
            c.covariance[(0, 0)] > 1e3 * c.covariance[(1, 1)],
            "σ²x {} σ²y {}",
            c.covariance[(0, 0)],
            c.covariance[(1, 1)]
        );
        let r = self_hessian(&room(), &normals, 1e-2).unwrap();
        assert!(!r.degenerate, "condition {}", r.condition);
        assert!(r.planar_points > r.points / 2);
        assert_eq!(
            self_hessian(&corridor()[..4], &normals, 1e-2)
                .unwrap_err()
                .points,
            4
        );
    }

    #[test]
    fn diagnostics_from_every_mth_voxel_agree_with_the_full_self_hessian() {
        let normals = NormalConfig::default();
        for (scene, degenerate) in [(corridor(), true), (room(), false)] {
            let cloud = crate::cloud::PointCloud::new(scene);
            let voxels = crate::icp::prepare_source(&cloud, Some(DIAGNOSTICS_VOXEL)).unwrap();
            let full = self_hessian(&voxels, &normals, 1e-2).unwrap();
            let d = ScanDiagnostics::of(&cloud).unwrap();
            assert!(
                d.points <= DIAGNOSTICS_MAX_POINTS && d.points < full.points,
                "{d:?}"
            );
            assert_eq!((d.degenerate, full.degenerate), (degenerate, degenerate));
            if degenerate {
                assert!(d.weakest_direction[0].abs() > 0.99, "{d:?}");
            } else {
                let ratio = d.condition / full.condition;
                assert!(
                    (0.5..2.0).contains(&ratio),
                    "{} vs {}",
                    d.condition,
                    full.condition
                );
            }
        }
    }

    #[test]
    fn the_scan_prior_estimates_the_full_self_hessian_inverse_and_factors_it() {
        let normals = NormalConfig::default();
        for scene in [corridor(), room()] {
            let cloud = crate::cloud::PointCloud::new(scene);
            let voxels = crate::icp::prepare_source(&cloud, Some(DIAGNOSTICS_VOXEL)).unwrap();
            let full = self_hessian(&voxels, &normals, 1e-2).unwrap();
            let a = ScanAnalysis::of(&cloud);
            assert!(a.diagnostics.unwrap().points < full.points);
            // Along the constrained axes the subsample, scaled by m, estimates the full sum.
            for i in 1..6 {
                let ratio = a.prior[(i, i)] / full.covariance[(i, i)];
                assert!((0.5..2.0).contains(&ratio), "axis {i}: ratio {ratio}");
            }
            let l = a.prior_cholesky();
            let l = Matrix6::from_row_slice(&l.map(f64::from));
            assert!(
                (0..6).all(|i| l[(i, i)] > 0.0)
                    && l.upper_triangle() == Matrix6::from_diagonal(&l.diagonal())
            );
            let back = l * l.transpose();
            for i in 0..6 {
                let rel = (back[(i, i)] - a.prior[(i, i)]).abs() / a.prior[(i, i)];
                assert!(
                    rel < 1e-4,
                    "axis {i}: {} vs {}",
                    back[(i, i)],
                    a.prior[(i, i)]
                );
            }
        }
        let few = ScanAnalysis::of(&crate::cloud::PointCloud::new(corridor()[..4].to_vec()));
        assert!(few.diagnostics.is_none());
        assert_eq!(few.prior.diagonal(), Vector6::from(UNCONSTRAINED_PRIOR));
    }

    #[test]
    fn the_inlier_rule_ignores_spread_along_an_unconstrained_axis() {
        let normals = NormalConfig::default();
        let h = self_hessian(&corridor(), &normals, 1e-2).unwrap().hessian;
        let c = Conditioning::new(&h, 5.0).unwrap();
        assert_eq!(c.constrained_directions(1e-2), 5);
        let along = Tangent::new(7.7, 0.0, 0.0, 0.0, 0.0, 0.0);
        let across = Tangent::new(0.0, 0.6, 0.0, 0.0, 0.0, 0.0);
        let turned = Tangent::new(0.0, 0.0, 0.0, 0.0, 0.0, 3.0_f64.to_radians());
        let rule = |xi: &Tangent| is_inlier(xi, &c, 1e-2, 0.5, 2.0_f64.to_radians());
        assert!(rule(&along));
        assert!(!rule(&across));
        assert!(!rule(&turned));
        assert!(rule(&(along + across * 0.5)));
        // With every direction counted, the rule is the plain converged test.
        let all = Conditioning::new(&Matrix6::identity(), 5.0).unwrap();
        assert!(!is_inlier(&along, &all, 1e-2, 0.5, 0.1));
        let p = all.constrained_part(&turned, 1e-2);
        assert!((p - turned).amax() < 1e-12);
    }
}
