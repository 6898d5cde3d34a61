//! The SE(3) EKF (`scancov::filter`) through its public API: Monte Carlo NEES consistency (near
//! the origin, 1 km away, irregular steps), the misplaced world-origin adjoint, a measurement
//! that is uninformative along body x, odometry increments (consistency, a tunnel bridged), the
//! moving-average transport, gating, the fixed baseline, and input validation.
//!
//! The synthetic truth follows the filter's model exactly: constant acceleration / constant
//! angular acceleration driven by white (angular) jerk, sampled from the discrete triple-
//! integrator covariance written out here independently of the crate. Measurements are
//! `T_icp = T_true·Exp(n)`, n ~ N(0, Σ_k), with a different anisotropic, correlated Σ_k every
//! frame.

use nalgebra::{Cholesky, Matrix3, Matrix6, Rotation3, Vector3, Vector6};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use scancov::filter::{
    CHI2_6_P999, Ekf, FilterConfig, FilterError, FilteredPose, InitialUncertainty, Measurement,
    MeasurementKind, MovingAverage, NoiseModel, ProcessNoise, WheelSpeedNoise, filter,
    mean_covariance,
};
use scancov::geometry::covariance::{
    CovarianceError, body_to_world_origin, check_spd, rotation_blockdiag, transform,
};
use scancov::geometry::{Cov6, Se3, Se3Error, Tangent, so3};

type Rng = Xoshiro256PlusPlus;

fn gauss(rng: &mut Rng) -> f64 {
    StandardNormal.sample(rng)
}

fn gauss3(rng: &mut Rng) -> Vector3<f64> {
    Vector3::new(gauss(rng), gauss(rng), gauss(rng))
}

// ---------------------------------------------------------------------------------------------
// χ² bounds

/// Two-sided 95% bounds for the mean NEES of `runs` independent runs of a `dim`-dof error:
/// χ²_{0.025}(runs·dim)/runs and χ²_{0.975}(runs·dim)/runs (Bar-Shalom, Li & Kirubarajan,
/// "Estimation with Applications to Tracking and Navigation", §5.4.2). Quantiles by the
/// Wilson–Hilferty approximation χ²_p(n) ≈ n(1 − 2/(9n) + z_p·√(2/(9n)))³, accurate to ~1e-5
/// relative for n ≥ 100 (n = 600: 534.017 / 669.771 vs the exact 534.019 / 669.769, from the
/// regularised incomplete gamma function).
fn nees_bounds(runs: usize, dim: usize) -> (f64, f64) {
    const Z975: f64 = 1.959_963_984_540_054;
    let n = (runs * dim) as f64;
    let q = |z: f64| n * (1.0 - 2.0 / (9.0 * n) + z * (2.0 / (9.0 * n)).sqrt()).powi(3);
    (q(-Z975) / runs as f64, q(Z975) / runs as f64)
}

#[test]
fn chi2_quantiles_match_the_table() {
    let (lo, hi) = nees_bounds(100, 6);
    assert!((lo * 100.0 - 534.019).abs() < 0.01 && (hi * 100.0 - 669.769).abs() < 0.01);
}

// ---------------------------------------------------------------------------------------------
// Synthetic truth and measurements

#[derive(Debug, Clone, Copy)]
struct Truth {
    rotation: Rotation3<f64>,
    position: Vector3<f64>,
    velocity: Vector3<f64>,
    acceleration: Vector3<f64>,
    angular_velocity: Vector3<f64>,
    angular_acceleration: Vector3<f64>,
}

impl Truth {
    fn pose(&self) -> Se3 {
        Se3::new(self.rotation, self.position)
    }
}

/// Lower Cholesky factor of q·[[dt⁵/20, dt⁴/8, dt³/6], [dt⁴/8, dt³/3, dt²/2], [dt³/6, dt²/2, dt]],
/// the covariance of (position, velocity, acceleration) increments of a triple integrator driven
/// by white jerk of spectral density q over dt.
fn triple_integrator_factor(q: f64, dt: f64) -> Matrix3<f64> {
    let m = Matrix3::new(
        dt.powi(5) / 20.0,
        dt.powi(4) / 8.0,
        dt.powi(3) / 6.0,
        dt.powi(4) / 8.0,
        dt.powi(3) / 3.0,
        dt.powi(2) / 2.0,
        dt.powi(3) / 6.0,
        dt.powi(2) / 2.0,
        dt,
    ) * q;
    Cholesky::new(m).expect("SPD").l()
}

/// One step of the model plus a draw of its process noise, injected as the filter defines its
/// error state (additive p, v, a, ω, ω̇; R ← R·Exp(δθ)).
fn step(x: &Truth, dt: f64, process: &ProcessNoise, rng: &mut Rng) -> Truth {
    let dphi = x.angular_velocity * dt + x.angular_acceleration * (0.5 * dt * dt);
    let mut next = Truth {
        rotation: x.rotation * so3::exp(&dphi),
        position: x.position + x.velocity * dt + x.acceleration * (0.5 * dt * dt),
        velocity: x.velocity + x.acceleration * dt,
        acceleration: x.acceleration,
        angular_velocity: x.angular_velocity + x.angular_acceleration * dt,
        angular_acceleration: x.angular_acceleration,
    };
    let lt = triple_integrator_factor(process.jerk_psd, dt);
    let lr = triple_integrator_factor(process.angular_jerk_psd, dt);
    let mut dtheta = Vector3::zeros();
    for axis in 0..3 {
        let wt = lt * gauss3(rng);
        let wr = lr * gauss3(rng);
        next.position[axis] += wt[0];
        next.velocity[axis] += wt[1];
        next.acceleration[axis] += wt[2];
        dtheta[axis] = wr[0];
        next.angular_velocity[axis] += wr[1];
        next.angular_acceleration[axis] += wr[2];
    }
    next.rotation *= so3::exp(&dtheta);
    next
}

/// A different anisotropic, correlated (also translation–rotation) SPD Σ every call: D·A·Aᵀ·D
/// with A unit lower-triangular with N(0, 0.4²) entries and D = s·diag(σ), s ∈ [0.5, 2].
fn random_covariance(rng: &mut Rng) -> Cov6 {
    const SIGMA: [f64; 6] = [0.08, 0.04, 0.02, 0.002, 0.001, 0.003];
    let mut a = Matrix6::identity();
    for i in 0..6 {
        for j in 0..i {
            a[(i, j)] = 0.4 * gauss(rng);
        }
    }
    let scale = rng.random_range(0.5..2.0);
    let d = Matrix6::from_diagonal(&(Vector6::from(SIGMA) * scale));
    let sigma = d * a * a.transpose() * d;
    (sigma + sigma.transpose()) * 0.5
}

