//! The error-state EKF on SO(3) × R¹⁵ (paper §IV-D, DESIGN §4): [`Ekf::predict`] with the
//! motion model of [`super::motion`], [`Ekf::update`] with one ICP pose and its body-frame
//! covariance.
//!
//! **Measurement.** T_icp = T_true·Exp(n), n ~ N(0, Σ) with Σ in the sensor frame of the scan
//! (DESIGN §3). The residual is the body-frame relative pose `T_rel = T̂⁻¹·T_icp` of the prior
//! T̂ = (R̂, p̂), written in the same R³ × SO(3) chart as the error state:
//! ```text
//!   r = [ t_rel ; Log(R_rel) ] = [ R̂ᵀ(p_icp − p̂) ; Log(R̂ᵀ R_icp) ]
//!     = [ R̂ᵀδp ; δθ ] + G n + O(‖n‖²),    G = blockdiag(Exp(δθ), J_r(δθ)⁻¹)
//! ```
//! so `H = [R̂ᵀ at δp, I at δθ, 0 elsewhere]` is *exact* (not only first order) in the state, and
//! the noise enters through G, evaluated at δθ ≈ Log(R_rel): the effective measurement noise is
//! `G Σ Gᵀ` (= Σ to first order). To first order r equals the SE(3) `Log(T̂⁻¹·T_icp)` (they differ
//! by J_l(φ)⁻¹ on ρ); the chart matters after a long gap, where the prior's rotation error δθ and
//! position error δp are both large and the SE(3) log's `J_l(δθ)⁻¹R̂ᵀδp` would bias the
//! translation correction by ≈ ½‖δθ‖‖δp‖. Measured mean NEES (6 = consistent) on the Monte
//! Carlo scenarios of tests/filter.rs, this residual + G / SE(3) log with H = [R̂ᵀ, I] and noise
//! Σ / this residual with G = I:
//! - steps of 0.1 s: 6.11 / 6.40 / 6.11;
//! - steps uniform in [0.05, 2] s: 5.96 / 128 / 6.20;
//! - steps of 2 s, default process noise (10 frames): ≈ 5.9 / 5e13 (diverges) / 27.3.
//!
//! Σ is used in its own body frame: no world-origin adjoint anywhere (DESIGN §3).
//!
//! **Update.** `S = HPHᵀ + GΣGᵀ`, `K = PHᵀS⁻¹` (Cholesky solve), `δx = K r`, inject
//! `x ← x ⊞ δx` (R ← R·Exp(δθ)), Joseph form `P ← (I − KH)P(I − KH)ᵀ + K(GΣGᵀ)Kᵀ` (evaluated
//! as `AP − ((AP)Hᵀ − K GΣGᵀ)Kᵀ`, A = I − KH: the same expression, valid for any K), then the ESKF
//! reset `δθ ← J_r(δθ̂)(δθ − δθ̂)` (so P's δθ block refers to the new R̂), and symmetrise. All
//! products use the sparsity of H and F; no step allocates.

use nalgebra::{Cholesky, Matrix3, Matrix6, Rotation3, SMatrix, Vector3, Vector6};

use super::error::FilterError;
use super::motion::{ProcessNoise, Transition, add_process_noise, propagate};
use super::state::{
    ACCELERATION, ANGULAR_ACCELERATION, ANGULAR_VELOCITY, ErrorMatrix, ErrorVector, NominalState,
    POSITION, ROTATION, VELOCITY,
};
use crate::geometry::covariance::{rotation_blockdiag, symmetrize, transform};
use crate::geometry::{Cov6, Se3, so3};

type Gain = SMatrix<f64, 18, 6>;

/// Prior standard deviations (1σ, per axis) of the derivatives at the first frame; their means
/// are zero. The pose prior is the first measurement with its covariance.
///
/// Defaults are for a road vehicle, and deliberately broad: the second pose pins v to
/// ≈ σ_p·√2/dt anyway, so a broad prior costs one frame while a narrow one that misses the
/// truth makes the first seconds overconfident. `velocity = 20 m/s` covers ±40 m/s (motorway
/// speeds) at 2σ; `acceleration = 3 m/s²` covers normal driving (emergency braking, ~8 m/s², is
/// 2.7σ); `angular_velocity = 0.5 rad/s` is a tight urban turn (90° in 3 s);
/// `angular_acceleration = 0.5 rad/s²` builds that turn rate in a second. v is *not*
/// initialised from the first two poses: that would use the second measurement twice.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitialUncertainty {
    /// σ of v, world axes (m/s).
    pub velocity: f64,
    /// σ of a, world axes (m/s²).
    pub acceleration: f64,
    /// σ of ω, body axes (rad/s).
    pub angular_velocity: f64,
    /// σ of ω̇, body axes (rad/s²).
    pub angular_acceleration: f64,
}

