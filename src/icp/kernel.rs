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
