//! A spinning multi-beam LiDAR: beams at fixed elevations, a full turn of azimuth steps, ranges
//! ray-cast against the scene with Gaussian range noise and random dropout.
//!
//! Each turn is a snapshot at one pose unless `motion_distortion` is on: then each azimuth step
//! is fired from the pose at its own time in the turn, uncompensated (raw KITTI-style scans; the
//! frame's pose is the turn's start, facing forward). Randomness comes
//! from one stream per (seed, beam), so a scan is the same for any thread count.
//!
//! `surface_roughness` (off by default) gives every surface a texture fixed in the world: a
//! height field h(p) of [`TEXTURE_WAVES`] plane waves (wavelengths 0.3–3 m, one fixed draw for
//! every world) raises the surface by h along its normal, so a ray meets it h / cos(incidence)
//! earlier (the cosine floored at [`MIN_TEXTURE_COS`]). Without it the simulated ground and walls
//! are exact planes whose rings of returns move with the sensor, and scan-to-map ICP is pulled
//! toward zero motion (README, "`scancov simulate`").

use nalgebra::{Point3, Vector3};
use parry3d::math::Vec3;
use parry3d::query::{Ray, RayCast};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::world::Scene;
use crate::cloud::PointCloud;
use crate::geometry::Se3;

/// Sensor model; `Default` is KITTI's Velodyne HDL-64E. Read from JSON with `--sensor FILE`
/// (missing fields keep these defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    /// Number of beams (rings). 64.
    pub beams: usize,
    /// Elevation of the top beam (deg). +2.0.
    pub fov_up_deg: f64,
    /// Elevation of the bottom beam (deg). −24.8.
    pub fov_down_deg: f64,
    /// Azimuth steps per turn. 2000.
    pub azimuth_steps: usize,
    /// Turns per second (Hz). 10.
    pub rate_hz: f64,
    /// Returns beyond this are lost (m). 120.
    pub max_range: f64,
    /// Returns closer than this are dropped (m). 1.0.
    pub min_range: f64,
    /// σ of the Gaussian range noise (m). 0.02.
    pub range_noise: f64,
    /// Probability that a return is dropped. 0.02.
    pub dropout: f64,
    /// RMS height of the surface texture (m; 0: exact planes). 0.
    pub surface_roughness: f64,
    /// Fire each azimuth step from the pose at its own time within the turn and keep the points
    /// uncompensated, as a raw (not deskewed) scan ([`scan_moving`]). false: every turn is a
    /// snapshot at the frame's pose.
    pub motion_distortion: bool,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            beams: 64,
            fov_up_deg: 2.0,
            fov_down_deg: -24.8,
            azimuth_steps: 2000,
            rate_hz: 10.0,
            max_range: 120.0,
            min_range: 1.0,
            range_noise: 0.02,
            dropout: 0.02,
            surface_roughness: 0.0,
            motion_distortion: false,
        }
    }
}

impl SensorConfig {
    /// Rejects configurations no sensor can have.
    pub fn validate(&self) -> Result<(), String> {
        if self.beams == 0 || self.azimuth_steps == 0 {
            return Err("beams and azimuth_steps must be ≥ 1".into());
        }
        if self.beams * self.azimuth_steps > 10_000_000 {
            return Err(format!(
                "{} rays per scan is more than the 10M this simulator allows",
                self.beams * self.azimuth_steps
            ));
        }
        if !(self.fov_down_deg.is_finite() && self.fov_up_deg.is_finite())
            || self.fov_down_deg > self.fov_up_deg
            || self.fov_up_deg > 90.0
            || self.fov_down_deg < -90.0
        {
            return Err(format!(
                "need −90 ≤ fov_down_deg ≤ fov_up_deg ≤ 90, got {} and {}",
                self.fov_down_deg, self.fov_up_deg
            ));
        }
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} must be finite and > 0, got {v}"))
            }
        };
        positive("rate_hz", self.rate_hz)?;
        positive("max_range", self.max_range)?;
        if !(self.min_range >= 0.0 && self.min_range < self.max_range) {
            return Err(format!(
                "need 0 ≤ min_range < max_range, got {}",
                self.min_range
            ));
        }
        if !(self.range_noise >= 0.0 && self.range_noise.is_finite()) {
            return Err(format!("range_noise must be ≥ 0, got {}", self.range_noise));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(format!("dropout must be in [0, 1), got {}", self.dropout));
        }
        if !(self.surface_roughness.is_finite() && (0.0..=1.0).contains(&self.surface_roughness)) {
            return Err(format!(
                "surface_roughness must be in [0, 1] m, got {}",
                self.surface_roughness
            ));
        }
        Ok(())
    }

    /// Elevation of beam `b` (rad), top beam first.
    pub fn elevation(&self, b: usize) -> f64 {
        let t = if self.beams > 1 {
            b as f64 / (self.beams - 1) as f64
        } else {
            0.0
        };
        (self.fov_up_deg + t * (self.fov_down_deg - self.fov_up_deg)).to_radians()
    }

    /// Unit direction of (beam, azimuth step) in the sensor frame (x forward, y left, z up).
    pub fn direction(&self, beam: usize, step: usize) -> Vector3<f64> {
        let e = self.elevation(beam);
        let a = std::f64::consts::TAU * step as f64 / self.azimuth_steps as f64;
        Vector3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin())
    }
}