impl Default for InitialUncertainty {
    fn default() -> Self {
        Self {
            velocity: 20.0,
            acceleration: 3.0,
            angular_velocity: 0.5,
            angular_acceleration: 0.5,
        }
    }
}

/// What one [`Ekf::update`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Update {
    /// Normalised innovation squared rᵀS⁻¹r (χ²₆ when the filter is consistent).
    pub nis: f64,
    /// The measurement failed the NIS gate and was not applied (the state stays predicted).
    pub gated: bool,
}

/// The filter: nominal state, 18×18 error covariance (order in [`super::state`]) and the
/// process noise.
#[derive(Debug, Clone)]
pub struct Ekf {
    state: NominalState,
    covariance: ErrorMatrix,
    process: ProcessNoise,
    /// Frames seen: 1 after [`Ekf::new`], +1 per update (gated or not).
    frames: usize,
    /// The pose at the last frame, for [`Ekf::update_increment`].
    clone: PoseClone,
}

/// The pose at the previous frame kept beside the state (stochastic cloning, Roumeliotis &
/// Burdick 2002), so that an odometry increment can be fused as what it measures: the motion
/// between two frames. Its error is `[δp_c (world); δθ_c (right)]`, copied from the state's δp,
/// δθ when taken; `cross` is its covariance with the 18-dim error state (propagated by F at
/// every predict), `own` with itself.
#[derive(Debug, Clone, Copy)]
struct PoseClone {
    rotation: Rotation3<f64>,
    position: Vector3<f64>,
    cross: Gain,
    own: Cov6,
}

impl PoseClone {
    fn of(state: &NominalState, p: &ErrorMatrix) -> Self {
        let mut cross = Gain::zeros();
        cross
            .fixed_columns_mut::<3>(0)
            .copy_from(&p.fixed_columns::<3>(POSITION));
        cross
            .fixed_columns_mut::<3>(3)
            .copy_from(&p.fixed_columns::<3>(ROTATION));
        let mut own = Cov6::zeros();
        own.fixed_rows_mut::<3>(0)
            .copy_from(&cross.fixed_rows::<3>(POSITION));
        own.fixed_rows_mut::<3>(3)
            .copy_from(&cross.fixed_rows::<3>(ROTATION));
        Self {
            rotation: state.rotation,
            position: state.position,
            cross,
            own: symmetrize(&own),
        }
    }
}

impl Ekf {
    /// Starts at `pose` (the first measurement) with its body-frame covariance `pose_covariance`
    /// and zero derivatives with the σ of `initial`. Inputs are not checked here
    /// ([`super::filter`] checks them).
    pub fn new(
        pose: &Se3,
        pose_covariance: &Cov6,
        initial: &InitialUncertainty,
        process: ProcessNoise,
    ) -> Self {
        let state = NominalState::at_rest(pose);
        let mut covariance = ErrorMatrix::zeros();
        let r = *pose.rotation.matrix();
        // ξ = [R̂ᵀδp; δθ] ⇒ [δp; δθ] = blockdiag(R̂, I)·ξ.
        let s = |i: usize, j: usize| pose_covariance.fixed_view::<3, 3>(i, j).into_owned();
        let p_pp = r * s(0, 0) * r.transpose();
        let p_pt = r * s(0, 3);
        set_block(&mut covariance, POSITION, POSITION, &p_pp);
        set_block(&mut covariance, POSITION, ROTATION, &p_pt);
        set_block(&mut covariance, ROTATION, POSITION, &p_pt.transpose());
        set_block(&mut covariance, ROTATION, ROTATION, &s(3, 3));
        for (offset, sigma) in [
            (VELOCITY, initial.velocity),
            (ACCELERATION, initial.acceleration),
            (ANGULAR_VELOCITY, initial.angular_velocity),
            (ANGULAR_ACCELERATION, initial.angular_acceleration),
        ] {
            for axis in 0..3 {
                covariance[(offset + axis, offset + axis)] = sigma * sigma;
            }
        }
        let covariance = symmetrize(&covariance);
        Self {
            clone: PoseClone::of(&state, &covariance),
            state,
            covariance,
            process,
            frames: 1,
        }
    }

    pub fn state(&self) -> &NominalState {
        &self.state
    }

    /// The 18×18 error-state covariance (order in [`super::state`]).
    pub fn covariance(&self) -> &ErrorMatrix {
        &self.covariance
    }

    /// The pose estimate `world_from_sensor`.
    pub fn pose(&self) -> Se3 {
        self.state.pose()
    }

