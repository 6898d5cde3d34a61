//! The vehicle's wheel odometer: one speed reading per scan, written beside the scans as
//! `wheel_speed.txt` (m/s along the sensor's x axis, which is the vehicle's heading in every
//! simulated world: the sensor sits above the vehicle's origin, unrotated, on flat ground).
//!
//! A reading is the true speed times a per-sequence scale error (tyre radius: real odometers
//! are off by a fraction of a percent to a few percent) plus white noise:
//! `v̂_k = v(t_k)·(1 + ε) + n_k`, ε ~ N(0, `scale_sigma`²) drawn once from the seed,
//! n_k ~ N(0, `noise_sigma`²). Unlike LiDAR it never degenerates in a tunnel, and unlike LiDAR
//! its error adds up along the route: 0.5 % of 1 km is 5 m.

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;

use super::route::Route;

/// How the simulated odometer errs. Defaults: 0.5 % scale σ, 0.05 m/s white noise σ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WheelOdometer {
    /// σ of the per-sequence relative scale error ε.
    pub scale_sigma: f64,
    /// σ of each reading's white noise (m/s).
    pub noise_sigma: f64,
}

impl Default for WheelOdometer {
    fn default() -> Self {
        Self {
            scale_sigma: 0.005,
            noise_sigma: 0.05,
        }
    }
}

/// What [`WheelOdometer::read`] drew, recorded in world.json.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OdometerReadings {
    #[serde(flatten)]
    pub odometer: WheelOdometer,
    /// The scale error ε this sequence drew.
    pub scale_error: f64,
    /// One reading per frame time (m/s).
    #[serde(skip)]
    pub speeds: Vec<f64>,
}

impl WheelOdometer {
    /// The readings at `times` (s) along `route`, deterministic in `seed` (their own stream,
    /// independent of the scans').
    pub fn read(&self, route: &Route, times: &[f64], seed: u64) -> OdometerReadings {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ 0x0D0E_0E7E_5EED_0001);
        let mut gauss = || -> f64 { StandardNormal.sample(&mut rng) };
        let scale_error = self.scale_sigma * gauss();
        let speeds = times
            .iter()
            .map(|&t| route.speed_at_time(t) * (1.0 + scale_error) + self.noise_sigma * gauss())
            .collect();
        OdometerReadings {
            odometer: *self,
            scale_error,
            speeds,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn route() -> Route {
        Route::new(vec![[0.0, 0.0, 0.0], [2000.0, 0.0, 0.0]], 12.0, 1.73)
    }

    #[test]
    fn readings_are_the_scaled_speed_plus_noise_and_depend_only_on_the_seed() {
        let times: Vec<f64> = (0..2000).map(|k| k as f64 * 0.1).collect();
        let odometer = WheelOdometer::default();
        let a = odometer.read(&route(), &times, 4);
        assert_eq!(a, odometer.read(&route(), &times, 4));
        let b = odometer.read(&route(), &times, 5);
        assert_ne!(a.scale_error, b.scale_error);
        for r in [&a, &b] {
            let expected = 12.0 * (1.0 + r.scale_error);
            let n = r.speeds.len() as f64;
            let mean = r.speeds.iter().sum::<f64>() / n;
            let sd = (r.speeds.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
            // Mean within 4 standard errors, σ within 10 % (2000 readings).
            assert!(
                (mean - expected).abs() < 4.0 * 0.05 / n.sqrt(),
                "{mean} {expected}"
            );
            assert!((sd / 0.05 - 1.0).abs() < 0.1, "{sd}");
        }
        let exact = WheelOdometer {
            scale_sigma: 0.0,
            noise_sigma: 0.0,
        }
        .read(&route(), &times, 4);
        assert!(exact.speeds.iter().all(|&v| v == 12.0));
    }
}
