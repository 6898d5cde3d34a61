//! Scales and ticks: the linear data → user-unit map, "nice" 1-2-5 tick steps, decade ticks for
//! log axes (positions in log10 space), tick labels, and ranges padded where all values agree.

/// Most ticks one axis ever gets, whatever the range (guards against runaway loops).
const MAX_TICKS: usize = 60;

/// A linear map from a data interval `[d0, d1]` onto a user-unit interval `[r0, r1]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Linear {
    pub d0: f64,
    pub d1: f64,
    pub r0: f64,
    pub r1: f64,
}

impl Linear {
    pub(crate) fn new(domain: (f64, f64), range: (f64, f64)) -> Self {
        Self {
            d0: domain.0,
            d1: domain.1,
            r0: range.0,
            r1: range.1,
        }
    }

    /// User units per data unit (negative for a flipped y axis).
    pub(crate) fn scale(&self) -> f64 {
        (self.r1 - self.r0) / (self.d1 - self.d0)
    }

    pub(crate) fn map(&self, v: f64) -> f64 {
        self.r0 + (v - self.d0) * self.scale()
    }
}

/// One labelled tick: its position in the axis domain (log10 of the value on a log axis).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Tick {
    pub at: f64,
    pub label: String,
}

/// An axis's ticks: labelled major ones and unlabelled minor ones.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Ticks {
    pub major: Vec<Tick>,
    pub minor: Vec<f64>,
}

/// `(lo, hi)` of the finite values, or `None` if there is none.
pub(crate) fn finite_range(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// `(lo, hi)` widened where it is empty or too narrow to tick: 10 % of |value| each side
/// (±1 around zero).
pub(crate) fn pad_range(lo: f64, hi: f64) -> (f64, f64) {
    let mid = 0.5 * lo + 0.5 * hi;
    if hi - lo > mid.abs() * 1e-12 && hi > lo {
        return (lo, hi);
    }
    let half = if mid.abs() > 1e-300 {
        mid.abs() * 0.1
    } else {
        1.0
    };
    (mid - half, mid + half)
}

/// The 1-2-5 step (1, 2 or 5 × 10ᵏ) nearest above `raw`.
pub(crate) fn nice_step(raw: f64) -> f64 {
    if !(raw.is_finite() && raw > 0.0) {
        return 1.0;
    }
    let magnitude = 10f64.powf(raw.log10().floor());
    let norm = raw / magnitude;
    let mantissa = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .find(|&m| norm <= m * (1.0 + 1e-9))
        .unwrap_or(10.0);
    mantissa * magnitude
}

/// The 1-2-5 step nearest `raw` (by ratio), so an axis gets about as many intervals as asked.
pub(crate) fn nearest_step(raw: f64) -> f64 {
    if !(raw.is_finite() && raw > 0.0) {
        return 1.0;
    }
    let magnitude = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * magnitude)
        .min_by(|a, b| (raw / a).ln().abs().total_cmp(&(raw / b).ln().abs()))
        .unwrap_or(magnitude)
}

/// Ticks for a linear axis *extended* to whole steps: about `target` intervals of a 1-2-5 step
/// covering `[lo, hi]`. Returns the extended domain and the ticks.
pub(crate) fn covering(lo: f64, hi: f64, target: usize) -> ((f64, f64), f64, Ticks) {
    let (lo, hi) = pad_range(lo, hi);
    let span = (hi - lo).min(f64::MAX);
    let step = widen(nearest_step(span / target.max(1) as f64), span);
    let k0 = (lo / step + 1e-9).floor();
    let k1 = (hi / step - 1e-9).ceil();
    let domain = (k0 * step, k1 * step);
    (domain, step, linear_ticks(domain.0, domain.1, step))
}

