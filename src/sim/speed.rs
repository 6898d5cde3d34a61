//! Speed profiles: how fast the vehicle drives along its route, as a function of time.
//!
//! A [`SpeedPlan`] states the constraints of a drive in terms of the distance `s` along the route
//! (m): the speed at the start, speed limits over stretches `[from, to]` (cruise levels, turns),
//! and stops with a waiting time. [`SpeedProfile::plan`] turns it into the fastest motion that
//! keeps every limit while accelerating and braking at the rates each constraint names:
//!
//! ```text
//! w(s) = v(s)² = min over constraints j of w_j(s),
//! w_j(s) = c_j² + 2·decel_j·(from_j − s)   s < from_j   (braking to c_j by from_j)
//!          c_j²                            on [from_j, to_j]
//!          c_j² + 2·accel_j·(s − to_j)     s > to_j     (accelerating away from it)
//! ```
//!
//! (a stop is a limit of speed 0 on a single point; the start adds `v0² + 2·accel·s`). Each w_j is
//! piecewise linear in s, so their minimum is too, and v² linear in s is motion at *constant
//! acceleration* a = ½ dw/ds. The profile is therefore exactly a list of [`Segment`]s of constant
//! acceleration (plus waits at the stops), which `s(t)` integrates in closed form:
//! `s = s₀ + v₀τ + ½aτ²`. The acceleration of every segment is one of the constraints' rates, so
//! `|a| ≤ max rate` and `0 ≤ v ≤ max limit` hold by construction.

use serde::{Deserialize, Serialize};

/// The constraints of a drive, in distance along the route (m), speeds in m/s, rates in m/s².
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpeedPlan {
    /// Speed at s = 0 (an upper bound: a limit at the start may make it lower).
    pub start_speed: f64,
    /// Acceleration away from the start (> 0: 0 would cap the whole drive at `start_speed`).
    pub start_accel: f64,
    pub limits: Vec<SpeedLimit>,
    pub stops: Vec<Stop>,
}

/// Why a limit is there (for reading world.json).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LimitReason {
    /// The speed the driver keeps on this stretch.
    Cruise,
    /// A turn: lateral acceleration v²/r stays below a comfortable bound.
    Turn,
    /// Slow traffic ahead.
    Slowdown,
}

/// The speed stays ≤ `speed` on `[from, to]`; the vehicle brakes at `decel` to reach it and
/// accelerates at `accel` after it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SpeedLimit {
    pub from: f64,
    pub to: f64,
    pub speed: f64,
    pub decel: f64,
    pub accel: f64,
    pub reason: LimitReason,
}

/// The vehicle stops at `s`, waits `wait` seconds, and drives on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stop {
    pub s: f64,
    pub wait: f64,
    pub decel: f64,
    pub accel: f64,
}

/// From time `t` for `duration` s the vehicle is at `s + v·τ + ½·a·τ²` (τ = time − t), with
/// speed `v + a·τ`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    pub t: f64,
    pub s: f64,
    pub v: f64,
    pub a: f64,
    pub duration: f64,
}

impl Segment {
    fn end_time(&self) -> f64 {
        self.t + self.duration
    }

    fn distance(&self, t: f64) -> f64 {
        let tau = (t - self.t).clamp(0.0, self.duration);
        self.s + self.v * tau + 0.5 * self.a * tau * tau
    }

    fn speed(&self, t: f64) -> f64 {
        let tau = (t - self.t).clamp(0.0, self.duration);
        (self.v + self.a * tau).max(0.0)
    }
}

/// A planned drive over a route of `length` m: the plan, and the motion it gives, in time order.
/// Beyond its last segment the vehicle keeps its final speed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpeedProfile {
    pub length: f64,
    /// Time to drive the whole route (s).
    pub duration: f64,
    pub plan: SpeedPlan,
    pub segments: Vec<Segment>,
}

/// Positions closer than this are one (m).
const SAME_S: f64 = 1e-9;
/// Knots this close to a stop are moved onto it (m).
const SNAP: f64 = 1e-7;

/// One constraint as a convex piecewise-linear function of s: `w = c2` on `[from, to]`, rising
/// with slope `2·decel` before and `2·accel` after.
#[derive(Debug, Clone, Copy)]
struct Cone {
    from: f64,
    to: f64,
    c2: f64,
    decel: f64,
    accel: f64,
}

