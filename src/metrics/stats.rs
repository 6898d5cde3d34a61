//! Summary statistics of an error series, as evo's `PE.get_all_statistics` (numpy defaults).

use serde::Serialize;

use super::EvalError;

/// evo's statistics of an error series `e` (n values):
/// `rmse = √(Σe²/n)`, `mean`, `median` (mean of the two middle values when n is even), `std`
/// (population, numpy's default `ddof = 0`), `min`, `max`, `sse = Σe²`, and `count = n`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct Statistics {
    pub rmse: f64,
    pub mean: f64,
    pub median: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
    pub sse: f64,
    pub count: usize,
}

impl Statistics {
    /// The statistics of `errors`; an empty series is an error (numpy would give NaN).
    pub fn from_errors(errors: &[f64]) -> Result<Self, EvalError> {
        if errors.is_empty() {
            return Err(EvalError::InvalidArgument(
                "statistics of an empty error series".into(),
            ));
        }
        if let Some(i) = errors.iter().position(|e| !e.is_finite()) {
            return Err(EvalError::InvalidArgument(format!(
                "error {i} of the series is not finite ({})",
                errors[i]
            )));
        }
        let n = errors.len() as f64;
        let sse: f64 = errors.iter().map(|e| e * e).sum();
        let mean = errors.iter().sum::<f64>() / n;
        let var = errors.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / n;
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        let mid = sorted.len() / 2;
        let median = if sorted.len() % 2 == 1 {
            sorted[mid]
        } else {
            0.5 * (sorted[mid - 1] + sorted[mid])
        };
        Ok(Self {
            rmse: (sse / n).sqrt(),
            mean,
            median,
            std: var.sqrt(),
            min: sorted[0],
            max: sorted[sorted.len() - 1],
            sse,
            count: errors.len(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_statistics() {
        // e = [3, 1, 4, 1, 5]: Σe = 14, Σe² = 52, mean 2.8, var = 52/5 − 2.8² = 2.56.
        let s = Statistics::from_errors(&[3.0, 1.0, 4.0, 1.0, 5.0]).unwrap();
        assert_eq!(s.count, 5);
        assert!((s.sse - 52.0).abs() < 1e-12);
        assert!((s.rmse - (52.0f64 / 5.0).sqrt()).abs() < 1e-12);
        assert!((s.mean - 2.8).abs() < 1e-12);
        assert!((s.std - 1.6).abs() < 1e-12);
        assert_eq!((s.median, s.min, s.max), (3.0, 1.0, 5.0));
        // Even count: the median is the mean of the two middle values.
        let s = Statistics::from_errors(&[4.0, 1.0, 2.0, 10.0]).unwrap();
        assert_eq!(s.median, 3.0);
    }

    #[test]
    fn empty_or_non_finite_series_are_errors() {
        assert!(Statistics::from_errors(&[]).is_err());
        assert!(Statistics::from_errors(&[1.0, f64::NAN]).is_err());
    }
}