/// [`covering`], with one more step at an end the data would otherwise touch (within 3 % of the
/// span), so bars and histogram peaks do not run into the frame.
pub(crate) fn covering_with_headroom(lo: f64, hi: f64, target: usize) -> ((f64, f64), f64, Ticks) {
    let ((mut d0, mut d1), step, ticks) = covering(lo, hi, target);
    let near = 0.03 * (d1 - d0);
    let (grow_lo, grow_hi) = (lo < 0.0 && lo - d0 < near, hi > 0.0 && d1 - hi < near);
    if !(grow_lo || grow_hi) {
        return ((d0, d1), step, ticks);
    }
    if grow_lo {
        d0 -= step;
    }
    if grow_hi {
        d1 += step;
    }
    ((d0, d1), step, linear_ticks(d0, d1, step))
}

/// Ticks for a linear axis whose domain is fixed: the multiples of a 1-2-5 step inside
/// `[lo, hi]`, the step chosen for about `target` intervals (or given as `step`).
pub(crate) fn inside(lo: f64, hi: f64, target: usize, step: Option<f64>) -> (f64, Ticks) {
    let span = (hi - lo).min(f64::MAX);
    let step = step.unwrap_or_else(|| nearest_step(span / target.max(1) as f64));
    let step = if step.is_finite() && step > 0.0 {
        step
    } else {
        1.0
    };
    let step = widen(step, span);
    (step, linear_ticks(lo, hi, step))
}

/// `step` raised through the 1-2-5 sequence until `span` holds at most [`MAX_TICKS`] of it
/// (a bounded loop: a non-finite span keeps the last step).
fn widen(mut step: f64, span: f64) -> f64 {
    for _ in 0..64 {
        if span / step <= MAX_TICKS as f64 {
            break;
        }
        step = nice_step(step * 1.5);
    }
    step
}

/// Multiples of `step` in `[lo, hi]` (with a relative tolerance at both ends), labelled.
fn linear_ticks(lo: f64, hi: f64, step: f64) -> Ticks {
    let tol = step * 1e-6;
    let k0 = ((lo - tol) / step).ceil() as i64;
    let k1 = ((hi + tol) / step).floor() as i64;
    let major = (k0..=k1)
        .take(MAX_TICKS + 1)
        .map(|k| {
            let at = k as f64 * step;
            Tick {
                at,
                label: label(at, step),
            }
        })
        .collect();
    Ticks {
        major,
        minor: Vec::new(),
    }
}

/// A tick value as text with the decimals its step needs: `0.25`, `1200`, `−3` (a true minus
/// sign); `1.5×10⁻⁵`, `2×10⁶` for very small or very large values.
pub(crate) fn label(v: f64, step: f64) -> String {
    let step = step.abs();
    let v = if v.abs() < step * 1e-6 { 0.0 } else { v } + 0.0;
    if v == 0.0 {
        return "0".to_owned();
    }
    let step_exp = step.log10().floor() as i32;
    let v_exp = v.abs().log10().floor() as i32;
    if v_exp >= 6 || step_exp <= -5 {
        let digits = (v_exp - step_exp).clamp(0, 6) as usize;
        let sci = format!("{v:.digits$e}");
        let (mantissa, exp) = sci.split_once('e').unwrap_or((&sci, "0"));
        let power = power_of_ten(exp.parse().unwrap_or(0));
        return match mantissa {
            "1" => power,
            "-1" => format!("−{power}"),
            m => format!("{}×{power}", m.replace('-', "−")),
        };
    }
    let decimals = (-step_exp).max(0) as usize;
    format!("{v:.decimals$}").replace('-', "−")
}

/// `10ⁿ` with a superscript exponent.
pub(crate) fn power_of_ten(n: i32) -> String {
    const SUP: [char; 10] = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];
    let mut s = String::from("10");
    if n < 0 {
        s.push('⁻');
    }
    for d in n.unsigned_abs().to_string().bytes() {
        s.push(SUP[usize::from(d - b'0')]);
    }
    s
}

