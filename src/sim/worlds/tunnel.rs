//! `tunnel`: a straight tunnel along +x with flat smooth walls, floor (the ground) and ceiling —
//! nothing inside breaks its symmetry along the axis, so ICP is degenerate along it (and only
//! along it). Portals with retaining walls at both ends; trees, poles, a few buildings and
//! mounds beyond the exit. The ego drives in the right lane, at y = −1.75 m exactly.

use rand::RngExt;
use rand::rngs::Xoshiro256PlusPlus;

use super::Part;
use super::drive::Style;
use super::movers::Lane;
use super::path::{P2, Polyline};
use super::shapes::{self, CONCRETE};
use crate::sim::world::{Object, ObjectKind};

/// Inner half width and height of the tunnel (m); its walls and ceiling are 0.5 m thick.
const HALF_WIDTH: f64 = 5.0;
const HEIGHT: f64 = 6.0;
const WALL: f64 = 0.5;
/// The ego lane (y) and the oncoming lane.
const EGO_Y: f64 = -1.75;
const ONCOMING_Y: f64 = 1.75;
/// Retaining walls beside the road outside each portal: three 20 m steps, at |y| = 8 m.
const RETAINING_Y: f64 = 8.0;
const RETAINING: [f64; 3] = [9.0, 6.0, 3.0];
/// Moving cars per km of ego path.
const MOVERS_PER_KM: f64 = 8.0;

/// Where the tunnel is and how the ego path runs through it.
pub(super) struct TunnelLayout {
    /// The tunnel spans x from 0 (entrance) to `length` (exit).
    pub length: f64,
    /// x of the path's start: inside (> 0) or before the entrance (< 0).
    pub start: f64,
    /// How far the path goes on beyond the exit (m).
    pub outside: f64,
}

/// The `tunnel` world: start 1 km before the exit, 300 m beyond it.
pub(super) const STANDALONE: TunnelLayout = TunnelLayout {
    length: 1200.0,
    start: 200.0,
    outside: 300.0,
};

/// The tunnel stretch of `mixed`: in through the entrance, out through the exit.
pub(super) const MIXED: TunnelLayout = TunnelLayout {
    length: 600.0,
    start: -80.0,
    outside: 150.0,
};

pub(super) fn part(rng: &mut Xoshiro256PlusPlus, layout: &TunnelLayout) -> Part {
    let len = layout.length;
    let tunnel = |c: P2, half: [f64; 2], z: [f64; 2]| {
        shapes::ground_box(c, [1.0, 0.0], half, z, CONCRETE, ObjectKind::Tunnel)
    };
    let side = HALF_WIDTH + 0.5 * WALL;
    let mut objects = vec![
        tunnel(
            [0.5 * len, side],
            [0.5 * len, 0.5 * WALL],
            [-0.5, HEIGHT + WALL],
        ),
        tunnel(
            [0.5 * len, -side],
            [0.5 * len, 0.5 * WALL],
            [-0.5, HEIGHT + WALL],
        ),
        tunnel(
            [0.5 * len, 0.0],
            [0.5 * len, HALF_WIDTH + WALL],
            [HEIGHT, HEIGHT + WALL],
        ),
    ];
    // Portals: a 1 m thick façade around each opening, retaining walls beyond it.
    for (face, outward) in [(0.0, -1.0), (len, 1.0)] {
        let x = face + 0.5 * outward;
        let wing = 0.5 * (25.0 + HALF_WIDTH);
        objects.push(tunnel([x, wing], [0.5, 25.0 - wing], [-0.5, 12.0]));
        objects.push(tunnel([x, -wing], [0.5, 25.0 - wing], [-0.5, 12.0]));
        objects.push(tunnel([x, 0.0], [0.5, HALF_WIDTH], [HEIGHT, 12.0]));
        for (k, height) in RETAINING.into_iter().enumerate() {
            let xc = face + outward * (1.0 + 20.0 * k as f64 + 10.0);
            for y in [RETAINING_Y + 0.3, -RETAINING_Y - 0.3] {
                let wall = shapes::ground_box(
                    [xc, y],
                    [1.0, 0.0],
                    [10.0, 0.3],
                    [0.0, height],
                    CONCRETE,
                    ObjectKind::Wall,
                );
                objects.push(wall);
            }
        }
    }
    let end = len + layout.outside;
    outside(rng, len + 61.0, end + 120.0, &mut objects);

    let n = ((end - layout.start) / 5.0).ceil() as usize;
    let path: Vec<P2> = (0..=n)
        .map(|k| {
            [
                layout.start + (end - layout.start) * k as f64 / n as f64,
                EGO_Y,
            ]
        })
        .collect();
    let lanes = vec![Lane {
        line: Polyline::new(vec![
            [end + 300.0, ONCOMING_Y],
            [layout.start.min(0.0) - 300.0, ONCOMING_Y],
        ]),
        speed: rng.random_range(8.0..14.0),
    }];
    let x_range = super::x_extent(&objects, &path);
    Part {
        movers: ((end - layout.start) / 1000.0 * MOVERS_PER_KM).round() as usize,
        objects,
        path,
        lanes,
        x_range,
        style: Style::Tunnel,
        junctions: Vec::new(),
    }
}

/// The land beyond the exit, from `x0` to `x1`: poles along the road, trees, a few houses and
/// mounds.
fn outside(rng: &mut Xoshiro256PlusPlus, x0: f64, x1: f64, out: &mut Vec<Object>) {
    let side = |rng: &mut Xoshiro256PlusPlus| if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    let mut x = x0 + rng.random_range(0.0..20.0);
    while x < x1 {
        out.push(shapes::pole(rng, [x, 7.5]));
        let x_other = x + rng.random_range(0.0..20.0);
        out.push(shapes::pole(rng, [x_other, -7.5]));
        x += rng.random_range(35.0..50.0);
    }
    for _ in 0..((x1 - x0) / 12.0) as usize {
        let at = [
            rng.random_range(x0..x1),
            side(rng) * rng.random_range(11.0..50.0),
        ];
        out.extend(shapes::tree(rng, at, 2.5));
    }
    for _ in 0..((x1 - x0) / 80.0).ceil() as usize {
        let half = [rng.random_range(5.0..12.0), rng.random_range(4.0..9.0)];
        let at = [
            rng.random_range(x0..x1),
            side(rng) * rng.random_range(20.0 + half[1]..70.0),
        ];
        let z = [0.0, rng.random_range(5.0..15.0)];
        out.push(shapes::ground_box(
            at,
            [1.0, 0.0],
            half,
            z,
            rng.random_range(0.3..0.5),
            ObjectKind::Building,
        ));
    }
    for _ in 0..2 {
        let at = [
            rng.random_range(x0..x1),
            side(rng) * rng.random_range(40.0..70.0),
        ];
        let yaw: f64 = rng.random_range(0.0..std::f64::consts::PI);
        let (length, width) = (rng.random_range(20.0..40.0), rng.random_range(10.0..25.0));
        out.extend(shapes::mound(
            at,
            [yaw.cos(), yaw.sin()],
            length,
            width,
            rng.random_range(1.0..3.0),
        ));
    }
}
