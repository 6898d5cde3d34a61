//! `urban`: a street grid (blocks 60–100 m) with building façades of varied setbacks (1–6 m
//! from the road edge) and heights (6–40 m), crossings at every corner, alleys between some
//! buildings, poles, trees and parked cars along the kerbs, raised pavements. The ego drives in
//! the right lane, east with turns north or south at some crossings.

use rand::RngExt;
use rand::rngs::Xoshiro256PlusPlus;

use super::Part;
use super::drive::{Junction, Style, Turn};
use super::movers::Lane;
use super::path::{P2, Polyline, add, along, fillet, left, norm, right, scale, sub, unit};
use super::shapes::{self, FacadeStyle, PAVEMENT};
use crate::sim::world::{Object, ObjectKind};

/// From a street's centreline to its kerb (m): two 3.5 m lanes and a parking lane each side.
const HALF_ROAD: f64 = 7.0;
/// The ego lane's (and the lanes of other cars') offset from the centreline (m).
const LANE: f64 = 1.75;
/// Radius of the ego's turns at crossings (m), on the lane.
const TURN_RADIUS: f64 = 12.0;
/// No parked cars, poles or trees this close to a block corner (m along the kerb).
const CORNER_KEEP_OUT: f64 = 12.0;
/// Street centreline spacing (m): blocks of 60–100 m between the kerbs.
const SPACING: (f64, f64) = (60.0 + 2.0 * HALF_ROAD, 100.0 + 2.0 * HALF_ROAD);
/// Rows of east–west streets; the route stays off the outermost ones.
const ROWS: usize = 6;
/// Blocks farther than this from the ego path are left out (m): out of sensor range.
const SIGHT: f64 = 140.0;
/// Moving cars per km of ego path.
const MOVERS_PER_KM: f64 = 20.0;

const FACADES: FacadeStyle = FacadeStyle {
    setback: (1.0, 6.0),
    depth: (10.0, 22.0),
    height: (6.0, 40.0),
    lot_width: (12.0, 35.0),
    empty: 0.12,
    alley: 0.25,
};

/// An urban part whose ego path is at least `min_length` m long.
pub(super) fn part(rng: &mut Xoshiro256PlusPlus, min_length: f64) -> Part {
    let mut ys = vec![0.0];
    spacing(rng, &mut ys, ROWS);
    let mut xs = vec![0.0];
    spacing(rng, &mut xs, 3);

    // Street-centreline corners of the route: east runs of 1–3 blocks, north or south 1–2.
    let mut row = rng.random_range(2..=3);
    let mut col = 1;
    let mut corners: Vec<P2> = vec![[0.5 * (xs[1] + xs[2]), ys[row]]];
    let mut length = 0.0;
    loop {
        col += rng.random_range(1..=3);
        spacing(rng, &mut xs, col + 3);
        let here = *corners.last().expect("a start");
        let end = 0.5 * (xs[col] + xs[col + 1]);
        if length + end - here[0] >= min_length {
            corners.push([end, ys[row]]);
            break;
        }
        length += xs[col] - here[0];
        corners.push([xs[col], ys[row]]);
        let choices: Vec<usize> = [row.wrapping_sub(2), row.wrapping_sub(1), row + 1, row + 2]
            .into_iter()
            .filter(|&r| (1..ROWS - 1).contains(&r))
            .collect();
        let next = choices[rng.random_range(0..choices.len())];
        length += (ys[next] - ys[row]).abs();
        row = next;
        corners.push([xs[col], ys[row]]);
    }
    let path = fillet(&lane_corners(&corners), TURN_RADIUS, 1.0);
    let line = Polyline::new(path.clone());

    let mut objects = Vec::new();
    for i in 0..xs.len() - 1 {
        for j in 0..ys.len() - 1 {
            let lo = [xs[i] + HALF_ROAD, ys[j] + HALF_ROAD];
            let hi = [xs[i + 1] - HALF_ROAD, ys[j + 1] - HALF_ROAD];
            let centre = scale(add(lo, hi), 0.5);
            let half = scale(sub(hi, lo), 0.5);
            let reach = half[0].hypot(half[1]);
            if line.distance(centre) - reach > SIGHT {
                continue;
            }
            block(rng, lo, hi, &mut objects);
        }
    }

    let mut lanes = Vec::new();
    let (x0, x1) = (xs[0] - 100.0, xs[xs.len() - 1] + 100.0);
    let (y0, y1) = (ys[0] - 100.0, ys[ys.len() - 1] + 100.0);
    for &y in &ys {
        lanes.push(street_lane(rng, [x0, y - LANE], [x1, y - LANE]));
        lanes.push(street_lane(rng, [x1, y + LANE], [x0, y + LANE]));
    }
    for &x in &xs {
        lanes.push(street_lane(rng, [x + LANE, y0], [x + LANE, y1]));
        lanes.push(street_lane(rng, [x - LANE, y1], [x - LANE, y0]));
    }
    let x_range = super::x_extent(&objects, &path);
    Part {
        movers: (line.length() / 1000.0 * MOVERS_PER_KM).round() as usize,
        junctions: junctions(&corners, &xs, &ys, &line),
        objects,
        path,
        lanes,
        x_range,
        style: Style::Urban,
    }
}

