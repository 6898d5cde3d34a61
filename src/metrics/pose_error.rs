//! Absolute and relative pose errors, exactly as evo 1.38.1 (`metrics.APE`, `metrics.RPE`,
//! `filters.filter_pairs_by_index`, `filters.filter_pairs_by_path`).
//!
//! Two pose relations, both reported: `translation_part` ‖t(E)‖ (m) and `rotation_angle_rad`
//! |Log(R(E))| (rad, via [`rotation_angle`]).

use std::fmt;

use serde::Serialize;

use super::rotation::rotation_angle;
use super::{EvalError, Statistics, check_pair};
use crate::geometry::Se3;

/// The step between the two poses of an RPE pair.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "unit", content = "value", rename_all = "lowercase")]
pub enum Delta {
    /// Every `n`-th frame: pairs (0, n), (n, 2n), … (evo `--delta n --delta_unit f`).
    Frames(usize),
    /// Along the path: a pair ends at the first pose whose accumulated path length since the
    /// pair's start is ≥ d metres (evo `--delta d --delta_unit m`).
    Metres(f64),
}

impl fmt::Display for Delta {
    /// As evo writes it in its messages: `10 (frames)`, `100 (m)`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Delta::Frames(n) => write!(f, "{n} (frames)"),
            Delta::Metres(d) => write!(f, "{d} (m)"),
        }
    }
}

/// Which trajectory's poses choose the RPE pairs (matters for [`Delta::Metres`] only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PairsFrom {
    /// The (aligned) estimate: evo's default (`pairs_from_reference = False`).
    #[default]
    Estimate,
    /// The reference (evo `--pairs_from_reference`).
    Reference,
}

/// One pose relation's per-pair errors and their statistics.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorSeries {
    pub errors: Vec<f64>,
    pub stats: Statistics,
}

impl ErrorSeries {
    fn new(errors: Vec<f64>) -> Result<Self, EvalError> {
        let stats = Statistics::from_errors(&errors)?;
        Ok(Self { errors, stats })
    }
}

/// APE or RPE in both pose relations.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseErrors {
    /// ‖t(E)‖ per pose (APE) or pair (RPE), m.
    pub translation: ErrorSeries,
    /// Rotation angle of R(E) per pose or pair, rad.
    pub rotation: ErrorSeries,
    /// RPE: the `(i, j)` id pairs, in order; APE: `(i, i)`.
    pub pairs: Vec<(usize, usize)>,
}

/// Absolute pose error of `estimate` (P, already aligned) against `reference` (Q), pose for pose:
/// `E_i = Q_i⁻¹ P_i`. Translation: ‖p_i − q_i‖, evo's shortcut for ‖t(E_i)‖ (equal for exact
/// rotations; evo uses the positions and so do we). Rotation: the angle of `Q_iᵀ R_P,i`; evo forms
/// `P_i⁻¹ Q_i`, whose rotation block is this one's exact transpose, with the same angle.
pub fn ape(reference: &[Se3], estimate: &[Se3]) -> Result<PoseErrors, EvalError> {
    check_pair("APE", reference, estimate, 2)?;
    let translation = reference
        .iter()
        .zip(estimate)
        .map(|(q, p)| (p.translation - q.translation).norm())
        .collect();
    let rotation = reference
        .iter()
        .zip(estimate)
        .map(|(q, p)| rotation_angle(&(q.rotation.matrix().transpose() * p.rotation.matrix())))
        .collect();
    Ok(PoseErrors {
        translation: ErrorSeries::new(translation)?,
        rotation: ErrorSeries::new(rotation)?,
        pairs: (0..reference.len()).map(|i| (i, i)).collect(),
    })
}

