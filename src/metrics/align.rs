//! Aligning an estimated trajectory to the reference, as evo 1.38.1 does
//! (`PosePath3D.align_origin`, `PosePath3D.align` with `geometry.umeyama_alignment`).
//!
//! Every alignment is one rigid transform `T = reference_from_estimate`, applied to the estimate
//! by left multiplication: `P_i ← T·P_i`.

use std::fmt;
use std::str::FromStr;

use nalgebra::{DMatrix, Matrix3, Rotation3, Vector3};
use serde::Serialize;

use super::{EvalError, check_pair};
use crate::geometry::Se3;

/// How the estimate is aligned before APE / RPE (evo_ape / evo_rpe flags in brackets).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Alignment {
    /// Used as given (evo's default).
    #[default]
    None,
    /// `T = Q₀·P₀⁻¹`: the estimate's first pose onto the reference's (`--align_origin`).
    Origin,
    /// SE(3) Umeyama on the positions, without scale (`--align`).
    Se3,
}

impl fmt::Display for Alignment {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Alignment::None => "none",
            Alignment::Origin => "origin",
            Alignment::Se3 => "se3",
        })
    }
}

impl FromStr for Alignment {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Alignment::None),
            "origin" => Ok(Alignment::Origin),
            "se3" => Ok(Alignment::Se3),
            other => Err(format!("unknown alignment '{other}' (none, origin, se3)")),
        }
    }
}

/// An aligned estimate and the transform that aligned it.
#[derive(Debug, Clone, PartialEq)]
pub struct Aligned {
    /// `T·P_i` for every estimated pose `P_i`.
    pub estimate: Vec<Se3>,
    /// `T` (identity for [`Alignment::None`]).
    pub reference_from_estimate: Se3,
}

/// Aligns `estimate` to `reference` (same length, ≥ 2 poses). `n_to_align` limits the SE(3)
/// fit to the first n poses (evo's `--n_to_align`; it does not affect the origin alignment).
pub fn align(
    reference: &[Se3],
    estimate: &[Se3],
    alignment: Alignment,
    n_to_align: Option<usize>,
) -> Result<Aligned, EvalError> {
    check_pair("alignment", reference, estimate, 2)?;
    let transform = match alignment {
        Alignment::None => Se3::identity(),
        Alignment::Origin => origin_alignment(reference, estimate)?,
        Alignment::Se3 => {
            let n = match n_to_align {
                None => estimate.len(),
                Some(n) if (1..=estimate.len()).contains(&n) => n,
                Some(n) => {
                    return Err(EvalError::InvalidArgument(format!(
                        "n_to_align = {n} is not in 1..={}",
                        estimate.len()
                    )));
                }
            };
            let x: Vec<Vector3<f64>> = estimate[..n].iter().map(|p| p.translation).collect();
            let y: Vec<Vector3<f64>> = reference[..n].iter().map(|p| p.translation).collect();
            umeyama(&x, &y)?
        }
    };
    let estimate = match alignment {
        Alignment::None => estimate.to_vec(),
        _ => estimate.iter().map(|p| transform * *p).collect(),
    };
    Ok(Aligned {
        estimate,
        reference_from_estimate: transform,
    })
}

/// `Q₀·P₀⁻¹` with `P⁻¹ = [Rᵀ, −Rᵀt]` (evo's `align_origin` and `se3_inverse`).
pub fn origin_alignment(reference: &[Se3], estimate: &[Se3]) -> Result<Se3, EvalError> {
    match (reference.first(), estimate.first()) {
        (Some(q0), Some(p0)) => Ok(*q0 * p0.inverse()),
        _ => Err(EvalError::TooFewPoses {
            what: "origin alignment",
            count: 0,
            needed: 1,
        }),
    }
}