fn sample_tangent(sigma: &Cov6, rng: &mut Rng) -> Tangent {
    let l = Cholesky::new(*sigma).expect("SPD").l();
    l * Vector6::from_fn(|_, _| gauss(rng))
}

/// How the measured covariance is handed to the filter (the identity, or a deliberate misuse).
type CovarianceMap = fn(&Se3, &Cov6) -> Cov6;

fn as_is(_: &Se3, sigma: &Cov6) -> Cov6 {
    *sigma
}

/// The paper's wording ("map them to world frame using the SE(3) adjoint") applied to a
/// body-frame residual: Ad_T Σ Ad_Tᵀ about the world origin. Wrong by DESIGN §3.
fn world_origin_adjoint(pose: &Se3, sigma: &Cov6) -> Cov6 {
    body_to_world_origin(pose, sigma)
}

struct Scenario {
    runs: usize,
    frames: usize,
    origin: Vector3<f64>,
    /// The time step before frame k (k ≥ 1).
    dt: fn(usize, &mut Rng) -> f64,
    config: FilterConfig,
    covariance_map: CovarianceMap,
    seed: u64,
}

impl Scenario {
    fn new(seed: u64) -> Self {
        Self {
            runs: 100,
            frames: 80,
            origin: Vector3::zeros(),
            dt: |_, _| 0.1,
            config: FilterConfig {
                average_window: 1,
                ..FilterConfig::default()
            },
            covariance_map: as_is,
            seed,
        }
    }
}

/// One run: truth, measurements, filtered output.
struct Run {
    truth: Vec<Truth>,
    measurements: Vec<Measurement>,
    output: Vec<FilteredPose>,
}

fn simulate(s: &Scenario, run: usize) -> Run {
    let mut rng = Rng::seed_from_u64(s.seed.wrapping_mul(1_000_003) + run as u64);
    let init = &s.config.initial;
    // The truth's derivatives are drawn from the filter's own prior, so the filter is
    // consistent from frame 0 (the prior means are zero).
    let mut x = Truth {
        rotation: so3::exp(&Vector3::new(
            0.1 * gauss(&mut rng),
            0.1 * gauss(&mut rng),
            3.0 * gauss(&mut rng),
        )),
        position: s.origin + gauss3(&mut rng) * 10.0,
        velocity: gauss3(&mut rng) * init.velocity,
        acceleration: gauss3(&mut rng) * init.acceleration,
        angular_velocity: gauss3(&mut rng) * init.angular_velocity,
        angular_acceleration: gauss3(&mut rng) * init.angular_acceleration,
    };
    let mut time = 1.0e4;
    let mut truth = Vec::with_capacity(s.frames);
    let mut measurements = Vec::with_capacity(s.frames);
    for k in 0..s.frames {
        if k > 0 {
            let dt = (s.dt)(k, &mut rng);
            time += dt;
            x = step(&x, dt, &s.config.process, &mut rng);
        }
        let sigma = random_covariance(&mut rng);
        let noise = Se3::exp(&sample_tangent(&sigma, &mut rng));
        let pose = match (s.config.measurement, truth.last(), measurements.last()) {
            // An odometry: the previous measured pose times the true increment times its
            // error, n ~ N(0, Σ_k) in frame k (the per-registration error).
            (MeasurementKind::Increment, Some(previous), Some(m)) => {
                let m: &Measurement = m;
                let previous: &Truth = previous;
                m.pose * (previous.pose().inverse() * x.pose()) * noise
            }
            _ => x.pose() * noise,
        };
        truth.push(x);
        measurements.push(Measurement {
            time,
            pose,
            covariance: (s.covariance_map)(&pose, &sigma),
            outlier_probability: None,
            wheel_speed: None,
        });
    }
    let output = filter(&measurements, &NoiseModel::PerFrame, &s.config).expect("filter");
    Run {
        truth,
        measurements,
        output,
    }
}

/// eᵀC⁻¹e of e = Log(T̂⁻¹·T_true) against the output covariance C.
fn nees(estimate: &FilteredPose, truth: &Se3) -> f64 {
    let e = (estimate.pose.inverse() * *truth).log();
    let c = check_spd(&estimate.covariance).expect("output covariance is SPD");
    e.dot(&c.solve(&e))
}

struct NeesStats {
    /// Mean over runs and frames.
    mean: f64,
    /// Fraction of frames whose mean over runs is inside the 95% bounds.
    inside: f64,
    /// Mean NIS over runs and frames ≥ 1 (χ²₆ ⇒ 6).
    nis: f64,
    bounds: (f64, f64),
}

fn nees_stats(s: &Scenario) -> NeesStats {
    let mut per_frame = vec![0.0; s.frames];
    let mut nis = 0.0;
    for run in 0..s.runs {
        let r = simulate(s, run);
        for (k, (out, truth)) in r.output.iter().zip(&r.truth).enumerate() {
            per_frame[k] += nees(out, &truth.pose()) / s.runs as f64;
            if k > 0 {
                nis += out.nis / ((s.frames - 1) * s.runs) as f64;
            }
        }
    }
    let bounds = nees_bounds(s.runs, 6);
    let inside = per_frame
        .iter()
        .filter(|&&v| v >= bounds.0 && v <= bounds.1)
        .count() as f64
        / s.frames as f64;
    NeesStats {
        mean: per_frame.iter().sum::<f64>() / s.frames as f64,
        inside,
        nis,
        bounds,
    }
}

/// The mean NEES inside its 95% bounds and at least `min_inside` of the frames' run-means too.
fn assert_consistent(name: &str, s: &Scenario, min_inside: f64) -> NeesStats {
    let st = nees_stats(s);
    eprintln!(
        "{name}: mean NEES {:.3} (95% bounds [{:.3}, {:.3}]), {:.0}% of frames inside, mean NIS {:.3}",
        st.mean,
        st.bounds.0,
        st.bounds.1,
        100.0 * st.inside,
        st.nis
    );
    assert!(
        st.mean >= st.bounds.0 && st.mean <= st.bounds.1,
        "{name}: mean NEES {} outside {:?}",
        st.mean,
        st.bounds
    );
    assert!(
        st.inside >= min_inside,
        "{name}: only {:.0}% of frames inside",
        100.0 * st.inside
    );
    st
}

