//! The motion model: constant acceleration (translation) and constant angular acceleration
//! (rotation), its exact error-state Jacobian F, and the white-jerk process noise Q (paper §IV-D).
//!
//! Over a step of `dt` seconds (each step its own dt, which must be > 0):
//! ```text
//!   p ← p + v dt + ½ a dt²        v ← v + a dt        a ← a              (world axes)
//!   Δφ = ω dt + ½ ω̇ dt²           R ← R·Exp(Δφ)
//!   ω ← ω + ω̇ dt                  ω̇ ← ω̇                                 (body axes)
//! ```
//! Error-state Jacobian (I = I₃; the translation chain does not see the rotation because p, v,
//! a live in world axes):
//! ```text
//!   δp' = δp + dt δv + ½dt² δa          δv' = δv + dt δa          δa' = δa
//!   δθ' = Exp(−Δφ) δθ + J_r(Δφ) (dt δω + ½dt² δω̇)
//!   δω' = δω + dt δω̇                    δω̇' = δω̇
//! ```
//! The rotation row follows from `R̂Exp(δθ)·Exp(Δφ + δΔφ) ≈ R̂Exp(Δφ)·Exp(Exp(−Δφ)δθ)·Exp(J_r(Δφ)δΔφ)`
//! (Barfoot §7.1.5: `Exp(φ + δ) ≈ Exp(φ)Exp(J_r(φ)δ)` and `Exp(δθ)Exp(Δφ) = Exp(Δφ)Exp(Exp(−Δφ)δθ)`).
//!
//! Process noise: white jerk `j = ȧ` with spectral density `q_a` (m²/s⁵) per world axis and
//! white angular jerk `α̇ = d ω̇/dt` with `q_α` (rad²/s⁵) per body axis; integrating it through
//! the triple integrator gives, per axis and per chain ([p, v, a] and [θ, ω, ω̇]):
//! ```text
//!   Q = q · [ dt⁵/20  dt⁴/8  dt³/6 ]
//!           [ dt⁴/8   dt³/3  dt²/2 ]
//!           [ dt³/6   dt²/2  dt    ]
//! ```
//! For the rotation chain this is the small-Δφ form (it ignores the `Exp(−·)`, `J_r(·)` factors
//! inside the integral, an O(‖Δφ‖) relative change of the θ–ω cross terms).

use std::ops::Index;

use nalgebra::{Matrix3, SMatrix, Vector3};

use super::state::{
    ACCELERATION, ANGULAR_ACCELERATION, ANGULAR_VELOCITY, ERROR_DIM, ErrorMatrix, NominalState,
    POSITION, ROTATION, VELOCITY,
};
use crate::geometry::so3;

/// Spectral densities of the white-noise jerk driving the constant-acceleration model.
///
/// Defaults are for a road vehicle. `jerk_psd = 1 m²/s⁵`: the acceleration then random-walks
/// by `√(q·t)` = 1 m/s² per second (1σ), the size of ordinary accelerating/braking onsets
/// (comfortable driving stays under ~1–2 m/s³ of jerk). `angular_jerk_psd = 0.1 rad²/s⁵`: the
/// angular acceleration walks by 0.32 rad/s² per second, which builds a 0.3–0.5 rad/s turn
/// rate (a city corner, 90° in 3–5 s) within ~1–2 s. Both are isotropic (one value for all
/// three axes). Tune them once on the fixed-covariance baseline (DESIGN §4) and reuse.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcessNoise {
    /// q_a, white jerk spectral density per world axis (m²/s⁵).
    pub jerk_psd: f64,
    /// q_α, white angular jerk spectral density per body axis (rad²/s⁵).
    pub angular_jerk_psd: f64,
}

impl Default for ProcessNoise {
    fn default() -> Self {
        Self {
            jerk_psd: 1.0,
            angular_jerk_psd: 0.1,
        }
    }
}

/// The nominal state after `dt` seconds (see the module docs).
pub fn propagate(x: &NominalState, dt: f64) -> NominalState {
    let dphi = rotation_increment(x, dt);
    NominalState {
        rotation: x.rotation * so3::exp(&dphi),
        position: x.position + x.velocity * dt + x.acceleration * (0.5 * dt * dt),
        velocity: x.velocity + x.acceleration * dt,
        acceleration: x.acceleration,
        angular_velocity: x.angular_velocity + x.angular_acceleration * dt,
        angular_acceleration: x.angular_acceleration,
    }
}

