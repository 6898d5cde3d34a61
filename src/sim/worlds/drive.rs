//! How the ego vehicle drives each kind of stretch: the [`SpeedPlan`] of a world, drawn from its
//! own random stream (so the world itself does not change with it).
//!
//! | stretch | start     | cruise (m/s)             | accel / brake (m/s²) | events                          |
//! |---------|-----------|--------------------------|----------------------|---------------------------------|
//! | urban   | from rest | 8–13.5, new per block    | 1.0–2.5 / 1.5–3.0    | turns at ≤ √(1.5–2.5 m/s²·r); a stop 10 m before 45 % of junctions (≥ 1), 2–12 s |
//! | highway | cruising  | 11–18, new every 250–600 m | 0.3–0.8 / 0.3–0.9  | a slowdown to 5–9 m/s over 80–200 m (braking 0.8–1.5) on half the stretches |
//! | tunnel  | cruising  | 8–12.5, new every 200–500 m | 0.3–1.0 / 0.4–1.2 | —                               |
//! | open    | from rest | 4–10, new every 150–400 m | 0.5–1.5 / 0.5–2.0   | a stop at 30 % of the changes, 2–8 s |
//!
//! Every speed is within 0–25 m/s and every rate below 3 m/s²; the ceilings keep each world's
//! route ≥ 1000 frames at 10 Hz however the draws fall (e.g. 1.8 km of highway at ≤ 18 m/s).

use rand::RngExt;
use rand::rngs::Xoshiro256PlusPlus;

use crate::sim::speed::{LimitReason, SpeedLimit, SpeedPlan, Stop};

/// Which profile a stretch of route gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Style {
    Urban,
    Highway,
    Tunnel,
    Open,
}

/// A junction on an ego path: where the path crosses the other street's centreline (m along
/// the path) and, for a turn, the arc `[from, to]` and its radius (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Junction {
    pub s: f64,
    pub turn: Option<Turn>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Turn {
    pub from: f64,
    pub to: f64,
    pub radius: f64,
}

/// A stretch of route `[from, to]` (m along the route) driven in one style.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Stretch {
    pub style: Style,
    pub from: f64,
    pub to: f64,
    pub junctions: Vec<Junction>,
}

/// Where the vehicle stops before a junction: behind the crossing street's kerb (m before the
/// crossing centreline; streets are 14 m wide).
const STOP_BACK: f64 = 10.0;
/// Never a stop this close to the start of a stretch (m).
const STOP_KEEP_OUT: f64 = 30.0;

/// Consecutive cruise levels of highway, tunnel and open stretches differ by at least this (m/s).
const MIN_CHANGE: f64 = 2.0;

type Range = (f64, f64);

struct Rates {
    cruise: Range,
    accel: Range,
    decel: Range,
}

const URBAN: Rates = Rates {
    cruise: (8.0, 13.5),
    accel: (1.0, 2.5),
    decel: (1.5, 3.0),
};
const URBAN_LATERAL: Range = (1.5, 2.5);
const URBAN_STOP: f64 = 0.45;
const URBAN_WAIT: Range = (2.0, 12.0);

const HIGHWAY: Rates = Rates {
    cruise: (11.0, 18.0),
    accel: (0.3, 0.8),
    decel: (0.3, 0.9),
};
const HIGHWAY_LEVEL: Range = (250.0, 600.0);
const HIGHWAY_SLOWDOWN: Range = (5.0, 9.0);
const HIGHWAY_SLOWDOWN_LENGTH: Range = (80.0, 200.0);
/// Braking for a slowdown (traffic ahead) is firmer than for a change of cruise level.
const HIGHWAY_SLOWDOWN_DECEL: Range = (0.8, 1.5);

const TUNNEL: Rates = Rates {
    cruise: (8.0, 12.5),
    accel: (0.3, 1.0),
    decel: (0.4, 1.2),
};
const TUNNEL_LEVEL: Range = (200.0, 500.0);

const OPEN: Rates = Rates {
    cruise: (4.0, 10.0),
    accel: (0.5, 1.5),
    decel: (0.5, 2.0),
};
const OPEN_LEVEL: Range = (150.0, 400.0);
const OPEN_STOP: f64 = 0.3;
const OPEN_WAIT: Range = (2.0, 8.0);

fn draw(rng: &mut Xoshiro256PlusPlus, r: Range) -> f64 {
    rng.random_range(r.0..r.1)
}

fn limit(
    rng: &mut Xoshiro256PlusPlus,
    rates: &Rates,
    from: f64,
    to: f64,
    speed: f64,
    reason: LimitReason,
) -> SpeedLimit {
    SpeedLimit {
        from,
        to,
        speed,
        decel: draw(rng, rates.decel),
        accel: draw(rng, rates.accel),
        reason,
    }
}

fn stop(rng: &mut Xoshiro256PlusPlus, rates: &Rates, s: f64, wait: Range) -> Stop {
    Stop {
        s,
        wait: draw(rng, wait),
        decel: draw(rng, rates.decel),
        accel: draw(rng, rates.accel),
    }
}

