//! The route a sensor vehicle drives: a centripetal Catmull-Rom curve through waypoints on the ground,
//! driven either at constant speed or by a [`SpeedProfile`] (accelerating, braking, stopping): the
//! distance along the curve at time t is `speed·t` or the profile's s(t). The vehicle frame is x
//! forward, y left, z up (the Velodyne convention); the sensor sits `sensor_height` above the
//! ground point.

use std::sync::OnceLock;

use nalgebra::{Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use super::speed::SpeedProfile;
use crate::geometry::Se3;

/// Arc-length samples per waypoint segment (chord error ≪ 1 cm for road curves).
const SAMPLES_PER_SEGMENT: usize = 64;

/// Waypoints `[x, y, z_ground]` (m, world frame), speed (m/s), sensor height (m) and an optional
/// speed profile.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Route {
    pub waypoints: Vec<[f64; 3]>,
    /// The constant speed (m/s) driven when there is no `profile`; with one, only the nominal
    /// speed of the world (what `--constant-speed` drives) — never the speed at any instant.
    pub speed: f64,
    pub sensor_height: f64,
    /// How the speed varies along the drive; `None` (left out of JSON): constant `speed`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub profile: Option<SpeedProfile>,
    /// The arc-length table, built on first use.
    #[serde(skip)]
    arc: OnceLock<Vec<(f64, f64)>>,
}

impl PartialEq for Route {
    fn eq(&self, other: &Self) -> bool {
        self.waypoints == other.waypoints
            && self.speed == other.speed
            && self.sensor_height == other.sensor_height
            && self.profile == other.profile
    }
}

impl Route {
    pub fn new(waypoints: Vec<[f64; 3]>, speed: f64, sensor_height: f64) -> Self {
        Self {
            waypoints,
            speed,
            sensor_height,
            profile: None,
            arc: OnceLock::new(),
        }
    }

    /// The same route driven by `profile` instead of at constant speed.
    pub fn with_profile(mut self, profile: SpeedProfile) -> Self {
        self.profile = Some(profile);
        self
    }

    fn point(&self, i: isize) -> Vector3<f64> {
        let n = self.waypoints.len() as isize;
        let w = self.waypoints[i.clamp(0, n - 1) as usize];
        Vector3::new(w[0], w[1], w[2])
    }

    /// The curve at parameter g ∈ [0, n−1] (segment ⌊g⌋, local u = g − ⌊g⌋): position and
    /// derivative of the centripetal Catmull-Rom spline (Barry–Goldman form, α = ½), which passes
    /// through every waypoint and has no cusps or loops however unevenly they are spaced.
    fn eval(&self, g: f64) -> (Vector3<f64>, Vector3<f64>) {
        const DU: f64 = 1e-4;
        let u = g - g.floor().min(self.waypoints.len().saturating_sub(2) as f64);
        let i = (g - u).round() as isize;
        let at = |u: f64| self.centripetal(i, u.clamp(0.0, 1.0));
        let (lo, hi) = ((u - DU).max(0.0), (u + DU).min(1.0));
        (at(u), (at(hi) - at(lo)) / (hi - lo))
    }

    fn centripetal(&self, i: isize, u: f64) -> Vector3<f64> {
        let p = [
            self.point(i - 1),
            self.point(i),
            self.point(i + 1),
            self.point(i + 2),
        ];
        // Knots spaced by √distance; end segments (p0 = p1 or p2 = p3) get a unit step.
        let mut t = [0.0; 4];
        for k in 1..4 {
            let d = (p[k] - p[k - 1]).norm().sqrt();
            t[k] = t[k - 1] + if d > 1e-9 { d } else { 1.0 };
        }
        let tt = t[1] + u * (t[2] - t[1]);
        let lerp = |a: Vector3<f64>, b: Vector3<f64>, ta: f64, tb: f64| {
            a * ((tb - tt) / (tb - ta)) + b * ((tt - ta) / (tb - ta))
        };
        let a1 = lerp(p[0], p[1], t[0], t[1]);
        let a2 = lerp(p[1], p[2], t[1], t[2]);
        let a3 = lerp(p[2], p[3], t[2], t[3]);
        let b1 = lerp(a1, a2, t[0], t[2]);
        let b2 = lerp(a2, a3, t[1], t[3]);
        lerp(b1, b2, t[1], t[2])
    }

    /// Arc-length table: (distance along the curve, parameter g), [`SAMPLES_PER_SEGMENT`] a segment.
    fn arc_table(&self) -> &[(f64, f64)] {
        self.arc.get_or_init(|| self.build_arc_table())
    }

    fn build_arc_table(&self) -> Vec<(f64, f64)> {
        let segments = self.waypoints.len().saturating_sub(1);
        let n = segments * SAMPLES_PER_SEGMENT;
        let mut table = Vec::with_capacity(n + 1);
        let mut s = 0.0;
        let mut previous = self.eval(0.0).0;
        table.push((0.0, 0.0));
        for k in 1..=n {
            let g = k as f64 / SAMPLES_PER_SEGMENT as f64;
            let p = self.eval(g).0;
            s += (p - previous).norm();
            previous = p;
            table.push((s, g));
        }
        table
    }

    /// Length of the curve (m); distances along the route are arc lengths on it.
    pub fn length(&self) -> f64 {
        self.arc_table().last().map_or(0.0, |&(s, _)| s)
    }

