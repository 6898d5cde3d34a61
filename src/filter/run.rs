//! [`filter`]: checks a whole trajectory, then runs the EKF over it.

use std::num::NonZeroUsize;

use nalgebra::Vector3;

use super::ekf::Ekf;
use super::error::FilterError;
use super::noise::MovingAverage;
use super::{FilterConfig, FilteredPose, Measurement, MeasurementKind, NoiseModel};
use crate::cloud::io::poses::MAX_WHEEL_SPEED;
use crate::geometry::covariance::check_spd;
use crate::geometry::se3::ROTATION_TOLERANCE;
use crate::geometry::{Cov6, Se3, Se3Error};

/// Filters `measurements` (at least 2, strictly increasing times) and returns one
/// [`FilteredPose`] per input, in order.
///
/// Frame 0 initialises the filter: its pose, its measurement noise (below) as the pose
/// covariance, zero derivatives with `config.initial`. Each later frame k is predicted by
/// `t_k − t_{k−1}` and updated with its pose ([`MeasurementKind::Pose`]) or with the increment
/// from frame k − 1's pose ([`MeasurementKind::Increment`]). The measurement noise of frame k is, for
/// [`NoiseModel::PerFrame`], the mean of the last `config.average_window` covariances rotated
/// into frame k ([`MovingAverage`], using the measured ICP rotations), and for
/// [`NoiseModel::Fixed`] the fixed matrix. Gated frames still enter the moving average: their
/// covariance predicts that scan's ICP noise whatever its pose turned out to be. A frame's wheel
/// speed, when it has one, is fused after its pose or increment (gated or not), frame 0's after
/// the initialisation.
///
/// All inputs are checked before any filtering; the first problem found is returned.
pub fn filter(
    measurements: &[Measurement],
    noise: &NoiseModel,
    config: &FilterConfig,
) -> Result<Vec<FilteredPose>, FilterError> {
    validate_config(config)?;
    validate_measurements(measurements, noise)?;
    let window = NonZeroUsize::new(config.average_window).expect("validated");
    let mut average = MovingAverage::new(window);
    let mut noise_at = |m: &Measurement| match noise {
        NoiseModel::PerFrame => average.push(&m.pose.rotation, &m.covariance),
        NoiseModel::Fixed(sigma) => *sigma,
    };

    let wheel_noise = config.wheel.covariance();
    let fuse_wheel = |ekf: &mut Ekf, m: &Measurement| -> Result<(), FilterError> {
        if let Some(v) = m.wheel_speed {
            ekf.update_body_velocity(&Vector3::new(v, 0.0, 0.0), &wheel_noise)?;
        }
        Ok(())
    };

    let first = &measurements[0];
    let first_noise = noise_at(first);
    let mut ekf = Ekf::new(&first.pose, &first_noise, &config.initial, config.process);
    fuse_wheel(&mut ekf, first)?;
    let mut out = Vec::with_capacity(measurements.len());
    out.push(FilteredPose {
        time: first.time,
        pose: ekf.pose(),
        covariance: ekf.pose_covariance(),
        nis: 0.0,
        gated: false,
        outlier_gated: false,
        measurement_noise: first_noise,
    });
    for pair in measurements.windows(2) {
        let (previous, m) = (&pair[0], &pair[1]);
        ekf.predict(m.time - previous.time)?;
        let measurement_noise = noise_at(m);
        let outlier_gated = config
            .outlier_gate
            .zip(m.outlier_probability)
            .is_some_and(|(gate, p)| p >= gate);
        // An outlier is not applied whatever its NIS: a gate below every NIS (which is ≥ 0)
        // rejects it, and the NIS is still computed and reported.
        let gate = if outlier_gated {
            Some(-1.0)
        } else {
            config.gate_chi2
        };
        let update = match config.measurement {
            MeasurementKind::Pose => ekf.update(&m.pose, &measurement_noise, gate)?,
            MeasurementKind::Increment => {
                let increment = previous.pose.inverse() * m.pose;
                ekf.update_increment(&increment, &measurement_noise, gate)?
            }
        };
        fuse_wheel(&mut ekf, m)?;
        out.push(FilteredPose {
            time: m.time,
            pose: ekf.pose(),
            covariance: ekf.pose_covariance(),
            nis: update.nis,
            gated: update.gated,
            outlier_gated,
            measurement_noise,
        });
    }
    Ok(out)
}