/// Umeyama's least-squares rigid transform without scale (IEEE PAMI 1991, eqs. 34–43), the
/// `y_from_x` minimising `Σ ‖y_i − (R x_i + t)‖²`:
/// `Σ_xy = 1/n Σ (y_i − ȳ)(x_i − x̄)ᵀ = U D Vᵀ`, `R = U S Vᵀ` with `S = diag(1, 1, ±1)` making
/// det R = +1, `t = ȳ − R x̄`. Refuses (evo's `GeometryException`) when fewer than two singular
/// values of `Σ_xy` exceed machine epsilon.
pub fn umeyama(x: &[Vector3<f64>], y: &[Vector3<f64>]) -> Result<Se3, EvalError> {
    if x.len() != y.len() {
        return Err(EvalError::LengthMismatch {
            reference: y.len(),
            estimate: x.len(),
        });
    }
    if x.is_empty() {
        return Err(EvalError::TooFewPoses {
            what: "Umeyama alignment",
            count: 0,
            needed: 3,
        });
    }
    let n = x.len() as f64;
    let mean_x = x.iter().sum::<Vector3<f64>>() / n;
    let mean_y = y.iter().sum::<Vector3<f64>>() / n;
    let outer_sum: Matrix3<f64> = x
        .iter()
        .zip(y)
        .map(|(xi, yi)| (yi - mean_y) * (xi - mean_x).transpose())
        .sum();
    let cov = outer_sum * (1.0 / n);
    // A dynamic matrix on purpose: nalgebra's `Matrix3::svd` goes through the eigenvectors of
    // AᵀA, which squares the condition number (trajectories are flat: σ₃ ≪ σ₁); the dynamic
    // path is Golub–Kahan, as LAPACK's.
    let svd = DMatrix::from_column_slice(3, 3, cov.as_slice()).svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(EvalError::DegenerateAlignment);
    };
    let nonzero = svd
        .singular_values
        .iter()
        .filter(|&&d| d > f64::EPSILON)
        .count();
    if nonzero < 2 {
        return Err(EvalError::DegenerateAlignment);
    }
    let u = Matrix3::from_column_slice(u.as_slice());
    let v_t = Matrix3::from_column_slice(v_t.as_slice());
    let mut s = Matrix3::identity();
    if u.determinant() * v_t.determinant() < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let r = u * s * v_t;
    let t = mean_y - r * mean_x;
    Ok(Se3::new(Rotation3::from_matrix_unchecked(r), t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Tangent;

    fn path(n: usize) -> Vec<Se3> {
        (0..n)
            .map(|i| {
                let s = i as f64;
                Se3::exp(&Tangent::new(
                    2.0 * s,
                    (0.3 * s).sin() * 5.0,
                    0.1 * s,
                    0.01 * s,
                    0.05 * (0.2 * s).cos(),
                    0.03 * s,
                ))
            })
            .collect()
    }

    #[test]
    fn umeyama_recovers_a_known_transform() {
        let est = path(50);
        let t = Se3::exp(&Tangent::new(10.0, -3.0, 2.0, 0.2, -0.4, 1.3));
        let reference: Vec<Se3> = est.iter().map(|p| t * *p).collect();
        let aligned = align(&reference, &est, Alignment::Se3, None).unwrap();
        let m = aligned.reference_from_estimate.to_matrix() - t.to_matrix();
        assert!(m.amax() < 1e-10, "{m}");
        for (a, q) in aligned.estimate.iter().zip(&reference) {
            assert!((a.to_matrix() - q.to_matrix()).amax() < 1e-9);
        }
        // The first 5 poses suffice for noiseless data.
        let aligned = align(&reference, &est, Alignment::Se3, Some(5)).unwrap();
        assert!((aligned.reference_from_estimate.to_matrix() - t.to_matrix()).amax() < 1e-9);
    }

    #[test]
    fn umeyama_handles_a_reflection_in_the_svd() {
        // Planar points: Σ_xy has rank 2, and the sign of the third singular vector is arbitrary;
        // S must keep det R = +1.
        let x: Vec<Vector3<f64>> = (0..20)
            .map(|i| Vector3::new(i as f64, ((i * i) % 7) as f64, 0.0))
            .collect();
        let t = Se3::exp(&Tangent::new(1.0, 2.0, 3.0, 0.0, 0.0, 2.0));
        let y: Vec<Vector3<f64>> = x.iter().map(|p| t.rotation * p + t.translation).collect();
        let fit = umeyama(&x, &y).unwrap();
        assert!(fit.rotation.matrix().determinant() > 0.0);
        assert!((fit.to_matrix() - t.to_matrix()).amax() < 1e-10);
    }

    #[test]
    fn origin_alignment_puts_the_first_pose_on_the_reference() {
        let est = path(10);
        let t = Se3::exp(&Tangent::new(-4.0, 1.0, 0.5, 0.3, 0.1, -0.7));
        let reference: Vec<Se3> = est
            .iter()
            .enumerate()
            .map(|(i, p)| {
                t * *p * Se3::exp(&Tangent::new(0.01 * i as f64, 0.0, 0.0, 0.0, 0.0, 0.0))
            })
            .collect();
        let aligned = align(&reference, &est, Alignment::Origin, None).unwrap();
        assert!((aligned.estimate[0].to_matrix() - reference[0].to_matrix()).amax() < 1e-12);
        assert!((aligned.reference_from_estimate.to_matrix() - t.to_matrix()).amax() < 1e-12);
    }

    #[test]
    fn collinear_positions_are_degenerate() {
        let x: Vec<Vector3<f64>> = (0..10).map(|i| Vector3::new(i as f64, 0.0, 0.0)).collect();
        assert_eq!(umeyama(&x, &x), Err(EvalError::DegenerateAlignment));
        let est = path(4);
        assert!(matches!(
            align(&est, &est, Alignment::Se3, Some(0)),
            Err(EvalError::InvalidArgument(_))
        ));
        assert!(matches!(
            align(&est, &est[..3], Alignment::Se3, None),
            Err(EvalError::LengthMismatch { .. })
        ));
    }
}
