//! Covariance metrics of the paper's Table II (DESIGN §4 Evaluation), the same numbers as the
//! trainer's `training/scancov_train/metrics.py` `covariance_metrics`, and NEES.
//!
//! For a predicted Ŷ and a Monte Carlo label Ȳ (6×6, ξ = [ρ; φ], SI units, sensor frame):
//! - **KL** = KL(N(0, Ŷ_reg) ‖ N(0, Ȳ_reg)) with `X_reg = X + diag(λ_t I₃, λ_r I₃)`
//!   ([`regularise_label`], λ_t = 1e-6 m², λ_r = 1e-8 rad², the one definition). Like the Python
//!   metrics, Ŷ is symmetrised and regularised too, so a singular prediction (a raw Hessian in a
//!   degenerate scene) has a finite KL. KL is invariant under a common change of units, so this
//!   SI value equals the trainer's (scaled units m, deg) for the same regularised matrices;
//!   **translation / rotation block KLs** on the 3×3 blocks of the regularised matrices.
//! - **MAE** of σ²_x, σ²_y (m²) and σ²_yaw (rad²): |Ŷ_ii − Ȳ_ii| of the raw matrices.
//! - **NLL**: the mean over a label's samples ξ_i of −ln N(ξ_i; 0, Ŷ_reg), SI (unit dependent:
//!   in (m, deg) it is larger by 3·ln(180/π)); rows without samples are left out of it.
//! - **coverage95**: the fraction of all samples with ξᵀŶ_reg⁻¹ξ ≤ χ²₆(0.95) (calibration).
//!
//! Every per-row value is averaged over rows (coverage over all samples).

use serde::Serialize;

use super::EvalError;
use crate::geometry::covariance::{
    CovarianceError, check_spd, kl_divergence, regularise_label, symmetrize,
};
use crate::geometry::{Cov6, Tangent};

/// χ²₆ 0.95 quantile: the 95% ellipsoid of a 6-D Gaussian.
pub const CHI2_6_95: f64 = 12.591_587_243_743_977;

/// One test row: prediction, label and the label's Monte Carlo samples.
#[derive(Debug, Clone, Copy)]
pub struct CovarianceRow<'a> {
    pub prediction: &'a Cov6,
    pub label: &'a Cov6,
    pub samples: &'a [Tangent],
}

/// The metrics averaged over rows (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CovarianceMetrics {
    pub kl: f64,
    pub kl_translation: f64,
    pub kl_rotation: f64,
    /// m².
    pub mae_xx: f64,
    /// m².
    pub mae_yy: f64,
    /// rad².
    pub mae_yawyaw: f64,
    pub nll: f64,
    pub coverage95: f64,
    pub rows: usize,
    pub samples: usize,
}

/// KL(N(0, Ŷ_reg) ‖ N(0, Ȳ_reg)) (nats), Ŷ symmetrised first.
pub fn kl_to_label(prediction: &Cov6, label: &Cov6) -> Result<f64, CovarianceError> {
    kl_divergence(
        &regularise_label(&symmetrize(prediction)),
        &regularise_label(label),
    )
}

/// (translation, rotation) block KLs: KL on the upper-left and lower-right 3×3 blocks of the
/// regularised matrices.
pub fn block_kl(prediction: &Cov6, label: &Cov6) -> Result<(f64, f64), CovarianceError> {
    let p = regularise_label(&symmetrize(prediction));
    let q = regularise_label(label);
    let t = kl_divergence(
        &p.fixed_view::<3, 3>(0, 0).into_owned(),
        &q.fixed_view::<3, 3>(0, 0).into_owned(),
    )?;
    let r = kl_divergence(
        &p.fixed_view::<3, 3>(3, 3).into_owned(),
        &q.fixed_view::<3, 3>(3, 3).into_owned(),
    )?;
    Ok((t, r))
}

