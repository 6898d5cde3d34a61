//! Measurement consistency of a filter run (DESIGN §4 "Evaluation"): does the covariance a filter
//! fused describe the error of the registrations it fused?
//!
//! Per frame k ≥ 1, the per-registration error in frame k
//! ```text
//!   e_k = Log( (T^ref_{k−1}⁻¹ T^ref_k)⁻¹ (T^odo_{k−1}⁻¹ T^odo_k) )
//! ```
//! (the relative motion the odometry measured against the reference's, a right perturbation in
//! sensor frame k) and NEES_k = e_kᵀ R̃_k⁻¹ e_k with R̃_k the measurement covariance the filter used
//! at frame k (the 5-frame average, or the fixed matrix). Consistent noise gives a mean of 6,
//! inside the χ² bounds of [`nees_bounds`].

use serde::{Deserialize, Serialize};

use super::EvalError;
use super::chi2::{chi2_quantile, nees_bounds};
use super::covariance::nees;
use crate::geometry::{Cov6, Se3};

/// Confidence of [`MeasurementNees`]'s bounds on the mean.
pub const NEES_CONFIDENCE: f64 = 0.95;

/// The mean measurement NEES of one run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeasurementNees {
    /// Mean of NEES_k over the frames (6 when consistent).
    pub mean: f64,
    /// Frames averaged (k ≥ 1).
    pub frames: usize,
    /// The two-sided 95 % acceptance interval of that mean for a consistent filter.
    pub lower: f64,
    pub upper: f64,
    /// Frames whose NEES exceeds χ²₆'s 0.999 quantile (expected: 0.1 %).
    pub above_p999: usize,
}

impl MeasurementNees {
    /// `lower ≤ mean ≤ upper`.
    pub fn consistent(&self) -> bool {
        self.lower <= self.mean && self.mean <= self.upper
    }
}

/// See the module documentation. `noise[k]` is R̃_k (noise[0] is not used).
pub fn measurement_nees(
    reference: &[Se3],
    odometry: &[Se3],
    noise: &[Cov6],
) -> Result<MeasurementNees, EvalError> {
    if reference.len() != odometry.len() || noise.len() != odometry.len() {
        return Err(EvalError::LengthMismatch {
            reference: reference.len(),
            estimate: odometry.len().min(noise.len()),
        });
    }
    if odometry.len() < 2 {
        return Err(EvalError::TooFewPoses {
            what: "the measurement NEES",
            count: odometry.len(),
            needed: 2,
        });
    }
    let threshold = chi2_quantile(0.999, 6.0)?;
    let mut sum = 0.0;
    let mut above = 0;
    for k in 1..odometry.len() {
        let truth = reference[k - 1].inverse() * reference[k];
        let measured = odometry[k - 1].inverse() * odometry[k];
        let e = (truth.inverse() * measured).log();
        let value = nees(&e, &noise[k]).map_err(|err| {
            EvalError::InvalidArgument(format!("frame {k}: measurement covariance: {err}"))
        })?;
        sum += value;
        above += usize::from(value > threshold);
    }
    let frames = odometry.len() - 1;
    let (lower, upper) = nees_bounds(6, frames, NEES_CONFIDENCE)?;
    Ok(MeasurementNees {
        mean: sum / frames as f64,
        frames,
        lower,
        upper,
        above_p999: above,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Tangent;
    use rand::SeedableRng;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand_distr::{Distribution, StandardNormal};

    /// Odometry whose per-step errors are drawn from Σ: NEES under Σ is consistent, under Σ/100
    /// it is ~100× too large, under 100 Σ far below the bounds.
    #[test]
    fn errors_drawn_from_the_covariance_are_consistent_and_scaled_ones_are_not() {
        let sigma = Cov6::from_diagonal(&Tangent::new(4e-4, 1e-4, 1e-4, 1e-6, 1e-6, 4e-6));
        let l = sigma.cholesky().unwrap().l();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
        let n = 2000;
        let step = Se3::exp(&Tangent::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.02));
        let mut reference = vec![Se3::identity()];
        let mut odometry = vec![Se3::identity()];
        for _ in 1..n {
            let z = Tangent::from_fn(|_, _| StandardNormal.sample(&mut rng));
            let measured = step * Se3::exp(&(l * z));
            reference.push(*reference.last().unwrap() * step);
            odometry.push(*odometry.last().unwrap() * measured);
        }
        let at = |s: f64| measurement_nees(&reference, &odometry, &vec![sigma * s; n]).unwrap();
        let right = at(1.0);
        assert!(right.consistent(), "{right:?}");
        assert!((right.mean - 6.0).abs() < 0.3, "{right:?}");
        assert!(right.above_p999 < 10, "{right:?}");
        let over = at(0.01);
        assert!(!over.consistent() && over.mean > 400.0, "{over:?}");
        let under = at(100.0);
        assert!(!under.consistent() && under.mean < 0.1, "{under:?}");
        assert!(measurement_nees(&reference[..1], &odometry[..1], &[sigma]).is_err());
        assert!(measurement_nees(&reference, &odometry[..3], &[sigma; 3]).is_err());
    }
}