    /// The 6×6 covariance of the pose estimate over ξ = [ρ; φ] in its own sensor frame
    /// (DESIGN §3): the (δp, δθ) block of P with δp mapped by R̂ᵀ.
    pub fn pose_covariance(&self) -> Cov6 {
        let r = *self.state.rotation.matrix();
        let p = &self.covariance;
        let b = |i: usize, j: usize| p.fixed_view::<3, 3>(i, j).into_owned();
        let mut out = Cov6::zeros();
        let rho_phi = r.transpose() * b(POSITION, ROTATION);
        out.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(r.transpose() * b(POSITION, POSITION) * r));
        out.fixed_view_mut::<3, 3>(0, 3).copy_from(&rho_phi);
        out.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&rho_phi.transpose());
        out.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&b(ROTATION, ROTATION));
        symmetrize(&out)
    }

    /// Propagates by `dt` seconds: x ← f(x), P ← F P Fᵀ + Q(dt).
    pub fn predict(&mut self, dt: f64) -> Result<(), FilterError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(FilterError::InvalidTimeStep { dt });
        }
        let transition = Transition::new(&self.state, dt);
        // F·(F·P)ᵀ = F P Fᵀ for symmetric P.
        let mut m = self.covariance;
        transition.left_multiply(&mut m);
        m.transpose_mut();
        transition.left_multiply(&mut m);
        add_process_noise(&mut m, &self.process, dt);
        symmetrize_in_place(&mut m);
        self.covariance = m;
        // The clone does not move: its cross-covariance rows follow the state's, F·P_xc.
        transition.left_multiply(&mut self.clone.cross);
        self.state = propagate(&self.state, dt);
        Ok(())
    }

    /// Applies the ICP pose `world_from_sensor` with body-frame covariance `noise` (see the
    /// module docs). With `gate_chi2 = Some(g)`, a measurement whose NIS exceeds g is not
    /// applied and is reported as gated.
    pub fn update(
        &mut self,
        world_from_sensor: &Se3,
        noise: &Cov6,
        gate_chi2: Option<f64>,
    ) -> Result<Update, FilterError> {
        let index = self.frames;
        self.frames += 1;
        let r_hat = *self.state.rotation.matrix();
        let r_hat_t = r_hat.transpose();
        let (residual, noise_eff) = chart_residual(
            &r_hat,
            &(world_from_sensor.translation - self.state.position),
            world_from_sensor.rotation.matrix(),
            noise,
        );

        let p = &self.covariance.clone();
        let pht = times_h_transpose(p, &r_hat);
        let s = h_times(&pht, &r_hat_t) + noise_eff;
        let (nis, l) = match self.innovation(&s, &residual, gate_chi2, index)? {
            (nis, None) => return Ok(Update { nis, gated: true }),
            (nis, Some(l)) => (nis, l),
        };

        // K = PHᵀS⁻¹ = (S⁻¹ (PHᵀ)ᵀ)ᵀ.
        let gain: Gain = cholesky_solve(&l, &pht.transpose()).transpose();
        let dx: ErrorVector = gain * residual;

        // Joseph form, A = I − KH, N = GΣGᵀ: A P = P − K(HP) with HP = (PHᵀ)ᵀ, and
        // (AP)Aᵀ + KNKᵀ = AP − ((AP)Hᵀ − KN)Kᵀ, exactly (no use of K being optimal).
        let mut p_new = *p;
        subtract_outer(&mut p_new, &gain, &pht);
        let z = times_h_transpose(&p_new, &r_hat) - gain * noise_eff;
        subtract_outer(&mut p_new, &z, &gain);

        self.correct(&dx, p_new);
        Ok(Update { nis, gated: false })
    }

    /// Applies an odometry increment: the measured motion `previous_from_current` = T_{k−1}⁻¹T_k
    /// from the last frame to this one, with `noise` Σ over its body-frame (frame k) error, the
    /// per-registration error of DESIGN §4's measurement NEES. What a `slam` covariance
    /// describes is this error, not the drift an absolute odometry pose has accumulated;
    /// fused as a pose ([`Ekf::update`]) a broad Σ cannot stop the drift, fused here it leaves
    /// that direction of this step to the motion model.
    ///
    /// With the clone (R_c, p_c) of the last frame and the prior (R̂, p̂), the predicted
    /// increment is R̂_rel = R_cᵀR̂, t̂_rel = R_cᵀ(p̂ − p_c), and in the chart of [`Ekf::update`]
    /// ```text
    ///   r = [ R̂_relᵀ(t_z − t̂_rel) ; Log(R̂_relᵀ R_z) ]
    ///     = H_x δx + H_c [δp_c; δθ_c] + G n,
    ///   H_x = [R̂ᵀ at δp, I at δθ],   H_c = [ −R̂ᵀ   R̂_relᵀ[t̂_rel]× ]
    ///                                      [  0         −R̂_relᵀ     ]
    /// ```
    /// (first order in the clone's error). `S = H P_aug Hᵀ + GΣGᵀ` over the state and the clone,
    /// `K = (P_xx H_xᵀ + P_xc H_cᵀ) S⁻¹` for the state (the clone is replaced after every frame,
    /// so its own correction is not needed), `P_xx ←` the state block of the Joseph form
    /// `A P_aug Aᵀ + K GΣGᵀ Kᵀ` (A = I − K_aug H; with many informative increments and little
    /// process noise the short form `P − K S Kᵀ` lost definiteness after ~1000 frames), then
    /// the same injection and reset as [`Ekf::update`]. Gated or not, this frame's pose becomes
    /// the next clone.
    pub fn update_increment(
        &mut self,
        previous_from_current: &Se3,
        noise: &Cov6,
        gate_chi2: Option<f64>,
    ) -> Result<Update, FilterError> {
        let index = self.frames;
        self.frames += 1;
        let c = self.clone;
        let r_hat = *self.state.rotation.matrix();
        let r_hat_t = r_hat.transpose();
        let rc_t = c.rotation.matrix().transpose();
        let r_rel = rc_t * r_hat;
        let r_rel_t = r_rel.transpose();
        let t_rel = rc_t * (self.state.position - c.position);
        let (residual, noise_eff) = chart_residual(
            &r_rel,
            &(previous_from_current.translation - t_rel),
            previous_from_current.rotation.matrix(),
            noise,
        );

        let mut h_c = Cov6::zeros();
        h_c.fixed_view_mut::<3, 3>(0, 0).copy_from(&-r_hat_t);
        h_c.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(r_rel_t * so3::hat(&t_rel)));
        h_c.fixed_view_mut::<3, 3>(3, 3).copy_from(&-r_rel_t);

        // PHᵀ for the state rows, and H P_aug Hᵀ from its blocks.
        let p = &self.covariance.clone();
        let pht = times_h_transpose(p, &r_hat) + c.cross * h_c.transpose();
        let hx_pxc = h_times(&c.cross, &r_hat_t);
        let s = h_times(&times_h_transpose(p, &r_hat), &r_hat_t)
            + hx_pxc * h_c.transpose()
            + h_c * hx_pxc.transpose()
            + h_c * c.own * h_c.transpose()
            + noise_eff;
        let (nis, l) = match self.innovation(&s, &residual, gate_chi2, index)? {
            (nis, None) => return Ok(Update { nis, gated: true }),
            (nis, Some(l)) => (nis, l),
        };
        let gain: Gain = cholesky_solve(&l, &pht.transpose()).transpose();
        let dx: ErrorVector = gain * residual;
        // Joseph form on the state's rows of A = I − K_aug H (A_x = [I − K H_x, −K H_c]):
        // Z = A_x P_aug = [Z_x, Z_c] = [P_xx − K (PHᵀ)ᵀ, P_xc − K (H_x P_xc + H_c P_cc)], then
        // A_x P_aug A_xᵀ + K N Kᵀ = Z_x − (Z_x H_xᵀ + Z_c H_cᵀ − K N) Kᵀ.
        let mut z_x = *p;
        subtract_outer(&mut z_x, &gain, &pht);
        let z_c = c.cross - gain * (hx_pxc + h_c * c.own);
        let w = times_h_transpose(&z_x, &r_hat) + z_c * h_c.transpose() - gain * noise_eff;
        subtract_outer(&mut z_x, &w, &gain);
        self.correct(&dx, z_x);
        Ok(Update { nis, gated: false })
    }

    /// Applies a body-frame velocity `z` (sensor axes, m/s) with covariance `noise`: a wheel
    /// odometer's speed along the sensor's x axis with the non-holonomic constraint of a road
    /// vehicle, z = [v_odo, 0, 0] ([`super::WheelSpeedNoise`]). With R = R̂·Exp(δθ), v = v̂ + δv,
    /// ```text
    ///   h(x) = Rᵀv ≈ u + R̂ᵀδv + [u]×δθ,    u = R̂ᵀv̂,    r = z − u
    /// ```
    /// then the same gain, Joseph form, injection and reset as [`Ekf::update`]; never gated.
    /// It counts as no frame, and the clone becomes the corrected pose (call it after this
    /// frame's pose or increment update, whose clone it replaces).
    pub fn update_body_velocity(
        &mut self,
        z: &Vector3<f64>,
        noise: &Matrix3<f64>,
    ) -> Result<f64, FilterError> {
        type Gain3 = SMatrix<f64, 18, 3>;
        let r_hat = *self.state.rotation.matrix();
        let u = r_hat.transpose() * self.state.velocity;
        let u_hat = so3::hat(&u);
        let p = self.covariance;
        // X Hᵀ = X[:, δv]·R̂ + X[:, δθ]·[u]×ᵀ.
        let times_ht = |x: &ErrorMatrix| -> Gain3 {
            x.fixed_columns::<3>(VELOCITY) * r_hat
                + x.fixed_columns::<3>(ROTATION) * u_hat.transpose()
        };
        let pht = times_ht(&p);
        let h_times = |y: &Gain3| -> Matrix3<f64> {
            r_hat.transpose() * y.fixed_rows::<3>(VELOCITY) + u_hat * y.fixed_rows::<3>(ROTATION)
        };
        let s = h_times(&pht) + noise;
        let s = 0.5 * (s + s.transpose());
        let chol = Cholesky::new(s).ok_or(FilterError::InnovationNotPositiveDefinite {
            index: self.frames.saturating_sub(1),
        })?;
        let residual = z - u;
        let gain: Gain3 = pht * chol.inverse();
        let nis = residual.dot(&chol.solve(&residual));
        let dx: ErrorVector = gain * residual;
        // Joseph form: Z = (I − KH)P = P − K(PHᵀ)ᵀ, then Z − (ZHᵀ − KN)Kᵀ.
        let z_p: ErrorMatrix = p - gain * pht.transpose();
        let p_new = z_p - (times_ht(&z_p) - gain * noise) * gain.transpose();
        self.correct(&dx, p_new);
        Ok(nis)
    }

    /// The NIS rᵀS⁻¹r of innovation covariance `s` (symmetrised here) and S's lower Cholesky
    /// factor — `None` when the NIS gate rejects the frame, which then stays predicted and
    /// becomes the next clone.
    fn innovation(
        &mut self,
        s: &Cov6,
        residual: &Vector6<f64>,
        gate_chi2: Option<f64>,
        index: usize,
    ) -> Result<(f64, Option<Matrix6<f64>>), FilterError> {
        let chol = Cholesky::new(symmetrize(s))
            .ok_or(FilterError::InnovationNotPositiveDefinite { index })?;
        let l = chol.l_dirty();
        let nis = residual.dot(&cholesky_solve(l, residual));
        if gate_chi2.is_some_and(|g| nis > g) {
            self.clone = PoseClone::of(&self.state, &self.covariance);
            return Ok((nis, None));
        }
        Ok((nis, Some(*l)))
    }

    /// Injects `dx` (R ← R·Exp(δθ)), resets δθ to the new R̂ (P ← G_r P G_rᵀ, G_r = I except
    /// J_r(δθ̂) at δθ), stores the symmetrised `p_new` and clones the new pose.
    fn correct(&mut self, dx: &ErrorVector, mut p_new: ErrorMatrix) {
        let dtheta = dx.fixed_rows::<3>(ROTATION).into_owned();
        self.state = self.state.inject(dx);
        self.state.reorthonormalise();
        let jr = so3::right_jacobian(&dtheta);
        let rows = jr * p_new.fixed_rows::<3>(ROTATION);
        p_new.fixed_rows_mut::<3>(ROTATION).copy_from(&rows);
        let cols = p_new.fixed_columns::<3>(ROTATION) * jr.transpose();
        p_new.fixed_columns_mut::<3>(ROTATION).copy_from(&cols);
        symmetrize_in_place(&mut p_new);
        self.covariance = p_new;
        self.clone = PoseClone::of(&self.state, &self.covariance);
    }
}