/// For samples ξ_i and a covariance Σ (used as given; pass Ŷ_reg for the table's value): the
/// mean of −ln N(ξ_i; 0, Σ) = ½(ξᵀΣ⁻¹ξ + ln det Σ + 6 ln 2π), and how many samples lie in the
/// 95% ellipsoid (ξᵀΣ⁻¹ξ ≤ [`CHI2_6_95`]). `(NaN, 0)` for no samples.
pub fn sample_nll(samples: &[Tangent], covariance: &Cov6) -> Result<(f64, usize), CovarianceError> {
    let chol = check_spd(covariance)?;
    let log_det = 2.0
        * chol
            .l_dirty()
            .diagonal()
            .iter()
            .map(|v| v.ln())
            .sum::<f64>();
    let ln_2pi = (2.0 * std::f64::consts::PI).ln();
    let mut inside = 0;
    let mut total = 0.0;
    for xi in samples {
        let maha = xi.dot(&chol.solve(xi));
        inside += usize::from(maha <= CHI2_6_95);
        total += 0.5 * (maha + log_det + 6.0 * ln_2pi);
    }
    Ok((total / samples.len() as f64, inside))
}

/// Normalised estimation error squared ξᵀ Σ⁻¹ ξ of one error ξ (e.g. `Log(T_ref⁻¹ T_est)`)
/// under its covariance Σ (SPD, the same units and frame). For a consistent estimator its mean
/// over runs is 6; test it with [`nees_bounds`](super::nees_bounds).
pub fn nees(error: &Tangent, covariance: &Cov6) -> Result<f64, CovarianceError> {
    let chol = check_spd(covariance)?;
    Ok(error.dot(&chol.solve(error)))
}