fn assert_consistent_with_nis(name: &str, s: &Scenario) {
    let st = assert_consistent(name, s, 0.85);
    assert!((st.nis - 6.0).abs() < 0.3, "{name}: mean NIS {}", st.nis);
}

// ---------------------------------------------------------------------------------------------
// Consistency

/// Window 1: the 5-frame average replaces each frame's own Σ_k by the mean of its neighbours',
/// which with a Σ_k that changes every frame is deliberately not the true noise, so exact
/// consistency can only be asked of window 1.
#[test]
fn nees_is_consistent_near_the_origin() {
    assert_consistent_with_nis("origin", &Scenario::new(1));
}

#[test]
fn nees_is_consistent_1km_from_the_origin() {
    let s = Scenario {
        origin: Vector3::new(1000.0, -300.0, 50.0),
        ..Scenario::new(2)
    };
    assert_consistent_with_nis("1 km", &s);
}

/// The same 1 km scenario with each Σ handed over as Ad_T Σ Ad_Tᵀ (the world-origin adjoint):
/// the lever arm [t]×Σ_φφ[t]×ᵀ (‖t‖·σ_φ ≈ 1000 m × 2 mrad = 2 m) and the cross terms [t]×RΣ_φφ,
/// read as body-frame ρ–φ correlations, make the filter weight the measurements wrongly and
/// become badly overconfident: measured mean NEES ≈ 3.6e4 against [5.34, 6.70].
#[test]
fn a_world_origin_adjoint_breaks_consistency_far_from_the_origin() {
    let s = Scenario {
        origin: Vector3::new(1000.0, -300.0, 50.0),
        covariance_map: world_origin_adjoint,
        ..Scenario::new(2)
    };
    let st = nees_stats(&s);
    eprintln!(
        "1 km with world-origin adjoint: mean NEES {:.3} (bounds [{:.3}, {:.3}])",
        st.mean, st.bounds.0, st.bounds.1
    );
    assert!(st.mean < st.bounds.0 || st.mean > st.bounds.1);
}

/// Steps alternating 0.05 s / 0.3 s.
#[test]
fn nees_is_consistent_with_alternating_steps() {
    let s = Scenario {
        dt: |k, _| if k % 2 == 0 { 0.05 } else { 0.3 },
        ..Scenario::new(3)
    };
    assert_consistent_with_nis("alternating 0.05/0.3 s", &s);
}

/// Steps uniform in [0.05, 2] s (40 frames, ≈ 40 s), with the process noise and prior of a
/// slower platform. With the defaults the truth is unphysical here: its turn rate random-walks
/// as σ_ω(t) = √(q_α t³/3) ≈ 15 rad/s at 40 s, so over a 2 s gap the predicted rotation σ nears
/// π and Log wraps (measured mean NEES ≈ 500; no EKF can be consistent when the rotation
/// aliases). 2 s steps with the defaults over 10 frames stay consistent (NEES 5.98).
#[test]
fn nees_is_consistent_with_random_steps_up_to_2s() {
    let mut s = Scenario {
        frames: 40,
        dt: |_, rng| rng.random_range(0.05..2.0),
        ..Scenario::new(4)
    };
    s.config.process = ProcessNoise {
        jerk_psd: 0.2,
        angular_jerk_psd: 0.005,
    };
    s.config.initial = InitialUncertainty {
        velocity: 5.0,
        acceleration: 0.5,
        angular_velocity: 0.1,
        angular_acceleration: 0.05,
    };
    assert_consistent_with_nis("random 0.05–2 s", &s);
}

/// Steps of 2 s with the default process noise and prior (10 frames): the prior rotation σ per
/// axis reaches 0.7–1.8 rad and the truth spins at 10–30 rad/s, yet the posterior stays
/// consistent. The NIS is not χ²₆ here (mean ≈ 8.5, heavy tail): with a rotation prior that
/// wide, Log(R̂ᵀR_icp) often wraps at π. With the SE(3) log residual and H = [R̂ᵀ, I] instead of
/// the R³×SO(3) chart this scenario diverges (mean NEES ≈ 5e13), see `filter::ekf`.
#[test]
fn nees_is_consistent_with_2s_steps_and_default_noise() {
    let s = Scenario {
        frames: 10,
        dt: |_, _| 2.0,
        ..Scenario::new(6)
    };
    // Only 10 frames: one frame outside is 10%.
    assert_consistent("2 s steps, defaults", &s, 0.7);
}

/// An odometry fused increment by increment (stochastic cloning): each pose is the previous one
/// times the true motion times its own error, so the absolute error is a random walk; the
/// filter's pose covariance must grow with it and stay consistent, and its NIS (of the
/// increments) must be χ²₆. Steps are sensor-rate (0.1 s, or 0.05–0.2 s): with steps up to 0.5 s
/// the mean NEES was 6.59 with only 65 % of frames inside their bounds — the small-Δφ form of the
/// rotation chain's Q (src/filter/motion.rs) compounds when no absolute pose resets it.
#[test]
fn nees_is_consistent_fusing_odometry_increments() {
    let mut s = Scenario::new(21);
    s.config.measurement = MeasurementKind::Increment;
    assert_consistent_with_nis("increments", &s);
    let mut far = Scenario::new(22);
    far.config.measurement = MeasurementKind::Increment;
    far.origin = Vector3::new(1000.0, -300.0, 50.0);
    far.dt = |_, rng| rng.random_range(0.05..0.2);
    assert_consistent_with_nis("increments, 1 km, irregular steps", &far);
}

