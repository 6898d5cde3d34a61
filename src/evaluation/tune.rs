//! Tuning the filter's process noise once, on the fixed baseline (paper protocol).

use crate::filter::{self, FilterConfig, Measurement, NoiseModel};
use crate::geometry::Se3;
use crate::metrics::{self};

use super::job::EvaluationError;
use super::result::ProcessNoiseUsed;

/// Exponents of 10 tried for the jerk (m²/s⁵) and angular-jerk (rad²/s⁵) densities: 13 × 13
/// decades, wide because learned covariances can be orders of magnitude overconfident (the
/// filter is invariant to scaling Q and R together, so this also tunes the noise scale).
pub const TUNING_GRID: (std::ops::RangeInclusive<i32>, std::ops::RangeInclusive<i32>) =
    (-10..=2, -12..=0);

/// The filter settings of every evaluation row (DESIGN §4 "Gating"): the defaults with the NIS
/// gate at χ²₆'s 0.999 quantile, the same for odometry-fed fixed and per-frame runs.
pub(super) fn evaluation_config() -> FilterConfig {
    FilterConfig {
        gate_chi2: Some(filter::CHI2_6_P999),
        ..FilterConfig::default()
    }
}

/// The grid search of [`TUNING_GRID`] on the fixed baseline (with the evaluation's gate).
pub(super) fn tune(
    reference: &[Se3],
    measurements: &[Measurement],
    fixed: &NoiseModel,
    window: usize,
) -> Result<(FilterConfig, ProcessNoiseUsed), EvaluationError> {
    let mut best: Option<(f64, FilterConfig)> = None;
    for a in TUNING_GRID.0 {
        for b in TUNING_GRID.1.clone() {
            let mut config = evaluation_config();
            config.process.jerk_psd = 10f64.powi(a);
            config.process.angular_jerk_psd = 10f64.powi(b);
            let out = filter::filter(measurements, fixed, &config)?;
            let estimate: Vec<Se3> = out.iter().map(|f| f.pose).collect();
            let w = metrics::evaluate_windows(reference, &estimate, window)?;
            let score = w.mean_ape_translation_rmse + w.mean_rpe_translation_rmse;
            if score.is_finite() && best.as_ref().is_none_or(|(s, _)| score < *s) {
                best = Some((score, config));
            }
        }
    }
    let (_, config) = best.ok_or_else(|| {
        EvaluationError::Invalid("no process noise of the tuning grid gave finite errors".into())
    })?;
    let used = ProcessNoiseUsed {
        jerk_psd: config.process.jerk_psd,
        angular_jerk_psd: config.process.angular_jerk_psd,
        tuned: true,
    };
    Ok((config, used))
}