/// Ticks for a log axis whose domain `[lo_e, hi_e]` is in log10 units: decades (every
/// 2nd, 5th, … when there are many) labelled `10ⁿ`, with 2…9 × 10ⁿ as minor ticks. A domain
/// with fewer than two decades inside falls back to 1-2-5 × 10ⁿ and then to linear ticks on the
/// values themselves, so at least two labelled ticks appear whenever the range allows.
pub(crate) fn log(lo_e: f64, hi_e: f64, target: usize) -> Ticks {
    let tol = 1e-9;
    let e0 = (lo_e - tol).ceil() as i64;
    let e1 = (hi_e + tol).floor() as i64;
    let decades = (e1 - e0 + 1).max(0) as usize;
    let mut ticks = Ticks::default();
    if decades >= 2 {
        let every = nice_step(decades as f64 / target.max(1) as f64).max(1.0) as i64;
        for e in e0..=e1 {
            if e.rem_euclid(every) == 0 {
                let n = i32::try_from(e).unwrap_or(0);
                ticks.major.push(Tick {
                    at: e as f64,
                    label: power_of_ten(n),
                });
            }
        }
        if decades <= 12 && every == 1 {
            ticks.minor = minor_log(lo_e, hi_e);
        }
        return ticks;
    }
    // A narrow range: 1, 2, 5 × 10ⁿ, then plain linear ticks on the values.
    let candidates: Vec<f64> = (lo_e.floor() as i64..=hi_e.ceil() as i64)
        .flat_map(|e| [1.0, 2.0, 5.0].map(|m| m * 10f64.powi(e as i32)))
        .filter(|v| (lo_e - tol..=hi_e + tol).contains(&v.log10()))
        .collect();
    if candidates.len() >= 2 {
        ticks.major = candidates
            .into_iter()
            .map(|v| Tick {
                at: v.log10(),
                label: label(v, v),
            })
            .collect();
        ticks.minor = minor_log(lo_e, hi_e);
        return ticks;
    }
    let (v0, v1) = (10f64.powf(lo_e), 10f64.powf(hi_e));
    let (_, lin) = inside(v0, v1, target.min(5), None);
    ticks.major = lin
        .major
        .into_iter()
        .filter(|t| t.at > 0.0)
        .map(|t| Tick {
            at: t.at.log10(),
            label: t.label,
        })
        .collect();
    ticks
}