/// The residual of a measured pose (R_z, t_z) against a predicted one (R_p, t_p) in the chart of
/// the module docs, `r = [R_pᵀ(t_z − t_p); Log(R_pᵀR_z)]`, and the measurement noise as it enters
/// r, GΣGᵀ with G = blockdiag(Exp(φ), J_r(φ)⁻¹) at φ = Log(R_pᵀR_z). `t_diff` is t_z − t_p.
fn chart_residual(
    r_p: &Matrix3<f64>,
    t_diff: &Vector3<f64>,
    r_z: &Matrix3<f64>,
    noise: &Cov6,
) -> (Vector6<f64>, Cov6) {
    let r_res = r_p.transpose() * r_z;
    let t = r_p.transpose() * t_diff;
    let phi = so3::log(&Rotation3::from_matrix_unchecked(r_res));
    let mut g = rotation_blockdiag(&r_res);
    g.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&so3::right_jacobian_inverse(&phi));
    (
        Vector6::new(t.x, t.y, t.z, phi.x, phi.y, phi.z),
        transform(noise, &g),
    )
}

/// `X Hᵀ` for an 18×18 X: columns `X[:, δp]·R̂` and `X[:, δθ]`.
fn times_h_transpose(x: &ErrorMatrix, r_hat: &Matrix3<f64>) -> Gain {
    let mut out = Gain::zeros();
    out.fixed_columns_mut::<3>(0)
        .copy_from(&(x.fixed_columns::<3>(POSITION) * r_hat));
    out.fixed_columns_mut::<3>(3)
        .copy_from(&x.fixed_columns::<3>(ROTATION));
    out
}

