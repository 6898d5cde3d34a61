//! The χ² distribution: CDF through the regularised lower incomplete gamma function, quantile by
//! safeguarded Newton iteration on it (exact to ~1e-12, not an approximation), and the NEES
//! consistency bounds built from it (Bar-Shalom, Li & Kirubarajan 2001, §5.4.2).

use super::EvalError;

/// P(X ≤ x) for X ~ χ²(dof): the regularised lower incomplete gamma P(dof/2, x/2).
/// 0 for x ≤ 0; NaN for dof ≤ 0 or non-finite input.
pub fn chi2_cdf(x: f64, dof: f64) -> f64 {
    if !(x.is_finite() && dof.is_finite()) || dof <= 0.0 {
        return f64::NAN;
    }
    if x <= 0.0 {
        return 0.0;
    }
    gamma_p(0.5 * dof, 0.5 * x)
}

/// The p-quantile of χ²(dof): the x with `chi2_cdf(x, dof) = p`, for 0 < p < 1 and dof > 0.
pub fn chi2_quantile(p: f64, dof: f64) -> Result<f64, EvalError> {
    if !(p > 0.0 && p < 1.0 && dof.is_finite() && dof > 0.0) {
        return Err(EvalError::InvalidArgument(format!(
            "χ² quantile needs 0 < p < 1 and dof > 0, got p = {p}, dof = {dof}"
        )));
    }
    // Bracket [lo, hi] with cdf(lo) < p ≤ cdf(hi); start from Wilson–Hilferty.
    let (mut lo, mut hi) = (0.0_f64, dof.max(1.0));
    while chi2_cdf(hi, dof) < p {
        lo = hi;
        hi *= 2.0;
    }
    let z = normal_quantile(p);
    let h = 2.0 / (9.0 * dof);
    let wh = dof * (1.0 - h + z * h.sqrt()).powi(3);
    let mut x = if wh > lo && wh < hi {
        wh
    } else {
        0.5 * (lo + hi)
    };
    let ln_norm = 0.5 * dof * std::f64::consts::LN_2 + ln_gamma(0.5 * dof);
    for _ in 0..200 {
        let f = chi2_cdf(x, dof) - p;
        if f < 0.0 {
            lo = x;
        } else {
            hi = x;
        }
        // χ² density: x^{k/2−1} e^{−x/2} / (2^{k/2} Γ(k/2)).
        let pdf = ((0.5 * dof - 1.0) * x.ln() - 0.5 * x - ln_norm).exp();
        let newton = x - f / pdf;
        let next = if newton > lo && newton < hi && pdf > 0.0 {
            newton
        } else {
            0.5 * (lo + hi)
        };
        if (next - x).abs() <= 1e-14 * x.max(1e-300) || hi - lo <= 1e-15 * hi {
            return Ok(next);
        }
        x = next;
    }
    Ok(x)
}

/// Two-sided `confidence` (e.g. 0.95) acceptance interval of the **mean** NEES of `runs`
/// independent runs of a `dof`-dimensional error: `runs · mean ~ χ²(runs·dof)` for a consistent
/// estimator, so the bounds are `χ²_{(1∓c)/2}(runs·dof) / runs`.
pub fn nees_bounds(dof: usize, runs: usize, confidence: f64) -> Result<(f64, f64), EvalError> {
    if dof == 0 || runs == 0 || !(confidence > 0.0 && confidence < 1.0) {
        return Err(EvalError::InvalidArgument(format!(
            "NEES bounds need dof ≥ 1, runs ≥ 1 and 0 < confidence < 1, got {dof}, {runs}, \
             {confidence}"
        )));
    }
    let k = (dof * runs) as f64;
    let tail = 0.5 * (1.0 - confidence);
    let m = runs as f64;
    Ok((
        chi2_quantile(tail, k)? / m,
        chi2_quantile(1.0 - tail, k)? / m,
    ))
}