    /// Position and unit tangent at arc length `s` (clamped to the route).
    fn sample(&self, s: f64) -> (Vector3<f64>, Vector3<f64>) {
        if self.waypoints.len() < 2 {
            return (self.point(0), Vector3::x());
        }
        let table = self.arc_table();
        let s = s.clamp(0.0, table[table.len() - 1].0);
        let k = table
            .partition_point(|&(d, _)| d < s)
            .clamp(1, table.len() - 1);
        let ((s0, g0), (s1, g1)) = (table[k - 1], table[k]);
        let g = if s1 > s0 {
            g0 + (g1 - g0) * (s - s0) / (s1 - s0)
        } else {
            g0
        };
        let (pos, tan) = self.eval(g);
        let tan = if tan.norm() > 1e-9 {
            tan.normalize()
        } else {
            Vector3::x()
        };
        (pos, tan)
    }

    /// `world_from_vehicle` at distance `s`: x along the tangent, no roll.
    pub fn world_from_vehicle(&self, s: f64) -> Se3 {
        let (pos, tan) = self.sample(s);
        let yaw = tan.y.atan2(tan.x);
        let pitch = -tan.z.atan2(tan.xy().norm());
        let rotation = Rotation3::from_euler_angles(0.0, pitch, yaw);
        Se3::new(rotation, pos)
    }

    /// `world_from_sensor` at distance `s`.
    pub fn world_from_sensor(&self, s: f64) -> Se3 {
        self.world_from_vehicle(s)
            * Se3::from_translation(Vector3::new(0.0, 0.0, self.sensor_height))
    }

    /// Distance along the route (m) driven by time `t` (s): the profile's s(t), or `speed·t`.
    /// Not clamped to the route's length.
    pub fn distance_at_time(&self, t: f64) -> f64 {
        match &self.profile {
            Some(p) => p.distance_at_time(t),
            None => self.speed * t,
        }
    }

    /// Speed (m/s) at time `t` (s).
    pub fn speed_at_time(&self, t: f64) -> f64 {
        match &self.profile {
            Some(p) => p.speed_at_time(t),
            None => self.speed,
        }
    }

    /// The first time (s) the vehicle is `s` m along the route (∞ if it never gets there).
    pub fn time_at_distance(&self, s: f64) -> f64 {
        match &self.profile {
            Some(p) => p.time_at_distance(s),
            None if self.speed > 0.0 => s / self.speed,
            None => f64::INFINITY,
        }
    }

    /// Time (s) to drive the whole route (∞ when standing still).
    pub fn duration(&self) -> f64 {
        match &self.profile {
            Some(p) => p.duration,
            None if self.speed > 0.0 => self.length() / self.speed,
            None => f64::INFINITY,
        }
    }

    /// `world_from_sensor` at time `t` (s) from the start.
    pub fn sensor_pose_at_time(&self, t: f64) -> Se3 {
        self.world_from_sensor(self.distance_at_time(t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// East for 40 m, a left turn of radius ~20 m, north for 20 m; waypoints ~8–10 m apart.
    fn l_route() -> Route {
        Route::new(
            vec![
                [0.0, 0.0, 0.0],
                [10.0, 0.0, 0.0],
                [20.0, 0.0, 0.0],
                [30.0, 0.0, 0.0],
                [40.0, 0.0, 0.0],
                [48.0, 2.0, 0.0],
                [54.0, 7.0, 0.0],
                [58.0, 14.0, 0.0],
                [60.0, 22.0, 0.0],
                [60.0, 32.0, 0.0],
                [60.0, 42.0, 0.0],
            ],
            10.0,
            1.73,
        )
    }

    #[test]
    fn passes_through_the_waypoints_facing_along_the_road() {
        let r = l_route();
        assert!(
            r.length() > 85.0 && r.length() < 95.0,
            "length {}",
            r.length()
        );
        let start = r.world_from_vehicle(0.0);
        assert!(start.translation.norm() < 1e-12);
        for w in &r.waypoints {
            let w = Vector3::new(w[0], w[1], w[2]);
            let nearest = (0..=950)
                .map(|k| (r.world_from_vehicle(k as f64 * 0.1).translation - w).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(
                nearest < 0.06,
                "the curve misses waypoint {w} by {nearest} m"
            );
        }
        let end = r.world_from_vehicle(1e9);
        assert!((end.translation - Vector3::new(60.0, 42.0, 0.0)).norm() < 1e-9);
        // Heading: east at the start, north at the end, vehicle x along the motion.
        let x = |t: &Se3| t.rotation * Vector3::x();
        assert!((x(&start) - Vector3::x()).norm() < 1e-9);
        assert!((x(&end) - Vector3::y()).norm() < 1e-6);
        let sensor = r.world_from_sensor(20.0);
        assert!((sensor.translation.z - 1.73).abs() < 1e-12);
        assert!((r.sensor_pose_at_time(2.0).translation - sensor.translation).norm() < 1e-12);
    }

    #[test]
    fn the_pose_changes_smoothly() {
        let r = l_route();
        let mut previous = r.world_from_vehicle(0.0);
        let step = 0.5;
        let mut s = step;
        while s < r.length() {
            let pose = r.world_from_vehicle(s);
            let (dt, dr) = (previous.inverse() * pose).magnitude();
            assert!((dt - step).abs() < 0.01 * step, "jump of {dt} m at s = {s}");
            // A 20 m radius turns 0.025 rad per 0.5 m.
            assert!(dr < 0.05, "turn of {dr} rad in {step} m at s = {s}");
            previous = pose;
            s += step;
        }
    }

    #[test]
    fn a_ramp_pitches_the_vehicle_up() {
        let r = Route::new(vec![[0.0, 0.0, 0.0], [100.0, 0.0, 10.0]], 10.0, 1.73);
        let pose = r.world_from_vehicle(50.0);
        let forward = pose.rotation * Vector3::x();
        assert!(
            (forward.z - (10.0f64).atan2(100.0).sin()).abs() < 1e-9,
            "{forward}"
        );
    }
}
