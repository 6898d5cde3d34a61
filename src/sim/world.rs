//! What a synthetic world is made of: primitives with a reflectivity, a route, optional moving
//! objects — and the ray-castable scene (parry3d's BVH over the primitives) built from them.
//!
//! World frame: x east, y north, z up, metres; the ground is the plane z = 0 unless a world adds
//! its own ground primitives.

use parry3d::math::{Pose, Rot3, Vec3};
use parry3d::shape::{Compound, SharedShape};
use serde::{Deserialize, Serialize};

use super::route::Route;

/// A solid shape in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Primitive {
    /// A box with its centre, half extents (m) and rotation about z (rad).
    Cuboid {
        center: [f64; 3],
        half_extents: [f64; 3],
        yaw: f64,
    },
    /// A vertical cylinder standing on `base` (centre of its bottom face).
    Cylinder {
        base: [f64; 3],
        radius: f64,
        height: f64,
    },
    /// A box rotated by roll, pitch and yaw (rad, applied z·y·x): tilted planes, ramps, bumps.
    TiltedCuboid {
        center: [f64; 3],
        half_extents: [f64; 3],
        rpy: [f64; 3],
    },
}

/// What an object is, for world.json, previews and tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectKind {
    Ground,
    Building,
    Wall,
    Pole,
    Tree,
    Car,
    GuardRail,
    Sign,
    Bridge,
    Tunnel,
    Other,
}

/// A primitive with its surface reflectivity in [0, 1] (LiDAR intensity ∝ reflectivity·cos θ).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Object {
    pub primitive: Primitive,
    pub reflectivity: f32,
    pub kind: ObjectKind,
}

/// An object that moves at constant velocity (m/s) from its pose at t = 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Mover {
    pub object: Object,
    pub velocity: [f64; 3],
}

/// A world: static objects, moving objects and the route the sensor vehicle drives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct World {
    pub name: String,
    pub seed: u64,
    pub objects: Vec<Object>,
    pub movers: Vec<Mover>,
    pub route: Route,
}

impl Primitive {
    /// The same primitive moved by `offset` (m).
    pub fn translated(&self, offset: [f64; 3]) -> Primitive {
        let add = |c: [f64; 3]| [c[0] + offset[0], c[1] + offset[1], c[2] + offset[2]];
        match *self {
            Primitive::Cuboid {
                center,
                half_extents,
                yaw,
            } => Primitive::Cuboid {
                center: add(center),
                half_extents,
                yaw,
            },
            Primitive::Cylinder {
                base,
                radius,
                height,
            } => Primitive::Cylinder {
                base: add(base),
                radius,
                height,
            },
            Primitive::TiltedCuboid {
                center,
                half_extents,
                rpy,
            } => Primitive::TiltedCuboid {
                center: add(center),
                half_extents,
                rpy,
            },
        }
    }

    fn to_parry(self) -> (Pose, SharedShape) {
        let v = |a: [f64; 3]| Vec3::new(a[0] as f32, a[1] as f32, a[2] as f32);
        match self {
            Primitive::Cuboid {
                center,
                half_extents,
                yaw,
            } => {
                let h = v(half_extents);
                (
                    Pose::from_parts(v(center), Rot3::from_rotation_z(yaw as f32)),
                    SharedShape::cuboid(h.x, h.y, h.z),
                )
            }
            Primitive::Cylinder {
                base,
                radius,
                height,
            } => {
                // parry's cylinder axis is y: turn it onto z.
                let center = [base[0], base[1], base[2] + 0.5 * height];
                (
                    Pose::from_parts(
                        v(center),
                        Rot3::from_rotation_x(std::f32::consts::FRAC_PI_2),
                    ),
                    SharedShape::cylinder(0.5 * height as f32, radius as f32),
                )
            }
            Primitive::TiltedCuboid {
                center,
                half_extents,
                rpy,
            } => {
                let h = v(half_extents);
                let r = Rot3::from_rotation_z(rpy[2] as f32)
                    * Rot3::from_rotation_y(rpy[1] as f32)
                    * Rot3::from_rotation_x(rpy[0] as f32);
                (
                    Pose::from_parts(v(center), r),
                    SharedShape::cuboid(h.x, h.y, h.z),
                )
            }
        }
    }
}

/// The world at one instant, ready for ray casting.
pub struct Scene {
    pub(crate) compound: Compound,
    pub(crate) reflectivity: Vec<f32>,
}

impl World {
    /// The scene at time `t` (s): static objects plus movers at their position then.
    /// Returns `None` for a world with no objects at all.
    pub fn scene_at(&self, t: f64) -> Option<Scene> {
        let moved = self.movers.iter().map(|m| Object {
            primitive: m.object.primitive.translated([
                m.velocity[0] * t,
                m.velocity[1] * t,
                m.velocity[2] * t,
            ]),
            ..m.object
        });
        let objects: Vec<Object> = self.objects.iter().copied().chain(moved).collect();
        if objects.is_empty() {
            return None;
        }
        Some(Scene {
            compound: Compound::new(objects.iter().map(|o| o.primitive.to_parry()).collect()),
            reflectivity: objects.iter().map(|o| o.reflectivity).collect(),
        })
    }
}