/// The odometry of a tunnel: for frames 20–39 its registrations lose the along-axis motion
/// (1 m a frame at 10 m/s), so from frame 40 on every odometry pose is 20 m behind. Fused as
/// increments with a Σ that says so (σ_x = 1 km on those frames), the filter bridges the
/// tunnel on its motion model and ends within 0.5 m; fused as absolute poses with the same Σ it
/// follows the odometry once the Σ is normal again, and as increments with a Σ that does not
/// say so it loses the 20 m too.
#[test]
fn increments_with_honest_covariance_bridge_an_odometry_that_loses_motion() {
    let rotation = so3::exp(&Vector3::new(0.0, 0.0, 0.5));
    let velocity = rotation * Vector3::new(10.0, 0.0, 0.0);
    let truth = |t: f64| Se3::new(rotation, Vector3::new(500.0, 0.0, 0.0) + velocity * t);
    let normal = Cov6::from_diagonal(&Vector6::new(4e-4, 4e-4, 4e-4, 1e-6, 1e-6, 1e-6));
    let mut sliding = normal;
    sliding[(0, 0)] = 1e6;
    let mut rng = Rng::seed_from_u64(8);
    let mut poses = vec![truth(0.0)];
    for k in 1..60 {
        let mut step = truth((k - 1) as f64 * 0.1).inverse() * truth(k as f64 * 0.1);
        if (20..40).contains(&k) {
            step.translation.x = 0.0;
        }
        let n = sample_tangent(&normal, &mut rng);
        poses.push(poses[k - 1] * step * Se3::exp(&n));
    }
    let run = |kind: MeasurementKind, sigma_in_tunnel: &Cov6| {
        let measurements: Vec<Measurement> = poses
            .iter()
            .enumerate()
            .map(|(k, pose)| Measurement {
                time: k as f64 * 0.1,
                pose: *pose,
                covariance: if (20..40).contains(&k) {
                    *sigma_in_tunnel
                } else {
                    normal
                },
                outlier_probability: None,
                wheel_speed: None,
            })
            .collect();
        let config = FilterConfig {
            average_window: 1,
            measurement: kind,
            ..FilterConfig::default()
        };
        let out = filter(&measurements, &NoiseModel::PerFrame, &config).unwrap();
        let last = out.last().unwrap();
        (truth(last.time).inverse() * last.pose).translation.norm()
    };
    let odometry = (truth(5.9).inverse() * poses[59]).translation.norm();
    let honest = run(MeasurementKind::Increment, &sliding);
    let as_poses = run(MeasurementKind::Pose, &sliding);
    let dishonest = run(MeasurementKind::Increment, &normal);
    eprintln!(
        "final error: odometry {odometry:.2} m, increments {honest:.3} m, poses {as_poses:.2} m, \
         increments with a normal Σ {dishonest:.2} m"
    );
    assert!(odometry > 19.0);
    assert!(honest < 0.5, "{honest}");
    assert!(as_poses > 15.0, "{as_poses}");
    assert!(dishonest > 15.0, "{dishonest}");
}

/// What the wheel speed is for: in a tunnel where the odometry's registrations lose the
/// along-axis motion (frames 20–89) the vehicle brakes from 10 m/s to a stop (2 m/s², frames
/// 20–70) and waits. The motion model
/// cannot bridge a speed change, the odometer can: with a per-frame Σ that says where LiDAR is
/// blind (σ_x = 1 km in the tunnel) and the wheel speed (0.5 % scale error, 0.05 m/s noise) the
/// filter ends within 0.5 m; without the wheel speed it overshoots by metres, and with a Σ that
/// does not say so (the normal Σ on every frame) the zero increments pull against the odometer
/// and it loses metres too.
#[test]
fn wheel_speed_bridges_a_tunnel_where_the_vehicle_brakes() {
    const N: usize = 100;
    let rotation = so3::exp(&Vector3::new(0.0, 0.0, -0.7));
    let speed = |k: usize| match k {
        0..20 => 10.0,
        20..70 => 10.0 - 2.0 * 0.1 * (k - 20) as f64,
        _ => 0.0,
    };
    // Distance along the route at frame k (the speed changes at the frame times).
    let mut distance = vec![0.0];
    for k in 1..N {
        distance.push(distance[k - 1] + 0.05 * (speed(k - 1) + speed(k)));
    }
    let truth = |k: usize| {
        Se3::new(
            rotation,
            Vector3::new(-200.0, 40.0, 0.0) + rotation * Vector3::x() * distance[k],
        )
    };
    let normal = Cov6::from_diagonal(&Vector6::new(4e-4, 4e-4, 4e-4, 1e-6, 1e-6, 1e-6));
    let mut blind = normal;
    blind[(0, 0)] = 1e6;
    let tunnel = |k: usize| (20..90).contains(&k);
    let mut rng = Rng::seed_from_u64(9);
    let mut poses = vec![truth(0)];
    let mut speeds = vec![speed(0) * 1.005 + 0.05 * gauss(&mut rng)];
    for k in 1..N {
        let mut step = truth(k - 1).inverse() * truth(k);
        if tunnel(k) {
            step.translation.x = 0.0;
        }
        let n = sample_tangent(&normal, &mut rng);
        poses.push(poses[k - 1] * step * Se3::exp(&n));
        speeds.push(speed(k) * 1.005 + 0.05 * gauss(&mut rng));
    }
    let run = |wheel: bool, honest: bool| {
        let measurements: Vec<Measurement> = (0..N)
            .map(|k| Measurement {
                time: k as f64 * 0.1,
                pose: poses[k],
                covariance: if honest && tunnel(k) { blind } else { normal },
                outlier_probability: None,
                wheel_speed: wheel.then_some(speeds[k]),
            })
            .collect();
        let config = FilterConfig {
            average_window: 1,
            measurement: MeasurementKind::Increment,
            ..FilterConfig::default()
        };
        let out = filter(&measurements, &NoiseModel::PerFrame, &config).unwrap();
        (truth(N - 1).inverse() * out[N - 1].pose)
            .translation
            .norm()
    };
    let odometry = (truth(N - 1).inverse() * poses[N - 1]).translation.norm();
    let (with_wheel, without, dishonest) = (run(true, true), run(false, true), run(true, false));
    eprintln!(
        "final error: odometry {odometry:.2} m, honest Σ + wheel {with_wheel:.3} m, honest Σ \
         alone {without:.2} m, normal Σ + wheel {dishonest:.2} m"
    );
    assert!(odometry > 15.0, "{odometry}");
    assert!(with_wheel < 0.5, "{with_wheel}");
    assert!(without > 3.0, "{without}");
    assert!(dishonest > 3.0, "{dishonest}");
}

