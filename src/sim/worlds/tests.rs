use nalgebra::Vector3;
use parry3d::math::{Pose, Vec3};
use parry3d::query::{PointQuery, Ray, RayCast};

use super::*;
use crate::sim::sensor::{SensorConfig, scan};
use crate::sim::world::Scene;

fn world(kind: WorldKind) -> World {
    build(kind, 1, &WorldOptions::default())
}

fn with_movers(kind: WorldKind) -> World {
    build(
        kind,
        1,
        &WorldOptions {
            moving_objects: true,
            ..WorldOptions::default()
        },
    )
}

fn v(p: Vector3<f64>) -> Vec3 {
    Vec3::new(p.x as f32, p.y as f32, p.z as f32)
}

/// Distances along the route every `step` m, at least 50 of them.
fn stations(route: &Route, step: f64) -> Vec<f64> {
    let n = ((route.length() / step) as usize).max(50);
    (0..=n)
        .map(|k| route.length() * k as f64 / n as f64)
        .collect()
}

/// Distance from the sensor at `s` to the nearest solid of `scene` (0 inside one).
fn clearance(scene: &Scene, route: &Route, s: f64) -> f32 {
    let p = v(route.world_from_sensor(s).translation);
    scene.compound.distance_to_point(&Pose::IDENTITY, p, true)
}

/// The kind of the first object hit within `max` m from the sensor at `s`, along the sensor's
/// `direction` (sensor frame).
fn look(
    world: &World,
    scene: &Scene,
    s: f64,
    direction: Vector3<f64>,
    max: f32,
) -> Option<ObjectKind> {
    let pose = world.route.world_from_sensor(s);
    let ray = Ray::new(v(pose.translation), v(pose.rotation * direction));
    let hit = scene
        .compound
        .cast_local_ray_and_get_normal(&ray, max, true)?;
    Some(world.objects[hit.subshape as usize].kind)
}

#[test]
fn names_parse_and_print() {
    for kind in WorldKind::ALL {
        assert_eq!(kind.to_string().parse::<WorldKind>(), Ok(kind));
    }
    let err = "city".parse::<WorldKind>().unwrap_err();
    assert!(err.contains("urban, tunnel, highway, open, mixed"), "{err}");
}

#[test]
fn same_seed_same_world_and_seeds_differ() {
    for kind in WorldKind::ALL {
        assert_eq!(world(kind), world(kind), "{kind}");
    }
    assert_eq!(with_movers(WorldKind::Urban), with_movers(WorldKind::Urban));
    assert_ne!(
        world(WorldKind::Urban),
        build(WorldKind::Urban, 2, &WorldOptions::default())
    );
    // Moving cars come from their own stream: the static world does not change.
    let moving = with_movers(WorldKind::Urban);
    assert_eq!(moving.objects, world(WorldKind::Urban).objects);
}

#[test]
fn every_world_builds_a_long_enough_route() {
    for kind in WorldKind::ALL {
        let w = world(kind);
        let frames = w.route.duration() * 10.0;
        let counts: Vec<(ObjectKind, usize)> = [
            ObjectKind::Building,
            ObjectKind::Tree,
            ObjectKind::Pole,
            ObjectKind::Car,
            ObjectKind::GuardRail,
            ObjectKind::Bridge,
            ObjectKind::Tunnel,
        ]
        .into_iter()
        .map(|k| (k, w.objects.iter().filter(|o| o.kind == k).count()))
        .filter(|&(_, n)| n > 0)
        .collect();
        let profile = w
            .route
            .profile
            .as_ref()
            .expect("a speed profile by default");
        let (lo, hi, a) = profile.extremes();
        eprintln!(
            "{kind}: {} primitives {counts:?}, {} movers with moving_objects, route {:.0} m in \
             {:.0} s at {lo:.1}–{hi:.1} m/s (|a| ≤ {a:.2}, {} stops) = {frames:.0} frames at \
             10 Hz, {} waypoints",
            w.objects.len(),
            with_movers(kind).movers.len(),
            w.route.length(),
            w.route.duration(),
            profile.plan.stops.len(),
            w.route.waypoints.len()
        );
        assert!(w.route.length() >= 1200.0, "{kind}: {}", w.route.length());
        assert!(frames >= 1000.0, "{kind}: {frames} frames");
        assert!((8.0..=15.0).contains(&w.route.speed));
        assert!(lo >= 0.0 && hi <= 25.0 && a <= 3.0, "{kind}: {lo} {hi} {a}");
        let constant = build(
            kind,
            1,
            &WorldOptions {
                constant_speed: true,
                ..WorldOptions::default()
            },
        );
        assert!(constant.route.profile.is_none());
        assert!(
            constant.route.duration() * 10.0 >= 1000.0,
            "{kind} at constant speed"
        );
        assert!(
            w.objects.len() < 4000,
            "{kind}: {} primitives",
            w.objects.len()
        );
        assert!(w.route.waypoints.iter().all(|p| p[2] == 0.0));
        let json = serde_json::to_string(&w).unwrap();
        let back: World = serde_json::from_str(&json).unwrap();
        assert_eq!(back.objects.len(), w.objects.len());
        assert_eq!(back.route.profile, w.route.profile);
        let json = serde_json::to_string(&constant).unwrap();
        assert!(
            !json.contains("profile"),
            "{kind}: constant speed has no profile in JSON"
        );
    }
}