fn rotation_increment(x: &NominalState, dt: f64) -> Vector3<f64> {
    x.angular_velocity * dt + x.angular_acceleration * (0.5 * dt * dt)
}

/// The non-trivial blocks of F for one step: everything else is I or a multiple of I.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Transition {
    dt: f64,
    /// Exp(−Δφ).
    rot: Matrix3<f64>,
    /// J_r(Δφ).
    jr: Matrix3<f64>,
}

impl Transition {
    /// Evaluated at the state *before* the step.
    pub(crate) fn new(x: &NominalState, dt: f64) -> Self {
        let dphi = rotation_increment(x, dt);
        Self {
            dt,
            rot: *so3::exp(&-dphi).matrix(),
            jr: so3::right_jacobian(&dphi),
        }
    }

    /// `m ← F·m` for any 18×C `m`, one (contiguous) column at a time using F's block
    /// structure (≈ 60 multiply-adds per column instead of 324).
    pub(crate) fn left_multiply<const C: usize>(&self, m: &mut SMatrix<f64, ERROR_DIM, C>) {
        let dt = self.dt;
        let h = 0.5 * dt * dt;
        for mut col in m.column_iter_mut() {
            let (p, v, a) = (
                get(&col, POSITION),
                get(&col, VELOCITY),
                get(&col, ACCELERATION),
            );
            let (theta, omega, omega_dot) = (
                get(&col, ROTATION),
                get(&col, ANGULAR_VELOCITY),
                get(&col, ANGULAR_ACCELERATION),
            );
            let p = p + v * dt + a * h;
            let v = v + a * dt;
            let theta = self.rot * theta + self.jr * (omega * dt + omega_dot * h);
            let omega = omega + omega_dot * dt;
            for (offset, value) in [
                (POSITION, p),
                (VELOCITY, v),
                (ROTATION, theta),
                (ANGULAR_VELOCITY, omega),
            ] {
                col[offset] = value.x;
                col[offset + 1] = value.y;
                col[offset + 2] = value.z;
            }
        }
    }

    /// The dense F (for tests and callers that want it; the filter uses [`Self::left_multiply`]).
    pub(crate) fn matrix(&self) -> ErrorMatrix {
        let mut f = ErrorMatrix::identity();
        self.left_multiply(&mut f);
        f
    }
}

/// The dense error-state transition Jacobian F of one step from `x` (see the module docs).
pub fn transition_jacobian(x: &NominalState, dt: f64) -> ErrorMatrix {
    Transition::new(x, dt).matrix()
}

fn get(c: &impl Index<usize, Output = f64>, i: usize) -> Vector3<f64> {
    Vector3::new(c[i], c[i + 1], c[i + 2])
}

/// The triple-integrator coefficients `[dt⁵/20, dt⁴/8, dt³/6, dt³/3, dt²/2, dt]`.
fn triple_integrator(dt: f64) -> [[f64; 3]; 3] {
    let dt2 = dt * dt;
    let dt3 = dt2 * dt;
    [
        [dt3 * dt2 / 20.0, dt2 * dt2 / 8.0, dt3 / 6.0],
        [dt2 * dt2 / 8.0, dt3 / 3.0, dt2 / 2.0],
        [dt3 / 6.0, dt2 / 2.0, dt],
    ]
}

/// Adds Q(dt) to `p` in place (Q is block-diagonal per axis, so this touches 36 entries).
pub(crate) fn add_process_noise(p: &mut ErrorMatrix, noise: &ProcessNoise, dt: f64) {
    let c = triple_integrator(dt);
    let chains = [
        (noise.jerk_psd, [POSITION, VELOCITY, ACCELERATION]),
        (
            noise.angular_jerk_psd,
            [ROTATION, ANGULAR_VELOCITY, ANGULAR_ACCELERATION],
        ),
    ];
    for (q, offsets) in chains {
        for (i, &oi) in offsets.iter().enumerate() {
            for (j, &oj) in offsets.iter().enumerate() {
                for axis in 0..3 {
                    p[(oi + axis, oj + axis)] += q * c[i][j];
                }
            }
        }
    }
}