/// Filtering helps: the output is closer to the truth than the raw ICP poses.
#[test]
fn filtered_poses_are_more_accurate_than_the_measurements() {
    let s = Scenario::new(5);
    let (mut raw, mut filtered) = (0.0, 0.0);
    for run in 0..20 {
        let r = simulate(&s, run);
        for k in 10..s.frames {
            let t = r.truth[k].pose();
            raw += (r.measurements[k].pose.inverse() * t)
                .translation
                .norm_squared();
            filtered += (r.output[k].pose.inverse() * t).translation.norm_squared();
        }
    }
    eprintln!("translation MSE: raw {raw:.3}, filtered {filtered:.3}");
    assert!(filtered < 0.8 * raw);
}

// ---------------------------------------------------------------------------------------------
// Anisotropic noise

/// One update with a Σ whose body-x variance is 1e8 m²: no correction along the measured sensor
/// x axis, the full offset along y and z. The sensor is yawed by 90° (body x = world y), 1 km
/// from the origin, and the ICP rotation differs from the prior by 0.05 rad, so the test also
/// pins which axes Σ is read in.
#[test]
fn huge_variance_along_body_x_leaves_x_to_the_motion_model() {
    let prior_pose = Se3::new(
        so3::exp(&Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2)),
        Vector3::new(1000.0, 200.0, 5.0),
    );
    let start = Cov6::from_diagonal(&Vector6::new(0.01, 0.01, 0.01, 1e-4, 1e-4, 1e-4));
    let mut ekf = Ekf::new(
        &prior_pose,
        &start,
        &InitialUncertainty::default(),
        ProcessNoise::default(),
    );
    ekf.predict(0.1).unwrap();
    let prior = ekf.pose();
    let icp = prior * Se3::exp(&Tangent::new(2.0, 1.0, 0.5, 0.01, -0.02, 0.05));
    let sigma = Cov6::from_diagonal(&Vector6::new(1e8, 1e-4, 1e-4, 1e-6, 1e-6, 1e-6));
    ekf.update(&icp, &sigma, None).unwrap();
    let post = ekf.pose();
    // World-frame correction, read along the ICP sensor's axes.
    let correction = icp.rotation.inverse() * (post.translation - prior.translation);
    let offset = icp.rotation.inverse() * (icp.translation - prior.translation);
    eprintln!("offset {offset:?}, correction {correction:?}");
    assert!(correction.x.abs() < 1e-3, "x corrected by {}", correction.x);
    for i in 1..3 {
        assert!(
            (correction[i] - offset[i]).abs() < 0.02 * offset[i].abs(),
            "axis {i}: {} of {}",
            correction[i],
            offset[i]
        );
    }
    // The posterior x variance stays the prior's (≈ σ_v²dt² = 4 m², not 1e-4).
    assert!(ekf.pose_covariance()[(0, 0)] > 1.0);
}

/// Along a trajectory: for 20 frames the ICP slides 5 m along body x (a tunnel) and says so
/// through its Σ (σ_x = 1 km). The slide then has no effect at all (the output equals that of the
/// same data without it, to < 1 mm) and y/z still follow the measurements; with the normal Σ the
/// same slide pulls the track by metres.
#[test]
fn a_sliding_icp_with_honest_covariance_does_not_pull_the_track() {
    let rotation = so3::exp(&Vector3::new(0.0, 0.0, 0.5));
    let velocity = rotation * Vector3::new(10.0, 0.0, 0.0);
    let truth = |t: f64| Se3::new(rotation, Vector3::new(500.0, 0.0, 0.0) + velocity * t);
    let normal = Cov6::from_diagonal(&Vector6::new(4e-4, 4e-4, 4e-4, 1e-6, 1e-6, 1e-6));
    let mut sliding = normal;
    sliding[(0, 0)] = 1e6;
    let run = |slide: f64, sigma_during_slide: &Cov6| {
        let mut rng = Rng::seed_from_u64(7);
        let measurements: Vec<Measurement> = (0..60)
            .map(|k| {
                let t = k as f64 * 0.1;
                let during = (20..40).contains(&k);
                let n = sample_tangent(&normal, &mut rng);
                // The slide is along the ICP sensor's own x axis.
                let slid =
                    Se3::from_translation(Vector3::new(if during { slide } else { 0.0 }, 0.0, 0.0));
                Measurement {
                    time: t,
                    pose: truth(t) * Se3::exp(&n) * slid,
                    covariance: if during { *sigma_during_slide } else { normal },
                    outlier_probability: None,
                    wheel_speed: None,
                }
            })
            .collect();
        let config = FilterConfig {
            average_window: 1,
            ..FilterConfig::default()
        };
        filter(&measurements, &NoiseModel::PerFrame, &config).unwrap()
    };
    let honest = run(5.0, &sliding);
    let no_slide = run(0.0, &sliding);
    let dishonest = run(5.0, &normal);
    let mut worst_pull = 0.0_f64;
    for k in 20..40 {
        let (a, b) = (&honest[k], &no_slide[k]);
        let diff = (b.pose.inverse() * a.pose).translation;
        assert!(
            diff.amax() < 1e-3,
            "frame {k}: slide moved the output by {diff:?}"
        );
        let e = (truth(a.time).inverse() * a.pose).translation;
        assert!(e.y.abs() < 0.1 && e.z.abs() < 0.1, "frame {k}: {e:?}");
        if k >= 25 {
            // x now rests on the motion model alone.
            assert!(
                a.covariance[(0, 0)] > 10.0 * a.covariance[(1, 1)],
                "frame {k}"
            );
        }
        let pull = (truth(a.time).inverse() * dishonest[k].pose).translation.x;
        worst_pull = worst_pull.max(pull);
    }
    assert!(worst_pull > 3.0, "dishonest Σ: pull {worst_pull}");
}

// ---------------------------------------------------------------------------------------------
// Moving average