/// Plane waves in the surface texture.
pub const TEXTURE_WAVES: usize = 32;
/// Wavelengths of the texture's waves, drawn log-uniformly in this range (m).
const TEXTURE_WAVELENGTHS: (f64, f64) = (0.3, 3.0);
/// The incidence cosine a texture shift is divided by is at least this (a shift of at most
/// 50 h, where a grazing ray would otherwise slide arbitrarily far).
pub const MIN_TEXTURE_COS: f64 = 0.02;
/// The seed of the one texture every world has (its pattern is positional, not per scan).
const TEXTURE_SEED: u64 = 0x7E47_0E55;

/// The surface texture: h(p) = a Σ_j sin(k_j · p + φ_j) with a = rms·√(2/J), so that its RMS
/// over space is `rms`.
#[derive(Debug, Clone)]
pub struct Texture {
    waves: Vec<(Vector3<f64>, f64)>,
    amplitude: f64,
}

impl Texture {
    pub fn new(rms: f64) -> Self {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(TEXTURE_SEED);
        let (lo, hi) = (TEXTURE_WAVELENGTHS.0.ln(), TEXTURE_WAVELENGTHS.1.ln());
        let normal = Normal::new(0.0, 1.0).expect("σ = 1");
        let waves = (0..TEXTURE_WAVES)
            .map(|_| {
                let wavelength = (lo + (hi - lo) * rng.random::<f64>()).exp();
                let direction = loop {
                    let v = Vector3::from_fn(|_, _| normal.sample(&mut rng));
                    if v.norm() > 1e-6 {
                        break v.normalize();
                    }
                };
                let phase = std::f64::consts::TAU * rng.random::<f64>();
                (direction * (std::f64::consts::TAU / wavelength), phase)
            })
            .collect();
        Self {
            waves,
            amplitude: rms * (2.0 / TEXTURE_WAVES as f64).sqrt(),
        }
    }

    /// Height of the texture at world point `p` (m).
    pub fn height(&self, p: &Vector3<f64>) -> f64 {
        self.amplitude
            * self
                .waves
                .iter()
                .map(|(k, phase)| (k.dot(p) + phase).sin())
                .sum::<f64>()
    }
}

/// One turn of the sensor at `world_from_sensor`: points in the sensor frame, beam by beam,
/// with intensity = reflectivity · |cos(incidence)|.
pub fn scan(
    scene: &Scene,
    world_from_sensor: &Se3,
    config: &SensorConfig,
    seed: u64,
) -> PointCloud {
    scan_from(scene, &[*world_from_sensor], config, seed)
}

/// One turn of a moving sensor, not motion-compensated (a raw scan, as KITTI's): azimuth step
/// s is fired from `pose_at(t0 + s / (azimuth_steps · rate_hz))` and its point kept in the sensor
/// frame of that instant. Steps whose poses are equal give exactly [`scan`]'s cloud.
pub fn scan_moving(
    scene: &Scene,
    pose_at: impl Fn(f64) -> Se3,
    t0: f64,
    config: &SensorConfig,
    seed: u64,
) -> PointCloud {
    let period = 1.0 / (config.azimuth_steps as f64 * config.rate_hz);
    let poses: Vec<Se3> = (0..config.azimuth_steps)
        .map(|step| pose_at(t0 + step as f64 * period))
        .collect();
    scan_from(scene, &poses, config, seed)
}