/// The dense process-noise covariance Q(dt) (see the module docs).
pub fn process_covariance(noise: &ProcessNoise, dt: f64) -> ErrorMatrix {
    let mut q = ErrorMatrix::zeros();
    add_process_noise(&mut q, noise, dt);
    q
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::state::ErrorVector;

    fn state() -> NominalState {
        NominalState {
            rotation: so3::exp(&Vector3::new(0.3, -1.1, 2.0)),
            position: Vector3::new(1000.0, -20.0, 3.0),
            velocity: Vector3::new(12.0, 1.5, -0.2),
            acceleration: Vector3::new(0.8, -0.5, 0.1),
            angular_velocity: Vector3::new(0.05, -0.1, 0.6),
            angular_acceleration: Vector3::new(-0.2, 0.3, 0.4),
        }
    }

    /// F against central differences of `propagate` on the manifold:
    /// column i = (f(x ⊞ εeᵢ) ⊟ f(x ⊞ −εeᵢ)) / 2ε.
    #[test]
    fn jacobian_matches_finite_differences() {
        let x = state();
        for dt in [0.01, 0.1, 0.7, 2.0] {
            let f = transition_jacobian(&x, dt);
            let fx = propagate(&x, dt);
            let eps = 1e-6;
            let mut numeric = ErrorMatrix::zeros();
            for i in 0..ERROR_DIM {
                let mut e = ErrorVector::zeros();
                e[i] = eps;
                let plus = propagate(&x.inject(&e), dt).difference(&fx);
                let minus = propagate(&x.inject(&-e), dt).difference(&fx);
                numeric.set_column(i, &((plus - minus) / (2.0 * eps)));
            }
            let err = (f - numeric).amax();
            assert!(err < 1e-6, "dt {dt}: max |F − F_fd| = {err:e}");
        }
    }

    /// The rotation block is not the identity: the test above would catch a missing Exp(−Δφ)
    /// or J_r(Δφ).
    #[test]
    fn rotation_block_is_exact_not_identity() {
        let x = state();
        let f = transition_jacobian(&x, 1.0);
        let block = f.fixed_view::<3, 3>(ROTATION, ROTATION).into_owned();
        assert!((block - Matrix3::identity()).amax() > 0.1);
        let jr = f
            .fixed_view::<3, 3>(ROTATION, ANGULAR_VELOCITY)
            .into_owned();
        assert!((jr - Matrix3::identity()).amax() > 0.05);
    }

    /// `left_multiply` equals the dense product.
    #[test]
    fn structured_product_matches_dense() {
        let t = Transition::new(&state(), 0.4);
        let f = t.matrix();
        let mut m = ErrorMatrix::from_fn(|i, j| ((i * 31 + j * 17) % 13) as f64 - 6.0);
        let dense = f * m;
        t.left_multiply(&mut m);
        assert!((dense - m).amax() < 1e-12);
    }

    /// Q against a numerical integral of Φ(τ) g q gᵀ Φ(τ)ᵀ, Φ(τ) = [[1, τ, τ²/2], [0, 1, τ], [0, 0, 1]],
    /// g = [0, 0, 1]ᵀ (composite Simpson's rule, 200 intervals: error ~1e-9 relative on τ⁴).
    #[test]
    fn process_noise_is_the_triple_integrator() {
        let noise = ProcessNoise {
            jerk_psd: 2.0,
            angular_jerk_psd: 0.3,
        };
        let dt = 0.7;
        let q = process_covariance(&noise, dt);
        let phi_g = |tau: f64| [tau * tau / 2.0, tau, 1.0];
        let n = 200;
        let mut integral = [[0.0; 3]; 3];
        for k in 0..=n {
            let tau = dt * k as f64 / n as f64;
            let w = if k == 0 || k == n {
                1.0
            } else if k % 2 == 1 {
                4.0
            } else {
                2.0
            } * dt
                / (3.0 * n as f64);
            let g = phi_g(tau);
            for (i, row) in integral.iter_mut().enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v += w * g[i] * g[j];
                }
            }
        }
        for (q_chain, offsets) in [
            (2.0, [POSITION, VELOCITY, ACCELERATION]),
            (0.3, [ROTATION, ANGULAR_VELOCITY, ANGULAR_ACCELERATION]),
        ] {
            for i in 0..3 {
                for j in 0..3 {
                    for axis in 0..3 {
                        let got = q[(offsets[i] + axis, offsets[j] + axis)];
                        let want = q_chain * integral[i][j];
                        assert!(
                            (got - want).abs() < 1e-8 * want,
                            "({i},{j}): {got} vs {want}"
                        );
                    }
                    // No coupling between axes.
                    assert_eq!(q[(offsets[i], offsets[j] + 1)], 0.0);
                }
            }
        }
        // No coupling between the two chains.
        assert_eq!(q.fixed_view::<9, 9>(0, 9).amax(), 0.0);
    }
}
