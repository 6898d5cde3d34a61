//! `highway`: a dual carriageway with gentle curves (radius ≥ ~1.8 km) over flat open ground:
//! guard rails along both edges and a concrete barrier in the median, sparse signs, a bridge
//! every ~700 m, a few trees and low mounds far out on the verges. The ego drives in the right
//! lane of the +x carriageway.

use rand::RngExt;
use rand::rngs::Xoshiro256PlusPlus;

use super::Part;
use super::drive::Style;
use super::movers::Lane;
use super::path::{P2, Polyline, along, left, scale, wavy};
use super::shapes::{self, CONCRETE, METAL};
use crate::sim::world::{Object, ObjectKind};

/// Lateral offsets from the median's centre (m, left positive): 3.75 m lanes, 3 m shoulders.
const EGO: f64 = -7.125;
const SAME_WAY: f64 = -3.375;
const ONCOMING: [f64; 2] = [3.375, 7.125];
const RAIL: f64 = 12.5;
const SIGN: f64 = 15.5;
/// Bridges: half of the deck's length across the road, and the clearance below it (m).
const BRIDGE_HALF_SPAN: f64 = 26.0;
const BRIDGE_CLEARANCE: f64 = 6.0;
/// Guard-rail segments join every this many centreline points (5 m apart).
const RAIL_STRIDE: usize = 4;
/// Moving cars per km of ego path.
const MOVERS_PER_KM: f64 = 12.0;

/// A highway part about `length` m long (the ego path is a little longer: it curves).
pub(super) fn part(rng: &mut Xoshiro256PlusPlus, length: f64) -> Part {
    let centre = Polyline::new(wavy(
        rng,
        length,
        80.0,
        (15.0, 40.0),
        (600.0, 900.0),
        90.0,
        5.0,
    ));
    let total = centre.length();
    let mut objects = Vec::new();

    let rails = [
        (-RAIL, 0.15, 0.8, METAL),
        (0.0, 0.3, 0.9, CONCRETE),
        (RAIL, 0.15, 0.8, METAL),
    ];
    for (offset, half, height, reflectivity) in rails {
        let line = centre.offset(offset);
        let mut joints: Vec<P2> = line.points.iter().step_by(RAIL_STRIDE).copied().collect();
        if !(line.points.len() - 1).is_multiple_of(RAIL_STRIDE) {
            joints.push(*line.points.last().expect("points"));
        }
        for w in joints.windows(2) {
            let rail = shapes::segment_box(
                w[0],
                w[1],
                half,
                [0.0, height],
                reflectivity,
                ObjectKind::GuardRail,
            );
            objects.push(rail);
        }
    }

    let n_bridges = ((total / 700.0).round() as usize).max(1);
    let bridges: Vec<f64> = (0..n_bridges)
        .map(|k| total * (k as f64 + 0.5) / n_bridges as f64 + rng.random_range(-80.0..80.0))
        .collect();
    for &s in &bridges {
        bridge(centre.at(s), centre.direction(s), &mut objects);
    }
    let near_bridge = |s: f64, margin: f64| bridges.iter().any(|&b| (b - s).abs() < margin);

    let mut s = rng.random_range(100.0..250.0);
    while s < total - 50.0 {
        if !near_bridge(s, 60.0) {
            let (p, d) = (centre.at(s), centre.direction(s));
            // For the ego's carriageway on the right, or for the oncoming one on the left.
            let (lateral, travel) = if rng.random_bool(0.5) {
                (-SIGN, d)
            } else {
                (SIGN, scale(d, -1.0))
            };
            objects.extend(shapes::sign(along(p, left(d), lateral), travel));
        }
        s += rng.random_range(250.0..450.0);
    }

    let verge = |rng: &mut Xoshiro256PlusPlus, lateral: (f64, f64)| {
        let s = rng.random_range(0.0..total);
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let (p, d) = (centre.at(s), centre.direction(s));
        (
            s,
            along(p, left(d), side * rng.random_range(lateral.0..lateral.1)),
            d,
        )
    };
    for _ in 0..(total / 40.0) as usize {
        let (s, at, _) = verge(rng, (22.0, 70.0));
        if !near_bridge(s, 15.0) {
            objects.extend(shapes::tree(rng, at, 2.5));
        }
    }
    for _ in 0..(total / 300.0).ceil() as usize {
        let (_, at, d) = verge(rng, (45.0, 90.0));
        let (length, width) = (rng.random_range(30.0..60.0), rng.random_range(15.0..30.0));
        objects.extend(shapes::mound(
            at,
            d,
            length,
            width,
            rng.random_range(1.0..3.0),
        ));
    }

    let path = centre.offset(EGO).points;
    let lanes = vec![
        Lane {
            line: centre.offset(SAME_WAY),
            speed: rng.random_range(5.0..10.0),
        },
        Lane {
            line: centre.offset(ONCOMING[0]).reversed(),
            speed: rng.random_range(11.0..15.0),
        },
        Lane {
            line: centre.offset(ONCOMING[1]).reversed(),
            speed: rng.random_range(7.0..11.0),
        },
    ];
    let x_range = super::x_extent(&objects, &path);
    Part {
        movers: (total / 1000.0 * MOVERS_PER_KM).round() as usize,
        objects,
        path,
        lanes,
        x_range,
        style: Style::Highway,
        junctions: Vec::new(),
    }
}

/// An overpass across the road at `c` (road direction `d`): a 12 m wide deck with parapets on
/// three rows of pillars (median and beyond both rails) and two abutments.
fn bridge(c: P2, d: P2, out: &mut Vec<Object>) {
    let across = left(d);
    let (z0, z1) = (BRIDGE_CLEARANCE, BRIDGE_CLEARANCE + 1.2);
    let part = |c: P2, half: [f64; 2], z: [f64; 2]| {
        shapes::ground_box(c, d, half, z, CONCRETE, ObjectKind::Bridge)
    };
    out.push(part(c, [6.0, BRIDGE_HALF_SPAN], [z0, z1]));
    for a in [-5.8, 5.8] {
        out.push(part(
            along(c, d, a),
            [0.2, BRIDGE_HALF_SPAN],
            [z1, z1 + 1.0],
        ));
    }
    for lateral in [-(BRIDGE_HALF_SPAN - 1.0), BRIDGE_HALF_SPAN - 1.0] {
        out.push(part(along(c, across, lateral), [6.0, 1.0], [0.0, z0]));
    }
    for lateral in [-17.0, 0.0, 17.0] {
        for a in [-3.5, 3.5] {
            let at = along(along(c, across, lateral), d, a);
            out.push(shapes::cylinder(
                at,
                0.0,
                0.6,
                z0,
                CONCRETE,
                ObjectKind::Bridge,
            ));
        }
    }
}