/// Sensor positions every 1/10 s over the whole drive (t = 0 … duration).
fn positions(route: &Route) -> Vec<Vector3<f64>> {
    let n = (route.duration() * 10.0).floor() as usize;
    (0..=n)
        .map(|k| route.sensor_pose_at_time(k as f64 / 10.0).translation)
        .collect()
}

/// (speeds, accelerations) by finite differences of 10 Hz positions.
fn finite_differences(p: &[Vector3<f64>]) -> (Vec<f64>, Vec<f64>) {
    let v: Vec<f64> = p.windows(2).map(|w| (w[1] - w[0]).norm() * 10.0).collect();
    let a = v.windows(2).map(|w| (w[1] - w[0]) * 10.0).collect();
    (v, a)
}

#[test]
fn profiles_keep_speed_and_acceleration_bounds_for_many_seeds() {
    for kind in WorldKind::ALL {
        for seed in 1..=4 {
            let w = build(kind, seed, &WorldOptions::default());
            let (v, a) = finite_differences(&positions(&w.route));
            let v_max = v.iter().copied().fold(0.0, f64::max);
            let v_min = v.iter().copied().fold(f64::INFINITY, f64::min);
            let a_max = a.iter().map(|a| a.abs()).fold(0.0, f64::max);
            assert!(
                v.len() >= 1000,
                "{kind} seed {seed}: {} frames",
                v.len() + 1
            );
            assert!(v_max <= 25.0 + 0.01, "{kind} seed {seed}: {v_max} m/s");
            assert!(a_max <= 3.0 + 0.05, "{kind} seed {seed}: {a_max} m/s²");
            // The speed changes in every world.
            assert!(
                v_max - v_min > 2.0,
                "{kind} seed {seed}: {v_min}–{v_max} m/s"
            );
            let profile = w.route.profile.as_ref().unwrap();
            for g in &profile.segments {
                assert!(g.v >= 0.0 && g.v <= 25.0 && g.a.abs() <= 3.0 && g.duration >= 0.0);
            }
        }
    }
}

#[test]
fn urban_stops_at_junctions_and_slows_for_turns() {
    for seed in 1..=4 {
        let w = build(WorldKind::Urban, seed, &WorldOptions::default());
        let profile = w.route.profile.as_ref().unwrap();
        let stops = &profile.plan.stops;
        assert!(!stops.is_empty(), "seed {seed}: no stops");
        let p = positions(&w.route);
        let (v, _) = finite_differences(&p);
        let still = v.iter().filter(|&&v| v < 1e-6).count();
        let waited: f64 = stops.iter().map(|s| s.wait).sum();
        // Every 0.1 s of waiting is a frame interval with no motion (±1 per stop at its ends).
        assert!(
            (still as f64 - waited * 10.0).abs() <= 2.0 * stops.len() as f64,
            "seed {seed}: {still} still intervals for {waited} s of waiting"
        );
        for stop in stops {
            let t = w.route.time_at_distance(stop.s);
            assert!(w.route.speed_at_time(t + 0.5 * stop.wait) == 0.0);
            let here = w.route.sensor_pose_at_time(t + 0.1).translation;
            let later = w.route.sensor_pose_at_time(t + stop.wait - 0.1).translation;
            assert_eq!(
                here, later,
                "seed {seed}: moved while stopped at {} m",
                stop.s
            );
        }
        // The slowest moving speed in a turn is a comfortable one for a 12 m radius.
        let turns: Vec<_> = profile
            .plan
            .limits
            .iter()
            .filter(|l| l.reason == crate::sim::speed::LimitReason::Turn)
            .collect();
        assert!(!turns.is_empty());
        for turn in turns {
            let mid = 0.5 * (turn.from + turn.to);
            let t = w.route.time_at_distance(mid);
            let v = w.route.speed_at_time(t);
            assert!(
                v <= 5.5 && v <= turn.speed + 1e-9,
                "seed {seed}: {v} m/s in a turn"
            );
        }
    }
}

#[test]
fn profiles_come_from_the_seed_and_leave_the_world_alone() {
    let options = WorldOptions::default();
    let constant = WorldOptions {
        constant_speed: true,
        ..WorldOptions::default()
    };
    for kind in WorldKind::ALL {
        let a = build(kind, 7, &options);
        assert_eq!(a, build(kind, 7, &options), "{kind}");
        let b = build(kind, 8, &options);
        assert_ne!(a.route.profile, b.route.profile, "{kind}");
        let c = build(kind, 7, &constant);
        assert_eq!(
            c.objects, a.objects,
            "{kind}: the profile changes the world"
        );
        assert_eq!(c.route.waypoints, a.route.waypoints);
        assert_eq!(c.route.speed, a.route.speed);
        // At constant speed the vehicle is at speed·t.
        for t in [0.0, 3.3, 47.0] {
            let expected = c.route.world_from_sensor(c.route.speed * t);
            assert_eq!(c.route.sensor_pose_at_time(t), expected);
        }
    }
}