impl Cone {
    fn w(&self, s: f64) -> f64 {
        if s < self.from {
            self.c2 + 2.0 * self.decel * (self.from - s)
        } else if s > self.to {
            self.c2 + 2.0 * self.accel * (s - self.to)
        } else {
            self.c2
        }
    }

    /// Its three pieces as lines `w = α + β·s`.
    fn lines(&self) -> [(f64, f64); 3] {
        [
            (self.c2 + 2.0 * self.decel * self.from, -2.0 * self.decel),
            (self.c2, 0.0),
            (self.c2 - 2.0 * self.accel * self.to, 2.0 * self.accel),
        ]
    }
}

impl SpeedProfile {
    /// The fastest motion over `[0, length]` that keeps `plan` (see the module docs).
    pub fn plan(plan: SpeedPlan, length: f64) -> SpeedProfile {
        let mut cones = vec![Cone {
            from: 0.0,
            to: 0.0,
            c2: plan.start_speed.max(0.0).powi(2),
            decel: 0.0,
            accel: plan.start_accel,
        }];
        for l in &plan.limits {
            cones.push(Cone {
                from: l.from,
                to: l.to,
                c2: l.speed.max(0.0).powi(2),
                decel: l.decel,
                accel: l.accel,
            });
        }
        for stop in &plan.stops {
            cones.push(Cone {
                from: stop.s,
                to: stop.s,
                c2: 0.0,
                decel: stop.decel,
                accel: stop.accel,
            });
        }
        let w = |s: f64| {
            cones
                .iter()
                .map(|c| c.w(s))
                .fold(f64::INFINITY, f64::min)
                .max(0.0)
        };

        // Breakpoints of the envelope: every cone's own corners and every crossing of two lines.
        let mut knots = vec![0.0, length];
        for c in &cones {
            knots.extend([c.from, c.to]);
        }
        let lines: Vec<(f64, f64)> = cones.iter().flat_map(|c| c.lines()).collect();
        for (i, &(a1, b1)) in lines.iter().enumerate() {
            for &(a2, b2) in &lines[i + 1..] {
                if (b1 - b2).abs() > 1e-12 {
                    knots.push((a2 - a1) / (b1 - b2));
                }
            }
        }
        knots.retain(|s| s.is_finite() && (0.0..=length).contains(s));
        // −0 (a crossing at the start) would read oddly in world.json.
        knots.iter_mut().for_each(|k| *k += 0.0);
        // A stop is a knot at exactly its position (where w is exactly 0), whatever rounding
        // put a crossing a hair off it.
        for k in knots.iter_mut() {
            if let Some(stop) = plan.stops.iter().find(|p| (p.s - *k).abs() < SNAP) {
                *k = stop.s;
            }
        }
        knots.sort_by(f64::total_cmp);
        knots.dedup_by(|a, b| (*a - *b).abs() < SAME_S);
        let mut points: Vec<(f64, f64)> = knots.iter().map(|&s| (s, w(s))).collect();
        // Drop knots where the envelope runs straight on (same slope either side).
        let mut k = 1;
        while k + 1 < points.len() {
            let ((s0, w0), (s1, w1), (s2, w2)) = (points[k - 1], points[k], points[k + 1]);
            let (m0, m1) = ((w1 - w0) / (s1 - s0), (w2 - w1) / (s2 - s1));
            let is_stop = w1 == 0.0 && plan.stops.iter().any(|p| (p.s - s1).abs() < SAME_S);
            if (m0 - m1).abs() < 1e-9 && !is_stop {
                points.remove(k);
            } else {
                k += 1;
            }
        }

        let mut segments = Vec::with_capacity(points.len());
        let mut t = 0.0;
        let wait_at = |s: f64, w: f64| -> f64 {
            if w > 0.0 {
                return 0.0;
            }
            plan.stops
                .iter()
                .filter(|p| (p.s - s).abs() < SAME_S)
                .map(|p| p.wait.max(0.0))
                .sum()
        };
        if let Some(&(s0, w0)) = points.first() {
            let wait = wait_at(s0, w0);
            if wait > 0.0 {
                segments.push(still(t, s0, wait));
                t += wait;
            }
        }
        for pair in points.windows(2) {
            let ((s0, w0), (s1, w1)) = (pair[0], pair[1]);
            let (v0, v1) = (w0.sqrt(), w1.sqrt());
            let ds = s1 - s0;
            if v0 + v1 <= 0.0 {
                // Only where two stops coincide within the knot tolerance.
                continue;
            }
            let duration = 2.0 * ds / (v0 + v1);
            segments.push(Segment {
                t,
                s: s0,
                v: v0,
                a: (w1 - w0) / (2.0 * ds),
                duration,
            });
            t += duration;
            let wait = wait_at(s1, w1);
            if wait > 0.0 && s1 < length {
                segments.push(still(t, s1, wait));
                t += wait;
            }
        }
        SpeedProfile {
            length,
            duration: t,
            plan,
            segments,
        }
    }

