//! The rotation angle of a 3×3 block exactly as evo computes it (`lie_algebra.so3_log_angle`:
//! `scipy.spatial.transform.Rotation.from_matrix(R).as_rotvec()`, then its norm).
//!
//! scipy 1.17's `from_matrix` first projects a matrix onto SO(3) — the orthogonal polar factor
//! `U Vᵀ` of its SVD — unless `M Mᵀ` is already close to I (`isclose(M Mᵀ, I, rtol=1e-5,
//! atol=1e-12)`, elementwise), and then converts with Shepperd's method. Error matrices built
//! from text-rounded poses are orthonormal only to ~1e-7, so the projection changes small angles
//! in their 7th digit: it is reproduced here, with the same test and the same quaternion
//! formulas.

use nalgebra::Matrix3;

/// Rotation angle θ ∈ [0, π] (rad) of `m`, the angle of its nearest rotation (see the module
/// docs). NaN when `m` has no polar factor in SO(3) (det ≤ 0 or not finite), where scipy raises.
pub fn rotation_angle(m: &Matrix3<f64>) -> f64 {
    if !m.iter().all(|v| v.is_finite()) || m.determinant() <= 0.0 {
        return f64::NAN;
    }
    if scipy_is_orthogonal(m) {
        shepperd_angle(m)
    } else {
        match polar_rotation(m) {
            Some(r) => shepperd_angle(&r),
            None => f64::NAN,
        }
    }
}

/// scipy's test: every entry of `M Mᵀ` within `1e-12 + 1e-5·|I_ij|` of the identity's.
fn scipy_is_orthogonal(m: &Matrix3<f64>) -> bool {
    let gram = m * m.transpose();
    (0..3).all(|i| {
        (0..3).all(|j| {
            let target = if i == j { 1.0 } else { 0.0 };
            (gram[(i, j)] - target).abs() <= 1e-12 + 1e-5 * target
        })
    })
}

/// The orthogonal polar factor of `m` (= `U Vᵀ` of its SVD), by Newton's iteration
/// `X ← ½ (X + X⁻ᵀ)`, which converges quadratically (three steps from a KITTI-rounded matrix).
fn polar_rotation(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let mut x = *m;
    for _ in 0..64 {
        let next = (x + x.try_inverse()?.transpose()) * 0.5;
        let change = (next - x).amax();
        x = next;
        if change <= 4.0 * f64::EPSILON {
            return Some(x);
        }
    }
    Some(x)
}

/// Angle of the quaternion that scipy's `_from_matrix_orthogonal` builds from `m`:
/// `2·atan2(‖v‖, |w|)`.
fn shepperd_angle(m: &Matrix3<f64>) -> f64 {
    let trace = m[(0, 0)] + m[(1, 1)] + m[(2, 2)];
    let decision = [m[(0, 0)], m[(1, 1)], m[(2, 2)], trace];
    // numpy's argmax: the first maximum.
    let mut choice = 0;
    for (k, &v) in decision.iter().enumerate() {
        if v > decision[choice] {
            choice = k;
        }
    }
    let (v, w) = if choice == 3 {
        let v = [
            m[(2, 1)] - m[(1, 2)],
            m[(0, 2)] - m[(2, 0)],
            m[(1, 0)] - m[(0, 1)],
        ];
        (v, 1.0 + trace)
    } else {
        let i = choice;
        let j = (i + 1) % 3;
        let k = (j + 1) % 3;
        let mut v = [0.0; 3];
        v[i] = 1.0 - trace + 2.0 * m[(i, i)];
        v[j] = m[(j, i)] + m[(i, j)];
        v[k] = m[(k, i)] + m[(i, k)];
        (v, m[(k, j)] - m[(j, k)])
    };
    let norm = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    2.0 * norm.atan2(w.abs())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::so3;
    use nalgebra::{DMatrix, Vector3};

    #[test]
    fn angle_of_exact_rotations_matches_so3_over_the_whole_range() {
        for &theta in &[
            0.0,
            1e-9,
            1e-4,
            0.3,
            1.0,
            2.5,
            3.1,
            std::f64::consts::PI - 1e-9,
        ] {
            for axis in [
                Vector3::x(),
                Vector3::y(),
                Vector3::z(),
                Vector3::new(1.0, -2.0, 0.5),
            ] {
                let r = so3::exp(&(axis.normalize() * theta));
                let got = rotation_angle(r.matrix());
                assert!((got - theta).abs() < 1e-12, "θ = {theta}: {got}");
            }
        }
    }

    #[test]
    fn non_orthonormal_blocks_are_projected_like_scipy() {
        // Rz(0.3)·diag(1, 1, c): its polar factor is Rz(0.3). scipy projects only when M Mᵀ is
        // off I by more than 1e-5 on the diagonal (here c² − 1 ≈ 1.2e-5) …
        let rz = *so3::exp(&Vector3::new(0.0, 0.0, 0.3)).matrix();
        let m = rz * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 1.0 + 6e-6));
        assert!((rotation_angle(&m) - 0.3).abs() < 1e-15);
        // … and otherwise converts the raw matrix (scipy gives 0.3 − 1.5113514251208215e-07).
        let m = rz * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 1.0 + 2e-6));
        assert!((rotation_angle(&m) - (0.3 - 1.5113514251208215e-07)).abs() < 1e-15);
    }

    #[test]
    fn newton_polar_factor_equals_svd() {
        let r = *so3::exp(&Vector3::new(0.01, 0.02, -0.003)).matrix();
        let noise = Matrix3::new(0.3, -0.1, 0.7, 0.2, 0.5, -0.9, -0.4, 0.8, 0.1) * 1e-7;
        let m = r + noise;
        let svd = DMatrix::from_column_slice(3, 3, m.as_slice()).svd(true, true);
        let uv = svd.u.unwrap() * svd.v_t.unwrap();
        let polar = polar_rotation(&m).unwrap();
        let diff = (polar - Matrix3::from_column_slice(uv.as_slice())).amax();
        // Both are rounding-level accurate (LAPACK's U·Vᵀ is orthogonal to ~1e-15 only).
        assert!(diff < 5e-15, "{diff:e}");
    }

    #[test]
    fn left_handed_or_non_finite_blocks_have_no_angle() {
        assert!(rotation_angle(&Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, 1.0))).is_nan());
        assert!(rotation_angle(&(Matrix3::identity() * f64::NAN)).is_nan());
    }
}