/// `H Y` for an 18×6 Y: rows `R̂ᵀ·Y[δp, :]` and `Y[δθ, :]`.
fn h_times(y: &Gain, r_hat_t: &Matrix3<f64>) -> Cov6 {
    let mut out = Cov6::zeros();
    out.fixed_rows_mut::<3>(0)
        .copy_from(&(r_hat_t * y.fixed_rows::<3>(POSITION)));
    out.fixed_rows_mut::<3>(3)
        .copy_from(&y.fixed_rows::<3>(ROTATION));
    out
}

/// Solves `S X = B` given the lower Cholesky factor L of S (`S = L Lᵀ`; only L's lower triangle
/// is read), by forward and back substitution per column. Plain loops: nalgebra's generic
/// triangular solves cost more than the rest of the update for these 6×18 right-hand sides.
fn cholesky_solve<const C: usize>(l: &Matrix6<f64>, b: &SMatrix<f64, 6, C>) -> SMatrix<f64, 6, C> {
    let mut x = *b;
    for mut col in x.column_iter_mut() {
        for i in 0..6 {
            let mut v = col[i];
            for j in 0..i {
                v -= l[(i, j)] * col[j];
            }
            col[i] = v / l[(i, i)];
        }
        for i in (0..6).rev() {
            let mut v = col[i];
            for j in i + 1..6 {
                v -= l[(j, i)] * col[j];
            }
            col[i] = v / l[(i, i)];
        }
    }
    x
}

