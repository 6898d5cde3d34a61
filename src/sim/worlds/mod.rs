//! The five synthetic worlds — `urban`, `tunnel`, `highway`, `open` and `mixed` — each built
//! deterministically from a seed: objects, an optional set of moving cars, and the route.
//!
//! Every world is assembled from *parts* (one per world, four in sequence for `mixed`). A part
//! is built in its own frame with its ego path entering and leaving heading +x, on a flat road
//! at z = 0; parts are chained along x with a straight connector, a ground slab (top at z = 0)
//! goes under everything, and the dense ego path is resampled every [`WAYPOINT_STEP`] m into the
//! route's waypoints (all at z_ground = 0; the route's Catmull-Rom curve follows them closely).
//!
//! | world   | speed  | route (seeds 1–30) | what is there                                      |
//! |---------|--------|--------------------|----------------------------------------------------|
//! | urban   | 10 m/s | 1.3–1.7 km         | street grid, façades, crossings, poles, trees, cars |
//! | tunnel  | 12 m/s | 1.3 km             | 1.2 km tunnel along +x, start 1 km before the exit  |
//! | highway | 15 m/s | 1.8 km             | guard rails, sparse signs, bridges, gentle curves   |
//! | open    | 8 m/s  | 1.25 km            | flat lot, a few objects > 40 m from the route       |
//! | mixed   | 12 m/s | 2.6–3.1 km         | urban → highway → tunnel → open                     |
//!
//! The speeds in the table are the constant speeds of [`WorldOptions::constant_speed`]. By
//! default a world's route is driven by a [`SpeedProfile`] instead — accelerating, braking, and
//! in `urban` stopping at junctions — drawn from its own random stream by [`drive`] (see there
//! for each world's figures) and recorded in the route (world.json).
//!
//! Every route holds ≥ 1000 frames at 10 Hz. Nothing but the ground comes within 3 m of the
//! sensor anywhere along a route; moving cars keep their footprint ≥ 2.5 m from it at all times.

mod drive;
mod highway;
mod movers;
mod open;
mod path;
mod shapes;
mod tunnel;
mod urban;

#[cfg(test)]
mod tests;

use std::fmt;
use std::str::FromStr;

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

use self::drive::{Junction, Stretch, Style};
use self::movers::Lane;
use self::path::{P2, Polyline, add, norm, sub};
use super::route::Route;
use super::speed::SpeedProfile;
use super::world::{Object, ObjectKind, Primitive, World};

/// Height of the sensor above the road (m), as on the KITTI car.
pub const SENSOR_HEIGHT: f64 = 1.73;

/// Spacing of the route's waypoints (m): 4–5 on each 12 m-radius urban turn.
pub const WAYPOINT_STEP: f64 = 5.0;

/// Gap between consecutive parts of a world (m of plain road).
const PART_GAP: f64 = 40.0;

/// Margin of the ground slab around the route (m); beyond the sensor's 120 m.
const GROUND_MARGIN: f64 = 250.0;

/// The worlds [`build`] can make.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum WorldKind {
    Urban,
    Tunnel,
    Highway,
    Open,
    Mixed,
}

impl WorldKind {
    pub const ALL: [WorldKind; 5] = [
        WorldKind::Urban,
        WorldKind::Tunnel,
        WorldKind::Highway,
        WorldKind::Open,
        WorldKind::Mixed,
    ];

    /// The lowercase name, as parsed by `FromStr`.
    pub fn name(self) -> &'static str {
        match self {
            WorldKind::Urban => "urban",
            WorldKind::Tunnel => "tunnel",
            WorldKind::Highway => "highway",
            WorldKind::Open => "open",
            WorldKind::Mixed => "mixed",
        }
    }

    /// The speed the vehicle drives at with [`WorldOptions::constant_speed`] (m/s).
    pub fn speed(self) -> f64 {
        match self {
            WorldKind::Urban => 10.0,
            WorldKind::Tunnel => 12.0,
            WorldKind::Highway => 15.0,
            WorldKind::Open => 8.0,
            WorldKind::Mixed => 12.0,
        }
    }
}

