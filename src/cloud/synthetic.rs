//! Point samples of analytic scenes (planar rectangles) with known geometry: the synthetic
//! ground truth of the ICP tests, benchmarks and the README demo. Deterministic from a seed.
//!
//! This is not the LiDAR simulator (no beams, no occlusion): points are spread uniformly over
//! each surface at a given density, with Gaussian noise along the surface normal.

use nalgebra::{Point3, Vector3};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};

use super::PointCloud;
use crate::geometry::Se3;

/// A rectangle `origin + u·a + v·b`, u, v ∈ [0, 1].
#[derive(Debug, Clone, Copy)]
pub struct Rectangle {
    pub origin: Point3<f64>,
    pub a: Vector3<f64>,
    pub b: Vector3<f64>,
}

impl Rectangle {
    pub fn area(&self) -> f64 {
        self.a.cross(&self.b).norm()
    }

    pub fn normal(&self) -> Vector3<f64> {
        self.a.cross(&self.b).normalize()
    }
}

/// The six faces of an axis-aligned box `[min, max]`.
pub fn box_faces(min: Point3<f64>, max: Point3<f64>) -> Vec<Rectangle> {
    let d = max - min;
    let (x, y, z) = (Vector3::x() * d.x, Vector3::y() * d.y, Vector3::z() * d.z);
    vec![
        Rectangle {
            origin: min,
            a: x,
            b: y,
        },
        Rectangle {
            origin: min + z,
            a: x,
            b: y,
        },
        Rectangle {
            origin: min,
            a: x,
            b: z,
        },
        Rectangle {
            origin: min + y,
            a: x,
            b: z,
        },
        Rectangle {
            origin: min,
            a: y,
            b: z,
        },
        Rectangle {
            origin: min + x,
            a: y,
            b: z,
        },
    ]
}

/// A room of 24 × 16 × 4 m around the origin with four pillars and a low wall: every direction
/// of SE(3) is constrained.
pub fn room() -> Vec<Rectangle> {
    let mut s = box_faces(Point3::new(-12.0, -8.0, -1.5), Point3::new(12.0, 8.0, 2.5));
    for (x, y) in [(-6.0, -4.0), (5.0, -3.0), (7.0, 5.0), (-4.0, 4.5)] {
        s.extend(box_faces(
            Point3::new(x, y, -1.5),
            Point3::new(x + 0.8, y + 1.2, 2.5),
        ));
    }
    s.extend(box_faces(
        Point3::new(-2.0, -7.5, -1.5),
        Point3::new(1.0, -6.5, -0.5),
    ));
    s
}

/// A straight corridor along x: floor, ceiling and two side walls, `length` long, open at both
/// ends — point-to-plane ICP cannot observe translation along x.
pub fn corridor(length: f64, width: f64, height: f64) -> Vec<Rectangle> {
    let (l, w, h) = (length, width, height);
    let x0 = -0.5 * l;
    vec![
        Rectangle {
            origin: Point3::new(x0, -0.5 * w, -1.5),
            a: Vector3::x() * l,
            b: Vector3::y() * w,
        },
        Rectangle {
            origin: Point3::new(x0, -0.5 * w, h - 1.5),
            a: Vector3::x() * l,
            b: Vector3::y() * w,
        },
        Rectangle {
            origin: Point3::new(x0, -0.5 * w, -1.5),
            a: Vector3::x() * l,
            b: Vector3::z() * h,
        },
        Rectangle {
            origin: Point3::new(x0, 0.5 * w, -1.5),
            a: Vector3::x() * l,
            b: Vector3::z() * h,
        },
    ]
}

/// Samples `surfaces` (world frame) at `density` points per m² with normal noise σ = `noise` m,
/// and returns the points in the frame of `world_from_sensor` (sensor_from_world · p).
pub fn sample(
    surfaces: &[Rectangle],
    density: f64,
    noise: f64,
    world_from_sensor: &Se3,
    seed: u64,
) -> PointCloud {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let gauss = Normal::new(0.0, noise.max(0.0)).expect("σ ≥ 0");
    let sensor_from_world = world_from_sensor.inverse();
    let mut points = Vec::new();
    for s in surfaces {
        let n = (s.area() * density).round() as usize;
        let normal = s.normal();
        for _ in 0..n {
            let (u, v): (f64, f64) = (rng.random(), rng.random());
            let p = s.origin + s.a * u + s.b * v + normal * gauss.sample(&mut rng);
            points.push(sensor_from_world.transform_point(&p).cast::<f32>());
        }
    }
    PointCloud::new(points)
}