/// The plan of a drive over `stretches` (in route order, tiling the route).
pub(super) fn plan(rng: &mut Xoshiro256PlusPlus, stretches: &[Stretch]) -> SpeedPlan {
    let mut limits = Vec::new();
    let mut stops = Vec::new();
    for stretch in stretches {
        match stretch.style {
            Style::Urban => urban(rng, stretch, &mut limits, &mut stops),
            Style::Highway => highway(rng, stretch, &mut limits),
            Style::Tunnel => levels(
                rng,
                stretch,
                &TUNNEL,
                TUNNEL_LEVEL,
                None,
                &mut limits,
                &mut stops,
            ),
            Style::Open => levels(
                rng,
                stretch,
                &OPEN,
                OPEN_LEVEL,
                Some((OPEN_STOP, OPEN_WAIT)),
                &mut limits,
                &mut stops,
            ),
        }
    }
    let (start_speed, start_accel) = match (stretches.first(), limits.first()) {
        (Some(s), Some(first)) if matches!(s.style, Style::Highway | Style::Tunnel) => {
            (first.speed, first.accel)
        }
        (Some(s), _) if s.style == Style::Open => (0.0, draw(rng, OPEN.accel)),
        _ => (0.0, draw(rng, URBAN.accel)),
    };
    SpeedPlan {
        start_speed,
        start_accel,
        limits,
        stops,
    }
}

/// A cruise level per block (between junctions), a limit over each turn, and stops before some
/// junctions (at least one).
fn urban(
    rng: &mut Xoshiro256PlusPlus,
    stretch: &Stretch,
    limits: &mut Vec<SpeedLimit>,
    stops: &mut Vec<Stop>,
) {
    let mut bounds = vec![stretch.from];
    bounds.extend(stretch.junctions.iter().map(|j| j.s));
    bounds.push(stretch.to);
    for w in bounds.windows(2) {
        let speed = draw(rng, URBAN.cruise);
        limits.push(limit(rng, &URBAN, w[0], w[1], speed, LimitReason::Cruise));
    }
    let mut planned = Vec::new();
    for j in &stretch.junctions {
        if let Some(turn) = j.turn {
            let speed = (draw(rng, URBAN_LATERAL) * turn.radius).sqrt();
            let (from, to) = (turn.from - 1.0, turn.to + 1.0);
            limits.push(limit(rng, &URBAN, from, to, speed, LimitReason::Turn));
        }
        let at = match j.turn {
            Some(turn) => (j.s - STOP_BACK).min(turn.from - 1.0),
            None => j.s - STOP_BACK,
        };
        let go = rng.random_bool(URBAN_STOP);
        if at > stretch.from + STOP_KEEP_OUT {
            planned.push((at, go));
        }
    }
    if !planned.is_empty() && planned.iter().all(|&(_, go)| !go) {
        let middle = planned.len() / 2;
        planned[middle].1 = true;
    }
    for (at, go) in planned {
        if go {
            stops.push(stop(rng, &URBAN, at, URBAN_WAIT));
        }
    }
}

/// Cruise levels every 250–600 m and, on half the stretches, a slowdown.
fn highway(rng: &mut Xoshiro256PlusPlus, stretch: &Stretch, limits: &mut Vec<SpeedLimit>) {
    levels(
        rng,
        stretch,
        &HIGHWAY,
        HIGHWAY_LEVEL,
        None,
        limits,
        &mut Vec::new(),
    );
    let (lo, hi) = (stretch.from + 200.0, stretch.to - 300.0);
    if hi > lo && rng.random_bool(0.5) {
        let from = rng.random_range(lo..hi);
        let to = from + draw(rng, HIGHWAY_SLOWDOWN_LENGTH);
        let speed = draw(rng, HIGHWAY_SLOWDOWN);
        limits.push(SpeedLimit {
            from,
            to,
            speed,
            decel: draw(rng, HIGHWAY_SLOWDOWN_DECEL),
            accel: draw(rng, HIGHWAY.accel),
            reason: LimitReason::Slowdown,
        });
    }
}

/// Cruise levels of `level` m each over the stretch, consecutive ones ≥ [`MIN_CHANGE`] apart;
/// with `stop_at_changes` = (probability, wait), a stop at some of the changes.
fn levels(
    rng: &mut Xoshiro256PlusPlus,
    stretch: &Stretch,
    rates: &Rates,
    level: Range,
    stop_at_changes: Option<(f64, Range)>,
    limits: &mut Vec<SpeedLimit>,
    stops: &mut Vec<Stop>,
) {
    let mut from = stretch.from;
    let mut previous = f64::NEG_INFINITY;
    while from < stretch.to {
        let mut to = from + draw(rng, level);
        if to > stretch.to - 0.5 * level.0 {
            to = stretch.to;
        }
        // A change of level is a change: at least MIN_CHANGE (the ranges are ≥ 4.5 m/s wide).
        let mut speed = draw(rng, rates.cruise);
        for _ in 0..16 {
            if (speed - previous).abs() >= MIN_CHANGE {
                break;
            }
            speed = draw(rng, rates.cruise);
        }
        previous = speed;
        limits.push(limit(rng, rates, from, to, speed, LimitReason::Cruise));
        if let Some((p, wait)) = stop_at_changes
            && to < stretch.to
            && rng.random_bool(p)
        {
            stops.push(stop(rng, rates, to, wait));
        }
        from = to;
    }
}