/// The junctions the ego path `line` passes, in order: the interior `corners` (turns) and the
/// streets (`xs`, `ys` centrelines) its legs cross on the way.
fn junctions(corners: &[P2], xs: &[f64], ys: &[f64], line: &Polyline) -> Vec<Junction> {
    // A 90° fillet of radius r: its arc is r·π/2 long, centred where the path passes the corner.
    let half_arc = 0.25 * std::f64::consts::PI * TURN_RADIUS;
    let mut out = Vec::new();
    for (i, w) in corners.windows(2).enumerate() {
        let (a, b) = (w[0], w[1]);
        if i > 0 {
            let s = line.project(a).0;
            out.push(Junction {
                s,
                turn: Some(Turn {
                    from: s - half_arc,
                    to: s + half_arc,
                    radius: TURN_RADIUS,
                }),
            });
        }
        let between = |v: f64, p: f64, q: f64| v > p.min(q) + 1.0 && v < p.max(q) - 1.0;
        let mut crossings: Vec<P2> = if a[1] == b[1] {
            xs.iter()
                .filter(|&&x| between(x, a[0], b[0]))
                .map(|&x| [x, a[1]])
                .collect()
        } else {
            ys.iter()
                .filter(|&&y| between(y, a[1], b[1]))
                .map(|&y| [a[0], y])
                .collect()
        };
        crossings.sort_by(|p, q| norm(sub(*p, a)).total_cmp(&norm(sub(*q, a))));
        out.extend(crossings.into_iter().map(|c| Junction {
            s: line.project(c).0,
            turn: None,
        }));
    }
    out
}

/// Extends street positions `v` to `n` streets, 74–114 m apart.
fn spacing(rng: &mut Xoshiro256PlusPlus, v: &mut Vec<f64>, n: usize) {
    while v.len() < n {
        let last = v.last().copied().unwrap_or(0.0);
        v.push(last + rng.random_range(SPACING.0..SPACING.1));
    }
}

/// The right-lane corners for a path along street centrelines that turns by right angles.
fn lane_corners(centre: &[P2]) -> Vec<P2> {
    let n = centre.len();
    let dirs: Vec<P2> = centre.windows(2).map(|w| unit(sub(w[1], w[0]))).collect();
    (0..n)
        .map(|i| {
            // Ends: offset from their leg; interior corners turn by 90°: from both legs.
            let before = if i > 0 { right(dirs[i - 1]) } else { [0.0; 2] };
            let after = if i + 1 < n { right(dirs[i]) } else { [0.0; 2] };
            along(centre[i], add(before, after), LANE)
        })
        .collect()
}