    /// The segment in force at time `t` (the first before 0, the last after the end).
    fn segment(&self, t: f64) -> Option<&Segment> {
        let k = self.segments.partition_point(|g| g.end_time() <= t);
        self.segments.get(k).or(self.segments.last())
    }

    /// Distance along the route at time `t` (s), clamped to [0, ∞): beyond the last segment
    /// the vehicle keeps its final speed.
    pub fn distance_at_time(&self, t: f64) -> f64 {
        match self.segment(t) {
            None => 0.0,
            Some(g) if t > g.end_time() => g.distance(t) + g.speed(t) * (t - g.end_time()),
            Some(g) => g.distance(t),
        }
    }

    /// Speed at time `t` (m/s).
    pub fn speed_at_time(&self, t: f64) -> f64 {
        self.segment(t).map_or(0.0, |g| g.speed(t))
    }

    /// The first time the vehicle is at distance `s` (s); beyond the route, extrapolated at
    /// the final speed (∞ if that is 0).
    pub fn time_at_distance(&self, s: f64) -> f64 {
        let Some(last) = self.segments.last() else {
            return if s <= 0.0 { 0.0 } else { f64::INFINITY };
        };
        if s <= 0.0 {
            return 0.0;
        }
        let end = last.distance(last.end_time());
        if s >= end {
            let v = last.speed(last.end_time());
            return if s == end {
                last.end_time()
            } else if v > 0.0 {
                last.end_time() + (s - end) / v
            } else {
                f64::INFINITY
            };
        }
        // The first segment whose end reaches s.
        let k = self
            .segments
            .partition_point(|g| g.distance(g.end_time()) < s);
        let g = &self.segments[k.min(self.segments.len() - 1)];
        let d = s - g.s;
        // Solve ½aτ² + vτ − d = 0 for the smallest τ ≥ 0, stably.
        let tau = if g.a.abs() < 1e-12 {
            if g.v > 0.0 { d / g.v } else { 0.0 }
        } else {
            let disc = (g.v * g.v + 2.0 * g.a * d).max(0.0);
            2.0 * d / (g.v + disc.sqrt())
        };
        g.t + tau.clamp(0.0, g.duration)
    }

    /// The fastest and slowest speed and the largest |acceleration| of the profile.
    pub fn extremes(&self) -> (f64, f64, f64) {
        let (mut lo, mut hi, mut a) = (f64::INFINITY, 0.0f64, 0.0f64);
        for g in &self.segments {
            let end = g.speed(g.end_time());
            lo = lo.min(g.v).min(end);
            hi = hi.max(g.v).max(end);
            a = a.max(g.a.abs());
        }
        (lo.min(hi), hi, a)
    }
}

