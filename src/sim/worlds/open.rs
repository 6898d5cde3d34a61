//! `open`: a nearly featureless flat lot the ego meanders across, with a few buildings, tree
//! clumps and low mounds all more than [`CLEAR`] m from its path.

use rand::RngExt;
use rand::rngs::Xoshiro256PlusPlus;

use super::Part;
use super::drive::Style;
use super::movers::Lane;
use super::path::{P2, Polyline, along, left, wavy};
use super::shapes;
use crate::sim::world::ObjectKind;

/// Nothing stands closer than this to the ego path (m).
const CLEAR: f64 = 40.0;
/// One distant object (a building or a clump of trees) per this many metres of path.
const OBJECT_EVERY: f64 = 130.0;
/// One low mound per this many metres of path.
const MOUND_EVERY: f64 = 350.0;
/// Moving cars per km of ego path (on the other side of an imaginary lane line, 3.5 m left).
const MOVERS_PER_KM: f64 = 4.0;

/// An open part about `length` m long.
pub(super) fn part(rng: &mut Xoshiro256PlusPlus, length: f64) -> Part {
    let path = wavy(rng, length, 40.0, (20.0, 50.0), (250.0, 400.0), 60.0, 2.0);
    let line = Polyline::new(path.clone());
    let total = line.length();
    let mut objects = Vec::new();

    // A spot `lateral` m to a random side of a random point of the path, kept only if it is
    // farther than CLEAR + `reach` from every point of the path.
    let spot = |rng: &mut Xoshiro256PlusPlus, s: f64, reach: f64| -> Option<P2> {
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let lateral = rng.random_range(CLEAR + reach + 5.0..CLEAR + reach + 70.0);
        let at = along(line.at(s), left(line.direction(s)), side * lateral);
        (line.distance(at) > CLEAR + reach).then_some(at)
    };
    let n = (total / OBJECT_EVERY).round() as usize;
    for k in 0..n {
        let building = rng.random_bool(0.5);
        let reach = if building { 22.0 } else { 12.0 };
        for _ in 0..20 {
            let s = total * (k as f64 + rng.random::<f64>()) / n as f64;
            let Some(at) = spot(rng, s, reach) else {
                continue;
            };
            if building {
                let half = [rng.random_range(6.0..15.0), rng.random_range(5.0..15.0)];
                let yaw: f64 = rng.random_range(0.0..std::f64::consts::FRAC_PI_2);
                let z = [0.0, rng.random_range(6.0..20.0)];
                let reflectivity = rng.random_range(0.3..0.5);
                objects.push(shapes::ground_box(
                    at,
                    [yaw.cos(), yaw.sin()],
                    half,
                    z,
                    reflectivity,
                    ObjectKind::Building,
                ));
            } else {
                for _ in 0..rng.random_range(2..=4) {
                    let offset = [rng.random_range(-6.0..6.0), rng.random_range(-6.0..6.0)];
                    objects.extend(shapes::tree(
                        rng,
                        [at[0] + offset[0], at[1] + offset[1]],
                        2.5,
                    ));
                }
            }
            break;
        }
    }
    for k in 0..(total / MOUND_EVERY).ceil() as usize {
        let (length, width): (f64, f64) =
            (rng.random_range(20.0..40.0), rng.random_range(10.0..20.0));
        let reach = 0.5 * length.hypot(width);
        let s = total * (k as f64 + rng.random::<f64>()) / (total / MOUND_EVERY).ceil();
        if let Some(at) = spot(rng, s, reach) {
            let yaw: f64 = rng.random_range(0.0..std::f64::consts::PI);
            objects.extend(shapes::mound(
                at,
                [yaw.cos(), yaw.sin()],
                length,
                width,
                rng.random_range(0.5..2.0),
            ));
        }
    }
    let lanes = vec![Lane {
        line: line.offset(3.5).reversed(),
        speed: rng.random_range(5.0..9.0),
    }];
    let mut x_range = super::x_extent(&objects, &path);
    x_range[0] = x_range[0].min(path[0][0] - CLEAR);
    Part {
        movers: (total / 1000.0 * MOVERS_PER_KM).round() as usize,
        objects,
        path,
        lanes,
        x_range,
        style: Style::Open,
        junctions: Vec::new(),
    }
}