/// Relative pose error over consecutive pairs (evo's default, not `--all_pairs`):
/// `E = (Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j)` for every pair of [`id_pairs`] on the poses `pairs_from` names.
/// Fails when the delta yields no pair (evo's message).
pub fn rpe(
    reference: &[Se3],
    estimate: &[Se3],
    delta: Delta,
    pairs_from: PairsFrom,
) -> Result<PoseErrors, EvalError> {
    check_pair("RPE", reference, estimate, 2)?;
    let pairs = id_pairs(
        match pairs_from {
            PairsFrom::Estimate => estimate,
            PairsFrom::Reference => reference,
        },
        delta,
    )?;
    let (translation, rotation) = pairs
        .iter()
        .map(|&(i, j)| {
            let q_rel = reference[i].inverse() * reference[j];
            let p_rel = estimate[i].inverse() * estimate[j];
            let e = q_rel.inverse() * p_rel;
            (e.translation.norm(), rotation_angle(e.rotation.matrix()))
        })
        .unzip();
    Ok(PoseErrors {
        translation: ErrorSeries::new(translation)?,
        rotation: ErrorSeries::new(rotation)?,
        pairs,
    })
}

/// Consecutive id pairs `(i, j)` a `delta` apart (evo `id_pairs_from_delta` with
/// `all_pairs = False`):
/// - [`Delta::Frames`]`(n)`: ids 0, n, 2n, … < len, paired neighbour to neighbour;
/// - [`Delta::Metres`]`(d)`: walking from pose 0, add ‖t_k − t_{k−1}‖; when the sum reaches ≥ d
///   the pose closes the pair and starts the next, and the sum restarts at 0.
///
/// No pair at all is an error, with evo's message.
pub fn id_pairs(poses: &[Se3], delta: Delta) -> Result<Vec<(usize, usize)>, EvalError> {
    let ids: Vec<usize> = match delta {
        Delta::Frames(0) => {
            return Err(EvalError::InvalidArgument(
                "delta must be at least 1 frame".into(),
            ));
        }
        Delta::Frames(n) => (0..poses.len()).step_by(n).collect(),
        Delta::Metres(d) if !(d.is_finite() && d >= 0.0) => {
            return Err(EvalError::InvalidArgument(format!(
                "delta must be a positive number of metres, got {d}"
            )));
        }
        Delta::Metres(d) => {
            let mut ids = vec![0];
            let mut current_path = 0.0;
            for (k, w) in poses.windows(2).enumerate() {
                current_path += (w[1].translation - w[0].translation).norm();
                if current_path >= d {
                    ids.push(k + 1);
                    current_path = 0.0;
                }
            }
            ids
        }
    };
    if poses.is_empty() || ids.len() < 2 {
        return Err(EvalError::NoPairs { delta });
    }
    Ok(ids.windows(2).map(|w| (w[0], w[1])).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Tangent;
    use nalgebra::Vector3;

    /// Positions along x at the given coordinates, identity rotations.
    fn line(xs: &[f64]) -> Vec<Se3> {
        xs.iter()
            .map(|&x| Se3::from_translation(Vector3::new(x, 0.0, 0.0)))
            .collect()
    }

    #[test]
    fn pairs_by_frames() {
        let poses = line(&[0.0; 7]);
        assert_eq!(
            id_pairs(&poses, Delta::Frames(1)).unwrap(),
            vec![(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 6)]
        );
        assert_eq!(
            id_pairs(&poses, Delta::Frames(3)).unwrap(),
            vec![(0, 3), (3, 6)]
        );
        // 7 poses, delta 4: ids 0, 4 → one pair; the tail (5, 6) is dropped as in evo.
        assert_eq!(id_pairs(&poses, Delta::Frames(4)).unwrap(), vec![(0, 4)]);
        let err = id_pairs(&poses, Delta::Frames(7)).unwrap_err();
        assert_eq!(
            err.to_string(),
            "delta = 7 (frames) produced an empty index list - try lower values or a less strict \
             tolerance"
        );
        assert!(matches!(
            id_pairs(&poses, Delta::Frames(0)),
            Err(EvalError::InvalidArgument(_))
        ));
    }

    #[test]
    fn pairs_by_path_length() {
        // Steps 1, 1, 0.5, 2, 0.4, 0.4, 0.4 m.
        let poses = line(&[0.0, 1.0, 2.0, 2.5, 4.5, 4.9, 5.3, 5.7]);
        // d = 2: 0→2 (2.0 ≥ 2, equality closes), 2→4 (2.5), 4→7 (1.2 never reaches): stops.
        assert_eq!(
            id_pairs(&poses, Delta::Metres(2.0)).unwrap(),
            vec![(0, 2), (2, 4)]
        );
        // d = 0.45: every step ≥ 0.45 closes a pair, the 0.4 m steps need two.
        assert_eq!(
            id_pairs(&poses, Delta::Metres(0.45)).unwrap(),
            vec![(0, 1), (1, 2), (2, 3), (3, 4), (4, 6)]
        );
        let err = id_pairs(&poses, Delta::Metres(100.0)).unwrap_err();
        assert_eq!(
            err.to_string(),
            "delta = 100 (m) produced an empty index list - try lower values or a less strict \
             tolerance"
        );
        assert!(id_pairs(&poses, Delta::Metres(-1.0)).is_err());
        assert!(id_pairs(&poses, Delta::Metres(f64::NAN)).is_err());
    }

    #[test]
    fn rpe_and_ape_of_a_hand_made_error() {
        // Reference moves 1 m along x per frame; the estimate 1.1 m and yaws 0.01 rad per frame.
        let reference = line(&[0.0, 1.0, 2.0, 3.0]);
        let step = Se3::exp(&Tangent::new(1.1, 0.0, 0.0, 0.0, 0.0, 0.01));
        let mut estimate = vec![Se3::identity()];
        for k in 1..4 {
            estimate.push(estimate[k - 1] * step);
        }
        let rpe = rpe(&reference, &estimate, Delta::Frames(1), PairsFrom::Estimate).unwrap();
        // E = (Q_rel)⁻¹ P_rel = [R(0.01), t(step) − (1, 0, 0)]: the same every pair.
        let e = Se3::from_translation(Vector3::new(-1.0, 0.0, 0.0)) * step;
        for (&t, &r) in rpe.translation.errors.iter().zip(&rpe.rotation.errors) {
            assert!((t - e.translation.norm()).abs() < 1e-12);
            assert!((r - 0.01).abs() < 1e-12);
        }
        assert_eq!(rpe.pairs, vec![(0, 1), (1, 2), (2, 3)]);
        // APE: frame 2 has yawed 0.02 rad.
        let ape = ape(&reference, &estimate).unwrap();
        assert!((ape.rotation.errors[2] - 0.02).abs() < 1e-12);
        assert_eq!(ape.translation.errors[0], 0.0, "the first poses coincide");
        assert!(
            (ape.translation.errors[3]
                - (estimate[3].translation - reference[3].translation).norm())
            .abs()
                < 1e-15
        );
    }

    #[test]
    fn pairs_from_reference_uses_the_reference_path() {
        // The reference travels 1 m per frame, the estimate 3 m: 2-m pairs differ.
        let reference = line(&[0.0, 1.0, 2.0, 3.0, 4.0]);
        let estimate = line(&[0.0, 3.0, 6.0, 9.0, 12.0]);
        let d = Delta::Metres(2.0);
        let by_est = rpe(&reference, &estimate, d, PairsFrom::Estimate).unwrap();
        let by_ref = rpe(&reference, &estimate, d, PairsFrom::Reference).unwrap();
        assert_eq!(by_est.pairs, vec![(0, 1), (1, 2), (2, 3), (3, 4)]);
        assert_eq!(by_ref.pairs, vec![(0, 2), (2, 4)]);
        assert!((by_ref.translation.stats.mean - 4.0).abs() < 1e-12);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let a = line(&[0.0, 1.0, 2.0]);
        assert_eq!(
            ape(&a, &a[..2]).unwrap_err(),
            EvalError::LengthMismatch {
                reference: 3,
                estimate: 2
            }
        );
        assert!(matches!(
            rpe(&a[..1], &a[..1], Delta::Frames(1), PairsFrom::Estimate),
            Err(EvalError::TooFewPoses { count: 1, .. })
        ));
        let mut bad = a.clone();
        bad[1].translation.y = f64::INFINITY;
        assert_eq!(
            ape(&a, &bad).unwrap_err(),
            EvalError::NonFinite {
                trajectory: "estimate",
                index: 1
            }
        );
        let mut skew = a.clone();
        skew[2].rotation =
            nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::identity() * 1.1);
        assert!(matches!(
            rpe(&skew, &a, Delta::Frames(1), PairsFrom::Estimate),
            Err(EvalError::NotARotation {
                trajectory: "reference",
                index: 2,
                ..
            })
        ));
    }
}