/// log10 of m × 10ⁿ (m = 2…9) inside `[lo_e, hi_e]`.
fn minor_log(lo_e: f64, hi_e: f64) -> Vec<f64> {
    (lo_e.floor() as i64..=hi_e.ceil() as i64)
        .flat_map(|e| (2..10).map(move |m| e as f64 + f64::from(m).log10()))
        .filter(|p| (lo_e..=hi_e).contains(p))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// m × 10ᵏ with m ∈ {1, 2, 5}.
    fn is_125(step: f64) -> bool {
        let m = step / 10f64.powf(step.log10().floor());
        [1.0, 2.0, 5.0, 10.0].iter().any(|c| (m - c).abs() < 1e-9)
    }

    #[test]
    fn nice_step_is_the_next_125_value() {
        for (raw, want) in [(0.9, 1.0), (1.0, 1.0), (1.3, 2.0), (2.5, 5.0), (7.0, 10.0)] {
            assert!((nice_step(raw) - want).abs() < 1e-12, "{raw}");
        }
        assert!((nice_step(0.013) - 0.02).abs() < 1e-15);
        assert!((nice_step(4200.0) - 5000.0).abs() < 1e-9);
        assert_eq!(nice_step(0.0), 1.0);
        assert_eq!(nice_step(f64::NAN), 1.0);
        for (raw, want) in [
            (0.246, 0.2),
            (0.4, 0.5),
            (1.4, 1.0),
            (1.5, 2.0),
            (8.0, 10.0),
        ] {
            assert!((nearest_step(raw) - want).abs() < 1e-12, "{raw}");
        }
    }

    #[test]
    fn covering_ticks_are_125_steps_spanning_the_range() {
        let ranges = [
            (0.0, 1.0),
            (0.0, 7.3),
            (-3.2, 14.9),
            (0.001, 0.0042),
            (1234.0, 98765.0),
            (-1e-7, 3e-7),
            (5.0, 5.0),
            (0.0, 0.0),
            (1e9, 1e9 + 1.0),
        ];
        for (lo, hi) in ranges {
            let ((d0, d1), step, ticks) = covering(lo, hi, 6);
            assert!(is_125(step), "{lo}..{hi}: step {step}");
            assert!(d0 <= lo && d1 >= hi, "{lo}..{hi}: domain {d0}..{d1}");
            let n = ticks.major.len();
            assert!((3..=MAX_TICKS + 1).contains(&n), "{lo}..{hi}: {n} ticks");
            assert!((ticks.major[0].at - d0).abs() < step * 1e-6);
            assert!((ticks.major[n - 1].at - d1).abs() < step * 1e-6);
            for w in ticks.major.windows(2) {
                assert!((w[1].at - w[0].at - step).abs() < step * 1e-6);
            }
        }
    }

    #[test]
    fn headroom_adds_a_step_only_where_the_data_touch() {
        let ((d0, d1), step, ticks) = covering_with_headroom(0.0, 30.0, 6);
        assert_eq!((d0, d1, step), (0.0, 35.0, 5.0));
        assert_eq!(ticks.major.last().unwrap().label, "35");
        let ((d0, d1), _, _) = covering_with_headroom(0.0, 27.0, 6);
        assert_eq!((d0, d1), (0.0, 30.0));
        let ((d0, d1), _, _) = covering_with_headroom(-2.0, 3.0, 6);
        assert_eq!((d0, d1), (-3.0, 4.0));
    }

    #[test]
    fn inside_ticks_stay_inside() {
        let (step, ticks) = inside(-12.3, 47.0, 6, None);
        assert_eq!(step, 10.0);
        let at: Vec<f64> = ticks.major.iter().map(|t| t.at).collect();
        assert_eq!(at, [-10.0, 0.0, 10.0, 20.0, 30.0, 40.0]);
        assert_eq!(ticks.major[1].label, "0");
    }

    #[test]
    fn labels_use_the_decimals_of_the_step() {
        assert_eq!(label(0.30000000000000004, 0.1), "0.3");
        assert_eq!(label(1200.0, 200.0), "1200");
        assert_eq!(label(-0.0, 1.0), "0");
        assert_eq!(label(-2.0, 1.0), "−2");
        assert_eq!(label(2.5e-5, 5e-6), "2.5×10⁻⁵");
        assert_eq!(label(-1e-6, 1e-6), "−10⁻⁶");
        assert_eq!(label(3e6, 1e6), "3×10⁶");
    }

    #[test]
    fn log_ticks_are_decades_with_minor_ticks() {
        let t = log(-3.2, 1.5, 8);
        let at: Vec<f64> = t.major.iter().map(|t| t.at).collect();
        assert_eq!(at, [-3.0, -2.0, -1.0, 0.0, 1.0]);
        assert_eq!(t.major[0].label, "10⁻³");
        assert_eq!(t.major[4].label, "10¹");
        assert!(t.minor.iter().all(|p| (-3.2..=1.5).contains(p)));
        assert!(t.minor.contains(&(2f64.log10())));
        // Twenty decades: every 2nd or 5th is labelled.
        let wide = log(-10.0, 10.0, 6);
        assert!(wide.major.len() <= 11, "{}", wide.major.len());
        // Narrower than a decade: still two labelled ticks.
        let narrow = log(0.1, 0.9, 6);
        assert!(narrow.major.len() >= 2, "{narrow:?}");
        let tiny = log(0.31, 0.33, 6);
        assert!(tiny.major.len() >= 2, "{tiny:?}");
    }

    #[test]
    fn pad_range_widens_equal_values() {
        let (lo, hi) = pad_range(2.0, 2.0);
        assert!((lo - 1.8).abs() < 1e-12 && (hi - 2.2).abs() < 1e-12);
        assert_eq!(pad_range(0.0, 0.0), (-1.0, 1.0));
        assert_eq!(pad_range(1.0, 3.0), (1.0, 3.0));
        assert_eq!(
            finite_range([f64::NAN, 3.0, -1.0, f64::INFINITY]),
            Some((-1.0, 3.0))
        );
        assert_eq!(finite_range([f64::NAN]), None);
    }
}
