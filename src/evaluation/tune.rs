//! Tuning the filter's process noise once, on the fixed baseline (paper protocol).

use crate::filter::{self, FilterConfig, Measurement, MeasurementKind, NoiseModel};
use crate::geometry::Se3;
use crate::metrics::{self};

use super::job::EvaluationError;
use super::result::ProcessNoiseUsed;

/// Exponents of 10 tried for the jerk (m²/s⁵) and angular-jerk (rad²/s⁵) densities: 17 × 17
/// decades, wide because learned covariances can be orders of magnitude over- or underconfident
/// (the filter is invariant to scaling Q and R together, so this also tunes the noise scale).
/// The top decades matter: with covariances broader than the odometry's error, a filter whose
/// angular jerk is capped at 1 rad²/s⁵ cannot follow the turns of a simulated route with speed
/// changes (mixed seed 3: APE 0.47 m / RPE 0.085 m against the odometry's 0.21 / 0.008; with up
/// to 10⁴ it reaches 0.204 / 0.006, better than the odometry).
pub const TUNING_GRID: (std::ops::RangeInclusive<i32>, std::ops::RangeInclusive<i32>) =
    (-10..=6, -12..=4);

/// The filter settings of every evaluation row (DESIGN §4 "Gating"): the defaults with the NIS
/// gate at χ²₆'s 0.999 quantile and the job's measurement kind, the same for odometry-fed fixed
/// and per-frame runs.
pub(super) fn evaluation_config(measurement: MeasurementKind) -> FilterConfig {
    FilterConfig {
        gate_chi2: Some(filter::CHI2_6_P999),
        measurement,
        ..FilterConfig::default()
    }
}

/// The grid search of [`TUNING_GRID`] on the fixed baseline (with the evaluation's gate).
pub(super) fn tune(
    reference: &[Se3],
    measurements: &[Measurement],
    fixed: &NoiseModel,
    window: usize,
    measurement: MeasurementKind,
) -> Result<(FilterConfig, ProcessNoiseUsed), EvaluationError> {
    let mut best: Option<(f64, FilterConfig)> = None;
    for a in TUNING_GRID.0 {
        for b in TUNING_GRID.1.clone() {
            let mut config = evaluation_config(measurement);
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

#[cfg(test)]
mod tests {
    use nalgebra::{Rotation3, Vector3};
    use rand::SeedableRng;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand_distr::{Distribution, StandardNormal};

    use super::*;
    use crate::geometry::{Cov6, Tangent};

    /// A vehicle at 10 m/s whose yaw rate steps between 0 and ±0.6 rad/s every 2 s (the
    /// corners of a simulated route), measured every 0.1 s with honest small noise and handed
    /// a fixed covariance 20× broader in translation: the tuned filter must be at least as good
    /// as the measurements it filters. With the angular jerk capped at 1 rad²/s⁵ (the grid
    /// before 17 × 17) it lags every corner and is worse.
    #[test]
    fn the_tuned_fixed_filter_is_no_worse_than_what_it_filters_through_sharp_turns() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        let mut gauss = || -> f64 { StandardNormal.sample(&mut rng) };
        let dt = 0.1;
        let (mut yaw, mut position) = (0.0f64, Vector3::zeros());
        let mut reference = Vec::new();
        let mut measurements = Vec::new();
        let sigma = [0.005, 0.005, 0.005, 4e-4, 4e-4, 4e-4];
        for k in 0..400 {
            let rate = match (k / 20) % 4 {
                1 => 0.6,
                3 => -0.6,
                _ => 0.0,
            };
            if k > 0 {
                yaw += rate * dt;
                position += Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
                    * Vector3::new(10.0 * dt, 0.0, 0.0);
            }
            let truth = Se3::new(
                Rotation3::from_axis_angle(&Vector3::z_axis(), yaw),
                position,
            );
            let noise = Tangent::from_fn(|i, _| sigma[i] * gauss());
            reference.push(truth);
            measurements.push(Measurement {
                time: k as f64 * dt,
                pose: truth * Se3::exp(&noise),
                covariance: Cov6::zeros(),
                outlier_probability: None,
                wheel_speed: None,
            });
        }
        let mut broad = Cov6::zeros();
        for (i, s) in sigma.iter().enumerate() {
            broad[(i, i)] = (s * if i < 3 { 20.0 } else { 1.0 }).powi(2);
        }
        let fixed = NoiseModel::Fixed(broad);
        let (config, used) = tune(
            &reference,
            &measurements,
            &fixed,
            100,
            MeasurementKind::Pose,
        )
        .unwrap();
        let score = |poses: &[Se3]| {
            let w = metrics::evaluate_windows(&reference, poses, 100).unwrap();
            w.mean_ape_translation_rmse + w.mean_rpe_translation_rmse
        };
        let raw: Vec<Se3> = measurements.iter().map(|m| m.pose).collect();
        let out = filter::filter(&measurements, &fixed, &config).unwrap();
        let filtered: Vec<Se3> = out.iter().map(|f| f.pose).collect();
        let (raw, filtered) = (score(&raw), score(&filtered));
        assert!(
            filtered <= raw,
            "tuned {used:?}: APE + RPE {filtered:.4} m, the measurements' {raw:.4} m"
        );
    }
}