fn still(t: f64, s: f64, wait: f64) -> Segment {
    Segment {
        t,
        s,
        v: 0.0,
        a: 0.0,
        duration: wait,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cruise(from: f64, to: f64, speed: f64) -> SpeedLimit {
        SpeedLimit {
            from,
            to,
            speed,
            decel: 2.0,
            accel: 1.0,
            reason: LimitReason::Cruise,
        }
    }

    fn check_continuous(p: &SpeedProfile) {
        for w in p.segments.windows(2) {
            let (a, b) = (w[0], w[1]);
            assert!((a.end_time() - b.t).abs() < 1e-9, "{a:?} {b:?}");
            assert!((a.distance(a.end_time()) - b.s).abs() < 1e-6, "{a:?} {b:?}");
            assert!((a.speed(a.end_time()) - b.v).abs() < 1e-6, "{a:?} {b:?}");
        }
        let last = p.segments.last().unwrap();
        assert!((last.distance(last.end_time()) - p.length).abs() < 1e-6);
        assert!((last.end_time() - p.duration).abs() < 1e-9);
    }

    #[test]
    fn accelerates_cruises_brakes_waits_and_goes() {
        // From rest at 1 m/s² to 10 m/s (50 m, 10 s), cruise, brake at 2 m/s² to a stop at
        // 200 m (25 m, 5 s), wait 4 s, accelerate again to 10 m/s, cruise to 400 m.
        let plan = SpeedPlan {
            start_speed: 0.0,
            start_accel: 1.0,
            limits: vec![cruise(0.0, 400.0, 10.0)],
            stops: vec![Stop {
                s: 200.0,
                wait: 4.0,
                decel: 2.0,
                accel: 1.0,
            }],
        };
        let p = SpeedProfile::plan(plan, 400.0);
        check_continuous(&p);
        let expect = [
            (0.0, 1.0, 10.0),
            (10.0, 0.0, 12.5),
            (10.0, -2.0, 5.0),
            (0.0, 0.0, 4.0),
            (0.0, 1.0, 10.0),
            (10.0, 0.0, 15.0),
        ];
        assert_eq!(p.segments.len(), expect.len(), "{:?}", p.segments);
        for (g, (v, a, d)) in p.segments.iter().zip(expect) {
            assert!(
                (g.v - v).abs() < 1e-9 && (g.a - a).abs() < 1e-9 && (g.duration - d).abs() < 1e-9,
                "{g:?} vs {v} {a} {d}"
            );
        }
        assert!((p.duration - 56.5).abs() < 1e-9);
        assert!((p.distance_at_time(10.0) - 50.0).abs() < 1e-9);
        assert!((p.distance_at_time(29.0) - 200.0).abs() < 1e-9);
        assert!((p.distance_at_time(31.0) - 200.0).abs() < 1e-9);
        assert_eq!(p.speed_at_time(30.0), 0.0);
        assert!(
            (p.distance_at_time(66.5) - 500.0).abs() < 1e-9,
            "extrapolated"
        );
        assert_eq!(p.distance_at_time(-1.0), 0.0);
        for t in [0.0, 3.0, 10.0, 20.0, 27.5, 33.0, 38.0, 56.5] {
            let s = p.distance_at_time(t);
            let back = p.time_at_distance(s);
            assert!((p.distance_at_time(back) - s).abs() < 1e-6, "t {t}");
        }
        // The first time at the stop is when it arrives, not when it leaves.
        assert!((p.time_at_distance(200.0) - 27.5).abs() < 1e-9);
        let (lo, hi, a) = p.extremes();
        assert_eq!((lo, hi), (0.0, 10.0));
        assert!((a - 2.0).abs() < 1e-12);
    }

    #[test]
    fn a_short_fast_stretch_is_never_reached_and_a_turn_is_entered_slowly() {
        let plan = SpeedPlan {
            start_speed: 8.0,
            start_accel: 1.0,
            limits: vec![
                cruise(0.0, 100.0, 8.0),
                cruise(100.0, 110.0, 20.0),
                cruise(110.0, 300.0, 8.0),
                SpeedLimit {
                    reason: LimitReason::Turn,
                    ..cruise(200.0, 220.0, 4.0)
                },
            ],
            stops: vec![],
        };
        let p = SpeedProfile::plan(plan, 300.0);
        check_continuous(&p);
        let (lo, hi, a) = p.extremes();
        assert!(lo >= 4.0 - 1e-9 && hi <= 20.0, "{lo} {hi}");
        assert!(a <= 2.0 + 1e-12);
        // In the fast stretch: at most √(64 + 2·1·10) on leaving it, braking at 2 after it.
        assert!(p.speed_at_time(p.time_at_distance(110.0)) <= (64.0f64 + 20.0).sqrt() + 1e-9);
        let t = p.time_at_distance(210.0);
        assert!((p.speed_at_time(t) - 4.0).abs() < 1e-9);
        // Braking for the turn starts (64 − 16)/(2·2) = 12 m before it.
        let t = p.time_at_distance(187.0);
        assert!((p.speed_at_time(t) - 8.0).abs() < 1e-9);
        let t = p.time_at_distance(194.0);
        assert!(p.speed_at_time(t) < 8.0);
    }
}