/// Σ_{j→k} = B Σ_j Bᵀ with B = blockdiag(R_kᵀR_j, R_kᵀR_j), averaged over the last N, by hand.
#[test]
fn moving_average_rotates_each_covariance_into_the_current_frame() {
    let mut rng = Rng::seed_from_u64(11);
    let rotations: Vec<Rotation3<f64>> = (0..7).map(|_| so3::exp(&gauss3(&mut rng))).collect();
    let covariances: Vec<Cov6> = (0..7).map(|_| random_covariance(&mut rng)).collect();
    let mut average = MovingAverage::new(3.try_into().unwrap());
    for k in 0..7 {
        let got = average.push(&rotations[k], &covariances[k]);
        let first = k.saturating_sub(2);
        let mut want = Cov6::zeros();
        for j in first..=k {
            let r_rel = rotations[k].inverse() * rotations[j];
            want += transform(&covariances[j], &rotation_blockdiag(r_rel.matrix()));
        }
        want /= (k - first + 1) as f64;
        assert!((got - want).amax() < 1e-12 * want.amax(), "frame {k}");
        if k == 0 {
            assert!((got - covariances[0]).amax() < 1e-15);
        }
    }
    // The transport matters: with the wrong rotation (R_jᵀR_k) the result differs.
    let r_wrong = rotations[5].inverse() * rotations[6];
    let plain = transform(&covariances[5], &rotation_blockdiag(r_wrong.matrix()));
    let right = transform(
        &covariances[5],
        &rotation_blockdiag((rotations[6].inverse() * rotations[5]).matrix()),
    );
    assert!((plain - right).amax() > 1e-3 * right.amax());
}

/// `filter` with the 5-frame average = the EKF fed by hand with averages of the ICP rotations.
#[test]
fn filter_averages_with_the_icp_rotations() {
    let s = Scenario {
        config: FilterConfig::default(),
        ..Scenario::new(12)
    };
    let r = simulate(&s, 0);
    let c = &s.config;
    let mut average = MovingAverage::new(5.try_into().unwrap());
    let m = &r.measurements;
    let mut ekf = Ekf::new(
        &m[0].pose,
        &average.push(&m[0].pose.rotation, &m[0].covariance),
        &c.initial,
        c.process,
    );
    for k in 1..m.len() {
        ekf.predict(m[k].time - m[k - 1].time).unwrap();
        let first = k.saturating_sub(4);
        let mut noise = Cov6::zeros();
        for j in first..=k {
            let r_rel = m[k].pose.rotation.inverse() * m[j].pose.rotation;
            noise += transform(&m[j].covariance, &rotation_blockdiag(r_rel.matrix()));
        }
        noise /= (k - first + 1) as f64;
        ekf.update(&m[k].pose, &noise, None).unwrap();
        let e = (ekf.pose().inverse() * r.output[k].pose).log();
        assert!(e.amax() < 1e-9, "frame {k}: {e:?}");
    }
}

// ---------------------------------------------------------------------------------------------
// Fixed baseline, gating

#[test]
fn mean_covariance_is_the_arithmetic_mean() {
    let mut rng = Rng::seed_from_u64(13);
    let covs: Vec<Cov6> = (0..4).map(|_| random_covariance(&mut rng)).collect();
    let want = (covs[0] + covs[1] + covs[2] + covs[3]) / 4.0;
    assert!((mean_covariance(&covs) - want).amax() < 1e-15);
    assert_eq!(mean_covariance(&[]), Cov6::zeros());
}

/// Both modes on the same input; per-frame Σ (which is right here) beats the fixed mean when
/// the noise level changes a lot along the sequence.
#[test]
fn per_frame_beats_fixed_when_the_noise_varies() {
    let mut rng = Rng::seed_from_u64(14);
    let process = ProcessNoise::default();
    let (mut se_per_frame, mut se_fixed) = (0.0, 0.0);
    for run in 0..20 {
        let mut x = Truth {
            rotation: so3::exp(&Vector3::new(0.0, 0.0, run as f64)),
            position: Vector3::zeros(),
            velocity: Vector3::new(10.0, 0.0, 0.0),
            acceleration: Vector3::zeros(),
            angular_velocity: Vector3::zeros(),
            angular_acceleration: Vector3::zeros(),
        };
        let mut truth = Vec::new();
        let mut measurements = Vec::new();
        for k in 0..100 {
            if k > 0 {
                x = step(&x, 0.1, &process, &mut rng);
            }
            // Every 4th frame is 30× noisier (a degenerate scan).
            let scale = if k % 4 == 3 { 30.0 } else { 1.0 };
            let sigma = random_covariance(&mut rng) * (scale * scale);
            let pose = x.pose() * Se3::exp(&sample_tangent(&sigma, &mut rng));
            truth.push(x.pose());
            measurements.push(Measurement {
                time: k as f64 * 0.1,
                pose,
                covariance: sigma,
                outlier_probability: None,
                wheel_speed: None,
            });
        }
        let config = FilterConfig {
            average_window: 1,
            ..FilterConfig::default()
        };
        let per_frame = filter(&measurements, &NoiseModel::PerFrame, &config).unwrap();
        let fixed = filter(
            &measurements,
            &NoiseModel::fixed_mean(&measurements),
            &config,
        )
        .unwrap();
        for k in 10..100 {
            let err = |o: &FilteredPose| (o.pose.inverse() * truth[k]).translation.norm_squared();
            se_per_frame += err(&per_frame[k]);
            se_fixed += err(&fixed[k]);
        }
    }
    eprintln!("translation SSE: per-frame {se_per_frame:.3}, fixed {se_fixed:.3}");
    assert!(se_per_frame < 0.7 * se_fixed);
}

/// A fixed covariance is used as given; the per-frame ones are then not read (not even checked).
#[test]
fn fixed_mode_ignores_per_frame_covariances() {
    let mut r = simulate(&Scenario::new(15), 0);
    let sigma = mean_covariance(
        &r.measurements
            .iter()
            .map(|m| m.covariance)
            .collect::<Vec<_>>(),
    );
    let config = FilterConfig::default();
    let a = filter(&r.measurements, &NoiseModel::Fixed(sigma), &config).unwrap();
    for m in &mut r.measurements {
        m.covariance = Cov6::from_element(f64::NAN);
    }
    let b = filter(&r.measurements, &NoiseModel::Fixed(sigma), &config).unwrap();
    assert_eq!(a, b);
}