fn street_lane(rng: &mut Xoshiro256PlusPlus, a: P2, b: P2) -> Lane {
    Lane {
        line: Polyline::new(vec![a, b]),
        speed: rng.random_range(5.0..15.0),
    }
}

/// A block between kerbs `lo` and `hi`: a raised pavement, and along each of its four sides
/// façades, poles, trees and parked cars.
fn block(rng: &mut Xoshiro256PlusPlus, lo: P2, hi: P2, out: &mut Vec<Object>) {
    let centre = scale(add(lo, hi), 0.5);
    let half = scale(sub(hi, lo), 0.5);
    out.push(shapes::ground_box(
        centre,
        [1.0, 0.0],
        half,
        [0.0, 0.15],
        PAVEMENT,
        ObjectKind::Ground,
    ));
    // Counter-clockwise, so the block is on the left of each side.
    let sides = [
        (lo, [1.0, 0.0], hi[0] - lo[0]),
        ([hi[0], lo[1]], [0.0, 1.0], hi[1] - lo[1]),
        (hi, [-1.0, 0.0], hi[0] - lo[0]),
        ([lo[0], hi[1]], [0.0, -1.0], hi[1] - lo[1]),
    ];
    let mut buildings = Vec::new();
    for &(corner, dir, length) in &sides {
        // Keep the corner clear for the crossing street: façades start 1–6 m from it.
        let (m0, m1) = (rng.random_range(1.0..6.0), rng.random_range(1.0..6.0));
        shapes::facade_row(
            rng,
            along(corner, dir, m0),
            dir,
            length - m0 - m1,
            &FACADES,
            &mut buildings,
        );
    }
    for &(corner, dir, length) in &sides {
        kerbside(rng, corner, dir, length, &buildings, out);
    }
    out.extend(buildings);
}

/// Poles, trees and parked cars along one kerb from `corner` along `dir` (the block, with its
/// `buildings`, on the left).
fn kerbside(
    rng: &mut Xoshiro256PlusPlus,
    corner: P2,
    dir: P2,
    length: f64,
    buildings: &[Object],
    out: &mut Vec<Object>,
) {
    let inward = left(dir);
    let room = |p: P2| {
        buildings
            .iter()
            .map(|b| shapes::footprint_distance(b, p))
            .fold(f64::INFINITY, f64::min)
    };
    let (first, last) = (CORNER_KEEP_OUT, length - CORNER_KEEP_OUT);
    // Poles on the pavement 0.5 m from the kerb.
    let mut poles = Vec::new();
    let mut u = first + rng.random_range(0.0..10.0);
    while u < last {
        let at = along(along(corner, dir, u), inward, 0.5);
        if room(at) > 0.5 {
            out.push(shapes::pole(rng, at));
            poles.push(u);
        }
        u += rng.random_range(25.0..40.0);
    }
    // Trees 2 m from the kerb, where the façades leave room for a crown.
    let mut u = first + rng.random_range(0.0..8.0);
    while u < last {
        let at = along(along(corner, dir, u), inward, 2.0);
        let crown = (room(at) - 0.3).min(1.8);
        let clear_of_poles = poles.iter().all(|&p| (p - u).abs() > crown + 0.5);
        if crown >= 1.0 && clear_of_poles && rng.random_bool(0.6) {
            out.extend(shapes::tree(rng, at, crown));
        }
        u += rng.random_range(8.0..14.0);
    }
    // Parked cars in the parking lane, 6 m slots.
    let mut u = first;
    while u + 6.0 < last {
        if rng.random_bool(0.4) {
            let at = along(
                along(corner, dir, u + 3.0 + rng.random_range(-0.4..0.4)),
                inward,
                -1.1,
            );
            out.push(shapes::car(rng, at, dir));
        }
        u += 6.0;
    }
}