/// The turn with azimuth step s fired from `poses[s]`, or from `poses[0]` for every step when
/// there is one pose.
fn scan_from(scene: &Scene, poses: &[Se3], config: &SensorConfig, seed: u64) -> PointCloud {
    let pose_of = |step: usize| {
        let pose = if poses.len() == 1 {
            &poses[0]
        } else {
            &poses[step]
        };
        let o = pose.translation;
        (
            *pose.rotation.matrix(),
            o,
            Vec3::new(o.x as f32, o.y as f32, o.z as f32),
        )
    };
    let texture = (config.surface_roughness > 0.0).then(|| Texture::new(config.surface_roughness));
    let rings: Vec<Vec<(Point3<f32>, f32)>> = (0..config.beams)
        .into_par_iter()
        .map(|beam| {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(
                seed ^ (beam as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            );
            let noise = Normal::new(0.0, config.range_noise).expect("σ ≥ 0");
            let mut ring = Vec::with_capacity(config.azimuth_steps);
            for step in 0..config.azimuth_steps {
                let d = config.direction(beam, step);
                let (r, o, origin) = pose_of(step);
                let w = r * d;
                let ray = Ray::new(origin, Vec3::new(w.x as f32, w.y as f32, w.z as f32));
                let hit = RayCast::cast_local_ray_and_get_normal(
                    &scene.compound,
                    &ray,
                    config.max_range as f32,
                    true,
                );
                // Draw both numbers for every ray so the streams do not depend on the scene.
                let (e, drop): (f64, f64) = (noise.sample(&mut rng), rng.random());
                let Some(hit) = hit else { continue };
                let n = hit.normal;
                let cos = (n.x as f64 * w.x + n.y as f64 * w.y + n.z as f64 * w.z).abs();
                let toi = hit.time_of_impact as f64;
                let raised = texture
                    .as_ref()
                    .map_or(0.0, |t| t.height(&(o + w * toi)) / cos.max(MIN_TEXTURE_COS));
                let range = toi - raised + e;
                if drop < config.dropout || range < config.min_range || range > config.max_range {
                    continue;
                }
                let reflectivity = scene.reflectivity.get(hit.subshape as usize).copied();
                let intensity = reflectivity.unwrap_or(0.5) * cos as f32;
                ring.push((Point3::from((d * range).cast::<f32>()), intensity));
            }
            ring
        })
        .collect();
    let (points, intensities): (Vec<_>, Vec<_>) = rings.into_iter().flatten().unzip();
    PointCloud::new(points)
        .with_intensities(intensities)
        .expect("one intensity per point")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::route::Route;
    use crate::sim::world::{Object, ObjectKind, Primitive, World};

    fn world(objects: Vec<Object>) -> World {
        World {
            name: "test".into(),
            seed: 0,
            objects,
            movers: vec![],
            route: Route::new(vec![[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]], 1.0, 1.73),
        }
    }

    /// A wall whose face is the plane x = 10 (sensor at the origin).
    fn wall() -> Object {
        Object {
            primitive: Primitive::Cuboid {
                center: [10.5, 0.0, 0.0],
                half_extents: [0.5, 60.0, 60.0],
                yaw: 0.0,
            },
            reflectivity: 0.8,
            kind: ObjectKind::Wall,
        }
    }

    fn noiseless() -> SensorConfig {
        SensorConfig {
            range_noise: 0.0,
            dropout: 0.0,
            ..SensorConfig::default()
        }
    }

    #[test]
    fn range_to_a_plane_is_the_analytic_value() {
        let scene = world(vec![wall()]).scene_at(0.0).unwrap();
        let cloud = scan(&scene, &Se3::identity(), &noiseless(), 1);
        // Rays with a forward component hit the wall: about half a turn of every beam.
        assert!(cloud.len() > 40_000, "{} points", cloud.len());
        for p in cloud.points() {
            assert!((p.x - 10.0).abs() < 1e-3, "point {p} is not on x = 10");
        }
        let noisy = scan(
            &scene,
            &Se3::identity(),
            &SensorConfig {
                dropout: 0.0,
                ..Default::default()
            },
            1,
        );
        // x = d_x (r + e): the range error e = (x − 10)/d_x is N(0, 2 cm).
        let errors: Vec<f64> = noisy
            .points()
            .iter()
            .map(|p| {
                let d = p.coords.cast::<f64>().normalize();
                (p.x as f64 - 10.0) / d.x
            })
            .collect();
        let n = errors.len() as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let sd = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!(mean.abs() < 1e-3, "mean range error {mean}");
        assert!(
            (sd - 0.02).abs() < 0.002,
            "range noise σ {sd}, configured 0.02"
        );
    }

    #[test]
    fn range_to_a_cylinder_is_the_analytic_value() {
        let pole = Object {
            primitive: Primitive::Cylinder {
                base: [8.0, 3.0, -10.0],
                radius: 2.0,
                height: 20.0,
            },
            reflectivity: 0.5,
            kind: ObjectKind::Pole,
        };
        let scene = world(vec![pole]).scene_at(0.0).unwrap();
        let pose = Se3::identity();
        let cloud = scan(&scene, &pose, &noiseless(), 1);
        assert!(cloud.len() > 1000, "{} points", cloud.len());
        // parry casts rays on cylinders by GJK, exact to a few millimetres (10× below the noise).
        let mut worst = 0.0f32;
        for p in cloud.points() {
            let radial = ((p.x - 8.0).powi(2) + (p.y - 3.0).powi(2)).sqrt();
            worst = worst.max((radial - 2.0).abs());
            // Only the side facing the sensor is hit.
            let outward = Vector3::new(p.x - 8.0, p.y - 3.0, 0.0);
            assert!(outward.dot(&p.coords) < 0.0, "point {p} is on the far side");
        }
        assert!(worst < 3e-3, "worst distance from the surface {worst} m");
    }

    /// On the wall x = 10 a ray at any incidence meets the textured surface at
    /// x = 10 − h(hit on the plane), the same world point from any pose (the texture is fixed in
    /// the world), with the configured RMS; a negative or NaN roughness is refused.
    #[test]
    fn the_texture_raises_the_wall_by_its_height_field_from_any_pose() {
        let scene = world(vec![wall()]).scene_at(0.0).unwrap();
        let config = SensorConfig {
            surface_roughness: 0.02,
            ..noiseless()
        };
        let texture = Texture::new(0.02);
        for pose in [
            Se3::identity(),
            Se3::from_translation(Vector3::new(2.0, -3.0, 0.5)),
        ] {
            let cloud = scan(&scene, &pose, &config, 1);
            let mut sq = 0.0;
            let mut count = 0;
            for p in cloud.points() {
                let q = pose.transform_point(&p.cast::<f64>());
                let d = (q.coords - pose.translation).normalize();
                if d.x < MIN_TEXTURE_COS || q.x < 9.0 {
                    continue; // shifts capped at grazing incidence; the floor of the world
                }
                let on_plane = pose.translation + d * ((10.0 - pose.translation.x) / d.x);
                let h = texture.height(&on_plane);
                assert!((q.x - (10.0 - h)).abs() < 1e-3, "{q} vs h = {h}");
                sq += h * h;
                count += 1;
            }
            assert!(count > 1000, "{count} wall points");
            let rms = (sq / count as f64).sqrt();
            assert!((0.01..0.03).contains(&rms), "texture RMS {rms}");
        }
        for bad in [-0.01, f64::NAN, 2.0] {
            let c = SensorConfig {
                surface_roughness: bad,
                ..SensorConfig::default()
            };
            assert!(c.validate().unwrap_err().contains("surface_roughness"));
        }
    }

    /// A sensor driving at 10 m/s toward the wall x = 10: each azimuth step sees the wall from
    /// where the sensor is at its firing time, 10 − 10·t in its own frame (1 m closer at the end
    /// of a 10 Hz turn than at its start); a sensor standing still gives exactly `scan`.
    #[test]
    fn a_moving_scan_fires_each_step_from_its_own_pose() {
        let scene = world(vec![wall()]).scene_at(0.0).unwrap();
        let config = noiseless();
        let moving = scan_moving(
            &scene,
            |t| Se3::from_translation(Vector3::new(10.0 * t, 0.0, 0.0)),
            0.0,
            &config,
            1,
        );
        let turn = 1.0 / config.rate_hz;
        let mut nearest: f64 = 10.0;
        for p in moving.points() {
            let a = (p.y as f64)
                .atan2(p.x as f64)
                .rem_euclid(std::f64::consts::TAU);
            let step = (a / std::f64::consts::TAU * config.azimuth_steps as f64).round();
            let t = step / config.azimuth_steps as f64 * turn;
            assert!(
                (p.x as f64 - (10.0 - 10.0 * t)).abs() < 2e-3,
                "{p} at t = {t}"
            );
            nearest = nearest.min(p.x as f64);
        }
        assert!(
            nearest < 9.05,
            "the end of the turn sees the wall 1 m closer: {nearest}"
        );
        let still = Se3::from_translation(Vector3::new(1.0, 2.0, 0.0));
        assert_eq!(
            scan_moving(&scene, |_| still, 0.0, &config, 1),
            scan(&scene, &still, &config, 1)
        );
    }

    #[test]
    fn scans_are_in_the_sensor_frame_and_deterministic() {
        let scene = world(vec![wall()]).scene_at(0.0).unwrap();
        // The sensor 4 m closer to the wall and turned 90° left: the wall is now at y = −6.
        let pose = Se3::new(
            nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
            Vector3::new(4.0, 0.0, 0.0),
        );
        let a = scan(&scene, &pose, &noiseless(), 3);
        assert!(a.points().iter().all(|p| (p.y + 6.0).abs() < 1e-3));
        let config = SensorConfig::default();
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let s1 = one.install(|| scan(&scene, &pose, &config, 9));
        let s2 = two.install(|| scan(&scene, &pose, &config, 9));
        assert_eq!(s1, s2);
        assert_ne!(s1, scan(&scene, &pose, &config, 10));
    }

    #[test]
    fn dropout_and_intensity_follow_the_model() {
        let scene = world(vec![wall()]).scene_at(0.0).unwrap();
        let full = scan(&scene, &Se3::identity(), &noiseless(), 1).len() as f64;
        let config = SensorConfig {
            dropout: 0.25,
            range_noise: 0.0,
            ..SensorConfig::default()
        };
        let kept = scan(&scene, &Se3::identity(), &config, 1);
        let ratio = kept.len() as f64 / full;
        assert!((ratio - 0.75).abs() < 0.01, "kept {ratio}");
        // Intensity = reflectivity · |cos incidence| = 0.8 · d_x on the wall x = 10.
        for (p, i) in kept.points().iter().zip(kept.intensities().unwrap()) {
            let d = p.coords.normalize();
            assert!((i - 0.8 * d.x).abs() < 1e-4, "intensity {i} at {p}");
        }
    }

    #[test]
    fn nothing_in_range_gives_an_empty_scan_and_bad_configs_are_refused() {
        let scene = world(vec![wall()]).scene_at(0.0).unwrap();
        let short = SensorConfig {
            max_range: 5.0,
            ..noiseless()
        };
        assert!(scan(&scene, &Se3::identity(), &short, 1).is_empty());
        assert!(world(vec![]).scene_at(0.0).is_none());
        let bad = [
            SensorConfig {
                beams: 0,
                ..Default::default()
            },
            SensorConfig {
                fov_up_deg: -30.0,
                ..Default::default()
            },
            SensorConfig {
                max_range: f64::NAN,
                ..Default::default()
            },
            SensorConfig {
                min_range: 200.0,
                ..Default::default()
            },
            SensorConfig {
                dropout: 1.0,
                ..Default::default()
            },
            SensorConfig {
                range_noise: -1.0,
                ..Default::default()
            },
        ];
        for c in bad {
            assert!(c.validate().is_err(), "{c:?} accepted");
        }
        assert!(SensorConfig::default().validate().is_ok());
    }
}