/// A 3 m jump: gated (and flagged) with the gate on, applied without it (the default).
#[test]
fn nis_gate_rejects_an_outlier_only_when_enabled() {
    let mut r = simulate(&Scenario::new(16), 0);
    let k = 40;
    r.measurements[k].pose =
        r.measurements[k].pose * Se3::from_translation(Vector3::new(3.0, 0.0, 0.0));
    // Window 1: with the 5-frame average the noise of this scenario (Σ_k scale 0.5–2 from frame
    // to frame) is misstated, and the NIS is then not χ²₆.
    let mut config = FilterConfig {
        average_window: 1,
        ..FilterConfig::default()
    };
    let open = filter(&r.measurements, &NoiseModel::PerFrame, &config).unwrap();
    assert!(open.iter().all(|o| !o.gated));
    assert!(open[k].nis > 1000.0, "nis {}", open[k].nis);
    config.gate_chi2 = Some(CHI2_6_P999);
    let gated = filter(&r.measurements, &NoiseModel::PerFrame, &config).unwrap();
    let flagged: Vec<usize> = (0..gated.len()).filter(|&i| gated[i].gated).collect();
    assert_eq!(flagged, vec![k]);
    assert_eq!(gated[k].nis, open[k].nis);
    let pulled = |o: &FilteredPose| (o.pose.inverse() * r.truth[k].pose()).translation.norm();
    assert!(pulled(&open[k]) > 0.5 && pulled(&gated[k]) < 0.3);
}

/// p-gating: a 3 m jump that the model calls an outlier (p = 0.9) is not applied with the
/// outlier gate at 0.5, whatever its NIS (the NIS gate off here), while p = 0.2 elsewhere changes
/// nothing; without the outlier gate p is ignored.
#[test]
fn outlier_gate_skips_frames_the_model_calls_outliers() {
    let mut r = simulate(&Scenario::new(16), 0);
    let k = 40;
    r.measurements[k].pose =
        r.measurements[k].pose * Se3::from_translation(Vector3::new(3.0, 0.0, 0.0));
    for (i, m) in r.measurements.iter_mut().enumerate() {
        m.outlier_probability = Some(if i == k { 0.9 } else { 0.2 });
    }
    let mut config = FilterConfig {
        average_window: 1,
        ..FilterConfig::default()
    };
    let open = filter(&r.measurements, &NoiseModel::PerFrame, &config).unwrap();
    assert!(open.iter().all(|o| !o.gated && !o.outlier_gated));
    config.outlier_gate = Some(0.5);
    let gated = filter(&r.measurements, &NoiseModel::PerFrame, &config).unwrap();
    let flagged: Vec<usize> = (0..gated.len()).filter(|&i| gated[i].gated).collect();
    assert_eq!(flagged, vec![k]);
    assert!(gated[k].outlier_gated);
    assert_eq!(gated[k].nis, open[k].nis, "the NIS is still reported");
    let pulled = |o: &FilteredPose| (o.pose.inverse() * r.truth[k].pose()).translation.norm();
    assert!(pulled(&open[k]) > 0.5 && pulled(&gated[k]) < 0.3);
    // Before the outlier both runs are the same filter.
    assert_eq!(open[..k], gated[..k]);
    for bad in [0.0, 1.5, f64::NAN] {
        config.outlier_gate = Some(bad);
        let e = filter(&r.measurements, &NoiseModel::PerFrame, &config).unwrap_err();
        assert!(e.to_string().contains("outlier_gate"), "{e}");
    }
}

// ---------------------------------------------------------------------------------------------
// Input validation

fn valid() -> Vec<Measurement> {
    simulate(
        &Scenario {
            frames: 20,
            ..Scenario::new(17)
        },
        0,
    )
    .measurements
}

fn run(measurements: &[Measurement]) -> FilterError {
    filter(
        measurements,
        &NoiseModel::PerFrame,
        &FilterConfig::default(),
    )
    .unwrap_err()
}

#[test]
fn too_few_poses_are_rejected() {
    let m = valid();
    assert_eq!(run(&[]), FilterError::TooFewMeasurements { count: 0 });
    let e = run(&m[..1]);
    assert_eq!(e, FilterError::TooFewMeasurements { count: 1 });
    assert_eq!(
        e.to_string(),
        "at least 2 poses are needed to filter, got 1"
    );
    assert!(filter(&m[..2], &NoiseModel::PerFrame, &FilterConfig::default()).is_ok());
}

#[test]
fn parallel_arrays_of_different_lengths_are_rejected() {
    let m = valid();
    let times: Vec<f64> = m.iter().map(|m| m.time).collect();
    let poses: Vec<Se3> = m.iter().map(|m| m.pose).collect();
    let covs: Vec<Cov6> = m.iter().map(|m| m.covariance).collect();
    assert_eq!(Measurement::zip(&times, &poses, &covs).unwrap(), m);
    let e = Measurement::zip(&times, &poses[..19], &covs).unwrap_err();
    assert_eq!(
        e.to_string(),
        "input lengths differ: 20 timestamps, 19 poses, 20 covariances"
    );
    assert!(Measurement::zip(&times, &poses, &covs[..3]).is_err());
}

#[test]
fn bad_wheel_speeds_and_wheel_noise_are_rejected() {
    for bad in [f64::NAN, f64::INFINITY, 100.5, -250.0] {
        let mut m = valid();
        m[4].wheel_speed = Some(bad);
        let e = run(&m);
        assert!(
            matches!(e, FilterError::InvalidWheelSpeed { index: 4, .. }),
            "{bad}: {e:?}"
        );
        assert!(e.to_string().contains("m/s"), "{e}");
    }
    let mut m = valid();
    m[4].wheel_speed = Some(-3.0);
    assert!(filter(&m, &NoiseModel::PerFrame, &FilterConfig::default()).is_ok());
    for (forward, lateral, field) in [
        (0.0, 0.1, "wheel.forward"),
        (0.1, f64::NAN, "wheel.lateral"),
    ] {
        let config = FilterConfig {
            wheel: WheelSpeedNoise { forward, lateral },
            ..FilterConfig::default()
        };
        let e = filter(&valid(), &NoiseModel::PerFrame, &config).unwrap_err();
        assert!(
            matches!(e, FilterError::InvalidConfig { field: f, .. } if f == field),
            "{e:?}"
        );
    }
}

#[test]
fn bad_timestamps_are_rejected_with_their_index() {
    let mut m = valid();
    m[7].time = f64::NAN;
    assert!(matches!(
        run(&m),
        FilterError::NonFiniteTime { index: 7, .. }
    ));
    let mut m = valid();
    m[5].time = f64::INFINITY;
    assert!(matches!(
        run(&m),
        FilterError::NonFiniteTime { index: 5, .. }
    ));
    let mut m = valid();
    m[9].time = m[8].time;
    let e = run(&m);
    assert!(matches!(
        e,
        FilterError::NonIncreasingTime {
            index: 9,
            previous_index: 8,
            ..
        }
    ));
    assert!(e.to_string().starts_with("timestamp 9 ("), "{e}");
    let mut m = valid();
    m[3].time = m[2].time - 1.0;
    assert!(matches!(
        run(&m),
        FilterError::NonIncreasingTime { index: 3, .. }
    ));
}