/// `m ← m − a bᵀ` for 18×6 a, b, in place (column-major: the inner loop runs down contiguous
/// columns of m and a).
fn subtract_outer(m: &mut ErrorMatrix, a: &Gain, b: &Gain) {
    for j in 0..18 {
        for k in 0..6 {
            let bjk = b[(j, k)];
            for i in 0..18 {
                m[(i, j)] -= a[(i, k)] * bjk;
            }
        }
    }
}

/// `m ← (m + mᵀ)/2` without a copy.
fn symmetrize_in_place(m: &mut ErrorMatrix) {
    for j in 0..18 {
        for i in j + 1..18 {
            let v = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = v;
            m[(j, i)] = v;
        }
    }
}

fn set_block(m: &mut ErrorMatrix, i: usize, j: usize, b: &Matrix3<f64>) {
    m.fixed_view_mut::<3, 3>(i, j).copy_from(b);
}

#[cfg(test)]
mod tests {
    use nalgebra::{SMatrix, Vector3};

    use super::*;
    use crate::filter::motion::{process_covariance, transition_jacobian};
    use crate::geometry::Tangent;

    /// The ESKF reset's Jacobian after injecting `dx`: I, with J_r(δθ̂) at δθ.
    fn reset_jacobian(dx: &ErrorVector) -> ErrorMatrix {
        let mut reset = ErrorMatrix::identity();
        reset
            .fixed_view_mut::<3, 3>(ROTATION, ROTATION)
            .copy_from(&so3::right_jacobian(
                &dx.fixed_rows::<3>(ROTATION).into_owned(),
            ));
        reset
    }

    /// The textbook dense EKF update of P with measurement Jacobian `h`, noise `n` and residual
    /// `r`: K = PHᵀS⁻¹ by inverse, Joseph form, then the reset. Returns (P⁺, δx, NIS).
    fn dense_update<const M: usize>(
        p: &ErrorMatrix,
        h: &SMatrix<f64, M, 18>,
        n: &SMatrix<f64, M, M>,
        r: &SMatrix<f64, M, 1>,
    ) -> (ErrorMatrix, ErrorVector, f64) {
        let s_inv = (h * p * h.transpose() + n).try_inverse().unwrap();
        let k = p * h.transpose() * s_inv;
        let a = ErrorMatrix::identity() - k * h;
        let joseph = a * p * a.transpose() + k * n * k.transpose();
        let dx = k * r;
        let reset = reset_jacobian(&dx);
        (reset * joseph * reset.transpose(), dx, r.dot(&(s_inv * r)))
    }

    fn ekf() -> Ekf {
        let pose = Se3::exp(&Tangent::new(1000.0, -3.0, 2.0, 0.4, -0.2, 2.5));
        let a = Cov6::from_fn(|i, j| ((i * 7 + j * 3) % 5) as f64 * 1e-3);
        let sigma = a * a.transpose() + Cov6::identity() * 1e-3;
        let mut ekf = Ekf::new(
            &pose,
            &sigma,
            &InitialUncertainty::default(),
            ProcessNoise::default(),
        );
        ekf.state.velocity = Vector3::new(10.0, 1.0, 0.0);
        ekf.state.angular_velocity = Vector3::new(0.0, 0.1, 0.3);
        ekf
    }

