//! Measurement noise: the moving average of the last N per-frame covariances, each re-expressed
//! in the current sensor frame (paper §IV-D, DESIGN §4), and the fixed-covariance baseline.
//!
//! **Transport.** Σ_j is over scan j's body perturbation ξ_j = [ρ; φ], whose two halves are
//! vectors in sensor-j axes. A vector with coordinates u in frame j has world coordinates R_j·u
//! and frame-k coordinates R_kᵀR_j·u, so
//! ```text
//!   Σ_{j→k} = B Σ_j Bᵀ,   B = blockdiag(R_rel, R_rel),   R_rel = R_kᵀ R_j   (k_from_j rotation)
//! ```
//! with R_j, R_k the rotations of the ICP poses j and k (the poses the covariances belong to).
//! There is deliberately no lever arm (no [t]× term, no world-origin adjoint): the average is of
//! per-scan uncertainty *shapes* re-expressed in the current axes, not of one pose error carried
//! rigidly from pose j to pose k. Since `R_rel = R_kᵀR_j`, the average equals
//! `B_kᵀ (1/n Σ_j B_j Σ_j B_jᵀ) B_k` with `B_j = blockdiag(R_j, R_j)`; [`MovingAverage`] keeps the
//! world-axes terms `B_j Σ_j B_jᵀ`, so each step costs two 6×6 rotations and n additions.

use std::num::NonZeroUsize;

use nalgebra::Rotation3;

use crate::geometry::Cov6;
use crate::geometry::Se3;
use crate::geometry::covariance::{body_to_world_axes, symmetrize, world_axes_to_body};

/// The per-sequence arithmetic mean of per-frame covariances: the default fixed-covariance
/// baseline (DESIGN §4). Each Σ is taken as it is, in its own sensor frame. Zero for an empty
/// slice (which [`super::filter`] then rejects as not positive definite).
pub fn mean_covariance(covariances: &[Cov6]) -> Cov6 {
    if covariances.is_empty() {
        return Cov6::zeros();
    }
    let sum: Cov6 = covariances.iter().sum();
    symmetrize(&(sum / covariances.len() as f64))
}

/// The moving average of the last `window` covariances, each rotated into the newest frame.
#[derive(Debug, Clone)]
pub struct MovingAverage {
    /// `B_j Σ_j B_jᵀ` (world axes) of the last ≤ window frames, a ring buffer.
    world_axes: Vec<Cov6>,
    next: usize,
    window: usize,
}

impl MovingAverage {
    /// Allocates the ring once; `push` does not allocate.
    pub fn new(window: NonZeroUsize) -> Self {
        Self {
            world_axes: Vec::with_capacity(window.get()),
            next: 0,
            window: window.get(),
        }
    }

    /// Adds frame k (its ICP rotation `world_from_sensor` and its body-frame Σ_k) and returns
    /// `1/n Σ_{j=k−n+1..k} Σ_{j→k}` with n = min(window, frames seen), in frame k.
    pub fn push(&mut self, world_from_sensor: &Rotation3<f64>, covariance: &Cov6) -> Cov6 {
        let pose = Se3::new(*world_from_sensor, nalgebra::Vector3::zeros());
        let w = body_to_world_axes(&pose, covariance);
        if self.world_axes.len() < self.window {
            self.world_axes.push(w);
        } else {
            self.world_axes[self.next] = w;
        }
        self.next = (self.next + 1) % self.window;
        let sum: Cov6 = self.world_axes.iter().sum();
        world_axes_to_body(&pose, &(sum / self.world_axes.len() as f64))
    }

    /// Forgets all frames.
    pub fn clear(&mut self) {
        self.world_axes.clear();
        self.next = 0;
    }
}
