//! Other cars, driving at constant velocity along straight stretches of lanes.
//!
//! The ego's position at time t is taken from its route: at constant speed, or by its speed
//! profile (so a car is kept clear of an ego that waits at a junction, too).
//!
//! A candidate is put in a lane near where the ego vehicle is at a random time, heading along
//! the lane there; it is kept only if, over the whole drive (sampled every [`DT`] s): it never
//! comes within [`SENSOR_CLEARANCE`] m of the ego sensor nor [`BUMPER_CLEARANCE`] m of the
//! ego's bumpers, it overlaps no static object while within [`VISIBLE`] m of the ego (farther
//! away it may leave a curved road unseen), and it never comes within [`MOVER_SPACING`] m of
//! another mover.

use parry3d::math::{Pose, Rot3, Vec3};
use parry3d::query::intersection_test;
use parry3d::shape::Cuboid;
use rand::RngExt;
use rand::rngs::Xoshiro256PlusPlus;

use super::path::{P2, Polyline, along, norm, scale, sub};
use super::shapes;
use crate::sim::route::Route;
use crate::sim::world::{Mover, Object, ObjectKind, Primitive, Scene, World};

/// Time step of the checks (s).
const DT: f64 = 0.05;
/// Least distance from the ego sensor to a mover's footprint (m).
const SENSOR_CLEARANCE: f64 = 2.5;
/// Least distance from the ego's front and rear (2.3 m from the sensor) to a mover (m).
const BUMPER_CLEARANCE: f64 = 1.0;
/// Beyond this distance from the ego (m) a mover is out of the sensor's sight.
const VISIBLE: f64 = 150.0;
/// Least distance between the centres of two movers (m).
const MOVER_SPACING: f64 = 7.0;
/// Candidates are placed at most this far along the lane from the ego's position (m).
const SPREAD: f64 = 80.0;

/// A lane other cars drive along, in the order of its points, at `speed` m/s.
#[derive(Debug, Clone)]
pub(super) struct Lane {
    pub line: Polyline,
    pub speed: f64,
}

/// Up to `count` movers in `lanes`, clear of `objects` and of the ego driving `route`, whose
/// waypoints are the points of `ego_path`. (The ego's position at each check is taken on that
/// polyline: within centimetres of the route's curve, and far cheaper to evaluate.)
pub(super) fn generate(
    rng: &mut Xoshiro256PlusPlus,
    objects: &[Object],
    route: &Route,
    ego_path: &Polyline,
    lanes: &[Lane],
    count: usize,
) -> Vec<Mover> {
    if count == 0 || lanes.is_empty() {
        return Vec::new();
    }
    // Ego position and heading at each check, up to 5 s after the end of the route: at
    // constant speed, or where its speed profile has it then (stops included).
    let (steps, distance): (usize, Box<dyn Fn(usize) -> f64 + '_>) = match &route.profile {
        None => (
            ((ego_path.length() / route.speed + 5.0) / DT).ceil() as usize,
            Box::new(|k| route.speed * k as f64 * DT),
        ),
        Some(profile) => {
            // The profile runs along the route's curve; the path is a hair longer or shorter.
            let k_path = ego_path.length() / profile.length;
            (
                ((profile.duration + 5.0) / DT).ceil() as usize,
                Box::new(move |k| profile.distance_at_time(k as f64 * DT) * k_path),
            )
        }
    };
    let ego: Vec<(P2, P2)> = (0..=steps)
        .map(|k| {
            let s = distance(k);
            (ego_path.at(s), ego_path.direction(s.min(ego_path.length())))
        })
        .collect();
    let solids = World {
        name: String::new(),
        seed: 0,
        objects: objects
            .iter()
            .filter(|o| o.kind != ObjectKind::Ground)
            .copied()
            .collect(),
        movers: Vec::new(),
        route: route.clone(),
    }
    .scene_at(0.0);

    let mut movers: Vec<Mover> = Vec::new();
    for _ in 0..40 * count {
        if movers.len() == count {
            break;
        }
        let k = rng.random_range(0..steps);
        let e = ego[k].0;
        let near: Vec<&Lane> = lanes
            .iter()
            .filter(|l| l.line.distance(e) < 100.0)
            .collect();
        if near.is_empty() {
            continue;
        }
        let lane = near[rng.random_range(0..near.len())];
        let len = lane.line.length();
        if len < 30.0 {
            continue;
        }
        let s =
            (lane.line.project(e).0 + rng.random_range(-SPREAD..SPREAD)).clamp(10.0, len - 10.0);
        let dir = lane.line.direction(s);
        let velocity = scale(dir, lane.speed);
        let start = along(lane.line.at(s), velocity, -(k as f64) * DT);
        let mover = Mover {
            object: shapes::car(rng, start, dir),
            velocity: [velocity[0], velocity[1], 0.0],
        };
        if is_clear(&mover, &ego, solids.as_ref(), &movers) {
            movers.push(mover);
        }
    }
    movers
}

