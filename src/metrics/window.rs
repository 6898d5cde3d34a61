//! Per-window trajectory evaluation (DESIGN §4, paper §IV-D and Table III).
//!
//! The trajectory is cut into non-overlapping windows of `window` frames, `[0, w)`, `[w, 2w)`, …;
//! the last, partial window is kept when it has at least 2 poses (an RPE pair), otherwise
//! dropped. In each window the estimate slice is aligned at its own origin (its first pose onto
//! the reference's first pose: [`Alignment::Origin`] on the slice), then APE and RPE (delta 1
//! frame, pairs from the estimate) are computed, in translation and rotation. The summary is the
//! **unweighted mean over windows of each window's RMSE** — of APE translation (m), RPE
//! translation (m), APE rotation and RPE rotation (rad) — the paper's "averaged over windows".

use std::ops::Range;

use serde::Serialize;

use super::{Alignment, Delta, EvalError, PairsFrom, Statistics, align, ape, check_pair, rpe};
use crate::geometry::Se3;

/// Default window length (frames), the paper's.
pub const DEFAULT_WINDOW: usize = 200;

/// One window's statistics.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct WindowMetrics {
    /// First frame of the window.
    pub start: usize,
    /// Frames in the window (`window`, or fewer for the last).
    pub len: usize,
    pub ape_translation: Statistics,
    pub ape_rotation: Statistics,
    pub rpe_translation: Statistics,
    pub rpe_rotation: Statistics,
}

/// All windows and the means over them of each window's RMSE.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct WindowEvaluation {
    pub window: usize,
    pub windows: Vec<WindowMetrics>,
    /// Mean over windows of the APE translation RMSE (m).
    pub mean_ape_translation_rmse: f64,
    /// Mean over windows of the RPE translation RMSE (m).
    pub mean_rpe_translation_rmse: f64,
    /// Mean over windows of the APE rotation RMSE (rad).
    pub mean_ape_rotation_rmse: f64,
    /// Mean over windows of the RPE rotation RMSE (rad).
    pub mean_rpe_rotation_rmse: f64,
}

/// The windows of `n` frames: `[k·w, min((k+1)·w, n))`, the last one only if it has ≥ 2 frames.
pub fn window_ranges(n: usize, window: usize) -> Vec<Range<usize>> {
    if window == 0 {
        return Vec::new();
    }
    (0..n)
        .step_by(window)
        .map(|start| start..(start + window).min(n))
        .filter(|r| r.len() >= 2)
        .collect()
}

/// Evaluates every window (see the module docs). `window` ≥ 2; at least one window must exist.
pub fn evaluate_windows(
    reference: &[Se3],
    estimate: &[Se3],
    window: usize,
) -> Result<WindowEvaluation, EvalError> {
    if window < 2 {
        return Err(EvalError::InvalidArgument(format!(
            "window must be at least 2 frames, got {window}"
        )));
    }
    check_pair("per-window evaluation", reference, estimate, 2)?;
    let windows = window_ranges(reference.len(), window)
        .into_iter()
        .map(|range| {
            let (q, p) = (&reference[range.clone()], &estimate[range.clone()]);
            let aligned = align(q, p, Alignment::Origin, None)?.estimate;
            let a = ape(q, &aligned)?;
            let r = rpe(q, &aligned, Delta::Frames(1), PairsFrom::Estimate)?;
            Ok(WindowMetrics {
                start: range.start,
                len: range.len(),
                ape_translation: a.translation.stats,
                ape_rotation: a.rotation.stats,
                rpe_translation: r.translation.stats,
                rpe_rotation: r.rotation.stats,
            })
        })
        .collect::<Result<Vec<_>, EvalError>>()?;
    let mean =
        |f: fn(&WindowMetrics) -> f64| windows.iter().map(f).sum::<f64>() / windows.len() as f64;
    Ok(WindowEvaluation {
        window,
        mean_ape_translation_rmse: mean(|w| w.ape_translation.rmse),
        mean_rpe_translation_rmse: mean(|w| w.rpe_translation.rmse),
        mean_ape_rotation_rmse: mean(|w| w.ape_rotation.rmse),
        mean_rpe_rotation_rmse: mean(|w| w.rpe_rotation.rmse),
        windows,
    })
}

/// Improvement of `ours` over `fixed` in percent: `100·(fixed − ours)/fixed` (positive when ours
/// is smaller, i.e. better, for an error metric).
pub fn improvement_percent(fixed: f64, ours: f64) -> f64 {
    100.0 * (fixed - ours) / fixed
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Tangent;

    #[test]
    fn windows_split_and_keep_a_partial_tail_of_two() {
        let lens = |n, w| -> Vec<(usize, usize)> {
            window_ranges(n, w)
                .iter()
                .map(|r| (r.start, r.len()))
                .collect()
        };
        assert_eq!(lens(10, 5), vec![(0, 5), (5, 5)]);
        assert_eq!(lens(12, 5), vec![(0, 5), (5, 5), (10, 2)]);
        assert_eq!(
            lens(11, 5),
            vec![(0, 5), (5, 5)],
            "a 1-frame tail is dropped"
        );
        assert_eq!(lens(3, 200), vec![(0, 3)]);
        assert!(window_ranges(1, 200).is_empty());
        assert!(window_ranges(10, 0).is_empty());
    }

    #[test]
    fn each_window_is_aligned_at_its_own_origin() {
        // The estimate has a yaw drift per frame; per window the origin alignment removes the
        // accumulated drift, so every full window gives the same APE (the errors restart).
        let reference: Vec<Se3> = (0..25)
            .map(|i| Se3::exp(&Tangent::new(i as f64, 0.0, 0.0, 0.0, 0.0, 0.0)))
            .collect();
        let step = Se3::exp(&Tangent::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.002));
        let mut estimate = vec![Se3::identity()];
        for k in 1..25 {
            estimate.push(estimate[k - 1] * step);
        }
        let eval = evaluate_windows(&reference, &estimate, 10).unwrap();
        assert_eq!(eval.windows.len(), 3);
        assert_eq!((eval.windows[2].start, eval.windows[2].len), (20, 5));
        let (w0, w1) = (&eval.windows[0], &eval.windows[1]);
        assert!((w0.ape_translation.rmse - w1.ape_translation.rmse).abs() < 1e-9);
        assert!((w0.ape_rotation.max - 9.0 * 0.002).abs() < 1e-12);
        assert!((w1.rpe_rotation.mean - 0.002).abs() < 1e-12);
        assert_eq!(w0.ape_translation.min, 0.0);
        let mean: f64 = eval
            .windows
            .iter()
            .map(|w| w.ape_translation.rmse)
            .sum::<f64>()
            / 3.0;
        assert!((eval.mean_ape_translation_rmse - mean).abs() < 1e-15);
        assert!(matches!(
            evaluate_windows(&reference, &estimate, 1),
            Err(EvalError::InvalidArgument(_))
        ));
    }

    #[test]
    fn improvement() {
        assert_eq!(improvement_percent(2.0, 1.5), 25.0);
        assert_eq!(improvement_percent(2.0, 3.0), -50.0);
    }
}