/// ln Γ(a), a > 0: Lanczos (g = 7, 9 terms), relative error ~1e-15.
fn ln_gamma(a: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if a < 0.5 {
        // Reflection: Γ(a)Γ(1−a) = π / sin(πa).
        let pi = std::f64::consts::PI;
        return (pi / (pi * a).sin()).ln() - ln_gamma(1.0 - a);
    }
    let a = a - 1.0;
    let mut sum = C[0];
    for (i, &c) in C.iter().enumerate().skip(1) {
        sum += c / (a + i as f64);
    }
    let t = a + G + 0.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (a + 0.5) * t.ln() - t + sum.ln()
}

/// Regularised lower incomplete gamma P(a, x), a > 0, x > 0: the series for x < a + 1, else
/// 1 − Q(a, x) from Lentz's continued fraction (Numerical Recipes §6.2).
fn gamma_p(a: f64, x: f64) -> f64 {
    let ln_prefactor = -x + a * x.ln() - ln_gamma(a);
    if x < a + 1.0 {
        let (mut term, mut sum, mut n) = (1.0 / a, 1.0 / a, a);
        for _ in 0..100_000 {
            n += 1.0;
            term *= x / n;
            sum += term;
            if term.abs() < sum.abs() * 1e-17 {
                break;
            }
        }
        (sum * ln_prefactor.exp()).min(1.0)
    } else {
        const TINY: f64 = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / TINY;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..100_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < TINY {
                d = TINY;
            }
            c = b + an / c;
            if c.abs() < TINY {
                c = TINY;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-16 {
                break;
            }
        }
        (1.0 - ln_prefactor.exp() * h).max(0.0)
    }
}

/// Φ⁻¹(p), Acklam's rational approximation (relative error < 1.2e-9): only the starting point of
/// the χ² Newton iteration.
fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, rel: f64) -> bool {
        (a - b).abs() <= rel * b.abs()
    }

    #[test]
    fn quantiles_match_tables() {
        // (p, dof, value): scipy.stats.chi2.ppf (scipy 1.17).
        let cases = [
            (0.95, 6.0, 12.591_587_243_743_977),
            (0.95, 1.0, 3.841_458_820_694_124),
            (0.5, 2.0, 2.0 * std::f64::consts::LN_2),
            (0.975, 300.0, 349.874_468_829_915_26),
            (0.025, 300.0, 253.912_322_602_489_75),
            (0.99, 30.0, 50.892_181_311_517_07),
            (0.001, 3.0, 0.024_297_585_815_692_732),
            (0.05, 18.0, 9.390_455_080_688_984),
        ];
        for (p, dof, want) in cases {
            let got = chi2_quantile(p, dof).unwrap();
            assert!(
                close(got, want, 1e-10),
                "χ²_{p}({dof}) = {got}, want {want}"
            );
            assert!((chi2_cdf(got, dof) - p).abs() < 1e-12);
        }
        // The brief's table values, within 0.5%.
        assert!(close(chi2_quantile(0.975, 300.0).unwrap(), 349.87, 0.005));
        assert!(close(chi2_quantile(0.025, 300.0).unwrap(), 253.91, 0.005));
    }

    #[test]
    fn cdf_of_two_dof_is_exponential() {
        for x in [0.01, 0.5, 2.0, 10.0, 40.0] {
            assert!((chi2_cdf(x, 2.0) - (1.0 - (-0.5 * x).exp())).abs() < 1e-14);
        }
        assert_eq!(chi2_cdf(-1.0, 3.0), 0.0);
        assert!(chi2_cdf(1.0, 0.0).is_nan());
    }

    #[test]
    fn nees_bounds_for_fifty_runs_of_six_dof() {
        // runs·mean ~ χ²(300): [253.91, 349.87] / 50.
        let (lo, hi) = nees_bounds(6, 50, 0.95).unwrap();
        assert!(close(lo, 253.912_322_602_489_75 / 50.0, 1e-10));
        assert!(close(hi, 349.874_468_829_915_26 / 50.0, 1e-10));
        assert!(nees_bounds(0, 50, 0.95).is_err());
        assert!(chi2_quantile(1.0, 3.0).is_err());
    }
}