fn is_clear(mover: &Mover, ego: &[(P2, P2)], solids: Option<&Scene>, others: &[Mover]) -> bool {
    let Primitive::Cuboid {
        center,
        half_extents: h,
        yaw,
    } = mover.object.primitive
    else {
        unreachable!("movers are cuboids")
    };
    let v = [mover.velocity[0], mover.velocity[1]];
    let (cos, sin) = (yaw.cos(), yaw.sin());
    // The body swept over half a step each way, so that consecutive checks overlap.
    let reach = 0.5 * norm(v) * DT;
    let body = Cuboid::new(Vec3::new((h[0] + reach) as f32, h[1] as f32, h[2] as f32));
    for (k, &(e, heading)) in ego.iter().enumerate() {
        let t = k as f64 * DT;
        let c = [center[0] + v[0] * t, center[1] + v[1] * t];
        if norm(sub(e, c)) > VISIBLE {
            continue;
        }
        let to_body = |p: P2| {
            let q = sub(p, c);
            let (x, y) = (q[0] * cos + q[1] * sin, q[1] * cos - q[0] * sin);
            ((x.abs() - h[0]).max(0.0)).hypot((y.abs() - h[1]).max(0.0))
        };
        if to_body(e) < SENSOR_CLEARANCE
            || to_body(along(e, heading, 2.3)) < BUMPER_CLEARANCE
            || to_body(along(e, heading, -2.3)) < BUMPER_CLEARANCE
        {
            return false;
        }
        if let Some(scene) = solids {
            let pose = Pose::from_parts(
                Vec3::new(c[0] as f32, c[1] as f32, center[2] as f32),
                Rot3::from_rotation_z(yaw as f32),
            );
            let hit = intersection_test(&Pose::IDENTITY, &scene.compound, &pose, &body);
            if hit.map(|r| r.intersecting).unwrap_or(false) {
                return false;
            }
        }
    }
    let duration = (ego.len() - 1) as f64 * DT;
    others.iter().all(|o| {
        let (a, b) = (mover.object.primitive, o.object.primitive);
        let (Primitive::Cuboid { center: ca, .. }, Primitive::Cuboid { center: cb, .. }) = (a, b)
        else {
            return true;
        };
        let r0 = [ca[0] - cb[0], ca[1] - cb[1]];
        let dv = [
            mover.velocity[0] - o.velocity[0],
            mover.velocity[1] - o.velocity[1],
        ];
        let dv2 = dv[0] * dv[0] + dv[1] * dv[1];
        let t = if dv2 > 0.0 {
            (-(r0[0] * dv[0] + r0[1] * dv[1]) / dv2).clamp(0.0, duration)
        } else {
            0.0
        };
        norm(along(r0, dv, t)) >= MOVER_SPACING
    })
}