impl fmt::Display for WorldKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for WorldKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        WorldKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = WorldKind::ALL.iter().map(|k| k.name()).collect();
                format!("unknown world {s:?}: choose one of {}", names.join(", "))
            })
    }
}

/// Options of [`build`] beyond the kind and seed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WorldOptions {
    /// Add other cars driving at constant velocity (5–15 m/s) in lanes beside the ego's.
    pub moving_objects: bool,
    /// Drive the route at the world's constant [`WorldKind::speed`] (no speed profile), as
    /// before profiles existed: the same world, route and output as then.
    pub constant_speed: bool,
}

/// Seeds of the separate random streams (xor-ed into the world's seed).
const MOVER_STREAM: u64 = 0x6d6f_7669_6e67_6361;
const SPEED_STREAM: u64 = 0x7370_6565_645f_706c;

/// Builds a world; the same (kind, seed, options) always give the same world. Moving cars and
/// the speed profile come from their own random streams, so switching either on or off leaves
/// the static world unchanged. Moving cars are placed clear of the ego as it drives its
/// profile, so with a profile they differ from those of a constant-speed drive.
pub fn build(kind: WorldKind, seed: u64, options: &WorldOptions) -> World {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let rng = &mut rng;
    let parts = match kind {
        WorldKind::Urban => vec![urban::part(rng, 1300.0)],
        WorldKind::Tunnel => vec![tunnel::part(rng, &tunnel::STANDALONE)],
        WorldKind::Highway => vec![highway::part(rng, 1800.0)],
        WorldKind::Open => vec![open::part(rng, 1250.0)],
        WorldKind::Mixed => vec![
            urban::part(rng, 500.0),
            highway::part(rng, 500.0),
            tunnel::part(rng, &tunnel::MIXED),
            open::part(rng, 400.0),
        ],
    };
    let (objects, path, lanes, mover_count, mut stretches) = chain(parts);

    let dense_length = Polyline::new(path.clone()).length();
    let line = Polyline::new(Polyline::new(path).resampled(WAYPOINT_STEP));
    let waypoints = line.points.iter().map(|p| [p[0], p[1], 0.0]).collect();
    let mut route = Route::new(waypoints, kind.speed(), SENSOR_HEIGHT);
    if !options.constant_speed {
        // Distances along the dense path to distances along the route's curve (they differ by
        // centimetres per turn: the curve cuts the corners of the 5 m resampling a little).
        let length = route.length();
        let k = length / dense_length;
        for (i, st) in stretches.iter_mut().enumerate() {
            st.from = if i == 0 { 0.0 } else { st.from * k };
            for j in &mut st.junctions {
                j.s *= k;
                if let Some(turn) = &mut j.turn {
                    turn.from *= k;
                    turn.to *= k;
                }
            }
        }
        for i in 0..stretches.len() {
            stretches[i].to = stretches.get(i + 1).map_or(length, |next| next.from);
        }
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ SPEED_STREAM);
        let plan = drive::plan(&mut rng, &stretches);
        route = route.with_profile(SpeedProfile::plan(plan, length));
    }
    let mut all = vec![ground(&line)];
    all.extend(objects);
    let movers = if options.moving_objects {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ MOVER_STREAM);
        movers::generate(&mut rng, &all, &route, &line, &lanes, mover_count)
    } else {
        Vec::new()
    };
    World {
        name: kind.name().to_string(),
        seed,
        objects: all,
        movers,
        route,
    }
}

/// One stretch of a world, in its own frame.
struct Part {
    pub objects: Vec<Object>,
    /// The ego lane (dense), entering and leaving heading +x.
    pub path: Vec<P2>,
    /// Where other cars may drive.
    pub lanes: Vec<Lane>,
    /// Everything lies within these x; the lane is clear from `x_range[0]` along +x to the
    /// path's start, and from its end to `x_range[1]`.
    pub x_range: [f64; 2],
    /// How many moving cars to aim for.
    pub movers: usize,
    /// How the ego drives this part, and its junctions (m along `path`).
    pub style: Style,
    pub junctions: Vec<Junction>,
}