    /// predict = the textbook F P Fᵀ + Q with the dense F and Q.
    #[test]
    fn predict_matches_dense_form() {
        let mut e = ekf();
        let (x, p) = (e.state, e.covariance);
        e.predict(0.3).unwrap();
        let f = transition_jacobian(&x, 0.3);
        let want = f * p * f.transpose() + process_covariance(&ProcessNoise::default(), 0.3);
        assert!((e.covariance - want).amax() < 1e-12 * want.amax());
    }

    /// update = the textbook dense EKF: H, K = PHᵀS⁻¹ by inverse, Joseph form, reset.
    #[test]
    fn update_matches_dense_form() {
        let mut e = ekf();
        e.predict(0.5).unwrap();
        let (x, p) = (e.state, e.covariance);
        let meas = x.pose() * Se3::exp(&Tangent::new(0.3, -0.2, 0.1, 0.02, 0.05, -0.03));
        let sigma = Cov6::from_diagonal(&Vector6::new(0.01, 0.02, 0.03, 1e-4, 2e-4, 3e-4));
        let u = e.update(&meas, &sigma, None).unwrap();

        let r_hat = *x.rotation.matrix();
        let mut h = SMatrix::<f64, 6, 18>::zeros();
        h.fixed_view_mut::<3, 3>(0, POSITION)
            .copy_from(&r_hat.transpose());
        h.fixed_view_mut::<3, 3>(3, ROTATION)
            .copy_from(&Matrix3::identity());
        let rel = x.pose().inverse() * meas;
        let phi = so3::log(&rel.rotation);
        let r = Vector6::new(
            rel.translation.x,
            rel.translation.y,
            rel.translation.z,
            phi.x,
            phi.y,
            phi.z,
        );
        let mut g = rotation_blockdiag(rel.rotation.matrix());
        g.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&so3::right_jacobian_inverse(&phi));
        let n = g * sigma * g.transpose();
        let (want, dx, nis) = dense_update(&p, &h, &n, &r);