#[test]
fn bad_poses_are_rejected_with_their_index() {
    let mut m = valid();
    m[4].pose.translation.y = f64::NAN;
    let e = run(&m);
    assert_eq!(
        e,
        FilterError::InvalidPose {
            index: 4,
            source: Se3Error::NonFinite
        }
    );
    assert_eq!(
        e.to_string(),
        "pose 4 is invalid: transform contains a non-finite value"
    );
    let mut m = valid();
    m[6].pose.rotation = Rotation3::from_matrix_unchecked(Matrix3::identity() * 1.1);
    assert!(matches!(
        run(&m),
        FilterError::InvalidPose {
            index: 6,
            source: Se3Error::NotARotation { .. }
        }
    ));
    let mut m = valid();
    m[2].pose.rotation = Rotation3::from_matrix_unchecked(-Matrix3::identity());
    assert!(matches!(run(&m), FilterError::InvalidPose { index: 2, .. }));
    // Finite but absurd: 20 000 km from the origin.
    let mut m = valid();
    m[5].pose.translation.x = 2e7;
    let e = run(&m);
    assert!(
        matches!(e, FilterError::PoseOutOfRange { index: 5, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("≤ 1e7 m"), "{e}");
}

#[test]
fn bad_covariances_are_rejected_with_their_index() {
    let mut m = valid();
    m[17].covariance[(2, 2)] = -1.0;
    let e = run(&m);
    assert_eq!(
        e,
        FilterError::InvalidCovariance {
            index: 17,
            source: CovarianceError::NotPositiveDefinite
        }
    );
    assert_eq!(
        e.to_string(),
        "covariance 17 is invalid: covariance is not positive definite (Cholesky failed)"
    );
    let mut m = valid();
    m[3].covariance[(0, 1)] += 1e-3;
    assert!(matches!(
        run(&m),
        FilterError::InvalidCovariance {
            index: 3,
            source: CovarianceError::NotSymmetric { .. }
        }
    ));
    let mut m = valid();
    m[0].covariance[(5, 5)] = f64::INFINITY;
    assert_eq!(
        run(&m),
        FilterError::InvalidCovariance {
            index: 0,
            source: CovarianceError::NonFinite
        }
    );
    let mut m = valid();
    m[9].covariance[(0, 0)] = 1e13;
    let e = run(&m);
    assert!(
        matches!(e, FilterError::CovarianceOutOfRange { index: 9, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("≤ 1e12"), "{e}");
    let mut m = valid();
    m[1].covariance = Cov6::zeros();
    assert!(matches!(
        run(&m),
        FilterError::InvalidCovariance { index: 1, .. }
    ));
}

#[test]
fn a_bad_fixed_covariance_is_rejected() {
    let m = valid();
    let config = FilterConfig::default();
    for (sigma, want) in [
        (Cov6::zeros(), CovarianceError::NotPositiveDefinite),
        (-Cov6::identity(), CovarianceError::NotPositiveDefinite),
        (Cov6::from_element(f64::NAN), CovarianceError::NonFinite),
    ] {
        let e = filter(&m, &NoiseModel::Fixed(sigma), &config).unwrap_err();
        assert_eq!(e, FilterError::InvalidFixedCovariance { source: want });
    }
    let e = filter(&m, &NoiseModel::fixed_mean(&[]), &config).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("the fixed covariance is invalid: ")
    );
}

#[test]
fn a_bad_config_is_rejected() {
    let m = valid();
    let check = |config: FilterConfig, field: &str| {
        let e = filter(&m, &NoiseModel::PerFrame, &config).unwrap_err();
        match &e {
            FilterError::InvalidConfig { field: f, .. } => assert_eq!(*f, field, "{e}"),
            other => panic!("{other}"),
        }
        e.to_string()
    };
    let d = FilterConfig::default();
    let msg = check(
        FilterConfig {
            process: ProcessNoise {
                jerk_psd: -1.0,
                ..d.process
            },
            ..d
        },
        "process.jerk_psd",
    );
    assert_eq!(
        msg,
        "invalid filter config: process.jerk_psd = -1 (must be finite and ≥ 0)"
    );
    check(
        FilterConfig {
            process: ProcessNoise {
                angular_jerk_psd: f64::NAN,
                ..d.process
            },
            ..d
        },
        "process.angular_jerk_psd",
    );
    check(
        FilterConfig {
            average_window: 0,
            ..d
        },
        "average_window",
    );
    check(
        FilterConfig {
            gate_chi2: Some(0.0),
            ..d
        },
        "gate_chi2",
    );
    for (field, set) in [
        (
            "initial.velocity",
            (|i: &mut InitialUncertainty| i.velocity = 0.0) as fn(&mut InitialUncertainty),
        ),
        ("initial.acceleration", |i| i.acceleration = -1.0),
        ("initial.angular_velocity", |i| i.angular_velocity = -0.1),
        ("initial.angular_acceleration", |i| {
            i.angular_acceleration = f64::INFINITY
        }),
    ] {
        let mut c = d;
        set(&mut c.initial);
        check(c, field);
    }
    // Zero process noise is allowed (a rigid constant-acceleration model).
    let zero = FilterConfig {
        process: ProcessNoise {
            jerk_psd: 0.0,
            angular_jerk_psd: 0.0,
        },
        ..d
    };
    assert!(filter(&m, &NoiseModel::PerFrame, &zero).is_ok());
}

#[test]
fn ekf_rejects_a_non_positive_step() {
    let m = valid();
    let mut ekf = Ekf::new(
        &m[0].pose,
        &m[0].covariance,
        &InitialUncertainty::default(),
        ProcessNoise::default(),
    );
    for dt in [0.0, -0.1, f64::NAN] {
        assert!(matches!(
            ekf.predict(dt),
            Err(FilterError::InvalidTimeStep { .. })
        ));
    }
    assert!(ekf.predict(0.1).is_ok());
}