/// The table's metrics over `rows` (at least one).
pub fn covariance_metrics(rows: &[CovarianceRow<'_>]) -> Result<CovarianceMetrics, EvalError> {
    if rows.is_empty() {
        return Err(EvalError::InvalidArgument(
            "covariance metrics of no rows".into(),
        ));
    }
    let n = rows.len() as f64;
    let (mut kl, mut kl_t, mut kl_r) = (0.0, 0.0, 0.0);
    let (mut mae_xx, mut mae_yy, mut mae_yaw) = (0.0, 0.0, 0.0);
    let (mut nll_sum, mut nll_rows, mut inside, mut samples) = (0.0, 0usize, 0usize, 0usize);
    for row in rows {
        let (p, q) = (row.prediction, row.label);
        kl += kl_to_label(p, q)?;
        let (t, r) = block_kl(p, q)?;
        kl_t += t;
        kl_r += r;
        mae_xx += (p[(0, 0)] - q[(0, 0)]).abs();
        mae_yy += (p[(1, 1)] - q[(1, 1)]).abs();
        mae_yaw += (p[(5, 5)] - q[(5, 5)]).abs();
        if !row.samples.is_empty() {
            let (nll, k) = sample_nll(row.samples, &regularise_label(&symmetrize(p)))?;
            nll_sum += nll;
            nll_rows += 1;
            inside += k;
            samples += row.samples.len();
        }
    }
    Ok(CovarianceMetrics {
        kl: kl / n,
        kl_translation: kl_t / n,
        kl_rotation: kl_r / n,
        mae_xx: mae_xx / n,
        mae_yy: mae_yy / n,
        mae_yawyaw: mae_yaw / n,
        nll: if nll_rows > 0 {
            nll_sum / nll_rows as f64
        } else {
            f64::NAN
        },
        coverage95: if samples > 0 {
            inside as f64 / samples as f64
        } else {
            f64::NAN
        },
        rows: rows.len(),
        samples,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix6, Vector6};
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    /// An SPD covariance with correlated translation/rotation, σ² from ~1e-2 m² to ~1e-5 rad².
    fn covariance() -> Cov6 {
        let a = Matrix6::from_fn(|i, j| ((i * 7 + j * 3) % 5) as f64 * 0.1 - 0.2);
        let d = Matrix6::from_diagonal(&Vector6::new(0.1, 0.08, 0.03, 0.004, 0.003, 0.01));
        let m = d * (Matrix6::identity() + a * 0.5);
        symmetrize(&(m * m.transpose()))
    }

    fn draw(cov: &Cov6, n: usize, seed: u64) -> Vec<Tangent> {
        let l = cov.cholesky().unwrap().l();
        let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(seed);
        (0..n)
            .map(|_| l * Tangent::from_fn(|_, _| StandardNormal.sample(&mut rng)))
            .collect()
    }

    #[test]
    fn kl_is_zero_for_equal_covariances_and_positive_otherwise() {
        let c = covariance();
        assert!(kl_to_label(&c, &c).unwrap().abs() < 1e-12);
        let (t, r) = block_kl(&c, &c).unwrap();
        assert!(t.abs() < 1e-12 && r.abs() < 1e-12);
        assert!(kl_to_label(&(c * 2.0), &c).unwrap() > 0.1);
        // Block-diagonal matrices: the full KL is the sum of the block KLs.
        let mut p = c * 1.7;
        let mut q = c;
        for i in 0..3 {
            for j in 3..6 {
                p[(i, j)] = 0.0;
                p[(j, i)] = 0.0;
                q[(i, j)] = 0.0;
                q[(j, i)] = 0.0;
            }
        }
        let (t, r) = block_kl(&p, &q).unwrap();
        assert!((kl_to_label(&p, &q).unwrap() - (t + r)).abs() < 1e-12);
        // A singular prediction still has a finite KL (it is regularised like the label).
        assert!(kl_to_label(&Cov6::zeros(), &c).unwrap().is_finite());
    }

    #[test]
    fn samples_from_the_prediction_are_calibrated() {
        let c = covariance();
        let xi = draw(&c, 20_000, 1);
        let rows = [CovarianceRow {
            prediction: &c,
            label: &c,
            samples: &xi,
        }];
        let m = covariance_metrics(&rows).unwrap();
        // Binomial σ of the fraction: √(0.95·0.05/20000) ≈ 0.0015.
        assert!((m.coverage95 - 0.95).abs() < 0.006, "{}", m.coverage95);
        // E[−ln N] = ½(6 + ln det Σ + 6 ln 2π); the sample mean's σ is √(6/2)/√n·… ≈ 0.012.
        let reg = regularise_label(&c);
        let expected =
            0.5 * (6.0 + reg.determinant().ln() + 6.0 * (2.0 * std::f64::consts::PI).ln());
        assert!((m.nll - expected).abs() < 0.05, "{} vs {expected}", m.nll);
        // An overconfident prediction (Σ/4) holds far fewer samples.
        let tight = c * 0.25;
        let rows = [CovarianceRow {
            prediction: &tight,
            label: &c,
            samples: &xi,
        }];
        assert!(covariance_metrics(&rows).unwrap().coverage95 < 0.5);
    }

    #[test]
    fn nees_has_mean_six_under_the_true_covariance() {
        let c = covariance();
        let xi = draw(&c, 20_000, 2);
        let mean = xi.iter().map(|e| nees(e, &c).unwrap()).sum::<f64>() / xi.len() as f64;
        // σ of the mean: √(2·6/20000) ≈ 0.024.
        assert!((mean - 6.0).abs() < 0.1, "{mean}");
        let e = Tangent::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        assert!((nees(&e, &(Cov6::identity() * 4.0)).unwrap() - 0.25).abs() < 1e-15);
        assert!(nees(&e, &Cov6::zeros()).is_err());
    }

    #[test]
    fn mae_uses_the_raw_diagonal() {
        let p = Cov6::from_diagonal(&Vector6::new(0.02, 0.03, 1.0, 1.0, 1.0, 0.005));
        let q = Cov6::from_diagonal(&Vector6::new(0.01, 0.05, 1.0, 1.0, 1.0, 0.001));
        let rows = [
            CovarianceRow {
                prediction: &p,
                label: &q,
                samples: &[],
            },
            CovarianceRow {
                prediction: &q,
                label: &q,
                samples: &[],
            },
        ];
        let m = covariance_metrics(&rows).unwrap();
        assert!((m.mae_xx - 0.005).abs() < 1e-15);
        assert!((m.mae_yy - 0.01).abs() < 1e-15);
        assert!((m.mae_yawyaw - 0.002).abs() < 1e-15);
        assert!(m.nll.is_nan() && m.coverage95.is_nan());
        assert_eq!((m.rows, m.samples), (2, 0));
        assert!(covariance_metrics(&[]).is_err());
    }
}