#[test]
fn the_sensor_keeps_clear_of_everything() {
    for kind in WorldKind::ALL {
        let w = world(kind);
        let scene = w.scene_at(0.0).unwrap();
        let solids = World {
            objects: w
                .objects
                .iter()
                .filter(|o| o.kind != ObjectKind::Ground)
                .copied()
                .collect(),
            ..w.clone()
        };
        let solids = solids.scene_at(0.0).unwrap();
        let mut least = f32::INFINITY;
        for s in stations(&w.route, 2.5) {
            let d = clearance(&scene, &w.route, s);
            assert!(
                d >= 1.5,
                "{kind}: {d} m from an object at {s} m along the route"
            );
            least = least.min(clearance(&solids, &w.route, s));
        }
        // With moving cars, at the time the vehicle is there.
        let w = with_movers(kind);
        assert!(!w.movers.is_empty(), "{kind}: no movers");
        let n = 200;
        for k in 0..=n {
            let t = w.route.duration() * k as f64 / n as f64;
            let s = w.route.distance_at_time(t);
            let scene = w.scene_at(t).unwrap();
            let d = clearance(&scene, &w.route, s);
            assert!(
                d >= 1.5,
                "{kind} with movers: {d} m from an object at {s} m, {t} s"
            );
        }
        eprintln!("{kind}: least clearance to anything but the ground {least:.2} m");
    }
}

#[test]
fn tunnel_route_runs_along_x_inside() {
    let w = world(WorldKind::Tunnel);
    let inside: Vec<&[f64; 3]> = w
        .route
        .waypoints
        .iter()
        .filter(|p| p[0] < tunnel::STANDALONE.length)
        .collect();
    assert!(inside.len() > 150);
    assert!(inside.iter().all(|p| p[1] == inside[0][1] && p[2] == 0.0));
    // 1 km before the exit at the start.
    let start = w.route.world_from_sensor(0.0).translation;
    assert!((tunnel::STANDALONE.length - start.x - 1000.0).abs() < 1e-9);
}

#[test]
fn inside_the_tunnel_every_surface_in_sight_is_parallel_to_its_axis() {
    let w = world(WorldKind::Tunnel);
    let scene = w.scene_at(0.0).unwrap();
    let config = SensorConfig::default();
    // 300 m and 700 m along the route: 700 m and 300 m before the exit.
    for s in [300.0, 700.0] {
        let pose = w.route.world_from_sensor(s);
        let mut hits = 0;
        for beam in 0..config.beams {
            for step in (0..config.azimuth_steps).step_by(4) {
                let d = pose.rotation * config.direction(beam, step);
                let ray = Ray::new(v(pose.translation), v(d));
                let Some(hit) = scene
                    .compound
                    .cast_local_ray_and_get_normal(&ray, 120.0, true)
                else {
                    continue;
                };
                let kind = w.objects[hit.subshape as usize].kind;
                assert!(
                    matches!(kind, ObjectKind::Tunnel | ObjectKind::Ground),
                    "{kind:?} at {s} m"
                );
                assert!(
                    hit.normal.x.abs() < 1e-6,
                    "normal {:?} at {s} m",
                    hit.normal
                );
                hits += 1;
            }
        }
        assert!(hits > 30_000, "{hits}");
    }
}

#[test]
fn scans_have_plenty_of_points() {
    let config = SensorConfig::default();
    let least = |kind: WorldKind| match kind {
        WorldKind::Urban => 50_000,
        WorldKind::Tunnel => 80_000,
        _ => 20_000,
    };
    for kind in WorldKind::ALL {
        let w = world(kind);
        let scene = w.scene_at(0.0).unwrap();
        let counts: Vec<usize> = [0.1, 0.5, 0.9]
            .into_iter()
            .map(|f| {
                scan(
                    &scene,
                    &w.route.world_from_sensor(f * w.route.length()),
                    &config,
                    3,
                )
                .len()
            })
            .collect();
        eprintln!("{kind}: points at 10/50/90 % of the route {counts:?}");
        assert!(
            counts.iter().all(|&n| n > least(kind)),
            "{kind}: {counts:?}"
        );
    }
}

#[test]
fn mixed_passes_urban_and_tunnel_stretches() {
    let w = world(WorldKind::Mixed);
    let scene = w.scene_at(0.0).unwrap();
    let (mut tunnel, mut urban) = (0, 0);
    for s in stations(&w.route, 10.0) {
        let sides = [Vector3::y(), -Vector3::y()];
        let within = |kind: ObjectKind, max: f32| {
            sides
                .iter()
                .all(|&d| look(&w, &scene, s, d, max) == Some(kind))
        };
        tunnel += within(ObjectKind::Tunnel, 8.0) as usize;
        urban += within(ObjectKind::Building, 25.0) as usize;
    }
    assert!(tunnel > 30, "{tunnel} stations in a tunnel");
    assert!(urban > 5, "{urban} stations between buildings");
}
