//! Robust kernels: iteratively reweighted least squares weights w(r) for a residual r (m).

use std::fmt;
use std::str::FromStr;

/// M-estimator applied to the point-to-plane residuals.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RobustKernel {
    /// w = 1 (plain least squares).
    None,
    /// w = 1 for |r| ≤ δ, δ/|r| beyond.
    Huber { delta: f64 },
    /// w = 1 / (1 + (r/c)²).
    Cauchy { c: f64 },
}

impl RobustKernel {
    #[inline]
    pub fn weight(&self, r: f64) -> f64 {
        match *self {
            RobustKernel::None => 1.0,
            RobustKernel::Huber { delta } => {
                let a = r.abs();
                if a <= delta { 1.0 } else { delta / a }
            }
            RobustKernel::Cauchy { c } => 1.0 / (1.0 + (r / c) * (r / c)),
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        let scale = match *self {
            RobustKernel::None => return Ok(()),
            RobustKernel::Huber { delta } => delta,
            RobustKernel::Cauchy { c } => c,
        };
        if scale.is_finite() && scale > 0.0 {
            Ok(())
        } else {
            Err(format!("kernel scale must be finite and > 0, got {scale}"))
        }
    }
}

impl fmt::Display for RobustKernel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RobustKernel::None => write!(f, "none"),
            RobustKernel::Huber { delta } => write!(f, "huber:{delta}"),
            RobustKernel::Cauchy { c } => write!(f, "cauchy:{c}"),
        }
    }
}

/// Stored as its text form (`none`, `huber:0.1`), as in the CLI.
impl serde::Serialize for RobustKernel {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for RobustKernel {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// Parses `none`, `huber:DELTA` or `cauchy:C` (scales in metres).
impl FromStr for RobustKernel {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (name, arg) = match s.split_once(':') {
            Some((n, a)) => (n, Some(a)),
            None => (s, None),
        };
        let scale = |a: Option<&str>| -> Result<f64, String> {
            let a = a.ok_or_else(|| format!("kernel `{name}` needs a scale, e.g. `{name}:0.1`"))?;
            a.parse::<f64>()
                .map_err(|_| format!("kernel scale `{a}` is not a number"))
        };
        let kernel = match name.to_ascii_lowercase().as_str() {
            "none" if arg.is_none() => RobustKernel::None,
            "huber" => RobustKernel::Huber { delta: scale(arg)? },
            "cauchy" => RobustKernel::Cauchy { c: scale(arg)? },
            _ => {
                return Err(format!(
                    "unknown kernel `{s}` (none, huber:DELTA, cauchy:C)"
                ));
            }
        };
        kernel.validate()?;
        Ok(kernel)
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::RobustKernel;

    #[test]
    fn none_weighs_everything_one() {
        for r in [0.0, 1e-9, -0.5, 3.0, 1e6] {
            assert_eq!(RobustKernel::None.weight(r), 1.0);
        }
    }

    #[test]
    fn huber_is_one_inside_and_delta_over_r_outside() {
        let k = RobustKernel::Huber { delta: 0.1 };
        for r in [0.0, 0.05, -0.05, 0.1, -0.1] {
            assert_eq!(k.weight(r), 1.0, "r = {r}");
        }
        for r in [0.2, -0.2, 0.5, -4.0, 1e3] {
            let want = 0.1 / f64::abs(r);
            assert!((k.weight(r) - want).abs() < 1e-15, "r = {r}");
        }
        assert!((k.weight(0.4) - 0.25).abs() < 1e-15);
        // Continuous at |r| = δ.
        assert!((k.weight(0.1 + 1e-12) - 1.0).abs() < 1e-10);
    }

    #[test]
    fn cauchy_follows_its_formula() {
        let k = RobustKernel::Cauchy { c: 0.2 };
        assert_eq!(k.weight(0.0), 1.0);
        assert!((k.weight(0.2) - 0.5).abs() < 1e-15);
        assert!((k.weight(-0.2) - 0.5).abs() < 1e-15);
        assert!((k.weight(0.4) - 0.2).abs() < 1e-15);
        for r in [0.01, -0.07, 0.3, 2.0, -10.0] {
            let want = 1.0 / (1.0 + (r / 0.2) * (r / 0.2));
            assert!((k.weight(r) - want).abs() < 1e-15, "r = {r}");
        }
        // Monotone decreasing in |r|.
        assert!(k.weight(0.1) > k.weight(0.3) && k.weight(0.3) > k.weight(3.0));
    }

    #[test]
    fn parses_the_documented_forms() {
        assert_eq!("none".parse(), Ok(RobustKernel::None));
        assert_eq!("huber:0.1".parse(), Ok(RobustKernel::Huber { delta: 0.1 }));
        assert_eq!("cauchy:0.2".parse(), Ok(RobustKernel::Cauchy { c: 0.2 }));
        assert_eq!(
            "Huber:1e-2".parse(),
            Ok(RobustKernel::Huber { delta: 0.01 })
        );
        assert_eq!("NONE".parse(), Ok(RobustKernel::None));
    }

    #[test]
    fn rejects_malformed_kernels() {
        for s in [
            "huber",
            "cauchy",
            "huber:",
            "huber:-1",
            "huber:0",
            "cauchy:-0.2",
            "huber:x",
            "cauchy:0.2m",
            "huber:nan",
            "huber:inf",
            "tukey:1",
            "tukey",
            "none:1",
            "",
            "huber:0.1:2",
        ] {
            let got = s.parse::<RobustKernel>();
            assert!(got.is_err(), "`{s}` parsed as {got:?}");
        }
        let msg = "huber".parse::<RobustKernel>().unwrap_err();
        assert!(msg.contains("needs a scale"), "{msg}");
        let msg = "huber:x".parse::<RobustKernel>().unwrap_err();
        assert!(msg.contains("not a number"), "{msg}");
        let msg = "tukey:1".parse::<RobustKernel>().unwrap_err();
        assert!(msg.contains("unknown kernel"), "{msg}");
    }

    #[test]
    fn validate_rejects_bad_scales() {
        assert!(RobustKernel::None.validate().is_ok());
        assert!(RobustKernel::Huber { delta: 0.1 }.validate().is_ok());
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(RobustKernel::Huber { delta: bad }.validate().is_err());
            assert!(RobustKernel::Cauchy { c: bad }.validate().is_err());
        }
    }

    #[test]
    fn display_of_fixed_kernels() {
        assert_eq!(RobustKernel::None.to_string(), "none");
        assert_eq!(RobustKernel::Huber { delta: 0.1 }.to_string(), "huber:0.1");
        assert_eq!(RobustKernel::Cauchy { c: 2.0 }.to_string(), "cauchy:2");
    }

    proptest! {
        #[test]
        fn display_round_trips_through_from_str(
            scale in prop_oneof![1e-9f64..1e-3, 1e-3f64..10.0, 10.0f64..1e9],
            which in 0..3usize,
        ) {
            let kernel = match which {
                0 => RobustKernel::None,
                1 => RobustKernel::Huber { delta: scale },
                _ => RobustKernel::Cauchy { c: scale },
            };
            let text = kernel.to_string();
            prop_assert_eq!(text.parse::<RobustKernel>(), Ok(kernel), "{}", text);
        }
    }
}