fn validate_config(config: &FilterConfig) -> Result<(), FilterError> {
    let bad = |field, value, requirement| {
        Err(FilterError::InvalidConfig {
            field,
            value,
            requirement,
        })
    };
    let non_negative = "must be finite and ≥ 0";
    let positive = "must be finite and > 0";
    let checks = [
        ("process.jerk_psd", config.process.jerk_psd, false),
        (
            "process.angular_jerk_psd",
            config.process.angular_jerk_psd,
            false,
        ),
        ("initial.velocity", config.initial.velocity, true),
        ("wheel.forward", config.wheel.forward, true),
        ("wheel.lateral", config.wheel.lateral, true),
        ("initial.acceleration", config.initial.acceleration, true),
        (
            "initial.angular_velocity",
            config.initial.angular_velocity,
            true,
        ),
        (
            "initial.angular_acceleration",
            config.initial.angular_acceleration,
            true,
        ),
    ];
    for (field, value, strict) in checks {
        let ok = value.is_finite() && if strict { value > 0.0 } else { value >= 0.0 };
        if !ok {
            return bad(field, value, if strict { positive } else { non_negative });
        }
    }
    if config.average_window == 0 {
        return bad(
            "average_window",
            config.average_window as f64,
            "must be ≥ 1",
        );
    }
    if let Some(g) = config.gate_chi2
        && !(g.is_finite() && g > 0.0)
    {
        return bad("gate_chi2", g, positive);
    }
    if let Some(g) = config.outlier_gate
        && !(g.is_finite() && g > 0.0 && g <= 1.0)
    {
        return bad("outlier_gate", g, "must be in (0, 1]");
    }
    Ok(())
}

fn validate_measurements(
    measurements: &[Measurement],
    noise: &NoiseModel,
) -> Result<(), FilterError> {
    if measurements.len() < 2 {
        return Err(FilterError::TooFewMeasurements {
            count: measurements.len(),
        });
    }
    if let NoiseModel::Fixed(sigma) = noise {
        check_spd(sigma).map_err(|source| FilterError::InvalidFixedCovariance { source })?;
    }
    for (index, m) in measurements.iter().enumerate() {
        if !m.time.is_finite() {
            return Err(FilterError::NonFiniteTime {
                index,
                time: m.time,
            });
        }
        if index > 0 {
            let previous = measurements[index - 1].time;
            if m.time <= previous {
                return Err(FilterError::NonIncreasingTime {
                    index,
                    previous_index: index - 1,
                    previous,
                    time: m.time,
                });
            }
        }
        check_pose(&m.pose).map_err(|source| FilterError::InvalidPose { index, source })?;
        if let Some(value) = m.wheel_speed
            && (!value.is_finite() || value.abs() > MAX_WHEEL_SPEED)
        {
            return Err(FilterError::InvalidWheelSpeed { index, value });
        }
        let distance = m.pose.translation.norm();
        if distance > MAX_TRANSLATION {
            return Err(FilterError::PoseOutOfRange { index, distance });
        }
        if matches!(noise, NoiseModel::PerFrame) {
            if let Some(&value) = m
                .covariance
                .iter()
                .find(|v| v.is_finite() && v.abs() > MAX_COVARIANCE_ENTRY)
            {
                return Err(FilterError::CovarianceOutOfRange { index, value });
            }
            check_covariance(&m.covariance)
                .map_err(|source| FilterError::InvalidCovariance { index, source })?;
        }
    }
    Ok(())
}

/// Largest ‖t‖ of a filtered pose (m): 10 000 km, more than any trajectory in a local frame;
/// beyond it the input is corrupt (or in a frame whose origin is too far for the filter's f64).
pub const MAX_TRANSLATION: f64 = 1e7;

/// Largest |entry| of a per-frame covariance (m², rad²): σ of 10⁶ m.
pub const MAX_COVARIANCE_ENTRY: f64 = 1e12;

fn check_pose(pose: &Se3) -> Result<(), Se3Error> {
    let r = pose.rotation.matrix();
    if r.iter()
        .chain(pose.translation.iter())
        .any(|v| !v.is_finite())
    {
        return Err(Se3Error::NonFinite);
    }
    let deviation = (r.transpose() * r - nalgebra::Matrix3::identity()).norm();
    if deviation > ROTATION_TOLERANCE || r.determinant() <= 0.0 {
        return Err(Se3Error::NotARotation { deviation });
    }
    Ok(())
}

fn check_covariance(sigma: &Cov6) -> Result<(), crate::geometry::covariance::CovarianceError> {
    check_spd(sigma).map(|_| ())
}