impl Part {
    fn translated(self, t: P2) -> Part {
        Part {
            objects: self
                .objects
                .iter()
                .map(|o| Object {
                    primitive: o.primitive.translated([t[0], t[1], 0.0]),
                    ..*o
                })
                .collect(),
            path: self.path.iter().map(|&p| add(p, t)).collect(),
            lanes: self
                .lanes
                .iter()
                .map(|l| Lane {
                    line: l.line.translated(t),
                    speed: l.speed,
                })
                .collect(),
            x_range: [self.x_range[0] + t[0], self.x_range[1] + t[0]],
            movers: self.movers,
            style: self.style,
            junctions: self.junctions,
        }
    }
}

/// Places the parts one after the other along x, each path continuing the previous one's
/// lane: (objects, path, lanes, mover count, one stretch per part). A stretch starts where its
/// part's path does (m along the joined path; its `to` is left for the caller), so the
/// connector before a part belongs to the part before it.
fn chain(parts: Vec<Part>) -> (Vec<Object>, Vec<P2>, Vec<Lane>, usize, Vec<Stretch>) {
    let (mut objects, mut path, mut lanes, mut count) =
        (Vec::new(), Vec::<P2>::new(), Vec::new(), 0);
    let mut stretches = Vec::new();
    let mut length = 0.0;
    let mut x_end = None;
    for part in parts {
        let t = match (x_end, path.last()) {
            (Some(x_end), Some(&last)) => [
                x_end + PART_GAP - part.x_range[0],
                last[1] - part.path[0][1],
            ],
            _ => [0.0, 0.0],
        };
        let part = part.translated(t);
        x_end = Some(part.x_range[1]);
        if let Some(&last) = path.last() {
            length += norm(sub(part.path[0], last));
        }
        stretches.push(Stretch {
            style: part.style,
            from: length,
            to: f64::NAN,
            junctions: part
                .junctions
                .iter()
                .map(|j| Junction {
                    s: j.s + length,
                    turn: j.turn.map(|mut turn| {
                        turn.from += length;
                        turn.to += length;
                        turn
                    }),
                })
                .collect(),
        });
        length += Polyline::new(part.path.clone()).length();
        objects.extend(part.objects);
        path.extend(part.path);
        lanes.extend(part.lanes);
        count += part.movers;
    }
    (objects, path, lanes, count, stretches)
}

/// The ground: one slab with its top at z = 0 under the route and well beyond sensor range.
fn ground(line: &Polyline) -> Object {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &line.points {
        for i in 0..2 {
            lo[i] = lo[i].min(p[i] - GROUND_MARGIN);
            hi[i] = hi[i].max(p[i] + GROUND_MARGIN);
        }
    }
    Object {
        primitive: Primitive::Cuboid {
            center: [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), -1.0],
            half_extents: [0.5 * (hi[0] - lo[0]), 0.5 * (hi[1] - lo[1]), 1.0],
            yaw: 0.0,
        },
        reflectivity: shapes::ASPHALT,
        kind: ObjectKind::Ground,
    }
}

/// The x extent of a set of objects and a path (objects by a bounding circle).
fn x_extent(objects: &[Object], path: &[P2]) -> [f64; 2] {
    let mut r = [f64::INFINITY, f64::NEG_INFINITY];
    let mut take = |x: f64, radius: f64| {
        r[0] = r[0].min(x - radius);
        r[1] = r[1].max(x + radius);
    };
    for o in objects {
        match o.primitive {
            Primitive::Cuboid {
                center,
                half_extents: h,
                ..
            }
            | Primitive::TiltedCuboid {
                center,
                half_extents: h,
                ..
            } => take(center[0], (h[0] * h[0] + h[1] * h[1] + h[2] * h[2]).sqrt()),
            Primitive::Cylinder { base, radius, .. } => take(base[0], radius),
        }
    }
    for p in path {
        take(p[0], 0.0);
    }
    r
}