        assert!((u.nis - nis).abs() < 1e-9 * u.nis);
        assert!((e.covariance - want).amax() < 1e-9 * want.amax());
        let want_state = x.inject(&dx);
        assert!(e.state.difference(&want_state).amax() < 1e-9);
    }

    /// The increment residual of [`Ekf::update_increment`] written out for the test: state
    /// pose (R, p), clone (R_c, p_c), measured increment z.
    fn increment_residual(
        r: &Rotation3<f64>,
        p: &Vector3<f64>,
        clone: &Se3,
        z: &Se3,
    ) -> Vector6<f64> {
        let rc_t = clone.rotation.inverse();
        let r_rel = rc_t * r;
        let t_rel = rc_t * (p - clone.translation);
        let t = r_rel.inverse() * (z.translation - t_rel);
        let phi = so3::log(&(r_rel.inverse() * z.rotation));
        Vector6::new(t.x, t.y, t.z, phi.x, phi.y, phi.z)
    }

    /// update_increment = the textbook dense EKF over the state augmented with the clone
    /// (24 dims): the clone's cross-covariance propagated by the dense F, H by central finite
    /// differences of the residual in the state's and the clone's errors, K = P_aug Hᵀ S⁻¹,
    /// P_aug − K S Kᵀ, then the reset — compared on the state's 18 dims.
    #[test]
    fn increment_update_matches_the_dense_augmented_form() {
        let mut e = ekf();
        e.predict(0.1).unwrap();
        let sigma = Cov6::from_diagonal(&Vector6::new(0.01, 0.02, 0.03, 1e-4, 2e-4, 3e-4));
        let m1 = e.pose() * Se3::exp(&Tangent::new(0.05, -0.02, 0.01, 0.003, -0.002, 0.004));
        e.update(&m1, &sigma, None).unwrap();
        let (clone_state, p_clone) = (e.state, e.covariance);
        e.predict(0.3).unwrap();
        let (x, p) = (e.state, e.covariance);

        // The clone: its pose and [δp; δθ] columns of P at cloning, carried by F.
        let f = transition_jacobian(&clone_state, 0.3);
        let idx = [
            POSITION,
            POSITION + 1,
            POSITION + 2,
            ROTATION,
            ROTATION + 1,
            ROTATION + 2,
        ];
        let mut aug = SMatrix::<f64, 24, 24>::zeros();
        aug.fixed_view_mut::<18, 18>(0, 0).copy_from(&p);
        for (c, &i) in idx.iter().enumerate() {
            let col = f * p_clone.column(i);
            for r in 0..18 {
                aug[(r, 18 + c)] = col[r];
                aug[(18 + c, r)] = col[r];
            }
            for (c2, &j) in idx.iter().enumerate() {
                aug[(18 + c, 18 + c2)] = p_clone[(i, j)];
            }
        }
        assert!((e.clone.cross - aug.fixed_view::<18, 6>(0, 18)).amax() < 1e-12);
        let clone = clone_state.pose();

        // A measured increment off the prediction.
        let predicted = clone.inverse() * x.pose();
        let z = predicted * Se3::exp(&Tangent::new(0.2, -0.1, 0.05, 0.01, 0.02, -0.015));
        let r = increment_residual(&x.rotation, &x.position, &clone, &z);
        // H = ∂h/∂[δ; δc] at the prior: r(x ⊞ δ, clone ⊞ δc; z = h(x, clone)) ≈ −H·[δ; δc],
        // by central differences.
        let mut h = SMatrix::<f64, 6, 24>::zeros();
        let eps = 1e-6;
        for i in 0..24 {
            let at = |sign: f64| {
                let (mut xs, mut cs) = (x, clone);
                if i < 18 {
                    let mut d = ErrorVector::zeros();
                    d[i] = sign * eps;
                    xs = x.inject(&d);
                } else if i < 21 {
                    cs.translation[i - 18] += sign * eps;
                } else {
                    let mut d = Vector3::zeros();
                    d[i - 21] = sign * eps;
                    cs.rotation *= so3::exp(&d);
                }
                increment_residual(&xs.rotation, &xs.position, &cs, &predicted)
            };
            h.set_column(i, &((at(-1.0) - at(1.0)) / (2.0 * eps)));
        }
        let phi = r.fixed_rows::<3>(3).into_owned();
        let r_res = so3::exp(&phi);
        let mut g = rotation_blockdiag(r_res.matrix());
        g.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&so3::right_jacobian_inverse(&phi));
        let n = g * sigma * g.transpose();
        let s = h * aug * h.transpose() + n;
        let k = aug * h.transpose() * s.try_inverse().unwrap();
        let dx_aug = k * r;
        let p_aug = aug - k * s * k.transpose();
        let dx: ErrorVector = dx_aug.fixed_rows::<18>(0).into_owned();
        let reset = reset_jacobian(&dx);
        let want = reset * p_aug.fixed_view::<18, 18>(0, 0) * reset.transpose();

        let u = e.update_increment(&z, &sigma, None).unwrap();
        assert!((u.nis - r.dot(&(s.try_inverse().unwrap() * r))).abs() < 1e-6 * u.nis);
        assert!(
            (e.covariance - want).amax() < 1e-6 * want.amax(),
            "{:e}",
            (e.covariance - want).amax()
        );
        assert!(e.state.difference(&x.inject(&dx)).amax() < 1e-7);
        // The new clone is the updated pose.
        assert_eq!(e.clone.position, e.state.position);
    }

    /// update_body_velocity = the textbook dense EKF with H by central finite differences of
    /// h(x) = Rᵀv in the error state, K by inverse, Joseph form, reset.
    #[test]
    fn body_velocity_update_matches_the_dense_form() {
        let mut e = ekf();
        e.predict(0.2).unwrap();
        let (x, p) = (e.state, e.covariance);
        let h_of = |s: &NominalState| s.rotation.inverse() * s.velocity;
        let mut h = SMatrix::<f64, 3, 18>::zeros();
        let eps = 1e-6;
        for i in 0..18 {
            let mut d = ErrorVector::zeros();
            d[i] = eps;
            let plus = h_of(&x.inject(&d));
            d[i] = -eps;
            let minus = h_of(&x.inject(&d));
            h.set_column(i, &((plus - minus) / (2.0 * eps)));
        }
        let z = Vector3::new(9.0, 0.0, 0.0);
        let n = Matrix3::from_diagonal(&Vector3::new(0.01, 0.0025, 0.0025));
        let r = z - h_of(&x);
        let (want, dx, want_nis) = dense_update(&p, &h, &n, &r);

        let nis = e.update_body_velocity(&z, &n).unwrap();
        assert!((nis - want_nis).abs() < 1e-6 * nis);
        assert!(
            (e.covariance - want).amax() < 1e-6 * want.amax(),
            "{:e}",
            (e.covariance - want).amax()
        );
        let off = e.state.difference(&x.inject(&dx)).amax();
        assert!(off < 1e-6 * dx.amax(), "{off:e} of {:e}", dx.amax());
        assert_eq!(e.clone.position, e.state.position);
    }

    /// A precise measurement after a long gap (large prior error in R and p) lands on the
    /// measurement: the residual's R³×SO(3) chart makes H exact.
    #[test]
    fn precise_measurement_after_long_gap_is_reached() {
        let mut e = ekf();
        e.predict(2.0).unwrap();
        let x = e.state;
        let truth = x.pose() * Se3::exp(&Tangent::new(1.5, -1.0, 0.5, 0.3, -0.4, 0.5));
        let sigma = Cov6::identity() * 1e-10;
        e.update(&truth, &sigma, None).unwrap();
        let err = (e.pose().inverse() * truth).log();
        assert!(err.amax() < 1e-4, "{err:?}");
    }
}
